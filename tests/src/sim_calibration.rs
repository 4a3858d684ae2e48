//! The simulator's real-like noise: the range noise (`real::SimulatedNoise`: level and
//! `NoiseShape`) under which the simulated survey's residuals have a real file's statistics,
//! measured the same way (`real::residual_stats`).
//!
//! The target is one real file (`CalibrationParams::target_file`, the R2Sonic survey: the only
//! development file that is a moving survey of several blocks). The noise is fitted on the
//! smooth terrain, whose residuals to the 5 x 5 median are the noise itself (the Gaussian
//! default's lag-1 correlations there are about 0), and the same noise is then used on both
//! terrains, so the rough rows show what the rough terrain's texture adds. Each round simulates
//! the survey, measures it, and moves each parameter by its own statistic: the level by the
//! ratio of the target's robust sigma over the order-1a TVU at its median depth to the
//! simulated one's, the tail shares fed to `NoiseShape::with_tails` by the ratio of the target's
//! to the measured, the edge profile by the ratio of the outer/inner sigmas, the across- and
//! along-track correlations by the differences of the lag-1 correlations.

use crate::real::{self, RealFile, ResidualStats, SimulatedNoise};
use swathclean_core::grid::{GridParams, tensorize};
use swathclean_core::ping::Ping;
use swathclean_sim::{NoiseShape, Terrain};

/// How the calibration runs.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationParams {
    /// The real file whose statistics the simulator is fitted to (its folder's name).
    pub target_file: String,
    /// The terrain the noise is fitted on.
    pub terrain: Terrain,
    /// Pings of the simulated survey measured each round (one block of the real evaluation).
    pub pings: usize,
    /// Rounds of simulate, measure, adjust.
    pub rounds: usize,
    /// The largest across-track correlation tried, dimensionless.
    pub max_correlation: f64,
}

impl Default for CalibrationParams {
    fn default() -> Self {
        Self {
            target_file: "r2sonic2026-sfbay".into(),
            terrain: Terrain::Smooth,
            pings: 256,
            rounds: 8,
            max_correlation: 0.95,
        }
    }
}

/// A file's residual statistics with the level of its noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// The residuals' statistics.
    pub stats: ResidualStats,
    /// Their robust sigma over the order-1a TVU at the file's median depth, dimensionless.
    pub sigma_over_tvu: f64,
}

/// A fitted noise with the statistics it was fitted to and those it gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// The real file's statistics.
    pub target: Measured,
    /// The fitted noise.
    pub noise: SimulatedNoise,
    /// The simulated survey's statistics under `noise`.
    pub simulated: Measured,
}

/// The residual statistics of `pings` cut into blocks of `block_pings`, as the real evaluation
/// measures them, and their level.
pub fn measure(pings: &[Ping], block_pings: usize) -> Measured {
    let grids: Vec<real::ResidualGrid> = pings
        .chunks(block_pings.max(1))
        .map(|chunk| real::residual_grid(&tensorize(chunk, &GridParams::default())))
        .collect();
    let stats = real::residual_stats(&grids);
    let mut depths: Vec<f64> = pings
        .iter()
        .flat_map(|p| p.beams.iter().map(move |b| -p.world(b)[2]))
        .collect();
    let depth = crate::baselines::median(&mut depths);
    Measured {
        stats,
        sigma_over_tvu: stats.sigma_m / real::tvu_1a(depth),
    }
}

/// Fits the noise to `target` (see the module docs).
pub fn fit(target: &Measured, params: &CalibrationParams) -> Calibration {
    let run = |noise: SimulatedNoise| {
        let scene = real::simulated_scene(params.terrain, params.pings, noise);
        measure(&swathclean_sim::simulate(&scene).pings, params.pings)
    };
    let t = &target.stats;
    let mut level = SimulatedNoise::default().range_noise_m;
    let mut shares = [t.tail_share[0], t.tail_share[2]];
    let mut edge = t.outer_over_inner;
    let mut rho = t.lag1.map(|r| r.clamp(0.0, params.max_correlation));
    let noise_of = |level: f64, shares: [f64; 2], edge: f64, rho: [f64; 2]| SimulatedNoise {
        range_noise_m: level,
        shape: NoiseShape {
            across_correlation: rho[0],
            along_correlation: rho[1],
            edge_over_nadir: Some(edge),
            ..NoiseShape::default()
        }
        .with_tails(shares[0], shares[1]),
    };
    let mut noise = noise_of(level, shares, edge, rho);
    let mut simulated = run(noise);
    for _ in 0..params.rounds {
        let s = &simulated.stats;
        if simulated.sigma_over_tvu > 0.0 {
            level *= target.sigma_over_tvu / simulated.sigma_over_tvu;
        }
        for (k, share) in [0, 2].into_iter().zip(&mut shares) {
            if s.tail_share[k] > 0.0 {
                *share = (*share * t.tail_share[k] / s.tail_share[k]).clamp(1e-6, 0.5);
            }
        }
        if s.outer_over_inner > 0.0 {
            edge = (edge * t.outer_over_inner / s.outer_over_inner).max(0.05);
        }
        for (k, r) in rho.iter_mut().enumerate() {
            *r = (*r + t.lag1[k] - s.lag1[k]).clamp(0.0, params.max_correlation);
        }
        noise = noise_of(level, shares, edge, rho);
        simulated = run(noise);
    }
    Calibration {
        target: *target,
        noise,
        simulated,
    }
}

/// The calibration against `params.target_file` among `files`, `None` if it is not there.
pub fn fit_to_files(
    files: &[RealFile],
    block_pings: usize,
    params: &CalibrationParams,
) -> Option<Calibration> {
    let file = files.iter().find(|f| f.name == params.target_file)?;
    Some(fit(&measure(&file.pings, block_pings), params))
}

/// The calibration as a paragraph and a table of the page: the fitted noise, then the target's
/// statistics beside the simulated survey's.
pub fn markdown(c: &Calibration, params: &CalibrationParams) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let sh = &c.noise.shape;
    let _ = writeln!(
        s,
        "\nThe real-like rows' range noise (`Faults::range_noise_m` and `Faults::noise_shape`), fitted by `tests::sim_calibration` to {} on the {:?} terrain in {} rounds and used on both terrains: range-noise-m {:.4}, tail-fraction {:.4}, tail-scale {:.3}, across-correlation {:.3}, along-correlation {:.3}, edge-over-nadir {:.3}. Its statistics, measured as in the table above (sigma / TVU: the robust sigma over the order-1a TVU at the median depth):\n",
        params.target_file,
        params.terrain,
        params.rounds,
        c.noise.range_noise_m,
        sh.tail_fraction,
        sh.tail_scale,
        sh.across_correlation,
        sh.along_correlation,
        sh.edge_over_nadir.unwrap_or(f64::NAN),
    );
    let _ = writeln!(
        s,
        "| | sigma / TVU | > 3 sigma % | > 4 sigma % | > 5 sigma % | outer / inner sigma | lag-1 across | lag-1 along |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for (name, m) in [("target", &c.target), ("simulated", &c.simulated)] {
        let _ = writeln!(
            s,
            "| {name} | {:.4} | {} |",
            m.sigma_over_tvu,
            m.stats.cells()
        );
    }
    s
}

/// The fitted noise as JSON.
pub fn json(c: &Calibration) -> serde_json::Value {
    let sh = &c.noise.shape;
    serde_json::json!({
        "range_noise_m": c.noise.range_noise_m,
        "tail_fraction": sh.tail_fraction,
        "tail_scale": sh.tail_scale,
        "across_correlation": sh.across_correlation,
        "along_correlation": sh.along_correlation,
        "edge_over_nadir": sh.edge_over_nadir,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn simulated(params: &CalibrationParams, noise: SimulatedNoise) -> Measured {
        let scene = real::simulated_scene(params.terrain, params.pings, noise);
        measure(&swathclean_sim::simulate(&scene).pings, params.pings)
    }

    /// A target made by the simulator itself under a known noise is met again: the fitted
    /// noise's survey has the target's level, tail shares, profile and across-track correlation.
    #[test]
    fn a_simulated_target_is_met_again() {
        let params = CalibrationParams {
            pings: 96,
            rounds: 6,
            ..CalibrationParams::default()
        };
        let known = SimulatedNoise {
            range_noise_m: 0.02,
            shape: NoiseShape {
                tail_fraction: 0.06,
                tail_scale: 4.0,
                across_correlation: 0.5,
                along_correlation: 0.3,
                edge_over_nadir: Some(2.0),
            },
        };
        let target = simulated(&params, known);
        let c = fit(&target, &params);
        let (t, s) = (c.target.stats, c.simulated.stats);
        let level = c.simulated.sigma_over_tvu / c.target.sigma_over_tvu;
        assert!((level - 1.0).abs() < 0.05, "level {level}");
        for k in [0, 2] {
            let ratio = s.tail_share[k] / t.tail_share[k];
            assert!(
                (0.8..1.25).contains(&ratio),
                "tail {k}: {s:?} against {t:?}"
            );
        }
        assert!(
            (s.outer_over_inner / t.outer_over_inner - 1.0).abs() < 0.1,
            "{s:?} {t:?}"
        );
        for k in 0..2 {
            assert!(
                (s.lag1[k] - t.lag1[k]).abs() < 0.05,
                "lag-1 {k}: {s:?} {t:?}"
            );
        }
        // The default noise is far from this target, so the checks above can fail.
        let default = simulated(&params, SimulatedNoise::default()).stats;
        assert!((default.lag1[0] - t.lag1[0]).abs() > 0.2, "{default:?}");
        assert!(default.tail_share[2] < 0.5 * t.tail_share[2], "{default:?}");
    }
}
