//! Test scenes built from formulas, shared by the unit tests and the benchmarks of this crate.
//!
//! The reference scene is DESIGN.md section 6's: 200 x 100 x 3, x = i m, y = m m, a smooth
//! analytic seafloor, N(0, 0.05²) noise on z, 20 % of cells missing, 5 % of the observed z
//! gross outliers of ±U(5, 40) m.

use crate::ping::{Ping, beam, header};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

/// A scene with its truth.
#[derive(Debug, Clone)]
pub struct ReferenceScene {
    /// One ping per row.
    pub pings: Vec<Ping>,
    /// True seafloor elevation per cell, row-major (ping, bin), metres.
    pub truth_z: Vec<f64>,
    /// Whether each sounding (input order) is a planted outlier.
    pub is_outlier: Vec<bool>,
}

/// The reference seafloor elevation at (x, y), metres (DESIGN.md section 6).
pub fn reference_z(x: f64, y: f64) -> f64 {
    use std::f64::consts::PI;
    -20.0
        + 2.0 * (2.0 * PI * x / 70.0).sin()
        + 1.5 * (2.0 * PI * y / 90.0 + 0.3).cos()
        + 3.0 * (-((x - 35.0).powi(2) / (2.0 * 144.0) + (y - 120.0).powi(2) / (2.0 * 324.0))).exp()
        - 2.0 * (-((x - 75.0).powi(2) / (2.0 * 100.0) + (y - 50.0).powi(2) / (2.0 * 225.0))).exp()
        + 0.8 * (2.0 * PI * (x + y) / 50.0).sin()
}

/// The reference scene of size `n_pings x n_bins` with the given missing and outlier fractions.
pub fn scene(
    seed: u64,
    n_pings: usize,
    n_bins: usize,
    missing: f64,
    outliers: f64,
) -> ReferenceScene {
    let mut rng = StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.05).unwrap_or_else(|_| unreachable!("valid sigma"));
    let mut pings = Vec::with_capacity(n_pings);
    let mut truth_z = Vec::with_capacity(n_pings * n_bins);
    let mut is_outlier = Vec::new();
    for m in 0..n_pings {
        let y = m as f64;
        let mut beams = Vec::with_capacity(n_bins);
        for i in 0..n_bins {
            let x = i as f64;
            let z = reference_z(x, y);
            truth_z.push(z);
            if rng.random::<f64>() < missing {
                continue;
            }
            let mut zo = z + noise.sample(&mut rng);
            let out = rng.random::<f64>() < outliers;
            if out {
                let mag = rng.random_range(5.0..40.0);
                zo += if rng.random::<bool>() { mag } else { -mag };
            }
            is_outlier.push(out);
            beams.push(beam(i as u32, x as f32, [x as f32, 0.0, zo as f32]));
        }
        pings.push(Ping::new(
            header(1, m as u64, m as u64, [0.0, y, 0.0]),
            beams,
        ));
    }
    ReferenceScene {
        pings,
        truth_z,
        is_outlier,
    }
}

/// `n_pings` pings of `n_beams` beams over a flat seafloor 3,500 m deep, 40 m apart along and
/// across track, each sounding with uniform noise of 0.5 m sigma (seeded by `seed`): beam `b`
/// of ping `m` has one sounding per offset in `offsets(m, b)` (metres up), all with its beam
/// number, so several offsets put several soundings in one cell.
pub fn deep_flat_pings(
    n_pings: u64,
    n_beams: u32,
    seed: u64,
    offsets: &dyn Fn(u64, u32) -> Vec<f32>,
) -> Vec<Ping> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n_pings)
        .map(|m| {
            let beams = (0..n_beams)
                .flat_map(|i| offsets(m, i).into_iter().map(move |o| (i, o)))
                .map(|(i, o)| {
                    let dz = o + 0.87 * (2.0 * rng.random::<f32>() - 1.0);
                    beam(i, i as f32, [40.0 * i as f32, 0.0, dz])
                })
                .collect();
            Ping::new(header(1, m, m, [0.0, 40.0 * m as f64, -3500.0]), beams)
        })
        .collect()
}

/// `n_pings` pings of 64 beams 0.5 m apart over a flat seafloor 10 m deep, each sounding with
/// 5 mm of Gaussian noise (seeded by `seed`): beam `b` of ping `m` is raised by
/// `offset(m, b)` metres, and has no sounding where that is `None`.
pub fn shallow_flat_pings(
    n_pings: u64,
    seed: u64,
    offset: &dyn Fn(u64, u32) -> Option<f64>,
) -> Vec<Ping> {
    let mut rng = StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.005).unwrap_or_else(|_| unreachable!("valid sigma"));
    (0..n_pings)
        .map(|m| {
            let beams = (0..64u32)
                .filter_map(|b| {
                    let z = offset(m, b)? + noise.sample(&mut rng);
                    Some(beam(b, 0.5 * b as f32, [0.5 * b as f32, 0.0, z as f32]))
                })
                .collect();
            Ping::new(header(1, m, m, [0.0, 0.5 * m as f64, -10.0]), beams)
        })
        .collect()
}

/// `n_pings` pings of 64 beams 12 m deep, a sounding every 0.5 m across track for beams
/// 0-31 and then a quay wall: beams 32-63 all at 16.1 m across, each 0.05 m above the one
/// before, with a few millimetres of deterministic wiggle. Binned 0.5 m across track, the
/// wall's 32 soundings of a ping share one cell.
pub fn wall_pings(n_pings: u64) -> Vec<Ping> {
    (0..n_pings)
        .map(|m| {
            let beams = (0..64u32)
                .map(|b| {
                    let wiggle = 0.005 * ((b * 7 + m as u32 * 3) % 5) as f32;
                    if b < 32 {
                        beam(b, 0.5 * b as f32, [0.5 * b as f32, 0.0, wiggle])
                    } else {
                        let up = 0.05 * (b - 31) as f32;
                        beam(b, 16.1, [16.1, 0.0, up + wiggle])
                    }
                })
                .collect();
            Ping::new(header(1, m, m, [0.0, m as f64, -12.0]), beams)
        })
        .collect()
}

/// The reference scene of DESIGN.md section 6 with seed `seed`.
pub fn reference_scene(seed: u64) -> ReferenceScene {
    scene(seed, 200, 100, 0.2, 0.05)
}
