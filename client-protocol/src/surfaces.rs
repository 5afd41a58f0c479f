//! Real surfaces as the wire carries them: a surface traced on a camera frame
//! ([`TracedSurface`], the `trace_surface` message) and the surface's record the server
//! answers with ([`SurfaceRecord`], the `surface` message), shaped like WebXR's `XRPlane` and
//! ARCore's `Plane` so that clients already know it. The server's model of them is
//! `mrdome_model::outline`.

use serde::{Deserialize, Serialize};

use crate::error::{ErrorCode, ProtocolError};
use crate::pose::Pose;

/// The most points a traced outline may have.
pub const MAX_OUTLINE_POINTS: usize = 4096;
/// The longest surface id, bytes.
pub const MAX_SURFACE_ID_BYTES: usize = 64;

/// What a real surface is, for the people who edit the scene and for what may stand on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PhantomKind {
    Floor,
    Table,
    Wall,
    Prop,
}

/// How a plane lies, as WebXR's `XRPlane.orientation` says it (and "other" for a slope).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlaneOrientation {
    Horizontal,
    Vertical,
    Other,
}

impl PlaneOrientation {
    /// Within 10 degrees of up or down: horizontal; within 10 degrees of level: vertical.
    /// `normal` need not be of unit length.
    pub fn of(normal: [f64; 3]) -> Self {
        let length = normal.iter().map(|v| v * v).sum::<f64>().sqrt();
        let up = (normal[1] / length).abs();
        if up >= 10f64.to_radians().cos() {
            Self::Horizontal
        } else if up <= 10f64.to_radians().sin() {
            Self::Vertical
        } else {
            Self::Other
        }
    }
}

/// A plane's pose: its space's origin and rotation `[x, y, z, w]` (its +y the normal).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanePose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

/// A captured surface: the pose of its plane space, and its polygon in that space (`[x, 0, z]`
/// per point, counter-clockwise seen from +y, as WebXR gives `polygon`), with the polygon's
/// triangles. `revision` is the session's shared state's revision that holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceRecord {
    pub id: String,
    pub kind: PhantomKind,
    pub orientation: PlaneOrientation,
    pub pose: PlanePose,
    pub polygon: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Square metres.
    pub area: f64,
    /// The largest error on the plane, metres, that one pixel of tracing error gives any of its
    /// points.
    pub metres_per_pixel: f64,
    pub revision: u64,
}

/// The plane a traced outline lies on: a marker seen in the frame (`marker`), or a point on
/// it and its normal (`point`, `normal`, world metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TracedPlane {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 3]>,
}

/// A real surface traced on one camera frame: its id and kind (`prop` unless given), the
/// camera's pose for that frame, the outline's points in its pixels, and its plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TracedSurface {
    pub id: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<PhantomKind>,
    pub pose: Pose,
    pub points: Vec<[f64; 2]>,
    pub plane: TracedPlane,
}

fn bad(message: String) -> ProtocolError {
    ProtocolError::new(ErrorCode::BadMessage, message)
}

impl TracedSurface {
    /// The checks that need no scene: an id, a valid pose, at most [`MAX_OUTLINE_POINTS`]
    /// finite points, and a plane given one way, finite (its normal not zero).
    ///
    /// # Errors
    /// `bad_message` naming what is wrong.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        if self.id.is_empty() || self.id.len() > MAX_SURFACE_ID_BYTES {
            return Err(bad(format!(
                "trace_surface: id must be 1 to {MAX_SURFACE_ID_BYTES} bytes"
            )));
        }
        self.pose
            .validated()
            .map_err(|e| bad(format!("trace_surface: pose: {e}")))?;
        if self.points.len() > MAX_OUTLINE_POINTS {
            return Err(bad(format!(
                "trace_surface: at most {MAX_OUTLINE_POINTS} points, got {}",
                self.points.len()
            )));
        }
        if let Some(i) = self
            .points
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(bad(format!("trace_surface: points[{i}] is not finite")));
        }
        let plane = &self.plane;
        match (plane.marker, plane.point, plane.normal) {
            (Some(_), None, None) => Ok(()),
            (None, Some(point), Some(normal)) => {
                let finite = point.iter().chain(&normal).all(|v| v.is_finite());
                if !finite || normal.iter().all(|v| *v == 0.0) {
                    Err(bad(
                        "trace_surface: the plane's point and normal must be finite, the normal not zero"
                            .into(),
                    ))
                } else {
                    Ok(())
                }
            }
            _ => Err(bad(
                "trace_surface: the plane is a marker id alone, or a point and a normal".into(),
            )),
        }
    }
}
