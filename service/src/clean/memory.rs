//! What cleaning a block of `swathclean clean` needs in memory, and what the machine has left, so
//! that a block that cannot fit is refused naming the setting before the core allocates it: an
//! allocation the kernel refuses aborts the process, and one it grants beyond the memory that is
//! there ends under the OOM killer.

use anyhow::{Result, bail};
use shared::config::{
    SOLVE_BYTES_PER_CELL, SOLVE_BYTES_PER_EXTRA_SOUNDING, SOLVE_BYTES_PER_ROW, solve_bytes,
};
use swathclean_core::grid::{self, Binning, MAX_BINS};
use swathclean_core::ping::Ping;

/// Bytes in a mebibyte.
const MIB: u64 = 1 << 20;

/// The bytes cleaning one block of `pings` x `bins` cells and `soundings` soundings holds at
/// its peak, bytes (saturating): the service's measured model (`shared::config::solve_bytes`,
/// one sounding per cell) and `SOLVE_BYTES_PER_EXTRA_SOUNDING` for each sounding beyond the
/// cells (several in a cell, as `--bins across` gathers them).
pub(super) fn block_bytes(pings: usize, bins: usize, soundings: usize) -> u64 {
    let cells = (pings as u64).saturating_mul(bins as u64);
    let extra = (soundings as u64).saturating_sub(cells);
    solve_bytes(pings as u64, bins as u64)
        .saturating_add(extra.saturating_mul(SOLVE_BYTES_PER_EXTRA_SOUNDING))
}

/// The most bins the core's grid gives `pings` under `binning`: the distinct beam numbers for
/// `beam`; for `across`, the valid soundings' across-track extent over the width the core will
/// use (for `across` without a width the same median spacing), plus the two edge bins, at
/// most `grid::MAX_BINS`.
pub(super) fn grid_bins(pings: &[Ping], binning: Binning) -> usize {
    let width = match binning {
        Binning::Beam => {
            let mut ids: Vec<u32> = pings
                .iter()
                .flat_map(|p| p.beams.iter().map(|b| b.beam))
                .collect();
            ids.sort_unstable();
            ids.dedup();
            return ids.len().max(1);
        }
        Binning::Across { width_m } => width_m,
        Binning::AcrossAuto => {
            let valid: Vec<bool> = pings
                .iter()
                .flat_map(|p| p.beams.iter().map(|b| grid::is_valid(p, b)))
                .collect();
            grid::auto_width(pings, &valid)
        }
    };
    let (lo, hi) = pings
        .iter()
        .flat_map(|p| {
            p.beams
                .iter()
                .filter(|b| grid::is_valid(p, b))
                .map(|b| f64::from(b.across_m))
        })
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), a| {
            (lo.min(a), hi.max(a))
        });
    if lo > hi || !(width.is_finite() && width > 0.0) {
        return 1;
    }
    let bins = ((hi - lo) / width).floor() + 2.0;
    if bins >= MAX_BINS as f64 {
        MAX_BINS
    } else {
        bins as usize
    }
}

/// The memory this process may still take, bytes: the least of the kernel's `MemAvailable` and
/// what its cgroup's `memory.max` leaves above `memory.current` (a unit's `MemoryMax=`); `None`
/// when neither can be read.
pub(super) fn available_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|m| {
        m.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map(|kib| kib.saturating_mul(1024))
    });
    let cgroup = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|c| {
            c.lines()
                .find_map(|l| l.strip_prefix("0::"))
                .map(str::to_string)
        })
        .and_then(|path| {
            let dir = std::path::Path::new("/sys/fs/cgroup").join(path.trim_start_matches('/'));
            let read = |f: &str| {
                std::fs::read_to_string(dir.join(f))
                    .ok()
                    .and_then(|v| v.trim().parse::<u64>().ok())
            };
            // `max` (no limit) does not parse: no bound from the cgroup.
            Some(read("memory.max")?.saturating_sub(read("memory.current").unwrap_or(0)))
        });
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Refuses a block of `pings` x `bins` cells and `soundings` soundings whose cleaning needs
/// more than `available` bytes (no check when that is unknown), naming `input` and the settings
/// that size a block.
pub(super) fn check_block(
    input: &str,
    pings: usize,
    bins: usize,
    soundings: usize,
    available: Option<u64>,
) -> Result<()> {
    let need = block_bytes(pings, bins, soundings);
    match available {
        Some(available) if need > available => bail!(
            "{input}: a block of {pings} pings x {bins} bins with {soundings} soundings needs about {} MiB to clean ({SOLVE_BYTES_PER_CELL} B per cell, {} KiB per ping and per bin, {SOLVE_BYTES_PER_EXTRA_SOUNDING} B per sounding beyond one per cell), more than the {} MiB of memory left here: use a smaller --block-pings, or with --bins across a wider bin (--bins across:WIDTH_M)",
            need.div_ceil(MIB),
            SOLVE_BYTES_PER_ROW / 1024,
            available / MIB
        ),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swathclean_core::ping::{beam, header};

    fn ping(seq: u64, across: &[f32]) -> Ping {
        let beams = across
            .iter()
            .enumerate()
            .map(|(k, &a)| beam(k as u32, a, [a, 0.0, -30.0]))
            .collect();
        Ping::new(header(1, seq, seq, [0.0; 3]), beams)
    }

    /// The refusal of a block with `available` bytes left: it opens with the block's size and
    /// what it needs, and names `--block-pings`.
    fn refused(pings: usize, bins: usize, soundings: usize, available: u64) -> String {
        let err = check_block("f.csv", pings, bins, soundings, Some(available))
            .unwrap_err()
            .to_string();
        let start = format!(
            "f.csv: a block of {pings} pings x {bins} bins with {soundings} soundings needs about {} MiB",
            block_bytes(pings, bins, soundings).div_ceil(MIB)
        );
        assert!(err.starts_with(&start), "{err}");
        assert!(err.contains("use a smaller --block-pings"), "{err}");
        err
    }

    #[test]
    fn a_block_that_cannot_fit_is_refused_naming_the_settings() {
        let pings: Vec<Ping> = (0..4).map(|s| ping(s, &[-50.0, 0.0, 50.0])).collect();
        assert_eq!(grid_bins(&pings, Binning::Beam), 3);
        // 100 m over 1 m bins: 100 bins and the two edges.
        assert_eq!(grid_bins(&pings, Binning::Across { width_m: 1.0 }), 102);
        assert_eq!(
            grid_bins(&pings, Binning::Across { width_m: 1e-6 }),
            MAX_BINS
        );
        // The median spacing is 50 m.
        assert_eq!(grid_bins(&pings, Binning::AcrossAuto), 4);

        let need = block_bytes(256, 4096, 256 * 4096);
        assert_eq!(
            need,
            256 * 4096 * SOLVE_BYTES_PER_CELL + (256 + 4096) * SOLVE_BYTES_PER_ROW
        );
        // As many soundings as cells, or fewer: the measured model alone.
        assert_eq!(block_bytes(256, 4096, 1000), need);
        check_block("f.csv", 256, 4096, 256 * 4096, Some(need)).unwrap();
        check_block("f.csv", 256, 4096, 256 * 4096, None).unwrap();
        refused(256, 4096, 256 * 4096, need - 1);
        // A size that overflows saturates and is refused, never wraps to a small one.
        assert_eq!(block_bytes(usize::MAX, 2, 0), u64::MAX);
        assert_eq!(block_bytes(2, 2, usize::MAX), u64::MAX);
        assert!(check_block("f.csv", usize::MAX, 2, 0, Some(u64::MAX - 1)).is_err());
    }

    #[test]
    fn soundings_gathered_in_few_across_bins_are_counted_and_refused_naming_the_setting() {
        // A block of 4096 pings of 4096 soundings each over 100 m in 10 m bins (two such pings
        // give its grid): 12 bins, whose cells the measured model counts at 60 MiB, holding
        // 16.8 million soundings.
        let pings: Vec<Ping> = (0..2)
            .map(|s| {
                let across: Vec<f32> = (0..4096)
                    .map(|k| -50.0 + k as f32 * 100.0 / 4095.0)
                    .collect();
                ping(s, &across)
            })
            .collect();
        let bins = grid_bins(&pings, Binning::Across { width_m: 10.0 });
        assert_eq!(bins, 12);
        let (m, soundings) = (4096, 4096 * 4096);
        let cells_only = solve_bytes(m as u64, bins as u64);
        let need = block_bytes(m, bins, soundings);
        assert_eq!(
            need - cells_only,
            (soundings - m * bins) as u64 * SOLVE_BYTES_PER_EXTRA_SOUNDING
        );
        // What the cells alone would let through is refused once the soundings are counted.
        let available = cells_only.max(need / 2);
        let err = refused(m, bins, soundings, available);
        assert!(
            err.starts_with("f.csv: a block of 4096 pings x 12 bins with 16777216 soundings"),
            "{err}"
        );
        assert!(
            err.contains("with --bins across a wider bin (--bins across:WIDTH_M)"),
            "{err}"
        );
        check_block("f.csv", m, bins, soundings, Some(need)).unwrap();
        // This machine says how much it has.
        assert!(available_bytes().is_some_and(|b| b > 0));
    }
}
