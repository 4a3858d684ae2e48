//! Dense kernels on the small `R x R` matrices of one factor row (R is the CP rank, at most a
//! few dozen): packed symmetric storage, Cholesky factorisation, inverse and solve.
//!
//! At these sizes a plain loop beats a general blocked routine and never allocates; the large
//! products of an iteration go through faer's GEMM instead (see `vb/factors.rs`). The factor
//! rows of modes 1 and 2 (hundreds per iteration) are solved `BATCH` at a time, one system per
//! vector lane (`RowBatch`, `batch_cholesky_solve`): one system alone is a chain of short
//! dependent dot products, so most of its time went in latency.

use super::lanes::dot;

/// Number of entries of a packed symmetric `r x r` matrix (upper triangle, row by row).
pub(crate) fn packed_len(r: usize) -> usize {
    r * (r + 1) / 2
}

/// Factorises the symmetric positive-definite row-major `a` (`r x r`) in place into its lower
/// Cholesky factor. A pivot that is not positive (round-off on a nearly singular matrix) is
/// replaced by a tiny positive value relative to the diagonal; returns how many were.
#[inline(always)]
pub(crate) fn cholesky_in_place(r: usize, a: &mut [f64]) -> usize {
    let scale = (0..r)
        .map(|k| a[k * r + k].abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    let tiny = scale * 1e-13;
    let mut repaired = 0;
    for j in 0..r {
        let row_j = j * r..j * r + j;
        let mut d = a[j * r + j] - dot(&a[row_j.clone()], &a[row_j.clone()]);
        if d.is_nan() || d <= tiny {
            d = tiny;
            repaired += 1;
        }
        let l = d.sqrt();
        a[j * r + j] = l;
        for i in j + 1..r {
            let s = a[i * r + j] - dot(&a[i * r..i * r + j], &a[row_j.clone()]);
            a[i * r + j] = s / l;
        }
        for i in 0..j {
            a[i * r + j] = 0.0;
        }
    }
    repaired
}

/// Solves `L L^T x = b` in place for the lower Cholesky factor `l` (row-major `r x r`).
#[inline(always)]
pub(crate) fn cholesky_solve_in_place(r: usize, l: &[f64], b: &mut [f64]) {
    for i in 0..r {
        b[i] = (b[i] - dot(&l[i * r..i * r + i], &b[..i])) / l[i * r + i];
    }
    for i in (0..r).rev() {
        let mut s = b[i];
        for k in i + 1..r {
            s -= l[k * r + i] * b[k];
        }
        b[i] = s / l[i * r + i];
    }
}

/// Writes `(L L^T)^-1` into row-major `inv` from the lower Cholesky factor `l`, using `work`
/// (length `r * r`) for `W = L^-1`. Both steps run along rows, so every inner loop is a
/// contiguous `axpy`: row `i` of `W` is `(e_i - Σ_{k<i} L_ik W_k) / L_ii`, and `Wᵀ W` is the
/// sum over `k` of the outer products of the rows `W_k`.
#[inline(always)]
pub(crate) fn cholesky_inverse_in_place(r: usize, l: &[f64], work: &mut [f64], inv: &mut [f64]) {
    let work = &mut work[..r * r];
    work.fill(0.0);
    for i in 0..r {
        let (done, rest) = work.split_at_mut(i * r);
        let row = &mut rest[..r];
        row[i] = 1.0;
        for (k, &lik) in l[i * r..i * r + i].iter().enumerate() {
            for (x, &w) in row[..=k].iter_mut().zip(&done[k * r..=k * r + k]) {
                *x -= lik * w;
            }
        }
        let d = 1.0 / l[i * r + i];
        for x in &mut row[..=i] {
            *x *= d;
        }
    }
    let inv = &mut inv[..r * r];
    inv.fill(0.0);
    for k in 0..r {
        let wk = &work[k * r..=k * r + k];
        for (a, &wa) in wk.iter().enumerate() {
            for (x, &w) in inv[a * r + a..=a * r + k].iter_mut().zip(&wk[a..]) {
                *x += wa * w;
            }
        }
    }
    for a in 0..r {
        for b in a + 1..r {
            inv[b * r + a] = inv[a * r + b];
        }
    }
}

/// Systems solved side by side by the batched kernels (`batch_cholesky_solve`): one lane each.
pub(crate) const BATCH: usize = 4;

/// One entry of `BATCH` systems, lane `l` belonging to system `l`.
pub(crate) type Lanes = [f64; BATCH];

/// `x -= a * b`, lane by lane.
#[inline(always)]
fn sub_mul(x: &mut Lanes, a: &Lanes, b: &Lanes) {
    for l in 0..BATCH {
        x[l] -= a[l] * b[l];
    }
}

/// `x += a * b`, lane by lane.
#[inline(always)]
fn add_mul(x: &mut Lanes, a: &Lanes, b: &Lanes) {
    for l in 0..BATCH {
        x[l] += a[l] * b[l];
    }
}

/// `x *= a`, lane by lane.
#[inline(always)]
fn mul_by(x: &mut Lanes, a: &Lanes) {
    for l in 0..BATCH {
        x[l] *= a[l];
    }
}

/// For `BATCH` symmetric positive-definite systems at once, stored lane-interleaved (entry
/// `(i, j)` of system `l` is `a[i * r + j][l]`, row-major, only the lower triangle read):
/// factorises `a` in place into its lower Cholesky factor (repairing pivots as
/// `cholesky_in_place` does), writes the inverse into `inv` (full, symmetric) with `work`
/// as scratch for `L^-1`, and overwrites `b` with the solution of `a x = b`.
///
/// The same arithmetic as the one-system kernels, but every operation acts on one entry of
/// all the systems, so it is one vector instruction with no horizontal sum, and the loops
/// are ordered so that consecutive updates are independent (the right-looking Cholesky, the
/// column-oriented triangular solves): one small system at a time is latency-bound. `r` is at
/// most 64 (the rank's cap, `CleanParams::init_rank`).
#[inline(always)]
pub(crate) fn batch_cholesky_solve(
    r: usize,
    a: &mut [Lanes],
    b: &mut [Lanes],
    work: &mut [Lanes],
    inv: &mut [Lanes],
) {
    let (a, b, work, inv) = (
        &mut a[..r * r],
        &mut b[..r],
        &mut work[..r * r],
        &mut inv[..r * r],
    );
    // The reciprocal pivots, for the substitutions and the inverse.
    let mut recip = [[0.0; BATCH]; 64];
    let recip = &mut recip[..r];
    batch_cholesky(r, a, recip);
    batch_substitute(r, a, recip, b);
    batch_inverse(r, a, recip, work, inv);
}

/// The right-looking Cholesky factorisation of the lane-interleaved `a` (`r x r`) in place,
/// with `cholesky_in_place`'s pivot repair; the reciprocal pivots go to `recip`.
#[inline(always)]
fn batch_cholesky(r: usize, a: &mut [Lanes], recip: &mut [Lanes]) {
    let mut tiny = [0.0; BATCH];
    for k in 0..r {
        for l in 0..BATCH {
            tiny[l] = f64::max(tiny[l], a[k * r + k][l].abs());
        }
    }
    for t in &mut tiny {
        *t = t.max(1e-300) * 1e-13;
    }
    for j in 0..r {
        let mut d = a[j * r + j];
        for l in 0..BATCH {
            if d[l].is_nan() || d[l] <= tiny[l] {
                d[l] = tiny[l];
            }
            d[l] = d[l].sqrt();
            recip[j][l] = 1.0 / d[l];
        }
        a[j * r + j] = d;
        for i in j + 1..r {
            mul_by(&mut a[i * r + j], &recip[j]);
        }
        for i in j + 1..r {
            let lij = a[i * r + j];
            for k in j + 1..=i {
                let lkj = a[k * r + j];
                sub_mul(&mut a[i * r + k], &lij, &lkj);
            }
        }
    }
}

/// Solves `L Lᵀ x = b` in place for the factor `l` of `batch_cholesky` and its reciprocal
/// pivots: forward and backward substitution, column by column.
#[inline(always)]
fn batch_substitute(r: usize, l: &[Lanes], recip: &[Lanes], b: &mut [Lanes]) {
    for k in 0..r {
        mul_by(&mut b[k], &recip[k]);
        let bk = b[k];
        for i in k + 1..r {
            sub_mul(&mut b[i], &l[i * r + k], &bk);
        }
    }
    for i in (0..r).rev() {
        mul_by(&mut b[i], &recip[i]);
        let bi = b[i];
        for k in 0..i {
            sub_mul(&mut b[k], &l[i * r + k], &bi);
        }
    }
}

/// `(L Lᵀ)⁻¹` into `inv` (full, symmetric) for the factor `l` of `batch_cholesky`: `W = L⁻¹`
/// row by row into `work`, `(e_i − Σ_{k<i} L_ik W_k) / L_ii`, then `inv = Wᵀ W`.
#[inline(always)]
fn batch_inverse(r: usize, l: &[Lanes], recip: &[Lanes], work: &mut [Lanes], inv: &mut [Lanes]) {
    for i in 0..r {
        let (done, rest) = work.split_at_mut(i * r);
        let row = &mut rest[..r];
        row[..=i].fill([0.0; BATCH]);
        row[i] = [1.0; BATCH];
        for k in 0..i {
            let lik = l[i * r + k];
            for (x, w) in row[..=k].iter_mut().zip(&done[k * r..=k * r + k]) {
                sub_mul(x, &lik, w);
            }
        }
        for x in &mut row[..=i] {
            mul_by(x, &recip[i]);
        }
    }
    inv.fill([0.0; BATCH]);
    for k in 0..r {
        let wk = &work[k * r..=k * r + k];
        for (p, wa) in wk.iter().enumerate() {
            for (x, w) in inv[p * r + p..=p * r + k].iter_mut().zip(&wk[p..]) {
                add_mul(x, wa, w);
            }
        }
    }
    for p in 0..r {
        for q in p + 1..r {
            inv[q * r + p] = inv[p * r + q];
        }
    }
}

/// `BATCH` factor rows' systems, lane-interleaved for `batch_cholesky_solve`, with room for
/// rank `r_max`: load each lane's precision and right-hand side, solve, read each lane's mean
/// and covariance.
pub(crate) struct RowBatch {
    prec: Vec<Lanes>,
    rhs: Vec<Lanes>,
    work: Vec<Lanes>,
    inv: Vec<Lanes>,
}

impl RowBatch {
    pub(crate) fn new(r_max: usize) -> Self {
        let zeros = |n: usize| vec![[0.0; BATCH]; n];
        Self {
            prec: zeros(r_max * r_max),
            rhs: zeros(r_max),
            work: zeros(r_max * r_max),
            inv: zeros(r_max * r_max),
        }
    }

    /// Lane `l`'s precision: the packed symmetric `g` (upper triangle, row by row), weighted
    /// entry by entry by the packed `w` if given, plus `diag` on the diagonal.
    #[inline(always)]
    pub(crate) fn load_precision(
        &mut self,
        l: usize,
        r: usize,
        g: &[f64],
        w: Option<&[f64]>,
        diag: &[f64],
    ) {
        let mut k = 0;
        for (a, &da) in diag[..r].iter().enumerate() {
            for b in a..r {
                let v = match w {
                    Some(w) => g[k] * w[k],
                    None => g[k],
                };
                self.prec[a * r + b][l] = v;
                self.prec[b * r + a][l] = v;
                k += 1;
            }
            self.prec[a * r + a][l] += da;
        }
    }

    /// Lane `l`'s right-hand side, entry `a`.
    #[inline(always)]
    pub(crate) fn set_rhs(&mut self, l: usize, a: usize, v: f64) {
        self.rhs[a][l] = v;
    }

    /// Solves every lane (`batch_cholesky_solve`).
    #[inline(always)]
    pub(crate) fn solve(&mut self, r: usize) {
        batch_cholesky_solve(
            r,
            &mut self.prec,
            &mut self.rhs,
            &mut self.work,
            &mut self.inv,
        );
    }

    /// Lane `l`'s solution, entry `a`.
    #[inline(always)]
    pub(crate) fn mean(&self, l: usize, a: usize) -> f64 {
        self.rhs[a][l]
    }

    /// Lane `l`'s inverse precision into the row-major `r x r` `out`.
    #[inline(always)]
    pub(crate) fn covariance_into(&self, l: usize, r: usize, out: &mut [f64]) {
        for (o, v) in out[..r * r].iter_mut().zip(&self.inv) {
            *o = v[l];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng, rngs::StdRng};

    #[test]
    fn inverse_and_solve_agree_with_the_matrix() {
        let mut rng = StdRng::seed_from_u64(0);
        for r in [1, 2, 5, 17, 32] {
            // A = B B^T + r I is well conditioned and SPD.
            let b: Vec<f64> = (0..r * r).map(|_| rng.random::<f64>() - 0.5).collect();
            let mut a = vec![0.0; r * r];
            for i in 0..r {
                for j in 0..r {
                    a[i * r + j] = (0..r).map(|k| b[i * r + k] * b[j * r + k]).sum::<f64>()
                        + if i == j { r as f64 } else { 0.0 };
                }
            }
            let mut l = a.clone();
            assert_eq!(cholesky_in_place(r, &mut l), 0);
            let mut work = vec![0.0; r * r];
            let mut inv = vec![0.0; r * r];
            cholesky_inverse_in_place(r, &l, &mut work, &mut inv);
            let tol = 1e-12 * r as f64;
            for i in 0..r {
                for j in 0..r {
                    let e: f64 = (0..r).map(|k| a[i * r + k] * inv[k * r + j]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((e - want).abs() < tol, "r = {r}");
                }
            }
            let rhs: Vec<f64> = (0..r).map(|k| k as f64 - 1.0).collect();
            let mut x = rhs.clone();
            cholesky_solve_in_place(r, &l, &mut x);
            for i in 0..r {
                let ax: f64 = (0..r).map(|k| a[i * r + k] * x[k]).sum();
                assert!((ax - rhs[i]).abs() < tol * 10.0);
            }
        }
    }

    #[test]
    fn batched_kernel_agrees_with_the_one_system_kernels() {
        let mut rng = StdRng::seed_from_u64(1);
        for r in [1, 3, 16, 23] {
            let systems: Vec<Vec<f64>> = (0..BATCH)
                .map(|l| {
                    let b: Vec<f64> = (0..r * r).map(|_| rng.random::<f64>() - 0.5).collect();
                    let mut a = vec![0.0; r * r];
                    for i in 0..r {
                        for j in 0..r {
                            a[i * r + j] = (0..r).map(|k| b[i * r + k] * b[j * r + k]).sum();
                        }
                        // Lane 3 is singular (rank r - 1 at most), the others well conditioned.
                        a[i * r + i] += if l == 3 { 0.0 } else { 0.5 * r as f64 };
                    }
                    if l == 3 && r > 1 {
                        for j in 0..r {
                            a[(r - 1) * r + j] = a[j];
                            a[j * r + r - 1] = a[j];
                        }
                        a[(r - 1) * r + r - 1] = a[0];
                    }
                    a
                })
                .collect();
            let rhs: Vec<Vec<f64>> = (0..BATCH)
                .map(|_| (0..r).map(|_| rng.random::<f64>() - 0.5).collect())
                .collect();
            let mut a_b = vec![[0.0; BATCH]; r * r];
            let mut b_b = vec![[0.0; BATCH]; r];
            for l in 0..BATCH {
                for k in 0..r * r {
                    a_b[k][l] = systems[l][k];
                }
                for k in 0..r {
                    b_b[k][l] = rhs[l][k];
                }
            }
            let (mut work, mut inv) = (vec![[0.0; BATCH]; r * r], vec![[0.0; BATCH]; r * r]);
            batch_cholesky_solve(r, &mut a_b, &mut b_b, &mut work, &mut inv);
            for l in 0..BATCH {
                let mut lf = systems[l].clone();
                cholesky_in_place(r, &mut lf);
                let (mut w1, mut inv1) = (vec![0.0; r * r], vec![0.0; r * r]);
                cholesky_inverse_in_place(r, &lf, &mut w1, &mut inv1);
                let mut x1 = rhs[l].clone();
                cholesky_solve_in_place(r, &lf, &mut x1);
                // Relative to the largest entry: the singular lane's inverse is huge.
                let big = inv1.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for k in 0..r * r {
                    assert!(inv[k][l].is_finite());
                    assert!((inv[k][l] - inv1[k]).abs() <= 1e-9 * big, "r {r} lane {l}");
                    if k / r >= k % r {
                        assert!((a_b[k][l] - lf[k]).abs() <= 1e-9 * big.sqrt());
                    }
                }
                let xbig = x1.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for k in 0..r {
                    assert!((b_b[k][l] - x1[k]).abs() <= 1e-9 * xbig, "r {r} lane {l}");
                }
            }
        }
    }

    /// `RowBatch` from packed, weighted precisions, reused at a smaller rank after a larger
    /// one (as after a prune): each lane's mean and covariance are the one-system kernels'.
    #[test]
    fn row_batch_loads_solves_and_is_reused_at_a_smaller_rank() {
        let mut rng = StdRng::seed_from_u64(2);
        let mut batch = RowBatch::new(9);
        for r in [9, 4, 1, 6] {
            let p = packed_len(r);
            let mut want = Vec::new();
            for l in 0..BATCH {
                // A packed Gram matrix plus a positive diagonal, weighted entry by entry.
                let b: Vec<f64> = (0..r * r).map(|_| rng.random::<f64>() - 0.5).collect();
                let (mut g, mut full) = (Vec::with_capacity(p), vec![0.0; r * r]);
                let w: Vec<f64> = (0..p).map(|_| 0.5 + rng.random::<f64>()).collect();
                for a in 0..r {
                    for c in a..r {
                        let v: f64 = (0..r).map(|k| b[a * r + k] * b[c * r + k]).sum();
                        let wv = v * w[g.len()];
                        g.push(v);
                        full[a * r + c] = wv;
                        full[c * r + a] = wv;
                    }
                }
                let diag: Vec<f64> = (0..r).map(|a| 1.0 + a as f64).collect();
                for a in 0..r {
                    full[a * r + a] += diag[a];
                }
                batch.load_precision(l, r, &g, Some(&w), &diag);
                let rhs: Vec<f64> = (0..r).map(|_| rng.random::<f64>()).collect();
                for (a, &v) in rhs.iter().enumerate() {
                    batch.set_rhs(l, a, v);
                }
                let mut lf = full;
                cholesky_in_place(r, &mut lf);
                let (mut work, mut inv) = (vec![0.0; r * r], vec![0.0; r * r]);
                cholesky_inverse_in_place(r, &lf, &mut work, &mut inv);
                let mut x = rhs;
                cholesky_solve_in_place(r, &lf, &mut x);
                want.push((x, inv));
            }
            batch.solve(r);
            for (l, (x, inv)) in want.iter().enumerate() {
                for (a, &xa) in x.iter().enumerate() {
                    assert!((batch.mean(l, a) - xa).abs() < 1e-10, "r {r} lane {l}");
                }
                let mut cov = vec![f64::NAN; r * r];
                batch.covariance_into(l, r, &mut cov);
                for (c, v) in cov.iter().zip(inv) {
                    assert!((c - v).abs() < 1e-10, "r {r} lane {l}");
                }
            }
        }
    }

    #[test]
    fn singular_matrix_is_repaired_not_nan() {
        let mut a = vec![1.0, 1.0, 1.0, 1.0];
        let repaired = cholesky_in_place(2, &mut a);
        assert_eq!(repaired, 1);
        assert!(a.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn packed_len_counts_the_upper_triangle() {
        assert_eq!(packed_len(1), 1);
        assert_eq!(packed_len(3), 6);
    }
}
