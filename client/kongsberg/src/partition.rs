//! Splitting a complete `#MRZ` datagram into the partitions a Kongsberg processing unit sends
//! when a datagram is larger than a UDP packet, and reading the datagrams of a `.kmall` file.
//!
//! Kongsberg's KMALL datagram description: every partition is a datagram of its own, with the
//! 20-byte header of the whole (same type, version, system and time), then the partition
//! struct `EMdgmMpartition` (u16 numOfDgms, u16 dgmNum from 1), then its share of the body,
//! then its own length repeated. From `#MRZ` version 3 on, every partition repeats the common
//! part `EMdgmMbody` after the partition struct; before that only the first one has it.
//! This is exactly what `swathclean_formats::sonar::kmall::MrzAssembler` takes apart again,
//! and the unit tests check that the two round-trip byte for byte.

use std::io::Read;
use swathclean_formats::sonar::kmall::{MAX_DATAGRAM_BYTES, MAX_PARTITIONS};

/// The largest UDP payload over IPv4, bytes.
pub const UDP_MAX_PAYLOAD: usize = 65_507;

/// The datagram header, bytes.
const HEADER: usize = 20;
/// The header and the partition struct, bytes.
const PARTITION_END: usize = 24;

/// Why a datagram could not be split.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MrzSplitError {
    /// It is not a whole, unpartitioned `#MRZ` datagram (the length fields, the type or the
    /// partition struct say otherwise).
    #[error("not a whole #MRZ datagram")]
    NotWholeMrz,
    /// The limit leaves no room for data after a partition's header, partition struct and
    /// common part.
    #[error(
        "a partition of at most {max_bytes} bytes has no room for data after its {overhead} bytes of headers"
    )]
    LimitTooSmall {
        /// The limit asked for, bytes.
        max_bytes: usize,
        /// The bytes every partition repeats, bytes.
        overhead: usize,
    },
    /// More partitions would be needed than a receiver accepts.
    #[error("{needed} partitions needed, more than the {max} a receiver accepts")]
    TooManyPartitions {
        /// Partitions needed at the limit asked for.
        needed: usize,
        /// `MAX_PARTITIONS`.
        max: usize,
    },
}

fn u16_at(d: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(d.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(d: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(d.get(at..at + 4)?.try_into().ok()?))
}

/// Whether `datagram` is a well-framed `#MRZ` datagram (length fields agree), and if so its
/// partition numbers `(numOfDgms, dgmNum)`.
pub fn mrz_partition(datagram: &[u8]) -> Option<(u16, u16)> {
    let n = datagram.len();
    let framed = n >= PARTITION_END + 4
        && u32_at(datagram, 0) == Some(n as u32)
        && u32_at(datagram, n - 4) == Some(n as u32)
        && datagram.get(4..8) == Some(b"#MRZ".as_slice());
    if !framed {
        return None;
    }
    Some((u16_at(datagram, 20)?, u16_at(datagram, 22)?))
}

/// Splits a whole `#MRZ` datagram into partitions of at most `max_bytes` bytes each, of about
/// equal size, as a processing unit does; a datagram that already fits is returned as it is.
pub fn split_mrz(datagram: &[u8], max_bytes: usize) -> Result<Vec<Vec<u8>>, MrzSplitError> {
    if mrz_partition(datagram) != Some((1, 1)) {
        return Err(MrzSplitError::NotWholeMrz);
    }
    if datagram.len() <= max_bytes {
        return Ok(vec![datagram.to_vec()]);
    }
    let version = datagram[8];
    let cmn_len = usize::from(u16_at(datagram, PARTITION_END).ok_or(MrzSplitError::NotWholeMrz)?);
    let repeated = if version >= 3 {
        datagram
            .get(PARTITION_END..PARTITION_END + cmn_len)
            .ok_or(MrzSplitError::NotWholeMrz)?
    } else {
        &[]
    };
    let body = &datagram[PARTITION_END + repeated.len()..datagram.len() - 4];
    let overhead = PARTITION_END + repeated.len() + 4;
    let room = max_bytes.saturating_sub(overhead);
    if room == 0 {
        return Err(MrzSplitError::LimitTooSmall {
            max_bytes,
            overhead,
        });
    }
    let needed = body.len().div_ceil(room);
    if needed > usize::from(MAX_PARTITIONS) {
        return Err(MrzSplitError::TooManyPartitions {
            needed,
            max: usize::from(MAX_PARTITIONS),
        });
    }
    let step = body.len().div_ceil(needed);
    Ok(body
        .chunks(step)
        .enumerate()
        .map(|(i, chunk)| {
            let mut part = Vec::with_capacity(overhead + chunk.len());
            part.extend_from_slice(&datagram[..HEADER]);
            // Both fit in u16: `needed` is at most MAX_PARTITIONS.
            part.extend_from_slice(&(needed as u16).to_le_bytes());
            part.extend_from_slice(&(i as u16 + 1).to_le_bytes());
            part.extend_from_slice(repeated);
            part.extend_from_slice(chunk);
            let n = (part.len() + 4) as u32;
            part[..4].copy_from_slice(&n.to_le_bytes());
            part.extend_from_slice(&n.to_le_bytes());
            part
        })
        .collect())
}

/// Why the datagrams of a file could not be read on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KmallFramingError {
    /// The file could not be read.
    #[error("reading at byte {offset}")]
    Io {
        /// Byte offset of the datagram being read.
        offset: u64,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A length field is not that of a `.kmall` datagram, or the trailing length disagrees.
    #[error("the datagram at byte {offset} has a bad length field ({length} bytes)")]
    BadLength {
        /// Byte offset of the datagram.
        offset: u64,
        /// Its length field.
        length: u32,
    },
    /// The file ends inside a datagram.
    #[error("the file ends inside the datagram at byte {offset}")]
    Truncated {
        /// Byte offset of the datagram.
        offset: u64,
    },
}

/// The datagrams of a `.kmall` stream, each whole (from its length field to its trailing
/// length), read one at a time so a file of any size streams.
#[derive(Debug)]
pub struct KmallDatagrams<R> {
    inner: R,
    offset: u64,
    failed: bool,
}

impl<R: Read> KmallDatagrams<R> {
    /// The datagrams of `inner`, from its start.
    pub fn new(inner: R) -> Self {
        Self {
            inner,
            offset: 0,
            failed: false,
        }
    }

    fn read_one(&mut self) -> Result<Option<Vec<u8>>, KmallFramingError> {
        let offset = self.offset;
        let mut length = [0u8; 4];
        let mut got = 0;
        while got < 4 {
            match self.inner.read(&mut length[got..]) {
                Ok(0) if got == 0 => return Ok(None),
                Ok(0) => return Err(KmallFramingError::Truncated { offset }),
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => return Err(KmallFramingError::Io { offset, source }),
            }
        }
        let length = u32::from_le_bytes(length);
        let n = length as usize;
        if !(HEADER + 4..=MAX_DATAGRAM_BYTES).contains(&n) {
            return Err(KmallFramingError::BadLength { offset, length });
        }
        let mut datagram = vec![0u8; n];
        datagram[..4].copy_from_slice(&length.to_le_bytes());
        self.inner
            .read_exact(&mut datagram[4..])
            .map_err(|source| match source.kind() {
                std::io::ErrorKind::UnexpectedEof => KmallFramingError::Truncated { offset },
                _ => KmallFramingError::Io { offset, source },
            })?;
        if u32_at(&datagram, n - 4) != Some(length) {
            return Err(KmallFramingError::BadLength { offset, length });
        }
        self.offset += n as u64;
        Ok(Some(datagram))
    }
}

impl<R: Read> Iterator for KmallDatagrams<R> {
    type Item = Result<Vec<u8>, KmallFramingError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let item = self.read_one().transpose();
        self.failed = matches!(item, Some(Err(_)));
        item
    }
}

/// The test file `shared/realdata/em2040-kmall/em2040.kmall`, searched from this crate
/// upwards (`<ancestor>/shared/realdata` or `<ancestor>/../shared/realdata`).
#[cfg(test)]
pub(crate) fn test_file() -> std::path::PathBuf {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest
        .ancestors()
        .flat_map(|a| [a.join("shared/realdata"), a.join("../shared/realdata")])
        .map(|root| root.join("em2040-kmall/em2040.kmall"))
        .find(|file| file.is_file())
        .expect("shared/realdata/em2040-kmall/em2040.kmall above the crate")
}

#[cfg(test)]
mod tests {
    use super::*;
    use swathclean_formats::sonar::kmall::MrzAssembler;

    fn file_datagrams() -> Vec<Vec<u8>> {
        let file = std::fs::File::open(test_file()).expect("readable");
        KmallDatagrams::new(std::io::BufReader::new(file))
            .collect::<Result<_, _>>()
            .expect("the test file frames")
    }

    fn mrz() -> Vec<Vec<u8>> {
        file_datagrams()
            .into_iter()
            .filter(|d| &d[4..8] == b"#MRZ")
            .collect()
    }

    /// Splits every MRZ of the file at `max_bytes`, feeds the partitions to an assembler in
    /// the order `order` gives, and checks each ping comes back byte for byte.
    #[track_caller]
    fn check(max_bytes: usize, parts_each: Option<usize>, order: fn(&mut Vec<Vec<u8>>)) {
        for whole in mrz() {
            let mut parts = split_mrz(&whole, max_bytes).expect("splits");
            let n = parts.len();
            assert!(parts_each.is_none_or(|each| each == n), "{n} partitions");
            for (i, p) in parts.iter().enumerate() {
                assert!(p.len() <= max_bytes);
                assert_eq!(mrz_partition(p), Some((n as u16, i as u16 + 1)));
            }
            order(&mut parts);
            let mut asm = MrzAssembler::new(1_000);
            let mut done = Vec::new();
            for p in &parts {
                done.extend(asm.push_datagram(p, 0).expect("well formed"));
            }
            assert_eq!(done, vec![whole], "reassembled byte for byte");
            assert_eq!(asm.pending(), 0);
        }
    }

    #[test]
    fn the_file_frames_into_its_datagrams() {
        let all = file_datagrams();
        assert_eq!(all.len(), 36);
        assert_eq!(mrz().len(), 25);
        let bad = [0xffu8, 0xff, 0xff, 0x7f, b'#', b'M'];
        let err = KmallDatagrams::new(&bad[..]).next().expect("an item");
        assert!(matches!(
            err,
            Err(KmallFramingError::BadLength { offset: 0, .. })
        ));
        let mut cut = all.concat();
        cut.truncate(cut.len() - 10);
        let last = KmallDatagrams::new(&cut[..]).last().expect("items");
        assert!(
            matches!(last, Err(KmallFramingError::Truncated { .. })),
            "{last:?}"
        );
    }

    #[test]
    fn partitions_round_trip_through_the_assembler() {
        // The file's MRZ are 75-81 kB: two partitions under the UDP limit, five at 18 kB.
        check(UDP_MAX_PAYLOAD, Some(2), |_| {});
        check(18_000, Some(5), |_| {});
        check(18_000, Some(5), |parts| parts.reverse());
        check(3_000, None, |parts| parts.rotate_left(7));
        check(1 << 20, Some(1), |_| {});
    }

    #[test]
    fn impossible_splits_are_refused() {
        let whole = &mrz()[0];
        assert!(matches!(
            split_mrz(whole, 30),
            Err(MrzSplitError::LimitTooSmall { max_bytes: 30, .. })
        ));
        assert!(matches!(
            split_mrz(whole, 1_000),
            Err(MrzSplitError::TooManyPartitions { max: 64, .. })
        ));
        let parts = split_mrz(whole, 20_000).expect("splits");
        assert_eq!(
            split_mrz(&parts[0], 10_000),
            Err(MrzSplitError::NotWholeMrz)
        );
        assert_eq!(split_mrz(b"#SPO", 10_000), Err(MrzSplitError::NotWholeMrz));
    }
}
