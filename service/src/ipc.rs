//! The service's iceoryx2 adapter: one node, the frames subscriber and listener, the tiles,
//! flags, status and (with the stream on) cleaned-ping publishers with their notifiers, and the
//! in-process "block done" event the worker threads and the stream's thread use to wake the
//! I/O thread. Sample <-> domain conversion only; the event loop
//! lives in `run`.
//!
//! The services are opened through `client::ports`, with the QoS numbers of
//! `shared::config::qos`, so that the driver, the service and the subscribers may start in any
//! order. `ipc::Service` ports are not `Send`: everything here stays on the I/O thread, except
//! `WorkerWaker`, which each worker creates on its own thread with its own node.

use crate::frame::WireFrame;
use client::PortOpenError;
use client::ports;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shared::config::{IpcConfig, qos};
use shared::topics;
use shared::wire::{
    Beam, Cell, CleanPingHeader, CleanSounding, FlagsHeader, MAX_BEAMS, PingHeader, ServiceStatus,
    SoundingVerdict, TileHeader,
};

/// The internal event service on which workers announce finished blocks.
const WORKER_DONE: &str = "swathclean/internal/worker-done";

/// Why the service's iceoryx2 resources could not be set up or used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IpcError {
    /// The config, the node, a service or a port could not be set up.
    #[error(transparent)]
    Open(#[from] PortOpenError),
    /// Receiving a frame failed.
    #[error("receiving a frame: {0:?}")]
    Receive(iceoryx2::port::ReceiveError),
    /// Loaning or sending an output sample failed.
    #[error("publishing on {topic}: {reason}")]
    Publish {
        /// The topic.
        topic: &'static str,
        /// iceoryx2's error, formatted.
        reason: String,
    },
}

fn publish_failed(topic: &'static str, e: impl core::fmt::Debug) -> IpcError {
    IpcError::Publish {
        topic,
        reason: format!("{e:?}"),
    }
}

/// Routes iceoryx2's own log into `tracing`: the workspace builds iceoryx2 with its `tracing`
/// logger, so only iceoryx2's level filter is set here (from `IOX2_LOG_LEVEL`, default warn).
pub fn route_iceoryx2_log() {
    set_log_level_from_env_or(LogLevel::Warn);
}

/// What the frames listener reported on a wake-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameEvents {
    /// "New frame" notifications.
    pub samples: u64,
    /// A frames notifier (a driver) was found dead.
    pub driver_died: bool,
}

/// The service's ports (see the module docs).
pub struct ServiceIpc {
    frames: Subscriber<ipc::Service, [Beam], PingHeader>,
    frames_listener: Listener<ipc::Service>,
    done_listener: Listener<ipc::Service>,
    tiles: Publisher<ipc::Service, [Cell], TileHeader>,
    flags: Publisher<ipc::Service, [SoundingVerdict], FlagsHeader>,
    status: Publisher<ipc::Service, ServiceStatus, ()>,
    tiles_notifier: Notifier<ipc::Service>,
    status_notifier: Notifier<ipc::Service>,
    /// The `sonar/pings-clean` ports, once `open_clean_pings` ran.
    clean_pings: Option<CleanPingPorts>,
    node: Node<ipc::Service>,
}

/// The `sonar/pings-clean` publisher and its notifier.
struct CleanPingPorts {
    publisher: Publisher<ipc::Service, [CleanSounding], CleanPingHeader>,
    notifier: Notifier<ipc::Service>,
}

impl core::fmt::Debug for ServiceIpc {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServiceIpc").finish_non_exhaustive()
    }
}

impl ServiceIpc {
    /// Creates the node and every port of the service.
    pub fn create(ipc: &IpcConfig) -> Result<Self, IpcError> {
        let node = ports::node(ipc, "swathclean-serve")?;

        // The listener before the subscriber, so that a frame the subscriber takes is never
        // notified before someone listens (`run` also drains frames on every wake-up).
        let frames_listener = ports::listener(&node, ipc, topics::FRAMES)?;
        let frames = ports::frames(&node, ipc)?
            .subscriber_builder()
            .buffer_size(qos::FRAMES_BUFFER)
            .create()
            .map_err(|e| ports::port_failed("subscriber", topics::FRAMES, e))?;
        let tiles = ports::tiles(&node, ipc)?
            .publisher_builder()
            .initial_max_slice_len(qos::TILES_INITIAL_CELLS)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ports::port_failed("publisher", topics::TILES, e))?;
        let flags = ports::flags(&node, ipc)?
            .publisher_builder()
            .initial_max_slice_len(qos::FLAGS_INITIAL_SOUNDINGS)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ports::port_failed("publisher", topics::FLAGS, e))?;
        let status = ports::status(&node, ipc)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ports::port_failed("publisher", topics::STATUS, e))?;

        Ok(Self {
            frames,
            frames_listener,
            done_listener: ports::listener(&node, ipc, WORKER_DONE)?,
            tiles,
            flags,
            status,
            tiles_notifier: ports::notifier(&node, ipc, topics::TILES)?,
            status_notifier: ports::notifier(&node, ipc, topics::STATUS)?,
            clean_pings: None,
            node,
        })
    }

    /// Creates the `sonar/pings-clean` publisher and notifier (the stream is on).
    pub fn open_clean_pings(&mut self, ipc: &IpcConfig) -> Result<(), IpcError> {
        let publisher = ports::clean_pings(&self.node, ipc)?
            .publisher_builder()
            .initial_max_slice_len(qos::CLEAN_PINGS_INITIAL_SOUNDINGS)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ports::port_failed("publisher", topics::CLEAN_PINGS, e))?;
        let notifier = ports::notifier(&self.node, ipc, topics::CLEAN_PINGS)?;
        self.clean_pings = Some(CleanPingPorts {
            publisher,
            notifier,
        });
        Ok(())
    }

    /// Publishes one cleaned ping and wakes its subscribers (nothing without
    /// `open_clean_pings`).
    pub fn publish_clean_ping(
        &self,
        header: &CleanPingHeader,
        soundings: &[CleanSounding],
    ) -> Result<(), IpcError> {
        let Some(CleanPingPorts {
            publisher,
            notifier,
        }) = &self.clean_pings
        else {
            return Ok(());
        };
        let mut sample = publisher
            .loan_slice_uninit(soundings.len())
            .map_err(|e| publish_failed(topics::CLEAN_PINGS, e))?;
        *sample.user_header_mut() = *header;
        sample
            .write_from_slice(soundings)
            .send()
            .map_err(|e| publish_failed(topics::CLEAN_PINGS, e))?;
        let _ = notifier.notify();
        Ok(())
    }

    /// The node (for `try_cleanup_dead_nodes`).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The listener woken by the driver after each frame (attach it to the WaitSet with a deadline).
    pub fn frames_listener(&self) -> &Listener<ipc::Service> {
        &self.frames_listener
    }

    /// The listener woken by workers after each block.
    pub fn done_listener(&self) -> &Listener<ipc::Service> {
        &self.done_listener
    }

    /// Consumes the frames listener's pending notifications.
    pub fn take_frame_events(&self) -> FrameEvents {
        let mut events = FrameEvents::default();
        let _ = self.frames_listener.try_wait(|activation| {
            if activation.id.as_value() == qos::EVENT_NOTIFIER_DEAD {
                events.driver_died = true;
            } else {
                events.samples += activation.count;
            }
        });
        events
    }

    /// Consumes the workers' pending notifications.
    pub fn take_done_events(&self) {
        let _ = self.done_listener.try_wait(|_| {});
    }

    /// The next buffered frame, copied into an owned ping (the sample is released at once).
    pub fn receive_frame(&self) -> Result<Option<WireFrame>, IpcError> {
        let Some(sample) = self.frames.receive().map_err(IpcError::Receive)? else {
            return Ok(None);
        };
        let header = *sample.user_header();
        // The slice cannot exceed the publisher's capacity, but a foreign publisher might try:
        // copy at most MAX_BEAMS + 1 so validation still sees the excess.
        let payload = sample.payload();
        let beams = payload[..payload.len().min(MAX_BEAMS + 1)].to_vec();
        Ok(Some(WireFrame { header, beams }))
    }

    /// Publishes one tile: the verdicts first, then the cells, then one wake-up.
    pub fn publish_tile(
        &self,
        header: &TileHeader,
        cells: &[Cell],
        flags_header: &FlagsHeader,
        verdicts: &[SoundingVerdict],
    ) -> Result<(), IpcError> {
        let mut sample = self
            .flags
            .loan_slice_uninit(verdicts.len())
            .map_err(|e| publish_failed(topics::FLAGS, e))?;
        *sample.user_header_mut() = *flags_header;
        sample
            .write_from_slice(verdicts)
            .send()
            .map_err(|e| publish_failed(topics::FLAGS, e))?;
        let mut sample = self
            .tiles
            .loan_slice_uninit(cells.len())
            .map_err(|e| publish_failed(topics::TILES, e))?;
        *sample.user_header_mut() = *header;
        sample
            .write_from_slice(cells)
            .send()
            .map_err(|e| publish_failed(topics::TILES, e))?;
        let _ = self.tiles_notifier.notify();
        Ok(())
    }

    /// Publishes a status sample and wakes its subscribers.
    pub fn publish_status(&self, status: &ServiceStatus) -> Result<(), IpcError> {
        self.status
            .send_copy(*status)
            .map_err(|e| publish_failed(topics::STATUS, e))?;
        let _ = self.status_notifier.notify();
        Ok(())
    }
}

/// A worker thread's (or the stream thread's) own node and notifier on the "block done" event
/// (created on that thread).
pub struct WorkerWaker {
    notifier: Notifier<ipc::Service>,
    _node: Node<ipc::Service>,
}

impl core::fmt::Debug for WorkerWaker {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WorkerWaker").finish_non_exhaustive()
    }
}

impl WorkerWaker {
    /// Creates the worker's node (named after `worker`) and notifier.
    pub fn create(ipc: &IpcConfig, worker: usize) -> Result<Self, IpcError> {
        Self::named(ipc, &format!("swathclean-worker-{worker}"))
    }

    /// Creates a node named `node_name` and its notifier.
    pub fn named(ipc: &IpcConfig, node_name: &str) -> Result<Self, IpcError> {
        let node = ports::node(ipc, node_name)?;
        let notifier = ports::notifier(&node, ipc, WORKER_DONE)?;
        Ok(Self {
            notifier,
            _node: node,
        })
    }

    /// Wakes the I/O thread.
    pub fn wake(&self) {
        let _ = self.notifier.notify();
    }
}
