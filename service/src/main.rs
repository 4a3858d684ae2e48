//! The `swathclean` binary: all logic lives in the library.
fn main() -> std::process::ExitCode {
    service::main()
}
