//! Tests that pin the wire format as a whole: a JSON snapshot of every message kind (the
//! `.snap` files under `src/snapshots` are the reviewed bytes) and the examples in
//! `PROTOCOL.md`, which must be exactly what this crate writes and accepts. Property-based
//! tests of the same formats are in `wire_properties.rs`.

use crate::color_transfer::{
    ColorTransferMode, ColorTransferSettings, ColorTransferUpdate, ReferenceKind, ReferenceUsed,
};
use crate::error::ErrorCode;
use crate::frame::{CAMERA_LENS_HEADER_LEN, CameraFrameHeader, PixelFormat, RenderedFrameHeader};
use crate::keying::{KeyModel, KeyModelPhase, KeySettings, KeyUpdate};
use crate::messages::{
    ClientMessage, ErrorMessage, Hello, KeyColor, Limits, OutputFormat, Role, ServerMessage,
    Welcome, WelcomeLimits,
};
use crate::pose::{Intrinsics, Lens, Pose};

fn example_pose() -> Pose {
    Pose {
        position: [0.0, 1.5, 2.5],
        orientation: [0.0, 0.0, 0.0, 1.0],
        intrinsics: Intrinsics {
            fx: 415.5,
            fy: 415.5,
            cx: 320.0,
            cy: 240.0,
        },
        lens: Lens::Pinhole,
    }
}

fn example_hello() -> Hello {
    Hello::new("demo", "Ann", KeyColor::new(0x00, 0xff, 0x40))
}

#[test]
fn snapshot_client_messages() {
    let full = example_hello()
        .with_token("s3cret")
        .with_output(OutputFormat::Rgba8);
    insta::assert_snapshot!("client_hello", ClientMessage::Hello(full).to_json());
    insta::assert_snapshot!(
        "client_hello_defaults",
        ClientMessage::Hello(example_hello()).to_json()
    );
    let pose = ClientMessage::Pose {
        pose: example_pose(),
        capture_time_us: 1_700_000_000_000_000,
    };
    insta::assert_snapshot!("client_pose", pose.to_json());
    let output = ClientMessage::SetOutput {
        output: OutputFormat::Jpeg { quality: 70 },
    };
    insta::assert_snapshot!("client_set_output", output.to_json());
    let color = ClientMessage::SetColorTransfer(ColorTransferUpdate {
        variance_blend: Some(0.6),
        stride: Some(4),
        smoothing_half_life_s: Some(0.25),
        ..Default::default()
    });
    insta::assert_snapshot!("client_set_color_transfer", color.to_json());
    let key = ClientMessage::SetKey(KeyUpdate {
        key_color: Some(KeyColor::new(0, 255, 64)),
        similarity: Some(0.25),
        ..Default::default()
    });
    insta::assert_snapshot!("client_set_key", key.to_json());
    insta::assert_snapshot!(
        "client_calibrate_key",
        ClientMessage::CalibrateKey {}.to_json()
    );
    let lamp = crate::lights::LightSpec::Point {
        id: "lamp".into(),
        position: [0.5, 2.0, -1.0],
        color: [1.0, 0.8, 0.6],
        intensity: 5.0,
        radius: Some(6.0),
        shadows: true,
        real: false,
    };
    insta::assert_snapshot!(
        "client_set_light",
        ClientMessage::SetLight {
            light: lamp.clone()
        }
        .to_json()
    );
    insta::assert_snapshot!(
        "client_remove_light",
        ClientMessage::RemoveLight { id: "lamp".into() }.to_json()
    );
    insta::assert_snapshot!("client_get_lights", ClientMessage::GetLights {}.to_json());
    insta::assert_snapshot!(
        "server_lights",
        ServerMessage::Lights { lights: vec![lamp] }.to_json()
    );
    let flashlight: crate::lights::Flashlight =
        serde_json::from_str(r#"{"on":true}"#).expect("defaults");
    insta::assert_snapshot!(
        "client_set_flashlight",
        ClientMessage::SetFlashlight(flashlight).to_json()
    );
    insta::assert_snapshot!(
        "client_pick",
        ClientMessage::Pick {
            pixel: Some([320.0, 240.0])
        }
        .to_json()
    );
    let picked = crate::lights::Picked {
        id: "bunny".into(),
        name: "Stanford bunny".into(),
        info: Some("The bunny on the table.".into()),
        distance_m: 1.75,
    };
    insta::assert_snapshot!(
        "server_picked",
        ServerMessage::Picked { hit: Some(picked) }.to_json()
    );
    let traced = crate::surfaces::TracedSurface {
        id: "table".into(),
        kind: Some(crate::surfaces::PhantomKind::Table),
        pose: example_pose(),
        points: vec![
            [120.0, 300.0],
            [520.0, 300.0],
            [560.0, 420.0],
            [80.0, 420.0],
        ],
        plane: crate::surfaces::TracedPlane {
            marker: None,
            point: Some([0.0, 0.75, 0.0]),
            normal: Some([0.0, 1.0, 0.0]),
        },
    };
    insta::assert_snapshot!(
        "client_trace_surface",
        ClientMessage::TraceSurface(traced).to_json()
    );
    let surface = crate::surfaces::SurfaceRecord {
        id: "table".into(),
        kind: crate::surfaces::PhantomKind::Table,
        orientation: crate::surfaces::PlaneOrientation::Horizontal,
        pose: crate::surfaces::PlanePose {
            position: [-0.8, 0.75, 0.5],
            orientation: [0.0, 0.0, 0.0, 1.0],
        },
        polygon: vec![
            [0.0, 0.0, 0.0],
            [1.6, 0.0, 0.0],
            [1.6, 0.0, -1.0],
            [0.0, 0.0, -1.0],
        ],
        triangles: vec![[1, 3, 0], [1, 2, 3]],
        area: 1.6,
        metres_per_pixel: 0.0125,
        revision: 4,
    };
    insta::assert_snapshot!(
        "server_surface",
        ServerMessage::Surface { surface }.to_json()
    );
    insta::assert_snapshot!("client_ping", ClientMessage::Ping { nonce: 42 }.to_json());
    insta::assert_snapshot!("client_bye", ClientMessage::Bye {}.to_json());
}

#[test]
fn snapshot_server_messages() {
    let welcome = Welcome {
        protocol_version: 2,
        user_id: 3,
        session: "demo".to_owned(),
        limits: WelcomeLimits {
            frames: Limits::default(),
            max_users: Some(16),
            max_render_pixels: Some(1920 * 1080),
        },
        output: OutputFormat::default(),
        role: Some(Role::Visitor),
    };
    insta::assert_snapshot!(
        "server_welcome",
        ServerMessage::Welcome(welcome.clone()).to_json()
    );
    // A version-1 client's welcome is version 1's, byte for byte: no role, no render limit.
    let v1 = Welcome {
        protocol_version: 1,
        role: None,
        limits: WelcomeLimits {
            max_render_pixels: None,
            ..welcome.limits
        },
        ..welcome
    };
    insta::assert_snapshot!("server_welcome_v1", ServerMessage::Welcome(v1).to_json());
    let fatal = ErrorMessage::fatal(
        ErrorCode::Unauthorized,
        "join token does not match this session",
    );
    insta::assert_snapshot!("server_error_fatal", ServerMessage::Error(fatal).to_json());
    let frame_error = ErrorMessage::recoverable(
        ErrorCode::PayloadMismatch,
        "RGBA8 frame of 640x480 needs 1228800 payload bytes, header says 1228796",
        Some(17),
    );
    insta::assert_snapshot!(
        "server_error_recoverable",
        ServerMessage::Error(frame_error).to_json()
    );
    insta::assert_snapshot!("server_pong", ServerMessage::Pong { nonce: 42 }.to_json());
    let output = ServerMessage::Output {
        output: OutputFormat::Jpeg { quality: 70 },
    };
    insta::assert_snapshot!("server_output", output.to_json());
    let color = ServerMessage::ColorTransfer {
        color_transfer: ColorTransferSettings {
            variance_blend: 0.6,
            stride: 4,
            smoothing_half_life_s: 0.25,
            mode: ColorTransferMode::RenderToVideo,
            ..Default::default()
        },
        reference: Some(ReferenceUsed {
            kind: ReferenceKind::Surfaces,
            pixels: 48_000,
        }),
    };
    insta::assert_snapshot!("server_color_transfer", color.to_json());
    let key = ServerMessage::Key {
        key: KeySettings {
            key_color: KeyColor::new(0, 255, 64),
            similarity: 0.25,
            softness: 0.125,
            despill: 1.0,
            calibrated: true,
            model: Some(KeyModel {
                phase: KeyModelPhase::Tracking,
                frames: 42,
                dark: 0.5,
                light_min: 0.75,
                light_max: 1.25,
            }),
        },
    };
    insta::assert_snapshot!("server_key", key.to_json());
    let environment = ServerMessage::Environment {
        capture_time_us: 1_250_000,
        order: 1,
        coefficients: vec![
            [3.5, 3.0, 2.5],
            [0.0, 0.25, 0.0],
            [1.0, 0.75, 0.5],
            [-0.5, 0.0, 0.125],
        ],
    };
    insta::assert_snapshot!("server_environment", environment.to_json());
}

/// The camera header whose bytes `PROTOCOL.md` shows, annotated.
fn documented_camera_header() -> CameraFrameHeader {
    CameraFrameHeader {
        sequence: 17,
        capture_time_us: 1_000_000,
        pose: example_pose(),
        format: PixelFormat::Jpeg,
        width: 640,
        height: 480,
        payload_len: 48_213,
    }
}

/// The dome camera of `PROTOCOL.md`'s lens examples: a 190-degree Kannala-Brandt lens.
fn documented_fisheye_pose() -> Pose {
    Pose {
        position: [0.0, 2.0, 0.0],
        intrinsics: Intrinsics {
            fx: 326.0,
            fy: 326.0,
            cx: 640.0,
            cy: 512.0,
        },
        lens: Lens::KannalaBrandt {
            fov_degrees: 190.0,
            k: [-0.0125, 0.0025, -0.0005, 0.0001],
        },
        ..example_pose()
    }
}

/// The header of `PROTOCOL.md`'s example with a lens.
fn documented_fisheye_header() -> CameraFrameHeader {
    CameraFrameHeader {
        sequence: 18,
        capture_time_us: 1_033_333,
        pose: documented_fisheye_pose(),
        format: PixelFormat::Jpeg,
        width: 1280,
        height: 1024,
        payload_len: 96_000,
    }
}

#[test]
fn a_fisheye_pose_message_is_written_as_documented_and_parses_back() {
    let message = ClientMessage::Pose {
        pose: documented_fisheye_pose(),
        capture_time_us: 1_700_000_000_000_000,
    };
    let documented = PROTOCOL_MD
        .split_once("<!-- fisheye-pose-example -->\n```json\n")
        .and_then(|(_, rest)| rest.split_once("\n```"))
        .expect("fisheye pose example in PROTOCOL.md")
        .0;
    assert_eq!(message.to_json(), documented);
    assert_eq!(ClientMessage::from_json(documented), Ok(message));
    // A pinhole written with its lens spelt out is the pinhole without it.
    let explicit = r#"{"type":"pose","pose":{"position":[0.0,1.5,2.5],"orientation":[0.0,0.0,0.0,1.0],"intrinsics":{"fx":415.5,"fy":415.5,"cx":320.0,"cy":240.0},"lens":{"model":"pinhole"}},"capture_time_us":1}"#;
    let Ok(ClientMessage::Pose { pose, .. }) = ClientMessage::from_json(explicit) else {
        panic!("an explicit pinhole parses");
    };
    assert_eq!(pose, example_pose());
}

#[test]
fn a_bad_lens_in_a_pose_message_is_named() {
    let with_lens = |lens: &str| {
        format!(
            r#"{{"type":"pose","pose":{{"position":[0.0,2.0,0.0],"orientation":[0.0,0.0,0.0,1.0],"intrinsics":{{"fx":326.0,"fy":326.0,"cx":640.0,"cy":512.0}},"lens":{lens}}},"capture_time_us":1}}"#
        )
    };
    let refused = |lens: &str| ClientMessage::from_json(&with_lens(lens)).expect_err(lens);
    for (lens, code, says) in [
        (
            r#"{"model":"stereographic","fov_degrees":180.0}"#,
            ErrorCode::BadMessage,
            "unknown variant `stereographic`",
        ),
        (
            r#"{"model":"equidistant","fov_degrees":180.0,"k":[0,0,0,0]}"#,
            ErrorCode::BadMessage,
            "unknown field `k`",
        ),
        (
            r#"{"model":"equidistant","fov_degrees":360.0}"#,
            ErrorCode::BadPose,
            "fisheye field of view",
        ),
        (
            r#"{"model":"kannala_brandt","fov_degrees":150.0,"k":[-0.3,0,0,0]}"#,
            ErrorCode::BadPose,
            "has no inverse within a 150 degree field of view",
        ),
        (
            r#"{"model":"kannala_brandt","fov_degrees":150.0,"k":[1e39,0,0,0]}"#,
            ErrorCode::BadMessage,
            "pose.lens.k[0] is 1e39",
        ),
    ] {
        let error = refused(lens);
        assert_eq!(error.code(), code, "{lens}: {error:?}");
        assert!(error.message().contains(says), "{lens}: {error:?}");
    }
}

const PROTOCOL_MD: &str = include_str!("../PROTOCOL.md");

/// The hex bytes of the first fenced block after `marker` in `PROTOCOL.md`, ignoring the
/// `offset:` prefix and `#` comments on each line.
fn documented_hex(marker: &str) -> Vec<u8> {
    let after = PROTOCOL_MD
        .split_once(marker)
        .expect("marker in PROTOCOL.md")
        .1;
    let block = after
        .split("```")
        .nth(1)
        .expect("fenced block after marker");
    block
        .lines()
        .skip(1)
        .flat_map(|line| {
            let line = line.split('#').next().unwrap_or_default();
            let bytes = line.split_once(':').map_or(line, |(_, rest)| rest);
            bytes
                .split_whitespace()
                .map(|b| u8::from_str_radix(b, 16).expect("hex byte"))
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn protocol_md_hex_examples_match_the_encoders() {
    let mut camera = Vec::new();
    documented_camera_header().encode(&mut camera);
    assert_eq!(documented_hex("<!-- camera-header-example -->"), camera);
    let mut lens_header = Vec::new();
    documented_fisheye_header().encode(&mut lens_header);
    assert_eq!(lens_header.len(), CAMERA_LENS_HEADER_LEN);
    assert_eq!(
        documented_hex("<!-- camera-lens-header-example -->"),
        lens_header
    );
    let rendered = RenderedFrameHeader {
        sequence: 17,
        capture_time_us: 1_000_000,
        format: PixelFormat::Jpeg,
        width: 640,
        height: 480,
        payload_len: 61_440,
        stage_us: vec![120, 2_900, 310, 4_100, 650, 3_300],
    };
    let mut bytes = Vec::new();
    rendered.encode(&mut bytes);
    assert_eq!(documented_hex("<!-- rendered-header-example -->"), bytes);
}

#[test]
fn protocol_md_json_examples_parse() {
    let mut seen = 0;
    for block in PROTOCOL_MD.split("```json\n").skip(1) {
        let text = block.split("```").next().expect("closed block").trim();
        let client = ClientMessage::from_json(text);
        let server = ServerMessage::from_json(text);
        assert!(
            client.is_ok() || server.is_ok(),
            "{text}\nclient: {client:?}\nserver: {server:?}"
        );
        seen += 1;
    }
    assert!(seen >= 13, "only {seen} JSON examples found");
}

#[test]
fn a_traced_surface_is_checked_before_the_server_sees_it() {
    let traced = |points: &str, plane: &str| {
        format!(
            r#"{{"type":"trace_surface","id":"table","pose":{},"points":{points},"plane":{plane}}}"#,
            serde_json::to_string(&example_pose()).expect("json")
        )
    };
    let explicit = r#"{"point":[0,0.75,0],"normal":[0,1,0]}"#;
    let square = "[[1,2],[3,4],[5,6]]";
    assert!(ClientMessage::from_json(&traced(square, explicit)).is_ok());
    assert!(ClientMessage::from_json(&traced(square, r#"{"marker":3}"#)).is_ok());
    let many = format!(
        "[{}]",
        vec!["[1,2]"; crate::surfaces::MAX_OUTLINE_POINTS + 1].join(",")
    );
    for (points, plane, want) in [
        (many.as_str(), explicit, "at most 4096 points"),
        (
            square,
            r#"{"marker":3,"point":[0,0,0],"normal":[0,1,0]}"#,
            "a marker id alone",
        ),
        (square, r#"{"point":[0,0,0]}"#, "a marker id alone"),
        (
            square,
            r#"{"point":[0,0,0],"normal":[0,0,0]}"#,
            "the normal not zero",
        ),
        // JSON has no NaN nor infinity: a number past f64 is refused as it is read.
        (
            square,
            r#"{"point":[0,1e999,0],"normal":[0,1,0]}"#,
            "out of range",
        ),
        ("[[1,2],[3,null]]", explicit, "invalid"),
    ] {
        let err = ClientMessage::from_json(&traced(points, plane)).expect_err(want);
        assert_eq!(err.code(), ErrorCode::BadMessage, "{want}");
        assert!(err.message().contains(want), "{want}: {}", err.message());
    }
    let no_pose =
        r#"{"type":"trace_surface","id":"t","points":[[1,2],[3,4],[5,6]],"plane":{"marker":1}}"#;
    let err = ClientMessage::from_json(no_pose).expect_err("no pose");
    assert!(err.message().contains("pose"), "{}", err.message());
}
