//! swathclean's Kongsberg driver and its test partner.
//!
//! `swathclean-kongsberg` (`driver`) listens on UDP for the `.kmall` datagrams a Kongsberg
//! processing unit sends, puts partitioned `#MRZ` datagrams back together with the formats
//! crate's `MrzAssembler`, georeferences each ping with its `LocalFrame` (as `swathclean clean`
//! does a file) and publishes it on the frames topic through `client::publisher`, as
//! `fake-sonar` does. `kmall-replay` (`replay`) sends a `.kmall` file's datagrams over UDP as a
//! processing unit would, split into partitions (`partition`), with faults injected on purpose
//! (`inject`) so that a test can compare what the driver counted with what was done.
#![warn(missing_docs)]

pub mod driver;
pub mod inject;
pub mod partition;
pub mod replay;
pub mod summary;

/// The exit of a tool's `main`: success, or its error and causes printed once on stderr
/// after the tool's name.
pub(crate) fn exit_code(tool: &str, result: anyhow::Result<()>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{tool}: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
