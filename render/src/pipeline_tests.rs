//! The split frame (`Renderer::submit`, then `Renderer::finish`) against the synchronous one:
//! frames submitted one ahead of their readback, of one user or of two in turn, come back byte
//! for byte as rendered one call at a time; the staging slots turn round-robin and are never
//! reallocated; a frame whose slot was taken again is refused, and a refused frame leaves the
//! one in flight untouched.

use mrdome_protocol::{KeyColor, Pose};

use super::frame::{Frame, People};
use super::tests::demo_scene;
use super::{FrameTargets, RenderError, Renderer, STAGING_SLOTS, Submitted, TransferRequest};
use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::color_transfer::TransferReport;
use mrdome_model::rng::SplitMix64;
use mrdome_model::scene::Scene;

const W: u32 = 80;
const H: u32 = 60;
const FRAMES: usize = 5;
// One frame uploading while one is in flight.
const _: () = assert!(STAGING_SLOTS >= 2);

fn keyer() -> Keyer {
    Keyer::new(KeyColor::new(0, 255, 0), KeyParams::default()).expect("keyer")
}

/// One user's frames: camera videos and poses along a short orbit, keyed, colour transfer on.
struct User {
    videos: Vec<Vec<u8>>,
    poses: Vec<Pose>,
}

impl User {
    fn new(scene: &Scene, seed: u64, step: f32) -> Self {
        let mut rng = SplitMix64::new(seed);
        User {
            videos: (0..FRAMES)
                .map(|_| rng.bytes((W * H * 4) as usize))
                .collect(),
            poses: (0..FRAMES)
                .map(|i| {
                    let mut pose = scene.default_pose(W, H);
                    pose.position[0] += step * i as f32;
                    pose.position[1] -= 0.05 * i as f32;
                    pose
                })
                .collect(),
        }
    }

    fn frame<'a>(&'a self, i: usize, keyer: &'a Keyer, transfer: &'a TransferRequest) -> Frame<'a> {
        Frame {
            camera_rgba: Some(&self.videos[i]),
            pose: &self.poses[i],
            keyer: Some(keyer),
            people: People::default(),
            transfer,
        }
    }
}

type Rendered = (Vec<u8>, Option<TransferReport>);

/// Renders `order` (user, frame) one call at a time on a fresh renderer.
fn synchronous(scene: &Scene, users: &[User], order: &[(usize, usize)]) -> Vec<Rendered> {
    let (keyer, transfer) = (keyer(), TransferRequest::from_settings(&Default::default()));
    let mut renderer = Renderer::new(crate::test_gpu::gpu(), scene).expect("renderer");
    let mut targets: Vec<FrameTargets> = users
        .iter()
        .map(|_| renderer.targets(W, H).expect("targets"))
        .collect();
    order
        .iter()
        .map(|&(u, i)| {
            let mut out = Vec::new();
            let report = renderer
                .render_user_frame(
                    &mut targets[u],
                    &users[u].frame(i, &keyer, &transfer),
                    &mut out,
                )
                .expect("frame");
            (out, report.transfer)
        })
        .collect()
}

/// Renders `order` on a fresh renderer with each frame submitted before the one before it is
/// finished, as the render thread runs them; between the two, a frame with a camera image of
/// the wrong size is refused without touching the frame in flight.
fn pipelined(scene: &Scene, users: &[User], order: &[(usize, usize)]) -> Vec<Rendered> {
    let (keyer, transfer) = (keyer(), TransferRequest::from_settings(&Default::default()));
    let mut renderer = Renderer::new(crate::test_gpu::gpu(), scene).expect("renderer");
    let mut targets: Vec<FrameTargets> = users
        .iter()
        .map(|_| renderer.targets(W, H).expect("targets"))
        .collect();
    let mut rendered = Vec::new();
    let mut in_flight: Option<(usize, Submitted)> = None;
    let short = vec![0u8; 16];
    for &(u, i) in order {
        let submitted = renderer
            .submit(&mut targets[u], &users[u].frame(i, &keyer, &transfer))
            .expect("submit");
        let bad = Frame {
            camera_rgba: Some(&short),
            ..users[u].frame(i, &keyer, &transfer)
        };
        assert!(matches!(
            renderer.submit(&mut targets[u], &bad),
            Err(RenderError::CameraFrameSize { .. })
        ));
        if let Some((before, submitted)) = in_flight.replace((u, submitted)) {
            let mut out = Vec::new();
            let report = renderer
                .finish(&mut targets[before], submitted, &mut out)
                .expect("finish");
            rendered.push((out, report.transfer));
        }
    }
    if let Some((last, submitted)) = in_flight {
        let mut out = Vec::new();
        let report = renderer
            .finish(&mut targets[last], submitted, &mut out)
            .expect("finish");
        rendered.push((out, report.transfer));
    }
    rendered
}

fn assert_same(what: &str, order: &[(usize, usize)], sync: &[Rendered], split: &[Rendered]) {
    assert_eq!(sync.len(), order.len());
    assert_eq!(split.len(), order.len());
    for (((u, i), a), b) in order.iter().zip(sync).zip(split) {
        assert!(
            a.0 == b.0,
            "{what}: user {u}, frame {i}: the pipelined pixels differ from the synchronous ones"
        );
        assert_eq!(a.1, b.1, "{what}: user {u}, frame {i}: statistics");
        assert!(a.1.is_some(), "the transfer ran");
    }
}

#[test]
fn one_user_pipelined_matches_one_frame_at_a_time() {
    crate::skip_without_gpu!();
    let scene = demo_scene();
    assert!(scene.keying.enabled);
    let users = [User::new(&scene, 0x5eed_0301, 0.15)];
    let order: Vec<_> = (0..FRAMES).map(|i| (0, i)).collect();
    let sync = synchronous(&scene, &users, &order);
    let split = pipelined(&scene, &users, &order);
    assert_same("one user", &order, &sync, &split);
    // The frames differ, so the comparison could tell them apart.
    assert!(sync[0].0 != sync[1].0);
}

#[test]
fn two_users_alternating_pipelined_match_one_frame_at_a_time() {
    crate::skip_without_gpu!();
    let scene = demo_scene();
    let users = [
        User::new(&scene, 0x5eed_0302, 0.15),
        User::new(&scene, 0x5eed_0303, -0.1),
    ];
    let order: Vec<_> = (0..FRAMES).flat_map(|i| [(0, i), (1, i)]).collect();
    let sync = synchronous(&scene, &users, &order);
    let split = pipelined(&scene, &users, &order);
    assert_same("two users", &order, &sync, &split);
    assert!(sync[0].0 != sync[1].0, "the users see different frames");
}

#[test]
fn staging_slots_turn_round_robin_and_are_never_reallocated() {
    crate::skip_without_gpu!();
    let scene = demo_scene();
    let users = [User::new(&scene, 0x5eed_0304, 0.15)];
    let (keyer, transfer) = (keyer(), TransferRequest::from_settings(&Default::default()));
    let mut renderer = Renderer::new(crate::test_gpu::gpu(), &scene).expect("renderer");
    let mut targets = renderer.targets(W, H).expect("targets");
    let buffers = |t: &FrameTargets| -> Vec<(wgpu::Buffer, wgpu::Buffer)> {
        t.slots
            .iter()
            .map(|s| (s.upload.buffer().clone(), s.readback.buffer().clone()))
            .collect()
    };
    let before = buffers(&targets);
    assert_eq!(before.len(), STAGING_SLOTS);
    assert!(
        before
            .iter()
            .enumerate()
            .all(|(k, a)| before[k + 1..].iter().all(|b| a.0 != b.0 && a.1 != b.1)),
        "every slot has buffers of its own"
    );
    let mut out = Vec::new();
    let mut in_flight: Option<Submitted> = None;
    for n in 0..3 * STAGING_SLOTS {
        let i = n % FRAMES;
        let submitted = renderer
            .submit(&mut targets, &users[0].frame(i, &keyer, &transfer))
            .expect("submit");
        assert_eq!(submitted.slot(), n % STAGING_SLOTS, "frame {n}");
        if let Some(submitted) = in_flight.replace(submitted) {
            renderer
                .finish(&mut targets, submitted, &mut out)
                .expect("finish");
        }
    }
    if let Some(submitted) = in_flight {
        renderer
            .finish(&mut targets, submitted, &mut out)
            .expect("finish");
    }
    // The synchronous calls take their turn in the same slots.
    let frame = users[0].frame(0, &keyer, &transfer);
    renderer
        .render_user_frame(&mut targets, &frame, &mut out)
        .expect("frame");
    let next = renderer.submit(&mut targets, &frame).expect("submit");
    assert_eq!(next.slot(), (3 * STAGING_SLOTS + 1) % STAGING_SLOTS);
    renderer
        .finish(&mut targets, next, &mut out)
        .expect("finish");
    assert!(before == buffers(&targets), "no slot was reallocated");

    // A frame whose slot was taken again by later frames is refused, and so is a frame
    // finished on other targets; the frames after them are read back as usual.
    let first = renderer.submit(&mut targets, &frame).expect("submit");
    let later: Vec<Submitted> = (0..STAGING_SLOTS)
        .map(|_| renderer.submit(&mut targets, &frame).expect("submit"))
        .collect();
    assert!(matches!(
        renderer.finish(&mut targets, first, &mut out),
        Err(RenderError::Stale)
    ));
    let mut other = renderer.targets(W, H).expect("targets");
    let mut later = later.into_iter();
    let wrong = later.next().expect("a later frame");
    assert!(matches!(
        renderer.finish(&mut other, wrong, &mut out),
        Err(RenderError::Stale)
    ));
    let mut expected = Vec::new();
    renderer
        .render_user_frame(&mut other, &frame, &mut expected)
        .expect("frame");
    for submitted in later {
        renderer
            .finish(&mut targets, submitted, &mut out)
            .expect("finish");
        assert!(out == expected, "a frame after a refused one");
    }
}
