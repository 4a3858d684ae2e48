//! `swathclean clean` of a raw sonar file (Kongsberg `.all`, `.kmall`, GSF), streamed: pings
//! are read one by one, fed to the batch cleaner, and each cleaned block's published rows are
//! written at once, so a survey file of any size is cleaned with memory for a block. The LAS
//! outputs are streamed too (`las::NewLasStream`: each point written as its block is cleaned,
//! the header's count and bounds written at the end by seeking back); only the GSF edits, one
//! (ping, beam) per automatic reject, are held until the end, when the input is copied with
//! them.
//!
//! The soundings output has one row per beam of the file, the sonar's own invalid detections
//! included (flagged `invalid`, with their original flag bits in `sonar_flags`); positions are
//! metres east and north around the first ping, depth positive down.

use super::{CleanArgs, create, las_output, summary_of};
use anyhow::{Context, Result, bail};
use std::cell::Cell;
use std::collections::VecDeque;
use std::io::{BufReader, BufWriter, IsTerminal, Read, Write};
use std::path::Path;
use std::rc::Rc;
use std::time::Instant;
use swathclean_core::batch::{
    BatchCleaner, PublishedBlock, block_features, cells_meeting_order, totals,
};
use swathclean_core::block::{BlockParams, FeatureLedger, FeatureReport, FitReport};
use swathclean_core::iho::VerdictParams;
use swathclean_core::ping::MAX_BEAMS;
use swathclean_core::swath::SwathParams;
use swathclean_core::verdict::Flag;
use swathclean_formats::Vertical;
use swathclean_formats::csv::{self, CellRow, SoundingRow};
use swathclean_formats::las;
use swathclean_formats::sonar::gsf_write::{RejectSet, write_rejects};
use swathclean_formats::sonar::kongsberg::MAX_POSITION_HOLD_S;
use swathclean_formats::sonar::{Format, LocalFrame, PingReader, RawPing};

/// Reader errors printed one by one before only counting them.
const ERRORS_SHOWN: usize = 20;

/// A reader that counts the bytes it has handed over, for the progress line.
struct Counted<R> {
    inner: R,
    bytes: Rc<Cell<u64>>,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.bytes.set(self.bytes.get() + n as u64);
        Ok(n)
    }
}

/// What the outputs need of a ping once its block is cleaned: the sonar's ping counter (GSF's
/// ping record ordinal) and each beam's number, world position, flag bits and validity.
struct PingNotes {
    ping_counter: u32,
    beams: Vec<BeamNote>,
}

struct BeamNote {
    beam: u32,
    xyz: [f64; 3],
    raw_flags: u16,
    valid: bool,
}

/// The outputs, written block by block, and the totals for the summary.
#[derive(Default)]
struct Outputs {
    cells: Option<BufWriter<std::fs::File>>,
    soundings: Option<BufWriter<std::fs::File>>,
    las_cells: Option<las::NewLasStream<std::fs::File>>,
    las_soundings: Option<las::NewLasStream<std::fs::File>>,
    rejects: Option<RejectSet>,
    features: Vec<(u64, FeatureReport)>,
    ledger: FeatureLedger,
    fits: Vec<FitReport>,
    flags: [usize; 6],
    classes: [usize; 4],
    soundings_written: usize,
    bin_width_m: Option<f64>,
    blocks: usize,
    coarse: usize,
    verdicts: VerdictParams,
    cells_with_a_value: usize,
    cells_meeting_order: usize,
}

impl Outputs {
    /// Writes the published rows of `b`, whose pings' notes are at the front of `notes`.
    fn block(&mut self, b: &PublishedBlock, notes: &mut VecDeque<PingNotes>) -> Result<()> {
        let (flags, classes) = totals(std::slice::from_ref(b));
        for (t, f) in self.flags.iter_mut().zip(flags) {
            *t += f;
        }
        for (t, c) in self.classes.iter_mut().zip(classes) {
            *t += c;
        }
        let (cells, meeting) = cells_meeting_order(std::slice::from_ref(b), &self.verdicts);
        self.cells_with_a_value += cells;
        self.cells_meeting_order += meeting;
        self.fits.push(b.cleaned.fit);
        self.bin_width_m = self.bin_width_m.or(b.cleaned.bin_width_m);
        self.blocks += 1;
        self.coarse += usize::from(b.cleaned.features_too_coarse.is_some());
        let found = block_features(&mut self.ledger, b);
        self.features
            .extend(found.into_iter().map(|(ping, f)| (ping as u64, f)));
        let nb = b.cleaned.n_bins;
        // The block's verdicts are ping by ping, beam by beam: where each row's start.
        let mut first = vec![0; b.cleaned.n_pings + 1];
        for v in &b.cleaned.soundings {
            first[v.ping as usize + 1] += 1;
        }
        for row in 0..b.cleaned.n_pings {
            first[row + 1] += first[row];
        }
        // Rows before the publish range were published by the previous block.
        for row in b.publish.clone() {
            let ping = (b.first_ping + row) as u64;
            let note = notes
                .pop_front()
                .context("a cleaned ping was published twice or out of order")?;
            for (bin, c) in b.cleaned.cells[row * nb..(row + 1) * nb].iter().enumerate() {
                let xyz = [c.x, c.y, c.z];
                let meets_order = self.verdicts.meets_order(c.z, c.sigma_z);
                match &mut self.cells {
                    Some(w) => {
                        let cell = CellRow {
                            ping,
                            bin: b.cleaned.bin_labels[bin],
                            xyz,
                            sigma_z: c.sigma_z,
                            class: c.class.name(),
                            meets_order,
                        };
                        csv::write_cell_row(w, Vertical::Depth, &cell)?;
                    }
                    None => {
                        if let Some(w) = &mut self.las_cells {
                            w.push(&las::cell_point(&las::LasCell {
                                gps_time: ping as f64,
                                xyz,
                                sigma_z: c.sigma_z,
                                class: c.class,
                            }))?;
                        }
                    }
                }
            }
            let verdicts = &b.cleaned.soundings[first[row]..first[row + 1]];
            if verdicts.len() != note.beams.len() {
                bail!("a cleaned block lost soundings of ping {ping}");
            }
            for (v, n) in verdicts.iter().zip(&note.beams) {
                // An automatic reject: not a feature's sounding, nor one the sonar had
                // already marked invalid.
                if let Some(r) = &mut self.rejects
                    && n.valid
                    && v.flag.is_withheld()
                {
                    r.insert(note.ping_counter, n.beam);
                }
                self.soundings_written += 1;
                match &mut self.soundings {
                    Some(w) => {
                        let row = SoundingRow {
                            ping,
                            beam: n.beam,
                            xyz: n.xyz,
                            flag: v.flag.name(),
                            residual_m: v.residual_m,
                            residual_sigma: v.residual_sigma,
                            residual_tvu: self.verdicts.deviation_tvu(n.xyz[2], v.residual_m),
                            sonar_flags: Some(n.raw_flags),
                        };
                        csv::write_sounding_row(w, Vertical::Depth, &row)?;
                    }
                    None => {
                        if let Some(w) = &mut self.las_soundings {
                            w.push(&las::new_sounding_point(ping, n.xyz, v.flag, v.residual_m))?;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// A LAS output of `path` streamed into its temporary file (read back only if its scale must
/// coarsen), with the extra-bytes attribute `extra`, quantised around 0.
fn las_stream(path: &Path, extra: (&str, &str)) -> Result<las::NewLasStream<std::fs::File>> {
    let file = super::create_read_write(path)?;
    las::NewLasStream::new(file, Some(extra), None, [0.0; 3])
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Whether `path` is a GSF output.
fn gsf_output(path: &Path) -> bool {
    super::has_extension(path, "gsf")
}

/// Cleans the sonar file `args.input` of `format` (see the module docs).
pub(super) fn run(
    args: &CleanArgs,
    format: Format,
    params: BlockParams,
    swath: SwathParams,
) -> Result<()> {
    let input = &args.input;
    let started = Instant::now();
    if gsf_output(&args.soundings) && format != Format::Gsf {
        bail!(
            "{}: a GSF soundings output needs a GSF input, and {} is .{}",
            args.soundings.display(),
            input.display(),
            format.extension()
        );
    }
    let file =
        std::fs::File::open(input).with_context(|| format!("cannot open {}", input.display()))?;
    let size = file.metadata().map_or(0, |m| m.len());
    let bytes = Rc::new(Cell::new(0u64));
    let counted = Counted {
        inner: BufReader::with_capacity(1 << 16, file),
        bytes: bytes.clone(),
    };
    let mut reader = PingReader::new(format, counted);
    eprintln!("{}: {} file", input.display(), format.extension());
    let mut out = Outputs {
        verdicts: params.verdicts,
        ..Outputs::default()
    };
    // x and y are metres around the first ping, z elevation: the LAS outputs' offset is 0.
    if las_output(&args.cells)? {
        out.las_cells = Some(las_stream(&args.cells, las::CELLS_EXTRA)?);
    } else {
        let mut w = create(&args.cells)?;
        csv::write_cell_header(&mut w, Vertical::Depth)?;
        out.cells = Some(w);
    }
    if gsf_output(&args.soundings) {
        out.rejects = Some(RejectSet::new());
    } else if las_output(&args.soundings)? {
        out.las_soundings = Some(las_stream(&args.soundings, las::SOUNDINGS_EXTRA)?);
    } else {
        let mut w = create(&args.soundings)?;
        csv::write_sounding_header(&mut w, Vertical::Depth, true)?;
        out.soundings = Some(w);
    }
    let binning = params.grid.binning;
    let (mut widest_bins, mut most_beams) = (0, 0);
    let mut cleaner = BatchCleaner::new(swath, params);
    let mut frame = LocalFrame::default();
    let mut notes: VecDeque<PingNotes> = VecDeque::new();
    let (mut seq, mut errors, mut invalid, mut too_wide) = (0u64, 0usize, 0usize, 0usize);
    let mut first_error = None;
    let terminal = std::io::stderr().is_terminal();
    let write = |e: std::io::Error| anyhow::Error::from(e);
    for item in reader.by_ref() {
        let raw: RawPing = match item {
            Ok(raw) => raw,
            Err(e) => {
                errors += 1;
                if errors <= ERRORS_SHOWN {
                    eprintln!("{}: skipped: {e}", input.display());
                }
                first_error.get_or_insert_with(|| e.to_string());
                continue;
            }
        };
        if raw.beams.len() > MAX_BEAMS {
            // More beams than any sonar forms: a damaged count, not a ping to grid.
            errors += 1;
            too_wide += 1;
            let e = format!(
                "ping {} has {} beams, more than the {MAX_BEAMS} a ping may have",
                raw.ping_counter,
                raw.beams.len()
            );
            if errors <= ERRORS_SHOWN {
                eprintln!("{}: skipped: {e}", input.display());
            }
            first_error.get_or_insert(e);
            continue;
        }
        let ping = frame.ping(&raw, seq);
        // A block is at most `block-pings` of the widest ping seen so far and of the most
        // soundings (the pings of one sonar span about the same bins); checked before the core
        // allocates it.
        let bins = super::memory::grid_bins(std::slice::from_ref(&ping), binning);
        if bins > widest_bins || ping.beams.len() > most_beams {
            widest_bins = widest_bins.max(bins);
            most_beams = most_beams.max(ping.beams.len());
            super::memory::check_block(
                &input.display().to_string(),
                swath.block_pings,
                widest_bins,
                swath.block_pings.saturating_mul(most_beams),
                super::memory::available_bytes(),
            )?;
        }
        seq += 1;
        invalid += raw.beams.iter().filter(|b| !b.valid).count();
        notes.push_back(PingNotes {
            ping_counter: raw.ping_counter,
            beams: raw
                .beams
                .iter()
                .zip(&ping.beams)
                .map(|(r, b)| BeamNote {
                    beam: r.beam,
                    xyz: ping.world(b),
                    raw_flags: r.raw_flags,
                    valid: r.valid,
                })
                .collect(),
        });
        for block in cleaner.push(ping) {
            out.block(&block, &mut notes)?;
            if terminal {
                eprint!(
                    "\rcleaning: {} pings, {:.0} % of the file, {:.1} s",
                    seq,
                    100.0 * bytes.get() as f64 / size.max(1) as f64,
                    started.elapsed().as_secs_f64()
                );
            }
        }
    }
    if let Some(block) = cleaner.finish() {
        out.block(&block, &mut notes)?;
    }
    if terminal {
        eprintln!();
    }
    if seq == 0 {
        bail!(
            "{}: no ping could be read{}",
            input.display(),
            first_error.map(|e| format!(": {e}")).unwrap_or_default()
        );
    }
    let seconds = started.elapsed().as_secs_f64();
    let stats = reader.stats().clone();
    for w in [out.cells.take(), out.soundings.take()]
        .into_iter()
        .flatten()
    {
        w.into_inner()
            .map_err(|e| write(e.into_error()))?
            .sync_all()
            .map_err(write)?;
    }
    for (w, path) in [
        (out.las_cells.take(), &args.cells),
        (out.las_soundings.take(), &args.soundings),
    ] {
        if let Some(w) = w {
            let (n, rescales, scale) = (w.len(), w.rescales(), w.scale());
            w.finish()
                .with_context(|| format!("cannot write {}", path.display()))?;
            if rescales > 0 {
                eprintln!(
                    "{}: {n} points; the extent needed a coarser scale than 1 mm: x, y, z {} {} {} m",
                    path.display(),
                    scale[0],
                    scale[1],
                    scale[2]
                );
            }
        }
    }
    if let Some(rejects) = &out.rejects {
        let src = std::fs::File::open(input)
            .with_context(|| format!("cannot open {} again", input.display()))?;
        let mut w = create(&args.soundings)?;
        let written = write_rejects(src, &mut w, rejects)
            .with_context(|| format!("cannot write {}", args.soundings.display()))?;
        w.flush()?;
        eprintln!(
            "{}: {} beams flagged 0x09 (ignore + filter) in {} of {} pings",
            args.soundings.display(),
            written.beams_flagged,
            written.pings_edited,
            written.pings
        );
    }
    if let Some(path) = &args.features {
        let mut w = create(path)?;
        csv::write_features(&mut w, Vertical::Depth, out.features.iter().copied())
            .and_then(|()| w.flush())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let mut summary = summary_of(
        out.soundings_written,
        seq as usize,
        out.blocks,
        out.flags,
        out.classes,
        &out.fits,
        out.bin_width_m,
        seconds,
    );
    summary["features"] = out.features.len().into();
    summary["blocks_without_feature_search"] = out.coarse.into();
    summary["format"] = format.extension().into();
    summary["order"] = out.verdicts.order.name().into();
    summary["cells_with_a_value"] = out.cells_with_a_value.into();
    summary["cells_meeting_order"] = out.cells_meeting_order.into();
    summary["sonar_invalid"] = invalid.into();
    summary["read"] = serde_json::json!({
        "errors": errors,
        "pings_over_max_beams": too_wide,
        "records": stats.records,
        "skipped_unknown": stats.skipped_unknown,
        "skipped_damaged": stats.skipped_damaged,
        "resync_bytes": stats.resync_bytes,
        "positions": stats.positions,
        "pings_interpolated": stats.pings_interpolated,
        "pings_held": stats.pings_held,
        "pings_held_beyond_limit": stats.pings_held_beyond_limit,
        "pings_without_position": stats.pings_without_position,
        "partial_pings_dropped": stats.partial_pings_dropped,
    });
    if let Some(path) = &args.summary {
        let mut w = create(path)?;
        serde_json::to_writer_pretty(&mut w, &summary)
            .with_context(|| format!("cannot write {}", path.display()))?;
        writeln!(w).and_then(|()| w.flush())?;
    }
    let rejected: usize = out.flags[1..].iter().sum();
    eprintln!(
        "cleaned {} soundings in {seq} pings ({} blocks) in {seconds:.2} s: {rejected} rejected ({invalid} marked invalid by the sonar, {} of an object's), {} feature candidates",
        out.soundings_written,
        out.blocks,
        out.flags[Flag::Feature as usize],
        out.features.len()
    );
    if stats.pings_held_beyond_limit + stats.pings_without_position > 0 {
        eprintln!(
            "positions: {} pings more than {MAX_POSITION_HOLD_S} s outside the position fixes (given the nearest fix's position), {} without any position",
            stats.pings_held_beyond_limit, stats.pings_without_position
        );
    }
    if errors + stats.skipped_damaged as usize + stats.skipped_unknown as usize > 0 {
        eprintln!(
            "read: {errors} errors, {} damaged and {} unknown datagrams or records skipped, {} bytes passed over",
            stats.skipped_damaged, stats.skipped_unknown, stats.resync_bytes
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Kongsberg `.all` datagram of `body` (type byte first): length, STX, body, ETX, checksum.
    fn datagram(body: &[u8]) -> Vec<u8> {
        let mut d = Vec::new();
        d.extend_from_slice(&((body.len() + 4) as u32).to_le_bytes());
        d.push(0x02);
        d.extend_from_slice(body);
        d.push(0x03);
        let sum = body.iter().fold(0u16, |s, &b| s.wrapping_add(u16::from(b)));
        d.extend_from_slice(&sum.to_le_bytes());
        d
    }

    /// The common head of a datagram of `kind`: EM2040, a date, `ms` after midnight, a counter.
    fn head(kind: u8, ms: u32, counter: u16) -> Vec<u8> {
        let mut b = vec![kind];
        b.extend_from_slice(&2040u16.to_le_bytes());
        b.extend_from_slice(&20200107u32.to_le_bytes());
        b.extend_from_slice(&ms.to_le_bytes());
        b.extend_from_slice(&counter.to_le_bytes());
        b.extend_from_slice(&99u16.to_le_bytes());
        b
    }

    /// A position fix ('P') at 10° N, 10° E.
    fn position(ms: u32) -> Vec<u8> {
        let mut b = head(b'P', ms, 0);
        b.extend_from_slice(&200_000_000i32.to_le_bytes());
        b.extend_from_slice(&100_000_000i32.to_le_bytes());
        b.extend_from_slice(&[0; 8]);
        b.extend_from_slice(&[0x81, 0, 0]);
        datagram(&b)
    }

    /// An XYZ88 ('X') ping of `n` valid beams 1 m apart across track over a flat 30 m seafloor.
    fn xyz88(ms: u32, counter: u16, n: usize) -> Vec<u8> {
        let mut b = head(b'X', ms, counter);
        b.extend_from_slice(&0u16.to_le_bytes()); // heading
        b.extend_from_slice(&15000u16.to_le_bytes()); // sound speed
        b.extend_from_slice(&0f32.to_le_bytes()); // transducer depth
        b.extend_from_slice(&(n as u16).to_le_bytes());
        b.extend_from_slice(&(n as u16).to_le_bytes()); // valid detections
        b.extend_from_slice(&[0; 8]); // sampling frequency, scanning info, spare
        for k in 0..n {
            let across = k as f32 - n as f32 / 2.0;
            b.extend_from_slice(&30f32.to_le_bytes());
            b.extend_from_slice(&across.to_le_bytes());
            b.extend_from_slice(&0f32.to_le_bytes());
            b.extend_from_slice(&[0; 4]); // window, quality, incidence
            b.extend_from_slice(&[0; 4]); // detection info (valid), cleaning, reflectivity
        }
        b.push(0); // spare
        datagram(&b)
    }

    /// A position fix ('P') at `lat_deg` N, 10° E.
    fn position_at(ms: u32, lat_deg: f64) -> Vec<u8> {
        let mut b = head(b'P', ms, 0);
        b.extend_from_slice(&((lat_deg * 2.0e7).round() as i32).to_le_bytes());
        b.extend_from_slice(&100_000_000i32.to_le_bytes());
        b.extend_from_slice(&[0; 8]);
        b.extend_from_slice(&[0x81, 0, 0]);
        datagram(&b)
    }

    #[test]
    fn las_outputs_are_streamed_and_hold_every_sounding() {
        let dir = std::env::temp_dir().join(format!("swathclean-laswide-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // 300 pings of 64 beams, 10 a second, the ship going north at about 5 m/s (a fix a
        // second), every 37th beam a spike: cleaned in several blocks of 64 pings.
        let mut file = Vec::new();
        for k in 0..300u32 {
            if k % 10 == 0 {
                file.extend_from_slice(&position_at(100 * k, 10.0 + 4.5e-5 * f64::from(k / 10)));
            }
            let mut ping = xyz88(100 * k + 50, k as u16, 64);
            if k % 37 == 5 {
                // Beam 20's depth, 30 m, made 36 m (checksum recomputed).
                let body = &ping[5..ping.len() - 3];
                let mut body = body.to_vec();
                let at = 40 - 5 + 20 * 20;
                body[at..at + 4].copy_from_slice(&36f32.to_le_bytes());
                ping = datagram(&body);
            }
            file.extend_from_slice(&ping);
        }
        file.extend_from_slice(&position_at(30_000, 10.0 + 4.5e-5 * 30.0));
        let input = dir.join("line.all");
        std::fs::write(&input, &file).unwrap();
        let base = CleanArgs {
            input,
            block_pings: 64,
            overlap_pings: 16,
            ..crate::clean::tests::args_in(&dir)
        };
        crate::clean::run(&base).unwrap();
        let csv_rows: Vec<Vec<String>> = std::fs::read_to_string(dir.join("soundings.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_owned).collect())
            .collect();
        let csv_cells = std::fs::read_to_string(dir.join("cells.csv"))
            .unwrap()
            .lines()
            .count()
            - 1;
        let args = CleanArgs {
            cells: dir.join("cells.las"),
            soundings: dir.join("soundings.las"),
            ..base
        };
        crate::clean::run(&args).unwrap();
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert!(summary["blocks"].as_u64().unwrap() > 3, "{summary}");
        let back = las::read(std::fs::File::open(dir.join("soundings.las")).unwrap()).unwrap();
        assert_eq!(back.header.point_count, 300 * 64);
        assert_eq!(csv_rows.len(), 300 * 64);
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for (row, xyz) in csv_rows.iter().zip(&back.soundings.xyz) {
            let x: f64 = row[2].parse().unwrap();
            let y: f64 = row[3].parse().unwrap();
            let depth: f64 = row[4].parse().unwrap();
            for (k, v) in [x, y, -depth].into_iter().enumerate() {
                assert!((xyz[k] - v).abs() <= 0.0005 + 1e-9, "{row:?} {xyz:?}");
                lo[k] = lo[k].min(xyz[k]);
                hi[k] = hi[k].max(xyz[k]);
            }
        }
        // The header's bounds, written at the end, are those of the points.
        let bytes = std::fs::read(dir.join("soundings.las")).unwrap();
        let f64_at = |at: usize| f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
        for k in 0..3 {
            assert!((f64_at(179 + 16 * k) - hi[k]).abs() < 1e-9, "max {k}");
            assert!((f64_at(187 + 16 * k) - lo[k]).abs() < 1e-9, "min {k}");
        }
        // The ship went north: about 5 m/s for 30 s.
        assert!(hi[1] - lo[1] > 140.0, "{lo:?} {hi:?}");
        // The spikes are withheld, classified noise, as the CSV's flags say.
        let off = back.header.point_offset as usize;
        let mut withheld = 0;
        for (i, row) in csv_rows.iter().enumerate() {
            let r = &bytes[off + 34 * i..][..34];
            assert_eq!(
                r[15] & 4 != 0,
                row[5] != "accepted" && row[5] != "feature",
                "{row:?}"
            );
            withheld += usize::from(r[15] & 4 != 0);
        }
        assert!(withheld >= 8, "the 8 spikes at least: {withheld}");
        let cells = las::read(std::fs::File::open(dir.join("cells.las")).unwrap()).unwrap();
        assert_eq!(cells.header.point_count as usize, csv_cells);
        // Every output in place and no temporary file left.
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".part"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_ping_of_more_than_max_beams_is_skipped_and_counted() {
        let dir = std::env::temp_dir().join(format!("swathclean-wide-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // 40 pings of 64 beams, the 21st of MAX_BEAMS + 1, fixes before and after.
        let mut file = position(0);
        for k in 0..41u16 {
            let n = if k == 20 { MAX_BEAMS + 1 } else { 64 };
            file.extend_from_slice(&xyz88(100 + 100 * u32::from(k), k, n));
        }
        file.extend_from_slice(&position(10_000));
        let input = dir.join("wide.all");
        std::fs::write(&input, &file).unwrap();
        let args = CleanArgs {
            input,
            ..crate::clean::tests::args_in(&dir)
        };
        crate::clean::run(&args).unwrap();
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["format"], "all");
        assert_eq!(summary["read"]["errors"], 1, "{summary}");
        assert_eq!(summary["read"]["pings_over_max_beams"], 1, "{summary}");
        assert_eq!(summary["pings"], 40, "{summary}");
        assert_eq!(summary["soundings"], 40 * 64, "{summary}");
        // The soundings output has the 40 pings' beams only: its header and 2560 rows.
        let rows = std::fs::read_to_string(dir.join("soundings.csv")).unwrap();
        assert_eq!(rows.lines().count(), 1 + 40 * 64);
        let depths: Vec<f64> = rows
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(4).unwrap().parse().unwrap())
            .collect();
        assert!(depths.iter().all(|d| (d - 30.0).abs() < 1e-3), "{depths:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
