//! Shared helpers for the multi-process tests, the evaluation and the benchmarks.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

pub mod baselines;
pub mod eval;
pub mod picture;
pub mod real;
pub mod scoring;
pub mod sim_calibration;
pub mod stream_eval;

pub mod bench;
pub mod procs;
