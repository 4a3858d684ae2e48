//! Cleaning one block of pings: tensorise, factorise, restore the z outliers continuous with
//! the accepted seafloor (`continuity`), then give every cell a value and a class and every
//! sounding a verdict.
//!
//! This is the one function the onboard service, the batch command, the evaluation and the
//! benchmarks all call. Pure: pings in, `CleanedBlock` out; the caller owns the clock through
//! the `keep_going` callback.

use crate::clean::{self, CleanParams, Factorization, StopReason, Tensor};
use crate::continuity::{self, ContinuityParams};
use crate::grid::{self, GridParams, Gridded};
use crate::iho::VerdictParams;
use crate::ping::Ping;
use crate::verdict::{CellClass, Flag};

/// Everything that controls the cleaning of one block.
#[derive(Debug, Clone, Default)]
pub struct BlockParams {
    /// How soundings become a grid.
    pub grid: GridParams,
    /// The factorisation's knobs (defaults need no tuning).
    pub clean: CleanParams,
    /// The survey's IHO order and the part of its TVU a z outlier must stand off the surface.
    pub verdicts: VerdictParams,
    /// Which z outliers are restored as terrain continuous with the accepted seafloor.
    pub continuity: ContinuityParams,
}

/// One cleaned cell, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CleanedCell {
    /// Easting, metres: the cell's sounding's own where it has one that is not a horizontal
    /// outlier, the model's elsewhere (holes, horizontal outliers).
    pub x: f64,
    /// Northing, metres, chosen as `x` is.
    pub y: f64,
    /// Cleaned elevation, metres, positive up.
    pub z: f64,
    /// Posterior predictive standard deviation of z, metres.
    pub sigma_z: f64,
    /// What the cleaner did with the cell.
    pub class: CellClass,
    /// Soundings that fell into the cell.
    pub n_soundings: u32,
}

/// The verdict on one input sounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoundingVerdict {
    /// Index of the sounding's ping within the block.
    pub ping: u32,
    /// Index of the sounding within its ping's `beams`.
    pub beam_idx: u32,
    /// The verdict.
    pub flag: Flag,
    /// Signed vertical residual to the cleaned surface, metres (positive: above it); 0 if invalid.
    pub residual_m: f64,
    /// The residual in posterior predictive standard deviations; 0 if invalid.
    pub residual_sigma: f64,
    /// Row-major index of the sounding's cell, `None` if it was invalid.
    pub cell: Option<u32>,
}

/// How the fit went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitReport {
    /// Final CP rank.
    pub rank: usize,
    /// VB iterations run.
    pub iterations: usize,
    /// Why the iteration stopped.
    pub stop: StopReason,
    /// Estimated noise standard deviation per coordinate (x, y, z), metres.
    pub noise_sigma_m: [f64; 3],
}

/// A feature candidate (`clean::Features`): a compact object standing on the seafloor, whose
/// soundings are flagged `Flag::Feature` and taken out of the surface, to be reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureReport {
    /// Easting of its highest cell, metres.
    pub x: f64,
    /// Northing of its highest cell, metres.
    pub y: f64,
    /// Elevation of its top (the surface there before the feature was taken out), metres.
    pub top_z: f64,
    /// Its height above the seafloor around it, metres.
    pub height_m: f64,
    /// The longer side of its bounding box, metres.
    pub width_m: f64,
    /// Block row (ping) of its highest cell.
    pub ping: usize,
    /// Its cells (each with the sounding flagged `Flag::Feature`).
    pub cells: usize,
}

/// Reports each feature candidate once over a run of overlapping blocks, taken in publish
/// order (the service's tiles, `batch::features`).
///
/// A feature in the pings two blocks share is found by both fits, which may put its top on
/// either side of the row where the first block's publishing stops and the second's starts,
/// or split it differently: by the published rows alone it would be reported twice, or not at
/// all. So each candidate whose top is in pings an earlier block also holds is matched with
/// its *twins* there: that block's candidates whose top is in those shared pings too and
/// within the mean of the two's widths of its own. With a twin it is reported exactly when no
/// twin was (and then its twins count as reported, for the other pieces of a split); without
/// one, unless its top is in the rows after those its block publishes (the next block, which
/// publishes them, has the last word there). The earlier blocks are those of the same driver
/// session whose pings overlap this one's (more than one where blocks overlap by more than
/// half). A candidate only an earlier block found, in its own last rows, is not reported: the
/// block that publishes them did not find it.
#[derive(Debug, Clone, Default)]
pub struct FeatureLedger {
    /// The blocks that may share pings with the next.
    recent: Vec<LedgerBlock>,
}

/// A block as `FeatureLedger` remembers it.
#[derive(Debug, Clone)]
struct LedgerBlock {
    /// Its driver session.
    session: u64,
    /// The ping identifiers it spans.
    span: std::ops::Range<u64>,
    /// Its candidates, with the identifier of each one's top and whether it was reported (by
    /// it or by a twin).
    candidates: Vec<(FeatureReport, u64, bool)>,
}

impl FeatureLedger {
    /// The candidates of the next block to report: `features` its candidates (their `ping` a
    /// row of the block), `session` and `span` its driver session and the identifiers from its
    /// first ping to one past its last (in the order of the stream; row `r` is taken for
    /// identifier `span.start + r` when matching), `publish` the rows it publishes.
    pub fn admit(
        &mut self,
        features: &[FeatureReport],
        session: u64,
        span: std::ops::Range<u64>,
        publish: &std::ops::Range<usize>,
    ) -> Vec<FeatureReport> {
        self.recent
            .retain(|b| b.session == session && span.start < b.span.end && b.span.start < span.end);
        let mut now = Vec::with_capacity(features.len());
        let mut out = Vec::new();
        for f in features {
            let id = span.start + f.ping as u64;
            let mut twins = Vec::new();
            for (b, block) in self.recent.iter().enumerate() {
                let shared = span.start.max(block.span.start)..span.end.min(block.span.end);
                if !shared.contains(&id) {
                    continue;
                }
                for (k, (g, gid, _)) in block.candidates.iter().enumerate() {
                    let reach = 0.5 * (f.width_m + g.width_m);
                    if shared.contains(gid) && (f.x - g.x).hypot(f.y - g.y) <= reach {
                        twins.push((b, k));
                    }
                }
            }
            let reported = twins.iter().any(|&(b, k)| self.recent[b].candidates[k].2);
            let report = if twins.is_empty() {
                f.ping < publish.end
            } else {
                !reported
            };
            if report {
                out.push(*f);
                for &(b, k) in &twins {
                    self.recent[b].candidates[k].2 = true;
                }
            }
            now.push((*f, id, report || !twins.is_empty()));
        }
        self.recent.push(LedgerBlock {
            session,
            span,
            candidates: now,
        });
        out
    }
}

/// A cleaned block: a grid of `n_pings x n_bins` cells and a verdict for every input sounding.
#[derive(Debug, Clone)]
pub struct CleanedBlock {
    /// Grid rows (the block's pings).
    pub n_pings: usize,
    /// Grid columns (across-track bins).
    pub n_bins: usize,
    /// Cells, row-major by (ping, bin).
    pub cells: Vec<CleanedCell>,
    /// One verdict per input sounding, in input order (ping by ping, beam by beam).
    pub soundings: Vec<SoundingVerdict>,
    /// The fit's diagnostics.
    pub fit: FitReport,
    /// The across-track bin width used, metres (`None` for binning by beam number).
    pub bin_width_m: Option<f64>,
    /// A stable label per bin (`grid::Gridded::bin_labels`).
    pub bin_labels: Vec<i64>,
    /// The feature candidates found in the block.
    pub features: Vec<FeatureReport>,
    /// The cell spacing (along, across track, metres) when the grid was too coarse for the
    /// feature pass, which then looked for nothing (`clean::Features::too_coarse`).
    pub features_too_coarse: Option<[f64; 2]>,
    /// The fit's posterior, the prior of the streaming solve of the pings after the block
    /// (`crate::stream::StreamState::from_block`).
    pub posterior: crate::stream::BlockPosterior,
}

impl CleanedBlock {
    /// Cells per class, indexed by `CellClass` code.
    pub fn cells_per_class(&self) -> [usize; 4] {
        let mut counts = [0; 4];
        for c in &self.cells {
            counts[c.class as usize] += 1;
        }
        counts
    }

    /// Soundings per flag, indexed by `Flag` code.
    pub fn soundings_per_flag(&self) -> [usize; 6] {
        let mut counts = [0; 6];
        for s in &self.soundings {
            counts[s.flag as usize] += 1;
        }
        counts
    }
}

/// Cleans one block (see the module docs). `keep_going(iteration)` is asked before every VB
/// iteration; returning `false` stops the fit early (a deadline) with what it has.
pub fn clean_block(
    pings: &[Ping],
    params: &BlockParams,
    keep_going: &mut dyn FnMut(usize) -> bool,
) -> CleanedBlock {
    let g = grid::tensorize(pings, &params.grid);
    let tensor = Tensor {
        m: g.n_pings,
        i: g.n_bins,
        values: &g.values,
        mask: &g.mask,
    };
    let mut f = clean::factorize(&tensor, &params.clean, keep_going);
    let z = ZVerdicts::new(&g, &f, params);
    let _ = clean::calibrate_holes(&tensor, &mut f, &z.accepted, &params.clean);
    let cells = cleaned_cells(&g, &f, &z);
    let soundings = sounding_verdicts(pings, &g, &f, &cells, &z.outlier, params);
    let features = feature_reports(&g, &f, &cells);
    CleanedBlock {
        n_pings: g.n_pings,
        n_bins: g.n_bins,
        cells,
        soundings,
        fit: FitReport {
            rank: f.rank,
            iterations: f.iterations,
            stop: f.stop,
            noise_sigma_m: f.noise_var.map(f64::sqrt),
        },
        bin_width_m: g.bin_width_m,
        bin_labels: g.bin_labels,
        features,
        features_too_coarse: f.features.too_coarse,
        posterior: crate::stream::BlockPosterior {
            origin: g.origin,
            last_origin: pings.last().map_or([0.0; 3], |p| {
                let h = &p.header;
                [h.origin_x_m, h.origin_y_m, h.origin_z_m]
            }),
            noise_var_z_bin: f.noise_var_z_bin,
            ..f.posterior
        },
    }
}

/// The z outliers that stand, per cell: the fit's, gated by the order's TVU and less those
/// continuity restores as terrain.
struct ZVerdicts {
    /// The cell's sounding is a z outlier.
    outlier: Vec<bool>,
    /// The fit found it a z outlier and continuity restored it: the cell keeps its z.
    restored: Vec<bool>,
    /// The cell's sounding is accepted: no outlier in any coordinate, not a feature's.
    accepted: Vec<bool>,
}

impl ZVerdicts {
    fn new(g: &Gridded, f: &Factorization, params: &BlockParams) -> Self {
        let n_cells = g.n_pings * g.n_bins;
        // A z outlier of the fit stands only if its sounding is off the surface by a
        // meaningful part of the order's TVU (`iho`); nearer, it is kept, whatever its
        // improbability. Beyond the order's own sigmas it is one, whatever the fit's noise.
        let feature = |k: usize| f.features.cells.get(k) == Some(&true);
        let horizontal = |k: usize| f.outlier[k] || f.outlier[n_cells + k];
        // The verdicts against the local detail judge a sounding by the scatter of its
        // neighbours' residuals, not by the sigma its cell reports; one counts where the
        // sounding is also beyond the fit's outlier sigmas of that sigma, as every other
        // sounding of a cell is judged (`sounding_flag`). The sigma is the one before the
        // holes' calibration (`calibrate_holes` rescales an outlier cell's fill variance
        // after, from the verdicts): the surface's variance there and the bin's noise.
        let improbable = |k: usize, residual: f64| {
            f.outlier[2 * n_cells + k]
                && (f.local_outlier.get(k) != Some(&true)
                    || residual.abs() > params.clean.outlier_sigmas * sigma_z(f, k, g.n_bins))
        };
        let mut outlier: Vec<bool> = (0..n_cells)
            .map(|k| {
                let (y, x) = (g.values[2 * n_cells + k], f.x[2 * n_cells + k]);
                g.mask[k]
                    && !horizontal(k)
                    && !feature(k)
                    && params.clean.robust
                    && params.verdicts.rejects(
                        g.origin[2] + y,
                        y - x,
                        improbable(k, y - x),
                        f.var_x_z[k],
                    )
            })
            .collect();
        // A z outlier continuous with the accepted seafloor is terrain (`continuity`): its
        // cell keeps its sounding's z.
        let mut accepted: Vec<bool> = (0..n_cells)
            .map(|k| g.mask[k] && !horizontal(k) && !outlier[k] && !feature(k))
            .collect();
        let before = outlier.clone();
        let z_obs = &g.values[2 * n_cells..3 * n_cells];
        let residual: Vec<f64> = z_obs
            .iter()
            .zip(&f.x[2 * n_cells..3 * n_cells])
            .map(|(y, x)| y - x)
            .collect();
        let step = |k: usize| {
            params.continuity.step_offsets * params.verdicts.min_offset_m(g.origin[2] + z_obs[k])
        };
        // Across the grid on the residuals, then along each ping in elevation, until neither
        // restores more: a cell one restores can support the other's.
        loop {
            continuity::restore(
                (g.n_pings, g.n_bins),
                &residual,
                &g.mask,
                &mut outlier,
                &mut accepted,
                &step,
                &params.continuity,
            );
            if restore_along_pings(g, &mut outlier, &mut accepted, &step, params) == 0 {
                break;
            }
        }
        let restored = before
            .iter()
            .zip(&outlier)
            .map(|(&b, &a)| b && !a)
            .collect();
        Self {
            outlier,
            restored,
            accepted,
        }
    }
}

/// Along each ping of the grid, in across-track order: a z outlier continuous in elevation
/// with an accepted cell beside it is terrain too (`continuity::restore_along_line`), a slope
/// or a scarp that the surface puts a bin or two off; `step(k)` the step allowed at cell `k`,
/// metres. Updates `outlier` and `accepted` per cell and returns the number restored.
fn restore_along_pings(
    g: &Gridded,
    outlier: &mut [bool],
    accepted: &mut [bool],
    step: &dyn Fn(usize) -> f64,
    params: &BlockParams,
) -> usize {
    let (n_bins, n_cells) = (g.n_bins, g.n_pings * g.n_bins);
    let z_obs = &g.values[2 * n_cells..3 * n_cells];
    let mut restored = 0;
    let mut row = Vec::with_capacity(n_bins);
    for m in 0..g.n_pings {
        row.clear();
        row.extend((m * n_bins..(m + 1) * n_bins).filter(|&k| g.mask[k]));
        if row.iter().any(|&k| outlier[k]) {
            restored += continuity::restore_along_line(
                &row,
                &|k| g.origin[2] + z_obs[k],
                outlier,
                accepted,
                step,
                &params.continuity,
            );
        }
    }
    restored
}

/// The predictive sigma of z at cell `k` of a grid of `n_bins` bins: the surface's posterior
/// variance there and its bin's noise (scaled in a hole by the holes' calibration,
/// `Factorization::noise_scale_z`), metres.
fn sigma_z(f: &Factorization, k: usize, n_bins: usize) -> f64 {
    let scale = f.noise_scale_z.get(k).copied().unwrap_or(1.0);
    (f.var_x_z[k] + scale * f.noise_var_z_bin[k % n_bins]).sqrt()
}

/// The cleaned cells in world coordinates, with their class.
fn cleaned_cells(g: &Gridded, f: &Factorization, z_verdicts: &ZVerdicts) -> Vec<CleanedCell> {
    let n_cells = g.n_pings * g.n_bins;
    let no_data = f.stop == StopReason::NoData;
    let mut cells = Vec::with_capacity(n_cells);
    for (k, &restored) in z_verdicts.restored.iter().enumerate() {
        let sigma_z = sigma_z(f, k, g.n_bins);
        let class = if no_data {
            CellClass::Empty
        } else if !g.mask[k] {
            CellClass::Completed
        } else if f.outlier[k] || f.outlier[n_cells + k] || z_verdicts.outlier[k] {
            CellClass::Replaced
        } else {
            CellClass::Kept
        };
        // Horizontal positions come from navigation and beam geometry, which the model does
        // not improve on: an observed x or y that is not an outlier is kept as it was, and
        // the model's z is the surface there. Holes and horizontal outliers take the model's
        // position (on the evaluation's reference scene, scoring the model's z at the input's
        // x, y instead of its own lowers z RMSE by about a sixth).
        let horizontal = |c: usize| {
            if g.mask[k] && !f.outlier[c * n_cells + k] {
                g.values[c * n_cells + k]
            } else {
                f.x[c * n_cells + k]
            }
        };
        let z = if restored {
            g.values[2 * n_cells + k]
        } else {
            f.x[2 * n_cells + k]
        };
        cells.push(CleanedCell {
            x: g.origin[0] + horizontal(0),
            y: g.origin[1] + horizontal(1),
            z: g.origin[2] + z,
            sigma_z,
            class,
            n_soundings: g.counts[k],
        });
    }
    cells
}

/// The verdict on every input sounding, in input order.
fn sounding_verdicts(
    pings: &[Ping],
    g: &Gridded,
    f: &Factorization,
    cells: &[CleanedCell],
    z_outlier: &[bool],
    params: &BlockParams,
) -> Vec<SoundingVerdict> {
    let mut soundings = Vec::with_capacity(g.n_soundings());
    let mut s = 0usize;
    for (p, ping) in pings.iter().enumerate() {
        for (b, beam) in ping.beams.iter().enumerate() {
            let (ping_idx, beam_idx) = (p as u32, b as u32);
            let verdict = match g.cell_of[s] {
                None => SoundingVerdict {
                    ping: ping_idx,
                    beam_idx,
                    flag: Flag::Invalid,
                    residual_m: 0.0,
                    residual_sigma: 0.0,
                    cell: None,
                },
                Some(c) => {
                    let z = ping.world(beam)[2];
                    let residual_m = z - cells[c as usize].z;
                    let sigma = cells[c as usize].sigma_z;
                    let residual_sigma = if sigma > 0.0 { residual_m / sigma } else { 0.0 };
                    let sounding = Sounding {
                        index: s,
                        cell: c as usize,
                        z,
                        residual_m,
                        residual_sigma,
                    };
                    SoundingVerdict {
                        ping: ping_idx,
                        beam_idx,
                        flag: sounding_flag(&sounding, g, f, z_outlier, params),
                        residual_m,
                        residual_sigma,
                        cell: Some(c),
                    }
                }
            };
            soundings.push(verdict);
            s += 1;
        }
        restore_along_swath(ping, s - ping.beams.len(), g, &mut soundings, params);
    }
    soundings
}

/// Restores the soundings of `ping` (from input index `first`) that share their cell with
/// another and are continuous along the swath with the ping's accepted ones
/// (`continuity::restore_along_swath`: a wall that across-track bins stack in one cell).
fn restore_along_swath(
    ping: &Ping,
    first: usize,
    g: &Gridded,
    soundings: &mut [SoundingVerdict],
    params: &BlockParams,
) {
    let n = ping.beams.len();
    if !(first..first + n).any(|s| g.shares_cell(s)) {
        return;
    }
    let shared: Vec<bool> = (first..first + n).map(|s| g.shares_cell(s)).collect();
    let verdicts = &mut soundings[first..first + n];
    let beam: Vec<u32> = ping.beams.iter().map(|b| b.beam).collect();
    let z: Vec<f64> = ping.beams.iter().map(|b| ping.world(b)[2]).collect();
    let mut flags: Vec<Flag> = verdicts.iter().map(|v| v.flag).collect();
    continuity::restore_along_swath(
        &beam,
        &z,
        &shared,
        &mut flags,
        &|z| params.verdicts.min_offset_m(z),
        &params.continuity,
    );
    for (v, f) in verdicts.iter_mut().zip(flags) {
        v.flag = f;
    }
}

/// One valid sounding, as `sounding_flag` judges it.
struct Sounding {
    /// Its index in the block's input order.
    index: usize,
    /// Its cell.
    cell: usize,
    /// Its elevation, metres, world frame.
    z: f64,
    /// Its residual to the cleaned surface, metres, and in the cell's sigmas.
    residual_m: f64,
    residual_sigma: f64,
}

/// The flag of one valid sounding: a cell's own sounding by the fit's outlier parts, another
/// sounding of the cell by its residual to the surface.
fn sounding_flag(
    s: &Sounding,
    g: &Gridded,
    f: &Factorization,
    z_outlier: &[bool],
    params: &BlockParams,
) -> Flag {
    let (k, n_cells) = (s.cell, g.n_pings * g.n_bins);
    let feature = f.features.cells.get(k) == Some(&true);
    let noise_sigma_z = f.noise_var_z_bin[k % g.n_bins].max(0.0).sqrt();
    let improbable = s.residual_sigma.abs() > params.clean.outlier_sigmas;
    if g.representative[k] as usize == s.index {
        // The cell's own sounding: judged by its sparse outlier part (DESIGN.md section 4,
        // "Verdicts"), horizontally first, then as a feature's.
        if f.outlier[k] || f.outlier[n_cells + k] {
            Flag::Outlier
        } else if feature {
            Flag::Feature
        } else if z_outlier[k] {
            Flag::noise_by_side(s.residual_m)
        } else {
            Flag::Accepted
        }
    } else if feature
        && s.residual_m > 0.0
        && params
            .verdicts
            .outlier(s.z, s.residual_m, improbable, f.var_x_z[k])
        && s.z - g.origin[2] - f.features.surface[k] <= params.clean.outlier_sigmas * noise_sigma_z
    {
        // Another sounding of a feature's cell that stands above the seafloor filled under
        // it, but no higher than the noise above the feature's surface: the feature's too (a
        // fish over a wreck is noise).
        Flag::Feature
    } else if params.clean.robust
        && params
            .verdicts
            .rejects(s.z, s.residual_m, improbable, f.var_x_z[k])
    {
        // Another sounding of the same cell: judged by its residual to the fit (the
        // non-robust model rejects nothing).
        Flag::noise_by_side(s.residual_m)
    } else {
        Flag::Accepted
    }
}

/// The feature candidates in world coordinates.
fn feature_reports(g: &Gridded, f: &Factorization, cells: &[CleanedCell]) -> Vec<FeatureReport> {
    f.features
        .candidates
        .iter()
        .map(|c| {
            let k = c.ping * g.n_bins + c.bin;
            FeatureReport {
                x: cells[k].x,
                y: cells[k].y,
                top_z: g.origin[2] + f.features.ground[k] + c.height_m,
                height_m: c.height_m,
                width_m: c.width_m,
                ping: c.ping,
                cells: c.cells,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ReferenceScene, reference_scene};

    fn score(scene: &ReferenceScene, out: &CleanedBlock) -> (f64, f64, f64) {
        let truth = &scene.truth_z;
        let n = truth.len();
        let rmse = (out
            .cells
            .iter()
            .zip(truth)
            .map(|(c, t)| (c.z - t).powi(2))
            .sum::<f64>()
            / n as f64)
            .sqrt();
        let (mut tp, mut fnn, mut fp, mut clean) = (0, 0, 0, 0);
        for (v, &is_out) in out.soundings.iter().zip(&scene.is_outlier) {
            match (is_out, v.flag.is_rejected()) {
                (true, true) => tp += 1,
                (true, false) => fnn += 1,
                (false, true) => fp += 1,
                (false, false) => clean += 1,
            }
        }
        let recall = tp as f64 / (tp + fnn).max(1) as f64;
        let false_reject = fp as f64 / (fp + clean).max(1) as f64;
        (rmse, recall, false_reject)
    }

    /// A candidate with its top at block row `ping`, world `x, y`, `width` metres wide.
    fn candidate(ping: usize, x: f64, y: f64, width: f64) -> FeatureReport {
        FeatureReport {
            x,
            y,
            top_z: -20.0,
            height_m: 1.0,
            width_m: width,
            ping,
            cells: 40,
        }
    }

    /// Two blocks of 24 pings sharing 8 (identifiers 16-23), the first publishing up to 20, the
    /// second from there: each feature is reported once, wherever the two fits put its top and
    /// however they split it.
    #[test]
    fn a_feature_two_blocks_share_is_reported_once() {
        let (first, second) = (0..24u64, 16..40u64);
        let (publish_first, publish_second) = (0..20usize, 4..24usize);
        let rows = |f: &[FeatureReport]| f.iter().map(|f| (f.ping, f.x)).collect::<Vec<_>>();
        let pair = |a: &[FeatureReport], b: &[FeatureReport]| {
            let mut ledger = FeatureLedger::default();
            let a = ledger.admit(a, 7, first.clone(), &publish_first);
            let b = ledger.admit(b, 7, second.clone(), &publish_second);
            (rows(&a), rows(&b))
        };
        // Top on each one's published side (19, and 21 = row 5 of the second), 1.8 m apart on
        // a 2 m object: once.
        let got = pair(
            &[candidate(19, 10.0, 5.0, 2.0)],
            &[candidate(5, 11.8, 5.0, 2.0)],
        );
        assert_eq!(got, (vec![(19, 10.0)], vec![]));
        // On each one's unpublished side (21, and 19 = row 3 of the second): once, not never.
        let got = pair(
            &[candidate(21, 10.0, 5.0, 3.0)],
            &[candidate(3, 10.3, 5.0, 3.0)],
        );
        assert_eq!(got, (vec![], vec![(3, 10.3)]));
        // Whole in the first, split in two by the second: once.
        let got = pair(
            &[candidate(19, 10.0, 5.0, 3.0)],
            &[candidate(5, 9.0, 5.0, 1.5), candidate(5, 11.0, 5.0, 1.5)],
        );
        assert_eq!(got, (vec![(19, 10.0)], vec![]));
        // Split by the first across its last published row, whole in the second: once.
        let got = pair(
            &[candidate(19, 9.0, 5.0, 1.5), candidate(21, 11.0, 5.0, 1.5)],
            &[candidate(4, 10.0, 5.0, 3.0)],
        );
        assert_eq!(got, (vec![(19, 9.0)], vec![]));
        // Found by the second alone, in rows the first published: reported by the second. Found
        // by the first alone beyond what it publishes: not (the second publishes those rows).
        let got = pair(
            &[candidate(22, 30.0, 5.0, 2.0)],
            &[candidate(2, 14.0, 5.0, 2.0)],
        );
        assert_eq!(got, (vec![], vec![(2, 14.0)]));
        // Whole in the first beyond what it publishes, split in two by the second: once.
        let got = pair(
            &[candidate(21, 10.0, 5.0, 3.0)],
            &[candidate(5, 9.0, 5.0, 1.5), candidate(5, 11.0, 5.0, 1.5)],
        );
        assert_eq!(got, (vec![], vec![(5, 9.0)]));
        // A rock the second found beyond the shared pings (row 12 = 28), 2.2 m from a rock the
        // first reported: not its twin, reported.
        let got = pair(
            &[candidate(19, 10.0, 5.0, 3.0)],
            &[candidate(5, 10.2, 5.0, 3.0), candidate(12, 12.0, 6.2, 1.0)],
        );
        assert_eq!(got, (vec![(19, 10.0)], vec![(12, 12.0)]));
        // Two rocks 4 m apart, 2 m wide, one on each side: no twins, both reported.
        let got = pair(
            &[candidate(19, 10.0, 5.0, 2.0)],
            &[candidate(5, 14.0, 5.0, 2.0)],
        );
        assert_eq!(got, (vec![(19, 10.0)], vec![(5, 14.0)]));
        // Blocks of 10 pings overlapping by 8: the third shares pings with the first too, and
        // a feature the second missed is the first's twin there.
        let mut ledger = FeatureLedger::default();
        let a = ledger.admit(&[candidate(5, 3.0, 5.0, 2.0)], 7, 0..10, &(0..6));
        let b = ledger.admit(&[], 7, 2..12, &(4..6));
        let c = ledger.admit(&[candidate(1, 3.1, 5.0, 2.0)], 7, 4..14, &(4..6));
        assert_eq!(
            (rows(&a), rows(&b), rows(&c)),
            (vec![(5, 3.0)], vec![], vec![])
        );
        // No twins across blocks that share no ping, nor across driver sessions.
        let mut ledger = FeatureLedger::default();
        let a = ledger.admit(
            &[candidate(19, 14.0, 5.0, 2.0)],
            7,
            first.clone(),
            &publish_first,
        );
        let c = ledger.admit(
            &[candidate(5, 14.0, 5.0, 2.0)],
            7,
            100..124,
            &publish_second,
        );
        let d = ledger.admit(
            &[candidate(6, 14.0, 5.0, 2.0)],
            8,
            110..134,
            &publish_second,
        );
        assert_eq!(
            (rows(&a), rows(&c), rows(&d)),
            (vec![(19, 14.0)], vec![(5, 14.0)], vec![(6, 14.0)])
        );
    }

    #[test]
    fn reference_scene_meets_the_bar() {
        let scene = reference_scene(7);
        let out = clean_block(&scene.pings, &BlockParams::default(), &mut |_| true);
        let (rmse, recall, false_reject) = score(&scene, &out);
        eprintln!(
            "reference scene: z rmse {rmse:.4} m, recall {recall:.4}, false rejects {false_reject:.5}, rank {}, iterations {}, {:?}, sigma {:?}",
            out.fit.rank, out.fit.iterations, out.fit.stop, out.fit.noise_sigma_m
        );
        assert_eq!(out.cells.len(), 200 * 100);
        // Horizontal positions are exact on this grid (x = bin, y = ping): the cleaned ones
        // must stay well inside a 1 m cell (IHO S-44 allows metres of horizontal uncertainty).
        let xy = (out
            .cells
            .iter()
            .enumerate()
            .map(|(k, c)| (c.x - (k % 100) as f64).powi(2) + (c.y - (k / 100) as f64).powi(2))
            .sum::<f64>()
            / out.cells.len() as f64)
            .sqrt();
        eprintln!("horizontal rmse {xy:.4} m");
        assert!(xy <= 0.15, "horizontal rmse {xy}");
        assert!(rmse <= 0.025, "z rmse {rmse}");
        assert!(recall >= 0.99, "recall {recall}");
        assert!(false_reject <= 0.005, "false rejects {false_reject}");
        assert!((5..=16).contains(&out.fit.rank), "rank {}", out.fit.rank);
    }

    /// A 4-ping block of a flat seafloor at 10 m with 2 cm of noise, and in one bin two of its
    /// four soundings 3 m off (one above, one below): both are rejected. The bin's verdict
    /// sigma is floored at the spread of its residuals, read from its lower median; the mean
    /// of the two middle values of four is the blunders' scale, and both were kept with it.
    #[test]
    fn two_blunders_in_a_bin_of_four_soundings_are_rejected() {
        use crate::ping::{beam, header};
        use rand::{RngExt, SeedableRng, rngs::StdRng};
        let mut rng = StdRng::seed_from_u64(11);
        let pings: Vec<Ping> = (0..4u64)
            .map(|m| {
                let beams = (0..64u32)
                    .map(|i| {
                        let mut dz = 0.034 * (2.0 * rng.random::<f32>() - 1.0);
                        if i == 30 && m == 1 {
                            dz += 3.0;
                        }
                        if i == 30 && m == 2 {
                            dz -= 3.0;
                        }
                        beam(i, i as f32, [i as f32, 0.0, dz])
                    })
                    .collect();
                Ping::new(header(1, m, m, [0.0, m as f64, -10.0]), beams)
            })
            .collect();
        let out = clean_block(&pings, &BlockParams::default(), &mut |_| true);
        let flag = |p: u32, b: u32| {
            out.soundings
                .iter()
                .find(|v| v.ping == p && v.beam_idx == b)
                .map(|v| v.flag)
        };
        assert_eq!(flag(1, 30), Some(Flag::NoiseAbove));
        assert_eq!(flag(2, 30), Some(Flag::NoiseBelow));
        let rejected = out
            .soundings
            .iter()
            .filter(|v| v.flag.is_rejected())
            .count();
        assert_eq!(rejected, 2, "only the two blunders");
    }

    /// An 11-ping block of a flat seafloor in 3,500 m of water with 0.5 m of noise, and over
    /// two of its bins a school 150 m up (3.3 TVU of order 1a) in nine of the eleven pings,
    /// two fish to a cell: every fish is rejected and nothing else, the cell's own sounding
    /// (`ZVerdicts`) and the other one (`sounding_flag`). The school is most of those bins'
    /// soundings, so it sets their spread and the verdict sigma floored at it, and the fit's
    /// noise would keep it; the order's own sigma (TVU / 1.96, 23 m there) rejects it.
    #[test]
    fn a_school_over_most_of_a_short_bin_is_rejected() {
        let school = |m: u64, i: u32| (1..10).contains(&m) && (30..32).contains(&i);
        let pings = crate::testing::deep_flat_pings(11, 64, 12, &|m, i| {
            if school(m, i) {
                vec![150.0, 152.0]
            } else {
                vec![0.0]
            }
        });
        let out = clean_block(&pings, &BlockParams::default(), &mut |_| true);
        for v in &out.soundings {
            let b = pings[v.ping as usize].beams[v.beam_idx as usize].beam;
            assert_eq!(
                v.flag.is_rejected(),
                school(v.ping as u64, b),
                "ping {} beam {}: {:?}, {:.2} m off",
                v.ping,
                v.beam_idx,
                v.flag,
                v.residual_m
            );
        }
    }

    /// A quay wall under across-track bins: 32 beams at one across-track distance, rising
    /// 0.05 m each from the seafloor to 1.6 m above it, share one cell in every ping, so the
    /// surface is off all of them but one, and the top of the wall by more than the order's
    /// sigmas allow. The wall is kept, continuous along the swath from the seafloor beside it;
    /// with continuity off its top is rejected.
    #[test]
    fn a_wall_stacked_in_one_across_track_cell_is_kept() {
        use crate::grid::Binning;
        let pings = crate::testing::wall_pings(24);
        let mut params = BlockParams::default();
        params.grid.binning = Binning::Across { width_m: 0.5 };
        let rejected = |out: &CleanedBlock| {
            out.soundings
                .iter()
                .filter(|v| v.flag.is_rejected())
                .count()
        };
        let out = clean_block(&pings, &params, &mut |_| true);
        assert_eq!(rejected(&out), 0, "the seafloor and the wall kept");
        params.continuity.min_support = 0;
        let off = clean_block(&pings, &params, &mut |_| true);
        assert!(
            rejected(&off) >= 4 * 24,
            "without continuity: {}",
            rejected(&off)
        );
    }

    /// A scarp under 3,500 m that moves across the swath between pings (as on the EM302 file):
    /// in four pings the seafloor drops 48 m over six beams, 8 m a beam, from beam 26 in the
    /// first two and from beam 32 in the last two. One surface of low rank does not put the drop where
    /// each ping has it, but every sounding steps from the beam beside it by 8 m, within the
    /// 11.4 m the verdicts allow there: the scarp is kept, continuous along each ping
    /// (`continuity::restore_along_line`), its restored cells at their soundings; with
    /// continuity off soundings on it are rejected.
    #[test]
    fn a_scarp_that_moves_across_the_swath_is_kept() {
        let pings = crate::testing::deep_flat_pings(4, 64, 5, &|m, i| {
            let start = if m < 2 { 26 } else { 32 };
            vec![-8.0 * i.saturating_sub(start).min(6) as f32]
        });
        let on = BlockParams::default();
        let mut off = on.clone();
        off.continuity.min_support = 0;
        let (kept, without) = (
            clean_block(&pings, &on, &mut |_| true),
            clean_block(&pings, &off, &mut |_| true),
        );
        let rejected = |out: &CleanedBlock| -> Vec<(u32, u32)> {
            out.soundings
                .iter()
                .filter(|v| v.flag.is_rejected())
                .map(|v| (v.ping, v.beam_idx))
                .collect()
        };
        assert!(
            !rejected(&without).is_empty(),
            "the fit rejects soundings on the scarp"
        );
        assert_eq!(rejected(&kept), Vec::<(u32, u32)>::new());
        for (p, b) in rejected(&without) {
            let ping = &pings[p as usize];
            let z = ping.world(&ping.beams[b as usize])[2];
            let cell = kept.cells[p as usize * kept.n_bins + b as usize];
            assert!(
                (cell.z - z).abs() < 1e-6,
                "ping {p} beam {b}: {cell:?}, sounding {z}"
            );
        }
    }

    /// A verdict against the local detail stands only beyond the fit's outlier sigmas of the
    /// cell's own predictive sigma; the iteration's own z outliers are not held to it. Three
    /// soundings of one bin, whose sigma is set to the least offset, are made z outliers of the
    /// fit: the local one at two sigmas is kept, the local one at four and the iteration's at two
    /// are rejected (all are within the order's sigmas and stand off their neighbours).
    #[test]
    fn a_local_verdict_stands_only_beyond_the_cells_sigmas() {
        let scene = reference_scene(5);
        let params = BlockParams::default();
        let mut g = grid::tensorize(&scene.pings, &params.grid);
        let n = g.n_pings * g.n_bins;
        let tensor = Tensor {
            m: g.n_pings,
            i: g.n_bins,
            values: &g.values,
            mask: &g.mask,
        };
        let mut f = clean::factorize(&tensor, &params.clean, &mut |_| true);
        assert_eq!(f.local_outlier.len(), n, "the local verdicts ran");
        let j = g.n_bins / 2;
        let clean_cell = |p: usize| {
            let k = p * g.n_bins + j;
            g.mask[k] && !(0..3).any(|c| f.outlier[c * n + k])
        };
        let rows: Vec<usize> = (10..g.n_pings)
            .step_by(10)
            .filter(|&p| clean_cell(p))
            .collect();
        assert!(rows.len() >= 3, "three clean cells in bin {j}");
        let k = |r: usize| rows[r] * g.n_bins + j;
        let m0 = params
            .verdicts
            .min_offset_m(g.origin[2] + f.x[2 * n + k(0)]);
        let var_x = (0..3).map(|r| f.var_x_z[k(r)]).fold(0.0, f64::max);
        assert!(var_x < 0.25 * m0 * m0, "the surface is sure there");
        f.noise_var_z_bin[j] = m0 * m0 - var_x;
        for (r, (sigmas, local)) in [(2.0, true), (4.0, true), (2.0, false)]
            .into_iter()
            .enumerate()
        {
            let kk = k(r);
            g.values[2 * n + kk] = f.x[2 * n + kk] + sigmas * m0;
            f.outlier[2 * n + kk] = true;
            f.local_outlier[kk] = local;
        }
        let z = ZVerdicts::new(&g, &f, &params);
        assert_eq!(
            (0..3).map(|r| z.outlier[k(r)]).collect::<Vec<_>>(),
            [false, true, true]
        );
    }

    /// Without the sparse term nothing is rejected, by the verdicts against the local detail
    /// either (without the gate they found every outlier of this scene: the evaluation's
    /// `ours-no-S` went to recall 1.000 on the reference scene).
    #[test]
    fn the_non_robust_model_rejects_nothing() {
        let scene = reference_scene(7);
        let mut params = BlockParams::default();
        params.clean.robust = false;
        let out = clean_block(&scene.pings, &params, &mut |_| true);
        assert!(out.soundings.iter().all(|v| v.flag == Flag::Accepted));
        assert!(out.cells.iter().all(|c| c.class != CellClass::Replaced));
    }
}
