//! swathclean's service crate: the numerical core (`clean`, `grid`, `block`), the swath
//! assembler, the thin iceoryx2 adapters and the `swathclean` command line.
#![warn(missing_docs)]

pub mod clean;
pub mod swath;

/// Entry point of the `swathclean` binary.
pub fn main() -> std::process::ExitCode {
    std::process::ExitCode::SUCCESS
}
