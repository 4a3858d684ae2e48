//! Dense kernels on the small `R x R` matrices of one factor row (R is the CP rank, at most a
//! few dozen): packed symmetric storage, Cholesky factorisation, inverse and solve.
//!
//! At these sizes a plain loop beats a general blocked routine and never allocates; the large
//! products of an iteration go through faer's GEMM instead (see `vb.rs`).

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
