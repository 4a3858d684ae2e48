//! The `swathclean` command line: one clap `Command` enum dispatching to each subcommand's
//! `run`, with tracing installed here and only here (STYLE T1).

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// swathclean: onboard cleaning of bathymetric sonar point clouds.
#[derive(Debug, Parser)]
#[command(name = "swathclean", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
enum Command {
    /// Clean a file of soundings (CSV, LAS, Kongsberg `.all` or `.kmall`, GSF) through the same
    /// code path as the service.
    Clean(crate::clean::CleanArgs),
    /// Clean pings from the iceoryx2 frames topic into tiles (the onboard service).
    Serve(crate::run::ServeArgs),
    /// Append every ping of the frames topic to a crash-safe log.
    Record(crate::record::command::RecordArgs),
    /// Republish a recorded log on the frames topic at the recorded or a scaled rate.
    Replay(crate::record::command::ReplayArgs),
}

/// Entry point of the `swathclean` binary.
pub fn main() -> ExitCode {
    client::process::init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Clean(args) => crate::clean::run(&args),
        Command::Serve(args) => crate::run::run(args),
        Command::Record(args) => crate::record::command::run_record(&args),
        Command::Replay(args) => crate::record::command::run_replay(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Once, plain: the log line would repeat it, with colour codes in a file.
            eprintln!("swathclean: {e:#}");
            ExitCode::FAILURE
        }
    }
}
