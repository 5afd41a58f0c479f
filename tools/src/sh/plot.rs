//! Speed-against-error charts as PNG, drawn with the `image` crate alone: panels side by side,
//! log or linear axes with labelled ticks, one polyline with markers per series, a legend.
//!
//! Text uses a built-in 5x7 pixel font (upper-case; lower case is drawn as upper case), so no
//! font file or font crate is needed and the output is the same on every machine.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::font::glyph;

/// One curve: its name in the legend, colour and (x, y) points in drawing order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub color: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

/// One chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
}

/// A palette of distinguishable colours for series.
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

const PANEL_W: u32 = 640;
const PANEL_H: u32 = 480;
const MARGIN_L: i64 = 90;
const MARGIN_R: i64 = 20;
const MARGIN_T: i64 = 40;
const MARGIN_B: i64 = 60;

/// Draws `panels` side by side and writes a PNG.
///
/// # Errors
/// When the file cannot be written.
pub fn save(panels: &[Panel], path: &Path) -> image::ImageResult<()> {
    render(panels).save_with_format(path, image::ImageFormat::Png)
}

/// Draws `panels` side by side, each 640x480.
pub fn render(panels: &[Panel]) -> RgbImage {
    let mut img =
        RgbImage::from_pixel(PANEL_W * panels.len().max(1) as u32, PANEL_H, Rgb([255; 3]));
    for (i, panel) in panels.iter().enumerate() {
        draw_panel(&mut img, panel, i as i64 * i64::from(PANEL_W));
    }
    img
}

fn draw_panel(img: &mut RgbImage, p: &Panel, left: i64) {
    let (x0, x1) = (left + MARGIN_L, left + i64::from(PANEL_W) - MARGIN_R);
    let (y0, y1) = (MARGIN_T, i64::from(PANEL_H) - MARGIN_B);
    let tx = |v: f64| if p.log_x { v.log10() } else { v };
    let ty = |v: f64| if p.log_y { v.log10() } else { v };
    let usable = |(x, y): (f64, f64)| {
        x.is_finite() && y.is_finite() && (!p.log_x || x > 0.0) && (!p.log_y || y > 0.0)
    };
    let points: Vec<(f64, f64)> = p
        .series
        .iter()
        .flat_map(|s| s.points.iter().copied().filter(|q| usable(*q)))
        .map(|(x, y)| (tx(x), ty(y)))
        .collect();
    let range = |vals: Vec<f64>, log: bool| {
        let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let pad = if hi > lo {
            0.05 * (hi - lo)
        } else if log {
            0.5
        } else {
            0.5 * lo.abs().max(1.0)
        };
        (lo - pad, hi + pad)
    };
    let (ax, bx) = range(points.iter().map(|q| q.0).collect(), p.log_x);
    let (ay, by) = range(points.iter().map(|q| q.1).collect(), p.log_y);
    let px = |v: f64| x0 + ((v - ax) / (bx - ax) * (x1 - x0) as f64).round() as i64;
    let py = |v: f64| y1 - ((v - ay) / (by - ay) * (y1 - y0) as f64).round() as i64;

    let grey = [200, 200, 200];
    for (v, label) in ticks(ax, bx, p.log_x) {
        let x = px(v);
        line(img, (x, y0), (x, y1), grey, 1);
        text(img, x - 3 * label.len() as i64, y1 + 8, &label, [0; 3]);
    }
    for (v, label) in ticks(ay, by, p.log_y) {
        let y = py(v);
        line(img, (x0, y), (x1, y), grey, 1);
        text(img, x0 - 8 - 6 * label.len() as i64, y - 3, &label, [0; 3]);
    }
    line(img, (x0, y1), (x1, y1), [0; 3], 1);
    line(img, (x0, y0), (x0, y1), [0; 3], 1);
    text(img, left + MARGIN_L, 14, &p.title, [0; 3]);
    text(
        img,
        (x0 + x1) / 2 - 3 * p.x_label.len() as i64,
        y1 + 30,
        &p.x_label,
        [0; 3],
    );
    text(img, left + 6, y0 - 16, &p.y_label, [0; 3]);

    for (k, s) in p.series.iter().enumerate() {
        let pts: Vec<(i64, i64)> = s
            .points
            .iter()
            .copied()
            .filter(|q| usable(*q))
            .map(|(x, y)| (px(tx(x)), py(ty(y))))
            .collect();
        for pair in pts.windows(2) {
            line(img, pair[0], pair[1], s.color, 2);
        }
        for &(x, y) in &pts {
            fill(img, x - 2, y - 2, 5, 5, s.color);
        }
        let ly = y0 + 6 + 12 * k as i64;
        fill(img, x1 - 170, ly, 10, 7, s.color);
        text(img, x1 - 155, ly, &s.name, [0; 3]);
    }
}

/// Tick positions (in axis units) and labels: decades for a log axis, 1-2-5 steps otherwise.
fn ticks(lo: f64, hi: f64, log: bool) -> Vec<(f64, String)> {
    if log {
        let mut out: Vec<(f64, String)> = (lo.ceil() as i64..=hi.floor() as i64)
            .map(|e| (e as f64, label(10f64.powi(e as i32))))
            .collect();
        if out.len() < 2 {
            let mid = 0.5 * (lo + hi);
            out.push((mid, label(10f64.powf(mid))));
        }
        return out;
    }
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut v = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while v <= hi && out.len() < 12 {
        out.push((v, label(v)));
        v += step;
    }
    out
}

fn label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if (1e-3..1e5).contains(&v.abs()) {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.0e}").to_uppercase()
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

fn fill(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
    for dy in 0..h {
        for dx in 0..w {
            put(img, x + dx, y + dy, c);
        }
    }
}

/// Bresenham's line, `width` pixels thick.
fn line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: [u8; 3], width: i64) {
    let (dx, dy) = ((b.0 - a.0).abs(), -(b.1 - a.1).abs());
    let (sx, sy) = ((b.0 - a.0).signum(), (b.1 - a.1).signum());
    let (mut x, mut y, mut err) = (a.0, a.1, dx + dy);
    loop {
        fill(img, x, y, width, width, c);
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

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: [u8; 3]) {
    for (i, ch) in s.chars().enumerate() {
        let rows = glyph(ch.to_ascii_uppercase());
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits & (0b10000 >> col) != 0 {
                    put(img, x + 6 * i as i64 + col, y + r as i64, c);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charts_draw_series_and_text() {
        let panel = Panel {
            title: "Test".into(),
            x_label: "time ms".into(),
            y_label: "error %".into(),
            log_x: true,
            log_y: true,
            series: vec![Series {
                name: "a".into(),
                color: [255, 0, 0],
                points: vec![(0.1, 10.0), (1.0, 1.0), (10.0, 0.1), (-1.0, f64::NAN)],
            }],
        };
        let img = render(&[panel.clone(), panel]);
        assert_eq!(img.dimensions(), (1280, 480));
        let red = img.pixels().filter(|p| p.0 == [255, 0, 0]).count();
        let black = img.pixels().filter(|p| p.0 == [0, 0, 0]).count();
        assert!(red > 500, "the curves are drawn: {red}");
        assert!(black > 500, "axes and text are drawn: {black}");
        assert_eq!(ticks(-1.2, 1.1, true).len(), 3);
        assert_eq!(label(0.001), "0.001");
        assert_eq!(label(1e-5), "1E-5");
    }
}
