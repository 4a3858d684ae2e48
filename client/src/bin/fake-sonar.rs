//! `fake-sonar`: all logic lives in `client::apps::fake_sonar`, so the tests' shim runs the same code.
fn main() -> std::process::ExitCode {
    client::apps::fake_sonar::main()
}
