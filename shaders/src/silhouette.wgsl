// Silhouette capture, the f32 twin of `imposter::silhouette_reference`: for each card this
// camera sees best, each texel centre of the card is projected into this camera and the
// keyed frame's matte (byte 3 of `keyed`, 255 = real) is sampled bilinearly there, pixel
// centres at +0.5, neighbours past the image edge repeating the edge pixel; points outside the
// image, behind a pinhole camera or outside a fisheye's field of view give 0. The result goes
// to the card's layer of the atlas.
//
// A fisheye camera projects as `FisheyeCamera::project` does: θ off the optical axis becomes
// θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸) (k = 0 for an equidistant lens), at
// (cx + fx θ_d x / ρ, cy - fy θ_d y / ρ).

struct Card {
    // Top-left corner (w: the atlas layer), and the world vectors across and down the card.
    corner: vec4<f32>,
    across: vec4<f32>,
    down: vec4<f32>,
}

// Must match `imposter_pass::MAX_CAPTURES`.
const MAX_CAPTURES: u32 = 8u;

struct Params {
    // Rows of the camera-from-world rotation; w: the matching translation component.
    camera_x: vec4<f32>,
    camera_y: vec4<f32>,
    camera_z: vec4<f32>,
    // fx, fy, cx, cy in pixels of the frame.
    intrinsics: vec4<f32>,
    // y: the largest θ a fisheye lens images, radians (`cs_capture_lens`).
    lens: vec4<f32>,
    // k1..k4 of a fisheye lens.
    k: vec4<f32>,
    size: vec2<u32>,
    // Pixels per row of `keyed`.
    pitch: u32,
    count: u32,
    cards: array<Card, MAX_CAPTURES>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> keyed: array<u32>;
@group(0) @binding(2) var atlas: texture_storage_2d_array<r32float, write>;

fn matte_at(x: i32, y: i32) -> f32 {
    let cx = u32(clamp(x, 0, i32(params.size.x) - 1));
    let cy = u32(clamp(y, 0, i32(params.size.y) - 1));
    return f32(keyed[cy * params.pitch + cx] >> 24u) / 255.0;
}

// The matte at pixel position (px, py), bilinear between the four nearest pixel centres; 0
// outside the image.
fn matte_bilinear(px: f32, py: f32) -> f32 {
    let w = f32(params.size.x);
    let h = f32(params.size.y);
    if (!(px >= 0.0 && px < w && py >= 0.0 && py < h)) {
        return 0.0;
    }
    let sx = px - 0.5;
    let sy = py - 0.5;
    let x0 = i32(floor(sx));
    let y0 = i32(floor(sy));
    let fx = sx - floor(sx);
    let fy = sy - floor(sy);
    let top = mix(matte_at(x0, y0), matte_at(x0 + 1, y0), fx);
    let bottom = mix(matte_at(x0, y0 + 1), matte_at(x0 + 1, y0 + 1), fx);
    return mix(top, bottom, fy);
}

// Invocation `id`'s card texel in this camera's frame, or `false` past the atlas or the cards.
struct Texel {
    inside: bool,
    // The texel's card point in camera coordinates.
    camera: vec3<f32>,
    layer: i32,
}

fn texel_of(id: vec3<u32>) -> Texel {
    let dims = textureDimensions(atlas);
    if (id.x >= dims.x || id.y >= dims.y || id.z >= params.count) {
        return Texel(false, vec3<f32>(0.0), 0);
    }
    let card = params.cards[id.z];
    let uv = (vec2<f32>(id.xy) + 0.5) / vec2<f32>(dims);
    let world = vec4<f32>(card.corner.xyz + uv.x * card.across.xyz + uv.y * card.down.xyz, 1.0);
    let c = vec3<f32>(dot(params.camera_x, world), dot(params.camera_y, world),
        dot(params.camera_z, world));
    return Texel(true, c, i32(card.corner.w));
}

// Through a pinhole. Two entry points rather than a branch: each pipeline compiles only its
// own projection, as the colour statistics compile theirs apart for lavapipe's sake
// (`color_stats.wgsl`'s `LENS`).
@compute @workgroup_size(8, 8, 1)
fn cs_capture(@builtin(global_invocation_id) id: vec3<u32>) {
    let texel = texel_of(id);
    if (!texel.inside) {
        return;
    }
    let c = texel.camera;
    let k = params.intrinsics;
    var value = 0.0;
    if (c.z < 0.0) {
        value = matte_bilinear(k.z + k.x * c.x / -c.z, k.w - k.y * c.y / -c.z);
    }
    textureStore(atlas, vec2<i32>(id.xy), texel.layer, vec4<f32>(value, 0.0, 0.0, 1.0));
}

// Through a fisheye lens.
@compute @workgroup_size(8, 8, 1)
fn cs_capture_lens(@builtin(global_invocation_id) id: vec3<u32>) {
    let texel = texel_of(id);
    if (!texel.inside) {
        return;
    }
    let c = texel.camera;
    let k = params.intrinsics;
    let rho = length(c.xy);
    let theta = atan2(rho, -c.z);
    let t2 = theta * theta;
    let d = params.k;
    let theta_d = theta * (1.0 + t2 * (d.x + t2 * (d.y + t2 * (d.z + t2 * d.w))));
    // On the axis, the principal point.
    let s = select(0.0, theta_d / rho, rho > 0.0);
    var value = 0.0;
    if (theta <= params.lens.y) {
        value = matte_bilinear(k.z + k.x * s * c.x, k.w - k.y * s * c.y);
    }
    textureStore(atlas, vec2<i32>(id.xy), texel.layer, vec4<f32>(value, 0.0, 0.0, 1.0));
}
