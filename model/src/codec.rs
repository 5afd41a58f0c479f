//! Image codecs: JPEG for frames on the wire (libjpeg-turbo through `turbojpeg`), PNG for the
//! command line.
//!
//! A [`JpegCodec`] keeps its TurboJPEG handles and its compression buffer, so one per user (or
//! per thread) decodes and encodes every frame without allocating. Frames are tightly packed
//! RGBA8, row 0 at the top. Every input is checked before it reaches TurboJPEG, whose image
//! wrappers panic on short buffers; corrupt or truncated JPEG data is an error, never a panic.
//!
//! An image's size is read from its header and checked before its pixels are allocated: a
//! camera frame's against the size its frame header gave (itself checked against the wire
//! limits), an image file's against [`ImageLimits`], so that a few bytes declaring a huge image
//! are refused, not decoded.

use std::io::Cursor;
use std::path::Path;

/// Why a frame could not be decoded or encoded.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("not a JPEG image, or its header is corrupt: {0}")]
    Header(#[source] turbojpeg::Error),
    #[error(
        "the JPEG is {actual_width}x{actual_height} but the frame header says {expected_width}x{expected_height}"
    )]
    DimensionMismatch {
        expected_width: u32,
        expected_height: u32,
        actual_width: usize,
        actual_height: usize,
    },
    #[error("the JPEG data is corrupt or truncated: {0}")]
    Decode(#[source] turbojpeg::Error),
    #[error("JPEG encoding failed: {0}")]
    Encode(#[source] turbojpeg::Error),
    #[error("cannot start the JPEG codec: {0}")]
    Init(#[source] turbojpeg::Error),
    #[error("an RGBA8 {width}x{height} frame has {expected} bytes, got {actual}")]
    FrameLength {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("frame size {width}x{height} is empty")]
    EmptyFrame { width: u32, height: u32 },
    #[error("JPEG quality must be in 1..=100, got {0}")]
    Quality(u8),
    #[error(
        "the image is {width}x{height}, over the limit of {max_width}x{max_height} and {max_pixels} pixels"
    )]
    TooLarge {
        width: u32,
        height: u32,
        max_width: u32,
        max_height: u32,
        max_pixels: u64,
    },
    #[error("{path}: {source}")]
    Image {
        path: String,
        source: image::ImageError,
    },
}

/// The largest image an image file may hold, checked against its header before any pixel is
/// allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLimits {
    pub max_width: u32,
    pub max_height: u32,
    /// Largest `width * height`.
    pub max_pixels: u64,
}

impl Default for ImageLimits {
    /// 16384 on a side and 8192x8192 pixels in all (256 MiB as RGBA8): the largest frame the
    /// hard cases name.
    fn default() -> Self {
        Self {
            max_width: 16384,
            max_height: 16384,
            max_pixels: 8192 * 8192,
        }
    }
}

impl ImageLimits {
    /// `Ok` for a size within the limits, else [`CodecError::TooLarge`].
    ///
    /// # Errors
    /// [`CodecError::TooLarge`].
    pub fn check(&self, width: u32, height: u32) -> Result<(), CodecError> {
        if width <= self.max_width
            && height <= self.max_height
            && u64::from(width) * u64::from(height) <= self.max_pixels
        {
            return Ok(());
        }
        Err(CodecError::TooLarge {
            width,
            height,
            max_width: self.max_width,
            max_height: self.max_height,
            max_pixels: self.max_pixels,
        })
    }

    /// A bound for the `image` crate's decoders, which check it before they allocate: no more
    /// bytes than these limits' largest image in the widest pixel format (RGBA of f32, 16 bytes
    /// a pixel), and 16 MiB at least for a decoder's own buffers. The size itself is checked
    /// here, once the header is read, so that an image over the limits is
    /// [`CodecError::TooLarge`] whatever its format.
    fn for_image_crate(&self) -> image::Limits {
        let mut limits = image::Limits::default();
        limits.max_alloc = Some(self.max_pixels.saturating_mul(16).max(16 << 20));
        limits
    }
}

/// Chroma subsampling of every JPEG the server sends: 4:2:0, what video decoders and browsers
/// handle fastest, at half the chroma data of 4:4:4.
const SUBSAMPLING: turbojpeg::Subsamp = turbojpeg::Subsamp::Sub2x2;

/// JPEG decoder and reusable encoder with its output scratch buffer.
///
/// Each frame is decoded by a handle of its own. A TurboJPEG handle keeps the Huffman and
/// quantisation tables of the images it has read, tables defined after a scan included, and
/// uses them for a later image that leaves those tables out (as Motion JPEG leaves out the
/// standard Huffman tables); a handle that failed part-way through a header can also keep
/// failing on valid data. A frame must decode to the same pixels whatever came before it, so
/// no decoder state outlives a frame: a handle costs under a microsecond to make, against the
/// milliseconds of the decode. The encoder's handle is kept, and dropped after any error.
pub struct JpegCodec {
    compressor: Option<turbojpeg::Compressor>,
    /// The encoder writes here (sized to TurboJPEG's worst case for the frame size, so it never
    /// reallocates mid-frame), then the JPEG's actual bytes are copied to the caller's buffer.
    scratch: Vec<u8>,
    quality: Option<u8>,
}

impl std::fmt::Debug for JpegCodec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JpegCodec")
            .field("scratch_bytes", &self.scratch.len())
            .field("quality", &self.quality)
            .finish()
    }
}

fn new_compressor() -> Result<turbojpeg::Compressor, CodecError> {
    let mut compressor = turbojpeg::Compressor::new().map_err(CodecError::Init)?;
    compressor
        .set_subsamp(SUBSAMPLING)
        .map_err(CodecError::Init)?;
    Ok(compressor)
}

impl JpegCodec {
    /// # Errors
    /// [`CodecError::Init`] when TurboJPEG cannot allocate its handles.
    pub fn new() -> Result<Self, CodecError> {
        Ok(Self {
            compressor: Some(new_compressor()?),
            scratch: Vec::new(),
            quality: None,
        })
    }

    /// Decodes `jpeg` into `out` as RGBA8 (alpha 255), resizing `out` to exactly
    /// `expected_width * expected_height * 4` bytes (its allocation is reused).
    ///
    /// # Errors
    /// [`CodecError::Header`] for data that is not a JPEG, [`CodecError::DimensionMismatch`]
    /// when its size differs from the frame header's (checked before anything is allocated),
    /// [`CodecError::Decode`] for corrupt or truncated image data, [`CodecError::Init`] when
    /// TurboJPEG cannot allocate a handle.
    pub fn decode_rgba(
        &mut self,
        jpeg: &[u8],
        expected_width: u32,
        expected_height: u32,
        out: &mut Vec<u8>,
    ) -> Result<(), CodecError> {
        // A fresh handle for every frame (see the type's docs).
        let mut decompressor = turbojpeg::Decompressor::new().map_err(CodecError::Init)?;
        Self::decode_with(
            &mut decompressor,
            jpeg,
            expected_width,
            expected_height,
            out,
        )
    }

    fn decode_with(
        decompressor: &mut turbojpeg::Decompressor,
        jpeg: &[u8],
        expected_width: u32,
        expected_height: u32,
        out: &mut Vec<u8>,
    ) -> Result<(), CodecError> {
        let header = decompressor.read_header(jpeg).map_err(CodecError::Header)?;
        if header.width != expected_width as usize || header.height != expected_height as usize {
            return Err(CodecError::DimensionMismatch {
                expected_width,
                expected_height,
                actual_width: header.width,
                actual_height: header.height,
            });
        }
        let (width, height) = (header.width, header.height);
        if width == 0 || height == 0 {
            return Err(CodecError::EmptyFrame {
                width: expected_width,
                height: expected_height,
            });
        }
        out.resize(width * height * 4, 0);
        let image = turbojpeg::Image {
            pixels: out.as_mut_slice(),
            width,
            pitch: width * 4,
            height,
            format: turbojpeg::PixelFormat::RGBA,
        };
        decompressor
            .decompress(jpeg, image)
            .map_err(CodecError::Decode)
    }

    /// Encodes a tightly packed RGBA8 frame (alpha ignored) as a 4:2:0 JPEG into `out`,
    /// replacing its contents and reusing its allocation.
    ///
    /// # Errors
    /// [`CodecError::FrameLength`], [`CodecError::EmptyFrame`] or [`CodecError::Quality`] for
    /// bad arguments, [`CodecError::Encode`] when TurboJPEG fails.
    pub fn encode_rgba(
        &mut self,
        rgba: &[u8],
        width: u32,
        height: u32,
        quality: u8,
        out: &mut Vec<u8>,
    ) -> Result<(), CodecError> {
        if width == 0 || height == 0 {
            return Err(CodecError::EmptyFrame { width, height });
        }
        let expected = width as usize * height as usize * 4;
        if rgba.len() != expected {
            return Err(CodecError::FrameLength {
                width,
                height,
                expected,
                actual: rgba.len(),
            });
        }
        if !(1..=100).contains(&quality) {
            return Err(CodecError::Quality(quality));
        }
        let mut compressor = match self.compressor.take() {
            Some(c) => c,
            None => {
                self.quality = None;
                new_compressor()?
            }
        };
        let result = self.encode_with(
            &mut compressor,
            rgba,
            width as usize,
            height as usize,
            quality,
        );
        if result.is_ok() {
            self.compressor = Some(compressor);
        }
        let len = result?;
        out.clear();
        out.extend_from_slice(&self.scratch[..len]);
        Ok(())
    }

    /// Compresses into `self.scratch`; returns the JPEG's length.
    fn encode_with(
        &mut self,
        compressor: &mut turbojpeg::Compressor,
        rgba: &[u8],
        w: usize,
        h: usize,
        quality: u8,
    ) -> Result<usize, CodecError> {
        if self.quality != Some(quality) {
            compressor
                .set_quality(i32::from(quality))
                .map_err(CodecError::Encode)?;
            self.quality = Some(quality);
        }
        let worst_case = compressor.buf_len(w, h).map_err(CodecError::Encode)?;
        if self.scratch.len() < worst_case {
            self.scratch.resize(worst_case, 0);
        }
        let image = turbojpeg::Image {
            pixels: rgba,
            width: w,
            pitch: w * 4,
            height: h,
            format: turbojpeg::PixelFormat::RGBA,
        };
        compressor
            .compress_to_slice(image, &mut self.scratch)
            .map_err(CodecError::Encode)
    }
}

/// Writes a tightly packed RGBA8 frame as a PNG file.
///
/// # Errors
/// [`CodecError::FrameLength`] for a buffer of the wrong size, [`CodecError::Image`] when the
/// file cannot be written.
pub fn encode_png(path: &Path, rgba: &[u8], width: u32, height: u32) -> Result<(), CodecError> {
    let expected = width as usize * height as usize * 4;
    if rgba.len() != expected {
        return Err(CodecError::FrameLength {
            width,
            height,
            expected,
            actual: rgba.len(),
        });
    }
    image::save_buffer_with_format(
        path,
        rgba,
        width,
        height,
        image::ExtendedColorType::Rgba8,
        image::ImageFormat::Png,
    )
    .map_err(|source| CodecError::Image {
        path: path.display().to_string(),
        source,
    })
}

/// Reads an image file (PNG, or JPEG through TurboJPEG: camera frames are JPEG) as tightly
/// packed RGBA8 within [`ImageLimits::default`]; returns the pixels, width and height.
///
/// # Errors
/// [`CodecError::Image`] when the file cannot be read or decoded, else as
/// [`decode_image_rgba`].
pub fn load_image_rgba(path: &Path) -> Result<(Vec<u8>, u32, u32), CodecError> {
    let with_path = |source| CodecError::Image {
        path: path.display().to_string(),
        source,
    };
    let bytes = std::fs::read(path).map_err(|e| with_path(image::ImageError::IoError(e)))?;
    decode_image_rgba(&bytes, &ImageLimits::default()).map_err(|err| match err {
        CodecError::Image { source, .. } => with_path(source),
        other => other,
    })
}

/// The width and height a JPEG's header declares, read without decoding anything.
///
/// # Errors
/// [`CodecError::Header`] for data that is not a JPEG or whose header is corrupt.
pub fn jpeg_dimensions(jpeg: &[u8]) -> Result<(u32, u32), CodecError> {
    let header = turbojpeg::Decompressor::new()
        .map_err(CodecError::Init)?
        .read_header(jpeg)
        .map_err(CodecError::Header)?;
    let size = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
    Ok((size(header.width), size(header.height)))
}

/// Decodes an image file's bytes (PNG, or JPEG by its magic) as tightly packed RGBA8; returns
/// the pixels, width and height. The size in the image's header is checked against `limits`
/// before anything is decoded.
///
/// # Errors
/// [`CodecError::TooLarge`] for an image over `limits`; [`CodecError::Image`] (with an empty
/// path) for bytes the `image` crate cannot decode; for JPEG data the
/// [`JpegCodec::decode_rgba`] errors.
pub fn decode_image_rgba(
    bytes: &[u8],
    limits: &ImageLimits,
) -> Result<(Vec<u8>, u32, u32), CodecError> {
    let image_error = |source| CodecError::Image {
        path: String::new(),
        source,
    };
    if bytes.starts_with(&[0xff, 0xd8]) {
        let (width, height) = jpeg_dimensions(bytes)?;
        limits.check(width, height)?;
        let mut rgba = Vec::new();
        JpegCodec::new()?.decode_rgba(bytes, width, height, &mut rgba)?;
        return Ok((rgba, width, height));
    }
    let mut reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| image_error(image::ImageError::IoError(e)))?;
    reader.limits(limits.for_image_crate());
    let decoder = reader.into_decoder().map_err(image_error)?;
    let (width, height) = image::ImageDecoder::dimensions(&decoder);
    limits.check(width, height)?;
    let image = image::DynamicImage::from_decoder(decoder)
        .map_err(image_error)?
        .to_rgba8();
    Ok((image.into_raw(), width, height))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::ImageEncoder;

    /// A smooth gradient with some texture, like a camera frame.
    fn frame(width: u32, height: u32) -> Vec<u8> {
        let mut rgba = Vec::with_capacity((width * height * 4) as usize);
        for y in 0..height {
            for x in 0..width {
                // Gradients in absolute pixels, so tiny frames are as smooth as large ones.
                let (fx, fy) = (f64::from(x) / 640.0, f64::from(y) / 360.0);
                let ripple = 20.0 * (f64::from(x) * 0.3).sin() * (f64::from(y) * 0.2).cos();
                rgba.extend_from_slice(&[
                    (40.0 + 180.0 * fx + ripple) as u8,
                    (60.0 + 150.0 * fy) as u8,
                    (200.0 - 120.0 * fx * fy + ripple) as u8,
                    255,
                ]);
            }
        }
        rgba
    }

    fn psnr(a: &[u8], b: &[u8]) -> f64 {
        let (mut sum, mut n) = (0.0, 0.0);
        for (pa, pb) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
            for c in 0..3 {
                sum += (f64::from(pa[c]) - f64::from(pb[c])).powi(2);
                n += 1.0;
            }
        }
        10.0 * (255.0f64.powi(2) / (sum / n).max(1e-12)).log10()
    }

    #[test]
    fn roundtrip_keeps_the_image_at_odd_and_tiny_sizes() {
        let mut codec = JpegCodec::new().expect("codec");
        let (mut jpeg, mut decoded) = (Vec::new(), Vec::new());
        for (w, h, min_psnr) in [
            (640, 360, 35.0),
            (641, 359, 35.0),
            (17, 3, 30.0),
            (1, 1, 30.0),
        ] {
            let rgba = frame(w, h);
            codec
                .encode_rgba(&rgba, w, h, 90, &mut jpeg)
                .expect("encode");
            assert_eq!(&jpeg[..2], &[0xff, 0xd8], "JPEG SOI marker");
            codec
                .decode_rgba(&jpeg, w, h, &mut decoded)
                .expect("decode");
            assert_eq!(decoded.len(), rgba.len());
            assert!(decoded.chunks_exact(4).all(|px| px[3] == 255));
            let p = psnr(&rgba, &decoded);
            assert!(p > min_psnr, "{w}x{h}: PSNR {p:.1} dB");
        }
        // Lower quality: smaller, still recognisable.
        let rgba = frame(640, 360);
        codec
            .encode_rgba(&rgba, 640, 360, 90, &mut jpeg)
            .expect("encode");
        let high = jpeg.len();
        codec
            .encode_rgba(&rgba, 640, 360, 40, &mut jpeg)
            .expect("encode");
        assert!(jpeg.len() < high);
        codec
            .decode_rgba(&jpeg, 640, 360, &mut decoded)
            .expect("decode");
        assert!(psnr(&rgba, &decoded) > 28.0);
    }

    #[test]
    fn garbage_truncated_and_mismatched_input_are_errors() {
        let mut codec = JpegCodec::new().expect("codec");
        let mut out = Vec::new();
        assert!(matches!(
            codec.decode_rgba(b"definitely not a jpeg", 4, 4, &mut out),
            Err(CodecError::Header(_))
        ));
        assert!(matches!(
            codec.decode_rgba(&[], 4, 4, &mut out),
            Err(CodecError::Header(_))
        ));
        let mut jpeg = Vec::new();
        codec
            .encode_rgba(&frame(64, 48), 64, 48, 80, &mut jpeg)
            .expect("encode");
        assert!(matches!(
            codec.decode_rgba(&jpeg, 48, 64, &mut out),
            Err(CodecError::DimensionMismatch { .. })
        ));
        let truncated = &jpeg[..jpeg.len() / 2];
        assert!(codec.decode_rgba(truncated, 64, 48, &mut out).is_err());
        let mut corrupt = jpeg.clone();
        for b in corrupt.iter_mut().skip(jpeg.len() / 3).step_by(7) {
            *b = 0xff;
        }
        // Corrupt tables or entropy data may decode to garbage or fail; never panic.
        if let Err(err) = codec.decode_rgba(&corrupt, 64, 48, &mut out) {
            assert!(!err.to_string().is_empty());
        }
        // A corrupt Huffman table used to leave TurboJPEG's handle failing on good data too.
        let mut bad_table = jpeg.clone();
        let dht = bad_table
            .windows(2)
            .position(|w| w == [0xff, 0xc4])
            .expect("a DHT marker");
        bad_table[dht + 4..dht + 21].fill(0xff);
        assert!(codec.decode_rgba(&bad_table, 64, 48, &mut out).is_err());
        // The codec still works afterwards.
        codec
            .decode_rgba(&jpeg, 64, 48, &mut out)
            .expect("decode after errors");

        assert!(matches!(
            codec.encode_rgba(&[0; 12], 2, 2, 80, &mut jpeg),
            Err(CodecError::FrameLength { .. })
        ));
        assert!(matches!(
            codec.encode_rgba(&[], 0, 2, 80, &mut jpeg),
            Err(CodecError::EmptyFrame { .. })
        ));
        assert!(matches!(
            codec.encode_rgba(&[0; 16], 2, 2, 0, &mut jpeg),
            Err(CodecError::Quality(0))
        ));
        assert!(matches!(
            codec.encode_rgba(&[0; 16], 2, 2, 101, &mut jpeg),
            Err(CodecError::Quality(101))
        ));
    }

    /// The segments of a JPEG between SOI and EOI: (marker, whole segment), entropy-coded data
    /// kept with the SOS before it.
    fn segments(jpeg: &[u8]) -> Vec<(u8, Vec<u8>)> {
        let (mut at, mut out) = (2, Vec::new());
        while at + 4 <= jpeg.len() && jpeg[at + 1] != 0xd9 {
            let marker = jpeg[at + 1];
            let len = usize::from(u16::from_be_bytes([jpeg[at + 2], jpeg[at + 3]]));
            let mut end = at + 2 + len;
            if marker == 0xda {
                // The scan runs to the next marker that is neither a stuffed zero nor a restart.
                while !(jpeg[end] == 0xff
                    && jpeg[end + 1] != 0
                    && !(0xd0..=0xd7).contains(&jpeg[end + 1]))
                {
                    end += 1;
                }
            }
            out.push((marker, jpeg[at..end].to_vec()));
            at = end;
        }
        out
    }

    #[test]
    fn each_frame_decodes_as_if_it_came_alone() {
        // Huffman tables a JPEG defines after its scan are read at its end. A handle that kept
        // them would decode the next frame, which leaves table 0 to the standard one (as Motion
        // JPEG does), with the previous frame's table instead.
        let mut codec = JpegCodec::new().expect("codec");
        let mut jpeg = Vec::new();
        codec
            .encode_rgba(&frame(64, 48), 64, 48, 85, &mut jpeg)
            .expect("encode");
        let mut doctored = vec![0xff, 0xd8];
        for (marker, bytes) in segments(&jpeg) {
            if marker != 0xc4 {
                doctored.extend_from_slice(&bytes);
            }
        }
        // The standard chrominance DC code lengths, given as luminance DC table 0.
        let mut dht = vec![0xff, 0xc4, 0, 0, 0x00];
        dht.extend_from_slice(&[0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0]);
        dht.extend(0..12u8);
        let len = u16::try_from(dht.len() - 2).expect("short");
        dht[2..4].copy_from_slice(&len.to_be_bytes());
        doctored.extend_from_slice(&dht);
        doctored.extend_from_slice(&[0xff, 0xd9]);

        let mut alone = Vec::new();
        JpegCodec::new()
            .expect("codec")
            .decode_rgba(&doctored, 64, 48, &mut alone)
            .expect("the standard tables decode it");
        let mut out = Vec::new();
        for round in 0..3 {
            codec
                .decode_rgba(&doctored, 64, 48, &mut out)
                .unwrap_or_else(|err| panic!("decode {round}: {err}"));
            assert!(
                out == alone,
                "decode {round} differs from the frame decoded alone"
            );
        }
        // A frame with its own tables after it is unaffected, too.
        codec.decode_rgba(&jpeg, 64, 48, &mut out).expect("decode");
        let mut fresh = Vec::new();
        JpegCodec::new()
            .expect("codec")
            .decode_rgba(&jpeg, 64, 48, &mut fresh)
            .expect("decode");
        assert!(out == fresh);
    }

    #[test]
    fn png_roundtrip_is_lossless() {
        let dir = std::env::temp_dir().join(format!("mrdome-codec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("frame.png");
        let rgba = frame(33, 7);
        encode_png(&path, &rgba, 33, 7).expect("write png");
        let (back, w, h) = load_image_rgba(&path).expect("read png");
        assert_eq!((w, h), (33, 7));
        assert!(back == rgba);
        assert!(matches!(
            encode_png(&path, &rgba, 32, 7),
            Err(CodecError::FrameLength { .. })
        ));
        assert!(matches!(
            load_image_rgba(&dir.join("missing.png")),
            Err(CodecError::Image { .. })
        ));
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn images_over_the_limits_are_refused_by_their_header() {
        let rgba = frame(40, 30);
        let mut jpeg = Vec::new();
        JpegCodec::new()
            .expect("codec")
            .encode_rgba(&rgba, 40, 30, 90, &mut jpeg)
            .expect("encode");
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&rgba, 40, 30, image::ExtendedColorType::Rgba8)
            .expect("png");
        let roomy = ImageLimits::default();
        let tight = ImageLimits {
            max_width: 39,
            ..roomy
        };
        let few = ImageLimits {
            max_pixels: 40 * 30 - 1,
            ..roomy
        };
        for bytes in [&jpeg, &png] {
            let (back, w, h) = decode_image_rgba(bytes, &roomy).expect("within the limits");
            assert_eq!((w, h, back.len()), (40, 30, 40 * 30 * 4));
            for limits in [tight, few] {
                let err = decode_image_rgba(bytes, &limits).expect_err("over");
                assert!(
                    matches!(
                        err,
                        CodecError::TooLarge {
                            width: 40,
                            height: 30,
                            ..
                        }
                    ),
                    "{err}"
                );
            }
        }
        assert!(matches!(
            decode_image_rgba(b"neither png nor jpeg", &roomy),
            Err(CodecError::Image { .. })
        ));
        assert!(roomy.check(16384, 4096).is_ok());
        assert!(roomy.check(16385, 1).is_err() && roomy.check(8193, 8193).is_err());
    }

    #[test]
    fn jpeg_files_load_by_their_magic() {
        let dir = std::env::temp_dir().join(format!("mrdome-codec-jpeg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let rgba = frame(48, 20);
        let mut jpeg = Vec::new();
        JpegCodec::new()
            .expect("codec")
            .encode_rgba(&rgba, 48, 20, 95, &mut jpeg)
            .expect("encode");
        let path = dir.join("frame.png.jpg");
        std::fs::write(&path, &jpeg).expect("write jpeg");
        let (back, w, h) = load_image_rgba(&path).expect("read jpeg");
        assert_eq!((w, h, back.len()), (48, 20, 48 * 20 * 4));
        std::fs::write(&path, &jpeg[..40]).expect("write truncated jpeg");
        assert!(load_image_rgba(&path).is_err());
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
