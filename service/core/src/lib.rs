//! swathclean's cleaning core: the grid, the swath assembler, the robust variational-Bayesian
//! CP factorisation with its stages, and the block cleaner that turns pings into cleaned cells
//! and a verdict per sounding.
//!
//! Pure: data in, value out. It knows nothing of IPC, threads, clocks or I/O; the caller owns
//! time through a `keep_going` callback. Cleaning a block of pings:
//!
//! ```
//! use swathclean_core::block::{BlockParams, clean_block};
//! use swathclean_core::ping::{Ping, beam, header};
//!
//! // 40 pings 1 m apart along x, 30 beams across, a gently sloping seafloor at 20 m with
//! // 2 cm of texture, and one sounding 5 m too shallow (a fish).
//! let pings: Vec<Ping> = (0..40u64)
//!     .map(|m| {
//!         let beams = (0..30u32)
//!             .map(|i| {
//!                 let across = i as f32 - 15.0;
//!                 let texture = 0.02 * (m as f32 * 1.7 + i as f32 * 2.3).sin();
//!                 let z = -20.0 + 0.01 * across + texture;
//!                 let z = if (m, i) == (20, 10) { -15.0 } else { z };
//!                 beam(i, across, [0.0, across, z])
//!             })
//!             .collect();
//!         Ping::new(header(1, m, m * 100_000_000, [m as f64, 0.0, 0.0]), beams)
//!     })
//!     .collect();
//! let cleaned = clean_block(&pings, &BlockParams::default(), &mut |_| true);
//! let rejected: Vec<_> = cleaned.soundings.iter().filter(|s| s.flag.is_rejected()).collect();
//! assert_eq!(rejected.len(), 1);
//! assert_eq!((rejected[0].ping, rejected[0].beam_idx), (20, 10));
//! ```
#![warn(missing_docs)]

pub mod batch;
pub mod block;
pub mod clean;
pub mod continuity;
pub mod grid;
pub mod iho;
pub mod ping;
pub mod stats;
pub mod stream;
pub mod swath;
pub mod testing;
pub mod verdict;
