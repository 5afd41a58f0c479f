// Phantoms: proxy geometry of real surfaces (a table top, the floor), drawn in a user's view
// into two targets that the composite turns the video into `video * ratio + light` with.
//
// `ratio` is the shadow of the virtual meshes in the room's real light: the light a point of
// the real surface receives with the virtual meshes over the light it receives without them,
// per colour channel, from the environment and the real direct lights:
//
//   ratio = (sum_i L_i T_occluded_i + E_real_shadowed / pi)
//         / (sum_i L_i T_free_i     + E_real_unshadowed / pi)
//
// `light` is what the virtual lights (a flashlight, a fire) add to the real surface:
// albedo * E_virtual_shadowed / pi, with the phantom's albedo estimate.
//
// The environment's part (radiance coefficients L_i against transfer vectors computed when the
// scene loads) is per vertex, interpolated across the tessellated surface; the direct lights'
// part (`lights.wgsl`, with their shadow maps) is per fragment, so a sun's shadow is sharp.
// Target 0: rgb = ratio (clamped to [0, 1]), a = 1 where a phantom is (cleared to
// (1, 1, 1, 0)); target 1: rgb = light (cleared to 0). Each vertex carries its face's normal:
// an open surface (a quad, a polygon) is lit on the side the camera sees, a closed one (a box)
// is drawn only where its faces look toward the camera.
//
// People are drawn into the same targets after the phantoms (`vs_person`, `fs_person`): the
// other people's cards, alpha-tested against their silhouettes, far to near, so that the
// virtual lights light real people as `mrdome_model::imposter::relit_person` says. Their
// albedo comes from the video, which only the composite has, so a person's texels carry the
// two factors of that estimate instead: target 0: rgb = pi / E_real (the albedo per unit of
// video, E_real floored at `REAL_IRRADIANCE_FLOOR`), a = 2 (a person, not a phantom); target 1:
// rgb = E_virtual_shadowed / pi (the light per unit of albedo). The composite makes that
// `video + min(video * pi / E_real, 1) * E_virtual / pi`. E_real is the room's light as the
// scene describes it: ambient and environment (per card, from the CPU) and the real direct
// lights, unshadowed.
//
// group 0: the viewer's camera (the mesh pass's frame uniforms and layout),
// group 1: the environment's radiance coefficients and both transfer sets; the direct lights
//          and shadow maps at bindings 3 to 5,
// group 2 (people only): the cards in view, far to near, and the imposter atlas.

struct Frame {
    clip_from_world: mat4x4<f32>,
    camera_position: vec4<f32>,
}

struct Shading {
    radiance: array<vec4<f32>, 25>,
}

@group(0) @binding(0) var<uniform> frame: Frame;
@group(1) @binding(0) var<uniform> shading: Shading;
@group(1) @binding(1) var<storage, read> occluded: array<f32>;
@group(1) @binding(2) var<storage, read> free: array<f32>;

// Transfer coefficients per vertex (0 without environment shadows), a pipeline constant.
override TRANSFER_COUNT: u32 = 0u;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    // The environment light received with the meshes and without, per unit albedo.
    @location(0) with_meshes: vec3<f32>,
    @location(1) without: vec3<f32>,
    @location(2) world: vec3<f32>,
    @location(3) albedo: vec3<f32>,
    @location(4) normal: vec3<f32>,
    @location(5) @interpolate(flat) closed: f32,
}

struct PhantomOut {
    @location(0) ratio: vec4<f32>,
    @location(1) light: vec4<f32>,
}

const PI: f32 = 3.14159265358979;

@vertex
fn vs_main(
    @location(0) position: vec3<f32>,
    @location(1) albedo: vec3<f32>,
    @location(2) normal: vec3<f32>,
    @location(3) closed: f32,
    @builtin(vertex_index) vertex: u32,
) -> VertexOut {
    let count = TRANSFER_COUNT;
    var with_meshes = vec3<f32>(0.0);
    var without = vec3<f32>(0.0);
    for (var i = 0u; i < count; i++) {
        let l = shading.radiance[i].rgb;
        with_meshes += occluded[vertex * count + i] * l;
        without += free[vertex * count + i] * l;
    }
    var out: VertexOut;
    out.clip = frame.clip_from_world * vec4<f32>(position, 1.0);
    out.with_meshes = with_meshes;
    out.without = without;
    out.world = position;
    out.albedo = albedo;
    out.normal = normal;
    out.closed = closed;
    return out;
}

@fragment
fn fs_main(in: VertexOut, @builtin(front_facing) front: bool) -> PhantomOut {
    // The inside of a closed shape is never seen; an open surface seen from behind is lit on
    // that side.
    if in.closed > 0.5 && !front {
        discard;
    }
    let normal = select(-in.normal, in.normal, front);
    let direct = direct_irradiance(in.world, normal);
    let lit = in.with_meshes + direct.real_lit / PI;
    let free = in.without + direct.real_free / PI;
    // Where nothing real gives (next to) any light, there is no shadow to see.
    let ratio = select(vec3<f32>(1.0), clamp(lit / free, vec3<f32>(0.0), vec3<f32>(1.0)),
        free > vec3<f32>(1e-6));
    return PhantomOut(vec4<f32>(ratio, 1.0), vec4<f32>(in.albedo * direct.virtual_lit / PI, 1.0));
}

// One card as the people's draw sees it: `Card` of `imposter.wgsl` (w of `corner` its atlas
// layer), and the room's light on it: rgb = pi * ambient + E_environment(n), w = how far its
// shadow lookups move toward each light (`imposter::shadow_lift`).
struct LitCard {
    corner: vec4<f32>,
    across: vec4<f32>,
    down: vec4<f32>,
    room: vec4<f32>,
}

// Must match `imposter_pass::MAX_CARDS`.
const MAX_CARDS: u32 = 16u;
// Must match `mrdome_model::imposter::REAL_IRRADIANCE_FLOOR`.
const REAL_IRRADIANCE_FLOOR: f32 = 1e-3;

struct LitCards {
    cards: array<LitCard, MAX_CARDS>,
}

@group(2) @binding(0) var<uniform> lit: LitCards;
@group(2) @binding(1) var atlas: texture_2d_array<f32>;

struct PersonOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
    @location(1) world: vec3<f32>,
    @location(2) @interpolate(flat) card: u32,
}

@vertex
fn vs_person(@builtin(vertex_index) vertex: u32, @builtin(instance_index) instance: u32)
    -> PersonOut {
    // Two triangles: (0,0) (1,0) (0,1) and (0,1) (1,0) (1,1), as `imposter.wgsl` draws them.
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0),
        vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 0.0), vec2<f32>(1.0, 1.0),
    );
    let uv = corners[vertex % 6u];
    let index = min(instance, MAX_CARDS - 1u);
    let card = lit.cards[index];
    let world = card.corner.xyz + uv.x * card.across.xyz + uv.y * card.down.xyz;
    var out: PersonOut;
    out.clip = frame.clip_from_world * vec4<f32>(world, 1.0);
    out.uv = uv;
    out.world = world;
    out.card = index;
    return out;
}

@fragment
fn fs_person(in: PersonOut) -> PhantomOut {
    let card = lit.cards[in.card];
    let size = vec2<i32>(textureDimensions(atlas));
    let texel = clamp(vec2<i32>(in.uv * vec2<f32>(size)), vec2<i32>(0), size - 1);
    if (textureLoad(atlas, texel, i32(card.corner.w), 0).r < 0.5) {
        discard;
    }
    // The card's front (right x up = down x across), turned toward the viewer.
    var n = normalize(cross(card.down.xyz, card.across.xyz));
    n = select(n, -n, dot(n, frame.camera_position.xyz - in.world) < 0.0);
    let direct = direct_irradiance_lifted(in.world, n, card.room.w);
    let real = max(card.room.rgb + direct.real_free, vec3<f32>(REAL_IRRADIANCE_FLOOR));
    return PhantomOut(vec4<f32>(PI / real, 2.0), vec4<f32>(direct.virtual_lit / PI, 1.0));
}
