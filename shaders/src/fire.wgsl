// Fire: the particles of `fire.rs` drawn as flame sprites into the mesh pass's colour target,
// after the meshes: upright cards turned toward the viewer (flames rise; they do not tilt with
// the camera), a soft round falloff, additive blending (overlapping flames add their light),
// depth-tested against the meshes (a box in front hides the flames behind it) without writing
// depth. rgb += emission * falloff, a += falloff: where the flames are dense they cover the
// video (the composite blends by a), at their edges it shows through.
//
// group 0: the viewer's camera (the mesh pass's frame uniforms and layout).
// Per instance: position and half-size (xyz, w), emission (rgb).

struct Frame {
    clip_from_world: mat4x4<f32>,
    camera_position: vec4<f32>,
}

@group(0) @binding(0) var<uniform> frame: Frame;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
    @location(1) emission: vec3<f32>,
}

// Flames are taller than wide.
const ASPECT: f32 = 1.6;

@vertex
fn vs_main(
    @builtin(vertex_index) vertex: u32,
    @location(0) centre: vec4<f32>,
    @location(1) emission: vec4<f32>,
) -> VertexOut {
    // Two triangles: corners (-1, -1), (1, -1), (1, 1), (-1, -1), (1, 1), (-1, 1).
    let corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let c = corners[vertex % 6u];
    let to_camera = frame.camera_position.xyz - centre.xyz;
    let flat_to_camera = vec3<f32>(to_camera.x, 0.0, to_camera.z);
    let len = length(flat_to_camera);
    let right = select(vec3<f32>(1.0, 0.0, 0.0),
        normalize(cross(vec3<f32>(0.0, 1.0, 0.0), flat_to_camera)), len > 1e-6);
    let world = centre.xyz + right * (c.x * centre.w) + vec3<f32>(0.0, c.y * centre.w * ASPECT, 0.0);
    var out: VertexOut;
    out.clip = frame.clip_from_world * vec4<f32>(world, 1.0);
    out.uv = c;
    out.emission = emission.rgb;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let r2 = dot(in.uv, in.uv);
    let falloff = max(1.0 - r2, 0.0);
    let f = falloff * falloff;
    return vec4<f32>(in.emission * f, f);
}
