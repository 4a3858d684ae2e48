//! The typed config of the Kongsberg driver `swathclean-kongsberg`, read from one explicit
//! TOML file such as `deploy/config/kongsberg.toml`: where it listens for the `.kmall`
//! datagrams of a processing unit, how long it waits for the partitions of a ping, and the
//! pipeline it publishes into.
//!
//! Like `ServiceConfig`, every struct refuses unknown keys, `KongsbergConfig::validate` refuses
//! out-of-range values, and a parse error names the file, the line and the column.

use super::{ConfigLoadError, IpcConfig};
use serde::{Deserialize, Serialize};
use std::net::{IpAddr, Ipv4Addr};
use std::path::Path;

/// The whole `kongsberg.toml`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct KongsbergConfig {
    /// iceoryx2 settings shared with the service and the other processes.
    pub ipc: IpcConfig,
    /// `[udp]`: where the processing unit's datagrams arrive.
    pub udp: UdpConfig,
    /// `[assembly]`: the reassembly of partitioned `#MRZ` datagrams.
    pub assembly: AssemblyConfig,
    /// `[status]`: the periodic status line.
    pub status: DriverStatusConfig,
}

/// Where the driver listens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct UdpConfig {
    /// Address to listen on: a local unicast address (`0.0.0.0` for every interface), or a
    /// multicast group, which the driver joins. Default `0.0.0.0`.
    pub address: IpAddr,
    /// UDP port the processing unit sends to (as set in K-Controller), 1 to 65535. Default 6020.
    pub port: u16,
    /// With a multicast IPv4 group: the local interface address to join it on (`0.0.0.0`: the
    /// one the kernel chooses). Default `0.0.0.0`.
    pub interface: Ipv4Addr,
    /// Receive buffer asked of the kernel, bytes, 65536 to 268435456: a ping's partitions
    /// arrive in one burst, and the kernel's default (about 200 kB) holds only a few. Linux
    /// grants at most `net.core.rmem_max`; the driver logs what it got. Default 4194304.
    pub receive_buffer_bytes: usize,
}

impl Default for UdpConfig {
    fn default() -> Self {
        Self {
            address: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            port: 6020,
            interface: Ipv4Addr::UNSPECIFIED,
            receive_buffer_bytes: 4 << 20,
        }
    }
}

/// How partitioned `#MRZ` datagrams are put back together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct AssemblyConfig {
    /// A ping whose partitions have not all arrived this long after its first one is dropped
    /// and counted, milliseconds, 1 to 60000. Default 1000.
    pub partition_timeout_ms: u64,
    /// Partial pings held at once; the oldest is dropped (and counted) to make room, pings,
    /// 1 to 64. Default 8.
    pub max_pending: usize,
}

impl Default for AssemblyConfig {
    fn default() -> Self {
        Self {
            partition_timeout_ms: 1000,
            max_pending: 8,
        }
    }
}

/// The driver's periodic status line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct DriverStatusConfig {
    /// Log the counters every this long, milliseconds, 100 to 3600000. Default 10000.
    pub every_ms: u64,
}

impl Default for DriverStatusConfig {
    fn default() -> Self {
        Self { every_ms: 10_000 }
    }
}

impl KongsbergConfig {
    /// Reads and validates `path`; a relative `ipc.iceoryx2-config` names a file beside it.
    pub fn load(path: &Path) -> Result<Self, ConfigLoadError> {
        let mut config: Self = super::read_toml(path)?;
        super::resolve_beside(path, &mut config.ipc.iceoryx2_config);
        config.validate()?;
        Ok(config)
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigLoadError> {
        self.ipc.validate()?;
        let checks = [
            (
                "udp.port",
                u64::from(self.udp.port),
                self.udp.port != 0,
                "1 to 65535",
            ),
            (
                "udp.receive-buffer-bytes",
                self.udp.receive_buffer_bytes as u64,
                (1 << 16..=1 << 28).contains(&self.udp.receive_buffer_bytes),
                "65536 to 268435456",
            ),
            (
                "assembly.partition-timeout-ms",
                self.assembly.partition_timeout_ms,
                (1..=60_000).contains(&self.assembly.partition_timeout_ms),
                "1 to 60000",
            ),
            (
                "assembly.max-pending",
                self.assembly.max_pending as u64,
                (1..=64).contains(&self.assembly.max_pending),
                "1 to 64",
            ),
            (
                "status.every-ms",
                self.status.every_ms,
                (100..=3_600_000).contains(&self.status.every_ms),
                "100 to 3600000",
            ),
        ];
        for (key, value, ok, expected) in checks {
            if !ok {
                return Err(ConfigLoadError::OutOfRange {
                    key,
                    value: value.to_string(),
                    expected,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes `text` to a file of its own and loads it; the error, with its causes, as text.
    #[track_caller]
    fn check(name: &str, text: &str, expected: Result<(), &[&str]>) {
        let path = std::env::temp_dir().join(format!(
            "swathclean-kongsberg-config-{}-{name}.toml",
            std::process::id()
        ));
        std::fs::write(&path, text).expect("temp file");
        let result = KongsbergConfig::load(&path).map(|_| ()).map_err(|e| {
            let mut text = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(cause) = source {
                text.push_str(&format!(": {cause}"));
                source = cause.source();
            }
            text
        });
        let _ = std::fs::remove_file(&path);
        match (result, expected) {
            (Ok(()), Ok(())) => {}
            (Err(got), Err(wants)) => {
                for want in wants {
                    assert!(got.contains(want), "{got:?} lacks {want:?}");
                }
            }
            (got, want) => panic!("got {got:?}, want {want:?}"),
        }
    }

    #[test]
    fn an_empty_file_is_the_defaults() {
        let parsed: KongsbergConfig = toml::from_str("").expect("empty parses");
        assert_eq!(parsed, KongsbergConfig::default());
        check("empty", "", Ok(()));
        check(
            "multicast",
            "[udp]\naddress = \"239.1.2.3\"\nport = 7000\ninterface = \"127.0.0.1\"\n",
            Ok(()),
        );
    }

    #[test]
    fn errors_name_the_file_the_key_and_the_line() {
        check(
            "typo",
            "[udp]\nport = 7000\nadress = \"1.2.3.4\"\n",
            Err(&["typo.toml", "adress", "line 3"]),
        );
        check(
            "address",
            "\n[udp]\naddress = \"not an address\"\n",
            Err(&["address.toml", "line 3", "invalid IP address"]),
        );
        check(
            "type",
            "[assembly]\npartition-timeout-ms = \"soon\"\n",
            Err(&["type.toml", "line 2", "partition-timeout-ms"]),
        );
        check(
            "range",
            "[assembly]\npartition-timeout-ms = 0\n",
            Err(&["assembly.partition-timeout-ms = 0", "1 to 60000"]),
        );
        check("port", "[udp]\nport = 0\n", Err(&["udp.port = 0"]));
        check(
            "buffer",
            "[udp]\nreceive-buffer-bytes = 10\n",
            Err(&["udp.receive-buffer-bytes = 10"]),
        );
        check(
            "pending",
            "[assembly]\nmax-pending = 65\n",
            Err(&["assembly.max-pending"]),
        );
        check("prefix", "[ipc]\nprefix = \"a b\"\n", Err(&["ipc.prefix"]));
        let missing = KongsbergConfig::load(Path::new("/nonexistent/kongsberg.toml"));
        let text = missing.map(|_| ()).expect_err("no such file").to_string();
        assert!(text.contains("/nonexistent/kongsberg.toml"), "{text}");
    }
}
