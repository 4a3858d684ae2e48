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
//! The same fit judges the observed z again (`judge`, `CleanParams::local_verdicts`): a spike
//! that the low rank's noise band hides on rough terrain (that band holds the terrain's
//! detail, 0.1 m and more against a range noise of 0.05) stands out against its neighbours.
//! Each used cell's leave-one-out residual to the detail, standardised, is compared with 4
//! robust sigmas of all of them; the outliers found are left out and the detail fitted again
//! (at most three rounds), and the caller marks them as z outliers replaced by the surface.
//! The noise variance per bin it measured is returned too: a sounding scatters about the low
//! rank plus the detail by that, not by the low rank's residual variance.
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
    /// CG iterations of the (last) solve.
    pub cg_iters: usize,
    /// Cells found to be outliers to the detail (`CleanParams::local_verdicts`).
    pub rejected: usize,
}

/// The noise variance taken, as a fraction of the residual's, when the variogram measures
/// none in any direction.
const NUGGET_FLOOR: f64 = 1e-3;
/// Relative residual at which the CG solve stops: the detail is needed to a small fraction
/// of itself, and each CG iteration costs a pass over the block.
const CG_TOL: f64 = 1e-4;

/// The local detail's Wiener estimate on one set of used cells.
struct Fit {
    /// The detail on every cell.
    d: Vec<f64>,
    /// The diagonal of the posterior precision `A` (so `1 / A_jj` is the conditional variance).
    diag: Vec<f64>,
    /// The noise precision of each bin (a used cell's is its bin's).
    tau_bin: Vec<f64>,
    report: LocalDetail,
}

/// The variogram, the prior it sets and the posterior mean of the detail given the residual
/// `r` on the `used` cells (see the module docs). `Err` carries the report of a residual from
/// which no detail is taken (too few cells, not finite, no share of detail).
fn fit(r: &[f64], used: &[bool], m: usize, i: usize) -> Result<Fit, LocalDetail> {
    let n = m * i;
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
            return Err(report);
        }
        ss / cnt as f64
    };
    // Along track (between pings), then across (between bins).
    let g: Vec<Option<(f64, f64)>> = [0, 1]
        .iter()
        .map(|&dir| Some((gamma(dir, 1)?, gamma(dir, 2)?)))
        .collect();
    if !var_r.is_finite() || var_r <= 0.0 {
        return Err(report);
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
        return Err(report);
    };
    let share = (1.0 - nugget / var_r).clamp(0.0, 1.0);
    report.nugget = nugget;
    report.share = share;
    if share <= 0.0 {
        return Err(report);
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
        return Err(report);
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
    Ok(Fit {
        d,
        diag,
        tau_bin,
        report,
    })
}

/// What `add_detail` found besides the detail it added.
pub(crate) struct Outcome {
    pub report: LocalDetail,
    /// Per cell, whether it was found an outlier to the detail (all false without `judge`).
    pub rejected: Vec<bool>,
    /// The noise variance per bin about the low rank plus the detail, where a detail was
    /// fitted (`None` where the residual gave none).
    pub noise_var_bin: Option<Vec<f64>>,
    /// The same pooled over the used cells (0 where no detail was fitted).
    pub noise_var: f64,
}

/// Adds the local detail to `z` (the `m x i` low-rank z, row-major) on the observed cells and
/// its variance to `var` (see the module docs). `r` is the residual `y − ⟨x⟩ − ⟨s⟩` of every
/// cell, read only where `used` (observed, not an outlier); `observed` are the cells that
/// receive the detail (all observed cells, outliers included: their replacement is the low
/// rank plus the detail around them).
///
/// With `judge`, the used cells are also judged against the detail (`judge_against`): those
/// found to be outliers are left out and the detail is fitted again without them (up to
/// `JUDGE_ROUNDS` times, until the verdicts stop changing).
pub(crate) fn add_detail(
    z: &mut [f64],
    var: &mut [f64],
    r: &[f64],
    used: &[bool],
    observed: &[bool],
    (m, i): (usize, usize),
    judge: bool,
) -> Outcome {
    let n = m * i;
    assert!(z.len() == n && var.len() == n && r.len() == n);
    assert!(used.len() == n && observed.len() == n);
    // `f` is always the fit to the used cells less the `rejected` ones.
    let mut rejected = vec![false; n];
    let mut f = match fit(r, used, m, i) {
        Ok(f) => f,
        Err(report) => {
            return Outcome {
                report,
                rejected,
                noise_var_bin: None,
                noise_var: 0.0,
            };
        }
    };
    if judge {
        let mut used_now = vec![false; n];
        for _ in 0..JUDGE_ROUNDS {
            let verdict = judge_against(&f, r, used, &rejected);
            if verdict == rejected {
                break;
            }
            for k in 0..n {
                used_now[k] = used[k] && !verdict[k];
            }
            // A refit that finds no detail left (too few cells, no share) keeps the last fit
            // and its verdicts.
            match fit(r, &used_now, m, i) {
                Ok(next) => {
                    f = next;
                    rejected = verdict;
                }
                Err(_) => break,
            }
        }
        f.report.rejected = rejected.iter().filter(|&&v| v).count();
    }
    let Fit {
        d,
        diag,
        tau_bin,
        mut report,
    } = f;
    let (sum_v, n_used) = (0..n)
        .filter(|&k| used[k] && !rejected[k])
        .fold((0.0, 0usize), |(s, c), k| (s + 1.0 / tau_bin[k % i], c + 1));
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
    Outcome {
        report,
        rejected,
        noise_var_bin: Some(tau_bin.iter().map(|t| 1.0 / t).collect()),
        noise_var: sum_v / n_used.max(1) as f64,
    }
}

/// Rounds of judging and refitting at most (`add_detail` with `judge`).
const JUDGE_ROUNDS: usize = 3;

/// Which of the `used` cells are outliers to the detail `f`: by each cell's leave-one-out
/// residual, standardised.
///
/// For the Gaussian model `r = d + ε` (`d` the GMRF, `ε` the noise of precision `t`) the
/// prediction of `r_j` from all the other cells has residual `(r_j − d̄_j) / (1 − H_jj)` and
/// variance `1 / (t_j (1 − H_jj))`, with `H_jj = t_j (A⁻¹)_jj` the smoother's leverage; so the
/// standardised leave-one-out residual is `u_j = (r_j − d̄_j) √t_j / √(1 − H_jj)`. A single
/// spike is judged against what its neighbours say, not against a detail that has partly
/// followed it. `(A⁻¹)_jj` is taken as `1 / A_jj` (a lower estimate: `u` is, if anything,
/// too small). A cell left out of `f` (rejected in an earlier round) has no leverage:
/// `u = (r − d̄) / √(1/τ + 1/A_jj)` with its bin's noise precision `τ`, the same variance.
///
/// A cell is an outlier where `|u|` passes `VERDICT_SIGMAS` times the robust scale of all the
/// used cells' `u` (`verdict_cut`). `left_out` are the used cells `f` was fitted without.
fn judge_against(f: &Fit, r: &[f64], used: &[bool], left_out: &[bool]) -> Vec<bool> {
    let (n, i) = (r.len(), f.tau_bin.len());
    let u: Vec<f64> = (0..n)
        .map(|k| {
            let (e, t) = (r[k] - f.d[k], f.tau_bin[k % i]);
            if !used[k] {
                0.0
            } else if !left_out[k] {
                let lev = (t / f.diag[k]).clamp(0.0, 1.0 - 1e-9);
                e * (t / (1.0 - lev)).sqrt()
            } else {
                e / (1.0 / t + 1.0 / f.diag[k]).sqrt()
            }
        })
        .collect();
    let w: Vec<f64> = (0..n).filter(|&k| used[k]).map(|k| u[k] * u[k]).collect();
    let Some(cut) = verdict_cut(w) else {
        return vec![false; n];
    };
    (0..n).map(|k| used[k] && u[k] * u[k] > cut).collect()
}

/// The cut of the verdicts against the detail, in inlier sigmas of the leave-one-out
/// residual: Gaussian noise passes it once in 16,000 cells.
const VERDICT_SIGMAS: f64 = 4.0;

/// For squared standardised residuals `w`, the squared residual beyond which a cell is an
/// outlier: `VERDICT_SIGMAS` inlier sigmas, the inliers' variance `v0` taken robustly from
/// the median of `w` (that of a chi-square with 1 degree of freedom is 0.4549), which also
/// absorbs the leverage's approximation. `None` if there is nothing to judge.
fn verdict_cut(mut w: Vec<f64>) -> Option<f64> {
    w.retain(|v| v.is_finite());
    if w.len() < 32 {
        return None;
    }
    let mid = w.len() / 2;
    let med = *w.select_nth_unstable_by(mid, f64::total_cmp).1;
    let v0 = med / 0.454_936_423_119_572_8;
    (v0 > 0.0 && v0.is_finite()).then_some(VERDICT_SIGMAS * VERDICT_SIGMAS * v0)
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
            let rep = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), false).report;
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
            let rep = add_detail(&mut z, &mut var, &r, &used, &all, (M, I), false).report;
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

    /// Spikes of 0.25-0.6 (5-12 noise sigmas, twice the detail's RMS and more) on every 97th
    /// cell of the correlated detail: found by their leave-one-out residuals, almost no clean
    /// cell rejected, and the detail fitted without them.
    #[test]
    fn spikes_inside_the_detail_band_are_judged_against_their_neighbours() {
        let truth = detail();
        for seed in 0..4 {
            let e = noise(seed, 0.05);
            let spike = |k: usize| k % 97 == 13;
            let mag = |k: usize| 0.25 + 0.35 * ((k * 7) % 11) as f64 / 10.0;
            let r: Vec<f64> = (0..M * I)
                .map(|k| {
                    let off = if spike(k) {
                        if k % 2 == 0 { mag(k) } else { -mag(k) }
                    } else {
                        0.0
                    };
                    truth[k] + e[k] + off
                })
                .collect();
            let all = vec![true; M * I];
            let run = |judge: bool| {
                let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
                let out = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), judge);
                let (rep, rejected) = (out.report, out.rejected);
                let err = rms((0..M * I).filter(|&k| !spike(k)).map(|k| z[k] - truth[k]));
                let at = rms((0..M * I).filter(|&k| spike(k)).map(|k| z[k] - truth[k]));
                (rep, rejected, err, at)
            };
            let (rep, rejected, err, at_spikes) = run(true);
            let (plain, none, err_plain, at_spikes_plain) = run(false);
            assert!(none.iter().all(|&v| !v));
            let n_spikes = (0..M * I).filter(|&k| spike(k)).count();
            let found = (0..M * I).filter(|&k| spike(k) && rejected[k]).count();
            let false_rej = (0..M * I).filter(|&k| !spike(k) && rejected[k]).count();
            eprintln!(
                "seed {seed}: {found} of {n_spikes} spikes, {false_rej} clean cells rejected, \
                 error {err:.4} (without verdicts {err_plain:.4}), at the spikes \
                 {at_spikes:.4} ({at_spikes_plain:.4}), {rep:?}, {plain:?}"
            );
            // All of 7 noise sigmas and more, nine in ten in all.
            assert!(found * 10 >= n_spikes * 9, "seed {seed}");
            assert!((0..M * I).all(|k| !spike(k) || mag(k) < 0.35 || rejected[k]));
            assert!(false_rej * 1000 <= M * I, "seed {seed}: {false_rej}");
            // The surface away from the spikes is no worse, and at the spikes it is what
            // their neighbours say, not pulled towards them.
            assert!(
                err < 1.1 * err_plain,
                "seed {seed}: {err} against {err_plain}"
            );
            assert!(
                at_spikes < 0.5 * at_spikes_plain,
                "seed {seed}: {at_spikes} against {at_spikes_plain}"
            );
        }
    }

    /// A white residual and a correlated detail under white noise have no outliers: almost
    /// nothing passes the cut.
    #[test]
    fn clean_residuals_give_almost_no_verdicts() {
        let truth = detail();
        for seed in 0..4 {
            let e = noise(seed + 10, 0.05);
            let all = vec![true; M * I];
            for r in [
                e.clone(),
                truth.iter().zip(&e).map(|(d, e)| d + e).collect(),
            ] {
                let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
                let out = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), true);
                let (rep, rejected) = (out.report, out.rejected);
                let n_rej = rejected.iter().filter(|&&v| v).count();
                // The correlated residual has a detail, so it was judged (white noise may
                // give none, and then nothing is judged at all).
                assert!(r == e || rep.share > 0.0, "seed {seed}: {rep:?}");
                // At most 1 in 2000 (a 3-sigma cut would reject 1 in 370).
                assert!(
                    n_rej * 2000 <= M * I,
                    "seed {seed}: {n_rej} rejected, {rep:?}"
                );
            }
        }
    }

    #[test]
    fn the_cut_is_four_robust_sigmas() {
        let mut rng = StdRng::seed_from_u64(4);
        let unit = Normal::<f64>::new(0.0, 2.0).unwrap();
        let mut w: Vec<f64> = (0..20_000).map(|_| unit.sample(&mut rng).powi(2)).collect();
        let cut = verdict_cut(w.clone()).unwrap();
        assert!((cut / 64.0 - 1.0).abs() < 0.05, "{cut}");
        // 5 % gross outliers move the robust scale by a few per cent only.
        for k in 0..1000 {
            w[k * 20] = 1e6;
        }
        let cut2 = verdict_cut(w.clone()).unwrap();
        assert!((cut2 / cut - 1.0).abs() < 0.15, "{cut2} against {cut}");
        assert_eq!(verdict_cut(w[..10].to_vec()), None);
        assert_eq!(verdict_cut(vec![0.0; 100]), None);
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
        let rep = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), false).report;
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
            let rep = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), false).report;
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
            add_detail(&mut z, &mut var, &r, &used, &observed, (M, I), false);
            (z, var)
        };
        let (a, b) = (run(0.0), run(1e6));
        assert_eq!(a, b);
        for k in (0..M * I).filter(|&k| !observed[k]) {
            assert_eq!((a.0[k], a.1[k]), (1.0, 0.5), "cell {k}");
        }
    }
}
