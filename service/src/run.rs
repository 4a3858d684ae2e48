//! `swathclean serve`: the onboard event loop. One I/O thread owns every iceoryx2 port and waits
//! on a `WaitSet` (frames listener with a silence deadline, the workers' "block done" listener,
//! a housekeeping interval); a fixed pool of worker threads cleans blocks fed through bounded
//! crossbeam channels.
//!
//! The I/O thread copies each frame into an owned `Ping`, validates it, feeds the swath
//! assembler, and hands full blocks to the workers with `try_send`: when the queue is full the
//! whole block is dropped and counted, so the frames side never blocks. Results come back in any
//! order and are published in block order through a reorder buffer: verdicts, then the tile,
//! then a status sample. The partial block is flushed when the sonar falls silent past the
//! deadline, when a driver dies, when the session changes, and on SIGTERM / SIGINT, after which
//! the blocks in flight are finished, the final status (state 2) is published and `run` returns.
//!
//! With `[stream] enabled` (the default) each accepted ping is also handed to the stream's own
//! thread (`crate::stream`) with `try_send`, and the I/O thread publishes the cleaned ping on
//! `sonar/pings-clean` as soon as it comes back; each published tile is compared with the
//! stream's verdicts of its pings and hands the block's posterior to the stream.

use crate::ipc::{ServiceIpc, WorkerWaker};
use crate::state::ServeState;
use crate::stream::{NextState, StateSlot, StreamDone, StreamJob, StreamVerdicts};
use crate::validate::{FrameCheck, FrameValidator};
use anyhow::Context as _;
use client::process::now_ns;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use shared::config::{BinMode, ServiceConfig};
use shared::wire::{
    Cell, FlagsHeader, LAYOUT_VERSION, ServiceStatus, SoundingVerdict, TileHeader, stop_reason,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use swathclean_core::block::{self, BlockParams, CleanedBlock, FeatureLedger};
use swathclean_core::clean::{FeatureParams, StopReason};
use swathclean_core::grid::Binning;
use swathclean_core::iho::{IhoOrder, VerdictParams};
use swathclean_core::stream::StreamState;
use swathclean_core::swath::{Assembler, Block, SwathParams};

/// `swathclean serve`: clean pings from the frames topic into tiles.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Config file (TOML, see deploy/config/service.toml); without it the documented defaults apply.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override `ipc.prefix` (the pipeline's iceoryx2 namespace).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Validate the config, print nothing else, and exit 0 (or non-zero with the reason).
    #[arg(long)]
    pub check: bool,
}

/// Runs `swathclean serve`.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(path) => ServiceConfig::load(path)?,
        None => {
            tracing::info!("no --config given, using the documented defaults");
            ServiceConfig::default()
        }
    };
    if let Some(prefix) = &args.prefix {
        config.ipc.prefix.clone_from(prefix);
    }
    config.validate()?;
    config.ipc.iceoryx2_config()?;
    if args.check {
        tracing::info!(
            worst_case_mib = config.worst_case_memory_bytes().div_ceil(1 << 20),
            stream_mib = if config.stream.enabled {
                config.stream_memory_bytes().div_ceil(1 << 20)
            } else {
                0
            },
            budget_mib = config.workers.memory_budget_mib,
            "config is valid"
        );
        return Ok(());
    }
    serve(&config)
}

/// The block parameters the config asks for.
pub fn block_params(config: &ServiceConfig) -> BlockParams {
    let mut params = BlockParams::default();
    params.grid.binning = match config.swath.bin_mode {
        BinMode::Beam => Binning::Beam,
        BinMode::Across if config.swath.bin_width_m > 0.0 => Binning::Across {
            width_m: config.swath.bin_width_m,
        },
        BinMode::Across => Binning::AcrossAuto,
    };
    if config.workers.iteration_cap > 0 {
        params.clean.max_iters = config.workers.iteration_cap;
    }
    params.verdicts = VerdictParams {
        order: IhoOrder::from_name(config.verdicts.order.name()).unwrap_or_default(),
        tvu_fraction: config.verdicts.tvu_fraction,
        order_sigmas: config.verdicts.order_sigmas,
    };
    params
}

/// A block on its way to a worker.
struct Job {
    block: Block,
}

/// A cleaned block on its way back.
struct Done {
    block: Block,
    cleaned: CleanedBlock,
    compute_us: u64,
    /// The stream's state after the block, if the stream is on and the fit finished.
    stream_state: Option<StreamState>,
}

/// A slot of the reorder buffer.
enum Outcome {
    Cleaned(Box<Done>),
    Dropped,
}

/// What woke the I/O thread (a closed set, handled in one `match`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wake {
    Frames,
    SonarSilent,
    WorkerDone,
    Housekeeping,
}

fn worker(
    index: usize,
    config: Arc<ServiceConfig>,
    params: Arc<BlockParams>,
    jobs: Receiver<Job>,
    results: Sender<Done>,
) {
    // The worker's own node: ports of `ipc::Service` cannot cross threads.
    let waker = match WorkerWaker::create(&config.ipc, index) {
        Ok(waker) => Some(waker),
        Err(e) => {
            tracing::error!(worker = index, error = %e, "no wake-up notifier, results wait for housekeeping");
            None
        }
    };
    let deadline_ms = config.workers.block_deadline_ms;
    for job in jobs {
        let span = tracing::info_span!("block", block_seq = job.block.block_seq, worker = index);
        let _enter = span.enter();
        let start = Instant::now();
        let deadline = (deadline_ms > 0).then(|| start + Duration::from_millis(deadline_ms));
        let mut keep_going = |_iteration: usize| deadline.is_none_or(|d| Instant::now() < d);
        let cleaned = block::clean_block(&job.block.pings, &params, &mut keep_going);
        let compute_us = u64::try_from(start.elapsed().as_micros()).unwrap_or(u64::MAX);
        tracing::debug!(
            compute_us,
            iterations = cleaned.fit.iterations,
            rank = cleaned.fit.rank,
            "block cleaned"
        );
        // A fit cut short by the deadline, or with nothing to fit, is no prior for the stream.
        let finished = matches!(
            cleaned.fit.stop,
            StopReason::Converged | StopReason::IterationCap
        );
        let stream_state = (config.stream.enabled && finished)
            .then(|| StreamState::from_block(&cleaned, &params, false))
            .flatten();
        let done = Done {
            block: job.block,
            cleaned,
            compute_us,
            stream_state,
        };
        if results.send(done).is_err() {
            break;
        }
        if let Some(waker) = &waker {
            waker.wake();
        }
    }
}

/// The wire form of one cleaned block's published rows.
struct WireTile {
    header: TileHeader,
    cells: Vec<Cell>,
    flags_header: FlagsHeader,
    verdicts: Vec<SoundingVerdict>,
}

fn stop_code(stop: StopReason) -> u32 {
    match stop {
        StopReason::Converged => stop_reason::CONVERGED,
        StopReason::IterationCap => stop_reason::ITERATION_CAP,
        StopReason::Deadline => stop_reason::DEADLINE,
        StopReason::NoData => stop_reason::NO_DATA,
    }
}

/// Builds the tile of rows `block.publish` of a cleaned block.
fn wire_tile(done: &Done, tile_seq: u64, published_time_ns: u64) -> WireTile {
    let block = &done.block;
    let cleaned = &done.cleaned;
    let rows = block.publish.start.min(cleaned.n_pings)..block.publish.end.min(cleaned.n_pings);
    let n_bins = cleaned.n_bins;
    let first = &block.pings[rows.start.min(block.pings.len().saturating_sub(1))];
    let last = &block.pings[rows
        .end
        .saturating_sub(1)
        .min(block.pings.len().saturating_sub(1))];
    let origin = [
        first.header.origin_x_m,
        first.header.origin_y_m,
        first.header.origin_z_m,
    ];
    let mut cells_per_class = [0u32; 4];
    let cells: Vec<Cell> = cleaned.cells[rows.start * n_bins..rows.end * n_bins]
        .iter()
        .map(|c| {
            cells_per_class[(c.class as usize).min(3)] += 1;
            Cell {
                dx_m: (c.x - origin[0]) as f32,
                dy_m: (c.y - origin[1]) as f32,
                dz_m: (c.z - origin[2]) as f32,
                sigma_z_m: c.sigma_z as f32,
                class: c.class as u8,
                reserved: 0,
                n_soundings: u16::try_from(c.n_soundings).unwrap_or(u16::MAX),
            }
        })
        .collect();
    let mut soundings_per_flag = [0u32; 6];
    let verdicts: Vec<SoundingVerdict> = cleaned
        .soundings
        .iter()
        .filter(|v| rows.contains(&(v.ping as usize)))
        .filter_map(|v| {
            let ping = block.pings.get(v.ping as usize)?;
            let beam = ping.beams.get(v.beam_idx as usize)?;
            soundings_per_flag[v.flag as usize] += 1;
            Some(SoundingVerdict {
                ping_seq: ping.header.seq,
                beam: beam.beam,
                residual_m: v.residual_m as f32,
                residual_sigma: v.residual_sigma as f32,
                flag: v.flag as u8,
                mb_flag: v.flag.mb_flag(),
                reserved: [0; 2],
            })
        })
        .collect();
    let fit = &cleaned.fit;
    let header = TileHeader {
        layout_version: LAYOUT_VERSION,
        n_pings: u32::try_from(rows.len()).unwrap_or(u32::MAX),
        n_bins: u32::try_from(n_bins).unwrap_or(u32::MAX),
        rank: u32::try_from(fit.rank).unwrap_or(u32::MAX),
        tile_seq,
        session_id: block.session_id,
        first_ping_seq: first.header.seq,
        last_ping_seq: last.header.seq,
        first_ping_time_ns: first.header.time_ns,
        last_ping_time_ns: last.header.time_ns,
        published_time_ns,
        origin_x_m: origin[0],
        origin_y_m: origin[1],
        origin_z_m: origin[2],
        compute_us: done.compute_us,
        iterations: u32::try_from(fit.iterations).unwrap_or(u32::MAX),
        stop_reason: stop_code(fit.stop),
        noise_sigma_m: fit.noise_sigma_m.map(|s| s as f32),
        cells_per_class,
        soundings_per_flag,
        reserved: 0,
    };
    let flags_header = FlagsHeader {
        layout_version: LAYOUT_VERSION,
        n_soundings: u32::try_from(verdicts.len()).unwrap_or(u32::MAX),
        tile_seq,
        session_id: block.session_id,
        first_ping_seq: first.header.seq,
    };
    WireTile {
        header,
        cells,
        flags_header,
        verdicts,
    }
}

/// The I/O thread's state.
struct Pipeline<'a> {
    ipc: &'a ServiceIpc,
    config: &'a ServiceConfig,
    assembler: Assembler,
    validator: FrameValidator,
    status: ServiceStatus,
    jobs: Option<Sender<Job>>,
    results: Receiver<Done>,
    reorder: BTreeMap<u64, Outcome>,
    next_block: u64,
    /// Which feature candidates were reported (each once over the overlapping blocks).
    features: FeatureLedger,
    /// Whether the last block's grid was too coarse for the feature pass.
    features_too_coarse: bool,
    /// Whether that was logged as a warning (once per run).
    warned_too_coarse: bool,
    next_tile_seq: u64,
    /// Set while the first ping after a restart that read a state file is still to come.
    resuming: bool,
    /// Whether a failure to write the state file was logged as a warning (once per run).
    warned_state: bool,
    silent: bool,
    degraded_since_tick: u64,
    /// The stream, if it is on.
    stream: Option<StreamLink>,
}

/// The I/O thread's side of the stream (`crate::stream`).
struct StreamLink {
    /// Pings to the stream's thread; `None` once closed at shutdown.
    jobs: Option<Sender<StreamJob>>,
    results: Receiver<StreamDone>,
    slot: Arc<StateSlot>,
    verdicts: StreamVerdicts,
    /// Pings dropped from the stream since the last housekeeping tick (logged there once).
    dropped_since_tick: u64,
    /// A flush the full queue refused, retried on the next wake-up.
    flush_pending: bool,
}

impl Pipeline<'_> {
    /// Takes every buffered frame; returns how many there were.
    ///
    /// Called on every kind of wake-up, not only on a frames notification: a driver may send
    /// (and notify) between the service creating its frames subscriber and its listener, and
    /// such frames must not wait for a notification that never comes.
    fn handle_frames(&mut self) -> anyhow::Result<u64> {
        let events = self.ipc.take_frame_events();
        let mut received = 0u64;
        while let Some(frame) = self.ipc.receive_frame()? {
            let received_ns = now_ns();
            received += 1;
            self.silent = false;
            self.status.pings_received += 1;
            let ping = frame.to_core();
            match self.validator.check(&frame.header, &ping) {
                FrameCheck::Reject(reason) => {
                    if reason.is_malformed() {
                        self.status.rejected_malformed += 1;
                    } else {
                        self.status.rejected_out_of_order += 1;
                    }
                    tracing::warn!(seq = ping.header.seq, ?reason, "frame rejected");
                }
                FrameCheck::Accept(mut notes) => {
                    if std::mem::take(&mut self.resuming) && !notes.new_session {
                        // The session the state file names goes on: the pings between its
                        // last published one and this were lost with the previous service.
                        self.status.sessions += 1;
                        self.status.pings_lost_restart += notes.gap;
                        if notes.gap > 0 {
                            tracing::warn!(
                                session_id = ping.header.session_id,
                                seq = ping.header.seq,
                                lost = notes.gap,
                                "driver session resumed after a restart: pings lost"
                            );
                        } else {
                            tracing::info!(
                                session_id = ping.header.session_id,
                                seq = ping.header.seq,
                                "driver session resumed after a restart"
                            );
                        }
                        notes.gap = 0;
                    }
                    if notes.new_session {
                        self.status.sessions += 1;
                        tracing::info!(
                            session_id = ping.header.session_id,
                            seq = ping.header.seq,
                            "driver session started"
                        );
                    }
                    if notes.gap > 0 {
                        self.status.sequence_gaps += notes.gap;
                        tracing::warn!(seq = ping.header.seq, missing = notes.gap, "sequence gap");
                    }
                    if notes.time_reversed {
                        self.status.time_reversals += 1;
                        tracing::warn!(seq = ping.header.seq, "timestamp ran backwards");
                    }
                    if notes.invalid_beams > 0 {
                        self.status.beams_invalid += u64::from(notes.invalid_beams);
                        tracing::debug!(
                            seq = ping.header.seq,
                            invalid = notes.invalid_beams,
                            "invalid beams"
                        );
                    }
                    self.stream_ping(&ping, received_ns);
                    for block in self.assembler.push(ping) {
                        self.dispatch(block);
                    }
                }
            }
            let every = self.config.timing.status_every_pings;
            if every > 0 && self.status.pings_received.is_multiple_of(every) {
                self.publish_status(0);
            }
        }
        if events.driver_died {
            tracing::warn!("a frames publisher died, flushing the partial block");
            self.flush();
        }
        Ok(received)
    }

    fn dispatch(&mut self, block: Block) {
        let Some(jobs) = &self.jobs else { return };
        let block_seq = block.block_seq;
        let n_publish = block.publish.len() as u64;
        match jobs.try_send(Job { block }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.status.dropped_overload += n_publish;
                self.status.blocks_dropped += 1;
                self.degraded_since_tick += 1;
                self.reorder.insert(block_seq, Outcome::Dropped);
                tracing::warn!(
                    block_seq,
                    pings = n_publish,
                    "worker queue full, block dropped"
                );
            }
        }
    }

    /// Hands a copy of an accepted ping to the stream; a full queue drops it from the stream
    /// and counts it (the frames side never blocks).
    fn stream_ping(&mut self, ping: &swathclean_core::ping::Ping, received_ns: u64) {
        let Some(link) = &mut self.stream else { return };
        let Some(jobs) = &link.jobs else { return };
        let job = StreamJob::Ping {
            ping: ping.clone(),
            received_ns,
        };
        if jobs.try_send(job).is_err() {
            self.status.stream_pings_dropped += 1;
            link.dropped_since_tick += 1;
            self.degraded_since_tick += 1;
            tracing::debug!(
                seq = ping.header.seq,
                "stream queue full, ping not streamed"
            );
        }
    }

    /// Asks the stream to clean what its bootstrap holds (retried later if its queue is full).
    fn flush_stream(&mut self) {
        let Some(link) = &mut self.stream else { return };
        let Some(jobs) = &link.jobs else { return };
        link.flush_pending = jobs.try_send(StreamJob::Flush).is_err();
    }

    /// Publishes every cleaned ping the stream has sent back, and a status sample every
    /// `timing.status-every-pings` of them (a driver pacing itself to the stream reads it).
    fn collect_stream(&mut self) {
        let before = self.status.pings_streamed;
        while let Some(link) = &self.stream
            && let Ok(done) = link.results.try_recv()
        {
            self.publish_clean_ping(done);
        }
        let every = self.config.timing.status_every_pings;
        if every > 0 && before / every != self.status.pings_streamed / every {
            self.publish_status(0);
        }
    }

    fn publish_clean_ping(&mut self, done: StreamDone) {
        let (header, soundings) = crate::stream::wire_clean_ping(&done, now_ns());
        let published = self.ipc.publish_clean_ping(&header, &soundings);
        let h = &done.ping.header;
        if let Some(link) = &mut self.stream {
            link.verdicts.insert(
                h.session_id,
                h.seq,
                crate::stream::flag_codes(&done.cleaned),
            );
        }
        match published {
            Ok(()) => {
                self.status.pings_streamed += 1;
                self.status.pings_bootstrap += u64::from(done.cleaned.bootstrap);
            }
            Err(e) => {
                self.status.stream_pings_dropped += 1;
                tracing::debug!(error = %e, seq = h.seq, "cleaned ping not published");
            }
        }
    }

    /// Compares a published block's verdicts with the stream's and hands its posterior to the
    /// stream.
    fn stream_block(&mut self, done: &mut Done) -> crate::stream::Agreement {
        let Some(link) = &mut self.stream else {
            return crate::stream::Agreement::default();
        };
        let block = &done.block;
        let rows = block.publish.start.min(done.cleaned.n_pings)
            ..block.publish.end.min(done.cleaned.n_pings);
        let found = link.verdicts.compare(
            block.session_id,
            rows,
            |row| block.pings.get(row).map(|p| p.header.seq),
            &done.cleaned.soundings,
        );
        self.status.stream_verdicts_compared += found.compared;
        self.status.stream_verdict_disagreements += found.disagreements;
        if let Some(state) = done.stream_state.take() {
            link.slot.put(NextState {
                session_id: block.session_id,
                block_seq: block.block_seq,
                state,
                last_seq: block.pings.last().map(|p| p.header.seq),
            });
        }
        found
    }

    fn flush(&mut self) {
        self.flush_stream();
        if let Some(block) = self.assembler.flush() {
            tracing::info!(
                block_seq = block.block_seq,
                pings = block.publish.len(),
                "flushing partial block"
            );
            self.dispatch(block);
        }
    }

    fn collect_results(&mut self) -> anyhow::Result<()> {
        while let Ok(done) = self.results.try_recv() {
            self.reorder
                .insert(done.block.block_seq, Outcome::Cleaned(Box::new(done)));
        }
        self.publish_ready()
    }

    fn publish_ready(&mut self) -> anyhow::Result<()> {
        while let Some(outcome) = self.reorder.remove(&self.next_block) {
            self.next_block += 1;
            let Outcome::Cleaned(mut done) = outcome else {
                continue;
            };
            let tile = wire_tile(&done, self.next_tile_seq, now_ns());
            let published = self.ipc.publish_tile(
                &tile.header,
                &tile.cells,
                &tile.flags_header,
                &tile.verdicts,
            );
            // The features are logged whether or not the tile went out (they were found in the
            // pings; the line says which), and the ledger then knows this block's.
            self.report_features(&done, published.is_ok());
            // The same for the stream: the block's fit is good whether or not it went out.
            let agreement = self.stream_block(&mut done);
            if let Err(e) = published {
                // The pings were cleaned but could not be delivered: count them as dropped.
                tracing::error!(error = %e, block_seq = done.block.block_seq, "tile not published");
                self.status.dropped_overload += u64::from(tile.header.n_pings);
                continue;
            }
            self.next_tile_seq += 1;
            self.save_state(&tile.header);
            self.status.tiles_published += 1;
            self.status.pings_in_tiles += u64::from(tile.header.n_pings);
            self.status.compute_us_total += done.compute_us;
            if done.cleaned.fit.stop == StopReason::Deadline {
                self.status.blocks_deadline += 1;
                self.degraded_since_tick += 1;
                tracing::warn!(
                    block_seq = done.block.block_seq,
                    "block stopped at its deadline"
                );
            }
            tracing::info!(
                tile_seq = tile.header.tile_seq,
                first_ping_seq = tile.header.first_ping_seq,
                pings = tile.header.n_pings,
                bins = tile.header.n_bins,
                rank = tile.header.rank,
                iterations = tile.header.iterations,
                compute_us = done.compute_us,
                stream_compared = agreement.compared,
                stream_disagreements = agreement.disagreements,
                "tile published"
            );
            self.publish_status(0);
        }
        Ok(())
    }

    /// Logs each feature candidate of a cleaned block once over the overlapping blocks
    /// (`FeatureLedger`), saying whether its tile went out.
    fn report_features(&mut self, done: &Done, tile_published: bool) {
        let coarse = done.cleaned.features_too_coarse;
        let block_seq = done.block.block_seq;
        match (coarse, self.features_too_coarse) {
            // A warning the first time; later changes (a depth about the limit would switch
            // at every block) at debug level.
            (Some([along_m, across_m]), false) if !self.warned_too_coarse => {
                self.warned_too_coarse = true;
                tracing::warn!(
                    along_m,
                    across_m,
                    limit_m = FeatureParams::default().max_cell_m(),
                    block_seq,
                    "cells too coarse for feature candidates: none looked for while they are"
                );
            }
            (Some(_), false) => tracing::debug!(block_seq, "cells too coarse for features"),
            (None, true) => tracing::debug!(block_seq, "cells fine enough for features"),
            _ => {}
        }
        self.features_too_coarse = coarse.is_some();
        let pings = &done.block.pings;
        let span = match (pings.first(), pings.last()) {
            (Some(a), Some(b)) => a.header.seq..b.header.seq.saturating_add(1),
            _ => 0..0,
        };
        let report = self.features.admit(
            &done.cleaned.features,
            done.block.session_id,
            span,
            &done.block.publish,
        );
        for f in &report {
            if let Some(ping) = pings.get(f.ping) {
                tracing::info!(
                    ping_seq = ping.header.seq,
                    x = f.x,
                    y = f.y,
                    top_z = f.top_z,
                    height_m = f.height_m,
                    width_m = f.width_m,
                    cells = f.cells,
                    tile_published,
                    "feature candidate"
                );
            }
        }
    }

    /// Rewrites the state file after a published tile (see `crate::state`). A failure is
    /// logged and cleaning goes on: the state only matters to a restarted service.
    fn save_state(&mut self, header: &TileHeader) {
        let path = &self.config.state.file;
        if path.as_os_str().is_empty() {
            return;
        }
        let state = ServeState {
            session_id: header.session_id,
            last_ping_seq: header.last_ping_seq,
            next_tile_seq: self.next_tile_seq,
        };
        if let Err(e) = crate::state::store(path, &state) {
            if std::mem::replace(&mut self.warned_state, true) {
                tracing::debug!(error = %e, "state file not written");
            } else {
                tracing::warn!(
                    error = %e,
                    "state file not written: a restarted service will not know where this one stopped"
                );
            }
        }
    }

    fn publish_status(&mut self, state: u32) {
        self.status.layout_version = LAYOUT_VERSION;
        self.status.time_ns = now_ns();
        self.status.state = if state == 0 && self.degraded_since_tick > 0 {
            1
        } else {
            state
        };
        if let Err(e) = self.ipc.publish_status(&self.status) {
            tracing::debug!(error = %e, "status not published");
        }
    }

    fn on_wake(&mut self, wake: Wake) -> anyhow::Result<()> {
        match wake {
            Wake::Frames => {
                self.handle_frames()?;
            }
            Wake::SonarSilent => {
                // Frames whose notification was missed would otherwise look like silence.
                if self.handle_frames()? == 0 && !self.silent {
                    self.silent = true;
                    self.status.sonar_silences += 1;
                    tracing::warn!(
                        pending = self.assembler.pending_unpublished(),
                        "sonar silent past the deadline"
                    );
                    self.flush();
                    self.ipc.node().try_cleanup_dead_nodes();
                }
            }
            Wake::WorkerDone => self.ipc.take_done_events(),
            Wake::Housekeeping => {
                self.handle_frames()?;
                if self.stream.as_ref().is_some_and(|link| link.flush_pending) {
                    self.flush_stream();
                }
                if let Some(link) = &mut self.stream
                    && link.dropped_since_tick > 0
                {
                    tracing::warn!(
                        dropped = std::mem::take(&mut link.dropped_since_tick),
                        total = self.status.stream_pings_dropped,
                        "stream queue full, pings not streamed (their tiles still carry them)"
                    );
                }
                let cleaned = self.ipc.node().try_cleanup_dead_nodes();
                if cleaned.cleanups > 0 {
                    tracing::info!(nodes = cleaned.cleanups, "dead nodes cleaned up");
                }
                self.publish_status(0);
                self.degraded_since_tick = 0;
            }
        }
        Ok(())
    }

    /// Flushes, finishes every block in flight and publishes the final status.
    fn shut_down(
        &mut self,
        workers: Vec<std::thread::JoinHandle<()>>,
        stream: Option<std::thread::JoinHandle<()>>,
    ) -> anyhow::Result<()> {
        // Frames that arrived before the signal are still cleaned.
        self.handle_frames()?;
        // The stream first: it is quick, and its verdicts are then there for the last tiles.
        // Closing its queue makes it clean what its bootstrap holds and end.
        if let Some(link) = &mut self.stream {
            link.jobs = None;
        }
        while let Some(link) = &self.stream
            && let Ok(done) = link.results.recv()
        {
            self.publish_clean_ping(done);
        }
        if let Some(handle) = stream
            && handle.join().is_err()
        {
            tracing::error!("the stream's thread panicked");
        }
        if let Some(block) = self.assembler.flush()
            && let Some(jobs) = &self.jobs
        {
            // Blocking is fine now: no more frames are taken.
            let block_seq = block.block_seq;
            let n_publish = block.publish.len() as u64;
            if jobs.send(Job { block }).is_err() {
                self.status.dropped_overload += n_publish;
                self.status.blocks_dropped += 1;
                self.reorder.insert(block_seq, Outcome::Dropped);
            }
        }
        self.jobs = None;
        while let Ok(done) = self.results.recv() {
            self.reorder
                .insert(done.block.block_seq, Outcome::Cleaned(Box::new(done)));
            self.publish_ready()?;
        }
        for handle in workers {
            if handle.join().is_err() {
                tracing::error!("a worker thread panicked");
            }
        }
        self.publish_ready()?;
        self.publish_status(2);
        tracing::info!(
            pings_received = self.status.pings_received,
            pings_in_tiles = self.status.pings_in_tiles,
            tiles = self.status.tiles_published,
            rejected_malformed = self.status.rejected_malformed,
            rejected_out_of_order = self.status.rejected_out_of_order,
            dropped_overload = self.status.dropped_overload,
            pings_streamed = self.status.pings_streamed,
            pings_bootstrap = self.status.pings_bootstrap,
            stream_pings_dropped = self.status.stream_pings_dropped,
            stream_verdicts_compared = self.status.stream_verdicts_compared,
            stream_verdict_disagreements = self.status.stream_verdict_disagreements,
            "stopped"
        );
        Ok(())
    }
}

/// The glibc malloc setting the service runs with (`deploy/systemd/swathclean.service` sets
/// it; the demo, the benchmark and the soak set it for the service they start): one malloc
/// arena for every thread. By default glibc gives each worker thread an arena of its own,
/// which keeps what that worker's blocks took, so the RSS grows over the first tiles; with
/// one arena it stays flat (`docs/soak-mapping.md`, by `swathclean-soak`). The
/// workers hardly contend for the one arena's lock: a block allocates a few block-sized
/// vectors, none inside the solver's loop.
pub const MALLOC_ARENA_MAX: (&str, &str) = ("MALLOC_ARENA_MAX", "1");

/// The state file's content, if there is one to resume from (a missing file is a first start;
/// an unreadable one is logged, and the service starts as if there were none).
fn restore_state(config: &ServiceConfig) -> Option<ServeState> {
    let path = &config.state.file;
    if path.as_os_str().is_empty() {
        return None;
    }
    match crate::state::load(path) {
        Ok(Some(state)) => {
            tracing::info!(
                session_id = state.session_id,
                last_ping_seq = state.last_ping_seq,
                next_tile_seq = state.next_tile_seq,
                "resuming after the previous service's last tile"
            );
            Some(state)
        }
        Ok(None) => None,
        Err(e) => {
            tracing::error!(error = %e, "state file ignored: lost pings are not counted and tile numbers start at 0");
            None
        }
    }
}

/// A random number from the standard library's hasher keys (drawn from the OS once per
/// process), for the run id and session ids; not for cryptography.
pub fn random_u64() -> u64 {
    use std::hash::{BuildHasher as _, Hasher as _};
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    hasher.write_u64(now_ns());
    hasher.finish()
}

/// Serves until SIGTERM or SIGINT (see the module docs).
pub fn serve(config: &ServiceConfig) -> anyhow::Result<()> {
    crate::ipc::route_iceoryx2_log();
    let (arena_var, arena_value) = MALLOC_ARENA_MAX;
    if cfg!(target_env = "gnu") && std::env::var_os(arena_var).is_none() {
        tracing::warn!(
            "{arena_var}={arena_value} is not set: glibc gives each worker thread a malloc \
             arena of its own, and the resident memory grows by tens of MB over the first \
             blocks before it levels off (deploy/systemd/swathclean.service sets it)"
        );
    }
    let mut ipc = ServiceIpc::create(&config.ipc).context("setting up iceoryx2")?;
    if config.stream.enabled {
        ipc.open_clean_pings(&config.ipc)
            .context("setting up the cleaned-ping publisher")?;
    }
    let config_arc = Arc::new(config.clone());
    let params = Arc::new(block_params(config));
    let (job_tx, job_rx) = crossbeam_channel::bounded::<Job>(config.workers.queue_depth);
    let (done_tx, done_rx) =
        crossbeam_channel::bounded::<Done>(config.workers.queue_depth + config.workers.count);
    let mut workers = Vec::with_capacity(config.workers.count);
    for index in 0..config.workers.count {
        let (config, params, jobs, results) = (
            Arc::clone(&config_arc),
            Arc::clone(&params),
            job_rx.clone(),
            done_tx.clone(),
        );
        workers.push(
            std::thread::Builder::new()
                .name(format!("swathclean-worker-{index}"))
                .spawn(move || worker(index, config, params, jobs, results))
                .context("spawning a worker thread")?,
        );
    }
    drop((job_rx, done_tx));
    let (stream, stream_thread) = if config.stream.enabled {
        let (jobs, jobs_rx) = crossbeam_channel::bounded::<StreamJob>(config.stream.queue_depth);
        // Room for a bootstrap block's pings as well as the queue's.
        let (results_tx, results) = crossbeam_channel::bounded::<StreamDone>(
            config.stream.queue_depth
                + swathclean_core::stream::StreamParams::default().bootstrap_pings,
        );
        let slot = Arc::new(StateSlot::default());
        let (config, params, thread_slot) = (
            Arc::clone(&config_arc),
            Arc::clone(&params),
            Arc::clone(&slot),
        );
        let handle = std::thread::Builder::new()
            .name("swathclean-stream".to_string())
            .spawn(move || crate::stream::worker(config, params, jobs_rx, results_tx, thread_slot))
            .context("spawning the stream's thread")?;
        let link = StreamLink {
            jobs: Some(jobs),
            results,
            slot,
            verdicts: StreamVerdicts::new(StreamVerdicts::capacity_for(&config_arc)),
            dropped_since_tick: 0,
            flush_pending: false,
        };
        (Some(link), Some(handle))
    } else {
        (None, None)
    };

    let restored = restore_state(config);
    let mut pipeline = Pipeline {
        ipc: &ipc,
        config,
        assembler: Assembler::new(SwathParams {
            block_pings: config.swath.block_pings,
            overlap_pings: config.swath.overlap_pings,
        }),
        validator: restored.map_or_else(FrameValidator::new, |s| {
            FrameValidator::resume(s.session_id, s.last_ping_seq)
        }),
        status: ServiceStatus {
            run_id: random_u64(),
            ..ServiceStatus::default()
        },
        jobs: Some(job_tx),
        results: done_rx,
        reorder: BTreeMap::new(),
        features: FeatureLedger::default(),
        features_too_coarse: false,
        warned_too_coarse: false,
        next_block: 0,
        next_tile_seq: restored.map_or(0, |s| s.next_tile_seq),
        resuming: restored.is_some(),
        warned_state: false,
        silent: true,
        degraded_since_tick: 0,
        stream,
    };

    let waitset =
        client::ports::waitset().map_err(|e| anyhow::anyhow!("creating the waitset: {e:?}"))?;
    let silence = Duration::from_millis(config.timing.sonar_silence_ms);
    let frames_guard = waitset
        .attach_deadline(ipc.frames_listener(), silence)
        .map_err(|e| anyhow::anyhow!("attaching the frames listener: {e:?}"))?;
    let done_guard = waitset
        .attach_notification(ipc.done_listener())
        .map_err(|e| anyhow::anyhow!("attaching the worker listener: {e:?}"))?;
    let tick_guard = waitset
        .attach_interval(Duration::from_millis(config.timing.housekeeping_ms))
        .map_err(|e| anyhow::anyhow!("attaching the housekeeping interval: {e:?}"))?;
    tracing::info!(
        prefix = config.ipc.prefix,
        block_pings = config.swath.block_pings,
        overlap_pings = config.swath.overlap_pings,
        workers = config.workers.count,
        queue_depth = config.workers.queue_depth,
        block_deadline_ms = config.workers.block_deadline_ms,
        stream = config.stream.enabled,
        stream_queue_depth = config.stream.queue_depth,
        "serving"
    );
    pipeline.publish_status(0);

    loop {
        let mut wakes = Vec::with_capacity(4);
        let result = waitset.wait_and_process_once(|id| {
            if id.has_event_from(&frames_guard) {
                wakes.push(Wake::Frames);
            } else if id.has_missed_deadline(&frames_guard) {
                wakes.push(Wake::SonarSilent);
            } else if id.has_event_from(&done_guard) {
                wakes.push(Wake::WorkerDone);
            } else if id.has_event_from(&tick_guard) {
                wakes.push(Wake::Housekeeping);
            }
            CallbackProgression::Continue
        });
        match result {
            // Any signal ends the wait; only SIGTERM and SIGINT end the loop (below).
            Ok(WaitSetRunResult::Interrupt) => {
                tracing::debug!("wait interrupted by a signal");
            }
            Ok(_) => {}
            Err(e) => anyhow::bail!("waiting on the waitset: {e:?}"),
        }
        if client::process::termination_requested() {
            tracing::info!("termination requested");
            break;
        }
        for wake in wakes {
            pipeline.on_wake(wake)?;
        }
        // Cleaned pings before tiles: they are the low-latency path.
        pipeline.collect_stream();
        pipeline.collect_results()?;
    }
    pipeline.shut_down(workers, stream_thread)
}

#[cfg(test)]
mod tests {
    use super::*;
    use swathclean_core::block::{CleanedCell, FitReport, SoundingVerdict as CoreVerdict};
    use swathclean_core::ping::{Ping, beam, header};
    use swathclean_core::verdict::{CellClass, Flag};

    #[test]
    fn tile_holds_only_the_published_rows() {
        let pings: Vec<Ping> = (0..4)
            .map(|s| {
                Ping::new(
                    header(9, 10 + s, 100 * s, [1000.0 + s as f64, 2000.0, -5.0]),
                    vec![
                        beam(0, -1.0, [0.0, -1.0, -20.0]),
                        beam(1, 1.0, [0.0, 1.0, -20.0]),
                    ],
                )
            })
            .collect();
        let cells = (0..8)
            .map(|i| CleanedCell {
                x: 1000.0 + (i / 2) as f64,
                y: 2000.0,
                z: -25.0,
                sigma_z: 0.1,
                class: CellClass::Kept,
                n_soundings: 1,
            })
            .collect();
        let soundings = (0..8)
            .map(|i| CoreVerdict {
                ping: i / 2,
                beam_idx: i % 2,
                flag: if i == 3 {
                    Flag::NoiseAbove
                } else {
                    Flag::Accepted
                },
                residual_m: 0.0,
                residual_sigma: 0.0,
                cell: Some(i),
            })
            .collect();
        let done = Done {
            block: Block {
                block_seq: 0,
                session_id: 9,
                pings,
                publish: 1..3,
            },
            cleaned: CleanedBlock {
                n_pings: 4,
                n_bins: 2,
                cells,
                soundings,
                fit: FitReport {
                    rank: 2,
                    iterations: 5,
                    stop: StopReason::Converged,
                    noise_sigma_m: [0.1; 3],
                },
                bin_width_m: None,
                bin_labels: vec![0, 1],
                features: Vec::new(),
                features_too_coarse: None,
                posterior: Default::default(),
            },
            compute_us: 7,
            stream_state: None,
        };
        let tile = wire_tile(&done, 3, 0);
        assert_eq!(tile.header.n_pings, 2);
        assert_eq!(tile.header.first_ping_seq, 11);
        assert_eq!(tile.header.last_ping_seq, 12);
        assert_eq!(tile.cells.len(), 4);
        assert_eq!(tile.cells[0].dz_m, -20.0);
        assert_eq!(tile.verdicts.len(), 4);
        assert_eq!(tile.verdicts[1].ping_seq, 11);
        assert_eq!(tile.verdicts[1].flag, Flag::NoiseAbove as u8);
        assert_eq!(tile.header.soundings_per_flag, [3, 1, 0, 0, 0, 0]);
        assert_eq!(tile.flags_header.tile_seq, 3);
    }
}
