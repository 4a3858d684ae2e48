//! swathclean's service crate: the numerical core (`clean`, `grid`, `block`), the swath
//! assembler, the thin iceoryx2 adapters and the `swathclean` command line.
#![warn(missing_docs)]

pub mod block;
pub mod clean;
pub mod grid;
pub mod ipc;
pub mod swath;
pub mod validate;
pub mod testing;

/// Entry point of the `swathclean` binary.
pub fn main() -> std::process::ExitCode {
    std::process::ExitCode::SUCCESS
}
