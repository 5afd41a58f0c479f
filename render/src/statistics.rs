//! Colour statistics alone, for frames larger than the composite's storage buffers allow (an
//! 8192x8192 frame is 256 MiB of RGBA8; lavapipe binds 128 MiB) and for timing the statistics
//! by themselves. The same passes as a dome user's frame (`color_stats`), but reading the
//! camera frame from a texture (a texture holds what no storage binding can), and only the
//! transfer block comes back.

use std::time::{Duration, Instant};

use super::camera_texture::CameraTexture;
use super::color_stats::{self, CameraSource, TRANSFER_BYTES};
use super::color_targets::{COLOR_PARAMS_BYTES, ColorStatsTargets, StatsInputs};
use super::preloaded::{check_render, write_render};
use super::staging::StagingBuffer;
use super::targets::PRELOADED_FORMAT;
use super::wgpu_util::Target;
use super::{
    ErrorScopes, GPU_WAIT_TIMEOUT, GpuError, RenderError, Renderer, TransferReport, TransferRequest,
};

/// A stand-alone statistics run's GPU resources for one frame size: no output, no composite.
#[derive(Debug)]
pub struct StatisticsTargets {
    width: u32,
    height: u32,
    upload: StagingBuffer,
    uniforms: wgpu::Buffer,
    render: Option<Target>,
    camera: CameraTexture,
    color: ColorStatsTargets,
    readback: StagingBuffer,
}

impl StatisticsTargets {
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
}

impl Renderer {
    /// Targets for [`statistics`](Self::statistics) of frames up to the largest buffer, with
    /// a render texture when `with_render`.
    ///
    /// # Errors
    /// [`GpuError::FrameSize`] for sizes beyond the device, [`GpuError::Wgpu`] when
    /// allocation fails.
    pub fn statistics_targets(
        &self,
        width: u32,
        height: u32,
        with_render: bool,
    ) -> Result<StatisticsTargets, GpuError> {
        let limits = self.device.limits();
        let refuse = |reason: String| GpuError::FrameSize {
            width,
            height,
            reason,
        };
        if width == 0 || height == 0 || width.max(height) > limits.max_texture_dimension_2d {
            return Err(refuse(format!(
                "each side must be in 1..={}",
                limits.max_texture_dimension_2d
            )));
        }
        let params_bytes = COLOR_PARAMS_BYTES;
        let camera_bytes = CameraTexture::copy_bytes(width, height);
        if params_bytes + camera_bytes > limits.max_buffer_size {
            return Err(refuse(format!(
                "{camera_bytes} bytes exceed the largest buffer, {}",
                limits.max_buffer_size
            )));
        }
        let scopes = ErrorScopes::push(&self.device);
        let buffer = |label, size, usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let copy_dst = wgpu::BufferUsages::COPY_DST;
        let uniforms = buffer(
            "statistics uniforms",
            params_bytes,
            wgpu::BufferUsages::UNIFORM | copy_dst,
        );
        let render = with_render.then(|| {
            let texture = self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some("statistics render"),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: PRELOADED_FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            let view = texture.create_view(&Default::default());
            Target { texture, view }
        });
        let camera = CameraTexture::new(&self.device, width, height);
        let color = ColorStatsTargets::new(
            &self.device,
            &self.color,
            &StatsInputs {
                uniforms: &uniforms,
                params_offset: 0,
                render: render
                    .as_ref()
                    .map_or(self.composite.no_render(), |r| &r.view),
                srgb_to_linear: self.composite.srgb_to_linear(),
                camera: CameraSource::Texture(&camera),
                real_depth: self.composite.no_depth(),
                objects: self.composite.no_objects(),
            },
            width,
            height,
        );
        let targets = StatisticsTargets {
            width,
            height,
            upload: StagingBuffer::upload(
                &self.device,
                "statistics upload",
                params_bytes + camera_bytes,
            ),
            uniforms,
            render,
            camera,
            color,
            readback: StagingBuffer::readback(&self.device, "statistics readback", TRANSFER_BYTES),
        };
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating statistics targets",
            source,
        })?;
        Ok(targets)
    }

    /// The colour statistics (and transfer) of `video` and, when the targets have a render
    /// texture, of `render`, computed by the server's statistics passes alone. Returns the
    /// report and the time from upload to readback.
    ///
    /// # Errors
    /// A video or render of the wrong size, a render without a render texture, GPU failures.
    // Times the pass on the wall clock, for `mrdome color-transfer`.
    #[allow(clippy::disallowed_methods)]
    pub fn statistics(
        &self,
        targets: &mut StatisticsTargets,
        video: &[u8],
        render: Option<&[[f32; 4]]>,
        transfer: &TransferRequest,
    ) -> Result<(TransferReport, Duration), RenderError> {
        let (width, height) = targets.size();
        let pixel_bytes = width as usize * height as usize * 4;
        if video.len() != pixel_bytes {
            return Err(RenderError::CameraFrameSize {
                width,
                height,
                expected: pixel_bytes,
                actual: video.len(),
            });
        }
        let scopes = ErrorScopes::push(&self.device);
        let drawn = match (render, &targets.render) {
            (Some(r), Some(texture)) => {
                let drawn = check_render(r, width, height)?;
                write_render(&self.queue, &texture.texture, r, width, height);
                drawn
            }
            (Some(_), None) => return Err(RenderError::NoRenderTarget),
            (None, _) => None,
        };
        let plan = color_stats::plan(width, height, transfer.stride, drawn);
        let started = Instant::now();
        let params_bytes = COLOR_PARAMS_BYTES;
        let mut block = [0u8; COLOR_PARAMS_BYTES as usize];
        let reduce = super::transfer::reduce_params(transfer, plan.partial_count, 0, false);
        targets.color.write_params(&mut block, &plan, &reduce);
        targets.readback.reset(&self.device)?;
        targets.upload.ensure_mapped(&self.device)?;
        targets.upload.write(0, &block)?;
        targets
            .camera
            .write_for_copy(&targets.upload, params_bytes, video)?;
        targets.upload.unmap();
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("statistics"),
            });
        let upload = targets.upload.buffer();
        encoder.copy_buffer_to_buffer(upload, 0, &targets.uniforms, 0, params_bytes);
        targets
            .camera
            .record_copy(&mut encoder, upload, params_bytes);
        targets.color.record(&self.color, &mut encoder, &plan);
        encoder.copy_buffer_to_buffer(
            &targets.color.transfer,
            0,
            targets.readback.buffer(),
            0,
            TRANSFER_BYTES,
        );
        let submission = self.queue.submit([encoder.finish()]);
        scopes.pop()?;
        targets.upload.request_map();
        targets.readback.request_map();
        self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        let mut tail = [0u8; TRANSFER_BYTES as usize];
        targets.readback.read_into(0, &mut Vec::new(), &mut tail)?;
        Ok((
            crate::transfer::report_from_bytes(&tail, transfer.mode),
            started.elapsed(),
        ))
    }
}
