//! `swathclean-demo`: the README's one command. It starts the fake sonar, the cleaning service
//! and a tile tap as three OS processes under a fresh iceoryx2 prefix, waits for the last tile,
//! stops them cleanly (SIGTERM, then reap), prints a readable result and writes the summary
//! JSON and the picture.
//!
//! The binary is multi-call: each child is this same executable started as `serve` (the
//! vehicle's `swathclean serve`, linked in), `fake-sonar` or `tile-tap`, so one `cargo run`
//! builds everything the demo runs and nothing is built at run time. Every child sits in a
//! guard that stops and reaps it on drop, so an error or a panic leaves no process (and no
//! zombie holding iceoryx2 locks) behind.

use anyhow::{Context as _, bail};
use clap::Parser as _;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The first argument that makes this binary the cleaning service (`swathclean serve`).
const SERVE: &str = "serve";
/// The first argument that makes this binary the fake sonar.
const FAKE_SONAR: &str = "fake-sonar";
/// The first argument that makes this binary the tile tap.
const TILE_TAP: &str = "tile-tap";

/// swathclean-demo: the whole pipeline on the fake sonar, in one command.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "swathclean-demo",
    version,
    about = "Run the whole pipeline on the fake sonar: the fake sonar, the cleaning service and a \
tile tap as three processes over iceoryx2, then print what came out",
    after_help = "The children are this executable started as `serve` (the vehicle's \
`swathclean serve`), `fake-sonar` and `tile-tap`; each also runs alone, e.g. \
`swathclean-demo fake-sonar --help`. Logs, CSVs and the picture go to --out."
)]
pub struct DemoArgs {
    /// Pings the fake sonar publishes.
    #[arg(long, default_value_t = 600)]
    pub pings: usize,
    /// Seed of the simulated scene.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ping rate in Hz, or `max` (as fast as the service takes them).
    #[arg(long, default_value = "max")]
    pub rate: String,
    /// Service config (TOML); the documented defaults without it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Write the summary JSON here (also written into --out as summary.json).
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,
    /// Directory for the picture, the truth file, the CSVs and the logs.
    #[arg(long, value_name = "DIR", default_value = "target/demo")]
    pub out: PathBuf,
    /// Longest wait for the last tile, seconds.
    #[arg(long, default_value_t = 900)]
    pub timeout_s: u64,
}

/// A child process that is stopped (SIGTERM, then SIGKILL) and reaped when dropped.
struct ChildGuard {
    name: &'static str,
    child: Option<Child>,
}

impl ChildGuard {
    fn spawn(name: &'static str, command: &mut Command) -> anyhow::Result<Self> {
        let child = command
            .spawn()
            .with_context(|| format!("starting {name} ({command:?})"))?;
        Ok(Self {
            name,
            child: Some(child),
        })
    }

    /// Waits for the child to exit by itself, up to `timeout`; `None` if it is still running.
    fn wait_timeout(
        &mut self,
        timeout: Duration,
    ) -> anyhow::Result<Option<std::process::ExitStatus>> {
        let deadline = Instant::now() + timeout;
        let Some(child) = self.child.as_mut() else {
            bail!("{} was already reaped", self.name);
        };
        loop {
            if let Some(status) = child.try_wait()? {
                self.child = None;
                return Ok(Some(status));
            }
            if Instant::now() > deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM, up to `grace` to exit, then SIGKILL; always reaps.
    fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        client::process::terminate(&mut self.child.take()?, grace)
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(5));
    }
}

fn log_file(dir: &Path, name: &str) -> anyhow::Result<Stdio> {
    let path = dir.join(name);
    let file =
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    Ok(Stdio::from(file))
}

/// Entry point of `swathclean-demo`: the demo, or one of its children by the first argument.
pub fn main() -> ExitCode {
    let args: Vec<OsString> = std::env::args_os().collect();
    match args.get(1).and_then(|a| a.to_str()) {
        // `swathclean serve ...` parses the same argument list.
        Some(SERVE) => service::main(),
        Some(FAKE_SONAR) => crate::fake_sonar::main_from(args.into_iter().skip(1)),
        Some(TILE_TAP) => crate::tile_tap::main_from(args.into_iter().skip(1)),
        _ => {
            client::process::init_logging();
            match run(DemoArgs::parse_from(args)) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("swathclean-demo: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

/// Runs the demo (see the module docs).
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the swathclean-demo executable")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_micros());
    let prefix = format!("demo{}x{stamp}", std::process::id());
    let truth = args.out.join("truth.json");
    let tap_summary = args.out.join("tile-tap-summary.json");
    let picture = args.out.join("tiles.png");
    let _ = std::fs::remove_file(&tap_summary);
    // The service runs with the deployed unit's malloc setting (`run::MALLOC_ARENA_MAX`).
    let (arena_var, arena_value) = service::run::MALLOC_ARENA_MAX;
    tracing::info!(
        prefix,
        out = %args.out.display(),
        service_env = %format!("{arena_var}={arena_value}"),
        "starting the pipeline"
    );

    let mut serve = Command::new(&exe);
    serve.args([SERVE, "--prefix", &prefix]);
    serve.env(arena_var, arena_value);
    if let Some(config) = &args.config {
        serve.arg("--config").arg(config);
    }
    serve
        .stdout(log_file(&args.out, "serve.log")?)
        .stderr(log_file(&args.out, "serve.log")?);
    let mut service = ChildGuard::spawn("swathclean serve", &mut serve)?;

    let mut tap = ChildGuard::spawn(
        "tile-tap",
        Command::new(&exe)
            .args([
                TILE_TAP,
                "--prefix",
                &prefix,
                "--expect-pings",
                &args.pings.to_string(),
            ])
            .arg("--truth")
            .arg(&truth)
            .arg("--summary")
            .arg(&tap_summary)
            .arg("--png")
            .arg(&picture)
            .arg("--cells-csv")
            .arg(args.out.join("cells.csv"))
            .arg("--flags-csv")
            .arg(args.out.join("flags.csv"))
            .arg("--clean-pings-csv")
            .arg(args.out.join("clean-pings.csv"))
            .args(["--timeout-s", &args.timeout_s.to_string()])
            .stderr(log_file(&args.out, "tile-tap.log")?),
    )?;

    let mut sonar = ChildGuard::spawn(
        "fake-sonar",
        Command::new(&exe)
            .args([
                FAKE_SONAR,
                "--prefix",
                &prefix,
                "--pings",
                &args.pings.to_string(),
            ])
            .args(["--seed", &args.seed.to_string(), "--rate", &args.rate])
            .args(["--wait-service", "--wait-tile-subscribers", "1"])
            .arg("--truth")
            .arg(&truth)
            .stderr(log_file(&args.out, "fake-sonar.log")?),
    )?;

    let timeout = Duration::from_secs(args.timeout_s);
    let sonar_status = sonar
        .wait_timeout(timeout)?
        .context("fake-sonar did not finish in time")?;
    if !sonar_status.success() {
        bail!(
            "fake-sonar failed ({sonar_status}); see {}",
            args.out.join("fake-sonar.log").display()
        );
    }
    let tap_status = tap
        .wait_timeout(timeout)?
        .context("tile-tap did not receive the last tile in time")?;
    let service_status = service.stop(Duration::from_secs(60));
    if !tap_status.success() {
        bail!(
            "tile-tap failed ({tap_status}); see {}",
            args.out.join("tile-tap.log").display()
        );
    }
    match service_status {
        Some(status) if status.success() => {}
        other => tracing::warn!(?other, "the service did not exit cleanly"),
    }
    client::ports::remove_iceoryx2_files(&prefix);

    let text = std::fs::read_to_string(&tap_summary)
        .with_context(|| format!("reading {}", tap_summary.display()))?;
    let tap: serde_json::Value = serde_json::from_str(&text)?;
    let count = |key: &str| tap.get(key).and_then(serde_json::Value::as_u64);
    let pick = |key: &str| tap.get(key).cloned().unwrap_or(serde_json::Value::Null);
    // Every published ping must end in a tile or in a counted rejection or drop.
    let accounting = Accounting {
        published: count("pings_published").unwrap_or(0),
        in_tiles: count("pings_in_tiles").unwrap_or(0),
        rejected: count("pings_rejected").unwrap_or(0),
        dropped: count("dropped_overload").unwrap_or(0),
    };
    let summary = serde_json::json!({
        "pings_published": pick("pings_published"),
        "pings_received": pick("pings_received"),
        "pings_in_tiles": pick("pings_in_tiles"),
        "pings_rejected": pick("pings_rejected"),
        "pings_dropped_overload": pick("dropped_overload"),
        "every_ping_accounted_for": accounting.balanced(),
        "tiles": pick("tiles"),
        "tiles_missed": pick("tiles_missed"),
        "rmse_z_m": pick("rmse_z_m"),
        "outlier_recall": pick("outlier_recall"),
        "outlier_precision": pick("outlier_precision"),
        "false_reject": pick("false_reject"),
        "ping_to_tile_ms_p50": pick("ping_to_tile_ms_p50"),
        "ping_to_tile_ms_p99": pick("ping_to_tile_ms_p99"),
        "compute_ms_total": pick("compute_ms_total"),
        "clean_pings": pick("clean_pings"),
        "clean_pings_bootstrap": pick("clean_pings_bootstrap"),
        "stream_pings_dropped": pick("stream_pings_dropped"),
        "ping_to_clean_ms_p50": pick("ping_to_clean_ms_p50"),
        "ping_to_clean_ms_p99": pick("ping_to_clean_ms_p99"),
        "stream_solve_us_p50": pick("stream_solve_us_p50"),
        "stream_verdict_agreement": pick("stream_verdict_agreement"),
        "stream_verdicts_compared": pick("stream_verdicts_compared"),
        "rate": args.rate,
        "picture": picture.display().to_string(),
    });
    let pretty = serde_json::to_string_pretty(&summary)?;
    let summary_path = args.out.join("summary.json");
    std::fs::write(&summary_path, &pretty)
        .with_context(|| format!("writing {}", summary_path.display()))?;
    if let Some(path) = &args.summary {
        std::fs::write(path, &pretty).with_context(|| format!("writing {}", path.display()))?;
    }
    print_result(&summary, &accounting, &args, &summary_path);
    if !accounting.balanced() {
        bail!(
            "pings unaccounted for: {} published, {} in tiles, {} rejected, {} dropped",
            accounting.published,
            accounting.in_tiles,
            accounting.rejected,
            accounting.dropped
        );
    }
    Ok(())
}

/// Where the published pings ended.
#[derive(Debug, Clone, Copy)]
struct Accounting {
    published: u64,
    in_tiles: u64,
    rejected: u64,
    dropped: u64,
}

impl Accounting {
    /// Whether every published ping is in a tile or counted as rejected or dropped.
    fn balanced(&self) -> bool {
        self.published > 0 && self.published == self.in_tiles + self.rejected + self.dropped
    }
}

#[allow(
    clippy::print_stdout,
    reason = "the demo's readable result is its output on the command line"
)]
fn print_result(
    summary: &serde_json::Value,
    accounting: &Accounting,
    args: &DemoArgs,
    summary_path: &Path,
) {
    let num = |key: &str| {
        summary
            .get(key)
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(f64::NAN)
    };
    println!();
    println!("swathclean demo ({} pings, rate {})", args.pings, args.rate);
    println!(
        "  pings      {} published = {} in {} tiles + {} rejected + {} dropped under overload: {}",
        accounting.published,
        accounting.in_tiles,
        num("tiles"),
        accounting.rejected,
        accounting.dropped,
        if accounting.balanced() {
            "every ping accounted for"
        } else {
            "PINGS MISSING"
        }
    );
    println!(
        "  accuracy   tile z RMSE against the truth {:.3} m",
        num("rmse_z_m")
    );
    println!(
        "  verdicts   {:.1} % of noise soundings rejected (precision {:.1} %), {:.2} % of seafloor soundings wrongly rejected",
        100.0 * num("outlier_recall"),
        100.0 * num("outlier_precision"),
        100.0 * num("false_reject"),
    );
    println!(
        "  latency    ping to tile p50 {:.0} ms, p99 {:.0} ms; block compute {:.1} s in all",
        num("ping_to_tile_ms_p50"),
        num("ping_to_tile_ms_p99"),
        num("compute_ms_total") / 1e3,
    );
    println!(
        "  stream     {} cleaned pings ({} bootstrap, {} dropped), ping to clean ping p50 {:.1} ms, p99 {:.1} ms; solve p50 {:.0} us; verdicts as the tiles' on {:.2} % of {} soundings",
        num("clean_pings"),
        num("clean_pings_bootstrap"),
        num("stream_pings_dropped"),
        num("ping_to_clean_ms_p50"),
        num("ping_to_clean_ms_p99"),
        num("stream_solve_us_p50"),
        100.0 * num("stream_verdict_agreement"),
        num("stream_verdicts_compared"),
    );
    println!(
        "  files      picture {}, summary {}, logs and CSVs in {}",
        args.out.join("tiles.png").display(),
        summary_path.display(),
        args.out.display()
    );
}
