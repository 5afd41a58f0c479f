//! The scene file that users edit (what a dome shows), loaded and checked into a [`Scene`].
//!
//! A scene is JSON (`scenes/*.json`); unknown fields are refused and every error names the file
//! and the field (`meshes[0].albedo`). Mesh paths are relative to the scene file. Loading
//! validates everything the renderer relies on: finite numbers, unit quaternions (renormalised
//! when within 1 % of unit), albedo in [0, 1], OBJ files that exist and parse, triangulated,
//! with normals (computed, area-weighted, where the file has none). Colours in `ambient`,
//! `albedo` and lights are linear; `backdrop_srgb` is an 8-bit sRGB colour. Units: metres.
//!
//! Lighting units, as the mesh shader uses them: a directional light's `intensity` is its
//! irradiance at normal incidence, a point light's is its radiant intensity (falling off with
//! distance squared); `ambient` is radiance arriving evenly from all directions, so a
//! Lambertian surface of albedo rho reflects `rho * ambient + rho / pi * E_light`.
//!
//! ```text
//! {
//!   "name": "MR Demo Dome",                  required; everything else has a default
//!   "backdrop_srgb": "#3a3f4a",              or [58, 63, 74]; shown without a camera frame (#808080)
//!   "ambient": [0.05, 0.055, 0.07],          linear radiance ([0, 0, 0])
//!   "light": {"kind": "directional", "direction": [-0.55, -0.75, -0.35],   the way light travels
//!             "color": [1.0, 0.86, 0.68], "intensity": 3.2, "shadows": false},
//!         or {"kind": "point", "position": [x, y, z], "color": [r, g, b], "intensity": i}  (none)
//!   "lights": [{"kind": "spot", "id": "torch", "position": [x, y, z], "direction": [x, y, z],
//!               "color": [r, g, b], "intensity": i, "beam_degrees": 40, "softness": 0.2,
//!               "radius": r, "shadows": true}, ...]   more lights, as `set_light` takes them
//!                                           (`client-protocol/PROTOCOL.md`; kinds directional,
//!                                           point, spot)                             ([])
//!   "fire": {"position": [x, y, z], "particles": 400, "groups": 8, "seed": 1, "radius": 0.2,
//!            "height": 0.7, "intensity": 4.0, "color": [1.0, 0.55, 0.2], "reach": 6.0}
//!                                           a virtual fire: flame sprites, lit as `groups`
//!                                           point lights (virtual), regrouped every frame (none)
//!   "shadows": {"size": 2048, "pcf_grid": 1, "people_hz": 15}
//!                                           shadow maps: texels a side (64 to 4096), PCF
//!                                           grid 1, 2 or 4 (1, 4 or 16 bilinear lookups), the
//!                                           most redraws a second for people moving (0: every
//!                                           frame)
//!   "meshes": [{"id": "bunny", "name": "Stanford bunny", "obj": "bunny_small.obj",
//!               "albedo": [0.78, 0.74, 0.68], "translation": [0, 0, 0] ([0, 0, 0]),
//!               "rotation": [0, 0, 0, 1] (identity), "scale": 5.0 or [sx, sy, sz] (1),
//!               "info": "free text"}],                                      ([])
//!   "viewpoint": {"position": [0, 1.3, 2.6], "target": [0, 0.35, 0], "fov_y_degrees": 60,
//!                 "width": 1280, "height": 720}          (from [0, 1.6, 3] at [0, 1, 0], 60, 1280x720)
//!   "color_transfer": {"enabled": true, "variance_blend": 0.4, "mean_blend": 1.0,
//!                      "stride": 1, "smoothing_half_life_s": 1.0,
//!                      "mode": "render_to_video" or "video_to_render",
//!                      "reference": {"region": "auto" or "room", "min_pixels": 1024,
//!                                    "min_real_fraction": 0.5,
//!                                    "fallback": "render" or {"color": [r, g, b]}},
//!                      "per_object": false}     each mesh matched on its own (the first 8)
//!                                           (each field as shown; the reference region:
//!                                           `crate::color_transfer::choose_reference`)
//!   "floor_y": 0.0,                         height of the real floor people stand on  (0)
//!   "environment": {"probe": "grace.hdr" (equirectangular; `.hdr` linear, else sRGB PNG or
//!                             JPEG) or "surround" (the scene's own surround, turned and exposed
//!                             as it is shown) or "coefficients": [[r, g, b], ...] (DESIGN's order),
//!                   "order": 2, "window": "none" or "auto" or W, "intensity": 1.0,
//!                   "transfer_samples": 256 (visibility rays per vertex; 0: no
//!                   self-shadowing, plain irradiance),
//!                   "smoothing_half_life_s": 0.25 (approach to each live capture; 0: at once),
//!                   "basis": "sh" or "points" or "points+sh", "lights": 4 (1 to 8),
//!                   "bright_fraction": 0.01}                                       (none)
//!   "surround": {"image": "sky.hdr" or "sky.png" (equirectangular; `.hdr` linear, else sRGB),
//!                or "cube": ["px.png", "nx.png", "py.png", "ny.png", "pz.png", "nz.png"]
//!                (OpenGL's cube-map faces, +y up),
//!                "heading_degrees": 0.0, "exposure": 1.0,
//!                "radius_m": 50.0, "centre": [0, 0, 0]}  (none: infinitely far) the 360-degree virtual world
//!                                           shown on the cloth and behind everything virtual
//!                                           in place of `backdrop_srgb`      (none)
//!   "phantoms": [{"id": "table", "kind": "floor" or "table" or "wall" or "prop" (prop),
//!                 one shape of:
//!                 "quad": {"center": [x, y, z], "size": [sx, sz], "subdivisions": 32}
//!                         (a horizontal rectangle),
//!                 "polygon": {"pose": {"position": [x, y, z], "orientation": [x, y, z, w]},
//!                             "points": [[x, 0, z], ...]}  (a planar polygon in any
//!                         orientation, +y of its pose the normal: a captured surface's record),
//!                 "box": {"center": [x, y, z], "size": [sx, sy, sz], "yaw_degrees": 0},
//!                 "albedo": [0.5, 0.5, 0.5]}]   real surfaces that take shadows and virtual
//!                                           light on every face, cast shadows in virtual
//!                                           light and, in keyed frames, give the real
//!                                           thing there its depth ([])
//!   "keying": {"enabled": true, "similarity": 0.22, "softness": 0.12, "despill": 1.0,
//!              "dark": 0.5, "bright": 0.92, "clean_specks": false,
//!              "learn": true}                                        (each field as shown)
//!   "under_load": {"max_stride": 4}         while the server is behind, the colour statistics
//!                                           may sample as coarsely as this (1: never) (4)
//! }
//! ```
//!
//! The environment's `basis` picks how its light is drawn: `sh` as spherical harmonics only;
//! `points` as `lights` median-cut directional lights (the whole map, `sh::point_basis`), each
//! casting shadows; `points+sh` the brightest `bright_fraction` of the sphere as that many
//! shadowed lights and the rest as SH. A point basis needs a `probe`. The single `light` (id
//! `"light"`; a directional one may say `"shadows": true`) is the room's own light as the
//! scene models it (real: on phantoms, virtual objects' shadows take it away from the video);
//! the `lights` are virtual unless they say `"real": true` (on phantoms, their light is added
//! to the video, times the phantom's `albedo`). Both are the lights users may move with
//! `set_light` and `remove_light`; every light with shadows gets shadow
//! maps (16 in all: one per directional light or spot up to 120 degrees, six per point light
//! or wider spot).
//!
//! `color_transfer` is Reinhard's colour matching of the render to the camera frame
//! (`crate::color_transfer`); users may override all but `mode` with `set_color_transfer`.
//! `keying` is the chroma key of every user's camera frames (`crate::chroma_key`); the key
//! colour is each user's own (hello, `set_key`, `calibrate_key`), and a user may change
//! similarity, softness and despill with `set_key`. With `learn` the server learns each
//! user's cloth from their frames (`crate::chroma_key::online`): the key colour in force, the
//! cloth's light across the frame and `dark` follow it.

use std::path::{Path, PathBuf};

use glam::{DMat3, DMat4, DQuat, DVec3};
use mrdome_protocol::{ColorTransferSettings, Intrinsics, LightSpec, Pose};

use crate::chroma_key::KeyParams;
use crate::lights::{DirectLight, Emitter, ShadowSettings};
use crate::sh::{ShError, TransferMesh};

pub use phantom::{
    BoxSpec, PHANTOM_CELL_M, Phantom, PhantomHit, PhantomMesh, PhantomShape, PhantomSpec,
    PolygonSpec, QuadSpec, ray_triangle,
};

mod file;
mod obj;
mod phantom;
#[cfg(test)]
mod tests;

/// Largest frame width or height a viewpoint may ask for, in pixels.
pub const MAX_FRAME_DIMENSION: u32 = 8192;

/// A frame size that is not `WIDTHxHEIGHT` with each side in `1..=MAX_FRAME_DIMENSION`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{text:?} is not WIDTHxHEIGHT with each side 1 to {MAX_FRAME_DIMENSION}, like 1280x720")]
pub struct FrameSizeError {
    pub text: String,
}

/// Parses a frame size, `WIDTHxHEIGHT` (`x` or `X`), each side in `1..=MAX_FRAME_DIMENSION`.
///
/// # Errors
/// [`FrameSizeError`] naming the text.
pub fn parse_frame_size(text: &str) -> Result<(u32, u32), FrameSizeError> {
    let side = |s: &str| {
        s.trim()
            .parse::<u32>()
            .ok()
            .filter(|v| (1..=MAX_FRAME_DIMENSION).contains(v))
    };
    text.split_once(['x', 'X'])
        .and_then(|(w, h)| Some((side(w)?, side(h)?)))
        .ok_or_else(|| FrameSizeError {
            text: text.to_owned(),
        })
}

/// The triangles of an OBJ file as they stand (read as the scene loader reads meshes).
///
/// # Errors
/// [`ShError::Mesh`] with the loader's message.
pub fn transfer_mesh_from_obj(path: &std::path::Path) -> Result<TransferMesh, ShError> {
    let dir = path.parent().unwrap_or(std::path::Path::new("."));
    let file = path
        .file_name()
        .ok_or_else(|| ShError::Mesh(format!("{} names no file", path.display())))?;
    let scene = serde_json::json!({
        "name": "transfer mesh",
        "meshes": [{"id": "mesh", "obj": file.to_string_lossy(), "albedo": [1, 1, 1]}],
    });
    let scene = Scene::from_json_str(&scene.to_string(), dir)
        .map_err(|err| ShError::Mesh(err.to_string()))?;
    let mesh = scene
        .meshes
        .first()
        .ok_or_else(|| ShError::Mesh("the OBJ file has no mesh".into()))?;
    mesh.transfer_mesh()
}

/// One mesh vertex as the GPU reads it (model space).
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Vertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
}

/// Why a scene was refused.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: {source}")]
    Parse {
        file: PathBuf,
        source: serde_json::Error,
    },
    #[error("{file}: {field}: {reason}")]
    Invalid {
        file: PathBuf,
        field: String,
        reason: String,
    },
}

/// The scene's one light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Light {
    /// Light from infinitely far away; `direction` is the unit direction the light travels.
    Directional {
        direction: [f32; 3],
        color: [f32; 3],
        intensity: f32,
        /// Whether the meshes cast shadows in it (on each other and on the phantoms).
        shadows: bool,
    },
    /// Light from a point, falling off with distance squared.
    Point {
        position: [f32; 3],
        color: [f32; 3],
        intensity: f32,
    },
}

/// Where a mesh sits in the world: world = translation + rotation * (scale * model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub translation: [f32; 3],
    /// Unit quaternion (x, y, z, w).
    pub rotation: [f32; 4],
    pub scale: [f32; 3],
}

impl Transform {
    /// The world-from-model matrix, in f64.
    pub fn world_from_model(&self) -> DMat4 {
        DMat4::from_scale_rotation_translation(
            DVec3::from(self.scale.map(f64::from)),
            DQuat::from_array(self.rotation.map(f64::from)),
            DVec3::from(self.translation.map(f64::from)),
        )
    }
}

/// An axis-aligned box in world space, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    pub fn centre(&self) -> [f64; 3] {
        std::array::from_fn(|i| 0.5 * (self.min[i] + self.max[i]))
    }

    /// The eight corners (bit 0 of the index picks x's max, bit 1 y's, bit 2 z's).
    pub fn corners(&self) -> [[f64; 3]; 8] {
        std::array::from_fn(|i| {
            std::array::from_fn(|axis| {
                if i >> axis & 1 == 0 {
                    self.min[axis]
                } else {
                    self.max[axis]
                }
            })
        })
    }
}

/// A loaded mesh: model-space triangles, where they sit, and what they are made of.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    pub id: String,
    pub name: String,
    pub info: Option<String>,
    /// The OBJ file the triangles came from.
    pub source: PathBuf,
    /// Linear Lambertian albedo, each channel in [0, 1].
    pub albedo: [f32; 3],
    pub transform: Transform,
    pub vertices: Vec<Vertex>,
    /// Triangle list, three indices per triangle.
    pub indices: Vec<u32>,
    /// Bounds of the transformed vertices, computed in f64.
    pub world_bounds: Aabb,
}

impl Mesh {
    /// This mesh in world space, for precomputed transfer (its transform applied; normals by the inverse transpose).
    pub fn transfer_mesh(&self) -> Result<TransferMesh, ShError> {
        let mesh = self;
        let m = mesh.transform.world_from_model();
        let normal_matrix = DMat3::from_mat4(m).inverse().transpose();
        let positions = mesh
            .vertices
            .iter()
            .map(|v| mesh.to_world(v.position).map(|c| c as f32))
            .collect();
        let normals = mesh
            .vertices
            .iter()
            .map(|v| {
                let n = normal_matrix * DVec3::from(v.normal.map(f64::from));
                n.normalize_or_zero().as_vec3().to_array()
            })
            .collect();
        TransferMesh::new(positions, normals, mesh.indices.clone())
    }

    /// A model-space point in world coordinates (f64, for references and tests).
    pub fn to_world(&self, model: [f32; 3]) -> [f64; 3] {
        let p = DVec3::from(model.map(f64::from));
        self.transform
            .world_from_model()
            .transform_point3(p)
            .to_array()
    }
}

/// Where the default camera stands, and the frame size it renders when nobody says otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Viewpoint {
    pub position: [f32; 3],
    pub target: [f32; 3],
    pub fov_y_degrees: f32,
    pub width: u32,
    pub height: u32,
    /// Camera-to-world rotation looking from `position` at `target`, +y up.
    orientation: [f32; 4],
}

/// A validated scene, ready for the renderer.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub name: String,
    /// sRGB colour shown where there is no camera frame.
    pub backdrop_srgb: [u8; 3],
    /// Linear ambient radiance.
    pub ambient: [f32; 3],
    pub light: Option<Light>,
    pub meshes: Vec<Mesh>,
    pub viewpoint: Viewpoint,
    /// The colour transfer every user's frames get unless they override it.
    pub color_transfer: ColorTransferSettings,
    /// How each user's camera frames are keyed (their key colour comes from their hello).
    pub keying: Keying,
    /// Height of the real floor, metres: people's imposter cards stand on it.
    pub floor_y: f32,
    /// Captured environment light, as irradiance SH coefficients, lighting every mesh.
    pub environment: Option<Environment>,
    /// Proxy geometry of real surfaces. Never drawn as themselves: where they are seen, the
    /// virtual objects' shadows in the environment light attenuate the video.
    pub phantoms: Vec<Phantom>,
    /// The lights users may move: the scene's `light` (id `"light"`) and its `lights`.
    pub light_specs: Vec<LightSpec>,
    /// Every direct light the renderer draws: `light_specs`, then the environment's point
    /// basis lights, then the fire's.
    pub lights: Vec<DirectLight>,
    /// Shadow-map size and filtering for the lights that cast shadows.
    pub shadow_settings: ShadowSettings,
    /// A virtual fire: flames drawn as sprites, its light as point lights (after the others in
    /// `lights`, as they are at time 0).
    pub fire: Option<crate::fire::FireSettings>,
    /// The 360-degree surround, shown in place of the backdrop colour.
    pub surround: Option<crate::surround::Surround>,
    /// How much cheaper the server may make this scene's frames while it is behind.
    pub under_load: UnderLoad,
}

/// The limits of what a server behind on its frames may give up, per scene: it makes frames
/// cheaper within these before it drops any, and restores them once it has caught up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnderLoad {
    /// The colour statistics may sample every `max_stride`-th pixel at the coarsest (1: never
    /// coarser than the scene's or the user's `stride`). At 4 their error is far below one
    /// 8-bit level of the composite (`mrdome bench color`).
    pub max_stride: u32,
}

impl Default for UnderLoad {
    fn default() -> Self {
        Self { max_stride: 4 }
    }
}

/// The shadow a phantom receives from the virtual meshes in the environment light, per vertex:
/// the transfer of its points with every mesh as occluder and without any. A frame's shadow is
/// `sum L_i occluded_i / sum L_i free_i`, per colour channel.
#[derive(Debug, Clone, PartialEq)]
pub struct PhantomShadow {
    pub occluded: crate::sh::transfer::Transfer,
    pub free: crate::sh::transfer::Transfer,
}

/// The scene's environment light: the SH radiance coefficients L_lm (DESIGN's order, up to
/// order 4) of a probe (windowed as the scene asks) or as the scene gives them, times the
/// scene's intensity, whose irradiance coefficients are A_l L_lm ([`Environment::irradiance`]).
/// A diffuse surface of albedo rho at normal n reflects rho * E(n) / pi with
/// `E(n) = sum_i irradiance[i] Y_i(n)`; with
/// precomputed transfer it reflects `rho * sum_i radiance[i] T_i` instead, T the vertex's
/// self-shadowed transfer vector (`transfer`, one per mesh, in the meshes' order).
#[derive(Debug, Clone, PartialEq)]
pub struct Environment {
    pub order: usize,
    /// How the probe became `radiance`; live captures are projected the same way.
    pub projection: crate::sh::live::Projection,
    /// Half-life in seconds of the approach to each live capture (0: at once).
    pub smoothing_half_life_s: f64,
    pub radiance: Vec<[f64; 3]>,
    /// Per mesh, when the scene asks for precomputed transfer (the default).
    pub transfer: Option<Vec<crate::sh::transfer::Transfer>>,
    /// Visibility rays per vertex of the precomputed transfer (the phantoms' too).
    pub transfer_samples: u32,
    /// Per phantom, with precomputed transfer: the shadow the meshes cast on it.
    pub phantom_shadows: Vec<PhantomShadow>,
    /// The brightest regions as directional lights (`basis` "points" or "points+sh"),
    /// brightest first, times the intensity; `radiance` is then what is left (points+sh) or
    /// nothing (points).
    pub point_lights: Vec<crate::sh::DirectionalLight>,
}

impl Environment {
    /// The irradiance coefficients A_l L_lm of `radiance`.
    pub fn irradiance(&self) -> Vec<[f64; 3]> {
        crate::sh::ShCoefficients::new(self.order, self.radiance.clone())
            .map(|r| {
                crate::sh::irradiance::irradiance_coefficients(&r)
                    .as_slice()
                    .to_vec()
            })
            .unwrap_or_default()
    }
}

/// The scene's chroma keying: whether camera frames are keyed at all (a scene without cloth
/// turns it off and every camera pixel is real), the settings each user starts with, and
/// whether each user's cloth is learned from their frames as the session runs
/// (`chroma_key::online`; on unless the file says `"learn": false`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keying {
    pub enabled: bool,
    pub params: KeyParams,
    pub learn: bool,
}

impl Scene {
    /// Loads and validates a scene file; mesh paths are relative to its folder.
    ///
    /// # Errors
    /// A [`SceneError`] naming the file and the field at fault.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Read {
            file: path.to_owned(),
            source,
        })?;
        let base_dir = path.parent().unwrap_or(Path::new("."));
        file::parse(&text, base_dir, path)
    }

    /// Parses a scene from JSON text; mesh paths are relative to `base_dir`.
    ///
    /// # Errors
    /// A [`SceneError`]; its file is given as `<inline scene>` inside `base_dir`.
    pub fn from_json_str(json: &str, base_dir: &Path) -> Result<Scene, SceneError> {
        file::parse(json, base_dir, &base_dir.join("<inline scene>"))
    }

    /// This scene with the phantoms `specs` in place of its own: each checked as a scene file's
    /// phantom is, and their shadows from the meshes in the environment light computed as
    /// loading computes them, so the result equals the scene loaded with those phantoms.
    ///
    /// # Errors
    /// A [`SceneError`] naming the phantom and field at fault (`phantoms[1].box.size`).
    pub fn with_phantoms(&self, specs: &[PhantomSpec]) -> Result<Scene, SceneError> {
        file::with_phantoms(self, specs, Path::new("phantoms"))
    }

    /// The scene's default camera, with intrinsics for a `width` x `height` frame.
    pub fn default_pose(&self, width: u32, height: u32) -> Pose {
        let v = &self.viewpoint;
        Pose {
            position: v.position,
            orientation: v.orientation,
            intrinsics: Intrinsics::from_vertical_fov(width, height, v.fov_y_degrees),
            lens: mrdome_protocol::Lens::Pinhole,
        }
    }

    /// The frame size the scene's viewpoint asks for.
    pub fn viewpoint_size(&self) -> (u32, u32) {
        (self.viewpoint.width, self.viewpoint.height)
    }

    /// The world bounds of every mesh and phantom (what casts or takes shadows); a unit box
    /// at the origin for a scene with neither.
    pub fn bounds(&self) -> Aabb {
        let mut boxes = self
            .meshes
            .iter()
            .map(|m| m.world_bounds)
            .chain(self.phantoms.iter().map(Phantom::world_bounds));
        let Some(first) = boxes.next() else {
            return Aabb {
                min: [-0.5; 3],
                max: [0.5; 3],
            };
        };
        boxes.fold(first, |a, b| Aabb {
            min: std::array::from_fn(|i| a.min[i].min(b.min[i])),
            max: std::array::from_fn(|i| a.max[i].max(b.max[i])),
        })
    }

    /// The direct lights of `own` (the scene's controllable lights) and of
    /// `environment_lights` (the environment's point basis, shadowed), in the order the
    /// renderer draws them.
    pub fn direct_lights(
        own: &[LightSpec],
        environment_lights: &[crate::sh::DirectionalLight],
    ) -> Vec<DirectLight> {
        own.iter()
            .map(DirectLight::from_spec)
            .chain(
                environment_lights
                    .iter()
                    .enumerate()
                    .map(|(i, l)| DirectLight {
                        id: format!("environment-{i}"),
                        emitter: Emitter::Directional {
                            toward: l.direction,
                        },
                        radiance: l.color,
                        shadows: true,
                        real: true,
                    }),
            )
            .collect()
    }

    /// The scene's single `light` as a controllable light with id `"light"`: the room's own
    /// light, as the scene models it (real).
    pub fn light_spec(light: &Light) -> LightSpec {
        match *light {
            Light::Directional {
                direction,
                color,
                intensity,
                shadows,
            } => LightSpec::Directional {
                id: "light".into(),
                direction,
                color,
                intensity,
                shadows,
                real: true,
            },
            Light::Point {
                position,
                color,
                intensity,
            } => LightSpec::Point {
                id: "light".into(),
                position,
                color,
                intensity,
                radius: None,
                shadows: false,
                real: true,
            },
        }
    }

    /// Centre of mesh `index`'s world-space bounding box, or `None` past the last mesh.
    pub fn world_bounds_centre(&self, index: usize) -> Option<[f64; 3]> {
        self.meshes.get(index).map(|m| m.world_bounds.centre())
    }
}
