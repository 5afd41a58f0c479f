//! The async client that synthetic clients, the load generator and end-to-end tests use to talk
//! to a server: it does the handshake (hello, then welcome or a refusal), sends camera frames
//! and control messages, and turns what the server sends into [`ServerEvent`]s. WebSocket pings
//! are answered by tungstenite while the client reads. A connection can be
//! [`split`](Client::split) into a sender and a receiver so that frames go out at their own rate
//! while replies are read concurrently.

use std::time::Duration;

use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpStream;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tokio_tungstenite::tungstenite::{self, Message};
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

pub use tokio_tungstenite::tungstenite::Bytes;

use crate::error::ErrorCode;
use crate::frame::{CameraFrameHeader, RenderedFrame, RenderedFrameHeader};
use crate::messages::{ClientMessage, Hello, ServerMessage, Welcome};
use crate::version::HANDSHAKE_TIMEOUT;

type Socket = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// How long to wait for the server's half of a close handshake before giving up on it. The
/// connection is over either way; this only decides whether it ends cleanly.
const CLOSE_WAIT: Duration = Duration::from_secs(2);

/// Connection settings.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Limit on connecting, upgrading and receiving the welcome, all together.
    pub handshake_timeout: Duration,
    /// Largest message accepted from the server. Rendered RGBA8 frames are width * height * 4
    /// bytes in one message, so the default allows a 4096x4096 frame with room to spare.
    pub max_message_bytes: usize,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            handshake_timeout: HANDSHAKE_TIMEOUT,
            max_message_bytes: 128 << 20,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("could not connect to {url}: {source}")]
    Connect {
        url: String,
        #[source]
        source: Box<tungstenite::Error>,
    },
    /// The server answered the hello with an error (and then, normally, a close).
    #[error("server refused the connection ({code}): {message}")]
    Refused {
        code: ErrorCode,
        message: String,
        close_code: Option<u16>,
    },
    /// The server sent something that does not parse or does not belong where it came.
    #[error("server broke the protocol: {0}")]
    Protocol(String),
    #[error("websocket error: {0}")]
    WebSocket(#[source] Box<tungstenite::Error>),
    /// The connection is closed; `code` is the server's close code when it sent one.
    #[error("connection closed (code {code:?}) {reason}")]
    Closed { code: Option<u16>, reason: String },
    #[error("{what} timed out after {after:?}")]
    Timeout { what: &'static str, after: Duration },
}

impl From<tungstenite::Error> for ClientError {
    fn from(error: tungstenite::Error) -> Self {
        match error {
            tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed => {
                Self::Closed {
                    code: None,
                    reason: String::new(),
                }
            }
            other => Self::WebSocket(Box::new(other)),
        }
    }
}

/// Something the server sent.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerEvent {
    Frame(OwnedRenderedFrame),
    Message(ServerMessage),
    /// The server closed the connection. Further reads return [`ClientError::Closed`].
    Closed {
        code: Option<u16>,
        reason: String,
    },
}

/// A rendered frame that owns its message; `payload` shares the received buffer, uncopied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OwnedRenderedFrame {
    pub header: RenderedFrameHeader,
    pub payload: Bytes,
}

/// A connected, welcomed client.
#[derive(Debug)]
pub struct Client {
    sender: ClientSender,
    receiver: ClientReceiver,
}

/// The sending half of a [`Client`].
#[derive(Debug)]
pub struct ClientSender {
    sink: SplitSink<Socket, Message>,
}

/// The receiving half of a [`Client`]; reading also answers the server's WebSocket pings.
#[derive(Debug)]
pub struct ClientReceiver {
    stream: SplitStream<Socket>,
}

impl Client {
    /// Connects to `url` (`ws://host:port/ws`), sends `hello` and waits for the welcome, with
    /// the default [`ClientConfig`].
    ///
    /// # Errors
    /// [`ClientError::Refused`] when the server answers with an error, `Timeout` when the
    /// handshake takes longer than 10 s, otherwise the connection or protocol failure.
    pub async fn connect(url: &str, hello: Hello) -> Result<(Self, Welcome), ClientError> {
        Self::connect_with(url, hello, &ClientConfig::default()).await
    }

    /// [`Self::connect`] with explicit settings.
    ///
    /// # Errors
    /// As for [`Self::connect`].
    pub async fn connect_with(
        url: &str,
        hello: Hello,
        config: &ClientConfig,
    ) -> Result<(Self, Welcome), ClientError> {
        let deadline = Instant::now() + config.handshake_timeout;
        let timed_out = |_| ClientError::Timeout {
            what: "handshake",
            after: config.handshake_timeout,
        };
        let ws_config = WebSocketConfig::default()
            .max_message_size(Some(config.max_message_bytes))
            .max_frame_size(Some(config.max_message_bytes));
        // Nagle off: frames are latency-bound, and small control messages must not wait.
        let connecting = tokio_tungstenite::connect_async_with_config(url, Some(ws_config), true);
        let (socket, _response) = tokio::time::timeout_at(deadline, connecting)
            .await
            .map_err(timed_out)?
            .map_err(|e| ClientError::Connect {
                url: url.to_owned(),
                source: Box::new(e),
            })?;
        let (sink, stream) = socket.split();
        let mut client = Self {
            sender: ClientSender { sink },
            receiver: ClientReceiver { stream },
        };
        // The server answers in the version the hello speaks (normally this crate's).
        let asked = hello.protocol_version;
        let greeting = async {
            client.send(&ClientMessage::Hello(hello)).await?;
            client.receiver.next_event().await
        };
        match tokio::time::timeout_at(deadline, greeting)
            .await
            .map_err(timed_out)??
        {
            ServerEvent::Message(ServerMessage::Welcome(welcome))
                if welcome.protocol_version == asked =>
            {
                Ok((client, welcome))
            }
            ServerEvent::Message(ServerMessage::Welcome(welcome)) => {
                Err(ClientError::Protocol(format!(
                    "server welcomed with protocol version {}, this client's hello spoke {asked}",
                    welcome.protocol_version
                )))
            }
            ServerEvent::Message(ServerMessage::Error(error)) => {
                // The close that follows a refusal carries the close code; it is worth a short
                // wait, but the refusal stands whether or not it comes.
                let close_code = tokio::time::timeout(CLOSE_WAIT, client.receiver.close_code())
                    .await
                    .ok()
                    .flatten();
                Err(ClientError::Refused {
                    code: error.code,
                    message: error.message,
                    close_code,
                })
            }
            ServerEvent::Closed { code, reason } => Err(ClientError::Closed { code, reason }),
            other => Err(ClientError::Protocol(format!(
                "expected welcome or error, got {}",
                describe(&other)
            ))),
        }
    }

    pub async fn send(&mut self, message: &ClientMessage) -> Result<(), ClientError> {
        self.sender.send(message).await
    }

    /// Sends a camera frame: `header` followed by `payload` in one binary message.
    pub async fn send_frame(
        &mut self,
        header: &CameraFrameHeader,
        payload: &[u8],
    ) -> Result<(), ClientError> {
        self.sender.send_frame(header, payload).await
    }

    /// Sends bytes as a binary message unchanged, for tests of malformed frames.
    pub async fn send_raw_binary(&mut self, bytes: Vec<u8>) -> Result<(), ClientError> {
        self.sender.send_raw_binary(bytes).await
    }

    /// Sends text as a text message unchanged, for tests of malformed JSON.
    pub async fn send_raw_text(&mut self, text: String) -> Result<(), ClientError> {
        self.sender.send_raw_text(text).await
    }

    /// The next frame, message or close from the server.
    pub async fn next_event(&mut self) -> Result<ServerEvent, ClientError> {
        self.receiver.next_event().await
    }

    /// Says bye, closes with 1000 and waits briefly for the server to finish the close.
    pub async fn close(self) -> Result<(), ClientError> {
        let Self {
            sender,
            mut receiver,
        } = self;
        sender.close().await?;
        receiver.drain().await;
        Ok(())
    }

    pub fn split(self) -> (ClientSender, ClientReceiver) {
        (self.sender, self.receiver)
    }
}

impl ClientSender {
    pub async fn send(&mut self, message: &ClientMessage) -> Result<(), ClientError> {
        self.send_raw_text(message.to_json()).await
    }

    pub async fn send_frame(
        &mut self,
        header: &CameraFrameHeader,
        payload: &[u8],
    ) -> Result<(), ClientError> {
        self.send_raw_binary(header.encode_message(payload)).await
    }

    pub async fn send_raw_binary(&mut self, bytes: Vec<u8>) -> Result<(), ClientError> {
        Ok(self.sink.send(Message::binary(bytes)).await?)
    }

    pub async fn send_raw_text(&mut self, text: String) -> Result<(), ClientError> {
        Ok(self.sink.send(Message::text(text)).await?)
    }

    /// Says bye and closes with 1000. If the server has already closed, that is success.
    pub async fn close(mut self) -> Result<(), ClientError> {
        let goodbye = async {
            self.send(&ClientMessage::Bye {}).await?;
            let frame = CloseFrame {
                code: CloseCode::Normal,
                reason: "bye".into(),
            };
            self.sink.send(Message::Close(Some(frame))).await?;
            Ok(self.sink.close().await?)
        };
        match goodbye.await {
            Err(ClientError::Closed { .. }) => Ok(()),
            result => result,
        }
    }
}

impl ClientReceiver {
    pub async fn next_event(&mut self) -> Result<ServerEvent, ClientError> {
        loop {
            let Some(message) = self.stream.next().await else {
                return Err(ClientError::Closed {
                    code: None,
                    reason: "connection ended".to_owned(),
                });
            };
            match message? {
                Message::Text(text) => {
                    return ServerMessage::from_json(&text)
                        .map(ServerEvent::Message)
                        .map_err(|e| ClientError::Protocol(e.to_string()));
                }
                Message::Binary(bytes) => return owned_frame(bytes).map(ServerEvent::Frame),
                Message::Close(frame) => {
                    // Reading on sends tungstenite's queued close reply, so the server sees a
                    // clean close rather than a dropped connection.
                    self.drain().await;
                    let (code, reason) = match frame {
                        Some(f) => (Some(u16::from(f.code)), f.reason.to_string()),
                        None => (None, String::new()),
                    };
                    return Ok(ServerEvent::Closed { code, reason });
                }
                Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => {}
            }
        }
    }

    /// Reads until the server's close frame and returns its code, skipping everything else.
    async fn close_code(&mut self) -> Option<u16> {
        while let Some(Ok(message)) = self.stream.next().await {
            if let Message::Close(frame) = message {
                self.drain().await;
                return frame.map(|f| u16::from(f.code));
            }
        }
        None
    }

    /// Reads and discards until the connection ends, for at most [`CLOSE_WAIT`].
    async fn drain(&mut self) {
        let until = Instant::now() + CLOSE_WAIT;
        while let Ok(Some(Ok(_))) = tokio::time::timeout_at(until, self.stream.next()).await {}
    }
}

fn owned_frame(bytes: Bytes) -> Result<OwnedRenderedFrame, ClientError> {
    let (header, payload_len) = match RenderedFrame::parse(&bytes) {
        Ok(frame) => (frame.header, frame.payload.len()),
        Err(e) => {
            return Err(ClientError::Protocol(format!(
                "bad rendered frame ({}): {e}",
                e.code()
            )));
        }
    };
    // The payload is the message's tail, so this offset is always within it.
    let payload = bytes.slice(bytes.len() - payload_len..);
    Ok(OwnedRenderedFrame { header, payload })
}

fn describe(event: &ServerEvent) -> String {
    match event {
        ServerEvent::Frame(frame) => {
            format!("a rendered frame (sequence {})", frame.header.sequence)
        }
        ServerEvent::Message(message) => message.to_json(),
        ServerEvent::Closed { code, .. } => format!("close {code:?}"),
    }
}

#[cfg(test)]
mod tests;
