//! The equirectangular environment map: linear RGB radiance in f32, loaded from a Radiance
//! `.hdr` file or built from texels in memory (as a live capture arrives), validated, with
//! DESIGN's direction convention and per-texel solid angles.
//!
//! For a texel centre at (u, v) in [0, 1]^2, phi = 2 pi (u - 0.5), theta = pi v and
//! d = (sin theta sin phi, cos theta, -sin theta cos phi): row 0 looks straight up, the image
//! centre along -z, u = 0.75 along +x. A texel in row y subtends (2 pi / W)(pi / H) sin(theta).
//! That midpoint rule sums to 4 pi (pi / 2H) / sin(pi / 2H), not exactly 4 pi: a relative excess
//! of about pi^2 / (24 H^2) (2.5e-5 at H = 128), which the projection inherits.

use std::path::Path;

use super::ShError;

/// Most texels a map may have (8192 x 8192, 805 MB of f32 RGB).
pub const MAX_TEXELS: u64 = 8192 * 8192;

/// An equirectangular radiance map: `texels[y * width + x]`, row 0 at the top, linear RGB.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvironmentMap {
    width: u32,
    height: u32,
    texels: Vec<[f32; 3]>,
}

/// Per-row and per-column trigonometry of a map's texel centres, in f64.
#[derive(Debug, Clone)]
pub(crate) struct Grid {
    pub sin_theta: Vec<f64>,
    pub cos_theta: Vec<f64>,
    /// Solid angle of one texel of each row.
    pub solid_angle: Vec<f64>,
    pub sin_phi: Vec<f64>,
    pub cos_phi: Vec<f64>,
}

impl Grid {
    /// The direction of the centre of texel (x, y).
    pub fn direction(&self, x: usize, y: usize) -> [f64; 3] {
        let s = self.sin_theta[y];
        [s * self.sin_phi[x], self.cos_theta[y], -s * self.cos_phi[x]]
    }
}

/// The unit direction that map coordinates (u, v) in [0, 1]^2 look along.
pub fn direction(u: f64, v: f64) -> [f64; 3] {
    let phi = std::f64::consts::TAU * (u - 0.5);
    let theta = std::f64::consts::PI * v;
    [
        theta.sin() * phi.sin(),
        theta.cos(),
        -theta.sin() * phi.cos(),
    ]
}

impl EnvironmentMap {
    /// A map from row-major linear RGB texels, checked.
    ///
    /// # Errors
    /// [`ShError::Empty`] for a zero side, [`ShError::TooLarge`], [`ShError::TexelCount`] when
    /// `texels` does not hold `width * height`, [`ShError::BadTexel`] naming the first texel
    /// (in row-major order) with a NaN, infinite or negative channel.
    pub fn new(width: u32, height: u32, texels: Vec<[f32; 3]>) -> Result<Self, ShError> {
        check_size(width, height)?;
        let expected = width as usize * height as usize;
        if texels.len() != expected {
            return Err(ShError::TexelCount {
                width,
                height,
                expected,
                actual: texels.len(),
            });
        }
        for (i, texel) in texels.iter().enumerate() {
            for (channel, &value) in ["red", "green", "blue"].into_iter().zip(texel) {
                let what = if value.is_nan() {
                    "NaN"
                } else if value.is_infinite() {
                    "infinite"
                } else if value < 0.0 {
                    "negative"
                } else {
                    continue;
                };
                return Err(ShError::BadTexel {
                    x: (i % width as usize) as u32,
                    y: (i / width as usize) as u32,
                    channel,
                    what,
                    value,
                });
            }
        }
        Ok(Self {
            width,
            height,
            texels,
        })
    }

    /// A map of one radiance everywhere.
    ///
    /// # Errors
    /// As [`EnvironmentMap::new`].
    pub fn constant(width: u32, height: u32, radiance: [f32; 3]) -> Result<Self, ShError> {
        check_size(width, height)?;
        Self::new(
            width,
            height,
            vec![radiance; width as usize * height as usize],
        )
    }

    /// Loads a Radiance `.hdr` (RGBE) equirectangular file as linear RGB; values are divided by
    /// the header's `EXPOSURE` where it has one, giving the radiance before exposure.
    ///
    /// # Errors
    /// The file cannot be read or decoded, or its texels fail [`EnvironmentMap::new`].
    pub fn load_hdr(path: &Path) -> Result<Self, ShError> {
        let bytes = std::fs::read(path).map_err(|source| ShError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_hdr_bytes(&bytes).map_err(|err| match err {
            ShError::Decode { source, .. } => ShError::Decode {
                path: path.to_owned(),
                source,
            },
            other => other,
        })
    }

    /// Decodes Radiance `.hdr` bytes (as [`EnvironmentMap::load_hdr`] does for a file).
    ///
    /// # Errors
    /// [`ShError::Decode`] (with an empty path) for bytes that are not a valid file, else as
    /// [`EnvironmentMap::new`].
    pub fn from_hdr_bytes(bytes: &[u8]) -> Result<Self, ShError> {
        Self::decode_hdr(bytes, None)
    }

    /// Decodes Radiance `.hdr` bytes that must be `width` x `height` (a live capture whose
    /// header gave its size): another size is refused before any texel is decoded.
    ///
    /// # Errors
    /// [`ShError::Parameter`] for another size, else as [`EnvironmentMap::from_hdr_bytes`].
    pub fn from_hdr_bytes_sized(bytes: &[u8], width: u32, height: u32) -> Result<Self, ShError> {
        Self::decode_hdr(bytes, Some((width, height)))
    }

    fn decode_hdr(bytes: &[u8], expected: Option<(u32, u32)>) -> Result<Self, ShError> {
        use image::ImageDecoder;
        let decode_error = |source| ShError::Decode {
            path: Default::default(),
            source,
        };
        let decoder = image::codecs::hdr::HdrDecoder::new(bytes).map_err(decode_error)?;
        let exposure = decoder
            .metadata()
            .exposure
            .filter(|e| e.is_finite() && *e > 0.0)
            .unwrap_or(1.0);
        let (width, height) = decoder.dimensions();
        if let Some((w, h)) = expected
            && (w, h) != (width, height)
        {
            return Err(ShError::Parameter(format!(
                "the file is {width}x{height}, its header said {w}x{h}"
            )));
        }
        check_size(width, height)?;
        // Every scanline takes 4 bytes at least (one RGBE pixel or a run-length header), so
        // bytes too few for the declared rows are refused before the texels are allocated.
        if (bytes.len() as u64) < 4 * u64::from(height) {
            return Err(decode_error(image::ImageError::Decoding(
                image::error::DecodingError::new(
                    image::ImageFormat::Hdr.into(),
                    format!(
                        "{} bytes cannot hold the {height} scanlines the header declares",
                        bytes.len()
                    ),
                ),
            )));
        }
        let mut raw = vec![0u8; decoder.total_bytes() as usize];
        decoder.read_image(&mut raw).map_err(decode_error)?;
        let texels = raw
            .chunks_exact(12)
            .map(|px| {
                std::array::from_fn(|c| {
                    let b = [px[4 * c], px[4 * c + 1], px[4 * c + 2], px[4 * c + 3]];
                    f32::from_ne_bytes(b) / exposure
                })
            })
            .collect();
        Self::new(width, height, texels)
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Row-major texels, row 0 at the top.
    pub fn texels(&self) -> &[[f32; 3]] {
        &self.texels
    }

    /// The texel at column `x`, row `y`.
    ///
    /// # Panics
    /// Outside the map.
    pub fn texel(&self, x: u32, y: u32) -> [f32; 3] {
        assert!(x < self.width && y < self.height, "texel outside the map");
        self.texels[y as usize * self.width as usize + x as usize]
    }

    /// The direction of the centre of texel (x, y).
    pub fn texel_direction(&self, x: u32, y: u32) -> [f64; 3] {
        direction(
            (f64::from(x) + 0.5) / f64::from(self.width),
            (f64::from(y) + 0.5) / f64::from(self.height),
        )
    }

    /// The solid angle of one texel of row `y`: (2 pi / W)(pi / H) sin(theta).
    pub fn texel_solid_angle(&self, y: u32) -> f64 {
        let theta = std::f64::consts::PI * (f64::from(y) + 0.5) / f64::from(self.height);
        (std::f64::consts::TAU / f64::from(self.width))
            * (std::f64::consts::PI / f64::from(self.height))
            * theta.sin()
    }

    /// The map turned about +y by `columns` texel columns: texel x moves to x + columns
    /// (wrapping), a rotation by 2 pi columns / W, exact on the grid.
    pub fn rotated_columns(&self, columns: i64) -> Self {
        let w = i64::from(self.width);
        let mut texels = self.texels.clone();
        for (dst_row, src_row) in texels
            .chunks_exact_mut(self.width as usize)
            .zip(self.texels.chunks_exact(self.width as usize))
        {
            for (x, texel) in src_row.iter().enumerate() {
                dst_row[(x as i64 + columns).rem_euclid(w) as usize] = *texel;
            }
        }
        Self {
            width: self.width,
            height: self.height,
            texels,
        }
    }

    pub(crate) fn grid(&self) -> Grid {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let (pi, tau) = (std::f64::consts::PI, std::f64::consts::TAU);
        let rows = 0..self.height;
        let theta: Vec<f64> = rows.map(|y| pi * (f64::from(y) + 0.5) / h).collect();
        let phi: Vec<f64> = (0..self.width)
            .map(|x| tau * ((f64::from(x) + 0.5) / w - 0.5))
            .collect();
        let band = (tau / w) * (pi / h);
        Grid {
            sin_theta: theta.iter().map(|t| t.sin()).collect(),
            cos_theta: theta.iter().map(|t| t.cos()).collect(),
            solid_angle: theta.iter().map(|t| band * t.sin()).collect(),
            sin_phi: phi.iter().map(|p| p.sin()).collect(),
            cos_phi: phi.iter().map(|p| p.cos()).collect(),
        }
    }
}

fn check_size(width: u32, height: u32) -> Result<(), ShError> {
    if width == 0 || height == 0 {
        return Err(ShError::Empty { width, height });
    }
    if u64::from(width) * u64::from(height) > MAX_TEXELS {
        return Err(ShError::TooLarge { width, height });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn directions_follow_design() {
        assert!(close(direction(0.5, 0.0), [0.0, 1.0, 0.0]), "row 0 is up");
        assert!(close(direction(0.5, 0.5), [0.0, 0.0, -1.0]), "centre is -z");
        assert!(
            close(direction(0.75, 0.5), [1.0, 0.0, 0.0]),
            "u = 0.75 is +x"
        );
        assert!(close(direction(0.25, 0.5), [-1.0, 0.0, 0.0]));
        assert!(close(direction(0.0, 0.5), [0.0, 0.0, 1.0]));
        assert!(
            close(direction(0.3, 1.0), [0.0, -1.0, 0.0]),
            "last row is down"
        );
    }

    #[test]
    fn grid_matches_texel_functions() {
        let map = EnvironmentMap::constant(6, 3, [1.0; 3]).expect("map");
        let grid = map.grid();
        for y in 0..3 {
            assert!((grid.solid_angle[y as usize] - map.texel_solid_angle(y)).abs() < 1e-15);
            for x in 0..6 {
                assert!(close(
                    grid.direction(x as usize, y as usize),
                    map.texel_direction(x, y)
                ));
            }
        }
    }

    #[test]
    fn solid_angles_sum_to_the_midpoint_rule() {
        for (w, h) in [(256, 128), (2, 1), (7, 5)] {
            let map = EnvironmentMap::constant(w, h, [0.0; 3]).expect("map");
            let total: f64 = (0..h)
                .map(|y| f64::from(w) * map.texel_solid_angle(y))
                .sum();
            let half = std::f64::consts::PI / (2.0 * f64::from(h));
            let expected = 4.0 * std::f64::consts::PI * half / half.sin();
            assert!((total - expected).abs() < 1e-12 * expected, "{w}x{h}");
        }
    }

    #[test]
    fn bad_maps_are_refused_with_the_first_bad_texel() {
        assert!(matches!(
            EnvironmentMap::new(0, 4, vec![]),
            Err(ShError::Empty { .. })
        ));
        assert!(matches!(
            EnvironmentMap::new(3, 0, vec![]),
            Err(ShError::Empty { .. })
        ));
        assert!(matches!(
            EnvironmentMap::new(2, 2, vec![[0.0; 3]; 3]),
            Err(ShError::TexelCount { .. })
        ));
        let mut texels = vec![[0.5f32; 3]; 12];
        texels[7][1] = f32::NAN;
        texels[9][0] = f32::INFINITY;
        let err = EnvironmentMap::new(4, 3, texels.clone()).expect_err("NaN");
        assert_eq!(
            err.to_string(),
            "texel (x 3, y 1) has NaN green radiance NaN: every texel must be finite and non-negative"
        );
        texels[7][1] = 0.5;
        let err = EnvironmentMap::new(4, 3, texels.clone()).expect_err("inf");
        assert!(
            err.to_string().contains("(x 1, y 2) has infinite red"),
            "{err}"
        );
        texels[9][0] = -1.0;
        let err = EnvironmentMap::new(4, 3, texels).expect_err("negative");
        assert!(err.to_string().contains("negative red"), "{err}");
    }

    #[test]
    fn hdr_files_round_trip_and_garbage_is_refused() {
        let texels: Vec<[f32; 3]> = (0..8 * 4)
            .map(|i| [i as f32 * 0.25, 1.0, 100.0 / (1.0 + i as f32)])
            .collect();
        let pixels: Vec<image::Rgb<f32>> = texels.iter().map(|t| image::Rgb(*t)).collect();
        let mut bytes = Vec::new();
        image::codecs::hdr::HdrEncoder::new(&mut bytes)
            .encode(&pixels, 8, 4)
            .expect("encode");
        let map = EnvironmentMap::from_hdr_bytes(&bytes).expect("decode");
        assert_eq!((map.width(), map.height()), (8, 4));
        for (got, want) in map.texels().iter().zip(&texels) {
            for c in 0..3 {
                // RGBE keeps 8 bits of mantissa per channel, relative to the largest channel.
                let scale = want.iter().fold(0f32, |a, b| a.max(*b));
                assert!(
                    (got[c] - want[c]).abs() <= scale / 128.0,
                    "{got:?} {want:?}"
                );
            }
        }
        let err = EnvironmentMap::from_hdr_bytes(b"not an hdr file").expect_err("garbage");
        assert!(matches!(err, ShError::Decode { .. }), "{err}");
        let err = EnvironmentMap::load_hdr(Path::new("/nonexistent/probe.hdr")).expect_err("none");
        assert!(err.to_string().contains("/nonexistent/probe.hdr"), "{err}");
    }

    #[test]
    fn a_header_declaring_more_rows_than_the_bytes_hold_is_refused_before_decoding() {
        let declared = |rows: u32| {
            let mut bytes =
                format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {rows} +X 8192\n").into_bytes();
            bytes.extend_from_slice(&[10, 20, 30, 128]);
            bytes
        };
        let err = EnvironmentMap::from_hdr_bytes(&declared(8192)).expect_err("too short");
        assert!(matches!(err, ShError::Decode { .. }), "{err}");
        assert!(
            err.to_string().contains("cannot hold the 8192 scanlines"),
            "{err}"
        );
        // One row fits the bytes: refused only when the pixels run out.
        let err = EnvironmentMap::from_hdr_bytes(&declared(1)).expect_err("truncated row");
        assert!(!err.to_string().contains("scanlines"), "{err}");
    }

    #[test]
    fn rotating_by_columns_wraps() {
        let texels: Vec<[f32; 3]> = (0..8).map(|i| [i as f32, 0.0, 0.0]).collect();
        let map = EnvironmentMap::new(4, 2, texels).expect("map");
        let turned = map.rotated_columns(-5);
        assert_eq!(turned.texel(0, 0)[0], 1.0);
        assert_eq!(turned.texel(3, 1)[0], 4.0);
        assert_eq!(turned.rotated_columns(5), map);
    }
}
