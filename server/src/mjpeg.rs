//! `GET /sessions/{name}/dome.mjpeg?token=DISPLAY_TOKEN`: a session's dome output as a
//! multipart MJPEG stream (`multipart/x-mixed-replace`), the form mpv, ffplay, VLC and
//! browsers play as they are, for projectors that take no WebSocket.
//!
//! The token is the session's display token (its operator token also serves, to preview). The
//! stream holds a watch on the dome output ([`World::watch_dome`]) for as long as the reader is
//! connected, so the dome is rendered while it watches, exactly as for a `display` client.
//! Each part is the newest domemaster when the connection can take one: a reader that reads
//! slowly skips frames, and holds no more than the one frame being written, whatever its speed.
//! The stream ends when the server stops, or the session is retired or loses its dome. A dome
//! serves at most `dome.mjpeg_readers` streams at once (8 by default): one more is refused
//! with 503 until one ends, so players left open cannot pile up; `/metrics` counts them
//! (`mrdome_mjpeg_readers`).

use std::sync::Arc;
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::stream;
use mrdome_protocol::Role;
use serde::Deserialize;
use tokio::sync::watch;

use crate::state::ServerState;
use crate::world::{DomeFrame, MjpegReader, World};

/// How often a stream with no new frame checks that its session still has a dome.
const RECHECK: Duration = Duration::from_secs(1);

/// The boundary between the stream's parts.
pub const BOUNDARY: &str = "mrdome-dome-frame";

/// The stream's query: the session's display token.
#[derive(Debug, Deserialize)]
pub struct StreamQuery {
    token: Option<String>,
}

/// Why a stream was refused, in words for whoever typed the URL into a player.
fn refused(status: StatusCode, message: String) -> Response {
    (
        status,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        message + "\n",
    )
        .into_response()
}

/// The handler of `GET /sessions/{name}/dome.mjpeg`.
pub async fn dome_mjpeg(
    State(state): State<Arc<ServerState>>,
    Path(name): Path<String>,
    Query(query): Query<StreamQuery>,
) -> Response {
    let worlds = state.worlds();
    let world = worlds.iter().find(|w| w.name == name);
    // An unknown session and a wrong token read the same, so a guess learns nothing.
    let role = world.and_then(|w| w.config().role_for(query.token.as_deref()));
    let Some(world) = world.filter(|_| matches!(role, Some(Role::Display | Role::Operator))) else {
        return refused(
            StatusCode::UNAUTHORIZED,
            format!(
                "no session {name:?} with this display token: \
                 give the session's display token as ?token=TOKEN"
            ),
        );
    };
    let Some(dome) = world.config().dome else {
        return refused(
            StatusCode::NOT_FOUND,
            format!("session {name:?} has no dome: give it a [sessions.dome] in the configuration"),
        );
    };
    let Some(backend) = state.render_backend() else {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            [(header::RETRY_AFTER, "2")],
            "the render device is not up yet; retry shortly\n",
        )
            .into_response();
    };
    let Some(slot) = world.add_mjpeg_reader(dome.mjpeg_readers) else {
        tracing::warn!(session = %world.name, max = dome.mjpeg_readers, "an MJPEG stream refused: the dome serves its most");
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            [(header::RETRY_AFTER, "5")],
            format!(
                "session {name:?} serves {} MJPEG streams of its dome already (dome.mjpeg_readers); retry once one ends\n",
                dome.mjpeg_readers
            ),
        )
            .into_response();
    };
    let reader = Reader::new(slot, &state);
    let watching = world.watch_dome();
    crate::dome::watched(&state, world, &backend);
    tracing::info!(session = %world.name, "a dome MJPEG stream starts");
    let body = Body::from_stream(parts(
        Arc::clone(&state),
        Arc::clone(world),
        watching,
        reader,
    ));
    (
        [
            (
                header::CONTENT_TYPE,
                format!("multipart/x-mixed-replace; boundary={BOUNDARY}"),
            ),
            (header::CACHE_CONTROL, "no-cache, no-store".to_owned()),
        ],
        body,
    )
        .into_response()
}

/// A stream's place among its dome's readers, and in the gauge of them, for as long as its
/// body lives.
#[derive(Debug)]
struct Reader {
    _slot: MjpegReader,
    gauge: prometheus::IntGauge,
}

impl Reader {
    fn new(slot: MjpegReader, state: &ServerState) -> Self {
        let gauge = state.metrics.mjpeg_readers.clone();
        gauge.inc();
        Self { _slot: slot, gauge }
    }
}

impl Drop for Reader {
    fn drop(&mut self) {
        self.gauge.dec();
    }
}

/// The stream's parts: each new dome frame's JPEG, the newest when the body is polled.
fn parts(
    state: Arc<ServerState>,
    world: Arc<World>,
    watching: watch::Receiver<Option<DomeFrame>>,
    reader: Reader,
) -> impl futures_util::Stream<Item = Result<Bytes, std::io::Error>> + Send + 'static {
    stream::unfold(
        (state, world, watching, reader),
        |(state, world, mut watching, reader)| async move {
            loop {
                let changed = tokio::select! {
                    changed = watching.changed() => {
                        if changed.is_err() {
                            return None;
                        }
                        true
                    }
                    // A session that loses its dome sends nothing more: look now and then.
                    () = tokio::time::sleep(RECHECK) => false,
                    () = state.stop.cancelled() => return None,
                };
                if world.is_retired() || world.config().dome.is_none() {
                    return None;
                }
                let newest = changed.then(|| watching.borrow_and_update().clone());
                if let Some(frame) = newest.flatten() {
                    let part = part(frame.jpeg());
                    return Some((Ok(part), (state, world, watching, reader)));
                }
            }
        },
    )
}

/// One part of the stream: its boundary, headers and JPEG.
pub fn part(jpeg: &[u8]) -> Bytes {
    let head = format!(
        "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
        jpeg.len()
    );
    let mut bytes = Vec::with_capacity(head.len() + jpeg.len() + 2);
    bytes.extend_from_slice(head.as_bytes());
    bytes.extend_from_slice(jpeg);
    bytes.extend_from_slice(b"\r\n");
    Bytes::from(bytes)
}

/// Takes the first whole part off the front of `buffer` (bytes read from a stream of
/// [`dome_mjpeg`]) and returns its JPEG: `Ok(None)` while the part is not all there yet. For
/// readers of the stream (the tests, and tools that record it).
///
/// # Errors
/// What is not a part of this stream, in words.
pub fn next_part(buffer: &mut Vec<u8>) -> Result<Option<Vec<u8>>, String> {
    let Some(end) = buffer.windows(4).position(|w| w == b"\r\n\r\n") else {
        return Ok(None);
    };
    let head = std::str::from_utf8(&buffer[..end]).map_err(|_| "a part's head is not text")?;
    let mut lines = head.split("\r\n");
    let boundary = lines.next().unwrap_or_default();
    if boundary != format!("--{BOUNDARY}") {
        return Err(format!("expected the boundary, read {boundary:?}"));
    }
    let mut length = None;
    for line in lines {
        let (name, value) = line
            .split_once(':')
            .ok_or("a header line without a colon")?;
        if name.eq_ignore_ascii_case("content-length") {
            length = Some(value.trim().parse::<usize>().map_err(|e| e.to_string())?);
        }
    }
    let length = length.ok_or("a part without a Content-Length")?;
    let start = end + 4;
    let Some(after) = start.checked_add(length).and_then(|n| n.checked_add(2)) else {
        return Err("a part longer than memory".into());
    };
    if buffer.len() < after {
        return Ok(None);
    }
    if &buffer[after - 2..after] != b"\r\n" {
        return Err("a part's JPEG is not followed by CRLF".into());
    }
    let jpeg = buffer[start..start + length].to_vec();
    buffer.drain(..after);
    Ok(Some(jpeg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_read_back_whole_and_only_when_whole() {
        let jpegs = [
            vec![0xff, 0xd8, 1, 2, 3, 0xff, 0xd9],
            vec![0xff, 0xd8, 0xff, 0xd9],
        ];
        let stream: Vec<u8> = jpegs.iter().flat_map(|j| part(j).to_vec()).collect();
        // Fed a byte at a time, each part comes out once it is all there, and only then.
        let mut buffer = Vec::new();
        let mut read = Vec::new();
        for &byte in &stream {
            buffer.push(byte);
            if let Some(jpeg) = next_part(&mut buffer).expect("a part") {
                read.push(jpeg);
            }
        }
        assert_eq!(read, jpegs);
        assert!(buffer.is_empty());
        let mut wrong = b"--other\r\nContent-Length: 1\r\n\r\nx\r\n".to_vec();
        assert!(next_part(&mut wrong).is_err());
        let mut unterminated = part(&[1, 2]).to_vec();
        unterminated.truncate(unterminated.len() - 2);
        unterminated.extend_from_slice(b"xx");
        assert!(next_part(&mut unterminated).is_err());
    }
}
