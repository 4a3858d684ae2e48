//! The noise sub-state of the iteration: the Gamma posteriors of the noise precisions, pooled
//! per coordinate (`τ_c`, what the stopping rule and pruning use) and per coordinate and
//! across-track bin (`τ_ci`, what the updates weigh each sounding by), and the per-bin sums of
//! the last pass over the data that update them.

use super::factors::Moments;
use super::{HYPER0, Observed};
use crate::clean::CleanParams;
use crate::clean::lanes::dot;
use crate::clean::small::packed_len;
use crate::stats::{MAD_TO_SIGMA, lower_median_in_place};
use faer::Mat;

/// Shape of the Gamma prior of a per-bin noise precision around the pooled one (half the
/// observations it is worth). Small against the ~100-1000 soundings of a bin in a block, large
/// enough that a bin with a handful keeps the pooled value.
const NOISE_BIN_PRIOR: f64 = 4.0;

/// The noise precisions and their sufficient statistics.
pub(super) struct Noise {
    /// Pooled noise precision per coordinate.
    pub(super) tau: [f64; 3],
    /// Noise precision per coordinate and across-track bin, `τ_ci`; all equal to `tau[c]`
    /// unless `per_bin`.
    pub(super) tau_bin: [Vec<f64>; 3],
    /// One precision per bin (`CleanParams::noise_per_bin`).
    per_bin: bool,
    /// Ceiling of each coordinate's precision, from the variance floors.
    tau_max: [f64; 3],
    /// Observed entries per bin.
    n_bin: Vec<f64>,
    /// Per-bin sums `[Σ (y − ⟨x⟩ − ⟨s⟩)², Σ ⟨x⟩², Σ Var S]` over the observed entries, per
    /// coordinate, from the last pass over them (the outlier update, or `residual_sums`
    /// without one): the inputs of the noise update, per bin and (summed) pooled.
    pub(super) bin_sums: [Vec<[f64; 3]>; 3],
}

impl Noise {
    /// Unit precisions on the grid of `obs`, with the floors of `params`.
    pub(super) fn new(obs: &Observed, params: &CleanParams) -> Self {
        let (m, i) = (obs.m, obs.i);
        Self {
            tau: [1.0; 3],
            tau_bin: std::array::from_fn(|_| vec![1.0; i]),
            per_bin: params.noise_per_bin,
            tau_max: [
                1.0 / params.horizontal_var_floor.max(1e-300),
                1.0 / params.horizontal_var_floor.max(1e-300),
                1.0 / params.noise_var_floor.max(1e-300),
            ],
            n_bin: (0..i)
                .map(|ii| (0..m).filter(|&mm| obs.mask[mm * i + ii]).count() as f64)
                .collect(),
            bin_sums: std::array::from_fn(|_| vec![[0.0; 3]; i]),
        }
    }

    /// Initial noise precisions from the residual of the initial fit `x` on the cells of `mask`
    /// (all entries, outliers included, so S starts small and grows only where the data ask for
    /// it).
    pub(super) fn init(&mut self, obs: &Observed, x: &[Mat<f64>; 3], mask: &[bool]) {
        let n_obs = mask.iter().filter(|&&o| o).count().max(1);
        for c in 0..3 {
            let mut ss = 0.0;
            for ii in 0..obs.i {
                let (y, x) = (obs.y[c].col_as_slice(ii), x[c].col_as_slice(ii));
                for mm in 0..obs.m {
                    if mask[mm * obs.i + ii] {
                        ss += (y[mm] - x[mm]).powi(2);
                    }
                }
            }
            let var = ss / n_obs as f64;
            self.tau[c] = if var > 0.0 {
                (1.0 / var).min(self.tau_max[c])
            } else {
                self.tau_max[c]
            };
            self.tau_bin[c].fill(self.tau[c]);
        }
    }

    /// The noise update's sums without an outlier term (the non-robust model).
    pub(super) fn residual_sums(&mut self, obs: &Observed, x: &[Mat<f64>; 3]) {
        for c in 0..3 {
            for ii in 0..obs.i {
                let o = obs.o.col_as_slice(ii);
                let y = obs.y[c].col_as_slice(ii);
                let xs = x[c].col_as_slice(ii);
                let (mut sq, mut x2) = (0.0, 0.0);
                for mm in 0..o.len() {
                    let x = o[mm] * xs[mm];
                    let e = y[mm] - x;
                    sq += e * e;
                    x2 += x * x;
                }
                self.bin_sums[c][ii] = [sq, x2, 0.0];
            }
        }
    }

    /// Noise precision per coordinate: `τ_c = (a₀ + |Ω|/2) / (b₀ + ½ Σ_Ω E[(y − x − s)²])`,
    /// with `Σ_Ω E[x²] = ⟨Ψ³_c, H⟩` (from `mo`, with `Ψ³` filled for rank `r`) and the variance
    /// floor. With `per_bin`, then one per bin from the bin's own sums under a Gamma prior of
    /// mean `τ_c` worth `2 NOISE_BIN_PRIOR` observations: a bin with few soundings keeps the
    /// pooled value.
    pub(super) fn update(&mut self, mo: &Moments, r: usize, n_obs: usize) {
        let p = packed_len(r);
        for c in 0..3 {
            // Gathered by the outlier update (`Var S` as it was when `⟨S⟩` was computed).
            let [sq, x2, var_s] = self.bin_sums[c].iter().fold([0.0; 3], |acc, b| {
                [acc[0] + b[0], acc[1] + b[1], acc[2] + b[2]]
            });
            let w = &mo.wpsi3[c * p..(c + 1) * p];
            let ex2 = dot(w, &mo.h[..p]);
            let var_x = (ex2 - x2).max(0.0);
            let denom = HYPER0 + 0.5 * (sq + var_x + var_s);
            let tau = (HYPER0 + 0.5 * n_obs as f64) / denom;
            self.tau[c] = if tau.is_finite() {
                tau.min(self.tau_max[c])
            } else {
                self.tau_max[c]
            };
            if self.per_bin {
                self.update_bins(c, w, mo, p);
            } else {
                self.tau_bin[c].fill(self.tau[c]);
            }
        }
    }

    /// The per-bin precisions of coordinate `c` around its pooled one; `w` is the packed,
    /// off-diagonal-doubled `Ψ³_c`.
    fn update_bins(&mut self, c: usize, w: &[f64], mo: &Moments, p: usize) {
        let pooled = self.tau[c];
        for ii in 0..self.tau_bin[c].len() {
            let [sq, x2, var_s] = self.bin_sums[c][ii];
            let ex2 = dot(w, &mo.qt.col_as_slice(ii)[..p]);
            let var_x = (ex2 - x2).max(0.0);
            let denom = NOISE_BIN_PRIOR / pooled + 0.5 * (sq + var_x + var_s);
            let tau = (NOISE_BIN_PRIOR + 0.5 * self.n_bin[ii]) / denom;
            self.tau_bin[c][ii] = if tau.is_finite() {
                tau.min(self.tau_max[c])
            } else {
                pooled
            };
        }
    }

    /// The noise update of z with the detail field's share (`detail.rs`): `τ_z = A / B`
    /// becomes `A / (B + ½ Σ_Ω Var d)`, spread over the bins in proportion.
    pub(super) fn add_detail_trace(&mut self, tr_o: f64, n_obs: usize) {
        let a = HYPER0 + 0.5 * n_obs as f64;
        let t = a / (a / self.tau[2] + 0.5 * tr_o);
        if t.is_finite() && t > 0.0 {
            let ratio = t / self.tau[2];
            self.tau[2] = t;
            for tb in &mut self.tau_bin[2] {
                *tb *= ratio;
            }
        }
    }

    /// The verdict's sigma per across-track bin of coordinate `c`: the bin's noise sigma, never
    /// below the robust spread of that bin's residuals to `x_c`. Range noise grows across the
    /// swath; where the sparse term has absorbed the outer beams' noise, the fitted precision
    /// is too high and its sigma alone would reject seafloor. The spread is the lower median
    /// of the absolute residuals, which holds while half of the bin's soundings are good: the
    /// mean of the two middle values is already the blunders' scale when half are bad (two
    /// blunders in a bin of a 4-ping block). `column` is scratch.
    pub(super) fn verdict_sd(
        &self,
        c: usize,
        obs: &Observed,
        x_c: &Mat<f64>,
        column: &mut Vec<f64>,
    ) -> Vec<f64> {
        let (m, i) = (obs.m, obs.i);
        (0..i)
            .map(|ii| {
                let sd = (1.0 / self.tau_bin[c][ii]).sqrt();
                column.clear();
                column.extend(
                    (0..m)
                        .filter(|&mm| obs.mask[mm * i + ii])
                        .map(|mm| (obs.y[c][(mm, ii)] - x_c[(mm, ii)]).abs()),
                );
                if column.is_empty() {
                    sd
                } else {
                    sd.max(MAD_TO_SIGMA * lower_median_in_place(column))
                }
            })
            .collect()
    }
}
