//! `tile-tap`: all logic lives in `client::apps::tile_tap`, so the tests' shim runs the same code.
fn main() -> std::process::ExitCode {
    client::apps::tile_tap::main()
}
