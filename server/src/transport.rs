//! What a session reads and writes: WebSocket-shaped [`Message`]s over any [`Transport`], a
//! `Sink` and `Stream` of them with one error type. `http` adapts axum's WebSocket to it (a
//! move of the payload, no copy of a frame); [`memory`] is a transport in memory, for tests
//! that drive a session without a socket.

use std::future::Future;

use axum::body::Bytes;
use futures_util::{Sink, SinkExt, Stream, StreamExt};

/// One WebSocket message, as the session sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Message {
    /// A JSON control message.
    Text(String),
    /// A camera frame or environment capture in; a rendered frame out.
    Binary(Bytes),
    /// The closing handshake, with the code and reason when the peer gave them.
    Close(Option<CloseFrame>),
    /// Answered by the WebSocket layer itself; the session ignores both.
    Ping(Bytes),
    Pong(Bytes),
}

/// A close code and its reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CloseFrame {
    pub code: u16,
    pub reason: String,
}

/// How a peer broke the WebSocket protocol in what it sent, each with the close code RFC 6455
/// gives it. The read that found it ends the connection's stream; the session still sends the
/// close, so the peer learns why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Violation {
    /// A message or frame over the configured size (1009, message too big).
    TooBig,
    /// A text message that is not UTF-8 (1007, invalid frame payload data).
    InvalidUtf8,
    /// Any other breach of the framing: an unmasked frame, a reserved opcode or bit (1002).
    Protocol,
}

impl Violation {
    /// The close code and the reason sent with it.
    pub fn close(self) -> (u16, &'static str) {
        use mrdome_protocol::close;
        match self {
            Self::TooBig => (close::MESSAGE_TOO_BIG, "message too big"),
            Self::InvalidUtf8 => (close::INVALID_PAYLOAD, "text message is not UTF-8"),
            Self::Protocol => (close::PROTOCOL_ERROR, "WebSocket protocol violation"),
        }
    }
}

/// A transport's failure to read or write, which may be the peer's breach of the protocol.
pub trait TransportError: std::error::Error + Send + Sync + 'static {
    /// The breach this failed read found, if it was one (otherwise the connection failed).
    fn violation(&self) -> Option<Violation>;
}

/// A connection a session can serve: any `Stream` of received messages and `Sink` of messages
/// to send, failing with one error type. Implemented for every such type.
pub trait Transport:
    Stream<Item = Result<Message, <Self as Transport>::Failure>>
    + Sink<Message, Error = <Self as Transport>::Failure>
    + Send
    + Unpin
    + 'static
{
    /// Why a read or a write failed (the connection is then gone).
    type Failure: TransportError;

    /// The next message; `None` once the peer has gone.
    fn recv(&mut self) -> impl Future<Output = Option<Result<Message, Self::Failure>>> + Send;

    /// Sends one message and flushes it.
    fn send(&mut self, message: Message) -> impl Future<Output = Result<(), Self::Failure>> + Send;
}

impl<T, E> Transport for T
where
    T: Stream<Item = Result<Message, E>> + Sink<Message, Error = E> + Send + Unpin + 'static,
    E: TransportError,
{
    type Failure = E;

    fn recv(&mut self) -> impl Future<Output = Option<Result<Message, E>>> + Send {
        StreamExt::next(self)
    }

    fn send(&mut self, message: Message) -> impl Future<Output = Result<(), E>> + Send {
        SinkExt::send(self, message)
    }
}

/// A transport in memory: the session's end and the peer's, joined by channels.
pub mod memory {
    use std::pin::Pin;
    use std::task::{Context, Poll};

    use futures_util::{Sink, Stream};
    use tokio::sync::mpsc;
    use tokio_util::sync::PollSender;

    use super::{Message, TransportError, Violation};

    /// Why a read or write on a memory transport failed.
    #[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
    pub enum MemoryError {
        /// The other end has been dropped.
        #[error("the other end of the connection has gone")]
        Gone,
        /// A failure the peer injected, as a socket would report it.
        #[error("{0}")]
        Injected(String),
        /// A breach of the WebSocket protocol the peer injected, as the WebSocket layer would
        /// report it.
        #[error("the peer broke the WebSocket protocol: {0:?}")]
        Violation(Violation),
    }

    impl TransportError for MemoryError {
        fn violation(&self) -> Option<Violation> {
            match self {
                Self::Violation(violation) => Some(*violation),
                Self::Gone | Self::Injected(_) => None,
            }
        }
    }

    /// Messages a [`pair`] holds for its peer before a send waits: more than any test sends
    /// unread.
    pub const UNREAD: usize = 1 << 16;

    /// The session's end of a memory transport.
    #[derive(Debug)]
    pub struct MemoryTransport {
        incoming: mpsc::UnboundedReceiver<Result<Message, MemoryError>>,
        outgoing: PollSender<Message>,
    }

    /// The peer's end: what it sends the session, and what the session sent it.
    #[derive(Debug)]
    pub struct Peer {
        pub to_session: mpsc::UnboundedSender<Result<Message, MemoryError>>,
        pub from_session: mpsc::Receiver<Message>,
    }

    /// A connected pair: the session's end and the peer's.
    pub fn pair() -> (MemoryTransport, Peer) {
        pair_holding(UNREAD)
    }

    /// A pair whose session end waits to send once `unread` messages wait for the peer, as a
    /// socket's send waits on a peer that reads slowly.
    pub fn pair_holding(unread: usize) -> (MemoryTransport, Peer) {
        let (to_session, incoming) = mpsc::unbounded_channel();
        let (outgoing, from_session) = mpsc::channel(unread);
        (
            MemoryTransport {
                incoming,
                outgoing: PollSender::new(outgoing),
            },
            Peer {
                to_session,
                from_session,
            },
        )
    }

    impl Stream for MemoryTransport {
        type Item = Result<Message, MemoryError>;

        fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
            self.incoming.poll_recv(cx)
        }
    }

    impl Sink<Message> for MemoryTransport {
        type Error = MemoryError;

        fn poll_ready(
            mut self: Pin<&mut Self>,
            cx: &mut Context<'_>,
        ) -> Poll<Result<(), MemoryError>> {
            self.outgoing
                .poll_reserve(cx)
                .map_err(|_| MemoryError::Gone)
        }

        fn start_send(mut self: Pin<&mut Self>, message: Message) -> Result<(), MemoryError> {
            self.outgoing
                .send_item(message)
                .map_err(|_| MemoryError::Gone)
        }

        fn poll_flush(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), MemoryError>> {
            Poll::Ready(Ok(()))
        }

        fn poll_close(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), MemoryError>> {
            Poll::Ready(Ok(()))
        }
    }
}
