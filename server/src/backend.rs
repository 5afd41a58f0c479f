//! What a session needs of the render side: a [`RenderBackend`] takes each camera frame into
//! the user's latest-frame slot and hears when the user leaves; the results come back on the
//! user's outcome channel ([`UserFrames::outcomes`]). The render thread's [`FrameQueue`] is the
//! real one; [`FakeBackend`] answers without a GPU, for tests of everything around rendering.

use std::fmt::Debug;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Instant;

use mrdome_model::chroma_key::online;
use mrdome_protocol::{CameraFrameHeader, ColorTransferSettings, ErrorCode, KeyColor, PixelFormat};
use tokio::sync::mpsc::error::TrySendError;

use crate::frame_slot::{
    FrameQueue, PendingFrame, RenderOutcome, RenderedRgba, StageTimes, UserFrames, UserId,
};

/// The render side, as a session sees it.
pub trait RenderBackend: Debug + Send + Sync {
    /// Puts `frame` in the user's slot to be rendered; returns the older frame it replaced, if
    /// any, so the session can count the drop. Never blocks on rendering.
    fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame>;

    /// The user has gone: free what the render side holds for them.
    fn leave(&self, user: UserId);
}

/// The render thread: it drains this queue.
impl RenderBackend for FrameQueue {
    fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame> {
        FrameQueue::submit(self, user, frame)
    }

    fn leave(&self, user: UserId) {
        FrameQueue::leave(self, user);
    }
}

/// How a [`FakeBackend`] answers the frames it is given.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum FakeAnswer {
    /// Each frame at once, with [`FakeBackend::pixels`] of its size.
    #[default]
    Render,
    /// Each frame at once, with this failure.
    Fail { code: ErrorCode, message: String },
    /// Not yet: frames wait in their slots (newer replacing older) until
    /// [`FakeBackend::release`].
    Hold,
}

/// A frame a [`FakeBackend`] was given, with the settings it carried.
#[derive(Debug, Clone)]
pub struct Submitted {
    pub user: UserId,
    /// The user's world ([`UserFrames::world`]).
    pub world: u64,
    pub header: CameraFrameHeader,
    pub payload_len: usize,
    pub received_at: Instant,
    pub color_transfer: ColorTransferSettings,
    pub key_color: KeyColor,
}

#[derive(Debug, Default)]
struct FakeState {
    answer: FakeAnswer,
    /// Users with a frame held in their slot, in order of arrival.
    held: Vec<Arc<UserFrames>>,
    submitted: Vec<Submitted>,
    left: Vec<UserId>,
    /// Answers that found the user's outcome channel full.
    backlog: u64,
}

/// A render side without a GPU: answers every frame with a deterministic RGBA frame of the
/// frame's size, or a chosen failure, and records what it was given.
#[derive(Debug, Default)]
pub struct FakeBackend {
    state: Mutex<FakeState>,
}

impl FakeBackend {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Changes how the next frames are answered.
    pub fn set_answer(&self, answer: FakeAnswer) {
        self.lock().answer = answer;
    }

    /// The pixels of the fake render of a `width` x `height` frame numbered `sequence`: red is
    /// x, green is y (both mod 256), blue the sequence's low byte, alpha opaque.
    pub fn pixels(sequence: u64, width: u32, height: u32, out: &mut Vec<u8>) {
        out.clear();
        out.reserve(width as usize * height as usize * 4);
        for y in 0..height {
            for x in 0..width {
                out.extend_from_slice(&[x as u8, y as u8, sequence as u8, 255]);
            }
        }
    }

    /// Every frame given so far, in order.
    pub fn submitted(&self) -> Vec<Submitted> {
        self.lock().submitted.clone()
    }

    /// The users who have left, in order.
    pub fn left(&self) -> Vec<UserId> {
        self.lock().left.clone()
    }

    /// Answers that were dropped because the session had not taken the previous ones.
    pub fn backlog(&self) -> u64 {
        self.lock().backlog
    }

    /// Answers the frames held in their slots (see [`FakeAnswer::Hold`]) as [`FakeAnswer::Render`].
    pub fn release(&self) {
        let held = std::mem::take(&mut self.lock().held);
        for user in held {
            if let Some(frame) = user.take() {
                self.answer(&user, frame, &FakeAnswer::Render);
            }
        }
    }

    fn answer(&self, user: &UserFrames, frame: PendingFrame, answer: &FakeAnswer) {
        // What the frame shows of the cloth, as the render thread's decode observes it (raw
        // frames at their own size; the fake decodes nothing).
        let cloth = (frame.learn_cloth
            && frame.header.format == PixelFormat::Rgba8
            && frame.render_size == (frame.header.width, frame.header.height))
            .then(|| {
                online::observe(
                    &frame.keyer,
                    frame.cloth_spread,
                    &frame.payload,
                    frame.header.width,
                    frame.header.height,
                )
                .ok()
            })
            .flatten();
        let PendingFrame {
            header,
            received_at,
            ..
        } = frame;
        let outcome = match answer {
            FakeAnswer::Fail { code, message } => RenderOutcome::Failed {
                sequence: header.sequence,
                code: *code,
                message: message.clone(),
            },
            FakeAnswer::Render | FakeAnswer::Hold => {
                let mut rgba = user.take_spare();
                Self::pixels(header.sequence, header.width, header.height, &mut rgba);
                RenderOutcome::Frame(RenderedRgba {
                    header,
                    rgba,
                    stages: StageTimes::default(),
                    reference: None,
                    stats_stride: 0,
                    cloth,
                    received_at,
                    taken_at: received_at,
                    rendered_at: received_at,
                })
            }
        };
        match user.outcomes.try_send(outcome) {
            Ok(()) | Err(TrySendError::Closed(_)) => {}
            Err(TrySendError::Full(_)) => self.lock().backlog += 1,
        }
    }

    fn lock(&self) -> MutexGuard<'_, FakeState> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl RenderBackend for FakeBackend {
    fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame> {
        let answer = {
            let mut state = self.lock();
            state.submitted.push(Submitted {
                user: user.id,
                world: user.world,
                header: frame.header,
                payload_len: frame.payload.len(),
                received_at: frame.received_at,
                color_transfer: frame.color_transfer,
                key_color: frame.keyer.color(),
            });
            state.answer.clone()
        };
        // The slot and its replacement rule are the real ones.
        let replaced = user.put(frame);
        match answer {
            FakeAnswer::Hold => {
                if replaced.is_none() {
                    self.lock().held.push(Arc::clone(user));
                }
            }
            answer => {
                if let Some(frame) = user.take() {
                    self.answer(user, frame, &answer);
                }
            }
        }
        replaced
    }

    fn leave(&self, user: UserId) {
        let mut state = self.lock();
        state.held.retain(|u| u.id != user);
        state.left.push(user);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fake_pixels_are_the_frame_size_and_say_where_they_are() {
        let mut out = vec![9; 3];
        FakeBackend::pixels(258, 3, 2, &mut out);
        assert_eq!(out.len(), 3 * 2 * 4);
        assert_eq!(&out[4 * 4..5 * 4], &[1, 1, 2, 255]);
    }
}
