//! swathclean's file formats: soundings files in (CSV, LAS; Kongsberg `.all` and `.kmall`,
//! GSF in `sonar`) and out, turned into the core's pings. Bytes in, pings out; no IPC, no threads.
//!
//! `Soundings` is the columnar form of an input file and `to_pings` groups it into pings, so
//! that a file is cleaned through exactly the code path of the onboard service.
#![warn(missing_docs)]

pub mod csv;
pub mod las;
pub mod sonar;

use swathclean_core::ping::{Ping, beam as make_beam, header};
use swathclean_core::stats;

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

/// Holding a file's soundings needs more memory than can be allocated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "holding {soundings} soundings needs {} MiB more memory, which cannot be allocated here: clean the file in parts (split it by ping or by time)",
    .bytes.div_ceil(1 << 20)
)]
pub struct SoundingsAllocError {
    /// How many soundings the buffer was for.
    pub soundings: usize,
    /// The bytes that could not be allocated (saturated), bytes.
    pub bytes: u64,
}

/// Makes room for `additional` more elements in `v` without aborting the process when the
/// memory is not there (`Vec::try_reserve_exact`); `soundings` is what the error names.
pub fn try_reserve<T>(
    v: &mut Vec<T>,
    additional: usize,
    soundings: usize,
) -> Result<(), SoundingsAllocError> {
    v.try_reserve_exact(additional)
        .map_err(|_| SoundingsAllocError {
            soundings,
            bytes: (additional as u64).saturating_mul(std::mem::size_of::<T>() as u64),
        })
}

/// An empty vector with room for `n` elements, or the error naming `n` soundings.
pub fn try_with_capacity<T>(n: usize) -> Result<Vec<T>, SoundingsAllocError> {
    let mut v = Vec::new();
    try_reserve(&mut v, n, n)?;
    Ok(v)
}

impl Soundings {
    /// Makes room for one more sounding in every column, growing them by doubling (at least
    /// 4096 soundings), without aborting when the memory is not there.
    pub fn try_grow(&mut self) -> Result<(), SoundingsAllocError> {
        if self.ping.len() < self.ping.capacity() {
            return Ok(());
        }
        let more = self.len().max(4096);
        let total = self.len().saturating_add(more);
        try_reserve(&mut self.ping, more, total)?;
        try_reserve(&mut self.beam, more, total)?;
        try_reserve(&mut self.xyz, more, total)?;
        try_reserve(&mut self.across, more, total)?;
        try_reserve(&mut self.intensity, more, total)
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
            *o = stats::upper_median_in_place(&mut vals);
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
/// The buffers that grow with the file (the sort order, the rows, each ping's beams) are
/// allocated fallibly.
pub fn to_pings(s: &Soundings) -> Result<FilePings, SoundingsAllocError> {
    let mut order: Vec<usize> = try_with_capacity(s.len())?;
    order.extend(0..s.len());
    order.sort_by_key(|&r| s.ping[r]);
    let mut pings = Vec::new();
    let mut ping_ids = Vec::new();
    let mut row_of = try_with_capacity(s.len())?;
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
        let mut beams = try_with_capacity(rows.len())?;
        beams.extend(rows.iter().zip(&across).map(|(&r, &a)| {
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
        }));
        let seq = pings.len() as u64;
        pings.push(Ping::new(header(1, seq, seq, origin), beams));
        ping_ids.push(id);
        row_of.extend_from_slice(rows);
        start = end;
    }
    Ok(FilePings {
        pings,
        ping_ids,
        row_of,
    })
}
