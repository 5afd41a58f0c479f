//! What a client hears from the server, recorded for the browser client library's tests
//! (`web/test/fixtures/server-messages.json`): every message is taken verbatim from a real
//! session driven as a client drives one (a hello over the in-memory transport, then its
//! messages), with the fake render backend, the manual clock and paused time.
//!
//! The test records again and compares with the committed file; `MRDOME_BLESS=1` writes it
//! instead. Every [`ErrorCode`] variant must be in it: the variants are read from the enum's
//! own serde derive, so a code added later fails this test until it is recorded too.
//!
//! Nothing is masked: the recording is the same from run to run. User ids count from 1 in
//! each fresh server state, names, keys and sequences are fixed, the fake backend reports
//! zero for every render stage and the encode stage is timed on the manual clock (which no
//! scenario moves), so a rendered header's stage timings are all zero; the fake frame's
//! pixels depend on its size and sequence alone, and TurboJPEG encodes them alike each time.
//! One caveat, across machines rather than runs: the `environment` entry's coefficients are
//! sums over sines and cosines, and those of order 1 and 2 are zero but for rounding noise
//! (around 1e-16), which another platform's maths library may round otherwise; should that
//! entry alone differ on a new platform, bless again there.
//!
//! Every code is provoked by a real session, so every entry has `"provoked": true`. Not
//! recorded, having no message: the closes that come without an error (a joined session's
//! 1001 at shutdown, 4410 for a silent peer, 4412 for a slow reader, 1009 and the other
//! WebSocket breaches).

use std::fmt::Write as _;

use serde::Serialize;

use super::*;

/// The recording, from the repository's root.
const FIXTURE: &str = "web/test/fixtures/server-messages.json";

const ABOUT: &str = "Messages an mrdome server sent, recorded by server/src/session_tests/recorded.rs; regenerate with MRDOME_BLESS=1 cargo test -p mrdome-server recorded";

/// The fixture file: what the JavaScript tests read.
#[derive(Debug, Serialize)]
struct Fixture {
    about: &'static str,
    protocol_version: u16,
    messages: Vec<Entry>,
}

/// One message the server sent, and what the client had sent that it answers.
#[derive(Debug, Serialize)]
struct Entry {
    name: String,
    /// The error's code, on error messages only.
    #[serde(skip_serializing_if = "Option::is_none")]
    code: Option<ErrorCode>,
    /// Whether a real session sent it (rather than the protocol crate's serialisation).
    provoked: bool,
    /// The client's message as text, or a description of what it did.
    sent: String,
    /// A text message, verbatim.
    #[serde(skip_serializing_if = "Option::is_none")]
    text: Option<String>,
    /// A binary message's bytes, standard base64 with padding.
    #[serde(skip_serializing_if = "Option::is_none")]
    binary_base64: Option<String>,
    /// The close frame the server sent after this message, where it closed.
    #[serde(skip_serializing_if = "Option::is_none")]
    close: Option<Closed>,
}

/// A close frame as sent.
#[derive(Debug, Serialize)]
struct Closed {
    code: u16,
    reason: String,
}

/// The next thing the session sends, with its WebSocket pings answered (as a browser does)
/// and passed over: they are the WebSocket layer's, not the protocol's.
async fn next(client: &mut Client) -> Message {
    loop {
        match client.recv().await {
            Message::Ping(payload) => client.send_message(Message::Pong(payload)),
            other => return other,
        }
    }
}

/// Sends `message` as text and returns the text sent.
fn say(client: &Client, message: &ClientMessage) -> String {
    let text = message.to_json();
    client.send_text(&text);
    text
}

/// The messages recorded so far, in the order they were taken.
#[derive(Debug, Default)]
struct Recorder {
    entries: Vec<Entry>,
}

impl Recorder {
    /// Takes the next message `client` is sent, which must be text, as `name`, answering
    /// `sent`; returns it parsed.
    async fn text(&mut self, name: &str, sent: &str, client: &mut Client) -> ServerMessage {
        let text = match next(client).await {
            Message::Text(text) => text,
            other => panic!("{name}: expected a text message, got {other:?}"),
        };
        let message = ServerMessage::from_json(&text)
            .unwrap_or_else(|err| panic!("{name}: not a server message ({err}): {text}"));
        let code = match &message {
            ServerMessage::Error(error) => Some(error.code),
            _ => None,
        };
        self.entries.push(Entry {
            name: name.to_owned(),
            code,
            provoked: true,
            sent: sent.to_owned(),
            text: Some(text),
            binary_base64: None,
            close: None,
        });
        message
    }

    /// Takes the next message, which must be an error with `code`, as `name`.
    async fn error(
        &mut self,
        name: &str,
        sent: &str,
        client: &mut Client,
        code: ErrorCode,
    ) -> ErrorMessage {
        match self.text(name, sent, client).await {
            ServerMessage::Error(error) => {
                assert_eq!(error.code, code, "{name}: {error:?}");
                error
            }
            other => panic!("{name}: expected an error, got {other:?}"),
        }
    }

    /// Takes the close that follows the last message taken, which must have `code`, and waits
    /// for the session to end.
    async fn closed(&mut self, client: Client, code: u16) {
        let frame = client.closed().await;
        let last = self
            .entries
            .last_mut()
            .expect("a message the close follows");
        assert_eq!(frame.code, code, "{}: {frame:?}", last.name);
        last.close = Some(Closed {
            code: frame.code,
            reason: frame.reason,
        });
    }

    /// Takes a fatal error with `code` as `name`, then its close with `close`.
    async fn refusal(
        &mut self,
        name: &str,
        sent: &str,
        mut client: Client,
        code: ErrorCode,
        close: u16,
    ) {
        let error = self.error(name, sent, &mut client, code).await;
        assert!(error.fatal, "{name}: {error:?}");
        self.closed(client, close).await;
    }

    /// Connects to `dome`, sends `first` as the first message (described as `sent` when
    /// binary), and takes the handshake's refusal as `name`.
    async fn refused(
        &mut self,
        dome: &Dome,
        name: &str,
        first: Message,
        code: ErrorCode,
        close: u16,
    ) {
        let client = dome.connect();
        let sent = match &first {
            Message::Text(text) => text.clone(),
            Message::Binary(bytes) => format!(
                "a camera frame as the first message ({} bytes, before any hello)",
                bytes.len()
            ),
            other => panic!("{name}: no first message of the protocol: {other:?}"),
        };
        client.send_message(first);
        self.refusal(name, &sent, client, code, close).await;
    }

    /// Connects to `dome` with `hello` and takes its welcome as `name`.
    async fn hello(&mut self, dome: &Dome, name: &str, hello: Hello) -> (Client, Welcome) {
        let mut client = dome.connect();
        let sent = say(&client, &ClientMessage::Hello(hello));
        match self.text(name, &sent, &mut client).await {
            ServerMessage::Welcome(welcome) => (client, welcome),
            other => panic!("{name}: expected a welcome, got {other:?}"),
        }
    }

    /// Takes the next message, which must be a rendered frame of `format` and `sequence`, as
    /// `name`.
    async fn rendered(
        &mut self,
        name: &str,
        sent: &str,
        client: &mut Client,
        format: PixelFormat,
        sequence: u64,
    ) {
        let bytes = match next(client).await {
            Message::Binary(bytes) => bytes,
            other => panic!("{name}: expected a rendered frame, got {other:?}"),
        };
        let frame = RenderedFrame::parse(&bytes).expect("a rendered frame");
        assert_eq!(
            (frame.header.format, frame.header.sequence),
            (format, sequence),
            "{name}"
        );
        // The timings; the values after them report on the frame (its ambiguity is measured
        // from the second camera frame of a user on).
        assert!(
            frame.header.stage_us[..6].iter().all(|&us| us == 0),
            "{name}: the fake backend and the manual clock time nothing: {:?}",
            frame.header.stage_us
        );
        self.entries.push(Entry {
            name: name.to_owned(),
            code: None,
            provoked: true,
            sent: sent.to_owned(),
            text: None,
            binary_base64: Some(base64(&bytes)),
            close: None,
        });
    }

    /// The entries in the fixture's order: the welcomes, the other messages, then the errors
    /// by code in the enum's order (each group in the order it was recorded).
    fn into_fixture(mut self, codes: &[ErrorCode]) -> Fixture {
        self.entries.sort_by_key(|entry| match entry.code {
            Some(code) => (2, codes.iter().position(|c| *c == code)),
            None if entry.name.starts_with("welcome") => (0, None),
            None => (1, None),
        });
        Fixture {
            about: ABOUT,
            protocol_version: PROTOCOL_VERSION,
            messages: self.entries,
        }
    }
}

/// A description of camera frame `sequence`, as [`frame`] makes it, changed by `change`.
fn camera(sequence: u64, change: &str) -> String {
    format!("camera frame {sequence} (MRDF, {W}x{H} rgba8, {change})")
}

/// Standard base64 (RFC 4648, with padding).
fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let byte = |i: usize| u32::from(chunk.get(i).copied().unwrap_or(0));
        let n = (byte(0) << 16) | (byte(1) << 8) | byte(2);
        for i in 0..4 {
            if i <= chunk.len() {
                let sextet = (n >> (18 - 6 * i)) & 63;
                out.push(char::from(ALPHABET[sextet as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A deserializer that only listens: handed to an enum's derived `Deserialize`, it keeps the
/// names of all its variants (serde passes them to `deserialize_enum`) and refuses the rest.
#[derive(Debug)]
struct VariantNames<'a>(&'a mut Vec<&'static str>);

impl<'de> serde::Deserializer<'de> for VariantNames<'_> {
    type Error = serde::de::value::Error;

    fn deserialize_any<V: serde::de::Visitor<'de>>(self, _: V) -> Result<V::Value, Self::Error> {
        Err(serde::de::Error::custom(
            "only an enum's variant names are wanted",
        ))
    }

    fn deserialize_enum<V: serde::de::Visitor<'de>>(
        self,
        _name: &'static str,
        variants: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Self::Error> {
        self.0.extend_from_slice(variants);
        Err(serde::de::Error::custom(
            "only the variant names were wanted",
        ))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map struct identifier
        ignored_any
    }
}

/// Every variant of [`ErrorCode`], in declaration order, from its own serde derive: a new
/// variant is among them with no change here.
fn every_code() -> Vec<ErrorCode> {
    let mut names = Vec::new();
    let listened = <ErrorCode as serde::Deserialize>::deserialize(VariantNames(&mut names));
    assert!(listened.is_err(), "the listener deserializes nothing");
    names
        .iter()
        .map(|name| {
            serde_json::from_value(serde_json::Value::from(*name)).expect("a variant's own name")
        })
        .collect()
}

/// Connects and joins `demo` as `name` with `key`, frames as RGBA8, outside the recording.
async fn joined(dome: &Dome, name: &str, key: KeyColor, token: Option<&str>) -> (Client, Welcome) {
    let mut client = dome.connect();
    let mut hello = Hello::new("demo", name, key).with_output(OutputFormat::Rgba8);
    hello.token = token.map(str::to_owned);
    client.send(&ClientMessage::Hello(hello));
    match client.message().await {
        ServerMessage::Welcome(welcome) => (client, welcome),
        other => panic!("expected a welcome, got {other:?}"),
    }
}

/// A welcome for each role, and a version-1 client's.
async fn welcomes(rec: &mut Recorder) {
    let dome = Dome::new();
    let mut clients = Vec::new();
    let roles = [
        (Role::Visitor, None),
        (Role::Operator, Some(OPERATOR)),
        (Role::Display, Some(DISPLAY)),
        (Role::Capture, Some(CAPTURE)),
    ];
    for (i, (role, token)) in roles.into_iter().enumerate() {
        let mut hello = Hello::new("demo", role.as_str(), DEFAULT_PALETTE[i]);
        hello.token = token.map(str::to_owned);
        let (client, welcome) = rec.hello(&dome, &format!("welcome {role}"), hello).await;
        assert_eq!(welcome.role, Some(role));
        clients.push(client);
    }
    // Even with the operator's token: version 1 knows no roles.
    let old = v1_hello("old", DEFAULT_PALETTE[4], Some(OPERATOR));
    let (_old, welcome) = rec.hello(&dome, "welcome version 1", old).await;
    assert_eq!((welcome.protocol_version, welcome.role), (1, None));
}

/// Every refusal of a hello, each followed by its close.
async fn handshake_refusals(rec: &mut Recorder) {
    let dome = Dome::new();
    let hello = |hello: Hello| Message::Text(ClientMessage::Hello(hello).to_json());
    let mut v3 = Hello::new("demo", "x", GREEN);
    v3.protocol_version = PROTOCOL_VERSION + 1;
    rec.refused(
        &dome,
        "error unsupported_version",
        hello(v3),
        ErrorCode::UnsupportedVersion,
        close::UNSUPPORTED_VERSION,
    )
    .await;
    rec.refused(
        &dome,
        "error unknown_session",
        hello(Hello::new("nowhere", "x", GREEN)),
        ErrorCode::UnknownSession,
        close::UNKNOWN_SESSION,
    )
    .await;
    rec.refused(
        &dome,
        "error unauthorized",
        hello(Hello::new("locked", "x", GREEN)),
        ErrorCode::Unauthorized,
        close::UNAUTHORIZED,
    )
    .await;
    rec.refused(
        &dome,
        "error unauthorized (wrong token)",
        hello(Hello::new("locked", "x", GREEN).with_token("wrong")),
        ErrorCode::Unauthorized,
        close::UNAUTHORIZED,
    )
    .await;
    rec.refused(
        &dome,
        "error bad_handshake",
        hello(Hello::new("demo", "", GREEN)),
        ErrorCode::BadHandshake,
        close::BAD_REQUEST,
    )
    .await;
    rec.refused(
        &dome,
        "error bad_handshake (key colour without chroma)",
        hello(Hello::new("demo", "grey", KeyColor::new(128, 128, 128))),
        ErrorCode::BadHandshake,
        close::BAD_REQUEST,
    )
    .await;
    rec.refused(
        &dome,
        "error handshake_required",
        Message::Text(ClientMessage::Ping { nonce: 1 }.to_json()),
        ErrorCode::HandshakeRequired,
        close::BAD_REQUEST,
    )
    .await;
    rec.refused(
        &dome,
        "error handshake_required (binary first)",
        Message::Binary(Bytes::from(frame(1))),
        ErrorCode::HandshakeRequired,
        close::BAD_REQUEST,
    )
    .await;
    rec.refused(
        &dome,
        "error bad_message (handshake)",
        Message::Text("{\"type\":\"hello\"".into()),
        ErrorCode::BadMessage,
        close::BAD_REQUEST,
    )
    .await;

    // Nothing sent: refused once the handshake timeout has passed on paused time.
    let mut client = dome.connect();
    let started = tokio::time::Instant::now();
    let sent = "nothing, for the handshake timeout (0.5 s here)";
    let error = rec
        .error(
            "error handshake_timeout",
            sent,
            &mut client,
            ErrorCode::HandshakeTimeout,
        )
        .await;
    assert!(error.fatal);
    assert_eq!(started.elapsed(), Duration::from_millis(500));
    rec.closed(client, close::HANDSHAKE_TIMEOUT).await;

    // A key colour near a joined user's.
    let (_ann, _) = joined(&dome, "ann", GREEN, None).await;
    rec.refused(
        &dome,
        "error key_conflict",
        hello(Hello::new("demo", "bo", KeyColor::new(20, 210, 80))),
        ErrorCode::KeyConflict,
        close::BAD_REQUEST,
    )
    .await;

    // A render side still starting.
    let client = dome.connect_to(|| None);
    let sent = say(
        &client,
        &ClientMessage::Hello(Hello::new("demo", "early", DEFAULT_PALETTE[1])),
    );
    rec.refusal(
        "error internal",
        &sent,
        client,
        ErrorCode::Internal,
        close::INTERNAL,
    )
    .await;

    // A full server.
    let full = Dome::with(
        FileConfig {
            max_users: 1,
            ..FileConfig::default()
        }
        .validate()
        .expect("valid"),
    );
    let (_first, _) = joined(&full, "first", GREEN, None).await;
    rec.refused(
        &full,
        "error server_full",
        hello(Hello::new("demo", "second", DEFAULT_PALETTE[1])),
        ErrorCode::ServerFull,
        close::SERVER_FULL,
    )
    .await;

    // A server shutting down, to a connection waiting for its hello.
    let stopping = Dome::new();
    stopping.state.stop.cancel();
    let client = stopping.connect();
    let sent = "nothing yet: the server began shutting down before the hello";
    rec.refusal(
        "error shutting_down",
        sent,
        client,
        ErrorCode::ShuttingDown,
        close::GOING_AWAY,
    )
    .await;
}

/// A visitor's session in the lamp room: the answers to its control messages and frames, the
/// refusals of its bad ones, and at last its removal by the operator.
async fn a_visitors_session(rec: &mut Recorder) {
    let dome = Dome::serving(&lamp_room());
    let (mut ann, welcome) = joined(&dome, "ann", GREEN, None).await;

    let sent = say(&ann, &ClientMessage::Ping { nonce: 42 });
    rec.text("pong", &sent, &mut ann).await;

    // Frames, raw and then as JPEG.
    let sent = say(
        &ann,
        &ClientMessage::SetOutput {
            output: OutputFormat::Rgba8,
        },
    );
    rec.text("output rgba8", &sent, &mut ann).await;
    ann.send_binary(frame(1));
    let sent = camera(1, "capture time 16667 us, every byte 90");
    rec.rendered("rendered rgba8", &sent, &mut ann, PixelFormat::Rgba8, 1)
        .await;
    let jpeg = OutputFormat::Jpeg { quality: 80 };
    let sent = say(&ann, &ClientMessage::SetOutput { output: jpeg });
    rec.text("output jpeg", &sent, &mut ann).await;
    ann.send_binary(frame(2));
    let sent = camera(2, "capture time 33334 us, every byte 90");
    rec.rendered("rendered jpeg", &sent, &mut ann, PixelFormat::Jpeg, 2)
        .await;

    let update = ColorTransferUpdate {
        variance_blend: Some(0.25),
        stride: Some(4),
        per_object: Some(true),
        ..Default::default()
    };
    let sent = say(&ann, &ClientMessage::SetColorTransfer(update));
    rec.text("color_transfer", &sent, &mut ann).await;

    let blue = KeyUpdate {
        key_color: Some(KeyColor::new(30, 60, 220)),
        similarity: Some(0.3),
        ..Default::default()
    };
    let sent = say(&ann, &ClientMessage::SetKey(blue));
    rec.text("key from set_key", &sent, &mut ann).await;

    // Unevenly lit green cloth, as the next frame after calibrate_key.
    let calibrate = say(&ann, &ClientMessage::CalibrateKey {});
    let cloth: Vec<u8> = (0..W * H)
        .flat_map(|i| {
            let shade = 0.75 + 0.25 * f64::from(i % W) / f64::from(W);
            [0, (200.0 * shade) as u8, (60.0 * shade) as u8, 255]
        })
        .collect();
    ann.send_binary(header(3, pose()).encode_message(&cloth));
    let sent = format!(
        "{calibrate}, then {}",
        camera(3, "unevenly lit green cloth")
    );
    match rec.text("key from calibrate_key", &sent, &mut ann).await {
        ServerMessage::Key { key } => assert!(key.calibrated),
        other => panic!("expected the calibrated key, got {other:?}"),
    }
    assert_eq!(ann.frame().await.0.sequence, 3, "the cloth is rendered too");

    let sent = say(&ann, &ClientMessage::GetLights {});
    rec.text("lights", &sent, &mut ann).await;

    let pose_message = say(
        &ann,
        &ClientMessage::Pose {
            pose: pose_from([0.0, 0.25, 3.0], [0.0, 0.25, 0.0]),
            capture_time_us: 0,
        },
    );
    let pick = say(&ann, &ClientMessage::Pick { pixel: None });
    let sent = format!("{pose_message}, then {pick}");
    match rec.text("picked hit", &sent, &mut ann).await {
        ServerMessage::Picked { hit: Some(hit) } => assert_eq!(hit.id, "box"),
        other => panic!("expected the box, got {other:?}"),
    }
    let sent = say(
        &ann,
        &ClientMessage::Pick {
            pixel: Some([0.5, 0.5]),
        },
    );
    match rec.text("picked miss", &sent, &mut ann).await {
        ServerMessage::Picked { hit: None } => {}
        other => panic!("expected nothing, got {other:?}"),
    }

    // Refusals the session goes on after.
    for (name, text, code) in [
        ("error bad_message", "{not json", ErrorCode::BadMessage),
        (
            "error unknown_message",
            r#"{"type":"dance"}"#,
            ErrorCode::UnknownMessage,
        ),
    ] {
        ann.send_text(text);
        let error = rec.error(name, text, &mut ann, code).await;
        assert!(!error.fatal, "{name}");
    }
    let spot: LightSpec = serde_json::from_str(
        r#"{"kind":"spot","id":"spot","position":[0,2,1],"direction":[0,-1,0],"color":[1,1,1],"intensity":3,"beam_degrees":40}"#,
    )
    .expect("a spot");
    let sent = say(&ann, &ClientMessage::SetLight { light: spot });
    rec.error("error forbidden", &sent, &mut ann, ErrorCode::Forbidden)
        .await;

    let valid = frame(7);
    let with = |offset: usize, bytes: &[u8]| {
        let mut m = valid.clone();
        m[offset..offset + bytes.len()].copy_from_slice(bytes);
        m
    };
    let mut big = header(8, pose());
    let limits = dome.state.config.limits;
    (big.width, big.height) = (limits.max_width, limits.max_height);
    big.payload_len = 16;
    let frames: Vec<(&str, String, Vec<u8>, ErrorCode)> = vec![
        (
            "error bad_header",
            camera(7, "its magic XXXX"),
            with(0, b"XXXX"),
            ErrorCode::BadHeader,
        ),
        (
            "error unsupported_version (camera frame header)",
            camera(7, "its header version 2"),
            with(4, &2u16.to_le_bytes()),
            ErrorCode::UnsupportedVersion,
        ),
        (
            "error bad_dimensions",
            camera(7, "its width 0"),
            with(72, &0u32.to_le_bytes()),
            ErrorCode::BadDimensions,
        ),
        (
            "error payload_mismatch",
            camera(7, "its payload 10 bytes short of its length"),
            valid[..valid.len() - 10].to_vec(),
            ErrorCode::PayloadMismatch,
        ),
        (
            "error bad_pose",
            camera(7, "its orientation the zero quaternion"),
            with(36, &[0u8; 16]),
            ErrorCode::BadPose,
        ),
        (
            "error frame_too_large",
            format!(
                "camera frame 8 (MRDF, {}x{} rgba8, more pixels than max_frame_pixels, a 16-byte payload)",
                big.width, big.height
            ),
            big.encode_message(&[0u8; 16]),
            ErrorCode::FrameTooLarge,
        ),
    ];
    for (name, sent, bytes, code) in frames {
        ann.send_binary(bytes);
        let error = rec.error(name, &sent, &mut ann, code).await;
        assert!(!error.fatal, "{name}");
    }

    // A display sends no camera.
    let (mut wall, _) = joined(&dome, "wall", DEFAULT_PALETTE[1], Some(DISPLAY)).await;
    wall.send_frame(7, pose());
    let sent = camera(7, "from a display");
    let error = rec
        .error(
            "error forbidden (a display's camera frame)",
            &sent,
            &mut wall,
            ErrorCode::Forbidden,
        )
        .await;
    assert_eq!(error.sequence, Some(7));

    // set_key held to the other users' keys: the display's counts for nothing, so a second
    // visitor is joined to conflict with.
    let (mut bo, _) = joined(&dome, "bo", DEFAULT_PALETTE[2], None).await;
    let anns_key = dome
        .state
        .users()
        .into_iter()
        .find(|(_, u)| u.name == "ann")
        .expect("ann is in")
        .1
        .key_color;
    let sent = say(
        &bo,
        &ClientMessage::SetKey(KeyUpdate {
            key_color: Some(anns_key),
            ..KeyUpdate::default()
        }),
    );
    let error = rec
        .error(
            "error key_conflict (set_key)",
            &sent,
            &mut bo,
            ErrorCode::KeyConflict,
        )
        .await;
    assert!(!error.fatal);

    // The operator removes Ann through the API.
    let path = format!("users/{}", welcome.user_id);
    let (status, _) = dome.operate("DELETE", &path, "").await;
    assert_eq!(status, 204);
    let sent = format!(
        "nothing: the operator sent DELETE /api/v1/sessions/demo/users/{}",
        welcome.user_id
    );
    rec.refusal(
        "error removed",
        &sent,
        ann,
        ErrorCode::Removed,
        close::REMOVED,
    )
    .await;
}

/// An operator's edit the store refuses: a recoverable `internal`.
async fn a_store_that_refuses(rec: &mut Recorder) {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let dome = Dome::stored(&lamp_room(), tmp.path());
    let (mut ann, _) = joined(&dome, "ann", GREEN, Some(OPERATOR)).await;
    // Another writer on the same data directory makes the world's revision stale.
    Store::open(tmp.path())
        .expect("opens")
        .commit("demo", None, &SharedState::default())
        .expect("commits");
    let sent = say(
        &ann,
        &ClientMessage::SetLight {
            light: spot("spot", 3.0),
        },
    );
    let error = rec
        .error(
            "error internal (the store refused an edit)",
            &sent,
            &mut ann,
            ErrorCode::Internal,
        )
        .await;
    assert!(!error.fatal);
}

/// A capture client's environment captures in a scene with environment light.
async fn environment_captures(rec: &mut Recorder) {
    let coefficients = vec![[0.5f64; 3]; 9];
    let json = serde_json::json!({
        "name": "lit",
        "environment": { "coefficients": coefficients, "window": "none" },
    });
    let scene = Scene::from_json_str(&json.to_string(), Path::new(".")).expect("scene");
    let dome = Dome::serving(&scene);
    let (mut cap, _) = joined(&dome, "cap", GREEN, Some(CAPTURE)).await;
    let capture = |time: u64, what: &str| {
        format!("environment capture (MRDE, 64x32 rgb32f, capture time {time} us, {what})")
    };
    cap.send_binary(uniform_capture(1_000, [2.0; 3]));
    let sent = capture(1_000, "every texel 2.0");
    match rec.text("environment", &sent, &mut cap).await {
        ServerMessage::Environment { order: 2, .. } => {}
        other => panic!("expected the environment, got {other:?}"),
    }
    let mut texels = vec![[1.0f32; 3]; 64 * 32];
    texels[100][1] = f32::NAN;
    cap.send_binary(EnvironmentFrameHeader::rgb32f_message(
        2_000, 64, 32, &texels,
    ));
    let sent = capture(2_000, "every texel 1.0 but one NaN");
    rec.error(
        "error undecodable_image",
        &sent,
        &mut cap,
        ErrorCode::UndecodableImage,
    )
    .await;
    // Three at once are taken (the NaN one among them); the fourth at the same instant is not.
    cap.send_binary(uniform_capture(3_000, [1.0; 3]));
    assert!(matches!(
        cap.message().await,
        ServerMessage::Environment { .. }
    ));
    cap.send_binary(uniform_capture(3_001, [1.0; 3]));
    let sent = capture(
        3_001,
        "every texel 1.0, the fourth capture at the same instant",
    );
    rec.error(
        "error rate_limited",
        &sent,
        &mut cap,
        ErrorCode::RateLimited,
    )
    .await;
}

/// The fixture as it is written: pretty JSON with a trailing newline.
fn render(fixture: &Fixture) -> String {
    let mut json = serde_json::to_string_pretty(fixture).expect("the fixture serialises");
    json.push('\n');
    json
}

/// Where the committed and the recorded text first differ, for the failure message.
fn first_difference(committed: &str, recorded: &str) -> String {
    let mut out = String::new();
    let (mut old, mut new) = (committed.lines(), recorded.lines());
    for line in 1.. {
        match (old.next(), new.next()) {
            (None, None) => break,
            (a, b) if a == b => {}
            (a, b) => {
                let show = |l: Option<&str>| {
                    l.map_or_else(
                        || "(end of file)".to_owned(),
                        |l| l.chars().take(200).collect(),
                    )
                };
                write!(
                    out,
                    "line {line}: committed {:?}, recorded {:?}",
                    show(a),
                    show(b)
                )
                .expect("writes to a string");
                break;
            }
        }
    }
    out
}

#[test]
fn base64_is_rfc_4648s() {
    let cases = [
        ("", ""),
        ("f", "Zg=="),
        ("fo", "Zm8="),
        ("foo", "Zm9v"),
        ("foob", "Zm9vYg=="),
        ("fooba", "Zm9vYmE="),
        ("foobar", "Zm9vYmFy"),
    ];
    for (plain, encoded) in cases {
        assert_eq!(base64(plain.as_bytes()), encoded, "{plain}");
    }
    assert_eq!(base64(&[0xFB, 0xFF]), "+/8=");
}

#[tokio::test(start_paused = true)]
async fn the_recorded_server_messages_are_what_the_server_sends() {
    let mut rec = Recorder::default();
    welcomes(&mut rec).await;
    handshake_refusals(&mut rec).await;
    a_visitors_session(&mut rec).await;
    a_store_that_refuses(&mut rec).await;
    environment_captures(&mut rec).await;

    let codes = every_code();
    let missing: Vec<&str> = codes
        .iter()
        .filter(|code| !rec.entries.iter().any(|e| e.code == Some(**code)))
        .map(|code| code.as_str())
        .collect();
    assert!(
        missing.is_empty(),
        "no recorded error for the codes {missing:?}: provoke each in {} (or, where no \
         session can send it, add the protocol crate's serialisation with \"provoked\": false)",
        file!()
    );
    // The protocol crate's own list agrees (a fixed-size array, kept by hand).
    assert_eq!(
        codes,
        ErrorCode::ALL,
        "ErrorCode::ALL lists every variant, in order"
    );
    for entry in &rec.entries {
        if entry.close.is_some() {
            let text = entry
                .text
                .as_deref()
                .expect("a close follows a text message");
            let fatal =
                matches!(ServerMessage::from_json(text), Ok(ServerMessage::Error(e)) if e.fatal);
            assert!(fatal, "{}: a close follows only a fatal error", entry.name);
        }
    }
    let mut names: Vec<&str> = rec.entries.iter().map(|e| e.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(
        names.len(),
        rec.entries.len(),
        "every entry's name is its own"
    );

    let recorded = render(&rec.into_fixture(&codes));
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(FIXTURE);
    if std::env::var_os("MRDOME_BLESS").is_some_and(|v| v == "1") {
        let dir = path.parent().expect("the fixture's directory");
        std::fs::create_dir_all(dir).expect("creates the fixture's directory");
        std::fs::write(&path, &recorded).expect("writes the fixture");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_else(|err| {
        panic!("{FIXTURE} cannot be read ({err}); regenerate with MRDOME_BLESS=1 cargo test -p mrdome-server recorded")
    });
    assert!(
        committed == recorded,
        "{FIXTURE} differs from what the server sends now ({}); regenerate with MRDOME_BLESS=1 \
         cargo test -p mrdome-server recorded",
        first_difference(&committed, &recorded)
    );
}
