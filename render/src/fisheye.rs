//! Fisheye views, the CPU half: which cube faces around a fisheye camera its field of view
//! needs, how large, and where each of the camera's pixels samples them, computed in f64 once
//! per lens and frame size.
//!
//! A camera frame whose pose has a fisheye lens is drawn as pinhole cube faces about the
//! camera (each an ordinary view of the frame plan, drawn by the mesh pass, the fire and the
//! phantoms), and `warp_pass` then resamples them through the lens into the camera's own
//! render, shadow and light targets, where the key, the colour statistics and the composite
//! read them as they read a pinhole frame's.
//!
//! - **Which faces.** Up to 180 degrees the cube is turned 45 degrees about the camera's up
//!   axis, so that its optical axis runs through the middle of an edge: two faces ahead, and
//!   the faces above and below, cover the half-sphere. Up to 250.5 degrees the cube faces the
//!   axis: the front face and the four around it. Wider lenses take all six. Of these, only the
//!   faces some pixel samples are drawn.
//! - **How large.** A face of side `s` has `s / 2` pixels a radian at its centre, where its
//!   pixels are widest in angle; the lens has `f θ_d'(θ)` in the radial direction. The side is
//!   twice the largest of those over the field of view (for an equidistant lens, `2 f`: the
//!   issue's `2 W / fov`), within [`MIN_FACE`]..=[`MAX_FACE`].
//! - **Where.** Each pixel centre is unprojected through the lens ([`FisheyeCamera::unproject`],
//!   Newton's method for Kannala–Brandt), given to the candidate face it is most nearly along,
//!   and projected onto that face in f64. Faces carry a [`BORDER`] of pixels drawn beyond their
//!   90 degrees, so a bilinear tap at a face's edge reads drawn pixels, never a clamped one.

use glam::{DQuat, DVec3};
use mrdome_protocol::fisheye::FisheyeCamera;
use mrdome_protocol::{Intrinsics, Lens, Pose};

use super::projection::PixelRect;

/// The smallest face side, pixels.
pub const MIN_FACE: u32 = 16;
/// The largest face side, pixels (without its border): five faces of 1026 px hold about 200 MB
/// of targets.
pub const MAX_FACE: u32 = 1024;
/// Pixels each face is drawn beyond its 90 degrees on every side.
pub const BORDER: u32 = 1;

/// Sub-pixel steps of a tap's coordinates.
pub(super) const TAP_STEPS: f64 = 16.0;
/// A tap's face slot where the pixel sees nothing (outside the image circle).
pub(super) const NO_FACE: u32 = u32::MAX;

/// The rotation of cube face `face` (camera `-z` onto its axis), as
/// [`cube_faces`](super::projection::cube_faces) turns its cameras.
fn face_rotation(face: usize) -> DQuat {
    DQuat::from_array(super::projection::CUBE_ROTATIONS[face % 6])
}

/// The axis face `face` looks along, as (axis index, sign).
fn face_axis(face: usize) -> (usize, f64) {
    (face / 2, if face.is_multiple_of(2) { 1.0 } else { -1.0 })
}

/// How the cube sits about the camera, from the lens's field of view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cube {
    /// Turned 45 degrees about the camera's up axis (fov up to 180 degrees): faces +x, -z
    /// (both ahead), +y and -y.
    Edge,
    /// Facing the optical axis (up to 250.5 degrees): every face but the one behind.
    Face,
    /// All six faces.
    Whole,
}

impl Cube {
    /// The arrangement a lens of `fov_degrees` needs.
    pub fn for_fov(fov_degrees: f64) -> Self {
        // The four faces about an edge reach 90 degrees from it in every direction; the five
        // about a face reach the cube's back corners, acos(-1 / sqrt 3) = 125.26 degrees.
        let five = 2.0 * (-1.0 / 3.0_f64.sqrt()).acos().to_degrees();
        if fov_degrees <= 180.0 {
            Cube::Edge
        } else if fov_degrees <= five {
            Cube::Face
        } else {
            Cube::Whole
        }
    }

    /// The cube's rotation in the camera's frame.
    fn rotation(self) -> DQuat {
        match self {
            Cube::Edge => DQuat::from_rotation_y(std::f64::consts::FRAC_PI_4),
            Cube::Face | Cube::Whole => DQuat::IDENTITY,
        }
    }

    /// How many faces it may sample.
    pub fn face_count(self) -> usize {
        self.candidates().len()
    }

    /// The faces that may be sampled, in the order of [`FACES`](super::projection::cube_faces).
    fn candidates(self) -> &'static [usize] {
        match self {
            Cube::Edge => &[0, 2, 3, 5],
            Cube::Face => &[0, 1, 2, 3, 5],
            Cube::Whole => &[0, 1, 2, 3, 4, 5],
        }
    }
}

/// A [`Cube`] turned with a view: the view's orientation (camera `-z` along its axis), then
/// the cube's in the view. Fisheye camera frames take it at their pose; the dome output takes
/// it about the dome's axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceCube {
    cube: Cube,
    /// Cube frame to world (or to the camera, for a view at the identity).
    rotation: DQuat,
}

impl FaceCube {
    /// `cube` in a view of orientation `view` (a unit quaternion `[x, y, z, w]`).
    pub fn new(cube: Cube, view: [f64; 4]) -> Self {
        Self {
            cube,
            rotation: (DQuat::from_array(view) * cube.rotation()).normalize(),
        }
    }

    /// `cube` in the view that looks along `axis` with `up` above it (both in world space;
    /// `up` need only not be parallel to `axis`).
    pub fn looking(cube: Cube, axis: [f64; 3], up: [f64; 3]) -> Self {
        let back = -DVec3::from(axis).normalize();
        let right = DVec3::from(up).cross(back).normalize();
        let above = back.cross(right);
        let view = DQuat::from_mat3(&glam::DMat3::from_cols(right, above, back));
        Self::new(cube, view.to_array())
    }

    /// How the cube sits in the view.
    pub fn cube(&self) -> Cube {
        self.cube
    }

    /// The face (in the order of [`cube_faces`](super::projection::cube_faces)) that `dir`
    /// is most nearly along of those the cube may sample, and `dir` in that face's camera
    /// frame (the face looks along `-z`).
    pub fn face_of(&self, dir: [f64; 3]) -> (usize, [f64; 3]) {
        let d = self.rotation.conjugate() * DVec3::from(dir);
        let along = |face: usize| {
            let (axis, sign) = face_axis(face);
            d[axis] * sign
        };
        let face = self
            .cube
            .candidates()
            .iter()
            .copied()
            .max_by(|&a, &b| along(a).total_cmp(&along(b)))
            .unwrap_or(5);
        (face, (face_rotation(face).conjugate() * d).to_array())
    }

    /// The pinhole camera of face `face` at `position`: `side` pixels across its 90 degrees
    /// (`side / 2` px a unit), drawn `border` pixels beyond them on every side.
    pub fn face_pose(&self, face: usize, position: [f32; 3], side: u32, border: u32) -> Pose {
        let q = (self.rotation * face_rotation(face)).normalize();
        let f = side as f32 / 2.0;
        let c = (side + 2 * border) as f32 / 2.0;
        Pose {
            position,
            orientation: q.to_array().map(|v| v as f32),
            intrinsics: Intrinsics {
                fx: f,
                fy: f,
                cx: c,
                cy: c,
            },
            lens: Lens::Pinhole,
        }
    }
}

/// The side of the faces for `camera`: twice its largest radial resolution over the field of
/// view, pixels a radian, within [`MIN_FACE`]..=[`MAX_FACE`].
pub fn face_side(camera: &FisheyeCamera) -> u32 {
    let model = camera.model();
    let (fx, fy) = model.focal();
    let steps = 64;
    let max_theta = camera.max_theta();
    let slope = (0..=steps)
        .map(|i| {
            let theta = max_theta * f64::from(i) / f64::from(steps);
            let h = 1e-6;
            (model.theta_d(theta + h) - model.theta_d((theta - h).max(0.0)))
                / (theta + h - (theta - h).max(0.0))
        })
        .fold(1.0_f64, f64::max);
    let wanted: f64 = (2.0 * fx.max(fy) * slope).ceil();
    (wanted.clamp(f64::from(MIN_FACE), f64::from(MAX_FACE))) as u32
}

/// Where each pixel of a fisheye camera samples its cube faces, and the faces it needs.
#[derive(Debug, Clone, PartialEq)]
pub struct FisheyeLayout {
    lens: Lens,
    intrinsics: Intrinsics,
    size: (u32, u32),
    cube: Cube,
    /// Face side without the border.
    side: u32,
    /// The faces drawn, in slot order: indices into the six.
    faces: Vec<usize>,
    /// Per pixel, row by row: the face slot ([`NO_FACE`] for none) and the coordinates on that
    /// face's target (border included, pixel centres at `i + 0.5`) in sixteenths of a pixel,
    /// `u | v << 16`.
    taps: Vec<[u32; 2]>,
    /// The pixels that see something.
    bounds: Option<PixelRect>,
}

impl FisheyeLayout {
    /// The layout of `pose`'s fisheye lens over `width` x `height` pixels; `None` for a pinhole
    /// or an invalid lens (which [`Pose::validated`] refuses first).
    pub fn new(pose: &Pose, width: u32, height: u32) -> Option<Self> {
        let camera = pose.fisheye().ok()??;
        let cube = Cube::for_fov(camera.fov_degrees());
        let side = face_side(&camera);
        let in_camera = FaceCube::new(cube, DQuat::IDENTITY.to_array());
        let f = f64::from(side) / 2.0;
        let centre = f + f64::from(BORDER);
        let extent = f64::from(side + 2 * BORDER);
        let mut slot_of = [NO_FACE; 6];
        let mut faces = Vec::new();
        let mut taps = Vec::with_capacity(width as usize * height as usize);
        let (mut lo, mut hi) = ([u32::MAX; 2], [0u32; 2]);
        for y in 0..height {
            for x in 0..width {
                let pixel = [f64::from(x) + 0.5, f64::from(y) + 0.5];
                let tap = camera.unproject(pixel).map(|dir| {
                    let (face, [x, y, z]) = in_camera.face_of(dir);
                    // The face's pinhole, `f` px a unit, centred in its bordered target.
                    let depth = (-z).max(1e-12);
                    let u = (centre + f * x / depth).clamp(0.0, extent);
                    let v = (centre - f * y / depth).clamp(0.0, extent);
                    (face, [u, v])
                });
                let word = match tap {
                    Some((face, [u, v])) => {
                        if slot_of[face] == NO_FACE {
                            slot_of[face] = faces.len() as u32;
                            faces.push(face);
                        }
                        lo = [lo[0].min(x), lo[1].min(y)];
                        hi = [hi[0].max(x + 1), hi[1].max(y + 1)];
                        let fixed = |c: f64| (c * TAP_STEPS).round() as u32;
                        [slot_of[face], fixed(u) | (fixed(v) << 16)]
                    }
                    None => [NO_FACE, 0],
                };
                taps.push(word);
            }
        }
        let bounds = (hi[0] > lo[0]).then(|| PixelRect {
            x: lo[0],
            y: lo[1],
            width: hi[0] - lo[0],
            height: hi[1] - lo[1],
        });
        Some(Self {
            lens: pose.lens,
            intrinsics: pose.intrinsics,
            size: (width, height),
            cube,
            side,
            faces,
            taps,
            bounds,
        })
    }

    /// Whether this layout is the one for `pose`'s lens at `size`.
    pub fn made_for(&self, pose: &Pose, size: (u32, u32)) -> bool {
        self.lens == pose.lens && self.intrinsics == pose.intrinsics && self.size == size
    }

    /// How the cube sits about the camera.
    pub fn cube(&self) -> Cube {
        self.cube
    }

    /// The side of each face's target, border included, pixels.
    pub fn target_side(&self) -> u32 {
        self.side + 2 * BORDER
    }

    /// The face side without its border: pixels across its 90 degrees.
    pub fn side(&self) -> u32 {
        self.side
    }

    /// How many faces are drawn.
    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    /// The pixels that see something through the lens (the image circle within the frame).
    pub fn bounds(&self) -> Option<PixelRect> {
        self.bounds
    }

    /// The taps, two words a pixel, row by row.
    pub(super) fn taps(&self) -> &[[u32; 2]] {
        &self.taps
    }

    /// The camera of face slot `slot` for a frame taken from `pose`: at its position, turned
    /// with it, `target_side` pixels square with `side / 2` px a unit.
    pub fn face_pose(&self, pose: &Pose, slot: usize) -> Pose {
        let face = self.faces.get(slot).copied().unwrap_or(5);
        FaceCube::new(self.cube, pose.orientation.map(f64::from)).face_pose(
            face,
            pose.position,
            self.side,
            BORDER,
        )
    }

    /// Where pixel `(x, y)` samples: its face slot and coordinates on that face's target, `None`
    /// outside the image circle.
    pub fn tap(&self, x: u32, y: u32) -> Option<(usize, [f64; 2])> {
        let [slot, uv] = *self.taps.get((y * self.size.0 + x) as usize)?;
        (slot != NO_FACE).then(|| {
            let coordinate = |c: u32| f64::from(c) / TAP_STEPS;
            (
                slot as usize,
                [coordinate(uv & 0xffff), coordinate(uv >> 16)],
            )
        })
    }
}

/// `pose` through `lens`, its image circle (`lens`'s field of view, at the focal length of an
/// equidistant lens) as tall as a `width` x `height` frame and centred in it; a pinhole `lens`
/// leaves the pose as it is.
pub fn circle_across_height(pose: Pose, width: u32, height: u32, lens: Lens) -> Pose {
    let Some(fov) = lens.fov_degrees() else {
        return pose;
    };
    let f = height as f32 / 2.0 / (fov / 2.0).to_radians();
    Pose {
        intrinsics: Intrinsics {
            fx: f,
            fy: f,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
        },
        lens,
        ..pose
    }
}

/// The f64 twin of `warp.wgsl`'s render: a bilinear tap of premultiplied colour at `uv` (pixel
/// coordinates, centres at `i + 0.5`) on a `side`-square RGBA image (straight colour, coverage
/// in alpha), indices clamped to the image, returned straight again (zero where nothing
/// covers it).
pub fn sample_render(image: &[[f32; 4]], side: u32, uv: [f64; 2]) -> [f64; 4] {
    let mut sum = [0.0f64; 4];
    for (weight, [x, y]) in bilinear(side, uv) {
        let px = image[(y * side + x) as usize].map(f64::from);
        let a = px[3];
        sum[0] += weight * px[0] * a;
        sum[1] += weight * px[1] * a;
        sum[2] += weight * px[2] * a;
        sum[3] += weight * a;
    }
    if sum[3] > 0.0 {
        [sum[0] / sum[3], sum[1] / sum[3], sum[2] / sum[3], sum[3]]
    } else {
        [0.0; 4]
    }
}

/// The four texels of a bilinear tap at `uv` and their weights, as `warp.wgsl` takes them.
fn bilinear(side: u32, uv: [f64; 2]) -> [(f64, [u32; 2]); 4] {
    let hi = i64::from(side) - 1;
    let (u, v) = (uv[0] - 0.5, uv[1] - 0.5);
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    let index = |c: f64, step: i64| (c as i64 + step).clamp(0, hi) as u32;
    [
        ((1.0 - fx) * (1.0 - fy), [index(x0, 0), index(y0, 0)]),
        (fx * (1.0 - fy), [index(x0, 1), index(y0, 0)]),
        ((1.0 - fx) * fy, [index(x0, 0), index(y0, 1)]),
        (fx * fy, [index(x0, 1), index(y0, 1)]),
    ]
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// A fisheye at eye height looking ahead (-z), turned a little, its image circle `fov`
    /// degrees across the frame's height.
    pub(crate) fn fisheye(width: u32, height: u32, fov: f32, k: Option<[f32; 4]>) -> Pose {
        let ahead = Pose {
            position: [0.0, 1.5, 0.0],
            orientation: DQuat::from_euler(glam::EulerRot::YXZ, 0.1, 0.15, 0.05)
                .to_array()
                .map(|v| v as f32),
            ..Pose::look_at(
                [0.0; 3],
                [0.0, 0.0, -1.0],
                Intrinsics::from_vertical_fov(8, 8, 60.0),
            )
            .expect("pose")
        };
        with_lens(ahead, width, height, fov, k)
    }

    /// `pose` through a fisheye (equidistant, or Kannala–Brandt with `k`) whose image circle
    /// spans `fov` degrees across the frame's height, centred in the frame.
    pub(crate) fn with_lens(
        pose: Pose,
        width: u32,
        height: u32,
        fov: f32,
        k: Option<[f32; 4]>,
    ) -> Pose {
        let lens = match k {
            None => Lens::Equidistant { fov_degrees: fov },
            Some(k) => Lens::KannalaBrandt {
                fov_degrees: fov,
                k,
            },
        };
        circle_across_height(pose, width, height, lens)
    }

    #[test]
    fn four_faces_to_180_degrees_five_to_250_six_beyond() {
        for (fov, cube, faces) in [
            (120.0, Cube::Edge, 4),
            (180.0, Cube::Edge, 4),
            (200.0, Cube::Face, 5),
            (250.0, Cube::Face, 5),
            (280.0, Cube::Whole, 6),
        ] {
            let layout = FisheyeLayout::new(&fisheye(96, 96, fov, None), 96, 96).expect("lens");
            assert_eq!(layout.cube(), cube, "{fov} degrees");
            assert_eq!(layout.face_count(), faces, "{fov} degrees");
        }
        // A narrow fisheye needs fewer: ahead, it sees the two front faces only.
        let narrow = FisheyeLayout::new(&fisheye(64, 64, 60.0, None), 64, 64).expect("lens");
        assert_eq!(narrow.face_count(), 2);
        assert!(
            FisheyeLayout::new(
                &Pose::look_at(
                    [0.0; 3],
                    [0.0, 0.0, -1.0],
                    Intrinsics::from_vertical_fov(8, 8, 60.0)
                )
                .expect("pose"),
                8,
                8
            )
            .is_none()
        );
    }

    #[test]
    fn a_face_cube_looking_along_an_axis_sits_about_it_as_its_arrangement_says() {
        let axis = DVec3::new(0.3, 0.9, -0.2).normalize();
        let up = [0.0, 0.0, -1.0];
        // Five faces: the axis through the middle of the one ahead (-z).
        let face = FaceCube::looking(Cube::Face, axis.to_array(), up);
        let (ahead, d) = face.face_of(axis.to_array());
        assert_eq!(ahead, 5);
        assert!(
            d[0].abs() < 1e-12 && d[1].abs() < 1e-12 && d[2] < 0.0,
            "{d:?}"
        );
        // Four: the axis on the edge between +x and -z, 45 degrees from either's centre.
        let edge = FaceCube::looking(Cube::Edge, axis.to_array(), up);
        let (ahead, d) = edge.face_of(axis.to_array());
        assert!(ahead == 0 || ahead == 5, "{ahead}");
        let d = DVec3::from(d).normalize();
        assert!(
            (-d.z - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12,
            "{d:?}"
        );
        // Every direction within 90 degrees of the axis lands inside its face's bordered
        // target, never on the two faces behind.
        let (side, border) = (64, BORDER);
        let extent = f64::from(side + 2 * border);
        let mut faces = [0; 6];
        for i in 0..2000 {
            let t = f64::from(i) * 0.618_034;
            let dir = DVec3::new((t * 7.1).sin(), (t * 3.3).cos(), (t * 5.7).sin());
            let dir = if dir.dot(axis) < 0.0 { -dir } else { dir };
            let (f, _) = edge.face_of(dir.to_array());
            faces[f] += 1;
            let pose = edge.face_pose(f, [0.0; 3], side, border);
            let [u, v] = pose.project(dir.to_array()).expect("in front of its face");
            assert!(
                (0.0..=extent).contains(&u) && (0.0..=extent).contains(&v),
                "{dir:?} at {u} {v} on face {f}"
            );
        }
        assert_eq!(faces[1] + faces[4], 0, "{faces:?}");
        assert!(faces.iter().filter(|&&n| n > 0).count() == 4, "{faces:?}");
    }

    #[test]
    fn faces_are_sized_by_the_lens_resolution() {
        // Equidistant: f px a radian at every angle, so 2 f.
        let pose = fisheye(640, 480, 180.0, None);
        let camera = pose.fisheye().expect("valid").expect("fisheye");
        let f = f64::from(pose.intrinsics.fx);
        assert_eq!(face_side(&camera), (2.0 * f).ceil() as u32);
        // 2 W / fov for an image circle as wide as the frame.
        assert!((f64::from(face_side(&camera)) - 2.0 * 480.0 / std::f64::consts::PI).abs() <= 1.0);
        // A Kannala–Brandt lens that stretches its rim needs more.
        let stretched = fisheye(640, 480, 180.0, Some([0.05, 0.0, 0.0, 0.0]));
        let camera = stretched.fisheye().expect("valid").expect("fisheye");
        assert!(face_side(&camera) > (2.0 * f).ceil() as u32);
        // Within the limits.
        let huge = Pose {
            intrinsics: Intrinsics {
                fx: 5000.0,
                fy: 5000.0,
                cx: 0.0,
                cy: 0.0,
            },
            ..pose
        };
        let camera = huge.fisheye().expect("valid").expect("fisheye");
        assert_eq!(face_side(&camera), MAX_FACE);
    }

    /// Every pixel's tap, projected back from its face through the face's own pinhole, is the
    /// direction the lens gives that pixel, within the taps' 1/16 px rounding.
    #[test]
    fn every_tap_looks_along_its_pixels_ray() {
        for (fov, k) in [
            (180.0, None),
            (120.0, Some([0.02, -0.01, 0.002, 0.0])),
            (220.0, None),
            (250.0, Some([-0.01, 0.003, 0.0, 0.0])),
        ] {
            let (w, h) = (120, 90);
            let pose = fisheye(w, h, fov, k);
            let layout = FisheyeLayout::new(&pose, w, h).expect("lens");
            let side = f64::from(layout.target_side());
            let mut seen = 0;
            for y in 0..h {
                for x in 0..w {
                    let ray = pose.pixel_ray([f64::from(x) + 0.5, f64::from(y) + 0.5]);
                    let tap = layout.tap(x, y);
                    assert_eq!(ray.is_some(), tap.is_some(), "({x}, {y}) at {fov}");
                    let (Some(ray), Some((slot, uv))) = (ray, tap) else {
                        continue;
                    };
                    seen += 1;
                    // Inside the face and its border, never clamped.
                    assert!(uv.iter().all(|&c| c >= 0.5 && c <= side - 0.5), "{uv:?}");
                    let face = layout.face_pose(&pose, slot);
                    let eye = pose.position.map(f64::from);
                    let point = [eye[0] + ray[0], eye[1] + ray[1], eye[2] + ray[2]];
                    let on_face = face.project(point).expect("in front of its face");
                    let error = (on_face[0] - uv[0]).hypot(on_face[1] - uv[1]);
                    // The taps round to 1/16 px; the face pose is stored in f32.
                    assert!(error < 0.05, "({x}, {y}) at {fov}: {error} px");
                }
            }
            assert!(seen > (w * h) as usize / 2, "{fov}: {seen}");
        }
    }

    #[test]
    fn the_render_tap_weights_premultiplied_colour() {
        // Half covered: the colour is the covered texel's, not darkened by the empty one.
        let (full, empty) = ([0.8, 0.4, 0.2, 1.0], [0.0; 4]);
        let px = sample_render(&[full, empty, full, empty], 2, [1.0, 1.0]);
        let expected = [0.8, 0.4, 0.2, 0.5];
        for (a, b) in px.iter().zip(expected) {
            assert!((a - b).abs() < 1e-7, "{px:?}");
        }
        assert_eq!(sample_render(&[[0.5; 4]; 4], 2, [1.0, 1.0])[3], 0.5);
        assert_eq!(
            sample_render(&[[1.0, 1.0, 1.0, 0.0]; 4], 2, [1.0, 1.0]),
            [0.0; 4]
        );
    }
}
