//! The iceoryx2 payloads: fixed-size user headers plus slices of fixed-size elements.
//!
//! Every type is `#[repr(C)]`, `ZeroCopySend`, carries an explicit type name, and pins its size
//! and alignment with a `const` assert so that a layout change cannot slip through unnoticed.
//! World positions are an `f64` origin in the header plus `f32` offsets per element: UTM northings
//! are about 4e6 m, where an `f32` resolves only 0.25 m, while an offset within a swath of a few
//! hundred metres resolves to about 3e-5 m.
//! No field is trusted by a receiver before validation (`service::validate`).

use iceoryx2::prelude::ZeroCopySend;

/// The layout version of every payload in this module; bump it on any change.
pub const LAYOUT_VERSION: u32 = 4;

/// The most beams one ping may carry: the frame publisher's slice capacity.
pub const MAX_BEAMS: usize = 4096;

/// The header of one ping (the user header of a `sonar/frames` sample).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("SwathcleanPingHeader")]
#[repr(C)]
pub struct PingHeader {
    /// `LAYOUT_VERSION` of the sender.
    pub layout_version: u32,
    /// Number of beams in the slice; must equal the slice length.
    pub n_beams: u32,
    /// Random id of the driver's boot session: a restarted driver restarts `seq` at 0 under a new id.
    pub session_id: u64,
    /// Ping sequence number within the session, from 0, increasing by 1.
    pub seq: u64,
    /// Ping time, nanoseconds since the Unix epoch.
    pub time_ns: u64,
    /// Vehicle position at the ping, easting in metres (world frame).
    pub origin_x_m: f64,
    /// Vehicle position at the ping, northing in metres (world frame).
    pub origin_y_m: f64,
    /// Vehicle position at the ping, elevation in metres, positive up.
    pub origin_z_m: f64,
    /// Vehicle heading, radians clockwise from north.
    pub heading_rad: f64,
}

impl PingHeader {
    /// A header of this layout with the given identity, time and origin, heading zero
    /// (`n_beams` is set by the publisher from the slice).
    pub fn new(session_id: u64, seq: u64, time_ns: u64, origin: [f64; 3]) -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            n_beams: 0,
            session_id,
            seq,
            time_ns,
            origin_x_m: origin[0],
            origin_y_m: origin[1],
            origin_z_m: origin[2],
            heading_rad: 0.0,
        }
    }
}

const _: () = assert!(core::mem::size_of::<PingHeader>() == 64);
const _: () = assert!(core::mem::align_of::<PingHeader>() == 8);

/// One sounding of a ping (an element of the `sonar/frames` slice).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("SwathcleanBeam")]
#[repr(C)]
pub struct Beam {
    /// Beam number within the ping (the across-track index for a multibeam).
    pub beam: u32,
    /// Signed across-track distance from the vehicle track, metres, starboard positive.
    pub across_m: f32,
    /// Easting offset from the ping origin, metres.
    pub dx_m: f32,
    /// Northing offset from the ping origin, metres.
    pub dy_m: f32,
    /// Elevation offset from the ping origin, metres, positive up.
    pub dz_m: f32,
    /// Backscatter intensity, sensor units.
    pub intensity: f32,
    /// Detection quality, 0 (worst) to 255 (best).
    pub quality: u8,
    /// Zero padding to pin the layout.
    pub reserved: [u8; 3],
}

impl Beam {
    /// A beam at offsets `(dx, dy, dz)` from its ping origin, metres, with full quality.
    pub fn new(beam: u32, across_m: f32, offset: [f32; 3]) -> Self {
        Self {
            beam,
            across_m,
            dx_m: offset[0],
            dy_m: offset[1],
            dz_m: offset[2],
            intensity: 0.0,
            quality: 255,
            reserved: [0; 3],
        }
    }
}

const _: () = assert!(core::mem::size_of::<Beam>() == 28);
const _: () = assert!(core::mem::align_of::<Beam>() == 4);

/// Why a block stopped iterating (`TileHeader::stop_reason`).
pub mod stop_reason {
    /// The change of the fit fell below the tolerance (`CleanParams::tol_sigmas`).
    pub const CONVERGED: u32 = 0;
    /// The iteration cap was reached first.
    pub const ITERATION_CAP: u32 = 1;
    /// The compute deadline was reached first.
    pub const DEADLINE: u32 = 2;
    /// There was nothing to fit (no valid sounding in the block).
    pub const NO_DATA: u32 = 3;
}

/// The header of one cleaned tile (the user header of a `sonar/tiles` sample).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("SwathcleanTileHeader")]
#[repr(C)]
pub struct TileHeader {
    /// `LAYOUT_VERSION` of the sender.
    pub layout_version: u32,
    /// Rows of the grid: pings in this tile.
    pub n_pings: u32,
    /// Columns of the grid: across-track bins.
    pub n_bins: u32,
    /// Final CP rank of the block's fit.
    pub rank: u32,
    /// Tile sequence number, from 0 per service run, increasing by 1.
    pub tile_seq: u64,
    /// Driver session of the pings in this tile.
    pub session_id: u64,
    /// Sequence number of the tile's first ping.
    pub first_ping_seq: u64,
    /// Sequence number of the tile's last ping.
    pub last_ping_seq: u64,
    /// Time of the tile's first ping, ns since the Unix epoch.
    pub first_ping_time_ns: u64,
    /// Time of the tile's last ping, ns since the Unix epoch.
    pub last_ping_time_ns: u64,
    /// Time the service published the tile, ns since the Unix epoch.
    pub published_time_ns: u64,
    /// Tile origin, easting in metres.
    pub origin_x_m: f64,
    /// Tile origin, northing in metres.
    pub origin_y_m: f64,
    /// Tile origin, elevation in metres, positive up.
    pub origin_z_m: f64,
    /// Wall time spent cleaning the block, microseconds.
    pub compute_us: u64,
    /// VB iterations run.
    pub iterations: u32,
    /// One of `stop_reason`.
    pub stop_reason: u32,
    /// Estimated noise standard deviation per coordinate (x, y, z), metres.
    pub noise_sigma_m: [f32; 3],
    /// Cells per `CellClass` code (kept, completed, replaced, empty).
    pub cells_per_class: [u32; 4],
    /// Soundings per `Flag` code (accepted, noise above, noise below, outlier, invalid,
    /// feature).
    pub soundings_per_flag: [u32; 6],
    /// Zero (explicit padding to the 8-byte alignment).
    pub reserved: u32,
}

const _: () = assert!(core::mem::size_of::<TileHeader>() == 168);
const _: () = assert!(core::mem::align_of::<TileHeader>() == 8);

/// One cleaned grid cell (an element of the `sonar/tiles` slice), row-major by (ping, bin).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("SwathcleanCell")]
#[repr(C)]
pub struct Cell {
    /// Cleaned easting offset from the tile origin, metres.
    pub dx_m: f32,
    /// Cleaned northing offset from the tile origin, metres.
    pub dy_m: f32,
    /// Cleaned elevation offset from the tile origin, metres, positive up.
    pub dz_m: f32,
    /// Posterior predictive standard deviation of z, metres.
    pub sigma_z_m: f32,
    /// `CellClass` code.
    pub class: u8,
    /// Zero padding to pin the layout.
    pub reserved: u8,
    /// Soundings that fell into this cell (saturating).
    pub n_soundings: u16,
}

const _: () = assert!(core::mem::size_of::<Cell>() == 20);
const _: () = assert!(core::mem::align_of::<Cell>() == 4);

/// The header of one tile's verdicts (the user header of a `sonar/flags` sample).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("SwathcleanFlagsHeader")]
#[repr(C)]
pub struct FlagsHeader {
    /// `LAYOUT_VERSION` of the sender.
    pub layout_version: u32,
    /// Number of verdicts in the slice.
    pub n_soundings: u32,
    /// The tile these verdicts belong to.
    pub tile_seq: u64,
    /// Driver session of the pings.
    pub session_id: u64,
    /// Sequence number of the tile's first ping.
    pub first_ping_seq: u64,
}

const _: () = assert!(core::mem::size_of::<FlagsHeader>() == 32);
const _: () = assert!(core::mem::align_of::<FlagsHeader>() == 8);

/// The verdict on one sounding (an element of the `sonar/flags` slice).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("SwathcleanSoundingVerdict")]
#[repr(C)]
pub struct SoundingVerdict {
    /// Ping sequence number of the sounding.
    pub ping_seq: u64,
    /// Beam number of the sounding.
    pub beam: u32,
    /// Signed vertical residual to the cleaned surface, metres (positive: above it).
    pub residual_m: f32,
    /// The residual in posterior predictive standard deviations.
    pub residual_sigma: f32,
    /// `Flag` code.
    pub flag: u8,
    /// `Flag::mb_flag` of the flag, for MB-System users.
    pub mb_flag: u8,
    /// Zero padding to pin the layout.
    pub reserved: [u8; 2],
}

const _: () = assert!(core::mem::size_of::<SoundingVerdict>() == 24);
const _: () = assert!(core::mem::align_of::<SoundingVerdict>() == 8);

/// The header of one ping cleaned by the stream (the user header of a `sonar/pings-clean`
/// sample), published as soon as the ping's streaming solve returns.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("SwathcleanCleanPingHeader")]
#[repr(C)]
pub struct CleanPingHeader {
    /// `LAYOUT_VERSION` of the sender.
    pub layout_version: u32,
    /// Number of soundings in the slice (the ping's beams, in their order).
    pub n_soundings: u32,
    /// Driver session of the ping.
    pub session_id: u64,
    /// The ping's sequence number.
    pub ping_seq: u64,
    /// The ping's time, ns since the Unix epoch.
    pub ping_time_ns: u64,
    /// Time the service received the ping, ns since the Unix epoch.
    pub received_time_ns: u64,
    /// Time the service published the cleaned ping, ns since the Unix epoch.
    pub published_time_ns: u64,
    /// Origin of the offsets, easting in metres (the ping's origin).
    pub origin_x_m: f64,
    /// Origin, northing in metres.
    pub origin_y_m: f64,
    /// Origin, elevation in metres, positive up.
    pub origin_z_m: f64,
    /// Wall time of the streaming solve, microseconds (for a ping of the bootstrap block, the
    /// whole block's solve).
    pub solve_us: u32,
    /// 1 if the ping was cleaned before any block had converged (the bootstrap block or its
    /// posterior), else 0.
    pub bootstrap: u32,
    /// Soundings per `Flag` code (accepted, noise above, noise below, outlier, invalid,
    /// feature).
    pub soundings_per_flag: [u32; 6],
    /// CP rank of the streaming state (0 for a ping of the bootstrap block itself).
    pub rank: u32,
    /// Zero (explicit padding to the 8-byte alignment).
    pub reserved: u32,
}

const _: () = assert!(core::mem::size_of::<CleanPingHeader>() == 112);
const _: () = assert!(core::mem::align_of::<CleanPingHeader>() == 8);

/// One sounding of a cleaned ping (an element of the `sonar/pings-clean` slice).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("SwathcleanCleanSounding")]
#[repr(C)]
pub struct CleanSounding {
    /// The sounding's easting offset from the header's origin, metres.
    pub dx_m: f32,
    /// Its northing offset, metres.
    pub dy_m: f32,
    /// Its elevation offset, metres, positive up.
    pub dz_m: f32,
    /// The cleaned surface's elevation offset at its cell, metres (its own if invalid).
    pub dz_clean_m: f32,
    /// Posterior predictive standard deviation of z there, metres (0 if invalid).
    pub sigma_z_m: f32,
    /// Beam number of the sounding.
    pub beam: u32,
    /// `Flag` code.
    pub flag: u8,
    /// Zero padding to pin the layout.
    pub reserved: [u8; 3],
}

const _: () = assert!(core::mem::size_of::<CleanSounding>() == 28);
const _: () = assert!(core::mem::align_of::<CleanSounding>() == 4);

/// Service health and counters (one `sonar/status` sample, published periodically and at exit).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("SwathcleanServiceStatus")]
#[repr(C)]
pub struct ServiceStatus {
    /// `LAYOUT_VERSION` of the sender.
    pub layout_version: u32,
    /// 0 running, 1 degraded (overload: deadline hit or blocks dropped recently), 2 stopping.
    pub state: u32,
    /// Time of this status, ns since the Unix epoch.
    pub time_ns: u64,
    /// Pings received from the frames topic.
    pub pings_received: u64,
    /// Pings published in a tile.
    pub pings_in_tiles: u64,
    /// Frames rejected: malformed (layout version, beam count, header/slice mismatch).
    pub rejected_malformed: u64,
    /// Frames rejected: duplicate or out-of-order sequence number.
    pub rejected_out_of_order: u64,
    /// Pings dropped with whole blocks under overload.
    pub dropped_overload: u64,
    /// Pings missing according to sequence gaps (lost before they reached the service).
    pub sequence_gaps: u64,
    /// Timestamps that ran backwards (counted, the ping is still cleaned).
    pub time_reversals: u64,
    /// Driver sessions seen.
    pub sessions: u64,
    /// Beams given an `invalid` verdict by validation.
    pub beams_invalid: u64,
    /// Tiles published.
    pub tiles_published: u64,
    /// Blocks that stopped at the deadline.
    pub blocks_deadline: u64,
    /// Blocks dropped under overload.
    pub blocks_dropped: u64,
    /// Total block compute time, microseconds.
    pub compute_us_total: u64,
    /// Times the sonar fell silent past the deadline.
    pub sonar_silences: u64,
    /// Pings of the driver session a previous service was following that no service published:
    /// the gap between the last ping the state file says was published and the first one this
    /// service received (pending in the dead service's partial block, or sent while no service
    /// ran).
    pub pings_lost_restart: u64,
    /// A number drawn when this service started: a change tells a subscriber the service
    /// restarted.
    pub run_id: u64,
    /// Pings published on `sonar/pings-clean` (by the stream or the bootstrap block).
    pub pings_streamed: u64,
    /// Of those, pings cleaned before any block had converged (bootstrap).
    pub pings_bootstrap: u64,
    /// Soundings of published tiles whose block verdict differs from the stream's.
    pub stream_verdict_disagreements: u64,
    /// Soundings of published tiles that the stream had judged too: the denominator of the
    /// disagreements (agreement = 1 - disagreements / compared).
    pub stream_verdicts_compared: u64,
    /// Pings not streamed because the stream's queue was full (their tiles still carry them),
    /// or whose cleaned ping could not be published.
    pub stream_pings_dropped: u64,
}

impl ServiceStatus {
    /// Pings that have reached an end: in a tile, rejected (malformed or out of order) or
    /// dropped under overload. `pings_received - pings_accounted()` are still pending.
    pub fn pings_accounted(&self) -> u64 {
        self.pings_in_tiles
            + self.rejected_malformed
            + self.rejected_out_of_order
            + self.dropped_overload
    }

    /// The fraction of compared soundings whose stream verdict was the block's (`None` before
    /// any tile was compared).
    pub fn stream_agreement(&self) -> Option<f64> {
        (self.stream_verdicts_compared > 0).then(|| {
            1.0 - self.stream_verdict_disagreements as f64 / self.stream_verdicts_compared as f64
        })
    }
}

const _: () = assert!(core::mem::size_of::<ServiceStatus>() == 184);
const _: () = assert!(core::mem::align_of::<ServiceStatus>() == 8);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_are_plain_old_data() {
        // A copy must equal the original bit for bit: no pointers, no drop glue.
        let h = PingHeader {
            layout_version: LAYOUT_VERSION,
            n_beams: 3,
            session_id: 7,
            seq: 9,
            time_ns: 11,
            origin_x_m: 4.0e6,
            origin_y_m: 5.0e5,
            origin_z_m: -1.0,
            heading_rad: 0.5,
        };
        let copy = h;
        assert_eq!(copy, h);
        assert!(!core::mem::needs_drop::<TileHeader>());
        assert!(!core::mem::needs_drop::<Cell>());
        assert!(!core::mem::needs_drop::<CleanPingHeader>());
        assert!(!core::mem::needs_drop::<CleanSounding>());
        assert!(!core::mem::needs_drop::<ServiceStatus>());
    }

    #[test]
    fn stream_agreement_is_one_less_the_disagreeing_fraction() {
        let mut s = ServiceStatus::default();
        assert_eq!(s.stream_agreement(), None);
        s.stream_verdicts_compared = 200;
        s.stream_verdict_disagreements = 3;
        assert_eq!(s.stream_agreement(), Some(0.985));
    }
}
