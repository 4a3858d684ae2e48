//! The streaming prior (`StreamState`): a block's posterior held as the per-bin terms of the
//! row solve, and its online update by every streamed ping.
//!
//! Per bin `i` the state keeps the second moment `Ψ²ᵢ = μ²ᵢμ²ᵢᵀ + Σ²ᵢ` of its row of `A²`
//! (packed symmetric), from which a ping row's precision is summed per ping with the weights
//! of that ping (`PrecisionSums`), and the data part of the row's precision and its linear term,
//! which each ping discounts by the forgetting factor and adds to (`StreamState::learn`, the
//! rows solved four at a time by `clean::small::RowBatch`).

use super::detail::DetailModes;
use super::{BlockPosterior, CleanPing, RowEvidence, StreamParams, clean_ping};
use crate::block::{BlockParams, CleanedBlock};
use crate::clean::TextureParams;
use crate::clean::small::{
    BATCH, RowBatch, cholesky_in_place, cholesky_inverse_in_place, cholesky_solve_in_place,
    packed_len,
};
use crate::continuity::ContinuityParams;
use crate::grid::{Binning, GridParams};
use crate::iho::VerdictParams;
use crate::ping::Ping;
use crate::stats::median_in_place;
use crate::verdict::CellClass;
use std::collections::VecDeque;

/// The most a bin's noise variance may be for the detail, in medians of the bins'.
const DETAIL_NOISE_CAP: f64 = 4.0;

/// The detail's variance at a new state, in noise variances of its bin.
const DETAIL_START_VARS: f64 = 4.0;

/// Extra terms of the row beside the ping factor: the ping's z offset and across-track slope.
pub(super) const EXTRA: usize = 2;
/// The longest factor row the stream solves (rank plus `EXTRA`).
pub(super) const MAX_ROW: usize = 64 + EXTRA;

/// Prior precision of the extra terms, scaled units (flat: a ping's level may move freely).
const EXTRA_PRECISION: f64 = 1e-6;

/// The extra terms' design at bin `i` of `n`: 1, and the bin's position across, -1/2 to 1/2.
pub(super) fn extra(i: usize, n: usize) -> [f64; EXTRA] {
    [1.0, (i as f64 + 0.5) / n.max(1) as f64 - 0.5]
}

/// The spike and slab's terms of one coordinate at one bin, fixed for a state: the slab's
/// posterior variance `1 / (γ + τ)`, the share `τ / (γ + τ)` of a residual its mean takes, and
/// the log odds of an outlier before the residual, `logit π + ½ ln(γ / (γ + τ))`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Slab {
    pub(super) var: f64,
    pub(super) share: f64,
    pub(super) log_odds: f64,
}

/// The slab terms of every bin and coordinate of `post`, outlier probabilities `pi` and slab
/// precisions `gamma`.
pub(super) fn slab_terms(post: &BlockPosterior, pi: [f64; 3], gamma: [f64; 3]) -> Vec<[Slab; 3]> {
    let logit = pi.map(|p| (p / (1.0 - p)).ln());
    (0..post.n_bins)
        .map(|j| {
            [0, 1, 2].map(|c| {
                let t = post.tau_bin[c][j];
                let var = 1.0 / (gamma[c] + t);
                Slab {
                    var,
                    share: t * var,
                    log_odds: logit[c] + 0.5 * (gamma[c] * var).ln(),
                }
            })
        })
        .collect()
}

/// A streamed ping's cells as the next ping's continuity reads them (`continuity::restore`,
/// across two rows), per bin of the state that cleaned it: its sounding's residual to the
/// surface before any was restored (metres, 0 without a sounding), whether it has one and
/// whether it was accepted.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct SeafloorRow {
    /// The ping's `header.session_id` and `header.seq`: only the next ping of the same
    /// session reads the row.
    pub(super) session: u64,
    pub(super) seq: u64,
    /// The bins' labels (`grid::Gridded::bin_labels`) of the state that cleaned it.
    pub(super) labels: Vec<i64>,
    pub(super) residual_m: Vec<f64>,
    pub(super) observed: Vec<bool>,
    pub(super) accepted: Vec<bool>,
}

impl SeafloorRow {
    /// Whether this row is the one just before `ping`, in the same bins (`labels`).
    pub(super) fn precedes(&self, ping: &Ping, labels: &[i64]) -> bool {
        self.session == ping.header.session_id
            && self.seq.checked_add(1) == Some(ping.header.seq)
            && self.labels == labels
    }
}

/// The streaming prior: a block's posterior with the per-bin terms of the row solve.
#[derive(Debug, Clone)]
pub struct StreamState {
    /// The block's posterior; `a2` follows the pings, `s2` is not kept (`psi2` holds it).
    pub(super) post: BlockPosterior,
    pub(super) bootstrap: bool,
    pub(super) grid: GridParams,
    pub(super) labels: Vec<i64>,
    pub(super) outlier_sigmas: f64,
    pub(super) verdicts: VerdictParams,
    pub(super) continuity: ContinuityParams,
    /// The block's texture across track, which the stream carries into its holes too.
    pub(super) texture: TextureParams,
    /// The cells of the ping followed last, for the next ping's continuity (`None` before the
    /// first ping a state follows, unless `catch_up` carried its predecessor's over, and after
    /// a bootstrap block's own ping).
    pub(super) last_row: Option<SeafloorRow>,
    /// `Ψ²ᵢ = μ²ᵢμ²ᵢᵀ + Σ²ᵢ` of each row of `A²`, packed (`packed_len(R)` per bin).
    pub(super) psi2: Vec<f64>,
    /// `Ψ³_c = μ³_c μ³_cᵀ + Σ³_c` per coordinate, packed.
    pub(super) psi3: [Vec<f64>; 3],
    /// The data part of the precision of each row of `A²`, packed per bin.
    pub(super) prec2: Vec<f64>,
    /// The linear term of each row of `A²` (`precision x mean`), `I x R`.
    pub(super) lin2: Vec<f64>,
    /// The spike and slab's terms per bin (empty without the spike and slab: the stream's
    /// fallback is made per ping from `StreamParams`).
    pub(super) slab: Vec<[Slab; 3]>,
    /// The pings followed last, oldest first (`StreamParams::replay_pings`).
    pub(super) recent: VecDeque<Ping>,
    /// The factor row the next ping starts from.
    pub(super) start: Vec<f64>,
    /// The noise variance of z per bin the detail is measured against, scaled units: the
    /// bin's, at most `DETAIL_NOISE_CAP` times the median bin's (a bin where a school or an
    /// object stayed in the block's residual has a noise that would let the detail follow it).
    pub(super) detail_noise: Vec<f64>,
    /// The detail of z per bin after the previous ping (`detail`).
    pub(super) detail: DetailModes,
}

impl StreamState {
    /// The state of the pings after `block`, cleaned with `params`; `bootstrap` marks a
    /// bootstrap block's. `None` where the block had nothing to fit (rank 0).
    pub fn from_block(block: &CleanedBlock, params: &BlockParams, bootstrap: bool) -> Option<Self> {
        let post = &block.posterior;
        let (r, n) = (post.rank, post.n_bins);
        let consistent = r > 0
            && r + EXTRA <= MAX_ROW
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
        let psi3 = [0, 1, 2].map(|c| {
            let mut m: Vec<f64> = (0..r * r)
                .map(|ab| {
                    let (a, b) = (ab / r, ab % r);
                    post.a3[c * r + a] * post.a3[c * r + b] + post.s3[c * r * r + ab]
                })
                .collect();
            pack_in_place(r, &mut m);
            m
        });
        let (psi2, prec2, lin2) = row_terms(post);
        let binning = match block.bin_width_m {
            Some(width_m) => Binning::Across { width_m },
            None => Binning::Beam,
        };
        let mut start = post.a1_last.clone();
        start.resize(r + EXTRA, 0.0);
        let detail_noise = {
            let raw: Vec<f64> = post.tau_bin[2].iter().map(|t| 1.0 / t).collect();
            let cap = DETAIL_NOISE_CAP * median_in_place(&mut raw.clone());
            raw.into_iter().map(|v| v.min(cap)).collect::<Vec<f64>>()
        };
        let slab = if post.spike {
            slab_terms(post, post.pi, post.gamma_s)
        } else {
            Vec::new()
        };
        let defaults = StreamParams::default();
        let mut state = Self {
            post: BlockPosterior {
                s2: Vec::new(),
                ..post.clone()
            },
            bootstrap,
            grid: GridParams {
                binning,
                pick: params.grid.pick,
            },
            labels: block.bin_labels.clone(),
            outlier_sigmas: params.clean.outlier_sigmas,
            verdicts: params.verdicts,
            continuity: params.continuity,
            texture: params.clean.texture,
            last_row: None,
            psi2,
            psi3,
            prec2,
            lin2,
            slab,
            recent: VecDeque::new(),
            start,
            detail: DetailModes::start(&detail_noise, DETAIL_START_VARS),
            detail_noise,
        };
        state.refit_to_surface(block, &defaults);
        Some(state)
    }

    /// The across-track factor refitted to the block's final surface: each of its rows, in
    /// order, is taken as a ping without outliers whose factor row is solved and whose cells
    /// update `A²` as a streamed ping's do, from the iteration's `A²` weighed as one ping.
    /// The block's steps after the iteration (local detail, features, hole fill) then reach the
    /// stream: where the iteration's low rank followed an object that those steps took out,
    /// the stream does not extrapolate the object. Each row's residual to the low rank updates
    /// the detail as a streamed ping's does, so the next ping starts from the block's detail.
    fn refit_to_surface(&mut self, block: &CleanedBlock, params: &StreamParams) {
        let (r, n) = (self.post.rank, self.post.n_bins);
        let d = r + EXTRA;
        let rows = block.n_pings;
        if rows == 0 || block.cells.len() != rows * n {
            return;
        }
        let weight = 1.0 / rows as f64;
        self.prec2.iter_mut().for_each(|v| *v *= weight);
        self.lin2.iter_mut().for_each(|v| *v *= weight);
        let mut mu = vec![0.0; d];
        let mut sigma = vec![0.0; d * d];
        let mut work = vec![0.0; d * d];
        for row in 0..rows {
            let cells = &block.cells[row * n..(row + 1) * n];
            let post = &self.post;
            let target = |c: usize, v: f64| (v - post.origin[c] - post.centre[c]) / post.scale[c];
            let mut sums = PrecisionSums::new(r);
            let mut bins = Vec::with_capacity(n);
            for (j, cell) in cells.iter().enumerate() {
                if cell.class == CellClass::Empty {
                    continue;
                }
                let tau = [0, 1, 2].map(|c| post.tau_bin[c][j]);
                sums.add(self, j, tau);
                bins.push((j, [target(0, cell.x), target(1, cell.y), target(2, cell.z)]));
            }
            if bins.is_empty() {
                continue;
            }
            let mut chol = sums.matrix(self);
            cholesky_in_place(d, &mut chol);
            let tau = |j: usize, c: usize| self.post.tau_bin[c][j];
            rhs(
                self,
                bins.iter()
                    .map(|&(j, t)| (j, [0, 1, 2].map(|c| tau(j, c) * t[c]))),
                &mut mu,
            );
            cholesky_solve_in_place(d, &chol, &mut mu);
            cholesky_inverse_in_place(d, &chol, &mut work, &mut sigma);
            // The surface's part beyond the low rank (the block's local detail) goes to the
            // stream's detail, as a streamed ping's residual does, so that the first ping from
            // this state starts from the block's detail, not from none.
            let pred = Predictor::new(self, &mu);
            // The block's surface is its seafloor (its kept soundings, and its fill where it
            // has none): ungated, as a streamed ping's kept soundings teach the walks
            // (`Row::seafloor_detail`).
            let residuals: Vec<(usize, f64, f64)> = bins
                .iter()
                .map(|&(j, t)| (j, t[2] - pred.at(self, j)[2], f64::INFINITY))
                .collect();
            let detail = self.detail.predict(&self.detail_noise, params);
            self.detail = detail.update(&residuals, params).modes;
            for (j, t) in bins.iter_mut() {
                let ex: f64 = extra(*j, n).iter().zip(&mu[r..]).map(|(e, m)| e * m).sum();
                t[2] -= ex;
            }
            let ev = RowEvidence {
                ping: None,
                forgetting: params.forgetting,
                replay_pings: 0,
                psi1: second_moment(r, d, &mu, &sigma),
                bins,
                detail: DetailModes::default(),
                seafloor: None,
            };
            self.learn(&ev, &mu);
            self.start.clone_from(&mu);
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

    /// Starts the next ping from `cleaned` (the previous ping's result): its factor row, which
    /// is closer to the next ping than the block's last row, the across-track factor learnt
    /// from it (`learn`) and its detail.
    pub fn follow(&mut self, cleaned: &CleanPing) {
        if cleaned.factor.len() == self.start.len() {
            self.start.clone_from(&cleaned.factor);
            self.learn(&cleaned.evidence, &cleaned.factor);
        }
        if cleaned.evidence.detail.len() == self.detail.len() {
            self.detail.clone_from(&cleaned.evidence.detail);
        }
        let ev = &cleaned.evidence;
        self.last_row.clone_from(&ev.seafloor);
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
    /// The state keeps `previous`'s pings after for the next catch-up.
    pub fn catch_up(
        &mut self,
        previous: &StreamState,
        block_last_seq: u64,
        params: &StreamParams,
    ) -> usize {
        let pending = previous.pending_after(block_last_seq);
        for ping in &pending {
            let out = clean_ping(self, ping, params);
            self.follow(&out);
        }
        // Both have followed the stream to its last ping now: the stream's pings are the
        // history of this state too (those of `previous`'s own block with them).
        if !previous.recent.is_empty() {
            self.recent.clone_from(&previous.recent);
        }
        // With nothing to catch up, the ping `previous` followed last is the one before the
        // next: its cells support the next ping's continuity here too, if in the same bins.
        if pending.is_empty() && self.last_row.is_none() {
            self.last_row = previous
                .last_row
                .as_ref()
                .filter(|r| r.labels == self.labels)
                .cloned();
        }
        pending.len()
    }

    /// The pings this state followed after `seq` (`header.seq`) in the session of the last
    /// one it followed, oldest first: what a block's state ending at `seq` has to catch up
    /// (`catch_up`).
    pub fn pending_after(&self, seq: u64) -> Vec<Ping> {
        let Some(session) = self.recent.back().map(|p| p.header.session_id) else {
            return Vec::new();
        };
        self.recent
            .iter()
            .filter(|p| p.header.session_id == session && p.header.seq > seq)
            .cloned()
            .collect()
    }

    /// The `header.seq` and session of the last ping this state followed, if any.
    pub fn last_followed(&self) -> Option<(u64, u64)> {
        self.recent
            .back()
            .map(|p| (p.header.session_id, p.header.seq))
    }

    /// The online update of the across-track factor `A²` by one ping (Hawkins and Zhang's
    /// streaming VB with a forgetting factor): the data part of each observed row's precision
    /// and its linear term are discounted by the forgetting factor and the ping's evidence
    /// added, `P²ᵢ ← ρ P²ᵢ + Σ_c τ_ci Ψ¹ ⊛ Ψ³_c`, `h²ᵢ ← ρ h²ᵢ + Σ_c τ_ci t_ci (μ¹ ⊛ μ³_c)`,
    /// then `Σ²ᵢ = (P²ᵢ + Λ)⁻¹`, `μ²ᵢ = Σ²ᵢ h²ᵢ`. A bin the ping did not see keeps its row.
    /// Compiled for the best vector instructions of the CPU (`pulp::Arch::dispatch`).
    fn learn(&mut self, ev: &RowEvidence, factor: &[f64]) {
        struct Op<'a> {
            state: &'a mut StreamState,
            ev: &'a RowEvidence,
            factor: &'a [f64],
        }
        impl pulp::WithSimd for Op<'_> {
            type Output = ();
            #[inline(always)]
            fn with_simd<S: pulp::Simd>(self, _: S) {
                self.state.learn_pass(self.ev, self.factor);
            }
        }
        pulp::Arch::new().dispatch(Op {
            state: self,
            ev,
            factor,
        });
    }

    #[inline(always)]
    fn learn_pass(&mut self, ev: &RowEvidence, factor: &[f64]) {
        let r = self.post.rank;
        if ev.psi1.len() != r * r || ev.forgetting >= 1.0 {
            return;
        }
        let rho = ev.forgetting.max(0.0);
        let p = packed_len(r);
        let mut psi1 = ev.psi1.clone();
        pack_in_place(r, &mut psi1);
        let w: [Vec<f64>; 3] =
            [0, 1, 2].map(|c| psi1.iter().zip(&self.psi3[c]).map(|(a, b)| a * b).collect());
        let mut g = [[0.0; MAX_ROW]; 3];
        for (c, gc) in g.iter_mut().enumerate() {
            for a in 0..r {
                gc[a] = factor[a] * self.post.a3[c * r + a];
            }
        }
        let mut batch = RowBatch::new(r);
        let mut cov = vec![0.0; r * r];
        let identity = vec![0.0; p];
        let ones = vec![1.0; r];
        for chunk in ev.bins.chunks(BATCH) {
            for (l, &(j, t)) in chunk.iter().enumerate() {
                let tau = [0, 1, 2].map(|c| self.post.tau_bin[c][j]);
                let pj = &mut self.prec2[j * p..(j + 1) * p];
                for (k, v) in pj.iter_mut().enumerate() {
                    *v = rho * *v + tau[0] * w[0][k] + tau[1] * w[1][k] + tau[2] * w[2][k];
                }
                let h = &mut self.lin2[j * r..(j + 1) * r];
                for (a, v) in h.iter_mut().enumerate() {
                    *v = rho * *v + (0..3).map(|c| tau[c] * t[c] * g[c][a]).sum::<f64>();
                }
                batch.load_precision(l, r, pj, None, &self.post.lambda);
                for (a, &v) in h.iter().enumerate() {
                    batch.set_rhs(l, a, v);
                }
            }
            for l in chunk.len()..BATCH {
                batch.load_precision(l, r, &identity, None, &ones);
            }
            batch.solve(r);
            for (l, &(j, _)) in chunk.iter().enumerate() {
                let mean = &mut self.post.a2[j * r..(j + 1) * r];
                for (a, m) in mean.iter_mut().enumerate() {
                    *m = batch.mean(l, a);
                }
                batch.covariance_into(l, r, &mut cov);
                let psi2 = &mut self.psi2[j * p..(j + 1) * p];
                pack_moment(r, mean, &cov, psi2);
            }
        }
    }
}

/// Per bin of `post`: `Ψ²ᵢ` packed, the data part of the row's precision `Σ²ᵢ⁻¹ − Λ` packed,
/// and its linear term `Σ²ᵢ⁻¹ μ²ᵢ` (`I x R`).
fn row_terms(post: &BlockPosterior) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (r, n) = (post.rank, post.n_bins);
    let p = packed_len(r);
    let mut psi2 = vec![0.0; n * p];
    let mut prec2 = vec![0.0; n * p];
    let mut lin2 = vec![0.0; n * r];
    let mut l = vec![0.0; r * r];
    let mut work = vec![0.0; r * r];
    let mut full = vec![0.0; r * r];
    for i in 0..n {
        let s2 = &post.s2[i * r * r..(i + 1) * r * r];
        let a2 = &post.a2[i * r..(i + 1) * r];
        pack_moment(r, a2, s2, &mut psi2[i * p..(i + 1) * p]);
        l.copy_from_slice(s2);
        cholesky_in_place(r, &mut l);
        full.resize(r * r, 0.0);
        cholesky_inverse_in_place(r, &l, &mut work, &mut full);
        let h = &mut lin2[i * r..(i + 1) * r];
        for a in 0..r {
            h[a] = (0..r).map(|b| full[a * r + b] * a2[b]).sum();
            full[a * r + a] -= post.lambda[a];
        }
        pack_in_place(r, &mut full);
        prec2[i * p..(i + 1) * p].copy_from_slice(&full[..p]);
    }
    (psi2, prec2, lin2)
}

/// `mean meanᵀ + cov` (`cov` row-major `r x r`), packed into `out`.
#[inline(always)]
fn pack_moment(r: usize, mean: &[f64], cov: &[f64], out: &mut [f64]) {
    let mut k = 0;
    for a in 0..r {
        for b in a..r {
            out[k] = mean[a] * mean[b] + cov[a * r + b];
            k += 1;
        }
    }
}

/// Packs the row-major symmetric `r x r` `m` into its first `packed_len(r)` entries (upper
/// triangle, row by row) and truncates it there.
pub(super) fn pack_in_place(r: usize, m: &mut Vec<f64>) {
    let mut k = 0;
    for a in 0..r {
        for b in a..r {
            m[k] = m[a * r + b];
            k += 1;
        }
    }
    m.truncate(k);
}

/// The `r x r` block of `μμᵀ + Σ` of a row of length `d` (`sigma` row-major `d x d`).
pub(super) fn second_moment(r: usize, d: usize, mu: &[f64], sigma: &[f64]) -> Vec<f64> {
    (0..r * r)
        .map(|ab| {
            let (a, b) = (ab / r, ab % r);
            sigma[a * d + b] + mu[a] * mu[b]
        })
        .collect()
}

/// The sums over a set of observed bins that a ping row's precision is made of, each bin `i`
/// with a weight `w_ci` per coordinate (its noise precision, or less): `Σᵢ w_ci Ψ²ᵢ` per
/// coordinate (packed), and for the extra terms `Σᵢ w_zi e_bi μ²ᵢ` and `Σᵢ w_zi eᵢeᵢᵀ`.
#[derive(Debug, Clone)]
pub(super) struct PrecisionSums {
    psi: [Vec<f64>; 3],
    cross: [[f64; MAX_ROW]; EXTRA],
    extra: [f64; 3],
}

impl PrecisionSums {
    pub(super) fn new(r: usize) -> Self {
        Self {
            psi: [0, 1, 2].map(|_| vec![0.0; packed_len(r)]),
            cross: [[0.0; MAX_ROW]; EXTRA],
            extra: [0.0; 3],
        }
    }

    /// Adds bin `j` of `state` with weights `w`.
    #[inline]
    pub(super) fn add(&mut self, state: &StreamState, j: usize, w: [f64; 3]) {
        let (r, n) = (state.post.rank, state.post.n_bins);
        let p = packed_len(r);
        let [s0, s1, s2] = &mut self.psi;
        for (((v, a), b), c) in state.psi2[j * p..(j + 1) * p]
            .iter()
            .zip(s0.iter_mut())
            .zip(s1.iter_mut())
            .zip(s2.iter_mut())
        {
            *a += w[0] * v;
            *b += w[1] * v;
            *c += w[2] * v;
        }
        let pos = extra(j, n)[1];
        let (c0, c1) = self.cross.split_at_mut(1);
        for ((m, x0), x1) in state.post.a2[j * r..(j + 1) * r]
            .iter()
            .zip(c0[0].iter_mut())
            .zip(c1[0].iter_mut())
        {
            *x0 += w[2] * m;
            *x1 += w[2] * pos * m;
        }
        self.extra[0] += w[2];
        self.extra[1] += w[2] * pos;
        self.extra[2] += w[2] * pos * pos;
    }

    /// The row's precision, `d x d` row-major: the prior plus the sums.
    pub(super) fn matrix(&self, state: &StreamState) -> Vec<f64> {
        let r = state.post.rank;
        let d = r + EXTRA;
        let mut m = vec![0.0; d * d];
        let mut k = 0;
        for a in 0..r {
            for b in a..r {
                let v: f64 = (0..3).map(|c| state.psi3[c][k] * self.psi[c][k]).sum();
                m[a * d + b] = v;
                m[b * d + a] = v;
                k += 1;
            }
            m[a * d + a] += state.post.lambda[a];
            for e in 0..EXTRA {
                let v = state.post.a3[2 * r + a] * self.cross[e][a];
                m[a * d + r + e] = v;
                m[(r + e) * d + a] = v;
            }
        }
        m[r * d + r] = self.extra[0] + EXTRA_PRECISION;
        m[r * d + r + 1] = self.extra[1];
        m[(r + 1) * d + r] = self.extra[1];
        m[(r + 1) * d + r + 1] = self.extra[2] + EXTRA_PRECISION;
        m
    }
}

/// The right-hand side of a row solve into `out` (`R + EXTRA`): `Σᵢ Σ_c ω_ci u_ci` over the
/// bins `i` and weighted targets `ω_ci` of `items`, where `u_ci = μ²ᵢ ⊛ μ³_c` (and, for z, the
/// extra terms' design).
pub(super) fn rhs(
    state: &StreamState,
    items: impl Iterator<Item = (usize, [f64; 3])>,
    out: &mut [f64],
) {
    let (r, n) = (state.post.rank, state.post.n_bins);
    let mut acc = [[0.0; MAX_ROW]; 3];
    let mut ez = [0.0; EXTRA];
    for (j, w) in items {
        let [b0, b1, b2] = &mut acc;
        for (((m, x0), x1), x2) in state.post.a2[j * r..(j + 1) * r]
            .iter()
            .zip(b0.iter_mut())
            .zip(b1.iter_mut())
            .zip(b2.iter_mut())
        {
            *x0 += w[0] * m;
            *x1 += w[1] * m;
            *x2 += w[2] * m;
        }
        let e = extra(j, n);
        ez[0] += w[2] * e[0];
        ez[1] += w[2] * e[1];
    }
    let a3 = &state.post.a3;
    for a in 0..r {
        out[a] = a3[a] * acc[0][a] + a3[r + a] * acc[1][a] + a3[2 * r + a] * acc[2][a];
    }
    out[r..r + EXTRA].copy_from_slice(&ez);
}

/// A row's prediction of each coordinate at any bin: `μ ⊛ μ³_c` per coordinate, then one dot
/// product with the bin's row of `A²` (and the extra terms for z).
pub(super) struct Predictor {
    m: [[f64; MAX_ROW]; 3],
    ex: [f64; EXTRA],
}

impl Predictor {
    pub(super) fn new(state: &StreamState, mu: &[f64]) -> Self {
        let r = state.post.rank;
        let mut m = [[0.0; MAX_ROW]; 3];
        for (c, mc) in m.iter_mut().enumerate() {
            for a in 0..r {
                mc[a] = mu[a] * state.post.a3[c * r + a];
            }
        }
        let mut ex = [0.0; EXTRA];
        ex.copy_from_slice(&mu[r..r + EXTRA]);
        Self { m, ex }
    }

    /// The three coordinates at bin `j`, scaled units.
    #[inline]
    pub(super) fn at(&self, state: &StreamState, j: usize) -> [f64; 3] {
        let (r, n) = (state.post.rank, state.post.n_bins);
        let a2 = &state.post.a2[j * r..(j + 1) * r];
        let mut x = [0.0; 3];
        for (a, &v) in a2.iter().enumerate() {
            x[0] += v * self.m[0][a];
            x[1] += v * self.m[1][a];
            x[2] += v * self.m[2][a];
        }
        let e = extra(j, n);
        x[2] += e[0] * self.ex[0] + e[1] * self.ex[1];
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::block::clean_block;
    use crate::testing::scene;

    /// The squared distances, in the state's scaled units, from the block's last surface row
    /// to the state's low rank at it, without and with the detail the state starts from.
    fn check(seed: u64) -> (f64, f64) {
        let sc = scene(seed, 32, 100, 0.2, 0.05);
        let params = BlockParams::default();
        let block = clean_block(&sc.pings, &params, &mut |_| true);
        let st = StreamState::from_block(&block, &params, false).expect("the scene has data");
        let sp = StreamParams::default();
        let (post, n) = (&st.post, st.n_bins());
        let last = &block.cells[(block.n_pings - 1) * n..block.n_pings * n];
        let low = Predictor::new(&st, &st.start);
        let detail = st.detail.predict(&st.detail_noise, &sp).mixed_mean;
        let (mut without, mut with) = (0.0, 0.0);
        for (j, cell) in last.iter().enumerate() {
            if cell.class == CellClass::Empty {
                continue;
            }
            let t = (cell.z - post.origin[2] - post.centre[2]) / post.scale[2];
            let r = t - low.at(&st, j)[2];
            without += r * r;
            with += (r - detail[j]).powi(2);
        }
        (without, with)
    }

    #[test]
    fn a_state_starts_from_the_detail_of_its_blocks_surface() {
        for seed in [3, 5, 8] {
            let (without, with) = check(seed);
            assert!(with < without, "seed {seed}: {with} against {without}");
        }
    }
}
