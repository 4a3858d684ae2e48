//! Initialisation of the factors from the observed data (DESIGN.md section 4, "Initialisation"):
//! fill the holes from observed neighbours, take `A2` and `A3` from the leading singular vectors
//! of the mode-2 and mode-3 unfoldings, pad `A3` beyond its three columns with small random
//! values, run one least-squares (ALS) sweep, and balance the column norms across the modes.
//!
//! Gross outliers are kept out of the start: a first pass marks cells that stand out from
//! the median of their neighbourhood ([`init_mask`], 5 x 5 cells by default), a first start is
//! fitted without them, the suspects are re-judged against that fit ([`refine_mask`]) and the
//! final start is fitted to what is left. Without this the rank-R0 least-squares start fits
//! the spikes and the variational iteration inherits them (measured on the planted property
//! test: z RMSE up to 2 m instead of 0.02 m). Blobs wider than the window (a dense fish school)
//! pass the local median; a coarse pass ([`coarse_suspects`]) marks them against a median of
//! tiles (16 x 16 cells by default), and the caller makes a start with and one without them and
//! takes the second where it fits the data clearly better ([`second_fits_better`]): otherwise a
//! school in the start stays in the fit. The windows and bars are [`InitParams`], which the
//! caller passes as `CleanParams::init`; every window is sized at run time.
//!
//! A random start and the reference code's sqrt(s)-scaled vectors with N(0, 1) padding both fail
//! in the measured prototype, where R0 = 32 from this start was the most stable (with the
//! Gamma outlier prior; with the spike and slab 16 is, see `CleanParams::init_rank`).

use super::small::{cholesky_in_place, cholesky_solve_in_place};
use crate::stats::{MAD_TO_SIGMA, median_in_place};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par, Side};
use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, StandardNormal};

/// The tuning of the start (`CleanParams::init`). Its windows count cells: the start is made on
/// the grid before any cell spacing is measured (in the factorisation's scaled units), and its
/// windows are neighbourhoods of the grid (a spike is one sounding whatever the spacing; a
/// coarse tile is a share of a block of so many pings and bins), not lengths on the seafloor.
#[derive(Debug, Clone, PartialEq)]
pub struct InitParams {
    /// A start cell is a suspect when its residual exceeds this many robust standard deviations.
    pub suspect_sigmas: f64,
    /// Half the side of the fine pass's median window, cells (2: the 5 x 5 window).
    pub window_half_cells: usize,
    /// Side of the square tiles of the coarse suspect pass, cells (at least 1).
    pub coarse_tile_cells: usize,
    /// Half the side of the coarse pass's median window of tile medians, in tiles (2: 5 x 5
    /// tiles, 80 x 80 cells at 16-cell tiles).
    pub coarse_window_half_tiles: usize,
    /// The start without the coarse pass's blobs is taken only when its capped loss is below
    /// this share of the other's (`second_fits_better`). A real blob (a fish school) makes
    /// the difference large; where the coarse pass has only flagged relief both starts fit
    /// alike, and the one made from fewer guesses is kept; without the margin a start that
    /// fits alike by chance is taken on any gain.
    pub blob_start_margin: f64,
    /// Scale of the random padding of the initial factors, relative to unit-norm columns.
    pub pad: f64,
}

impl Default for InitParams {
    fn default() -> Self {
        Self {
            suspect_sigmas: 5.0,
            window_half_cells: 2,
            coarse_tile_cells: 16,
            coarse_window_half_tiles: 2,
            blob_start_margin: 0.9,
            pad: 1e-2,
        }
    }
}

/// One standard normal draw.
fn sample_normal(rng: &mut StdRng) -> f64 {
    Distribution::<f64>::sample(&StandardNormal, rng)
}

/// Initial factor means.
pub(crate) struct InitFactors {
    pub(crate) a1: Mat<f64>,
    pub(crate) a2: Mat<f64>,
    pub(crate) a3: Mat<f64>,
}

/// Fills the masked-out cells of one `M x I` coordinate slice: linear interpolation along each
/// ping between its observed bins (constant beyond the ends), then pings with nothing observed
/// copy the nearest ping that has data. With no data at all the slice stays zero.
pub(crate) fn fill_holes(y: &Mat<f64>, mask: &[bool]) -> Mat<f64> {
    let (m_len, i_len) = (y.nrows(), y.ncols());
    let mut f = Mat::<f64>::zeros(m_len, i_len);
    let mut has_data = vec![false; m_len];
    for m in 0..m_len {
        let row: Vec<Option<f64>> = (0..i_len)
            .map(|i| mask[m * i_len + i].then(|| y[(m, i)]))
            .collect();
        if row.iter().all(Option::is_none) {
            continue;
        }
        has_data[m] = true;
        for (i, v) in super::fill::fill_gaps(&row).into_iter().enumerate() {
            f[(m, i)] = v;
        }
    }
    // Rows with no data copy the nearest row with data (searching outwards).
    let rows: Vec<usize> = (0..m_len).filter(|&m| has_data[m]).collect();
    if !rows.is_empty() {
        for m in 0..m_len {
            if has_data[m] {
                continue;
            }
            let pos = rows.partition_point(|&r| r < m);
            let src = match (pos.checked_sub(1).map(|p| rows[p]), rows.get(pos)) {
                (Some(a), Some(&b)) => {
                    if m - a <= b - m {
                        a
                    } else {
                        b
                    }
                }
                (Some(a), None) => a,
                (None, Some(&b)) => b,
                (None, None) => continue,
            };
            for i in 0..i_len {
                f[(m, i)] = f[(src, i)];
            }
        }
    }
    f
}

/// Marks observed cells whose value in any coordinate stands out from the median of its
/// neighbourhood (`InitParams::window_half_cells`; 5 x 5 cells by default) by more than
/// `InitParams::suspect_sigmas` robust standard deviations of such residuals (never less than
/// `floor`, the model's own noise floor per coordinate in scaled units: a window cut by the
/// block's edge sees a ramp's slope, which is no spike): likely outliers, kept out of the data
/// the initial factors are fitted to (and only of that data; the model itself decides on every
/// entry). Without this, the rank-R0 least-squares start fits the spikes and the variational
/// iteration inherits them.
pub(crate) fn init_mask(
    y: &[Mat<f64>; 3],
    mask: &[bool],
    floor: [f64; 3],
    p: &InitParams,
) -> Suspects {
    let (m_len, i_len) = (y[0].nrows(), y[0].ncols());
    let mut keep = mask.to_vec();
    let mut blobs = mask.to_vec();
    let side = 2 * p.window_half_cells + 1;
    let mut window = SortedWindow::new(side * side);
    let mut resid = vec![0.0; m_len * i_len];
    let mut abs: Vec<f64> = Vec::with_capacity(m_len * i_len);
    for (c, yc) in y.iter().enumerate() {
        local_median_residuals(yc, mask, p.window_half_cells, &mut window, &mut resid);
        abs.clear();
        abs.extend(
            (0..m_len * i_len)
                .filter(|&k| mask[k])
                .map(|k| resid[k].abs()),
        );
        let sigma = (MAD_TO_SIGMA * median_in_place(&mut abs)).max(floor[c]);
        for k in 0..m_len * i_len {
            if mask[k] && resid[k].abs() > p.suspect_sigmas * sigma {
                keep[k] = false;
                blobs[k] = false;
            }
        }
        // Blobs stand above or below the seafloor: z only. The horizontal coordinates are
        // ramps across the swath, which a tile median follows only inside the block.
        if c == 2 {
            coarse_suspects(yc, mask, floor[c], p, &mut resid, &mut abs, &mut blobs);
        }
    }
    // Nothing left to start from: the data as they are (and no second start: a coarse pass
    // that takes every cell the fine one left has found no blob).
    let keep = if keep.iter().any(|&k| k) {
        keep
    } else {
        mask.to_vec()
    };
    let some_left = blobs.iter().any(|&k| k);
    Suspects {
        blobs: (some_left && blobs != keep).then_some(blobs),
        keep,
    }
}

/// Each observed cell's value less the median of the observed cells within `half` cells of it
/// (a square window cut by the block's edges) into `resid`; `window` is scratch of at least
/// `(2 half + 1)²` values.
///
/// Down each bin column the window slides one ping at a time: the ping leaving it is removed
/// from a sorted buffer and the one entering inserted, so every median costs a few short moves
/// instead of a selection over the window.
fn local_median_residuals(
    yc: &Mat<f64>,
    mask: &[bool],
    half: usize,
    window: &mut SortedWindow,
    resid: &mut [f64],
) {
    let (m_len, i_len) = (yc.nrows(), yc.ncols());
    for i in 0..i_len {
        let cols = i.saturating_sub(half)..(i + half + 1).min(i_len);
        let slices: Vec<&[f64]> = cols.clone().map(|ii| yc.col_as_slice(ii)).collect();
        let row_values = |mm: usize| {
            let row_mask = &mask[mm * i_len + cols.start..mm * i_len + cols.end];
            slices
                .iter()
                .zip(row_mask)
                .filter(|&(_, &o)| o)
                .map(move |(col, _)| col[mm])
        };
        window.clear();
        for mm in 0..half.min(m_len) {
            row_values(mm).for_each(|v| window.insert(v));
        }
        for m in 0..m_len {
            if m > half {
                row_values(m - half - 1).for_each(|v| window.remove(v));
            }
            if m + half < m_len {
                row_values(m + half).for_each(|v| window.insert(v));
            }
            let k = m * i_len + i;
            if mask[k] {
                resid[k] = yc[(m, i)] - window.median();
            }
        }
    }
}

/// What [`init_mask`] found.
pub(crate) struct Suspects {
    /// Observed cells that are no spike against their neighbourhood (all observed cells when
    /// every one of them is).
    pub(crate) keep: Vec<bool>,
    /// `keep` without the cells that also stand out from the coarse seafloor
    /// ([`coarse_suspects`]); `None` when that removes nothing.
    pub(crate) blobs: Option<Vec<bool>>,
}

/// The coarse pass of [`init_mask`]: a local median cannot see a blob wider than its window
/// (a dense fish school covers tens of pings and bins, and inside it the local median is a
/// fish). Each square tile's observed values (`InitParams::coarse_tile_cells`) give their
/// median, a median of those tile medians over `InitParams::coarse_window_half_tiles` tiles
/// around is the coarse seafloor (by default a window of 80 x 80 cells, twice the widest
/// school), bilinear between tile centres; cells that stand out from it by more than
/// `InitParams::suspect_sigmas` robust standard deviations of such residuals are suspects too.
/// Where the relief varies within the window the spread of the residuals grows with it, so the
/// bar rises with the terrain. A ping or bin with most of its cells against the coarse seafloor
/// keeps them all ([`keep_minority_flags`]). `resid` and `abs` are scratch.
fn coarse_suspects(
    yc: &Mat<f64>,
    mask: &[bool],
    floor: f64,
    p: &InitParams,
    resid: &mut [f64],
    abs: &mut Vec<f64>,
    keep: &mut [bool],
) {
    let (m_len, i_len) = (yc.nrows(), yc.ncols());
    let tile = p.coarse_tile_cells.max(1);
    let tiles = Tiles {
        side: tile,
        rows: m_len.div_ceil(tile),
        cols: i_len.div_ceil(tile),
    };
    if tiles.rows.max(tiles.cols) < 3 {
        // The block is no larger than a few tiles: the fine pass has seen it all.
        return;
    }
    let medians = tiles.medians(yc, mask);
    let smooth = tiles.smooth(&medians, p.coarse_window_half_tiles);
    tiles.residuals(yc, mask, &smooth, resid, abs);
    if abs.is_empty() {
        return;
    }
    let sigma = (MAD_TO_SIGMA * median_in_place(abs)).max(floor);
    // NaN (no coarse value) compares false: not a suspect.
    let flagged = |k: usize| resid[k].abs() > p.suspect_sigmas * sigma;
    keep_minority_flags(mask, m_len, i_len, &flagged, keep);
}

/// The square tiles of the coarse pass over an `M x I` slice: `rows x cols` tiles of `side`
/// cells (the last of each row and column cut by the block's edge).
struct Tiles {
    side: usize,
    rows: usize,
    cols: usize,
}

impl Tiles {
    /// The median of each tile's observed values (`None` for a tile without one), row-major.
    fn medians(&self, yc: &Mat<f64>, mask: &[bool]) -> Vec<Option<f64>> {
        let (m_len, i_len, side) = (yc.nrows(), yc.ncols(), self.side);
        let mut values: Vec<f64> = Vec::with_capacity(side * side);
        (0..self.rows * self.cols)
            .map(|t| {
                let (a, b) = (t / self.cols, t % self.cols);
                values.clear();
                for m in a * side..((a + 1) * side).min(m_len) {
                    for i in b * side..((b + 1) * side).min(i_len) {
                        if mask[m * i_len + i] {
                            values.push(yc[(m, i)]);
                        }
                    }
                }
                (!values.is_empty()).then(|| median_in_place(&mut values))
            })
            .collect()
    }

    /// The median of the tile medians within `half` tiles of each tile.
    fn smooth(&self, medians: &[Option<f64>], half: usize) -> Vec<Option<f64>> {
        let (tm, ti) = (self.rows, self.cols);
        let mut values: Vec<f64> = Vec::new();
        (0..tm * ti)
            .map(|t| {
                let (a, b) = (t / ti, t % ti);
                values.clear();
                for aa in a.saturating_sub(half)..(a + half + 1).min(tm) {
                    for bb in b.saturating_sub(half)..(b + half + 1).min(ti) {
                        values.extend(medians[aa * ti + bb]);
                    }
                }
                (!values.is_empty()).then(|| median_in_place(&mut values))
            })
            .collect()
    }

    /// The tiles around cell index `k` of an axis of `n` tiles, and the weight of the second:
    /// `(lo, hi, t)` for bilinear interpolation between tile centres.
    fn centre(&self, k: usize, n: usize) -> (usize, usize, f64) {
        let u = ((k as f64 + 0.5) / self.side as f64 - 0.5).max(0.0);
        let lo = (u.floor() as usize).min(n - 1);
        let hi = (lo + 1).min(n - 1);
        (lo, hi, u - lo as f64)
    }

    /// Each observed cell's value less the coarse seafloor `smooth` (bilinear between tile
    /// centres, over the corners that have a value) into `resid`, NaN where there is none;
    /// their magnitudes into `abs`.
    fn residuals(
        &self,
        yc: &Mat<f64>,
        mask: &[bool],
        smooth: &[Option<f64>],
        resid: &mut [f64],
        abs: &mut Vec<f64>,
    ) {
        let (m_len, i_len, ti) = (yc.nrows(), yc.ncols(), self.cols);
        abs.clear();
        for m in 0..m_len {
            let (a0, a1, fa) = self.centre(m, self.rows);
            for i in 0..i_len {
                let k = m * i_len + i;
                resid[k] = f64::NAN;
                if !mask[k] {
                    continue;
                }
                let (b0, b1, fb) = self.centre(i, ti);
                let (mut sum, mut weight) = (0.0, 0.0);
                for (aa, wa) in [(a0, 1.0 - fa), (a1, fa)] {
                    for (bb, wb) in [(b0, 1.0 - fb), (b1, fb)] {
                        if let Some(v) = smooth[aa * ti + bb] {
                            sum += wa * wb * v;
                            weight += wa * wb;
                        }
                    }
                }
                if weight > 0.0 {
                    resid[k] = yc[(m, i)] - sum / weight;
                    abs.push(resid[k].abs());
                }
            }
        }
    }
}

/// Takes the `flagged` cells out of `keep`, except in the pings and bins where they are not a
/// minority. Outliers are a minority of every ping and of every bin. Where the coarse seafloor
/// has most of a ping or bin against it, the coarse seafloor is wrong there (a median lags a
/// slope at the block's edge), not the data: such pings and bins keep their cells.
fn keep_minority_flags(
    mask: &[bool],
    m_len: usize,
    i_len: usize,
    flagged: &dyn Fn(usize) -> bool,
    keep: &mut [bool],
) {
    let (mut row_flags, mut row_obs) = (vec![0usize; m_len], vec![0usize; m_len]);
    let (mut col_flags, mut col_obs) = (vec![0usize; i_len], vec![0usize; i_len]);
    for k in (0..m_len * i_len).filter(|&k| mask[k]) {
        let (m, i) = (k / i_len, k % i_len);
        row_obs[m] += 1;
        col_obs[i] += 1;
        if flagged(k) {
            row_flags[m] += 1;
            col_flags[i] += 1;
        }
    }
    for (k, keep) in keep.iter_mut().enumerate() {
        let (m, i) = (k / i_len, k % i_len);
        if flagged(k) && 2 * row_flags[m] <= row_obs[m] && 2 * col_flags[i] <= col_obs[i] {
            *keep = false;
        }
    }
}

/// A multiset of at most a window's values kept sorted (by `f64::total_cmp`), for a sliding
/// median. Plain loops: at a 5 x 5 window's size they beat a binary search and a `memmove`.
struct SortedWindow {
    v: Vec<f64>,
    n: usize,
}

impl SortedWindow {
    /// An empty window of at most `cap` values.
    fn new(cap: usize) -> Self {
        Self {
            v: vec![0.0; cap],
            n: 0,
        }
    }

    fn clear(&mut self) {
        self.n = 0;
    }

    fn insert(&mut self, x: f64) {
        let mut k = self.n.min(self.v.len() - 1);
        while k > 0 && self.v[k - 1].total_cmp(&x).is_gt() {
            self.v[k] = self.v[k - 1];
            k -= 1;
        }
        self.v[k] = x;
        self.n = (self.n + 1).min(self.v.len());
    }

    /// Removes one copy of `x` (nothing if it is not there).
    fn remove(&mut self, x: f64) {
        if let Some(at) = self.v[..self.n]
            .iter()
            .position(|y| y.total_cmp(&x).is_eq())
        {
            self.v.copy_within(at + 1..self.n, at);
            self.n -= 1;
        }
    }

    /// The median as `stats::median_in_place` defines it (mean of the middle two for an even
    /// count; 0 when empty).
    fn median(&self) -> f64 {
        match self.n {
            0 => 0.0,
            n if n % 2 == 1 => self.v[n / 2],
            n => 0.5 * (self.v[n / 2 - 1] + self.v[n / 2]),
        }
    }
}

/// Leading `k` eigenvectors (columns, by decreasing eigenvalue) of the symmetric operator
/// `v -> G v`, `n x n`, by subspace iteration with Rayleigh-Ritz, or directly for small `n`.
fn leading_eigvecs(
    n: usize,
    k: usize,
    apply: &dyn Fn(&Mat<f64>) -> Mat<f64>,
    rng: &mut StdRng,
) -> Mat<f64> {
    let k = k.min(n);
    let ritz = |q: &Mat<f64>| -> Mat<f64> {
        let gq = apply(q);
        let mut t = Mat::<f64>::zeros(q.ncols(), q.ncols());
        matmul(
            t.as_mut(),
            Accum::Replace,
            q.transpose(),
            gq.as_ref(),
            1.0,
            Par::Seq,
        );
        match t.self_adjoint_eigen(Side::Lower) {
            Ok(evd) => {
                let u = evd.U();
                let cols = q.ncols();
                // Eigenvalues come in nondecreasing order: take them from the top.
                let mut out = Mat::<f64>::zeros(q.nrows(), k);
                let mut rot = Mat::<f64>::zeros(cols, k);
                for j in 0..k {
                    for r in 0..cols {
                        rot[(r, j)] = u[(r, cols - 1 - j)];
                    }
                }
                matmul(
                    out.as_mut(),
                    Accum::Replace,
                    q.as_ref(),
                    rot.as_ref(),
                    1.0,
                    Par::Seq,
                );
                out
            }
            Err(_) => q.subcols(0, k).to_owned(),
        }
    };
    if n <= 2 * (k + 8) {
        return ritz(&Mat::<f64>::identity(n, n));
    }
    let width = (k + 8).min(n);
    let mut q = Mat::<f64>::from_fn(n, width, |_, _| sample_normal(rng));
    for _ in 0..4 {
        let gq = apply(&q);
        q = gq.qr().compute_thin_Q();
    }
    ritz(&q)
}

/// Solves `X G = B` for `X` (rows of `B` independently) with the SPD `r x r` Gram `g`,
/// ridge-regularised so that a rank-deficient start cannot fail.
fn solve_rows(b: &Mat<f64>, g: &Mat<f64>) -> Mat<f64> {
    let r = g.nrows();
    let trace: f64 = (0..r).map(|k| g[(k, k)]).sum();
    let ridge = 1e-9 * trace / r.max(1) as f64 + 1e-300;
    let mut l = vec![0.0; r * r];
    for a in 0..r {
        for c in 0..r {
            l[a * r + c] = g[(a, c)] + if a == c { ridge } else { 0.0 };
        }
    }
    cholesky_in_place(r, &mut l);
    let mut x = Mat::<f64>::zeros(b.nrows(), r);
    let mut row = vec![0.0; r];
    for n in 0..b.nrows() {
        for a in 0..r {
            row[a] = b[(n, a)];
        }
        cholesky_solve_in_place(r, &l, &mut row);
        for a in 0..r {
            x[(n, a)] = row[a];
        }
    }
    x
}

/// `(AᵀA) ⊛ (BᵀB)`, the Gram of the Khatri-Rao product, without forming it.
fn hadamard_gram(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    let r = a.ncols();
    let mut ga = Mat::<f64>::zeros(r, r);
    let mut gb = Mat::<f64>::zeros(r, r);
    matmul(
        ga.as_mut(),
        Accum::Replace,
        a.transpose(),
        a.as_ref(),
        1.0,
        Par::Seq,
    );
    matmul(
        gb.as_mut(),
        Accum::Replace,
        b.transpose(),
        b.as_ref(),
        1.0,
        Par::Seq,
    );
    Mat::from_fn(r, r, |p, q| ga[(p, q)] * gb[(p, q)])
}

/// The initial factors of rank `r` for the filled slices `f` (see the module docs), padded by
/// `pad` (`InitParams::pad`).
pub(crate) fn initial_factors(f: &[Mat<f64>; 3], r: usize, seed: u64, pad: f64) -> InitFactors {
    let mut rng = StdRng::seed_from_u64(seed);
    let a2 = across_track_start(f, r, pad, &mut rng);
    let a3 = coordinate_start(f, r, pad, &mut rng);
    fit_start(f, a2, a3)
}

/// One ALS sweep from `a2`, `a3` on the filled data, then balanced column norms.
fn fit_start(f: &[Mat<f64>; 3], mut a2: Mat<f64>, mut a3: Mat<f64>) -> InitFactors {
    let mut a1 = Mat::<f64>::zeros(f[0].nrows(), a2.ncols());
    als_sweep(f, &mut a1, &mut a2, &mut a3);
    balance_columns(&mut a1, &mut a2, &mut a3);
    InitFactors { a1, a2, a3 }
}

/// `A2` of rank `r`: the leading eigenvectors of `Σ_c F_cᵀ F_c` (applied without forming it),
/// padded with small random columns where the data have fewer directions.
fn across_track_start(f: &[Mat<f64>; 3], r: usize, pad: f64, rng: &mut StdRng) -> Mat<f64> {
    let (m_len, i_len) = (f[0].nrows(), f[0].ncols());
    let apply = |q: &Mat<f64>| -> Mat<f64> {
        let mut out = Mat::<f64>::zeros(i_len, q.ncols());
        let mut tmp = Mat::<f64>::zeros(m_len, q.ncols());
        for fc in f {
            matmul(
                tmp.as_mut(),
                Accum::Replace,
                fc.as_ref(),
                q.as_ref(),
                1.0,
                Par::Seq,
            );
            matmul(
                out.as_mut(),
                Accum::Add,
                fc.transpose(),
                tmp.as_ref(),
                1.0,
                Par::Seq,
            );
        }
        out
    };
    let lead = leading_eigvecs(i_len, r, &apply, rng);
    let mut a2 = Mat::<f64>::from_fn(i_len, r, |_, _| {
        pad * sample_normal(rng) / (i_len as f64).sqrt()
    });
    for j in 0..lead.ncols() {
        for i in 0..i_len {
            a2[(i, j)] = lead[(i, j)];
        }
    }
    a2
}

/// `A3` of rank `r`: the eigenvectors of the 3 x 3 coordinate Gram, padded with small random
/// columns.
fn coordinate_start(f: &[Mat<f64>; 3], r: usize, pad: f64, rng: &mut StdRng) -> Mat<f64> {
    let i_len = f[0].ncols();
    let mut c3 = Mat::<f64>::zeros(3, 3);
    for c in 0..3 {
        for d in c..3 {
            let mut s = 0.0;
            for i in 0..i_len {
                let (x, y) = (f[c].col_as_slice(i), f[d].col_as_slice(i));
                s += x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
            }
            c3[(c, d)] = s;
            c3[(d, c)] = s;
        }
    }
    let mut a3 = Mat::<f64>::from_fn(3, r, |_, _| pad * sample_normal(rng));
    if let Ok(evd) = c3.self_adjoint_eigen(Side::Lower) {
        for j in 0..r.min(3) {
            for c in 0..3 {
                a3[(c, j)] = evd.U()[(c, 2 - j)];
            }
        }
    }
    a3
}

/// One ALS sweep on the filled slices `f`: `A1`, then `A2`, then `A3`, each the exact
/// least-squares solve given the other two.
fn als_sweep(f: &[Mat<f64>; 3], a1: &mut Mat<f64>, a2: &mut Mat<f64>, a3: &mut Mat<f64>) {
    let (m_len, i_len, r) = (f[0].nrows(), f[0].ncols(), a2.ncols());
    *a1 = {
        let mut b = Mat::<f64>::zeros(m_len, r);
        let mut tmp = Mat::<f64>::zeros(m_len, r);
        for (c, fc) in f.iter().enumerate() {
            matmul(
                tmp.as_mut(),
                Accum::Replace,
                fc.as_ref(),
                a2.as_ref(),
                1.0,
                Par::Seq,
            );
            for j in 0..r {
                let w = a3[(c, j)];
                for m in 0..m_len {
                    b[(m, j)] += w * tmp[(m, j)];
                }
            }
        }
        solve_rows(&b, &hadamard_gram(a3, a2))
    };
    *a2 = {
        let mut b = Mat::<f64>::zeros(i_len, r);
        let mut tmp = Mat::<f64>::zeros(i_len, r);
        for (c, fc) in f.iter().enumerate() {
            matmul(
                tmp.as_mut(),
                Accum::Replace,
                fc.transpose(),
                a1.as_ref(),
                1.0,
                Par::Seq,
            );
            for j in 0..r {
                let w = a3[(c, j)];
                for i in 0..i_len {
                    b[(i, j)] += w * tmp[(i, j)];
                }
            }
        }
        solve_rows(&b, &hadamard_gram(a3, a1))
    };
    *a3 = {
        let mut b = Mat::<f64>::zeros(3, r);
        let mut tmp = Mat::<f64>::zeros(m_len, r);
        for (c, fc) in f.iter().enumerate() {
            matmul(
                tmp.as_mut(),
                Accum::Replace,
                fc.as_ref(),
                a2.as_ref(),
                1.0,
                Par::Seq,
            );
            for j in 0..r {
                b[(c, j)] = (0..m_len).map(|m| a1[(m, j)] * tmp[(m, j)]).sum();
            }
        }
        solve_rows(&b, &hadamard_gram(a2, a1))
    };
}

/// The start of rank `r` from the cells of `start`: the others (holes and suspects) filled
/// from their neighbours, then [`initial_factors`].
pub(crate) fn start_from(
    y: &[Mat<f64>; 3],
    start: &[bool],
    r: usize,
    seed: u64,
    p: &InitParams,
) -> InitFactors {
    let filled: [Mat<f64>; 3] = std::array::from_fn(|c| fill_holes(&y[c], start));
    initial_factors(&filled, r, seed, p.pad)
}

/// Second pass of the suspect detector: observed cells whose residual against the initial
/// low-rank fit `init` stands out by more than `InitParams::suspect_sigmas` robust standard deviations of
/// that residual (per coordinate). Unlike the local median, the low-rank fit follows the
/// relief, so crests and troughs are not mistaken for spikes. `floor` as in [`init_mask`].
pub(crate) fn refine_mask(
    y: &[Mat<f64>; 3],
    mask: &[bool],
    init: &InitFactors,
    floor: [f64; 3],
    p: &InitParams,
) -> Vec<bool> {
    let (m_len, i_len) = (y[0].nrows(), y[0].ncols());
    let mut keep = mask.to_vec();
    let mut recon = Reconstruction::new(init);
    let mut abs: Vec<f64> = Vec::with_capacity(m_len * i_len);
    for (c, yc) in y.iter().enumerate() {
        let recon = recon.slice(c);
        abs.clear();
        for m in 0..m_len {
            for i in 0..i_len {
                if mask[m * i_len + i] {
                    abs.push((yc[(m, i)] - recon[(m, i)]).abs());
                }
            }
        }
        let sigma = (MAD_TO_SIGMA * median_in_place(&mut abs)).max(floor[c]);
        for m in 0..m_len {
            for i in 0..i_len {
                let k = m * i_len + i;
                if mask[k] && (yc[(m, i)] - recon[(m, i)]).abs() > p.suspect_sigmas * sigma {
                    keep[k] = false;
                }
            }
        }
    }
    if !keep.iter().any(|&k| k) {
        return mask.to_vec();
    }
    keep
}

/// One coordinate slice at a time of the tensor a start describes.
struct Reconstruction<'a> {
    init: &'a InitFactors,
    scaled: Mat<f64>,
    recon: Mat<f64>,
}

impl<'a> Reconstruction<'a> {
    fn new(init: &'a InitFactors) -> Self {
        let (m_len, i_len, r) = (init.a1.nrows(), init.a2.nrows(), init.a2.ncols());
        Self {
            init,
            scaled: Mat::zeros(i_len, r),
            recon: Mat::zeros(m_len, i_len),
        }
    }

    /// `A1 diag(A3[c, :]) A2ᵀ`, the `M x I` slice of coordinate `c`.
    fn slice(&mut self, c: usize) -> &Mat<f64> {
        let init = self.init;
        for j in 0..init.a2.ncols() {
            let w = init.a3[(c, j)];
            for i in 0..init.a2.nrows() {
                self.scaled[(i, j)] = w * init.a2[(i, j)];
            }
        }
        matmul(
            self.recon.as_mut(),
            Accum::Replace,
            init.a1.as_ref(),
            self.scaled.transpose(),
            1.0,
            Par::Seq,
        );
        &self.recon
    }
}

/// The residuals of a start on the observed cells, per coordinate (in mask order).
pub(crate) fn start_residuals(
    y: &[Mat<f64>; 3],
    mask: &[bool],
    init: &InitFactors,
) -> [Vec<f64>; 3] {
    let i_len = y[0].ncols();
    let mut recon = Reconstruction::new(init);
    std::array::from_fn(|c| {
        let recon = recon.slice(c);
        mask.iter()
            .enumerate()
            .filter(|&(_, &o)| o)
            .map(|(k, _)| y[c][(k / i_len, k % i_len)] - recon[(k / i_len, k % i_len)])
            .collect()
    })
}

/// Whether start `b` fits the observed cells clearly better than `a` (by `InitParams::blob_start_margin`),
/// robustly: the sum over cells and coordinates of the squared residual in units of sigma,
/// each capped at `suspect_sigmas²` (a Gaussian with a flat floor for outliers, whatever
/// their size). Sigma is, per coordinate, the smaller robust spread of the two starts'
/// residuals (at least `floor`). A start that bends towards a blob of outliers pays the cap
/// on the many cells around it that it no longer fits; one that ignores the blob pays it only
/// on the blob.
pub(crate) fn second_fits_better(
    a: &[Vec<f64>; 3],
    b: &[Vec<f64>; 3],
    floor: [f64; 3],
    p: &InitParams,
) -> bool {
    let cap = p.suspect_sigmas * p.suspect_sigmas;
    let mut scratch = Vec::with_capacity(a[0].len());
    let mut spread = |r: &[f64]| {
        scratch.clear();
        scratch.extend(r.iter().map(|v| v.abs()));
        MAD_TO_SIGMA * median_in_place(&mut scratch)
    };
    let (mut loss_a, mut loss_b) = (0.0, 0.0);
    for c in 0..3 {
        let sigma = spread(&a[c])
            .min(spread(&b[c]))
            .max(floor[c])
            .max(f64::MIN_POSITIVE);
        let loss =
            |r: &[f64]| -> f64 { r.iter().map(|v| (v * v / (sigma * sigma)).min(cap)).sum() };
        loss_a += loss(&a[c]);
        loss_b += loss(&b[c]);
    }
    loss_b < p.blob_start_margin * loss_a
}

/// Scales each component so that its three factor columns have equal norms (the product is
/// unchanged); components with a zero column are left alone.
pub(crate) fn balance_columns(a1: &mut Mat<f64>, a2: &mut Mat<f64>, a3: &mut Mat<f64>) {
    for j in 0..a1.ncols() {
        let norms = [
            a1.col(j).norm_l2(),
            a2.col(j).norm_l2(),
            a3.col(j).norm_l2(),
        ];
        if norms.iter().any(|n| !(*n > 0.0 && n.is_finite())) {
            continue;
        }
        let g = (norms[0] * norms[1] * norms[2]).cbrt();
        for (mat, n) in [
            (&mut *a1, norms[0]),
            (&mut *a2, norms[1]),
            (&mut *a3, norms[2]),
        ] {
            let s = g / n;
            for v in mat.col_as_slice_mut(j) {
                *v *= s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fully observed swath of `z`: x the bin, y the ping, as beam geometry gives them.
    fn swath(z: Mat<f64>) -> ([Mat<f64>; 3], Vec<bool>) {
        let (m_len, i_len) = (z.nrows(), z.ncols());
        let grid = |f: &dyn Fn(usize, usize) -> f64| Mat::<f64>::from_fn(m_len, i_len, f);
        let y = [grid(&|_, i| i as f64), grid(&|m, _| m as f64), z];
        (y, vec![true; m_len * i_len])
    }

    /// The coarse pass takes every fish of a dense school standing metres above a sloping
    /// seafloor, which the 5 x 5 median lets through.
    #[test]
    fn coarse_pass_takes_the_school_the_local_median_misses() {
        use rand::RngExt;
        let (m_len, i_len) = (128, 192);
        let mut rng = StdRng::seed_from_u64(11);
        let mut fish = vec![false; m_len * i_len];
        let z = Mat::<f64>::from_fn(m_len, i_len, |m, i| {
            let floor = 0.02 * m as f64 - 0.01 * i as f64 + 0.05 * sample_normal(&mut rng);
            let d2 = ((m as f64 - 40.0) / 12.0).powi(2) + ((i as f64 - 60.0) / 18.0).powi(2);
            if d2 < 1.0 && rng.random::<f64>() < 0.8 {
                fish[m * i_len + i] = true;
                floor + 15.0 + 2.0 * (1.0 - d2).sqrt()
            } else {
                floor
            }
        });
        let (y, mask) = swath(z);
        let found = init_mask(&y, &mask, [1e-3; 3], &InitParams::default());
        let taken = |keep: &[bool]| (0..m_len * i_len).filter(|&k| fish[k] && !keep[k]).count();
        let n_fish = fish.iter().filter(|&&f| f).count();
        let by_median = taken(&found.keep);
        assert!(
            2 * by_median < n_fish,
            "the 5 x 5 median alone takes {by_median} of {n_fish} fish: the test needs a school it cannot see"
        );
        let blobs = found.blobs.expect("the coarse pass finds the school");
        assert_eq!(taken(&blobs), n_fish, "every fish is a suspect");
    }

    /// On strongly curved relief the tile median lags the surface at the block's edges, but no
    /// ping and no bin loses most of its cells to the coarse pass: where it would, the coarse
    /// seafloor is wrong, not the data. (Without the rule ping 140 loses 96 of its 100 cells
    /// here; with it the pass takes nothing on this relief.)
    #[test]
    fn coarse_pass_never_takes_most_of_a_ping_or_bin() {
        let (m_len, i_len) = (200, 100);
        let mut rng = StdRng::seed_from_u64(5);
        let z = Mat::<f64>::from_fn(m_len, i_len, |m, i| {
            let (u, v) = (m as f64 / 20.0, i as f64 / 15.0);
            0.2 * u.sin() * v.cos() + (m as f64 / 25.0).exp() + 0.05 * sample_normal(&mut rng)
        });
        let (y, mask) = swath(z);
        let found = init_mask(&y, &mask, [1e-3; 3], &InitParams::default());
        let Some(blobs) = found.blobs else {
            return; // nothing taken at all: nothing to check
        };
        let coarse = |k: usize| found.keep[k] && !blobs[k];
        for m in 0..m_len {
            let n = (0..i_len).filter(|&i| coarse(m * i_len + i)).count();
            assert!(2 * n <= i_len, "ping {m}: {n} of {i_len} cells taken");
        }
        for i in 0..i_len {
            let n = (0..m_len).filter(|&m| coarse(m * i_len + i)).count();
            assert!(2 * n <= m_len, "bin {i}: {n} of {m_len} cells taken");
        }
    }

    /// The choice between starts: one that bent a band of pings towards a blob (a metre off
    /// on 5,000 cells) loses to one that leaves the blob (400 cells 14 m off) unfitted, and
    /// the order of the arguments does not matter.
    #[test]
    fn the_start_that_leaves_the_blob_fits_better() {
        let mut rng = StdRng::seed_from_u64(9);
        let n = 60_000;
        let noise = |rng: &mut StdRng| 0.05 * sample_normal(rng);
        let mut bent: Vec<f64> = (0..n).map(|_| noise(&mut rng)).collect();
        let mut left: Vec<f64> = (0..n).map(|_| noise(&mut rng)).collect();
        for r in &mut bent[..5000] {
            *r += 1.0;
        }
        for r in &mut left[5000..5400] {
            *r += 14.0;
        }
        let exact = |len: usize| vec![0.0; len];
        let a = [exact(n), exact(n), bent];
        let b = [exact(n), exact(n), left];
        let floor = [1e-3; 3];
        assert!(second_fits_better(&a, &b, floor, &InitParams::default()));
        assert!(!second_fits_better(&b, &a, floor, &InitParams::default()));
    }

    /// The fine pass's window is sized at run time: for every half-width its residuals are the
    /// value less the direct median of the observed cells within that many cells.
    #[test]
    fn local_median_residuals_follow_the_window_size() {
        let mut rng = StdRng::seed_from_u64(4);
        let (m_len, i_len) = (23, 17);
        let y = Mat::<f64>::from_fn(m_len, i_len, |_, _| (sample_normal(&mut rng) * 8.0).round());
        let mask: Vec<bool> = (0..m_len * i_len)
            .map(|_| sample_normal(&mut rng) > -0.8)
            .collect();
        for half in 0..=4 {
            let side = 2 * half + 1;
            let mut window = SortedWindow::new(side * side);
            let mut resid = vec![0.0; m_len * i_len];
            local_median_residuals(&y, &mask, half, &mut window, &mut resid);
            for m in 0..m_len {
                for i in (0..i_len).filter(|&i| mask[m * i_len + i]) {
                    let mut direct = Vec::new();
                    for mm in m.saturating_sub(half)..(m + half + 1).min(m_len) {
                        for ii in i.saturating_sub(half)..(i + half + 1).min(i_len) {
                            if mask[mm * i_len + ii] {
                                direct.push(y[(mm, ii)]);
                            }
                        }
                    }
                    let want = y[(m, i)] - super::median_in_place(&mut direct);
                    assert_eq!(
                        resid[m * i_len + i].to_bits(),
                        want.to_bits(),
                        "half {half}"
                    );
                }
            }
        }
    }

    /// The sliding window gives exactly the median of the gathered 5 x 5 neighbourhood, with
    /// holes, repeated values and the block's edges.
    #[test]
    fn sliding_median_matches_the_direct_one() {
        let mut rng = StdRng::seed_from_u64(3);
        for (m_len, i_len) in [(1, 1), (3, 7), (17, 9), (40, 33)] {
            let y = Mat::<f64>::from_fn(m_len, i_len, |_, _| {
                (sample_normal(&mut rng) * 4.0).round() / 4.0
            });
            let mask: Vec<bool> = (0..m_len * i_len)
                .map(|_| sample_normal(&mut rng) > -1.0)
                .collect();
            let mut window = SortedWindow::new(25);
            for i in 0..i_len {
                for m in 0..m_len {
                    let mut direct = Vec::new();
                    window.clear();
                    for mm in m.saturating_sub(2)..(m + 3).min(m_len) {
                        for ii in i.saturating_sub(2)..(i + 3).min(i_len) {
                            if mask[mm * i_len + ii] {
                                direct.push(y[(mm, ii)]);
                                window.insert(y[(mm, ii)]);
                            }
                        }
                    }
                    let expected = super::median_in_place(&mut direct);
                    assert_eq!(window.median().to_bits(), expected.to_bits());
                }
            }
            // And through `init_mask`'s sliding order: removing what was inserted empties it.
            let y3 = [y.clone(), y.clone(), y];
            let keep = init_mask(&y3, &mask, [0.0; 3], &InitParams::default()).keep;
            assert!(keep.iter().zip(&mask).all(|(&k, &o)| !k || o));
        }
    }
}
