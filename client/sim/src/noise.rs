//! The shape of the simulated range noise: heavy tails (a contaminated normal), a profile across
//! the swath, correlation between neighbouring beams of a ping and between the same beam of
//! neighbouring pings (AR(1) in each direction), and an offset common to a whole ping.
//!
//! The default shape is the simulator's historical one: Gaussian, independent, growing with the
//! slant range (`range_sigma_m`). Any other shape draws from its own random stream, so the
//! default scenes stay bit-identical and a shape changes only the noise, never the terrain or
//! the faults of the same seed.

use rand::{RngExt, rngs::StdRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use swathclean_core::stats::MAD_TO_SIGMA;

/// How the range noise of a scene is shaped, on top of `Faults::range_noise_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct NoiseShape {
    /// Share of soundings whose noise is `tail_scale` times wider, 0..1: a contaminated normal,
    /// bad detections among good ones. Default 0 (Gaussian).
    pub tail_fraction: f64,
    /// How many times wider the noise of a tail sounding is, dimensionless, at least 1.
    /// Default 1.
    pub tail_scale: f64,
    /// Correlation of the noise between neighbouring beam slots of a ping, dimensionless, in
    /// [0, 1): an AR(1) along the beams. Default 0.
    pub across_correlation: f64,
    /// Correlation of the noise between the same beam slot of neighbouring pings,
    /// dimensionless, in [0, 1): an AR(1) from ping to ping of the across-track AR(1) rows, so
    /// that the two together are a texture finer than the terrain. Default 0.
    pub along_correlation: f64,
    /// Share of the Gaussian core's variance common to every beam slot of a ping,
    /// dimensionless, in [0, 1): an offset of the whole ping (as a heave or draft error puts
    /// it), drawn afresh for each ping and not widened by the tails. Default 0.
    pub ping_common_share: f64,
    /// The noise's standard deviation at the swath's edge over at nadir, dimensionless, growing
    /// with the square of the distance across track: sigma = `range_noise_m` (1 + (r - 1) u²),
    /// u = |across| / half swath. `None` (default): it grows with the slant range instead.
    pub edge_over_nadir: Option<f64>,
}

impl Default for NoiseShape {
    fn default() -> Self {
        Self {
            tail_fraction: 0.0,
            tail_scale: 1.0,
            across_correlation: 0.0,
            along_correlation: 0.0,
            ping_common_share: 0.0,
            edge_over_nadir: None,
        }
    }
}

impl NoiseShape {
    /// Whether this is the historical shape (Gaussian, independent, slant-range profile), which
    /// the simulator draws exactly as before.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The standard deviation of a sounding's elevation error under this shape's profile:
    /// `range_sigma_m` without `edge_over_nadir`, else `range_noise_m` (1 + (r - 1) u²) with
    /// u = `across_m` / `half_swath_m`, metres.
    pub fn sigma_m(
        &self,
        range_noise_m: f64,
        altitude_m: f64,
        across_m: f64,
        below_m: f64,
        half_swath_m: f64,
    ) -> f64 {
        match self.edge_over_nadir {
            None => crate::range_sigma_m(range_noise_m, altitude_m, across_m, below_m),
            Some(r) => {
                let u = (across_m.abs() / half_swath_m.max(f64::MIN_POSITIVE)).min(1.0);
                range_noise_m * (1.0 + (r - 1.0) * u * u)
            }
        }
    }

    /// The unit noise of the next ping's beam slots (to be scaled by `sigma_m`): a stationary
    /// Gaussian of unit variance, AR(1) along the slots and AR(1) from the previous ping's
    /// `latent` row (empty before the first ping; it is updated in place and sets the number of
    /// slots, `n`, on the first), each slot widened by `tail_scale` with probability
    /// `tail_fraction`, plus the ping's common offset (`ping_common_share` of the core's
    /// variance; drawn only where that is above 0, so the other shapes draw as before).
    pub fn next_ping(&self, rng: &mut StdRng, latent: &mut Vec<f64>, n: usize) -> Vec<f64> {
        let across = self.across_correlation.clamp(0.0, MAX_CORRELATION);
        let along = self.along_correlation.clamp(0.0, MAX_CORRELATION);
        let common = self.ping_common_share.clamp(0.0, MAX_COMMON_SHARE);
        let offset: f64 = if common > 0.0 {
            common.sqrt() * rng.sample::<f64, _>(StandardNormal)
        } else {
            0.0
        };
        let own = (1.0 - common).sqrt();
        let first = latent.is_empty();
        latent.resize(n, 0.0);
        let (across_innovation, along_innovation) =
            ((1.0 - across * across).sqrt(), (1.0 - along * along).sqrt());
        let mut row = 0.0;
        latent
            .iter_mut()
            .enumerate()
            .map(|(b, previous_ping)| {
                let w: f64 = rng.sample(StandardNormal);
                let u: f64 = rng.random();
                // A fresh unit-variance AR(1) row across track, blended into the last ping's.
                row = if b == 0 {
                    w
                } else {
                    across * row + across_innovation * w
                };
                *previous_ping = if first {
                    row
                } else {
                    along * *previous_ping + along_innovation * row
                };
                let scale = if u < self.tail_fraction {
                    self.tail_scale
                } else {
                    1.0
                };
                // The tails widen a beam's own noise, not the ping's offset.
                scale * own * *previous_ping + offset
            })
            .collect()
    }

    /// The contaminated normal's robust sigma (`MAD_TO_SIGMA` times the median |x|) in units of
    /// the Gaussian core's sigma.
    pub fn robust_sigma(&self) -> f64 {
        let (p, k) = (self.tail_fraction, self.tail_scale.max(1.0));
        // Share of |x| above c, decreasing in c: bisect for the median.
        let above = |c: f64| (1.0 - p) * erfc(c / SQRT_2) + p * erfc(c / (k * SQRT_2));
        let (mut lo, mut hi) = (0.0, 10.0 * k);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if above(mid) > 0.5 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        MAD_TO_SIGMA * 0.5 * (lo + hi)
    }

    /// The share of the noise beyond `t` robust sigmas, 0..1 (a Gaussian's at 3: 0.0027).
    pub fn tail_share(&self, t: f64) -> f64 {
        let (p, k) = (self.tail_fraction, self.tail_scale.max(1.0));
        let c = t * self.robust_sigma();
        (1.0 - p) * erfc(c / SQRT_2) + p * erfc(c / (k * SQRT_2))
    }

    /// `tail_fraction` and `tail_scale` whose noise has `share_3` of its values beyond 3 robust
    /// sigmas and `share_5` beyond 5 (shares 0..1): for each scale on a log grid from 1 to
    /// `MAX_TAIL_SCALE`, the fraction up to `MAX_TAIL_FRACTION` that meets `share_3` by bisection, then the scale that
    /// comes nearest `share_5` in log, refined on a finer grid around it. A Gaussian's shares
    /// or below give the Gaussian.
    pub fn with_tails(self, share_3: f64, share_5: f64) -> Self {
        let gaussian = Self {
            tail_fraction: 0.0,
            tail_scale: 1.0,
            ..self
        };
        if share_3 <= gaussian.tail_share(3.0) {
            return gaussian;
        }
        // The fraction at scale k that meets share_3, and how far its share_5 is off in log.
        let candidate = |k: f64| {
            let at = |p: f64| Self {
                tail_fraction: p,
                tail_scale: k,
                ..self
            };
            let (mut lo, mut hi) = (0.0, MAX_TAIL_FRACTION);
            if at(hi).tail_share(3.0) < share_3 {
                return (f64::INFINITY, gaussian);
            }
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if at(mid).tail_share(3.0) < share_3 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let shape = at(0.5 * (lo + hi));
            let miss = (shape.tail_share(5.0).max(1e-12) / share_5.max(1e-12))
                .ln()
                .abs();
            (miss, shape)
        };
        let step = MAX_TAIL_SCALE.ln() / TAIL_SCALE_STEPS as f64;
        let best_of = |grid: &mut dyn Iterator<Item = f64>| {
            grid.map(candidate).fold(
                (f64::INFINITY, gaussian),
                |a, b| if b.0 < a.0 { b } else { a },
            )
        };
        let coarse = best_of(&mut (1..=TAIL_SCALE_STEPS).map(|s| (s as f64 * step).exp()));
        let centre = coarse.1.tail_scale.ln();
        let fine = best_of(
            &mut (0..=2 * TAIL_SCALE_STEPS)
                .map(|s| (centre + step * (s as f64 / TAIL_SCALE_STEPS as f64 - 1.0)).exp())
                .filter(|&k| k >= 1.0),
        );
        if fine.0 < coarse.0 { fine.1 } else { coarse.1 }
    }
}

/// The largest correlation `NoiseShape::next_ping` uses, dimensionless (below 1, so that the
/// innovations keep a variance).
const MAX_CORRELATION: f64 = 0.999;
/// The largest `NoiseShape::ping_common_share` used, dimensionless (below 1, so that each
/// beam keeps noise of its own).
const MAX_COMMON_SHARE: f64 = 0.999;
/// The largest tail fraction `NoiseShape::with_tails` tries, 0..1: up to it the share beyond 3
/// robust sigmas grows with the fraction (beyond about 0.35 it falls, as the robust sigma
/// grows with the fraction), so the bisection finds the one root.
const MAX_TAIL_FRACTION: f64 = 0.3;
/// The widest tail scale `NoiseShape::with_tails` tries, dimensionless.
const MAX_TAIL_SCALE: f64 = 30.0;
/// Steps of its log grid of scales.
const TAIL_SCALE_STEPS: usize = 300;
const SQRT_2: f64 = std::f64::consts::SQRT_2;

/// The complementary error function, fractional error below 1.2e-7 everywhere (the Chebyshev
/// fit of Numerical Recipes' `erfcc`).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;

    /// Robust sigma about 0 of a sample (`MAD_TO_SIGMA` times its median |x|).
    fn sample_robust_sigma(v: &[f64]) -> f64 {
        let mut a: Vec<f64> = v.iter().map(|x| x.abs()).collect();
        a.sort_by(f64::total_cmp);
        MAD_TO_SIGMA * a[a.len() / 2]
    }

    /// Lag-1 correlations of values clipped at 3 robust sigmas between neighbouring slots of a
    /// ping and between neighbouring pings of a slot.
    fn clipped_lag1(pings: &[Vec<f64>], sigma: f64) -> [f64; 2] {
        let c = |x: f64| x.clamp(-3.0 * sigma, 3.0 * sigma);
        let correlation = |pairs: &mut dyn Iterator<Item = (f64, f64)>| {
            let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
            for (a, b) in pairs {
                let (a, b) = (c(a), c(b));
                (sxy, sxx, syy) = (sxy + a * b, sxx + a * a, syy + b * b);
            }
            sxy / (sxx * syy).sqrt()
        };
        let across = correlation(
            &mut pings
                .iter()
                .flat_map(|p| p.windows(2).map(|w| (w[0], w[1]))),
        );
        let along = correlation(
            &mut pings
                .windows(2)
                .flat_map(|w| w[0].iter().copied().zip(w[1].iter().copied())),
        );
        [across, along]
    }

    /// Draws 400 pings of 500 slots of `shape`, and checks the measured robust sigma, tail
    /// shares beyond 3 and 5 robust sigmas and (clipped) lag-1 correlations against the
    /// configured shape's.
    #[track_caller]
    fn check(shape: NoiseShape, seed: u64) {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut latent = Vec::new();
        let pings: Vec<Vec<f64>> = (0..400)
            .map(|_| shape.next_ping(&mut rng, &mut latent, 500))
            .collect();
        let all: Vec<f64> = pings.iter().flatten().copied().collect();
        let sigma = sample_robust_sigma(&all);
        assert!(
            (sigma / shape.robust_sigma() - 1.0).abs() < 0.02,
            "robust sigma {sigma} against {}",
            shape.robust_sigma()
        );
        for t in [3.0, 5.0] {
            let got = all.iter().filter(|x| x.abs() > t * sigma).count() as f64 / all.len() as f64;
            let want = shape.tail_share(t);
            // Binomial error of 200 000 draws (fewer independent ones when correlated), plus
            // the sigma's own error moving the threshold.
            let tolerance = 6.0 * (want / all.len() as f64).sqrt() + 0.1 * want + 1e-5;
            assert!(
                (got - want).abs() < tolerance,
                "share beyond {t}: {got} against {want} for {shape:?}"
            );
        }
        // A Gaussian AR(1) clipped at 3 sigmas keeps about its correlation. The tail soundings,
        // clipped, weigh more in the variance than in the covariance and dilute it: it lies
        // between about rho (1 - 3p) and rho.
        let lag1 = clipped_lag1(&pings, sigma);
        for (got, rho) in lag1
            .into_iter()
            .zip([shape.across_correlation, shape.along_correlation])
        {
            let low = rho * (1.0 - 3.0 * shape.tail_fraction) - 0.02;
            assert!(
                (low..rho + 0.02).contains(&got),
                "lag-1 {got} against rho {rho} for {shape:?}"
            );
        }
    }

    #[test]
    fn the_default_shape_is_a_unit_gaussian() {
        let shape = NoiseShape::default();
        assert!(shape.is_default());
        assert!((shape.robust_sigma() - MAD_TO_SIGMA * 0.674_49).abs() < 1e-3);
        assert!((shape.tail_share(3.0) - 0.0027).abs() < 1e-4);
        check(shape, 1);
    }

    /// Half the core's variance common to the ping: beams far apart in a ping share that
    /// covariance, with or without tails (which widen a beam's own noise only), the same beam
    /// in neighbouring pings shares none, and without tails the variance stays 1.
    #[test]
    fn a_common_share_offsets_the_whole_ping() {
        for (tail_fraction, tail_scale) in [(0.0, 1.0), (0.2, 3.0)] {
            let shape = NoiseShape {
                ping_common_share: 0.5,
                tail_fraction,
                tail_scale,
                ..NoiseShape::default()
            };
            let mut rng = StdRng::seed_from_u64(4);
            let mut latent = Vec::new();
            let pings: Vec<Vec<f64>> = (0..4000)
                .map(|_| shape.next_ping(&mut rng, &mut latent, 50))
                .collect();
            let mean = |pairs: Vec<(f64, f64)>| {
                pairs.iter().map(|(a, b)| a * b).sum::<f64>() / pairs.len() as f64
            };
            let far = mean(pings.iter().map(|p| (p[0], p[40])).collect());
            let along = mean(pings.windows(2).map(|w| (w[0][10], w[1][10])).collect());
            assert!(
                (far - 0.5).abs() < 0.06,
                "far {far} with tails {tail_fraction}"
            );
            assert!(
                along.abs() < 0.06,
                "along {along} with tails {tail_fraction}"
            );
            if tail_fraction == 0.0 {
                let var = mean(pings.iter().flatten().map(|&x| (x, x)).collect());
                assert!((var - 1.0).abs() < 0.05, "variance {var}");
            }
        }
    }

    #[test]
    fn erfc_matches_known_values() {
        for (x, want) in [
            (0.0, 1.0),
            (1.0, 0.157_299_207),
            (2.0, 0.004_677_735),
            (-1.0, 1.842_700_793),
        ] {
            assert!((erfc(x) - want).abs() < 1e-7 * want.max(1e-3), "erfc({x})");
        }
    }

    #[test]
    fn the_edge_profile_holds_at_nadir_and_edge() {
        let shape = NoiseShape {
            edge_over_nadir: Some(2.5),
            ..NoiseShape::default()
        };
        assert_eq!(shape.sigma_m(0.04, 30.0, 0.0, 30.0, 50.0), 0.04);
        assert!((shape.sigma_m(0.04, 30.0, -50.0, 30.0, 50.0) - 0.1).abs() < 1e-12);
        assert!((shape.sigma_m(0.04, 30.0, 25.0, 30.0, 50.0) - 0.04 * 1.375).abs() < 1e-12);
        // Without the profile: the slant range's growth.
        let slant = NoiseShape::default().sigma_m(0.04, 30.0, 40.0, 30.0, 50.0);
        assert_eq!(slant, crate::range_sigma_m(0.04, 30.0, 40.0, 30.0));
    }

    proptest! {
        // Seeded, as every randomised test here: the 2 % bound on the robust sigma of a
        // strongly correlated sample holds for these cases, not for every draw.
        #![proptest_config(ProptestConfig {
            cases: 12,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0015),
            ..ProptestConfig::default()
        })]

        /// A seeded sample of any shape has the configured tails and correlation.
        #[test]
        fn a_large_sample_has_the_configured_statistics(
            p in 0.0f64..0.25,
            k in 1.0f64..8.0,
            across in 0.0f64..0.95,
            along in 0.0f64..0.9,
            seed in 0u64..1000,
        ) {
            let shape = NoiseShape {
                tail_fraction: p,
                tail_scale: k,
                across_correlation: across,
                along_correlation: along,
                ping_common_share: 0.0,
                edge_over_nadir: None,
            };
            check(shape, seed);
        }

        /// The tails fitted to a shape's own shares give those shares back.
        #[test]
        fn fitted_tails_give_back_their_shares(p in 0.01f64..0.25, k in 1.5f64..12.0) {
            let shape = NoiseShape {
                tail_fraction: p,
                tail_scale: k,
                ..NoiseShape::default()
            };
            let (s3, s5) = (shape.tail_share(3.0), shape.tail_share(5.0));
            let fit = NoiseShape::default().with_tails(s3, s5);
            prop_assert!((fit.tail_share(3.0) / s3 - 1.0).abs() < 1e-3, "{fit:?}");
            prop_assert!((fit.tail_share(5.0) / s5 - 1.0).abs() < 0.05, "{fit:?} {s5}");
        }
    }
}
