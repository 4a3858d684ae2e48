//! The streaming solve beside the blocks (`swathclean-eval --stream [--real DIR]`): how often a
//! streamed ping's verdicts are the block's, how its surface compares, and what one ping costs.
//!
//! Every run cleans the pings block by block and, beside them, ping by ping from the last
//! converged block (`swathclean_core::stream::beside_blocks`), with the block's state ready
//! `lag` pings after its last ping (the time a block takes to converge on the workers).
//! On the simulator z is scored against the true seafloor. On the real files there is no
//! truth: a seeded 5 % of the sonar-valid soundings is held out of both, and each surface is
//! scored at their cells against them (an RMSE that holds the soundings' own noise too).
//! Beside the stream, each table has the pings cleaned from a converged block's state apart
//! (after the bootstrap), and the causal block: the block's own method on the pings up to a ping
//! only, whose ratio to the two-sided block is what a one-sided estimate of its kind gives up.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use swathclean_core::block::{BlockParams, CleanedCell, clean_block};
use swathclean_core::ping::Ping;
use swathclean_core::stats::Z95;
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

/// Every how many published pings the causal block is solved (each is one block solve).
pub const CAUSAL_STRIDE: usize = 4;

/// One comparison of the stream with the blocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// Fraction of the published soundings with the block's verdict.
    pub agreement: f64,
    /// z RMSE of the stream's surface, metres.
    pub rmse_stream: f64,
    /// z RMSE of the blocks' surface, metres.
    pub rmse_block: f64,
    /// The same two over the pings the stream cleaned from a converged block's state (not
    /// marked bootstrap), metres.
    pub after_bootstrap: [f64; 2],
    /// The causal block and the blocks at every `CAUSAL_STRIDE`th published ping, metres: the
    /// causal block is the last row of a block of the `SWATH.block_pings` pings up to the ping,
    /// the block's own method without the pings after (the floor a one-sided estimate of the
    /// block's kind has against the two-sided one).
    pub causal: [f64; 2],
}

impl Comparison {
    /// Stream over block.
    pub fn ratio(&self) -> f64 {
        self.rmse_stream / self.rmse_block
    }
}

/// Squared z errors of a row of cells and of the block's row at the same bins, and their
/// count, at ping `p`.
type Score<'a> =
    dyn Fn(usize, (&[CleanedCell], &[i64]), (&[CleanedCell], &[i64])) -> (f64, f64, usize) + 'a;

/// Sums of squares of the stream and the block.
#[derive(Default)]
struct Sums {
    stream: f64,
    block: f64,
    n: usize,
}

impl Sums {
    fn add(&mut self, (s, b, n): (f64, f64, usize)) {
        self.stream += s;
        self.block += b;
        self.n += n;
    }

    fn rmse(&self) -> [f64; 2] {
        [self.stream, self.block].map(|v| (v / self.n.max(1) as f64).sqrt())
    }
}

/// The stream beside the blocks on `pings` (`lag` as in `LAGS`), each surface scored by
/// `score`, with the causal block beside them.
fn compare(pings: &[Ping], lag: usize, score: &Score) -> (Comparison, BesideBlocks) {
    let params = BlockParams::default();
    let run = beside_blocks(pings, SWATH, &params, &StreamParams::default(), lag);
    let (mut all, mut after, mut causal) = (Sums::default(), Sums::default(), Sums::default());
    let m = SWATH.block_pings;
    for (p, b, row, st) in run.published() {
        let nb = b.cleaned.n_bins;
        let block = (
            &b.cleaned.cells[row * nb..(row + 1) * nb],
            &b.cleaned.bin_labels[..],
        );
        let sums = score(p, (&st.cells, &st.bin_labels), block);
        all.add(sums);
        if !st.bootstrap {
            after.add(sums);
        }
        if p + 1 >= m && p % CAUSAL_STRIDE == 0 {
            let cb = clean_block(&pings[p + 1 - m..=p], &params, &mut |_| true);
            let cn = cb.n_bins;
            if cb.cells.len() == m * cn {
                causal.add(score(p, (&cb.cells[(m - 1) * cn..], &cb.bin_labels), block));
            }
        }
    }
    let [rmse_stream, rmse_block] = all.rmse();
    let c = Comparison {
        agreement: agreement(&run),
        rmse_stream,
        rmse_block,
        after_bootstrap: after.rmse(),
        causal: causal.rmse(),
    };
    (c, run)
}

fn agreement(run: &BesideBlocks) -> f64 {
    let (same, total) = run.agreement();
    same as f64 / total.max(1) as f64
}

/// The stream beside the blocks on a simulated survey, z scored against its seafloor at each
/// published cell.
pub fn simulated(config: &SceneConfig, lag: usize) -> Comparison {
    let survey = simulate(config);
    let score = |_: usize,
                 (cells, labels): (&[CleanedCell], &[i64]),
                 (bcells, blabels): (&[CleanedCell], &[i64])| {
        let (mut ss, mut sb, mut n) = (0.0, 0.0, 0usize);
        for (j, cell) in cells.iter().enumerate() {
            let Ok(i) = blabels.binary_search(&labels[j]) else {
                continue;
            };
            let bc = &bcells[i];
            ss += (cell.z - survey.seafloor.z(cell.x, cell.y)).powi(2);
            sb += (bc.z - survey.seafloor.z(bc.x, bc.y)).powi(2);
            n += 1;
        }
        (ss, sb, n)
    };
    compare(&survey.pings, lag, &score).0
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
/// of the soundings held out of both; the RMS difference of the two surfaces over the cells
/// both have, metres; the held-out soundings scored; and the share of them within 1.96
/// `sigma_z` of the stream's cell and of the block's (the 95 % intervals' cover).
pub fn real(pings: &[Ping], lag: usize) -> (Comparison, f64, usize, [f64; 2]) {
    let (input, held) = hold_out(pings, 0.05, 29);
    let score = |p: usize,
                 (cells, labels): (&[CleanedCell], &[i64]),
                 (bcells, blabels): (&[CleanedCell], &[i64])| {
        let (mut ss, mut sb, mut n) = (0.0, 0.0, 0usize);
        let first = held.partition_point(|h| h.0 < p);
        for &(_, beam, z) in held[first..].iter().take_while(|h| h.0 == p) {
            let label = i64::from(beam);
            let (Ok(j), Ok(i)) = (labels.binary_search(&label), blabels.binary_search(&label))
            else {
                continue;
            };
            ss += (cells[j].z - z).powi(2);
            sb += (bcells[i].z - z).powi(2);
            n += 1;
        }
        (ss, sb, n)
    };
    let (c, run) = compare(&input, lag, &score);
    let (mut sd, mut nd) = (0.0, 0usize);
    let mut held_n = 0;
    let mut inside = [0usize; 2];
    let within = |cell: &CleanedCell, z: f64| (cell.z - z).abs() <= Z95 * cell.sigma_z;
    for (p, b, row, st) in run.published() {
        let nb = b.cleaned.n_bins;
        let labels = &b.cleaned.bin_labels;
        for (j, cell) in st.cells.iter().enumerate() {
            if let Ok(i) = labels.binary_search(&st.bin_labels[j]) {
                sd += (cell.z - b.cleaned.cells[row * nb + i].z).powi(2);
                nd += 1;
            }
        }
        let first = held.partition_point(|h| h.0 < p);
        for &(_, beam, z) in held[first..].iter().take_while(|h| h.0 == p) {
            let label = i64::from(beam);
            let (Ok(j), Ok(i)) = (
                st.bin_labels.binary_search(&label),
                labels.binary_search(&label),
            ) else {
                continue;
            };
            held_n += 1;
            inside[0] += usize::from(within(&st.cells[j], z));
            inside[1] += usize::from(within(&b.cleaned.cells[row * nb + i], z));
        }
    }
    let cover = inside.map(|k| k as f64 / held_n.max(1) as f64);
    (c, (sd / nd.max(1) as f64).sqrt(), held_n, cover)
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

/// Two RMSEs and their ratio, for a table cell (a dash where nothing was scored).
fn pair([a, b]: [f64; 2]) -> String {
    if b > 0.0 {
        format!("{a:.4} / {b:.4} ({:.2})", a / b)
    } else {
        "-".to_string()
    }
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
        "After the bootstrap = the pings cleaned from a converged block's state (not those of the \
         bootstrap blocks). Causal block = at every {CAUSAL_STRIDE}th published ping, the last row \
         of a block of the {} pings up to it (the block's method without the pings after), \
         beside the blocks at the same ping: the ratio a one-sided estimate of the block's kind \
         gives up against the two-sided one.\n",
        SWATH.block_pings
    )?;
    writeln!(
        out,
        "| scene | lag pings | verdict agreement | z RMSE stream m | z RMSE block m | ratio | after the bootstrap: stream m / block m (ratio) | causal block m / block m (ratio) |"
    )?;
    writeln!(out, "|---|---|---|---|---|---|---|---|")?;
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
                "| {name} | {lag} | {:.4} | {:.4} | {:.4} | {:.2} | {} | {} |",
                c.agreement,
                c.rmse_stream,
                c.rmse_block,
                c.ratio(),
                pair(c.after_bootstrap),
                pair(c.causal)
            )?;
        }
    }
    // What the readers could not read or noted, at the end of the page.
    let mut read_md = String::new();
    if let Some(dir) = real_dir {
        writeln!(
            out,
            "\nReal files: z scored at 5 % of the soundings held out of both (RMSE with the \
             soundings' noise), the share of them within 1.96 sigma_z of the stream's cell and of \
             the block's (the 95 % intervals' cover), and the RMS difference of the two surfaces.\n"
        )?;
        writeln!(
            out,
            "| file | pings | lag pings | verdict agreement | held-out | held-out RMSE stream m | held-out RMSE block m | ratio | after the bootstrap: stream m / block m (ratio) | causal block m / block m (ratio) | 95 % cover stream / block % | stream - block RMS m |"
        )?;
        writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
        let dir_read = crate::real::read_dir(dir, None)?;
        for file in &dir_read.files {
            for lag in LAGS {
                let (c, diff, n, cover) = real(&file.pings, lag);
                writeln!(
                    out,
                    "| {} | {} | {lag} | {:.4} | {n} | {:.4} | {:.4} | {:.2} | {} | {} | {:.2} / {:.2} | {diff:.4} |",
                    file.name,
                    file.pings.len(),
                    c.agreement,
                    c.rmse_stream,
                    c.rmse_block,
                    c.ratio(),
                    pair(c.after_bootstrap),
                    pair(c.causal),
                    100.0 * cover[0],
                    100.0 * cover[1]
                )?;
            }
        }
        read_md = dir_read.markdown();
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
    out.push_str(&read_md);
    Ok(out)
}
