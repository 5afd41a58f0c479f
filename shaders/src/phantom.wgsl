// Phantom shadows: proxy geometry of real surfaces (a table top, the floor), drawn in a user's
// view into a shadow target that the composite multiplies the video by. Per vertex, the shadow
// the virtual meshes cast in the environment light is the ratio of the light the point receives
// with them to the light it receives without them: sum_i L_i T_occluded_i / sum_i L_i T_free_i
// per colour channel, from transfer vectors computed when the scene loads; it is interpolated
// across the tessellated surface. rgb = that ratio (clamped to [0, 1]), a = 1 where a phantom
// is; the target is cleared to (1, 1, 1, 0).
//
// group 0: the viewer's camera (the mesh pass's frame uniforms and layout),
// group 1: the environment's radiance coefficients and both transfer sets.

struct Frame {
    clip_from_world: mat4x4<f32>,
    camera_position: vec4<f32>,
}

struct Shading {
    // x: coefficients per vertex.
    count: vec4<u32>,
    radiance: array<vec4<f32>, 25>,
}

@group(0) @binding(0) var<uniform> frame: Frame;
@group(1) @binding(0) var<uniform> shading: Shading;
@group(1) @binding(1) var<storage, read> occluded: array<f32>;
@group(1) @binding(2) var<storage, read> free: array<f32>;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) ratio: vec3<f32>,
}

@vertex
fn vs_main(@location(0) position: vec3<f32>, @builtin(vertex_index) vertex: u32) -> VertexOut {
    let count = shading.count.x;
    var with_meshes = vec3<f32>(0.0);
    var without = vec3<f32>(0.0);
    for (var i = 0u; i < count; i++) {
        let l = shading.radiance[i].rgb;
        with_meshes += occluded[vertex * count + i] * l;
        without += free[vertex * count + i] * l;
    }
    var out: VertexOut;
    out.clip = frame.clip_from_world * vec4<f32>(position, 1.0);
    // Where the environment gives (next to) no light, there is no shadow to see.
    out.ratio = select(vec3<f32>(1.0), clamp(with_meshes / without, vec3<f32>(0.0), vec3<f32>(1.0)),
        without > vec3<f32>(1e-6));
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    return vec4<f32>(in.ratio, 1.0);
}
