//! The owned form of a ping, as the core, the simulator and the file readers pass it around.
//!
//! It reuses the wire `Beam` so that copying a received sample into a swath buffer is one
//! `extend_from_slice`.

use crate::wire::{Beam, LAYOUT_VERSION, PingHeader};

/// One ping with its beams on the heap.
#[derive(Debug, Clone, PartialEq)]
pub struct Ping {
    /// The ping's header (`n_beams` equals `beams.len()` once built by `Ping::new`).
    pub header: PingHeader,
    /// The ping's soundings.
    pub beams: Vec<Beam>,
}

impl Ping {
    /// A ping with `header.n_beams` and `header.layout_version` set from `beams`.
    pub fn new(mut header: PingHeader, beams: Vec<Beam>) -> Self {
        header.layout_version = LAYOUT_VERSION;
        header.n_beams = u32::try_from(beams.len()).unwrap_or(u32::MAX);
        Self { header, beams }
    }

    /// World position (easting, northing, elevation) of `beam`, metres.
    pub fn world(&self, beam: &Beam) -> [f64; 3] {
        [
            self.header.origin_x_m + f64::from(beam.dx_m),
            self.header.origin_y_m + f64::from(beam.dy_m),
            self.header.origin_z_m + f64::from(beam.dz_m),
        ]
    }
}

/// A beam at offsets `(dx, dy, dz)` from its ping origin, with full quality.
pub fn beam(beam: u32, across_m: f32, offset: [f32; 3]) -> Beam {
    Beam {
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

/// A ping header with the given identity and origin, other fields zero.
pub fn header(session_id: u64, seq: u64, time_ns: u64, origin: [f64; 3]) -> PingHeader {
    PingHeader {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_adds_offsets_in_f64() {
        let p = Ping::new(
            header(1, 0, 0, [500_000.0, 4_000_000.0, 0.0]),
            vec![beam(0, 1.5, [1.25, -0.5, -20.0])],
        );
        assert_eq!(p.header.n_beams, 1);
        assert_eq!(p.world(&p.beams[0]), [500_001.25, 3_999_999.5, -20.0]);
    }
}
