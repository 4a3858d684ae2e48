//! The completion of cells without a sounding (issue 8): the low rank's estimate of a hole
//! weighed against the posterior of the surface there given the cleaned surface around it,
//! under a first-order Gaussian Markov random field.
//!
//! The low rank extrapolates into a hole: a cell's value there is the product of its ping's and
//! its bin's factor rows, each learnt from the cells of that ping and that bin elsewhere. On
//! terrain that is not low rank (real seafloor, issue 8) that product carries detail from the
//! rest of the block into the hole, streaks along a narrow hole's pings and bins. In the quick
//! evaluation at 22 % missing (`swathclean-eval --quick`, z RMSE on the missing cells, rows
//! `ours-low-rank-fill` and `ours`) the low rank's own fill is 0.485 m on rough terrain and
//! 0.0335 m on smooth terrain, against 0.213 and 0.0181 m with this one.
//!
//! The field: the surface `z` has the prior `p(z) ∝ exp(−κ/2 Σ_edges w_e (z_u − z_v)²)` over
//! the grid's 4-neighbour edges, with `w_e = 1 / h_e²` for the along- or across-track cell
//! spacing `h_e` (the discrete Laplacian in metres, so that a plane is harmonic whatever the
//! cell's aspect, away from the grid's border: there a cell has fewer edges, the field has no
//! flux across the border, and a hole that touches it is filled towards a constant
//! continuation of its known side, not the plane's; the low rank's estimate, weighed in
//! below, carries the trend there). Conditioned on the cleaned cells (`known`), the cells of
//! each hole are Gaussian with precision `κ L_hh` (the weighted Laplacian restricted to the
//! hole, positive definite since every hole borders a known cell): the mean is the harmonic
//! interpolation of the surrounding values, independent of `κ`; the variance is `diag(L_hh⁻¹) /
//! κ`, plus the surrounding cells' own posterior variance carried in by the same interpolation
//! (an upper bound of what their average carries). `κ` is the maximum-likelihood precision of
//! the known cells' edge differences (`edge_precision`); those include the terrain's slope, so
//! `κ` errs low and the variance high on a slope.
//!
//! The two estimates of a hole cell, the low rank's `N(⟨x⟩, Var x)` and the field's, are
//! multiplied as if independent (each weighed by the other's variance): where the low rank
//! is sure of a hole (a tensor that is low rank, the property test
//! `planted_low_rank_plus_sparse_is_recovered`) it keeps it, where it is not the field fills
//! it. The low rank's estimate misses the terrain the low rank does not represent, so its
//! variance in a hole holds the local detail's as well (`clean::fill_surface` adds it):
//! on rough terrain the field is then weighed in where the low rank's own posterior would
//! have kept the low rank. Both come from the same soundings, so the product's variance is a
//! lower estimate: the filled cell keeps the field's variance, which the clean cells around
//! measure, and the low rank's does not narrow it.
//!
//! Each hole is solved exactly: a band Cholesky factor of `L_hh` in the ordering (ping-major or
//! bin-major) of smaller bandwidth, and the diagonal of its inverse by Takahashi's recursion
//! inside the band, `O(n b²)` for `n` cells of bandwidth `b`. A hole whose `n b²` passes
//! [`MAX_HOLE_WORK`] keeps the low rank's completion.
//!
//! Pure: no IPC, threads, clocks or I/O.

use crate::stats::Z95;

/// The largest `n b²` of a hole solved here (about 0.1 s): a 27 x 27 hole is 0.5e6, the
/// nadir gap of a 256-ping block 12 bins wide 4.4e5; a square hole of 95 x 95 cells is at it.
const MAX_HOLE_WORK: usize = 80_000_000;

/// What the hole fill did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HoleFill {
    /// Holes (4-connected components of cells without a sounding or under a feature).
    pub holes: usize,
    /// Cells filled.
    pub cells: usize,
    /// Holes too large to solve here (`n b²` above 8e7), which keep the low rank's completion.
    pub skipped: usize,
    /// The prior precision `κ` of a unit-weight edge difference, 1 / (input unit)².
    pub kappa: f64,
    /// The weights of an along-track and an across-track edge the fill used.
    pub weights: [f64; 2],
    /// The neighbour correlation across track of the texture carried into the holes
    /// (`carry_texture`; 0 where none was).
    pub texture_correlation: f64,
}

/// Fills every unknown cell of the `m x i` grid `z` (row-major by ping, bin), whose low-rank
/// estimate and its variance `z` and `var` hold, from the known ones: the product of the two
/// estimates, with its variance in `var` (see the module docs). `w` are the weights of
/// an along-track (between pings) and an across-track (between bins) edge. Known cells are
/// never changed; with no known cell, or none unknown, nothing is.
pub(crate) fn fill(
    z: &mut [f64],
    var: &mut [f64],
    known: &[bool],
    m: usize,
    i: usize,
    w: [f64; 2],
) -> HoleFill {
    assert!(z.len() == m * i && var.len() == m * i && known.len() == m * i);
    let grid = Grid { m, i, w };
    let mut report = HoleFill::default();
    if known.iter().all(|&k| k) || !known.iter().any(|&k| k) {
        return report;
    }
    let kappa = edge_precision(z, known, grid);
    report.kappa = kappa;
    // Cells already in a hole (each hole is gathered whole, from its first cell).
    let mut seen = vec![false; m * i];
    let mut stack = Vec::new();
    let mut cells = Vec::new();
    let mut work = Work::default();
    for start in 0..m * i {
        if known[start] || seen[start] {
            continue;
        }
        cells.clear();
        seen[start] = true;
        stack.push(start);
        while let Some(k) = stack.pop() {
            cells.push(k);
            for (q, _) in grid.neighbours(k) {
                if !known[q] && !seen[q] {
                    seen[q] = true;
                    stack.push(q);
                }
            }
        }
        report.holes += 1;
        if work.solve(&cells, z, var, known, grid, kappa) {
            report.cells += cells.len();
        } else {
            report.skipped += 1;
        }
    }
    report
}

/// The low rank's estimate `lr` of a hole cell and the field's `field`, weighed (`fuse`); where
/// they disagree by more than [`CONFLICT_SIGMAS`] standard deviations of the two together, the
/// low rank is wrong there (it followed what the clean cells around do not show, a fish school
/// it took or a trend it carried across the block) and the field's estimate is taken alone.
/// The variance is the field's either way (see the module docs).
fn weigh(lr: (f64, f64), field: (f64, f64)) -> (f64, f64) {
    let apart = (lr.0 - field.0).abs();
    if lr.1.is_finite() && field.1.is_finite() && apart > CONFLICT_SIGMAS * (lr.1 + field.1).sqrt()
    {
        field
    } else {
        // The product's mean, the field's variance: the product's would count the soundings
        // both estimates come from twice.
        let (mean, v) = fuse(lr, field);
        if field.1.is_finite() && field.1 >= 0.0 {
            (mean, field.1.max(v))
        } else {
            (mean, v)
        }
    }
}

/// How far apart, in standard deviations of the two together, the low rank's and the field's
/// estimates of a hole cell may be and still be multiplied (`weigh`): two Gaussian estimates of
/// one value are this far apart once in 16,000. Farther apart, the low rank has followed
/// something that is not seafloor (a fish school beside a hole), and the field's estimate is
/// taken alone.
const CONFLICT_SIGMAS: f64 = 4.0;

/// The product of two Gaussian estimates `(mean, variance)` of one value, as if independent;
/// an estimate of infinite or non-finite variance (or NaN mean) carries nothing.
fn fuse(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let usable = |e: (f64, f64)| e.0.is_finite() && e.1.is_finite() && e.1 >= 0.0;
    match (usable(a), usable(b)) {
        (true, true) if a.1 == 0.0 => a,
        (true, true) if b.1 == 0.0 => b,
        (true, true) => (
            (a.0 * b.1 + b.0 * a.1) / (a.1 + b.1),
            a.1 * b.1 / (a.1 + b.1),
        ),
        (true, false) => a,
        (false, _) => b,
    }
}

/// An `m x i` grid, row-major by (ping, bin), with the weights of an along-track and an
/// across-track edge.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Grid {
    /// Rows (pings).
    pub(crate) m: usize,
    /// Columns (across-track bins).
    pub(crate) i: usize,
    /// Weights of an along-track and an across-track edge.
    pub(crate) w: [f64; 2],
}

impl Grid {
    /// The 4-neighbours of cell `k` with the weight of the edge to each.
    fn neighbours(self, k: usize) -> impl Iterator<Item = (usize, f64)> {
        let (m, i, w) = (self.m, self.i, self.w);
        let (p, b) = (k / i, k % i);
        [
            (p > 0).then(|| (k - i, w[0])),
            (p + 1 < m).then(|| (k + i, w[0])),
            (b > 0).then(|| (k - 1, w[1])),
            (b + 1 < i).then(|| (k + 1, w[1])),
        ]
        .into_iter()
        .flatten()
    }
}

/// Maximum-likelihood `κ` of the prior from the weighted edge differences between known
/// cells: under `exp(−κ/2 Σ w_e d_e²)` on a grid the expected `κ Σ w_e d_e²` is the number of
/// cells less one (Foster's theorem: the effective resistances of a graph's edges sum to that),
/// about half the number of edges on a 2-D grid; so `κ = n_edges / (2 Σ w_e d_e²)`. A flat
/// surface, or no edge, gives a weak prior instead.
fn edge_precision(z: &[f64], known: &[bool], grid: Grid) -> f64 {
    let (mut n, mut ss) = (0usize, 0.0f64);
    for k in 0..z.len() {
        if !known[k] {
            continue;
        }
        // Each edge once: to the next ping and the next bin.
        for (q, we) in grid.neighbours(k).filter(|&(q, _)| q > k) {
            if known[q] {
                n += 1;
                ss += we * (z[k] - z[q]).powi(2);
            }
        }
    }
    if n == 0 || ss <= 0.0 || !ss.is_finite() {
        // No edge to learn from (scattered known cells) or a flat surface: a weak prior,
        // one scale² per unit weight.
        let scale = z
            .iter()
            .zip(known)
            .filter(|&(_, &k)| k)
            .fold(0.0f64, |a, (v, _)| a.max(v.abs()));
        let w_max = grid.w[0].max(grid.w[1]).max(f64::MIN_POSITIVE);
        return 1.0 / (w_max * scale.max(1.0).powi(2));
    }
    n as f64 / (2.0 * ss)
}

/// How `carry_texture` carries the soundings' texture across track into the holes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TextureParams {
    /// Carry it (`false`: the holes keep the surface's own fill).
    pub enabled: bool,
    /// Residuals are clipped at this many robust sigmas (of the known cells' residuals) before
    /// their correlation is measured, so that the gross errors the verdicts missed and the
    /// heavy tails of real residuals do not make one.
    pub clip_sigmas: f64,
    /// The largest correlation between neighbouring beams used (dimensionless, below 1 so the
    /// carried residual decays with distance from the hole's edge).
    pub max_correlation: f64,
}

impl Default for TextureParams {
    fn default() -> Self {
        Self {
            enabled: true,
            clip_sigmas: 3.0,
            max_correlation: 0.99,
        }
    }
}

/// The texture across track: the correlation `rho` of the residuals `y - z` between
/// neighbouring known cells (the same ping, the next bin) after clipping them at
/// `TextureParams::clip_sigmas` robust sigmas; 0 where they are not positively correlated or
/// there is no such pair. The residuals carried are not clipped: the known cells are the
/// fit's inliers, within the noise its verdicts allow, and a texture's large residuals are
/// what a hole beside them should carry.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Texture {
    pub(crate) rho: f64,
}

/// Measures the [`Texture`] of the known cells of a surface `z` of `i` bins per ping.
pub(crate) fn across_correlation(
    z: &[f64],
    y: &[f64],
    known: &[bool],
    i: usize,
    params: &TextureParams,
) -> Texture {
    let r: Vec<Option<f64>> = (0..z.len())
        .map(|k| known[k].then(|| y[k] - z[k]))
        .collect();
    Texture {
        rho: neighbour_correlation(&r, i, params),
    }
}

/// The correlation of the values `r` (`None`: none) between neighbours of a row of `i`, the
/// same row and the next place, after clipping them at `params.clip_sigmas` robust sigmas of
/// them, within 0 and `params.max_correlation`; 0 where they are not positively correlated or
/// there is no such pair.
pub(crate) fn neighbour_correlation(r: &[Option<f64>], i: usize, params: &TextureParams) -> f64 {
    let mut abs: Vec<f64> = r.iter().flatten().map(|v| v.abs()).collect();
    let bound =
        params.clip_sigmas * crate::stats::MAD_TO_SIGMA * crate::stats::median_in_place(&mut abs);
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for k in (0..r.len()).filter(|&k| (k + 1) % i != 0 && k + 1 < r.len()) {
        if let (Some(a), Some(b)) = (r[k], r[k + 1]) {
            let (a, b) = (a.clamp(-bound, bound), b.clamp(-bound, bound));
            sxy += a * b;
            sxx += 0.5 * (a * a + b * b);
        }
    }
    if sxx > 0.0 && sxy.is_finite() {
        (sxy / sxx).clamp(0.0, params.max_correlation)
    } else {
        0.0
    }
}

/// Adds to each unknown cell of the `m x i` surface `z` the residual `y - z` its ping's known
/// cells on either side predict, as an AR(1) process across track of the texture's neighbour
/// correlation `rho` (`ar1_bridge`).
///
/// Real soundings carry a texture the surface smooths away as noise: on the real files
/// neighbouring beams' residuals are correlated 0.68 to 0.87 where they are at all (the
/// EM2040 and EM2040C files), not along track, so a hole is better filled with the texture of
/// the beams beside it. Where the residuals are noise (correlation 0) nothing changes.
pub(crate) fn carry_texture(
    z: &mut [f64],
    y: &[f64],
    known: &[bool],
    (m, i): (usize, usize),
    texture: Texture,
) {
    if texture.rho <= 0.0 {
        return;
    }
    for p in 0..m {
        let row = p * i..(p + 1) * i;
        let residual: Vec<Option<f64>> =
            row.clone().map(|k| known[k].then(|| y[k] - z[k])).collect();
        let carried = ar1_bridge(&residual, texture.rho);
        for ((zk, r), c) in z[row].iter_mut().zip(&residual).zip(carried) {
            if r.is_none() {
                *zk += c;
            }
        }
    }
}

/// `known` with its gaps filled: linearly between the known values on either side, as the
/// nearest known value before the first and after the last; all 0 where none is known (the
/// limit of `ar1_bridge` as the correlation goes to 1). A known value is itself.
pub(crate) fn fill_gaps(known: &[Option<f64>]) -> Vec<f64> {
    let mut out = vec![0.0; known.len()];
    let mut before: Option<(usize, f64)> = None;
    for (j, k) in known.iter().enumerate() {
        let Some(v) = *k else { continue };
        match before {
            Some((lo, u)) => {
                for (g, o) in out.iter_mut().enumerate().take(j).skip(lo + 1) {
                    let t = (g - lo) as f64 / (j - lo) as f64;
                    *o = (1.0 - t) * u + t * v;
                }
            }
            None => out[..j].iter_mut().for_each(|o| *o = v),
        }
        out[j] = v;
        before = Some((j, v));
    }
    if let Some((last, v)) = before {
        out[last + 1..].iter_mut().for_each(|o| *o = v);
    }
    out
}

/// The largest neighbour correlation `ar1_bridge` takes (dimensionless): at 1 its predictor's
/// denominator is 0; just under it, the predictor is the linear interpolation.
const MAX_BRIDGE_RHO: f64 = 1.0 - 1e-9;

/// The best linear predictor of each unknown value of `known` (`None`) under a stationary
/// AR(1) of neighbour correlation `rho` (clamped to 0 and `MAX_BRIDGE_RHO`), given the nearest
/// known values on either side, `u` `a` places before and `v` `b` places after:
/// `(ρ^a (1 − ρ^{2b}) u + ρ^b (1 − ρ^{2a}) v) / (1 − ρ^{2(a+b)})`, `ρ^a u` from one side
/// alone, 0 with none; a known value is itself.
pub(crate) fn ar1_bridge(known: &[Option<f64>], rho: f64) -> Vec<f64> {
    let rho = rho.clamp(0.0, MAX_BRIDGE_RHO);
    let pow = |d: usize| rho.powi(d as i32);
    let n = known.len();
    let mut after = vec![None; n];
    let mut next = None;
    for j in (0..n).rev() {
        if let Some(v) = known[j] {
            next = Some((j, v));
        }
        after[j] = next;
    }
    let mut before = None;
    (0..n)
        .map(|j| {
            if let Some(v) = known[j] {
                before = Some((j, v));
                return v;
            }
            match (before, after[j]) {
                (Some((l, r1)), Some((n, r2))) => {
                    let (d1, d2) = (j - l, n - j);
                    (pow(d1) * (1.0 - pow(2 * d2)) * r1 + pow(d2) * (1.0 - pow(2 * d1)) * r2)
                        / (1.0 - pow(2 * (d1 + d2)))
                }
                (Some((l, r1)), None) => pow(j - l) * r1,
                (None, Some((n, r2))) => pow(n - j) * r2,
                (None, None) => 0.0,
            }
        })
        .collect()
}

/// How `calibrate_noise` calibrates the noise on the block's own soundings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationParams {
    /// The share of the known soundings whose one-cell prediction the 95 % interval (1.96
    /// standard deviations) should hold.
    pub share: f64,
    /// Known soundings (and pseudo-hole soundings) pooled for one bin's quantile: the bin's
    /// own and its neighbours' across track, the window widened until it holds as many (or
    /// every bin). A bin of a 35-ping block has fewer than 35 soundings, whose 95 % quantile
    /// is one of its two largest.
    pub pool_cells: usize,
    /// Fewer known soundings in the whole block than this, and the noise is left as it is;
    /// fewer pseudo-hole soundings than this, and the holes' interval is.
    pub min_cells: usize,
    /// Scale the predictive variance in the holes by what puts `share` of the soundings of
    /// pseudo holes (the block's own holes inside the swath moved half a block along track
    /// onto known cells, filled from the rest) inside their interval (`calibrate_fill`).
    pub pseudo_holes: bool,
}

impl Default for CalibrationParams {
    fn default() -> Self {
        Self {
            share: 0.95,
            pool_cells: 200,
            min_cells: 20,
            pseudo_holes: true,
        }
    }
}

/// The conformal `share` quantile of `v` (sorted here): the `⌈share (n + 1)⌉`-th smallest, the
/// largest where that passes `n`, so that one more value from the same distribution falls at
/// or below it with probability at least `share`.
fn conformal_quantile(v: &mut [f64], share: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let at = ((share * (v.len() + 1) as f64).ceil() as usize).clamp(1, v.len());
    v[at - 1]
}

/// The noise variance per bin with which a held-out sounding falls inside its cell's 95 %
/// interval `share` of the time: each known sounding `y_k` is predicted as a one-cell hole is
/// filled, from the surface `z` on its known neighbours (the field's mean
/// `Σ w_e z_q / Σ w_e` and variance `1 / (κ Σ w_e) + Σ w_e var_q / Σ w_e`), and a bin's noise
/// is raised from `noise` to the least value that puts `share` of the soundings of its window
/// across track (`CalibrationParams::pool_cells`) within [`Z95`] standard deviations of their
/// prediction.
///
/// The noise the variogram or the low rank measures is the scatter about a fit that may
/// interpolate the soundings (a detail that follows the noise leaves a residual near zero),
/// and real residuals are heavy-tailed: both make the Gaussian interval of a held-out sounding
/// too narrow. The one-cell prediction is what the fill does in a hole, so its errors measure
/// what a held-out sounding's interval must hold; a quantile, not a mean square, so the few
/// gross errors the verdicts missed do not widen every interval.
#[allow(clippy::too_many_arguments)]
pub(crate) fn calibrate_noise(
    z: &[f64],
    y: &[f64],
    var: &[f64],
    known: &[bool],
    grid: Grid,
    per_bin: bool,
    params: &CalibrationParams,
    noise: &mut [f64],
) {
    let (m, i) = (grid.m, grid.i);
    assert!(z.len() == m * i && y.len() == m * i && var.len() == m * i && known.len() == m * i);
    assert!(noise.len() == i);
    let kappa = edge_precision(z, known, grid);
    // Per bin, each sounding's least noise variance that puts it inside its interval.
    let mut need: Vec<Vec<f64>> = vec![Vec::new(); i];
    for k in (0..m * i).filter(|&k| known[k]) {
        let (mut sw, mut sz, mut sv, mut count) = (0.0, 0.0, 0.0, 0usize);
        for (q, we) in grid.neighbours(k).filter(|&(q, _)| known[q]) {
            sw += we;
            sz += we * z[q];
            sv += we * var[q];
            count += 1;
        }
        if count < 2 || sw <= 0.0 {
            continue;
        }
        let v = 1.0 / (kappa * sw) + sv / sw;
        let e = y[k] - sz / sw;
        let n = (e / Z95).powi(2) - v;
        if n.is_finite() {
            need[k % i].push(n);
        }
    }
    let total: usize = need.iter().map(Vec::len).sum();
    if total < params.min_cells.max(1) {
        return;
    }
    // Pooled noise (`CleanParams::noise_per_bin` off) stays one value for every bin.
    let want = if per_bin {
        params.pool_cells.clamp(1, total)
    } else {
        total
    };
    let counts: Vec<usize> = need.iter().map(Vec::len).collect();
    let mut pool = Vec::new();
    for b in 0..i {
        pool.clear();
        pool.extend(
            need[pooling_window(&counts, b, want)]
                .iter()
                .flatten()
                .copied(),
        );
        let q = conformal_quantile(&mut pool, params.share);
        if q.is_finite() && q > noise[b] {
            noise[b] = q;
        }
    }
}

/// The narrowest window of bins around bin `b` whose `counts` sum to at least `want` (all the
/// bins where they do not): widened one bin to each side in turn, the other side alone at
/// the swath's edge.
fn pooling_window(counts: &[usize], b: usize, want: usize) -> std::ops::Range<usize> {
    let i = counts.len();
    let (mut lo, mut hi, mut count) = (b, b + 1, counts[b]);
    while count < want && (lo > 0 || hi < i) {
        if lo > 0 {
            lo -= 1;
            count += counts[lo];
        }
        if hi < i && count < want {
            count += counts[hi];
            hi += 1;
        }
    }
    lo..hi
}

/// The pseudo holes of `calibrate_fill` on an `m x i` grid: the cells not `known` moved half
/// the grid along track (cyclically), where they land on `targets`; none with fewer than two
/// pings.
pub(crate) fn pseudo_holes(known: &[bool], targets: &[bool], (m, i): (usize, usize)) -> Vec<bool> {
    assert!(known.len() == m * i && targets.len() == m * i);
    let mut pseudo = vec![false; m * i];
    if m < 2 {
        return pseudo;
    }
    let shift = m / 2;
    let moved = |k: usize| ((k / i + shift) % m) * i + k % i;
    for k in (0..m * i).filter(|&k| !known[k]) {
        let t = moved(k);
        pseudo[t] = targets[t];
    }
    pseudo
}

/// Whether each cell of the `m x i` grid lies inside its ping's swath: from its first
/// `observed` bin to its last (none for a ping without an observed cell).
pub(crate) fn inside_swath(observed: &[bool], (m, i): (usize, usize)) -> Vec<bool> {
    assert!(observed.len() == m * i);
    let mut inside = vec![false; m * i];
    for p in 0..m {
        let row = &observed[p * i..(p + 1) * i];
        if let (Some(a), Some(b)) = (row.iter().position(|&o| o), row.iter().rposition(|&o| o)) {
            inside[p * i + a..=p * i + b].fill(true);
        }
    }
    inside
}

/// The cells `calibrate_fill`'s pseudo holes do not copy (`pseudo_holes`' `known`): the
/// `known` cells, and those not `inside` their ping's swath (`inside_swath`). The cells beyond a ping's outermost soundings are its edge, whose runs of bins past
/// it (the outer beams a sonar did not get) are no hole's shape: copied, they would ask too
/// wide an interval of the holes inside.
pub(crate) fn not_copied(known: &[bool], inside: &[bool]) -> Vec<bool> {
    assert!(known.len() == inside.len());
    known.iter().zip(inside).map(|(&k, &s)| k || !s).collect()
}

/// Applies `calibrate_fill`'s factor per bin to the cells not `known` of a grid of `i` bins
/// (`observed`: with a sounding; `inside`: inside their ping's swath, `inside_swath`): multiplies
/// their fill's variance `var` by it, and returns each cell's factor on its bin's noise
/// (1 on a cell that is known). On a cell without a sounding inside its ping's swath (a hole
/// as the pseudo holes copy them) both parts take the factor; beyond the swath, where no
/// pseudo hole measured it, the factor is at least 1, so that an extrapolation is never
/// narrowed; on a cell with a sounding that is not known (an outlier's z, a feature's cell)
/// the noise keeps its factor of 1, since that sounding is judged against the noise of a real
/// sounding, and the fill's variance takes the factor.
pub(crate) fn scale_holes(
    var: &mut [f64],
    factor: &[f64],
    known: &[bool],
    observed: &[bool],
    inside: &[bool],
) -> Vec<f64> {
    let (n, i) = (var.len(), factor.len());
    assert!(known.len() == n && observed.len() == n && inside.len() == n);
    let mut noise_scale = vec![1.0; n];
    for k in (0..n).filter(|&k| !known[k]) {
        let c = factor[k % i];
        let c = if observed[k] || inside[k] {
            c
        } else {
            c.max(1.0)
        };
        if var[k].is_finite() {
            var[k] *= c;
        }
        if !observed[k] {
            noise_scale[k] = c;
        }
    }
    noise_scale
}

/// The factor per bin on the whole predictive variance `var + noise` of a hole (a cell not
/// `known`, its fill's variance `var` and its bin's `noise`) that puts `share` of pseudo-hole
/// soundings inside their cell's 95 % interval `Z95 sqrt(c (var + noise))`, from the pseudo
/// holes of the bin's window across track (`CalibrationParams::pool_cells`, as
/// `calibrate_noise` pools); `None` with fewer than `min_cells` pseudo-hole soundings in the
/// block. `scale_holes` applies them. Noise and roughness grow towards the swath's edge, and
/// one factor for the whole swath is too narrow there and too wide at nadir. The noise is
/// scaled too, not only the field's variance: `calibrate_noise` raised it to what a known
/// sounding predicted from its neighbours alone needs, which can be more than a hole's
/// sounding needs where the low rank predicts the hole better than the neighbours do.
///
/// The `pseudo` cells (`pseudo_holes`: the block's own holes inside the swath moved half a
/// block along track, where they land on soundings the verdicts accept) are filled as holes
/// from the known cells left (the field alone, as the low rank saw their soundings, and the
/// `texture` across track, `carry_texture`) and their soundings `y` are what the fill's
/// interval must hold there. The caller gives the surface `z` with the local detail refitted
/// without the pseudo cells' soundings, so that the cells around them have not followed them.
/// The field's variance `diag(L⁻¹) / κ` has the right shape across one hole but not the
/// right scale: `κ` comes from neighbour differences only, which a slope raises (too wide an
/// interval) and which real terrain's roughness at the holes' own scale exceeds (too narrow).
/// The pseudo holes have the real holes' shapes and sizes on the block's own terrain, so their
/// errors measure that scale, in either direction. A pseudo hole that runs into a real one is
/// larger than the hole it copies, so the factor errs high; leaving those out keeps the smaller
/// pseudo holes only, whose cells' small variances ask for a larger factor still. The targets
/// are the accepted soundings, not the fit's inliers: a sounding the fit found improbable but
/// the verdicts keep (off the surface by less than the order's tolerance) is one a held-out
/// sounding can be.
#[allow(clippy::too_many_arguments)]
pub(crate) fn calibrate_fill(
    z: &[f64],
    y: &[f64],
    var: &[f64],
    known: &[bool],
    pseudo: &[bool],
    grid: Grid,
    noise: &[f64],
    texture: Texture,
    params: &CalibrationParams,
) -> Option<Vec<f64>> {
    let (m, i) = (grid.m, grid.i);
    assert!(z.len() == m * i && y.len() == m * i && var.len() == m * i && known.len() == m * i);
    assert!(noise.len() == i && pseudo.len() == m * i);
    if m < 2 {
        return None;
    }
    let left: Vec<bool> = known.iter().zip(pseudo).map(|(&k, &p)| k && !p).collect();
    let mut zp = z.to_vec();
    let mut vp: Vec<f64> = (0..m * i)
        .map(|k| if pseudo[k] { f64::INFINITY } else { var[k] })
        .collect();
    fill(&mut zp, &mut vp, &left, m, i, grid.w);
    carry_texture(&mut zp, y, &left, (m, i), texture);
    // Per bin, each pseudo-hole sounding's least factor that puts it inside its interval.
    let mut need: Vec<Vec<f64>> = vec![Vec::new(); i];
    for k in (0..m * i).filter(|&k| pseudo[k] && vp[k].is_finite() && vp[k] > 0.0) {
        let c = ((y[k] - zp[k]) / Z95).powi(2) / (vp[k] + noise[k % i]);
        if c.is_finite() {
            need[k % i].push(c);
        }
    }
    let counts: Vec<usize> = need.iter().map(Vec::len).collect();
    let total: usize = counts.iter().sum();
    if total < params.min_cells.max(1) {
        return None;
    }
    let want = params.pool_cells.clamp(1, total);
    let mut pool = Vec::new();
    let factor: Vec<f64> = (0..i)
        .map(|b| {
            pool.clear();
            pool.extend(
                need[pooling_window(&counts, b, want)]
                    .iter()
                    .flatten()
                    .copied(),
            );
            conformal_quantile(&mut pool, params.share).max(0.0)
        })
        .collect();
    Some(factor)
}

/// The storage of a symmetric band matrix of half-bandwidth `b`: row `r` holds its entries
/// from column `r - b` to `r`, `b + 1` of them.
#[derive(Debug, Clone, Copy)]
struct Band {
    b: usize,
}

impl Band {
    fn width(self) -> usize {
        self.b + 1
    }

    /// The index of entry `(r, c)`, `c <= r <= c + b`.
    fn at(self, r: usize, c: usize) -> usize {
        r * self.width() + c + self.b - r
    }
}

/// Buffers of one hole's solve, reused from hole to hole.
#[derive(Default)]
struct Work {
    /// Position of a grid cell in the hole's ordering (`usize::MAX` outside the hole).
    pos: Vec<usize>,
    /// Band storage of the factor and of the inverse: row `r`, column `c ∈ [r − b, r]` at
    /// `r (b + 1) + c + b − r`.
    l: Vec<f64>,
    inv: Vec<f64>,
    rhs: Vec<f64>,
    rhs_var: Vec<f64>,
}

impl Work {
    /// Solves one hole (its `cells`) in place. Returns `false` (and changes nothing) for a
    /// hole too large for [`MAX_HOLE_WORK`].
    fn solve(
        &mut self,
        cells: &[usize],
        z: &mut [f64],
        var: &mut [f64],
        known: &[bool],
        grid: Grid,
        kappa: f64,
    ) -> bool {
        if self.pos.len() != z.len() {
            self.pos = vec![usize::MAX; z.len()];
        }
        let (order, b) = self.order(cells, grid);
        let n = order.len();
        if n.saturating_mul(b.saturating_mul(b).max(1)) > MAX_HOLE_WORK {
            return false;
        }
        let band = Band { b };
        self.assemble(&order, band, z, var, known, grid);
        self.factor(n, band);
        self.substitute(n, band);
        self.takahashi(n, band);
        for (r, &k) in order.iter().enumerate() {
            let zh = self.rhs[r];
            let vh = self.inv[band.at(r, r)].max(0.0) / kappa + self.rhs_var[r].max(0.0);
            (z[k], var[k]) = weigh((z[k], var[k]), (zh, vh));
            self.pos[k] = usize::MAX;
        }
        true
    }

    /// The hole's cells ping-major (the grid's own order) or bin-major, whichever has the
    /// smaller band, and that bandwidth.
    fn order(&mut self, cells: &[usize], grid: Grid) -> (Vec<usize>, usize) {
        let i = grid.i;
        let mut ping_major = cells.to_vec();
        ping_major.sort_unstable();
        let mut bin_major = cells.to_vec();
        bin_major.sort_unstable_by_key(|&k| (k % i, k / i));
        let (bw_p, bw_b) = (
            self.bandwidth(&ping_major, grid),
            self.bandwidth(&bin_major, grid),
        );
        if bw_p <= bw_b {
            (ping_major, bw_p)
        } else {
            (bin_major, bw_b)
        }
    }

    /// `L_hh` in band storage and the right-hand sides (the known neighbours' values and
    /// variances); leaves each hole cell's position in `pos`.
    fn assemble(
        &mut self,
        order: &[usize],
        band: Band,
        z: &[f64],
        var: &[f64],
        known: &[bool],
        grid: Grid,
    ) {
        let n = order.len();
        for (r, &k) in order.iter().enumerate() {
            self.pos[k] = r;
        }
        self.l.clear();
        self.l.resize(n * band.width(), 0.0);
        self.rhs.clear();
        self.rhs.resize(n, 0.0);
        self.rhs_var.clear();
        self.rhs_var.resize(n, 0.0);
        for (r, &k) in order.iter().enumerate() {
            for (q, we) in grid.neighbours(k) {
                self.l[band.at(r, r)] += we;
                if known[q] {
                    self.rhs[r] += we * z[q];
                    self.rhs_var[r] += we * var[q];
                } else {
                    let c = self.pos[q];
                    if c < r {
                        self.l[band.at(r, c)] = -we;
                    }
                }
            }
        }
    }

    /// Band Cholesky of `L_hh` in place, row by row.
    fn factor(&mut self, n: usize, band: Band) {
        let b = band.b;
        for r in 0..n {
            for c in r.saturating_sub(b)..=r {
                let lo = r.saturating_sub(b).max(c.saturating_sub(b));
                let mut s = self.l[band.at(r, c)];
                for k in lo..c {
                    s -= self.l[band.at(r, k)] * self.l[band.at(c, k)];
                }
                self.l[band.at(r, c)] = if c == r {
                    // Positive: L_hh is diagonally dominant, strictly on the hole's border.
                    s.max(f64::MIN_POSITIVE).sqrt()
                } else {
                    s / self.l[band.at(c, c)]
                };
            }
        }
    }

    /// The mean and the carried-in variance: two solves with the factor, in place.
    fn substitute(&mut self, n: usize, band: Band) {
        let b = band.b;
        for v in [&mut self.rhs, &mut self.rhs_var] {
            for r in 0..n {
                let lo = r.saturating_sub(b);
                let s: f64 = (lo..r)
                    .zip(&v[lo..r])
                    .map(|(c, vc)| self.l[band.at(r, c)] * vc)
                    .sum();
                v[r] = (v[r] - s) / self.l[band.at(r, r)];
            }
            for r in (0..n).rev() {
                let hi = (r + b + 1).min(n);
                let s: f64 = (r + 1..hi)
                    .zip(&v[r + 1..hi])
                    .map(|(q, vq)| self.l[band.at(q, r)] * vq)
                    .sum();
                v[r] = (v[r] - s) / self.l[band.at(r, r)];
            }
        }
    }

    /// The band of `L_hh⁻¹` by Takahashi's recursion: for j from the last, Σ_ij (i in the
    /// band below j) then Σ_jj, from the factor's column j and the entries of Σ below and
    /// right of j.
    fn takahashi(&mut self, n: usize, band: Band) {
        let b = band.b;
        self.inv.clear();
        self.inv.resize(n * band.width(), 0.0);
        for j in (0..n).rev() {
            let hi = (j + b + 1).min(n);
            let ljj = self.l[band.at(j, j)];
            for r in (j + 1..hi).rev() {
                let mut s = 0.0;
                for k in j + 1..hi {
                    let sik = if r >= k {
                        self.inv[band.at(r, k)]
                    } else {
                        self.inv[band.at(k, r)]
                    };
                    s += self.l[band.at(k, j)] * sik;
                }
                self.inv[band.at(r, j)] = -s / ljj;
            }
            let mut s = 0.0;
            for k in j + 1..hi {
                s += self.l[band.at(k, j)] * self.inv[band.at(k, j)];
            }
            self.inv[band.at(j, j)] = (1.0 / ljj - s) / ljj;
        }
    }

    /// The bandwidth of `order`: the largest distance in it between two neighbouring cells.
    fn bandwidth(&mut self, order: &[usize], grid: Grid) -> usize {
        for (r, &k) in order.iter().enumerate() {
            self.pos[k] = r;
        }
        let mut b = 0;
        for (r, &k) in order.iter().enumerate() {
            for (q, _) in grid.neighbours(k) {
                let c = self.pos[q];
                if c != usize::MAX {
                    b = b.max(r.abs_diff(c));
                }
            }
        }
        for &k in order {
            self.pos[k] = usize::MAX;
        }
        b
    }
}

/// The median distance between neighbouring observed cells' horizontal positions (`x`, `y`:
/// `m x i` each): `[along track (between pings), across track (between bins)]`, NaN for a
/// direction with no pair of observed neighbours.
pub(crate) fn cell_spacing(x: &[f64], y: &[f64], mask: &[bool], m: usize, i: usize) -> [f64; 2] {
    let mut h = [0.0; 2];
    for (dir, (step, count)) in [(i, m.saturating_sub(1) * i), (1, m * i)]
        .into_iter()
        .enumerate()
    {
        let mut d: Vec<f64> = (0..count)
            .filter(|&k| dir == 0 || (k % i) + 1 < i)
            .filter(|&k| mask[k] && mask[k + step])
            .map(|k| (x[k + step] - x[k]).hypot(y[k + step] - y[k]))
            .filter(|v| v.is_finite())
            .collect();
        h[dir] = if d.is_empty() {
            f64::NAN
        } else {
            let mid = d.len() / 2;
            *d.select_nth_unstable_by(mid, f64::total_cmp).1
        };
    }
    h
}

/// The weights `1 / h²` of an along-track and an across-track edge, from the cells' spacing
/// (`cell_spacing`), scaled so that the larger is 1. A direction with no pair of observed
/// neighbours weighs 1.
#[cfg(test)]
fn edge_weights(x: &[f64], y: &[f64], mask: &[bool], m: usize, i: usize) -> [f64; 2] {
    spacing_weights(cell_spacing(x, y, mask, m, i))
}

/// `edge_weights` of a spacing `h` measured already (`cell_spacing`).
pub(crate) fn spacing_weights(h: [f64; 2]) -> [f64; 2] {
    let w = h.map(|h| {
        if h.is_finite() && h > 0.0 {
            1.0 / (h * h)
        } else {
            f64::NAN
        }
    });
    let w_max = w
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    if w_max <= 0.0 {
        return [1.0, 1.0];
    }
    w.map(|v| if v.is_finite() { v / w_max } else { 1.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense inverse of the weighted Laplacian restricted to `cells` (Gauss-Jordan).
    fn dense_inverse_diag(cells: &[usize], m: usize, i: usize, w: [f64; 2]) -> Vec<f64> {
        let n = cells.len();
        let mut a = vec![0.0; n * n];
        for (r, &k) in cells.iter().enumerate() {
            for (q, we) in (Grid { m, i, w }).neighbours(k) {
                a[r * n + r] += we;
                if let Some(c) = cells.iter().position(|&v| v == q) {
                    a[r * n + c] -= we;
                }
            }
        }
        let mut inv = vec![0.0; n * n];
        for r in 0..n {
            inv[r * n + r] = 1.0;
        }
        for p in 0..n {
            let d = a[p * n + p];
            for c in 0..n {
                a[p * n + c] /= d;
                inv[p * n + c] /= d;
            }
            for r in 0..n {
                if r != p {
                    let f = a[r * n + p];
                    for c in 0..n {
                        a[r * n + c] -= f * a[p * n + c];
                        inv[r * n + c] -= f * inv[p * n + c];
                    }
                }
            }
        }
        (0..n).map(|r| inv[r * n + r]).collect()
    }

    /// Variance 0 on known cells, infinite on the others: the low rank knows nothing there.
    fn unknown_infinite(known: &[bool]) -> Vec<f64> {
        known
            .iter()
            .map(|&k| if k { 0.0 } else { f64::INFINITY })
            .collect()
    }

    #[test]
    fn gaps_are_filled_linearly_between_known_values_and_flat_beyond() {
        assert_eq!(fill_gaps(&[None, None]), vec![0.0, 0.0]);
        assert_eq!(fill_gaps(&[None, Some(2.0), None]), vec![2.0, 2.0, 2.0]);
        let known = [None, Some(1.0), None, None, Some(4.0), Some(-1.0), None];
        assert_eq!(fill_gaps(&known), vec![1.0, 1.0, 2.0, 3.0, 4.0, -1.0, -1.0]);
    }

    proptest::proptest! {
        /// Known values on a line, the others gaps: the line comes back between the first and
        /// the last known, and their values beyond.
        #[test]
        fn filled_gaps_of_a_line_are_the_line(
            a in -10.0f64..10.0,
            b in -3.0f64..3.0,
            known in proptest::collection::vec(proptest::bool::ANY, 1..40),
        ) {
            let line = |j: usize| a + b * j as f64;
            let input: Vec<Option<f64>> =
                known.iter().enumerate().map(|(j, &k)| k.then(|| line(j))).collect();
            let out = fill_gaps(&input);
            let at: Vec<usize> = (0..known.len()).filter(|&j| known[j]).collect();
            for (j, v) in out.iter().enumerate() {
                let want = match (at.first(), at.last()) {
                    (Some(&f), Some(&l)) => line(j.clamp(f, l)),
                    _ => 0.0,
                };
                proptest::prop_assert!((v - want).abs() < 1e-9, "{j}: {v} against {want}");
            }
        }
    }

    #[test]
    fn the_bridge_is_the_ar1_expectation_between_known_values() {
        let known = [Some(1.0), None, Some(3.0), None, None];
        // rho near 1: linear between the two known, flat beyond.
        let near_one = ar1_bridge(&known, 1.0);
        for (v, want) in near_one.iter().zip([1.0, 2.0, 3.0, 3.0, 3.0]) {
            assert!((v - want).abs() < 1e-6, "{near_one:?}");
        }
        // rho 0.5: the middle is (1 + 3) 0.5 (1 - 0.25) / (1 - 0.0625) = (1 + 3) 0.5 / 1.25 =
        // 1.6; beyond the last, 3 x 0.5^d.
        let half = ar1_bridge(&known, 0.5);
        for (v, want) in half.iter().zip([1.0, 1.6, 3.0, 1.5, 0.75]) {
            assert!((v - want).abs() < 1e-12, "{half:?}");
        }
        assert_eq!(ar1_bridge(&known, 0.0), vec![1.0, 0.0, 3.0, 0.0, 0.0]);
        assert_eq!(ar1_bridge(&[None, None], 0.9), vec![0.0, 0.0]);
    }

    #[test]
    fn the_neighbour_correlation_counts_pairs_of_a_row_only() {
        let p = TextureParams::default();
        assert_eq!(
            neighbour_correlation(&[Some(1.0), None, Some(1.0)], 3, &p),
            0.0
        );
        // Alike neighbours: 1, capped.
        let alike = [Some(1.0), Some(1.0), Some(1.0)];
        assert_eq!(neighbour_correlation(&alike, 3, &p), p.max_correlation);
        // Rows of one: no pair.
        assert_eq!(neighbour_correlation(&alike, 1, &p), 0.0);
        // Rows of two: only the pairs inside a row count, (1, 1) and (-1, -1).
        let steps = [Some(1.0), Some(1.0), Some(-1.0), Some(-1.0)];
        assert_eq!(neighbour_correlation(&steps, 2, &p), p.max_correlation);
        // One row of four: the pair across the step counts too, (2 - 1) / 3.
        assert!((neighbour_correlation(&steps, 4, &p) - 1.0 / 3.0).abs() < 1e-12);
        // Alternating: negative, so 0.
        let alternating = [Some(1.0), Some(-1.0), Some(1.0), Some(-1.0)];
        assert_eq!(neighbour_correlation(&alternating, 4, &p), 0.0);
    }

    proptest::proptest! {
        /// The bridge keeps every known value, and its unknown ones are at most the larger in
        /// magnitude of the nearest known values on either side (a weighted sum of the two
        /// with weights in [0, 1] that sum to at most 1), for any `rho` in [0, 1).
        #[test]
        fn the_bridge_keeps_the_known_and_shrinks_towards_zero(
            rho in 0.0f64..0.999,
            values in proptest::collection::vec(proptest::option::of(-5.0f64..5.0), 1..40),
        ) {
            let out = ar1_bridge(&values, rho);
            // The nearest known value before and after place `j`, in magnitude (0: none).
            let before = |j: usize| values[..j].iter().rev().find_map(|v| *v).map_or(0.0, f64::abs);
            let after = |j: usize| values[j + 1..].iter().find_map(|v| *v).map_or(0.0, f64::abs);
            for (j, (v, k)) in out.iter().zip(&values).enumerate() {
                match k {
                    Some(k) => proptest::prop_assert_eq!(v, k),
                    None => {
                        let bound = before(j).max(after(j));
                        proptest::prop_assert!(v.abs() <= bound + 1e-9, "{}: {} > {}", j, v, bound);
                    }
                }
            }
        }

    }

    /// On a plane with Gaussian noise, soundings fitted exactly (an interpolating surface,
    /// residual 0, a noise estimate near 0): each bin's noise is raised to what puts 95 % of
    /// its one-cell predictions inside their interval, never lowered; with more noise in half
    /// the bins, more there.
    #[test]
    fn the_noise_is_raised_to_what_held_out_soundings_need() {
        let (m, i) = (400, 8);
        let mut state = 7u64;
        let mut normal = || {
            // Box-Muller on a small LCG: the test needs no random crate.
            let mut u = || {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let known = vec![true; m * i];
        let var = vec![0.0; m * i];
        let plane = |k: usize| 0.01 * (k / i) as f64 + 0.02 * (k % i) as f64;
        let y: Vec<f64> = (0..m * i).map(|k| plane(k) + 0.05 * normal()).collect();
        let mut noise = vec![1e-8; i];
        noise[0] = 1.0;
        calibrate_noise(
            &y,
            &y,
            &var,
            &known,
            Grid {
                m,
                i,
                w: [1.0, 1.0],
            },
            true,
            &CalibrationParams::default(),
            &mut noise,
        );
        assert_eq!(noise[0], 1.0, "never lowered");
        // Each bin's one-cell predictions (with both neighbours across: the inner bins) fall
        // inside 1.96 sigmas at least 95 % of the time, and no more where the noise was raised
        // (the cells of the first and last ping, with three neighbours, count in the quantile).
        let kappa = edge_precision(
            &y,
            &known,
            Grid {
                m,
                i,
                w: [1.0, 1.0],
            },
        );
        for (b, &v) in noise.iter().enumerate().skip(1).take(i - 2) {
            let inside = (1..m - 1)
                .map(|p| p * i + b)
                .filter(|&k| {
                    let mean = (y[k - i] + y[k + i] + y[k - 1] + y[k + 1]) / 4.0;
                    (y[k] - mean).abs() <= Z95 * (1.0 / (4.0 * kappa) + v).sqrt()
                })
                .count() as f64
                / (m - 2) as f64;
            let raised = v > 1e-8;
            assert!(
                inside >= 0.94 && (!raised || inside <= 0.96),
                "bin {b}: {inside}"
            );
        }
        let y: Vec<f64> = (0..m * i)
            .map(|k| plane(k) + if k % i >= 4 { 0.1 } else { 0.02 } * normal())
            .collect();
        let mut noise = vec![1e-8; i];
        calibrate_noise(
            &y,
            &y,
            &var,
            &known,
            Grid {
                m,
                i,
                w: [1.0, 1.0],
            },
            true,
            &CalibrationParams::default(),
            &mut noise,
        );
        assert!(noise[6] > 10.0 * noise[2], "{noise:?}");
    }

    /// A short block (24 pings: each bin has too few soundings for a 95 % quantile of its own)
    /// of even noise: with every bin's noise from a window of about `pool_cells` soundings the
    /// block's one-cell predictions are inside their interval 95-97 % of the time; with each
    /// bin's quantile from its own 24, its largest need sets it and nearly all are inside.
    #[test]
    fn a_short_block_pools_its_bins_across_track() {
        let (m, i) = (24, 60);
        let mut state = 11u64;
        let mut u = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let y: Vec<f64> = (0..m * i)
            .map(|_| {
                let (a, b) = (u(), u());
                0.05 * (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
            })
            .collect();
        let known = vec![true; m * i];
        let var = vec![0.0; m * i];
        let grid = Grid {
            m,
            i,
            w: [1.0, 1.0],
        };
        let kappa = edge_precision(&y, &known, grid);
        let share_inside = |pool_cells: usize| {
            let mut noise = vec![1e-8; i];
            let params = CalibrationParams {
                pool_cells,
                ..CalibrationParams::default()
            };
            calibrate_noise(&y, &y, &var, &known, grid, true, &params, &mut noise);
            let inside = (0..m * i)
                .filter(|&k| {
                    let nbrs: Vec<usize> = grid.neighbours(k).map(|(q, _)| q).collect();
                    let mean = nbrs.iter().map(|&q| y[q]).sum::<f64>() / nbrs.len() as f64;
                    let sd = (1.0 / (kappa * nbrs.len() as f64) + noise[k % i]).sqrt();
                    (y[k] - mean).abs() <= Z95 * sd
                })
                .count();
            inside as f64 / (m * i) as f64
        };
        let (pooled, alone) = (
            share_inside(CalibrationParams::default().pool_cells),
            share_inside(1),
        );
        assert!(
            (0.95..0.97).contains(&pooled),
            "pooled across track: {pooled}"
        );
        assert!(
            alone > 0.99,
            "each bin alone, from its largest need: {alone}"
        );
    }

    #[test]
    fn the_conformal_quantile_holds_one_more_value() {
        let mut v: Vec<f64> = (1..=19).map(f64::from).collect();
        // ⌈0.95 x 20⌉ = 19: the largest of 19.
        assert_eq!(conformal_quantile(&mut v, 0.95), 19.0);
        let mut v: Vec<f64> = (1..=99).rev().map(f64::from).collect();
        assert_eq!(conformal_quantile(&mut v, 0.95), 95.0);
        assert_eq!(conformal_quantile(&mut [3.0], 0.95), 3.0);
    }

    #[test]
    fn the_low_rank_and_the_field_are_weighed_by_their_variances() {
        let (m, i) = (5, 5);
        let mut known = vec![true; m * i];
        known[12] = false;
        let z0: Vec<f64> = (0..m * i).map(|k| (k % 3) as f64).collect();
        // The field alone: the centre from its four neighbours.
        let (mut z, mut var) = (z0.clone(), unknown_infinite(&known));
        fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        let (zh, vh) = (z[12], var[12]);
        assert!((zh - (z0[7] + z0[17] + z0[11] + z0[13]) / 4.0).abs() < 1e-12);
        assert!(vh > 0.0 && vh.is_finite());
        // A low-rank estimate as sure as the field: the mean halfway, the field's variance.
        let (mut z, mut var) = (z0.clone(), unknown_infinite(&known));
        (z[12], var[12]) = (zh + 1.0, vh);
        fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        assert!((z[12] - (zh + 0.5)).abs() < 1e-12 && (var[12] - vh).abs() < 1e-12);
        // A certain low-rank estimate within the field's spread wins the mean, not the variance.
        let near = 2.0 * vh.sqrt();
        let (mut z, mut var) = (z0.clone(), unknown_infinite(&known));
        (z[12], var[12]) = (zh + near, 0.0);
        fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        assert_eq!((z[12], var[12]), (zh + near, vh));
        // One farther than 4 sigmas of the two together from the field's (a low rank that
        // followed a school) is wrong there: the field's alone.
        let (mut z, mut var) = (z0.clone(), unknown_infinite(&known));
        (z[12], var[12]) = (zh + 5.0 * vh.sqrt(), vh / 100.0);
        fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        assert!((z[12] - zh).abs() < 1e-12 && (var[12] - vh).abs() < 1e-12);
    }

    #[test]
    fn a_plane_is_filled_exactly_and_known_cells_are_left() {
        let (m, i) = (20, 30);
        let w = [0.25, 1.0];
        // A plane in metres: pings 2 m apart, bins 1 m (w = 1 / h² scaled to the larger).
        let plane = |k: usize| 3.0 + 0.1 * 2.0 * (k / i) as f64 - 0.05 * (k % i) as f64;
        let mut known = vec![true; m * i];
        for p in 4..12 {
            for b in 5..14 {
                known[p * i + b] = false;
            }
        }
        for b in 3..27 {
            known[17 * i + b] = false; // most of a ping
        }
        known[10 * i + 25] = false; // one cell
        let mut z: Vec<f64> = (0..m * i)
            .map(|k| if known[k] { plane(k) } else { 99.0 })
            .collect();
        let mut var = unknown_infinite(&known);
        let r = fill(&mut z, &mut var, &known, m, i, w);
        assert_eq!((r.holes, r.cells, r.skipped), (3, 72 + 24 + 1, 0));
        for k in 0..m * i {
            assert!(
                (z[k] - plane(k)).abs() < 1e-9,
                "cell {k}: {} vs {}",
                z[k],
                plane(k)
            );
            assert_eq!(var[k] == 0.0, known[k], "cell {k}: variance {}", var[k]);
        }
    }

    #[test]
    fn the_variance_is_the_exact_inverse_diagonal() {
        let (m, i) = (9, 11);
        let w = [1.0, 0.4];
        let mut known = vec![true; m * i];
        // An irregular hole, so that the band has gaps.
        let hole = [
            (1, 2),
            (1, 3),
            (2, 2),
            (2, 3),
            (2, 4),
            (2, 5),
            (3, 5),
            (4, 5),
            (4, 6),
            (5, 6),
            (5, 7),
            (6, 3),
            (6, 4),
            (6, 5),
            (6, 6),
        ];
        let cells: Vec<usize> = hole.iter().map(|&(p, b)| p * i + b).collect();
        for &k in &cells {
            known[k] = false;
        }
        let mut z: Vec<f64> = (0..m * i).map(|k| ((k * 37) % 11) as f64 * 0.1).collect();
        let mut var = unknown_infinite(&known);
        let r = fill(&mut z, &mut var, &known, m, i, w);
        assert_eq!(r.holes, 1);
        let mut sorted = cells.clone();
        sorted.sort_unstable();
        let diag = dense_inverse_diag(&sorted, m, i, w);
        for (k, d) in sorted.iter().zip(diag) {
            let want = d / r.kappa;
            assert!(
                (var[*k] - want).abs() < 1e-9 * want.max(1.0),
                "cell {k}: {} vs {want}",
                var[*k]
            );
        }
        // The surface's values are inside the range of its surroundings (a maximum principle).
        let (lo, hi) = (0..m * i)
            .filter(|&k| known[k])
            .fold((f64::MAX, f64::MIN), |(a, b), k| (a.min(z[k]), b.max(z[k])));
        assert!(cells.iter().all(|&k| z[k] >= lo && z[k] <= hi));
    }

    #[test]
    fn the_variance_grows_into_a_hole_and_carries_the_border_in() {
        let (m, i) = (30, 30);
        let mut known = vec![true; m * i];
        for p in 5..25 {
            for b in 5..25 {
                known[p * i + b] = false;
            }
        }
        let mut z: Vec<f64> = (0..m * i).map(|k| (k % 7) as f64 * 0.01).collect();
        let mut var = unknown_infinite(&known);
        fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        let v = |p: usize, b: usize| var[p * i + b];
        assert!(v(5, 5) < v(8, 8) && v(8, 8) < v(12, 12) && v(12, 12) < v(15, 15));
        // Known cells with variance 1 carry at most 1 into the hole, with the prior's on top.
        let before = var.clone();
        let mut var1: Vec<f64> = known
            .iter()
            .map(|&k| if k { 1.0 } else { f64::INFINITY })
            .collect();
        fill(&mut z, &mut var1, &known, m, i, [1.0, 1.0]);
        for k in (0..m * i).filter(|&k| !known[k]) {
            assert!((var1[k] - before[k] - 1.0).abs() < 1e-9, "cell {k}");
        }
    }

    #[test]
    fn a_hole_on_the_border_is_filled_and_grows_uncertain_towards_it() {
        let (m, i) = (12, 20);
        let mut known = vec![true; m * i];
        // The outer 6 bins of pings 3-8: a dropout at the swath's edge.
        for p in 3..9 {
            for b in 14..20 {
                known[p * i + b] = false;
            }
        }
        let mut z: Vec<f64> = (0..m * i).map(|k| 0.1 * (k % i) as f64).collect();
        let mut var = unknown_infinite(&known);
        let r = fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        assert_eq!((r.holes, r.cells, r.skipped), (1, 36, 0));
        let v = |b: usize| var[5 * i + b];
        assert!(
            v(14) < v(16) && v(16) < v(19),
            "{} {} {}",
            v(14),
            v(16),
            v(19)
        );
        for k in 0..m * i {
            assert!(z[k].is_finite() && var[k].is_finite());
            if known[k] {
                assert_eq!((z[k], var[k]), (0.1 * (k % i) as f64, 0.0));
            } else {
                // Between the known values around it (a maximum principle).
                assert!(z[k] >= 0.0 && z[k] <= 1.9, "cell {k}: {}", z[k]);
            }
        }
    }

    #[test]
    fn a_hole_too_large_to_solve_keeps_the_low_rank() {
        let (m, i) = (100, 100);
        let mut known = vec![true; m * i];
        for p in 2..98 {
            for b in 2..98 {
                known[p * i + b] = false;
            }
        }
        let z0: Vec<f64> = (0..m * i).map(|k| k as f64).collect();
        let (mut z, mut var) = (z0.clone(), vec![0.25; m * i]);
        let r = fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
        assert_eq!((r.holes, r.cells, r.skipped), (1, 0, 1));
        assert_eq!(z, z0);
        assert!(var.iter().all(|&v| v == 0.25));
    }

    #[test]
    fn nothing_to_fill_or_nothing_to_fill_from_changes_nothing() {
        let (m, i) = (4, 5);
        for known in [vec![true; m * i], vec![false; m * i]] {
            let mut z: Vec<f64> = (0..m * i).map(|k| k as f64).collect();
            let mut var = vec![0.5; m * i];
            let r = fill(&mut z, &mut var, &known, m, i, [1.0, 1.0]);
            assert_eq!(r.holes, 0);
            assert!(z.iter().enumerate().all(|(k, &v)| v == k as f64));
            assert!(var.iter().all(|&v| v == 0.5));
        }
    }

    #[test]
    fn weights_follow_the_cell_spacing() {
        let (m, i) = (6, 8);
        // Pings 3 m apart, bins 1 m.
        let x: Vec<f64> = (0..m * i).map(|k| (k % i) as f64).collect();
        let y: Vec<f64> = (0..m * i).map(|k| 3.0 * (k / i) as f64).collect();
        let mask = vec![true; m * i];
        let w = edge_weights(&x, &y, &mask, m, i);
        assert!(
            (w[0] - 1.0 / 9.0).abs() < 1e-12 && (w[1] - 1.0).abs() < 1e-12,
            "{w:?}"
        );
        assert_eq!(edge_weights(&x, &y, &vec![false; m * i], m, i), [1.0, 1.0]);
    }

    /// The holes' share of their soundings inside the 95 % interval before and after
    /// `calibrate_fill`, after it in the outer sixths of the swath and in its middle two
    /// thirds, and its factors per bin.
    struct PseudoCase {
        before: f64,
        after: f64,
        after_outer: f64,
        after_middle: f64,
        factors: Vec<f64>,
    }

    /// A block of `m x i` cells with seeded block holes (3 pings x 6 bins, 15 % of the cells),
    /// each filled from the `surface` around it, with the noise `noise_var`, calibrated with
    /// `params` against its soundings `y`.
    fn pseudo_hole_case(
        surface: &[f64],
        y: &[f64],
        (m, i): (usize, usize),
        noise_var: f64,
        params: &CalibrationParams,
    ) -> PseudoCase {
        use rand::{RngExt, SeedableRng, rngs::StdRng};
        let mut rng = StdRng::seed_from_u64(5);
        let mut known = vec![true; m * i];
        while known.iter().filter(|&&k| !k).count() < m * i * 15 / 100 {
            let (p0, b0) = (rng.random_range(0..m - 3), rng.random_range(0..i - 6));
            for k in (p0..p0 + 3).flat_map(|p| (b0..b0 + 6).map(move |b| p * i + b)) {
                known[k] = false;
            }
        }
        let grid = Grid {
            m,
            i,
            w: [1.0, 1.0],
        };
        let mut z: Vec<f64> = (0..m * i)
            .map(|k| if known[k] { surface[k] } else { 0.0 })
            .collect();
        let mut var: Vec<f64> = known
            .iter()
            .map(|&k| if k { 0.0 } else { f64::INFINITY })
            .collect();
        fill(&mut z, &mut var, &known, m, i, grid.w);
        let noise = vec![noise_var; i];
        let outer = |b: usize| ((b as f64 + 0.5) / i as f64 - 0.5).abs() > 1.0 / 3.0;
        // The share of the holes' soundings inside their interval, the noise of a hole in bin
        // `b` scaled by `noise_scale(b)`.
        let inside =
            |var: &[f64], noise_scale: &dyn Fn(usize) -> f64, place: &dyn Fn(usize) -> bool| {
                let holes: Vec<usize> = (0..m * i).filter(|&k| !known[k] && place(k % i)).collect();
                let hit = holes
                    .iter()
                    .filter(|&&k| {
                        let v = var[k] + noise_var * noise_scale(k % i);
                        (y[k] - z[k]).abs() <= Z95 * v.sqrt()
                    })
                    .count();
                hit as f64 / holes.len() as f64
            };
        let before = inside(&var, &|_| 1.0, &|_| true);
        let pseudo = pseudo_holes(&known, &known, (m, i));
        let factors = calibrate_fill(
            &z,
            y,
            &var,
            &known,
            &pseudo,
            grid,
            &noise,
            Texture::default(),
            params,
        )
        .expect("enough pseudo-hole soundings");
        // The factor is on the whole interval, the fill's variance and the noise alike.
        for k in (0..m * i).filter(|&k| !known[k]) {
            var[k] *= factors[k % i];
        }
        let scale = |b: usize| factors[b];
        let after = inside(&var, &scale, &|_| true);
        let after_outer = inside(&var, &scale, &outer);
        let after_middle = inside(&var, &scale, &|b| !outer(b));
        PseudoCase {
            before,
            after,
            after_outer,
            after_middle,
            factors,
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 512,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed),
            ..proptest::prelude::ProptestConfig::default()
        })]

        /// The window holds its bin, holds `want` wherever the bins together do (every bin
        /// where they do not), and is as wide on each side of its bin, give or take one,
        /// unless it reached the swath's edge.
        #[test]
        fn the_pooling_window_holds_its_bin_and_what_is_wanted(
            counts in proptest::collection::vec(0usize..20, 1..60),
            at in 0.0f64..1.0,
            want in 1usize..300,
        ) {
            let b = ((at * counts.len() as f64) as usize).min(counts.len() - 1);
            let r = pooling_window(&counts, b, want);
            let total: usize = counts.iter().sum();
            let held: usize = counts[r.clone()].iter().sum();
            proptest::prop_assert!(r.contains(&b));
            if total >= want {
                proptest::prop_assert!(held >= want, "{r:?} holds {held} < {want}");
            } else {
                proptest::prop_assert_eq!(r.clone(), 0..counts.len());
            }
            let (left, right) = (b - r.start, r.end - 1 - b);
            let at_edge = r.start == 0 || r.end == counts.len();
            proptest::prop_assert!(at_edge || left.abs_diff(right) <= 1, "{r:?} around {b}");
        }
    }

    /// The mean of `v` over the 3 x 3 cells around cell `k` of an `m x i` grid (clamped at its
    /// sides): a texture correlated over a few cells.
    fn mean_3x3(v: &[f64], (m, i): (usize, usize), k: usize) -> f64 {
        let (p, b) = ((k / i) as isize, (k % i) as isize);
        let mut sum = 0.0;
        for (dp, db) in (-1..=1).flat_map(|dp| (-1..=1).map(move |db| (dp, db))) {
            let (q, c) = (
                (p + dp).clamp(0, m as isize - 1),
                (b + db).clamp(0, i as isize - 1),
            );
            sum += v[q as usize * i + c as usize];
        }
        sum / 9.0
    }

    /// A gentle surface of an `m x i` grid: a slight slope along track and a swell across.
    fn gentle_surface((m, i): (usize, usize)) -> Vec<f64> {
        (0..m * i)
            .map(|k| 0.002 * (k / i) as f64 + 0.05 * (0.2 * (k % i) as f64).sin())
            .collect()
    }

    /// The median of `v`.
    fn median(mut v: Vec<f64>) -> f64 {
        crate::stats::median_in_place(&mut v)
    }

    /// Noise given five times too wide (as `calibrate_noise` can raise it, from soundings
    /// predicted by their neighbours alone, beyond what a hole's sounding needs): the
    /// pseudo holes narrow the holes' whole interval, noise included, from nearly all the
    /// soundings inside to 93-98.5 % of them.
    #[test]
    fn pseudo_holes_narrow_an_interval_the_noise_makes_too_wide() {
        use rand::{SeedableRng, rngs::StdRng};
        use rand_distr::{Distribution, Normal};
        let (m, i) = (160, 60);
        let mut rng = StdRng::seed_from_u64(11);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let sd = 0.02;
        let surface = gentle_surface((m, i));
        let y: Vec<f64> = surface
            .iter()
            .map(|z| z + sd * normal.sample(&mut rng))
            .collect();
        let wide = (5.0 * sd) * (5.0 * sd);
        let PseudoCase {
            before,
            after,
            factors: c,
            ..
        } = pseudo_hole_case(&surface, &y, (m, i), wide, &CalibrationParams::default());
        assert!(median(c.clone()) < 0.2, "factors {c:?}");
        assert!(before > 0.99, "{before} inside before");
        assert!((0.93..=0.985).contains(&after), "{after} inside after");
    }

    /// `scale_holes` with `factor` on one ping of five bins (known, an outlier's cell, a hole
    /// inside the swath, known, beyond it), every variance 0.1: the variances and the noise's
    /// factors it gives.
    #[track_caller]
    fn check_scale_holes(factor: f64, want_var: [f64; 5], want_noise: [f64; 5]) {
        let known = [true, false, false, true, false];
        let observed = [true, true, false, true, false];
        let mut var = vec![0.1; 5];
        let inside = inside_swath(&observed, (1, 5));
        let noise = scale_holes(&mut var, &[factor; 5], &known, &observed, &inside);
        let close = var.iter().zip(want_var).all(|(v, w)| (v - w).abs() < 1e-12);
        assert!(close, "variances {var:?}, want {want_var:?}");
        assert_eq!(noise, want_noise);
    }

    /// The factor is applied by the cell's kind: a known cell keeps its variance and noise, an
    /// outlier's cell (a sounding, not known) scales its variance only, a hole inside the
    /// swath both by the factor, and one beyond it both by at least 1.
    #[test]
    fn the_holes_factor_is_applied_by_the_cells_kind() {
        check_scale_holes(0.5, [0.1, 0.05, 0.05, 0.1, 0.1], [1.0, 1.0, 0.5, 1.0, 1.0]);
        check_scale_holes(3.0, [0.1, 0.3, 0.3, 0.1, 0.3], [1.0, 1.0, 3.0, 1.0, 3.0]);
    }

    /// A ping's swath runs from its first observed bin to its last, and a ping without one
    /// has none; `calibrate_holes` copies only the holes inside it.
    #[test]
    fn the_swath_runs_from_a_pings_first_sounding_to_its_last() {
        let o = [
            false, true, false, true, false, //
            false, false, false, false, false, //
            true, true, true, true, true,
        ];
        let inside = inside_swath(&o, (3, 5));
        let expect = [
            false, true, true, true, false, //
            false, false, false, false, false, //
            true, true, true, true, true,
        ];
        assert_eq!(inside, expect);
        // Copied as `calibrate_holes` copies: of the first ping's three cells without a
        // sounding only the one inside its swath (bin 2) moves, half the 4 pings along.
        let o: Vec<bool> = (0..20).map(|k| k >= 5 || k % 2 == 1).collect();
        let inside = inside_swath(&o, (4, 5));
        assert_eq!(inside[..5], [false, true, true, true, false]);
        let moved = |known: &[bool]| -> Vec<usize> {
            let pseudo = pseudo_holes(known, &o, (4, 5));
            (0..20).filter(|&k| pseudo[k]).collect()
        };
        assert_eq!(moved(&not_copied(&o, &inside)), vec![12]);
        assert_eq!(moved(&o), vec![10, 12, 14]);
    }

    /// Two blocks whose holes the field's variance misjudges in opposite directions: a steep
    /// plane (its neighbour differences are the slope, so `κ` is low and the interval far too
    /// wide) and a surface that leaves out the soundings' texture (a seafloor correlated over a
    /// few cells that the fit smoothed away: the surface's neighbour differences say the holes
    /// are surer than they are). On pseudo holes the variance is scaled down in the first and
    /// up in the second, and both blocks' holes are then inside their interval 93-98.5 % of the
    /// time (the factor errs high, see `calibrate_fill`); the median bin's
    /// factor is below 0.1 in the first and above 1 in the second.
    #[test]
    fn pseudo_holes_scale_the_fill_variance_either_way() {
        use rand::{SeedableRng, rngs::StdRng};
        use rand_distr::{Distribution, Normal};
        let (m, i) = (160, 60);
        let mut rng = StdRng::seed_from_u64(3);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let sd = 0.02;
        let slope: Vec<f64> = (0..m * i)
            .map(|k| 0.5 * (k / i) as f64 + 0.3 * (k % i) as f64 + sd * normal.sample(&mut rng))
            .collect();
        let params = CalibrationParams::default();
        let PseudoCase {
            before,
            after,
            factors: c,
            ..
        } = pseudo_hole_case(&slope, &slope, (m, i), sd * sd, &params);
        assert!(median(c.clone()) < 0.1, "slope: factors {c:?}");
        assert!(
            before > after,
            "slope: {before} inside before, {after} after"
        );
        assert!(
            (0.93..=0.985).contains(&after),
            "slope: {after} inside after"
        );
        // A gentle surface and, in the soundings only, a texture: white noise of 0.1 m
        // averaged over 3 x 3 cells (0.033 m), plus the noise.
        let surface = gentle_surface((m, i));
        let white: Vec<f64> = (0..m * i).map(|_| 0.1 * normal.sample(&mut rng)).collect();
        let texture = |k: usize| mean_3x3(&white, (m, i), k);
        let y: Vec<f64> = (0..m * i)
            .map(|k| surface[k] + texture(k) + sd * normal.sample(&mut rng))
            .collect();
        let PseudoCase {
            before,
            after,
            factors: c,
            ..
        } = pseudo_hole_case(&surface, &y, (m, i), sd * sd, &params);
        assert!(median(c.clone()) > 1.0, "texture: factors {c:?}");
        assert!(before < 0.9, "texture: {before} inside before");
        assert!(
            (0.93..=0.985).contains(&after),
            "texture: {after} inside after"
        );
    }

    /// A seafloor whose texture (white noise averaged over 3 x 3 cells) is three times as
    /// strong in the outer sixths of the swath as in its middle, as real swaths are: one factor
    /// for the whole block (`pool_cells` larger than the block) leaves the outer holes' interval
    /// too narrow and the middle's too wide; a factor per bin from its window across track puts
    /// both places' holes inside 91-99 % of the time, and the outer factor above the middle's.
    #[test]
    fn pseudo_holes_calibrate_each_place_across_the_swath() {
        use rand::{SeedableRng, rngs::StdRng};
        use rand_distr::{Distribution, Normal};
        let (m, i) = (160, 90);
        let mut rng = StdRng::seed_from_u64(4);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let sd = 0.01;
        let outer = |b: usize| ((b as f64 + 0.5) / i as f64 - 0.5).abs() > 1.0 / 3.0;
        let white: Vec<f64> = (0..m * i).map(|_| 0.1 * normal.sample(&mut rng)).collect();
        let texture = |k: usize| {
            let gain = if outer(k % i) { 3.0 } else { 1.0 };
            gain * mean_3x3(&white, (m, i), k)
        };
        let surface = vec![0.0; m * i];
        let y: Vec<f64> = (0..m * i)
            .map(|k| texture(k) + sd * normal.sample(&mut rng))
            .collect();
        let one = CalibrationParams {
            pool_cells: usize::MAX,
            ..CalibrationParams::default()
        };
        let whole = pseudo_hole_case(&surface, &y, (m, i), sd * sd, &one);
        let per_bin =
            pseudo_hole_case(&surface, &y, (m, i), sd * sd, &CalibrationParams::default());
        assert!(
            whole.after_outer < 0.9 && whole.after_middle > 0.99,
            "one factor: outer {} middle {}",
            whole.after_outer,
            whole.after_middle
        );
        for (place, v) in [
            ("outer", per_bin.after_outer),
            ("middle", per_bin.after_middle),
        ] {
            assert!((0.91..=0.99).contains(&v), "per bin: {place} {v}");
        }
        assert!(
            per_bin.factors[0] > 3.0 * per_bin.factors[i / 2],
            "{:?}",
            per_bin.factors
        );
    }

    /// Residuals that are an AR(1) process across track (correlation 0.8 between neighbouring
    /// beams, independent from ping to ping) about a flat surface: their correlation is
    /// measured to within 0.05, a hole of one cell between residuals `r1` and `r2` gets
    /// `ρ (r1 + r2) / (1 + ρ²)`, and the holes' RMSE falls to under 0.7 of the surface's; on
    /// white residuals the correlation is about 0 and nothing changes.
    #[test]
    fn the_texture_across_track_is_measured_and_carried_into_the_holes() {
        use rand::{RngExt, SeedableRng, rngs::StdRng};
        use rand_distr::{Distribution, Normal};
        let (m, i) = (200, 80);
        let mut rng = StdRng::seed_from_u64(9);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let ar = |rng: &mut StdRng, rho: f64| {
            let mut y = vec![0.0; m * i];
            for p in 0..m {
                y[p * i] = normal.sample(rng);
                for b in 1..i {
                    let k = p * i + b;
                    y[k] = rho * y[k - 1] + (1.0 - rho * rho).sqrt() * normal.sample(rng);
                }
            }
            y
        };
        let known: Vec<bool> = (0..m * i)
            .map(|_| rng.random_range(0.0..1.0) > 0.2)
            .collect();
        let params = TextureParams::default();
        let rmse = |z: &[f64], y: &[f64]| {
            let holes: Vec<usize> = (0..m * i).filter(|&k| !known[k]).collect();
            let ss: f64 = holes.iter().map(|&k| (z[k] - y[k]).powi(2)).sum();
            (ss / holes.len() as f64).sqrt()
        };
        let y = ar(&mut rng, 0.8);
        let flat = vec![0.0; m * i];
        let texture = across_correlation(&flat, &y, &known, i, &params);
        assert!((texture.rho - 0.8).abs() < 0.05, "{texture:?}");
        let mut z = flat.clone();
        carry_texture(&mut z, &y, &known, (m, i), texture);
        assert!(
            rmse(&z, &y) < 0.7 * rmse(&flat, &y),
            "{} {}",
            rmse(&z, &y),
            rmse(&flat, &y)
        );
        // One cell between two known ones, on a row of its own.
        let (row_known, row_y) = (vec![true, false, true], vec![1.0, 0.0, 3.0]);
        let mut row_z = vec![0.0; 3];
        carry_texture(&mut row_z, &row_y, &row_known, (1, 3), Texture { rho: 0.5 });
        assert!((row_z[1] - 0.5 * 4.0 / 1.25).abs() < 1e-12, "{row_z:?}");
        assert_eq!(
            (row_z[0], row_z[2]),
            (0.0, 0.0),
            "known cells are never changed"
        );
        let white = ar(&mut rng, 0.0);
        let texture = across_correlation(&flat, &white, &known, i, &params);
        assert!(texture.rho < 0.03, "{texture:?}");
    }
}
