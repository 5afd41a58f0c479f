// Fisheye warp: resamples the cube faces drawn around a fisheye camera into the camera's own
// render, phantom-shadow and phantom-light targets, one invocation per pixel, through a table
// of taps computed in f64 from the lens (`render/src/fisheye.rs`). The composite and the
// colour statistics then read those targets as they read a pinhole frame's.

struct Params {
    // The camera frame's width and height in pixels.
    size: vec2<u32>,
    // Side of each face's target, border included.
    face: u32,
    // Bit i: face slot i was drawn this frame (a face with no mesh in view is not, and its
    // layer holds an older frame).
    drawn: u32,
}

const NO_FACE: u32 = 0xffffffffu;
// Sub-pixel steps of a tap's coordinates (`fisheye::TAP_STEPS`).
const TAP_STEPS: f32 = 16.0;

// Whether the scene has phantoms, whose shadow and light are resampled too.
override PHANTOMS: bool = false;
// Whether the scene has a surround, whose backdrop is resampled too (from every face, drawn or
// not: each face draws the surround whatever meshes it sees).
override SURROUND: bool = false;

@group(0) @binding(0) var<uniform> params: Params;
// Per pixel: the face slot (NO_FACE outside the image circle) and its coordinates on that
// face's target, u | v << 16 in sixteenths of a pixel, pixel centres at i + 0.5.
@group(0) @binding(1) var<storage, read> taps: array<vec2<u32>>;
// The faces' renders (rgb straight linear radiance, a coverage), shadows and lights, one layer
// per slot.
@group(0) @binding(2) var faces: texture_2d_array<f32>;
@group(0) @binding(3) var face_shadows: texture_2d_array<f32>;
@group(0) @binding(4) var face_lights: texture_2d_array<f32>;
@group(0) @binding(5) var render: texture_storage_2d<rgba16float, write>;
@group(0) @binding(6) var shadow: texture_storage_2d<rgba16float, write>;
@group(0) @binding(7) var light: texture_storage_2d<rgba16float, write>;
@group(0) @binding(8) var face_backdrops: texture_2d_array<f32>;
@group(0) @binding(9) var backdrop: texture_storage_2d<rgba16float, write>;

@compute @workgroup_size(8, 8, 1)
fn cs_main(@builtin(global_invocation_id) id: vec3<u32>) {
    if (id.x >= params.size.x || id.y >= params.size.y) {
        return;
    }
    let tap = taps[id.y * params.size.x + id.x];
    let slot = tap.x;
    // Nothing seen: no render, and a phantom target's "no phantom, no shadow" and no light.
    var colour = vec4<f32>(0.0);
    var shadow_px = vec4<f32>(1.0, 1.0, 1.0, 0.0);
    var light_px = vec4<f32>(0.0);
    var backdrop_px = vec4<f32>(0.0, 0.0, 0.0, 1.0);
    // Bilinear, as `fisheye::sample_render` takes it: the four texels about the point,
    // indices clamped to the face's target.
    let uv = vec2<f32>(f32(tap.y & 0xffffu), f32(tap.y >> 16u)) / TAP_STEPS - 0.5;
    let base = floor(uv);
    let f = uv - base;
    let hi = i32(params.face) - 1;
    let x0 = clamp(i32(base.x), 0, hi);
    let x1 = clamp(i32(base.x) + 1, 0, hi);
    let y0 = clamp(i32(base.y), 0, hi);
    let y1 = clamp(i32(base.y) + 1, 0, hi);
    let layer = i32(min(slot, 5u));
    let w = vec4<f32>((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y,
        f.x * f.y);
    if (SURROUND && slot != NO_FACE) {
        backdrop_px = w.x * textureLoad(face_backdrops, vec2<i32>(x0, y0), layer, 0)
            + w.y * textureLoad(face_backdrops, vec2<i32>(x1, y0), layer, 0)
            + w.z * textureLoad(face_backdrops, vec2<i32>(x0, y1), layer, 0)
            + w.w * textureLoad(face_backdrops, vec2<i32>(x1, y1), layer, 0);
    }
    if (slot != NO_FACE && ((params.drawn >> min(slot, 31u)) & 1u) != 0u) {
        let c00 = textureLoad(faces, vec2<i32>(x0, y0), layer, 0);
        let c10 = textureLoad(faces, vec2<i32>(x1, y0), layer, 0);
        let c01 = textureLoad(faces, vec2<i32>(x0, y1), layer, 0);
        let c11 = textureLoad(faces, vec2<i32>(x1, y1), layer, 0);
        // Premultiplied, so an edge's colour is the covered texels', not darkened toward the
        // empty ones; straight again after.
        let sum = w.x * vec4<f32>(c00.rgb * c00.a, c00.a) + w.y * vec4<f32>(c10.rgb * c10.a, c10.a)
            + w.z * vec4<f32>(c01.rgb * c01.a, c01.a) + w.w * vec4<f32>(c11.rgb * c11.a, c11.a);
        colour = select(vec4<f32>(0.0), vec4<f32>(sum.rgb / max(sum.a, 1e-30), sum.a),
            sum.a > 0.0);
        if (PHANTOMS) {
            shadow_px = w.x * textureLoad(face_shadows, vec2<i32>(x0, y0), layer, 0)
                + w.y * textureLoad(face_shadows, vec2<i32>(x1, y0), layer, 0)
                + w.z * textureLoad(face_shadows, vec2<i32>(x0, y1), layer, 0)
                + w.w * textureLoad(face_shadows, vec2<i32>(x1, y1), layer, 0);
            light_px = w.x * textureLoad(face_lights, vec2<i32>(x0, y0), layer, 0)
                + w.y * textureLoad(face_lights, vec2<i32>(x1, y0), layer, 0)
                + w.z * textureLoad(face_lights, vec2<i32>(x0, y1), layer, 0)
                + w.w * textureLoad(face_lights, vec2<i32>(x1, y1), layer, 0);
        }
    }
    textureStore(render, vec2<i32>(id.xy), colour);
    if (PHANTOMS) {
        textureStore(shadow, vec2<i32>(id.xy), shadow_px);
        textureStore(light, vec2<i32>(id.xy), light_px);
    }
    if (SURROUND) {
        textureStore(backdrop, vec2<i32>(id.xy), backdrop_px);
    }
}
