//! Camera frames, client to server: an 84-byte header (sequence, capture time, pose, image
//! size and format), 24 more bytes with the lens of a fisheye pose, and the captured image.
//! [`CameraFrame::parse`] is the server's only way in, so it checks every field against the
//! announced [`Limits`] in the documented order and returns a frame whose pose has already been
//! validated and renormalised.

use super::{FrameError, PixelFormat, Reader, check_payload, read_prefix};
use crate::limits::Limits;
use crate::pose::{Intrinsics, Lens, Pose};

pub const CAMERA_MAGIC: [u8; 4] = *b"MRDF";
pub const CAMERA_HEADER_VERSION: u16 = 1;
/// Length of a version-1 camera header. Longer headers are accepted and their extra bytes
/// skipped, so a client may append fields that only newer servers read.
pub const CAMERA_HEADER_LEN: usize = 84;

/// Length of a camera header with a lens block (model, reserved, field of view, k1..k4) after
/// the 84 bytes. A header shorter than this is a pinhole whatever its bytes past 84.
pub const CAMERA_LENS_HEADER_LEN: usize = 108;

/// Wire values of the lens model byte at offset 84.
pub const LENS_PINHOLE: u8 = 0;
pub const LENS_EQUIDISTANT: u8 = 1;
pub const LENS_KANNALA_BRANDT: u8 = 2;

/// Offset of the three reserved bytes after the pixel format.
const RESERVED_OFFSET: usize = 69;

/// Offset of the three reserved bytes after the lens model.
const LENS_RESERVED_OFFSET: usize = 85;

/// Everything in a camera-frame header except the constant and derived fields (magic,
/// version, header length).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrameHeader {
    /// Chosen by the client, normally increasing; echoed in the rendered frame and in errors.
    pub sequence: u64,
    /// Microseconds on the client's clock; echoed, never interpreted.
    pub capture_time_us: u64,
    pub pose: Pose,
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    /// Must equal the payload's length.
    pub payload_len: u32,
}

/// A parsed camera frame borrowing its payload from the message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrame<'a> {
    pub header: CameraFrameHeader,
    pub payload: &'a [u8],
}

impl CameraFrameHeader {
    /// The header's length: 84 for a pinhole pose, 108 with a fisheye lens.
    pub fn header_len(&self) -> usize {
        if self.pose.lens.is_pinhole() {
            CAMERA_HEADER_LEN
        } else {
            CAMERA_LENS_HEADER_LEN
        }
    }

    /// Appends the header: 84 bytes for a pinhole pose, exactly as before lenses existed, and
    /// 108 with the lens block for a fisheye. Fields are written as they are, unchecked, so
    /// that tests can build frames the server must refuse.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let header_len = self.header_len();
        out.reserve(header_len);
        out.extend_from_slice(&CAMERA_MAGIC);
        out.extend_from_slice(&CAMERA_HEADER_VERSION.to_le_bytes());
        out.extend_from_slice(&(header_len as u16).to_le_bytes());
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.capture_time_us.to_le_bytes());
        let Intrinsics { fx, fy, cx, cy } = self.pose.intrinsics;
        let intrinsics = [fx, fy, cx, cy];
        for value in self
            .pose
            .position
            .iter()
            .chain(&self.pose.orientation)
            .chain(&intrinsics)
        {
            out.extend_from_slice(&value.to_le_bytes());
        }
        out.extend_from_slice(&[self.format.to_wire(), 0, 0, 0]);
        out.extend_from_slice(&self.width.to_le_bytes());
        out.extend_from_slice(&self.height.to_le_bytes());
        out.extend_from_slice(&self.payload_len.to_le_bytes());
        let (model, fov, k) = match self.pose.lens {
            Lens::Pinhole => return,
            Lens::Equidistant { fov_degrees } => (LENS_EQUIDISTANT, fov_degrees, [0.0; 4]),
            Lens::KannalaBrandt { fov_degrees, k } => (LENS_KANNALA_BRANDT, fov_degrees, k),
        };
        out.extend_from_slice(&[model, 0, 0, 0]);
        for value in std::iter::once(&fov).chain(&k) {
            out.extend_from_slice(&value.to_le_bytes());
        }
    }

    /// The whole WebSocket message: header, then `payload` (which should be `payload_len`
    /// bytes long; it is not checked, as with [`Self::encode`]).
    pub fn encode_message(&self, payload: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.header_len() + payload.len());
        self.encode(&mut out);
        out.extend_from_slice(payload);
        out
    }
}

impl<'a> CameraFrame<'a> {
    /// Parses and validates one binary message from a client.
    ///
    /// # Errors
    /// The first failing check, in the order `PROTOCOL.md` documents: prefix (`bad_header`,
    /// `unsupported_version`), header length and fixed fields (`bad_header`), size
    /// (`bad_dimensions`, `frame_too_large`), payload length (`payload_mismatch`), pose and
    /// lens (`bad_pose`).
    pub fn parse(msg: &'a [u8], limits: &Limits) -> Result<Self, FrameError> {
        let header_len = read_prefix(
            msg,
            CAMERA_MAGIC,
            "MRDF",
            CAMERA_HEADER_VERSION,
            CAMERA_HEADER_LEN,
        )?;
        let truncated = FrameError::Truncated {
            len: msg.len(),
            header_len,
        };
        if msg.len() < usize::from(header_len) {
            return Err(truncated);
        }
        let mut raw = read_fixed(msg).ok_or(truncated)?;
        let format = PixelFormat::from_wire(raw.format)
            .ok_or(FrameError::PixelFormat { value: raw.format })?;
        if let Some((i, &value)) = raw.reserved.iter().enumerate().find(|(_, b)| **b != 0) {
            return Err(FrameError::Reserved {
                offset: RESERVED_OFFSET + i,
                value,
            });
        }
        if usize::from(header_len) >= CAMERA_LENS_HEADER_LEN {
            raw.pose.lens = read_lens(msg)?;
        }
        let (width, height) = (raw.width, raw.height);
        if width == 0 || height == 0 {
            return Err(FrameError::Empty { width, height });
        }
        if width > limits.max_width || height > limits.max_height {
            let (max_width, max_height) = (limits.max_width, limits.max_height);
            return Err(FrameError::Dimensions {
                width,
                height,
                max_width,
                max_height,
            });
        }
        if u64::from(width) * u64::from(height) > u64::from(limits.max_frame_pixels) {
            return Err(FrameError::TooManyPixels {
                width,
                height,
                max_pixels: limits.max_frame_pixels,
            });
        }
        if raw.payload_len > limits.max_frame_bytes {
            let max_bytes = limits.max_frame_bytes;
            return Err(FrameError::PayloadTooLarge {
                payload_len: raw.payload_len,
                max_bytes,
            });
        }
        check_payload(
            msg.len(),
            header_len,
            format,
            width,
            height,
            raw.payload_len,
        )?;
        let pose = raw.pose.validated()?;
        let header = CameraFrameHeader {
            sequence: raw.sequence,
            capture_time_us: raw.capture_time_us,
            pose,
            format,
            width,
            height,
            payload_len: raw.payload_len,
        };
        let payload = msg.get(usize::from(header_len)..).unwrap_or_default();
        Ok(Self { header, payload })
    }

    /// The sequence number of a message that starts like a camera frame, for the `sequence`
    /// of an error reply to a frame that [`Self::parse`] refused.
    pub fn peek_sequence(msg: &[u8]) -> Option<u64> {
        let mut r = Reader::new(msg);
        if r.bytes::<4>()? != CAMERA_MAGIC {
            return None;
        }
        r.bytes::<4>()?; // header version and length: the sequence is readable whatever they say
        r.u64()
    }
}

/// The lens block at offset 84 of a header at least 108 bytes long: the model byte, its reserved
/// bytes, and the fields the model has; a field the model does not have must be 0.
fn read_lens(msg: &[u8]) -> Result<Lens, FrameError> {
    let block =
        msg.get(CAMERA_HEADER_LEN..CAMERA_LENS_HEADER_LEN)
            .ok_or(FrameError::Truncated {
                len: msg.len(),
                header_len: CAMERA_LENS_HEADER_LEN as u16,
            })?;
    let mut r = Reader::new(block);
    let (Some(model), Some(reserved), Some([fov_degrees]), Some(k)) =
        (r.u8(), r.bytes::<3>(), r.f32s::<1>(), r.f32s::<4>())
    else {
        return Err(FrameError::Truncated {
            len: msg.len(),
            header_len: CAMERA_LENS_HEADER_LEN as u16,
        });
    };
    if let Some((i, &value)) = reserved.iter().enumerate().find(|(_, b)| **b != 0) {
        return Err(FrameError::Reserved {
            offset: LENS_RESERVED_OFFSET + i,
            value,
        });
    }
    let (lens, unused): (Lens, &[(&'static str, f32)]) = match model {
        LENS_PINHOLE => (
            Lens::Pinhole,
            &[
                ("fov", fov_degrees),
                ("k1", k[0]),
                ("k2", k[1]),
                ("k3", k[2]),
                ("k4", k[3]),
            ],
        ),
        LENS_EQUIDISTANT => (
            Lens::Equidistant { fov_degrees },
            &[("k1", k[0]), ("k2", k[1]), ("k3", k[2]), ("k4", k[3])],
        ),
        LENS_KANNALA_BRANDT => (Lens::KannalaBrandt { fov_degrees, k }, &[]),
        value => return Err(FrameError::LensModel { value }),
    };
    if let Some(&(field, value)) = unused.iter().find(|(_, v)| *v != 0.0) {
        return Err(FrameError::UnusedLensField {
            model,
            field,
            value,
        });
    }
    Ok(lens)
}

/// The fields of the fixed 84 bytes, before any checks.
struct RawHeader {
    sequence: u64,
    capture_time_us: u64,
    pose: Pose,
    format: u8,
    reserved: [u8; 3],
    width: u32,
    height: u32,
    payload_len: u32,
}

fn read_fixed(msg: &[u8]) -> Option<RawHeader> {
    let mut r = Reader::new(msg.get(8..)?);
    let sequence = r.u64()?;
    let capture_time_us = r.u64()?;
    let position = r.f32s::<3>()?;
    let orientation = r.f32s::<4>()?;
    let [fx, fy, cx, cy] = r.f32s::<4>()?;
    let pose = Pose {
        position,
        orientation,
        intrinsics: Intrinsics { fx, fy, cx, cy },
        lens: Lens::Pinhole,
    };
    Some(RawHeader {
        sequence,
        capture_time_us,
        pose,
        format: r.u8()?,
        reserved: r.bytes()?,
        width: r.u32()?,
        height: r.u32()?,
        payload_len: r.u32()?,
    })
}

#[cfg(test)]
mod tests;
