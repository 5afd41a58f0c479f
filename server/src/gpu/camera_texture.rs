//! The camera frame as a texture for the colour statistics: four packed sRGB RGBA8 pixels per
//! `Rgba32Uint` texel, so that at stride 1 one fetch brings four samples. A CPU rasteriser
//! reads textures in SIMD but storage buffers one lane at a time, which makes this copy (one
//! memcpy-like GPU copy per frame) far cheaper than reading the composite's camera buffer.

use super::RenderError;
use super::staging::StagingBuffer;

/// Camera pixels per texel (`Rgba32Uint`, one packed RGBA8 pixel per channel).
pub(super) const PIXELS_PER_TEXEL: u32 = 4;

/// The camera frame as an `Rgba32Uint` texture for stage 1 (four packed pixels per texel),
/// copied from the upload buffer each frame that runs the statistics. Texture copies need rows
/// of a multiple of 256 bytes: frames whose width is a multiple of 64 copy straight from the
/// tightly packed camera bytes, others from a padded copy the CPU writes beside them.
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

    /// Upload bytes the padded copy needs beside the camera bytes (0 when none is needed).
    pub fn padded_bytes(width: u32, height: u32) -> u64 {
        let pitch = Self::pitch_of(width);
        if pitch == width * 4 {
            0
        } else {
            u64::from(pitch) * u64::from(height)
        }
    }

    /// Upload bytes of the camera frame in the layout the texture copy reads: rows padded to
    /// 256 bytes.
    pub fn copy_bytes(width: u32, height: u32) -> u64 {
        u64::from(Self::pitch_of(width)) * u64::from(height)
    }

    /// Writes `rgba` at `offset` in the mapped upload buffer in the layout
    /// [`record_copy`](Self::record_copy) reads when given `offset` for both offsets.
    pub fn write_for_copy(
        &self,
        upload: &StagingBuffer,
        offset: u64,
        rgba: &[u8],
    ) -> Result<(), RenderError> {
        upload.write_rows(offset, rgba, self.tight_row_bytes(), self.pitch())
    }

    /// Writes the padded copy of `rgba` at `padded_offset` in the mapped upload buffer, when
    /// this width needs one.
    pub fn write_padded(
        &self,
        upload: &StagingBuffer,
        padded_offset: u64,
        rgba: &[u8],
    ) -> Result<(), RenderError> {
        if self.pitch() == self.tight_row_bytes() {
            return Ok(());
        }
        upload.write_rows(padded_offset, rgba, self.tight_row_bytes(), self.pitch())
    }

    /// Records the copy into the texture: from the tight bytes at `tight_offset` when their
    /// rows are aligned, else from the padded copy at `padded_offset`.
    pub fn record_copy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        upload: &wgpu::Buffer,
        tight_offset: u64,
        padded_offset: u64,
    ) {
        let aligned = self.pitch() == self.tight_row_bytes();
        let offset = if aligned { tight_offset } else { padded_offset };
        self.record_copy_at(encoder, upload, offset);
    }

    /// Records the copy into the texture from the chroma key's output, whose rows are already
    /// padded to the texture copy's pitch ([`keyed_pitch`](super::key_pass::keyed_pitch)):
    /// both round the width up to 64 pixels (256 bytes), so the pitches agree.
    pub fn record_copy_from_keyed(&self, encoder: &mut wgpu::CommandEncoder, keyed: &wgpu::Buffer) {
        self.record_copy_at(encoder, keyed, 0);
    }

    /// The copy from `source` at `offset`, rows of [`pitch`](Self::pitch) bytes.
    fn record_copy_at(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        source: &wgpu::Buffer,
        offset: u64,
    ) {
        encoder.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: source,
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
    fn aligned_widths_copy_in_place_and_others_from_a_padded_copy() {
        // 1280 pixels are 5120 bytes, 20 rows of 256: no padded copy.
        assert_eq!(CameraTexture::padded_bytes(1280, 720), 0);
        assert_eq!(CameraTexture::copy_bytes(1280, 720), 1280 * 4 * 720);
        // 641 pixels are 161 texels of 16 bytes, 2576 bytes, padded to 2816.
        assert_eq!(CameraTexture::padded_bytes(641, 359), 2816 * 359);
        assert_eq!(CameraTexture::padded_bytes(1, 1), 256);
        assert_eq!(CameraTexture::copy_bytes(8191, 3), 32768 * 3);
    }

    #[test]
    fn the_keyed_buffer_rows_are_the_texture_copy_pitch() {
        for width in 1..3000 {
            assert_eq!(
                CameraTexture::pitch_of(width),
                super::super::key_pass::keyed_pitch(width) * 4,
                "{width}"
            );
        }
    }
}
