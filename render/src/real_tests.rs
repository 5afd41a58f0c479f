//! Real things among virtual ones on the real device. Phantoms give real things depth: in a
//! keyed frame a virtual box standing on a real table is drawn over it and one under it is
//! hidden, pixel for pixel where geometry puts them. Real people in virtual light: a virtual
//! spot on a person brightens their pixels inside their card's silhouette as the f64 model
//! says (`raytrace::Reference::person`: their albedo from the video under the room's light,
//! times the spot's irradiance), a virtual box between the spot and the person takes that light
//! away where the ray tracer says, and a real light adds nothing.

use glam::DVec3;
use mrdome_protocol::{Intrinsics, KeyColor, Pose};

use super::imposter_pass::BODY_LAYER;
use super::shadow_tests::{Box3, write_meshes};
use super::{Frame, Imposter, People, Renderer, TransferRequest};
use mrdome_model::chroma_key::{KeyParams, Keyer};
use mrdome_model::color::{decode_srgb8, encode_srgb8};
use mrdome_model::imposter::{
    Card, RoomLight, TEXTURE_HEIGHT, TEXTURE_WIDTH, body_silhouette, shadow_lift,
};
use mrdome_model::outline;
use mrdome_model::raytrace::Reference;
use mrdome_model::scene::Scene;

const SIZE: u32 = 320;
/// The room's ambient radiance: the person's albedo is estimated under pi times it.
const AMBIENT: f64 = 0.2;
const KEY: [u8; 3] = [20, 210, 70];
const CAMERA: [f32; 3] = [0.0, 1.3, 2.6];
const EYES: [f64; 3] = [0.0, 1.6, 0.0];
const LAMP: [f64; 3] = [1.1, 2.3, 2.0];
const BOX_HALF: f64 = 0.12;

fn pose() -> Pose {
    let k = Intrinsics::from_vertical_fov(SIZE, SIZE, 55.0);
    Pose::look_at(CAMERA, [0.0, 0.95, 0.0], k).expect("pose")
}

/// The person, their card facing the camera, drawn with the default body.
fn person() -> Imposter {
    Imposter {
        card: Card::facing(EYES, 0.0, CAMERA.map(f64::from)),
        layer: BODY_LAYER,
    }
}

/// A keyed scene: a small virtual floor far behind the person (a mesh pass, so imposters),
/// `lights`, and a box of half-size [`BOX_HALF`] at `box_at` when given.
fn scene(dir: &std::path::Path, lights: serde_json::Value, box_at: Option<DVec3>) -> Scene {
    write_meshes(dir);
    let mut meshes = vec![serde_json::json!(
        {"id": "floor", "obj": "floor.obj", "albedo": [0.5, 0.5, 0.5], "translation": [0.0, 0.0, -3.0]}
    )];
    if let Some(at) = box_at {
        meshes.push(serde_json::json!(
            {"id": "box", "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5], "translation": at.to_array(), "scale": 2.0 * BOX_HALF}
        ));
    }
    let json = serde_json::json!({
        "name": "a person in virtual light",
        "ambient": [AMBIENT, AMBIENT, AMBIENT],
        "lights": lights,
        "meshes": meshes,
        "shadows": {"size": 2048, "pcf_grid": 1},
        "keying": {"enabled": true},
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), dir).expect("scene")
}

/// A spot in front of the person and to their right, aimed at their chest; `real` marks it as
/// a light the room has.
fn spot(real: bool) -> serde_json::Value {
    serde_json::json!([{"kind": "spot", "id": "spot", "position": LAMP,
        "direction": [-1.1, -0.9, -2.0], "color": [1.0, 0.9, 0.8], "intensity": 6.0,
        "beam_degrees": 70.0, "softness": 0.1, "shadows": true, "real": real}])
}

/// The camera frame: every pixel real (none near the key), greys from 40 to 139 in a pattern,
/// so that the albedo estimated from it varies from pixel to pixel.
fn video() -> Vec<u8> {
    (0..SIZE * SIZE)
        .flat_map(|i| {
            let (x, y) = (i % SIZE, i / SIZE);
            let g = (40 + (x * 7 + y * 3) % 100) as u8;
            [g, g, g.saturating_sub(10), 255]
        })
        .collect()
}

/// Renders one keyed frame of `scene` with `people` in the dome.
fn render(scene: &Scene, people: &[Imposter]) -> Vec<u8> {
    render_from(scene, &pose(), people)
}

/// Renders one keyed frame of `scene` from `pose` with `people` in the dome.
fn render_from(scene: &Scene, pose: &Pose, people: &[Imposter]) -> Vec<u8> {
    let mut renderer = Renderer::new(crate::test_gpu::gpu(), scene).expect("renderer");
    let mut targets = renderer.targets(SIZE, SIZE).expect("targets");
    let keyer = Keyer::new(KeyColor(KEY), KeyParams::default()).expect("keyer");
    let video = video();
    let frame = Frame {
        camera_rgba: Some(&video),
        pose,
        keyer: Some(&keyer),
        people: People {
            imposters: people,
            captures: &[],
            casters: people,
            seen_at: None,
        },
        transfer: &TransferRequest::OFF,
    };
    let mut out = Vec::new();
    renderer
        .render_user_frame(&mut targets, &frame, &mut out)
        .expect("frame");
    out
}

/// Where the camera ray through `(x, y)` meets the person's card inside their silhouette
/// (nearest texel, as the shader loads it): the point and whether it is inside.
fn on_card(pose: &Pose, card: &Card, body: &[f64], x: f64, y: f64) -> Option<(DVec3, bool)> {
    let origin = DVec3::from(pose.position.map(f64::from));
    let dir = DVec3::from(pose.pixel_ray([x, y])?);
    let n = DVec3::from(card.normal());
    let c = DVec3::from(card.bottom_center);
    let t = (c - origin).dot(n) / dir.dot(n);
    let p = origin + dir * t;
    let u = (p - c).dot(DVec3::from(card.right)) / card.width + 0.5;
    let v = 1.0 - (p.y - c.y) / card.height;
    let inside = (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) && {
        let (i, j) = (
            (u * f64::from(TEXTURE_WIDTH)) as usize,
            (v * f64::from(TEXTURE_HEIGHT)) as usize,
        );
        body[j * TEXTURE_WIDTH as usize + i] >= 0.5
    };
    Some((p, inside))
}

/// Whether the segment from `a` to `b` meets the box of half-size [`BOX_HALF`] (and a pixel's
/// margin) about `centre`.
fn hits_box(a: DVec3, b: DVec3, centre: DVec3) -> bool {
    let margin = Box3 {
        centre: centre.to_array(),
        half: BOX_HALF + 0.02,
    };
    margin.hit(a, (b - a).normalize(), (b - a).length())
}

/// Per pixel: `None` near the silhouette's edge (a neighbour a pixel and a half away on the
/// other side), else the card's point there and whether the person is.
fn silhouette(pose: &Pose, card: &Card, body: &[f64]) -> Vec<Option<(DVec3, bool)>> {
    (0..SIZE * SIZE)
        .map(|i| {
            let (x, y) = (f64::from(i % SIZE) + 0.5, f64::from(i / SIZE) + 0.5);
            let (p, inside) = on_card(pose, card, body, x, y)?;
            let steps = [-1.5, 0.0, 1.5];
            let edge = steps.iter().any(|dy| {
                steps.iter().any(|dx| {
                    on_card(pose, card, body, x + dx, y + dy).is_none_or(|q| q.1 != inside)
                })
            });
            (!edge).then_some((p, inside))
        })
        .collect()
}

/// The f64 model's frame: every pixel's video, and inside the silhouette the relit person.
/// `None` where a shadow edge of `reference`'s (a neighbour a pixel and a half away in
/// another state) or the cone's soft edge makes a pixel's value depend on filtering.
fn expected(scene: &Scene, card: &Card, box_at: Option<DVec3>) -> Vec<Option<[u8; 3]>> {
    let reference = Reference::new(scene).expect("reference");
    let room = RoomLight::new(scene);
    let video = video();
    let pose = pose();
    let n = card.normal();
    let lift = shadow_lift(card);
    let light = &scene.lights[0];
    let mrdome_model::lights::Emitter::Spot { position, .. } = light.emitter else {
        panic!("a spot");
    };
    // Whether the spot's light misses the point (the box in the way, or outside the cone).
    let dark = |p: DVec3| {
        reference
            .person_irradiance(p.to_array(), n, lift)
            .virtual_light[0]
            <= 0.0
    };
    let body = body_silhouette();
    let cells = silhouette(&pose, card, &body);
    (0..(SIZE * SIZE) as usize)
        .map(|i| {
            let (p, inside) = cells[i]?;
            // Where the box stands in front of the card the render covers the video.
            if let Some(b) = box_at
                && hits_box(DVec3::from(pose.position.map(f64::from)), p, b)
            {
                return None;
            }
            let v = [0, 1, 2].map(|c| decode_srgb8(video[i * 4 + c]));
            if !inside {
                return Some([0, 1, 2].map(|c| video[i * 4 + c]));
            }
            let cone = light
                .emitter
                .cone_factor((p - DVec3::from(position)).normalize().to_array());
            let near_shadow_edge = [-1.5, 1.5].iter().any(|d: &f64| {
                let (x, y) = (
                    f64::from(i as u32 % SIZE) + 0.5,
                    f64::from(i as u32 / SIZE) + 0.5,
                );
                [(x + d, y), (x, y + d)].iter().any(|&(qx, qy)| {
                    on_card(&pose, card, &body, qx, qy).is_some_and(|(q, _)| dark(q) != dark(p))
                })
            });
            if near_shadow_edge || (cone > 0.0 && cone < 0.999) {
                return None;
            }
            let relit = reference.person(p.to_array(), n, lift, v, room.at(n));
            Some(relit.map(encode_srgb8))
        })
        .collect()
}

/// The largest difference from the model, the pixels compared inside the silhouette, and how
/// many of them are brighter than the video by more than 20 levels (green).
fn compare(got: &[u8], want: &[Option<[u8; 3]>]) -> (u8, usize, usize) {
    let video = video();
    let (mut worst, mut inside, mut brighter) = (0u8, 0usize, 0usize);
    for (i, want) in want.iter().enumerate() {
        let Some(want) = want else { continue };
        for c in 0..3 {
            worst = worst.max(got[i * 4 + c].abs_diff(want[c]));
        }
        if *want != [0, 1, 2].map(|c| video[i * 4 + c]) {
            inside += 1;
        }
        brighter += usize::from(got[i * 4 + 1] > video[i * 4 + 1].saturating_add(20));
    }
    (worst, inside, brighter)
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("mrdome-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

#[test]
fn a_virtual_spot_brightens_a_person_as_the_f64_model_says() {
    crate::skip_without_gpu!();
    let dir = temp_dir("person-spot");
    let scene = scene(&dir, spot(false), None);
    let card = person().card;
    let got = render(&scene, &[person()]);
    let want = expected(&scene, &card, None);
    let (worst, inside, brighter) = compare(&got, &want);
    assert!(
        inside > 3000 && brighter > 3000,
        "{inside} pixels of the person lit, {brighter} brighter by 20 levels"
    );
    assert!(worst <= 3, "{worst} levels off the f64 model");
    // Without the person nothing is lit: every pixel is the video.
    let alone = render(&scene, &[]);
    assert!(alone == video(), "the video changed without anyone in it");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_virtual_box_between_the_spot_and_the_person_shadows_them() {
    crate::skip_without_gpu!();
    let dir = temp_dir("person-box");
    // On the way from the person's chest to the spot, 1.6 m from them: outside the camera's
    // view of them, its shadow on them about 0.65 m across.
    let chest = DVec3::new(0.0, 1.2, 0.0);
    let at = chest + (DVec3::from(LAMP) - chest).normalize() * 1.6;
    let card = person().card;
    let open = scene(&dir, spot(false), None);
    let boxed = scene(&dir, spot(false), Some(at));
    let lit = render(&open, &[person()]);
    let got = render(&boxed, &[person()]);
    let want = expected(&boxed, &card, Some(at));
    let (worst, _, _) = compare(&got, &want);
    assert!(worst <= 3, "{worst} levels off the f64 model with the box");
    // The box's shadow: pixels of the person the model keeps as the video, which the open
    // spot lit.
    let video = video();
    let shadowed = want
        .iter()
        .enumerate()
        .filter(|(i, w)| {
            let i = *i;
            w.is_some_and(|w| w == [0, 1, 2].map(|c| video[i * 4 + c]))
                && lit[i * 4 + 1] > video[i * 4 + 1].saturating_add(20)
        })
        .count();
    assert!(
        shadowed > 300,
        "{shadowed} pixels of the person in the box's shadow"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_real_light_adds_nothing_to_a_person() {
    crate::skip_without_gpu!();
    let dir = temp_dir("person-real");
    let scene = scene(&dir, spot(true), None);
    // The video already shows the room's light on them.
    assert!(render(&scene, &[person()]) == video());
    std::fs::remove_dir_all(&dir).ok();
}

/// A keyed scene with the real table `table` (a phantom's JSON, or none), a virtual box
/// standing on it and one under it.
fn table_scene(
    dir: &std::path::Path,
    table: Option<serde_json::Value>,
    on: Box3,
    under: Box3,
) -> Scene {
    write_meshes(dir);
    let mesh = |id: &str, b: Box3| {
        serde_json::json!({"id": id, "obj": "cube.obj", "albedo": [0.5, 0.5, 0.5],
            "translation": b.centre, "scale": 2.0 * b.half})
    };
    let phantoms: Vec<serde_json::Value> = table.into_iter().collect();
    let json = serde_json::json!({
        "name": "boxes on and under a real table",
        "ambient": [0.5, 0.5, 0.5],
        "meshes": [mesh("on", on), mesh("under", under)],
        "phantoms": phantoms,
        "keying": {"enabled": true},
        "color_transfer": {"enabled": false}
    });
    Scene::from_json_str(&json.to_string(), dir).expect("scene")
}

#[test]
fn a_phantom_gives_the_real_table_depth_a_box_on_it_shows_and_one_under_it_hides() {
    crate::skip_without_gpu!();
    let dir = temp_dir("table-depth");
    let on = Box3 {
        centre: [-0.3, 0.9, 0.1],
        half: 0.15,
    };
    let under = Box3 {
        centre: [0.35, 0.35, 0.1],
        half: 0.15,
    };
    let k = Intrinsics::from_vertical_fov(SIZE, SIZE, 50.0);
    let pose = Pose::look_at([0.0, 2.2, 1.8], [0.0, 0.75, 0.0], k).expect("pose");
    let origin = DVec3::from(pose.position.map(f64::from));
    // Where the camera ray through (x, y) meets the table top, if it does.
    let table_t = |dir: DVec3| {
        let t = (0.75 - origin.y) / dir.y;
        let p = origin + dir * t;
        (t > 0.0 && p.x.abs() < 0.8 && p.z.abs() < 0.5).then_some(t)
    };
    // Per pixel: whether a box shows: it is nearer than the table there. Where no table is,
    // the real room has no depth and stays in front.
    let shows = |x: f64, y: f64| {
        let dir = DVec3::from(pose.pixel_ray([x, y]).expect("a pinhole ray"));
        table_t(dir)
            .is_some_and(|limit| on.hit(origin, dir, limit) || under.hit(origin, dir, limit))
    };
    let video = video();
    let frame_of = |scene: &Scene| render_from(scene, &pose, &[]);
    // The table 0.75 m up, 1.6 x 1.0 m: as a scene's quad, and as the polygon an operator's
    // outline of its corners in this camera's frame captures.
    let quad = serde_json::json!({"id": "table", "quad": {"center": [0.0, 0.75, 0.0], "size": [1.6, 1.0]}});
    let corners: Vec<[f64; 2]> = [[-0.8, 0.5], [0.8, 0.5], [0.8, -0.5], [-0.8, -0.5]]
        .iter()
        .map(|&[x, z]| pose.project([x, 0.75, z]).expect("in view"))
        .collect();
    let plane = outline::PlaneFrame::new([0.0, 0.75, 0.0], [0.0, 1.0, 0.0]).expect("a plane");
    let naming = outline::Naming {
        id: "table".into(),
        kind: outline::PhantomKind::Table,
        revision: 1,
    };
    let record = outline::capture(naming, &pose, &corners, &plane).expect("captured");
    let captured = serde_json::json!({"id": "table", "kind": "table",
        "polygon": {"pose": record.pose, "points": record.polygon}});
    for table in [quad, captured] {
        let got = frame_of(&table_scene(&dir, Some(table.clone()), on, under));
        let (mut drawn, mut hidden, mut wrong) = (0usize, 0usize, 0usize);
        for i in 0..(SIZE * SIZE) as usize {
            let (x, y) = (
                f64::from(i as u32 % SIZE) + 0.5,
                f64::from(i as u32 / SIZE) + 0.5,
            );
            let here = shows(x, y);
            let steps = [-1.5, 0.0, 1.5];
            if steps
                .iter()
                .any(|dy| steps.iter().any(|dx| shows(x + dx, y + dy) != here))
            {
                continue;
            }
            let is_video = got[i * 4..i * 4 + 3] == video[i * 4..i * 4 + 3];
            wrong += usize::from(is_video == here);

            drawn += usize::from(here);
            // A box behind the table, in view: hidden by the real table.
            let dir = DVec3::from(pose.pixel_ray([x, y]).expect("ray"));
            hidden += usize::from(!here && under.hit(origin, dir, f64::INFINITY));
        }
        assert!(
            drawn > 2000 && hidden > 500,
            "{drawn} pixels of the box on the table, {hidden} of the one under it behind the table"
        );
        assert_eq!(
            wrong, 0,
            "pixels where the render and the geometry disagree, with the table {table}"
        );
    }
    // Without the phantom nothing gives the real room depth: real stays in front everywhere.
    let bare = frame_of(&table_scene(&dir, None, on, under));
    assert!(
        bare == video,
        "a box drawn over the real room without a phantom"
    );
    std::fs::remove_dir_all(&dir).ok();
}
