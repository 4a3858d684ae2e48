//! The dense baseline of the solver benchmark: the same variational-Bayes model as
//! `service::clean` (per-row covariances, one noise precision per coordinate, sparse S with
//! per-entry γ and empirical Bayes on its hyper-prior, ARD with a warm-up, pruning), computed
//! the way the reference BRTF code computes it: for every mode, the row-wise Khatri-Rao product
//! of the other modes' second moments over the full tensor (mode 1: the `(3 I) x R²` matrix,
//! mode 2: `(3 M) x R²`, mode 3: `(M I) x R²`) multiplied by the unfolded mask, and for the noise
//! the `(3 M I) x R²` product of all three modes' second moments (`O(:)' * khatrirao(EZZT) * 1`).
//! Full `R x R` second moments, no use of the separable mask or of symmetry.
//!
//! It exists only to be timed beside the real solver, so it is faithful in cost (flops of the
//! Khatri-Rao formulation, through the same faer GEMM), not tuned. One deviation, which can only
//! make the baseline faster: the two tensor-sized products (mode 3 and the noise) are formed in
//! chunks of pings and accumulated, so the run does not need the gigabytes the unchunked
//! reference would ([`DenseRun::unchunked_kr_bytes`] reports what that would be).
#![allow(
    clippy::needless_range_loop,
    reason = "numeric loops index several arrays by the same row, as the formulas do"
)]

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par, Side};
use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, StandardNormal};
use std::time::Instant;
use swathclean_core::clean::{CleanParams, Tensor};
use swathclean_core::stats::{MAD_TO_SIGMA, gamma_prior_update, upper_median_in_place};

/// Initial value of every Gamma hyper-parameter (as in the core).
const HYPER0: f64 = 1e-6;
/// Ceiling of an ARD precision (as in the core).
const LAMBDA_MAX: f64 = 1e12;
/// Scale of the random padding of the initial factors.
const PAD: f64 = 1e-2;
/// Target number of Khatri-Rao rows per chunk of the tensor-sized products.
const CHUNK_ROWS: usize = 4096;

/// Knobs of the dense baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseParams {
    /// The model's knobs, shared with the core.
    pub clean: CleanParams,
    /// Stop after this many iterations even if `clean.max_iters` is larger (for timing runs that
    /// are extrapolated per iteration).
    pub iteration_budget: usize,
}

/// What a dense run returns.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseRun {
    /// Cleaned z per cell, row-major (ping, bin), in the tensor's units.
    pub x_z: Vec<f64>,
    /// Final rank.
    pub rank: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Whether the relative change fell below the tolerance.
    pub converged: bool,
    /// Seconds spent on scaling and initialisation.
    pub init_seconds: f64,
    /// Seconds of each iteration.
    pub iter_seconds: Vec<f64>,
    /// Bytes of the largest Khatri-Rao product the unchunked reference would hold (the noise
    /// update's `3 M I x R0²`, f64).
    pub unchunked_kr_bytes: usize,
}

/// Robust centre and scale (median, `MAD_TO_SIGMA` * MAD) of the observed values.
fn robust_scale(mut v: Vec<f64>) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 1.0);
    }
    let centre = upper_median_in_place(&mut v);
    for x in v.iter_mut() {
        *x = (*x - centre).abs();
    }
    let mad = MAD_TO_SIGMA * upper_median_in_place(&mut v);
    (
        centre,
        if mad > 0.0 && mad.is_finite() {
            mad
        } else {
            1.0
        },
    )
}

/// In-place lower Cholesky of the row-major SPD `a` (`r x r`), with tiny-pivot repair.
fn cholesky(r: usize, a: &mut [f64]) {
    let scale = (0..r).map(|k| a[k * r + k].abs()).fold(1e-300, f64::max);
    for j in 0..r {
        let mut d = a[j * r + j];
        for k in 0..j {
            d -= a[j * r + k] * a[j * r + k];
        }
        let l = d.max(scale * 1e-13).sqrt();
        a[j * r + j] = l;
        for i in j + 1..r {
            let mut s = a[i * r + j];
            for k in 0..j {
                s -= a[i * r + k] * a[j * r + k];
            }
            a[i * r + j] = s / l;
        }
        for i in 0..j {
            a[i * r + j] = 0.0;
        }
    }
}

/// Solves `L Lᵀ x = b` in place.
fn chol_solve(r: usize, l: &[f64], b: &mut [f64]) {
    for i in 0..r {
        let s = b[i] - (0..i).map(|k| l[i * r + k] * b[k]).sum::<f64>();
        b[i] = s / l[i * r + i];
    }
    for i in (0..r).rev() {
        let s = b[i] - (i + 1..r).map(|k| l[k * r + i] * b[k]).sum::<f64>();
        b[i] = s / l[i * r + i];
    }
}

/// `(L Lᵀ)⁻¹` into `inv` by solving against the unit vectors (the reference's `inv`).
fn chol_inverse(r: usize, l: &[f64], inv: &mut [f64], col: &mut [f64]) {
    for j in 0..r {
        col[..r].fill(0.0);
        col[j] = 1.0;
        chol_solve(r, l, &mut col[..r]);
        for i in 0..r {
            inv[i * r + j] = col[i];
        }
    }
}

/// Solves `X G = B` row by row with a ridge-regularised Gram.
fn solve_rows(b: &Mat<f64>, g: &Mat<f64>) -> Mat<f64> {
    let r = g.nrows();
    let trace: f64 = (0..r).map(|k| g[(k, k)]).sum();
    let ridge = 1e-9 * trace / r.max(1) as f64 + 1e-300;
    let mut l: Vec<f64> = (0..r * r)
        .map(|k| g[(k / r, k % r)] + if k / r == k % r { ridge } else { 0.0 })
        .collect();
    cholesky(r, &mut l);
    let mut x = Mat::<f64>::zeros(b.nrows(), r);
    let mut row = vec![0.0; r];
    for n in 0..b.nrows() {
        for a in 0..r {
            row[a] = b[(n, a)];
        }
        chol_solve(r, &l, &mut row);
        for a in 0..r {
            x[(n, a)] = row[a];
        }
    }
    x
}

fn gemm(dst: &mut Mat<f64>, accum: Accum, lhs: faer::MatRef<'_, f64>, rhs: faer::MatRef<'_, f64>) {
    matmul(dst.as_mut(), accum, lhs, rhs, 1.0, Par::Seq);
}

fn hadamard_gram(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    let r = a.ncols();
    let mut ga = Mat::<f64>::zeros(r, r);
    let mut gb = Mat::<f64>::zeros(r, r);
    gemm(&mut ga, Accum::Replace, a.transpose(), a.as_ref());
    gemm(&mut gb, Accum::Replace, b.transpose(), b.as_ref());
    Mat::from_fn(r, r, |p, q| ga[(p, q)] * gb[(p, q)])
}

/// Start cells: the observed cells whose value in no coordinate stands out from its 5 x 5
/// neighbourhood median by more than 5 robust sigmas (floored at 1e-3 in scaled units), so that
/// gross outliers do not steer the initial factors. The core does the same before its start.
fn start_mask(y: &[Mat<f64>; 3], mask: &[bool]) -> Vec<bool> {
    const HALF: usize = 2;
    let (m_len, i_len) = (y[0].nrows(), y[0].ncols());
    let mut keep = mask.to_vec();
    let mut resid = vec![0.0; m_len * i_len];
    let mut window = Vec::with_capacity((2 * HALF + 1) * (2 * HALF + 1));
    for yc in y {
        let mut abs = Vec::with_capacity(m_len * i_len);
        for m in 0..m_len {
            for i in 0..i_len {
                let k = m * i_len + i;
                if !mask[k] {
                    continue;
                }
                window.clear();
                for mm in m.saturating_sub(HALF)..(m + HALF + 1).min(m_len) {
                    for ii in i.saturating_sub(HALF)..(i + HALF + 1).min(i_len) {
                        if mask[mm * i_len + ii] {
                            window.push(yc[(mm, ii)]);
                        }
                    }
                }
                let mid = window.len() / 2;
                let (_, med, _) = window.select_nth_unstable_by(mid, f64::total_cmp);
                resid[k] = yc[(m, i)] - *med;
                abs.push(resid[k].abs());
            }
        }
        let sigma = if abs.is_empty() {
            1.0
        } else {
            (MAD_TO_SIGMA * upper_median_in_place(&mut abs)).max(1e-3)
        };
        for k in 0..m_len * i_len {
            if mask[k] && resid[k].abs() > 5.0 * sigma {
                keep[k] = false;
            }
        }
    }
    if keep.iter().any(|&k| k) {
        keep
    } else {
        mask.to_vec()
    }
}

/// Initial factors: holes filled along each ping, `A2` and `A3` from the leading eigenvectors of
/// the unfoldings' Grams, small random padding, one ALS sweep, balanced columns (the core's
/// recipe, written out plainly).
fn initial_factors(
    y: &[Mat<f64>; 3],
    mask: &[bool],
    r: usize,
    seed: u64,
) -> (Mat<f64>, Mat<f64>, Mat<f64>) {
    let (m_len, i_len) = (y[0].nrows(), y[0].ncols());
    let mut rng = StdRng::seed_from_u64(seed);
    let mut normal = || Distribution::<f64>::sample(&StandardNormal, &mut rng);
    let f: [Mat<f64>; 3] = std::array::from_fn(|c| {
        let mut f = y[c].clone();
        for m in 0..m_len {
            let obs: Vec<usize> = (0..i_len).filter(|&i| mask[m * i_len + i]).collect();
            if obs.is_empty() {
                continue;
            }
            let mut next = 0;
            for i in 0..i_len {
                while next < obs.len() && obs[next] < i {
                    next += 1;
                }
                f[(m, i)] = if next < obs.len() && obs[next] == i {
                    y[c][(m, i)]
                } else if next == 0 {
                    y[c][(m, obs[0])]
                } else if next == obs.len() {
                    y[c][(m, obs[obs.len() - 1])]
                } else {
                    let (lo, hi) = (obs[next - 1], obs[next]);
                    let t = (i - lo) as f64 / (hi - lo) as f64;
                    (1.0 - t) * y[c][(m, lo)] + t * y[c][(m, hi)]
                };
            }
        }
        f
    });
    let mut g2 = Mat::<f64>::zeros(i_len, i_len);
    for fc in &f {
        gemm(&mut g2, Accum::Add, fc.transpose(), fc.as_ref());
    }
    let mut a2 = Mat::<f64>::from_fn(i_len, r, |_, _| 0.0);
    for v in 0..r {
        for i in 0..i_len {
            a2[(i, v)] = PAD * normal() / (i_len as f64).sqrt();
        }
    }
    if let Ok(evd) = g2.self_adjoint_eigen(Side::Lower) {
        for j in 0..r.min(i_len) {
            for i in 0..i_len {
                a2[(i, j)] = evd.U()[(i, i_len - 1 - j)];
            }
        }
    }
    let c3 = Mat::<f64>::from_fn(3, 3, |c, d| {
        (0..i_len)
            .map(|i| {
                let (x, z) = (f[c].col_as_slice(i), f[d].col_as_slice(i));
                x.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
            })
            .sum()
    });
    let mut a3 = Mat::<f64>::zeros(3, r);
    for v in 0..r {
        for c in 0..3 {
            a3[(c, v)] = PAD * normal();
        }
    }
    if let Ok(evd) = c3.self_adjoint_eigen(Side::Lower) {
        for j in 0..r.min(3) {
            for c in 0..3 {
                a3[(c, j)] = evd.U()[(c, 2 - j)];
            }
        }
    }
    // ALS sweep.
    let mut tmp_m = Mat::<f64>::zeros(m_len, r);
    let mut b1 = Mat::<f64>::zeros(m_len, r);
    for (c, fc) in f.iter().enumerate() {
        gemm(&mut tmp_m, Accum::Replace, fc.as_ref(), a2.as_ref());
        for j in 0..r {
            for m in 0..m_len {
                b1[(m, j)] += a3[(c, j)] * tmp_m[(m, j)];
            }
        }
    }
    let mut a1 = solve_rows(&b1, &hadamard_gram(&a3, &a2));
    let mut tmp_i = Mat::<f64>::zeros(i_len, r);
    let mut b2 = Mat::<f64>::zeros(i_len, r);
    for (c, fc) in f.iter().enumerate() {
        gemm(&mut tmp_i, Accum::Replace, fc.transpose(), a1.as_ref());
        for j in 0..r {
            for i in 0..i_len {
                b2[(i, j)] += a3[(c, j)] * tmp_i[(i, j)];
            }
        }
    }
    a2 = solve_rows(&b2, &hadamard_gram(&a3, &a1));
    let mut b3 = Mat::<f64>::zeros(3, r);
    for (c, fc) in f.iter().enumerate() {
        gemm(&mut tmp_m, Accum::Replace, fc.as_ref(), a2.as_ref());
        for j in 0..r {
            b3[(c, j)] = (0..m_len).map(|m| a1[(m, j)] * tmp_m[(m, j)]).sum();
        }
    }
    a3 = solve_rows(&b3, &hadamard_gram(&a2, &a1));
    for j in 0..r {
        let n = [
            a1.col(j).norm_l2(),
            a2.col(j).norm_l2(),
            a3.col(j).norm_l2(),
        ];
        if n.iter().any(|v| !(*v > 0.0 && v.is_finite())) {
            continue;
        }
        let g = (n[0] * n[1] * n[2]).cbrt();
        for (mat, nn) in [(&mut a1, n[0]), (&mut a2, n[1]), (&mut a3, n[2])] {
            for v in mat.col_as_slice_mut(j) {
                *v *= g / nn;
            }
        }
    }
    (a1, a2, a3)
}

/// Full `R²` second moments `Ψ = μμᵀ + Σ` of every row of `a` (row-major `a*R+b` columns).
fn second_moments(r: usize, a: &Mat<f64>, cov: &[f64]) -> Mat<f64> {
    let rows = a.nrows();
    let mut psi = Mat::<f64>::zeros(rows, r * r);
    for p in 0..r {
        for q in 0..r {
            let k = p * r + q;
            let (ap, aq) = (a.col_as_slice(p), a.col_as_slice(q));
            let dst = psi.col_as_slice_mut(k);
            for row in 0..rows {
                dst[row] = ap[row] * aq[row] + cov[row * r * r + k];
            }
        }
    }
    psi
}

/// Row-wise Khatri-Rao product of `a` (`na x K`) and `b` (`nb x K`): row `ia * nb + ib` is
/// `a[ia] ⊛ b[ib]` (`b` fastest), for the rows `ia` in `a_rows`.
fn khatri_rao(a: &Mat<f64>, a_rows: std::ops::Range<usize>, b: &Mat<f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(0, 0);
    khatri_rao_into(&mut out, a, a_rows, b);
    out
}

/// [`khatri_rao`] into a reused buffer (reshaped to fit; no zero-filling when the shape is
/// unchanged, as for all but the last chunk of a tensor-sized product).
fn khatri_rao_into(out: &mut Mat<f64>, a: &Mat<f64>, a_rows: std::ops::Range<usize>, b: &Mat<f64>) {
    let nb = b.nrows();
    out.resize_with(a_rows.len() * nb, a.ncols(), |_, _| 0.0);
    for k in 0..a.ncols() {
        let (ak, bk) = (a.col_as_slice(k), b.col_as_slice(k));
        let dst = out.col_as_slice_mut(k);
        for (block, ia) in a_rows.clone().enumerate() {
            let w = ak[ia];
            for (d, v) in dst[block * nb..(block + 1) * nb].iter_mut().zip(bk) {
                *d = w * v;
            }
        }
    }
}

/// The posterior and its data, in scaled units.
struct Dense {
    m: usize,
    i: usize,
    r: usize,
    y: [Mat<f64>; 3],
    o: Mat<f64>,
    a: [Mat<f64>; 3],
    cov: [Vec<f64>; 3],
    s_mean: [Mat<f64>; 3],
    gamma: [Mat<f64>; 3],
    var_s_sum: [f64; 3],
    x: [Mat<f64>; 3],
    lambda: Vec<f64>,
    tau: [f64; 3],
    tau_max: f64,
    a_gamma: f64,
    b_gamma: f64,
    n_obs: usize,
}

impl Dense {
    /// Solves every row of mode `n` from its precision blocks `enzzt` (`rows x R²`, already
    /// weighted by τ) and right-hand sides `f` (`rows x R`, already weighted).
    fn solve_mode(&mut self, n: usize, enzzt: &Mat<f64>, f: &Mat<f64>) {
        let r = self.r;
        let mut prec = vec![0.0; r * r];
        let mut col = vec![0.0; r];
        let mut rhs = vec![0.0; r];
        for row in 0..enzzt.nrows() {
            for k in 0..r * r {
                prec[k] = enzzt[(row, k)];
            }
            for a in 0..r {
                prec[a * r + a] += self.lambda[a];
                rhs[a] = f[(row, a)];
            }
            cholesky(r, &mut prec);
            chol_inverse(
                r,
                &prec,
                &mut self.cov[n][row * r * r..(row + 1) * r * r],
                &mut col,
            );
            chol_solve(r, &prec, &mut rhs);
            for a in 0..r {
                self.a[n][(row, a)] = rhs[a];
            }
        }
    }

    /// Modes 1 and 2: `ENZZT = unfold(O ⊛ τ, n) · khatrirao(Ψ³, Ψ^other)` over the `3 x other`
    /// rows, and `F = unfold(O ⊛ τ ⊛ (Y − S), n) · khatrirao(μ³, μ^other)`.
    fn update_mode12(&mut self, n: usize) {
        let (r, rr) = (self.r, self.r * self.r);
        let other = 1 - n;
        let psi_o = second_moments(r, &self.a[other], &self.cov[other]);
        let psi3 = second_moments(r, &self.a[2], &self.cov[2]);
        let kr = khatri_rao(&psi3, 0..3, &psi_o);
        let krmu = khatri_rao(&self.a[2], 0..3, &self.a[other]);
        // The mode-n unfoldings: rows are mode n, columns (coordinate, other mode).
        let (o, resid): (Mat<f64>, [Mat<f64>; 3]) = {
            let resid: [Mat<f64>; 3] = std::array::from_fn(|c| {
                Mat::from_fn(self.m, self.i, |mm, ii| {
                    self.o[(mm, ii)] * (self.y[c][(mm, ii)] - self.s_mean[c][(mm, ii)])
                })
            });
            if n == 0 {
                (self.o.clone(), resid)
            } else {
                (
                    self.o.transpose().to_owned(),
                    resid.map(|m| m.transpose().to_owned()),
                )
            }
        };
        let (len_n, len_o) = (o.nrows(), o.ncols());
        let mut w = Mat::<f64>::zeros(len_n, 3 * len_o);
        let mut yw = Mat::<f64>::zeros(len_n, 3 * len_o);
        for c in 0..3 {
            let t = self.tau[c];
            for b in 0..len_o {
                for (d, v) in w
                    .col_as_slice_mut(c * len_o + b)
                    .iter_mut()
                    .zip(o.col_as_slice(b))
                {
                    *d = t * v;
                }
                for (d, v) in yw
                    .col_as_slice_mut(c * len_o + b)
                    .iter_mut()
                    .zip(resid[c].col_as_slice(b))
                {
                    *d = t * v;
                }
            }
        }
        let mut enzzt = Mat::<f64>::zeros(len_n, rr);
        gemm(&mut enzzt, Accum::Replace, w.as_ref(), kr.as_ref());
        let mut f = Mat::<f64>::zeros(len_n, r);
        gemm(&mut f, Accum::Replace, yw.as_ref(), krmu.as_ref());
        self.solve_mode(n, &enzzt, &f);
    }

    /// The `3 x rows` unfolded mask (three equal rows: the reference code does not exploit the
    /// separability) and `O ⊛ (Y_c − S_c)`, for the cells of pings `m0..m0 + ms`.
    fn unfold3(&self, m0: usize, ms: usize) -> (Mat<f64>, Mat<f64>) {
        let i_len = self.i;
        let mut ow = Mat::<f64>::zeros(3, ms * i_len);
        let mut yw = Mat::<f64>::zeros(3, ms * i_len);
        for mm in 0..ms {
            for ii in 0..i_len {
                let (row, cell) = (mm * i_len + ii, (m0 + mm, ii));
                for c in 0..3 {
                    ow[(c, row)] = self.o[cell];
                    yw[(c, row)] = self.o[cell] * (self.y[c][cell] - self.s_mean[c][cell]);
                }
            }
        }
        (ow, yw)
    }

    /// Mode 3: `ENZZT = unfold(O, 3) · khatrirao(Ψ¹, Ψ²)` over the `M I` rows (chunked by pings).
    fn update_mode3(&mut self) {
        let (m_len, i_len, r, rr) = (self.m, self.i, self.r, self.r * self.r);
        let psi1 = second_moments(r, &self.a[0], &self.cov[0]);
        let psi2 = second_moments(r, &self.a[1], &self.cov[1]);
        let mc = (CHUNK_ROWS / i_len).clamp(1, m_len);
        let mut enzzt = Mat::<f64>::zeros(3, rr);
        let mut f = Mat::<f64>::zeros(3, r);
        let (mut kr, mut krmu) = (Mat::<f64>::zeros(0, 0), Mat::<f64>::zeros(0, 0));
        let mut m0 = 0;
        while m0 < m_len {
            let ms = mc.min(m_len - m0);
            khatri_rao_into(&mut kr, &psi1, m0..m0 + ms, &psi2);
            khatri_rao_into(&mut krmu, &self.a[0], m0..m0 + ms, &self.a[1]);
            let (ow, yw) = self.unfold3(m0, ms);
            gemm(&mut enzzt, Accum::Add, ow.as_ref(), kr.as_ref());
            gemm(&mut f, Accum::Add, yw.as_ref(), krmu.as_ref());
            m0 += ms;
        }
        for c in 0..3 {
            for k in 0..rr {
                enzzt[(c, k)] *= self.tau[c];
            }
            for k in 0..r {
                f[(c, k)] *= self.tau[c];
            }
        }
        self.solve_mode(2, &enzzt, &f);
    }

    /// `⟨X_c⟩ = A¹ diag(μ³_c) A²ᵀ`; returns the largest relative change.
    fn reconstruct(&mut self) -> f64 {
        let r = self.r;
        let mut worst: f64 = 0.0;
        for c in 0..3 {
            let scaled = Mat::from_fn(self.m, r, |mm, k| self.a[0][(mm, k)] * self.a[2][(c, k)]);
            let mut x = Mat::<f64>::zeros(self.m, self.i);
            gemm(
                &mut x,
                Accum::Replace,
                scaled.as_ref(),
                self.a[1].as_ref().transpose(),
            );
            let diff = (&x - &self.x[c]).squared_norm_l2();
            let den = self.x[c].squared_norm_l2();
            let rel = if den > 0.0 { (diff / den).sqrt() } else { 1.0 };
            worst = worst.max(rel);
            self.x[c] = x;
        }
        worst
    }

    fn update_outliers(&mut self) {
        let (ag, bg) = (self.a_gamma + 0.5, self.b_gamma);
        for c in 0..3 {
            let t = self.tau[c];
            let mut var_sum = 0.0;
            for ii in 0..self.i {
                for mm in 0..self.m {
                    if self.o[(mm, ii)] == 0.0 {
                        continue;
                    }
                    let var = 1.0 / (self.gamma[c][(mm, ii)] + t);
                    let s = t * var * (self.y[c][(mm, ii)] - self.x[c][(mm, ii)]);
                    self.s_mean[c][(mm, ii)] = s;
                    self.gamma[c][(mm, ii)] = ag / (bg + 0.5 * (s * s + var));
                    var_sum += var;
                }
            }
            self.var_s_sum[c] = var_sum;
        }
    }

    /// Noise precisions, with `Σ_Ω E[x²]` from the full `(3 M I) x R²` Khatri-Rao product of
    /// all three modes' second moments (`O(:)' * khatrirao(EZZT) * 1`), chunked by pings.
    fn update_noise(&mut self) {
        let (m_len, i_len, r, rr) = (self.m, self.i, self.r, self.r * self.r);
        let psi1 = second_moments(r, &self.a[0], &self.cov[0]);
        let psi2 = second_moments(r, &self.a[1], &self.cov[1]);
        let psi3 = second_moments(r, &self.a[2], &self.cov[2]);
        let mc = (CHUNK_ROWS / (3 * i_len)).clamp(1, m_len);
        let mut ex2 = [0.0; 3];
        let mut acc = Mat::<f64>::zeros(1, rr);
        let (mut kr12, mut kr) = (Mat::<f64>::zeros(0, 0), Mat::<f64>::zeros(0, 0));
        let mut m0 = 0;
        while m0 < m_len {
            let ms = mc.min(m_len - m0);
            let rows = ms * i_len;
            // Rows (c, m, i), coordinate slowest, as `O(:)` orders them.
            khatri_rao_into(&mut kr12, &psi1, m0..m0 + ms, &psi2);
            khatri_rao_into(&mut kr, &psi3, 0..3, &kr12);
            let (ow3, _) = self.unfold3(m0, ms);
            let ow = ow3.as_ref().subrows(0, 1);
            for (c, e) in ex2.iter_mut().enumerate() {
                gemm(
                    &mut acc,
                    Accum::Replace,
                    ow,
                    kr.as_ref().subrows(c * rows, rows),
                );
                *e += (0..rr).map(|k| acc[(0, k)]).sum::<f64>();
            }
            m0 += ms;
        }
        for (c, &ex2_c) in ex2.iter().enumerate() {
            let (mut sq, mut x2) = (0.0, 0.0);
            for ii in 0..i_len {
                for mm in 0..m_len {
                    if self.o[(mm, ii)] == 0.0 {
                        continue;
                    }
                    let x = self.x[c][(mm, ii)];
                    let e = self.y[c][(mm, ii)] - x - self.s_mean[c][(mm, ii)];
                    sq += e * e;
                    x2 += x * x;
                }
            }
            let var_x = (ex2_c - x2).max(0.0);
            let denom = HYPER0 + 0.5 * (sq + var_x + self.var_s_sum[c]);
            let tau = (HYPER0 + 0.5 * self.n_obs as f64) / denom;
            self.tau[c] = if tau.is_finite() {
                tau.min(self.tau_max)
            } else {
                self.tau_max
            };
        }
    }

    fn update_ard(&mut self) {
        let r = self.r;
        let rows = (self.m + self.i + 3) as f64;
        for k in 0..r {
            let mut ss = 0.0;
            for n in 0..3 {
                for row in 0..self.a[n].nrows() {
                    ss += self.a[n][(row, k)].powi(2) + self.cov[n][row * r * r + k * r + k];
                }
            }
            let l = (HYPER0 + 0.5 * rows) / (HYPER0 + 0.5 * ss);
            self.lambda[k] = if l.is_finite() {
                l.min(LAMBDA_MAX)
            } else {
                LAMBDA_MAX
            };
        }
    }

    fn update_outlier_prior(&mut self) {
        let a_n = self.a_gamma + 0.5;
        let (mut sum_g, mut sum_ln_b, mut n) = (0.0, 0.0, 0usize);
        for c in 0..3 {
            for ii in 0..self.i {
                for mm in 0..self.m {
                    if self.o[(mm, ii)] != 0.0 {
                        let g = self.gamma[c][(mm, ii)];
                        sum_g += g;
                        sum_ln_b += a_n.ln() - g.ln();
                        n += 1;
                    }
                }
            }
        }
        if let Some((a, b)) = gamma_prior_update(a_n, n, sum_g, sum_ln_b) {
            self.a_gamma = a;
            self.b_gamma = b;
        }
    }

    fn prune(&mut self, rel: f64) {
        let r = self.r;
        let energy: Vec<f64> = (0..r)
            .map(|k| (0..3).map(|n| self.a[n].col(k).squared_norm_l2()).product())
            .collect();
        let max = energy.iter().copied().fold(0.0, f64::max);
        let keep: Vec<usize> = (0..r)
            .filter(|&k| energy[k] >= rel * max && energy[k].is_finite())
            .collect();
        if keep.len() == r || keep.is_empty() {
            return;
        }
        let nr = keep.len();
        for n in 0..3 {
            let rows = self.a[n].nrows();
            self.a[n] = Mat::from_fn(rows, nr, |row, k| self.a[n][(row, keep[k])]);
            let old = std::mem::take(&mut self.cov[n]);
            self.cov[n] = (0..rows * nr * nr)
                .map(|idx| {
                    let (row, k) = (idx / (nr * nr), idx % (nr * nr));
                    old[row * r * r + keep[k / nr] * r + keep[k % nr]]
                })
                .collect();
        }
        self.lambda = keep.iter().map(|&k| self.lambda[k]).collect();
        self.r = nr;
    }
}

/// The reference code's stopping rule: relative change of the fit below this.
const REFERENCE_TOL: f64 = 1e-5;

/// Runs the dense baseline on `tensor` (the layout of `swathclean_core::clean::Tensor`).
pub fn factorize_dense(tensor: &Tensor<'_>, params: &DenseParams) -> DenseRun {
    let t0 = Instant::now();
    let (m, i) = (tensor.m, tensor.i);
    let n_cells = m * i;
    let cp = &params.clean;
    let n_obs = tensor.mask.iter().filter(|&&o| o).count();
    let scales: [(f64, f64); 3] = std::array::from_fn(|c| {
        robust_scale(
            (0..n_cells)
                .filter(|&k| tensor.mask[k])
                .map(|k| tensor.values[c * n_cells + k])
                .collect(),
        )
    });
    let y: [Mat<f64>; 3] = std::array::from_fn(|c| {
        Mat::from_fn(m, i, |mm, ii| {
            let k = mm * i + ii;
            if tensor.mask[k] {
                (tensor.values[c * n_cells + k] - scales[c].0) / scales[c].1
            } else {
                0.0
            }
        })
    });
    let r0 = cp.init_rank.clamp(1, 64);
    let start = start_mask(&y, tensor.mask);
    let (a1, a2, a3) = initial_factors(&y, &start, r0, cp.seed);
    let o = Mat::from_fn(m, i, |mm, ii| f64::from(u8::from(tensor.mask[mm * i + ii])));
    let mut d = Dense {
        m,
        i,
        r: r0,
        o,
        a: [a1, a2, a3],
        cov: [
            vec![0.0; m * r0 * r0],
            vec![0.0; i * r0 * r0],
            vec![0.0; 3 * r0 * r0],
        ],
        s_mean: std::array::from_fn(|_| Mat::zeros(m, i)),
        gamma: std::array::from_fn(|_| Mat::from_fn(m, i, |_, _| 1.0)),
        var_s_sum: [0.0; 3],
        x: std::array::from_fn(|_| Mat::zeros(m, i)),
        lambda: vec![1.0; r0],
        tau: [1.0; 3],
        tau_max: 1.0 / cp.noise_var_floor.max(1e-300),
        a_gamma: HYPER0,
        b_gamma: HYPER0,
        n_obs: n_obs.max(1),
        y,
    };
    d.reconstruct();
    // Initial noise from the residual of every observed entry (outliers included, so S starts
    // small), then the outlier part of every entry before the first factor update.
    for c in 0..3 {
        let mut ss = 0.0;
        for ii in 0..i {
            for mm in 0..m {
                if tensor.mask[mm * i + ii] {
                    ss += (d.y[c][(mm, ii)] - d.x[c][(mm, ii)]).powi(2);
                }
            }
        }
        let var = (ss / d.n_obs as f64).max(cp.noise_var_floor);
        d.tau[c] = (1.0 / var).min(d.tau_max);
    }
    if cp.robust {
        d.update_outliers();
    }
    let init_seconds = t0.elapsed().as_secs_f64();

    let mut iter_seconds = Vec::new();
    let mut converged = false;
    let budget = cp.max_iters.min(params.iteration_budget);
    for it in 0..budget {
        let t = Instant::now();
        d.update_mode12(0);
        d.update_mode12(1);
        d.update_mode3();
        let change = d.reconstruct();
        if cp.robust {
            d.update_outliers();
        }
        d.update_noise();
        if it >= cp.ard_warmup_iters {
            d.update_ard();
        }
        if cp.robust && it >= cp.eb_start_iter {
            d.update_outlier_prior();
        }
        d.prune(cp.prune_rel_energy);
        iter_seconds.push(t.elapsed().as_secs_f64());
        if it + 1 >= cp.ard_warmup_iters + 5 && change < REFERENCE_TOL {
            converged = true;
            break;
        }
    }
    let (cz, sz) = scales[2];
    DenseRun {
        x_z: (0..n_cells)
            .map(|k| d.x[2][(k / i, k % i)] * sz + cz)
            .collect(),
        rank: d.r,
        iterations: iter_seconds.len(),
        converged,
        init_seconds,
        iter_seconds,
        unchunked_kr_bytes: 3 * m * i * r0 * r0 * std::mem::size_of::<f64>(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A toy posterior of `m x i x 3` with rank `r`: factors from `f(mode, row, col)`, diagonal
    /// covariances `cov_diag` on every row, `λ = 1`, the given `τ`, `S = 0`, and `Y` from `y`.
    fn toy(
        (m, i, r): (usize, usize, usize),
        mask: &[bool],
        f: impl Fn(usize, usize, usize) -> f64,
        cov_diag: f64,
        tau: [f64; 3],
        y: impl Fn(usize, usize, usize) -> f64,
    ) -> Dense {
        let a: [Mat<f64>; 3] =
            std::array::from_fn(|n| Mat::from_fn([m, i, 3][n], r, |row, k| f(n, row, k)));
        let cov: [Vec<f64>; 3] = std::array::from_fn(|n| {
            let rows = [m, i, 3][n];
            (0..rows * r * r)
                .map(|k| {
                    if (k % (r * r)) % (r + 1) == 0 {
                        cov_diag
                    } else {
                        0.0
                    }
                })
                .collect()
        });
        let o = Mat::from_fn(m, i, |mm, ii| f64::from(u8::from(mask[mm * i + ii])));
        Dense {
            m,
            i,
            r,
            y: std::array::from_fn(|c| Mat::from_fn(m, i, |mm, ii| y(mm, ii, c) * o[(mm, ii)])),
            o,
            a,
            cov,
            s_mean: std::array::from_fn(|_| Mat::zeros(m, i)),
            gamma: std::array::from_fn(|_| Mat::from_fn(m, i, |_, _| 1.0)),
            var_s_sum: [0.0; 3],
            x: std::array::from_fn(|_| Mat::zeros(m, i)),
            lambda: vec![1.0; r],
            tau,
            tau_max: 1e12,
            a_gamma: HYPER0,
            b_gamma: HYPER0,
            n_obs: mask.iter().filter(|&&v| v).count(),
        }
    }

    /// `Ψ = μμᵀ + Σ` of row `row` of mode `n`, entry `(p, q)`.
    fn psi(d: &Dense, n: usize, row: usize, p: usize, q: usize) -> f64 {
        let r = d.r;
        d.a[n][(row, p)] * d.a[n][(row, q)] + d.cov[n][row * r * r + p * r + q]
    }

    /// The separable update of DESIGN.md section 4 for mode `n` (0 or 1), written as plain loops
    /// over the cells: `Σ = ((Σ_j O Ψ^other_j) ⊛ (Σ_c τ_c Ψ³_c) + Λ)⁻¹`,
    /// `μ = Σ Σ_j O Σ_c τ_c (Y − S)(μ^other_j ⊛ μ³_c)`. Returns the means and covariances.
    fn separable_mode12(d: &Dense, n: usize) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let r = d.r;
        let (rows, others) = if n == 0 { (d.m, d.i) } else { (d.i, d.m) };
        let other = 1 - n;
        let mut means = Vec::new();
        let mut covs = Vec::new();
        for row in 0..rows {
            let cell = |j: usize| if n == 0 { (row, j) } else { (j, row) };
            let mut prec = vec![0.0; r * r];
            let mut rhs = vec![0.0; r];
            for p in 0..r {
                for q in 0..r {
                    let g: f64 = (0..others)
                        .map(|j| d.o[cell(j)] * psi(d, other, j, p, q))
                        .sum();
                    let w: f64 = (0..3).map(|c| d.tau[c] * psi(d, 2, c, p, q)).sum();
                    prec[p * r + q] = g * w + if p == q { d.lambda[p] } else { 0.0 };
                }
                rhs[p] = (0..others)
                    .map(|j| {
                        (0..3)
                            .map(|c| {
                                d.o[cell(j)]
                                    * d.tau[c]
                                    * (d.y[c][cell(j)] - d.s_mean[c][cell(j)])
                                    * d.a[other][(j, p)]
                                    * d.a[2][(c, p)]
                            })
                            .sum::<f64>()
                    })
                    .sum();
            }
            let (mean, cov) = solve_dense(r, &prec, &rhs);
            means.push(mean);
            covs.push(cov);
        }
        (means, covs)
    }

    /// `(P⁻¹ b, P⁻¹)` by Gauss-Jordan elimination (independent of the Cholesky under test).
    fn solve_dense(r: usize, prec: &[f64], rhs: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let w = 2 * r + 1;
        let mut aug = vec![0.0; r * w];
        for p in 0..r {
            for q in 0..r {
                aug[p * w + q] = prec[p * r + q];
            }
            aug[p * w + r + p] = 1.0;
            aug[p * w + 2 * r] = rhs[p];
        }
        for col in 0..r {
            let piv = aug[col * w + col];
            for k in 0..w {
                aug[col * w + k] /= piv;
            }
            for row in 0..r {
                if row != col {
                    let f = aug[row * w + col];
                    for k in 0..w {
                        aug[row * w + k] -= f * aug[col * w + k];
                    }
                }
            }
        }
        let mean = (0..r).map(|p| aug[p * w + 2 * r]).collect();
        let inv = (0..r * r).map(|k| aug[(k / r) * w + r + k % r]).collect();
        (mean, inv)
    }

    #[track_caller]
    fn check_close(what: &str, got: f64, want: f64) {
        let tol = 1e-10 * (1.0 + want.abs());
        assert!((got - want).abs() <= tol, "{what}: got {got}, want {want}");
    }

    #[track_caller]
    fn check_mode12(d: &mut Dense, n: usize) {
        let (means, covs) = separable_mode12(d, n);
        d.update_mode12(n);
        let r = d.r;
        for (row, (mean, cov)) in means.iter().zip(&covs).enumerate() {
            for p in 0..r {
                check_close("mean", d.a[n][(row, p)], mean[p]);
                for q in 0..r {
                    check_close("cov", d.cov[n][row * r * r + p * r + q], cov[p * r + q]);
                }
            }
        }
    }

    /// The 3 x 2 x 3 example by hand, rank 1, cell (1, 1) missing:
    /// a¹ = (1, 2, 3), a² = (1, 2), a³ = (1, 0.5, 2), no covariance, λ = 1, τ = (1, 2, 4), Y = 1.
    /// Σ_c τ_c (a³_c)² = 1 + 0.5 + 16 = 17.5 and Σ_c τ_c a³_c Y_c = 1 + 1 + 8 = 10, so a full
    /// row m has precision (1 + 4) 17.5 + 1 = 88.5 and right-hand side (1 + 2) 10 = 30, and row
    /// 1, which sees only bin 0, has 17.5 + 1 = 18.5 and 10.
    #[test]
    fn mode1_update_matches_the_hand_computed_example() {
        let mask = [true, true, true, false, true, true];
        let a = [vec![1.0, 2.0, 3.0], vec![1.0, 2.0], vec![1.0, 0.5, 2.0]];
        let mut d = toy(
            (3, 2, 1),
            &mask,
            |n, row, _| a[n][row],
            0.0,
            [1.0, 2.0, 4.0],
            |_, _, _| 1.0,
        );
        d.update_mode12(0);
        for (row, (prec, rhs)) in [(88.5, 30.0), (18.5, 10.0), (88.5, 30.0)]
            .into_iter()
            .enumerate()
        {
            check_close("mean", d.a[0][(row, 0)], rhs / prec);
            check_close("variance", d.cov[0][row], 1.0 / prec);
        }
    }

    fn rank2_toy() -> Dense {
        // Cells (0, 1) and (2, 0) missing; non-trivial covariances and outlier means.
        let mask = [true, false, true, true, false, true];
        let mut d = toy(
            (3, 2, 2),
            &mask,
            |n, row, k| 0.3 + 0.7 * ((n * 5 + row * 3 + k * 2) % 7) as f64 / 7.0 - 0.2 * k as f64,
            0.05,
            [1.5, 3.0, 0.7],
            |m, i, c| (m as f64 - 1.0) * 0.5 + i as f64 * 0.25 - c as f64 * 0.4 + 0.1,
        );
        for c in 0..3 {
            d.s_mean[c][(1, 1)] = 0.05 * (c as f64 + 1.0);
        }
        d
    }

    /// The Khatri-Rao modes 1 and 2 equal the separable formula on a rank-2 example with
    /// missing cells, covariances and outliers.
    #[test]
    fn khatri_rao_modes_1_and_2_equal_the_separable_update() {
        let mut d = rank2_toy();
        check_mode12(&mut d, 0);
        check_mode12(&mut d, 1);
    }

    /// Mode 3: `Σ_c = (τ_c Σ_{m,i} O Ψ¹_m ⊛ Ψ²_i + Λ)⁻¹`,
    /// `μ_c = τ_c Σ_c Σ_{m,i} O (Y − S)(μ¹_m ⊛ μ²_i)`.
    #[test]
    fn khatri_rao_mode_3_equals_the_separable_update() {
        let mut d = rank2_toy();
        let r = d.r;
        let mut want = Vec::new();
        for c in 0..3 {
            let mut prec = vec![0.0; r * r];
            let mut rhs = vec![0.0; r];
            for p in 0..r {
                for q in 0..r {
                    let mut h = 0.0;
                    for mm in 0..d.m {
                        for ii in 0..d.i {
                            h += d.o[(mm, ii)] * psi(&d, 0, mm, p, q) * psi(&d, 1, ii, p, q);
                        }
                    }
                    prec[p * r + q] = d.tau[c] * h + if p == q { d.lambda[p] } else { 0.0 };
                }
                for mm in 0..d.m {
                    for ii in 0..d.i {
                        rhs[p] += d.tau[c]
                            * d.o[(mm, ii)]
                            * (d.y[c][(mm, ii)] - d.s_mean[c][(mm, ii)])
                            * d.a[0][(mm, p)]
                            * d.a[1][(ii, p)];
                    }
                }
            }
            want.push(solve_dense(r, &prec, &rhs));
        }
        d.update_mode3();
        for (c, (mean, cov)) in want.iter().enumerate() {
            for p in 0..r {
                check_close("mean", d.a[2][(c, p)], mean[p]);
                for q in 0..r {
                    check_close("cov", d.cov[2][c * r * r + p * r + q], cov[p * r + q]);
                }
            }
        }
    }

    /// The noise update through the `(3 M I) x R²` Khatri-Rao product equals
    /// `τ_c = (a₀ + |Ω|/2) / (b₀ + ½ Σ_Ω [(y − x − s)² + E[x²] − x²] + ½ Σ Var S)` with
    /// `E[x²] = Σ_{p,q} Ψ¹_m Ψ²_i Ψ³_c` summed cell by cell.
    #[test]
    fn khatri_rao_noise_update_equals_the_cellwise_sum() {
        let mut d = rank2_toy();
        d.reconstruct();
        d.var_s_sum = [0.01, 0.02, 0.03];
        let r = d.r;
        let mut want = [0.0; 3];
        for (c, w) in want.iter_mut().enumerate() {
            let mut sum = 0.0;
            for mm in 0..d.m {
                for ii in 0..d.i {
                    if d.o[(mm, ii)] == 0.0 {
                        continue;
                    }
                    let mut ex2 = 0.0;
                    for p in 0..r {
                        for q in 0..r {
                            ex2 +=
                                psi(&d, 0, mm, p, q) * psi(&d, 1, ii, p, q) * psi(&d, 2, c, p, q);
                        }
                    }
                    let x = d.x[c][(mm, ii)];
                    let e = d.y[c][(mm, ii)] - x - d.s_mean[c][(mm, ii)];
                    sum += e * e + ex2 - x * x;
                }
            }
            *w = (HYPER0 + 0.5 * d.n_obs as f64) / (HYPER0 + 0.5 * (sum + d.var_s_sum[c]));
        }
        d.update_noise();
        for c in 0..3 {
            check_close("tau", d.tau[c], want[c]);
        }
    }

    /// Rows of the Khatri-Rao product are `a[ia] ⊛ b[ib]` with `b` fastest.
    #[test]
    fn khatri_rao_row_order() {
        let a = Mat::from_fn(2, 2, |i, k| (1 + i * 2 + k) as f64);
        let b = Mat::from_fn(3, 2, |i, k| (10 * (i + 1) + k) as f64);
        let kr = khatri_rao(&a, 0..2, &b);
        assert_eq!((kr.nrows(), kr.ncols()), (6, 2));
        for ia in 0..2 {
            for ib in 0..3 {
                for k in 0..2 {
                    assert_eq!(kr[(ia * 3 + ib, k)], a[(ia, k)] * b[(ib, k)]);
                }
            }
        }
    }
}
