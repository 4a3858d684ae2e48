//! swathclean's client library: the ping publisher that sonar drivers link, the tile
//! subscriber that mapping processes link and the cleaned-ping subscriber that navigation
//! processes link, over iceoryx2 shared memory.
//!
//! It carries no simulator and no maths; the simulator is `swathclean-sim`, the tools
//! (`fake-sonar`, `tile-tap`, the demo) are `swathclean-tools`.
#![warn(missing_docs)]

mod clean_ping;
pub mod ports;
pub mod process;
pub mod publisher;
pub mod subscriber;

pub use ports::PortOpenError;
