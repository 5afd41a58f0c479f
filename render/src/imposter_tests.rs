//! The imposter pass on the GPU: silhouette capture against the f64 reference, cards drawn
//! into a view and into shadow maps.

use std::path::Path;

use mrdome_protocol::{Intrinsics, KeyColor, Pose};

use crate::imposter_pass::*;
use crate::{Frame, Renderer, TransferRequest};
use crate::{Imposter, People};
use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::imposter::Card;
use mrdome_model::imposter::{body_silhouette, silhouette_reference};
use mrdome_model::scene::Scene;

/// Odd size: the keyed rows are padded to 64 pixels.
const CAPTURE_SIZE: (u32, u32) = (333, 250);

/// A renderer of a small box, keying.
fn box_renderer() -> Renderer {
    let scene = Scene::from_json_str(
        r#"{"name": "box", "meshes": [{"id": "box", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5], "scale": 0.2}]}"#,
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes"),
    )
    .expect("scene");
    Renderer::new(crate::test_gpu::gpu(), &scene).expect("renderer")
}

/// A pinhole at `[0.3, 1.5, 2.5]` looking toward `at`.
fn camera_toward(at: [f32; 3]) -> Pose {
    let (w, h) = CAPTURE_SIZE;
    Pose::look_at(
        [0.3, 1.5, 2.5],
        at,
        Intrinsics::from_vertical_fov(w, h, 65.0),
    )
    .expect("pose")
}

/// A keyed frame with a person-shaped blob of real pixels (where `real`) sent from `pose`,
/// which sees best the person with eyes at `[0.0, 1.6, -1.0]`: the GPU's capture of their
/// card into layer 5, the f64 reference's, and the renderer.
fn capture(pose: &Pose, real: impl Fn(u32, u32) -> bool) -> (Vec<f32>, Vec<f64>, Renderer) {
    let mut renderer = box_renderer();
    let (w, h) = CAPTURE_SIZE;
    let mut targets = renderer.targets(w, h).expect("targets");
    let key = [20u8, 210, 70];
    let video: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let [r, g, b] = if real(i % w, i / w) {
                [140, 90, 80]
            } else {
                key
            };
            [r, g, b, 255]
        })
        .collect();
    let matte: Vec<f64> = (0..w * h)
        .map(|i| if real(i % w, i / w) { 1.0 } else { 0.0 })
        .collect();
    let keyer = Keyer::new(KeyColor(key), KeyParams::default()).expect("keyer");
    let card = person_card();
    let captures = [Imposter { card, layer: 5 }];
    let frame = Frame {
        camera_rgba: Some(&video),
        pose,
        keyer: Some(&keyer),
        people: People {
            imposters: &[],
            captures: &captures,
            casters: &[],
            seen_at: None,
        },
        transfer: &TransferRequest::OFF,
    };
    let mut out = Vec::new();
    renderer
        .render_user_frame(&mut targets, &frame, &mut out)
        .expect("frame");
    let pass = renderer
        .imposters
        .as_ref()
        .expect("imposters with meshes and keying");
    let got = pass.read_layer(renderer.device(), 5);
    let want = silhouette_reference(&matte, w, h, pose, &card);
    (got, want, renderer)
}

/// The card of the person the capture tests' cameras see.
fn person_card() -> Card {
    Card::facing([0.0, 1.6, -1.0], 0.0, [0.3, 1.5, 2.5])
}

/// The largest difference between a captured layer and its reference, and the texels the
/// reference covers.
fn worst_and_covered(got: &[f32], want: &[f64]) -> (f64, usize) {
    let worst = got
        .iter()
        .zip(want)
        .map(|(g, w)| (f64::from(*g) - w).abs())
        .fold(0.0, f64::max);
    (worst, want.iter().filter(|v| **v >= 0.5).count())
}

#[test]
fn gpu_capture_matches_the_f64_reference_and_layer_0_is_the_body() {
    crate::skip_without_gpu!();
    // An ellipse and a rectangle.
    let blob = |x: u32, y: u32| {
        let (fx, fy) = (f64::from(x) - 150.0, f64::from(y) - 70.0);
        (fx / 30.0).powi(2) + (fy / 25.0).powi(2) <= 1.0
            || (125..185).contains(&x) && (95..230).contains(&y)
    };
    let (got, want, renderer) = capture(&camera_toward([0.0, 1.0, -1.0]), blob);
    let (worst, covered) = worst_and_covered(&got, &want);
    assert!(worst < 2e-3, "largest difference {worst}");
    assert!(
        covered > 1000,
        "the blob lands on the card ({covered} texels)"
    );
    let pass = renderer.imposters.as_ref().expect("imposters");
    let body = pass.read_layer(renderer.device(), BODY_LAYER);
    assert!(
        body.iter()
            .zip(body_silhouette())
            .all(|(g, w)| (f64::from(*g) - w).abs() < 1e-6)
    );
}

/// A fisheye camera captures the silhouettes it sees best through its lens, equidistant and
/// Kannala–Brandt: a blob about where the lens puts the person, well off its axis.
#[test]
fn gpu_capture_through_fisheye_lenses_matches_the_f64_reference() {
    crate::skip_without_gpu!();
    let (w, h) = CAPTURE_SIZE;
    let person = person_card();
    for (name, k) in [
        ("equidistant", None),
        ("Kannala-Brandt", Some([0.05, -0.01, 0.002, -0.0005])),
    ] {
        // Turned away from the person, who is then far off the axis, where the lens bends.
        let pose =
            crate::fisheye::tests::with_lens(camera_toward([1.2, 1.3, -1.0]), w, h, 160.0, k);
        let at = |v: f64| pose.project(person.point(0.5, v)).expect("in view");
        let [cx, cy] = at(0.5);
        let tall = at(1.0)[1] - at(0.0)[1];
        // A blob the card's height tall and half as wide, about its centre.
        let blob = move |x: u32, y: u32| {
            let (dx, dy) = (f64::from(x) + 0.5 - cx, f64::from(y) + 0.5 - cy);
            (dx / (0.25 * tall)).powi(2) + (dy / (0.5 * tall)).powi(2) <= 1.0
        };
        let (got, want, _) = capture(&pose, blob);
        let (worst, covered) = worst_and_covered(&got, &want);
        assert!(worst < 2e-3, "{name}: largest difference {worst}");
        assert!(
            covered > 1000,
            "{name}: the blob lands on the card ({covered} texels)"
        );
    }
}
