//! The renderer: pipelines and scene buffers made once, and one frame rendered per call.
//!
//! A frame is planned (`plan::view` for each of its cameras, from its inputs and what the
//! scene and the targets hold), then run in three timed phases: *upload* (uniforms and camera
//! pixels into each view's mapped upload buffer), *render* (one command buffer holding the
//! plan's steps in order: each view's copies in, key and capture, the shadow maps once, each
//! view's mesh pass and what follows it, colour statistics, composite and copies out; each pass
//! recording through `pass::Pass`; submitted, then waited on together with the re-mapping of
//! the staging buffers) and *readback* (each mapped result copied into the caller's reused
//! `Vec`, the colour statistics with it). Every GPU call of a frame runs inside error scopes, so
//! a bad frame is a returned error and never a panic. The renderer runs frames through
//! `&mut self`: the state frames change (what the shadow maps hold, the silhouettes captured)
//! is plain data.
//!
//! Colour transfer runs only where it can mean something: a camera frame to match and a render
//! in view. In render-to-video mode the composite stays inside the drawn region; moving the
//! video toward the render touches every pixel, so that mode composites the whole frame.

use std::time::Instant;

use mrdome_protocol::{Pose, ReferenceRegion};

use super::color_stats::{self, ColorStatsPass};
use super::color_targets::{TIMER_BYTES, timer_ms};
use super::composite::{self, CompositeParams, CompositePass};
use super::fire_pass::FirePass;
use super::fisheye::{self, FisheyeLayout};
use super::frame::{Frame, FrameReport, RenderSource, RenderTimings, ViewReport};
use super::frame::{Imposter, People};
use super::imposter_pass::{ImposterPass, ImposterView};
use super::key_pass::{KeyPass, KeyView};
use super::pass::Pass;
use super::phantom_pass::{LitPeople, PhantomPass, PhantomView};
use super::plan::{
    self, Capabilities, FramePlan, MAX_VIEWS, Outside, Purpose, Render, Step, ViewInputs, ViewPlan,
};
use super::projection::{self, PixelRect};
use super::scene_pass::{FrameUniforms, ScenePass};
use super::surround_pass::SurroundPass;
use super::targets::{
    CAMERA_OFFSET, COLOR_PARAMS_OFFSET, COMPOSITE_PARAMS_OFFSET, FisheyeTargets, Passes,
    SCENE_FRAME_OFFSET, SURROUND_PARAMS_OFFSET, UNIFORM_BYTES,
};
use super::warp_pass::{WarpOutputs, WarpPass, WarpTargets};
use super::warp_people::{WarpPeoplePass, WarpPeopleTargets, WarpPeopleView};
use super::{ErrorScopes, FrameTargets, GPU_WAIT_TIMEOUT, Gpu, GpuError, RenderError};
use mrdome_model::chroma_key::Keyer;
use mrdome_model::color_transfer::{SurfaceTriangle, TransferReport, TransferRequest};
use mrdome_model::fire::Fire;
use mrdome_model::imposter::RoomLight;
use mrdome_model::scene::{Aabb, Scene};

/// Draws the shared scene for any number of users; one per device.
#[derive(Debug)]
pub struct Renderer {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    pub(super) scene_pass: Option<ScenePass>,
    pub(super) composite: CompositePass,
    pub(super) color: ColorStatsPass,
    /// The chroma key, when the scene keys camera frames.
    pub(super) key: Option<KeyPass>,
    /// Imposters of the people in the dome, when the scene keys and has meshes.
    pub(super) imposters: Option<ImposterPass>,
    /// The phantoms' shadows, when the scene has phantoms and precomputed transfer.
    pub(super) phantoms: Option<PhantomPass>,
    /// Packed sRGB RGBA8 of the scene's backdrop, shown where there is no camera frame.
    backdrop: u32,
    /// World bounds of every mesh, for the screen region a frame has to draw and composite.
    mesh_bounds: Vec<Aabb>,
    /// The scene's colour transfer, for frames that do not bring their own.
    scene_transfer: TransferRequest,
    /// SH order of the scene's environment light, when it has one.
    environment_order: Option<usize>,
    /// The lights users control, drawn before the environment's point basis lights.
    own_lights: Vec<mrdome_protocol::LightSpec>,
    /// The environment's point basis lights now (the scene's, or a live capture's).
    environment_lights: Vec<mrdome_model::sh::DirectionalLight>,
    /// The environment radiance last set live, for a phantom pass rebuilt after it.
    live_radiance: Option<Vec<[f64; 3]>>,
    /// The scene, for rebuilding the phantom pass when the lights change shape.
    scene: Scene,
    /// Whether the composite and the targets carry phantom shadows.
    phantom_shadows: bool,
    /// Whether the composite and the targets carry real people's virtual light (the scene keys
    /// and has meshes).
    people_light: bool,
    /// The room's ambient and environment light, which people's albedo is estimated under.
    room_light: RoomLight,
    /// The scene's fire, its flames' pass, and its lights at the last time it was advanced to.
    fire: Option<(Fire, FirePass)>,
    fire_lights: Vec<mrdome_model::lights::DirectLight>,
    /// The fisheye warp, when the scene has meshes to draw through a lens.
    warp: Option<WarpPass>,
    /// A fisheye camera's people's depths, with the warp where the scene has people.
    warp_people: Option<WarpPeoplePass>,
    /// The scene's 360-degree surround, when it has one.
    surround: Option<SurroundPass>,
}

impl Renderer {
    /// Builds the pipelines and uploads the scene's buffers, once for all users.
    ///
    /// # Errors
    /// A [`GpuError`] when the scene does not fit the device or a pipeline fails to build.
    pub fn new(gpu: &Gpu, scene: &Scene) -> Result<Renderer, GpuError> {
        let device = gpu.device().clone();
        let scopes = ErrorScopes::push(&device);
        let scene_pass = ScenePass::new(&device, scene);

        let surfaces = SurfaceTriangle::of_phantoms(&scene.phantoms);
        let color = ColorStatsPass::new(&device, &surfaces);
        let key = scene.keying.enabled.then(|| KeyPass::new(gpu)).transpose();
        // Real people take virtual light in a scene that keys and draws meshes (where they have
        // imposters).
        let people_light = scene.keying.enabled && matches!(scene_pass, Ok(Some(_)));
        let phantoms = match &scene_pass {
            Ok(Some(pass)) => PhantomPass::new(
                &device,
                scene,
                pass.frame_layout(),
                pass.lights(),
                people_light,
            ),
            _ => None,
        };
        // Phantoms take shadows when lights or the environment give them any; the composite
        // and every user's targets are ready for that (and for people in virtual light) from
        // the start, since lights can be added at run time.
        let phantom_shadows = !scene.phantoms.is_empty() && matches!(scene_pass, Ok(Some(_)));
        let surround = scene
            .surround
            .as_ref()
            .map(|s| SurroundPass::new(&device, gpu.queue(), s));
        let composite = CompositePass::new(
            &device,
            super::scene_pass::COLOR_FORMAT,
            phantom_shadows || people_light,
            surround.is_some(),
        );
        let imposters = match (&scene_pass, &key) {
            (Ok(Some(pass)), Ok(Some(_))) => {
                Some(ImposterPass::new(&device, gpu.queue(), pass.frame_layout()))
            }
            _ => None,
        };
        let warp = matches!(scene_pass, Ok(Some(_)))
            .then(|| WarpPass::new(&device, phantom_shadows, surround.is_some()));
        let warp_people =
            (warp.is_some() && imposters.is_some()).then(|| WarpPeoplePass::new(&device));
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "building pipelines and scene buffers",
            source,
        })?;
        let [r, g, b] = scene.backdrop_srgb;
        let scene_pass = scene_pass?;
        let fire = match (&scene.fire, &scene_pass) {
            (Some(settings), Some(pass)) => Some((
                Fire::new(*settings),
                FirePass::new(&device, pass.frame_layout(), settings.particles),
            )),
            _ => None,
        };
        let fire_bounds = scene.fire.map(|f| Aabb {
            min: [
                f.position[0] - 2.0 * f.radius,
                f.position[1],
                f.position[2] - 2.0 * f.radius,
            ],
            max: [
                f.position[0] + 2.0 * f.radius,
                f.position[1] + 1.6 * f.height,
                f.position[2] + 2.0 * f.radius,
            ],
        });
        let own_lights = scene.light_specs.clone();
        let environment_lights = scene
            .environment
            .as_ref()
            .map(|e| e.point_lights.clone())
            .unwrap_or_default();
        let mut renderer = Renderer {
            device,
            queue: gpu.queue().clone(),
            scene_pass,
            composite,
            color,
            imposters,
            key: key?,
            mesh_bounds: scene
                .meshes
                .iter()
                .map(|m| m.world_bounds)
                .chain(
                    scene
                        .phantoms
                        .iter()
                        .filter(|_| phantom_shadows)
                        .map(|p| p.world_bounds()),
                )
                .chain(fire_bounds)
                .collect(),
            phantom_shadows,
            people_light,
            room_light: RoomLight::new(scene),
            phantoms,
            backdrop: u32::from_le_bytes([r, g, b, 255]),
            scene_transfer: TransferRequest::from_settings(&scene.color_transfer),
            environment_order: scene.environment.as_ref().map(|e| e.order),
            own_lights,
            environment_lights,
            live_radiance: None,
            scene: scene.clone(),
            fire,
            // `advance_fire(0.0)` below places them.
            fire_lights: Vec::new(),
            warp,
            warp_people,
            surround,
        };
        if let Err(err) = renderer.advance_fire(0.0) {
            return Err(GpuError::Fire(err.to_string()));
        }
        Ok(renderer)
    }

    /// Moves the scene's fire to time `t` seconds (a pure function of `t`): its flames and its
    /// regrouped lights, for every frame from now on. Nothing without a fire.
    ///
    /// # Errors
    /// A GPU error while updating the lights (never a rebuild: the group count is fixed).
    pub fn advance_fire(&mut self, t: f64) -> Result<(), RenderError> {
        let Some((fire, pass)) = &mut self.fire else {
            return Ok(());
        };
        let particles = fire.particles(t);
        pass.set_particles(&self.queue, &particles);
        self.fire_lights = fire.lights(&particles);
        self.apply_lights()
    }

    /// Replaces the environment's point basis lights (a live capture's; as many as the scene
    /// has) from the next frame on; that frame redraws their shadow maps.
    ///
    /// # Errors
    /// [`RenderError::Environment`] when the scene draws no meshes or another number of lights.
    pub fn set_environment_lights(
        &mut self,
        lights: &[mrdome_model::sh::DirectionalLight],
    ) -> Result<(), RenderError> {
        if lights.len() != self.environment_lights.len() {
            return Err(RenderError::Environment(format!(
                "the scene's point basis has {} lights, got {}",
                self.environment_lights.len(),
                lights.len()
            )));
        }
        self.environment_lights = lights.to_vec();
        self.apply_lights()
    }

    /// Puts the session's vehicle at `position` (world metres from its start) from the next
    /// frame on: the surround's sphere stays put in the virtual world as the room travels
    /// ([`Surround::with_vehicle_at`](mrdome_model::surround::Surround::with_vehicle_at)).
    /// Nothing else moves with it yet, and a scene without a surround has nothing to move.
    pub fn set_vehicle(&mut self, position: [f64; 3]) {
        if let Some(pass) = &mut self.surround {
            pass.set_vehicle(position);
        }
    }

    /// Replaces the lights users control (added, moved, re-aimed, removed by control
    /// messages) from the next frame on. The same number of lights with the same shadow maps
    /// is an upload; another number rebuilds the lighting pipelines (a shader compile).
    ///
    /// # Errors
    /// [`RenderError::Environment`] when the scene draws no meshes.
    pub fn set_scene_lights(
        &mut self,
        lights: &[mrdome_protocol::LightSpec],
    ) -> Result<(), RenderError> {
        self.own_lights = lights.to_vec();
        self.apply_lights()
    }

    /// Gives the mesh pass (and, when it was rebuilt, the phantoms) every direct light.
    fn apply_lights(&mut self) -> Result<(), RenderError> {
        let mut all = Scene::direct_lights(&self.own_lights, &self.environment_lights);
        all.extend(self.fire_lights.iter().cloned());
        let Some(pass) = &mut self.scene_pass else {
            return Err(RenderError::Environment(
                "the scene has no meshes to light".into(),
            ));
        };
        let scopes = ErrorScopes::push(&self.device);
        let rebuilt = pass.replace_lights(&self.device, &all);
        if rebuilt && (self.phantom_shadows || self.people_light) {
            let mut scene = self.scene.clone();
            scene.lights = all;
            self.phantoms = PhantomPass::new(
                &self.device,
                &scene,
                pass.frame_layout(),
                pass.lights(),
                self.people_light,
            );
            if let (Some(phantoms), Some(radiance)) = (&self.phantoms, &self.live_radiance) {
                phantoms.set_radiance(&self.queue, radiance);
            }
        }
        scopes.pop()?;
        Ok(())
    }

    /// Lights every frame submitted from now on by these environment radiance coefficients
    /// (DESIGN's order, the scene's SH order; a live capture, projected as the scene's probe
    /// was): the meshes' environment light and the phantoms' shadows both follow.
    ///
    /// # Errors
    /// [`RenderError::Environment`] when the scene has no environment light or the
    /// coefficients are not of its order.
    pub fn set_environment(&mut self, radiance: &[[f64; 3]]) -> Result<(), RenderError> {
        let Some(order) = self.environment_order else {
            return Err(RenderError::Environment(
                "the scene has no environment light".into(),
            ));
        };
        let expected = mrdome_model::sh::basis::coefficient_count(order);
        if radiance.len() != expected {
            return Err(RenderError::Environment(format!(
                "order {order} takes {expected} coefficients, got {}",
                radiance.len()
            )));
        }
        if let Some(pass) = &self.scene_pass {
            pass.set_environment(&self.queue, order, radiance);
        }
        if let Some(phantoms) = &self.phantoms {
            phantoms.set_radiance(&self.queue, radiance);
        }
        self.room_light.set_radiance(order, radiance);
        self.live_radiance = Some(radiance.to_vec());
        Ok(())
    }

    /// Whether the frames' phantom pass lights real people now: it was built for them and some
    /// light is virtual.
    fn lights_people(&self) -> bool {
        self.phantoms
            .as_ref()
            .is_some_and(PhantomPass::lights_people)
            && self
                .scene_pass
                .as_ref()
                .is_some_and(|pass| pass.lights().any_virtual())
    }

    /// Whether frames run the mesh pass (the scene has meshes).
    pub fn has_mesh_pass(&self) -> bool {
        self.scene_pass.is_some()
    }

    /// Times the colour-statistics pass of every later frame on `targets`
    /// ([`TransferReport::statistics_gpu_ms`]), where the device has timestamps; returns
    /// whether it does. For benchmarks and tests: served frames write no timestamps.
    pub fn time_statistics(&self, targets: &mut FrameTargets) -> bool {
        targets.color.start_timing(&self.device)
    }

    /// Allocates one user's targets for `width` x `height` frames. Call once per user and
    /// size, never per frame.
    ///
    /// # Errors
    /// [`GpuError::FrameSize`] for sizes the device cannot hold, [`GpuError::Wgpu`] when
    /// allocation fails.
    pub fn targets(&self, width: u32, height: u32) -> Result<FrameTargets, GpuError> {
        let scopes = ErrorScopes::push(&self.device);
        let targets = FrameTargets::new(&self.device, self.passes(), width, height, false);
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating frame targets",
            source,
        })?;
        targets
    }

    /// Bytes of GPU memory [`targets`](Self::targets) allocates for `width` x `height` frames
    /// of this renderer's scene, known without allocating anything: the
    /// [`FrameTargets::gpu_bytes`] those targets will have (every buffer and texture of one
    /// user's, as wgpu sizes them; what every user shares, and the benchmarks' statistics
    /// timestamps of [`time_statistics`](Self::time_statistics), are not counted). 0 for a
    /// size `targets` refuses, since it allocates nothing then.
    pub fn target_bytes(&self, width: u32, height: u32) -> u64 {
        self.passes()
            .layout(&self.device.limits(), width, height, false)
            .map_or(0, |layout| layout.bytes())
    }

    /// The passes a fisheye camera's cube face binds to: the scene's, without the key or the
    /// people, which belong to the camera's own view.
    fn face_passes(&self) -> Passes<'_> {
        Passes {
            key: None,
            imposters: None,
            phantoms: self.phantom_shadows,
            phantom_depth: false,
            ..self.passes()
        }
    }

    /// The per-device passes a user's targets bind to.
    fn passes(&self) -> Passes<'_> {
        Passes {
            scene: self.scene_pass.as_ref(),
            composite: &self.composite,
            color: &self.color,
            key: self.key.as_ref(),
            imposters: self.imposters.as_ref(),
            phantoms: self.phantom_shadows || self.people_light,
            phantom_depth: self.phantom_shadows && self.imposters.is_some(),
            surround: self.surround.as_ref(),
        }
    }

    /// Renders the scene from `pose` over `camera_rgba` (tightly packed sRGB RGBA8, row 0 at the
    /// top, `targets.size()` pixels; `None` shows the scene's backdrop instead) with the scene's
    /// colour transfer, and leaves the finished frame in `out`, resized to width x height x 4
    /// bytes in the same layout.
    ///
    /// # Errors
    /// A [`RenderError`] for a camera frame of the wrong length, an invalid pose, or a GPU
    /// failure; `out` is unspecified then, and the next frame renders normally.
    pub fn render(
        &mut self,
        targets: &mut FrameTargets,
        camera_rgba: Option<&[u8]>,
        pose: &Pose,
        out: &mut Vec<u8>,
    ) -> Result<RenderTimings, RenderError> {
        let transfer = self.scene_transfer;
        self.render_frame(targets, camera_rgba, pose, None, &transfer, out)
            .map(|report| report.timings)
    }

    /// [`render`](Self::render) with the colour transfer `transfer` (a user's settings and
    /// history) instead of the scene's, reporting the statistics it used.
    ///
    /// # Errors
    /// As [`render`](Self::render).
    pub fn render_frame(
        &mut self,
        targets: &mut FrameTargets,
        camera_rgba: Option<&[u8]>,
        pose: &Pose,
        keyer: Option<&Keyer>,
        transfer: &TransferRequest,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        let frame = Frame {
            camera_rgba,
            pose,
            keyer,
            people: People::default(),
            transfer,
        };
        self.render_user_frame(targets, &frame, out)
    }

    /// One user's frame in a dome session: keyed with the user's key, with the other people in
    /// the dome as imposters (`frame.people`: drawn in this view for depth-aware compositing,
    /// and the silhouettes this camera captures for them).
    ///
    /// A pose with a fisheye lens is drawn as the cube faces about the camera that its field
    /// of view needs, resampled through the lens (`fisheye`, `warp_pass`), then keyed,
    /// matched and composited as a pinhole frame is. The silhouettes it sees best are
    /// captured through the lens, and its people's cards ray-cast through it (`warp_people`),
    /// so that a virtual surface nearer than a person covers them. The faces and the lens's taps
    /// are made on the first frame of a lens and size, and kept in `targets`.
    ///
    /// # Errors
    /// As [`render`](Self::render); [`RenderError::Targets`] where a fisheye lens's faces
    /// cannot be allocated.
    pub fn render_user_frame(
        &mut self,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        if frame.pose.lens.is_pinhole() {
            return self.render_from(RenderSource::Scene, targets, frame, out);
        }
        self.render_fisheye(targets, frame, out)
    }

    /// [`render_user_frame`](Self::render_user_frame) of a fisheye pose: its faces, then its
    /// own view, in one plan and one submission.
    fn render_fisheye(
        &mut self,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        let pose = frame.pose.validated()?;
        let size = targets.size();
        if self.warp.is_none() || targets.scene.is_none() {
            // No meshes: nothing to draw through the lens, only the video to key.
            return self.render_from(RenderSource::Warped(None), targets, frame, out);
        }
        let mut fisheye = match targets.fisheye.take() {
            Some(fisheye) if fisheye.warp.made_for(&pose, size) => fisheye,
            _ => Box::new(self.fisheye_targets(&pose, targets)?),
        };
        let layout = &fisheye.warp.layout;
        let count = layout.face_count();
        let side = layout.target_side();
        let poses: Vec<Pose> = (0..count).map(|i| layout.face_pose(&pose, i)).collect();
        let mut drawn = 0u32;
        for (slot, face) in poses.iter().enumerate() {
            if projection::screen_bounds(face, side, side, &self.mesh_bounds).is_some() {
                drawn |= 1 << slot;
            }
        }
        // With a surround the warp runs whatever the faces see: each face draws it.
        let bounds = layout
            .bounds()
            .filter(|_| drawn != 0 || self.surround.is_some());
        fisheye.warp.set_drawn(&self.queue, drawn);
        // Cards are drawn through the lens only where its people draws are there.
        let own = Frame {
            people: People {
                imposters: match fisheye.people {
                    Some(_) => frame.people.imposters,
                    None => &[],
                },
                ..frame.people
            },
            ..*frame
        };
        let faces_off = TransferRequest::OFF;
        let mut frames: Vec<Frame<'_>> = poses
            .iter()
            .map(|face| Frame {
                camera_rgba: None,
                pose: face,
                keyer: None,
                people: People::default(),
                transfer: &faces_off,
            })
            .collect();
        frames.push(own);
        let mut sources = vec![RenderSource::Face; count];
        sources.push(RenderSource::Warped(bounds));
        let mut faces = std::mem::take(&mut fisheye.faces);
        let mut spare = vec![Vec::new(); count];
        let result = {
            let mut views: Vec<&mut FrameTargets> = faces.iter_mut().collect();
            views.push(&mut *targets);
            let mut outs: Vec<&mut Vec<u8>> = spare.iter_mut().collect();
            outs.push(out);
            self.run(
                &sources,
                &mut views,
                &frames,
                &mut outs,
                Some((&fisheye.warp, fisheye.people.as_ref())),
            )
        };
        fisheye.faces = faces;
        targets.fisheye = Some(fisheye);
        let report = result?;
        Ok(FrameReport {
            timings: report.timings,
            transfer: report.transfers[count],
            shadow_layers_drawn: report.shadow_layers_drawn,
        })
    }

    /// The faces and warp of `pose`'s lens over `camera`'s frame size.
    fn fisheye_targets(
        &self,
        pose: &Pose,
        camera: &FrameTargets,
    ) -> Result<FisheyeTargets, RenderError> {
        let (width, height) = camera.size();
        let layout =
            FisheyeLayout::new(pose, width, height).ok_or(RenderError::Lens { lens: pose.lens })?;
        let Some(pass) = &self.warp else {
            return Err(RenderError::Lens { lens: pose.lens });
        };
        let Some(render) = camera.scene.as_ref().map(|s| &s.colour.view) else {
            return Err(RenderError::Lens { lens: pose.lens });
        };
        let side = layout.target_side();
        let scopes = ErrorScopes::push(&self.device);
        let faces = (0..layout.face_count())
            .map(|_| FrameTargets::new(&self.device, self.face_passes(), side, side, false))
            .collect::<Result<Vec<_>, _>>();
        let outputs = WarpOutputs {
            size: (width, height),
            render,
            phantoms: camera
                .shadow
                .as_ref()
                .zip(camera.phantom_light.as_ref())
                .map(|(s, l)| (&s.view, &l.view)),
            backdrop: camera.backdrop.as_ref().map(|b| &b.view),
        };
        let warp = WarpTargets::new(&self.device, &self.queue, pass, layout, outputs);
        let people = match (&self.warp_people, &self.imposters, camera.people_depths()) {
            (Some(pass), Some(imposters), Some(_)) => Some(pass.targets(
                &self.device,
                warp.taps(),
                imposters.atlas(),
                (width, height),
                side,
                warp.layout.face_count(),
            )),
            _ => None,
        };
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating a fisheye camera's faces",
            source,
        })?;
        Ok(FisheyeTargets {
            warp,
            faces: faces?,
            people,
        })
    }

    /// Bytes of GPU memory a frame from `pose` at `width` x `height` holds in its targets:
    /// [`target_bytes`](Self::target_bytes), and for a fisheye lens its faces (as many as its
    /// field of view may need, each [`fisheye::face_side`] square plus its border), its taps
    /// and the faces' layers the warp reads. Known without allocating anything.
    pub fn target_bytes_for(&self, pose: &Pose, width: u32, height: u32) -> u64 {
        let own = self.target_bytes(width, height);
        let Some(camera) = pose
            .fisheye()
            .ok()
            .flatten()
            .filter(|_| self.warp.is_some())
        else {
            return own;
        };
        let side = fisheye::face_side(&camera) + 2 * fisheye::BORDER;
        let faces = fisheye::Cube::for_fov(camera.fov_degrees()).face_count() as u64;
        let face = self
            .face_passes()
            .layout(&self.device.limits(), side, side, false)
            .map_or(0, |layout| layout.bytes());
        // The colour, shadow, light and backdrop layers (f16 RGBA) and the people draws' depth
        // layer (f32), and two words of taps a pixel.
        let layers = (4 * 8 + 4) * u64::from(side) * u64::from(side);
        own + faces * (face + layers) + 8 * u64::from(width) * u64::from(height)
    }

    /// A view of several cameras in one submission (the six faces of a cube, say): camera `i`
    /// renders `frames[i]` into `targets[i]` and leaves its frame in `out[i]`, exactly as
    /// [`render_user_frame`](Self::render_user_frame) would one at a time, with the shadow maps
    /// recorded once, after every camera's silhouette capture.
    ///
    /// # Errors
    /// [`RenderError::View`] for no cameras, more than [`MAX_VIEWS`], or slices of different
    /// lengths; else as [`render`](Self::render).
    pub fn render_view(
        &mut self,
        targets: &mut [FrameTargets],
        frames: &[Frame<'_>],
        out: &mut [Vec<u8>],
    ) -> Result<ViewReport, RenderError> {
        let sources = vec![RenderSource::Scene; frames.len()];
        let mut targets: Vec<&mut FrameTargets> = targets.iter_mut().collect();
        let mut outs: Vec<&mut Vec<u8>> = out.iter_mut().collect();
        self.run(&sources, &mut targets, frames, &mut outs, None)
    }

    pub(super) fn render_from(
        &mut self,
        source: RenderSource,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        let report = self.run(
            &[source],
            &mut [targets],
            std::slice::from_ref(frame),
            &mut [out],
            None,
        )?;
        Ok(FrameReport {
            timings: report.timings,
            transfer: report.transfers[0],
            shadow_layers_drawn: report.shadow_layers_drawn,
        })
    }

    /// Plans the frame, uploads every view, records the plan's steps in one command buffer,
    /// submits it, waits, and reads every view back.
    // A frame's phase timings (`RenderTimings`) are wall time by definition.
    #[allow(clippy::disallowed_methods)]
    ///
    /// View `i` renders from `sources[i]`; `fisheye` holds the faces and warp of the view that
    /// is warped (its faces are the views before it, in slot order). The last view's people
    /// cast the shadows.
    fn run(
        &mut self,
        sources: &[RenderSource],
        targets: &mut [&mut FrameTargets],
        frames: &[Frame<'_>],
        outs: &mut [&mut Vec<u8>],
        fisheye: Option<(&WarpTargets, Option<&WarpPeopleTargets>)>,
    ) -> Result<ViewReport, RenderError> {
        let poses = validated_poses(sources, targets, frames, outs.len())?;
        let cameras = frames.len();
        let frame = |i: usize| Frame {
            pose: &poses[i],
            ..frames[i]
        };
        let plan = FramePlan::new(
            (0..cameras).map(|i| self.plan_view(sources[i], targets[i], &frame(i))),
            self.scene_pass.is_some(),
        );
        let scopes = ErrorScopes::push(&self.device);

        let started = Instant::now();
        for (i, view) in plan.views().enumerate() {
            self.upload(targets[i], &frame(i), view)?;
        }
        let upload = started.elapsed();

        let started = Instant::now();
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        let mut shadow_layers_drawn = 0;
        let mut timed = [false; MAX_VIEWS];
        for step in plan.steps() {
            match step {
                Step::Prepare(i) => {
                    if let Some(view) = plan.view(i) {
                        self.prepare_view(&mut encoder, view, targets[i], &frame(i));
                    }
                }
                Step::Shadows => {
                    let people = frames[cameras - 1].people;
                    shadow_layers_drawn = self.record_shadows(&mut encoder, people);
                }
                Step::Record(i) => {
                    if let Some(view) = plan.view(i) {
                        // A warped view's faces are the views before it, recorded already.
                        if let (Some(pass), Some((warp, people)), Render::Warped(_)) =
                            (&self.warp, fisheye, view.render)
                        {
                            let faces: Vec<_> = targets[..i]
                                .iter()
                                .filter_map(|t| t.face_textures())
                                .collect();
                            pass.record(&mut encoder, view, warp, &faces);
                            if let (Some(pass), Some(people), plan::People::CaptureAndDraw) =
                                (&self.warp_people, people, view.people)
                            {
                                self.record_warped_people(
                                    &mut encoder,
                                    pass,
                                    people,
                                    warp,
                                    &targets[..=i],
                                    &poses[..=i],
                                    frames[i].people.imposters,
                                );
                            }
                        }
                        timed[i] = self.record_view(&mut encoder, view, targets[i], &frame(i));
                    }
                }
            }
        }
        let submission = self.queue.submit([encoder.finish()]);
        // Validation errors are known once the submit returns; stop before waiting on work
        // that the GPU has refused. Shadow maps this frame meant to draw are then not drawn:
        // the next frame draws them all again.
        if let Err(err) = scopes.pop() {
            if let Some(pass) = &mut self.scene_pass {
                pass.lights_mut().forget_drawn();
            }
            return Err(err.into());
        }
        for targets in targets.iter() {
            targets.upload.request_map();
            targets.readback.request_map();
        }
        self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        let render = started.elapsed();

        let started = Instant::now();
        let mut transfers = [None; MAX_VIEWS];
        let period = self.queue.get_timestamp_period();
        for (i, view) in plan.views().enumerate() {
            if view.purpose == Purpose::Frame {
                transfers[i] = read_back(targets[i], view, &frame(i), timed[i], period, outs[i])?;
            }
        }
        let readback = started.elapsed();
        Ok(ViewReport {
            timings: RenderTimings {
                upload,
                render,
                readback,
            },
            transfers,
            shadow_layers_drawn,
        })
    }

    /// A warped view's people draws (`warp_people`): `targets` and `poses` are its faces', in
    /// slot order, then its own.
    #[allow(clippy::too_many_arguments)]
    fn record_warped_people(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        pass: &WarpPeoplePass,
        people: &WarpPeopleTargets,
        warp: &WarpTargets,
        targets: &[&mut FrameTargets],
        poses: &[Pose],
        imposters: &[Imposter],
    ) {
        let Some(((own, faces), (pose, face_poses))) = targets.split_last().zip(poses.split_last())
        else {
            return;
        };
        let Some((scene_depth, real_depth)) = own.people_depths() else {
            return;
        };
        let face_depths: Vec<&wgpu::Texture> =
            faces.iter().filter_map(|t| t.face_depth()).collect();
        let view = WarpPeopleView {
            targets: people,
            pose,
            faces: face_poses,
            face_depths: &face_depths,
            drawn: warp.drawn(),
            imposters,
            scene_depth,
            real_depth,
        };
        pass.record(encoder, &self.queue, &view);
    }

    /// What one camera's frame does, from its inputs and what the scene and its targets hold.
    fn plan_view(
        &self,
        source: RenderSource,
        targets: &FrameTargets,
        frame: &Frame<'_>,
    ) -> ViewPlan {
        let (width, height) = targets.size();
        let purpose = match source {
            RenderSource::Face => Purpose::Face,
            _ => Purpose::Frame,
        };
        // People are lit only in keyed frames, where their pixels are known to be real.
        let people_light = self.lights_people()
            && targets.has_phantom_targets()
            && frame.camera_rgba.is_some()
            && frame.keyer.is_some();
        let source = match source {
            // Where the meshes can land, and the people virtual light may fall on; nothing
            // outside it is drawn or composited.
            RenderSource::Scene | RenderSource::Face => plan::Source::Scene {
                in_view: self.scene_pass.as_ref().and_then(|_| {
                    let cards: Vec<Aabb> = match (people_light, purpose) {
                        (true, Purpose::Frame) => frame
                            .people
                            .imposters
                            .iter()
                            .map(|c| {
                                let (min, max) = c.card.reach_bounds();
                                Aabb { min, max }
                            })
                            .collect(),
                        _ => Vec::new(),
                    };
                    projection::screen_bounds(
                        frame.pose,
                        width,
                        height,
                        self.mesh_bounds.iter().chain(&cards),
                    )
                }),
            },
            RenderSource::Preloaded(rect) => plan::Source::Preloaded(rect),
            RenderSource::Warped(rect) => plan::Source::Warped(rect),
        };
        let transfer = frame.transfer;
        let inputs = ViewInputs {
            size: (width, height),
            camera: frame.camera_rgba.is_some(),
            keyer: frame.keyer.is_some(),
            transfer: transfer.enabled.then_some((transfer.mode, transfer.stride)),
            source,
            imposters: ImposterPass::draws(frame.people.imposters),
            purpose,
        };
        let caps = Capabilities {
            meshes: self.scene_pass.is_some(),
            key: self.key.is_some() && targets.key.is_some(),
            people: self.imposters.is_some() && targets.people.is_some(),
            render_target: targets.has_render(),
            phantoms: self.phantom_shadows
                && self.phantoms.is_some()
                && targets.has_phantom_targets(),
            people_light,
            surround: self.surround.is_some() && targets.surround.is_some(),
        };
        let mut plan = plan::view(&inputs, &caps);
        // The reference region: people where this view draws them, the scene's phantoms where
        // the region looks for them (through the pose's lens).
        let surface_count = match transfer.reference.region {
            ReferenceRegion::Auto => self.color.surface_count,
            ReferenceRegion::Room => 0,
        };
        let people = plan.people == plan::People::CaptureAndDraw;
        // Objects are told apart only in renders the mesh pass draws.
        let objects = transfer.per_object && plan.render.drawn().is_some();
        if let plan::Transfer::RenderToVideo(grid) = &mut plan.transfer {
            *grid = grid
                .with_region(people, surface_count, frame.pose)
                .with_objects(objects);
        }
        if let plan::Transfer::VideoToRender(grid) = &mut plan.transfer {
            *grid = grid.with_region(people, surface_count, frame.pose);
        }
        plan
    }

    /// A view's steps before the shadow maps: its uniforms and camera frame copied in, its key
    /// and its silhouette capture.
    fn prepare_view(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
    ) {
        let upload = targets.upload.buffer();
        encoder.copy_buffer_to_buffer(upload, 0, &targets.uniforms, 0, UNIFORM_BYTES);
        if plan.uploads_camera() {
            encoder.copy_buffer_to_buffer(
                upload,
                CAMERA_OFFSET,
                &targets.camera,
                0,
                targets.frame_bytes() as u64,
            );
        }
        if let (Some(pass), Some(key)) = (&mut self.key, &mut targets.key) {
            let view = KeyView {
                targets: key,
                keyer: frame.keyer,
                backdrop: self.backdrop,
                upload,
                camera_offset: CAMERA_OFFSET,
            };
            pass.prepare(encoder, plan, view);
        }
        // Silhouettes of the people this camera sees best, from this frame's matte.
        if let (Some(pass), Some(view)) = (&mut self.imposters, imposter_view(targets, frame)) {
            pass.prepare(encoder, plan, view);
        }
    }

    /// The shadow maps, after every view's captures so that a silhouette captured in this frame
    /// is the one its owner's cards cast: people cast shadows in virtual light, and the maps
    /// holding the people whose silhouettes were just captured redraw. Returns the layers drawn.
    fn record_shadows(&mut self, encoder: &mut wgpu::CommandEncoder, people: People<'_>) -> usize {
        let Some(pass) = &mut self.scene_pass else {
            return 0;
        };
        if let Some(imposters) = &mut self.imposters {
            // Tools and tests without a clock of their own pace people's shadows by the wall
            // clock; the server gives the time from its injected one.
            #[allow(clippy::disallowed_methods)]
            let seen_at = people.seen_at.unwrap_or_else(Instant::now);
            pass.lights_mut()
                .set_people(people.casters, imposters.take_captured(), seen_at);
        }
        let imposters = self.imposters.as_ref();
        pass.record_shadows_if_stale(&self.queue, encoder, |rp, layer, cards| {
            if let Some(imposters) = imposters {
                imposters.record_shadow_cards(rp, layer, cards);
            }
        })
    }

    /// The phantoms' shadow, light and depth, and the people's virtual light, in a view whose
    /// mesh pass ran.
    fn record_phantoms(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        targets: &FrameTargets,
        frame: &Frame<'_>,
    ) {
        let Some(scene) = &targets.scene else {
            return;
        };
        if let (Some(phantoms), Some(shadow), Some(light)) =
            (&mut self.phantoms, &targets.shadow, &targets.phantom_light)
        {
            let people = match (&self.imposters, &targets.people, plan.lights_people) {
                (Some(imposters), Some(people), true) => Some(LitPeople {
                    group: &people.lit,
                    count: imposters.write_lit_cards(
                        people,
                        frame.pose.position.map(f64::from),
                        frame.people.imposters,
                        |n| self.room_light.at(n),
                    ),
                }),
                _ => None,
            };
            let view = PhantomView {
                shadow,
                light,
                frame: &scene.frame,
                people,
                depth: targets.phantom_depth.as_ref().map(|d| &d.view),
            };
            phantoms.record(encoder, plan, view);
        }
    }

    /// A view's steps after the shadow maps: the video where nothing is composited, the mesh
    /// pass, the fire, the imposters, the phantoms (and the people they light), the statistics,
    /// the composite, and the copies into the readback buffer. Returns whether the statistics' timestamps follow.
    fn record_view(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
    ) -> bool {
        let pixel_bytes = targets.frame_bytes() as u64;
        if plan.outside == Outside::Video {
            encoder.copy_buffer_to_buffer(
                targets.upload.buffer(),
                CAMERA_OFFSET,
                &targets.output,
                0,
                pixel_bytes,
            );
        }
        if let (Some(pass), Some(scene)) = (&mut self.scene_pass, &targets.scene) {
            pass.record(encoder, plan, scene);
            if let Some((_, fire)) = &mut self.fire {
                fire.record(encoder, plan, scene);
            }
            if let (Some(pass), Some(view)) = (&mut self.imposters, imposter_view(targets, frame)) {
                pass.record(encoder, plan, view);
            }
        }
        self.record_phantoms(encoder, plan, targets, frame);
        if let (Some(pass), Some(group)) = (&mut self.surround, &targets.surround) {
            pass.record(encoder, plan, group);
        }
        if plan.purpose == Purpose::Face {
            // The warp reads what was drawn; nothing of a frame follows.
            return false;
        }
        // The statistics read the frame where the composite does: the key's output (its
        // matte in byte 3), or the camera buffer.
        self.color.record(encoder, plan, &targets.color);
        self.composite.record(encoder, plan, &targets.composite);
        let readback = targets.readback.buffer();
        encoder.copy_buffer_to_buffer(&targets.output, 0, readback, 0, pixel_bytes);
        if plan.transfer.statistics().is_none() {
            return false;
        }
        encoder.copy_buffer_to_buffer(
            &targets.color.transfer,
            0,
            readback,
            pixel_bytes,
            color_stats::TRANSFER_BYTES,
        );
        targets
            .color
            .copy_timer(encoder, readback, pixel_bytes + color_stats::TRANSFER_BYTES)
    }

    /// Writes a view's uniforms and camera pixels into its mapped upload buffer.
    fn upload(
        &self,
        targets: &FrameTargets,
        frame: &Frame<'_>,
        plan: &ViewPlan,
    ) -> Result<(), RenderError> {
        let (camera_rgba, pose) = (frame.camera_rgba, frame.pose);
        let (width, height) = targets.size();
        targets.readback.reset(&self.device)?;
        targets.upload.ensure_mapped(&self.device)?;
        let region = plan
            .composite
            .rect(plan.size)
            .unwrap_or(PixelRect::full(width, height));
        let params = CompositeParams {
            size: [width, height],
            camera_pitch: targets
                .key
                .as_ref()
                .map_or(width, |_| super::key_pass::keyed_pitch(width)),
            flags: composite::flags(plan),
            backdrop: self.backdrop,
            region_origin: [region.x, region.y],
            region_size: [region.width, region.height],
            _pad: [0; 3],
        };
        let mut block = [0u8; UNIFORM_BYTES as usize];
        let frame_uniforms = FrameUniforms::new(pose, width, height);
        let put = |block: &mut [u8], offset: u64, bytes: &[u8]| {
            block[offset as usize..offset as usize + bytes.len()].copy_from_slice(bytes)
        };
        put(
            &mut block,
            SCENE_FRAME_OFFSET,
            bytemuck::bytes_of(&frame_uniforms),
        );
        put(
            &mut block,
            COMPOSITE_PARAMS_OFFSET,
            bytemuck::bytes_of(&params),
        );
        if let Some(pass) = &self.surround {
            let params = pass.params(pose, (width, height));
            put(
                &mut block,
                SURROUND_PARAMS_OFFSET,
                bytemuck::bytes_of(&params),
            );
        }
        if let Some(grid) = plan.transfer.statistics() {
            let surface_count = grid.surface_count();
            let reduce = super::transfer::reduce_params(
                frame.transfer,
                grid.partial_count,
                surface_count,
                grid.objects(),
            );
            targets
                .color
                .write_params(&mut block[COLOR_PARAMS_OFFSET as usize..], grid, &reduce);
        }
        targets.upload.write(0, &block)?;
        if let Some(camera) = camera_rgba {
            targets.upload.write(CAMERA_OFFSET, camera)?;
        }
        targets.upload.unmap();
        Ok(())
    }

    #[cfg(test)]
    pub(super) fn device(&self) -> &wgpu::Device {
        &self.device
    }

    #[cfg(test)]
    pub(super) fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
}

/// What the imposter pass takes of a view: its targets, when it has them, and its camera.
fn imposter_view<'v>(targets: &'v FrameTargets, frame: &Frame<'v>) -> Option<ImposterView<'v>> {
    match (&targets.people, &targets.scene) {
        (Some(people), Some(scene)) => Some(ImposterView {
            targets: people,
            frame: &scene.frame,
            pose: frame.pose,
            people: frame.people,
        }),
        _ => None,
    }
}

/// Copies a view's finished frame out of its mapped readback buffer into `out`, with the
/// statistics its transfer used (and their GPU time, when `timed`).
fn read_back(
    targets: &FrameTargets,
    plan: &ViewPlan,
    frame: &Frame<'_>,
    timed: bool,
    period: f32,
    out: &mut Vec<u8>,
) -> Result<Option<TransferReport>, RenderError> {
    const TRANSFER: usize = color_stats::TRANSFER_BYTES as usize;
    let mut tail = [0u8; TRANSFER + TIMER_BYTES as usize];
    let color = plan.transfer.statistics().is_some();
    let tail_len = match (color, timed) {
        (false, _) => 0,
        (true, false) => TRANSFER,
        (true, true) => tail.len(),
    };
    targets
        .readback
        .read_into(targets.frame_bytes() as u64, out, &mut tail[..tail_len])?;
    Ok(color.then(|| TransferReport {
        statistics_gpu_ms: if timed {
            timer_ms(&tail[TRANSFER..], period)
        } else {
            None
        },
        ..crate::transfer::report_from_bytes(&tail[..TRANSFER], frame.transfer.mode)
    }))
}

/// Every view's pose, validated, once the views' counts and camera frames are checked: as many
/// sources, targets and outputs as frames, 1 to [`MAX_VIEWS`] of them, each camera frame its
/// targets' size. A pose with a fisheye lens is [`RenderError::Lens`] except in a warped view.
fn validated_poses(
    sources: &[RenderSource],
    targets: &[&mut FrameTargets],
    frames: &[Frame<'_>],
    outputs: usize,
) -> Result<[Pose; MAX_VIEWS], RenderError> {
    let cameras = frames.len();
    if cameras == 0
        || cameras > MAX_VIEWS
        || targets.len() != cameras
        || outputs != cameras
        || sources.len() != cameras
    {
        return Err(RenderError::View {
            cameras,
            targets: targets.len(),
            outputs,
        });
    }
    let mut poses = [*frames[0].pose; MAX_VIEWS];
    for (((pose, frame), targets), source) in poses.iter_mut().zip(frames).zip(targets).zip(sources)
    {
        let (width, height) = targets.size();
        let expected = targets.frame_bytes();
        if let Some(camera) = frame.camera_rgba
            && camera.len() != expected
        {
            return Err(RenderError::CameraFrameSize {
                width,
                height,
                expected,
                actual: camera.len(),
            });
        }
        *pose = frame.pose.validated()?;
        // Every pass but the warp projects through the pose's pinhole: a fisheye frame drawn
        // through it would put the scene in the wrong place, so it is refused instead.
        if !pose.lens.is_pinhole() && !matches!(source, RenderSource::Warped(_)) {
            return Err(RenderError::Lens { lens: pose.lens });
        }
    }
    Ok(poses)
}
