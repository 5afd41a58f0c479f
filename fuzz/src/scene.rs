//! The scene file as the server loads it, with mesh and probe paths relative to the
//! repository's `scenes/` folder, so that the shipped scenes' meshes load.

use std::path::Path;

use mrdome_model::scene::Scene;

/// Where a fuzzed scene's paths start: the shipped scenes' folder.
fn scenes_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes"))
}

/// A scene file's text: refused with an error naming the field at fault, or loaded to a scene
/// whose checks hold.
pub fn scene(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    match Scene::from_json_str(text, scenes_dir()) {
        Ok(scene) => {
            let bounds = scene.bounds();
            assert!(
                bounds.min.iter().chain(&bounds.max).all(|v| !v.is_nan()),
                "{bounds:?}"
            );
            let (width, height) = scene.viewpoint_size();
            assert!(width > 0 && height > 0, "viewpoint {width}x{height}");
            if let Err(err) = scene.default_pose(width, height).validated() {
                panic!("a loaded scene's viewpoint is not a valid pose: {err}");
            }
            true
        }
        Err(err) => {
            assert!(!err.to_string().is_empty());
            false
        }
    }
}
