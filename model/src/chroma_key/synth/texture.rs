//! The texture of generated people and tables, cut from the real green-screen frame.
//!
//! The source is `greenscreen.jpg`'s person: the reference silhouette of [`data::greenscreen`]
//! eroded by two pixels, so that no pixel of the texture is a mixture with the green screen
//! (which would leak the screen's colour into every generated frame). The person's bounding
//! box becomes the texture; pixels of the box outside the eroded silhouette take the colour of
//! the nearest silhouette pixel in the same row (or, for rows without one, the nearest row that
//! has one), so the texture has the person's structure (hair and face at the top, shirt, belt,
//! trousers, shoes) everywhere. Colours are kept in linear light for compositing.

use std::path::Path;

use anyhow::Context;

use super::super::data;
use crate::color::decode_srgb8;

/// Pixels of erosion: a mixed edge pixel of the source is at most this far inside.
const ERODE: i64 = 2;

/// A linear-light RGB image sampled with mirrored tiling.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    width: usize,
    height: usize,
    texels: Vec<[f64; 3]>,
}

impl Texture {
    /// Builds the texture from `greenscreen/` under `data_dir` (the `../shared/data` folder).
    ///
    /// # Errors
    /// When the source images are missing or hold no person.
    pub fn from_shared_data(data_dir: &Path) -> anyhow::Result<Self> {
        let real = data::greenscreen(data_dir)?;
        let (w, h) = (real.frame.width as i64, real.frame.height as i64);
        let is_real = |x: i64, y: i64| {
            (0..w).contains(&x) && (0..h).contains(&y) && real.truth[(y * w + x) as usize] >= 0.5
        };
        let interior = |x: i64, y: i64| {
            (-ERODE..=ERODE).all(|dy| (-ERODE..=ERODE).all(|dx| is_real(x + dx, y + dy)))
        };
        let mut inside = Vec::new();
        for y in 0..h {
            for x in 0..w {
                if interior(x, y) {
                    inside.push((x, y));
                }
            }
        }
        anyhow::ensure!(
            inside.len() > 1000,
            "the reference silhouette of greenscreen.jpg holds no person"
        );
        let x0 = inside.iter().map(|p| p.0).min().context("no pixels")?;
        let x1 = inside.iter().map(|p| p.0).max().context("no pixels")?;
        let y0 = inside.iter().map(|p| p.1).min().context("no pixels")?;
        let y1 = inside.iter().map(|p| p.1).max().context("no pixels")?;
        let (tw, th) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
        let colour = |x: i64, y: i64| {
            let i = ((y * w + x) * 4) as usize;
            [0, 1, 2].map(|c| decode_srgb8(real.frame.rgba[i + c]))
        };
        // Per row: the interior pixels' x, to fill the rest of the row from the nearest one.
        let rows: Vec<Vec<i64>> = (y0..=y1)
            .map(|y| (x0..=x1).filter(|&x| interior(x, y)).collect())
            .collect();
        let nearest_row = |r: usize| -> usize {
            (0..th)
                .filter(|&o| !rows[o].is_empty())
                .min_by_key(|&o| o.abs_diff(r))
                .unwrap_or(r)
        };
        let mut texels = Vec::with_capacity(tw * th);
        for r in 0..th {
            let source_row = if rows[r].is_empty() {
                nearest_row(r)
            } else {
                r
            };
            let xs = &rows[source_row];
            let y = y0 + source_row as i64;
            for x in x0..=x1 {
                let nearest = xs
                    .iter()
                    .copied()
                    .min_by_key(|&sx| sx.abs_diff(x))
                    .unwrap_or(x);
                texels.push(colour(nearest, y));
            }
        }
        Ok(Self {
            width: tw,
            height: th,
            texels,
        })
    }

    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Bilinear sample at texel coordinates `(u, v)`, mirrored outside the texture.
    pub fn sample(&self, u: f64, v: f64) -> [f64; 3] {
        let mirror = |t: i64, n: usize| -> usize {
            let n = n as i64;
            let period = 2 * n;
            let m = t.rem_euclid(period);
            (if m < n { m } else { period - 1 - m }) as usize
        };
        let (fu, fv) = (u - 0.5, v - 0.5);
        let (iu, iv) = (fu.floor(), fv.floor());
        let (tu, tv) = (fu - iu, fv - iv);
        let texel = |du: i64, dv: i64| {
            let x = mirror(iu as i64 + du, self.width);
            let y = mirror(iv as i64 + dv, self.height);
            self.texels[y * self.width + x]
        };
        let (a, b, c, d) = (texel(0, 0), texel(1, 0), texel(0, 1), texel(1, 1));
        std::array::from_fn(|i| {
            let top = a[i] + (b[i] - a[i]) * tu;
            let bottom = c[i] + (d[i] - c[i]) * tu;
            top + (bottom - top) * tv
        })
    }
}
