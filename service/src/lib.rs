//! The `swathclean` vehicle binary as a library: the iceoryx2 adapters and the wire-to-core
//! conversion (`ipc`, `frame`), the onboard service's event loop (`run`), its stream of cleaned
//! pings (`stream`) and its state file (`state`), the recorder and replay (`record`), the
//! `clean` command for files, and the command line (`cli`).
//!
//! The cleaning itself is `swathclean_core`; this crate is the thin shell around it.
#![warn(missing_docs)]

pub mod clean;
pub mod cli;
pub mod frame;
pub mod ipc;
pub mod record;
pub mod run;
pub mod state;
pub mod stream;
pub mod validate;

pub use cli::main;
