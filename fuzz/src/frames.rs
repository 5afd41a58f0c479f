//! The binary frame headers: camera frames and environment captures as the server parses
//! them (against its default [`Limits`]), rendered frames as the client parses them.

use mrdome_model::sh::EnvironmentMap;
use mrdome_protocol::{
    CameraFrame, EnvironmentFormat, EnvironmentFrame, ErrorMessage, FrameError, Limits,
    MAX_ENVIRONMENT_TEXELS, RenderedFrame, ServerMessage,
};

/// The server's answer to a refused message reaches the client as the same message.
pub(crate) fn answer_parses(answer: &ErrorMessage) {
    let text = ServerMessage::from(answer.clone()).to_json();
    match ServerMessage::from_json(&text) {
        Ok(ServerMessage::Error(back)) => assert_eq!(&back, answer),
        other => panic!("the answer {text} parses on the client as {other:?}"),
    }
}

/// The frame a client's message parsed to; or, refused, `None` once the server's answer to
/// it has been checked.
fn accepted<T>(parsed: Result<T, FrameError>, msg: &[u8]) -> Option<T> {
    parsed
        .map_err(|err| answer_parses(&ErrorMessage::for_frame(&err, msg)))
        .ok()
}

/// A camera frame: parsed, and either refused with an answer the client can read, or accepted
/// within the limits, its header encoding again to a frame that parses to the same fields.
pub fn camera_frame(data: &[u8]) -> bool {
    let limits = Limits::default();
    let Some(frame) = accepted(CameraFrame::parse(data, &limits), data) else {
        return false;
    };
    let header = frame.header;
    assert_eq!(frame.payload.len(), header.payload_len as usize);
    assert!(header.width >= 1 && header.width <= limits.max_width);
    assert!(header.height >= 1 && header.height <= limits.max_height);
    assert!(
        u64::from(header.width) * u64::from(header.height) <= u64::from(limits.max_frame_pixels)
    );
    assert!(header.payload_len <= limits.max_frame_bytes);
    let again = header.encode_message(frame.payload);
    let reparsed = CameraFrame::parse(&again, &limits)
        .unwrap_or_else(|err| panic!("an accepted frame's own encoding is refused: {err}"));
    assert_eq!(
        (reparsed.header.sequence, reparsed.header.capture_time_us),
        (header.sequence, header.capture_time_us)
    );
    assert_eq!(
        (
            reparsed.header.format,
            reparsed.header.width,
            reparsed.header.height
        ),
        (header.format, header.width, header.height)
    );
    assert_eq!(reparsed.payload, frame.payload);
    true
}

/// An environment capture: its header parsed, a Radiance payload decoded at the header's size
/// as the server decodes it.
pub fn environment_frame(data: &[u8]) -> bool {
    let limits = Limits::default();
    let Some(frame) = accepted(EnvironmentFrame::parse(data, &limits), data) else {
        return false;
    };
    let header = frame.header;
    assert_eq!(frame.payload.len(), header.payload_len as usize);
    assert!(u64::from(header.width) * u64::from(header.height) <= MAX_ENVIRONMENT_TEXELS);
    let again = header.encode_message(frame.payload);
    assert_eq!(EnvironmentFrame::parse(&again, &limits), Ok(frame));
    if header.format == EnvironmentFormat::Radiance {
        let Ok(map) =
            EnvironmentMap::from_hdr_bytes_sized(frame.payload, header.width, header.height)
        else {
            return false;
        };
        assert_eq!((map.width(), map.height()), (header.width, header.height));
    }
    true
}

/// A rendered frame as the client parses it; an accepted header encodes again to itself.
pub fn rendered_frame(data: &[u8]) -> bool {
    let Ok(frame) = RenderedFrame::parse(data) else {
        return false;
    };
    assert_eq!(frame.payload.len(), frame.header.payload_len as usize);
    let again = frame.header.encode_message(frame.payload);
    assert_eq!(RenderedFrame::parse(&again), Ok(frame));
    true
}
