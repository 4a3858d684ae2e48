//! A bilateral filter on the z grid: each cell becomes a weighted mean of the observed cells in
//! its 5 x 5 window, weighted by grid distance (sigma 1.5 cells) and by z difference to the
//! centre (sigma 3 noise sigmas, the noise estimated robustly from the data).
//!
//! It smooths noise and keeps edges, but an outlier is its own edge and survives, which is why
//! the paper's Table 2 shows it near 1 m. Holes use the spatial weight only; soundings more than
//! 3 robust sigmas from the filtered surface are rejected.

use super::{
    Estimate, Input, cell_xy, grid_z, median, nearest_fill, reject_by_residual, robust_sigma,
};

/// Half width of the window.
pub const RADIUS: usize = 2;
/// Spatial sigma, cells.
pub const SIGMA_SPACE: f64 = 1.5;
/// Range sigma, in robust noise sigmas.
pub const SIGMA_RANGE_NOISE: f64 = 3.0;

/// The bilateral-filtered z grid with range sigma `sigma_range` (same units as `z`).
pub fn filter(
    z: &[f64],
    mask: &[bool],
    n_pings: usize,
    n_bins: usize,
    sigma_range: f64,
) -> Vec<f64> {
    let mut out = vec![0.0; z.len()];
    let mut known = vec![false; z.len()];
    let r = RADIUS;
    let inv_s = 1.0 / (2.0 * SIGMA_SPACE * SIGMA_SPACE);
    let inv_r = 1.0 / (2.0 * sigma_range * sigma_range).max(1e-300);
    for m in 0..n_pings {
        for i in 0..n_bins {
            let k0 = m * n_bins + i;
            let (mut sum, mut weight) = (0.0, 0.0);
            for mm in m.saturating_sub(r)..(m + r + 1).min(n_pings) {
                for ii in i.saturating_sub(r)..(i + r + 1).min(n_bins) {
                    let k = mm * n_bins + ii;
                    if !mask[k] {
                        continue;
                    }
                    let d2 = (mm as f64 - m as f64).powi(2) + (ii as f64 - i as f64).powi(2);
                    let mut w = (-d2 * inv_s).exp();
                    if mask[k0] {
                        w *= (-(z[k] - z[k0]).powi(2) * inv_r).exp();
                    }
                    sum += w * z[k];
                    weight += w;
                }
            }
            if weight > 0.0 {
                out[k0] = sum / weight;
                known[k0] = true;
            }
        }
    }
    nearest_fill(&mut out, &known, n_pings, n_bins);
    out
}

/// The noise sigma of the z grid: robust sigma of the residuals to a 3 x 3 median.
pub fn noise_sigma(z: &[f64], mask: &[bool], n_pings: usize, n_bins: usize) -> f64 {
    let smooth = super::median::filter(z, mask, n_pings, n_bins, 1);
    let residuals: Vec<f64> = (0..z.len())
        .filter(|&k| mask[k])
        .map(|k| z[k] - smooth[k])
        .collect();
    let sigma = robust_sigma(&residuals);
    // A noise-free grid still needs a positive range sigma.
    if sigma > 0.0 {
        sigma
    } else {
        1e-6 * median(&mut z.to_vec()).abs().max(1.0)
    }
}

/// Runs the baseline.
pub fn run(input: Input<'_>) -> Estimate {
    let g = input.grid;
    let zg = grid_z(g);
    let sigma = noise_sigma(zg, &g.mask, g.n_pings, g.n_bins);
    let z: Vec<f64> = filter(zg, &g.mask, g.n_pings, g.n_bins, SIGMA_RANGE_NOISE * sigma)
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

    #[test]
    fn keeps_a_step_and_smooths_flat_noise() {
        // A 1 m step between two flat halves stays a step with a small range sigma.
        let (n_pings, n_bins) = (6, 8);
        let z: Vec<f64> = (0..48).map(|k| if k % 8 < 4 { 0.0 } else { 1.0 }).collect();
        let mask = vec![true; 48];
        let out = filter(&z, &mask, n_pings, n_bins, 0.05);
        for k in 0..48 {
            assert!((out[k] - z[k]).abs() < 1e-6, "cell {k}: {}", out[k]);
        }
    }
}
