//! [`StandaloneKey`]: key targets with their own camera and readback buffers, for keying one
//! frame at a time outside the renderer (the CLI, the tests, the benchmark). Uploads go through
//! `Queue::write_buffer` and the result through a buffer mapped per frame: simple, and
//! measured in the benchmark as the round trip; the server's path keeps the camera frame on the
//! GPU and reads the matte from [`KeyTargets::keyed`] in the composite instead.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::super::{ErrorScopes, GPU_WAIT_TIMEOUT, GpuError, RenderError};
use super::{KeyPass, KeyTargets};
use mrdome_model::chroma_key::Keyer;

/// A [`KeyTargets`] with its own camera and readback buffers, for keying frames one at a time.
#[derive(Debug)]
pub struct StandaloneKey {
    camera: wgpu::Buffer,
    readback: wgpu::Buffer,
    targets: KeyTargets,
}

impl StandaloneKey {
    pub fn size(&self) -> (u32, u32) {
        self.targets.size()
    }
}

/// Where the time of [`KeyPass::key_frame`] went, measured on the CPU.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct KeyTimings {
    /// Queueing the camera frame for upload.
    pub upload: Duration,
    /// Recording, submitting and waiting for the copy in, the pass and the copy out.
    pub key: Duration,
    /// Mapping the result and copying it out.
    pub readback: Duration,
}

impl KeyTimings {
    pub fn total(&self) -> Duration {
        self.upload + self.key + self.readback
    }
}

impl KeyPass {
    /// Targets with their own camera and readback buffers, keyed by `keyer` until a frame
    /// asks for another.
    ///
    /// # Errors
    /// As [`targets`](Self::targets).
    pub fn standalone(
        &self,
        width: u32,
        height: u32,
        keyer: &Keyer,
    ) -> Result<StandaloneKey, GpuError> {
        self.check_size(width, height)?;
        let pixel_bytes = super::pixel_buffer_bytes(width, height);
        let scopes = ErrorScopes::push(&self.device);
        let camera = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("key camera"),
            size: pixel_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("key readback"),
            size: u64::from(super::keyed_pitch(width)) * u64::from(height) * 4,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        scopes.pop().map_err(|source| GpuError::Wgpu {
            context: "allocating key buffers",
            source,
        })?;
        let targets = self.targets(&camera, None, width, height, keyer)?;
        Ok(StandaloneKey {
            camera,
            readback,
            targets,
        })
    }

    /// Keys one tightly packed sRGB RGBA8 frame and leaves the result in `out` (RGBA8: the
    /// despilled colour, the matte in alpha), resized to the frame's length.
    ///
    /// # Errors
    /// [`RenderError::CameraFrameSize`] for a frame of the wrong length; the other
    /// [`RenderError`]s for a GPU failure, after which the next frame keys normally.
    // Times its own stages on the wall clock: what `mrdome key` and `mrdome bench key` report.
    #[allow(clippy::disallowed_methods)]
    pub fn key_frame(
        &self,
        frame: &mut StandaloneKey,
        keyer: &Keyer,
        rgba: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<KeyTimings, RenderError> {
        let (width, height) = frame.size();
        let expected = width as usize * height as usize * 4;
        if rgba.len() != expected {
            return Err(RenderError::CameraFrameSize {
                width,
                height,
                expected,
                actual: rgba.len(),
            });
        }
        let started = Instant::now();
        self.queue.write_buffer(&frame.camera, 0, rgba);
        self.set_keyer(&mut frame.targets, keyer);
        let upload = started.elapsed();

        let started = Instant::now();
        let scopes = ErrorScopes::push(&self.device);
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("key frame"),
            });
        self.dispatch(&mut encoder, &frame.targets);
        encoder.copy_buffer_to_buffer(
            &frame.targets.keyed,
            0,
            &frame.readback,
            0,
            frame.readback.size(),
        );
        let submission = self.queue.submit([encoder.finish()]);
        scopes.pop()?;
        let (sender, mapped) = mpsc::sync_channel(1);
        frame
            .readback
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |result| {
                // The receiver waits below; if it is gone there is nobody left to tell.
                if sender.send(result).is_err() {
                    tracing::debug!("key readback mapped after its frame was abandoned");
                }
            });
        self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        let key = started.elapsed();

        let started = Instant::now();
        mapped
            .try_recv()
            .map_err(|_| RenderError::MapIncomplete)??;
        // The keyed rows are padded to the pitch; the caller gets them tightly packed.
        let pitch_bytes = super::keyed_pitch(width) as usize * 4;
        let row_bytes = width as usize * 4;
        let copied = frame.readback.slice(..).get_mapped_range().map(|view| {
            out.clear();
            out.reserve(expected);
            for row in view.chunks_exact(pitch_bytes) {
                out.extend_from_slice(&row[..row_bytes]);
            }
        });
        frame.readback.unmap();
        copied?;
        Ok(KeyTimings {
            upload,
            key,
            readback: started.elapsed(),
        })
    }

    /// Runs the pass again on the frame already in `frame`'s camera buffer and waits for it,
    /// with no transfer either way: the pass's own cost, as inside the composite's frame.
    ///
    /// # Errors
    /// A [`RenderError`] for a GPU failure.
    // Times the pass on the wall clock, for `mrdome bench key`.
    #[allow(clippy::disallowed_methods)]
    pub fn rekey(&self, frame: &mut StandaloneKey, keyer: &Keyer) -> Result<Duration, RenderError> {
        self.set_keyer(&mut frame.targets, keyer);
        let started = Instant::now();
        let scopes = ErrorScopes::push(&self.device);
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("rekey"),
            });
        self.dispatch(&mut encoder, &frame.targets);
        let submission = self.queue.submit([encoder.finish()]);
        scopes.pop()?;
        self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission),
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        Ok(started.elapsed())
    }
}
