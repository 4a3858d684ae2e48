//! Multi-process integration tests and the tidy test (`tidy`), built as one test binary (STYLE X5).
#![allow(
    clippy::unwrap_used,
    reason = "test helpers; clippy's test allowance misses them"
)]

mod config_files;
mod faults;
mod kongsberg;
mod pipeline;
mod realdata;
mod stream;
mod tidy;
