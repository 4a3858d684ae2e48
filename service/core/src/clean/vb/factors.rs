//! The factor sub-state of the iteration: the posterior of `A¹`, `A²`, `A³` (means and row
//! covariances), the reconstruction `⟨X⟩`, and the packed second moments and mask-weighted sums
//! the three mode updates are built from (steps 1 to 4 of the parent module's docs).
//!
//! The factors own their buffers and read the rest of the model through [`FactorInputs`]: the
//! mask, the data less the outliers' mean, the noise precisions and the ARD precisions.

use super::Observed;
use crate::clean::lanes::{dist2, dot3, vectorized};
use crate::clean::masksum::SparseRows;
use crate::clean::small::{
    BATCH, RowBatch, cholesky_in_place, cholesky_inverse_in_place, cholesky_solve_in_place,
    packed_len,
};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};

/// What the factor updates read of the other sub-states.
#[derive(Clone, Copy)]
pub(super) struct FactorInputs<'a> {
    /// The mask and its index lists.
    pub(super) obs: &'a Observed,
    /// `Ỹ_c = O ⊛ (Y_c − ⟨S_c⟩)`, the data the factors fit (`Outliers::yt`).
    pub(super) yt: &'a [Mat<f64>; 3],
    /// Noise precision per coordinate and bin, `τ_ci`.
    pub(super) tau_bin: &'a [Vec<f64>; 3],
    /// ARD precisions `λ_r` of the active components.
    pub(super) lambda: &'a [f64],
}

/// The factors' posterior, `⟨X⟩` and the moments of the active rank `r`.
pub(super) struct Factors {
    /// Active rank.
    pub(super) r: usize,
    pub(super) a1: Mat<f64>,
    pub(super) a2: Mat<f64>,
    pub(super) a3: Mat<f64>,
    /// Row covariances, row-major `r x r` blocks with stride `r * r` for the active rank.
    pub(super) s1: Vec<f64>,
    pub(super) s2: Vec<f64>,
    pub(super) s3: Vec<f64>,
    /// `⟨X_c⟩ = A¹ diag(μ³_c) A²ᵀ`, `M x I` per coordinate.
    pub(super) x: [Mat<f64>; 3],
    /// Packed second moments and their mask-weighted sums.
    pub(super) moments: Moments,
    /// Scratch of the mode updates.
    work: FactorWork,
}

/// Packed second moments of the factor rows and their mask-weighted sums, with
/// `P = R (R + 1) / 2` rows for the rank the buffers were made for (the active rank uses the
/// first `packed_len(r)`).
pub(super) struct Moments {
    /// Second moments, one column per factor row (`P x M`, `P x I`): the packed moments of a
    /// row are contiguous, which is how they are written and read row by row.
    psi1t: Mat<f64>,
    psi2t: Mat<f64>,
    /// Mask-weighted sums of second moments, transposed the same way (`P x I`, `P x M`).
    g1t: Mat<f64>,
    g2t: Mat<f64>,
    /// `q_i = Ψ²_i ⊛ g1_i` per bin (`P x I`), and `H = Σ_i q_i`.
    pub(super) qt: Mat<f64>,
    pub(super) h: Vec<f64>,
    /// `H_c = Σ_i τ_ci q_i`, one `P` block per coordinate.
    h_c: Vec<f64>,
    /// Packed `W3_i = Σ_c τ_ci Ψ³_c` per bin (`P x I`), and `Ψ²_i ⊛ W3_i` (`P x I`).
    w3t: Mat<f64>,
    psi2w: Mat<f64>,
    /// Packed `Ψ³_c` of the three coordinates, plain and with doubled off-diagonals.
    psi3p: Vec<f64>,
    pub(super) wpsi3: Vec<f64>,
    /// Scratch of the sparse mask sums (`masksum.rs`).
    total: Vec<f64>,
}

/// Scratch of the mode updates, sized for the start's rank.
struct FactorWork {
    /// `z_c = Ỹ_c · (τ_c· ⊛ A²)` (`M x R`) and `t_c = Ỹ_cᵀ · A¹` (`I x R`).
    zt: [Mat<f64>; 3],
    tt: [Mat<f64>; 3],
    /// `A²` with row `i` scaled by `τ_ci` (`I x R`).
    a2s: Mat<f64>,
    /// `A¹ diag(μ³_c)` and the new `⟨X_c⟩` of the reconstruction.
    tmp_mr: Mat<f64>,
    x_new: Mat<f64>,
    /// One row's system (mode 3): precision, Cholesky scratch, right-hand side.
    prec: Vec<f64>,
    work: Vec<f64>,
    rhs: Vec<f64>,
    /// The factor rows' systems of modes 1 and 2, `BATCH` at a time.
    batch: RowBatch,
}

impl Factors {
    /// The start `a1`, `a2`, `a3` of rank `r0` on an `m x i` grid, with zero covariances and
    /// `⟨X⟩` not yet computed (`reconstruct`).
    pub(super) fn new(a1: Mat<f64>, a2: Mat<f64>, a3: Mat<f64>, r0: usize) -> Self {
        let (m, i) = (a1.nrows(), a2.nrows());
        let p0 = packed_len(r0);
        Self {
            r: r0,
            a1,
            a2,
            a3,
            s1: vec![0.0; m * r0 * r0],
            s2: vec![0.0; i * r0 * r0],
            s3: vec![0.0; 3 * r0 * r0],
            x: std::array::from_fn(|_| Mat::zeros(m, i)),
            moments: Moments {
                psi1t: Mat::zeros(p0, m),
                psi2t: Mat::zeros(p0, i),
                g1t: Mat::zeros(p0, i),
                g2t: Mat::zeros(p0, m),
                qt: Mat::zeros(p0, i),
                h: vec![0.0; p0],
                h_c: vec![0.0; 3 * p0],
                w3t: Mat::zeros(p0, i),
                psi2w: Mat::zeros(p0, i),
                psi3p: vec![0.0; 3 * p0],
                wpsi3: vec![0.0; 3 * p0],
                total: vec![0.0; p0],
            },
            work: FactorWork {
                zt: std::array::from_fn(|_| Mat::zeros(m, r0)),
                tt: std::array::from_fn(|_| Mat::zeros(i, r0)),
                a2s: Mat::zeros(i, r0),
                tmp_mr: Mat::zeros(m, r0),
                x_new: Mat::zeros(m, i),
                prec: vec![0.0; r0 * r0],
                work: vec![0.0; r0 * r0],
                rhs: vec![0.0; r0],
                batch: RowBatch::new(r0),
            },
        }
    }

    /// Packed `W3_i = Σ_c τ_ci Ψ³_c` of every bin into the columns of `w3t`.
    #[inline(always)]
    fn compute_w3(&mut self, tau_bin: &[Vec<f64>; 3]) {
        let r = self.r;
        let p = packed_len(r);
        self.fill_psi3();
        let mo = &mut self.moments;
        let psi3 = &mo.psi3p;
        for ii in 0..mo.w3t.ncols() {
            let out = &mut mo.w3t.col_as_slice_mut(ii)[..p];
            let t = tau_bin.each_ref().map(|tb| tb[ii]);
            for (k, o) in out.iter_mut().enumerate() {
                *o = t[0] * psi3[k] + t[1] * psi3[p + k] + t[2] * psi3[2 * p + k];
            }
        }
    }

    /// Packed `Ψ³_c = μ³_c μ³_cᵀ + Σ³_c` of the three coordinates into `psi3p`, and into `wpsi3`
    /// the same with the off-diagonal entries doubled: `⟨Ψ³_c, q⟩` over the full symmetric
    /// matrices is the dot product of that with the packed `q`.
    pub(super) fn fill_psi3(&mut self) {
        let r = self.r;
        let p = packed_len(r);
        let mo = &mut self.moments;
        for c in 0..3 {
            let mut k = c * p;
            for a in 0..r {
                for b in a..r {
                    let v = self.a3[(c, a)] * self.a3[(c, b)] + self.s3[c * r * r + a * r + b];
                    mo.psi3p[k] = v;
                    mo.wpsi3[k] = if a == b { v } else { 2.0 * v };
                    k += 1;
                }
            }
        }
    }

    /// Packed second moments `Ψ = μμᵀ + Σ` of every row of `a` into the columns of `psit`;
    /// `mu` is scratch of length `r`.
    #[inline(always)]
    fn second_moments(r: usize, a: &Mat<f64>, s: &[f64], psit: &mut Mat<f64>, mu: &mut [f64]) {
        for row in 0..a.nrows() {
            let cov = &s[row * r * r..(row + 1) * r * r];
            for (p, v) in mu[..r].iter_mut().enumerate() {
                *v = a[(row, p)];
            }
            let out = psit.col_as_slice_mut(row);
            let mut k = 0;
            for p in 0..r {
                let ap = mu[p];
                let (cov_p, mu_p) = (&cov[p * r + p..(p + 1) * r], &mu[p..r]);
                for (o, (&c, &aq)) in out[k..k + r - p].iter_mut().zip(cov_p.iter().zip(mu_p)) {
                    *o = ap * aq + c;
                }
                k += r - p;
            }
        }
    }

    /// `Ψ¹` of every ping row into `psi1t`.
    #[inline(always)]
    fn moments1(&mut self) {
        let (mo, w) = (&mut self.moments, &mut self.work);
        Self::second_moments(self.r, &self.a1, &self.s1, &mut mo.psi1t, &mut w.rhs);
    }

    /// `Ψ²` of every bin row into `psi2t`.
    #[inline(always)]
    fn moments2(&mut self) {
        let (mo, w) = (&mut self.moments, &mut self.work);
        Self::second_moments(self.r, &self.a2, &self.s2, &mut mo.psi2t, &mut w.rhs);
    }

    /// `gt[:, rows] = (mask · Ψ)ᵀ` for the active `p` packed columns: `gt` is `P x rows(mask)`,
    /// `psit` is `P x cols(mask)`; by the index lists of `rows` (the same mask) when they are
    /// cheaper than the product (`masksum.rs`).
    fn masked_sum(
        p: usize,
        mask: faer::MatRef<'_, f64>,
        rows: &SparseRows,
        psit: &Mat<f64>,
        gt: &mut Mat<f64>,
        total: &mut [f64],
    ) {
        if rows.sparse() {
            rows.sum(p, psit, total, gt);
            return;
        }
        matmul(
            gt.as_mut().subrows_mut(0, p).transpose_mut(),
            Accum::Replace,
            mask,
            psit.as_ref().subrows(0, p).transpose(),
            1.0,
            Par::Seq,
        );
    }

    /// `g1 = Oᵀ · Ψ¹` for the active `p` packed columns.
    #[inline(always)]
    fn sum_g1(&mut self, obs: &Observed, p: usize) {
        let mo = &mut self.moments;
        Self::masked_sum(
            p,
            obs.o.transpose(),
            &obs.rows_i,
            &mo.psi1t,
            &mut mo.g1t,
            &mut mo.total,
        );
    }

    /// `q_i = Ψ²_i ⊛ g1_i`, `H = Σ_i q_i` and `H_c = Σ_i τ_ci q_i` for the active `p` packed
    /// columns.
    fn mode3_gram(&mut self, p: usize, tau_bin: &[Vec<f64>; 3]) {
        let mo = &mut self.moments;
        mo.h[..p].fill(0.0);
        mo.h_c.fill(0.0);
        for ii in 0..mo.qt.ncols() {
            let (x, y) = (
                &mo.psi2t.col_as_slice(ii)[..p],
                &mo.g1t.col_as_slice(ii)[..p],
            );
            let q = &mut mo.qt.col_as_slice_mut(ii)[..p];
            for (q, (a, b)) in q.iter_mut().zip(x.iter().zip(y)) {
                *q = a * b;
            }
            for (h, q) in mo.h[..p].iter_mut().zip(&*q) {
                *h += q;
            }
            for (c, tb) in tau_bin.iter().enumerate() {
                let t = tb[ii];
                for (h, q) in mo.h_c[c * p..(c + 1) * p].iter_mut().zip(&*q) {
                    *h += t * q;
                }
            }
        }
    }

    /// Solves one factor row: precision `prec` (full, row-major) and right-hand side `rhs`;
    /// writes the mean into `a[row]` and the covariance into `s[row]`.
    #[inline(always)]
    fn solve_row(
        r: usize,
        prec: &mut [f64],
        rhs: &mut [f64],
        work: &mut [f64],
        a: &mut Mat<f64>,
        s: &mut [f64],
        row: usize,
    ) {
        cholesky_in_place(r, prec);
        let cov = &mut s[row * r * r..(row + 1) * r * r];
        cholesky_inverse_in_place(r, prec, work, cov);
        cholesky_solve_in_place(r, prec, rhs);
        for p in 0..r {
            a[(row, p)] = rhs[p];
        }
    }

    /// Solves the loaded `batch` and writes its lanes' means and covariances into the rows
    /// `base..` of `a` and `s` (those that exist).
    #[inline(always)]
    fn solve_batch(r: usize, batch: &mut RowBatch, a: &mut Mat<f64>, s: &mut [f64], base: usize) {
        batch.solve(r);
        for l in 0..BATCH.min(a.nrows() - base) {
            let row = base + l;
            for p in 0..r {
                a[(row, p)] = batch.mean(l, p);
            }
            batch.covariance_into(l, r, &mut s[row * r * r..(row + 1) * r * r]);
        }
    }

    vectorized!(Factors, pub(super) fn update_mode1(&mut self, inp: FactorInputs<'a>) -> () => mode1_pass);

    /// Mode 1 (pings): `g2 = O · (Ψ² ⊛ W3)`, `z_c = Ỹ_c · (τ_c· ⊛ A²)`, then every row.
    #[inline(always)]
    fn mode1_pass(&mut self, inp: FactorInputs<'_>) {
        let r = self.r;
        let p = packed_len(r);
        self.moments2();
        // Σ_i O_mi Ψ²_i ⊛ W3_i: the bins' weights go in before the mask's sum.
        self.compute_w3(inp.tau_bin);
        let mo = &mut self.moments;
        for ii in 0..mo.psi2w.ncols() {
            let (x, w) = (
                &mo.psi2t.col_as_slice(ii)[..p],
                &mo.w3t.col_as_slice(ii)[..p],
            );
            for (o, (a, b)) in mo.psi2w.col_as_slice_mut(ii)[..p]
                .iter_mut()
                .zip(x.iter().zip(w))
            {
                *o = a * b;
            }
        }
        Self::masked_sum(
            p,
            inp.obs.o.as_ref(),
            &inp.obs.rows_m,
            &mo.psi2w,
            &mut mo.g2t,
            &mut mo.total,
        );
        self.mode1_projections(inp);
        self.mode1_rows(inp);
    }

    /// `z_c = Ỹ_c · (τ_c· ⊛ A²)` for the three coordinates.
    #[inline(always)]
    fn mode1_projections(&mut self, inp: FactorInputs<'_>) {
        let r = self.r;
        let w = &mut self.work;
        for c in 0..3 {
            for a in 0..r {
                let (src, dst) = (self.a2.col_as_slice(a), w.a2s.col_as_slice_mut(a));
                for ((d, s), t) in dst.iter_mut().zip(src).zip(&inp.tau_bin[c]) {
                    *d = t * s;
                }
            }
            matmul(
                w.zt[c].as_mut().subcols_mut(0, r),
                Accum::Replace,
                inp.yt[c].as_ref(),
                w.a2s.as_ref().subcols(0, r),
                1.0,
                Par::Seq,
            );
        }
    }

    /// Every ping row's system, `BATCH` rows at a time.
    #[inline(always)]
    fn mode1_rows(&mut self, inp: FactorInputs<'_>) {
        let (r, m) = (self.r, self.a1.nrows());
        let (mo, w) = (&self.moments, &mut self.work);
        for base in (0..m).step_by(BATCH) {
            // A last, partial batch repeats its last row in the spare lanes.
            for l in 0..BATCH {
                let mm = (base + l).min(m - 1);
                let g = mo.g2t.col_as_slice(mm);
                w.batch.load_precision(l, r, g, None, inp.lambda);
                for a in 0..r {
                    let v = (0..3).map(|c| self.a3[(c, a)] * w.zt[c][(mm, a)]).sum();
                    w.batch.set_rhs(l, a, v);
                }
            }
            Self::solve_batch(r, &mut w.batch, &mut self.a1, &mut self.s1, base);
        }
    }

    vectorized!(Factors, pub(super) fn update_mode2(&mut self, inp: FactorInputs<'a>) -> () => mode2_pass);

    /// Mode 2 (bins): `g1 = Oᵀ · Ψ¹`, `t_c = Ỹ_cᵀ · A¹`, then every row.
    #[inline(always)]
    fn mode2_pass(&mut self, inp: FactorInputs<'_>) {
        let r = self.r;
        let p = packed_len(r);
        self.moments1();
        self.sum_g1(inp.obs, p);
        let w = &mut self.work;
        for c in 0..3 {
            matmul(
                w.tt[c].as_mut().subcols_mut(0, r),
                Accum::Replace,
                inp.yt[c].transpose(),
                self.a1.as_ref().subcols(0, r),
                1.0,
                Par::Seq,
            );
        }
        let (mo, i) = (&self.moments, self.a2.nrows());
        for base in (0..i).step_by(BATCH) {
            for l in 0..BATCH {
                let ii = (base + l).min(i - 1);
                let (g, w3) = (mo.g1t.col_as_slice(ii), mo.w3t.col_as_slice(ii));
                w.batch.load_precision(l, r, g, Some(w3), inp.lambda);
                for a in 0..r {
                    let v = (0..3)
                        .map(|c| inp.tau_bin[c][ii] * self.a3[(c, a)] * w.tt[c][(ii, a)])
                        .sum();
                    w.batch.set_rhs(l, a, v);
                }
            }
            Self::solve_batch(r, &mut w.batch, &mut self.a2, &mut self.s2, base);
        }
    }

    /// Mode 3 (coordinates): `H_c`, then `Σ_c = (H_c + Λ)⁻¹`, `μ_c = Σ_c Σ_i τ_ci μ²_i ⊛ t_c[i]`.
    pub(super) fn update_mode3(&mut self, inp: FactorInputs<'_>) {
        let r = self.r;
        let p = packed_len(r);
        self.moments2();
        self.mode3_gram(p, inp.tau_bin);
        let (mo, w) = (&self.moments, &mut self.work);
        for c in 0..3 {
            unpack_into(r, &mo.h_c[c * p..(c + 1) * p], &mut w.prec);
            for a in 0..r {
                w.prec[a * r + a] += inp.lambda[a];
                let tc = w.tt[c].col_as_slice(a);
                let a2 = self.a2.col_as_slice(a);
                w.rhs[a] = dot3(a2, tc, &inp.tau_bin[c]);
            }
            Self::solve_row(
                r,
                &mut w.prec[..r * r],
                &mut w.rhs[..r],
                &mut w.work[..r * r],
                &mut self.a3,
                &mut self.s3,
                c,
            );
        }
    }

    vectorized!(Factors, pub(super) fn reconstruct(&mut self, tau: [f64; 3]) -> f64 => reconstruct_pass);

    /// Recomputes `⟨X_c⟩ = A¹ diag(μ³_c) A²ᵀ`; returns the largest change over the
    /// coordinates of the RMS change per cell, in noise standard deviations of that coordinate
    /// (`1/√τ_c`).
    #[inline(always)]
    fn reconstruct_pass(&mut self, tau: [f64; 3]) -> f64 {
        let r = self.r;
        let (m, i) = (self.a1.nrows(), self.a2.nrows());
        let n_cells = (m * i).max(1) as f64;
        let w = &mut self.work;
        let mut worst: f64 = 0.0;
        for (c, &tau_c) in tau.iter().enumerate() {
            for a in 0..r {
                let wa = self.a3[(c, a)];
                let (src, dst) = (self.a1.col_as_slice(a), w.tmp_mr.col_as_slice_mut(a));
                for (d, s) in dst.iter_mut().zip(src) {
                    *d = wa * s;
                }
            }
            matmul(
                w.x_new.as_mut(),
                Accum::Replace,
                w.tmp_mr.as_ref().subcols(0, r),
                self.a2.as_ref().subcols(0, r).transpose(),
                1.0,
                Par::Seq,
            );
            let num: f64 = (0..i)
                .map(|ii| dist2(w.x_new.col_as_slice(ii), self.x[c].col_as_slice(ii)))
                .sum();
            std::mem::swap(&mut self.x[c], &mut w.x_new);
            let change = (num / n_cells * tau_c).sqrt();
            worst = worst.max(if change.is_nan() {
                f64::INFINITY
            } else {
                change
            });
        }
        worst
    }

    /// `‖a¹_r‖²‖a²_r‖²` of component `a`.
    pub(super) fn energy12(&self, a: usize) -> f64 {
        self.a1.col(a).squared_norm_l2() * self.a2.col(a).squared_norm_l2()
    }

    /// `‖a³_r‖²` of component `a`.
    pub(super) fn energy3(&self, a: usize) -> f64 {
        self.a3.col(a).squared_norm_l2()
    }

    /// `Σ_rows (μ² + Σ_rr)` of component `a` over the three modes' rows (ARD's sufficient
    /// statistic).
    pub(super) fn column_second_moment(&self, a: usize) -> f64 {
        let r = self.r;
        let mut ss = 0.0;
        for (mat, cov) in [
            (&self.a1, &self.s1),
            (&self.a2, &self.s2),
            (&self.a3, &self.s3),
        ] {
            for row in 0..mat.nrows() {
                ss += mat[(row, a)].powi(2) + cov[row * r * r + a * r + a];
            }
        }
        ss
    }

    /// Keeps only the components `keep` (increasing), in that order, and recomputes the
    /// moments `H` and `q` that belong to the rank (the noise update of the next iteration
    /// reads them).
    pub(super) fn keep_components(
        &mut self,
        keep: &[usize],
        obs: &Observed,
        tau_bin: &[Vec<f64>; 3],
    ) {
        let (r, nr) = (self.r, keep.len());
        for (dst, &src) in keep.iter().enumerate() {
            if dst != src {
                for mat in [&mut self.a1, &mut self.a2, &mut self.a3] {
                    for row in 0..mat.nrows() {
                        mat[(row, dst)] = mat[(row, src)];
                    }
                }
            }
        }
        let (m, i) = (self.a1.nrows(), self.a2.nrows());
        for (cov, n) in [(&mut self.s1, m), (&mut self.s2, i), (&mut self.s3, 3)] {
            // New blocks are smaller and start no later than the old ones: copy forwards.
            for row in 0..n {
                for (da, &sa) in keep.iter().enumerate() {
                    for (db, &sb) in keep.iter().enumerate() {
                        cov[row * nr * nr + da * nr + db] = cov[row * r * r + sa * r + sb];
                    }
                }
            }
        }
        self.r = nr;
        self.moments1();
        self.moments2();
        let p = packed_len(nr);
        self.sum_g1(obs, p);
        self.mode3_gram(p, tau_bin);
    }

    /// `E[x_z²]` per cell, `Σ_p w_p Ψ¹_m[p] Ψ²_i[p] Ψ³_z[p]` (one GEMM), for the predictive
    /// variance of z.
    pub(super) fn second_moment_z(&mut self) -> Mat<f64> {
        let (m, i, r) = (self.a1.nrows(), self.a2.nrows(), self.r);
        let p = packed_len(r);
        self.moments1();
        self.moments2();
        self.fill_psi3();
        let mo = &self.moments;
        let w = &mo.wpsi3[2 * p..3 * p];
        let weighted = Mat::<f64>::from_fn(m, p, |row, k| w[k] * mo.psi1t[(k, row)]);
        let mut ex2 = Mat::<f64>::zeros(m, i);
        matmul(
            ex2.as_mut(),
            Accum::Replace,
            weighted.as_ref(),
            mo.psi2t.as_ref().subrows(0, p),
            1.0,
            Par::Seq,
        );
        ex2
    }
}

/// Writes the full row-major `r x r` matrix of the packed `g` into `out`.
#[inline(always)]
fn unpack_into(r: usize, g: &[f64], out: &mut [f64]) {
    let mut k = 0;
    for a in 0..r {
        for b in a..r {
            let v = g[k];
            out[a * r + b] = v;
            out[b * r + a] = v;
            k += 1;
        }
    }
}
