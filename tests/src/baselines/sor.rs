//! Statistical outlier removal on the soundings, as PDAL's `filters.outlier` (method
//! "statistical", mean_k 8, multiplier 2) and PCL's `StatisticalOutlierRemoval` do it, then an
//! inverse-distance fill of the grid.
//!
//! For each sounding, the mean 3-d distance to its k = 8 nearest neighbours; a sounding is
//! rejected when that mean exceeds the global mean plus 2 standard deviations. Kept cells keep
//! their observed z (SOR does not smooth); holes and rejected cells get the inverse-squared-
//! distance mean of the kept cells nearest them (at least 8, from a growing window), as
//! gridding with IDW (GDAL `invdist`, PDAL `writers.gdal`) does.

use super::kdtree::KdTree;
use super::{Estimate, Input, cell_xy, grid_z};

/// Neighbours per sounding.
pub const K: usize = 8;
/// Rejection threshold in standard deviations of the mean neighbour distance.
pub const STD_MULTIPLIER: f64 = 2.0;
/// Kept cells that an inverse-distance fill uses, at least.
pub const IDW_NEIGHBOURS: usize = 8;
/// Widest window the fill searches, cells either side.
pub const IDW_MAX_RADIUS: usize = 16;

/// Which of `points` SOR rejects.
pub fn reject(points: &[[f64; 3]]) -> Vec<bool> {
    if points.len() <= K {
        return vec![false; points.len()];
    }
    let tree = KdTree::build(points);
    let mean_dist: Vec<f64> = points
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let d = tree.nearest(p, K, Some(i as u32));
            d.iter().sum::<f64>() / d.len() as f64
        })
        .collect();
    let n = mean_dist.len() as f64;
    let mean = mean_dist.iter().sum::<f64>() / n;
    let var = mean_dist.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let threshold = mean + STD_MULTIPLIER * var.sqrt();
    mean_dist.iter().map(|&d| d > threshold).collect()
}

/// Fills the cells where `known` is false by inverse-squared-distance weighting (horizontal
/// distance between cell positions `x`, `y`) of the known cells in the smallest window around
/// them that holds `IDW_NEIGHBOURS` known cells (or `IDW_MAX_RADIUS`).
pub fn idw_fill(
    z: &mut [f64],
    known: &[bool],
    x: &[f64],
    y: &[f64],
    n_pings: usize,
    n_bins: usize,
) {
    let mut filled = z.to_vec();
    for m in 0..n_pings {
        for i in 0..n_bins {
            let k0 = m * n_bins + i;
            if known[k0] {
                continue;
            }
            let mut found = Vec::new();
            for r in 1..=IDW_MAX_RADIUS {
                found.clear();
                for mm in m.saturating_sub(r)..(m + r + 1).min(n_pings) {
                    for ii in i.saturating_sub(r)..(i + r + 1).min(n_bins) {
                        let k = mm * n_bins + ii;
                        if known[k] {
                            found.push(k);
                        }
                    }
                }
                if found.len() >= IDW_NEIGHBOURS {
                    break;
                }
            }
            let (mut sum, mut weight) = (0.0, 0.0);
            for &k in &found {
                let d2 = (x[k] - x[k0]).powi(2) + (y[k] - y[k0]).powi(2);
                if d2 == 0.0 {
                    (sum, weight) = (z[k], 1.0);
                    break;
                }
                sum += z[k] / d2;
                weight += 1.0 / d2;
            }
            if weight > 0.0 {
                filled[k0] = sum / weight;
            }
        }
    }
    z.copy_from_slice(&filled);
}

/// Runs the baseline.
pub fn run(input: Input<'_>) -> Estimate {
    let g = input.grid;
    // Soundings relative to the grid origin keep full precision in the distances.
    let mut points = Vec::new();
    let mut index_of = Vec::new();
    let mut k = 0;
    for p in input.pings {
        for b in &p.beams {
            if g.cell_of[k].is_some() {
                let w = p.world(b);
                points.push([w[0] - g.origin[0], w[1] - g.origin[1], w[2] - g.origin[2]]);
                index_of.push(k);
            }
            k += 1;
        }
    }
    let point_rejected = reject(&points);
    let mut rejected = vec![true; g.cell_of.len()];
    for (j, &k) in index_of.iter().enumerate() {
        rejected[k] = point_rejected[j];
    }
    let mut known = g.mask.clone();
    for (known, &rep) in known.iter_mut().zip(&g.representative) {
        if *known && rep != u32::MAX && rejected[rep as usize] {
            *known = false;
        }
    }
    let mut z: Vec<f64> = grid_z(g).iter().map(|v| v + g.origin[2]).collect();
    let (x, y) = cell_xy(g);
    idw_fill(&mut z, &known, &x, &y, g.n_pings, g.n_bins);
    Estimate {
        x,
        y,
        z,
        rejected: Some(rejected),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_an_isolated_point() {
        let mut points: Vec<[f64; 3]> = (0..400)
            .map(|k| {
                [
                    (k % 20) as f64,
                    (k / 20) as f64,
                    0.01 * ((k * 7) % 5) as f64,
                ]
            })
            .collect();
        points.push([10.0, 10.0, 15.0]);
        let r = reject(&points);
        assert!(r[400], "the isolated point is rejected");
        assert_eq!(r.iter().filter(|&&b| b).count(), 1);
    }

    #[test]
    fn idw_fills_a_hole_between_equal_neighbours_exactly() {
        let (n_pings, n_bins) = (3, 3);
        let mut z = vec![2.5; 9];
        z[4] = -100.0;
        let mut known = vec![true; 9];
        known[4] = false;
        let x: Vec<f64> = (0..9).map(|k| (k % 3) as f64 * 0.7).collect();
        let y: Vec<f64> = (0..9).map(|k| (k / 3) as f64 * 0.3).collect();
        idw_fill(&mut z, &known, &x, &y, n_pings, n_bins);
        assert_eq!(z[4], 2.5);
    }
}
