//! Environment captures, client to server: a 32-byte header (capture time, image size and
//! format) and an equirectangular HDR image of the room's light, as a capture client (a camera
//! that sees the whole sphere) sends it a few times a second. [`EnvironmentFrame::parse`]
//! checks the header against the [`Limits`] and [`MAX_ENVIRONMENT_TEXELS`]; decoding the image
//! and checking its texels is the server's.

use super::{FrameError, Reader, read_prefix};
use crate::limits::Limits;

pub const ENVIRONMENT_MAGIC: [u8; 4] = *b"MREN";
pub const ENVIRONMENT_HEADER_VERSION: u16 = 1;
/// Length of a version-1 environment header; longer headers are accepted, their extra bytes
/// skipped.
pub const ENVIRONMENT_HEADER_LEN: usize = 32;
/// Most texels (`width * height`) an environment capture may have: 1024x1024, or 1448x724
/// at 2:1. Spherical harmonics up to order 4 need far fewer; 256x128 loses nothing.
pub const MAX_ENVIRONMENT_TEXELS: u64 = 1 << 20;

/// Offset of the three reserved bytes after the format.
const RESERVED_OFFSET: usize = 17;

/// How an environment capture encodes its image. The discriminants are the wire values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum EnvironmentFormat {
    /// A complete Radiance `.hdr` (RGBE) file, whose size must be the header's.
    Radiance = 1,
    /// Linear RGB as three little-endian f32 per texel, row-major, top row (+y) first.
    Rgb32f = 2,
}

impl EnvironmentFormat {
    pub fn from_wire(value: u8) -> Option<Self> {
        match value {
            1 => Some(Self::Radiance),
            2 => Some(Self::Rgb32f),
            _ => None,
        }
    }

    pub fn to_wire(self) -> u8 {
        self as u8
    }

    /// Payload length of an `Rgb32f` image of this size.
    pub fn rgb32f_len(width: u32, height: u32) -> u64 {
        u64::from(width) * u64::from(height) * 12
    }
}

/// Everything in an environment header except the constant fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvironmentFrameHeader {
    /// Microseconds on the client's clock; echoed in the server's `environment` answer.
    pub capture_time_us: u64,
    pub format: EnvironmentFormat,
    pub width: u32,
    pub height: u32,
    /// Must equal the payload's length.
    pub payload_len: u32,
}

/// A parsed environment capture borrowing its payload from the message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvironmentFrame<'a> {
    pub header: EnvironmentFrameHeader,
    pub payload: &'a [u8],
}

impl EnvironmentFrameHeader {
    /// Appends the 32-byte header, unchecked (tests build headers the server must refuse).
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.reserve(ENVIRONMENT_HEADER_LEN);
        out.extend_from_slice(&ENVIRONMENT_MAGIC);
        out.extend_from_slice(&ENVIRONMENT_HEADER_VERSION.to_le_bytes());
        out.extend_from_slice(&(ENVIRONMENT_HEADER_LEN as u16).to_le_bytes());
        out.extend_from_slice(&self.capture_time_us.to_le_bytes());
        out.extend_from_slice(&[self.format.to_wire(), 0, 0, 0]);
        out.extend_from_slice(&self.width.to_le_bytes());
        out.extend_from_slice(&self.height.to_le_bytes());
        out.extend_from_slice(&self.payload_len.to_le_bytes());
    }

    /// The whole WebSocket message: header, then `payload`.
    pub fn encode_message(&self, payload: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(ENVIRONMENT_HEADER_LEN + payload.len());
        self.encode(&mut out);
        out.extend_from_slice(payload);
        out
    }

    /// The header and message of linear RGB `texels` (row-major, `width * height` of them).
    pub fn rgb32f_message(
        capture_time_us: u64,
        width: u32,
        height: u32,
        texels: &[[f32; 3]],
    ) -> Vec<u8> {
        let payload: Vec<u8> = texels
            .iter()
            .flat_map(|t| t.iter().flat_map(|v| v.to_le_bytes()))
            .collect();
        Self {
            capture_time_us,
            format: EnvironmentFormat::Rgb32f,
            width,
            height,
            payload_len: payload.len() as u32,
        }
        .encode_message(&payload)
    }
}

impl<'a> EnvironmentFrame<'a> {
    /// Parses and validates the header of one binary message that starts with `MREN`.
    ///
    /// # Errors
    /// In order: prefix (`bad_header`, `unsupported_version`), header length and fixed fields
    /// (`bad_header`), size (`bad_dimensions`, `frame_too_large` past
    /// [`MAX_ENVIRONMENT_TEXELS`] or the payload limit), payload length (`payload_mismatch`).
    pub fn parse(msg: &'a [u8], limits: &Limits) -> Result<Self, FrameError> {
        let header_len = read_prefix(
            msg,
            ENVIRONMENT_MAGIC,
            "MREN",
            ENVIRONMENT_HEADER_VERSION,
            ENVIRONMENT_HEADER_LEN,
        )?;
        let truncated = FrameError::Truncated {
            len: msg.len(),
            header_len,
        };
        if msg.len() < usize::from(header_len) {
            return Err(truncated);
        }
        let mut r = Reader::new(msg.get(8..).ok_or(truncated.clone())?);
        let fields = (|| {
            let capture_time_us = r.u64()?;
            let format = r.u8()?;
            let reserved = r.bytes::<3>()?;
            Some((
                capture_time_us,
                format,
                reserved,
                r.u32()?,
                r.u32()?,
                r.u32()?,
            ))
        })();
        let (capture_time_us, format, reserved, width, height, payload_len) =
            fields.ok_or(truncated)?;
        let format = EnvironmentFormat::from_wire(format)
            .ok_or(FrameError::EnvironmentFormat { value: format })?;
        if let Some((i, &value)) = reserved.iter().enumerate().find(|(_, b)| **b != 0) {
            return Err(FrameError::Reserved {
                offset: RESERVED_OFFSET + i,
                value,
            });
        }
        if width == 0 || height == 0 {
            return Err(FrameError::Empty { width, height });
        }
        if u64::from(width) * u64::from(height) > MAX_ENVIRONMENT_TEXELS {
            return Err(FrameError::TooManyTexels {
                width,
                height,
                max_texels: MAX_ENVIRONMENT_TEXELS,
            });
        }
        if payload_len > limits.max_frame_bytes {
            return Err(FrameError::PayloadTooLarge {
                payload_len,
                max_bytes: limits.max_frame_bytes,
            });
        }
        if msg.len() as u64 != u64::from(header_len) + u64::from(payload_len) {
            return Err(FrameError::LengthMismatch {
                len: msg.len(),
                header_len,
                payload_len,
            });
        }
        if format == EnvironmentFormat::Rgb32f
            && u64::from(payload_len) != EnvironmentFormat::rgb32f_len(width, height)
        {
            return Err(FrameError::Rgb32fSize {
                width,
                height,
                payload_len,
            });
        }
        let header = EnvironmentFrameHeader {
            capture_time_us,
            format,
            width,
            height,
            payload_len,
        };
        let payload = msg.get(usize::from(header_len)..).unwrap_or_default();
        Ok(Self { header, payload })
    }

    /// The payload's texels for [`EnvironmentFormat::Rgb32f`] (`None` for other formats).
    pub fn rgb32f_texels(&self) -> Option<Vec<[f32; 3]>> {
        (self.header.format == EnvironmentFormat::Rgb32f).then(|| {
            self.payload
                .chunks_exact(12)
                .map(|t| {
                    std::array::from_fn(|c| {
                        f32::from_le_bytes([t[4 * c], t[4 * c + 1], t[4 * c + 2], t[4 * c + 3]])
                    })
                })
                .collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorCode;

    fn header(width: u32, height: u32) -> EnvironmentFrameHeader {
        EnvironmentFrameHeader {
            capture_time_us: 77,
            format: EnvironmentFormat::Rgb32f,
            width,
            height,
            payload_len: (width * height * 12),
        }
    }

    #[test]
    fn an_rgb32f_capture_round_trips() {
        let texels: Vec<[f32; 3]> = (0..8).map(|i| [i as f32, 0.5, 1e-3]).collect();
        let msg = EnvironmentFrameHeader::rgb32f_message(77, 4, 2, &texels);
        assert_eq!(msg.len(), ENVIRONMENT_HEADER_LEN + 96);
        let frame = EnvironmentFrame::parse(&msg, &Limits::default()).expect("valid");
        assert_eq!(frame.header, header(4, 2));
        assert_eq!(frame.rgb32f_texels(), Some(texels));
    }

    #[test]
    fn refusals_carry_the_documented_codes() {
        let limits = Limits::default();
        let good = header(4, 2).encode_message(&[0; 96]);
        let code = |msg: &[u8]| {
            EnvironmentFrame::parse(msg, &limits)
                .map(|_| ())
                .map_err(|e| e.code())
        };
        assert_eq!(code(&good), Ok(()));
        assert_eq!(code(&good[..20]), Err(ErrorCode::BadHeader));
        let mut bad = good.clone();
        bad[4] = 9;
        assert_eq!(code(&bad), Err(ErrorCode::UnsupportedVersion));
        let mut bad = good.clone();
        bad[16] = 3;
        assert_eq!(code(&bad), Err(ErrorCode::BadHeader));
        let mut bad = good.clone();
        bad[18] = 1;
        assert_eq!(code(&bad), Err(ErrorCode::BadHeader));
        assert_eq!(
            code(&header(0, 2).encode_message(&[])),
            Err(ErrorCode::BadDimensions)
        );
        let huge = EnvironmentFrameHeader {
            payload_len: 0,
            ..header(2048, 1024)
        };
        assert_eq!(
            code(&huge.encode_message(&[])),
            Err(ErrorCode::FrameTooLarge)
        );
        assert_eq!(
            code(&good[..good.len() - 1]),
            Err(ErrorCode::PayloadMismatch)
        );
        let short = EnvironmentFrameHeader {
            payload_len: 95,
            ..header(4, 2)
        };
        assert_eq!(
            code(&short.encode_message(&[0; 95])),
            Err(ErrorCode::PayloadMismatch)
        );
        // A Radiance file's size is the server's to check against the header.
        let radiance = EnvironmentFrameHeader {
            format: EnvironmentFormat::Radiance,
            payload_len: 5,
            ..header(4, 2)
        };
        assert_eq!(code(&radiance.encode_message(&[1; 5])), Ok(()));
    }
}
