// The 360-degree surround: for each pixel of a pinhole view, the equirectangular map along
// the pixel's ray (`mrdome_model::surround::Surround::radiance`, its f64 twin), into the view's
// backdrop target, which the composite shows on the cloth and behind everything virtual (and a
// fisheye view's warp resamples from its faces').

struct Params {
    // The ray through pixel coordinates (u, v), centres at i + 0.5, before normalising:
    // base + u * per_u + v * per_v (`color_stats::pixel_rays`).
    base: vec4<f32>,
    per_u: vec4<f32>,
    per_v: vec4<f32>,
    // The camera's position, and the surround sphere's centre and radius (w; 0: infinitely
    // far, and the ray's direction is what it sees).
    origin: vec4<f32>,
    sphere: vec4<f32>,
    size: vec2<u32>,
    // sin and cos of the surround's heading about +y.
    heading: vec2<f32>,
    exposure: f32,
    _pad0: f32,
    _pad1: f32,
    _pad2: f32,
}

const PI: f32 = 3.14159265358979;
const TAU: f32 = 6.28318530717959;

@group(0) @binding(0) var<uniform> params: Params;
// Linear radiance, row 0 straight up, the centre along -z.
@group(0) @binding(1) var map: texture_2d<f32>;
// Bilinear, repeating around in u, clamped at the poles in v.
@group(0) @binding(2) var linear: sampler;
@group(0) @binding(3) var backdrop: texture_storage_2d<rgba16float, write>;

@compute @workgroup_size(8, 8, 1)
fn cs_main(@builtin(global_invocation_id) id: vec3<u32>) {
    if (id.x >= params.size.x || id.y >= params.size.y) {
        return;
    }
    let pixel = vec2<f32>(id.xy) + 0.5;
    let ray = normalize(params.base.xyz + pixel.x * params.per_u.xyz + pixel.y * params.per_v.xyz);
    // On a sphere: where the ray leaves it, seen from its centre (`Surround::seen_along`).
    let o = params.origin.xyz - params.sphere.xyz;
    let r = params.sphere.w;
    let b = dot(o, ray);
    let disc = b * b - (dot(o, o) - r * r);
    let t = -b + sqrt(max(disc, 0.0));
    let on_sphere = r > 0.0 && disc >= 0.0 && t > 0.0;
    let d = select(ray, o + t * ray, on_sphere);
    // Undo the heading: the map's -z is the world's turned by it.
    let s = params.heading.x;
    let c = params.heading.y;
    let x = d.x * c - d.z * s;
    let z = d.x * s + d.z * c;
    let len = length(vec3<f32>(x, d.y, z));
    let u = atan2(x, -z) / TAU + 0.5;
    let v = acos(clamp(d.y / len, -1.0, 1.0)) / PI;
    let radiance = textureSampleLevel(map, linear, vec2<f32>(u, v), 0.0).rgb * params.exposure;
    textureStore(backdrop, vec2<i32>(id.xy), vec4<f32>(radiance, 1.0));
}
