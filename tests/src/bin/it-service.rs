//! Test shim of `swathclean` (cargo sets `CARGO_BIN_EXE_*` only for bins of the test's package).
fn main() -> std::process::ExitCode {
    service::main()
}
