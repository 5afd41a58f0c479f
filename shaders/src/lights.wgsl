
// Direct light: the scene's point and directional lights (its own light, and the environment's
// brightest regions as median-cut directional lights), with shadow maps. Appended to the
// shaders that light surfaces (`mrdome_shaders::LIGHTS`): the mesh pass and the phantoms.
//
// Every light is a homogeneous vector: w = 0 gives the unit direction toward a directional
// light, w = 1 a point light's position, so the surface-to-light vector is
// xyz - world * w for both with no branch. A point light's radiance is its radiant intensity
// (W/sr), falling off with distance squared (floored at `min_distance2`, so a light on or
// inside a surface gives a large but finite irradiance) and, with a radius, smoothly to zero
// there: (1 - (d / r)^4)^2, the windowing of Karis's "Real Shading in Unreal Engine 4".
//
// A shadowed directional light has an orthographic shadow map, a layer of `shadow_maps`; the
// receiver is moved along its normal by `normal_offset` (about one and a half shadow-map
// texels) before the lookup, and the casters were drawn with a slope-scaled depth bias, which
// together hold at grazing angles without acne and without detaching the shadow. The lookup is
// SHADOW_GRID x SHADOW_GRID bilinear comparisons a texel apart (percentage-closer filtering).

struct DirectLight {
    // Colour times intensity: irradiance at normal incidence (directional) or radiant
    // intensity (point).
    radiance: vec4<f32>,
    vector: vec4<f32>,
    // x: shadow-map layer, or -1 without shadows; y: normal offset (m); z: 1 / radius^4 of a
    // point light's reach (0: unbounded); w: unused.
    shadow: vec4<f32>,
}

struct Lights {
    // x: lights in use (<= 16); y: unused; z: min_distance2 (m^2); w: one shadow-map texel in
    // texture coordinates.
    counts: vec4<f32>,
    lights: array<DirectLight, 16>,
    // Clip-from-world of each shadow-map layer: orthographic, depth 0 (near) to 1.
    shadow_from_world: array<mat4x4<f32>, 8>,
}

@group(1) @binding(3) var<uniform> lights: Lights;
@group(1) @binding(4) var shadow_maps: texture_depth_2d_array;
@group(1) @binding(5) var shadow_sampler: sampler_comparison;

// Lights drawn and the PCF grid's side, as pipeline constants: a scene without lights compiles
// no light loop, one without shadows no lookup.
override LIGHT_COUNT: u32 = 0u;
override SHADOW_GRID: u32 = 1u;

// The fraction of shadow-map layer `layer` that sees `world` lit: 1 in light, 0 in shadow.
fn shadow_visibility(layer: i32, world: vec3<f32>, lookups: u32) -> f32 {
    let clip = lights.shadow_from_world[layer] * vec4<f32>(world, 1.0);
    let uv = vec2<f32>(clip.x * 0.5 + 0.5, 0.5 - clip.y * 0.5);
    let texel = lights.counts.w;
    let first = -0.5 * f32(SHADOW_GRID - 1u);
    var lit = 0.0;
    for (var i = 0u; i < lookups; i++) {
        let offset = vec2<f32>(first + f32(i % SHADOW_GRID), first + f32(i / SHADOW_GRID)) * texel;
        lit += textureSampleCompareLevel(shadow_maps, shadow_sampler, uv + offset, layer, clip.z);
    }
    // Outside the map's depth range nothing casts: lit.
    let inside = clip.z <= 1.0;
    return select(1.0, lit / f32(max(lookups, 1u)), inside && lookups > 0u);
}

// Irradiance from every direct light at a surface point with unit normal `n`: `lit` shadowed
// by the shadow maps, `free` as if nothing cast shadows (the phantoms need both; where only
// `lit` is used the compiler drops the rest).
struct DirectSum {
    lit: vec3<f32>,
    free: vec3<f32>,
}

fn direct_irradiance(world: vec3<f32>, n: vec3<f32>) -> DirectSum {
    var sum = DirectSum(vec3<f32>(0.0), vec3<f32>(0.0));
    let min_distance2 = lights.counts.z;
    for (var i = 0u; i < LIGHT_COUNT; i++) {
        let light = lights.lights[i];
        let to_light = light.vector.xyz - world * light.vector.w;
        let distance2 = dot(to_light, to_light);
        let l = to_light * inverseSqrt(max(distance2, 1e-30));
        let window = clamp(1.0 - distance2 * distance2 * light.shadow.z, 0.0, 1.0);
        let falloff = select(1.0, window * window / max(distance2, min_distance2), light.vector.w > 0.5);
        let cosine = max(dot(n, l), 0.0);
        let layer = i32(light.shadow.x);
        let lookups = select(0u, SHADOW_GRID * SHADOW_GRID, layer >= 0 && cosine > 0.0);
        let visibility = shadow_visibility(max(layer, 0), world + n * light.shadow.y, lookups);
        let e = light.radiance.rgb * (falloff * cosine);
        sum.lit += e * visibility;
        sum.free += e;
    }
    return sum;
}
