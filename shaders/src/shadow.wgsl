// Shadow maps: the scene's meshes drawn depth only from a shadowed directional light, one
// layer of the shadow-map array per light. Orthographic, depth 0 (near the light) to 1; the
// pipeline's slope-scaled depth bias keeps lit surfaces from shadowing themselves.
//
// group 0: the layer's shadow-from-world matrix (dynamic offset per layer),
// group 1: the mesh pass's per-mesh transform (its group 2, same layout and dynamic offset).

struct Layer {
    shadow_from_world: mat4x4<f32>,
}

struct Mesh {
    world_from_model: mat4x4<f32>,
    normal_from_model: mat3x3<f32>,
    albedo: vec4<f32>,
}

@group(0) @binding(0) var<uniform> layer: Layer;
@group(1) @binding(0) var<uniform> mesh: Mesh;

@vertex
fn vs_main(@location(0) position: vec3<f32>) -> @builtin(position) vec4<f32> {
    return layer.shadow_from_world * (mesh.world_from_model * vec4<f32>(position, 1.0));
}
