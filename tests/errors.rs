//! Every protocol error case answers with its own code; errors after the handshake leave the
//! session usable, and none of them disturbs another user's stream.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use mrdome_protocol::client::{Client, ClientError, ServerEvent};
use mrdome_protocol::{
    CameraFrameHeader, ClientMessage, ErrorCode, Hello, Intrinsics, KeyColor, OutputFormat,
    PixelFormat, Pose, ServerMessage, close,
};
use mrdome_server::clock::{Clock, SystemClock};
use mrdome_server::config::{Config, FileConfig, SessionConfig};
use mrdome_tests::start_server;
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;

const W: u32 = 64;
const H: u32 = 48;

fn config() -> Config {
    let mut c = FileConfig::default();
    c.limits.max_width = 2000;
    c.limits.max_height = 2000;
    c.limits.max_frame_pixels = 1_000_000;
    c.limits.max_frame_bytes = 4 << 20;
    c.handshake_timeout_s = 0.5;
    c.sessions.push(SessionConfig {
        token: Some("s3cret".into()),
        ..SessionConfig::named("locked")
    });
    c.validate().expect("valid config")
}

fn pose() -> Pose {
    Pose::look_at(
        [0.0, 1.2, 2.6],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(W, H, 60.0),
    )
    .expect("pose")
}

fn header(sequence: u64) -> CameraFrameHeader {
    CameraFrameHeader {
        sequence,
        capture_time_us: 0,
        pose: pose(),
        format: PixelFormat::Rgba8,
        width: W,
        height: H,
        payload_len: W * H * 4,
    }
}

fn frame(sequence: u64) -> Vec<u8> {
    header(sequence).encode_message(&vec![40u8; (W * H * 4) as usize])
}

fn hello(name: &str) -> Hello {
    Hello::new("demo", name, KeyColor::new(0, 200, 60)).with_output(OutputFormat::Rgba8)
}

/// Reads events until an error message arrives; frames in between are fine.
async fn expect_error(client: &mut Client) -> mrdome_protocol::ErrorMessage {
    loop {
        let event = tokio::time::timeout(Duration::from_secs(10), client.next_event())
            .await
            .expect("an answer within 10 s")
            .expect("event");
        match event {
            ServerEvent::Message(ServerMessage::Error(e)) => return e,
            ServerEvent::Closed { code, reason } => panic!("closed {code:?} {reason}"),
            _ => {}
        }
    }
}

/// Waits until the good user has received more frames than `seen` (`received` counts them):
/// its stream is running.
async fn stream_advances(received: &mut watch::Receiver<u64>, seen: u64) -> u64 {
    let advanced = tokio::time::timeout(Duration::from_secs(10), received.wait_for(|n| *n > seen))
        .await
        .unwrap_or_else(|_| panic!("the good user's stream stalled at {seen}"))
        .map(|n| *n);
    advanced.expect("the good user's receiver runs")
}

/// Sends a ping and waits for its pong: the session is still alive and in order.
async fn still_alive(client: &mut Client, nonce: u64) {
    client
        .send(&ClientMessage::Ping { nonce })
        .await
        .expect("send ping");
    loop {
        let event = tokio::time::timeout(Duration::from_secs(10), client.next_event())
            .await
            .expect("pong within 10 s")
            .expect("event");
        match event {
            ServerEvent::Message(ServerMessage::Pong { nonce: n }) if n == nonce => return,
            ServerEvent::Message(ServerMessage::Error(e)) => panic!("unexpected error {e:?}"),
            ServerEvent::Closed { code, reason } => panic!("closed {code:?} {reason}"),
            _ => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_and_messages_get_their_codes_and_spare_other_users() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(config()).await;
    let url = server.ws_url();

    // A well-behaved user streams all along and counts the frames it gets back.
    let (good, _) = Client::connect(&url, hello("good"))
        .await
        .expect("good joins");
    let (mut good_tx, mut good_rx) = good.split();
    let (counter, mut received) = watch::channel(0u64);
    let receiver = tokio::spawn(async move {
        loop {
            match good_rx.next_event().await {
                Ok(ServerEvent::Frame(_)) => {
                    counter.send_modify(|n| *n += 1);
                }
                Ok(ServerEvent::Message(ServerMessage::Error(e))) => panic!("good user got {e:?}"),
                Ok(ServerEvent::Closed { .. }) | Err(_) => return,
                Ok(_) => {}
            }
        }
    });
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop_sender = Arc::clone(&stop);
    let sender = tokio::spawn(async move {
        // A camera at 25 frames a second.
        let mut camera = tokio::time::interval(Duration::from_millis(40));
        camera.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut seq = 0;
        while !stop_sender.load(Ordering::Relaxed) {
            camera.tick().await;
            seq += 1;
            good_tx
                .send_frame(&header(seq), &vec![40u8; (W * H * 4) as usize])
                .await
                .expect("send");
        }
        good_tx
    });

    // A key colour of its own: a session's key colours must differ.
    let bad_hello = Hello {
        key_color: KeyColor::new(210, 0, 190),
        ..hello("bad")
    };
    let (mut bad, _) = Client::connect(&url, bad_hello).await.expect("bad joins");
    let valid = frame(7);
    let with = |offset: usize, bytes: &[u8]| {
        let mut m = valid.clone();
        m[offset..offset + bytes.len()].copy_from_slice(bytes);
        m
    };
    let mut big = header(8);
    big.width = 1500;
    big.height = 1000;
    big.payload_len = 16;
    let mut jpeg = header(9);
    jpeg.format = PixelFormat::Jpeg;
    jpeg.payload_len = 64;
    let mut fisheye = header(10);
    // theta_d stops increasing at 47 degrees: no inverse over a 180-degree field of view.
    fisheye.pose.lens = mrdome_protocol::Lens::KannalaBrandt {
        fov_degrees: 180.0,
        k: [-0.5, 0.0, 0.0, 0.0],
    };
    let binary_cases: Vec<(&str, Vec<u8>, ErrorCode)> = vec![
        ("wrong magic", with(0, b"XXXX"), ErrorCode::BadHeader),
        ("truncated", valid[..5].to_vec(), ErrorCode::BadHeader),
        (
            "header version 2",
            with(4, &2u16.to_le_bytes()),
            ErrorCode::UnsupportedVersion,
        ),
        ("unknown pixel format", with(68, &[9]), ErrorCode::BadHeader),
        (
            "zero width",
            with(72, &0u32.to_le_bytes()),
            ErrorCode::BadDimensions,
        ),
        (
            "width over the limit",
            with(72, &3000u32.to_le_bytes()),
            ErrorCode::BadDimensions,
        ),
        (
            "too many pixels",
            big.encode_message(&[0u8; 16]),
            ErrorCode::FrameTooLarge,
        ),
        (
            "payload shorter than its length",
            valid[..valid.len() - 10].to_vec(),
            ErrorCode::PayloadMismatch,
        ),
        ("zero quaternion", with(36, &[0u8; 16]), ErrorCode::BadPose),
        (
            "NaN position",
            with(24, &f32::NAN.to_le_bytes()),
            ErrorCode::BadPose,
        ),
        (
            "negative focal length",
            with(52, &(-5.0f32).to_le_bytes()),
            ErrorCode::BadPose,
        ),
        (
            "undecodable JPEG",
            jpeg.encode_message(&[0xAB; 64]),
            ErrorCode::UndecodableImage,
        ),
        (
            "a fisheye lens with no inverse in its field of view",
            fisheye.encode_message(&vec![40u8; (W * H * 4) as usize]),
            ErrorCode::BadPose,
        ),
    ];
    let mut seen = stream_advances(&mut received, 0).await;
    for (i, (name, bytes, code)) in binary_cases.into_iter().enumerate() {
        bad.send_raw_binary(bytes).await.expect("send");
        let e = expect_error(&mut bad).await;
        assert_eq!(e.code, code, "{name}: {e:?}");
        assert!(
            !e.fatal,
            "{name}: errors after the handshake are recoverable"
        );
        still_alive(&mut bad, i as u64).await;
        seen = stream_advances(&mut received, seen).await;
    }
    let text_cases = [
        ("not JSON", "{not json", ErrorCode::BadMessage),
        (
            "unknown type",
            r#"{"type":"dance"}"#,
            ErrorCode::UnknownMessage,
        ),
        (
            "bad pose update",
            r#"{"type":"pose","capture_time_us":0,"pose":{"position":[0,0,0],"orientation":[0,0,0,0],"intrinsics":{"fx":100,"fy":100,"cx":32,"cy":24}}}"#,
            ErrorCode::BadPose,
        ),
        (
            "bad output",
            r#"{"type":"set_output","output":{"format":"jpeg","quality":0}}"#,
            ErrorCode::BadMessage,
        ),
        (
            "second hello",
            &ClientMessage::Hello(hello("again")).to_json(),
            ErrorCode::BadMessage,
        ),
    ];
    for (i, (name, text, code)) in text_cases.into_iter().enumerate() {
        bad.send_raw_text(text.to_owned()).await.expect("send");
        let e = expect_error(&mut bad).await;
        assert_eq!(e.code, code, "{name}: {e:?}");
        still_alive(&mut bad, 100 + i as u64).await;
        seen = stream_advances(&mut received, seen).await;
    }
    // After all that, the bad user's frames still render.
    bad.send_raw_binary(frame(50)).await.expect("send");
    loop {
        match bad.next_event().await.expect("event") {
            ServerEvent::Frame(f) => {
                assert_eq!(f.header.sequence, 50);
                break;
            }
            ServerEvent::Message(ServerMessage::Error(e)) => panic!("{e:?}"),
            ServerEvent::Closed { code, reason } => panic!("closed {code:?} {reason}"),
            _ => {}
        }
    }

    stream_advances(&mut received, seen).await;
    stop.store(true, Ordering::Relaxed);
    drop(sender.await.expect("sender"));
    bad.close().await.expect("close");
    server.stop().await.expect("clean stop");
    receiver.abort();
}

async fn refused(url: &str, hello: Hello) -> (ErrorCode, Option<u16>) {
    match Client::connect(url, hello).await {
        Err(ClientError::Refused {
            code, close_code, ..
        }) => (code, close_code),
        Err(other) => panic!("expected a refusal, got {other}"),
        Ok(_) => panic!("expected a refusal, the server welcomed"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handshake_refusals_have_codes_and_close_codes() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(config()).await;
    let url = server.ws_url();

    let mut h = hello("v3");
    h.protocol_version = mrdome_protocol::PROTOCOL_VERSION + 1;
    assert_eq!(
        refused(&url, h).await,
        (
            ErrorCode::UnsupportedVersion,
            Some(close::UNSUPPORTED_VERSION)
        )
    );

    let h = Hello::new("nowhere", "x", KeyColor::new(0, 200, 60));
    assert_eq!(
        refused(&url, h).await,
        (ErrorCode::UnknownSession, Some(close::UNKNOWN_SESSION))
    );

    let h = Hello::new("locked", "x", KeyColor::new(0, 200, 60)).with_token("wrong");
    assert_eq!(
        refused(&url, h).await,
        (ErrorCode::Unauthorized, Some(close::UNAUTHORIZED))
    );
    let h = Hello::new("locked", "x", KeyColor::new(0, 200, 60)).with_token("s3cret");
    let (ok, _) = Client::connect(&url, h)
        .await
        .expect("the right token is let in");
    ok.close().await.expect("close");

    let h = Hello::new("demo", "", KeyColor::new(0, 200, 60));
    assert_eq!(refused(&url, h).await.0, ErrorCode::BadHandshake);

    // Raw sockets for what the client library would never send.
    let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .expect("connect");
    ws.send(Message::Binary(frame(1).into()))
        .await
        .expect("send");
    assert_fatal(&mut ws, ErrorCode::HandshakeRequired, close::BAD_REQUEST).await;

    let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .expect("connect");
    ws.send(Message::Text("{\"type\":\"hello\"".into()))
        .await
        .expect("send");
    assert_fatal(&mut ws, ErrorCode::BadMessage, close::BAD_REQUEST).await;

    let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .expect("connect");
    assert_fatal(
        &mut ws,
        ErrorCode::HandshakeTimeout,
        close::HANDSHAKE_TIMEOUT,
    )
    .await;

    server.stop().await.expect("clean stop");
}

/// The close the server sends next, skipping nothing else: no error message comes first.
async fn closed_with<S>(ws: &mut S) -> u16
where
    S: futures_util::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    let next = tokio::time::timeout(Duration::from_secs(10), ws.next())
        .await
        .expect("an answer");
    match next {
        Some(Ok(Message::Close(Some(frame)))) => u16::from(frame.code),
        other => panic!("expected a close, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_breaches_close_with_their_rfc_codes_and_pings_before_hello_are_answered() {
    use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
    use tokio_tungstenite::tungstenite::protocol::frame::Frame;
    use tokio_tungstenite::tungstenite::protocol::frame::coding::{Data, OpCode};
    mrdome_tests::skip_without_gpu!();
    let config = config();
    let limit = config.limits.max_camera_message_bytes();
    let server = start_server(config).await;
    let url = server.ws_url();
    let unlimited = WebSocketConfig::default()
        .max_message_size(None)
        .max_frame_size(None);

    // A WebSocket ping before the hello is answered, and the hello after it welcomed.
    let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .expect("connect");
    ws.send(Message::Ping(b"early"[..].into()))
        .await
        .expect("send");
    let pong = tokio::time::timeout(Duration::from_secs(10), ws.next()).await;
    assert!(
        matches!(&pong, Ok(Some(Ok(Message::Pong(p)))) if &p[..] == b"early"),
        "{pong:?}"
    );
    ws.send(Message::Text(
        ClientMessage::Hello(hello("pinger")).to_json().into(),
    ))
    .await
    .expect("send");
    let welcome = tokio::time::timeout(Duration::from_secs(10), ws.next()).await;
    let Ok(Some(Ok(Message::Text(text)))) = welcome else {
        panic!("expected a welcome, got {welcome:?}")
    };
    assert!(matches!(
        ServerMessage::from_json(text.as_str()),
        Ok(ServerMessage::Welcome(_))
    ));

    // One byte over the WebSocket limit, after the hello: 1009, not a reset.
    let (ws, _) =
        tokio_tungstenite::connect_async_with_config(url.as_str(), Some(unlimited), false)
            .await
            .expect("connect");
    let (mut tx, mut rx) = ws.split();
    // Its own key colour: the first user is still in the session.
    let big = Hello::new("demo", "big", KeyColor::new(210, 0, 190));
    tx.send(Message::Text(ClientMessage::Hello(big).to_json().into()))
        .await
        .expect("send");
    let welcome = tokio::time::timeout(Duration::from_secs(10), rx.next()).await;
    let Ok(Some(Ok(Message::Text(text)))) = welcome else {
        panic!("expected a welcome, got {welcome:?}")
    };
    assert!(text.contains("welcome"), "{text}");
    let sending = tokio::spawn(async move {
        // The server may stop reading before the whole message is written.
        drop(tx.send(Message::Binary(vec![0u8; limit + 1].into())).await);
        tx
    });
    assert_eq!(closed_with(&mut rx).await, close::MESSAGE_TOO_BIG);
    drop(sending.await);

    // Text that is not UTF-8, before the hello: 1007.
    let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .expect("connect");
    let bad = Frame::message(vec![b'{', 0xff, 0xfe, b'}'], OpCode::Data(Data::Text), true);
    ws.send(Message::Frame(bad)).await.expect("send");
    assert_eq!(closed_with(&mut ws).await, close::INVALID_PAYLOAD);

    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_are_capped_per_address_timed_for_headers_rate_limited_and_origin_checked() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    mrdome_tests::skip_without_gpu!();
    let mut file = FileConfig::default();
    file.connections.max_per_ip = 3;
    file.connections.header_read_timeout_s = 0.5;
    file.connections.max_handshakes_per_s = 2.0;
    file.connections.allowed_origins = vec!["https://dome.example.org".into()];
    let server = start_server(file.validate().expect("valid")).await;
    let url = server.ws_url();
    let refused = |reason: &str| {
        let metrics = server.state.metrics.render();
        let line = format!("mrdome_connections_refused_total{{reason=\"{reason}\"}} ");
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(line.as_str()))
            .and_then(|n| n.parse::<u64>().ok())
            .unwrap_or_else(|| panic!("no {line} in {metrics}"))
    };
    // Whether the server closes `stream` within `within` without answering.
    async fn closed_within(stream: &mut tokio::net::TcpStream, within: Duration) -> bool {
        let mut byte = [0u8; 1];
        matches!(
            tokio::time::timeout(within, stream.read(&mut byte)).await,
            Ok(Ok(0) | Err(_))
        )
    }

    // Three idle connections from one address are held; a fourth is closed as accepted.
    let mut idle = Vec::new();
    for _ in 0..3 {
        idle.push(
            tokio::net::TcpStream::connect(server.addr)
                .await
                .expect("connect"),
        );
    }
    let mut fourth = tokio::net::TcpStream::connect(server.addr)
        .await
        .expect("the kernel accepts it");
    assert!(closed_within(&mut fourth, Duration::from_secs(5)).await);
    assert_eq!(refused("per_ip"), 1);
    // None of the three sends its headers: each is closed after the header timeout, which
    // frees the address's slots.
    for stream in &mut idle {
        assert!(closed_within(stream, Duration::from_secs(5)).await);
    }
    let mut late = tokio::net::TcpStream::connect(server.addr)
        .await
        .expect("connect");
    late.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .expect("write");
    let mut answer = String::new();
    late.read_to_string(&mut answer).await.expect("read");
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");

    // A browser from an origin not allowed gets 403; from the allowed one it joins.
    let from = |origin: &str| {
        let mut request = url.as_str().into_client_request().expect("a request");
        request
            .headers_mut()
            .insert("origin", origin.parse().expect("a header value"));
        request
    };
    let denied = tokio_tungstenite::connect_async(from("https://elsewhere.example")).await;
    match denied {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            assert_eq!(response.status(), 403);
        }
        other => panic!("expected 403, got {other:?}"),
    }
    assert_eq!(refused("origin"), 1);
    let (ws, _) = tokio_tungstenite::connect_async(from("https://dome.example.org"))
        .await
        .expect("the allowed origin connects");
    drop(ws);

    // Handshakes past the rate (2 a second, 4 at once) are answered 503 with Retry-After.
    let mut answers = Vec::new();
    for _ in 0..6 {
        answers.push(match tokio_tungstenite::connect_async(url.as_str()).await {
            Ok(_) => 101,
            Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
                assert_eq!(
                    response.headers().get("retry-after").map(|v| v.as_bytes()),
                    Some(&b"1"[..])
                );
                response.status().as_u16()
            }
            Err(other) => panic!("{other}"),
        });
    }
    assert!(answers.contains(&503), "{answers:?}");
    assert!(refused("handshake_rate") >= 1);
    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_reads_nothing_is_closed_with_4412_while_another_keeps_its_frames() {
    mrdome_tests::skip_without_gpu!();
    let mut file = FileConfig::default();
    file.connections.slow_client_close_s = 2.0;
    file.connections.send_buffer_bytes = 64 * 1024;
    let server = start_server(file.validate().expect("valid")).await;
    let url = server.ws_url();
    // 320x240 RGBA frames back, 300 KiB each: a socket that is not read fills at once.
    let (w, h) = (320, 240);
    let pose = Pose::look_at(
        [0.0, 1.2, 2.6],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(w, h, 60.0),
    )
    .expect("pose");
    let video = vec![40u8; (w * h * 4) as usize];
    let raw = |sequence: u64| mrdome_tests::rgba_header(sequence, pose, (w, h));
    let slow_hello =
        Hello::new("demo", "slow", KeyColor::new(210, 0, 190)).with_output(OutputFormat::Rgba8);
    let (ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .expect("connect");
    let (mut slow_tx, mut slow_rx) = ws.split();
    slow_tx
        .send(Message::Text(
            ClientMessage::Hello(slow_hello).to_json().into(),
        ))
        .await
        .expect("hello");
    let welcome = tokio::time::timeout(Duration::from_secs(10), slow_rx.next()).await;
    assert!(
        matches!(welcome, Ok(Some(Ok(Message::Text(_))))),
        "{welcome:?}"
    );
    let mut good = Client::connect(&url, hello("good")).await.expect("join").0;

    // Both send 10 frames a second; only the good one reads.
    let started = SystemClock.now();
    let mut good_frames = 0u32;
    let mut sequence = 0;
    while server
        .state
        .metrics
        .refused_count(mrdome_server::metrics::Refusal::SlowClient)
        == 0
    {
        assert!(
            SystemClock.now() < started + Duration::from_secs(30),
            "the slow peer was never closed"
        );
        sequence += 1;
        let frame = raw(sequence).encode_message(&video);
        // The slow peer's socket may stop taking frames too; it may fall behind on its side.
        drop(
            tokio::time::timeout(
                Duration::from_millis(20),
                slow_tx.send(Message::Binary(frame.into())),
            )
            .await,
        );
        good.send_frame(&raw(sequence), &video).await.expect("send");
        loop {
            match tokio::time::timeout(Duration::from_secs(10), good.next_event())
                .await
                .expect("an answer within 10 s")
                .expect("event")
            {
                ServerEvent::Frame(f) if f.header.sequence == sequence => break,
                ServerEvent::Frame(_) => {}
                other => panic!("the good user got {other:?}"),
            }
        }
        good_frames += 1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let closed_after = SystemClock.since(started);
    assert!(closed_after >= Duration::from_secs(2), "{closed_after:?}");
    // Reading now, the slow peer finds at most what its socket held, then the close.
    let close = loop {
        match tokio::time::timeout(Duration::from_secs(10), slow_rx.next())
            .await
            .expect("the rest of its stream")
        {
            Some(Ok(Message::Close(Some(frame)))) => break u16::from(frame.code),
            Some(Ok(_)) => {}
            other => panic!("expected the close, got {other:?}"),
        }
    };
    assert_eq!(close, close::TOO_SLOW);
    assert!(
        server
            .state
            .metrics
            .dropped_count(mrdome_server::metrics::DropReason::Backlog)
            > 0
    );
    // The good user got every frame it asked for and is still served.
    assert_eq!(u64::from(good_frames), sequence);
    still_alive(&mut good, 9).await;
    server.stop().await.expect("clean stop");
}

async fn assert_fatal<S>(ws: &mut S, code: ErrorCode, close_code: u16)
where
    S: futures_util::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    let first = tokio::time::timeout(Duration::from_secs(10), ws.next())
        .await
        .expect("answer");
    let Some(Ok(Message::Text(text))) = first else {
        panic!("expected an error message, got {first:?}")
    };
    let Ok(ServerMessage::Error(e)) = ServerMessage::from_json(text.as_str()) else {
        panic!("expected an error, got {text}")
    };
    assert_eq!(e.code, code, "{e:?}");
    assert!(e.fatal);
    let next = tokio::time::timeout(Duration::from_secs(10), ws.next())
        .await
        .expect("close");
    match next {
        Some(Ok(Message::Close(Some(frame)))) => assert_eq!(u16::from(frame.code), close_code),
        other => panic!("expected close {close_code}, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_server_refuses_the_next_user() {
    mrdome_tests::skip_without_gpu!();
    let c = FileConfig {
        max_users: 1,
        ..FileConfig::default()
    };
    let server = start_server(c.validate().expect("valid")).await;
    let (first, _) = Client::connect(&server.ws_url(), hello("first"))
        .await
        .expect("first joins");
    assert_eq!(
        refused(&server.ws_url(), hello("second")).await,
        (ErrorCode::ServerFull, Some(close::SERVER_FULL))
    );
    first.close().await.expect("close");
    // The slot frees when the first user's session has ended.
    let freed = tokio::time::timeout(Duration::from_secs(10), server.state.user_permits.acquire())
        .await
        .expect("the first user's slot frees")
        .expect("the semaphore is open");
    drop(freed);
    let (third, _) = Client::connect(&server.ws_url(), hello("third"))
        .await
        .expect("a freed slot admits the next user");
    third.close().await.expect("close");
    server.stop().await.expect("clean stop");
}

/// Frame `sequence` of `size`, RGBA8, filmed from the test's pose scaled to that size.
fn sized_frame(sequence: u64, (width, height): (u32, u32)) -> (CameraFrameHeader, Vec<u8>) {
    let header = CameraFrameHeader {
        width,
        height,
        payload_len: width * height * 4,
        pose: Pose {
            intrinsics: Intrinsics::from_vertical_fov(width, height, 60.0),
            ..pose()
        },
        ..header(sequence)
    };
    (header, vec![40u8; (width * height * 4) as usize])
}

/// Sends frame `sequence` of `size` and waits for its answer: the rendered frame's size, or
/// the error.
async fn answer(
    client: &mut Client,
    sequence: u64,
    size: (u32, u32),
) -> Result<(u32, u32), mrdome_protocol::ErrorMessage> {
    let (header, video) = sized_frame(sequence, size);
    client.send_frame(&header, &video).await.expect("sends");
    loop {
        let event = tokio::time::timeout(Duration::from_secs(20), client.next_event())
            .await
            .expect("an answer within 20 s")
            .expect("event");
        match event {
            ServerEvent::Frame(f) if f.header.sequence == sequence => {
                return Ok((f.header.width, f.header.height));
            }
            ServerEvent::Message(ServerMessage::Error(e)) if e.sequence == Some(sequence) => {
                return Err(e);
            }
            ServerEvent::Closed { code, reason } => panic!("closed {code:?} {reason}"),
            _ => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frame_targets_over_the_gpu_budget_are_refused_before_they_are_made() {
    mrdome_tests::skip_without_gpu!();
    let mut config = config();
    // 640x480 targets of the demo scene take about 16 MiB, 320x240 about 4.1 MiB (with the
    // targets that carry phantoms' and people's virtual light).
    config.render.user_target_bytes = 6 << 20;
    config.render.target_bytes = 7 << 20;
    let server = start_server(config).await;
    let gauge = || server.state.metrics.gpu_target_bytes();
    let (mut a, _) = Client::connect(&server.ws_url(), hello("a"))
        .await
        .expect("joins");

    // Over a user's budget: refused, says how much and what would fit, and nothing is held.
    let refused = answer(&mut a, 1, (640, 480))
        .await
        .expect_err("over the user's budget");
    assert_eq!(refused.code, ErrorCode::FrameTooLarge);
    assert!(!refused.fatal);
    assert!(
        refused.message.contains("a user may have 6 MiB") && refused.message.contains("pixels"),
        "{}",
        refused.message
    );
    assert_eq!(gauge(), 0);
    // A size within it is drawn, and counted.
    assert_eq!(
        answer(&mut a, 2, (320, 240)).await.expect("drawn"),
        (320, 240)
    );
    let held = gauge();
    assert!((3 << 20..6 << 20).contains(&held), "{held} bytes held");

    // A second user's would take everyone's over 5 MiB: refused while the first holds theirs.
    let other = Hello {
        key_color: KeyColor::new(210, 0, 190),
        ..hello("b")
    };
    let (mut b, _) = Client::connect(&server.ws_url(), other)
        .await
        .expect("joins");
    let refused = answer(&mut b, 1, (320, 240))
        .await
        .expect_err("over everyone's budget");
    assert_eq!(refused.code, ErrorCode::FrameTooLarge);
    assert!(refused.message.contains("in use"), "{}", refused.message);
    assert_eq!(gauge(), held);

    // The first user leaves: their targets are freed, and the second's frame is drawn.
    a.send(&ClientMessage::Bye {}).await.expect("bye");
    drop(a);
    let deadline = SystemClock.now() + Duration::from_secs(10);
    while gauge() != 0 {
        assert!(
            SystemClock.now() < deadline,
            "the first user's targets were not freed"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(
        answer(&mut b, 2, (320, 240)).await.expect("drawn"),
        (320, 240)
    );
    assert_eq!(gauge(), held);
}
