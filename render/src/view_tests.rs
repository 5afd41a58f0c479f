//! The frame plan's structure on the GPU: renderers of different scenes sharing one device keep
//! to themselves, and a view of several cameras renders each exactly as that camera alone.

use mrdome_protocol::{KeyColor, Pose};

use super::frame::{Frame, People};
use super::projection::cube_faces;
use super::tests::{demo_scene, scenes_dir};
use super::{FrameTargets, Renderer, TransferRequest};
use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::rng::SplitMix64;
use mrdome_model::scene::Scene;

const W: u32 = 80;
const H: u32 = 60;
const FRAMES: usize = 3;

fn keyer() -> Keyer {
    Keyer::new(KeyColor::new(0, 255, 0), KeyParams::default()).expect("keyer")
}

/// Frame `i` of a short orbit around the scene's viewpoint.
fn orbit(scene: &Scene, i: usize) -> Pose {
    let mut pose = scene.default_pose(W, H);
    pose.position[0] += 0.15 * i as f32;
    pose.position[1] -= 0.05 * i as f32;
    pose
}

/// One scene's frames: a keyed camera frame where the scene keys, colour transfer on, and
/// what each frame rendered (pixels and statistics).
struct Sequence {
    scene: Scene,
    videos: Vec<Vec<u8>>,
    keyed: bool,
}

impl Sequence {
    fn new(scene: Scene, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        Sequence {
            keyed: scene.keying.enabled,
            videos: (0..FRAMES)
                .map(|_| rng.bytes((W * H * 4) as usize))
                .collect(),
            scene,
        }
    }

    fn frame(
        &self,
        renderer: &mut Renderer,
        targets: &mut FrameTargets,
        i: usize,
    ) -> (Vec<u8>, Option<super::TransferReport>) {
        let keyer = keyer();
        let transfer = TransferRequest::from_settings(&Default::default());
        let mut out = Vec::new();
        let report = renderer
            .render_frame(
                targets,
                Some(&self.videos[i]),
                &orbit(&self.scene, i),
                self.keyed.then_some(&keyer),
                &transfer,
                &mut out,
            )
            .expect("frame");
        (out, report.transfer)
    }
}

#[test]
fn two_scenes_rendered_alternately_on_one_device_match_each_rendered_alone() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let load = |name: &str| Scene::load(&scenes_dir().join(name)).expect("scene loads");
    let sequences = [
        Sequence::new(demo_scene(), 0x5eed_0101),
        Sequence::new(load("three-lights.json"), 0x5eed_0102),
    ];
    assert!(sequences[0].keyed && !sequences[1].keyed);
    // Each alone, on a fresh renderer.
    let alone: Vec<Vec<_>> = sequences
        .iter()
        .map(|s| {
            let mut renderer = Renderer::new(gpu, &s.scene).expect("renderer");
            let mut targets = renderer.targets(W, H).expect("targets");
            (0..FRAMES)
                .map(|i| s.frame(&mut renderer, &mut targets, i))
                .collect()
        })
        .collect();
    // Both on the same device, frame by frame in turn.
    let mut renderers: Vec<(Renderer, FrameTargets)> = sequences
        .iter()
        .map(|s| {
            let renderer = Renderer::new(gpu, &s.scene).expect("renderer");
            let targets = renderer.targets(W, H).expect("targets");
            (renderer, targets)
        })
        .collect();
    for i in 0..FRAMES {
        for ((sequence, (renderer, targets)), alone) in
            sequences.iter().zip(renderers.iter_mut()).zip(&alone)
        {
            let (pixels, transfer) = sequence.frame(renderer, targets, i);
            let name = &sequence.scene.name;
            assert!(
                pixels == alone[i].0,
                "{name}, frame {i}: the pixels differ from the scene rendered alone"
            );
            assert_eq!(transfer, alone[i].1, "{name}, frame {i}");
            assert!(transfer.is_some(), "the transfer ran");
        }
    }
    // The scenes differ, so the comparison could tell them apart.
    assert!(alone[0][0].0 != alone[1][0].0);
}

#[test]
fn a_cube_of_six_cameras_matches_six_pinhole_renders() {
    crate::skip_without_gpu!();
    const SIZE: u32 = 48;
    let gpu = crate::test_gpu::gpu();
    let scene = demo_scene();
    // Beside the bunny: it fills part of two faces, the others see the backdrop or the video.
    let faces = cube_faces([0.55, 0.4, 0.55], SIZE);
    let mut rng = SplitMix64::new(0x5eed_0201);
    let videos: Vec<Vec<u8>> = (0..faces.len())
        .map(|_| rng.bytes((SIZE * SIZE * 4) as usize))
        .collect();
    let keyer = keyer();
    let transfer = TransferRequest::from_settings(&Default::default());
    let off = TransferRequest::OFF;
    // With camera frames (keyed, colour transfer on), then without (the backdrop).
    for with_video in [true, false] {
        let frames: Vec<Frame<'_>> = faces
            .iter()
            .zip(&videos)
            .map(|(pose, video)| Frame {
                camera_rgba: with_video.then_some(video.as_slice()),
                pose,
                keyer: Some(&keyer),
                people: People::default(),
                transfer: if with_video { &transfer } else { &off },
            })
            .collect();
        let mut cube = Renderer::new(gpu, &scene).expect("renderer");
        let mut targets: Vec<FrameTargets> = (0..faces.len())
            .map(|_| cube.targets(SIZE, SIZE).expect("targets"))
            .collect();
        let mut outs = vec![Vec::new(); faces.len()];
        let report = cube
            .render_view(&mut targets, &frames, &mut outs)
            .expect("cube view");
        let mut pinhole = Renderer::new(gpu, &scene).expect("renderer");
        let mut drawn = 0;
        for (i, frame) in frames.iter().enumerate() {
            let mut targets = pinhole.targets(SIZE, SIZE).expect("targets");
            let mut out = Vec::new();
            let alone = pinhole
                .render_user_frame(&mut targets, frame, &mut out)
                .expect("one face");
            drawn += alone.shadow_layers_drawn;
            assert!(
                out == outs[i],
                "face {i} (video: {with_video}) differs from its pinhole render"
            );
            assert_eq!(alone.transfer, report.transfers[i], "face {i}");
            assert!(with_video || alone.transfer.is_none());
        }
        // Faces with the bunny in view run the transfer; the others show only the video.
        assert_eq!(
            report.transfers.iter().any(Option::is_some),
            with_video,
            "some face sees the bunny"
        );
        assert_eq!(report.shadow_layers_drawn, drawn, "the same shadow maps");
        assert!(report.transfers[faces.len()..].iter().all(Option::is_none));
        // The faces see different things.
        assert!(outs.iter().any(|o| *o != outs[0]), "video: {with_video}");
    }
    // A view needs as many targets and outputs as cameras, and at most six.
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let mut targets = vec![renderer.targets(SIZE, SIZE).expect("targets")];
    let frame = Frame {
        camera_rgba: None,
        pose: &faces[0],
        keyer: None,
        people: People::default(),
        transfer: &off,
    };
    let mut outs = vec![Vec::new(); 2];
    assert!(matches!(
        renderer.render_view(&mut targets, &[frame, frame], &mut outs),
        Err(super::RenderError::View { .. })
    ));
    assert!(matches!(
        renderer.render_view(&mut [], &[], &mut []),
        Err(super::RenderError::View { .. })
    ));
}
