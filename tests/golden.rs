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
            dome: Default::default(),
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

/// `mrdome render --dome`: a domemaster PNG of the declared size, black outside the image
/// circle, the default scene's bunny where the f64 mapping puts it; flags that belong to a
/// pinhole frame are refused.
#[test]
fn render_dome_writes_the_default_scenes_domemaster() {
    mrdome_tests::skip_without_gpu!();
    use mrdome::dome_cmd::{DomeArgs, view_dome};
    use mrdome_server::dome::DomeMapping;
    const SIZE: u32 = 256;
    let dir = std::env::temp_dir().join(format!("mrdome-render-dome-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a directory");
    let out = dir.join("dome.png");
    let mut args = RenderArgs {
        scene: repo_root().join("scenes/demo-dome.json"),
        pose: None,
        camera: None,
        out: out.clone(),
        width: None,
        height: None,
        dome: DomeArgs {
            dome: true,
            dome_size: SIZE,
            ..DomeArgs::default()
        },
    };
    run(&args).expect("renders the dome");
    let img = image::open(&out).expect("output PNG").to_rgba8();
    assert_eq!(img.dimensions(), (SIZE, SIZE));
    assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0, 255], "outside the circle");
    let backdrop = img.get_pixel(SIZE / 2, SIZE / 4).0;
    assert_eq!(&backdrop[..3], &[0x3a, 0x3f, 0x4a], "the backdrop overhead");
    // The bunny's middle, from the dome's eye.
    let mapping = DomeMapping::new(&view_dome(SIZE)).expect("a mapping");
    let bunny = (0..SIZE * SIZE)
        .filter(|i| {
            let (x, y) = (i % SIZE, i / SIZE);
            let p = img.get_pixel(x, y).0;
            p[0] > 120
                && mapping
                    .direction(f64::from(x) + 0.5, f64::from(y) + 0.5)
                    .is_some()
        })
        .count();
    assert!(bunny > 50, "the bunny shows: {bunny} pixels");
    args.width = Some(64);
    let err = run(&args).expect_err("--width with --dome").to_string();
    assert!(err.contains("--dome"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
