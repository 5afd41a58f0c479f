//! Shadow maps on the real device: a box's shadow on a virtual floor and on a real one (a
//! phantom) lands where geometry puts it, to a pixel at 512x512; lit surfaces away from the
//! shadow match the f64 light (no acne, also at a grazing angle); a box standing on the floor
//! casts a shadow that starts at its foot (not detached).

use glam::DVec3;
use mrdome_protocol::{Intrinsics, Pose};

use super::Renderer;
use mrdome_model::color::encode_srgb8;
use mrdome_model::scene::Scene;

const SIZE: u32 = 512;
const ALBEDO: f64 = 0.5;
const INTENSITY: f64 = 3.0;
const GREY: u8 = 200;

/// A renderer of `scene` on the shared GPU and its targets for `SIZE` x `SIZE` frames.
fn renderer_at_size(scene: &Scene) -> (Renderer, super::FrameTargets) {
    let renderer = Renderer::new(crate::test_gpu::gpu(), scene).expect("renderer");
    let targets = renderer.targets(SIZE, SIZE).expect("targets");
    (renderer, targets)
}

/// A box of half-size `half` centred at `centre`.
#[derive(Clone, Copy)]
pub(super) struct Box3 {
    pub centre: [f64; 3],
    pub half: f64,
}

impl Box3 {
    /// Whether the ray from `origin` along `dir` hits the box before `limit` (slab test).
    pub(super) fn hit(&self, origin: DVec3, dir: DVec3, limit: f64) -> bool {
        let (mut t0, mut t1) = (0.0f64, limit);
        for i in 0..3 {
            let lo = self.centre[i] - self.half;
            let hi = self.centre[i] + self.half;
            if dir[i].abs() < 1e-12 {
                if origin[i] < lo || origin[i] > hi {
                    return false;
                }
                continue;
            }
            let (a, b) = ((lo - origin[i]) / dir[i], (hi - origin[i]) / dir[i]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        t0 <= t1
    }
}

/// The floor quad and the unit cube, into the scene folder `dir`.
pub(super) fn write_meshes(dir: &std::path::Path) {
    std::fs::write(
        dir.join("floor.obj"),
        super::tests::quad_obj([0.0, 1.0, 0.0]),
    )
    .expect("floor");
    std::fs::copy(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/cube.obj"),
        dir.join("cube.obj"),
    )
    .expect("cube");
}

fn pose() -> Pose {
    let k = Intrinsics::from_vertical_fov(SIZE, SIZE, 50.0);
    Pose::look_at([0.4, 3.0, 2.0], [0.4, 0.0, 0.0], k).expect("pose")
}

/// The scene: the box, a directional light travelling along `toward_floor`, and the floor at
/// y = 0 as a virtual quad mesh or as a phantom.
fn scene(
    dir: &std::path::Path,
    cube: Box3,
    travel: [f64; 3],
    phantom_floor: bool,
    size: u32,
    grid: u32,
) -> Scene {
    write_meshes(dir);
    let mut meshes = vec![serde_json::json!({
        "id": "box", "obj": "cube.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO],
        "translation": cube.centre, "scale": 2.0 * cube.half
    })];
    let mut phantoms = Vec::new();
    if phantom_floor {
        phantoms.push(serde_json::json!({
            "id": "floor", "quad": {"center": [0.0, 0.0, 0.0], "size": [4.0, 4.0], "subdivisions": 1}
        }));
    } else {
        meshes.push(serde_json::json!({
            "id": "floor", "obj": "floor.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO], "scale": 2.0
        }));
    }
    let json = serde_json::json!({
        "name": "shadow test",
        "ambient": [0.0, 0.0, 0.0],
        "light": {"kind": "directional", "direction": travel, "color": [1.0, 1.0, 1.0],
                  "intensity": INTENSITY, "shadows": true},
        "meshes": meshes,
        "phantoms": phantoms,
        "shadows": {"size": size, "pcf_grid": grid},
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), dir).expect("scene")
}

/// How each pixel should come out: `Some(true)` lit floor, `Some(false)` shadowed floor,
/// `None` where the box is seen, the floor is not, or the pixel is within `margin` pixels of
/// the shadow's edge. The shadow is the box's silhouette cast along `travel` onto y = 0.
fn expected(pose: &Pose, cube: Box3, travel: [f64; 3], margin: f64) -> Vec<Option<bool>> {
    let travel = DVec3::from(travel).normalize();
    let origin = DVec3::from(pose.position.map(f64::from));
    let in_shadow = |p: DVec3| cube.hit(p, -travel, 1e9);
    let floor_point = |x: f64, y: f64| -> Option<DVec3> {
        let dir = DVec3::from(pose.pixel_ray([x, y])?);
        let t = -origin.y / dir.y;
        (t > 0.0).then(|| origin + dir * t)
    };
    (0..SIZE * SIZE)
        .map(|i| {
            let (x, y) = (f64::from(i % SIZE) + 0.5, f64::from(i / SIZE) + 0.5);
            let p = floor_point(x, y)?;
            if p.x.abs() > 1.9 || p.z.abs() > 1.9 {
                return None;
            }
            let dir = (p - origin).normalize();
            if cube.hit(origin, dir, (p - origin).length()) {
                return None;
            }
            let lit = !in_shadow(p);
            // Every point within `margin` pixels must agree, else the pixel is on the edge.
            let steps = [-margin, 0.0, margin];
            for dy in steps {
                for dx in steps {
                    let q = floor_point(x + dx, y + dy)?;
                    if in_shadow(q) == lit
                        || cube.hit(origin, (q - origin).normalize(), (q - origin).length())
                    {
                        return None;
                    }
                }
            }
            Some(lit)
        })
        .collect()
}

/// Renders and checks every pixel `expected` decides: lit floor within 2 levels of `lit`,
/// shadow within 2 of `dark`. Returns the number of shadow pixels checked.
fn check(
    scene: &Scene,
    video: Option<u8>,
    want: &[Option<bool>],
    lit: u8,
    dark: u8,
    what: &str,
) -> usize {
    let gpu = crate::test_gpu::gpu();
    let mut renderer = Renderer::new(gpu, scene).expect("renderer");
    check_with(&mut renderer, video, want, lit, dark, what)
}

fn check_with(
    renderer: &mut Renderer,
    video: Option<u8>,
    want: &[Option<bool>],
    lit: u8,
    dark: u8,
    what: &str,
) -> usize {
    let mut targets = renderer.targets(SIZE, SIZE).expect("targets");
    let frame = video.map(|g| [g, g, g, 255].repeat((SIZE * SIZE) as usize));
    let mut out = Vec::new();
    renderer
        .render(&mut targets, frame.as_deref(), &pose(), &mut out)
        .expect("render");
    let mut wrong = Vec::new();
    let mut shadowed = 0;
    for (i, want) in want.iter().enumerate() {
        let Some(is_lit) = *want else { continue };
        let got = out[i * 4 + 1];
        let target = if is_lit { lit } else { dark };
        shadowed += usize::from(!is_lit);
        if got.abs_diff(target) > 2 {
            wrong.push((i as u32 % SIZE, i as u32 / SIZE, got, target));
        }
    }
    assert!(
        wrong.is_empty(),
        "{what}: {} pixels wrong, e.g. (x, y, got, expected) {:?}",
        wrong.len(),
        &wrong[..wrong.len().min(8)]
    );
    shadowed
}

/// The floor's sRGB level under the light alone: albedo E / pi, E = intensity cos.
fn lit_level(travel: [f64; 3]) -> u8 {
    let cos = -DVec3::from(travel).normalize().y;
    encode_srgb8(ALBEDO * INTENSITY * cos / std::f64::consts::PI)
}

#[test]
fn a_box_shadow_lands_where_geometry_puts_it_on_virtual_and_real_floors() {
    crate::skip_without_gpu!();
    let dir = std::env::temp_dir().join(format!("mrdome-shadow-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let floating = Box3 {
        centre: [0.0, 0.8, 0.0],
        half: 0.2,
    };
    let travel = [1.0, -2.0, 0.0];
    // To a pixel: a fine map, one bilinear comparison.
    let want = expected(&pose(), floating, travel, 1.0);
    let virtual_floor = scene(&dir, floating, travel, false, 2048, 1);
    let n = check(
        &virtual_floor,
        None,
        &want,
        lit_level(travel),
        0,
        "virtual floor",
    );
    assert!(n > 2000, "{n} shadow pixels checked");
    // The real floor: the video (grey) is multiplied by lit / unlit light, 0 in the shadow.
    let real_floor = scene(&dir, floating, travel, true, 2048, 1);
    let n = check(&real_floor, Some(GREY), &want, GREY, 0, "real floor");
    assert!(n > 2000, "{n} shadow pixels checked");
    // A coarser map (1024, 2x2 PCF) is within two pixels.
    let want = expected(&pose(), floating, travel, 2.0);
    let defaults = scene(&dir, floating, travel, false, 1024, 2);
    check(
        &defaults,
        None,
        &want,
        lit_level(travel),
        0,
        "default shadow map",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn grazing_light_gives_no_acne_and_a_standing_box_no_detached_shadow() {
    crate::skip_without_gpu!();
    let dir = std::env::temp_dir().join(format!("mrdome-grazing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let standing = Box3 {
        centre: [0.0, 0.2, 0.0],
        half: 0.2,
    };
    // 80 degrees from the vertical: the floor's depth changes fast across each texel.
    let grazing = [1.0, -(10f64.to_radians().tan()), 0.0];
    let want = expected(&pose(), standing, grazing, 2.0);
    let lit = lit_level(grazing);
    let floor = scene(&dir, standing, grazing, false, 1024, 2);
    let shadowed = check(&floor, None, &want, lit, 0, "grazing light");
    assert!(shadowed > 1000, "{shadowed} shadow pixels checked");
    // At 45 degrees the shadow starts at the box's foot: the floor just past its far face.
    let oblique = [1.0, -1.0, 0.0];
    let want = expected(&pose(), standing, oblique, 2.0);
    let foot = pose().project([0.2 + 0.02, 0.0, 0.0]).expect("in view");
    let at = (foot[1] as u32 * SIZE + foot[0] as u32) as usize;
    assert_eq!(
        want[at],
        Some(false),
        "the foot of the box is in its shadow"
    );
    check(
        &scene(&dir, standing, oblique, false, 1024, 2),
        None,
        &want,
        lit_level(oblique),
        0,
        "standing box",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_environment_sun_becomes_a_point_basis_light_whose_shadow_falls_on_the_real_floor() {
    crate::skip_without_gpu!();
    use mrdome_model::sh::EnvironmentMap;
    let dir = std::env::temp_dir().join(format!("mrdome-sun-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    // A dim sky and a sun 10^4 times brighter in one texel, 48 degrees from the zenith, on the
    // side that throws the box's shadow toward +x (into view).
    let (w, h) = (64u32, 32u32);
    let probe = EnvironmentMap::constant(w, h, [0.2; 3]).expect("sky");
    let row = 8;
    let column = (0..w)
        .min_by(|a, b| {
            probe.texel_direction(*a, row)[0].total_cmp(&probe.texel_direction(*b, row)[0])
        })
        .expect("columns");
    let sun = probe.texel_direction(column, row);
    let mut texels = probe.texels().to_vec();
    texels[(row * w + column) as usize] = [2000.0; 3];
    let pixels: Vec<image::Rgb<f32>> = texels.iter().map(|t| image::Rgb(*t)).collect();
    let mut bytes = Vec::new();
    image::codecs::hdr::HdrEncoder::new(&mut bytes)
        .encode(&pixels, w as usize, h as usize)
        .expect("encode");
    std::fs::write(dir.join("sun.hdr"), bytes).expect("probe");

    let floating = Box3 {
        centre: [0.0, 0.8, 0.0],
        half: 0.2,
    };
    write_meshes(&dir);
    // No light of its own: the environment's one median-cut light, no SH, lights it.
    let json = serde_json::json!({
        "name": "sun",
        "ambient": [0.0, 0.0, 0.0],
        "meshes": [{"id": "box", "obj": "cube.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO],
                    "translation": floating.centre, "scale": 2.0 * floating.half}],
        "phantoms": [{"id": "floor", "quad": {"center": [0.0, 0.0, 0.0], "size": [4.0, 4.0], "subdivisions": 1}}],
        "environment": {"probe": "sun.hdr", "basis": "points", "lights": 1},
        "shadows": {"size": 2048, "pcf_grid": 1},
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    });
    let scene = Scene::from_json_str(&json.to_string(), &dir).expect("scene");
    assert_eq!(scene.lights.len(), 1);
    let mrdome_model::lights::Emitter::Directional { toward } = scene.lights[0].emitter else {
        panic!("a directional light");
    };
    // A uniform sky pulls the mean direction nowhere: the light is the sun.
    let cos: f64 = (0..3).map(|i| toward[i] * sun[i]).sum();
    assert!(cos > 0.9999, "{toward:?} against {sun:?}");
    let travel = sun.map(|c| -c);
    let want = expected(&pose(), floating, travel, 1.0);
    let gpu = crate::test_gpu::gpu();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let n = check_with(
        &mut renderer,
        Some(GREY),
        &want,
        GREY,
        0,
        "sun on the real floor",
    );
    assert!(n > 1000, "{n} shadow pixels checked");

    // A live capture moves the sun: the next frame redraws the map, the shadow follows.
    let moved: [f64; 3] = [-0.5, 0.8, 0.33];
    let norm = (moved[0] * moved[0] + moved[1] * moved[1] + moved[2] * moved[2]).sqrt();
    let moved = moved.map(|c| c / norm);
    let light = mrdome_model::sh::DirectionalLight {
        direction: moved,
        color: [10.0; 3],
        solid_angle: 0.01,
    };
    renderer
        .set_environment_lights(&[light])
        .expect("same count");
    let want = expected(&pose(), floating, moved.map(|c| -c), 1.0);
    let n = check_with(&mut renderer, Some(GREY), &want, GREY, 0, "moved sun");
    assert!(n > 1000, "{n} shadow pixels checked");
    assert!(
        renderer.set_environment_lights(&[light, light]).is_err(),
        "another count"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A floor-and-box scene lit by `lights` (a scene file's `lights` array), no ambient.
fn lit_scene(dir: &std::path::Path, cube: Option<Box3>, lights: serde_json::Value) -> Scene {
    write_meshes(dir);
    let mut meshes = vec![serde_json::json!({
        "id": "floor", "obj": "floor.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO], "scale": 2.0
    })];
    if let Some(cube) = cube {
        meshes.push(serde_json::json!({
            "id": "box", "obj": "cube.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO],
            "translation": cube.centre, "scale": 2.0 * cube.half
        }));
    }
    let json = serde_json::json!({
        "name": "light test",
        "ambient": [0.0, 0.0, 0.0],
        "lights": lights,
        "meshes": meshes,
        "shadows": {"size": 2048, "pcf_grid": 1},
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), dir).expect("scene")
}

/// Renders `scene` and compares every floor pixel the box does not hide with the f64 light:
/// albedo E / pi of the scene's lights, E zero where the box stands between the point and a
/// shadowed light. Pixels within `margin` pixels of a shadow edge are skipped. Returns the
/// largest difference in 8-bit levels and the number of pixels compared.
fn compare_floor(scene: &Scene, cube: Option<Box3>, margin: f64) -> (u8, usize) {
    use mrdome_model::lights::Emitter;
    let (mut renderer, mut targets) = renderer_at_size(scene);
    let mut out = Vec::new();
    renderer
        .render(&mut targets, None, &pose(), &mut out)
        .expect("render");
    let render = renderer.read_render(&targets).expect("finite render");
    assert!(render.iter().flatten().all(|v| v.is_finite()));
    let pose = pose();
    let origin = DVec3::from(pose.position.map(f64::from));
    let floor_point = |x: f64, y: f64| -> Option<DVec3> {
        let dir = DVec3::from(pose.pixel_ray([x, y])?);
        let t = -origin.y / dir.y;
        (t > 0.0).then(|| origin + dir * t)
    };
    let hidden = |p: DVec3| {
        cube.is_some_and(|c| c.hit(origin, (p - origin).normalize(), (p - origin).length()))
    };
    // Per light: whether the box shadows p in it.
    let shadowed = |light: &mrdome_model::lights::DirectLight, p: DVec3| -> bool {
        let Some(c) = cube.filter(|_| light.shadows) else {
            return false;
        };
        match light.emitter {
            Emitter::Directional { toward } => c.hit(p, DVec3::from(toward), 1e9),
            Emitter::Point { position, .. } | Emitter::Spot { position, .. } => {
                let to = DVec3::from(position) - p;
                c.hit(p, to.normalize(), to.length())
            }
        }
    };
    let (mut worst, mut compared) = (0u8, 0usize);
    for i in 0..(SIZE * SIZE) as usize {
        let (x, y) = (
            f64::from(i as u32 % SIZE) + 0.5,
            f64::from(i as u32 / SIZE) + 0.5,
        );
        let Some(p) = floor_point(x, y) else { continue };
        if p.x.abs() > 1.95 || p.z.abs() > 1.95 || hidden(p) {
            continue;
        }
        let steps = [-margin, 0.0, margin];
        let edge = scene.lights.iter().any(|l| {
            let here = shadowed(l, p);
            steps.iter().any(|dy| {
                steps.iter().any(|dx| {
                    floor_point(x + dx, y + dy).is_none_or(|q| shadowed(l, q) != here || hidden(q))
                })
            })
        });
        // A hard cone edge (softness 0) is a step: skip the pixels it crosses too.
        let cone = |l: &mrdome_model::lights::DirectLight, q: DVec3| match l.emitter {
            Emitter::Spot { position, .. } => l
                .emitter
                .cone_factor((q - DVec3::from(position)).normalize().to_array()),
            _ => 1.0,
        };
        let cone_edge = scene.lights.iter().any(|l| {
            let here = cone(l, p);
            steps.iter().any(|dy| {
                steps.iter().any(|dx| {
                    floor_point(x + dx, y + dy).is_none_or(|q| (cone(l, q) - here).abs() > 0.5)
                })
            })
        });
        if edge || cone_edge {
            continue;
        }
        let mut e = 0.0;
        for light in &scene.lights {
            if !shadowed(light, p) {
                e += light.irradiance(p.to_array(), [0.0, 1.0, 0.0])[1];
            }
        }
        let want = encode_srgb8((ALBEDO * e / std::f64::consts::PI).min(65504.0));
        worst = worst.max(out[i * 4 + 1].abs_diff(want));
        compared += 1;
    }
    (worst, compared)
}

#[test]
fn point_and_spot_lights_match_the_f64_light_in_every_hard_case() {
    crate::skip_without_gpu!();
    let dir = std::env::temp_dir().join(format!("mrdome-lights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let white = [1.0, 1.0, 1.0];
    let cases = [
        (
            "point with a radius",
            serde_json::json!([{"kind": "point", "id": "p", "position": [0.3, 1.0, 0.0], "color": white, "intensity": 3.0, "radius": 2.5}]),
        ),
        (
            "soft spot",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [0.4, 1.2, 0.0], "direction": [0.2, -1.0, 0.1], "color": white, "intensity": 4.0, "beam_degrees": 60.0, "softness": 0.3}]),
        ),
        (
            "hard spot",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [0.4, 1.2, 0.0], "direction": [0.0, -1.0, 0.0], "color": white, "intensity": 4.0, "beam_degrees": 50.0, "softness": 0.0}]),
        ),
        (
            "beam 180",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [0.4, 0.8, 0.0], "direction": [0.0, -1.0, 0.0], "color": white, "intensity": 1.0, "beam_degrees": 180.0}]),
        ),
        (
            "beam 0",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [0.4, 0.8, 0.0], "direction": [0.0, -1.0, 0.0], "color": white, "intensity": 9.0, "beam_degrees": 0.0}]),
        ),
        (
            "radius 0",
            serde_json::json!([{"kind": "point", "id": "p", "position": [0.4, 0.5, 0.0], "color": white, "intensity": 9.0, "radius": 0.0}]),
        ),
        (
            "under the floor",
            serde_json::json!([{"kind": "point", "id": "p", "position": [0.4, -0.3, 0.0], "color": white, "intensity": 9.0}]),
        ),
        ("no lights", serde_json::json!([])),
        (
            "a shadowed light with nothing in reach",
            serde_json::json!([{"kind": "point", "id": "p", "position": [0.4, 3.0, 0.0], "color": white, "intensity": 9.0, "radius": 0.5, "shadows": true}]),
        ),
    ];
    for (what, lights) in cases {
        let scene = lit_scene(&dir, None, lights);
        let (worst, compared) = compare_floor(&scene, None, 1.0);
        assert!(compared > 50_000, "{what}: {compared} pixels compared");
        // The fragment's interpolated position against the pixel centre's exact one.
        assert!(worst <= 2, "{what}: {worst} levels off the f64 light");
    }
    // A light on the surface (distance 0): every pixel finite (checked in compare_floor) and
    // the floor dark, as the f64 light says (it grazes the floor everywhere).
    let on = lit_scene(
        &dir,
        None,
        serde_json::json!([{"kind": "point", "id": "p", "position": [0.4, 0.0, 0.0], "color": white, "intensity": 9.0}]),
    );
    let (worst, _) = compare_floor(&on, None, 1.0);
    assert!(
        worst <= 2,
        "a light on the floor: {worst} levels off the f64 light"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn spot_and_point_light_shadows_land_where_geometry_puts_them() {
    crate::skip_without_gpu!();
    let dir = std::env::temp_dir().join(format!("mrdome-cube-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let floating = Box3 {
        centre: [0.0, 0.8, 0.0],
        half: 0.2,
    };
    let white = [1.0, 1.0, 1.0];
    let cases = [
        (
            "spot map",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [-0.5, 1.8, 0.0], "direction": [0.5, -1.0, 0.0], "color": white, "intensity": 5.0, "beam_degrees": 100.0, "softness": 0.1, "shadows": true}]),
        ),
        (
            "point cube",
            serde_json::json!([{"kind": "point", "id": "p", "position": [-0.4, 1.6, 0.1], "color": white, "intensity": 5.0, "shadows": true}]),
        ),
        (
            "wide spot cube",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [-0.4, 1.6, 0.1], "direction": [0.0, -1.0, 0.0], "color": white, "intensity": 5.0, "beam_degrees": 170.0, "shadows": true}]),
        ),
    ];
    for (what, lights) in cases {
        let scene = lit_scene(&dir, Some(floating), lights);
        let (worst, compared) = compare_floor(&scene, Some(floating), 1.5);
        assert!(compared > 50_000, "{what}: {compared} pixels compared");
        assert!(
            worst <= 3,
            "{what}: {worst} levels off the f64 light and shadow"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_frame_of_the_bunny_under_three_lights_matches_the_ray_traced_reference() {
    crate::skip_without_gpu!();
    use mrdome_model::raytrace::{Reference, compare};
    let dir = std::env::temp_dir().join(format!("mrdome-trace-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    write_meshes(&dir);
    std::fs::copy(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/bunny_small.obj"),
        dir.join("bunny.obj"),
    )
    .expect("bunny");
    let json = serde_json::json!({
        "name": "traced",
        "ambient": [0.02, 0.02, 0.02],
        "lights": [
            {"kind": "directional", "id": "sun", "direction": [0.6, -1.0, -0.3], "color": [1.0, 0.9, 0.8],
             "intensity": 2.0, "shadows": true},
            {"kind": "spot", "id": "torch", "position": [-0.8, 1.4, 0.9], "direction": [0.8, -1.0, -0.7],
             "color": [0.6, 0.7, 1.0], "intensity": 3.0, "beam_degrees": 70.0, "softness": 0.3, "shadows": true},
            {"kind": "point", "id": "fill", "position": [1.0, 0.6, 1.0], "color": [1.0, 0.5, 0.3],
             "intensity": 0.5, "radius": 3.0}
        ],
        "meshes": [
            {"id": "floor", "obj": "floor.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO], "scale": 2.0},
            {"id": "bunny", "obj": "bunny.obj", "albedo": [0.8, 0.75, 0.7],
             "translation": [0.35, -0.19, 0.1], "scale": 5.0},
            {"id": "box", "obj": "cube.obj", "albedo": [0.3, 0.6, 0.4],
             "translation": [-0.3, 0.55, -0.2], "scale": 0.3}
        ],
        "shadows": {"size": 2048, "pcf_grid": 2},
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    });
    let scene = Scene::from_json_str(&json.to_string(), &dir).expect("scene");
    let size = 256;
    let k = Intrinsics::from_vertical_fov(size, size, 50.0);
    let view = Pose::look_at([0.3, 2.2, 2.4], [0.2, 0.3, 0.0], k).expect("pose");
    let gpu = crate::test_gpu::gpu();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let mut targets = renderer.targets(size, size).expect("targets");
    let mut out = Vec::new();
    renderer
        .render(&mut targets, None, &view, &mut out)
        .expect("render");
    let render = renderer.read_render(&targets).expect("render readback");
    let gpu_pixels: Vec<[f64; 4]> = render.iter().map(|p| p.map(f64::from)).collect();
    let reference = Reference::new(&scene)
        .expect("reference")
        .render(&view, size, size);
    let error = compare(&reference, &gpu_pixels, size);
    assert!(error.compared > 20_000, "{error:?}");
    assert!(
        error.edge_pixels > 200,
        "the lights cast shadows: {error:?}"
    );
    // Away from shadow edges: nearly every pixel within 2 % (the f16 target, interpolation,
    // and the terminator of the bunny's smooth normals account for the rest).
    assert!(error.within > 0.99, "{error:?}");
    assert!(error.mean_abs < 0.001, "{error:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_virtual_spot_adds_its_light_to_the_real_floor_except_in_the_box_shadow() {
    crate::skip_without_gpu!();
    use mrdome_model::color::decode_srgb8;
    let dir = std::env::temp_dir().join(format!("mrdome-virtual-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    write_meshes(&dir);
    let floating = Box3 {
        centre: [0.0, 0.8, 0.0],
        half: 0.2,
    };
    let floor_albedo = 0.4;
    let json = serde_json::json!({
        "name": "torch on a real floor",
        "ambient": [0.0, 0.0, 0.0],
        "lights": [{"kind": "spot", "id": "torch", "position": [-0.5, 1.8, 0.0], "direction": [0.5, -1.0, 0.0],
                    "color": [1.0, 1.0, 1.0], "intensity": 1.5, "beam_degrees": 100.0, "softness": 0.1,
                    "shadows": true}],
        "meshes": [{"id": "box", "obj": "cube.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO],
                    "translation": floating.centre, "scale": 2.0 * floating.half}],
        "phantoms": [{"id": "floor", "quad": {"center": [0.0, 0.0, 0.0], "size": [4.0, 4.0], "subdivisions": 1},
                      "albedo": [floor_albedo, floor_albedo, floor_albedo]}],
        "shadows": {"size": 2048, "pcf_grid": 1},
        "keying": {"enabled": false},
        "color_transfer": {"enabled": false}
    });
    let scene = Scene::from_json_str(&json.to_string(), &dir).expect("scene");
    let light = scene.lights[0].clone();
    let mrdome_model::lights::Emitter::Spot { position, .. } = light.emitter else {
        panic!("a spot");
    };
    let (mut renderer, mut targets) = renderer_at_size(&scene);
    let grey = 90u8;
    let video = [grey, grey, grey, 255].repeat((SIZE * SIZE) as usize);
    let mut out = Vec::new();
    renderer
        .render(&mut targets, Some(&video), &pose(), &mut out)
        .expect("render");
    let view = pose();
    let origin = DVec3::from(view.position.map(f64::from));
    let lamp = DVec3::from(position);
    let in_shadow = |p: DVec3| floating.hit(p, (lamp - p).normalize(), (lamp - p).length());
    let (mut brighter, mut shadowed, mut worst) = (0, 0, 0u8);
    for i in 0..(SIZE * SIZE) as usize {
        let (x, y) = (
            f64::from(i as u32 % SIZE) + 0.5,
            f64::from(i as u32 / SIZE) + 0.5,
        );
        let Some(dir) = view.pixel_ray([x, y]).map(DVec3::from) else {
            continue;
        };
        let p = origin + dir * (-origin.y / dir.y);
        if dir.y >= 0.0
            || p.x.abs() > 1.9
            || p.z.abs() > 1.9
            || floating.hit(origin, dir, (p - origin).length())
        {
            continue;
        }
        // Away from the shadow's edge (two pixels), and from the cone's soft edge.
        let near_edge = [-2.0, 2.0].iter().any(|d: &f64| {
            [(x + d, y), (x, y + d)].iter().any(|&(qx, qy)| {
                view.pixel_ray([qx, qy]).is_some_and(|r| {
                    let r = DVec3::from(r);
                    in_shadow(origin + r * (-origin.y / r.y)) != in_shadow(p)
                })
            })
        });
        if near_edge {
            continue;
        }
        let e = if in_shadow(p) {
            0.0
        } else {
            light.irradiance(p.to_array(), [0.0, 1.0, 0.0])[1]
        };
        let want = encode_srgb8(decode_srgb8(grey) + floor_albedo * e / std::f64::consts::PI);
        let got = out[i * 4 + 1];
        worst = worst.max(got.abs_diff(want));
        if in_shadow(p) {
            shadowed += 1;
            assert_eq!(got, grey, "the box's shadow keeps the real floor as it is");
        } else if want > grey + 20 {
            brighter += 1;
        }
    }
    assert!(worst <= 2, "{worst} levels off video + albedo E / pi");
    assert!(
        brighter > 5000 && shadowed > 1000,
        "{brighter} lit, {shadowed} shadowed pixels"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `scenes/fire.json`: a virtual fire on a real floor beside a real box.
fn fire_scene() -> Scene {
    Scene::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/fire.json"))
        .expect("fire scene")
}

#[test]
fn the_fire_lights_the_real_floor_flickers_and_is_the_same_fire_at_the_same_moment() {
    crate::skip_without_gpu!();
    let scene = fire_scene();
    let settings = scene.fire.expect("a fire");
    // Its light is `groups` virtual point lights, after the scene's own.
    assert_eq!(scene.lights.len(), settings.groups);
    assert!(scene.lights.iter().all(|l| !l.real && !l.shadows));
    let gpu = crate::test_gpu::gpu();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (320, 180);
    let mut targets = renderer.targets(w, h).expect("targets");
    let view = scene.default_pose(w, h);
    let dark = 45u8;
    let video = [dark, dark, dark, 255].repeat((w * h) as usize);
    let mut frame = |renderer: &mut Renderer, t: f64| {
        renderer.advance_fire(t).expect("advance");
        let mut out = Vec::new();
        renderer
            .render(&mut targets, Some(&video), &view, &mut out)
            .expect("render");
        out
    };
    let at = |out: &[u8], p: [f64; 3]| {
        let [x, y] = view.project(p).expect("in view");
        let i = ((y as u32 * w + x as u32) * 4) as usize;
        [out[i], out[i + 1], out[i + 2]]
    };
    let first = frame(&mut renderer, 0.0);
    let p = settings.position;
    let flame = at(&first, [p[0], p[1] + 0.2, p[2]]);
    assert!(
        flame[0] > 150 && flame[0] >= flame[1] && flame[1] > flame[2],
        "a warm flame: {flame:?}"
    );
    let near = at(&first, [p[0] + 0.4, 0.0, p[2] + 0.4]);
    let far = at(&first, [p[0] - 1.6, 0.0, p[2] + 1.0]);
    assert!(
        near[0] > dark + 40,
        "the floor by the fire is lit: {near:?}"
    );
    assert!(
        near[0] > far[0] + 20 && far[0] >= dark,
        "less so further off: {near:?} {far:?}"
    );
    // Another moment: other flames, another light on the floor.
    let later = frame(&mut renderer, 0.5);
    assert!(later != first, "the fire moves");
    // The same moment in another renderer (another server, another test): the same frame.
    let mut twin = Renderer::new(gpu, &scene).expect("renderer");
    let again = frame(&mut twin, 0.0);
    assert!(again == first, "the same fire at the same moment");
}

/// A real table (a phantom polygon, concave, as a capture gives it) in a virtual light casts
/// its shadow on the virtual floor under it, where the f64 ray from each floor point to the
/// light says it meets the table; the same light as a real one casts none (the real table's
/// shadow in real light is in the video, and the virtual floor is not real).
#[test]
fn a_real_table_shadows_a_virtual_floor_in_virtual_light_only() {
    crate::skip_without_gpu!();
    let dir = std::env::temp_dir().join(format!("mrdome-table-caster-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    write_meshes(&dir);
    let travel = [0.3, -1.0, 0.2];
    let scene_of = |real: bool| {
        let json = serde_json::json!({
            "name": "table caster",
            "ambient": [0.0, 0.0, 0.0],
            "lights": [{"kind": "directional", "id": "sun", "direction": travel,
                        "color": [1.0, 1.0, 1.0], "intensity": INTENSITY, "shadows": true,
                        "real": real}],
            "meshes": [{"id": "floor", "obj": "floor.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO],
                        "scale": 2.0}],
            "phantoms": [{"id": "table", "kind": "table", "polygon": {
                "pose": {"position": [0.2, 0.75, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]},
                "points": [[-0.6, 0.0, 0.4], [0.6, 0.0, 0.4], [0.6, 0.0, -0.4], [0.0, 0.0, 0.0],
                           [-0.6, 0.0, -0.4]]}}],
            "shadows": {"size": 2048, "pcf_grid": 1},
            "keying": {"enabled": false},
            "color_transfer": {"enabled": false}
        });
        Scene::from_json_str(&json.to_string(), &dir).expect("scene")
    };
    let scene = scene_of(false);
    let table = scene.phantoms[0].clone();
    let view = pose();
    let origin = DVec3::from(view.position.map(f64::from));
    let toward = -DVec3::from(travel).normalize();
    let in_shadow = |p: DVec3| table.hit(p, toward).is_some();
    let floor_point = |x: f64, y: f64| -> Option<DVec3> {
        let dir = DVec3::from(view.pixel_ray([x, y])?);
        let t = -origin.y / dir.y;
        (t > 0.0).then(|| origin + dir * t)
    };
    let margin = 2.0;
    let want: Vec<Option<bool>> = (0..SIZE * SIZE)
        .map(|i| {
            let (x, y) = (f64::from(i % SIZE) + 0.5, f64::from(i / SIZE) + 0.5);
            let p = floor_point(x, y)?;
            if p.x.abs() > 1.9 || p.z.abs() > 1.9 {
                return None;
            }
            let lit = !in_shadow(p);
            let steps = [-margin, 0.0, margin];
            for dy in steps {
                for dx in steps {
                    if in_shadow(floor_point(x + dx, y + dy)?) == lit {
                        return None;
                    }
                }
            }
            Some(lit)
        })
        .collect();
    let lit = lit_level(travel);
    let shadowed = check(&scene, Some(GREY), &want, lit, 0, "virtual light");
    assert!(shadowed > 2000, "{shadowed} pixels of the table's shadow");
    let all_lit: Vec<Option<bool>> = want.iter().map(|w| w.map(|_| true)).collect();
    check(&scene_of(true), Some(GREY), &all_lit, lit, 0, "real light");
    std::fs::remove_dir_all(&dir).ok();
}

/// The paper's fire lights "box sides": in `scenes/fire.json` a real box (a phantom box, turned
/// 20 degrees) beside the fire takes its light on every face it turns to the camera, each as the
/// f64 light of the fire's point lights at that face's normal says, within 2 levels.
#[test]
fn the_fire_lights_the_sides_of_a_real_box_as_the_f64_light_says() {
    crate::skip_without_gpu!();
    use mrdome_model::color::decode_srgb8;
    let scene = fire_scene();
    let crate_box = scene
        .phantoms
        .iter()
        .find(|p| p.is_closed())
        .expect("a phantom box");
    let gpu = crate::test_gpu::gpu();
    let mut renderer = Renderer::new(gpu, &scene).expect("renderer");
    let (w, h) = (320, 180);
    let mut targets = renderer.targets(w, h).expect("targets");
    let view = scene.default_pose(w, h);
    let dark = 45u8;
    let video = [dark, dark, dark, 255].repeat((w * h) as usize);
    let mut out = Vec::new();
    renderer
        .render(&mut targets, Some(&video), &view, &mut out)
        .expect("render");
    let render = renderer.read_render(&targets).expect("render readback");
    let origin = DVec3::from(view.position.map(f64::from));
    // The face a pixel's ray meets, where it meets the box before anything else does.
    let face = |x: f64, y: f64| {
        let dir = DVec3::from(view.pixel_ray([x, y])?);
        let hit = crate_box.hit(origin, dir)?;
        Some((origin + dir * hit.t, hit.normal))
    };
    let fire = DVec3::from(scene.fire.expect("a fire").position);
    let (mut sides, mut worst) = (0, 0u8);
    // The sides checked, and those lit by more than 10 levels.
    let (mut checked, mut lit): (Vec<DVec3>, Vec<DVec3>) = (Vec::new(), Vec::new());
    for i in 0..(w * h) as usize {
        let (x, y) = (f64::from(i as u32 % w) + 0.5, f64::from(i as u32 / w) + 0.5);
        let Some((p, n)) = face(x, y) else {
            continue;
        };
        // Away from the face's edges (a pixel each way), and from anything virtual.
        let inside = [(-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0)]
            .iter()
            .all(|(dx, dy)| face(x + dx, y + dy).is_some_and(|(_, m)| m == n));
        if !inside || render[i][3] > 0.0 || render[i][0] > 0.0 {
            continue;
        }
        let e: [f64; 3] = scene
            .lights
            .iter()
            .map(|l| l.irradiance(p.to_array(), n.to_array()))
            .fold([0.0; 3], |a, b| [a[0] + b[0], a[1] + b[1], a[2] + b[2]]);
        for c in 0..3 {
            let light = f64::from(crate_box.albedo[c]) * e[c] / std::f64::consts::PI;
            let want = encode_srgb8(decode_srgb8(dark) + light);
            worst = worst.max(out[i * 4 + c].abs_diff(want));
        }
        if n.y.abs() < 0.5 {
            sides += 1;
            if !checked.contains(&n) {
                checked.push(n);
            }
            if out[i * 4] > dark + 10 && !lit.contains(&n) {
                lit.push(n);
            }
        }
    }
    assert!(worst <= 2, "{worst} levels off video + albedo E / pi");
    assert!(sides > 300, "{sides} pixels of the box's sides");
    assert!(checked.len() >= 2, "two sides seen: {checked:?}");
    // The side turned toward the fire is lit; one seen edge-on to it barely.
    let centre = DVec3::new(0.9, 0.225, -0.3);
    assert!(
        lit.iter().any(|n| n.dot((fire - centre).normalize()) > 0.8),
        "the side facing the fire is lit: {lit:?} of {checked:?}"
    );
}

/// Floor, the unit cube's folder, and `lights`, keyed (imposters exist only in keyed scenes),
/// people's shadows redrawn at most `people_hz` times a second (0: every frame).
fn person_scene(dir: &std::path::Path, lights: serde_json::Value, people_hz: f64) -> Scene {
    write_meshes(dir);
    let json = serde_json::json!({
        "name": "person shadow test",
        "ambient": [0.0, 0.0, 0.0],
        "lights": lights,
        "meshes": [{"id": "floor", "obj": "floor.obj", "albedo": [ALBEDO, ALBEDO, ALBEDO], "scale": 2.0}],
        "shadows": {"size": 2048, "pcf_grid": 1, "people_hz": people_hz},
        "keying": {"enabled": true},
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), dir).expect("scene")
}

/// Whether the default body on `card` blocks the segment from `p` toward `light` (a position,
/// or a direction toward a light at infinity): the segment meets the card's plane inside the
/// card where the body's texel (nearest, as the shader loads it) is at least one half.
fn body_blocks(
    body: &[f64],
    card: &mrdome_model::imposter::Card,
    p: DVec3,
    light: DVec3,
    at_infinity: bool,
) -> bool {
    use mrdome_model::imposter::{TEXTURE_HEIGHT, TEXTURE_WIDTH};
    let (dir, limit) = if at_infinity {
        (light.normalize(), f64::INFINITY)
    } else {
        ((light - p).normalize(), (light - p).length())
    };
    let n = DVec3::from(card.normal());
    let c = DVec3::from(card.bottom_center);
    let denom = dir.dot(n);
    if denom.abs() < 1e-12 {
        return false;
    }
    let t = (c - p).dot(n) / denom;
    if t <= 1e-9 || t >= limit {
        return false;
    }
    let q = p + dir * t;
    let u = (q - c).dot(DVec3::from(card.right)) / card.width + 0.5;
    let v = 1.0 - (q.y - c.y) / card.height;
    if !(0.0..1.0).contains(&u) || !(0.0..1.0).contains(&v) {
        return false;
    }
    let (i, j) = (
        (u * f64::from(TEXTURE_WIDTH)) as usize,
        (v * f64::from(TEXTURE_HEIGHT)) as usize,
    );
    body[j * TEXTURE_WIDTH as usize + i] >= 0.5
}

#[test]
fn a_person_shadows_virtual_light_where_their_silhouette_puts_it_and_never_real_light() {
    crate::skip_without_gpu!();
    use super::Imposter;
    use super::imposter_pass::BODY_LAYER;
    use mrdome_model::imposter::Card;
    use mrdome_model::lights::Emitter;
    let dir = std::env::temp_dir().join(format!("mrdome-person-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let white = [1.0, 1.0, 1.0];
    let cases = [
        (
            "point cube",
            serde_json::json!([{"kind": "point", "id": "p", "position": [-1.2, 2.2, 0.2], "color": white, "intensity": 8.0, "shadows": true}]),
        ),
        (
            "spot map",
            serde_json::json!([{"kind": "spot", "id": "s", "position": [-1.2, 2.2, 0.2], "direction": [1.0, -1.2, -0.3], "color": white, "intensity": 8.0, "beam_degrees": 110.0, "softness": 0.1, "shadows": true}]),
        ),
        (
            "directional",
            serde_json::json!([{"kind": "directional", "id": "d", "direction": [1.0, -1.6, -0.2], "color": white, "intensity": 3.0, "shadows": true}]),
        ),
    ];
    // A 1.55 m person at (-0.3, 0, -0.2), the card turned any way: each light turns it.
    let eyes = [-0.3, 1.4, -0.2];
    let body = mrdome_model::imposter::body_silhouette();
    let casters = [Imposter {
        card: Card::facing(eyes, 0.0, [0.0, 1.0, 5.0]),
        layer: BODY_LAYER,
    }];
    let pose = pose();
    let origin = DVec3::from(pose.position.map(f64::from));
    let floor_point = |x: f64, y: f64| -> Option<DVec3> {
        let d = DVec3::from(pose.pixel_ray([x, y])?);
        let t = -origin.y / d.y;
        (t > 0.0).then(|| origin + d * t)
    };
    for (what, lights) in cases {
        let scene = person_scene(&dir, lights, 0.0);
        let light = scene.lights[0].clone();
        let (toward, at_infinity) = match light.emitter {
            Emitter::Directional { toward } => (DVec3::from(toward), true),
            Emitter::Point { position, .. } | Emitter::Spot { position, .. } => {
                (DVec3::from(position), false)
            }
        };
        let card = if at_infinity {
            casters[0].card.turned_along(toward.to_array())
        } else {
            casters[0].card.turned_toward(toward.to_array())
        };
        let shadowed = |p: DVec3| body_blocks(&body, &card, p, toward, at_infinity);
        let (mut renderer, mut targets) = renderer_at_size(&scene);
        let mut out = Vec::new();
        let first = renderer
            .render_user_frame(&mut targets, &person_frame(&pose, &casters), &mut out)
            .expect("render");
        assert!(first.shadow_layers_drawn > 0, "{what}: maps drawn at first");
        let (mut worst, mut shadow, mut compared) = (0u8, 0usize, 0usize);
        for i in 0..(SIZE * SIZE) as usize {
            let (x, y) = (
                f64::from(i as u32 % SIZE) + 0.5,
                f64::from(i as u32 / SIZE) + 0.5,
            );
            let Some(p) = floor_point(x, y) else { continue };
            if p.x.abs() > 1.95 || p.z.abs() > 1.95 {
                continue;
            }
            let here = shadowed(p);
            // The shadow is the silhouette's texels magnified about threefold: two and a half
            // pixels from its edge.
            let steps = [-2.5, -1.25, 0.0, 1.25, 2.5];
            let edge = steps.iter().any(|dy| {
                steps
                    .iter()
                    .any(|dx| floor_point(x + dx, y + dy).is_none_or(|q| shadowed(q) != here))
            });
            let cone = light
                .emitter
                .cone_factor((p - toward).normalize().to_array());
            if edge || (!at_infinity && cone < 0.999 && cone > 0.0) {
                continue;
            }
            let e = if here {
                0.0
            } else {
                light.irradiance(p.to_array(), [0.0, 1.0, 0.0])[1]
            };
            let want = encode_srgb8((ALBEDO * e / std::f64::consts::PI).min(65504.0));
            worst = worst.max(out[i * 4 + 1].abs_diff(want));
            shadow += usize::from(here);
            compared += 1;
        }
        assert!(
            compared > 50_000 && shadow > 1500,
            "{what}: {compared} pixels compared, {shadow} in the shadow"
        );
        assert!(
            worst <= 3,
            "{what}: {worst} levels off the f64 light and body shadow"
        );
        // Nobody moved and nothing was captured: no map is drawn again.
        let again = renderer
            .render_user_frame(&mut targets, &person_frame(&pose, &casters), &mut out)
            .expect("render");
        assert_eq!(again.shadow_layers_drawn, 0, "{what}: nothing changed");
        // The person walks away: the maps are drawn again and the floor is lit everywhere.
        let gone = renderer
            .render_user_frame(&mut targets, &person_frame(&pose, &[]), &mut out)
            .expect("render");
        assert!(gone.shadow_layers_drawn > 0, "{what}: redrawn without them");
        let dark = dark_in(&out, &light, &shadowed);
        assert!(
            dark < 50,
            "{what}: {dark} pixels still in the person's shadow"
        );
    }
    // A real light: the person's shadow in it is in the video already, so none is drawn.
    let real = serde_json::json!([{"kind": "point", "id": "p", "position": [-1.2, 2.2, 0.2], "color": white, "intensity": 8.0, "shadows": true, "real": true}]);
    // A virtual light the person holds (within half a card of their centre line).
    let held = serde_json::json!([{"kind": "point", "id": "p", "position": [-0.2, 1.3, -0.1], "color": white, "intensity": 8.0, "shadows": true}]);
    for (what, lights) in [("real light", real), ("held light", held)] {
        let scene = person_scene(&dir, lights, 0.0);
        let light = scene.lights[0].clone();
        let Emitter::Point { position, .. } = light.emitter else {
            unreachable!("a point light")
        };
        let card = casters[0].card.turned_toward(position);
        let shadowed = |p: DVec3| body_blocks(&body, &card, p, DVec3::from(position), false);
        let (mut renderer, mut targets) = renderer_at_size(&scene);
        let (mut with, mut without) = (Vec::new(), Vec::new());
        renderer
            .render_user_frame(&mut targets, &person_frame(&pose, &casters), &mut with)
            .expect("render");
        renderer
            .render_user_frame(&mut targets, &person_frame(&pose, &[]), &mut without)
            .expect("render");
        // The frame is the same with the person as without.
        assert!(with == without, "{what}: the person changed the frame");
        let inside = (0..(SIZE * SIZE) as usize)
            .filter(|&i| floor_at(&pose, i).is_some_and(&shadowed))
            .count();
        assert!(
            what == "held light" || inside > 1500,
            "{what}: {inside} pixels behind the person"
        );
        assert!(dark_in(&with, &light, &shadowed) < 50, "{what}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn people_moving_redraw_the_maps_at_most_people_hz_times_a_second() {
    crate::skip_without_gpu!();
    use super::Imposter;
    use super::imposter_pass::BODY_LAYER;
    use mrdome_model::imposter::Card;
    let dir = std::env::temp_dir().join(format!("mrdome-people-hz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let lights = one_spot();
    // Twice a second: consecutive frames are much closer together than that.
    let scene = person_scene(&dir, lights, 2.0);
    let (mut renderer, mut targets) = renderer_at_size(&scene);
    let mut out = Vec::new();
    let person = |x: f64| {
        [Imposter {
            card: Card::facing([x, 1.4, -0.2], 0.0, [0.0, 1.0, 5.0]),
            layer: BODY_LAYER,
        }]
    };
    let pose = pose();
    // The people are seen at the times the frames say, not when the test runs.
    #[allow(clippy::disallowed_methods)]
    let start = std::time::Instant::now();
    let mut drawn = |people: &[Imposter], ms: u64| {
        let mut frame = person_frame(&pose, people);
        frame.people.seen_at = Some(start + std::time::Duration::from_millis(ms));
        renderer
            .render_user_frame(&mut targets, &frame, &mut out)
            .expect("render")
            .shadow_layers_drawn
    };
    assert_eq!(
        drawn(&person(-0.3), 0),
        1,
        "the first frame draws the spot's map"
    );
    assert_eq!(
        drawn(&person(-0.25), 40),
        0,
        "too soon after the last change"
    );
    assert_eq!(drawn(&person(-0.25), 80), 0);
    // Once the interval (500 ms) is over, a later frame brings the newest people, once.
    assert_eq!(
        drawn(&person(-0.25), 600),
        1,
        "redrawn once the interval is over"
    );
    assert_eq!(
        drawn(&person(-0.25), 640),
        0,
        "and not again while nobody moves"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A shadowed 110-degree spot up and to the side of the person of the people tests: one map.
fn one_spot() -> serde_json::Value {
    serde_json::json!([{"kind": "spot", "id": "s", "position": [-1.2, 2.2, 0.2], "direction": [1.0, -1.2, -0.3], "color": [1.0, 1.0, 1.0], "intensity": 8.0, "beam_degrees": 110.0, "shadows": true}])
}

/// An unkeyed frame from `pose` with `casters` as the people casting shadows.
fn person_frame<'a>(pose: &'a Pose, casters: &'a [super::Imposter]) -> super::Frame<'a> {
    super::Frame {
        camera_rgba: None,
        pose,
        keyer: None,
        people: super::People {
            imposters: &[],
            captures: &[],
            casters,
            seen_at: None,
        },
        transfer: &super::TransferRequest::OFF,
    }
}

/// The floor point (y = 0, inside the 3.8 m square) that pixel `i` of a `SIZE` frame sees.
fn floor_at(pose: &Pose, i: usize) -> Option<DVec3> {
    let (x, y) = (
        f64::from(i as u32 % SIZE) + 0.5,
        f64::from(i as u32 / SIZE) + 0.5,
    );
    let origin = DVec3::from(pose.position.map(f64::from));
    let d = DVec3::from(pose.pixel_ray([x, y])?);
    let t = -origin.y / d.y;
    let p = origin + d * t;
    (t > 0.0 && p.x.abs() < 1.9 && p.z.abs() < 1.9).then_some(p)
}

/// Pixels of `out` (the floor seen from [`pose`]) inside `shadowed` that `light` lights to
/// more than 10 levels and that came out black.
fn dark_in(
    out: &[u8],
    light: &mrdome_model::lights::DirectLight,
    shadowed: &dyn Fn(DVec3) -> bool,
) -> usize {
    let pose = pose();
    (0..(SIZE * SIZE) as usize)
        .filter(|&i| {
            floor_at(&pose, i).is_some_and(|p| {
                let e = light.irradiance(p.to_array(), [0.0, 1.0, 0.0])[1];
                shadowed(p)
                    && encode_srgb8(ALBEDO * e / std::f64::consts::PI) > 10
                    && out[i * 4 + 1] < 2
            })
        })
        .count()
}

#[test]
fn a_new_silhouette_redraws_the_maps_holding_its_card_and_no_others() {
    crate::skip_without_gpu!();
    use super::{Frame, TransferRequest};
    use super::{Imposter, People};
    use mrdome_model::chroma_key::{KeyParams, Keyer};
    use mrdome_model::imposter::Card;
    use mrdome_protocol::KeyColor;
    let dir = std::env::temp_dir().join(format!("mrdome-recapture-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let lights = one_spot();
    let scene = person_scene(&dir, lights, 0.0);
    let (mut renderer, mut targets) = renderer_at_size(&scene);
    let mut out = Vec::new();
    let pose = pose();
    let key = [20u8, 210, 70];
    let keyer = Keyer::new(KeyColor(key), KeyParams::default()).expect("keyer");
    // All cloth but a block of real pixels.
    let video: Vec<u8> = (0..SIZE * SIZE)
        .flat_map(|i| {
            let (x, y) = (i % SIZE, i / SIZE);
            if (200..260).contains(&x) && (150..300).contains(&y) {
                [140, 90, 80, 255]
            } else {
                [key[0], key[1], key[2], 255]
            }
        })
        .collect();
    let card = Card::facing([-0.3, 1.4, -0.2], 0.0, [0.4, 3.0, 2.0]);
    // The person in the spot's map has layer 5; layer 7 is someone else, elsewhere.
    let casters = [Imposter { card, layer: 5 }];
    let mut drawn = |captures: &[Imposter]| {
        let frame = Frame {
            camera_rgba: Some(&video),
            pose: &pose,
            keyer: Some(&keyer),
            people: People {
                imposters: &[],
                captures,
                casters: &casters,
                seen_at: None,
            },
            transfer: &TransferRequest::OFF,
        };
        renderer
            .render_user_frame(&mut targets, &frame, &mut out)
            .expect("render")
            .shadow_layers_drawn
    };
    assert_eq!(drawn(&[]), 1, "the first frame draws the map");
    assert_eq!(drawn(&[]), 0, "nothing changed");
    assert_eq!(
        drawn(&[Imposter { card, layer: 7 }]),
        0,
        "a silhouette of nobody in the map"
    );
    assert_eq!(
        drawn(&[Imposter { card, layer: 5 }]),
        1,
        "the silhouette of the person in the map, captured in this very frame"
    );
    assert_eq!(drawn(&[]), 0, "and not again");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn after_a_failed_frame_the_next_one_draws_every_map_again() {
    crate::skip_without_gpu!();
    let dir = std::env::temp_dir().join(format!("mrdome-forget-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let lights = serde_json::json!([
        {"kind": "point", "id": "p", "position": [-1.2, 2.2, 0.2], "color": [1.0, 1.0, 1.0], "intensity": 8.0, "shadows": true},
        {"kind": "directional", "id": "d", "direction": [1.0, -1.6, -0.2], "color": [1.0, 1.0, 1.0], "intensity": 1.0, "shadows": true}
    ]);
    let scene = person_scene(&dir, lights, 0.0);
    let (mut renderer, mut targets) = renderer_at_size(&scene);
    let mut out = Vec::new();
    let pose = pose();
    let mut drawn = |renderer: &mut Renderer| {
        renderer
            .render_user_frame(&mut targets, &person_frame(&pose, &[]), &mut out)
            .expect("render")
            .shadow_layers_drawn
    };
    assert_eq!(drawn(&mut renderer), 7, "a cube and a directional map");
    assert_eq!(drawn(&mut renderer), 0);
    // What the renderer does when a frame's submission is refused.
    renderer
        .scene_pass
        .as_mut()
        .expect("a mesh pass")
        .lights_mut()
        .forget_drawn();
    assert_eq!(drawn(&mut renderer), 7);
    std::fs::remove_dir_all(&dir).ok();
}
