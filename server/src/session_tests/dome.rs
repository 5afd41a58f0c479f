//! The dome output: a session with a dome renders it for its displays while one is connected,
//! through the render backend, face by face, and sends each display the domemaster; nobody
//! else gets it, and nothing is rendered for nobody.

use super::*;
use crate::config::DomeConfig;
use crate::dome::{FACES, dome_user};
use crate::frame_slot::is_synthetic;
use mrdome_model::codec::JpegCodec;

/// The domemaster's side in these tests, pixels.
const SIZE: u32 = 64;

/// The `demo` session of [`config`] with a small dome.
fn domed() -> Dome {
    let mut file = config();
    file.sessions[0].dome = Some(DomeConfig {
        size: SIZE,
        ..DomeConfig::default()
    });
    Dome::with(file.validate().expect("valid config"))
}

/// The frames the fake backend was given for the server's own cameras.
fn dome_faces(dome: &Dome) -> Vec<crate::backend::Submitted> {
    dome.fake
        .submitted()
        .into_iter()
        .filter(|s| is_synthetic(s.user))
        .collect()
}

impl Client {
    /// The next rendered frame, answering the server's WebSocket pings on the way.
    async fn next_frame(&mut self) -> (RenderedFrameHeader, Vec<u8>) {
        loop {
            match self.recv().await {
                Message::Ping(payload) => self.send_message(Message::Pong(payload)),
                Message::Binary(bytes) => {
                    let frame = RenderedFrame::parse(&bytes).expect("a rendered frame");
                    return (frame.header, frame.payload.to_vec());
                }
                other => panic!("expected a rendered frame, got {other:?}"),
            }
        }
    }
}

#[tokio::test(start_paused = true)]
async fn a_display_gets_the_domemaster_as_jpeg_frames_numbered_upward() {
    let dome = domed();
    let (mut wall, welcome) = dome.join_as("wall", DISPLAY).await;
    assert_eq!(welcome.role, Some(Role::Display));
    let mut last = 0;
    let mut codec = JpegCodec::new().expect("a codec");
    let mut rgba = Vec::new();
    for _ in 0..3 {
        let (header, payload) = wall.next_frame().await;
        assert_eq!(header.format, PixelFormat::Jpeg);
        assert_eq!((header.width, header.height), (SIZE, SIZE));
        assert!(header.sequence > last, "{} after {last}", header.sequence);
        last = header.sequence;
        codec
            .decode_rgba(&payload, SIZE, SIZE, &mut rgba)
            .expect("the payload is a JPEG of the header's size");
        // Outside the image circle the domemaster is black.
        assert!(rgba[..3].iter().all(|&c| c < 16), "{:?}", &rgba[..4]);
    }
    let faces = dome_faces(&dome);
    assert!(!faces.is_empty());
    let world = dome.world("demo");
    for face in &faces {
        assert_eq!(face.user, dome_user(world.id));
        assert_eq!(face.world, world.id);
        assert_eq!(face.header.format, PixelFormat::Rgba8);
        assert_eq!(face.header.width, face.header.height);
        assert!(!face.color_transfer.enabled, "no colour transfer");
        assert_eq!(face.key_color, world.palette()[0], "keyed everywhere");
    }
    // A 180-degree dome needs four faces, the cube turned to put an edge on the zenith: none
    // looks below the horizon, and each is drawn with its border.
    let mut per_frame: Vec<[f32; 4]> = faces.iter().map(|f| f.header.pose.orientation).collect();
    per_frame.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    per_frame.dedup();
    assert_eq!(per_frame.len(), 4, "of {FACES:?}");
    for face in &faces {
        let pose = face.header.pose;
        let centre = f64::from(pose.intrinsics.cx);
        let ahead = pose.pixel_ray([centre, centre]).expect("a ray");
        assert!(
            ahead[1] > -1e-4,
            "a face looking below the horizon: {ahead:?}"
        );
        assert_eq!(
            f64::from(face.header.width),
            f64::from(pose.intrinsics.fx) * 2.0 + 2.0 * f64::from(mrdome_render::fisheye::BORDER)
        );
    }
}

#[tokio::test(start_paused = true)]
async fn without_a_display_nothing_is_rendered_and_a_display_leaving_stops_it() {
    let dome = domed();
    let (mut visitor, _) = dome.join("ann").await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    visitor.sync(1).await;
    assert!(dome_faces(&dome).is_empty(), "nobody watches");

    let (mut wall, _) = dome.join_as("wall", DISPLAY).await;
    wall.next_frame().await;
    drop(wall.peer);
    wall.task
        .await
        .expect("the display's session ends without panicking");
    // Give the task a frame or two to see that nobody watches.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let after = dome_faces(&dome).len();
    tokio::time::sleep(Duration::from_secs(2)).await;
    visitor.sync(2).await;
    assert_eq!(
        dome_faces(&dome).len(),
        after,
        "nothing rendered for nobody"
    );
    let world = dome.world("demo");
    assert!(
        dome.fake.left().contains(&dome_user(world.id)),
        "the dome's camera left the render side"
    );
}

#[tokio::test(start_paused = true)]
async fn a_session_without_a_dome_sends_its_display_nothing() {
    let dome = Dome::new();
    let (mut wall, _) = dome.join_as("wall", DISPLAY).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    // `sync` would pass over frames: look at everything before the pong.
    wall.send(&ClientMessage::Ping { nonce: 7 });
    loop {
        match wall.recv().await {
            Message::Ping(payload) => wall.send_message(Message::Pong(payload)),
            Message::Text(text) => {
                assert!(
                    matches!(
                        ServerMessage::from_json(&text),
                        Ok(ServerMessage::Pong { nonce: 7 })
                    ),
                    "{text}"
                );
                break;
            }
            other => panic!("expected nothing but the pong, got {other:?}"),
        }
    }
    assert!(dome_faces(&dome).is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_visitor_never_gets_the_dome_output() {
    let dome = domed();
    let (mut ann, _) = dome.join("ann").await;
    let (mut wall, _) = dome.join_as("wall", DISPLAY).await;
    for _ in 0..3 {
        wall.next_frame().await;
    }
    ann.send(&ClientMessage::Ping { nonce: 3 });
    loop {
        match ann.recv().await {
            Message::Ping(payload) => ann.send_message(Message::Pong(payload)),
            Message::Text(text) => {
                assert!(
                    matches!(
                        ServerMessage::from_json(&text),
                        Ok(ServerMessage::Pong { nonce: 3 })
                    ),
                    "{text}"
                );
                break;
            }
            other => panic!("a visitor got {other:?}"),
        }
    }
    // The visitor's own frames come back as before, numbered as it numbered them.
    ann.send_binary(frame(41));
    let (header, _) = ann.next_frame().await;
    assert_eq!(header.sequence, 41);
    assert_eq!((header.width, header.height), (W, H));
}

/// `GET path` on the server's router, with the response's status, content type and body (as
/// a stream, for the MJPEG's endless one).
async fn get(dome: &Dome, path: &str) -> (u16, String, axum::body::Body) {
    // The HTTP handlers find the render side in the state, as on a server without a GPU.
    dome.state
        .backend
        .get_or_init(|| Arc::clone(&dome.fake) as Arc<dyn crate::backend::RenderBackend>);
    get_before_the_render_side(dome, path).await
}

/// [`get`] on a server whose render side is not up.
async fn get_before_the_render_side(dome: &Dome, path: &str) -> (u16, String, axum::body::Body) {
    use tower::ServiceExt;
    let request = axum::http::Request::get(path)
        .body(axum::body::Body::empty())
        .expect("a request");
    let response = crate::http::app(Arc::clone(&dome.state))
        .oneshot(request)
        .await
        .expect("the router answers");
    let content_type = response
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_owned();
    (
        response.status().as_u16(),
        content_type,
        response.into_body(),
    )
}

#[tokio::test(start_paused = true)]
async fn dome_mjpeg_streams_the_domemaster_to_a_reader_with_the_display_token() {
    use futures_util::StreamExt;
    let dome = domed();
    let (status, content_type, body) =
        get(&dome, &format!("/sessions/demo/dome.mjpeg?token={DISPLAY}")).await;
    assert_eq!(status, 200);
    assert_eq!(
        content_type,
        format!(
            "multipart/x-mixed-replace; boundary={}",
            crate::mjpeg::BOUNDARY
        )
    );
    let world = dome.world("demo");
    assert_eq!(world.dome_watchers(), 1, "the stream watches the dome");
    let mut stream = body.into_data_stream();
    let mut buffer = Vec::new();
    let mut codec = JpegCodec::new().expect("a codec");
    let mut rgba = Vec::new();
    let mut parts = 0;
    while parts < 3 {
        if let Some(jpeg) = crate::mjpeg::next_part(&mut buffer).expect("a part of the stream") {
            codec
                .decode_rgba(&jpeg, SIZE, SIZE, &mut rgba)
                .expect("each part is a JPEG of the dome's size");
            assert!(
                rgba[..3].iter().all(|&c| c < 16),
                "black outside the circle"
            );
            parts += 1;
            continue;
        }
        let chunk = stream
            .next()
            .await
            .expect("the stream goes on")
            .expect("bytes");
        buffer.extend_from_slice(&chunk);
    }
    assert!(!dome_faces(&dome).is_empty(), "rendered for the stream");
    // A reader that goes away stops the rendering.
    drop(stream);
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(world.dome_watchers(), 0);
    let after = dome_faces(&dome).len();
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(
        dome_faces(&dome).len(),
        after,
        "nothing rendered for nobody"
    );
}

#[tokio::test(start_paused = true)]
async fn a_dome_serves_at_most_its_mjpeg_readers_and_one_that_ends_makes_room() {
    let mut file = config();
    file.sessions[0].dome = Some(DomeConfig {
        size: SIZE,
        mjpeg_readers: 2,
        ..DomeConfig::default()
    });
    let dome = Dome::with(file.validate().expect("valid config"));
    let path = format!("/sessions/demo/dome.mjpeg?token={DISPLAY}");
    let world = dome.world("demo");
    let readers = || {
        (
            world.mjpeg_readers(),
            dome.state.metrics.mjpeg_readers.get(),
        )
    };
    let (a, _, first) = get(&dome, &path).await;
    let (b, _, second) = get(&dome, &path).await;
    assert_eq!((a, b), (200, 200));
    assert_eq!(readers(), (2, 2));
    let (status, content_type, body) = get(&dome, &path).await;
    assert_eq!(status, 503);
    assert!(content_type.starts_with("text/plain"));
    let text = axum::body::to_bytes(body, 1 << 16).await.expect("a body");
    assert!(
        String::from_utf8_lossy(&text).contains("dome.mjpeg_readers"),
        "says which setting: {}",
        String::from_utf8_lossy(&text)
    );
    assert_eq!(readers(), (2, 2), "a refused reader holds no place");
    drop(first);
    assert_eq!(readers(), (1, 1), "a reader that goes away makes room");
    let (status, _, third) = get(&dome, &path).await;
    assert_eq!(status, 200);
    drop((second, third));
    assert_eq!(readers(), (0, 0));
}

#[tokio::test(start_paused = true)]
async fn dome_mjpeg_refuses_without_the_display_token_or_a_dome() {
    let dome = domed();
    // Before the render side is up: retry later.
    let path = format!("/sessions/demo/dome.mjpeg?token={DISPLAY}");
    let (status, _, _) = get_before_the_render_side(&dome, &path).await;
    assert_eq!(status, 503);
    for path in [
        "/sessions/demo/dome.mjpeg".to_owned(),
        "/sessions/demo/dome.mjpeg?token=nope".to_owned(),
        format!("/sessions/demo/dome.mjpeg?token={CAPTURE}"),
        format!("/sessions/nowhere/dome.mjpeg?token={DISPLAY}"),
        // The locked session's visitor token is no display token.
        "/sessions/locked/dome.mjpeg?token=s3cret".to_owned(),
    ] {
        let (status, content_type, body) = get(&dome, &path).await;
        assert_eq!(status, 401, "{path}");
        assert!(content_type.starts_with("text/plain"), "{path}");
        let text = axum::body::to_bytes(body, 1 << 16).await.expect("a body");
        assert!(
            String::from_utf8_lossy(&text).contains("display token"),
            "{path}: says what to give"
        );
    }
    // The operator's token previews it.
    let (status, _, body) = get(
        &dome,
        &format!("/sessions/demo/dome.mjpeg?token={OPERATOR}"),
    )
    .await;
    assert_eq!(status, 200);
    drop(body);
    // A session with no dome.
    let plain = Dome::new();
    let (status, _, body) = get(
        &plain,
        &format!("/sessions/demo/dome.mjpeg?token={DISPLAY}"),
    )
    .await;
    assert_eq!(status, 404);
    let text = axum::body::to_bytes(body, 1 << 16).await.expect("a body");
    assert!(String::from_utf8_lossy(&text).contains("has no dome"));
    assert!(dome_faces(&dome).is_empty() && dome_faces(&plain).is_empty());
}

#[tokio::test(start_paused = true)]
async fn a_fresh_dome_camera_composite_is_what_the_dome_shows_and_a_stale_one_is_not() {
    use crate::dome::tests::{camera_looking_up, smooth_image};
    use crate::world::DomeShot;
    let dome = domed();
    let world = dome.world("demo");
    let (mut wall, _) = dome.join_as("wall", DISPLAY).await;
    wall.next_frame().await;
    let before = dome_faces(&dome).len();
    assert!(before > 0, "the virtual world, from faces");

    let frame = smooth_image(SIZE);
    assert!(world.publish_dome_camera(DomeShot {
        camera: camera_looking_up(SIZE),
        rgba: frame.clone().into(),
        at: dome.state.clock.now(),
        user: 7,
    }));
    let mut codec = JpegCodec::new().expect("a codec");
    let mut rgba = Vec::new();
    // The frame after the next is made from the camera (the next may have started already).
    wall.next_frame().await;
    let faces = dome_faces(&dome).len();
    let (header, payload) = wall.next_frame().await;
    assert_eq!((header.width, header.height), (SIZE, SIZE));
    codec
        .decode_rgba(&payload, SIZE, SIZE, &mut rgba)
        .expect("a JPEG");
    assert_eq!(dome_faces(&dome).len(), faces, "no face rendered for it");
    // The camera's image, unmoved (JPEG's few levels aside), where it sees.
    let at = ((40 * SIZE + 24) * 4) as usize;
    for c in 0..3 {
        assert!(
            rgba[at + c].abs_diff(frame[at + c]) <= 6,
            "channel {c}: {} against {}",
            rgba[at + c],
            frame[at + c]
        );
    }

    // Once it is stale, the faces again.
    dome.clock.advance(crate::dome::CAMERA_FRESH * 2);
    wall.next_frame().await;
    wall.next_frame().await;
    assert!(dome_faces(&dome).len() > faces, "faces rendered again");
}

#[tokio::test(start_paused = true)]
async fn a_fisheye_camera_streaming_into_the_session_is_what_the_dome_shows() {
    use crate::dome::tests::camera_looking_up;
    let dome = domed();
    let world = dome.world("demo");
    let (mut wall, _) = dome.join_as("wall", DISPLAY).await;
    wall.next_frame().await;
    // A pinhole visitor's frames are not the dome's.
    let (mut visitor, _) = dome.join("ann").await;
    visitor.send_frame(1, pose());
    visitor.frame().await;
    assert!(world.dome_camera().is_none());
    // The museum's camera on the dome, looking up through its fisheye.
    let (mut camera, _) = dome.join("dome camera").await;
    let lens = *camera_looking_up(W).pose();
    camera.send_frame(1, lens);
    camera.frame().await;
    let shot = world
        .dome_camera()
        .expect("the camera's composite is offered");
    assert_eq!(shot.camera.pose().lens, lens.lens);
    assert_eq!(shot.camera.size(), [W, H]);
    assert_eq!(shot.rgba.len(), (W * H * 4) as usize);
    // The dome's frames come from it while it is fresh: no face is rendered for them.
    wall.next_frame().await;
    let faces = dome_faces(&dome).len();
    wall.next_frame().await;
    wall.next_frame().await;
    assert_eq!(dome_faces(&dome).len(), faces, "no face rendered");
}

#[test]
fn a_second_dome_camera_waits_until_the_first_is_stale() {
    use crate::dome::tests::{camera_looking_up, smooth_image};
    use crate::world::DomeShot;
    let dome = domed();
    let world = dome.world("demo");
    let start = dome.state.clock.now();
    let shot = |user, after: std::time::Duration| DomeShot {
        camera: camera_looking_up(SIZE),
        rgba: smooth_image(SIZE).into(),
        at: start + after,
        user,
    };
    let half = crate::dome::CAMERA_FRESH / 2;
    assert!(world.publish_dome_camera(shot(7, std::time::Duration::ZERO)));
    assert!(!world.publish_dome_camera(shot(8, half)), "7's is fresh");
    assert!(world.publish_dome_camera(shot(7, half)), "7 follows itself");
    assert!(!world.publish_dome_camera(shot(8, half * 2)));
    assert!(world.publish_dome_camera(shot(8, half * 4)), "7's is stale");
    assert_eq!(world.dome_camera().map(|s| s.user), Some(8));
}
