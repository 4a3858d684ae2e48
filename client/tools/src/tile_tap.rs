//! `tile-tap`: subscribes to the cleaned tiles of a pipeline and prints one status line per
//! tile; optionally writes the cells and verdicts as CSV, a PNG picture (raw soundings, cleaned
//! surface, verdicts in colour), and, given `fake-sonar`'s truth file, a JSON summary that
//! scores the tiles against the simulator's truth.
//!
//! Beside the tiles it receives the stream's cleaned pings (`sonar/pings-clean`, on a thread of
//! its own: `crate::stream_tap`) and prints their latency beside the tiles', with the stream's
//! agreement with the tiles from the service's status.
//!
//! It stops when the service's status shows every expected ping accounted for
//! (`--expect-pings`), when the service publishes its final status, after `--idle-timeout-s`
//! without any event, or on SIGINT / SIGTERM.
#![allow(
    clippy::print_stdout,
    reason = "a command-line tool that reports on stdout"
)]

use crate::label::{self, Canvas};
use crate::stream_tap::{StreamRecord, StreamTap};
use anyhow::Context as _;
use clap::Parser;
use client::process::now_ns;
use client::subscriber::{Tile, TileEvent, TileSubscriber};
use shared::config::IpcConfig;
use shared::wire::{ServiceStatus, stop_reason};
use std::collections::HashMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use swathclean_core::verdict::{CellClass, Flag};
use swathclean_sim::truth::TruthFile;
use swathclean_sim::{Survey, simulate};

/// Subscribe to `<prefix>/sonar/tiles` and report on every tile.
#[derive(Debug, Parser)]
#[command(name = "tile-tap", version, about)]
struct Args {
    /// iceoryx2 namespace of the pipeline (same as the service's `ipc.prefix`).
    #[arg(long, default_value = "swathclean")]
    prefix: String,
    /// iceoryx2 config file (TOML); iceoryx2's defaults without it.
    #[arg(long, value_name = "FILE")]
    iceoryx2_config: Option<PathBuf>,
    /// Write every cell as CSV: tile_seq,ping_seq,bin,x,y,z,sigma_z,class,n_soundings.
    #[arg(long, value_name = "FILE")]
    cells_csv: Option<PathBuf>,
    /// Write every verdict as CSV: tile_seq,ping_seq,beam,flag,residual_m,residual_sigma.
    #[arg(long, value_name = "FILE")]
    flags_csv: Option<PathBuf>,
    /// Write a picture: raw soundings (with --truth), cleaned surface, verdicts in colour.
    #[arg(long, value_name = "FILE")]
    png: Option<PathBuf>,
    /// fake-sonar's truth file: score the tiles against the simulator's truth.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// Write a JSON summary here.
    #[arg(long, value_name = "FILE")]
    summary: Option<PathBuf>,
    /// Stop once the service's status accounts for this many pings (in tiles or rejected), and
    /// exit non-zero if pings are missing: in holes between the tiles received and not counted
    /// as rejected or dropped by the service, or lost in a service restart.
    #[arg(long)]
    expect_pings: Option<u64>,
    /// Stop after this long without any tile or status, seconds.
    #[arg(long, default_value_t = 120)]
    idle_timeout_s: u64,
    /// Stop after this long in all, seconds (0: no limit).
    #[arg(long, default_value_t = 0)]
    timeout_s: u64,
    /// Do not print a line per tile.
    #[arg(long)]
    quiet: bool,
    /// Write every cleaned ping of the stream as CSV:
    /// session_id,ping_seq,bootstrap,n_soundings,rejected,rank,solve_us,ping_to_clean_ms.
    #[arg(long, value_name = "FILE")]
    clean_pings_csv: Option<PathBuf>,
    /// Do not subscribe to the stream's cleaned pings (`sonar/pings-clean`).
    #[arg(long)]
    no_stream: bool,
}

/// Entry point of `tile-tap` (the binary and the tests' shim both call it).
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
            eprintln!("tile-tap: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// A tile and when it arrived.
struct Received {
    tile: Tile,
    received_ns: u64,
}

fn accounted(status: &ServiceStatus) -> u64 {
    status.pings_in_tiles
        + status.rejected_malformed
        + status.rejected_out_of_order
        + status.dropped_overload
}

fn stop_name(code: u32) -> &'static str {
    match code {
        stop_reason::CONVERGED => "converged",
        stop_reason::ITERATION_CAP => "iteration-cap",
        stop_reason::DEADLINE => "deadline",
        _ => "no-data",
    }
}

fn tile_line(r: &Received) -> String {
    let h = &r.tile.header;
    let cells: u32 = h.cells_per_class.iter().sum::<u32>().max(1);
    let soundings: u32 = h.soundings_per_flag.iter().sum::<u32>().max(1);
    let rejected: u32 = h.soundings_per_flag[1..].iter().sum();
    let pct = |n: u32, of: u32| 100.0 * f64::from(n) / f64::from(of);
    let latency_ms = r.received_ns.saturating_sub(h.last_ping_time_ns) as f64 / 1e6;
    format!(
        "tile {:>4}  pings {:>6}-{:<6} ({:>3})  bins {:>4}  rank {:>2}  iters {:>3} {:<13}  kept {:5.1}%  completed {:4.1}%  replaced {:4.1}%  rejected {:4.1}% of {:>6}  compute {:>6.0} ms  latency {:>7.0} ms{}",
        h.tile_seq,
        h.first_ping_seq,
        h.last_ping_seq,
        h.n_pings,
        h.n_bins,
        h.rank,
        h.iterations,
        stop_name(h.stop_reason),
        pct(h.cells_per_class[0], cells),
        pct(h.cells_per_class[1], cells),
        pct(h.cells_per_class[2], cells),
        pct(rejected, soundings),
        soundings,
        h.compute_us as f64 / 1e3,
        latency_ms,
        if r.tile.gap > 0 {
            format!("  GAP {} tiles missed", r.tile.gap)
        } else {
            String::new()
        }
    )
}

fn run(args: Args) -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let mut ipc = IpcConfig::with_prefix(&args.prefix);
    if let Some(path) = &args.iceoryx2_config {
        ipc.iceoryx2_config.clone_from(path);
    }
    // The stream's subscriber first: a driver waiting for this tile subscriber then finds it.
    let stream = if args.no_stream {
        None
    } else {
        Some(StreamTap::start(&ipc, args.expect_pings, false)?)
    };
    let mut subscriber = TileSubscriber::create(&ipc, "tile-tap")?;
    let start = Instant::now();
    let idle = Duration::from_secs(args.idle_timeout_s);
    let mut tiles: Vec<Received> = Vec::new();
    let mut last_status: Option<ServiceStatus> = None;
    let mut pings_in_tiles = 0u64;
    let mut reason = "idle timeout";
    loop {
        if args.timeout_s > 0 && start.elapsed() > Duration::from_secs(args.timeout_s) {
            reason = "timeout";
            break;
        }
        let Some(event) = subscriber.next_event(idle)? else {
            if subscriber.stopped() {
                reason = "signal";
            }
            break;
        };
        match event {
            TileEvent::Tile(tile) => {
                let received = Received {
                    tile: *tile,
                    received_ns: now_ns(),
                };
                pings_in_tiles += u64::from(received.tile.header.n_pings);
                if !args.quiet {
                    println!("{}", tile_line(&received));
                }
                tiles.push(received);
            }
            TileEvent::Status(status) => {
                last_status = Some(status);
            }
        }
        if let Some(status) = last_status {
            // Done when the service accounts for every expected ping and we hold its last tile
            // (a late subscriber never sees the earlier ones).
            let next_tile = tiles.last().map_or(0, |r| r.tile.header.tile_seq + 1);
            let have_tiles = next_tile >= status.tiles_published;
            // A service that streams accounts for each accepted ping in the stream too
            // (streamed or dropped from it); its bootstrap pings come last, so wait for those.
            let streamed = status.pings_streamed + status.stream_pings_dropped;
            let accepted = status
                .pings_received
                .saturating_sub(status.rejected_malformed + status.rejected_out_of_order);
            let stream_done = stream.is_none() || streamed == 0 || streamed >= accepted;
            if let Some(expect) = args.expect_pings
                && accounted(&status) >= expect
                && have_tiles
                && stream_done
            {
                reason = "all expected pings accounted for";
                break;
            }
            if status.state == 2 && have_tiles {
                reason = "service stopped";
                break;
            }
        }
    }
    let stream = stream.map(StreamTap::finish).transpose()?;
    let stats = subscriber.stats();
    println!(
        "tile-tap: {} tiles, {} pings in tiles, {} tiles missed, {} pings missing in holes between tiles, {} service restarts, stopped: {reason}",
        tiles.len(),
        pings_in_tiles,
        stats.tiles_missed,
        stats.pings_missing,
        stats.service_restarts
    );

    if let Some(path) = &args.cells_csv {
        write_cells_csv(path, &tiles)?;
    }
    if let Some(path) = &args.flags_csv {
        write_flags_csv(path, &tiles)?;
    }
    if let (Some(path), Some(record)) = (&args.clean_pings_csv, &stream) {
        crate::stream_tap::write_csv(path, record)?;
    }
    let truth = match &args.truth {
        Some(path) => {
            let file = TruthFile::load(path)?;
            let survey = simulate(&file.scene);
            Some((file, survey))
        }
        None => None,
    };
    if let Some(path) = &args.png {
        write_png(path, &tiles, truth.as_ref().map(|(_, s)| s))?;
        println!("tile-tap: picture written to {}", path.display());
    }
    let mut summary = summarise(&tiles, last_status, stats.tiles_missed, truth.as_ref());
    summary["pings_missing"] = stats.pings_missing.into();
    summary["service_restarts"] = stats.service_restarts.into();
    if let Some(record) = &stream {
        summarise_stream(&mut summary, record, last_status);
        println!("tile-tap: {}", stream_line(&summary));
    }
    println!("tile-tap: {}", serde_json::to_string(&summary)?);
    if let Some(path) = &args.summary {
        std::fs::write(path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(expect) = args.expect_pings {
        // Holes between the tiles received are missing pings, except those the service counted
        // as rejected or dropped; a restarted service also counts what its predecessor lost.
        // Pings before the first tile received are not this subscriber's to judge (it may have
        // joined late).
        let (counted, lost_restart) = last_status.map_or((0, 0), |s| {
            (
                s.rejected_malformed + s.rejected_out_of_order + s.dropped_overload,
                s.pings_lost_restart,
            )
        });
        let missing = stats
            .pings_missing
            .saturating_sub(counted)
            .max(lost_restart);
        if missing > 0 {
            anyhow::bail!(
                "--expect-pings {expect}: {missing} pings are missing ({} in holes between tiles, {} tiles missed, {} service restarts, {lost_restart} lost in a restart by the service's count)",
                stats.pings_missing,
                stats.tiles_missed,
                stats.service_restarts
            );
        }
    }
    Ok(())
}

fn write_cells_csv(path: &Path, tiles: &[Received]) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(out, "tile_seq,ping_seq,bin,x,y,z,sigma_z,class,n_soundings")?;
    for r in tiles {
        let h = &r.tile.header;
        let n_bins = h.n_bins.max(1) as usize;
        for (i, c) in r.tile.cells.iter().enumerate() {
            writeln!(
                out,
                "{},{},{},{:.3},{:.3},{:.3},{:.4},{},{}",
                h.tile_seq,
                h.first_ping_seq + (i / n_bins) as u64,
                i % n_bins,
                h.origin_x_m + f64::from(c.dx_m),
                h.origin_y_m + f64::from(c.dy_m),
                h.origin_z_m + f64::from(c.dz_m),
                c.sigma_z_m,
                CellClass::from_code(c.class).name(),
                c.n_soundings
            )?;
        }
    }
    out.flush()?;
    Ok(())
}

fn write_flags_csv(path: &Path, tiles: &[Received]) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(out, "tile_seq,ping_seq,beam,flag,residual_m,residual_sigma")?;
    for r in tiles {
        let Some((header, verdicts)) = &r.tile.flags else {
            continue;
        };
        for v in verdicts {
            writeln!(
                out,
                "{},{},{},{},{:.4},{:.3}",
                header.tile_seq,
                v.ping_seq,
                v.beam,
                Flag::from_code(v.flag).name(),
                v.residual_m,
                v.residual_sigma
            )?;
        }
    }
    out.flush()?;
    Ok(())
}

/// The index of beam number `beam` within ping `seq` of the survey.
fn beam_index(survey: &Survey, seq: u64, beam: u32) -> Option<usize> {
    let ping = survey.pings.get(usize::try_from(seq).ok()?)?;
    let guess = beam as usize;
    if ping.beams.get(guess).is_some_and(|b| b.beam == beam) {
        return Some(guess);
    }
    ping.beams.iter().position(|b| b.beam == beam)
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * (sorted.len() - 1) as f64).round() as usize;
    sorted.get(rank.min(sorted.len() - 1)).copied()
}

fn summarise(
    tiles: &[Received],
    status: Option<ServiceStatus>,
    tiles_missed: u64,
    truth: Option<&(TruthFile, Survey)>,
) -> serde_json::Value {
    let pings_in_tiles: u64 = tiles.iter().map(|r| u64::from(r.tile.header.n_pings)).sum();
    // Ping-to-tile latency per ping: pings of a tile are evenly spaced between its first and
    // last ping's timestamps.
    let mut latencies_ms: Vec<f64> = Vec::new();
    for r in tiles {
        let h = &r.tile.header;
        let n = u64::from(h.n_pings);
        for i in 0..n {
            let span = h.last_ping_time_ns.saturating_sub(h.first_ping_time_ns);
            let t = h.first_ping_time_ns + if n > 1 { span * i / (n - 1) } else { 0 };
            latencies_ms.push(r.received_ns.saturating_sub(t) as f64 / 1e6);
        }
    }
    latencies_ms.sort_by(f64::total_cmp);
    let mut flags = [0u64; 6];
    let mut classes = [0u64; 4];
    for r in tiles {
        for (f, n) in flags.iter_mut().zip(r.tile.header.soundings_per_flag) {
            *f += u64::from(n);
        }
        for (c, n) in classes.iter_mut().zip(r.tile.header.cells_per_class) {
            *c += u64::from(n);
        }
    }
    let mut summary = serde_json::json!({
        "tiles": tiles.len(),
        "tiles_missed": tiles_missed,
        "pings_in_tiles": pings_in_tiles,
        "ping_to_tile_ms_p50": percentile(&latencies_ms, 0.5),
        "ping_to_tile_ms_p99": percentile(&latencies_ms, 0.99),
        "soundings_per_flag": Flag::ALL.iter().map(|f| (f.name(), flags[*f as usize])).collect::<HashMap<_, _>>(),
        "cells_per_class": CellClass::ALL.iter().map(|c| (c.name(), classes[*c as usize])).collect::<HashMap<_, _>>(),
        "compute_ms_total": tiles.iter().map(|r| r.tile.header.compute_us).sum::<u64>() as f64 / 1e3,
    });
    if let Some(s) = status {
        summary["pings_received"] = s.pings_received.into();
        summary["pings_rejected"] = (s.rejected_malformed + s.rejected_out_of_order).into();
        summary["rejected_malformed"] = s.rejected_malformed.into();
        summary["rejected_out_of_order"] = s.rejected_out_of_order.into();
        summary["dropped_overload"] = s.dropped_overload.into();
        summary["blocks_dropped"] = s.blocks_dropped.into();
        summary["blocks_deadline"] = s.blocks_deadline.into();
        summary["sequence_gaps"] = s.sequence_gaps.into();
        summary["beams_invalid"] = s.beams_invalid.into();
        summary["service_tiles_published"] = s.tiles_published.into();
    }
    if let Some((file, survey)) = truth {
        summary["pings_published"] = file.pings_published.into();
        let (mut sq, mut n_cells) = (0.0f64, 0u64);
        for r in tiles {
            let h = &r.tile.header;
            for c in &r.tile.cells {
                if CellClass::from_code(c.class) == CellClass::Empty {
                    continue;
                }
                let x = h.origin_x_m + f64::from(c.dx_m);
                let y = h.origin_y_m + f64::from(c.dy_m);
                let z = h.origin_z_m + f64::from(c.dz_m);
                let e = z - survey.seafloor.z(x, y);
                if e.is_finite() {
                    sq += e * e;
                    n_cells += 1;
                }
            }
        }
        let (mut noise, mut noise_rejected, mut floor, mut floor_rejected) =
            (0u64, 0u64, 0u64, 0u64);
        for r in tiles {
            let Some((_, verdicts)) = &r.tile.flags else {
                continue;
            };
            for v in verdicts {
                let Some(k) = beam_index(survey, v.ping_seq, v.beam) else {
                    continue;
                };
                let Some(t) = survey.truth.get(v.ping_seq as usize).and_then(|p| p.get(k)) else {
                    continue;
                };
                let rejected = Flag::from_code(v.flag).is_rejected();
                if t.kind.is_seafloor() {
                    floor += 1;
                    floor_rejected += u64::from(rejected);
                } else {
                    noise += 1;
                    noise_rejected += u64::from(rejected);
                }
            }
        }
        let ratio = |a: u64, b: u64| {
            if b > 0 {
                Some(a as f64 / b as f64)
            } else {
                None
            }
        };
        summary["rmse_z_m"] = (n_cells > 0).then(|| (sq / n_cells as f64).sqrt()).into();
        summary["cells_scored"] = n_cells.into();
        summary["outlier_recall"] = ratio(noise_rejected, noise).into();
        summary["false_reject"] = ratio(floor_rejected, floor).into();
        summary["outlier_precision"] =
            ratio(noise_rejected, noise_rejected + floor_rejected).into();
        summary["noise_soundings"] = noise.into();
        summary["seafloor_soundings"] = floor.into();
    }
    summary
}

/// Adds the stream's figures to `summary`: what arrived, its latency, and from the service's
/// status its agreement with the tiles.
fn summarise_stream(
    summary: &mut serde_json::Value,
    record: &StreamRecord,
    status: Option<ServiceStatus>,
) {
    let mut latencies: Vec<f64> = record.pings.iter().map(|p| p.latency_ms()).collect();
    latencies.sort_by(f64::total_cmp);
    let mut solve_us: Vec<f64> = record
        .pings
        .iter()
        // The stream's own solves (rank 0 is a ping of the bootstrap block itself).
        .filter(|p| p.header.rank != 0)
        .map(|p| f64::from(p.header.solve_us))
        .collect();
    solve_us.sort_by(f64::total_cmp);
    let bootstrap = record
        .pings
        .iter()
        .filter(|p| p.header.bootstrap != 0)
        .count();
    summary["clean_pings"] = record.pings.len().into();
    summary["clean_pings_bootstrap"] = bootstrap.into();
    summary["clean_pings_missed"] = record.stats.pings_missed.into();
    summary["clean_pings_out_of_order"] = record.stats.out_of_order.into();
    summary["ping_to_clean_ms_p50"] = percentile(&latencies, 0.5).into();
    summary["ping_to_clean_ms_p99"] = percentile(&latencies, 0.99).into();
    summary["stream_solve_us_p50"] = percentile(&solve_us, 0.5).into();
    if let Some(s) = status {
        summary["pings_streamed"] = s.pings_streamed.into();
        summary["pings_bootstrap"] = s.pings_bootstrap.into();
        summary["stream_pings_dropped"] = s.stream_pings_dropped.into();
        summary["stream_verdicts_compared"] = s.stream_verdicts_compared.into();
        summary["stream_verdict_disagreements"] = s.stream_verdict_disagreements.into();
        summary["stream_verdict_agreement"] = s.stream_agreement().into();
    }
}

/// The stream's line: its latency beside the tiles', and its agreement with them.
fn stream_line(summary: &serde_json::Value) -> String {
    let num = |key: &str| summary[key].as_f64().unwrap_or(f64::NAN);
    let count = |key: &str| summary[key].as_u64().unwrap_or(0);
    format!(
        "{} cleaned pings ({} bootstrap, {} missed, {} dropped by the service), ping to clean ping p50 {:.1} ms p99 {:.1} ms (ping to tile p50 {:.0} ms p99 {:.0} ms), stream solve p50 {:.0} us, verdicts as the tiles' on {:.2} % of {} soundings",
        count("clean_pings"),
        count("clean_pings_bootstrap"),
        count("clean_pings_missed"),
        count("stream_pings_dropped"),
        num("ping_to_clean_ms_p50"),
        num("ping_to_clean_ms_p99"),
        num("ping_to_tile_ms_p50"),
        num("ping_to_tile_ms_p99"),
        num("stream_solve_us_p50"),
        100.0 * num("stream_verdict_agreement"),
        count("stream_verdicts_compared"),
    )
}

/// A blue-to-yellow colour ramp for `t` in 0..=1.
fn ramp(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mut rgb = [0u8; 3];
    for (c, out) in rgb.iter_mut().enumerate() {
        *out = (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f).round() as u8;
    }
    rgb
}

fn flag_colour(flag: Flag) -> [u8; 3] {
    match flag {
        Flag::Accepted => [150, 150, 150],
        Flag::NoiseAbove => [230, 40, 40],
        Flag::NoiseBelow => [40, 90, 230],
        Flag::Outlier => [220, 0, 220],
        Flag::Invalid => [0, 0, 0],
        Flag::Feature => [255, 150, 0],
    }
}

/// Three panels side by side, one row per ping: raw sounding elevations (needs the truth
/// file's survey), the cleaned surface, and the verdicts (`FLAG_LEGEND`). Elevations share one
/// colour scale (2nd to 98th percentile of the cleaned surface); white is no data. Titles
/// above, the scale, the legend and the axes below (`label::framed`).
fn write_png(path: &Path, tiles: &[Received], survey: Option<&Survey>) -> anyhow::Result<()> {
    let png = picture(tiles, survey)?.png()?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))
}

/// The verdicts' colours and names, as `picture` draws them.
const FLAG_LEGEND: [(Flag, &str); 6] = [
    (Flag::Accepted, "accepted"),
    (Flag::NoiseAbove, "noise above"),
    (Flag::NoiseBelow, "noise below"),
    (Flag::Outlier, "outlier"),
    (Flag::Invalid, "invalid (sonar)"),
    (Flag::Feature, "feature"),
];

/// `write_png`'s picture.
fn picture(tiles: &[Received], survey: Option<&Survey>) -> anyhow::Result<Canvas> {
    let mut tiles: Vec<&Received> = tiles.iter().collect();
    tiles.sort_by_key(|r| (r.tile.header.session_id, r.tile.header.first_ping_seq));
    let mut row_of: HashMap<u64, usize> = HashMap::new();
    let mut rows = 0usize;
    for r in &tiles {
        for i in 0..u64::from(r.tile.header.n_pings) {
            row_of.insert(r.tile.header.first_ping_seq + i, rows);
            rows += 1;
        }
    }
    let n_bins = tiles
        .iter()
        .map(|r| r.tile.header.n_bins as usize)
        .max()
        .unwrap_or(0);
    let n_beams = tiles
        .iter()
        .filter_map(|r| r.tile.flags.as_ref())
        .flat_map(|(_, v)| v.iter().map(|v| v.beam as usize + 1))
        .max()
        .unwrap_or(0);
    anyhow::ensure!(rows > 0 && n_bins > 0, "no tiles to draw");
    let mut zs: Vec<f64> = Vec::new();
    for r in &tiles {
        let h = &r.tile.header;
        zs.extend(
            r.tile
                .cells
                .iter()
                .filter(|c| CellClass::from_code(c.class) != CellClass::Empty)
                .map(|c| h.origin_z_m + f64::from(c.dz_m))
                .filter(|z| z.is_finite()),
        );
    }
    zs.sort_by(f64::total_cmp);
    let lo = percentile(&zs, 0.02).unwrap_or(0.0);
    let hi = percentile(&zs, 0.98).unwrap_or(1.0).max(lo + 1e-3);
    let scale = |z: f64| ramp((z - lo) / (hi - lo));

    let gap = 4usize;
    let raw_width = if survey.is_some() { n_beams + gap } else { 0 };
    let width = raw_width + n_bins + gap + n_beams;
    let mut body = Canvas::new(width, rows);
    if let Some(survey) = survey {
        for (&seq, &row) in &row_of {
            let Some(ping) = survey.pings.get(seq as usize) else {
                continue;
            };
            for b in &ping.beams {
                let z = ping.header.origin_z_m + f64::from(b.dz_m);
                if (b.beam as usize) < n_beams && z.is_finite() {
                    body.put(b.beam as usize, row, scale(z));
                }
            }
        }
    }
    for r in &tiles {
        let h = &r.tile.header;
        let bins = h.n_bins.max(1) as usize;
        let Some(&row0) = row_of.get(&h.first_ping_seq) else {
            continue;
        };
        for (i, c) in r.tile.cells.iter().enumerate() {
            if CellClass::from_code(c.class) == CellClass::Empty {
                continue;
            }
            body.put(
                raw_width + i % bins,
                row0 + i / bins,
                scale(h.origin_z_m + f64::from(c.dz_m)),
            );
        }
        if let Some((_, verdicts)) = &r.tile.flags {
            for v in verdicts {
                if let Some(&row) = row_of.get(&v.ping_seq) {
                    body.put(
                        raw_width + n_bins + gap + v.beam as usize,
                        row,
                        flag_colour(Flag::from_code(v.flag)),
                    );
                }
            }
        }
    }
    let mut titles = Vec::new();
    if survey.is_some() {
        titles.push((0, "raw soundings, by beam"));
    }
    titles.push((raw_width, "cleaned surface, by bin"));
    titles.push((raw_width + n_bins + gap, "verdicts, by beam"));
    let legend = FLAG_LEGEND.map(|(f, name)| (flag_colour(f), name));
    let frame = label::Frame {
        titles: &titles,
        scale: Some(label::Scale {
            name: "elevation m",
            lo,
            hi,
            colour: &ramp,
        }),
        legend: &legend,
        notes: &[
            "one row per ping, the first at the top; across track left to right",
            "white: no data; the colours clip at the surface's 2nd and 98th percentiles",
        ],
    };
    Ok(label::framed(&body, &frame).0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::wire::{Cell, FlagsHeader, SoundingVerdict, TileHeader};

    /// A tile of 2 pings x 4 bins sloping across track, its soundings accepted but one.
    fn tile() -> Received {
        let (n_pings, n_bins) = (2u32, 4u32);
        let cells = (0..n_pings * n_bins)
            .map(|k| Cell {
                dx_m: 0.0,
                dy_m: 0.0,
                dz_m: (k % n_bins) as f32,
                sigma_z_m: 0.1,
                class: CellClass::Kept as u8,
                reserved: 0,
                n_soundings: 1,
            })
            .collect();
        let verdicts = (0..n_pings * n_bins)
            .map(|k| SoundingVerdict {
                ping_seq: u64::from(k / n_bins),
                beam: k % n_bins,
                residual_m: 0.0,
                residual_sigma: 0.0,
                flag: if k == 6 {
                    Flag::NoiseAbove
                } else {
                    Flag::Accepted
                } as u8,
                mb_flag: 0,
                reserved: [0; 2],
            })
            .collect();
        Received {
            tile: Tile {
                header: TileHeader {
                    n_pings,
                    n_bins,
                    origin_z_m: -10.0,
                    ..TileHeader::default()
                },
                cells,
                flags: Some((FlagsHeader::default(), verdicts)),
                gap: 0,
                ping_hole: 0,
            },
            received_ns: 0,
        }
    }

    #[test]
    fn the_picture_draws_the_surface_and_verdicts_under_their_titles() {
        let c = picture(&[tile()], None).expect("a picture");
        let top = label::HEADER_PX;
        // The cleaned surface from the left: bins 0 and 3 at the scale's ends.
        assert_eq!(c.at(0, top), ramp(0.0));
        assert_eq!(c.at(3, top + 1), ramp(1.0));
        // The verdicts after a gap of 4: the noise above in ping 1, beam 2.
        assert_eq!(c.at(4 + 4 + 2, top + 1), flag_colour(Flag::NoiseAbove));
        assert_eq!(c.at(4 + 4 + 1, top + 1), flag_colour(Flag::Accepted));
        // Titles above, the legend's red swatch below.
        let ink =
            |y0: usize, y1: usize| (y0..y1).any(|y| (0..c.width).any(|x| c.at(x, y) == label::INK));
        assert!(ink(0, top));
        let red = flag_colour(Flag::NoiseAbove);
        assert!(
            (top + 2..c.height).any(|y| (0..c.width).filter(|&x| c.at(x, y) == red).count() > 3)
        );
    }
}
