//! The colour-statistics passes of the Reinhard transfer (`shaders/src/color_stats.wgsl`,
//! `color_reduce.wgsl`): l-alpha-beta mean and variance of the camera frame and of the render,
//! reduced on the GPU into a small [`TRANSFER_BYTES`] block that the composite reads in the
//! same submission and that is read back with the frame's pixels.
//!
//! Stage 1 is one dispatch; each invocation folds up to [`MAX_ROWS_PER_INVOCATION`] rows of
//! one grid column (four adjacent pixel columns at stride 1) into Welford accumulators for both
//! images. A user's frame is read where the composite reads it (the chroma key's output, or
//! the camera buffer), four pixels per load, with no copy made for the statistics; frames
//! larger than a storage binding (stand-alone statistics) are read from a texture copy
//! instead ([`CameraSource`]). Stage 2 merges the partials with Chan's formula,
//! smooths the reference statistics with the caller's history and computes the transfer. The
//! matrices come from [`color_transfer::Matrices`](mrdome_model::color_transfer::Matrices) (inverses
//! computed in f64, the log10 matrices rescaled for log2) as pipeline constants.

use std::num::NonZeroU64;

use mrdome_protocol::fisheye::{FisheyeModel, RIM_TOLERANCE};
use mrdome_protocol::{MAX_STATS_STRIDE, Pose};
use wgpu::util::DeviceExt;

use super::camera_texture;
use super::projection::PixelRect;
use mrdome_model::color_transfer::{LMS_FLOOR, MAX_OBJECTS, Mat3, Matrices, SurfaceTriangle};

/// Invocations per stage-1 workgroup, along the grid's columns.
const STATS_WORKGROUP: u32 = 64;
/// Bounds on the rows one invocation folds: enough to amortise an invocation's cost on a CPU
/// rasteriser, few enough (at most 1024 samples) that f32 Welford stays exact to ~1e-6.
const MIN_ROWS_PER_INVOCATION: u32 = 16;
const MAX_ROWS_PER_INVOCATION: u32 = 256;
/// Aim for about this many workgroups: enough for every CPU core (lavapipe runs one workgroup
/// per thread at a time), few enough that the partials stay few for the one-workgroup reduce.
const TARGET_WORKGROUPS: u32 = 32;
pub(super) const PARTIAL_BYTES: u64 = 96;
/// Size of the `Transfer` block that `color_reduce.wgsl` writes: 18 vec4s, then one
/// `ObjectMap` (6 vec4s) per object.
pub(super) const TRANSFER_BYTES: u64 = (18 + 6 * MAX_OBJECTS as u64) * 16;
/// Bytes of one object's moments in the object partials.
const MOMENTS_BYTES: u64 = 32;
/// Bytes bound for each params block (at most this; each lives at its own 256-byte-aligned
/// uniform offset).
pub(super) const PARAMS_BYTES: u64 = 192;
/// Phantom triangles the statistics look for at most (`surfaces` in `color_stats.wgsl`: a
/// quad has two, a box twelve, a polygon of n points n - 2); a scene's later ones are left out
/// of its reference region.
pub const MAX_SURFACES: usize = 64;
/// Bytes of the surfaces uniform: three vec4 a triangle.
const SURFACES_BYTES: u64 = MAX_SURFACES as u64 * 48;

/// `Params` of `color_stats.wgsl`.
#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct StatsParams {
    size: [u32; 2],
    stride: u32,
    rows_per_invocation: u32,
    lane_columns: u32,
    sample_rows: u32,
    partials_per_row_group: u32,
    /// 1 when the camera frame is the chroma key's output: only real pixels (matte >= 0.5)
    /// count.
    keyed: u32,
    render_min: [u32; 2],
    render_max: [u32; 2],
    /// Pixels per row of the camera buffer (the texture ignores it).
    pitch: u32,
    /// 1 when the view's real depth holds its people's imposters.
    people: u32,
    /// Phantom triangles to look for in the surfaces uniform.
    surface_count: u32,
    /// 1: the render's pixels are also counted object by object (the view's object target).
    objects: u32,
    /// The camera ray through pixel (x, y)'s centre: from `ray_origin` along
    /// `ray_base + (x + 0.5) ray_x + (y + 0.5) ray_y`.
    ray_origin: [f32; 4],
    ray_base: [f32; 4],
    ray_x: [f32; 4],
    ray_y: [f32; 4],
    /// A fisheye lens ([`LensRays`]): all zero for a pinhole.
    lens: LensRays,
}
const _: () = assert!(size_of::<StatsParams>() as u64 == PARAMS_BYTES);

/// Where stage 1 reads the camera frame.
#[derive(Debug, Clone, Copy)]
pub(super) enum CameraSource<'a> {
    /// A storage buffer of packed sRGB RGBA8 words in rows of `pitch` pixels.
    Buffer {
        buffer: &'a wgpu::Buffer,
        pitch: u32,
    },
    /// A texture, four pixels per texel, which the caller fills each frame.
    Texture(&'a super::camera_texture::CameraTexture),
}

/// Every pipeline constant of `color_space.wgsl` (`<matrix>_<row><column>`, and `lms_floor`),
/// from [`Matrices`] in f64: the log10 matrices rescaled for log2 (log10 x = log2 x / log2 10),
/// the inverses computed, never copied. Every pipeline that appends the part sets all of them:
/// wgpu refuses a constant the module does not declare, and wants a value for each one without
/// a default that the entry point reaches; one it does not reach is compiled out.
pub(super) fn color_space_constants() -> Vec<(String, f64)> {
    let m = Matrices::default();
    let log2_10 = 10f64.log2();
    let scaled = |a: &Mat3, k: f64| -> Mat3 { a.map(|row| row.map(|x| x * k)) };
    let matrices: [(&str, Mat3); 4] = [
        ("lms_from_rgb", m.lms_from_rgb),
        ("rgb_from_lms", m.rgb_from_lms),
        (
            "lab_from_log2_lms",
            scaled(&m.lab_from_log_lms, 1.0 / log2_10),
        ),
        ("log2_lms_from_lab", scaled(&m.log_lms_from_lab, log2_10)),
    ];
    let mut constants = Vec::new();
    for (name, matrix) in &matrices {
        for (r, row) in matrix.iter().enumerate() {
            for (c, value) in row.iter().enumerate() {
                constants.push((format!("{name}_{r}{c}"), *value));
            }
        }
    }
    constants.push(("lms_floor".to_owned(), LMS_FLOOR));
    constants
}

/// The stage-1 dispatch of one frame and the partials it writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Plan {
    pub params: StatsParams,
    pub groups: [u32; 2],
    pub partial_count: u32,
}

/// Lays out the statistics grid of a `width` x `height` frame at `stride`; `render` is where
/// the render was drawn (`None`: no render statistics). At stride 1 each invocation takes four
/// adjacent columns (one camera texel); rows are shared out so that there are about
/// [`TARGET_WORKGROUPS`] workgroups.
pub(super) fn plan(width: u32, height: u32, stride: u32, render: Option<PixelRect>) -> Plan {
    let stride = stride.clamp(1, MAX_STATS_STRIDE);
    let lane_columns = if stride == 1 {
        width.div_ceil(camera_texture::PIXELS_PER_TEXEL)
    } else {
        width.div_ceil(stride)
    };
    let sample_rows = height.div_ceil(stride);
    let groups_x = lane_columns.div_ceil(STATS_WORKGROUP);
    let per_row_group = groups_x * STATS_WORKGROUP;
    let rows_per_invocation = sample_rows
        .div_ceil(TARGET_WORKGROUPS.div_ceil(groups_x))
        .clamp(MIN_ROWS_PER_INVOCATION, MAX_ROWS_PER_INVOCATION);
    let groups_y = sample_rows.div_ceil(rows_per_invocation);
    let (render_min, render_max) = match render {
        Some(r) => ([r.x, r.y], [r.x + r.width, r.y + r.height]),
        None => ([0, 0], [0, 0]),
    };
    Plan {
        params: StatsParams {
            size: [width, height],
            stride,
            rows_per_invocation,
            lane_columns,
            sample_rows,
            partials_per_row_group: per_row_group,
            keyed: 0,
            render_min,
            render_max,
            pitch: width,
            people: 0,
            surface_count: 0,
            objects: 0,
            ray_origin: [0.0; 4],
            ray_base: [0.0; 4],
            ray_x: [0.0; 4],
            ray_y: [0.0; 4],
            lens: LensRays::PINHOLE,
        },
        groups: [groups_x, groups_y],
        partial_count: groups_y * per_row_group,
    }
}

impl Plan {
    /// The same plan over a keyed frame: the video's statistics take only its real pixels.
    pub(super) fn keyed(mut self) -> Self {
        self.params.keyed = 1;
        self
    }

    /// The same plan counting the render's pixels object by object too.
    pub(super) fn with_objects(mut self, objects: bool) -> Self {
        self.params.objects = u32::from(objects);
        self
    }

    /// Whether the render's pixels are counted object by object.
    pub(super) fn objects(&self) -> bool {
        self.params.objects != 0
    }

    /// Phantoms stage 1 looks for.
    pub(super) fn surface_count(&self) -> u32 {
        self.params.surface_count
    }

    /// Whether the region's rays are a fisheye lens's (and so its pipeline the lens's).
    pub(super) fn through_lens(&self) -> bool {
        self.params.lens.axis[3] != 0.0
    }

    /// Whether stage 1 looks for people or phantoms (and so runs the region's pipeline).
    pub(super) fn has_region(&self) -> bool {
        self.params.people != 0 || self.params.surface_count != 0
    }

    /// The same plan reading a camera buffer of `pitch` pixels per row.
    pub(super) fn with_pitch(mut self, pitch: u32) -> Self {
        self.params.pitch = pitch;
        self
    }

    /// The same plan with the reference region's inputs: whether the view's real depth holds
    /// people, and the camera's rays to look for `surface_count` phantoms with.
    pub(super) fn with_region(mut self, people: bool, surface_count: u32, pose: &Pose) -> Self {
        let rays = pixel_rays(pose);
        let p = &mut self.params;
        p.people = u32::from(people);
        p.surface_count = surface_count.min(MAX_SURFACES as u32);
        [p.ray_origin, p.ray_base, p.ray_x, p.ray_y] = rays;
        p.lens = LensRays::of(pose);
        self
    }
}

/// Newton steps `color_stats.wgsl` takes to invert a Kannala–Brandt lens's `θ_d(θ)`, from
/// `θ = θ_d`: the region is a yes or no per pixel, and the steps converge in f32 well within
/// them for the lenses `Pose::fisheye` accepts with moderate k.
const LENS_NEWTON_STEPS: f32 = 8.0;

/// The fisheye lens that turns `color_stats.wgsl`'s pinhole rays into the lens's
/// (`Params::lens_*`).
#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub(super) struct LensRays {
    /// The optical axis in the world; w: 1 for a fisheye.
    axis: [f32; 4],
    /// fx, fy, cx, cy.
    intrinsics: [f32; 4],
    /// k1..k4.
    k: [f32; 4],
    /// The largest θ_d inside the image circle, the largest θ, Newton steps.
    limits: [f32; 4],
}

impl LensRays {
    const PINHOLE: Self = Self {
        axis: [0.0; 4],
        intrinsics: [0.0; 4],
        k: [0.0; 4],
        limits: [0.0; 4],
    };

    /// `pose`'s lens; [`Self::PINHOLE`] for a pinhole, or for a lens that validation refuses
    /// (whose frames are refused before any statistics).
    fn of(pose: &Pose) -> Self {
        let Ok(Some(camera)) = pose.fisheye() else {
            return Self::PINHOLE;
        };
        let (k, steps) = match camera.model() {
            FisheyeModel::Equidistant { .. } => ([0.0; 4], 0.0),
            FisheyeModel::KannalaBrandt { k, .. } => (k.map(|k| k as f32), LENS_NEWTON_STEPS),
        };
        let model = camera.model();
        let max_theta = camera.max_theta();
        let rim = (1.0 + RIM_TOLERANCE) * model.theta_d(max_theta);
        let axis = pose.rotate_to_world([0.0, 0.0, -1.0]);
        let i = pose.intrinsics;
        Self {
            axis: [axis[0] as f32, axis[1] as f32, axis[2] as f32, 1.0],
            intrinsics: [i.fx, i.fy, i.cx, i.cy],
            k,
            limits: [rim as f32, max_theta as f32, steps, 0.0],
        }
    }
}

/// The camera ray through pixel coordinates (u, v) of `pose`, as `Pose::pixel_ray` makes it
/// (before normalising): `R ((u - cx) / fx, -(v - cy) / fy, -1)`, which is linear in u and v:
/// `[origin, base, per u, per v]`, composed in f64.
pub(super) fn pixel_rays(pose: &Pose) -> [[f32; 4]; 4] {
    let k = pose.intrinsics;
    let (fx, fy) = (f64::from(k.fx), f64::from(k.fy));
    let (cx, cy) = (f64::from(k.cx), f64::from(k.cy));
    let r = |v: [f64; 3]| {
        let w = pose.rotate_to_world(v);
        [w[0] as f32, w[1] as f32, w[2] as f32, 0.0]
    };
    let o = pose.position;
    [
        [o[0], o[1], o[2], 0.0],
        r([-cx / fx, cy / fy, -1.0]),
        r([1.0 / fx, 0.0, 0.0]),
        r([0.0, -1.0 / fy, 0.0]),
    ]
}

/// The surfaces uniform of `color_stats.wgsl` for `triangles` (the first [`MAX_SURFACES`]):
/// per triangle its first corner and its two edges from it.
pub(super) fn surfaces_uniform(triangles: &[SurfaceTriangle]) -> [[f32; 4]; 3 * MAX_SURFACES] {
    let mut out = [[0.0; 4]; 3 * MAX_SURFACES];
    for (i, t) in triangles.iter().take(MAX_SURFACES).enumerate() {
        let [a, b, c] = t.corners;
        let f = |v: [f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32, 0.0];
        out[3 * i] = f(a);
        out[3 * i + 1] = f([b[0] - a[0], b[1] - a[1], b[2] - a[2]]);
        out[3 * i + 2] = f([c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
    }
    out
}

/// Bytes of partials the largest plan of any stride needs.
pub(super) fn partials_bytes(width: u32, height: u32) -> u64 {
    (1..=MAX_STATS_STRIDE)
        .map(|s| u64::from(plan(width, height, s, None).partial_count))
        .max()
        .unwrap_or(0)
        .max(1)
        * PARTIAL_BYTES
}

/// Bytes of the object partials the largest plan needs: every object's moments per partial.
pub(super) fn object_partials_bytes(width: u32, height: u32) -> u64 {
    partials_bytes(width, height) / PARTIAL_BYTES * MAX_OBJECTS as u64 * MOMENTS_BYTES
}

/// The pipelines, made once per renderer: stage 1 reading a camera buffer or a texture, and
/// stage 2; and the scene's phantoms, where the reference region looks for them.
#[derive(Debug)]
pub(super) struct ColorStatsPass {
    pub(super) surfaces: wgpu::Buffer,
    /// Phantoms in `surfaces`.
    pub(super) surface_count: u32,
    pub(super) stats: wgpu::ComputePipeline,
    /// Stage 1 reading a camera buffer with the reference region's code compiled in (`REGION`),
    /// for views with people or phantoms to look for.
    pub(super) stats_region: wgpu::ComputePipeline,
    /// The same, counting the render's pixels object by object too (`OBJECTS`).
    pub(super) stats_objects: wgpu::ComputePipeline,
    /// The reference region along a fisheye lens's rays.
    pub(super) stats_lens: wgpu::ComputePipeline,
    pub(super) stats_layout: wgpu::BindGroupLayout,
    pub(super) stats_texture: wgpu::ComputePipeline,
    pub(super) stats_texture_layout: wgpu::BindGroupLayout,
    pub(super) reduce: wgpu::ComputePipeline,
    pub(super) reduce_layout: wgpu::BindGroupLayout,
}

fn entry(binding: u32, ty: wgpu::BindingType) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty,
        count: None,
    }
}

/// A buffer binding type with a minimum size.
pub(super) fn buffer_type(ty: wgpu::BufferBindingType, min: u64) -> wgpu::BindingType {
    wgpu::BindingType::Buffer {
        ty,
        has_dynamic_offset: false,
        min_binding_size: NonZeroU64::new(min),
    }
}

const READ_ONLY: wgpu::BufferBindingType = wgpu::BufferBindingType::Storage { read_only: true };
const READ_WRITE: wgpu::BufferBindingType = wgpu::BufferBindingType::Storage { read_only: false };

fn pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &'static str,
    layout: &wgpu::BindGroupLayout,
    constants: &[(String, f64)],
) -> wgpu::ComputePipeline {
    let constants: Vec<(&str, f64)> = constants.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    super::wgpu_util::compute_pipeline(device, label, source, layout, &constants)
}

impl ColorStatsPass {
    /// The pipelines, looking for the phantoms `surfaces` in the reference region.
    pub fn new(device: &wgpu::Device, surfaces: &[SurfaceTriangle]) -> Self {
        let uniform = wgpu::BufferBindingType::Uniform;
        // Binding 1, the camera frame, is a storage buffer or a texture; the rest is shared.
        let stats_layout_with = |label, camera: wgpu::BindingType| {
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &[
                    entry(0, buffer_type(uniform, PARAMS_BYTES)),
                    entry(1, camera),
                    entry(
                        2,
                        wgpu::BindingType::Texture {
                            sample_type: wgpu::TextureSampleType::Float { filterable: false },
                            view_dimension: wgpu::TextureViewDimension::D2,
                            multisampled: false,
                        },
                    ),
                    entry(3, buffer_type(uniform, 256 * 4)),
                    entry(4, buffer_type(READ_WRITE, PARTIAL_BYTES)),
                    entry(5, buffer_type(uniform, SURFACES_BYTES)),
                    entry(
                        6,
                        wgpu::BindingType::Texture {
                            sample_type: wgpu::TextureSampleType::Depth,
                            view_dimension: wgpu::TextureViewDimension::D2,
                            multisampled: false,
                        },
                    ),
                    entry(
                        7,
                        wgpu::BindingType::Texture {
                            sample_type: wgpu::TextureSampleType::Uint,
                            view_dimension: wgpu::TextureViewDimension::D2,
                            multisampled: false,
                        },
                    ),
                    entry(8, buffer_type(READ_WRITE, MOMENTS_BYTES)),
                ],
            })
        };
        let stats_layout = stats_layout_with("color stats", buffer_type(READ_ONLY, 16));
        let stats_texture_layout = stats_layout_with(
            "color stats, camera texture",
            wgpu::BindingType::Texture {
                sample_type: wgpu::TextureSampleType::Uint,
                view_dimension: wgpu::TextureViewDimension::D2,
                multisampled: false,
            },
        );
        let constants = color_space_constants();
        let reduce_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("color reduce"),
            entries: &[
                entry(0, buffer_type(uniform, PARAMS_BYTES)),
                entry(1, buffer_type(READ_ONLY, PARTIAL_BYTES)),
                entry(2, buffer_type(READ_WRITE, TRANSFER_BYTES)),
                entry(3, buffer_type(READ_ONLY, MOMENTS_BYTES)),
            ],
        });
        let surfaces_data = surfaces_uniform(surfaces);
        let surfaces_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("color statistics surfaces"),
            contents: bytemuck::cast_slice(&surfaces_data),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        Self {
            surfaces: surfaces_buffer,
            surface_count: surfaces.len().min(MAX_SURFACES) as u32,
            stats: pipeline(
                device,
                "color_stats.wgsl",
                mrdome_shaders::COLOR_STATS,
                &stats_layout,
                &constants,
            ),
            stats_region: pipeline(
                device,
                "color_stats.wgsl, reference region",
                mrdome_shaders::COLOR_STATS,
                &stats_layout,
                &[constants.clone(), vec![("REGION".to_owned(), 1.0)]].concat(),
            ),
            stats_objects: pipeline(
                device,
                "color_stats.wgsl, reference region and objects",
                mrdome_shaders::COLOR_STATS,
                &stats_layout,
                &[
                    constants.clone(),
                    vec![("REGION".to_owned(), 1.0), ("OBJECTS".to_owned(), 1.0)],
                ]
                .concat(),
            ),
            stats_lens: pipeline(
                device,
                "color_stats.wgsl, reference region through a lens",
                mrdome_shaders::COLOR_STATS,
                &stats_layout,
                &[
                    constants.clone(),
                    vec![("REGION".to_owned(), 1.0), ("LENS".to_owned(), 1.0)],
                ]
                .concat(),
            ),
            stats_layout,
            stats_texture: pipeline(
                device,
                "color_stats.wgsl, camera texture",
                mrdome_shaders::COLOR_STATS_TEXTURE,
                &stats_texture_layout,
                &constants,
            ),
            stats_texture_layout,
            reduce: pipeline(
                device,
                "color_reduce.wgsl",
                mrdome_shaders::COLOR_REDUCE,
                &reduce_layout,
                &constants,
            ),
            reduce_layout,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use super::*;

    #[test]
    fn plans_cover_every_sample_once_with_few_partials() {
        for (w, h) in [(1, 1), (641, 359), (1280, 720), (8191, 3), (8192, 8192)] {
            for stride in [1, 2, 3, 16, MAX_STATS_STRIDE] {
                let p = plan(w, h, stride, None);
                let s = p.params;
                // Every sample row is in exactly one row group, every column in a lane.
                assert!(p.groups[1] * s.rows_per_invocation >= s.sample_rows);
                assert!((p.groups[1] - 1) * s.rows_per_invocation < s.sample_rows);
                let columns = if stride == 1 {
                    w.div_ceil(4)
                } else {
                    w.div_ceil(stride)
                };
                assert_eq!(s.lane_columns, columns);
                assert!(p.groups[0] * STATS_WORKGROUP >= columns);
                assert_eq!(p.partial_count, p.groups[1] * s.partials_per_row_group);
                assert!(u64::from(p.partial_count) * PARTIAL_BYTES <= partials_bytes(w, h));
                // At most 1024 samples per invocation keeps the f32 counts and Welford exact.
                assert!(s.rows_per_invocation <= MAX_ROWS_PER_INVOCATION);
                assert!(
                    p.groups[0] * p.groups[1] <= 4096,
                    "{w}x{h} s{stride}: {p:?}"
                );
            }
        }
        let drawn = PixelRect {
            x: 3,
            y: 5,
            width: 10,
            height: 7,
        };
        let p = plan(64, 48, 2, Some(drawn));
        assert_eq!(
            (p.params.render_min, p.params.render_max),
            ([3, 5], [13, 12])
        );
        assert_eq!(
            plan(64, 48, 0, None).params.stride,
            1,
            "stride clamped to 1..=64"
        );
    }

    #[test]
    fn color_space_constants_are_the_f64_matrices_by_name() {
        let c = color_space_constants();
        assert_eq!(c.len(), 4 * 9 + 1);
        let get = |name: &str| {
            c.iter()
                .find(|(k, _)| k == name)
                .map(|(_, v)| *v)
                .unwrap_or(f64::NAN)
        };
        // Each matrix and its inverse, the log2 ones after rescaling, still multiply to I.
        for (a, b) in [
            ("lms_from_rgb", "rgb_from_lms"),
            ("lab_from_log2_lms", "log2_lms_from_lab"),
        ] {
            for r in 0..3 {
                for col in 0..3 {
                    let dot: f64 = (0..3)
                        .map(|k| get(&format!("{a}_{r}{k}")) * get(&format!("{b}_{k}{col}")))
                        .sum();
                    assert!((dot - f64::from(u8::from(r == col))).abs() < 1e-12);
                }
            }
        }
        assert_eq!(get("lms_floor"), LMS_FLOOR);
        assert_eq!(
            get("lms_from_rgb_01"),
            Matrices::default().lms_from_rgb[0][1]
        );
    }

    /// The constants are exactly the overrides `color_space.wgsl` declares: a name too many
    /// fails pipeline creation as unknown, one too few as missing.
    #[test]
    fn color_space_constants_are_the_parts_overrides() {
        let words: Vec<&str> = mrdome_shaders::COLOR_SPACE.split_whitespace().collect();
        let declared: BTreeSet<&str> = words
            .windows(2)
            .filter(|w| w[0] == "override")
            .map(|w| w[1].trim_end_matches(':'))
            .collect();
        let set: BTreeSet<String> = color_space_constants()
            .into_iter()
            .map(|(k, _)| k)
            .collect();
        assert_eq!(declared.len(), 4 * 9 + 1);
        assert_eq!(declared, set.iter().map(String::as_str).collect());
    }
}
