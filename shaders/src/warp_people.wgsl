// People in a fisheye camera's frame: the two depths the composite compares where a real
// person may stand behind a virtual surface, made through the lens. Two full-frame,
// depth-only draws over the camera's own targets, one invocation per pixel, through the same
// taps as the warp (`warp.wgsl`):
// - `fs_meshes` writes the meshes' depth into the view's scene depth: the depth of the face
//   texel nearest the pixel's tap, made a distance along the face pixel's ray;
// - `fs_cards` writes the nearest of the people's cards along the pixel's ray (the card
//   alpha-tested against its atlas layer, as `imposter.wgsl` tests it) into its real depth.
// Both are written as NEAR / distance, the reversed Z of a pinhole with its near plane at NEAR,
// so that the composite's "the meshes' depth is greater than the card's" means "the virtual
// surface is nearer along this pixel's ray"; 0 is nothing.

// One face's rays: through pixel coordinates (u, v) of its target, `base + u per_u + v per_v`
// in the world (not normalised; -1 along the face's axis, so its length over the face depth's
// distance along the axis is the distance along the ray).
struct FaceRays {
    base: vec4<f32>,
    per_u: vec4<f32>,
    per_v: vec4<f32>,
}

// One card, as `imposter.wgsl` has it: top-left corner (w: atlas layer), across and down.
struct Card {
    corner: vec4<f32>,
    across: vec4<f32>,
    down: vec4<f32>,
}

// Must match `imposter_pass::MAX_CARDS` and `fisheye`'s six faces at most.
const MAX_CARDS: u32 = 16u;
const MAX_FACES: u32 = 6u;

struct Params {
    // The camera frame's width and height in pixels.
    size: vec2<u32>,
    // Side of each face's target, border included.
    face: u32,
    // Bit i: face slot i was drawn this frame.
    drawn: u32,
    // Cards in `cards`.
    card_count: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    // The camera's position in the world.
    origin: vec4<f32>,
    faces: array<FaceRays, MAX_FACES>,
    cards: array<Card, MAX_CARDS>,
}

const NO_FACE: u32 = 0xffffffffu;
// Sub-pixel steps of a tap's coordinates (`fisheye::TAP_STEPS`).
const TAP_STEPS: f32 = 16.0;
// The near plane the depths are written for (`projection::NEAR_PLANE_M`).
const NEAR: f32 = 0.01;

@group(0) @binding(0) var<uniform> params: Params;
// Per pixel: the face slot (NO_FACE outside the image circle) and its coordinates on that
// face's target, u | v << 16 in sixteenths of a pixel.
@group(0) @binding(1) var<storage, read> taps: array<vec2<u32>>;
// The faces' mesh depths (reversed Z), one layer per slot.
@group(0) @binding(2) var face_depths: texture_depth_2d_array;
// The imposter atlas: 1 = the person, 0 = not.
@group(0) @binding(3) var atlas: texture_2d_array<f32>;

@vertex
fn vs_main(@builtin(vertex_index) vertex: u32) -> @builtin(position) vec4<f32> {
    // One triangle over the whole frame.
    let xy = vec2<f32>(f32((vertex << 1u) & 2u), f32(vertex & 2u));
    return vec4<f32>(xy * 2.0 - 1.0, 0.0, 1.0);
}

// The pixel's tap: its face slot (NO_FACE where the pixel sees nothing), the tap's
// coordinates on the face, and whether the face was drawn this frame.
struct Tap {
    slot: u32,
    uv: vec2<f32>,
    drawn: bool,
}

fn tap_at(position: vec4<f32>) -> Tap {
    let pixel = min(vec2<u32>(position.xy), params.size - 1u);
    let tap = taps[pixel.y * params.size.x + pixel.x];
    let uv = vec2<f32>(f32(tap.y & 0xffffu), f32(tap.y >> 16u)) / TAP_STEPS;
    let drawn = tap.x != NO_FACE && ((params.drawn >> min(tap.x, 31u)) & 1u) != 0u;
    return Tap(tap.x, uv, drawn);
}

fn ray(tap: Tap) -> vec3<f32> {
    let face = params.faces[min(tap.slot, MAX_FACES - 1u)];
    return face.base.xyz + tap.uv.x * face.per_u.xyz + tap.uv.y * face.per_v.xyz;
}

@fragment
fn fs_meshes(@builtin(position) position: vec4<f32>) -> @builtin(frag_depth) f32 {
    let tap = tap_at(position);
    // No face drawn there: no mesh in view.
    if (!tap.drawn) {
        return 0.0;
    }
    let hi = i32(params.face) - 1;
    let texel = clamp(vec2<i32>(floor(tap.uv)), vec2<i32>(0), vec2<i32>(hi));
    // NEAR / z along the face's axis; the ray is z long per unit of z.
    let depth = textureLoad(face_depths, texel, i32(tap.slot), 0);
    return depth / length(ray(tap));
}

@fragment
fn fs_cards(@builtin(position) position: vec4<f32>) -> @builtin(frag_depth) f32 {
    let tap = tap_at(position);
    if (tap.slot == NO_FACE) {
        discard;
    }
    let dir = ray(tap);
    let origin = params.origin.xyz;
    let dims = vec2<i32>(textureDimensions(atlas));
    // Nearest hit, in units of `dir`'s length.
    var nearest = 3.0e38;
    for (var i = 0u; i < min(params.card_count, MAX_CARDS); i++) {
        let card = params.cards[i];
        let across = card.across.xyz;
        let down = card.down.xyz;
        let normal = cross(across, down);
        // Parallel rays give an infinite or NaN t, which fails every test below.
        let t = dot(normal, card.corner.xyz - origin) / dot(normal, dir);
        let offset = origin + t * dir - card.corner.xyz;
        let uv = vec2<f32>(dot(offset, across) / dot(across, across),
            dot(offset, down) / dot(down, down));
        let on_card = t > 0.0 && all(uv >= vec2<f32>(0.0)) && all(uv <= vec2<f32>(1.0));
        let texel = clamp(vec2<i32>(uv * vec2<f32>(dims)), vec2<i32>(0), dims - 1);
        let person = textureLoad(atlas, texel, i32(card.corner.w), 0).r >= 0.5;
        nearest = select(nearest, t, on_card && person && t < nearest);
    }
    if (nearest >= 3.0e38) {
        discard;
    }
    return NEAR / (nearest * length(dir));
}
