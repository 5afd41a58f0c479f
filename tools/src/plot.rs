//! Speed-against-error curves as PNG, drawn with the `image` crate alone: axes with ticks,
//! polylines with labelled points, a legend, and text in a built-in 5x7 bitmap font (capitals,
//! digits and a few symbols; lower case is drawn as capitals). Enough for `mrdome bench`
//! figures without a plotting library and its font stack.

use std::path::Path;

use image::{Rgb, RgbImage};

use mrdome_model::codec::CodecError;

const PANEL_W: u32 = 560;
const PANEL_H: u32 = 420;
const LEFT: i64 = 70;
const RIGHT: i64 = 20;
const TOP: i64 = 44;
const BOTTOM: i64 = 52;
const INK: Rgb<u8> = Rgb([30, 30, 30]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);

/// Distinguishable colours for series.
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [148, 103, 189],
    [255, 127, 14],
    [23, 190, 207],
    [140, 86, 75],
    [227, 119, 194],
];

/// One point of a series, with an optional text label drawn beside it.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub label: String,
}

impl Point {
    /// A point without a label.
    pub fn at(x: f64, y: f64) -> Self {
        Self {
            x,
            y,
            label: String::new(),
        }
    }
}

/// A polyline of points in one colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub color: [u8; 3],
    pub points: Vec<Point>,
}

/// One chart: axes, title and series. `log_x` and `log_y` draw that axis on a log10 scale
/// (values <= 0 are drawn at the axis' low end).
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
}

/// Draws `panels` side by side and writes them to `path` as PNG.
///
/// # Errors
/// [`CodecError::Image`] when the file cannot be written.
pub fn save(panels: &[Panel], path: &Path) -> Result<(), CodecError> {
    draw(panels)
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| CodecError::Image {
            path: path.display().to_string(),
            source,
        })
}

/// Draws `panels` side by side.
pub fn draw(panels: &[Panel]) -> RgbImage {
    let width = PANEL_W * panels.len().max(1) as u32;
    let mut img = RgbImage::from_pixel(width, PANEL_H, Rgb([255, 255, 255]));
    for (i, panel) in panels.iter().enumerate() {
        draw_panel(&mut img, i as i64 * i64::from(PANEL_W), panel);
    }
    img
}

/// Axis range with a margin, and "nice" tick positions inside it.
fn axis(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64, Vec<f64>) {
    let v: Vec<f64> = values
        .filter(|x| x.is_finite())
        .map(|x| if log { x.max(1e-300).log10() } else { x })
        .collect();
    let (mut lo, mut hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(*x), b.max(*x))
        });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * 0.08;
    let (lo, hi) = (lo - pad, hi + pad);
    let step = if log {
        ((hi - lo) / 6.0).ceil().max(1.0)
    } else {
        let raw = (hi - lo) / 7.0;
        let magnitude = 10f64.powf(raw.log10().floor());
        [1.0, 2.0, 5.0, 10.0]
            .iter()
            .map(|m| m * magnitude)
            .find(|s| *s >= raw)
            .unwrap_or(raw)
    };
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    let ticks = (first..=last).map(|k| k as f64 * step).collect();
    (lo, hi, ticks)
}

fn tick_text(value: f64, log: bool) -> String {
    if log {
        format!("1E{}", value.round() as i64)
    } else if value.abs() >= 100.0 || value == value.round() {
        format!("{value:.0}")
    } else if value.abs() >= 1.0 {
        format!("{value:.1}")
    } else {
        format!("{value:.2}")
    }
}

fn draw_panel(img: &mut RgbImage, x0: i64, panel: &Panel) {
    let points = || panel.series.iter().flat_map(|s| s.points.iter());
    let (xlo, xhi, xticks) = axis(points().map(|p| p.x), panel.log_x);
    let (ylo, yhi, yticks) = axis(points().map(|p| p.y), panel.log_y);
    let (left, right) = (x0 + LEFT, x0 + i64::from(PANEL_W) - RIGHT);
    let (top, bottom) = (TOP, i64::from(PANEL_H) - BOTTOM);
    let px = |x: f64| {
        let x = if panel.log_x {
            x.max(1e-300).log10()
        } else {
            x
        };
        left + ((x - xlo) / (xhi - xlo) * (right - left) as f64).round() as i64
    };
    let py = |y: f64| {
        let y = if panel.log_y {
            y.max(1e-300).log10()
        } else {
            y
        };
        bottom - ((y - ylo) / (yhi - ylo) * (bottom - top) as f64).round() as i64
    };
    for t in &xticks {
        let x = left + ((t - xlo) / (xhi - xlo) * (right - left) as f64).round() as i64;
        line(img, (x, top), (x, bottom), GRID, 1);
        let text = tick_text(*t, panel.log_x);
        text_at(img, x - text_width(&text, 1) / 2, bottom + 6, &text, 1, INK);
    }
    for t in &yticks {
        let y = bottom - ((t - ylo) / (yhi - ylo) * (bottom - top) as f64).round() as i64;
        line(img, (left, y), (right, y), GRID, 1);
        let text = tick_text(*t, panel.log_y);
        text_at(img, left - 6 - text_width(&text, 1), y - 3, &text, 1, INK);
    }
    line(img, (left, bottom), (right, bottom), INK, 1);
    line(img, (left, top), (left, bottom), INK, 1);
    text_at(img, x0 + LEFT, 12, &panel.title, 2, INK);
    let xl = &panel.x_label;
    text_at(
        img,
        (left + right) / 2 - text_width(xl, 1) / 2,
        bottom + 22,
        xl,
        1,
        INK,
    );
    text_at(img, x0 + 8, top - 14, &panel.y_label, 1, INK);
    for (i, s) in panel.series.iter().enumerate() {
        let color = Rgb(s.color);
        let placed: Vec<(i64, i64)> = s.points.iter().map(|p| (px(p.x), py(p.y))).collect();
        for pair in placed.windows(2) {
            line(img, pair[0], pair[1], color, 2);
        }
        for (p, at) in s.points.iter().zip(&placed) {
            dot(img, *at, 3, color);
            text_at(img, at.0 + 6, at.1 - 10, &p.label, 1, color);
        }
        let ly = top + 8 + 12 * i as i64;
        line(img, (right - 150, ly + 3), (right - 130, ly + 3), color, 2);
        text_at(img, right - 124, ly, &s.name, 1, INK);
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, color: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, color);
    }
}

/// A straight line `thickness` pixels wide (Bresenham).
fn line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), color: Rgb<u8>, thickness: i64) {
    let (dx, dy) = ((b.0 - a.0).abs(), -(b.1 - a.1).abs());
    let (sx, sy) = ((b.0 - a.0).signum(), (b.1 - a.1).signum());
    let (mut x, mut y, mut err) = (a.0, a.1, dx + dy);
    loop {
        for t in 0..thickness {
            put(
                img,
                x + t * i64::from(dy != 0),
                y + t * i64::from(dy == 0),
                color,
            );
        }
        if (x, y) == b {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

fn dot(img: &mut RgbImage, c: (i64, i64), r: i64, color: Rgb<u8>) {
    for y in -r..=r {
        for x in -r..=r {
            if x * x + y * y <= r * r {
                put(img, c.0 + x, c.1 + y, color);
            }
        }
    }
}

fn text_width(text: &str, scale: i64) -> i64 {
    text.chars().count() as i64 * 6 * scale
}

fn text_at(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: i64, color: Rgb<u8>) {
    for (i, ch) in text.chars().enumerate() {
        let rows = glyph(ch.to_ascii_uppercase());
        for (r, bits) in rows.iter().enumerate() {
            for c in 0..5 {
                if bits >> (4 - c) & 1 == 1 {
                    for (sx, sy) in (0..scale).flat_map(|a| (0..scale).map(move |b| (a, b))) {
                        let gx = x + (i as i64 * 6 + c) * scale + sx;
                        put(img, gx, y + r as i64 * scale + sy, color);
                    }
                }
            }
        }
    }
}

/// 5x7 glyphs, one row per byte from the top, bit 4 the leftmost column.
fn glyph(ch: char) -> [u8; 7] {
    match ch {
        '0' => [0x0e, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0e],
        '1' => [0x04, 0x0c, 0x04, 0x04, 0x04, 0x04, 0x0e],
        '2' => [0x0e, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1f],
        '3' => [0x1f, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0e],
        '4' => [0x02, 0x06, 0x0a, 0x12, 0x1f, 0x02, 0x02],
        '5' => [0x1f, 0x10, 0x1e, 0x01, 0x01, 0x11, 0x0e],
        '6' => [0x06, 0x08, 0x10, 0x1e, 0x11, 0x11, 0x0e],
        '7' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0e, 0x11, 0x11, 0x0e, 0x11, 0x11, 0x0e],
        '9' => [0x0e, 0x11, 0x11, 0x0f, 0x01, 0x02, 0x0c],
        'A' => [0x0e, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11],
        'B' => [0x1e, 0x11, 0x11, 0x1e, 0x11, 0x11, 0x1e],
        'C' => [0x0e, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0e],
        'D' => [0x1c, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1c],
        'E' => [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x1f],
        'F' => [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x10],
        'G' => [0x0e, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0f],
        'H' => [0x11, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11],
        'I' => [0x0e, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0c],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1f],
        'M' => [0x11, 0x1b, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0e, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e],
        'P' => [0x1e, 0x11, 0x11, 0x1e, 0x10, 0x10, 0x10],
        'Q' => [0x0e, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0d],
        'R' => [0x1e, 0x11, 0x11, 0x1e, 0x14, 0x12, 0x11],
        'S' => [0x0f, 0x10, 0x10, 0x0e, 0x01, 0x01, 0x1e],
        'T' => [0x1f, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0a, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0a],
        'X' => [0x11, 0x11, 0x0a, 0x04, 0x0a, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0a, 0x04, 0x04, 0x04],
        'Z' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1f],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0c, 0x0c],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0c, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1f, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1f, 0x04, 0x04, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        ':' => [0x00, 0x0c, 0x0c, 0x00, 0x0c, 0x0c, 0x00],
        '=' => [0x00, 0x00, 0x1f, 0x00, 0x1f, 0x00, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1f],
        _ => [0; 7],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_cover_the_data_with_nice_ticks() {
        let (lo, hi, ticks) = axis([0.3, 2.9, 1.1].into_iter(), false);
        assert!(lo < 0.3 && hi > 2.9);
        assert_eq!(ticks, vec![0.5, 1.0, 1.5, 2.0, 2.5, 3.0]);
        let (lo, hi, ticks) = axis([1e-6, 3e-3].into_iter(), true);
        assert!(lo < -6.0 && hi > -2.6);
        assert!(ticks.contains(&-5.0) && ticks.contains(&-3.0), "{ticks:?}");
        let (lo, hi, _) = axis(std::iter::empty(), false);
        assert!(hi > lo);
    }

    #[test]
    fn draws_every_series_into_a_png() {
        let panel = Panel {
            title: "Test".into(),
            x_label: "ms".into(),
            y_label: "error".into(),
            log_x: false,
            log_y: true,
            series: vec![Series {
                name: "640x480".into(),
                color: [200, 30, 30],
                points: vec![
                    Point {
                        x: 1.0,
                        y: 1e-5,
                        label: "s=1".into(),
                    },
                    Point {
                        x: 0.5,
                        y: 1e-3,
                        label: "s=4".into(),
                    },
                ],
            }],
        };
        let path = std::env::temp_dir().join(format!("mrdome-plot-{}.png", std::process::id()));
        save(&[panel.clone(), panel], &path).expect("plot");
        let img = image::open(&path).expect("png").to_rgb8();
        assert_eq!(img.dimensions(), (2 * PANEL_W, PANEL_H));
        let red = img.pixels().filter(|p| p.0 == [200, 30, 30]).count();
        assert!(red > 100, "{red} series pixels");
        std::fs::remove_file(&path).expect("clean up");
    }
}
