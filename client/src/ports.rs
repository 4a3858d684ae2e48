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
    /// A file of the prefix belongs to another user (`check_prefix_files`).
    #[error(
        "{path} belongs to {owner} and this process runs as {me}, but iceoryx2 cannot share a prefix between users: remove the prefix's files as {owner} (or as root) once none of its processes runs, or give this pipeline another ipc.prefix"
    )]
    ForeignFile {
        /// The file (or directory) of the prefix.
        path: String,
        /// Its owner, by name where `/etc/passwd` has one.
        owner: String,
        /// This process's user, the same way.
        me: String,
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
/// Refuses first a root path or a file of the prefix that another user owns (`check_root_path`,
/// `check_prefix_files`), then restricts the pipeline's shared-memory files to their owner
/// (`restrict_shm_files`).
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
    check_prefix_files(&ipc.file_prefix(), &root)?;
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
    let me = process_uid().map_err(|e| {
        refuse(format!(
            "cannot be checked: /proc/self cannot be read ({e})"
        ))
    })?;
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

/// This process's effective user id: the owner of `/proc/self`.
fn process_uid() -> std::io::Result<u32> {
    use std::os::unix::fs::MetadataExt as _;
    Ok(std::fs::metadata("/proc/self")?.uid())
}

/// `user NAME (UID)` where `/etc/passwd` names the user, else `user UID`.
fn user_name(uid: u32) -> String {
    let name = std::fs::read_to_string("/etc/passwd")
        .ok()
        .and_then(|passwd| {
            passwd.lines().find_map(|line| {
                let mut fields = line.split(':');
                let name = fields.next()?;
                (fields.nth(1)?.parse() == Ok(uid)).then(|| name.to_string())
            })
        });
    match name {
        Some(name) => format!("user {name} ({uid})"),
        None => format!("user {uid}"),
    }
}

/// The prefix's existing files, each with its owner's user id: `/dev/shm/<file_prefix>*` and
/// every entry named `<file_prefix>*` under the iceoryx2 root path (its `nodes/` and `services/`
/// directories included). Entries that vanish or cannot be read while this runs are left out.
pub fn prefix_files(file_prefix: &str, root: &std::path::Path) -> Vec<(std::path::PathBuf, u32)> {
    use std::os::unix::fs::MetadataExt as _;
    let mut out: Vec<_> = shm_prefix_entries(file_prefix)
        .map(|(path, metadata)| (path, metadata.uid()))
        .collect();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let Ok(metadata) = std::fs::symlink_metadata(entry.path()) else {
                continue;
            };
            if entry.file_name().to_string_lossy().starts_with(file_prefix) {
                out.push((entry.path(), metadata.uid()));
            } else if metadata.is_dir() {
                dirs.push(entry.path());
            }
        }
    }
    out
}

/// The first of `files` (path, owner) that user `me` does not own.
pub fn foreign_file(
    me: u32,
    files: &[(std::path::PathBuf, u32)],
) -> Option<&(std::path::PathBuf, u32)> {
    files.iter().find(|(_, owner)| *owner != me)
}

/// Refuses a prefix one of whose existing files (`prefix_files`) another user owns: a tool run
/// as another user on the same prefix left it, and iceoryx2 would stop at it with an error that
/// names neither the file nor its owner (`UnableToGenerateUniqueNodeId`, `InsufficientPermissions`).
pub fn check_prefix_files(file_prefix: &str, root: &std::path::Path) -> Result<(), PortOpenError> {
    // Without /proc/self the root path check has already refused.
    let Ok(me) = process_uid() else {
        return Ok(());
    };
    match foreign_file(me, &prefix_files(file_prefix, root)) {
        None => Ok(()),
        Some((path, owner)) => Err(PortOpenError::ForeignFile {
            path: path.display().to_string(),
            owner: user_name(*owner),
            me: user_name(me),
        }),
    }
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
    for (path, metadata) in shm_prefix_entries(file_prefix) {
        let mode = metadata.permissions().mode() & 0o777;
        if !metadata.is_file() || mode & 0o077 == 0 {
            continue;
        }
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

/// The entries `/dev/shm/<file_prefix>*` with their metadata (not following links).
fn shm_prefix_entries(
    file_prefix: &str,
) -> impl Iterator<Item = (std::path::PathBuf, std::fs::Metadata)> + '_ {
    std::fs::read_dir(SHM_DIR)
        .into_iter()
        .flatten()
        .flatten()
        .filter(move |entry| entry.file_name().to_string_lossy().starts_with(file_prefix))
        .filter_map(|entry| {
            let metadata = std::fs::symlink_metadata(entry.path()).ok()?;
            Some((entry.path(), metadata))
        })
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
    let mut reason = format!("{e:?}");
    if reason.contains("HangsInCreation") {
        reason = format!(
            "its record is under the iceoryx2 root path but its shared memory is not in this \
             process's /dev/shm ({reason}): when the pipeline's units run with the drop-in \
             private-ipc.conf, run this process as a unit with it too (deploy/README.md); \
             otherwise a process died while creating it, and restarting the pipeline cleans it up"
        );
    }
    PortOpenError::Service {
        service: service.to_string(),
        reason,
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

    #[test]
    fn a_file_of_the_prefix_another_user_owns_is_refused_naming_it_and_its_owner() {
        // The seam: which of a list of (path, owner) entries a user does not own.
        let files = [
            (std::path::PathBuf::from("/dev/shm/p_a"), 1000),
            (std::path::PathBuf::from("/run/x/nodes/p_b"), 0),
        ];
        assert_eq!(foreign_file(1000, &files), Some(&files[1]));
        assert_eq!(foreign_file(1000, &files[..1]), None);
        assert_eq!(user_name(4_000_000_000), "user 4000000000");

        // Real files, all ours: listed (with the prefix only) and taken.
        let id = std::process::id();
        let prefix = format!("ownercheck{id}_");
        let root = std::env::temp_dir().join(format!("swathclean-owner-{id}"));
        let node_dir = root.join("nodes").join("1234");
        std::fs::create_dir_all(&node_dir).unwrap();
        let in_root = node_dir.join(format!("{prefix}node.details"));
        let in_shm = std::path::Path::new(SHM_DIR).join(format!("{prefix}x.dynamic"));
        std::fs::write(&in_root, b"").unwrap();
        std::fs::write(&in_shm, b"").unwrap();
        std::fs::write(root.join("nodes").join("other_node.details"), b"").unwrap();
        let me = process_uid().unwrap();
        let mut listed = prefix_files(&prefix, &root);
        listed.sort();
        assert_eq!(listed, [(in_shm.clone(), me), (in_root.clone(), me)]);
        check_prefix_files(&prefix, &root).unwrap();

        // One given to another user (only root can): refused by the check and by `node`.
        if std::os::unix::fs::chown(&in_shm, Some(65534), None).is_ok() {
            let err = check_prefix_files(&prefix, &root).unwrap_err().to_string();
            assert!(
                err.starts_with(&format!("{} belongs to user ", in_shm.display())),
                "{err}"
            );
            assert!(
                err.contains("(65534) and this process runs as user "),
                "{err}"
            );
            assert!(
                err.contains("or give this pipeline another ipc.prefix"),
                "{err}"
            );
            let ipc = IpcConfig::with_prefix(prefix.trim_end_matches('_'));
            let err = node(&ipc, "ownercheck").err().map(|e| e.to_string());
            assert!(
                err.as_deref().is_some_and(|e| e.contains("(65534)")),
                "{err:?}"
            );
        }
        std::fs::remove_file(&in_shm).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
    }
}
