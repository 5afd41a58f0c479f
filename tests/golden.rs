//! `mrdome render` on the default scene matches its golden image within a tolerance. On failure
//! the test writes `demo-dome.actual.png` and `demo-dome.diff.png` beside the golden.

use mrdome::render_cmd::{RenderArgs, run};
use mrdome_tests::{assert_matches_golden, repo_root};

#[test]
fn default_scene_matches_golden() {
    let out_dir = std::env::temp_dir().join(format!("mrdome-golden-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).expect("temp dir");
    let out = out_dir.join("demo-dome.png");
    let args = RenderArgs {
        scene: repo_root().join("scenes/demo-dome.json"),
        pose: None,
        camera: None,
        out: out.clone(),
        width: Some(320),
        height: Some(180),
    };
    run(&args).expect("render succeeds");
    let img = image::open(&out).expect("output PNG").to_rgba8();
    let (w, h) = img.dimensions();
    assert_eq!((w, h), (320, 180));
    // Rasterisers may differ by a level in shading and by a pixel along silhouettes: allow 3
    // levels everywhere and up to 1 % of pixels beyond that.
    let golden = repo_root().join("tests/golden/demo-dome.png");
    assert_matches_golden(&golden, img.as_raw(), w, h, 3, 0.01);
    std::fs::remove_dir_all(&out_dir).ok();
}
