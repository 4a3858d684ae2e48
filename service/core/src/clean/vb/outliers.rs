//! The outlier sub-state of the iteration: the sparse part `⟨S⟩`, the data less it (`Ỹ`, what
//! the factors fit) and the posterior of the outlier prior, either the spike and slab (the
//! responsibilities `ρ_j`, one outlier probability `π_c` and slab precision `γ_c` per
//! coordinate) or the Gamma prior (a precision `γ_j` per entry, empirical Bayes on
//! `(a_γ, b_γ)`); `CleanParams::outlier_prior` chooses.
//!
//! One pass over the observed entries updates `⟨S⟩` and `Ỹ` and gathers, on the way, the sums
//! the noise update and the prior's update need, so the tensor is read once per iteration.

use super::{HYPER0, Observed};
use crate::clean::lanes::{dot, dot3, exp, vectorized};
use crate::clean::{CleanParams, OutlierPrior};
use crate::stats::gamma_prior_update;
use faer::Mat;

/// Range of an outlier precision γ. Far beyond any value that changes `⟨S⟩` (γ = 1e60 pins S
/// at 0 as surely as infinity would), and it keeps `sum_ln_masked` inside the normal range.
const GAMMA_MIN: f64 = 1e-60;
const GAMMA_MAX: f64 = 1e60;
/// Range of the spike and slab's outlier probability: outliers are the minority, and an
/// entry never gets a zero prior chance of being one.
const PI_MIN: f64 = 1e-6;
const PI_MAX: f64 = 0.5;
/// The slab is at least as wide as the noise (`γ_c <= τ_c`). Without it, a coordinate with no
/// outliers (x and y, mostly) lets its slab narrow below the noise, where it no longer tells
/// outliers from noise, and `π_c` and `γ_c` drift over hundreds of iterations (seen in a
/// trace of the demo's first block, where `γ_x` kept growing to far above `τ_x`).
const SLAB_MAX: f64 = 1.0;

/// The sparse part and its prior's posterior.
pub(super) struct Outliers {
    /// Model sparse outliers (`CleanParams::robust`); without, `⟨S⟩` stays 0 and `Ỹ` the data.
    pub(super) robust: bool,
    /// `⟨S_c⟩` on the observed entries (0 off them).
    pub(super) s_mean: [Mat<f64>; 3],
    /// `Ỹ_c = O ⊛ (Y_c − ⟨S_c⟩)`.
    pub(super) yt: [Mat<f64>; 3],
    prior: Prior,
    /// Per-column scratch (length `m`) of the outlier pass.
    col_e: Vec<f64>,
    col_v: Vec<f64>,
}

/// The posterior of the outlier prior.
enum Prior {
    Gamma(GammaPosterior),
    SpikeSlab(SlabPosterior),
}

/// `OutlierPrior::Gamma`: per-entry precisions and their hyper-prior.
struct GammaPosterior {
    /// `γ_j` per coordinate, `M x I`.
    gamma: [Mat<f64>; 3],
    /// `Σ γ` and `Σ ln γ` over the observed entries, per coordinate, from the last outlier
    /// pass: the inputs of empirical Bayes.
    sums: [GammaSums; 3],
    a_gamma: f64,
    b_gamma: f64,
}

/// `OutlierPrior::SpikeSlab`: the outlier probability `π_c` and slab precision `γ_c` per
/// coordinate, and the sums of the last outlier pass that update them.
struct SlabPosterior {
    pi: [f64; 3],
    gamma_s: [f64; 3],
    sums: [SlabSums; 3],
    /// The responsibilities `ρ` of one column (scratch of the pass).
    col_rho: Vec<f64>,
}

/// Per-coordinate sums of the outlier precisions over the observed entries (see
/// `GammaPosterior::sums`).
#[derive(Debug, Clone, Copy, Default)]
struct GammaSums {
    /// `Σ γ` and `Σ ln γ`.
    gamma: f64,
    ln_gamma: f64,
}

/// Per-coordinate sums of the spike and slab over the observed entries: `Σ ρ` and `Σ E[S²]`,
/// the inputs of `SlabPosterior::update`.
#[derive(Debug, Clone, Copy, Default)]
struct SlabSums {
    rho: f64,
    es2: f64,
}

/// What the outlier pass reads of the other sub-states, and the noise sums it writes.
pub(super) struct OutlierInputs<'a> {
    pub(super) obs: &'a Observed,
    /// `⟨X_c⟩`.
    pub(super) x: &'a [Mat<f64>; 3],
    /// Noise precision per coordinate and bin.
    pub(super) tau_bin: &'a [Vec<f64>; 3],
    /// `Noise::bin_sums`, written.
    pub(super) bin_sums: &'a mut [Vec<[f64; 3]>; 3],
}

impl Outliers {
    /// `⟨S⟩ = 0`, `Ỹ = y`, and the prior's weakest start.
    pub(super) fn new(obs: &Observed, params: &CleanParams) -> Self {
        let (m, i) = (obs.m, obs.i);
        let prior = match params.outlier_prior {
            OutlierPrior::SpikeSlab => Prior::SpikeSlab(SlabPosterior {
                pi: [0.0; 3],
                gamma_s: [1.0; 3],
                sums: [SlabSums::default(); 3],
                col_rho: vec![0.0; m],
            }),
            OutlierPrior::Gamma => Prior::Gamma(GammaPosterior {
                gamma: std::array::from_fn(|_| Mat::from_fn(m, i, |_, _| 1.0)),
                sums: [GammaSums::default(); 3],
                a_gamma: HYPER0,
                b_gamma: HYPER0,
            }),
        };
        Self {
            robust: params.robust,
            s_mean: std::array::from_fn(|_| Mat::zeros(m, i)),
            yt: obs.y.clone(),
            prior,
            col_e: vec![0.0; m],
            col_v: vec![0.0; m],
        }
    }

    /// Whether the prior is the spike and slab (whose hyper-parameters are updated from the
    /// first iteration).
    pub(super) fn spike(&self) -> bool {
        matches!(self.prior, Prior::SpikeSlab(_))
    }

    /// The spike and slab's `(π_c, γ_c)`; the Gamma prior's are `(0, 1)`, never used.
    pub(super) fn slab(&self) -> ([f64; 3], [f64; 3]) {
        match &self.prior {
            Prior::SpikeSlab(s) => (s.pi, s.gamma_s),
            Prior::Gamma(_) => ([0.0; 3], [1.0; 3]),
        }
    }

    /// The prior's start from the residual of the initial fit `x` and the start's cells
    /// `start` (the suspects are the observed cells outside it); `tau` and `tau_bin` are the
    /// initial noise precisions.
    pub(super) fn init(
        &mut self,
        obs: &Observed,
        x: &[Mat<f64>; 3],
        tau: &[f64; 3],
        tau_bin: &[Vec<f64>; 3],
        start: &[bool],
    ) {
        match &mut self.prior {
            Prior::SpikeSlab(s) => s.init(obs, x, tau, start),
            Prior::Gamma(g) => g.init(obs, x, tau_bin, start),
        }
    }

    vectorized!(Outliers, pub(super) fn update(&mut self, inp: OutlierInputs<'a>) -> () => outlier_pass);

    /// Outlier means and variances on the observed entries (and the precisions, or the
    /// responsibilities), then `Ỹ`; in the same pass the sums the noise update and the outlier
    /// prior's update need (`bin_sums`, and the prior's own sums).
    #[inline(always)]
    fn outlier_pass(&mut self, inp: OutlierInputs<'_>) {
        let cols = Columns {
            s_mean: &mut self.s_mean,
            yt: &mut self.yt,
            e: &mut self.col_e,
            v: &mut self.col_v,
        };
        match &mut self.prior {
            Prior::SpikeSlab(s) => s.pass(inp, cols),
            Prior::Gamma(g) => g.pass(inp, cols),
        }
    }

    /// The prior's hyper-parameters from the sums of the last pass (`n_obs` observed entries
    /// per coordinate; the slab is held at least as wide as the noise of `tau`).
    pub(super) fn update_prior(&mut self, n_obs: usize, tau: &[f64; 3]) {
        match &mut self.prior {
            Prior::SpikeSlab(s) => s.update(n_obs, tau),
            Prior::Gamma(g) => g.update(n_obs),
        }
    }
}

/// The outputs and scratch of the outlier pass that are the same for both priors.
struct Columns<'a> {
    s_mean: &'a mut [Mat<f64>; 3],
    yt: &'a mut [Mat<f64>; 3],
    e: &'a mut [f64],
    v: &'a mut [f64],
}

impl GammaPosterior {
    /// Initial outlier precisions: the start's suspects get the precision of their residual
    /// (their S is free to take it), every other cell `GAMMA_START` times the noise precision
    /// (its S starts near zero and grows only where the data insist).
    fn init(&mut self, obs: &Observed, x: &[Mat<f64>; 3], tau_bin: &[Vec<f64>; 3], start: &[bool]) {
        const GAMMA_START: f64 = 10.0;
        for c in 0..3 {
            for ii in 0..obs.i {
                let t = tau_bin[c][ii];
                for mm in 0..obs.m {
                    let k = mm * obs.i + ii;
                    if !obs.mask[k] {
                        continue;
                    }
                    let r = obs.y[c][(mm, ii)] - x[c][(mm, ii)];
                    self.gamma[c][(mm, ii)] = if start[k] {
                        GAMMA_START * t
                    } else {
                        1.0 / (r * r).max(1.0 / t)
                    };
                }
            }
        }
    }

    /// The Gamma prior's pass (`outlier_column` per column).
    #[inline(always)]
    fn pass(&mut self, inp: OutlierInputs<'_>, cols: Columns<'_>) {
        let (ag, bg) = (self.a_gamma + 0.5, self.b_gamma);
        for c in 0..3 {
            let mut acc = GammaSums::default();
            for ii in 0..inp.obs.i {
                let t = inp.tau_bin[c][ii];
                let o = inp.obs.o.col_as_slice(ii);
                // The Gamma prior updates its γ in place.
                let g = self.gamma[c].col_as_slice_mut(ii);
                let col = OutlierColumn {
                    o,
                    y: inp.obs.y[c].col_as_slice(ii),
                    x: inp.x[c].col_as_slice(ii),
                    s: cols.s_mean[c].col_as_slice_mut(ii),
                    g: &mut *g,
                    yt: cols.yt[c].col_as_slice_mut(ii),
                    e: &mut *cols.e,
                    v: &mut *cols.v,
                };
                let [sq, x2, var_s, gamma] = outlier_column(col, t, ag, bg);
                acc.gamma += gamma;
                acc.ln_gamma += sum_ln_masked(o, g);
                inp.bin_sums[c][ii] = [sq, x2, var_s];
            }
            self.sums[c] = acc;
        }
    }

    /// Empirical Bayes on `(a_γ, b_γ)`, jointly over the three coordinates
    /// (`stats::gamma_prior_update`).
    fn update(&mut self, n_obs: usize) {
        let a_n = self.a_gamma + 0.5;
        let n = 3 * n_obs;
        if n == 0 {
            return;
        }
        // Gathered by the outlier pass.
        let sum_g: f64 = self.sums.iter().map(|s| s.gamma).sum();
        let sum_ln_g: f64 = self.sums.iter().map(|s| s.ln_gamma).sum();
        // γ = a_N / b_N  =>  ln b_N = ln a_N − ln γ.
        let sum_ln_b = n as f64 * a_n.ln() - sum_ln_g;
        if let Some((a, b)) = gamma_prior_update(a_n, n, sum_g, sum_ln_b) {
            self.a_gamma = a;
            self.b_gamma = b;
        }
    }
}

impl SlabPosterior {
    /// The spike and slab's start: per coordinate, the outlier probability is the suspects'
    /// share and the slab's variance their mean squared residual, at least 100 noise
    /// variances (with no suspect: a slab ten noise sigmas wide and the probability `PI_MIN`).
    fn init(&mut self, obs: &Observed, x: &[Mat<f64>; 3], tau: &[f64; 3], start: &[bool]) {
        for c in 0..3 {
            let (mut n, mut ss) = (0.0, 0.0);
            for ii in 0..obs.i {
                for mm in 0..obs.m {
                    let k = mm * obs.i + ii;
                    if obs.mask[k] && !start[k] {
                        n += 1.0;
                        ss += (obs.y[c][(mm, ii)] - x[c][(mm, ii)]).powi(2);
                    }
                }
            }
            self.pi[c] = (n / obs.n_obs.max(1) as f64).clamp(PI_MIN, PI_MAX);
            let floor = 100.0 / tau[c];
            self.gamma_s[c] = if n > 0.0 {
                1.0 / (ss / n).max(floor)
            } else {
                1.0 / floor
            };
        }
    }

    /// The spike and slab's pass (`slab_column` per column).
    #[inline(always)]
    fn pass(&mut self, inp: OutlierInputs<'_>, cols: Columns<'_>) {
        for c in 0..3 {
            let (gs, logit_pi) = (self.gamma_s[c], (self.pi[c] / (1.0 - self.pi[c])).ln());
            let mut acc = SlabSums::default();
            for ii in 0..inp.obs.i {
                let t = inp.tau_bin[c][ii];
                // The responsibilities are scratch.
                let col = OutlierColumn {
                    o: inp.obs.o.col_as_slice(ii),
                    y: inp.obs.y[c].col_as_slice(ii),
                    x: inp.x[c].col_as_slice(ii),
                    s: cols.s_mean[c].col_as_slice_mut(ii),
                    g: &mut self.col_rho[..],
                    yt: cols.yt[c].col_as_slice_mut(ii),
                    e: &mut *cols.e,
                    v: &mut *cols.v,
                };
                let [sq, x2, var_s, rho, es2] = slab_column(col, t, gs, logit_pi);
                acc.rho += rho;
                acc.es2 += es2;
                inp.bin_sums[c][ii] = [sq, x2, var_s];
            }
            self.sums[c] = acc;
        }
    }

    /// The spike and slab's hyper-parameters per coordinate: `π_c = Σ ρ / |Ω|` (under a flat
    /// Beta prior, at most `PI_MAX`: outliers are the minority) and
    /// `γ_c = (h + ½ Σ ρ) / (h + ½ Σ E[S²])`, the slab precision of the entries it holds.
    fn update(&mut self, n_obs: usize, tau: &[f64; 3]) {
        let n = n_obs as f64;
        for (c, &tau_c) in tau.iter().enumerate() {
            let SlabSums { rho, es2 } = self.sums[c];
            let pi = (rho + 1.0) / (n + 2.0);
            if pi.is_finite() {
                self.pi[c] = pi.clamp(PI_MIN, PI_MAX);
            }
            let g = (HYPER0 + 0.5 * rho) / (HYPER0 + 0.5 * es2);
            if g.is_finite() && g > 0.0 {
                self.gamma_s[c] = g.min(SLAB_MAX * tau_c);
            }
        }
    }
}

/// One column of the outlier update: inputs `o`, `y`, `x`, outputs `s` (⟨S⟩), `g` (γ, updated
/// in place, or the responsibilities) and `yt` (Ỹ), and scratch `e`, `v`, all of one length.
struct OutlierColumn<'a> {
    o: &'a [f64],
    y: &'a [f64],
    x: &'a [f64],
    s: &'a mut [f64],
    g: &'a mut [f64],
    yt: &'a mut [f64],
    e: &'a mut [f64],
    v: &'a mut [f64],
}

/// The slices of one column, each cut to the length of `o`, so that the loops over them carry
/// no bounds checks.
type ColumnSlices<'a> = (
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a mut [f64],
    &'a mut [f64],
    &'a mut [f64],
    &'a mut [f64],
    &'a mut [f64],
);

impl<'a> OutlierColumn<'a> {
    /// `(o, y, x, s, g, yt, e, v)`, each of the length of `o`.
    #[inline(always)]
    fn trimmed(self) -> ColumnSlices<'a> {
        let n = self.o.len();
        (
            self.o,
            &self.y[..n],
            &self.x[..n],
            &mut self.s[..n],
            &mut self.g[..n],
            &mut self.yt[..n],
            &mut self.e[..n],
            &mut self.v[..n],
        )
    }
}

/// Updates one column and returns its sums `[Σ e², Σ ⟨x⟩², Σ Var S, Σ γ]` over the mask.
///
/// Branch-free: `o` is 1 on the mask, 0 off it, and `y` is 0 off it, so off-mask entries get
/// s = 0, Ỹ = 0 and keep their γ. The element-wise part has no sum in it, so it vectorises;
/// the residual `e` and `Var S` go to scratch and are summed in lanes after.
#[inline(always)]
fn outlier_column(col: OutlierColumn<'_>, t: f64, ag: f64, bg: f64) -> [f64; 4] {
    let (o, y, x, s, g, yt, e, v) = col.trimmed();
    let n = o.len();
    for mm in 0..n {
        let var = 1.0 / (g[mm] + t);
        let sm = o[mm] * t * var * (y[mm] - x[mm]);
        s[mm] = sm;
        let g_new = (ag / (bg + 0.5 * (sm * sm + var))).clamp(GAMMA_MIN, GAMMA_MAX);
        g[mm] += o[mm] * (g_new - g[mm]);
        yt[mm] = y[mm] - sm;
        e[mm] = y[mm] - o[mm] * x[mm] - sm;
        v[mm] = var;
    }
    // `o` is 0 or 1, so `Σ (o x)² = Σ o x²`.
    [dot(e, e), dot3(o, x, x), dot(o, v), dot(o, g)]
}

/// The spike and slab's column update: as `outlier_column`, with `g` scratch that receives the
/// responsibilities `ρ`. Given the slab, `S_j` has variance `v = 1/(γ_c + τ)` and mean
/// `μ = τ v (y − ⟨x⟩)`; the log odds of the slab are `logit π + ½ ln(γ_c v) + ½ μ²/v`;
/// `⟨S⟩ = ρ μ`, `E[S²] = ρ (μ² + v)`. Returns `[Σ e², Σ ⟨x⟩², Σ Var S, Σ ρ, Σ E[S²]]` over the
/// mask.
#[inline(always)]
fn slab_column(col: OutlierColumn<'_>, t: f64, gs: f64, logit_pi: f64) -> [f64; 5] {
    let (o, y, x, s, g, yt, e, v) = col.trimmed();
    let n = o.len();
    let var = 1.0 / (gs + t);
    let l0 = logit_pi + 0.5 * (gs * var).ln();
    let half_inv_var = 0.5 / var;
    for mm in 0..n {
        let mu = t * var * (y[mm] - x[mm]);
        let lo = l0 + half_inv_var * mu * mu;
        let rho = o[mm] / (1.0 + exp(-lo));
        let sm = rho * mu;
        g[mm] = rho;
        s[mm] = sm;
        yt[mm] = y[mm] - sm;
        e[mm] = y[mm] - o[mm] * x[mm] - sm;
        v[mm] = rho * ((1.0 - rho) * mu * mu + var);
    }
    let var_s = dot(o, v);
    [
        dot(e, e),
        dot3(o, x, x),
        var_s,
        dot(o, g),
        var_s + dot(s, s),
    ]
}

/// `Σ ln g` over the entries where `o` is 1 (each `g` in `[GAMMA_MIN, GAMMA_MAX]`, as the
/// outlier update keeps it), without one `ln` per entry: eight running products take one
/// factor each per 8 entries and are then brought back to `[1, 2)`, their binary exponents
/// summed exactly; a factor times a value below 2 cannot leave the normal range. Fixed lanes
/// and no branch, so it vectorises.
#[inline(always)]
fn sum_ln_masked(o: &[f64], g: &[f64]) -> f64 {
    const MANTISSA: u64 = 0x000f_ffff_ffff_ffff;
    const ONE: u64 = 0x3ff0_0000_0000_0000;
    const W: usize = 8;
    let mut acc = [1.0f64; W];
    let mut exps = [0i64; W];
    let renormalise = |acc: &mut [f64; W], exps: &mut [i64; W]| {
        for (a, e) in acc.iter_mut().zip(exps.iter_mut()) {
            let bits = a.to_bits();
            *e += ((bits >> 52) & 0x7ff) as i64 - 1023;
            *a = f64::from_bits((bits & MANTISSA) | ONE);
        }
    };
    let (co, cg) = (o.chunks_exact(W), g.chunks_exact(W));
    let (ro, rg) = (co.remainder(), cg.remainder());
    // `o` is 0 or 1, so `g o + (1 − o)` is exactly `g` or 1, without a branch.
    for (oc, gc) in co.zip(cg) {
        for l in 0..W {
            acc[l] *= gc[l] * oc[l] + (1.0 - oc[l]);
        }
        renormalise(&mut acc, &mut exps);
    }
    for (l, (&o, &g)) in ro.iter().zip(rg).enumerate() {
        acc[l] *= g * o + (1.0 - o);
    }
    renormalise(&mut acc, &mut exps);
    // Each is in [1, 2): their product is below 256.
    let prod: f64 = acc.iter().product();
    prod.ln() + exps.iter().sum::<i64>() as f64 * std::f64::consts::LN_2
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng, rngs::StdRng};

    /// The running products give `Σ ln γ` over the mask to rounding, across the whole range
    /// the outlier update allows, for any length (partial chunks included).
    #[test]
    fn sum_of_logs_matches_the_direct_sum() {
        let mut rng = StdRng::seed_from_u64(5);
        for len in [0, 1, 7, 8, 9, 31, 256, 1000] {
            let g: Vec<f64> = (0..len)
                .map(|_| 10f64.powf(rng.random_range(-60.0..60.0)))
                .map(|v: f64| v.clamp(GAMMA_MIN, GAMMA_MAX))
                .collect();
            let o: Vec<f64> = (0..len)
                .map(|_| if rng.random::<f64>() < 0.8 { 1.0 } else { 0.0 })
                .collect();
            let direct: f64 = o
                .iter()
                .zip(&g)
                .filter(|&(&o, _)| o != 0.0)
                .map(|(_, g)| g.ln())
                .sum();
            let fast = sum_ln_masked(&o, &g);
            let scale = o.iter().sum::<f64>().max(1.0) * 140.0;
            assert!(
                (fast - direct).abs() <= 1e-12 * scale,
                "len {len}: {fast} vs {direct}"
            );
        }
    }
}
