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
//! Each used cell's leave-one-out residual to the detail, standardised and divided by the
//! scatter of those around it (the median over a tile of 16 x 16 cells: rough terrain is
//! rougher in places than the detail's one prior says), is judged against all of them, taken
//! as a contaminated normal (inliers of the robust scale, outliers of a wider one, its
//! fraction and width learned by EM): a cell is an outlier where the wider component is the
//! more probable. The outliers found are left out and the detail fitted again (at most
//! three rounds), and the caller marks them as z outliers replaced by the surface.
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
use crate::stats::{MEDIAN_CHI2_1, upper_median_in_place};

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
    /// The prior's precision per direction (along, across).
    kappa: [f64; 2],
    report: LocalDetail,
}

/// The detail `add_detail` added and what it was fitted to, kept so that the same fit (the
/// same prior and noise) can be repeated with more cells left out: `calibrate_fill`'s pseudo
/// holes must be predicted by a detail that never saw their soundings, as a real hole's is.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct DetailFit {
    /// The residual the detail was fitted to, every cell (read where `used`).
    r: Vec<f64>,
    /// The cells it was fitted on.
    used: Vec<bool>,
    /// The detail on every cell.
    d: Vec<f64>,
    /// The noise precision of each bin.
    tau_bin: Vec<f64>,
    /// The prior's precision per direction.
    kappa: [f64; 2],
}

impl DetailFit {
    /// The change of the detail on every cell of the `m x i` grid when the cells of
    /// `left_out` are left out of the fit too.
    pub(crate) fn change_without(&self, left_out: &[bool], (m, i): (usize, usize)) -> Vec<f64> {
        let n = m * i;
        assert!(left_out.len() == n && self.d.len() == n);
        let use_k = |k: usize| self.used[k] && !left_out[k];
        let t: Vec<f64> = (0..n)
            .map(|k| if use_k(k) { self.tau_bin[k % i] } else { 0.0 })
            .collect();
        let b: Vec<f64> = (0..n)
            .map(|k| if use_k(k) { t[k] * self.r[k] } else { 0.0 })
            .collect();
        let (d, _, _) = gradient_field_mean(m, i, t, self.kappa, &b, CG_TOL);
        d.iter().zip(&self.d).map(|(a, b)| a - b).collect()
    }
}

/// The variogram, the prior it sets and the posterior mean of the detail given the residual
/// `r` on the `used` cells (see the module docs). `Err` carries the report of a residual from
/// which no detail is taken (too few cells, not finite, no share of detail).
fn fit(r: &[f64], used: &[bool], m: usize, i: usize) -> Result<Fit, LocalDetail> {
    let n = m * i;
    let mut report = LocalDetail::default();
    let Some(var_r) = used_variance(r, used) else {
        return Err(report);
    };
    // Along track (between pings), then across (between bins).
    let g: [Option<(f64, f64)>; 2] = [0, 1].map(|dir| {
        Some((
            semivariance(r, used, (m, i), dir, 1)?,
            semivariance(r, used, (m, i), dir, 2)?,
        ))
    });
    if !var_r.is_finite() || var_r <= 0.0 {
        return Err(report);
    }
    let Some(nugget) = nugget(&g, var_r) else {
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
    let delta = g.map(|v| v.map(|(g1, _)| 2.0 * (g1 - nugget)).filter(|&d| d > 0.0));
    let fallback = delta
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    if !fallback.is_finite() {
        return Err(report);
    }
    let kappa = [0, 1].map(|d| 1.0 / (2.0 * delta[d].unwrap_or(fallback)));
    let tau_bin = noise_precision_per_bin(r, used, i, (var_r, nugget, share));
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
        kappa,
        report,
    })
}

/// The mean square of the residual on the used cells; `None` with fewer than 16.
fn used_variance(r: &[f64], used: &[bool]) -> Option<f64> {
    let (mut ss, mut cnt) = (0.0, 0usize);
    for (v, _) in r.iter().zip(used).filter(|&(_, &u)| u) {
        ss += v * v;
        cnt += 1;
    }
    (cnt >= 16).then(|| ss / cnt as f64)
}

/// The semivariance of the residual at `lag` cells along track (`dir` 0, between pings) or
/// across (`dir` 1, between bins), over pairs of used cells; `None` with fewer than 16 pairs.
fn semivariance(
    r: &[f64],
    used: &[bool],
    (m, i): (usize, usize),
    dir: usize,
    lag: usize,
) -> Option<f64> {
    let n = m * i;
    // Pairs of used cells in two aligned runs: the sum of squared differences and the count.
    let pairs = |(x, ux): (&[f64], &[bool]), (y, uy): (&[f64], &[bool]), acc: &mut (f64, usize)| {
        for ((a, &p), (b, &q)) in x.iter().zip(ux).zip(y.iter().zip(uy)) {
            if p && q {
                acc.0 += (a - b).powi(2);
                acc.1 += 1;
            }
        }
    };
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
}

/// The noise variance (the nugget) from the semivariances at lags 1 and 2 of each direction
/// `g`: each direction's extrapolation to lag 0, if it is one (at or below 0, a detail so
/// smooth against the noise that the variogram bends up between lags 1 and 2, it measures no
/// noise there), the least of them. With no estimate left the noise is taken as nil but for a
/// floor, so the detail is the residual; `None` where a direction has no variogram.
fn nugget(g: &[Option<(f64, f64)>; 2], var_r: f64) -> Option<f64> {
    let nugget = g
        .iter()
        .flatten()
        .map(|&(g1, g2)| (2.0 * g1 - g2).min(g1))
        .filter(|e| e.is_finite() && *e > 0.0)
        .fold(f64::INFINITY, f64::min);
    if nugget.is_finite() {
        Some(nugget)
    } else if g
        .iter()
        .flatten()
        .all(|&(g1, g2)| g1.is_finite() && g2.is_finite())
    {
        Some(NUGGET_FLOOR * var_r)
    } else {
        None
    }
}

/// The noise precision per bin: the bin's residual variance (the block's with fewer than 8
/// used cells) times the noise fraction `1 - share`, floored at a thousandth of the nugget.
fn noise_precision_per_bin(
    r: &[f64],
    used: &[bool],
    i: usize,
    (var_r, nugget, share): (f64, f64, f64),
) -> Vec<f64> {
    let mut bin_var = vec![(0.0, 0usize); i];
    for k in (0..r.len()).filter(|&k| used[k]) {
        bin_var[k % i].0 += r[k] * r[k];
        bin_var[k % i].1 += 1;
    }
    bin_var
        .iter()
        .map(|&(ss, c)| {
            let v = if c >= 8 { ss / c as f64 } else { var_r };
            1.0 / ((1.0 - share) * v).max(nugget * 1e-3)
        })
        .collect()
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
    /// The fit, to be repeated without some cells (`None` where no detail was fitted).
    pub fit: Option<DetailFit>,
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
                fit: None,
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
        kappa,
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
    let noise_var_bin = Some(tau_bin.iter().map(|t| 1.0 / t).collect());
    let fit = DetailFit {
        r: r.to_vec(),
        used: (0..n).map(|k| used[k] && !rejected[k]).collect(),
        d,
        tau_bin,
        kappa,
    };
    Outcome {
        report,
        rejected,
        noise_var_bin,
        noise_var: sum_v / n_used.max(1) as f64,
        fit: Some(fit),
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
/// `u²` is divided by the scatter around the cell (`local_scale`), and a cell is an outlier
/// where that passes the cut `verdict_cut` learns from all the used cells'. `left_out` are
/// the used cells `f` was fitted without.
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
    let scale = local_scale(&u, used, (n / i, i));
    let w: Vec<f64> = (0..n).map(|k| u[k] * u[k] / scale[k]).collect();
    let Some(cut) = verdict_cut((0..n).filter(|&k| used[k]).map(|k| w[k]).collect()) else {
        return vec![false; n];
    };
    (0..n).map(|k| used[k] && w[k] > cut).collect()
}

/// Cells per side of the tiles over which `local_scale` takes the residuals' scatter: the
/// start's coarse pass uses the same tiles (`init`), about 5-8 m on the ground at the
/// service's spacing.
const SCALE_TILE: usize = 16;
/// Used cells a tile needs for a scale of its own (a quarter of a full tile: the median of 64
/// squared normals is within about 30 % of its own); one with fewer takes the block's.
const SCALE_TILE_MIN: usize = 64;
/// The least scatter of a tile, relative to the block's: a tile as good as flat would make its
/// every residual an outlier.
const SCALE_TILE_FLOOR: f64 = 1e-3;

/// The local scatter of the standardised residuals `u` over the `used` cells, relative to
/// the block's: the median of `u²` per tile of `SCALE_TILE` cells a side over the block's
/// median of `u²`, bilinear between the tiles' centres (1 everywhere if the block has too
/// few used cells or no scatter).
///
/// The detail's prior is stationary, one pair of precisions for the block, and rough terrain
/// is not: the smoother predicts a sounding on an outcrop or a scarp worse than one on the
/// plain beside it, so the leave-one-out residuals of the block are a scale mixture, a tail
/// that the verdicts' mixture takes for outliers. Divided by their tile's scatter, a spike
/// is judged against the residuals around it, and the rough parts of a block are not taken
/// for outliers.
fn local_scale(u: &[f64], used: &[bool], (m, i): (usize, usize)) -> Vec<f64> {
    let n = m * i;
    let mut all: Vec<f64> = (0..n).filter(|&k| used[k]).map(|k| u[k] * u[k]).collect();
    if all.len() < SCALE_TILE_MIN {
        return vec![1.0; n];
    }
    let g = upper_median_in_place(&mut all);
    if !(g > 0.0 && g.is_finite()) {
        return vec![1.0; n];
    }
    let t = SCALE_TILE;
    let (tm, ti) = (m.div_ceil(t), i.div_ceil(t));
    let mut tile = vec![1.0; tm * ti];
    let mut buf = Vec::with_capacity(t * t);
    for a in 0..tm {
        for b in 0..ti {
            buf.clear();
            for p in a * t..((a + 1) * t).min(m) {
                let row = p * i;
                buf.extend(
                    (b * t..((b + 1) * t).min(i))
                        .filter(|&q| used[row + q])
                        .map(|q| u[row + q] * u[row + q]),
                );
            }
            if buf.len() >= SCALE_TILE_MIN {
                tile[a * ti + b] = (upper_median_in_place(&mut buf) / g).max(SCALE_TILE_FLOOR);
            }
        }
    }
    // Bilinear between the tiles' centres, constant beyond the outer ones. A last tile shorter
    // than the others (a block of 136 pings) has its centre in its own middle.
    let centre = |a: usize, len: usize| (a * t + ((a + 1) * t).min(len) - 1) as f64 / 2.0;
    let axis = |c: usize, tiles: usize, len: usize| {
        let c = c as f64;
        let lo = (0..tiles)
            .take_while(|&a| centre(a, len) <= c)
            .last()
            .unwrap_or(0);
        let hi = (lo + 1).min(tiles - 1);
        let (c0, c1) = (centre(lo, len), centre(hi, len));
        let w = if hi > lo {
            ((c - c0) / (c1 - c0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (lo, hi, w)
    };
    let across: Vec<_> = (0..i).map(|q| axis(q, ti, i)).collect();
    let mut out = vec![1.0; n];
    for p in 0..m {
        let (a0, a1, wa) = axis(p, tm, m);
        for (q, &(b0, b1, wb)) in across.iter().enumerate() {
            let at = |a: usize, b: usize| tile[a * ti + b];
            out[p * i + q] = (1.0 - wa) * ((1.0 - wb) * at(a0, b0) + wb * at(a0, b1))
                + wa * ((1.0 - wb) * at(a1, b0) + wb * at(a1, b1));
        }
    }
    out
}

/// For squared standardised residuals `w`, the squared residual beyond which a cell is an
/// outlier, learned from `w` with nothing to tune (`None` if there is nothing to judge):
///
/// - The inliers' variance `v0` is taken robustly from the median of `w` (that of a chi-square
///   with 1 degree of freedom is 0.4549), which also absorbs the leverage's approximation.
/// - `w / v0` is then a contaminated normal's: a share `1 − π` of inliers, `N(0, 1)`, and a
///   share `π` of outliers, `N(0, k)` with `k > 1` (`contaminated_normal` fits `π` and `k` by
///   EM). A cell is an outlier where its posterior probability of being in the wider
///   component passes one half: `w / v0` beyond `(ln((1 − π) / π) + ½ ln k) / (½ (1 − 1/k))`.
///
/// So the cut follows the outliers there are. Where they are few the cut is high (a fixed cut
/// of 4 sigmas makes Gaussian noise pass it once in 16,000 cells
/// whether or not there is an outlier to find); where the residual holds many, such as the
/// impulsive errors inside the seafloor band, it lowers to where the two densities cross
/// (on the evaluation's rough terrain with all faults, mostly between 3 and 4 sigmas). On
/// Gaussian noise EM finds a component barely wider than the inliers, or a
/// vanishing share, and the cut is far out (3.57 sigmas and more on the unit test's samples,
/// most beyond 4.4). A residual with a heavier tail than the normal's and no outliers loses
/// part of its tail (`a_heavy_tailed_residual_loses_its_tail_only`), never more than beyond
/// `FLOOR_SIGMAS`; `local_scale` takes out the tail that rough terrain's uneven roughness
/// makes.
fn verdict_cut(mut w: Vec<f64>) -> Option<f64> {
    w.retain(|v| v.is_finite());
    if w.len() < 32 {
        return None;
    }
    let v0 = upper_median_in_place(&mut w) / MEDIAN_CHI2_1;
    if !(v0 > 0.0 && v0.is_finite()) {
        return None;
    }
    let (pi, k) = contaminated_normal(&w, v0);
    let cut = v0 * (((1.0 - pi) / pi).ln() + 0.5 * k.ln()) / (0.5 * (1.0 - 1.0 / k));
    let cut = cut.max(FLOOR_SIGMAS * FLOOR_SIGMAS * v0);
    (cut.is_finite() && cut > 0.0).then_some(cut)
}

/// The verdicts never cut inside this many inlier sigmas (Gaussian noise passes 3 sigmas once
/// in 370 cells). A residual with a heavier tail than the normal's and no outliers, such as a
/// Laplace's, is fitted as a contaminated normal too, with a large share of outliers, and the
/// densities then cross inside 3 sigmas: without the floor 9.5 % of a Laplace sample was
/// rejected (found in a review; 943 of 20,000, 4.7 %, with it and 329 with the fixed 4 sigmas,
/// `a_laplace_residual_is_cut_no_closer_than_three_sigmas`). On the evaluation's scenes the
/// learned cut stays above it.
const FLOOR_SIGMAS: f64 = 3.0;

/// Where EM starts: the cells beyond this many inlier sigmas are the first guess of the
/// outliers (Gaussian noise passes it once in 16,000 cells).
const START_SIGMAS: f64 = 4.0;
/// Width of a bin of `|u| / √v0` in the histogram EM runs on, inlier sigmas.
const BIN_SIGMAS: f64 = 1.0 / 64.0;
/// Bins of the histogram (up to 16 sigmas); cells beyond it are taken one by one.
const BINS: usize = 1024;
/// EM's iterations at most, and the change of `π` and of `k` (relative) at which it stops.
const EM_ITERS: usize = 500;
const EM_TOL: f64 = 1e-9;

/// The contaminated normal `(1 − π) N(0, v0) + π N(0, k v0)` of the residuals whose squares
/// are `w`, fitted by EM with `v0` held (the robust inliers' variance): `(π, k)`, `π` in
/// `[1/n, ½]` and `k > 1`.
///
/// EM runs on a histogram of `|u| / √v0` in bins of `BIN_SIGMAS` (the cells beyond the last
/// bin one by one), so that each iteration costs 1,024 terms and not one per cell; a bin's
/// centre moves `|u|` by at most 1/128 sigma. The responsibilities are in log
/// odds, so that a residual of any size has one.
fn contaminated_normal(w: &[f64], v0: f64) -> (f64, f64) {
    let n = w.len() as f64;
    let mut counts = vec![0.0f64; BINS];
    let mut far = Vec::new();
    for &x in w {
        let t = x / v0;
        let b = (t.sqrt() / BIN_SIGMAS) as usize;
        if b < BINS {
            counts[b] += 1.0;
        } else {
            far.push(t);
        }
    }
    // (t, count) per bin centre, then the far cells.
    let points: Vec<(f64, f64)> = (0..BINS)
        .filter(|&b| counts[b] > 0.0)
        .map(|b| (((b as f64 + 0.5) * BIN_SIGMAS).powi(2), counts[b]))
        .chain(far.into_iter().map(|t| (t, 1.0)))
        .collect();
    let start = START_SIGMAS * START_SIGMAS;
    let (tail_n, tail_sum) = points
        .iter()
        .filter(|p| p.0 > start)
        .fold((0.0, 0.0), |(c, s), p| (c + p.1, s + p.0 * p.1));
    let (pi_min, k_min) = (1.0 / n, 1.0 + 1e-6);
    let mut pi = (tail_n / n).clamp(pi_min, 0.5);
    let mut k = if tail_n > 0.0 {
        tail_sum / tail_n
    } else {
        2.0 * start
    }
    .max(k_min);
    for _ in 0..EM_ITERS {
        let base = (pi / (1.0 - pi)).ln() - 0.5 * k.ln();
        let slope = 0.5 * (1.0 - 1.0 / k);
        let (mut sr, mut srt) = (0.0, 0.0);
        for &(t, c) in &points {
            let r = 1.0 / (1.0 + (-(base + slope * t)).exp());
            sr += c * r;
            srt += c * r * t;
        }
        let next = (sr / n).clamp(pi_min, 0.5);
        let next_k = if sr > 0.0 { srt / sr } else { k }.max(k_min);
        let done = (next - pi).abs() <= EM_TOL * pi && (next_k - k).abs() <= EM_TOL * k;
        (pi, k) = (next, next_k);
        if done {
            break;
        }
    }
    (pi, k)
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

    /// Refitted without a 6 x 6 patch of its cells, the detail is the fit of a residual that
    /// never had them: the same as fitting, with the same prior and noise, a residual whose
    /// patch holds anything else (here its cells' signs flipped). Leaving nothing more out
    /// changes nothing.
    #[test]
    fn a_refit_without_cells_never_saw_them() {
        let truth = detail();
        let e = noise(3, 0.05);
        let r: Vec<f64> = truth.iter().zip(&e).map(|(d, e)| d + e).collect();
        let all = vec![true; M * I];
        let patch: Vec<bool> = (0..M * I)
            .map(|k| (20..26).contains(&(k / I)) && (30..36).contains(&(k % I)))
            .collect();
        let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
        let fit = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), false)
            .fit
            .expect("a detail is fitted");
        let without = |fit: &DetailFit| -> Vec<f64> {
            let dz = fit.change_without(&patch, (M, I));
            fit.d.iter().zip(&dz).map(|(d, c)| d + c).collect()
        };
        let flipped = DetailFit {
            r: (0..M * I)
                .map(|k| if patch[k] { -r[k] } else { r[k] })
                .collect(),
            ..fit.clone()
        };
        let (a, b) = (without(&fit), without(&flipped));
        assert!(rms((0..M * I).map(|k| a[k] - b[k])) < 1e-4 * rms(a.iter().copied()));
        // The patch's own soundings had pulled the detail there; without them it moves.
        let moved = rms((0..M * I).filter(|&k| patch[k]).map(|k| a[k] - fit.d[k]));
        assert!(moved > 0.005, "moved {moved}");
        let none = fit.change_without(&vec![false; M * I], (M, I));
        assert!(rms(none.into_iter()) < 1e-4 * rms(fit.d.iter().copied()));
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
                // The fit kept for a refit is the one without the rejected cells.
                let fit = out.fit.expect("a detail is fitted");
                assert!((0..M * I).all(|k| fit.used[k] != rejected[k]));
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
            // At most 1 in 400 clean cells (3-10 of 5,120 here): 1 % of spikes lower the cut.
            assert!(false_rej * 400 <= M * I, "seed {seed}: {false_rej}");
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
                eprintln!("seed {seed}: {n_rej} rejected, {rep:?}");
                // The correlated residual has a detail, so it was judged (white noise may
                // give none, and then nothing is judged at all).
                assert!(r == e || rep.share > 0.0, "seed {seed}: {rep:?}");
                // At most 1 in 500 (0-8 of 5,120 here; a 3-sigma cut would reject 1 in 370):
                // the mixture takes part of the tail that the smoother's misfit leaves at the
                // detail's crests for outliers.
                assert!(
                    n_rej * 500 <= M * I,
                    "seed {seed}: {n_rej} rejected, {rep:?}"
                );
            }
        }
    }

    /// Squares of `n` draws of `N(0, sd²)`, seeded.
    fn squares(seed: u64, n: usize, sd: f64) -> Vec<f64> {
        let mut rng = StdRng::seed_from_u64(seed);
        let g = Normal::<f64>::new(0.0, sd).unwrap();
        (0..n).map(|_| g.sample(&mut rng).powi(2)).collect()
    }

    /// The robust inlier variance `verdict_cut` takes.
    fn robust_v0(w: &[f64]) -> f64 {
        upper_median_in_place(&mut w.to_vec()) / MEDIAN_CHI2_1
    }

    #[test]
    fn on_gaussian_noise_the_cut_is_far_out() {
        for seed in 0..4 {
            for n in [2_000, 20_000, 130_000] {
                let w = squares(seed, n, 2.0);
                let cut = verdict_cut(w.clone()).unwrap();
                // Beyond 3.5 sigmas (3.57 and more here, most beyond 4.4), and at most 3
                // cells rejected.
                assert!(cut > 12.25 * robust_v0(&w), "seed {seed}, n {n}: {cut}");
                assert!(w.iter().filter(|&&x| x > cut).count() <= 3);
            }
        }
        assert_eq!(verdict_cut(vec![1.0; 10]), None);
        assert_eq!(verdict_cut(vec![0.0; 100]), None);
    }

    #[test]
    fn a_contaminated_residual_is_cut_where_its_densities_cross() {
        // 3 % outliers 20 times as wide as the inliers (k = 400): the densities cross at 3.6
        // sigmas.
        let (share, wide): (f64, f64) = (0.03, 20.0);
        let truth = (((1.0 - share) / share).ln() + 0.5 * (wide * wide).ln())
            / (0.5 * (1.0 - 1.0 / (wide * wide)));
        for seed in 0..4 {
            let mut w = squares(seed, 20_000, 1.0);
            let m = 600;
            for x in &mut w[..m] {
                *x *= wide * wide;
            }
            let v0 = robust_v0(&w);
            let (pi, k) = contaminated_normal(&w, v0);
            assert!((pi / share - 1.0).abs() < 0.2, "seed {seed}: pi {pi}");
            assert!((k / 400.0 - 1.0).abs() < 0.3, "seed {seed}: k {k}");
            let cut = verdict_cut(w.clone()).unwrap();
            assert!(
                (cut / truth - 1.0).abs() < 0.12,
                "seed {seed}: {cut} against {truth}"
            );
            let caught = w[..m].iter().filter(|&&x| x > cut).count();
            let falsely = w[m..].iter().filter(|&&x| x > cut).count();
            assert!(caught * 5 >= m * 4, "seed {seed}: {caught} of {m}");
            assert!(falsely <= 10, "seed {seed}: {falsely} false");
        }
    }

    #[test]
    fn gross_outliers_are_cut_and_the_rest_kept() {
        let mut w = squares(4, 20_000, 2.0);
        // 5 % gross outliers: the robust scale moves a few per cent, the cut stays out.
        for k in 0..1000 {
            w[k * 20] = 1e6;
        }
        let cut = verdict_cut(w.clone()).unwrap();
        assert!(cut < 1e6 && cut > 16.0 * robust_v0(&w), "{cut}");
        let falsely = (0..w.len()).filter(|&k| k % 20 != 0 && w[k] > cut).count();
        assert!(falsely <= 5, "{falsely}");
    }

    /// Tiles of 16: on 40 pings the last tile has 8, centred on its own middle (ping 35.5), where
    /// a scatter 4 times as large over its pings is read in full. (With its centre where a full
    /// tile's would be, ping 39.5, ping 35 read 79 % of what the last ping reads; now 97 %.)
    #[test]
    fn a_short_last_tile_is_read_at_its_own_middle() {
        let (m, i) = (40, 32);
        let mut rng = StdRng::seed_from_u64(3);
        let g = Normal::<f64>::new(0.0, 1.0).unwrap();
        let u: Vec<f64> = (0..m * i)
            .map(|k| g.sample(&mut rng) * if k / i >= 32 { 2.0 } else { 1.0 })
            .collect();
        let used = vec![true; m * i];
        let scale = local_scale(&u, &used, (m, i));
        let (first, at_35, last) = (scale[3 * i + 5], scale[35 * i + 5], scale[39 * i + 5]);
        assert!((last / first / 4.0 - 1.0).abs() < 0.4, "{first} {last}");
        assert!(at_35 / last > 0.9, "{at_35} against {last}");
        assert!(
            scale[36 * i + 5] == last,
            "beyond the last centre the tile's own"
        );
    }

    #[test]
    fn a_laplace_residual_is_cut_no_closer_than_three_sigmas() {
        // Found in a review: a Laplace residual has no outliers, but the mixture fits it with a
        // large share of them and the densities cross inside 3 sigmas.
        use rand_distr::Exp1;
        let mut rng = StdRng::seed_from_u64(11);
        let w: Vec<f64> = (0..20_000)
            .map(|_| {
                let e: f64 = Exp1.sample(&mut rng);
                e * e
            })
            .collect();
        let cut = verdict_cut(w.clone()).unwrap();
        let v0 = robust_v0(&w);
        let rejected = w.iter().filter(|&&x| x > cut).count();
        let fixed = w.iter().filter(|&&x| x > 16.0 * v0).count();
        eprintln!(
            "Laplace: cut {:.2} sigmas, {rejected} of 20,000 rejected; beyond 4 sigmas {fixed}",
            (cut / v0).sqrt()
        );
        assert!(cut >= 9.0 * v0 * (1.0 - 1e-12), "{cut} against {v0}");
        assert!(rejected * 20 < w.len(), "{rejected}");
    }

    #[test]
    fn a_heavy_tailed_residual_loses_its_tail_only() {
        // Student's t with 10 degrees of freedom: no outliers, but a tail the mixture takes in
        // part for one. What it rejects stays about a per cent (237 of 20,000 here; beyond a
        // fixed 4 robust sigmas, 41).
        use rand_distr::StudentT;
        let mut rng = StdRng::seed_from_u64(7);
        let t = StudentT::<f64>::new(10.0).unwrap();
        let w: Vec<f64> = (0..20_000).map(|_| t.sample(&mut rng).powi(2)).collect();
        let cut = verdict_cut(w.clone()).unwrap();
        let rejected = w.iter().filter(|&&x| x > cut).count();
        let fixed = w.iter().filter(|&&x| x > 16.0 * robust_v0(&w)).count();
        eprintln!("t10: {rejected} of 20,000 rejected, {fixed} beyond 4 robust sigmas");
        assert!(rejected * 50 < w.len(), "{rejected}");
    }

    /// The noise three times as large over the second half of the pings (an outcrop the
    /// detail's one prior does not follow, in effect): spikes on the calm half are found,
    /// and the rough half is judged by its own scatter.
    #[test]
    fn a_rougher_stretch_is_judged_by_its_own_scatter() {
        let truth = detail();
        for seed in 0..4 {
            let e = noise(seed + 20, 0.05);
            let rough = |k: usize| k / I >= M / 2;
            let spike = |k: usize| !rough(k) && k % 97 == 13;
            let r: Vec<f64> = (0..M * I)
                .map(|k| {
                    let off = if spike(k) { 0.4 } else { 0.0 };
                    truth[k] + if rough(k) { 3.0 * e[k] } else { e[k] } + off
                })
                .collect();
            let all = vec![true; M * I];
            let (mut z, mut var) = (vec![0.0; M * I], vec![0.0; M * I]);
            let out = add_detail(&mut z, &mut var, &r, &all, &all, (M, I), true);
            let n_spikes = (0..M * I).filter(|&k| spike(k)).count();
            let found = (0..M * I).filter(|&k| spike(k) && out.rejected[k]).count();
            let calm_false = (0..M * I)
                .filter(|&k| !rough(k) && !spike(k) && out.rejected[k])
                .count();
            let rough_false = (0..M * I).filter(|&k| rough(k) && out.rejected[k]).count();
            eprintln!(
                "seed {seed}: {found} of {n_spikes} spikes, false {calm_false} calm, {rough_false} rough, {:?}",
                out.report
            );
            // With the block's scale instead, 478-579 of the rough half's 2,560 cells were
            // rejected (0-3 here), and all the spikes found (25-26 of 27 here).
            assert!(found * 10 >= n_spikes * 9, "seed {seed}: {found}");
            assert!(rough_false * 400 <= M * I / 2, "seed {seed}: {rough_false}");
            assert!(calm_false * 400 <= M * I / 2, "seed {seed}: {calm_false}");
            // The scale itself: about 9 times as large over the rough half, away from the
            // tiles that straddle the change.
            let u: Vec<f64> = (0..M * I).map(|k| r[k] - truth[k]).collect();
            let scale = local_scale(&u, &all, (M, I));
            let (c, h) = (scale[8 * I + 40], scale[(M - 8) * I + 40]);
            eprintln!("scale calm {c:.3} rough {h:.3}");
            assert!((h / c / 9.0 - 1.0).abs() < 0.3, "seed {seed}: {c} {h}");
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
