//! `swathclean-soak`: runs the onboard pipeline for a stated time at a fixed ping rate and
//! reports whether the service's memory stays flat (issue 6 item 4). Not a CI test.
//!
//! The service (`service::run::serve`, the whole onboard loop) runs in a child process under a
//! private iceoryx2 prefix; this process is the driver (a `PingPublisher` at `--rate` Hz, pings
//! of the reference seafloor with noise and outliers made on the fly, so that the driver's own
//! memory does not grow with the run) and the tile subscriber. It samples the child's resident
//! memory (VmRSS, VmHWM) at the start, `--samples` times during the run and at the end, counts
//! pings in and out from the service's status, and measures ping-to-tile latency (send of a
//! ping to arrival of the tile holding it, which includes waiting for the rest of the block).
//! It writes `soak.md` and `soak.json` into `--out`.
#![allow(clippy::print_stdout, clippy::unwrap_used)]

use anyhow::{Context, Result, bail};
use clap::Parser;
use client::publisher::PingPublisher;
use client::subscriber::TileSubscriber;
use rand::{RngExt, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};
use shared::config::{IpcConfig, ServiceConfig};
use shared::wire::ServiceStatus;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant, SystemTime};
use tests::bench::pipeline::{Reaped, remove_iceoryx2_files};
use tests::bench::status_kb;

/// Run the pipeline for a stated time and report memory, pings and latency.
#[derive(Debug, Parser)]
#[command(name = "swathclean-soak", about)]
struct Args {
    /// How long to send pings, minutes.
    #[arg(long, default_value_t = 5.0)]
    minutes: f64,
    /// Ping rate, Hz.
    #[arg(long, default_value_t = 20.0)]
    rate: f64,
    /// Beams per ping (before 20 % of them are dropped as missing).
    #[arg(long, default_value_t = 256)]
    beams: usize,
    /// Pings per block (M).
    #[arg(long, default_value_t = 64)]
    block_pings: usize,
    /// Overlap of consecutive blocks (K).
    #[arg(long, default_value_t = 8)]
    overlap_pings: usize,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Memory samples during the run (besides start and end).
    #[arg(long, default_value_t = 10)]
    samples: usize,
    /// Seed of the pings.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Directory for soak.md and soak.json.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// One memory sample of the service child.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Sample {
    /// Seconds since the first ping.
    at_s: f64,
    /// Pings sent so far.
    pings_sent: u64,
    /// Resident memory, kB.
    rss_kb: u64,
    /// Peak resident memory so far, kB.
    hwm_kb: u64,
}

/// The growth of the memory's floor or peak after the warm-up that is still flat: this share
/// of it (dimensionless) or this many MB, whichever is more.
const GROWTH_SHARE: f64 = 0.05;
/// See `GROWTH_SHARE`, MB.
const GROWTH_MB: f64 = 2.0;

/// The service's memory over a run, MB.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Memory {
    in_run_min: f64,
    in_run_max: f64,
    /// The least RSS sample of the middle third and of the last third of the run.
    floor: [f64; 2],
    /// The peak RSS so far at the end of the middle third, and at the end.
    peak: [f64; 2],
    /// No growth after the warm-up (the first third): the last third's floor and the final
    /// peak within 5 % or 2 MB of the middle third's, and the drained end not above the
    /// in-run maximum; never with fewer than 3 samples (each third is a third of them).
    flat: bool,
}

/// The memory of the in-run samples `in_run` (without the start, before any block, and `end`,
/// after the run has drained), and whether it grows. A sample taken while a block solves holds the
/// block's working memory, one taken between solves does not, so the samples' mean depends
/// on when they fell; a leak raises the floor between solves, a growing working set the peak.
/// The allocator's heap grows to the largest working sets it has held and keeps them (a
/// plateau, not a leak), so the first third is the warm-up and the trend is read after it.
fn memory(in_run: &[Sample], end: Sample) -> Memory {
    let mb = |kb: u64| kb as f64 / 1024.0;
    let rss: Vec<f64> = in_run.iter().map(|s| mb(s.rss_kb)).collect();
    let third = (rss.len() / 3).max(1).min(rss.len());
    let least = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let middle = third.min(rss.len() - third)..(2 * third).min(rss.len()).max(third);
    let floor = [
        least(&rss[middle.clone()]),
        least(&rss[rss.len() - third..]),
    ];
    let peak = [
        in_run
            .get(middle.end.saturating_sub(1))
            .map_or(0.0, |s| mb(s.hwm_kb)),
        mb(end.hwm_kb),
    ];
    let in_run_max = rss.iter().copied().fold(0.0, f64::max);
    let within = |early: f64, late: f64| late - early <= (GROWTH_SHARE * early).max(GROWTH_MB);
    Memory {
        in_run_min: least(&rss),
        in_run_max,
        floor,
        peak,
        flat: rss.len() >= 3
            && within(floor[0], floor[1])
            && within(peak[0], peak[1])
            && mb(end.rss_kb) <= in_run_max,
    }
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().collect();
    // The hidden child mode: the service itself.
    if argv.get(1).map(String::as_str) == Some("__serve") {
        return match argv
            .get(2)
            .context("__serve needs a config")
            .and_then(|c| Ok(serde_json::from_str::<ServiceConfig>(c)?))
            .and_then(|config| service::run::serve(&config))
        {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("swathclean-soak service: {e:#}");
                ExitCode::FAILURE
            }
        };
    }
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swathclean-soak: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Makes ping `seq`: the reference seafloor under beams 1 m apart, N(0, 0.05²) noise, 20 % of
/// the beams missing and 5 % gross outliers of ±U(5, 40) m.
struct PingMaker {
    rng: StdRng,
    noise: Normal<f64>,
    beams: usize,
}

impl PingMaker {
    fn ping(&mut self, session: u64, seq: u64) -> swathclean_core::ping::Ping {
        let y = seq as f64 * 0.3;
        let mut beams = Vec::with_capacity(self.beams);
        for i in 0..self.beams {
            if self.rng.random::<f64>() < 0.2 {
                continue;
            }
            let x = i as f64;
            let mut z =
                swathclean_core::testing::reference_z(x, y) + self.noise.sample(&mut self.rng);
            if self.rng.random::<f64>() < 0.05 {
                let mag = self.rng.random_range(5.0..40.0);
                z += if self.rng.random::<bool>() { mag } else { -mag };
            }
            beams.push(swathclean_core::ping::beam(
                i as u32,
                x as f32,
                [x as f32, 0.0, z as f32],
            ));
        }
        swathclean_core::ping::Ping::new(
            swathclean_core::ping::header(session, seq, unix_ns(), [500_000.0, 4.0e6 + y, 0.0]),
            beams,
        )
    }
}

/// What came back: tiles, and per ping the send-to-tile latency.
#[derive(Default)]
struct Back {
    /// Send time of each ping not yet seen in a tile.
    sent_at: HashMap<u64, Instant>,
    latencies_ms: Vec<f64>,
    tiles: u64,
    pings_in_tiles: u64,
}

impl Back {
    fn on_tile(&mut self, tile: &client::subscriber::Tile) {
        let now = Instant::now();
        for seq in tile.header.first_ping_seq..=tile.header.last_ping_seq {
            if let Some(t) = self.sent_at.remove(&seq) {
                self.latencies_ms.push((now - t).as_secs_f64() * 1e3);
            }
        }
        self.pings_in_tiles += u64::from(tile.header.n_pings);
        self.tiles += 1;
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((q * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)]
}

fn run(args: &Args) -> Result<()> {
    if !(args.rate.is_finite() && args.rate > 0.0 && args.minutes > 0.0) {
        bail!("--rate and --minutes must be positive");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // The child runs from a private copy: a rebuild of the shared target directory during the
    // run must not pull its executable away.
    let exe = std::env::temp_dir().join(format!("swathclean-soak-{}", std::process::id()));
    std::fs::copy(std::env::current_exe()?, &exe).context("copying the soak binary")?;
    let prefix = format!("soak{}", std::process::id());
    let result = soak(args, &exe, &prefix);
    let _ = std::fs::remove_file(&exe);
    remove_iceoryx2_files(&prefix);
    result
}

fn soak(args: &Args, exe: &Path, prefix: &str) -> Result<()> {
    let ipc = IpcConfig::with_prefix(prefix);
    let mut config = ServiceConfig {
        ipc: ipc.clone(),
        ..ServiceConfig::default()
    };
    config.swath.block_pings = args.block_pings;
    config.swath.overlap_pings = args.overlap_pings;
    config.workers.count = args.workers;
    config.timing.sonar_silence_ms = 1000;
    config.validate()?;
    // The service's malloc setting as deployed (`service::run::MALLOC_ARENA_MAX`).
    let (arena_var, arena_value) = service::run::MALLOC_ARENA_MAX;
    let child = Command::new(exe)
        .env(arena_var, arena_value)
        .arg("__serve")
        .arg(serde_json::to_string(&config)?)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("spawning the service child")?;
    let mut service = Reaped(child);
    let status_path = format!("/proc/{}/status", service.0.id());
    let sample = |at: Instant, sent: u64| {
        let (hwm_kb, rss_kb) = status_kb(&status_path);
        Sample {
            at_s: at.elapsed().as_secs_f64(),
            pings_sent: sent,
            rss_kb,
            hwm_kb,
        }
    };

    let mut tap = TileSubscriber::create(&ipc, "soak-tap").context("tile subscriber")?;
    let mut driver = PingPublisher::create(&ipc, "soak-driver").context("ping publisher")?;
    let up = Instant::now();
    while driver.frame_subscribers() == 0 || tap.last_status().is_none() {
        if up.elapsed() > Duration::from_secs(30) {
            bail!("the service did not come up within 30 s");
        }
        let _ = tap.next_event(Duration::from_millis(50))?;
    }

    let n_pings = (args.minutes * 60.0 * args.rate).round() as u64;
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let session = u64::from(std::process::id()) << 16 | 0x50a;
    let mut maker = PingMaker {
        rng: StdRng::seed_from_u64(args.seed),
        noise: Normal::new(0.0, 0.05)?,
        beams: args.beams,
    };
    let mut back = Back::default();
    let (mut sent, mut send_failed) = (0u64, 0u64);

    let start = Instant::now();
    let mut samples = vec![sample(start, 0)];
    let sample_every = (n_pings / (args.samples as u64 + 1)).max(1);
    eprintln!(
        "soak: {n_pings} pings of {} beams at {} Hz ({} min), blocks {}/{}, {} workers",
        args.beams, args.rate, args.minutes, args.block_pings, args.overlap_pings, args.workers
    );
    for seq in 0..n_pings {
        let due = start + period.mul_f64(seq as f64);
        loop {
            let now = Instant::now();
            if now >= due {
                break;
            }
            if let Some(tile) = tap.next_tile(due - now)? {
                back.on_tile(&tile);
            }
        }
        let ping = service::frame::WireFrame::from_core(&maker.ping(session, seq));
        back.sent_at.insert(seq, Instant::now());
        if driver.publish(&ping.header, &ping.beams).is_ok() {
            sent += 1;
        } else {
            send_failed += 1;
        }
        if seq > 0 && seq % sample_every == 0 {
            samples.push(sample(start, sent));
            eprintln!(
                "  {:.0} s: {sent} pings sent, {} tiles back, service RSS {:.1} MB",
                start.elapsed().as_secs_f64(),
                back.tiles,
                samples.last().map_or(0, |s| s.rss_kb) as f64 / 1024.0
            );
        }
    }
    // The blocks in flight and the partial block (flushed after the silence deadline): wait
    // until the service accounts for every ping, or 120 s.
    let accounted = |s: &ServiceStatus| s.pings_accounted() + s.sequence_gaps >= sent;
    let deadline = Instant::now() + Duration::from_secs(120);
    while !tap.last_status().is_some_and(|s| accounted(&s)) && Instant::now() < deadline {
        if let Some(tile) = tap.next_tile(Duration::from_millis(500))? {
            back.on_tile(&tile);
        }
    }
    while let Some(tile) = tap.next_tile(Duration::from_millis(500))? {
        back.on_tile(&tile);
    }
    samples.push(sample(start, sent));
    let status = tap.last_status().unwrap_or_default();
    let lost_unaccounted = sent.saturating_sub(status.pings_accounted() + status.sequence_gaps);
    service.stop(Duration::from_secs(30));

    let Back {
        tiles,
        pings_in_tiles,
        mut latencies_ms,
        ..
    } = back;
    latencies_ms.sort_by(f64::total_cmp);
    let mb = |kb: u64| kb as f64 / 1024.0;
    let first = samples[0];
    let last = *samples.last().unwrap_or(&first);
    let in_run: Vec<Sample> = samples[1..samples.len().saturating_sub(1).max(1)].to_vec();
    let Memory {
        in_run_min,
        in_run_max,
        floor,
        peak,
        flat,
    } = memory(&in_run, last);
    let json = serde_json::json!({
        "minutes": args.minutes,
        "rate_hz": args.rate,
        "beams": args.beams,
        "block_pings": args.block_pings,
        "overlap_pings": args.overlap_pings,
        "workers": args.workers,
        "seed": args.seed,
        "pings_sent": sent,
        "pings_send_failed": send_failed,
        "pings_received": status.pings_received,
        "pings_in_tiles_status": status.pings_in_tiles,
        "pings_in_tiles_received": pings_in_tiles,
        "tiles_received": tiles,
        "tiles_missed": tap.stats().tiles_missed,
        "dropped_overload": status.dropped_overload,
        "blocks_dropped": status.blocks_dropped,
        "blocks_deadline": status.blocks_deadline,
        "sequence_gaps": status.sequence_gaps,
        "rejected": status.rejected_malformed + status.rejected_out_of_order,
        "pings_unaccounted": lost_unaccounted,
        "latency_ms_p50": percentile(&latencies_ms, 0.5),
        "latency_ms_p90": percentile(&latencies_ms, 0.9),
        "latency_ms_p99": percentile(&latencies_ms, 0.99),
        "latency_ms_max": latencies_ms.last().copied().unwrap_or(f64::NAN),
        "rss_start_mb": mb(first.rss_kb),
        "rss_in_run_min_mb": in_run_min,
        "rss_in_run_max_mb": in_run_max,
        "rss_floor_middle_third_mb": floor[0],
        "rss_floor_last_third_mb": floor[1],
        "hwm_middle_third_mb": peak[0],
        "rss_end_drained_mb": mb(last.rss_kb),
        "hwm_end_mb": mb(last.hwm_kb),
        "rss_flat": flat,
        "samples": samples,
    });
    let mut md = String::new();
    md.push_str("# swathclean soak\n\n");
    md.push_str(&format!(
        "Command: `swathclean-soak --minutes {} --rate {} --beams {} --block-pings {} --overlap-pings {} --workers {} --seed {} --out {}`.\n\n",
        args.minutes, args.rate, args.beams, args.block_pings, args.overlap_pings, args.workers, args.seed, args.out.display()
    ));
    md.push_str(&format!(
        "The service ran with `{}={}`, as deployed (`service::run::MALLOC_ARENA_MAX`).\n\n",
        service::run::MALLOC_ARENA_MAX.0,
        service::run::MALLOC_ARENA_MAX.1
    ));
    md.push_str(&format!(
        "Pings: {sent} sent ({send_failed} failed), {} received by the service, {} in tiles ({tiles} tiles, {} missed by the subscriber), {} dropped under overload ({} blocks), {} blocks at the deadline, {} sequence gaps, {} rejected, {lost_unaccounted} unaccounted.\n\n",
        status.pings_received,
        status.pings_in_tiles,
        tap.stats().tiles_missed,
        status.dropped_overload,
        status.blocks_dropped,
        status.blocks_deadline,
        status.sequence_gaps,
        status.rejected_malformed + status.rejected_out_of_order,
    ));
    md.push_str(&format!(
        "Ping-to-tile latency (send to arrival of the tile, includes waiting for the block to fill): p50 {:.0} ms, p90 {:.0} ms, p99 {:.0} ms, max {:.0} ms over {} pings.\n\n",
        percentile(&latencies_ms, 0.5),
        percentile(&latencies_ms, 0.9),
        percentile(&latencies_ms, 0.99),
        latencies_ms.last().copied().unwrap_or(f64::NAN),
        latencies_ms.len()
    ));
    md.push_str(&format!(
        "Service RSS: {:.1} MB at the start (before any ping); during the run {in_run_min:.1} to {in_run_max:.1} MB (a sample taken while a block solves holds its working memory); after the first third (the allocator's warm-up), the floor (the least sample) {:.1} MB over the middle third of the samples and {:.1} MB over the last ({:+.1} MB), the peak {:.1} MB after the middle third and {:.1} MB at the end ({:+.1} MB); {:.1} MB at the end, after the run drained. Flat (after the warm-up, the last third's floor and the final peak within 5 % or 2 MB of the middle third's; the drained end not above the in-run maximum): **{}**.\n\n",
        mb(first.rss_kb),
        floor[0],
        floor[1],
        floor[1] - floor[0],
        peak[0],
        peak[1],
        peak[1] - peak[0],
        mb(last.rss_kb),
        if flat { "yes" } else { "no" }
    ));
    md.push_str("| time s | pings sent | RSS MB | peak MB |\n|---:|---:|---:|---:|\n");
    for s in &samples {
        md.push_str(&format!(
            "| {:.0} | {} | {:.1} | {:.1} |\n",
            s.at_s,
            s.pings_sent,
            mb(s.rss_kb),
            mb(s.hwm_kb)
        ));
    }
    std::fs::write(args.out.join("soak.md"), &md)?;
    std::fs::write(
        args.out.join("soak.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    println!("{md}");
    Ok(())
}

#[cfg(test)]
mod memory_tests {
    use super::*;

    /// Samples of RSS and peak, MB.
    fn samples(rss_hwm: &[(f64, f64)]) -> Vec<Sample> {
        rss_hwm
            .iter()
            .enumerate()
            .map(|(k, &(rss, hwm))| Sample {
                at_s: k as f64,
                pings_sent: k as u64,
                rss_kb: (rss * 1024.0) as u64,
                hwm_kb: (hwm * 1024.0) as u64,
            })
            .collect()
    }

    #[test]
    fn a_warm_up_or_a_sample_taken_while_a_block_solves_is_no_growth_and_a_rising_floor_is() {
        // A mapping soak's samples: 41 MB between solves, one at 61.8 MB during one.
        let mut run = vec![(41.0, 60.9); 9];
        run.push((61.8, 62.5));
        run.push((41.0, 62.9));
        let m = memory(&samples(&run), samples(&[(41.0, 62.9)])[0]);
        assert_eq!(m.floor, [41.0, 41.0]);
        assert!(m.flat, "{m:?}");
        // Another's: the heap grows to a plateau in the first third, then stays.
        let warm = [
            36.0, 40.3, 42.3, 43.3, 43.3, 43.3, 43.3, 42.3, 42.3, 42.3, 42.3,
        ];
        let warm: Vec<(f64, f64)> = warm.iter().map(|&r| (r, 62.4)).collect();
        let m = memory(&samples(&warm), samples(&[(42.3, 62.4)])[0]);
        assert_eq!(m.floor.map(|v| (v * 10.0).round() / 10.0), [43.3, 42.3]);
        assert!(m.flat, "{m:?}");
        // A leak of 1 MB a sample raises the floor.
        let leak: Vec<(f64, f64)> = (0..12)
            .map(|k| (41.0 + k as f64, 61.0 + k as f64))
            .collect();
        let end = samples(&[(52.0, 72.0)])[0];
        assert!(!memory(&samples(&leak), end).flat);
        // A working set that grows raises the peak though the floor stays.
        let grows: Vec<(f64, f64)> = (0..12).map(|k| (41.0, 61.0 + k as f64)).collect();
        let end = samples(&[(41.0, 72.0)])[0];
        assert!(!memory(&samples(&grows), end).flat);
        // Memory kept after the run drained.
        let end = samples(&[(70.0, 72.0)])[0];
        assert!(!memory(&samples(&run), end).flat);
    }
}
