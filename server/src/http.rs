//! The HTTP surface: `/ws` (the session WebSocket), `/healthz` (the process is up), `/readyz`
//! (a render device is up, and the scenes; with several, each device and its sessions), `/metrics` (Prometheus text),
//! `/sessions/{name}/dome.mjpeg` (a session's dome output, [`crate::mjpeg`]). Built from explicit
//! state so tests can drive it. [`WebSocketTransport`] adapts axum's WebSocket to the session's
//! [`Transport`](crate::transport::Transport).

use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{self, WebSocket, WebSocketUpgrade};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use futures_util::{Sink, Stream};

use crate::metrics::Refusal;
use crate::state::ServerState;
use crate::transport::{CloseFrame, Message, TransportError, Violation};

pub fn app(state: Arc<ServerState>) -> Router {
    Router::new()
        .route("/ws", get(ws))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/sessions/{name}/dome.mjpeg", get(crate::mjpeg::dome_mjpeg))
        .with_state(Arc::clone(&state))
        .merge(crate::api::router(state))
        .merge(crate::web::router())
}

async fn ws(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Response {
    // A browser says where its page came from; other clients send no Origin.
    if let Some(origin) = headers.get(header::ORIGIN) {
        let allowed = &state.config.connections.allowed_origins;
        let origin = origin.to_str().unwrap_or_default();
        if !allowed.is_empty() && !allowed.iter().any(|a| a.eq_ignore_ascii_case(origin)) {
            state.metrics.refused(Refusal::Origin);
            tracing::info!(origin, "a WebSocket from an origin not allowed");
            let message = format!("origin {origin:?} may not connect to this server\n");
            return (StatusCode::FORBIDDEN, message).into_response();
        }
    }
    if !state.admit_handshake() {
        state.metrics.refused(Refusal::HandshakeRate);
        let rate = state.config.connections.max_handshakes_per_s;
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            [(header::RETRY_AFTER, "1")],
            format!("more than {rate} WebSocket handshakes a second; retry shortly\n"),
        )
            .into_response();
    }
    // Room for the largest frame the limits allow plus the largest header: anything bigger is
    // refused by tungstenite before it is buffered (close 1009), anything smaller reaches the
    // frame parser and gets a precise error.
    let max_message = state.config.limits.max_camera_message_bytes();
    let tracker = state.sessions.clone();
    upgrade
        .max_message_size(max_message)
        .max_frame_size(max_message)
        .on_upgrade(move |socket| {
            let render = Arc::clone(&state);
            tracker.track_future(crate::session::run(
                WebSocketTransport(socket),
                state,
                move || render.render_backend(),
            ))
        })
}

/// axum's WebSocket as a session transport. Payloads move between the two message types;
/// only a received text message (JSON, never a frame) is copied.
#[derive(Debug)]
pub struct WebSocketTransport(pub WebSocket);

fn from_axum(message: ws::Message) -> Message {
    match message {
        ws::Message::Text(text) => Message::Text(text.as_str().to_owned()),
        ws::Message::Binary(bytes) => Message::Binary(bytes),
        ws::Message::Ping(bytes) => Message::Ping(bytes),
        ws::Message::Pong(bytes) => Message::Pong(bytes),
        ws::Message::Close(frame) => Message::Close(frame.map(|f| CloseFrame {
            code: f.code,
            reason: f.reason.as_str().to_owned(),
        })),
    }
}

fn to_axum(message: Message) -> ws::Message {
    match message {
        Message::Text(text) => ws::Message::Text(text.into()),
        Message::Binary(bytes) => ws::Message::Binary(bytes),
        Message::Ping(bytes) => ws::Message::Ping(bytes),
        Message::Pong(bytes) => ws::Message::Pong(bytes),
        Message::Close(frame) => ws::Message::Close(frame.map(|f| ws::CloseFrame {
            code: f.code,
            reason: f.reason.into(),
        })),
    }
}

/// tungstenite's reading errors, as the breach of the protocol they are (axum wraps them).
impl TransportError for axum::Error {
    fn violation(&self) -> Option<Violation> {
        use tokio_tungstenite::tungstenite::Error;
        use tokio_tungstenite::tungstenite::error::ProtocolError;
        let inner = std::error::Error::source(self)?.downcast_ref::<Error>()?;
        match inner {
            Error::Capacity(_) => Some(Violation::TooBig),
            Error::Utf8(_) => Some(Violation::InvalidUtf8),
            // The peer dropped the connection: nobody is left to tell.
            Error::Protocol(ProtocolError::ResetWithoutClosingHandshake) => None,
            Error::Protocol(_) => Some(Violation::Protocol),
            _ => None,
        }
    }
}

impl Stream for WebSocketTransport {
    type Item = Result<Message, axum::Error>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        Pin::new(&mut self.0)
            .poll_next(cx)
            .map(|next| next.map(|received| received.map(from_axum)))
    }
}

impl Sink<Message> for WebSocketTransport {
    type Error = axum::Error;

    fn poll_ready(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Pin::new(&mut self.0).poll_ready(cx)
    }

    fn start_send(mut self: Pin<&mut Self>, message: Message) -> Result<(), Self::Error> {
        Pin::new(&mut self.0).start_send(to_axum(message))
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Pin::new(&mut self.0).poll_flush(cx)
    }

    fn poll_close(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Pin::new(&mut self.0).poll_close(cx)
    }
}

async fn healthz() -> &'static str {
    "ok\n"
}

async fn readyz(State(state): State<Arc<ServerState>>) -> Response {
    if state.stop.is_cancelled() {
        return (StatusCode::SERVICE_UNAVAILABLE, "shutting down\n").into_response();
    }
    if let Some(reason) = state.device_health.lost() {
        let message = format!("degraded: render device lost ({reason}); opening a new one\n");
        return (StatusCode::SERVICE_UNAVAILABLE, message).into_response();
    }
    match state.devices() {
        Some(devices) => (StatusCode::OK, devices.readiness()).into_response(),
        None => (
            StatusCode::SERVICE_UNAVAILABLE,
            "starting: render device not up yet\n",
        )
            .into_response(),
    }
}

async fn metrics(State(state): State<Arc<ServerState>>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Bytes;

    #[test]
    fn messages_cross_between_axum_and_the_session_unchanged() {
        let messages = [
            Message::Text(r#"{"type":"ping","nonce":1}"#.into()),
            Message::Binary(Bytes::from_static(b"MRDF")),
            Message::Ping(Bytes::from_static(b"p")),
            Message::Pong(Bytes::from_static(b"q")),
            Message::Close(Some(CloseFrame {
                code: 1001,
                reason: "server shutting down".into(),
            })),
            Message::Close(None),
        ];
        for message in messages {
            assert_eq!(from_axum(to_axum(message.clone())), message);
        }
    }

    #[test]
    fn frames_and_outgoing_text_move_without_a_copy() {
        let frame = Bytes::from(vec![7u8; 4096]);
        let at = frame.as_ptr();
        let ws::Message::Binary(sent) = to_axum(Message::Binary(frame)) else {
            panic!("a binary message")
        };
        assert_eq!(sent.as_ptr(), at);
        let Message::Binary(received) = from_axum(ws::Message::Binary(sent)) else {
            panic!("a binary message")
        };
        assert_eq!(received.as_ptr(), at);

        let json = String::from(r#"{"type":"pong","nonce":1}"#);
        let at = json.as_ptr();
        let ws::Message::Text(sent) = to_axum(Message::Text(json)) else {
            panic!("a text message")
        };
        assert_eq!(sent.as_str().as_ptr(), at);
    }
}
