//! `fake-sonar`: publishes a simulated survey (`client::sim`) on the frames topic like a real
//! sonar driver, paced at the scene's ping rate, at a given rate, or `--rate max` (as fast as
//! the service takes the pings, paced by its status), and writes the scene and session so that
//! `tile-tap --truth` can score the tiles against the simulator's truth.
//!
//! Each start is a new driver session (a random session id); sequence numbers start at 0.
//! Header timestamps are the wall clock at publication, as a driver stamps them, so that
//! ping-to-tile latency can be measured downstream.
#![allow(
    clippy::print_stdout,
    reason = "a command-line tool that reports on stdout"
)]

use anyhow::Context as _;
use clap::Parser;
use client::process::now_ns;
use client::publisher::PingPublisher;
use client::subscriber::{Room, StatusSubscriber};
use service::frame::WireFrame;
use shared::config::IpcConfig;
use shared::wire::ServiceStatus;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use swathclean_sim::truth::TruthFile;
use swathclean_sim::{SceneConfig, simulate};

/// Publish a simulated survey on `<prefix>/sonar/frames`.
#[derive(Debug, Parser)]
#[command(name = "fake-sonar", version, about)]
struct Args {
    /// iceoryx2 namespace of the pipeline (same as the service's `ipc.prefix`).
    #[arg(long, default_value = "swathclean")]
    prefix: String,
    /// iceoryx2 config file (TOML); iceoryx2's defaults without it.
    #[arg(long, value_name = "FILE")]
    iceoryx2_config: Option<PathBuf>,
    /// Scene config (JSON, `swathclean_sim::SceneConfig`); the default scene without it.
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
    /// Pings to publish (overrides the scene).
    #[arg(long)]
    pings: Option<usize>,
    /// Seed of the scene (overrides the scene).
    #[arg(long)]
    seed: Option<u64>,
    /// Ping rate in Hz, or `max` to go as fast as the service takes them; the scene's rate
    /// without it.
    #[arg(long)]
    rate: Option<String>,
    /// Write the scene and session here (JSON) for `tile-tap --truth`.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// Before publishing, wait until the service subscribes to frames and this many
    /// processes subscribe to tiles (seconds to wait: --wait-timeout-s).
    #[arg(long, default_value_t = 0)]
    wait_tile_subscribers: usize,
    /// Wait for the service to subscribe to the frames topic before publishing.
    #[arg(long)]
    wait_service: bool,
    /// Longest wait for subscribers or for the service to catch up, seconds.
    #[arg(long, default_value_t = 60)]
    wait_timeout_s: u64,
    /// With `--rate max`: most pings received by the service but not yet in a tile or a
    /// counted rejection, pings.
    #[arg(long, default_value_t = 1024)]
    max_in_flight: u64,
}

/// Entry point of `fake-sonar` (the binary and the tests' shim both call it).
pub fn main() -> ExitCode {
    main_from(std::env::args_os())
}

/// Entry point with explicit arguments (the first is the program name), for the demo's
/// multi-call binary.
pub fn main_from(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    client::process::init_logging();
    match run(Args::parse_from(args)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fake-sonar: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let mut scene = match &args.scene {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
        }
        None => SceneConfig::default(),
    };
    if let Some(pings) = args.pings {
        scene.pings = pings;
    }
    if let Some(seed) = args.seed {
        scene.seed = seed;
    }
    let rate_hz = match args.rate.as_deref() {
        None => Some(scene.ping_rate_hz),
        Some("max") => None,
        Some(text) => Some(
            text.parse::<f64>()
                .ok()
                .filter(|r| r.is_finite() && *r > 0.0)
                .with_context(|| format!("--rate {text:?} is neither a positive number nor max"))?,
        ),
    };
    // A new session per start, as a driver draws one at boot.
    let session_id: u64 = (now_ns() ^ (u64::from(std::process::id()) << 40)) | 1;
    let survey = simulate(&scene);
    let mut truth = TruthFile {
        scene: scene.clone(),
        session_id,
        pings_published: 0,
    };
    if let Some(path) = &args.truth {
        truth.save(path)?;
    }

    let mut ipc = IpcConfig::with_prefix(&args.prefix);
    if let Some(path) = &args.iceoryx2_config {
        ipc.iceoryx2_config.clone_from(path);
    }
    let mut publisher = PingPublisher::create(&ipc, "fake-sonar")?;
    let want_service = args.wait_service || rate_hz.is_none();
    let mut status = if want_service {
        Some(StatusSubscriber::create(&ipc, "fake-sonar-status")?)
    } else {
        None
    };
    let wait_deadline = Instant::now() + Duration::from_secs(args.wait_timeout_s);
    // The service is up once it has subscribed to frames and published a status sample: it
    // publishes the first one when its event loop starts.
    let mut service_up = || -> anyhow::Result<bool> {
        Ok(match status.as_mut() {
            Some(status) => publisher.frame_subscribers() > 0 && status.latest()?.is_some(),
            None => true,
        })
    };
    while !service_up()? || publisher.tile_subscribers() < args.wait_tile_subscribers {
        if Instant::now() > wait_deadline {
            anyhow::bail!(
                "gave up waiting for subscribers: {} on frames, {} of {} on tiles",
                publisher.frame_subscribers(),
                publisher.tile_subscribers(),
                args.wait_tile_subscribers
            );
        }
        if !client::process::pause(publisher.node(), Duration::from_millis(20)) {
            return Ok(());
        }
    }
    tracing::info!(
        pings = survey.pings.len(),
        beams = scene.beams,
        rate_hz = rate_hz.unwrap_or(f64::INFINITY),
        session_id,
        "publishing"
    );

    // The service's counters before this session's first ping.
    let base = match status.as_mut() {
        Some(status) => status.latest()?.unwrap_or_default(),
        None => ServiceStatus::default(),
    };
    let start = Instant::now();
    let mut interrupted = false;
    for (index, ping) in survey.pings.iter().enumerate() {
        let seq = index as u64;
        match (rate_hz, status.as_mut()) {
            (Some(rate), _) => {
                let due = start + Duration::from_secs_f64(index as f64 / rate);
                let now = Instant::now();
                if due > now && !client::process::pause(publisher.node(), due - now) {
                    interrupted = true;
                    break;
                }
            }
            (None, Some(status)) => {
                // Pace to the service: keep its frame buffer, its work in flight and, with its
                // stream on, the stream's queue bounded.
                status.pace_stream(publisher.stream_publishers() > 0);
                let room = status.wait_for_room(
                    publisher.node(),
                    &base,
                    seq,
                    args.max_in_flight,
                    Duration::from_secs(args.wait_timeout_s),
                )?;
                if room == Room::Interrupted {
                    interrupted = true;
                    break;
                }
            }
            (None, None) => {}
        }
        let mut frame = WireFrame::from_core(ping);
        frame.header.session_id = session_id;
        frame.header.seq = seq;
        frame.header.time_ns = now_ns();
        if let Err(e) = publisher.publish(&frame.header, &frame.beams) {
            tracing::warn!(seq, error = %e, "ping not published");
        }
    }
    let stats = publisher.stats();
    truth.pings_published = stats.sent;
    if let Some(path) = &args.truth {
        truth.save(path)?;
    }
    println!(
        "fake-sonar: published {} of {} pings in {:.1} s (session {session_id:#x}){}; failures: loan {}, send {}, too many beams {}",
        stats.sent,
        survey.pings.len(),
        start.elapsed().as_secs_f64(),
        if interrupted { ", interrupted" } else { "" },
        stats.loan_failed,
        stats.send_failed,
        stats.too_many_beams,
    );
    Ok(())
}
