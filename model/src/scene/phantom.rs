//! Phantoms: proxy geometry of real surfaces, of three shapes.
//!
//! - `quad`: a horizontal rectangle facing +y (a table top, the floor), `subdivisions` cells a
//!   side.
//! - `polygon`: a planar polygon in any orientation, as a capture gives it
//!   ([`crate::outline::PlaneRecord`]): its plane's pose (+y the normal) and its points in plane
//!   coordinates (`[x, 0, z]`), cleaned and triangulated as a traced outline is.
//! - `box`: a box standing upright, turned about the vertical by `yaw_degrees`: a crate, a
//!   plinth, the sides a fire lights.
//!
//! Each is drawn as a tessellated mesh ([`Phantom::mesh`]) with a normal per vertex, so that the
//! environment's shadow (per vertex) interpolates across it and the direct lights (per
//! fragment) light every face as it faces them. Its coarse triangles ([`Phantom::triangles`])
//! are what rays meet: the reference region of the colour transfer, on the CPU and the GPU.

use glam::{DQuat, DVec2, DVec3};

use super::Aabb;
use crate::outline::{Outline, PhantomKind, PlanePose};

/// A real surface's albedo unless the scene estimates it: a mid grey.
pub(super) const DEFAULT_PHANTOM_ALBEDO: f32 = 0.5;
/// Cells along each side of a phantom quad unless the scene says otherwise.
pub(super) const DEFAULT_PHANTOM_SUBDIVISIONS: u32 = 32;
/// Cells along each side of a phantom quad at most.
pub(super) const MAX_PHANTOM_SUBDIVISIONS: u32 = 256;
/// The cell a polygon's and a box's tessellation aims at, metres: a 1.6 m table's 32 cells.
pub const PHANTOM_CELL_M: f64 = 0.05;
/// Cells along a box's edge or a polygon triangle's at most.
const MAX_SHAPE_CELLS: u32 = 32;
/// Small triangles a polygon is tessellated into at most.
const MAX_POLYGON_TRIANGLES: usize = 8192;
/// A box's largest side, metres, and a quad's.
pub(super) const MAX_PHANTOM_EXTENT_M: f32 = 100.0;

/// A phantom as a scene file gives it, and as an operator edits it: its id, kind (`prop`
/// unless given), exactly one shape, and its albedo (a mid grey unless given).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhantomSpec {
    pub id: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<PhantomKind>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quad: Option<QuadSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<PolygonSpec>,
    #[serde(default, rename = "box", skip_serializing_if = "Option::is_none")]
    pub cuboid: Option<BoxSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub albedo: Option<[f32; 3]>,
}

impl PhantomSpec {
    /// The same phantom with every default spelled out (its kind `prop`, a quad's 32 cells a
    /// side, a box's yaw of 0, a mid-grey albedo): two specs that describe one phantom alike
    /// are then equal.
    pub fn with_defaults(&self) -> Self {
        Self {
            id: self.id.clone(),
            kind: Some(self.kind.unwrap_or(PhantomKind::Prop)),
            quad: self.quad.as_ref().map(|quad| QuadSpec {
                subdivisions: Some(quad.subdivisions.unwrap_or(DEFAULT_PHANTOM_SUBDIVISIONS)),
                ..quad.clone()
            }),
            polygon: self.polygon.clone(),
            cuboid: self.cuboid.as_ref().map(|cuboid| BoxSpec {
                yaw_degrees: Some(cuboid.yaw_degrees.unwrap_or(0.0)),
                ..cuboid.clone()
            }),
            albedo: Some(self.albedo.unwrap_or([DEFAULT_PHANTOM_ALBEDO; 3])),
        }
    }
}

/// A phantom's rectangle: its centre, its extent along x and z (metres), its cells per side.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadSpec {
    pub center: [f32; 3],
    pub size: [f32; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subdivisions: Option<u32>,
}

/// A planar polygon: its plane's pose and its points in plane coordinates, `[x, 0, z]` (a
/// captured surface's record gives both).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolygonSpec {
    pub pose: PlanePose,
    pub points: Vec<[f64; 3]>,
}

/// An upright box: its centre, its extent along x, y and z before the turn, and its turn
/// about the vertical, degrees.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub center: [f32; 3],
    pub size: [f32; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_degrees: Option<f32>,
}

/// A phantom's shape, checked.
#[derive(Debug, Clone, PartialEq)]
pub enum PhantomShape {
    /// A rectangle facing +y: centre, extent along x and z, cells per side.
    Quad {
        center: [f32; 3],
        size: [f32; 2],
        subdivisions: u32,
    },
    /// A clean polygon on its plane: the plane's pose (unit rotation), the outline in plane
    /// coordinates `(x, z)`, counter-clockwise seen from +y, and its triangles.
    Polygon {
        pose: PlanePose,
        points: Vec<DVec2>,
        triangles: Vec<[u32; 3]>,
    },
    /// An upright box: centre, extent, turn about the vertical.
    Box {
        center: [f32; 3],
        size: [f32; 3],
        yaw_degrees: f32,
    },
}

/// A real surface: its id, kind, shape and estimated linear albedo (how much of a virtual
/// light's light it sends back).
#[derive(Debug, Clone, PartialEq)]
pub struct Phantom {
    pub id: String,
    pub kind: PhantomKind,
    pub shape: PhantomShape,
    pub albedo: [f32; 3],
}

/// A phantom's tessellated triangles: positions, a normal per vertex (the face's), indices,
/// every triangle counter-clockwise seen from the side its normal points to.
#[derive(Debug, Clone, PartialEq)]
pub struct PhantomMesh {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub indices: Vec<u32>,
}

/// Where a ray meets a phantom: how far along it, and the face's normal there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhantomHit {
    pub t: f64,
    pub normal: DVec3,
}

impl PhantomMesh {
    /// A grid of `nu` x `nv` cells from `corner` along `u` and `v` (whole edges), its normal
    /// `u x v` normalised.
    fn push_grid(&mut self, corner: DVec3, u: DVec3, v: DVec3, (nu, nv): (u32, u32)) {
        let base = self.positions.len() as u32;
        let normal = u.cross(v).normalize().as_vec3().to_array();
        for j in 0..=nv {
            for i in 0..=nu {
                let p = corner
                    + u * (f64::from(i) / f64::from(nu))
                    + v * (f64::from(j) / f64::from(nv));
                self.positions.push(p.as_vec3().to_array());
                self.normals.push(normal);
            }
        }
        let at = |i: u32, j: u32| base + j * (nu + 1) + i;
        for j in 0..nv {
            for i in 0..nu {
                self.indices.extend([
                    at(i, j),
                    at(i + 1, j),
                    at(i, j + 1),
                    at(i + 1, j),
                    at(i + 1, j + 1),
                    at(i, j + 1),
                ]);
            }
        }
    }

    /// Triangle `(a, b, c)` cut into `k` x `k` triangles wound as it is.
    fn push_triangle(&mut self, [a, b, c]: [DVec3; 3], normal: [f32; 3], k: u32) {
        let base = self.positions.len() as u32;
        // Row j (0..=k) holds k + 1 - j vertices.
        let mut starts = Vec::with_capacity(k as usize + 2);
        let mut next = 0;
        for j in 0..=k {
            starts.push(next);
            for i in 0..=(k - j) {
                let p = a
                    + (b - a) * (f64::from(i) / f64::from(k))
                    + (c - a) * (f64::from(j) / f64::from(k));
                self.positions.push(p.as_vec3().to_array());
                self.normals.push(normal);
                next += 1;
            }
        }
        let at = |i: u32, j: u32| base + starts[j as usize] + i;
        for j in 0..k {
            for i in 0..(k - j) {
                self.indices.extend([at(i, j), at(i + 1, j), at(i, j + 1)]);
                if i + j + 1 < k {
                    self.indices
                        .extend([at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]);
                }
            }
        }
    }
}

/// Cells along an edge of `length` metres: about [`PHANTOM_CELL_M`] each, 1 to 32.
fn cells(length: f64) -> u32 {
    ((length / PHANTOM_CELL_M).ceil() as u32).clamp(1, MAX_SHAPE_CELLS)
}

fn rotation(pose: &PlanePose) -> DQuat {
    let [x, y, z, w] = pose.orientation;
    DQuat::from_xyzw(x, y, z, w).normalize()
}

impl PhantomShape {
    /// A box's six faces as `(corner, u, v)`: each face the parallelogram from `corner` along
    /// the whole edges `u` and `v`, its outward normal along `u x v`; the box turned about the
    /// vertical by `yaw_degrees`.
    fn box_faces(center: [f32; 3], size: [f32; 3], yaw_degrees: f32) -> [(DVec3, DVec3, DVec3); 6] {
        let turn = DQuat::from_rotation_y(f64::from(yaw_degrees).to_radians());
        let c = DVec3::from_array(center.map(f64::from));
        let half = size.map(|s| f64::from(s) / 2.0);
        let axes = [turn * DVec3::X, DVec3::Y, turn * DVec3::Z];
        let mut faces = [(DVec3::ZERO, DVec3::ZERO, DVec3::ZERO); 6];
        for a in 0..3 {
            let (b, d) = ((a + 1) % 3, (a + 2) % 3);
            for (k, sign) in [1.0, -1.0].into_iter().enumerate() {
                // e_b x e_d = e_a: (u, v) along (b, d) for the + face, (d, b) for the -.
                let (u, v) = if sign > 0.0 { (b, d) } else { (d, b) };
                let corner = c + axes[a] * (sign * half[a]) - axes[b] * half[b] - axes[d] * half[d];
                faces[2 * a + k] = (corner, axes[u] * (2.0 * half[u]), axes[v] * (2.0 * half[v]));
            }
        }
        faces
    }
}

impl Phantom {
    /// The phantom as a scene file would give it, every default spelled out.
    pub fn spec(&self) -> PhantomSpec {
        let mut spec = PhantomSpec {
            id: self.id.clone(),
            kind: Some(self.kind),
            quad: None,
            polygon: None,
            cuboid: None,
            albedo: Some(self.albedo),
        };
        match &self.shape {
            PhantomShape::Quad {
                center,
                size,
                subdivisions,
            } => {
                spec.quad = Some(QuadSpec {
                    center: *center,
                    size: *size,
                    subdivisions: Some(*subdivisions),
                });
            }
            PhantomShape::Polygon { pose, points, .. } => {
                spec.polygon = Some(PolygonSpec {
                    pose: *pose,
                    points: points.iter().map(|p| [p.x, 0.0, p.y]).collect(),
                });
            }
            PhantomShape::Box {
                center,
                size,
                yaw_degrees,
            } => {
                spec.cuboid = Some(BoxSpec {
                    center: *center,
                    size: *size,
                    yaw_degrees: Some(*yaw_degrees),
                });
            }
        }
        spec
    }

    /// Whether the shape is closed (a box): its faces are seen only from outside, so the
    /// inside of one is never drawn.
    pub fn is_closed(&self) -> bool {
        matches!(self.shape, PhantomShape::Box { .. })
    }

    /// The tessellated triangles the GPU draws and the environment's shadow is computed at.
    pub fn mesh(&self) -> PhantomMesh {
        let mut mesh = PhantomMesh {
            positions: Vec::new(),
            normals: Vec::new(),
            indices: Vec::new(),
        };
        match &self.shape {
            PhantomShape::Quad {
                center,
                size,
                subdivisions,
            } => {
                // Row by row from -z to +z, x increasing along each row: +z then +x is +y.
                let [cx, cy, cz] = center.map(f64::from);
                let [sx, sz] = size.map(f64::from);
                let corner = DVec3::new(cx - sx / 2.0, cy, cz - sz / 2.0);
                let n = *subdivisions;
                let base = mesh.positions.len() as u32;
                for j in 0..=n {
                    for i in 0..=n {
                        let p = corner
                            + DVec3::new(
                                sx * f64::from(i) / f64::from(n),
                                0.0,
                                sz * f64::from(j) / f64::from(n),
                            );
                        mesh.positions.push([p.x as f32, center[1], p.z as f32]);
                        mesh.normals.push([0.0, 1.0, 0.0]);
                    }
                }
                let at = |i: u32, j: u32| base + j * (n + 1) + i;
                for j in 0..n {
                    for i in 0..n {
                        mesh.indices.extend([
                            at(i, j),
                            at(i, j + 1),
                            at(i + 1, j),
                            at(i + 1, j),
                            at(i, j + 1),
                            at(i + 1, j + 1),
                        ]);
                    }
                }
            }
            PhantomShape::Polygon {
                pose,
                points,
                triangles,
            } => {
                let (r, o) = (rotation(pose), DVec3::from_array(pose.position));
                let world = |p: DVec2| o + r * DVec3::new(p.x, 0.0, p.y);
                let normal = (r * DVec3::Y).as_vec3().to_array();
                let longest = triangles
                    .iter()
                    .flat_map(|t| {
                        let [a, b, c] = t.map(|i| points[i as usize]);
                        [a.distance(b), b.distance(c), c.distance(a)]
                    })
                    .fold(0.0, f64::max);
                // One cut for every triangle, so that shared edges are cut alike.
                let budget = ((MAX_POLYGON_TRIANGLES / triangles.len().max(1)) as f64).sqrt();
                let k = cells(longest).min((budget.floor() as u32).max(1));
                for t in triangles {
                    mesh.push_triangle(t.map(|i| world(points[i as usize])), normal, k);
                }
            }
            PhantomShape::Box {
                center,
                size,
                yaw_degrees,
            } => {
                for (corner, u, v) in PhantomShape::box_faces(*center, *size, *yaw_degrees) {
                    mesh.push_grid(corner, u, v, (cells(u.length()), cells(v.length())));
                }
            }
        }
        mesh
    }

    /// The shape's own triangles in the world (two for a quad, twelve for a box, a polygon's
    /// own), each counter-clockwise seen from the side it faces.
    pub fn triangles(&self) -> Vec<[DVec3; 3]> {
        match &self.shape {
            PhantomShape::Quad { center, size, .. } => {
                let c = DVec3::from_array(center.map(f64::from));
                let (x, z) = (f64::from(size[0]) / 2.0, f64::from(size[1]) / 2.0);
                let p = |dx: f64, dz: f64| c + DVec3::new(dx, 0.0, dz);
                vec![
                    [p(-x, -z), p(-x, z), p(x, -z)],
                    [p(x, -z), p(-x, z), p(x, z)],
                ]
            }
            PhantomShape::Polygon {
                pose,
                points,
                triangles,
            } => {
                let (r, o) = (rotation(pose), DVec3::from_array(pose.position));
                triangles
                    .iter()
                    .map(|t| {
                        t.map(|i| {
                            o + r * DVec3::new(points[i as usize].x, 0.0, points[i as usize].y)
                        })
                    })
                    .collect()
            }
            PhantomShape::Box {
                center,
                size,
                yaw_degrees,
            } => PhantomShape::box_faces(*center, *size, *yaw_degrees)
                .iter()
                .flat_map(|&(o, u, v)| [[o, o + u, o + v], [o + u, o + u + v, o + v]])
                .collect(),
        }
    }

    /// The nearest point in front of `origin` where the ray along `dir` meets the phantom, and
    /// the face's normal there (f64, edges included).
    pub fn hit(&self, origin: DVec3, dir: DVec3) -> Option<PhantomHit> {
        self.triangles()
            .iter()
            .filter_map(|&[a, b, c]| {
                let t = ray_triangle(origin, dir, [a, b, c])?;
                Some(PhantomHit {
                    t,
                    normal: (b - a).cross(c - a).normalize(),
                })
            })
            .min_by(|x, y| x.t.total_cmp(&y.t))
    }

    pub fn world_bounds(&self) -> Aabb {
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for p in self.triangles().iter().flatten() {
            for k in 0..3 {
                min[k] = min[k].min(p[k]);
                max[k] = max[k].max(p[k]);
            }
        }
        Aabb { min, max }
    }
}

/// Where the ray from `origin` along `dir` meets triangle `(a, b, c)` in front of the origin
/// (Moller-Trumbore; edges included; a ray in the triangle's plane meets nothing).
pub fn ray_triangle(origin: DVec3, dir: DVec3, [a, b, c]: [DVec3; 3]) -> Option<f64> {
    let (e1, e2) = (b - a, c - a);
    let p = dir.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let s = origin - a;
    let u = s.dot(p) / det;
    let q = s.cross(e1);
    let v = dir.dot(q) / det;
    let t = e2.dot(q) / det;
    (u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0 && t.is_finite()).then_some(t)
}

/// A polygon's outline cleaned and triangulated, from its spec's points (`[x, 0, z]`).
pub(super) fn polygon_outline(points: &[[f64; 3]]) -> Result<Outline, String> {
    if let Some(i) = points
        .iter()
        .position(|p| p[1].abs() > 1e-6 || !p[1].is_finite())
    {
        return Err(format!(
            "points[{i}]: a polygon's points lie in its plane ([x, 0, z]), got y = {}",
            points[i][1]
        ));
    }
    let flat: Vec<[f64; 2]> = points.iter().map(|p| [p[0], p[2]]).collect();
    Outline::clean(&flat).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests;
