//! Test shim of `swathclean-kongsberg` (cargo sets `CARGO_BIN_EXE_*` only for bins of the test's package).
fn main() -> std::process::ExitCode {
    swathclean_kongsberg::driver::main()
}
