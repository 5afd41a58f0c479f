//! Frames whose render the caller supplies instead of the mesh pass: "composite this linear
//! render over this video" (the offline `mrdome color-transfer` tool, tests), and reading a
//! mesh pass's render back (`mrdome bench color`, tests) to give a reference the same input.
//!
//! [`Renderer::composite`] goes through the same per-frame path as a dome user's frame,
//! scissored to the bounds of the render's coverage as the mesh pass's screen bounds scissor
//! a scene; the render is stored as f16, as the mesh pass stores its own.

use mrdome_protocol::{Intrinsics, Pose};

use super::frame::{Frame, FrameReport, RenderSource};
use super::projection::PixelRect;
use super::staging::StagingBuffer;
use super::{
    ErrorScopes, FrameTargets, GPU_WAIT_TIMEOUT, GpuError, RenderError, Renderer, TransferRequest,
};

/// Bytes of one preloaded render pixel (`Rgba16Float`).
const RENDER_PIXEL_BYTES: u32 = 8;

/// A render value as the render texture stores it (rounded to f16, as the mesh pass's target
/// does): what the composite and the statistics see, and so what a reference must be given.
pub fn as_stored(value: f32) -> f32 {
    half::f16::from_f32(value).to_f32()
}

use super::wgpu_util::F16_MAX;

/// Checks a caller's render: `width * height` pixels, every value finite and within f16 range.
/// Returns the bounds of its coverage (pixels with a > 0), `None` where nothing is covered.
pub(super) fn check_render(
    render: &[[f32; 4]],
    width: u32,
    height: u32,
) -> Result<Option<PixelRect>, RenderError> {
    let expected = width as usize * height as usize;
    if render.len() != expected {
        return Err(RenderError::RenderSize {
            width,
            height,
            expected,
            actual: render.len(),
        });
    }
    let storable = |c: &f32| c.is_finite() && c.abs() <= F16_MAX;
    if let Some(index) = render.iter().position(|px| !px.iter().all(storable)) {
        return Err(RenderError::NonFiniteRender { index });
    }
    let (mut lo, mut hi) = ([u32::MAX; 2], [0u32; 2]);
    for (i, px) in render.iter().enumerate() {
        if px[3] > 0.0 {
            let (x, y) = ((i % width as usize) as u32, (i / width as usize) as u32);
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x + 1), hi[1].max(y + 1)];
        }
    }
    Ok((hi[0] > lo[0]).then(|| PixelRect {
        x: lo[0],
        y: lo[1],
        width: hi[0] - lo[0],
        height: hi[1] - lo[1],
    }))
}

pub(super) use super::wgpu_util::write_rgba_f16 as write_render;

/// A pose for frames without a scene: nothing projects, but the frame uniforms need one.
fn neutral_pose(width: u32, height: u32) -> Pose {
    Pose {
        position: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
        intrinsics: Intrinsics::from_vertical_fov(width, height, 60.0),
        lens: mrdome_protocol::Lens::Pinhole,
    }
}

impl Renderer {
    /// Targets for [`composite`](Self::composite): a user's frame targets with a render
    /// texture the caller fills.
    ///
    /// # Errors
    /// As [`targets`](Self::targets).
    pub fn composite_targets(&self, width: u32, height: u32) -> Result<FrameTargets, GpuError> {
        let scopes = ErrorScopes::push(&self.device);
        let targets = FrameTargets::new(
            &self.device,
            super::targets::Passes {
                scene: None,
                composite: &self.composite,
                color: &self.color,
                key: None,
                imposters: None,
                phantoms: false,
                phantom_depth: false,
                surround: None,
            },
            width,
            height,
            true,
        );
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating composite targets",
            source,
        })?;
        targets
    }

    /// Composites `render` (linear RGB, coverage in `[3]`, row 0 at the top; stored as f16,
    /// see [`as_stored`]) over `video` (sRGB RGBA8) exactly as a dome user's frame is
    /// composited, colour transfer included:
    /// [`load_render`](Self::load_render), then [`composite_loaded`](Self::composite_loaded).
    ///
    /// # Errors
    /// As those two.
    pub fn composite(
        &mut self,
        targets: &mut FrameTargets,
        video: &[u8],
        render: &[[f32; 4]],
        transfer: &TransferRequest,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        self.load_render(targets, render)?;
        self.composite_loaded(targets, video, transfer, out)
    }

    /// Uploads `render` into the targets' render texture, for any number of
    /// [`composite_loaded`](Self::composite_loaded) calls (as a mesh pass leaves its render on
    /// the GPU).
    ///
    /// # Errors
    /// [`RenderError::RenderSize`] or [`RenderError::NonFiniteRender`] for a bad render,
    /// [`RenderError::NoRenderTarget`] for targets not made by
    /// [`composite_targets`](Self::composite_targets).
    pub fn load_render(
        &self,
        targets: &mut FrameTargets,
        render: &[[f32; 4]],
    ) -> Result<(), RenderError> {
        let (width, height) = targets.size();
        let drawn = check_render(render, width, height)?;
        let Some(texture) = targets.preloaded.as_ref().map(|t| &t.texture) else {
            return Err(RenderError::NoRenderTarget);
        };
        let scopes = ErrorScopes::push(&self.device);
        write_render(&self.queue, texture, render, width, height);
        scopes.pop()?;
        targets.preloaded_bounds = drawn;
        Ok(())
    }

    /// Composites the render last loaded with [`load_render`](Self::load_render) over `video`.
    ///
    /// # Errors
    /// As [`render_frame`](Self::render_frame).
    pub fn composite_loaded(
        &mut self,
        targets: &mut FrameTargets,
        video: &[u8],
        transfer: &TransferRequest,
        out: &mut Vec<u8>,
    ) -> Result<FrameReport, RenderError> {
        let (width, height) = targets.size();
        let pose = neutral_pose(width, height);
        let frame = Frame {
            camera_rgba: Some(video),
            pose: &pose,
            keyer: None,
            people: Default::default(),
            transfer,
        };
        let drawn = targets.preloaded_bounds;
        self.render_from(RenderSource::Preloaded(drawn), targets, &frame, out)
    }

    /// The linear render the mesh pass left in `targets` (its last frame), f16 widened to f32,
    /// row 0 at the top: what the composite blended, for a reference to be given the same.
    ///
    /// # Errors
    /// [`RenderError::NoRenderTarget`] for targets without a mesh pass; GPU failures.
    pub fn read_render(&self, targets: &FrameTargets) -> Result<Vec<[f32; 4]>, RenderError> {
        let Some(scene) = targets.scene.as_ref() else {
            return Err(RenderError::NoRenderTarget);
        };
        let (w, h) = targets.size();
        let row_bytes =
            (w * RENDER_PIXEL_BYTES).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let scopes = ErrorScopes::push(&self.device);
        let staging = StagingBuffer::readback(
            &self.device,
            "render readback",
            u64::from(row_bytes) * u64::from(h),
        );
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_texture_to_buffer(
            scene.colour.texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: staging.buffer(),
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row_bytes),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        let submission = self.queue.submit([encoder.finish()]);
        scopes.pop()?;
        staging.request_map();
        self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        let mut bytes = Vec::new();
        staging.read_into(u64::from(row_bytes) * u64::from(h), &mut bytes, &mut [])?;
        let mut pixels = Vec::with_capacity(w as usize * h as usize);
        for row in bytes.chunks_exact(row_bytes as usize) {
            for px in row[..(w * RENDER_PIXEL_BYTES) as usize].chunks_exact(8) {
                pixels.push(std::array::from_fn(|c| {
                    half::f16::from_bits(u16::from_le_bytes([px[2 * c], px[2 * c + 1]])).to_f32()
                }));
            }
        }
        Ok(pixels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_checks_size_finiteness_and_finds_coverage_bounds() {
        let mut render = vec![[0.0f32; 4]; 6 * 4];
        assert_eq!(check_render(&render, 6, 4).expect("valid"), None);
        render[6 + 2][3] = 0.25;
        render[2 * 6 + 4][3] = 1.0;
        assert_eq!(
            check_render(&render, 6, 4).expect("valid"),
            Some(PixelRect {
                x: 2,
                y: 1,
                width: 3,
                height: 2
            })
        );
        assert!(matches!(
            check_render(&render, 5, 4),
            Err(RenderError::RenderSize { .. })
        ));
        render[3][1] = f32::NAN;
        assert!(matches!(
            check_render(&render, 6, 4),
            Err(RenderError::NonFiniteRender { index: 3 })
        ));
        render[3][1] = 0.0;
        render[5][0] = 1e5;
        assert!(matches!(
            check_render(&render, 6, 4),
            Err(RenderError::NonFiniteRender { index: 5 })
        ));
    }
}
