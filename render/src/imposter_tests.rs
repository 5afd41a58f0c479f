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

#[test]
fn gpu_capture_matches_the_f64_reference_and_layer_0_is_the_body() {
    crate::skip_without_gpu!();
    let gpu = crate::test_gpu::gpu();
    let scene = Scene::from_json_str(
        r#"{"name": "box", "meshes": [{"id": "box", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5], "scale": 0.2}]}"#,
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes"),
    )
    .expect("scene");
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    // Odd size: the keyed rows are padded to 64 pixels.
    let (w, h) = (333, 250);
    let mut targets = renderer.targets(w, h).expect("targets");
    let pose = Pose::look_at(
        [0.3, 1.5, 2.5],
        [0.0, 1.0, -1.0],
        Intrinsics::from_vertical_fov(w, h, 65.0),
    )
    .expect("pose");
    let key = [20u8, 210, 70];
    // A person-shaped blob: an ellipse and a rectangle of real pixels on the cloth.
    let real = |x: u32, y: u32| {
        let (fx, fy) = (f64::from(x) - 150.0, f64::from(y) - 70.0);
        (fx / 30.0).powi(2) + (fy / 25.0).powi(2) <= 1.0
            || (125..185).contains(&x) && (95..230).contains(&y)
    };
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
    let card = Card::facing([0.0, 1.6, -1.0], 0.0, [0.3, 1.5, 2.5]);
    let captures = [Imposter { card, layer: 5 }];
    let frame = Frame {
        camera_rgba: Some(&video),
        pose: &pose,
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
    let want = silhouette_reference(&matte, w, h, &pose, &card);
    let worst = got
        .iter()
        .zip(&want)
        .map(|(g, w)| (f64::from(*g) - w).abs())
        .fold(0.0, f64::max);
    assert!(worst < 2e-3, "largest difference {worst}");
    let covered = want.iter().filter(|v| **v >= 0.5).count();
    assert!(
        covered > 1000,
        "the blob lands on the card ({covered} texels)"
    );
    let body = pass.read_layer(renderer.device(), BODY_LAYER);
    assert!(
        body.iter()
            .zip(body_silhouette())
            .all(|(g, w)| (f64::from(*g) - w).abs() < 1e-6)
    );
}
