//! Where a synthetic camera is: a circular orbit at constant height around a point it always
//! looks at, as a visitor walking around the middle of the dome would. Scripts and load tests
//! build their own orbits from the public fields; [`SyntheticPath::random`] draws a typical one.

use rand::Rng;

use super::ORBIT_TARGET;
use crate::pose::{Intrinsics, Pose};

/// A circular orbit at constant height, always looking at `target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticPath {
    /// The world point the camera looks at and circles around (in x and z).
    pub target: [f32; 3],
    /// Horizontal distance from `target`, metres. Must be positive.
    pub radius: f32,
    /// World y of the camera, metres.
    pub eye_height: f32,
    /// Radians per second, counter-clockwise seen from above.
    pub angular_speed: f32,
    /// Angle at t = 0, radians; 0 puts the camera on the +z side of the target.
    pub phase: f32,
}

impl SyntheticPath {
    /// Radius 2.2..3.0 m, eye height 1.2..1.7 m, 0.1..0.3 rad/s, any phase, around
    /// [`ORBIT_TARGET`].
    pub fn random(rng: &mut impl Rng) -> Self {
        Self {
            target: ORBIT_TARGET,
            radius: rng.random_range(2.2..3.0),
            eye_height: rng.random_range(1.2..1.7),
            angular_speed: rng.random_range(0.1..0.3),
            phase: rng.random_range(0.0..std::f32::consts::TAU),
        }
    }

    /// Camera centre at `t` seconds.
    pub fn position(&self, t: f64) -> [f32; 3] {
        let angle = f64::from(self.phase) + f64::from(self.angular_speed) * t;
        let r = f64::from(self.radius);
        [
            (f64::from(self.target[0]) + r * angle.sin()) as f32,
            self.eye_height,
            (f64::from(self.target[2]) + r * angle.cos()) as f32,
        ]
    }

    /// The pose at `t` seconds. A degenerate path (radius zero, or not finite) gets the
    /// identity orientation rather than a panic; such a pose may then fail validation.
    pub fn pose(&self, t: f64, intrinsics: Intrinsics) -> Pose {
        let position = self.position(t);
        Pose::look_at(position, self.target, intrinsics).unwrap_or(Pose {
            position,
            orientation: [0.0, 0.0, 0.0, 1.0],
            intrinsics,
            lens: crate::pose::Lens::Pinhole,
        })
    }
}
