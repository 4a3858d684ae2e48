//! Robust variational-Bayesian CP factorisation of a masked `M x I x 3` tensor (paper sections
//! 3.3-3.4, with the product decisions of DESIGN.md section 4).
//!
//! `Y_Omega = X + S + E` on the observed entries: `X = [[A1, A2, A3]]` is the low-rank seafloor
//! with an automatic (ARD) rank, `S` sparse outliers under a spike-and-slab prior (each entry
//! is exactly zero or drawn from one wide slab per coordinate; `CleanParams::outlier_prior`, or
//! one Gamma-distributed precision per entry as DESIGN.md section 4 writes it), `E` Gaussian
//! noise with one precision per coordinate and across-track bin (range noise grows across the
//! swath; `CleanParams::noise_per_bin`, or one per coordinate as DESIGN.md section 4 writes it).
//! The factorisation is pure: data in, value out; no IPC, threads, clocks or I/O (the caller
//! owns time through the `keep_going` callback).
//!
//! | symbol here | paper / DESIGN.md | meaning |
//! |---|---|---|
//! | `a1`, `a2`, `a3` | A¹ (M×R), A² (I×R), A³ (3×R) | posterior means of the factor rows |
//! | `s1`, `s2`, `s3` | Σ_m, Σ_i, Σ_c | posterior covariance (R×R) of each factor row |
//! | `psi1`, `psi2` | Ψ = μμᵀ + Σ | second moments, packed upper triangle, one row per factor row |
//! | `g1`, `g2` | Σ_m O_{mi} Ψ¹_m, Σ_i O_{mi} Ψ²_i | mask-weighted sums of second moments (one GEMM each) |
//! | `lambda` | λ_r, Λ = diag(λ) | ARD precision of component r, shared by the three modes |
//! | `tau`, `tau_bin` | τ_c, τ_ci | noise precision of coordinate c (pooled); of c in bin i |
//! | `s_mean` | ⟨S⟩ | sparse outlier means |
//! | `pi`, `gamma_s` | π_c, γ_c | spike and slab: outlier probability and slab precision of c |
//! | `gamma` | γ_j | Gamma prior: per-entry outlier precisions |
//! | `a_gamma`, `b_gamma` | a_γ, b_γ | Gamma prior: hyper-prior of γ, set by empirical Bayes |
//!
//! The mask is separable (it depends on (m, i) only), so every sum over observed entries of a
//! second-moment product is a matrix product of the mask with packed second moments: one
//! iteration costs a few `M I R^2` GEMM flops, never the `M I 3 R^2` Khatri-Rao product of the
//! reference code.
//!
//! The stages of [`factorize`], in order:
//!
//! | stage | module | params | off with |
//! |---|---|---|---|
//! | factorise (init, VB iteration) | `vb`, `init`, `detail` | [`CleanParams`] (its own fields) | never (`robust: false` drops the sparse term) |
//! | local detail | `local` | [`CleanParams::local_detail`] | `local_detail: false` |
//! | verdicts against the detail | `local` | [`CleanParams::local_verdicts`] | `local_verdicts: false`, `local_detail: false` or `robust: false` |
//! | features | `features` | [`FeatureParams`] | `features.enabled: false`, `fill_holes: false` or `robust: false` |
//! | hole fill | `fill` | [`CleanParams::fill_holes`] | `fill_holes: false` |
//!
//! The features stage runs inside the hole fill's step (a feature is flagged only where the
//! surface is also filled under it), so it needs the fill. The start's windows and bars are
//! [`InitParams`] (`CleanParams::init`).
#![allow(non_snake_case)]

pub use detail::DetailPrior;
pub use features::{FeatureCandidate, FeatureParams, Features};
pub use fill::{CalibrationParams, HoleFill, TextureParams};
pub use init::InitParams;
pub use local::LocalDetail;

mod detail;
mod features;
pub(crate) mod fill;
mod init;
mod lanes;
mod local;
mod masksum;
mod scale;
pub(crate) mod small;
mod vb;

/// A masked `M x I x 3` tensor, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct Tensor<'a> {
    /// Mode-1 size (pings).
    pub m: usize,
    /// Mode-2 size (across-track bins).
    pub i: usize,
    /// `3 * m * i` values, layout `[coordinate][ping][bin]`; ignored where the mask is false.
    pub values: &'a [f64],
    /// `m * i` observation mask, row-major by (ping, bin).
    pub mask: &'a [bool],
}

/// Knobs of the factorisation. The defaults need no tuning (DESIGN.md section 4).
#[derive(Debug, Clone, PartialEq)]
pub struct CleanParams {
    /// Initial CP rank R0; ARD prunes it. 16 rather than DESIGN.md's 32: with the spike-and-slab
    /// prior a larger start is slower and less accurate on most scenes (the surplus components
    /// die slowly, some as degenerate pairs), and better only at rough-terrain completion, where
    /// the extra components follow the detail; compare with `swathclean-eval --init-rank 32`.
    /// DESIGN.md's "R0 = 32 is the most stable" holds for the Gamma outlier prior.
    pub init_rank: usize,
    /// Iteration cap.
    pub max_iters: usize,
    /// Stop when the RMS change of `⟨X⟩` in one iteration falls below this many noise standard
    /// deviations, in every coordinate: the fit then moves by a small fraction of what the
    /// data can resolve.
    pub tol_sigmas: f64,
    /// Iterations during which the ARD precisions are held at their initial value.
    pub ard_warmup_iters: usize,
    /// First iteration of the empirical-Bayes update of the outlier hyper-prior (Gamma prior
    /// only: the spike and slab updates its two numbers from the first iteration).
    pub eb_start_iter: usize,
    /// Components whose energy falls below this fraction of the largest are pruned.
    pub prune_rel_energy: f64,
    /// Floor of the z noise variance, as a fraction of z's robust scale squared.
    pub noise_var_floor: f64,
    /// Floor of the x and y noise variances, as a fraction of their robust scale squared.
    /// Horizontal positions are often exact on the grid (beam geometry without noise); with
    /// nothing to bound their precision they dominate the likelihood and the iteration keeps
    /// degenerate, mutually cancelling components instead of pruning them. With 1e-3 the
    /// reference scene's test (`block::tests::reference_scene_meets_the_bar`) finds rank 12;
    /// with the z floor of 1e-5 for x and y too it stayed at 23.
    pub horizontal_var_floor: f64,
    /// A sounding is an outlier when `|<S>|` exceeds this many noise standard deviations.
    pub outlier_sigmas: f64,
    /// Model sparse outliers (`false` gives the non-robust BCPF baseline).
    pub robust: bool,
    /// Seed of the small random padding of the initial factors (and of the detail fit's
    /// trace probes).
    pub seed: u64,
    /// One noise precision per coordinate and across-track bin (`true`, the default) instead
    /// of one per coordinate (DESIGN.md section 4 as written): sonar range noise grows across
    /// the swath, and with one precision the sparse term absorbs the outer beams' noise while
    /// the inner beams are smoothed too little. Each bin's precision has a Gamma prior centred
    /// on the pooled one, so a bin with few soundings keeps the pooled value. Where the noise
    /// is the same across the swath it gains nothing and costs a little; the evaluation's row
    /// `ours-pooled-noise` is `false`.
    pub noise_per_bin: bool,
    /// The prior of the sparse outliers `S` (see `OutlierPrior`).
    pub outlier_prior: OutlierPrior,
    /// The local scale of z (issue 8): a detail field with a Gaussian Markov random field prior of
    /// this family, fitted inside the low-rank iteration (`detail.rs`); `None`: low rank only. Off
    /// by default: it helps rough terrain with small holes but trusts itself too much in large
    /// ones, at several times the time per block (the evaluation's row `ours-detail`).
    pub detail: Option<DetailPrior>,
    /// First iteration of the detail field (with `detail`). Started at once, the field
    /// follows fish schools and objects before the sparse term has taken them (they are
    /// smooth, coherent blobs); a start a few iterations in leaves them to the sparse term
    /// (`tests::eval`'s test `detail_field_leaves_the_schools_to_the_sparse_term`).
    pub detail_start_iter: usize,
    /// Weigh the low rank's z of each cell without a sounding against the posterior of a
    /// first-order Gaussian Markov random field conditioned on the cleaned surface around it
    /// (`fill.rs`), instead of the low rank's extrapolation alone; `x` and `y` stay the low
    /// rank's. The low rank alone carries detail from the rest of the block into each hole
    /// (streaks along a narrow hole); the evaluation's row `ours-low-rank-fill` is `false`.
    pub fill_holes: bool,
    /// Add to z the detail the low rank leaves in the residual, by a Wiener smoother whose
    /// prior (noise and detail variances, the detail's neighbour differences) is read off
    /// the residual's variogram (`local.rs`), before the hole fill. A residual that is white
    /// (terrain the low rank represents) gives no detail, so smooth terrain is left as it
    /// was; the evaluation's row `ours-no-local` is `false`.
    pub local_detail: bool,
    /// With the local detail: judge each observed z again by its leave-one-out residual to
    /// the detail (`local.rs`), divided by the scatter of the residuals around it, an
    /// outlier where the wider component of a contaminated normal that EM fits to all of
    /// them is the more probable; left out of the detail's fit and replaced by the surface
    /// (`Factorization::outlier`). A spike that stays inside the low rank's noise band on
    /// rough terrain (where that band is the terrain's detail) stands out against its
    /// neighbours. The block counts such a verdict only beyond `outlier_sigmas` of the cell's
    /// predictive sigma (`Factorization::local_outlier`); one it does not count is kept, its
    /// cell the surface filled there. Off with `robust: false`; the evaluation's row
    /// `ours-no-local-verdicts` is `false`.
    pub local_verdicts: bool,
    /// The features stage: find the compact objects standing on the seafloor (rocks, wrecks,
    /// debris) that the low rank and the local detail follow, by the top-hat of the surface at a
    /// disc of `FeatureParams::radius_m` (`features`); their soundings are taken out of the
    /// surface (the hole fill fills under them) and flagged as a feature's, and each is reported
    /// (`Factorization::features`). Values must be in metres. Off with `enabled: false`; found
    /// in the hole fill's step, so off with `fill_holes: false` and with `robust: false` too.
    pub features: FeatureParams,
    /// Raise each bin's z noise variance to what puts 95 % of its known soundings inside the
    /// 95 % interval of their prediction by the hole fill from their neighbours
    /// (`fill::calibrate_noise`), so that `sigma_z` holds a held-out sounding as often as it
    /// says. In the hole fill's step, so off with `fill_holes: false`.
    pub calibrate_noise: bool,
    /// The share and the pool of soundings of that calibration.
    pub calibration: CalibrationParams,
    /// The soundings' texture across track carried into the holes after the fill
    /// (`fill::carry_texture`).
    pub texture: TextureParams,
    /// The start of the factorisation (`init.rs`): the suspect passes' windows (cells) and
    /// bars, the choice between the two starts and the random padding.
    pub init: InitParams,
}

impl Default for CleanParams {
    fn default() -> Self {
        Self {
            init_rank: 16,
            max_iters: 200,
            tol_sigmas: 2e-3,
            ard_warmup_iters: 20,
            eb_start_iter: 5,
            prune_rel_energy: 1e-6,
            noise_var_floor: 1e-5,
            horizontal_var_floor: 1e-3,
            outlier_sigmas: 3.0,
            robust: true,
            seed: 0x5eed,
            noise_per_bin: true,
            outlier_prior: OutlierPrior::SpikeSlab,
            detail: None,
            detail_start_iter: 10,
            fill_holes: true,
            local_detail: true,
            local_verdicts: true,
            features: FeatureParams::default(),
            calibrate_noise: true,
            calibration: CalibrationParams::default(),
            texture: TextureParams::default(),
            init: InitParams::default(),
        }
    }
}

/// The prior of each sparse outlier entry `S_j ~ N(0, γ_j⁻¹)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutlierPrior {
    /// `γ_j ~ Ga(a_γ, b_γ)` per entry with empirical Bayes on `(a_γ, b_γ)` (DESIGN.md
    /// section 4 as written; the evaluation's row `ours-gamma-prior`). The Student-t marginal
    /// it gives S takes the scale of the noise: S absorbs part of the Gaussian noise on every
    /// entry, the noise estimate falls short and the fit keeps part of the noise (the property
    /// test `spike_and_slab_keeps_the_noise_estimate_honest` prints both priors' estimates).
    Gamma,
    /// Spike and slab: `S_j = 0` (the spike) with probability `1 − π_c`, else
    /// `S_j ~ N(0, γ_c⁻¹)` (one slab precision per coordinate c); VB learns `π_c` (at most
    /// 1/2: outliers are the minority) and `γ_c`, and keeps the posterior probability `ρ_j`
    /// that entry j is in the slab. An inlier's residual is far likelier under the noise alone
    /// than under noise plus a wide slab, so its `ρ_j` and `⟨S_j⟩` are nil and the noise
    /// estimate is the noise. The default: the sparse term then takes the outliers, objects
    /// and fish without taking the noise.
    SpikeSlab,
}

/// Why the iteration stopped. Not converging is a result, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The change of the fit fell below `tol_sigmas`.
    Converged,
    /// `max_iters` was reached.
    IterationCap,
    /// The caller's `keep_going` said stop (a deadline).
    Deadline,
    /// Nothing to fit: no observed entry.
    NoData,
}

impl StopReason {
    /// The wire code (`shared::wire::stop_reason`); `NoData` counts as converged.
    pub fn code(self) -> u32 {
        match self {
            Self::Converged | Self::NoData => 0,
            Self::IterationCap => 1,
            Self::Deadline => 2,
        }
    }

    /// The lowercase name used in summaries.
    pub fn name(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::IterationCap => "iteration_cap",
            Self::Deadline => "deadline",
            Self::NoData => "no_data",
        }
    }
}

/// The result of a factorisation, in the input's units.
#[derive(Debug, Clone, PartialEq)]
pub struct Factorization {
    /// `<X>`, `3 * m * i`, layout as the input: the cleaned (and completed) tensor.
    pub x: Vec<f64>,
    /// Posterior variance of `X` for coordinate z (index 2), `m * i`.
    pub var_x_z: Vec<f64>,
    /// `<S>`, `3 * m * i`: the outlier part of each observed entry (0 off the mask).
    pub s: Vec<f64>,
    /// Whether each observed entry is an outlier, `3 * m * i`: its `|<S>|` exceeds
    /// `outlier_sigmas` noise sigmas, or (z) it was found against the local detail
    /// (`CleanParams::local_verdicts`; its `<S>` is then what it stands off the surface).
    pub outlier: Vec<bool>,
    /// Noise variance `1 / tau_c` per coordinate.
    pub noise_var: [f64; 3],
    /// Noise variance of z per across-track bin, `i`: where the local detail was fitted
    /// (`CleanParams::local_detail`, `local.share > 0`) the noise about the low rank plus the
    /// detail that the variogram measured; otherwise the low rank's. Without
    /// `CleanParams::noise_per_bin` every bin holds the same value (pooled). On rough terrain the
    /// low rank's holds the detail too and would make `sigma_z` too wide
    /// (`tests::eval`'s `rough_terrain_sigma_is_neither_too_wide_nor_too_narrow`).
    pub noise_var_z_bin: Vec<f64>,
    /// Final rank.
    pub rank: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Why it stopped.
    pub stop: StopReason,
    /// RMS change of `<X>` at the last iteration, in noise standard deviations (the worst
    /// coordinate).
    pub last_change: f64,
    /// What the local detail did (`CleanParams::local_detail`; all zero without it).
    pub local: LocalDetail,
    /// What the hole fill did (`CleanParams::fill_holes`; all zero without it).
    pub holes: HoleFill,
    /// The feature candidates and their cells (`CleanParams::features`; none without it).
    /// A feature cell's z is an outlier (`outlier`), its `<S>` what its sounding stands off
    /// the surface filled under it.
    pub features: Features,
    /// Per cell (`m * i`), whether its z outlier was found against the local detail
    /// (`CleanParams::local_verdicts`; empty without that stage). The block counts such a
    /// verdict only where the sounding is also beyond `CleanParams::outlier_sigmas` of its
    /// cell's predictive sigma (`block::clean_block`).
    pub local_outlier: Vec<bool>,
    /// Per cell (`m * i`), the factor the holes' calibration put on its bin's noise variance
    /// in the cell's predictive variance (`calibrate_holes`, `fill::scale_holes`): on a cell
    /// without a sounding the factor its `var_x_z` took too, 1 elsewhere; empty before the
    /// calibration or where it did not run (every factor 1).
    pub noise_scale_z: Vec<f64>,
    /// The local detail's fit, kept so that the holes' calibration can predict its pseudo
    /// holes from a detail fitted without their soundings (`None` where no detail was fitted,
    /// and after `calibrate_holes`, which drops it).
    pub(crate) detail_fit: Option<local::DetailFit>,
    /// The posterior of the factors, noise and outlier prior the iteration ended with, for
    /// the streaming solve of the pings after the block (`crate::stream`); empty for no data.
    pub posterior: crate::stream::BlockPosterior,
}

/// Factorises `tensor` (see the module docs), then adds the local detail, judges against it,
/// finds the feature candidates and fills the holes and under the features
/// (`CleanParams::local_detail`, `CleanParams::local_verdicts`, `CleanParams::features`,
/// `CleanParams::fill_holes`). `keep_going(iteration)` is asked before every iteration, and
/// once more (with the number of iterations run) before each of those steps; returning
/// `false` stops with `StopReason::Deadline`, and the fit is returned as it is, without the
/// steps not yet taken. A fit that ends at its iteration cap on a poor start makes the local
/// detail's solves long, so the deadline must hold after the iteration too.
///
/// Never panics for a consistent tensor of any shape and never returns a non-finite value for
/// finite input; an inconsistent tensor (wrong lengths) is a caller bug and panics.
#[track_caller]
pub fn factorize(
    tensor: &Tensor<'_>,
    params: &CleanParams,
    keep_going: &mut dyn FnMut(usize) -> bool,
) -> Factorization {
    let (m, i) = (tensor.m, tensor.i);
    assert!(
        tensor.values.len() == 3 * m * i,
        "values must have 3 * m * i entries"
    );
    assert!(tensor.mask.len() == m * i, "mask must have m * i entries");
    let mut f = vb::run(tensor, params, keep_going);
    // The steps after the iteration are taken only while the caller has time.
    let mut in_time = |f: &mut Factorization| {
        if !matches!(f.stop, StopReason::Converged | StopReason::IterationCap) {
            return false;
        }
        let go_on = keep_going(f.iterations);
        if !go_on {
            f.stop = StopReason::Deadline;
        }
        go_on
    };
    if params.local_detail && in_time(&mut f) {
        add_local_detail(tensor, params, &mut f);
    }
    if params.fill_holes && in_time(&mut f) {
        let n = m * i;
        let (x, rest) = tensor.values.split_at(n);
        let y = &rest[..n];
        // One measure of the cells' spacing for the features and the fill's weights.
        let h = fill::cell_spacing(x, y, tensor.mask, m, i);
        // The feature candidates are found here, in the fill's step, so that a feature is
        // flagged only where the surface is also filled under it.
        if params.features.enabled && params.robust {
            find_features(tensor, &params.features, h, &mut f);
        }
        fill_surface(tensor, h, params, &mut f);
    }
    f
}

/// Scales the holes' predictive variance, the fill's and the noise's, on pseudo holes
/// (`fill::calibrate_fill`, `CalibrationParams::pseudo_holes`; the noise's factor per cell in
/// `Factorization::noise_scale_z`): `accepted` are the soundings the verdicts accept, per
/// cell. Does nothing where the fill did not run or filled nothing; returns the factor per bin.
pub fn calibrate_holes(
    tensor: &Tensor<'_>,
    f: &mut Factorization,
    accepted: &[bool],
    params: &CleanParams,
) -> Option<Vec<f64>> {
    let (m, i) = (tensor.m, tensor.i);
    let n = m * i;
    // A block is calibrated once (`noise_scale_z` is set only here).
    if !params.calibration.pseudo_holes
        || f.holes.cells == 0
        || accepted.len() != n
        || !f.noise_scale_z.is_empty()
    {
        return None;
    }
    let known = fill_known(tensor, f);
    let grid = fill::Grid {
        m,
        i,
        w: f.holes.weights,
    };
    let texture = fill::Texture {
        rho: f.holes.texture_correlation,
    };
    let inside = fill::inside_swath(tensor.mask, (m, i));
    let not_copied = fill::not_copied(&known, &inside);
    let pseudo = fill::pseudo_holes(&not_copied, accepted, (m, i));
    // The surface the pseudo holes are predicted from: the detail refitted without their
    // soundings, as a real hole's detail never saw its own. The fit is needed only here, so
    // it is taken.
    let mut z = f.x[2 * n..].to_vec();
    if let Some(fit) = f.detail_fit.take()
        && pseudo.contains(&true)
    {
        for (k, dz) in fit.change_without(&pseudo, (m, i)).into_iter().enumerate() {
            if tensor.mask[k] {
                z[k] += dz;
            }
        }
    }
    let factor = fill::calibrate_fill(
        &z,
        &tensor.values[2 * n..],
        &f.var_x_z,
        &known,
        &pseudo,
        grid,
        &f.noise_var_z_bin,
        texture,
        &params.calibration,
    )?;
    f.noise_scale_z = fill::scale_holes(&mut f.var_x_z, &factor, &known, tensor.mask, &inside);
    Some(factor)
}

/// The hole fill's known cells: sounded, not a z outlier and not under a feature (a
/// feature's cells are holes to fill under it, from the seafloor around it alone).
fn fill_known(tensor: &Tensor<'_>, f: &Factorization) -> Vec<bool> {
    let n = tensor.m * tensor.i;
    (0..n)
        .map(|k| tensor.mask[k] && !f.outlier[2 * n + k] && f.features.under.get(k) != Some(&true))
        .collect()
}

/// The local detail stage of [`factorize`]: adds to z the detail the low rank leaves in the
/// residual, judges each z against it (`CleanParams::local_verdicts`) and takes the noise the
/// variogram measured (`local.rs`).
fn add_local_detail(tensor: &Tensor<'_>, params: &CleanParams, f: &mut Factorization) {
    let (m, i) = (tensor.m, tensor.i);
    let n = m * i;
    let (y, x, s) = (&tensor.values[2 * n..], &f.x[2 * n..], &f.s[2 * n..]);
    let r: Vec<f64> = (0..n)
        .map(|k| {
            if tensor.mask[k] {
                y[k] - x[k] - s[k]
            } else {
                0.0
            }
        })
        .collect();
    let used: Vec<bool> = (0..n)
        .map(|k| tensor.mask[k] && !(0..3).any(|c| f.outlier[c * n + k]))
        .collect();
    let out = local::add_detail(
        &mut f.x[2 * n..],
        &mut f.var_x_z,
        &r,
        &used,
        tensor.mask,
        (m, i),
        // The non-robust model rejects nothing, here either.
        params.local_verdicts && params.robust,
    );
    f.local = out.report;
    f.detail_fit = out.fit;
    let rejected = out.rejected;
    f.local_outlier.clone_from(&rejected);
    // A sounding scatters about the low rank plus the detail by the noise the variogram
    // measured, not by the low rank's residual variance (which holds the detail too).
    if let Some(v) = out.noise_var_bin {
        f.noise_var_z_bin = if params.noise_per_bin {
            v
        } else {
            vec![out.noise_var; i]
        };
    }
    // A z outlier found against the detail: ⟨S⟩ is what the sounding stands off the
    // surface (low rank plus detail) it is replaced by.
    for k in (0..n).filter(|&k| rejected[k]) {
        f.outlier[2 * n + k] = true;
        f.s[2 * n + k] = tensor.values[2 * n + k] - f.x[2 * n + k];
    }
}

/// The features stage of [`factorize`] (`features`), at the cell spacing `h`: the candidates
/// on the surface, then the objects the sparse term took whole; their soundings, and the fish
/// of a school the fit followed, become z outliers.
fn find_features(tensor: &Tensor<'_>, params: &FeatureParams, h: [f64; 2], f: &mut Factorization) {
    let (m, i) = (tensor.m, tensor.i);
    let n = m * i;
    let y_z = &tensor.values[2 * n..];
    let judged: Vec<bool> = (0..n)
        .map(|k| (0..3).any(|c| f.outlier[c * n + k]))
        .collect();
    f.features = features::find(&f.x[2 * n..], y_z, h, tensor.mask, &judged, m, i, params);
    // The objects the sparse term took whole: soundings above the surface.
    let above: Vec<bool> = (0..n)
        .map(|k| {
            tensor.mask[k]
                && f.outlier[2 * n + k]
                && !f.outlier[k]
                && !f.outlier[n + k]
                && y_z[k] > f.x[2 * n + k]
        })
        .collect();
    features::add_rejected(
        &mut f.features,
        &f.x[2 * n..],
        y_z,
        h,
        tensor.mask,
        &above,
        m,
        i,
        params,
    );
    // A feature's soundings, and the fish of a school the fit followed
    // (`FeatureParams::see_through_share`), are no longer the seafloor's.
    for k in (0..n).filter(|&k| f.features.cells[k] || f.features.through[k]) {
        f.outlier[2 * n + k] = true;
    }
}

/// The hole fill stage of [`factorize`] (`fill.rs`), at the cell spacing `h`: fills the cells
/// without a sounding, those whose z is an outlier and those under a feature, then sets each
/// z outlier's ⟨S⟩ to what it stands off the filled surface.
fn fill_surface(tensor: &Tensor<'_>, h: [f64; 2], params: &CleanParams, f: &mut Factorization) {
    let (m, i) = (tensor.m, tensor.i);
    let n = m * i;
    let y_z = &tensor.values[2 * n..];
    let w = fill::spacing_weights(h);
    // A feature's cells are holes to fill under it, from the seafloor around it alone:
    // the low rank there follows the feature (an infinite variance drops it from the
    // product); a hole too large to solve keeps it.
    let feature: Vec<usize> = (0..n)
        .filter(|&k| f.features.under.get(k) == Some(&true))
        .collect();
    // A cell whose z is an outlier has the low rank's surface, which follows a dense
    // outlier where it took it (a fish school beside a hole): it is filled as a hole is,
    // the low rank weighed against the field of the clean cells around (`fill`), and it
    // is no known cell at the edge of another hole.
    let known = fill_known(tensor, f);
    let kept: Vec<f64> = feature
        .iter()
        .map(|&k| std::mem::replace(&mut f.var_x_z[k], f64::INFINITY))
        .collect();
    add_detail_variance(&mut f.var_x_z, tensor.mask, f.local.rms);
    f.holes = fill::fill(&mut f.x[2 * n..], &mut f.var_x_z, &known, m, i, w);
    f.holes.weights = w;
    // The residuals carried are the inliers' (`fill::Texture`): the non-robust model has
    // none it can tell from its outliers, and carries none.
    if params.texture.enabled && params.robust {
        let texture = fill::across_correlation(&f.x[2 * n..], y_z, &known, i, &params.texture);
        fill::carry_texture(&mut f.x[2 * n..], y_z, &known, (m, i), texture);
        f.holes.texture_correlation = texture.rho;
    }
    for (&k, v) in feature.iter().zip(kept) {
        if !f.var_x_z[k].is_finite() {
            f.var_x_z[k] = v;
        }
    }
    // ⟨S⟩ is what an outlier stands off the surface it is replaced by.
    for k in (0..n).filter(|&k| tensor.mask[k] && f.outlier[2 * n + k]) {
        f.s[2 * n + k] = y_z[k] - f.x[2 * n + k];
    }
    if params.calibrate_noise {
        fill::calibrate_noise(
            &f.x[2 * n..],
            y_z,
            &f.var_x_z,
            &known,
            fill::Grid { m, i, w },
            params.noise_per_bin,
            &params.calibration,
            &mut f.noise_var_z_bin,
        );
    }
}

/// Adds to the low rank's variance `var` of every cell without a sounding (not `observed`)
/// the variance of the local detail, whose RMS on the observed cells is `detail_rms`: the low
/// rank's estimate there misses the detail the low rank cannot represent (`add_local_detail`
/// gave the observed cells, outliers included, the detail and its variance), and weighed
/// against the field (`fill::fill`) its variance must hold it. An infinite variance (a
/// feature's cell, left out of the product) stays infinite.
fn add_detail_variance(var: &mut [f64], observed: &[bool], detail_rms: f64) {
    for (v, _) in var
        .iter_mut()
        .zip(observed)
        .filter(|(v, o)| !**o && v.is_finite())
    {
        *v += detail_rms * detail_rms;
    }
}

#[cfg(test)]
mod proptests;

#[cfg(test)]
mod tests {
    use super::add_detail_variance;

    /// The detail's variance is added to a cell without a sounding of finite variance, and
    /// nowhere else: an observed cell (an outlier's too) has the detail's own already.
    #[test]
    fn the_detail_variance_is_added_to_cells_without_a_sounding_only() {
        let mut var = vec![0.01, 0.02, f64::INFINITY, 0.04];
        let observed = [true, false, false, false];
        add_detail_variance(&mut var, &observed, 0.1);
        let want = [0.01, 0.03, f64::INFINITY, 0.05];
        for (v, w) in var.iter().zip(want) {
            assert!(
                (v - w).abs() < 1e-12 || (v.is_infinite() && w.is_infinite()),
                "{var:?}"
            );
        }
    }
}
