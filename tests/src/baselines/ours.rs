//! Ours, through the same entry point the service uses (`service::block::clean_block`), with the
//! service's defaults; and the same factorisation with the sparse term switched off (BCPF).
//!
//! The block is the whole scene, tensorised with the default `GridParams`, so its cells are the
//! same cells every baseline fills.

use super::{Estimate, Input};
use service::block::{BlockParams, clean_block};
use service::clean::CleanParams;

/// The parameters of ours (`robust`) or of the non-robust baseline.
pub fn params(robust: bool) -> BlockParams {
    BlockParams {
        clean: CleanParams {
            robust,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Runs ours (`robust`) or the non-robust baseline.
pub fn run(input: Input<'_>, robust: bool) -> Estimate {
    let block = clean_block(input.pings, &params(robust), &mut |_| true);
    assert_eq!(
        block.cells.len(),
        input.grid.n_pings * input.grid.n_bins,
        "clean_block grids with the default GridParams, like the evaluation"
    );
    Estimate {
        x: block.cells.iter().map(|c| c.x).collect(),
        y: block.cells.iter().map(|c| c.y).collect(),
        z: block.cells.iter().map(|c| c.z).collect(),
        rejected: Some(
            block
                .soundings
                .iter()
                .map(|s| s.flag.is_rejected())
                .collect(),
        ),
    }
}
