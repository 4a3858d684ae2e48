//! swathclean's tools as library modules, so that the real binaries and the tests' shim
//! binaries run exactly the same code (STYLE X8): `fake-sonar` (the simulator behind the
//! publisher a driver links), `tile-tap` (a tile subscriber that prints and draws what it
//! gets, with `stream_tap` its receiver of the stream's cleaned pings) and `demo` (the README's one command: the whole pipeline as separate processes); `label` draws the
//! titles, colour scales and legends of their pictures and the evaluation's.
#![warn(missing_docs)]

pub mod demo;
pub mod fake_sonar;
pub mod label;
pub mod stream_tap;
pub mod tile_tap;
