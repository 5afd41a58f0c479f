//! `mrdome render` of every shipped scene matches its golden image within a tolerance. On
//! failure the test writes `NAME.actual.png` and `NAME.diff.png` beside the golden.

use std::path::PathBuf;

use mrdome::render_cmd::{RenderArgs, run};
use mrdome_tests::{assert_matches_golden, repo_root};

/// Every scene file under `scenes/`, sorted.
fn shipped_scenes() -> Vec<PathBuf> {
    let dir = repo_root().join("scenes");
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("reading {}: {err}", dir.display()))
        .filter_map(Result::ok)
        .map(|entry| entry.path())
        .filter(|path| path.extension().is_some_and(|e| e == "json"))
        .collect();
    scenes.sort();
    scenes
}

fn golden_of(scene: &std::path::Path) -> PathBuf {
    let stem = scene.file_stem().expect("a file name").to_string_lossy();
    repo_root().join("tests/golden").join(format!("{stem}.png"))
}

#[test]
fn every_shipped_scene_has_a_golden_image() {
    let scenes = shipped_scenes();
    assert!(
        scenes.len() >= 5,
        "expected the shipped scenes, found {scenes:?}"
    );
    let missing: Vec<PathBuf> = scenes
        .iter()
        .map(|s| golden_of(s))
        .filter(|g| !g.exists())
        .collect();
    assert!(
        missing.is_empty(),
        "scenes without a golden image: {missing:?}"
    );
}

#[test]
fn every_shipped_scene_matches_its_golden() {
    mrdome_tests::skip_without_gpu!();
    let out_dir = std::env::temp_dir().join(format!("mrdome-golden-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).expect("temp dir");
    for scene in shipped_scenes() {
        let golden = golden_of(&scene);
        let out = out_dir.join(golden.file_name().expect("a file name"));
        let args = RenderArgs {
            scene: scene.clone(),
            pose: None,
            camera: None,
            out: out.clone(),
            width: Some(320),
            height: Some(180),
        };
        run(&args).unwrap_or_else(|err| panic!("{} renders: {err:#}", scene.display()));
        let img = image::open(&out).expect("output PNG").to_rgba8();
        let (w, h) = img.dimensions();
        assert_eq!((w, h), (320, 180));
        // Rasterisers may differ by a level in shading and by a pixel along silhouettes: allow
        // 3 levels everywhere and up to 1 % of pixels beyond that.
        assert_matches_golden(&golden, img.as_raw(), w, h, 3, 0.01);
    }
    std::fs::remove_dir_all(&out_dir).ok();
}
