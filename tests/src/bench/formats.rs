//! Reading speed of the sonar formats (`swathclean_formats::sonar`), each beside reading the
//! same soundings from the CSV the shared data keeps next to each raw file, in the same run:
//! both from memory into the core's pings (a sonar file through `PingReader` and
//! `LocalFrame`, a CSV through `csv::read` and `to_pings`, as `swathclean clean` reads them).

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use swathclean_formats::sonar::{Format, LocalFrame, PingReader, sniff};
use swathclean_formats::{csv, to_pings};

/// The raw files timed, one per format: (folder of `shared/realdata`, extension).
pub const FILES: [(&str, &str); 3] = [
    ("em710-fremantle", "all"),
    ("em2040-kmall", "kmall"),
    ("em302-gsf", "gsf"),
];

/// One format's row.
#[derive(Debug, Clone)]
pub struct FormatRow {
    /// The format's extension.
    pub format: &'static str,
    /// The raw file timed.
    pub file: PathBuf,
    /// Soundings in the file (and in its CSV).
    pub soundings: usize,
    /// Soundings per second read from the raw file.
    pub raw_per_s: f64,
    /// Soundings per second read from its CSV.
    pub csv_per_s: f64,
    /// Bytes of the raw file and of its CSV.
    pub bytes: (usize, usize),
}

/// `shared/realdata`, found by walking up from this crate.
pub fn realdata() -> Option<PathBuf> {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|a| a.join("shared/realdata"))
        .find(|d| d.is_dir())
}

fn file_with_ext(dir: &Path, ext: &str) -> Result<PathBuf> {
    std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|e| e == ext))
        .with_context(|| format!("no .{ext} file in {}", dir.display()))
}

/// Runs `read` (which returns the soundings it read) until `min_s` seconds have passed, at
/// least twice; soundings per second over all runs.
fn rate(min_s: f64, mut read: impl FnMut() -> Result<usize>) -> Result<f64> {
    let start = Instant::now();
    let mut soundings = 0usize;
    let mut runs = 0;
    while runs < 2 || start.elapsed().as_secs_f64() < min_s {
        soundings += read()?;
        runs += 1;
    }
    Ok(soundings as f64 / start.elapsed().as_secs_f64())
}

/// Times every format of [`FILES`] and its CSV, each for about `min_s` seconds.
pub fn measure(min_s: f64) -> Result<Vec<FormatRow>> {
    let root = realdata().context("no shared/realdata above the tests crate")?;
    let mut rows = Vec::new();
    for (dir, ext) in FILES {
        let dir = root.join(dir);
        let file = file_with_ext(&dir, ext)?;
        let raw = std::fs::read(&file)?;
        let text = std::fs::read(file_with_ext(&dir, "csv")?)?;
        let format: Format = sniff(&raw).with_context(|| format!("{}", file.display()))?;
        let read_raw = || -> Result<usize> {
            let mut frame = LocalFrame::default();
            let mut n = 0;
            for (seq, item) in PingReader::new(format, &raw[..]).enumerate() {
                n += frame.ping(&item?, seq as u64).beams.len();
            }
            Ok(n)
        };
        let read_csv = || -> Result<usize> {
            let s = csv::read(&text[..])?;
            Ok(to_pings(&s)?.row_of.len())
        };
        let soundings = read_raw()?;
        anyhow::ensure!(
            soundings == read_csv()?,
            "{}: its CSV holds other soundings",
            file.display()
        );
        rows.push(FormatRow {
            format: ext,
            file,
            soundings,
            raw_per_s: rate(min_s, read_raw)?,
            csv_per_s: rate(min_s, read_csv)?,
            bytes: (raw.len(), text.len()),
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_format_is_timed_beside_its_csv() {
        let rows = measure(0.3).unwrap();
        let found: Vec<&str> = rows.iter().map(|r| r.format).collect();
        assert_eq!(found, ["all", "kmall", "gsf"]);
        for r in &rows {
            assert!(
                r.soundings > 0 && r.raw_per_s > 0.0 && r.csv_per_s > 0.0,
                "{r:?}"
            );
            eprintln!(
                ".{}: {} soundings, {:.2} M/s raw, {:.2} M/s CSV",
                r.format,
                r.soundings,
                r.raw_per_s / 1e6,
                r.csv_per_s / 1e6
            );
        }
    }
}
