//! `mrdome capture-plane` as a user runs it: a table top traced on a frame, and the mistakes a
//! user makes, each refused with what was wrong.

use std::path::Path;

use super::*;
use mrdome_protocol::pose::Intrinsics;

const CORNERS: [[f64; 2]; 4] = [[-0.8, -0.5], [0.8, -0.5], [0.8, 0.5], [-0.8, 0.5]];

fn pose() -> Pose {
    Pose::look_at(
        [0.0, 2.5, 2.0],
        [0.0, 0.75, 0.0],
        Intrinsics::from_vertical_fov(640, 480, 60.0),
    )
    .expect("a pose")
}

/// The table's corners as the camera sees them, "x,y;x,y;...".
fn traced(pose: &Pose) -> String {
    CORNERS
        .iter()
        .map(|&[x, z]| {
            let [u, v] = pose.project([x, 0.75, z]).expect("in front");
            format!("{u},{v}")
        })
        .collect::<Vec<_>>()
        .join(";")
}

fn args(dir: &Path, outline: String) -> CapturePlaneArgs {
    let path = dir.join("pose.json");
    std::fs::write(&path, serde_json::to_string(&pose()).expect("json")).expect("written");
    CapturePlaneArgs {
        pose: path,
        outline,
        plane: "0,0.75,0;0,1,0".into(),
        frame: None,
        id: "table".into(),
        kind: PhantomKind::Table,
        revision: 3,
    }
}

#[test]
fn a_traced_table_top_prints_its_record() {
    let dir = tempfile::tempdir().expect("a directory");
    let mut args = args(dir.path(), traced(&pose()));
    let frame = dir.path().join("frame.png");
    image::RgbaImage::new(640, 480).save(&frame).expect("saved");
    args.frame = Some(frame);
    let record = record(&args).expect("a record");
    assert_eq!((record.id.as_str(), record.revision), ("table", 3));
    assert_eq!(record.kind, PhantomKind::Table);
    assert!((record.area - 1.6).abs() < 1e-5, "{}", record.area);
    assert_eq!(record.triangles.len(), 2);
}

#[test]
fn mistakes_are_refused_with_what_was_wrong() {
    let dir = tempfile::tempdir().expect("a directory");
    let error = |args: &CapturePlaneArgs| format!("{:#}", record(args).expect_err("refused"));

    let two = args(dir.path(), "300,400;340,400".into());
    assert!(error(&two).contains("at least 3"), "{}", error(&two));

    let word = args(dir.path(), "300,400;340,x;320,300".into());
    assert!(
        error(&word).contains("\"x\" is not a number"),
        "{}",
        error(&word)
    );

    let mut plane = args(dir.path(), traced(&pose()));
    plane.plane = "0,0.75,0".into();
    assert!(
        error(&plane).contains("a point and a normal"),
        "{}",
        error(&plane)
    );
    plane.plane = "0,0.75,0;0,0,0".into();
    assert!(error(&plane).contains("normal"), "{}", error(&plane));

    // The upper rows of the image meet the table's plane far off, almost along it.
    let far = args(dir.path(), "10,10;600,10;300,200".into());
    assert!(error(&far).contains("too grazing"), "{}", error(&far));

    let mut outside = args(dir.path(), traced(&pose()));
    let frame = dir.path().join("small.png");
    image::RgbaImage::new(64, 48).save(&frame).expect("saved");
    outside.frame = Some(frame);
    assert!(
        error(&outside).contains("outside the 64x48 frame"),
        "{}",
        error(&outside)
    );

    let mut broken = args(dir.path(), traced(&pose()));
    std::fs::write(&broken.pose, r#"{"position": [0, 1]}"#).expect("written");
    assert!(error(&broken).contains("not a pose"), "{}", error(&broken));
    broken.pose = dir.path().join("missing.json");
    assert!(error(&broken).contains("reading"), "{}", error(&broken));

    assert!(parse_kind("sofa").is_err());
    assert_eq!(parse_kind("wall"), Ok(PhantomKind::Wall));
}
