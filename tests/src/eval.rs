//! The evaluation behind `swathclean-eval`: the paper's Table 1 (completion) and Table 2
//! (outliers and noise), rough-terrain rows (issue 8), the reference scene, and the
//! singular-value spectrum of a smooth against a rough depth grid, ours beside every baseline.
//!
//! Every table cell is several seeded scenes; each scene is simulated, tensorised once, and
//! given to every method, which is scored against the truth in the same way (`scoring`). The
//! output is a pure function of `EvalParams`: the same seeds give the same tables bit for bit,
//! whatever the number of threads (jobs are collected by index, never by finishing order).

use crate::baselines::{Estimate, Input, Method, cell_xy, grid_z};
use crate::picture::{self, Panel};
use crate::scoring::{NOISE_KINDS, Oracle, Score, neighbour_oracle, oracle, score};
use serde_json::json;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use swathclean_core::grid::{GridParams, Gridded, tensorize};
use swathclean_sim::{Faults, NoiseShape, SceneConfig, Survey, Terrain, simulate};

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalParams {
    /// Seeds per table cell (scenes 0..seeds).
    pub seeds: usize,
    /// Pings per scene (one block).
    pub pings: usize,
    /// Beams per ping.
    pub beams: usize,
    /// Worker threads (the result does not depend on it).
    pub threads: usize,
    /// Only these scenario names, if not empty (for tests).
    pub only: Vec<String>,
    /// Whether to render pictures.
    pub pictures: bool,
    /// Missing percentages of the rough-terrain completion rows.
    pub rough_missing_pct: Vec<usize>,
    /// Variants of ours left out (their rows are omitted); never `Method::Ours` itself.
    pub without: Vec<Method>,
    /// Initial rank of every variant of ours instead of its default (an experiment; `None` in
    /// the published runs).
    pub init_rank: Option<usize>,
}

impl EvalParams {
    /// `--quick`: 3 seeds of 128 x 192 scenes, rough completion at 10, 16 and 22 % missing: a
    /// few minutes on 2 cores.
    pub fn quick() -> Self {
        Self {
            seeds: 3,
            pings: 128,
            beams: 192,
            threads: 2,
            only: Vec::new(),
            pictures: true,
            rough_missing_pct: vec![10, 16, 22],
            without: Vec::new(),
            init_rank: None,
        }
    }

    /// The full run: 5 seeds of one service block (256 pings) of 256 beams, rough completion at
    /// every missing percentage of Table 1.
    pub fn full() -> Self {
        Self {
            seeds: 5,
            pings: 256,
            beams: 256,
            rough_missing_pct: TABLE1_MISSING_PCT.to_vec(),
            ..Self::quick()
        }
    }
}

/// The second false-reject rate the truth-knowing detector is scored at: issue 8's limit.
pub const ORACLE_FALSE_REJECTS: f64 = 0.01;

/// The missing percentages of Table 1.
pub const TABLE1_MISSING_PCT: [usize; 5] = [10, 13, 16, 19, 22];

impl EvalParams {
    /// Number of (scenario, seed) scenes the run simulates.
    pub fn n_scenes(&self) -> usize {
        scenarios(self).len() * self.seeds
    }
}

/// Which table a scenario belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    /// Completion at 10-22 % missing (paper Table 1).
    Completion,
    /// Outliers and noise (paper Table 2).
    Outliers,
    /// Rough terrain (issue 8): completion and all faults together.
    Rough,
    /// The reference scene of DESIGN.md section 6.
    Reference,
}

/// One column of a table: a scene recipe.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Table it belongs to.
    pub table: Table,
    /// Key in JSON and file names, e.g. `missing-10`, `static-5`.
    pub name: String,
    /// Column heading.
    pub label: String,
    /// The scene, seed 0 (the seed is replaced per run).
    pub config: SceneConfig,
}

/// The scene every scenario starts from: one straight line, no nadir gap (so that the missing
/// fraction is exactly the table's), range noise 0.05 m at nadir, no other fault.
fn base(params: &EvalParams, terrain: Terrain) -> SceneConfig {
    SceneConfig {
        pings: params.pings,
        beams: params.beams,
        nadir_gap_m: 0.0,
        terrain,
        faults: Faults {
            range_noise_m: 0.05,
            ..Faults::none()
        },
        ..SceneConfig::default()
    }
}

/// All faults together, at the levels of the single-fault columns or below.
fn all_faults() -> Faults {
    Faults {
        range_noise_m: 0.05,
        noise_shape: NoiseShape::default(),
        missing_fraction: 0.10,
        missing_blocks: 3,
        static_objects: 5,
        shadows: true,
        fish_schools: 5,
        noise_above: 0.02,
        noise_inside: 0.02,
        noise_below: 0.02,
        gross_outliers: 0.0,
    }
}

/// Every scenario, in table order.
pub fn scenarios(params: &EvalParams) -> Vec<Scenario> {
    let mut out = Vec::new();
    let mut push = |table, name: String, label: String, config| {
        out.push(Scenario {
            table,
            name,
            label,
            config,
        })
    };
    let missing = |terrain, pct: usize| {
        let mut c = base(params, terrain);
        c.faults.missing_fraction = pct as f64 / 100.0;
        c.faults.missing_blocks = 3;
        c
    };
    for pct in TABLE1_MISSING_PCT {
        push(
            Table::Completion,
            format!("missing-{pct}"),
            format!("{pct} %"),
            missing(Terrain::Smooth, pct),
        );
    }
    let with = |f: &dyn Fn(&mut Faults)| {
        let mut c = base(params, Terrain::Smooth);
        f(&mut c.faults);
        c
    };
    for n in [5, 10] {
        push(
            Table::Outliers,
            format!("static-{n}"),
            format!("static {n}"),
            with(&|f| {
                f.static_objects = n;
                f.shadows = true;
            }),
        );
    }
    for n in [5, 10] {
        push(
            Table::Outliers,
            format!("moving-{n}"),
            format!("moving {n}"),
            with(&|f| f.fish_schools = n),
        );
    }
    push(
        Table::Outliers,
        "noise-above".into(),
        "above".into(),
        with(&|f| f.noise_above = 0.05),
    );
    push(
        Table::Outliers,
        "noise-inside".into(),
        "inside".into(),
        with(&|f| f.noise_inside = 0.05),
    );
    push(
        Table::Outliers,
        "noise-under".into(),
        "under".into(),
        with(&|f| f.noise_below = 0.05),
    );
    push(
        Table::Outliers,
        "all".into(),
        "all".into(),
        with(&|f| *f = all_faults()),
    );
    for &pct in &params.rough_missing_pct {
        push(
            Table::Rough,
            format!("rough-missing-{pct}"),
            format!("missing {pct} %"),
            missing(Terrain::Rough, pct),
        );
    }
    let mut rough_all = base(params, Terrain::Rough);
    rough_all.faults = all_faults();
    push(
        Table::Rough,
        "rough-all".into(),
        "all faults".into(),
        rough_all,
    );
    push(
        Table::Reference,
        "reference".into(),
        "reference scene".into(),
        SceneConfig::reference(0),
    );
    if !params.only.is_empty() {
        out.retain(|s| params.only.contains(&s.name));
    }
    out
}

/// One scene, ready for the methods.
pub struct Scene {
    /// The scene's configuration.
    pub config: SceneConfig,
    /// The simulated survey.
    pub survey: Survey,
    /// Its grid (default `GridParams`, as `clean_block` makes it).
    pub grid: Gridded,
}

impl Scene {
    /// Simulates and tensorises `config`.
    pub fn new(config: &SceneConfig) -> Self {
        let survey = simulate(config);
        let grid = tensorize(&survey.pings, &GridParams::default());
        Self {
            config: config.clone(),
            survey,
            grid,
        }
    }

    /// The methods' input.
    pub fn input(&self) -> Input<'_> {
        Input {
            pings: &self.survey.pings,
            grid: &self.grid,
        }
    }
}

/// Mean and sample standard deviation over seeds (NaN entries skipped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub spread: f64,
}

fn stat(values: impl Iterator<Item = f64>) -> Stat {
    let v: Vec<f64> = values.filter(|v| v.is_finite()).collect();
    if v.is_empty() {
        return Stat {
            mean: f64::NAN,
            spread: f64::NAN,
        };
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let spread = if v.len() > 1 {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    Stat { mean, spread }
}

/// A method's aggregated scores in one scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MethodResult {
    /// z RMSE over all cells.
    pub rmse_all: Stat,
    /// z RMSE over the missing cells.
    pub rmse_missing: Stat,
    /// z RMSE over all cells, scored at the input's x, y.
    pub rmse_at_input_xy: Stat,
    /// Horizontal shift of the cells.
    pub xy_shift: Stat,
    /// Precision of rejected soundings.
    pub precision: Stat,
    /// Recall of rejected soundings.
    pub recall: Stat,
    /// Seafloor soundings rejected.
    pub false_reject: Stat,
    /// Recall per kind of noise sounding, in `scoring::NOISE_KINDS` order.
    pub recall_by_kind: [Stat; NOISE_KINDS.len()],
    /// Each kind's share of the noise soundings (`Score::share_by_kind`).
    pub share_by_kind: [Stat; NOISE_KINDS.len()],
    /// The noise soundings of each kind left in, over all noise soundings
    /// (`Score::missed_by_kind`).
    pub missed_by_kind: [Stat; NOISE_KINDS.len()],
}

/// One scenario's results, methods in `Method::ALL` order.
#[derive(Debug, Clone)]
pub struct ScenarioResult {
    /// The scenario.
    pub scenario: Scenario,
    /// Per method.
    pub methods: Vec<MethodResult>,
    /// The recall of the detector that knows the truth (`scoring::oracle`) at ours'
    /// false-reject rate of each seed and at `ORACLE_FALSE_REJECTS`, then that of the one
    /// that knows the truth but under the sounding judged (`scoring::neighbour_oracle`) at
    /// `ORACLE_FALSE_REJECTS`.
    pub oracle: [Stat; 3],
    /// The same detectors' recall per kind of noise sounding (`scoring::NOISE_KINDS`).
    pub oracle_by_kind: [[Stat; NOISE_KINDS.len()]; 3],
    /// The noise of each kind the same detectors leave in, over all noise soundings
    /// (`scoring::Oracle::missed_by_kind`).
    pub oracle_missed_by_kind: [[Stat; NOISE_KINDS.len()]; 3],
}

/// The picture of one scene: truth, input, ours, best baseline.
pub struct Picture {
    /// File name.
    pub file: String,
    /// PNG bytes.
    pub png: Vec<u8>,
    /// Which baseline is shown.
    pub baseline: Method,
}

/// Everything the evaluation produces.
pub struct Report {
    /// Per scenario.
    pub results: Vec<ScenarioResult>,
    /// The singular-value spectra (smooth, rough), normalised by the first.
    pub spectra: Option<Spectra>,
    /// Pictures of seed 0 per scenario.
    pub pictures: Vec<Picture>,
}

/// Singular values of noise-free depth grids.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectra {
    /// Smooth terrain, descending.
    pub smooth: Vec<f64>,
    /// Rough terrain, descending.
    pub rough: Vec<f64>,
    /// Grid shape (pings, beams).
    pub shape: (usize, usize),
}

impl Spectra {
    /// RMS of the best rank-`r` approximation's residual: sqrt(sum_{k > r} s_k^2 / (M I)).
    pub fn residual_rms(values: &[f64], r: usize, shape: (usize, usize)) -> f64 {
        let tail: f64 = values.iter().skip(r).map(|s| s * s).sum();
        (tail / (shape.0 * shape.1) as f64).sqrt()
    }
}

/// The singular values of the mean-removed true depth grid (no faults) of `terrain`.
pub fn spectrum(params: &EvalParams, terrain: Terrain) -> Vec<f64> {
    let mut cfg = base(params, terrain);
    cfg.faults = Faults::none();
    let scene = Scene::new(&cfg);
    let g = &scene.grid;
    let z = grid_z(g);
    let mean = z.iter().sum::<f64>() / z.len() as f64;
    let a = faer::Mat::<f64>::from_fn(g.n_pings, g.n_bins, |m, i| z[m * g.n_bins + i] - mean);
    a.singular_values().unwrap_or_default()
}

/// The scores of every method on scenario `s` with seed `seed`, and the estimates (for pictures).
/// Per method: its score, its estimate and its wall-clock seconds (progress output only: the
/// tables stay a pure function of the parameters).
type MethodRun = (Score, Estimate, f64);

fn run_scene(s: &Scenario, seed: u64, params: &EvalParams) -> (Scene, Vec<MethodRun>) {
    let config = SceneConfig {
        seed,
        ..s.config.clone()
    };
    let scene = Scene::new(&config);
    let out = Method::ALL
        .iter()
        .map(|m| {
            if params.without.contains(m) && *m != Method::Ours {
                return (Score::not_run(), Estimate::default(), 0.0);
            }
            let started = std::time::Instant::now();
            let e = m.run_from_rank(scene.input(), params.init_rank);
            let seconds = started.elapsed().as_secs_f64();
            (score(&scene.survey, &scene.grid, &e), e, seconds)
        })
        .collect();
    (scene, out)
}

fn picture_of(
    s: &Scenario,
    scene: &Scene,
    estimates: &[MethodRun],
    baseline: Method,
) -> Option<Picture> {
    let g = &scene.grid;
    let n = g.n_pings * g.n_bins;
    let (x, y) = cell_xy(g);
    let truth: Vec<f64> = (0..n)
        .map(|k| scene.survey.seafloor.z(x[k], y[k]))
        .collect();
    let (lo, hi) = truth
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &z| {
            (a.min(z), b.max(z))
        });
    let zin = grid_z(g);
    let input: Vec<Option<f64>> = (0..n)
        .map(|k| g.mask[k].then(|| zin[k] + g.origin[2]))
        .collect();
    let of = |m: Method| -> Option<Vec<Option<f64>>> {
        let idx = Method::ALL.iter().position(|&x| x == m)?;
        Some(estimates[idx].1.z.iter().map(|&z| Some(z)).collect())
    };
    let panels = [
        Panel::Elevation(truth.iter().map(|&z| Some(z)).collect()),
        Panel::Elevation(input),
        Panel::Elevation(of(Method::Ours)?),
        Panel::Elevation(of(baseline)?),
    ];
    let best = format!("{} (best baseline)", baseline.name());
    let labels = picture::Labels {
        titles: &["truth", "input", "ours", &best],
        legend: &[],
    };
    let (canvas, _) = picture::render(&panels, g.n_pings, g.n_bins, (lo, hi), &labels);
    let png = canvas.png().ok()?;
    Some(Picture {
        file: format!("{}.png", s.name),
        png,
        baseline,
    })
}

/// Runs the evaluation; progress goes to `progress` (stderr in the binary).
pub fn run(params: &EvalParams, progress: &(dyn Fn(&str) + Sync)) -> Report {
    let scenarios = scenarios(params);
    let jobs: Vec<(usize, u64)> = (0..scenarios.len())
        .flat_map(|s| (0..params.seeds as u64).map(move |seed| (s, seed)))
        .collect();
    type JobOut = (Vec<Score>, [Oracle; 3], Option<(Scene, Vec<MethodRun>)>);
    let slots: Vec<Mutex<Option<JobOut>>> = jobs.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..params.threads.max(1) {
            scope.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(s, seed)) = jobs.get(j) else { break };
                    let started = std::time::Instant::now();
                    let (scene, out) = run_scene(&scenarios[s], seed, params);
                    let scores: Vec<Score> = out.iter().map(|(sc, _, _)| *sc).collect();
                    let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                    let at = |m: Method| Method::ALL.iter().position(|&x| x == m).unwrap_or(0);
                    // Every variant of ours that ran, then the median filter for scale.
                    let ran = Method::ALL
                        .iter()
                        .enumerate()
                        .filter(|&(_, m)| m.is_ours() && !params.without.contains(m));
                    let mut line =
                        format!("[{d}/{}] {} seed {seed}:", jobs.len(), scenarios[s].name);
                    for (k, m) in ran {
                        line += &format!(
                            " {} {:.4} m ({:.2} s),",
                            m.name(),
                            scores[k].rmse_all_m,
                            out[k].2
                        );
                    }
                    let median = at(Method::Median);
                    line += &format!(
                        " median {:.4} m; scene {:.1} s",
                        scores[median].rmse_all_m,
                        started.elapsed().as_secs_f64()
                    );
                    progress(&line);
                    let [at_ours, at_limit] = [scores[0].false_reject_rate, ORACLE_FALSE_REJECTS]
                        .map(|rate| oracle(&scene.survey, &scene.config, rate));
                    let from_neighbours =
                        neighbour_oracle(&scene.survey, &scene.config, ORACLE_FALSE_REJECTS);
                    let oracles = [at_ours, at_limit, from_neighbours];
                    let keep = (params.pictures && seed == 0).then_some((scene, out));
                    if let Ok(mut slot) = slots[j].lock() {
                        *slot = Some((scores, oracles, keep));
                    }
                }
            });
        }
    });
    let mut outputs: Vec<JobOut> = slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .ok()
                .flatten()
                .expect("every job ran to completion")
        })
        .collect();
    let mut results = Vec::new();
    let mut pictures = Vec::new();
    for (s, scenario) in scenarios.iter().enumerate() {
        let runs: Vec<usize> = (0..jobs.len()).filter(|&j| jobs[j].0 == s).collect();
        let methods: Vec<MethodResult> = (0..Method::ALL.len())
            .map(|m| {
                let over =
                    |f: &dyn Fn(&Score) -> f64| stat(runs.iter().map(|&j| f(&outputs[j].0[m])));
                MethodResult {
                    rmse_all: over(&|s| s.rmse_all_m),
                    rmse_missing: over(&|s| s.rmse_missing_m),
                    rmse_at_input_xy: over(&|s| s.rmse_at_input_xy_m),
                    xy_shift: over(&|s| s.xy_shift_m),
                    precision: over(&|s| s.precision),
                    recall: over(&|s| s.recall),
                    false_reject: over(&|s| s.false_reject_rate),
                    recall_by_kind: std::array::from_fn(|k| over(&|s| s.recall_by_kind[k])),
                    share_by_kind: std::array::from_fn(|k| over(&|s| s.share_by_kind[k])),
                    missed_by_kind: std::array::from_fn(|k| over(&|s| s.missed_by_kind[k])),
                }
            })
            .collect();
        let oracle_recall = |k: usize| stat(runs.iter().map(|&j| outputs[j].1[k].recall));
        let oracle = [oracle_recall(0), oracle_recall(1), oracle_recall(2)];
        let oracle_by_kind = std::array::from_fn(|k| {
            std::array::from_fn(|c| stat(runs.iter().map(|&j| outputs[j].1[k].recall_by_kind[c])))
        });
        let oracle_missed_by_kind = std::array::from_fn(|k| {
            std::array::from_fn(|c| stat(runs.iter().map(|&j| outputs[j].1[k].missed_by_kind[c])))
        });
        let best = best_baseline(&methods);
        if let Some(&j) = runs.first()
            && let Some((scene, estimates)) = outputs[j].2.take()
            && let Some(p) = picture_of(scenario, &scene, &estimates, best)
        {
            pictures.push(p);
        }
        results.push(ScenarioResult {
            scenario: scenario.clone(),
            methods,
            oracle,
            oracle_by_kind,
            oracle_missed_by_kind,
        });
    }
    let spectra = params.only.is_empty().then(|| {
        progress("singular-value spectra of smooth and rough depth grids");
        Spectra {
            smooth: spectrum(params, Terrain::Smooth),
            rough: spectrum(params, Terrain::Rough),
            shape: (params.pings, params.beams),
        }
    });
    Report {
        results,
        spectra,
        pictures,
    }
}

/// Index (in `Method::ALL`) of the filter baseline (none of ours) with the lowest mean z RMSE
/// over all cells.
fn best_baseline_excluding_ours(methods: &[MethodResult]) -> usize {
    let filters = || (0..methods.len()).filter(|&m| !Method::ALL[m].is_ours());
    let mut best = filters().next().unwrap_or(0);
    for m in filters() {
        if methods[m].rmse_all.mean < methods[best].rmse_all.mean {
            best = m;
        }
    }
    best
}

/// The baseline with the lowest mean z RMSE over all cells.
pub fn best_baseline(methods: &[MethodResult]) -> Method {
    let mut best = Method::OursNonRobust;
    let mut best_v = f64::INFINITY;
    for (m, r) in Method::ALL.iter().zip(methods).skip(1) {
        if r.rmse_all.mean < best_v {
            (best, best_v) = (*m, r.rmse_all.mean);
        }
    }
    best
}

fn fmt_stat(s: Stat, digits: usize) -> String {
    if s.mean.is_finite() {
        format!("{:.digits$} ± {:.digits$}", s.mean, s.spread)
    } else {
        "–".into()
    }
}

fn table(out: &mut String, results: &[&ScenarioResult], value: &dyn Fn(&MethodResult) -> String) {
    let _ = write!(out, "| method |");
    for r in results {
        let _ = write!(out, " {} |", r.scenario.label);
    }
    let _ = write!(out, "\n|---|");
    for _ in results {
        let _ = write!(out, "---|");
    }
    out.push('\n');
    for (m, method) in Method::ALL.iter().enumerate() {
        // A variant left out (`EvalParams::without`) has no finite score anywhere.
        if results
            .iter()
            .all(|r| !r.methods[m].rmse_all.mean.is_finite())
        {
            continue;
        }
        let name = if m == 0 {
            format!("**{}**", method.name())
        } else {
            method.name().to_string()
        };
        let _ = write!(out, "| {name} |");
        for r in results {
            let _ = write!(out, " {} |", value(&r.methods[m]));
        }
        out.push('\n');
    }
    out.push('\n');
}

/// How ours compares with the best baseline (any other row) and with the best filter
/// (none of ours), per scenario.
fn verdicts(out: &mut String, results: &[&ScenarioResult]) {
    for r in results {
        let best = best_baseline(&r.methods);
        let idx = Method::ALL.iter().position(|&m| m == best).unwrap_or(1);
        let (ours, theirs) = (r.methods[0].rmse_all.mean, r.methods[idx].rmse_all.mean);
        let change = 100.0 * (ours - theirs) / theirs;
        let word = if ours < theirs {
            "ours wins"
        } else {
            "**a baseline wins**"
        };
        let filter = best_baseline_excluding_ours(&r.methods);
        let theirs_f = r.methods[filter].rmse_all.mean;
        let _ = writeln!(
            out,
            "- {}: {word}: ours {ours:.4} m vs {} {theirs:.4} m ({change:+.0} %); best filter {} {theirs_f:.4} m ({:+.0} %)",
            r.scenario.label,
            best.name(),
            Method::ALL[filter].name(),
            100.0 * (ours - theirs_f) / theirs_f,
        );
    }
    out.push('\n');
}

/// The recall of the detector that knows the truth, per scenario with noise, beside ours.
fn oracle_lines(out: &mut String, results: &[&ScenarioResult]) {
    let with_noise: Vec<_> = results
        .iter()
        .filter(|r| r.oracle[0].mean.is_finite())
        .collect();
    if with_noise.is_empty() {
        return;
    }
    let limit = 100.0 * ORACLE_FALSE_REJECTS;
    let _ = writeln!(
        out,
        "The best recall there is: a detector that knows the true seafloor under every \
         sounding and the sounding's noise sigma, rejecting beyond a cut in sigmas set to \
         reject at most as many seafloor soundings as ours did (and at most {limit:.0} % of \
         them); and what judging a sounding by its neighbours can reach: the same detector \
         knowing the true seafloor under every sounding but the one judged, which it predicts \
         by a quadratic through its 24 neighbours' (`scoring::neighbour_oracle`). Ours beside \
         them:\n"
    );
    let _ = writeln!(
        out,
        "| scene | ours | truth-knowing, at ours' false rejects | truth-knowing, at {limit:.0} % \
         | neighbours' truth, at {limit:.0} % |\n|---|---|---|---|---|"
    );
    for r in with_noise {
        let _ = writeln!(
            out,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            r.scenario.label,
            r.methods[0].recall.mean,
            r.oracle[0].mean,
            r.oracle[1].mean,
            r.oracle[2].mean
        );
    }
    out.push('\n');
}

/// Ours' recall per kind of noise sounding beside the truth-knowing detectors' at
/// `ORACLE_FALSE_REJECTS`, per scenario with noise: which outliers ours misses, and whether
/// knowing the seafloor would catch them; then each kind's share of the noise, and the noise
/// of that kind left in over all noise by ours and by both detectors, which say what a target
/// recall leaves to each kind.
fn kind_lines(out: &mut String, results: &[&ScenarioResult]) {
    let with_noise: Vec<_> = results
        .iter()
        .filter(|r| r.methods[0].recall.mean.is_finite())
        .collect();
    if with_noise.is_empty() {
        return;
    }
    let limit = 100.0 * ORACLE_FALSE_REJECTS;
    let _ = write!(
        out,
        "Recall by kind of noise sounding (– where the scene has none; mean over seeds): ours \
         at its own false rejects, and at {limit:.0} % false rejects the truth-knowing detector \
         and the one from the neighbours' truth. Both are given the ground under an object, \
         which ours must tell from the terrain's own bumps; the impulsive errors inside the band \
         are split by how far they were measured off the seafloor \
         (`scoring::INSIDE_SPLIT_M`):\n\n"
    );
    kinds_header(out, "detector", "");
    for r in &with_noise {
        for (who, by_kind) in [
            ("**ours**", &r.methods[0].recall_by_kind),
            ("truth-knowing", &r.oracle_by_kind[1]),
            ("neighbours' truth", &r.oracle_by_kind[2]),
        ] {
            let _ = write!(out, "| {} | {who} |", r.scenario.label);
            for s in by_kind {
                push_cell(out, s.mean);
            }
            out.push('\n');
        }
    }
    let _ = write!(
        out,
        "\nWhere the misses are (mean over seeds; – where the scene has none of a kind): each \
         kind's share of the noise soundings, and the noise of that kind left in over all the \
         noise, by ours at its own false rejects and by the two detectors at {limit:.0} %. A row \
         of what is left in sums to 1 minus the recall, so a recall of 0.99 leaves 0.010 to all \
         kinds together:\n\n"
    );
    kinds_header(out, "of all noise", " all kinds |");
    for r in with_noise {
        let ours = &r.methods[0];
        for (what, by_kind) in [
            ("share".to_string(), &ours.share_by_kind),
            ("**ours** left in".to_string(), &ours.missed_by_kind),
            (
                format!("truth-knowing, at {limit:.0} %, left in"),
                &r.oracle_missed_by_kind[1],
            ),
            (
                format!("neighbours' truth, at {limit:.0} %, left in"),
                &r.oracle_missed_by_kind[2],
            ),
        ] {
            let _ = write!(out, "| {} | {what} |", r.scenario.label);
            // A kind the scene has none of is –, and takes no part in the sum (a NaN among
            // the kinds present makes the sum – too).
            let mut all = 0.0;
            for (s, share) in by_kind.iter().zip(&ours.share_by_kind) {
                let present = share.mean > 0.0;
                push_cell(out, if present { s.mean } else { f64::NAN });
                if present {
                    all += s.mean;
                }
            }
            push_cell(out, all);
            out.push('\n');
        }
    }
    out.push('\n');
}

/// The header of a table with a column per kind of noise sounding (`NOISE_KINDS`): the scene,
/// `second`, the kinds, then `extra` (its own ` name |` cells) if any.
fn kinds_header(out: &mut String, second: &str, extra: &str) {
    let _ = write!(out, "| scene | {second} |");
    for kind in NOISE_KINDS {
        let _ = write!(out, " {kind} |");
    }
    out.push_str(extra);
    out.push_str("\n|---|---|");
    out.push_str(&"---|".repeat(NOISE_KINDS.len() + extra.matches('|').count()));
    out.push('\n');
}

/// One table cell: `v` to 3 decimals, – where it is not finite.
fn push_cell(out: &mut String, v: f64) {
    if v.is_finite() {
        let _ = write!(out, " {v:.3} |");
    } else {
        out.push_str(" – |");
    }
}

/// The readable report (`eval.md`).
pub fn markdown(params: &EvalParams, report: &Report) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# swathclean evaluation\n\n{} seeds per cell, scenes of {} pings x {} beams (one block), \
         mean ± sample standard deviation over seeds. z RMSE is against the true seafloor at \
         each cell's own x, y, in metres. Rejections are scored against the simulator's truth; \
         objects, fish and every noise count as to be rejected. `no-cleaning` rejects nothing; \
         median and bilateral reject soundings more than 3 robust sigmas from their surface.\n",
        params.seeds, params.pings, params.beams
    );
    if let Some(r) = params.init_rank {
        let _ = writeln!(
            out,
            "**Every variant of ours starts from initial rank {r} here, not from its default.**\n"
        );
    }
    let of = |t: Table| -> Vec<&ScenarioResult> {
        report
            .results
            .iter()
            .filter(|r| r.scenario.table == t)
            .collect()
    };
    let rmse = |m: &MethodResult| fmt_stat(m.rmse_all, 4);
    let rmse_missing = |m: &MethodResult| fmt_stat(m.rmse_missing, 4);
    let pr = |m: &MethodResult| {
        if m.precision.mean.is_finite() || m.recall.mean.is_finite() {
            let p = if m.precision.mean.is_finite() {
                format!("{:.3}", m.precision.mean)
            } else {
                "–".into()
            };
            let r = if m.recall.mean.is_finite() {
                format!("{:.3}", m.recall.mean)
            } else {
                "–".into()
            };
            format!("{p} / {r}")
        } else {
            "–".into()
        }
    };
    let t1 = of(Table::Completion);
    if !t1.is_empty() {
        out.push_str("## Table 1: completion (smooth terrain, missing points and blocks)\n\nz RMSE on all cells, m:\n\n");
        table(&mut out, &t1, &rmse);
        out.push_str("z RMSE on the missing cells only, m:\n\n");
        table(&mut out, &t1, &rmse_missing);
        verdicts(&mut out, &t1);
    }
    let t2 = of(Table::Outliers);
    if !t2.is_empty() {
        out.push_str("## Table 2: outliers and noise (smooth terrain)\n\nStatic objects (with shadows) and moving objects (fish schools) by count; noise above / inside / under at 5 % of soundings; all together: 5 objects, 5 schools, 2 % of each noise, 10 % missing.\n\nz RMSE against the true seafloor, m:\n\n");
        table(&mut out, &t2, &rmse);
        out.push_str("Rejected soundings, precision / recall:\n\n");
        table(&mut out, &t2, &pr);
        oracle_lines(&mut out, &t2);
        kind_lines(&mut out, &t2);
        out.push_str("Seafloor soundings falsely rejected (fraction):\n\n");
        table(&mut out, &t2, &|m| fmt_stat(m.false_reject, 4));
        verdicts(&mut out, &t2);
    }
    let rough = of(Table::Rough);
    if !rough.is_empty() {
        out.push_str("## Rough terrain (issue 8): power-law detail, ripples, outcrops, a scarp\n\nz RMSE on all cells, m:\n\n");
        table(&mut out, &rough, &rmse);
        out.push_str("z RMSE on the missing cells only, m:\n\n");
        table(&mut out, &rough, &rmse_missing);
        out.push_str("Rejected soundings, precision / recall:\n\n");
        table(&mut out, &rough, &pr);
        oracle_lines(&mut out, &rough);
        kind_lines(&mut out, &rough);
        out.push_str("Seafloor soundings falsely rejected (fraction):\n\n");
        table(&mut out, &rough, &|m| fmt_stat(m.false_reject, 4));
        verdicts(&mut out, &rough);
    }
    let reference = of(Table::Reference);
    if !reference.is_empty() {
        out.push_str("## Reference scene (DESIGN.md section 6: 200 x 100, 20 % missing, 5 % outliers ±U(5, 40) m)\n\n");
        table(&mut out, &reference, &|m| {
            format!(
                "{} (missing {}); P/R {}",
                fmt_stat(m.rmse_all, 4),
                fmt_stat(m.rmse_missing, 4),
                pr(m)
            )
        });
        verdicts(&mut out, &reference);
    }
    if !report.results.is_empty() {
        out.push_str(
            "## Diagnostic: where the factorisation's error comes from\n\n\
             The baselines keep the input's x, y; the factorisation outputs its own x, y per \
             cell, and the headline z RMSE scores z at that position (is the output point on the \
             seafloor?). Here, per scenario: the RMS horizontal distance of the output cells \
             from the input's x, y (holes: interpolated along the ping), and the z RMSE scored at \
             the input's x, y instead (the z channel alone), in metres. A large shift with a \
             small z-at-input error means x, y, not z, are what goes wrong.\n\n\
             | scenario | ours: xy shift | ours: z RMSE | ours: z RMSE at input x, y | \
             ours-no-S: xy shift | ours-no-S: z RMSE at input x, y | best baseline: z RMSE |\n\
             |---|---|---|---|---|---|---|\n",
        );
        let no_s = Method::ALL
            .iter()
            .position(|&m| m == Method::OursNonRobust)
            .unwrap_or(1);
        for r in &report.results {
            let best = best_baseline_excluding_ours(&r.methods);
            let (ours, theirs) = (&r.methods[0], &r.methods[no_s]);
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {} | {} ({}) |",
                r.scenario.name,
                fmt_stat(ours.xy_shift, 3),
                fmt_stat(ours.rmse_all, 4),
                fmt_stat(ours.rmse_at_input_xy, 4),
                fmt_stat(theirs.xy_shift, 3),
                fmt_stat(theirs.rmse_at_input_xy, 4),
                fmt_stat(r.methods[best].rmse_all, 4),
                Method::ALL[best].name(),
            );
        }
        out.push('\n');
    }
    if let Some(s) = &report.spectra {
        let _ = writeln!(
            out,
            "## Singular values of a noise-free depth grid ({} pings x {} beams, mean removed)\n\n\
             s_1 in metres, s_k / s_1, and the RMS residual of the best rank-r fit (what a global \
             low-rank model cannot represent). For scale: Gaussian noise of 0.05 m (the scenes' \
             range noise at nadir) on this grid has singular values up to about \
             0.05 (sqrt(M) + sqrt(I)) = {:.2} m.\n",
            s.shape.0,
            s.shape.1,
            0.05 * ((s.shape.0 as f64).sqrt() + (s.shape.1 as f64).sqrt())
        );
        out.push_str("| terrain | s_1, m | 2 | 3 | 4 | 5 | 6 | 8 | 10 | 15 | 20 | 30 | rank-10 residual RMS, m | rank-20 residual RMS, m |\n|---|");
        out.push_str(&"---|".repeat(13));
        out.push('\n');
        for (name, v) in [("smooth", &s.smooth), ("rough", &s.rough)] {
            let _ = write!(
                out,
                "| {name} | {:.1} |",
                v.first().copied().unwrap_or(f64::NAN)
            );
            for k in [2, 3, 4, 5, 6, 8, 10, 15, 20, 30] {
                let r = v.get(k - 1).map_or(f64::NAN, |x| x / v[0]);
                let _ = write!(out, " {r:.2e} |");
            }
            let _ = writeln!(
                out,
                " {:.4} | {:.4} |",
                Spectra::residual_rms(v, 10, s.shape),
                Spectra::residual_rms(v, 20, s.shape)
            );
        }
        out.push('\n');
    }
    if !report.pictures.is_empty() {
        out.push_str("## Pictures (seed 0): truth, input, ours, best baseline\n\n");
        for p in &report.pictures {
            let _ = writeln!(out, "- `{}` (baseline: {})", p.file, p.baseline.name());
        }
        out.push('\n');
    }
    out
}

/// Recall per kind of noise sounding, keyed by `scoring::NOISE_KINDS` (null where none).
fn kinds_json(by_kind: &[Stat; NOISE_KINDS.len()]) -> serde_json::Value {
    let map: serde_json::Map<String, serde_json::Value> = NOISE_KINDS
        .iter()
        .zip(by_kind)
        .map(|(kind, s)| ((*kind).into(), finite(s.mean)))
        .collect();
    serde_json::Value::Object(map)
}

/// Picks one statistic of a method's result.
type StatOf = fn(&MethodResult) -> Stat;

fn finite(v: f64) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// The machine-readable report (`eval.json`): one entry per table cell with the z RMSE of every
/// method as `results` (mean over seeds) and its `spread`; detection scores and the x, y
/// diagnostics under `detection`.
pub fn json(params: &EvalParams, report: &Report) -> serde_json::Value {
    let mut scenarios = Vec::new();
    let mut detection = Vec::new();
    for r in &report.results {
        let table = match r.scenario.table {
            Table::Completion => "table1",
            Table::Outliers => "table2",
            Table::Rough => "rough",
            Table::Reference => "reference",
        };
        let mut metrics: Vec<(&str, StatOf)> = vec![("z_rmse_all_m", |m| m.rmse_all)];
        if matches!(
            r.scenario.table,
            Table::Completion | Table::Rough | Table::Reference
        ) {
            metrics.push(("z_rmse_missing_m", |m| m.rmse_missing));
        }
        for (metric, f) in metrics {
            let mut results = serde_json::Map::new();
            let mut spread = serde_json::Map::new();
            for (m, method) in Method::ALL.iter().enumerate() {
                results.insert(method.name().into(), finite(f(&r.methods[m]).mean));
                spread.insert(method.name().into(), finite(f(&r.methods[m]).spread));
            }
            scenarios.push(json!({
                "name": r.scenario.name, "table": table, "metric": metric,
                "results": results, "spread": spread, "seeds": params.seeds,
            }));
        }
        let mut per = serde_json::Map::new();
        for (m, method) in Method::ALL.iter().enumerate() {
            let x = &r.methods[m];
            let by_kind = kinds_json(&x.recall_by_kind);
            per.insert(
                method.name().into(),
                json!({"precision": finite(x.precision.mean), "recall": finite(x.recall.mean),
                       "recall_by_kind": by_kind,
                       "missed_by_kind": kinds_json(&x.missed_by_kind),
                       "false_reject_rate": finite(x.false_reject.mean),
                       "xy_shift_m": finite(x.xy_shift.mean),
                       "z_rmse_at_input_xy_m": finite(x.rmse_at_input_xy.mean)}),
            );
        }
        detection.push(json!({
            "name": r.scenario.name, "table": table, "results": per,
            "noise_share_by_kind": kinds_json(&r.methods[0].share_by_kind),
            "truth_knowing_recall": {
                "at_ours_false_reject_rate": finite(r.oracle[0].mean),
                "at_fixed_false_reject_rate": {
                    "false_reject_rate": ORACLE_FALSE_REJECTS,
                    "recall": finite(r.oracle[1].mean),
                    "recall_by_kind": kinds_json(&r.oracle_by_kind[1]),
                    "missed_by_kind": kinds_json(&r.oracle_missed_by_kind[1]),
                },
                "from_neighbours_truth_at_fixed_false_reject_rate": finite(r.oracle[2].mean),
                "from_neighbours_truth_by_kind": kinds_json(&r.oracle_by_kind[2]),
                "from_neighbours_truth_missed_by_kind": kinds_json(&r.oracle_missed_by_kind[2]),
            },
        }));
    }
    let mut root = json!({
        "scenarios": scenarios,
        "detection": detection,
        "scene": {"pings": params.pings, "beams": params.beams, "seeds": params.seeds},
    });
    if let Some(s) = &report.spectra {
        root["singular_values"] =
            json!({"smooth": s.smooth, "rough": s.rough, "shape": [s.shape.0, s.shape.1]});
    }
    root
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> EvalParams {
        EvalParams {
            seeds: 2,
            pings: 40,
            beams: 48,
            threads: 2,
            only: vec!["missing-16".into(), "all".into()],
            pictures: true,
            rough_missing_pct: vec![16],
            without: Vec::new(),
            init_rank: None,
        }
    }

    /// `tiny` on one scenario, without the detail variant and pictures.
    fn one_scene_without_detail() -> EvalParams {
        EvalParams {
            only: vec!["missing-16".into()],
            pictures: false,
            without: vec![Method::OursDetail],
            ..tiny()
        }
    }

    /// A variant left out has no row and no score, and every other row is still there.
    #[test]
    fn a_variant_left_out_has_no_row() {
        let params = one_scene_without_detail();
        let report = run(&params, &|_: &str| {});
        let md = markdown(&params, &report);
        assert!(!md.contains("| ours-detail |"), "{md}");
        for m in Method::ALL.iter().filter(|&&m| m != Method::OursDetail) {
            let n = m.name();
            let row = md.contains(&format!("| {n} |")) || md.contains(&format!("| **{n}** |"));
            assert!(row, "{n} missing");
        }
    }

    /// `--init-rank` reaches every variant of ours, and the tables say so.
    #[test]
    fn init_rank_reaches_ours_and_is_stated() {
        let base = one_scene_without_detail();
        let other = EvalParams {
            init_rank: Some(3),
            ..base.clone()
        };
        let quiet = |_: &str| {};
        let (a, b) = (run(&base, &quiet), run(&other, &quiet));
        assert!(markdown(&other, &b).contains("initial rank 3 here"));
        assert!(!markdown(&base, &a).contains("initial rank"));
        let ours = |r: &Report, m: Method| {
            r.results[0].methods[Method::ALL.iter().position(|&x| x == m).unwrap_or(0)]
                .rmse_all
                .mean
        };
        assert_ne!(ours(&a, Method::Ours), ours(&b, Method::Ours));
        assert_ne!(
            ours(&a, Method::OursNonRobust),
            ours(&b, Method::OursNonRobust)
        );
        assert_eq!(ours(&a, Method::Median), ours(&b, Method::Median));
    }

    #[test]
    fn same_seeds_same_tables_bit_for_bit() {
        let quiet = |_: &str| {};
        let a = run(&tiny(), &quiet);
        let b = run(
            &EvalParams {
                threads: 1,
                ..tiny()
            },
            &quiet,
        );
        assert_eq!(markdown(&tiny(), &a), markdown(&tiny(), &b));
        assert_eq!(json(&tiny(), &a).to_string(), json(&tiny(), &b).to_string());
        assert_eq!(a.pictures.len(), 2);
        assert_eq!(a.pictures[0].png, b.pictures[0].png);
        // The scene with noise has a row per detector in the recall by kind; the one without
        // has none. The "all" scene holds every kind of noise sounding, so each has a recall.
        let md = markdown(&tiny(), &a);
        let rows: Vec<&str> = md
            .lines()
            .filter(|l| l.contains(" | **ours** |") && !l.starts_with("| **ours**"))
            .collect();
        assert_eq!(rows.len(), 1, "{md}");
        assert!(
            rows[0].starts_with("| all |") && !rows[0].contains('–'),
            "{md}"
        );
        let all = a.results.iter().find(|r| r.scenario.name == "all");
        let by_kind = all.map(|r| r.methods[0].recall_by_kind);
        assert!(by_kind.is_some_and(|k| k.iter().all(|s| (0.0..=1.0).contains(&s.mean))));
        // What ours left in, by kind, adds up to what its recall misses (means over seeds of
        // per-seed sums), and the shares to all the noise.
        let all = all.expect("the tiny run has the all scene");
        let ours = &all.methods[0];
        let left: f64 = ours.missed_by_kind.iter().map(|s| s.mean).sum();
        let share: f64 = ours.share_by_kind.iter().map(|s| s.mean).sum();
        assert!(
            (left - (1.0 - ours.recall.mean)).abs() < 1e-9,
            "{left} {ours:?}"
        );
        assert!((share - 1.0).abs() < 1e-9, "{share}");
        // And the same for both detectors at the fixed rate.
        for k in 1..3 {
            let left: f64 = all.oracle_missed_by_kind[k].iter().map(|s| s.mean).sum();
            let recall = all.oracle[k].mean;
            assert!((left - (1.0 - recall)).abs() < 1e-9, "{k}: {left} {recall}");
        }
        assert!(md.contains("| all | **ours** left in |"), "{md}");
    }

    /// The quick evaluation's scenario `name`, simulated with `seed`.
    fn quick_scene(name: &str, seed: u64) -> Scene {
        let s = scenarios(&EvalParams::quick())
            .into_iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("the quick evaluation has no {name}"));
        Scene::new(&SceneConfig { seed, ..s.config })
    }

    /// The full evaluation's rough scene with all faults, seed 0: a fish school beside a
    /// missing block that the low rank follows. Its outliers' cells used to keep the low
    /// rank's surface and stand as known cells at the hole's edge, and the fill trusted the
    /// low rank's completion beside them, leaving cells metres off. Filled like holes, and
    /// with the field taken alone where the low rank is more than 4 sigmas from it, the
    /// surface stays near the seafloor.
    #[test]
    fn a_school_the_low_rank_followed_does_not_stay_in_the_surface() {
        let s = scenarios(&EvalParams::full())
            .into_iter()
            .find(|s| s.name == "rough-all")
            .expect("the full evaluation has rough-all");
        let scene = Scene::new(&SceneConfig {
            seed: 0,
            ..s.config
        });
        let sc = score(&scene.survey, &scene.grid, &Method::Ours.run(scene.input()));
        assert!(sc.rmse_all_m < 0.25 && sc.rmse_missing_m < 0.5, "{sc:?}");
    }

    /// Issue 8: on rough terrain with all faults the detail field must not follow the schools
    /// and objects the sparse term should take, whether it starts at once or at
    /// `detail_start_iter`: the fit with it is no worse than without, over seeds 0-2 of the
    /// quick evaluation's scene, summed. Without the start's coarse suspect pass the field
    /// started at once did follow them. The feature candidates are off in all three: they are
    /// found after the iteration, on the surface the detail field has shaped, and this test is
    /// about the iteration.
    #[test]
    fn detail_field_leaves_the_schools_to_the_sparse_term() {
        use crate::baselines::ours::{Variant, params, run_with};
        let (mut late, mut early, mut plain) = (0.0, 0.0, 0.0);
        for seed in 0..3 {
            let scene = quick_scene("rough-all", seed);
            let rmse = |variant, start: Option<usize>| {
                let mut p = params(variant);
                p.clean.features.enabled = false;
                if let Some(start) = start {
                    p.clean.detail_start_iter = start;
                }
                let e = run_with(scene.input(), &p);
                score(&scene.survey, &scene.grid, &e).rmse_all_m
            };
            let (l, e, p) = (
                rmse(Variant::Detail, None),
                rmse(Variant::Detail, Some(0)),
                rmse(Variant::Default, None),
            );
            eprintln!(
                "seed {seed}: detail from iteration 10 {l:.4} m, from 0 {e:.4} m, without {p:.4} m"
            );
            (late, early, plain) = (late + l, early + e, plain + p);
        }
        assert!(
            late <= plain && early <= plain,
            "sums over 3 seeds: detail from iteration 10: {late} m, from 0: {early} m, without: {plain} m"
        );
    }

    /// The feature candidates (`swathclean_core::clean::features`): on the quick evaluation's scene
    /// of 10 static objects on smooth terrain, seeds 0-2, every feature reported stands on a
    /// planted object, its soundings are the objects' (at most 1 % anything else), and with them
    /// the fit rejects at least a quarter more of the objects' soundings than without them
    /// (22 features, 3184 object soundings flagged and none other; 3892 against 2896
    /// rejected; 18 and 2741 before the second ladder of `features::regions`); on the 10
    /// fish schools' scene, none.
    #[test]
    fn static_objects_are_reported_as_features_and_fish_are_not() {
        use crate::baselines::ours::{Variant, params};
        use swathclean_core::block::clean_block;
        use swathclean_core::verdict::Flag;
        use swathclean_sim::SoundingKind;
        let (mut on_objects, mut elsewhere, mut reported) = (0, 0, 0);
        let (mut with, mut without) = (0, 0);
        for seed in 0..3 {
            let scene = quick_scene("static-10", seed);
            let s = &scene.survey;
            let kinds: Vec<SoundingKind> = s.truth.iter().flatten().map(|t| t.kind).collect();
            let objects = |p: &swathclean_core::block::BlockParams| {
                let out = clean_block(&s.pings, p, &mut |_| true);
                let n = (0..kinds.len())
                    .filter(|&k| {
                        kinds[k] == SoundingKind::Object && out.soundings[k].flag.is_rejected()
                    })
                    .count();
                (out, n)
            };
            let (out, n) = objects(&params(Variant::Default));
            let (_, n0) = objects(&params(Variant::NoFeatures));
            (with, without) = (with + n, without + n0);
            for f in &out.features {
                let near = s
                    .objects
                    .iter()
                    .any(|o| (o.centre[0] - f.x).hypot(o.centre[1] - f.y) < o.radius_m + 1.0);
                assert!(near, "seed {seed}: {f:?} stands on no object");
                reported += 1;
            }
            for (v, kind) in out.soundings.iter().zip(&kinds) {
                if v.flag == Flag::Feature {
                    if *kind == SoundingKind::Object {
                        on_objects += 1;
                    } else {
                        elsewhere += 1;
                    }
                }
            }
        }
        eprintln!(
            "{reported} features, {on_objects} object soundings flagged as features, {elsewhere} others; objects' soundings rejected {with} with the features, {without} without"
        );
        assert!(reported > 0 && on_objects > 0);
        // Fish schools in mid-water are not features, though they are compact clusters of
        // outliers too.
        for seed in 0..3 {
            let scene = quick_scene("moving-10", seed);
            let out = clean_block(&scene.survey.pings, &params(Variant::Default), &mut |_| {
                true
            });
            assert!(out.features.is_empty(), "seed {seed}: {:?}", out.features);
        }
        assert!(
            elsewhere * 100 <= on_objects,
            "{elsewhere} against {on_objects}"
        );
        assert!(with * 4 >= without * 5, "{with} against {without}");
    }

    /// A dense fish school is wider than the 5 x 5 window of the start's first suspect pass;
    /// the start fitted through it bent a band of pings towards it and the iteration kept it
    /// (the quick evaluation's moving-10 scene gave z RMSE 0.75-1.61 m with 5-10 schools
    /// before the coarse pass of `swathclean_core::clean::init`). Seeds 0-2 of the quick scene with
    /// 10 schools: the fit stays within the noise and takes every fish.
    #[test]
    fn fish_schools_are_not_followed() {
        use crate::baselines::ours::{Variant, params, run_with};
        for seed in 0..3 {
            let scene = quick_scene("moving-10", seed);
            let e = run_with(scene.input(), &params(Variant::Default));
            let score = score(&scene.survey, &scene.grid, &e);
            eprintln!(
                "seed {seed}: z rmse {:.4} m, recall {:.4}, false rejects {:.4}",
                score.rmse_all_m, score.recall, score.false_reject_rate
            );
            assert!(score.rmse_all_m < 0.03, "seed {seed}: {score:?}");
            assert!(score.recall > 0.99, "seed {seed}: {score:?}");
            assert!(score.false_reject_rate < 0.01, "seed {seed}: {score:?}");
        }
    }

    /// Issue 8: the low rank's extrapolation into a hole carries detail from the rest of the
    /// block (on rough terrain it was worse than the filters' local fills); the hole fill
    /// (`CleanParams::fill_holes`) weighs it against the cleaned surface around the hole. Over
    /// seeds 0-2 of the quick scenes at 22 % missing, the missing cells' z RMSE (summed) must
    /// beat both the low rank's fill and the bilateral filter's, on rough and on smooth
    /// terrain. Summed, since one seed alone can go either way (rough seed 0, before the local
    /// detail: the bilateral filter's holes 0.211 m against ours 0.214 m).
    #[test]
    fn holes_are_filled_from_the_surface_around_them() {
        for name in ["rough-missing-22", "missing-22"] {
            let (mut ours, mut low_rank, mut bilateral) = (0.0, 0.0, 0.0);
            for seed in 0..3 {
                let scene = quick_scene(name, seed);
                let missing = |m: Method| {
                    score(&scene.survey, &scene.grid, &m.run(scene.input())).rmse_missing_m
                };
                ours += missing(Method::Ours);
                low_rank += missing(Method::OursLowRankFill);
                bilateral += missing(Method::Bilateral);
            }
            eprintln!(
                "{name}, seeds 0-2 summed: missing cells z rmse {ours:.4} m, low-rank fill {low_rank:.4}, bilateral {bilateral:.4}"
            );
            assert!(
                ours < low_rank && ours < bilateral,
                "{name}: {ours} {low_rank} {bilateral}"
            );
        }
    }

    /// Issue 8: on rough terrain the low rank leaves correlated detail in the residual, which
    /// `CleanParams::local_detail` recovers. Over seeds 0-2 of the quick scene at 10 %
    /// missing (where holes matter least), z RMSE on all cells, summed, must beat both ours
    /// without it and the bilateral filter; on the smooth reference scene it must change
    /// nothing that matters (within 0.001 m, summed).
    #[test]
    fn rough_detail_is_recovered_and_smooth_terrain_left_alone() {
        let sum = |name: &str, m: Method| -> f64 {
            (0..3)
                .map(|seed| {
                    let scene = quick_scene(name, seed);
                    score(&scene.survey, &scene.grid, &m.run(scene.input())).rmse_all_m
                })
                .sum()
        };
        let (ours, no_local, bilateral) = (
            sum("rough-missing-10", Method::Ours),
            sum("rough-missing-10", Method::OursNoLocal),
            sum("rough-missing-10", Method::Bilateral),
        );
        eprintln!(
            "rough-missing-10, seeds 0-2 summed: z rmse {ours:.4} m, without the local detail {no_local:.4}, bilateral {bilateral:.4}"
        );
        assert!(
            ours < no_local && ours < bilateral,
            "{ours} {no_local} {bilateral}"
        );
        let (ours, no_local) = (
            sum("reference", Method::Ours),
            sum("reference", Method::OursNoLocal),
        );
        eprintln!("reference, seeds 0-2 summed: {ours:.4} m, without {no_local:.4}");
        assert!((ours - no_local).abs() < 0.001, "{ours} {no_local}");
    }

    /// Issue 8: on rough terrain the low rank's noise band is the terrain's detail, and spikes
    /// inside the seafloor band (0.2-1.0 m) hide in it; judged again against the local detail
    /// by their leave-one-out residuals (`CleanParams::local_verdicts`) more of them are
    /// found. Over seeds 0-2 of the quick rough scene with all faults, summed: more of the
    /// inside-band soundings rejected than without (at least 1.2 times as many: such a verdict
    /// also needs three of its cell's sigmas, `block::clean_block`), the false
    /// rejects of every seed at most 0.75 % (issue 8 allows 1 %), and at most 0.01 % added on
    /// a smooth scene. It prints the static objects' soundings rejected too: the low rank
    /// follows the rest, and no test holds it.
    #[test]
    fn spikes_on_rough_terrain_are_judged_against_the_local_detail() {
        use swathclean_sim::SoundingKind;
        let (mut with, mut without, mut n_inside) = (0usize, 0usize, 0usize);
        let (mut objects, mut n_objects) = (0usize, 0usize);
        for seed in 0..3 {
            let scene = quick_scene("rough-all", seed);
            let kinds: Vec<SoundingKind> = scene
                .survey
                .truth
                .iter()
                .flatten()
                .map(|t| t.kind)
                .collect();
            let inside: Vec<bool> = kinds.iter().map(|&k| k == SoundingKind::Inside).collect();
            n_inside += inside.iter().filter(|&&v| v).count();
            n_objects += kinds.iter().filter(|&&k| k == SoundingKind::Object).count();
            for (m, count) in [
                (Method::Ours, &mut with),
                (Method::OursNoLocalVerdicts, &mut without),
            ] {
                let e = m.run(scene.input());
                let rejected = e.rejected.as_ref().expect("ours rejects");
                *count += (0..inside.len())
                    .filter(|&k| inside[k] && rejected[k])
                    .count();
                if m == Method::Ours {
                    objects += (0..kinds.len())
                        .filter(|&k| kinds[k] == SoundingKind::Object && rejected[k])
                        .count();
                }
                let sc = score(&scene.survey, &scene.grid, &e);
                assert!(sc.false_reject_rate <= 0.0075, "seed {seed}, {m:?}: {sc:?}");
            }
        }
        eprintln!(
            "rough-all, seeds 0-2: inside-band soundings rejected {with} of {n_inside}, without the verdicts against the detail {without}; static objects' soundings rejected {objects} of {n_objects}"
        );
        // A learned cut finds more than a fixed one of the block's 4 robust sigmas would.
        assert!(with * 10 >= without * 12, "{with} against {without}");
        for seed in 0..3 {
            let scene = quick_scene("noise-inside", seed);
            let [ours, plain] = [Method::Ours, Method::OursNoLocalVerdicts]
                .map(|m| score(&scene.survey, &scene.grid, &m.run(scene.input())));
            assert!(
                ours.false_reject_rate <= plain.false_reject_rate + 1e-4,
                "seed {seed}: {ours:?} against {plain:?}"
            );
        }
    }

    /// The cells' sigma_z on rough terrain: with the noise the local detail measured (not the
    /// low rank's residual variance, which holds the detail), the true seafloor under the
    /// seafloor soundings lies within 1.96 sigma_z of their cell's z in 93-99.5 % of them
    /// over seeds 0-2 (measured 98.8 % at 10 % missing and 99.1 % with all faults; with the
    /// low rank's noise it was 100.0 and 99.8 %: sigma too wide to tell good cells from bad).
    #[test]
    fn rough_terrain_sigma_is_neither_too_wide_nor_too_narrow() {
        use swathclean_core::block::clean_block;
        use swathclean_sim::SoundingKind;
        let params = crate::baselines::ours::params(crate::baselines::ours::Variant::Default);
        for name in ["rough-missing-10", "rough-all"] {
            let (mut n, mut within) = (0usize, 0usize);
            for seed in 0..3 {
                let scene = quick_scene(name, seed);
                let block = clean_block(&scene.survey.pings, &params, &mut |_| true);
                let truth = scene.survey.truth.iter().flatten();
                for (v, t) in block.soundings.iter().zip(truth) {
                    let Some(c) = v.cell.filter(|_| t.kind == SoundingKind::Seafloor) else {
                        continue;
                    };
                    let cell = &block.cells[c as usize];
                    n += 1;
                    within += usize::from((t.seafloor_z_m - cell.z).abs() < 1.96 * cell.sigma_z);
                }
            }
            let frac = within as f64 / n as f64;
            eprintln!(
                "{name}, seeds 0-2: truth within 1.96 sigma_z under {frac:.4} of {n} seafloor soundings"
            );
            assert!((0.93..0.995).contains(&frac), "{name}: {frac}");
        }
    }

    #[test]
    fn scenarios_cover_both_tables() {
        let s = scenarios(&EvalParams::quick());
        assert_eq!(s.iter().filter(|s| s.table == Table::Completion).count(), 5);
        assert_eq!(s.iter().filter(|s| s.table == Table::Outliers).count(), 8);
    }
}
