//! Camera poses: where a frame was captured from and how its camera maps to pixels: a pinhole
//! by default, or a fisheye lens ([`Lens`]) checked and mapped by [`crate::fisheye`].
//!
//! Conventions (shared with the renderer and `PROTOCOL.md`): world is right-handed, metres, +y up;
//! the camera looks along -z of its own frame with +x right and +y up. `orientation` is a unit
//! quaternion (x, y, z, w) that takes camera-frame vectors to world vectors. Intrinsics are in
//! pixels of the frame they describe; pixel column `i` spans `[i, i + 1)` so its centre is at
//! `u = i + 0.5`. A camera-frame point (x, y, z) with z < 0 lands at
//! `u = cx + fx * x / -z`, `v = cy - fy * y / -z` (row 0 is the top).

use serde::{Deserialize, Serialize};

use crate::fisheye::{FisheyeCamera, FisheyeError, FisheyeModel};

/// How far a quaternion's norm may stray from 1 before it is refused rather than renormalised.
/// Clients send f32 quaternions that have been through arithmetic; 1e-3 is far above that
/// rounding and far below any rotation that was meant.
pub const UNIT_QUATERNION_TOLERANCE: f32 = 1e-3;

/// Largest focal length accepted, in pixels. Far beyond any real lens at any frame size we
/// accept, small enough that projection stays finite in f32.
pub const MAX_FOCAL_PX: f32 = 1.0e6;

/// Largest coordinate accepted for a position, in metres (a dome is tens of metres across).
pub const MAX_POSITION_M: f32 = 1.0e5;

/// Pinhole intrinsics in pixels of the frame they belong to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Intrinsics {
    /// Intrinsics of a centred pinhole camera with the given vertical field of view.
    pub fn from_vertical_fov(width: u32, height: u32, fov_y_degrees: f32) -> Self {
        let f = 0.5 * height as f32 / (0.5 * fov_y_degrees.to_radians()).tan();
        Self {
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
        }
    }
}

/// The lens a pose's camera has. [`Intrinsics`] are its K matrix whatever the lens: for a
/// fisheye, `fx, fy` are the focal lengths of its radial mapping and `cx, cy` the centre of its
/// image circle. In JSON an object tagged by `model`; a pose without `lens` is a pinhole, and a
/// pinhole pose is written without it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum Lens {
    /// `u = cx + fx * x / -z`, `v = cy - fy * y / -z`: every pose before lenses.
    #[default]
    Pinhole,
    /// `r = f * θ` for a direction θ from the optical axis, imaged within `fov_degrees / 2` of
    /// it. `fx` and `fy` may differ: it is Kannala–Brandt with `k = 0`.
    Equidistant { fov_degrees: f32 },
    /// OpenCV's fisheye model, `r = f * θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, imaged within
    /// `fov_degrees / 2` of the axis.
    KannalaBrandt { fov_degrees: f32, k: [f32; 4] },
}

impl Lens {
    /// Whether this is the pinhole (the default, which JSON leaves out).
    pub fn is_pinhole(&self) -> bool {
        matches!(self, Self::Pinhole)
    }

    /// The full field of view of a fisheye, degrees; `None` for a pinhole.
    pub fn fov_degrees(&self) -> Option<f32> {
        match *self {
            Self::Pinhole => None,
            Self::Equidistant { fov_degrees } | Self::KannalaBrandt { fov_degrees, .. } => {
                Some(fov_degrees)
            }
        }
    }
}

/// Where a frame was captured from: camera position, orientation (camera to world),
/// intrinsics and lens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Camera centre in world coordinates, metres.
    pub position: [f32; 3],
    /// Unit quaternion (x, y, z, w) taking camera-frame vectors to world vectors.
    pub orientation: [f32; 4],
    pub intrinsics: Intrinsics,
    /// The camera's lens; [`Lens::Pinhole`] unless the client says otherwise.
    #[serde(default, skip_serializing_if = "Lens::is_pinhole")]
    pub lens: Lens,
}

/// Why a pose was refused. Each variant's message is safe to send to a client.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("pose position must be finite and within {MAX_POSITION_M} m of the origin")]
    Position,
    #[error("pose orientation must be finite")]
    NonFiniteOrientation,
    #[error("pose orientation must be a unit quaternion (x, y, z, w); its norm is {0}")]
    NonUnitOrientation(f32),
    #[error("intrinsics fx and fy must be finite, positive and at most {MAX_FOCAL_PX} px")]
    Focal,
    #[error("intrinsics cx and cy must be finite")]
    Principal,
    #[error("lens: {0}")]
    Lens(#[from] FisheyeError),
}

impl Pose {
    /// A camera at `position` looking at `target` with world +y as up, centred intrinsics.
    ///
    /// Returns `None` where the view direction is zero or parallel to +y.
    pub fn look_at(position: [f32; 3], target: [f32; 3], intrinsics: Intrinsics) -> Option<Self> {
        let f = sub(target, position);
        let f = normalize(f)?;
        // Camera -z is forward, so camera +z (back) is -f.
        let back = [-f[0], -f[1], -f[2]];
        let right = normalize(cross(f, [0.0, 1.0, 0.0]))?;
        let up = cross(back, right);
        let orientation = quaternion_from_basis(right, up, back);
        Some(Self {
            position,
            orientation,
            intrinsics,
            lens: Lens::Pinhole,
        })
    }

    /// Checks every field and returns the pose with its quaternion renormalised exactly.
    ///
    /// # Errors
    /// A [`PoseError`] naming the first field that is out of range.
    pub fn validated(&self) -> Result<Self, PoseError> {
        if !self
            .position
            .iter()
            .all(|p| p.is_finite() && p.abs() <= MAX_POSITION_M)
        {
            return Err(PoseError::Position);
        }
        if !self.orientation.iter().all(|q| q.is_finite()) {
            return Err(PoseError::NonFiniteOrientation);
        }
        let norm = self
            .orientation
            .iter()
            .map(|q| f64::from(*q).powi(2))
            .sum::<f64>()
            .sqrt();
        if (norm - 1.0).abs() > f64::from(UNIT_QUATERNION_TOLERANCE) {
            return Err(PoseError::NonUnitOrientation(norm as f32));
        }
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        let focal_ok = |f: f32| f.is_finite() && f > 0.0 && f <= MAX_FOCAL_PX;
        if !focal_ok(fx) || !focal_ok(fy) {
            return Err(PoseError::Focal);
        }
        if !cx.is_finite() || !cy.is_finite() || cx.abs() > 1e7 || cy.abs() > 1e7 {
            return Err(PoseError::Principal);
        }
        self.fisheye()?;
        let mut pose = *self;
        for q in &mut pose.orientation {
            *q = (f64::from(*q) / norm) as f32;
        }
        Ok(pose)
    }

    /// The pose's fisheye camera (its intrinsics and lens, in f64), checked for the lens's field
    /// of view; `None` for a pinhole. An equidistant lens with `fx == fy` is
    /// [`FisheyeModel::Equidistant`], with `fx != fy` Kannala–Brandt with `k = 0` (the same
    /// mapping, per axis).
    ///
    /// # Errors
    /// The [`FisheyeError`] of [`FisheyeCamera::new`]: a parameter not finite, the field of view
    /// outside `(0, 360)` degrees, or a Kannala–Brandt model with no inverse within it.
    pub fn fisheye(&self) -> Result<Option<FisheyeCamera>, FisheyeError> {
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        let [fx, fy, cx, cy] = [fx, fy, cx, cy].map(f64::from);
        let (model, fov) = match self.lens {
            Lens::Pinhole => return Ok(None),
            Lens::Equidistant { fov_degrees } if fx == fy => {
                (FisheyeModel::Equidistant { f: fx, cx, cy }, fov_degrees)
            }
            Lens::Equidistant { fov_degrees } => {
                let k = [0.0; 4];
                (
                    FisheyeModel::KannalaBrandt { fx, fy, cx, cy, k },
                    fov_degrees,
                )
            }
            Lens::KannalaBrandt { fov_degrees, k } => {
                let k = k.map(f64::from);
                (
                    FisheyeModel::KannalaBrandt { fx, fy, cx, cy, k },
                    fov_degrees,
                )
            }
        };
        FisheyeCamera::new(model, f64::from(fov)).map(Some)
    }

    /// Rotates a camera-frame vector into world coordinates (f64, for references and tests).
    pub fn rotate_to_world(&self, v: [f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.orientation.map(f64::from);
        // v' = v + 2w (q x v) + 2 q x (q x v)
        let q = [x, y, z];
        let t = cross64(q, v).map(|c| 2.0 * c);
        let qt = cross64(q, t);
        [
            v[0] + w * t[0] + qt[0],
            v[1] + w * t[1] + qt[1],
            v[2] + w * t[2] + qt[2],
        ]
    }

    /// The world direction (unit length) of the ray through pixel coordinates `pixel`, the
    /// inverse of [`Pose::project`]: `project(position + t * ray) == pixel` for every t > 0.
    /// `None` for intrinsics with a zero focal length, an invalid lens, or a fisheye pixel
    /// outside its image circle.
    pub fn pixel_ray(&self, pixel: [f64; 2]) -> Option<[f64; 3]> {
        if !self.lens.is_pinhole() {
            let camera = self.fisheye().ok()??;
            return Some(self.rotate_to_world(camera.unproject(pixel)?));
        }
        let k = self.intrinsics;
        let (fx, fy) = (f64::from(k.fx), f64::from(k.fy));
        if fx == 0.0 || fy == 0.0 {
            return None;
        }
        let c = [
            (pixel[0] - f64::from(k.cx)) / fx,
            -(pixel[1] - f64::from(k.cy)) / fy,
            -1.0,
        ];
        let w = self.rotate_to_world(c);
        let len = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        Some(w.map(|v| v / len))
    }

    /// Projects a world point to pixel coordinates (f64 reference). `None` behind a pinhole
    /// camera, outside a fisheye's field of view, or through an invalid lens.
    pub fn project(&self, world: [f64; 3]) -> Option<[f64; 2]> {
        let d = [
            world[0] - f64::from(self.position[0]),
            world[1] - f64::from(self.position[1]),
            world[2] - f64::from(self.position[2]),
        ];
        // Inverse rotation: conjugate quaternion.
        let [x, y, z, w] = self.orientation;
        let inverse = Pose {
            orientation: [-x, -y, -z, w],
            ..*self
        };
        let c = inverse.rotate_to_world(d);
        if !self.lens.is_pinhole() {
            return self.fisheye().ok()??.project(c);
        }
        if c[2] >= 0.0 {
            return None;
        }
        let k = self.intrinsics;
        Some([
            f64::from(k.cx) + f64::from(k.fx) * c[0] / -c[2],
            f64::from(k.cy) - f64::from(k.fy) * c[1] / -c[2],
        ])
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn cross64(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(v: [f32; 3]) -> Option<[f32; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 1e-6 && n.is_finite()).then(|| [v[0] / n, v[1] / n, v[2] / n])
}

/// Quaternion (x, y, z, w) of the rotation whose matrix has the given columns.
fn quaternion_from_basis(x: [f32; 3], y: [f32; 3], z: [f32; 3]) -> [f32; 4] {
    // Shepperd's method on the matrix m[row][col] with columns x, y, z.
    let (m00, m11, m22) = (x[0], y[1], z[2]);
    let trace = m00 + m11 + m22;
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            (y[2] - z[1]) / s,
            (z[0] - x[2]) / s,
            (x[1] - y[0]) / s,
            0.25 * s,
        ]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [
            0.25 * s,
            (y[0] + x[1]) / s,
            (z[0] + x[2]) / s,
            (y[2] - z[1]) / s,
        ]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [
            (y[0] + x[1]) / s,
            0.25 * s,
            (z[1] + y[2]) / s,
            (z[0] - x[2]) / s,
        ]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [
            (z[0] + x[2]) / s,
            (z[1] + y[2]) / s,
            0.25 * s,
            (x[1] - y[0]) / s,
        ]
    };
    let n = q.iter().map(|c| c * c).sum::<f32>().sqrt();
    q.map(|c| c / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intrinsics() -> Intrinsics {
        Intrinsics::from_vertical_fov(640, 480, 60.0)
    }

    #[test]
    fn a_pixel_ray_projects_back_to_its_pixel() {
        let pose = Pose::look_at([1.0, 1.5, 2.0], [0.0, 0.5, -1.0], intrinsics()).expect("pose");
        for pixel in [[0.0, 0.0], [320.0, 240.0], [611.25, 17.5]] {
            let ray = pose.pixel_ray(pixel).expect("ray");
            let at = |t: f64| std::array::from_fn(|i| f64::from(pose.position[i]) + t * ray[i]);
            for t in [0.5, 3.0] {
                let back = pose.project(at(t)).expect("in front");
                assert!((back[0] - pixel[0]).abs() < 1e-4 && (back[1] - pixel[1]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn look_at_projects_target_to_principal_point() {
        let pose = Pose::look_at([1.0, 1.5, 2.0], [0.0, 0.5, -1.0], intrinsics()).expect("pose");
        let p = pose.project([0.0, 0.5, -1.0]).expect("in front");
        assert!(
            (p[0] - 320.0).abs() < 1e-3 && (p[1] - 240.0).abs() < 1e-3,
            "{p:?}"
        );
        // A point above the target appears above the centre (smaller row).
        let above = pose.project([0.0, 0.8, -1.0]).expect("in front");
        assert!(above[1] < 240.0);
    }

    #[test]
    fn identity_pose_follows_design_formula() {
        let k = intrinsics();
        let pose = Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            intrinsics: k,
            lens: Lens::Pinhole,
        };
        let p = pose.project([0.5, -0.25, -2.0]).expect("in front");
        assert!((p[0] - (f64::from(k.cx) + f64::from(k.fx) * 0.25)).abs() < 1e-6);
        assert!((p[1] - (f64::from(k.cy) + f64::from(k.fy) * 0.125)).abs() < 1e-6);
        assert!(pose.project([0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn validation_refuses_bad_fields_and_renormalises() {
        let good = Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0005],
            intrinsics: intrinsics(),
            lens: Lens::Pinhole,
        };
        let v = good.validated().expect("near-unit is accepted");
        assert!((v.orientation[3] - 1.0).abs() < 1e-7);
        let zero = Pose {
            orientation: [0.0; 4],
            ..good
        };
        assert!(matches!(
            zero.validated(),
            Err(PoseError::NonUnitOrientation(_))
        ));
        let nan = Pose {
            position: [f32::NAN, 0.0, 0.0],
            ..good
        };
        assert_eq!(nan.validated(), Err(PoseError::Position));
        let inf = Pose {
            orientation: [f32::INFINITY, 0.0, 0.0, 1.0],
            ..good
        };
        assert_eq!(inf.validated(), Err(PoseError::NonFiniteOrientation));
        let mut k = intrinsics();
        k.fx = 0.0;
        assert_eq!(
            Pose {
                intrinsics: k,
                ..good
            }
            .validated(),
            Err(PoseError::Focal)
        );
        k = intrinsics();
        k.cy = f32::NAN;
        assert_eq!(
            Pose {
                intrinsics: k,
                ..good
            }
            .validated(),
            Err(PoseError::Principal)
        );
    }

    fn fisheye_pose(lens: Lens) -> Pose {
        let k = Intrinsics {
            fx: 300.0,
            fy: 302.0,
            cx: 640.5,
            cy: 480.25,
        };
        let pose = Pose::look_at([1.0, 1.5, 2.0], [0.0, 0.5, -1.0], k).expect("pose");
        Pose { lens, ..pose }
    }

    const KB: Lens = Lens::KannalaBrandt {
        fov_degrees: 200.0,
        k: [-0.02, 0.003, -0.0005, 0.00002],
    };

    #[test]
    fn a_fisheye_pose_projects_through_its_model_and_back() {
        for lens in [Lens::Equidistant { fov_degrees: 185.0 }, KB] {
            let pose = fisheye_pose(lens);
            let camera = pose.fisheye().expect("valid").expect("fisheye");
            for pixel in [[640.5, 480.25], [900.0, 300.0], [300.0, 650.0]] {
                let ray = pose.pixel_ray(pixel).expect("in the image circle");
                let world = std::array::from_fn(|i| f64::from(pose.position[i]) + 2.0 * ray[i]);
                let back = pose.project(world).expect("in the field of view");
                assert!(
                    (back[0] - pixel[0]).abs() < 1e-6 && (back[1] - pixel[1]).abs() < 1e-6,
                    "{lens:?} {pixel:?} -> {back:?}"
                );
                // The same pixel the fisheye model gives the camera-frame direction.
                let [x, y, z, w] = pose.orientation;
                let inverse = Pose {
                    orientation: [-x, -y, -z, w],
                    ..pose
                };
                let direction = inverse.rotate_to_world(ray);
                let model = camera.project(direction).expect("in the field of view");
                assert!((model[0] - back[0]).hypot(model[1] - back[1]) < 1e-9);
            }
            // Behind the camera is imaged by a lens wider than 180 degrees, never by a pinhole.
            let behind = pose.rotate_to_world([0.0, -0.02, 1.0]);
            let world = std::array::from_fn(|i| f64::from(pose.position[i]) + behind[i]);
            assert!(pose.project(world).is_none());
            let wide = std::array::from_fn(|i| {
                f64::from(pose.position[i]) + pose.rotate_to_world([1.0, 0.0, 0.02])[i]
            });
            assert!(pose.project(wide).is_some(), "{lens:?}");
            assert!(fisheye_pose(Lens::Pinhole).project(wide).is_none());
        }
    }

    #[test]
    fn an_equidistant_lens_with_unequal_focals_is_kannala_brandt_with_zero_k() {
        let lens = Lens::Equidistant { fov_degrees: 185.0 };
        let camera = fisheye_pose(lens)
            .fisheye()
            .expect("valid")
            .expect("fisheye");
        assert_eq!(
            camera.model(),
            FisheyeModel::KannalaBrandt {
                fx: 300.0,
                fy: 302.0,
                cx: 640.5,
                cy: 480.25,
                k: [0.0; 4]
            }
        );
        let mut equal = fisheye_pose(lens);
        equal.intrinsics.fy = 300.0;
        let camera = equal.fisheye().expect("valid").expect("fisheye");
        assert!(matches!(camera.model(), FisheyeModel::Equidistant { .. }));
        assert_eq!(fisheye_pose(Lens::Pinhole).fisheye(), Ok(None));
    }

    #[test]
    fn validation_refuses_bad_lenses_by_name() {
        let refused = |lens: Lens| {
            fisheye_pose(lens)
                .validated()
                .expect_err("refused")
                .to_string()
        };
        for fov_degrees in [f32::NAN, f32::INFINITY, 0.0, -1.0, 360.0] {
            let message = refused(Lens::Equidistant { fov_degrees });
            assert!(
                message.starts_with("lens: fisheye field of view"),
                "{message}"
            );
        }
        let message = refused(Lens::KannalaBrandt {
            fov_degrees: 200.0,
            k: [0.0, f32::NAN, 0.0, 0.0],
        });
        assert!(message.contains("parameter k2 must be finite"), "{message}");
        let message = refused(Lens::KannalaBrandt {
            fov_degrees: 200.0,
            k: [-0.3, 0.0, 0.0, 0.0],
        });
        assert!(message.contains("has no inverse"), "{message}");
        let valid = fisheye_pose(KB).validated().expect("valid");
        assert_eq!(valid.lens, KB);
    }
}
