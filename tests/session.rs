//! Session behaviour beyond frames: control messages, HTTP endpoints, the load generator and
//! its scripts, and graceful shutdown.

use std::time::Duration;

use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
use mrdome_model::codec::JpegCodec;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{
    CameraFrameHeader, ClientMessage, Hello, Intrinsics, KeyColor, OutputFormat, PixelFormat, Pose,
    ServerMessage, close,
};
use mrdome_server::config::{Config, DecodeAhead, FileConfig};
use mrdome_tests::{http_get, repo_root, start_server};

const W: u32 = 96;
const H: u32 = 64;

fn header(sequence: u64) -> CameraFrameHeader {
    let pose = Pose::look_at(
        [0.0, 1.2, 2.6],
        [0.0, 0.35, 0.0],
        Intrinsics::from_vertical_fov(W, H, 60.0),
    )
    .expect("pose");
    CameraFrameHeader {
        sequence,
        // 30 frames a second by the client's clock, so that smoothing weighs frames alike in every run.
        capture_time_us: 1234 + sequence * 33_333,
        pose,
        format: PixelFormat::Rgba8,
        width: W,
        height: H,
        payload_len: W * H * 4,
    }
}

async fn next_frame(client: &mut Client) -> mrdome_protocol::OwnedRenderedFrame {
    loop {
        let event = tokio::time::timeout(Duration::from_secs(10), client.next_event())
            .await
            .expect("a frame within 10 s")
            .expect("event");
        match event {
            ServerEvent::Frame(f) => return f,
            ServerEvent::Message(ServerMessage::Error(e)) => panic!("{e:?}"),
            ServerEvent::Closed { code, reason } => panic!("closed {code:?} {reason}"),
            ServerEvent::Message(_) => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn output_format_switches_and_frames_carry_stage_times() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    let hello = Hello::new("demo", "viewer", KeyColor::new(0, 200, 60));
    let (mut client, welcome) = Client::connect(&server.ws_url(), hello)
        .await
        .expect("join");
    assert_eq!(welcome.output, OutputFormat::Jpeg { quality: 85 });
    let payload = vec![90u8; (W * H * 4) as usize];

    client.send_frame(&header(1), &payload).await.expect("send");
    let f = next_frame(&mut client).await;
    assert_eq!(f.header.format, PixelFormat::Jpeg);
    assert_eq!(
        f.header.capture_time_us,
        1234 + 33_333,
        "capture time is echoed"
    );
    assert_eq!(f.header.stage_us.len(), mrdome_protocol::STAGES.len());
    assert!(f.payload.starts_with(&[0xFF, 0xD8]), "a JPEG");

    let raw = OutputFormat::Rgba8;
    client
        .send(&ClientMessage::SetOutput { output: raw })
        .await
        .expect("send");
    client
        .send(&ClientMessage::Pose {
            pose: header(0).pose,
            capture_time_us: 5,
        })
        .await
        .expect("send");
    client.send_frame(&header(2), &payload).await.expect("send");
    let f = next_frame(&mut client).await;
    assert_eq!(
        (f.header.sequence, f.header.format),
        (2, PixelFormat::Rgba8)
    );
    assert_eq!(f.payload.len(), payload.len());

    let (status, metrics) = http_get(&server, "/metrics").await;
    assert_eq!(status, 200);
    assert!(
        metrics.contains("mrdome_frames_received_total 2"),
        "{metrics}"
    );
    assert!(metrics.contains("mrdome_users_connected 1"), "{metrics}");
    assert!(
        metrics.contains("mrdome_stage_seconds_count{stage=\"render\"} 2"),
        "{metrics}"
    );
    client.close().await.expect("close");
    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_readiness() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    assert_eq!(http_get(&server, "/healthz").await.0, 200);
    let (status, body) = http_get(&server, "/readyz").await;
    assert_eq!(status, 200, "{body}");
    assert!(body.starts_with("ready"), "{body}");
    assert_eq!(http_get(&server, "/nope").await.0, 404);
    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_closes_every_session_with_going_away() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    let mut clients = Vec::new();
    for (i, key) in DEFAULT_PALETTE.iter().take(2).enumerate() {
        // Each its own key colour: a session's key colours must differ.
        let hello = Hello::new("demo", format!("u{i}"), *key);
        clients.push(
            Client::connect(&server.ws_url(), hello)
                .await
                .expect("join")
                .0,
        );
    }
    let stopping = tokio::spawn(server.stop());
    for mut c in clients {
        let code = loop {
            match tokio::time::timeout(Duration::from_secs(10), c.next_event())
                .await
                .expect("closed in time")
            {
                Ok(ServerEvent::Closed { code, .. }) => break code,
                Ok(_) => {}
                Err(err) => panic!("expected a close frame, got {err}"),
            }
        };
        assert_eq!(code, Some(close::GOING_AWAY));
    }
    stopping.await.expect("join").expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_generator_and_script_run_clean() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    let report = mrdome::load::run_simple(&server.ws_url(), 2, 1.5, 8.0, (160, 120)).await;
    assert!(report.total.errors.is_empty(), "{:?}", report.total.errors);
    assert_eq!(report.clients.len(), 2);
    for c in &report.clients {
        assert!(c.sent >= 8 && c.received >= 4, "{c:?}");
        assert!(c.latency_ms.p50 > 0.0);
    }
    let script = repo_root().join("tests/scripts/short.json");
    let report = mrdome::load::run_script(&server.ws_url(), script)
        .await
        .expect("script runs");
    assert!(report.total.errors.is_empty(), "{:?}", report.total.errors);
    assert_eq!(report.clients.len(), 2);
    assert!(
        report.clients.iter().all(|c| c.received > 0),
        "{:?}",
        report.clients
    );
    server.stop().await.expect("clean stop");
}

/// Three JPEG camera frames of one person in front of the cloth, rendered as RGBA8 by a server
/// that decodes them `ahead` (on a decode thread) or on the render thread.
async fn jpeg_frames(ahead: DecodeAhead) -> Vec<Vec<u8>> {
    let config = FileConfig {
        decode_ahead: ahead,
        ..FileConfig::default()
    };
    let server = start_server(config.validate().expect("valid")).await;
    assert_eq!(
        server.state.device().expect("serving").decode_ahead,
        ahead == DecodeAhead::On
    );
    let hello =
        Hello::new("demo", "viewer", KeyColor::new(0, 200, 60)).with_output(OutputFormat::Rgba8);
    let (mut client, _) = Client::connect(&server.ws_url(), hello)
        .await
        .expect("join");
    let mut codec = JpegCodec::new().expect("codec");
    let mut frames = Vec::new();
    for sequence in 0..3u32 {
        let rgba: Vec<u8> = (0..W * H)
            .flat_map(|i| {
                let person = (i % W).abs_diff(W / 2 + sequence * 4) < 10;
                if person {
                    [150, 112, 92, 255]
                } else {
                    [0, 200, 60, 255]
                }
            })
            .collect();
        let mut jpeg = Vec::new();
        codec
            .encode_rgba(&rgba, W, H, 90, &mut jpeg)
            .expect("encodes");
        let header = CameraFrameHeader {
            format: PixelFormat::Jpeg,
            payload_len: jpeg.len() as u32,
            ..header(u64::from(sequence))
        };
        client.send_frame(&header, &jpeg).await.expect("send");
        frames.push(next_frame(&mut client).await.payload.to_vec());
    }
    server.stop().await.expect("clean stop");
    frames
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_decoded_ahead_match_frames_decoded_on_the_render_thread() {
    mrdome_tests::skip_without_gpu!();
    let inline = jpeg_frames(DecodeAhead::Off).await;
    let ahead = jpeg_frames(DecodeAhead::On).await;
    assert_eq!(inline.len(), 3);
    for (i, (a, b)) in inline.iter().zip(&ahead).enumerate() {
        assert!(a == b, "frame {i}: decoding ahead changed the pixels");
    }
    assert!(inline[0] != inline[2], "the person moved between frames");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_edits_bench_times_acknowledged_edits_and_needs_the_operator() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(mrdome_tests::roles_config()).await;
    let mut args = mrdome::edits_bench::EditsBenchArgs {
        url: server.ws_url(),
        session: "demo".into(),
        token: mrdome_tests::OPERATOR_TOKEN.into(),
        count: 20,
        json: true,
    };
    let report = mrdome::edits_bench::run(&args)
        .await
        .expect("the bench runs");
    assert_eq!(report.edits, 20);
    assert!(
        report.p50_ms > 0.0 && report.p50_ms <= report.p99_ms && report.p99_ms <= report.max_ms
    );
    // The last edit is in the session's lights.
    let world = server.state.world("demo").expect("demo").clone();
    assert!(
        world
            .lights
            .current()
            .iter()
            .any(|l| l.id() == "bench-spot")
    );
    // A visitor cannot edit: the bench says so rather than time refusals.
    args.token = "not-the-operator".into();
    let err = mrdome::edits_bench::run(&args)
        .await
        .expect_err("a visitor");
    assert!(err.to_string().contains("operator"), "{err}");
    server.stop().await.expect("clean stop");
}
