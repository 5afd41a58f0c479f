//! Everything one user's frames need at one size, made once and reused for every frame.
//!
//! Upload buffer layout (mapped, written by the CPU each frame):
//! `[0, 256)` mesh-pass frame uniforms, `[256, 512)` composite params, `[512, 768)` colour
//! reduce params, `[768, 1024)` colour statistics params, `[1024, 1280)` the surround's params,
//! `[1280, ..)` camera pixels. The first 1280 bytes copy to the uniform buffer in one command (256 is the largest uniform offset
//! alignment WebGPU allows, so every binding is aligned on every adapter); the pixels copy to
//! the camera storage buffer, which the chroma key, the colour statistics and the composite
//! read (the last two the key's output, in keyed scenes). The composite writes the output storage buffer, which is copied
//! to the readback buffer and mapped; with colour transfer on, the transfer block follows the
//! pixels there (and, on targets whose statistics are timed, the pass's two timestamps follow
//! it), so the statistics come back in the same mapping.
//!
//! Every buffer and texture is allocated at the size its [`TargetLayout`] gives, which is known
//! before anything is allocated: the bytes a user's targets will take, for a memory budget.

use super::GpuError;
use super::color_stats::{self, CameraSource, ColorStatsPass};
use super::color_targets::{ColorLayout, ColorStatsTargets, StatsInputs, TIMER_BYTES};
use super::composite::{self, CompositeInputs, CompositePass};
use super::imposter_pass::{ImposterLayout, ImposterPass, ImposterTargets};
use super::key_pass::{self, KeyLayout, KeyPass, KeyTargets};
use super::phantom_pass::SHADOW_FORMAT;
use super::scene_pass::{self, ScenePass, SceneTargets};
use super::staging::StagingBuffer;
use super::surround_pass::{BACKDROP_FORMAT, SurroundPass};
use super::warp_pass::{FaceTextures, WarpTargets};
use super::warp_people::WarpPeopleTargets;
use super::wgpu_util::{Target, TextureLayout};
use mrdome_model::chroma_key::{KeyParams, Keyer};

pub(super) const SCENE_FRAME_OFFSET: u64 = 0;
pub(super) const COMPOSITE_PARAMS_OFFSET: u64 = 256;
pub(super) const COLOR_PARAMS_OFFSET: u64 = 512;
pub(super) const SURROUND_PARAMS_OFFSET: u64 = 1024;
pub(super) const UNIFORM_BYTES: u64 = 1280;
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
    /// The phantoms' depth in this user's keyed frames, when the scene has phantoms and keys.
    pub(super) phantom_depth: Option<Target>,
    /// A fisheye camera's faces and warp, made on its first fisheye frame.
    pub(super) fisheye: Option<Box<FisheyeTargets>>,
    /// What the view shows behind everything virtual, where the scene has a surround
    /// (linear, f16), and the surround pass's bind group that draws it.
    pub(super) backdrop: Option<Target>,
    pub(super) surround: Option<wgpu::BindGroup>,
}

/// The per-device passes a user's targets bind to.
#[derive(Debug, Clone, Copy)]
pub(super) struct Passes<'a> {
    pub scene: Option<&'a ScenePass>,
    pub composite: &'a CompositePass,
    pub color: &'a ColorStatsPass,
    pub key: Option<&'a KeyPass>,
    pub imposters: Option<&'a ImposterPass>,
    /// Whether the scene's phantoms may take shadows, or its people virtual light (a shadow
    /// and a light target per user).
    pub phantoms: bool,
    /// Whether the scene's phantoms give keyed frames depth (a phantom-depth target per user).
    pub phantom_depth: bool,
    pub surround: Option<&'a SurroundPass>,
}

impl Passes<'_> {
    /// The targets of `width` x `height` frames that these passes bind to, `preload`ing or
    /// not: the one description both [`FrameTargets::new`] and
    /// [`Renderer::target_bytes`](super::Renderer::target_bytes) go by.
    ///
    /// # Errors
    /// [`GpuError::FrameSize`] for sizes the device cannot hold or dispatch.
    pub fn layout(
        &self,
        limits: &wgpu::Limits,
        width: u32,
        height: u32,
        preload: bool,
    ) -> Result<TargetLayout, GpuError> {
        check_size(limits, width, height)?;
        let contents = Contents {
            scene: self.scene.is_some(),
            preloaded: preload,
            key: self.key.is_some(),
            imposters: self.imposters.is_some(),
            phantoms: self.phantoms,
            phantom_depth: self.phantom_depth,
            surround: self.surround.is_some(),
        };
        Ok(TargetLayout::of(contents, width, height))
    }
}

/// What a user's targets are made for: which passes the renderer has, and whether the caller
/// preloads renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Contents {
    pub scene: bool,
    pub preloaded: bool,
    pub key: bool,
    pub imposters: bool,
    pub phantoms: bool,
    pub phantom_depth: bool,
    pub surround: bool,
}

/// The size of every buffer and texture of one user's [`FrameTargets`] of one size, known
/// before any is made: [`FrameTargets::new`] and the sub-targets' constructors allocate from
/// these layouts, so what is predicted is what is allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct TargetLayout {
    pub upload: u64,
    pub uniforms: u64,
    pub camera: u64,
    pub output: u64,
    pub readback: u64,
    pub color: ColorLayout,
    pub scene: Option<SceneLayout>,
    pub preloaded: Option<TextureLayout>,
    pub key: Option<KeyLayout>,
    pub people: Option<ImposterLayout>,
    pub shadow: Option<TextureLayout>,
    pub phantom_light: Option<TextureLayout>,
    pub phantom_depth: Option<TextureLayout>,
    pub backdrop: Option<TextureLayout>,
}

/// The mesh pass's attachments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct SceneLayout {
    pub colour: TextureLayout,
    pub depth: TextureLayout,
    pub objects: TextureLayout,
}

impl TargetLayout {
    /// The targets of `width` x `height` frames (a size [`check_size`] accepts) for `contents`.
    pub fn of(contents: Contents, width: u32, height: u32) -> Self {
        let pixel_bytes = u64::from(width) * u64::from(height) * 4;
        let texture = |format| TextureLayout {
            format,
            width,
            height,
        };
        let phantoms = contents.phantoms && contents.scene;
        Self {
            upload: CAMERA_OFFSET + pixel_bytes,
            uniforms: UNIFORM_BYTES,
            // Whole vec4s: the key pass reads and writes these four pixels at a time.
            camera: key_pass::pixel_buffer_bytes(width, height),
            output: key_pass::pixel_buffer_bytes(width, height),
            readback: pixel_bytes + color_stats::TRANSFER_BYTES + TIMER_BYTES,
            color: ColorLayout::of(width, height),
            scene: contents.scene.then(|| SceneLayout {
                colour: texture(scene_pass::COLOR_FORMAT),
                depth: texture(scene_pass::DEPTH_FORMAT),
                objects: texture(scene_pass::OBJECT_FORMAT),
            }),
            preloaded: contents.preloaded.then(|| texture(PRELOADED_FORMAT)),
            // The key writes the plain frame into the composite's output.
            key: contents.key.then(|| KeyLayout::of(width, height, true)),
            people: (contents.imposters && contents.key && contents.scene)
                .then(|| ImposterLayout::of(width, height)),
            shadow: phantoms.then(|| texture(SHADOW_FORMAT)),
            phantom_light: phantoms.then(|| texture(SHADOW_FORMAT)),
            // The phantoms' depth, where the frames are keyed (beside the people's).
            phantom_depth: (contents.phantom_depth
                && contents.scene
                && contents.key
                && contents.imposters)
                .then(|| texture(scene_pass::DEPTH_FORMAT)),
            backdrop: contents.surround.then(|| texture(BACKDROP_FORMAT)),
        }
    }

    /// Bytes of all of them.
    pub fn bytes(&self) -> u64 {
        let scene = self
            .scene
            .iter()
            .flat_map(|s| [s.colour, s.depth, s.objects]);
        let textures: u64 = [
            self.preloaded,
            self.shadow,
            self.phantom_light,
            self.phantom_depth,
            self.backdrop,
        ]
        .into_iter()
        .flatten()
        .chain(scene)
        .map(|t| t.bytes())
        .sum();
        self.upload
            + self.uniforms
            + self.camera
            + self.output
            + self.readback
            + self.color.bytes()
            + self.key.map_or(0, |k| k.bytes())
            + self.people.map_or(0, |p| p.bytes())
            + textures
    }
}

/// A fisheye camera's cube faces (their frame targets, by slot) and its warp, for one lens at
/// one frame size.
#[derive(Debug)]
pub(super) struct FisheyeTargets {
    pub warp: WarpTargets,
    pub faces: Vec<FrameTargets>,
    /// Its people's depths, where the scene keys and has people to draw.
    pub people: Option<WarpPeopleTargets>,
}

impl FisheyeTargets {
    fn gpu_bytes(&self) -> u64 {
        self.warp.gpu_bytes()
            + self.faces.iter().map(FrameTargets::gpu_bytes).sum::<u64>()
            + self.people.as_ref().map_or(0, WarpPeopleTargets::gpu_bytes)
    }
}

impl FrameTargets {
    /// What a fisheye camera's warp copies out of these targets as one of its faces; `None`
    /// without a render.
    pub(super) fn face_textures(&self) -> Option<FaceTextures<'_>> {
        let scene = self.scene.as_ref()?;
        Some(FaceTextures {
            colour: &scene.colour.texture,
            backdrop: self.backdrop.as_ref().map(|b| &b.texture),
            phantoms: self
                .shadow
                .as_ref()
                .zip(self.phantom_light.as_ref())
                .map(|(s, l)| (&s.texture, &l.texture)),
        })
    }

    /// Whether these targets hold the phantoms' shadow and light (which also carry real
    /// people's virtual light).
    pub(super) fn has_phantom_targets(&self) -> bool {
        self.shadow.is_some() && self.phantom_light.is_some()
    }

    /// The mesh pass's depth, which a fisheye camera's face gives its people draws.
    pub(super) fn face_depth(&self) -> Option<&wgpu::Texture> {
        self.scene.as_ref().map(|s| &s.depth.texture)
    }

    /// The scene depth and the people's real depth a fisheye camera's people draws write.
    pub(super) fn people_depths(&self) -> Option<(&wgpu::TextureView, &wgpu::TextureView)> {
        Some((
            &self.scene.as_ref()?.depth.view,
            &self.people.as_ref()?.real_depth.view,
        ))
    }

    /// Whether these targets hold what a frame from `pose` needs beyond their size: always
    /// for a pinhole; for a fisheye, faces and taps made for its lens.
    pub fn holds_lens(&self, pose: &mrdome_protocol::Pose) -> bool {
        pose.lens.is_pinhole()
            || self
                .fisheye
                .as_ref()
                .is_some_and(|f| f.warp.made_for(pose, self.size()))
    }

    /// Width and height in pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Bytes in one tightly packed RGBA8 frame of this size.
    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 4
    }

    /// Bytes of GPU memory these targets hold, measured from their buffers and textures as
    /// wgpu sizes them (a driver may round an allocation up); equal to
    /// [`Renderer::target_bytes`](super::Renderer::target_bytes) of their size. What every
    /// user shares (pipelines, the scene's meshes, shadow maps, the imposter atlas) is not
    /// counted, nor are the statistics timestamps of
    /// [`Renderer::time_statistics`](super::Renderer::time_statistics), for benchmarks only.
    pub fn gpu_bytes(&self) -> u64 {
        let buffers: u64 = [
            self.upload.buffer(),
            &self.uniforms,
            &self.camera,
            &self.output,
            self.readback.buffer(),
        ]
        .map(wgpu::Buffer::size)
        .iter()
        .sum();
        let scene = self
            .scene
            .iter()
            .flat_map(|s| [&s.colour, &s.depth, &s.objects]);
        let textures: u64 = [
            &self.preloaded,
            &self.shadow,
            &self.phantom_light,
            &self.phantom_depth,
            &self.backdrop,
        ]
        .into_iter()
        .flatten()
        .chain(scene)
        .map(Target::gpu_bytes)
        .sum();
        buffers
            + textures
            + self.color.gpu_bytes()
            + self.key.as_ref().map_or(0, KeyTargets::gpu_bytes)
            + self.people.as_ref().map_or(0, ImposterTargets::gpu_bytes)
            + self.fisheye.as_ref().map_or(0, |f| f.gpu_bytes())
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
        // Which targets there are, and each one's size, is the layout's to say.
        let layout = passes.layout(&device.limits(), width, height, preload)?;
        let Passes {
            scene: scene_pass,
            composite,
            color: color_pass,
            key: key_pass,
            imposters: imposter_pass,
            phantoms: _,
            phantom_depth: _,
            surround: surround_pass,
        } = passes;
        let buffer = |label, size, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let upload = StagingBuffer::upload(device, "frame upload", layout.upload);
        let uniforms = buffer(
            "frame uniforms",
            layout.uniforms,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let camera = buffer(
            "camera frame",
            layout.camera,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        let output = buffer(
            "composited frame",
            layout.output,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        );
        let readback = StagingBuffer::readback(device, "frame readback", layout.readback);

        let target = |label, texture, usage| Target::new(device, label, texture, usage);
        let scene = scene_pass.zip(layout.scene).map(|(pass, l)| SceneTargets {
            // COPY_SRC and COPY_DST let tests and debugging tools read or preload the linear
            // render; they do not change how the attachment is stored.
            colour: target(
                "scene colour",
                l.colour,
                // STORAGE_BINDING: a fisheye camera's warp writes its render here.
                wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_SRC
                    | wgpu::TextureUsages::COPY_DST
                    | wgpu::TextureUsages::STORAGE_BINDING,
            ),
            // COPY_SRC: a fisheye camera's people draws copy its faces' depths out.
            depth: target(
                "scene depth",
                l.depth,
                wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_SRC,
            ),
            // COPY_SRC: tests read the objects back.
            objects: target(
                "scene objects",
                l.objects,
                wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_SRC,
            ),
            frame: pass.frame_bind_group(device, &uniforms, SCENE_FRAME_OFFSET),
        });
        let preloaded = layout.preloaded.map(|l| {
            target(
                "preloaded render",
                l,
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
            key_pass.filter(|_| layout.key.is_some()),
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
        let people = match (imposter_pass, &key, layout.people) {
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
        // A fisheye camera's faces are copied out of these, and its warp writes its own.
        let shadow_usage = wgpu::TextureUsages::RENDER_ATTACHMENT
            | wgpu::TextureUsages::TEXTURE_BINDING
            | wgpu::TextureUsages::COPY_SRC
            | wgpu::TextureUsages::STORAGE_BINDING;
        let shadow = layout
            .shadow
            .map(|l| target("phantom shadow", l, shadow_usage));
        let phantom_light = layout
            .phantom_light
            .map(|l| target("phantom light", l, shadow_usage));
        // COPY_SRC: tests read the phantoms' depth back.
        let phantom_depth = layout.phantom_depth.map(|l| {
            let usage = wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC;
            target("phantom depth", l, usage)
        });
        // The surround pass (or a fisheye camera's warp) writes it; a face's is copied out.
        let backdrop = layout.backdrop.map(|l| {
            let usage = wgpu::TextureUsages::STORAGE_BINDING
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC;
            target("backdrop", l, usage)
        });
        let surround = surround_pass
            .zip(backdrop.as_ref())
            .map(|(pass, b)| pass.bind_group(device, &uniforms, SURROUND_PARAMS_OFFSET, &b.view));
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
                phantom_depth: phantom_depth
                    .as_ref()
                    .map_or(composite.no_depth(), |d| &d.view),
                shadow: shadow.as_ref().map_or(composite.no_render(), |s| &s.view),
                phantom_light: phantom_light
                    .as_ref()
                    .map_or(composite.no_render(), |s| &s.view),
                objects: scene
                    .as_ref()
                    .map_or(composite.no_objects(), |s| &s.objects.view),
                backdrop: backdrop.as_ref().map_or(composite.no_render(), |b| &b.view),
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
            phantom_depth,
            fisheye: None,
            backdrop,
            surround,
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
    fn textures_take_their_formats_texel_size() {
        let bytes = |format| {
            TextureLayout {
                format,
                width: 7,
                height: 5,
            }
            .bytes()
        };
        assert_eq!(bytes(scene_pass::COLOR_FORMAT), 7 * 5 * 8);
        assert_eq!(bytes(scene_pass::DEPTH_FORMAT), 7 * 5 * 4);
        assert_eq!(bytes(scene_pass::OBJECT_FORMAT), 7 * 5);
        assert_eq!(bytes(SHADOW_FORMAT), 7 * 5 * 8);
        assert_eq!(bytes(PRELOADED_FORMAT), 7 * 5 * 8);
    }

    #[test]
    fn target_bytes_grow_with_the_frame_and_each_target_adds_its_own() {
        let all = Contents {
            scene: true,
            preloaded: true,
            key: true,
            imposters: true,
            phantoms: true,
            phantom_depth: true,
            surround: true,
        };
        let bytes = |contents, (w, h)| TargetLayout::of(contents, w, h).bytes();
        let sizes = [(1, 1), (7, 5), (641, 479), (1280, 720), (1921, 1081)];
        for bits in 0..128u32 {
            let contents = Contents {
                scene: bits & 1 != 0,
                preloaded: bits & 2 != 0,
                key: bits & 4 != 0,
                imposters: bits & 8 != 0,
                phantoms: bits & 16 != 0,
                surround: bits & 32 != 0,
                phantom_depth: bits & 64 != 0,
            };
            for pair in sizes.windows(2) {
                assert!(
                    bytes(contents, pair[0]) < bytes(contents, pair[1]),
                    "{contents:?}: {:?} then {:?}",
                    pair[0],
                    pair[1]
                );
            }
        }
        for (w, h) in sizes {
            let pixels = u64::from(w) * u64::from(h);
            let without = |contents| bytes(all, (w, h)) - bytes(contents, (w, h));
            // An Rgba16Float render, and two Rgba16Float phantom targets.
            let preloaded = without(Contents {
                preloaded: false,
                ..all
            });
            assert_eq!(preloaded, 8 * pixels);
            let phantoms = without(Contents {
                phantoms: false,
                ..all
            });
            assert_eq!(phantoms, 16 * pixels);
            // A Depth32Float phantom depth.
            let phantom_depth = without(Contents {
                phantom_depth: false,
                ..all
            });
            assert_eq!(phantom_depth, 4 * pixels);
            // An Rgba16Float backdrop.
            let surround = without(Contents {
                surround: false,
                ..all
            });
            assert_eq!(surround, 8 * pixels);
            // The imposters' Depth32Float real depth and their two uniform buffers.
            let people = ImposterLayout::of(w, h).bytes();
            let imposters = without(Contents {
                imposters: false,
                ..all
            });
            assert_eq!(imposters, people + phantom_depth);
            assert!(people > 4 * pixels);
            // The mesh pass's colour, depth and objects, and what needs a scene.
            let scene = without(Contents {
                scene: false,
                ..all
            });
            assert_eq!(scene, 13 * pixels + phantoms + people + phantom_depth);
        }
    }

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
