//! No cleaning: the observed cells as they are, holes filled from the nearest observed cell.
//!
//! The floor every cleaner must beat; it rejects nothing.

use super::{Estimate, Input, cell_xy, grid_z, nearest_fill};

/// Runs the baseline.
pub fn run(input: Input<'_>) -> Estimate {
    let g = input.grid;
    let mut z: Vec<f64> = grid_z(g).iter().map(|v| v + g.origin[2]).collect();
    nearest_fill(&mut z, &g.mask, g.n_pings, g.n_bins);
    let (x, y) = cell_xy(g);
    Estimate {
        x,
        y,
        z,
        rejected: None,
    }
}
