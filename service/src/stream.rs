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
//! marked bootstrap. A new driver session starts the stream again from a bootstrap.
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
use swathclean_core::block::{BlockParams, SoundingVerdict};
use swathclean_core::ping::Ping;
use swathclean_core::stream::{Bootstrap, CleanPing, StreamParams, StreamState, clean_ping};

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

/// The stream's state machine, without threads or clocks but the solve timer: pings in,
/// cleaned pings out (see the module docs).
#[derive(Debug)]
pub struct StreamCleaner {
    block: BlockParams,
    params: StreamParams,
    session_id: Option<u64>,
    state: Option<StreamState>,
    bootstrap: Bootstrap,
    /// The pings the bootstrap holds, with their reception times (it keeps only the pings).
    held: Vec<(Ping, u64)>,
}

impl StreamCleaner {
    /// A stream with no state yet; `block` are the blocks' parameters (the bootstrap block is
    /// cleaned with them).
    pub fn new(block: BlockParams, params: StreamParams) -> Self {
        Self {
            block,
            params,
            session_id: None,
            state: None,
            bootstrap: Bootstrap::default(),
            held: Vec::new(),
        }
    }

    /// Whether the pings are cleaned from a bootstrap block's state or held for one.
    pub fn bootstrapping(&self) -> bool {
        self.state.as_ref().is_none_or(StreamState::is_bootstrap)
    }

    /// Takes up `next` if it is of the current driver session (else it is stale). Pings the
    /// bootstrap still holds are cleaned first, into `out`, so none waits for a later one.
    pub fn adopt(&mut self, next: NextState, out: &mut Vec<StreamDone>) {
        if self.session_id != Some(next.session_id) {
            tracing::debug!(
                block_seq = next.block_seq,
                "stream state of another session"
            );
            return;
        }
        self.flush_into(out);
        let mut state = next.state;
        // The block converged some pings after its last one: it learns those first, so it is
        // not that many pings behind the state it replaces.
        let caught_up = match (&self.state, next.last_seq) {
            (Some(previous), Some(last)) => state.catch_up(previous, last, &self.params),
            _ => 0,
        };
        tracing::debug!(
            block_seq = next.block_seq,
            rank = state.rank(),
            caught_up,
            "stream follows a new block"
        );
        self.state = Some(state);
    }

    /// Cleans `ping` (received at `received_ns`), or holds it for the bootstrap block; what is
    /// ready goes into `out`.
    pub fn push(&mut self, ping: Ping, received_ns: u64, out: &mut Vec<StreamDone>) {
        if self.session_id != Some(ping.header.session_id) {
            // A new driver session may be anywhere: start again from a bootstrap.
            self.flush_into(out);
            self.state = None;
            self.session_id = Some(ping.header.session_id);
        }
        let start = Instant::now();
        if let Some(state) = self.state.as_mut() {
            let cleaned = clean_ping(state, &ping, &self.params);
            state.follow(&cleaned);
            let rank = u32::try_from(state.rank()).unwrap_or(u32::MAX);
            out.push(StreamDone {
                ping,
                received_ns,
                cleaned,
                solve_us: micros_since(start),
                rank,
            });
            return;
        }
        self.held.push((ping.clone(), received_ns));
        if let Some((state, rows)) = self.bootstrap.push(ping, &self.block, &self.params) {
            self.state = state;
            self.release(rows, micros_since(start), out);
        }
    }

    /// Cleans what the bootstrap holds now (nothing if it holds nothing).
    pub fn flush_into(&mut self, out: &mut Vec<StreamDone>) {
        if self.held.is_empty() {
            return;
        }
        let start = Instant::now();
        let (state, rows) = self.bootstrap.flush(&self.block);
        if self.state.is_none() {
            self.state = state;
        }
        self.release(rows, micros_since(start), out);
    }

    /// Pairs the bootstrap block's rows with the held pings.
    fn release(&mut self, rows: Vec<CleanPing>, solve_us: u32, out: &mut Vec<StreamDone>) {
        let held = std::mem::take(&mut self.held);
        debug_assert_eq!(held.len(), rows.len(), "one row per held ping");
        for ((ping, received_ns), cleaned) in held.into_iter().zip(rows) {
            out.push(StreamDone {
                ping,
                received_ns,
                cleaned,
                solve_us,
                rank: 0,
            });
        }
    }
}

fn micros_since(start: Instant) -> u32 {
    u32::try_from(start.elapsed().as_micros()).unwrap_or(u32::MAX)
}

/// The stream's thread: cleans every job's ping from the newest state in `slot`, sends each
/// result back on `results` and wakes the I/O thread. Ends when `jobs` is closed, after
/// cleaning what the bootstrap holds.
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
    for job in jobs {
        match job {
            StreamJob::Ping { ping, received_ns } => {
                if let Some(next) = slot.take() {
                    stream.adopt(*next, &mut out);
                }
                stream.push(ping, received_ns, &mut out);
            }
            StreamJob::Flush => stream.flush_into(&mut out),
        }
        if !send(&mut out) {
            return;
        }
    }
    stream.flush_into(&mut out);
    send(&mut out);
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

    #[track_caller]
    fn check(stream: &mut StreamCleaner, pings: Vec<Ping>, expected_bootstrap: &[bool]) {
        let mut out = Vec::new();
        let seqs: Vec<u64> = pings.iter().map(|p| p.header.seq).collect();
        for (k, ping) in pings.into_iter().enumerate() {
            stream.push(ping, k as u64, &mut out);
        }
        stream.flush_into(&mut out);
        let got: Vec<u64> = out.iter().map(|d| d.ping.header.seq).collect();
        assert_eq!(got, seqs, "every ping once, in order");
        let marked: Vec<bool> = out.iter().map(|d| d.cleaned.bootstrap).collect();
        assert_eq!(marked, expected_bootstrap);
        for d in &out {
            assert_eq!(d.cleaned.soundings.len(), d.ping.beams.len());
            assert_eq!(d.received_ns, d.ping.header.seq);
        }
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
    fn a_block_state_of_the_session_ends_the_bootstrap() {
        let all = pings(4, 60);
        let block = BlockParams::default();
        let cleaned = swathclean_core::block::clean_block(&all[..40], &block, &mut |_| true);
        let state = StreamState::from_block(&cleaned, &block, false).unwrap();
        let mut stream = StreamCleaner::new(block, StreamParams::default());
        let mut out = Vec::new();
        for ping in all[..3].iter().cloned() {
            stream.push(ping, 0, &mut out);
        }
        assert!(out.is_empty(), "held for the bootstrap block");
        let stale = NextState {
            session_id: 99,
            block_seq: 0,
            state: state.clone(),
            last_seq: Some(39),
        };
        stream.adopt(stale, &mut out);
        assert!(
            out.is_empty() && stream.bootstrapping(),
            "another session's"
        );
        stream.adopt(
            NextState {
                session_id: 4,
                block_seq: 0,
                state,
                last_seq: Some(39),
            },
            &mut out,
        );
        assert_eq!(out.len(), 3, "the held pings are cleaned first");
        assert!(!stream.bootstrapping());
        for ping in all[40..].iter().cloned() {
            stream.push(ping, 0, &mut out);
        }
        assert_eq!(out.len(), 23);
        assert!(out[..3].iter().all(|d| d.cleaned.bootstrap && d.rank == 0));
        assert!(out[3..].iter().all(|d| !d.cleaned.bootstrap && d.rank > 0));
    }

    #[test]
    fn the_wire_form_carries_offsets_beam_numbers_and_counts() {
        let ping = pings(5, 1).remove(0);
        let mut stream = StreamCleaner::new(BlockParams::default(), StreamParams::default());
        let mut out = Vec::new();
        stream.push(ping.clone(), 7, &mut out);
        stream.flush_into(&mut out);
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
