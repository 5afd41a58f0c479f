// Composite pass: blends the linear-light render over the user's camera frame and writes the
// finished frame as packed sRGB RGBA8, one invocation per pixel. With colour transfer on it
// first moves the render (or the video) in l-alpha-beta by the per-channel map that
// `color_reduce.wgsl` left in `transfer`.
//
// Buffers hold one pixel per u32, bytes R, G, B, A from the lowest address (little-endian),
// rows top to bottom with no padding, so the output can be mapped and handed to the JPEG
// encoder as is, with none of the 256-byte row alignment that texture copies need.

struct Params {
    // Frame width and height in pixels.
    size: vec2<u32>,
    // Bit 0: the mesh pass ran and `render` holds this frame's render.
    // Bit 1: `camera` holds a camera frame; otherwise `backdrop` stands in for every pixel.
    // Bit 2: the chroma key ran: byte 3 of each camera pixel is its matte.
    flags: u32,
    // Packed sRGB RGBA8 backdrop colour: the virtual world behind the meshes, shown on key
    // pixels and everywhere when there is no camera frame.
    backdrop: u32,
    // The region this dispatch covers: where the mesh pass may have drawn. Outside it the
    // renderer has already copied the video into `output`, byte for byte.
    region_origin: vec2<u32>,
    region_size: vec2<u32>,
    // Pixels per row of `camera` (the chroma key's output rows are padded to 64 pixels).
    camera_pitch: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

const FLAG_RENDER: u32 = 1u;
const FLAG_CAMERA: u32 = 2u;
// Set when the chroma key ran on this frame: byte 3 of each camera pixel is then its matte.
const FLAG_KEYED: u32 = 4u;
// Set when `real_depth` holds this frame's imposters (and `scene_depth` its meshes).
const FLAG_PEOPLE: u32 = 8u;
// Set when `shadow` holds this frame's phantom shadows (or its people's virtual light).
const FLAG_SHADOW: u32 = 16u;
// Set when `backdrop_map` holds this frame's surround (targets without one, such as a caller's
// preloaded render, show the flat backdrop even in a scene with a surround).
const FLAG_SURROUND: u32 = 32u;
// Set when `phantom_depth` holds this frame's phantoms (and `scene_depth` its meshes).
const FLAG_PHANTOM_DEPTH: u32 = 64u;

// Which colour transfer this pipeline applies: 0 none, 1 the render moves toward the video's
// statistics, 2 the video's real pixels move toward the render's. A pipeline constant, not a
// uniform: a CPU rasteriser runs both sides of an `if` (and one pass of any loop) under a mask
// whether or not a lane needs them, so only code compiled out costs nothing. Even then the
// transfer applies only where `transfer.counts.z` says the statistics allow it.
override TRANSFER: u32 = 0u;
// Whether the scene has phantom shadows to look up (again compiled out where it has none).
override PHANTOMS: bool = false;
// Whether the render is matched object by object: each pixel's object (`objects`) picks its
// own map where it has one (again compiled out where it is not).
override OBJECTS: bool = false;
// Whether the scene has a surround: the backdrop is then `backdrop_map`'s pixel, not the flat
// `params.backdrop` (compiled out where it has none).
override SURROUND: bool = false;
const MAX_OBJECTS: u32 = 8u;
const TRANSFER_RENDER: u32 = 1u;
const TRANSFER_VIDEO: u32 = 2u;

// Appended: lms_from_rgb, rgb_from_lms and lms_floor (`color_space.wgsl`), log2_positive and
// exp2_clamped (`fast_math.wgsl`).

// One object's map (`color_reduce.wgsl`): log_offset.w is 1 where it applies.
struct ObjectMap {
    log_matrix: mat3x3<f32>,
    log_offset: vec4<f32>,
    _statistics: array<vec4<f32>, 2>,
}

// Written by `color_reduce.wgsl`; only the fields the composite uses are named.
struct Transfer {
    counts: vec4<u32>,
    _statistics: array<vec4<f32>, 10>,
    // The transfer as an affine map of log2 LMS: log_matrix * log2 LMS + log_offset.
    log_matrix: mat3x3<f32>,
    log_offset: vec4<f32>,
    _region: array<vec4<u32>, 3>,
    objects: array<ObjectMap, MAX_OBJECTS>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> camera: array<u32>;
// Rgba16Float: rgb = linear radiance (straight, not premultiplied), a = coverage in [0, 1].
@group(0) @binding(2) var render: texture_2d<f32>;
@group(0) @binding(3) var<storage, read_write> output: array<u32>;
// srgb_to_linear[i / 4][i % 4] is the exact IEC 61966-2-1 decode of the 8-bit code i, computed
// in f64 on the CPU: exact, and cheaper than three pow() calls per pixel. A uniform, not a
// storage buffer: CPU rasterisers (lavapipe) gather from uniforms in SIMD but load storage
// buffers one lane at a time.
@group(0) @binding(4) var<uniform> srgb_to_linear: array<vec4<f32>, 64>;
// Written as storage by `color_reduce.wgsl`, read here as a uniform for the reason above.
@group(0) @binding(5) var<uniform> transfer: Transfer;
// Reversed-Z depth (1 near, 0 far or nothing) of the meshes, of the nearest imposter card and of
// the nearest phantom: a real pixel behind a virtual surface shows the surface.
@group(0) @binding(6) var scene_depth: texture_depth_2d;
@group(0) @binding(7) var real_depth: texture_depth_2d;
// Phantoms: rgb = the fraction of the room's real light the virtual meshes leave a real
// surface, a = 1 where a phantom is; and the light the virtual lights add to it (linear). The
// video becomes `video * shadow + light` there (`phantom.wgsl`). Where a person's card is,
// a = 2: rgb is then the albedo per unit of video, and the video becomes
// `video + min(video * shadow, 1) * light` (`imposter::relit_person`).
@group(0) @binding(8) var shadow: texture_2d<f32>;
@group(0) @binding(9) var phantom_light: texture_2d<f32>;
// Which object each render pixel shows (0: none), when the render is matched object by object.
@group(0) @binding(10) var objects: texture_2d<u32>;
// What the view shows behind everything virtual (linear rgb), where the scene has a surround.
@group(0) @binding(11) var backdrop_map: texture_2d<f32>;
@group(0) @binding(12) var phantom_depth: texture_depth_2d;

// Exact IEC 61966-2-1 encode of a linear value already clamped to [0, 1].
fn linear_to_srgb(c: vec3<f32>) -> vec3<f32> {
    let low = c * 12.92;
    let high = 1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(high, low, c <= vec3<f32>(0.0031308));
}

// This frame's transfer as the composite applies it, copied from `transfer` by each invocation
// before any branch: a CPU rasteriser (lavapipe) loads a uniform once per SIMD chunk only
// where it knows the chunk's first lane is active, and lane by lane, as a gather, anywhere
// else (inside the loops below, for every pixel).
struct LogMap {
    // log2 LMS' = matrix * log2 LMS + offset.
    matrix: mat3x3<f32>,
    offset: vec3<f32>,
    // Whether the statistics allow a transfer at all (both images had samples).
    on: bool,
}
var<private> map: LogMap;

// Reinhard's transfer of one linear colour, clamped to [0, 1]: to log2 LMS (floored at 1e-6),
// the per-frame affine map that moves l-alpha-beta to x' = mu_t + (x - mu_s) * scale, and back.
fn transfer_colour(rgb: vec3<f32>) -> vec3<f32> {
    return transfer_with(rgb, map.matrix, map.offset);
}

fn transfer_with(rgb: vec3<f32>, matrix: mat3x3<f32>, offset: vec3<f32>) -> vec3<f32> {
    let lms = max(lms_from_rgb() * rgb, vec3<f32>(lms_floor));
    let moved = matrix * log2_positive(lms) + offset;
    let back = rgb_from_lms() * exp2_clamped(moved);
    return clamp(back, vec3<f32>(0.0), vec3<f32>(1.0));
}

// The map of the object at `pixel`, its `log_offset.w` 0 where it has none (no object, an
// object without samples, or a pipeline that does not match objects: compiled out there).
fn object_map(pixel: vec2<u32>) -> ObjectMap {
    let id = select(0u, textureLoad(objects, vec2<i32>(pixel), 0).r, OBJECTS);
    let known = OBJECTS && id >= 1u && id <= MAX_OBJECTS;
    var o = transfer.objects[clamp(id, 1u, MAX_OBJECTS) - 1u];
    o.log_offset.w = select(0.0, o.log_offset.w, known);
    return o;
}

fn select_matrix(a: mat3x3<f32>, b: mat3x3<f32>, take_b: bool) -> mat3x3<f32> {
    return mat3x3<f32>(select(a[0], b[0], take_b), select(a[1], b[1], take_b),
        select(a[2], b[2], take_b));
}

// `pixel` where a texture holds this frame's values (`on`), else texel 0: a 1x1 stand-in may be
// bound in its place.
fn texel_if(pixel: vec2<u32>, on: bool) -> vec2<i32> {
    return vec2<i32>(select(vec2<u32>(0u), pixel, on));
}

fn decode_code(code: u32) -> f32 {
    return srgb_to_linear[code >> 2u][code & 3u];
}

fn decode_video(packed: u32) -> vec3<f32> {
    return vec3<f32>(
        decode_code(packed & 0xffu),
        decode_code((packed >> 8u) & 0xffu),
        decode_code((packed >> 16u) & 0xffu),
    );
}

// Pixels of a row per invocation; must match `composite::PIXELS_PER_INVOCATION`.
const PIXELS_PER_INVOCATION: u32 = 4u;

@compute @workgroup_size(16, 16, 1)
fn cs_main(@builtin(global_invocation_id) id: vec3<u32>) {
    map = LogMap(transfer.log_matrix, transfer.log_offset.xyz,
        TRANSFER != 0u && transfer.counts.z != 0u);
    // The dispatch is rounded up to whole workgroups; invocations past the edge of the
    // region (641x359, 1x1 frames) do nothing.
    let x0 = id.x * PIXELS_PER_INVOCATION;
    if (x0 >= params.region_size.x || id.y >= params.region_size.y) {
        return;
    }
    let n = min(PIXELS_PER_INVOCATION, params.region_size.x - x0);
    for (var k = 0u; k < n; k++) {
        let pixel = params.region_origin + vec2<u32>(x0 + k, id.y);
        if (pixel.x < params.size.x && pixel.y < params.size.y) {
            output[pixel.y * params.size.x + pixel.x] = composite_at(pixel);
        }
    }
}

// The finished word of one pixel.
fn composite_at(pixel: vec2<u32>) -> u32 {
    let has_camera = (params.flags & FLAG_CAMERA) != 0u;
    let video_packed = select(
        params.backdrop,
        camera[pixel.y * params.camera_pitch + pixel.x],
        has_camera,
    );
    // Byte 3 of a keyed camera pixel is its matte: 255 = real, 0 = the user's key colour.
    // A keyed frame is three layers: real things in front (weight `matte`), then the render,
    // then the scene's backdrop on the cloth. An unkeyed frame is the render over the video
    // (nothing is known to be in front); without a camera frame, the render over the backdrop.
    let keyed = has_camera && (params.flags & FLAG_KEYED) != 0u;
    let matte_code = select(0u, video_packed >> 24u, keyed);
    let matte = f32(matte_code) / 255.0;

    var render_px = vec4<f32>(0.0);
    if ((params.flags & FLAG_RENDER) != 0u) {
        render_px = textureLoad(render, vec2<i32>(pixel), 0);
    }
    let coverage = clamp(render_px.a, 0.0, 1.0);
    let transfer_on = map.on;
    // The video's real pixels: all of an unkeyed frame, matte >= 0.5 in a keyed one.
    let adjust_video = TRANSFER == TRANSFER_VIDEO && transfer_on && has_camera
        && (!keyed || matte >= 0.5);
    // Nothing rendered here and the matte hard: real pixels come back byte for byte (no
    // decode/encode round trip), cloth pixels are the backdrop. Only the rest (covered
    // pixels, the soft edges of the matte, video moved by the transfer) are blended, inside a
    // loop that runs once or not at all: a CPU rasteriser skips a loop that no lane of a SIMD
    // chunk enters, where it would run both sides of an `if` (or the code after a `return`)
    // under a mask. Most of a keyed frame is hard matte with nothing rendered over it.
    let cloth = keyed && matte_code == 0u;
    let shadowed = PHANTOMS && has_camera && (params.flags & FLAG_SHADOW) != 0u;
    // Compiled out (a loop of no iterations) in scenes without phantoms.
    var shadow_px = vec4<f32>(1.0, 1.0, 1.0, 0.0);
    var light_px = vec4<f32>(0.0);
    // The loop runs only in frames that drew phantoms or lit people (a flag of the whole
    // dispatch), so a keyed frame without them loads nothing.
    for (var once = 0u; once < select(0u, 1u, shadowed); once++) {
        shadow_px = textureLoad(shadow, vec2<i32>(pixel), 0);
        light_px = textureLoad(phantom_light, vec2<i32>(pixel), 0);
    }
    let in_shadow = shadowed && shadow_px.a > 0.0 && !cloth;
    // With a surround, the backdrop differs from pixel to pixel: wherever it shows (the
    // cloth, or everything without a camera frame) the pixel is encoded, never plain.
    let surround_on = SURROUND && (params.flags & FLAG_SURROUND) != 0u;
    let surround_shows = surround_on && (!has_camera || (keyed && matte_code != 255u));
    let plain = !(coverage > 0.0) && !adjust_video && !in_shadow && !surround_shows
        && (!keyed || matte_code == 255u || cloth);
    var result = select(video_packed, params.backdrop, cloth);
    for (var blend = 0u; blend < select(1u, 0u, plain); blend++) {
        // What lies behind everything virtual: the surround here, or the flat backdrop.
        let flat = decode_video(params.backdrop);
        var backdrop = flat;
        for (var once = 0u; once < select(0u, 1u, surround_on); once++) {
            backdrop = textureLoad(backdrop_map, vec2<i32>(pixel), 0).rgb;
        }
        // A phantom's shadow darkens the real surface the video shows (the real light the
        // virtual meshes take away from it); the virtual lights add theirs.
        let camera_video = decode_video(video_packed);
        let raw_video = select(camera_video, backdrop, surround_on && !has_camera);
        // A person's pixel: their albedo from the video, times the virtual light on them.
        let person = shadow_px.a > 1.5;
        let ratio = select(clamp(shadow_px.rgb, vec3<f32>(0.0), vec3<f32>(1.0)), vec3<f32>(1.0),
            person);
        let albedo = select(vec3<f32>(1.0), min(raw_video * max(shadow_px.rgb, vec3<f32>(0.0)),
            vec3<f32>(1.0)), person);
        let decoded = raw_video * select(vec3<f32>(1.0), ratio, in_shadow)
            + select(vec3<f32>(0.0), albedo * max(light_px.rgb, vec3<f32>(0.0)), in_shadow);
        // `select`s, not `if`s, around the transfer: lavapipe (Mesa 22.3) crashes compiling
        // the `if` form of this shader, and a masked `if` would cost the same there anyway.
        let video = select(decoded, transfer_colour(decoded), adjust_video);
        let adjust_render = TRANSFER == TRANSFER_RENDER && transfer_on && coverage > 0.0;
        // The pixel's object's own map where it has one, else the whole render's.
        let own = object_map(pixel);
        let matrix = select_matrix(map.matrix, own.log_matrix, own.log_offset.w > 0.5);
        let offset = select(map.offset, own.log_offset.xyz, own.log_offset.w > 0.5);
        // The unclamped render goes in: its statistics were taken before any clamp.
        let rendered = select(
            clamp(render_px.rgb, vec3<f32>(0.0), vec3<f32>(1.0)),
            transfer_with(render_px.rgb, matrix, offset),
            adjust_render,
        );
        // What lies behind the render: the backdrop on the cloth of a keyed frame, else the
        // video (or, with no camera frame, the backdrop it stands in for).
        let behind = select(video, backdrop, keyed);
        let world = coverage * rendered + (1.0 - coverage) * behind;
        // Real things are in front of virtual ones, except where an imposter or a phantom gives
        // the real thing a depth and a virtual surface is nearer: there the render covers the
        // video too.
        let people = keyed && (params.flags & FLAG_PEOPLE) != 0u;
        let phantom_deep = keyed && (params.flags & FLAG_PHANTOM_DEPTH) != 0u;
        let card = max(select(0.0, textureLoad(real_depth, texel_if(pixel, people), 0), people),
            select(0.0, textureLoad(phantom_depth, texel_if(pixel, phantom_deep), 0),
                phantom_deep));
        let virtual_in_front = card > 0.0
            && textureLoad(scene_depth, texel_if(pixel, people || phantom_deep), 0) > card;
        let real_layer = matte * video + (1.0 - matte) * backdrop;
        let rgb = clamp(
            select(matte * video + (1.0 - matte) * world,
                coverage * rendered + (1.0 - coverage) * real_layer, virtual_in_front),
            vec3<f32>(0.0), vec3<f32>(1.0));
        // A keyed frame is opaque (its byte 3 was the matte); an unkeyed one keeps the video's
        // alpha where the render does not cover it.
        let video_alpha = f32(video_packed >> 24u) / 255.0;
        let alpha = select(coverage + (1.0 - coverage) * video_alpha, 1.0, keyed);
        // pack4x8unorm rounds to nearest: floor(0.5 + 255 * clamp(x, 0, 1)).
        result = pack4x8unorm(vec4<f32>(linear_to_srgb(rgb), alpha));
    }
    return result;
}
