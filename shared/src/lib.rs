//! Types that every swathclean process agrees on: the iceoryx2 wire payloads, the service names,
//! the owned (heap) forms of a ping that the core and the simulator pass around, and the config.
//!
//! This crate calls no IPC and does no maths (ARCHITECTURE.md, "Architecture Invariant").

pub mod config;
pub mod ping;
pub mod topics;
pub mod verdict;
pub mod wire;
