//! A 5 x 5 median filter on the z grid, over the observed cells of each window.
//!
//! Every cell takes the median of the observed z in its window; cells with no observed
//! neighbour in the window take the nearest filtered value. Soundings more than 3 robust sigmas
//! from the filtered surface are rejected.

use super::{Estimate, Input, cell_xy, grid_z, median, nearest_fill, reject_by_residual};

/// Half width of the window: 2 gives 5 x 5.
pub const RADIUS: usize = 2;

/// The median-filtered z grid (offsets as given), NaN-free wherever the grid has data.
pub fn filter(z: &[f64], mask: &[bool], n_pings: usize, n_bins: usize, radius: usize) -> Vec<f64> {
    let mut out = vec![0.0; z.len()];
    let mut known = vec![false; z.len()];
    let mut window = Vec::with_capacity((2 * radius + 1).pow(2));
    for m in 0..n_pings {
        for i in 0..n_bins {
            window.clear();
            for mm in m.saturating_sub(radius)..(m + radius + 1).min(n_pings) {
                for ii in i.saturating_sub(radius)..(i + radius + 1).min(n_bins) {
                    let k = mm * n_bins + ii;
                    if mask[k] {
                        window.push(z[k]);
                    }
                }
            }
            if !window.is_empty() {
                out[m * n_bins + i] = median(&mut window);
                known[m * n_bins + i] = true;
            }
        }
    }
    nearest_fill(&mut out, &known, n_pings, n_bins);
    out
}

/// Runs the baseline.
pub fn run(input: Input<'_>) -> Estimate {
    let g = input.grid;
    let z: Vec<f64> = filter(grid_z(g), &g.mask, g.n_pings, g.n_bins, RADIUS)
        .iter()
        .map(|v| v + g.origin[2])
        .collect();
    let rejected = reject_by_residual(input, &z);
    let (x, y) = cell_xy(g);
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

    #[track_caller]
    fn check(z: &[f64], mask: &[bool], n_pings: usize, n_bins: usize, expected: &[f64]) {
        let got = filter(z, mask, n_pings, n_bins, RADIUS);
        assert_eq!(got, expected);
    }

    #[test]
    fn removes_a_spike_and_fills_a_hole() {
        let mut z = vec![1.0; 49];
        z[24] = 100.0;
        let mut mask = vec![true; 49];
        mask[10] = false;
        check(&z, &mask, 7, 7, &[1.0; 49]);
    }
}
