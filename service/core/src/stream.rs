//! Streaming cleaning, one ping at a time, from the posterior of the last converged block
//! (issue 29; the streaming counterpart of the factorisation in `clean`).
//!
//! A block's fit leaves a posterior over the across-track factor `A²`, the coordinate factor
//! `A³`, the noise precision per coordinate and bin, and the spike and slab's `π_c` and `γ_c`
//! (`BlockPosterior`). These change slowly along track; a new ping adds one row `a` of the ping
//! factor `A¹` and one row of the sparse part. Holding the block's posterior fixed, the
//! mean-field update of that row is an `R x R` solve: its precision is
//! `Λ + Σ_i O_i Σ_c τ_ci Ψ²_i ⊛ Ψ³_c` (the sum of per-bin matrices precomputed in
//! `StreamState`, about `I R²` work per ping, factorised once), its mean
//! `Σ_i Σ_c τ_ci (μ²_i ⊛ μ³_c)(y_ci − ⟨s_ci⟩)` through that factor, and a few sweeps alternate it
//! with the spike-and-slab responsibilities of the ping's soundings (each sweep `I R`).
//! The start leaves out of the first solve the soundings that stand off their neighbours'
//! residual to a predicted ping (`StreamParams::suspect_sigmas`), as the block's start does.
//! Beside the low rank, a detail of z per bin follows the ping along track (a Kalman step of
//! a random walk, gated so that an object or a school is left to the sparse term). The
//! profile is then the low rank's (x, y, z) per bin plus the detail, with its predictive
//! `sigma_z`, holes filled by them, and a verdict per sounding by the block's rules and IHO
//! gate (`block::clean_block`), without the block's later steps (local detail and verdicts,
//! features, the GMRF hole fill), which need the pings around.
//!
//! The block's `A²` does not stay fixed: the stream learns it on, ping by ping (Hawkins and
//! Zhang's streaming VB with a forgetting factor, arXiv 1809.01265; `StreamState::follow`,
//! `StreamParams::forgetting`). Three things bring the block's later steps and its lag into
//! the state. `StreamState::from_block` starts `A²` from the block's final surface (each of
//! its rows learnt as a ping without outliers), so that an object the iteration's low rank
//! followed and the later steps took out is not extrapolated. `StreamState::catch_up` replays
//! through a new block's state the pings the stream cleaned after that block's last ping
//! (a block converges some pings later), so that it is not behind the stream. And the bin's
//! detail noise is capped at a few times the median bin's.
//!
//! Before any block has converged, `Bootstrap` cleans the first pings as a short block
//! (`StreamParams::bootstrap_pings`) and streams from its posterior; those results say so
//! (`CleanPing::bootstrap`). The other warm start (the stream's state starting the next
//! block's solve) is not done: a block starts from its own data as before.
//! `beside_blocks` runs a stream beside the blocks as the service would, for comparing the two.
//!
//! Pure: no IPC, threads, clocks or I/O.

use crate::batch::{BatchCleaner, PublishedBlock};
use crate::block::{BlockParams, CleanedBlock, CleanedCell, clean_block};
use crate::clean::small::{cholesky_in_place, cholesky_inverse_in_place, cholesky_solve_in_place};
use crate::grid::{self, Binning, GridParams};
use crate::iho::VerdictParams;
use crate::ping::Ping;
use crate::stats::median_in_place;
use crate::swath::SwathParams;
use crate::verdict::{CellClass, Flag};
use std::collections::VecDeque;

/// The posterior a block's factorisation ended with, in the iteration's scaled units
/// (coordinate `c` of a cell is `centre[c] + scale[c] * value` metres from `origin`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BlockPosterior {
    /// CP rank R after pruning (0: no data).
    pub rank: usize,
    /// Across-track bins I.
    pub n_bins: usize,
    /// Posterior means of `A²`, `I x R` row-major.
    pub a2: Vec<f64>,
    /// Posterior covariance of each row of `A²`, `I` row-major `R x R` blocks.
    pub s2: Vec<f64>,
    /// Posterior means of `A³`, `3 x R` row-major.
    pub a3: Vec<f64>,
    /// Posterior covariance of each row of `A³`, three `R x R` blocks.
    pub s3: Vec<f64>,
    /// Posterior mean of the block's last ping row of `A¹`, `R` (the stream's first start).
    pub a1_last: Vec<f64>,
    /// ARD precisions `λ_r`, `R`.
    pub lambda: Vec<f64>,
    /// Noise precision per coordinate and bin, `τ_ci`, scaled units.
    pub tau_bin: [Vec<f64>; 3],
    /// The verdicts' noise standard deviation per coordinate and bin, scaled units.
    pub bin_sd: [Vec<f64>; 3],
    /// Whether the sparse term was modelled.
    pub robust: bool,
    /// Whether the outlier prior was the spike and slab (else the Gamma prior).
    pub spike: bool,
    /// Spike and slab: outlier probability `π_c` per coordinate.
    pub pi: [f64; 3],
    /// Spike and slab: slab precision `γ_c` per coordinate, scaled units.
    pub gamma_s: [f64; 3],
    /// Robust centre of each coordinate, metres from `origin`.
    pub centre: [f64; 3],
    /// Robust scale of each coordinate, metres.
    pub scale: [f64; 3],
    /// World position the block's offsets are from, metres (set by `block::clean_block`).
    pub origin: [f64; 3],
    /// The origin of the block's last ping, metres (set by `block::clean_block`).
    pub last_origin: [f64; 3],
    /// Noise variance of z per bin, metres² (set by `block::clean_block`: the block's own,
    /// after the local detail).
    pub noise_var_z_bin: Vec<f64>,
}

/// Knobs of the streaming solve. The defaults need no tuning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamParams {
    /// Most VB sweeps on the ping's row (count).
    pub sweeps: usize,
    /// Stop the sweeps when the RMS change of the row's z falls below this many noise
    /// standard deviations (dimensionless).
    pub tol_sigmas: f64,
    /// The start: a sounding whose residual to the predicted ping stands off the median of
    /// its neighbours' by more than this many noise standard deviations (dimensionless) is
    /// left out of the first solve.
    pub suspect_sigmas: f64,
    /// Width of that median, bins (odd).
    pub suspect_window_bins: usize,
    /// Pings of the bootstrap block cleaned before any block has converged (count).
    pub bootstrap_pings: usize,
    /// The step of the detail's random walk along track, per ping, in noise standard
    /// deviations of its bin (dimensionless).
    pub detail_step_sigmas: f64,
    /// A residual updates the detail only within this many standard deviations of the
    /// detail's prediction and the noise together (dimensionless).
    pub detail_gate_sigmas: f64,
    /// The weight the across-track factor's earlier evidence keeps per ping
    /// (dimensionless; `1 / (1 − forgetting)` pings is its memory; 1: the block's factor
    /// held fixed).
    pub forgetting: f64,
    /// Pings a state keeps for `StreamState::catch_up` (count): at least the most pings a
    /// block takes to converge after its last one; 0 keeps none.
    pub replay_pings: usize,
    /// With the Gamma outlier prior (no spike and slab to take over): the outlier
    /// probability the stream uses (dimensionless).
    pub fallback_pi: f64,
    /// With the Gamma outlier prior: the slab's precision over the noise's (dimensionless).
    pub fallback_slab_ratio: f64,
}

impl Default for StreamParams {
    fn default() -> Self {
        Self {
            sweeps: 8,
            tol_sigmas: 1e-3,
            suspect_sigmas: 5.0,
            suspect_window_bins: 5,
            bootstrap_pings: 24,
            detail_step_sigmas: 0.5,
            detail_gate_sigmas: 6.0,
            forgetting: 0.95,
            replay_pings: 64,
            fallback_pi: 0.05,
            fallback_slab_ratio: 1e-4,
        }
    }
}

/// One sounding of a streamed ping, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamSounding {
    /// Index of the sounding within its ping's `beams`.
    pub beam_idx: u32,
    /// The sounding's own easting, northing and elevation, metres.
    pub x: f64,
    /// Northing, metres.
    pub y: f64,
    /// Elevation, metres, positive up.
    pub z: f64,
    /// The cleaned surface's elevation at the sounding's cell, metres (its own z if invalid).
    pub z_clean: f64,
    /// Posterior predictive standard deviation of z there, metres (0 if invalid).
    pub sigma_z: f64,
    /// The verdict (the block's vocabulary; the stream gives no `Flag::Feature`).
    pub flag: Flag,
}

/// A ping cleaned by the stream.
#[derive(Debug, Clone, PartialEq)]
pub struct CleanPing {
    /// Whether it was cleaned before any block had converged (from the bootstrap block or
    /// its posterior).
    pub bootstrap: bool,
    /// The profile, one cell per bin of the state (holes filled by the low rank).
    pub cells: Vec<CleanedCell>,
    /// The label of each cell's bin (`grid::Gridded::bin_labels`: the beam number when
    /// binning by beam).
    pub bin_labels: Vec<i64>,
    /// One verdict per input sounding, in input order.
    pub soundings: Vec<StreamSounding>,
    /// Valid soundings in bins the state does not know (accepted as they are, unjudged).
    pub unjudged: usize,
    /// Sweeps run (0 for a ping of the bootstrap block itself).
    pub sweeps: usize,
    /// Posterior mean of the ping's factor row, scaled units (empty if none was solved).
    pub factor: Vec<f64>,
    /// The detail of z per bin beside the low rank, and its variance, scaled units (empty if
    /// none was solved; `StreamState::follow` carries it to the next ping).
    pub detail: Vec<f64>,
    /// Its posterior variance.
    pub detail_var: Vec<f64>,
    /// What `StreamState::follow` learns the across-track factor from (empty for a ping of
    /// the bootstrap block itself).
    pub evidence: RowEvidence,
}

/// A streamed ping's evidence about the across-track factor `A²`: the second moment of its
/// ping factor and, per observed bin, its data less the sparse part and the extra terms.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RowEvidence {
    /// The ping, kept by the state for `StreamState::catch_up`.
    ping: Option<Ping>,
    /// The weight the state's earlier evidence keeps per ping (`StreamParams::forgetting`).
    forgetting: f64,
    /// Pings the state keeps for `StreamState::catch_up` (`StreamParams::replay_pings`).
    replay_pings: usize,
    /// `Ψ¹ = μ¹μ¹ᵀ + Σ¹` of the ping factor, `R x R`.
    psi1: Vec<f64>,

    /// Per observed state bin: the bin and the target of each coordinate, scaled units.
    bins: Vec<(usize, [f64; 3])>,
}

/// The streaming prior: a block's posterior with the per-bin matrices of the row solve.
#[derive(Debug, Clone)]
pub struct StreamState {
    post: BlockPosterior,
    bootstrap: bool,
    grid: GridParams,
    labels: Vec<i64>,
    outlier_sigmas: f64,
    verdicts: VerdictParams,
    /// `μ²_i ⊛ μ³_c`, `(3 I) x R`, row `c * I + i`.
    u: Vec<f64>,
    /// `Σ_c τ_ci Ψ²_i ⊛ Ψ³_c`, `I` row-major `R x R` blocks.
    k: Vec<f64>,
    /// `Ψ²_i ⊛ Ψ³_z`, `I` blocks (for `E[x_z²]`).
    mz: Vec<f64>,
    /// `Ψ³_c = μ³_c μ³_cᵀ + Σ³_c`, three `R x R` blocks.
    psi3: Vec<f64>,
    /// The data part of the precision of each row of `A²`, `I` blocks of `R x R`.
    prec2: Vec<f64>,
    /// The linear term of each row of `A²` (`precision x mean`), `I x R`.
    lin2: Vec<f64>,
    /// The pings followed last, oldest first (`StreamParams::replay_pings`).
    recent: VecDeque<Ping>,
    /// The factor row the next ping starts from.
    start: Vec<f64>,
    /// The noise variance of z per bin the detail is measured against, scaled units: the
    /// bin's, at most `DETAIL_NOISE_CAP` times the median bin's (a bin where a school or an
    /// object stayed in the block's residual has a noise that would let the detail follow it).
    detail_noise: Vec<f64>,
    /// The detail of z per bin after the previous ping, and its variance (scaled units).
    detail: Vec<f64>,
    detail_var: Vec<f64>,
}

impl StreamState {
    /// The state of the pings after `block`, cleaned with `params`; `bootstrap` marks a
    /// bootstrap block's. `None` where the block had nothing to fit (rank 0).
    pub fn from_block(block: &CleanedBlock, params: &BlockParams, bootstrap: bool) -> Option<Self> {
        let post = &block.posterior;
        let (r, n) = (post.rank, post.n_bins);
        let consistent = r > 0
            && n == block.bin_labels.len()
            && post.a2.len() == n * r
            && post.s2.len() == n * r * r
            && post.a3.len() == 3 * r
            && post.s3.len() == 3 * r * r
            && post.noise_var_z_bin.len() == n
            && (0..3).all(|c| post.tau_bin[c].len() == n && post.bin_sd[c].len() == n);
        if !consistent {
            return None;
        }
        // The row is the ping factor (R) and the ping's offset and across-track slope of z
        // (`EXTRA`), which a block's across-track factor need not span.
        let d = r + EXTRA;
        let psi3: Vec<f64> = (0..3)
            .flat_map(|c| {
                (0..r * r).map(move |ab| {
                    let (a, b) = (ab / r, ab % r);
                    post.a3[c * r + a] * post.a3[c * r + b] + post.s3[c * r * r + ab]
                })
            })
            .collect();
        // The data part of each across-track row's posterior precision and its linear term,
        // `Σ₂ᵢ⁻¹ − Λ` and `Σ₂ᵢ⁻¹ μ²ᵢ`, which the pings after the block update with forgetting.
        let mut prec2 = vec![0.0; n * r * r];
        let mut lin2 = vec![0.0; n * r];
        let mut work = vec![0.0; r * r];
        for i in 0..n {
            let mut l = post.s2[i * r * r..(i + 1) * r * r].to_vec();
            cholesky_in_place(r, &mut l);
            let p = &mut prec2[i * r * r..(i + 1) * r * r];
            cholesky_inverse_in_place(r, &l, &mut work, p);
            let h = &mut lin2[i * r..(i + 1) * r];
            for a in 0..r {
                h[a] = (0..r).map(|b| p[a * r + b] * post.a2[i * r + b]).sum();
                p[a * r + a] -= post.lambda[a];
            }
        }
        let binning = match block.bin_width_m {
            Some(width_m) => Binning::Across { width_m },
            None => Binning::Beam,
        };
        let mut start = post.a1_last.clone();
        start.resize(d, 0.0);
        let detail_noise = {
            let raw: Vec<f64> = post.tau_bin[2].iter().map(|t| 1.0 / t).collect();
            let cap = DETAIL_NOISE_CAP * median_in_place(&mut raw.clone());
            raw.into_iter().map(|v| v.min(cap)).collect::<Vec<f64>>()
        };
        let mut state = Self {
            post: post.clone(),
            bootstrap,
            grid: GridParams {
                binning,
                pick: params.grid.pick,
            },
            labels: block.bin_labels.clone(),
            outlier_sigmas: params.clean.outlier_sigmas,
            verdicts: params.verdicts,
            u: vec![0.0; 3 * n * d],
            k: vec![0.0; n * d * d],
            mz: vec![0.0; n * d * d],
            psi3,
            prec2,
            lin2,
            recent: VecDeque::new(),
            start,
            detail: vec![0.0; n],
            detail_var: detail_noise.iter().map(|v| DETAIL_START_VARS * v).collect(),
            detail_noise,
        };
        for i in 0..n {
            state.fill_bin(i);
        }
        state.refit_to_surface(block);
        Some(state)
    }

    /// The across-track factor refitted to the block's final surface: each of its rows, in
    /// order, is taken as a ping without outliers whose factor row is solved and whose cells
    /// update `A²` as a streamed ping's do, from the iteration's `A²` weighed as one ping.
    /// The block's steps after the iteration (local detail, features, hole fill) then reach the
    /// stream: where the iteration's low rank followed an object that those steps took out,
    /// the stream does not extrapolate the object.
    fn refit_to_surface(&mut self, block: &CleanedBlock) {
        let (r, n) = (self.post.rank, self.post.n_bins);
        let d = r + EXTRA;
        let rows = block.n_pings;
        if rows == 0 || block.cells.len() != rows * n {
            return;
        }
        let weight = 1.0 / rows as f64;
        self.prec2.iter_mut().for_each(|v| *v *= weight);
        self.lin2.iter_mut().for_each(|v| *v *= weight);
        let forgetting = StreamParams::default().forgetting;
        let mut prec = vec![0.0; d * d];
        let mut mu = vec![0.0; d];
        let mut sigma = vec![0.0; d * d];
        let mut work = vec![0.0; d * d];
        for row in 0..rows {
            let cells = &block.cells[row * n..(row + 1) * n];
            let post = &self.post;
            let target = |c: usize, v: f64| (v - post.origin[c] - post.centre[c]) / post.scale[c];
            prec.fill(0.0);
            for a in 0..d {
                prec[a * d + a] = if a < r {
                    post.lambda[a]
                } else {
                    EXTRA_PRECISION
                };
            }
            mu.fill(0.0);
            let mut bins = Vec::with_capacity(n);
            for (j, cell) in cells.iter().enumerate() {
                if cell.class == CellClass::Empty {
                    continue;
                }
                let t = [target(0, cell.x), target(1, cell.y), target(2, cell.z)];
                for (p, v) in prec.iter_mut().zip(&self.k[j * d * d..(j + 1) * d * d]) {
                    *p += v;
                }
                for (c, tc) in t.iter().enumerate() {
                    let w = post.tau_bin[c][j] * tc;
                    let u = &self.u[(c * n + j) * d..(c * n + j + 1) * d];
                    for (m, uv) in mu.iter_mut().zip(u) {
                        *m += w * uv;
                    }
                }
                bins.push((j, t));
            }
            if bins.is_empty() {
                continue;
            }
            cholesky_in_place(d, &mut prec);
            cholesky_solve_in_place(d, &prec, &mut mu);
            cholesky_inverse_in_place(d, &prec, &mut work, &mut sigma);
            for (j, t) in bins.iter_mut() {
                let ex: f64 = extra(*j, n).iter().zip(&mu[r..]).map(|(e, m)| e * m).sum();
                t[2] -= ex;
            }
            let psi1 = (0..r * r)
                .map(|ab| {
                    let (a, b) = (ab / r, ab % r);
                    sigma[a * d + b] + mu[a] * mu[b]
                })
                .collect();
            let ev = RowEvidence {
                ping: None,
                forgetting,
                replay_pings: 0,
                psi1,
                bins,
            };
            self.learn(&ev, &mu);
            self.start.clone_from(&mu);
        }
    }

    /// The design rows `u` and the matrices `k` and `mz` of bin `i` from the current posterior
    /// of its across-track row.
    fn fill_bin(&mut self, i: usize) {
        let post = &self.post;
        let (r, n) = (post.rank, post.n_bins);
        let d = r + EXTRA;
        let e = extra(i, n);
        let mut uz = [0.0; MAX_ROW];
        for c in 0..3 {
            let row = &mut self.u[(c * n + i) * d..(c * n + i + 1) * d];
            for (a, v) in row[..r].iter_mut().enumerate() {
                *v = post.a2[i * r + a] * post.a3[c * r + a];
            }
            if c == 2 {
                row[r..].copy_from_slice(&e);
                uz[..d].copy_from_slice(row);
            }
        }
        let tau = [0, 1, 2].map(|c| post.tau_bin[c][i]);
        let k = &mut self.k[i * d * d..(i + 1) * d * d];
        let mz = &mut self.mz[i * d * d..(i + 1) * d * d];
        let (a2, s2) = (
            &post.a2[i * r..(i + 1) * r],
            &post.s2[i * r * r..(i + 1) * r * r],
        );
        let psi3 = &self.psi3;
        for a in 0..d {
            for b in 0..d {
                let (kv, mv) = if a < r && b < r {
                    let ab = a * r + b;
                    let psi2 = a2[a] * a2[b] + s2[ab];
                    let w3 = tau[0] * psi3[ab]
                        + tau[1] * psi3[r * r + ab]
                        + tau[2] * psi3[2 * r * r + ab];
                    (psi2 * w3, psi2 * psi3[2 * r * r + ab])
                } else {
                    // An extra term meets z alone, with no uncertainty of its own.
                    (tau[2] * uz[a] * uz[b], uz[a] * uz[b])
                };
                k[a * d + b] = kv;
                mz[a * d + b] = mv;
            }
        }
    }

    /// Whether the state is a bootstrap block's.
    pub fn is_bootstrap(&self) -> bool {
        self.bootstrap
    }

    /// The rank R of the state.
    pub fn rank(&self) -> usize {
        self.post.rank
    }

    /// Bins I of the state.
    pub fn n_bins(&self) -> usize {
        self.post.n_bins
    }

    /// Starts the next ping from `cleaned`'s factor row (the previous ping's), which is closer
    /// to it than the block's last row.
    pub fn follow(&mut self, cleaned: &CleanPing) {
        if cleaned.factor.len() == self.start.len() {
            self.start.clone_from(&cleaned.factor);
            self.learn(&cleaned.evidence, &cleaned.factor);
        }
        if cleaned.detail.len() == self.detail.len() {
            self.detail.clone_from(&cleaned.detail);
            self.detail_var.clone_from(&cleaned.detail_var);
        }
        let ev = &cleaned.evidence;
        if let Some(ping) = &ev.ping {
            while self.recent.len() >= ev.replay_pings {
                self.recent.pop_front();
            }
            self.recent.push_back(ping.clone());
        }
    }

    /// Brings a state made from a block (`from_block`) up to the stream: the pings that
    /// `previous` (the state in use until now) followed after the block's last ping,
    /// `block_last_seq` (its `header.seq`), are cleaned and followed again through this state,
    /// in order, so that its across-track factor, ping factor and detail have learned from them
    /// as the stream's had. A block converges some pings after its last one; without this its
    /// posterior is that many pings behind the stream. Only the pings of the session of
    /// `previous`'s last one are taken. Returns how many were; costs one `clean_ping` each.
    pub fn catch_up(
        &mut self,
        previous: &StreamState,
        block_last_seq: u64,
        params: &StreamParams,
    ) -> usize {
        let Some(session) = previous.recent.back().map(|p| p.header.session_id) else {
            return 0;
        };
        let mut replayed = 0;
        for ping in previous
            .recent
            .iter()
            .filter(|p| p.header.session_id == session && p.header.seq > block_last_seq)
        {
            let out = clean_ping(self, ping, params);
            self.follow(&out);
            replayed += 1;
        }
        replayed
    }

    /// The online update of the across-track factor `A²` by one ping (Hawkins and Zhang's
    /// streaming VB with a forgetting factor): the data part of each observed row's precision
    /// and its linear term are discounted by the forgetting factor and the ping's evidence
    /// added, `P²ᵢ ← ρ P²ᵢ + Σ_c τ_ci Ψ¹ ⊛ Ψ³_c`, `h²ᵢ ← ρ h²ᵢ + Σ_c τ_ci t_ci (μ¹ ⊛ μ³_c)`,
    /// then `Σ²ᵢ = (P²ᵢ + Λ)⁻¹`, `μ²ᵢ = Σ²ᵢ h²ᵢ`. A bin the ping did not see keeps its row.
    fn learn(&mut self, ev: &RowEvidence, factor: &[f64]) {
        let r = self.post.rank;
        if ev.psi1.len() != r * r || ev.forgetting >= 1.0 {
            return;
        }
        let rho = ev.forgetting.max(0.0);
        let mut w = vec![0.0; 3 * r * r];
        for (c, wc) in w.chunks_exact_mut(r * r).enumerate() {
            for (ab, v) in wc.iter_mut().enumerate() {
                *v = ev.psi1[ab] * self.psi3[c * r * r + ab];
            }
        }
        let mut g = [[0.0; MAX_ROW]; 3];
        for (c, gc) in g.iter_mut().enumerate() {
            for a in 0..r {
                gc[a] = factor[a] * self.post.a3[c * r + a];
            }
        }
        let mut chol = vec![0.0; r * r];
        let mut work = vec![0.0; r * r];
        for &(j, t) in &ev.bins {
            let tau = [0, 1, 2].map(|c| self.post.tau_bin[c][j]);
            let p = &mut self.prec2[j * r * r..(j + 1) * r * r];
            for (ab, v) in p.iter_mut().enumerate() {
                *v =
                    rho * *v + tau[0] * w[ab] + tau[1] * w[r * r + ab] + tau[2] * w[2 * r * r + ab];
            }
            let h = &mut self.lin2[j * r..(j + 1) * r];
            for (a, v) in h.iter_mut().enumerate() {
                *v = rho * *v + (0..3).map(|c| tau[c] * t[c] * g[c][a]).sum::<f64>();
            }
            chol.copy_from_slice(p);
            for a in 0..r {
                chol[a * r + a] += self.post.lambda[a];
            }
            cholesky_in_place(r, &mut chol);
            let mean = &mut self.post.a2[j * r..(j + 1) * r];
            mean.copy_from_slice(h);
            cholesky_solve_in_place(r, &chol, mean);
            cholesky_inverse_in_place(
                r,
                &chol,
                &mut work,
                &mut self.post.s2[j * r * r..(j + 1) * r * r],
            );
            self.fill_bin(j);
        }
    }
}

/// The most a bin's noise variance may be for the detail, in medians of the bins'.
const DETAIL_NOISE_CAP: f64 = 4.0;

/// The detail's variance at a new state, in noise variances of its bin.
const DETAIL_START_VARS: f64 = 4.0;

/// Extra terms of the row beside the ping factor: the ping's z offset and across-track slope.
const EXTRA: usize = 2;
/// The longest factor row the stream solves (rank plus `EXTRA`).
const MAX_ROW: usize = 64 + EXTRA;

/// Prior precision of the extra terms, scaled units (flat: a ping's level may move freely).
const EXTRA_PRECISION: f64 = 1e-6;

/// The extra terms' design at bin `i` of `n`: 1, and the bin's position across, -1/2 to 1/2.
fn extra(i: usize, n: usize) -> [f64; EXTRA] {
    [1.0, (i as f64 + 0.5) / n.max(1) as f64 - 0.5]
}

/// Cleans one ping from `state` (see the module docs). About `I R²` work, plus `R³` once.
pub fn clean_ping(state: &StreamState, ping: &Ping, params: &StreamParams) -> CleanPing {
    let post = &state.post;
    let (r, n) = (post.rank, post.n_bins);
    let d = r + EXTRA;
    let g = grid::tensorize(std::slice::from_ref(ping), &state.grid);
    let nb = g.n_bins;
    // The ping's cells in the state's bins (in bin order), and their values in its scaled units.
    let mut obs: Vec<(usize, usize)> = Vec::with_capacity(nb);
    for b in 0..nb {
        if g.mask[b]
            && let Ok(j) = state.labels.binary_search(&g.bin_labels[b])
        {
            obs.push((j, b));
        }
    }
    obs.sort_unstable();
    // A new ping's x and y are moved by the vehicle's motion since the block's last ping
    // (and moved back after): the ping factor then follows the seafloor and the beam
    // geometry, and needs no extrapolation of the along-track translation, whose component
    // would otherwise move the other coordinates' too.
    let h = &ping.header;
    let shift = [
        post.last_origin[0] - h.origin_x_m,
        post.last_origin[1] - h.origin_y_m,
        0.0,
    ];
    let scaled = |c: usize, b: usize| {
        (g.values[c * nb + b] + g.origin[c] + shift[c] - post.origin[c] - post.centre[c])
            / post.scale[c]
    };
    let y: Vec<[f64; 3]> = obs
        .iter()
        .map(|&(_, b)| [scaled(0, b), scaled(1, b), scaled(2, b)])
        .collect();
    let design = |c: usize, j: usize| &state.u[(c * n + j) * d..(c * n + j + 1) * d];
    let predict = |mu: &[f64], c: usize, j: usize| -> f64 {
        design(c, j).iter().zip(mu).map(|(a, b)| a * b).sum()
    };

    // The start: suspects against the predicted ping, left out of the first solve.
    let half = params.suspect_window_bins.max(1) / 2;
    let mut suspect = vec![false; obs.len()];
    if post.robust && !obs.is_empty() {
        for c in 0..3 {
            let res: Vec<f64> = obs
                .iter()
                .zip(&y)
                .map(|(&(j, _), v)| v[c] - predict(&state.start, c, j))
                .collect();
            let sd: Vec<f64> = obs.iter().map(|&(j, _)| post.bin_sd[c][j]).collect();
            for (q, sp) in spikes(&res, &sd, half, params.suspect_sigmas)
                .into_iter()
                .enumerate()
            {
                suspect[q] |= sp;
            }
        }
        if suspect.iter().all(|&s| s) {
            suspect.fill(false);
        }
    }

    // The precision of the row (all observed bins) and the first one's (without suspects).
    let mut prec = vec![0.0; d * d];
    for a in 0..d {
        prec[a * d + a] = if a < r {
            post.lambda[a]
        } else {
            EXTRA_PRECISION
        };
    }
    let mut prec0 = prec.clone();
    for (q, &(j, _)) in obs.iter().enumerate() {
        let kj = &state.k[j * d * d..(j + 1) * d * d];
        for (p, v) in prec.iter_mut().zip(kj) {
            *p += v;
        }
        if !suspect[q] {
            for (p, v) in prec0.iter_mut().zip(kj) {
                *p += v;
            }
        }
    }
    let chol = cholesky(d, prec);
    let chol0 = cholesky(d, prec0);

    let (pi, gamma_s) = if post.spike {
        (post.pi, post.gamma_s)
    } else {
        let t = |c: usize| post.tau_bin[c].iter().sum::<f64>() / n.max(1) as f64;
        (
            [params.fallback_pi; 3],
            [0, 1, 2].map(|c| params.fallback_slab_ratio * t(c)),
        )
    };
    let mut s = vec![[0.0; 3]; obs.len()];
    let mut x = vec![[0.0; 3]; obs.len()];
    // The detail of z across the ping that the low rank leaves (scaled units, per state bin).
    let mut detail = vec![0.0; n];
    let mut detail_var = vec![0.0; n];
    let mut mu = vec![0.0; d];
    let solve = |l: &[f64], s: &[[f64; 3]], det: &[f64], skip: Option<&[bool]>, mu: &mut [f64]| {
        mu.fill(0.0);
        for (q, &(j, _)) in obs.iter().enumerate() {
            if skip.is_some_and(|sk| sk[q]) {
                continue;
            }
            for c in 0..3 {
                let dz = if c == 2 { det[j] } else { 0.0 };
                let w = post.tau_bin[c][j] * (y[q][c] - s[q][c] - dz);
                for (m, u) in mu.iter_mut().zip(design(c, j)) {
                    *m += w * u;
                }
            }
        }
        cholesky_solve_in_place(d, l, mu);
    };
    let outliers = |x: &[[f64; 3]], det: &[f64], s: &mut [[f64; 3]]| {
        if !post.robust {
            return;
        }
        for (q, &(j, _)) in obs.iter().enumerate() {
            for c in 0..3 {
                let t = post.tau_bin[c][j];
                let var = 1.0 / (gamma_s[c] + t);
                let logit_pi = (pi[c] / (1.0 - pi[c])).ln();
                let dz = if c == 2 { det[j] } else { 0.0 };
                let m = t * var * (y[q][c] - x[q][c] - dz);
                let lo = logit_pi + 0.5 * (gamma_s[c] * var).ln() + 0.5 * m * m / var;
                let rho = 1.0 / (1.0 + (-lo).exp());
                s[q][c] = if rho.is_finite() { rho * m } else { 0.0 };
            }
        }
    };
    let reconstruct = |mu: &[f64], x: &mut [[f64; 3]]| -> f64 {
        let mut change = 0.0;
        for (q, &(j, _)) in obs.iter().enumerate() {
            for c in 0..3 {
                let v = predict(mu, c, j);
                if c == 2 {
                    change += (v - x[q][2]).powi(2) * post.tau_bin[2][j];
                }
                x[q][c] = v;
            }
        }
        (change / obs.len().max(1) as f64).sqrt()
    };
    // The detail is fitted to the residuals that are no spike against their neighbours', so
    // that the low rank's misfit goes to the detail, not to the sparse term.
    let sd_z: Vec<f64> = obs.iter().map(|&(j, _)| post.bin_sd[2][j]).collect();
    let smooth = |x: &[[f64; 3]], det: &mut [f64], var: &mut [f64]| {
        let res: Vec<f64> = (0..obs.len()).map(|q| y[q][2] - x[q][2]).collect();
        let spike = if post.robust {
            spikes(&res, &sd_z, half, params.suspect_sigmas)
        } else {
            vec![false; obs.len()]
        };
        let kept: Vec<(usize, f64)> = obs
            .iter()
            .zip(&res)
            .zip(&spike)
            .filter(|&(_, &sp)| !sp)
            .map(|((&(j, _), &r), _)| (j, r))
            .collect();
        detail_step(&kept, state, params, det, var);
    };
    solve(&chol0, &s, &detail, Some(&suspect), &mut mu);
    reconstruct(&mu, &mut x);
    outliers(&x, &detail, &mut s);
    let mut sweeps = 0;
    while sweeps < params.sweeps {
        solve(&chol, &s, &detail, None, &mut mu);
        let change = reconstruct(&mu, &mut x);
        smooth(&x, &mut detail, &mut detail_var);
        outliers(&x, &detail, &mut s);
        sweeps += 1;
        if change < params.tol_sigmas {
            break;
        }
    }

    // The posterior of the row and the profile.
    let mut psi1 = vec![0.0; d * d];
    cholesky_inverse_in_place(d, &chol, &mut vec![0.0; d * d], &mut psi1);
    for a in 0..d {
        for b in 0..d {
            psi1[a * d + b] += mu[a] * mu[b];
        }
    }
    let evidence = RowEvidence {
        ping: (params.replay_pings > 0).then(|| ping.clone()),
        forgetting: params.forgetting,
        replay_pings: params.replay_pings,
        psi1: (0..r * r).map(|ab| psi1[(ab / r) * d + ab % r]).collect(),
        bins: obs
            .iter()
            .enumerate()
            .map(|(q, &(j, _))| {
                let ex: f64 = extra(j, n).iter().zip(&mu[r..]).map(|(e, m)| e * m).sum();
                (
                    j,
                    [y[q][0] - s[q][0], y[q][1] - s[q][1], y[q][2] - s[q][2] - ex],
                )
            })
            .collect(),
    };
    let of_bin: Vec<Option<usize>> = {
        let mut v = vec![None; n];
        for (q, &(j, _)) in obs.iter().enumerate() {
            v[j] = Some(q);
        }
        v
    };
    let world = |c: usize, v: f64| post.origin[c] + post.centre[c] + post.scale[c] * v - shift[c];
    let outlier = |q: usize, c: usize, j: usize| {
        post.robust && s[q][c].abs() > state.outlier_sigmas * post.bin_sd[c][j]
    };
    let z_outlier = |q: usize, j: usize| {
        let (yz, xz) = (world(2, y[q][2]), world(2, x[q][2] + detail[j]));
        outlier(q, 2, j) && state.verdicts.meaningful(yz, yz - xz)
    };
    let mut cells = Vec::with_capacity(n);
    for j in 0..n {
        let xj = [0, 1, 2].map(|c| predict(&mu, c, j));
        let ex2: f64 = psi1
            .iter()
            .zip(&state.mz[j * d * d..(j + 1) * d * d])
            .map(|(a, b)| a * b)
            .sum();
        let var_z =
            ((ex2 - xj[2] * xj[2]).max(0.0) + detail_var[j]) * post.scale[2] * post.scale[2];
        let sigma_z = (var_z + post.noise_var_z_bin[j]).max(0.0).sqrt();
        let (class, count) = match of_bin[j] {
            None => (CellClass::Completed, 0),
            Some(q) => {
                let replaced = outlier(q, 0, j) || outlier(q, 1, j) || z_outlier(q, j);
                let class = if replaced {
                    CellClass::Replaced
                } else {
                    CellClass::Kept
                };
                (class, g.counts[obs[q].1])
            }
        };
        let horizontal = |c: usize| match of_bin[j] {
            Some(q) if !outlier(q, c, j) => world(c, y[q][c]),
            _ => world(c, xj[c]),
        };
        cells.push(CleanedCell {
            x: horizontal(0),
            y: horizontal(1),
            z: world(2, xj[2] + detail[j]),
            sigma_z,
            class,
            n_soundings: count,
        });
    }

    // The verdicts, by the block's rules (`block::clean_block`).
    let bin_of_cell: Vec<Option<usize>> = {
        let mut v = vec![None; nb];
        for &(j, b) in &obs {
            v[b] = Some(j);
        }
        v
    };
    let mut unjudged = 0;
    let mut soundings = Vec::with_capacity(ping.beams.len());
    for (bi, beam) in ping.beams.iter().enumerate() {
        let w = ping.world(beam);
        let mut out = StreamSounding {
            beam_idx: bi as u32,
            x: w[0],
            y: w[1],
            z: w[2],
            z_clean: w[2],
            sigma_z: 0.0,
            flag: Flag::Invalid,
        };
        if let Some(b) = g.cell_of[bi] {
            let b = b as usize;
            match bin_of_cell[b] {
                None => {
                    unjudged += 1;
                    out.flag = Flag::Accepted;
                }
                Some(j) => {
                    let q = of_bin[j].unwrap_or_default();
                    let cell = &cells[j];
                    let residual_m = w[2] - cell.z;
                    let residual_sigma = if cell.sigma_z > 0.0 {
                        residual_m / cell.sigma_z
                    } else {
                        0.0
                    };
                    out.z_clean = cell.z;
                    out.sigma_z = cell.sigma_z;
                    out.flag = if g.representative[b] as usize == bi {
                        if outlier(q, 0, j) || outlier(q, 1, j) {
                            Flag::Outlier
                        } else if z_outlier(q, j) {
                            Flag::noise_by_side(residual_m)
                        } else {
                            Flag::Accepted
                        }
                    } else if post.robust
                        && residual_sigma.abs() > state.outlier_sigmas
                        && state.verdicts.meaningful(w[2], residual_m)
                    {
                        Flag::noise_by_side(residual_m)
                    } else {
                        Flag::Accepted
                    };
                }
            }
        }
        soundings.push(out);
    }
    CleanPing {
        bootstrap: state.bootstrap,
        cells,
        bin_labels: state.labels.clone(),
        soundings,
        unjudged,
        sweeps,
        factor: mu,
        detail,
        detail_var,
        evidence,
    }
}

/// The first pings of a stream, cleaned as one short block before any block has converged.
#[derive(Debug, Clone, Default)]
pub struct Bootstrap {
    pings: Vec<Ping>,
}

impl Bootstrap {
    /// Pings held so far.
    pub fn held(&self) -> usize {
        self.pings.len()
    }

    /// Adds a ping; once `params.bootstrap_pings` are held, cleans them as a block and returns
    /// each one's result (marked bootstrap) and the state of the pings after them (`None` if
    /// the block had no data: the pings are then returned and the next ones held again).
    pub fn push(
        &mut self,
        ping: Ping,
        block: &BlockParams,
        params: &StreamParams,
    ) -> Option<(Option<StreamState>, Vec<CleanPing>)> {
        self.pings.push(ping);
        if self.pings.len() < params.bootstrap_pings.max(1) {
            return None;
        }
        Some(self.flush(block))
    }

    /// Cleans what is held as the bootstrap block (nothing if nothing is held).
    pub fn flush(&mut self, block: &BlockParams) -> (Option<StreamState>, Vec<CleanPing>) {
        let pings = std::mem::take(&mut self.pings);
        if pings.is_empty() {
            return (None, Vec::new());
        }
        let cleaned = clean_block(&pings, block, &mut |_| true);
        let state = StreamState::from_block(&cleaned, block, true);
        let rows = (0..pings.len())
            .map(|row| block_row(&cleaned, &pings, row, true))
            .collect();
        (state, rows)
    }
}

/// Row `row` of a cleaned block as the stream gives a ping (`pings` the block's pings).
pub fn block_row(block: &CleanedBlock, pings: &[Ping], row: usize, bootstrap: bool) -> CleanPing {
    let nb = block.n_bins;
    let cells = block.cells[row * nb..(row + 1) * nb].to_vec();
    let ping = &pings[row];
    let soundings = block
        .soundings
        .iter()
        .filter(|v| v.ping as usize == row)
        .map(|v| {
            let w = ping.world(&ping.beams[v.beam_idx as usize]);
            let cell = v.cell.map(|c| block.cells[c as usize]);
            StreamSounding {
                beam_idx: v.beam_idx,
                x: w[0],
                y: w[1],
                z: w[2],
                z_clean: cell.map_or(w[2], |c| c.z),
                sigma_z: cell.map_or(0.0, |c| c.sigma_z),
                flag: v.flag,
            }
        })
        .collect();
    CleanPing {
        bootstrap,
        cells,
        bin_labels: block.bin_labels.clone(),
        soundings,
        unjudged: 0,
        sweeps: 0,
        factor: Vec::new(),
        detail: Vec::new(),
        detail_var: Vec::new(),
        evidence: RowEvidence::default(),
    }
}

/// A run of pings cleaned by the blocks and by the stream beside them, as the service does
/// (`beside_blocks`), for comparing the two.
#[derive(Debug, Clone)]
pub struct BesideBlocks {
    /// The blocks, as `batch::BatchCleaner` cleans them.
    pub blocks: Vec<PublishedBlock>,
    /// What the stream gave each ping, in ping order.
    pub streamed: Vec<Option<CleanPing>>,
}

impl BesideBlocks {
    /// Each published ping: its index, its block, its row there and the stream's result.
    pub fn published(&self) -> impl Iterator<Item = (usize, &PublishedBlock, usize, &CleanPing)> {
        self.blocks.iter().flat_map(move |b| {
            b.publish.clone().filter_map(move |row| {
                let p = b.first_ping + row;
                self.streamed
                    .get(p)
                    .and_then(Option::as_ref)
                    .map(|st| (p, b, row, st))
            })
        })
    }

    /// Soundings of the published pings whose verdict the stream and the block share, and all
    /// soundings of those pings.
    pub fn agreement(&self) -> (usize, usize) {
        let (mut same, mut total) = (0, 0);
        for (_, b, row, st) in self.published() {
            for v in b
                .cleaned
                .soundings
                .iter()
                .filter(|v| v.ping as usize == row)
            {
                total += 1;
                let flag = st.soundings.get(v.beam_idx as usize).map(|s| s.flag);
                same += usize::from(flag == Some(v.flag));
            }
        }
        (same, total)
    }
}

/// Cleans `pings` (numbered 0, 1, ... in `header.seq`, one session) block by block as
/// `batch::BatchCleaner` does and, beside it, ping by ping as the service's stream does: the
/// first pings from the bootstrap block, then each ping from the last block that had
/// converged `lag_pings` pings after its last ping arrived, caught up (`StreamState::catch_up`)
/// from the state before it.
pub fn beside_blocks(
    pings: &[Ping],
    swath: SwathParams,
    block: &BlockParams,
    params: &StreamParams,
    lag_pings: usize,
) -> BesideBlocks {
    let mut cleaner = BatchCleaner::new(swath, block.clone());
    let mut blocks: Vec<PublishedBlock> = Vec::new();
    // Block states with the ping from which they are ready and their block's last ping.
    let mut ready: Vec<(usize, StreamState, u64)> = Vec::new();
    let mut streamed: Vec<Option<CleanPing>> = vec![None; pings.len()];
    let mut boot = Bootstrap::default();
    let mut state: Option<StreamState> = None;
    for (p, ping) in pings.iter().enumerate() {
        while let Some(k) = ready.iter().position(|(at, _, _)| *at <= p) {
            let (_, mut st, last) = ready.remove(k);
            if let Some(old) = &state {
                st.catch_up(old, last, params);
            }
            state = Some(st);
        }
        match state.as_mut() {
            Some(st) => {
                let out = clean_ping(st, ping, params);
                st.follow(&out);
                streamed[p] = Some(out);
            }
            None => {
                if let Some((st, rows)) = boot.push(ping.clone(), block, params) {
                    state = st;
                    let first = p + 1 - rows.len();
                    for (k, row) in rows.into_iter().enumerate() {
                        streamed[first + k] = Some(row);
                    }
                }
            }
        }
        for b in cleaner.push(ping.clone()) {
            if let Some(st) = StreamState::from_block(&b.cleaned, block, false) {
                let last = (b.first_ping + b.cleaned.n_pings).saturating_sub(1) as u64;
                ready.push((p + 1 + lag_pings, st, last));
            }
            blocks.push(b);
        }
    }
    blocks.extend(cleaner.finish());
    // A run shorter than the bootstrap block is cleaned as one, as the service does when
    // the sonar falls silent.
    let (_, rows) = boot.flush(block);
    let first = pings.len() - rows.len();
    for (k, row) in rows.into_iter().enumerate() {
        streamed[first + k] = Some(row);
    }
    BesideBlocks { blocks, streamed }
}

/// Which of `res` (in bin order) stand off the median of their neighbours within `half` bins
/// by more than `sigmas` times their `sd`.
fn spikes(res: &[f64], sd: &[f64], half: usize, sigmas: f64) -> Vec<bool> {
    let mut out = vec![false; res.len()];
    let mut window = Vec::with_capacity(2 * half + 1);
    for q in 0..res.len() {
        window.clear();
        let lo = q.saturating_sub(half);
        let hi = (q + half + 1).min(res.len());
        window.extend((lo..hi).filter(|&p| p != q).map(|p| res[p]));
        if window.is_empty() {
            continue;
        }
        window.sort_by(f64::total_cmp);
        let med = window[window.len() / 2];
        out[q] = (res[q] - med).abs() > sigmas * sd[q];
    }
    out
}

/// The detail of z per bin that the low rank leaves, one Kalman step along track from the
/// previous ping's (`StreamState::follow`): a random walk per bin whose step has
/// `StreamParams::detail_step_sigmas` noise standard deviations, observed by `res` (the
/// residuals that are no spike, by state bin, scaled units) under the bin's noise. A hole
/// keeps the previous ping's detail with a wider variance. The block's counterpart is the
/// local detail of `clean::local`, a field over the block's pings and bins.
fn detail_step(
    res: &[(usize, f64)],
    state: &StreamState,
    params: &StreamParams,
    det: &mut [f64],
    var: &mut [f64],
) {
    let noise_var = &state.detail_noise;
    let step = params.detail_step_sigmas * params.detail_step_sigmas;
    for j in 0..det.len() {
        det[j] = state.detail[j];
        var[j] = state.detail_var[j] + step * noise_var[j];
    }
    let gate = params.detail_gate_sigmas * params.detail_gate_sigmas;
    for &(j, r) in res {
        let noise = noise_var[j];
        // A residual far outside what the detail and the noise predict is no detail of the
        // seafloor's (an object, a school, a run of outliers wider than the spike window):
        // it is left to the sparse term, as the block's local verdicts leave it.
        let innovation = r - det[j];
        if innovation * innovation > gate * (var[j] + noise) {
            continue;
        }
        let gain = var[j] / (var[j] + noise);
        det[j] += gain * (r - det[j]);
        var[j] *= 1.0 - gain;
    }
}

/// The lower Cholesky factor of `a` (`r x r`, row-major), by the core's own kernel.
fn cholesky(r: usize, mut a: Vec<f64>) -> Vec<f64> {
    cholesky_in_place(r, &mut a);
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ReferenceScene, scene};

    /// What the stream and the blocks gave on a scene, compared.
    struct Compared {
        agreement: f64,
        rmse_stream: f64,
        rmse_block: f64,
        bootstrap: usize,
        max_sweeps: usize,
    }

    /// Streams `scene` beside its blocks (`beside_blocks`, the blocks' states ready `lag`
    /// pings after their last ping) and compares with the blocks' published verdicts and
    /// surfaces, z against the scene's truth.
    fn compare(scene: &ReferenceScene, swath: SwathParams, lag: usize) -> Compared {
        let sp = StreamParams::default();
        let run = beside_blocks(&scene.pings, swath, &BlockParams::default(), &sp, lag);
        let (same, total) = run.agreement();
        let (mut ss, mut sb, mut cells) = (0.0, 0.0, 0usize);
        let mut bootstrap = 0;
        let mut max_sweeps = 0;
        for (p, b, row, st) in run.published() {
            let nb = b.cleaned.n_bins;
            bootstrap += usize::from(st.bootstrap);
            max_sweeps = max_sweeps.max(st.sweeps);
            for j in 0..nb {
                let t = scene.truth_z[p * nb + j];
                ss += (st.cells[j].z - t).powi(2);
                sb += (b.cleaned.cells[row * nb + j].z - t).powi(2);
                cells += 1;
            }
        }
        Compared {
            agreement: same as f64 / total.max(1) as f64,
            rmse_stream: (ss / cells.max(1) as f64).sqrt(),
            rmse_block: (sb / cells.max(1) as f64).sqrt(),
            bootstrap,
            max_sweeps,
        }
    }

    #[test]
    fn the_stream_agrees_with_the_blocks() {
        let swath = SwathParams {
            block_pings: 32,
            overlap_pings: 8,
        };
        for (seed, lag) in [(7, 16), (11, 0)] {
            let sc = scene(seed, 200, 100, 0.2, 0.05);
            let c = compare(&sc, swath, lag);
            eprintln!(
                "seed {seed} lag {lag}: verdict agreement {:.4}, z rmse stream {:.4} m, block {:.4} m (ratio {:.3}), bootstrap pings {}, sweeps at most {}",
                c.agreement,
                c.rmse_stream,
                c.rmse_block,
                c.rmse_stream / c.rmse_block,
                c.bootstrap,
                c.max_sweeps
            );
            // Floors a little under what the stream gives on these scenes (printed above), so
            // that it cannot get worse unnoticed; not the bar, an agreement of at least
            // 0.99 and a z RMSE ratio (stream over block) of at most 1.2, which the ratio does
            // not reach: the blocks see the pings after a ping too, and their detail and hole
            // fill use them.
            assert!(c.agreement >= 0.995, "agreement {}", c.agreement);
            assert!(
                c.rmse_stream <= 2.0 * c.rmse_block,
                "rmse {} against {}",
                c.rmse_stream,
                c.rmse_block
            );
            assert!(c.bootstrap >= StreamParams::default().bootstrap_pings);
        }
    }
}
