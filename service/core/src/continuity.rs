//! Continuity: a z outlier connected to the accepted seafloor by small steps is terrain.
//!
//! A blunder is a discontinuity: a sounding off its neighbours by more than the seafloor
//! between them can explain. A pit, a trench or a scour that the low rank and the local detail
//! do not follow is continuous: its soundings step away from the accepted seafloor around it
//! gradually. The step allowed between neighbours is the verdicts' least offset
//! (`VerdictParams::min_offset_m`), measured across the grid on the residuals to the surface
//! (so the terrain's slope, which the surface follows, is no step): the tolerance a sounding gets against the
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
//! Along a ping the test is simpler. A ping is a line across the swath, and along a line the
//! step is the whole test: a blunder steps from the beams beside it by its size, terrain by
//! little, however far off the surface it stands. So `restore_along_line` restores a z outlier
//! when the entry beside it along its ping, in across-track order, is accepted, or restored,
//! and within the same step of it in elevation (one neighbour is enough: the chain runs from
//! the accepted soundings). The step is in elevation, not residual, so that terrain the
//! surface puts a bin or two off is kept: a scarp that moves across the swath from ping to
//! ping, which a surface of low rank draws where most pings have it. The chain has no
//! ceiling: in one ping, a run that rises from the accepted seafloor by less than the step per
//! beam is kept at any height. A blunder that lands within a step of the sounding beside it,
//! on rough ground, is kept too: at the order it cannot be told from the ground.
//!
//! The block runs it on its cells (`block`), the stream on its ping's (`stream`), each
//! alternating it with `restore` until neither restores more, since a cell one restores can
//! support the other's. A chain passes over the ping's holes (cells without a sounding) with
//! the same step, and stops at a horizontal outlier or a feature's cell. Across-track
//! bins can also put several soundings of one ping in one cell: where the seafloor is steeper
//! than a bin is wide (a quay wall, a cliff) they stand at different depths, and the surface,
//! one value per cell, is off all of them but one. `restore_along_swath` runs the same chain
//! on a ping's soundings in beam order, with only those of such cells as candidates; the cell
//! keeps its value (one value cannot stand for a wall), and its class. On beam bins a cell
//! holds one sounding unless a beam number repeats in a ping, and it does nothing there.
//!
//! Pure: no IPC, threads, clocks or I/O.

use crate::verdict::Flag;

/// The continuity stage's knobs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuityParams {
    /// Neighbours (of the eight, cells) that must be accepted and within the allowed step of a
    /// z outlier for `restore` to restore it; 0 turns the whole stage off, along a line too
    /// (`restore_along_line`, which needs one neighbour whatever this is, see the module
    /// docs). Two: one neighbour may be a blunder's chance companion, two in a row is a
    /// surface.
    pub min_support: usize,
    /// The step allowed between neighbours, in least offsets (dimensionless; metres = this x
    /// `VerdictParams::min_offset_m` at the sounding's depth): between their residuals in
    /// `restore`, between their elevations along a line.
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

/// Restores the rejected soundings of one ping that share their cell with another and are
/// continuous along the swath with its accepted soundings (see the module docs).
///
/// Per sounding of the ping: `beam` its beam number, `z` its elevation, metres, `shared`
/// whether its cell holds another sounding too (only those are candidates), and `flags` its
/// verdict, updated in place (a restored sounding becomes `Flag::Accepted`); `min_offset(z)`
/// is the verdicts' least offset at elevation `z`, metres, of which the step allowed is
/// `ContinuityParams::step_offsets`. Returns the number restored.
pub fn restore_along_swath(
    beam: &[u32],
    z: &[f64],
    shared: &[bool],
    flags: &mut [Flag],
    min_offset: &dyn Fn(f64) -> f64,
    params: &ContinuityParams,
) -> usize {
    debug_assert!(beam.len() == z.len() && z.len() == shared.len() && shared.len() == flags.len());
    if params.min_support == 0 || !shared.iter().any(|&s| s) {
        return 0;
    }
    let mut order: Vec<usize> = (0..flags.len())
        .filter(|&j| flags[j] != Flag::Invalid && z[j].is_finite())
        .collect();
    order.sort_by_key(|&j| beam[j]);
    let mut candidate: Vec<bool> = (0..flags.len())
        .map(|j| shared[j] && matches!(flags[j], Flag::NoiseAbove | Flag::NoiseBelow))
        .collect();
    let mut accepted: Vec<bool> = flags.iter().map(|f| *f == Flag::Accepted).collect();
    let restored = restore_along_line(
        &order,
        &|j| z[j],
        &mut candidate,
        &mut accepted,
        &|j| params.step_offsets * min_offset(z[j]),
        params,
    );
    for &j in &order {
        if accepted[j] {
            flags[j] = Flag::Accepted;
        }
    }
    restored
}

/// Restores the candidates of one line (a ping's cells or soundings in across-track order)
/// that are continuous in elevation with its accepted entries: a candidate is restored when
/// the entry before or after it in `line` is accepted, or restored, and within `max_step(k)`
/// metres of it; the chain runs from the accepted entries both ways (see the module docs).
///
/// `line` lists the line's entries, in order, as indices `k` into `candidate` (whether it is a
/// z outlier the stage may restore) and `accepted` (whether it is accepted), both updated in
/// place; `z(k)` is an entry's elevation, metres (finite). An entry that is neither (a
/// horizontal outlier, a feature's) breaks the chain. Returns the number restored; none with
/// the stage off (`ContinuityParams::min_support` 0).
pub fn restore_along_line(
    line: &[usize],
    z: &dyn Fn(usize) -> f64,
    candidate: &mut [bool],
    accepted: &mut [bool],
    max_step: &dyn Fn(usize) -> f64,
    params: &ContinuityParams,
) -> usize {
    debug_assert!(candidate.len() == accepted.len());
    if params.min_support == 0 {
        return 0;
    }
    let n = line.len();
    let mut restored = 0;
    // A pass each way carries every chain from the accepted entry at either of its ends.
    for pass in 0..2 {
        for w in 1..n {
            let (from, to) = if pass == 0 {
                (line[w - 1], line[w])
            } else {
                (line[n - w], line[n - 1 - w])
            };
            if accepted[from] && candidate[to] && (z(to) - z(from)).abs() <= max_step(to) {
                candidate[to] = false;
                accepted[to] = true;
                restored += 1;
            }
        }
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

    /// `restore_along_line` on a line with the step 0.13 m, the least offset of order 1a at
    /// 12 m; returns the candidates left.
    fn line(z: &[f64], candidate: &[bool], accepted: &[bool]) -> (Vec<bool>, usize) {
        let (mut c, mut a) = (candidate.to_vec(), accepted.to_vec());
        let all: Vec<usize> = (0..z.len()).collect();
        let n = restore_along_line(
            &all,
            &|k| z[k],
            &mut c,
            &mut a,
            &|_| 0.13,
            &ContinuityParams::default(),
        );
        for (c, a) in c.iter().zip(&a) {
            assert!(!(*c && *a), "an entry both candidate and accepted");
        }
        (c, n)
    }

    #[test]
    fn a_line_keeps_a_blunder_and_restores_a_slope_from_either_end() {
        // A slope dropping 0.1 m an entry, its middle rejected, accepted at both ends.
        let z: Vec<f64> = (0..10).map(|k| -12.0 - 0.1 * k as f64).collect();
        let candidate: Vec<bool> = (0..10).map(|k| (2..8).contains(&k)).collect();
        let accepted: Vec<bool> = candidate.iter().map(|c| !c).collect();
        assert_eq!(line(&z, &candidate, &accepted), (vec![false; 10], 6));
        // Accepted only at its far end: the chain runs back along the whole line.
        let candidate: Vec<bool> = (0..10).map(|k| k < 9).collect();
        let accepted: Vec<bool> = candidate.iter().map(|c| !c).collect();
        assert_eq!(line(&z, &candidate, &accepted).1, 9);
        // A blunder 0.3 m above flat ground, between accepted neighbours, stays rejected;
        // so does a pair of them, each within a step of the other but not of the ground.
        let mut z = vec![-12.0; 10];
        z[4] += 0.3;
        let mut candidate = vec![false; 10];
        candidate[4] = true;
        let accepted: Vec<bool> = candidate.iter().map(|c| !c).collect();
        assert_eq!(line(&z, &candidate, &accepted), (candidate.clone(), 0));
        z[5] += 0.35;
        candidate[5] = true;
        let accepted: Vec<bool> = candidate.iter().map(|c| !c).collect();
        assert_eq!(line(&z, &candidate, &accepted), (candidate.clone(), 0));
    }

    #[test]
    fn a_line_is_broken_by_an_entry_neither_candidate_nor_accepted() {
        // Flat ground; entry 3 a horizontal outlier (neither), entries 4-6 rejected, 7 on not
        // accepted either: nothing reaches 4-6.
        let z = vec![-12.0; 10];
        let candidate: Vec<bool> = (0..10).map(|k| (4..7).contains(&k)).collect();
        let accepted: Vec<bool> = (0..10).map(|k| k < 3).collect();
        assert_eq!(line(&z, &candidate, &accepted), (candidate.clone(), 0));
        // Empty and one-entry lines, and the stage off.
        assert_eq!(line(&[], &[], &[]).1, 0);
        assert_eq!(line(&[-12.0], &[true], &[false]), (vec![true], 0));
        let (mut c, mut a) = (vec![false, true], vec![true, false]);
        let off = ContinuityParams {
            min_support: 0,
            ..ContinuityParams::default()
        };
        assert_eq!(
            restore_along_line(&[0, 1], &|_| -12.0, &mut c, &mut a, &|_| 0.13, &off),
            0
        );
    }

    /// One ping of 40 beams: a flat seafloor at 12 m for beams 0-19, then a quay wall, beams
    /// 20-39 rising 0.05 m each, all stacked in one across-track cell whose own sounding,
    /// beam 30, is kept; the wall's other soundings rejected as z noise.
    fn wall() -> (Vec<u32>, Vec<f64>, Vec<bool>, Vec<Flag>) {
        let beam: Vec<u32> = (0..40).collect();
        let z: Vec<f64> = (0..40)
            .map(|b| -12.0 + if b < 20 { 0.0 } else { 0.05 * (b - 19) as f64 })
            .collect();
        let shared: Vec<bool> = (0..40).map(|b| b >= 20 && b != 30).collect();
        let flags: Vec<Flag> = (0..40)
            .map(|b| {
                if shared[b] {
                    Flag::NoiseAbove
                } else {
                    Flag::Accepted
                }
            })
            .collect();
        (beam, z, shared, flags)
    }

    fn along(beam: &[u32], z: &[f64], shared: &[bool], flags: &mut [Flag]) -> usize {
        // The least offset of order 1a at 12 m: a quarter of 0.52 m.
        restore_along_swath(
            beam,
            z,
            shared,
            flags,
            &|_| 0.13,
            &ContinuityParams::default(),
        )
    }

    #[test]
    fn a_wall_stacked_in_one_cell_is_restored_along_the_swath() {
        let (beam, z, shared, mut flags) = wall();
        // In reverse beam order in the input: the chain follows the beam numbers.
        let rev = |v: &[Flag]| v.iter().rev().copied().collect::<Vec<_>>();
        let (beam_r, z_r, shared_r): (Vec<u32>, Vec<f64>, Vec<bool>) = (
            beam.iter().rev().copied().collect(),
            z.iter().rev().copied().collect(),
            shared.iter().rev().copied().collect(),
        );
        let mut flags_r = rev(&flags);
        assert_eq!(along(&beam, &z, &shared, &mut flags), 19);
        assert!(flags.iter().all(|f| *f == Flag::Accepted));
        assert_eq!(along(&beam_r, &z_r, &shared_r, &mut flags_r), 19);
        assert!(flags_r.iter().all(|f| *f == Flag::Accepted));
    }

    #[test]
    fn a_step_a_horizontal_outlier_and_a_lone_sounding_break_the_chain() {
        // Five beams of the wall 0.5 m off it: they step from the beams beside them by more.
        let (beam, mut z, shared, mut flags) = wall();
        for v in &mut z[25..30] {
            *v += 0.5;
        }
        along(&beam, &z, &shared, &mut flags);
        assert!(flags[20..25].iter().all(|f| *f == Flag::Accepted));
        assert!(flags[25..30].iter().all(|f| *f == Flag::NoiseAbove));
        // Beam 30 is the cell's own sounding and accepted: the chain starts again from it.
        assert!(flags[31..].iter().all(|f| *f == Flag::Accepted));
        // Horizontal outliers are not restored, and the chain does not pass them.
        let (beam, z, shared, mut flags) = wall();
        flags[20] = Flag::Outlier;
        flags[30] = Flag::Outlier;
        assert_eq!(along(&beam, &z, &shared, &mut flags), 0);
        // A sounding alone in its cell is the grid's to restore (`restore`), not this.
        let (beam, z, mut shared, mut flags) = wall();
        shared[20] = false;
        flags[30] = Flag::NoiseAbove;
        assert_eq!(along(&beam, &z, &shared, &mut flags), 0);
        // The stage off.
        let (beam, z, shared, mut flags) = wall();
        let off = ContinuityParams {
            min_support: 0,
            ..ContinuityParams::default()
        };
        assert_eq!(
            restore_along_swath(&beam, &z, &shared, &mut flags, &|_| 0.13, &off),
            0
        );
    }
}
