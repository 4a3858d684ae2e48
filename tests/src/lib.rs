//! Shared helpers for the multi-process tests, the evaluation and the benchmarks.
