//! The streaming solve beside the blocks (`swathclean-eval --stream [--real DIR]`): how often a
//! streamed ping's verdicts are the block's, how its surface compares, and what one ping costs.
//!
//! Every run cleans the pings block by block and, beside them, ping by ping from the last
//! converged block (`swathclean_core::stream::beside_blocks`), with the block's state ready
//! `lag` pings after its last ping (the time a block takes to converge on the workers).
//! On the simulator z is scored against the true seafloor. On the real files there is no
//! truth: a seeded 5 % of the sonar-valid soundings is held out of both, and each surface is
//! scored at their cells against them (an RMSE that holds the soundings' own noise too).

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use swathclean_core::block::{BlockParams, clean_block};
use swathclean_core::ping::Ping;
use swathclean_core::stream::{BesideBlocks, StreamParams, StreamState, beside_blocks, clean_ping};
use swathclean_core::swath::SwathParams;
use swathclean_sim::{SceneConfig, simulate};

use rand::{RngExt, SeedableRng, rngs::StdRng};

/// The navigation profile's blocks (issue 29): 32 pings overlapping by 8.
pub const SWATH: SwathParams = SwathParams {
    block_pings: 32,
    overlap_pings: 8,
};

/// Lags (pings from a block's last ping to its converged state) of every comparison.
pub const LAGS: [usize; 2] = [0, 16];

/// One comparison of the stream with the blocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// Fraction of the published soundings with the block's verdict.
    pub agreement: f64,
    /// z RMSE of the stream's surface, metres.
    pub rmse_stream: f64,
    /// z RMSE of the blocks' surface, metres.
    pub rmse_block: f64,
}

impl Comparison {
    /// Stream over block.
    pub fn ratio(&self) -> f64 {
        self.rmse_stream / self.rmse_block
    }
}

fn agreement(run: &BesideBlocks) -> f64 {
    let (same, total) = run.agreement();
    same as f64 / total.max(1) as f64
}

/// The stream beside the blocks on a simulated survey, z scored against its seafloor at each
/// published cell.
pub fn simulated(config: &SceneConfig, lag: usize) -> Comparison {
    let survey = simulate(config);
    let run = beside_blocks(
        &survey.pings,
        SWATH,
        &BlockParams::default(),
        &StreamParams::default(),
        lag,
    );
    let (mut ss, mut sb, mut n) = (0.0, 0.0, 0usize);
    for (_, b, row, st) in run.published() {
        let nb = b.cleaned.n_bins;
        let labels = &b.cleaned.bin_labels;
        for (j, cell) in st.cells.iter().enumerate() {
            let Ok(i) = labels.binary_search(&st.bin_labels[j]) else {
                continue;
            };
            let bc = &b.cleaned.cells[row * nb + i];
            ss += (cell.z - survey.seafloor.z(cell.x, cell.y)).powi(2);
            sb += (bc.z - survey.seafloor.z(bc.x, bc.y)).powi(2);
            n += 1;
        }
    }
    Comparison {
        agreement: agreement(&run),
        rmse_stream: (ss / n.max(1) as f64).sqrt(),
        rmse_block: (sb / n.max(1) as f64).sqrt(),
    }
}

/// A held-out sounding: its ping, beam number and elevation, metres.
type HeldOut = (usize, u32, f64);

/// `pings` with a seeded `fraction` of their soundings taken out, and those soundings.
fn hold_out(pings: &[Ping], fraction: f64, seed: u64) -> (Vec<Ping>, Vec<HeldOut>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut held = Vec::new();
    let kept = pings
        .iter()
        .enumerate()
        .map(|(p, ping)| {
            let mut out = ping.clone();
            out.beams.clear();
            for b in &ping.beams {
                if rng.random::<f64>() < fraction {
                    held.push((p, b.beam, ping.world(b)[2]));
                } else {
                    out.beams.push(*b);
                }
            }
            out
        })
        .collect();
    (kept, held)
}

/// The stream beside the blocks on real pings, each surface scored at the cells of a seeded 5 %
/// of the soundings held out of both, and the RMS difference of the two surfaces over the
/// cells both have, metres.
pub fn real(pings: &[Ping], lag: usize) -> (Comparison, f64, usize) {
    let (input, held) = hold_out(pings, 0.05, 29);
    let run = beside_blocks(
        &input,
        SWATH,
        &BlockParams::default(),
        &StreamParams::default(),
        lag,
    );
    let (mut ss, mut sb, mut n) = (0.0, 0.0, 0usize);
    let (mut sd, mut nd) = (0.0, 0usize);
    let mut held_at = held.iter().peekable();
    for (p, b, row, st) in run.published() {
        let nb = b.cleaned.n_bins;
        let labels = &b.cleaned.bin_labels;
        for (j, cell) in st.cells.iter().enumerate() {
            if let Ok(i) = labels.binary_search(&st.bin_labels[j]) {
                sd += (cell.z - b.cleaned.cells[row * nb + i].z).powi(2);
                nd += 1;
            }
        }
        while held_at.peek().is_some_and(|h| h.0 < p) {
            held_at.next();
        }
        while let Some(&&(_, beam, z)) = held_at.peek().filter(|h| h.0 == p) {
            held_at.next();
            let label = i64::from(beam);
            let (Ok(j), Ok(i)) = (
                st.bin_labels.binary_search(&label),
                labels.binary_search(&label),
            ) else {
                continue;
            };
            ss += (st.cells[j].z - z).powi(2);
            sb += (b.cleaned.cells[row * nb + i].z - z).powi(2);
            n += 1;
        }
    }
    let c = Comparison {
        agreement: agreement(&run),
        rmse_stream: (ss / n.max(1) as f64).sqrt(),
        rmse_block: (sb / n.max(1) as f64).sqrt(),
    };
    (c, (sd / nd.max(1) as f64).sqrt(), n)
}

/// The cost of one streamed ping at `beams` beams: the median and the 90th percentile of
/// `clean_ping` and of `follow` (the online update of the across-track factor), microseconds,
/// and the state's rank. From a block of the first 32 pings of a simulated survey, over the
/// 96 pings after it.
pub fn timing(beams: usize) -> ([f64; 2], [f64; 2], usize) {
    let config = SceneConfig {
        seed: 5,
        pings: 32 + 96,
        beams,
        ..SceneConfig::default()
    };
    let survey = simulate(&config);
    let params = BlockParams::default();
    let sp = StreamParams::default();
    let block = clean_block(&survey.pings[..32], &params, &mut |_| true);
    let Some(mut state) = StreamState::from_block(&block, &params, false) else {
        return ([f64::NAN; 2], [f64::NAN; 2], 0);
    };
    let (mut solve, mut follow) = (Vec::new(), Vec::new());
    for ping in &survey.pings[32..] {
        let t = Instant::now();
        let out = clean_ping(&state, ping, &sp);
        solve.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        state.follow(&out);
        follow.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let pct = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        [v[v.len() / 2], v[v.len() * 9 / 10]]
    };
    (pct(&mut solve), pct(&mut follow), state.rank())
}

/// The whole report as text: the simulator's scenes, the real files of `real_dir` (if given)
/// and the cost per ping.
pub fn report(real_dir: Option<&Path>) -> anyhow::Result<String> {
    let mut out = String::new();
    writeln!(
        out,
        "# Stream beside the blocks (blocks of {} pings, overlap {})\n",
        SWATH.block_pings, SWATH.overlap_pings
    )?;
    writeln!(
        out,
        "| scene | lag pings | verdict agreement | z RMSE stream m | z RMSE block m | ratio |"
    )?;
    writeln!(out, "|---|---|---|---|---|---|")?;
    let scenes = [
        ("reference seed 1", SceneConfig::reference(1)),
        ("reference seed 2", SceneConfig::reference(2)),
        (
            "default (512 beams, smooth, all faults) seed 1",
            SceneConfig {
                seed: 1,
                pings: 200,
                ..SceneConfig::default()
            },
        ),
    ];
    for (name, config) in &scenes {
        for lag in LAGS {
            let c = simulated(config, lag);
            writeln!(
                out,
                "| {name} | {lag} | {:.4} | {:.4} | {:.4} | {:.2} |",
                c.agreement,
                c.rmse_stream,
                c.rmse_block,
                c.ratio()
            )?;
        }
    }
    if let Some(dir) = real_dir {
        writeln!(
            out,
            "\nReal files: z scored at 5 % of the soundings held out of both (RMSE with the \
             soundings' noise), and the RMS difference of the two surfaces.\n"
        )?;
        writeln!(
            out,
            "| file | pings | lag pings | verdict agreement | held-out | held-out RMSE stream m | held-out RMSE block m | ratio | stream - block RMS m |"
        )?;
        writeln!(out, "|---|---|---|---|---|---|---|---|---|")?;
        for file in crate::real::read_dir(dir, None)? {
            for lag in LAGS {
                let (c, diff, n) = real(&file.pings, lag);
                writeln!(
                    out,
                    "| {} | {} | {lag} | {:.4} | {n} | {:.4} | {:.4} | {:.2} | {diff:.4} |",
                    file.name,
                    file.pings.len(),
                    c.agreement,
                    c.rmse_stream,
                    c.rmse_block,
                    c.ratio()
                )?;
            }
        }
    }
    writeln!(
        out,
        "\n| beams | rank | clean_ping p50 us | p90 us | follow p50 us | p90 us |"
    )?;
    writeln!(out, "|---|---|---|---|---|---|")?;
    for beams in [256, 512] {
        let (solve, follow, rank) = timing(beams);
        writeln!(
            out,
            "| {beams} | {rank} | {:.0} | {:.0} | {:.0} | {:.0} |",
            solve[0], solve[1], follow[0], follow[1]
        )?;
    }
    Ok(out)
}
