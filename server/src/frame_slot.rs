//! Per-user latest-frame slots and the arrival-ordered queue the render thread drains.
//!
//! Each user has one slot holding at most one unprocessed camera frame: a newer frame replaces an
//! older one (the older is dropped and counted). A user is queued for rendering when their slot
//! goes from empty to full, so the queue holds each user at most once and is bounded by the
//! number of users: no unbounded queue anywhere. Of the users waiting, the one who has had the
//! least of the render thread's time goes next ([`FrameQueue`]), so a user who sends fast, or
//! sends frames that cost more, cannot starve the others. What comes back for each frame is a
//! [`RenderOutcome`], with the time each stage took.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use mrdome_protocol::{CameraFrameHeader, ColorTransferSettings, ErrorCode, ReferenceUsed};
use tokio::sync::mpsc;

use mrdome_model::chroma_key::Keyer;
use mrdome_model::chroma_key::online::Observation;

pub type UserId = u64;

/// The bit set in the ids of the server's own cameras (the dome output's, `crate::dome`):
/// users are numbered from 1 up and never reach it. Such a camera is nobody in the dome: it
/// sees the people, but its views capture no one's silhouette.
pub const SYNTHETIC_USERS: UserId = 1 << 63;

/// Whether `id` is one of the server's own cameras ([`SYNTHETIC_USERS`]).
pub fn is_synthetic(id: UserId) -> bool {
    id & SYNTHETIC_USERS != 0
}

/// Server-side time spent on one frame in each stage, in the order of `mrdome_protocol::STAGES`.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    pub queue: Duration,
    pub decode: Duration,
    pub upload: Duration,
    pub render: Duration,
    pub readback: Duration,
    pub encode: Duration,
}

/// The header's values after the timings (`reference`, `reference_pixels`, `stats_stride`,
/// `ambiguous_ppm` in `mrdome_protocol::STAGES`): the reference's code (0: no transfer) and its
/// pixels, saturating; the stride the colour statistics sampled at (0: none ran); and the
/// fraction of the camera frame the key found ambiguous, in parts per million
/// (`mrdome_protocol::AMBIGUITY_NOT_MEASURED` where nothing measured it).
pub fn report_wire(
    reference: Option<ReferenceUsed>,
    stats_stride: u32,
    ambiguous: Option<f64>,
) -> [u32; 4] {
    let ppm = ambiguous.map_or(mrdome_protocol::AMBIGUITY_NOT_MEASURED, |a| {
        (a.clamp(0.0, 1.0) * 1e6).round() as u32
    });
    match reference {
        Some(r) => [
            r.kind.code(),
            u32::try_from(r.pixels).unwrap_or(u32::MAX),
            stats_stride,
            ppm,
        ],
        None => [0, 0, stats_stride, ppm],
    }
}

impl StageTimes {
    /// Microseconds per stage, in wire order, saturating at u32::MAX (71 minutes).
    pub fn to_wire(&self) -> Vec<u32> {
        [
            self.queue,
            self.decode,
            self.upload,
            self.render,
            self.readback,
            self.encode,
        ]
        .iter()
        .map(|d| u32::try_from(d.as_micros()).unwrap_or(u32::MAX))
        .collect()
    }
}

/// A composited frame, RGBA8 sRGB, tightly packed, row 0 at the top.
#[derive(Debug)]
pub struct RenderedRgba {
    pub header: CameraFrameHeader,
    pub rgba: Vec<u8>,
    pub stages: StageTimes,
    /// The reference the frame's colour transfer moved toward (`None`: no transfer ran).
    pub reference: Option<ReferenceUsed>,
    /// The stride its colour statistics sampled at (0: none ran): coarser than asked while the
    /// render thread was behind (`under_load`).
    pub stats_stride: u32,
    /// What the camera frame showed of the user's cloth and of ambiguous colours, where their
    /// session learns the cloth.
    pub cloth: Option<Observation>,
    pub received_at: Instant,
    /// When it was taken from the user's slot: from then on, a newer frame waits instead of
    /// replacing it.
    pub taken_at: Instant,
    /// The time the render thread drew it at (the one reading its frame took).
    pub rendered_at: Instant,
}

/// What the render thread sends back to a session for one of its frames.
#[derive(Debug)]
// One a frame, moved through a bounded channel: boxing the frame would allocate for each.
#[allow(clippy::large_enum_variant)]
pub enum RenderOutcome {
    Frame(RenderedRgba),
    /// The frame could not be rendered; the session tells the client and carries on.
    Failed {
        sequence: u64,
        code: ErrorCode,
        message: String,
    },
}

/// A validated camera frame waiting to be rendered.
#[derive(Debug)]
pub struct PendingFrame {
    pub header: CameraFrameHeader,
    /// The encoded (JPEG) or raw (RGBA8) pixels, as the header describes them.
    pub payload: Bytes,
    pub received_at: Instant,
    /// The user's colour-transfer settings when the frame arrived.
    pub color_transfer: ColorTransferSettings,
    /// The user's key colour and settings when the frame arrived.
    pub keyer: Keyer,
    /// Whether the decode observes the user's cloth (`chroma_key::online`) for their session.
    pub learn_cloth: bool,
    /// The cloth's chroma spread as the user's model knows it, which the decode measures the
    /// frame's ambiguity against (`None`: not yet known).
    pub cloth_spread: Option<f64>,
    /// The size it is drawn at: the header's, or smaller within the session's
    /// `max_render_pixels` (`mrdome_model::resample::render_size`).
    pub render_size: (u32, u32),
}

/// What the render thread needs of one user: their frame slot and where to send results.
#[derive(Debug)]
pub struct UserFrames {
    pub id: UserId,
    /// The id of the user's world ([`crate::world::World::id`]): whose scene their frames
    /// show.
    pub world: u64,
    slot: Mutex<Option<PendingFrame>>,
    /// Bounded (see `session::OUTCOME_CAPACITY`); the render thread never waits on it.
    pub outcomes: mpsc::Sender<RenderOutcome>,
    /// A frame-sized buffer the session has finished with, for the render thread's next
    /// readback: the per-frame RGBA buffer circulates instead of being allocated anew.
    spare: Mutex<Option<Vec<u8>>>,
}

impl UserFrames {
    pub fn new(id: UserId, world: u64, outcomes: mpsc::Sender<RenderOutcome>) -> Arc<Self> {
        Arc::new(Self {
            id,
            world,
            slot: Mutex::new(None),
            outcomes,
            spare: Mutex::new(None),
        })
    }

    /// A buffer to read the next frame back into (empty the first time).
    pub fn take_spare(&self) -> Vec<u8> {
        lock(&self.spare).take().unwrap_or_default()
    }

    /// Returns a buffer the session no longer needs.
    pub fn give_back(&self, buffer: Vec<u8>) {
        *lock(&self.spare) = Some(buffer);
    }

    /// Takes the frame waiting in the slot, if any.
    pub fn take(&self) -> Option<PendingFrame> {
        lock(&self.slot).take()
    }

    /// Whether a frame waits in the slot (for tests and diagnostics).
    pub fn is_waiting(&self) -> bool {
        lock(&self.slot).is_some()
    }

    /// Puts `frame` in the slot; returns the older frame it replaced, if any.
    pub fn put(&self, frame: PendingFrame) -> Option<PendingFrame> {
        lock(&self.slot).replace(frame)
    }
}

/// A unit of work for the render thread.
#[derive(Debug)]
pub enum Job {
    /// This user's slot holds a frame.
    Frame(Arc<UserFrames>),
    /// This user has gone: free what the render thread holds for them.
    Leave(UserId),
}

/// What a wait for the next job found.
#[derive(Debug)]
pub enum Waited {
    Job(Job),
    /// No job within the wait.
    Idle,
    /// The queue is closed and drained.
    Closed,
}

/// A user with a frame waiting, and when they were queued (ties go to the earlier).
#[derive(Debug)]
struct Waiting {
    user: Arc<UserFrames>,
    order: u64,
}

#[derive(Debug, Default)]
struct QueueState {
    /// Leaves, served before any frame, in order.
    leaves: VecDeque<UserId>,
    waiting: Vec<Waiting>,
    /// The render thread's time each user has had, as charged ([`FrameQueue::charge`]), on
    /// one clock with `clock`: their virtual time.
    used: HashMap<UserId, Duration>,
    /// The virtual time of the frame last taken: where a user who was idle starts again, so
    /// that time not asked for is not saved up.
    clock: Duration,
    next_order: u64,
    closed: bool,
}

impl QueueState {
    fn take(&mut self) -> Option<Job> {
        if let Some(id) = self.leaves.pop_front() {
            return Some(Job::Leave(id));
        }
        let next = self
            .waiting
            .iter()
            .enumerate()
            .min_by_key(|(_, w)| (self.used_by(w.user.id), w.order))
            .map(|(i, _)| i)?;
        let taken = self.waiting.swap_remove(next);
        self.clock = self.clock.max(self.used_by(taken.user.id));
        Some(Job::Frame(taken.user))
    }

    /// The render thread's time `id` has had, on the queue's clock.
    fn used_by(&self, id: UserId) -> Duration {
        self.used.get(&id).copied().unwrap_or_default()
    }

    fn is_empty(&self) -> bool {
        self.leaves.is_empty() && self.waiting.is_empty()
    }
}

/// The queue of users with a frame waiting, shared by every session (which submit) and the
/// render thread (which takes). Each user has a fair share of the render thread's time: of
/// the users waiting, the next frame is the one whose user has had the least time
/// (start-time fair queuing, each frame charged what it took, [`FrameQueue::charge`]). So a
/// user whose frames cost ten times the others' is served a tenth as often while others wait,
/// rather than taking ten times their share; with equal costs it is the order of arrival.
#[derive(Debug, Default)]
pub struct FrameQueue {
    state: Mutex<QueueState>,
    ready: Condvar,
}

impl FrameQueue {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Puts `frame` in the user's slot. Returns the older frame it replaced, if any, so the
    /// caller can count the drop. Never blocks on rendering.
    pub fn submit(&self, user: &Arc<UserFrames>, frame: PendingFrame) -> Option<PendingFrame> {
        let replaced = user.put(frame);
        // Only an empty-to-full transition queues the user: a replaced frame already has its
        // job in the queue. The render thread tolerates a job whose slot was emptied meanwhile.
        if replaced.is_none() {
            self.enqueue(user);
        }
        replaced
    }

    /// Queues `user`, unless they wait already.
    fn enqueue(&self, user: &Arc<UserFrames>) {
        let mut state = lock(&self.state);
        if !state.closed && !state.waiting.iter().any(|w| w.user.id == user.id) {
            let clock = state.clock;
            let used = state.used.entry(user.id).or_default();
            *used = (*used).max(clock);
            let order = state.next_order;
            state.next_order += 1;
            state.waiting.push(Waiting {
                user: Arc::clone(user),
                order,
            });
            self.ready.notify_one();
        }
    }

    /// Takes out every waiting user of world `world`, whose session has moved to another
    /// device's queue: their frames stay in their slots for [`FrameQueue::requeue`] there.
    pub fn withdraw(&self, world: u64) -> Vec<Arc<UserFrames>> {
        let mut state = lock(&self.state);
        let (moving, staying) = std::mem::take(&mut state.waiting)
            .into_iter()
            .partition::<Vec<_>, _>(|w| w.user.world == world);
        state.waiting = staying;
        for w in &moving {
            state.used.remove(&w.user.id);
        }
        moving.into_iter().map(|w| w.user).collect()
    }

    /// Queues `user`, taken out of another device's queue, if a frame waits in their slot.
    pub fn requeue(&self, user: &Arc<UserFrames>) {
        if user.is_waiting() {
            self.enqueue(user);
        }
    }

    /// Whether [`FrameQueue::close`] was called.
    pub fn is_closed(&self) -> bool {
        lock(&self.state).closed
    }

    /// Tells the render thread a user has left: before any frame, and their waiting frame
    /// (if any) is not drawn.
    pub fn leave(&self, id: UserId) {
        let mut state = lock(&self.state);
        if !state.closed {
            state.waiting.retain(|w| w.user.id != id);
            state.used.remove(&id);
            state.leaves.push_back(id);
            self.ready.notify_one();
        }
    }

    /// Charges `user` for `cost` of the render thread's time (a frame's decode and render):
    /// what decides when their next frame is served.
    pub fn charge(&self, user: UserId, cost: Duration) {
        let mut state = lock(&self.state);
        if let Some(used) = state.used.get_mut(&user) {
            *used += cost;
        }
    }

    /// Stops the queue: `next` returns `None` once the jobs already queued are taken.
    pub fn close(&self) {
        lock(&self.state).closed = true;
        self.ready.notify_all();
    }

    /// Waits for the next job; `None` once the queue is closed and drained.
    pub fn next(&self) -> Option<Job> {
        let mut state = lock(&self.state);
        loop {
            if let Some(job) = state.take() {
                return Some(job);
            }
            if state.closed {
                return None;
            }
            state = self
                .ready
                .wait(state)
                .unwrap_or_else(PoisonError::into_inner);
        }
    }

    /// Waits up to `wait` for the next job.
    pub fn next_within(&self, wait: Duration) -> Waited {
        let state = lock(&self.state);
        let (mut state, _) = self
            .ready
            .wait_timeout_while(state, wait, |s| s.is_empty() && !s.closed)
            .unwrap_or_else(PoisonError::into_inner);
        match state.take() {
            Some(job) => Waited::Job(job),
            None if state.closed => Waited::Closed,
            None => Waited::Idle,
        }
    }

    /// Number of jobs waiting (for tests and diagnostics).
    pub fn len(&self) -> usize {
        let state = lock(&self.state);
        state.leaves.len() + state.waiting.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A poisoned lock only means another thread panicked while holding it; the data (an option or
/// a queue) is still consistent, so carry on rather than take the server down.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::clock::{Clock, SystemClock};
    use mrdome_protocol::{Intrinsics, PixelFormat, Pose};

    /// A 4x4 RGBA8 camera frame, numbered `sequence`.
    pub(crate) fn frame(sequence: u64) -> PendingFrame {
        let pose = Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            intrinsics: Intrinsics::from_vertical_fov(4, 4, 60.0),
            lens: mrdome_protocol::Lens::Pinhole,
        };
        PendingFrame {
            header: CameraFrameHeader {
                sequence,
                capture_time_us: 0,
                pose,
                format: PixelFormat::Rgba8,
                width: 4,
                height: 4,
                payload_len: 64,
            },
            payload: Bytes::from(vec![0u8; 64]),
            received_at: SystemClock.now(),
            color_transfer: ColorTransferSettings::default(),
            keyer: mrdome_model::chroma_key::Keyer::new(
                mrdome_protocol::KeyColor::new(0, 255, 0),
                mrdome_model::chroma_key::KeyParams::default(),
            )
            .expect("green keys"),
            learn_cloth: false,
            cloth_spread: None,
            render_size: (4, 4),
        }
    }

    fn user(id: UserId) -> Arc<UserFrames> {
        let (tx, _rx) = mpsc::channel(1);
        UserFrames::new(id, 0, tx)
    }

    #[test]
    fn newer_frame_replaces_older_and_queues_user_once() {
        let q = FrameQueue::new();
        let a = user(1);
        assert!(q.submit(&a, frame(1)).is_none());
        let replaced = q.submit(&a, frame(2)).expect("frame 1 is replaced");
        assert_eq!(replaced.header.sequence, 1);
        assert_eq!(q.len(), 1);
        let Some(Job::Frame(u)) = q.next() else {
            panic!("expected a frame job")
        };
        assert_eq!(u.take().expect("slot full").header.sequence, 2);
    }

    #[test]
    fn users_are_served_in_order_of_arrival() {
        let q = FrameQueue::new();
        let (a, b) = (user(1), user(2));
        q.submit(&a, frame(1));
        q.submit(&b, frame(1));
        q.submit(&a, frame(2)); // replaces, does not jump the queue
        let order: Vec<UserId> = (0..2)
            .map(|_| match q.next() {
                Some(Job::Frame(u)) => u.id,
                other => panic!("unexpected {other:?}"),
            })
            .collect();
        assert_eq!(order, vec![1, 2]);
    }

    #[test]
    fn a_moving_world_leaves_one_queue_with_its_frames_and_joins_another() {
        let (lost, live) = (FrameQueue::new(), FrameQueue::new());
        let (tx, _rx) = mpsc::channel(1);
        let moving = UserFrames::new(1, 7, tx);
        let staying = user(2);
        lost.submit(&moving, frame(1));
        lost.submit(&staying, frame(1));
        let withdrawn = lost.withdraw(7);
        assert_eq!(withdrawn.iter().map(|u| u.id).collect::<Vec<_>>(), [1]);
        assert_eq!(lost.len(), 1, "the other world's user stays");
        for user in &withdrawn {
            live.requeue(user);
        }
        // The next frame replaces the one that waited, and the user is queued once.
        assert!(live.submit(&moving, frame(2)).is_some());
        assert_eq!(live.len(), 1);
        let Some(Job::Frame(u)) = live.next() else {
            panic!("the moved user's frame")
        };
        assert_eq!(u.take().map(|f| f.header.sequence), Some(2));
        // A user whose slot is empty is not queued.
        live.requeue(&moving);
        assert!(live.is_empty());
        assert!(!live.is_closed());
        live.close();
        assert!(live.is_closed());
    }

    /// The user of the next job, which must be a frame; its slot is emptied as the render
    /// thread would, and it is charged `cost` of them.
    fn serve_at(q: &FrameQueue, cost: impl Fn(UserId) -> Duration) -> UserId {
        match q.next_within(Duration::ZERO) {
            Waited::Job(Job::Frame(u)) => {
                u.take();
                q.charge(u.id, cost(u.id));
                u.id
            }
            other => panic!("expected a frame job, got {other:?}"),
        }
    }

    /// [`serve_at`] with every user's frames costing `cost`.
    fn serve(q: &FrameQueue, cost: Duration) -> UserId {
        serve_at(q, |_| cost)
    }

    #[test]
    fn a_user_whose_frames_cost_more_is_served_less_often_while_others_wait() {
        let q = FrameQueue::new();
        let users: Vec<_> = (1..=4).map(user).collect();
        let cost = |id: UserId| Duration::from_millis(if id == 4 { 60 } else { 10 });
        let mut served = [0usize; 5];
        let mut sequence = 0;
        for _ in 0..140 {
            // Every user always has a frame waiting: the render thread is the bottleneck.
            for u in &users {
                if !u.is_waiting() {
                    sequence += 1;
                    q.submit(u, frame(sequence));
                }
            }
            let id = serve_at(&q, cost);
            served[id as usize] += 1;
        }
        // Equal time: the 60 ms user gets a sixth of the frames of each 10 ms user.
        for light in 1..=3 {
            assert!(served[light].abs_diff(6 * served[4]) <= 6, "{served:?}");
        }
        // The heavy user is served too, not starved.
        assert!(served[4] >= 6, "{served:?}");
    }

    #[test]
    fn a_user_back_from_idle_has_not_saved_up_time() {
        let q = FrameQueue::new();
        let (a, b) = (user(1), user(2));
        // A is served alone for a while; B then joins and sends.
        for s in 0..10 {
            q.submit(&a, frame(s));
            assert_eq!(serve(&q, Duration::from_millis(10)), 1);
        }
        q.submit(&b, frame(1));
        assert_eq!(serve(&q, Duration::from_millis(10)), 2);
        // B idles while A goes on; when B comes back it takes turns, it does not get a run.
        for s in 10..20 {
            q.submit(&a, frame(s));
            assert_eq!(serve(&q, Duration::from_millis(10)), 1);
        }
        // Both always have a frame waiting from now on.
        q.submit(&a, frame(20));
        q.submit(&b, frame(20));
        let mut order = Vec::new();
        for s in 21..29 {
            let id = serve(&q, Duration::from_millis(10));
            q.submit(if id == 1 { &a } else { &b }, frame(s));
            order.push(id);
        }
        // B had 100 ms less than A, but while idle: it is not owed them.
        assert_eq!(order, [2, 1, 2, 1, 2, 1, 2, 1]);
    }

    #[test]
    fn a_leave_goes_first_and_drops_the_users_waiting_frame() {
        let q = FrameQueue::new();
        let (a, b) = (user(1), user(2));
        q.submit(&a, frame(1));
        q.submit(&b, frame(1));
        q.leave(1);
        assert!(matches!(q.next(), Some(Job::Leave(1))));
        assert_eq!(serve(&q, Duration::ZERO), 2);
        assert!(q.is_empty());
    }

    #[test]
    fn closed_queue_drains_then_ends() {
        let q = FrameQueue::new();
        q.leave(7);
        q.close();
        assert!(matches!(q.next(), Some(Job::Leave(7))));
        assert!(q.next().is_none());
        q.leave(8); // after close: ignored, not queued
        assert!(q.is_empty());
    }
}
