//! The iceoryx2 service names, each written once so that publishers and subscribers cannot drift apart.
//!
//! Every pub/sub service is paired with an event service of the same name, used for wake-ups.

/// Raw pings from a sonar driver: one ping per sample, `[wire::Beam]` slice with a `wire::PingHeader`.
pub const FRAMES: &str = "sonar/frames";
/// Cleaned tiles: `[wire::Cell]` slice with a `wire::TileHeader`.
pub const TILES: &str = "sonar/tiles";
/// Per-sounding verdicts of each tile: `[wire::SoundingVerdict]` slice with a `wire::FlagsHeader`.
pub const FLAGS: &str = "sonar/flags";
/// Pings cleaned by the stream, one per sample as each arrives: `[wire::CleanSounding]` slice
/// with a `wire::CleanPingHeader`.
pub const CLEAN_PINGS: &str = "sonar/pings-clean";
/// Service health and counters: one `wire::ServiceStatus` per sample.
pub const STATUS: &str = "sonar/status";

/// The service name of `topic` under a namespace `prefix` (empty for none).
///
/// Tests and parallel deployments put their services under their own prefix so they never meet.
pub fn scoped(prefix: &str, topic: &str) -> String {
    if prefix.is_empty() {
        topic.to_string()
    } else {
        format!("{prefix}/{topic}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scoped_names() {
        assert_eq!(scoped("", FRAMES), "sonar/frames");
        assert_eq!(scoped("it42", TILES), "it42/sonar/tiles");
    }
}
