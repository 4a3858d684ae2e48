//! Streaming reader for Kongsberg `.kmall` files, and an I/O-free
//! reassembler for `#MRZ` datagrams partitioned over several UDP packets.
//!
//! Layout (Kongsberg KMALL datagram description, EMdgm* structs; field
//! offsets checked against the Kongsberg/NOAA Python `kmall` reader): every
//! datagram starts with a 20-byte header (u32 numBytesDgm, 4-byte type such
//! as `#MRZ`, u8 version, u8 systemID, u16 echoSounderID, u32 time_sec,
//! u32 time_nanosec) and ends with numBytesDgm repeated as a u32. `#MRZ`
//! continues with the partition struct (u16 numOfDgms, u16 dgmNum), the
//! common part, ping info, tx sectors, rx info, extra-detection classes and
//! the soundings, each sized by its own length field so later versions with
//! longer structs still decode.

use std::collections::VecDeque;
use std::io::Read;

use super::kongsberg::{DatagramType, Fix, Le, Malformation, ReadError, Scanner, u32_at};
use super::raw::{RawBeam, RawPing, ReadStats};

/// Largest `.kmall` datagram accepted, bytes (also the largest reassembled
/// MRZ). Merged MRZ datagrams exceed the 64 KiB UDP limit (the test file's
/// are 77 KB); 16 MiB covers the biggest multi-sector pings with room. A
/// length field above it is treated as damage and the reader resyncs.
pub const MAX_DATAGRAM_BYTES: usize = 16 << 20;

/// Most partitions one MRZ may be split into.
pub const MAX_PARTITIONS: u16 = 64;

const HEADER: usize = 20;
const PARTITION_END: usize = 24;
/// Smallest numBytesDgm: header plus the trailing length.
const MIN_DATAGRAM: usize = HEADER + 4;
/// Latitude / longitude reported by Kongsberg when not available.
const UNAVAILABLE: f64 = 200.0;

/// One main sounding of an `#MRZ` datagram (extra detections are not kept).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MrzSounding {
    /// soundingIndex.
    pub sounding_index: u16,
    /// Transmit sector of the sounding.
    pub tx_sector: u8,
    /// 0 normal detection, 1 extra detection, 2 rejected detection.
    pub detection_type: u8,
    /// 0 no valid detection, 1 amplitude, 2 phase.
    pub detection_method: u8,
    /// rejectionInfo1 (for Kongsberg use).
    pub rejection_info1: u8,
    /// rejectionInfo2 (for Kongsberg use).
    pub rejection_info2: u8,
    /// qualityFactor, estimated standard deviation as % of depth.
    pub quality_factor: f32,
    /// reflectivity1_dB (traditional KM TVG).
    pub reflectivity1_db: f32,
    /// deltaLatitude_deg from the reference point, as computed by the sonar.
    pub delta_latitude_deg: f32,
    /// deltaLongitude_deg from the reference point.
    pub delta_longitude_deg: f32,
    /// z_reRefPoint_m, positive down.
    pub z_re_ref_point_m: f32,
    /// y_reRefPoint_m, starboard.
    pub y_re_ref_point_m: f32,
    /// x_reRefPoint_m, forward.
    pub x_re_ref_point_m: f32,
    /// realTimeCleanInfo.
    pub real_time_clean_info: u16,
}

/// The parts of a complete `#MRZ` datagram this crate uses.
#[derive(Debug, Clone, PartialEq)]
pub struct MrzPing {
    /// Header time (midpoint of the first tx pulse), ns since the epoch.
    pub time_ns: u64,
    /// Datagram version.
    pub version: u8,
    /// systemID.
    pub system_id: u8,
    /// echoSounderID, e.g. 2040.
    pub echo_sounder_id: u16,
    /// pingCnt.
    pub ping_counter: u16,
    /// rxFansPerPing: how many MRZ datagrams make the ping.
    pub rx_fans_per_ping: u8,
    /// rxFanIndex of this datagram.
    pub rx_fan_index: u8,
    /// headingVessel_deg.
    pub heading_deg: f32,
    /// txTransducerDepth_m below the water line.
    pub tx_transducer_depth_m: f32,
    /// z_waterLevelReRefPoint_m: water line relative to the reference point.
    pub z_water_level_re_ref_point_m: f32,
    /// latitude_deg of the reference point (NaN if unavailable).
    pub latitude_deg: f64,
    /// longitude_deg of the reference point (NaN if unavailable).
    pub longitude_deg: f64,
    /// The main soundings, in order.
    pub soundings: Vec<MrzSounding>,
    /// numExtraDetections present in the datagram but not decoded.
    pub num_extra_detections: u16,
}

impl MrzPing {
    /// The ping in the common shape.
    ///
    /// along/across are the sonar's x/y re the reference point; depth is
    /// z re the reference point minus the water level re the reference
    /// point, i.e. below the water line; `valid` is false for detection
    /// type 2 (rejected); see [`RawBeam::raw_flags`] for the flag packing.
    pub fn to_raw_ping(&self) -> RawPing {
        let beams = self
            .soundings
            .iter()
            .enumerate()
            .map(|(i, s)| RawBeam {
                beam: i as u32,
                along_m: s.x_re_ref_point_m,
                across_m: s.y_re_ref_point_m,
                depth_m: s.z_re_ref_point_m - self.z_water_level_re_ref_point_m,
                reflectivity_db: s.reflectivity1_db,
                valid: s.detection_type != 2,
                raw_flags: u16::from(s.detection_type & 0x0F)
                    | u16::from(s.detection_method & 0x0F) << 4
                    | s.real_time_clean_info.min(255) << 8,
            })
            .collect();
        RawPing {
            ping_counter: u32::from(self.ping_counter),
            time_ns: self.time_ns,
            lat_deg: self.latitude_deg,
            lon_deg: self.longitude_deg,
            heading_deg: f64::from(self.heading_deg),
            beams,
        }
    }
}

/// A decoded `#SPO` position datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpoFix {
    /// Header time, ns since the epoch.
    pub time_ns: u64,
    /// Time from the position sensor, ns since the epoch.
    pub sensor_time_ns: u64,
    /// sensorStatus of the common part.
    pub sensor_status: u16,
    /// correctedLat_deg (NaN if out of range).
    pub lat_deg: f64,
    /// correctedLong_deg (NaN if out of range).
    pub lon_deg: f64,
}

fn header_time(d: Le<'_>) -> Result<u64, Malformation> {
    Ok(u64::from(d.u32(12)?) * 1_000_000_000 + u64::from(d.u32(16)?))
}

/// Checks the length fields and the type of a whole datagram.
fn check_frame(datagram: &[u8], kind: &[u8; 4]) -> Result<(), Malformation> {
    let d = Le(datagram);
    let n = d.u32(0)? as usize;
    if n != datagram.len() || !(MIN_DATAGRAM..=MAX_DATAGRAM_BYTES).contains(&n) {
        return Err(Malformation::BadLength);
    }
    if d.u32(n - 4)? as usize != n {
        return Err(Malformation::BadLength);
    }
    if &d.bytes::<4>(4)? != kind {
        return Err(Malformation::WrongType);
    }
    Ok(())
}

fn coordinate(v: f64, limit: f64) -> f64 {
    if v.is_finite() && v.abs() <= limit && v != UNAVAILABLE {
        v
    } else {
        f64::NAN
    }
}

/// Decodes a complete (unpartitioned) `#MRZ` datagram, given from its
/// length field to its trailing length.
pub fn decode_mrz(datagram: &[u8]) -> Result<MrzPing, Malformation> {
    check_frame(datagram, b"#MRZ")?;
    let d = Le(datagram);
    if (d.u16(20)?, d.u16(22)?) != (1, 1) {
        return Err(Malformation::BadPartition);
    }
    // Everything below must end before the trailing length.
    let end = datagram.len() - 4;
    let d = Le(&datagram[..end]);
    let cmn = PARTITION_END;
    let cmn_len = usize::from(d.u16(cmn)?);
    if cmn_len < 12 {
        return Err(Malformation::StructTooSmall);
    }
    let info = cmn + cmn_len;
    let info_len = usize::from(d.u16(info)?);
    if info_len < 144 {
        return Err(Malformation::StructTooSmall);
    }
    let n_tx = usize::from(d.u16(info + 92)?);
    let tx_len = usize::from(d.u16(info + 94)?);
    // Saturating sums: an absurd size then simply fails the bounds checks.
    let rx = (info + info_len).saturating_add(n_tx.saturating_mul(tx_len));
    let rx_len = usize::from(d.u16(rx)?);
    if rx_len < 32 {
        return Err(Malformation::StructTooSmall);
    }
    let n_main = usize::from(d.u16(rx + 2)?);
    let sounding_len = usize::from(d.u16(rx + 6)?);
    let n_extra = d.u16(rx + 26)?;
    let n_classes = usize::from(d.u16(rx + 28)?);
    let class_len = usize::from(d.u16(rx + 30)?);
    if sounding_len < 120 {
        return Err(Malformation::StructTooSmall);
    }
    let first = rx
        .saturating_add(rx_len)
        .saturating_add(n_classes.saturating_mul(class_len));
    // Main and extra soundings must both fit (seabed image follows them).
    let soundings_end =
        first.saturating_add((n_main + usize::from(n_extra)).saturating_mul(sounding_len));
    if soundings_end > end {
        return Err(Malformation::TooShort);
    }
    let mut soundings = Vec::with_capacity(n_main);
    for i in 0..n_main {
        let o = first + i * sounding_len;
        soundings.push(MrzSounding {
            sounding_index: d.u16(o)?,
            tx_sector: d.u8(o + 2)?,
            detection_type: d.u8(o + 3)?,
            detection_method: d.u8(o + 4)?,
            rejection_info1: d.u8(o + 5)?,
            rejection_info2: d.u8(o + 6)?,
            quality_factor: d.f32(o + 16)?,
            reflectivity1_db: d.f32(o + 48)?,
            delta_latitude_deg: d.f32(o + 88)?,
            delta_longitude_deg: d.f32(o + 92)?,
            z_re_ref_point_m: d.f32(o + 96)?,
            y_re_ref_point_m: d.f32(o + 100)?,
            x_re_ref_point_m: d.f32(o + 104)?,
            real_time_clean_info: d.u16(o + 112)?,
        });
    }
    Ok(MrzPing {
        time_ns: header_time(d)?,
        version: d.u8(8)?,
        system_id: d.u8(9)?,
        echo_sounder_id: d.u16(10)?,
        ping_counter: d.u16(cmn + 2)?,
        rx_fans_per_ping: d.u8(cmn + 4)?,
        rx_fan_index: d.u8(cmn + 5)?,
        heading_deg: d.f32(info + 96)?,
        tx_transducer_depth_m: d.f32(info + 104)?,
        z_water_level_re_ref_point_m: d.f32(info + 108)?,
        latitude_deg: coordinate(d.f64(info + 124)?, 90.0),
        longitude_deg: coordinate(d.f64(info + 132)?, 180.0),
        soundings,
        num_extra_detections: n_extra,
    })
}

/// Decodes a `#SPO` position datagram.
pub fn decode_spo(datagram: &[u8]) -> Result<SpoFix, Malformation> {
    check_frame(datagram, b"#SPO")?;
    let d = Le(&datagram[..datagram.len() - 4]);
    let cmn_len = usize::from(d.u16(HEADER)?);
    if cmn_len < 8 {
        return Err(Malformation::StructTooSmall);
    }
    let s = HEADER + cmn_len;
    Ok(SpoFix {
        time_ns: header_time(d)?,
        sensor_time_ns: u64::from(d.u32(s)?) * 1_000_000_000 + u64::from(d.u32(s + 4)?),
        sensor_status: d.u16(HEADER + 4)?,
        lat_deg: coordinate(d.f64(s + 12)?, 90.0),
        lon_deg: coordinate(d.f64(s + 20)?, 180.0),
    })
}

/// What an [`MrzAssembler`] has seen.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AssemblerStats {
    /// Datagrams pushed.
    pub datagrams: u64,
    /// Complete datagrams produced (unpartitioned ones included).
    pub complete: u64,
    /// Partitions received twice (or after their ping was complete), ignored.
    pub duplicates: u64,
    /// Partial pings dropped by [`MrzAssembler::expire`].
    pub expired: u64,
    /// Partial pings dropped to make room for a newer one.
    pub evicted: u64,
    /// Datagrams refused as malformed.
    pub rejected: u64,
}

/// Identifies the datagram a partition belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PartKey {
    system_id: u8,
    echo_sounder_id: u16,
    time_sec: u32,
    time_nanosec: u32,
    /// rxFanIndex; known for every partition from MRZ version 3 on.
    rx_fan: Option<u8>,
}

struct Partial {
    key: PartKey,
    parts: Vec<Option<Vec<u8>>>,
    received: usize,
    bytes: usize,
    first_seen: u64,
}

/// Reassembles `#MRZ` datagrams split into partitions (numOfDgms > 1), fed
/// one datagram at a time as a UDP receiver gets them: in any order, with
/// duplicates and losses. I/O free: the caller supplies the clock.
///
/// Partitions are matched on systemID, echoSounderID, the header time and,
/// from MRZ version 3 (whose partitions all repeat the common part), the
/// rxFanIndex. Partition 1 is kept whole; later ones lose their header,
/// partition struct and (version 3+) common part; every trailing length is
/// dropped and the joined datagram gets numOfDgms = dgmNum = 1 and fresh
/// length fields, which is what K-Controller writes to `.kmall` files.
///
/// Memory is bounded by `max_pending` partial pings of at most
/// [`MAX_DATAGRAM_BYTES`] each.
pub struct MrzAssembler {
    timeout: u64,
    max_pending: usize,
    partials: Vec<Partial>,
    recent: VecDeque<PartKey>,
    stats: AssemblerStats,
}

/// Completed keys remembered so that late duplicates are not mistaken for
/// the start of a new ping.
const RECENT_KEYS: usize = 32;

impl MrzAssembler {
    /// An assembler that drops partial pings older than `timeout`, in the
    /// same unit as the `now` values given to [`push`](Self::push) and
    /// [`expire`](Self::expire) (nanoseconds by convention). At most 8
    /// partial pings are held.
    pub fn new(timeout: u64) -> Self {
        MrzAssembler {
            timeout,
            max_pending: 8,
            partials: Vec::new(),
            recent: VecDeque::new(),
            stats: AssemblerStats::default(),
        }
    }

    /// Sets how many partial pings may be held at once (at least 1); the
    /// oldest is dropped, and counted as evicted, to make room.
    pub fn with_max_pending(mut self, max_pending: usize) -> Self {
        self.max_pending = max_pending.max(1);
        self
    }

    /// Counters so far.
    pub fn stats(&self) -> &AssemblerStats {
        &self.stats
    }

    /// Partial pings currently held.
    pub fn pending(&self) -> usize {
        self.partials.len()
    }

    /// Pushes one datagram; returns the ping when this completes one.
    pub fn push(&mut self, datagram: &[u8], now_ns: u64) -> Result<Option<RawPing>, ReadError> {
        Ok(self.push_mrz(datagram, now_ns)?.map(|p| p.to_raw_ping()))
    }

    /// As [`push`](Self::push), returning the decoded MRZ.
    pub fn push_mrz(&mut self, datagram: &[u8], now_ns: u64) -> Result<Option<MrzPing>, ReadError> {
        let Some(whole) = self.push_datagram(datagram, now_ns)? else {
            return Ok(None);
        };
        decode_mrz(&whole).map(Some).map_err(|what| {
            self.stats.rejected += 1;
            malformed(datagram, what)
        })
    }

    /// As [`push`](Self::push), returning the reassembled datagram bytes.
    pub fn push_datagram(
        &mut self,
        datagram: &[u8],
        now_ns: u64,
    ) -> Result<Option<Vec<u8>>, ReadError> {
        self.stats.datagrams += 1;
        let result = self.accept(datagram, now_ns);
        if result.is_err() {
            self.stats.rejected += 1;
        }
        result.map_err(|what| malformed(datagram, what))
    }

    /// Drops partial pings first seen more than the timeout before `now_ns`;
    /// returns how many were dropped.
    pub fn expire(&mut self, now_ns: u64) -> usize {
        let before = self.partials.len();
        let timeout = self.timeout;
        self.partials
            .retain(|p| now_ns.saturating_sub(p.first_seen) <= timeout);
        let dropped = before - self.partials.len();
        self.stats.expired += dropped as u64;
        dropped
    }

    fn accept(&mut self, datagram: &[u8], now: u64) -> Result<Option<Vec<u8>>, Malformation> {
        check_frame(datagram, b"#MRZ")?;
        let d = Le(datagram);
        let (num, part) = (d.u16(20)?, d.u16(22)?);
        if num == 0 || part == 0 || part > num || num > MAX_PARTITIONS {
            return Err(Malformation::BadPartition);
        }
        if num == 1 {
            self.stats.complete += 1;
            return Ok(Some(datagram.to_vec()));
        }
        let version = d.u8(8)?;
        // The common part is in every partition from version 3 on.
        let strip = if version >= 3 {
            PARTITION_END + usize::from(d.u16(PARTITION_END)?)
        } else {
            PARTITION_END
        };
        if strip + 4 > datagram.len() {
            return Err(Malformation::TooShort);
        }
        let rx_fan = if version >= 3 || part == 1 {
            Some(d.u8(PARTITION_END + 5)?)
        } else {
            None
        };
        let key = PartKey {
            system_id: d.u8(9)?,
            echo_sounder_id: d.u16(10)?,
            time_sec: d.u32(12)?,
            time_nanosec: d.u32(16)?,
            rx_fan: if version >= 3 { rx_fan } else { None },
        };
        if self.recent.contains(&key) {
            self.stats.duplicates += 1;
            return Ok(None);
        }
        let at = match self.partials.iter().position(|p| p.key == key) {
            Some(at) => at,
            None => {
                if self.partials.len() >= self.max_pending {
                    let oldest =
                        (0..self.partials.len()).min_by_key(|&i| self.partials[i].first_seen);
                    if let Some(i) = oldest {
                        self.partials.swap_remove(i);
                        self.stats.evicted += 1;
                    }
                }
                self.partials.push(Partial {
                    key,
                    parts: vec![None; usize::from(num)],
                    received: 0,
                    bytes: 0,
                    first_seen: now,
                });
                self.partials.len() - 1
            }
        };
        let p = &mut self.partials[at];
        if p.parts.len() != usize::from(num) {
            return Err(Malformation::BadPartition);
        }
        let slot = &mut p.parts[usize::from(part) - 1];
        if slot.is_some() {
            self.stats.duplicates += 1;
            return Ok(None);
        }
        let kept = if part == 1 {
            datagram.len() - 4
        } else {
            datagram.len() - 4 - strip
        };
        if p.bytes + kept + 4 > MAX_DATAGRAM_BYTES {
            self.partials.swap_remove(at);
            return Err(Malformation::BadLength);
        }
        *slot = Some(datagram.to_vec());
        p.received += 1;
        p.bytes += kept;
        if p.received < p.parts.len() {
            return Ok(None);
        }
        let p = self.partials.swap_remove(at);
        if self.recent.len() == RECENT_KEYS {
            self.recent.pop_front();
        }
        self.recent.push_back(key);
        self.stats.complete += 1;
        Ok(Some(join(p)))
    }
}

/// Joins the partitions of a complete partial ping.
fn join(p: Partial) -> Vec<u8> {
    let mut out = Vec::with_capacity(p.bytes + 4);
    for (i, part) in p.parts.iter().flatten().enumerate() {
        let body_end = part.len() - 4;
        let from = if i == 0 {
            0
        } else if part[8] >= 3 {
            PARTITION_END + usize::from(u16::from_le_bytes([part[24], part[25]]))
        } else {
            PARTITION_END
        };
        out.extend_from_slice(&part[from..body_end]);
    }
    let total = out.len() + 4;
    let n = (total as u32).to_le_bytes();
    out[0..4].copy_from_slice(&n);
    out[20..24].copy_from_slice(&[1, 0, 1, 0]);
    out.extend_from_slice(&n);
    out
}

fn malformed(datagram: &[u8], what: Malformation) -> ReadError {
    let datagram_type = Le(datagram)
        .bytes::<4>(4)
        .map_or(DatagramType::Unknown, DatagramType::Kmall);
    ReadError::Malformed {
        offset: 0,
        datagram_type,
        what,
    }
}

/// Stream time after which a partitioned MRZ in a file is given up.
const FILE_PARTITION_TIMEOUT_NS: u64 = 10_000_000_000;

/// Streaming `.kmall` reader: one [`RawPing`] per ping, positioned by the
/// MRZ's own latitude/longitude, or by `#SPO` fixes interpolated to ping
/// time when the MRZ has none. Partitioned MRZ datagrams (a raw UDP capture
/// written to disk) are reassembled on the way.
///
/// A ping of several rx fans (rxFansPerPing > 1, e.g. dual-head EM2040)
/// arrives as one MRZ per fan; consecutive MRZ with the same ping counter
/// and system are merged in rxFanIndex order, beams renumbered from 0, the
/// ping fields taken from the lowest fan. A ping whose fans do not all
/// arrive is returned with those that did.
pub struct KmallReader<R> {
    scan: Scanner<R>,
    assembler: MrzAssembler,
    fans: RxFans,
}

/// The rx fans of the ping being gathered: a ping of several rx fans (rxFansPerPing > 1, e.g.
/// a dual-head EM2040) arrives as one `#MRZ` per fan, merged here in rxFanIndex order, beams
/// renumbered from 0, the ping fields taken from the lowest fan. `KmallReader` merges a
/// file's fans with it, and a UDP driver the fans its `MrzAssembler` completes.
#[derive(Debug, Default)]
pub struct RxFans {
    /// (ping counter, system id, fans expected).
    key: Option<(u16, u8, u8)>,
    parts: Vec<(u8, RawPing)>,
}

impl RxFans {
    /// Adds one fan; returns pings now complete (an unfinished earlier one
    /// first, then this one if it completes its ping).
    pub fn add(&mut self, mrz: &MrzPing) -> Vec<RawPing> {
        let mut out = Vec::new();
        let key = (mrz.ping_counter, mrz.system_id, mrz.rx_fans_per_ping);
        let repeated_fan = self.parts.iter().any(|(fan, _)| *fan == mrz.rx_fan_index);
        if self.key.is_some_and(|k| k != key) || repeated_fan {
            out.extend(self.flush());
        }
        if mrz.rx_fans_per_ping <= 1 {
            out.push(mrz.to_raw_ping());
            return out;
        }
        self.key = Some(key);
        self.parts.push((mrz.rx_fan_index, mrz.to_raw_ping()));
        if self.parts.len() >= usize::from(mrz.rx_fans_per_ping) {
            out.extend(self.flush());
        }
        out
    }

    /// Whether fans of an unfinished ping are held.
    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Merges the fans gathered so far into one ping (`None` if none is held).
    pub fn flush(&mut self) -> Option<RawPing> {
        self.key = None;
        self.parts.sort_by_key(|(fan, _)| *fan);
        let mut parts = std::mem::take(&mut self.parts).into_iter();
        let (_, mut ping) = parts.next()?;
        for (_, p) in parts {
            let first = ping.beams.len() as u32;
            ping.beams.extend(p.beams.into_iter().map(|b| RawBeam {
                beam: first + b.beam,
                ..b
            }));
        }
        Some(ping)
    }
}

impl<R: Read> KmallReader<R> {
    /// A reader over `inner`.
    pub fn new(inner: R) -> Self {
        KmallReader {
            scan: Scanner::new(inner),
            assembler: MrzAssembler::new(FILE_PARTITION_TIMEOUT_NS),
            fans: RxFans::default(),
        }
    }

    /// What has been read and skipped so far.
    pub fn stats(&self) -> &ReadStats {
        &self.scan.stats
    }

    /// Reads one datagram (or skips one damaged byte); false at the end.
    fn step(&mut self) -> bool {
        let Some(offset) = self.scan.header(8) else {
            return false;
        };
        let head = self.scan.win.data();
        let n = u32_at(head, 0).unwrap_or(0) as usize;
        let mut kind = [0u8; 4];
        kind.copy_from_slice(&head[4..8]);
        let plausible = kind[0] == b'#'
            && kind[1..].iter().all(u8::is_ascii_uppercase)
            && (MIN_DATAGRAM..=MAX_DATAGRAM_BYTES).contains(&n);
        if !plausible {
            self.scan.skip_damaged(1);
            return true;
        }
        match self.scan.datagram(n, offset, DatagramType::Kmall(kind)) {
            None => return false,
            Some(false) => return true,
            Some(true) => {}
        }
        if u32_at(self.scan.win.data(), n - 4) != Some(n as u32) {
            self.scan.skip_damaged(1);
            return true;
        }
        self.scan.framed();
        self.scan.stats.records += 1;
        let outcome = self.decode(&kind, n);
        self.scan.win.consume(n);
        if let Err(what) = outcome {
            self.scan.malformed(offset, DatagramType::Kmall(kind), what);
        }
        true
    }

    fn decode(&mut self, kind: &[u8; 4], n: usize) -> Result<(), Malformation> {
        let datagram = &self.scan.win.data()[..n];
        match kind {
            b"#MRZ" => {
                let d = Le(datagram);
                let now = header_time(d)?;
                let whole = if d.u16(20)? == 1 {
                    None
                } else {
                    match self.assembler.accept(datagram, now) {
                        Ok(None) => {
                            self.note_expired(now);
                            return Ok(());
                        }
                        Ok(whole) => whole,
                        Err(e) => return Err(e),
                    }
                };
                let mrz = decode_mrz(whole.as_deref().unwrap_or(datagram))?;
                self.scan.stats.extra_detections += u64::from(mrz.num_extra_detections);
                for ping in self.fans.add(&mrz) {
                    self.scan.nav.push_ping(ping);
                }
                self.note_expired(now);
            }
            b"#SPO" => {
                let fix = decode_spo(datagram)?;
                if fix.lat_deg.is_finite() && fix.lon_deg.is_finite() {
                    self.scan.stats.positions += 1;
                    self.scan.nav.add_fix(Fix {
                        t_ns: fix.time_ns,
                        lat: fix.lat_deg,
                        lon: fix.lon_deg,
                    });
                }
            }
            _ => self.scan.stats.skipped_unknown += 1,
        }
        Ok(())
    }

    fn note_expired(&mut self, now: u64) {
        let dropped = self.assembler.expire(now) as u64;
        self.scan.stats.partial_pings_dropped += dropped;
        self.scan.stats.skipped_damaged += dropped;
    }
}

impl<R: Read> Iterator for KmallReader<R> {
    type Item = Result<RawPing, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(item) = self.scan.ready() {
                return Some(item);
            }
            if self.scan.eof {
                let left = self.assembler.pending() as u64;
                if left > 0 {
                    self.assembler.expire(u64::MAX);
                    self.scan.stats.partial_pings_dropped += left;
                    self.scan.stats.skipped_damaged += left;
                }
                return self.scan.truncation();
            }
            if !self.step() {
                self.scan.eof = true;
                if let Some(ping) = self.fans.flush() {
                    self.scan.nav.push_ping(ping);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sonar::testdata::{self, Csv};
    use proptest::prelude::*;

    fn file_bytes() -> Option<Vec<u8>> {
        let dir = testdata::realdata("em2040-kmall")?;
        Some(std::fs::read(testdata::file_with_ext(&dir, "kmall")).expect("readable"))
    }

    fn read_kmall(bytes: &[u8]) -> (Vec<RawPing>, usize, ReadStats) {
        let mut r = KmallReader::new(bytes);
        let (pings, errors) = testdata::collect(&mut r);
        (pings, errors.len(), r.stats().clone())
    }

    #[test]
    fn em2040_matches_readme_and_csv() {
        let Some(bytes) = file_bytes() else {
            eprintln!("skipping: shared/realdata/em2040-kmall not found");
            return;
        };
        let (pings, errors, stats) = read_kmall(&bytes);
        assert_eq!((errors, stats.skipped_damaged), (0, 0));
        assert_eq!(pings.len(), 25);
        assert!(pings.iter().all(|p| p.beams.len() == 512));
        let rejected = pings
            .iter()
            .flat_map(|p| &p.beams)
            .filter(|b| !b.valid)
            .count();
        assert_eq!(rejected, 1327);
        let z = pings.iter().flat_map(|p| &p.beams).map(|b| b.depth_m);
        let (lo, hi) = z.fold((f32::MAX, f32::MIN), |(lo, hi), z| (lo.min(z), hi.max(z)));
        assert!(
            (lo - 2.579).abs() < 0.001 && (hi - 3.564).abs() < 0.001,
            "{lo} {hi}"
        );
        assert_eq!(stats.records, 36);
        assert!(stats.extra_detections > 0);

        let dir = testdata::realdata("em2040-kmall").expect("found above");
        let csv = Csv::load(&testdata::file_with_ext(&dir, "csv"));
        // The converter positions beams with the sonar's own delta lat/lon,
        // which Kongsberg computes on the ellipsoid; converting those back
        // with the spherical radius stretches north offsets by 0.46 % at
        // 27.6°N. georef rotates the sonar's metric x/y instead, so allow
        // 0.6 % of the horizontal offset plus 1 mm.
        let residuals = testdata::residuals(&pings, &csv);
        let mut worst = [0.0f64; 3];
        for r in &residuals {
            let h = r.dx.hypot(r.dy);
            assert!(h <= 0.006 * r.offset + 0.001, "{r:?}");
            assert!(r.dz.abs() < 0.001, "{r:?}");
            worst = [
                worst[0].max(r.dx.abs()),
                worst[1].max(r.dy.abs()),
                worst[2].max(r.dz.abs()),
            ];
        }
        assert!(worst[0] < 0.005 && worst[1] < 0.02, "{worst:?}");

        // With the sonar's delta lat/lon the CSV is matched to rounding.
        let mrz = testdata::kmall_offsets(&bytes, b"#MRZ");
        let (lat0, lon0) = (pings[0].lat_deg, pings[0].lon_deg);
        let mut row = csv.rows.iter();
        for &o in &mrz {
            let n = u32_at(&bytes, o).expect("length") as usize;
            let m = decode_mrz(&bytes[o..o + n]).expect("decodes");
            for s in &m.soundings {
                let r = row.next().expect("as many rows as soundings");
                let (x, y) = crate::sonar::raw::local_xy(
                    m.latitude_deg + f64::from(s.delta_latitude_deg),
                    m.longitude_deg + f64::from(s.delta_longitude_deg),
                    lat0,
                    lon0,
                );
                assert!((x - r.x).abs() < 0.001 && (y - r.y).abs() < 0.001);
                assert_eq!(u16::from(s.detection_type), r.flag("detection_type"));
                assert_eq!(u16::from(s.detection_method), r.flag("detection_method"));
                assert_eq!(s.real_time_clean_info, r.flag("rt_clean"));
            }
        }
    }

    /// A datagram of `kind` at `t_ns`: the 20-byte header, `body`, the trailing length.
    fn kmall_datagram(kind: &[u8; 4], t_ns: u64, body: &[u8]) -> Vec<u8> {
        let n = (HEADER + body.len() + 4) as u32;
        let mut d = n.to_le_bytes().to_vec();
        d.extend_from_slice(kind);
        d.extend_from_slice(&[1, 0]); // version, system id
        d.extend_from_slice(&2040u16.to_le_bytes());
        d.extend_from_slice(&((t_ns / 1_000_000_000) as u32).to_le_bytes());
        d.extend_from_slice(&((t_ns % 1_000_000_000) as u32).to_le_bytes());
        d.extend_from_slice(body);
        d.extend_from_slice(&n.to_le_bytes());
        d
    }

    /// A synthetic `#SPO` fix at `lat`, `lon` (corrected to the reference point).
    fn spo(t_ns: u64, lat: f64, lon: f64) -> Vec<u8> {
        let mut b = vec![0u8; 8 + 40];
        b[..2].copy_from_slice(&8u16.to_le_bytes()); // common part
        b[8..12].copy_from_slice(&((t_ns / 1_000_000_000) as u32).to_le_bytes());
        b[20..28].copy_from_slice(&lat.to_le_bytes());
        b[28..36].copy_from_slice(&lon.to_le_bytes());
        kmall_datagram(b"#SPO", t_ns, &b)
    }

    /// A synthetic single-fan `#MRZ` of two soundings (5 m forward; 10 m to starboard) at
    /// `heading` degrees, at `lat`, `lon` (Kongsberg's 200 for unavailable).
    fn mrz(t_ns: u64, counter: u16, heading: f32, lat: f64, lon: f64) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&1u16.to_le_bytes()); // numOfDgms
        b.extend_from_slice(&1u16.to_le_bytes()); // dgmNum
        let mut cmn = vec![0u8; 12];
        cmn[..2].copy_from_slice(&12u16.to_le_bytes());
        cmn[2..4].copy_from_slice(&counter.to_le_bytes());
        cmn[4] = 1; // rxFansPerPing
        b.extend_from_slice(&cmn);
        let mut info = vec![0u8; 144];
        info[..2].copy_from_slice(&144u16.to_le_bytes());
        info[96..100].copy_from_slice(&heading.to_le_bytes());
        info[124..132].copy_from_slice(&lat.to_le_bytes());
        info[132..140].copy_from_slice(&lon.to_le_bytes());
        b.extend_from_slice(&info);
        let mut rx = vec![0u8; 32];
        rx[..2].copy_from_slice(&32u16.to_le_bytes());
        rx[2..4].copy_from_slice(&2u16.to_le_bytes()); // main soundings
        rx[6..8].copy_from_slice(&120u16.to_le_bytes()); // bytes per sounding
        b.extend_from_slice(&rx);
        for (x, y) in [(5f32, 0f32), (0.0, 10.0)] {
            let mut snd = vec![0u8; 120];
            snd[96..100].copy_from_slice(&20f32.to_le_bytes());
            snd[100..104].copy_from_slice(&y.to_le_bytes());
            snd[104..108].copy_from_slice(&x.to_le_bytes());
            b.extend_from_slice(&snd);
        }
        kmall_datagram(b"#MRZ", t_ns, &b)
    }

    /// An `#MRZ` without a position of its own, between two `#SPO` fixes, is at the point
    /// interpolated to its header time; one with its own position keeps it; one after the last
    /// fix is held there (counted beyond `MAX_POSITION_HOLD_S`).
    #[test]
    fn an_mrz_without_position_is_interpolated_between_spo_fixes() {
        use crate::sonar::LocalFrame;
        let s = 1_700_000_000_000_000_000u64;
        let (a, b) = ((27.5, -82.75), (27.5006, -82.7491));
        let mut file = spo(s, a.0, a.1);
        file.extend_from_slice(&mrz(s, 0, 0.0, UNAVAILABLE, UNAVAILABLE));
        file.extend_from_slice(&mrz(s + 300_000_000, 1, 45.0, UNAVAILABLE, UNAVAILABLE));
        file.extend_from_slice(&mrz(s + 500_000_000, 2, 0.0, 27.4, -82.7));
        file.extend_from_slice(&spo(s + 1_000_000_000, b.0, b.1));
        file.extend_from_slice(&mrz(s + 2_500_000_000, 3, 0.0, UNAVAILABLE, UNAVAILABLE));
        let (pings, errors, stats) = read_kmall(&file);
        assert_eq!((pings.len(), errors, stats.positions), (4, 0, 2));
        assert_eq!((stats.pings_interpolated, stats.pings_held), (2, 1));
        assert_eq!(stats.pings_held_beyond_limit, 1);
        assert_eq!(
            (pings[2].lat_deg, pings[2].lon_deg),
            (27.4, -82.7),
            "its own"
        );
        let mut frame = LocalFrame::default();
        let cooked: Vec<_> = pings.iter().map(|p| frame.ping(p, 0)).collect();
        let (bx, by) = crate::sonar::raw::local_xy(b.0, b.1, a.0, a.1);
        testdata::assert_origins_at(&cooked, (bx, by), &[(0, 0.0), (1, 0.3), (3, 1.0)]);
        // Heading 45°: 5 m forward is north-east.
        let w = cooked[1].world(&cooked[1].beams[0]);
        let h = &cooked[1].header;
        let d = 5.0 / 2f64.sqrt();
        assert!((w[0] - h.origin_x_m - d).abs() < 1e-5 && (w[1] - h.origin_y_m - d).abs() < 1e-5);
    }

    /// On the real file the processing unit's own MRZ positions are the `#SPO` fixes
    /// interpolated linearly to the MRZ header time: the reader's interpolation reproduces the
    /// five pings between the file's two fixes to a millimetre. (The 20 pings before the first
    /// fix, up to 0.79 s before it, would be 1.56 m off held at it: the MRZ's own position,
    /// which the reader keeps, is better there.)
    #[test]
    fn spo_interpolation_reproduces_the_mrz_positions() {
        use crate::sonar::kongsberg::NavQueue;
        let Some(bytes) = file_bytes() else {
            return;
        };
        let mut nav = NavQueue::default();
        for o in testdata::kmall_offsets(&bytes, b"#SPO") {
            let n = u32_at(&bytes, o).expect("length") as usize;
            let f = decode_spo(&bytes[o..o + n]).expect("decodes");
            nav.add_fix(Fix {
                t_ns: f.time_ns,
                lat: f.lat_deg,
                lon: f.lon_deg,
            });
        }
        let mut bracketed = 0;
        let mut worst_held = 0f64;
        for o in testdata::kmall_offsets(&bytes, b"#MRZ") {
            let n = u32_at(&bytes, o).expect("length") as usize;
            let m = decode_mrz(&bytes[o..o + n]).expect("decodes");
            let mut p = m.to_raw_ping();
            (p.lat_deg, p.lon_deg) = (f64::NAN, f64::NAN);
            nav.push_ping(p);
            let (p, placed) = nav.pop_ready(true).expect("settled");
            let (dx, dy) =
                crate::sonar::raw::local_xy(p.lat_deg, p.lon_deg, m.latitude_deg, m.longitude_deg);
            match placed {
                crate::sonar::kongsberg::Placed::Interpolated => {
                    assert!(dx.hypot(dy) < 0.001, "{dx} {dy}");
                    bracketed += 1;
                }
                _ => worst_held = worst_held.max(dx.hypot(dy)),
            }
        }
        assert_eq!(bracketed, 5);
        assert!((worst_held - 1.56).abs() < 0.01, "{worst_held}");
    }

    /// Splits a complete MRZ (version 3) into `k` partitions as the PU does.
    fn split(d: &[u8], k: usize) -> Vec<Vec<u8>> {
        let cmn_len = usize::from(u16::from_le_bytes([d[24], d[25]]));
        let cmn = &d[24..24 + cmn_len];
        let payload = &d[24 + cmn_len..d.len() - 4];
        let step = payload.len().div_ceil(k);
        payload
            .chunks(step)
            .enumerate()
            .map(|(i, chunk)| {
                let mut p = d[..20].to_vec();
                p.extend_from_slice(&(k as u16).to_le_bytes());
                p.extend_from_slice(&(i as u16 + 1).to_le_bytes());
                p.extend_from_slice(cmn);
                p.extend_from_slice(chunk);
                let n = (p.len() + 4) as u32;
                p[..4].copy_from_slice(&n.to_le_bytes());
                p.extend_from_slice(&n.to_le_bytes());
                p
            })
            .collect()
    }

    #[test]
    fn assembler_reorders_dedups_and_expires() {
        let Some(bytes) = file_bytes() else { return };
        let mrz = testdata::kmall_offsets(&bytes, b"#MRZ");
        let whole: Vec<&[u8]> = mrz[..3]
            .iter()
            .map(|&o| &bytes[o..o + u32_at(&bytes, o).expect("length") as usize])
            .collect();
        let mut parts: Vec<(usize, Vec<u8>)> = Vec::new();
        for (ping, d) in whole.iter().enumerate() {
            parts.extend(split(d, 4).into_iter().map(|p| (ping, p)));
        }
        // Lose one partition of the second ping, duplicate two, shuffle.
        parts.retain(|(ping, p)| !(*ping == 1 && p[22] == 3));
        parts.push(parts[0].clone());
        parts.push(parts[6].clone());
        testdata::shuffle(&mut parts, 7);

        let timeout = 1_000_000_000;
        let mut asm = MrzAssembler::new(timeout);
        let mut done = Vec::new();
        for (i, (_, p)) in parts.iter().enumerate() {
            if let Some(d) = asm.push_datagram(p, i as u64).expect("well formed") {
                done.push(d);
            }
        }
        assert_eq!(done.len(), 2);
        for d in &done {
            assert!(whole.contains(&d.as_slice()), "reassembly is byte-exact");
        }
        assert_eq!(asm.stats().duplicates, 2);
        assert_eq!(asm.pending(), 1);
        assert_eq!(asm.expire(timeout), 0, "not stale yet");
        assert_eq!(asm.expire(timeout + 100), 1);
        assert_eq!((asm.pending(), asm.stats().expired), (0, 1));

        // The ping form agrees with the file reader.
        let mut asm = MrzAssembler::new(timeout);
        let mut ping = None;
        for p in split(whole[0], 5).iter().rev() {
            ping = asm.push(p, 0).expect("well formed").or(ping);
        }
        let (file_pings, _, _) = read_kmall(&bytes);
        assert_eq!(ping.as_ref(), Some(&file_pings[0]));

        // A file of partitions reads like the merged file.
        let mut split_file = Vec::new();
        let mut o = 0;
        while o < bytes.len() {
            let n = u32_at(&bytes, o).expect("length") as usize;
            let d = &bytes[o..o + n];
            if &d[4..8] == b"#MRZ" {
                split(d, 3)
                    .iter()
                    .for_each(|p| split_file.extend_from_slice(p));
            } else {
                split_file.extend_from_slice(d);
            }
            o += n;
        }
        let (pings, errors, stats) = read_kmall(&split_file);
        assert_eq!((errors, stats.partial_pings_dropped), (0, 0));
        assert_eq!(pings, file_pings);
    }

    #[test]
    fn assembler_refuses_nonsense() {
        let mut asm = MrzAssembler::new(10);
        assert!(asm.push(b"", 0).is_err());
        assert!(asm.push(&[0u8; 64], 0).is_err());
        let Some(bytes) = file_bytes() else { return };
        let o = testdata::kmall_offsets(&bytes, b"#MRZ")[0];
        let d = &bytes[o..o + u32_at(&bytes, o).expect("length") as usize];
        let mut bad = split(d, 2)[0].clone();
        bad[22] = 3; // part 3 of 2
        assert!(matches!(
            asm.push(&bad, 0),
            Err(ReadError::Malformed {
                what: Malformation::BadPartition,
                ..
            })
        ));
        assert_eq!(asm.stats().rejected, 3);
    }

    /// Two copies of a real MRZ posing as the rx fans of one ping, the
    /// starboard fan first, then an ordinary ping, then a lone fan: one
    /// merged ping of 1024 beams in fan order, then the other two.
    #[test]
    fn rx_fans_are_merged() {
        let Some(bytes) = file_bytes() else { return };
        let mrz = testdata::kmall_offsets(&bytes, b"#MRZ");
        let datagram =
            |i: usize| &bytes[mrz[i]..mrz[i] + u32_at(&bytes, mrz[i]).expect("length") as usize];
        let fan = |index: u8| {
            let mut d = datagram(0).to_vec();
            d[28] = 2; // rxFansPerPing
            d[29] = index; // rxFanIndex
            d
        };
        let mut stream = fan(1);
        stream.extend_from_slice(&fan(0));
        stream.extend_from_slice(datagram(1));
        stream.extend_from_slice(&fan(0));
        let (pings, errors, _) = read_kmall(&stream);
        let (file_pings, _, _) = read_kmall(&bytes);
        assert_eq!((pings.len(), errors), (3, 0));
        assert_eq!(pings[0].beams.len(), 1024);
        assert!(
            pings[0]
                .beams
                .iter()
                .enumerate()
                .all(|(i, b)| b.beam == i as u32)
        );
        let depth = |p: &RawPing, i: usize| p.beams[i].depth_m;
        assert_eq!(depth(&pings[0], 600), depth(&file_pings[0], 88));
        assert_eq!(pings[1], file_pings[1]);
        assert_eq!(pings[2], file_pings[0]);
    }

    #[test]
    fn damage_is_counted_and_skipped() {
        let Some(mut bytes) = file_bytes() else {
            return;
        };
        let mrz = testdata::kmall_offsets(&bytes, b"#MRZ");
        // A lying length field and a broken trailing length: two pings lost.
        bytes[mrz[3]..mrz[3] + 4].copy_from_slice(&0x00ff_ffffu32.to_le_bytes());
        let n = u32_at(&bytes, mrz[9]).expect("length") as usize;
        bytes[mrz[9] + n - 2] ^= 0x40;
        let (pings, errors, stats) = read_kmall(&bytes);
        assert_eq!((pings.len(), errors), (23, 0));
        assert_eq!(stats.skipped_damaged, 2);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
            let (_, _, stats) = read_kmall(&bytes);
            prop_assert!(stats.peak_buffer_bytes as usize <= MAX_DATAGRAM_BYTES + 64 * 1024);
            let mut asm = MrzAssembler::new(5);
            let _ = asm.push(&bytes, 0);
        }

        #[test]
        fn mutated_file_never_panics(seed in any::<u64>(), edits in 1usize..24) {
            let Some(mut bytes) = file_bytes() else { return Ok(()) };
            let offsets = testdata::kmall_offsets(&bytes, b"#MRZ");
            testdata::mutate(&mut bytes, seed, edits, &offsets);
            let before = testdata::alloc::reset();
            let (pings, errors) = testdata::drain(&mut KmallReader::new(&bytes[..]));
            let grown = testdata::alloc::peak().saturating_sub(before);
            prop_assert!(pings + errors < 1000);
            prop_assert!(grown <= 3 * MAX_DATAGRAM_BYTES, "grew {grown} bytes");
        }

        #[test]
        fn mutated_partitions_never_panic(seed in any::<u64>(), edits in 1usize..8) {
            let Some(bytes) = file_bytes() else { return Ok(()) };
            let o = testdata::kmall_offsets(&bytes, b"#MRZ")[0];
            let d = &bytes[o..o + u32_at(&bytes, o).expect("length") as usize];
            let mut asm = MrzAssembler::new(3);
            for (i, mut p) in split(d, 4).into_iter().enumerate() {
                let len = p.len();
                testdata::mutate(&mut p, seed ^ i as u64, edits, &[0]);
                prop_assert!(p.len() <= len);
                let _ = asm.push(&p, i as u64);
            }
            asm.expire(u64::MAX);
            prop_assert_eq!(asm.pending(), 0);
        }
    }
}
