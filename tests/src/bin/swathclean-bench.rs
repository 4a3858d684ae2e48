//! `swathclean-bench [--quick] --out DIR`: the performance figures of swathclean, each beside a
//! baseline measured in the same run (STYLE.md section 10, DESIGN.md section 6), written to
//! `DIR/bench.md` (tables) and `DIR/bench.json`. `--memory` measures only the peak memory of
//! block solves (the model of `shared::config::solve_bytes`), into `DIR/memory.md`.
//!
//! Every solve runs in a child process of this binary (hidden subcommand `__solve JSON`), so
//! that the peak resident memory it reports is that solve's own and one solve cannot warm or
//! fragment the heap of the next. Progress goes to stderr.
#![allow(
    clippy::unwrap_used,
    clippy::print_stdout,
    reason = "a benchmark binary: the child's one JSON line goes to stdout, and a failed \
              measurement should stop the run loudly"
)]

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use shared::config::ServiceConfig;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::Instant;
use tests::bench::pipeline::{self, E2eResult, Profile};
use tests::bench::{self, SolveJob, SolveResult, Solver, formats, ipc, percentile};

/// The headline block (DESIGN.md: a block of 256 pings of 512 bins).
const BLOCK: (usize, usize) = (256, 512);
/// The core's default initial rank (`CleanParams::default().init_rank`).
const R0: usize = 16;
/// The core's default iteration cap.
const MAX_ITERS: usize = 200;
/// Interleaved rounds of the per-iteration timing pair at R0 (ours, then dense): a busy spell
/// of the shared machine falls on one round, and the median round is the headline.
const R0_ROUNDS: usize = 5;
/// Iteration cap of the scaling rows larger than the block in `--quick`.
const QUICK_CAP: usize = 30;
/// Blocks (pings x bins) whose peak memory per cell is measured, up to the service's worst
/// case of a default block of `MAX_BEAMS` bins (`ServiceConfig::worst_case_memory_bytes`).
const MEMORY_SIZES: [(usize, usize); 6] = [
    (64, 512),
    (256, 512),
    (256, 1024),
    (32, 4096),
    (64, 4096),
    (256, 4096),
];
/// Iteration cap of the memory rows: every buffer of the solve is allocated before the first
/// iteration, and the steps after the iteration run whatever the cap.
const MEMORY_ITERS: usize = 5;
/// Ping rate of the IPC and end-to-end runs, Hz (a shallow-water multibeam).
const RATE_HZ: f64 = 20.0;
/// Beams per ping of the IPC and end-to-end runs.
const N_BEAMS: usize = 512;
/// The default service profile (`deploy/config/service.toml`).
const MAPPING: Profile = Profile {
    name: "mapping",
    block_pings: 256,
    overlap_pings: 32,
    workers: 2,
};
/// Small blocks for low latency.
const NAVIGATION: Profile = Profile {
    name: "navigation",
    block_pings: 32,
    overlap_pings: 8,
    workers: 2,
};

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swathclean-bench: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    // Hidden subcommands: the child processes of the benchmark.
    match args.first().map(String::as_str) {
        Some("__solve") => {
            let job: SolveJob = serde_json::from_str(args.get(1).context("__solve needs a job")?)?;
            let result = bench::run_job(&job);
            println!("{}", serde_json::to_string(&result)?);
            return Ok(());
        }
        Some("__pong") => {
            let one_way = ipc::run_pong(args.get(1).context("__pong needs a prefix")?)?;
            println!("{}", serde_json::to_string(&one_way)?);
            return Ok(());
        }
        Some("__frames-rx") => {
            let latencies = ipc::run_frames_rx(args.get(1).context("__frames-rx needs a prefix")?)?;
            println!("{}", serde_json::to_string(&latencies)?);
            return Ok(());
        }
        Some("__serve") => {
            let config: ServiceConfig =
                serde_json::from_str(args.get(1).context("__serve needs a config")?)?;
            return service::run::serve(&config);
        }
        _ => {}
    }
    let mut quick = false;
    let mut memory_only = false;
    let mut out: Option<PathBuf> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--quick" => quick = true,
            "--memory" => memory_only = true,
            "--out" => out = Some(it.next().context("--out needs a directory")?.into()),
            "-h" | "--help" => {
                eprintln!("usage: swathclean-bench [--quick | --memory] --out DIR");
                return Ok(());
            }
            other => {
                bail!(
                    "unknown argument {other:?} (usage: swathclean-bench [--quick | --memory] --out DIR)"
                )
            }
        }
    }
    let out = out.context("--out DIR is required")?;
    // The children run from a private copy of this binary: a rebuild of the shared target
    // directory during the run (other builds share it) must not pull the executable away.
    let exe = std::env::temp_dir().join(format!("swathclean-bench-{}", std::process::id()));
    std::fs::copy(std::env::current_exe()?, &exe).context("copying the benchmark binary")?;
    let _ = CHILD_EXE.set(exe.clone());
    let result = if memory_only {
        run_memory(&out)
    } else {
        run_measured(quick, &out)
    };
    let _ = std::fs::remove_file(&exe);
    result
}

/// The executable the child processes run (a private copy of this binary).
static CHILD_EXE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();

fn child_exe() -> Result<PathBuf> {
    match CHILD_EXE.get() {
        Some(p) => Ok(p.clone()),
        None => Ok(std::env::current_exe()?),
    }
}

fn run_measured(quick: bool, out: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let started = Instant::now();
    let report = Report::measure(quick)?;
    let (md, js) = report.render(started.elapsed().as_secs_f64());
    std::fs::write(out.join("bench.md"), md)?;
    std::fs::write(out.join("bench.json"), serde_json::to_string_pretty(&js)?)?;
    eprintln!(
        "wrote {} and {} in {:.0} s",
        out.join("bench.md").display(),
        out.join("bench.json").display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `--memory`: only the memory rows and the headline block's full run, to `DIR/memory.md` and
/// `DIR/memory.json` (peak memory does not depend on how busy the machine is, as times do).
fn run_memory(out: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let started = Instant::now();
    eprintln!("swathclean-bench --memory:");
    let fast = solve_in_child(&job(Solver::Fast, BLOCK, R0, MAX_ITERS))?;
    let memory = MEMORY_SIZES
        .iter()
        .map(|&size| solve_in_child(&job(Solver::Fast, size, R0, MEMORY_ITERS)))
        .collect::<Result<Vec<_>>>()?;
    let mut md = format!(
        "# swathclean benchmark: memory\n\nCommand: `cargo run --release -p tests --bin swathclean-bench -- --memory --out DIR` ({:.0} s wall); the same table is part of `bench.md`.\n\n",
        started.elapsed().as_secs_f64()
    );
    let rows = render_memory_per_cell(&mut md, &fast, &memory);
    let js = json!({
        "command": "cargo run --release -p tests --bin swathclean-bench -- --memory --out DIR",
        "memory_per_cell": rows,
    });
    std::fs::write(out.join("memory.md"), md)?;
    std::fs::write(out.join("memory.json"), serde_json::to_string_pretty(&js)?)?;
    eprintln!("wrote {}", out.join("memory.md").display());
    Ok(())
}

/// The 1-minute load average (0 where unavailable).
fn load1() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0.0)
}

/// The table of peak memory per cell beside the estimate the service's memory check and
/// `swathclean clean`'s block check use (`memory`: one solve of each of `MEMORY_SIZES`; `fast`:
/// the headline block's full run), and its JSON (`bench.json`'s `memory_per_cell`).
fn render_memory_per_cell(md: &mut String, fast: &SolveResult, memory: &[SolveResult]) -> Value {
    use shared::config::{SOLVE_BYTES_PER_CELL, SOLVE_BYTES_PER_ROW, solve_bytes};
    let mib = |bytes: u64| bytes as f64 / f64::from(1 << 20);
    let _ = writeln!(md, "## Memory per cell of a block solve\n");
    let _ = writeln!(
        md,
        "Each row: one solve (`clean_block`, default knobs, R0 = {R0}, capped at {MEMORY_ITERS} iterations: its buffers are all allocated before the first, and the steps after the iteration run either way) of a simulated block with one sounding per cell, in its own child process; peak = the child's VmHWM after the solve minus before it (the scene excluded), so it counts the pages the solve touched, its output included. The estimate is `shared::config::solve_bytes`, cells x {SOLVE_BYTES_PER_CELL} B + (pings + bins) x {} KiB, which `ServiceConfig::worst_case_memory_bytes` (`serve --check`) and `swathclean clean`'s block check use. The headline block's full run ({} iterations) peaked at {:.1} MB ({:.0} B per cell).\n",
        SOLVE_BYTES_PER_ROW / 1024,
        fast.iterations,
        fast.solve_peak_mb(),
        per_cell(fast)
    );
    let _ = writeln!(
        md,
        "| M x I | cells | rank | iterations | peak MB (solve) | B per cell | estimate MB | estimate / peak |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    let mut rows = Vec::new();
    for r in memory {
        let estimate = mib(solve_bytes(r.job.m as u64, r.job.i as u64));
        let _ = writeln!(
            md,
            "| {}x{} | {} | {} | {} | {:.1} | {:.0} | {estimate:.1} | {:.2} |",
            r.job.m,
            r.job.i,
            r.job.m * r.job.i,
            r.rank,
            r.iterations,
            r.solve_peak_mb(),
            per_cell(r),
            estimate / r.solve_peak_mb().max(f64::MIN_POSITIVE)
        );
        rows.push(json!({
            "m": r.job.m, "i": r.job.i, "cells": r.job.m * r.job.i, "rank": r.rank,
            "iterations": r.iterations, "solve_peak_mb": r.solve_peak_mb(),
            "bytes_per_cell": per_cell(r), "estimate_mb": estimate,
        }));
    }
    let _ = writeln!(md);
    json!(rows)
}

/// The solve's peak memory per cell of its block, bytes.
fn per_cell(r: &SolveResult) -> f64 {
    r.hwm_after_kb.saturating_sub(r.hwm_before_kb) as f64 * 1024.0 / (r.job.m * r.job.i) as f64
}

/// Runs `job` in a child process of this binary and parses its result.
fn solve_in_child(job: &SolveJob) -> Result<SolveResult> {
    let exe = child_exe()?;
    let t = Instant::now();
    let output = Command::new(exe)
        .arg("__solve")
        .arg(serde_json::to_string(job)?)
        .output()
        .context("spawning the solve child")?;
    if !output.status.success() {
        bail!(
            "solve child {job:?} failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let r: SolveResult =
        serde_json::from_slice(&output.stdout).context("parsing the child's result")?;
    eprintln!(
        "  {:?} {}x{} R0={} -> rank {}, {} iterations ({}), {:.3} s solve, {:.1} s wall, z rmse {:.4} m",
        job.solver,
        job.m,
        job.i,
        job.rank,
        r.rank,
        r.iterations,
        r.stop,
        r.total_s,
        t.elapsed().as_secs_f64(),
        r.z_rmse_m
    );
    Ok(r)
}

fn job(solver: Solver, (m, i): (usize, usize), rank: usize, max_iters: usize) -> SolveJob {
    SolveJob {
        solver,
        m,
        i,
        rank,
        seed: 1,
        max_iters,
        no_prune: false,
        eb_from_start: false,
    }
}

/// One row of the scaling table.
struct ScaleRow {
    /// Ours, a full run.
    fast: SolveResult,
    /// Ours, a timing run at R0 with pruning off (the first iterations).
    fast_timing: SolveResult,
    /// Dense, the same timing run.
    dense: SolveResult,
}

/// Everything measured in one run.
struct Report {
    quick: bool,
    gflops_start: f64,
    gflops_end: f64,
    fast: SolveResult,
    /// Ours at R0, pruning off, a few iterations (the round of the median ratio).
    fast_r0: SolveResult,
    /// Ours at the final rank, pruning off, a few iterations.
    fast_rf: SolveResult,
    /// Dense at R0, pruning off, a few iterations (with `fast_r0`: the round of the median
    /// ratio).
    dense_r0: SolveResult,
    /// The per-iteration ratio at R0 of every round, in the order they ran.
    round_ratios: Vec<f64>,
    /// Ours with the dense baseline's model at R0 (the round of the median same-model ratio).
    same_r0: SolveResult,
    /// Dense at R0 of that same round.
    same_dense_r0: SolveResult,
    /// The same-model per-iteration ratio at R0 of every round, in the order they ran.
    same_round_ratios: Vec<f64>,
    /// Ours on a navigation-profile block (the end-to-end baseline).
    nav_fast: SolveResult,
    /// Dense at the fast solve's final rank for a few iterations.
    dense_rf: SolveResult,
    dense_iters: usize,
    /// `/proc/loadavg` (1 min) at the start of each phase: how busy the shared machine was.
    load: Vec<(&'static str, f64)>,
    /// Full runs of both on a small scene: is the dense baseline an honest one?
    check_fast: SolveResult,
    check_dense: SolveResult,
    scaling: Vec<ScaleRow>,
    /// One solve of each of `MEMORY_SIZES`, capped at `MEMORY_ITERS` iterations.
    memory: Vec<SolveResult>,
    ipc: ipc::IpcResult,
    /// The mapping profile first, then the navigation profile.
    e2e: Vec<E2eResult>,
    /// Reading speed of each sonar format beside its CSV.
    formats: Vec<formats::FormatRow>,
}

impl Report {
    fn measure(quick: bool) -> Result<Self> {
        eprintln!(
            "swathclean-bench ({}):",
            if quick { "quick" } else { "full" }
        );
        let gflops_start = bench::gemm_gflops(384, 5);
        eprintln!("  yardstick GEMM 384^3: {gflops_start:.1} GFLOP/s");

        let mut load = vec![("solver", load1())];
        eprintln!("solver on the {}x{} block:", BLOCK.0, BLOCK.1);
        let fast = solve_in_child(&job(Solver::Fast, BLOCK, R0, MAX_ITERS))?;
        // Timing runs of both solvers with pruning off, so that each stays at its rank, and with
        // empirical Bayes from the first iteration, so that every iteration does the work of a
        // late one: at R0 and at the full run's final rank.
        let dense_iters = if quick { 2 } else { 4 };
        // Ours runs one iteration more: the last iteration of a run may carry part of the
        // output assembly (`bench::SolveResult::iter_s`), so only the ones before it are compared.
        let timing = |solver, rank, iters| {
            solve_in_child(&SolveJob {
                no_prune: true,
                eb_from_start: true,
                ..job(solver, BLOCK, rank, iters)
            })
        };
        let final_rank = fast.rank.max(1);
        let mut r0_rounds = Vec::with_capacity(R0_ROUNDS);
        let mut same_rounds = Vec::with_capacity(R0_ROUNDS);
        for round in 0..R0_ROUNDS {
            let pair = (
                timing(Solver::Fast, R0, dense_iters + 1)?,
                timing(Solver::Dense, R0, dense_iters)?,
            );
            let same = timing(Solver::FastSameModel, R0, dense_iters + 1)?;
            eprintln!(
                "  per iteration at R0, round {} of {R0_ROUNDS}: ours {:.2} ms, ours in the \
                 baseline's model {:.2} ms, dense {:.1} ms",
                round + 1,
                1e3 * pair.0.mean_iter_s(0..dense_iters),
                1e3 * same.mean_iter_s(0..dense_iters),
                1e3 * pair.1.mean_iter_s(0..dense_iters)
            );
            same_rounds.push((same, pair.1.clone()));
            r0_rounds.push(pair);
        }
        let ratio = |(f, d): &(SolveResult, SolveResult)| {
            d.mean_iter_s(0..dense_iters) / f.mean_iter_s(0..dense_iters)
        };
        let mut order: Vec<usize> = (0..r0_rounds.len()).collect();
        order.sort_by(|&a, &b| ratio(&r0_rounds[a]).total_cmp(&ratio(&r0_rounds[b])));
        let round_ratios: Vec<f64> = r0_rounds.iter().map(ratio).collect();
        let (fast_r0, dense_r0) = r0_rounds.swap_remove(order[order.len() / 2]);
        let same_round_ratios: Vec<f64> = same_rounds.iter().map(ratio).collect();
        let mut same_order: Vec<usize> = (0..same_rounds.len()).collect();
        same_order.sort_by(|&a, &b| ratio(&same_rounds[a]).total_cmp(&ratio(&same_rounds[b])));
        let (same_r0, same_dense_r0) = same_rounds.swap_remove(same_order[same_order.len() / 2]);
        let fast_rf = timing(Solver::Fast, final_rank, dense_iters + 1)?;
        let dense_rf = timing(Solver::Dense, final_rank, dense_iters)?;

        let nav_fast = solve_in_child(&job(
            Solver::Fast,
            (NAVIGATION.block_pings, BLOCK.1),
            R0,
            MAX_ITERS,
        ))?;
        eprintln!("fit check (both to the end, small scene):");
        let check_size = if quick { (96, 64) } else { (200, 100) };
        let check_fast = solve_in_child(&job(Solver::Fast, check_size, R0, MAX_ITERS))?;
        let check_dense = solve_in_child(&job(Solver::Dense, check_size, R0, MAX_ITERS))?;

        load.push(("scaling", load1()));
        eprintln!("scaling:");
        // (size, R0): every row runs the dense baseline for a few iterations too. In --quick the
        // large rows stop at QUICK_CAP iterations (per-iteration times stay comparable; the
        // table says so in its `stop` column).
        let sizes: Vec<((usize, usize), usize)> = if quick {
            vec![
                ((64, 128), 16),
                ((64, 128), 32),
                ((1000, 500), 16),
                ((1000, 500), 32),
            ]
        } else {
            vec![
                ((64, 128), 16),
                ((64, 128), 32),
                ((128, 256), 16),
                ((256, 512), 32),
                ((512, 512), 16),
                ((512, 512), 32),
                ((1000, 500), 16),
                ((1000, 500), 32),
            ]
        };
        // The headline block is a row of its own (its timing runs are the first iterations of
        // the rows' timing runs, EB included).
        let mut scaling = vec![ScaleRow {
            fast: fast.clone(),
            fast_timing: fast_r0.clone(),
            dense: dense_r0.clone(),
        }];
        for (size, r0) in sizes {
            let large = size.0 * size.1 > BLOCK.0 * BLOCK.1;
            let cap = if quick && large { QUICK_CAP } else { MAX_ITERS };
            let fast = solve_in_child(&job(Solver::Fast, size, r0, cap))?;
            // Per-iteration comparison at R0: both solvers, pruning off, the first iterations.
            let iters = if quick && large { 1 } else { 2 };
            // Ours runs one iteration more: the last iteration of a run may carry part of the
            // output assembly, so only the ones before it are compared.
            let timing = |solver, iters| {
                solve_in_child(&SolveJob {
                    no_prune: true,
                    ..job(solver, size, r0, iters)
                })
            };
            let fast_timing = timing(Solver::Fast, iters + 1)?;
            let dense = timing(Solver::Dense, iters)?;
            scaling.push(ScaleRow {
                fast,
                fast_timing,
                dense,
            });
        }

        load.push(("memory", load1()));
        eprintln!("memory per cell:");
        let memory = MEMORY_SIZES
            .iter()
            .map(|&size| solve_in_child(&job(Solver::Fast, size, R0, MEMORY_ITERS)))
            .collect::<Result<Vec<_>>>()?;

        load.push(("formats", load1()));
        eprintln!("formats: reading each raw file and its CSV from memory into pings:");
        let formats = formats::measure(if quick { 0.3 } else { 1.5 })?;
        for r in &formats {
            eprintln!(
                "  .{}: {:.2} M soundings/s, its CSV {:.2} M soundings/s",
                r.format,
                r.raw_per_s / 1e6,
                r.csv_per_s / 1e6
            );
        }
        let exe = child_exe()?;
        let pid = std::process::id();
        load.push(("ipc", load1()));
        eprintln!("ipc: frames and raw iceoryx2 ping-pong, interleaved at {RATE_HZ} Hz:");
        let ipc_prefix = format!("swcbench{pid}i");
        let n_frames = if quick { 300 } else { 1200 };
        let ipc = ipc::measure(&exe, &ipc_prefix, RATE_HZ, n_frames, N_BEAMS);
        pipeline::remove_iceoryx2_files(&ipc_prefix);
        let ipc = ipc?;
        eprintln!(
            "  frames p50 {:.0} us p99 {:.0} us ({} of {}), raw one way p50 {:.0} us p99 {:.0} us, raw round trip p50 {:.0} us p99 {:.0} us",
            percentile(&ipc.frame_us, 50.0),
            percentile(&ipc.frame_us, 99.0),
            ipc.frame_us.len(),
            ipc.frames_sent,
            percentile(&ipc.raw_one_way_us, 50.0),
            percentile(&ipc.raw_one_way_us, 99.0),
            percentile(&ipc.raw_rtt_us, 50.0),
            percentile(&ipc.raw_rtt_us, 99.0)
        );

        let mut e2e = Vec::new();
        for (profile, n_pings) in [
            (MAPPING, if quick { 400 } else { 2000 }),
            (NAVIGATION, if quick { 300 } else { 1200 }),
        ] {
            eprintln!(
                "e2e: {} profile (M = {}, K = {}, {} workers), {n_pings} pings at {RATE_HZ} Hz:",
                profile.name, profile.block_pings, profile.overlap_pings, profile.workers
            );
            load.push((profile.name, load1()));
            let prefix = format!("swcbench{pid}{}", &profile.name[..1]);
            let r = pipeline::measure(&exe, &prefix, &profile, RATE_HZ, n_pings, N_BEAMS);
            pipeline::remove_iceoryx2_files(&prefix);
            let r = r?;
            eprintln!(
                "  {} tiles, {} of {} pings back; ping to tile p99 {:.0} ms, compute p99 {:.0} ms, service VmHWM {:.1} MB",
                r.tiles,
                r.pings_in_tiles,
                r.pings_sent,
                percentile(&r.ping_to_tile_ms, 99.0),
                percentile(&r.compute_ms, 99.0),
                r.service_hwm_kb as f64 / 1024.0
            );
            let st = &r.stream;
            eprintln!(
                "  stream: {} cleaned pings ({} bootstrap, {} dropped), received to published p50 {:.0} us p99 {:.0} us, solve p50 {:.0} us, agreement {:.4}, z rmse ratio {:.3}",
                st.pings,
                st.bootstrap,
                st.dropped,
                percentile(&st.received_to_published_us, 50.0),
                percentile(&st.received_to_published_us, 99.0),
                percentile(&st.solve_us, 50.0),
                st.agreement.unwrap_or(f64::NAN),
                st.rmse_ratio()
            );
            e2e.push(r);
        }
        let gflops_end = bench::gemm_gflops(384, 5);
        eprintln!("  yardstick GEMM 384^3: {gflops_end:.1} GFLOP/s");
        Ok(Self {
            quick,
            gflops_start,
            gflops_end,
            fast,
            fast_r0,
            fast_rf,
            dense_r0,
            round_ratios,
            same_r0,
            same_dense_r0,
            same_round_ratios,
            nav_fast,
            dense_rf,
            dense_iters,
            load,
            check_fast,
            check_dense,
            scaling,
            memory,
            ipc,
            e2e,
            formats,
        })
    }

    fn render(&self, wall_s: f64) -> (String, Value) {
        let f = &self.fast;
        let cells = (f.job.m * f.job.i) as f64;
        let n = self.dense_iters;
        // Per iteration: the mean over the same window of iterations (from the start of
        // empirical Bayes on) of the timing runs, pruning off in both, at R0 and at the final rank.
        let window = 0..n;
        let fast_r0_iter = self.fast_r0.mean_iter_s(window.clone());
        let dense_r0_iter = self.dense_r0.mean_iter_s(window.clone());
        let fast_rf_iter = self.fast_rf.mean_iter_s(window.clone());
        let dense_rf_iter = self.dense_rf.mean_iter_s(window);
        // Whole run, extrapolated: the dense setup plus the fast run's iteration count at the
        // dense per-iteration cost, all at R0 (high) or all at the final rank (low).
        let dense_setup = self.dense_r0.setup_s;
        let dense_whole_high = dense_setup + f.iterations as f64 * dense_r0_iter;
        let dense_whole_low = dense_setup + f.iterations as f64 * dense_rf_iter;
        let sp_iter_r0 = dense_r0_iter / fast_r0_iter;
        let sp_iter_rf = dense_rf_iter / fast_rf_iter;
        let same_r0_iter = self.same_r0.mean_iter_s(0..n);
        let same_dense_r0_iter = self.same_dense_r0.mean_iter_s(0..n);
        let sp_same = same_dense_r0_iter / same_r0_iter;
        let sp_whole_low = dense_whole_low / f.total_s;
        let sp_whole_high = dense_whole_high / f.total_s;
        let dense_cells_per_s = cells / dense_whole_low;

        let mut md = String::new();
        let _ = writeln!(md, "# swathclean benchmark\n");
        let _ = writeln!(
            md,
            "Command: `cargo run --release -p tests --bin swathclean-bench -- {}--out DIR` \
             ({:.0} s wall). Machine: {} cores shared with other work; every solve ran in its \
             own child process. Yardstick (sequential faer GEMM 384³): {:.1} GFLOP/s at the \
             start, {:.1} at the end; a large difference means the machine was busy and \
             absolute times are noisy: read the ratios.\n",
            if self.quick { "--quick " } else { "" },
            wall_s,
            std::thread::available_parallelism().map_or(0, |n| n.get()),
            self.gflops_start,
            self.gflops_end
        );
        let loads: Vec<String> = self
            .load
            .iter()
            .map(|(phase, l)| format!("{phase} {l:.2}"))
            .collect();
        let _ = writeln!(
            md,
            "Load average (1 min) at the start of each phase, on {} cores: {}.\n",
            std::thread::available_parallelism().map_or(0, |n| n.get()),
            loads.join(", ")
        );
        let _ = writeln!(
            md,
            "## Solver, one {}x{} block (scene of DESIGN.md section 6 at this size: 20 % missing, 5 % outliers), R0 = {}\n",
            f.job.m, f.job.i, f.job.rank
        );
        let _ = writeln!(
            md,
            "| | ours (separable-mask GEMMs) | dense Khatri-Rao baseline | ratio |"
        );
        let _ = writeln!(md, "|---|---|---|---|");
        let _ = writeln!(
            md,
            "| per iteration at R0 = {} ({n} iterations, pruning off, outlier prior updated from the first; the median of {} interleaved rounds, whose ratios were {}) | {:.2} ms | {:.1} ms | **{:.1}x** |",
            f.job.rank,
            self.round_ratios.len(),
            self.round_ratios
                .iter()
                .map(|r| format!("{r:.1}x"))
                .collect::<Vec<_>>()
                .join(", "),
            1e3 * fast_r0_iter,
            1e3 * dense_r0_iter,
            sp_iter_r0
        );
        let _ = writeln!(
            md,
            "| per iteration at R0 = {}, ours in the baseline's model (Gamma prior of the outliers, one noise precision per coordinate: like with like; median of the rounds' ratios {}) | {:.2} ms | {:.1} ms | **{:.1}x** |",
            f.job.rank,
            self.same_round_ratios
                .iter()
                .map(|r| format!("{r:.1}x"))
                .collect::<Vec<_>>()
                .join(", "),
            1e3 * same_r0_iter,
            1e3 * same_dense_r0_iter,
            sp_same
        );
        let _ = writeln!(
            md,
            "| per iteration at the final rank {} (same window, pruning off) | {:.2} ms | {:.1} ms | **{:.1}x** |",
            f.rank,
            1e3 * fast_rf_iter,
            1e3 * dense_rf_iter,
            sp_iter_rf
        );
        let _ = writeln!(
            md,
            "| setup (tensorise, scale, initialise) | {:.1} ms | {:.1} ms | |",
            1e3 * f.setup_s,
            1e3 * dense_setup
        );
        let _ = writeln!(
            md,
            "| whole run, {} iterations ({}) | {:.3} s measured | {:.1} - {:.1} s extrapolated | **{:.0}x - {:.0}x** |",
            f.iterations,
            f.stop,
            f.total_s,
            dense_whole_low,
            dense_whole_high,
            sp_whole_low,
            sp_whole_high
        );
        let _ = writeln!(
            md,
            "| cells per second (one core) | **{:.0}** | {:.0} (from the low extrapolation) | |",
            f.cells_per_s(),
            dense_cells_per_s
        );
        let _ = writeln!(
            md,
            "| z RMSE vs formula truth | {:.4} m | (not run to the end at this size) | |",
            f.z_rmse_m
        );
        let _ = writeln!(
            md,
            "| peak memory added by the solve | {:.1} MB | {:.1} MB chunked; the unchunked reference would hold a {:.2} GB Khatri-Rao product | |\n",
            f.solve_peak_mb(),
            self.dense_r0.solve_peak_mb(),
            (3 * f.job.m * f.job.i * R0 * R0 * 8) as f64 / 1e9
        );
        let _ = writeln!(
            md,
            "Per-iteration rows: separate timing runs of both solvers on the same block with \
             pruning off (so each stays at its rank) and the outlier prior updated from the first \
             iteration (the work of every late iteration), mean of {} iterations each. At R0 the pair \
             ran {} times, ours then dense each time, and the round of the median ratio is \
             shown: the machine is shared, and a busy spell lands on one round, not on one \
             solver. The dense baseline is \
             not run to the end at this size (minutes); its whole-run time is extrapolated to \
             our run's iteration count: *high* at R0 = {} throughout, *low* at the final rank \
             {} throughout, so the true dense time lies between them. The headline `speedup` \
             in bench.json is the per-iteration ratio at R0 of the shipped model (spike and \
             slab, noise per bin) against the baseline's (Gamma prior, pooled noise); \
             `speedup_same_model` runs ours in the baseline's model, like with like. The baseline forms its \
             tensor-sized Khatri-Rao products in chunks of pings (same flops, less memory), \
             which can only make it faster than the reference code.\n",
            n,
            self.round_ratios.len(),
            R0,
            f.rank
        );
        let (cf, cd) = (&self.check_fast, &self.check_dense);
        let _ = writeln!(
            md,
            "### Is the baseline honest? Both to the end on a {}x{} scene, R0 = {}\n",
            cf.job.m, cf.job.i, cf.job.rank
        );
        let _ = writeln!(md, "| | ours | dense | ratio |\n|---|---|---|---|");
        let _ = writeln!(
            md,
            "| z RMSE vs truth | {:.4} m | {:.4} m | {:.2} |",
            cf.z_rmse_m,
            cd.z_rmse_m,
            cd.z_rmse_m / cf.z_rmse_m
        );
        let _ = writeln!(
            md,
            "| final rank, iterations | {}, {} ({}) | {}, {} ({}) | |",
            cf.rank, cf.iterations, cf.stop, cd.rank, cd.iterations, cd.stop
        );
        let _ = writeln!(
            md,
            "| whole run | {:.3} s | {:.2} s | {:.0}x |\n",
            cf.total_s,
            cd.total_s,
            cd.total_s / cf.total_s
        );

        let _ = writeln!(md, "## Scaling of the solver\n");
        let _ = writeln!(
            md,
            "Each row: one full solve (default knobs, cap {MAX_ITERS} iterations{}) in its own child process; `ms/iter` is its mean over all its iterations (the rank falls as it goes). `dense ms/iter` and the ratio come from separate timing runs of both solvers at the same size and R0 with pruning off, the first 2 iterations (1 for the rows capped in --quick). Memory estimate = the child's VmHWM after the solve minus before it (the scene itself excluded).\n",
            if self.quick {
                format!("; rows larger than the block stop at {QUICK_CAP} in --quick")
            } else {
                String::new()
            }
        );
        let _ = writeln!(
            md,
            "| M x I | R0 | rank | iterations | stop | ms/iter (mean) | total s | cells/s | z RMSE m | peak MB (solve) | VmHWM MB (process) | dense ms/iter | dense/ours per iter at R0 |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        let mut rows_js = Vec::new();
        for row in &self.scaling {
            let s = &row.fast;
            let per_iter = s.mean_iter_s(0..s.iter_s.len());
            let k = row
                .dense
                .iter_s
                .len()
                .min(row.fast_timing.iter_s.len())
                .max(1);
            let di = row.dense.mean_iter_s(0..k);
            let (dense_ms, ratio) = (Some(1e3 * di), Some(di / row.fast_timing.mean_iter_s(0..k)));
            let _ = writeln!(
                md,
                "| {}x{} | {} | {} | {} | {} | {:.2} | {:.3} | {:.0} | {:.4} | {:.1} | {:.1} | {} | {} |",
                s.job.m,
                s.job.i,
                s.job.rank,
                s.rank,
                s.iterations,
                s.stop,
                1e3 * per_iter,
                s.total_s,
                s.cells_per_s(),
                s.z_rmse_m,
                s.solve_peak_mb(),
                s.hwm_after_kb as f64 / 1024.0,
                dense_ms.map_or("not run".into(), |v| format!("{v:.1}")),
                ratio.map_or("-".into(), |v| format!("{v:.1}x")),
            );
            rows_js.push(json!({
                "m": s.job.m, "i": s.job.i, "init_rank": s.job.rank, "rank": s.rank,
                "iterations": s.iterations, "stop": s.stop,
                "seconds_per_iteration": per_iter, "seconds": s.total_s, "setup_seconds": s.setup_s,
                "cells_per_s": s.cells_per_s(), "z_rmse_m": s.z_rmse_m,
                "solve_peak_mb": s.solve_peak_mb(), "process_vmhwm_mb": s.hwm_after_kb as f64 / 1024.0,
                "dense_seconds_per_iteration": dense_ms.map(|v| v / 1e3),
                "dense_over_ours_per_iteration": ratio,
            }));
        }
        let _ = writeln!(md);
        let memory_per_cell_js = render_memory_per_cell(&mut md, &self.fast, &self.memory);
        let ipc_js = self.render_ipc(&mut md);
        let (e2e_js, memory_js) = self.render_e2e(&mut md);
        let stream_js = self.render_stream(&mut md);
        let formats_js = self.render_formats(&mut md);

        let js = json!({
            "command": format!("cargo run --release -p tests --bin swathclean-bench -- {}--out DIR", if self.quick { "--quick " } else { "" }),
            "quick": self.quick,
            "wall_seconds": wall_s,
            "machine": {
                "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
                "yardstick_gemm384_gflops_start": self.gflops_start,
                "yardstick_gemm384_gflops_end": self.gflops_end,
                "load1_per_phase": self.load.iter().map(|(p, l)| json!({"phase": p, "load1": l})).collect::<Vec<_>>(),
            },
            "solver": {
                "block": format!("{}x{}", f.job.m, f.job.i),
                "init_rank": f.job.rank,
                "rank": f.rank,
                "iterations": f.iterations,
                "stop": f.stop,
                "seconds": f.total_s,
                "setup_seconds": f.setup_s,
                "seconds_per_iteration_first": fast_r0_iter,
                "seconds_per_iteration_final_rank": fast_rf_iter,
                "cells_per_s": f.cells_per_s(),
                "z_rmse_m": f.z_rmse_m,
                "solve_peak_mb": f.solve_peak_mb(),
                "dense_reference_cells_per_s": dense_cells_per_s,
                "dense_reference": {
                    "iterations_run": n,
                    "extrapolated": true,
                    "seconds_per_iteration_r0": dense_r0_iter,
                    "seconds_per_iteration_final_rank": dense_rf_iter,
                    "setup_seconds": dense_setup,
                    "whole_run_seconds_low": dense_whole_low,
                    "whole_run_seconds_high": dense_whole_high,
                    "solve_peak_mb_chunked": self.dense_r0.solve_peak_mb(),
                    "unchunked_khatri_rao_gb": (3 * f.job.m * f.job.i * R0 * R0 * 8) as f64 / 1e9,
                },
                "speedup": sp_iter_r0,
                "speedup_same_model": sp_same,
                "speedup_detail": {
                    "per_iteration_at_r0": sp_iter_r0,
                    "same_model_per_iteration_at_r0": sp_same,
                    "same_model_per_iteration_at_r0_rounds": self.same_round_ratios,
                    "same_model_seconds_per_iteration_r0": same_r0_iter,
                    "per_iteration_at_r0_rounds": self.round_ratios,
                    "per_iteration_at_final_rank": sp_iter_rf,
                    "whole_run_low": sp_whole_low,
                    "whole_run_high": sp_whole_high,
                },
                "fit_check": {
                    "block": format!("{}x{}", cf.job.m, cf.job.i),
                    "ours_z_rmse_m": cf.z_rmse_m, "dense_z_rmse_m": cd.z_rmse_m,
                    "ours_rank": cf.rank, "dense_rank": cd.rank,
                    "ours_iterations": cf.iterations, "dense_iterations": cd.iterations,
                    "ours_seconds": cf.total_s, "dense_seconds": cd.total_s,
                },
            },
            "scaling": rows_js,
            "memory_per_cell": memory_per_cell_js,
            "ipc": ipc_js,
            "e2e": e2e_js,
            "stream": stream_js,
            "memory": memory_js,
            "formats": formats_js,
        });
        (md, js)
    }
}

impl Report {
    /// The stream's table and `bench.json`'s `stream` (its headline keys from the mapping
    /// profile, whose large blocks load the workers most while the stream runs).
    fn render_stream(&self, md: &mut String) -> Value {
        let _ = writeln!(
            md,
            "## The stream: each ping cleaned on arrival (`sonar/pings-clean`), {RATE_HZ} Hz, {N_BEAMS} beams\n"
        );
        let _ = writeln!(
            md,
            "The same runs as the end-to-end table: the service in its own process with its \
             blocks solved on the workers at the same time, the cleaned pings received in the \
             benchmark process on a thread of their own. Latencies and the solve are of the \
             pings cleaned from a block's state; the pings marked bootstrap (the bootstrap \
             block's own, which wait for it, those held while the stream's helper thread \
             solves it, and those cleaned from the state of a bootstrap block before a block \
             of the workers' has converged) are timed apart (last column but one). \
             Received to published = the service's \
             receipt of a ping to its publication cleaned (the clean ping header's stamps); \
             stamp to subscriber = the driver's stamp to the subscriber's receipt (two \
             iceoryx2 hops and the solve), beside the raw iceoryx2 one-way hop of the IPC \
             table and the tiles' ping to tile of the same run. Solve = the streaming solve \
             alone (`swathclean_core::stream::clean_ping`; the state follows the ping after it \
             is published). \
             Verdicts = the service's own count of soundings whose stream verdict was the \
             block's, over every published tile; z RMSE = against the scene's truth at the \
             cells of every valid sounding of every cleaned ping (and after the bootstrap \
             only, in brackets), the stream's \
             surface beside the tile's at the same cells. Issue 29 asks for received to \
             published p99 at most 10 ms, the solve at most 1 ms median, verdicts at least \
             99 % the block's and z RMSE at most 1.2 x the block's.\n"
        );
        let _ = writeln!(
            md,
            "| profile | cleaned / bootstrap / of the bootstrap block / dropped / missed | received to published p50 / p99 | stamp to subscriber p50 / p99 | raw iceoryx2 one way p50 / p99 | solve p50 / p99 | verdicts as the block's | z RMSE stream / block (after the bootstrap) | bootstrap pings, received to published p50 / max | ping to tile p50 / p99 (same run) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
        let (raw50, raw99) = (
            percentile(&self.ipc.raw_one_way_us, 50.0),
            percentile(&self.ipc.raw_one_way_us, 99.0),
        );
        let mut profiles = Vec::new();
        for r in &self.e2e {
            let st = &r.stream;
            let rp = |q| percentile(&st.received_to_published_us, q);
            let sp = |q| percentile(&st.stamp_to_received_us, q);
            let solve = |q| percentile(&st.solve_us, q);
            let _ = writeln!(
                md,
                "| {} ({} x {N_BEAMS} blocks) | {} / {} / {} / {} / {} | {:.0} / **{:.0} µs** | {:.0} / {:.0} µs | {raw50:.0} / {raw99:.0} µs | **{:.0}** / {:.0} µs | **{:.2} %** of {} | {:.4} / {:.4} m (**{:.2}x**) ({:.4} / {:.4} m, {:.2}x) | {:.0} / {:.0} ms | {:.0} / {:.0} ms |",
                r.profile.name,
                r.profile.block_pings,
                st.pings,
                st.bootstrap,
                st.bootstrap_block,
                st.dropped,
                st.missed,
                rp(50.0),
                rp(99.0),
                sp(50.0),
                sp(99.0),
                solve(50.0),
                solve(99.0),
                100.0 * st.agreement.unwrap_or(f64::NAN),
                st.compared,
                st.rmse_stream_m,
                st.rmse_block_m,
                st.rmse_ratio(),
                st.rmse_stream_after_bootstrap_m,
                st.rmse_block_after_bootstrap_m,
                st.rmse_ratio_after_bootstrap(),
                percentile(&st.bootstrap_received_to_published_us, 50.0) / 1e3,
                percentile(&st.bootstrap_received_to_published_us, 100.0) / 1e3,
                percentile(&r.ping_to_tile_ms, 50.0),
                percentile(&r.ping_to_tile_ms, 99.0),
            );
            profiles.push(json!({
                "profile": r.profile.name,
                "block": format!("{}x{}", r.profile.block_pings, N_BEAMS),
                "ping_to_clean_p50_us": rp(50.0),
                "ping_to_clean_p99_us": rp(99.0),
                "stamp_to_subscriber_p50_us": sp(50.0),
                "stamp_to_subscriber_p99_us": sp(99.0),
                "solve_p50_us": solve(50.0),
                "solve_p99_us": solve(99.0),
                "verdict_agreement": st.agreement,
                "verdicts_compared": st.compared,
                "rmse_ratio": st.rmse_ratio(),
                "rmse_stream_m": st.rmse_stream_m,
                "rmse_block_m": st.rmse_block_m,
                "cells_scored": st.cells_scored,
                "pings_cleaned": st.pings,
                "pings_bootstrap": st.bootstrap,
                "pings_bootstrap_block": st.bootstrap_block,
                "bootstrap_received_to_published_p50_us": percentile(&st.bootstrap_received_to_published_us, 50.0),
                "bootstrap_received_to_published_max_us": percentile(&st.bootstrap_received_to_published_us, 100.0),
                "rmse_ratio_after_bootstrap": st.rmse_ratio_after_bootstrap(),
                "pings_dropped": st.dropped,
                "pings_missed": st.missed,
                "pings_sent": r.pings_sent,
                "blocks_dropped": r.blocks_dropped,
                "ping_to_tile_p50_ms": percentile(&r.ping_to_tile_ms, 50.0),
                "ping_to_tile_p99_ms": percentile(&r.ping_to_tile_ms, 99.0),
            }));
        }
        let _ = writeln!(md);
        let head = profiles.first().cloned().unwrap_or_else(|| json!({}));
        let pick = |key: &str| head.get(key).cloned().unwrap_or(Value::Null);
        json!({
            "profile": pick("profile"),
            "ping_to_clean_p99_us": pick("ping_to_clean_p99_us"),
            "ping_to_clean_p50_us": pick("ping_to_clean_p50_us"),
            "ping_to_clean_is": "the service's receipt of a ping to its publication cleaned, from the clean ping header's stamps, every ping after the bootstrap (the bootstrap's apart, under profiles)",
            "solve_p50_us": pick("solve_p50_us"),
            "verdict_agreement": pick("verdict_agreement"),
            "rmse_ratio": pick("rmse_ratio"),
            "rmse_ratio_after_bootstrap": pick("rmse_ratio_after_bootstrap"),
            "stamp_to_subscriber_p50_us": pick("stamp_to_subscriber_p50_us"),
            "stamp_to_subscriber_p99_us": pick("stamp_to_subscriber_p99_us"),
            "raw_iceoryx2_p50_us": raw50,
            "raw_iceoryx2_p99_us": raw99,
            "ping_to_tile_p50_ms": pick("ping_to_tile_p50_ms"),
            "ping_to_tile_p99_ms": pick("ping_to_tile_p99_ms"),
            "targets": {
                "ping_to_clean_p99_us": 10_000,
                "solve_p50_us": 1_000,
                "verdict_agreement": 0.99,
                "rmse_ratio": 1.2,
            },
            "profiles": profiles,
        })
    }

    fn render_formats(&self, md: &mut String) -> Value {
        let _ = writeln!(md, "## Reading the sonar formats\n");
        let _ = writeln!(
            md,
            "Each raw file of `shared/realdata` and the CSV of the same soundings beside it, both \
             from memory into the core's pings, as `swathclean clean` reads them (a sonar file \
             through `sonar::PingReader` and `LocalFrame`, a CSV through `csv::read` and \
             `to_pings`), in the same run.\n"
        );
        let _ = writeln!(
            md,
            "| format | file | soundings | raw M soundings/s | CSV M soundings/s | raw / CSV |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        let mut js = serde_json::Map::new();
        for r in &self.formats {
            let name = r
                .file
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
            let _ = writeln!(
                md,
                "| .{} | `{name}` | {} | {:.2} | {:.2} | {:.1} |",
                r.format,
                r.soundings,
                r.raw_per_s / 1e6,
                r.csv_per_s / 1e6,
                r.raw_per_s / r.csv_per_s
            );
            js.insert(format!("{}_soundings_per_s", r.format), r.raw_per_s.into());
            js.insert(
                format!("{}_csv_soundings_per_s", r.format),
                r.csv_per_s.into(),
            );
        }
        // The CSV rate over all three files' CSVs: total soundings over total time.
        let soundings: f64 = self.formats.iter().map(|r| r.soundings as f64).sum();
        let seconds: f64 = self
            .formats
            .iter()
            .map(|r| r.soundings as f64 / r.csv_per_s)
            .sum();
        js.insert("csv_soundings_per_s".into(), (soundings / seconds).into());
        let _ = writeln!(md);
        Value::Object(js)
    }

    fn render_ipc(&self, md: &mut String) -> Value {
        let r = &self.ipc;
        let half_rtt: Vec<f64> = r.raw_rtt_us.iter().map(|v| v / 2.0).collect();
        let one_way = &r.raw_one_way_us;
        let payload =
            size_of::<shared::wire::PingHeader>() + r.n_beams * size_of::<shared::wire::Beam>();
        let (f50, f99, fmax) = (
            percentile(&r.frame_us, 50.0),
            percentile(&r.frame_us, 99.0),
            percentile(&r.frame_us, 100.0),
        );
        let (o50, o99, omax) = (
            percentile(one_way, 50.0),
            percentile(one_way, 99.0),
            percentile(one_way, 100.0),
        );
        let _ = writeln!(
            md,
            "## IPC, event-driven, {} Hz, {}-beam frames ({payload} B)\n",
            r.rate_hz, r.n_beams
        );
        let _ = writeln!(
            md,
            "Both rows ran interleaved in one loop (a frame, then half a period later a raw round \
             trip), each receiver asleep in an iceoryx2 `WaitSet` on its listener, so both saw \
             the same machine load. Frame: `client::publisher::PingPublisher` in the benchmark \
             process to `service::ipc::ServiceIpc` (the service's own receive path) in a child, \
             header stamp to receipt on the host's realtime clock. Raw: bare iceoryx2 pub/sub + \
             event of the same `[Beam]` payload, echoed by a child; one way = the child's \
             receipt less the sender's stamp on the same realtime clock (one wake-up, as a \
             frame), beside half the round trip (which averages two wake-ups, so its tail is \
             lighter).\n"
        );
        let _ = writeln!(
            md,
            "| | p50 µs | p99 µs | max µs | samples |\n|---|---|---|---|---|"
        );
        let _ = writeln!(
            md,
            "| frame, driver send to service receive | {f50:.0} | **{f99:.0}** | {fmax:.0} | {} of {} sent |",
            r.frame_us.len(),
            r.frames_sent
        );
        let _ = writeln!(
            md,
            "| raw iceoryx2, one way (baseline) | {o50:.0} | {o99:.0} | {omax:.0} | {} |",
            one_way.len()
        );
        let _ = writeln!(
            md,
            "| raw iceoryx2, half the round trip | {:.0} | {:.0} | {:.0} | {} |",
            percentile(&half_rtt, 50.0),
            percentile(&half_rtt, 99.0),
            percentile(&half_rtt, 100.0),
            half_rtt.len()
        );
        let _ = writeln!(
            md,
            "| raw iceoryx2, round trip | {:.0} | {:.0} | {:.0} | {} |",
            percentile(&r.raw_rtt_us, 50.0),
            percentile(&r.raw_rtt_us, 99.0),
            percentile(&r.raw_rtt_us, 100.0),
            r.raw_rtt_us.len()
        );
        let _ = writeln!(
            md,
            "| ratio frame / raw one way | {:.1}x | {:.1}x | | |\n",
            f50 / o50,
            f99 / o99
        );
        json!({
            "rate_hz": r.rate_hz,
            "n_beams": r.n_beams,
            "payload_bytes": payload,
            "frames_sent": r.frames_sent,
            "frames_received": r.frame_us.len(),
            "frame_p50_us": f50,
            "frame_p99_us": f99,
            "frame_max_us": fmax,
            "raw_iceoryx2_p50_us": o50,
            "raw_iceoryx2_p99_us": o99,
            "raw_iceoryx2_max_us": omax,
            "raw_iceoryx2_is": "one way: the echo side's receipt less the sender's stamp, realtime clock, one wake-up, same payload, same run",
            "raw_iceoryx2_half_rtt_p50_us": percentile(&half_rtt, 50.0),
            "raw_iceoryx2_half_rtt_p99_us": percentile(&half_rtt, 99.0),
            "raw_iceoryx2_rtt_p50_us": percentile(&r.raw_rtt_us, 50.0),
            "raw_iceoryx2_rtt_p99_us": percentile(&r.raw_rtt_us, 99.0),
        })
    }

    fn render_e2e(&self, md: &mut String) -> (Value, Value) {
        let _ = writeln!(
            md,
            "## End to end: `service::run::serve` in a child, fed at {RATE_HZ} Hz with {N_BEAMS}-beam pings\n\nThe service ran with `{}={}`, as deployed (`service::run::MALLOC_ARENA_MAX`).\n",
            service::run::MALLOC_ARENA_MAX.0,
            service::run::MALLOC_ARENA_MAX.1
        );
        let _ = writeln!(
            md,
            "Ping to tile = send of a ping to arrival of the tile that holds it (every ping); it \
             includes waiting for the rest of the block, (M − K) / rate, by design. Last ping to \
             tile = the same for the tile's last ping. Block compute = the service's own \
             measurement in the tile header, with its workers running side by side on this \
             2-core machine; the baseline beside it is one standalone `clean_block` of the same \
             size in a child process of its own.\n"
        );
        let _ = writeln!(
            md,
            "| profile | M / K / workers | pings sent / in tiles / dropped (overload) | tiles | accumulation | block compute p50 / p99 | standalone block (baseline) | iterations (median) | last ping to tile p50 / p99 | ping to tile p50 / p99 |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
        let mut profiles = Vec::new();
        for (r, standalone) in self.e2e.iter().zip([&self.fast, &self.nav_fast]) {
            let p = &r.profile;
            let accumulation_s = (p.block_pings - p.overlap_pings) as f64 / r.rate_hz;
            let mut iters = r.iterations.clone();
            iters.sort_unstable();
            let median_iters = iters.get(iters.len() / 2).copied().unwrap_or(0);
            let _ = writeln!(
                md,
                "| {} | {} / {} / {} | {} / {} / {} | {} | {:.1} s | {:.0} / **{:.0} ms** | {:.0} ms ({} iterations) | {} | {:.0} / {:.0} ms | {:.0} / **{:.0} ms** |",
                p.name,
                p.block_pings,
                p.overlap_pings,
                p.workers,
                r.pings_sent,
                r.pings_in_tiles,
                r.pings_dropped,
                r.tiles,
                accumulation_s,
                percentile(&r.compute_ms, 50.0),
                percentile(&r.compute_ms, 99.0),
                1e3 * standalone.total_s,
                standalone.iterations,
                median_iters,
                percentile(&r.last_ping_to_tile_ms, 50.0),
                percentile(&r.last_ping_to_tile_ms, 99.0),
                percentile(&r.ping_to_tile_ms, 50.0),
                percentile(&r.ping_to_tile_ms, 99.0),
            );
            profiles.push(json!({
                "profile": p.name,
                "block": format!("{}x{}", p.block_pings, r.n_beams),
                "block_pings": p.block_pings,
                "overlap_pings": p.overlap_pings,
                "workers": p.workers,
                "rate_hz": r.rate_hz,
                "pings_sent": r.pings_sent,
                "pings_in_tiles": r.pings_in_tiles,
                "pings_dropped_overload": r.pings_dropped,
                "blocks_dropped_overload": r.blocks_dropped,
                "tiles": r.tiles,
                "accumulation_s": accumulation_s,
                "block_compute_p50_ms": percentile(&r.compute_ms, 50.0),
                "block_compute_p99_ms": percentile(&r.compute_ms, 99.0),
                "standalone_block_ms": 1e3 * standalone.total_s,
                "iterations_median": median_iters,
                "last_ping_to_tile_p50_ms": percentile(&r.last_ping_to_tile_ms, 50.0),
                "last_ping_to_tile_p99_ms": percentile(&r.last_ping_to_tile_ms, 99.0),
                "ping_to_tile_p50_ms": percentile(&r.ping_to_tile_ms, 50.0),
                "ping_to_tile_p99_ms": percentile(&r.ping_to_tile_ms, 99.0),
                "service_peak_rss_mb": r.service_hwm_kb as f64 / 1024.0,
            }));
        }
        let _ = writeln!(md);
        let map = &self.e2e[0];
        let mb = |kb: u64| kb as f64 / 1024.0;
        let first_rss = map.rss_kb_per_tile.first().copied().unwrap_or(0);
        let last_rss = map.rss_kb_per_tile.last().copied().unwrap_or(0);
        let _ = writeln!(md, "## Memory\n");
        let _ = writeln!(md, "| | value | baseline |\n|---|---|---|");
        let _ = writeln!(
            md,
            "| service peak RSS (VmHWM), mapping profile ({} x {N_BEAMS} blocks, {} workers) | **{:.1} MB** | one standalone {}x{} block in its own process: {:.1} MB VmHWM |",
            map.profile.block_pings,
            map.profile.workers,
            mb(map.service_hwm_kb),
            self.fast.job.m,
            self.fast.job.i,
            mb(self.fast.hwm_after_kb)
        );
        if let Some(nav) = self.e2e.get(1) {
            let _ = writeln!(
                md,
                "| service peak RSS (VmHWM), navigation profile ({} x {N_BEAMS} blocks, {} workers) | {:.1} MB | |",
                nav.profile.block_pings,
                nav.profile.workers,
                mb(nav.service_hwm_kb)
            );
        }
        let _ = writeln!(
            md,
            "| service RSS at the first / last of {} tiles (mapping) | {:.1} / {:.1} MB | growth {:+.1} MB over {} pings |",
            map.tiles,
            mb(first_rss),
            mb(last_rss),
            mb(last_rss) - mb(first_rss),
            map.pings_sent
        );
        let _ = writeln!(
            md,
            "| shared memory, `/dev/shm/<prefix>_*` (mapping: service, driver, tile subscriber) | {:.1} MB sized, {:.1} MB committed | |\n",
            map.shm_bytes.0 as f64 / 1e6,
            map.shm_bytes.1 as f64 / 1e6
        );
        let e2e_js = json!({
            "rate_hz": RATE_HZ,
            "block": format!("{}x{}", map.profile.block_pings, N_BEAMS),
            "workers": map.profile.workers,
            "block_compute_p99_ms": percentile(&map.compute_ms, 99.0),
            "ping_to_tile_p99_ms": percentile(&map.ping_to_tile_ms, 99.0),
            "ping_to_tile_p50_ms": percentile(&map.ping_to_tile_ms, 50.0),
            "last_ping_to_tile_p99_ms": percentile(&map.last_ping_to_tile_ms, 99.0),
            "standalone_block_ms": 1e3 * self.fast.total_s,
            "profiles": profiles,
        });
        let memory_js = json!({
            "service_peak_rss_mb": mb(map.service_hwm_kb),
            "profile": map.profile.name,
            "block": format!("{}x{}", map.profile.block_pings, N_BEAMS),
            "workers": map.profile.workers,
            "standalone_block_vmhwm_mb": mb(self.fast.hwm_after_kb),
            "rss_first_tile_mb": mb(first_rss),
            "rss_last_tile_mb": mb(last_rss),
            "pings": map.pings_sent,
            "shm_sized_mb": map.shm_bytes.0 as f64 / 1e6,
            "shm_committed_mb": map.shm_bytes.1 as f64 / 1e6,
        });
        (e2e_js, memory_js)
    }
}
