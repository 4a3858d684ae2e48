//! `fake-sonar`.
fn main() {}
