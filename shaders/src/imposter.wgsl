// Imposters: every tracked person as an upright card in the shared world, turned toward the
// viewing camera, alpha-tested against their silhouette (one layer of the imposter atlas: 1 =
// the person, 0 = not). Drawn depth only, reversed Z like the mesh pass, into a per-user "real
// depth" target that the composite compares with the virtual scene's depth; a light's shadow
// pass can draw the same cards from the light's view.
//
// group 0: the viewer's camera (the mesh pass's frame uniforms and layout),
// group 1: the cards in view and the atlas.

struct Frame {
    clip_from_world: mat4x4<f32>,
    camera_position: vec4<f32>,
}

// One card: its top-left corner (as seen from its front) in world space, and the world
// vectors along its width (left to right) and down its height. w of `corner` is its atlas
// layer.
struct Card {
    corner: vec4<f32>,
    across: vec4<f32>,
    down: vec4<f32>,
}

// Must match `imposter_pass::MAX_CARDS`.
const MAX_CARDS: u32 = 16u;

struct Cards {
    cards: array<Card, MAX_CARDS>,
}

@group(0) @binding(0) var<uniform> frame: Frame;
@group(1) @binding(0) var<uniform> cards: Cards;
@group(1) @binding(1) var atlas: texture_2d_array<f32>;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    // Texture coordinates: u across, v down, in [0, 1].
    @location(0) uv: vec2<f32>,
    @location(1) @interpolate(flat) layer: u32,
}

@vertex
fn vs_main(@builtin(vertex_index) vertex: u32, @builtin(instance_index) instance: u32) -> VertexOut {
    // Two triangles: (0,0) (1,0) (0,1) and (0,1) (1,0) (1,1).
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0),
        vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 0.0), vec2<f32>(1.0, 1.0),
    );
    let uv = corners[vertex % 6u];
    let card = cards.cards[min(instance, MAX_CARDS - 1u)];
    let world = card.corner.xyz + uv.x * card.across.xyz + uv.y * card.down.xyz;
    var out: VertexOut;
    out.clip = frame.clip_from_world * vec4<f32>(world, 1.0);
    out.uv = uv;
    out.layer = u32(card.corner.w);
    return out;
}

@fragment
fn fs_main(in: VertexOut) {
    let size = vec2<i32>(textureDimensions(atlas));
    let texel = clamp(vec2<i32>(in.uv * vec2<f32>(size)), vec2<i32>(0), size - 1);
    if (textureLoad(atlas, texel, i32(in.layer), 0).r < 0.5) {
        discard;
    }
}
