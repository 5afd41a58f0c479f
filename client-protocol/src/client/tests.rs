//! The client against tiny scripted servers on 127.0.0.1 port 0, one connection each.

use std::future::Future;

use futures_util::{SinkExt, StreamExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::{WebSocketStream, accept_async};

use super::*;
use crate::error::close;
use crate::frame::{CameraFrame, PixelFormat};
use crate::messages::{ErrorMessage, KeyColor, Limits, OutputFormat, Role, WelcomeLimits};
use crate::pose::{Intrinsics, Pose};
use crate::version::PROTOCOL_VERSION;

type ServerSocket = WebSocketStream<TcpStream>;

/// Accepts one WebSocket on a fresh port and runs `script` on it; returns the URL to dial.
async fn serve_one<F, Fut>(script: F) -> (String, JoinHandle<Fut::Output>)
where
    F: FnOnce(ServerSocket) -> Fut + Send + 'static,
    Fut: Future + Send + 'static,
    Fut::Output: Send + 'static,
{
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind port 0");
    let url = format!("ws://{}/ws", listener.local_addr().expect("local address"));
    let task = tokio::spawn(async move {
        let (tcp, _) = listener.accept().await.expect("accept");
        script(accept_async(tcp).await.expect("websocket upgrade")).await
    });
    (url, task)
}

async fn next_message(ws: &mut ServerSocket) -> Message {
    ws.next()
        .await
        .expect("client hung up")
        .expect("read from client")
}

async fn read_hello(ws: &mut ServerSocket) -> Hello {
    let Message::Text(text) = next_message(ws).await else {
        panic!("first message must be text")
    };
    match ClientMessage::from_json(&text).expect("valid hello") {
        ClientMessage::Hello(hello) => hello,
        other => panic!("expected hello, got {other:?}"),
    }
}

async fn send_json(ws: &mut ServerSocket, message: ServerMessage) {
    ws.send(Message::text(message.to_json()))
        .await
        .expect("send to client");
}

async fn close_with(ws: &mut ServerSocket, code: u16, reason: &str) {
    let frame = CloseFrame {
        code: CloseCode::from(code),
        reason: reason.into(),
    };
    ws.close(Some(frame)).await.expect("close");
    // Reading on completes the close handshake.
    while let Some(Ok(_)) = ws.next().await {}
}

fn welcome_for(hello: &Hello, protocol_version: u16) -> ServerMessage {
    ServerMessage::Welcome(Welcome {
        protocol_version,
        user_id: 7,
        session: hello.session.clone(),
        limits: WelcomeLimits {
            frames: Limits::default(),
            max_users: Some(16),
            max_render_pixels: None,
        },
        output: hello.output,
        role: (protocol_version >= 2).then_some(Role::Visitor),
    })
}

fn hello() -> Hello {
    Hello::new("dome", "ann", KeyColor::new(0, 255, 0)).with_output(OutputFormat::Rgba8)
}

fn camera_header() -> CameraFrameHeader {
    let pose = Pose::look_at(
        [0.0, 1.5, 2.5],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(2, 1, 60.0),
    );
    CameraFrameHeader {
        sequence: 41,
        capture_time_us: 1_000_000,
        pose: pose.expect("valid look-at"),
        format: PixelFormat::Rgba8,
        width: 2,
        height: 1,
        payload_len: 8,
    }
}

#[tokio::test]
async fn handshake_frame_echo_ping_and_bye() {
    let (url, server) = serve_one(|mut ws| async move {
        let hello = read_hello(&mut ws).await;
        send_json(&mut ws, welcome_for(&hello, PROTOCOL_VERSION)).await;
        let Message::Binary(bytes) = next_message(&mut ws).await else {
            panic!("expected a frame")
        };
        let frame = CameraFrame::parse(&bytes, &Limits::default()).expect("valid camera frame");
        let reply = RenderedFrameHeader {
            sequence: frame.header.sequence,
            capture_time_us: frame.header.capture_time_us,
            format: PixelFormat::Rgba8,
            width: 2,
            height: 1,
            payload_len: 8,
            stage_us: vec![1, 2, 3, 4, 5, 6, 7],
        };
        ws.send(Message::binary(reply.encode_message(frame.payload)))
            .await
            .expect("send frame");
        ws.send(Message::Ping("hi".into()))
            .await
            .expect("send ping");
        // The client's pong and its ping message may come in either order.
        let (mut ponged, mut pinged) = (false, None);
        while !ponged || pinged.is_none() {
            match next_message(&mut ws).await {
                Message::Pong(data) => ponged = &data[..] == b"hi",
                Message::Text(text) => {
                    match ClientMessage::from_json(&text).expect("valid message") {
                        ClientMessage::Ping { nonce } => pinged = Some(nonce),
                        other => panic!("expected ping, got {other:?}"),
                    }
                }
                other => panic!("unexpected {other:?}"),
            }
        }
        send_json(
            &mut ws,
            ServerMessage::Pong {
                nonce: pinged.expect("pinged"),
            },
        )
        .await;
        let bye = next_message(&mut ws).await;
        let close = next_message(&mut ws).await;
        (bye, close)
    })
    .await;

    let (mut client, welcome) = Client::connect(&url, hello()).await.expect("welcomed");
    assert_eq!((welcome.user_id, welcome.session.as_str()), (7, "dome"));
    let payload = [10, 20, 30, 255, 40, 50, 60, 255];
    client
        .send_frame(&camera_header(), &payload)
        .await
        .expect("send frame");
    let ServerEvent::Frame(frame) = client.next_event().await.expect("event") else {
        panic!("expected a frame")
    };
    assert_eq!(
        (frame.header.sequence, frame.header.capture_time_us),
        (41, 1_000_000)
    );
    assert_eq!(frame.header.stage(crate::frame::Stage::Encode), Some(6));
    assert_eq!(frame.header.stage_us.len(), 7, "unknown stages are kept");
    assert_eq!(&frame.payload[..], &payload);
    client
        .send(&ClientMessage::Ping { nonce: 9 })
        .await
        .expect("send ping");
    let event = client.next_event().await.expect("event");
    assert_eq!(
        event,
        ServerEvent::Message(ServerMessage::Pong { nonce: 9 })
    );
    client.close().await.expect("close");

    let (bye, close) = server.await.expect("server script");
    assert_eq!(bye, Message::text(ClientMessage::Bye {}.to_json()));
    let Message::Close(Some(frame)) = close else {
        panic!("expected close frame, got {close:?}")
    };
    assert_eq!(u16::from(frame.code), close::NORMAL);
}

#[tokio::test]
async fn refusal_carries_code_message_and_close_code() {
    let (url, server) = serve_one(|mut ws| async move {
        read_hello(&mut ws).await;
        let error = ErrorMessage::fatal(ErrorCode::Unauthorized, "join token does not match");
        send_json(&mut ws, error.into()).await;
        close_with(&mut ws, close::UNAUTHORIZED, "unauthorized").await;
    })
    .await;
    let refused = Client::connect(&url, hello()).await.expect_err("refused");
    let ClientError::Refused {
        code,
        message,
        close_code,
    } = refused
    else {
        panic!("expected refusal, got {refused}")
    };
    assert_eq!(
        (code, message.as_str(), close_code),
        (
            ErrorCode::Unauthorized,
            "join token does not match",
            Some(4401)
        )
    );
    server.await.expect("server script");
}

#[tokio::test]
async fn a_close_without_an_error_is_reported_as_closed() {
    let (url, server) = serve_one(|mut ws| async move {
        read_hello(&mut ws).await;
        close_with(&mut ws, close::SERVER_FULL, "full").await;
    })
    .await;
    let error = Client::connect(&url, hello()).await.expect_err("closed");
    assert!(
        matches!(
            error,
            ClientError::Closed {
                code: Some(4429),
                ..
            }
        ),
        "{error}"
    );
    server.await.expect("server script");
}

#[tokio::test]
async fn a_silent_server_times_out_the_handshake() {
    let (url, server) = serve_one(|mut ws| async move {
        read_hello(&mut ws).await;
        // Say nothing; the client gives up and hangs up, which ends this read.
        ws.next().await.is_none()
    })
    .await;
    let config = ClientConfig {
        handshake_timeout: Duration::from_millis(100),
        ..ClientConfig::default()
    };
    let error = Client::connect_with(&url, hello(), &config)
        .await
        .expect_err("timed out");
    assert!(
        matches!(
            error,
            ClientError::Timeout {
                what: "handshake",
                ..
            }
        ),
        "{error}"
    );
    drop(error);
    server.await.expect("server script");
}

#[tokio::test]
async fn a_welcome_for_another_version_is_a_protocol_error() {
    let (url, _server) = serve_one(|mut ws| async move {
        let hello = read_hello(&mut ws).await;
        send_json(&mut ws, welcome_for(&hello, PROTOCOL_VERSION + 1)).await;
        ws.next().await.is_none()
    })
    .await;
    let error = Client::connect(&url, hello())
        .await
        .expect_err("wrong version");
    assert!(matches!(error, ClientError::Protocol(_)), "{error}");
}

#[tokio::test]
async fn split_halves_work_concurrently_and_see_bad_frames_and_shutdown() {
    let (url, server) = serve_one(|mut ws| async move {
        let hello = read_hello(&mut ws).await;
        send_json(&mut ws, welcome_for(&hello, PROTOCOL_VERSION)).await;
        let Message::Binary(_) = next_message(&mut ws).await else {
            panic!("expected a frame")
        };
        ws.send(Message::binary(b"JUNK garbage".to_vec()))
            .await
            .expect("send garbage");
        close_with(&mut ws, close::GOING_AWAY, "shutting down").await;
    })
    .await;
    let (client, _) = Client::connect(&url, hello()).await.expect("welcomed");
    let (mut sender, mut receiver) = client.split();
    let sending = tokio::spawn(async move { sender.send_frame(&camera_header(), &[0; 8]).await });
    let error = receiver.next_event().await.expect_err("garbage frame");
    assert!(
        matches!(&error, ClientError::Protocol(m) if m.contains("bad_header")),
        "{error}"
    );
    let closed = receiver.next_event().await.expect("close event");
    assert_eq!(
        closed,
        ServerEvent::Closed {
            code: Some(close::GOING_AWAY),
            reason: "shutting down".to_owned()
        }
    );
    let after = receiver.next_event().await.expect_err("closed");
    assert!(matches!(after, ClientError::Closed { .. }), "{after}");
    sending.await.expect("sender task").expect("frame sent");
    server.await.expect("server script");
}
