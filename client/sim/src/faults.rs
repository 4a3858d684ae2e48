//! The faults a sonar survey suffers, each switchable and mixable: range noise, missing soundings
//! and blocks, static objects with their acoustic shadows, fish schools, and noise above, inside
//! and below the seafloor.
//!
//! Returns from objects, fish and noise are placed on the sounding's vertical (same x, y as the
//! seafloor footprint of the beam, another z). A real return lies on the slant beam, but the
//! grid keeps one sounding per (ping, bin), and the paper's tables measure exactly this: a wrong
//! z in a cell. Shadows do use the slant ray, since that is what empties them.

use crate::NoiseShape;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

/// Which faults a scene has, and how much of each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct Faults {
    /// Standard deviation of the range noise at nadir, metres, projected on z. It grows in
    /// proportion to the slant range, so the outer beams are noisier.
    pub range_noise_m: f64,
    /// The range noise's tails, profile across the swath and correlation between beams
    /// (smooth and rough terrain; the reference scene keeps its Gaussian). Default: Gaussian,
    /// independent, growing with the slant range.
    pub noise_shape: NoiseShape,
    /// Fraction of beam slots (outside the nadir gap) with no sounding, 0..1, blocks included.
    pub missing_fraction: f64,
    /// Number of rectangular blocks (pings x beams) of missing soundings. They take 40 % of
    /// `missing_fraction`; random single soundings take the rest.
    pub missing_blocks: usize,
    /// Number of static objects (wrecks, rocks, debris) standing on the seafloor.
    pub static_objects: usize,
    /// Whether the acoustic shadow behind an object is left empty.
    pub shadows: bool,
    /// Number of fish schools moving through the water column.
    pub fish_schools: usize,
    /// Fraction of seafloor soundings replaced by water-column returns, 1-15 m above the seafloor.
    pub noise_above: f64,
    /// Fraction of seafloor soundings displaced within the seafloor band, +-(0.2-1.0) m.
    pub noise_inside: f64,
    /// Fraction of seafloor soundings replaced by multipath returns, 1-15 m below the seafloor.
    pub noise_below: f64,
    /// Fraction of soundings that are gross outliers, +-U(5, 40) m in z (the reference scene's).
    pub gross_outliers: f64,
}

impl Default for Faults {
    /// A coastal survey on a moderate day: every fault present.
    fn default() -> Self {
        Self {
            range_noise_m: 0.05,
            noise_shape: NoiseShape::default(),
            missing_fraction: 0.10,
            missing_blocks: 3,
            static_objects: 5,
            shadows: true,
            fish_schools: 3,
            noise_above: 0.01,
            noise_inside: 0.01,
            noise_below: 0.01,
            gross_outliers: 0.0,
        }
    }
}

impl Faults {
    /// No faults at all: noise-free, complete soundings of the seafloor.
    pub fn none() -> Self {
        Self {
            range_noise_m: 0.0,
            noise_shape: NoiseShape::default(),
            missing_fraction: 0.0,
            missing_blocks: 0,
            static_objects: 0,
            shadows: false,
            fish_schools: 0,
            noise_above: 0.0,
            noise_inside: 0.0,
            noise_below: 0.0,
            gross_outliers: 0.0,
        }
    }
}

/// A static object on the seafloor: a short vertical wall of 30 % of `height` under an
/// ellipsoidal cap, over a disc of `radius` (so its rim stands clear of the seafloor noise).
#[derive(Debug, Clone, PartialEq)]
pub struct StaticObject {
    /// Centre, world easting and northing, metres.
    pub centre: [f64; 2],
    /// Footprint radius, metres.
    pub radius_m: f64,
    /// Height above the seafloor at the centre, metres.
    pub height_m: f64,
}

impl StaticObject {
    /// Height above the seafloor at horizontal distance `d` from the centre (0 outside).
    pub fn height_at(&self, d: f64) -> f64 {
        let u = d / self.radius_m;
        if u >= 1.0 {
            0.0
        } else {
            self.height_m * (0.3 + 0.7 * (1.0 - u * u).sqrt())
        }
    }
}

/// A fish school: a sphere drifting at constant velocity through the water column.
#[derive(Debug, Clone, PartialEq)]
pub struct FishSchool {
    /// Centre at the first ping: world easting, northing, elevation, metres.
    pub centre: [f64; 3],
    /// Drift velocity (east, north, up), metres per second.
    pub velocity_mps: [f64; 3],
    /// Radius, metres.
    pub radius_m: f64,
    /// Probability that a beam through the school returns from a fish, not the seafloor.
    pub density: f64,
}

impl FishSchool {
    /// Centre at `t_s` seconds after the first ping.
    pub fn centre_at(&self, t_s: f64) -> [f64; 3] {
        [
            self.centre[0] + self.velocity_mps[0] * t_s,
            self.centre[1] + self.velocity_mps[1] * t_s,
            self.centre[2] + self.velocity_mps[2] * t_s,
        ]
    }

    /// Elevation of the school's top surface above `(x, y)` at `t_s`, if the vertical meets it.
    pub fn top_at(&self, x: f64, y: f64, t_s: f64) -> Option<f64> {
        let c = self.centre_at(t_s);
        let d2 = (x - c[0]).powi(2) + (y - c[1]).powi(2);
        let r2 = self.radius_m * self.radius_m;
        (d2 < r2).then(|| c[2] + (r2 - d2).sqrt())
    }
}

/// The missing-sounding mask over `n_pings x n_beams` slots (true: missing), excluding the slots
/// in `excluded` (the nadir gap) from both the blocks and the fraction.
pub(crate) fn missing_mask(
    rng: &mut StdRng,
    faults: &Faults,
    n_pings: usize,
    n_beams: usize,
    excluded: &[bool],
) -> Vec<bool> {
    let mut mask = vec![false; n_pings * n_beams];
    let n_slots = (0..n_beams).filter(|&b| !excluded[b]).count() * n_pings;
    let target = faults.missing_fraction.clamp(0.0, 1.0) * n_slots as f64;
    if faults.missing_blocks > 0 && n_pings > 0 && n_beams > 0 {
        let area = 0.4 * target / faults.missing_blocks as f64;
        for _ in 0..faults.missing_blocks {
            // Blocks are wider across than along, like a dropout over a run of pings.
            let width = ((n_beams as f64 * rng.random_range(0.04..0.12)).round() as usize)
                .clamp(1, n_beams);
            let height = ((area / width as f64).round() as usize).clamp(1, n_pings);
            let m0 = rng.random_range(0..=n_pings - height);
            let b0 = rng.random_range(0..=n_beams - width);
            for m in m0..m0 + height {
                for b in b0..b0 + width {
                    mask[m * n_beams + b] = true;
                }
            }
        }
    }
    let blocked = (0..n_pings * n_beams)
        .filter(|&k| mask[k] && !excluded[k % n_beams])
        .count() as f64;
    let free = n_slots as f64 - blocked;
    let p = if free > 0.0 {
        ((target - blocked) / free).clamp(0.0, 1.0)
    } else {
        0.0
    };
    // One draw per slot whatever the fraction, so the stream stays aligned across scenes.
    for (k, missing) in mask.iter_mut().enumerate() {
        let u: f64 = rng.random();
        if !excluded[k % n_beams] && u < p {
            *missing = true;
        }
    }
    for (k, missing) in mask.iter_mut().enumerate() {
        if excluded[k % n_beams] {
            *missing = false;
        }
    }
    mask
}

/// Static objects at random places inside the swath: `at(along, across)` maps survey
/// coordinates to world easting, northing.
pub(crate) fn static_objects(
    rng: &mut StdRng,
    count: usize,
    along_m: f64,
    across_m: f64,
    at: impl Fn(f64, f64) -> [f64; 2],
) -> Vec<StaticObject> {
    (0..count)
        .map(|_| {
            let along = rng.random_range(0.05..0.95) * along_m;
            // Keep objects off the track line and inside the swath.
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let across = side * rng.random_range(0.1..0.45) * across_m;
            StaticObject {
                centre: at(along, across),
                radius_m: rng.random_range(1.0..4.0),
                height_m: rng.random_range(0.8..3.0),
            }
        })
        .collect()
}

/// Fish schools in the water column between the seafloor and the vehicle.
pub(crate) fn fish_schools(
    rng: &mut StdRng,
    count: usize,
    along_m: f64,
    across_m: f64,
    seafloor_z: f64,
    altitude_m: f64,
    at: impl Fn(f64, f64) -> [f64; 2],
) -> Vec<FishSchool> {
    (0..count)
        .map(|_| {
            let along = rng.random_range(0.05..0.95) * along_m;
            let across = rng.random_range(-0.4..0.4) * across_m;
            let [x, y] = at(along, across);
            let radius = rng.random_range(2.0..6.0f64).min(0.3 * altitude_m);
            let z = seafloor_z + rng.random_range(0.3..0.7) * altitude_m;
            let speed = rng.random_range(0.2..1.0);
            let dir = rng.random_range(0.0..std::f64::consts::TAU);
            FishSchool {
                centre: [x, y, z],
                velocity_mps: [
                    speed * dir.cos(),
                    speed * dir.sin(),
                    rng.random_range(-0.05..0.05),
                ],
                radius_m: radius,
                density: rng.random_range(0.5..0.9),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[track_caller]
    fn check_mask(fraction: f64, blocks: usize) {
        let faults = Faults {
            missing_fraction: fraction,
            missing_blocks: blocks,
            ..Faults::none()
        };
        let mut excluded = vec![false; 300];
        excluded[148..152].fill(true);
        let mask = missing_mask(&mut StdRng::seed_from_u64(3), &faults, 400, 300, &excluded);
        let missing = mask.iter().filter(|&&m| m).count() as f64;
        let got = missing / (400.0 * 296.0);
        assert!(
            (got - fraction).abs() < 0.01,
            "missing {got}, wanted {fraction}"
        );
        assert!(
            (0..400).all(|m| !mask[m * 300 + 150]),
            "nadir gap slots are not counted"
        );
    }

    #[test]
    fn missing_fraction_is_met_with_and_without_blocks() {
        for fraction in [0.0, 0.1, 0.13, 0.16, 0.19, 0.22] {
            check_mask(fraction, 0);
            check_mask(fraction, 4);
        }
    }

    #[test]
    fn object_profile_and_school_top() {
        let o = StaticObject {
            centre: [0.0, 0.0],
            radius_m: 2.0,
            height_m: 1.0,
        };
        assert_eq!(o.height_at(0.0), 1.0);
        assert_eq!(o.height_at(2.0), 0.0);
        assert!((o.height_at(1.999_999) - 0.3).abs() < 1e-3);
        let f = FishSchool {
            centre: [0.0, 0.0, -10.0],
            velocity_mps: [1.0, 0.0, 0.0],
            radius_m: 3.0,
            density: 1.0,
        };
        assert_eq!(f.top_at(2.0, 0.0, 2.0), Some(-7.0));
        assert_eq!(f.top_at(-2.0, 0.0, 2.0), None);
    }
}
