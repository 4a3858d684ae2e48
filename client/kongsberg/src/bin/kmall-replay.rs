//! The kmall replay binary; everything is in `swathclean_kongsberg::replay`.
fn main() -> std::process::ExitCode {
    swathclean_kongsberg::replay::main()
}
