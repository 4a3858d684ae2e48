//! `swathclean clean`: the command-line shell around the formats and the batch cleaner. It parses the
//! arguments, reads the input, shows progress on a terminal, writes the outputs and the summary.

use anyhow::{Context, Result, bail};
use std::io::{BufReader, BufWriter, IsTerminal, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;
use swathclean_core::batch::{
    PublishedBlock, class_names, clean_pings, features, flag_names, totals,
};
use swathclean_core::block::BlockParams;
use swathclean_core::grid::{Binning, GridParams, PickRule};
use swathclean_core::iho::{IhoOrder, VerdictParams};
use swathclean_core::ping::MAX_BEAMS;
use swathclean_core::swath::SwathParams;
use swathclean_formats::csv::{self, CellRow, SoundingRow};
use swathclean_formats::las;
use swathclean_formats::sonar::{SNIFF_BYTES, sniff};
use swathclean_formats::{Soundings, to_pings};

mod memory;
mod sonar;

/// Arguments of `swathclean clean`.
#[derive(Debug, clap::Args)]
#[command(
    about = "Clean a file of soundings: denoise, reject outliers, fill holes",
    long_about = "Clean a file of soundings: denoise, reject outliers and fill holes with the \
robust Bayesian CP model, cut into blocks along the track exactly as the onboard service does.\n\n\
Input: CSV with a header `ping,beam,x,y,z` (z = elevation, positive up) or `ping,beam,x,y,depth` \
(positive down), optional `across` and `intensity` columns, one sounding per row. Outputs keep \
the input's vertical column. No sounding is deleted: each gets a flag.\n\n\
LAS 1.2-1.4 (point formats 0-10) in and out, chosen by the `.las` extension (or `--format` for \
the input): ping and beam are derived from the GPS time, else the scan flags, else the point \
source id (the rule used is printed). A `.las` soundings output of a LAS input is the input's \
points with their classification set (40 bathymetric point, 2 ground in formats 0-5, 7 low noise, \
18 high noise; an object's, 43 submerged object, 1 in formats 0-5) and every rejected point \
withheld, not removed (an object's points are not withheld); a `.las` cells output is LAS 1.4 \
format 6, class 40, filled and replaced cells flagged synthetic.\n\n\
Objects standing on the seafloor (rocks, wrecks, debris) are feature candidates: their \
soundings are flagged `feature`, the surface is filled under them, and `--features` lists them.\n\n\
Kongsberg `.all` (XYZ88, 'D'), `.kmall` (#MRZ) and GSF files are read as a stream, block by \
block: x and y are metres east and north around the first ping, depth positive down; the \
sonar's own invalid detections are kept, flagged `invalid`, and never enter the fit. A `.gsf` \
soundings output of a GSF input is the input with the beam flags of the automatic rejects \
OR-ed with 0x09 (MB-System's ignore and filter bits), byte-identical elsewhere."
)]
pub struct CleanArgs {
    /// Input soundings: CSV, LAS 1.2-1.4 (`.las`, or see `--format`), or a raw sonar file
    /// (Kongsberg `.all` or `.kmall`, GSF), recognised by its content.
    #[arg(long, value_name = "FILE")]
    pub input: PathBuf,
    /// Format of the input: `auto` (a Kongsberg `.all` or `.kmall` or a GSF file by its
    /// content, else LAS if the name ends in `.las` or `.laz`, else CSV), `csv` or `las`.
    #[arg(long, value_enum, default_value_t = InputFormat::Auto)]
    pub format: InputFormat,
    /// Output cells: CSV ping,bin,x,y,z|depth,sigma_z,class,meets_order (1 where 1.96 sigma_z
    /// is within the order's TVU), or LAS 1.4 format 6 if the name ends in `.las`.
    #[arg(long, value_name = "FILE")]
    pub cells: PathBuf,
    /// Output soundings: CSV ping,beam,x,y,z|depth,flag,residual_m,residual_sigma,residual_tvu
    /// (input order; the residual in metres, predictive sigmas and TVUs of the order),
    /// or LAS (the input's points, classified, rejected ones withheld) if the name ends in `.las`;
    /// for a GSF input, a GSF copy with the automatic rejects' beam flags OR-ed with 0x09 if the
    /// name ends in `.gsf`. A sonar input's CSV has a last column `sonar_flags`.
    #[arg(long, value_name = "FILE")]
    pub soundings: PathBuf,
    /// Output summary JSON (rank, iterations, convergence, time, counts, noise, features).
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,
    /// Output feature candidates (objects standing on the seafloor: rocks, wrecks, debris),
    /// CSV ping,x,y,top_z|top_depth,height_m,width_m,soundings, one row each; their soundings
    /// are flagged `feature` in the soundings output either way.
    #[arg(long, value_name = "FILE")]
    pub features: Option<PathBuf>,
    /// Across-track binning: `beam` (one bin per beam number), `across:WIDTH_M`, or `across`
    /// (width picked from the data and reported).
    #[arg(long, default_value = "beam", value_parser = parse_bins)]
    pub bins: Binning,
    /// Several soundings in one cell: `median` (the sounding of median depth) or `paper`
    /// (x, y nearest the bin centre, z of the lowest point).
    #[arg(long, default_value = "median", value_parser = parse_pick)]
    pub pick: PickRule,
    /// Pings per block (as the onboard service's `block-pings`).
    #[arg(long, default_value_t = SwathParams::default().block_pings)]
    pub block_pings: usize,
    /// Pings shared by consecutive blocks (as the onboard service's `overlap-pings`).
    #[arg(long, default_value_t = SwathParams::default().overlap_pings)]
    pub overlap_pings: usize,
    /// The survey's IHO S-44 order: `exclusive`, `special`, `1a`, `1b` or `2`. A sounding is
    /// rejected only if it is off the surface by a quarter of the order's TVU at its depth, and
    /// one beyond 1.53 TVU is rejected whatever the fit's noise (three sigmas of a survey that
    /// just meets the order, more where the surface is uncertain); the summary counts the cells
    /// whose 95 % uncertainty meets the order.
    #[arg(long, default_value = "1a", value_parser = parse_order)]
    pub order: IhoOrder,
}

/// The format of the input file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputFormat {
    /// A Kongsberg `.all` or `.kmall` or a GSF file by its content, else LAS if the name ends
    /// in `.las` or `.laz`, else CSV.
    Auto,
    /// CSV.
    Csv,
    /// LAS 1.2-1.4.
    Las,
}

/// Whether `path`'s extension is `ext` (ignoring case).
fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .is_some_and(|e| e.to_string_lossy().eq_ignore_ascii_case(ext))
}

/// Whether an output goes to LAS (refusing LAZ, which is not written).
fn las_output(path: &Path) -> Result<bool> {
    if has_extension(path, "laz") {
        bail!(
            "{}: writing compressed LAZ is not supported; name the output `.las`",
            path.display()
        );
    }
    Ok(has_extension(path, "las"))
}

/// What a LAS input keeps for the outputs.
struct LasSource {
    header: las::LasHeader,
    ping_gps_time: Vec<f64>,
}

/// Parses `--bins`.
pub fn parse_bins(s: &str) -> Result<Binning, String> {
    match s {
        "beam" => Ok(Binning::Beam),
        "across" => Ok(Binning::AcrossAuto),
        _ => {
            let width = s
                .strip_prefix("across:")
                .ok_or_else(|| format!("`{s}` is not `beam`, `across` or `across:WIDTH_M`"))?;
            match width.parse::<f64>() {
                Ok(w) if w.is_finite() && w > 0.0 => Ok(Binning::Across { width_m: w }),
                _ => Err(format!(
                    "bin width `{width}` is not a positive number of metres"
                )),
            }
        }
    }
}

fn parse_pick(s: &str) -> Result<PickRule, String> {
    match s {
        "median" => Ok(PickRule::Median),
        "paper" => Ok(PickRule::Paper),
        _ => Err(format!("`{s}` is not `median` or `paper`")),
    }
}

fn parse_order(s: &str) -> Result<IhoOrder, String> {
    IhoOrder::from_name(s)
        .ok_or_else(|| format!("`{s}` is not an IHO order: exclusive, special, 1a, 1b or 2"))
}

fn read_input(path: &Path, format: InputFormat) -> Result<(Soundings, Option<LasSource>)> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let is_las = match format {
        InputFormat::Auto => has_extension(path, "las") || has_extension(path, "laz"),
        InputFormat::Csv => false,
        InputFormat::Las => true,
    };
    if !is_las {
        let s = csv::read(BufReader::new(file))
            .with_context(|| format!("cannot read {}", path.display()))?;
        return Ok((s, None));
    }
    let input = las::read(file).with_context(|| format!("cannot read {}", path.display()))?;
    eprintln!("{}", input.ping_rule.describe());
    Ok((
        input.soundings,
        Some(LasSource {
            header: input.header,
            ping_gps_time: input.ping_gps_time,
        }),
    ))
}

/// The sonar format of `path` by its first bytes, whatever its name; `None` for anything else
/// (CSV, LAS).
fn sniff_file(path: &Path) -> Result<Option<swathclean_formats::sonar::Format>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut head = Vec::with_capacity(SNIFF_BYTES);
    file.take(SNIFF_BYTES as u64)
        .read_to_end(&mut head)
        .with_context(|| format!("cannot read {}", path.display()))?;
    Ok(sniff(&head))
}

/// What names a file for the overwrite checks: its device and inode if it exists (so a hard
/// link, a symbolic link or a bind mount of one file is that file), else its directory's
/// device and inode and its name.
#[derive(Debug, PartialEq, Eq)]
enum FileId {
    Exists(u64, u64),
    New(u64, u64, std::ffi::OsString),
}

/// The `FileId` of `path`; an error naming it if its directory does not exist.
fn file_id(path: &Path) -> Result<FileId> {
    use std::os::unix::fs::MetadataExt;
    match std::fs::metadata(path) {
        Ok(m) => return Ok(FileId::Exists(m.dev(), m.ino())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("cannot look at {}", path.display())),
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .with_context(|| format!("{}: not a file name", path.display()))?;
    let m = std::fs::metadata(dir).with_context(|| {
        format!(
            "cannot create {}: its directory {} is not there",
            path.display(),
            dir.display()
        )
    })?;
    Ok(FileId::New(m.dev(), m.ino(), name.to_os_string()))
}

/// The temporary name beside `path` that an output is written under until the whole run has
/// succeeded (see `run`).
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.swathclean-{}.part", std::process::id()))
}

/// Opens the output `path` for writing: its temporary file (`temp_path`), renamed into place
/// by `run` once every output is written.
fn create(path: &Path) -> Result<BufWriter<std::fs::File>> {
    let file = std::fs::File::create(temp_path(path))
        .with_context(|| format!("cannot create {}", path.display()))?;
    Ok(BufWriter::new(file))
}

/// Opens the output `path`'s temporary file (`temp_path`) for reading and writing, unbuffered:
/// for an output that is written as a stream and then patched by seeking back (a LAS header).
fn create_read_write(path: &Path) -> Result<std::fs::File> {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(temp_path(path))
        .with_context(|| format!("cannot create {}", path.display()))
}

/// Refuses outputs that are the input or one another (by `FileId`), and creates each one's
/// temporary file, so that a missing or read-only directory fails before the cleaning starts.
/// Returns the outputs' paths.
fn prepare_outputs(args: &CleanArgs) -> Result<Vec<PathBuf>> {
    use std::os::unix::fs::MetadataExt;
    let outputs: Vec<PathBuf> = [
        Some(&args.cells),
        Some(&args.soundings),
        args.summary.as_ref(),
        args.features.as_ref(),
    ]
    .into_iter()
    .flatten()
    .cloned()
    .collect();
    let input = std::fs::metadata(&args.input)
        .with_context(|| format!("cannot open {}", args.input.display()))?;
    let input = FileId::Exists(input.dev(), input.ino());
    let mut ids = Vec::with_capacity(outputs.len());
    for out in &outputs {
        let id = file_id(out)?;
        if id == input {
            bail!("{} is the input: choose another output file", out.display());
        }
        // Nor may two outputs be one file (the later would overwrite the earlier).
        if ids.contains(&id) {
            bail!(
                "{} is named for two outputs: choose one file each",
                out.display()
            );
        }
        ids.push(id);
    }
    for (k, out) in outputs.iter().enumerate() {
        if let Err(e) = std::fs::File::create(temp_path(out)) {
            remove_temps(&outputs[..k]);
            return Err(e).with_context(|| format!("cannot create {}", out.display()));
        }
    }
    Ok(outputs)
}

/// Removes the temporary files of `outputs` (a failed run leaves none behind).
fn remove_temps(outputs: &[PathBuf]) {
    for out in outputs {
        // Already gone is fine: nothing to clean up.
        let _ = std::fs::remove_file(temp_path(out));
    }
}

/// Moves every output's temporary file into place, each flushed to disk first.
fn commit_outputs(outputs: &[PathBuf]) -> Result<()> {
    for out in outputs {
        let temp = temp_path(out);
        std::fs::File::open(&temp)
            .and_then(|f| f.sync_all())
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    for out in outputs {
        std::fs::rename(temp_path(out), out)
            .with_context(|| format!("cannot move the finished {} into place", out.display()))?;
    }
    Ok(())
}

/// Runs `swathclean clean`. Every output is written under a temporary name beside its target
/// (`temp_path`) and renamed into place only when the whole run has succeeded: a failed run
/// (disk full, a bad input found late) leaves no truncated file under an output's name and an
/// earlier file of that name untouched.
pub fn run(args: &CleanArgs) -> Result<()> {
    if args.block_pings == 0 {
        bail!("--block-pings must be at least 1");
    }
    if args.overlap_pings >= args.block_pings {
        bail!("--overlap-pings must be smaller than --block-pings");
    }
    if args.block_pings > MAX_BLOCK_PINGS || args.block_pings.checked_mul(MAX_BEAMS).is_none() {
        bail!(
            "--block-pings {} is more than {MAX_BLOCK_PINGS} pings: a block of it would not fit in memory",
            args.block_pings
        );
    }
    // Refuse unwritable output formats, and outputs that would overwrite the input (a LAS
    // soundings output re-reads it), before the work.
    las_output(&args.cells)?;
    las_output(&args.soundings)?;
    let outputs = prepare_outputs(args)?;
    match clean(args) {
        Ok(()) => commit_outputs(&outputs).inspect_err(|_| remove_temps(&outputs)),
        Err(e) => {
            remove_temps(&outputs);
            Err(e)
        }
    }
}

/// The cleaning of `run`, writing the outputs' temporary files.
fn clean(args: &CleanArgs) -> Result<()> {
    let params = BlockParams {
        grid: GridParams {
            binning: args.bins,
            pick: args.pick,
        },
        verdicts: VerdictParams {
            order: args.order,
            ..VerdictParams::default()
        },
        ..BlockParams::default()
    };
    let swath = SwathParams {
        block_pings: args.block_pings,
        overlap_pings: args.overlap_pings,
    };
    if args.format == InputFormat::Auto
        && let Some(format) = sniff_file(&args.input)?
    {
        return sonar::run(args, format, params, swath);
    }
    if has_extension(&args.soundings, "gsf") {
        bail!(
            "{}: a GSF soundings output needs a GSF input",
            args.soundings.display()
        );
    }
    let started = Instant::now();
    let (soundings, las_source) = read_input(&args.input, args.format)?;
    if las_source.is_some() && matches!(args.bins, Binning::Beam) {
        eprintln!(
            "LAS beams are positions within the ping: if pings have dropped points, `--bins across` bins them more faithfully"
        );
    }
    let file =
        to_pings(&soundings).with_context(|| format!("cannot clean {}", args.input.display()))?;
    check_sizes(args, &soundings, &file)?;
    let terminal = std::io::stderr().is_terminal();
    let mut progress = |done: usize, total: usize| {
        if terminal {
            eprint!(
                "\rcleaning: {done}/{total} pings ({:.0} %), {:.1} s",
                100.0 * done as f64 / total.max(1) as f64,
                started.elapsed().as_secs_f64()
            );
        }
    };
    let blocks = clean_pings(&file.pings, swath, &params, &mut progress);
    if terminal {
        eprintln!();
    }
    let seconds = started.elapsed().as_secs_f64();

    let out = Written {
        file: &file,
        blocks: &blocks,
        las_source: las_source.as_ref(),
        verdicts: &params.verdicts,
    };
    write_cells(&args.cells, &soundings, &out)?;
    write_soundings(&args.soundings, &args.input, &soundings, &out)?;
    let features = features(&blocks, &file.ping_ids);
    if let Some(path) = &args.features {
        let mut w = create(path)?;
        csv::write_features(&mut w, soundings.vertical, features.iter().copied())
            .and_then(|()| w.flush())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let mut summary = summary(&soundings, &file, &blocks, seconds);
    summary["features"] = features.len().into();
    // Blocks whose grid was too coarse for the feature pass looked for none.
    let coarse = blocks
        .iter()
        .filter(|b| b.cleaned.features_too_coarse.is_some())
        .count();
    summary["blocks_without_feature_search"] = coarse.into();
    let (cells, meeting) = swathclean_core::batch::cells_meeting_order(&blocks, &params.verdicts);
    summary["order"] = params.verdicts.order.name().into();
    summary["cells_with_a_value"] = cells.into();
    summary["cells_meeting_order"] = meeting.into();
    if let Some(path) = &args.summary {
        let mut w = create(path)?;
        serde_json::to_writer_pretty(&mut w, &summary)
            .with_context(|| format!("cannot write {}", path.display()))?;
        writeln!(w).and_then(|()| w.flush())?;
    }
    let (flags, _) = totals(&blocks);
    let rejected: usize = flags[1..].iter().sum();
    eprintln!(
        "cleaned {} soundings in {} pings ({} blocks) in {seconds:.2} s: {rejected} rejected ({} of an object's), {} cells, {} feature candidates",
        soundings.len(),
        file.pings.len(),
        blocks.len(),
        flags[swathclean_core::verdict::Flag::Feature as usize],
        summary["cells"],
        features.len()
    );
    if let Some(w) = blocks.first().and_then(|b| b.cleaned.bin_width_m)
        && matches!(args.bins, Binning::AcrossAuto)
    {
        eprintln!("across-track bin width picked from the data: {w:.3} m");
    }
    if coarse > 0 {
        eprintln!(
            "no feature candidates looked for in {coarse} of {} blocks: their cells are coarser than {:.2} m",
            blocks.len(),
            swathclean_core::clean::FeatureParams::default().max_cell_m()
        );
    }
    Ok(())
}

/// The most pings per block `--block-pings` takes, pings (16 times the onboard service's
/// largest, `swath.block-pings` = 4096).
const MAX_BLOCK_PINGS: usize = 65_536;

/// A `--bins beam` grid with more than this many cells per sounding is mostly empty, cells per
/// sounding (a full swath has about one).
const SPARSE_GRID_FACTOR: usize = 8;

/// A grid of at most this many cells is never refused as mostly empty, cells (a small file's
/// ragged edges).
const SPARSE_GRID_MIN_CELLS: usize = 65_536;

/// Refuses an input that is no use or would make the cleaner's blocks unbounded: no sounding
/// with finite x, y and z, a ping of more than `MAX_BEAMS` beams, with `--bins beam` a grid
/// mostly empty (a `beam` column that counts soundings rather than beams within a ping), or a
/// block whose cleaning needs more memory than is left (`memory::check_block`).
fn check_sizes(
    args: &CleanArgs,
    soundings: &Soundings,
    file: &swathclean_formats::FilePings,
) -> Result<()> {
    let input = args.input.display();
    if !soundings
        .xyz
        .iter()
        .any(|p| p.iter().all(|v| v.is_finite()))
    {
        bail!(
            "{input}: none of its {} soundings has finite x, y and z: nothing is left to clean",
            soundings.len()
        );
    }
    for (p, id) in file.pings.iter().zip(&file.ping_ids) {
        if p.beams.len() > MAX_BEAMS {
            bail!(
                "{input}: ping {id} has {} soundings, more than the {MAX_BEAMS} beams a ping may have: check the ping column (or, for LAS, the ping rule printed above)",
                p.beams.len()
            );
        }
    }
    let available = memory::available_bytes();
    for chunk in file.pings.chunks(args.block_pings) {
        let bins = memory::grid_bins(chunk, args.bins);
        if matches!(args.bins, Binning::Beam) {
            let n: usize = chunk.iter().map(|p| p.beams.len()).sum();
            let cells = chunk.len().saturating_mul(bins);
            if cells > SPARSE_GRID_MIN_CELLS && cells > n.saturating_mul(SPARSE_GRID_FACTOR) {
                bail!(
                    "{input}: with --bins beam a block of {} pings has {bins} beam numbers, a grid of {cells} cells for {n} soundings: is the beam column a running index? use --bins across",
                    chunk.len(),
                );
            }
        }
        let soundings = chunk.iter().map(|p| p.beams.len()).sum();
        memory::check_block(&input.to_string(), chunk.len(), bins, soundings, available)?;
    }
    Ok(())
}

/// What the cells and soundings outputs are written from.
struct Written<'a> {
    file: &'a swathclean_formats::FilePings,
    blocks: &'a [PublishedBlock],
    las_source: Option<&'a LasSource>,
    verdicts: &'a VerdictParams,
}

fn write_cells(path: &Path, s: &Soundings, out: &Written<'_>) -> Result<()> {
    let (file, blocks, las_source) = (out.file, out.blocks, out.las_source);
    if las_output(path)? {
        let gps_time = |ping: u64| {
            las_source
                .and_then(|l| l.ping_gps_time.get(ping as usize).copied())
                .unwrap_or(ping as f64)
        };
        let cells = blocks.iter().flat_map(|b| {
            let nb = b.cleaned.n_bins;
            b.publish.clone().flat_map(move |row| {
                let time = gps_time(file.ping_ids[b.first_ping + row]);
                b.cleaned.cells[row * nb..(row + 1) * nb]
                    .iter()
                    .map(move |c| las::LasCell {
                        gps_time: time,
                        xyz: [c.x, c.y, c.z],
                        sigma_z: c.sigma_z,
                        class: c.class,
                    })
            })
        });
        let mut w = create(path)?;
        return las::write_cells(&mut w, cells, las_source.map(|l| &l.header))
            .and_then(|()| w.flush())
            .with_context(|| format!("cannot write {}", path.display()));
    }
    let rows = blocks.iter().flat_map(|b| {
        let nb = b.cleaned.n_bins;
        b.publish.clone().flat_map(move |row| {
            let ping = file.ping_ids[b.first_ping + row];
            (0..nb).map(move |bin| {
                let c = &b.cleaned.cells[row * nb + bin];
                CellRow {
                    ping,
                    bin: b.cleaned.bin_labels[bin],
                    xyz: [c.x, c.y, c.z],
                    sigma_z: c.sigma_z,
                    class: c.class.name(),
                    meets_order: out.verdicts.meets_order(c.z, c.sigma_z),
                }
            })
        })
    });
    let mut w = create(path)?;
    csv::write_cells(&mut w, s.vertical, rows)
        .and_then(|()| w.flush())
        .with_context(|| format!("cannot write {}", path.display()))
}

fn write_soundings(path: &Path, input: &Path, s: &Soundings, out: &Written<'_>) -> Result<()> {
    let (file, blocks, las_source) = (out.file, out.blocks, out.las_source);
    // Verdicts by input row, so the output keeps the input's order.
    let mut by_row: Vec<Option<(swathclean_core::verdict::Flag, f64, f64)>> =
        swathclean_formats::try_with_capacity(s.len())
            .with_context(|| format!("cannot write {}", path.display()))?;
    by_row.resize(s.len(), None);
    // Index of each ping's first beam in `file.row_of`.
    let mut first_beam = Vec::with_capacity(file.pings.len() + 1);
    let mut acc = 0;
    for p in &file.pings {
        first_beam.push(acc);
        acc += p.beams.len();
    }
    for b in blocks {
        for v in &b.cleaned.soundings {
            let row = v.ping as usize;
            if !b.publish.contains(&row) {
                continue;
            }
            let input_row = file.row_of[first_beam[b.first_ping + row] + v.beam_idx as usize];
            by_row[input_row] = Some((v.flag, v.residual_m, v.residual_sigma));
        }
    }
    let verdict =
        |r: usize| by_row[r].unwrap_or((swathclean_core::verdict::Flag::Invalid, 0.0, 0.0));
    if las_output(path)? {
        let mut w = create(path)?;
        let written = match las_source {
            Some(l) => {
                let verdicts: Vec<_> = (0..s.len())
                    .map(|r| {
                        let (flag, residual_m, _) = verdict(r);
                        (flag, residual_m)
                    })
                    .collect();
                let src = std::fs::File::open(input)
                    .with_context(|| format!("cannot open {} again", input.display()))?;
                las::write_soundings(src, &l.header, &mut w, &verdicts)
            }
            None => las::write_new_soundings(
                &mut w,
                (0..s.len()).map(|r| {
                    let (flag, residual_m, _) = verdict(r);
                    (s.ping[r], s.xyz[r], flag, residual_m)
                }),
            ),
        };
        return written
            .and_then(|()| w.flush())
            .with_context(|| format!("cannot write {}", path.display()));
    }
    let rows = (0..s.len()).map(|r| {
        let (flag, residual_m, residual_sigma) =
            by_row[r].unwrap_or((swathclean_core::verdict::Flag::Invalid, 0.0, 0.0));
        SoundingRow {
            ping: s.ping[r],
            beam: s.beam[r],
            xyz: s.xyz[r],
            flag: flag.name(),
            residual_m,
            residual_sigma,
            residual_tvu: out.verdicts.deviation_tvu(s.xyz[r][2], residual_m),
            sonar_flags: None,
        }
    });
    let mut w = create(path)?;
    csv::write_soundings(&mut w, s.vertical, rows)
        .and_then(|()| w.flush())
        .with_context(|| format!("cannot write {}", path.display()))
}

fn median(mut v: Vec<f64>) -> f64 {
    swathclean_core::stats::upper_median_in_place(&mut v)
}

fn summary(
    s: &Soundings,
    file: &swathclean_formats::FilePings,
    blocks: &[PublishedBlock],
    seconds: f64,
) -> serde_json::Value {
    let (flags, classes) = totals(blocks);
    let fits: Vec<_> = blocks.iter().map(|b| b.cleaned.fit).collect();
    let bin_width = blocks.first().and_then(|b| b.cleaned.bin_width_m);
    summary_of(
        s.len(),
        file.pings.len(),
        blocks.len(),
        flags,
        classes,
        &fits,
        bin_width,
        seconds,
    )
}

/// The summary of a clean from its counts and the blocks' fit reports.
#[expect(
    clippy::too_many_arguments,
    reason = "the summary's fields, each named once"
)]
fn summary_of(
    soundings: usize,
    pings: usize,
    n_blocks: usize,
    flags: [usize; 6],
    classes: [usize; 4],
    fits: &[swathclean_core::block::FitReport],
    bin_width_m: Option<f64>,
    seconds: f64,
) -> serde_json::Value {
    let noise = |c: usize| median(fits.iter().map(|f| f.noise_sigma_m[c]).collect());
    let flag_counts: serde_json::Map<String, serde_json::Value> = flag_names()
        .iter()
        .zip(flags)
        .map(|(n, v)| ((*n).to_string(), v.into()))
        .collect();
    let class_counts: serde_json::Map<String, serde_json::Value> = class_names()
        .iter()
        .zip(classes)
        .map(|(n, v)| ((*n).to_string(), v.into()))
        .collect();
    serde_json::json!({
        "soundings": soundings,
        "pings": pings,
        "cells": classes.iter().sum::<usize>(),
        "blocks": n_blocks,
        "rank": median(fits.iter().map(|f| f.rank as f64).collect()) as usize,
        "rank_per_block": fits.iter().map(|f| f.rank).collect::<Vec<_>>(),
        "iterations": fits.iter().map(|f| f.iterations).sum::<usize>(),
        "iterations_per_block": fits.iter().map(|f| f.iterations).collect::<Vec<_>>(),
        "converged": fits.iter().all(|f| f.stop == swathclean_core::clean::StopReason::Converged),
        "stop_per_block": fits.iter().map(|f| f.stop.name()).collect::<Vec<_>>(),
        "seconds": seconds,
        "bin_width_m": bin_width_m,
        "flags": flag_counts,
        "classes": class_counts,
        "noise_sigma_m": {"x": noise(0), "y": noise(1), "z": noise(2)},
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// A survey of 160 pings of 120 beams at 0.5 x 0.4 m over a gentle slope with 3 cm of
    /// noise, and a rock of 2.5 m radius and 1.5 m height standing on it at (8, 32).
    fn survey_csv() -> String {
        survey_csv_at(1.0)
    }

    /// `survey_csv` with its soundings `scale` times as far apart (the rock as large).
    fn survey_csv_at(scale: f64) -> String {
        let mut rng = StdRng::seed_from_u64(8);
        let noise = Normal::new(0.0, 0.03).unwrap();
        let mut text = String::from("ping,beam,x,y,depth\n");
        for ping in 0..160 {
            for beam in 0..120 {
                let (x, y) = (
                    (beam as f64 - 60.0) * 0.5 * scale,
                    ping as f64 * 0.4 * scale,
                );
                let u = (x - 8.0).hypot(y - 32.0) / 2.5;
                let rock = if u < 1.0 {
                    1.5 * (0.3 + 0.7 * (1.0 - u * u).sqrt())
                } else {
                    0.0
                };
                let z = -30.0 + 0.01 * y + rock + noise.sample(&mut rng);
                text.push_str(&format!("{ping},{beam},{x},{y},{:.4}\n", -z));
            }
        }
        text
    }

    /// The arguments of a clean of `dir/in.csv` into every output, with the defaults.
    pub(super) fn args_in(dir: &std::path::Path) -> CleanArgs {
        let path = |name: &str| dir.join(name);
        CleanArgs {
            input: path("in.csv"),
            format: InputFormat::Auto,
            cells: path("cells.csv"),
            soundings: path("soundings.csv"),
            summary: Some(path("summary.json")),
            features: Some(path("features.csv")),
            bins: Binning::Beam,
            pick: PickRule::Median,
            block_pings: SwathParams::default().block_pings,
            overlap_pings: SwathParams::default().overlap_pings,
            order: IhoOrder::default(),
        }
    }

    #[test]
    fn a_rock_is_listed_as_a_feature_and_its_soundings_flagged() {
        let dir = std::env::temp_dir().join(format!("swathclean-batch-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = |name: &str| dir.join(name);
        std::fs::write(path("in.csv"), survey_csv()).unwrap();
        let args = args_in(&dir);
        run(&args).unwrap();
        let features = std::fs::read_to_string(path("features.csv")).unwrap();
        let rows: Vec<Vec<f64>> = features
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(
            features.lines().next(),
            Some("ping,x,y,top_depth,height_m,width_m,soundings")
        );
        assert_eq!(rows.len(), 1, "{features}");
        let f = &rows[0];
        assert!(
            (f[1] - 8.0).abs() < 1.0 && (f[2] - 32.0).abs() < 1.0,
            "{features}"
        );
        // Its top is 1.5 m above the seafloor at 30 m depth (the input's vertical: depth).
        assert!((f[3] - (30.0 - 0.32 - 1.5)).abs() < 0.2, "{features}");
        assert!((f[4] - 1.5).abs() < 0.3 && f[5] < 6.0, "{features}");
        let flagged = std::fs::read_to_string(path("soundings.csv"))
            .unwrap()
            .lines()
            .filter(|l| l.contains(",feature,"))
            .count();
        assert_eq!(flagged as f64, f[6], "{features}");
        assert!(flagged > 50, "{flagged}");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["features"], 1);
        assert_eq!(summary["order"], "1a");
        let meeting = summary["cells_meeting_order"].as_u64().unwrap();
        assert!(meeting > 0 && meeting <= summary["cells_with_a_value"].as_u64().unwrap());
        assert_eq!(summary["flags"]["feature"], flagged);
        assert_eq!(summary["blocks_without_feature_search"], 0);
        // Two outputs in one file are refused before any work.
        let twice = CleanArgs {
            features: Some(path("cells.csv")),
            ..args
        };
        let err = run(&twice).unwrap_err().to_string();
        assert!(err.contains("named for two outputs"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A fresh directory for one test.
    fn test_dir(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("swathclean-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// The names in `dir` other than `keep`.
    fn others(dir: &std::path::Path, keep: &[&str]) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| !keep.contains(&n.as_str()))
            .collect();
        names.sort();
        names
    }

    #[test]
    fn an_output_that_is_the_input_by_a_hard_link_is_refused() {
        let dir = test_dir("hardlink");
        let path = |name: &str| dir.join(name);
        let text = survey_csv();
        std::fs::write(path("in.csv"), &text).unwrap();
        std::fs::hard_link(path("in.csv"), path("link.csv")).unwrap();
        std::os::unix::fs::symlink(path("in.csv"), path("sym.csv")).unwrap();
        for name in ["link.csv", "sym.csv"] {
            for soundings in [true, false] {
                let mut args = args_in(&dir);
                if soundings {
                    args.soundings = path(name);
                } else {
                    args.summary = Some(path(name));
                }
                let err = run(&args).unwrap_err().to_string();
                assert!(err.contains("is the input"), "{err}");
                assert_eq!(std::fs::read_to_string(path("in.csv")).unwrap(), text);
            }
        }
        // Two names of one file are two outputs in one file.
        std::fs::write(path("a.csv"), "old").unwrap();
        std::fs::hard_link(path("a.csv"), path("b.csv")).unwrap();
        let mut args = args_in(&dir);
        args.cells = path("a.csv");
        args.features = Some(path("b.csv"));
        let err = run(&args).unwrap_err().to_string();
        assert!(err.contains("named for two outputs"), "{err}");
        assert_eq!(std::fs::read_to_string(path("a.csv")).unwrap(), "old");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_failed_run_leaves_earlier_outputs_untouched_and_no_partial_file() {
        let dir = test_dir("failed-run");
        let path = |name: &str| dir.join(name);
        std::fs::write(path("in.csv"), survey_csv()).unwrap();
        for out in ["cells.csv", "soundings.csv", "summary.json", "features.csv"] {
            std::fs::write(path(out), "old").unwrap();
        }
        let keep = [
            "in.csv",
            "cells.csv",
            "soundings.csv",
            "summary.json",
            "features.csv",
        ];
        // An output in a directory that is not there: refused before any work, naming it.
        let mut args = args_in(&dir);
        args.features = Some(path("missing/features.csv"));
        let started = Instant::now();
        let err = format!("{:#}", run(&args).unwrap_err());
        assert!(
            err.contains("missing/features.csv") && err.contains("is not there"),
            "{err}"
        );
        assert!(
            started.elapsed().as_secs_f64() < 0.5,
            "refused only after the work"
        );
        // A run that fails after its outputs are opened (the input is bad on its last line).
        let mut bad = survey_csv();
        bad.push_str("159,120,1,2,abc\n");
        std::fs::write(path("in.csv"), bad).unwrap();
        let err = run(&args_in(&dir)).unwrap_err().to_string();
        assert!(err.contains("cannot read"), "{err}");
        for out in &keep[1..] {
            assert_eq!(std::fs::read_to_string(path(out)).unwrap(), "old", "{out}");
        }
        assert_eq!(others(&dir, &keep), Vec::<String>::new());
        // A run that succeeds replaces them all, and leaves no temporary file.
        std::fs::write(path("in.csv"), survey_csv()).unwrap();
        run(&args_in(&dir)).unwrap();
        for out in &keep[1..] {
            assert_ne!(std::fs::read_to_string(path(out)).unwrap(), "old", "{out}");
        }
        assert_eq!(others(&dir, &keep), Vec::<String>::new());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unbounded_or_empty_inputs_are_refused_naming_the_setting() {
        let dir = test_dir("unbounded");
        let path = |name: &str| dir.join(name);
        let err_of = |text: &str, args: &CleanArgs| {
            std::fs::write(path("in.csv"), text).unwrap();
            format!("{:#}", run(args).unwrap_err())
        };
        let survey = survey_csv();
        for pings in [1_000_000_000, usize::MAX] {
            let args = CleanArgs {
                block_pings: pings,
                ..args_in(&dir)
            };
            let err = err_of(&survey, &args);
            assert!(
                err.contains("--block-pings") && err.contains("65536"),
                "{err}"
            );
        }
        // Every value NaN.
        let nan: String = std::iter::once("ping,beam,x,y,z\n".to_string())
            .chain((0..100).map(|k| format!("{},{},nan,nan,nan\n", k / 10, k % 10)))
            .collect();
        let err = err_of(&nan, &args_in(&dir));
        assert!(
            err.contains("none of its 100 soundings has finite"),
            "{err}"
        );
        // One ping of 5000 beams.
        let wide: String = std::iter::once("ping,beam,x,y,z\n".to_string())
            .chain((0..5000).map(|b| format!("0,{b},{},0,-30\n", b as f64 * 0.1)))
            .collect();
        let err = err_of(&wide, &args_in(&dir));
        assert!(
            err.contains("ping 0 has 5000 soundings, more than the 4096"),
            "{err}"
        );
        // A beam column that is a running index: 160 pings of 120 soundings numbered 0 to 19199.
        let running: String = survey
            .lines()
            .enumerate()
            .map(|(k, l)| match k {
                0 => format!("{l}\n"),
                _ => {
                    let (ping, rest) = l.split_once(',').unwrap();
                    let (_, rest) = rest.split_once(',').unwrap();
                    format!("{ping},{},{rest}\n", k - 1)
                }
            })
            .collect();
        let err = err_of(&running, &args_in(&dir));
        assert!(
            err.contains("running index") && err.contains("--bins across"),
            "{err}"
        );
        // The same soundings binned across track are cleaned.
        let across = CleanArgs {
            bins: Binning::AcrossAuto,
            ..args_in(&dir)
        };
        run(&across).unwrap();
        // Blocks of 65,536 pings of two soundings 4 km apart in 1 mm bins: 8192 bins (the
        // core's most), 256 GiB to clean a block, refused before the core allocates it.
        let far: String = std::iter::once("ping,beam,x,y,z,across\n".to_string())
            .chain((0..131_072).map(|k| {
                let a = if k % 2 == 0 { -2000 } else { 2000 };
                format!("{},{},{a},{},-30,{a}\n", k / 2, k % 2, k / 2)
            }))
            .collect();
        let fine = CleanArgs {
            bins: Binning::Across { width_m: 0.001 },
            block_pings: 65_536,
            ..args_in(&dir)
        };
        let err = err_of(&far, &fine);
        let mib = shared::config::solve_bytes(65_536, 8192).div_ceil(1 << 20);
        assert!(
            err.contains(&format!(
                "a block of 65536 pings x 8192 bins with 131072 soundings needs about {mib} MiB to clean"
            )) && err.contains("use a smaller --block-pings"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_grid_too_coarse_for_features_is_said_so_in_the_summary() {
        // Soundings 2 x 1.6 m apart: the feature radius is under 3 cells across track, so
        // no block looks for features, and the summary counts them rather than leaving a
        // silent zero.
        let dir = std::env::temp_dir().join(format!("swathclean-coarse-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = |name: &str| dir.join(name);
        std::fs::write(path("in.csv"), survey_csv_at(4.0)).unwrap();
        let args = args_in(&dir);
        run(&args).unwrap();
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["features"], 0);
        assert!(
            summary["blocks"].as_u64().is_some_and(|b| b > 0),
            "{summary}"
        );
        assert_eq!(summary["blocks_without_feature_search"], summary["blocks"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
