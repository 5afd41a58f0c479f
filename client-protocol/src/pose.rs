//! Camera poses: where a frame was captured from and how its pinhole camera maps to pixels.
//!
//! Conventions (shared with the renderer and `PROTOCOL.md`): world is right-handed, metres, +y up;
//! the camera looks along -z of its own frame with +x right and +y up. `orientation` is a unit
//! quaternion (x, y, z, w) that takes camera-frame vectors to world vectors. Intrinsics are in
//! pixels of the frame they describe; pixel column `i` spans `[i, i + 1)` so its centre is at
//! `u = i + 0.5`. A camera-frame point (x, y, z) with z < 0 lands at
//! `u = cx + fx * x / -z`, `v = cy - fy * y / -z` (row 0 is the top).

use serde::{Deserialize, Serialize};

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

/// Where a frame was captured from: camera position, orientation (camera to world) and
/// intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Camera centre in world coordinates, metres.
    pub position: [f32; 3],
    /// Unit quaternion (x, y, z, w) taking camera-frame vectors to world vectors.
    pub orientation: [f32; 4],
    pub intrinsics: Intrinsics,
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
        let mut pose = *self;
        for q in &mut pose.orientation {
            *q = (f64::from(*q) / norm) as f32;
        }
        Ok(pose)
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
    /// `None` for intrinsics with a zero focal length.
    pub fn pixel_ray(&self, pixel: [f64; 2]) -> Option<[f64; 3]> {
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

    /// Projects a world point to pixel coordinates (f64 reference). `None` behind the camera.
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
}
