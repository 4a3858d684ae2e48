//! The batch interface: `swathclean clean` cleans a file of soundings through exactly the code
//! path of the onboard service (the swath assembler cuts the same blocks, `block::clean_block`
//! cleans them), for evaluation and post-mission work (DESIGN.md section 7).
//!
//! Reading and writing are separate from the cleaning: `Soundings` is the columnar form of an
//! input file, `to_pings` turns it into pings, `clean_pings` cleans them block by block.

pub mod command;
pub mod csv;
pub mod las;

use crate::block::{BlockParams, CleanedBlock, FeatureLedger, FeatureReport, clean_block};
use crate::swath::{Assembler, SwathParams};
use shared::ping::{Ping, beam as make_beam, header};
use shared::verdict::{CellClass, Flag};

/// The vertical convention of an input, kept for its outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Vertical {
    /// `z`, elevation, positive up.
    #[default]
    Elevation,
    /// `depth`, positive down.
    Depth,
}

/// Soundings of an input file, column by column, in file order. Elevations are positive up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Soundings {
    /// The input's vertical convention.
    pub vertical: Vertical,
    /// Ping identifier per sounding (any non-negative integers, sparse allowed).
    pub ping: Vec<u64>,
    /// Beam identifier per sounding.
    pub beam: Vec<u32>,
    /// World position per sounding (easting, northing, elevation), metres.
    pub xyz: Vec<[f64; 3]>,
    /// Signed across-track distance per sounding, metres, if the input has it.
    pub across: Vec<Option<f64>>,
    /// Intensity per sounding (0 if the input has none).
    pub intensity: Vec<f64>,
}

impl Soundings {
    /// Number of soundings.
    pub fn len(&self) -> usize {
        self.ping.len()
    }

    /// Whether there are no soundings.
    pub fn is_empty(&self) -> bool {
        self.ping.is_empty()
    }
}

/// Pings built from a file's soundings.
#[derive(Debug, Clone)]
pub struct FilePings {
    /// The pings, ordered by ping identifier.
    pub pings: Vec<Ping>,
    /// The file's ping identifier of each ping.
    pub ping_ids: Vec<u64>,
    /// For each beam of each ping (ping by ping, beam by beam), its row in the input.
    pub row_of: Vec<usize>,
}

/// The per-coordinate median of the finite values of `rows`, 0 where there is none.
fn median_origin(xyz: &[[f64; 3]], rows: &[usize]) -> [f64; 3] {
    let mut origin = [0.0; 3];
    let mut vals = Vec::with_capacity(rows.len());
    for (c, o) in origin.iter_mut().enumerate() {
        vals.clear();
        vals.extend(rows.iter().map(|&r| xyz[r][c]).filter(|v| v.is_finite()));
        if !vals.is_empty() {
            let mid = vals.len() / 2;
            let (_, m, _) = vals.select_nth_unstable_by(mid, f64::total_cmp);
            *o = *m;
        }
    }
    origin
}

/// Across-track distances of one ping's soundings when the input has none: the projection on
/// the principal horizontal axis of the ping, signed so that it grows with the beam number.
fn derived_across(s: &Soundings, rows: &[usize], origin: [f64; 3]) -> Vec<f64> {
    let pts: Vec<(f64, f64, f64)> = rows
        .iter()
        .map(|&r| {
            (
                s.xyz[r][0] - origin[0],
                s.xyz[r][1] - origin[1],
                f64::from(s.beam[r]),
            )
        })
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.0.abs() < 1e7 && p.1.abs() < 1e7)
        .collect();
    if pts.len() < 2 {
        return vec![0.0; rows.len()];
    }
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in &pts {
        let (dx, dy) = (p.0 - mx, p.1 - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    // Principal axis of the 2 x 2 covariance.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (mut ux, mut uy) = (angle.cos(), angle.sin());
    let mb = pts.iter().map(|p| p.2).sum::<f64>() / n;
    let corr: f64 = pts
        .iter()
        .map(|p| ((p.0 - mx) * ux + (p.1 - my) * uy) * (p.2 - mb))
        .sum();
    if corr < 0.0 {
        ux = -ux;
        uy = -uy;
    }
    rows.iter()
        .map(|&r| (s.xyz[r][0] - origin[0] - mx) * ux + (s.xyz[r][1] - origin[1] - my) * uy)
        .collect()
}

/// Groups soundings into pings by ping identifier (any order and sparsity in the file; memory
/// is proportional to the soundings, not to the identifiers' range). Each ping's origin is the
/// median of its soundings, so one absurd sounding cannot spoil its neighbours' offsets.
pub fn to_pings(s: &Soundings) -> FilePings {
    let mut order: Vec<usize> = (0..s.len()).collect();
    order.sort_by_key(|&r| s.ping[r]);
    let mut pings = Vec::new();
    let mut ping_ids = Vec::new();
    let mut row_of = Vec::with_capacity(s.len());
    let mut start = 0;
    while start < order.len() {
        let id = s.ping[order[start]];
        let end = start + order[start..].partition_point(|&r| s.ping[r] == id);
        let rows = &order[start..end];
        let origin = median_origin(&s.xyz, rows);
        let across: Vec<f64> = if rows.iter().all(|&r| s.across[r].is_some()) {
            rows.iter().map(|&r| s.across[r].unwrap_or(0.0)).collect()
        } else {
            derived_across(s, rows, origin)
        };
        let beams = rows
            .iter()
            .zip(&across)
            .map(|(&r, &a)| {
                let p = s.xyz[r];
                let mut b = make_beam(
                    s.beam[r],
                    a as f32,
                    [
                        (p[0] - origin[0]) as f32,
                        (p[1] - origin[1]) as f32,
                        (p[2] - origin[2]) as f32,
                    ],
                );
                b.intensity = s.intensity[r] as f32;
                b
            })
            .collect();
        let seq = pings.len() as u64;
        pings.push(Ping::new(header(1, seq, seq, origin), beams));
        ping_ids.push(id);
        row_of.extend_from_slice(rows);
        start = end;
    }
    FilePings {
        pings,
        ping_ids,
        row_of,
    }
}

/// One block's published part, as the batch command keeps it.
#[derive(Debug, Clone)]
pub struct PublishedBlock {
    /// Index of the block's first ping within all pings.
    pub first_ping: usize,
    /// Rows of the block that are published (relative to the block).
    pub publish: std::ops::Range<usize>,
    /// The cleaned block.
    pub cleaned: CleanedBlock,
}

/// Cleans `pings` block by block as the onboard service does; `progress(done, total)` is called
/// after each block with pings published so far.
pub fn clean_pings(
    pings: &[Ping],
    swath: SwathParams,
    params: &BlockParams,
    progress: &mut dyn FnMut(usize, usize),
) -> Vec<PublishedBlock> {
    let mut asm = Assembler::new(swath);
    let mut out = Vec::new();
    let mut done = 0usize;
    let mut handle = |block: crate::swath::Block, out: &mut Vec<PublishedBlock>| {
        // `to_pings` numbers the pings 0, 1, ... so a ping's sequence number is its index.
        let first_ping = block.pings[0].header.seq as usize;
        let cleaned = clean_block(&block.pings, params, &mut |_| true);
        done += block.publish.len();
        progress(done, pings.len());
        out.push(PublishedBlock {
            first_ping,
            publish: block.publish,
            cleaned,
        });
    };
    for ping in pings {
        for block in asm.push(ping.clone()) {
            handle(block, &mut out);
        }
    }
    if let Some(block) = asm.flush() {
        handle(block, &mut out);
    }
    out
}

/// Every block's feature candidates, each once (`block::FeatureLedger`, as the service logs
/// them), with the input's ping identifier of its top, in block order. Its `cells` are all of
/// its block's, published or not.
pub fn features(blocks: &[PublishedBlock], ping_ids: &[u64]) -> Vec<(u64, FeatureReport)> {
    let mut ledger = FeatureLedger::default();
    let mut out = Vec::new();
    for b in blocks {
        let start = b.first_ping as u64;
        let span = start..start + b.cleaned.n_pings as u64;
        for f in ledger.admit(&b.cleaned.features, 0, span, &b.publish) {
            out.push((ping_ids[b.first_ping + f.ping], f));
        }
    }
    out
}

/// Counts per flag and per class over the published part of every block.
pub fn totals(blocks: &[PublishedBlock]) -> ([usize; 6], [usize; 4]) {
    let mut flags = [0; 6];
    let mut classes = [0; 4];
    for b in blocks {
        let nb = b.cleaned.n_bins;
        for row in b.publish.clone() {
            for cell in &b.cleaned.cells[row * nb..(row + 1) * nb] {
                classes[cell.class as usize] += 1;
            }
        }
        for v in &b.cleaned.soundings {
            if b.publish.contains(&(v.ping as usize)) {
                flags[v.flag as usize] += 1;
            }
        }
    }
    (flags, classes)
}

/// Names of the flags, in code order, for summaries.
pub fn flag_names() -> [&'static str; 6] {
    Flag::ALL.map(Flag::name)
}

/// Names of the classes, in code order, for summaries.
pub fn class_names() -> [&'static str; 4] {
    CellClass::ALL.map(CellClass::name)
}
