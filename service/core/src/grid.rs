//! Tensorisation (paper section 3.2): a block of pings becomes an `M x I x 3` tensor of (x, y, z)
//! offsets with an observation mask, and every sounding keeps its link to its cell.
//!
//! Mode 1 is the ping, mode 2 the across-track bin, mode 3 the coordinate.
//! Bins come either from beam numbers (natural for multibeam data) or from the signed
//! across-track distance in bins of a fixed width (side-scan bathymetry, where the number of
//! soundings per ping varies). Several soundings in one cell are reduced to one value by a rule.
//! Invalid soundings (marked invalid by the sonar, non-finite or absurd) get no cell, so they
//! can never influence the fit.
//! Memory is proportional to the block's soundings and grid, never to the range of ping or beam
//! numbers: bins are the distinct beam numbers present, pings are the block's rows.

use crate::ping::Beam;
use crate::ping::Ping;

/// The largest across-track extent of one offset that is still physical, metres.
///
/// Sonar swaths are at most a few kilometres wide; anything beyond this is a corrupt value.
pub const MAX_OFFSET_M: f64 = 50_000.0;

/// The most bins one grid may have; a finer across-track width is coarsened to fit.
pub const MAX_BINS: usize = 8192;

/// How soundings are assigned to across-track bins.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Binning {
    /// One bin per distinct beam number present in the block.
    #[default]
    Beam,
    /// Bins of a fixed width over the across-track distance, metres.
    Across {
        /// Bin width, metres (positive).
        width_m: f64,
    },
    /// Bins over the across-track distance with a width picked from the data: the median
    /// spacing of neighbouring soundings within a ping.
    AcrossAuto,
}

/// How several soundings in one cell are reduced to the cell's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PickRule {
    /// The sounding with the median elevation (all three coordinates from it).
    #[default]
    Median,
    /// The paper's rule: x and y from the sounding nearest the bin centre, z from the lowest point.
    Paper,
}

/// Tensorisation knobs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GridParams {
    /// Across-track binning.
    pub binning: Binning,
    /// Reduction of several soundings per cell.
    pub pick: PickRule,
}

/// A block as a masked tensor, with the links from soundings to cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Gridded {
    /// Rows: the block's pings (M).
    pub n_pings: usize,
    /// Columns: across-track bins (I).
    pub n_bins: usize,
    /// World position that `values` are offsets from (the first valid sounding's ping origin).
    pub origin: [f64; 3],
    /// Cell values, `3 * M * I`, layout `[coordinate][ping][bin]`, offsets from `origin`, metres;
    /// zero where the mask is false.
    pub values: Vec<f64>,
    /// Observation mask, `M * I`, row-major by (ping, bin).
    pub mask: Vec<bool>,
    /// Soundings per cell, `M * I`.
    pub counts: Vec<u32>,
    /// For each input sounding (ping by ping, beam by beam), its cell's row-major index, or
    /// `None` if it was invalid.
    pub cell_of: Vec<Option<u32>>,
    /// For each cell, the input sounding whose elevation the cell holds (`u32::MAX` if empty).
    pub representative: Vec<u32>,
    /// Across-track bin width, metres (`None` for binning by beam number).
    pub bin_width_m: Option<f64>,
    /// A stable label per bin: the beam number when binning by beam, else the global
    /// across-track bin index `floor(across / width)`, the same in every block.
    pub bin_labels: Vec<i64>,
}

impl Gridded {
    /// The value of coordinate `c` at cell `(m, i)`.
    pub fn value(&self, c: usize, m: usize, i: usize) -> f64 {
        self.values[(c * self.n_pings + m) * self.n_bins + i]
    }

    /// Number of input soundings.
    pub fn n_soundings(&self) -> usize {
        self.cell_of.len()
    }

    /// Whether input sounding `s` shares its cell with another sounding.
    pub fn shares_cell(&self, s: usize) -> bool {
        self.cell_of[s].is_some_and(|c| self.counts[c as usize] > 1)
    }
}

/// Whether a sounding can enter the fit: not marked invalid by the sonar
/// (`ping::INVALID_QUALITY`), finite, and offsets within `MAX_OFFSET_M`.
pub fn is_valid(ping: &Ping, beam: &Beam) -> bool {
    if beam.quality == crate::ping::INVALID_QUALITY {
        return false;
    }
    let h = &ping.header;
    let finite = [h.origin_x_m, h.origin_y_m, h.origin_z_m]
        .iter()
        .all(|v| v.is_finite());
    let offsets = [beam.dx_m, beam.dy_m, beam.dz_m, beam.across_m];
    finite
        && offsets
            .iter()
            .all(|v| v.is_finite() && f64::from(v.abs()) <= MAX_OFFSET_M)
}

/// Tensorises a block (see the module docs).
pub fn tensorize(pings: &[Ping], params: &GridParams) -> Gridded {
    let n_pings = pings.len();
    let origin = pings
        .iter()
        .find(|p| p.beams.iter().any(|b| is_valid(p, b)))
        .map_or([0.0; 3], |p| {
            [
                p.header.origin_x_m,
                p.header.origin_y_m,
                p.header.origin_z_m,
            ]
        });
    let (bins, bin_width_m) = assign_bins(pings, params.binning);
    let n_bins = bins.n_bins.max(1);
    let mut bin_labels = bins.labels.clone();
    bin_labels.resize(n_bins, 0);
    let cells = CellMembers::new(pings, &bins, n_bins);
    let soundings = Soundings::new(pings, origin);
    let n_cells = n_pings * n_bins;
    let mut values = vec![0.0; 3 * n_cells];
    let mut mask = vec![false; n_cells];
    let mut representative = vec![u32::MAX; n_cells];
    let mut scratch: Vec<u32> = Vec::new();
    for cell in 0..n_cells {
        let list = cells.of(cell);
        let centre = || bins.centre(cell % n_bins);
        let Some((xy_from, z_from)) = soundings.pick(list, params.pick, centre, &mut scratch)
        else {
            continue;
        };
        let (m, i) = (cell / n_bins, cell % n_bins);
        let offs = &soundings.offs;
        values[m * n_bins + i] = offs[xy_from as usize][0];
        values[(n_pings + m) * n_bins + i] = offs[xy_from as usize][1];
        values[(2 * n_pings + m) * n_bins + i] = offs[z_from as usize][2];
        mask[cell] = true;
        representative[cell] = z_from;
    }
    Gridded {
        n_pings,
        n_bins,
        origin,
        values,
        mask,
        counts: cells.counts,
        cell_of: cells.cell_of,
        representative,
        bin_width_m,
        bin_labels,
    }
}

/// The soundings of each cell, grouped by a counting sort on the cell index.
struct CellMembers {
    /// Per sounding (input order), its cell or `None` if invalid.
    cell_of: Vec<Option<u32>>,
    /// Soundings per cell.
    counts: Vec<u32>,
    /// Cell `c`'s soundings are `members[start[c]..start[c + 1]]`, in input order.
    start: Vec<usize>,
    members: Vec<u32>,
}

impl CellMembers {
    fn new(pings: &[Ping], bins: &Bins, n_bins: usize) -> Self {
        let n_cells = pings.len() * n_bins;
        let n_soundings: usize = pings.iter().map(|p| p.beams.len()).sum();
        let mut cell_of = Vec::with_capacity(n_soundings);
        let mut counts = vec![0u32; n_cells];
        let mut k = 0;
        for (m, ping) in pings.iter().enumerate() {
            for _ in &ping.beams {
                let cell = bins.of[k].map(|i| (m * n_bins + i as usize) as u32);
                if let Some(c) = cell {
                    counts[c as usize] += 1;
                }
                cell_of.push(cell);
                k += 1;
            }
        }
        let mut start = vec![0usize; n_cells + 1];
        for c in 0..n_cells {
            start[c + 1] = start[c] + counts[c] as usize;
        }
        let mut fill = start.clone();
        let mut members = vec![0u32; start[n_cells]];
        for (s, cell) in cell_of.iter().enumerate() {
            if let Some(c) = cell {
                members[fill[*c as usize]] = s as u32;
                fill[*c as usize] += 1;
            }
        }
        Self {
            cell_of,
            counts,
            start,
            members,
        }
    }

    /// The soundings of `cell`.
    fn of(&self, cell: usize) -> &[u32] {
        &self.members[self.start[cell]..self.start[cell + 1]]
    }
}

/// Flat views of every sounding (input order): its world offsets from the grid's origin and
/// its across-track distance.
struct Soundings {
    offs: Vec<[f64; 3]>,
    across: Vec<f64>,
}

impl Soundings {
    fn new(pings: &[Ping], origin: [f64; 3]) -> Self {
        let n_soundings: usize = pings.iter().map(|p| p.beams.len()).sum();
        let mut offs = Vec::with_capacity(n_soundings);
        let mut across = Vec::with_capacity(n_soundings);
        for ping in pings {
            for b in &ping.beams {
                let w = ping.world(b);
                offs.push([w[0] - origin[0], w[1] - origin[1], w[2] - origin[2]]);
                across.push(f64::from(b.across_m));
            }
        }
        Self { offs, across }
    }

    /// The soundings a cell's `(x, y)` and `z` come from, by `rule`, among the cell's `list`
    /// (`None` when it has none); `centre` is the bin's across-track centre, if it has one, and
    /// `scratch` a buffer.
    fn pick(
        &self,
        list: &[u32],
        rule: PickRule,
        centre: impl Fn() -> Option<f64>,
        scratch: &mut Vec<u32>,
    ) -> Option<(u32, u32)> {
        if list.is_empty() {
            return None;
        }
        let offs = &self.offs;
        match rule {
            PickRule::Median => {
                scratch.clear();
                scratch.extend_from_slice(list);
                scratch.sort_by(|&a, &b| offs[a as usize][2].total_cmp(&offs[b as usize][2]));
                let med = scratch[(scratch.len() - 1) / 2];
                Some((med, med))
            }
            PickRule::Paper => {
                let centre = centre();
                let across = &self.across;
                let nearest = list.iter().copied().min_by(|&a, &b| {
                    let da = centre.map_or(0.0, |c| (across[a as usize] - c).abs());
                    let db = centre.map_or(0.0, |c| (across[b as usize] - c).abs());
                    da.total_cmp(&db)
                });
                let lowest = list
                    .iter()
                    .copied()
                    .min_by(|&a, &b| offs[a as usize][2].total_cmp(&offs[b as usize][2]));
                nearest.zip(lowest)
            }
        }
    }
}

/// The bin of every sounding, and how to find a bin's centre.
struct Bins {
    n_bins: usize,
    /// Per bin, its label (see `Gridded::bin_labels`).
    labels: Vec<i64>,
    /// Per sounding (input order), its bin or `None` if invalid.
    of: Vec<Option<u32>>,
    /// For across-track binning: the first bin's lower edge and the width.
    across: Option<(f64, f64)>,
}

impl Bins {
    fn centre(&self, bin: usize) -> Option<f64> {
        self.across
            .map(|(lo, width)| lo + (bin as f64 + 0.5) * width)
    }
}

fn assign_bins(pings: &[Ping], binning: Binning) -> (Bins, Option<f64>) {
    let valid: Vec<bool> = pings
        .iter()
        .flat_map(|p| p.beams.iter().map(move |b| is_valid(p, b)))
        .collect();
    match binning {
        Binning::Beam => {
            let mut ids: Vec<u32> = pings
                .iter()
                .flat_map(|p| p.beams.iter().map(|b| b.beam))
                .zip(&valid)
                .filter(|(_, v)| **v)
                .map(|(id, _)| id)
                .collect();
            ids.sort_unstable();
            ids.dedup();
            let of = pings
                .iter()
                .flat_map(|p| p.beams.iter().map(|b| b.beam))
                .zip(&valid)
                .map(|(id, v)| {
                    if *v {
                        ids.binary_search(&id).ok().map(|i| i as u32)
                    } else {
                        None
                    }
                })
                .collect();
            (
                Bins {
                    n_bins: ids.len(),
                    labels: ids.iter().map(|&id| i64::from(id)).collect(),
                    of,
                    across: None,
                },
                None,
            )
        }
        Binning::Across { width_m } => across_bins(pings, &valid, width_m),
        Binning::AcrossAuto => across_bins(pings, &valid, auto_width(pings, &valid)),
    }
}

/// The median spacing of across-track neighbours within a ping, over the block (1 m if unknown).
pub fn auto_width(pings: &[Ping], valid: &[bool]) -> f64 {
    let mut spacings = Vec::new();
    let mut k = 0;
    let mut row = Vec::new();
    for ping in pings {
        row.clear();
        for b in &ping.beams {
            if valid[k] {
                row.push(f64::from(b.across_m));
            }
            k += 1;
        }
        row.sort_by(f64::total_cmp);
        spacings.extend(row.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 0.0));
    }
    if spacings.is_empty() {
        return 1.0;
    }
    let mid = spacings.len() / 2;
    let (_, median, _) = spacings.select_nth_unstable_by(mid, f64::total_cmp);
    *median
}

fn across_bins(pings: &[Ping], valid: &[bool], width_m: f64) -> (Bins, Option<f64>) {
    let across: Vec<f64> = pings
        .iter()
        .flat_map(|p| p.beams.iter().map(|b| f64::from(b.across_m)))
        .collect();
    let (lo, hi) = across
        .iter()
        .zip(valid)
        .filter(|(_, v)| **v)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (a, _)| {
            (lo.min(*a), hi.max(*a))
        });
    if lo > hi {
        let of = vec![None; across.len()];
        return (
            Bins {
                n_bins: 0,
                labels: Vec::new(),
                of,
                across: None,
            },
            Some(width_m),
        );
    }
    let mut width = if width_m.is_finite() && width_m > 0.0 {
        width_m
    } else {
        1.0
    };
    if (hi - lo) / width >= MAX_BINS as f64 - 2.0 {
        width = (hi - lo) / (MAX_BINS as f64 - 2.0);
    }
    // Align the bins to multiples of the width so that blocks of one survey share bin edges.
    let first = (lo / width).floor();
    let lo = first * width;
    let n_bins = (((hi - lo) / width).floor() as usize + 1).min(MAX_BINS);
    let of = across
        .iter()
        .zip(valid)
        .map(|(a, v)| v.then(|| (((a - lo) / width).floor() as usize).min(n_bins - 1) as u32))
        .collect();
    (
        Bins {
            n_bins,
            labels: (0..n_bins).map(|k| first as i64 + k as i64).collect(),
            of,
            across: Some((lo, width)),
        },
        Some(width),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ping::{beam, header};

    fn ping(seq: u64, beams: Vec<Beam>) -> Ping {
        Ping::new(header(1, seq, seq, [1000.0, 2000.0, 0.0]), beams)
    }

    #[test]
    fn beam_binning_maps_distinct_numbers() {
        let pings = vec![
            ping(
                0,
                vec![
                    beam(5, 0.0, [0.0, 0.0, -10.0]),
                    beam(1_000_000, 1.0, [1.0, 0.0, -11.0]),
                ],
            ),
            ping(1, vec![beam(5, 0.0, [0.0, 1.0, -12.0])]),
        ];
        let g = tensorize(&pings, &GridParams::default());
        assert_eq!((g.n_pings, g.n_bins), (2, 2));
        assert_eq!(g.mask, vec![true, true, true, false]);
        assert_eq!(g.cell_of, vec![Some(0), Some(1), Some(2)]);
        assert_eq!(g.bin_labels, vec![5, 1_000_000]);
        assert_eq!(g.value(2, 1, 0), -12.0);
        assert_eq!(g.value(1, 1, 0), 1.0);
    }

    #[test]
    fn invalid_soundings_get_no_cell() {
        let pings = vec![ping(
            0,
            vec![
                beam(0, 0.0, [0.0, 0.0, f32::NAN]),
                beam(1, 1.0, [1.0, 0.0, 1.0e9]),
                beam(2, 2.0, [2.0, 0.0, -10.0]),
                Beam {
                    quality: crate::ping::INVALID_QUALITY,
                    ..beam(3, 3.0, [3.0, 0.0, -10.0])
                },
            ],
        )];
        let g = tensorize(&pings, &GridParams::default());
        assert_eq!(g.cell_of, vec![None, None, Some(0), None]);
        assert_eq!(g.n_bins, 1);
    }

    #[test]
    fn median_and_paper_rules() {
        let beams = vec![
            beam(0, 0.25, [0.25, 0.0, -10.0]),
            beam(1, 0.75, [0.75, 0.0, -30.0]),
            beam(2, 0.5, [0.5, 0.0, -11.0]),
        ];
        let pings = vec![ping(0, beams)];
        let median = tensorize(
            &pings,
            &GridParams {
                binning: Binning::Across { width_m: 2.0 },
                pick: PickRule::Median,
            },
        );
        assert_eq!(median.n_bins, 1);
        assert_eq!(median.value(2, 0, 0), -11.0);
        assert_eq!(median.representative[0], 2);
        let paper = tensorize(
            &pings,
            &GridParams {
                binning: Binning::Across { width_m: 2.0 },
                pick: PickRule::Paper,
            },
        );
        // Bins are aligned to the width: the centre is 1.0, nearest is the sounding at 0.75; lowest is -30.
        assert_eq!(paper.value(0, 0, 0), 0.75);
        assert_eq!(paper.value(2, 0, 0), -30.0);
        assert_eq!(paper.counts[0], 3);
    }

    #[test]
    fn auto_width_is_the_typical_spacing() {
        let beams: Vec<Beam> = (0..11)
            .map(|k| beam(k, k as f32 * 0.5 - 2.5, [k as f32 * 0.5, 0.0, -10.0]))
            .collect();
        let pings = vec![ping(0, beams)];
        let g = tensorize(
            &pings,
            &GridParams {
                binning: Binning::AcrossAuto,
                pick: PickRule::Median,
            },
        );
        assert_eq!(g.bin_width_m, Some(0.5));
        assert_eq!(g.n_bins, 11);
        assert_eq!(g.bin_labels, (-5..=5).collect::<Vec<i64>>());
        assert!(g.mask.iter().all(|&m| m));
    }

    #[test]
    fn degenerate_blocks_do_not_panic() {
        let empty = tensorize(&[], &GridParams::default());
        assert_eq!(empty.n_pings, 0);
        let no_beams = tensorize(&[ping(0, vec![])], &GridParams::default());
        assert_eq!((no_beams.n_pings, no_beams.n_bins), (1, 1));
        assert_eq!(no_beams.mask, vec![false]);
    }
}
