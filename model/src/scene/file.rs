//! The scene file's JSON shape (serde, unknown fields refused) and the checks that turn it
//! into a [`Scene`]: each failure names the file and the field (`meshes[0].albedo`).

use std::path::{Path, PathBuf};

use glam::DVec3;
use mrdome_protocol::{
    ColorTransferMode, ColorTransferSettings, Intrinsics, Pose, ReferenceSettings,
};
use serde::Deserialize;

use super::{
    Aabb, Environment, Keying, Light, MAX_FRAME_DIMENSION, Mesh, Phantom, PhantomShadow,
    PhantomShape, PhantomSpec, Scene, SceneError, Transform, Viewpoint, obj,
};
use crate::chroma_key::KeyParams;
use crate::lights::{MAX_LIGHTS, MAX_SHADOW_LAYERS, MAX_SHADOWED_LIGHTS, ShadowSettings};

/// How far a scene quaternion's norm may stray from 1 and still be renormalised: people type
/// these by hand (`[0, 0.7071, 0, 0.7071]`), but a norm off by more than 1 % is a typo.
const QUATERNION_TOLERANCE: f64 = 1e-2;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    name: String,
    #[serde(default)]
    backdrop_srgb: Option<BackdropFile>,
    #[serde(default)]
    ambient: Option<[f32; 3]>,
    #[serde(default)]
    light: Option<LightFile>,
    #[serde(default)]
    meshes: Vec<MeshFile>,
    #[serde(default)]
    viewpoint: Option<ViewpointFile>,
    #[serde(default)]
    color_transfer: Option<ColorTransferFile>,
    #[serde(default)]
    keying: Option<KeyingFile>,
    #[serde(default)]
    floor_y: Option<f32>,
    #[serde(default)]
    environment: Option<EnvironmentFile>,
    #[serde(default)]
    phantoms: Vec<PhantomSpec>,
    #[serde(default)]
    shadows: Option<ShadowsFile>,
    #[serde(default)]
    lights: Vec<mrdome_protocol::LightSpec>,
    #[serde(default)]
    fire: Option<FireFile>,
    #[serde(default)]
    surround: Option<SurroundFile>,
    #[serde(default)]
    under_load: Option<UnderLoadFile>,
}

/// How much cheaper a frame may get while the render thread is behind, every field optional.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UnderLoadFile {
    #[serde(default)]
    max_stride: Option<u32>,
}

/// A 360-degree surround: its image, the rest optional.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SurroundFile {
    #[serde(default)]
    image: Option<String>,
    /// A cube map instead: +x, -x, +y, -y, +z, -z.
    #[serde(default)]
    cube: Option<[String; 6]>,
    #[serde(default)]
    heading_degrees: Option<f64>,
    #[serde(default)]
    exposure: Option<f64>,
    #[serde(default)]
    centre: Option<[f64; 3]>,
    #[serde(default)]
    radius_m: Option<f64>,
}

/// A fire: where it stands; the rest optional.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FireFile {
    position: [f32; 3],
    #[serde(default)]
    particles: Option<usize>,
    #[serde(default)]
    groups: Option<usize>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    radius: Option<f32>,
    #[serde(default)]
    height: Option<f32>,
    #[serde(default)]
    intensity: Option<f32>,
    #[serde(default)]
    color: Option<[f32; 3]>,
    #[serde(default)]
    reach: Option<f32>,
}

/// Shadow-map size and PCF grid, each optional.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ShadowsFile {
    #[serde(default)]
    size: Option<u32>,
    #[serde(default)]
    pcf_grid: Option<u32>,
    #[serde(default)]
    people_hz: Option<f64>,
}

/// Visibility rays per vertex of the precomputed transfer unless the scene says otherwise
/// (about 2 % RMS error on the bunny, half a second once, then cached on disk).
const DEFAULT_TRANSFER_SAMPLES: u32 = 256;
/// More rays than this buy nothing measurable and cost minutes per mesh.
const MAX_TRANSFER_SAMPLES: u32 = 16384;
/// Median-cut lights of a point basis unless the scene says otherwise.
const DEFAULT_POINT_LIGHTS: usize = 4;
/// The fraction of the sphere a points+sh basis counts as bright: a sun and its glow.
const DEFAULT_BRIGHT_FRACTION: f64 = 0.01;
/// Half-life of the approach to each live environment capture: a jump in the room's light
/// shows in a quarter of a second, and the noise of captures a few times a second is averaged.
const DEFAULT_SMOOTHING_HALF_LIFE_S: f64 = 0.25;

/// The probe that names the scene's own surround (its image or cube, heading and exposure).
const SURROUND_PROBE: &str = "surround";

/// A probe (an equirectangular image relative to the scene file, or [`SURROUND_PROBE`]) or
/// radiance coefficients; the rest optional.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EnvironmentFile {
    #[serde(default)]
    probe: Option<PathBuf>,
    #[serde(default)]
    coefficients: Option<Vec<[f64; 3]>>,
    #[serde(default)]
    order: Option<usize>,
    #[serde(default)]
    window: Option<String>,
    #[serde(default)]
    intensity: Option<f64>,
    #[serde(default)]
    transfer_samples: Option<u32>,
    #[serde(default)]
    smoothing_half_life_s: Option<f64>,
    #[serde(default)]
    basis: Option<String>,
    #[serde(default)]
    lights: Option<usize>,
    #[serde(default)]
    bright_fraction: Option<f64>,
}

/// Every field optional; the defaults are [`KeyParams::default`]'s, keying and learning on.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyingFile {
    #[serde(default)]
    enabled: Option<bool>,
    #[serde(default)]
    similarity: Option<f64>,
    #[serde(default)]
    softness: Option<f64>,
    #[serde(default)]
    despill: Option<f64>,
    #[serde(default)]
    dark: Option<f64>,
    #[serde(default)]
    bright: Option<f64>,
    #[serde(default)]
    clean_specks: Option<bool>,
    #[serde(default)]
    learn: Option<bool>,
}

/// Every field optional; the defaults are [`ColorTransferSettings::default`]'s.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ColorTransferFile {
    #[serde(default)]
    enabled: Option<bool>,
    #[serde(default)]
    variance_blend: Option<f32>,
    #[serde(default)]
    mean_blend: Option<f32>,
    #[serde(default)]
    stride: Option<u32>,
    #[serde(default)]
    smoothing_half_life_s: Option<f32>,
    #[serde(default)]
    mode: Option<ColorTransferMode>,
    #[serde(default)]
    reference: Option<ReferenceSettings>,
    #[serde(default)]
    per_object: Option<bool>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum BackdropFile {
    Hex(String),
    Rgb([u8; 3]),
}

#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum LightFile {
    Directional {
        direction: [f32; 3],
        color: [f32; 3],
        intensity: f32,
        #[serde(default)]
        shadows: bool,
    },
    Point {
        position: [f32; 3],
        color: [f32; 3],
        intensity: f32,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MeshFile {
    id: String,
    #[serde(default)]
    name: Option<String>,
    obj: PathBuf,
    albedo: [f32; 3],
    #[serde(default)]
    translation: Option<[f32; 3]>,
    #[serde(default)]
    rotation: Option<[f32; 4]>,
    #[serde(default)]
    scale: Option<ScaleFile>,
    #[serde(default)]
    info: Option<String>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum ScaleFile {
    Uniform(f32),
    PerAxis([f32; 3]),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewpointFile {
    position: [f32; 3],
    target: [f32; 3],
    fov_y_degrees: f32,
    width: u32,
    height: u32,
}

/// The viewpoint of a scene that does not give one.
const DEFAULT_VIEWPOINT: ViewpointFile = ViewpointFile {
    position: [0.0, 1.6, 3.0],
    target: [0.0, 1.0, 0.0],
    fov_y_degrees: 60.0,
    width: 1280,
    height: 720,
};

/// Neutral mid grey, for scenes that do not name a backdrop.
const DEFAULT_BACKDROP_SRGB: [u8; 3] = [0x80, 0x80, 0x80];

/// Collects the file name for error messages while checking fields.
struct Checker<'a> {
    file: &'a Path,
}

impl Checker<'_> {
    fn fail<T>(
        &self,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Result<T, SceneError> {
        Err(SceneError::Invalid {
            file: self.file.to_owned(),
            field: field.into(),
            reason: reason.into(),
        })
    }

    fn error(&self, field: impl Into<String>, reason: impl Into<String>) -> SceneError {
        SceneError::Invalid {
            file: self.file.to_owned(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    fn finite<const N: usize>(&self, field: &str, v: [f32; N]) -> Result<[f32; N], SceneError> {
        if v.iter().all(|c| c.is_finite()) {
            Ok(v)
        } else {
            self.fail(
                field,
                format!("every component must be a finite number, got {v:?}"),
            )
        }
    }

    fn non_negative<const N: usize>(
        &self,
        field: &str,
        v: [f32; N],
    ) -> Result<[f32; N], SceneError> {
        let v = self.finite(field, v)?;
        if v.iter().all(|c| *c >= 0.0) {
            Ok(v)
        } else {
            self.fail(field, format!("must not be negative, got {v:?}"))
        }
    }

    fn light(&self, light: &LightFile) -> Result<Light, SceneError> {
        Ok(match *light {
            LightFile::Directional {
                direction,
                color,
                intensity,
                shadows,
            } => {
                let d = DVec3::from(self.finite("light.direction", direction)?.map(f64::from));
                if d.length() < 1e-6 {
                    return self.fail("light.direction", "must not be the zero vector");
                }
                Light::Directional {
                    direction: d.normalize().as_vec3().to_array(),
                    color: self.non_negative("light.color", color)?,
                    intensity: self.non_negative("light.intensity", [intensity])?[0],
                    shadows,
                }
            }
            LightFile::Point {
                position,
                color,
                intensity,
            } => Light::Point {
                position: self.finite("light.position", position)?,
                color: self.non_negative("light.color", color)?,
                intensity: self.non_negative("light.intensity", [intensity])?[0],
            },
        })
    }

    fn backdrop(&self, backdrop: &BackdropFile) -> Result<[u8; 3], SceneError> {
        match backdrop {
            BackdropFile::Rgb(rgb) => Ok(*rgb),
            BackdropFile::Hex(hex) => {
                let digits = hex
                    .strip_prefix('#')
                    .filter(|d| d.len() == 6 && d.is_ascii());
                let parsed = digits.and_then(|d| {
                    let byte = |i: usize| u8::from_str_radix(&d[i..i + 2], 16).ok();
                    Some([byte(0)?, byte(2)?, byte(4)?])
                });
                match parsed {
                    Some(rgb) => Ok(rgb),
                    None => self.fail(
                        "backdrop_srgb",
                        format!("expected \"#rrggbb\" or [r, g, b], got {hex:?}"),
                    ),
                }
            }
        }
    }

    fn transform(&self, field: &str, mesh: &MeshFile) -> Result<Transform, SceneError> {
        let translation = self.finite(
            &format!("{field}.translation"),
            mesh.translation.unwrap_or([0.0; 3]),
        )?;
        let rotation_field = format!("{field}.rotation");
        let q = self.finite(
            &rotation_field,
            mesh.rotation.unwrap_or([0.0, 0.0, 0.0, 1.0]),
        )?;
        let norm = q.iter().map(|c| f64::from(*c).powi(2)).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
            return self.fail(
                rotation_field,
                format!("must be a unit quaternion [x, y, z, w]; its norm is {norm}"),
            );
        }
        let rotation = q.map(|c| (f64::from(c) / norm) as f32);
        let scale_field = format!("{field}.scale");
        let scale = match mesh.scale {
            None => [1.0; 3],
            Some(ScaleFile::Uniform(s)) => [s; 3],
            Some(ScaleFile::PerAxis(s)) => s,
        };
        let scale = self.finite(&scale_field, scale)?;
        if scale.iter().any(|s| *s <= 0.0) {
            return self.fail(scale_field, format!("must be positive, got {scale:?}"));
        }
        Ok(Transform {
            translation,
            rotation,
            scale,
        })
    }

    fn mesh(&self, index: usize, mesh: &MeshFile, base_dir: &Path) -> Result<Mesh, SceneError> {
        let field = format!("meshes[{index}]");
        if mesh.id.trim().is_empty() {
            return self.fail(format!("{field}.id"), "must not be empty");
        }
        let albedo = self.finite(&format!("{field}.albedo"), mesh.albedo)?;
        if albedo.iter().any(|a| !(0.0..=1.0).contains(a)) {
            return self.fail(
                format!("{field}.albedo"),
                format!("each channel must be in [0, 1], got {albedo:?}"),
            );
        }
        let transform = self.transform(&field, mesh)?;
        let source = base_dir.join(&mesh.obj);
        let (vertices, indices) = obj::load(&source).or_else(|reason| {
            self.fail(
                format!("{field}.obj"),
                format!("{}: {reason}", source.display()),
            )
        })?;
        let world_from_model = transform.world_from_model();
        let mut world_bounds = Aabb {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        };
        for v in &vertices {
            let p = world_from_model.transform_point3(DVec3::from(v.position.map(f64::from)));
            world_bounds.min = DVec3::from(world_bounds.min).min(p).to_array();
            world_bounds.max = DVec3::from(world_bounds.max).max(p).to_array();
        }
        Ok(Mesh {
            id: mesh.id.clone(),
            name: mesh.name.clone().unwrap_or_else(|| mesh.id.clone()),
            info: mesh.info.clone(),
            source,
            albedo,
            transform,
            vertices,
            indices,
            world_bounds,
        })
    }

    fn color_transfer(
        &self,
        file: Option<&ColorTransferFile>,
    ) -> Result<ColorTransferSettings, SceneError> {
        let Some(f) = file else {
            return Ok(ColorTransferSettings::default());
        };
        let defaults = ColorTransferSettings::default();
        let settings = ColorTransferSettings {
            enabled: f.enabled.unwrap_or(defaults.enabled),
            variance_blend: f.variance_blend.unwrap_or(defaults.variance_blend),
            mean_blend: f.mean_blend.unwrap_or(defaults.mean_blend),
            stride: f.stride.unwrap_or(defaults.stride),
            smoothing_half_life_s: f
                .smoothing_half_life_s
                .unwrap_or(defaults.smoothing_half_life_s),
            mode: f.mode.unwrap_or(defaults.mode),
            reference: f.reference.unwrap_or(defaults.reference),
            per_object: f.per_object.unwrap_or(defaults.per_object),
        };
        // The protocol's checks, so a scene and a user's message agree on what is valid.
        match settings.validate() {
            Ok(()) => Ok(settings),
            Err(e) => self.fail("color_transfer", e.message()),
        }
    }

    fn keying(&self, file: Option<&KeyingFile>) -> Result<Keying, SceneError> {
        let d = KeyParams::default();
        let Some(f) = file else {
            return Ok(Keying {
                enabled: true,
                params: d,
                learn: true,
            });
        };
        let params = KeyParams {
            similarity: f.similarity.unwrap_or(d.similarity),
            softness: f.softness.unwrap_or(d.softness),
            despill: f.despill.unwrap_or(d.despill),
            dark: f.dark.unwrap_or(d.dark),
            bright: f.bright.unwrap_or(d.bright),
            clean_specks: f.clean_specks.unwrap_or(d.clean_specks),
        };
        match params.validate() {
            Ok(()) => Ok(Keying {
                enabled: f.enabled.unwrap_or(true),
                params,
                learn: f.learn.unwrap_or(true),
            }),
            Err(e) => self.fail("keying", e.to_string()),
        }
    }

    fn phantom(&self, index: usize, file: &PhantomSpec) -> Result<Phantom, SceneError> {
        use super::phantom::{
            DEFAULT_PHANTOM_ALBEDO, DEFAULT_PHANTOM_SUBDIVISIONS, MAX_PHANTOM_EXTENT_M,
            MAX_PHANTOM_SUBDIVISIONS, polygon_outline,
        };
        let field = |name: &str| format!("phantoms[{index}].{name}");
        let positive = |name: &str, size: &[f32]| {
            if size
                .iter()
                .all(|s| s.is_finite() && *s > 0.0 && *s <= MAX_PHANTOM_EXTENT_M)
            {
                Ok(())
            } else {
                self.fail(
                    field(name),
                    format!("must be positive, at most {MAX_PHANTOM_EXTENT_M} m, got {size:?}"),
                )
            }
        };
        let shape = match (&file.quad, &file.polygon, &file.cuboid) {
            (Some(quad), None, None) => {
                let center = self.finite(&field("quad.center"), quad.center)?;
                positive("quad.size", &quad.size)?;
                let subdivisions = quad.subdivisions.unwrap_or(DEFAULT_PHANTOM_SUBDIVISIONS);
                if !(1..=MAX_PHANTOM_SUBDIVISIONS).contains(&subdivisions) {
                    return self.fail(
                        field("quad.subdivisions"),
                        format!("must be 1 to {MAX_PHANTOM_SUBDIVISIONS}, got {subdivisions}"),
                    );
                }
                PhantomShape::Quad {
                    center,
                    size: quad.size,
                    subdivisions,
                }
            }
            (None, Some(polygon), None) => {
                let pose = polygon.pose;
                if !pose.position.iter().all(|v| v.is_finite()) {
                    return self.fail(
                        field("polygon.pose.position"),
                        format!(
                            "every component must be a finite number, got {:?}",
                            pose.position
                        ),
                    );
                }
                let q = glam::DQuat::from_array(pose.orientation);
                if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
                    return self.fail(
                        field("polygon.pose.orientation"),
                        format!(
                            "must be a unit quaternion [x, y, z, w], got {:?}",
                            pose.orientation
                        ),
                    );
                }
                let outline = polygon_outline(&polygon.points)
                    .map_err(|reason| self.error(field("polygon.points"), reason))?;
                let triangles = outline
                    .triangulate()
                    .map_err(|e| self.error(field("polygon.points"), e.to_string()))?;
                PhantomShape::Polygon {
                    pose: crate::outline::PlanePose {
                        position: pose.position,
                        orientation: q.normalize().to_array(),
                    },
                    points: outline.points,
                    triangles,
                }
            }
            (None, None, Some(cuboid)) => {
                let center = self.finite(&field("box.center"), cuboid.center)?;
                positive("box.size", &cuboid.size)?;
                let yaw_degrees = cuboid.yaw_degrees.unwrap_or(0.0);
                if !yaw_degrees.is_finite() {
                    return self.fail(
                        field("box.yaw_degrees"),
                        format!("must be a finite number, got {yaw_degrees}"),
                    );
                }
                PhantomShape::Box {
                    center,
                    size: cuboid.size,
                    yaw_degrees,
                }
            }
            _ => {
                return self.fail(
                    field("quad"),
                    "a phantom has exactly one shape: quad, polygon or box",
                );
            }
        };
        let albedo = file.albedo.unwrap_or([DEFAULT_PHANTOM_ALBEDO; 3]);
        if !albedo.iter().all(|a| (0.0..=1.0).contains(a)) {
            return self.fail(field("albedo"), format!("must be 0 to 1, got {albedo:?}"));
        }
        Ok(Phantom {
            id: file.id.clone(),
            kind: file.kind.unwrap_or(crate::outline::PhantomKind::Prop),
            shape,
            albedo,
        })
    }

    fn environment(
        &self,
        file: &EnvironmentFile,
        base_dir: &Path,
        meshes: &[Mesh],
        phantoms: &[Phantom],
        surround: Option<&crate::surround::Surround>,
    ) -> Result<Environment, SceneError> {
        use crate::sh::{self, ShCoefficients};
        let fail = |reason: String| self.fail("environment", reason);
        let order = file.order.unwrap_or(2);
        if !(1..=sh::basis::MAX_ORDER).contains(&order) {
            return fail(format!(
                "order must be 1 to {}, got {order}",
                sh::basis::MAX_ORDER
            ));
        }
        let window = match &file.window {
            Some(w) => w.parse().map_err(|e: sh::window::WindowParseError| {
                self.error("environment.window", e.to_string())
            })?,
            None => sh::window::Window::None,
        };
        let intensity = file.intensity.unwrap_or(1.0);
        if !(intensity.is_finite() && intensity >= 0.0) {
            return fail(format!(
                "intensity must be finite and >= 0, got {intensity}"
            ));
        }
        let half_life = file
            .smoothing_half_life_s
            .unwrap_or(DEFAULT_SMOOTHING_HALF_LIFE_S);
        if !(half_life.is_finite() && (0.0..=60.0).contains(&half_life)) {
            return fail(format!(
                "smoothing_half_life_s must be 0 to 60 seconds, got {half_life}"
            ));
        }
        let points = self.point_basis(file)?;
        let projection = sh::live::Projection {
            order,
            window,
            intensity,
            points,
        };
        let mut point_lights = Vec::new();
        let radiance = match (&file.probe, &file.coefficients) {
            (Some(probe), None) => {
                let map = if probe.as_os_str() == SURROUND_PROBE {
                    let surround = surround.ok_or_else(|| {
                        self.error(
                            "environment.probe",
                            "\"surround\" lights the scene with its surround, and it has none"
                                .to_string(),
                        )
                    })?;
                    surround
                        .world_map()
                        .map_err(|e| self.error("environment.probe", e.to_string()))?
                } else {
                    let path = base_dir.join(probe);
                    crate::surround::load_equirect(&path).map_err(|e| {
                        self.error("environment.probe", format!("{}: {e}", path.display()))
                    })?
                };
                let projected = projection
                    .project(&map)
                    .map_err(|e| self.error("environment", e.to_string()))?;
                point_lights = projected.lights;
                projected.radiance
            }
            (None, Some(_)) if points.is_some() => {
                return fail(
                    "a point basis needs a probe to find its lights in, not coefficients".into(),
                );
            }
            (None, Some(coefficients)) => {
                let have = sh::basis::coefficient_count(order);
                if coefficients.len() < have {
                    return fail(format!(
                        "order {order} needs {have} coefficients, got {}",
                        coefficients.len()
                    ));
                }
                let given = ShCoefficients::new(order, coefficients[..have].to_vec())
                    .map_err(|e| self.error("environment.coefficients", e.to_string()))?;
                projection
                    .finish(&given)
                    .map_err(|e| self.error("environment.window", e.to_string()))?
            }
            _ => return fail("give exactly one of probe and coefficients".into()),
        };
        let samples = file.transfer_samples.unwrap_or(DEFAULT_TRANSFER_SAMPLES);
        if samples > MAX_TRANSFER_SAMPLES {
            return fail(format!(
                "transfer_samples must be at most {MAX_TRANSFER_SAMPLES}, got {samples}"
            ));
        }
        // With the point basis alone there is no SH light to transfer.
        let sh_light = points.is_none_or(|p| p.with_sh);
        let transfer = (samples > 0 && sh_light)
            .then(|| {
                let params = sh::transfer::TransferParams {
                    order,
                    samples,
                    ..Default::default()
                };
                let cache = sh::cache::TransferCache::from_env();
                meshes
                    .iter()
                    .map(|mesh| {
                        let shape = mesh
                            .transfer_mesh()
                            .map_err(|e| self.error("environment.transfer", e.to_string()))?;
                        let (transfer, outcome) = cache
                            .load_or_compute(&shape, &params)
                            .map_err(|e| self.error("environment.transfer", e.to_string()))?;
                        tracing::info!(mesh = %mesh.id, ?outcome, "precomputed transfer");
                        Ok(transfer)
                    })
                    .collect::<Result<Vec<_>, SceneError>>()
            })
            .transpose()?;
        let phantom_shadows = match (&transfer, phantoms.is_empty()) {
            (Some(_), false) => self.phantom_shadows(meshes, phantoms, order, samples)?,
            _ => Vec::new(),
        };
        Ok(Environment {
            order,
            projection,
            smoothing_half_life_s: half_life,
            radiance: radiance.as_slice().to_vec(),
            transfer,
            transfer_samples: samples,
            phantom_shadows,
            point_lights,
        })
    }

    /// The environment's `basis`: `sh` (the default: no point lights), `points` or
    /// `points+sh`, with `lights` (default 4) and `bright_fraction` (default 0.01).
    fn point_basis(
        &self,
        file: &EnvironmentFile,
    ) -> Result<Option<crate::sh::live::PointBasis>, SceneError> {
        let with_sh = match file.basis.as_deref().unwrap_or("sh") {
            "sh" => {
                if file.lights.is_some() || file.bright_fraction.is_some() {
                    return self.fail(
                        "environment.lights",
                        "lights and bright_fraction need basis \"points\" or \"points+sh\"",
                    );
                }
                return Ok(None);
            }
            "points" => false,
            "points+sh" => true,
            other => {
                return self.fail(
                    "environment.basis",
                    format!("expected \"sh\", \"points\" or \"points+sh\", got {other:?}"),
                );
            }
        };
        let count = file.lights.unwrap_or(DEFAULT_POINT_LIGHTS);
        let most = MAX_SHADOWED_LIGHTS;
        if !(1..=most).contains(&count) {
            return self.fail(
                "environment.lights",
                format!("must be 1 to {most} (each casts shadows), got {count}"),
            );
        }
        let bright_fraction = file.bright_fraction.unwrap_or(DEFAULT_BRIGHT_FRACTION);
        if !(bright_fraction > 0.0 && bright_fraction < 1.0) {
            return self.fail(
                "environment.bright_fraction",
                format!("must be above 0 and below 1, got {bright_fraction}"),
            );
        }
        Ok(Some(crate::sh::live::PointBasis {
            count,
            with_sh,
            bright_fraction,
        }))
    }

    /// The scene's `under_load`: the colour statistics' stride may grow to 4 unless it says
    /// otherwise.
    fn under_load(&self, file: Option<&UnderLoadFile>) -> Result<super::UnderLoad, SceneError> {
        let max_stride = file
            .and_then(|f| f.max_stride)
            .unwrap_or(super::UnderLoad::default().max_stride);
        if !(1..=mrdome_protocol::MAX_STATS_STRIDE).contains(&max_stride) {
            return self.fail(
                "under_load.max_stride",
                format!(
                    "must be 1 (never coarser) to {}, got {max_stride}",
                    mrdome_protocol::MAX_STATS_STRIDE
                ),
            );
        }
        Ok(super::UnderLoad { max_stride })
    }

    /// The scene's `fire`: 400 particles, 8 light groups, seed 1, a 0.2 m base, 0.7 m high,
    /// 4 W/sr of warm light reaching 6 m, unless it says otherwise.
    fn fire(&self, file: &FireFile) -> Result<crate::fire::FireSettings, SceneError> {
        use crate::fire::{MAX_GROUPS, MAX_PARTICLES};
        let position = self.finite("fire.position", file.position)?;
        let particles = file.particles.unwrap_or(400);
        if !(1..=MAX_PARTICLES).contains(&particles) {
            return self.fail(
                "fire.particles",
                format!("must be 1 to {MAX_PARTICLES}, got {particles}"),
            );
        }
        let groups = file.groups.unwrap_or(8);
        if !(1..=MAX_GROUPS).contains(&groups) {
            return self.fail(
                "fire.groups",
                format!("must be 1 to {MAX_GROUPS}, got {groups}"),
            );
        }
        let positive = |field: &str, v: Option<f32>, default: f32| -> Result<f64, SceneError> {
            let v = v.unwrap_or(default);
            if v.is_finite() && v > 0.0 {
                Ok(f64::from(v))
            } else {
                self.fail(field, format!("must be a positive number, got {v}"))
            }
        };
        Ok(crate::fire::FireSettings {
            position: position.map(f64::from),
            particles,
            groups,
            seed: file.seed.unwrap_or(1),
            radius: positive("fire.radius", file.radius, 0.2)?,
            height: positive("fire.height", file.height, 0.7)?,
            intensity: f64::from(
                self.non_negative("fire.intensity", [file.intensity.unwrap_or(4.0)])?[0],
            ),
            color: self
                .non_negative("fire.color", file.color.unwrap_or([1.0, 0.55, 0.2]))?
                .map(f64::from),
            reach: positive("fire.reach", file.reach, 6.0)?,
        })
    }

    /// The scene's `shadows` block: map size 64 to 4096 texels (2048), PCF grid 1, 2 or 4
    /// (1: one bilinear comparison), and people's redraws per second, 0 to 1000 (15; 0: every
    /// frame).
    fn shadows(&self, file: Option<&ShadowsFile>) -> Result<ShadowSettings, SceneError> {
        let defaults = ShadowSettings::default();
        let size = file.and_then(|f| f.size).unwrap_or(defaults.size);
        if !(64..=4096).contains(&size) {
            return self.fail(
                "shadows.size",
                format!("must be 64 to 4096 texels, got {size}"),
            );
        }
        let pcf_grid = file.and_then(|f| f.pcf_grid).unwrap_or(defaults.pcf_grid);
        if ![1, 2, 4].contains(&pcf_grid) {
            return self.fail(
                "shadows.pcf_grid",
                format!("must be 1, 2 or 4, got {pcf_grid}"),
            );
        }
        let people_hz = file.and_then(|f| f.people_hz).unwrap_or(defaults.people_hz);
        if !(0.0..=1000.0).contains(&people_hz) {
            return self.fail(
                "shadows.people_hz",
                format!("must be 0 to 1000 redraws a second, got {people_hz}"),
            );
        }
        Ok(ShadowSettings {
            size,
            pcf_grid,
            people_hz,
        })
    }

    /// Every phantom of `specs`, checked, each id used once.
    fn phantoms(&self, specs: &[PhantomSpec]) -> Result<Vec<Phantom>, SceneError> {
        let mut phantoms: Vec<Phantom> = Vec::with_capacity(specs.len());
        for (index, spec) in specs.iter().enumerate() {
            if phantoms.iter().any(|p| p.id == spec.id) {
                return self.fail(
                    format!("phantoms[{index}].id"),
                    format!("{:?} is used by an earlier phantom", spec.id),
                );
            }
            phantoms.push(self.phantom(index, spec)?);
        }
        Ok(phantoms)
    }

    /// Each phantom vertex's transfer with every mesh as occluder, and without.
    fn phantom_shadows(
        &self,
        meshes: &[Mesh],
        phantoms: &[Phantom],
        order: usize,
        samples: u32,
    ) -> Result<Vec<PhantomShadow>, SceneError> {
        use crate::sh::{bvh::Bvh, transfer};
        let fail = |e: crate::sh::ShError| self.error("environment.transfer", e.to_string());
        let mut positions: Vec<[f64; 3]> = Vec::new();
        let mut indices: Vec<u32> = Vec::new();
        for mesh in meshes {
            let base = positions.len() as u32;
            positions.extend(mesh.vertices.iter().map(|v| mesh.to_world(v.position)));
            indices.extend(mesh.indices.iter().map(|i| base + i));
        }
        let params = transfer::TransferParams {
            order,
            samples,
            ..Default::default()
        };
        let occluder = Bvh::new(&positions, &indices).map_err(fail)?;
        // Nothing occludes the free transfer: an empty scene.
        let nothing = Bvh::new(&[], &[]).map_err(fail)?;
        phantoms
            .iter()
            .map(|p| {
                let mesh = p.mesh();
                let points: Vec<[f64; 3]> =
                    mesh.positions.iter().map(|q| q.map(f64::from)).collect();
                let normals: Vec<[f64; 3]> =
                    mesh.normals.iter().map(|n| n.map(f64::from)).collect();
                let offset = transfer::ray_offset(&points).max(transfer::ray_offset(&positions));
                Ok(PhantomShadow {
                    occluded: transfer::Transfer::compute_at(
                        &occluder, offset, &points, &normals, &params,
                    )
                    .map_err(fail)?,
                    free: transfer::Transfer::compute_at(
                        &nothing, offset, &points, &normals, &params,
                    )
                    .map_err(fail)?,
                })
            })
            .collect()
    }

    fn viewpoint(&self, v: &ViewpointFile) -> Result<Viewpoint, SceneError> {
        let position = self.finite("viewpoint.position", v.position)?;
        let target = self.finite("viewpoint.target", v.target)?;
        if !(v.fov_y_degrees > 0.0 && v.fov_y_degrees < 180.0) {
            return self.fail(
                "viewpoint.fov_y_degrees",
                format!("must be in (0, 180), got {}", v.fov_y_degrees),
            );
        }
        for (name, size) in [("width", v.width), ("height", v.height)] {
            if size == 0 || size > MAX_FRAME_DIMENSION {
                return self.fail(
                    format!("viewpoint.{name}"),
                    format!("must be in 1..={MAX_FRAME_DIMENSION}, got {size}"),
                );
            }
        }
        let intrinsics = Intrinsics::from_vertical_fov(v.width, v.height, v.fov_y_degrees);
        let Some(pose) = Pose::look_at(position, target, intrinsics) else {
            return self.fail(
                "viewpoint.target",
                "must differ from position and not lie straight above or below it",
            );
        };
        Ok(Viewpoint {
            position,
            target,
            fov_y_degrees: v.fov_y_degrees,
            width: v.width,
            height: v.height,
            orientation: pose.orientation,
        })
    }
}

/// `scene` with the phantoms `specs` in place of its own, checked as a scene file's are, their
/// shadows in the environment light computed as loading computes them; errors name `file`.
pub(super) fn with_phantoms(
    scene: &Scene,
    specs: &[PhantomSpec],
    file: &Path,
) -> Result<Scene, SceneError> {
    let check = Checker { file };
    let phantoms = check.phantoms(specs)?;
    let mut next = scene.clone();
    if let Some(environment) = &mut next.environment {
        environment.phantom_shadows = match (&environment.transfer, phantoms.is_empty()) {
            (Some(_), false) => check.phantom_shadows(
                &scene.meshes,
                &phantoms,
                environment.order,
                environment.transfer_samples,
            )?,
            _ => Vec::new(),
        };
    }
    next.phantoms = phantoms;
    Ok(next)
}

/// Parses and validates scene JSON; `file` names the source in errors, mesh paths are
/// relative to `base_dir`.
pub(super) fn parse(json: &str, base_dir: &Path, file: &Path) -> Result<Scene, SceneError> {
    let raw: SceneFile = serde_json::from_str(json).map_err(|source| SceneError::Parse {
        file: file.to_owned(),
        source,
    })?;
    let check = Checker { file };
    let mut meshes: Vec<Mesh> = Vec::with_capacity(raw.meshes.len());
    for (index, mesh) in raw.meshes.iter().enumerate() {
        if meshes.iter().any(|m| m.id == mesh.id) {
            return check.fail(
                format!("meshes[{index}].id"),
                format!("{:?} is used by an earlier mesh", mesh.id),
            );
        }
        meshes.push(check.mesh(index, mesh, base_dir)?);
    }
    let phantoms = check.phantoms(&raw.phantoms)?;
    let surround = raw
        .surround
        .as_ref()
        .map(|s| {
            let (heading, exposure) = (s.heading_degrees.unwrap_or(0.0), s.exposure.unwrap_or(1.0));
            let loaded = match (&s.image, &s.cube) {
                (Some(image), None) => {
                    let path = base_dir.join(image);
                    crate::surround::Surround::load(&path, heading, exposure).map_err(|e| {
                        check.error("surround.image", format!("{}: {e}", path.display()))
                    })
                }
                (None, Some(cube)) => {
                    let paths = cube.clone().map(|p| base_dir.join(p));
                    crate::surround::Surround::load_cube(
                        &paths.each_ref().map(|p| p.as_path()),
                        heading,
                        exposure,
                    )
                    .map_err(|e| check.error("surround.cube", e.to_string()))
                }
                _ => Err(check.error(
                    "surround",
                    "give either an equirectangular `image` or a `cube` of six faces".to_string(),
                )),
            }?;
            loaded
                .placed(s.centre.unwrap_or([0.0; 3]), s.radius_m)
                .map_err(|e| check.error("surround", e.to_string()))
        })
        .transpose()?;
    let environment = raw
        .environment
        .as_ref()
        .map(|e| check.environment(e, base_dir, &meshes, &phantoms, surround.as_ref()))
        .transpose()?;
    let light = raw.light.as_ref().map(|l| check.light(l)).transpose()?;
    let mut light_specs: Vec<mrdome_protocol::LightSpec> =
        light.iter().map(Scene::light_spec).collect();
    for (index, spec) in raw.lights.iter().enumerate() {
        let field = format!("lights[{index}]");
        spec.validate()
            .map_err(|e| check.error(field.as_str(), e.message()))?;
        if light_specs.iter().any(|l| l.id() == spec.id()) {
            return check.fail(
                field,
                format!(
                    "id {:?} is used by another light (the single `light` is \"light\")",
                    spec.id()
                ),
            );
        }
        light_specs.push(spec.clone());
    }
    let fire = raw.fire.as_ref().map(|f| check.fire(f)).transpose()?;
    let mut lights = Scene::direct_lights(
        &light_specs,
        environment.as_ref().map_or(&[][..], |e| &e.point_lights),
    );
    if let Some(settings) = fire {
        let mut f = crate::fire::Fire::new(settings);
        let particles = f.particles(0.0);
        lights.extend(f.lights(&particles));
    }
    if lights.len() > MAX_LIGHTS {
        return check.fail(
            "environment.lights",
            format!("at most {MAX_LIGHTS} lights in all"),
        );
    }
    let layers: usize = lights.iter().map(crate::lights::shadow_layers).sum();
    if layers > MAX_SHADOW_LAYERS {
        return check.fail(
            "lights",
            format!(
                "the lights need {layers} shadow maps, at most {MAX_SHADOW_LAYERS} fit (a point light or a spot over 120 degrees takes 6, other lights 1)"
            ),
        );
    }
    Ok(Scene {
        name: raw.name,
        backdrop_srgb: raw
            .backdrop_srgb
            .as_ref()
            .map_or(Ok(DEFAULT_BACKDROP_SRGB), |b| check.backdrop(b))?,
        ambient: check.non_negative("ambient", raw.ambient.unwrap_or([0.0; 3]))?,
        light,
        light_specs,
        lights,
        fire,
        shadow_settings: check.shadows(raw.shadows.as_ref())?,
        meshes,
        viewpoint: check.viewpoint(raw.viewpoint.as_ref().unwrap_or(&DEFAULT_VIEWPOINT))?,
        color_transfer: check.color_transfer(raw.color_transfer.as_ref())?,
        keying: check.keying(raw.keying.as_ref())?,
        environment,
        phantoms,
        surround,
        under_load: check.under_load(raw.under_load.as_ref())?,
        floor_y: match raw.floor_y {
            Some(y) if !y.is_finite() || y.abs() > 1000.0 => {
                return check.fail(
                    "floor_y",
                    format!("must be finite and within 1000 m, got {y}"),
                );
            }
            y => y.unwrap_or(0.0),
        },
    })
}
