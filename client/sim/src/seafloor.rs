//! The true seafloor of a simulated scene: an analytic surface `z(x, y)` that can be evaluated
//! anywhere, so that every sounding and every grid cell has an exact answer to score against.
//!
//! Three families, chosen by `Terrain`:
//! - smooth: a base depth, a gentle plane slope, a few long waves (150-500 m) and broad
//!   Gaussian mounds and hollows. Nearly low-rank in ping x beam, as the paper's scenes are.
//! - rough: the smooth surface plus what real surveys show (issue 8): power-law
//!   (fractional-Brownian) detail from 64 m down to 1 m with random directions, patches of sand
//!   ripples, rock outcrops with steep flanks and a scarp (a 27-45 degree slope). Its depth grid
//!   has a flat singular-value tail above the noise.
//! - reference: the formula of DESIGN.md section 6, with x and y in metres.
//!
//! Everything is a sum of closed-form terms, evaluated in coordinates relative to a local origin
//! so that UTM-sized eastings and northings keep full f64 precision in the trigonometry.

use rand::{RngExt, rngs::StdRng};
use std::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

/// Amplitude of one 64 m wave of rough detail at `Texture::detail_scale` 1, metres.
const ROUGH_AMP_64_M: f64 = 0.35;
/// Wavelengths of the rough detail octaves, metres.
const ROUGH_OCTAVES_M: [f64; 7] = [64.0, 32.0, 16.0, 8.0, 4.0, 2.0, 1.0];
/// Waves per octave, each with its own direction and phase.
const WAVES_PER_OCTAVE: usize = 6;

/// The texture of `Terrain::Rough` on top of its smooth relief: how strong its detail is and
/// how that detail's power-law part spreads over wavelengths. The default is the rough terrain
/// as first drawn; `tests::sim_calibration` fits it to a real file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct Texture {
    /// Scale of every detail term (the power-law waves, the ripples, the outcrops and the
    /// scarp), dimensionless: 1 draws them as designed (0.35 m per 64 m wave, scarps of 4-8 m).
    pub detail_scale: f64,
    /// Hurst exponent of the power-law detail, dimensionless: amplitude per wave grows as
    /// wavelength^H (power spectral density ~ k^-(2H+2); natural seafloor 0.7-0.9).
    pub hurst: f64,
}

impl Default for Texture {
    fn default() -> Self {
        Self {
            detail_scale: 1.0,
            hurst: 0.8,
        }
    }
}

/// A plane wave `amp * sin(k . p + phase)`.
#[derive(Debug, Clone, PartialEq)]
struct Wave {
    /// Wave vector, radians per metre.
    k: [f64; 2],
    amp: f64,
    phase: f64,
}

/// A Gaussian mound (amp > 0) or hollow (amp < 0).
#[derive(Debug, Clone, PartialEq)]
struct Bump {
    centre: [f64; 2],
    sigma: [f64; 2],
    amp: f64,
}

/// A patch of sand ripples: sinuous crests under a Gaussian envelope.
#[derive(Debug, Clone, PartialEq)]
struct Ripples {
    centre: [f64; 2],
    patch_sigma: f64,
    /// Unit vector across the crests.
    dir: [f64; 2],
    wavelength: f64,
    amp: f64,
    phase: f64,
}

/// A rock outcrop: a raised, rough plateau with steep flanks.
#[derive(Debug, Clone, PartialEq)]
struct Outcrop {
    centre: [f64; 2],
    radius: f64,
    height: f64,
    /// Width of the flank, metres (height over this width gives the flank slope).
    flank: f64,
    /// Faceting of the rock surface: a few short waves, scaled by the plateau mask.
    facets: Vec<Wave>,
}

/// A scarp: a step of `height` over a width of about `2 * width` across the line `n . p = offset`.
#[derive(Debug, Clone, PartialEq)]
struct Scarp {
    /// Unit normal of the scarp line.
    normal: [f64; 2],
    offset: f64,
    height: f64,
    width: f64,
}

#[derive(Debug, Clone, PartialEq)]
struct Synthetic {
    base_z: f64,
    slope: [f64; 2],
    waves: Vec<Wave>,
    bumps: Vec<Bump>,
    ripples: Vec<Ripples>,
    outcrops: Vec<Outcrop>,
    scarps: Vec<Scarp>,
}

#[derive(Debug, Clone, PartialEq)]
enum Surface {
    Reference,
    Synthetic(Synthetic),
}

/// The true seafloor of a scene: elevation in metres, positive up (e.g. -20), at world x, y.
#[derive(Debug, Clone, PartialEq)]
pub struct Seafloor {
    /// World easting and northing that local coordinates are measured from, metres.
    origin: [f64; 2],
    surface: Surface,
}

/// Where the features of a synthetic seafloor go: a rectangle in local coordinates.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Extent {
    /// Lower corner (easting, northing) relative to the seafloor origin, metres.
    pub(crate) min: [f64; 2],
    /// Upper corner relative to the seafloor origin, metres.
    pub(crate) max: [f64; 2],
}

impl Extent {
    fn sample(&self, rng: &mut StdRng) -> [f64; 2] {
        [
            rng.random_range(self.min[0]..=self.max[0]),
            rng.random_range(self.min[1]..=self.max[1]),
        ]
    }

    fn centre(&self) -> [f64; 2] {
        [
            0.5 * (self.min[0] + self.max[0]),
            0.5 * (self.min[1] + self.max[1]),
        ]
    }
}

fn random_dir(rng: &mut StdRng) -> [f64; 2] {
    let angle = rng.random_range(0.0..TAU);
    [angle.cos(), angle.sin()]
}

fn random_wave(rng: &mut StdRng, wavelength: f64, amp: f64) -> Wave {
    let dir = random_dir(rng);
    let k = TAU / wavelength;
    Wave {
        k: [k * dir[0], k * dir[1]],
        amp,
        phase: rng.random_range(0.0..TAU),
    }
}

impl Seafloor {
    /// The reference scene's surface (DESIGN.md section 6), world x, y in metres, origin 0.
    pub fn reference() -> Self {
        Self {
            origin: [0.0, 0.0],
            surface: Surface::Reference,
        }
    }

    /// A smooth seafloor, or with `rough` a rough one of that texture, at mean elevation
    /// `-depth_m` with features inside `extent` (local coordinates relative to `origin`), drawn
    /// from `rng`.
    pub(crate) fn synthetic(
        rng: &mut StdRng,
        origin: [f64; 2],
        extent: Extent,
        depth_m: f64,
        rough: Option<Texture>,
    ) -> Self {
        // Smooth large-scale relief: always drawn first, so that the rough surface of a seed is
        // the smooth surface of the same seed plus detail.
        let slope_dir = random_dir(rng);
        let slope_mag = rng.random_range(0.0..0.02);
        let slope = [slope_mag * slope_dir[0], slope_mag * slope_dir[1]];
        let relief = (0.05 * depth_m).clamp(0.5, 2.0);
        let waves = (0..3)
            .map(|_| {
                let wavelength = rng.random_range(150.0..500.0);
                let amp = rng.random_range(0.25..1.0) * relief;
                random_wave(rng, wavelength, amp)
            })
            .collect();
        let bumps = (0..4)
            .map(|_| {
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                Bump {
                    centre: extent.sample(rng),
                    sigma: [rng.random_range(20.0..60.0), rng.random_range(20.0..60.0)],
                    amp: sign * rng.random_range(0.5..2.0) * relief,
                }
            })
            .collect();
        let mut synthetic = Synthetic {
            // The mean of the relief is not exactly zero; the base keeps the nominal depth.
            base_z: -depth_m,
            slope,
            waves,
            bumps,
            ripples: Vec::new(),
            outcrops: Vec::new(),
            scarps: Vec::new(),
        };
        if let Some(texture) = rough {
            add_roughness(&mut synthetic, rng, extent, texture);
        }
        // Centre the plane slope on the extent so that the depth there stays nominal.
        let c = extent.centre();
        synthetic.base_z -= synthetic.slope[0] * c[0] + synthetic.slope[1] * c[1];
        Self {
            origin,
            surface: Surface::Synthetic(synthetic),
        }
    }

    /// True seafloor elevation (metres, positive up) at world easting `x`, northing `y`.
    pub fn z(&self, x: f64, y: f64) -> f64 {
        let (x, y) = (x - self.origin[0], y - self.origin[1]);
        match &self.surface {
            Surface::Reference => reference_z(x, y),
            Surface::Synthetic(s) => s.z(x, y),
        }
    }
}

fn add_roughness(s: &mut Synthetic, rng: &mut StdRng, extent: Extent, texture: Texture) {
    // Every draw is made as at the default texture and then scaled, so that a texture changes
    // the sizes of a seed's features, not where they are.
    let scale = texture.detail_scale;
    // Power-law detail: per octave a few waves of random direction, so the detail is isotropic
    // and, unlike a separable surface, of high rank in any ping x beam grid.
    let per_wave = 1.0 / (WAVES_PER_OCTAVE as f64).sqrt();
    for &wavelength in &ROUGH_OCTAVES_M {
        let amp = scale * ROUGH_AMP_64_M * (wavelength / 64.0).powf(texture.hurst) * per_wave;
        for _ in 0..WAVES_PER_OCTAVE {
            // Jitter the wavelength within the octave so the spectrum has no comb.
            let jitter = rng.random_range(0.8..1.25);
            let wave = random_wave(rng, wavelength * jitter, amp);
            s.waves.push(wave);
        }
    }
    for _ in 0..2 {
        s.ripples.push(Ripples {
            centre: extent.sample(rng),
            patch_sigma: rng.random_range(25.0..50.0),
            dir: random_dir(rng),
            wavelength: rng.random_range(1.5..3.0),
            amp: scale * rng.random_range(0.05..0.12),
            phase: rng.random_range(0.0..TAU),
        });
    }
    for _ in 0..3 {
        let facets = (0..4)
            .map(|_| {
                let wavelength = rng.random_range(1.5..5.0);
                random_wave(rng, wavelength, scale * 0.15)
            })
            .collect();
        s.outcrops.push(Outcrop {
            centre: extent.sample(rng),
            radius: rng.random_range(5.0..15.0),
            height: scale * rng.random_range(1.0..3.0),
            flank: rng.random_range(1.0..2.5),
            facets,
        });
    }
    let normal = random_dir(rng);
    let c = extent.sample(rng);
    s.scarps.push(Scarp {
        normal,
        offset: normal[0] * c[0] + normal[1] * c[1],
        height: scale * rng.random_range(4.0..8.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
        width: rng.random_range(3.0..5.0),
    });
}

impl Synthetic {
    fn z(&self, x: f64, y: f64) -> f64 {
        let mut z = self.base_z + self.slope[0] * x + self.slope[1] * y;
        for w in &self.waves {
            z += w.amp * (w.k[0] * x + w.k[1] * y + w.phase).sin();
        }
        for b in &self.bumps {
            let u = (x - b.centre[0]) / b.sigma[0];
            let v = (y - b.centre[1]) / b.sigma[1];
            z += b.amp * (-0.5 * (u * u + v * v)).exp();
        }
        for r in &self.ripples {
            let (dx, dy) = (x - r.centre[0], y - r.centre[1]);
            let d2 = (dx * dx + dy * dy) / (r.patch_sigma * r.patch_sigma);
            if d2 > 25.0 {
                continue;
            }
            let across = r.dir[0] * dx + r.dir[1] * dy;
            let along = -r.dir[1] * dx + r.dir[0] * dy;
            // Sinuous crests: the phase wanders slowly along the crest.
            let phase = TAU * across / r.wavelength + 0.8 * (TAU * along / 17.0).sin() + r.phase;
            // Asymmetric profile (steeper lee side), as current ripples are.
            let profile = phase.sin() + 0.25 * (2.0 * phase).sin();
            z += r.amp * (-0.5 * d2).exp() * profile;
        }
        for o in &self.outcrops {
            let d = (x - o.centre[0]).hypot(y - o.centre[1]);
            if d > o.radius + 3.0 * o.flank {
                continue;
            }
            let mask = smoothstep((o.radius - d) / o.flank);
            let mut rock = o.height;
            for f in &o.facets {
                rock += f.amp * (f.k[0] * x + f.k[1] * y + f.phase).sin();
            }
            z += mask * rock;
        }
        for s in &self.scarps {
            let u = s.normal[0] * x + s.normal[1] * y - s.offset;
            z += 0.5 * s.height * (u / s.width).tanh();
        }
        z
    }
}

/// A smooth step from 0 (t <= -1) to 1 (t >= 1).
fn smoothstep(t: f64) -> f64 {
    let u = (0.5 * (t + 1.0)).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// The reference scene of DESIGN.md section 6.
fn reference_z(x: f64, y: f64) -> f64 {
    let g = |x0: f64, sx: f64, y0: f64, sy: f64| {
        (-((x - x0).powi(2) / (2.0 * sx * sx) + (y - y0).powi(2) / (2.0 * sy * sy))).exp()
    };
    -20.0
        + 2.0 * (2.0 * PI * x / 70.0).sin()
        + 1.5 * (2.0 * PI * y / 90.0 + 0.3).cos()
        + 3.0 * g(35.0, 12.0, 120.0, 18.0)
        - 2.0 * g(75.0, 10.0, 50.0, 15.0)
        + 0.8 * (2.0 * PI * (x + y) / 50.0).sin()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Where `the_default_texture_draws_the_rough_seafloor_as_before` reads the surface,
    /// metres east and north of the origin.
    const PINNED_AT: [(f64, f64); 3] = [(10.0, -20.0), (150.0, 0.0), (290.0, 45.0)];

    fn extent() -> Extent {
        Extent {
            min: [0.0, -50.0],
            max: [300.0, 50.0],
        }
    }

    #[track_caller]
    fn check_reference(x: f64, y: f64, expected: f64) {
        let z = Seafloor::reference().z(x, y);
        assert!(
            (z - expected).abs() < 1e-9,
            "z({x}, {y}) = {z}, expected {expected}"
        );
    }

    #[test]
    fn reference_matches_the_formula() {
        // z(0, 0) = -20 + 0 + 1.5 cos(0.3) + 3 exp(-(35^2/288 + 120^2/648)) - 2 exp(-(75^2/200 + 50^2/450)) + 0.
        let expected = -20.0
            + 1.5 * 0.3f64.cos()
            + 3.0 * (-(35.0f64.powi(2) / 288.0 + 120.0f64.powi(2) / 648.0)).exp()
            - 2.0 * (-(75.0f64.powi(2) / 200.0 + 50.0f64.powi(2) / 450.0)).exp();
        check_reference(0.0, 0.0, expected);
        // At the hollow's centre the hollow is -2 exactly.
        let (x, y) = (75.0, 50.0);
        let expected = -20.0
            + 2.0 * (TAU * x / 70.0).sin()
            + 1.5 * (TAU * y / 90.0 + 0.3).cos()
            + 3.0 * (-((x - 35.0f64).powi(2) / 288.0 + (y - 120.0f64).powi(2) / 648.0)).exp()
            - 2.0
            + 0.8 * (TAU * (x + y) / 50.0).sin();
        check_reference(x, y, expected);
    }

    #[test]
    fn rough_is_smooth_plus_detail_and_stays_near_depth() {
        let origin = [500_000.0, 4_100_000.0];
        let smooth =
            Seafloor::synthetic(&mut StdRng::seed_from_u64(7), origin, extent(), 40.0, None);
        let rough = Seafloor::synthetic(
            &mut StdRng::seed_from_u64(7),
            origin,
            extent(),
            40.0,
            Some(Texture::default()),
        );
        let (mut diff2, mut n) = (0.0, 0.0);
        for i in 0..60 {
            for j in 0..20 {
                let (x, y) = (
                    origin[0] + 5.0 * i as f64,
                    origin[1] - 50.0 + 5.0 * j as f64,
                );
                let (zs, zr) = (smooth.z(x, y), rough.z(x, y));
                assert!((-55.0..-25.0).contains(&zs), "smooth z {zs}");
                diff2 += (zr - zs).powi(2);
                n += 1.0;
            }
        }
        let rms = (diff2 / n).sqrt();
        // Detail of tens of centimetres plus outcrops and a scarp of metres.
        assert!(rms > 0.2 && rms < 6.0, "rough detail rms {rms}");
    }

    /// A texture scales the detail, not where it is: at detail scale 0 the rough seafloor of a
    /// seed is its smooth seafloor, and at 0.5 it is halfway between smooth and designed rough.
    #[test]
    fn texture_scales_the_detail_of_the_same_draw() {
        let origin = [500_000.0, 4_100_000.0];
        let at = |rough: Option<Texture>| {
            Seafloor::synthetic(&mut StdRng::seed_from_u64(3), origin, extent(), 40.0, rough)
        };
        let texture = |detail_scale: f64| {
            Some(Texture {
                detail_scale,
                ..Texture::default()
            })
        };
        let (smooth, none, half, full) = (
            at(None),
            at(texture(0.0)),
            at(texture(0.5)),
            at(texture(1.0)),
        );
        for i in 0..40 {
            let (x, y) = (
                origin[0] + 7.0 * i as f64,
                origin[1] - 40.0 + 2.0 * i as f64,
            );
            assert!((none.z(x, y) - smooth.z(x, y)).abs() < 1e-9);
            let mid = 0.5 * (smooth.z(x, y) + full.z(x, y));
            assert!((half.z(x, y) - mid).abs() < 1e-9, "at {i}");
        }
        assert_ne!(full, smooth);
    }

    /// The default texture draws the rough seafloor as it was drawn before the texture
    /// existed: the values at `PINNED_AT` for seed 7 are those the rough terrain gave then (to
    /// 1e-9 m), so the simulated tables stay comparable.
    #[test]
    fn the_default_texture_draws_the_rough_seafloor_as_before() {
        let origin = [500_000.0, 4_100_000.0];
        let floor = Seafloor::synthetic(
            &mut StdRng::seed_from_u64(7),
            origin,
            extent(),
            40.0,
            Some(Texture::default()),
        );
        let before = [-44.602987119389, -38.396962724393, -39.787882583821];
        for ((x, y), want) in PINNED_AT.into_iter().zip(before) {
            let z = floor.z(origin[0] + x, origin[1] + y);
            assert!((z - want).abs() < 1e-9, "z({x}, {y}) = {z}, before {want}");
        }
    }
}
