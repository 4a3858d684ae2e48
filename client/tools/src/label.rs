//! Labels for the tools' and the evaluation's PNG pictures: an RGB canvas with text in an
//! 8 x 8 bitmap font, filled rectangles, a colour bar and a legend of colour swatches, encoded
//! as PNG (`Canvas::png`).
//!
//! Every picture a person reads carries its panels' titles, its colour scale with the values
//! at its ends and the meaning of each class colour, so that it reads without the page beside
//! it. Text is ASCII (other characters draw as `?`) and is clipped at a given right edge, so
//! that a title never runs into the next panel.

use font8x8::legacy::BASIC_LEGACY;

/// Height of a line of text, pixels (the glyphs' 8 and one of spacing).
pub const LINE_PX: usize = 9;
/// Width of a character, pixels.
pub const CHAR_PX: usize = 8;
/// Black text.
pub const INK: [u8; 3] = [20, 20, 20];

/// An RGB picture, row-major from the top left, 3 bytes a pixel, white where nothing is drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// RGB bytes, `width * height * 3`.
    pub pixels: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![255; width * height * 3],
        }
    }

    /// Sets one pixel; outside the canvas, nothing.
    pub fn put(&mut self, x: usize, y: usize, rgb: [u8; 3]) {
        if x < self.width && y < self.height {
            let o = (y * self.width + x) * 3;
            self.pixels[o..o + 3].copy_from_slice(&rgb);
        }
    }

    /// The pixel at (`x`, `y`).
    pub fn at(&self, x: usize, y: usize) -> [u8; 3] {
        let o = (y * self.width + x) * 3;
        [self.pixels[o], self.pixels[o + 1], self.pixels[o + 2]]
    }

    /// Fills the rectangle of `w` x `h` pixels whose top left is (`x`, `y`).
    pub fn fill(&mut self, x: usize, y: usize, w: usize, h: usize, rgb: [u8; 3]) {
        for yy in y..(y + h).min(self.height) {
            for xx in x..(x + w).min(self.width) {
                self.put(xx, yy, rgb);
            }
        }
    }

    /// The canvas as an 8-bit RGB PNG.
    pub fn png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        let size = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
        let mut encoder = png::Encoder::new(&mut out, size(self.width), size(self.height));
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&self.pixels)?;
        writer.finish()?;
        Ok(out)
    }

    /// Copies `other` in with its top left at (`x`, `y`), clipped to this canvas.
    pub fn paste(&mut self, other: &Canvas, x: usize, y: usize) {
        for yy in 0..other.height {
            for xx in 0..other.width {
                self.put(x + xx, y + yy, other.at(xx, yy));
            }
        }
    }

    /// Draws `text` with its top left at (`x`, `y`), the characters that would end beyond
    /// `right` (pixels) left out; returns the column after the last character drawn.
    pub fn text(&mut self, x: usize, y: usize, text: &str, right: usize, rgb: [u8; 3]) -> usize {
        let mut cx = x;
        for ch in text.chars() {
            if cx + CHAR_PX > right.min(self.width) {
                break;
            }
            let glyph = BASIC_LEGACY[if ch.is_ascii() {
                ch as usize
            } else {
                '?' as usize
            }];
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    // The font's lowest bit is its leftmost pixel.
                    if bits >> col & 1 == 1 {
                        self.put(cx + col, y + row, rgb);
                    }
                }
            }
            cx += CHAR_PX;
        }
        cx
    }

    /// Draws a horizontal colour bar of `w` x `h` pixels at (`x`, `y`), `colour(t)` from
    /// `t = 0` at its left to 1 at its right, with a thin black frame.
    pub fn colour_bar(
        &mut self,
        (x, y): (usize, usize),
        (w, h): (usize, usize),
        colour: &dyn Fn(f64) -> [u8; 3],
    ) {
        // Inside the frame, the first column is t = 0 and the last t = 1.
        let inner = w.saturating_sub(2);
        for xx in 0..inner {
            let t = if inner > 1 {
                xx as f64 / (inner - 1) as f64
            } else {
                0.0
            };
            self.fill(x + 1 + xx, y, 1, h, colour(t));
        }
        self.fill(x, y, w, 1, INK);
        self.fill(x, y + h.saturating_sub(1), w, 1, INK);
        self.fill(x, y, 1, h, INK);
        self.fill(x + w.saturating_sub(1), y, 1, h, INK);
    }

    /// Draws a legend from (`x`, `y`): a swatch and its name per entry, left to right, on as
    /// many lines as the width from `x` to `right` needs; returns the row below its last line.
    pub fn legend(
        &mut self,
        x: usize,
        y: usize,
        entries: &[([u8; 3], &str)],
        right: usize,
    ) -> usize {
        let (mut cx, mut cy) = (x, y);
        for (rgb, name) in entries {
            let w = LINE_PX + 2 + text_px(name);
            if cx > x && cx + w > right {
                (cx, cy) = (x, cy + LINE_PX + 2);
            }
            self.fill(cx, cy, LINE_PX - 1, LINE_PX - 1, INK);
            self.fill(cx + 1, cy + 1, LINE_PX - 3, LINE_PX - 3, *rgb);
            let end = self.text(cx + LINE_PX + 2, cy, name, right, INK);
            cx = end + 2 * CHAR_PX;
        }
        cy + LINE_PX + 2
    }
}

/// A colour scale for the footer: `colour(t)` for `t` from 0 (value `lo`) to 1 (`hi`).
#[derive(Clone, Copy)]
pub struct Scale<'a> {
    /// What the colour shows, with its unit ("elevation m").
    pub name: &'a str,
    /// The value at `t = 0`.
    pub lo: f64,
    /// The value at `t = 1`.
    pub hi: f64,
    /// The colour at `t`.
    pub colour: &'a dyn Fn(f64) -> [u8; 3],
}

/// What `framed` writes around a picture's panels.
#[derive(Clone, Copy)]
pub struct Frame<'a> {
    /// Each panel's left edge in the body, pixels, and its title; a title is clipped at the
    /// next panel's edge.
    pub titles: &'a [(usize, &'a str)],
    /// The colour scale of the elevation panels, if any.
    pub scale: Option<Scale<'a>>,
    /// The class colours and their meaning.
    pub legend: &'a [([u8; 3], &'a str)],
    /// Lines of text under the legend (the axes, what grey or white means).
    pub notes: &'a [&'a str],
}

/// Width of a framed picture's colour bar, pixels.
const BAR_PX: usize = 160;
/// The least width of a framed picture, pixels: room for its colour scale's line (a longer
/// note or last title widens it to fit).
const MIN_WIDTH_PX: usize = 480;
/// Margin around the header and the footer, pixels.
const PAD_PX: usize = 3;
/// Height of a framed picture's line of titles, pixels: where its body starts.
pub const HEADER_PX: usize = LINE_PX + 2 * PAD_PX;

/// `body` (the panels) with their titles above and the colour scale, legend and notes below,
/// on a canvas at least `MIN_WIDTH_PX` wide and wide enough for every note and the last
/// title; returns it and the row at which `body` starts.
pub fn framed(body: &Canvas, frame: &Frame<'_>) -> (Canvas, usize) {
    let notes_px = frame.notes.iter().map(|n| text_px(n) + 2 * PAD_PX);
    let last_title_px = frame
        .titles
        .last()
        .map(|&(x, t)| x + text_px(t) + 2 * PAD_PX);
    let width = notes_px
        .chain(last_title_px)
        .fold(body.width.max(MIN_WIDTH_PX), usize::max);
    let top = HEADER_PX;
    // The footer drawn on a scratch canvas as tall as it can need (a line for the scale, one
    // per legend entry at most, one per note), then cut to what it used.
    let lines = 1 + frame.legend.len() + frame.notes.len();
    let mut foot = Canvas::new(width, lines * (LINE_PX + PAD_PX) + 2 * PAD_PX);
    let mut y = PAD_PX;
    if let Some(scale) = &frame.scale {
        let span = scale.hi - scale.lo;
        let mut x = foot.text(PAD_PX, y, scale.name, width, INK) + CHAR_PX;
        x = foot.text(x, y, &value(scale.lo, span), width, INK) + CHAR_PX / 2;
        let bar = BAR_PX.min(width.saturating_sub(x + 12 * CHAR_PX)).max(2);
        foot.colour_bar((x, y), (bar, LINE_PX - 1), scale.colour);
        foot.text(x + bar + CHAR_PX / 2, y, &value(scale.hi, span), width, INK);
        y += LINE_PX + PAD_PX;
    }
    if !frame.legend.is_empty() {
        y = foot.legend(PAD_PX, y, frame.legend, width) + PAD_PX - 2;
    }
    for note in frame.notes {
        foot.text(PAD_PX, y, note, width, INK);
        y += LINE_PX + 1;
    }
    let foot_h = y + PAD_PX;
    let mut out = Canvas::new(width, top + body.height + foot_h);
    for (k, &(x, title)) in frame.titles.iter().enumerate() {
        let right = frame.titles.get(k + 1).map_or(width, |&(next, _)| next);
        out.text(x + PAD_PX, PAD_PX, title, right.saturating_sub(PAD_PX), INK);
    }
    out.paste(body, 0, top);
    // The scratch footer's rows below `foot_h` fall off the canvas.
    out.paste(&foot, 0, top + body.height);
    (out, top)
}

/// Width of `text` in pixels.
pub fn text_px(text: &str) -> usize {
    text.chars().count() * CHAR_PX
}

/// A value for a label: two decimals below 10 m of span, one below 1000, none above.
pub fn value(v: f64, span: f64) -> String {
    match span.abs() {
        s if s < 10.0 => format!("{v:.2}"),
        s if s < 1000.0 => format!("{v:.1}"),
        _ => format!("{v:.0}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 256,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x1abe1),
            ..ProptestConfig::default()
        })]

        /// Any text anywhere, clipped at any edge: no ink right of the edge or outside the
        /// line, and the column returned is where the last character drawn ends.
        #[test]
        fn text_never_draws_beyond_its_edge(
            text in "\\PC{0,40}",
            x in 0usize..120,
            y in 0usize..40,
            right in 0usize..140,
        ) {
            let mut c = Canvas::new(100, 30);
            let end = c.text(x, y, &text, right, INK);
            let limit = right.min(c.width);
            prop_assert!(end >= x && (end == x || end <= limit));
            prop_assert_eq!((end - x) % CHAR_PX, 0);
            for yy in 0..c.height {
                for xx in 0..c.width {
                    if c.at(xx, yy) == INK {
                        prop_assert!(xx >= x && xx < end && yy >= y && yy < y + 8);
                    }
                }
            }
        }
    }

    /// The columns of `canvas` in rows `y..y + h` that hold a pixel of `rgb`.
    fn columns_with(canvas: &Canvas, y: usize, h: usize, rgb: [u8; 3]) -> Vec<usize> {
        (0..canvas.width)
            .filter(|&x| (y..y + h).any(|yy| canvas.at(x, yy) == rgb))
            .collect()
    }

    #[test]
    fn text_draws_its_glyphs_and_stops_at_the_right_edge() {
        let mut c = Canvas::new(40, 10);
        // 'I' in the font: rows of the bar 0x1E (bits 1-4), so its ink lies in columns 1-4.
        let end = c.text(0, 0, "I", 40, INK);
        assert_eq!(end, CHAR_PX);
        assert_eq!(columns_with(&c, 0, 8, INK), vec![1, 2, 3, 4]);
        // Five characters with room for four: the fifth is left out.
        let mut c = Canvas::new(40, 10);
        let end = c.text(0, 0, "IIIII", 32, INK);
        assert_eq!(end, 32);
        assert!(columns_with(&c, 0, 8, INK).iter().all(|&x| x < 32));
        // A space draws nothing; a character outside ASCII draws as '?'.
        let mut c = Canvas::new(20, 10);
        c.text(0, 0, " ", 20, INK);
        assert!(columns_with(&c, 0, 10, INK).is_empty());
        let (mut a, mut b) = (Canvas::new(8, 8), Canvas::new(8, 8));
        a.text(0, 0, "\u{3c3}", 8, INK);
        b.text(0, 0, "?", 8, INK);
        assert_eq!(a, b);
    }

    #[test]
    fn the_colour_bar_runs_from_its_first_colour_to_its_last() {
        let mut c = Canvas::new(50, 10);
        let grey = |t: f64| [(t * 255.0).round() as u8; 3];
        c.colour_bar((5, 2), (41, 6), &grey);
        // Inside the frame: from the first colour to the last, increasing between.
        let row: Vec<u8> = (6..45).map(|x| c.at(x, 4)[0]).collect();
        assert!(row.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!((row[0], row[row.len() - 1]), (0, 255));
        assert_eq!(c.at(5, 4), INK);
        assert_eq!(c.at(4, 4), [255; 3]);
    }

    #[test]
    fn a_legend_wraps_onto_a_second_line() {
        let red = [230, 40, 40];
        let blue = [40, 90, 230];
        let mut c = Canvas::new(100, 40);
        let below = c.legend(0, 0, &[(red, "above"), (blue, "below")], 100);
        // Each entry needs 9 + 2 + 40 = 51 pixels and 16 after it: the second would end at 118.
        assert_eq!(below, 2 * (LINE_PX + 2));
        assert_eq!(c.at(3, 3), red);
        assert_eq!(c.at(3, LINE_PX + 2 + 3), blue);
    }

    #[test]
    fn values_keep_the_digits_their_span_needs() {
        assert_eq!(value(-10.1234, 2.0), "-10.12");
        assert_eq!(value(-3514.06, 120.0), "-3514.1");
        assert_eq!(value(-3514.06, 1500.0), "-3514");
    }

    #[test]
    fn a_frame_puts_titles_above_their_panels_and_the_scale_below() {
        let blue = [40, 90, 230];
        let body = Canvas {
            width: 600,
            height: 20,
            pixels: [blue; 600 * 20].concat(),
        };
        let grey = |t: f64| [(t * 255.0).round() as u8; 3];
        let frame = Frame {
            titles: &[
                (0, "a long title that runs on and on and on"),
                (300, "second"),
            ],
            scale: Some(Scale {
                name: "elevation m",
                lo: -12.0,
                hi: -10.0,
                colour: &grey,
            }),
            legend: &[([230, 40, 40], "noise above")],
            notes: &["pings bottom to top"],
        };
        let (c, top) = framed(&body, &frame);
        assert_eq!(c.width, 600);
        assert_eq!(c.at(10, top), blue);
        assert_eq!(c.at(599, top + 19), blue);
        // The first title is clipped before the second panel; the second is drawn after it.
        let ink = columns_with(&c, 0, top, INK);
        assert!(ink.iter().any(|&x| x < 300) && ink.iter().any(|&x| x >= 300));
        assert!(
            !ink.iter()
                .any(|&x| (300 - PAD_PX..300 + PAD_PX).contains(&x))
        );
        // Below the body: the colour bar's dark and light ends, and the legend's swatch.
        let footer = top + 20;
        let bar_row: Vec<[u8; 3]> = (0..600).map(|x| c.at(x, footer + PAD_PX + 4)).collect();
        assert!(bar_row.contains(&[0, 0, 0]) && bar_row.contains(&[255, 255, 255]));
        assert!(!columns_with(&c, footer, c.height - footer, [230, 40, 40]).is_empty());
        // A narrow body gets a canvas wide enough for the footer.
        let narrow = Canvas::new(50, 10);
        let (c, _) = framed(&narrow, &frame);
        assert_eq!(c.width, MIN_WIDTH_PX);
        // A note or a last title longer than that widens the canvas to show it whole.
        let long = "n".repeat(70);
        let wide = Frame {
            titles: &[(0, "a"), (40, "a last title that runs on beyond the body")],
            notes: &[&long],
            ..frame
        };
        let (c, _) = framed(&narrow, &wide);
        assert_eq!(c.width, 70 * CHAR_PX + 2 * PAD_PX);
        let ink = columns_with(&c, 0, HEADER_PX, INK);
        assert!(ink.iter().any(|&x| x > 40 + 40 * CHAR_PX));
        // A legend of 100 entries a line each: every line drawn, the last swatch too.
        let name = "x".repeat(56);
        let many: Vec<([u8; 3], &str)> = vec![([0, 0, 255], name.as_str()); 100];
        let (c, top) = framed(
            &narrow,
            &Frame {
                legend: &many,
                ..frame
            },
        );
        assert!(c.height > top + 10 + 100 * (LINE_PX + 2));
        let swatch_rows = (0..c.height).filter(|&y| c.at(PAD_PX + 3, y) == [0, 0, 255]);
        assert_eq!(swatch_rows.count(), 100 * (LINE_PX - 3));
    }
}
