//! `tile-tap`.
fn main() {}
