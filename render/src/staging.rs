//! Mappable staging buffers that stay allocated for the life of a user's frame targets.
//!
//! The upload buffer (MAP_WRITE | COPY_SRC) carries each frame's uniforms and camera pixels;
//! the readback buffer (MAP_READ | COPY_DST) receives the finished frame. Both are mapped again
//! right after the frame's submission, so the mapping completes during the same wait as the
//! GPU work: the next frame finds its upload buffer mapped and writes into it directly, with no
//! per-frame staging allocation (`Queue::write_buffer` makes one per call). Each buffer tracks
//! its map state, so a frame that failed half-way leaves the next one a clean start.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use super::{GPU_WAIT_TIMEOUT, RenderError};

const UNMAPPED: u8 = 0;
const PENDING: u8 = 1;
const MAPPED: u8 = 2;
const FAILED: u8 = 3;

#[derive(Debug)]
pub(super) struct StagingBuffer {
    buffer: wgpu::Buffer,
    mode: wgpu::MapMode,
    /// Written by the map callback (on whichever thread polls), read by the render thread.
    state: Arc<AtomicU8>,
}

impl StagingBuffer {
    /// A CPU-to-GPU buffer, created mapped so the first frame can write at once.
    pub fn upload(device: &wgpu::Device, label: &str, size: u64) -> Self {
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::MAP_WRITE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: true,
        });
        Self {
            buffer,
            mode: wgpu::MapMode::Write,
            state: Arc::new(AtomicU8::new(MAPPED)),
        }
    }

    /// A GPU-to-CPU buffer, unmapped until a frame has been copied into it.
    pub fn readback(device: &wgpu::Device, label: &str, size: u64) -> Self {
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            buffer,
            mode: wgpu::MapMode::Read,
            state: Arc::new(AtomicU8::new(UNMAPPED)),
        }
    }

    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer
    }

    /// Asks for the whole buffer to be mapped once the work already submitted is done; the
    /// mapping completes during the next `Device::poll` that waits for that work.
    pub fn request_map(&self) {
        self.state.store(PENDING, Ordering::Release);
        let state = Arc::clone(&self.state);
        self.buffer.slice(..).map_async(self.mode, move |result| {
            state.store(
                if result.is_ok() { MAPPED } else { FAILED },
                Ordering::Release,
            );
        });
    }

    /// Makes sure the buffer is mapped, waiting for the GPU only when a previous frame did not
    /// leave it mapped (its submission failed, or its map request did).
    pub fn ensure_mapped(&self, device: &wgpu::Device) -> Result<(), RenderError> {
        match self.state.load(Ordering::Acquire) {
            MAPPED => return Ok(()),
            PENDING => {}
            _ => self.request_map(),
        }
        device.poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(GPU_WAIT_TIMEOUT),
        })?;
        self.check_mapped()
    }

    /// Returns the buffer to the unmapped state whatever an earlier, failed frame left it in,
    /// so this frame may copy into it.
    pub fn reset(&self, device: &wgpu::Device) -> Result<(), RenderError> {
        if self.state.load(Ordering::Acquire) == PENDING {
            device.poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(GPU_WAIT_TIMEOUT),
            })?;
        }
        self.unmap();
        Ok(())
    }

    fn check_mapped(&self) -> Result<(), RenderError> {
        match self.state.load(Ordering::Acquire) {
            MAPPED => Ok(()),
            FAILED => {
                self.state.store(UNMAPPED, Ordering::Release);
                Err(RenderError::Map(wgpu::BufferAsyncError))
            }
            _ => Err(RenderError::MapIncomplete),
        }
    }

    /// Copies `data` into the mapped buffer at `offset` (8-byte aligned, length a multiple of 4).
    pub fn write(&self, offset: u64, data: &[u8]) -> Result<(), RenderError> {
        let end = offset + data.len() as u64;
        let mut view = self.buffer.slice(offset..end).get_mapped_range_mut()?;
        view.copy_from_slice(data);
        Ok(())
    }

    /// Copies `data`, rows of `row_bytes`, into the mapped buffer at `offset` with rows `pitch`
    /// bytes apart (the padding between rows is left as it was).
    pub fn write_rows(
        &self,
        offset: u64,
        data: &[u8],
        row_bytes: u32,
        pitch: u32,
    ) -> Result<(), RenderError> {
        let rows = data.len() / row_bytes.max(1) as usize;
        let end = offset + rows as u64 * u64::from(pitch);
        let mut view = self.buffer.slice(offset..end).get_mapped_range_mut()?;
        for (row, src) in data.chunks_exact(row_bytes as usize).enumerate() {
            let at = row * pitch as usize;
            view.slice(at..at + src.len()).copy_from_slice(src);
        }
        Ok(())
    }

    /// Hands a mapped buffer back to the GPU (and forgets a failed mapping).
    pub fn unmap(&self) {
        match self.state.load(Ordering::Acquire) {
            MAPPED => {
                self.state.store(UNMAPPED, Ordering::Release);
                self.buffer.unmap();
            }
            FAILED => self.state.store(UNMAPPED, Ordering::Release),
            _ => {}
        }
    }

    /// Copies the first `len` bytes of the mapped buffer into `out` (replacing its contents,
    /// reusing its allocation) and the `tail.len()` bytes after them into `tail`, then unmaps.
    pub fn read_into(
        &self,
        len: u64,
        out: &mut Vec<u8>,
        tail: &mut [u8],
    ) -> Result<(), RenderError> {
        self.check_mapped()?;
        let end = len + tail.len() as u64;
        let copied = self.buffer.slice(..end).get_mapped_range().map(|view| {
            out.clear();
            out.extend_from_slice(&view[..len as usize]);
            tail.copy_from_slice(&view[len as usize..]);
        });
        self.unmap();
        Ok(copied?)
    }
}
