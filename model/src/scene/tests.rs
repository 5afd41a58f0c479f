use std::path::{Path, PathBuf};

use mrdome_protocol::{Intrinsics, Pose};

use super::{Light, Scene, SceneError, UnderLoad, parse_frame_size};
use crate::sh::bvh::Bvh;
use crate::sh::transfer::{Transfer, TransferParams, relative_rms};

fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes")
}

/// A fresh folder for files a test writes.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mrdome-scene-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// The field an `Invalid` error names (panics on any other outcome).
fn invalid_field(json: &str) -> String {
    match Scene::from_json_str(json, &scenes_dir()) {
        Err(SceneError::Invalid { field, .. }) => field,
        other => panic!("expected a field error, got {other:?}"),
    }
}

fn bunny(extra: &str) -> String {
    format!(
        r#"{{"name": "t", "meshes": [{{"id": "b", "obj": "bunny_small.obj", "albedo": [0.5, 0.5, 0.5]{extra}}}]}}"#
    )
}

#[test]
fn demo_scene_stands_centred_on_the_floor() {
    let scene = Scene::load(&scenes_dir().join("demo-dome.json")).expect("demo scene");
    assert_eq!(scene.meshes.len(), 1);
    let b = scene.meshes[0].world_bounds;
    assert!(b.min[1].abs() < 1e-3, "stands on y = 0: {b:?}");
    assert!(
        (b.max[1] - b.min[1] - 0.772).abs() < 0.01,
        "about 0.78 m tall: {b:?}"
    );
    let c = scene.world_bounds_centre(0).expect("bunny");
    assert!(
        c[0].abs() < 0.01 && c[2].abs() < 0.01,
        "centred on the origin: {c:?}"
    );
    assert!(scene.world_bounds_centre(1).is_none());
    assert!(matches!(scene.light, Some(Light::Directional { .. })));
    assert_eq!(scene.viewpoint_size(), (1280, 720));
    assert_eq!(scene.meshes[0].vertices.len(), 3485);
    assert_eq!(scene.meshes[0].indices.len(), 3 * 6966);
    let pose = scene.default_pose(1280, 720);
    let p = pose.project([0.0, 0.35, 0.0]).expect("target in front");
    assert!(
        (p[0] - 640.0).abs() < 1e-3 && (p[1] - 360.0).abs() < 1e-3,
        "{p:?}"
    );
}

#[test]
fn demo_bunny_is_in_view_from_every_synthetic_client_orbit() {
    let scene = Scene::load(&scenes_dir().join("demo-dome.json")).expect("demo scene");
    let b = scene.meshes[0].world_bounds;
    let k = Intrinsics::from_vertical_fov(640, 360, 60.0);
    for radius in [2.2f32, 3.0] {
        for height in [1.2f32, 1.7] {
            for step in 0..12 {
                let a = step as f32 * std::f32::consts::TAU / 12.0;
                let eye = [radius * a.sin(), height, radius * a.cos()];
                let pose = Pose::look_at(eye, [0.0, 0.35, 0.0], k).expect("pose");
                for corner in 0..8 {
                    let pick = |axis: usize| {
                        if corner >> axis & 1 == 0 {
                            b.min[axis]
                        } else {
                            b.max[axis]
                        }
                    };
                    let [u, v] = pose.project([pick(0), pick(1), pick(2)]).expect("in front");
                    assert!(
                        (10.0..630.0).contains(&u) && (10.0..350.0).contains(&v),
                        "corner {corner} at {u:.0},{v:.0} from {eye:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn empty_scene_is_valid_with_defaults() {
    let scene = Scene::from_json_str(r#"{"name": "empty"}"#, Path::new(".")).expect("empty scene");
    assert!(scene.meshes.is_empty() && scene.light.is_none());
    assert_eq!(scene.backdrop_srgb, [0x80, 0x80, 0x80]);
    assert_eq!(scene.ambient, [0.0; 3]);
    assert_eq!(scene.viewpoint_size(), (1280, 720));
    let scene = Scene::from_json_str(
        r#"{"name": "e", "backdrop_srgb": [1, 2, 3]}"#,
        Path::new("."),
    )
    .expect("rgb backdrop");
    assert_eq!(scene.backdrop_srgb, [1, 2, 3]);
    let scene = Scene::from_json_str(
        r##"{"name": "e", "backdrop_srgb": "#3A3f4a"}"##,
        Path::new("."),
    )
    .expect("hex backdrop");
    assert_eq!(scene.backdrop_srgb, [0x3a, 0x3f, 0x4a]);
}

#[test]
fn errors_name_the_file_and_the_field() {
    assert_eq!(
        invalid_field(
            &bunny(r#", "albedo": [0.5, 1.5, 0.5]"#).replace(r#""albedo": [0.5, 0.5, 0.5], "#, "")
        ),
        "meshes[0].albedo"
    );
    assert_eq!(
        invalid_field(&bunny(r#", "rotation": [0, 0, 0, 2]"#)),
        "meshes[0].rotation"
    );
    assert_eq!(
        invalid_field(&bunny(r#", "rotation": [0, 0, 0, 0]"#)),
        "meshes[0].rotation"
    );
    assert_eq!(invalid_field(&bunny(r#", "scale": 0"#)), "meshes[0].scale");
    let shadows = |block: &str| {
        format!(
            r#"{{"name": "t", "shadows": {block}, "meshes": [{{"id": "b", "obj": "bunny_small.obj", "albedo": [0.5, 0.5, 0.5]}}]}}"#
        )
    };
    assert_eq!(invalid_field(&shadows(r#"{"size": 32}"#)), "shadows.size");
    assert_eq!(
        invalid_field(&shadows(r#"{"pcf_grid": 3}"#)),
        "shadows.pcf_grid"
    );
    assert_eq!(
        invalid_field(&shadows(r#"{"people_hz": -1}"#)),
        "shadows.people_hz"
    );
    let every_frame = Scene::from_json_str(&shadows(r#"{"people_hz": 0}"#), &scenes_dir())
        .expect("0: every frame");
    assert_eq!(every_frame.shadow_settings.people_hz, 0.0);
    assert_eq!(
        invalid_field(&bunny(r#", "scale": [1, -1, 1]"#)),
        "meshes[0].scale"
    );
    assert_eq!(
        invalid_field(&bunny("").replace("bunny_small.obj", "missing.obj")),
        "meshes[0].obj"
    );
    assert_eq!(
        invalid_field(&bunny("").replace(r#""id": "b""#, r#""id": " ""#)),
        "meshes[0].id"
    );
    let twice = r#"{"name": "t", "meshes": [
        {"id": "b", "obj": "bunny_small.obj", "albedo": [0.5, 0.5, 0.5]},
        {"id": "b", "obj": "bunny_small.obj", "albedo": [0.5, 0.5, 0.5]}]}"#;
    assert_eq!(invalid_field(twice), "meshes[1].id");
    assert_eq!(
        invalid_field(r##"{"name": "t", "backdrop_srgb": "#12345"}"##),
        "backdrop_srgb"
    );
    assert_eq!(
        invalid_field(r#"{"name": "t", "ambient": [0, -1, 0]}"#),
        "ambient"
    );
    let light = |l: &str| format!(r#"{{"name": "t", "light": {l}}}"#);
    assert_eq!(
        invalid_field(&light(
            r#"{"kind": "directional", "direction": [0, 0, 0], "color": [1, 1, 1], "intensity": 1}"#
        )),
        "light.direction"
    );
    assert_eq!(
        invalid_field(&light(
            r#"{"kind": "point", "position": [0, 1, 0], "color": [1, 1, 1], "intensity": -2}"#
        )),
        "light.intensity"
    );
    let view = |v: &str| {
        format!(
            r#"{{"name": "t", "viewpoint": {{"position": [0, 1, 2], "width": 64, "height": 48, {v}}}}}"#
        )
    };
    assert_eq!(
        invalid_field(&view(r#""target": [0, 1, 0], "fov_y_degrees": 0"#)),
        "viewpoint.fov_y_degrees"
    );
    assert_eq!(
        invalid_field(&view(r#""target": [0, 5, 2], "fov_y_degrees": 60"#)),
        "viewpoint.target"
    );

    // Shape errors come from serde, with the file, the field and the line.
    for bad in [
        r#"{"name": "t", "colour": 1}"#,
        r#"{"name": "t", "light": {"kind": "spot", "position": [0, 0, 0], "color": [1, 1, 1], "intensity": 1}}"#,
        r#"{"name": "t", "light": {"kind": "point", "position": [0, 0, 0], "color": [1, 1, 1], "intensity": 1, "radius": 2}}"#,
        &bunny(r#", "albedo_srgb": [1, 1, 1]"#),
        r#"{"meshes": []}"#,
    ] {
        let err = Scene::from_json_str(bad, &scenes_dir()).expect_err(bad);
        assert!(matches!(err, SceneError::Parse { .. }), "{bad}: {err}");
        assert!(
            err.to_string().contains("<inline scene>") && err.to_string().contains("line"),
            "{err}"
        );
    }
    let missing = scenes_dir().join("no-such-scene.json");
    let err = Scene::load(&missing).expect_err("missing file");
    assert!(err.to_string().contains("no-such-scene.json"), "{err}");
}

#[test]
fn near_unit_quaternions_are_renormalised_and_transforms_apply() {
    let scene = Scene::from_json_str(
        &bunny(r#", "rotation": [0, 0, 0, 1.005], "scale": [2, 1, 1], "translation": [1, 0, 0]"#),
        &scenes_dir(),
    )
    .expect("scene");
    let t = scene.meshes[0].transform;
    assert_eq!(t.rotation, [0.0, 0.0, 0.0, 1.0]);
    let b = scene.meshes[0].world_bounds;
    // Raw x range -0.0948..0.0610, doubled and shifted by 1.
    assert!(
        (b.min[0] - (1.0 - 2.0 * 0.094758)).abs() < 1e-6
            && (b.max[0] - (1.0 + 2.0 * 0.061037)).abs() < 1e-6,
        "{b:?}"
    );
    assert_eq!(scene.meshes[0].name, "b");
}

#[test]
fn obj_without_normals_is_triangulated_and_given_normals() {
    let dir = temp_dir("obj");
    // A unit quad in the xy plane, counter-clockwise seen from +z, with no normals.
    std::fs::write(
        dir.join("quad.obj"),
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
    )
    .expect("write obj");
    std::fs::write(dir.join("empty.obj"), "# nothing here\nv 0 0 0\n").expect("write obj");
    std::fs::write(dir.join("garbage.obj"), "v 0 0 zero\nf 1 2 3\n").expect("write obj");
    let json = |obj: &str| {
        format!(
            r#"{{"name": "q", "meshes": [{{"id": "q", "obj": "{obj}", "albedo": [1, 1, 1]}}]}}"#
        )
    };
    let scene = Scene::from_json_str(&json("quad.obj"), &dir).expect("quad scene");
    let mesh = &scene.meshes[0];
    assert_eq!(mesh.indices.len(), 6, "one quad, two triangles");
    for v in &mesh.vertices {
        assert!(
            (v.normal[2] - 1.0).abs() < 1e-6,
            "computed normal {:?}",
            v.normal
        );
    }
    for bad in ["empty.obj", "garbage.obj"] {
        let err = Scene::from_json_str(&json(bad), &dir).expect_err(bad);
        assert!(
            matches!(&err, SceneError::Invalid { field, .. } if field == "meshes[0].obj"),
            "{err}"
        );
        assert!(err.to_string().contains(bad), "{err}");
    }
    std::fs::remove_dir_all(&dir).expect("clean up");
}

#[test]
fn color_transfer_block_takes_partial_fields_and_checks_ranges() {
    use mrdome_protocol::{ColorTransferMode, ColorTransferSettings};
    let parse = |block: &str| {
        Scene::from_json_str(
            &format!(r#"{{"name": "t", "color_transfer": {block}}}"#),
            &scenes_dir(),
        )
    };
    let defaults = Scene::from_json_str(r#"{"name": "t"}"#, &scenes_dir()).expect("scene");
    assert_eq!(defaults.color_transfer, ColorTransferSettings::default());
    let partial = parse(r#"{"variance_blend": 0.7, "mode": "video_to_render"}"#).expect("scene");
    assert_eq!(
        partial.color_transfer,
        ColorTransferSettings {
            variance_blend: 0.7,
            mode: ColorTransferMode::VideoToRender,
            ..Default::default()
        }
    );
    for bad in [
        r#"{"variance_blend": 1.2}"#,
        r#"{"mean_blend": -0.5}"#,
        r#"{"stride": 0}"#,
        r#"{"stride": 65}"#,
        r#"{"smoothing_half_life_s": -1}"#,
    ] {
        match parse(bad) {
            Err(SceneError::Invalid { field, reason, .. }) => {
                assert_eq!(field, "color_transfer", "{bad}");
                assert!(reason.contains("must be"), "{bad}: {reason}");
            }
            other => panic!("{bad}: expected a field error, got {other:?}"),
        }
    }
    assert!(matches!(
        parse(r#"{"strde": 2}"#),
        Err(SceneError::Parse { .. })
    ));
    assert!(matches!(
        parse(r#"{"mode": "sideways"}"#),
        Err(SceneError::Parse { .. })
    ));
}

#[test]
fn keying_learns_the_cloth_unless_the_scene_says_not_to() {
    let parse = |json: &str| Scene::from_json_str(json, Path::new("."));
    let keying = |json: &str| parse(json).expect("scene").keying;
    assert!(keying(r#"{"name": "e"}"#).learn);
    assert!(keying(r#"{"name": "e", "keying": {"similarity": 0.3}}"#).learn);
    let off = keying(r#"{"name": "e", "keying": {"learn": false}}"#);
    assert!(off.enabled && !off.learn);
    assert!(matches!(
        parse(r#"{"name": "e", "keying": {"learn": "no"}}"#),
        Err(SceneError::Parse { .. })
    ));
}

#[test]
fn under_load_limits_default_to_stride_4_and_are_checked() {
    let parse = |json: &str| Scene::from_json_str(json, Path::new("."));
    let scene = parse(r#"{"name": "e"}"#).expect("defaults");
    assert_eq!(scene.under_load, UnderLoad { max_stride: 4 });
    let scene = parse(r#"{"name": "e", "under_load": {}}"#).expect("empty block");
    assert_eq!(scene.under_load.max_stride, 4);
    let scene = parse(r#"{"name": "e", "under_load": {"max_stride": 1}}"#).expect("never coarser");
    assert_eq!(scene.under_load.max_stride, 1);
    for bad in [0, 65] {
        let json = format!(r#"{{"name": "e", "under_load": {{"max_stride": {bad}}}}}"#);
        assert_eq!(invalid_field(&json), "under_load.max_stride", "{bad}");
    }
    assert!(matches!(
        parse(r#"{"name": "e", "under_load": {"max_strde": 2}}"#),
        Err(SceneError::Parse { .. })
    ));
}

#[test]
fn environment_from_a_probe_or_coefficients_with_clear_errors() {
    use crate::sh;
    // Coefficients: the irradiance coefficients are A_l L_lm, times the intensity.
    let json = r#"{"name": "t", "environment": {"coefficients": [[1, 2, 3], [0.5, 0, 0],
        [0, 0.5, 0], [0, 0, 0.5]], "order": 1, "intensity": 2}}"#;
    let scene = Scene::from_json_str(json, &scenes_dir()).expect("coefficients");
    let env = scene.environment.expect("environment");
    assert_eq!(env.order, 1);
    let pi = std::f64::consts::PI;
    assert!((env.irradiance()[0][2] - 2.0 * pi * 3.0).abs() < 1e-12);
    assert!((env.irradiance()[1][0] - 2.0 * 2.0 * pi / 3.0 * 0.5).abs() < 1e-12);

    // A probe, projected and windowed as the CLI does it.
    let probes = crate::chroma_key::data::shared_data_for_tests().join("probes");
    let json = format!(
        r#"{{"name": "t", "environment": {{"probe": "{}", "order": 2, "window": "auto"}}}}"#,
        probes.join("grace.hdr").display()
    );
    let scene = Scene::from_json_str(&json, &scenes_dir()).expect("probe");
    let env = scene.environment.expect("environment");
    let map = sh::envmap::EnvironmentMap::load_hdr(&probes.join("grace.hdr")).expect("probe");
    let radiance = sh::project::project(&map, 2).expect("projection");
    let (windowed, _) = sh::window::apply(sh::window::Window::Auto, &radiance).expect("window");
    let want = sh::irradiance::irradiance_coefficients(&windowed);
    assert_eq!(env.irradiance(), want.as_slice());

    for (extra, field) in [
        (r#""order": 2"#, "environment"),
        (r#""coefficients": [[1, 1, 1]], "order": 2"#, "environment"),
        (r#""coefficients": [[1, 1, 1]], "order": 0"#, "environment"),
        (
            r#""coefficients": [[1, 1, 1]], "probe": "x.hdr""#,
            "environment",
        ),
        (r#""probe": "missing.hdr""#, "environment.probe"),
        (
            r#""coefficients": [[1, 1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0]], "order": 1, "window": "wide""#,
            "environment.window",
        ),
        (
            r#""coefficients": [[1, 1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0]], "order": 1, "intensity": -1"#,
            "environment",
        ),
    ] {
        let json = format!(r#"{{"name": "t", "environment": {{{extra}}}}}"#);
        assert_eq!(invalid_field(&json), field, "{extra}");
    }
}

#[test]
fn phantoms_are_checked_and_tessellated() {
    let json = r#"{"name": "t", "phantoms": [{"id": "table",
        "quad": {"center": [0, 0.75, 0], "size": [1.6, 1.0], "subdivisions": 4}}]}"#;
    let scene = Scene::from_json_str(json, &scenes_dir()).expect("phantom");
    let table = &scene.phantoms[0];
    assert_eq!(table.mesh().positions.len(), 25);
    assert_eq!(table.mesh().indices.len(), 4 * 4 * 6);
    assert!(table.mesh().positions.iter().all(|p| p[1] == 0.75));
    let b = table.world_bounds();
    let half = f64::from(1.6f32) / 2.0;
    assert_eq!(
        (b.min[0], b.max[0], b.min[2], b.max[2]),
        (-half, half, -0.5, 0.5)
    );
    // Without an environment there is no shadow to compute.
    assert!(scene.environment.is_none());
    for (quad, field) in [
        (
            r#""center": [0, 0, 0], "size": [0, 1]"#,
            "phantoms[0].quad.size",
        ),
        (
            r#""center": [0, 0, 0], "size": [1, 1], "subdivisions": 0"#,
            "phantoms[0].quad.subdivisions",
        ),
        (
            r#""center": [0, 1e39, 0], "size": [1, 1]"#,
            "phantoms[0].quad.center",
        ),
    ] {
        let json = format!(r#"{{"name": "t", "phantoms": [{{"id": "p", "quad": {{{quad}}}}}]}}"#);
        assert_eq!(invalid_field(&json), field, "{quad}");
    }
}

#[test]
fn phantoms_edited_equal_the_scene_loaded_with_them() {
    // A small bunny scene with environment light and few rays: the phantom shadows are real.
    let scene_with = |phantoms: &str| {
        format!(
            r#"{{"name": "t", "meshes": [{{"id": "b", "obj": "bunny_small.obj",
                "albedo": [0.5, 0.5, 0.5], "translation": [0, 0.1, 0]}}],
              "environment": {{"coefficients": [[1, 1, 1], [0, 0.5, 0], [0.2, 0.2, 0.2],
                [0, 0, 0]], "order": 1, "transfer_samples": 16}},
              "phantoms": [{phantoms}]}}"#
        )
    };
    let table =
        r#"{"id": "table", "quad": {"center": [0, 0, 0], "size": [1, 1], "subdivisions": 4}}"#;
    let floor = r#"{"id": "floor", "quad": {"center": [0.5, -0.1, 0], "size": [2, 2],
        "subdivisions": 3}, "albedo": [0.3, 0.3, 0.3]}"#;
    let base = Scene::from_json_str(&scene_with(table), &scenes_dir()).expect("loads");
    let wanted = Scene::from_json_str(&scene_with(&format!("{table}, {floor}")), &scenes_dir())
        .expect("loads");
    let specs: Vec<super::PhantomSpec> = [table, floor]
        .iter()
        .map(|p| serde_json::from_str(p).expect("a phantom"))
        .collect();
    let edited = base.with_phantoms(&specs).expect("edits");
    assert_eq!(edited, wanted);
    let shadows = &edited
        .environment
        .as_ref()
        .expect("environment")
        .phantom_shadows;
    assert_eq!(shadows.len(), 2);
    // A phantom's spec gives it back; no phantoms leaves no shadows.
    let round: Vec<_> = edited.phantoms.iter().map(super::Phantom::spec).collect();
    assert_eq!(base.with_phantoms(&round).expect("edits"), edited);
    let bare = edited.with_phantoms(&[]).expect("none");
    assert!(bare.phantoms.is_empty());
    assert!(
        bare.environment
            .expect("environment")
            .phantom_shadows
            .is_empty()
    );

    // Checked as a file's: a repeated id, a bad size.
    let twice = [specs[0].clone(), specs[0].clone()];
    match base.with_phantoms(&twice) {
        Err(SceneError::Invalid { field, .. }) => assert_eq!(field, "phantoms[1].id"),
        other => panic!("expected a field error, got {other:?}"),
    }
    let mut flat = specs[1].clone();
    flat.quad.as_mut().expect("a quad").size = [f32::NAN, 1.0];
    match base.with_phantoms(&[flat]) {
        Err(SceneError::Invalid { field, .. }) => assert_eq!(field, "phantoms[0].quad.size"),
        other => panic!("expected a field error, got {other:?}"),
    }
}

#[test]
fn sizes_parse_and_bad_ones_are_refused() {
    assert_eq!(parse_frame_size("1280x720"), Ok((1280, 720)));
    assert_eq!(parse_frame_size("641X359"), Ok((641, 359)));
    for bad in ["1280", "0x720", "x", "1280x", "99999x2", "-1x5", "axb"] {
        assert!(parse_frame_size(bad).is_err(), "{bad}");
    }
}

#[test]
fn the_bunnys_transfer_converges_with_more_samples() {
    let mesh = super::transfer_mesh_from_obj(&scenes_dir().join("bunny_small.obj")).expect("bunny");
    assert_eq!(mesh.positions().len(), 3485);
    // Every 8th vertex keeps the test short; occluders are the whole mesh.
    let positions: Vec<[f64; 3]> = mesh.positions().iter().map(|p| p.map(f64::from)).collect();
    let bvh = Bvh::new(&positions, mesh.indices()).expect("bvh");
    let offset = crate::sh::transfer::ray_offset(&positions);
    let normals: Vec<[f64; 3]> = mesh
        .normals()
        .iter()
        .step_by(8)
        .map(|n| n.map(f64::from))
        .collect();
    let points: Vec<[f64; 3]> = positions.iter().step_by(8).copied().collect();
    let run = |samples| {
        let params = TransferParams {
            samples,
            ..TransferParams::default()
        };
        Transfer::compute_at(&bvh, offset, &points, &normals, &params).expect("transfer")
    };
    let (n, n4, reference) = (run(16), run(64), run(1024));
    let (e, e4) = (
        relative_rms(&n.coefficients, &reference.coefficients),
        relative_rms(&n4.coefficients, &reference.coefficients),
    );
    eprintln!(
        "bunny transfer error: 16 rays {:.2} %, 64 rays {:.2} %",
        100.0 * e,
        100.0 * e4
    );
    // Monte Carlo error halves with four times the rays (stratification does a bit better).
    assert!(e4 < 0.6 * e, "{e4} vs {e}");
    assert!(e4 < 0.1, "{e4}");
    // Self-shadowing is real: some vertices see much less than an open plane would.
    let shadowed = (0..n4.len())
        .filter(|&i| f64::from(n4.vertex(i)[0]) < 0.5 * 0.282095)
        .count();
    assert!(shadowed > 0, "no vertex is shadowed");
}

#[test]
fn a_missing_obj_gives_no_transfer_mesh() {
    let missing = super::transfer_mesh_from_obj(Path::new("/nonexistent/mesh.obj"));
    assert!(missing.is_err());
}

/// The scene's surround lights it when its environment's probe is `"surround"`: as the same
/// image given as a probe does, at no heading and exposure 1; turned and brightened as the
/// surround is shown otherwise. An sRGB PNG is a probe too, decoded to linear light.
#[test]
fn the_surround_lights_the_scene_as_its_image_would_as_a_probe_turned_and_exposed() {
    use crate::sh::{ShCoefficients, irradiance::irradiance};
    let dir = temp_dir("surround-light");
    // A dim room with a bright warm window ahead (-z, the map's centre).
    let (w, h) = (64u32, 32u32);
    image::RgbImage::from_fn(w, h, |x, y| {
        let window = (x as i32 - 32).abs() < 6 && (10..22).contains(&y);
        if window {
            image::Rgb([255, 220, 160])
        } else {
            image::Rgb([30, 30, 40])
        }
    })
    .save(dir.join("room.png"))
    .expect("png");
    let env_of = |json: &str| {
        Scene::from_json_str(json, &dir)
            .expect(json)
            .environment
            .expect("an environment")
    };
    let light = |env: &super::Environment, normal: [f64; 3]| {
        let radiance = ShCoefficients::new(env.order, env.radiance.clone()).expect("coefficients");
        irradiance(&radiance, normal)
    };
    let as_probe =
        env_of(r#"{"name": "t", "environment": {"probe": "room.png", "transfer_samples": 0}}"#);
    let surround_with = |extra: &str| {
        env_of(&format!(
            r#"{{"name": "t", "surround": {{"image": "room.png"{extra}}},
                 "environment": {{"probe": "surround", "transfer_samples": 0}}}}"#
        ))
    };
    let from_surround = surround_with("");
    for (a, b) in as_probe.radiance.iter().zip(&from_surround.radiance) {
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() < 1e-6, "{a:?} against {b:?}");
        }
    }
    // The window lights what faces it: brighter facing it (-z) than away, and in its colour.
    let ahead = light(&as_probe, [0.0, 0.0, -1.0]);
    let behind = light(&as_probe, [0.0, 0.0, 1.0]);
    assert!(
        ahead[0] > 2.0 * behind[0] && ahead[0] > ahead[2],
        "{ahead:?} {behind:?}"
    );
    // Turned 90 degrees (from -z toward -x) and twice as bright: the window is at -x.
    let turned = surround_with(r#", "heading_degrees": 90.0, "exposure": 2.0"#);
    for (normal, was) in [
        ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]),
        ([0.0, 1.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]),
    ] {
        let (now, before) = (light(&turned, normal), light(&as_probe, was));
        for c in 0..3 {
            let want = 2.0 * before[c];
            assert!(
                (now[c] - want).abs() <= 0.02 * want.abs().max(1e-3),
                "facing {normal:?}: {now:?} against {want} ({before:?} facing {was:?})"
            );
        }
    }
    let err = Scene::from_json_str(
        r#"{"name": "t", "environment": {"probe": "surround"}}"#,
        &dir,
    )
    .expect_err("no surround")
    .to_string();
    assert!(
        err.contains("environment.probe") && err.contains("has none"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_surround_is_an_equirectangular_image_or_a_cube_of_six() {
    let dir = temp_dir("surround");
    image::RgbImage::from_pixel(32, 16, image::Rgb([20, 40, 200]))
        .save(dir.join("sky.png"))
        .expect("png");
    let names = ["px", "nx", "py", "ny", "pz", "nz"];
    for (i, name) in names.iter().enumerate() {
        image::RgbImage::from_pixel(4, 4, image::Rgb([40 * i as u8, 10, 10]))
            .save(dir.join(format!("{name}.png")))
            .expect("png");
    }
    let load = |surround: &str| {
        let json = format!(r#"{{"name": "s", "surround": {surround}}}"#);
        Scene::from_json_str(&json, &dir)
    };
    let equirect = load(r#"{"image": "sky.png", "radius_m": 40.0}"#).expect("loads");
    let s = equirect.surround.expect("a surround");
    assert_eq!((s.map().width(), s.radius()), (32, Some(40.0)));
    let cube = load(r#"{"cube": ["px.png", "nx.png", "py.png", "ny.png", "pz.png", "nz.png"]}"#)
        .expect("loads");
    let map = cube.surround.expect("a surround");
    assert_eq!((map.map().width(), map.map().height()), (16, 8));
    // Behind (+z) is the fifth face.
    let behind = map.radiance([0.0, 0.0, 1.0]);
    assert!(
        (behind[0] - crate::color::decode_srgb8(160)).abs() < 1e-6,
        "{behind:?}"
    );
    for (surround, field) in [
        (
            r#"{"image": "sky.png", "cube": ["px.png", "nx.png", "py.png", "ny.png", "pz.png", "nz.png"]}"#,
            "surround",
        ),
        (r#"{}"#, "surround"),
        (r#"{"image": "missing.png"}"#, "surround.image"),
        (
            r#"{"cube": ["px.png", "nx.png", "py.png", "ny.png", "pz.png", "sky.png"]}"#,
            "surround.cube",
        ),
        (r#"{"image": "sky.png", "exposure": -1}"#, "surround"),
    ] {
        let err = load(surround).expect_err(surround).to_string();
        assert!(err.contains(field), "{surround}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
