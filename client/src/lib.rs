//! swathclean's client crate: the ping publisher for sonar drivers, the tile subscriber for
//! downstream processes, and the scene simulator behind `fake-sonar`.
#![warn(missing_docs)]

pub mod apps;
pub mod ports;
pub mod process;
pub mod publisher;
pub mod subscriber;
pub mod truth;

pub use ports::PortOpenError;
pub mod sim;
