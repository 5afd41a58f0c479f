// Mesh pass: draws the shared scene's meshes from one user's pose into a linear-light
// Rgba16Float target (rgb = outgoing radiance, a = coverage) and a reversed-Z depth buffer.
//
// Bind groups, by how often they change:
//   group 0: per user and frame (camera),
//   group 1: per scene (ambient and SH environment light, transfer vectors; the direct lights
//            and their shadow maps of `lights.wgsl`, appended),
//   group 2: per mesh (transform and material), selected with a dynamic offset.

struct Frame {
    // Clip-from-world: reversed-Z infinite-far pinhole projection times the view matrix,
    // composed in f64 on the CPU.
    clip_from_world: mat4x4<f32>,
    // Camera centre in world space (w unused); used to face normals toward the viewer.
    camera_position: vec4<f32>,
}

struct Lighting {
    // Ambient radiance arriving uniformly from every direction; a Lambertian surface reflects
    // albedo * ambient (irradiance pi * L over the hemisphere, times albedo / pi).
    ambient: vec4<f32>,
    // x: SH bands of the environment's irradiance E(n) (order + 1; 0 without one, or when
    // precomputed transfer lights the meshes instead). y: transfer coefficients per vertex in
    // `transfer` ((order + 1)^2; 0 without precomputed transfer).
    environment: vec4<u32>,
    // The environment's irradiance coefficients A_l L_lm in DESIGN's order (index l^2 + l + m),
    // each times the basis normalisation of its (l, |m|) (with the sqrt(2) of m != 0), so that
    // the shader's recurrence needs only the associated Legendre polynomials.
    sh: array<vec4<f32>, 25>,
    // The environment's radiance coefficients L_lm (DESIGN's order), for precomputed transfer.
    sh_radiance: array<vec4<f32>, 25>,
}

struct Mesh {
    world_from_model: mat4x4<f32>,
    // Inverse transpose of the upper 3x3 of world_from_model, so non-uniform scale keeps
    // normals perpendicular to their surfaces.
    normal_from_model: mat3x3<f32>,
    // Linear albedo (rgb); a: the mesh's object for per-object colour statistics (its index
    // + 1, or 0 past `color_transfer::MAX_OBJECTS`).
    albedo: vec4<f32>,
}

@group(0) @binding(0) var<uniform> frame: Frame;
@group(1) @binding(0) var<uniform> lighting: Lighting;
// Per vertex of the scene's vertex buffer, `lighting.environment.y` coefficients: the SH
// projection of the vertex's cosine-weighted visibility over pi (self-shadowed diffuse
// transfer, `sh::transfer`), computed when the scene loads.
@group(1) @binding(1) var<storage, read> transfer: array<f32>;
@group(2) @binding(0) var<uniform> mesh: Mesh;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
}

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world_position: vec3<f32>,
    @location(1) world_normal: vec3<f32>,
    // sum_i L_i T_i: the environment's light the vertex reflects per unit albedo, shadowed.
    @location(2) transferred: vec3<f32>,
}

const PI: f32 = 3.14159265358979;
// Largest finite f16: the target is Rgba16Float, and an overflow to infinity would poison the
// colour statistics that the composite pass will gather.
const HALF_MAX: f32 = 65504.0;

@vertex
fn vs_main(in: VertexIn, @builtin(vertex_index) vertex: u32) -> VertexOut {
    let world = mesh.world_from_model * vec4<f32>(in.position, 1.0);
    var out: VertexOut;
    out.clip = frame.clip_from_world * world;
    out.world_position = world.xyz;
    out.world_normal = mesh.normal_from_model * in.normal;
    // A frame's environment lighting with precomputed transfer: one dot product per vertex.
    let count = TRANSFER_COUNT;
    var transferred = vec3<f32>(0.0);
    for (var i = 0u; i < count; i++) {
        transferred += transfer[vertex * count + i] * lighting.sh_radiance[i].rgb;
    }
    out.transferred = transferred;
    return out;
}

// Normalises v, or returns zero for a zero-length vector (never NaN).
fn safe_normalize(v: vec3<f32>) -> vec3<f32> {
    let len2 = dot(v, v);
    return select(vec3<f32>(0.0), v * inverseSqrt(len2), len2 > 1e-30);
}

// SH bands of E(n) (`lighting.environment.x`) and transfer coefficients per vertex
// (`lighting.environment.y`), as pipeline constants: a CPU rasteriser pays for a loop's
// structure even when it runs no iteration, so a scene without environment light compiles
// none of it.
override SH_BANDS: u32 = 0u;
override TRANSFER_COUNT: u32 = 0u;

// E(n) = sum_lm E_lm Y_lm(n), the real SH basis by the same recurrence as `sh::basis`:
// (c, s) = (Re, Im) (x + i y)^m, P_m^m = (2m - 1)!!, P_{m+1}^m = z (2m + 1) P_m^m,
// P_l^m = ((2l - 1) z P_{l-1}^m - (l + m - 1) P_{l-2}^m) / (l - m). Equation 13 of Ramamoorthi
// and Hanrahan is this sum at order 2.
fn sh_irradiance(n: vec3<f32>) -> vec3<f32> {
    var e = vec3<f32>(0.0);
    var c = 1.0;
    var s = 0.0;
    var p_mm = 1.0;
    let bands = SH_BANDS;
    for (var m = 0u; m < bands; m++) {
        if (m > 0u) {
            let c_next = c * n.x - s * n.y;
            s = c * n.y + s * n.x;
            c = c_next;
            p_mm *= f32(2u * m - 1u);
        }
        var p_prev = 0.0;
        var p = p_mm;
        for (var l = m; l < bands; l++) {
            if (l == m + 1u) {
                p_prev = p;
                p = n.z * f32(2u * m + 1u) * p_mm;
            } else if (l > m + 1u) {
                let next = (f32(2u * l - 1u) * n.z * p - f32(l + m - 1u) * p_prev) / f32(l - m);
                p_prev = p;
                p = next;
            }
            let centre = l * l + l;
            if (m == 0u) {
                e += lighting.sh[centre].rgb * p;
            } else {
                e += lighting.sh[centre + m].rgb * (p * c) + lighting.sh[centre - m].rgb * (p * s);
            }
        }
    }
    return e;
}

// The outgoing radiance of a fragment (rgb; a = 1, full coverage).
fn shade(in: VertexOut) -> vec4<f32> {
    // Meshes come from user files with either winding, so lighting is two-sided: the normal
    // is turned toward the camera rather than trusted to face outward.
    var n = safe_normalize(in.world_normal);
    let to_camera = frame.camera_position.xyz - in.world_position;
    n = select(n, -n, dot(n, to_camera) < 0.0);

    let irradiance = direct_irradiance(in.world_position, n).lit;

    // Lambert: albedo / pi times the irradiance from the direct lights (shadowed) and from the
    // environment, plus albedo times ambient radiance.
    let albedo = mesh.albedo.rgb;
    let environment = max(sh_irradiance(n), vec3<f32>(0.0));
    let transferred = max(in.transferred, vec3<f32>(0.0));
    let radiance = albedo * ((irradiance + environment) / PI + lighting.ambient.rgb + transferred);
    return vec4<f32>(min(radiance, vec3<f32>(HALF_MAX)), 1.0);
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    return shade(in);
}

struct WithObject {
    @location(0) colour: vec4<f32>,
    // Which object the pixel shows, for per-object colour statistics (0 = cleared, none).
    @location(1) object: u32,
}

// The same, with the mesh's object written beside it (frames matched object by object).
@fragment
fn fs_objects(in: VertexOut) -> WithObject {
    return WithObject(shade(in), u32(mesh.albedo.a));
}
