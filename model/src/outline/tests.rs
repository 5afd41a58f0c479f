//! Lifting against the 1/cos^2 rule at tilts of 0 to 70 degrees; the refusals; the cleaning and
//! the triangulation's hard cases (concave, duplicates, collinear runs, a bow-tie, 3 points, 1,000
//! points), each triangulation's area against the outline's to 1e-9; and a captured table top.

use super::*;
use crate::rng::SplitMix64;
use mrdome_protocol::pose::Intrinsics;

const TABLE_HEIGHT: f64 = 0.75;

/// A 640x480 pinhole, 60 degrees vertically, at `distance` metres from the table's centre,
/// looking at it `tilt` degrees from straight down (at least a degree: straight down has no
/// up for `look_at`).
fn camera(tilt_degrees: f64, distance: f64) -> Pose {
    let tilt = tilt_degrees.to_radians();
    let position = [
        1e-3,
        TABLE_HEIGHT + distance * tilt.cos(),
        distance * tilt.sin() + 1e-3,
    ];
    Pose::look_at(
        position.map(|v| v as f32),
        [0.0, TABLE_HEIGHT as f32, 0.0],
        Intrinsics::from_vertical_fov(640, 480, 60.0),
    )
    .expect("a pose")
}

fn table() -> PlaneFrame {
    PlaneFrame::new([0.0, TABLE_HEIGHT, 0.0], [0.0, 1.0, 0.0]).expect("a plane")
}

/// The corners and edge midpoints of a 1.6 m x 1.0 m table top, counter-clockwise from above.
fn table_outline() -> Vec<DVec3> {
    let (x, z) = (0.8, 0.5);
    [
        [-x, z],
        [0.0, z],
        [x, z],
        [x, 0.0],
        [x, -z],
        [0.0, -z],
        [-x, -z],
        [-x, 0.0],
    ]
    .iter()
    .map(|&[a, b]| DVec3::new(a, TABLE_HEIGHT, b))
    .collect()
}

fn triangle_area(points: &[DVec2], t: [u32; 3]) -> f64 {
    twice_area(&t.map(|i| points[i as usize])) / 2.0
}

/// Triangles that tile `outline`: each wound as the outline, none of zero area, and their areas
/// the outline's to 1e-9 relative.
fn assert_tiles(name: &str, outline: &Outline) {
    let triangles = outline.triangulate().expect("triangulated");
    assert_eq!(
        triangles.len(),
        outline.points.len() - 2,
        "{name}: a simple polygon of n points has n - 2 triangles"
    );
    let mut total = 0.0;
    for t in &triangles {
        let area = triangle_area(&outline.points, *t);
        assert!(area > 0.0, "{name}: triangle {t:?} has area {area}");
        total += area;
    }
    let area = outline.area();
    assert!(area > 0.0, "{name}: counter-clockwise from +y");
    assert!(
        ((total - area) / area).abs() <= 1e-9,
        "{name}: triangles {total} against the outline's {area}"
    );
}

#[test]
fn a_traced_rectangle_with_one_pixel_of_noise_comes_back_within_the_rule() {
    let mut rng = SplitMix64::new(17);
    let plane = table();
    for tilt in [1.0, 20.0, 40.0, 55.0, 70.0] {
        for distance in [3.0, 4.0, 6.0] {
            let pose = camera(tilt, distance);
            let truth = table_outline();
            let noise: Vec<[f64; 2]> = truth
                .iter()
                .map(|_| [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)])
                .collect();
            let pixels: Vec<[f64; 2]> = truth
                .iter()
                .zip(&noise)
                .map(|(p, n)| {
                    let [x, y] = pose.project(p.to_array()).expect("in front");
                    [x + n[0], y + n[1]]
                })
                .collect();
            let lifted = lift(&pose, &pixels, &plane).expect("lifted");
            for ((l, p), n) in lifted.iter().zip(&truth).zip(&noise) {
                let error = l.world.distance(*p);
                let moved = (n[0] * n[0] + n[1] * n[1]).sqrt();
                // The rule is first order. The second-order term, tan(theta) times the angle
                // moved, is under 2 % here (the far corners at 73 degrees, 1.4 px).
                let bound = 1.02 * moved * l.metres_per_pixel;
                assert!(
                    error <= bound,
                    "tilt {tilt}, {distance} m: {error} m off, the rule allows {bound} m"
                );
                assert!((l.world.y - TABLE_HEIGHT).abs() < 1e-12, "on the plane");
            }
        }
    }
}

#[test]
fn the_rule_is_tight_where_the_error_is_largest_and_grows_as_one_over_cos_squared() {
    let plane = table();
    let pose = camera(60.0, 3.0);
    // Straight at the table's centre: the worst way to move one pixel is along the tilt.
    let centre = pose.project([0.0, TABLE_HEIGHT, 0.0]).expect("in front");
    let lifted = lift(&pose, &[centre], &plane).expect("lifted")[0];
    let worst = (0..16)
        .map(|k| {
            let a = f64::from(k) * std::f64::consts::PI / 8.0;
            let moved = [centre[0] + a.cos(), centre[1] + a.sin()];
            lift(&pose, &[moved], &plane).expect("lifted")[0]
                .world
                .distance(lifted.world)
        })
        .fold(0.0, f64::max);
    assert!(
        worst >= 0.9 * lifted.metres_per_pixel && worst <= 1.01 * lifted.metres_per_pixel,
        "one pixel moves the point {worst} m, the rule says {} m",
        lifted.metres_per_pixel
    );
    // The same camera distance from the plane at a steeper angle: the error per pixel grows as
    // 1 / cos^2 of the incidence (and the pixel's own angle, which shrinks off-axis).
    let d = f64::from(pose.position[1]) - TABLE_HEIGHT;
    let near = lift(&pose, &[[320.0, 240.0]], &plane).expect("lifted")[0];
    let cos = near.incidence_degrees.to_radians().cos();
    let f = f64::from(pose.intrinsics.fy);
    let expected = d / f / (cos * cos);
    assert!(
        ((near.metres_per_pixel - expected) / expected).abs() < 1e-3,
        "{} against {expected}",
        near.metres_per_pixel
    );
}

#[test]
fn grazing_behind_and_broken_points_are_refused_by_index() {
    let plane = table();
    let pose = camera(70.0, 3.0);
    let good = pose.project([0.0, TABLE_HEIGHT, 0.0]).expect("in front");
    // The image's top row looks over the table's plane at 70 degrees tilt plus 30 degrees.
    match lift(&pose, &[good, [320.0, 0.0]], &plane) {
        Err(OutlineError::Behind { index: 1 }) => {}
        other => panic!("expected behind at 1, got {other:?}"),
    }
    // A point on the plane 80 degrees from the normal, below the horizon and in view.
    let [x, y, z] = pose.position.map(f64::from);
    let far = (y - TABLE_HEIGHT) * 80f64.to_radians().tan();
    let grazing = pose.project([x, TABLE_HEIGHT, z - far]).expect("in front");
    match lift(&pose, &[good, good, grazing], &plane) {
        Err(OutlineError::Grazing { index: 2, degrees }) => {
            assert!(
                degrees > MAX_INCIDENCE_DEGREES && degrees < 90.0,
                "{degrees}"
            );
        }
        other => panic!("expected grazing at 2, got {other:?}"),
    }
    assert_eq!(
        lift(&pose, &[good, [f64::NAN, 1.0]], &plane),
        Err(OutlineError::NotFinite { index: 1 })
    );
    assert!(matches!(
        PlaneFrame::new([0.0; 3], [0.0; 3]),
        Err(OutlineError::BadNormal(_))
    ));
    assert!(matches!(
        PlaneFrame::new([f64::INFINITY, 0.0, 0.0], [0.0, 1.0, 0.0]),
        Err(OutlineError::BadPlanePoint(_))
    ));
}

#[test]
fn a_concave_outline_tiles_exactly() {
    // An L, and a star with 7 arms.
    let l = [
        [0.0, 0.0],
        [0.0, -2.0],
        [1.0, -2.0],
        [1.0, -1.0],
        [2.0, -1.0],
        [2.0, 0.0],
    ];
    let outline = Outline::clean(&l).expect("clean");
    assert_tiles("L", &outline);
    assert!((outline.area() - 3.0).abs() < 1e-12);
    let star: Vec<[f64; 2]> = (0..14)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::PI / 7.0;
            let r = if i % 2 == 0 { 1.0 } else { 0.35 };
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    assert_tiles("star", &Outline::clean(&star).expect("clean"));
}

#[test]
fn duplicates_and_collinear_runs_are_merged_and_the_winding_made_counter_clockwise() {
    // A 2 m x 1 m rectangle, counter-clockwise seen from +y, with repeated points, a point 0.1 mm from
    // its neighbour, runs of collinear points and the first point repeated at the end.
    let given = [
        [0.0, 0.0],
        [0.0, 0.0],
        [1.0, 0.0],
        [1.0001, 0.0],
        [2.0, 0.0],
        [2.0, -0.25],
        [2.0, -0.5],
        [2.0, -1.0],
        [1.0, -1.0],
        [0.0, -1.0],
        [0.0, -0.5],
        [0.0, 0.0],
    ];
    let outline = Outline::clean(&given).expect("clean");
    assert_eq!(outline.points.len(), 4, "{:?}", outline.points);
    assert!((outline.area() - 2.0).abs() < 1e-12);
    assert_tiles("rectangle", &outline);
    // Reversed to counter-clockwise; the sources are the given points it kept.
    for (p, &s) in outline.points.iter().zip(&outline.source) {
        assert_eq!(p.to_array(), given[s]);
    }
    // Given clockwise, it is reversed.
    let reversed: Vec<[f64; 2]> = given.iter().rev().copied().collect();
    let outline = Outline::clean(&reversed).expect("clean");
    assert!((outline.area() - 2.0).abs() < 1e-12);
    for (p, &s) in outline.points.iter().zip(&outline.source) {
        assert_eq!(p.to_array(), reversed[s]);
    }
}

#[test]
fn a_bow_tie_is_refused_naming_its_crossing_segments() {
    let bow_tie = [[0.0, 0.0], [1.0, -1.0], [1.0, 0.0], [0.0, -1.0]];
    assert_eq!(
        Outline::clean(&bow_tie),
        Err(OutlineError::SelfIntersecting {
            first: 0,
            second: 2
        })
    );
    // Touching at a point is crossing too; a spike folded back over its own edge as well.
    let touching = [[0.0, 0.0], [2.0, 0.0], [2.0, -2.0], [1.0, 0.0], [0.0, -2.0]];
    assert!(matches!(
        Outline::clean(&touching),
        Err(OutlineError::SelfIntersecting { .. })
    ));
    let spike = [[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, -1.0]];
    assert!(matches!(
        Outline::clean(&spike),
        Err(OutlineError::SelfIntersecting { .. })
    ));
}

#[test]
fn three_points_make_one_triangle_and_fewer_or_a_line_make_none() {
    let outline = Outline::clean(&[[0.0, 0.0], [1.0, 0.0], [0.0, -1.0]]).expect("clean");
    assert_eq!(outline.triangulate().expect("triangulated").len(), 1);
    assert_tiles("triangle", &outline);
    for given in [
        vec![[0.0, 0.0], [1.0, 0.0]],
        vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
        vec![[0.0, 0.0], [0.0005, 0.0], [0.0, 0.0005]],
        vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 0.0]],
    ] {
        assert!(
            matches!(Outline::clean(&given), Err(OutlineError::TooFewPoints(_))),
            "{given:?}"
        );
    }
}

#[test]
fn a_thousand_point_outline_tiles_exactly() {
    let mut rng = SplitMix64::new(5);
    // A ragged circle: every radius its own, so that about half the points are reflex.
    let points: Vec<[f64; 2]> = (0..1000)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::TAU / 1000.0;
            let r = rng.range(0.8, 1.2);
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    let outline = Outline::clean(&points).expect("clean");
    assert_eq!(outline.points.len(), 1000);
    assert_tiles("1,000 points", &outline);
}

#[test]
fn too_many_points_too_much_area_and_nan_are_refused() {
    let many: Vec<[f64; 2]> = (0..=MAX_OUTLINE_POINTS)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / (MAX_OUTLINE_POINTS + 1) as f64;
            [a.cos(), a.sin()]
        })
        .collect();
    assert_eq!(
        Outline::clean(&many),
        Err(OutlineError::TooManyPoints(MAX_OUTLINE_POINTS + 1))
    );
    let field = [[0.0, 0.0], [20.0, 0.0], [20.0, -20.0], [0.0, -20.0]];
    assert!(matches!(
        Outline::clean(&field),
        Err(OutlineError::TooLarge { area_m2 }) if (area_m2 - 400.0).abs() < 1e-9
    ));
    assert_eq!(
        Outline::clean(&[[0.0, 0.0], [1.0, f64::NAN], [0.0, -1.0]]),
        Err(OutlineError::NotFinite { index: 1 })
    );
}

#[test]
fn a_table_top_traced_in_a_camera_frame_becomes_its_plane_record() {
    let pose = camera(45.0, 3.0);
    // Traced clockwise on screen from the far left corner, corners only.
    let corners = [[-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [-0.8, 0.5]];
    let pixels: Vec<[f64; 2]> = corners
        .iter()
        .map(|&[x, z]| pose.project([x, TABLE_HEIGHT, z]).expect("in front"))
        .collect();
    let naming = Naming {
        id: "table".into(),
        kind: PhantomKind::Table,
        revision: 1,
    };
    let record = capture(naming, &pose, &pixels, &table()).expect("captured");
    assert_eq!(record.orientation, PlaneOrientation::Horizontal);
    assert!((record.area - 1.6).abs() < 1e-6, "{}", record.area);
    assert_eq!(record.triangles.len(), 2);
    assert!(record.polygon.iter().all(|p| p[1] == 0.0));
    // Its points in the world are the table's corners, to the f32 pose's precision.
    for p in world_polygon(&record) {
        assert!(
            corners.iter().any(|&[x, z]| DVec3::new(x, TABLE_HEIGHT, z)
                .distance(DVec3::from_array(p))
                < 1e-5),
            "{p:?}"
        );
    }
    let json = serde_json::to_string(&record).expect("json");
    let back: PlaneRecord = serde_json::from_str(&json).expect("parsed");
    assert_eq!(
        (&back.id, back.kind, &back.triangles, back.revision),
        (&record.id, record.kind, &record.triangles, record.revision)
    );
    for (a, b) in back.polygon.iter().zip(&record.polygon) {
        assert!((DVec3::from_array(*a) - DVec3::from_array(*b)).length() < 1e-12);
    }
    assert!(json.contains("\"kind\":\"table\"") && json.contains("\"orientation\":\"horizontal\""));
}

#[test]
fn a_wall_is_vertical_and_its_frame_is_right_handed() {
    for normal in [
        [1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0],
        [0.3, 0.9, 0.1],
        [0.0, -1.0, 0.0],
    ] {
        let frame = PlaneFrame::new([0.5, 1.0, -2.0], normal).expect("a plane");
        assert!((frame.x.cross(frame.y) - frame.z).length() < 1e-12);
        assert!(frame.x.dot(frame.y).abs() < 1e-12);
        let q = frame.orientation();
        let rotation = DQuat::from_xyzw(q[0], q[1], q[2], q[3]);
        assert!((rotation * DVec3::Y - frame.y).length() < 1e-12);
        let p = DVec2::new(0.3, -0.7);
        assert!((frame.to_plane(frame.to_world(p)) - p).length() < 1e-12);
    }
    assert_eq!(
        PlaneOrientation::of([1.0, 0.0, 0.0]),
        PlaneOrientation::Vertical
    );
    assert_eq!(
        PlaneOrientation::of([0.0, -1.0, 0.0]),
        PlaneOrientation::Horizontal
    );
    assert_eq!(
        PlaneOrientation::of([0.3, 0.9, 0.1]),
        PlaneOrientation::Other
    );
}
