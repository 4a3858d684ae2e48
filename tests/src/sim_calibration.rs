//! The simulator's real-like noise and texture: the range noise (`real::SimulatedNoise`: level
//! and `NoiseShape`) under which the simulated survey's residuals have a real file's
//! statistics, measured the same way (`real::residual_stats`), and the rough terrain's texture
//! under which its relief has the file's.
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
//! along-track correlations by the differences of the lag-1 correlations, the share common to
//! a ping by the difference of the correlations between beams `real::FAR_ACROSS_CELLS` apart.
//!
//! Then the rough terrain's texture (`swathclean_sim::Texture`) is fitted under that noise, to
//! the target's relief: the RMS second differences of its 5 x 5 median surface
//! (`ResidualStats::texture_m`) at the two longer lags, the geometric mean of across and along
//! track, over the order-1a TVU. Each round moves the detail's scale by the ratio of the
//! target's relief at the shorter lag to the simulated one's, and the Hurst exponent by the
//! difference of the two relief slopes (log relief over log lag). Measured in cells and TVUs,
//! the texture is what the cleaner sees of a file; the simulator's survey has its own depth and
//! beam spacing.

use crate::real::{self, RealFile, ResidualStats, SimulatedNoise};
use swathclean_core::grid::{GridParams, tensorize};
use swathclean_core::ping::Ping;
use swathclean_sim::{NoiseShape, Terrain, Texture};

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
    /// The most rounds of the texture's fit, on the rough terrain under the fitted noise.
    pub texture_rounds: usize,
    /// The texture's fit stops when both reliefs are within this share of the target's,
    /// dimensionless.
    pub texture_tolerance: f64,
    /// The Hurst exponents tried, dimensionless.
    pub hurst_range: (f64, f64),
    /// The detail scales tried, dimensionless (1: the rough terrain as designed).
    pub detail_scale_range: (f64, f64),
}

impl Default for CalibrationParams {
    fn default() -> Self {
        Self {
            target_file: "r2sonic2026-sfbay".into(),
            terrain: Terrain::Smooth,
            pings: 256,
            rounds: 8,
            max_correlation: 0.95,
            texture_rounds: 12,
            texture_tolerance: 0.02,
            hurst_range: (0.2, 1.0),
            detail_scale_range: (0.01, 4.0),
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
    /// The order-1a TVU at the file's median depth, metres.
    pub tvu_m: f64,
}

/// The indices in `real::TEXTURE_LAGS_CELLS` of the two lags the texture is fitted at.
const RELIEF_LAGS: [usize; 2] = [1, 2];

/// The relief the texture is fitted to, of `target` and of `simulated` alike: at the two
/// longer lags of `real::TEXTURE_LAGS_CELLS`, the geometric mean of the texture over the
/// directions finite in both (across alone where the target is too short along track), over
/// each one's TVU; `None` where no direction is finite in both.
pub fn reliefs(target: &Measured, simulated: &Measured) -> Option<[[f64; 2]; 2]> {
    let lags = RELIEF_LAGS;
    let finite = |m: &Measured, d: usize| lags.iter().all(|&k| m.stats.texture_m[d][k].is_finite());
    let directions: Vec<usize> = (0..2)
        .filter(|&d| finite(target, d) && finite(simulated, d))
        .collect();
    if directions.is_empty() {
        return None;
    }
    let relief = |m: &Measured| {
        lags.map(|k| {
            let log_mean = directions
                .iter()
                .map(|&d| m.stats.texture_m[d][k].ln())
                .sum::<f64>()
                / directions.len() as f64;
            log_mean.exp() / m.tvu_m
        })
    };
    Some([relief(target), relief(simulated)])
}

/// A fitted noise and texture with the statistics they were fitted to and those they give.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// The real file's statistics.
    pub target: Measured,
    /// The fitted noise.
    pub noise: SimulatedNoise,
    /// The simulated survey's statistics under `noise`, on the terrain it was fitted on.
    pub simulated: Measured,
    /// The fitted texture of the rough terrain.
    pub texture: Texture,
    /// The rounds its fit took.
    pub texture_rounds: usize,
    /// Whether the fit met the target's relief within `CalibrationParams::texture_tolerance`.
    pub texture_met: bool,
    /// The rough survey's statistics under `noise`: with the designed texture, and with the
    /// fitted one.
    pub rough: [Measured; 2],
}

/// The simulated survey of `params` on `terrain` of `texture`, measured.
fn simulate(
    params: &CalibrationParams,
    terrain: Terrain,
    texture: Texture,
    noise: SimulatedNoise,
) -> Measured {
    let scene = real::simulated_scene(terrain, texture, params.pings, noise);
    measure(&swathclean_sim::simulate(&scene).pings, params.pings)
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
    let tvu_m = real::tvu_1a(depth);
    Measured {
        stats,
        sigma_over_tvu: stats.sigma_m / tvu_m,
        tvu_m,
    }
}

/// Fits the noise and then the texture to `target` (see the module docs).
pub fn fit(target: &Measured, params: &CalibrationParams) -> Calibration {
    let (noise, simulated) = fit_noise(target, params);
    let t = fit_texture(target, noise, params);
    Calibration {
        target: *target,
        noise,
        simulated,
        texture: t.texture,
        texture_rounds: t.rounds,
        texture_met: t.met,
        rough: [t.designed, t.fitted],
    }
}

/// The rough terrain's texture fitted to a target (`fit_texture`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TextureFit {
    /// The fitted texture.
    pub texture: Texture,
    /// The rounds it took.
    pub rounds: usize,
    /// Whether both reliefs came within `CalibrationParams::texture_tolerance` of the target's.
    pub met: bool,
    /// The rough survey's statistics with the designed texture, and with the fitted one.
    pub designed: Measured,
    /// See `designed`.
    pub fitted: Measured,
}

/// The rough terrain's texture fitted to `target` under `noise` (see the module docs).
pub fn fit_texture(
    target: &Measured,
    noise: SimulatedNoise,
    params: &CalibrationParams,
) -> TextureFit {
    let [short, long] = RELIEF_LAGS.map(|k| real::TEXTURE_LAGS_CELLS[k] as f64);
    let slope = |r: [f64; 2]| (r[1] / r[0]).ln() / (long / short).ln();
    let mut texture = Texture::default();
    let designed = simulate(params, Terrain::Rough, texture, noise);
    let mut fitted = designed;
    let (mut rounds, mut met) = (0, false);
    while let Some([goal, got]) = reliefs(target, &fitted) {
        if !goal.iter().chain(&got).all(|v| v.is_finite() && *v > 0.0) {
            break;
        }
        met = goal
            .iter()
            .zip(&got)
            .all(|(g, s)| (s / g - 1.0).abs() <= params.texture_tolerance);
        if met || rounds == params.texture_rounds {
            break;
        }
        rounds += 1;
        texture.detail_scale = (texture.detail_scale * goal[0] / got[0])
            .clamp(params.detail_scale_range.0, params.detail_scale_range.1);
        texture.hurst = (texture.hurst + slope(goal) - slope(got))
            .clamp(params.hurst_range.0, params.hurst_range.1);
        fitted = simulate(params, Terrain::Rough, texture, noise);
    }
    TextureFit {
        texture,
        rounds,
        met,
        designed,
        fitted,
    }
}

/// The noise fitted to `target` on `params.terrain`, with its survey's statistics.
fn fit_noise(target: &Measured, params: &CalibrationParams) -> (SimulatedNoise, Measured) {
    let run = |noise: SimulatedNoise| simulate(params, params.terrain, Texture::default(), noise);
    let t = &target.stats;
    let mut level = SimulatedNoise::default().range_noise_m;
    let mut shares = [t.tail_share[0], t.tail_share[2]];
    let mut edge = t.outer_over_inner;
    let mut rho = t.lag1.map(|r| r.clamp(0.0, params.max_correlation));
    let far = |st: &ResidualStats| {
        if st.far_across.is_finite() {
            st.far_across
        } else {
            0.0
        }
    };
    let mut common = far(t).clamp(0.0, params.max_correlation);
    let noise_of =
        |level: f64, shares: [f64; 2], edge: f64, rho: [f64; 2], common: f64| SimulatedNoise {
            range_noise_m: level,
            shape: NoiseShape {
                across_correlation: rho[0],
                along_correlation: rho[1],
                ping_common_share: common,
                edge_over_nadir: Some(edge),
                ..NoiseShape::default()
            }
            .with_tails(shares[0], shares[1]),
        };
    let mut noise = noise_of(level, shares, edge, rho, common);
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
        common = (common + far(t) - far(s)).clamp(0.0, params.max_correlation);
        noise = noise_of(level, shares, edge, rho, common);
        simulated = run(noise);
    }
    (noise, simulated)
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
        "\nThe real-like rows' range noise (`Faults::range_noise_m` and `Faults::noise_shape`), fitted by `tests::sim_calibration` to {} on the {:?} terrain in {} rounds and used on both terrains: range-noise-m {:.4}, tail-fraction {:.4}, tail-scale {:.3}, across-correlation {:.3}, along-correlation {:.3}, ping-common-share {:.3}, edge-over-nadir {:.3}. Its statistics, measured as in the table above (sigma / TVU: the robust sigma over the order-1a TVU at the median depth):\n",
        params.target_file,
        params.terrain,
        params.rounds,
        c.noise.range_noise_m,
        sh.tail_fraction,
        sh.tail_scale,
        sh.across_correlation,
        sh.along_correlation,
        sh.ping_common_share,
        sh.edge_over_nadir.unwrap_or(f64::NAN),
    );
    let _ = writeln!(
        s,
        "| | sigma / TVU | > 3 sigma % | > 4 sigma % | > 5 sigma % | outer / inner sigma | lag-1 across | lag-1 along | lag-{} across |",
        real::FAR_ACROSS_CELLS
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for (name, m) in [("target", &c.target), ("simulated", &c.simulated)] {
        let _ = writeln!(
            s,
            "| {name} | {:.4} | {} |",
            m.sigma_over_tvu,
            m.stats.cells()
        );
    }
    let _ = writeln!(
        s,
        "\nThe real-like rough row's texture (`SceneConfig::texture`), fitted by `tests::sim_calibration` on the Rough terrain under that noise in {} rounds ({}): detail-scale {:.3} (1: as designed), hurst {:.3} (designed: {:.1}). Its relief, measured as in the texture table above (in TVUs of order 1a at the median depth), beside the target's and the designed texture's under the same noise:\n",
        c.texture_rounds,
        if c.texture_met {
            format!(
                "its relief at {:?} cells within {:.0} % of the target's",
                RELIEF_LAGS.map(|k| real::TEXTURE_LAGS_CELLS[k]),
                100.0 * params.texture_tolerance
            )
        } else {
            "not met: the last round's texture".to_string()
        },
        c.texture.detail_scale,
        c.texture.hurst,
        Texture::default().hurst,
    );
    let _ = writeln!(s, "{}", real::texture_header(""));
    for (name, m) in [
        ("target".to_string(), &c.target),
        (
            format!("simulated {:?}, fitted noise", params.terrain).to_lowercase(),
            &c.simulated,
        ),
        ("simulated rough, designed texture".to_string(), &c.rough[0]),
        ("simulated rough, fitted texture".to_string(), &c.rough[1]),
    ] {
        let _ = writeln!(s, "| {name} | {} |", real::texture_cells(&m.stats, m.tvu_m));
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
        "ping_common_share": sh.ping_common_share,
        "edge_over_nadir": sh.edge_over_nadir,
        "texture_detail_scale": c.texture.detail_scale,
        "texture_hurst": c.texture.hurst,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A target made by the simulator itself under a known noise is met again: the fitted
    /// noise's survey has the target's level, tail shares, profile and correlations.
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
                ping_common_share: 0.2,
                edge_over_nadir: Some(2.0),
            },
        };
        let target = simulate(&params, params.terrain, Texture::default(), known);
        let (_, fitted) = fit_noise(&target, &params);
        let (t, s) = (target.stats, fitted.stats);
        let level = fitted.sigma_over_tvu / target.sigma_over_tvu;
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
        assert!((s.far_across - t.far_across).abs() < 0.05, "{s:?} {t:?}");
        // The default noise is far from this target, so the checks above can fail.
        let default = simulate(
            &params,
            params.terrain,
            Texture::default(),
            SimulatedNoise::default(),
        )
        .stats;
        assert!((default.lag1[0] - t.lag1[0]).abs() > 0.2, "{default:?}");
        assert!(t.far_across - default.far_across > 0.1, "{default:?}");
        assert!(default.tail_share[2] < 0.5 * t.tail_share[2], "{default:?}");
    }

    /// A rough target made by the simulator under a known texture, on another seed's terrain,
    /// is met from the designed texture (far from it), and the texture found is near the one
    /// that made it.
    #[test]
    fn a_simulated_texture_is_met_again() {
        let params = CalibrationParams {
            pings: 96,
            texture_tolerance: 0.03,
            ..CalibrationParams::default()
        };
        let noise = SimulatedNoise::default();
        let known = Texture {
            detail_scale: 0.4,
            hurst: 0.5,
        };
        let scene = swathclean_sim::SceneConfig {
            seed: 5,
            ..real::simulated_scene(Terrain::Rough, known, params.pings, noise)
        };
        let target = measure(&swathclean_sim::simulate(&scene).pings, params.pings);
        let fit = fit_texture(&target, noise, &params);
        assert!(fit.met && fit.rounds > 0, "{fit:?}");
        let [goal, designed] = reliefs(&target, &fit.designed).expect("reliefs");
        assert!(designed[0] > 1.3 * goal[0], "{designed:?} {goal:?}");
        let scale = fit.texture.detail_scale / known.detail_scale;
        assert!((0.6..1.6).contains(&scale), "{fit:?}");
    }
}
