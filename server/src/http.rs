//! The HTTP surface: `/ws` (the session WebSocket), `/healthz` (the process is up), `/readyz`
//! (the render device and scene are up), `/metrics` (Prometheus text). Built from explicit
//! state so tests can drive it.

use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::extract::ws::WebSocketUpgrade;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use crate::state::ServerState;

pub fn app(state: Arc<ServerState>) -> Router {
    Router::new()
        .route("/ws", get(ws))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .with_state(state)
}

async fn ws(State(state): State<Arc<ServerState>>, upgrade: WebSocketUpgrade) -> Response {
    // Room for the largest frame the limits allow plus the largest header: anything bigger is
    // refused by tungstenite before it is buffered, anything smaller reaches the frame parser
    // and gets a precise error.
    let max_message = state.config.limits.max_camera_message_bytes();
    let tracker = state.sessions.clone();
    upgrade
        .max_message_size(max_message)
        .max_frame_size(max_message)
        .on_upgrade(move |socket| tracker.track_future(crate::session::run(socket, state)))
}

async fn healthz() -> &'static str {
    "ok\n"
}

async fn readyz(State(state): State<Arc<ServerState>>) -> Response {
    if state.stop.is_cancelled() {
        return (StatusCode::SERVICE_UNAVAILABLE, "shutting down\n").into_response();
    }
    match state.device() {
        Some(d) => (
            StatusCode::OK,
            format!("ready: {} ({}, {})\n", d.adapter, d.backend, d.device_type),
        )
            .into_response(),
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
