//! Record and replay: a session served with a recorder is written to MCAP, and `replay` drives
//! the real session and render path from the file under a virtual clock. On the adapter that
//! recorded it every frame comes back byte for byte; a recording with an edit taken out does
//! not. The checked-in recording (`data/replay/three-users.mcap`) replays likewise, and reads
//! as Foxglove reads it: its images and poses in Foxglove's own schemas.
//!
//! When the renderer changes what it draws, the checked-in recording no longer matches: write
//! it again with `MRDOME_WRITE_REPLAY_FIXTURE=1 cargo nextest run -E 'test(/replay::/)'`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use mrdome_model::codec::JpegCodec;
use mrdome_model::scene::Scene;
use mrdome_protocol::client::{Client, ServerEvent};
use mrdome_protocol::{
    EnvironmentFrameHeader, Hello, KeyColor, OutputFormat, PixelFormat, Pose, ServerMessage,
};
use mrdome_server::config::FileConfig;
use mrdome_server::metrics::Metrics;
use mrdome_server::recording::{RecordSettings, Recorded, Recorder, Recording};
use mrdome_server::replay::{ReplayOptions, replay};
use mrdome_server::server::RunningServer;
use mrdome_server::state::ServerState;
use mrdome_server::world::Scenes;
use mrdome_tests::{CAPTURE_TOKEN, OPERATOR_TOKEN, next_event, repo_root, rgba_header};

const W: u32 = 160;
const H: u32 = 120;
const SCENE: &str = "scenes/bunny-table.json";

fn fixture() -> PathBuf {
    repo_root().join("tests/data/replay/three-users.mcap")
}

/// The configuration the recorded server runs: the bunny on the table (it has environment
/// light, so captures change it), with an operator and a capture token; `scene` names the
/// scene file.
fn file_config(scene: PathBuf) -> FileConfig {
    let mut file = FileConfig {
        scene,
        ..FileConfig::default()
    };
    file.sessions[0].operator_token = Some(OPERATOR_TOKEN.into());
    file.sessions[0].capture_token = Some(CAPTURE_TOKEN.into());
    file
}

async fn join(server: &RunningServer, name: &str, key: [u8; 3], token: Option<&str>) -> Client {
    let mut hello = Hello::new("demo", name, KeyColor::new(key[0], key[1], key[2]))
        .with_output(OutputFormat::Jpeg { quality: 80 });
    hello.token = token.map(str::to_owned);
    Client::connect(&server.ws_url(), hello)
        .await
        .expect("join")
        .0
}

/// A camera frame of `w` x `h`: the user's key colour (the cloth) on the left, a grey ramp
/// on the right, RGBA8.
fn video(key: [u8; 3], (w, h): (u32, u32)) -> Vec<u8> {
    (0..h)
        .flat_map(|_| 0..w)
        .flat_map(|x| {
            if x < w / 2 {
                [key[0], key[1], key[2], 255]
            } else {
                let v = u8::try_from(x * 255 / w).unwrap_or(255);
                [v, v, v, 255]
            }
        })
        .collect()
}

/// How one recorded user sends: JPEG camera frames of the size, or RGBA8 ones.
struct Camera {
    size: (u32, u32),
    payload: Vec<u8>,
    jpeg: bool,
}

impl Camera {
    fn new(key: [u8; 3], size: (u32, u32), jpeg: bool) -> Self {
        let rgba = video(key, size);
        let payload = if jpeg {
            let mut out = Vec::new();
            JpegCodec::new()
                .expect("codec")
                .encode_rgba(&rgba, size.0, size.1, 85, &mut out)
                .expect("encode");
            out
        } else {
            rgba
        };
        Self {
            size,
            payload,
            jpeg,
        }
    }

    async fn send(&self, client: &mut Client, sequence: u64, pose: Pose) {
        let mut header = rgba_header(sequence, pose, self.size);
        if self.jpeg {
            header.format = PixelFormat::Jpeg;
            header.payload_len = u32::try_from(self.payload.len()).expect("small");
        }
        client
            .send_frame(&header, &self.payload)
            .await
            .expect("send");
    }
}

/// Waits for `client`'s frame `sequence` (earlier frames, and answers, pass by).
async fn frame(client: &mut Client, sequence: u64) {
    loop {
        match next_event(client).await {
            ServerEvent::Frame(f) if f.header.sequence == sequence => return,
            ServerEvent::Frame(f) if f.header.sequence < sequence => {}
            ServerEvent::Message(ServerMessage::Error(e)) => panic!("frame {sequence}: {e:?}"),
            ServerEvent::Message(_) => {}
            other => panic!("expected frame {sequence}, got {other:?}"),
        }
    }
}

/// The next answer that is not a frame.
async fn answer(client: &mut Client) -> ServerMessage {
    loop {
        match next_event(client).await {
            ServerEvent::Message(m) => return m,
            ServerEvent::Frame(_) => {}
            other => panic!("expected an answer, got {other:?}"),
        }
    }
}

/// Serves a session with a recorder into `dir` and plays it: three viewers (one of them the
/// operator) streaming from three places, bursts that drop frames, a light added by the
/// operator, and a capture client's environment capture. Returns the recording.
async fn record(dir: &Path) -> PathBuf {
    let recorded = file_config(PathBuf::from(SCENE));
    let config = file_config(repo_root().join(SCENE))
        .validate()
        .expect("config");
    let scene = Arc::new(Scene::load(&repo_root().join(SCENE)).expect("scene"));
    // As `mrdome serve` loads them: each scene known by its file's name.
    let scenes = Scenes::load(&config).expect("scenes");
    let state = ServerState::new(config, Metrics::new());
    let settings = RecordSettings {
        dir: dir.to_owned(),
        config: toml::to_string(&recorded.redacted()).expect("config as TOML"),
        working_dir: repo_root(),
        sample_every: 3,
    };
    let recorder =
        Recorder::start(settings, Arc::clone(&state.clock), state.started).expect("recorder");
    assert!(state.record(Arc::clone(&recorder)).is_ok());
    let addr = "127.0.0.1:0".parse().expect("addr");
    let server = mrdome_server::server::start_state(addr, state, scenes)
        .await
        .expect("server");

    let keys = [[220, 30, 30], [30, 30, 220], [220, 220, 30]];
    let mut operator = join(&server, "ann", keys[0], Some(OPERATOR_TOKEN)).await;
    let mut bob = join(&server, "bob", keys[1], None).await;
    let mut cy = join(&server, "cy", keys[2], None).await;
    let mut capture = join(&server, "camera", [30, 220, 220], Some(CAPTURE_TOKEN)).await;
    let base = scene.default_pose(W, H);
    let poses: Vec<Pose> = [-0.4f32, 0.0, 0.4]
        .iter()
        .map(|dx| {
            let mut p = base;
            p.position[0] += dx;
            p
        })
        .collect();
    // Two send JPEG at one size, the third small RGBA8 frames.
    let cameras = [
        Camera::new(keys[0], (W, H), true),
        Camera::new(keys[1], (W, H), true),
        Camera::new(keys[2], (64, 48), false),
    ];
    let mut sequence = 0;
    for step in 0..9 {
        sequence += 1;
        let burst = step % 4 == 1;
        for (i, client) in [&mut operator, &mut bob, &mut cy].into_iter().enumerate() {
            if burst {
                // Two at once: the first may wait in the slot and be replaced.
                cameras[i].send(client, sequence, poses[i]).await;
            }
            cameras[i]
                .send(client, sequence + u64::from(burst), poses[i])
                .await;
        }
        sequence += u64::from(burst);
        for client in [&mut operator, &mut bob, &mut cy] {
            frame(client, sequence).await;
        }
        if step == 3 {
            let lamp = r#"{"type":"set_light","light":{"kind":"point","id":"replay-lamp","position":[0.3,1.5,0.4],"color":[1.0,0.6,0.3],"intensity":4.0,"shadows":true}}"#;
            operator.send_raw_text(lamp.into()).await.expect("send");
            assert!(matches!(
                answer(&mut operator).await,
                ServerMessage::Lights { .. }
            ));
        }
        if step == 6 {
            let (w, h) = (32, 16);
            let texels = vec![[0.2f32, 0.5, 1.5]; (w * h) as usize];
            let message = EnvironmentFrameHeader::rgb32f_message(1_000, w, h, &texels);
            capture.send_raw_binary(message).await.expect("send");
            assert!(matches!(
                answer(&mut capture).await,
                ServerMessage::Environment { .. }
            ));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    for client in [operator, bob, cy, capture] {
        client.close().await.expect("close");
    }
    server.stop().await.expect("stop");
    let files = tokio::task::spawn_blocking(move || recorder.finish())
        .await
        .expect("finish");
    assert_eq!(files.len(), 1, "{files:?}");
    files[0].clone()
}

fn options() -> ReplayOptions {
    ReplayOptions {
        root: Some(repo_root()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_three_user_session_with_a_light_edit_and_a_capture_replays_to_identical_frames()
{
    mrdome_tests::skip_without_gpu!();
    let dir = tempfile::tempdir().expect("dir");
    let path = record(dir.path()).await;
    let recording = Recording::open(&path).expect("the recording reads");
    assert_eq!(recording.truncated, None);
    assert_eq!(recording.lost, Some(0));
    // The header has the scene served, as it was.
    let served = std::fs::read_to_string(repo_root().join(SCENE)).expect("the scene");
    assert_eq!(recording.header.scene_texts.get(SCENE), Some(&served));
    assert_eq!(recording.header.session, "demo");
    // The hello's token is not in the file.
    let bytes = std::fs::read(&path).expect("read");
    assert!(
        !bytes
            .windows(OPERATOR_TOKEN.len())
            .any(|w| w == OPERATOR_TOKEN.as_bytes())
    );

    let report = replay(&recording, &options(), |_, _| {})
        .await
        .expect("replay");
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert_eq!(report.adapter, report.recorded_adapter);
    assert!(report.frames.len() >= 27, "{} frames", report.frames.len());
    assert!(report.identical(), "{report:?}");

    // The edit and the capture are in the frames: without either, the frames after it come
    // out otherwise (the edit is also in the shared state recorded after it).
    type Keep = fn(&Recorded) -> bool;
    let no_edit: Keep = |what| {
        !matches!(what, Recorded::State(_))
            && !matches!(what, Recorded::Control(text) if text.contains("set_light"))
    };
    let no_capture: Keep = |what| !matches!(what, Recorded::Environment(_));
    for keep in [no_edit, no_capture] {
        let mut edited = Recording::open(&path).expect("reads");
        edited.events.retain(|e| keep(&e.what));
        let without = replay(&edited, &options(), |_, _| {})
            .await
            .expect("replay");
        assert!(without.differing() > 0, "{without:?}");
        assert!(
            without.same() > 0,
            "the frames before it are the same: {without:?}"
        );
        assert_eq!(without.same() + without.differing(), report.frames.len());
    }

    if std::env::var_os("MRDOME_WRITE_REPLAY_FIXTURE").is_some() {
        std::fs::create_dir_all(fixture().parent().expect("dir")).expect("mkdir");
        std::fs::copy(&path, fixture()).expect("write the fixture");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_checked_in_recording_replays_to_its_recorded_frames() {
    mrdome_tests::skip_without_gpu!();
    let recording = Recording::open(&fixture()).expect("the fixture reads");
    let report = replay(&recording, &options(), |_, _| {})
        .await
        .expect("replay");
    assert_eq!(report.missing(), 0, "{report:?}");
    assert!(report.frames.len() >= 27);
    if report.adapter == report.recorded_adapter {
        assert!(report.identical(), "{report:?}");
    } else {
        // Another adapter draws otherwise; the frames with images are compared by PSNR.
        assert!(report.frames.iter().any(|f| matches!(
            f.outcome,
            mrdome_server::replay::FrameMatch::Differs { psnr_db: Some(_) }
                | mrdome_server::replay::FrameMatch::Same
        )));
    }
}

#[test]
fn the_checked_in_recording_is_foxglove_readable() {
    use mrdome_server::recording::schemas::{CompressedImage, PoseInFrame, RawImage};
    use prost::Message as _;
    let bytes = std::fs::read(fixture()).expect("read");
    let summary = mcap::read::Summary::read(&bytes)
        .expect("a summary")
        .expect("the file is finished");
    let (mut images, mut raw, mut poses) = (0, 0, 0);
    for message in mcap::MessageStream::new(&bytes).expect("messages") {
        let message = message.expect("a message");
        let schema = message.channel.schema.as_ref().map(|s| s.name.as_str());
        match schema {
            Some("foxglove.CompressedImage") => {
                let image = CompressedImage::decode(message.data.as_ref()).expect("an image");
                assert_eq!(image.format, "jpeg");
                assert!(image.data.starts_with(&[0xff, 0xd8]), "a JPEG");
                assert!(image.timestamp.is_some_and(|t| t.seconds > 1_600_000_000));
                images += 1;
            }
            Some("foxglove.RawImage") => {
                let image = RawImage::decode(message.data.as_ref()).expect("an image");
                assert_eq!(image.encoding, "rgba8");
                assert_eq!(image.data.len(), (image.step * image.height) as usize);
                raw += 1;
            }
            Some("foxglove.PoseInFrame") => {
                let pose = PoseInFrame::decode(message.data.as_ref()).expect("a pose");
                let q = pose.pose.and_then(|p| p.orientation).expect("orientation");
                let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
                assert!((norm - 1.0).abs() < 1e-3, "{norm}");
                poses += 1;
            }
            Some(other) => panic!("a schema Foxglove does not know: {other}"),
            None => assert!(
                ["json", "mrdome.camera-header", "mrdome.environment"]
                    .contains(&message.channel.message_encoding.as_str()),
                "{}",
                message.channel.message_encoding
            ),
        }
    }
    // Two users' JPEGs and the frames sent back, the third's RGBA8, and every frame's pose.
    assert!(
        images > 18 && raw >= 9 && poses >= 27,
        "{images} images, {raw} raw, {poses} poses"
    );
    assert!(!summary.chunk_indexes.is_empty());
    // Each schema is a FileDescriptorSet (protobuf): what Foxglove decodes with.
    for schema in summary.schemas.values() {
        assert_eq!(schema.encoding, "protobuf");
        prost_types::FileDescriptorSet::decode(schema.data.as_ref()).expect("a descriptor set");
    }
}

#[test]
fn a_recording_cut_short_reads_up_to_the_cut_and_other_files_are_refused() {
    let bytes = std::fs::read(fixture()).expect("read");
    let dir = tempfile::tempdir().expect("dir");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let whole = Recording::open(&fixture()).expect("reads");
    let part = Recording::open(&cut).expect("a cut recording still reads");
    assert!(part.truncated.is_some());
    assert_eq!(part.lost, None);
    assert!(!part.events.is_empty() && part.events.len() < whole.events.len());

    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").expect("write");
    let err = Recording::open(&junk).expect_err("junk is refused");
    assert!(err.to_string().contains("not an MCAP file"), "{err}");
    let missing = Recording::open(&dir.path().join("none.mcap")).expect_err("no file");
    assert!(missing.to_string().contains("cannot read"), "{missing}");
}
