//! Property-based tests of the wire format: every message and both binary headers survive an
//! encode and parse unchanged (up to the pose's renormalisation), and the parsers never panic,
//! whatever bytes or text arrive, including valid frames with random corruptions.

use proptest::prelude::*;

use crate::color_transfer::{
    ColorTransferMode, ColorTransferSettings, ColorTransferUpdate, MAX_STATS_STRIDE,
};
use crate::error::ErrorCode;
use crate::frame::{
    CameraFrame, CameraFrameHeader, EnvironmentFrame, MAX_ENVIRONMENT_TEXELS, PixelFormat,
    RenderedFrame, RenderedFrameHeader,
};
use crate::keying::{KeyModel, KeyModelPhase, KeySettings, KeyUpdate, MIN_KEY_SOFTNESS};
use crate::messages::{
    ClientMessage, ErrorMessage, Hello, KeyColor, Limits, OutputFormat, Role, ServerMessage,
    Welcome, WelcomeLimits,
};
use crate::pose::{Intrinsics, Lens, Pose};

fn arb_pose() -> impl Strategy<Value = Pose> {
    let position = prop::array::uniform3(-100.0f32..100.0);
    let quaternion = prop::array::uniform4(-1.0f32..1.0)
        .prop_filter("non-degenerate", |q| {
            q.iter().map(|c| c * c).sum::<f32>() > 0.01
        })
        .prop_map(|q| {
            let n = q.iter().map(|c| c * c).sum::<f32>().sqrt();
            q.map(|c| c / n)
        });
    let intrinsics = (1.0f32..1e4, 1.0f32..1e4, -1e4f32..1e4, -1e4f32..1e4)
        .prop_map(|(fx, fy, cx, cy)| Intrinsics { fx, fy, cx, cy });
    (position, quaternion, intrinsics, arb_lens()).prop_map(
        |(position, orientation, intrinsics, lens)| Pose {
            position,
            orientation,
            intrinsics,
            lens,
        },
    )
}

/// Every lens model, each valid: the Kannala-Brandt distortions are small enough that
/// `θ_d` increases over any field of view up to 180 degrees.
fn arb_lens() -> impl Strategy<Value = Lens> {
    prop_oneof![
        Just(Lens::Pinhole),
        (1.0f32..359.0).prop_map(|fov_degrees| Lens::Equidistant { fov_degrees }),
        (
            1.0f32..180.0,
            -0.05f32..0.05,
            prop::array::uniform3(-0.001f32..0.001)
        )
            .prop_map(|(fov_degrees, k1, [k2, k3, k4])| Lens::KannalaBrandt {
                fov_degrees,
                k: [k1, k2, k3, k4],
            }),
    ]
}

fn arb_output() -> impl Strategy<Value = OutputFormat> {
    prop_oneof![
        (1u8..=100).prop_map(|quality| OutputFormat::Jpeg { quality }),
        Just(OutputFormat::Rgba8)
    ]
}

fn arb_color_update() -> impl Strategy<Value = ColorTransferUpdate> {
    (
        prop::option::of(any::<bool>()),
        prop::option::of(0.0f32..=1.0),
        prop::option::of(0.0f32..=1.0),
        prop::option::of(1u32..=MAX_STATS_STRIDE),
        prop::option::of(0.0f32..1e6),
        prop::option::of(any::<bool>()),
    )
        .prop_map(
            |(enabled, variance_blend, mean_blend, stride, smoothing_half_life_s, per_object)| {
                ColorTransferUpdate {
                    enabled,
                    variance_blend,
                    mean_blend,
                    stride,
                    smoothing_half_life_s,
                    per_object,
                }
            },
        )
}

fn arb_key_update() -> impl Strategy<Value = KeyUpdate> {
    (
        proptest::option::of(any::<[u8; 3]>()),
        proptest::option::of(0.0f32..=1.0),
        proptest::option::of(MIN_KEY_SOFTNESS..=1.0f32),
        proptest::option::of(0.0f32..=1.0),
    )
        .prop_map(|(rgb, similarity, softness, despill)| KeyUpdate {
            key_color: rgb.map(KeyColor),
            similarity,
            softness,
            despill,
        })
}

fn arb_color_settings() -> impl Strategy<Value = ColorTransferSettings> {
    let mode = prop_oneof![
        Just(ColorTransferMode::RenderToVideo),
        Just(ColorTransferMode::VideoToRender)
    ];
    (arb_color_update(), mode).prop_map(|(update, mode)| {
        ColorTransferSettings {
            mode,
            ..Default::default()
        }
        .with(&update)
    })
}

fn arb_format() -> impl Strategy<Value = PixelFormat> {
    prop_oneof![Just(PixelFormat::Jpeg), Just(PixelFormat::Rgba8)]
}

/// A header and a payload that agree, within the default limits.
fn arb_camera_frame() -> impl Strategy<Value = (CameraFrameHeader, Vec<u8>)> {
    let size = prop_oneof![(1u32..=16, 1u32..=16), (1u32..=4096, 1u32..=2025)];
    (
        any::<u64>(),
        any::<u64>(),
        arb_pose(),
        arb_format(),
        size,
        prop::collection::vec(any::<u8>(), 4..64),
    )
        .prop_map(
            |(sequence, capture_time_us, pose, format, (width, height), jpeg)| {
                let (format, payload) = match format {
                    PixelFormat::Rgba8 if width * height <= 256 => {
                        (format, vec![0x80; (width * height * 4) as usize])
                    }
                    _ => (PixelFormat::Jpeg, jpeg),
                };
                let payload_len = payload.len() as u32;
                (
                    CameraFrameHeader {
                        sequence,
                        capture_time_us,
                        pose,
                        format,
                        width,
                        height,
                        payload_len,
                    },
                    payload,
                )
            },
        )
}

fn arb_rendered_frame() -> impl Strategy<Value = (RenderedFrameHeader, Vec<u8>)> {
    let stages = prop::collection::vec(any::<u32>(), 0..16);
    (
        any::<u64>(),
        any::<u64>(),
        arb_format(),
        1u32..=16,
        1u32..=16,
        stages,
    )
        .prop_map(
            |(sequence, capture_time_us, format, width, height, stage_us)| {
                let payload = vec![7; (width * height * 4) as usize];
                let payload_len = payload.len() as u32;
                (
                    RenderedFrameHeader {
                        sequence,
                        capture_time_us,
                        format,
                        width,
                        height,
                        payload_len,
                        stage_us,
                    },
                    payload,
                )
            },
        )
}

fn arb_name() -> impl Strategy<Value = String> {
    // Up to 16 chars of at most 4 bytes each stays within the 64-byte limit.
    "[^\\p{Cc}]{1,16}"
}

fn arb_client_message() -> impl Strategy<Value = ClientMessage> {
    let hello = (
        arb_name(),
        prop::option::of("[^\\p{Cc}]{0,40}"),
        arb_name(),
        any::<[u8; 3]>(),
        arb_output(),
    )
        .prop_map(|(session, token, user_name, key, output)| {
            ClientMessage::Hello(Hello {
                token,
                output,
                ..Hello::new(session, user_name, KeyColor(key))
            })
        });
    prop_oneof![
        hello,
        (arb_pose(), any::<u64>()).prop_map(|(pose, capture_time_us)| ClientMessage::Pose {
            pose,
            capture_time_us
        }),
        arb_output().prop_map(|output| ClientMessage::SetOutput { output }),
        arb_color_update().prop_map(ClientMessage::SetColorTransfer),
        arb_key_update().prop_map(ClientMessage::SetKey),
        Just(ClientMessage::CalibrateKey {}),
        any::<u64>().prop_map(|nonce| ClientMessage::Ping { nonce }),
        Just(ClientMessage::Bye {}),
        Just(ClientMessage::GetLights {}),
    ]
}

fn arb_server_message() -> impl Strategy<Value = ServerMessage> {
    let limits = (
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        0.0f32..1000.0,
        prop::option::of(any::<u32>()),
        prop::option::of(any::<u32>()),
    )
        .prop_map(
            |(
                max_frame_bytes,
                max_frame_pixels,
                max_width,
                max_height,
                max_fps,
                max_users,
                max_render_pixels,
            )| {
                WelcomeLimits {
                    frames: Limits {
                        max_frame_bytes,
                        max_frame_pixels,
                        max_width,
                        max_height,
                        max_fps,
                    },
                    max_users,
                    max_render_pixels,
                }
            },
        );
    let role = prop::option::of(prop::sample::select(Role::ALL.to_vec()));
    let welcome = (
        any::<u16>(),
        any::<u64>(),
        ".{0,40}",
        limits,
        arb_output(),
        role,
    )
        .prop_map(
            |(protocol_version, user_id, session, limits, output, role)| {
                ServerMessage::Welcome(Welcome {
                    protocol_version,
                    user_id,
                    session,
                    limits,
                    output,
                    role,
                })
            },
        );
    let error = (
        prop::sample::select(ErrorCode::ALL.to_vec()),
        ".{0,80}",
        any::<bool>(),
        any::<Option<u64>>(),
    )
        .prop_map(|(code, message, fatal, sequence)| {
            ServerMessage::Error(ErrorMessage {
                code,
                message,
                fatal,
                sequence,
            })
        });
    prop_oneof![
        welcome,
        error,
        any::<u64>().prop_map(|nonce| ServerMessage::Pong { nonce }),
        arb_output().prop_map(|output| ServerMessage::Output { output }),
        arb_color_settings().prop_map(|color_transfer| ServerMessage::ColorTransfer {
            color_transfer,
            reference: None
        }),
        (
            any::<[u8; 3]>(),
            0.0f32..=1.0,
            MIN_KEY_SOFTNESS..=1.0f32,
            0.0f32..=1.0,
            any::<bool>(),
            proptest::option::of((
                0u8..3,
                any::<u64>(),
                0.05f32..=1.0,
                0.1f32..=4.0,
                0.1f32..=4.0
            )),
        )
            .prop_map(|(rgb, similarity, softness, despill, calibrated, model)| {
                let model = model.map(|(phase, frames, dark, light_min, light_max)| KeyModel {
                    phase: [
                        KeyModelPhase::Seeded,
                        KeyModelPhase::WarmingUp,
                        KeyModelPhase::Tracking,
                    ][usize::from(phase)],
                    frames,
                    dark,
                    light_min,
                    light_max,
                });
                ServerMessage::Key {
                    key: KeySettings {
                        key_color: KeyColor(rgb),
                        similarity,
                        softness,
                        despill,
                        calibrated,
                        model,
                    },
                }
            }),
    ]
}

proptest! {
    #[test]
    fn camera_headers_round_trip((header, payload) in arb_camera_frame()) {
        let msg = header.encode_message(&payload);
        let frame = CameraFrame::parse(&msg, &Limits::default()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let pose = header.pose.validated().map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(frame.header, CameraFrameHeader { pose, ..header });
        prop_assert_eq!(frame.payload, &payload[..]);
    }

    #[test]
    fn rendered_headers_round_trip((header, payload) in arb_rendered_frame()) {
        let msg = header.encode_message(&payload);
        let frame = RenderedFrame::parse(&msg).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(&frame.header, &header);
        prop_assert_eq!(frame.payload, &payload[..]);
    }

    #[test]
    fn client_messages_round_trip(message in arb_client_message()) {
        let parsed = ClientMessage::from_json(&message.to_json()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let expected = match message {
            ClientMessage::Pose { pose, capture_time_us } => {
                let pose = pose.validated().map_err(|e| TestCaseError::fail(e.to_string()))?;
                ClientMessage::Pose { pose, capture_time_us }
            }
            other => other,
        };
        prop_assert_eq!(parsed, expected);
    }

    #[test]
    fn server_messages_round_trip(message in arb_server_message()) {
        let parsed = ServerMessage::from_json(&message.to_json()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(parsed, message);
    }

    #[test]
    fn parsers_survive_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..256), prefix in 0usize..4) {
        // Most random bytes fail at the magic; a real prefix takes them deeper.
        let mut msg = match prefix {
            0 => Vec::new(),
            1 => b"MRDF\x01\x00\x54\x00".to_vec(),
            2 => b"MREN\x01\x00\x20\x00".to_vec(),
            _ => b"MRDR\x01\x00\x28\x00".to_vec(),
        };
        msg.extend_from_slice(&bytes);
        if let Ok(frame) = CameraFrame::parse(&msg, &Limits::default()) {
            prop_assert_eq!(frame.payload.len(), frame.header.payload_len as usize);
        }
        if let Ok(frame) = EnvironmentFrame::parse(&msg, &Limits::default()) {
            prop_assert_eq!(frame.payload.len(), frame.header.payload_len as usize);
            prop_assert!(u64::from(frame.header.width) * u64::from(frame.header.height) <= MAX_ENVIRONMENT_TEXELS);
        }
        if let Ok(frame) = RenderedFrame::parse(&msg) {
            prop_assert_eq!(frame.payload.len(), frame.header.payload_len as usize);
        }
    }

    #[test]
    fn parsers_survive_corrupted_valid_frames(
        (header, payload) in arb_camera_frame(),
        (rendered, rendered_payload) in arb_rendered_frame(),
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        keep in any::<prop::sample::Index>(),
    ) {
        for mut msg in [header.encode_message(&payload), rendered.encode_message(&rendered_payload)] {
            for (at, value) in &edits {
                let i = at.index(msg.len());
                msg[i] = *value;
            }
            let cut = keep.index(msg.len() + 1);
            for candidate in [&msg[..], &msg[..cut]] {
                if let Ok(frame) = CameraFrame::parse(candidate, &Limits::default()) {
                    prop_assert_eq!(frame.payload.len(), frame.header.payload_len as usize);
                    prop_assert!(frame.header.pose.validated().is_ok());
                }
                if let Ok(frame) = RenderedFrame::parse(candidate) {
                    prop_assert_eq!(frame.payload.len(), frame.header.payload_len as usize);
                }
            }
        }
    }

    #[test]
    fn client_text_parser_survives_arbitrary_text(text in ".{0,200}") {
        if let Err(e) = ClientMessage::from_json(&text) {
            prop_assert!(matches!(e.code(), ErrorCode::BadMessage | ErrorCode::UnknownMessage));
        }
    }
}
