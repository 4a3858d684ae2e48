//! PNG pictures of grids side by side (truth, input, ours, best baseline), for the evaluation.
//!
//! Colour is elevation on one shared scale (the truth's range; values outside it saturate, so
//! an outlier left in shows as a white or black speck), with a light hillshade so that relief is
//! readable. Empty cells are grey. Each picture carries its panels' titles, the colour scale
//! with its values and the legend of its class colours (`swathclean_tools::label`).

use swathclean_tools::label::{self, Canvas};

/// One panel: a grid of `n_pings` rows by `n_bins` columns, row-major by (ping, bin).
#[derive(Debug, Clone)]
pub enum Panel {
    /// Elevation per cell, metres, `None` when empty: coloured on the shared scale.
    Elevation(Vec<Option<f64>>),
    /// A colour per cell (red, green, blue in 0..1), such as a class.
    Colours(Vec<[f64; 3]>),
}

/// A colour map from dark blue (deep) through green to yellow (shallow), like bathymetry charts.
fn colour(t: f64) -> [f64; 3] {
    let stops = [
        [0.05, 0.05, 0.35],
        [0.10, 0.35, 0.70],
        [0.15, 0.65, 0.55],
        [0.60, 0.80, 0.30],
        [0.98, 0.90, 0.35],
    ];
    let t = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (t.floor() as usize).min(stops.len() - 2);
    let f = t - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    [
        a[0] + f * (b[0] - a[0]),
        a[1] + f * (b[1] - a[1]),
        a[2] + f * (b[2] - a[2]),
    ]
}

/// The colour of a cell without a sounding.
pub const EMPTY: [f64; 3] = [0.55, 0.55, 0.55];

/// What a picture says beside its panels.
#[derive(Debug, Clone, Copy, Default)]
pub struct Labels<'a> {
    /// One title per panel, left to right.
    pub titles: &'a [&'a str],
    /// The class colours of its `Panel::Colours` and their meaning.
    pub legend: &'a [([f64; 3], &'a str)],
}

/// A colour in 0..1 as bytes.
fn bytes(rgb: [f64; 3]) -> [u8; 3] {
    rgb.map(|c| (c * 255.0).round() as u8)
}

/// Renders the panels left to right, their titles above and the elevation scale, the legend
/// and the axes below (`label::framed`); returns the canvas and the row where the panels
/// start.
pub fn render(
    panels: &[Panel],
    n_pings: usize,
    n_bins: usize,
    range: (f64, f64),
    labels: &Labels<'_>,
) -> (Canvas, usize) {
    let (width, height, pixels) = panels_px(panels, n_pings, n_bins, range);
    let titles: Vec<(usize, &str)> = labels
        .titles
        .iter()
        .enumerate()
        .map(|(p, &t)| (p * (n_bins * cell_px(n_bins) + GAP_PX), t))
        .collect();
    let legend: Vec<([u8; 3], &str)> = labels
        .legend
        .iter()
        .map(|&(c, name)| (bytes(c), name))
        .chain(std::iter::once((bytes(EMPTY), "no sounding")))
        .collect();
    let ramp = |t: f64| bytes(colour(t));
    let frame = label::Frame {
        titles: &titles,
        scale: Some(label::Scale {
            name: "elevation m",
            lo: range.0,
            hi: range.1,
            colour: &ramp,
        }),
        legend: &legend,
        notes: &[
            "pings bottom to top, across track left to right",
            "white / black: more than a tenth of the range above / below it",
        ],
    };
    let body = Canvas {
        width,
        height,
        pixels,
    };
    label::framed(&body, &frame)
}

/// Pixels between two panels.
const GAP_PX: usize = 6;

/// Pixels a side of a cell: 2 for narrow grids, 1 from 300 bins.
fn cell_px(n_bins: usize) -> usize {
    if n_bins < 300 { 2 } else { 1 }
}

/// The panels' pixels, left to right, `GAP_PX` apart: (width, height, RGB bytes).
fn panels_px(
    panels: &[Panel],
    n_pings: usize,
    n_bins: usize,
    range: (f64, f64),
) -> (usize, usize, Vec<u8>) {
    let (scale, gap) = (cell_px(n_bins), GAP_PX);
    let width = panels.len() * n_bins * scale + gap * panels.len().saturating_sub(1);
    let height = n_pings * scale;
    let mut pixels = vec![255u8; width * height * 3];
    let span = (range.1 - range.0).max(1e-9);
    // One cell's square of pixels, its left edge at column `px`; pings run bottom to top, as a
    // track on a chart.
    let put = |pixels: &mut [u8], px: usize, m: usize, rgb: [f64; 3]| {
        for dy in 0..scale {
            let py = (n_pings - 1 - m) * scale + dy;
            for dx in 0..scale {
                let o = (py * width + px + dx) * 3;
                for c in 0..3 {
                    pixels[o + c] = (rgb[c] * 255.0).round() as u8;
                }
            }
        }
    };
    for (p, panel) in panels.iter().enumerate() {
        let x0 = p * (n_bins * scale + gap);
        for m in 0..n_pings {
            for i in 0..n_bins {
                let z = match panel {
                    Panel::Elevation(z) => z,
                    Panel::Colours(c) => {
                        put(&mut pixels, x0 + i * scale, m, c[m * n_bins + i]);
                        continue;
                    }
                };
                let rgb = match z[m * n_bins + i] {
                    None => EMPTY,
                    Some(h) if h > range.1 + 0.1 * span => [1.0, 1.0, 1.0],
                    Some(h) if h < range.0 - 0.1 * span => [0.0, 0.0, 0.0],
                    Some(h) => {
                        // Hillshade from the along-bin slope, lit from the left.
                        let left = i
                            .checked_sub(1)
                            .and_then(|j| z[m * n_bins + j])
                            .unwrap_or(h);
                        let shade = (0.85 + 4.0 * (h - left) / span).clamp(0.6, 1.1);
                        colour((h - range.0) / span).map(|c| (c * shade).clamp(0.0, 1.0))
                    }
                };
                put(&mut pixels, x0 + i * scale, m, rgb);
            }
        }
    }
    (width, height, pixels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_and_encodes() {
        let panel = Panel::Elevation(vec![Some(0.0), None, Some(1.0), Some(100.0)]);
        let red = [1.0, 0.0, 0.0];
        let classes = Panel::Colours(vec![red, EMPTY, red, red]);
        let labels = Labels {
            titles: &["surface", "classes"],
            legend: &[(red, "rejected")],
        };
        let (c, top) = render(&[panel, classes], 2, 2, (0.0, 1.0), &labels);
        // The panels, 2 x 2 cells of 2 pixels 6 apart, below a line of titles and above the
        // footer, on a canvas wide enough for the footer's text.
        assert!(top > 0 && c.height > top + 4 && c.width >= 2 * 2 * 2 + 6);
        // Ping 0, bin 1 (bottom row, second cell) of each panel: empty, then its class.
        let at = |x: usize, y: usize| c.at(x, top + y);
        assert_eq!(at(2, 3), [140, 140, 140]);
        assert_eq!(at(4 + 6 + 2, 3), [140, 140, 140]);
        // Ping 1, bin 1 (top right): 100 m saturates white; the class panel's red.
        assert_eq!(at(2, 0), [255, 255, 255]);
        assert_eq!(at(4 + 6 + 2, 0), [255, 0, 0]);
        // Titles above the panels; the legend's red swatch and the grey of no sounding below.
        let has = |y0: usize, y1: usize, rgb: [u8; 3]| {
            (y0..y1).any(|y| (0..c.width).any(|x| c.at(x, y) == rgb))
        };
        assert!(has(0, top, label::INK));
        assert!(has(top + 4, c.height, [255, 0, 0]));
        assert!(has(top + 4, c.height, [140, 140, 140]));
        let png = c.png().unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
