//! Everything one user's frames need at one size, made once and reused for every frame.
//!
//! Upload buffer layout (mapped, written by the CPU each frame):
//! `[0, 256)` mesh-pass frame uniforms, `[256, 512)` composite params, `[512, 768)` colour
//! reduce params, `[768, 1024)` colour statistics params, `[1024, ..)` camera pixels. The first
//! 1024 bytes copy to the uniform buffer in one command (256 is the largest uniform offset
//! alignment WebGPU allows, so every binding is aligned on every adapter); the pixels copy to
//! the camera storage buffer, which the chroma key, the colour statistics and the composite
//! read (the last two the key's output, in keyed scenes). The composite writes the output storage buffer, which is copied
//! to the readback buffer and mapped; with colour transfer on, the transfer block follows the
//! pixels there (and, on targets whose statistics are timed, the pass's two timestamps follow
//! it), so the statistics come back in the same mapping.

use super::GpuError;
use super::color_stats::{self, CameraSource, ColorStatsPass};
use super::color_targets::{ColorStatsTargets, StatsInputs};
use super::composite::{self, CompositeInputs, CompositePass};
use super::imposter_pass::{ImposterPass, ImposterTargets};
use super::key_pass::{self, KeyPass, KeyTargets};
use super::scene_pass::{self, ScenePass, SceneTargets};
use super::staging::StagingBuffer;
use super::wgpu_util::Target;
use mrdome_model::chroma_key::{KeyParams, Keyer};

pub(super) const SCENE_FRAME_OFFSET: u64 = 0;
pub(super) const COMPOSITE_PARAMS_OFFSET: u64 = 256;
pub(super) const COLOR_PARAMS_OFFSET: u64 = 512;
pub(super) const UNIFORM_BYTES: u64 = 1024;
pub(super) const CAMERA_OFFSET: u64 = UNIFORM_BYTES;

/// Format of a preloaded render ([`Renderer::composite`](super::Renderer::composite)): the
/// mesh pass's, so a preloaded frame costs and rounds what a rendered one does.
pub(super) const PRELOADED_FORMAT: wgpu::TextureFormat = scene_pass::COLOR_FORMAT;

/// One user's GPU resources for frames of one size. Rebuild (with
/// [`Renderer::targets`](super::Renderer::targets)) when the size changes; use only with the
/// renderer that made it.
#[derive(Debug)]
pub struct FrameTargets {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) upload: StagingBuffer,
    pub(super) uniforms: wgpu::Buffer,
    pub(super) camera: wgpu::Buffer,
    pub(super) scene: Option<SceneTargets>,
    /// A render the caller supplies instead of the mesh pass's, and the bounds of its coverage.
    pub(super) preloaded: Option<Target>,
    pub(super) preloaded_bounds: Option<super::projection::PixelRect>,
    pub(super) output: wgpu::Buffer,
    pub(super) readback: StagingBuffer,
    pub(super) composite: wgpu::BindGroup,
    pub(super) color: ColorStatsTargets,
    /// The chroma key of this user's camera frames, when the scene keys: it reads `camera`
    /// and writes the keyed frame (despilled colour, matte in byte 3) that the composite reads
    /// in its place.
    pub(super) key: Option<KeyTargets>,
    /// The imposters drawn in this user's view and captured from their camera, when the scene
    /// keys and has meshes for people to stand in front of or behind.
    pub(super) people: Option<ImposterTargets>,
    /// The phantoms' shadow in this user's view, when the scene has phantom shadows.
    pub(super) shadow: Option<Target>,
    /// What the virtual lights add to the phantoms' real surfaces, beside `shadow`.
    pub(super) phantom_light: Option<Target>,
}

/// The per-device passes a user's targets bind to.
#[derive(Debug, Clone, Copy)]
pub(super) struct Passes<'a> {
    pub scene: Option<&'a ScenePass>,
    pub composite: &'a CompositePass,
    pub color: &'a ColorStatsPass,
    pub key: Option<&'a KeyPass>,
    pub imposters: Option<&'a ImposterPass>,
    /// Whether the scene's phantoms may take shadows (a shadow target per user).
    pub phantoms: bool,
}

impl FrameTargets {
    /// Width and height in pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Bytes in one tightly packed RGBA8 frame of this size.
    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 4
    }

    /// Whether a render (the mesh pass's or a preloaded one) is bound.
    pub(super) fn has_render(&self) -> bool {
        self.scene.is_some() || self.preloaded.is_some()
    }

    pub(super) fn new(
        device: &wgpu::Device,
        passes: Passes<'_>,
        width: u32,
        height: u32,
        preload: bool,
    ) -> Result<Self, GpuError> {
        let Passes {
            scene: scene_pass,
            composite,
            color: color_pass,
            key: key_pass,
            imposters: imposter_pass,
            phantoms,
        } = passes;
        check_size(&device.limits(), width, height)?;
        let pixel_bytes = u64::from(width) * u64::from(height) * 4;
        let buffer = |label, size, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let upload = StagingBuffer::upload(device, "frame upload", CAMERA_OFFSET + pixel_bytes);
        let uniforms = buffer(
            "frame uniforms",
            UNIFORM_BYTES,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        // Whole vec4s: the key pass reads and writes these four pixels at a time.
        let camera = buffer(
            "camera frame",
            key_pass::pixel_buffer_bytes(width, height),
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        let output = buffer(
            "composited frame",
            key_pass::pixel_buffer_bytes(width, height),
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        );
        let readback = StagingBuffer::readback(
            device,
            "frame readback",
            pixel_bytes + color_stats::TRANSFER_BYTES + super::color_targets::TIMER_BYTES,
        );

        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let target = |label, format, usage| {
            let texture = device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            });
            let view = texture.create_view(&Default::default());
            Target { texture, view }
        };
        let scene = scene_pass.map(|pass| SceneTargets {
            // COPY_SRC and COPY_DST let tests and debugging tools read or preload the linear
            // render; they do not change how the attachment is stored.
            colour: target(
                "scene colour",
                scene_pass::COLOR_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_SRC
                    | wgpu::TextureUsages::COPY_DST,
            ),
            depth: target(
                "scene depth",
                scene_pass::DEPTH_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            ),
            // COPY_SRC: tests read the objects back.
            objects: target(
                "scene objects",
                scene_pass::OBJECT_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_SRC,
            ),
            frame: pass.frame_bind_group(device, &uniforms, SCENE_FRAME_OFFSET),
        });
        let preloaded = preload.then(|| {
            target(
                "preloaded render",
                PRELOADED_FORMAT,
                wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            )
        });
        let render_view = scene
            .as_ref()
            .map(|s| &s.colour.view)
            .or(preloaded.as_ref().map(|p| &p.view))
            .unwrap_or(composite.no_render());
        // Every frame sets the user's own keyer before the pass runs; this one only fills the
        // uniforms until then.
        let key = match (
            key_pass,
            Keyer::new(
                mrdome_protocol::KeyColor::new(0, 255, 0),
                KeyParams::default(),
            ),
        ) {
            (Some(pass), Ok(keyer)) => {
                Some(pass.targets(&camera, Some(&output), width, height, &keyer)?)
            }
            _ => None,
        };
        let people = match (imposter_pass, &key, &scene) {
            (Some(pass), Some(key), Some(_)) => Some(pass.targets(
                device,
                key.keyed(),
                width,
                height,
                key_pass::keyed_pitch(width),
            )?),
            _ => None,
        };
        let color = ColorStatsTargets::new(
            device,
            color_pass,
            &StatsInputs {
                uniforms: &uniforms,
                params_offset: COLOR_PARAMS_OFFSET,
                render: render_view,
                srgb_to_linear: composite.srgb_to_linear(),
                // The frame the composite reads: the key's output, or the camera buffer.
                camera: match &key {
                    Some(k) => CameraSource::Buffer {
                        buffer: k.keyed(),
                        pitch: key_pass::keyed_pitch(width),
                    },
                    None => CameraSource::Buffer {
                        buffer: &camera,
                        pitch: width,
                    },
                },
                real_depth: people
                    .as_ref()
                    .map_or(composite.no_depth(), |p| &p.real_depth.view),
                objects: scene
                    .as_ref()
                    .map_or(composite.no_objects(), |s| &s.objects.view),
            },
            width,
            height,
        );
        let shadow = (phantoms && scene.is_some()).then(|| {
            target(
                "phantom shadow",
                super::phantom_pass::SHADOW_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            )
        });
        let phantom_light = (phantoms && scene.is_some()).then(|| {
            target(
                "phantom light",
                super::phantom_pass::SHADOW_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            )
        });
        let composite = composite.bind_group(
            device,
            &CompositeInputs {
                uniforms: &uniforms,
                params_offset: COMPOSITE_PARAMS_OFFSET,
                camera: key.as_ref().map_or(&camera, |k| k.keyed()),
                render: render_view,
                output: &output,
                transfer: &color.transfer,
                scene_depth: match (&people, &scene) {
                    (Some(_), Some(s)) => &s.depth.view,
                    _ => composite.no_depth(),
                },
                real_depth: people
                    .as_ref()
                    .map_or(composite.no_depth(), |p| &p.real_depth.view),
                shadow: shadow.as_ref().map_or(composite.no_render(), |s| &s.view),
                phantom_light: phantom_light
                    .as_ref()
                    .map_or(composite.no_render(), |s| &s.view),
                objects: scene
                    .as_ref()
                    .map_or(composite.no_objects(), |s| &s.objects.view),
            },
        );
        Ok(Self {
            width,
            height,
            upload,
            uniforms,
            camera,
            scene,
            preloaded,
            preloaded_bounds: None,
            output,
            readback,
            composite,
            color,
            key,
            people,
            shadow,
            phantom_light,
        })
    }
}

/// Refuses sizes that the device cannot hold or dispatch, before anything is allocated.
fn check_size(limits: &wgpu::Limits, width: u32, height: u32) -> Result<(), GpuError> {
    let refuse = |reason: String| {
        Err(GpuError::FrameSize {
            width,
            height,
            reason,
        })
    };
    if width == 0 || height == 0 {
        return refuse("frames must be at least 1x1".into());
    }
    if width.max(height) > limits.max_texture_dimension_2d {
        return refuse(format!(
            "the largest texture side is {}",
            limits.max_texture_dimension_2d
        ));
    }
    let bytes = u64::from(width) * u64::from(height) * 4;
    if bytes > limits.max_storage_buffer_binding_size {
        return refuse(format!(
            "{bytes} bytes per frame exceed the largest storage binding, {}",
            limits.max_storage_buffer_binding_size
        ));
    }
    let upload = CAMERA_OFFSET + bytes;
    if upload > limits.max_buffer_size {
        return refuse(format!(
            "{bytes} bytes per frame exceed the largest buffer, {}",
            limits.max_buffer_size
        ));
    }
    let (x, y) = composite::workgroups(width, height);
    if x.max(y) > limits.max_compute_workgroups_per_dimension {
        return refuse(format!(
            "needs {}x{} workgroups, more than {} per dimension",
            x, y, limits.max_compute_workgroups_per_dimension
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_beyond_the_limits_are_refused_not_allocated() {
        let limits = wgpu::Limits::default();
        assert!(check_size(&limits, 641, 359).is_ok());
        assert!(check_size(&limits, 1, 1).is_ok());
        assert!(matches!(
            check_size(&limits, 0, 10),
            Err(GpuError::FrameSize { .. })
        ));
        assert!(matches!(
            check_size(&limits, 9000, 10),
            Err(GpuError::FrameSize { .. })
        ));
        // 8192 x 8192 x 4 bytes is 256 MiB, beyond the WebGPU default binding size.
        assert!(matches!(
            check_size(&limits, 8192, 8192),
            Err(GpuError::FrameSize { .. })
        ));
    }
}
