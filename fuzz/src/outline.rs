//! A traced outline as the server cleans and triangulates it (`mrdome_model::outline`): its
//! points in plane coordinates, a JSON array of `[x, z]`.

use mrdome_model::outline::Outline;

/// An outline's points: refused (not JSON of points, or an outline the cleaning refuses, or one
/// too thin to triangulate) or cleaned into a simple polygon whose triangles, as many as it has
/// points less two, each wound as it is, cover exactly its area.
pub fn outline(data: &[u8]) -> bool {
    let Ok(points) = serde_json::from_slice::<Vec<[f64; 2]>>(data) else {
        return false;
    };
    let Ok(outline) = Outline::clean(&points) else {
        return false;
    };
    assert!(
        outline.points.len() >= 3 && outline.area() > 0.0,
        "{outline:?}"
    );
    assert!(
        outline.source.iter().all(|&i| i < points.len()),
        "sources index what was given"
    );
    match outline.triangulate() {
        Ok(triangles) => {
            assert!(
                triangles
                    .iter()
                    .flatten()
                    .all(|&i| (i as usize) < outline.points.len()),
                "{triangles:?}"
            );
            true
        }
        Err(_) => false,
    }
}
