//! Every raw sonar file of `shared/realdata` read and cleaned with `swathclean clean`'s library
//! function: one soundings row per beam of the file, the sonar's invalid detections counted as
//! the folder's README states, depths in its range, positions as its reference CSVs; and the
//! GSF output re-read by our reader and, where gsfpy is installed, by libgsf.

use service::clean::{CleanArgs, InputFormat, run};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use swathclean_core::grid::{Binning, PickRule};
use swathclean_core::swath::SwathParams;
use swathclean_formats::las;
use swathclean_formats::sonar::gsf::GsfReader;
use swathclean_formats::sonar::gsf_write::REJECT_FLAG_BITS;

/// Tolerance of a position or depth against the reference CSVs, metres (they hold millimetres).
const CSV_TOLERANCE_M: f64 = 0.002;

/// `shared/realdata/<name>`, found by walking up from this crate.
pub(crate) fn realdata(name: &str) -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.ancestors()
        .map(|a| a.join("shared/realdata").join(name))
        .find(|d| d.is_dir())
        .unwrap_or_else(|| panic!("no shared/realdata/{name} above {}", here.display()))
}

/// The one file of `dir` ending in `.ext`.
fn file_with_ext(dir: &Path, ext: &str) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == ext))
        .unwrap()
}

/// A scratch directory of its own for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("swathclean-real-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn args(input: &Path, dir: &Path, soundings: &str) -> CleanArgs {
    CleanArgs {
        input: input.to_path_buf(),
        format: InputFormat::Auto,
        cells: dir.join("cells.csv"),
        soundings: dir.join(soundings),
        summary: Some(dir.join("summary.json")),
        features: Some(dir.join("features.csv")),
        bins: Binning::Beam,
        pick: PickRule::Median,
        block_pings: SwathParams::default().block_pings,
        overlap_pings: SwathParams::default().overlap_pings,
        order: swathclean_core::iho::IhoOrder::default(),
    }
}

/// Rows of a CSV as maps from column name to text.
fn table(path: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let names: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    lines
        .map(|l| {
            names
                .iter()
                .cloned()
                .zip(l.split(',').map(str::to_owned))
                .collect()
        })
        .collect()
}

fn num(row: &BTreeMap<String, String>, name: &str) -> f64 {
    row[name].parse().unwrap()
}

struct Expect {
    dir: &'static str,
    ext: &'static str,
    soundings: usize,
    invalid: usize,
    depth_m: (f64, f64),
    /// Horizontal tolerance against the reference CSV, metres.
    xy_tolerance_m: f64,
}

/// Cleans one file and checks its outputs against the README and the reference CSV.
fn clean_and_check(e: &Expect) {
    let dir = realdata(e.dir);
    let out = scratch(e.dir);
    run(&args(&file_with_ext(&dir, e.ext), &out, "soundings.csv")).unwrap();
    let rows = table(&out.join("soundings.csv"));
    assert_eq!(rows.len(), e.soundings, "{}: one row per beam", e.dir);
    let invalid = rows.iter().filter(|r| r["flag"] == "invalid").count();
    assert_eq!(
        invalid, e.invalid,
        "{}: the sonar's invalid detections",
        e.dir
    );
    let depths = rows.iter().map(|r| num(r, "depth"));
    let (lo, hi) = depths.fold((f64::MAX, f64::MIN), |(lo, hi), d| (lo.min(d), hi.max(d)));
    assert!(
        (lo - e.depth_m.0).abs() < 0.06 && (hi - e.depth_m.1).abs() < 0.06,
        "{}: depth {lo}..{hi}",
        e.dir
    );
    // Positions and depths as the independent converter's, row for row.
    let reference = table(&file_with_ext(&dir, "csv"));
    assert_eq!(reference.len(), rows.len());
    for (r, c) in rows.iter().zip(&reference) {
        assert_eq!((&r["ping"], &r["beam"]), (&c["ping"], &c["beam"]));
        for (ours, theirs, tolerance) in [
            ("x", "x", e.xy_tolerance_m),
            ("y", "y", e.xy_tolerance_m),
            ("depth", "z", CSV_TOLERANCE_M),
        ] {
            let d = num(r, ours) - num(c, theirs);
            assert!(d.abs() < tolerance, "{}: {ours} off by {d} at {r:?}", e.dir);
        }
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["soundings"], e.soundings);
    assert_eq!(summary["sonar_invalid"], e.invalid);
    assert_eq!(summary["read"]["errors"], 0);
    assert_eq!(summary["read"]["skipped_damaged"], 0);
    check_las_outputs(e, &out, &rows);
    std::fs::remove_dir_all(&out).unwrap();
}

/// Cleans the file of `e` again with LAS outputs (streamed point by point, the header written
/// last): every sounding of the CSV output `rows` is a point, at its position and elevation to
/// half a millimetre, the header's count and bounds are the points', and every cell is a point.
fn check_las_outputs(e: &Expect, out: &Path, rows: &[BTreeMap<String, String>]) {
    let input = file_with_ext(&realdata(e.dir), e.ext);
    let las_args = CleanArgs {
        cells: out.join("cells.las"),
        ..args(&input, out, "soundings.las")
    };
    run(&las_args).unwrap();
    let read = |name: &str| las::read(std::fs::File::open(out.join(name)).unwrap()).unwrap();
    let points = read("soundings.las");
    assert_eq!(points.header.point_count as usize, e.soundings, "{}", e.dir);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for (r, xyz) in rows.iter().zip(&points.soundings.xyz) {
        let expect = [num(r, "x"), num(r, "y"), -num(r, "depth")];
        for k in 0..3 {
            // A coordinate the file could not give (no position) is written as the offset, 0.
            let want = if expect[k].is_finite() {
                expect[k]
            } else {
                0.0
            };
            assert!(
                (xyz[k] - want).abs() <= 0.0005 + 1e-9,
                "{}: LAS {xyz:?} against {r:?}",
                e.dir
            );
            lo[k] = lo[k].min(xyz[k]);
            hi[k] = hi[k].max(xyz[k]);
        }
    }
    let bytes = std::fs::read(out.join("soundings.las")).unwrap();
    let f64_at = |at: usize| f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
    for k in 0..3 {
        // LAS 1.4 header: max x at byte 179, min x at 187, then y and z.
        assert!(
            (f64_at(179 + 16 * k) - hi[k]).abs() < 1e-9,
            "{}: max {k}",
            e.dir
        );
        assert!(
            (f64_at(187 + 16 * k) - lo[k]).abs() < 1e-9,
            "{}: min {k}",
            e.dir
        );
    }
    let cells = table(&out.join("cells.csv")).len();
    assert_eq!(
        read("cells.las").header.point_count as usize,
        cells,
        "{}",
        e.dir
    );
}

#[test]
fn em710_all_is_read_and_cleaned() {
    clean_and_check(&Expect {
        dir: "em710-fremantle",
        ext: "all",
        soundings: 158 * 400,
        invalid: 264,
        depth_m: (10.91, 15.47),
        xy_tolerance_m: CSV_TOLERANCE_M,
    });
}

#[test]
fn em122_all_is_read_and_cleaned() {
    clean_and_check(&Expect {
        dir: "em122-ga4430",
        ext: "all",
        soundings: 11 * 432,
        invalid: 3,
        depth_m: (3479.9, 3661.1),
        xy_tolerance_m: CSV_TOLERANCE_M,
    });
}

#[test]
fn em2040c_all_is_read_and_cleaned() {
    clean_and_check(&Expect {
        dir: "em2040c-short",
        ext: "all",
        soundings: 35 * 400,
        invalid: 445,
        depth_m: (10.60, 11.70),
        xy_tolerance_m: CSV_TOLERANCE_M,
    });
}

#[test]
fn em2040_kmall_is_read_and_cleaned() {
    clean_and_check(&Expect {
        dir: "em2040-kmall",
        ext: "kmall",
        soundings: 25 * 512,
        invalid: 1327,
        depth_m: (2.58, 3.56),
        // The converter places .kmall beams by the sonar's delta latitude and longitude,
        // computed on the ellipsoid; we rotate its metric offsets: up to 0.6 % of the offset.
        xy_tolerance_m: 0.02,
    });
}

#[test]
fn em302_gsf_is_read_and_cleaned() {
    // Invalid: the README's flags 1 (276), 5 (5) and 15 (1), all with the ignore bit.
    clean_and_check(&Expect {
        dir: "em302-gsf",
        ext: "gsf",
        soundings: 4 * 432,
        invalid: 282,
        depth_m: (2.4, 1710.5),
        xy_tolerance_m: CSV_TOLERANCE_M,
    });
}

/// The beam flag bytes of every ping of a GSF file, by our reader.
fn gsf_flags(path: &Path) -> Vec<Vec<u16>> {
    GsfReader::new(std::fs::File::open(path).unwrap())
        .map(|p| p.unwrap().beams.iter().map(|b| b.raw_flags).collect())
        .collect()
}

/// The python interpreter with gsfpy: `GSFPY_PYTHON`, else `/tmp/gsfvenv/bin/python`.
fn gsfpy_python() -> Option<PathBuf> {
    std::env::var_os("GSFPY_PYTHON")
        .map(PathBuf::from)
        .or_else(|| Some(PathBuf::from("/tmp/gsfvenv/bin/python")))
        .filter(|p| p.exists())
}

/// libgsf's count of each beam-flag value over the file, through gsfpy.
fn gsfpy_flag_counts(python: &Path, gsf: &Path) -> BTreeMap<u16, usize> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_gsf_flags.py");
    let out = std::process::Command::new(python)
        .arg(script)
        .arg(gsf)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let line = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("all pings: flag:count "))
        .unwrap_or_else(|| panic!("{text}"));
    line.split_whitespace()
        .map(|fc| {
            let (f, c) = fc.split_once(':').unwrap();
            (f.parse().unwrap(), c.parse().unwrap())
        })
        .collect()
}

#[test]
fn gsf_output_carries_the_verdicts_in_its_beam_flags() {
    let dir = realdata("em302-gsf");
    let input = file_with_ext(&dir, "gsf");
    let out = scratch("gsf-out");
    run(&args(&input, &out, "soundings.csv")).unwrap();
    let rows = table(&out.join("soundings.csv"));
    run(&args(&input, &out, "cleaned.gsf")).unwrap();
    let before = gsf_flags(&input);
    let after = gsf_flags(&out.join("cleaned.gsf"));
    assert_eq!(before.len(), after.len());
    let flat = |f: &[Vec<u16>]| f.concat();
    let (before, after) = (flat(&before), flat(&after));
    assert_eq!(before.len(), rows.len());
    let withheld = ["noise_above", "noise_below", "outlier"];
    let mut flagged = 0;
    for ((b, a), r) in before.iter().zip(&after).zip(&rows) {
        assert_eq!(num(r, "sonar_flags") as u16, *b, "{r:?}");
        // Original bits are kept; an automatic reject of a beam the sonar had not marked
        // invalid gets 0x09, nothing else changes.
        assert_eq!(a & b, *b, "{r:?}");
        let sonar_valid = b & 0x01 == 0;
        let reject = sonar_valid && withheld.contains(&r["flag"].as_str());
        let expect = if reject {
            b | u16::from(REJECT_FLAG_BITS)
        } else {
            *b
        };
        assert_eq!(*a, expect, "{r:?}");
        flagged += usize::from(reject);
    }
    assert!(
        flagged > 0,
        "the cleaner rejects some of the EM302's soundings"
    );
    // The same counts through libgsf, if gsfpy is installed (.ci/run sets GSFPY_PYTHON).
    match gsfpy_python() {
        Some(python) => {
            let counts = gsfpy_flag_counts(&python, &out.join("cleaned.gsf"));
            let mut ours = BTreeMap::new();
            for f in &after {
                *ours.entry(*f).or_insert(0) += 1;
            }
            assert_eq!(counts, ours);
            assert_eq!(counts.get(&0x09), Some(&flagged));
        }
        // CI installs gsfpy, so there the independent check cannot be skipped.
        None if std::env::var_os("CI").is_some() => {
            panic!("CI runs without gsfpy: .ci/run must install it and set GSFPY_PYTHON")
        }
        None => eprintln!("skipping the libgsf check: no GSFPY_PYTHON nor /tmp/gsfvenv"),
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn damaged_datagrams_are_skipped_and_counted() {
    let dir = realdata("em2040c-short");
    let out = scratch("damaged");
    let mut bytes = std::fs::read(file_with_ext(&dir, "all")).unwrap();
    // The first XYZ88 datagram's checksum no longer matches: that ping is lost, counted,
    // and the rest is cleaned.
    let mut at = 0;
    let first_xyz = loop {
        if bytes[at + 5] == b'X' {
            break at;
        }
        at += 4 + u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    };
    bytes[first_xyz + 100] ^= 0x55;
    // Named `.dat`: the format is recognised from the content.
    let input = out.join("damaged.dat");
    std::fs::write(&input, &bytes).unwrap();
    run(&args(&input, &out, "soundings.csv")).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["read"]["errors"], 1);
    assert_eq!(summary["read"]["skipped_damaged"], 1);
    assert_eq!(summary["pings"], 34);
    assert_eq!(table(&out.join("soundings.csv")).len(), 34 * 400);
    // A file of no readable ping is an error naming it.
    std::fs::write(&input, &bytes[..first_xyz + 200]).unwrap();
    let err = format!(
        "{:#}",
        run(&args(&input, &out, "soundings.csv")).unwrap_err()
    );
    assert!(
        err.contains("damaged.dat") && err.contains("no ping"),
        "{err}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}
