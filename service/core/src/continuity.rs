//! Continuity: a z outlier connected to the accepted seafloor by small steps is terrain.
//!
//! A blunder is a discontinuity: a sounding off its neighbours by more than the seafloor
//! between them can explain. A pit, a trench or a scour that the low rank and the local detail
//! do not follow is continuous: its soundings step away from the accepted seafloor around it
//! gradually. The step allowed between neighbours is the verdicts' least offset
//! (`VerdictParams::min_offset_m`), measured on the residuals to the surface (so the terrain's
//! slope, which the surface follows, is no step): the tolerance a sounding gets against the
//! surface, applied to the seafloor it touches. Twice it would let an isolated error of up to
//! two offsets back in, since its residual is its step to neighbours on the surface.
//!
//! Starting from the accepted soundings, a z outlier is restored when at least
//! `ContinuityParams::min_support` of its eight neighbours are accepted (or restored) and
//! within that step of it; restored cells support their own neighbours in turn, so a whole
//! depression is restored from its rim. An isolated blunder, a fish school lifted as one and a
//! multipath patch that stands off the seafloor at its edge are not: their rim steps are
//! larger than the allowed step. Only z outliers are candidates: horizontal outliers and
//! features keep their verdicts.
//!
//! Pure: no IPC, threads, clocks or I/O.

/// The continuity stage's knobs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuityParams {
    /// Neighbours (of the eight, cells) that must be accepted and within the allowed step of a
    /// z outlier for it to be restored; 0 turns the stage off. Two: one neighbour may be a
    /// blunder's chance companion, two in a row is a surface.
    pub min_support: usize,
    /// The step allowed between the residuals of neighbours, in least offsets (dimensionless;
    /// metres = this x `VerdictParams::min_offset_m` at the sounding's depth).
    pub step_offsets: f64,
}

impl Default for ContinuityParams {
    fn default() -> Self {
        Self {
            min_support: 2,
            step_offsets: 1.0,
        }
    }
}

/// Restores the z outliers continuous with the accepted seafloor (see the module docs).
///
/// On the `m x i` grid (row-major by ping, bin): `z` the residual of each cell's sounding to
/// the surface, metres; `observed` whether the cell has a sounding; `candidate` whether it is a z outlier
/// the stage may restore; `accepted` whether it is an accepted sounding (updated in place
/// for the restored cells, which are also cleared from `candidate`); `max_step(k)` the step
/// allowed at cell `k`, metres. Returns the number restored.
pub fn restore(
    (m, i): (usize, usize),
    z: &[f64],
    observed: &[bool],
    candidate: &mut [bool],
    accepted: &mut [bool],
    max_step: &dyn Fn(usize) -> f64,
    params: &ContinuityParams,
) -> usize {
    let n = m * i;
    debug_assert!(z.len() >= n && observed.len() >= n && candidate.len() >= n);
    if params.min_support == 0 {
        return 0;
    }
    let neighbours = |k: usize| {
        let (p, b) = (k / i, k % i);
        let rows = p.saturating_sub(1)..(p + 2).min(m);
        rows.flat_map(move |q| (b.saturating_sub(1)..(b + 2).min(i)).map(move |c| q * i + c))
            .filter(move |&u| u != k)
    };
    let supported = |k: usize, accepted: &[bool]| {
        let limit = max_step(k);
        neighbours(k)
            .filter(|&u| accepted[u] && (z[u] - z[k]).abs() <= limit)
            .count()
            >= params.min_support
    };
    let mut work: Vec<usize> = (0..n).filter(|&k| candidate[k] && observed[k]).collect();
    let mut restored = 0;
    while let Some(k) = work.pop() {
        if !candidate[k] || !z[k].is_finite() || !supported(k, accepted) {
            continue;
        }
        candidate[k] = false;
        accepted[k] = true;
        restored += 1;
        work.extend(neighbours(k).filter(|&u| candidate[u] && observed[u]));
    }
    restored
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane sloping across track, one sounding per cell.
    fn plane(m: usize, i: usize) -> Vec<f64> {
        (0..m * i).map(|k| -10.0 + 0.01 * (k % i) as f64).collect()
    }

    fn run(z: &[f64], rejected: &[bool], (m, i): (usize, usize), step: f64) -> Vec<bool> {
        let observed = vec![true; m * i];
        let mut candidate = rejected.to_vec();
        let mut accepted: Vec<bool> = rejected.iter().map(|r| !r).collect();
        restore(
            (m, i),
            z,
            &observed,
            &mut candidate,
            &mut accepted,
            &|_| step,
            &ContinuityParams::default(),
        );
        candidate
    }

    #[test]
    fn a_smooth_pit_is_restored_from_its_rim() {
        let (m, i) = (12, 12);
        let mut z = plane(m, i);
        let mut rejected = vec![false; m * i];
        // A bowl 0.4 m deep and 4 cells in radius, its soundings all called outliers.
        for k in 0..m * i {
            let r = (((k / i) as f64 - 6.0).powi(2) + ((k % i) as f64 - 6.0).powi(2)).sqrt();
            if r < 4.0 {
                z[k] -= 0.4 * (1.0 - r / 4.0);
                rejected[k] = true;
            }
        }
        let left = run(&z, &rejected, (m, i), 0.26);
        assert!(left.iter().all(|r| !r), "every cell of the pit restored");
    }

    #[test]
    fn isolated_blunders_and_a_lifted_school_stay_rejected() {
        let (m, i) = (12, 12);
        let mut z = plane(m, i);
        let mut rejected = vec![false; m * i];
        for &k in &[14usize, 40, 100] {
            z[k] += 0.35;
            rejected[k] = true;
        }
        // A school lifted 0.5 m as one over a 3 x 3 patch.
        for p in 6..9 {
            for b in 6..9 {
                z[p * i + b] += 0.5;
                rejected[p * i + b] = true;
            }
        }
        let left = run(&z, &rejected, (m, i), 0.26);
        assert_eq!(left, rejected);
    }

    #[test]
    fn one_close_neighbour_is_not_support_enough() {
        let (m, i) = (5, 5);
        let mut z = plane(m, i);
        let mut rejected = vec![false; m * i];
        // Two blunders side by side, 0.3 m each: each has the other within the step, but it is
        // rejected, and no accepted neighbour is near.
        z[12] += 0.3;
        z[13] += 0.31;
        rejected[12] = true;
        rejected[13] = true;
        assert_eq!(run(&z, &rejected, (m, i), 0.1), rejected);
        // Off (support 0) nothing moves even where the steps are small.
        let observed = vec![true; m * i];
        let mut candidate = rejected.clone();
        let mut accepted = vec![true; m * i];
        let none = ContinuityParams {
            min_support: 0,
            ..ContinuityParams::default()
        };
        let n = restore(
            (m, i),
            &plane(m, i),
            &observed,
            &mut candidate,
            &mut accepted,
            &|_| 1.0,
            &none,
        );
        assert_eq!(n, 0);
    }
}
