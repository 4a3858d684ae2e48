//! The pieces of `swathclean-bench`: one solve measured in isolation (run in a child process of
//! the benchmark binary, so that its peak memory is its own), the dense Khatri-Rao baseline it is
//! compared with, and a fixed GEMM kernel timed at the start and end of a run as a yardstick of
//! how busy the shared machine was.
//!
//! Every timing here is a measurement, never an assertion: the figures go into `bench.md` and
//! `bench.json` beside baselines measured in the same run (STYLE.md section 10).

pub mod dense;
pub mod formats;
pub mod ipc;
pub mod pipeline;
pub mod stream;

use dense::{DenseParams, factorize_dense};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use serde::{Deserialize, Serialize};
use std::time::Instant;
use swathclean_core::block::{BlockParams, clean_block};
use swathclean_core::clean::{CleanParams, OutlierPrior, Tensor};
use swathclean_core::grid::{self, GridParams};
use swathclean_core::testing::scene;

/// Which solver a child process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    /// `swathclean_core::block::clean_block`: the product.
    Fast,
    /// `clean_block` with the dense baseline's model (the Gamma prior of the outliers and one
    /// noise precision per coordinate), so that its ratio to `Dense` compares like with like.
    FastSameModel,
    /// [`dense::factorize_dense`]: the reference code's formulation.
    Dense,
}

/// One solve to measure.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SolveJob {
    /// Which solver.
    pub solver: Solver,
    /// Pings.
    pub m: usize,
    /// Bins.
    pub i: usize,
    /// Initial rank R0.
    pub rank: usize,
    /// Scene seed.
    pub seed: u64,
    /// Iteration cap (the core's default for a full run; a few for a dense timing run).
    pub max_iters: usize,
    /// Turn pruning off, so that a timing run stays at its initial rank.
    #[serde(default)]
    pub no_prune: bool,
    /// Start empirical Bayes at the first iteration, so that every iteration of a short timing
    /// run does the work of a late one.
    #[serde(default)]
    pub eb_from_start: bool,
}

/// What one solve measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SolveResult {
    /// The job.
    pub job: SolveJob,
    /// Final rank.
    pub rank: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Stop reason.
    pub stop: String,
    /// Seconds from call to return (tensorisation, scaling, initialisation, iterations, output).
    pub total_s: f64,
    /// Seconds before the first iteration (tensorisation, scaling, initialisation).
    pub setup_s: f64,
    /// Seconds of each iteration, between the asks of `keep_going`; the last one at most the
    /// mean of the others (its end is not observable).
    pub iter_s: Vec<f64>,
    /// z RMSE against the formula truth over all cells, metres.
    pub z_rmse_m: f64,
    /// Peak resident set (VmHWM) of the process before the solve (scene built), kB.
    pub hwm_before_kb: u64,
    /// Peak resident set (VmHWM) of the process after the solve, kB.
    pub hwm_after_kb: u64,
}

impl SolveResult {
    /// Cells per second of the whole solve.
    pub fn cells_per_s(&self) -> f64 {
        (self.job.m * self.job.i) as f64 / self.total_s
    }

    /// Mean seconds per iteration over iterations `range` (clamped to those run).
    pub fn mean_iter_s(&self, range: std::ops::Range<usize>) -> f64 {
        let end = range.end.min(self.iter_s.len());
        let start = range.start.min(end.saturating_sub(1));
        let s = &self.iter_s[start..end];
        s.iter().sum::<f64>() / s.len().max(1) as f64
    }

    /// Memory the solve added to the process's peak, MB.
    pub fn solve_peak_mb(&self) -> f64 {
        self.hwm_after_kb.saturating_sub(self.hwm_before_kb) as f64 / 1024.0
    }
}

/// `(VmHWM, VmRSS)` of this process in kB, from `/proc/self/status` (0 where unavailable).
pub fn vm_hwm_rss_kb() -> (u64, u64) {
    status_kb("/proc/self/status")
}

/// `(VmHWM, VmRSS)` in kB from a `/proc/<pid>/status` file (0 where unavailable).
pub fn status_kb(path: &str) -> (u64, u64) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

/// Runs one solve in this process and measures it.
pub fn run_job(job: &SolveJob) -> SolveResult {
    let sc = scene(job.seed, job.m, job.i, 0.2, 0.05);
    let params = BlockParams {
        clean: CleanParams {
            init_rank: job.rank,
            max_iters: job.max_iters,
            prune_rel_energy: if job.no_prune {
                0.0
            } else {
                CleanParams::default().prune_rel_energy
            },
            eb_start_iter: if job.eb_from_start {
                0
            } else {
                CleanParams::default().eb_start_iter
            },
            outlier_prior: if job.solver == Solver::FastSameModel {
                OutlierPrior::Gamma
            } else {
                CleanParams::default().outlier_prior
            },
            noise_per_bin: job.solver != Solver::FastSameModel,
            ..CleanParams::default()
        },
        ..BlockParams::default()
    };
    let (hwm_before_kb, _) = vm_hwm_rss_kb();
    let rmse = |z: &mut dyn Iterator<Item = f64>| {
        let n = sc.truth_z.len().max(1) as f64;
        (z.zip(&sc.truth_z)
            .map(|(a, t)| (a - t).powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    };
    match job.solver {
        Solver::Fast | Solver::FastSameModel => {
            let t0 = Instant::now();
            let mut marks: Vec<Instant> = Vec::with_capacity(job.max_iters + 1);
            // `keep_going(it)` is asked before every iteration, and with the iteration count
            // before each step after the iteration: the first ask of each `it` marks it.
            let out = clean_block(&sc.pings, &params, &mut |it| {
                if it == marks.len() {
                    marks.push(Instant::now());
                }
                true
            });
            let t_end = Instant::now();
            // The last iteration ends where the factorisation's own output assembly starts,
            // which is not observable: it is charged the time to the next mark (the ask before
            // the steps after the iteration) or to the end, up to the mean of the others (the
            // rest is output time, part of `total_s`).
            let end = if marks.len() > out.fit.iterations {
                marks.pop().unwrap_or(t_end)
            } else {
                t_end
            };
            let mut iter_s: Vec<f64> = marks
                .windows(2)
                .map(|w| (w[1] - w[0]).as_secs_f64())
                .collect();
            if let Some(&last) = marks.last() {
                let tail = (end - last).as_secs_f64();
                let mean = iter_s.iter().sum::<f64>() / iter_s.len().max(1) as f64;
                iter_s.push(if iter_s.is_empty() {
                    tail
                } else {
                    tail.min(mean)
                });
            }
            let (hwm_after_kb, _) = vm_hwm_rss_kb();
            SolveResult {
                job: job.clone(),
                rank: out.fit.rank,
                iterations: out.fit.iterations,
                stop: out.fit.stop.name().to_string(),
                total_s: (t_end - t0).as_secs_f64(),
                setup_s: marks.first().map_or(0.0, |&f| (f - t0).as_secs_f64()),
                iter_s,
                z_rmse_m: rmse(&mut out.cells.iter().map(|c| c.z)),
                hwm_before_kb,
                hwm_after_kb,
            }
        }
        Solver::Dense => {
            let t0 = Instant::now();
            let g = grid::tensorize(&sc.pings, &GridParams::default());
            let tensor = Tensor {
                m: g.n_pings,
                i: g.n_bins,
                values: &g.values,
                mask: &g.mask,
            };
            let run = factorize_dense(
                &tensor,
                &DenseParams {
                    clean: params.clean.clone(),
                    iteration_budget: job.max_iters,
                },
            );
            let total_s = t0.elapsed().as_secs_f64();
            let (hwm_after_kb, _) = vm_hwm_rss_kb();
            SolveResult {
                job: job.clone(),
                rank: run.rank,
                iterations: run.iterations,
                stop: if run.converged {
                    "converged"
                } else {
                    "iteration_cap"
                }
                .to_string(),
                total_s,
                setup_s: run.init_seconds,
                iter_s: run.iter_seconds,
                z_rmse_m: rmse(&mut run.x_z.iter().map(|z| z + g.origin[2])),
                hwm_before_kb,
                hwm_after_kb,
            }
        }
    }
}

/// GFLOP/s of a fixed sequential `n x n x n` faer GEMM (best of `reps`): the yardstick of how
/// fast the machine was at a moment of the run.
pub fn gemm_gflops(n: usize, reps: usize) -> f64 {
    let a = Mat::<f64>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
    let b = Mat::<f64>::from_fn(n, n, |i, j| ((i * 5 + j) % 13) as f64 - 6.0);
    let mut c = Mat::<f64>::zeros(n, n);
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        matmul(
            c.as_mut(),
            Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0,
            Par::Seq,
        );
        best = best.min(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(&c);
    2.0 * (n * n * n) as f64 / best / 1e9
}

/// Percentile `p` (0-100) of `v` by nearest rank (sorts a copy); 0 for an empty slice.
pub fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = ((p / 100.0) * s.len() as f64).ceil() as usize;
    s[k.clamp(1, s.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dense baseline reaches a fit of the same quality as the core on a small scene (z RMSE
    /// within a factor of two), so that timing it is an honest comparison.
    #[test]
    fn dense_baseline_fits_like_the_core() {
        let fast = run_job(&SolveJob {
            solver: Solver::Fast,
            m: 60,
            i: 40,
            rank: 16,
            seed: 3,
            max_iters: 200,
            no_prune: false,
            eb_from_start: false,
        });
        let dense = run_job(&SolveJob {
            solver: Solver::Dense,
            m: 60,
            i: 40,
            rank: 16,
            seed: 3,
            max_iters: 200,
            no_prune: false,
            eb_from_start: false,
        });
        assert!(
            dense.z_rmse_m <= 2.0 * fast.z_rmse_m && fast.z_rmse_m <= 2.0 * dense.z_rmse_m,
            "dense {} vs fast {}",
            dense.z_rmse_m,
            fast.z_rmse_m
        );
    }

    #[test]
    fn percentiles_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), 50.0);
        assert_eq!(percentile(&v, 99.0), 99.0);
        assert_eq!(percentile(&v, 100.0), 100.0);
        assert_eq!(percentile(&[], 50.0), 0.0);
    }
}
