//! Scoring a cleaner against the simulator's truth, the same way for every method.
//!
//! z error of a cell: the cell's elevation minus the true seafloor at the cell's own x, y (is
//! the output point on the seafloor?), over all cells and over the cells the input left empty.
//! Rejections: a sounding should be rejected exactly when the simulator says it is not seafloor
//! (`SoundingKind::is_seafloor`; objects count as noise, as in the paper's Table 2).

use crate::baselines::{Estimate, cell_xy};
use client::sim::{SceneConfig, Survey, range_sigma_m};
use service::grid::Gridded;

/// The scores of one method on one scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// z RMSE over every cell, metres.
    pub rmse_all_m: f64,
    /// z RMSE over the cells with no input sounding, metres (NaN if none).
    pub rmse_missing_m: f64,
    /// z RMSE over every cell against the true seafloor at the input's x, y (observed cells) or
    /// their along-ping interpolation (holes), metres: the z channel alone, whatever the method
    /// did to x and y. A diagnostic; the headline is `rmse_all_m`.
    pub rmse_at_input_xy_m: f64,
    /// RMS horizontal distance of the cells from the input's positions (observed cells) or
    /// their along-ping interpolation (holes), metres: a cleaner that moves cells shows here.
    pub xy_shift_m: f64,
    /// Rejected soundings that are truly noise, over all rejected (NaN if none rejected or the
    /// method does not reject).
    pub precision: f64,
    /// Noise soundings rejected, over all noise soundings (NaN if the scene has no noise; 0 for a
    /// method that does not reject).
    pub recall: f64,
    /// Seafloor soundings rejected, over all seafloor soundings.
    pub false_reject_rate: f64,
}

impl Score {
    /// The score of a method that was not run: every figure NaN.
    pub fn not_run() -> Self {
        Self {
            rmse_all_m: f64::NAN,
            rmse_missing_m: f64::NAN,
            rmse_at_input_xy_m: f64::NAN,
            xy_shift_m: f64::NAN,
            precision: f64::NAN,
            recall: f64::NAN,
            false_reject_rate: f64::NAN,
        }
    }
}

fn rmse(sum2: f64, n: usize) -> f64 {
    if n == 0 {
        f64::NAN
    } else {
        (sum2 / n as f64).sqrt()
    }
}

/// Scores `estimate` of the scene `survey`, gridded as `grid`.
pub fn score(survey: &Survey, grid: &Gridded, estimate: &Estimate) -> Score {
    let n = grid.n_pings * grid.n_bins;
    let (mut all2, mut miss2, mut n_miss) = (0.0, 0.0, 0);
    let (x0, y0) = cell_xy(grid);
    let (mut shift2, mut at_input2) = (0.0, 0.0);
    for k in 0..n {
        shift2 += (estimate.x[k] - x0[k]).powi(2) + (estimate.y[k] - y0[k]).powi(2);
        at_input2 += (estimate.z[k] - survey.seafloor.z(x0[k], y0[k])).powi(2);
        let e = estimate.z[k] - survey.seafloor.z(estimate.x[k], estimate.y[k]);
        all2 += e * e;
        if !grid.mask[k] {
            miss2 += e * e;
            n_miss += 1;
        }
    }
    let (mut tp, mut fp, mut noise, mut floor) = (0usize, 0usize, 0usize, 0usize);
    for (s, truth) in survey.truth.iter().flatten().enumerate() {
        let rejected = estimate.rejected.as_ref().is_some_and(|r| r[s]);
        if truth.kind.is_seafloor() {
            floor += 1;
            fp += usize::from(rejected);
        } else {
            noise += 1;
            tp += usize::from(rejected);
        }
    }
    let ratio = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    Score {
        rmse_all_m: rmse(all2, n),
        rmse_missing_m: rmse(miss2, n_miss),
        rmse_at_input_xy_m: rmse(at_input2, n),
        xy_shift_m: rmse(shift2, n),
        precision: if estimate.rejected.is_some() {
            ratio(tp, tp + fp)
        } else {
            f64::NAN
        },
        recall: ratio(tp, noise),
        false_reject_rate: ratio(fp, floor),
    }
}

/// What a detector that knows the truth would reach: the best recall there is at a given
/// false-reject rate, to read the methods' recall against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Oracle {
    /// Noise soundings rejected, over all noise soundings (NaN if the scene has no noise).
    pub recall: f64,
    /// Seafloor soundings rejected, over all seafloor soundings: at most the rate asked for.
    pub false_reject_rate: f64,
}

/// The detector that knows the true seafloor under every sounding and the sounding's noise
/// sigma (`range_sigma_m` at the seafloor): it rejects the soundings farther than `c` sigmas
/// from the seafloor, `c` the smallest cut that rejects at most `false_reject_rate` of the
/// seafloor soundings (a rate computed as a count over them gives that count back). A scene
/// without range noise is cut in metres; a non-finite rate scores NaN.
pub fn oracle(survey: &Survey, config: &SceneConfig, false_reject_rate: f64) -> Oracle {
    if !false_reject_rate.is_finite() {
        return Oracle {
            recall: f64::NAN,
            false_reject_rate: f64::NAN,
        };
    }
    let noise_m = config.faults.range_noise_m;
    let (mut floor, mut noise) = (Vec::new(), Vec::new());
    for (ping, truth) in survey.pings.iter().zip(&survey.truth) {
        let vehicle_z = ping.header.origin_z_m;
        for (beam, t) in ping.beams.iter().zip(truth) {
            let below = vehicle_z - t.seafloor_z_m;
            let sigma = range_sigma_m(noise_m, config.altitude_m, beam.across_m.into(), below);
            let sigma = if sigma > 0.0 { sigma } else { 1.0 };
            let u = (ping.world(beam)[2] - t.seafloor_z_m).abs() / sigma;
            if t.kind.is_seafloor() {
                floor.push(u);
            } else {
                noise.push(u);
            }
        }
    }
    if noise.is_empty() {
        return Oracle {
            recall: f64::NAN,
            false_reject_rate: 0.0,
        };
    }
    // Descending: the cut is the largest `u` that must stay, so that at most `allowed` of
    // the seafloor soundings lie beyond it (ties stay).
    floor.sort_by(|a, b| b.total_cmp(a));
    // The nudge absorbs the rounding of `count / n * n` (sometimes just below the count).
    let allowed =
        (false_reject_rate.clamp(0.0, 1.0) * floor.len() as f64 * (1.0 + 1e-12)).floor() as usize;
    let cut = floor.get(allowed).copied().unwrap_or(0.0);
    let beyond = |v: &[f64]| v.iter().filter(|&&u| u > cut).count();
    Oracle {
        recall: beyond(&noise) as f64 / noise.len() as f64,
        false_reject_rate: beyond(&floor) as f64 / floor.len().max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baselines::grid_z;
    use client::sim::{Faults, SceneConfig, SoundingKind, simulate};
    use service::grid::{GridParams, tensorize};

    /// A small smooth scene with 12 % of cells missing and noise above and below.
    fn scene() -> (Survey, Gridded) {
        let cfg = SceneConfig {
            seed: 3,
            pings: 24,
            beams: 32,
            nadir_gap_m: 0.0,
            faults: Faults {
                missing_fraction: 0.12,
                noise_above: 0.05,
                noise_below: 0.05,
                ..Faults::none()
            },
            ..SceneConfig::default()
        };
        let survey = simulate(&cfg);
        let grid = tensorize(&survey.pings, &GridParams::default());
        (survey, grid)
    }

    /// The truth itself: every cell on the seafloor at the input's x, y.
    fn perfect(survey: &Survey, grid: &Gridded, rejected: Option<Vec<bool>>) -> Estimate {
        let (x, y) = cell_xy(grid);
        let z = x
            .iter()
            .zip(&y)
            .map(|(&x, &y)| survey.seafloor.z(x, y))
            .collect();
        Estimate { x, y, z, rejected }
    }

    fn truth_rejections(survey: &Survey) -> Vec<bool> {
        survey
            .truth
            .iter()
            .flatten()
            .map(|t| !t.kind.is_seafloor())
            .collect()
    }

    #[track_caller]
    fn check(got: f64, expected: f64) {
        assert!(
            (got - expected).abs() <= 1e-12 * expected.abs().max(1.0),
            "got {got}, expected {expected}"
        );
    }

    #[test]
    fn the_truth_scores_zero_error_and_perfect_detection() {
        let (survey, grid) = scene();
        let s = score(
            &survey,
            &grid,
            &perfect(&survey, &grid, Some(truth_rejections(&survey))),
        );
        check(s.rmse_all_m, 0.0);
        check(s.rmse_missing_m, 0.0);
        check(s.rmse_at_input_xy_m, 0.0);
        check(s.xy_shift_m, 0.0);
        check(s.precision, 1.0);
        check(s.recall, 1.0);
        check(s.false_reject_rate, 0.0);
    }

    #[test]
    fn a_constant_offset_is_its_own_rmse_on_all_and_missing_cells() {
        let (survey, grid) = scene();
        let mut e = perfect(&survey, &grid, None);
        let n = e.z.len();
        for (k, z) in e.z.iter_mut().enumerate() {
            // 0.3 m too high on holes, 0.1 m too low elsewhere.
            *z += if grid.mask[k] { -0.1 } else { 0.3 };
        }
        let n_missing = grid.mask.iter().filter(|&&m| !m).count();
        assert!(n_missing > 0 && n_missing < n);
        let s = score(&survey, &grid, &e);
        check(s.rmse_missing_m, 0.3);
        let all = ((0.01 * (n - n_missing) as f64 + 0.09 * n_missing as f64) / n as f64).sqrt();
        check(s.rmse_all_m, all);
        // A method that rejects nothing: no precision, zero recall.
        assert!(s.precision.is_nan());
        check(s.recall, 0.0);
        check(s.false_reject_rate, 0.0);
    }

    #[test]
    fn a_sideways_shift_is_scored_where_the_cell_went() {
        let (survey, grid) = scene();
        let mut e = perfect(&survey, &grid, None);
        for x in &mut e.x {
            *x += 2.0;
        }
        let s = score(&survey, &grid, &e);
        check(s.xy_shift_m, 2.0);
        // z is right at the input's x, y, but wrong where the cell claims to be.
        check(s.rmse_at_input_xy_m, 0.0);
        assert!(s.rmse_all_m > 0.0);
    }

    #[test]
    fn precision_recall_count_soundings_not_cells() {
        let (survey, grid) = scene();
        let kinds: Vec<SoundingKind> = survey.truth.iter().flatten().map(|t| t.kind).collect();
        let noise = kinds.iter().filter(|k| !k.is_seafloor()).count();
        let floor = kinds.len() - noise;
        assert!(noise > 10, "the scene has noise");
        // Reject every noise sounding but the first, and the first 7 seafloor soundings.
        let mut rejected = vec![false; kinds.len()];
        let (mut skipped, mut wrong) = (false, 0);
        for (r, k) in rejected.iter_mut().zip(&kinds) {
            if !k.is_seafloor() {
                *r = skipped;
                skipped = true;
            } else if wrong < 7 {
                *r = true;
                wrong += 1;
            }
        }
        let s = score(&survey, &grid, &perfect(&survey, &grid, Some(rejected)));
        let tp = (noise - 1) as f64;
        check(s.precision, tp / (tp + 7.0));
        check(s.recall, tp / noise as f64);
        check(s.false_reject_rate, 7.0 / floor as f64);
    }

    #[test]
    fn a_scene_without_noise_has_no_recall() {
        let cfg = SceneConfig {
            pings: 8,
            beams: 16,
            faults: Faults::none(),
            ..SceneConfig::default()
        };
        let survey = simulate(&cfg);
        let grid = tensorize(&survey.pings, &GridParams::default());
        let zin: Vec<f64> = grid_z(&grid).iter().map(|z| z + grid.origin[2]).collect();
        let (x, y) = cell_xy(&grid);
        let e = Estimate {
            x,
            y,
            z: zin,
            rejected: Some(vec![false; survey.n_soundings()]),
        };
        let s = score(&survey, &grid, &e);
        assert!(s.recall.is_nan() && s.precision.is_nan() && s.rmse_missing_m.is_nan());
        // The input itself is the seafloor up to the f32 offsets of the wire.
        assert!(s.rmse_all_m < 1e-4, "{}", s.rmse_all_m);
    }

    /// The truth-knowing detector rejects every gross error (1 m and more off the seafloor)
    /// at 1 % of false rejects, keeps to the rate it is given, and recalls fewer of the small
    /// spikes inside the seafloor band the fewer false rejects it may make.
    #[test]
    fn the_truth_knowing_detector_keeps_to_its_rate() {
        let cfg = SceneConfig {
            seed: 5,
            pings: 60,
            beams: 64,
            nadir_gap_m: 0.0,
            faults: Faults {
                range_noise_m: 0.05,
                noise_above: 0.03,
                noise_below: 0.03,
                ..Faults::none()
            },
            ..SceneConfig::default()
        };
        let gross = oracle(&simulate(&cfg), &cfg, 0.01);
        check(gross.recall, 1.0);
        assert!(
            gross.false_reject_rate <= 0.01 && gross.false_reject_rate > 0.009,
            "{gross:?}"
        );
        let inside = SceneConfig {
            faults: Faults {
                noise_inside: 0.05,
                ..cfg.faults.clone()
            },
            ..cfg.clone()
        };
        let survey = simulate(&inside);
        let [strict, loose] = [0.001, 0.01].map(|rate| oracle(&survey, &inside, rate));
        assert!(
            strict.recall < loose.recall && loose.recall < 1.0,
            "{strict:?} {loose:?}"
        );
        // A rate given as a count over the seafloor soundings gets that count exactly.
        let n_floor = survey
            .truth
            .iter()
            .flatten()
            .filter(|t| t.kind.is_seafloor())
            .count();
        for count in [1, 7, 29, 36] {
            let rate = count as f64 / n_floor as f64;
            let got = oracle(&survey, &inside, rate).false_reject_rate * n_floor as f64;
            assert_eq!(got.round() as usize, count, "rate {rate}");
        }
        assert!(oracle(&survey, &inside, f64::NAN).recall.is_nan());
        let clean = SceneConfig {
            faults: Faults {
                range_noise_m: 0.05,
                ..Faults::none()
            },
            ..cfg
        };
        assert!(oracle(&simulate(&clean), &clean, 0.01).recall.is_nan());
    }

    /// `range_sigma_m` is the simulator's noise: the seafloor soundings' errors over it have
    /// unit variance, at nadir and at the swath's edges alike.
    #[test]
    fn the_seafloor_errors_over_their_sigma_are_unit_normal() {
        let cfg = SceneConfig {
            seed: 8,
            pings: 80,
            beams: 96,
            faults: Faults {
                range_noise_m: 0.05,
                ..Faults::none()
            },
            ..SceneConfig::default()
        };
        let survey = simulate(&cfg);
        let (mut inner, mut outer) = (Vec::new(), Vec::new());
        for (ping, truth) in survey.pings.iter().zip(&survey.truth) {
            for (beam, t) in ping.beams.iter().zip(truth) {
                let below = ping.header.origin_z_m - t.seafloor_z_m;
                let across = f64::from(beam.across_m);
                let sigma = range_sigma_m(0.05, cfg.altitude_m, across, below);
                let u = (ping.world(beam)[2] - t.seafloor_z_m) / sigma;
                if across.abs() < 0.25 * cfg.swath_width_m {
                    inner.push(u);
                } else {
                    outer.push(u);
                }
            }
        }
        for (name, u) in [("inner", inner), ("outer", outer)] {
            let var = u.iter().map(|u| u * u).sum::<f64>() / u.len() as f64;
            assert!(
                (var - 1.0).abs() < 0.08,
                "{name}: variance {var} over {}",
                u.len()
            );
        }
    }
}
