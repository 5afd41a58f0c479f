//! The renderer: pipelines and scene buffers made once, and one frame rendered per call.
//!
//! [`Renderer::render_frame`] runs three timed phases: *upload* (uniforms and camera pixels into
//! the user's mapped upload buffer), *render* (one command buffer: copies in, mesh pass, colour
//! statistics, composite, copy out; submitted, then waited on together with the re-mapping of
//! both staging buffers) and *readback* (the mapped result copied into the caller's reused
//! `Vec`, the colour statistics with it). Every GPU call of a frame runs inside error scopes, so
//! a bad frame is a returned error and never a panic.
//!
//! Colour transfer runs only where it can mean something: a camera frame to match and a render
//! in view. In render-to-video mode the composite stays inside the drawn region; moving the
//! video toward the render touches every pixel, so that mode composites the whole frame.

use std::time::Instant;

use mrdome_protocol::{ColorTransferMode, Pose};

use super::color_stats::{self, ColorStatsPass, Plan};
use super::color_targets::{TIMER_BYTES, timer_ms};
use super::composite::{self, CompositeParams, CompositePass};
use super::fire_pass::FirePass;
use super::frame::People;
use super::frame::{Frame, FrameReport, RenderSource, RenderTimings};
use super::imposter_pass::ImposterPass;
use super::key_pass::KeyPass;
use super::phantom_pass::PhantomPass;
use super::projection::{self, PixelRect};
use super::scene_pass::{FrameUniforms, ScenePass};
use super::targets::{
    CAMERA_OFFSET, COLOR_PARAMS_OFFSET, COMPOSITE_PARAMS_OFFSET, Passes, SCENE_FRAME_OFFSET,
    UNIFORM_BYTES,
};
use super::{ErrorScopes, FrameTargets, GPU_WAIT_TIMEOUT, Gpu, GpuError, RenderError};
use mrdome_model::chroma_key::Keyer;
use mrdome_model::color_transfer::{TransferReport, TransferRequest};
use mrdome_model::fire::Fire;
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
    /// The scene's fire, its flames' pass, and its lights at the last time it was advanced to.
    fire: Option<(Fire, FirePass)>,
    fire_lights: Vec<mrdome_model::lights::DirectLight>,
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

        let color = ColorStatsPass::new(&device);
        let key = scene.keying.enabled.then(|| KeyPass::new(gpu)).transpose();
        let phantoms = match &scene_pass {
            Ok(Some(pass)) => PhantomPass::new(&device, scene, pass.frame_layout(), pass.lights()),
            _ => None,
        };
        // Phantoms take shadows when lights or the environment give them any; the composite
        // and every user's targets are ready for that from the start, since lights can be
        // added at run time.
        let phantom_shadows = !scene.phantoms.is_empty() && matches!(scene_pass, Ok(Some(_)));
        let composite =
            CompositePass::new(&device, super::scene_pass::COLOR_FORMAT, phantom_shadows);
        let imposters = match (&scene_pass, &key) {
            (Ok(Some(pass)), Ok(Some(_))) => {
                Some(ImposterPass::new(&device, gpu.queue(), pass.frame_layout()))
            }
            _ => None,
        };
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
        let rebuilt = pass
            .replace_lights(&self.device, &all)
            .map_err(RenderError::Environment)?;
        if rebuilt && self.phantom_shadows {
            let mut scene = self.scene.clone();
            scene.lights = all;
            self.phantoms =
                PhantomPass::new(&self.device, &scene, pass.frame_layout(), pass.lights());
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
        self.live_radiance = Some(radiance.to_vec());
        Ok(())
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
        let targets = FrameTargets::new(
            &self.device,
            Passes {
                scene: self.scene_pass.as_ref(),
                composite: &self.composite,
                color: &self.color,
                key: self.key.as_ref(),
                imposters: self.imposters.as_ref(),
                phantoms: self.phantom_shadows,
            },
            width,
            height,
            false,
        );
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating frame targets",
            source,
        })?;
        targets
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
        &self,
        targets: &mut FrameTargets,
        camera_rgba: Option<&[u8]>,
        pose: &Pose,
        out: &mut Vec<u8>,
    ) -> Result<RenderTimings, RenderError> {
        self.render_frame(targets, camera_rgba, pose, None, &self.scene_transfer, out)
            .map(|report| report.timings)
    }

    /// [`render`](Self::render) with the colour transfer `transfer` (a user's settings and
    /// history) instead of the scene's, reporting the statistics it used.
    ///
    /// # Errors
    /// As [`render`](Self::render).
    pub fn render_frame(
        &self,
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
        self.render_from(RenderSource::Scene, targets, &frame, out)
    }

    /// One user's frame in a dome session: keyed with the user's key, with the other people in
    /// the dome as imposters (`frame.people`: drawn in this view for depth-aware compositing,
    /// and the silhouettes this camera captures for them).
    ///
    /// # Errors
    /// As [`render`](Self::render).
    pub fn render_user_frame(
        &self,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        self.render_from(RenderSource::Scene, targets, frame, out)
    }

    pub(super) fn render_from(
        &self,
        source: RenderSource,
        targets: &mut FrameTargets,
        frame: &Frame<'_>,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        let Frame {
            camera_rgba,
            pose,
            keyer,
            people,
            transfer,
        } = *frame;
        let (width, height) = targets.size();
        let pixel_bytes = targets.frame_bytes();
        if let Some(camera) = camera_rgba
            && camera.len() != pixel_bytes
        {
            return Err(RenderError::CameraFrameSize {
                width,
                height,
                expected: pixel_bytes,
                actual: camera.len(),
            });
        }
        let pose = pose.validated()?;
        let draw_scene = match source {
            RenderSource::Scene => self.scene_pass.is_some(),
            RenderSource::Preloaded(_) => false,
        };
        let full = PixelRect::full(width, height);
        // Where the meshes can land; nothing outside it is drawn or composited.
        let drawn = match source {
            RenderSource::Scene if draw_scene => {
                projection::screen_bounds(&pose, width, height, &self.mesh_bounds)
            }
            RenderSource::Scene => None,
            RenderSource::Preloaded(rect) => rect.filter(|_| targets.has_render()),
        };
        let draw_scene = draw_scene && drawn.is_some();
        let render_present = drawn.is_some();
        // Colour transfer needs a camera frame to match and a render in view.
        let keys_frame = camera_rgba.is_some() && keyer.is_some() && self.key.is_some();
        // Imposters matter only where meshes are drawn over a keyed frame: there a person's
        // card may put them behind a virtual surface.
        let draws_people = keys_frame
            && draw_scene
            && targets.people.is_some()
            && ImposterPass::draws(people.imposters);
        let color = (transfer.enabled && camera_rgba.is_some() && render_present).then(|| {
            let plan = color_stats::plan(width, height, transfer.stride, drawn);
            if keys_frame { plan.keyed() } else { plan }
        });
        let moves_video = color.is_some() && transfer.mode == ColorTransferMode::VideoToRender;
        // With a camera frame, pixels outside the drawn region are the video, copied on the GPU
        // byte for byte; without one, the composite paints the backdrop over the whole frame.
        // Outside the drawn region an unkeyed frame is the video, copied on the GPU byte for
        // byte, and a keyed one is what the key pass writes (video, backdrop on the cloth, a
        // blend on soft edges); without a camera frame, or with the video moving toward the
        // render, the composite paints the whole frame.
        let keyed = camera_rgba.is_some() && keyer.is_some() && targets.key.is_some();
        let region = if camera_rgba.is_some() && !moves_video {
            drawn
        } else {
            Some(full)
        };
        let key_writes_plain = keyed && region != Some(full);
        let scopes = ErrorScopes::push(&self.device);

        let started = Instant::now();
        self.upload(
            targets,
            &Frame {
                camera_rgba,
                pose: &pose,
                keyer,
                people,
                transfer,
            },
            render_present,
            region.unwrap_or(full),
            color.as_ref(),
            draws_people,
        )?;
        let upload = started.elapsed();

        let started = Instant::now();
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        encoder.copy_buffer_to_buffer(
            targets.upload.buffer(),
            0,
            &targets.uniforms,
            0,
            UNIFORM_BYTES,
        );
        // A frame without a key colour (the CLI, benchmarks) in a scene that keys: every pixel
        // is real, and the frame goes straight where the composite reads a keyed one.
        let unkeyed_copy = camera_rgba.is_some() && keyer.is_none() && targets.key.is_some();
        if camera_rgba.is_some() && !unkeyed_copy {
            encoder.copy_buffer_to_buffer(
                targets.upload.buffer(),
                CAMERA_OFFSET,
                &targets.camera,
                0,
                pixel_bytes as u64,
            );
        }
        if let (Some(key), Some(pass), Some(_)) = (targets.key.as_mut(), &self.key, camera_rgba) {
            match keyer {
                Some(keyer) => {
                    pass.set_keyer_over(key, keyer, key_writes_plain.then_some(self.backdrop));
                    pass.record(&mut encoder, key);
                }
                None => {
                    key.record_unkeyed_copy(&mut encoder, targets.upload.buffer(), CAMERA_OFFSET)
                }
            }
        }
        // Silhouettes of the people this camera sees best, from this frame's matte.
        if keys_frame && let (Some(pass), Some(people_targets)) = (&self.imposters, &targets.people)
        {
            pass.record_capture(&mut encoder, people_targets, &pose, people.captures);
        }
        // Shadow maps, after the captures so that a silhouette captured in this frame is the
        // one its owner's cards cast: people cast shadows in virtual light, and the maps
        // holding the people whose silhouettes were just captured redraw.
        let mut shadow_layers_drawn = 0;
        if let Some(pass) = &self.scene_pass {
            if let Some(imposters) = &self.imposters {
                pass.lights()
                    .set_people(people.casters, imposters.take_captured(), Instant::now());
            }
            shadow_layers_drawn =
                pass.record_shadows_if_stale(&self.queue, &mut encoder, |rp, layer, cards| {
                    if let Some(imposters) = &self.imposters {
                        imposters.record_shadow_cards(rp, layer, cards);
                    }
                });
        }
        if camera_rgba.is_some() && region != Some(full) && !keyed {
            encoder.copy_buffer_to_buffer(
                targets.upload.buffer(),
                CAMERA_OFFSET,
                &targets.output,
                0,
                pixel_bytes as u64,
            );
        }
        if draw_scene
            && let (Some(pass), Some(scene), Some(rect)) = (&self.scene_pass, &targets.scene, drawn)
        {
            pass.record(
                &mut encoder,
                &scene.colour.view,
                &scene.depth.view,
                &scene.frame,
                rect,
            );
            if let Some((_, fire)) = &self.fire {
                fire.record(
                    &mut encoder,
                    &scene.colour.view,
                    &scene.depth.view,
                    &scene.frame,
                    rect,
                );
            }
            if let (Some(phantoms), Some(shadow), Some(light)) =
                (&self.phantoms, &targets.shadow, &targets.phantom_light)
            {
                phantoms.record(&mut encoder, &shadow.view, &light.view, &scene.frame, rect);
            }
            if draws_people
                && let (Some(imposters), Some(people_targets)) = (&self.imposters, &targets.people)
            {
                imposters.record_draw(
                    &mut encoder,
                    people_targets,
                    &scene.frame,
                    people.imposters,
                    rect,
                );
            }
        }
        // The statistics read the frame where the composite does: the key's output (its
        // matte in byte 3), or the camera buffer.
        if let Some(plan) = &color {
            targets.color.record(&self.color, &mut encoder, plan);
        }
        if let Some(region) = region {
            let variant = match (&color, transfer.mode) {
                (None, _) => composite::Transfer::None,
                (Some(_), ColorTransferMode::RenderToVideo) => composite::Transfer::Render,
                (Some(_), ColorTransferMode::VideoToRender) => composite::Transfer::Video,
            };
            self.composite
                .record(&mut encoder, &targets.composite, region, variant);
        }
        encoder.copy_buffer_to_buffer(
            &targets.output,
            0,
            targets.readback.buffer(),
            0,
            pixel_bytes as u64,
        );
        let mut timed = false;
        if color.is_some() {
            encoder.copy_buffer_to_buffer(
                &targets.color.transfer,
                0,
                targets.readback.buffer(),
                pixel_bytes as u64,
                color_stats::TRANSFER_BYTES,
            );
            timed = targets.color.copy_timer(
                &mut encoder,
                targets.readback.buffer(),
                pixel_bytes as u64 + color_stats::TRANSFER_BYTES,
            );
        }
        let submission = self.queue.submit([encoder.finish()]);
        // Validation errors are known once the submit returns; stop before waiting on work
        // that the GPU has refused. Shadow maps this frame meant to draw are then not drawn:
        // the next frame draws them all again.
        if let Err(err) = scopes.pop() {
            if let Some(pass) = &self.scene_pass {
                pass.lights().forget_drawn();
            }
            return Err(err.into());
        }
        targets.upload.request_map();
        targets.readback.request_map();
        self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        let render = started.elapsed();

        let started = Instant::now();
        const TRANSFER: usize = color_stats::TRANSFER_BYTES as usize;
        let mut tail = [0u8; TRANSFER + TIMER_BYTES as usize];
        let tail_len = match (color.is_some(), timed) {
            (false, _) => 0,
            (true, false) => TRANSFER,
            (true, true) => tail.len(),
        };
        targets
            .readback
            .read_into(pixel_bytes as u64, out, &mut tail[..tail_len])?;
        let readback = started.elapsed();
        let period = self.queue.get_timestamp_period();
        Ok(FrameReport {
            timings: RenderTimings {
                upload,
                render,
                readback,
            },
            transfer: color.map(|_| TransferReport {
                statistics_gpu_ms: if timed {
                    timer_ms(&tail[TRANSFER..], period)
                } else {
                    None
                },
                ..crate::transfer::report_from_bytes(&tail[..TRANSFER], transfer.mode)
            }),
            shadow_layers_drawn,
        })
    }

    /// Writes this frame's uniforms and camera pixels into the mapped upload buffer.
    fn upload(
        &self,
        targets: &FrameTargets,
        frame: &Frame<'_>,
        render_present: bool,
        region: PixelRect,
        color: Option<&Plan>,
        draws_people: bool,
    ) -> Result<(), RenderError> {
        let (camera_rgba, pose) = (frame.camera_rgba, frame.pose);
        let (width, height) = targets.size();
        targets.readback.reset(&self.device)?;
        targets.upload.ensure_mapped(&self.device)?;
        let mut flags = 0;
        if render_present {
            flags |= composite::FLAG_RENDER;
        }
        if camera_rgba.is_some() {
            flags |= composite::FLAG_CAMERA;
        }
        if camera_rgba.is_some() && frame.keyer.is_some() && targets.key.is_some() {
            flags |= composite::FLAG_KEYED;
        }
        if draws_people {
            flags |= composite::FLAG_PEOPLE;
        }
        if render_present && self.phantoms.is_some() && targets.shadow.is_some() {
            flags |= composite::FLAG_SHADOW;
        }
        let params = CompositeParams {
            size: [width, height],
            camera_pitch: targets
                .key
                .as_ref()
                .map_or(width, |_| super::key_pass::keyed_pitch(width)),
            flags,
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
        if let Some(plan) = color {
            let reduce = super::transfer::reduce_params(frame.transfer, plan.partial_count);
            targets
                .color
                .write_params(&mut block[COLOR_PARAMS_OFFSET as usize..], plan, &reduce);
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
