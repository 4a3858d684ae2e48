//! `swathclean demo`: the README's one command. It starts `fake-sonar`, `swathclean serve` and
//! `tile-tap` as three OS processes under a fresh iceoryx2 prefix, waits for the last tile,
//! stops them cleanly (SIGTERM, then reap), prints a readable result and writes the summary
//! JSON and the picture.
//!
//! The sibling binaries are looked up next to this executable (`cargo build --release` puts
//! them all in `target/release/`). Every child sits in a guard that stops and reaps it on drop,
//! so an error or a panic leaves no process (and no zombie holding iceoryx2 locks) behind.

use anyhow::{Context as _, bail};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `swathclean demo`: the whole pipeline on the fake sonar, in one command.
#[derive(Debug, Clone, clap::Args)]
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

fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the swathclean executable")?;
    let dir = exe.parent().context("the executable has no directory")?;
    let path = dir.join(name);
    if !path.is_file() {
        bail!(
            "{} not found next to {}; build all binaries with `cargo build --release --workspace`",
            name,
            exe.display()
        );
    }
    Ok(path)
}

/// Under `cargo run`, builds `fake-sonar` and `tile-tap` (package `client`) into the same
/// target directory first: `cargo run -p service` builds only this package's binary, and a
/// stale sibling from an older checkout would speak an older wire layout.
///
/// Outside cargo (an installed binary) the siblings are used as they are.
fn build_siblings_under_cargo() -> anyhow::Result<()> {
    let (Some(cargo), Some(manifest_dir)) = (
        std::env::var_os("CARGO"),
        std::env::var_os("CARGO_MANIFEST_DIR"),
    ) else {
        return Ok(());
    };
    let exe = std::env::current_exe().context("locating the swathclean executable")?;
    let profile = exe
        .parent()
        .and_then(Path::file_name)
        .and_then(|n| n.to_str())
        .unwrap_or_default();
    let mut build = Command::new(cargo);
    build
        .arg("build")
        .arg("--manifest-path")
        .arg(Path::new(&manifest_dir).join("Cargo.toml"))
        .args(["-p", "client", "--bin", "fake-sonar", "--bin", "tile-tap"]);
    match profile {
        "release" => {
            build.arg("--release");
        }
        "debug" => {}
        // A custom profile or target dir layout: leave the siblings alone.
        _ => return Ok(()),
    }
    tracing::info!("building fake-sonar and tile-tap (cargo run builds only swathclean)");
    let status = build.status().context("running cargo build")?;
    if !status.success() {
        bail!("building fake-sonar and tile-tap failed ({status})");
    }
    Ok(())
}

fn log_file(dir: &Path, name: &str) -> anyhow::Result<Stdio> {
    let path = dir.join(name);
    let file =
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    Ok(Stdio::from(file))
}

/// Runs the demo (see the module docs).
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    build_siblings_under_cargo()?;
    let fake_sonar = sibling("fake-sonar")?;
    let tile_tap = sibling("tile-tap")?;
    let swathclean = std::env::current_exe()?;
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
    let (arena_var, arena_value) = crate::run::MALLOC_ARENA_MAX;
    tracing::info!(
        prefix,
        out = %args.out.display(),
        service_env = %format!("{arena_var}={arena_value}"),
        "starting the pipeline"
    );

    let mut serve = Command::new(&swathclean);
    serve.args(["serve", "--prefix", &prefix]);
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
        Command::new(&tile_tap)
            .args([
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
            .args(["--timeout-s", &args.timeout_s.to_string()])
            .stderr(log_file(&args.out, "tile-tap.log")?),
    )?;

    let mut sonar = ChildGuard::spawn(
        "fake-sonar",
        Command::new(&fake_sonar)
            .args(["--prefix", &prefix, "--pings", &args.pings.to_string()])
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
        "  files      picture {}, summary {}, logs and CSVs in {}",
        args.out.join("tiles.png").display(),
        summary_path.display(),
        args.out.display()
    );
}
