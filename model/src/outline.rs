//! Real surfaces traced by hand, as the seed paper captures them: an operator traces a surface's
//! outline as points in one camera frame, the points are lifted from the screen to the
//! surface's plane by ray intersection, the outline is cleaned and triangulated, and the result
//! is the surface's polygon record (a phantom's geometry).
//!
//! - [`PlaneFrame`]: a plane and the axes of its own space, whose +y is the plane's normal, as
//!   WebXR's `XRPlane.planeSpace` and ARCore's plane pose define it.
//! - [`lift`]: each screen point's ray met with the plane. Rays more than
//!   [`MAX_INCIDENCE_DEGREES`] from the plane's normal, or meeting it behind the camera, are
//!   refused. Each point carries how far it moves on the plane per pixel it was traced off by:
//!   `D delta / cos^2(theta)`, with D the camera's distance from the plane, delta the angle one
//!   pixel spans at that point of the image, and theta the ray's angle from the normal.
//! - [`Outline::clean`]: near-duplicate points ([`MERGE_DISTANCE_M`]) and collinear runs merged,
//!   the winding made counter-clockwise seen from the normal's side, and a self-intersecting
//!   outline refused with the two segments that cross (by the indices of the points given).
//! - [`Outline::triangulate`]: ear clipping (the `earcut` crate) into triangles wound as the
//!   outline, none of zero area, whose areas add up to the outline's.
//! - [`capture`]: all of these, and the [`PlaneRecord`] that names the surface, its kind and its
//!   revision, shaped like WebXR's and ARCore's planes so that clients already know it.
//!
//! Everything here is f64 and has no GPU twin: a capture happens once per surface.

use glam::{DMat3, DQuat, DVec2, DVec3};
use mrdome_protocol::Pose;

/// The largest area a captured polygon may cover, square metres: a room's floor, not a stadium.
pub const MAX_POLYGON_AREA_M2: f64 = 100.0;
/// The largest angle between a traced point's ray and the plane's normal. At 75 degrees one
/// pixel of tracing error already moves the point 15 times as far as it would straight on.
pub const MAX_INCIDENCE_DEGREES: f64 = 75.0;
/// Outline points closer than this on the plane (metres) are one point.
pub const MERGE_DISTANCE_M: f64 = 1e-3;
/// Three points whose turn has a sine below this are collinear: the middle one goes. Small
/// enough that merging changes a traced area by far less than its tracing error.
pub const COLLINEAR_SINE: f64 = 1e-9;

/// Why an outline or its plane was refused; the index is the point's in what was given.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OutlineError {
    #[error("the plane's normal must be finite and non-zero, got {0:?}")]
    BadNormal([f64; 3]),
    #[error("the plane's point must be finite, got {0:?}")]
    BadPlanePoint([f64; 3]),
    #[error("point {index} is not finite")]
    NotFinite { index: usize },
    #[error("point {index} has no ray: it lies outside the camera's image")]
    NoRay { index: usize },
    #[error("point {index}'s ray meets the plane behind the camera, or never")]
    Behind { index: usize },
    #[error(
        "point {index}'s ray meets the plane {degrees:.1} degrees from its normal \
         (at most {MAX_INCIDENCE_DEGREES}): too grazing to trace"
    )]
    Grazing { index: usize, degrees: f64 },
    #[error("an outline needs at least 3 distinct points that are not all on one line, got {0}")]
    TooFewPoints(usize),
    #[error("an outline has at most {MAX_OUTLINE_POINTS} points, got {0}")]
    TooManyPoints(usize),
    #[error(
        "the outline crosses itself: the segment from point {first} and the segment from point \
         {second} intersect"
    )]
    SelfIntersecting { first: usize, second: usize },
    #[error("the outline covers {area_m2:.1} square metres, more than {MAX_POLYGON_AREA_M2}")]
    TooLarge { area_m2: f64 },
    #[error(
        "the outline could not be cut into triangles: they cover {covered} of its {area} square \
         metres (it is too thin somewhere)"
    )]
    NotTriangulated { covered: f64, area: f64 },
}

/// A plane and its own space: `origin` on it, unit `x` and `z` along it, unit `y` its normal,
/// a right-handed frame (`z = x cross y`). Plane coordinates `(x, z)` are a point's along `x`
/// and `z` from `origin`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFrame {
    pub origin: DVec3,
    pub x: DVec3,
    pub y: DVec3,
    pub z: DVec3,
}

impl PlaneFrame {
    /// The plane through `point` with normal `normal` (any length). Its x axis is the world's x
    /// laid onto the plane, or the world's -z where the normal is within about 25 degrees of x:
    /// a horizontal plane's coordinates are then the world's x and z.
    ///
    /// # Errors
    /// A zero or non-finite normal, or a non-finite point.
    pub fn new(point: [f64; 3], normal: [f64; 3]) -> Result<Self, OutlineError> {
        let n = DVec3::from_array(normal);
        if !n.is_finite() || n.length_squared() == 0.0 {
            return Err(OutlineError::BadNormal(normal));
        }
        let origin = DVec3::from_array(point);
        if !origin.is_finite() {
            return Err(OutlineError::BadPlanePoint(point));
        }
        let y = n.normalize();
        let along = if y.x.abs() < 0.9 {
            DVec3::X
        } else {
            DVec3::NEG_Z
        };
        let x = (along - along.dot(y) * y).normalize();
        Ok(Self {
            origin,
            x,
            y,
            z: x.cross(y),
        })
    }

    /// The plane space's rotation as a unit quaternion `[x, y, z, w]`: it turns the plane's
    /// axes from the world's.
    pub fn orientation(&self) -> [f64; 4] {
        DQuat::from_mat3(&DMat3::from_cols(self.x, self.y, self.z))
            .normalize()
            .to_array()
    }

    /// A world point's plane coordinates `(x, z)` (its height over the plane dropped).
    pub fn to_plane(&self, world: DVec3) -> DVec2 {
        let d = world - self.origin;
        DVec2::new(d.dot(self.x), d.dot(self.z))
    }

    /// The world point at plane coordinates `(x, z)`.
    pub fn to_world(&self, plane: DVec2) -> DVec3 {
        self.origin + plane.x * self.x + plane.y * self.z
    }
}

/// One traced point on its plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lifted {
    pub world: DVec3,
    /// Plane coordinates `(x, z)`.
    pub plane: DVec2,
    /// The angle between its ray and the plane's normal, degrees.
    pub incidence_degrees: f64,
    /// How far the point moves on the plane per pixel its screen point moves: the error a
    /// tracing error of one pixel gives, `D delta / cos^2(theta)`.
    pub metres_per_pixel: f64,
}

/// Lifts screen points (pixels of `pose`'s image) to `plane` along their camera rays.
///
/// # Errors
/// The first point that is not finite, has no ray, meets the plane behind the camera, or meets
/// it more than [`MAX_INCIDENCE_DEGREES`] from its normal.
pub fn lift(
    pose: &Pose,
    pixels: &[[f64; 2]],
    plane: &PlaneFrame,
) -> Result<Vec<Lifted>, OutlineError> {
    let eye = DVec3::from_array(pose.position.map(f64::from));
    // The camera's distance from the plane, the same for every point.
    let distance = (eye - plane.origin).dot(plane.y).abs();
    let cos_limit = MAX_INCIDENCE_DEGREES.to_radians().cos();
    pixels
        .iter()
        .enumerate()
        .map(|(index, &pixel)| {
            if !pixel.iter().all(|v| v.is_finite()) {
                return Err(OutlineError::NotFinite { index });
            }
            let ray = |p: [f64; 2]| pose.pixel_ray(p).map(DVec3::from_array);
            let dir = ray(pixel).ok_or(OutlineError::NoRay { index })?;
            let facing = dir.dot(plane.y);
            let t = (plane.origin - eye).dot(plane.y) / facing;
            if !(t > 0.0 && t.is_finite()) {
                return Err(OutlineError::Behind { index });
            }
            let cos = facing.abs();
            let incidence_degrees = cos.clamp(0.0, 1.0).acos().to_degrees();
            if cos < cos_limit {
                return Err(OutlineError::Grazing {
                    index,
                    degrees: incidence_degrees,
                });
            }
            let world = eye + t * dir;
            Ok(Lifted {
                world,
                plane: plane.to_plane(world),
                incidence_degrees,
                metres_per_pixel: distance * pixel_angle(&ray, pixel, dir) / (cos * cos),
            })
        })
        .collect()
}

/// The largest angle (radians) one pixel spans about `pixel` along the image's axes, from the
/// rays half a pixel to either side: exact for any lens the pose has.
fn pixel_angle(ray: &impl Fn([f64; 2]) -> Option<DVec3>, pixel: [f64; 2], dir: DVec3) -> f64 {
    let [x, y] = pixel;
    [([x - 0.5, y], [x + 0.5, y]), ([x, y - 0.5], [x, y + 0.5])]
        .iter()
        .map(|&(a, b)| match (ray(a), ray(b)) {
            (Some(a), Some(b)) => a.angle_between(b),
            // At the image circle's rim: twice the half step that exists.
            (Some(a), None) => 2.0 * a.angle_between(dir),
            (None, Some(b)) => 2.0 * b.angle_between(dir),
            (None, None) => 0.0,
        })
        .fold(0.0, f64::max)
}

/// A clean outline in plane coordinates: at least 3 points, no two within
/// [`MERGE_DISTANCE_M`], no three collinear, counter-clockwise seen from the normal's side
/// (+y), not crossing itself. `source[i]` is the index, in what was given, of `points[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Outline {
    pub points: Vec<DVec2>,
    pub source: Vec<usize>,
}

/// Twice the signed area of a polygon in plane coordinates `(x, z)`, positive when it runs
/// counter-clockwise seen from +y: `sum (z_i x_{i+1} - x_i z_{i+1})`. (Seen from +y with x to
/// the right, z points down the page, so the usual formula in (x, z) changes sign.)
fn twice_area(points: &[DVec2]) -> f64 {
    let n = points.len();
    (0..n)
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % n]);
            a.y * b.x - a.x * b.y
        })
        .sum()
}

impl Outline {
    /// Cleans an outline given in plane coordinates (`(x, z)` per point).
    ///
    /// # Errors
    /// Too many points; a non-finite point; fewer than 3 distinct points not all on a line; a
    /// self-intersection, named by its two segments; or an area over [`MAX_POLYGON_AREA_M2`].
    pub fn clean(points: &[[f64; 2]]) -> Result<Self, OutlineError> {
        if points.len() > MAX_OUTLINE_POINTS {
            return Err(OutlineError::TooManyPoints(points.len()));
        }
        if let Some(index) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(OutlineError::NotFinite { index });
        }
        let mut kept: Vec<(DVec2, usize)> = Vec::with_capacity(points.len());
        for (index, p) in points.iter().enumerate() {
            let p = DVec2::from_array(*p);
            if kept
                .last()
                .is_none_or(|(q, _)| q.distance(p) > MERGE_DISTANCE_M)
            {
                kept.push((p, index));
            }
        }
        // The outline is closed: its last point may repeat its first.
        while kept.len() > 1 && kept[0].0.distance(kept[kept.len() - 1].0) <= MERGE_DISTANCE_M {
            kept.pop();
        }
        drop_collinear(&mut kept);
        if kept.len() < 3 {
            return Err(OutlineError::TooFewPoints(kept.len()));
        }
        if let Some((first, second)) = crossing(&kept) {
            return Err(OutlineError::SelfIntersecting { first, second });
        }
        let (mut points, mut source): (Vec<DVec2>, Vec<usize>) = kept.into_iter().unzip();
        let area = twice_area(&points) / 2.0;
        if area.abs() > MAX_POLYGON_AREA_M2 {
            return Err(OutlineError::TooLarge {
                area_m2: area.abs(),
            });
        }
        if area < 0.0 {
            points.reverse();
            source.reverse();
        }
        Ok(Self { points, source })
    }

    /// The outline's area, square metres.
    pub fn area(&self) -> f64 {
        twice_area(&self.points) / 2.0
    }

    /// Triangles of the outline (indices into `points`), counter-clockwise seen from +y as the
    /// outline is, none of zero area, their areas adding up to the outline's.
    ///
    /// # Errors
    /// [`OutlineError::NotTriangulated`] where ear clipping leaves part of the outline
    /// uncovered or makes a triangle of no area (an outline so thin somewhere that f64 cannot
    /// tell its sides apart).
    pub fn triangulate(&self) -> Result<Vec<[u32; 3]>, OutlineError> {
        let mut indices: Vec<u32> = Vec::new();
        earcut::Earcut::new().earcut(self.points.iter().map(|p| [p.x, p.y]), &[], &mut indices);
        let triangles: Vec<[u32; 3]> = indices
            .chunks_exact(3)
            .map(|t| {
                let [a, b, c] = [t[0], t[1], t[2]];
                let abc = [a, b, c].map(|i| self.points[i as usize]);
                if twice_area(&abc) < 0.0 {
                    [a, c, b]
                } else {
                    [a, b, c]
                }
            })
            .collect();
        let areas: Vec<f64> = triangles
            .iter()
            .map(|t| twice_area(&t.map(|i| self.points[i as usize])) / 2.0)
            .collect();
        let (area, covered) = (self.area(), areas.iter().sum::<f64>());
        if areas.iter().any(|a| *a <= 0.0) || (covered - area).abs() > 1e-9 * area {
            return Err(OutlineError::NotTriangulated { covered, area });
        }
        Ok(triangles)
    }
}

/// Removes every point on a straight run between its neighbours (of the closed outline), until
/// none is. A point where the outline turns straight back (a spike) stays: it crosses itself.
fn drop_collinear(points: &mut Vec<(DVec2, usize)>) {
    let mut i = 0;
    let mut unchanged = 0;
    while points.len() >= 3 && unchanged < points.len() {
        let n = points.len();
        let (prev, p, next) = (
            points[(i + n - 1) % n].0,
            points[i % n].0,
            points[(i + 1) % n].0,
        );
        let (u, v) = (p - prev, next - p);
        let sine = u.perp_dot(v) / (u.length() * v.length());
        if sine.abs() <= COLLINEAR_SINE && u.dot(v) > 0.0 {
            points.remove(i % n);
            unchanged = 0;
        } else {
            i = (i + 1) % n;
            unchanged += 1;
        }
    }
}

/// The first two segments of the closed outline that cross or touch, other than neighbours at
/// their shared point, as the indices of their first points in what was given.
fn crossing(points: &[(DVec2, usize)]) -> Option<(usize, usize)> {
    let n = points.len();
    let segment = |i: usize| (points[i].0, points[(i + 1) % n].0);
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = segment(i);
            let (c, d) = segment(j);
            let neighbours = j == i + 1 || (i == 0 && j == n - 1);
            let meet = if neighbours {
                // Neighbours share a point; they cross only by folding back over each other.
                folds_back(a, b, c, d, j == i + 1)
            } else {
                segments_meet(a, b, c, d)
            };
            if meet {
                return Some((points[i].1, points[j].1));
            }
        }
    }
    None
}

/// Whether neighbouring segments (a, b) and (c, d), sharing b = c (`shared_bc`) or a = d,
/// overlap along a line: a spike.
fn folds_back(a: DVec2, b: DVec2, c: DVec2, d: DVec2, shared_bc: bool) -> bool {
    let (corner, u, v) = if shared_bc { (b, a, d) } else { (a, b, c) };
    let (u, v) = (u - corner, v - corner);
    let sine = u.perp_dot(v) / (u.length() * v.length());
    sine.abs() <= COLLINEAR_SINE && u.dot(v) > 0.0
}

/// Whether closed segments (a, b) and (c, d) share a point.
fn segments_meet(a: DVec2, b: DVec2, c: DVec2, d: DVec2) -> bool {
    let orient = |p: DVec2, q: DVec2, r: DVec2| (q - p).perp_dot(r - p);
    let on = |p: DVec2, q: DVec2, r: DVec2| {
        r.x >= p.x.min(q.x) && r.x <= p.x.max(q.x) && r.y >= p.y.min(q.y) && r.y <= p.y.max(q.y)
    };
    let (d1, d2) = (orient(c, d, a), orient(c, d, b));
    let (d3, d4) = (orient(a, b, c), orient(a, b, d));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on(c, d, a))
        || (d2 == 0.0 && on(c, d, b))
        || (d3 == 0.0 && on(a, b, c))
        || (d4 == 0.0 && on(a, b, d))
}

pub use mrdome_protocol::surfaces::{
    MAX_OUTLINE_POINTS, PhantomKind, PlaneOrientation, PlanePose, SurfaceRecord as PlaneRecord,
};

/// A record's polygon in the world: each point of its plane space turned and moved by its
/// pose.
pub fn world_polygon(record: &PlaneRecord) -> Vec<[f64; 3]> {
    let [x, y, z, w] = record.pose.orientation;
    let rotation = DQuat::from_xyzw(x, y, z, w);
    let origin = DVec3::from_array(record.pose.position);
    record
        .polygon
        .iter()
        .map(|p| (origin + rotation * DVec3::from_array(*p)).to_array())
        .collect()
}

/// What names a captured surface: its id, kind and revision.
#[derive(Debug, Clone, PartialEq)]
pub struct Naming {
    pub id: String,
    pub kind: PhantomKind,
    pub revision: u64,
}

/// A surface traced as screen points of `pose`'s image on `plane`: lifted, cleaned and
/// triangulated into its record. The plane space's origin is the outline's first clean point.
///
/// # Errors
/// Any [`OutlineError`] of lifting or cleaning.
pub fn capture(
    naming: Naming,
    pose: &Pose,
    pixels: &[[f64; 2]],
    plane: &PlaneFrame,
) -> Result<PlaneRecord, OutlineError> {
    if pixels.len() > MAX_OUTLINE_POINTS {
        return Err(OutlineError::TooManyPoints(pixels.len()));
    }
    let lifted = lift(pose, pixels, plane)?;
    let outline = Outline::clean(
        &lifted
            .iter()
            .map(|l| l.plane.to_array())
            .collect::<Vec<_>>(),
    )?;
    let origin = plane.to_world(outline.points[0]);
    let frame = PlaneFrame { origin, ..*plane };
    let polygon = outline
        .points
        .iter()
        .map(|p| {
            let q = *p - outline.points[0];
            [q.x, 0.0, q.y]
        })
        .collect();
    Ok(PlaneRecord {
        id: naming.id,
        kind: naming.kind,
        orientation: PlaneOrientation::of(plane.y.to_array()),
        pose: PlanePose {
            position: origin.to_array(),
            orientation: frame.orientation(),
        },
        polygon,
        triangles: outline.triangulate()?,
        area: outline.area(),
        metres_per_pixel: outline
            .source
            .iter()
            .map(|&i| lifted[i].metres_per_pixel)
            .fold(0.0, f64::max),
        revision: naming.revision,
    })
}

#[cfg(test)]
mod tests;
