//! The scene simulator shared by `fake-sonar`, the tests and the evaluation: seeded pings of a
//! multibeam survey over a known seafloor, with every fault the paper names, and the truth of
//! every sounding.
//!
//! Deterministic: the same `SceneConfig` gives bit-identical pings and truth, on any machine
//! (`StdRng` is a fixed algorithm per `rand` version). No I/O. Each concept draws from its own
//! random stream (terrain, track, missing, objects, fish, soundings), so switching one fault on
//! does not move the terrain or the other faults of the same seed.
//!
//! Geometry: each ping is one row across track, beams equidistant over `swath_width_m`
//! (a multibeam's equidistant mode), minus a nadir gap. Ping origins are UTM-sized (easting 5e5,
//! northing 4.1e6) in f64 with f32 beam offsets, as the wire carries them.

mod faults;
mod noise;
mod reference;
mod seafloor;
mod track;
pub mod truth;

pub use faults::{Faults, FishSchool, StaticObject};
pub use noise::NoiseShape;
pub use seafloor::{Seafloor, Texture};

use rand::{RngExt, SeedableRng, rngs::StdRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use swathclean_core::ping::{Ping, beam, header};

/// The kind of seafloor a scene has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Terrain {
    /// Large-scale relief only: slopes, long waves, broad mounds (the paper's regime, nearly
    /// low-rank).
    #[default]
    Smooth,
    /// Smooth relief plus power-law detail from 64 m to 1 m, sand ripples, rock outcrops and a
    /// steep scarp: what real surveys look like (issue 8).
    Rough,
    /// The reference scene of DESIGN.md section 6 (see `SceneConfig::reference`).
    Reference,
}

/// The vehicle's path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Track {
    /// One straight line at `heading_deg`.
    #[default]
    Straight,
    /// Parallel lines of `leg_length_m`, 20 % swath overlap, joined by half-circle turns.
    Lawnmower,
}

/// Everything that defines a simulated scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SceneConfig {
    /// Seed of every random draw.
    pub seed: u64,
    /// Number of pings.
    pub pings: usize,
    /// Beam slots per ping, before the nadir gap and missing soundings (at most `MAX_BEAMS`).
    pub beams: usize,
    /// Ping rate, hertz.
    pub ping_rate_hz: f64,
    /// Swath width across track, metres.
    pub swath_width_m: f64,
    /// Mean water depth, metres (the seafloor is near elevation `-depth_m`).
    pub depth_m: f64,
    /// Nominal vehicle altitude above the mean seafloor, metres.
    pub altitude_m: f64,
    /// Vehicle speed over ground, metres per second.
    pub speed_mps: f64,
    /// Survey heading of the first line, degrees clockwise from north.
    pub heading_deg: f64,
    /// Seafloor family.
    pub terrain: Terrain,
    /// The detail of `Terrain::Rough` (ignored by the other terrains).
    pub texture: Texture,
    /// Path shape.
    pub track: Track,
    /// Length of one lawnmower line, metres.
    pub leg_length_m: f64,
    /// Width of the gap under the vehicle with no soundings, metres.
    pub nadir_gap_m: f64,
    /// World easting of the start of the survey, metres (UTM-like).
    pub origin_easting_m: f64,
    /// World northing of the start of the survey, metres (UTM-like).
    pub origin_northing_m: f64,
    /// Session id written into every ping header.
    pub session_id: u64,
    /// Time of the first ping, nanoseconds since the Unix epoch.
    pub start_time_ns: u64,
    /// The faults.
    pub faults: Faults,
}

impl Default for SceneConfig {
    /// A coastal survey: 50 m of water, the AUV 30 m above the seafloor, a 100 m swath of 512
    /// beams at 5 Hz and 1.5 m/s (0.3 m ping spacing, 0.2 m beam spacing), 400 pings, every fault
    /// at a moderate level. Smooth terrain, the paper's regime; `Terrain::Rough` is the realistic
    /// one.
    fn default() -> Self {
        Self {
            seed: 0,
            pings: 400,
            beams: 512,
            ping_rate_hz: 5.0,
            swath_width_m: 100.0,
            depth_m: 50.0,
            altitude_m: 30.0,
            speed_mps: 1.5,
            heading_deg: 35.0,
            terrain: Terrain::Smooth,
            texture: Texture::default(),
            track: Track::Straight,
            leg_length_m: 200.0,
            nadir_gap_m: 1.0,
            origin_easting_m: 500_000.0,
            origin_northing_m: 4_100_000.0,
            session_id: 1,
            start_time_ns: 1_700_000_000_000_000_000,
            faults: Faults::default(),
        }
    }
}

impl SceneConfig {
    /// The reference scene of DESIGN.md section 6, exactly: M x I = 200 pings of 100 beams, ping
    /// m at origin (0, m, 0) heading north, beam i at x = i m; z from the formula plus N(0, 0.05^2);
    /// 20 % of cells missing at random; 5 % of the observed z displaced by +-U(5, 40) m.
    pub fn reference(seed: u64) -> Self {
        Self {
            seed,
            pings: 200,
            beams: 100,
            terrain: Terrain::Reference,
            nadir_gap_m: 0.0,
            origin_easting_m: 0.0,
            origin_northing_m: 0.0,
            faults: Faults {
                range_noise_m: 0.05,
                missing_fraction: 0.2,
                gross_outliers: 0.05,
                ..Faults::none()
            },
            ..Self::default()
        }
    }
}

/// What a sounding really is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SoundingKind {
    /// A return from the seafloor (with ordinary range noise).
    Seafloor,
    /// A return from a static object standing on the seafloor.
    Object,
    /// A return from a fish school in the water column.
    Fish,
    /// A return from the water column above the seafloor (particles, bubbles, side lobes).
    WaterColumn,
    /// An impulsive error within the seafloor band, +-(0.2-1.0) m.
    Inside,
    /// A return from below the seafloor (multipath).
    Multipath,
}

impl SoundingKind {
    /// Whether the sounding measures the seafloor. For scoring, everything else is noise that a
    /// cleaner should reject, objects included: the paper's tables treat sunken objects as
    /// outliers to remove (the core may still report them as feature candidates, DESIGN.md 4).
    pub fn is_seafloor(self) -> bool {
        self == Self::Seafloor
    }
}

/// The truth of one sounding.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BeamTruth {
    /// What the sounding is.
    pub kind: SoundingKind,
    /// True seafloor elevation under the sounding (at its x, y), metres, positive up.
    pub seafloor_z_m: f64,
}

/// A simulated survey: the pings, the truth of every sounding, and the seafloor itself.
#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    /// The pings, in order.
    pub pings: Vec<Ping>,
    /// `truth[m][k]` is the truth of `pings[m].beams[k]`.
    pub truth: Vec<Vec<BeamTruth>>,
    /// The true seafloor, to score any point or grid cell against.
    pub seafloor: Seafloor,
    /// The static objects placed on the seafloor.
    pub objects: Vec<StaticObject>,
    /// The fish schools (positions at the first ping).
    pub fish: Vec<FishSchool>,
}

impl Survey {
    /// Number of soundings of each kind, in `SoundingKind` declaration order.
    pub fn count_kinds(&self) -> [usize; 6] {
        let mut counts = [0; 6];
        for t in self.truth.iter().flatten() {
            counts[t.kind as usize] += 1;
        }
        counts
    }

    /// Total number of soundings.
    pub fn n_soundings(&self) -> usize {
        self.pings.iter().map(|p| p.beams.len()).sum()
    }
}

/// One independent random stream per concept of a scene.
fn stream(seed: u64, concept: u64) -> StdRng {
    StdRng::seed_from_u64(seed ^ concept.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// Random-stream tags.
mod concept {
    pub(super) const TERRAIN: u64 = 1;
    pub(super) const TRACK: u64 = 2;
    pub(super) const MISSING: u64 = 3;
    pub(super) const OBJECTS: u64 = 4;
    pub(super) const FISH: u64 = 5;
    pub(super) const SOUNDINGS: u64 = 6;
    pub(super) const NOISE: u64 = 7;
}

/// Simulates the scene `cfg` describes.
pub fn simulate(cfg: &SceneConfig) -> Survey {
    match cfg.terrain {
        Terrain::Reference => reference::simulate(cfg),
        Terrain::Smooth | Terrain::Rough => simulate_survey(cfg),
    }
}

fn ping_time_ns(cfg: &SceneConfig, m: usize) -> u64 {
    cfg.start_time_ns + (m as f64 * 1e9 / cfg.ping_rate_hz).round() as u64
}

fn simulate_survey(cfg: &SceneConfig) -> Survey {
    let n_beams = cfg.beams.min(swathclean_core::ping::MAX_BEAMS);
    let faults = &cfg.faults;
    let origin = [cfg.origin_easting_m, cfg.origin_northing_m];
    let wobble = track::Wobble::draw(&mut stream(cfg.seed, concept::TRACK));
    let poses: Vec<track::Pose> = (0..cfg.pings)
        .map(|m| track::pose(cfg, &wobble, m as f64 / cfg.ping_rate_hz))
        .collect();
    let half = 0.5 * cfg.swath_width_m;
    let mut extent = seafloor::Extent {
        min: [f64::INFINITY; 2],
        max: [f64::NEG_INFINITY; 2],
    };
    for p in &poses {
        let s = p.starboard();
        for side in [-half, half] {
            for (c, (pos, dir)) in p.pos.iter().zip(s).enumerate() {
                let v = pos + side * dir;
                extent.min[c] = extent.min[c].min(v);
                extent.max[c] = extent.max[c].max(v);
            }
        }
    }
    if poses.is_empty() {
        extent = seafloor::Extent {
            min: [0.0; 2],
            max: [0.0; 2],
        };
    }
    let seafloor = Seafloor::synthetic(
        &mut stream(cfg.seed, concept::TERRAIN),
        origin,
        extent,
        cfg.depth_m,
        (cfg.terrain == Terrain::Rough).then_some(cfg.texture),
    );

    // Objects and schools are placed along the path actually flown.
    let along_m = cfg.speed_mps * cfg.pings as f64 / cfg.ping_rate_hz;
    let at = |along: f64, across: f64| -> [f64; 2] {
        let m = if along_m > 0.0 {
            ((along / along_m) * cfg.pings as f64) as usize
        } else {
            0
        };
        match poses.get(m.min(cfg.pings.saturating_sub(1))) {
            Some(p) => {
                let s = p.starboard();
                [
                    origin[0] + p.pos[0] + across * s[0],
                    origin[1] + p.pos[1] + across * s[1],
                ]
            }
            None => origin,
        }
    };
    let objects = faults::static_objects(
        &mut stream(cfg.seed, concept::OBJECTS),
        faults.static_objects,
        along_m,
        cfg.swath_width_m,
        at,
    );
    let fish = faults::fish_schools(
        &mut stream(cfg.seed, concept::FISH),
        faults.fish_schools,
        along_m,
        cfg.swath_width_m,
        -cfg.depth_m,
        cfg.altitude_m,
        at,
    );
    let object_floor: Vec<f64> = objects
        .iter()
        .map(|o| seafloor.z(o.centre[0], o.centre[1]))
        .collect();

    let across: Vec<f64> = (0..n_beams)
        .map(|b| -half + cfg.swath_width_m * (b as f64 + 0.5) / n_beams as f64)
        .collect();
    let in_gap: Vec<bool> = across
        .iter()
        .map(|a| a.abs() < 0.5 * cfg.nadir_gap_m)
        .collect();
    let missing = faults::missing_mask(
        &mut stream(cfg.seed, concept::MISSING),
        faults,
        cfg.pings,
        n_beams,
        &in_gap,
    );

    let mut rng = stream(cfg.seed, concept::SOUNDINGS);
    // The historical Gaussian is drawn from the soundings' stream; any other shape from its own.
    let shape = &faults.noise_shape;
    let mut noise_rng = stream(cfg.seed, concept::NOISE);
    let mut noise_latent = Vec::new();
    let mut pings = Vec::with_capacity(cfg.pings);
    let mut truth = Vec::with_capacity(cfg.pings);
    for (m, pose) in poses.iter().enumerate() {
        let t_s = m as f64 / cfg.ping_rate_hz;
        let ping_origin = [origin[0] + pose.pos[0], origin[1] + pose.pos[1], pose.z];
        let st = pose.starboard();
        let fw = pose.forward();
        let mut beams = Vec::with_capacity(n_beams);
        let mut beam_truth = Vec::with_capacity(n_beams);
        let shaped_noise = if shape.is_default() {
            Vec::new()
        } else {
            shape.next_ping(&mut noise_rng, &mut noise_latent, n_beams)
        };
        for (b, &a) in across.iter().enumerate() {
            // Fixed draws per slot, used or not, keep the stream aligned across configs.
            let noise: f64 = rng.sample(StandardNormal);
            let u_fish: f64 = rng.random();
            let u_kind: f64 = rng.random();
            let u_mag: f64 = rng.random();
            let u_sign: bool = rng.random();
            if in_gap[b] || missing[m * n_beams + b] {
                continue;
            }
            let dx = (a * st[0]) as f32;
            let dy = (a * st[1]) as f32;
            let x = ping_origin[0] + f64::from(dx);
            let y = ping_origin[1] + f64::from(dy);
            let floor = seafloor.z(x, y);
            if faults.shadows && in_shadow(&objects, &object_floor, ping_origin, fw, st, a, floor) {
                continue;
            }
            let (mut kind, mut z) = (SoundingKind::Seafloor, floor);
            for o in &objects {
                let h = o.height_at((x - o.centre[0]).hypot(y - o.centre[1]));
                if h > 0.0 && floor + h > z {
                    (kind, z) = (SoundingKind::Object, floor + h);
                }
            }
            if kind == SoundingKind::Seafloor {
                for f in &fish {
                    if let Some(top) = f.top_at(x, y, t_s)
                        && top > floor
                        && top < pose.z
                        && u_fish < f.density
                    {
                        (kind, z) = (SoundingKind::Fish, top);
                        break;
                    }
                }
            }
            if kind == SoundingKind::Seafloor {
                (kind, z) = sounding_fault(faults, floor, pose.z, u_kind, u_mag, u_sign);
            }
            let unit = shaped_noise.get(b).copied().unwrap_or(noise);
            let sigma = shape.sigma_m(faults.range_noise_m, cfg.altitude_m, a, pose.z - z, half);
            z += sigma * unit;
            let dz = (z - ping_origin[2]) as f32;
            let edge = (a.abs() / half).min(1.0);
            let mut sounding = beam(b as u32, a as f32, [dx, dy, dz]);
            sounding.quality = (255.0 - 155.0 * edge * edge).round() as u8;
            sounding.intensity = match kind {
                SoundingKind::Object => 80.0,
                SoundingKind::Fish => 35.0,
                SoundingKind::Seafloor | SoundingKind::Inside => (60.0 - 20.0 * edge) as f32,
                SoundingKind::WaterColumn | SoundingKind::Multipath => 20.0,
            };
            beams.push(sounding);
            beam_truth.push(BeamTruth {
                kind,
                seafloor_z_m: floor,
            });
        }
        let mut h = header(cfg.session_id, m as u64, ping_time_ns(cfg, m), ping_origin);
        h.heading_rad = pose.heading;
        pings.push(Ping::new(h, beams));
        truth.push(beam_truth);
    }
    Survey {
        pings,
        truth,
        seafloor,
        objects,
        fish,
    }
}

/// Whether the slant ray from the vehicle to the seafloor at across-track distance `a` passes
/// below an object's top nearer the vehicle: that sounding is in the object's acoustic shadow.
fn in_shadow(
    objects: &[StaticObject],
    object_floor: &[f64],
    vehicle: [f64; 3],
    forward: [f64; 2],
    starboard: [f64; 2],
    a: f64,
    floor: f64,
) -> bool {
    objects.iter().zip(object_floor).any(|(o, &base)| {
        let rel = [o.centre[0] - vehicle[0], o.centre[1] - vehicle[1]];
        let along = rel[0] * forward[0] + rel[1] * forward[1];
        let across = rel[0] * starboard[0] + rel[1] * starboard[1];
        if along.abs() >= o.radius_m || across * a <= 0.0 {
            return false;
        }
        let half_chord = (o.radius_m * o.radius_m - along * along).sqrt();
        if a.abs() <= across.abs() + half_chord {
            return false;
        }
        let top = base + o.height_at(along.abs());
        let ray_z = vehicle[2] + (floor - vehicle[2]) * (across / a);
        ray_z < top
    })
}

/// The standard deviation of a sounding's elevation error: `range_noise_m` at nadir from the
/// scene's altitude, growing with the slant range of a beam `across_m` from the track and
/// `below_m` under the vehicle.
pub fn range_sigma_m(range_noise_m: f64, altitude_m: f64, across_m: f64, below_m: f64) -> f64 {
    range_noise_m * across_m.hypot(below_m) / altitude_m.max(1.0)
}

/// The kind and elevation of a seafloor slot after the sounding faults (one draw decides which).
fn sounding_fault(
    faults: &Faults,
    floor: f64,
    vehicle_z: f64,
    u_kind: f64,
    u_mag: f64,
    up: bool,
) -> (SoundingKind, f64) {
    let mut edge = faults.noise_above;
    if u_kind < edge {
        let z = (floor + 1.0 + 14.0 * u_mag)
            .min(vehicle_z - 0.5)
            .max(floor + 1.0);
        return (SoundingKind::WaterColumn, z);
    }
    edge += faults.noise_inside;
    if u_kind < edge {
        let offset = 0.2 + 0.8 * u_mag;
        return (
            SoundingKind::Inside,
            if up { floor + offset } else { floor - offset },
        );
    }
    edge += faults.noise_below;
    if u_kind < edge {
        return (SoundingKind::Multipath, floor - 1.0 - 14.0 * u_mag);
    }
    edge += faults.gross_outliers;
    if u_kind < edge {
        let offset = 5.0 + 35.0 * u_mag;
        return if up {
            (SoundingKind::WaterColumn, floor + offset)
        } else {
            (SoundingKind::Multipath, floor - offset)
        };
    }
    (SoundingKind::Seafloor, floor)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(terrain: Terrain, faults: Faults) -> SceneConfig {
        SceneConfig {
            seed: 11,
            pings: 200,
            beams: 256,
            terrain,
            faults,
            ..SceneConfig::default()
        }
    }

    /// Fraction of soundings of `kind` among all soundings.
    fn fraction(s: &Survey, kind: SoundingKind) -> f64 {
        s.count_kinds()[kind as usize] as f64 / s.n_soundings() as f64
    }

    #[track_caller]
    fn check_fraction(got: f64, wanted: f64, tolerance: f64) {
        assert!(
            (got - wanted).abs() <= tolerance,
            "got {got}, wanted {wanted}"
        );
    }

    #[test]
    fn same_config_same_survey_bit_for_bit() {
        for terrain in [Terrain::Smooth, Terrain::Rough, Terrain::Reference] {
            let cfg = small(terrain, Faults::default());
            let (a, b) = (simulate(&cfg), simulate(&cfg));
            assert_eq!(a, b);
            let other = simulate(&SceneConfig { seed: 12, ..cfg });
            assert_ne!(a.pings, other.pings);
        }
    }

    #[test]
    fn truth_matches_pings_and_seafloor() {
        let s = simulate(&small(Terrain::Rough, Faults::default()));
        assert_eq!(s.pings.len(), 200);
        assert_eq!(s.truth.len(), 200);
        for (p, t) in s.pings.iter().zip(&s.truth) {
            assert_eq!(p.beams.len(), t.len());
            assert!(p.header.origin_x_m > 4.9e5 && p.header.origin_y_m > 4.09e6);
            for (b, bt) in p.beams.iter().zip(t) {
                let [x, y, z] = p.world(b);
                // The truth is the seafloor at the sounding's own x, y.
                assert_eq!(bt.seafloor_z_m, s.seafloor.z(x, y));
                if bt.kind == SoundingKind::Seafloor {
                    assert!(
                        (z - bt.seafloor_z_m).abs() < 0.6,
                        "seafloor sounding off by {}",
                        z - bt.seafloor_z_m
                    );
                }
                match bt.kind {
                    SoundingKind::Object | SoundingKind::Fish | SoundingKind::WaterColumn => {
                        assert!(
                            z > bt.seafloor_z_m + 0.1,
                            "{:?} at {}",
                            bt.kind,
                            z - bt.seafloor_z_m
                        )
                    }
                    SoundingKind::Multipath => assert!(z < bt.seafloor_z_m - 0.5),
                    SoundingKind::Seafloor | SoundingKind::Inside => {}
                }
            }
        }
    }

    #[test]
    fn fault_fractions_follow_the_config() {
        let faults = Faults {
            range_noise_m: 0.05,
            missing_fraction: 0.16,
            missing_blocks: 3,
            noise_above: 0.02,
            noise_inside: 0.03,
            noise_below: 0.04,
            ..Faults::none()
        };
        let cfg = SceneConfig {
            nadir_gap_m: 0.0,
            ..small(Terrain::Smooth, faults)
        };
        let s = simulate(&cfg);
        let slots = (cfg.pings * cfg.beams) as f64;
        check_fraction(1.0 - s.n_soundings() as f64 / slots, 0.16, 0.01);
        check_fraction(fraction(&s, SoundingKind::WaterColumn), 0.02, 0.003);
        check_fraction(fraction(&s, SoundingKind::Inside), 0.03, 0.003);
        check_fraction(fraction(&s, SoundingKind::Multipath), 0.04, 0.003);
        let none = simulate(&small(Terrain::Smooth, Faults::none()));
        assert_eq!(none.count_kinds()[0], none.n_soundings());
        for (p, t) in none.pings.iter().zip(&none.truth) {
            for (b, bt) in p.beams.iter().zip(t) {
                // No noise: only the f32 offsets' rounding.
                assert!((p.world(b)[2] - bt.seafloor_z_m).abs() < 1e-4);
            }
        }
    }

    /// A noise shape moves only the soundings' elevations: the same slots, positions, kinds and
    /// truth as the default noise of the same seed, and the profile it asks for.
    #[test]
    fn a_noise_shape_changes_only_the_noise() {
        let faults = Faults {
            noise_shape: NoiseShape {
                tail_fraction: 0.1,
                tail_scale: 3.0,
                across_correlation: 0.7,
                along_correlation: 0.2,
                ping_common_share: 0.3,
                edge_over_nadir: Some(3.0),
            },
            ..Faults::default()
        };
        let shaped = simulate(&small(Terrain::Rough, faults));
        let plain = simulate(&small(Terrain::Rough, Faults::default()));
        assert_eq!(shaped.truth, plain.truth);
        let (mut inner, mut outer) = (Vec::new(), Vec::new());
        for ((s, p), truth) in shaped.pings.iter().zip(&plain.pings).zip(&shaped.truth) {
            assert_eq!(s.header, p.header);
            for ((a, b), t) in s.beams.iter().zip(&p.beams).zip(truth) {
                assert_eq!((a.beam, a.dx_m, a.dy_m), (b.beam, b.dx_m, b.dy_m));
                if t.kind != SoundingKind::Seafloor {
                    continue;
                }
                let u = (a.across_m / 50.0).abs();
                let r = (s.world(a)[2] - t.seafloor_z_m).abs();
                if u < 1.0 / 6.0 {
                    inner.push(r);
                } else if u > 5.0 / 6.0 {
                    outer.push(r);
                }
            }
        }
        assert_ne!(shaped.pings, plain.pings);
        // Median |error| in the outer twelfths over the middle sixth: sigma is 1 + 2 u², whose
        // mean u² is 0.84 there and 1/108 here, so about 2.64.
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let ratio = median(&mut outer) / median(&mut inner);
        assert!((2.4..2.9).contains(&ratio), "outer over inner {ratio}");
    }

    #[test]
    fn objects_cast_shadows_and_fish_move() {
        let faults = Faults {
            static_objects: 10,
            shadows: true,
            fish_schools: 5,
            ..Faults::none()
        };
        let cfg = SceneConfig {
            nadir_gap_m: 0.0,
            ..small(Terrain::Smooth, faults.clone())
        };
        let s = simulate(&cfg);
        let no_shadow = simulate(&SceneConfig {
            faults: Faults {
                shadows: false,
                ..faults
            },
            ..cfg.clone()
        });
        assert!(s.count_kinds()[SoundingKind::Object as usize] > 50);
        assert!(s.count_kinds()[SoundingKind::Fish as usize] > 50);
        // Without shadows every slot is a sounding; with them, some are empty.
        assert_eq!(no_shadow.n_soundings(), cfg.pings * cfg.beams);
        assert!(s.n_soundings() < no_shadow.n_soundings());
        let f = &s.fish[0];
        assert_ne!(f.centre_at(0.0), f.centre_at(10.0));
    }

    #[test]
    fn reference_scene_is_exact() {
        let s = simulate(&SceneConfig::reference(0));
        assert_eq!(s.pings.len(), 200);
        assert_eq!(s.n_soundings(), 16_000);
        let outliers = s.n_soundings() - s.count_kinds()[0];
        assert_eq!(outliers, 800);
        let (mut sum2, mut n) = (0.0, 0.0);
        for (m, (p, t)) in s.pings.iter().zip(&s.truth).enumerate() {
            assert_eq!(p.header.origin_y_m, m as f64);
            for (b, bt) in p.beams.iter().zip(t) {
                let [x, y, z] = p.world(b);
                assert_eq!((x, y), (b.beam as f64, m as f64));
                assert_eq!(bt.seafloor_z_m, Seafloor::reference().z(x, y));
                let r = z - bt.seafloor_z_m;
                if bt.kind.is_seafloor() {
                    (sum2, n) = (sum2 + r * r, n + 1.0);
                } else {
                    assert!((4.7..40.3).contains(&r.abs()), "outlier offset {r}");
                }
            }
        }
        check_fraction((sum2 / n).sqrt(), 0.05, 0.002);
    }

    #[test]
    fn lawnmower_survey_turns() {
        let cfg = SceneConfig {
            track: Track::Lawnmower,
            pings: 600,
            leg_length_m: 50.0,
            swath_width_m: 20.0,
            ..small(Terrain::Smooth, Faults::none())
        };
        let s = simulate(&cfg);
        let headings: Vec<f64> = s.pings.iter().map(|p| p.header.heading_rad).collect();
        let first = headings[10];
        // After the first leg and turn, the vehicle heads the opposite way.
        let later = headings[400];
        let diff = (later - first).rem_euclid(std::f64::consts::TAU);
        assert!(
            (diff - std::f64::consts::PI).abs() < 0.2,
            "heading change {diff}"
        );
    }
}
