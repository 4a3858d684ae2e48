//! The counts a tool prints at its end: one line for a person, and optionally a file of
//! `name = value` lines (TOML) for a test to read.

use anyhow::Context as _;
use std::path::Path;

/// `name value, name value, ...`.
pub fn line(counts: &[(&str, u64)]) -> String {
    counts
        .iter()
        .map(|(name, value)| format!("{name} {value}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Writes `name = value` lines to `path`, replacing it.
pub fn write(path: &Path, counts: &[(&str, u64)]) -> anyhow::Result<()> {
    let text: String = counts
        .iter()
        .map(|(name, value)| format!("{name} = {value}\n"))
        .collect();
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_read_as_a_line_and_as_toml() {
        let counts = [("pings", 25), ("dropped", 3)];
        assert_eq!(line(&counts), "pings 25, dropped 3");
        let path =
            std::env::temp_dir().join(format!("kongsberg-summary-{}.toml", std::process::id()));
        write(&path, &counts).expect("written");
        let text = std::fs::read_to_string(&path).expect("read back");
        let _ = std::fs::remove_file(&path);
        assert_eq!(text, "pings = 25\ndropped = 3\n");
    }
}
