//! The 360-degree surround: an equirectangular image of the virtual world around the dome (a
//! Radiance `.hdr`, or an 8-bit sRGB PNG or JPEG), shown in place of the flat backdrop on the
//! cloth of keyed frames, behind everything virtual where there is no camera frame, and so on
//! the dome output. By default it stands infinitely far away: a view sees it along its pixels'
//! directions, from any position, turned about +y by the scene's `heading_degrees`. Given a
//! `radius_m`, it is painted on a sphere of that radius about `centre` (world metres, with the
//! vehicle at its start), so that moving past it shows parallax: a pixel then sees it where its
//! ray leaves the sphere. The vehicle (the room, with everyone in it) travels through the
//! virtual world while the sphere stands still there: with the vehicle at `position`, the room
//! sees the sphere about `centre - position` ([`Surround::with_vehicle_at`]). An infinitely far
//! surround looks the same from anywhere.
//!
//! The map follows DESIGN's equirectangular convention (`sh::envmap`): row 0 looks straight up,
//! the image centre along -z, u = 0.75 along +x. A cube map (six square images, +x, -x, +y, -y,
//! +z, -z, each oriented as OpenGL's cube-map faces are, +y up) is resampled into that form on
//! load ([`Surround::load_cube`]), bilinear on each face, at four face sides by two. [`Surround::radiance`] is the f64 reference of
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
    #[error("{0}")]
    Cube(String),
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

    /// The surround as the room sees it with the vehicle at `position` (world metres from its
    /// start): the sphere about `centre - position`. An infinitely far surround is unchanged.
    pub fn with_vehicle_at(&self, position: [f64; 3]) -> Surround {
        Surround {
            centre: [0, 1, 2].map(|i| self.centre[i] - position[i]),
            ..self.clone()
        }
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
        Self::new(load_equirect(path)?, heading_degrees, exposure)
    }

    /// Loads a cube map: the six faces `+x, -x, +y, -y, +z, -z` (each as [`Surround::load`]
    /// reads an image, square, all of one side) resampled into an equirectangular map four
    /// sides wide and two high ([`equirect_from_cube`]).
    ///
    /// # Errors
    /// A face that cannot be read, is not square or differs in side from the first, or a
    /// result refused by [`Surround::new`].
    pub fn load_cube(
        paths: &[&Path; 6],
        heading_degrees: f64,
        exposure: f64,
    ) -> Result<Self, SurroundError> {
        let faces = paths
            .iter()
            .map(|p| load_equirect(p))
            .collect::<Result<Vec<_>, _>>()?;
        let map = equirect_from_cube(&faces)?;
        Self::new(map, heading_degrees, exposure)
    }
}

/// The images of a cube map's faces as one equirectangular map: for each texel's direction,
/// the face of its major axis (OpenGL's orientation of each face: `+x` looks along +x with -z to
/// its right, and so on) sampled bilinear between texel centres, clamped at the face's edges.
///
/// # Errors
/// [`SurroundError::Cube`] for faces not square, of different sides, or not six.
pub fn equirect_from_cube(faces: &[EnvironmentMap]) -> Result<EnvironmentMap, SurroundError> {
    let side = faces.first().map_or(0, EnvironmentMap::width);
    if faces.len() != 6
        || faces
            .iter()
            .any(|f| f.width() != side || f.height() != side)
    {
        let sizes: Vec<String> = faces
            .iter()
            .map(|f| format!("{}x{}", f.width(), f.height()))
            .collect();
        return Err(SurroundError::Cube(format!(
            "a cube map is six square faces of one side, got {}",
            sizes.join(", ")
        )));
    }
    let (width, height) = (4 * side, 2 * side);
    if u64::from(width) * u64::from(height) > MAX_SURROUND_TEXELS {
        return Err(SurroundError::TooLarge { width, height });
    }
    let mut texels = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height {
        for x in 0..width {
            let u = (f64::from(x) + 0.5) / f64::from(width);
            let v = (f64::from(y) + 0.5) / f64::from(height);
            let (face, [s, t]) = cube_face(crate::sh::envmap::direction(u, v));
            texels.push(sample_face(&faces[face], s, t));
        }
    }
    Ok(EnvironmentMap::new(width, height, texels)?)
}

/// The face (`+x, -x, +y, -y, +z, -z`) a direction lands on and where, `s` right and `t`
/// down in [0, 1], as OpenGL's cube maps have it.
fn cube_face([x, y, z]: [f64; 3]) -> (usize, [f64; 2]) {
    let (ax, ay, az) = (x.abs(), y.abs(), z.abs());
    let (face, sc, tc, ma) = if ax >= ay && ax >= az {
        if x > 0.0 {
            (0, -z, -y, ax)
        } else {
            (1, z, -y, ax)
        }
    } else if ay >= az {
        if y > 0.0 {
            (2, x, z, ay)
        } else {
            (3, x, -z, ay)
        }
    } else if z > 0.0 {
        (4, x, -y, az)
    } else {
        (5, -x, -y, az)
    };
    (face, [(sc / ma + 1.0) / 2.0, (tc / ma + 1.0) / 2.0])
}

/// A face's texels bilinear at `(s, t)` in [0, 1], texel centres at `(i + 0.5) / side`,
/// clamped at the edges.
fn sample_face(face: &EnvironmentMap, s: f64, t: f64) -> [f32; 3] {
    let side = i64::from(face.width());
    let at = |v: f64| (v * side as f64 - 0.5).clamp(0.0, (side - 1) as f64);
    let (x, y) = (at(s), at(t));
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let texel = |i: i64, j: i64| face.texel(i.min(side - 1) as u32, j.min(side - 1) as u32);
    let mut out = [0.0f32; 3];
    for (w, t) in [
        ((1.0 - fx) * (1.0 - fy), texel(x0, y0)),
        (fx * (1.0 - fy), texel(x0 + 1, y0)),
        ((1.0 - fx) * fy, texel(x0, y0 + 1)),
        (fx * fy, texel(x0 + 1, y0 + 1)),
    ] {
        for c in 0..3 {
            out[c] += (w * f64::from(t[c])) as f32;
        }
    }
    out
}

/// An equirectangular image (or a cube face) as linear RGB texels: a Radiance `.hdr` as it is
/// (within the environment map's limits), any other file (PNG, JPEG) decoded from 8-bit sRGB,
/// its size checked against the surround's limits from its header before it is decoded.
///
/// # Errors
/// A file that cannot be read or decoded, or one over the limits.
pub fn load_equirect(path: &Path) -> Result<EnvironmentMap, SurroundError> {
    let hdr = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("hdr"));
    if hdr {
        Ok(EnvironmentMap::load_hdr(path)?)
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
        Ok(EnvironmentMap::new(width, height, texels)?)
    }
}

impl Surround {
    /// The map, as loaded (before the exposure).
    pub fn map(&self) -> &EnvironmentMap {
        &self.map
    }

    /// The surround as radiance along world directions, for lighting: each texel of its map's
    /// size sampled where [`Surround::radiance`] samples its direction (turned by the heading,
    /// times the exposure; at no heading, the texels times the exposure). It lights as if the
    /// surround were infinitely far: a `radius_m` moves what is seen, not the light.
    ///
    /// # Errors
    /// None for a map this surround holds; the map's own checks otherwise.
    pub fn world_map(&self) -> Result<EnvironmentMap, SurroundError> {
        let (w, h) = (self.map.width(), self.map.height());
        let texels = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| {
                self.radiance(self.map.texel_direction(x, y))
                    .map(|c| c as f32)
            })
            .collect();
        Ok(EnvironmentMap::new(w, h, texels)?)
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

    /// The vehicle travels and the sphere stays put in the virtual world: from the room, a
    /// ray seen with the vehicle at `p` is the ray from `o + p` before it moved; the infinitely
    /// far surround looks the same from anywhere.
    #[test]
    fn the_vehicle_moves_the_room_past_the_sphere_and_not_past_infinity() {
        let far = Surround::new(ramp(), 25.0, 1.0).expect("surround");
        let near = far
            .clone()
            .placed([0.5, 1.0, -2.0], Some(10.0))
            .expect("placed");
        let p = [3.0, -0.5, -4.0];
        let moved = near.with_vehicle_at(p);
        assert_eq!(moved.centre(), [-2.5, 1.5, 2.0]);
        for (o, dir) in [
            ([0.0, 1.5, 0.0], [0.3, 0.2, -1.0]),
            ([1.0, 1.0, 1.0], [-0.7, 0.1, 0.4]),
            ([-2.0, 0.4, 0.5], [0.0, -1.0, 0.0]),
        ] {
            let travelled = [0, 1, 2].map(|i| o[i] + p[i]);
            let got = moved.radiance_at(o, dir);
            let want = near.radiance_at(travelled, dir);
            for c in 0..3 {
                assert!((got[c] - want[c]).abs() < 1e-12, "{got:?} {want:?}");
            }
            assert_eq!(
                far.with_vehicle_at(p).radiance_at(o, dir),
                far.radiance(dir)
            );
        }
        assert_eq!(near.with_vehicle_at([0.0; 3]), near);
    }

    /// Six faces of one colour each, the +x face's top-left quarter marked: each axis sees
    /// its face, and (1, 1, 1) the mark, as OpenGL's orientation of +x puts it.
    #[test]
    fn a_cube_map_is_resampled_with_opengls_face_orientation() {
        let side = 8;
        let colour = |i: usize| [0.1 * (i + 1) as f32, 0.05, 0.5 - 0.05 * i as f32];
        let mark = [0.9, 0.9, 0.9];
        let faces: Vec<EnvironmentMap> = (0..6)
            .map(|i| {
                let texels = (0..side * side)
                    .map(|t| {
                        let (x, y) = (t % side, t / side);
                        if i == 0 && x < side / 2 && y < side / 2 {
                            mark
                        } else {
                            colour(i)
                        }
                    })
                    .collect();
                EnvironmentMap::new(side as u32, side as u32, texels).expect("face")
            })
            .collect();
        let map = equirect_from_cube(&faces).expect("cube");
        assert_eq!((map.width(), map.height()), (32, 16));
        // OpenGL's +x face: -z to the right, -y down, so (1, 1, 1) is its top left.
        let (face, [s_, t_]) = cube_face([1.0, 0.8, 0.8]);
        assert_eq!(face, 0);
        assert!((s_ - 0.1).abs() < 1e-12 && (t_ - 0.1).abs() < 1e-12);
        assert_eq!(cube_face([0.2, -0.1, -1.0]).0, 5);
        assert_eq!(cube_face([0.2, 1.0, -0.1]).0, 2);
        // Every texel is its face's colour, or the mark where the +x face has it.
        let mut marked = 0;
        for y in 0..16 {
            for x in 0..32 {
                let (face, [s_, t_]) = cube_face(map.texel_direction(x, y));
                let edge = 1.0 / side as f64;
                let near_mark = face == 0 && (s_ - 0.5).abs() < edge || (t_ - 0.5).abs() < edge;
                if face == 0 && near_mark {
                    continue;
                }
                let in_mark = face == 0 && s_ < 0.5 && t_ < 0.5;
                marked += usize::from(in_mark);
                let want = if in_mark { mark } else { colour(face) };
                let got = map.texel(x, y);
                for c in 0..3 {
                    assert!(
                        (got[c] - want[c]).abs() < 1e-6,
                        "({x}, {y}) on {face}: {got:?}"
                    );
                }
            }
        }
        assert!(marked > 0, "the mark is seen");
        // Six square faces of one side, no fewer.
        assert!(matches!(
            equirect_from_cube(&faces[..5]),
            Err(SurroundError::Cube(_))
        ));
        let mut uneven = faces.clone();
        uneven[3] = EnvironmentMap::constant(8, 4, [0.5; 3]).expect("map");
        assert!(equirect_from_cube(&uneven).is_err());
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
