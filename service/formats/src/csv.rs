//! The CSV sounding format of the batch interface (DESIGN.md section 7): reading with errors that
//! name the line and the column, and writing the cell and sounding tables.
//!
//! Input: a header with `ping,beam,x,y,z` (z elevation, positive up) or `ping,beam,x,y,depth`
//! (positive down), optional `across` and `intensity`, in any order; one sounding per row.
//! Outputs keep the input's vertical column name and sign.

use crate::{Soundings, Vertical};
use std::io::{BufRead, Write};
use swathclean_core::block::FeatureReport;

/// Why a CSV input could not be read. Each variant is one clear sentence for the user.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CsvReadError {
    /// The input has no header line.
    #[error("the file is empty: expected a header line such as `ping,beam,x,y,z`")]
    Empty,
    /// A required column is absent from the header.
    #[error("the header has no `{0}` column (need ping, beam, x, y and z or depth)")]
    MissingColumn(&'static str),
    /// Both `z` and `depth` columns are present.
    #[error("the header has both `z` and `depth`: keep one vertical column")]
    BothVertical,
    /// The same column name appears twice.
    #[error("the header names the column `{0}` twice")]
    DuplicateColumn(String),
    /// A row has fewer or more fields than the header.
    #[error("line {line}: {got} fields, the header has {expected}{}", field_count_hint(.got, .expected))]
    ShortRow {
        /// 1-based line number.
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields in the row.
        got: usize,
    },
    /// The header is separated by something other than commas.
    #[error(
        "the header is separated by {0}: this reader reads comma-separated values (`ping,beam,x,y,z`) with decimal points"
    )]
    Separator(&'static str),
    /// The header's names are in quotes.
    #[error(
        "the header's names are in quotes (`{0}`): write them without quotes, as `ping,beam,x,y,z`"
    )]
    QuotedHeader(String),
    /// A field is not a number.
    #[error("line {line}: column `{column}` holds `{text}`, which is not a number")]
    NotANumber {
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: String,
        /// The offending field, truncated.
        text: String,
    },
    /// A ping or beam identifier is not a non-negative integer in range.
    #[error(
        "line {line}: column `{column}` holds `{text}`, which is not a whole number from 0 to {max}"
    )]
    BadId {
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: &'static str,
        /// The offending field, truncated.
        text: String,
        /// The largest identifier allowed.
        max: u64,
    },
    /// The header is there but no sounding follows.
    #[error("the file has a header but no soundings")]
    NoRows,
    /// The soundings read so far and the next ones do not fit in memory.
    #[error("line {line}: the soundings read so far do not fit in memory")]
    Memory {
        /// 1-based line number.
        line: usize,
        /// What could not be allocated.
        #[source]
        source: crate::SoundingsAllocError,
    },
    /// A line is not UTF-8 text: a binary file (most likely a sonar format not read here), or
    /// text in another encoding.
    #[error(
        "line {line} is not UTF-8 text: a binary file, or text in another encoding (convert it to UTF-8); the binary formats read are Kongsberg .all and .kmall and GSF, recognised by their content, and LAS, by its name or `--format las`; others (XTF, .s7k, ...) are not: convert them to CSV with columns ping,beam,x,y,z (or depth)"
    )]
    NotText {
        /// 1-based line number.
        line: usize,
    },
    /// Reading failed.
    #[error("reading failed at line {line}")]
    Io {
        /// 1-based line number.
        line: usize,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// What a row with more fields than the header most likely is.
fn field_count_hint(got: &usize, expected: &usize) -> &'static str {
    if got > expected {
        ": are its numbers written with decimal commas (`30,5`)? write them with decimal points (`30.5`)"
    } else {
        ""
    }
}

/// The error of a line that could not be read: `NotText` where it is not UTF-8.
fn io_error(line: usize, source: std::io::Error) -> CsvReadError {
    if source.kind() == std::io::ErrorKind::InvalidData {
        CsvReadError::NotText { line }
    } else {
        CsvReadError::Io { line, source }
    }
}

/// Reads soundings from CSV text.
pub fn read(input: impl BufRead) -> Result<Soundings, CsvReadError> {
    let mut lines = input.lines().enumerate();
    let header = loop {
        match lines.next() {
            None => return Err(CsvReadError::Empty),
            Some((n, line)) => {
                let line = line.map_err(|source| io_error(n + 1, source))?;
                let line = line.trim_start_matches('\u{feff}');
                if !line.trim().is_empty() {
                    break line.to_string();
                }
            }
        }
    };
    if !header.contains(',') {
        for (sep, name) in [(';', "semicolons"), ('\t', "tabs"), ('|', "vertical bars")] {
            if header.contains(sep) {
                return Err(CsvReadError::Separator(name));
            }
        }
    }
    if header.contains('"') || header.contains('\'') {
        return Err(CsvReadError::QuotedHeader(truncate(&header)));
    }
    let names: Vec<String> = header
        .split(',')
        .map(|s| s.trim().to_ascii_lowercase())
        .collect();
    for (k, n) in names.iter().enumerate() {
        if names[..k].contains(n) {
            return Err(CsvReadError::DuplicateColumn(n.clone()));
        }
    }
    let col = |name: &str| names.iter().position(|n| n == name);
    let need = |name: &'static str| col(name).ok_or(CsvReadError::MissingColumn(name));
    let (c_ping, c_beam, c_x, c_y) = (need("ping")?, need("beam")?, need("x")?, need("y")?);
    let (c_vert, vertical) = match (col("z"), col("depth")) {
        (Some(_), Some(_)) => return Err(CsvReadError::BothVertical),
        (Some(c), None) => (c, Vertical::Elevation),
        (None, Some(c)) => (c, Vertical::Depth),
        (None, None) => return Err(CsvReadError::MissingColumn("z")),
    };
    let (c_across, c_intensity) = (col("across"), col("intensity"));

    let mut out = Soundings {
        vertical,
        ..Soundings::default()
    };
    for (n, line) in lines {
        let line_no = n + 1;
        let line = line.map_err(|source| io_error(line_no, source))?;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(CsvReadError::ShortRow {
                line: line_no,
                expected: names.len(),
                got: fields.len(),
            });
        }
        let num = |c: usize| -> Result<f64, CsvReadError> {
            parse_number(fields[c]).ok_or_else(|| CsvReadError::NotANumber {
                line: line_no,
                column: names[c].clone(),
                text: truncate(fields[c]),
            })
        };
        let id = |c: usize, column: &'static str, max: u64| -> Result<u64, CsvReadError> {
            parse_id(fields[c], max).ok_or_else(|| CsvReadError::BadId {
                line: line_no,
                column,
                text: truncate(fields[c]),
                max,
            })
        };
        out.try_grow().map_err(|source| CsvReadError::Memory {
            line: line_no,
            source,
        })?;
        out.ping.push(id(c_ping, "ping", u64::MAX)?);
        out.beam
            .push(id(c_beam, "beam", u64::from(u32::MAX))? as u32);
        let v = num(c_vert)?;
        out.xyz.push([
            num(c_x)?,
            num(c_y)?,
            if vertical == Vertical::Depth { -v } else { v },
        ]);
        out.across.push(c_across.map(num).transpose()?);
        out.intensity
            .push(c_intensity.map(num).transpose()?.unwrap_or(0.0));
    }
    if out.ping.is_empty() {
        return Err(CsvReadError::NoRows);
    }
    Ok(out)
}

/// Parses a number; `nan`, `inf` and the like are numbers (the sounding is judged invalid later).
fn parse_number(s: &str) -> Option<f64> {
    s.parse::<f64>().ok()
}

/// Parses a non-negative whole number up to `max`, also written as a float (`1e9`, `12.0`).
fn parse_id(s: &str, max: u64) -> Option<u64> {
    if let Ok(v) = s.parse::<u64>() {
        return (v <= max).then_some(v);
    }
    let f = s.parse::<f64>().ok()?;
    (f.is_finite() && f >= 0.0 && f.fract() == 0.0 && f <= max as f64 && f < 1.8e19)
        .then_some(f as u64)
}

fn truncate(s: &str) -> String {
    s.chars().take(40).collect()
}

/// The name of the vertical column for a convention.
fn vertical_name(v: Vertical) -> &'static str {
    match v {
        Vertical::Elevation => "z",
        Vertical::Depth => "depth",
    }
}

/// The value written in the vertical column for an elevation.
fn vertical_value(v: Vertical, z: f64) -> f64 {
    match v {
        Vertical::Elevation => z,
        Vertical::Depth => -z,
    }
}

/// One output cell row.
pub struct CellRow {
    /// Ping identifier from the input.
    pub ping: u64,
    /// Bin label.
    pub bin: i64,
    /// Cleaned world position, elevation positive up.
    pub xyz: [f64; 3],
    /// Predictive sigma of z, metres.
    pub sigma_z: f64,
    /// Cell class name.
    pub class: &'static str,
    /// Whether the cell's 95 % uncertainty (1.96 sigma_z) is within the survey order's TVU at
    /// its depth; written as `meets_order`, 1 or 0.
    pub meets_order: bool,
}

/// Writes the cells table.
pub fn write_cells(
    mut w: impl Write,
    vertical: Vertical,
    rows: impl Iterator<Item = CellRow>,
) -> std::io::Result<()> {
    write_cell_header(&mut w, vertical)?;
    for r in rows {
        write_cell_row(&mut w, vertical, &r)?;
    }
    Ok(())
}

/// Writes the header line of the cells table, for a table written row by row.
pub fn write_cell_header(mut w: impl Write, vertical: Vertical) -> std::io::Result<()> {
    writeln!(
        w,
        "ping,bin,x,y,{},sigma_z,class,meets_order",
        vertical_name(vertical)
    )
}

/// Writes one row of the cells table.
pub fn write_cell_row(mut w: impl Write, vertical: Vertical, r: &CellRow) -> std::io::Result<()> {
    writeln!(
        w,
        "{},{},{:.4},{:.4},{:.4},{:.4},{},{}",
        r.ping,
        r.bin,
        r.xyz[0],
        r.xyz[1],
        vertical_value(vertical, r.xyz[2]),
        r.sigma_z,
        r.class,
        u8::from(r.meets_order)
    )
}

/// One output sounding row.
pub struct SoundingRow {
    /// Ping identifier from the input.
    pub ping: u64,
    /// Beam identifier from the input.
    pub beam: u32,
    /// The input position, elevation positive up.
    pub xyz: [f64; 3],
    /// Verdict name.
    pub flag: &'static str,
    /// Signed vertical residual, metres (positive: above the surface).
    pub residual_m: f64,
    /// The residual in predictive sigmas.
    pub residual_sigma: f64,
    /// The residual in units of the survey order's TVU at the sounding's depth.
    pub residual_tvu: f64,
    /// The sonar's own flag bits of the sounding (`sonar::RawBeam::raw_flags`), for a raw
    /// sonar input: written as a last column `sonar_flags` when the table has it.
    pub sonar_flags: Option<u16>,
}

/// Writes the soundings table.
pub fn write_soundings(
    mut w: impl Write,
    vertical: Vertical,
    rows: impl Iterator<Item = SoundingRow>,
) -> std::io::Result<()> {
    write_sounding_header(&mut w, vertical, false)?;
    for r in rows {
        write_sounding_row(&mut w, vertical, &r)?;
    }
    Ok(())
}

/// Writes the header line of the soundings table (with a `sonar_flags` column if asked), for a
/// table written row by row.
pub fn write_sounding_header(
    mut w: impl Write,
    vertical: Vertical,
    sonar_flags: bool,
) -> std::io::Result<()> {
    writeln!(
        w,
        "ping,beam,x,y,{},flag,residual_m,residual_sigma,residual_tvu{}",
        vertical_name(vertical),
        if sonar_flags { ",sonar_flags" } else { "" }
    )
}

/// Writes one row of the soundings table.
pub fn write_sounding_row(
    mut w: impl Write,
    vertical: Vertical,
    r: &SoundingRow,
) -> std::io::Result<()> {
    write!(
        w,
        "{},{},{},{},{},{},{:.4},{:.3},{:.3}",
        r.ping,
        r.beam,
        r.xyz[0],
        r.xyz[1],
        vertical_value(vertical, r.xyz[2]),
        r.flag,
        r.residual_m,
        r.residual_sigma,
        r.residual_tvu
    )?;
    match r.sonar_flags {
        Some(f) => writeln!(w, ",{f}"),
        None => writeln!(w),
    }
}

/// Writes the feature candidates: one row each, `ping,x,y,top_z|top_depth,height_m,width_m,
/// soundings` (the ping identifier of its top, the position and elevation or depth of its top,
/// its height above the seafloor around it and its width, metres, and its soundings flagged
/// `feature`).
pub fn write_features(
    mut w: impl Write,
    vertical: Vertical,
    rows: impl Iterator<Item = (u64, FeatureReport)>,
) -> std::io::Result<()> {
    writeln!(
        w,
        "ping,x,y,top_{},height_m,width_m,soundings",
        vertical_name(vertical)
    )?;
    for (ping, f) in rows {
        writeln!(
            w,
            "{ping},{:.4},{:.4},{:.4},{:.3},{:.3},{}",
            f.x,
            f.y,
            vertical_value(vertical, f.top_z),
            f.height_m,
            f.width_m,
            f.cells
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn check_err(text: &str, expected: &str) {
        let err = read(text.as_bytes()).err().map(|e| e.to_string());
        assert_eq!(err.as_deref(), Some(expected));
    }

    #[test]
    fn reads_depth_and_extra_columns_in_any_order() {
        let s = read("beam,ping,depth,x,y,intensity\n3,7,20.5,1,2,9\n".as_bytes()).unwrap();
        assert_eq!(s.vertical, Vertical::Depth);
        assert_eq!((s.ping[0], s.beam[0]), (7, 3));
        assert_eq!(s.xyz[0], [1.0, 2.0, -20.5]);
        assert_eq!(s.intensity[0], 9.0);
        assert_eq!(s.across[0], None);
    }

    #[test]
    fn a_binary_file_is_named_as_no_csv_at_its_first_line_that_is_not_text() {
        // An XTF file starts with the byte 0x7B; what follows is binary.
        let xtf: &[u8] = &[0x7b, 0x01, 0xff, 0xfe, 0x00, 0x9c, b'\n'];
        let err = read(xtf).unwrap_err();
        assert!(matches!(err, CsvReadError::NotText { line: 1 }), "{err:?}");
        assert!(err.to_string().contains("XTF"), "{err}");
        // A CSV whose third line is binary: named there.
        let mut text = b"ping,beam,x,y,z\n0,0,1,2,3\n".to_vec();
        text.extend_from_slice(&[0xff, 0xfe, b'\n']);
        assert!(matches!(
            read(&text[..]),
            Err(CsvReadError::NotText { line: 3 })
        ));
    }

    #[test]
    fn bad_input_gets_one_clear_sentence() {
        check_err(
            "",
            "the file is empty: expected a header line such as `ping,beam,x,y,z`",
        );
        check_err(
            "ping,beam,x,z\n",
            "the header has no `y` column (need ping, beam, x, y and z or depth)",
        );
        check_err(
            "ping,beam,x,y,z\n",
            "the file has a header but no soundings",
        );
        check_err(
            "ping,beam,x,y,z\n0,0,1,2\n",
            "line 2: 4 fields, the header has 5",
        );
        check_err(
            "ping,beam,x,y,z\n0,0,1,2,3\n0,1,1,abc,3\n",
            "line 3: column `y` holds `abc`, which is not a number",
        );
        check_err(
            "ping,beam,x,y,z\n-1,0,1,2,3\n",
            "line 2: column `ping` holds `-1`, which is not a whole number from 0 to 18446744073709551615",
        );
        check_err(
            "ping,beam,x,y,z,depth\n",
            "the header has both `z` and `depth`: keep one vertical column",
        );
    }

    #[test]
    fn rows_of_another_width_and_other_dialects_are_refused_and_named() {
        // Decimal commas: each number becomes two fields.
        check_err(
            "ping,beam,x,y,z\n0,0,-30,00,0,00,29,989\n",
            "line 2: 8 fields, the header has 5: are its numbers written with decimal commas (`30,5`)? write them with decimal points (`30.5`)",
        );
        check_err(
            "ping,beam,x,y,z\n0,0,1,2,3\n0,1,1,2,3,4\n",
            "line 3: 6 fields, the header has 5: are its numbers written with decimal commas (`30,5`)? write them with decimal points (`30.5`)",
        );
        check_err(
            "ping;beam;x;y;z\n0;0;-30,00;0,00;29,989\n",
            "the header is separated by semicolons: this reader reads comma-separated values (`ping,beam,x,y,z`) with decimal points",
        );
        check_err(
            "ping\tbeam\tx\ty\tz\n0\t0\t1\t2\t3\n",
            "the header is separated by tabs: this reader reads comma-separated values (`ping,beam,x,y,z`) with decimal points",
        );
        check_err(
            "\"ping\",\"beam\",\"x\",\"y\",\"z\"\n0,0,1,2,3\n",
            "the header's names are in quotes (`\"ping\",\"beam\",\"x\",\"y\",\"z\"`): write them without quotes, as `ping,beam,x,y,z`",
        );
    }

    #[test]
    fn non_finite_values_are_read_not_refused() {
        let s = read("ping,beam,x,y,z\n1e9,0,nan,2,inf\n".as_bytes()).unwrap();
        assert_eq!(s.ping[0], 1_000_000_000);
        assert!(s.xyz[0][0].is_nan());
    }

    #[test]
    fn writers_keep_the_vertical_convention() {
        let mut buf = Vec::new();
        write_cells(
            &mut buf,
            Vertical::Depth,
            std::iter::once(CellRow {
                ping: 1,
                bin: -2,
                xyz: [1.0, 2.0, -20.0],
                sigma_z: 0.05,
                class: "kept",
                meets_order: true,
            }),
        )
        .unwrap();
        assert_eq!(
            String::from_utf8(buf).unwrap(),
            "ping,bin,x,y,depth,sigma_z,class,meets_order\n1,-2,1.0000,2.0000,20.0000,0.0500,kept,1\n"
        );
    }
}
