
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
// A spot is a point light that shines into a cone: full inside the inner cone, smoothstep to
// zero at the outer one (`spot.w` its cosine, `cone.x` 1 / (cos inner - cos outer)); other
// lights have an outer cosine of -2, which lets every direction through.
//
// Shadow maps are layers of `shadow_maps`, each with its clip-from-world matrix: one
// orthographic map for a directional light, one perspective map for a spot up to 120 degrees,
// a cube of six 90-degree maps (+x, -x, +y, -y, +z, -z, picked by the major axis of the
// direction from the light) for a point light or a wider spot. The receiver is moved along
// its normal by about one and a half shadow-map texels (`shadow.y`, plus `cone.y` per metre
// from the light for perspective maps) before the lookup, and the casters were drawn with a
// slope-scaled depth bias, which together hold at grazing angles without acne and without
// detaching the shadow. The lookup is SHADOW_GRID x SHADOW_GRID bilinear comparisons a texel
// apart (percentage-closer filtering).

struct DirectLight {
    // Colour times intensity: irradiance at normal incidence (directional) or radiant
    // intensity (point).
    radiance: vec4<f32>,
    vector: vec4<f32>,
    // x: first shadow-map layer, or -1 without shadows; y: normal offset (m); z: 1 / radius^4
    // of a point light's reach (0: unbounded); w: shadow-map layers (1, or 6 for a cube).
    shadow: vec4<f32>,
    // xyz: a spot's unit direction; w: the cosine of its outer cone (-2: not a spot).
    spot: vec4<f32>,
    // x: 1 / (cos inner - cos outer); y: normal offset per metre from the light; z: 1 for a
    // light the room really has, 0 for a virtual one.
    cone: vec4<f32>,
}

struct Lights {
    // x: lights in use (<= 16); y: unused; z: min_distance2 (m^2); w: one shadow-map texel in
    // texture coordinates.
    counts: vec4<f32>,
    lights: array<DirectLight, 16>,
    // Clip-from-world of each shadow-map layer, depth 0 (near the light) to 1.
    shadow_from_world: array<mat4x4<f32>, 16>,
}

@group(1) @binding(3) var<uniform> lights: Lights;
@group(1) @binding(4) var shadow_maps: texture_depth_2d_array;
@group(1) @binding(5) var shadow_sampler: sampler_comparison;

// Lights drawn and the PCF grid's side, as pipeline constants: a scene without lights compiles
// no light loop, one without shadows no lookup.
override LIGHT_COUNT: u32 = 0u;
override SHADOW_GRID: u32 = 1u;
// Whether any light has a shadow map: without one, no lookup code is compiled at all.
override SHADOWS: bool = false;

// The layer of a light's cube (`faces` = 6) that sees `from_light`, or its only layer.
fn cube_face(first: i32, faces: f32, from_light: vec3<f32>) -> i32 {
    let a = abs(from_light);
    var face = select(select(5, 4, from_light.z > 0.0), select(1, 0, from_light.x > 0.0),
        a.x >= a.y && a.x >= a.z);
    face = select(face, select(3, 2, from_light.y > 0.0), a.y > a.x && a.y >= a.z);
    return first + select(0, face, faces > 1.5);
}

// The fraction of shadow-map layer `layer` that sees `world` lit: 1 in light, 0 in shadow.
fn shadow_visibility(layer: i32, world: vec3<f32>, lookups: u32) -> f32 {
    let h = lights.shadow_from_world[layer] * vec4<f32>(world, 1.0);
    let clip = h.xyz / max(h.w, 1e-9);
    let uv = vec2<f32>(clip.x * 0.5 + 0.5, 0.5 - clip.y * 0.5);
    let texel = lights.counts.w;
    let first = -0.5 * f32(SHADOW_GRID - 1u);
    var lit = 0.0;
    for (var i = 0u; i < lookups; i++) {
        let offset = vec2<f32>(first + f32(i % SHADOW_GRID), first + f32(i / SHADOW_GRID)) * texel;
        lit += textureSampleCompareLevel(shadow_maps, shadow_sampler, uv + offset, layer, clip.z);
    }
    // Behind the light, or outside the map's depth range, nothing casts: lit.
    let inside = clip.z <= 1.0 && h.w > 0.0;
    return select(1.0, lit / f32(max(lookups, 1u)), inside && lookups > 0u);
}

// Irradiance from every direct light at a surface point with unit normal `n`, shadowed by the
// shadow maps: `lit` from all of them (the mesh pass); for the phantoms, the real lights'
// shadowed and unshadowed (`real_lit`, `real_free`) and the virtual lights' (`virtual_lit`).
// Where only `lit` is used the compiler drops the rest.
struct DirectSum {
    lit: vec3<f32>,
    real_lit: vec3<f32>,
    real_free: vec3<f32>,
    virtual_lit: vec3<f32>,
}

fn direct_irradiance(world: vec3<f32>, n: vec3<f32>) -> DirectSum {
    return direct_irradiance_lifted(world, n, 0.0);
}

// The same, with each shadow lookup's point moved `lift` metres toward its light: a person's
// card is looked up in front of their own card turned toward the light, which casts in virtual
// light (`mrdome_model::imposter::shadow_lift`).
fn direct_irradiance_lifted(world: vec3<f32>, n: vec3<f32>, lift: f32) -> DirectSum {
    var sum = DirectSum(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
    let min_distance2 = lights.counts.z;
    for (var i = 0u; i < LIGHT_COUNT; i++) {
        let light = lights.lights[i];
        let to_light = light.vector.xyz - world * light.vector.w;
        let distance2 = dot(to_light, to_light);
        let l = to_light * inverseSqrt(max(distance2, 1e-30));
        let window = clamp(1.0 - distance2 * distance2 * light.shadow.z, 0.0, 1.0);
        let falloff = select(1.0, window * window / max(distance2, min_distance2), light.vector.w > 0.5);
        let t = clamp((dot(-l, light.spot.xyz) - light.spot.w) * light.cone.x, 0.0, 1.0);
        let cone = t * t * (3.0 - 2.0 * t);
        let cosine = max(dot(n, l), 0.0) * cone;
        // A loop that runs once or not at all, not an `if`: a CPU rasteriser skips it when no
        // lane of a SIMD chunk needs a lookup, where it would run both sides of an `if`.
        var visibility = 1.0;
        let shadowed = SHADOWS && light.shadow.x >= 0.0 && cosine > 0.0;
        for (var once = 0u; once < select(0u, 1u, shadowed); once++) {
            let layer = cube_face(i32(light.shadow.x), light.shadow.w, -to_light);
            let offset = light.shadow.y + light.cone.y * sqrt(distance2) * light.vector.w;
            visibility = shadow_visibility(max(layer, 0), world + n * offset + l * lift,
                SHADOW_GRID * SHADOW_GRID);
        }
        let e = light.radiance.rgb * (falloff * cosine);
        let real = light.cone.z;
        sum.lit += e * visibility;
        sum.real_lit += e * (visibility * real);
        sum.real_free += e * real;
        sum.virtual_lit += e * (visibility * (1.0 - real));
    }
    return sum;
}
