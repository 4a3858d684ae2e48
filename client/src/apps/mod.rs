//! The client command-line tools, as library modules so that the tests' shim binaries run
//! exactly the code of the real binaries (STYLE X8).

pub mod fake_sonar;
pub mod tile_tap;
