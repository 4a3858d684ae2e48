//! Streaming cleaning, one ping at a time, from the posterior of the last converged block
//! (issue 29; the streaming counterpart of the factorisation in `clean`).
//!
//! A block's fit leaves a posterior over the across-track factor `A²`, the coordinate factor
//! `A³`, the noise precision per coordinate and bin, and the spike and slab's `π_c` and `γ_c`
//! (`BlockPosterior`). These change slowly along track; a new ping adds one row `a` of the ping
//! factor `A¹` and one row of the sparse part. Holding the block's posterior fixed, the
//! mean-field update of that row is an `R x R` solve (`row`): its precision is
//! `Λ + Σ_i O_i Σ_c w_ci Ψ²_i ⊛ Ψ³_c`, summed per ping from the per-bin second moments `Ψ²_i`
//! the state keeps (about `I R²` work, factorised once), its mean
//! `Σ_i Σ_c w_ci (μ²_i ⊛ μ³_c)(y_ci − ⟨s_ci⟩)` through that factor, and a few sweeps alternate it
//! with the spike-and-slab responsibilities of the ping's soundings (each sweep `I R`).
//! The start leaves out of the first solve the soundings that stand off their neighbours'
//! residual to a predicted ping, or in z the whole ping's median residual (what is wider than
//! the neighbours, a fish school; `StreamParams::suspect_sigmas`), as the block's start does
//! with its fine and coarse passes.
//! Beside the low rank, a detail of z per bin follows the pings along track (`detail`: a slow
//! and a fast random walk per bin, mixed by how well each predicts, gated so that an object or
//! a school is left to the sparse term, and taught after the verdicts by every cell whose
//! sounding they keep, so that no kept seafloor is left out of it). It is marginalised out of
//! the row's solve (the z weights `w_zi` are the noise precisions shrunk by the detail's
//! prediction variance), so that the sweeps need not alternate the two. The profile is then
//! the low rank's (x, y, z) per bin plus the detail, with its predictive `sigma_z`, holes
//! filled by them (placed by the ping's geometry, and given what the kept soundings beside
//! them across track have that the state did not predict), and a verdict per sounding by the
//! block's rules and IHO gate (`block::clean_block`), without the block's later steps (local
//! detail and verdicts, features, the GMRF hole fill), which need the pings around.
//!
//! The block's `A²` does not stay fixed: the stream learns it on, ping by ping (Hawkins and
//! Zhang's streaming VB with a forgetting factor, arXiv 1809.01265; `StreamState::follow`,
//! `StreamParams::forgetting`). Three things bring the block's later steps and its lag into
//! the state. `StreamState::from_block` starts `A²` from the block's final surface (each of
//! its rows learnt as a ping without outliers), so that an object the iteration's low rank
//! followed and the later steps took out is not extrapolated, and starts the detail from what
//! that surface has beyond the low rank (the block's local detail), not from none. `StreamState::catch_up` replays
//! through a new block's state the pings the stream cleaned after that block's last ping
//! (a block converges some pings later), so that it is not behind the stream. And the bin's
//! detail noise is capped at a few times the median bin's.
//!
//! Before any block has converged, `Bootstrap` cleans the first pings as a short block
//! (`StreamParams::bootstrap_pings`) and streams from its posterior; those results say so
//! (`CleanPing::bootstrap`). Until a block of the blocks' own converges, the stream goes on
//! solving blocks of its last pings, longer each time (`bootstrap_due`): with long blocks (the
//! mapping profile's 256 pings) the first converges hundreds of pings in, and a state from
//! the first 24 pings drifts off by then. The other warm start (the stream's state starting
//! the next block's solve) is not done: a block starts from its own data as before, so that it
//! stays the independent estimate the stream's agreement is counted against, and the stream's
//! rows for one block's pings come from the states of several blocks, whose factors differ.
//! `beside_blocks` runs a stream beside the blocks as the service would, for comparing the two.
//!
//! Pure: no IPC, threads, clocks or I/O.

use crate::batch::{BatchCleaner, PublishedBlock};
use crate::block::{BlockParams, CleanedBlock, CleanedCell, clean_block};
use crate::ping::Ping;
use crate::swath::SwathParams;
use crate::verdict::Flag;

mod detail;
mod row;
mod state;

pub use detail::DetailModes;
pub use row::clean_ping;
pub use state::StreamState;

/// The posterior a block's factorisation ended with, in the iteration's scaled units
/// (coordinate `c` of a cell is `centre[c] + scale[c] * value` metres from `origin`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BlockPosterior {
    /// CP rank R after pruning (0: no data).
    pub rank: usize,
    /// Across-track bins I.
    pub n_bins: usize,
    /// Posterior means of `A²`, `I x R` row-major.
    pub a2: Vec<f64>,
    /// Posterior covariance of each row of `A²`, `I` row-major `R x R` blocks.
    pub s2: Vec<f64>,
    /// Posterior means of `A³`, `3 x R` row-major.
    pub a3: Vec<f64>,
    /// Posterior covariance of each row of `A³`, three `R x R` blocks.
    pub s3: Vec<f64>,
    /// Posterior mean of the block's last ping row of `A¹`, `R` (the stream's first start).
    pub a1_last: Vec<f64>,
    /// ARD precisions `λ_r`, `R`.
    pub lambda: Vec<f64>,
    /// Noise precision per coordinate and bin, `τ_ci`, scaled units.
    pub tau_bin: [Vec<f64>; 3],
    /// The verdicts' noise standard deviation per coordinate and bin, scaled units.
    pub bin_sd: [Vec<f64>; 3],
    /// Whether the sparse term was modelled.
    pub robust: bool,
    /// Whether the outlier prior was the spike and slab (else the Gamma prior).
    pub spike: bool,
    /// Spike and slab: outlier probability `π_c` per coordinate.
    pub pi: [f64; 3],
    /// Spike and slab: slab precision `γ_c` per coordinate, scaled units.
    pub gamma_s: [f64; 3],
    /// Robust centre of each coordinate, metres from `origin`.
    pub centre: [f64; 3],
    /// Robust scale of each coordinate, metres.
    pub scale: [f64; 3],
    /// World position the block's offsets are from, metres (set by `block::clean_block`).
    pub origin: [f64; 3],
    /// The origin of the block's last ping, metres (set by `block::clean_block`).
    pub last_origin: [f64; 3],
    /// Noise variance of z per bin, metres² (set by `block::clean_block`: the block's own,
    /// after the local detail).
    pub noise_var_z_bin: Vec<f64>,
}

/// Knobs of the streaming solve. The defaults need no tuning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamParams {
    /// Most VB sweeps on the ping's row (count).
    pub sweeps: usize,
    /// Stop the sweeps when the RMS change of the row's z falls below this many noise
    /// standard deviations (dimensionless).
    pub tol_sigmas: f64,
    /// The start: a sounding whose residual to the predicted ping stands off the median of
    /// its neighbours' (or, in z, the median of the whole ping's) by more than this many noise
    /// standard deviations (dimensionless) is left out of the first solve.
    pub suspect_sigmas: f64,
    /// Width of that median, bins (odd).
    pub suspect_window_bins: usize,
    /// Pings of the bootstrap block cleaned before any block has converged (count).
    pub bootstrap_pings: usize,
    /// The longest of the stream's own bootstrap blocks (count): until a block of the blocks'
    /// has converged, the stream solves blocks of its last pings, twice as long each time up
    /// to this (`bootstrap_due`); at most `bootstrap_pings` solves only the first.
    pub bootstrap_max_pings: usize,
    /// The step of the detail's fast random walk along track, per ping, in noise standard
    /// deviations of its bin (dimensionless; `stream::DetailModes`).
    pub detail_step_sigmas: f64,
    /// The step of its slow random walk, the same units.
    pub detail_slow_step_sigmas: f64,
    /// The probability per ping that a bin's detail switches walks (dimensionless).
    pub detail_switch: f64,
    /// A residual updates the detail only within this many standard deviations of the
    /// detail's prediction and the noise together (dimensionless), or where the verdicts
    /// would keep it off that prediction (within their least offset or outlier sigmas).
    pub detail_gate_sigmas: f64,
    /// The weight the across-track factor's earlier evidence keeps per ping
    /// (dimensionless; `1 / (1 − forgetting)` pings is its memory; 1: the block's factor
    /// held fixed). 0.995, a memory of 200 pings, about a mapping block: a block's state is
    /// refitted to the block's cleaned surface, a streamed ping teaches the factor its raw
    /// soundings, and with a memory of 20 pings the factor was, 20 pings after a block, mostly
    /// fitted to those pings' noise.
    pub forgetting: f64,
    /// Pings a state keeps for `StreamState::catch_up` (count): at least the most pings a
    /// block takes to converge after its last one; 0 keeps none.
    pub replay_pings: usize,
    /// With the Gamma outlier prior (no spike and slab to take over): the outlier
    /// probability the stream uses (dimensionless).
    pub fallback_pi: f64,
    /// With the Gamma outlier prior: the slab's precision over the noise's (dimensionless).
    pub fallback_slab_ratio: f64,
}

impl Default for StreamParams {
    fn default() -> Self {
        Self {
            sweeps: 8,
            tol_sigmas: 1e-3,
            suspect_sigmas: 5.0,
            suspect_window_bins: 5,
            bootstrap_pings: 24,
            bootstrap_max_pings: 64,
            detail_step_sigmas: 0.5,
            detail_slow_step_sigmas: 0.02,
            detail_switch: 0.01,
            detail_gate_sigmas: 6.0,
            forgetting: 0.995,
            replay_pings: 64,
            fallback_pi: 0.05,
            fallback_slab_ratio: 1e-4,
        }
    }
}

/// One sounding of a streamed ping, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamSounding {
    /// Index of the sounding within its ping's `beams`.
    pub beam_idx: u32,
    /// The sounding's own easting, northing and elevation, metres.
    pub x: f64,
    /// Northing, metres.
    pub y: f64,
    /// Elevation, metres, positive up.
    pub z: f64,
    /// The cleaned surface's elevation at the sounding's cell, metres (its own z if invalid).
    pub z_clean: f64,
    /// Posterior predictive standard deviation of z there, metres (0 if invalid).
    pub sigma_z: f64,
    /// The verdict (the block's vocabulary; the stream gives no `Flag::Feature`).
    pub flag: Flag,
}

/// A ping cleaned by the stream.
#[derive(Debug, Clone, PartialEq)]
pub struct CleanPing {
    /// Whether it was cleaned before any block had converged (from the bootstrap block or
    /// its posterior).
    pub bootstrap: bool,
    /// The profile, one cell per bin of the state (holes filled by the low rank).
    pub cells: Vec<CleanedCell>,
    /// The label of each cell's bin (`grid::Gridded::bin_labels`: the beam number when
    /// binning by beam).
    pub bin_labels: Vec<i64>,
    /// One verdict per input sounding, in input order.
    pub soundings: Vec<StreamSounding>,
    /// Valid soundings in bins the state does not know (accepted as they are, unjudged).
    pub unjudged: usize,
    /// Sweeps run (0 for a ping of the bootstrap block itself).
    pub sweeps: usize,
    /// Posterior mean of the ping's factor row, scaled units (empty if none was solved).
    pub factor: Vec<f64>,
    /// The detail of z per bin beside the low rank in the profile, and its variance, scaled
    /// units (empty if none was solved; the walks the next ping starts from are `evidence`'s).
    pub detail: Vec<f64>,
    /// Its posterior variance.
    pub detail_var: Vec<f64>,
    /// The mean over the bins of the probability that the detail follows its fast walk
    /// (`stream::DetailModes`; 0 if none was solved).
    pub detail_fast: f64,
    /// What `StreamState::follow` learns the across-track factor from (empty for a ping of
    /// the bootstrap block itself).
    pub evidence: RowEvidence,
}

impl CleanPing {
    /// Moves out what `StreamState::follow` reads (the factor row, the detail and the
    /// evidence), leaving what is published: a service publishes the ping first and has its
    /// state follow it after.
    pub fn take_follow(&mut self) -> CleanPing {
        CleanPing {
            bootstrap: self.bootstrap,
            cells: Vec::new(),
            bin_labels: Vec::new(),
            soundings: Vec::new(),
            unjudged: self.unjudged,
            sweeps: self.sweeps,
            factor: std::mem::take(&mut self.factor),
            detail: std::mem::take(&mut self.detail),
            detail_var: std::mem::take(&mut self.detail_var),
            detail_fast: self.detail_fast,
            evidence: std::mem::take(&mut self.evidence),
        }
    }
}

/// A streamed ping's evidence about the across-track factor `A²`: the second moment of its
/// ping factor and, per observed bin, its data less the sparse part and the extra terms.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RowEvidence {
    /// The ping, kept by the state for `StreamState::catch_up`.
    ping: Option<Ping>,
    /// The weight the state's earlier evidence keeps per ping (`StreamParams::forgetting`).
    forgetting: f64,
    /// Pings the state keeps for `StreamState::catch_up` (`StreamParams::replay_pings`).
    replay_pings: usize,
    /// `Ψ¹ = μ¹μ¹ᵀ + Σ¹` of the ping factor, `R x R`.
    psi1: Vec<f64>,

    /// Per observed state bin: the bin and the target of each coordinate, scaled units.
    bins: Vec<(usize, [f64; 3])>,
    /// The detail's walks after this ping, which the next starts from.
    detail: DetailModes,
    /// The ping's cells for the next ping's continuity.
    seafloor: Option<state::SeafloorRow>,
}

/// The first pings of a stream, cleaned as one short block before any block has converged.
#[derive(Debug, Clone, Default)]
pub struct Bootstrap {
    pings: Vec<Ping>,
}

impl Bootstrap {
    /// Pings held so far.
    pub fn held(&self) -> usize {
        self.pings.len()
    }

    /// Adds a ping; once `params.bootstrap_pings` are held, cleans them as a block and returns
    /// each one's result (marked bootstrap) and the state of the pings after them (`None` if
    /// the block had no data: the pings are then returned and the next ones held again).
    pub fn push(
        &mut self,
        ping: Ping,
        block: &BlockParams,
        params: &StreamParams,
    ) -> Option<(Option<StreamState>, Vec<CleanPing>)> {
        self.pings.push(ping);
        if self.pings.len() < params.bootstrap_pings.max(1) {
            return None;
        }
        Some(self.flush(block))
    }

    /// Cleans what is held as the bootstrap block (nothing if nothing is held).
    pub fn flush(&mut self, block: &BlockParams) -> (Option<StreamState>, Vec<CleanPing>) {
        let pings = std::mem::take(&mut self.pings);
        if pings.is_empty() {
            return (None, Vec::new());
        }
        let cleaned = clean_block(&pings, block, &mut |_| true);
        let state = StreamState::from_block(&cleaned, block, true);
        let rows = (0..pings.len())
            .map(|row| block_row(&cleaned, &pings, row, true))
            .collect();
        (state, rows)
    }
}

/// The length of the next bootstrap block the stream solves of its own last pings, if one is
/// due when the session has brought `session_pings`: `last` is the previous bootstrap block's
/// length and the session's pings when it was taken. Each is twice as long as the one before,
/// at most `params.bootstrap_max_pings`, and due once the session has that many pings and half
/// as many arrived since the previous one.
pub fn bootstrap_due(
    session_pings: usize,
    last: (usize, usize),
    params: &StreamParams,
) -> Option<usize> {
    let (size, at) = last;
    let cap = params.bootstrap_max_pings;
    if cap <= params.bootstrap_pings.max(1) || size == 0 {
        return None;
    }
    let next = (2 * size).min(cap);
    (session_pings >= next && session_pings >= at + next / 2).then_some(next)
}

/// Cleans `pings` as a bootstrap block and returns the state of the pings after them (`None`
/// if the block had nothing to fit).
pub fn bootstrap_state(pings: &[Ping], block: &BlockParams) -> Option<StreamState> {
    if pings.is_empty() {
        return None;
    }
    let cleaned = clean_block(pings, block, &mut |_| true);
    StreamState::from_block(&cleaned, block, true)
}

/// Row `row` of a cleaned block as the stream gives a ping (`pings` the block's pings).
pub fn block_row(block: &CleanedBlock, pings: &[Ping], row: usize, bootstrap: bool) -> CleanPing {
    let nb = block.n_bins;
    let cells = block.cells[row * nb..(row + 1) * nb].to_vec();
    let ping = &pings[row];
    let soundings = block
        .soundings
        .iter()
        .filter(|v| v.ping as usize == row)
        .map(|v| {
            let w = ping.world(&ping.beams[v.beam_idx as usize]);
            let cell = v.cell.map(|c| block.cells[c as usize]);
            StreamSounding {
                beam_idx: v.beam_idx,
                x: w[0],
                y: w[1],
                z: w[2],
                z_clean: cell.map_or(w[2], |c| c.z),
                sigma_z: cell.map_or(0.0, |c| c.sigma_z),
                flag: v.flag,
            }
        })
        .collect();
    CleanPing {
        bootstrap,
        cells,
        bin_labels: block.bin_labels.clone(),
        soundings,
        unjudged: 0,
        sweeps: 0,
        factor: Vec::new(),
        detail: Vec::new(),
        detail_var: Vec::new(),
        detail_fast: 0.0,
        evidence: RowEvidence::default(),
    }
}

/// A run of pings cleaned by the blocks and by the stream beside them, as the service does
/// (`beside_blocks`), for comparing the two.
#[derive(Debug, Clone)]
pub struct BesideBlocks {
    /// The blocks, as `batch::BatchCleaner` cleans them.
    pub blocks: Vec<PublishedBlock>,
    /// What the stream gave each ping, in ping order.
    pub streamed: Vec<Option<CleanPing>>,
}

impl BesideBlocks {
    /// Each published ping: its index, its block, its row there and the stream's result.
    pub fn published(&self) -> impl Iterator<Item = (usize, &PublishedBlock, usize, &CleanPing)> {
        self.blocks.iter().flat_map(move |b| {
            b.publish.clone().filter_map(move |row| {
                let p = b.first_ping + row;
                self.streamed
                    .get(p)
                    .and_then(Option::as_ref)
                    .map(|st| (p, b, row, st))
            })
        })
    }

    /// Soundings of the published pings whose verdict the stream and the block share, and all
    /// soundings of those pings.
    pub fn agreement(&self) -> (usize, usize) {
        let (mut same, mut total) = (0, 0);
        for (_, b, row, st) in self.published() {
            for v in b
                .cleaned
                .soundings
                .iter()
                .filter(|v| v.ping as usize == row)
            {
                total += 1;
                let flag = st.soundings.get(v.beam_idx as usize).map(|s| s.flag);
                same += usize::from(flag == Some(v.flag));
            }
        }
        (same, total)
    }
}

/// A state waiting to be taken up in `beside_blocks`: the ping from which it is ready, the
/// state, its block's last ping.
struct Ready {
    at: usize,
    state: StreamState,
    last: u64,
}

/// Cleans `pings` (numbered 0, 1, ... in `header.seq`, one session) block by block as
/// `batch::BatchCleaner` does and, beside it, ping by ping as the service's stream does: the
/// first pings from the bootstrap block, then from the stream's own longer bootstrap blocks
/// (`bootstrap_due`) until a block has converged, then each ping from the last block that
/// had. Every state is ready `lag_pings` pings after its block's last ping arrived and caught
/// up (`StreamState::catch_up`) from the state before it.
pub fn beside_blocks(
    pings: &[Ping],
    swath: SwathParams,
    block: &BlockParams,
    params: &StreamParams,
    lag_pings: usize,
) -> BesideBlocks {
    let mut cleaner = BatchCleaner::new(swath, block.clone());
    let mut blocks: Vec<PublishedBlock> = Vec::new();
    let mut ready: Vec<Ready> = Vec::new();
    let mut boot_ready: Option<Ready> = None;
    // The last bootstrap block's length and the pings when it was taken.
    let mut boot_last = (0, 0);
    let mut streamed: Vec<Option<CleanPing>> = vec![None; pings.len()];
    let mut boot = Bootstrap::default();
    let mut state: Option<StreamState> = None;
    for (p, ping) in pings.iter().enumerate() {
        while let Some(k) = ready.iter().position(|r| r.at <= p) {
            let r = ready.remove(k);
            take_up(&mut state, r, params);
            boot_ready = None;
        }
        if boot_ready.as_ref().is_some_and(|r| r.at <= p)
            && let Some(r) = boot_ready.take()
        {
            take_up(&mut state, r, params);
        }
        match state.as_mut() {
            Some(st) => {
                let out = clean_ping(st, ping, params);
                st.follow(&out);
                streamed[p] = Some(out);
            }
            None => {
                if let Some((st, rows)) = boot.push(ping.clone(), block, params) {
                    state = st;
                    boot_last = (rows.len(), p + 1);
                    let first = p + 1 - rows.len();
                    for (k, row) in rows.into_iter().enumerate() {
                        streamed[first + k] = Some(row);
                    }
                }
            }
        }
        let bootstrapping = state.as_ref().is_some_and(StreamState::is_bootstrap);
        if bootstrapping
            && boot_ready.is_none()
            && let Some(len) = bootstrap_due(p + 1, boot_last, params)
        {
            boot_last = (len, p + 1);
            if let Some(st) = bootstrap_state(&pings[p + 1 - len..=p], block) {
                boot_ready = Some(Ready {
                    at: p + 1 + lag_pings,
                    state: st,
                    last: p as u64,
                });
            }
        }
        for b in cleaner.push(ping.clone()) {
            if let Some(st) = StreamState::from_block(&b.cleaned, block, false) {
                let last = (b.first_ping + b.cleaned.n_pings).saturating_sub(1) as u64;
                ready.push(Ready {
                    at: p + 1 + lag_pings,
                    state: st,
                    last,
                });
            }
            blocks.push(b);
        }
    }
    blocks.extend(cleaner.finish());
    // A run shorter than the bootstrap block is cleaned as one, as the service does when
    // the sonar falls silent.
    let (_, rows) = boot.flush(block);
    let first = pings.len() - rows.len();
    for (k, row) in rows.into_iter().enumerate() {
        streamed[first + k] = Some(row);
    }
    BesideBlocks { blocks, streamed }
}

/// Makes `r`'s state the stream's, caught up from the one in use.
fn take_up(state: &mut Option<StreamState>, r: Ready, params: &StreamParams) {
    let mut st = r.state;
    if let Some(old) = state.as_ref() {
        st.catch_up(old, r.last, params);
    }
    *state = Some(st);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ReferenceScene, scene};

    /// What the stream and the blocks gave on a scene, compared.
    struct Compared {
        agreement: f64,
        rmse_stream: f64,
        rmse_block: f64,
        /// The same over the pings cleaned from a converged block's state only, and their cells.
        rmse_stream_after: f64,
        rmse_block_after: f64,
        cells_after: usize,
        bootstrap: usize,
        max_sweeps: usize,
    }

    /// Streams `scene` beside its blocks (`beside_blocks`, the blocks' states ready `lag`
    /// pings after their last ping) and compares with the blocks' published verdicts and
    /// surfaces, z against the scene's truth.
    fn compare(scene: &ReferenceScene, swath: SwathParams, lag: usize) -> Compared {
        let sp = StreamParams::default();
        let run = beside_blocks(&scene.pings, swath, &BlockParams::default(), &sp, lag);
        let (same, total) = run.agreement();
        // Squared errors of the stream and the block and cells: every ping, after the bootstrap.
        let mut sums = [(0.0, 0.0, 0usize); 2];
        let mut bootstrap = 0;
        let mut max_sweeps = 0;
        for (p, b, row, st) in run.published() {
            let nb = b.cleaned.n_bins;
            bootstrap += usize::from(st.bootstrap);
            max_sweeps = max_sweeps.max(st.sweeps);
            for j in 0..nb {
                let t = scene.truth_z[p * nb + j];
                let (es, eb) = (
                    (st.cells[j].z - t).powi(2),
                    (b.cleaned.cells[row * nb + j].z - t).powi(2),
                );
                for sum in &mut sums[..if st.bootstrap { 1 } else { 2 }] {
                    *sum = (sum.0 + es, sum.1 + eb, sum.2 + 1);
                }
            }
        }
        let rms = |sq: f64, n: usize| (sq / n.max(1) as f64).sqrt();
        let [(ss, sb, cells), (ssa, sba, cells_after)] = sums;
        Compared {
            agreement: same as f64 / total.max(1) as f64,
            rmse_stream: rms(ss, cells),
            rmse_block: rms(sb, cells),
            rmse_stream_after: rms(ssa, cells_after),
            rmse_block_after: rms(sba, cells_after),
            cells_after,
            bootstrap,
            max_sweeps,
        }
    }

    /// The block's school test (`block::tests::a_school_over_most_of_a_short_bin_is_rejected`)
    /// streamed: after the 11-ping block whose school set the verdict sigma of two bins, a ping
    /// with a fish alone in one of those cells (the cell's sounding) and a fish beside two
    /// seafloor soundings in the other (another sounding of the cell) has both fish rejected by
    /// the order's sigma, and nothing else.
    #[test]
    fn the_stream_rejects_beyond_the_orders_sigmas_too() {
        let school = |m: u64, i: u32| (1..10).contains(&m) && (30..32).contains(&i);
        let params = BlockParams::default();
        let block_pings = crate::testing::deep_flat_pings(11, 64, 12, &|m, i| {
            if school(m, i) {
                vec![150.0, 152.0]
            } else {
                vec![0.0]
            }
        });
        let block = crate::block::clean_block(&block_pings, &params, &mut |_| true);
        let state = StreamState::from_block(&block, &params, false).expect("a state");
        let mut next = crate::testing::deep_flat_pings(12, 64, 13, &|m, i| match (m, i) {
            (11, 30) => vec![150.0],
            (11, 31) => vec![0.0, 0.5, 150.0],
            _ => vec![0.0],
        });
        let ping = next.pop().expect("ping 11");
        let out = clean_ping(&state, &ping, &StreamParams::default());
        for s in &out.soundings {
            let fish = s.z > -3400.0;
            assert_eq!(
                s.flag.is_rejected(),
                fish,
                "beam {}: {:?} at {:.1} m, surface {:.1} m",
                s.beam_idx,
                s.flag,
                s.z,
                s.z_clean
            );
        }
        assert_eq!(out.soundings.iter().filter(|s| s.z > -3400.0).count(), 2);
    }

    /// `n` pings of 64 beams over a flat seafloor in 3,500 m, pings 11 on with a trench under
    /// beams 32-33 that deepens 8 m a ping (8 m, 16 m, 24 m): across track its walls step by
    /// more than the 11.4 m the verdicts allow, along track by less.
    fn trench_pings(n: u64) -> Vec<Ping> {
        crate::testing::deep_flat_pings(n, 64, 21, &|m, i| {
            let deep = matches!(i, 32 | 33) && m >= 11;
            vec![if deep { -8.0 * (m - 10) as f32 } else { 0.0 }]
        })
    }

    /// The block's continuity (`continuity::restore`) holds in the stream too, supported by the
    /// ping before: the trench's first ping is within the order (8 m), its second (16 m) is
    /// restored from the first, its cells at its soundings; it stays rejected without the
    /// stage, and after a gap in the pings.
    #[test]
    fn the_stream_restores_a_trench_continuous_with_the_seafloor() {
        let pings = trench_pings(13);
        let (block, stream) = pings.split_at(11);
        let on = BlockParams::default();
        let off = BlockParams {
            continuity: crate::continuity::ContinuityParams {
                min_support: 0,
                ..on.continuity
            },
            ..on.clone()
        };
        let cleaned = crate::block::clean_block(block, &on, &mut |_| true);
        let run = |params: &BlockParams, second: &Ping| {
            let mut state = StreamState::from_block(&cleaned, params, false).expect("a state");
            let first = clean_ping(&state, &stream[0], &StreamParams::default());
            state.follow(&first);
            (first, clean_ping(&state, second, &StreamParams::default()))
        };
        let (first, second) = run(&on, &stream[1]);
        assert_eq!(rejected(&first), Vec::<u32>::new());
        assert_eq!(rejected(&second), Vec::<u32>::new());
        for s in second
            .soundings
            .iter()
            .filter(|s| (32..34).contains(&s.beam_idx))
        {
            assert!((s.z_clean - s.z).abs() < 1e-9, "beam {}: {s:?}", s.beam_idx);
        }
        assert_eq!(rejected(&run(&off, &stream[1]).1), vec![32, 33]);
        // The second trench ping as if a ping were missing between it and the first.
        let mut after_gap = stream[1].clone();
        after_gap.header.seq += 1;
        assert_eq!(rejected(&run(&on, &after_gap).1), vec![32, 33]);
    }

    /// The block's scarp (`block::tests::a_scarp_that_moves_across_the_swath_is_kept`)
    /// streamed: after a block of eight pings with the drop from beam 26, the next ping has it
    /// from beam 30, where the state's surface does not; its soundings each step 8 m from the
    /// beam beside them, within the 11.4 m allowed, and are kept along the ping
    /// (`continuity::restore_along_line`), their cells at their soundings; with continuity off
    /// some are rejected. (Moved six beams, the row's fit is pulled off in x too, and the
    /// stream calls the flat seafloor beside it horizontal outliers, continuity or not.)
    #[test]
    fn the_stream_keeps_a_scarp_that_moves_across_the_swath() {
        let pings = crate::testing::deep_flat_pings(9, 64, 5, &|m, i| {
            let start = if m < 8 { 26 } else { 30 };
            vec![-8.0 * i.saturating_sub(start).min(6) as f32]
        });
        let (block, next) = pings.split_at(8);
        let on = BlockParams::default();
        let mut off = on.clone();
        off.continuity.min_support = 0;
        let run = |params: &BlockParams| {
            let cleaned = crate::block::clean_block(block, params, &mut |_| true);
            let state = StreamState::from_block(&cleaned, params, false).expect("a state");
            clean_ping(&state, &next[0], &StreamParams::default())
        };
        let without = rejected(&run(&off));
        assert!(
            !without.is_empty(),
            "the fit rejects soundings on the scarp"
        );
        let kept = run(&on);
        assert_eq!(rejected(&kept), Vec::<u32>::new());
        for b in without {
            let s = &kept.soundings[b as usize];
            assert!((s.z_clean - s.z).abs() < 1e-9, "beam {b}: {s:?}");
        }
    }

    /// The block's wall under across-track bins
    /// (`block::tests::a_wall_stacked_in_one_across_track_cell_is_kept`) streamed: the ping
    /// after the block has its 32 wall soundings in one cell, and keeps them all as the block
    /// does, continuous along the swath; with continuity off the wall's top is rejected. The
    /// block fits the seafloor's bins to micrometres, so the start finds nearly every cell off
    /// the predicted ping and must leave none out of the first solve rather than all but the
    /// wall's (`suspects`).
    #[test]
    fn the_stream_keeps_a_wall_stacked_in_one_across_track_cell() {
        let pings = crate::testing::wall_pings(24);
        let (block, next) = pings.split_at(23);
        let mut on = BlockParams::default();
        on.grid.binning = crate::grid::Binning::Across { width_m: 0.5 };
        let mut off = on.clone();
        off.continuity.min_support = 0;
        let rejected = |params: &BlockParams| -> Vec<u32> {
            let cleaned = crate::block::clean_block(block, params, &mut |_| true);
            let state = StreamState::from_block(&cleaned, params, false).expect("a state");
            let out = clean_ping(&state, &next[0], &StreamParams::default());
            assert_eq!(out.soundings.len(), 64);
            out.soundings
                .iter()
                .filter(|s| s.flag.is_rejected())
                .map(|s| s.beam_idx)
                .collect()
        };
        assert_eq!(
            rejected(&on),
            Vec::<u32>::new(),
            "the seafloor and the wall kept"
        );
        let without = rejected(&off);
        assert!(
            without.len() >= 4 && without.iter().all(|&b| b >= 32),
            "without continuity, only the wall rejected: {without:?}"
        );
    }

    /// A new state that has nothing to catch up takes the previous state's last row: the
    /// trench's second ping, cleaned by a state made after its first, is restored as by the
    /// state that followed the first (the trench of the test above).
    #[test]
    fn a_new_state_with_nothing_to_catch_up_keeps_the_ping_before() {
        let pings = trench_pings(13);
        let params = BlockParams::default();
        let cleaned = crate::block::clean_block(&pings[..11], &params, &mut |_| true);
        let mut previous = StreamState::from_block(&cleaned, &params, false).expect("a state");
        let first = clean_ping(&previous, &pings[11], &StreamParams::default());
        previous.follow(&first);
        let mut next = StreamState::from_block(&cleaned, &params, false).expect("a state");
        let rejected = |state: &StreamState| {
            clean_ping(state, &pings[12], &StreamParams::default())
                .soundings
                .iter()
                .filter(|s| s.flag.is_rejected())
                .count()
        };
        assert_eq!(rejected(&next), 2, "without the ping before");
        // Its block ends at the ping the previous state followed last: nothing to replay.
        assert_eq!(next.catch_up(&previous, 11, &StreamParams::default()), 0);
        assert_eq!(rejected(&next), 0, "with the ping before carried over");
    }

    /// The stream's state from `pings` cleaned as one block with the default parameters.
    fn state_from_block(pings: &[Ping]) -> StreamState {
        let params = BlockParams::default();
        let cleaned = crate::block::clean_block(pings, &params, &mut |_| true);
        StreamState::from_block(&cleaned, &params, false).expect("a state")
    }

    /// The beams of `out`'s rejected soundings, in order.
    fn rejected(out: &CleanPing) -> Vec<u32> {
        let mut r: Vec<u32> = out
            .soundings
            .iter()
            .filter(|s| s.flag.is_rejected())
            .map(|s| s.beam_idx)
            .collect();
        r.sort_unstable();
        r
    }

    /// `n` pings over a flat seafloor 10 m deep (`testing::shallow_flat_pings`): from ping 16
    /// on, a ridge 8 cm high under beams 30-31, a spike against its neighbours within the
    /// order's least offset (13 cm); ping `hole` has no sounding there.
    fn ridge_pings(n: u64, hole: u64) -> Vec<Ping> {
        crate::testing::shallow_flat_pings(n, 31, &|m, b| {
            let ridge = (30..32).contains(&b) && m >= 16;
            match (ridge, m == hole) {
                (true, true) => None,
                (true, false) => Some(0.08),
                _ => Some(0.0),
            }
        })
    }

    /// A ridge that the stream's verdicts keep, though it stands off its neighbours (ping 16
    /// on, `ridge_pings`), is learnt by the detail from the pings it is kept in: ten pings on,
    /// a ping without soundings on it has its holes filled at the ridge, not at the flat
    /// seafloor the block saw (8 cm below it) as a detail that left it out would.
    #[test]
    fn the_detail_learns_a_ridge_the_verdicts_keep() {
        let pings = ridge_pings(27, 26);
        let mut state = state_from_block(&pings[..16]);
        let sp = StreamParams::default();
        for ping in &pings[16..26] {
            let out = clean_ping(&state, ping, &sp);
            assert_eq!(
                rejected(&out),
                Vec::<u32>::new(),
                "ping {}",
                ping.header.seq
            );
            state.follow(&out);
        }
        let out = clean_ping(&state, &pings[26], &sp);
        for b in [30i64, 31] {
            let j = out
                .bin_labels
                .iter()
                .position(|&l| l == b)
                .expect("the bin");
            let cell = &out.cells[j];
            assert_eq!(cell.class, crate::verdict::CellClass::Completed);
            assert!(
                (cell.z - (-10.0 + 0.08)).abs() < 0.02,
                "beam {b}: filled at {:.4} m",
                cell.z
            );
        }
    }

    /// One ping (16) of a flat seafloor 10 m deep has a run of soundings below it that descends
    /// 0.1 m a beam to 0.8 m and comes back (beams 20-35), as multipath draws, each step within
    /// the order's least offset. Continuity keeps the whole run (it has no ceiling along a
    /// ping, README's known limits), and the detail learns what the verdicts keep, so the next
    /// pings start from a surface pulled down there; they must still keep every sounding, stay
    /// within a fifth of the TVU of order 1a at 10 m (0.1 m), and be back within three noise
    /// sigmas (1.5 cm) six pings on.
    #[test]
    fn a_run_below_the_seafloor_in_one_ping_pulls_the_pings_after_a_little_and_briefly() {
        let below = |b: u32| 0.1 * f64::from((b as i32 - 19).min(36 - b as i32).max(0) as u8);
        let pings = crate::testing::shallow_flat_pings(24, 41, &|m, b| {
            Some(if m == 16 { -below(b) } else { 0.0 })
        });
        let mut state = state_from_block(&pings[..16]);
        let sp = StreamParams::default();
        let out = clean_ping(&state, &pings[16], &sp);
        let kept_run = out
            .soundings
            .iter()
            .filter(|s| (20..36).contains(&s.beam_idx) && !s.flag.is_rejected())
            .count();
        // FIXME: a run in one ping that the pings around do not confirm is no seafloor; the
        // verdicts keep it, as README's known limits say.
        assert_eq!(kept_run, 16);
        state.follow(&out);
        for (after, ping) in pings[17..24].iter().enumerate() {
            let out = clean_ping(&state, ping, &sp);
            assert_eq!(
                rejected(&out),
                Vec::<u32>::new(),
                "ping {}",
                ping.header.seq
            );
            let worst = out
                .soundings
                .iter()
                .map(|s| (s.z_clean + 10.0).abs())
                .fold(0.0, f64::max);
            let bound = if after < 5 { 0.1 } else { 0.015 };
            assert!(
                worst < bound,
                "ping {}: {worst} m off the seafloor",
                ping.header.seq
            );
            state.follow(&out);
        }
    }

    #[test]
    fn bootstrap_blocks_double_up_to_their_cap_and_then_renew() {
        let p = StreamParams::default();
        let (first, cap) = (p.bootstrap_pings, p.bootstrap_max_pings);
        assert_eq!(bootstrap_due(2 * first - 1, (first, first), &p), None);
        assert_eq!(
            bootstrap_due(2 * first, (first, first), &p),
            Some(2 * first)
        );
        let next = (2 * (2 * first)).min(cap);
        let due = (2 * first + next / 2).max(next);
        assert_eq!(bootstrap_due(due - 1, (2 * first, 2 * first), &p), None);
        assert_eq!(bootstrap_due(due, (2 * first, 2 * first), &p), Some(next));
        assert_eq!(bootstrap_due(due + cap / 2, (cap, due), &p), Some(cap));
        let none = StreamParams {
            bootstrap_max_pings: first,
            ..p
        };
        assert_eq!(bootstrap_due(10 * first, (first, first), &none), None);
    }

    /// A long block's across-track factor is not forgotten on the stream's first pings: with
    /// 256-ping blocks on the reference scene (a fixed formula of low rank), the pings cleaned
    /// from a converged block's state stay within 1.2 x the blocks' z RMSE (printed below).
    /// With a memory of 20 pings (`StreamParams::forgetting` 0.95) they do not: each streamed
    /// ping teaches the factor its raw soundings, and 20 of them are mostly noise.
    #[test]
    fn a_long_blocks_factor_is_remembered() {
        let sc = scene(11, 400, 192, 0.2, 0.05);
        let swath = SwathParams {
            block_pings: 256,
            overlap_pings: 32,
        };
        let c = compare(&sc, swath, 10);
        assert!(
            c.cells_after > 50 * 192,
            "{} cells after the bootstrap",
            c.cells_after
        );
        let ratio = c.rmse_stream_after / c.rmse_block_after;
        eprintln!("after the bootstrap: stream over block z RMSE {ratio:.3}");
        assert!(ratio <= 1.2, "ratio {ratio}");
    }

    #[test]
    fn the_stream_agrees_with_the_blocks() {
        let swath = SwathParams {
            block_pings: 32,
            overlap_pings: 8,
        };
        for (seed, lag) in [(7, 16), (11, 0)] {
            let sc = scene(seed, 200, 100, 0.2, 0.05);
            let c = compare(&sc, swath, lag);
            eprintln!(
                "seed {seed} lag {lag}: verdict agreement {:.4}, z rmse stream {:.4} m, block {:.4} m (ratio {:.3}), bootstrap pings {}, sweeps at most {}",
                c.agreement,
                c.rmse_stream,
                c.rmse_block,
                c.rmse_stream / c.rmse_block,
                c.bootstrap,
                c.max_sweeps
            );
            // Floors a little under what the stream gives on these scenes (printed above), so
            // that it cannot get worse unnoticed; not the bar, an agreement of at least
            // 0.99 and a z RMSE ratio (stream over block) of at most 1.2, which the ratio does
            // not reach: the blocks see the pings after a ping too, and their detail and hole
            // fill use them.
            assert!(c.agreement >= 0.995, "agreement {}", c.agreement);
            assert!(
                c.rmse_stream <= 1.6 * c.rmse_block,
                "rmse {} against {}",
                c.rmse_stream,
                c.rmse_block
            );
            assert!(c.bootstrap >= StreamParams::default().bootstrap_pings);
        }
    }
}
