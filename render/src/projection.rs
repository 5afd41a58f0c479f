//! From a [`Pose`] to the clip-from-world matrix the mesh pass uses, composed in f64.
//!
//! The projection is the DESIGN.md pinhole with reversed-Z and an infinite far plane. For a
//! camera-frame point (x, y, z), z < 0: `w_c = -z`,
//! `x_c = (2 fx / W) x + (1 - 2 cx / W) z`, `y_c = (2 fy / H) y + (2 cy / H - 1) z`,
//! `z_c = NEAR_PLANE_M`. So NDC x = 2u / W - 1 and y = 1 - 2v / H with u, v the DESIGN pixel
//! coordinates (row 0 at the top, pixel centres at i + 0.5, as wgpu rasterises), and depth is
//! `NEAR_PLANE_M / -z`: 1 at the near plane, falling toward 0 at infinity. Reversed-Z puts f32's
//! dense values near 0 where perspective squeezes distant depths, so precision is nearly even
//! across the dome; the pass clears depth to 0 and keeps fragments that compare Greater.

use glam::{DMat4, DQuat, DVec3, DVec4};
use mrdome_protocol::Pose;

/// Distance of the near clipping plane in metres. Geometry closer to the camera than this is
/// clipped, which is what a camera inside an object sees: the inside of the object beyond 1 cm.
pub const NEAR_PLANE_M: f64 = 0.01;

/// Camera-from-world (view) matrix of a pose whose quaternion is unit.
pub fn camera_from_world(pose: &Pose) -> DMat4 {
    let rotation = DQuat::from_array(pose.orientation.map(f64::from));
    let position = DVec3::from(pose.position.map(f64::from));
    // The inverse of a rigid transform: rotate by the conjugate, translate by -R^T p.
    let inverse = rotation.conjugate();
    DMat4::from_rotation_translation(inverse, -(inverse * position))
}

/// Clip-from-camera matrix for a `width` x `height` frame with the pose's intrinsics.
pub fn clip_from_camera(pose: &Pose, width: u32, height: u32) -> DMat4 {
    let k = pose.intrinsics;
    let (w, h) = (f64::from(width), f64::from(height));
    let (fx, fy, cx, cy) = (
        f64::from(k.fx),
        f64::from(k.fy),
        f64::from(k.cx),
        f64::from(k.cy),
    );
    DMat4::from_cols(
        DVec4::new(2.0 * fx / w, 0.0, 0.0, 0.0),
        DVec4::new(0.0, 2.0 * fy / h, 0.0, 0.0),
        DVec4::new(1.0 - 2.0 * cx / w, 2.0 * cy / h - 1.0, 0.0, -1.0),
        DVec4::new(0.0, 0.0, NEAR_PLANE_M, 0.0),
    )
}

/// Clip-from-world: projection times view, composed in f64 before the one rounding to f32.
pub fn clip_from_world(pose: &Pose, width: u32, height: u32) -> DMat4 {
    clip_from_camera(pose, width, height) * camera_from_world(pose)
}

/// A rectangle of whole pixels: columns `x..x + width`, rows `y..y + height`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl PixelRect {
    pub fn full(width: u32, height: u32) -> Self {
        Self {
            x: 0,
            y: 0,
            width,
            height,
        }
    }

    pub fn is_full(&self, width: u32, height: u32) -> bool {
        *self == Self::full(width, height)
    }
}

/// The pixels a set of world-space boxes can cover in a `width` x `height` frame seen from
/// `pose`: a conservative bound (one pixel of margin), the whole frame where a box reaches the
/// near plane or behind the camera, `None` where nothing is in view.
///
/// The mesh pass is scissored to it and the composite runs only inside it, so the per-pixel
/// GPU work of a frame scales with what the scene draws, not with the frame size.
pub fn screen_bounds<'a>(
    pose: &Pose,
    width: u32,
    height: u32,
    boxes: impl IntoIterator<Item = &'a mrdome_model::scene::Aabb>,
) -> Option<PixelRect> {
    let view = camera_from_world(pose);
    let k = pose.intrinsics;
    let (fx, fy, cx, cy) = (
        f64::from(k.fx),
        f64::from(k.fy),
        f64::from(k.cx),
        f64::from(k.cy),
    );
    let (w, h) = (f64::from(width), f64::from(height));
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for b in boxes {
        let corners: Vec<DVec3> = (0..8)
            .map(|corner: u32| {
                let pick = |axis: u32| {
                    let i = axis as usize;
                    if corner >> axis & 1 == 0 {
                        b.min[i]
                    } else {
                        b.max[i]
                    }
                };
                view.transform_point3(DVec3::new(pick(0), pick(1), pick(2)))
            })
            .collect();
        let in_front = corners.iter().filter(|c| c.z <= -NEAR_PLANE_M).count();
        match in_front {
            // Wholly behind the near plane: clipped away, nothing drawn.
            0 => continue,
            // Perspective division is not monotonic across the camera plane.
            1..=7 => return Some(PixelRect::full(width, height)),
            _ => {}
        }
        for c in corners {
            let (u, v) = (cx + fx * c.x / -c.z, cy - fy * c.y / -c.z);
            lo = [lo[0].min(u), lo[1].min(v)];
            hi = [hi[0].max(u), hi[1].max(v)];
        }
    }
    let x0 = (lo[0].floor() - 1.0).clamp(0.0, w);
    let y0 = (lo[1].floor() - 1.0).clamp(0.0, h);
    let x1 = (hi[0].ceil() + 1.0).clamp(0.0, w);
    let y1 = (hi[1].ceil() + 1.0).clamp(0.0, h);
    (x1 > x0 && y1 > y0).then_some(PixelRect {
        x: x0 as u32,
        y: y0 as u32,
        width: (x1 - x0) as u32,
        height: (y1 - y0) as u32,
    })
}

/// The rotations (x, y, z, w) of the six faces of a cube of cameras, in the order +x, -x, +y,
/// -y, +z, -z of the direction each looks along: each turns the camera's -z onto the face's
/// axis (up and down about x, the rest about y).
pub const CUBE_ROTATIONS: [[f64; 4]; 6] = {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    [
        [0.0, -h, 0.0, h],
        [0.0, h, 0.0, h],
        [h, 0.0, 0.0, h],
        [-h, 0.0, 0.0, h],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
};

/// The six faces of a cube of 90-degree pinhole cameras at `eye`, each `size` pixels square,
/// in the order +x, -x, +y, -y, +z, -z of the direction each looks along: one view of six
/// cameras for [`Renderer::render_view`](super::Renderer::render_view).
pub fn cube_faces(eye: [f32; 3], size: u32) -> [Pose; 6] {
    CUBE_ROTATIONS.map(|rotation| Pose {
        position: eye,
        orientation: rotation.map(|c| c as f32),
        intrinsics: mrdome_protocol::Intrinsics::from_vertical_fov(size, size, 90.0),
        lens: mrdome_protocol::Lens::Pinhole,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mrdome_protocol::Intrinsics;

    /// Pixel coordinates of a clip-space point, as wgpu's viewport transform computes them.
    fn pixel(clip: DVec4, width: u32, height: u32) -> [f64; 2] {
        let ndc = clip.truncate() / clip.w;
        [
            (ndc.x + 1.0) * 0.5 * f64::from(width),
            (1.0 - ndc.y) * 0.5 * f64::from(height),
        ]
    }

    #[test]
    fn screen_bounds_hold_every_projected_corner() {
        use mrdome_model::scene::Aabb;
        let k = Intrinsics {
            fx: 300.0,
            fy: 310.0,
            cx: 150.0,
            cy: 100.0,
        };
        let pose = Pose::look_at([0.5, 1.0, 3.0], [0.0, 0.4, 0.0], k).expect("pose");
        let b = Aabb {
            min: [-0.3, 0.0, -0.3],
            max: [0.3, 0.8, 0.3],
        };
        let r = screen_bounds(&pose, 320, 240, [&b]).expect("in view");
        for corner in 0..8 {
            let pick = |axis: usize| {
                if corner >> axis & 1 == 0 {
                    b.min[axis]
                } else {
                    b.max[axis]
                }
            };
            let [u, v] = pose.project([pick(0), pick(1), pick(2)]).expect("in front");
            assert!(
                u >= f64::from(r.x) && u <= f64::from(r.x + r.width),
                "{u} {r:?}"
            );
            assert!(
                v >= f64::from(r.y) && v <= f64::from(r.y + r.height),
                "{v} {r:?}"
            );
        }
        assert!(!r.is_full(320, 240));
        // Behind the camera: nothing to draw.
        let behind = Aabb {
            min: [-0.1, 0.9, 3.5],
            max: [0.1, 1.1, 3.7],
        };
        assert_eq!(screen_bounds(&pose, 320, 240, [&behind]), None);
        // Straddling the camera plane: the whole frame, conservatively.
        let around = Aabb {
            min: [0.0, 0.5, 2.5],
            max: [1.0, 1.5, 3.5],
        };
        assert_eq!(
            screen_bounds(&pose, 320, 240, [&around]),
            Some(PixelRect::full(320, 240))
        );
        assert_eq!(screen_bounds(&pose, 320, 240, []), None);
    }

    #[test]
    fn matches_pose_project_for_off_centre_intrinsics() {
        let intrinsics = Intrinsics {
            fx: 500.0,
            fy: 520.0,
            cx: 301.5,
            cy: 260.25,
        };
        let pose =
            Pose::look_at([1.2, 1.5, 2.4], [-0.1, 0.4, 0.2], intrinsics).expect("valid pose");
        let m = clip_from_world(&pose, 641, 479);
        for world in [
            [0.0, 0.35, 0.0],
            [0.4, 0.9, -0.3],
            [-0.5, 0.0, 0.6],
            [2.0, 3.0, -4.0],
        ] {
            let clip = m * DVec4::new(world[0], world[1], world[2], 1.0);
            let expected = pose.project(world).expect("in front of the camera");
            let got = pixel(clip, 641, 479);
            // Both sides are f64; they differ only in how they treat the f32 quaternion's rounding.
            assert!(
                (got[0] - expected[0]).abs() < 1e-5 && (got[1] - expected[1]).abs() < 1e-5,
                "{world:?}: {got:?} vs {expected:?}"
            );
            let depth = clip.z / clip.w;
            assert!(depth > 0.0 && depth < 1.0, "reversed-Z depth {depth}");
        }
    }

    #[test]
    fn depth_is_one_at_near_plane_and_falls_with_distance() {
        let pose = Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            intrinsics: Intrinsics::from_vertical_fov(64, 48, 60.0),
            lens: mrdome_protocol::Lens::Pinhole,
        };
        let m = clip_from_world(&pose, 64, 48);
        let depth = |z: f64| {
            let c = m * DVec4::new(0.0, 0.0, z, 1.0);
            c.z / c.w
        };
        assert!((depth(-NEAR_PLANE_M) - 1.0).abs() < 1e-12);
        assert!(
            depth(-1.0) > depth(-10.0) && depth(-10.0) > depth(-1000.0) && depth(-1000.0) > 0.0
        );
        // Behind the camera w is negative: clipped, never drawn.
        let behind = m * DVec4::new(0.0, 0.0, 1.0, 1.0);
        assert!(behind.w < 0.0);
    }
}
