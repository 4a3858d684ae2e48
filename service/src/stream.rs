//! The service's stream (issue 29): every accepted ping cleaned on arrival by
//! `swathclean_core::stream` on a thread of its own, so that it never waits behind the block
//! solves of the workers, and published by the I/O thread on `sonar/pings-clean` as soon as it
//! comes back.
//!
//! The I/O thread hands each ping over with `try_send` on a bounded channel: a full queue drops
//! the ping from the stream (its tile still carries it) and counts it, and the frames side
//! never blocks. The streaming state comes from the blocks: each block that finished its fit
//! (converged, or at the iteration cap) leaves a `StreamState`, made on its worker, which the
//! I/O thread puts into a `StateSlot` when the block's tile is published (in block order); the
//! stream takes the newest before its next ping. Before the first block of a driver session,
//! the session's first pings are cleaned as a short bootstrap block (`stream::Bootstrap`) and
//! marked bootstrap, and until a block's state comes the stream solves longer bootstrap blocks
//! of its last pings (`stream::bootstrap_due`). A new driver session starts the stream again
//! from a bootstrap.
//!
//! Nothing heavy runs on the stream's thread between a ping's arrival and its publication: the
//! bootstrap blocks and the catch-up of a new state (`StreamState::catch_up`, one ping's solve
//! for every ping the block is behind) go to a helper thread of the stream's own
//! (`HelperJob`), while the thread goes on cleaning from the state it has; a caught-up state is
//! taken up between two pings, after following at most `INLINE_CATCH_UP` pings more itself. A
//! ping is published before its state follows it (`StreamCleaner::follow_up`), and a ping
//! waiting is served before a helper's result is taken in.
//!
//! The I/O thread keeps the stream's verdicts of recent pings (`StreamVerdicts`, bounded) and
//! compares them with the block's when the tile is published: the status's agreement counters.

use crate::ipc::WorkerWaker;
use crossbeam_channel::{Receiver, Sender};
use shared::config::ServiceConfig;
use shared::wire::{CleanPingHeader, CleanSounding, LAYOUT_VERSION};
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;
use swathclean_core::block::clean_block;
use swathclean_core::block::{BlockParams, SoundingVerdict};
use swathclean_core::ping::Ping;
use swathclean_core::stream::{
    CleanPing, StreamParams, StreamState, block_row, bootstrap_due, clean_ping,
};

/// What the I/O thread sends the stream's thread.
#[derive(Debug)]
pub enum StreamJob {
    /// An accepted ping and when the service received it (ns since the Unix epoch).
    Ping {
        /// The ping.
        ping: Ping,
        /// When the I/O thread took it from the frames topic.
        received_ns: u64,
    },
    /// The sonar fell silent, its driver died, or the service stops: clean the pings the
    /// bootstrap holds now.
    Flush,
}

/// One cleaned ping on its way back to the I/O thread.
#[derive(Debug)]
pub struct StreamDone {
    /// The ping as it came in.
    pub ping: Ping,
    /// When the service received it, ns since the Unix epoch.
    pub received_ns: u64,
    /// The stream's result.
    pub cleaned: CleanPing,
    /// Wall time of its solve, microseconds (a bootstrap block's: the whole block's).
    pub solve_us: u32,
    /// The rank of the state it was cleaned from (0 for a ping of a bootstrap block).
    pub rank: u32,
}

/// The streaming state a published block leaves, for the stream to take up.
#[derive(Debug)]
pub struct NextState {
    /// The driver session of the block's pings.
    pub session_id: u64,
    /// The block's number.
    pub block_seq: u64,
    /// The state of the pings after the block.
    pub state: StreamState,
    /// The `header.seq` of the block's last ping: the stream's pings after it are followed
    /// again through the new state (`StreamState::catch_up`) before it is used.
    pub last_seq: Option<u64>,
}

/// The newest block state, handed from the I/O thread to the stream's thread (the lock is
/// held only to move a box in or out).
#[derive(Debug, Default)]
pub struct StateSlot(Mutex<Option<Box<NextState>>>);

impl StateSlot {
    /// Puts `next` in, replacing a state the stream has not taken yet.
    pub fn put(&self, next: NextState) {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner) = Some(Box::new(next));
    }

    /// Takes the state put in since the last take, if any.
    pub fn take(&self) -> Option<Box<NextState>> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).take()
    }
}

/// Work the stream's thread hands to its helper thread, so that no ping waits behind it.
#[derive(Debug)]
pub enum HelperJob {
    /// Clean `pings` as a bootstrap block and make the state of the pings after it;
    /// `publish`: the pings were held for it, and their rows go out (with their reception
    /// times).
    Bootstrap {
        /// The stream's session counter when the job was made (`StreamCleaner`).
        epoch: u64,
        /// The block's pings and their reception times.
        pings: Vec<(Ping, u64)>,
        /// Whether the pings' rows are published.
        publish: bool,
    },
    /// Follow `pings` through `state` (`StreamState::catch_up`).
    CatchUp {
        /// The stream's session counter when the job was made.
        epoch: u64,
        /// The state, made from a block.
        state: Box<StreamState>,
        /// The pings the stream cleaned after the state's last.
        pings: Vec<Ping>,
    },
}

/// What the helper thread hands back.
#[derive(Debug)]
pub enum HelperDone {
    /// A bootstrap block was cleaned.
    Bootstrap {
        /// The job's epoch.
        epoch: u64,
        /// The state of the pings after the block (`None` if it had nothing to fit).
        state: Option<Box<StreamState>>,
        /// The rows of the block's pings, if the job said to publish them.
        rows: Vec<StreamDone>,
        /// The `header.seq` of the block's last ping.
        last_seq: u64,
    },
    /// A state followed the pings it was given.
    CaughtUp {
        /// The job's epoch.
        epoch: u64,
        /// The state.
        state: Box<StreamState>,
    },
}

/// Runs one helper job (on the helper thread; in the tests, in place).
pub fn run_helper(job: HelperJob, block: &BlockParams, params: &StreamParams) -> HelperDone {
    match job {
        HelperJob::Bootstrap {
            epoch,
            pings,
            publish,
        } => {
            let start = Instant::now();
            let (pings, received): (Vec<Ping>, Vec<u64>) = pings.into_iter().unzip();
            let cleaned = clean_block(&pings, block, &mut |_| true);
            let state = StreamState::from_block(&cleaned, block, true).map(Box::new);
            let solve_us = micros_since(start);
            let last_seq = pings.last().map_or(0, |p| p.header.seq);
            let rows = if publish {
                let rows = (0..pings.len()).map(|row| block_row(&cleaned, &pings, row, true));
                rows.zip(pings.iter().cloned().zip(received))
                    .map(|(cleaned, (ping, received_ns))| StreamDone {
                        ping,
                        received_ns,
                        cleaned,
                        solve_us,
                        rank: 0,
                    })
                    .collect()
            } else {
                Vec::new()
            };
            HelperDone::Bootstrap {
                epoch,
                state,
                rows,
                last_seq,
            }
        }
        HelperJob::CatchUp {
            epoch,
            mut state,
            pings,
        } => {
            for ping in &pings {
                let out = clean_ping(&state, ping, params);
                state.follow(&out);
            }
            HelperDone::CaughtUp { epoch, state }
        }
    }
}

/// At most this many pings of a catch-up are followed on the stream's thread itself (the rest
/// go to the helper): each costs about one ping's solve.
const INLINE_CATCH_UP: usize = 2;

/// The stream's state machine, without threads or clocks but the solve timer: pings in,
/// cleaned pings out, and the heavy work (bootstrap blocks, catch-ups) as `HelperJob`s for
/// a helper thread, whose results come back through `on_helper` (see the module docs).
#[derive(Debug)]
pub struct StreamCleaner {
    block: BlockParams,
    params: StreamParams,
    session_id: Option<u64>,
    /// Counts the sessions: a helper result of an earlier one is stale.
    epoch: u64,
    state: Option<StreamState>,
    /// The pings waiting for the session's first state, with their reception times.
    held: Vec<(Ping, u64)>,
    /// Whether the session's first bootstrap block is on the helper.
    first_out: bool,
    /// The session's last pings while it has followed no block's state (for the bootstrap
    /// blocks), and how many it has brought.
    recent: VecDeque<Ping>,
    session_pings: usize,
    /// The last bootstrap block's length and `session_pings` when it was taken.
    boot_last: (usize, usize),
    /// Whether the stream has taken up a block's state this session (no more bootstrap
    /// blocks then).
    followed_block: bool,
    /// A block's state waiting for the helper.
    next: Option<NextState>,
    /// Helper jobs out, and whether optional ones (longer bootstrap blocks) are no longer made.
    outstanding: usize,
    closing: bool,
    /// The last cleaned ping's part for its state to follow (`follow_up`).
    to_follow: Option<CleanPing>,
}

impl StreamCleaner {
    /// A stream with no state yet; `block` are the blocks' parameters (the bootstrap blocks are
    /// cleaned with them).
    pub fn new(block: BlockParams, params: StreamParams) -> Self {
        Self {
            block,
            params,
            session_id: None,
            epoch: 0,
            state: None,
            held: Vec::new(),
            first_out: false,
            recent: VecDeque::new(),
            session_pings: 0,
            boot_last: (0, 0),
            followed_block: false,
            next: None,
            outstanding: 0,
            closing: false,
            to_follow: None,
        }
    }

    /// The block parameters and the stream's (what the helper needs).
    pub fn params(&self) -> (&BlockParams, &StreamParams) {
        (&self.block, &self.params)
    }

    /// Whether the pings are cleaned from a bootstrap block's state or held for one.
    pub fn bootstrapping(&self) -> bool {
        self.state.as_ref().is_none_or(StreamState::is_bootstrap)
    }

    /// Whether no helper job is out.
    pub fn idle(&self) -> bool {
        self.outstanding == 0
    }

    /// Makes no more optional helper jobs (the stream is ending).
    pub fn close(&mut self) {
        self.closing = true;
    }

    /// Has the state follow the last cleaned ping, if it has not yet (`push` leaves that for
    /// after the ping is published).
    pub fn follow_up(&mut self) {
        if let (Some(cleaned), Some(state)) = (self.to_follow.take(), self.state.as_mut()) {
            state.follow(&cleaned);
        }
    }

    /// What waits until a ping is published: its state follows it (`follow_up`), and the
    /// next helper job, if one is due.
    pub fn after_publish(&mut self) -> Vec<HelperJob> {
        self.follow_up();
        self.schedule()
    }

    /// Takes up `next` if it is of the current driver session (else it is stale): now if the
    /// stream has cleaned nothing since its block, else once the helper has caught it up.
    pub fn adopt(&mut self, next: NextState, out: &mut Vec<StreamDone>) -> Vec<HelperJob> {
        if self.session_id != Some(next.session_id) {
            tracing::debug!(
                block_seq = next.block_seq,
                "stream state of another session"
            );
            return Vec::new();
        }
        self.follow_up();
        self.followed_block = true;
        self.recent.clear();
        if self.state.is_none() && !self.first_out {
            // Nothing cleaned yet: the held pings are cleaned from it, as the bootstrap's.
            tracing::debug!(block_seq = next.block_seq, "stream starts from a block");
            self.state = Some(next.state);
            self.release_held(out);
            return Vec::new();
        }
        self.next = Some(next);
        self.schedule()
    }

    /// Cleans `ping` (received at `received_ns`), or holds it for the bootstrap block; what is
    /// ready goes into `out`. The state follows the ping at `after_publish` (or the next call),
    /// which also makes the helper jobs that came due.
    pub fn push(
        &mut self,
        ping: Ping,
        received_ns: u64,
        out: &mut Vec<StreamDone>,
    ) -> Vec<HelperJob> {
        let mut jobs = Vec::new();
        if self.session_id != Some(ping.header.session_id) {
            jobs.extend(self.start_session(ping.header.session_id));
        }
        self.follow_up();
        if !self.followed_block {
            while self.recent.len() >= self.params.bootstrap_max_pings.max(1) {
                self.recent.pop_front();
            }
            self.recent.push_back(ping.clone());
        }
        self.session_pings += 1;
        if let Some(state) = self.state.as_ref() {
            let start = Instant::now();
            let mut cleaned = clean_ping(state, &ping, &self.params);
            let solve_us = micros_since(start);
            self.to_follow = Some(cleaned.take_follow());
            out.push(StreamDone {
                ping,
                received_ns,
                cleaned,
                solve_us,
                rank: u32::try_from(state.rank()).unwrap_or(u32::MAX),
            });
            return jobs;
        }
        self.held.push((ping, received_ns));
        if !self.first_out && self.held.len() >= self.params.bootstrap_pings.max(1) {
            jobs.extend(self.first_bootstrap());
        }
        jobs
    }

    /// Cleans what the bootstrap holds now (nothing if it holds nothing, or if its block is
    /// already on the helper).
    pub fn flush_into(&mut self, out: &mut Vec<StreamDone>) -> Vec<HelperJob> {
        self.follow_up();
        let _ = out;
        if self.held.is_empty() || self.first_out {
            return Vec::new();
        }
        self.first_bootstrap()
    }

    /// A helper job's result: rows to publish, a state to take up (caught up first).
    pub fn on_helper(&mut self, done: HelperDone, out: &mut Vec<StreamDone>) -> Vec<HelperJob> {
        self.outstanding = self.outstanding.saturating_sub(1);
        self.follow_up();
        let mut jobs = Vec::new();
        match done {
            HelperDone::Bootstrap {
                epoch,
                state,
                rows,
                last_seq,
            } => {
                out.extend(rows);
                if epoch != self.epoch {
                    return self.schedule();
                }
                if self.state.is_none() {
                    self.first_out = false;
                    if let Some(state) = state {
                        self.state = Some(*state);
                        self.release_held(out);
                    } else if self.held.len() >= self.params.bootstrap_pings.max(1) {
                        jobs.extend(self.first_bootstrap());
                    }
                } else if let Some(state) = state
                    && !self.followed_block
                {
                    jobs.extend(self.take_up(*state, last_seq));
                }
            }
            HelperDone::CaughtUp { epoch, state } => {
                let stale = epoch != self.epoch || (state.is_bootstrap() && self.followed_block);
                if !stale && let Some((_, seq)) = state.last_followed() {
                    jobs.extend(self.take_up(*state, seq));
                }
            }
        }
        jobs.extend(self.schedule());
        jobs
    }

    /// A new driver session may be anywhere: the stream starts again from a bootstrap. The
    /// pings the last session's bootstrap holds are cleaned as a block of their own.
    fn start_session(&mut self, session_id: u64) -> Vec<HelperJob> {
        let held = std::mem::take(&mut self.held);
        let mut jobs = Vec::new();
        if !held.is_empty() {
            self.outstanding += 1;
            jobs.push(HelperJob::Bootstrap {
                epoch: self.epoch,
                pings: held,
                publish: true,
            });
        }
        self.epoch += 1;
        self.session_id = Some(session_id);
        self.state = None;
        self.to_follow = None;
        self.first_out = false;
        self.recent.clear();
        self.session_pings = 0;
        self.boot_last = (0, 0);
        self.followed_block = false;
        self.next = None;
        jobs
    }

    /// The held pings as the session's first bootstrap block.
    fn first_bootstrap(&mut self) -> Vec<HelperJob> {
        self.first_out = true;
        self.outstanding += 1;
        self.boot_last = (self.held.len(), self.session_pings);
        vec![HelperJob::Bootstrap {
            epoch: self.epoch,
            pings: std::mem::take(&mut self.held),
            publish: true,
        }]
    }

    /// Cleans the held pings from the state, marked bootstrap (they waited for it).
    fn release_held(&mut self, out: &mut Vec<StreamDone>) {
        let Some(state) = self.state.as_mut() else {
            return;
        };
        for (ping, received_ns) in std::mem::take(&mut self.held) {
            let start = Instant::now();
            let mut cleaned = clean_ping(state, &ping, &self.params);
            cleaned.bootstrap = true;
            state.follow(&cleaned);
            out.push(StreamDone {
                ping,
                received_ns,
                cleaned,
                solve_us: micros_since(start),
                rank: u32::try_from(state.rank()).unwrap_or(u32::MAX),
            });
        }
    }

    /// Takes up `state`, which has followed the session's pings up to `seq`: now if the stream
    /// has cleaned at most `INLINE_CATCH_UP` pings after it (followed here), else after the
    /// helper has caught it up.
    fn take_up(&mut self, mut state: StreamState, seq: u64) -> Vec<HelperJob> {
        let Some(current) = self.state.as_ref() else {
            self.state = Some(state);
            return Vec::new();
        };
        let pending = current.pending_after(seq);
        if pending.len() > INLINE_CATCH_UP {
            self.outstanding += 1;
            return vec![HelperJob::CatchUp {
                epoch: self.epoch,
                state: Box::new(state),
                pings: pending,
            }];
        }
        let caught_up = state.catch_up(current, seq, &self.params);
        tracing::debug!(
            rank = state.rank(),
            bootstrap = state.is_bootstrap(),
            caught_up,
            "stream takes up a new state"
        );
        self.state = Some(state);
        Vec::new()
    }

    /// The next optional helper job, if the helper is free: a block's state to catch up, or a
    /// longer bootstrap block (`stream::bootstrap_due`).
    fn schedule(&mut self) -> Vec<HelperJob> {
        if self.outstanding > 0 || self.state.is_none() {
            return Vec::new();
        }
        if let Some(next) = self.next.take() {
            let seq = next.last_seq.unwrap_or(0);
            tracing::debug!(
                block_seq = next.block_seq,
                "stream catches up a block's state"
            );
            return self.take_up(next.state, seq);
        }
        if self.closing || self.followed_block {
            return Vec::new();
        }
        let Some(len) = bootstrap_due(self.session_pings, self.boot_last, &self.params) else {
            return Vec::new();
        };
        self.boot_last = (len, self.session_pings);
        let skip = self.recent.len().saturating_sub(len);
        self.outstanding += 1;
        vec![HelperJob::Bootstrap {
            epoch: self.epoch,
            pings: self
                .recent
                .iter()
                .skip(skip)
                .map(|p| (p.clone(), 0))
                .collect(),
            publish: false,
        }]
    }
}

fn micros_since(start: Instant) -> u32 {
    u32::try_from(start.elapsed().as_micros()).unwrap_or(u32::MAX)
}

/// The stream's thread: cleans every job's ping from the newest state, sends each result back
/// on `results` and wakes the I/O thread, then has the state follow the ping and takes a
/// block's state from `slot`. Bootstrap blocks and catch-ups run on a helper thread of its
/// own; a ping waiting is always served before a helper's result is taken in. Ends when `jobs`
/// is closed, after cleaning what the bootstrap holds.
pub fn worker(
    config: Arc<ServiceConfig>,
    block: Arc<BlockParams>,
    jobs: Receiver<StreamJob>,
    results: Sender<StreamDone>,
    slot: Arc<StateSlot>,
) {
    // Its own node: ports of `ipc::Service` cannot cross threads.
    let waker = match WorkerWaker::named(&config.ipc, "swathclean-stream") {
        Ok(waker) => Some(waker),
        Err(e) => {
            tracing::error!(error = %e, "no wake-up notifier for the stream, its pings wait for housekeeping");
            None
        }
    };
    let mut stream = StreamCleaner::new((*block).clone(), StreamParams::default());
    let (helper, helper_jobs, helper_done) = spawn_helper(&stream);
    let mut out = Vec::new();
    let send = |out: &mut Vec<StreamDone>| -> bool {
        let any = !out.is_empty();
        for done in out.drain(..) {
            if results.send(done).is_err() {
                return false;
            }
        }
        if any && let Some(waker) = &waker {
            waker.wake();
        }
        true
    };
    let submit = |jobs: Vec<HelperJob>| {
        for job in jobs {
            // The helper ends only after this thread: a failed send loses the job's pings.
            if helper_jobs.send(job).is_err() {
                tracing::error!("stream helper gone, a job is lost");
            }
        }
    };
    while let Some(event) = next_event(&jobs, &helper_done) {
        match event {
            Ok(StreamJob::Ping { ping, received_ns }) => {
                submit(stream.push(ping, received_ns, &mut out));
            }
            Ok(StreamJob::Flush) => submit(stream.flush_into(&mut out)),
            Err(done) => submit(stream.on_helper(done, &mut out)),
        }
        if !send(&mut out) {
            return;
        }
        // Only once the ping is out: the state follows it, takes up a block's state (caught
        // up on the helper first, or here if it is at most a ping or two behind).
        submit(stream.after_publish());
        if let Some(next) = slot.take() {
            submit(stream.adopt(*next, &mut out));
            if !send(&mut out) {
                return;
            }
        }
    }
    stream.close();
    submit(stream.flush_into(&mut out));
    while !stream.idle() {
        let Ok(done) = helper_done.recv() else { break };
        submit(stream.on_helper(done, &mut out));
        if !send(&mut out) {
            break;
        }
    }
    send(&mut out);
    drop(helper_jobs);
    if let Some(handle) = helper
        && handle.join().is_err()
    {
        tracing::error!("the stream's helper thread panicked");
    }
}

/// The stream's helper thread for `stream`'s jobs, its job queue and its results.
fn spawn_helper(
    stream: &StreamCleaner,
) -> (
    Option<std::thread::JoinHandle<()>>,
    Sender<HelperJob>,
    Receiver<HelperDone>,
) {
    let (jobs, jobs_rx) = crossbeam_channel::unbounded::<HelperJob>();
    let (done_tx, done) = crossbeam_channel::unbounded::<HelperDone>();
    let (block, params) = (stream.params().0.clone(), *stream.params().1);
    let handle = std::thread::Builder::new()
        .name("swathclean-stream-helper".to_string())
        .spawn(move || {
            for job in jobs_rx {
                if done_tx.send(run_helper(job, &block, &params)).is_err() {
                    return;
                }
            }
        });
    let handle = match handle {
        Ok(handle) => Some(handle),
        Err(e) => {
            tracing::error!(error = %e, "no stream helper thread: no bootstrap block is cleaned");
            None
        }
    };
    (handle, jobs, done)
}

/// The stream thread's next event: a ping job waiting goes first, a helper's result is taken
/// when none is; `None` once `jobs` is closed.
fn next_event(
    jobs: &Receiver<StreamJob>,
    helper: &Receiver<HelperDone>,
) -> Option<Result<StreamJob, HelperDone>> {
    match jobs.try_recv() {
        Ok(job) => Some(Ok(job)),
        Err(crossbeam_channel::TryRecvError::Disconnected) => None,
        Err(crossbeam_channel::TryRecvError::Empty) => match helper.try_recv() {
            Ok(done) => Some(Err(done)),
            Err(_) => crossbeam_channel::select! {
                recv(jobs) -> job => job.ok().map(Ok),
                recv(helper) -> done => match done {
                    Ok(done) => Some(Err(done)),
                    // The helper is gone (it panicked): pings go on being cleaned.
                    Err(_) => jobs.recv().ok().map(Ok),
                },
            },
        },
    }
}

/// The wire form of a cleaned ping, published at `published_time_ns`.
pub fn wire_clean_ping(
    done: &StreamDone,
    published_time_ns: u64,
) -> (CleanPingHeader, Vec<CleanSounding>) {
    let h = &done.ping.header;
    let origin = [h.origin_x_m, h.origin_y_m, h.origin_z_m];
    let mut soundings_per_flag = [0u32; 6];
    let soundings: Vec<CleanSounding> = done
        .cleaned
        .soundings
        .iter()
        .map(|s| {
            soundings_per_flag[(s.flag as usize).min(5)] += 1;
            CleanSounding {
                dx_m: (s.x - origin[0]) as f32,
                dy_m: (s.y - origin[1]) as f32,
                dz_m: (s.z - origin[2]) as f32,
                dz_clean_m: (s.z_clean - origin[2]) as f32,
                sigma_z_m: s.sigma_z as f32,
                beam: done
                    .ping
                    .beams
                    .get(s.beam_idx as usize)
                    .map_or(s.beam_idx, |b| b.beam),
                flag: s.flag as u8,
                reserved: [0; 3],
            }
        })
        .collect();
    let header = CleanPingHeader {
        layout_version: LAYOUT_VERSION,
        n_soundings: u32::try_from(soundings.len()).unwrap_or(u32::MAX),
        session_id: h.session_id,
        ping_seq: h.seq,
        ping_time_ns: h.time_ns,
        received_time_ns: done.received_ns,
        published_time_ns,
        origin_x_m: origin[0],
        origin_y_m: origin[1],
        origin_z_m: origin[2],
        solve_us: done.solve_us,
        bootstrap: u32::from(done.cleaned.bootstrap),
        soundings_per_flag,
        rank: done.rank,
        reserved: 0,
    };
    (header, soundings)
}

/// The stream's verdicts of recent pings, by driver session and ping sequence, until their
/// tile compares them with the block's. Bounded: beyond `capacity` pings the oldest are
/// forgotten (a ping whose block was dropped never finds its tile).
#[derive(Debug)]
pub struct StreamVerdicts {
    capacity: usize,
    flags: HashMap<(u64, u64), Vec<u8>>,
    order: VecDeque<(u64, u64)>,
}

/// What comparing one tile's verdicts with the stream's found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Agreement {
    /// Soundings both judged.
    pub compared: u64,
    /// Of those, soundings the two judged differently.
    pub disagreements: u64,
}

impl StreamVerdicts {
    /// Keeps the verdicts of at most `capacity` pings.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            flags: HashMap::new(),
            order: VecDeque::new(),
        }
    }

    /// The capacity a service of `config` needs: every ping that can wait for its tile (the
    /// block filling, the queued ones, those on the workers and one in the reorder buffer).
    pub fn capacity_for(config: &ServiceConfig) -> usize {
        (config.workers.queue_depth + config.workers.count + 2)
            .saturating_mul(config.swath.block_pings)
    }

    /// Pings held.
    pub fn len(&self) -> usize {
        self.flags.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.flags.is_empty()
    }

    /// Keeps the stream's flag codes of ping `seq` of `session`, by index within its beams.
    pub fn insert(&mut self, session: u64, seq: u64, flags: Vec<u8>) {
        while self.flags.len() >= self.capacity {
            let Some(old) = self.order.pop_front() else {
                break;
            };
            self.flags.remove(&old);
        }
        if self.flags.insert((session, seq), flags).is_none() {
            self.order.push_back((session, seq));
        }
    }

    /// Compares the block's verdicts of its rows `rows` (`seq_of_row` gives each row's ping
    /// sequence) with the stream's, forgetting the stream's of those pings.
    pub fn compare(
        &mut self,
        session: u64,
        rows: std::ops::Range<usize>,
        seq_of_row: impl Fn(usize) -> Option<u64>,
        block: &[SoundingVerdict],
    ) -> Agreement {
        let mut stream: HashMap<usize, Vec<u8>> = HashMap::new();
        for row in rows.clone() {
            if let Some(seq) = seq_of_row(row)
                && let Some(flags) = self.flags.remove(&(session, seq))
            {
                stream.insert(row, flags);
            }
        }
        if !stream.is_empty() {
            self.order.retain(|key| self.flags.contains_key(key));
        }
        let mut found = Agreement::default();
        for v in block {
            let row = v.ping as usize;
            if !rows.contains(&row) {
                continue;
            }
            let Some(flags) = stream.get(&row) else {
                continue;
            };
            let Some(&flag) = flags.get(v.beam_idx as usize) else {
                continue;
            };
            found.compared += 1;
            found.disagreements += u64::from(flag != v.flag as u8);
        }
        found
    }
}

/// The stream's flag codes of a cleaned ping, by index within its beams.
pub fn flag_codes(cleaned: &CleanPing) -> Vec<u8> {
    let mut codes = vec![swathclean_core::verdict::Flag::Invalid as u8; cleaned.soundings.len()];
    for s in &cleaned.soundings {
        if let Some(code) = codes.get_mut(s.beam_idx as usize) {
            *code = s.flag as u8;
        }
    }
    codes
}

#[cfg(test)]
mod tests {
    use super::*;
    use swathclean_core::testing::scene;
    use swathclean_core::verdict::Flag;

    fn pings(session: u64, n: usize) -> Vec<Ping> {
        let mut pings = scene(3, n, 64, 0.1, 0.05).pings;
        for p in &mut pings {
            p.header.session_id = session;
        }
        pings
    }

    /// Runs `jobs` and the jobs their results make, in order, as the helper thread would.
    fn drive(stream: &mut StreamCleaner, jobs: Vec<HelperJob>, out: &mut Vec<StreamDone>) {
        let mut queue: VecDeque<HelperJob> = jobs.into();
        while let Some(job) = queue.pop_front() {
            let (block, params) = stream.params();
            let done = run_helper(job, &block.clone(), &params.clone());
            queue.extend(stream.on_helper(done, out));
        }
        assert!(stream.idle());
    }

    /// Pushes `pings` one by one, each job run before the next ping (a helper as fast as the
    /// sonar), then flushes.
    fn push_all(stream: &mut StreamCleaner, pings: Vec<Ping>) -> Vec<StreamDone> {
        let mut out = Vec::new();
        for ping in pings {
            let received = ping.header.seq;
            let mut jobs = stream.push(ping, received, &mut out);
            jobs.extend(stream.after_publish());
            drive(stream, jobs, &mut out);
        }
        let jobs = stream.flush_into(&mut out);
        drive(stream, jobs, &mut out);
        stream.follow_up();
        out
    }

    #[track_caller]
    fn check(stream: &mut StreamCleaner, pings: Vec<Ping>, expected_bootstrap: &[bool]) {
        let seqs: Vec<u64> = pings.iter().map(|p| p.header.seq).collect();
        let out = push_all(stream, pings);
        let got: Vec<u64> = out.iter().map(|d| d.ping.header.seq).collect();
        assert_eq!(got, seqs, "every ping once, in order");
        let marked: Vec<bool> = out.iter().map(|d| d.cleaned.bootstrap).collect();
        assert_eq!(marked, expected_bootstrap);
        for d in &out {
            assert_eq!(d.cleaned.soundings.len(), d.ping.beams.len());
            assert_eq!(d.received_ns, d.ping.header.seq);
        }
    }

    /// The config's worst case counts the stream's bootstrap block and kept pings by
    /// constants of its own (`shared` knows nothing of the core): they are the core's.
    #[test]
    fn the_memory_check_counts_the_streams_own_sizes() {
        use shared::config::{
            STREAM_BOOTSTRAP_MAX_PINGS, STREAM_BOOTSTRAP_PINGS, STREAM_KEPT_PINGS,
        };
        let p = StreamParams::default();
        assert_eq!(p.bootstrap_max_pings as u64, STREAM_BOOTSTRAP_MAX_PINGS);
        assert_eq!(p.bootstrap_pings as u64, STREAM_BOOTSTRAP_PINGS);
        assert!(p.bootstrap_pings <= p.bootstrap_max_pings);
        // `STREAM_STATE_BYTES_PER_BIN` is counted at this rank; a state grows with its square.
        assert_eq!(BlockParams::default().clean.init_rank, 16);
        assert_eq!(
            (2 * p.bootstrap_max_pings + p.replay_pings) as u64,
            STREAM_KEPT_PINGS
        );
    }

    #[test]
    fn the_first_pings_are_a_bootstrap_block_and_every_ping_comes_out_once() {
        let n_boot = StreamParams::default().bootstrap_pings;
        let mut stream = StreamCleaner::new(BlockParams::default(), StreamParams::default());
        // The bootstrap block, then pings from its posterior: all marked bootstrap.
        check(&mut stream, pings(1, n_boot + 4), &vec![true; n_boot + 4]);
        assert!(stream.bootstrapping());
        // A new session starts again from a bootstrap, and a flush cleans a short one.
        check(&mut stream, pings(2, 5), &[true; 5]);
    }

    #[test]
    fn pings_held_while_the_bootstrap_block_is_solved_come_out_in_order() {
        let n_boot = StreamParams::default().bootstrap_pings;
        let mut stream = StreamCleaner::new(BlockParams::default(), StreamParams::default());
        let mut out = Vec::new();
        let all = pings(6, n_boot + 6);
        let mut jobs = Vec::new();
        // The block goes to the helper at the 24th ping; five more arrive before it is back.
        for ping in all[..n_boot + 5].iter().cloned() {
            jobs.extend(stream.push(ping, 0, &mut out));
        }
        assert!(out.is_empty() && jobs.len() == 1, "one bootstrap block out");
        drive(&mut stream, jobs, &mut out);
        assert_eq!(
            out.len(),
            n_boot + 5,
            "its rows, then the pings held after it"
        );
        assert!(out[..n_boot].iter().all(|d| d.rank == 0));
        assert!(
            out[n_boot..]
                .iter()
                .all(|d| d.rank > 0 && d.cleaned.bootstrap)
        );
        let jobs = stream.push(all[n_boot + 5].clone(), 0, &mut out);
        assert!(jobs.is_empty());
        let got: Vec<u64> = out.iter().map(|d| d.ping.header.seq).collect();
        assert_eq!(got, (0..(n_boot + 6) as u64).collect::<Vec<_>>());
    }

    #[test]
    fn longer_bootstrap_blocks_follow_until_a_block_state_comes() {
        let params = StreamParams::default();
        let mut stream = StreamCleaner::new(BlockParams::default(), params);
        let n = 2 * params.bootstrap_pings + 8;
        let out = push_all(&mut stream, pings(7, n));
        assert_eq!(out.len(), n);
        assert!(out.iter().all(|d| d.cleaned.bootstrap));
        assert!(
            stream.boot_last.0 > params.bootstrap_pings,
            "a longer bootstrap block was taken: {:?}",
            stream.boot_last
        );
    }

    #[test]
    fn a_block_state_of_the_session_ends_the_bootstrap() {
        let all = pings(4, 60);
        let block = BlockParams::default();
        let cleaned = swathclean_core::block::clean_block(&all[..40], &block, &mut |_| true);
        let state = StreamState::from_block(&cleaned, &block, false).unwrap();
        let mut stream = StreamCleaner::new(block, StreamParams::default());
        let mut out = Vec::new();
        for ping in all[..3].iter().cloned() {
            assert!(stream.push(ping, 0, &mut out).is_empty());
        }
        assert!(out.is_empty(), "held for the bootstrap block");
        let stale = NextState {
            session_id: 99,
            block_seq: 0,
            state: state.clone(),
            last_seq: Some(39),
        };
        assert!(stream.adopt(stale, &mut out).is_empty());
        assert!(
            out.is_empty() && stream.bootstrapping(),
            "another session's"
        );
        let next = NextState {
            session_id: 4,
            block_seq: 0,
            state,
            last_seq: Some(39),
        };
        assert!(stream.adopt(next, &mut out).is_empty());
        assert_eq!(out.len(), 3, "the held pings are cleaned from it at once");
        assert!(!stream.bootstrapping());
        for ping in all[40..].iter().cloned() {
            assert!(stream.push(ping, 0, &mut out).is_empty());
        }
        assert_eq!(out.len(), 23);
        assert!(out[..3].iter().all(|d| d.cleaned.bootstrap && d.rank > 0));
        assert!(out[3..].iter().all(|d| !d.cleaned.bootstrap && d.rank > 0));
    }

    #[test]
    fn a_block_state_behind_the_stream_is_caught_up_on_the_helper() {
        let all = pings(8, 90);
        let block = BlockParams::default();
        let mut stream = StreamCleaner::new(block.clone(), StreamParams::default());
        let mut out = push_all(&mut stream, all[..60].to_vec());
        assert!(stream.bootstrapping());
        let cleaned = swathclean_core::block::clean_block(&all[..40], &block, &mut |_| true);
        let state = StreamState::from_block(&cleaned, &block, false).unwrap();
        let next = NextState {
            session_id: 8,
            block_seq: 0,
            state,
            last_seq: Some(39),
        };
        // Twenty pings behind: the helper follows them while the stream goes on.
        let jobs = stream.adopt(next, &mut out);
        assert!(matches!(jobs.as_slice(), [HelperJob::CatchUp { pings, .. }] if pings.len() == 20));
        let mut later = Vec::new();
        for ping in all[60..64].iter().cloned() {
            assert!(stream.push(ping, 0, &mut later).is_empty());
        }
        assert!(
            later.iter().all(|d| d.cleaned.bootstrap),
            "the old state still"
        );
        // Back from the helper, the four pings since are more than are followed in place: once
        // more to the helper, then taken up.
        let (b, p) = stream.params();
        let done = run_helper(jobs.into_iter().next().unwrap(), &b.clone(), &p.clone());
        let again = stream.on_helper(done, &mut later);
        assert!(matches!(again.as_slice(), [HelperJob::CatchUp { pings, .. }] if pings.len() == 4));
        drive(&mut stream, again, &mut later);
        assert!(!stream.bootstrapping());
        for ping in all[64..].iter().cloned() {
            assert!(stream.push(ping, 0, &mut later).is_empty());
        }
        assert_eq!(later.len(), 30);
        assert!(later[4..].iter().all(|d| !d.cleaned.bootstrap));
        out.extend(later);
        let got: Vec<u64> = out.iter().map(|d| d.ping.header.seq).collect();
        assert_eq!(
            got,
            (0..90).collect::<Vec<u64>>(),
            "every ping once, in order"
        );
    }

    #[test]
    fn the_wire_form_carries_offsets_beam_numbers_and_counts() {
        let ping = pings(5, 1).remove(0);
        let mut stream = StreamCleaner::new(BlockParams::default(), StreamParams::default());
        let mut out = push_all(&mut stream, vec![ping.clone()]);
        out[0].received_ns = 7;
        let (h, soundings) = wire_clean_ping(&out[0], 9);
        assert_eq!((h.ping_seq, h.session_id, h.received_time_ns), (0, 5, 7));
        assert_eq!((h.published_time_ns, h.bootstrap, h.rank), (9, 1, 0));
        assert_eq!(h.n_soundings as usize, ping.beams.len());
        assert_eq!(h.soundings_per_flag.iter().sum::<u32>(), h.n_soundings);
        for (s, b) in soundings.iter().zip(&ping.beams) {
            assert_eq!(s.beam, b.beam);
            assert!((s.dz_m - b.dz_m).abs() < 1e-4, "{} {}", s.dz_m, b.dz_m);
        }
    }

    #[test]
    fn verdicts_are_compared_once_and_memory_is_bounded() {
        let v = |ping: u32, beam_idx: u32, flag: Flag| SoundingVerdict {
            ping,
            beam_idx,
            flag,
            residual_m: 0.0,
            residual_sigma: 0.0,
            cell: None,
        };
        let mut kept = StreamVerdicts::new(3);
        let (a, r) = (Flag::Accepted as u8, Flag::NoiseAbove as u8);
        kept.insert(1, 10, vec![a, a]);
        kept.insert(1, 11, vec![a, r]);
        let block = [
            v(0, 0, Flag::Accepted),
            v(0, 1, Flag::Accepted),
            v(1, 0, Flag::Accepted),
            v(1, 1, Flag::Accepted),
            v(2, 0, Flag::Accepted),
        ];
        // Rows 0 and 1 are pings 10 and 11, row 2 ping 12, which the stream never judged.
        let seq = |row: usize| Some(10 + row as u64);
        let found = kept.compare(1, 0..3, seq, &block);
        assert_eq!(
            found,
            Agreement {
                compared: 4,
                disagreements: 1
            }
        );
        assert!(kept.is_empty(), "compared verdicts are forgotten");
        assert_eq!(kept.compare(1, 0..3, seq, &block), Agreement::default());
        for s in 0..10 {
            kept.insert(2, s, vec![a]);
        }
        assert_eq!(kept.len(), 3, "only the newest are kept");
        assert_eq!(kept.compare(2, 0..1, |_| Some(9), &block).compared, 1);
        assert_eq!(kept.compare(2, 0..1, |_| Some(0), &block).compared, 0);
    }
}
