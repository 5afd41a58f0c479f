//! The camera frame as a texture for the stand-alone colour statistics (`statistics`):
//! four packed sRGB RGBA8 pixels per `Rgba32Uint` texel, so that at stride 1 one fetch brings
//! four samples. A texture holds frames larger than any storage binding (an 8192x8192 frame is
//! 256 MiB); a user's frame is read from its camera buffer instead, with no copy.

use super::RenderError;
use super::staging::StagingBuffer;

/// Camera pixels per texel (`Rgba32Uint`, one packed RGBA8 pixel per channel).
pub(super) const PIXELS_PER_TEXEL: u32 = 4;

/// The camera frame as an `Rgba32Uint` texture for stage 1 (four packed pixels per texel),
/// copied from the upload buffer, where the CPU writes it in rows padded to the 256 bytes a
/// texture copy needs.
#[derive(Debug)]
pub(super) struct CameraTexture {
    texture: wgpu::Texture,
    pub view: wgpu::TextureView,
    width: u32,
    height: u32,
}

impl CameraTexture {
    pub fn new(device: &wgpu::Device, width: u32, height: u32) -> Self {
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("camera texels"),
            size: wgpu::Extent3d {
                width: width.div_ceil(PIXELS_PER_TEXEL),
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba32Uint,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        Self {
            texture,
            view,
            width,
            height,
        }
    }

    fn tight_row_bytes(&self) -> u32 {
        self.width * 4
    }

    /// Row pitch of the copy source: whole texels, padded to 256 bytes.
    fn pitch(&self) -> u32 {
        Self::pitch_of(self.width)
    }

    fn pitch_of(width: u32) -> u32 {
        (width.div_ceil(PIXELS_PER_TEXEL) * 16).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
    }

    /// Upload bytes of the camera frame in the layout the texture copy reads: rows padded to
    /// 256 bytes.
    pub fn copy_bytes(width: u32, height: u32) -> u64 {
        u64::from(Self::pitch_of(width)) * u64::from(height)
    }

    /// Writes `rgba` at `offset` in the mapped upload buffer in the layout
    /// [`record_copy`](Self::record_copy) reads from the same `offset`.
    pub fn write_for_copy(
        &self,
        upload: &StagingBuffer,
        offset: u64,
        rgba: &[u8],
    ) -> Result<(), RenderError> {
        upload.write_rows(offset, rgba, self.tight_row_bytes(), self.pitch())
    }

    /// Records the copy into the texture from `upload` at `offset`, written there by
    /// [`write_for_copy`](Self::write_for_copy): rows of [`pitch`](Self::pitch) bytes.
    pub fn record_copy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        upload: &wgpu::Buffer,
        offset: u64,
    ) {
        encoder.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: upload,
                layout: wgpu::TexelCopyBufferLayout {
                    offset,
                    bytes_per_row: Some(self.pitch()),
                    rows_per_image: Some(self.height),
                },
            },
            self.texture.as_image_copy(),
            wgpu::Extent3d {
                width: self.width.div_ceil(PIXELS_PER_TEXEL),
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_read_rows_padded_to_256_bytes() {
        // 1280 pixels are 5120 bytes, 20 rows of 256.
        assert_eq!(CameraTexture::copy_bytes(1280, 720), 1280 * 4 * 720);
        // 641 pixels are 161 texels of 16 bytes, 2576 bytes, padded to 2816.
        assert_eq!(CameraTexture::copy_bytes(641, 359), 2816 * 359);
        assert_eq!(CameraTexture::copy_bytes(1, 1), 256);
        assert_eq!(CameraTexture::copy_bytes(8191, 3), 32768 * 3);
    }
}
