//! What every swathclean process does the same way at its edges: install the log subscriber of
//! its `main`, and read the wall clock that the wire's time stamps use.

use std::time::SystemTime;

/// Installs the process's `tracing` subscriber on stderr, its level from `RUST_LOG` (default
/// `info`). Only a binary's `main` calls it; libraries only emit events.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// Nanoseconds since the Unix epoch on the host's realtime clock (0 before the epoch), the
/// unit of every time stamp on the wire.
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Asks `child` to stop with SIGTERM, gives it up to `grace` to exit, then kills it; reaps it
/// and returns its exit status (`None` if it could not be reaped). std has no SIGTERM and this
/// crate has no `unsafe`, so the signal goes through kill(1).
pub fn terminate(
    child: &mut std::process::Child,
    grace: std::time::Duration,
) -> Option<std::process::ExitStatus> {
    send_sigterm(child);
    let deadline = std::time::Instant::now() + grace;
    while std::time::Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let _ = child.kill();
    child.wait().ok()
}

/// Sends SIGTERM to `child` and returns at once (through kill(1), as in [`terminate`]).
pub fn send_sigterm(child: &std::process::Child) {
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .stderr(std::process::Stdio::null())
        .status();
}
