//! The binary WebSocket messages: camera frames (client to server, magic `MRDF`) and rendered
//! frames (server to client, magic `MRDR`). Each is a little-endian header followed by an image
//! payload in the same message. This module owns what the two share: the pixel formats, the
//! error type whose variants map onto the wire [`ErrorCode`]s, and the bounds-checked reader
//! that lets the parsers take arbitrary bytes without ever slicing past the end.

mod camera;
mod environment;
mod rendered;

pub use camera::{
    CAMERA_HEADER_LEN, CAMERA_HEADER_VERSION, CAMERA_LENS_HEADER_LEN, CAMERA_MAGIC, CameraFrame,
    CameraFrameHeader, LENS_EQUIDISTANT, LENS_KANNALA_BRANDT, LENS_PINHOLE,
};
pub use environment::{
    ENVIRONMENT_HEADER_LEN, ENVIRONMENT_HEADER_VERSION, ENVIRONMENT_MAGIC, EnvironmentFormat,
    EnvironmentFrame, EnvironmentFrameHeader, MAX_ENVIRONMENT_TEXELS,
};
pub use rendered::{
    AMBIGUITY_NOT_MEASURED, RENDERED_HEADER_BASE_LEN, RENDERED_HEADER_VERSION, RENDERED_MAGIC,
    RenderedFrame, RenderedFrameHeader, STAGES, Stage,
};

use crate::error::ErrorCode;
use crate::pose::PoseError;

/// Smallest JPEG payload accepted: SOI plus EOI markers. Anything shorter cannot be an image,
/// and refusing it here saves a decoder call.
pub const MIN_JPEG_BYTES: u32 = 4;

/// How a payload encodes its image. The discriminants are the wire values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PixelFormat {
    /// A complete JPEG file (baseline or progressive, any chroma subsampling).
    Jpeg = 1,
    /// sRGB RGBA8, row-major, top row first, tightly packed (4 bytes per pixel).
    Rgba8 = 2,
}

impl PixelFormat {
    pub fn from_wire(value: u8) -> Option<Self> {
        match value {
            1 => Some(Self::Jpeg),
            2 => Some(Self::Rgba8),
            _ => None,
        }
    }

    pub fn to_wire(self) -> u8 {
        self as u8
    }

    /// Payload length of an RGBA8 image of this size. Saturates rather than overflowing, which
    /// only happens far beyond any payload a u32 length can describe.
    pub fn rgba8_len(width: u32, height: u32) -> u64 {
        (u64::from(width) * u64::from(height)).saturating_mul(4)
    }
}

/// Why a binary message was refused. Messages name the offending values and are safe to send
/// to the client; [`FrameError::code`] gives the wire code.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("binary message of {len} bytes is too short for a frame header ({min} bytes at least)")]
    TooShort { len: usize, min: usize },
    #[error("frame must start with the magic \"{expected}\", found \"{}\"", .found.escape_ascii())]
    BadMagic {
        found: [u8; 4],
        expected: &'static str,
    },
    #[error("frame header version {version} is not supported (expected {supported})")]
    UnsupportedVersion { version: u16, supported: u16 },
    #[error("header length {header_len} is less than the {min} bytes this header needs")]
    HeaderLength { header_len: u16, min: usize },
    #[error("message of {len} bytes is shorter than its header length {header_len}")]
    Truncated { len: usize, header_len: u16 },
    #[error("unknown pixel format {value} (1 = JPEG, 2 = RGBA8)")]
    PixelFormat { value: u8 },
    #[error("reserved header byte at offset {offset} is {value}, must be 0")]
    Reserved { offset: usize, value: u8 },
    #[error("unknown lens model {value} (0 = pinhole, 1 = equidistant, 2 = Kannala-Brandt)")]
    LensModel { value: u8 },
    #[error("lens model {model} has no field {field}; it must be 0, it is {value}")]
    UnusedLensField {
        model: u8,
        field: &'static str,
        value: f32,
    },
    #[error("frame size {width}x{height} has no pixels")]
    Empty { width: u32, height: u32 },
    #[error("frame size {width}x{height} is over the limit of {max_width}x{max_height}")]
    Dimensions {
        width: u32,
        height: u32,
        max_width: u32,
        max_height: u32,
    },
    #[error("frame of {width}x{height} = {} pixels is over the limit of {max_pixels}", u64::from(*.width) * u64::from(*.height))]
    TooManyPixels {
        width: u32,
        height: u32,
        max_pixels: u32,
    },
    #[error("payload of {payload_len} bytes is over the limit of {max_bytes}")]
    PayloadTooLarge { payload_len: u32, max_bytes: u32 },
    #[error(
        "message is {len} bytes but header length {header_len} + payload length {payload_len} = {}",
        u64::from(*.header_len) + u64::from(*.payload_len)
    )]
    LengthMismatch {
        len: usize,
        header_len: u16,
        payload_len: u32,
    },
    #[error("RGBA8 frame of {width}x{height} needs {} payload bytes, header says {payload_len}", PixelFormat::rgba8_len(*.width, *.height))]
    Rgba8Size {
        width: u32,
        height: u32,
        payload_len: u32,
    },
    #[error(
        "JPEG payload of {payload_len} bytes is too short to be an image ({MIN_JPEG_BYTES} at least)"
    )]
    JpegTooShort { payload_len: u32 },
    #[error("bad pose: {0}")]
    Pose(#[from] PoseError),
    #[error("unknown environment format {value} (1 = Radiance .hdr, 2 = RGB32F)")]
    EnvironmentFormat { value: u8 },
    #[error("environment capture of {width}x{height} texels is over the limit of {max_texels}")]
    TooManyTexels {
        width: u32,
        height: u32,
        max_texels: u64,
    },
    #[error("RGB32F capture of {width}x{height} needs {} payload bytes, header says {payload_len}", EnvironmentFormat::rgb32f_len(*.width, *.height))]
    Rgb32fSize {
        width: u32,
        height: u32,
        payload_len: u32,
    },
}

impl FrameError {
    pub fn code(&self) -> ErrorCode {
        match self {
            Self::TooShort { .. }
            | Self::BadMagic { .. }
            | Self::HeaderLength { .. }
            | Self::Truncated { .. }
            | Self::PixelFormat { .. }
            | Self::EnvironmentFormat { .. }
            | Self::LensModel { .. }
            | Self::UnusedLensField { .. }
            | Self::Reserved { .. } => ErrorCode::BadHeader,
            Self::UnsupportedVersion { .. } => ErrorCode::UnsupportedVersion,
            Self::Empty { .. } | Self::Dimensions { .. } => ErrorCode::BadDimensions,
            Self::TooManyPixels { .. }
            | Self::TooManyTexels { .. }
            | Self::PayloadTooLarge { .. } => ErrorCode::FrameTooLarge,
            Self::LengthMismatch { .. }
            | Self::Rgba8Size { .. }
            | Self::Rgb32fSize { .. }
            | Self::JpegTooShort { .. } => ErrorCode::PayloadMismatch,
            Self::Pose(_) => ErrorCode::BadPose,
        }
    }
}

/// Whether a binary message starts as an environment capture (`MREN`) rather than a camera
/// frame.
pub fn is_environment(msg: &[u8]) -> bool {
    msg.starts_with(&ENVIRONMENT_MAGIC)
}

/// Checks shared by both headers once the fixed part has been read: the size and payload
/// length must describe exactly the bytes that follow the header.
fn check_payload(
    msg_len: usize,
    header_len: u16,
    format: PixelFormat,
    width: u32,
    height: u32,
    payload_len: u32,
) -> Result<(), FrameError> {
    if msg_len as u64 != u64::from(header_len) + u64::from(payload_len) {
        return Err(FrameError::LengthMismatch {
            len: msg_len,
            header_len,
            payload_len,
        });
    }
    match format {
        PixelFormat::Rgba8 if u64::from(payload_len) != PixelFormat::rgba8_len(width, height) => {
            Err(FrameError::Rgba8Size {
                width,
                height,
                payload_len,
            })
        }
        PixelFormat::Jpeg if payload_len < MIN_JPEG_BYTES => {
            Err(FrameError::JpegTooShort { payload_len })
        }
        PixelFormat::Rgba8 | PixelFormat::Jpeg => Ok(()),
    }
}

/// The first 8 bytes every header shares: magic, header version, and a header length of at
/// least `min_len`.
fn read_prefix(
    msg: &[u8],
    magic: [u8; 4],
    expected: &'static str,
    version: u16,
    min_len: usize,
) -> Result<u16, FrameError> {
    let mut r = Reader::new(msg);
    let (Some(found), Some(found_version), Some(header_len)) = (r.bytes::<4>(), r.u16(), r.u16())
    else {
        return Err(FrameError::TooShort {
            len: msg.len(),
            min: 8,
        });
    };
    if found != magic {
        return Err(FrameError::BadMagic { found, expected });
    }
    if found_version != version {
        return Err(FrameError::UnsupportedVersion {
            version: found_version,
            supported: version,
        });
    }
    if usize::from(header_len) < min_len {
        return Err(FrameError::HeaderLength {
            header_len,
            min: min_len,
        });
    }
    Ok(header_len)
}

/// Little-endian reads that return `None` instead of panicking at the end of the input.
struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { rest: bytes }
    }

    fn bytes<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.rest.split_first_chunk::<N>()?;
        self.rest = rest;
        Some(*head)
    }

    fn u8(&mut self) -> Option<u8> {
        self.bytes::<1>().map(|[b]| b)
    }

    fn u16(&mut self) -> Option<u16> {
        self.bytes().map(u16::from_le_bytes)
    }

    fn u32(&mut self) -> Option<u32> {
        self.bytes().map(u32::from_le_bytes)
    }

    fn u64(&mut self) -> Option<u64> {
        self.bytes().map(u64::from_le_bytes)
    }

    fn f32s<const N: usize>(&mut self) -> Option<[f32; N]> {
        let mut out = [0.0; N];
        for value in &mut out {
            *value = f32::from_le_bytes(self.bytes()?);
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_format_wire_values() {
        assert_eq!(PixelFormat::from_wire(1), Some(PixelFormat::Jpeg));
        assert_eq!(PixelFormat::from_wire(2), Some(PixelFormat::Rgba8));
        assert_eq!(PixelFormat::from_wire(0), None);
        assert_eq!(PixelFormat::Rgba8.to_wire(), 2);
        assert_eq!(PixelFormat::rgba8_len(3, 5), 60);
        assert_eq!(PixelFormat::rgba8_len(u32::MAX, u32::MAX), u64::MAX);
    }

    #[test]
    fn reader_stops_at_the_end() {
        let mut r = Reader::new(&[1, 0, 0]);
        assert_eq!(r.u16(), Some(1));
        assert_eq!(r.u16(), None);
        assert_eq!(r.u8(), Some(0));
        assert_eq!(r.u8(), None);
    }

    #[test]
    fn messages_name_the_values() {
        let e = FrameError::BadMagic {
            found: *b"GIF8",
            expected: "MRDF",
        };
        assert_eq!(
            e.to_string(),
            "frame must start with the magic \"MRDF\", found \"GIF8\""
        );
        let e = FrameError::Rgba8Size {
            width: 2,
            height: 3,
            payload_len: 5,
        };
        assert_eq!(
            e.to_string(),
            "RGBA8 frame of 2x3 needs 24 payload bytes, header says 5"
        );
    }
}
