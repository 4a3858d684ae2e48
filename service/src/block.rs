//! Cleaning one block of pings: tensorise, factorise, then give every cell a value and a class
//! and every sounding a verdict.
//!
//! This is the one function the onboard service, the batch command, the evaluation and the
//! benchmarks all call. Pure: pings in, `CleanedBlock` out; the caller owns the clock through
//! the `keep_going` callback.

use crate::clean::{self, CleanParams, StopReason};
use crate::grid::{self, GridParams};
use shared::ping::Ping;
use shared::verdict::{CellClass, Flag};

/// Everything that controls the cleaning of one block.
#[derive(Debug, Clone, Default)]
pub struct BlockParams {
    /// How soundings become a grid.
    pub grid: GridParams,
    /// The factorisation's knobs (defaults need no tuning).
    pub clean: CleanParams,
}

/// One cleaned cell, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CleanedCell {
    /// Cleaned easting, metres.
    pub x: f64,
    /// Cleaned northing, metres.
    pub y: f64,
    /// Cleaned elevation, metres, positive up.
    pub z: f64,
    /// Posterior predictive standard deviation of z, metres.
    pub sigma_z: f64,
    /// What the cleaner did with the cell.
    pub class: CellClass,
    /// Soundings that fell into the cell.
    pub n_soundings: u32,
}

/// The verdict on one input sounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoundingVerdict {
    /// Index of the sounding's ping within the block.
    pub ping: u32,
    /// Index of the sounding within its ping's `beams`.
    pub beam_idx: u32,
    /// The verdict.
    pub flag: Flag,
    /// Signed vertical residual to the cleaned surface, metres (positive: above it); 0 if invalid.
    pub residual_m: f64,
    /// The residual in posterior predictive standard deviations; 0 if invalid.
    pub residual_sigma: f64,
    /// Row-major index of the sounding's cell, `None` if it was invalid.
    pub cell: Option<u32>,
}

/// How the fit went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitReport {
    /// Final CP rank.
    pub rank: usize,
    /// VB iterations run.
    pub iterations: usize,
    /// Why the iteration stopped.
    pub stop: StopReason,
    /// Estimated noise standard deviation per coordinate (x, y, z), metres.
    pub noise_sigma_m: [f64; 3],
}

/// A cleaned block: a grid of `n_pings x n_bins` cells and a verdict for every input sounding.
#[derive(Debug, Clone)]
pub struct CleanedBlock {
    /// Grid rows (the block's pings).
    pub n_pings: usize,
    /// Grid columns (across-track bins).
    pub n_bins: usize,
    /// Cells, row-major by (ping, bin).
    pub cells: Vec<CleanedCell>,
    /// One verdict per input sounding, in input order (ping by ping, beam by beam).
    pub soundings: Vec<SoundingVerdict>,
    /// The fit's diagnostics.
    pub fit: FitReport,
    /// The across-track bin width used, metres (`None` for binning by beam number).
    pub bin_width_m: Option<f64>,
}

impl CleanedBlock {
    /// Cells per class, indexed by `CellClass` code.
    pub fn cells_per_class(&self) -> [usize; 4] {
        let mut counts = [0; 4];
        for c in &self.cells {
            counts[c.class as usize] += 1;
        }
        counts
    }

    /// Soundings per flag, indexed by `Flag` code.
    pub fn soundings_per_flag(&self) -> [usize; 5] {
        let mut counts = [0; 5];
        for s in &self.soundings {
            counts[s.flag as usize] += 1;
        }
        counts
    }
}
