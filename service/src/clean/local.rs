//! The local scale of z by empirical Bayes (issue 8): the detail the low rank leaves in the
//! residual, recovered by a Wiener smoother whose prior is read off the residual's variogram.
//!
//! After the factorisation, the residual `r = y_z − ⟨x_z⟩ − ⟨s_z⟩` of the observed cells that
//! are not outliers is noise plus whatever of the seafloor the low rank does not represent.
//! The two differ in space: the noise is white, the detail is correlated from cell to cell.
//! The residual's variogram `γ(h) = ½ E[(r_u − r_{u+h})²]` at lags 1 and 2 along each
//! direction gives the noise (the nugget, `2γ(1) − γ(2)`, the linear extrapolation to lag 0;
//! the smaller of the two directions' estimates) and the detail's own neighbour differences
//! (`2(γ(1) − nugget)` per direction). Those set the prior of a detail field `d`, a first-order
//! Gaussian Markov random field with precision `κ_dir` per direction for which the expected
//! squared neighbour difference is the measured one (`κ = 1 / (2 δ)`, from the effective
//! resistance ½ of an edge of the infinite isotropic lattice; with unequal directions the
//! relation is approximate and shrinks the anisotropy), and its noise precision per bin (the
//! bin's residual variance times the pooled noise fraction). The posterior mean solves
//! `(T + κ_a L_a + κ_c L_c) d = T r` (T the noise precisions on the used cells) by the detail
//! field's Jacobi-preconditioned CG (`detail::gradient_field_mean`); the output on every
//! observed cell is `⟨x_z⟩ + d`, and its variance gains `1 / A_jj`, the conditional variance
//! of `d` there (a lower estimate of its marginal).
//!
//! On a residual that is white (a smooth seafloor the low rank represents) the nugget is about
//! the whole variance and `d` is far below the noise: the nugget is the smaller of two noisy
//! estimates, so a little share remains (the unit test: under 0.2 noise sigmas added on white
//! noise; the reference scene moves from 0.0186 to 0.0188 m). No parameter is tuned. The cells
//! without a sounding are left to `fill`, which reads the corrected surface around them.
//!
//! Pure: no IPC, threads, clocks or I/O.

use super::detail::gradient_field_mean;

/// What the local scale did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LocalDetail {
    /// The detail's share of the residual variance, 0..1 (0: no detail, nothing changed).
    pub share: f64,
    /// The noise variance read off the variogram (the nugget), input unit².
    pub nugget: f64,
    /// The RMS of the detail added to the observed cells, input unit.
    pub rms: f64,
    /// CG iterations of the solve.
    pub cg_iters: usize,
}

/// The noise variance taken, as a fraction of the residual's, when the variogram measures
/// none in any direction.
const NUGGET_FLOOR: f64 = 1e-3;
/// Relative residual at which the CG solve stops: the detail is needed to a small fraction
/// of itself, and each CG iteration costs a pass over the block.
const CG_TOL: f64 = 1e-4;

/// Adds the local detail to `z` (the `m x i` low-rank z, row-major) on the observed cells and
/// its variance to `var` (see the module docs). `r` is the residual `y − ⟨x⟩ − ⟨s⟩` of every
/// cell, read only where `used` (observed, not an outlier); `observed` are the cells that
/// receive the detail (all observed cells, outliers included: their replacement is the low
/// rank plus the detail around them).
pub(crate) fn add_detail(
    z: &mut [f64],
    var: &mut [f64],
    r: &[f64],
    used: &[bool],
    observed: &[bool],
    m: usize,
    i: usize,
) -> LocalDetail {
    let n = m * i;
    assert!(z.len() == n && var.len() == n && r.len() == n);
    assert!(used.len() == n && observed.len() == n);
    let mut report = LocalDetail::default();
    // Variogram at lags 1 and 2 along (step i) and across (step 1) track.
    // Pairs of used cells in two aligned runs: the sum of squared differences and the count.
    let pairs = |(x, ux): (&[f64], &[bool]), (y, uy): (&[f64], &[bool]), acc: &mut (f64, usize)| {
        for ((a, &p), (b, &q)) in x.iter().zip(ux).zip(y.iter().zip(uy)) {
            if p && q {
                acc.0 += (a - b).powi(2);
                acc.1 += 1;
            }
        }
    };
    let gamma = |dir: usize, lag: usize| -> Option<f64> {
        let mut acc = (0.0, 0usize);
        if dir == 0 {
            let off = lag * i;
            if off < n {
                pairs(
                    (&r[..n - off], &used[..n - off]),
                    (&r[off..], &used[off..]),
                    &mut acc,
                );
            }
        } else if lag < i {
            for (rr, uu) in r.chunks_exact(i).zip(used.chunks_exact(i)) {
                pairs(
                    (&rr[..i - lag], &uu[..i - lag]),
                    (&rr[lag..], &uu[lag..]),
                    &mut acc,
                );
            }
        }
        (acc.1 >= 16).then(|| 0.5 * acc.0 / acc.1 as f64)
    };
    let var_r = {
        let (mut ss, mut cnt) = (0.0, 0usize);
        for k in (0..n).filter(|&k| used[k]) {
            ss += r[k] * r[k];
            cnt += 1;
        }
        if cnt < 16 {
            return report;
        }
        ss / cnt as f64
    };
    // Along track (between pings), then across (between bins).
    let g: Vec<Option<(f64, f64)>> = [0, 1]
        .iter()
        .map(|&dir| Some((gamma(dir, 1)?, gamma(dir, 2)?)))
        .collect();
    if !var_r.is_finite() || var_r <= 0.0 {
        return report;
    }
    // Each direction's estimate, if it is one: an extrapolation at or below 0 (a detail so
    // smooth against the noise that the variogram bends up between lags 1 and 2) measures
    // no noise there. With no estimate left the noise is taken as nil but for a floor, so
    // the detail is the residual.
    let nugget = g
        .iter()
        .flatten()
        .map(|&(g1, g2)| (2.0 * g1 - g2).min(g1))
        .filter(|e| e.is_finite() && *e > 0.0)
        .fold(f64::INFINITY, f64::min);
    let nugget = if nugget.is_finite() {
        nugget
    } else if g
        .iter()
        .flatten()
        .all(|&(g1, g2)| g1.is_finite() && g2.is_finite())
    {
        NUGGET_FLOOR * var_r
    } else {
        return report;
    };
    let share = (1.0 - nugget / var_r).clamp(0.0, 1.0);
    report.nugget = nugget;
    report.share = share;
    if share <= 0.0 {
        return report;
    }
    // κ per direction from the detail's own neighbour differences; a direction without a
    // measurable one is tied as tightly as the other.
    let delta: Vec<Option<f64>> = g
        .iter()
        .map(|v| v.map(|(g1, _)| 2.0 * (g1 - nugget)).filter(|&d| d > 0.0))
        .collect();
    let fallback = delta
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    if !fallback.is_finite() {
        return report;
    }
    let kappa = [0, 1].map(|d| 1.0 / (2.0 * delta[d].unwrap_or(fallback)));
    // Noise precision per bin: the bin's residual variance times the noise fraction.
    let mut bin_var = vec![(0.0, 0usize); i];
    for k in (0..n).filter(|&k| used[k]) {
        bin_var[k % i].0 += r[k] * r[k];
        bin_var[k % i].1 += 1;
    }
    let tau_bin: Vec<f64> = bin_var
        .iter()
        .map(|&(ss, c)| {
            let v = if c >= 8 { ss / c as f64 } else { var_r };
            1.0 / ((1.0 - share) * v).max(nugget * 1e-3)
        })
        .collect();
    let t: Vec<f64> = (0..n)
        .map(|k| if used[k] { tau_bin[k % i] } else { 0.0 })
        .collect();
    let b: Vec<f64> = (0..n)
        .map(|k| t[k] * if used[k] { r[k] } else { 0.0 })
        .collect();
    let (d, diag, cg_iters) = gradient_field_mean(m, i, t, kappa, &b, CG_TOL);
    report.cg_iters = cg_iters;
    let mut ss = 0.0;
    let mut cnt = 0usize;
    for k in (0..n).filter(|&k| observed[k]) {
        z[k] += d[k];
        var[k] += 1.0 / diag[k];
        ss += d[k] * d[k];
        cnt += 1;
    }
    report.rms = if cnt > 0 {
        (ss / cnt as f64).sqrt()
    } else {
        0.0
    };
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    const M: usize = 64;
    const I: usize = 80;

    /// White noise of `sigma`, seeded.
    fn noise(seed: u64, sigma: f64) -> Vec<f64> {
        let mut rng = StdRng::seed_from_u64(seed);
        let normal = Normal::new(0.0, sigma).unwrap();
        (0..M * I).map(|_| normal.sample(&mut rng)).collect()
    }

    /// A smooth detail of about 0.06 RMS, wavelengths of 12-25 cells.
    fn detail() -> Vec<f64> {
        (0..M * I)
            .map(|k| {
                let (p, b) = ((k / I) as f64, (k % I) as f64);
                0.1 * (p / 4.0).sin() * (b / 3.0).cos() + 0.05 * ((p + 2.0 * b) / 4.0).sin()
            })
            .collect()
    }

    fn rms(v: impl Iterator<Item = f64>) -> f64 {
        let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        (s / n as f64).sqrt()
    }

    #[test]
    fn a_white_residual_gives_no_detail() {
        for seed in 0..4 {
            let r = noise(seed, 0.05);
            let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
            let all = vec![true; M * I];
            let rep = add_detail(&mut z, &mut var, &r, &all, &all, M, I);
            // The nugget is the smaller of two noisy estimates, so a little share remains;
            // what it adds stays far below the noise.
            assert!(rep.share < 0.1, "seed {seed}: {rep:?}");
            assert!(rms(z.iter().copied()) < 0.01, "seed {seed}: {rep:?}");
        }
    }

    #[test]
    fn a_correlated_detail_under_noise_is_recovered() {
        let truth = detail();
        for seed in 0..4 {
            let e = noise(seed, 0.05);
            let r: Vec<f64> = truth.iter().zip(&e).map(|(d, e)| d + e).collect();
            // 15 % of the cells unused (holes, outliers), observed or not.
            let used: Vec<bool> = (0..M * I).map(|k| (k * 7919) % 100 >= 15).collect();
            let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
            let all = vec![true; M * I];
            let rep = add_detail(&mut z, &mut var, &r, &used, &all, M, I);
            let err = rms((0..M * I).map(|k| z[k] - truth[k]));
            eprintln!("seed {seed}: {rep:?}, error {err:.4} against noise 0.05");
            assert!(err < 0.025, "seed {seed}: error {err}, {rep:?}");
            assert!(
                (rep.nugget / 0.0025 - 1.0).abs() < 0.25,
                "seed {seed}: {rep:?}"
            );
            assert!(var.iter().all(|&v| v > 0.0 && v < 0.0025));
        }
    }

    #[test]
    fn a_detail_far_above_the_noise_is_the_residual() {
        // Smooth at the grid's scale: the variogram bends up between lags 1 and 2 and measures
        // no noise, so the floor is taken and the detail follows the residual.
        let truth: Vec<f64> = (0..M * I)
            .map(|k| 0.5 * ((k / I) as f64 / 10.0).sin() * ((k % I) as f64 / 10.0).cos())
            .collect();
        let e = noise(5, 1e-4);
        let r: Vec<f64> = truth.iter().zip(&e).map(|(d, e)| d + e).collect();
        let all = vec![true; M * I];
        let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
        let rep = add_detail(&mut z, &mut var, &r, &all, &all, M, I);
        let err = rms((0..M * I).map(|k| z[k] - truth[k]));
        assert!(rep.share > 0.99, "{rep:?}");
        assert!(err < 0.005, "error {err}, {rep:?}");
    }

    #[test]
    fn a_non_finite_residual_changes_nothing() {
        let mut r = noise(3, 0.05);
        let all = vec![true; M * I];
        for bad in [f64::NAN, f64::INFINITY] {
            r[17] = bad;
            let (mut z, mut var) = (vec![1.0; M * I], vec![0.5; M * I]);
            let rep = add_detail(&mut z, &mut var, &r, &all, &all, M, I);
            assert_eq!(rep, LocalDetail::default());
            assert!(z.iter().all(|&v| v == 1.0) && var.iter().all(|&v| v == 0.5));
        }
    }

    #[test]
    fn unused_cells_never_influence_and_unobserved_cells_are_left() {
        let truth = detail();
        let e = noise(9, 0.05);
        let used: Vec<bool> = (0..M * I).map(|k| (k * 31) % 10 != 0).collect();
        let observed: Vec<bool> = (0..M * I).map(|k| (k * 31) % 20 != 0).collect();
        let run = |junk: f64| {
            let r: Vec<f64> = (0..M * I)
                .map(|k| if used[k] { truth[k] + e[k] } else { junk })
                .collect();
            let (mut z, mut var) = (vec![1.0; M * I], vec![0.5; M * I]);
            add_detail(&mut z, &mut var, &r, &used, &observed, M, I);
            (z, var)
        };
        let (a, b) = (run(0.0), run(1e6));
        assert_eq!(a, b);
        for k in (0..M * I).filter(|&k| !observed[k]) {
            assert_eq!((a.0[k], a.1[k]), (1.0, 0.5), "cell {k}");
        }
    }
}
