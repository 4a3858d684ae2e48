//! The Kongsberg driver binary; everything is in `swathclean_kongsberg::driver`.
fn main() -> std::process::ExitCode {
    swathclean_kongsberg::driver::main()
}
