//! The hello: parsed through the client messages, checked version first, and the only message
//! that opens a connection.

use crate::hello::MAX_NAME_BYTES;
use crate::{ClientMessage, ErrorCode, Hello, KeyColor};

fn code_of(text: &str) -> ErrorCode {
    ClientMessage::from_json(text)
        .expect_err("should be refused")
        .code()
}

fn hello_json(fields: &str) -> String {
    format!(
        r##"{{"type":"hello","protocol_version":1,"session":"dome","user_name":"ann","key_color":"#00ff00"{fields}}}"##
    )
}

#[test]
fn hello_parses_with_defaults() {
    // A version-1 hello still parses, as version 1.
    let m = ClientMessage::from_json(&hello_json("")).expect("valid hello");
    let v1 = Hello {
        protocol_version: 1,
        ..Hello::new("dome", "ann", KeyColor::new(0, 255, 0))
    };
    assert_eq!(m, ClientMessage::Hello(v1));
    let v2 = hello_json("").replace(r#""protocol_version":1"#, r#""protocol_version":2"#);
    assert_eq!(
        ClientMessage::from_json(&v2).expect("valid hello"),
        ClientMessage::Hello(Hello::new("dome", "ann", KeyColor::new(0, 255, 0)))
    );
}

#[test]
fn hello_field_errors_are_bad_handshake() {
    assert_eq!(
        code_of(&hello_json(r#","extra":1"#)),
        ErrorCode::BadHandshake
    );
    assert_eq!(
        code_of(&hello_json(r#","output":{"format":"jpeg","quality":0}"#)),
        ErrorCode::BadHandshake
    );
    assert_eq!(
        code_of(&hello_json(r#","output":{"format":"gif"}"#)),
        ErrorCode::BadHandshake
    );
    let bad_key = hello_json("").replace("#00ff00", "green");
    assert_eq!(code_of(&bad_key), ErrorCode::BadHandshake);
    let empty_name = hello_json("").replace(r#""ann""#, r#""""#);
    assert_eq!(code_of(&empty_name), ErrorCode::BadHandshake);
    let long_name = hello_json("").replace("ann", &"n".repeat(MAX_NAME_BYTES + 1));
    assert_eq!(code_of(&long_name), ErrorCode::BadHandshake);
    let control = hello_json("").replace("ann", "a\\nn");
    assert_eq!(code_of(&control), ErrorCode::BadHandshake);
    assert_eq!(
        code_of(r#"{"type":"hello","protocol_version":1}"#),
        ErrorCode::BadHandshake
    );
}

#[test]
fn version_is_checked_before_fields() {
    let newer = hello_json(r#","feature_from_v3":true"#)
        .replace(r#""protocol_version":1"#, r#""protocol_version":3"#);
    assert_eq!(code_of(&newer), ErrorCode::UnsupportedVersion);
    let huge = hello_json("").replace(r#""protocol_version":1"#, r#""protocol_version":70000"#);
    assert_eq!(code_of(&huge), ErrorCode::UnsupportedVersion);
    let hello = Hello {
        protocol_version: 0,
        ..Hello::new("dome", "ann", KeyColor::new(0, 0, 255))
    };
    assert_eq!(
        hello.validate().map_err(|e| e.code()),
        Err(ErrorCode::UnsupportedVersion)
    );
}

#[test]
fn only_a_hello_opens_a_connection() {
    let hello_code = |text: &str| Hello::from_json(text).expect_err("refused").code();
    assert!(Hello::from_json(&hello_json("")).is_ok());
    assert_eq!(
        hello_code(r#"{"type":"ping","nonce":1}"#),
        ErrorCode::HandshakeRequired
    );
    assert_eq!(
        hello_code(r#"{"type":"teleport"}"#),
        ErrorCode::HandshakeRequired
    );
    assert_eq!(hello_code("not json"), ErrorCode::BadMessage);
    assert_eq!(
        hello_code(&hello_json(r#","token":7"#)),
        ErrorCode::BadHandshake
    );
}
