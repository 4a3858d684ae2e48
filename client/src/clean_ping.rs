//! The typed subscriber of the stream's cleaned pings, `<prefix>/sonar/pings-clean`, for a
//! navigation process that wants each ping's cleaned soundings within milliseconds of the ping,
//! with the service's health from `<prefix>/sonar/status`.
//!
//! The same event-driven API as `subscriber::TileSubscriber`: a `WaitSet` on the paired event
//! services with a timeout, a blocking iterator or a callback. Ping sequence numbers are
//! checked per driver session; a ping missed (this subscriber's buffer overflowed, or the
//! service never published it) shows as a counted gap.
//!
//! ```no_run
//! use client::subscriber::CleanPingSubscriber;
//! use shared::config::IpcConfig;
//! use std::time::Duration;
//!
//! let mut pings = CleanPingSubscriber::create(&IpcConfig::with_prefix("swathclean"), "my-nav")?;
//! for ping in pings.iter(Duration::from_secs(10)) {
//!     let ping = ping?;
//!     println!("ping {} with {} soundings", ping.header.ping_seq, ping.soundings.len());
//! }
//! # Ok::<_, Box<dyn std::error::Error>>(())
//! ```

use crate::ports::{self, PortOpenError};
use crate::subscriber::TileReceiveError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shared::config::IpcConfig;
use shared::wire::{CleanPingHeader, CleanSounding, LAYOUT_VERSION, ServiceStatus};
use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// One received cleaned ping, copied out of shared memory.
#[derive(Debug, Clone, PartialEq)]
pub struct CleanedPing {
    /// Its header.
    pub header: CleanPingHeader,
    /// Its soundings, in the ping's beam order.
    pub soundings: Vec<CleanSounding>,
    /// Pings of the same driver session missed just before this one, 0 normally.
    pub gap: u64,
}

/// Something the subscriber received.
#[derive(Debug, Clone, PartialEq)]
pub enum CleanPingEvent {
    /// A cleaned ping.
    Ping(Box<CleanedPing>),
    /// A service status sample.
    Status(ServiceStatus),
}

/// Counters of what this subscriber has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CleanPingStats {
    /// Pings received.
    pub pings: u64,
    /// Pings missed according to sequence gaps within a driver session.
    pub pings_missed: u64,
    /// Pings whose sequence number did not increase within a session (a service restart).
    pub out_of_order: u64,
    /// Samples ignored for a foreign layout version.
    pub wrong_layout: u64,
    /// Status samples received.
    pub statuses: u64,
}

/// Subscribes to cleaned pings and status (see the module docs).
pub struct CleanPingSubscriber {
    pings: Subscriber<ipc::Service, [CleanSounding], CleanPingHeader>,
    status: Subscriber<ipc::Service, ServiceStatus, ()>,
    pings_listener: Listener<ipc::Service>,
    status_listener: Listener<ipc::Service>,
    ready: VecDeque<CleanPingEvent>,
    /// The driver session and sequence number of the last ping received.
    last: Option<(u64, u64)>,
    last_status: Option<ServiceStatus>,
    stats: CleanPingStats,
    stopped: bool,
    node: Node<ipc::Service>,
}

impl core::fmt::Debug for CleanPingSubscriber {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CleanPingSubscriber")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl CleanPingSubscriber {
    /// Creates a node named `node_name` with subscribers and listeners for cleaned pings and
    /// status.
    pub fn create(ipc: &IpcConfig, node_name: &str) -> Result<Self, PortOpenError> {
        use shared::config::qos;
        use shared::topics;
        let node = ports::node(ipc, node_name)?;
        let pings = ports::clean_pings(&node, ipc)?
            .subscriber_builder()
            .buffer_size(qos::CLEAN_PINGS_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", topics::CLEAN_PINGS, e))?;
        let status = ports::status(&node, ipc)?
            .subscriber_builder()
            .buffer_size(qos::STATUS_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", topics::STATUS, e))?;
        let pings_listener = ports::listener(&node, ipc, topics::CLEAN_PINGS)?;
        let status_listener = ports::listener(&node, ipc, topics::STATUS)?;
        tracing::info!(prefix = ipc.prefix, "clean-ping subscriber created");
        Ok(Self {
            pings,
            status,
            pings_listener,
            status_listener,
            ready: VecDeque::new(),
            last: None,
            last_status: None,
            stats: CleanPingStats::default(),
            stopped: false,
            node,
        })
    }

    /// Counters of what this subscriber has seen.
    pub fn stats(&self) -> CleanPingStats {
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

    /// Waits up to `timeout` for the next cleaned ping or status; `Ok(None)` on timeout or
    /// signal (see `stopped`).
    pub fn next_event(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<CleanPingEvent>, TileReceiveError> {
        let deadline = Instant::now() + timeout;
        loop {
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

    /// Waits up to `timeout` for the next cleaned ping, remembering status samples on the way.
    pub fn next_ping(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<CleanedPing>, TileReceiveError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_event(left)? {
                Some(CleanPingEvent::Ping(ping)) => return Ok(Some(*ping)),
                Some(CleanPingEvent::Status(_)) => continue,
                None => return Ok(None),
            }
        }
    }

    /// A blocking iterator over cleaned pings; it ends after `idle_timeout` without one, or on
    /// a signal.
    pub fn iter(&mut self, idle_timeout: Duration) -> CleanPingIter<'_> {
        CleanPingIter {
            subscriber: self,
            idle_timeout,
            done: false,
        }
    }

    /// Calls `on_event` for every cleaned ping and status until it breaks, `idle_timeout`
    /// passes without any event, or a signal arrives.
    pub fn run<F: FnMut(CleanPingEvent) -> ControlFlow<()>>(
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
        let _pings_guard = waitset
            .attach_notification(&self.pings_listener)
            .map_err(|e| wait_failed(&e))?;
        let _status_guard = waitset
            .attach_notification(&self.status_listener)
            .map_err(|e| wait_failed(&e))?;
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| wait_failed(&e))?;
        let _ = self.pings_listener.try_wait(|_| {});
        let _ = self.status_listener.try_wait(|_| {});
        if crate::process::termination_requested() {
            self.stopped = true;
        }
        Ok(())
    }

    fn drain(&mut self) -> Result<(), TileReceiveError> {
        let failed = |topic: &'static str, e: &dyn core::fmt::Debug| TileReceiveError::Receive {
            topic,
            reason: format!("{e:?}"),
        };
        while let Some(sample) = self
            .status
            .receive()
            .map_err(|e| failed(shared::topics::STATUS, &e))?
        {
            let status = *sample.payload();
            if status.layout_version != LAYOUT_VERSION {
                self.stats.wrong_layout += 1;
                continue;
            }
            self.stats.statuses += 1;
            self.last_status = Some(status);
            self.ready.push_back(CleanPingEvent::Status(status));
        }
        while let Some(sample) = self
            .pings
            .receive()
            .map_err(|e| failed(shared::topics::CLEAN_PINGS, &e))?
        {
            let header = *sample.user_header();
            if header.layout_version != LAYOUT_VERSION {
                self.stats.wrong_layout += 1;
                continue;
            }
            let gap = match self.last {
                Some((session, seq)) if session == header.session_id => {
                    if header.ping_seq <= seq {
                        self.stats.out_of_order += 1;
                        0
                    } else {
                        header.ping_seq - seq - 1
                    }
                }
                _ => 0,
            };
            if gap > 0 {
                self.stats.pings_missed += gap;
                tracing::warn!(ping_seq = header.ping_seq, missed = gap, "clean-ping gap");
            }
            self.last = Some((header.session_id, header.ping_seq));
            self.stats.pings += 1;
            self.ready
                .push_back(CleanPingEvent::Ping(Box::new(CleanedPing {
                    header,
                    soundings: sample.payload().to_vec(),
                    gap,
                })));
        }
        Ok(())
    }
}

/// Blocking iterator over cleaned pings (`CleanPingSubscriber::iter`).
#[derive(Debug)]
pub struct CleanPingIter<'a> {
    subscriber: &'a mut CleanPingSubscriber,
    idle_timeout: Duration,
    done: bool,
}

impl Iterator for CleanPingIter<'_> {
    type Item = Result<CleanedPing, TileReceiveError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.subscriber.next_ping(self.idle_timeout) {
            Ok(Some(ping)) => Some(Ok(ping)),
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
