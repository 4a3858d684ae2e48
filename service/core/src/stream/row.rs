//! The streaming solve of one ping (`clean_ping`), in stages: the ping's cells in the state's
//! bins (`Seen`), the row's precisions and the start (`Row::new`), the sweeps (`Row::iterate`),
//! then the row's posterior, the profile (holes placed by the ping's geometry,
//! `Row::horizontal_misfit`), continuity (`Row::restore_continuous`), the model's cells given
//! what the kept soundings beside them did not predict (`Row::bridge_from_neighbours`), the
//! detail the next ping starts from (`Row::seafloor_detail`) and the verdicts.
//!
//! The detail of z is marginalised out of the row solve: given the detail's prediction
//! `d⁻ᵢ` with variance `P⁻ᵢ` and the bin's noise `σ²ᵢ`, the row's z target at bin `i` is
//! `yᵢ − sᵢ − d⁻ᵢ` with the weight `τᵢ σ²ᵢ / (P⁻ᵢ + σ²ᵢ)`, which is where the alternation of
//! the row and the detail's Kalman step ends; the sweeps then only carry the spike and slab's
//! responsibilities, which settle in a few. The row's precision is the same in every sweep
//! (factorised once, and once without the start's suspects).

use super::detail::{DetailModes, DetailPosterior, DetailPrior};
use super::state::{
    EXTRA, MAX_ROW, PrecisionSums, Predictor, SeafloorRow, Slab, StreamState, extra, rhs,
    second_moment, slab_terms,
};
use super::{CleanPing, RowEvidence, StreamParams, StreamSounding};
use crate::block::CleanedCell;
use crate::clean::fill::{ar1_bridge, fill_gaps, neighbour_correlation};
use crate::clean::small::{
    cholesky_in_place, cholesky_inverse_in_place, cholesky_solve_in_place, packed_len,
};
use crate::grid::{self, Gridded};
use crate::ping::Ping;
use crate::verdict::{CellClass, Flag};
use std::borrow::Cow;

/// Cleans one ping from `state` (see the module docs of `stream`). About `I R²` work.
pub fn clean_ping(state: &StreamState, ping: &Ping, params: &StreamParams) -> CleanPing {
    let seen = Seen::new(state, ping);
    let mut row = Row::new(state, &seen, params);
    let sweeps = row.iterate(params);
    let psi1 = row.second_moment();
    let mut evidence = row.evidence(ping, params, &psi1);
    let mut cells = row.profile(&psi1);
    let kept: Vec<bool> = cells.iter().map(|c| c.class == CellClass::Kept).collect();
    evidence.seafloor = Some(row.restore_continuous(ping, &mut cells));
    row.bridge_from_neighbours(&kept, &mut cells);
    evidence.detail = row.seafloor_detail(&cells, params);
    let (soundings, unjudged) = row.verdicts(ping, &cells);
    CleanPing {
        bootstrap: state.bootstrap,
        cells,
        bin_labels: state.labels.clone(),
        soundings,
        unjudged,
        sweeps,
        detail_fast: row.detail.modes.mean_fast(),
        factor: row.mu,
        detail: row.detail.mean,
        detail_var: row.detail.var,
        evidence,
    }
}

/// A ping's cells in the state's bins.
struct Seen {
    g: Gridded,
    /// The state bin and the ping's bin of each observed cell, in state bin order.
    obs: Vec<(usize, usize)>,
    /// Their values, scaled units.
    y: Vec<[f64; 3]>,
    /// The vehicle's motion since the block's last ping, taken out of x and y.
    shift: [f64; 3],
    /// Per state bin, its index in `obs`.
    of_bin: Vec<Option<usize>>,
}

impl Seen {
    fn new(state: &StreamState, ping: &Ping) -> Self {
        let post = &state.post;
        let g = grid::tensorize(std::slice::from_ref(ping), &state.grid);
        let nb = g.n_bins;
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
        let y = obs
            .iter()
            .map(|&(_, b)| [scaled(0, b), scaled(1, b), scaled(2, b)])
            .collect();
        let mut of_bin = vec![None; post.n_bins];
        for (q, &(j, _)) in obs.iter().enumerate() {
            of_bin[j] = Some(q);
        }
        Self {
            g,
            obs,
            y,
            shift,
            of_bin,
        }
    }
}

/// The row solve of one ping and what it works on.
struct Row<'a> {
    state: &'a StreamState,
    seen: &'a Seen,
    slab: Cow<'a, [[Slab; 3]]>,
    half: usize,
    /// The detail's prediction for this ping.
    prior: DetailPrior,
    /// The z weight of each observed cell in the row solve.
    wz: Vec<f64>,
    suspect: Vec<bool>,
    /// Cholesky factors of the row's precision without the suspects and with them.
    chol0: Vec<f64>,
    chol: Vec<f64>,
    s: Vec<[f64; 3]>,
    x: Vec<[f64; 3]>,
    detail: DetailPosterior,
    mu: Vec<f64>,
    /// The residuals to the low rank that are no spike, by state bin, with the largest
    /// residual the verdicts keep there (the last sweep's).
    kept: Vec<(usize, f64, f64)>,
    /// The largest residual the verdicts keep at each observed cell's sounding, scaled units.
    offset: Vec<f64>,
}

impl<'a> Row<'a> {
    fn new(state: &'a StreamState, seen: &'a Seen, params: &StreamParams) -> Self {
        let post = &state.post;
        let (r, n) = (post.rank, post.n_bins);
        let d = r + EXTRA;
        let slab = if post.spike {
            Cow::Borrowed(&state.slab[..])
        } else {
            let t = |c: usize| post.tau_bin[c].iter().sum::<f64>() / n.max(1) as f64;
            let gamma = [0, 1, 2].map(|c| params.fallback_slab_ratio * t(c));
            Cow::Owned(slab_terms(post, [params.fallback_pi; 3], gamma))
        };
        let prior = state.detail.predict(&state.detail_noise, params);
        let wz: Vec<f64> = seen
            .obs
            .iter()
            .map(|&(j, _)| {
                let noise = state.detail_noise[j];
                post.tau_bin[2][j] * noise / (prior.mixed_var[j] + noise)
            })
            .collect();
        let half = params.suspect_window_bins.max(1) / 2;
        let suspect = suspects(state, seen, &prior.mixed_mean, half, params.suspect_sigmas);
        let weights = |q: usize, j: usize| [post.tau_bin[0][j], post.tau_bin[1][j], wz[q]];
        let mut sums = PrecisionSums::new(r);
        for (q, &(j, _)) in seen.obs.iter().enumerate() {
            if !suspect[q] {
                sums.add(state, j, weights(q, j));
            }
        }
        let mut chol0 = sums.matrix(state);
        let mut chol = chol0.clone();
        if suspect.iter().any(|&s| s) {
            for (q, &(j, _)) in seen.obs.iter().enumerate() {
                if suspect[q] {
                    sums.add(state, j, weights(q, j));
                }
            }
            chol = sums.matrix(state);
            cholesky_in_place(d, &mut chol0);
        }
        cholesky_in_place(d, &mut chol);
        if !suspect.iter().any(|&s| s) {
            chol0.clone_from(&chol);
        }
        let m = seen.obs.len();
        // The largest residual the verdicts keep at each sounding (`largest_kept_m`, the
        // fit's limit their outlier sigmas of the bin's noise; scaled units).
        let post = &state.post;
        let offset = seen
            .y
            .iter()
            .zip(&seen.obs)
            .map(|(y, &(j, _))| {
                let z = world(state, seen, 2, y[2]);
                let probable_m = state.outlier_sigmas * post.bin_sd[2][j] * post.scale[2];
                state.verdicts.largest_kept_m(z, probable_m, 0.0) / post.scale[2]
            })
            .collect();
        Self {
            state,
            seen,
            offset,
            slab,
            half,
            prior,
            wz,
            suspect,
            chol0,
            chol,
            s: vec![[0.0; 3]; m],
            x: vec![[0.0; 3]; m],
            detail: DetailPosterior::default(),
            mu: vec![0.0; d],
            kept: Vec::new(),
        }
    }

    /// The first solve (without the suspects), then sweeps of the row, the detail and the
    /// responsibilities until the row's z changes by less than `params.tol_sigmas` noise
    /// standard deviations (RMS) or `params.sweeps` have run; returns the sweeps run.
    fn iterate(&mut self, params: &StreamParams) -> usize {
        self.solve(true);
        self.reconstruct();
        self.smooth(params);
        self.outliers();
        let mut sweeps = 0;
        while sweeps < params.sweeps {
            self.solve(false);
            let change = self.reconstruct();
            self.smooth(params);
            self.outliers();
            sweeps += 1;
            if change < params.tol_sigmas {
                break;
            }
        }
        sweeps
    }

    /// The row's mean given the responsibilities and the detail's prediction (the first:
    /// without the suspects).
    fn solve(&mut self, first: bool) {
        let (st, seen) = (self.state, self.seen);
        let post = &st.post;
        let (s, wz, suspect) = (&self.s, &self.wz, &self.suspect);
        let prior = &self.prior.mixed_mean;
        let items = seen
            .obs
            .iter()
            .enumerate()
            .filter(|&(q, _)| !(first && suspect[q]))
            .map(|(q, &(j, _))| {
                let (y, s) = (seen.y[q], s[q]);
                let w = [
                    post.tau_bin[0][j] * (y[0] - s[0]),
                    post.tau_bin[1][j] * (y[1] - s[1]),
                    wz[q] * (y[2] - s[2] - prior[j]),
                ];
                (j, w)
            });
        rhs(st, items, &mut self.mu);
        let l = if first { &self.chol0 } else { &self.chol };
        cholesky_solve_in_place(post.rank + EXTRA, l, &mut self.mu);
    }

    /// The low rank's values at the observed cells from the row's mean; returns the RMS
    /// change of z in noise standard deviations.
    fn reconstruct(&mut self) -> f64 {
        let st = self.state;
        let pred = Predictor::new(st, &self.mu);
        let mut change = 0.0;
        for (q, &(j, _)) in self.seen.obs.iter().enumerate() {
            let v = pred.at(st, j);
            change += (v[2] - self.x[q][2]).powi(2) * st.post.tau_bin[2][j];
            self.x[q] = v;
        }
        (change / self.seen.obs.len().max(1) as f64).sqrt()
    }

    /// The detail's update (`detail`) from the residuals that are no spike against their
    /// neighbours', so that the low rank's misfit goes to the detail, not to the sparse term.
    fn smooth(&mut self, params: &StreamParams) {
        let (st, seen) = (self.state, self.seen);
        let res: Vec<f64> = (0..seen.obs.len())
            .map(|q| seen.y[q][2] - self.x[q][2])
            .collect();
        let spike = if st.post.robust {
            let sd: Vec<f64> = seen
                .obs
                .iter()
                .map(|&(j, _)| st.post.bin_sd[2][j])
                .collect();
            spikes(&res, &sd, self.half, params.suspect_sigmas)
        } else {
            vec![false; res.len()]
        };
        let offset = &self.offset;
        self.kept.clear();
        self.kept.extend(
            seen.obs
                .iter()
                .zip(&res)
                .zip(&spike)
                .enumerate()
                .filter(|&(_, (_, &sp))| !sp)
                .map(|(q, ((&(j, _), &r), _))| (j, r, offset[q])),
        );
        self.detail = self.prior.update(&self.kept, params);
    }

    /// The detail's walks after every cell whose sounding this ping's verdicts keep as
    /// seafloor (`Kept` in `cells`, continuity's restores with them), ungated and spikes or not,
    /// for the next ping to start from. The sweeps' detail leaves out what stands off its
    /// neighbours or the walks' prediction; where the verdicts keep it all the same (a scarp
    /// the low rank puts a few centimetres off, within the order's least offset), a walk that
    /// never learns it stays off the seafloor ping after ping, and a hole there is filled
    /// that far off.
    fn seafloor_detail(&self, cells: &[CleanedCell], params: &StreamParams) -> DetailModes {
        let seen = self.seen;
        let kept: Vec<(usize, f64, f64)> = seen
            .obs
            .iter()
            .enumerate()
            .filter(|&(_, &(j, _))| cells[j].class == CellClass::Kept)
            .map(|(q, &(j, _))| (j, seen.y[q][2] - self.x[q][2], f64::INFINITY))
            .collect();
        self.prior.update(&kept, params).modes
    }

    /// The spike and slab's responsibilities given the low rank and the detail.
    fn outliers(&mut self) {
        let (st, seen) = (self.state, self.seen);
        if !st.post.robust {
            return;
        }
        for (q, &(j, _)) in seen.obs.iter().enumerate() {
            for c in 0..3 {
                let sl = self.slab[j][c];
                let dz = if c == 2 { self.detail.mean[j] } else { 0.0 };
                let m = sl.share * (seen.y[q][c] - self.x[q][c] - dz);
                let lo = sl.log_odds + 0.5 * m * m / sl.var;
                let rho = 1.0 / (1.0 + (-lo).exp());
                self.s[q][c] = if rho.is_finite() { rho * m } else { 0.0 };
            }
        }
    }

    /// `Ψ¹ = μμᵀ + Σ` of the row, `d x d`.
    fn second_moment(&self) -> Vec<f64> {
        let d = self.mu.len();
        let mut sigma = vec![0.0; d * d];
        cholesky_inverse_in_place(d, &self.chol, &mut vec![0.0; d * d], &mut sigma);
        second_moment(d, d, &self.mu, &sigma)
    }

    /// What `StreamState::follow` learns the across-track factor from.
    fn evidence(&self, ping: &Ping, params: &StreamParams, psi1: &[f64]) -> RowEvidence {
        let (st, seen) = (self.state, self.seen);
        let (r, n) = (st.post.rank, st.post.n_bins);
        let d = r + EXTRA;
        let mu = &self.mu;
        RowEvidence {
            ping: (params.replay_pings > 0).then(|| ping.clone()),
            forgetting: params.forgetting,
            replay_pings: params.replay_pings,
            psi1: (0..r * r).map(|ab| psi1[(ab / r) * d + ab % r]).collect(),
            // Set by `clean_ping` after the verdicts (`Row::seafloor_detail`).
            detail: DetailModes::default(),
            bins: seen
                .obs
                .iter()
                .enumerate()
                .map(|(q, &(j, _))| {
                    let ex: f64 = extra(j, n).iter().zip(&mu[r..]).map(|(e, m)| e * m).sum();
                    let (y, s) = (seen.y[q], self.s[q]);
                    (j, [y[0] - s[0], y[1] - s[1], y[2] - s[2] - ex])
                })
                .collect(),
            seafloor: None,
        }
    }

    /// Coordinate `c` of `v` (scaled units) in world metres.
    fn world(&self, c: usize, v: f64) -> f64 {
        world(self.state, self.seen, c, v)
    }

    /// Whether observed cell `q` (state bin `j`) is an outlier in coordinate `c`.
    fn outlier(&self, q: usize, c: usize, j: usize) -> bool {
        let st = self.state;
        st.post.robust && self.s[q][c].abs() > st.outlier_sigmas * st.post.bin_sd[c][j]
    }

    /// Whether observed cell `q` (state bin `j`, the surface's variance there `var_z`, metres²)
    /// is rejected in z (`VerdictParams::rejects`).
    fn z_outlier(&self, q: usize, j: usize, var_z: f64) -> bool {
        let yz = self.world(2, self.seen.y[q][2]);
        let xz = self.world(2, self.x[q][2] + self.detail.mean[j]);
        let st = self.state;
        st.post.robust
            && st
                .verdicts
                .rejects(yz, yz - xz, self.outlier(q, 2, j), var_z)
    }

    /// The profile: one cell per state bin, the low rank plus the detail, its predictive
    /// `sigma_z` (from `psi1`, the row's second moment), holes filled.
    fn profile(&self, psi1: &[f64]) -> Vec<CleanedCell> {
        let (st, seen) = (self.state, self.seen);
        let post = &st.post;
        let n = post.n_bins;
        let pred = Predictor::new(st, &self.mu);
        let second = SecondMoment::new(st, psi1);
        let low_rank: Vec<[f64; 3]> = (0..n).map(|j| pred.at(st, j)).collect();
        let misfit = [0, 1].map(|c| self.horizontal_misfit(c, &low_rank));
        let mut cells = Vec::with_capacity(n);
        for (j, &xj) in low_rank.iter().enumerate() {
            let ex2 = second.at(st, j);
            let var_z = ((ex2 - xj[2] * xj[2]).max(0.0) + self.detail.var[j])
                * post.scale[2]
                * post.scale[2];
            let sigma_z = (var_z + post.noise_var_z_bin[j]).max(0.0).sqrt();
            let (class, count) = match seen.of_bin[j] {
                None => (CellClass::Completed, 0),
                Some(q) => {
                    let replaced = self.outlier(q, 0, j)
                        || self.outlier(q, 1, j)
                        || self.z_outlier(q, j, var_z);
                    let class = if replaced {
                        CellClass::Replaced
                    } else {
                        CellClass::Kept
                    };
                    (class, seen.g.counts[seen.obs[q].1])
                }
            };
            let horizontal = |c: usize| match seen.of_bin[j] {
                Some(q) if !self.outlier(q, c, j) => self.world(c, seen.y[q][c]),
                _ => self.world(c, xj[c] + misfit[c][j]),
            };
            cells.push(CleanedCell {
                x: horizontal(0),
                y: horizontal(1),
                z: self.world(2, xj[2] + self.detail.mean[j]),
                sigma_z,
                class,
                n_soundings: count,
            });
        }
        cells
    }

    /// Adds to the z of each cell that takes the model's (a hole, an outlier's) what the kept
    /// soundings beside it across track say of it (`kept`: the cells `profile` kept, before
    /// continuity, which judges the cells as `profile` left them; a sounding it restores stood
    /// beyond the outlier cut, and a few such would carry their whole offset into the cells
    /// beside them). Run after continuity, whose restored cells keep their sounding's z. A kept
    /// sounding's innovation, its z less the low rank and the detail's prediction, is what this
    /// ping has that the state did not predict; where those of neighbouring bins are alike
    /// (their correlation over the ping, `fill::neighbour_correlation`), a cell between them
    /// has it too: its expectation under an AR(1) across track given the nearest kept bins on
    /// either side (`fill::ar1_bridge`), as the block carries its soundings' texture into its
    /// holes (`fill::carry_texture`, with the block's `TextureParams`, and not without the
    /// sparse term). The other soundings of an outlier's cell are then judged against it, as
    /// the block's are. The cell's sigma is left as it was, which overstates it where the
    /// AR(1) holds.
    fn bridge_from_neighbours(&self, kept: &[bool], cells: &mut [CleanedCell]) {
        let (st, seen) = (self.state, self.seen);
        if !st.texture.enabled || !st.post.robust {
            return;
        }
        let innovation: Vec<Option<f64>> = kept
            .iter()
            .enumerate()
            .map(|(j, &kept)| match seen.of_bin[j] {
                Some(q) if kept => Some(seen.y[q][2] - self.x[q][2] - self.prior.mixed_mean[j]),
                _ => None,
            })
            .collect();
        let rho = neighbour_correlation(&innovation, innovation.len().max(1), &st.texture);
        if rho <= 0.0 {
            return;
        }
        let scale = st.post.scale[2];
        for (cell, e) in cells.iter_mut().zip(ar1_bridge(&innovation, rho)) {
            if matches!(cell.class, CellClass::Completed | CellClass::Replaced) {
                cell.z += scale * e;
            }
        }
    }

    /// The low rank's misfit in horizontal coordinate `c` (scaled units) at every state bin,
    /// for the cells that take the model's position (holes, horizontal outliers): at a bin
    /// whose sounding keeps its own, the sounding less the low rank (`low_rank`, per bin), and
    /// between such bins interpolated across track (`fill_gaps`). The low rank's row is one
    /// ping's fit to all three coordinates; its x and y at a hole miss the ping's geometry
    /// there (by 0.2-0.35 m RMS on the simulator's reference scene and a fan of beams 20 m
    /// deep), as its neighbours' soundings show, and a cell placed that far off puts its z
    /// beside the seafloor under it.
    fn horizontal_misfit(&self, c: usize, low_rank: &[[f64; 3]]) -> Vec<f64> {
        let seen = self.seen;
        let known: Vec<Option<f64>> = low_rank
            .iter()
            .enumerate()
            .map(|(j, x)| match seen.of_bin[j] {
                Some(q) if !self.outlier(q, c, j) => Some(seen.y[q][c] - x[c]),
                _ => None,
            })
            .collect();
        fill_gaps(&known)
    }

    /// The block's continuity (`continuity::restore`) on this ping's z outliers, supported by
    /// its accepted cells and those of the ping before (`StreamState::last_row`, when it is the
    /// one just before in the same session and bins): a restored cell is kept with its
    /// sounding's z, as the block keeps it. The block also has the ping after, and the stream
    /// only the one before. Returns the row the next ping reads.
    fn restore_continuous(&self, ping: &Ping, cells: &mut [CleanedCell]) -> SeafloorRow {
        let (st, seen) = (self.state, self.seen);
        let n = st.post.n_bins;
        let sounding = |j: usize| seen.of_bin[j].map(|q| self.world(2, seen.y[q][2]));
        let observed: Vec<bool> = (0..n).map(|j| seen.of_bin[j].is_some()).collect();
        let residual_m: Vec<f64> = (0..n)
            .map(|j| sounding(j).map_or(0.0, |z| z - cells[j].z))
            .collect();
        let mut accepted: Vec<bool> = (0..n)
            .map(|j| observed[j] && cells[j].class == CellClass::Kept)
            .collect();
        let candidate: Vec<bool> = (0..n)
            .map(|j| match seen.of_bin[j] {
                Some(q) => {
                    cells[j].class == CellClass::Replaced
                        && !self.outlier(q, 0, j)
                        && !self.outlier(q, 1, j)
                }
                None => false,
            })
            .collect();
        if candidate.iter().any(|&c| c) {
            // The ping before is row 0, frozen (no candidate of its own); this ping is row 1.
            let before = st
                .last_row
                .as_ref()
                .filter(|r| r.precedes(ping, &st.labels));
            let rows = 1 + usize::from(before.is_some());
            let at = (rows - 1) * n;
            let (mut z, mut obs, mut acc) = (Vec::new(), Vec::new(), Vec::new());
            if let Some(b) = before {
                z.extend_from_slice(&b.residual_m);
                obs.extend_from_slice(&b.observed);
                acc.extend_from_slice(&b.accepted);
            }
            z.extend_from_slice(&residual_m);
            obs.extend_from_slice(&observed);
            acc.extend_from_slice(&accepted);
            let mut cand = vec![false; at];
            cand.extend_from_slice(&candidate);
            // Only this ping's cells are candidates, the only ones `restore` asks the step of.
            let step = |k: usize| {
                let elevation = sounding(k % n).unwrap_or(0.0);
                st.continuity.step_offsets * st.verdicts.min_offset_m(elevation)
            };
            // Across the two rows on the residuals, then along the ping in elevation
            // (`continuity::restore_along_line`), until neither restores more, as the block.
            let line: Vec<usize> = (0..n).filter(|&j| observed[j]).map(|j| at + j).collect();
            loop {
                crate::continuity::restore(
                    (rows, n),
                    &z,
                    &obs,
                    &mut cand,
                    &mut acc,
                    &step,
                    &st.continuity,
                );
                let restored = crate::continuity::restore_along_line(
                    &line,
                    &|k| sounding(k % n).unwrap_or(0.0),
                    &mut cand,
                    &mut acc,
                    &step,
                    &st.continuity,
                );
                if restored == 0 {
                    break;
                }
            }
            for j in (0..n).filter(|&j| candidate[j] && !cand[at + j]) {
                accepted[j] = true;
                cells[j].class = CellClass::Kept;
                cells[j].z = sounding(j).unwrap_or(cells[j].z);
            }
        }
        SeafloorRow {
            session: ping.header.session_id,
            seq: ping.header.seq,
            labels: st.labels.clone(),
            residual_m,
            observed,
            accepted,
        }
    }

    /// One verdict per sounding of `ping`, by the block's rules (`block::clean_block`), and
    /// the valid soundings in bins the state does not know.
    fn verdicts(&self, ping: &Ping, cells: &[CleanedCell]) -> (Vec<StreamSounding>, usize) {
        let seen = self.seen;
        let g = &seen.g;
        let mut bin_of_cell = vec![None; g.n_bins];
        for &(j, b) in &seen.obs {
            bin_of_cell[b] = Some(j);
        }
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
                        let q = seen.of_bin[j].unwrap_or_default();
                        let cell = &cells[j];
                        out.z_clean = cell.z;
                        out.sigma_z = cell.sigma_z;
                        out.flag = self.flag(q, j, cell, w[2], g.representative[b] as usize == bi);
                    }
                }
            }
            soundings.push(out);
        }
        // A wall that across-track bins stack in one cell, as the block restores it.
        if (0..ping.beams.len()).any(|bi| g.shares_cell(bi)) {
            let shared: Vec<bool> = (0..ping.beams.len()).map(|bi| g.shares_cell(bi)).collect();
            let beam: Vec<u32> = ping.beams.iter().map(|b| b.beam).collect();
            let z: Vec<f64> = soundings.iter().map(|s| s.z).collect();
            // A sounding in a bin the state does not know was never judged: it starts no chain.
            let judged =
                |bi: usize| g.cell_of[bi].is_some_and(|b| bin_of_cell[b as usize].is_some());
            let mut flags: Vec<Flag> = soundings
                .iter()
                .enumerate()
                .map(|(bi, s)| if judged(bi) { s.flag } else { Flag::Invalid })
                .collect();
            let st = self.state;
            crate::continuity::restore_along_swath(
                &beam,
                &z,
                &shared,
                &mut flags,
                &|z| st.verdicts.min_offset_m(z),
                &st.continuity,
            );
            for (bi, (s, f)) in soundings.iter_mut().zip(flags).enumerate() {
                if judged(bi) {
                    s.flag = f;
                }
            }
        }
        (soundings, unjudged)
    }

    /// The verdict of a sounding at elevation `z` in observed cell `q` (state bin `j`, cleaned
    /// `cell`); `representative` if it is the cell's own sounding, whose verdict `profile`
    /// gave the cell's class: replaced by a horizontal outlier or else by a z one.
    fn flag(&self, q: usize, j: usize, cell: &CleanedCell, z: f64, representative: bool) -> Flag {
        let st = self.state;
        let residual_m = z - cell.z;
        if representative {
            if self.outlier(q, 0, j) || self.outlier(q, 1, j) {
                Flag::Outlier
            } else if cell.class == CellClass::Replaced {
                Flag::noise_by_side(residual_m)
            } else {
                Flag::Accepted
            }
        } else {
            // The surface's variance: the cell's predictive one less the noise's.
            let var_z = cell.sigma_z * cell.sigma_z - st.post.noise_var_z_bin[j];
            let residual_sigma = if cell.sigma_z > 0.0 {
                residual_m / cell.sigma_z
            } else {
                0.0
            };
            if st.post.robust
                && st.verdicts.rejects(
                    z,
                    residual_m,
                    residual_sigma.abs() > st.outlier_sigmas,
                    var_z,
                )
            {
                Flag::noise_by_side(residual_m)
            } else {
                Flag::Accepted
            }
        }
    }
}

/// Coordinate `c` of `v` (scaled units of `state`) in world metres, for a cell of `seen`.
fn world(state: &StreamState, seen: &Seen, c: usize, v: f64) -> f64 {
    let post = &state.post;
    post.origin[c] + post.centre[c] + post.scale[c] * v - seen.shift[c]
}

/// Which observed cells stand off their neighbours' residual to the predicted ping (the start's
/// factor row) by more than `sigmas` noise standard deviations in any coordinate, or whose z
/// residual to it and the detail's prediction `detail` (by state bin) stands off the median of
/// the whole ping's by as much (none if most do: outliers are the sparse part, and a ping most
/// of whose cells stand off the prediction is one the prediction misses; none without the
/// sparse term either). The second catches
/// what is wider than the neighbours' window (a fish school), as the block's coarse pass does:
/// left in the first solve, it pulls the row, and the seafloor beside it is judged against that.
fn suspects(
    state: &StreamState,
    seen: &Seen,
    detail: &[f64],
    half: usize,
    sigmas: f64,
) -> Vec<bool> {
    let post = &state.post;
    let mut suspect = vec![false; seen.obs.len()];
    if !post.robust || seen.obs.is_empty() {
        return suspect;
    }
    let pred = Predictor::new(state, &state.start);
    let x: Vec<[f64; 3]> = seen.obs.iter().map(|&(j, _)| pred.at(state, j)).collect();
    for c in 0..3 {
        let res: Vec<f64> = seen.y.iter().zip(&x).map(|(y, x)| y[c] - x[c]).collect();
        let sd: Vec<f64> = seen.obs.iter().map(|&(j, _)| post.bin_sd[c][j]).collect();
        for (q, sp) in spikes(&res, &sd, half, sigmas).into_iter().enumerate() {
            suspect[q] |= sp;
        }
    }
    let res: Vec<f64> = (0..seen.obs.len())
        .map(|q| seen.y[q][2] - x[q][2] - detail[seen.obs[q].0])
        .collect();
    let centre = upper_median(&mut res.clone());
    for (q, &(j, _)) in seen.obs.iter().enumerate() {
        suspect[q] |= (res[q] - centre).abs() > sigmas * post.bin_sd[2][j];
    }
    if 2 * suspect.iter().filter(|&&s| s).count() > suspect.len() {
        suspect.fill(false);
    }
    suspect
}

/// `E[x_z²]` at any bin from the row's second moment `Ψ¹`: `Σ_ab Ψ¹_ab Ψ²_ab Ψ³_z,ab` over the
/// ping factor, the cross terms with the extra terms (through the means of `A²` and `A³`) and
/// the extra terms'.
struct SecondMoment {
    /// `Ψ¹ ⊙ Ψ³_z`, packed, off-diagonal entries doubled.
    g: Vec<f64>,
    /// `2 Ψ¹_{a, R+e} μ³_z,a` per extra term `e`.
    h: [[f64; MAX_ROW]; EXTRA],
    /// `Ψ¹` of the extra terms.
    e: [[f64; EXTRA]; EXTRA],
}

impl SecondMoment {
    fn new(state: &StreamState, psi1: &[f64]) -> Self {
        let r = state.post.rank;
        let d = r + EXTRA;
        let psi3z = &state.psi3[2];
        let mut g = Vec::with_capacity(packed_len(r));
        for a in 0..r {
            for b in a..r {
                let twice = if a == b { 1.0 } else { 2.0 };
                g.push(twice * psi1[a * d + b] * psi3z[g.len()]);
            }
        }
        let mut h = [[0.0; MAX_ROW]; EXTRA];
        let mut e = [[0.0; EXTRA]; EXTRA];
        for (k, hk) in h.iter_mut().enumerate() {
            for a in 0..r {
                hk[a] = 2.0 * psi1[a * d + r + k] * state.post.a3[2 * r + a];
            }
            for (f, ef) in e[k].iter_mut().enumerate() {
                *ef = psi1[(r + k) * d + r + f];
            }
        }
        Self { g, h, e }
    }

    fn at(&self, state: &StreamState, j: usize) -> f64 {
        let (r, n) = (state.post.rank, state.post.n_bins);
        let p = packed_len(r);
        let psi2 = &state.psi2[j * p..(j + 1) * p];
        let mut v: f64 = self.g.iter().zip(psi2).map(|(a, b)| a * b).sum();
        let a2 = &state.post.a2[j * r..(j + 1) * r];
        let ex = extra(j, n);
        for k in 0..EXTRA {
            let cross: f64 = self.h[k].iter().zip(a2).map(|(a, b)| a * b).sum();
            v += ex[k] * cross;
            for f in 0..EXTRA {
                v += self.e[k][f] * ex[k] * ex[f];
            }
        }
        v
    }
}

/// Which of `res` (in bin order) stand off the median of their neighbours within `half` bins
/// by more than `sigmas` times their `sd`.
fn spikes(res: &[f64], sd: &[f64], half: usize, sigmas: f64) -> Vec<bool> {
    let mut out = vec![false; res.len()];
    let mut heap = Vec::new();
    let mut stack = [0.0; 2 * SMALL_WINDOW];
    for q in 0..res.len() {
        let lo = q.saturating_sub(half);
        let hi = (q + half + 1).min(res.len());
        let len = hi - lo - 1;
        if len == 0 {
            continue;
        }
        let window: &mut [f64] = if len <= stack.len() {
            let w = &mut stack[..len];
            w[..q - lo].copy_from_slice(&res[lo..q]);
            w[q - lo..].copy_from_slice(&res[q + 1..hi]);
            w
        } else {
            heap.clear();
            heap.extend_from_slice(&res[lo..q]);
            heap.extend_from_slice(&res[q + 1..hi]);
            &mut heap
        };
        let med = upper_median(window);
        out[q] = (res[q] - med).abs() > sigmas * sd[q];
    }
    out
}

/// Half the longest window `spikes` sorts in place on the stack.
const SMALL_WINDOW: usize = 8;

/// Element `len / 2` of `v` in order (the upper median), reordering `v`.
fn upper_median(v: &mut [f64]) -> f64 {
    let k = v.len() / 2;
    match *v {
        [a] => return a,
        [a, b] => return a.max(b),
        [a, b, c] => return a.min(b).max(a.max(b).min(c)),
        // The second largest: the larger of the smaller maximum and the larger minimum.
        [a, b, c, d] => return a.max(b).min(c.max(d)).max(a.min(b).max(c.min(d))),
        _ => {}
    }
    if v.len() > 2 * SMALL_WINDOW {
        return *v.select_nth_unstable_by(k, f64::total_cmp).1;
    }
    for i in 1..v.len() {
        let mut j = i;
        while j > 0 && v[j - 1].total_cmp(&v[j]).is_gt() {
            v.swap(j - 1, j);
            j -= 1;
        }
    }
    v[k]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::block::{BlockParams, clean_block};
    use crate::testing::scene;

    /// The stream's ping after a block of 32 pings of a scene of `n_bins` bins, with the beams
    /// in `school` raised by `height_m`: the largest z error of its surface outside the school
    /// against the scene's truth, metres, and how many of the school's soundings it accepted.
    fn check(
        seed: u64,
        n_bins: usize,
        school: std::ops::Range<u32>,
        height_m: f32,
    ) -> (f64, usize) {
        let sc = scene(seed, 33, n_bins, 0.1, 0.05);
        let params = BlockParams::default();
        let block = clean_block(&sc.pings[..32], &params, &mut |_| true);
        let state = StreamState::from_block(&block, &params, false).expect("the scene has data");
        let mut ping = sc.pings[32].clone();
        for b in ping.beams.iter_mut().filter(|b| school.contains(&b.beam)) {
            b.dz_m += height_m;
        }
        let out = clean_ping(&state, &ping, &StreamParams::default());
        let mut worst: f64 = 0.0;
        for (j, cell) in out.cells.iter().enumerate() {
            let beam = out.bin_labels[j] as u32;
            if !school.contains(&beam) {
                worst = worst.max((cell.z - sc.truth_z[32 * n_bins + beam as usize]).abs());
            }
        }
        let accepted = ping
            .beams
            .iter()
            .zip(&out.soundings)
            .filter(|(b, s)| school.contains(&b.beam) && s.flag == Flag::Accepted)
            .count();
        (worst, accepted)
    }

    #[test]
    fn a_school_wider_than_the_neighbours_window_leaves_the_seafloor_beside_it() {
        // A fifth of the swath 20 m up (400 noise standard deviations) on a scene with gross
        // outliers (so that the block's slab is wide): the seafloor beside it stays within a few
        // noise standard deviations of the truth, the school rejected.
        for seed in [3, 5, 8] {
            let (worst, accepted) = check(seed, 100, 40..60, 20.0);
            assert!(worst < 0.25, "seed {seed}: {worst} m off");
            assert_eq!(accepted, 0, "seed {seed}");
        }
    }

    /// `n` pings of 100 equiangular beams (±60°) over the reference seafloor 20 m deep: beam
    /// `b` lands at x = d tan θ_b from nadir, d its depth there, with 2 cm of range noise along
    /// the beam (seeded), and a fifth of the beams missing; the true position of every beam.
    fn fan_pings(n: u64, seed: u64) -> (Vec<Ping>, Vec<[f64; 2]>) {
        use rand::{RngExt, SeedableRng, rngs::StdRng};
        let mut rng = StdRng::seed_from_u64(seed);
        let mut truth = Vec::new();
        let pings = (0..n)
            .map(|m| {
                let y = m as f64;
                let mut beams = Vec::new();
                for b in 0..100u32 {
                    let theta = (-60.0 + 120.0 * b as f64 / 99.0).to_radians();
                    // The depth where the beam lands, found by a few fixed-point steps.
                    let mut d = 20.0;
                    for _ in 0..20 {
                        d = -crate::testing::reference_z(50.0 + d * theta.tan(), y);
                    }
                    let x = d * theta.tan();
                    truth.push([x, y]);
                    if rng.random::<f64>() < 0.2 {
                        continue;
                    }
                    let e = 0.02 * (2.0 * rng.random::<f64>() - 1.0) * 3f64.sqrt();
                    let (ex, ez) = (e * theta.sin(), -e * theta.cos());
                    let offset = [(x + ex) as f32, 0.0, (20.0 - d + ez) as f32];
                    beams.push(crate::ping::beam(b, x as f32, offset));
                }
                Ping::new(crate::ping::header(1, m, m, [0.0, y, -20.0]), beams)
            })
            .collect();
        (pings, truth)
    }

    /// The holes of a streamed ping take their position from the ping's geometry: on a fan of
    /// equiangular beams (`fan_pings`), the holes of the 8 pings after a block of 32 are placed
    /// within 0.1 m (RMS; 0.07 m) of where their beams would have landed, where the low rank's
    /// own x and y put them 0.22 m off.
    #[test]
    fn a_streamed_hole_is_placed_by_its_neighbours() {
        let (pings, truth) = fan_pings(40, 3);
        let params = BlockParams::default();
        let block = clean_block(&pings[..32], &params, &mut |_| true);
        let mut state = StreamState::from_block(&block, &params, false).expect("data");
        let (mut sum, mut n) = (0.0, 0usize);
        for (m, ping) in pings.iter().enumerate().skip(32) {
            let out = clean_ping(&state, ping, &StreamParams::default());
            for (&beam, cell) in out.bin_labels.iter().zip(&out.cells) {
                if cell.class == CellClass::Completed {
                    let [x, y] = truth[m * 100 + beam as usize];
                    sum += (cell.x - x).powi(2) + (cell.y - y).powi(2);
                    n += 1;
                }
            }
            state.follow(&out);
        }
        let rms = (sum / n as f64).sqrt();
        assert!(n >= 100 && rms < 0.1, "{n} holes, RMS {rms:.3} m");
    }

    /// A hump 5 cm high across beams 20-40 of the ping after a flat block, which the state's
    /// low rank and detail do not predict (kept: within the order's least offset, 13 cm):
    /// the hole at its top, beam 30, is filled from its neighbours' innovations at the hump,
    /// where the low rank and the detail's prediction alone put it on the flat seafloor.
    #[test]
    fn a_hole_takes_what_its_neighbours_did_not_predict() {
        let hump = |b: u32| {
            let t = (b as f64 - 20.0) / 20.0;
            if (0.0..=1.0).contains(&t) {
                0.05 * (std::f64::consts::PI * t).sin()
            } else {
                0.0
            }
        };
        let pings = crate::testing::shallow_flat_pings(17, 17, &|m, b| match (m, b) {
            (16, 30) => None,
            (16, b) => Some(hump(b)),
            _ => Some(0.0),
        });
        let params = BlockParams::default();
        let block = clean_block(&pings[..16], &params, &mut |_| true);
        let state = StreamState::from_block(&block, &params, false).expect("data");
        let out = clean_ping(&state, &pings[16], &StreamParams::default());
        assert!(out.soundings.iter().all(|s| !s.flag.is_rejected()));
        let j = out
            .bin_labels
            .iter()
            .position(|&l| l == 30)
            .expect("bin 30");
        assert_eq!(out.cells[j].class, CellClass::Completed);
        let z = out.cells[j].z;
        assert!((z - (-10.0 + 0.05)).abs() < 0.01, "filled at {z:.4} m");
    }

    #[test]
    fn the_upper_median_is_the_sorted_middle_or_the_one_above() {
        let values = [3.0, -1.0, 7.5, 0.0, 2.0, -4.0, 9.0];
        for len in 1..=values.len() {
            for start in 0..values.len() {
                let mut v: Vec<f64> = (0..len)
                    .map(|i| values[(start + i) % values.len()])
                    .collect();
                let mut sorted = v.clone();
                sorted.sort_by(f64::total_cmp);
                assert_eq!(upper_median(&mut v), sorted[len / 2], "{sorted:?}");
            }
        }
    }
}
