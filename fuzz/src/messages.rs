//! The JSON messages: client messages as the server parses them (the first one as a hello,
//! then any message), server messages as the client parses them. A WebSocket text message is
//! UTF-8, so bytes that are not are no input here.

use std::mem::discriminant;

use mrdome_protocol::{ClientMessage, ErrorMessage, Hello, Phase, ServerMessage};

use crate::frames::answer_parses;

/// A client's text message, as the handshake's first message and as any later one: accepted,
/// it serialises to a message that parses again as the same kind; refused, the server's answer
/// reaches the client intact.
pub fn client_message(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    match Hello::from_json(text) {
        Ok(hello) => {
            let again = ClientMessage::Hello(hello).to_json();
            assert!(
                Hello::from_json(&again).is_ok(),
                "an accepted hello serialises to {again}, which is refused"
            );
        }
        Err(err) => answer_parses(&ErrorMessage::from_protocol_error(&err, Phase::Handshake)),
    }
    match ClientMessage::from_json(text) {
        Ok(message) => {
            let again = message.to_json();
            match ClientMessage::from_json(&again) {
                Ok(back) => assert_eq!(back.kind(), message.kind()),
                Err(err) => panic!("an accepted message serialises to {again}, refused: {err}"),
            }
            true
        }
        Err(err) => {
            answer_parses(&ErrorMessage::from_protocol_error(&err, Phase::Session));
            false
        }
    }
}

/// A server's text message as the client parses it: accepted, it serialises to a message that
/// parses again as the same kind.
pub fn server_message(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(message) = ServerMessage::from_json(text) else {
        return false;
    };
    let again = message.to_json();
    match ServerMessage::from_json(&again) {
        Ok(back) => assert_eq!(discriminant(&back), discriminant(&message), "{again}"),
        // A number past f32's range parses as infinity, which JSON cannot hold: it is written
        // as null, so that message alone does not parse again. The server never sends one.
        Err(err) if again.contains("null") && err.message().contains("null") => {}
        Err(err) => panic!("a parsed message serialises to {again}, refused: {err}"),
    }
    true
}
