//! The typed tile subscriber for mapping and navigation processes: cleaned tiles from
//! `<prefix>/sonar/tiles` with their per-sounding verdicts from `<prefix>/sonar/flags`, and the
//! service's health from `<prefix>/sonar/status`.
//!
//! Waiting is event-driven: a `WaitSet` on the event services paired with the tiles and status
//! topics, with a timeout, so a quiet pipeline costs no CPU. Tile sequence numbers are checked;
//! a missed tile (this subscriber was too slow and its buffer overflowed) shows as a counted gap.
//! Ping sequence numbers are checked too: pings of a driver session between two tiles that are
//! in neither show as a counted hole, and a service restart (its status `run_id` changes) is
//! counted.
//! Use it as a blocking iterator or with a callback.
//! `CleanPingSubscriber` (re-exported here) is the same for the stream's cleaned pings.
//!
//! ```no_run
//! use client::subscriber::{TileEvent, TileSubscriber};
//! use shared::config::IpcConfig;
//! use std::time::Duration;
//!
//! let mut tiles = TileSubscriber::create(&IpcConfig::with_prefix("swathclean"), "my-mapper")?;
//! // Blocking iterator: ends after 10 s without a tile, or on SIGINT / SIGTERM.
//! for tile in tiles.iter(Duration::from_secs(10)) {
//!     let tile = tile?;
//!     println!("tile {} with {} cells, {} missed before it", tile.header.tile_seq, tile.cells.len(), tile.gap);
//! }
//! // Callback form, which also sees status samples.
//! tiles.run(Duration::from_secs(10), |event| {
//!     if let TileEvent::Status(status) = event {
//!         println!("{} pings in tiles", status.pings_in_tiles);
//!     }
//!     std::ops::ControlFlow::Continue(())
//! })?;
//! # Ok::<_, Box<dyn std::error::Error>>(())
//! ```

pub use crate::clean_ping::{
    CleanPingEvent, CleanPingIter, CleanPingStats, CleanPingSubscriber, CleanedPing,
};
use crate::ports::{self, PortOpenError};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shared::config::IpcConfig;
use shared::wire::{Cell, FlagsHeader, LAYOUT_VERSION, ServiceStatus, SoundingVerdict, TileHeader};
use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// Why receiving failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TileReceiveError {
    /// A subscriber could not receive.
    #[error("receiving from {topic}: {reason}")]
    Receive {
        /// The topic.
        topic: &'static str,
        /// iceoryx2's error, formatted.
        reason: String,
    },
    /// Waiting failed.
    #[error("waiting for events: {reason}")]
    Wait {
        /// iceoryx2's error, formatted.
        reason: String,
    },
}

/// One received tile, copied out of shared memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    /// The tile's header.
    pub header: TileHeader,
    /// Cells, row-major by (ping, bin): `header.n_pings * header.n_bins` of them.
    pub cells: Vec<Cell>,
    /// The verdicts on the tile's soundings, if they arrived (they are published just before the tile).
    pub flags: Option<(FlagsHeader, Vec<SoundingVerdict>)>,
    /// Tiles missed just before this one (sequence gap), 0 normally.
    pub gap: u64,
    /// Pings of the same driver session between the previous tile received and this one that
    /// are in neither: in tiles this subscriber missed, or never published (lost in a service
    /// restart, dropped under overload, rejected); 0 normally.
    pub ping_hole: u64,
}

/// Something the subscriber received.
#[derive(Debug, Clone, PartialEq)]
pub enum TileEvent {
    /// A cleaned tile.
    Tile(Box<Tile>),
    /// A service status sample.
    Status(ServiceStatus),
}

/// Counters of what this subscriber has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SubscriberStats {
    /// Tiles received.
    pub tiles: u64,
    /// Tiles missed according to sequence gaps.
    pub tiles_missed: u64,
    /// Times the service restarted: its status `run_id` changed, or the tile sequence went
    /// backwards (a service that kept no state file).
    pub service_restarts: u64,
    /// Pings in holes between consecutive tiles of one driver session (`Tile::ping_hole`).
    pub pings_missing: u64,
    /// Tiles received without their verdicts.
    pub tiles_without_flags: u64,
    /// Samples ignored for a foreign layout version.
    pub wrong_layout: u64,
    /// Status samples received.
    pub statuses: u64,
}

/// Subscribes to tiles, flags and status (see the module docs).
pub struct TileSubscriber {
    tiles: Subscriber<ipc::Service, [Cell], TileHeader>,
    flags: Subscriber<ipc::Service, [SoundingVerdict], FlagsHeader>,
    status: Subscriber<ipc::Service, ServiceStatus, ()>,
    tiles_listener: Listener<ipc::Service>,
    status_listener: Listener<ipc::Service>,
    pending_flags: VecDeque<(FlagsHeader, Vec<SoundingVerdict>)>,
    ready: VecDeque<TileEvent>,
    next_tile_seq: Option<u64>,
    /// The driver session and last ping of the previous tile.
    last_tile_ping: Option<(u64, u64)>,
    /// The status `run_id` of the service seen last, and whether it changed since the last tile.
    run_id: Option<u64>,
    restart_seen_since_tile: bool,
    last_status: Option<ServiceStatus>,
    stats: SubscriberStats,
    stopped: bool,
    node: Node<ipc::Service>,
}

impl core::fmt::Debug for TileSubscriber {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TileSubscriber")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl TileSubscriber {
    /// Creates a node named `node_name` with subscribers and listeners for tiles, flags and status.
    pub fn create(ipc: &IpcConfig, node_name: &str) -> Result<Self, PortOpenError> {
        use shared::config::qos;
        use shared::topics;
        let node = ports::node(ipc, node_name)?;
        let tiles = ports::tiles(&node, ipc)?
            .subscriber_builder()
            .buffer_size(qos::TILES_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", topics::TILES, e))?;
        let flags = ports::flags(&node, ipc)?
            .subscriber_builder()
            .buffer_size(qos::TILES_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", topics::FLAGS, e))?;
        let status = ports::status(&node, ipc)?
            .subscriber_builder()
            .buffer_size(qos::STATUS_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", topics::STATUS, e))?;
        let tiles_listener = ports::listener(&node, ipc, topics::TILES)?;
        let status_listener = ports::listener(&node, ipc, topics::STATUS)?;
        tracing::info!(prefix = ipc.prefix, "tile subscriber created");
        Ok(Self {
            tiles,
            flags,
            status,
            tiles_listener,
            status_listener,
            pending_flags: VecDeque::new(),
            ready: VecDeque::new(),
            next_tile_seq: None,
            last_tile_ping: None,
            run_id: None,
            restart_seen_since_tile: false,
            last_status: None,
            stats: SubscriberStats::default(),
            stopped: false,
            node,
        })
    }

    /// Counters of what this subscriber has seen.
    pub fn stats(&self) -> SubscriberStats {
        self.stats
    }

    /// The most recent service status, if any arrived.
    pub fn last_status(&self) -> Option<ServiceStatus> {
        self.last_status
    }

    /// Whether SIGINT or SIGTERM ended a wait.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// The node.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Waits up to `timeout` for the next tile or status; `Ok(None)` on timeout or signal
    /// (see `stopped`).
    pub fn next_event(&mut self, timeout: Duration) -> Result<Option<TileEvent>, TileReceiveError> {
        let deadline = Instant::now() + timeout;
        loop {
            // Samples may already be queued (several per wake-up): take them before sleeping.
            self.drain()?;
            if let Some(event) = self.ready.pop_front() {
                return Ok(Some(event));
            }
            let now = Instant::now();
            if now >= deadline || self.stopped {
                return Ok(None);
            }
            self.wait(deadline - now)?;
        }
    }

    /// Waits up to `timeout` for the next tile, remembering status samples on the way.
    pub fn next_tile(&mut self, timeout: Duration) -> Result<Option<Tile>, TileReceiveError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_event(left)? {
                Some(TileEvent::Tile(tile)) => return Ok(Some(*tile)),
                Some(TileEvent::Status(_)) => continue,
                None => return Ok(None),
            }
        }
    }

    /// A blocking iterator over tiles; it ends after `idle_timeout` without a tile, or on a signal.
    pub fn iter(&mut self, idle_timeout: Duration) -> TileIter<'_> {
        TileIter {
            subscriber: self,
            idle_timeout,
            done: false,
        }
    }

    /// Calls `on_event` for every tile and status until it breaks, `idle_timeout` passes without
    /// any event, or a signal arrives.
    pub fn run<F: FnMut(TileEvent) -> ControlFlow<()>>(
        &mut self,
        idle_timeout: Duration,
        mut on_event: F,
    ) -> Result<(), TileReceiveError> {
        while let Some(event) = self.next_event(idle_timeout)? {
            if on_event(event).is_break() {
                break;
            }
        }
        Ok(())
    }

    fn wait(&mut self, timeout: Duration) -> Result<(), TileReceiveError> {
        let wait_failed = |e: &dyn core::fmt::Debug| TileReceiveError::Wait {
            reason: format!("{e:?}"),
        };
        let waitset = ports::waitset().map_err(|e| wait_failed(&e))?;
        let _tiles_guard = waitset
            .attach_notification(&self.tiles_listener)
            .map_err(|e| wait_failed(&e))?;
        let _status_guard = waitset
            .attach_notification(&self.status_listener)
            .map_err(|e| wait_failed(&e))?;
        // Any signal ends the wait (`WaitSetRunResult::Interrupt`); the caller's loop waits
        // again for the time left, and only SIGTERM or SIGINT stop it.
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| wait_failed(&e))?;
        // Consume the notifications; the samples themselves are read in `drain`.
        let _ = self.tiles_listener.try_wait(|_| {});
        let _ = self.status_listener.try_wait(|_| {});
        if crate::process::termination_requested() {
            self.stopped = true;
        }
        Ok(())
    }

    /// Moves every flags sample that has arrived into `pending_flags` (bounded).
    fn drain_flags(&mut self) -> Result<(), TileReceiveError> {
        while let Some(sample) = self
            .flags
            .receive()
            .map_err(|e| receive_failed(shared::topics::FLAGS, &e))?
        {
            let header = *sample.user_header();
            if header.layout_version != LAYOUT_VERSION {
                self.stats.wrong_layout += 1;
                continue;
            }
            self.pending_flags
                .push_back((header, sample.payload().to_vec()));
            // Bounded: flags whose tile was lost never find a partner.
            while self.pending_flags.len() > 2 * shared::config::qos::TILES_BUFFER {
                self.pending_flags.pop_front();
            }
        }
        Ok(())
    }

    /// Removes and returns the pending flags of the tile with `header`, if they have arrived.
    fn take_flags(&mut self, header: &TileHeader) -> Option<(FlagsHeader, Vec<SoundingVerdict>)> {
        self.pending_flags
            .iter()
            .position(|(f, _)| f.tile_seq == header.tile_seq && f.session_id == header.session_id)
            .and_then(|i| self.pending_flags.remove(i))
    }

    fn drain(&mut self) -> Result<(), TileReceiveError> {
        while let Some(sample) = self
            .status
            .receive()
            .map_err(|e| receive_failed(shared::topics::STATUS, &e))?
        {
            let status = *sample.payload();
            if status.layout_version != LAYOUT_VERSION {
                self.stats.wrong_layout += 1;
                continue;
            }
            self.stats.statuses += 1;
            if self.run_id.is_some_and(|r| r != status.run_id) {
                self.stats.service_restarts += 1;
                self.restart_seen_since_tile = true;
                tracing::warn!(run_id = status.run_id, "the service restarted");
            }
            self.run_id = Some(status.run_id);
            self.last_status = Some(status);
            self.ready.push_back(TileEvent::Status(status));
        }
        // Flags are published before their tile, so take them first.
        self.drain_flags()?;
        while let Some(sample) = self
            .tiles
            .receive()
            .map_err(|e| receive_failed(shared::topics::TILES, &e))?
        {
            let header = *sample.user_header();
            if header.layout_version != LAYOUT_VERSION {
                self.stats.wrong_layout += 1;
                continue;
            }
            let gap = self.sequence_gap(header.tile_seq);
            let ping_hole = self.ping_hole(&header);
            let mut flags = self.take_flags(&header);
            if flags.is_none() {
                // This tile's flags were published before it, but may have arrived after the
                // flags were drained above (two tiles published back to back): drain again.
                self.drain_flags()?;
                flags = self.take_flags(&header);
            }
            // Older flags can no longer find their tile.
            self.pending_flags
                .retain(|(f, _)| f.tile_seq > header.tile_seq);
            if flags.is_none() {
                self.stats.tiles_without_flags += 1;
            }
            self.stats.tiles += 1;
            self.ready.push_back(TileEvent::Tile(Box::new(Tile {
                header,
                cells: sample.payload().to_vec(),
                flags,
                gap,
                ping_hole,
            })));
        }
        Ok(())
    }

    fn sequence_gap(&mut self, tile_seq: u64) -> u64 {
        let gap = match self.next_tile_seq {
            Some(expected) if tile_seq > expected => tile_seq - expected,
            Some(expected) if tile_seq < expected => {
                if !self.restart_seen_since_tile {
                    self.stats.service_restarts += 1;
                    tracing::warn!(
                        tile_seq,
                        "tile sequence went backwards: the service restarted"
                    );
                }
                0
            }
            _ => 0,
        };
        if gap > 0 {
            self.stats.tiles_missed += gap;
            tracing::warn!(tile_seq, missed = gap, "tile sequence gap");
        }
        self.next_tile_seq = Some(tile_seq + 1);
        self.restart_seen_since_tile = false;
        gap
    }

    /// The pings of the tile's session between the previous tile's last and this one's first.
    fn ping_hole(&mut self, header: &TileHeader) -> u64 {
        let hole = match self.last_tile_ping {
            Some((session, last)) if session == header.session_id => {
                header.first_ping_seq.saturating_sub(last.saturating_add(1))
            }
            _ => 0,
        };
        if hole > 0 {
            self.stats.pings_missing += hole;
            tracing::warn!(
                tile_seq = header.tile_seq,
                first_ping_seq = header.first_ping_seq,
                missing = hole,
                "ping hole between tiles"
            );
        }
        self.last_tile_ping = Some((header.session_id, header.last_ping_seq));
        hole
    }
}

/// Blocking iterator over tiles (`TileSubscriber::iter`).
#[derive(Debug)]
pub struct TileIter<'a> {
    subscriber: &'a mut TileSubscriber,
    idle_timeout: Duration,
    done: bool,
}

impl Iterator for TileIter<'_> {
    type Item = Result<Tile, TileReceiveError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.subscriber.next_tile(self.idle_timeout) {
            Ok(Some(tile)) => Some(Ok(tile)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// A status-only subscriber: the service's health without receiving any tile (e.g. for a driver
/// that paces itself to the service, like `fake-sonar --rate max`).
pub struct StatusSubscriber {
    status: Subscriber<ipc::Service, ServiceStatus, ()>,
    listener: Listener<ipc::Service>,
    last: Option<ServiceStatus>,
    pace_stream: bool,
    node: Node<ipc::Service>,
}

impl core::fmt::Debug for StatusSubscriber {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StatusSubscriber")
            .field("last", &self.last)
            .finish_non_exhaustive()
    }
}

impl StatusSubscriber {
    /// Creates a node named `node_name` with a status subscriber and listener.
    pub fn create(ipc: &IpcConfig, node_name: &str) -> Result<Self, PortOpenError> {
        let node = ports::node(ipc, node_name)?;
        let status = ports::status(&node, ipc)?
            .subscriber_builder()
            .buffer_size(shared::config::qos::STATUS_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", shared::topics::STATUS, e))?;
        let listener = ports::listener(&node, ipc, shared::topics::STATUS)?;
        Ok(Self {
            status,
            listener,
            last: None,
            pace_stream: false,
            node,
        })
    }

    /// Whether `wait_for_room` also waits for the service's stream (`[stream] enabled`; see
    /// `PingPublisher::stream_publishers`).
    pub fn pace_stream(&mut self, on: bool) {
        self.pace_stream = on;
    }

    /// The newest status received so far, after taking what is buffered.
    pub fn latest(&mut self) -> Result<Option<ServiceStatus>, TileReceiveError> {
        while let Some(sample) = self
            .status
            .receive()
            .map_err(|e| receive_failed(shared::topics::STATUS, &e))?
        {
            if sample.payload().layout_version == LAYOUT_VERSION {
                self.last = Some(*sample.payload());
            }
        }
        Ok(self.last)
    }

    /// Waits up to `timeout` for a status notification, then returns the newest status.
    pub fn wait(&mut self, timeout: Duration) -> Result<Option<ServiceStatus>, TileReceiveError> {
        match self.listener.timed_wait(|_| {}, timeout) {
            // A signal woke it: the caller decides whether to wait again.
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => {
                return Err(TileReceiveError::Wait {
                    reason: format!("{e:?}"),
                });
            }
        }
        self.latest()
    }

    /// The node.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Paces a publisher that sends as fast as the service takes pings: waits until fewer than
    /// half the service's frame buffer are unread and fewer than `max_in_flight` pings are
    /// unread or in the service's work (and, with `pace_stream`, fewer than half the frame
    /// buffer wait for the stream), counting only pings since `base` (the status before the
    /// publisher's first ping). `sent` is what the publisher has sent since then. Gives up
    /// when the service makes no progress for `give_up_after`; `node` is the publisher's, so
    /// SIGINT / SIGTERM end the wait.
    pub fn wait_for_room(
        &mut self,
        node: &Node<ipc::Service>,
        base: &ServiceStatus,
        sent: u64,
        max_in_flight: u64,
        give_up_after: Duration,
    ) -> Result<Room, PaceError> {
        let window = (shared::config::qos::FRAMES_BUFFER / 2) as u64;
        let mut progress = None;
        let mut stalled_since = Instant::now();
        loop {
            let latest = self.latest()?.unwrap_or_default();
            // Only this publisher's pings: the service may have received others before.
            let received = latest.pings_received.saturating_sub(base.pings_received);
            let done = latest
                .pings_accounted()
                .saturating_sub(base.pings_accounted());
            let in_buffer = sent.saturating_sub(received);
            let in_flight = received.saturating_sub(done);
            // Pings received that the stream has not yet published or counted as dropped.
            let stream_done = |s: &ServiceStatus| {
                s.pings_streamed
                    + s.stream_pings_dropped
                    + s.rejected_malformed
                    + s.rejected_out_of_order
            };
            let streamed = stream_done(&latest).saturating_sub(stream_done(base));
            let stream_backlog = received.saturating_sub(streamed);
            let stream_room = !self.pace_stream || stream_backlog < window;
            if in_buffer < window && in_flight + in_buffer < max_in_flight && stream_room {
                return Ok(Room::Ready);
            }
            if progress != Some((received, done, streamed)) {
                progress = Some((received, done, streamed));
                stalled_since = Instant::now();
            } else if stalled_since.elapsed() > give_up_after {
                return Err(PaceError::Stalled {
                    seconds: give_up_after.as_secs(),
                    status: Box::new(latest),
                });
            }
            if !crate::process::pause(node, Duration::ZERO) {
                return Ok(Room::Interrupted);
            }
            self.wait(Duration::from_millis(50))?;
        }
    }
}

/// What [`StatusSubscriber::wait_for_room`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Room {
    /// The service can take the next ping.
    Ready,
    /// SIGINT or SIGTERM arrived while waiting.
    Interrupted,
}

/// Why pacing to the service failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PaceError {
    /// Reading the status failed.
    #[error(transparent)]
    Receive(#[from] TileReceiveError),
    /// The service made no progress.
    #[error("the service took no ping for {seconds} s (status: {status:?})")]
    Stalled {
        /// How long it was given.
        seconds: u64,
        /// Its last status.
        status: Box<ServiceStatus>,
    },
}

/// The error of a failed `receive` on `topic`.
fn receive_failed(topic: &'static str, e: &dyn core::fmt::Debug) -> TileReceiveError {
    TileReceiveError::Receive {
        topic,
        reason: format!("{e:?}"),
    }
}
