//! The rank sub-state of the iteration: the ARD precisions `λ_r` shared by the three modes,
//! and the pruning of dead components, which shrinks the active rank within the buffers.

use super::HYPER0;
use super::factors::Factors;

/// Ceiling of an ARD precision: a component this tightly held to zero is dead.
const LAMBDA_MAX: f64 = 1e12;

/// The ARD precisions of the components.
pub(super) struct Ard {
    /// `λ_r`, the first `Factors::r` of them active.
    pub(super) lambda: Vec<f64>,
}

impl Ard {
    /// Unit precisions for the start's rank `r0`.
    pub(super) fn new(r0: usize) -> Self {
        Self {
            lambda: vec![1.0; r0],
        }
    }

    /// `λ_r = (c₀ + ½ Σ_n I_n) / (d₀ + ½ Σ_n Σ_rows (μ² + Σ_rr))`.
    pub(super) fn update(&mut self, f: &Factors) {
        let rows = (f.a1.nrows() + f.a2.nrows() + 3) as f64;
        for a in 0..f.r {
            let ss = f.column_second_moment(a);
            let l = (HYPER0 + 0.5 * rows) / (HYPER0 + 0.5 * ss);
            self.lambda[a] = if l.is_finite() {
                l.min(LAMBDA_MAX)
            } else {
                LAMBDA_MAX
            };
        }
    }

    /// Keeps only the precisions of the components `keep` (increasing), in that order.
    pub(super) fn keep_components(&mut self, keep: &[usize]) {
        for (dst, &src) in keep.iter().enumerate() {
            if dst != src {
                self.lambda[dst] = self.lambda[src];
            }
        }
    }
}

/// The components to keep, or `None` when all are kept (or none would be): those whose energy
/// `‖a¹_r‖²‖a²_r‖²‖a³_r‖²` is at least `rel` of the largest, and with `below_noise` (after the
/// ARD warm-up) only those above what a fit to pure noise would capture (`noise_energy` of at
/// least 1): ARD drives such components to zero anyway, over tens of iterations, while they
/// cost every iteration `R²` work. `tau` is the pooled noise precision, `n_obs` the observed
/// entries.
pub(super) fn components_to_keep(
    f: &Factors,
    tau: &[f64; 3],
    n_obs: usize,
    rel: f64,
    below_noise: bool,
) -> Option<Vec<usize>> {
    let r = f.r;
    // Per component: `‖a¹‖²‖a²‖²‖a³‖²`, and whether it stands above the noise.
    let energy: Vec<(f64, bool)> = (0..r)
        .map(|a| {
            let n12 = f.energy12(a);
            let above_noise = !below_noise || noise_energy(f, tau, n_obs, a, n12) >= 1.0;
            (n12 * f.energy3(a), above_noise)
        })
        .collect();
    let max = energy.iter().map(|e| e.0).fold(0.0, f64::max);
    let keep: Vec<usize> = (0..r)
        .filter(|&a| {
            let (e, above_noise) = energy[a];
            e >= rel * max && e.is_finite() && above_noise
        })
        .collect();
    (keep.len() != r && !keep.is_empty()).then_some(keep)
}

/// Component `a`'s energy on the observed entries in units of the noise variance, over
/// `(√M + √I)²`: the energy that the best rank-one fit to pure noise captures (the edge of the
/// Marchenko-Pastur law). Below 1 a component explains no more than noise would. `n12` is
/// `‖a¹_r‖²‖a²_r‖²` of component `a`.
fn noise_energy(f: &Factors, tau: &[f64; 3], n_obs: usize, a: usize, n12: f64) -> f64 {
    let (m, i) = (f.a1.nrows(), f.a2.nrows());
    let frac = n_obs as f64 / (m * i) as f64;
    let edge = ((m as f64).sqrt() + (i as f64).sqrt()).powi(2);
    let n3: f64 = (0..3).map(|c| tau[c] * f.a3[(c, a)].powi(2)).sum();
    frac * n12 * n3 / edge
}
