//! Streaming reader for Kongsberg EM series `.all` files: XYZ88 ('X') and
//! the older 'D' depth datagrams become [`RawPing`]s, positioned from the
//! 'P' datagrams interpolated linearly to the ping's time (held at the
//! nearest fix outside their span); attitude ('A') and installation
//! parameters ('I'/'i') are decoded and kept for the caller, not used for
//! georeferencing: the depth datagrams' beams are already in the vessel frame
//! re the reference point (roll, pitch and heave applied by the sonar) and
//! carry the heading at transmit, which turns them to east and north.
//!
//! Layout (Kongsberg "EM Series Datagram Formats"; offsets from the length
//! field): u32 length of the rest, STX 0x02, type, u16 EM model, u32 date
//! YYYYMMDD, u32 ms since midnight, u16 counter, u16 serial, body, ETX 0x03,
//! u16 checksum = sum of the bytes from the type to before ETX. All fields
//! are little endian (EM710, EM122, EM2040 and later write little endian).

use std::io::Read;

use super::kongsberg::{
    DatagramType, Fix, Le, Malformation, ReadError, Scanner, all_time_ns, u32_at,
};
use super::raw::{RawBeam, RawPing, ReadStats};

/// Largest `.all` datagram accepted, bytes including the length field.
///
/// `.all` datagrams are each sent as one UDP packet, so real ones stay under
/// 64 KiB; 1 MiB leaves room while bounding what a lying length can cost.
/// A length field above it is treated as damage and the reader resyncs.
pub const MAX_DATAGRAM_BYTES: usize = 1 << 20;

/// Smallest value of the length field: header (16) + ETX (1) + checksum (2).
const MIN_LENGTH_FIELD: u32 = 19;
const STX: u8 = 0x02;
const ETX: u8 = 0x03;

/// Which position datagrams feed the ping positions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PositionFilter {
    /// Every 'P' datagram, whatever position system it comes from. This is
    /// what the reference converter does (the CSVs match it to 0.5 mm).
    #[default]
    AllSystems,
    /// Only fixes from the system the sonar used in real time (descriptor
    /// bit 7). On the EM710 file, which interleaves two receivers, this moves
    /// soundings by up to 0.1 m against the CSV.
    ActiveOnly,
}

/// A decoded 'P' position datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    /// Datagram time, ns since the Unix epoch.
    pub time_ns: u64,
    /// Latitude, degrees (NaN if the sonar marked it invalid).
    pub lat_deg: f64,
    /// Longitude, degrees (NaN if invalid).
    pub lon_deg: f64,
    /// Heading, degrees (NaN if invalid).
    pub heading_deg: f64,
    /// Position system descriptor (bits 0-1 system number, bit 7 active).
    pub descriptor: u8,
}

impl Position {
    /// True if this fix comes from the sonar's active position system.
    pub fn is_active(&self) -> bool {
        self.descriptor & 0x80 != 0
    }
}

/// One sample of an 'A' attitude datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    /// Sample time, ns since the Unix epoch.
    pub time_ns: u64,
    /// Sensor status word as recorded.
    pub sensor_status: u16,
    /// Roll, degrees.
    pub roll_deg: f32,
    /// Pitch, degrees.
    pub pitch_deg: f32,
    /// Heave, metres.
    pub heave_m: f32,
    /// Heading, degrees.
    pub heading_deg: f32,
}

/// A decoded 'A' attitude datagram.
#[derive(Debug, Clone, PartialEq)]
pub struct Attitude {
    /// The samples, in time order as recorded.
    pub samples: Vec<AttitudeSample>,
    /// Sensor system descriptor byte.
    pub sensor_descriptor: u8,
}

/// A decoded installation parameters datagram ('I' start, 'i' stop).
#[derive(Debug, Clone, PartialEq)]
pub struct Installation {
    /// The type byte, `b'I'` or `b'i'`.
    pub kind: u8,
    /// Datagram time, ns since the Unix epoch.
    pub time_ns: u64,
    /// Survey line number.
    pub survey_line: u16,
    /// System serial number.
    pub serial: u16,
    /// Serial number of the second sonar head.
    pub secondary_serial: u16,
    /// The `KEY=value` pairs of the text, in order.
    pub params: Vec<(String, String)>,
}

impl Installation {
    /// The value of a parameter, e.g. `get("WLZ")` for the water line.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.params
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// The common header fields.
struct Header {
    kind: u8,
    model: u16,
    time_ns: u64,
    counter: u16,
    serial: u16,
}

impl Header {
    /// A ping of this depth datagram, its position still unknown.
    fn ping(&self, heading_deg: f64, beams: Vec<RawBeam>) -> RawPing {
        RawPing {
            ping_counter: u32::from(self.counter),
            time_ns: self.time_ns,
            lat_deg: f64::NAN,
            lon_deg: f64::NAN,
            heading_deg,
            beams,
        }
    }
}

fn header(d: Le<'_>) -> Result<Header, Malformation> {
    Ok(Header {
        kind: d.u8(5)?,
        model: d.u16(6)?,
        time_ns: all_time_ns(d.u32(8)?, d.u32(12)?)?,
        counter: d.u16(16)?,
        serial: d.u16(18)?,
    })
}

fn expect_kind(d: Le<'_>, kinds: &[u8]) -> Result<(), Malformation> {
    if kinds.contains(&d.u8(5)?) {
        Ok(())
    } else {
        Err(Malformation::WrongType)
    }
}

/// Decodes an XYZ88 ('X') depth datagram, given from its length field.
///
/// Depth is made re the water line by adding the transmit transducer depth;
/// `valid` is false when detection-info bit 7 is set.
pub fn decode_xyz88(datagram: &[u8]) -> Result<RawPing, Malformation> {
    let d = Le(datagram);
    expect_kind(d, b"X")?;
    let h = header(d)?;
    let heading = f64::from(d.u16(20)?) / 100.0;
    let tx_depth = d.f32(24)?;
    let n = usize::from(d.u16(28)?);
    const BEAM: usize = 20;
    const FIRST: usize = 40;
    // The beams, then at least ETX and the checksum, must fit.
    if FIRST + n * BEAM + 3 > datagram.len() {
        return Err(Malformation::TooShort);
    }
    let mut beams = Vec::with_capacity(n);
    for i in 0..n {
        let o = FIRST + i * BEAM;
        let info = d.u8(o + 16)?;
        let clean = d.u8(o + 17)?;
        beams.push(RawBeam {
            beam: i as u32,
            along_m: d.f32(o + 8)?,
            across_m: d.f32(o + 4)?,
            depth_m: d.f32(o)? + tx_depth,
            reflectivity_db: f32::from(d.i16(o + 18)?) / 10.0,
            valid: info & 0x80 == 0,
            raw_flags: u16::from(info) | u16::from(clean) << 8,
        });
    }
    Ok(h.ping(heading, beams))
}

/// Decodes an older 'D' depth datagram (EM3000, EM1002, EM300, EM120 ...).
///
/// Distances are integers in the datagram's resolutions; depth is unsigned
/// for the EM120 and EM300 and signed otherwise. The transducer depth is the
/// u16 in cm plus the offset multiplier times 655.36 m. The datagram lists
/// valid beams only, so every beam is `valid`; `beam` is the beam number − 1.
pub fn decode_depth(datagram: &[u8]) -> Result<RawPing, Malformation> {
    let d = Le(datagram);
    expect_kind(d, b"D")?;
    let h = header(d)?;
    let heading = f64::from(d.u16(20)?) / 100.0;
    let n = usize::from(d.u8(27)?);
    let z_res = f32::from(d.u8(28)?) / 100.0;
    let xy_res = f32::from(d.u8(29)?) / 100.0;
    const BEAM: usize = 16;
    const FIRST: usize = 32;
    let tail = FIRST + n * BEAM;
    let multiplier = d.i8(tail)?;
    // Multiplier, ETX and the checksum follow the beams.
    if tail + 4 > datagram.len() {
        return Err(Malformation::TooShort);
    }
    let tx_depth = f32::from(d.u16(24)?) / 100.0 + f32::from(multiplier) * 655.36;
    let unsigned_depth = matches!(h.model, 120 | 300);
    let mut beams = Vec::with_capacity(n);
    for i in 0..n {
        let o = FIRST + i * BEAM;
        let z = if unsigned_depth {
            f32::from(d.u16(o)?)
        } else {
            f32::from(d.i16(o)?)
        };
        beams.push(RawBeam {
            beam: u32::from(d.u8(o + 15)?).saturating_sub(1),
            along_m: f32::from(d.i16(o + 4)?) * xy_res,
            across_m: f32::from(d.i16(o + 2)?) * xy_res,
            depth_m: z * z_res + tx_depth,
            reflectivity_db: f32::from(d.i8(o + 14)?) * 0.5,
            valid: true,
            raw_flags: 0,
        });
    }
    Ok(h.ping(heading, beams))
}

/// Decodes a 'P' position datagram.
pub fn decode_position(datagram: &[u8]) -> Result<Position, Malformation> {
    let d = Le(datagram);
    expect_kind(d, b"P")?;
    let h = header(d)?;
    let lat = d.i32(20)?;
    let lon = d.i32(24)?;
    let heading = d.u16(34)?;
    let valid = lat != 0x7FFF_FFFF && lon != 0x7FFF_FFFF;
    let lat_deg = f64::from(lat) / 2.0e7;
    let lon_deg = f64::from(lon) / 1.0e7;
    let in_range = lat_deg.abs() <= 90.0 && lon_deg.abs() <= 180.0;
    let (lat_deg, lon_deg) = if valid && in_range {
        (lat_deg, lon_deg)
    } else {
        (f64::NAN, f64::NAN)
    };
    Ok(Position {
        time_ns: h.time_ns,
        lat_deg,
        lon_deg,
        heading_deg: if heading == 0xFFFF {
            f64::NAN
        } else {
            f64::from(heading) / 100.0
        },
        descriptor: d.u8(36)?,
    })
}

/// Decodes an 'A' attitude datagram.
pub fn decode_attitude(datagram: &[u8]) -> Result<Attitude, Malformation> {
    let d = Le(datagram);
    expect_kind(d, b"A")?;
    let h = header(d)?;
    let n = usize::from(d.u16(20)?);
    const SAMPLE: usize = 12;
    const FIRST: usize = 22;
    // Samples, descriptor, ETX and checksum.
    if FIRST + n * SAMPLE + 4 > datagram.len() {
        return Err(Malformation::TooShort);
    }
    let mut samples = Vec::with_capacity(n);
    for i in 0..n {
        let o = FIRST + i * SAMPLE;
        samples.push(AttitudeSample {
            time_ns: h.time_ns + u64::from(d.u16(o)?) * 1_000_000,
            sensor_status: d.u16(o + 2)?,
            roll_deg: f32::from(d.i16(o + 4)?) / 100.0,
            pitch_deg: f32::from(d.i16(o + 6)?) / 100.0,
            heave_m: f32::from(d.i16(o + 8)?) / 100.0,
            heading_deg: f32::from(d.u16(o + 10)?) / 100.0,
        });
    }
    Ok(Attitude {
        samples,
        sensor_descriptor: d.u8(FIRST + n * SAMPLE)?,
    })
}

/// Decodes an installation parameters datagram ('I' or 'i').
///
/// In this datagram the header's counter and serial slots hold the survey
/// line and the serial; the text (`KEY=value,` pairs) starts at byte 22.
pub fn decode_installation(datagram: &[u8]) -> Result<Installation, Malformation> {
    let d = Le(datagram);
    expect_kind(d, b"Ii")?;
    let h = header(d)?;
    let end = datagram
        .len()
        .checked_sub(3)
        .ok_or(Malformation::TooShort)?;
    let text = datagram.get(22..end).ok_or(Malformation::TooShort)?;
    let text = text.split(|&c| c == 0).next().unwrap_or_default();
    let text = String::from_utf8_lossy(text);
    let params = text
        .split(',')
        .filter_map(|item| item.split_once('='))
        .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
        .collect();
    Ok(Installation {
        kind: h.kind,
        time_ns: h.time_ns,
        survey_line: h.counter,
        serial: h.serial,
        secondary_serial: d.u16(20)?,
        params,
    })
}

/// The checksum of a whole datagram: sum of the bytes from the type byte up
/// to, not including, ETX.
fn checksum(datagram: &[u8]) -> u16 {
    let body = datagram
        .get(5..datagram.len().saturating_sub(3))
        .unwrap_or_default();
    body.iter().fold(0u16, |s, &b| s.wrapping_add(u16::from(b)))
}

/// Streaming `.all` reader. Yields pings in file order (a ping may wait in a
/// short queue for the position fix after it); damaged stretches are skipped
/// and counted in [`ReadStats`], undecodable depth datagrams are reported as
/// errors without stopping the iteration.
pub struct AllReader<R> {
    scan: Scanner<R>,
    filter: PositionFilter,
    seen_xyz88: bool,
    installation: Option<Installation>,
    attitude: Option<Attitude>,
}

impl<R: Read> AllReader<R> {
    /// A reader using every position datagram (the reference convention).
    pub fn new(inner: R) -> Self {
        Self::with_position_filter(inner, PositionFilter::default())
    }

    /// A reader choosing which position datagrams to use.
    pub fn with_position_filter(inner: R, filter: PositionFilter) -> Self {
        AllReader {
            scan: Scanner::new(inner),
            filter,
            seen_xyz88: false,
            installation: None,
            attitude: None,
        }
    }

    /// What has been read and skipped so far.
    pub fn stats(&self) -> &ReadStats {
        &self.scan.stats
    }

    /// The latest installation parameters datagram seen.
    pub fn installation(&self) -> Option<&Installation> {
        self.installation.as_ref()
    }

    /// The latest attitude datagram seen.
    pub fn last_attitude(&self) -> Option<&Attitude> {
        self.attitude.as_ref()
    }

    /// Reads one datagram (or skips one damaged byte); false at the end.
    fn step(&mut self) -> bool {
        let Some(offset) = self.scan.header(6) else {
            return false;
        };
        let head = self.scan.win.data();
        let n = u32_at(head, 0).unwrap_or(0);
        let kind = head[5];
        let total = n as usize + 4;
        let plausible = head[4] == STX
            && (0x30..=0x7A).contains(&kind)
            && n >= MIN_LENGTH_FIELD
            && n as usize <= MAX_DATAGRAM_BYTES - 4;
        if !plausible {
            self.scan.skip_damaged(1);
            return true;
        }
        match self.scan.datagram(total, offset, DatagramType::All(kind)) {
            None => return false,
            Some(false) => return true,
            Some(true) => {}
        }
        if self.scan.win.data()[total - 3] != ETX {
            self.scan.skip_damaged(1);
            return true;
        }
        self.scan.framed();
        let datagram = &self.scan.win.data()[..total];
        let found = u16::from_le_bytes([datagram[total - 2], datagram[total - 1]]);
        let computed = checksum(datagram);
        if found != computed {
            // Framing holds, so skip the whole datagram rather than scan it.
            self.scan.stats.skipped_damaged += 1;
            let datagram_type = DatagramType::All(kind);
            self.scan.errors.push_back(ReadError::Checksum {
                offset,
                datagram_type,
                found,
                computed,
            });
            self.scan.win.consume(total);
            return true;
        }
        self.scan.stats.records += 1;
        let outcome = self.decode(kind);
        self.scan.win.consume(total);
        if let Err(what) = outcome {
            self.scan.malformed(offset, DatagramType::All(kind), what);
        }
        true
    }

    /// Decodes the datagram at the front of the window.
    fn decode(&mut self, kind: u8) -> Result<(), Malformation> {
        let datagram = self.scan.win.data();
        let len = u32_at(datagram, 0).map_or(0, |n| n as usize + 4);
        let datagram = &datagram[..len.min(datagram.len())];
        match kind {
            b'X' => {
                let ping = decode_xyz88(datagram)?;
                self.seen_xyz88 = true;
                self.scan.nav.push_ping(ping);
            }
            b'D' if self.seen_xyz88 => self.scan.stats.skipped_superseded += 1,
            b'D' => self.scan.nav.push_ping(decode_depth(datagram)?),
            b'P' => {
                let p = decode_position(datagram)?;
                let wanted = self.filter == PositionFilter::AllSystems || p.is_active();
                if wanted && p.lat_deg.is_finite() {
                    self.scan.stats.positions += 1;
                    self.scan.nav.add_fix(Fix {
                        t_ns: p.time_ns,
                        lat: p.lat_deg,
                        lon: p.lon_deg,
                    });
                }
            }
            b'A' => {
                self.attitude = Some(decode_attitude(datagram)?);
                self.scan.stats.attitudes += 1;
            }
            b'I' | b'i' => self.installation = Some(decode_installation(datagram)?),
            _ => self.scan.stats.skipped_unknown += 1,
        }
        Ok(())
    }
}

impl<R: Read> Iterator for AllReader<R> {
    type Item = Result<RawPing, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(item) = self.scan.ready() {
                return Some(item);
            }
            if self.scan.eof {
                return self.scan.truncation();
            }
            if !self.step() {
                self.scan.eof = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sonar::testdata::{self, Csv};
    use proptest::prelude::*;

    /// Frames a body (type byte onwards, before ETX) as a `.all` datagram.
    fn frame(body: &[u8]) -> Vec<u8> {
        let mut d = Vec::new();
        d.extend_from_slice(&((body.len() + 4) as u32).to_le_bytes());
        d.push(STX);
        d.extend_from_slice(body);
        d.push(ETX);
        let sum = body.iter().fold(0u16, |s, &b| s.wrapping_add(u16::from(b)));
        d.extend_from_slice(&sum.to_le_bytes());
        d
    }

    fn read_all(bytes: &[u8]) -> (Vec<RawPing>, usize, ReadStats) {
        let mut r = AllReader::new(bytes);
        let (pings, errors) = testdata::collect(&mut r);
        (pings, errors.len(), r.stats().clone())
    }

    struct Expect {
        dir: &'static str,
        pings: usize,
        beams: usize,
        invalid: usize,
        depth: (f32, f32),
    }

    fn check_file(e: &Expect) {
        let Some(dir) = testdata::realdata(e.dir) else {
            eprintln!("skipping: shared/realdata/{} not found", e.dir);
            return;
        };
        let path = testdata::file_with_ext(&dir, "all");
        let bytes = std::fs::read(&path).expect("test file readable");
        let (pings, errors, stats) = read_all(&bytes);
        assert_eq!(errors, 0, "{path:?}");
        assert_eq!(stats.skipped_damaged, 0);
        assert_eq!(pings.len(), e.pings);
        assert!(pings.iter().all(|p| p.beams.len() == e.beams));
        let invalid = pings
            .iter()
            .flat_map(|p| &p.beams)
            .filter(|b| !b.valid)
            .count();
        assert_eq!(invalid, e.invalid);
        let depths = pings.iter().flat_map(|p| &p.beams).map(|b| b.depth_m);
        let (lo, hi) = depths.fold((f32::MAX, f32::MIN), |(lo, hi), z| (lo.min(z), hi.max(z)));
        assert!(
            (lo - e.depth.0).abs() < 0.006 && (hi - e.depth.1).abs() < 0.006,
            "{lo} {hi}"
        );
        let csv = Csv::load(&testdata::file_with_ext(&dir, "csv"));
        // The CSV holds millimetres: 0.5 mm rounding plus f32 noise.
        for r in testdata::residuals(&pings, &csv) {
            assert!(
                r.dx.abs() < 0.001 && r.dy.abs() < 0.001 && r.dz.abs() < 0.001,
                "{r:?}"
            );
        }
        // detect_info and rt_clean columns are the two bytes of raw_flags.
        let flags: Vec<u16> = pings
            .iter()
            .flat_map(|p| p.beams.iter().map(|b| b.raw_flags))
            .collect();
        let expect: Vec<u16> = csv
            .rows
            .iter()
            .map(|r| r.flag("detect_info") | r.flag("rt_clean") << 8)
            .collect();
        assert_eq!(flags, expect);
    }

    #[test]
    fn em710_matches_readme_and_csv() {
        check_file(&Expect {
            dir: "em710-fremantle",
            pings: 158,
            beams: 400,
            invalid: 264,
            depth: (10.91, 15.47),
        });
    }

    #[test]
    fn em122_matches_readme_and_csv() {
        check_file(&Expect {
            dir: "em122-ga4430",
            pings: 11,
            beams: 432,
            invalid: 3,
            depth: (3479.92, 3661.06),
        });
    }

    #[test]
    fn em2040c_matches_readme_and_csv() {
        check_file(&Expect {
            dir: "em2040c-short",
            pings: 35,
            beams: 400,
            invalid: 445,
            depth: (10.60, 11.70),
        });
    }

    #[test]
    fn em710_side_datagrams() {
        let Some(dir) = testdata::realdata("em710-fremantle") else {
            return;
        };
        let bytes = std::fs::read(testdata::file_with_ext(&dir, "all")).expect("readable");
        let mut r = AllReader::new(&bytes[..]);
        assert_eq!(r.by_ref().filter(|p| p.is_ok()).count(), 158);
        let s = r.stats();
        assert_eq!((s.records, s.positions, s.attitudes), (761, 14, 14));
        assert_eq!(r.installation().and_then(|i| i.get("WLZ")), Some("0.339"));
        let att = r.last_attitude().expect("attitude present");
        assert!(!att.samples.is_empty() && att.samples.iter().all(|a| a.roll_deg.abs() < 10.0));
        // Active-system-only positions differ by decimetres, not more.
        let mut active = AllReader::with_position_filter(&bytes[..], PositionFilter::ActiveOnly);
        let a: Vec<RawPing> = active.by_ref().filter_map(Result::ok).collect();
        let (all, _, _) = read_all(&bytes);
        let d = a
            .iter()
            .zip(&all)
            .map(|(a, b)| crate::sonar::raw::local_xy(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg));
        assert!(d.clone().all(|(x, y)| x.hypot(y) < 0.2));
        assert!(d.clone().any(|(x, y)| x.hypot(y) > 0.01));
        assert_eq!(active.stats().positions, 7);
    }

    /// How the real files' pings are positioned: the EM710's between its fixes but for 5
    /// (before the first), the EM2040C's all at its one fix, and the EM122's first two pings,
    /// transmitted 7.6 s before the first fix (the file starts after they were sent, in 3.5 km
    /// of water), held there and counted beyond `MAX_POSITION_HOLD_S`.
    #[test]
    fn real_files_position_counts() {
        use crate::sonar::kongsberg::MAX_POSITION_HOLD_S;
        for (name, interpolated, held, beyond) in [
            ("em710-fremantle", 153, 5, 0),
            ("em122-ga4430", 9, 2, 2),
            ("em2040c-short", 0, 35, 0),
        ] {
            let Some(dir) = testdata::realdata(name) else {
                continue;
            };
            let bytes = std::fs::read(testdata::file_with_ext(&dir, "all")).expect("readable");
            let mut r = AllReader::new(&bytes[..]);
            let pings: Vec<RawPing> = r.by_ref().filter_map(Result::ok).collect();
            let s = r.stats();
            assert_eq!(
                (
                    s.pings_interpolated,
                    s.pings_held,
                    s.pings_held_beyond_limit
                ),
                (interpolated, held, beyond),
                "{name}"
            );
            assert_eq!(s.pings_without_position, 0);
            assert!(pings.iter().all(|p| p.lat_deg.is_finite()));
        }
        assert_eq!(MAX_POSITION_HOLD_S, 1.0);
    }

    /// A synthetic 'D' datagram with two beams, checked field by field.
    #[test]
    fn depth_datagram_decodes() {
        let mut body = vec![b'D'];
        body.extend_from_slice(&3002u16.to_le_bytes()); // EM3002
        body.extend_from_slice(&20200107u32.to_le_bytes());
        body.extend_from_slice(&1000u32.to_le_bytes());
        body.extend_from_slice(&7u16.to_le_bytes()); // counter
        body.extend_from_slice(&99u16.to_le_bytes()); // serial
        body.extend_from_slice(&9000u16.to_le_bytes()); // heading 90.00
        body.extend_from_slice(&15000u16.to_le_bytes()); // sound speed
        body.extend_from_slice(&250u16.to_le_bytes()); // tx depth 2.50 m
        body.extend_from_slice(&[254, 2, 1, 2]); // max beams, N, z res 1 cm, xy res 2 cm
        body.extend_from_slice(&14000u16.to_le_bytes()); // sampling rate
        for (z, y, x, refl, num) in [
            (-1000i16, -500i16, 10i16, -40i8, 1u8),
            (1234, 600, -5, -20, 2),
        ] {
            body.extend_from_slice(&z.to_le_bytes());
            body.extend_from_slice(&y.to_le_bytes());
            body.extend_from_slice(&x.to_le_bytes());
            body.extend_from_slice(&[0; 6]); // depression, azimuth, range
            body.extend_from_slice(&[10, 20, refl as u8, num]);
        }
        body.push(1); // depth offset multiplier: +655.36 m
        let d = frame(&body);
        let p = decode_depth(&d).expect("valid");
        assert_eq!((p.ping_counter, p.heading_deg, p.beams.len()), (7, 90.0, 2));
        let b = p.beams[0];
        assert_eq!(b.beam, 0);
        assert!((b.depth_m - (-10.0 + 2.5 + 655.36)).abs() < 1e-3);
        assert!((b.across_m + 10.0).abs() < 1e-5 && (b.along_m - 0.2).abs() < 1e-5);
        assert_eq!(b.reflectivity_db, -20.0);
        assert!((p.beams[1].depth_m - (12.34 + 2.5 + 655.36)).abs() < 1e-3);
        // Through the reader, with one fix before and one after.
        let pos = |ms: u32, lat: i32| {
            let mut b = vec![b'P'];
            b.extend_from_slice(&3002u16.to_le_bytes());
            b.extend_from_slice(&20200107u32.to_le_bytes());
            b.extend_from_slice(&ms.to_le_bytes());
            b.extend_from_slice(&[0; 4]);
            b.extend_from_slice(&lat.to_le_bytes());
            b.extend_from_slice(&100_000_000i32.to_le_bytes());
            b.extend_from_slice(&[0; 8]);
            b.extend_from_slice(&[0x81, 0, 0]);
            frame(&b)
        };
        let mut stream = pos(500, 200_000_000);
        stream.extend_from_slice(&d);
        stream.extend_from_slice(&pos(1500, 220_000_000));
        let (pings, errors, stats) = read_all(&stream);
        assert_eq!((pings.len(), errors, stats.positions), (1, 0, 2));
        assert!((pings[0].lat_deg - 10.5).abs() < 1e-9 && (pings[0].lon_deg - 10.0).abs() < 1e-9);
    }

    /// The body of a datagram of `kind` (EM2040, date 20200107, `ms` after midnight).
    fn head(kind: u8, ms: u32, counter: u16) -> Vec<u8> {
        let mut b = vec![kind];
        b.extend_from_slice(&2040u16.to_le_bytes());
        b.extend_from_slice(&20200107u32.to_le_bytes());
        b.extend_from_slice(&ms.to_le_bytes());
        b.extend_from_slice(&counter.to_le_bytes());
        b.extend_from_slice(&99u16.to_le_bytes());
        b
    }

    /// A 'P' fix at `lat`, `lon` degrees.
    fn fix(ms: u32, lat: f64, lon: f64) -> Vec<u8> {
        let mut b = head(b'P', ms, 0);
        b.extend_from_slice(&((lat * 2.0e7).round() as i32).to_le_bytes());
        b.extend_from_slice(&((lon * 1.0e7).round() as i32).to_le_bytes());
        b.extend_from_slice(&[0; 8]);
        b.extend_from_slice(&[0x81, 0, 0]);
        frame(&b)
    }

    /// An XYZ88 ping of two beams, 5 m forward and 10 m to starboard, at `heading` degrees.
    fn xyz88(ms: u32, counter: u16, heading: f64) -> Vec<u8> {
        let mut b = head(b'X', ms, counter);
        b.extend_from_slice(&((heading * 100.0).round() as u16).to_le_bytes());
        b.extend_from_slice(&15000u16.to_le_bytes());
        b.extend_from_slice(&0f32.to_le_bytes());
        b.extend_from_slice(&2u16.to_le_bytes());
        b.extend_from_slice(&2u16.to_le_bytes());
        b.extend_from_slice(&[0; 8]);
        for (along, across) in [(5f32, 0f32), (0.0, 10.0)] {
            b.extend_from_slice(&30f32.to_le_bytes());
            b.extend_from_slice(&across.to_le_bytes());
            b.extend_from_slice(&along.to_le_bytes());
            b.extend_from_slice(&[0; 8]);
        }
        b.push(0);
        frame(&b)
    }

    /// A ping between two fixes is at the point interpolated in time between them, in the local
    /// frame as in latitude and longitude; its beams turned by the ping's own heading; pings
    /// outside the fixes' span at the nearest, counted beyond `MAX_POSITION_HOLD_S`.
    #[test]
    fn a_ping_between_two_fixes_is_at_the_interpolated_point() {
        use crate::sonar::LocalFrame;
        let (a, b) = ((10.0, 20.0), (10.0009, 20.0012));
        let mut stream = fix(1000, a.0, a.1);
        stream.extend_from_slice(&xyz88(1000, 0, 0.0)); // at fix a: the frame's origin
        stream.extend_from_slice(&xyz88(1250, 1, 0.0)); // a quarter of the way
        stream.extend_from_slice(&xyz88(1900, 2, 90.0)); // nine tenths, heading east
        stream.extend_from_slice(&fix(2000, b.0, b.1));
        stream.extend_from_slice(&xyz88(2600, 3, 0.0)); // 0.6 s after b: held at b
        stream.extend_from_slice(&xyz88(3500, 4, 0.0)); // 1.5 s after: held, counted
        let mut r = AllReader::new(&stream[..]);
        let pings: Vec<RawPing> = r.by_ref().map(|p| p.expect("valid")).collect();
        let st = r.stats().clone();
        assert_eq!(pings.len(), 5);
        assert_eq!(
            (st.positions, st.pings_interpolated, st.pings_held),
            (2, 3, 2)
        );
        assert_eq!(
            (st.pings_held_beyond_limit, st.pings_without_position),
            (1, 0)
        );
        let mut frame = LocalFrame::default();
        let cooked: Vec<_> = pings
            .iter()
            .enumerate()
            .map(|(k, p)| frame.ping(p, k as u64))
            .collect();
        let (bx, by) = crate::sonar::raw::local_xy(b.0, b.1, a.0, a.1);
        assert!(bx > 100.0 && by > 90.0, "{bx} {by}");
        testdata::assert_origins_at(
            &cooked,
            (bx, by),
            &[(0, 0.0), (1, 0.25), (2, 0.9), (3, 1.0), (4, 1.0)],
        );
        // Heading north: 5 m forward is north, 10 m to starboard east; heading east (ping 2):
        // forward is east, starboard south.
        let world = |k: usize, beam: usize| cooked[k].world(&cooked[k].beams[beam]);
        let (o1, o2) = (&cooked[1].header, &cooked[2].header);
        let w = world(1, 0);
        assert!((w[0] - o1.origin_x_m).abs() < 1e-5 && (w[1] - o1.origin_y_m - 5.0).abs() < 1e-5);
        let w = world(1, 1);
        assert!((w[0] - o1.origin_x_m - 10.0).abs() < 1e-5 && (w[1] - o1.origin_y_m).abs() < 1e-5);
        let w = world(2, 0);
        assert!((w[0] - o2.origin_x_m - 5.0).abs() < 1e-5 && (w[1] - o2.origin_y_m).abs() < 1e-5);
        let w = world(2, 1);
        assert!((w[0] - o2.origin_x_m).abs() < 1e-5 && (w[1] - o2.origin_y_m + 10.0).abs() < 1e-5);
    }

    #[test]
    fn damage_is_counted_and_skipped() {
        let Some(dir) = testdata::realdata("em2040c-short") else {
            return;
        };
        let mut bytes = std::fs::read(testdata::file_with_ext(&dir, "all")).expect("readable");
        // Break the checksum of the first XYZ88 datagram and the length of
        // another datagram; the reader must lose exactly those two.
        let xs: Vec<usize> = testdata::all_offsets(&bytes, b'X');
        bytes[xs[0] + 100] ^= 0x55;
        bytes[xs[5]..xs[5] + 4].copy_from_slice(&0x7fff_0000u32.to_le_bytes());
        let (pings, errors, stats) = read_all(&bytes);
        assert_eq!(pings.len(), 33);
        assert_eq!(errors, 1, "one checksum error");
        assert_eq!(stats.skipped_damaged, 2);
        assert!(stats.resync_bytes > 0);
        // A truncated tail is reported once, after the pings.
        let cut = xs[34] + 500;
        let mut r = AllReader::new(&bytes[..cut]);
        let items: Vec<_> = r.by_ref().collect();
        assert!(
            matches!(items.last(), Some(Err(ReadError::Truncated { offset, .. })) if *offset == xs[34] as u64)
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
            let (_, _, stats) = read_all(&bytes);
            prop_assert!(stats.peak_buffer_bytes as usize <= MAX_DATAGRAM_BYTES + 64 * 1024);
        }

        #[test]
        fn mutated_files_never_panic(file in 0usize..3, seed in any::<u64>(), edits in 1usize..24) {
            let names = ["em710-fremantle", "em122-ga4430", "em2040c-short"];
            let Some(dir) = testdata::realdata(names[file]) else { return Ok(()) };
            let mut bytes = std::fs::read(testdata::file_with_ext(&dir, "all")).expect("readable");
            let offsets = testdata::all_offsets(&bytes, 0);
            testdata::mutate(&mut bytes, seed, edits, &offsets);
            let before = testdata::alloc::reset();
            let mut reader = AllReader::new(&bytes[..]);
            let (pings, errors) = testdata::drain(&mut reader);
            let grown = testdata::alloc::peak().saturating_sub(before);
            prop_assert!(pings + errors < 10_000);
            prop_assert!(reader.stats().peak_buffer_bytes as usize <= MAX_DATAGRAM_BYTES + 64 * 1024);
            // Read buffer plus the pings waiting for a position fix.
            prop_assert!(grown <= 4 * MAX_DATAGRAM_BYTES, "grew {grown} bytes");
        }
    }
}
