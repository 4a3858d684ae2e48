//! The typed ping publisher a sonar driver links against: one ping per iceoryx2 sample
//! (`[Beam]` slice with a `PingHeader` user header) on `<prefix>/sonar/frames`, followed by a
//! notification on the paired event service so that the service wakes up without polling.
//!
//! It never blocks: the frames service uses safe overflow (a slow or stopped service loses its
//! oldest pings, which it sees as sequence gaps), and every failure is counted in
//! `PublisherStats` instead of stalling the driver.
//!
//! ```no_run
//! use client::publisher::PingPublisher;
//! use shared::config::IpcConfig;
//! use shared::wire::{Beam, PingHeader};
//!
//! let mut publisher = PingPublisher::create(&IpcConfig::with_prefix("swathclean"), "my-driver")?;
//! let session_id = 0x5eed; // a new random id at every driver start
//! let beams = vec![
//!     Beam::new(0, -10.0, [0.0, -10.0, -20.0]),
//!     Beam::new(1, 10.0, [0.0, 10.0, -20.5]),
//! ];
//! let header = PingHeader::new(session_id, 0, 1_700_000_000_000_000_000, [500_000.0, 4.0e6, 0.0]);
//! publisher.publish(&header, &beams)?;
//! println!("{:?}", publisher.stats());
//! # Ok::<_, Box<dyn std::error::Error>>(())
//! ```

use crate::ports::{self, PortOpenError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use shared::config::IpcConfig;
use shared::wire::{Beam, LAYOUT_VERSION, MAX_BEAMS, PingHeader};

/// Why one ping was not sent (it is also counted in `PublisherStats`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PingPublishError {
    /// More beams than `MAX_BEAMS`.
    #[error("ping has {n_beams} beams, more than the {max} a frame holds")]
    TooManyBeams {
        /// Beams offered.
        n_beams: usize,
        /// Capacity.
        max: usize,
    },
    /// No shared-memory chunk was available.
    #[error("loaning a frame failed: {0:?}")]
    Loan(iceoryx2::port::LoanError),
    /// The sample could not be delivered.
    #[error("sending a frame failed: {0:?}")]
    Send(iceoryx2::port::SendError),
}

/// What the publisher has done so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PublisherStats {
    /// Pings handed to iceoryx2.
    pub sent: u64,
    /// Pings refused for having more than `MAX_BEAMS` beams.
    pub too_many_beams: u64,
    /// Pings lost because no chunk could be loaned.
    pub loan_failed: u64,
    /// Pings lost because sending failed.
    pub send_failed: u64,
    /// Wake-up notifications that failed (the ping itself was sent).
    pub notify_failed: u64,
}

/// Publishes pings on `<prefix>/sonar/frames` (see the module docs).
pub struct PingPublisher {
    // Ports before the node: fields drop in declaration order.
    publisher: Publisher<ipc::Service, [Beam], PingHeader>,
    notifier: Notifier<ipc::Service>,
    frames: ports::Frames,
    tiles: Option<ports::Tiles>,
    clean_pings: Option<ports::CleanPings>,
    stats: PublisherStats,
    node: Node<ipc::Service>,
}

impl core::fmt::Debug for PingPublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PingPublisher")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl PingPublisher {
    /// Creates a node named `node_name` and the frames publisher and notifier.
    pub fn create(ipc: &IpcConfig, node_name: &str) -> Result<Self, PortOpenError> {
        let node = ports::node(ipc, node_name)?;
        let frames = ports::frames(&node, ipc)?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(MAX_BEAMS)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| ports::port_failed("publisher", shared::topics::FRAMES, e))?;
        let notifier = ports::notifier(&node, ipc, shared::topics::FRAMES)?;
        tracing::info!(prefix = ipc.prefix, "ping publisher created");
        Ok(Self {
            publisher,
            notifier,
            frames,
            tiles: ports::tiles(&node, ipc).ok(),
            clean_pings: ports::clean_pings(&node, ipc).ok(),
            stats: PublisherStats::default(),
            node,
        })
    }

    /// Loans a frame, fills it with `header` and `beams`, sends it and wakes the subscribers.
    ///
    /// `header.n_beams` and `header.layout_version` are set here. Never blocks; a failure is
    /// counted and returned, and the driver goes on with its next ping.
    pub fn publish(&mut self, header: &PingHeader, beams: &[Beam]) -> Result<(), PingPublishError> {
        if beams.len() > MAX_BEAMS {
            self.stats.too_many_beams += 1;
            return Err(PingPublishError::TooManyBeams {
                n_beams: beams.len(),
                max: MAX_BEAMS,
            });
        }
        let mut sample = match self.publisher.loan_slice_uninit(beams.len()) {
            Ok(sample) => sample,
            Err(e) => {
                self.stats.loan_failed += 1;
                tracing::debug!(error = ?e, "loan failed");
                return Err(PingPublishError::Loan(e));
            }
        };
        let user_header = sample.user_header_mut();
        *user_header = *header;
        user_header.layout_version = LAYOUT_VERSION;
        // Bounded by MAX_BEAMS above, so the count fits.
        user_header.n_beams = beams.len() as u32;
        let sample = sample.write_from_slice(beams);
        if let Err(e) = sample.send() {
            self.stats.send_failed += 1;
            tracing::debug!(error = ?e, "send failed");
            return Err(PingPublishError::Send(e));
        }
        self.stats.sent += 1;
        if self.notifier.notify().is_err() {
            self.stats.notify_failed += 1;
        }
        Ok(())
    }

    /// What the publisher has done so far.
    pub fn stats(&self) -> PublisherStats {
        self.stats
    }

    /// Subscribers currently connected to the frames service (the cleaning service, a recorder).
    pub fn frame_subscribers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.frames.dynamic_config().number_of_subscribers()
    }

    /// Subscribers currently connected to the tiles service (0 if it could not be opened).
    pub fn tile_subscribers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.tiles
            .as_ref()
            .map_or(0, |t| t.dynamic_config().number_of_subscribers())
    }

    /// Publishers on the cleaned-ping service: 1 while a service with the stream on runs
    /// (0 if it could not be opened).
    pub fn stream_publishers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.clean_pings
            .as_ref()
            .map_or(0, |t| t.dynamic_config().number_of_publishers())
    }

    /// The node, e.g. for `node.wait(cycle)` pacing that also notices SIGTERM.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}
