//! The LAS sounding format of the batch interface: a reader for LAS 1.2, 1.3 and 1.4 (point data
//! formats 0 to 10) and writers that give users the LAS classes they know.
//!
//! # Reading
//! The public header is read (version, header size, offset to the point data, point data format,
//! record length, the legacy and the 1.4 64-bit point counts, scale and offset); variable-length
//! records are skipped, except that the coordinate reference system records (`LASF_Projection`)
//! are kept to be copied into the LAS files this module creates. z is elevation, positive up, as
//! in LAS. Every count is checked against the file's size before anything is allocated, every
//! buffer whose size comes from the file is either bounded (the header, at most 64 KiB, and the
//! VLRs scanned, at most `MAX_VLR_SCAN`) or allocated fallibly, and a bad file gets one clear
//! sentence ([`LasReadError`]), never a panic or an abort.
//!
//! LAS has no ping or beam number, so they are derived, by the first rule of these that
//! separates the points into pings ([`PingRule`]; the command prints the one used):
//! 1. formats with GPS time (1, 3 to 10): ping = the ordinal of the distinct GPS times in file
//!    order (all points with the same time are one ping, whatever their place in the file);
//! 2. else the scan flags: a new ping starts after a point with the "edge of flight line" flag
//!    and wherever the "scan direction" flag changes;
//! 3. else consecutive runs of equal point source id;
//! 4. else the whole file is one ping.
//!
//! A rule "separates" the points when it gives at least two pings of two points on average: a
//! file whose GPS times are all equal (a writer that left them 0) or all different (one time per
//! laser pulse) falls through to the next rule. The beam is the index of the point within its
//! ping, in file order: a point missing from a ping shifts the beam numbers after it, so with
//! dropped points `--bins across` bins more faithfully than `--bins beam`.
//!
//! # Writing
//! [`write_soundings`] writes the input's points back, byte for byte, in the same version and
//! point format, with the header copied (the point counts and counts by return recomputed) and
//! each point's classification set from its verdict ([`sounding_class`]): no point is removed;
//! every rejected point has the **withheld** bit set, every accepted one and every feature's
//! (a true return from an object on the seafloor: a possible hazard is never withheld) has it
//! cleared.
//!
//! | verdict      | formats 6-10 | formats 0-5 (5-bit class) |
//! |--------------|--------------|---------------------------|
//! | accepted     | 40 bathymetric point | 2 ground (40 does not fit in 5 bits) |
//! | noise below  | 7 low noise  | 7 |
//! | noise above  | 18 high noise | 18 |
//! | outlier      | 7 if below the surface, else 18 | same |
//! | invalid      | 7 low noise  | 7 |
//! | feature      | 43 submerged object | 1 unclassified (43 does not fit in 5 bits) |
//!
//! The core does not tell water-column noise from other noise above the seafloor: noise above
//! is 18.
//!
//! [`write_cells`] writes the cleaned cells as a new LAS 1.4 file of point format 6, one point per
//! cell, with the predictive sigma of z as a `sigma_z` extra-bytes attribute: kept cells are class
//! 40; completed (filled) and replaced cells are class 40 with the **synthetic** flag set, and the
//! user-data byte holds the cell class code (0 kept, 1 completed, 2 replaced, 3 empty; an empty
//! cell, which a successful fit never gives, is class 1, synthetic and withheld). Class 41
//! is not used for filled cells because ASPRS defines 41 as "water surface". GPS time is the
//! ping's GPS time when the input was LAS with the GPS-time rule, else the ping number.
//!
//! [`write_new_soundings`] writes soundings that did not come from a LAS file (a CSV input) as a
//! new LAS 1.4 format 6 file with the classes above, GPS time = ping number and the residual in
//! metres as a `residual_m` extra-bytes attribute.

use crate::Soundings;
use crate::Vertical;
use std::collections::HashMap;
use std::io::{self, BufReader, Read, Seek, SeekFrom, Write};
use swathclean_core::verdict::{CellClass, Flag};

/// ASPRS class 2, ground: accepted soundings in formats 0-5, where 40 does not fit.
pub const CLASS_GROUND: u8 = 2;
/// ASPRS class 7, low point (noise).
pub const CLASS_LOW_NOISE: u8 = 7;
/// ASPRS class 18, high noise.
pub const CLASS_HIGH_NOISE: u8 = 18;
/// ASPRS class 40, bathymetric point (formats 6-10 only).
pub const CLASS_BATHYMETRIC: u8 = 40;
/// ASPRS class 1, unclassified: empty cells, and a feature's soundings in formats 0-5, where
/// 43 does not fit.
pub const CLASS_UNCLASSIFIED: u8 = 1;

const SIGNATURE: &[u8; 4] = b"LASF";
/// The smallest usable scale factor of a coordinate, metres per count (a nanometre).
pub const MIN_SCALE: f64 = 1e-9;
/// The largest usable scale factor of a coordinate, metres per count (a kilometre).
pub const MAX_SCALE: f64 = 1e3;
/// The largest usable offset of a coordinate, metres (beyond any projected or geocentric
/// coordinate on Earth).
pub const MAX_OFFSET_M: f64 = 1e9;

/// Public header fields (byte offsets from the start of the file).
const H_VERSION_MAJOR: usize = 24;
const H_VERSION_MINOR: usize = 25;
const H_HEADER_SIZE: usize = 94;
const H_POINT_OFFSET: usize = 96;
const H_NUM_VLRS: usize = 100;
const H_POINT_FORMAT: usize = 104;
const H_RECORD_LENGTH: usize = 105;
const H_LEGACY_COUNT: usize = 107;
const H_LEGACY_RETURNS: usize = 111;
const H_SCALE: usize = 131;
const H_OFFSET: usize = 155;
const H_BOUNDS: usize = 179;
const H_COUNT64: usize = 247;
const H_RETURNS64: usize = 255;
/// Size of a variable-length record's header.
const VLR_HEADER: usize = 54;
/// The most VLR bytes read to find the CRS records.
const MAX_VLR_SCAN: u64 = 16 << 20;
/// Size of the LAS 1.4 public header, as written by this module.
const HEADER_14: usize = 375;

/// The public header size of LAS 1.`minor` (1.2: 227, 1.3: 235, 1.4: 375 bytes).
fn min_header_size(minor: u8) -> u64 {
    match minor {
        0..=2 => 227,
        3 => 235,
        _ => 375,
    }
}

/// The record length of point data format `format`, without extra bytes; `None` if LAS has no
/// such format.
pub fn base_record_length(format: u8) -> Option<u16> {
    Some(match format {
        0 => 20,
        1 => 28,
        2 => 26,
        3 => 34,
        4 => 57,
        5 => 63,
        6 => 30,
        7 => 36,
        8 => 38,
        9 => 59,
        10 => 67,
        _ => return None,
    })
}

/// Whether point data format `format` has a GPS time.
fn has_gps_time(format: u8) -> bool {
    !matches!(format, 0 | 2)
}

/// Why a LAS input could not be read. Each variant is one clear sentence for the user.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LasReadError {
    /// The file does not start with `LASF`.
    #[error("this is not a LAS file: it does not begin with the signature `LASF`")]
    NotLas,
    /// A version other than 1.2, 1.3 or 1.4.
    #[error("LAS version {major}.{minor} is not supported: this reader reads LAS 1.2, 1.3 and 1.4")]
    UnsupportedVersion {
        /// Major version.
        major: u8,
        /// Minor version.
        minor: u8,
    },
    /// The file ends inside the public header.
    #[error(
        "the LAS header is truncated: the file has {len} bytes, fewer than the {need} bytes of its {what}"
    )]
    TruncatedHeader {
        /// The file's length.
        len: u64,
        /// Bytes needed.
        need: u64,
        /// What needs them.
        what: String,
    },
    /// The header size field is smaller than the version's public header.
    #[error(
        "the header size field says {size} bytes, fewer than the {need} bytes of the LAS 1.{minor} public header"
    )]
    HeaderSizeTooSmall {
        /// The header size field.
        size: u16,
        /// The version's public header size.
        need: u64,
        /// Minor version.
        minor: u8,
    },
    /// The offset to the point data is inside the header or beyond the end of the file.
    #[error(
        "the offset to the point data ({offset}) must lie between the end of the header ({header_size}) and the end of the file ({len})"
    )]
    BadPointOffset {
        /// The offset field.
        offset: u32,
        /// The header size field.
        header_size: u16,
        /// The file's length.
        len: u64,
    },
    /// LAZ (compressed) point data.
    #[error(
        "the point data is compressed (LAZ, point format byte {0}): decompress it first, for example with `laszip`"
    )]
    Compressed(u8),
    /// A point data format beyond 10.
    #[error("point data format {0} is not supported: LAS defines formats 0 to 10")]
    UnsupportedFormat(u8),
    /// The record length is shorter than the point format needs.
    #[error(
        "the point record length is {length} bytes, too short for point data format {format}, which needs {need}"
    )]
    RecordTooShort {
        /// The record length field.
        length: u16,
        /// The point data format.
        format: u8,
        /// The format's record length.
        need: u16,
    },
    /// The header declares more points than the file holds.
    #[error(
        "the header declares {count} points of {length} bytes, more than the {available} bytes of point data in the file"
    )]
    TooManyPoints {
        /// The declared point count.
        count: u64,
        /// The record length.
        length: u16,
        /// Bytes from the point data offset to the end of the file.
        available: u64,
    },
    /// A scale factor of zero, not finite or absurd (outside `MIN_SCALE` to `MAX_SCALE`), or an
    /// offset not finite or beyond `MAX_OFFSET_M`.
    #[error(
        "the header's {axis} {what} is {value:?}, which is not a usable number (a scale factor from 1e-9 to 1000 m, an offset within 1e9 m)"
    )]
    BadTransform {
        /// `x`, `y` or `z`.
        axis: &'static str,
        /// `scale factor` or `offset`.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// The header declares no points.
    #[error("the LAS file holds no points")]
    NoPoints,
    /// The points do not fit in memory.
    #[error("its {points} points (the header's point count) do not fit in memory for {what}")]
    Memory {
        /// The declared point count.
        points: u64,
        /// The buffer that could not be allocated, as the user reads it ("the ping numbers").
        what: &'static str,
        /// What could not be allocated.
        #[source]
        source: crate::SoundingsAllocError,
    },
    /// Reading failed.
    #[error("reading the LAS file failed: {0}")]
    Io(#[from] io::Error),
}

/// How ping and beam numbers were derived from a LAS file (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PingRule {
    /// One ping per distinct GPS time.
    GpsTime,
    /// Pings cut after "edge of flight line" flags and at changes of the scan direction flag.
    ScanFlags,
    /// One ping per run of equal point source id.
    PointSourceId,
    /// The whole file is one ping (no attribute separates the points).
    Single,
}

impl PingRule {
    /// One sentence for the user naming the rule.
    pub fn describe(self) -> &'static str {
        match self {
            Self::GpsTime => {
                "LAS pings: one ping per distinct GPS time, beams numbered in file order"
            }
            Self::ScanFlags => {
                "LAS pings: cut at the edge-of-flight-line and scan-direction flags (GPS time absent or not separating), beams numbered in file order"
            }
            Self::PointSourceId => {
                "LAS pings: one ping per run of equal point source id (GPS time and scan flags absent or not separating), beams numbered in file order"
            }
            Self::Single => {
                "LAS pings: no GPS time, scan flag or point source id separates the points, so the whole file is one ping, beams numbered in file order"
            }
        }
    }
}

/// The public header of a LAS file read by [`read`], as needed to write its points back.
#[derive(Debug, Clone, PartialEq)]
pub struct LasHeader {
    /// Major and minor version.
    pub version: (u8, u8),
    /// Size of the public header, bytes.
    pub header_size: u16,
    /// Offset of the first point record from the start of the file.
    pub point_offset: u32,
    /// Point data format, 0 to 10.
    pub point_format: u8,
    /// Point record length, bytes (at least the format's, more with extra bytes).
    pub record_length: u16,
    /// Number of point records.
    pub point_count: u64,
    /// Scale factors x, y, z.
    pub scale: [f64; 3],
    /// Offsets x, y, z.
    pub offset: [f64; 3],
    /// The global encoding field.
    pub global_encoding: u16,
    /// Point counts by return number 1 to 15, as found in the records.
    returns: [u64; 15],
    /// The public header's bytes.
    raw: Vec<u8>,
    /// The coordinate reference system VLRs (`LASF_Projection`), raw, and their number.
    crs_vlrs: (Vec<u8>, u32),
    /// Length of the file when read.
    file_len: u64,
}

/// A LAS file read as soundings.
#[derive(Debug, Clone)]
pub struct LasInput {
    /// The soundings (z elevation, positive up), ping and beam derived by `ping_rule`.
    pub soundings: Soundings,
    /// The header, to write the points back.
    pub header: LasHeader,
    /// How pings and beams were derived.
    pub ping_rule: PingRule,
    /// Under [`PingRule::GpsTime`], the GPS time of each ping by ping number; else empty.
    pub ping_gps_time: Vec<f64>,
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    let mut a = [0; 2];
    a.copy_from_slice(&b[at..at + 2]);
    u16::from_le_bytes(a)
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut a = [0; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    let mut a = [0; 4];
    a.copy_from_slice(&b[at..at + 4]);
    i32::from_le_bytes(a)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_bits(u64_at(b, at))
}

fn put(b: &mut [u8], at: usize, bytes: &[u8]) {
    b[at..at + bytes.len()].copy_from_slice(bytes);
}

/// Checks and decodes the public header in `head` (the first bytes of a file of `len` bytes,
/// at least `min(len, 375)` of them).
fn parse_header(head: &[u8], len: u64) -> Result<LasHeader, LasReadError> {
    if head.len() < 4 || &head[..4] != SIGNATURE {
        return Err(LasReadError::NotLas);
    }
    let truncated = |need: u64, what: String| LasReadError::TruncatedHeader { len, need, what };
    if head.len() <= H_VERSION_MINOR {
        return Err(truncated(227, "LAS public header".into()));
    }
    let (major, minor) = (head[H_VERSION_MAJOR], head[H_VERSION_MINOR]);
    if major != 1 || !(2..=4).contains(&minor) {
        return Err(LasReadError::UnsupportedVersion { major, minor });
    }
    let need = min_header_size(minor);
    if len < need || (head.len() as u64) < need {
        return Err(truncated(need, format!("LAS 1.{minor} public header")));
    }
    let header_size = u16_at(head, H_HEADER_SIZE);
    if u64::from(header_size) < need {
        return Err(LasReadError::HeaderSizeTooSmall {
            size: header_size,
            need,
            minor,
        });
    }
    if u64::from(header_size) > len {
        return Err(truncated(
            u64::from(header_size),
            "header (header size field)".into(),
        ));
    }
    let point_offset = u32_at(head, H_POINT_OFFSET);
    if point_offset < u32::from(header_size) || u64::from(point_offset) > len {
        return Err(LasReadError::BadPointOffset {
            offset: point_offset,
            header_size,
            len,
        });
    }
    let format_byte = head[H_POINT_FORMAT];
    if format_byte & 0xC0 != 0 {
        return Err(LasReadError::Compressed(format_byte));
    }
    let point_format = format_byte;
    let base =
        base_record_length(point_format).ok_or(LasReadError::UnsupportedFormat(point_format))?;
    let record_length = u16_at(head, H_RECORD_LENGTH);
    if record_length < base {
        return Err(LasReadError::RecordTooShort {
            length: record_length,
            format: point_format,
            need: base,
        });
    }
    let legacy = u64::from(u32_at(head, H_LEGACY_COUNT));
    let count64 = if minor >= 4 {
        u64_at(head, H_COUNT64)
    } else {
        0
    };
    let point_count = if count64 > 0 { count64 } else { legacy };
    let mut scale = [0.0; 3];
    let mut offset = [0.0; 3];
    for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
        scale[k] = f64_at(head, H_SCALE + 8 * k);
        offset[k] = f64_at(head, H_OFFSET + 8 * k);
        if !(MIN_SCALE..=MAX_SCALE).contains(&scale[k].abs()) {
            return Err(LasReadError::BadTransform {
                axis,
                what: "scale factor",
                value: scale[k],
            });
        }
        if !offset[k].is_finite() || offset[k].abs() > MAX_OFFSET_M {
            return Err(LasReadError::BadTransform {
                axis,
                what: "offset",
                value: offset[k],
            });
        }
    }
    if point_count == 0 {
        return Err(LasReadError::NoPoints);
    }
    let available = len - u64::from(point_offset);
    if point_count
        .checked_mul(u64::from(record_length))
        .is_none_or(|bytes| bytes > available)
    {
        return Err(LasReadError::TooManyPoints {
            count: point_count,
            length: record_length,
            available,
        });
    }
    Ok(LasHeader {
        version: (major, minor),
        header_size,
        point_offset,
        point_format,
        record_length,
        point_count,
        scale,
        offset,
        global_encoding: u16_at(head, 6),
        returns: [0; 15],
        raw: Vec::new(),
        crs_vlrs: (Vec::new(), 0),
        file_len: len,
    })
}

/// The `LASF_Projection` VLRs among the VLRs in `vlrs` (the bytes between the header and the
/// point data), raw, and their number. Malformed VLRs end the walk; nothing is an error.
fn crs_vlrs(vlrs: &[u8], declared: u32) -> (Vec<u8>, u32) {
    let mut out = Vec::new();
    let mut n = 0;
    let mut at = 0usize;
    for _ in 0..declared {
        if at + VLR_HEADER > vlrs.len() {
            break;
        }
        let body = usize::from(u16_at(vlrs, at + 20));
        let end = at + VLR_HEADER + body;
        if end > vlrs.len() {
            break;
        }
        if vlrs[at + 2..at + 18].starts_with(b"LASF_Projection") {
            out.extend_from_slice(&vlrs[at..end]);
            n += 1;
        }
        at = end;
    }
    (out, n)
}

/// The attributes of one point that the ping rules look at.
struct PingKeys {
    gps_time: Vec<f64>,
    /// Bit 0: scan direction flag; bit 1: edge of flight line.
    scan: Vec<u8>,
    source: Vec<u16>,
}

/// An empty buffer with room for `n` elements, one per point of a file of `n` points (or fewer:
/// one per ping), allocated fallibly; `what` names it in the error.
fn column<T>(n: usize, what: &'static str) -> Result<Vec<T>, LasReadError> {
    crate::try_with_capacity(n).map_err(|source| LasReadError::Memory {
        points: n as u64,
        what,
        source,
    })
}

/// Ping numbers (ordinals from 0) by first appearance of `key`, and their number; `n` keys.
fn ordinals<K: std::hash::Hash + Eq>(
    keys: impl Iterator<Item = K>,
    n: usize,
) -> Result<(Vec<u64>, usize), LasReadError> {
    let mut seen: HashMap<K, u64> = HashMap::new();
    let mut ping = column(n, "the ping numbers")?;
    for k in keys {
        let next = seen.len() as u64;
        if !seen.contains_key(&k) {
            // As many distinct keys as points, at worst: grown fallibly too.
            seen.try_reserve(1).map_err(|_| LasReadError::Memory {
                points: n as u64,
                what: "the distinct GPS times",
                source: crate::SoundingsAllocError {
                    soundings: n,
                    bytes: (next + 1).saturating_mul(2 * std::mem::size_of::<(K, u64)>() as u64),
                },
            })?;
        }
        ping.push(*seen.entry(k).or_insert(next));
    }
    Ok((ping, seen.len()))
}

/// Whether `n_pings` pings separate `n` points (see the module documentation).
fn separates(n_pings: usize, n: usize) -> bool {
    n <= 1 || (n_pings >= 2 && 2 * n_pings <= n)
}

/// Derives ping numbers by the first rule that separates the `n` points.
fn assign_pings(keys: &PingKeys, n: usize) -> Result<(PingRule, Vec<u64>, Vec<f64>), LasReadError> {
    if keys.gps_time.len() == n {
        // -0.0 and 0.0 are one time.
        let (ping, n_pings) = ordinals(keys.gps_time.iter().map(|t| (t + 0.0).to_bits()), n)?;
        if separates(n_pings, n) {
            let mut times = column(n_pings, "the GPS time of each ping")?;
            times.resize(n_pings, 0.0);
            for (&p, &t) in ping.iter().zip(&keys.gps_time) {
                times[p as usize] = t;
            }
            return Ok((PingRule::GpsTime, ping, times));
        }
    }
    let mut ping = column(n, "the ping numbers")?;
    let mut current = 0u64;
    for (k, &s) in keys.scan.iter().enumerate() {
        if k > 0 {
            let prev = keys.scan[k - 1];
            if prev & 2 != 0 || (prev ^ s) & 1 != 0 {
                current += 1;
            }
        }
        ping.push(current);
    }
    if separates(current as usize + 1, n) {
        return Ok((PingRule::ScanFlags, ping, Vec::new()));
    }
    ping.clear();
    current = 0;
    for (k, &s) in keys.source.iter().enumerate() {
        if k > 0 && keys.source[k - 1] != s {
            current += 1;
        }
        ping.push(current);
    }
    if separates(current as usize + 1, n) {
        return Ok((PingRule::PointSourceId, ping, Vec::new()));
    }
    // The buffer holds `n` already: filled with zeros in place.
    ping.clear();
    ping.resize(n, 0);
    Ok((PingRule::Single, ping, Vec::new()))
}

/// Beam numbers: the index of each point within its ping, in file order.
fn beams(ping: &[u64]) -> Result<Vec<u32>, LasReadError> {
    let n_pings = ping.iter().max().map_or(0, |&m| {
        usize::try_from(m).unwrap_or(usize::MAX).saturating_add(1)
    });
    let mut next = column(n_pings, "the beam count of each ping")?;
    next.resize(n_pings, 0u32);
    let mut beam = column(ping.len(), "the beam numbers")?;
    beam.extend(ping.iter().map(|&p| {
        let b = next[p as usize];
        next[p as usize] = b.saturating_add(1);
        b
    }));
    Ok(beam)
}

/// The world coordinate of a stored integer: `raw * scale + offset`, computed as `raw / n`
/// when the scale is `1 / n` for a whole `n` (0.01, 0.001), so that -20057 at 1 mm reads as
/// -20.057 rather than -20.057000000000002.
fn world(raw: i32, scale: f64, offset: f64) -> f64 {
    let inv = 1.0 / scale;
    let n = inv.round();
    if n >= 1.0 && (inv - n).abs() <= 1e-9 * n {
        f64::from(raw) / n + offset
    } else {
        f64::from(raw) * scale + offset
    }
}

/// Reads a LAS 1.2, 1.3 or 1.4 file as soundings.
pub fn read(mut r: impl Read + Seek) -> Result<LasInput, LasReadError> {
    let len = r.seek(SeekFrom::End(0))?;
    r.seek(SeekFrom::Start(0))?;
    let mut head = vec![0u8; len.min(HEADER_14 as u64) as usize];
    r.read_exact(&mut head)?;
    let mut header = parse_header(&head, len)?;
    // The whole public header (up to 64 KiB) and the VLRs, at most `MAX_VLR_SCAN` of them
    // (both checked against the file above).
    let hs = usize::from(header.header_size);
    let vlr_len = (u64::from(header.point_offset) - hs as u64).min(MAX_VLR_SCAN);
    let mut raw = vec![0u8; hs + vlr_len as usize];
    r.seek(SeekFrom::Start(0))?;
    r.read_exact(&mut raw)?;
    header.crs_vlrs = crs_vlrs(&raw[hs..], u32_at(&raw, H_NUM_VLRS));
    raw.truncate(hs);
    header.raw = raw;

    // `parse_header` checked count * record length against the file size, so these
    // allocations are bounded by the file; a large file may still not fit in memory, so they
    // are fallible.
    let points = header.point_count;
    let n = usize::try_from(points).unwrap_or(usize::MAX);
    let fmt = header.point_format;
    let gps = has_gps_time(fmt);
    let memory = |what| {
        move |source| LasReadError::Memory {
            points,
            what,
            source,
        }
    };
    let mut across = crate::try_with_capacity(n).map_err(memory("the across-track distances"))?;
    across.resize(n, None);
    let mut s = Soundings {
        vertical: Vertical::Elevation,
        ping: Vec::new(),
        beam: Vec::new(),
        xyz: crate::try_with_capacity(n).map_err(memory("the coordinates"))?,
        across,
        intensity: crate::try_with_capacity(n).map_err(memory("the intensities"))?,
    };
    let mut keys = PingKeys {
        gps_time: crate::try_with_capacity(if gps { n } else { 0 })
            .map_err(memory("the GPS times"))?,
        scan: crate::try_with_capacity(n).map_err(memory("the scan flags"))?,
        source: crate::try_with_capacity(n).map_err(memory("the point source ids"))?,
    };
    let mut rec = vec![0u8; usize::from(header.record_length)];
    let mut input = BufReader::with_capacity(1 << 16, r);
    for _ in 0..n {
        input.read_exact(&mut rec)?;
        let raw = [i32_at(&rec, 0), i32_at(&rec, 4), i32_at(&rec, 8)];
        s.xyz.push(std::array::from_fn(|k| {
            world(raw[k], header.scale[k], header.offset[k])
        }));
        s.intensity.push(f64::from(u16_at(&rec, 12)));
        let (ret, flags, source, time_at) = if fmt < 6 {
            (rec[14] & 0x07, rec[14], u16_at(&rec, 18), 20)
        } else {
            (rec[14] & 0x0F, rec[15], u16_at(&rec, 20), 22)
        };
        if (1..=15).contains(&ret) {
            header.returns[usize::from(ret - 1)] += 1;
        }
        keys.scan.push((flags >> 6) & 1 | ((flags >> 7) & 1) << 1);
        keys.source.push(source);
        if gps {
            keys.gps_time.push(f64_at(&rec, time_at));
        }
    }
    let (ping_rule, ping, ping_gps_time) = assign_pings(&keys, n)?;
    s.beam = beams(&ping)?;
    s.ping = ping;
    Ok(LasInput {
        soundings: s,
        header,
        ping_rule,
        ping_gps_time,
    })
}

/// The LAS classification of a sounding's verdict in point data format `point_format` (see the
/// table in the module documentation). `residual_m` is the signed residual (positive above).
pub fn sounding_class(flag: Flag, residual_m: f64, point_format: u8) -> u8 {
    match flag {
        Flag::Accepted if point_format < 6 => CLASS_GROUND,
        Flag::Feature if point_format < 6 => CLASS_UNCLASSIFIED,
        _ => flag.las_class(residual_m),
    }
}

/// Sets the classification and the withheld bit of one point record.
fn patch_record(rec: &mut [u8], point_format: u8, class: u8, withheld: bool) {
    if point_format < 6 {
        // Bits 0-4 class, 5 synthetic, 6 key-point, 7 withheld.
        rec[15] = (rec[15] & 0x60) | (class & 0x1F) | if withheld { 0x80 } else { 0 };
    } else {
        // Classification flags: bit 0 synthetic, 1 key-point, 2 withheld, 3 overlap.
        rec[15] = (rec[15] & !0x04) | if withheld { 0x04 } else { 0 };
        rec[16] = class;
    }
}

/// Writes the point counts into a copy of a public header.
fn patch_counts(raw: &mut [u8], minor: u8, point_format: u8, count: u64, returns: &[u64; 15]) {
    let legacy = (point_format < 6 || minor < 4) && count <= u64::from(u32::MAX);
    let clamp = |v: u64| u32::try_from(v).unwrap_or(u32::MAX);
    put(
        raw,
        H_LEGACY_COUNT,
        &(if legacy { clamp(count) } else { 0 }).to_le_bytes(),
    );
    for (k, &r) in returns.iter().take(5).enumerate() {
        let v = if legacy { clamp(r) } else { 0 };
        put(raw, H_LEGACY_RETURNS + 4 * k, &v.to_le_bytes());
    }
    if minor >= 4 {
        put(raw, H_COUNT64, &count.to_le_bytes());
        for (k, &r) in returns.iter().enumerate() {
            put(raw, H_RETURNS64 + 8 * k, &r.to_le_bytes());
        }
    }
}

fn changed() -> io::Error {
    io::Error::other("the input LAS file changed since it was read")
}

/// Writes the points of the LAS file `input` (read by [`read`] into `header`) back to `out` with
/// their classification and withheld bit set from `verdicts` (flag and signed residual in
/// metres per point, in file order). Everything else is copied: VLRs, the points' other fields,
/// and whatever follows the points (waveform data, extended VLRs).
pub fn write_soundings(
    input: impl Read + Seek,
    header: &LasHeader,
    mut out: impl Write,
    verdicts: &[(Flag, f64)],
) -> io::Result<()> {
    if verdicts.len() as u64 != header.point_count {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{} verdicts for {} points",
                verdicts.len(),
                header.point_count
            ),
        ));
    }
    let mut input = BufReader::with_capacity(1 << 16, input);
    if input.seek(SeekFrom::End(0))? != header.file_len {
        return Err(changed());
    }
    input.seek(SeekFrom::Start(0))?;
    let mut raw = vec![0u8; header.raw.len()];
    input.read_exact(&mut raw)?;
    if raw != header.raw {
        return Err(changed());
    }
    patch_counts(
        &mut raw,
        header.version.1,
        header.point_format,
        header.point_count,
        &header.returns,
    );
    out.write_all(&raw)?;
    let vlr_bytes = u64::from(header.point_offset) - u64::from(header.header_size);
    if io::copy(&mut (&mut input).take(vlr_bytes), &mut out)? != vlr_bytes {
        return Err(changed());
    }
    let mut rec = vec![0u8; usize::from(header.record_length)];
    for &(flag, residual_m) in verdicts {
        input.read_exact(&mut rec)?;
        patch_record(
            &mut rec,
            header.point_format,
            sounding_class(flag, residual_m, header.point_format),
            flag.is_withheld(),
        );
        out.write_all(&rec)?;
    }
    io::copy(&mut input, &mut out)?;
    Ok(())
}

/// One point of a LAS 1.4 format 6 file created by this module.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NewPoint {
    /// World position, elevation positive up.
    pub xyz: [f64; 3],
    /// ASPRS classification.
    pub class: u8,
    /// The synthetic flag (not directly observed).
    pub synthetic: bool,
    /// The withheld flag (rejected).
    pub withheld: bool,
    /// GPS time.
    pub gps_time: f64,
    /// Intensity.
    pub intensity: u16,
    /// The user-data byte.
    pub user_data: u8,
    /// The value of the file's extra-bytes attribute, if it has one.
    pub extra: f32,
}

/// Day of the year (1-based) and year of the current date, for the header.
fn today() -> (u16, u16) {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let mut days = secs / 86_400;
    let mut year = 1970u64;
    loop {
        let leap =
            (year.is_multiple_of(4) && !year.is_multiple_of(100)) || year.is_multiple_of(400);
        let len = if leap { 366 } else { 365 };
        if days < len {
            break;
        }
        days -= len;
        year += 1;
    }
    (days as u16 + 1, year.min(u64::from(u16::MAX)) as u16)
}

/// Scale and offset for one axis: the offset at the centre of the finite values, the finest
/// scale from 1 mm up that keeps them within the 32-bit range.
fn transform(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && v.abs() < 1e15) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.001, 0.0);
    }
    let offset = (0.5 * (lo + hi)).round();
    let half = (hi - offset).max(offset - lo);
    let mut scale = 0.001;
    while half / scale > 2.0e9 {
        scale *= 10.0;
    }
    (scale, offset)
}

/// Coordinates quantised to more than this many steps of the scale from the offset do not fit:
/// the scale is coarsened (a margin below `i32::MAX`, 2 147 483 647).
const MAX_STEPS: f64 = 2.0e9;

/// The fixed part of a new LAS 1.4 format 6 file: its VLRs (the CRS ones of a LAS input and
/// the extra-bytes one), record length, offset to the points and global encoding.
struct NewLayout {
    vlrs: Vec<u8>,
    n_vlrs: u32,
    record_length: usize,
    point_offset: u32,
    encoding: u16,
    extra: bool,
}

impl NewLayout {
    fn new(extra: Option<(&str, &str)>, like: Option<&LasHeader>) -> io::Result<Self> {
        let (crs, n_crs) = like.map_or((&[][..], 0), |h| (&h.crs_vlrs.0[..], h.crs_vlrs.1));
        // WKT CRS (bit 4), as format 6 asks, unless the CRS copied from the input is GeoTIFF
        // keys.
        let geotiff = n_crs > 0 && like.is_some_and(|h| h.global_encoding & 0x10 == 0);
        let mut vlrs = crs.to_vec();
        if let Some((name, description)) = extra {
            let mut v = vec![0u8; VLR_HEADER + 192];
            put(&mut v, 2, b"LASF_Spec");
            put(&mut v, 18, &4u16.to_le_bytes());
            put(&mut v, 20, &192u16.to_le_bytes());
            put(&mut v, 22, b"Extra bytes");
            let d = VLR_HEADER;
            v[d + 2] = 9; // f32
            let name = &name.as_bytes()[..name.len().min(31)];
            put(&mut v, d + 4, name);
            let description = &description.as_bytes()[..description.len().min(31)];
            put(&mut v, d + 160, description);
            vlrs.extend_from_slice(&v);
        }
        let point_offset = u32::try_from(HEADER_14 + vlrs.len())
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "VLRs too long"))?;
        // Global encoding: the input's GPS time type (bit 0), and the CRS kind.
        let time_type = like.map_or(0, |h| h.global_encoding & 1);
        Ok(NewLayout {
            vlrs,
            n_vlrs: n_crs + u32::from(extra.is_some()),
            record_length: 30 + if extra.is_some() { 4 } else { 0 },
            point_offset,
            encoding: time_type | if geotiff { 0 } else { 0x10 },
            extra: extra.is_some(),
        })
    }

    /// The public header of a file of `count` points quantised by `tf` (scale, offset per
    /// axis), whose quantised coordinates span `bounds` (lowest, highest; `None` without
    /// points).
    fn header(
        &self,
        tf: &[(f64, f64); 3],
        count: u64,
        bounds: Option<([i32; 3], [i32; 3])>,
    ) -> Vec<u8> {
        let mut h = vec![0u8; HEADER_14];
        put(&mut h, 0, SIGNATURE);
        put(&mut h, 6, &self.encoding.to_le_bytes());
        h[H_VERSION_MAJOR] = 1;
        h[H_VERSION_MINOR] = 4;
        put(&mut h, 26, b"swathclean");
        put(
            &mut h,
            58,
            format!("swathclean {}", env!("CARGO_PKG_VERSION")).as_bytes(),
        );
        let (day, year) = today();
        put(&mut h, 90, &day.to_le_bytes());
        put(&mut h, 92, &year.to_le_bytes());
        put(&mut h, H_HEADER_SIZE, &(HEADER_14 as u16).to_le_bytes());
        put(&mut h, H_POINT_OFFSET, &self.point_offset.to_le_bytes());
        put(&mut h, H_NUM_VLRS, &self.n_vlrs.to_le_bytes());
        h[H_POINT_FORMAT] = 6;
        put(
            &mut h,
            H_RECORD_LENGTH,
            &(self.record_length as u16).to_le_bytes(),
        );
        for k in 0..3 {
            put(&mut h, H_SCALE + 8 * k, &tf[k].0.to_le_bytes());
            put(&mut h, H_OFFSET + 8 * k, &tf[k].1.to_le_bytes());
            let (lo, hi) = bounds.map_or((0.0, 0.0), |(lo, hi)| {
                let world = |q: i32| f64::from(q) * tf[k].0 + tf[k].1;
                (world(lo[k]), world(hi[k]))
            });
            put(&mut h, H_BOUNDS + 16 * k, &hi.to_le_bytes());
            put(&mut h, H_BOUNDS + 16 * k + 8, &lo.to_le_bytes());
        }
        let mut returns = [0u64; 15];
        returns[0] = count;
        patch_counts(&mut h, 4, 6, count, &returns);
        h
    }

    /// Fills the record `rec` with the point `p` at the quantised coordinates `q`.
    fn record(&self, rec: &mut [u8], p: &NewPoint, q: [i32; 3]) {
        for (k, q) in q.iter().enumerate() {
            put(rec, 4 * k, &q.to_le_bytes());
        }
        put(rec, 12, &p.intensity.to_le_bytes());
        rec[14] = 0x11; // return 1 of 1
        rec[15] = u8::from(p.synthetic) | if p.withheld { 0x04 } else { 0 };
        rec[16] = p.class;
        rec[17] = p.user_data;
        put(rec, 22, &p.gps_time.to_le_bytes());
        if self.extra {
            put(rec, 30, &p.extra.to_le_bytes());
        }
    }
}

/// `v` quantised by `scale` and `offset`, unrounded (NaN for a non-finite `v`).
fn steps(v: f64, scale: f64, offset: f64) -> f64 {
    ((v - offset) / scale).round()
}

/// A quantised value as stored: NaN as 0 (the offset), out-of-range ones clamped.
fn stored(q: f64) -> i32 {
    if q.is_nan() {
        0
    } else {
        q.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

/// Writes `points` as a new LAS 1.4 file of point data format 6 (with one `f32` extra-bytes
/// attribute named `extra.0`, described by `extra.1`, if `extra` is given). The CRS VLRs of
/// `like` (a LAS input) are copied. Scale and offset are chosen from the points that are not
/// withheld (all points if every one is), at 1 mm where the extent allows; non-finite
/// coordinates are written as the offset and out-of-range ones clamped. [`NewLasStream`]
/// writes the same file point by point, without holding the points.
pub fn write_new(
    mut out: impl Write,
    points: &[NewPoint],
    extra: Option<(&str, &str)>,
    like: Option<&LasHeader>,
) -> io::Result<()> {
    let layout = NewLayout::new(extra, like)?;
    let kept = || points.iter().filter(|p| !p.withheld);
    let any_kept = kept().next().is_some();
    let tf: [(f64, f64); 3] = std::array::from_fn(|k| {
        if any_kept {
            transform(kept().map(|p| p.xyz[k]))
        } else {
            transform(points.iter().map(|p| p.xyz[k]))
        }
    });
    let quantise = |p: &NewPoint| -> [i32; 3] {
        std::array::from_fn(|k| stored(steps(p.xyz[k], tf[k].0, tf[k].1)))
    };
    let mut lo = [i32::MAX; 3];
    let mut hi = [i32::MIN; 3];
    for p in points {
        let q = quantise(p);
        for k in 0..3 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    let bounds = (!points.is_empty()).then_some((lo, hi));
    out.write_all(&layout.header(&tf, points.len() as u64, bounds))?;
    out.write_all(&layout.vlrs)?;
    let mut rec = vec![0u8; layout.record_length];
    for p in points {
        layout.record(&mut rec, p, quantise(p));
        out.write_all(&rec)?;
    }
    Ok(())
}

/// The finest scale [`NewLasStream`] starts from, metres (1 mm, as [`write_new`]'s finest).
pub const STREAM_SCALE: f64 = 0.001;

/// Bytes of point records re-read at a time when [`NewLasStream`] coarsens its scale.
const RESCALE_CHUNK: usize = 64 * 1024;

/// A new LAS 1.4 format 6 file written point by point, as [`write_new`] writes it from a
/// slice, holding no point: each record is quantised and written as it comes, and the header's
/// point count and bounds are written at [`finish`](Self::finish) by seeking back to the start.
/// A survey of any size is written with the memory of one buffer.
///
/// The offset is the caller's, given before the first point (a sonar file's local frame is
/// around its first ping, so 0); the scale starts at [`STREAM_SCALE`] and, when a point that is
/// not withheld is more than 2e9 steps from the offset, becomes ten times coarser on that axis
/// (as many times as it takes), the records already written re-read and re-quantised in place,
/// a chunk at a time (their coordinates then rounded twice: at most 0.55 of the new scale off,
/// not 0.5). A withheld point, or one beyond 1e15, never coarsens the scale: it is clamped, as
/// [`write_new`] clamps what its scale does not cover; a non-finite coordinate is written as the
/// offset.
pub struct NewLasStream<F: Read + Write + Seek> {
    out: io::BufWriter<F>,
    layout: NewLayout,
    tf: [(f64, f64); 3],
    lo: [i32; 3],
    hi: [i32; 3],
    count: u64,
    rescales: u32,
    rec: Vec<u8>,
}

impl<F: Read + Write + Seek> NewLasStream<F> {
    /// Starts the file in `out` (written from its current position, which must be its start):
    /// the header, with no point yet, and the VLRs (the extra-bytes attribute `extra`, the CRS
    /// ones of `like`), quantised around `offset` (x, y, z).
    pub fn new(
        out: F,
        extra: Option<(&str, &str)>,
        like: Option<&LasHeader>,
        offset: [f64; 3],
    ) -> io::Result<Self> {
        let layout = NewLayout::new(extra, like)?;
        let tf = offset.map(|o| (STREAM_SCALE, if o.is_finite() { o } else { 0.0 }));
        let mut out = io::BufWriter::with_capacity(1 << 16, out);
        out.write_all(&layout.header(&tf, 0, None))?;
        out.write_all(&layout.vlrs)?;
        let rec = vec![0u8; layout.record_length];
        Ok(NewLasStream {
            out,
            layout,
            tf,
            lo: [i32::MAX; 3],
            hi: [i32::MIN; 3],
            count: 0,
            rescales: 0,
            rec,
        })
    }

    /// Points written so far.
    pub fn len(&self) -> u64 {
        self.count
    }

    /// Whether no point was written yet.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The scale of each axis now, metres.
    pub fn scale(&self) -> [f64; 3] {
        self.tf.map(|(s, _)| s)
    }

    /// How many times the records written were re-quantised to a coarser scale.
    pub fn rescales(&self) -> u32 {
        self.rescales
    }

    /// Writes one point.
    pub fn push(&mut self, p: &NewPoint) -> io::Result<()> {
        if !p.withheld {
            let mut factor = [1i32; 3];
            for ((f, &v), &(scale, offset)) in factor.iter_mut().zip(&p.xyz).zip(&self.tf) {
                if !v.is_finite() || v.abs() >= 1e15 {
                    continue;
                }
                let mut scale = scale;
                while ((v - offset) / scale).abs() > MAX_STEPS && *f < 1_000_000_000 {
                    scale *= 10.0;
                    *f *= 10;
                }
            }
            if factor != [1; 3] {
                self.rescale(factor)?;
            }
        }
        let q: [i32; 3] =
            std::array::from_fn(|k| stored(steps(p.xyz[k], self.tf[k].0, self.tf[k].1)));
        for ((lo, hi), q) in self.lo.iter_mut().zip(&mut self.hi).zip(q) {
            *lo = (*lo).min(q);
            *hi = (*hi).max(q);
        }
        self.layout.record(&mut self.rec, p, q);
        self.out.write_all(&self.rec)?;
        self.count += 1;
        Ok(())
    }

    /// Makes each axis's scale `factor` times coarser: every record written is re-read and its
    /// coordinates divided (rounded), a chunk at a time.
    fn rescale(&mut self, factor: [i32; 3]) -> io::Result<()> {
        let divide = |q: i32, k: usize| (f64::from(q) / f64::from(factor[k])).round() as i32;
        self.out.flush()?;
        let f = self.out.get_mut();
        let end = f.stream_position()?;
        let rl = self.layout.record_length;
        let mut buf = vec![0u8; (RESCALE_CHUNK / rl).max(1) * rl];
        let mut at = u64::from(self.layout.point_offset);
        while at < end {
            let n = usize::try_from(end - at).map_or(buf.len(), |left| left.min(buf.len()));
            let chunk = &mut buf[..n];
            f.seek(SeekFrom::Start(at))?;
            f.read_exact(chunk)?;
            for rec in chunk.chunks_exact_mut(rl) {
                for k in 0..3 {
                    let q = divide(i32_at(rec, 4 * k), k);
                    put(rec, 4 * k, &q.to_le_bytes());
                }
            }
            f.seek(SeekFrom::Start(at))?;
            f.write_all(chunk)?;
            at += n as u64;
        }
        f.seek(SeekFrom::Start(end))?;
        for (k, tf) in self.tf.iter_mut().enumerate() {
            tf.0 *= f64::from(factor[k]);
            if self.count > 0 {
                self.lo[k] = divide(self.lo[k], k);
                self.hi[k] = divide(self.hi[k], k);
            }
        }
        self.rescales += 1;
        Ok(())
    }

    /// Writes the header's point count, bounds and scale over the one written first, and
    /// returns the file, flushed, positioned at its end.
    pub fn finish(mut self) -> io::Result<F> {
        let bounds = (self.count > 0).then_some((self.lo, self.hi));
        let header = self.layout.header(&self.tf, self.count, bounds);
        self.out.flush()?;
        let mut f = self
            .out
            .into_inner()
            .map_err(io::IntoInnerError::into_error)?;
        let end = f.stream_position()?;
        f.seek(SeekFrom::Start(0))?;
        f.write_all(&header)?;
        f.seek(SeekFrom::Start(end))?;
        f.flush()?;
        Ok(f)
    }
}

/// One cleaned cell for [`write_cells`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LasCell {
    /// GPS time of the cell's ping (or its ping number).
    pub gps_time: f64,
    /// Cleaned world position, elevation positive up.
    pub xyz: [f64; 3],
    /// Predictive sigma of z, metres.
    pub sigma_z: f64,
    /// The cell's class.
    pub class: CellClass,
}

/// The LAS point of a cleaned cell (see the module documentation).
pub fn cell_point(c: &LasCell) -> NewPoint {
    let (class, synthetic, withheld) = match c.class {
        CellClass::Kept => (CLASS_BATHYMETRIC, false, false),
        CellClass::Completed | CellClass::Replaced => (CLASS_BATHYMETRIC, true, false),
        CellClass::Empty => (CLASS_UNCLASSIFIED, true, true),
    };
    NewPoint {
        xyz: c.xyz,
        class,
        synthetic,
        withheld,
        gps_time: c.gps_time,
        intensity: 0,
        user_data: c.class as u8,
        extra: c.sigma_z as f32,
    }
}

/// The extra-bytes attribute of [`write_cells`]' files: name and description.
pub const CELLS_EXTRA: (&str, &str) = ("sigma_z", "predictive sigma of z, m");

/// The extra-bytes attribute of [`write_new_soundings`]' files: name and description.
pub const SOUNDINGS_EXTRA: (&str, &str) = ("residual_m", "signed residual, m (+ above)");

/// Writes cleaned cells as a new LAS 1.4 format 6 file, one point per cell, with `sigma_z` as an
/// extra-bytes attribute; `like` is the LAS input, if any, whose CRS is copied. A stream of
/// cells is written with [`NewLasStream`], [`CELLS_EXTRA`] and [`cell_point`].
pub fn write_cells(
    out: impl Write,
    cells: impl Iterator<Item = LasCell>,
    like: Option<&LasHeader>,
) -> io::Result<()> {
    let points: Vec<NewPoint> = cells.map(|c| cell_point(&c)).collect();
    write_new(out, &points, Some(CELLS_EXTRA), like)
}

/// The LAS point of a sounding that did not come from a LAS file: its ping number (as GPS
/// time), position (elevation positive up) and verdict (flag and signed residual in metres).
pub fn new_sounding_point(ping: u64, xyz: [f64; 3], flag: Flag, residual_m: f64) -> NewPoint {
    NewPoint {
        xyz,
        class: sounding_class(flag, residual_m, 6),
        synthetic: false,
        withheld: flag.is_withheld(),
        gps_time: ping as f64,
        intensity: 0,
        user_data: flag as u8,
        extra: residual_m as f32,
    }
}

/// Writes soundings that did not come from a LAS file (each with its ping number, position and
/// verdict: flag and signed residual in metres) as a new LAS 1.4 format 6 file, with the residual
/// as a `residual_m` extra-bytes attribute and GPS time = ping number. A stream of soundings is
/// written with [`NewLasStream`], [`SOUNDINGS_EXTRA`] and [`new_sounding_point`].
pub fn write_new_soundings(
    out: impl Write,
    soundings: impl Iterator<Item = (u64, [f64; 3], Flag, f64)>,
) -> io::Result<()> {
    let points: Vec<NewPoint> = soundings
        .map(|(ping, xyz, flag, residual_m)| new_sounding_point(ping, xyz, flag, residual_m))
        .collect();
    write_new(out, &points, Some(SOUNDINGS_EXTRA), None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::io::Cursor;

    /// One point of a synthetic input file.
    #[derive(Clone, Copy)]
    struct P {
        xyz: [i32; 3],
        gps: f64,
        source: u16,
        /// Scan direction (bit 0) and edge of flight line (bit 1).
        scan: u8,
        class: u8,
    }

    fn p(xyz: [i32; 3], gps: f64) -> P {
        P {
            xyz,
            gps,
            source: 0,
            scan: 0,
            class: 1,
        }
    }

    const SCALE: [f64; 3] = [0.01, 0.01, 0.001];
    const OFFSET: [f64; 3] = [500_000.0, 6_000_000.0, 0.0];
    /// A `LASF_Projection` VLR with a 6-byte body.
    fn projection_vlr() -> Vec<u8> {
        let mut v = vec![0u8; VLR_HEADER + 6];
        put(&mut v, 2, b"LASF_Projection");
        put(&mut v, 18, &2112u16.to_le_bytes());
        put(&mut v, 20, &6u16.to_le_bytes());
        put(&mut v, VLR_HEADER, b"WKT!!\0");
        v
    }
    const TRAILER: &[u8] = b"trailing EVLR bytes";

    /// A LAS 1.`minor` file of point format `format` with `extra` extra bytes per record, one
    /// projection VLR and a trailer after the points.
    fn synth(minor: u8, format: u8, extra: u16, pts: &[P]) -> Vec<u8> {
        let hs = min_header_size(minor) as usize;
        let vlr = projection_vlr();
        let len = base_record_length(format).unwrap() + extra;
        let mut h = vec![0u8; hs];
        put(&mut h, 0, SIGNATURE);
        put(&mut h, 6, &0x11u16.to_le_bytes());
        h[H_VERSION_MAJOR] = 1;
        h[H_VERSION_MINOR] = minor;
        put(&mut h, H_HEADER_SIZE, &(hs as u16).to_le_bytes());
        put(
            &mut h,
            H_POINT_OFFSET,
            &((hs + vlr.len()) as u32).to_le_bytes(),
        );
        put(&mut h, H_NUM_VLRS, &1u32.to_le_bytes());
        h[H_POINT_FORMAT] = format;
        put(&mut h, H_RECORD_LENGTH, &len.to_le_bytes());
        let n = pts.len() as u64;
        if format < 6 || minor < 4 {
            put(&mut h, H_LEGACY_COUNT, &(n as u32).to_le_bytes());
            put(&mut h, H_LEGACY_RETURNS, &(n as u32).to_le_bytes());
        }
        if minor >= 4 {
            put(&mut h, H_COUNT64, &n.to_le_bytes());
            put(&mut h, H_RETURNS64, &n.to_le_bytes());
        }
        for k in 0..3 {
            put(&mut h, H_SCALE + 8 * k, &SCALE[k].to_le_bytes());
            put(&mut h, H_OFFSET + 8 * k, &OFFSET[k].to_le_bytes());
        }
        let mut f = h;
        f.extend_from_slice(&vlr);
        for (i, q) in pts.iter().enumerate() {
            let mut r = vec![0u8; usize::from(len)];
            for k in 0..3 {
                put(&mut r, 4 * k, &q.xyz[k].to_le_bytes());
            }
            put(&mut r, 12, &(i as u16).to_le_bytes());
            let scan = (q.scan & 1) << 6 | (q.scan >> 1 & 1) << 7;
            if format < 6 {
                r[14] = 0x09 | scan; // return 1 of 1
                r[15] = q.class | 0x20; // synthetic, to check it is kept
                put(&mut r, 18, &q.source.to_le_bytes());
                if has_gps_time(format) {
                    put(&mut r, 20, &q.gps.to_le_bytes());
                }
            } else {
                r[14] = 0x11;
                r[15] = scan | 0x08; // overlap, to check it is kept
                r[16] = q.class;
                put(&mut r, 20, &q.source.to_le_bytes());
                put(&mut r, 22, &q.gps.to_le_bytes());
            }
            if extra > 0 {
                let at = usize::from(len - 1);
                r[at] = 0xAB;
            }
            f.extend_from_slice(&r);
        }
        f.extend_from_slice(TRAILER);
        f
    }

    /// 3 pings of 4 beams, ping k at GPS time 100 + k / 10.
    fn swath() -> Vec<P> {
        let mut v = Vec::new();
        for ping in 0..3 {
            for beam in 0..4 {
                v.push(p(
                    [100 * beam, 50 * ping, -20_000 - 10 * beam],
                    100.0 + f64::from(ping) / 10.0,
                ));
            }
        }
        v
    }

    fn verdicts(n: usize) -> Vec<(Flag, f64)> {
        let cycle = [
            (Flag::Accepted, 0.01),
            (Flag::NoiseAbove, 2.0),
            (Flag::NoiseBelow, -2.0),
            (Flag::Outlier, -5.0),
            (Flag::Outlier, 5.0),
            (Flag::Invalid, 0.0),
            (Flag::Feature, 1.5),
        ];
        (0..n).map(|i| cycle[i % cycle.len()]).collect()
    }

    fn read_bytes(b: &[u8]) -> Result<LasInput, LasReadError> {
        read(Cursor::new(b))
    }

    #[track_caller]
    fn check_err(b: &[u8], expected: &str) {
        let err = read_bytes(b).err().map(|e| e.to_string());
        assert_eq!(err.as_deref(), Some(expected));
    }

    /// Reads `file`, writes it back with `verdicts()`, reads the result, and checks that only
    /// the class and the withheld bit changed. Returns (input, output).
    fn round_trip(file: &[u8], minor: u8, format: u8) -> (LasInput, Vec<u8>) {
        let input = read_bytes(file).unwrap();
        assert_eq!(input.header.version, (1, minor));
        assert_eq!(input.header.point_format, format);
        let n = input.soundings.len();
        let v = verdicts(n);
        let mut out = Vec::new();
        write_soundings(Cursor::new(file), &input.header, &mut out, &v).unwrap();
        assert_eq!(out.len(), file.len());
        assert!(out.ends_with(TRAILER));
        let again = read_bytes(&out).unwrap();
        assert_eq!(again.soundings, input.soundings);
        assert_eq!(again.header.crs_vlrs, input.header.crs_vlrs);
        assert_eq!(
            again.header.raw, input.header.raw,
            "counts were already right"
        );
        let (off, len) = (
            input.header.point_offset as usize,
            usize::from(input.header.record_length),
        );
        assert_eq!(out[..off], file[..off]);
        for (i, &(flag, res)) in v.iter().enumerate() {
            let (a, b) = (&file[off + i * len..][..len], &out[off + i * len..][..len]);
            let class = sounding_class(flag, res, format);
            if format < 6 {
                assert_eq!(b[15] & 0x1F, class);
                assert_eq!(b[15] & 0x80 != 0, flag.is_withheld());
                assert_eq!(b[15] & 0x60, a[15] & 0x60, "synthetic/key-point kept");
            } else {
                assert_eq!(b[16], class);
                assert_eq!(b[15] & 0x04 != 0, flag.is_withheld());
                assert_eq!(b[15] & !0x04, a[15] & !0x04, "other flags kept");
            }
            for k in 0..len {
                if k != 15 && k != 16 {
                    assert_eq!(a[k], b[k], "byte {k} of point {i}");
                }
            }
        }
        (input, out)
    }

    /// A LAS file as large as it says: `head` and then zeros, up to `len` bytes, held in no
    /// memory.
    struct Huge {
        head: Vec<u8>,
        len: u64,
        pos: u64,
    }

    impl Read for Huge {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            let left = self.len.saturating_sub(self.pos);
            let n = buf.len().min(usize::try_from(left).unwrap_or(usize::MAX));
            for (k, b) in buf[..n].iter_mut().enumerate() {
                let at = self.pos + k as u64;
                *b = usize::try_from(at)
                    .ok()
                    .and_then(|a| self.head.get(a))
                    .copied()
                    .unwrap_or(0);
            }
            self.pos += n as u64;
            Ok(n)
        }
    }

    impl Seek for Huge {
        fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
            self.pos = match to {
                SeekFrom::Start(p) => p,
                SeekFrom::End(d) => self.len.saturating_add_signed(d),
                SeekFrom::Current(d) => self.pos.saturating_add_signed(d),
            };
            Ok(self.pos)
        }
    }

    #[test]
    fn points_that_cannot_fit_in_memory_are_an_error_not_an_abort() {
        // LAS 1.4 format 6 declaring 2^58 points of 30 B, in a file that long: the header
        // checks pass, and the columns (2^58 x 24 B of coordinates) cannot be allocated.
        let mut head = synth(4, 6, 0, &[]);
        let points: u64 = 1 << 58;
        put(&mut head, H_COUNT64, &points.to_le_bytes());
        let len = head.len() as u64 + points * 30;
        let err = read(Huge { head, len, pos: 0 }).unwrap_err();
        assert!(
            matches!(err, LasReadError::Memory { points: p, .. } if p == points),
            "{err:?}"
        );
        assert_eq!(
            err.to_string(),
            "its 288230376151711744 points (the header's point count) do not fit in memory for the across-track distances"
        );
        let cause = std::error::Error::source(&err).map(ToString::to_string);
        assert!(
            cause.as_deref().is_some_and(|c| c.starts_with("holding 288230376151711744 soundings needs ")
                && c.ends_with("cannot be allocated here: clean the file in parts (split it by ping or by time)")),
            "{cause:?}"
        );
    }

    #[test]
    fn the_ping_and_beam_buffers_sized_by_a_lying_count_are_errors_naming_them() {
        // The buffers after the columns are sized by the same count, or by the largest ping
        // number: a count the file cannot back is an error naming the buffer, not an abort.
        let keys = PingKeys {
            gps_time: Vec::new(),
            scan: Vec::new(),
            source: Vec::new(),
        };
        let lying = usize::MAX / 4;
        let err = assign_pings(&keys, lying).unwrap_err();
        assert!(
            matches!(err, LasReadError::Memory { what: "the ping numbers", points, .. } if points == lying as u64),
            "{err:?}"
        );
        let err = beams(&[0, 1 << 61]).unwrap_err();
        assert!(
            matches!(
                err,
                LasReadError::Memory {
                    what: "the beam count of each ping",
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(err.to_string().ends_with("for the beam count of each ping"));
        // What the file backs is taken: three pings by GPS time, beams counted within each.
        let keys = PingKeys {
            gps_time: vec![5.0, 5.0, -0.0, 0.0, 7.0, 7.0],
            scan: vec![0; 6],
            source: vec![0; 6],
        };
        let (rule, ping, times) = assign_pings(&keys, 6).unwrap();
        assert_eq!(rule, PingRule::GpsTime);
        assert_eq!(ping, [0, 0, 1, 1, 2, 2]);
        assert_eq!(times, [5.0, 0.0, 7.0]);
        assert_eq!(beams(&ping).unwrap(), [0, 1, 0, 1, 0, 1]);
    }

    #[test]
    fn round_trip_las12_format1() {
        let pts = swath();
        let file = synth(2, 1, 0, &pts);
        let (input, out) = round_trip(&file, 2, 1);
        assert_eq!(input.ping_rule, PingRule::GpsTime);
        let s = &input.soundings;
        assert_eq!(s.ping, [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]);
        assert_eq!(s.beam, [0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3]);
        assert_eq!(s.vertical, Vertical::Elevation);
        assert!((s.xyz[5][0] - 500_001.0).abs() < 1e-9);
        assert!((s.xyz[5][1] - 6_000_000.5).abs() < 1e-9);
        assert_eq!(s.xyz[5][2], -20.01, "no float noise from the scale");
        assert_eq!(s.intensity[5], 5.0);
        assert_eq!(input.ping_gps_time, [100.0, 100.1, 100.2]);
        // Accepted in a 5-bit format is ground; the first point is accepted.
        let off = input.header.point_offset as usize;
        assert_eq!(out[off + 15], CLASS_GROUND | 0x20);
    }

    #[test]
    fn round_trip_las14_format6_with_extra_bytes() {
        let pts = swath();
        let file = synth(4, 6, 4, &pts);
        let (input, out) = round_trip(&file, 4, 6);
        assert_eq!(input.ping_rule, PingRule::GpsTime);
        assert_eq!(input.header.point_count, 12);
        assert_eq!(input.header.record_length, 34);
        let off = input.header.point_offset as usize;
        assert_eq!(out[off + 16], CLASS_BATHYMETRIC);
        assert_eq!(out[off + 30 + 34 + 3], 0xAB, "extra bytes copied");
    }

    #[test]
    fn round_trip_las13_format5_and_wrong_counts_are_fixed() {
        let pts = swath();
        let mut file = synth(3, 5, 0, &pts);
        // By-return counts left 0 by the writer: recomputed on output.
        put(&mut file, H_LEGACY_RETURNS, &0u32.to_le_bytes());
        let input = read_bytes(&file).unwrap();
        let mut out = Vec::new();
        let v = verdicts(12);
        write_soundings(Cursor::new(&file), &input.header, &mut out, &v).unwrap();
        assert_eq!(u32_at(&out, H_LEGACY_RETURNS), 12);
        put(&mut file, H_LEGACY_RETURNS, &12u32.to_le_bytes());
        assert_eq!(out, {
            let mut o = Vec::new();
            let input = read_bytes(&file).unwrap();
            write_soundings(Cursor::new(&file), &input.header, &mut o, &v).unwrap();
            o
        });
    }

    #[test]
    fn a_changed_input_is_refused() {
        let file = synth(2, 1, 0, &swath());
        let input = read_bytes(&file).unwrap();
        let mut other = file.clone();
        other.push(0);
        let err = write_soundings(
            Cursor::new(&other),
            &input.header,
            Vec::new(),
            &verdicts(12),
        );
        assert!(err.is_err());
        let err = write_soundings(Cursor::new(&file), &input.header, Vec::new(), &verdicts(3));
        assert!(err.is_err());
    }

    #[test]
    fn ping_rules_fall_through() {
        // Format 0 (no GPS time): scan direction changes and edge flags cut pings.
        let mut pts: Vec<P> = (0..8).map(|i| p([i, 0, 0], 0.0)).collect();
        for q in &mut pts[3..6] {
            q.scan = 1;
        }
        pts[6].scan = 2; // edge of flight line: the next point starts a ping
        let input = read_bytes(&synth(2, 0, 0, &pts)).unwrap();
        assert_eq!(input.ping_rule, PingRule::ScanFlags);
        assert_eq!(input.soundings.ping, [0, 0, 0, 1, 1, 1, 2, 3]);
        assert_eq!(input.soundings.beam, [0, 1, 2, 0, 1, 2, 0, 0]);

        // Format 1 with all GPS times 0 and no flags: point source id runs.
        let mut pts: Vec<P> = (0..6).map(|i| p([i, 0, 0], 0.0)).collect();
        for (i, q) in pts.iter_mut().enumerate() {
            q.source = [7, 7, 9, 9, 7, 7][i];
        }
        let input = read_bytes(&synth(2, 1, 0, &pts)).unwrap();
        assert_eq!(input.ping_rule, PingRule::PointSourceId);
        assert_eq!(input.soundings.ping, [0, 0, 1, 1, 2, 2]);
        assert!(input.ping_gps_time.is_empty());

        // One time per point (per-pulse times) and nothing else: one ping.
        let pts: Vec<P> = (0..6).map(|i| p([i, 0, 0], f64::from(i))).collect();
        let input = read_bytes(&synth(4, 6, 0, &pts)).unwrap();
        assert_eq!(input.ping_rule, PingRule::Single);
        assert_eq!(input.soundings.beam, [0, 1, 2, 3, 4, 5]);

        // Interleaved GPS times: points of one time are one ping wherever they are.
        let times = [5.0, 6.0, 5.0, 6.0, -0.0, 0.0];
        let pts: Vec<P> = (0..6).map(|i| p([i as i32, 0, 0], times[i])).collect();
        let input = read_bytes(&synth(4, 7, 0, &pts)).unwrap();
        assert_eq!(input.ping_rule, PingRule::GpsTime);
        assert_eq!(input.soundings.ping, [0, 1, 0, 1, 2, 2]);
        assert_eq!(input.soundings.beam, [0, 0, 1, 1, 0, 1]);
    }

    #[test]
    fn every_point_format_reads() {
        for (minor, formats) in [(2u8, 0..=3u8), (3, 0..=5), (4, 0..=10)] {
            for f in formats {
                let input = read_bytes(&synth(minor, f, 0, &swath())).unwrap();
                assert_eq!(input.soundings.len(), 12, "1.{minor} format {f}");
                assert_eq!(input.header.returns[0], 12);
            }
        }
    }

    #[test]
    fn bad_input_gets_one_clear_sentence() {
        let good = synth(4, 6, 0, &swath());
        let with = |edit: &dyn Fn(&mut Vec<u8>)| {
            let mut f = good.clone();
            edit(&mut f);
            f
        };
        let not_las = "this is not a LAS file: it does not begin with the signature `LASF`";
        check_err(b"", not_las);
        check_err(b"ping,beam,x,y,z\n0,0,1,2,3\n", not_las);
        check_err(
            b"LASF\0\0",
            "the LAS header is truncated: the file has 6 bytes, fewer than the 227 bytes of its LAS public header",
        );
        check_err(
            &with(&|f| f[H_VERSION_MINOR] = 1),
            "LAS version 1.1 is not supported: this reader reads LAS 1.2, 1.3 and 1.4",
        );
        check_err(
            &with(&|f| f[H_VERSION_MAJOR] = 2),
            "LAS version 2.4 is not supported: this reader reads LAS 1.2, 1.3 and 1.4",
        );
        check_err(
            &good[..300],
            "the LAS header is truncated: the file has 300 bytes, fewer than the 375 bytes of its LAS 1.4 public header",
        );
        check_err(
            &with(&|f| put(f, H_HEADER_SIZE, &227u16.to_le_bytes())),
            "the header size field says 227 bytes, fewer than the 375 bytes of the LAS 1.4 public header",
        );
        check_err(
            &with(&|f| put(f, H_COUNT64, &13u64.to_le_bytes())),
            "the header declares 13 points of 30 bytes, more than the 379 bytes of point data in the file",
        );
        check_err(
            &with(&|f| put(f, H_COUNT64, &u64::MAX.to_le_bytes())),
            "the header declares 18446744073709551615 points of 30 bytes, more than the 379 bytes of point data in the file",
        );
        check_err(
            &with(&|f| put(f, H_RECORD_LENGTH, &28u16.to_le_bytes())),
            "the point record length is 28 bytes, too short for point data format 6, which needs 30",
        );
        check_err(
            &with(&|f| f[H_POINT_FORMAT] = 0x86),
            "the point data is compressed (LAZ, point format byte 134): decompress it first, for example with `laszip`",
        );
        check_err(
            &with(&|f| f[H_POINT_FORMAT] = 11),
            "point data format 11 is not supported: LAS defines formats 0 to 10",
        );
        check_err(
            &with(&|f| put(f, H_POINT_OFFSET, &100u32.to_le_bytes())),
            "the offset to the point data (100) must lie between the end of the header (375) and the end of the file (814)",
        );
        check_err(
            &with(&|f| put(f, H_SCALE + 8, &0.0f64.to_le_bytes())),
            "the header's y scale factor is 0.0, which is not a usable number (a scale factor from 1e-9 to 1000 m, an offset within 1e9 m)",
        );
        check_err(
            &with(&|f| put(f, H_SCALE + 16, &1e300f64.to_le_bytes())),
            "the header's z scale factor is 1e300, which is not a usable number (a scale factor from 1e-9 to 1000 m, an offset within 1e9 m)",
        );
        check_err(
            &with(&|f| put(f, H_OFFSET, &1e12f64.to_le_bytes())),
            "the header's x offset is 1000000000000.0, which is not a usable number (a scale factor from 1e-9 to 1000 m, an offset within 1e9 m)",
        );
        check_err(
            &with(&|f| put(f, H_OFFSET + 16, &f64::NAN.to_le_bytes())),
            "the header's z offset is NaN, which is not a usable number (a scale factor from 1e-9 to 1000 m, an offset within 1e9 m)",
        );
        check_err(
            &with(&|f| put(f, H_COUNT64, &0u64.to_le_bytes())),
            "the LAS file holds no points",
        );
    }

    #[test]
    fn cells_round_trip_as_las14_format6() {
        let classes = [
            CellClass::Kept,
            CellClass::Completed,
            CellClass::Replaced,
            CellClass::Kept,
        ];
        let cells: Vec<LasCell> = (0..8)
            .map(|i| LasCell {
                gps_time: 1000.0 + f64::from(i / 4),
                xyz: [
                    500_000.123 + f64::from(i),
                    6_000_000.456,
                    -20.0 - 0.001 * f64::from(i),
                ],
                sigma_z: 0.05,
                class: classes[i as usize % 4],
            })
            .collect();
        let like = read_bytes(&synth(4, 6, 0, &swath())).unwrap().header;
        let mut out = Vec::new();
        write_cells(&mut out, cells.iter().copied(), Some(&like)).unwrap();
        let back = read_bytes(&out).unwrap();
        assert_eq!(back.header.version, (1, 4));
        assert_eq!(back.header.point_format, 6);
        assert_eq!(back.header.record_length, 34);
        assert_eq!(back.header.crs_vlrs, like.crs_vlrs, "CRS copied");
        assert_eq!(back.ping_rule, PingRule::GpsTime);
        assert_eq!(back.soundings.ping, [0, 0, 0, 0, 1, 1, 1, 1]);
        for (c, xyz) in cells.iter().zip(&back.soundings.xyz) {
            for k in 0..3 {
                assert!((c.xyz[k] - xyz[k]).abs() <= 0.0005 + 1e-9, "{c:?} {xyz:?}");
            }
        }
        let off = back.header.point_offset as usize;
        for (i, c) in cells.iter().enumerate() {
            let r = &out[off + 34 * i..][..34];
            assert_eq!(r[16], CLASS_BATHYMETRIC);
            assert_eq!(r[15] & 1 != 0, c.class != CellClass::Kept, "synthetic");
            assert_eq!(r[15] & 4, 0, "not withheld");
            assert_eq!(r[17], c.class as u8);
            assert_eq!(f32::from_le_bytes([r[30], r[31], r[32], r[33]]), 0.05);
        }
        // Header bounds hold the points.
        let max_x = f64_at(&out, H_BOUNDS);
        let min_x = f64_at(&out, H_BOUNDS + 8);
        assert!((max_x - 500_007.123).abs() < 1e-3 && (min_x - 500_000.123).abs() < 1e-3);
    }

    #[test]
    fn new_soundings_with_absurd_values_are_written() {
        let rows = vec![
            (3u64, [10.0, 20.0, -30.0], Flag::Accepted, 0.0),
            (3, [f64::NAN, 1e300, f64::INFINITY], Flag::Invalid, 0.0),
            (4, [11.0, 21.0, -29.0], Flag::NoiseAbove, 1.5),
        ];
        let mut out = Vec::new();
        write_new_soundings(&mut out, rows.into_iter()).unwrap();
        let back = read_bytes(&out).unwrap();
        assert_eq!(back.soundings.len(), 3);
        assert!((back.soundings.xyz[2][2] + 29.0).abs() < 1e-9);
        let off = back.header.point_offset as usize;
        assert_eq!(out[off + 16], CLASS_BATHYMETRIC);
        assert_eq!(out[off + 34 + 16], CLASS_LOW_NOISE);
        assert_eq!(out[off + 34 + 15] & 4, 4);
        assert_eq!(out[off + 68 + 16], CLASS_HIGH_NOISE);
    }

    /// A sounding point of `new_sounding_point` at `xyz`, withheld if `rejected`.
    fn sounding(ping: u64, xyz: [f64; 3], rejected: bool) -> NewPoint {
        let flag = if rejected {
            Flag::Outlier
        } else {
            Flag::Accepted
        };
        new_sounding_point(ping, xyz, flag, if rejected { 2.5 } else { 0.01 })
    }

    /// Streams `points` into an in-memory file around `offset`.
    fn stream(points: &[NewPoint], offset: [f64; 3]) -> (Vec<u8>, [f64; 3], u32) {
        let mut w = NewLasStream::new(Cursor::new(Vec::new()), Some(SOUNDINGS_EXTRA), None, offset)
            .unwrap();
        for p in points {
            w.push(p).unwrap();
        }
        assert_eq!(w.len(), points.len() as u64);
        let (scale, rescales) = (w.scale(), w.rescales());
        (w.finish().unwrap().into_inner(), scale, rescales)
    }

    /// The header bounds of a LAS file: min and max of x, y, z.
    fn bounds(out: &[u8]) -> ([f64; 3], [f64; 3]) {
        (
            std::array::from_fn(|k| f64_at(out, H_BOUNDS + 16 * k + 8)),
            std::array::from_fn(|k| f64_at(out, H_BOUNDS + 16 * k)),
        )
    }

    #[test]
    fn a_stream_is_the_file_write_new_writes() {
        // With write_new's offset (the rounded centre) and its 1 mm scale, the streamed file is
        // byte for byte the one written from the slice, withheld and non-finite points included.
        let mut points: Vec<NewPoint> = (0..500u32)
            .map(|i| {
                let f = f64::from(i);
                sounding(
                    u64::from(i / 10),
                    [-40.0 + 0.173 * f, 12.5 - 0.031 * f, -20.0 - 0.002 * f],
                    i % 17 == 3,
                )
            })
            .collect();
        points[7].xyz = [f64::NAN, 1e300, f64::NEG_INFINITY];
        points[7].withheld = true;
        let mut whole = Vec::new();
        write_new(&mut whole, &points, Some(SOUNDINGS_EXTRA), None).unwrap();
        let offset = [
            f64_at(&whole, H_OFFSET),
            f64_at(&whole, H_OFFSET + 8),
            f64_at(&whole, H_OFFSET + 16),
        ];
        let (streamed, scale, rescales) = stream(&points, offset);
        assert_eq!((scale, rescales), ([0.001; 3], 0));
        assert_eq!(streamed, whole);
    }

    #[test]
    fn a_stream_coarsens_its_scale_for_a_far_point_and_keeps_the_earlier_ones() {
        // A transit of 5000 km east of the first ping: beyond 2e9 mm, so x goes to 1 cm after
        // 300 points are written; a withheld point 1e12 m away is clamped, not rescaled for.
        let mut points: Vec<NewPoint> = (0..600u32)
            .map(|i| {
                let x = if i < 300 {
                    0.0137 * f64::from(i)
                } else {
                    5.0e6 + 0.0291 * f64::from(i)
                };
                sounding(u64::from(i), [x, -3.3 * f64::from(i), -50.0], false)
            })
            .collect();
        points.push(sounding(600, [1.0e12, 0.0, -50.0], true));
        let (out, scale, rescales) = stream(&points, [0.0; 3]);
        assert_eq!((scale, rescales), ([0.01, 0.001, 0.001], 1));
        let back = read_bytes(&out).unwrap();
        assert_eq!(back.header.point_count, 601);
        assert_eq!(back.header.scale, [0.01, 0.001, 0.001]);
        for (p, xyz) in points.iter().zip(&back.soundings.xyz).take(600) {
            assert!(
                (p.xyz[0] - xyz[0]).abs() <= 0.0055 + 1e-9,
                "{:?} {xyz:?}",
                p.xyz
            );
            assert!((p.xyz[1] - xyz[1]).abs() <= 0.0005 + 1e-9);
        }
        // The clamped withheld point is at the edge of the i32 range, inside the bounds.
        assert!((back.soundings.xyz[600][0] - f64::from(i32::MAX) * 0.01).abs() < 1.0);
        let (lo, hi) = bounds(&out);
        assert!(lo[0].abs() < 1e-9 && (hi[0] - f64::from(i32::MAX) * 0.01).abs() < 1.0);
        assert!((lo[1] + 3.3 * 599.0).abs() < 1e-6 && hi[1].abs() < 1e-9);
    }

    #[test]
    fn a_stream_holds_no_point() {
        // Heap growth of writing 10 000 and 400 000 points to a file: the buffer and the header,
        // the same for both (66 207 bytes here: the 64 KiB write buffer, the header, a record),
        // nothing that grows with the points.
        let path =
            std::env::temp_dir().join(format!("swathclean-las-stream-{}.las", std::process::id()));
        let mut grown = Vec::new();
        for n in [10_000u32, 400_000] {
            let file = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(true)
                .open(&path)
                .unwrap();
            let before = crate::sonar::testdata::alloc::reset();
            let mut w = NewLasStream::new(file, Some(SOUNDINGS_EXTRA), None, [0.0; 3]).unwrap();
            for i in 0..n {
                let f = f64::from(i);
                w.push(&sounding(
                    u64::from(i / 400),
                    [0.01 * f, (f * 0.1).sin(), -30.0],
                    i % 50 == 0,
                ))
                .unwrap();
            }
            let file = w.finish().unwrap();
            grown.push(crate::sonar::testdata::alloc::peak().saturating_sub(before));
            drop(file);
            let back = read(std::fs::File::open(&path).unwrap()).unwrap();
            assert_eq!(back.header.point_count, u64::from(n));
            assert_eq!(
                std::fs::metadata(&path).unwrap().len(),
                375 + 246 + 34 * u64::from(n)
            );
        }
        std::fs::remove_file(&path).unwrap();
        assert!(
            grown[1] <= grown[0] && grown[0] < 80 * 1024,
            "heap grew {grown:?} bytes"
        );
    }

    #[test]
    fn classes_follow_the_verdicts() {
        assert_eq!(sounding_class(Flag::Accepted, 0.0, 6), 40);
        assert_eq!(sounding_class(Flag::Accepted, 0.0, 3), 2);
        assert_eq!(sounding_class(Flag::NoiseAbove, 3.0, 6), 18);
        assert_eq!(sounding_class(Flag::NoiseBelow, -3.0, 1), 7);
        assert_eq!(sounding_class(Flag::Feature, 1.0, 6), 43);
        assert_eq!(sounding_class(Flag::Feature, 1.0, 3), 1);
        assert_eq!(sounding_class(Flag::Outlier, -3.0, 6), 7);
        assert_eq!(sounding_class(Flag::Outlier, 3.0, 6), 18);
        assert_eq!(sounding_class(Flag::Invalid, f64::NAN, 10), 7);
    }

    proptest! {
        // A fixed seed, so every run and machine tries the same cases (STYLE: seeded randomness).
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x1a5),
            ..ProptestConfig::default()
        })]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1200)) {
            let _ = read_bytes(&bytes);
            let mut with_sig = b"LASF".to_vec();
            with_sig.extend_from_slice(&bytes);
            let _ = read_bytes(&with_sig);
        }

        #[test]
        fn a_lying_point_count_is_read_or_refused_never_an_abort(
            small in 1u64..40,
            huge_log2 in 52u32..59,
            huge in any::<bool>(),
        ) {
            // A header whose point count the file's length backs (a reader as long as it says,
            // zeros after the header): a small count is read whole; a count beyond any memory
            // is the error naming the count, not an abort.
            let mut head = synth(4, 6, 0, &[]);
            let points = if huge { 1u64 << huge_log2 } else { small };
            put(&mut head, H_COUNT64, &points.to_le_bytes());
            let len = head.len() as u64 + points * 30;
            match read(Huge { head, len, pos: 0 }) {
                Ok(input) => {
                    prop_assert!(!huge);
                    prop_assert_eq!(input.soundings.len() as u64, points);
                    prop_assert_eq!(input.soundings.beam.len() as u64, points);
                }
                Err(LasReadError::Memory { points: p, .. }) => {
                    prop_assert!(huge);
                    prop_assert_eq!(p, points);
                }
                Err(e) => prop_assert!(false, "{e}"),
            }
        }

        #[test]
        fn mutated_files_never_panic(
            minor in 2u8..=4,
            edits in proptest::collection::vec((0usize..1000, any::<u8>()), 1..12),
            cut in 0usize..1000,
        ) {
            let format = if minor == 4 { 6 } else { 1 };
            let mut f = synth(minor, format, 0, &swath());
            for (at, b) in edits {
                let at = at % f.len();
                f[at] = b;
            }
            if let Ok(input) = read_bytes(&f) {
                let n = input.soundings.len();
                let mut out = Vec::new();
                write_soundings(Cursor::new(&f), &input.header, &mut out, &verdicts(n)).unwrap();
                prop_assert_eq!(out.len(), f.len());
            }
            f.truncate(cut);
            let _ = read_bytes(&f);
        }

        #[test]
        fn a_stream_reads_back_as_written(
            pts in proptest::collection::vec(
                (-1.0e7f64..1.0e7, -1.0e4f64..1.0e4, -1.2e4f64..10.0, any::<bool>(), 0u8..20),
                1..300,
            ),
        ) {
            // Random soundings, some far enough to coarsen the scale, some withheld (clamped, not
            // rescaled for), some NaN: the count, each kept coordinate to half a step (0.55
            // after a rescale) and the header bounds of what is read back.
            let points: Vec<NewPoint> = pts
                .iter()
                .enumerate()
                .map(|(i, &(x, y, z, rejected, nan))| {
                    let x = if nan == 0 { f64::NAN } else { x };
                    sounding(i as u64, [x, y, z], rejected || nan == 0)
                })
                .collect();
            let (out, scale, rescales) = stream(&points, [0.0; 3]);
            let back = read_bytes(&out).unwrap();
            prop_assert_eq!(back.header.point_count, points.len() as u64);
            prop_assert_eq!(back.header.scale, scale);
            let tolerance = |k: usize| scale[k] * if rescales > 0 { 0.55 } else { 0.5 } + 1e-9;
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for (p, xyz) in points.iter().zip(&back.soundings.xyz) {
                for k in 0..3 {
                    lo[k] = lo[k].min(xyz[k]);
                    hi[k] = hi[k].max(xyz[k]);
                    if !p.xyz[k].is_finite() {
                        prop_assert_eq!(xyz[k], 0.0);
                    } else if !p.withheld {
                        prop_assert!((p.xyz[k] - xyz[k]).abs() <= tolerance(k), "{:?} {:?} {:?}", p.xyz, xyz, scale);
                    }
                }
            }
            let (blo, bhi) = bounds(&out);
            for k in 0..3 {
                prop_assert!((blo[k] - lo[k]).abs() < 1e-6 && (bhi[k] - hi[k]).abs() < 1e-6);
            }
        }
    }
}
