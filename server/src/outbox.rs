//! What a joined user's session sends goes through an [`Outbox`], written to the socket by a
//! task of its own, so that a peer that reads slowly never holds up the session's reading (its
//! newest camera frames, its control messages) or anyone else.
//!
//! - **Rendered frames: newest wins.** The outbox holds one encoded frame. A frame that comes
//!   while the last is still unsent replaces it (a `backlog` drop), and from then on the peer
//!   is *behind* until the writer finds the slot empty after a send. A peer behind for
//!   `slow_client_close_s` is closed (4412).
//! - **Control messages** (JSON answers, pings, the close) queue in order, ahead of frames, at
//!   most [`MAX_TEXTS`]; a peer that lets more pile up is reading nothing, and is closed too.
//!
//! What the server queues for one peer is therefore bounded in bytes: one frame and
//! [`MAX_TEXTS`] messages here, one message in the WebSocket layer's buffer, and the socket's
//! send buffer (`connections.send_buffer_bytes`).

use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use tokio::sync::Notify;

use crate::clock::Clock;
use crate::transport::{Message, Transport, TransportError};

/// Control messages that may wait for a peer before it counts as reading nothing.
pub const MAX_TEXTS: usize = 256;

/// A rendered frame waiting to be sent, with the arrival of the camera frame it answers.
#[derive(Debug)]
struct Frame {
    bytes: Bytes,
    received_at: Instant,
}

#[derive(Debug, Default)]
struct Queued {
    texts: VecDeque<Message>,
    frame: Option<Frame>,
    /// Since when the peer has had a frame replaced before it was sent.
    behind_since: Option<Instant>,
    /// Frames replaced unsent.
    dropped: u64,
    /// The writer has stopped: the socket failed or the close went out.
    done: bool,
    /// The session has ended: the writer stops once the queue is empty.
    shut: bool,
}

/// One user's outgoing messages, shared by the session and its writer.
#[derive(Debug)]
pub struct Outbox {
    queued: Mutex<Queued>,
    wake: Notify,
    clock: Arc<dyn Clock>,
}

/// What a send into the outbox did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Queue {
    /// Queued; for a frame, none was waiting.
    Queued,
    /// A frame replaced one that was still unsent.
    Replaced,
    /// Past [`MAX_TEXTS`], or after the writer stopped: not queued.
    Refused,
}

/// What the writer reports of each frame it sent: how long the send took, and the arrival of
/// the camera frame it answered.
pub type OnSent = Box<dyn Fn(Duration, Instant) + Send>;

impl Outbox {
    pub fn new(clock: Arc<dyn Clock>) -> Arc<Self> {
        Arc::new(Self {
            queued: Mutex::default(),
            wake: Notify::new(),
            clock,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Queued> {
        self.queued.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Queues a control message (text, ping, pong or close).
    pub fn text(&self, message: Message) -> Queue {
        let mut queued = self.lock();
        if queued.done || queued.texts.len() >= MAX_TEXTS {
            return Queue::Refused;
        }
        queued.texts.push_back(message);
        drop(queued);
        self.wake.notify_one();
        Queue::Queued
    }

    /// Puts a rendered frame in the slot, replacing one still unsent.
    pub fn frame(&self, bytes: Bytes, received_at: Instant) -> Queue {
        let now = self.clock.now();
        let mut queued = self.lock();
        if queued.done {
            return Queue::Refused;
        }
        let replaced = queued.frame.replace(Frame { bytes, received_at });
        let answer = if replaced.is_some() {
            queued.dropped += 1;
            queued.behind_since.get_or_insert(now);
            Queue::Replaced
        } else {
            Queue::Queued
        };
        drop(queued);
        self.wake.notify_one();
        answer
    }

    /// How long the peer has been behind (frames replaced before they were sent), if it is.
    pub fn behind_for(&self) -> Option<Duration> {
        let since = self.lock().behind_since?;
        Some(self.clock.since(since))
    }

    /// Frames replaced before they were sent, so far.
    pub fn dropped(&self) -> u64 {
        self.lock().dropped
    }

    /// The session has ended: the writer sends what is queued, then stops.
    pub fn shut(&self) {
        self.lock().shut = true;
        self.wake.notify_one();
    }

    /// The next message to write, control messages first, and for a frame when its camera
    /// frame arrived; waits for one. `None` once the session has ended and all is sent.
    async fn next(&self) -> Option<(Message, Option<Instant>)> {
        loop {
            let notified = self.wake.notified();
            {
                let mut queued = self.lock();
                if let Some(text) = queued.texts.pop_front() {
                    return Some((text, None));
                }
                if let Some(frame) = queued.frame.take() {
                    return Some((Message::Binary(frame.bytes), Some(frame.received_at)));
                }
                if queued.shut {
                    return None;
                }
            }
            notified.await;
        }
    }

    /// After a frame went out: caught up if no newer frame came meanwhile.
    fn sent_frame(&self) {
        let mut queued = self.lock();
        if queued.frame.is_none() {
            queued.behind_since = None;
        }
    }

    fn finish(&self) {
        let mut queued = self.lock();
        queued.done = true;
        queued.texts.clear();
        queued.frame = None;
    }

    /// Writes what is queued to `sink` until a close has gone out or a write fails.
    pub async fn write<S>(self: Arc<Self>, mut sink: S, on_sent: OnSent)
    where
        S: futures_util::Sink<Message> + Unpin,
        S::Error: std::fmt::Display,
    {
        while let Some((message, arrival)) = self.next().await {
            let closing = matches!(message, Message::Close(_));
            let started = self.clock.now();
            if let Err(err) = sink.send(message).await {
                // The peer's close may have been read first: the WebSocket layer then refuses
                // ours, but has its own answer to the peer's queued. Send that.
                if closing && sink.flush().await.is_ok() {
                    tracing::debug!("the peer closed first; its close answered");
                } else {
                    tracing::debug!(cause = %err, "write failed");
                }
                break;
            }
            if let Some(received_at) = arrival {
                on_sent(self.clock.since(started), received_at);
                self.sent_frame();
            }
            if closing {
                break;
            }
        }
        self.finish();
    }
}

/// A transport split in two: the session reads its half, and everything it sends goes into
/// the [`Outbox`] that a writer task empties onto the other half. Sending never waits.
#[derive(Debug)]
pub struct Split<T: Transport> {
    reader: SplitStream<T>,
    outbox: Arc<Outbox>,
}

/// The write half of a [`Split`] transport, for its writer task.
pub type Writer<T> = SplitSink<T, Message>;

impl<T: Transport> Split<T> {
    /// Splits `socket`: the session's half, and the writer's.
    pub fn new(socket: T, outbox: Arc<Outbox>) -> (Self, Writer<T>) {
        let (writer, reader) = socket.split();
        (Self { reader, outbox }, writer)
    }

    pub fn outbox(&self) -> &Arc<Outbox> {
        &self.outbox
    }
}

/// Why a read or a queued write of a split transport failed.
#[derive(Debug, thiserror::Error)]
pub enum SplitError<E: TransportError> {
    #[error(transparent)]
    Read(E),
    /// The writer has stopped, or the peer lets control messages pile up unread.
    #[error("the peer is not reading: its outgoing messages cannot be queued")]
    NotReading,
}

impl<E: TransportError> TransportError for SplitError<E> {
    fn violation(&self) -> Option<crate::transport::Violation> {
        match self {
            Self::Read(err) => err.violation(),
            Self::NotReading => None,
        }
    }
}

impl<T: Transport> Stream for Split<T> {
    type Item = Result<Message, SplitError<T::Failure>>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.reader
            .poll_next_unpin(cx)
            .map(|next| next.map(|read| read.map_err(SplitError::Read)))
    }
}

impl<T: Transport> Sink<Message> for Split<T> {
    type Error = SplitError<T::Failure>;

    fn poll_ready(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Poll::Ready(Ok(()))
    }

    fn start_send(self: Pin<&mut Self>, message: Message) -> Result<(), Self::Error> {
        let queued = match message {
            // Frames through the sink have no arrival: the session uses `Outbox::frame`.
            Message::Binary(bytes) => self.outbox.frame(bytes, self.outbox.clock.now()),
            other => self.outbox.text(other),
        };
        match queued {
            Queue::Queued | Queue::Replaced => Ok(()),
            Queue::Refused => Err(SplitError::NotReading),
        }
    }

    fn poll_flush(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Poll::Ready(Ok(()))
    }

    fn poll_close(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Poll::Ready(Ok(()))
    }
}
