//! The detail of z per bin beside the low rank, along track: two random walks per bin, a slow
//! one and a fast one, mixed by how well each has predicted the residuals (an interacting
//! multiple model filter, one per bin).
//!
//! Where the state's low rank represents the seafloor, what it leaves is noise and a detail
//! that hardly moves from ping to ping: a fast walk would follow the noise (a walk whose step
//! is half the noise leaves a third of the noise variance in the surface). Where the seafloor
//! brings up along track what the state's low rank does not span (a feature its block never
//! saw), the detail has to move by up to the noise each ping, and a slow walk would lag. So
//! each bin carries both walks (`StreamParams::detail_step_sigmas`, the fast one's step, and
//! `StreamParams::detail_slow_step_sigmas`) and the probability that it is in the fast one,
//! which switches with probability `StreamParams::detail_switch` per ping. Each ping: the walks
//! start from their mix (the IMM interaction), step, and are updated by the bin's residual; the
//! fast one's probability is updated by the likelihood ratio of the two predictions, pooled
//! over the bins within `WINDOW_BINS` (a feature spans several bins, a residual of one is
//! noisy). The detail the ping gets is the mixture's mean and variance.
//!
//! A residual far outside a walk's prediction is no detail of the seafloor's (an object, a
//! school, a run of outliers wider than the spike window) and does not update that walk, as
//! the block's local verdicts leave it to the sparse term; but one that the verdicts would keep
//! off it does, however many sigmas that is (within their least offset, or within their
//! outlier sigmas of their noise): a walk gated off the seafloor they keep would not come back.
//! The gate and the spike test (a residual off its neighbours') hold inside a ping's sweeps,
//! so that the sparse term takes what it should; the walks the next ping starts from are
//! updated once more after the verdicts, ungated, by every cell whose sounding they keep.

use super::StreamParams;

/// Half the width of the window of bins whose likelihoods a bin's walk probability pools.
const WINDOW_BINS: usize = 8;

/// The largest log likelihood ratio a window may add per ping (keeps the probabilities finite).
const MAX_LOG_RATIO: f64 = 30.0;

/// One bin's two walks: the mean and variance of each (0 slow, 1 fast, scaled units) and the
/// probability of the fast one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Walks {
    mean: [f64; 2],
    var: [f64; 2],
    fast: f64,
}

impl Walks {
    /// The mixture's mean and variance.
    fn mixture(&self) -> (f64, f64) {
        let w = [1.0 - self.fast, self.fast];
        let mean = w[0] * self.mean[0] + w[1] * self.mean[1];
        let var = (0..2)
            .map(|k| w[k] * (self.var[k] + (self.mean[k] - mean).powi(2)))
            .sum();
        (mean, var)
    }
}

/// The two walks' state of every bin.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DetailModes {
    bins: Vec<Walks>,
}

/// The walks' prediction for a ping: each bin's walks after mixing and the step (with the
/// predicted probability of the fast one), and the mixture's mean and variance.
#[derive(Debug, Clone)]
pub(super) struct DetailPrior {
    bins: Vec<Walks>,
    /// Per bin and walk, the variance of a residual (the walk's and the noise) and its log.
    spread: Vec<[(f64, f64); 2]>,
    /// The mixture's mean per bin.
    pub(super) mixed_mean: Vec<f64>,
    /// The mixture's variance per bin.
    pub(super) mixed_var: Vec<f64>,
}

/// The detail after a ping: the walks' state for the next, and the mixture's mean and
/// variance per bin.
#[derive(Debug, Clone, Default)]
pub(super) struct DetailPosterior {
    pub(super) modes: DetailModes,
    pub(super) mean: Vec<f64>,
    pub(super) var: Vec<f64>,
}

impl DetailModes {
    /// A detail of 0 with variance `start_vars` noise variances in every bin (`noise`), both
    /// walks equally likely.
    pub(super) fn start(noise: &[f64], start_vars: f64) -> Self {
        let bins = noise
            .iter()
            .map(|v| Walks {
                mean: [0.0; 2],
                var: [start_vars * v; 2],
                fast: 0.5,
            })
            .collect();
        Self { bins }
    }

    /// Bins held.
    pub(super) fn len(&self) -> usize {
        self.bins.len()
    }

    /// The mean probability of the fast walk over the bins.
    pub(super) fn mean_fast(&self) -> f64 {
        self.bins.iter().map(|w| w.fast).sum::<f64>() / self.bins.len().max(1) as f64
    }

    /// The prediction for the next ping under the noise variances `noise` (scaled units).
    pub(super) fn predict(&self, noise: &[f64], params: &StreamParams) -> DetailPrior {
        let steps = [params.detail_slow_step_sigmas, params.detail_step_sigmas].map(|s| s * s);
        let p = params.detail_switch.clamp(0.0, 0.5);
        // The probability of going from walk `from` to walk `to`.
        let switch = |from: usize, to: usize| if from == to { 1.0 - p } else { p };
        let bins: Vec<Walks> = self
            .bins
            .iter()
            .zip(noise)
            .map(|(w, &noise)| {
                let prob = [1.0 - w.fast, w.fast];
                let mut next = Walks::default();
                for (to, step) in steps.iter().enumerate() {
                    // Each walk starts from the mix of the two by the probability that it came
                    // from either (the IMM interaction), then steps.
                    let from = [switch(0, to) * prob[0], switch(1, to) * prob[1]];
                    let total = (from[0] + from[1]).max(f64::MIN_POSITIVE);
                    let mean = (from[0] * w.mean[0] + from[1] * w.mean[1]) / total;
                    let var = (0..2)
                        .map(|k| from[k] * (w.var[k] + (w.mean[k] - mean).powi(2)))
                        .sum::<f64>()
                        / total;
                    next.mean[to] = mean;
                    next.var[to] = var + step * noise;
                    if to == 1 {
                        next.fast = total;
                    }
                }
                next
            })
            .collect();
        let (mixed_mean, mixed_var) = bins.iter().map(Walks::mixture).unzip();
        let spread = bins
            .iter()
            .zip(noise)
            .map(|(w, &noise)| {
                [0, 1].map(|k| {
                    let s = w.var[k] + noise;
                    (s, s.ln())
                })
            })
            .collect();
        DetailPrior {
            bins,
            spread,
            mixed_mean,
            mixed_var,
        }
    }
}

impl DetailPrior {
    /// The detail after the residuals `res` (state bin, value, and the largest residual the
    /// verdicts keep there, infinite for one they have kept; scaled units). A residual updates
    /// a walk within `StreamParams::detail_gate_sigmas` of its prediction, or within that
    /// largest kept residual of it: what the verdicts keep as seafloor is detail of the
    /// seafloor.
    pub(super) fn update(
        &self,
        res: &[(usize, f64, f64)],
        params: &StreamParams,
    ) -> DetailPosterior {
        let gate = params.detail_gate_sigmas * params.detail_gate_sigmas;
        let mut bins = self.bins.clone();
        // The log likelihood ratio, fast over slow, of each observed bin's residual.
        let mut ratio = vec![0.0; bins.len()];
        for &(j, r, offset) in res {
            let (prior, post) = (&self.bins[j], &mut bins[j]);
            let mut log_lik = [0.0; 2];
            for (k, ll) in log_lik.iter_mut().enumerate() {
                let (s, ln_s) = self.spread[j][k];
                let innovation = r - prior.mean[k];
                *ll = -0.5 * (ln_s + innovation * innovation / s);
                if innovation * innovation > gate * s && innovation.abs() > offset {
                    continue;
                }
                let gain = prior.var[k] / s;
                post.mean[k] += gain * innovation;
                post.var[k] *= 1.0 - gain;
            }
            ratio[j] = (log_lik[1] - log_lik[0]).clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO);
        }
        let mut prefix = Vec::with_capacity(ratio.len() + 1);
        prefix.push(0.0);
        for v in &ratio {
            prefix.push(prefix[prefix.len() - 1] + v);
        }
        let n = bins.len();
        for (j, w) in bins.iter_mut().enumerate() {
            let lo = j.saturating_sub(WINDOW_BINS);
            let hi = (j + WINDOW_BINS + 1).min(n);
            let pooled = (prefix[hi] - prefix[lo]).clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO);
            let odds = w.fast / (1.0 - w.fast).max(f64::MIN_POSITIVE) * pooled.exp();
            w.fast = (odds / (1.0 + odds)).clamp(1e-9, 1.0 - 1e-9);
        }
        let (mean, var) = bins.iter().map(Walks::mixture).unzip();
        DetailPosterior {
            modes: DetailModes { bins },
            mean,
            var,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// Feeds `pings` pings of `truth(ping, bin)` plus unit noise to the walks of `n` bins.
    fn run(
        modes: &mut DetailModes,
        n: usize,
        pings: std::ops::Range<usize>,
        truth: impl Fn(usize, usize) -> f64,
        rng: &mut StdRng,
    ) -> DetailPosterior {
        run_with_offset(modes, n, pings, truth, 0.0, rng)
    }

    /// `run` with the largest residual the verdicts keep, `offset` (noise sigmas), on every
    /// residual.
    fn run_with_offset(
        modes: &mut DetailModes,
        n: usize,
        pings: std::ops::Range<usize>,
        truth: impl Fn(usize, usize) -> f64,
        offset: f64,
        rng: &mut StdRng,
    ) -> DetailPosterior {
        let params = StreamParams::default();
        let noise = vec![1.0; n];
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut last = DetailPosterior::default();
        for p in pings {
            let res: Vec<(usize, f64, f64)> = (0..n)
                .map(|j| (j, truth(p, j) + unit.sample(rng), offset))
                .collect();
            last = modes.predict(&noise, &params).update(&res, &params);
            modes.clone_from(&last.modes);
        }
        last
    }

    #[test]
    fn a_still_detail_settles_in_the_slow_walk_and_a_moving_one_in_the_fast() {
        let n = 64;
        let mut rng = StdRng::seed_from_u64(29);
        let mut modes = DetailModes::start(&vec![1.0; n], 4.0);
        // A detail of 0.5 everywhere that does not move: the slow walk, and far less than the
        // noise left in the detail.
        let still = run(&mut modes, n, 0..60, |_, _| 0.5, &mut rng);
        assert!(modes.mean_fast() < 0.1, "{}", modes.mean_fast());
        let rms = (still.mean.iter().map(|m| (m - 0.5).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(rms < 0.3, "{rms}");
        // Then bins 20 to 39 rise by half the noise each ping: the fast walk there, following.
        let rising = |p: usize, j: usize| {
            if (20..40).contains(&j) {
                0.5 + 0.5 * (p - 59) as f64
            } else {
                0.5
            }
        };
        let moved = run(&mut modes, n, 60..75, rising, &mut rng);
        let fast: Vec<f64> = modes.bins.iter().map(|w| w.fast).collect();
        assert!(fast[24..36].iter().all(|&f| f > 0.9), "{fast:?}");
        assert!(fast[..8].iter().all(|&f| f < 0.2), "{fast:?}");
        let lag: f64 = (24..36).map(|j| rising(74, j) - moved.mean[j]).sum::<f64>() / 12.0;
        assert!(lag.abs() < 1.5, "the detail lags by {lag}");
    }

    /// The seafloor of bins 20-39 rises by 3 noise sigmas a ping, faster than the fast walk
    /// steps: its innovations grow past the gate of 6 sigmas and, where the verdicts keep
    /// nothing beyond it, the walks stop following and fall ever further behind; where they
    /// keep residuals of up to 1,000 sigmas the walks go on following.
    #[test]
    fn a_rise_the_verdicts_keep_is_followed_past_the_sigma_gate() {
        let n = 64;
        let rise = |p: usize, j: usize| {
            if p >= 60 && (20..40).contains(&j) {
                3.0 * (p - 59) as f64
            } else {
                0.0
            }
        };
        let lag = |offset: f64| {
            let mut rng = StdRng::seed_from_u64(29);
            let mut modes = DetailModes::start(&vec![1.0; n], 4.0);
            let after = run_with_offset(&mut modes, n, 0..90, rise, offset, &mut rng);
            (24..36).map(|j| rise(89, j) - after.mean[j]).sum::<f64>() / 12.0
        };
        let (gated, kept) = (lag(0.0), lag(1000.0));
        assert!(gated > 40.0, "gated off the rise: lags by {gated}");
        assert!(kept < 10.0, "kept by the verdicts: lags by {kept}");
    }
}
