//! Rendered frames, server to client: a header that says which camera frame this answers and
//! how long each server stage took, then the encoded image. The stage list grows at its end
//! as the pipeline gains stages, so [`RenderedFrame::parse`] reads the count from the header
//! and keeps timings it has no name for rather than refusing the frame.

use super::{FrameError, PixelFormat, Reader, check_payload, read_prefix};

pub const RENDERED_MAGIC: [u8; 4] = *b"MRDR";
pub const RENDERED_HEADER_VERSION: u16 = 1;
/// Length of a version-1 rendered header without stage timings; each timing adds 4 bytes.
pub const RENDERED_HEADER_BASE_LEN: usize = 40;

/// Names of the header's stage values, in header order. The first six are timings in
/// microseconds: `queue` is the time a frame waited in the server's latest-frame slot; `render`
/// covers the scene and compositing passes on the GPU. The two after them are the colour
/// transfer's report: `reference` is the [`ReferenceKind`](crate::ReferenceKind) code of the
/// statistics the render moved toward (0: no transfer), `reference_pixels` how many of the
/// frame's pixels they stood for, and `stats_stride` the stride the colour statistics sampled
/// at (0: none ran), coarser than asked while the server was behind. `ambiguous_ppm` is the
/// fraction of the camera frame the chroma key found ambiguous, in parts per million: colours
/// it keys as cloth that the user's cloth does not have, such as clothes that match their
/// light ([`AMBIGUITY_NOT_MEASURED`]: not measured, the user's key learning nothing or not yet having
/// seen the cloth).
pub const STAGES: [&str; 10] = [
    "queue",
    "decode",
    "upload",
    "render",
    "readback",
    "encode",
    "reference",
    "reference_pixels",
    "stats_stride",
    "ambiguous_ppm",
];

/// The `ambiguous_ppm` of a frame whose ambiguity nobody measured.
pub const AMBIGUITY_NOT_MEASURED: u32 = u32::MAX;

/// A stage timing's position in [`RenderedFrameHeader::stage_us`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    Queue,
    Decode,
    Upload,
    Render,
    Readback,
    Encode,
    Reference,
    ReferencePixels,
    StatsStride,
    AmbiguousPpm,
}

impl Stage {
    pub const ALL: [Stage; 10] = [
        Self::Queue,
        Self::Decode,
        Self::Upload,
        Self::Render,
        Self::Readback,
        Self::Encode,
        Self::Reference,
        Self::ReferencePixels,
        Self::StatsStride,
        Self::AmbiguousPpm,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        STAGES[self.index()]
    }
}

/// A rendered-frame header. Magic, version and header length are derived when encoding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RenderedFrameHeader {
    /// Sequence number of the camera frame this answers.
    pub sequence: u64,
    /// Capture time echoed from that camera frame.
    pub capture_time_us: u64,
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    pub payload_len: u32,
    /// Server time per stage in microseconds, in [`STAGES`] order; at most 255 are sent.
    pub stage_us: Vec<u32>,
}

/// A parsed rendered frame borrowing its payload from the message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RenderedFrame<'a> {
    pub header: RenderedFrameHeader,
    pub payload: &'a [u8],
}

impl RenderedFrameHeader {
    /// The timing of a stage, if the server sent it.
    pub fn stage(&self, stage: Stage) -> Option<u32> {
        self.stage_us.get(stage.index()).copied()
    }

    /// Length of the encoded header: 40 bytes plus 4 per stage sent.
    pub fn encoded_len(&self) -> usize {
        RENDERED_HEADER_BASE_LEN + 4 * self.stages_sent().len()
    }

    /// The stage count is a u8 on the wire; timings past 255 are not sent.
    fn stages_sent(&self) -> &[u32] {
        &self.stage_us[..self.stage_us.len().min(usize::from(u8::MAX))]
    }

    /// Appends the header.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let stages = self.stages_sent();
        out.reserve(self.encoded_len());
        out.extend_from_slice(&RENDERED_MAGIC);
        out.extend_from_slice(&RENDERED_HEADER_VERSION.to_le_bytes());
        // At most 40 + 4 * 255 = 1060, so the casts cannot truncate.
        out.extend_from_slice(&(self.encoded_len() as u16).to_le_bytes());
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.capture_time_us.to_le_bytes());
        out.extend_from_slice(&[self.format.to_wire(), stages.len() as u8, 0, 0]);
        out.extend_from_slice(&self.width.to_le_bytes());
        out.extend_from_slice(&self.height.to_le_bytes());
        out.extend_from_slice(&self.payload_len.to_le_bytes());
        for us in stages {
            out.extend_from_slice(&us.to_le_bytes());
        }
    }

    /// The whole WebSocket message: header, then `payload`.
    pub fn encode_message(&self, payload: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.encoded_len() + payload.len());
        self.encode(&mut out);
        out.extend_from_slice(payload);
        out
    }
}

impl<'a> RenderedFrame<'a> {
    /// Parses one binary message from the server.
    ///
    /// Lenient where the server may grow: reserved bytes are ignored, and a header longer
    /// than its stage timings need is skipped to its stated end.
    ///
    /// # Errors
    /// `bad_header`, `unsupported_version`, `bad_dimensions` or `payload_mismatch`, checked in
    /// the order `PROTOCOL.md` documents.
    pub fn parse(msg: &'a [u8]) -> Result<Self, FrameError> {
        let header_len = read_prefix(
            msg,
            RENDERED_MAGIC,
            "MRDR",
            RENDERED_HEADER_VERSION,
            RENDERED_HEADER_BASE_LEN,
        )?;
        let truncated = FrameError::Truncated {
            len: msg.len(),
            header_len,
        };
        let header_bytes = msg
            .get(..usize::from(header_len))
            .ok_or(truncated.clone())?;
        let mut r = Reader::new(header_bytes.get(8..).ok_or(truncated.clone())?);
        let (Some(sequence), Some(capture_time_us), Some([format, count, _, _])) =
            (r.u64(), r.u64(), r.bytes::<4>())
        else {
            return Err(truncated);
        };
        let (Some(width), Some(height), Some(payload_len)) = (r.u32(), r.u32(), r.u32()) else {
            return Err(truncated);
        };
        let min = RENDERED_HEADER_BASE_LEN + 4 * usize::from(count);
        if usize::from(header_len) < min {
            return Err(FrameError::HeaderLength { header_len, min });
        }
        let format =
            PixelFormat::from_wire(format).ok_or(FrameError::PixelFormat { value: format })?;
        if width == 0 || height == 0 {
            return Err(FrameError::Empty { width, height });
        }
        check_payload(msg.len(), header_len, format, width, height, payload_len)?;
        let stage_us = (0..count)
            .map(|_| r.u32())
            .collect::<Option<Vec<u32>>>()
            .ok_or(truncated)?;
        let header = RenderedFrameHeader {
            sequence,
            capture_time_us,
            format,
            width,
            height,
            payload_len,
            stage_us,
        };
        let payload = msg.get(usize::from(header_len)..).unwrap_or_default();
        Ok(Self { header, payload })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorCode;

    fn header(stages: usize) -> RenderedFrameHeader {
        RenderedFrameHeader {
            sequence: 99,
            capture_time_us: 5_000,
            format: PixelFormat::Rgba8,
            width: 2,
            height: 1,
            payload_len: 8,
            stage_us: (0..stages as u32).map(|i| 100 + i).collect(),
        }
    }

    fn code(msg: &[u8]) -> ErrorCode {
        RenderedFrame::parse(msg)
            .expect_err("should be refused")
            .code()
    }

    #[test]
    fn stage_names_match_the_enum() {
        assert_eq!(Stage::ALL.map(Stage::name), STAGES);
        let h = header(6);
        assert_eq!(h.stage(Stage::Queue), Some(100));
        assert_eq!(h.stage(Stage::Encode), Some(105));
        assert_eq!(header(2).stage(Stage::Render), None);
    }

    #[test]
    fn fields_sit_at_their_documented_offsets() {
        let msg = header(6).encode_message(&[0; 8]);
        assert_eq!(msg.len(), 40 + 24 + 8);
        assert_eq!(&msg[0..4], b"MRDR");
        assert_eq!(msg[4..8], [1, 0, 64, 0]);
        assert_eq!(msg[8..16], 99u64.to_le_bytes());
        assert_eq!(msg[16..24], 5_000u64.to_le_bytes());
        assert_eq!(msg[24..28], [2, 6, 0, 0]);
        assert_eq!(msg[28..40], [2, 0, 0, 0, 1, 0, 0, 0, 8, 0, 0, 0]);
        assert_eq!(msg[40..44], 100u32.to_le_bytes());
    }

    #[test]
    fn unknown_stages_and_header_bytes_are_tolerated() {
        let mut msg = header(9).encode_message(&[]);
        // A newer server: a longer header and something in the reserved bytes.
        let len = u16::from_le_bytes([msg[6], msg[7]]) + 4;
        msg[6..8].copy_from_slice(&len.to_le_bytes());
        msg[26] = 0x5a;
        msg.extend_from_slice(&[0xee; 4]);
        msg.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8]);
        let frame = RenderedFrame::parse(&msg).expect("forward compatible");
        assert_eq!(frame.header, header(9));
        assert_eq!(frame.payload, [1, 2, 3, 4, 5, 6, 7, 8]);
    }

    #[test]
    fn more_than_255_stages_are_cut_to_fit_the_count() {
        let msg = header(300).encode_message(&[0; 8]);
        let frame = RenderedFrame::parse(&msg).expect("valid");
        assert_eq!(frame.header.stage_us.len(), 255);
    }

    #[test]
    fn prefix_errors() {
        assert_eq!(code(b"MRDR"), ErrorCode::BadHeader);
        let mut msg = header(6).encode_message(&[0; 8]);
        msg[0] = b'X';
        assert_eq!(code(&msg), ErrorCode::BadHeader);
        msg[0] = b'M';
        msg[4] = 2;
        assert_eq!(code(&msg), ErrorCode::UnsupportedVersion);
    }

    #[test]
    fn header_length_errors_are_bad_header() {
        let mut msg = header(6).encode_message(&[0; 8]);
        msg[6] = 39;
        assert_eq!(code(&msg), ErrorCode::BadHeader, "under 40");
        msg[6] = 60;
        assert_eq!(code(&msg), ErrorCode::BadHeader, "under 40 + 4 * 6");
        assert_eq!(
            code(&header(6).encode_message(&[])[..50]),
            ErrorCode::BadHeader,
            "truncated"
        );
    }

    #[test]
    fn an_unknown_pixel_format_is_bad_header() {
        let mut msg = header(0).encode_message(&[0; 8]);
        msg[24] = 7;
        assert_eq!(code(&msg), ErrorCode::BadHeader);
    }

    #[test]
    fn zero_size_is_bad_dimensions() {
        let msg = RenderedFrameHeader {
            width: 0,
            payload_len: 0,
            ..header(0)
        }
        .encode_message(&[]);
        assert_eq!(code(&msg), ErrorCode::BadDimensions);
    }

    #[test]
    fn payload_disagreements_are_payload_mismatch() {
        assert_eq!(
            code(&header(1).encode_message(&[0; 9])),
            ErrorCode::PayloadMismatch
        );
        let rgba = RenderedFrameHeader {
            payload_len: 9,
            ..header(1)
        };
        assert_eq!(
            code(&rgba.encode_message(&[0; 9])),
            ErrorCode::PayloadMismatch
        );
        let jpeg = RenderedFrameHeader {
            format: PixelFormat::Jpeg,
            payload_len: 3,
            ..header(1)
        };
        assert_eq!(
            code(&jpeg.encode_message(&[0; 3])),
            ErrorCode::PayloadMismatch
        );
    }
}
