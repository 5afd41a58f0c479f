//! Two people in one dome, each with their own key colour: each receives frames where their
//! own cloth is replaced by the virtual world and the other person is kept; a virtual box
//! between them hides the far person, and a box behind the other person is hidden by them.
//! Keying controls: a grey key is refused at the handshake, `set_key` changes the key and
//! refuses a grey one, `calibrate_key` finds the cloth's colour from a frame of bare cloth.

use std::sync::Arc;

use mrdome_model::imposter::Card;
use mrdome_model::scene::Scene;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{
    ClientMessage, ErrorCode, Hello, Intrinsics, KeyColor, KeyUpdate, Pose, ServerMessage,
};
use mrdome_server::config::Config;
use mrdome_tests::{
    handled, join, next_event, rendered, repo_root, rgba_header, start_server, start_server_with,
};

const W: u32 = 640;
const H: u32 = 480;
const ANN_KEY: [u8; 3] = [0, 200, 60];
const BOB_KEY: [u8; 3] = [210, 0, 190];
/// Both people's clothes and skin, as their cameras see each other.
const PERSON: [u8; 3] = [150, 112, 92];
const BACKDROP: [u8; 3] = [0x3a, 0x3f, 0x4a];
/// Two points of one face of a box differ by this much at most: the cube's normals are
/// smoothed over its corners, so its faces are not quite flat-shaded.
const BOX_SHADING: u8 = 8;

/// Ann and Bob face each other across the dome; a small box floats between them, left of the
/// line between their eyes, and a wide one stands behind Bob.
fn scene() -> Arc<Scene> {
    let json = r##"{
        "name": "two people",
        "backdrop_srgb": "#3a3f4a",
        "ambient": [0.2, 0.2, 0.2],
        "light": {"kind": "directional", "direction": [0.0, 0.0, -1.0],
                  "color": [1.0, 1.0, 1.0], "intensity": 2.0},
        "meshes": [
            {"id": "near", "obj": "cube.obj", "albedo": [0.1, 0.3, 0.9],
             "translation": [-0.15, 1.3, 0.0], "scale": 0.2},
            {"id": "far", "obj": "cube.obj", "albedo": [0.9, 0.8, 0.1],
             "translation": [0.2, 1.0, -3.0], "scale": [0.8, 0.8, 0.3]}
        ],
        "color_transfer": {"enabled": false}
    }"##;
    Arc::new(Scene::from_json_str(json, &repo_root().join("scenes")).expect("scene"))
}

fn ann_pose() -> Pose {
    let k = Intrinsics::from_vertical_fov(W, H, 60.0);
    Pose::look_at([0.0, 1.6, 1.5], [0.0, 1.2, -1.5], k).expect("pose")
}

fn bob_pose() -> Pose {
    let k = Intrinsics::from_vertical_fov(W, H, 60.0);
    Pose::look_at([0.0, 1.6, -1.5], [0.0, 1.2, 1.5], k).expect("pose")
}

fn eyes(pose: &Pose) -> [f64; 3] {
    pose.position.map(f64::from)
}

/// The other person's body in `camera`'s image: the middle of their card (the part a person
/// fills), as a pixel rectangle [x0, y0, x1, y1).
fn person_rect(camera: &Pose, person: &Pose) -> [u32; 4] {
    let card = Card::facing(eyes(person), 0.0, eyes(camera));
    let corners = [(0.15, 0.02), (0.85, 0.02), (0.15, 0.98), (0.85, 0.98)]
        .map(|(u, v)| camera.project(card.point(u, v)).expect("in front"));
    let xs = corners.map(|c| c[0]);
    let ys = corners.map(|c| c[1]);
    let lo = |v: [f64; 4]| v.iter().copied().fold(f64::INFINITY, f64::min).round() as u32;
    let hi = |v: [f64; 4]| v.iter().copied().fold(0.0, f64::max).round() as u32;
    [lo(xs), lo(ys), hi(xs).min(W), hi(ys).min(H)]
}

/// What `camera` sees: its own cloth everywhere, the other person in their rectangle.
fn camera_frame(key: [u8; 3], rect: [u32; 4]) -> Vec<u8> {
    (0..W * H)
        .flat_map(|i| {
            let (x, y) = (i % W, i / W);
            let inside = x >= rect[0] && x < rect[2] && y >= rect[1] && y < rect[3];
            let [r, g, b] = if inside { PERSON } else { key };
            [r, g, b, 255]
        })
        .collect()
}

fn pixel(rgba: &[u8], [x, y]: [f64; 2]) -> [u8; 3] {
    let i = (y as usize * W as usize + x as usize) * 4;
    [rgba[i], rgba[i + 1], rgba[i + 2]]
}

fn near(a: [u8; 3], b: [u8; 3], tolerance: u8) -> bool {
    a.iter().zip(&b).all(|(x, y)| x.abs_diff(*y) <= tolerance)
}

fn inside(rect: [u32; 4], [x, y]: [f64; 2]) -> bool {
    x >= f64::from(rect[0]) + 2.0
        && x < f64::from(rect[2]) - 2.0
        && y >= f64::from(rect[1]) + 2.0
        && y < f64::from(rect[3]) - 2.0
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_person_keeps_the_other_and_depth_orders_them_against_virtual_boxes() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server_with(Config::default(), scene()).await;
    let (ann_pose, bob_pose) = (ann_pose(), bob_pose());
    let mut ann = join(&server, "ann", ANN_KEY).await;
    let mut bob = join(&server, "bob", BOB_KEY).await;
    // Both poses are tracked before either frame is rendered.
    for (nonce, client, pose) in [(1, &mut ann, ann_pose), (2, &mut bob, bob_pose)] {
        client
            .send(&ClientMessage::Pose {
                pose,
                capture_time_us: 0,
            })
            .await
            .expect("pose");
        handled(client, nonce).await;
    }
    assert_eq!(server.state.poses().len(), 2);

    let bob_in_ann = person_rect(&ann_pose, &bob_pose);
    let ann_in_bob = person_rect(&bob_pose, &ann_pose);
    let ann_video = camera_frame(ANN_KEY, bob_in_ann);
    let bob_video = camera_frame(BOB_KEY, ann_in_bob);
    // Twice: the second frame also draws the silhouette captured by the first.
    for round in 0..2u64 {
        let ann_out = rendered(&mut ann, 1 + round, ann_pose, (W, H), &ann_video).await;
        let bob_out = rendered(&mut bob, 1 + round, bob_pose, (W, H), &bob_video).await;

        // Own cloth replaced: no key colour comes back, the backdrop shows in the corners.
        for (out, key, who) in [(&ann_out, ANN_KEY, "ann"), (&bob_out, BOB_KEY, "bob")] {
            assert!(
                near(pixel(out, [2.0, 2.0]), BACKDROP, 1),
                "{who}: cloth -> backdrop"
            );
            let keyed_left = out
                .chunks_exact(4)
                .filter(|p| near([p[0], p[1], p[2]], key, 40))
                .count();
            assert_eq!(keyed_left, 0, "{who}: no cloth colour left");
        }

        // Ann's view. Points on the near box's front face (z = 0.1), one over the cloth and
        // one over Bob; on Bob where only the far box is behind him; on the far box's front
        // face (z = -2.85) over the cloth.
        let project = |p: [f64; 3]| ann_pose.project(p).expect("in front of Ann");
        let near_over_cloth = project([-0.24, 1.3, 0.1]);
        let near_over_bob = project([-0.07, 1.3, 0.1]);
        let bob_over_far = project([0.1, 1.0, -1.5]);
        let far_over_cloth = project([0.55, 1.0, -2.85]);
        assert!(!inside(bob_in_ann, near_over_cloth) && inside(bob_in_ann, near_over_bob));
        assert!(inside(bob_in_ann, bob_over_far) && !inside(bob_in_ann, far_over_cloth));
        let box_colour = pixel(&ann_out, near_over_cloth);
        assert!(!near(box_colour, BACKDROP, 10) && !near(box_colour, PERSON, 10));
        assert!(
            near(pixel(&ann_out, near_over_bob), box_colour, BOX_SHADING),
            "round {round}: the near box hides Bob: {:?} vs {box_colour:?}",
            pixel(&ann_out, near_over_bob)
        );
        let far_colour = pixel(&ann_out, far_over_cloth);
        assert!(!near(far_colour, BACKDROP, 10) && !near(far_colour, PERSON, 10));
        assert!(
            near(pixel(&ann_out, bob_over_far), PERSON, 2),
            "round {round}: Bob hides the far box: {:?}",
            pixel(&ann_out, bob_over_far)
        );

        // Bob's view: the near box (its back face, z = -0.1) hides Ann where it is in front
        // of her, and Ann is kept elsewhere.
        let project = |p: [f64; 3]| bob_pose.project(p).expect("in front of Bob");
        let box_over_cloth = project([-0.24, 1.3, -0.1]);
        let box_over_ann = project([-0.07, 1.3, -0.1]);
        let ann_only = project([0.1, 1.0, 1.5]);
        assert!(!inside(ann_in_bob, box_over_cloth) && inside(ann_in_bob, box_over_ann));
        assert!(inside(ann_in_bob, ann_only));
        let box_colour = pixel(&bob_out, box_over_cloth);
        assert!(!near(box_colour, BACKDROP, 10) && !near(box_colour, PERSON, 10));
        assert!(
            near(pixel(&bob_out, box_over_ann), box_colour, BOX_SHADING),
            "round {round}: the near box hides Ann from Bob"
        );
        assert!(near(pixel(&bob_out, ann_only), PERSON, 2), "Bob sees Ann");
    }
    server.stop().await.expect("clean stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grey_keys_are_refused_and_calibration_finds_the_cloth() {
    mrdome_tests::skip_without_gpu!();
    let server = start_server(Config::default()).await;
    // A grey key cannot be keyed: refused in the handshake with the reason.
    let hello = Hello::new("demo", "grey", KeyColor::new(128, 128, 128));
    match Client::connect(&server.ws_url(), hello).await {
        Err(mrdome_protocol::ClientError::Refused { code, message, .. }) => {
            assert_eq!(code, ErrorCode::BadHandshake);
            assert!(message.contains("chroma"), "{message}");
        }
        other => panic!("a grey key must be refused, got {other:?}"),
    }

    let mut ann = join(&server, "ann", ANN_KEY).await;
    // set_key with a grey colour: refused, nothing changes; with a real colour: answered.
    let grey = KeyUpdate {
        key_color: Some(KeyColor::new(200, 200, 200)),
        ..Default::default()
    };
    ann.send(&ClientMessage::SetKey(grey)).await.expect("send");
    match next_event(&mut ann).await {
        ServerEvent::Message(ServerMessage::Error(e)) => {
            assert_eq!(e.code, ErrorCode::BadMessage);
            assert!(!e.fatal);
        }
        other => panic!("expected bad_message, got {other:?}"),
    }
    let update = KeyUpdate {
        key_color: Some(KeyColor::new(30, 60, 220)),
        similarity: Some(0.3),
        ..Default::default()
    };
    ann.send(&ClientMessage::SetKey(update))
        .await
        .expect("send");
    match next_event(&mut ann).await {
        ServerEvent::Message(ServerMessage::Key { key }) => {
            assert_eq!(key.key_color, KeyColor::new(30, 60, 220));
            assert!((key.similarity - 0.3).abs() < 1e-6);
            assert!(!key.calibrated);
        }
        other => panic!("expected the key, got {other:?}"),
    }

    // Calibration from a frame of bare, unevenly lit green cloth.
    ann.send(&ClientMessage::CalibrateKey {})
        .await
        .expect("send");
    let cloth: Vec<u8> = (0..W * H)
        .flat_map(|i| {
            let shade = 0.75 + 0.25 * f64::from(i % W) / f64::from(W);
            let g = (200.0 * shade) as u8;
            let b = (60.0 * shade) as u8;
            [0, g, b, 255]
        })
        .collect();
    let pose = mrdome_tests::demo_scene().default_pose(W, H);
    ann.send_frame(&rgba_header(7, pose, (W, H)), &cloth)
        .await
        .expect("send");
    let mut calibrated = None;
    let mut frame = false;
    while calibrated.is_none() || !frame {
        match next_event(&mut ann).await {
            ServerEvent::Message(ServerMessage::Key { key }) => calibrated = Some(key),
            ServerEvent::Frame(_) => frame = true,
            other => panic!("unexpected {other:?}"),
        }
    }
    let key = calibrated.expect("calibrated");
    assert!(key.calibrated);
    let [r, g, b] = key.key_color.0;
    assert!(
        g > 120 && r < 30 && b < 80,
        "green cloth: {}",
        key.key_color
    );
    server.stop().await.expect("clean stop");
}

/// The dome output on the GPU: a display of a session with a dome receives the virtual world
/// seen from the dome's eye as a domemaster: the backdrop where nothing is, black outside the
/// image circle, and the far box where the f64 mapping says it is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_display_receives_the_dome_output_rendered_on_the_device() {
    mrdome_tests::skip_without_gpu!();
    use mrdome_model::codec::JpegCodec;
    use mrdome_protocol::fisheye::Domemaster;
    use mrdome_protocol::{PixelFormat, STAGES};
    use mrdome_server::config::{DomeConfig, FileConfig};

    const SIZE: u32 = 256;
    let eye = [0.0, 0.4, 0.0];
    let mut file = FileConfig::default();
    file.sessions[0].display_token = Some("wall".into());
    file.sessions[0].dome = Some(DomeConfig {
        size: SIZE,
        eye,
        ..DomeConfig::default()
    });
    let server = start_server_with(file.validate().expect("valid config"), scene()).await;
    let mut wall = mrdome_tests::join_as(&server, "wall", ANN_KEY, "wall").await;
    let master = Domemaster::new(SIZE, 180.0, 0.0).expect("a domemaster");
    let mut codec = JpegCodec::new().expect("a codec");
    let mut rgba = Vec::new();
    let mut last = 0;
    let mut took_ms = Vec::new();
    for _ in 0..3 {
        let frame = loop {
            match next_event(&mut wall).await {
                ServerEvent::Frame(frame) => break frame,
                ServerEvent::Message(_) => {}
                other => panic!("expected a dome frame, got {other:?}"),
            }
        };
        let header = frame.header;
        assert_eq!(header.format, PixelFormat::Jpeg);
        assert_eq!((header.width, header.height), (SIZE, SIZE));
        assert!(header.sequence > last);
        last = header.sequence;
        let stage = |name: &str| {
            let at = STAGES.iter().position(|s| *s == name).expect("a stage");
            f64::from(header.stage_us[at]) / 1000.0
        };
        took_ms.push(
            stage("queue")
                + stage("upload")
                + stage("render")
                + stage("readback")
                + stage("encode"),
        );
        codec
            .decode_rgba(&frame.payload, SIZE, SIZE, &mut rgba)
            .expect("a JPEG of the header's size");
    }
    let at = |[u, v]: [f64; 2]| {
        let i = (v as usize * SIZE as usize + u as usize) * 4;
        [rgba[i], rgba[i + 1], rgba[i + 2]]
    };
    assert!(
        near(at([1.0, 1.0]), [0, 0, 0], 8),
        "outside the circle: black"
    );
    let back = at([f64::from(SIZE) / 2.0, f64::from(SIZE) / 4.0]);
    assert!(
        near(back, BACKDROP, 8),
        "the backdrop behind and above: {back:?}"
    );
    // The far box's centre, seen from the eye.
    let dir = [0.2 - eye[0], 1.0 - eye[1], -3.0 - eye[2]].map(f64::from);
    let boxed = at(master.pixel(dir).expect("on the dome"));
    assert!(
        boxed[0] > boxed[2].saturating_add(40) && boxed[1] > boxed[2].saturating_add(20),
        "the yellow box: {boxed:?}"
    );
    eprintln!("dome frame {SIZE}x{SIZE}, faces and encode per frame: {took_ms:?} ms");
}

/// A museum's camera on the dome, with a 180-degree fisheye, streams into a session with a
/// dome: its frames are keyed and composited through its lens (the far box where the f64 lens
/// model puts it), and the dome's display shows that composite reprojected into the
/// domemaster.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fisheye_camera_on_the_dome_is_composited_through_its_lens_and_shown_on_the_dome() {
    mrdome_tests::skip_without_gpu!();
    use mrdome_model::codec::JpegCodec;
    use mrdome_protocol::Lens;
    use mrdome_protocol::fisheye::Domemaster;
    use mrdome_server::config::{DomeConfig, FileConfig};

    const SIZE: u32 = 256;
    const CAMERA: (u32, u32) = (320, 240);
    let eye = [0.0, 0.4, 0.0];
    let mut file = FileConfig::default();
    file.sessions[0].display_token = Some("wall".into());
    file.sessions[0].dome = Some(DomeConfig {
        size: SIZE,
        eye,
        ..DomeConfig::default()
    });
    let server = start_server_with(file.validate().expect("valid config"), scene()).await;
    let mut wall = mrdome_tests::join_as(&server, "wall", ANN_KEY, "wall").await;
    // At the dome's eye looking ahead (-z), the image circle as tall as the frame.
    let f = CAMERA.1 as f32 / 2.0 / std::f32::consts::FRAC_PI_2;
    let lens = Pose {
        position: eye,
        orientation: [0.0, 0.0, 0.0, 1.0],
        intrinsics: Intrinsics {
            fx: f,
            fy: f,
            cx: CAMERA.0 as f32 / 2.0,
            cy: CAMERA.1 as f32 / 2.0,
        },
        lens: Lens::Equidistant { fov_degrees: 180.0 },
    };
    // It films bare cloth, where the virtual world shows, and one real red thing up and to
    // the right.
    const RED: [u8; 3] = [200, 30, 30];
    let (red_x, red_y) = (220..250, 60..90);
    let mut camera = join(&server, "dome camera", ANN_KEY).await;
    let mut video =
        [ANN_KEY[0], ANN_KEY[1], ANN_KEY[2], 255].repeat((CAMERA.0 * CAMERA.1) as usize);
    for y in red_y.clone() {
        for x in red_x.clone() {
            let i = ((y * CAMERA.0 + x) * 4) as usize;
            video[i..i + 3].copy_from_slice(&RED);
        }
    }
    let mut out = Vec::new();
    for sequence in 1..=3 {
        out = rendered(&mut camera, sequence, lens, CAMERA, &video).await;
    }
    assert_eq!(out.len(), (CAMERA.0 * CAMERA.1 * 4) as usize);
    let far = [0.2, 1.0, -3.0];
    let at = |rgba: &[u8], width: u32, [x, y]: [f64; 2]| {
        let i = (y as usize * width as usize + x as usize) * 4;
        [rgba[i], rgba[i + 1], rgba[i + 2]]
    };
    let yellow = |px: [u8; 3]| px[0] > px[2].saturating_add(40) && px[1] > px[2].saturating_add(20);
    let through_lens = lens.project(far).expect("in the field of view");
    let boxed = at(&out, CAMERA.0, through_lens);
    assert!(
        yellow(boxed),
        "the far box through the lens at {through_lens:?}: {boxed:?}"
    );
    // Off to the side, 45 degrees away, the backdrop.
    let aside = lens
        .project([-3.0, 0.4, -3.0])
        .expect("in the field of view");
    let beside = at(&out, CAMERA.0, aside);
    assert!(near(beside, BACKDROP, 8), "{beside:?}");

    let real = at(&out, CAMERA.0, [235.5, 75.5]);
    assert!(near(real, RED, 2), "the real thing is kept: {real:?}");

    // The dome shows the camera's composite, reprojected while the camera streams: the real
    // red thing (which no cube face could show) and the box, where the domemaster puts them.
    let master = Domemaster::new(SIZE, 180.0, 0.0).expect("a domemaster");
    let mut codec = JpegCodec::new().expect("a codec");
    let mut rgba = Vec::new();
    let mut sequence = 3;
    let mut shown = false;
    for _ in 0..6 {
        sequence += 1;
        rendered(&mut camera, sequence, lens, CAMERA, &video).await;
        let frame = loop {
            match next_event(&mut wall).await {
                ServerEvent::Frame(frame) => break frame,
                ServerEvent::Message(_) => {}
                other => panic!("expected a dome frame, got {other:?}"),
            }
        };
        codec
            .decode_rgba(&frame.payload, SIZE, SIZE, &mut rgba)
            .expect("a JPEG of the dome's size");
        let e = eye.map(f64::from);
        let dir = [far[0] - e[0], far[1] - e[1], far[2] - e[2]];
        let red_ray = lens.pixel_ray([235.5, 75.5]).expect("in the image circle");
        let red = at(&rgba, SIZE, master.pixel(red_ray).expect("on the dome"));
        if yellow(at(&rgba, SIZE, master.pixel(dir).expect("on the dome"))) && near(red, RED, 12) {
            shown = true;
            break;
        }
    }
    assert!(shown, "the dome shows the camera's red thing and the box");
    server.stop().await.expect("clean stop");
}

/// `dome.mjpeg` over TCP as a player reads it: parts that are JPEGs of the dome's size; and a
/// reader that stops reading for 10 s costs a visitor streaming beside it none of its frames,
/// and then reads on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dome_mjpeg_plays_and_a_reader_that_stops_costs_the_others_nothing() {
    mrdome_tests::skip_without_gpu!();
    use std::time::Duration;

    use mrdome_model::codec::JpegCodec;
    use mrdome_server::config::{DomeConfig, FileConfig};
    use mrdome_server::mjpeg::next_part;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::time::Instant;

    const SIZE: u32 = 384;
    const SMALL: (u32, u32) = (160, 120);
    const FPS: f64 = 20.0;
    let mut file = FileConfig::default();
    file.sessions[0].display_token = Some("wall".into());
    file.sessions[0].dome = Some(DomeConfig {
        size: SIZE,
        eye: [0.0, 0.4, 0.0],
        fps: 10.0,
        ..DomeConfig::default()
    });
    let server = start_server_with(file.validate().expect("valid config"), scene()).await;

    // A reader with a small receive window, so that a stop in reading reaches the server.
    let socket = tokio::net::TcpSocket::new_v4().expect("a socket");
    socket
        .set_recv_buffer_size(16 * 1024)
        .expect("a small window");
    let mut reader = socket.connect(server.addr).await.expect("connects");
    let request = "GET /sessions/demo/dome.mjpeg?token=wall HTTP/1.0\r\n\r\n";
    reader.write_all(request.as_bytes()).await.expect("asks");
    let mut buffer = Vec::new();
    let head_end = loop {
        let mut chunk = [0u8; 4096];
        let n = reader.read(&mut chunk).await.expect("reads");
        assert!(n > 0, "the stream ended before its head");
        buffer.extend_from_slice(&chunk[..n]);
        if let Some(at) = buffer.windows(4).position(|w| w == b"\r\n\r\n") {
            break at + 4;
        }
    };
    let head = String::from_utf8_lossy(&buffer[..head_end]).into_owned();
    assert!(
        head.starts_with("HTTP/1.0 200") || head.starts_with("HTTP/1.1 200"),
        "{head}"
    );
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: multipart/x-mixed-replace; boundary=mrdome-dome-frame"),
        "{head}"
    );
    buffer.drain(..head_end);
    let mut codec = JpegCodec::new().expect("a codec");
    let mut rgba = Vec::new();
    async fn parts(
        reader: &mut tokio::net::TcpStream,
        buffer: &mut Vec<u8>,
        count: usize,
    ) -> Vec<Vec<u8>> {
        let mut jpegs = Vec::new();
        while jpegs.len() < count {
            if let Some(jpeg) = next_part(buffer).expect("a part of the stream") {
                jpegs.push(jpeg);
                continue;
            }
            let mut chunk = [0u8; 65536];
            let n = reader.read(&mut chunk).await.expect("reads");
            assert!(n > 0, "the stream ended");
            buffer.extend_from_slice(&chunk[..n]);
        }
        jpegs
    }
    for jpeg in parts(&mut reader, &mut buffer, 3).await {
        codec
            .decode_rgba(&jpeg, SIZE, SIZE, &mut rgba)
            .expect("a JPEG of the dome's size");
    }

    // A visitor streams beside it at up to `FPS`, one frame in flight: frames answered a
    // second over `seconds`.
    let mut ann = join(&server, "ann", ANN_KEY).await;
    let video = [ANN_KEY[0], ANN_KEY[1], ANN_KEY[2], 255].repeat((SMALL.0 * SMALL.1) as usize);
    let k = Intrinsics::from_vertical_fov(SMALL.0, SMALL.1, 60.0);
    let pose = Pose::look_at([0.0, 1.6, 1.5], [0.0, 1.2, -1.5], k).expect("pose");
    let mut sequence = 0;
    let mut stream_for = async |ann: &mut Client, seconds: f64| {
        let started = Instant::now();
        let mut answered = 0u32;
        while started.elapsed().as_secs_f64() < seconds {
            sequence += 1;
            rendered(ann, sequence, pose, SMALL, &video).await;
            answered += 1;
            // Within the session's frame rate limit.
            let next = started + Duration::from_secs_f64(f64::from(answered) / FPS);
            tokio::time::sleep_until(next).await;
        }
        f64::from(answered) / started.elapsed().as_secs_f64()
    };
    // Reading all the while, then not reading at all for 10 s.
    let (reading_fps, read) = {
        let reading = async {
            let mut read = 0;
            let until = Instant::now() + Duration::from_secs(10);
            while Instant::now() < until {
                let mut chunk = [0u8; 65536];
                match tokio::time::timeout(Duration::from_millis(200), reader.read(&mut chunk))
                    .await
                {
                    Ok(Ok(n)) if n > 0 => {
                        buffer.extend_from_slice(&chunk[..n]);
                        read += n;
                    }
                    Ok(other) => panic!("the stream ended: {other:?}"),
                    Err(_) => {}
                }
            }
            read
        };
        tokio::join!(stream_for(&mut ann, 10.0), reading)
    };
    let stalled_fps = stream_for(&mut ann, 10.0).await;
    eprintln!(
        "beside a reading MJPEG reader ({read} bytes in 10 s): {reading_fps:.1} fps; \
         beside one that stopped: {stalled_fps:.1} fps"
    );
    assert!(read > 0, "the reader read");
    assert!(
        stalled_fps >= 0.9 * reading_fps,
        "a stopped reader cost the visitor frames: {stalled_fps:.1} against {reading_fps:.1} fps"
    );
    // It reads on: what was queued for it, then new frames, each whole.
    buffer.clear();
    let mut resync = Vec::new();
    loop {
        let mut chunk = [0u8; 65536];
        let n = reader.read(&mut chunk).await.expect("reads");
        resync.extend_from_slice(&chunk[..n]);
        if let Some(at) = resync
            .windows(b"--mrdome-dome-frame\r\n".len())
            .position(|w| w == b"--mrdome-dome-frame\r\n")
        {
            buffer.extend_from_slice(&resync[at..]);
            break;
        }
    }
    for jpeg in parts(&mut reader, &mut buffer, 2).await {
        codec
            .decode_rgba(&jpeg, SIZE, SIZE, &mut rgba)
            .expect("a JPEG of the dome's size");
    }
    drop(reader);
    server.stop().await.expect("clean stop");
}

/// A UV sphere of `radius` about the origin, `rings` x `segments` quads, with its normals.
fn sphere_obj(radius: f64, rings: usize, segments: usize) -> String {
    use std::fmt::Write;
    let mut obj = String::from("# A UV sphere, for the dome tests' sky.\n");
    for i in 0..=rings {
        let theta = std::f64::consts::PI * i as f64 / rings as f64;
        for j in 0..=segments {
            let phi = std::f64::consts::TAU * j as f64 / segments as f64;
            let n = [
                theta.sin() * phi.cos(),
                theta.cos(),
                theta.sin() * phi.sin(),
            ];
            writeln!(
                obj,
                "v {} {} {}",
                radius * n[0],
                radius * n[1],
                radius * n[2]
            )
            .ok();
            writeln!(obj, "vn {} {} {}", n[0], n[1], n[2]).ok();
        }
    }
    let at = |i: usize, j: usize| i * (segments + 1) + j + 1;
    for i in 0..rings {
        for j in 0..segments {
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j));
            writeln!(obj, "f {a}//{a} {b}//{b} {c}//{c}").ok();
            writeln!(obj, "f {a}//{a} {c}//{c} {d}//{d}").ok();
        }
    }
    obj
}

/// The dome output on the device against the f64 ray-cast of the same dome: a sky sphere lit
/// into a smooth gradient, with a box in it. Within 2 levels on 99.5 % of the domemaster's
/// pixels, and, on the sky alone, no step over 1 level between neighbours on two cube faces;
/// at 200 degrees tilted (five faces about the axis) and 180 (four, an edge on the axis).
#[test]
fn the_domemaster_matches_the_f64_ray_cast_and_shows_no_seam_at_face_edges() {
    mrdome_tests::skip_without_gpu!();
    use mrdome_server::config::DomeConfig;

    let dir = std::env::temp_dir().join(format!("mrdome-dome-sky-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a directory");
    std::fs::write(dir.join("sky.obj"), sphere_obj(1.0, 48, 96)).expect("the sky");
    std::fs::copy(repo_root().join("scenes/cube.obj"), dir.join("cube.obj")).expect("the cube");
    let scene_with = |boxed: bool| {
        let boxes = if boxed {
            r#",{"id": "box", "obj": "cube.obj", "albedo": [0.8, 0.3, 0.2],
                 "translation": [0.6, 1.5, -2.0], "scale": 0.8}"#
        } else {
            ""
        };
        let json = format!(
            r#"{{"name": "sky", "ambient": [0.25, 0.25, 0.25],
                 "light": {{"kind": "directional", "direction": [0.3, -0.2, 1.0],
                            "color": [1.0, 0.95, 0.9], "intensity": 0.9}},
                 "meshes": [{{"id": "sky", "obj": "sky.obj", "albedo": [0.5, 0.6, 0.8],
                              "translation": [0.0, 1.0, 0.0], "scale": 8.0}}{boxes}],
                 "keying": {{"enabled": false}}, "color_transfer": {{"enabled": false}}}}"#
        );
        Scene::from_json_str(&json, &dir).expect("scene")
    };
    // Five faces about the axis (200 degrees, tilted), and four with an edge on it (180).
    for (fov_degrees, tilt_degrees) in [(200.0, 10.0), (180.0, 0.0)] {
        let dome = DomeConfig {
            size: 512,
            fov_degrees,
            tilt_degrees,
            eye: [0.0, 1.0, 0.0],
            ..DomeConfig::default()
        };
        domemaster_against_the_ray_cast(&dome, &scene_with);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The domemaster of `dome` against the f64 ray cast (`scene_with(true)`, the sky with the
/// box), and its sky alone (`scene_with(false)`) across cube-face edges.
fn domemaster_against_the_ray_cast(
    dome: &mrdome_server::config::DomeConfig,
    scene_with: &dyn Fn(bool) -> Scene,
) {
    use mrdome::dome_cmd::{DomeRender, compare, reference, sample_pixels};
    use mrdome_server::dome::{DomeMapping, Warp, face_and_pixel, face_size};
    let size = dome.size;
    let (fov, tilt) = (dome.fov_degrees, dome.tilt_degrees);
    let face = face_size(dome, u32::MAX);
    let gpu = mrdome_render::test_gpu::gpu();
    let pixels = sample_pixels(size, size, size);
    let index = |x: u32, y: u32| (y * size + x) as usize;
    let draw = |scene: &Scene| {
        let mut renderer = mrdome_render::Renderer::new(gpu, scene).expect("a renderer");
        let mut dome_render = DomeRender::new(&renderer, dome, face).expect("the faces");
        let mut rgba = Vec::new();
        dome_render
            .frame(&mut renderer, &mut rgba)
            .expect("a frame");
        let truth = reference(scene, dome, &pixels).expect("the reference");
        (rgba, truth)
    };

    let boxed = scene_with(true);
    let (rgba, truth) = draw(&boxed);
    let error = compare(&rgba, size, &pixels, &truth);
    eprintln!(
        "dome {size} px, {fov} degrees tilted {tilt}, faces {face} px, against the f64 \
         ray-cast: {error:?}"
    );
    assert!(error.within_2 >= 0.995, "{fov} degrees: {error:?}");

    let (rgba, truth) = draw(&scene_with(false));
    let mapping = DomeMapping::new(dome).expect("a mapping");
    let warp = Warp::new(dome, face).expect("a warp");
    let face_of = |x: u32, y: u32| {
        mapping
            .direction(f64::from(x) + 0.5, f64::from(y) + 0.5)
            .and_then(|(dir, _)| face_and_pixel(warp.cube(), warp.poses(), dir))
            .map(|(face, _)| face)
    };
    let step = |image: &dyn Fn(usize) -> [u8; 3], a: usize, b: usize| {
        let (p, q) = (image(a), image(b));
        (0..3).map(|c| p[c].abs_diff(q[c])).max().unwrap_or(0)
    };
    let gpu_at = |i: usize| [rgba[i * 4], rgba[i * 4 + 1], rgba[i * 4 + 2]];
    let truth_at = |i: usize| truth[i];
    let (mut across, mut worst, mut truth_worst) = (0, 0, 0);
    for y in 0..size - 1 {
        for x in 0..size - 1 {
            for (nx, ny) in [(x + 1, y), (x, y + 1)] {
                let (Some(f), Some(g)) = (face_of(x, y), face_of(nx, ny)) else {
                    continue;
                };
                if f == g {
                    continue;
                }
                across += 1;
                worst = worst.max(step(&gpu_at, index(x, y), index(nx, ny)));
                truth_worst = truth_worst.max(step(&truth_at, index(x, y), index(nx, ny)));
            }
        }
    }
    eprintln!(
        "{fov} degrees: {across} neighbours across face edges: steps of {worst} levels (the \
         f64 sky: {truth_worst})"
    );
    assert!(across > 1000, "the sky crosses face edges: {across}");
    assert!(
        truth_worst <= 1,
        "the sky's own gradient is gentle: {truth_worst}"
    );
    assert!(
        worst <= 1,
        "a seam of {worst} levels at a cube-face edge at {fov} degrees"
    );
}

/// A dome in a scene with a 360-degree surround shows it behind the box, as the f64 ray-cast
/// of the same dome does: within 2 levels on 99.5 % of the domemaster's pixels.
#[test]
fn the_domemaster_shows_the_scenes_surround_as_the_f64_ray_cast_does() {
    mrdome_tests::skip_without_gpu!();
    use mrdome::dome_cmd::{DomeRender, compare, reference, sample_pixels};
    use mrdome_server::config::DomeConfig;
    use mrdome_server::dome::face_size;

    const SIZE: u32 = 384;
    let dir = std::env::temp_dir().join(format!("mrdome-dome-surround-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a directory");
    std::fs::copy(repo_root().join("scenes/cube.obj"), dir.join("cube.obj")).expect("the cube");
    // Smooth on the sphere: the azimuthal wave fades toward the poles.
    let (w, h) = (256u32, 128u32);
    image::RgbImage::from_fn(w, h, |x, y| {
        let (u, v) = (
            (f64::from(x) + 0.5) / f64::from(w),
            (f64::from(y) + 0.5) / f64::from(h),
        );
        let wave =
            (0.5 + 0.5 * (std::f64::consts::TAU * u).cos()) * (std::f64::consts::PI * v).sin();
        image::Rgb([(30.0 + 170.0 * wave) as u8, (50.0 + 120.0 * v) as u8, 160])
    })
    .save(dir.join("sky.png"))
    .expect("the surround");
    let json = r#"{"name": "surround", "ambient": [0.3, 0.3, 0.3],
        "light": {"kind": "directional", "direction": [0.3, -0.2, -1.0],
                  "color": [1.0, 1.0, 1.0], "intensity": 1.5},
        "meshes": [{"id": "box", "obj": "cube.obj", "albedo": [0.8, 0.3, 0.2],
                    "translation": [0.6, 1.5, -2.0], "scale": 0.8}],
        "surround": {"image": "sky.png", "heading_degrees": -40.0},
        "color_transfer": {"enabled": false}}"#;
    let scene = Scene::from_json_str(json, &dir).expect("scene");
    let dome = DomeConfig {
        size: SIZE,
        fov_degrees: 220.0,
        tilt_degrees: 15.0,
        eye: [0.0, 1.0, 0.0],
        ..DomeConfig::default()
    };
    let face = face_size(&dome, u32::MAX);
    let gpu = mrdome_render::test_gpu::gpu();
    let mut renderer = mrdome_render::Renderer::new(gpu, &scene).expect("a renderer");
    let mut dome_render = DomeRender::new(&renderer, &dome, face).expect("the faces");
    let mut rgba = Vec::new();
    dome_render
        .frame(&mut renderer, &mut rgba)
        .expect("a frame");
    let pixels = sample_pixels(SIZE, SIZE, SIZE);
    let truth = reference(&scene, &dome, &pixels).expect("the reference");
    let error = compare(&rgba, SIZE, &pixels, &truth);
    eprintln!("dome {SIZE} px in a surround, faces {face} px, against the f64 ray-cast: {error:?}");
    assert!(error.within_2 >= 0.995, "{error:?}");
    std::fs::remove_dir_all(&dir).ok();
}
