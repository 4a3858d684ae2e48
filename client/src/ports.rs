//! Opening the swathclean iceoryx2 services from a client process, with the QoS numbers of
//! `shared::config::qos`, so that any process may be the first to create a service and every
//! other one can still open it.
//!
//! This is the one place the services are opened: the service crate (`service::ipc`, the
//! recorder) opens them through these functions too, so the QoS cannot drift between processes.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use shared::config::{IpcConfig, qos};
use shared::wire::{
    Beam, Cell, CleanPingHeader, CleanSounding, FlagsHeader, PingHeader, ServiceStatus,
    SoundingVerdict, TileHeader,
};

/// Why an iceoryx2 resource could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PortOpenError {
    /// The pipeline config is invalid.
    #[error(transparent)]
    Config(#[from] shared::config::ConfigLoadError),
    /// The node could not be created.
    #[error("creating the iceoryx2 node: {}", node_failure(*.0))]
    Node(iceoryx2::node::NodeCreationFailure),
    /// The SIGTERM / SIGINT handlers could not be installed.
    #[error("{0}")]
    Signals(String),
    /// A service could not be opened or created.
    #[error("opening service {service}: {reason}")]
    Service {
        /// The service name.
        service: String,
        /// iceoryx2's error, formatted.
        reason: String,
    },
    /// The iceoryx2 root path is not the service user's own (`check_root_path`).
    #[error(
        "the iceoryx2 root path {path} {reason}: another local user could remove the pipeline's node and service files; use a directory of the service user's own with mode 0700 or 0755, such as the unit's /run/swathclean (global.root-path in the iceoryx2 config)"
    )]
    RootPath {
        /// The root path.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("creating a {port} on {service}: {reason}")]
    Port {
        /// Which kind of port.
        port: &'static str,
        /// The service name.
        service: String,
        /// iceoryx2's error, formatted.
        reason: String,
    },
}

/// What a node creation failure means to the user, and what to do.
fn node_failure(e: iceoryx2::node::NodeCreationFailure) -> &'static str {
    use iceoryx2::node::NodeCreationFailure as F;
    match e {
        F::UnableToGenerateUniqueNodeId => {
            "iceoryx2's node counter of this prefix cannot be used (UnableToGenerateUniqueNodeId): \
             another user probably owns the prefix's shared memory; run every process of the \
             pipeline as the one service user, or remove that user's /dev/shm/<prefix>_* files"
        }
        F::InsufficientPermissions => {
            "permission denied on iceoryx2's files (InsufficientPermissions): run as the user \
             that owns the prefix's /dev/shm/<prefix>_* files and the iceoryx2 root path"
        }
        F::SystemCorrupted => {
            "a file iceoryx2 needs was removed by another process (SystemCorrupted): stop every \
             process of the prefix and start again"
        }
        F::InternalError => {
            "iceoryx2 failed inside (InternalError): check that /dev/shm and the iceoryx2 root \
             path exist and are writable"
        }
    }
}

/// The frames service (pings from the driver).
pub type Frames = PortFactory<ipc::Service, [Beam], PingHeader>;
/// The tiles service (cleaned cells).
pub type Tiles = PortFactory<ipc::Service, [Cell], TileHeader>;
/// The flags service (verdicts per sounding).
pub type Flags = PortFactory<ipc::Service, [SoundingVerdict], FlagsHeader>;
/// The status service (counters and health).
pub type Status = PortFactory<ipc::Service, ServiceStatus, ()>;
/// The `sonar/pings-clean` service.
pub type CleanPings = PortFactory<ipc::Service, [CleanSounding], CleanPingHeader>;

/// A node with the pipeline's iceoryx2 config (never read from the working directory).
///
/// Then restricts the pipeline's shared-memory files to their owner (`restrict_shm_files`).
/// iceoryx2's own signal handling is disabled; SIGTERM and SIGINT are latched by
/// `crate::process::watch_termination`, installed here (see `crate::process`).
pub fn node(ipc: &IpcConfig, name: &str) -> Result<Node<ipc::Service>, PortOpenError> {
    let config = ipc.iceoryx2_config()?;
    crate::process::watch_termination().map_err(PortOpenError::Signals)?;
    let mut builder = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled);
    if let Ok(node_name) = NodeName::new(name) {
        builder = builder.name(&node_name);
    }
    let root = std::path::PathBuf::from(config.global.root_path().to_string());
    if root.exists() {
        check_root_path(&root)?;
    }
    let node = builder
        .create::<ipc::Service>()
        .map_err(PortOpenError::Node)?;
    // iceoryx2 created it if it was not there: the same checks.
    check_root_path(&root)?;
    restrict_shm_files(&ipc.file_prefix());
    Ok(node)
}

/// Refuses an iceoryx2 root path (`global.root-path`, where the node and service files live)
/// that another local user could change: one not owned by this process's user, or group- or
/// world-writable (as `/tmp` itself, or a directory another user created first). Whoever can
/// write it can delete the service records and cut the drivers off without any error. A path
/// that is not there is refused too (checked after iceoryx2 has created it).
pub fn check_root_path(root: &std::path::Path) -> Result<(), PortOpenError> {
    use std::os::unix::fs::MetadataExt as _;
    let refuse = |reason: String| PortOpenError::RootPath {
        path: root.display().to_string(),
        reason,
    };
    let m = std::fs::metadata(root).map_err(|e| refuse(format!("cannot be read ({e})")))?;
    if !m.is_dir() {
        return Err(refuse("is not a directory".to_string()));
    }
    // The owner of /proc/self is this process's effective user.
    let me = std::fs::metadata("/proc/self")
        .map_err(|e| {
            refuse(format!(
                "cannot be checked: /proc/self cannot be read ({e})"
            ))
        })?
        .uid();
    if m.uid() != me {
        return Err(refuse(format!(
            "is owned by user {}, not by this process's user {me}",
            m.uid()
        )));
    }
    let mode = m.mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Err(refuse(format!(
            "is writable by {} (mode {mode:o})",
            if mode & 0o002 != 0 {
                "every user"
            } else {
                "its group"
            }
        )));
    }
    Ok(())
}

/// A waitset with iceoryx2's signal handling disabled: a signal ends its wait with
/// `WaitSetRunResult::Interrupt`, whatever the signal was, and the caller asks
/// `crate::process::termination_requested` whether to stop or to wait again.
pub fn waitset() -> Result<WaitSet<ipc::Service>, iceoryx2::waitset::WaitSetCreateError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
}

/// Where POSIX shared memory lives on Linux (`shm_open` names are files here).
const SHM_DIR: &str = "/dev/shm";

/// Removes group and other permissions from `/dev/shm/<file_prefix>*` files that have them.
///
/// iceoryx2 0.10 creates every segment `0600` except its node-counter segment
/// (`<prefix>_node.<version>.global_mgmt`), which `GlobalManagementSegment::open_or_create`
/// creates with `enable_global_access(true)`: the storage `fchmod`s it to `0666` after creating
/// it, so no umask applies, and no config key or builder option turns this off. Every swathclean
/// process runs as the one service user, so owner access is all any of them needs; this runs
/// after each node creation, which is when the segment is created. Until the first process has
/// run it, the segment is `0666` for a moment; it holds only iceoryx2's node counter. A file of
/// another owner cannot be changed and is reported.
pub fn restrict_shm_files(file_prefix: &str) {
    use std::os::unix::fs::PermissionsExt as _;
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
        return;
    };
    for entry in entries.flatten() {
        if !entry.file_name().to_string_lossy().starts_with(file_prefix) {
            continue;
        }
        let Ok(metadata) = entry.metadata() else {
            continue;
        };
        let mode = metadata.permissions().mode() & 0o777;
        if !metadata.is_file() || mode & 0o077 == 0 {
            continue;
        }
        let path = entry.path();
        match std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode & 0o700)) {
            Ok(()) => {
                tracing::debug!(path = %path.display(), from = format!("{mode:o}"), "shared memory restricted to its owner")
            }
            Err(e) => {
                tracing::warn!(path = %path.display(), mode = format!("{mode:o}"), error = %e, "shared memory open to other users, cannot restrict it")
            }
        }
    }
}

fn service_name(ipc: &IpcConfig, topic: &str) -> Result<(String, ServiceName), PortOpenError> {
    let name = ipc.service_name(topic);
    let service = ServiceName::new(&name).map_err(|e| PortOpenError::Service {
        service: name.clone(),
        reason: format!("{e:?}"),
    })?;
    Ok((name, service))
}

fn open_failed(service: &str, e: impl core::fmt::Debug) -> PortOpenError {
    PortOpenError::Service {
        service: service.to_string(),
        reason: format!("{e:?}"),
    }
}

/// The error for a port that could not be created on `service`.
pub fn port_failed(port: &'static str, service: &str, e: impl core::fmt::Debug) -> PortOpenError {
    let mut reason = format!("{e:?}");
    if reason.contains("ExceedsMaxSupportedPublishers") {
        reason = format!(
            "another process already publishes on it ({reason}), most likely a second \
             `swathclean serve` on the same prefix: stop that one or give this one another \
             ipc.prefix"
        );
    }
    PortOpenError::Port {
        port,
        service: service.to_string(),
        reason,
    }
}

/// Opens (or creates) the frames service.
pub fn frames(node: &Node<ipc::Service>, ipc: &IpcConfig) -> Result<Frames, PortOpenError> {
    let (name, service) = service_name(ipc, shared::topics::FRAMES)?;
    node.service_builder(&service)
        .publish_subscribe::<[Beam]>()
        .user_header::<PingHeader>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(qos::FRAMES_BUFFER)
        .max_subscribers(qos::FRAMES_MAX_SUBSCRIBERS)
        .max_publishers(qos::FRAMES_MAX_PUBLISHERS)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| open_failed(&name, e))
}

/// Opens (or creates) the tiles service.
pub fn tiles(node: &Node<ipc::Service>, ipc: &IpcConfig) -> Result<Tiles, PortOpenError> {
    let (name, service) = service_name(ipc, shared::topics::TILES)?;
    node.service_builder(&service)
        .publish_subscribe::<[Cell]>()
        .user_header::<TileHeader>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(qos::TILES_BUFFER)
        .max_subscribers(qos::TILES_MAX_SUBSCRIBERS)
        .max_publishers(1)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| open_failed(&name, e))
}

/// Opens (or creates) the flags service.
pub fn flags(node: &Node<ipc::Service>, ipc: &IpcConfig) -> Result<Flags, PortOpenError> {
    let (name, service) = service_name(ipc, shared::topics::FLAGS)?;
    node.service_builder(&service)
        .publish_subscribe::<[SoundingVerdict]>()
        .user_header::<FlagsHeader>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(qos::TILES_BUFFER)
        .max_subscribers(qos::TILES_MAX_SUBSCRIBERS)
        .max_publishers(1)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| open_failed(&name, e))
}

/// Opens or creates `<prefix>/sonar/pings-clean`: one cleaned ping per sample, with
/// `qos::CLEAN_PINGS_BUFFER` samples per subscriber and the tiles' subscriber count.
pub fn clean_pings(
    node: &Node<ipc::Service>,
    ipc: &IpcConfig,
) -> Result<CleanPings, PortOpenError> {
    let (name, service) = service_name(ipc, shared::topics::CLEAN_PINGS)?;
    node.service_builder(&service)
        .publish_subscribe::<[CleanSounding]>()
        .user_header::<CleanPingHeader>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(qos::CLEAN_PINGS_BUFFER)
        .max_subscribers(qos::TILES_MAX_SUBSCRIBERS)
        .max_publishers(1)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| open_failed(&name, e))
}

/// Opens (or creates) the status service.
pub fn status(node: &Node<ipc::Service>, ipc: &IpcConfig) -> Result<Status, PortOpenError> {
    let (name, service) = service_name(ipc, shared::topics::STATUS)?;
    node.service_builder(&service)
        .publish_subscribe::<ServiceStatus>()
        .enable_safe_overflow(true)
        .history_size(qos::STATUS_HISTORY)
        .subscriber_max_buffer_size(qos::STATUS_BUFFER)
        .max_subscribers(qos::TILES_MAX_SUBSCRIBERS)
        .max_publishers(1)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| open_failed(&name, e))
}

/// The event service paired with `topic` (same name).
pub fn event(
    node: &Node<ipc::Service>,
    ipc: &IpcConfig,
    topic: &str,
) -> Result<(String, EventFactory<ipc::Service>), PortOpenError> {
    let (name, service) = service_name(ipc, topic)?;
    let factory = node
        .service_builder(&service)
        .event()
        .max_listeners(qos::EVENT_MAX_PORTS)
        .max_notifiers(qos::EVENT_MAX_PORTS)
        .max_nodes(qos::MAX_NODES)
        .notifier_dead_event(EventId::new(qos::EVENT_NOTIFIER_DEAD))
        .open_or_create()
        .map_err(|e| open_failed(&name, e))?;
    Ok((name, factory))
}

/// A notifier on the event service paired with `topic`.
pub fn notifier(
    node: &Node<ipc::Service>,
    ipc: &IpcConfig,
    topic: &str,
) -> Result<Notifier<ipc::Service>, PortOpenError> {
    let (name, factory) = event(node, ipc, topic)?;
    factory
        .notifier_builder()
        .default_event_id(EventId::new(qos::EVENT_SAMPLE))
        .create()
        .map_err(|e| port_failed("notifier", &name, e))
}

/// A listener on the event service paired with `topic`.
pub fn listener(
    node: &Node<ipc::Service>,
    ipc: &IpcConfig,
    topic: &str,
) -> Result<Listener<ipc::Service>, PortOpenError> {
    let (name, factory) = event(node, ipc, topic)?;
    factory
        .listener_builder()
        .create()
        .map_err(|e| port_failed("listener", &name, e))
}

/// Removes what iceoryx2 may leave of `prefix` after every process of it has exited:
/// `/dev/shm/<prefix>_*` and the node and service files under the default root path.
/// For supervisors (the demo, the tests, the benchmarks), never for a live pipeline.
pub fn remove_iceoryx2_files(prefix: &str) {
    let file_prefix = format!("{prefix}_");
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2/nodes",
    ] {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            if entry
                .file_name()
                .to_string_lossy()
                .starts_with(&file_prefix)
            {
                let path = entry.path();
                let _ = if path.is_dir() {
                    std::fs::remove_dir_all(&path)
                } else {
                    std::fs::remove_file(&path)
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    #[test]
    fn a_root_path_another_user_can_write_or_owns_is_refused() {
        let dir = std::env::temp_dir().join(format!("swathclean-root-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let set = |mode: u32| {
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode)).unwrap()
        };
        set(0o700);
        check_root_path(&dir).unwrap();
        set(0o755);
        check_root_path(&dir).unwrap();
        for (mode, by) in [
            (0o777, "every user"),
            (0o1777, "every user"),
            (0o770, "its group"),
        ] {
            set(mode);
            let err = check_root_path(&dir).unwrap_err().to_string();
            assert!(err.contains(&format!("is writable by {by}")), "{err}");
            assert!(err.contains("/run/swathclean"), "{err}");
        }
        set(0o700);
        // Owned by another user (only root can give a directory away).
        if std::os::unix::fs::chown(&dir, Some(65534), None).is_ok() {
            let err = check_root_path(&dir).unwrap_err().to_string();
            assert!(err.contains("is owned by user 65534"), "{err}");
        }
        let err = check_root_path(&dir.join("absent"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("cannot be read"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
        // A node whose iceoryx2 config names a world-writable root path is not created.
        let root =
            std::env::temp_dir().join(format!("swathclean-root-node-{}", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let ice = root.with_extension("toml");
        std::fs::write(
            &ice,
            format!("[global]\nroot-path = \"{}/\"\n", root.display()),
        )
        .unwrap();
        let ipc = IpcConfig {
            prefix: format!("rootcheck{}", std::process::id()),
            iceoryx2_config: ice.clone(),
        };
        let err = node(&ipc, "rootcheck").err().map(|e| e.to_string());
        assert!(
            err.as_deref()
                .is_some_and(|e| e.contains("writable by every user")),
            "{err:?}"
        );
        std::fs::remove_dir_all(&root).unwrap();
        std::fs::remove_file(&ice).unwrap();
        remove_iceoryx2_files(&ipc.prefix);
    }
}
