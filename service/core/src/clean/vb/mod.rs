//! The mean-field variational-Bayes iteration (DESIGN.md section 4), Gauss-Seidel over the modes.
//!
//! Each iteration, with `P = R (R + 1) / 2` packed second-moment columns:
//! 1. `g2 = O · Ψ²` (one `M x I x P` GEMM, or by index lists of the missing cells:
//!    `masksum.rs`), `z_c = Ỹ_c · A²` for the three coordinates, where `Ỹ = O ⊛ (Y − ⟨S⟩)`; then every mode-1 row: `Σ_m = (g2_m ⊛ W3 + Λ)⁻¹` with
//!    `W3 = Σ_c τ_c Ψ³_c`, `μ_m = Σ_m Σ_c τ_c μ³_c ⊛ z_c[m]`.
//! 2. `g1 = Oᵀ · Ψ¹`, `t_c = Ỹ_cᵀ · A¹`; every mode-2 row the same way.
//! 3. `H = Σ_i Ψ²_i ⊛ g1_i` (= Σ_{m,i} O_{mi} Ψ¹_m ⊛ Ψ²_i); mode-3 rows `Σ_c = (τ_c H + Λ)⁻¹`,
//!    `μ_c = τ_c Σ_c Σ_i μ²_i ⊛ t_c[i]`.
//! 4. `⟨X_c⟩ = A¹ diag(μ³_c) A²ᵀ`; the outliers (spike and slab: the responsibilities `ρ_j`
//!    and `⟨S_j⟩ = ρ_j μ_j`; Gamma prior: means and precisions), the noise precisions (using
//!    `Σ_Ω E[x²] = ⟨Ψ³_c, H⟩`), the ARD precisions after the warm-up, the outlier prior's
//!    hyper-parameters (`π_c`, `γ_c`, or empirical Bayes on `(a_γ, b_γ)`), and pruning of dead
//!    components.
//!
//! No buffer is allocated inside the loop; pruning shrinks the active rank within the buffers.
//!
//! The state is split by ownership, one sub-state per part of the model, each with its own
//! updates; [`run`] calls them in the order above, one stage per call:
//!
//! | sub-state | module | owns | updated by |
//! |---|---|---|---|
//! | [`Observed`] | here | the scaled data `Y`, the mask `O` and its index lists | the detail field only (`y_z` less `d̄`) |
//! | `Factors` | `factors` | `A¹`, `A²`, `A³`, their row covariances, `⟨X⟩`, the packed moments | `update_mode1..3`, `reconstruct` |
//! | `Outliers` | `outliers` | `⟨S⟩`, `Ỹ`, the spike and slab's or the Gamma prior's posterior | `update`, `update_prior` |
//! | `Noise` | `noise` | `τ_c`, `τ_ci` and the per-bin sums that update them | `update`, `add_detail_trace` |
//! | `Ard` | `rank` | the ARD precisions `λ_r`; `rank::components_to_keep` decides pruning | `update`, `keep_components` |
//! | `DetailLoop` | here | the optional detail field (`detail.rs`) | `step`, `finish` |

mod factors;
mod noise;
mod outliers;
mod rank;

use super::detail::DetailState;
use super::init::{
    InitFactors, init_mask, refine_mask, second_fits_better, start_from, start_residuals,
};
use super::masksum::SparseRows;
use super::scale::{Scale, robust_scale};
use super::{CleanParams, DetailPrior, Factorization, StopReason, Tensor};
use crate::stream::BlockPosterior;
use factors::{FactorInputs, Factors};
use faer::Mat;
use noise::Noise;
use outliers::{OutlierInputs, Outliers};
use rank::Ard;

/// Initial (and weakest) value of every Gamma hyper-parameter (DESIGN.md section 4).
const HYPER0: f64 = 1e-6;

/// The factorisation of `tensor` (see `clean::factorize`): scale, start, iterate, finish.
pub(super) fn run(
    tensor: &Tensor<'_>,
    params: &CleanParams,
    keep_going: &mut dyn FnMut(usize) -> bool,
) -> Factorization {
    let (m, i) = (tensor.m, tensor.i);
    let n_obs = tensor.mask.iter().filter(|&&o| o).count();
    if n_obs == 0 || m == 0 || i == 0 {
        return no_data(m, i);
    }
    let (scales, y) = scaled(tensor, n_obs);
    let (start_mask, init) = start(&y, tensor.mask, params);
    let mut vb = Vb::new(tensor.mask, y, init, n_obs, params);
    vb.begin(&start_mask);
    let progress = vb.iterate(params, keep_going);
    let var_d = vb.end_detail();
    let mut f = vb.finish(&scales, params.outlier_sigmas, progress);
    if let Some(var_d) = var_d {
        let s2 = scales[2].scale * scales[2].scale;
        for (v, dv) in f.var_x_z.iter_mut().zip(var_d) {
            *v = sanitize(*v + dv * s2);
        }
    }
    f
}

/// The result for a tensor without an observed entry.
fn no_data(m: usize, i: usize) -> Factorization {
    let n_cells = m * i;
    Factorization {
        x: vec![0.0; 3 * n_cells],
        var_x_z: vec![0.0; n_cells],
        s: vec![0.0; 3 * n_cells],
        outlier: vec![false; 3 * n_cells],
        noise_var: [0.0; 3],
        noise_var_z_bin: vec![0.0; i],
        rank: 0,
        iterations: 0,
        stop: StopReason::NoData,
        last_change: 0.0,
        local: Default::default(),
        holes: Default::default(),
        features: Default::default(),
        local_outlier: Vec::new(),
        noise_scale_z: Vec::new(),
        detail_fit: None,
        posterior: Default::default(),
    }
}

/// The robust centre and scale of each coordinate slice over its `n_obs` observed cells, and
/// the slices in those units (0 off the mask).
fn scaled(tensor: &Tensor<'_>, n_obs: usize) -> ([Scale; 3], [Mat<f64>; 3]) {
    let (m, i) = (tensor.m, tensor.i);
    let n_cells = m * i;
    let mut scales = [Scale {
        centre: 0.0,
        scale: 1.0,
    }; 3];
    let mut obs_vals = Vec::with_capacity(n_obs);
    for (c, sc) in scales.iter_mut().enumerate() {
        obs_vals.clear();
        obs_vals.extend(
            (0..n_cells)
                .filter(|&k| tensor.mask[k])
                .map(|k| tensor.values[c * n_cells + k]),
        );
        *sc = robust_scale(&mut obs_vals);
    }
    let y: [Mat<f64>; 3] = std::array::from_fn(|c| {
        let sc = scales[c];
        Mat::from_fn(m, i, |mm, ii| {
            let k = mm * i + ii;
            if tensor.mask[k] {
                (tensor.values[c * n_cells + k] - sc.centre) / sc.scale
            } else {
                0.0
            }
        })
    });
    (scales, y)
}

/// The start (`init.rs`): the cells it is fitted to, and its factors of rank
/// `CleanParams::init_rank`.
///
/// Suspects (by the local median) are left out of a first fit, re-judged against that fit
/// (which follows the relief, so crests are not mistaken for spikes), and the final start is
/// fitted to the cells that are left. Where the coarse pass finds blobs the local median cannot
/// see (fish schools), a second start is made without them too and taken where it fits the
/// data clearly better, robustly: a start that follows a school bends a whole band of pings
/// towards it, and the iteration never leaves it; a coarse pass fooled by the relief costs the
/// other start.
fn start(y: &[Mat<f64>; 3], mask: &[bool], params: &CleanParams) -> (Vec<bool>, InitFactors) {
    let (r0, p) = (params.init_rank.clamp(1, 64), &params.init);
    let floor = [
        params.horizontal_var_floor.sqrt(),
        params.horizontal_var_floor.sqrt(),
        params.noise_var_floor.sqrt(),
    ];
    let suspects = init_mask(y, mask, floor, p);
    // The cells a start is fitted to: those left by `keep`, re-judged against a first fit.
    let start_cells = |keep: &[bool]| {
        let first = start_from(y, keep, r0, params.seed, p);
        refine_mask(y, mask, &first, floor, p)
    };
    let mut start_mask = start_cells(&suspects.keep);
    let mut init = start_from(y, &start_mask, r0, params.seed, p);
    if let Some(blobs) = &suspects.blobs {
        // Without the blobs the coarse pass found too: taken if it fits the data clearly
        // better. Where the re-judged cells are the same, so is the start.
        let other_mask = start_cells(blobs);
        if other_mask != start_mask {
            let other = start_from(y, &other_mask, r0, params.seed, p);
            let better = second_fits_better(
                &start_residuals(y, mask, &init),
                &start_residuals(y, mask, &other),
                floor,
                p,
            );
            if better {
                (start_mask, init) = (other_mask, other);
            }
        }
    }
    (start_mask, init)
}

/// The observed data in the iteration's scaled units.
struct Observed {
    m: usize,
    i: usize,
    /// Observed entries per coordinate.
    n_obs: usize,
    /// The scaled coordinates, `M x I` each, 0 off the mask.
    y: [Mat<f64>; 3],
    /// The mask as 1 and 0.
    o: Mat<f64>,
    mask: Vec<bool>,
    /// The mask's rows (pings) and columns (bins) as index lists (`masksum.rs`).
    rows_m: SparseRows,
    rows_i: SparseRows,
}

impl Observed {
    fn new(mask: &[bool], y: [Mat<f64>; 3], n_obs: usize) -> Self {
        let (m, i) = (y[0].nrows(), y[0].ncols());
        Self {
            m,
            i,
            n_obs,
            o: Mat::from_fn(m, i, |mm, ii| if mask[mm * i + ii] { 1.0 } else { 0.0 }),
            mask: mask.to_vec(),
            rows_m: SparseRows::new(mask, m, i, false),
            rows_i: SparseRows::new(mask, i, m, true),
            y,
        }
    }
}

/// The variational posterior, one sub-state per part of the model (see the module docs).
struct Vb {
    obs: Observed,
    factors: Factors,
    outliers: Outliers,
    noise: Noise,
    ard: Ard,
    /// The detail field (`CleanParams::detail`).
    detail: Option<DetailLoop>,
}

/// How the iteration ended.
struct Progress {
    iterations: usize,
    stop: StopReason,
    /// RMS change of `⟨X⟩` at the last iteration, in noise sigmas.
    last_change: f64,
}

impl Vb {
    fn new(
        mask: &[bool],
        y: [Mat<f64>; 3],
        init: InitFactors,
        n_obs: usize,
        params: &CleanParams,
    ) -> Self {
        // The start's rank: `CleanParams::init_rank` within the kernels' cap.
        let r0 = init.a2.ncols();
        let obs = Observed::new(mask, y, n_obs);
        Self {
            factors: Factors::new(init.a1, init.a2, init.a3, r0),
            outliers: Outliers::new(&obs, params),
            noise: Noise::new(&obs, params),
            ard: Ard::new(r0),
            detail: params
                .detail
                .map(|prior| DetailLoop::new(&obs, prior, params.seed)),
            obs,
        }
    }

    /// The state the first iteration starts from: `⟨X⟩` of the start, the noise of its
    /// residual on the cells of `start_mask`, and (robust) the outliers' start. S starts at
    /// the residual of the suspects only, so the first factor update sees the data without
    /// its spikes (and the rest of S grows only where the data insist).
    fn begin(&mut self, start_mask: &[bool]) {
        self.factors.reconstruct(self.noise.tau);
        self.noise.init(&self.obs, &self.factors.x, start_mask);
        if self.outliers.robust {
            let noise = &self.noise;
            let (x, tau, tau_bin) = (&self.factors.x, &noise.tau, &noise.tau_bin);
            self.outliers.init(&self.obs, x, tau, tau_bin, start_mask);
            self.outlier_step();
        }
    }

    /// The iteration: each pass the stages in the module docs' order, until convergence, the
    /// iteration cap or the caller's deadline.
    fn iterate(
        &mut self,
        params: &CleanParams,
        keep_going: &mut dyn FnMut(usize) -> bool,
    ) -> Progress {
        let mut progress = Progress {
            iterations: 0,
            stop: StopReason::IterationCap,
            last_change: f64::INFINITY,
        };
        let min_iters = params.ard_warmup_iters + 5;
        for it in 0..params.max_iters {
            if !keep_going(it) {
                progress.stop = StopReason::Deadline;
                break;
            }
            let (detail_on, warm) = (
                it >= params.detail_start_iter,
                it >= params.ard_warmup_iters,
            );
            progress.last_change = self.factor_step();
            if detail_on {
                self.detail_step();
            }
            self.outlier_step();
            self.noise_step(detail_on);
            if warm {
                self.ard.update(&self.factors);
            }
            if self.outliers.spike() || it >= params.eb_start_iter {
                self.outlier_prior_step();
            }
            self.prune(params.prune_rel_energy, warm);
            progress.iterations = it + 1;
            if it + 1 >= min_iters && progress.last_change < params.tol_sigmas {
                progress.stop = StopReason::Converged;
                break;
            }
        }
        progress
    }

    /// Modes 1, 2 and 3, then `⟨X⟩`; returns the change of `⟨X⟩` (`Factors::reconstruct`).
    fn factor_step(&mut self) -> f64 {
        let inp = FactorInputs {
            obs: &self.obs,
            yt: &self.outliers.yt,
            tau_bin: &self.noise.tau_bin,
            lambda: &self.ard.lambda,
        };
        self.factors.update_mode1(inp);
        self.factors.update_mode2(inp);
        self.factors.update_mode3(inp);
        self.factors.reconstruct(self.noise.tau)
    }

    /// The outliers' pass (robust only), which also gathers the noise update's sums.
    fn outlier_step(&mut self) {
        if !self.outliers.robust {
            return;
        }
        self.outliers.update(OutlierInputs {
            obs: &self.obs,
            x: &self.factors.x,
            tau_bin: &self.noise.tau_bin,
            bin_sums: &mut self.noise.bin_sums,
        });
    }

    /// The noise precisions, with the detail field's share when it is on.
    fn noise_step(&mut self, detail_on: bool) {
        if !self.outliers.robust {
            self.noise.residual_sums(&self.obs, &self.factors.x);
        }
        self.factors.fill_psi3();
        let n_obs = self.obs.n_obs;
        self.noise
            .update(&self.factors.moments, self.factors.r, n_obs);
        if let Some(det) = self.detail.as_ref().filter(|_| detail_on) {
            self.noise.add_detail_trace(det.tr_o, n_obs);
        }
    }

    /// The outlier prior's hyper-parameters (robust only).
    fn outlier_prior_step(&mut self) {
        if self.outliers.robust {
            self.outliers.update_prior(self.obs.n_obs, &self.noise.tau);
        }
    }

    /// Removes the dead components (`rank::components_to_keep`) from the factors and ARD.
    fn prune(&mut self, rel: f64, below_noise: bool) {
        let (tau, n_obs) = (&self.noise.tau, self.obs.n_obs);
        let Some(keep) = rank::components_to_keep(&self.factors, tau, n_obs, rel, below_noise)
        else {
            return;
        };
        self.ard.keep_components(&keep);
        let tau_bin = &self.noise.tau_bin;
        self.factors.keep_components(&keep, &self.obs, tau_bin);
    }

    /// One step of the detail field, if there is one.
    fn detail_step(&mut self) {
        if let Some(det) = self.detail.as_mut() {
            let (x_z, s_z) = (&self.factors.x[2], &self.outliers.s_mean[2]);
            det.step(&mut self.obs, x_z, s_z, self.noise.tau[2]);
        }
    }

    /// Ends the detail field, if there is one: `⟨X_z⟩` gains `d̄` and `y_z` is the data again.
    /// Returns `Var d` per cell, row-major, scaled.
    fn end_detail(&mut self) -> Option<Vec<f64>> {
        let det = self.detail.take()?;
        Some(det.finish(&mut self.obs, &mut self.factors.x[2]))
    }

    /// Undoes the scaling and assembles the result.
    fn finish(
        mut self,
        scales: &[Scale; 3],
        outlier_sigmas: f64,
        progress: Progress,
    ) -> Factorization {
        let n_cells = self.obs.m * self.obs.i;
        let ex2 = self.factors.second_moment_z();
        let mut column: Vec<f64> = Vec::with_capacity(self.obs.m);
        let bin_sds: [Vec<f64>; 3] = std::array::from_fn(|c| {
            let x_c = &self.factors.x[c];
            self.noise.verdict_sd(c, &self.obs, x_c, &mut column)
        });
        let mut out = Unscaled {
            x: vec![0.0; 3 * n_cells],
            s: vec![0.0; 3 * n_cells],
            outlier: vec![false; 3 * n_cells],
            var_x_z: vec![0.0; n_cells],
        };
        for c in 0..3 {
            self.unscale(c, scales[c], &bin_sds[c], outlier_sigmas, &ex2, &mut out);
        }
        let noise_var: [f64; 3] =
            std::array::from_fn(|c| scales[c].scale * scales[c].scale / self.noise.tau[c]);
        let s2 = scales[2].scale * scales[2].scale;
        Factorization {
            x: out.x,
            var_x_z: out.var_x_z,
            s: out.s,
            outlier: out.outlier,
            noise_var: noise_var.map(sanitize),
            noise_var_z_bin: self.noise.tau_bin[2]
                .iter()
                .map(|t| sanitize(s2 / t))
                .collect(),
            rank: self.factors.r,
            iterations: progress.iterations,
            stop: progress.stop,
            last_change: if progress.last_change.is_finite() {
                progress.last_change
            } else {
                0.0
            },
            local: Default::default(),
            holes: Default::default(),
            features: Default::default(),
            local_outlier: Vec::new(),
            noise_scale_z: Vec::new(),
            detail_fit: None,
            posterior: self.posterior(scales, bin_sds),
        }
    }

    /// Coordinate `c` of the result in the input's units: `⟨X⟩`, and on the mask `⟨S⟩` and the
    /// outlier flags (`|⟨S⟩|` over `outlier_sigmas` of the bin's `bin_sd`); for z also the
    /// predictive variance from `ex2` (`Factors::second_moment_z`).
    fn unscale(
        &self,
        c: usize,
        sc: Scale,
        bin_sd: &[f64],
        outlier_sigmas: f64,
        ex2: &Mat<f64>,
        out: &mut Unscaled,
    ) {
        let (m, i) = (self.obs.m, self.obs.i);
        let n_cells = m * i;
        for mm in 0..m {
            for ii in 0..i {
                let k = mm * i + ii;
                let xv = self.factors.x[c][(mm, ii)];
                out.x[c * n_cells + k] = sanitize(xv * sc.scale + sc.centre);
                if self.obs.mask[k] {
                    let sv = self.outliers.s_mean[c][(mm, ii)];
                    out.s[c * n_cells + k] = sanitize(sv * sc.scale);
                    out.outlier[c * n_cells + k] = sv.abs() > outlier_sigmas * bin_sd[ii];
                }
                if c == 2 {
                    let var = (ex2[(mm, ii)] - xv * xv).max(0.0);
                    out.var_x_z[k] = sanitize(var * sc.scale * sc.scale);
                }
            }
        }
    }

    /// The posterior of the across-track and coordinate factors, the noise and the outlier
    /// prior, in the scaled units of the iteration, for the streaming solve of later pings
    /// (`crate::stream`). Read only: the block's result does not depend on it.
    fn posterior(&self, scales: &[Scale; 3], bin_sd: [Vec<f64>; 3]) -> BlockPosterior {
        let f = &self.factors;
        let r = f.r;
        let rows = |a: &Mat<f64>, n: usize| -> Vec<f64> {
            (0..n)
                .flat_map(|row| (0..r).map(move |k| a[(row, k)]))
                .collect()
        };
        let (pi, gamma_s) = self.outliers.slab();
        BlockPosterior {
            rank: r,
            n_bins: self.obs.i,
            a2: rows(&f.a2, self.obs.i),
            s2: f.s2[..self.obs.i * r * r].to_vec(),
            a3: rows(&f.a3, 3),
            s3: f.s3[..3 * r * r].to_vec(),
            a1_last: (0..r).map(|k| f.a1[(self.obs.m - 1, k)]).collect(),
            lambda: self.ard.lambda[..r].to_vec(),
            tau_bin: self.noise.tau_bin.clone(),
            bin_sd,
            robust: self.outliers.robust,
            spike: self.outliers.spike(),
            pi,
            gamma_s,
            centre: scales.map(|s| s.centre),
            scale: scales.map(|s| s.scale),
            origin: [0.0; 3],
            last_origin: [0.0; 3],
            noise_var_z_bin: Vec::new(),
        }
    }
}

/// The result's arrays in the input's units (see `Factorization`).
struct Unscaled {
    x: Vec<f64>,
    s: Vec<f64>,
    outlier: Vec<bool>,
    var_x_z: Vec<f64>,
}

/// The local scale of z inside the iteration (`detail.rs`): `q(d)` and its precisions, and the
/// observed z as it was (scaled, row-major); while it runs, `y_z` holds `y_z − d̄`, so the
/// factor, outlier and noise updates all fit the data less the detail.
struct DetailLoop {
    state: DetailState,
    y_z: Vec<f64>,
    target: Vec<f64>,
    /// `Σ_Ω Var d` from the last step, for the noise update.
    tr_o: f64,
}

impl DetailLoop {
    fn new(obs: &Observed, prior: DetailPrior, seed: u64) -> Self {
        let (m, i) = (obs.m, obs.i);
        let y_z = (0..m * i).map(|k| obs.y[2][(k / i, k % i)]).collect();
        Self {
            state: DetailState::new(m, i, &obs.mask, prior, seed),
            y_z,
            target: vec![0.0; m * i],
            tr_o: 0.0,
        }
    }

    /// One step: `q(d)` and `κ` against `y_z − ⟨x_z⟩ − ⟨s_z⟩` at the noise precision `tau_z`,
    /// then `y_z` becomes the data less the new `d̄` (on the mask; off it `y` stays 0).
    fn step(&mut self, obs: &mut Observed, x_z: &Mat<f64>, s_z: &Mat<f64>, tau_z: f64) {
        let i = obs.i;
        for (k, t) in self.target.iter_mut().enumerate() {
            let (mm, ii) = (k / i, k % i);
            *t = self.y_z[k] - x_z[(mm, ii)] - s_z[(mm, ii)];
        }
        self.tr_o = self.state.update(&self.target, tau_z);
        let d = self.state.mean();
        for k in (0..d.len()).filter(|&k| obs.mask[k]) {
            obs.y[2][(k / i, k % i)] = self.y_z[k] - d[k];
        }
    }

    /// Ends the detail: `x_z` gains `d̄` and `y_z` is the data again, so the verdicts are judged
    /// against low rank plus detail. Returns `Var d` per cell, row-major, scaled.
    fn finish(mut self, obs: &mut Observed, x_z: &mut Mat<f64>) -> Vec<f64> {
        let i = obs.i;
        let d = self.state.mean();
        for (k, &dv) in d.iter().enumerate() {
            let (mm, ii) = (k / i, k % i);
            x_z[(mm, ii)] += dv;
            if obs.mask[k] {
                obs.y[2][(mm, ii)] = self.y_z[k];
            }
        }
        self.state.variance()
    }
}

/// Maps a non-finite value (only possible after an overflow on absurd input) to 0.
fn sanitize(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clean::InitParams;

    /// The start runs with the caller's `CleanParams::init`: with the default bars the spikes
    /// of a planted scene are left out of the start's cells, with an infinite bar none is.
    #[test]
    fn the_start_follows_the_callers_init_params() {
        let (m, i) = (60, 40);
        let mask = vec![true; m * i];
        let spikes = [(10, 5), (31, 20), (47, 33)];
        let y: [Mat<f64>; 3] = [
            Mat::from_fn(m, i, |_, ii| ii as f64 / 20.0 - 1.0),
            Mat::from_fn(m, i, |mm, _| mm as f64 / 30.0 - 1.0),
            Mat::from_fn(m, i, |mm, ii| {
                let z = 0.3 * (mm as f64 / 9.0).sin() + 0.2 * (ii as f64 / 7.0).cos();
                let texture = 1e-3 * ((mm * 7 + ii * 13) % 11) as f64;
                z + texture + if spikes.contains(&(mm, ii)) { 8.0 } else { 0.0 }
            }),
        ];
        let params = CleanParams::default();
        let (start_mask, _) = start(&y, &mask, &params);
        for &(mm, ii) in &spikes {
            assert!(!start_mask[mm * i + ii], "spike at ({mm}, {ii}) kept");
        }
        let lenient = CleanParams {
            init: InitParams {
                suspect_sigmas: f64::INFINITY,
                ..InitParams::default()
            },
            ..CleanParams::default()
        };
        let (start_mask, _) = start(&y, &mask, &lenient);
        assert!(start_mask.iter().all(|&k| k));
    }
}
