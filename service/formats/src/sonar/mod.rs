//! Raw sonar files in: Kongsberg `.all` and `.kmall`, and GSF, read as streams of pings in the
//! vessel frame (`raw`), and the local frame that turns them into the core's pings.
//!
//! `PingReader` opens any of the three by its content (`detect::sniff`) and iterates its pings
//! without holding more than a datagram or record (and the few pings waiting for a position
//! fix); `LocalFrame` georeferences each ping around the first ping's position, x east and y
//! north in metres, z elevation positive up, as the core expects. The sonar's own invalid
//! detections are kept, with `ping::INVALID_QUALITY`, so the core flags them `Invalid`
//! without fitting them.

pub mod all;
pub mod detect;
pub mod gsf;
pub mod gsf_write;
pub mod kmall;
pub mod kongsberg;
pub mod raw;

#[cfg(test)]
pub(crate) mod testdata;

use std::io::Read;
use swathclean_core::ping::{Beam, INVALID_QUALITY, Ping, PingHeader};

pub use detect::{Format, SNIFF_BYTES, sniff};
pub use raw::{RawBeam, RawPing, ReadStats, georef, local_xy};

/// Why a sonar file, or a part of it, could not be read: the format's own error, which names
/// the byte offset and the datagram or record.
#[derive(Debug, thiserror::Error)]
pub enum SonarError {
    /// A Kongsberg `.all` or `.kmall` stream.
    #[error(transparent)]
    Kongsberg(#[from] kongsberg::ReadError),
    /// A GSF stream.
    #[error(transparent)]
    Gsf(#[from] gsf::ReadError),
}

/// A streaming reader of any of the sonar formats: an iterator of pings, or of errors naming
/// a damaged part that was skipped (iteration goes on after most of them).
pub enum PingReader<R: Read> {
    /// Kongsberg `.all`.
    All(Box<all::AllReader<R>>),
    /// Kongsberg `.kmall`.
    Kmall(Box<kmall::KmallReader<R>>),
    /// GSF.
    Gsf(Box<gsf::GsfReader<R>>),
}

impl<R: Read> PingReader<R> {
    /// A reader of `format` over `inner`, positioned at the start of the file.
    pub fn new(format: Format, inner: R) -> Self {
        match format {
            Format::All => Self::All(Box::new(all::AllReader::new(inner))),
            Format::Kmall => Self::Kmall(Box::new(kmall::KmallReader::new(inner))),
            Format::Gsf => Self::Gsf(Box::new(gsf::GsfReader::new(inner))),
        }
    }

    /// The format read.
    pub fn format(&self) -> Format {
        match self {
            Self::All(_) => Format::All,
            Self::Kmall(_) => Format::Kmall,
            Self::Gsf(_) => Format::Gsf,
        }
    }

    /// What has been read and skipped so far.
    pub fn stats(&self) -> &ReadStats {
        match self {
            Self::All(r) => r.stats(),
            Self::Kmall(r) => r.stats(),
            Self::Gsf(r) => r.stats(),
        }
    }
}

impl<R: Read> Iterator for PingReader<R> {
    type Item = Result<RawPing, SonarError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            Self::All(r) => r.next().map(|i| i.map_err(SonarError::from)),
            Self::Kmall(r) => r.next().map(|i| i.map_err(SonarError::from)),
            Self::Gsf(r) => r.next().map(|i| i.map_err(SonarError::from)),
        }
    }
}

/// The local frame of a file: x east and y north in metres around the first ping with a known
/// position ([`georef`]'s equirectangular frame), z elevation positive up (`-depth`), so the
/// soundings agree with the reference CSVs of `shared/realdata` to the millimetre.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LocalFrame {
    /// Latitude and longitude of the origin, degrees, once a ping with a position was seen.
    pub origin_deg: Option<(f64, f64)>,
}

impl LocalFrame {
    /// The core's ping of `raw`, numbered `seq`: its origin is the ping's reference point in
    /// the local frame (f64, z 0 at the water line), each beam's offsets are the vessel-frame
    /// offsets rotated by the heading (f32), `across_m` the sonar's across-track distance, the
    /// intensity its reflectivity in dB (0 if it has none). A beam the sonar marked invalid
    /// gets [`INVALID_QUALITY`]; a ping without a position gets a NaN origin, so its beams are
    /// invalid too.
    pub fn ping(&mut self, raw: &RawPing, seq: u64) -> Ping {
        if self.origin_deg.is_none() && raw.lat_deg.is_finite() && raw.lon_deg.is_finite() {
            self.origin_deg = Some((raw.lat_deg, raw.lon_deg));
        }
        let (lat0, lon0) = self.origin_deg.unwrap_or((f64::NAN, f64::NAN));
        let (x, y) = local_xy(raw.lat_deg, raw.lon_deg, lat0, lon0);
        let heading = raw.heading_deg.to_radians();
        let (s, c) = heading.sin_cos();
        let beams = raw
            .beams
            .iter()
            .map(|b| {
                let (along, across) = (f64::from(b.along_m), f64::from(b.across_m));
                Beam {
                    beam: b.beam,
                    across_m: b.across_m,
                    dx_m: (along * s + across * c) as f32,
                    dy_m: (along * c - across * s) as f32,
                    dz_m: -b.depth_m,
                    intensity: if b.reflectivity_db.is_finite() {
                        b.reflectivity_db
                    } else {
                        0.0
                    },
                    quality: if b.valid { u8::MAX } else { INVALID_QUALITY },
                }
            })
            .collect();
        let header = PingHeader {
            session_id: 1,
            seq,
            time_ns: raw.time_ns,
            origin_x_m: x,
            origin_y_m: y,
            origin_z_m: 0.0,
            heading_rad: heading,
        };
        Ping::new(header, beams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw_ping(lat: f64, heading: f64) -> RawPing {
        let beam = |i: u32, across: f32, valid: bool| RawBeam {
            beam: i,
            along_m: 1.0,
            across_m: across,
            depth_m: 20.0 + i as f32,
            reflectivity_db: f32::NAN,
            valid,
            raw_flags: 0x80,
        };
        RawPing {
            ping_counter: 7,
            time_ns: 5,
            lat_deg: lat,
            lon_deg: 20.0,
            heading_deg: heading,
            beams: vec![beam(0, -3.0, true), beam(1, 4.0, false)],
        }
    }

    #[test]
    fn pings_are_georeferenced_around_the_first() {
        let mut frame = LocalFrame::default();
        let first = frame.ping(&raw_ping(10.0, 90.0), 0);
        assert_eq!(frame.origin_deg, Some((10.0, 20.0)));
        assert_eq!(
            (first.header.origin_x_m, first.header.origin_y_m),
            (0.0, 0.0)
        );
        // Heading east: forward is east, starboard south; z is elevation.
        let b = first.beams[0];
        assert!((b.dx_m - 1.0).abs() < 1e-6 && (b.dy_m - 3.0).abs() < 1e-6);
        assert_eq!(
            (b.dz_m, b.across_m, b.quality, b.intensity),
            (-20.0, -3.0, 255, 0.0)
        );
        assert_eq!(first.beams[1].quality, INVALID_QUALITY);
        // A ping 0.001 degree north is 111.3 m north of the first; the world position is
        // what `georef` gives.
        let raw = raw_ping(10.001, 0.0);
        let second = frame.ping(&raw, 1);
        let (x, y) = georef(&raw, &raw.beams[1], 10.0, 20.0);
        let w = second.world(&second.beams[1]);
        assert!(
            (w[0] - x).abs() < 1e-4 && (w[1] - y).abs() < 1e-4,
            "{w:?} {x} {y}"
        );
        assert!((second.header.origin_y_m - 111.32).abs() < 0.01);
        assert_eq!(second.header.seq, 1);
    }

    #[test]
    fn a_ping_without_position_has_a_nan_origin() {
        let mut frame = LocalFrame::default();
        let p = frame.ping(&raw_ping(f64::NAN, 0.0), 0);
        assert!(p.header.origin_x_m.is_nan() && frame.origin_deg.is_none());
    }
}
