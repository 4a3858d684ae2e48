//! The common output of the sonar readers: pings and beams in the vessel frame, the counts of
//! what a reader read and skipped, and the local georeferencing that turns a beam into metres
//! east and north.
//!
//! Every reader (`.all`, `.kmall`, GSF) yields the same `RawPing` / `RawBeam` and keeps one
//! `ReadStats`, so the cleaner consumes any format through one shape.

/// Earth radius of the local equirectangular frame of [`georef`], metres (the WGS84
/// semi-major axis).
///
/// Chosen by matching the reference converter's CSVs: with this radius the EM122 file (ship
/// moving about 50 m north) agrees to 0.5 mm, while the mean radius 6 371 000 m leaves 3 cm.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// One ping as read from a sonar file, in the vessel frame, before local georeferencing.
#[derive(Debug, Clone, PartialEq)]
pub struct RawPing {
    /// The sonar's own ping counter (GSF, whose ping header has none: the ordinal of the ping
    /// record in the file, from 0).
    pub ping_counter: u32,
    /// Ping time, nanoseconds since the Unix epoch.
    pub time_ns: u64,
    /// Latitude of the reference point at ping time, degrees (NaN if unknown).
    pub lat_deg: f64,
    /// Longitude of the reference point at ping time, degrees east (NaN if unknown).
    pub lon_deg: f64,
    /// Heading at ping time, degrees clockwise from north.
    pub heading_deg: f64,
    /// The soundings, in beam order.
    pub beams: Vec<RawBeam>,
}

/// One sounding of a ping, relative to the vessel reference point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawBeam {
    /// Beam index within the ping, from 0.
    pub beam: u32,
    /// Forward distance from the reference point, metres (vessel frame).
    pub along_m: f32,
    /// Starboard distance from the reference point, metres.
    pub across_m: f32,
    /// Depth below the water line at ping time, metres, positive down.
    pub depth_m: f32,
    /// Backscatter / reflectivity, dB (NaN if the file has none).
    pub reflectivity_db: f32,
    /// False when the sonar or the file itself marked the detection invalid, rejected or
    /// ignored.
    pub valid: bool,
    /// The raw per-beam flag bits of the format.
    ///
    /// * `.all` XYZ88: low byte = detection information (bit 7 set = invalid detection), high
    ///   byte = real-time cleaning information.
    /// * `.all` 'D' depth datagram: 0 (that datagram has no flag bits and lists valid beams
    ///   only).
    /// * `.kmall` MRZ: bits 0-3 = detection type (0 normal, 1 extra, 2 rejected), bits 4-7 =
    ///   detection method (0 none, 1 amplitude, 2 phase), bits 8-15 = real-time cleaning info
    ///   (saturated at 255).
    /// * GSF: the beam flag byte (MB-System's meanings: 0x01 ignore, 0x04 manual, 0x08
    ///   filter), 0 if the ping has no beam flag array.
    pub raw_flags: u16,
}

/// What a reader read and skipped, so nothing is lost silently. Each reader fills the fields
/// that apply to its format and leaves the others 0.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadStats {
    /// Well-framed datagrams (Kongsberg) or records (GSF) read, of every type.
    pub records: u64,
    /// Pings returned.
    pub pings: u64,
    /// Soundings returned, summed over the pings.
    pub soundings: u64,
    /// Well-framed datagrams or records of types the reader does not decode.
    pub skipped_unknown: u64,
    /// Datagrams or records lost to damage: each stretch of bad framing counts one, as does
    /// every checksum failure, malformed body or truncated tail.
    pub skipped_damaged: u64,
    /// Of those, the ones whose stored checksum did not match their content (GSF).
    pub checksum_failures: u64,
    /// Times the reader lost the framing and found a plausible header further on (GSF).
    pub resyncs: u64,
    /// Bytes thrown away while resynchronising after bad framing.
    pub resync_bytes: u64,
    /// Bytes consumed from the input so far (GSF).
    pub bytes_read: u64,
    /// Position fixes kept for interpolation (`.all` 'P', `.kmall` `#SPO`).
    pub positions: u64,
    /// Kongsberg pings positioned by linear interpolation in time between the fixes before
    /// and after them (every `.all` ping inside the fixes' span; a `.kmall` ping only when its
    /// `#MRZ` has no position of its own).
    pub pings_interpolated: u64,
    /// Kongsberg pings before the first fix or after the last one (of those held), given the
    /// nearest fix's position, not extrapolated.
    pub pings_held: u64,
    /// Of those, the ones more than `kongsberg::MAX_POSITION_HOLD_S` outside the fixes' span,
    /// whose position is off by the vessel's speed times that time.
    pub pings_held_beyond_limit: u64,
    /// Kongsberg pings without any position (no fix in the file and none of their own): NaN.
    pub pings_without_position: u64,
    /// Attitude datagrams decoded (`.all` 'A').
    pub attitudes: u64,
    /// `.all` 'D' depth datagrams ignored because the stream carries XYZ88.
    pub skipped_superseded: u64,
    /// `.kmall` extra detections (water-column soundings) not returned.
    pub extra_detections: u64,
    /// `.kmall` partitioned pings dropped before all their parts arrived.
    pub partial_pings_dropped: u64,
    /// Ping subrecords of an identifier the GSF reader does not decode (sensor specific and
    /// other optional arrays), skipped by their length.
    pub subrecords_skipped: u64,
    /// GSF pings that carried no beam-flag array (every beam then has `raw_flags` 0).
    pub pings_without_beam_flags: u64,
    /// Largest read buffer the reader held, bytes (bounded by its cap; Kongsberg).
    pub peak_buffer_bytes: u64,
}

/// Local position of a beam, metres east (x) and north (y) of the origin
/// `(lat0_deg, lon0_deg)` in an equirectangular frame.
///
/// Convention (matched to the reference converter's CSVs, see the readers' tests):
/// * ping position: `x = Δlon·R·cos(lat0)`, `y = Δlat·R`, angles in radians,
///   `R` = [`EARTH_RADIUS_M`], `Δlon` wrapped into [-180°, 180°), the cosine taken at the
///   origin's latitude, not the ping's;
/// * beam offset: the vessel-frame vector (along = forward, across = starboard) rotated by the
///   heading `h` (clockwise from north): `east += along·sin h + across·cos h`,
///   `north += along·cos h − across·sin h`;
/// * the ping position itself is what the reader put in the ping: for `.all` linear
///   interpolation in time between the 'P' fixes before and after the ping, held at the first /
///   last fix outside their span (counted beyond `kongsberg::MAX_POSITION_HOLD_S`); for `.kmall`
///   the MRZ's own position (the processing unit's, at ping time: on the test file it equals
///   the `#SPO` fixes interpolated to the ping's header time to 1 mm), else the `#SPO` fixes
///   interpolated the same way; for GSF the ping header's;
/// * the heading is the ping datagram's own (XYZ88, 'D' and MRZ carry the heading at transmit;
///   GSF the ping header's), not interpolated from attitude: the beams' along and across
///   distances are already in the vessel frame re the reference point, roll, pitch and heave
///   applied by the sonar, so the heading is all that turns them to east and north.
///
/// Returns NaN coordinates when the ping's position or heading is unknown.
pub fn georef(ping: &RawPing, beam: &RawBeam, lat0_deg: f64, lon0_deg: f64) -> (f64, f64) {
    let (px, py) = local_xy(ping.lat_deg, ping.lon_deg, lat0_deg, lon0_deg);
    let (s, c) = ping.heading_deg.to_radians().sin_cos();
    let along = f64::from(beam.along_m);
    let across = f64::from(beam.across_m);
    (px + along * s + across * c, py + along * c - across * s)
}

/// Equirectangular metres east / north of `(lat0, lon0)` for a position.
pub fn local_xy(lat_deg: f64, lon_deg: f64, lat0_deg: f64, lon0_deg: f64) -> (f64, f64) {
    let dlon = wrap_deg(lon_deg - lon0_deg);
    let x = dlon.to_radians() * EARTH_RADIUS_M * lat0_deg.to_radians().cos();
    let y = (lat_deg - lat0_deg).to_radians() * EARTH_RADIUS_M;
    (x, y)
}

/// Wraps an angle difference, degrees, into [-180, 180) (NaN stays NaN).
pub(crate) fn wrap_deg(d: f64) -> f64 {
    if (-180.0..180.0).contains(&d) {
        d
    } else {
        (d + 180.0).rem_euclid(360.0) - 180.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ping(lat: f64, lon: f64, heading: f64) -> RawPing {
        RawPing {
            ping_counter: 0,
            time_ns: 0,
            lat_deg: lat,
            lon_deg: lon,
            heading_deg: heading,
            beams: vec![],
        }
    }

    fn beam(along: f32, across: f32) -> RawBeam {
        RawBeam {
            beam: 0,
            along_m: along,
            across_m: across,
            depth_m: 0.0,
            reflectivity_db: 0.0,
            valid: true,
            raw_flags: 0,
        }
    }

    #[test]
    fn rotation_follows_heading() {
        // Heading north: forward is north, starboard is east.
        let (x, y) = georef(&ping(10.0, 20.0, 0.0), &beam(1.0, 2.0), 10.0, 20.0);
        assert!((x - 2.0).abs() < 1e-9 && (y - 1.0).abs() < 1e-9);
        // Heading east: forward is east, starboard is south.
        let (x, y) = georef(&ping(10.0, 20.0, 90.0), &beam(1.0, 2.0), 10.0, 20.0);
        assert!((x - 1.0).abs() < 1e-9 && (y + 2.0).abs() < 1e-9);
        let (x, y) = georef(&ping(10.0, 20.0, 90.0), &beam(0.0, 5.0), 10.0, 20.0);
        assert!(x.abs() < 1e-9 && (y + 5.0).abs() < 1e-9, "{x} {y}");
    }

    #[test]
    fn position_offsets_use_origin_latitude_and_wrap_longitude() {
        let one_deg = EARTH_RADIUS_M * 1f64.to_radians();
        let (x, y) = georef(&ping(61.0, 1.0, 0.0), &beam(0.0, 0.0), 60.0, 0.0);
        assert!((y - one_deg).abs() < 1e-6);
        assert!((x - one_deg * 0.5).abs() < 1e-6);
        let (x, _) = georef(&ping(0.0, -179.5, 0.0), &beam(0.0, 0.0), 0.0, 179.5);
        assert!((x - one_deg).abs() < 1e-6, "{x}");
        let (x, _) = local_xy(0.0, -179.999, 0.0, 179.999);
        let expect = 0.002_f64.to_radians() * EARTH_RADIUS_M;
        assert!((x - expect).abs() < 1e-6, "{x} vs {expect}");
        assert_eq!(wrap_deg(-190.0), 170.0);
        assert_eq!(wrap_deg(180.0), -180.0);
    }

    #[test]
    fn unknown_position_gives_nan() {
        let (x, y) = georef(&ping(f64::NAN, f64::NAN, 0.0), &beam(1.0, 1.0), 0.0, 0.0);
        assert!(x.is_nan() && y.is_nan());
    }
}
