//! The f64 reference of what the mesh pass draws under direct light: a small ray tracer with
//! hard shadows, on the same scene and pose, that the GPU's lights and shadow maps are
//! measured against (tests, and `mrdome bench lights`).
//!
//! Per pixel centre, a camera ray finds the nearest triangle of any mesh (`sh::bvh`, over the
//! meshes in world space). The shading follows `scene.wgsl` term for term: the interpolated
//! world normal (from each mesh's inverse-transpose), turned toward the camera, Lambert
//! `albedo (ambient + sum_i E_i V_i / pi)` with `E_i` from [`DirectLight::irradiance`] and
//! `V_i` a shadow ray toward light i (only for lights with shadows, as on the GPU): 1 when it
//! reaches the light, 0 when a mesh is in the way. Environment light is not modelled: compare
//! scenes without it.

use glam::{DMat3, DVec3};
use mrdome_protocol::Pose;

use crate::lights::{DirectLight, Emitter};
use crate::scene::Scene;
use crate::sh::ShError;
use crate::sh::bvh::Bvh;

/// One pixel of the reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Linear outgoing radiance.
    pub radiance: [f64; 3],
    /// The mesh hit (index into the scene's meshes).
    pub mesh: usize,
    /// Bit i set: light i is blocked (shadowed lights only).
    pub shadowed: u32,
}

/// Every mesh's triangles in world space: positions, per-vertex world normals, indices, and
/// each triangle's mesh.
fn world_triangles(scene: &Scene) -> (Vec<[f64; 3]>, Vec<DVec3>, Vec<u32>, Vec<usize>) {
    let (mut positions, mut normals, mut indices, mut mesh_of) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (m, mesh) in scene.meshes.iter().enumerate() {
        let base = positions.len() as u32;
        let world = mesh.transform.world_from_model();
        let normal = DMat3::from_mat4(world).inverse().transpose();
        for v in &mesh.vertices {
            positions.push(mesh.to_world(v.position));
            normals.push(normal * DVec3::from(v.normal.map(f64::from)));
        }
        indices.extend(mesh.indices.iter().map(|i| base + i));
        mesh_of.extend(std::iter::repeat_n(m, mesh.indices.len() / 3));
    }
    (positions, normals, indices, mesh_of)
}

/// The wand's ray test: which virtual object a ray meets first.
#[derive(Debug)]
pub struct Picker {
    bvh: Bvh,
    mesh_of: Vec<usize>,
    /// Per mesh: what a pick answers (the distance filled in per ray).
    objects: Vec<mrdome_protocol::Picked>,
}

impl Picker {
    /// # Errors
    /// A mesh that the hierarchy refuses (never one the scene loaded).
    pub fn new(scene: &Scene) -> Result<Self, ShError> {
        let (positions, _, indices, mesh_of) = world_triangles(scene);
        Ok(Self {
            bvh: Bvh::new(&positions, &indices)?,
            mesh_of,
            objects: scene
                .meshes
                .iter()
                .map(|m| mrdome_protocol::Picked {
                    id: m.id.clone(),
                    name: m.name.clone(),
                    info: m.info.clone(),
                    distance_m: 0.0,
                })
                .collect(),
        })
    }

    /// The mesh that the ray from `origin` along the unit `dir` meets first, and how far
    /// along it.
    pub fn pick(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<mrdome_protocol::Picked> {
        let hit = self.bvh.nearest(origin, dir, 0.0, f64::INFINITY)?;
        let object = self.objects.get(self.mesh_of[hit.triangle])?;
        Some(mrdome_protocol::Picked {
            distance_m: hit.t as f32,
            ..object.clone()
        })
    }
}

/// The scene's meshes in world space, ready for rays.
#[derive(Debug)]
pub struct Reference {
    bvh: Bvh,
    normals: Vec<DVec3>,
    indices: Vec<u32>,
    /// Per triangle: its mesh.
    mesh_of: Vec<usize>,
    albedo: Vec<DVec3>,
    ambient: DVec3,
    lights: Vec<DirectLight>,
    /// Shadow rays start this far off the surface (a millionth of the scene's size).
    offset: f64,
}

impl Reference {
    /// The reference of `scene` under its current lights.
    ///
    /// # Errors
    /// [`ShError::Parameter`] for a scene with environment light (not modelled here).
    pub fn new(scene: &Scene) -> Result<Self, ShError> {
        if scene.environment.is_some() {
            return Err(ShError::Parameter(
                "the ray-traced reference models direct light only: remove the environment".into(),
            ));
        }
        let (positions, normals, indices, mesh_of) = world_triangles(scene);
        let bounds = scene.bounds();
        let size = (DVec3::from(bounds.max) - DVec3::from(bounds.min)).length();
        Ok(Self {
            bvh: Bvh::new(&positions, &indices)?,
            normals,
            indices,
            mesh_of,
            albedo: scene
                .meshes
                .iter()
                .map(|m| DVec3::from(m.albedo.map(f64::from)))
                .collect(),
            ambient: DVec3::from(scene.ambient.map(f64::from)),
            lights: scene.lights.clone(),
            offset: 1e-6 * size.max(1.0),
        })
    }

    /// The pixel at `(x, y)` (pixel coordinates; `x + 0.5` is a pixel's centre) of `pose`'s
    /// view, or `None` where no mesh is seen.
    pub fn pixel(&self, pose: &Pose, x: f64, y: f64) -> Option<Sample> {
        self.ray(pose.position.map(f64::from), pose.pixel_ray([x, y])?)
    }

    /// What the ray from `origin` along `dir` (any length but zero) sees, or `None` where it
    /// meets no mesh: the reference of any camera, a pinhole's pixel or a dome's.
    pub fn ray(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<Sample> {
        let origin = DVec3::from(origin);
        let dir = DVec3::from(dir).normalize_or_zero();
        if dir == DVec3::ZERO {
            return None;
        }
        let hit = self
            .bvh
            .nearest(origin.to_array(), dir.to_array(), 0.0, f64::INFINITY)?;
        let p = origin + dir * hit.t;
        let tri = &self.indices[3 * hit.triangle..3 * hit.triangle + 3];
        let n = (self.normals[tri[0] as usize] * (1.0 - hit.u - hit.v)
            + self.normals[tri[1] as usize] * hit.u
            + self.normals[tri[2] as usize] * hit.v)
            .normalize_or_zero();
        let n = if n.dot(origin - p) < 0.0 { -n } else { n };
        let mut e = DVec3::ZERO;
        let mut shadowed = 0u32;
        for (i, light) in self.lights.iter().enumerate() {
            let lit = DVec3::from(light.irradiance(p.to_array(), n.to_array()));
            if lit == DVec3::ZERO {
                continue;
            }
            if light.shadows && self.blocked(light, p + n * self.offset) {
                shadowed |= 1 << i;
                continue;
            }
            e += lit;
        }
        let mesh = self.mesh_of[hit.triangle];
        let radiance = self.albedo[mesh] * (self.ambient + e / std::f64::consts::PI);
        Some(Sample {
            radiance: radiance.to_array(),
            mesh,
            shadowed,
        })
    }

    /// Every pixel of a `width` x `height` view, row-major.
    pub fn render(&self, pose: &Pose, width: u32, height: u32) -> Vec<Option<Sample>> {
        (0..width * height)
            .map(|i| {
                let (x, y) = (f64::from(i % width) + 0.5, f64::from(i / width) + 0.5);
                self.pixel(pose, x, y)
            })
            .collect()
    }

    /// The virtual lights' irradiance at the point `p` of a person's card with unit normal `n`
    /// (toward the camera), each shadowed by a ray toward it from `p` moved `lift` metres toward
    /// it ([`crate::imposter::shadow_lift`]); and the real lights' irradiance there, unshadowed
    /// (their shadows are in the video). People's own shadows are not modelled here.
    pub fn person_irradiance(&self, p: [f64; 3], n: [f64; 3], lift: f64) -> PersonIrradiance {
        let mut virtual_light = DVec3::ZERO;
        let mut real = DVec3::ZERO;
        for light in &self.lights {
            let e = DVec3::from(light.irradiance(p, n));
            if light.real {
                real += e;
                continue;
            }
            if e == DVec3::ZERO {
                continue;
            }
            let toward = match light.emitter {
                Emitter::Directional { toward } => DVec3::from(toward),
                Emitter::Point { position, .. } | Emitter::Spot { position, .. } => {
                    (DVec3::from(position) - DVec3::from(p)).normalize_or_zero()
                }
            };
            if light.shadows && self.blocked(light, DVec3::from(p) + toward * lift) {
                continue;
            }
            virtual_light += e;
        }
        PersonIrradiance {
            virtual_light: virtual_light.to_array(),
            real: real.to_array(),
        }
    }

    /// A real person's pixel at the point `p` of their card (unit normal `n` toward the camera)
    /// whose video is `video` (linear), in the room's ambient and environment light `room`
    /// ([`crate::imposter::RoomLight::at`]): [`crate::imposter::relit_person`] with
    /// [`Self::person_irradiance`]. The f64 reference of people in virtual light.
    pub fn person(
        &self,
        p: [f64; 3],
        n: [f64; 3],
        lift: f64,
        video: [f64; 3],
        room: [f64; 3],
    ) -> [f64; 3] {
        let e = self.person_irradiance(p, n, lift);
        let real = crate::imposter::room_irradiance([0.0; 3], room, [e.real]);
        crate::imposter::relit_person(video, real, e.virtual_light)
    }

    /// Whether a mesh stands between `p` and `light`.
    fn blocked(&self, light: &DirectLight, p: DVec3) -> bool {
        match light.emitter {
            Emitter::Directional { toward } => {
                self.bvh.occluded(p.to_array(), toward, 0.0, f64::INFINITY)
            }
            Emitter::Point { position, .. } | Emitter::Spot { position, .. } => {
                let to = DVec3::from(position) - p;
                let d = to.length();
                d > 0.0 && self.bvh.occluded(p.to_array(), (to / d).to_array(), 0.0, d)
            }
        }
    }
}

/// The direct light at a point of a person's card ([`Reference::person_irradiance`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersonIrradiance {
    /// The virtual lights', shadowed by the virtual meshes.
    pub virtual_light: [f64; 3],
    /// The real lights', unshadowed.
    pub real: [f64; 3],
}

/// How far a GPU render is from the reference over the pixels both cover with the same mesh.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrameError {
    /// Mean absolute error of linear radiance (mean over channels), away from shadow edges.
    pub mean_abs: f64,
    /// The same over the band of pixels along shadow edges (a neighbour with another shadow
    /// state), where filtering and bias show.
    pub edge_mean_abs: f64,
    /// The fraction of pixels away from edges within 2 % (plus 0.002 absolute) of the
    /// reference.
    pub within: f64,
    pub compared: usize,
    pub edge_pixels: usize,
}

/// Compares a GPU render (linear rgb and coverage per pixel, row-major) with the reference.
pub fn compare(reference: &[Option<Sample>], gpu: &[[f64; 4]], width: u32) -> FrameError {
    let w = width as usize;
    let h = reference.len() / w.max(1);
    let (mut sum, mut edge_sum, mut near, mut compared, mut edges) =
        (0.0, 0.0, 0usize, 0usize, 0usize);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let (Some(r), g) = (reference[i], gpu[i]) else {
                continue;
            };
            // Silhouettes (another mesh or the background next door) are left out.
            let around = [i - 1, i + 1, i - w, i + w];
            if g[3] < 1.0
                || around
                    .iter()
                    .any(|&j| reference[j].is_none_or(|s| s.mesh != r.mesh))
            {
                continue;
            }
            let diff = (0..3).map(|c| (g[c] - r.radiance[c]).abs()).sum::<f64>() / 3.0;
            if around
                .iter()
                .any(|&j| reference[j].is_some_and(|s| s.shadowed != r.shadowed))
            {
                edge_sum += diff;
                edges += 1;
                continue;
            }
            sum += diff;
            compared += 1;
            let tolerance =
                (0..3).all(|c| (g[c] - r.radiance[c]).abs() <= 0.02 * r.radiance[c] + 0.002);
            near += usize::from(tolerance);
        }
    }
    FrameError {
        mean_abs: sum / compared.max(1) as f64,
        edge_mean_abs: edge_sum / edges.max(1) as f64,
        within: near as f64 / compared.max(1) as f64,
        compared,
        edge_pixels: edges,
    }
}
