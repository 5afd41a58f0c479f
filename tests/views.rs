//! Three users with different poses each receive the scene rendered from their own pose: the
//! bunny's projected bounds land where the f64 projection of its vertices puts them.

use mrdome_model::chroma_key::palette::DEFAULT_PALETTE;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{
    CameraFrameHeader, ClientMessage, ColorTransferUpdate, Hello, Intrinsics, OutputFormat,
    PixelFormat, Pose, ServerMessage,
};
use mrdome_server::config::Config;
use mrdome_tests::{changed_bbox, demo_scene, start_server};

const W: u32 = 320;
const H: u32 = 240;

/// Bounds of the bunny's vertices projected with the f64 reference projection.
fn projected_bounds(pose: &Pose) -> [f64; 4] {
    let scene = demo_scene();
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let bunny = &scene.meshes[0];
    for vertex in &bunny.vertices {
        let [u, v] = pose
            .project(bunny.to_world(vertex.position))
            .expect("bunny in front of the camera");
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    b
}

fn poses() -> Vec<Pose> {
    let centre = demo_scene().meshes[0]
        .world_bounds
        .centre()
        .map(|c| c as f32);
    let centred = Intrinsics::from_vertical_fov(W, H, 60.0);
    let off_centre = Intrinsics {
        fx: 250.0,
        fy: 260.0,
        cx: 140.0,
        cy: 105.0,
    };
    let narrow = Intrinsics {
        fx: 420.0,
        fy: 420.0,
        cx: 170.0,
        cy: 128.0,
    };
    vec![
        Pose::look_at([0.0, 1.2, 2.6], centre, centred).expect("pose"),
        Pose::look_at([2.4, 0.9, -1.0], centre, off_centre).expect("pose"),
        Pose::look_at([-1.8, 2.2, 1.9], centre, narrow).expect("pose"),
    ]
}

/// The demo scene's `backdrop_srgb`.
const BACKDROP: [u8; 4] = [0x3a, 0x3f, 0x4a, 255];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_users_each_receive_their_own_view() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    let poses = poses();
    let mut clients = Vec::new();
    for (i, key) in DEFAULT_PALETTE.iter().take(poses.len()).enumerate() {
        // Each its own key colour: a session's key colours must differ.
        let hello =
            Hello::new("demo", format!("viewer-{i}"), *key).with_output(OutputFormat::Rgba8);
        let (mut client, _welcome) = Client::connect(&server.ws_url(), hello)
            .await
            .expect("join");
        // Geometry only: colour transfer would move the bunny toward the camera frame.
        let off = ColorTransferUpdate {
            enabled: Some(false),
            ..Default::default()
        };
        client
            .send(&ClientMessage::SetColorTransfer(off))
            .await
            .expect("send");
        match client.next_event().await.expect("event") {
            ServerEvent::Message(ServerMessage::ColorTransfer { color_transfer, .. }) => {
                assert!(!color_transfer.enabled)
            }
            other => panic!("client {i}: expected the colour-transfer answer, got {other:?}"),
        }
        clients.push(client);
    }
    // The bare cloth in every camera, in that camera's key colour: keyed away, it shows the
    // virtual world (the bunny over the scene's backdrop).
    for (i, (client, pose)) in clients.iter_mut().zip(&poses).enumerate() {
        let [r, g, b] = DEFAULT_PALETTE[i].0;
        let cloth = [r, g, b, 255].repeat((W * H) as usize);
        let header = CameraFrameHeader {
            sequence: 100 + i as u64,
            capture_time_us: 0,
            pose: *pose,
            format: PixelFormat::Rgba8,
            width: W,
            height: H,
            payload_len: cloth.len() as u32,
        };
        client.send_frame(&header, &cloth).await.expect("send");
    }
    for (i, (client, pose)) in clients.iter_mut().zip(&poses).enumerate() {
        let frame = match client.next_event().await.expect("event") {
            ServerEvent::Frame(f) => f,
            ServerEvent::Message(m) => panic!("client {i}: unexpected message {m:?}"),
            ServerEvent::Closed { code, reason } => panic!("client {i}: closed {code:?} {reason}"),
        };
        assert_eq!(
            frame.header.sequence,
            100 + i as u64,
            "answers its own frame"
        );
        assert_eq!((frame.header.width, frame.header.height), (W, H));
        assert_eq!(frame.payload.len(), (W * H * 4) as usize);
        let [x0, y0, x1, y1] = changed_bbox(&frame.payload, W, BACKDROP)
            .unwrap_or_else(|| panic!("client {i}: the bunny is not in view"));
        // Covered pixels are those whose centre (x + 0.5) is inside the silhouette.
        let got = [
            (f64::from(x0) + f64::from(x1) + 1.0) / 2.0,
            (f64::from(y0) + f64::from(y1) + 1.0) / 2.0,
        ];
        let b = projected_bounds(pose);
        let want = [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0];
        assert!(
            (got[0] - want[0]).abs() <= 2.0 && (got[1] - want[1]).abs() <= 2.0,
            "client {i}: rendered centre {got:?}, projected centre {want:?} (bounds {b:?})"
        );
    }
    for client in clients {
        client.close().await.expect("close");
    }
    server.stop().await.expect("clean stop");
}
