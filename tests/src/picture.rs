//! PNG pictures of grids side by side (truth, input, ours, best baseline), for the evaluation.
//!
//! Colour is elevation on one shared scale (the truth's range; values outside it saturate, so
//! an outlier left in shows as a white or black speck), with a light hillshade so that relief is
//! readable. Empty cells are grey.

use std::io::Write;

/// One panel: a grid of `n_pings` rows by `n_bins` columns of elevations, `None` when empty.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Elevation per cell, row-major by (ping, bin), metres.
    pub z: Vec<Option<f64>>,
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

/// Renders the panels left to right into RGB bytes; returns (width, height, pixels).
pub fn render(
    panels: &[Panel],
    n_pings: usize,
    n_bins: usize,
    range: (f64, f64),
) -> (u32, u32, Vec<u8>) {
    let scale = if n_bins < 300 { 2 } else { 1 };
    let gap = 6;
    let width = panels.len() * n_bins * scale + gap * panels.len().saturating_sub(1);
    let height = n_pings * scale;
    let mut pixels = vec![255u8; width * height * 3];
    let span = (range.1 - range.0).max(1e-9);
    for (p, panel) in panels.iter().enumerate() {
        let x0 = p * (n_bins * scale + gap);
        for m in 0..n_pings {
            for i in 0..n_bins {
                let rgb = match panel.z[m * n_bins + i] {
                    None => [0.55, 0.55, 0.55],
                    Some(z) if z > range.1 + 0.1 * span => [1.0, 1.0, 1.0],
                    Some(z) if z < range.0 - 0.1 * span => [0.0, 0.0, 0.0],
                    Some(z) => {
                        // Hillshade from the along-bin slope, lit from the left.
                        let left = i
                            .checked_sub(1)
                            .and_then(|j| panel.z[m * n_bins + j])
                            .unwrap_or(z);
                        let shade = (0.85 + 4.0 * (z - left) / span).clamp(0.6, 1.1);
                        colour((z - range.0) / span).map(|c| (c * shade).clamp(0.0, 1.0))
                    }
                };
                for dy in 0..scale {
                    for dx in 0..scale {
                        let px = x0 + i * scale + dx;
                        // Pings run bottom to top, as a track on a chart.
                        let py = (n_pings - 1 - m) * scale + dy;
                        let o = (py * width + px) * 3;
                        for c in 0..3 {
                            pixels[o + c] = (rgb[c] * 255.0).round() as u8;
                        }
                    }
                }
            }
        }
    }
    (width as u32, height as u32, pixels)
}

/// Encodes RGB pixels as a PNG.
pub fn encode(width: u32, height: u32, pixels: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(pixels)?;
        writer.finish()?;
    }
    out.flush().ok();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_and_encodes() {
        let panel = Panel {
            z: vec![Some(0.0), None, Some(1.0), Some(100.0)],
        };
        let (w, h, px) = render(&[panel.clone(), panel], 2, 2, (0.0, 1.0));
        assert_eq!((w, h), (2 * 2 * 2 + 6, 4));
        let png = encode(w, h, &px).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
