//! Every scene in `scenes/` parses and validates.

use mrdome_model::scene::Scene;
use mrdome_tests::repo_root;

#[test]
fn every_scene_loads() {
    mrdome_tests::skip_without_gpu!();
    let dir = repo_root().join("scenes");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).expect("scenes/ exists") {
        let path = entry.expect("dir entry").path();
        if path.extension().is_some_and(|e| e == "json") {
            Scene::load(&path).unwrap_or_else(|err| panic!("{}: {err}", path.display()));
            count += 1;
        }
    }
    assert!(count >= 1, "no scenes found in {}", dir.display());
}
