//! The real-data evaluation (`swathclean-eval --real DIR`): real multibeam files with faults
//! planted the way the world makes them, scored against the real soundings.
//!
//! Each folder of `DIR` holds one file: its CSV conversion if it has one (`ping,beam,x,y,z`
//! with z depth positive down as in `shared/realdata`, or `ping,beam,x,y,depth`), else a
//! Kongsberg `.all` or `.kmall` or GSF file, recognised by its content and read as
//! `swathclean clean` reads it; a folder with neither, or whose file cannot be read, is listed
//! with the reason (`RealDir::not_read`) and the others are evaluated.
//! Each file's sonar-valid soundings are the reference (its own flag columns name the
//! invalid detections: Kongsberg `.all` `detect_info` bit 7, `.kmall` `detection_type` 2, GSF
//! `beam_flag` other than 0; a sonar file's reader marks the same). The file is cut into
//! blocks of `RealParams::block_pings` pings, gridded one cell per ping and beam, and into
//! each block this module plants, seeded: random
//! and block holes (the held-out soundings score the hole fill), gross errors above (water
//! column) and below (multipath), fish-school blobs (compact patches lifted together) and
//! spikes inside the noise band. Every method sees the same planted block.

use crate::baselines::{self, Estimate, Input, Method, median};
use anyhow::Context;
use rand::{RngExt, SeedableRng, rngs::StdRng};
use std::path::{Path, PathBuf};
use swathclean_core::block::{BlockParams, CleanedBlock, clean_block};
use swathclean_core::grid::{GridParams, Gridded, tensorize};
use swathclean_core::ping::Ping;
use swathclean_formats::{Soundings, Vertical, to_pings};

/// How the real-data evaluation runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RealParams {
    /// Pings per block (the service's default block length).
    pub block_pings: usize,
    /// At most this many pings of each file (`--quick`: one block), `None`: all.
    pub max_pings: Option<usize>,
    /// Seed of the planted faults.
    pub seed: u64,
    /// Fraction of cells made holes, drawn per block from this range.
    pub hole_fraction: (f64, f64),
    /// Fraction of the remaining cells given a gross error above the seafloor.
    pub above_fraction: f64,
    /// Fraction given a gross error below (multipath).
    pub below_fraction: f64,
    /// Fish-school blobs per block.
    pub fish_per_block: usize,
    /// Fraction given a spike inside the noise band.
    pub spike_fraction: f64,
    /// The tolerance of the `median-0.15m` baseline, metres.
    pub median_tolerance_m: f64,
    /// Rows of cells the page's picture of a block draws at least (`verdict_picture`), each
    /// ping repeated to reach them, so that a block of 4 pings is no thin line.
    pub picture_min_rows: usize,
}

impl Default for RealParams {
    fn default() -> Self {
        Self {
            block_pings: 256,
            max_pings: None,
            seed: 27,
            hole_fraction: (0.10, 0.25),
            above_fraction: 0.015,
            below_fraction: 0.005,
            fish_per_block: 2,
            spike_fraction: 0.005,
            median_tolerance_m: 0.15,
            picture_min_rows: 96,
        }
    }
}

impl RealParams {
    /// `--quick`: the first block of each file.
    pub fn quick() -> Self {
        Self {
            max_pings: Some(256),
            ..Self::default()
        }
    }
}

/// A real file's sonar-valid soundings as pings (elevation positive up).
#[derive(Debug, Clone)]
pub struct RealFile {
    /// The folder's name.
    pub name: String,
    /// The pings, in ping order, with the sonar-valid soundings only.
    pub pings: Vec<Ping>,
    /// Soundings in the file, and how many the sonar called invalid.
    pub n_rows: usize,
    /// Soundings the sonar called invalid (left out of the reference).
    pub n_invalid: usize,
    /// A simulated survey put beside the real files (`simulated_files`), not pooled with them.
    pub simulated: bool,
    /// What the reader decided that the page should say (a vertical read as elevation).
    pub notes: Vec<String>,
}

/// Whether a row is a sonar-valid detection, by the file's flag columns (see the module docs).
fn sonar_valid(columns: &[String], fields: &[f64]) -> bool {
    let get = |name: &str| columns.iter().position(|c| c == name).map(|k| fields[k]);
    if let Some(f) = get("beam_flag") {
        return f == 0.0;
    }
    if let Some(f) = get("detect_info") {
        return (f as u32) & 0x80 == 0;
    }
    if let Some(f) = get("detection_type") {
        return f != 2.0;
    }
    true
}

/// Reads a CSV conversion: `ping,beam,x,y,z,...` with z depth positive down as in the shared
/// ones (a `z` almost wholly below 0 can only be elevation, and is read so, with a note), or
/// `ping,beam,x,y,depth,...`; the sonar's invalid detections by its flag columns. A cleaner's
/// output (a `flag` or `residual_m` column, as `swathclean clean --soundings` writes) is
/// refused: its rejects are no sonar's flags.
pub fn read_csv(path: &Path, max_pings: Option<usize>) -> anyhow::Result<RealFile> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let columns: Vec<String> = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    anyhow::ensure!(
        columns.len() >= 5
            && columns[..4] == ["ping", "beam", "x", "y"]
            && (columns[4] == "z" || columns[4] == "depth"),
        "{} line 1: the header does not start with ping,beam,x,y,z or ping,beam,x,y,depth",
        path.display()
    );
    anyhow::ensure!(
        !columns.iter().any(|c| c == "flag" || c == "residual_m"),
        "{} line 1: a cleaner's output (a flag or residual_m column), not a sonar's soundings",
        path.display()
    );
    let across_col = columns.iter().position(|c| c == "across_m");
    let mut s = Soundings {
        vertical: Vertical::Depth,
        ..Soundings::default()
    };
    let (mut n_rows, mut n_invalid) = (0, 0);
    let mut first_ping = None;
    for (l, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<f64> = line
            .split(',')
            .map(|f| f.trim().parse::<f64>().unwrap_or(f64::NAN))
            .collect();
        anyhow::ensure!(
            fields.len() == columns.len(),
            "{} line {}: {} fields",
            path.display(),
            l + 2,
            fields.len()
        );
        let ping = fields[0] as u64;
        let first = *first_ping.get_or_insert(ping);
        if max_pings.is_some_and(|m| ping >= first + m as u64) {
            break;
        }
        n_rows += 1;
        let finite = fields[2..5].iter().all(|v| v.is_finite());
        if !finite || !sonar_valid(&columns, &fields) {
            n_invalid += 1;
            continue;
        }
        s.ping.push(ping);
        s.beam.push(fields[1] as u32);
        s.xyz.push([fields[2], fields[3], -fields[4]]);
        s.across.push(across_col.map(|k| fields[k]));
        s.intensity.push(0.0);
    }
    // A column `z` is depth in the shared conversions. Where almost all of it is below 0 it
    // cannot be depth below the sonar (a survey over drying ground has some of it below 0,
    // not nearly all), so it is taken as elevation, and the page says so.
    let below = s.xyz.iter().filter(|p| p[2] > 0.0).count();
    let mut notes = Vec::new();
    if columns[4] == "z" && below as f64 > ELEVATION_SHARE * s.xyz.len() as f64 {
        let note = format!(
            "{}: column z is below 0 at {below} of its {} soundings: read as elevation, positive up",
            path.display(),
            s.xyz.len()
        );
        eprintln!("{note}");
        notes.push(note);
        for p in &mut s.xyz {
            p[2] = -p[2];
        }
    }
    let mut file = real_file(path, &s, n_rows, n_invalid)?;
    file.notes = notes;
    Ok(file)
}

/// The share of a CSV's `z` below 0 above which it is read as elevation (dimensionless).
const ELEVATION_SHARE: f64 = 0.95;

/// Reads a Kongsberg `.all` or `.kmall` or GSF file (by its content) as `swathclean clean`
/// does (`sonar::PingReader`, `sonar::LocalFrame`), keeping its sonar-valid soundings; damaged
/// datagrams or records are skipped and counted on stderr.
pub fn read_sonar(path: &Path, max_pings: Option<usize>) -> anyhow::Result<RealFile> {
    use swathclean_core::ping::INVALID_QUALITY;
    use swathclean_formats::sonar::{LocalFrame, PingReader, SNIFF_BYTES, sniff};
    let format = sniff(&head(path, SNIFF_BYTES)?).with_context(|| {
        format!(
            "{}: not a Kongsberg .all or .kmall or GSF file",
            path.display()
        )
    })?;
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut s = Soundings {
        vertical: Vertical::Depth,
        ..Soundings::default()
    };
    let (mut n_rows, mut n_invalid, mut skipped) = (0, 0, 0usize);
    let mut first_error: Option<String> = None;
    let mut skip = |e: String| {
        skipped += 1;
        if skipped <= ERRORS_SHOWN {
            eprintln!("{}: skipped: {e}", path.display());
        }
        first_error.get_or_insert(e);
    };
    let mut frame = LocalFrame::default();
    let mut seq = 0u64;
    for item in PingReader::new(format, std::io::BufReader::with_capacity(1 << 16, file)) {
        let raw = match item {
            Ok(raw) => raw,
            Err(e) => {
                skip(e.to_string());
                continue;
            }
        };
        if max_pings.is_some_and(|m| seq >= m as u64) {
            break;
        }
        // More beams than any sonar forms: a damaged count, as `swathclean clean` skips it.
        if raw.beams.len() > swathclean_core::ping::MAX_BEAMS {
            skip(format!(
                "ping {} has {} beams, more than a ping may have",
                raw.ping_counter,
                raw.beams.len()
            ));
            continue;
        }
        let ping = frame.ping(&raw, seq);
        for b in &ping.beams {
            n_rows += 1;
            let xyz = ping.world(b);
            if b.quality == INVALID_QUALITY || !xyz.iter().all(|v| v.is_finite()) {
                n_invalid += 1;
                continue;
            }
            s.ping.push(seq);
            s.beam.push(b.beam);
            s.xyz.push(xyz);
            s.across.push(Some(f64::from(b.across_m)));
            s.intensity.push(0.0);
        }
        seq += 1;
    }
    let mut notes = Vec::new();
    if let Some(e) = &first_error {
        let note = format!(
            "{}: {skipped} damaged datagrams, records or pings skipped, the first: {e}",
            path.display()
        );
        eprintln!("{note}");
        notes.push(note);
    }
    anyhow::ensure!(
        !s.is_empty(),
        "{}: no sonar-valid sounding in {seq} pings{}",
        path.display(),
        first_error.map_or_else(String::new, |e| format!(
            " ({skipped} skipped, the first: {e})"
        ))
    );
    let mut file = real_file(path, &s, n_rows, n_invalid)?;
    file.notes = notes;
    Ok(file)
}

/// Damaged parts of a sonar file named on stderr, at most (count).
const ERRORS_SHOWN: usize = 20;

/// The file at `path` of the soundings `s` read from its `n_rows` rows, `n_invalid` of them
/// left out as sonar-invalid.
fn real_file(
    path: &Path,
    s: &Soundings,
    n_rows: usize,
    n_invalid: usize,
) -> anyhow::Result<RealFile> {
    Ok(RealFile {
        name: folder_name(path),
        pings: to_pings(s)?.pings,
        n_rows,
        n_invalid,
        simulated: false,
        notes: Vec::new(),
    })
}

/// The first `n` bytes of the file at `path` (all of a shorter one).
fn head(path: &Path, n: usize) -> anyhow::Result<Vec<u8>> {
    use std::io::Read as _;
    let mut head = Vec::with_capacity(n);
    std::fs::File::open(path)
        .and_then(|f| f.take(n as u64).read_to_end(&mut head))
        .with_context(|| format!("reading {}", path.display()))?;
    Ok(head)
}

/// The name of the folder holding `path`.
fn folder_name(path: &Path) -> String {
    path.parent().and_then(|p| p.file_name()).map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into(),
    )
}

/// What `read_dir` found.
#[derive(Debug, Clone, Default)]
pub struct RealDir {
    /// One file per folder read, sorted by folder name.
    pub files: Vec<RealFile>,
    /// The folders not read, each with the reason.
    pub not_read: Vec<(String, String)>,
}

impl RealDir {
    /// The folders not read and what the readers noted, as the last paragraphs of a page
    /// (empty if every folder was read without a note).
    pub fn markdown(&self) -> String {
        let mut out = String::new();
        if !self.not_read.is_empty() {
            out.push_str("\nFolders not read, and why:\n\n");
            for (folder, why) in &self.not_read {
                out.push_str(&format!("- `{folder}`: {why}\n"));
            }
        }
        let notes: Vec<&String> = self.files.iter().flat_map(|f| &f.notes).collect();
        if !notes.is_empty() {
            out.push_str("\nWhat the readers noted:\n\n");
            for n in notes {
                out.push_str(&format!("- {n}\n"));
            }
        }
        out
    }

    /// The same for a page's JSON: `not_read` (folder, reason) and `notes`, each only if any.
    pub fn add_to_json(&self, json: &mut serde_json::Value) {
        if !self.not_read.is_empty() {
            json["not_read"] = serde_json::json!(self.not_read);
        }
        let notes: Vec<&String> = self.files.iter().flat_map(|f| &f.notes).collect();
        if !notes.is_empty() {
            json["notes"] = serde_json::json!(notes);
        }
    }
}

/// The file of every folder of `dir` (see the module docs), sorted by folder name; an error
/// only if `dir` cannot be listed or no folder could be read.
pub fn read_dir(dir: &Path, max_pings: Option<usize>) -> anyhow::Result<RealDir> {
    let folders = entries(dir, Path::is_dir)?;
    let mut out = RealDir::default();
    for f in folders {
        let name = f
            .file_name()
            .map_or_else(|| f.display().to_string(), |n| n.to_string_lossy().into());
        match read_folder(&f, max_pings) {
            Ok(file) => out.files.push(file),
            Err(e) => {
                eprintln!("{}: not read: {e:#}", f.display());
                out.not_read.push((name, format!("{e:#}")));
            }
        }
    }
    anyhow::ensure!(
        !out.files.is_empty(),
        "{}: no folder with a file that could be read",
        dir.display()
    );
    Ok(out)
}

/// The entries of `dir` that `keep`, sorted by name.
fn entries(dir: &Path, keep: fn(&Path) -> bool) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| keep(p))
        .collect();
    paths.sort();
    Ok(paths)
}

/// The folder's first CSV by name that reads, else its first sonar file (by content) that
/// does; the reasons of every one that did not if none did.
fn read_folder(folder: &Path, max_pings: Option<usize>) -> anyhow::Result<RealFile> {
    let paths = entries(folder, Path::is_file)?;
    let mut why = Vec::new();
    for csv in paths
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")))
    {
        match read_csv(csv, max_pings) {
            Ok(file) => return Ok(file),
            Err(e) => why.push(format!("{e:#}")),
        }
    }
    for p in &paths {
        let h = head(p, swathclean_formats::sonar::SNIFF_BYTES)?;
        if swathclean_formats::sonar::sniff(&h).is_some() {
            match read_sonar(p, max_pings) {
                Ok(file) => return Ok(file),
                Err(e) => why.push(format!("{e:#}")),
            }
        }
    }
    if why.is_empty() {
        anyhow::bail!("no CSV and no Kongsberg .all or .kmall or GSF file");
    }
    anyhow::bail!("{}", why.join("; "))
}

/// The range noise of a simulated survey: its level at nadir and its shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulatedNoise {
    /// `Faults::range_noise_m`, metres.
    pub range_noise_m: f64,
    /// `Faults::noise_shape`.
    pub shape: swathclean_sim::NoiseShape,
}

impl Default for SimulatedNoise {
    /// The simulator's default: 0.05 m at nadir, Gaussian.
    fn default() -> Self {
        Self {
            range_noise_m: swathclean_sim::Faults::default().range_noise_m,
            shape: swathclean_sim::NoiseShape::default(),
        }
    }
}

/// The simulator's default survey (`SceneConfig::default`: 50 m of water, 512 beams) on
/// `terrain` of `texture` (if rough) for `pings` pings, with range noise `noise` and no other
/// fault.
pub fn simulated_scene(
    terrain: swathclean_sim::Terrain,
    texture: swathclean_sim::Texture,
    pings: usize,
    noise: SimulatedNoise,
) -> swathclean_sim::SceneConfig {
    use swathclean_sim::{Faults, SceneConfig};
    SceneConfig {
        pings,
        terrain,
        texture,
        faults: Faults {
            range_noise_m: noise.range_noise_m,
            noise_shape: noise.shape,
            ..Faults::none()
        },
        ..SceneConfig::default()
    }
}

/// The simulator's default survey on smooth and on rough terrain (`simulated_scene`), for
/// `pings` pings, with its default range noise and texture and, given `real_like`, again with
/// that noise and (on the rough terrain) that texture: scored as a real file is, so that its
/// rows and its residuals' statistics stand beside the real files'.
pub fn simulated_files(
    pings: usize,
    real_like: Option<(SimulatedNoise, swathclean_sim::Texture)>,
) -> Vec<RealFile> {
    use swathclean_sim::{Terrain, Texture};
    let default = (SimulatedNoise::default(), Texture::default());
    let mut scenes = vec![
        (Terrain::Smooth, "simulator smooth", default),
        (Terrain::Rough, "simulator rough", default),
    ];
    if let Some(fitted) = real_like {
        scenes.push((Terrain::Smooth, "simulator real-like smooth", fitted));
        scenes.push((Terrain::Rough, "simulator real-like rough", fitted));
    }
    scenes
        .into_iter()
        .map(|(terrain, name, (noise, texture))| {
            let survey = swathclean_sim::simulate(&simulated_scene(terrain, texture, pings, noise));
            let n_rows = survey.pings.iter().map(|p| p.beams.len()).sum();
            RealFile {
                name: name.into(),
                pings: survey.pings,
                n_rows,
                n_invalid: 0,
                simulated: true,
                notes: Vec::new(),
            }
        })
        .collect()
}

/// What was planted into a sounding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Planted {
    /// Nothing: a real, sonar-valid sounding.
    Real,
    /// A gross error above the seafloor (water column).
    Above,
    /// A gross error below (multipath).
    Below,
    /// Part of a fish-school blob.
    Fish,
    /// A spike inside the noise band.
    Spike,
}

impl Planted {
    /// A gross error: above, below or fish.
    pub fn is_gross(self) -> bool {
        matches!(self, Self::Above | Self::Below | Self::Fish)
    }
}

/// A block with its faults.
#[derive(Debug, Clone)]
pub struct PlantedBlock {
    /// The pings with the holes taken out and the errors added.
    pub pings: Vec<Ping>,
    /// What was planted into each of their soundings (ping by ping, beam by beam).
    pub kind: Vec<Planted>,
    /// The held-out soundings: block ping, beam number, real elevation.
    pub held_out: Vec<(usize, u32, f64)>,
    /// The reference's residuals to its own 5 x 5 median: the real noise and texture, before
    /// planting.
    pub reference: ResidualGrid,
}

/// The size of a gross error at `depth_m`: log-uniform from max(0.3 m, 2 % of the depth) to
/// max(3 m, 20 % of the depth), metres.
fn gross_size(rng: &mut StdRng, depth_m: f64) -> f64 {
    let lo = (0.3f64).max(0.02 * depth_m);
    let hi = (3.0f64).max(0.2 * depth_m);
    (lo.ln() + rng.random::<f64>() * (hi.ln() - lo.ln())).exp()
}

/// Plants faults into one block of reference pings (see the module docs).
pub fn plant(pings: &[Ping], params: &RealParams, rng: &mut StdRng) -> PlantedBlock {
    let g = tensorize(pings, &GridParams::default());
    let (np, nb) = (g.n_pings, g.n_bins);
    let n = np * nb;
    // The sounding of each cell (one per ping and beam; the first if a beam repeats).
    let mut sounding_of = vec![usize::MAX; n];
    for (s, c) in g.cell_of.iter().enumerate() {
        if let Some(c) = c {
            let c = *c as usize;
            if sounding_of[c] == usize::MAX {
                sounding_of[c] = s;
            }
        }
    }
    let z = baselines::grid_z(&g);
    // The noise band per bin: robust sigma of z about the 5 x 5 median.
    let reference = residual_grid(&g);
    let band: Vec<f64> = (0..nb)
        .map(|i| {
            let r: Vec<f64> = (0..np)
                .map(|m| reference.residual_m[m * nb + i])
                .filter(|r| !r.is_nan())
                .collect();
            baselines::robust_sigma(&r)
        })
        .collect();
    let observed: Vec<usize> = (0..n).filter(|&k| g.mask[k]).collect();
    // Holes: a share as blocks (a run of pings over a run of beams), the rest one by one.
    let mut hole = vec![false; n];
    let target = (rng.random_range(params.hole_fraction.0..params.hole_fraction.1)
        * observed.len() as f64) as usize;
    let mut holes = 0;
    while holes < target / 2 && np > 2 && nb > 4 {
        let h = rng.random_range(2..=10.min(np));
        let w = rng.random_range(4..=(nb / 8).clamp(4, 40).min(nb));
        let (m0, i0) = (rng.random_range(0..=np - h), rng.random_range(0..=nb - w));
        for m in m0..m0 + h {
            for i in i0..i0 + w {
                let k = m * nb + i;
                if g.mask[k] && !hole[k] {
                    hole[k] = true;
                    holes += 1;
                }
            }
        }
    }
    while holes < target {
        let k = observed[rng.random_range(0..observed.len())];
        if !hole[k] {
            hole[k] = true;
            holes += 1;
        }
    }
    // Errors on the cells left.
    let mut kind = vec![Planted::Real; n];
    let mut lift = vec![0.0; n];
    let depth = |k: usize| -(z[k] + g.origin[2]);
    let left: Vec<usize> = observed.iter().copied().filter(|&k| !hole[k]).collect();
    for _ in 0..params.fish_per_block {
        if left.is_empty() {
            break;
        }
        let c = left[rng.random_range(0..left.len())];
        let (cm, ci) = ((c / nb) as f64, (c % nb) as f64);
        let r: f64 = rng.random_range(1.5..3.5);
        let size = gross_size(rng, depth(c)).min(0.8 * depth(c));
        let reach = r.ceil() as usize;
        for m in (c / nb).saturating_sub(reach)..(c / nb + reach + 1).min(np) {
            for i in (c % nb).saturating_sub(reach)..(c % nb + reach + 1).min(nb) {
                let k = m * nb + i;
                let d2 = (m as f64 - cm).powi(2) + (i as f64 - ci).powi(2);
                if g.mask[k] && !hole[k] && d2 <= r * r {
                    kind[k] = Planted::Fish;
                    lift[k] = size * rng.random_range(0.8..1.2);
                }
            }
        }
    }
    for &k in &left {
        if kind[k] != Planted::Real {
            continue;
        }
        let u: f64 = rng.random();
        if u < params.above_fraction {
            kind[k] = Planted::Above;
            lift[k] = gross_size(rng, depth(k)).min(0.8 * depth(k));
        } else if u < params.above_fraction + params.below_fraction {
            kind[k] = Planted::Below;
            lift[k] = -gross_size(rng, depth(k));
        } else if u < params.above_fraction + params.below_fraction + params.spike_fraction {
            kind[k] = Planted::Spike;
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            lift[k] = sign * rng.random_range(1.5..3.0) * band[k % nb];
        }
    }
    // The planted pings, sounding by sounding.
    let mut out_kind = Vec::new();
    let mut held_out = Vec::new();
    let mut s = 0usize;
    let mut planted = Vec::with_capacity(pings.len());
    for (p, ping) in pings.iter().enumerate() {
        let mut beams = Vec::with_capacity(ping.beams.len());
        for b in &ping.beams {
            let cell = g.cell_of[s].map(|c| c as usize);
            s += 1;
            match cell {
                Some(k) if sounding_of[k] == s - 1 && hole[k] => {
                    held_out.push((p, b.beam, ping.world(b)[2]));
                }
                Some(k) if sounding_of[k] == s - 1 => {
                    let mut b = *b;
                    b.dz_m += lift[k] as f32;
                    beams.push(b);
                    out_kind.push(kind[k]);
                }
                _ => {
                    beams.push(*b);
                    out_kind.push(Planted::Real);
                }
            }
        }
        planted.push(Ping::new(ping.header, beams));
    }
    PlantedBlock {
        pings: planted,
        kind: out_kind,
        held_out,
        reference,
    }
}

/// The residuals of a gridded block's elevations to their own 5 x 5 median (`median::RADIUS`):
/// the noise and the texture finer than the median, before anything is planted.
pub fn residual_grid(g: &Gridded) -> ResidualGrid {
    let z = baselines::grid_z(g);
    let smooth = median::filter(z, &g.mask, g.n_pings, g.n_bins, median::RADIUS);
    let known = |k: usize, v: f64| if g.mask[k] { v } else { f64::NAN };
    ResidualGrid {
        n_pings: g.n_pings,
        n_bins: g.n_bins,
        residual_m: (0..z.len()).map(|k| known(k, z[k] - smooth[k])).collect(),
        surface_m: (0..z.len()).map(|k| known(k, smooth[k])).collect(),
    }
}

/// The residuals of one block's reference soundings to their 5 x 5 median, on its grid.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResidualGrid {
    /// Pings of the grid (rows).
    pub n_pings: usize,
    /// Bins of the grid (columns, across track).
    pub n_bins: usize,
    /// Residual of each cell, metres, ping by ping; NaN where the cell has no sounding.
    pub residual_m: Vec<f64>,
    /// The 5 x 5 median surface at each cell, elevation in metres; NaN where the cell has no
    /// sounding.
    pub surface_m: Vec<f64>,
}

impl ResidualGrid {
    /// Each known residual with its position across the swath, 0 to 1.
    fn with_across(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        let last_bin = (self.n_bins.max(2) - 1) as f64;
        self.residual_m
            .iter()
            .enumerate()
            .filter(|(_, r)| !r.is_nan())
            .map(move |(k, &r)| (r, (k % self.n_bins.max(1)) as f64 / last_bin))
    }
}

/// The statistics of a file's residuals that a simulator should reproduce (`residual_stats`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ResidualStats {
    /// Robust sigma of the residuals, metres.
    pub sigma_m: f64,
    /// Share of the residuals beyond 3, 4 and 5 robust sigmas, 0..1.
    pub tail_share: [f64; 3],
    /// Robust sigma in the outer sixths of the swath over the middle third's.
    pub outer_over_inner: f64,
    /// Lag-1 correlation of the residuals clipped at 3 robust sigmas between neighbouring
    /// bins of a ping (across track) and neighbouring pings of a bin (along track).
    pub lag1: [f64; 2],
    /// The same correlation between bins `FAR_ACROSS_CELLS` apart in a ping: what is common
    /// to the whole ping (an offset of it) rather than to neighbours.
    pub far_across: f64,
    /// The terrain's texture: the RMS second difference `s(k - L) - 2 s(k) + s(k + L)` of the
    /// 5 x 5 median surface at each lag L of `TEXTURE_LAGS_CELLS`, across track and along
    /// track, metres; NaN where the grid is too small for the lag.
    pub texture_m: [[f64; TEXTURE_LAGS_CELLS.len()]; 2],
}

/// The lag of `ResidualStats::far_across`, cells: past the noise's own correlation between
/// neighbouring beams, well inside a swath.
pub const FAR_ACROSS_CELLS: usize = 8;

/// The header of a texture table (`texture_cells`) whose first column is `first`.
pub fn texture_header(first: &str) -> String {
    let lags = |side: &str| {
        TEXTURE_LAGS_CELLS
            .map(|l| format!("{side} {l}"))
            .join(" | ")
    };
    format!(
        "| {first} | {} | {} |\n|---|{}",
        lags("across"),
        lags("along"),
        "---|".repeat(2 * TEXTURE_LAGS_CELLS.len())
    )
}

/// The table cells of `stats`' texture over `tvu_m`: across track at each lag, then along.
pub fn texture_cells(stats: &ResidualStats, tvu_m: f64) -> String {
    stats
        .texture_m
        .iter()
        .flatten()
        .map(|t| {
            if t.is_finite() {
                format!("{:.4}", t / tvu_m)
            } else {
                "-".into()
            }
        })
        .collect::<Vec<_>>()
        .join(" | ")
}

/// The lags of `ResidualStats::texture_m`, cells: from about the median's window, where its
/// residual noise still shows, to a sixth of a swath of 200 bins, where the relief shows.
pub const TEXTURE_LAGS_CELLS: [usize; 3] = [2, 8, 32];

impl ResidualStats {
    /// The table cells of the tail shares (%), the outer / inner sigma, the two lag-1
    /// correlations and the far one.
    pub fn cells(&self) -> String {
        format!(
            "{:.2} | {:.3} | {:.4} | {:.2} | {:.2} | {:.2} | {:.2}",
            100.0 * self.tail_share[0],
            100.0 * self.tail_share[1],
            100.0 * self.tail_share[2],
            self.outer_over_inner,
            self.lag1[0],
            self.lag1[1],
            self.far_across
        )
    }
}

/// The statistics of the residual grids of a file's blocks, pooled: robust sigma, tail shares,
/// outer over inner sigma, and the lag-1 and far correlations `sum(a b) / sqrt(sum(a²) sum(b²))`
/// over the pairs of known cells, each residual clipped at 3 robust sigmas so that a
/// few wild ones do not decide it.
pub fn residual_stats(grids: &[ResidualGrid]) -> ResidualStats {
    let all: Vec<(f64, f64)> = grids.iter().flat_map(ResidualGrid::with_across).collect();
    let r: Vec<f64> = all.iter().map(|p| p.0).collect();
    let sigma = baselines::robust_sigma(&r);
    let tail =
        |k: f64| r.iter().filter(|v| v.abs() > k * sigma).count() as f64 / r.len().max(1) as f64;
    let part = |f: &dyn Fn(f64) -> bool| {
        let v: Vec<f64> = all.iter().filter(|p| f(p.1)).map(|p| p.0).collect();
        baselines::robust_sigma(&v)
    };
    let inner = part(&|a| (a - 0.5).abs() < 1.0 / 6.0);
    let outer = part(&|a| (a - 0.5).abs() > 1.0 / 3.0);
    let clip = |v: f64| v.clamp(-3.0 * sigma, 3.0 * sigma);
    let mut sums = [[0.0; 3]; 3];
    for g in grids {
        let at = |m: usize, i: usize| g.residual_m[m * g.n_bins + i];
        for m in 0..g.n_pings {
            for i in 0..g.n_bins {
                let neighbours = [
                    (i + 1 < g.n_bins).then(|| at(m, i + 1)),
                    (m + 1 < g.n_pings).then(|| at(m + 1, i)),
                    (i + FAR_ACROSS_CELLS < g.n_bins).then(|| at(m, i + FAR_ACROSS_CELLS)),
                ];
                for (sum, b) in sums.iter_mut().zip(neighbours) {
                    let (a, Some(b)) = (at(m, i), b) else {
                        continue;
                    };
                    if a.is_nan() || b.is_nan() {
                        continue;
                    }
                    let (a, b) = (clip(a), clip(b));
                    *sum = [sum[0] + a * b, sum[1] + a * a, sum[2] + b * b];
                }
            }
        }
    }
    let [across, along, far_across] = sums.map(|[ab, aa, bb]| {
        if aa > 0.0 && bb > 0.0 {
            ab / (aa * bb).sqrt()
        } else {
            f64::NAN
        }
    });
    ResidualStats {
        sigma_m: sigma,
        tail_share: [tail(3.0), tail(4.0), tail(5.0)],
        outer_over_inner: outer / inner,
        lag1: [across, along],
        far_across,
        texture_m: texture(grids),
    }
}

/// `ResidualStats::texture_m` of `grids`, pooled over their blocks.
fn texture(grids: &[ResidualGrid]) -> [[f64; TEXTURE_LAGS_CELLS.len()]; 2] {
    let mut out = [[f64::NAN; TEXTURE_LAGS_CELLS.len()]; 2];
    for (direction, row) in out.iter_mut().enumerate() {
        for (&lag, cell) in TEXTURE_LAGS_CELLS.iter().zip(row.iter_mut()) {
            let (mut sum, mut n) = (0.0, 0usize);
            for g in grids {
                // One step along the direction, in cells of the ping-major grid, and how many
                // cells there are along it.
                let (step, len) = if direction == 0 {
                    (1, g.n_bins)
                } else {
                    (g.n_bins, g.n_pings)
                };
                for k in 0..g.surface_m.len() {
                    let at = if direction == 0 {
                        k % g.n_bins
                    } else {
                        k / g.n_bins
                    };
                    if at < lag || at + lag >= len {
                        continue;
                    }
                    let d = g.surface_m[k - lag * step] - 2.0 * g.surface_m[k]
                        + g.surface_m[k + lag * step];
                    if d.is_finite() {
                        sum += d * d;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                *cell = (sum / n as f64).sqrt();
            }
        }
    }
    out
}

/// The methods of the real table: ours, its variants that show which stage rejects
/// (`ours-no-tvu-gate`: every statistical outlier rejected, the least offset of `swathclean_core::iho` nil;
/// `ours-no-continuity`: no z outlier restored as terrain, `swathclean_core::continuity` off), and the
/// filters (the 5 x 5 median twice: at 3 robust sigmas and at a fixed tolerance) and CUBE
/// (scored with its node sigma).
pub const METHODS: [&str; 11] = [
    "ours",
    "ours-no-tvu-gate",
    "ours-no-continuity",
    "ours-no-local-verdicts",
    "ours-no-features",
    "no-cleaning",
    "median",
    "median-0.15m",
    "sor-idw",
    "bilateral",
    "cube",
];

/// Sums of one method over blocks.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tally {
    /// Sum of squared z errors in the holes, m², and the holes scored.
    pub hole_sq: f64,
    /// Sum of squared z errors in the holes in units of the order-1a TVU at their depth.
    pub hole_sq_tvu: f64,
    /// Held-out soundings scored.
    pub holes: usize,
    /// Gross errors planted, and rejected.
    pub gross: usize,
    /// Gross errors rejected.
    pub gross_caught: usize,
    /// Spikes inside the noise band planted.
    pub spikes: usize,
    /// Spikes rejected.
    pub spikes_caught: usize,
    /// Real soundings (nothing planted).
    pub real: usize,
    /// Real soundings rejected.
    pub real_rejected: usize,
    /// Held-out soundings inside their cell's 95 % interval (methods with a sigma).
    pub covered: usize,
    /// Held-out soundings with a sigma.
    pub with_sigma: usize,
}

impl Tally {
    fn add(&mut self, o: &Tally) {
        self.hole_sq += o.hole_sq;
        self.hole_sq_tvu += o.hole_sq_tvu;
        self.holes += o.holes;
        self.gross += o.gross;
        self.gross_caught += o.gross_caught;
        self.spikes += o.spikes;
        self.spikes_caught += o.spikes_caught;
        self.real += o.real;
        self.real_rejected += o.real_rejected;
        self.covered += o.covered;
        self.with_sigma += o.with_sigma;
    }

    /// z RMSE in the holes, metres.
    pub fn hole_rmse(&self) -> f64 {
        (self.hole_sq / self.holes.max(1) as f64).sqrt()
    }

    /// z RMSE in the holes in order-1a TVUs (comparable across depths).
    pub fn hole_rmse_tvu(&self) -> f64 {
        (self.hole_sq_tvu / self.holes.max(1) as f64).sqrt()
    }

    /// Recall of the gross errors.
    pub fn recall(&self) -> f64 {
        self.gross_caught as f64 / self.gross.max(1) as f64
    }

    /// Recall of the spikes inside the noise band.
    pub fn spike_recall(&self) -> f64 {
        self.spikes_caught as f64 / self.spikes.max(1) as f64
    }

    /// Share of real soundings rejected.
    pub fn false_rejects(&self) -> f64 {
        self.real_rejected as f64 / self.real.max(1) as f64
    }

    /// Share of held-out soundings inside the 95 % interval, `None` without a sigma.
    pub fn coverage(&self) -> Option<f64> {
        (self.with_sigma > 0).then(|| self.covered as f64 / self.with_sigma as f64)
    }
}

/// The total vertical uncertainty of IHO S-44 order 1a at `depth_m` (a = 0.5 m, b = 0.013),
/// metres: the yardstick that makes hole errors comparable across depths.
pub fn tvu_1a(depth_m: f64) -> f64 {
    (0.5f64.powi(2) + (0.013 * depth_m).powi(2)).sqrt()
}

/// Whether a bin, of `n_bins` across the block, is in the outer sixths of the swath (a third
/// of the bins are).
fn in_outer_sixths(bin: usize, n_bins: usize) -> bool {
    let across = (bin as f64 + 0.5) / n_bins.max(1) as f64;
    (across - 0.5).abs() > 1.0 / 3.0
}

/// Scores one method's answer on one planted block; `sigma` per cell where it has one.
pub fn tally(g: &Gridded, block: &PlantedBlock, e: &Estimate, sigma: Option<&[f64]>) -> Tally {
    let mut t = tally_holes(g, block, e, sigma, &|_, _| true);
    let none = vec![false; block.kind.len()];
    let rejected = e.rejected.as_ref().unwrap_or(&none);
    for (kind, &r) in block.kind.iter().zip(rejected) {
        match kind {
            Planted::Real => {
                t.real += 1;
                t.real_rejected += usize::from(r);
            }
            Planted::Spike => {
                t.spikes += 1;
                t.spikes_caught += usize::from(r);
            }
            _ => {
                t.gross += 1;
                t.gross_caught += usize::from(r);
            }
        }
    }
    t
}

/// The hole part of `tally` on the held-out soundings whose bin (index, count) `place` keeps.
fn tally_holes(
    g: &Gridded,
    block: &PlantedBlock,
    e: &Estimate,
    sigma: Option<&[f64]>,
    place: &dyn Fn(usize, usize) -> bool,
) -> Tally {
    let mut t = Tally::default();
    let bin_of: std::collections::HashMap<i64, usize> = g
        .bin_labels
        .iter()
        .enumerate()
        .map(|(i, &l)| (l, i))
        .collect();
    for &(p, beam, z_true) in &block.held_out {
        let Some(&i) = bin_of
            .get(&i64::from(beam))
            .filter(|&&i| place(i, g.n_bins))
        else {
            continue;
        };
        let k = p * g.n_bins + i;
        let err = e.z[k] - z_true;
        t.hole_sq += err * err;
        t.hole_sq_tvu += (err / tvu_1a(-z_true)).powi(2);
        t.holes += 1;
        if let Some(s) = sigma {
            t.with_sigma += 1;
            if err.abs() <= 1.96 * s[k] {
                t.covered += 1;
            }
        }
    }
    t
}

/// The 5 x 5 median with a fixed tolerance: a sounding further than `tol_m` from the filtered
/// surface is rejected.
fn median_tolerance(input: Input<'_>, tol_m: f64) -> Estimate {
    let mut e = Method::Median.run(input);
    let z = baselines::sounding_z(input.pings);
    e.rejected = Some(
        input
            .grid
            .cell_of
            .iter()
            .zip(&z)
            .map(|(c, z)| c.is_none_or(|c| (z - e.z[c as usize]).abs() > tol_m))
            .collect(),
    );
    e
}

/// Ours (the service's `clean_block`) with `params`: its estimate and each cell's sigma_z.
fn ours(pings: &[Ping], params: &BlockParams) -> (Estimate, Vec<f64>) {
    estimate(&clean_block(pings, params, &mut |_| true))
}

/// A cleaned block's estimate and each cell's sigma_z.
fn estimate(b: &CleanedBlock) -> (Estimate, Vec<f64>) {
    let e = Estimate {
        x: b.cells.iter().map(|c| c.x).collect(),
        y: b.cells.iter().map(|c| c.y).collect(),
        z: b.cells.iter().map(|c| c.z).collect(),
        rejected: Some(b.soundings.iter().map(|s| s.flag.is_rejected()).collect()),
    };
    (e, b.cells.iter().map(|c| c.sigma_z).collect())
}

/// Ours' cleaned block and the one without the local verdicts, solved once per planted block
/// for both their tallies and the diagnosis of the verdicts (`judged`).
pub struct OursBlocks {
    /// With the service's defaults (`ours`).
    pub default: CleanedBlock,
    /// Without the local verdicts (`ours-no-local-verdicts`).
    pub without_local_verdicts: CleanedBlock,
}

impl OursBlocks {
    /// Cleans `block` both ways.
    pub fn new(block: &PlantedBlock) -> Self {
        use baselines::ours::{Variant, params};
        let clean = |v| clean_block(&block.pings, &params(v), &mut |_| true);
        Self {
            default: clean(Variant::Default),
            without_local_verdicts: clean(Variant::NoLocalVerdicts),
        }
    }
}

/// The tally of a block ours cleaned, as `run_method` gives it, and its hole sums in the outer
/// sixths of the swath and in its middle two thirds, from one gridding and one estimate.
fn tally_cleaned(block: &PlantedBlock, cleaned: &CleanedBlock) -> (Tally, [Tally; 2]) {
    let g = tensorize(&block.pings, &GridParams::default());
    let (e, sigma) = estimate(cleaned);
    let by_place = [true, false].map(|outer| {
        tally_holes(&g, block, &e, Some(&sigma), &|i, n| {
            in_outer_sixths(i, n) == outer
        })
    });
    (tally(&g, block, &e, Some(&sigma)), by_place)
}

/// The classes of the verdict panel of `verdict_picture`, in the order a cell of several
/// soundings shows them (the first that any of its soundings is): their colour, their name in
/// the picture's legend and what they mean, for the page.
pub const VERDICT_CLASSES: [([f64; 3], &str, &str); 4] = [
    (
        [0.85, 0.10, 0.10],
        "real, rejected (false reject)",
        "red: a real sounding ours rejects (a false reject as the table counts it)",
    ),
    (
        [0.90, 0.20, 0.90],
        "planted error, kept",
        "magenta: a planted gross error ours keeps",
    ),
    (
        [0.10, 0.45, 0.15],
        "planted error, rejected",
        "green: a planted error ours rejects",
    ),
    (
        [0.88, 0.88, 0.84],
        "kept",
        "pale: a sounding ours keeps (real, or a planted spike inside the noise band)",
    ),
];

/// The page's picture of one planted block as a PNG: the input ours saw (soundings beyond the
/// surface's range saturate, white above and black below), ours' cleaned surface, and
/// where ours' verdicts fall (`VERDICT_CLASSES`; grey: no sounding). Pings run bottom to top,
/// each drawn as often as it takes to reach `min_rows` rows.
pub fn verdict_picture(
    block: &PlantedBlock,
    cleaned: &CleanedBlock,
    min_rows: usize,
) -> Option<Vec<u8>> {
    use crate::picture::{EMPTY, Labels, Panel, render};
    let (m, i) = (cleaned.n_pings, cleaned.n_bins);
    let z = baselines::sounding_z(&block.pings);
    let mut input = vec![None; m * i];
    let mut class = vec![usize::MAX; m * i];
    for ((v, k), &zs) in cleaned.soundings.iter().zip(&block.kind).zip(&z) {
        let Some(c) = v.cell.map(|c| c as usize) else {
            continue;
        };
        input[c] = Some(zs);
        let this = match (k.is_gross(), *k != Planted::Real, v.flag.is_rejected()) {
            (_, false, true) => 0,
            (true, _, false) => 1,
            (_, true, true) => 2,
            _ => 3,
        };
        class[c] = class[c].min(this);
    }
    let surface: Vec<Option<f64>> = cleaned.cells.iter().map(|c| Some(c.z)).collect();
    let (lo, hi) = cleaned
        .cells
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| {
            (a.min(c.z), b.max(c.z))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let colours = class
        .iter()
        .map(|&c| VERDICT_CLASSES.get(c).map_or(EMPTY, |v| v.0))
        .collect();
    let tall = min_rows.div_ceil(m).max(1);
    fn stretch<T: Clone>(v: Vec<T>, i: usize, tall: usize) -> Vec<T> {
        v.chunks(i)
            .flat_map(|row| std::iter::repeat_n(row, tall).flatten().cloned())
            .collect()
    }
    let panels = [
        Panel::Elevation(stretch(input, i, tall)),
        Panel::Elevation(stretch(surface, i, tall)),
        Panel::Colours(stretch(colours, i, tall)),
    ];
    let legend = VERDICT_CLASSES.map(|(c, name, _)| (c, name));
    let labels = Labels {
        titles: &["input", "ours: cleaned surface", "ours: verdicts"],
        legend: &legend,
    };
    let (canvas, _) = render(&panels, m * tall, i, (lo, hi), &labels);
    canvas.png().ok()
}

/// The file name of `verdict_picture`'s PNG of file `name`, beside the page.
pub fn picture_file(name: &str) -> String {
    format!("eval-real-{name}.png")
}

/// Runs method `name` on a planted block.
pub fn run_method(name: &str, block: &PlantedBlock, params: &RealParams) -> Tally {
    let g = tensorize(&block.pings, &GridParams::default());
    let input = Input {
        pings: &block.pings,
        grid: &g,
    };
    let variant = match name {
        "ours" => Some(baselines::ours::Variant::Default),
        "ours-no-local-verdicts" => Some(baselines::ours::Variant::NoLocalVerdicts),
        "ours-no-features" => Some(baselines::ours::Variant::NoFeatures),
        _ => None,
    };
    let gate_or_continuity = name == "ours-no-tvu-gate" || name == "ours-no-continuity";
    let variant = variant.or(gate_or_continuity.then_some(baselines::ours::Variant::Default));
    if let Some(v) = variant {
        let mut p = baselines::ours::params(v);
        if name == "ours-no-tvu-gate" {
            // Fraction 0: every statistical outlier is rejected, however near the surface.
            p.verdicts.tvu_fraction = 0.0;
        }
        if name == "ours-no-continuity" {
            p.continuity.min_support = 0;
        }
        let (e, sigma) = ours(&block.pings, &p);
        return tally(&g, block, &e, Some(&sigma));
    }
    if name == "cube" {
        let (e, sigma) = baselines::cube::run_with(input, &baselines::cube::CubeParams::default());
        return tally(&g, block, &e, Some(&sigma));
    }
    let e = match name {
        "median-0.15m" => median_tolerance(input, params.median_tolerance_m),
        other => Method::from_name(other)
            .unwrap_or_else(|| panic!("no method {other}"))
            .run(input),
    };
    tally(&g, block, &e, None)
}

/// One real sounding as ours judged it, for the diagnosis of its verdicts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judged {
    /// Residual to ours' surface, metres (positive: above).
    pub residual_m: f64,
    /// Depth, metres.
    pub depth_m: f64,
    /// Whether ours rejected it.
    pub rejected: bool,
    /// Rejected by ours and accepted without the local verdicts (`ours-no-local-verdicts`).
    pub by_local_verdicts: bool,
    /// Its cell is in the outer sixths of the swath (its bin's position across the block).
    pub outer: bool,
    /// Rejected, with at least two of its eight neighbouring soundings off the surface the same
    /// way (the same sign, at least half its residual): a coherent patch, not a spike.
    pub in_patch: bool,
    /// Rejected, and more than a quarter of its order-1a TVU off the median of its bin's real
    /// soundings (the first of each cell) in the `ALONG_PINGS` pings before and after it (at
    /// least three of them): the pings around it do not confirm it (the seafloor under a bin
    /// changes little from one ping to the next; a sonar's error usually lasts one ping).
    pub unconfirmed_along: bool,
}

/// Pings before and after a false reject whose soundings of its bin may confirm it
/// (`Judged::unconfirmed_along`), count.
const ALONG_PINGS: usize = 3;

/// Ours' verdicts on the real (unplanted) soundings of a planted block, from ours' cleaned
/// block `b` and the one without the local verdicts, `without` (`OursBlocks`).
pub fn judged(block: &PlantedBlock, ours: &OursBlocks) -> Vec<Judged> {
    let (b, without) = (&ours.default, &ours.without_local_verdicts);
    let (m, i) = (b.n_pings, b.n_bins);
    // Per cell, the residual of its sounding.
    let mut residual = vec![f64::NAN; m * i];
    for v in &b.soundings {
        if let Some(c) = v.cell {
            residual[c as usize] = v.residual_m;
        }
    }
    // Neighbours off the surface as it is: the same sign, at least half its residual.
    let in_patch = |c: usize, r: f64| {
        let (p, q) = ((c / i) as i64, (c % i) as i64);
        let alike = (-1i64..=1)
            .flat_map(|a| (-1i64..=1).map(move |b| (p + a, q + b)))
            .filter(|&(pp, qq)| {
                (pp, qq) != (p, q) && pp >= 0 && qq >= 0 && pp < m as i64 && qq < i as i64
            })
            .map(|(pp, qq)| residual[pp as usize * i + qq as usize])
            .filter(|&e| e * r > 0.0 && e.abs() >= 0.5 * r.abs())
            .count();
        alike >= 2
    };
    let z = baselines::sounding_z(&block.pings);
    // Per cell, the elevation of its first real sounding.
    let mut real_z = vec![f64::NAN; m * i];
    for ((v, k), &zs) in b.soundings.iter().zip(&block.kind).zip(&z) {
        if let Some(c) = v.cell.map(|c| c as usize)
            && *k == Planted::Real
            && real_z[c].is_nan()
        {
            real_z[c] = zs;
        }
    }
    b.soundings
        .iter()
        .zip(&without.soundings)
        .zip(&block.kind)
        .zip(&z)
        .filter(|(((v, _), k), _)| **k == Planted::Real && v.cell.is_some())
        .map(|(((v, w), _), &z)| {
            let c = v.cell.map_or(0, |c| c as usize);
            let rejected = v.flag.is_rejected();
            let unconfirmed = unconfirmed_along(&real_z, i, c, z);
            Judged {
                residual_m: v.residual_m,
                depth_m: -z,
                rejected,
                by_local_verdicts: rejected && !w.flag.is_rejected(),
                outer: in_outer_sixths(c % i, i),
                in_patch: rejected && in_patch(c, v.residual_m),
                unconfirmed_along: rejected && unconfirmed,
            }
        })
        .collect()
}

/// Whether the sounding of elevation `z` (metres) in cell `c` of a grid of `n_bins` bins
/// stands more than a quarter of its order-1a TVU off the median of `real_z` (per cell, the
/// elevation of its first real sounding, NaN where none) in its bin over the `ALONG_PINGS`
/// pings before and after it; false where fewer than three of those have one (the median of
/// two is their mean, which one error moves halfway).
fn unconfirmed_along(real_z: &[f64], n_bins: usize, c: usize, z: f64) -> bool {
    let (m, p, q) = (real_z.len() / n_bins, c / n_bins, c % n_bins);
    let mut around: Vec<f64> = (p.saturating_sub(ALONG_PINGS)..(p + ALONG_PINGS + 1).min(m))
        .filter(|&pp| pp != p)
        .map(|pp| real_z[pp * n_bins + q])
        .filter(|v| v.is_finite())
        .collect();
    around.len() >= 3 && (z - baselines::median(&mut around)).abs() > 0.25 * tvu_1a(-z)
}

/// The diagnosis of ours' verdicts on one file's real soundings, as table cells: the reference
/// residuals' statistics `st` (`residual_stats`), and the false rejects' median |residual| in
/// metres and in order-1a TVUs, and their share under a quarter of a TVU.
fn diagnosis_row(st: &ResidualStats, j: &[Judged]) -> String {
    let fr: Vec<&Judged> = j.iter().filter(|j| j.rejected).collect();
    let mut m: Vec<f64> = fr.iter().map(|j| j.residual_m.abs()).collect();
    let mut t: Vec<f64> = fr
        .iter()
        .map(|j| j.residual_m.abs() / tvu_1a(j.depth_m))
        .collect();
    let quarter = t.iter().filter(|&&v| v < 0.25).count() as f64 / t.len().max(1) as f64;
    let share = |f: &dyn Fn(&Judged) -> bool| {
        100.0 * fr.iter().filter(|j| f(j)).count() as f64 / fr.len().max(1) as f64
    };
    format!(
        "{:.4} | {} | {} | {:.4} | {:.3} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1}",
        st.sigma_m,
        st.cells(),
        fr.len(),
        baselines::median(&mut m),
        baselines::median(&mut t),
        100.0 * quarter,
        share(&|j| j.by_local_verdicts),
        share(&|j| j.outer),
        share(&|j| j.in_patch),
        share(&|j| j.unconfirmed_along),
    )
}

/// One file's results.
#[derive(Debug, Clone)]
pub struct FileResult {
    /// The folder's name.
    pub name: String,
    /// Pings and blocks evaluated.
    pub pings: usize,
    /// Blocks.
    pub blocks: usize,
    /// Soundings in the file, and the sonar-invalid left out.
    pub rows: usize,
    /// Sonar-invalid soundings.
    pub invalid: usize,
    /// Median depth, metres.
    pub depth_m: f64,
    /// Per method of `METHODS`, its tally.
    pub tallies: Vec<Tally>,
    /// Ours' verdicts on the real soundings.
    pub judged: Vec<Judged>,
    /// Ours' holes in the outer sixths of the swath and in its middle two thirds (`tally`'s
    /// hole sums only).
    pub holes_by_place: [Tally; 2],
    /// The reference's residuals to its 5 x 5 median, block by block.
    pub reference: Vec<ResidualGrid>,
    /// A simulated survey (`RealFile::simulated`), not pooled with the real files.
    pub simulated: bool,
    /// `verdict_picture` of the file's first block (real files only).
    pub picture: Option<Vec<u8>>,
}

/// Runs the real evaluation on every file.
pub fn run(files: &[RealFile], params: &RealParams, progress: &dyn Fn(&str)) -> Vec<FileResult> {
    let median_at = METHODS
        .iter()
        .position(|m| *m == "median-0.15m")
        .unwrap_or(0);
    let mut out = Vec::new();
    for (f, file) in files.iter().enumerate() {
        let mut tallies = vec![Tally::default(); METHODS.len()];
        let mut blocks = 0;
        let mut all_judged = Vec::new();
        let mut holes_by_place = [Tally::default(); 2];
        let mut reference = Vec::new();
        let mut picture = None;
        for (b, chunk) in file.pings.chunks(params.block_pings.max(1)).enumerate() {
            let mut rng = StdRng::seed_from_u64(params.seed ^ ((f as u64) << 32) ^ b as u64);
            let block = plant(chunk, params, &mut rng);
            let ours = OursBlocks::new(&block);
            for (m, name) in METHODS.iter().enumerate() {
                let t = match *name {
                    "ours" => {
                        let (t, by_place) = tally_cleaned(&block, &ours.default);
                        for (sum, add) in holes_by_place.iter_mut().zip(&by_place) {
                            sum.add(add);
                        }
                        t
                    }
                    "ours-no-local-verdicts" => {
                        tally_cleaned(&block, &ours.without_local_verdicts).0
                    }
                    _ => run_method(name, &block, params),
                };
                tallies[m].add(&t);
            }
            if b == 0 && !file.simulated {
                picture = verdict_picture(&block, &ours.default, params.picture_min_rows);
            }
            all_judged.extend(judged(&block, &ours));
            reference.push(block.reference);
            blocks += 1;
            progress(&format!(
                "{} block {b}: ours false rejects {:.2} %, median-0.15m {:.2} %",
                file.name,
                100.0 * tallies[0].false_rejects(),
                100.0 * tallies[median_at].false_rejects()
            ));
        }
        let mut depths: Vec<f64> = file
            .pings
            .iter()
            .flat_map(|p| p.beams.iter().map(move |b| -p.world(b)[2]))
            .collect();
        out.push(FileResult {
            name: file.name.clone(),
            pings: file.pings.len(),
            blocks,
            rows: file.n_rows,
            invalid: file.n_invalid,
            depth_m: baselines::median(&mut depths),
            tallies,
            judged: all_judged,
            holes_by_place,
            reference,
            simulated: file.simulated,
            picture,
        });
    }
    out
}

fn pct(v: f64) -> String {
    format!("{:.2}", 100.0 * v)
}

/// The markdown page, opening with the command that wrote it.
pub fn markdown<'a>(command: &str, results: &'a [FileResult]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# Real multibeam files with planted faults\n");
    let _ = writeln!(s, "Written by `{command}`.\n");
    let _ = writeln!(
        s,
        "Each file's sonar-valid soundings are the reference, gridded one cell per ping and beam in blocks of 256 pings; seeded holes (10-25 % of cells, half as blocks), gross errors above (1.5 %) and below (0.5 %; log-uniform from max(0.3 m, 2 % of depth) to max(3 m, 20 % of depth)), two fish-school blobs per block and spikes inside the noise band (0.5 %, 1.5-3 robust sigmas of the beam's scatter about a 5 x 5 median) are planted (`tests::real`). Holes: z RMSE of the cell against the held-out real sounding; recall: of the gross errors (above, below, fish); spikes: recall of the in-band spikes (not expected); false rejects: real, unplanted soundings rejected; 95 % cover: held-out soundings within 1.96 sigma_z of their cell. The row of all files pools the real soundings; its z RMSE in metres is dominated by the deep files, its RMSE in TVUs of IHO order 1a (sqrt(0.5² + (0.013 d)²)) is not. The simulator's rows after it are its default survey (50 m of water, 512 beams) with its range noise and nothing else, planted and scored as a real file is: first with its Gaussian noise (`simulator smooth`, `simulator rough`), then with the range noise fitted to the R2Sonic file (`simulator real-like smooth`, `simulator real-like rough`; the fit is at the end of the page). `cube`: CUBE with NOAA bathycube's defaults and each sounding's vertical uncertainty the order-1a TVU at its depth (`tests::baselines::cube`), nodes at the cells, nodes without an estimate nearest-filled, a sounding rejected beyond 3 of its node's standard deviations (the larger of the posterior and the soundings' variance); its 95 % cover uses that standard deviation.\n"
    );
    let mut all = vec![Tally::default(); METHODS.len()];
    for r in results.iter().filter(|r| !r.simulated) {
        for (a, t) in all.iter_mut().zip(&r.tallies) {
            a.add(t);
        }
    }
    let _ = writeln!(
        s,
        "| file | pings | depth m | method | holes z RMSE m | holes RMSE / TVU 1a | recall % | spikes % | false rejects % | 95 % cover % |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    let row = |r: &'a FileResult| {
        (
            r.name.as_str(),
            r.pings.to_string(),
            format!("{:.1}", r.depth_m),
            &r.tallies,
        )
    };
    // The real files, their pooled row, then the simulated surveys beside them.
    let rows = results
        .iter()
        .filter(|r| !r.simulated)
        .map(row)
        .chain(std::iter::once((
            "all files",
            String::new(),
            String::new(),
            &all,
        )))
        .chain(results.iter().filter(|r| r.simulated).map(row));
    for (name, pings, depth, tallies) in rows {
        for (m, t) in tallies.iter().enumerate() {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {:.4} | {:.4} | {} | {} | {} | {} |",
                if m == 0 { name } else { "" },
                if m == 0 { pings.as_str() } else { "" },
                if m == 0 { depth.as_str() } else { "" },
                METHODS[m],
                t.hole_rmse(),
                t.hole_rmse_tvu(),
                pct(t.recall()),
                pct(t.spike_recall()),
                pct(t.false_rejects()),
                t.coverage().map_or_else(|| "-".into(), pct),
            );
        }
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "The real soundings' residuals to the 5 x 5 median of the reference (before planting), and ours' false rejects: robust sigma of the residuals (m); their share beyond 3, 4 and 5 of it (a Gaussian's: 0.27, 0.0063, 0.00006 %); robust sigma in the outer sixths of the swath over the middle third's; the lag-1 correlation of the residuals clipped at 3 robust sigmas between neighbouring beams of a ping (across) and neighbouring pings of a beam (along), and between beams {FAR_ACROSS_CELLS} apart in a ping (what is common to the whole ping, as an offset of it); the false rejects, their median |residual| in metres and in TVUs of order 1a, and their shares under a quarter of a TVU, made by the local verdicts alone (accepted by `ours-no-local-verdicts`), in the outer sixths of the swath (a third of the soundings are), in a coherent patch (at least two of its eight neighbouring soundings off the surface the same way: the same sign, at least half its residual), and unconfirmed along track (more than a quarter of a TVU off the median of its bin's real soundings, at least three, in the {ALONG_PINGS} pings before and after: the seafloor under a bin changes little from one ping to the next, and a sonar's error usually lasts one ping).\n"
    );
    let _ = writeln!(
        s,
        "| file | sigma m | > 3 sigma % | > 4 sigma % | > 5 sigma % | outer / inner sigma | lag-1 across | lag-1 along | lag-{FAR_ACROSS_CELLS} across | false rejects | median \\|r\\| m | median \\|r\\| / TVU | under 1/4 TVU % | by local verdicts % | outer sixths % | in patches % | unconfirmed along % |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    // Each file's reference statistics, for the diagnosis and the texture tables.
    let stats: Vec<ResidualStats> = results
        .iter()
        .map(|r| residual_stats(&r.reference))
        .collect();
    for (r, st) in results.iter().zip(&stats) {
        let _ = writeln!(s, "| {} | {} |", r.name, diagnosis_row(st, &r.judged));
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "The terrain's texture as the cleaner sees it, in cells: the RMS second difference `s(k - L) - 2 s(k) + s(k + L)` of the reference's 5 x 5 median surface at lags L of {TEXTURE_LAGS_CELLS:?} cells, across track (bins of a ping) and along track (pings of a bin), in TVUs of order 1a at the file's median depth; '-' where the file is too short for the lag. At 2 cells the median's own noise still shows; at 32 the relief does.\n"
    );
    let _ = writeln!(s, "{}", texture_header("file"));
    for (r, st) in results.iter().zip(&stats) {
        let _ = writeln!(
            s,
            "| {} | {} |",
            r.name,
            texture_cells(st, tvu_1a(r.depth_m))
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "Ours' holes by place across the swath: the held-out soundings in the outer sixths (a third of the bins) and in the middle two thirds, their z RMSE in TVUs of order 1a and their share inside the cell's 95 % interval. A surface that misses the swath's edge, or noise that grows there (the outer / inner sigma above), shows as a larger RMSE there; a sigma that does not grow with it, as a lower cover.\n"
    );
    let _ = writeln!(
        s,
        "| file | holes, outer sixths | RMSE / TVU | 95 % cover % | holes, middle | RMSE / TVU | 95 % cover % |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in results {
        let [o, m] = &r.holes_by_place;
        let cover = |t: &Tally| t.coverage().map_or_else(|| "-".into(), pct);
        let _ = writeln!(
            s,
            "| {} | {} | {:.4} | {} | {} | {:.4} | {} |",
            r.name,
            o.holes,
            o.hole_rmse_tvu(),
            cover(o),
            m.holes,
            m.hole_rmse_tvu(),
            cover(m)
        );
    }
    let _ = writeln!(s);
    let pictures: Vec<&FileResult> = results.iter().filter(|r| r.picture.is_some()).collect();
    if !pictures.is_empty() {
        let _ = writeln!(
            s,
            "Where ours' verdicts fall, on each file's first block (pings bottom to top, beams left to right): the input ours saw (a sounding more than a tenth of the surface's range above it saturates white, below it black: most planted gross errors), ours' cleaned surface on the same colour scale, and the verdicts: {}; grey: no sounding (a planted hole, or the sonar's).\n",
            VERDICT_CLASSES.map(|c| c.2).join("; ")
        );
        for r in pictures {
            let _ = writeln!(
                s,
                "{}:\n\n![{}]({})\n",
                r.name,
                r.name,
                picture_file(&r.name)
            );
        }
    }
    for r in results {
        let _ = writeln!(
            s,
            "- {}: {} soundings, {} sonar-invalid left out, {} blocks; planted: {} gross, {} spikes, {} holes scored.",
            r.name,
            r.rows,
            r.invalid,
            r.blocks,
            r.tallies[0].gross,
            r.tallies[0].spikes,
            r.tallies[0].holes
        );
    }
    s
}

/// The results as JSON.
pub fn json(results: &[FileResult]) -> serde_json::Value {
    let files: Vec<serde_json::Value> = results
        .iter()
        .map(|r| {
            let methods: serde_json::Map<String, serde_json::Value> = METHODS
                .iter()
                .zip(&r.tallies)
                .map(|(m, t)| {
                    (
                        (*m).to_string(),
                        serde_json::json!({
                            "holes_rmse_m": t.hole_rmse(),
                            "holes_rmse_tvu1a": t.hole_rmse_tvu(),
                            "recall": t.recall(),
                            "spike_recall": t.spike_recall(),
                            "false_rejects": t.false_rejects(),
                            "coverage95": t.coverage(),
                        }),
                    )
                })
                .collect();
            serde_json::json!({"name": r.name, "simulated": r.simulated, "pings": r.pings, "depth_m": r.depth_m, "methods": methods})
        })
        .collect();
    serde_json::json!({ "files": files })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every sounding of `file` as (ping index, beam, x, y, z).
    fn soundings(file: &RealFile) -> Vec<(usize, u32, [f64; 3])> {
        file.pings
            .iter()
            .enumerate()
            .flat_map(|(m, p)| p.beams.iter().map(move |b| (m, b.beam, p.world(b))))
            .collect()
    }

    /// A fresh, empty folder under the temporary directory for `test`.
    fn scratch(test: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("swathclean-real-{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// The sonar files of the shared real data read as `swathclean clean` reads them give the
    /// soundings of their CSV conversions, so a folder with only the sonar file is evaluated as
    /// one with its CSV.
    #[test]
    fn a_sonar_file_reads_as_its_csv_conversion() {
        let root = crate::bench::formats::realdata().expect("shared/realdata");
        for (folder, sonar, csv) in [
            (
                "em122-ga4430",
                "0243_P007_MBES_EM122_20150207_044356_Supporter_GA4430.all",
                "0243_P007_MBES_EM122_20150207_044356_Supporter_GA4430.csv",
            ),
            (
                "em710-fremantle",
                "0000_20200107_035504_Investigator_em710.all",
                "0000_20200107_035504_Investigator_em710.csv",
            ),
            ("em2040c-short", "em2040c.all", "em2040c.csv"),
            ("em2040-kmall", "em2040.kmall", "em2040.csv"),
            ("em302-gsf", "gsfpy_test_data.gsf", "gsfpy_test_data.csv"),
        ] {
            let dir = root.join(folder);
            let a = read_sonar(&dir.join(sonar), None).unwrap();
            let b = read_csv(&dir.join(csv), None).unwrap();
            assert_eq!(a.name, folder);
            assert_eq!((a.n_rows, a.n_invalid), (b.n_rows, b.n_invalid), "{folder}");
            assert_eq!(a.pings.len(), b.pings.len(), "{folder}");
            let (sa, sb) = (soundings(&a), soundings(&b));
            assert_eq!(sa.len(), sb.len(), "{folder}");
            for (p, q) in sa.iter().zip(&sb) {
                assert_eq!((p.0, p.1), (q.0, q.1), "{folder}");
                // The horizontal within the formats crate's own bound against these CSVs (the
                // converters position beams on the ellipsoid, the reader on the sphere).
                let h = (p.2[0] - q.2[0]).hypot(p.2[1] - q.2[1]);
                let dz = (p.2[2] - q.2[2]).abs();
                assert!(
                    h < 0.02 && dz < 0.002,
                    "{folder}: ping {} beam {}: {h} m, {dz} m",
                    p.0,
                    p.1
                );
            }
            // The first ping only, as --quick cuts a file.
            let one = read_sonar(&dir.join(sonar), Some(1)).unwrap();
            assert_eq!(one.pings.len(), 1, "{folder}");
        }
    }

    /// A folder with a sonar file and no CSV is read from the sonar file, and so is one whose
    /// CSV is a cleaner's output; a folder with neither, and one whose CSV has another header,
    /// are named with the reason and the others are still read.
    #[test]
    fn every_folder_is_read_or_named_with_the_reason() {
        let root = crate::bench::formats::realdata().expect("shared/realdata");
        let dir = scratch("folders");
        for f in ["a-sonar", "b-nothing", "c-bad-header", "d-output"] {
            std::fs::create_dir_all(dir.join(f)).unwrap();
        }
        let all = root.join("em2040c-short/em2040c.all");
        std::fs::copy(&all, dir.join("a-sonar/line.all")).unwrap();
        std::fs::copy(&all, dir.join("d-output/line.all")).unwrap();
        std::fs::write(
            dir.join("d-output/a-soundings.csv"),
            "ping,beam,x,y,depth,flag,residual_m\n0,0,1,2,3,kept,0\n",
        )
        .unwrap();
        std::fs::write(dir.join("b-nothing/README.md"), "no soundings here\n").unwrap();
        std::fs::write(dir.join("c-bad-header/s.csv"), "x,y,z\n1,2,3\n").unwrap();
        let read = read_dir(&dir, None).unwrap();
        let names: Vec<&str> = read.files.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["a-sonar", "d-output"]);
        assert!(read.files.iter().all(|f| f.pings.len() == 35));
        let names: Vec<&str> = read.not_read.iter().map(|(f, _)| f.as_str()).collect();
        assert_eq!(names, ["b-nothing", "c-bad-header"]);
        assert!(read.not_read[0].1.contains("no CSV"), "{:?}", read.not_read);
        assert!(
            read.not_read[1].1.contains("s.csv line 1"),
            "{:?}",
            read.not_read
        );
        let md = read.markdown();
        assert!(
            md.contains("`b-nothing`") && md.contains("`c-bad-header`"),
            "{md}"
        );
        let mut json = serde_json::json!({});
        read.add_to_json(&mut json);
        assert_eq!(json["not_read"].as_array().map(Vec::len), Some(2), "{json}");
        // The cleaner's output alone is refused, naming its line.
        std::fs::remove_file(dir.join("d-output/line.all")).unwrap();
        let err = read_folder(&dir.join("d-output"), None).unwrap_err();
        assert!(
            format!("{err:#}").contains("a-soundings.csv line 1"),
            "{err:#}"
        );
        // Nothing at all to read is an error.
        std::fs::remove_dir_all(dir.join("a-sonar")).unwrap();
        assert!(read_dir(&dir, None).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A CSV's vertical is read as depth from a `depth` column or from a `z` column (the shared
    /// conversions), and as elevation from a `z` column almost wholly below 0, with a note;
    /// a `z` column a tenth below 0 (depths over drying ground) is still depth.
    #[test]
    fn a_csv_vertical_is_depth_unless_it_can_only_be_elevation() {
        let dir = scratch("vertical");
        let rows = |col: &str, v: f64| {
            let mut t = format!("ping,beam,x,y,{col}\n");
            for p in 0..3 {
                for b in 0..4 {
                    t.push_str(&format!("{p},{b},{b},{p},{v}\n"));
                }
            }
            t
        };
        for (col, v, z) in [
            ("depth", 10.0, -10.0),
            ("z", 10.0, -10.0),
            ("z", -10.0, -10.0),
        ] {
            let path = dir.join("s.csv");
            std::fs::write(&path, rows(col, v)).unwrap();
            let file = read_csv(&path, None).unwrap();
            let s = soundings(&file);
            assert_eq!(s.len(), 12);
            assert!(
                s.iter().all(|q| (q.2[2] - z).abs() < 1e-9),
                "{col}={v}: {s:?}"
            );
            assert_eq!(file.notes.len(), usize::from(v < 0.0), "{:?}", file.notes);
        }
        // Depths to a datum over a drying bank: one sounding in ten above the datum.
        let mut t = String::from("ping,beam,x,y,z\n");
        for k in 0..20 {
            let z = if k % 10 == 0 { -0.5 } else { 2.0 };
            t.push_str(&format!("{},{},0,0,{z}\n", k / 10, k % 10));
        }
        std::fs::write(dir.join("s.csv"), t).unwrap();
        let file = read_csv(&dir.join("s.csv"), None).unwrap();
        assert!(
            soundings(&file).iter().all(|q| q.2[2] < 1.0),
            "read as depth"
        );
        assert!(file.notes.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A flat 40 x 64 block at 10 m with 2 cm noise.
    fn flat() -> Vec<Ping> {
        let mut rng = StdRng::seed_from_u64(3);
        (0..40)
            .map(|m| {
                let beams = (0..64u32)
                    .map(|i| {
                        let dz = 0.02 * (rng.random::<f32>() - 0.5) * 3.4;
                        swathclean_core::ping::beam(i, i as f32, [i as f32, 0.0, dz])
                    })
                    .collect();
                Ping::new(
                    swathclean_core::ping::header(1, m, m, [0.0, m as f64, -10.0]),
                    beams,
                )
            })
            .collect()
    }

    /// A real patch 1 m below a flat seafloor (2 pings x 4 beams in the middle of the swath)
    /// and one real sounding 1 m below at its edge: the patch's rejects are a patch, the edge
    /// one is in the outer sixths and no patch, and none is the local verdicts' alone.
    #[test]
    fn the_false_rejects_are_told_apart_by_patch_and_place() {
        let mut pings = flat();
        for (m, p) in pings.iter_mut().enumerate() {
            for b in &mut p.beams {
                let (m, q) = (m as u32, b.beam);
                if (18..20).contains(&m) && (30..34).contains(&q) || (m == 10 && q == 1) {
                    b.dz_m -= 1.0;
                }
            }
        }
        let block = PlantedBlock {
            kind: vec![Planted::Real; pings.iter().map(|p| p.beams.len()).sum()],
            pings,
            held_out: Vec::new(),
            reference: ResidualGrid::default(),
        };
        let j = judged(&block, &OursBlocks::new(&block));
        let off: Vec<&Judged> = j.iter().filter(|j| j.residual_m < -0.5).collect();
        assert_eq!(off.len(), 9, "every offset sounding judged");
        assert!(off.iter().all(|j| j.rejected && !j.by_local_verdicts));
        let patch: Vec<&&Judged> = off.iter().filter(|j| !j.outer).collect();
        assert_eq!(patch.len(), 8);
        assert!(patch.iter().all(|j| j.in_patch), "the patch is a patch");
        let edge: Vec<&&Judged> = off.iter().filter(|j| j.outer).collect();
        assert!(
            edge.len() == 1 && !edge[0].in_patch,
            "the lone one is no patch"
        );
        assert!(
            j.iter()
                .filter(|j| j.residual_m > -0.5)
                .all(|j| !j.in_patch)
        );
        // The pings around them see the flat seafloor in their bins: none is confirmed.
        assert!(off.iter().all(|j| j.unconfirmed_along));
    }

    /// A sounding is confirmed along track by its bin's real soundings in the pings around it
    /// when their median is within a quarter of its TVU (0.13 m at 10 m), and unconfirmed
    /// beyond; with fewer than three of them it is not called unconfirmed.
    #[test]
    fn the_pings_around_a_sounding_confirm_it_or_not() {
        // 9 pings of 2 bins at -10 m; bin 1 of pings 3-5 at -11 m; bin 0 of ping 8 missing.
        let mut real_z = vec![-10.0; 9 * 2];
        for p in 3..6 {
            real_z[p * 2 + 1] = -11.0;
        }
        real_z[8 * 2] = f64::NAN;
        // Ping 4, bin 1: 2 of its 6 around are at -11 m, the median -10 m: unconfirmed.
        assert!(unconfirmed_along(&real_z, 2, 4 * 2 + 1, -11.0));
        // Ping 4, bin 0, at -10.1 m: within a quarter TVU of its around, confirmed.
        assert!(!unconfirmed_along(&real_z, 2, 4 * 2, -10.1));
        assert!(unconfirmed_along(&real_z, 2, 4 * 2, -10.2));
        // Ping 0, bin 0: only the 3 pings after it; ping 8, bin 1: only the 3 before.
        assert!(unconfirmed_along(&real_z, 2, 0, -10.5));
        assert!(!unconfirmed_along(&real_z, 2, 8 * 2 + 1, -10.0));
        // Ping 6, bin 0: pings 3-5 and 7 around it, ping 8 empty; the median -10 m.
        assert!(!unconfirmed_along(&real_z, 2, 6 * 2, -10.0));
        assert!(unconfirmed_along(&real_z, 2, 6 * 2, -10.5));
        // Ping 4, bin 1, at -11 m: with pings 2 and 6 of bin 1 at -11 m too, 4 of its 6
        // around are there, and their median confirms it.
        let mut deep = real_z.clone();
        deep[2 * 2 + 1] = -11.0;
        deep[6 * 2 + 1] = -11.0;
        assert!(!unconfirmed_along(&deep, 2, 4 * 2 + 1, -11.0));
        // Two around only (a 3-ping grid): not called unconfirmed.
        assert!(!unconfirmed_along(&[-10.0, -12.0, -12.0], 1, 0, -10.0));
    }

    /// The verdict panel of the page's picture, decoded: a real patch 1 m below a flat
    /// seafloor is red, a planted error 2 m above it green, a beam taken out grey, and a
    /// planted spike ours keeps pale like the seafloor.
    #[test]
    fn the_picture_shows_each_verdict_where_it_falls() {
        let mut pings = flat();
        let mut kind = Vec::new();
        for (m, p) in pings.iter_mut().enumerate() {
            p.beams.retain(|b| (m, b.beam) != (25, 10));
            for b in &mut p.beams {
                let (m, q) = (m as u32, b.beam);
                kind.push(if (18..20).contains(&m) && (30..34).contains(&q) {
                    b.dz_m -= 1.0;
                    Planted::Real
                } else if (m, q) == (5, 40) {
                    b.dz_m += 2.0;
                    Planted::Above
                } else if (m, q) == (30, 20) {
                    Planted::Spike
                } else {
                    Planted::Real
                });
            }
        }
        let block = PlantedBlock {
            kind,
            pings,
            held_out: Vec::new(),
            reference: ResidualGrid::default(),
        };
        let cleaned = OursBlocks::new(&block).default;
        let png = verdict_picture(&block, &cleaned, 96).expect("a picture");
        let mut reader = png::Decoder::new(std::io::Cursor::new(png))
            .read_info()
            .unwrap();
        let mut px = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut px).unwrap();
        // Three panels of 64 beams at 2 pixels a cell, 6 pixels apart, under the titles; 40
        // pings, each drawn as 3 rows to reach 96.
        let top = swathclean_tools::label::HEADER_PX;
        assert!(info.width as usize >= 3 * 128 + 12 && info.height as usize > top + 2 * 120);
        let at = |m: usize, q: usize| {
            let (x, y) = (2 * 134 + 2 * q, top + 2 * 3 * (39 - m));
            let o = (y * info.width as usize + x) * 3;
            [px[o], px[o + 1], px[o + 2]].map(|c| f64::from(c) / 255.0)
        };
        let near = |a: [f64; 3], b: [f64; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 0.01);
        let [red, _, green, pale] = VERDICT_CLASSES.map(|c| c.0);
        assert!(near(at(18, 31), red) && near(at(19, 33), red));
        assert!(near(at(5, 40), green));
        assert!(near(at(25, 10), crate::picture::EMPTY));
        assert!(near(at(30, 20), pale) && near(at(2, 2), pale));
    }

    /// An estimate exact in the middle two thirds and 0.1 m off in the outer sixths, with a
    /// sigma of 0.05 m: the split scores each place on its own and adds up to the whole.
    #[test]
    fn the_holes_are_split_by_place_across_the_swath() {
        let block = plant(
            &flat(),
            &RealParams::default(),
            &mut StdRng::seed_from_u64(2),
        );
        let g = tensorize(&block.pings, &GridParams::default());
        let mut z = vec![0.0; g.n_pings * g.n_bins];
        for &(p, beam, z_true) in &block.held_out {
            let i = g
                .bin_labels
                .iter()
                .position(|&l| l == i64::from(beam))
                .unwrap();
            let off = if in_outer_sixths(i, g.n_bins) {
                0.1
            } else {
                0.0
            };
            z[p * g.n_bins + i] = z_true + off;
        }
        let e = Estimate {
            x: vec![0.0; z.len()],
            y: vec![0.0; z.len()],
            rejected: None,
            z,
        };
        let sigma = vec![0.05; e.z.len()];
        let whole = tally(&g, &block, &e, Some(&sigma));
        let [outer, middle] = [true, false].map(|want| {
            tally_holes(&g, &block, &e, Some(&sigma), &|i, n| {
                in_outer_sixths(i, n) == want
            })
        });
        assert!(outer.holes > 0 && middle.holes > 0);
        assert_eq!(outer.holes + middle.holes, whole.holes);
        assert_eq!(middle.hole_rmse(), 0.0);
        assert!(
            (outer.hole_rmse() - 0.1).abs() < 1e-9,
            "{}",
            outer.hole_rmse()
        );
        assert_eq!(
            (outer.coverage(), middle.coverage()),
            (Some(0.0), Some(1.0))
        );
        assert!((whole.hole_sq - outer.hole_sq).abs() < 1e-12);
        // A third of 64 bins, 11 on each side, are the outer sixths.
        assert_eq!((0..64).filter(|&i| in_outer_sixths(i, 64)).count(), 22);
    }

    #[test]
    fn planting_is_seeded_and_keeps_every_sounding_accounted() {
        let pings = flat();
        let params = RealParams::default();
        let a = plant(&pings, &params, &mut StdRng::seed_from_u64(1));
        let b = plant(&pings, &params, &mut StdRng::seed_from_u64(1));
        assert_eq!(a.kind, b.kind);
        assert_eq!(a.held_out, b.held_out);
        let kept: usize = a.pings.iter().map(|p| p.beams.len()).sum();
        assert_eq!(kept + a.held_out.len(), 40 * 64);
        assert_eq!(kept, a.kind.len());
        let share = a.held_out.len() as f64 / (40.0 * 64.0);
        assert!((0.09..=0.26).contains(&share), "holes {share}");
        assert!(a.kind.iter().any(|k| k.is_gross()));
        // A gross error stands at least 0.3 m off at 10 m.
        let z: Vec<f64> = baselines::sounding_z(&a.pings);
        for (k, z) in a.kind.iter().zip(&z) {
            if *k == Planted::Above {
                assert!(*z > -9.75, "{z}");
            }
        }
    }

    #[test]
    fn the_median_at_a_tolerance_catches_the_gross_errors_of_a_flat_block() {
        let pings = flat();
        // Isolated errors only: a fish blob wider than the 5 x 5 window lifts its median too.
        let params = RealParams {
            fish_per_block: 0,
            ..RealParams::default()
        };
        let block = plant(&pings, &params, &mut StdRng::seed_from_u64(2));
        let t = run_method("median-0.15m", &block, &params);
        assert!(t.recall() > 0.9, "recall {}", t.recall());
        assert_eq!(t.real_rejected, 0);
        assert!(t.hole_rmse() < 0.05, "holes {}", t.hole_rmse());
    }

    #[test]
    fn sonar_flags_are_read_as_the_files_name_them() {
        let cols = |c: &[&str]| c.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let all = cols(&["ping", "beam", "x", "y", "z", "detect_info"]);
        assert!(sonar_valid(&all, &[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]));
        assert!(!sonar_valid(&all, &[0.0, 0.0, 0.0, 0.0, 1.0, 129.0]));
        let gsf = cols(&["ping", "beam", "x", "y", "z", "beam_flag"]);
        assert!(!sonar_valid(&gsf, &[0.0, 0.0, 0.0, 0.0, 1.0, 5.0]));
        let kmall = cols(&["ping", "beam", "x", "y", "z", "detection_type"]);
        assert!(!sonar_valid(&kmall, &[0.0, 0.0, 0.0, 0.0, 1.0, 2.0]));
        assert!(sonar_valid(&kmall, &[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]));
    }

    /// `residual_stats` of one grid of residuals without a surface.
    fn stats_of_residuals(n_pings: usize, n_bins: usize, residual_m: Vec<f64>) -> ResidualStats {
        let surface_m = vec![f64::NAN; residual_m.len()];
        residual_stats(&[ResidualGrid {
            n_pings,
            n_bins,
            residual_m,
            surface_m,
        }])
    }

    /// Residuals drawn as a Gaussian AR(1) of correlation 0.7 across and 0.4 along track, twice
    /// as wide in the outer sixths: `residual_stats` reads those correlations (clipping at 3
    /// sigmas lowers them a little) and a profile of 2; NaN cells are skipped.
    #[test]
    fn residual_stats_read_the_correlations_and_the_profile() {
        let shape = swathclean_sim::NoiseShape {
            across_correlation: 0.7,
            along_correlation: 0.4,
            ..swathclean_sim::NoiseShape::default()
        };
        let (n_pings, n_bins) = (256, 300);
        let mut rng = StdRng::seed_from_u64(5);
        let mut latent = Vec::new();
        let mut residual_m = Vec::new();
        for m in 0..n_pings {
            for (i, r) in shape
                .next_ping(&mut rng, &mut latent, n_bins)
                .into_iter()
                .enumerate()
            {
                let across = i as f64 / (n_bins - 1) as f64;
                let wide = if (across - 0.5).abs() > 1.0 / 3.0 {
                    2.0
                } else {
                    1.0
                };
                residual_m.push(if (m + i) % 97 == 0 {
                    f64::NAN
                } else {
                    0.01 * wide * r
                });
            }
        }
        let st = stats_of_residuals(n_pings, n_bins, residual_m);
        assert!((st.outer_over_inner - 2.0).abs() < 0.1, "{st:?}");
        assert!((st.lag1[0] - 0.68).abs() < 0.04, "{st:?}");
        assert!((st.lag1[1] - 0.38).abs() < 0.04, "{st:?}");
        // A third of the soundings twice as wide: a scale mixture, with more tail than a Gaussian.
        assert!(st.tail_share[0] > 0.0027, "{st:?}");
    }

    /// Residuals half of whose variance is an offset of the whole ping: beams
    /// `FAR_ACROSS_CELLS` apart correlate by about a half, as neighbours do; neighbouring pings
    /// by none.
    #[test]
    fn far_across_reads_an_offset_of_the_ping() {
        use rand_distr::{Distribution, StandardNormal};
        let (n_pings, n_bins) = (300, 100);
        let mut rng = StdRng::seed_from_u64(9);
        let mut residual_m = Vec::new();
        for _ in 0..n_pings {
            let offset: f64 = StandardNormal.sample(&mut rng);
            for _ in 0..n_bins {
                let own: f64 = StandardNormal.sample(&mut rng);
                residual_m.push(0.01 * (0.5f64.sqrt() * offset + 0.5f64.sqrt() * own));
            }
        }
        let st = stats_of_residuals(n_pings, n_bins, residual_m);
        assert!((st.far_across - 0.5).abs() < 0.05, "{st:?}");
        assert!((st.lag1[0] - 0.5).abs() < 0.05, "{st:?}");
        assert!(st.lag1[1].abs() < 0.05, "{st:?}");
    }

    /// On a surface curved across track (z = a i², second difference 2 a L²) and straight
    /// along it, the texture reads 2 a L² across and 0 along; a lag longer than the grid gives
    /// NaN, and unknown cells are skipped.
    #[test]
    fn texture_reads_the_second_differences() {
        let (n_pings, n_bins, a) = (20, 80, 0.001);
        let surface_m: Vec<f64> = (0..n_pings * n_bins)
            .map(|k| {
                let (m, i) = ((k / n_bins) as f64, (k % n_bins) as f64);
                if k % 13 == 0 {
                    f64::NAN
                } else {
                    a * i * i + 0.05 * m
                }
            })
            .collect();
        let grid = ResidualGrid {
            n_pings,
            n_bins,
            residual_m: vec![0.0; n_pings * n_bins],
            surface_m,
        };
        let t = residual_stats(&[grid]).texture_m;
        for (k, &lag) in TEXTURE_LAGS_CELLS.iter().enumerate() {
            let want = 2.0 * a * (lag * lag) as f64;
            assert!((t[0][k] - want).abs() < 1e-9 * want.max(1.0), "{t:?}");
            if 2 * lag < n_pings {
                assert!(t[1][k].abs() < 1e-9, "{t:?}");
            } else {
                assert!(t[1][k].is_nan(), "{t:?}");
            }
        }
    }

    /// The simulated surveys are listed after the pooled row and not pooled: with a real file
    /// of holes RMSE 0.1 m and a simulated one of 0.3 m, the row of all files says 0.1 m, and
    /// the simulated row comes after it.
    #[test]
    fn simulated_rows_stand_beside_the_real_files_and_are_not_pooled() {
        let result = |name: &str, rmse: f64, simulated: bool| FileResult {
            name: name.into(),
            pings: 1,
            blocks: 1,
            rows: 100,
            invalid: 0,
            depth_m: 10.0,
            tallies: vec![
                Tally {
                    hole_sq: 100.0 * rmse * rmse,
                    holes: 100,
                    ..Tally::default()
                };
                METHODS.len()
            ],
            judged: Vec::new(),
            holes_by_place: [Tally::default(); 2],
            reference: Vec::new(),
            simulated,
            picture: None,
        };
        let md = markdown(
            "test",
            &[result("real", 0.1, false), result("simulator x", 0.3, true)],
        );
        let pooled = md.lines().find(|l| l.starts_with("| all files |")).unwrap();
        assert!(pooled.contains("| 0.1000 |"), "{pooled}");
        let (at_pooled, at_sim) = (md.find("| all files |"), md.find("| simulator x |"));
        assert!(at_sim.is_some() && at_pooled < at_sim, "{md}");
    }
}
