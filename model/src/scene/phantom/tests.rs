//! Phantom shapes: each one's tessellation covers its surface exactly, wound and lit toward the
//! side it faces; rays meet it where geometry says; a scene file's polygon, box and quad are
//! checked, and what is wrong with one is named.

use std::path::Path;

use super::*;
use crate::outline::{Naming, PlaneFrame, PlaneRecord, world_polygon};
use crate::scene::{Scene, SceneError};

fn triangle_area([a, b, c]: [DVec3; 3]) -> f64 {
    (b - a).cross(c - a).length() / 2.0
}

/// The mesh's triangles: each of positive area, wound counter-clockwise about its vertices'
/// normal; and their total area.
fn mesh_area(mesh: &PhantomMesh) -> f64 {
    let v = |i: u32| DVec3::from_array(mesh.positions[i as usize].map(f64::from));
    mesh.indices
        .chunks_exact(3)
        .map(|t| {
            let [a, b, c] = [v(t[0]), v(t[1]), v(t[2])];
            let n = DVec3::from_array(mesh.normals[t[0] as usize].map(f64::from));
            let facing = (b - a).cross(c - a).dot(n);
            assert!(facing > 0.0, "triangle {t:?} winds against its normal");
            triangle_area([a, b, c])
        })
        .sum()
}

fn scene_with(phantom: serde_json::Value) -> Result<Scene, SceneError> {
    let json = serde_json::json!({"name": "phantoms", "phantoms": [phantom]});
    Scene::from_json_str(&json.to_string(), Path::new("."))
}

fn table_record() -> PlaneRecord {
    // A concave table top traced from above, on a plane tilted 30 degrees about x.
    let plane = PlaneFrame::new(
        [0.0, 0.8, 0.0],
        [0.0, 30f64.to_radians().cos(), 30f64.to_radians().sin()],
    )
    .expect("a plane");
    let outline = [
        [-0.8, 0.5],
        [0.8, 0.5],
        [0.8, -0.5],
        [0.0, -0.1],
        [-0.8, -0.5],
    ];
    let pose = mrdome_protocol::Pose::look_at(
        [0.0, 3.0, 1.0],
        [0.0, 0.8, 0.0],
        mrdome_protocol::Intrinsics::from_vertical_fov(640, 480, 60.0),
    )
    .expect("a pose");
    let pixels: Vec<[f64; 2]> = outline
        .iter()
        .map(|p| {
            pose.project(plane.to_world(DVec2::from_array(*p)).to_array())
                .expect("in view")
        })
        .collect();
    let naming = Naming {
        id: "table".into(),
        kind: PhantomKind::Table,
        revision: 1,
    };
    crate::outline::capture(naming, &pose, &pixels, &plane).expect("captured")
}

#[test]
fn a_box_is_six_faces_wound_outward_that_cover_its_surface() {
    let scene = scene_with(serde_json::json!({"id": "crate", "kind": "prop",
        "box": {"center": [0.9, 0.225, -0.3], "size": [0.5, 0.45, 0.4], "yaw_degrees": 20}}))
    .expect("scene");
    let phantom = &scene.phantoms[0];
    assert!(phantom.is_closed());
    let surface = 2.0 * (0.5 * 0.45 + 0.45 * 0.4 + 0.5 * 0.4);
    let mesh = phantom.mesh();
    assert!(
        (mesh_area(&mesh) - surface).abs() < 1e-5,
        "{}",
        mesh_area(&mesh)
    );
    let triangles = phantom.triangles();
    assert_eq!(triangles.len(), 12);
    let centre = DVec3::new(0.9, 0.225, -0.3);
    let mut area = 0.0;
    for t in &triangles {
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        let mid = (t[0] + t[1] + t[2]) / 3.0;
        assert!(n.dot(mid - centre) > 0.0, "{t:?} faces inward");
        area += triangle_area(*t);
    }
    assert!((area - surface).abs() < 1e-6, "{area}");
    // Its faces are tessellated in cells of at most 5 cm.
    assert!(mesh.indices.len() / 3 > 12 * 50);
    // A ray from the side meets the face turned toward it, 20 degrees about the vertical.
    let hit = phantom
        .hit(DVec3::new(-1.0, 0.2, -0.3), DVec3::X)
        .expect("a hit");
    let yaw = 20f64.to_radians();
    assert!(
        (hit.normal - DVec3::new(-yaw.cos(), 0.0, yaw.sin())).length() < 1e-9,
        "{hit:?}"
    );
    assert!(
        phantom.hit(DVec3::new(-1.0, 0.6, -0.3), DVec3::X).is_none(),
        "over its top"
    );
    let bounds = phantom.world_bounds();
    assert!((bounds.min[1] - 0.0).abs() < 1e-6 && (bounds.max[1] - 0.45).abs() < 1e-6);
}

#[test]
fn a_captured_polygon_is_a_phantom_in_its_own_plane_that_keeps_its_area() {
    let record = table_record();
    let spec = serde_json::json!({"id": "table", "kind": "table",
        "polygon": {"pose": record.pose, "points": record.polygon}});
    let scene = scene_with(spec).expect("scene");
    let phantom = &scene.phantoms[0];
    assert_eq!(phantom.kind, PhantomKind::Table);
    assert!(!phantom.is_closed());
    let mesh = phantom.mesh();
    let area = mesh_area(&mesh);
    assert!(
        ((area - record.area) / record.area).abs() < 1e-6,
        "{area} against {}",
        record.area
    );
    // Tessellated for the environment's shadow to interpolate, its normal the plane's.
    assert!(mesh.indices.len() / 3 >= 100);
    let normal = DVec3::new(0.0, 30f64.to_radians().cos(), 30f64.to_radians().sin());
    for n in &mesh.normals {
        assert!((DVec3::from_array(n.map(f64::from)) - normal).length() < 1e-6);
    }
    // Its points in the world are the record's.
    let world = world_polygon(&record);
    for t in phantom.triangles() {
        for c in t {
            assert!(
                world
                    .iter()
                    .any(|w| (DVec3::from_array(*w) - c).length() < 1e-9)
            );
        }
    }
    // Its spec is the record's, and loads into the same phantom.
    let again = scene.with_phantoms(&[phantom.spec()]).expect("again");
    assert_eq!(&again.phantoms[0], phantom);
}

#[test]
fn a_quad_is_its_grid_facing_up() {
    let scene = scene_with(serde_json::json!({"id": "floor",
        "quad": {"center": [0.0, 0.0, 0.0], "size": [4.0, 2.0], "subdivisions": 8}}))
    .expect("scene");
    let phantom = &scene.phantoms[0];
    assert_eq!(phantom.kind, PhantomKind::Prop);
    let mesh = phantom.mesh();
    assert_eq!(mesh.positions.len(), 81);
    assert!((mesh_area(&mesh) - 8.0).abs() < 1e-9);
    assert!(mesh.normals.iter().all(|n| *n == [0.0, 1.0, 0.0]));
    let hit = phantom
        .hit(DVec3::new(1.9, 1.0, 0.9), DVec3::NEG_Y)
        .expect("a hit");
    assert!((hit.t - 1.0).abs() < 1e-12 && hit.normal == DVec3::Y);
    assert!(
        phantom
            .hit(DVec3::new(2.1, 1.0, 0.0), DVec3::NEG_Y)
            .is_none()
    );
}

#[test]
fn what_is_wrong_with_a_phantom_is_named() {
    let field_of = |phantom: serde_json::Value| match scene_with(phantom) {
        Err(SceneError::Invalid { field, reason, .. }) => format!("{field}: {reason}"),
        other => panic!("expected a field error, got {other:?}"),
    };
    let two = field_of(
        serde_json::json!({"id": "x", "quad": {"center": [0, 0, 0], "size": [1, 1]},
        "box": {"center": [0, 0, 0], "size": [1, 1, 1]}}),
    );
    assert!(two.contains("exactly one shape"), "{two}");
    let none = field_of(serde_json::json!({"id": "x"}));
    assert!(none.contains("exactly one shape"), "{none}");
    let flat_box =
        field_of(serde_json::json!({"id": "x", "box": {"center": [0, 0, 0], "size": [1, 0, 1]}}));
    assert!(flat_box.starts_with("phantoms[0].box.size"), "{flat_box}");
    let identity = serde_json::json!({"position": [0, 0, 0], "orientation": [0, 0, 0, 1]});
    let bow_tie = field_of(serde_json::json!({"id": "x", "polygon": {"pose": identity,
        "points": [[0, 0, 0], [1, 0, -1], [1, 0, 0], [0, 0, -1]]}}));
    assert!(
        bow_tie.starts_with("phantoms[0].polygon.points") && bow_tie.contains("crosses itself"),
        "{bow_tie}"
    );
    let lifted = field_of(serde_json::json!({"id": "x", "polygon": {"pose": identity,
        "points": [[0, 0, 0], [1, 0.5, 0], [0, 0, -1]]}}));
    assert!(lifted.contains("points[1]"), "{lifted}");
    let skewed = field_of(serde_json::json!({"id": "x", "polygon": {
        "pose": {"position": [0, 0, 0], "orientation": [0, 0, 0, 2]},
        "points": [[0, 0, 0], [1, 0, 0], [0, 0, -1]]}}));
    assert!(
        skewed.starts_with("phantoms[0].polygon.pose.orientation"),
        "{skewed}"
    );
    let huge = field_of(serde_json::json!({"id": "x", "polygon": {"pose": identity,
        "points": [[0, 0, 0], [20, 0, 0], [20, 0, -20], [0, 0, -20]]}}));
    assert!(huge.contains("square metres"), "{huge}");
    let sofa = scene_with(serde_json::json!({"id": "x", "kind": "sofa",
        "quad": {"center": [0, 0, 0], "size": [1, 1]}}));
    assert!(matches!(sofa, Err(SceneError::Parse { .. })), "{sofa:?}");
}
