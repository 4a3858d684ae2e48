//! What the `.all` and `.kmall` readers share: the error type naming the byte offset and the
//! datagram type, a bounded sliding read buffer (so a reader can look at a whole datagram,
//! reject it and resynchronise without seeking), little-endian field access that never
//! panics, and the position track that interpolates fixes to ping time.

use std::collections::VecDeque;
use std::fmt;
use std::io::{self, Read};

use super::raw::{RawPing, ReadStats, wrap_deg};

/// The type of a datagram, as named in errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DatagramType {
    /// A `.all` datagram type byte, e.g. `b'X'`.
    All(u8),
    /// A `.kmall` datagram type, e.g. `*b"#MRZ"`.
    Kmall([u8; 4]),
    /// Not known (the damage is before the type could be read).
    Unknown,
}

impl fmt::Display for DatagramType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DatagramType::All(t) if t.is_ascii_graphic() => {
                write!(f, ".all '{}' (0x{t:02X})", *t as char)
            }
            DatagramType::All(t) => write!(f, ".all 0x{t:02X}"),
            DatagramType::Kmall(t) => {
                f.write_str(".kmall ")?;
                for &c in t {
                    if c.is_ascii_graphic() {
                        write!(f, "{}", c as char)?;
                    } else {
                        write!(f, "\\x{c:02X}")?;
                    }
                }
                Ok(())
            }
            DatagramType::Unknown => f.write_str("unknown datagram"),
        }
    }
}

/// What is wrong inside a well-framed datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Malformation {
    /// A field or array runs past the end of the datagram.
    TooShort,
    /// A declared struct size is smaller than the fields this reader needs.
    StructTooSmall,
    /// The date or time of day is out of range.
    BadTime,
    /// The partition numbers of a `.kmall` M datagram are inconsistent.
    BadPartition,
    /// The datagram is not of the type this function decodes.
    WrongType,
    /// The length field disagrees with the bytes given or exceeds the cap.
    BadLength,
}

impl fmt::Display for Malformation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Malformation::TooShort => "a field runs past the end of the datagram",
            Malformation::StructTooSmall => "a declared struct size is too small",
            Malformation::BadTime => "date or time out of range",
            Malformation::BadPartition => "inconsistent partition numbers",
            Malformation::WrongType => "not the datagram type expected",
            Malformation::BadLength => "length field disagrees with the data or exceeds the cap",
        })
    }
}

/// Errors of the readers. Each names the byte offset of the datagram in the
/// stream (0 for a datagram handed over on its own) and its type.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadError {
    /// The underlying reader failed.
    #[error("I/O error at byte {offset}: {source}")]
    Io {
        /// Stream offset where the read was attempted.
        offset: u64,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A `.all` datagram whose checksum does not match; it was skipped.
    #[error("{datagram_type} at byte {offset}: checksum 0x{found:04X}, computed 0x{computed:04X}")]
    Checksum {
        /// Stream offset of the datagram's length field.
        offset: u64,
        /// Type of the datagram.
        datagram_type: DatagramType,
        /// Checksum stored in the datagram.
        found: u16,
        /// Checksum computed over the datagram body.
        computed: u16,
    },
    /// A well-framed datagram whose body cannot be decoded; it was skipped.
    #[error("{datagram_type} at byte {offset}: {what}")]
    Malformed {
        /// Stream offset of the datagram's length field.
        offset: u64,
        /// Type of the datagram.
        datagram_type: DatagramType,
        /// What is wrong.
        what: Malformation,
    },
    /// The stream ends inside a datagram.
    #[error("{datagram_type} at byte {offset}: stream ends inside the datagram")]
    Truncated {
        /// Stream offset of the datagram's length field.
        offset: u64,
        /// Type of the datagram, as far as it could be read.
        datagram_type: DatagramType,
    },
}

/// Bytes asked of the inner reader at a time.
const CHUNK: usize = 64 * 1024;

/// A sliding window over a byte stream. Holds at most `cap + CHUNK` bytes.
pub(crate) struct Window<R> {
    inner: R,
    buf: Vec<u8>,
    start: usize,
    end: usize,
    /// Stream offset of `buf[start]`.
    offset: u64,
    eof: bool,
    peak: usize,
}

impl<R: Read> Window<R> {
    pub(crate) fn new(inner: R) -> Self {
        Window {
            inner,
            buf: Vec::new(),
            start: 0,
            end: 0,
            offset: 0,
            eof: false,
            peak: 0,
        }
    }

    /// Stream offset of the first unconsumed byte.
    pub(crate) fn offset(&self) -> u64 {
        self.offset
    }

    /// Largest buffer held so far, bytes.
    pub(crate) fn peak(&self) -> usize {
        self.peak
    }

    /// The unconsumed bytes held.
    pub(crate) fn data(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }

    /// Makes at least `need` bytes available; `Ok(false)` if the stream ends
    /// first. The caller bounds `need` by its datagram cap.
    pub(crate) fn fill(&mut self, need: usize) -> io::Result<bool> {
        while self.end - self.start < need {
            if self.eof {
                return Ok(false);
            }
            if self.buf.len() - self.start < need.max(CHUNK) {
                // Slide the live bytes to the front, then grow if still short.
                self.buf.copy_within(self.start..self.end, 0);
                self.end -= self.start;
                self.start = 0;
                let want = need.max(CHUNK);
                if self.buf.len() < want {
                    self.buf.resize(want, 0);
                    self.peak = self.peak.max(self.buf.len());
                }
            }
            match self.inner.read(&mut self.buf[self.end..]) {
                Ok(0) => self.eof = true,
                Ok(n) => self.end += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(true)
    }

    /// Drops `n` bytes from the front.
    pub(crate) fn consume(&mut self, n: usize) {
        let n = n.min(self.end - self.start);
        self.start += n;
        self.offset += n as u64;
        if self.start == self.end {
            self.start = 0;
            self.end = 0;
        }
    }
}

/// What both Kongsberg readers keep around the framing of their stream: the window, the
/// counts, the errors waiting to be returned, the pings waiting for a position fix, and the
/// state of a resynchronisation or a truncated tail.
pub(crate) struct Scanner<R> {
    pub(crate) win: Window<R>,
    pub(crate) stats: ReadStats,
    pub(crate) nav: NavQueue,
    pub(crate) errors: VecDeque<ReadError>,
    pub(crate) eof: bool,
    resyncing: bool,
    truncated: Option<(u64, DatagramType)>,
}

impl<R: Read> Scanner<R> {
    pub(crate) fn new(inner: R) -> Self {
        Scanner {
            win: Window::new(inner),
            stats: ReadStats::default(),
            nav: NavQueue::default(),
            errors: VecDeque::new(),
            eof: false,
            resyncing: false,
            truncated: None,
        }
    }

    /// Drops `n` bytes as damage, counting one damaged datagram per stretch.
    pub(crate) fn skip_damaged(&mut self, n: usize) {
        if !self.resyncing {
            self.stats.skipped_damaged += 1;
            self.resyncing = true;
        }
        self.stats.resync_bytes += n as u64;
        self.win.consume(n);
    }

    /// Makes the `need` bytes of a datagram header available; `None` at the end of the stream
    /// (an I/O error queued, or a tail too short for a header counted as damage).
    pub(crate) fn header(&mut self, need: usize) -> Option<u64> {
        let offset = self.win.offset();
        let filled = self.win.fill(need);
        self.stats.peak_buffer_bytes = self.win.peak() as u64;
        match filled {
            Err(source) => {
                self.errors.push_back(ReadError::Io { offset, source });
                None
            }
            Ok(false) => {
                let rest = self.win.data().len();
                if rest > 0 {
                    self.skip_damaged(rest);
                }
                None
            }
            Ok(true) => Some(offset),
        }
    }

    /// Makes the whole `total` bytes of a believable datagram at `offset` available:
    /// `Some(true)` if they are, `Some(false)` if the stream ends first (a truncated tail,
    /// unless a good datagram turns up later; one byte skipped), `None` on an I/O error.
    pub(crate) fn datagram(
        &mut self,
        total: usize,
        offset: u64,
        kind: DatagramType,
    ) -> Option<bool> {
        match self.win.fill(total) {
            Err(source) => {
                self.errors.push_back(ReadError::Io { offset, source });
                None
            }
            Ok(false) => {
                self.truncated.get_or_insert((offset, kind));
                self.skip_damaged(1);
                Some(false)
            }
            Ok(true) => {
                self.stats.peak_buffer_bytes = self.win.peak() as u64;
                Some(true)
            }
        }
    }

    /// Framing holds again: a whole datagram was found.
    pub(crate) fn framed(&mut self) {
        self.resyncing = false;
        self.truncated = None;
    }

    /// Counts and queues the error of a well-framed datagram that could not be decoded.
    pub(crate) fn malformed(
        &mut self,
        offset: u64,
        datagram_type: DatagramType,
        what: Malformation,
    ) {
        self.stats.skipped_damaged += 1;
        self.errors.push_back(ReadError::Malformed {
            offset,
            datagram_type,
            what,
        });
    }

    /// The next error queued or ping settled, counting the ping and how it was positioned.
    pub(crate) fn ready(&mut self) -> Option<Result<RawPing, ReadError>> {
        if let Some(e) = self.errors.pop_front() {
            return Some(Err(e));
        }
        let (ping, placed) = self.nav.pop_ready(self.eof)?;
        match placed {
            Placed::Own => {}
            Placed::Interpolated => self.stats.pings_interpolated += 1,
            Placed::Held { outside_ns } => {
                self.stats.pings_held += 1;
                if outside_ns as f64 > MAX_POSITION_HOLD_S * 1e9 {
                    self.stats.pings_held_beyond_limit += 1;
                }
            }
            Placed::Unknown => self.stats.pings_without_position += 1,
        }
        self.stats.pings += 1;
        self.stats.soundings += ping.beams.len() as u64;
        Some(Ok(ping))
    }

    /// At the end of the stream: the truncated tail, once, if there is one.
    pub(crate) fn truncation(&mut self) -> Option<Result<RawPing, ReadError>> {
        self.truncated.take().map(|(offset, datagram_type)| {
            Err(ReadError::Truncated {
                offset,
                datagram_type,
            })
        })
    }
}

/// Bounds-checked little-endian field access over one datagram.
#[derive(Clone, Copy)]
pub(crate) struct Le<'a>(pub(crate) &'a [u8]);

impl Le<'_> {
    pub(crate) fn bytes<const N: usize>(&self, at: usize) -> Result<[u8; N], Malformation> {
        let end = at.checked_add(N).ok_or(Malformation::TooShort)?;
        self.0
            .get(at..end)
            .and_then(|s| s.try_into().ok())
            .ok_or(Malformation::TooShort)
    }
    pub(crate) fn u8(&self, at: usize) -> Result<u8, Malformation> {
        Ok(self.bytes::<1>(at)?[0])
    }
    pub(crate) fn i8(&self, at: usize) -> Result<i8, Malformation> {
        Ok(i8::from_le_bytes(self.bytes(at)?))
    }
    pub(crate) fn u16(&self, at: usize) -> Result<u16, Malformation> {
        Ok(u16::from_le_bytes(self.bytes(at)?))
    }
    pub(crate) fn i16(&self, at: usize) -> Result<i16, Malformation> {
        Ok(i16::from_le_bytes(self.bytes(at)?))
    }
    pub(crate) fn u32(&self, at: usize) -> Result<u32, Malformation> {
        Ok(u32::from_le_bytes(self.bytes(at)?))
    }
    pub(crate) fn i32(&self, at: usize) -> Result<i32, Malformation> {
        Ok(i32::from_le_bytes(self.bytes(at)?))
    }
    pub(crate) fn f32(&self, at: usize) -> Result<f32, Malformation> {
        Ok(f32::from_le_bytes(self.bytes(at)?))
    }
    pub(crate) fn f64(&self, at: usize) -> Result<f64, Malformation> {
        Ok(f64::from_le_bytes(self.bytes(at)?))
    }
}

/// Reads a little-endian u32 at `at` of a slice known to be long enough.
pub(crate) fn u32_at(d: &[u8], at: usize) -> Option<u32> {
    Le(d).u32(at).ok()
}

/// Days since the Unix epoch of a proleptic Gregorian date (Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Nanoseconds since the epoch of a `.all` date (YYYYMMDD) and time of day
/// (ms since midnight). Dates before 1970 or implausible fields are rejected.
pub(crate) fn all_time_ns(date: u32, ms: u32) -> Result<u64, Malformation> {
    let (y, m, d) = (date / 10_000, date / 100 % 100, date % 100);
    // A leap second may push the time of day to 86 400 999 ms.
    if !(1970..=2200).contains(&y)
        || !(1..=12).contains(&m)
        || !(1..=31).contains(&d)
        || ms > 86_401_000
    {
        return Err(Malformation::BadTime);
    }
    let days = days_from_civil(i64::from(y), i64::from(m), i64::from(d));
    let days = u64::try_from(days).map_err(|_| Malformation::BadTime)?;
    Ok(days * 86_400_000_000_000 + u64::from(ms) * 1_000_000)
}

/// A position fix.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fix {
    pub(crate) t_ns: u64,
    pub(crate) lat: f64,
    pub(crate) lon: f64,
}

/// Fixes older than this before the newest are dropped (once no pending ping
/// needs them), bounding memory on long files.
const FIX_KEEP_NS: u64 = 120 * 1_000_000_000;
/// Hard bound on fixes held, whatever their times.
const MAX_FIXES: usize = 100_000;
/// A ping waits for a later fix at most while this many pings are queued...
pub(crate) const MAX_PENDING_PINGS: usize = 256;
/// ... and while the queued pings hold at most this many beams.
const MAX_PENDING_BEAMS: usize = 1 << 18;

/// A ping outside the span of the position fixes by more than this is counted
/// (`ReadStats::pings_held_beyond_limit`), seconds. It is given the nearest
/// fix's position either way (no extrapolation): its error is the vessel's
/// speed times the time outside, 1.3 m at 2.5 knots and 2.6 m at 5 knots for
/// this limit. One second is the interval of the slowest position input a
/// Kongsberg unit takes (1 Hz), so a ping before a file's first fix or after
/// its last is counted only when at least one fix should have been between.
pub const MAX_POSITION_HOLD_S: f64 = 1.0;

/// How a ping's position was settled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Placed {
    /// The ping datagram's own (`.kmall` `#MRZ`).
    Own,
    /// Linear interpolation between the fixes before and after its time.
    Interpolated,
    /// The nearest fix's, the ping being `outside_ns` before the first fix
    /// or after the last one held.
    Held {
        /// Time from the ping to the nearest fix, ns.
        outside_ns: u64,
    },
    /// No fix at all: NaN.
    Unknown,
}

/// Pings waiting for the position fix after them, and the fixes around.
///
/// A ping whose position is NaN is held until a fix at or after its time
/// arrives, the stream ends, or the queue is full (256 pings or 2^18
/// beams); it then gets the linear interpolation in time between the fixes
/// before and after it, or the nearest fix when it lies outside their span
/// (counted when by more than [`MAX_POSITION_HOLD_S`]; NaN if there is no
/// fix). Interpolating latitude and longitude linearly (longitude across the
/// antimeridian by its wrapped difference) is interpolating the local x and
/// y: [`super::raw::local_xy`] is affine in both, its cosine taken at the
/// frame's origin, so the ping lies on the segment between the two fixes'
/// local positions, at the fraction of the time between them.
#[derive(Default)]
pub(crate) struct NavQueue {
    fixes: VecDeque<Fix>,
    pending: VecDeque<RawPing>,
    pending_beams: usize,
}

impl NavQueue {
    pub(crate) fn add_fix(&mut self, fix: Fix) {
        // Fixes normally arrive in time order; insert in place otherwise.
        match self.fixes.back() {
            Some(last) if fix.t_ns < last.t_ns => {
                let at = self.fixes.partition_point(|f| f.t_ns <= fix.t_ns);
                self.fixes.insert(at, fix);
            }
            _ => self.fixes.push_back(fix),
        }
        self.prune();
    }

    pub(crate) fn push_ping(&mut self, ping: RawPing) {
        self.pending_beams += ping.beams.len();
        self.pending.push_back(ping);
    }

    /// The next ping whose position can be settled, in arrival order, and how
    /// it was.
    pub(crate) fn pop_ready(&mut self, eof: bool) -> Option<(RawPing, Placed)> {
        let front = self.pending.front()?;
        let known = front.lat_deg.is_finite() && front.lon_deg.is_finite();
        let later_fix = self.fixes.back().is_some_and(|f| f.t_ns >= front.time_ns);
        let full = self.pending.len() > MAX_PENDING_PINGS || self.pending_beams > MAX_PENDING_BEAMS;
        if !(known || later_fix || eof || full) {
            return None;
        }
        let mut ping = self.pending.pop_front()?;
        self.pending_beams -= ping.beams.len();
        let placed = if known {
            Placed::Own
        } else {
            let (position, placed) = self.position_at(ping.time_ns);
            if let Some((lat, lon)) = position {
                ping.lat_deg = lat;
                ping.lon_deg = lon;
            }
            placed
        };
        self.prune();
        Some((ping, placed))
    }

    /// The position at time `t` from the fixes held, and how it was found.
    fn position_at(&self, t: u64) -> (Option<(f64, f64)>, Placed) {
        let after = self.fixes.partition_point(|f| f.t_ns < t);
        let b = self.fixes.get(after);
        let a = after.checked_sub(1).and_then(|i| self.fixes.get(i));
        match (a, b) {
            (None, None) => (None, Placed::Unknown),
            // A ping at the first fix's own time is that fix's position.
            (None, Some(f)) if f.t_ns == t => (Some((f.lat, f.lon)), Placed::Interpolated),
            (Some(f), None) | (None, Some(f)) => (
                Some((f.lat, f.lon)),
                Placed::Held {
                    outside_ns: f.t_ns.abs_diff(t),
                },
            ),
            (Some(a), Some(b)) => {
                let span = (b.t_ns - a.t_ns) as f64;
                let w = if span > 0.0 {
                    (t - a.t_ns) as f64 / span
                } else {
                    0.0
                };
                let lat = a.lat + w * (b.lat - a.lat);
                let lon = wrap_deg(a.lon + w * wrap_deg(b.lon - a.lon));
                (Some((lat, lon)), Placed::Interpolated)
            }
        }
    }

    fn prune(&mut self) {
        let newest = self.fixes.back().map_or(0, |f| f.t_ns);
        let oldest_needed = self.pending.iter().map(|p| p.time_ns).min();
        while self.fixes.len() > 2 {
            let second = self.fixes[1].t_ns;
            let old = second.saturating_add(FIX_KEEP_NS) < newest;
            let unneeded = oldest_needed.is_none_or(|t| second <= t);
            if (old && unneeded) || self.fixes.len() > MAX_FIXES {
                self.fixes.pop_front();
            } else {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sonar::raw::local_xy;

    #[test]
    fn civil_dates() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        // The time of the EM710 file's first position datagram.
        assert_eq!(
            all_time_ns(20200107, 14_104_036).ok(),
            Some(1_578_369_304_036_000_000)
        );
        assert!(all_time_ns(20201301, 0).is_err());
    }

    fn ping(t: u64) -> RawPing {
        RawPing {
            ping_counter: 0,
            time_ns: t,
            lat_deg: f64::NAN,
            lon_deg: f64::NAN,
            heading_deg: 0.0,
            beams: vec![],
        }
    }

    #[test]
    fn interpolates_and_clamps() {
        let mut q = NavQueue::default();
        q.push_ping(ping(5));
        assert!(q.pop_ready(false).is_none());
        q.add_fix(Fix {
            t_ns: 10,
            lat: 1.0,
            lon: 2.0,
        });
        let (p, placed) = q.pop_ready(false).expect("a fix after the ping exists");
        assert_eq!((p.lat_deg, p.lon_deg), (1.0, 2.0));
        assert_eq!(placed, Placed::Held { outside_ns: 5 });
        q.add_fix(Fix {
            t_ns: 20,
            lat: 2.0,
            lon: 4.0,
        });
        q.push_ping(ping(15));
        let (p, placed) = q.pop_ready(false).expect("bracketed");
        assert!((p.lat_deg - 1.5).abs() < 1e-12 && (p.lon_deg - 3.0).abs() < 1e-12);
        assert_eq!(placed, Placed::Interpolated);
        q.push_ping(ping(30));
        assert!(q.pop_ready(false).is_none());
        let (p, placed) = q.pop_ready(true).expect("end of stream settles it");
        assert_eq!((p.lat_deg, p.lon_deg), (2.0, 4.0));
        assert_eq!(placed, Placed::Held { outside_ns: 10 });
        // A ping at a fix's own time is that fix, whether it is the first or not.
        for t in [10, 20] {
            q.push_ping(ping(t));
            let (p, placed) = q.pop_ready(true).expect("settled");
            assert_eq!(placed, Placed::Interpolated);
            assert_eq!(p.lat_deg, if t == 10 { 1.0 } else { 2.0 });
        }
        // Without any fix, a ping has no position.
        let mut empty = NavQueue::default();
        empty.push_ping(ping(1));
        let (p, placed) = empty.pop_ready(true).expect("end of stream");
        assert!(p.lat_deg.is_nan() && placed == Placed::Unknown);
    }

    #[test]
    fn pings_beyond_the_hold_limit_are_counted() {
        // Fixes at 1 s and 2 s; pings at 0.5 s (held 0.5 s), 1.5 s (interpolated), 3.5 s (held
        // 1.5 s, beyond the limit) and a ping with a position of its own.
        let s = 1_000_000_000u64;
        let mut scan = Scanner::new(&[][..]);
        scan.nav.push_ping(ping(s / 2));
        scan.nav.add_fix(Fix {
            t_ns: s,
            lat: 1.0,
            lon: 2.0,
        });
        scan.nav.push_ping(ping(3 * s / 2));
        scan.nav.add_fix(Fix {
            t_ns: 2 * s,
            lat: 1.001,
            lon: 2.0,
        });
        scan.nav.push_ping(ping(7 * s / 2));
        let mut own = ping(4 * s);
        (own.lat_deg, own.lon_deg) = (5.0, 6.0);
        scan.nav.push_ping(own);
        scan.eof = true;
        let lats: Vec<f64> = std::iter::from_fn(|| scan.ready())
            .map(|p| p.expect("no error").lat_deg)
            .collect();
        assert_eq!(lats, [1.0, 1.0005, 1.001, 5.0]);
        let st = &scan.stats;
        assert_eq!(
            (
                st.pings,
                st.pings_interpolated,
                st.pings_held,
                st.pings_held_beyond_limit
            ),
            (4, 1, 2, 1)
        );
        assert_eq!(st.pings_without_position, 0);
        const { assert!(MAX_POSITION_HOLD_S > 0.5 && MAX_POSITION_HOLD_S < 1.5) };
    }

    proptest::proptest! {
        // A fixed seed, so every run and machine tries the same cases (STYLE: seeded randomness).
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 512,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5b0),
            ..Default::default()
        })]

        /// A ping between two fixes lies on the segment between their local positions, at the
        /// fraction of the time between them (across the antimeridian too); one outside their
        /// span is at the nearest fix.
        #[test]
        fn interpolation_lies_on_the_segment(
            lat in -80.0f64..80.0,
            lon in -180.0f64..180.0,
            dlat in -0.05f64..0.05,
            dlon in -0.05f64..0.05,
            t0 in 0u64..1u64 << 62,
            span in 1u64..20_000_000_000,
            w in 0.0f64..=1.0,
            outside in 1u64..10_000_000_000,
        ) {
            let a = Fix { t_ns: t0, lat, lon };
            let b = Fix { t_ns: t0 + span, lat: lat + dlat, lon: wrap_deg(lon + dlon) };
            let mut q = NavQueue::default();
            q.add_fix(a);
            q.add_fix(b);
            let t = t0 + (w * span as f64) as u64;
            let (pos, placed) = q.position_at(t);
            let (plat, plon) = pos.expect("two fixes");
            proptest::prop_assert_eq!(placed, Placed::Interpolated);
            let f = (t - t0) as f64 / span as f64;
            let (bx, by) = local_xy(b.lat, b.lon, a.lat, a.lon);
            let (x, y) = local_xy(plat, plon, a.lat, a.lon);
            // On the segment at f: within a micrometre (the fixes are up to 5.6 km apart).
            proptest::prop_assert!((x - f * bx).abs() < 1e-6 && (y - f * by).abs() < 1e-6,
                "{x} {y} vs {} {}", f * bx, f * by);
            let before = t0.checked_sub(outside);
            if let Some(tb) = before {
                let (pos, placed) = q.position_at(tb);
                proptest::prop_assert_eq!(pos, Some((a.lat, a.lon)));
                proptest::prop_assert_eq!(placed, Placed::Held { outside_ns: outside });
            }
            let (pos, placed) = q.position_at(b.t_ns + outside);
            proptest::prop_assert_eq!(pos, Some((b.lat, b.lon)));
            proptest::prop_assert_eq!(placed, Placed::Held { outside_ns: outside });
        }
    }

    #[test]
    fn window_slides_and_bounds() {
        let data: Vec<u8> = (0..200_000u32).map(|i| i as u8).collect();
        let mut w = Window::new(&data[..]);
        assert!(w.fill(100_000).unwrap_or(false));
        w.consume(90_000);
        assert_eq!(w.offset(), 90_000);
        assert!(w.fill(110_000).unwrap_or(false));
        assert_eq!(w.data()[0], (90_000u32 % 256) as u8);
        assert!(!w.fill(110_001).unwrap_or(true));
        assert!(w.peak() <= 110_001.max(CHUNK));
    }

    #[test]
    fn datagram_types_display() {
        assert_eq!(DatagramType::All(b'X').to_string(), ".all 'X' (0x58)");
        assert_eq!(DatagramType::Kmall(*b"#MRZ").to_string(), ".kmall #MRZ");
    }
}
