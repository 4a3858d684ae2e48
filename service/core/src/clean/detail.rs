//! The local scale of the z model (issue 8): a detail field `d` beside the low-rank seafloor,
//! fitted by variational Bayes inside the low-rank iteration, with no user-tuned parameter.
//!
//! On the observed cells `y_z = x_z + d + s_z + e_z`: `d` is an `M x I` field with a Gaussian
//! Markov random field prior of precision `K = κ (D_aᵀD_a + D_cᵀD_c) + ε I`, where `D_a` and
//! `D_c` are difference operators along track (between pings) and across track (between bins)
//! and `ε` a tiny ridge that makes the prior proper. Each VB iteration (`vb/mod.rs`) calls
//! [`DetailState::update`] after the factor modes, with the target `t = y_z − ⟨x_z⟩ − ⟨s_z⟩`,
//! and then fits X, S and the noise to `y_z − d̄`:
//!
//! | step | update |
//! |---|---|
//! | `q(d)` | precision `A = τ_z O + K`; mean solves `A d̄ = τ_z O t` (Jacobi-preconditioned CG on the stencil, warm-started) |
//! | traces | `tr(O Σ_d)` (for `τ_z`) and `tr((D_aᵀD_a + D_cᵀD_c) Σ_d)` (for `κ`) by Hutchinson: `Σ_d z = A⁻¹ z` for 4 fixed Rademacher probes `z` (seeded, warm-started) |
//! | `κ` | `(a₀ + ½ rank) / (b₀ + ½(‖D_a d̄‖² + ‖D_c d̄‖² + tr((D_aᵀD_a + D_cᵀD_c) Σ_d)))`, one κ for both directions |
//! | `τ_z` | the usual update plus `½ tr(O Σ_d)` in its denominator (`Noise::add_detail_trace`) |
//!
//! The difference order is the prior's family: first differences (`DetailPrior::Gradient`, the
//! 5-point Laplacian) penalise slopes, second differences (`DetailPrior::Curvature`) penalise
//! only bending, so a plane costs nothing. Unobserved cells have `O = 0`: their value in `t` is
//! never read, and `d` there is the prior's interpolation of the residual around them (a
//! harmonic fill for the gradient prior). The output z is `⟨x_z⟩ + d̄`, and its variance gains
//! `Var d` (Hutchinson's diagonal estimate, never below the exact lower bound `1 / A_jj`).
//!
//! Pure: no IPC, threads, clocks or I/O; every buffer is allocated in [`DetailState::new`].

use super::lanes::{dot, dot3, vectorized};
use rand::{RngExt, SeedableRng, rngs::StdRng};

/// Weakest value of every Gamma hyper-parameter (as in `vb`).
const HYPER0: f64 = 1e-6;
/// Ridge of the prior precision (scaled units): a prior variance of 1e8 scale², so only the
/// null space of the differences (constants, planes) is held, and only barely.
const RIDGE: f64 = 1e-8;
/// Ceiling of a detail precision, as a multiple of the noise precision: a field held this
/// tightly is zero.
const KAPPA_MAX: f64 = 1e6;
/// Start of the detail precisions, as a fraction of the noise precision.
const KAPPA_START: f64 = 0.1;
/// Hutchinson probes.
const N_PROBES: usize = 4;
/// Relative residual at which a CG solve stops (mean, probes); every solve starts from the
/// previous iteration's solution, and the outer iteration refines it further. Against 1e-5,
/// 1e-3 gave the same evaluation figures (rough scenes and reference, within 0.006 m) in
/// about 35 % less time.
const CG_TOL: f64 = 1e-3;
const CG_TOL_PROBE: f64 = 1e-3;
/// CG iteration cap per solve.
const CG_MAX_ITERS: usize = 400;

/// The family of the detail prior.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetailPrior {
    /// First differences: the prior penalises slopes.
    Gradient,
    /// Second differences: the prior penalises curvature; planes are free.
    Curvature,
}

impl DetailPrior {
    fn coefs(self) -> &'static [f64] {
        match self {
            Self::Gradient => &[-1.0, 1.0],
            Self::Curvature => &[1.0, -2.0, 1.0],
        }
    }
}

/// The posterior precision `A = τ O + κ_a D_aᵀD_a + κ_c D_cᵀD_c + ε I` as a matrix-free
/// operator on the grid.
struct Operator {
    m: usize,
    i: usize,
    /// The mask as 0 / 1.
    o: Vec<f64>,
    tau: f64,
    kappa: [f64; 2],
    coefs: &'static [f64],
    /// `diag(D_aᵀD_a)` per ping and `diag(D_cᵀD_c)` per bin.
    diag_a: Vec<f64>,
    diag_c: Vec<f64>,
}

impl Operator {
    fn new(m: usize, i: usize, mask: &[bool], order: DetailPrior) -> Self {
        let coefs = order.coefs();
        Self {
            m,
            i,
            o: mask.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(),
            tau: 1.0,
            kappa: [1.0; 2],
            coefs,
            diag_a: diff_diag(m, coefs),
            diag_c: diff_diag(i, coefs),
        }
    }

    /// `out = A x`; `t` is scratch of the grid's size.
    #[inline(always)]
    fn apply(&self, x: &[f64], out: &mut [f64], t: &mut [f64]) {
        for ((o, &w), &v) in out.iter_mut().zip(&self.o).zip(x) {
            *o = (self.tau * w + RIDGE) * v;
        }
        diff_along(self.m, self.i, self.coefs, x, t);
        diff_along_transpose_add(self.m, self.i, self.coefs, self.kappa[0], t, out);
        diff_across(self.m, self.i, self.coefs, x, t);
        diff_across_transpose_add(self.m, self.i, self.coefs, self.kappa[1], t, out);
    }

    /// `diag(A)` into `out`.
    fn diagonal(&self, out: &mut [f64]) {
        for mm in 0..self.m {
            for ii in 0..self.i {
                let k = mm * self.i + ii;
                out[k] = self.tau * self.o[k]
                    + RIDGE
                    + self.kappa[0] * self.diag_a[mm]
                    + self.kappa[1] * self.diag_c[ii];
            }
        }
    }
}

/// Rows of a difference operator of `len` coefficients on a chain of `n` nodes.
fn diff_rows(n: usize, len: usize) -> usize {
    (n + 1).saturating_sub(len)
}

/// `diag(DᵀD)` of a difference operator on a chain of `n` nodes.
fn diff_diag(n: usize, coefs: &[f64]) -> Vec<f64> {
    let mut d = vec![0.0; n];
    for k in 0..diff_rows(n, coefs.len()) {
        for (t, c) in coefs.iter().enumerate() {
            d[k + t] += c * c;
        }
    }
    d
}

/// `t = D_a x`: row `k` of each bin's chain at `t[k * i + ii]`.
#[inline(always)]
fn diff_along(m: usize, i: usize, coefs: &[f64], x: &[f64], t: &mut [f64]) {
    for k in 0..diff_rows(m, coefs.len()) {
        let row = &mut t[k * i..(k + 1) * i];
        row.fill(0.0);
        for (s, &c) in coefs.iter().enumerate() {
            let src = &x[(k + s) * i..(k + s + 1) * i];
            for (r, &v) in row.iter_mut().zip(src) {
                *r += c * v;
            }
        }
    }
}

/// `out += κ D_aᵀ t`.
#[inline(always)]
fn diff_along_transpose_add(
    m: usize,
    i: usize,
    coefs: &[f64],
    kappa: f64,
    t: &[f64],
    out: &mut [f64],
) {
    for k in 0..diff_rows(m, coefs.len()) {
        let row = &t[k * i..(k + 1) * i];
        for (s, &c) in coefs.iter().enumerate() {
            let dst = &mut out[(k + s) * i..(k + s + 1) * i];
            let w = kappa * c;
            for (d, &v) in dst.iter_mut().zip(row) {
                *d += w * v;
            }
        }
    }
}

/// `t = D_c x`: row `k` of ping `mm`'s chain at `t[mm * i + k]`. Coefficient by coefficient
/// over the whole row, so the inner loop is a vector `axpy`.
#[inline(always)]
fn diff_across(m: usize, i: usize, coefs: &[f64], x: &[f64], t: &mut [f64]) {
    let rows = diff_rows(i, coefs.len());
    if rows == 0 {
        return;
    }
    for mm in 0..m {
        let (src, dst) = (&x[mm * i..(mm + 1) * i], &mut t[mm * i..mm * i + rows]);
        dst.fill(0.0);
        for (s, &c) in coefs.iter().enumerate() {
            for (d, &v) in dst.iter_mut().zip(&src[s..s + rows]) {
                *d += c * v;
            }
        }
    }
}

/// `out += κ D_cᵀ t`.
#[inline(always)]
fn diff_across_transpose_add(
    m: usize,
    i: usize,
    coefs: &[f64],
    kappa: f64,
    t: &[f64],
    out: &mut [f64],
) {
    let rows = diff_rows(i, coefs.len());
    if rows == 0 {
        return;
    }
    for mm in 0..m {
        let (src, dst) = (&t[mm * i..mm * i + rows], &mut out[mm * i..(mm + 1) * i]);
        for (s, &c) in coefs.iter().enumerate() {
            let w = kappa * c;
            for (d, &v) in dst[s..s + rows].iter_mut().zip(src) {
                *d += w * v;
            }
        }
    }
}

/// Work buffers of one CG solve, each the grid's size.
struct CgWork {
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    ap: Vec<f64>,
    t: Vec<f64>,
    /// `1 / diag(A)`.
    inv_diag: Vec<f64>,
}

impl CgWork {
    fn new(n: usize) -> Self {
        Self {
            r: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            ap: vec![0.0; n],
            t: vec![0.0; n],
            inv_diag: vec![0.0; n],
        }
    }

    /// The Jacobi preconditioner: `z = r / diag(A)`.
    #[inline(always)]
    fn precondition(&mut self) {
        for ((z, &r), &m) in self.z.iter_mut().zip(&self.r).zip(&self.inv_diag) {
            *z = r * m;
        }
    }
}

/// Solves `A x = b` by Jacobi-preconditioned conjugate gradients from the `x` given; stops at a
/// relative residual `tol` or after `CG_MAX_ITERS`. Returns the iterations run.
#[inline(always)]
fn pcg(op: &Operator, b: &[f64], x: &mut [f64], tol: f64, w: &mut CgWork) -> usize {
    op.apply(x, &mut w.r, &mut w.t);
    for (r, &bv) in w.r.iter_mut().zip(b) {
        *r = bv - *r;
    }
    let b_norm = dot(b, b).sqrt();
    if b_norm == 0.0 {
        x.fill(0.0);
        return 0;
    }
    w.precondition();
    w.p.copy_from_slice(&w.z);
    let mut rz = dot(&w.r, &w.z);
    for it in 0..CG_MAX_ITERS {
        if dot(&w.r, &w.r).sqrt() <= tol * b_norm {
            return it;
        }
        op.apply(&w.p, &mut w.ap, &mut w.t);
        let pap = dot(&w.p, &w.ap);
        // A direction without positive curvature (round-off at convergence, or NaN): stop.
        if pap.is_nan() || pap <= 0.0 {
            return it;
        }
        let alpha = rz / pap;
        for ((xv, &p), (r, &ap)) in x.iter_mut().zip(&w.p).zip(w.r.iter_mut().zip(&w.ap)) {
            *xv += alpha * p;
            *r -= alpha * ap;
        }
        w.precondition();
        let rz_new = dot(&w.r, &w.z);
        let beta = rz_new / rz;
        rz = rz_new;
        for (p, &z) in w.p.iter_mut().zip(&w.z) {
            *p = z + beta * *p;
        }
    }
    CG_MAX_ITERS
}

/// The posterior mean of a first-order field (the `Gradient` prior) with a data precision
/// `t` per cell: solves `(diag(t) + κ_a D_aᵀD_a + κ_c D_cᵀD_c + ε I) d = rhs` by the detail
/// field's Jacobi-preconditioned CG, from `d = 0`, to a relative residual `tol`. Returns `d`,
/// `diag(A)` (its inverse is each cell's conditional variance) and the CG iterations. The
/// solve of `local` (one per round of its verdicts).
pub(super) fn gradient_field_mean(
    m: usize,
    i: usize,
    t: Vec<f64>,
    kappa: [f64; 2],
    rhs: &[f64],
    tol: f64,
) -> (Vec<f64>, Vec<f64>, usize) {
    let n = m * i;
    let coefs = DetailPrior::Gradient.coefs();
    let op = Operator {
        m,
        i,
        o: t,
        tau: 1.0,
        kappa,
        coefs,
        diag_a: diff_diag(m, coefs),
        diag_c: diff_diag(i, coefs),
    };
    let mut work = CgWork::new(n);
    let mut diag = vec![0.0; n];
    op.diagonal(&mut diag);
    for (inv, &dv) in work.inv_diag.iter_mut().zip(&diag) {
        *inv = 1.0 / dv;
    }
    let mut d = vec![0.0; n];
    let iters = pcg(&op, rhs, &mut d, tol, &mut work);
    (d, diag, iters)
}

/// The detail field's posterior `q(d)` and its precisions `κ`, kept across the iterations of
/// the low-rank fit (every buffer allocated here, none in `update`).
pub(super) struct DetailState {
    op: Operator,
    /// `rank(D_aᵀD_a + D_cᵀD_c)`: the cells less the null space of the differences (the
    /// constants for first differences; 1, u, v, uv for second differences).
    rank: f64,
    /// `d̄`, row-major.
    d: Vec<f64>,
    rhs: Vec<f64>,
    work: CgWork,
    /// Fixed Rademacher probes and their warm-started solutions `A⁻¹ z`.
    probes: Vec<Vec<f64>>,
    sols: Vec<Vec<f64>>,
    dz: Vec<f64>,
    dw: Vec<f64>,
    /// Whether `κ` has been set from a first solve.
    started: bool,
}

impl DetailState {
    /// A zero detail field on an `m x i` grid with the mask `mask` (row-major).
    pub(super) fn new(m: usize, i: usize, mask: &[bool], order: DetailPrior, seed: u64) -> Self {
        let n = m * i;
        let mut rng = StdRng::seed_from_u64(seed);
        let probes = (0..N_PROBES)
            .map(|_| {
                (0..n)
                    .map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 })
                    .collect()
            })
            .collect();
        Self {
            op: Operator::new(m, i, mask, order),
            rank: {
                let null = match order {
                    DetailPrior::Gradient => 1,
                    DetailPrior::Curvature => m.min(2) * i.min(2),
                };
                n.saturating_sub(null) as f64
            },
            d: vec![0.0; n],
            rhs: vec![0.0; n],
            work: CgWork::new(n),
            probes,
            sols: vec![vec![0.0; n]; N_PROBES],
            dz: vec![0.0; n],
            dw: vec![0.0; n],
            started: false,
        }
    }

    /// `d̄`, row-major.
    pub(super) fn mean(&self) -> &[f64] {
        &self.d
    }

    vectorized!(
        DetailState,
        /// One VB step of `q(d)` and `κ` given the target `t = y − ⟨x⟩ − ⟨s⟩` (row-major, read
        /// only on the mask) and the noise precision `τ`. Returns `tr(O Σ_d) = Σ_Ω Var d` for
        /// the noise update. The CG solves run on the best vector instructions of this CPU, as
        /// `vb`'s passes do.
        pub(super) fn update(&mut self, target: &'a [f64], tau: f64) -> f64 => update_pass
    );

    #[inline(always)]
    fn update_pass(&mut self, target: &[f64], tau: f64) -> f64 {
        let (m, i) = (self.op.m, self.op.i);
        if !self.started {
            // The start of κ: weak (a smoother of a fraction of a cell), so that d first
            // follows the residual and the κ updates then tighten it.
            self.op.kappa = [KAPPA_START * tau; 2];
            self.started = true;
        }
        self.op.tau = tau;
        self.op.diagonal(&mut self.work.inv_diag);
        for v in self.work.inv_diag.iter_mut() {
            *v = 1.0 / *v;
        }
        for ((r, &o), &t) in self.rhs.iter_mut().zip(&self.op.o).zip(target) {
            *r = if o > 0.0 { tau * t } else { 0.0 };
        }
        pcg(&self.op, &self.rhs, &mut self.d, CG_TOL, &mut self.work);
        // The traces, from the probes (Hutchinson: E[zᵀ B A⁻¹ z] = tr(B A⁻¹)).
        let coefs = self.op.coefs;
        let rows_a = diff_rows(m, coefs.len()) * i;
        let (mut tr_o, mut tr_dir) = (0.0, [0.0; 2]);
        for (z, w) in self.probes.iter().zip(self.sols.iter_mut()) {
            pcg(&self.op, z, w, CG_TOL_PROBE, &mut self.work);
            tr_o += dot3(z, w, &self.op.o);
            diff_along(m, i, coefs, z, &mut self.dz);
            diff_along(m, i, coefs, w, &mut self.dw);
            tr_dir[0] += dot(&self.dz[..rows_a], &self.dw[..rows_a]);
            diff_across(m, i, coefs, z, &mut self.dz);
            diff_across(m, i, coefs, w, &mut self.dw);
            tr_dir[1] += across_dot(m, i, coefs.len(), &self.dz, &self.dw);
        }
        let p = N_PROBES as f64;
        let tr_o = (tr_o / p).max(0.0);
        // κ along and across track.
        diff_along(m, i, coefs, &self.d, &mut self.dz);
        let q_a = dot(&self.dz[..rows_a], &self.dz[..rows_a]);
        diff_across(m, i, coefs, &self.d, &mut self.dz);
        let q_c = across_dot(m, i, coefs.len(), &self.dz, &self.dz);
        // One κ for both directions. With a κ per direction and the shape `rank(D_dir)/2` each,
        // the prior's degrees of freedom are counted twice (each direction's rank is about the
        // number of cells), and the update doubles κ every iteration until d = 0 (measured on
        // the evaluation's rough scenes: κ from 270 to 6e9 in 30 sweeps).
        let tr = ((tr_dir[0] + tr_dir[1]) / p).max(0.0);
        let k = (HYPER0 + 0.5 * self.rank) / (HYPER0 + 0.5 * (q_a + q_c + tr));
        let k = if k.is_finite() {
            k.min(KAPPA_MAX * tau)
        } else {
            KAPPA_MAX * tau
        };
        self.op.kappa = [k; 2];
        tr_o
    }

    /// `Var d` per cell, row-major: Hutchinson's diagonal estimate from the probes' last
    /// solutions, never below the exact lower bound `1 / A_jj`.
    pub(super) fn variance(&mut self) -> Vec<f64> {
        self.op.diagonal(&mut self.work.inv_diag);
        (0..self.d.len())
            .map(|k| {
                let est = self
                    .probes
                    .iter()
                    .zip(&self.sols)
                    .map(|(z, w)| z[k] * w[k])
                    .sum::<f64>()
                    / N_PROBES as f64;
                let v = est.max(1.0 / self.work.inv_diag[k]);
                if v.is_finite() { v } else { 0.0 }
            })
            .collect()
    }

    /// The detail precisions along and across track.
    #[cfg(test)]
    fn kappa(&self) -> [f64; 2] {
        self.op.kappa
    }
}

/// `Σ a·b` over the valid rows of an across-track difference.
#[inline(always)]
fn across_dot(m: usize, i: usize, len: usize, a: &[f64], b: &[f64]) -> f64 {
    let rows = diff_rows(i, len);
    (0..m)
        .map(|mm| dot(&a[mm * i..mm * i + rows], &b[mm * i..mm * i + rows]))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dense matrix of the operator, column by column.
    fn dense(op: &Operator) -> Vec<Vec<f64>> {
        let n = op.m * op.i;
        let (mut e, mut col, mut t) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        (0..n)
            .map(|j| {
                e.fill(0.0);
                e[j] = 1.0;
                op.apply(&e, &mut col, &mut t);
                col.clone()
            })
            .collect()
    }

    /// Inverse of a small symmetric positive-definite matrix by Gauss-Jordan.
    fn inverse(a: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let n = a.len();
        let mut w: Vec<Vec<f64>> = a.to_vec();
        let mut inv: Vec<Vec<f64>> = (0..n)
            .map(|r| (0..n).map(|c| f64::from(u8::from(r == c))).collect())
            .collect();
        for p in 0..n {
            let d = w[p][p];
            for c in 0..n {
                w[p][c] /= d;
                inv[p][c] /= d;
            }
            for r in 0..n {
                if r != p {
                    let f = w[r][p];
                    for c in 0..n {
                        w[r][c] -= f * w[p][c];
                        inv[r][c] -= f * inv[p][c];
                    }
                }
            }
        }
        inv
    }

    fn operator(m: usize, i: usize, order: DetailPrior, seed: u64) -> Operator {
        let mut rng = StdRng::seed_from_u64(seed);
        let mask: Vec<bool> = (0..m * i).map(|_| rng.random::<f64>() < 0.8).collect();
        let mut op = Operator::new(m, i, &mask, order);
        op.tau = 3.0;
        op.kappa = [0.7, 2.0];
        op
    }

    /// The operator is symmetric positive definite, its diagonal is `diagonal`'s, and CG solves
    /// it to its tolerance.
    #[track_caller]
    fn check_operator(m: usize, i: usize, order: DetailPrior) {
        let op = operator(m, i, order, (m * 31 + i) as u64);
        let n = m * i;
        let a = dense(&op);
        let mut diag = vec![0.0; n];
        op.diagonal(&mut diag);
        for (r, row) in a.iter().enumerate() {
            assert!((row[r] - diag[r]).abs() <= 1e-12 * diag[r], "diagonal {r}");
            for (c, v) in row.iter().enumerate() {
                assert!((v - a[c][r]).abs() <= 1e-12, "symmetric ({r}, {c})");
            }
        }
        let mut rng = StdRng::seed_from_u64(1);
        let b: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
        let mut x = vec![0.0; n];
        let mut w = CgWork::new(n);
        for (v, d) in w.inv_diag.iter_mut().zip(&diag) {
            *v = 1.0 / d;
        }
        pcg(&op, &b, &mut x, 1e-10, &mut w);
        let inv = inverse(&a);
        for r in 0..n {
            let want: f64 = (0..n).map(|c| inv[r][c] * b[c]).sum();
            assert!(
                (x[r] - want).abs() <= 1e-7 * (1.0 + want.abs()),
                "solution {r}"
            );
        }
        // Positive definite: the inverse's diagonal is positive and at least 1 / A_jj.
        for r in 0..n {
            assert!(inv[r][r] >= (1.0 - 1e-9) / diag[r], "inverse diagonal {r}");
        }
    }

    #[test]
    fn operator_is_spd_and_cg_solves_it() {
        for order in [DetailPrior::Gradient, DetailPrior::Curvature] {
            for (m, i) in [(1, 1), (1, 5), (4, 1), (3, 3), (7, 5), (6, 9)] {
                check_operator(m, i, order);
            }
        }
    }

    /// Hutchinson's traces with the fit's probes are within a few per cent of the exact ones
    /// on a grid of a realistic number of cells per probe correlation length.
    #[test]
    fn hutchinson_traces_are_close_to_exact() {
        let (m, i) = (36, 30);
        let n = m * i;
        for order in [DetailPrior::Gradient, DetailPrior::Curvature] {
            let op = operator(m, i, order, 9);
            let inv = inverse(&dense(&op));
            let exact: f64 = (0..n).map(|k| op.o[k] * inv[k][k]).sum();
            let mut rng = StdRng::seed_from_u64(0x5eed);
            let mut w = CgWork::new(n);
            op.diagonal(&mut w.inv_diag);
            for v in w.inv_diag.iter_mut() {
                *v = 1.0 / *v;
            }
            let mut est = 0.0;
            for _ in 0..N_PROBES {
                let z: Vec<f64> = (0..n)
                    .map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 })
                    .collect();
                let mut x = vec![0.0; n];
                pcg(&op, &z, &mut x, CG_TOL_PROBE, &mut w);
                est += (0..n).map(|k| op.o[k] * z[k] * x[k]).sum::<f64>() / N_PROBES as f64;
            }
            let rel = (est - exact).abs() / exact;
            assert!(rel < 0.1, "{order:?}: tr(O Σ) {est} vs exact {exact}");
        }
    }

    /// A smooth-plus-rough field with noise, the noise precision known: repeated steps recover
    /// the field well below the noise, with finite precisions and positive variances, and the
    /// cells off the mask never matter.
    #[test]
    fn planted_field_is_recovered_below_the_noise() {
        let (m, i) = (60, 50);
        let n = m * i;
        let mut rng = StdRng::seed_from_u64(4);
        let truth: Vec<f64> = (0..n)
            .map(|k| {
                let (u, v) = ((k / i) as f64, (k % i) as f64);
                0.5 * (u / 4.0).sin() * (v / 5.0).cos() + 0.3 * ((u + v) / 3.0).sin()
            })
            .collect();
        let sigma = 0.05;
        let mask: Vec<bool> = (0..n).map(|_| rng.random::<f64>() < 0.85).collect();
        let target: Vec<f64> = (0..n)
            .map(|k| truth[k] + sigma * (rng.random::<f64>() - 0.5) * 12f64.sqrt())
            .collect();
        let junk: Vec<f64> = (0..n)
            .map(|k| if mask[k] { target[k] } else { 1e6 })
            .collect();
        for order in [DetailPrior::Gradient, DetailPrior::Curvature] {
            let run = |t: &[f64]| {
                let mut st = DetailState::new(m, i, &mask, order, 1);
                for _ in 0..30 {
                    st.update(t, 1.0 / (sigma * sigma));
                }
                st
            };
            let mut st = run(&target);
            let rmse = ((0..n)
                .map(|k| (st.mean()[k] - truth[k]).powi(2))
                .sum::<f64>()
                / n as f64)
                .sqrt();
            // Measured: 0.76 sigma (gradient) on all cells, holes included; the raw data are
            // 1 sigma off on the observed cells alone.
            eprintln!("{order:?}: rmse {rmse:.4} at noise {sigma}");
            assert!(rmse < 0.8 * sigma, "{order:?}: rmse {rmse}");
            assert!(st.kappa().iter().all(|k| k.is_finite() && *k > 0.0));
            let var = st.variance();
            assert!(var.iter().all(|&v| v.is_finite() && v > 0.0));
            assert_eq!(
                run(&junk).mean(),
                st.mean(),
                "{order:?}: masked cells matter"
            );
        }
    }
}
