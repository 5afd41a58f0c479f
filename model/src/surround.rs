//! The 360-degree surround: an equirectangular image of the virtual world around the dome (a
//! Radiance `.hdr`, or an 8-bit sRGB PNG or JPEG), shown in place of the flat backdrop on the
//! cloth of keyed frames, behind everything virtual where there is no camera frame, and so on
//! the dome output. By default it stands infinitely far away: a view sees it along its pixels'
//! directions, from any position, turned about +y by the scene's `heading_degrees`. Given a
//! `radius_m`, it is painted on a sphere of that radius about `centre` (the vehicle's place,
//! which navigation moves), so that moving past it shows parallax: a pixel then sees it where
//! its ray leaves the sphere.
//!
//! The map follows DESIGN's equirectangular convention (`sh::envmap`): row 0 looks straight up,
//! the image centre along -z, u = 0.75 along +x. [`Surround::radiance`] is the f64 reference of
//! what the GPU samples: bilinear between texel centres, wrapping around in u, clamped at the
//! poles in v, times the exposure.

use std::path::Path;
use std::sync::Arc;

use crate::color::decode_srgb8;
use crate::sh::{EnvironmentMap, ShError};

/// Most texels a surround may have: 4096 x 4096, 128 MB as the GPU holds it (f16 RGBA).
pub const MAX_SURROUND_TEXELS: u64 = 4096 * 4096;
/// The longest side a surround may have (the GPU's 2D texture limit).
pub const MAX_SURROUND_SIDE: u32 = 8192;

/// Why a surround was refused.
#[derive(Debug, thiserror::Error)]
pub enum SurroundError {
    #[error("{0}")]
    Map(#[from] ShError),
    #[error("cannot read the image {path}: {source}")]
    Image {
        path: String,
        #[source]
        source: image::ImageError,
    },
    #[error(
        "the image is {width}x{height}: a surround has at most {MAX_SURROUND_TEXELS} texels and \
         sides up to {MAX_SURROUND_SIDE}"
    )]
    TooLarge { width: u32, height: u32 },
    #[error("{name} must be finite (and exposure > 0), got {value}")]
    Parameter { name: &'static str, value: f64 },
}

/// A surround, shared between the scene's copies.
#[derive(Debug, Clone, PartialEq)]
pub struct Surround {
    map: Arc<EnvironmentMap>,
    heading_degrees: f64,
    exposure: f64,
    centre: [f64; 3],
    /// `None`: infinitely far.
    radius: Option<f64>,
}

impl Surround {
    /// The surround of `map`, turned about +y by `heading_degrees` (positive from -z toward
    /// -x, as the dome's heading) and scaled by `exposure`.
    ///
    /// # Errors
    /// [`SurroundError::TooLarge`] past the limits, [`SurroundError::Parameter`] for a
    /// non-finite heading or a non-positive exposure.
    pub fn new(
        map: EnvironmentMap,
        heading_degrees: f64,
        exposure: f64,
    ) -> Result<Self, SurroundError> {
        let (width, height) = (map.width(), map.height());
        if u64::from(width) * u64::from(height) > MAX_SURROUND_TEXELS
            || width.max(height) > MAX_SURROUND_SIDE
        {
            return Err(SurroundError::TooLarge { width, height });
        }
        if !heading_degrees.is_finite() {
            return Err(SurroundError::Parameter {
                name: "heading_degrees",
                value: heading_degrees,
            });
        }
        if !(exposure.is_finite() && exposure > 0.0) {
            return Err(SurroundError::Parameter {
                name: "exposure",
                value: exposure,
            });
        }
        Ok(Self {
            map: Arc::new(map),
            heading_degrees,
            exposure,
            centre: [0.0; 3],
            radius: None,
        })
    }

    /// The surround painted on a sphere of `radius_m` about `centre` (world metres), or
    /// infinitely far for `None`.
    ///
    /// # Errors
    /// [`SurroundError::Parameter`] for a centre not finite within 100 km, or a radius not
    /// finite within (0, 100 km].
    pub fn placed(
        mut self,
        centre: [f64; 3],
        radius_m: Option<f64>,
    ) -> Result<Self, SurroundError> {
        if let Some(&value) = centre.iter().find(|c| !(c.is_finite() && c.abs() <= 1e5)) {
            return Err(SurroundError::Parameter {
                name: "centre",
                value,
            });
        }
        if let Some(r) = radius_m.filter(|r| !(r.is_finite() && *r > 0.0 && *r <= 1e5)) {
            return Err(SurroundError::Parameter {
                name: "radius_m",
                value: r,
            });
        }
        self.centre = centre;
        self.radius = radius_m;
        Ok(self)
    }

    /// The sphere's centre, world metres.
    pub fn centre(&self) -> [f64; 3] {
        self.centre
    }

    /// The sphere's radius, metres; `None` when infinitely far.
    pub fn radius(&self) -> Option<f64> {
        self.radius
    }

    /// The direction from the sphere's centre at which the ray from `origin` along `dir`
    /// leaves the sphere: `dir` itself when it is infinitely far, or when the ray misses it
    /// (from outside).
    pub fn seen_along(&self, origin: [f64; 3], dir: [f64; 3]) -> [f64; 3] {
        let Some(r) = self.radius else {
            return dir;
        };
        let len = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
        let d = dir.map(|c| c / len);
        let o = [0, 1, 2].map(|i| origin[i] - self.centre[i]);
        // |o + t d| = r: t^2 + 2 (o.d) t + |o|^2 - r^2 = 0, the far root.
        let b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2];
        let c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - r * r;
        let disc = b * b - c;
        if disc < 0.0 {
            return dir;
        }
        let t = -b + disc.sqrt();
        if t <= 0.0 {
            return dir;
        }
        [0, 1, 2].map(|i| o[i] + t * d[i])
    }

    /// Loads `path`: a Radiance `.hdr` as linear radiance, anything else (PNG, JPEG) as 8-bit
    /// sRGB, decoded to linear light; its size is checked from the file's header before it is
    /// decoded.
    ///
    /// # Errors
    /// The file cannot be read or decoded, or is refused by [`Surround::new`].
    pub fn load(path: &Path, heading_degrees: f64, exposure: f64) -> Result<Self, SurroundError> {
        let hdr = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("hdr"));
        let map = if hdr {
            EnvironmentMap::load_hdr(path)?
        } else {
            let image_error = |source| SurroundError::Image {
                path: path.display().to_string(),
                source,
            };
            let mut reader = image::ImageReader::open(path)
                .map_err(|e| image_error(image::ImageError::IoError(e)))?
                .with_guessed_format()
                .map_err(|e| image_error(image::ImageError::IoError(e)))?;
            let mut limits = image::Limits::default();
            limits.max_image_width = Some(MAX_SURROUND_SIDE);
            limits.max_image_height = Some(MAX_SURROUND_SIDE);
            limits.max_alloc = Some(MAX_SURROUND_TEXELS * 8);
            reader.limits(limits);
            let decoder = reader.into_decoder().map_err(image_error)?;
            let (width, height) = image::ImageDecoder::dimensions(&decoder);
            if u64::from(width) * u64::from(height) > MAX_SURROUND_TEXELS {
                return Err(SurroundError::TooLarge { width, height });
            }
            let image = image::DynamicImage::from_decoder(decoder).map_err(image_error)?;
            let rgb = image.to_rgb8();
            let texels = rgb
                .pixels()
                .map(|p| p.0.map(|c| decode_srgb8(c) as f32))
                .collect();
            EnvironmentMap::new(width, height, texels)?
        };
        Self::new(map, heading_degrees, exposure)
    }

    /// The map, as loaded (before the exposure).
    pub fn map(&self) -> &EnvironmentMap {
        &self.map
    }

    /// How far it is turned about +y, degrees.
    pub fn heading_degrees(&self) -> f64 {
        self.heading_degrees
    }

    /// The factor its radiance is shown at.
    pub fn exposure(&self) -> f64 {
        self.exposure
    }

    /// The map coordinates `(u, v)` in [0, 1] that a world direction (any length but zero)
    /// looks at.
    pub fn coordinates(&self, dir: [f64; 3]) -> [f64; 2] {
        let (sin, cos) = self.heading_degrees.to_radians().sin_cos();
        // Undo the heading: the map's -z is the world's turned by it.
        let [x, y, z] = dir;
        let (x, z) = (x * cos - z * sin, x * sin + z * cos);
        let len = (x * x + y * y + z * z).sqrt();
        let phi = x.atan2(-z);
        let theta = (y / len).clamp(-1.0, 1.0).acos();
        [
            (phi / std::f64::consts::TAU + 0.5).rem_euclid(1.0),
            theta / std::f64::consts::PI,
        ]
    }

    /// What the surround shows along a world direction, linear RGB: the map bilinear at
    /// [`coordinates`](Self::coordinates), texel centres at `(i + 0.5) / width`, u wrapping
    /// around, v clamped, times the exposure; each texel taken through `texel` (the identity,
    /// or the rounding of how a GPU stores it).
    pub fn radiance_with(&self, dir: [f64; 3], texel: impl Fn(f32) -> f64) -> [f64; 3] {
        let [u, v] = self.coordinates(dir);
        let (w, h) = (self.map.width() as i64, self.map.height() as i64);
        let x = u * w as f64 - 0.5;
        let y = (v * h as f64 - 0.5).clamp(0.0, (h - 1) as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let at = |i: i64, j: i64| {
            let t = self
                .map
                .texel(i.rem_euclid(w) as u32, j.clamp(0, h - 1) as u32);
            t.map(&texel)
        };
        let (i, j) = (x0 as i64, y0 as i64);
        let mut out = [0.0; 3];
        for (weight, texel) in [
            ((1.0 - fx) * (1.0 - fy), at(i, j)),
            (fx * (1.0 - fy), at(i + 1, j)),
            ((1.0 - fx) * fy, at(i, j + 1)),
            (fx * fy, at(i + 1, j + 1)),
        ] {
            for c in 0..3 {
                out[c] += weight * texel[c];
            }
        }
        out.map(|c| c * self.exposure)
    }

    /// [`radiance_with`](Self::radiance_with) the texels as they are.
    pub fn radiance(&self, dir: [f64; 3]) -> [f64; 3] {
        self.radiance_with(dir, f64::from)
    }

    /// What the ray from `origin` along `dir` sees of it: the radiance where it leaves the
    /// sphere ([`seen_along`](Self::seen_along)).
    pub fn radiance_at(&self, origin: [f64; 3], dir: [f64; 3]) -> [f64; 3] {
        self.radiance(self.seen_along(origin, dir))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 8x4 map whose texel (x, y) is (x, y, 1) / 8.
    fn ramp() -> EnvironmentMap {
        let texels = (0..32)
            .map(|i| [(i % 8) as f32 / 8.0, (i / 8) as f32 / 8.0, 0.125])
            .collect();
        EnvironmentMap::new(8, 4, texels).expect("map")
    }

    #[test]
    fn directions_land_on_the_conventions_texels() {
        let s = Surround::new(ramp(), 0.0, 1.0).expect("surround");
        // Ahead (-z) is the image centre; up is row 0; +x is u = 0.75.
        let [u, v] = s.coordinates([0.0, 0.0, -1.0]);
        assert!((u - 0.5).abs() < 1e-12 && (v - 0.5).abs() < 1e-12);
        assert!(s.coordinates([0.0, 1.0, 0.0])[1].abs() < 1e-12);
        assert!((s.coordinates([1.0, 0.0, 0.0])[0] - 0.75).abs() < 1e-12);
        // Each texel centre's own direction gives back that texel.
        for y in 0..4 {
            for x in 0..8 {
                let dir = s.map().texel_direction(x, y);
                let got = s.radiance(dir);
                let want = s.map().texel(x, y).map(f64::from);
                for c in 0..3 {
                    assert!((got[c] - want[c]).abs() < 1e-9, "({x}, {y}): {got:?}");
                }
            }
        }
        // Between the last column and the first, it wraps around (behind, +z).
        let behind = s.radiance(crate::sh::envmap::direction(0.0, 0.625));
        assert!((behind[0] - 0.5 * (7.0 / 8.0)).abs() < 1e-9, "{behind:?}");
    }

    #[test]
    fn the_heading_turns_it_and_the_exposure_scales_it() {
        let plain = Surround::new(ramp(), 0.0, 1.0).expect("surround");
        let turned = Surround::new(ramp(), 90.0, 2.0).expect("surround");
        // Turned 90 degrees from -z toward -x: what was ahead is now to the left.
        let ahead = plain.radiance([0.0, 0.3, -1.0]);
        let left = turned.radiance([-1.0, 0.3, 0.0]);
        for c in 0..3 {
            assert!(
                (left[c] - 2.0 * ahead[c]).abs() < 1e-9,
                "{left:?} {ahead:?}"
            );
        }
        assert!(Surround::new(ramp(), f64::NAN, 1.0).is_err());
        assert!(Surround::new(ramp(), 0.0, 0.0).is_err());
        let big = EnvironmentMap::constant(8192, 4096, [0.5; 3]).expect("map");
        assert!(matches!(
            Surround::new(big, 0.0, 1.0),
            Err(SurroundError::TooLarge { .. })
        ));
    }

    #[test]
    fn a_surround_on_a_sphere_shows_parallax_and_one_at_infinity_none() {
        let far = Surround::new(ramp(), 0.0, 1.0).expect("surround");
        let near = far
            .clone()
            .placed([0.0, 1.0, 0.0], Some(10.0))
            .expect("placed");
        // From the centre, the same as infinitely far.
        let dir = [0.3, 0.2, -1.0];
        assert_eq!(near.radiance_at([0.0, 1.0, 0.0], dir), far.radiance(dir));
        // Moved 5 m toward +x, a ray ahead leaves the sphere left of where it did.
        let seen = near.seen_along([5.0, 1.0, 0.0], [0.0, 0.0, -1.0]);
        let expected = [5.0, 0.0, -(100.0f64 - 25.0).sqrt()];
        for c in 0..3 {
            assert!((seen[c] - expected[c]).abs() < 1e-9, "{seen:?}");
        }
        assert_eq!(far.radiance_at([5.0, 1.0, 0.0], dir), far.radiance(dir));
        // Outside the sphere looking away: it is missed, and the direction stands.
        assert_eq!(
            near.seen_along([0.0, 1.0, 20.0], [0.0, 0.0, 1.0]),
            [0.0, 0.0, 1.0]
        );
        assert!(far.clone().placed([f64::NAN, 0.0, 0.0], None).is_err());
        assert!(far.clone().placed([0.0; 3], Some(0.0)).is_err());
        assert!(far.placed([0.0; 3], Some(f64::INFINITY)).is_err());
    }

    #[test]
    fn an_8_bit_image_is_decoded_to_linear_light() {
        let dir = std::env::temp_dir().join(format!("mrdome-surround-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("sky.png");
        image::RgbImage::from_pixel(16, 8, image::Rgb([128, 64, 255]))
            .save(&path)
            .expect("png");
        let s = Surround::load(&path, 0.0, 1.0).expect("loads");
        let got = s.radiance([0.2, 0.1, -1.0]);
        let want = [128u8, 64, 255].map(decode_srgb8);
        for c in 0..3 {
            assert!((got[c] - want[c]).abs() < 1e-6, "{got:?}");
        }
        std::fs::write(dir.join("broken.png"), b"not a png").expect("write");
        let err = Surround::load(&dir.join("broken.png"), 0.0, 1.0).expect_err("broken");
        assert!(err.to_string().contains("broken.png"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
