//! The stream's half of `swathclean-bench` (issue 29): the cleaned pings of `sonar/pings-clean`
//! received in the benchmark process, a separate process from the service, during the
//! end-to-end runs of `pipeline::measure`, so that blocks are solved on the workers at the same
//! time and the tile path of the same run stands beside them.
//!
//! Per ping cleaned from a block's state (not marked bootstrap: the bootstrap's pings wait for its
//! block, solved on the stream's helper thread, by design, and are timed apart): the service's own
//! time from receiving the ping to publishing it cleaned (the stamps of the clean ping's header),
//! the driver's stamp to the subscriber's receipt (both hops and the solve), and the solve alone.
//! Against the scene's truth, the stream's z at each valid sounding's cell beside the tile's z at
//! the same cell, over every cleaned ping (as the agreement counts them) and over those after the
//! bootstrap; and from the service's status the share of soundings whose stream verdict was the
//! block's.

use serde::Serialize;
use shared::wire::ServiceStatus;
use swathclean_core::verdict::Flag;
use swathclean_tools::stream_tap::StreamRecord;

/// What the stream did in one end-to-end run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StreamResult {
    /// Cleaned pings received.
    pub pings: usize,
    /// Of those, the ones marked bootstrap (the bootstrap block's, and those cleaned from its
    /// state before a block's).
    pub bootstrap: usize,
    /// Of those, the bootstrap block's own (rank 0 in the header).
    pub bootstrap_block: usize,
    /// Pings missed by the subscriber (sequence gaps).
    pub missed: u64,
    /// Pings the service did not stream (its queue full), from its last status.
    pub dropped: u64,
    /// The service's receipt of a ping to its publication cleaned, µs, every ping after the
    /// bootstrap.
    pub received_to_published_us: Vec<f64>,
    /// The same for the pings marked bootstrap, µs.
    pub bootstrap_received_to_published_us: Vec<f64>,
    /// The driver's stamp of a ping to the subscriber's receipt of it cleaned, µs, every ping
    /// after the bootstrap.
    pub stamp_to_received_us: Vec<f64>,
    /// The streaming solve of each ping after the bootstrap, µs.
    pub solve_us: Vec<f64>,
    /// Soundings whose stream verdict was compared with the block's, from the last status.
    pub compared: u64,
    /// The share of those with the block's verdict.
    pub agreement: Option<f64>,
    /// z RMSE against the truth of the stream's surface at the valid soundings of every cleaned
    /// ping, metres.
    pub rmse_stream_m: f64,
    /// The same of the tiles' surface at the same cells, metres.
    pub rmse_block_m: f64,
    /// Cells scored in both.
    pub cells_scored: usize,
    /// The stream's z RMSE over the pings after the bootstrap only, metres.
    pub rmse_stream_after_bootstrap_m: f64,
    /// The tiles' at the same cells, metres.
    pub rmse_block_after_bootstrap_m: f64,
}

impl StreamResult {
    /// Stream over block z RMSE, every cleaned ping.
    pub fn rmse_ratio(&self) -> f64 {
        self.rmse_stream_m / self.rmse_block_m
    }

    /// The same over the pings after the bootstrap.
    pub fn rmse_ratio_after_bootstrap(&self) -> f64 {
        self.rmse_stream_after_bootstrap_m / self.rmse_block_after_bootstrap_m
    }
}

/// Scores `record` (the pings of ping sequence 0..) against `truth_z` (row-major by ping and
/// beam, `n_beams` per ping) and `tile_z` (the tiles' z by the same index, NaN where no tile
/// said), with the service's last `status`.
pub fn analyse(
    record: &StreamRecord,
    status: Option<&ServiceStatus>,
    truth_z: &[f64],
    tile_z: &[f64],
    n_beams: usize,
) -> StreamResult {
    let mut out = StreamResult {
        pings: record.pings.len(),
        missed: record.stats.pings_missed,
        ..StreamResult::default()
    };
    let (mut ss, mut sb) = (0.0, 0.0);
    let (mut ss_after, mut sb_after, mut n_after) = (0.0, 0.0, 0usize);
    for p in &record.pings {
        let h = &p.header;
        let received_to_published =
            h.published_time_ns.saturating_sub(h.received_time_ns) as f64 / 1e3;
        let after = h.bootstrap == 0;
        out.bootstrap_block += usize::from(h.rank == 0);
        if !after {
            out.bootstrap += 1;
            out.bootstrap_received_to_published_us
                .push(received_to_published);
        } else {
            out.received_to_published_us.push(received_to_published);
            out.stamp_to_received_us
                .push(p.received_ns.saturating_sub(h.ping_time_ns) as f64 / 1e3);
            out.solve_us.push(f64::from(h.solve_us));
        }
        let row = h.ping_seq as usize * n_beams;
        for s in &p.soundings {
            if Flag::from_code(s.flag) == Flag::Invalid || s.beam as usize >= n_beams {
                continue;
            }
            let k = row + s.beam as usize;
            let (Some(&truth), Some(&tile)) = (truth_z.get(k), tile_z.get(k)) else {
                continue;
            };
            if !tile.is_finite() {
                continue;
            }
            let stream = h.origin_z_m + f64::from(s.dz_clean_m);
            ss += (stream - truth).powi(2);
            sb += (tile - truth).powi(2);
            out.cells_scored += 1;
            if after {
                ss_after += (stream - truth).powi(2);
                sb_after += (tile - truth).powi(2);
                n_after += 1;
            }
        }
    }
    let n = out.cells_scored.max(1) as f64;
    out.rmse_stream_m = (ss / n).sqrt();
    out.rmse_block_m = (sb / n).sqrt();
    let n_after = n_after.max(1) as f64;
    out.rmse_stream_after_bootstrap_m = (ss_after / n_after).sqrt();
    out.rmse_block_after_bootstrap_m = (sb_after / n_after).sqrt();
    if let Some(s) = status {
        out.dropped = s.stream_pings_dropped;
        out.compared = s.stream_verdicts_compared;
        out.agreement = s.stream_agreement();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::wire::{CleanPingHeader, CleanSounding};
    use swathclean_tools::stream_tap::StreamPing;

    fn ping(seq: u64, rank: u32, dz_clean: [f32; 2]) -> StreamPing {
        let sounding = |beam: u32, dz_clean_m: f32| CleanSounding {
            dx_m: 0.0,
            dy_m: 0.0,
            dz_m: 0.0,
            dz_clean_m,
            sigma_z_m: 0.1,
            beam,
            flag: Flag::Accepted as u8,
            reserved: [0; 3],
        };
        StreamPing {
            header: CleanPingHeader {
                ping_seq: seq,
                bootstrap: u32::from(rank == 0),
                rank,
                ping_time_ns: 1_000,
                received_time_ns: 2_000,
                published_time_ns: 5_000,
                solve_us: 7,
                origin_z_m: -20.0,
                ..CleanPingHeader::default()
            },
            received_ns: 9_000,
            soundings: vec![sounding(0, dz_clean[0]), sounding(1, dz_clean[1])],
        }
    }

    #[test]
    fn the_stream_is_scored_at_the_cells_both_gave_and_the_bootstrap_block_timed_apart() {
        let record = StreamRecord {
            pings: vec![ping(0, 0, [0.0, 0.0]), ping(1, 5, [0.3, -0.4])],
            stats: Default::default(),
        };
        let truth = [-20.0; 4];
        // The tile is 0.1 m off at ping 1 beam 0 and says nothing of beam 1; ping 0 of the
        // bootstrap block is right at both cells.
        let tile = [-20.0, -20.0, -19.9, f64::NAN];
        let r = analyse(&record, None, &truth, &tile, 2);
        assert_eq!((r.pings, r.bootstrap, r.bootstrap_block), (2, 1, 1));
        assert_eq!(r.cells_scored, 3);
        assert!((r.rmse_stream_m - 0.3 / 3f64.sqrt()).abs() < 1e-6, "{r:?}");
        assert!((r.rmse_block_m - 0.1 / 3f64.sqrt()).abs() < 1e-6, "{r:?}");
        assert!(
            (r.rmse_stream_after_bootstrap_m - 0.3).abs() < 1e-6,
            "{r:?}"
        );
        assert!((r.rmse_block_after_bootstrap_m - 0.1).abs() < 1e-6, "{r:?}");
        assert_eq!(r.received_to_published_us, vec![3.0]);
        assert_eq!(r.bootstrap_received_to_published_us, vec![3.0]);
        assert_eq!(r.stamp_to_received_us, vec![8.0]);
        assert_eq!(r.solve_us, vec![7.0]);
    }
}
