// Colour statistics, first stage: per-invocation l-alpha-beta mean and M2 of the camera frame
// and of the render, in one dispatch, for the Reinhard colour transfer.
//
// Each invocation walks one column of the statistics grid (every `stride`-th pixel in x and
// y; at stride 1 four adjacent pixel columns) down `rows_per_invocation` sample rows, folding
// each sample into a Welford accumulator (count, mean, M2): numerically stable in f32, unlike
// a sum of squares, whose cancellation loses every digit of a small variance on large frames.
// It writes its accumulators to `partials`; `color_reduce.wgsl` merges them with Chan's
// formula.
//
// The video's samples are the reference region's candidates: a real pixel on a person's
// imposter (this view's `real_depth` > 0, when it holds people) is left out, and those whose
// camera ray meets one of the scene's phantoms (their own triangles, tested analytically, as
// `mrdome_model::color_transfer::SurfaceTriangle::hit` does) also go into `surfaces`, with the
// count of every sample outside people on a phantom, real or not. A fisheye camera's ray is
// its lens's (`Pose::pixel_ray`): θ_d from the pixel, θ from θ_d by Newton's method (no steps
// for an equidistant lens, whose θ is θ_d), and no ray outside the image circle.
//
// The camera frame comes from one of two appended parts, which declare binding 1 and
// `camera_quad` / `camera_word`: `color_stats_buffer.wgsl` reads a user's frame where the
// composite reads it (four pixels per load at stride 1, no copy), `color_stats_texture.wgsl` a
// texture, for frames larger than a storage binding.
//
// Written for CPU rasterisers (lavapipe) as much as for GPUs. There, every barrier is a
// coroutine switch per SIMD chunk, so there is no workgroup reduction here; uniforms are
// gathered in SIMD while storage buffers are read one lane at a time, so the decode table is
// a uniform and the camera is read four pixels per load; the few uniforms are read once,
// before the loops, because
// a load inside a loop is repeated every iteration; both sides of a divergent `if` run under a mask
// while a loop whose lanes are all done is skipped, so loops, not ifs, guard the work; and
// `log2` is the bit-level one below, cheaper than the rasteriser's own and as exact.

struct Params {
    // Frame width and height in pixels.
    size: vec2<u32>,
    // Statistics use pixels (x, y) with x and y multiples of `stride`.
    stride: u32,
    rows_per_invocation: u32,
    // Invocation columns in use: ceil(width / 4) at stride 1, else ceil(width / stride).
    lane_columns: u32,
    // Sample rows: ceil(height / stride).
    sample_rows: u32,
    // Partials per row of workgroups (the dispatch's width in invocations).
    partials_per_row_group: u32,
    // 1: the camera frame is the chroma key's output, whose byte 3 is the matte.
    keyed: u32,
    // The render's drawn rectangle in pixels, [min, max); empty when nothing was drawn.
    render_min: vec2<u32>,
    render_max: vec2<u32>,
    // Pixels per row of the camera buffer (unused by the texture).
    pitch: u32,
    // 1: `real_depth` holds this view's people (their imposters' depth, 0 elsewhere).
    people: u32,
    // Phantoms in `surfaces` (0: no surfaces statistics).
    surface_count: u32,
    // 1: `objects` holds the render's objects; count each.
    objects: u32,
    // The camera ray through pixel (x, y)'s centre: from `ray_origin`, along
    // `ray_base + (x + 0.5) ray_x + (y + 0.5) ray_y` (not normalised).
    ray_origin: vec4<f32>,
    ray_base: vec4<f32>,
    ray_x: vec4<f32>,
    ray_y: vec4<f32>,
    // A fisheye lens: xyz its optical axis in the world, w 1 (0 for a pinhole, whose ray is
    // the one above).
    lens_axis: vec4<f32>,
    // Its fx, fy, cx, cy.
    lens_intrinsics: vec4<f32>,
    // Its k1..k4.
    lens_k: vec4<f32>,
    // x: the largest θ_d inside the image circle; y: the largest θ; z: Newton steps.
    lens_limits: vec4<f32>,
}

@group(0) @binding(0) var<uniform> params: Params;
// Binding 1, the camera frame: the appended part.
// Rgba16Float (or Rgba32Float for a preloaded render): linear rgb, a = coverage.
@group(0) @binding(2) var render: texture_2d<f32>;
// srgb_to_linear[i / 4][i % 4] is the exact decode of code i, as in `composite.wgsl`.
@group(0) @binding(3) var<uniform> srgb_to_linear: array<vec4<f32>, 64>;
@group(0) @binding(4) var<storage, read_write> partials: array<Partial>;
// Whether this pipeline looks for people and phantoms at all: a pipeline constant, so that the
// statistics of a view with neither compile the region's code out and cost what they did.
override REGION: bool = false;
// Whether the rays are a fisheye lens's (`lens_ray`): a pipeline of its own, so that a pinhole's
// compiles none of it. With the lens's code in every region pipeline, lavapipe served four
// pinhole users at a quarter of the rate while its memory grew by 3.5 MB a second, as though
// it compiled the shaders again frame after frame (`tests/soak.rs` holds the memory flat).
override LENS: bool = false;
// Whether this pipeline counts the render's pixels object by object (`objects`, per-object
// colour matching), again compiled out where it does not.
override OBJECTS: bool = false;

// Phantom triangle i: surfaces[3i] = its first corner, surfaces[3i + 1] and surfaces[3i + 2]
// its two edges from it (must match `color_stats::MAX_SURFACES`, 64 triangles).
@group(0) @binding(5) var<uniform> surfaces: array<vec4<f32>, 192>;
@group(0) @binding(6) var real_depth: texture_depth_2d;
// The render's objects (0: none), and each invocation's moments of each object, at
// `partial * MAX_OBJECTS + object - 1`.
@group(0) @binding(7) var objects: texture_2d<u32>;
@group(0) @binding(8) var<storage, read_write> object_partials: array<Moments>;

// Render pixels count from this coverage up.
const COVERED: f32 = 0.5;

// Appended: camera_quad, camera_word (`color_stats_buffer.wgsl` or `color_stats_texture.wgsl`),
// Moments and Partial (`color_partials.wgsl`), lms_from_rgb, lab_from_log2_lms and lms_floor
// (`color_space.wgsl`), log2_positive (`fast_math.wgsl`).

fn rgb_to_lab(rgb: vec3<f32>) -> vec3<f32> {
    let lms = max(lms_from_rgb() * rgb, vec3<f32>(lms_floor));
    return lab_from_log2_lms() * log2_positive(lms);
}

fn decode(packed: u32) -> vec3<f32> {
    let r = packed & 0xffu;
    let g = (packed >> 8u) & 0xffu;
    let b = (packed >> 16u) & 0xffu;
    return vec3<f32>(
        srgb_to_linear[r >> 2u][r & 3u],
        srgb_to_linear[g >> 2u][g & 3u],
        srgb_to_linear[b >> 2u][b & 3u],
    );
}

// Whether a camera pixel is real (not the key colour) and so belongs to the video's
// statistics: matte >= 0.5 (byte 3 >= 128) in a keyed frame, every pixel of an unkeyed one.
fn is_real_pixel(packed: u32, keyed: bool) -> bool {
    return !keyed || (packed >> 24u) >= 128u;
}

// Where a video sample lies: on a person (x), on a phantom (y).
struct Place {
    person: bool,
    surface: bool,
}

// The camera ray (`Params`) and the phantoms, read once per invocation.
struct Region {
    people: u32,
    surface_count: u32,
    origin: vec3<f32>,
    base: vec3<f32>,
    dx: vec3<f32>,
    dy: vec3<f32>,
    // 1 through a fisheye lens (`Params`), else 0.
    lens: u32,
    axis: vec3<f32>,
    intrinsics: vec4<f32>,
    k: vec4<f32>,
    limits: vec4<f32>,
}

// The fisheye ray through pixel centre (x, y), from `pinhole`, the pinhole ray there:
// R (mx, my, -1), so that R (mx, my, 0) = pinhole - axis. w: 1 inside the image circle.
fn lens_ray(region: Region, pinhole: vec3<f32>, x: u32, y: u32) -> vec4<f32> {
    let c = region.intrinsics;
    let m = vec2<f32>((f32(x) + 0.5 - c.z) / c.x, (c.w - f32(y) - 0.5) / c.y);
    let theta_d = length(m);
    let k = region.k;
    var theta = min(theta_d, region.limits.y);
    for (var i = 0u; i < u32(region.limits.z); i++) {
        let t2 = theta * theta;
        let f = theta * (1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w)))) - theta_d;
        let slope = 1.0 + t2 * (3.0 * k.x + t2 * (5.0 * k.y + t2 * (7.0 * k.z + t2 * 9.0 * k.w)));
        theta = clamp(theta - f / slope, 0.0, region.limits.y);
    }
    let s = select(0.0, sin(theta) / theta_d, theta_d > 0.0);
    let dir = s * (pinhole - region.axis) + cos(theta) * region.axis;
    return vec4<f32>(dir, select(0.0, 1.0, theta_d <= region.limits.x));
}

// Whether the ray from `origin` along `dir` meets the triangle at `a` with edges `e1`, `e2` in
// front of the origin, edges included (Moller-Trumbore, as
// `mrdome_model::scene::ray_triangle`).
fn meets(origin: vec3<f32>, dir: vec3<f32>, a: vec3<f32>, e1: vec3<f32>, e2: vec3<f32>) -> bool {
    let p = cross(dir, e2);
    // A ray in the triangle's plane gives an infinite or NaN quotient, and every comparison
    // below false.
    let inv = 1.0 / dot(e1, p);
    let s = origin - a;
    let u = dot(s, p) * inv;
    let q = cross(s, e1);
    let v = dot(dir, q) * inv;
    let t = dot(e2, q) * inv;
    return u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0;
}

fn place(region: Region, x: u32, y: u32) -> Place {
    var person = false;
    for (var once = 0u; once < region.people; once++) {
        person = textureLoad(real_depth, vec2<i32>(i32(x), i32(y)), 0) > 0.0;
    }
    var dir = region.base + (f32(x) + 0.5) * region.dx + (f32(y) + 0.5) * region.dy;
    var surfaces_seen = region.surface_count;
    for (var once = 0u; once < region.lens; once++) {
        let ray = lens_ray(region, dir, x, y);
        dir = ray.xyz;
        surfaces_seen = select(0u, surfaces_seen, ray.w > 0.5);
    }
    var hit = false;
    for (var i = 0u; i < surfaces_seen; i++) {
        hit = hit || meets(region.origin, dir, surfaces[3u * i].xyz, surfaces[3u * i + 1u].xyz,
            surfaces[3u * i + 2u].xyz);
    }
    return Place(person, hit && !person);
}

// One Welford step, taken only where `take` (the other lanes keep their accumulator).
fn welford(m: ptr<function, Moments>, x: vec3<f32>, take: bool) {
    let count = (*m).count + 1.0;
    let delta = x - (*m).mean;
    let mean = (*m).mean + delta * (1.0 / count);
    let m2 = (*m).m2 + delta * (x - mean);
    (*m).count = select((*m).count, count, take);
    (*m).mean = select((*m).mean, mean, take);
    (*m).m2 = select((*m).m2, m2, take);
}

// One Welford step into object `id`'s moments (1..=MAX_OBJECTS), taken only where `take`.
fn count_object(moments: ptr<function, array<Moments, MAX_OBJECTS>>, id: u32, x: vec3<f32>,
    take: bool) {
    let i = clamp(id, 1u, MAX_OBJECTS) - 1u;
    var m = (*moments)[i];
    welford(&m, x, take);
    (*moments)[i] = m;
}

@compute @workgroup_size(64, 1, 1)
fn cs_main(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(workgroup_id) group: vec3<u32>,
) {
    let width = params.size.x;
    let stride = params.stride;
    let render_min = params.render_min;
    let render_max = params.render_max;
    var video = Moments(vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0);
    var rendered = Moments(vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0);
    var on_surfaces = Moments(vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0);
    let region = Region(params.people, params.surface_count, params.ray_origin.xyz,
        params.ray_base.xyz, params.ray_x.xyz, params.ray_y.xyz,
        select(0u, u32(params.lens_axis.w), LENS),
        params.lens_axis.xyz, params.lens_intrinsics, params.lens_k, params.lens_limits);
    // Loops of no iterations where the view has no people, no phantoms or no objects: a CPU
    // rasteriser skips them, where it would run an `if` under a mask.
    let by_place = select(0u, 1u, REGION && (region.people != 0u || region.surface_count != 0u));
    let by_surface = select(0u, 1u, REGION && region.surface_count != 0u);
    let by_object = select(0u, 1u, OBJECTS && params.objects != 0u);
    var per_object = array<Moments, MAX_OBJECTS>();
    let column = gid.x;
    let first = group.y * params.rows_per_invocation;
    let last = min(first + params.rows_per_invocation, params.sample_rows);
    let rows = select(0u, last - min(first, last), column < params.lane_columns);
    // Sample rows whose pixel row is inside the drawn rectangle.
    let top = max(first, (render_min.y + stride - 1u) / stride);
    let bottom = min(last, (render_max.y + stride - 1u) / stride);
    let render_rows = select(0u, bottom - min(top, bottom), column < params.lane_columns);
    let wide = stride == 1u;
    let keyed = params.keyed != 0u;
    let pitch = params.pitch;

    // Two versions of each loop, exactly one of which a pipeline runs (`plain`, from the
    // `REGION` constant): the statistics of today's views, and those that also look for people,
    // phantoms and objects. Code compiled out of a loop nest still changes how a CPU
    // rasteriser compiles the nest, so the plain loops are kept as they are.
    let plain = select(1u, 0u, REGION);
    let looking = 1u - plain;

    // Stride 1: four adjacent pixels per load. Exactly one of each pair of loops runs.
    let x0 = column * 4u;
    for (var i = 0u; i < select(0u, rows, wide) * plain; i++) {
        let y = first + i;
        let texel = camera_quad(column, y, pitch);
        for (var k = 0u; k < 4u; k++) {
            let packed = texel[k];
            welford(&video, rgb_to_lab(decode(packed)), x0 + k < width && is_real_pixel(packed, keyed));
        }
    }
    for (var i = 0u; i < select(0u, rows, wide) * looking; i++) {
        let y = first + i;
        let texel = camera_quad(column, y, pitch);
        for (var k = 0u; k < 4u; k++) {
            let packed = texel[k];
            var at = Place(false, false);
            for (var once = 0u; once < by_place; once++) {
                at = place(region, min(x0 + k, width - 1u), y);
            }
            let inside = x0 + k < width && !at.person;
            let lab = rgb_to_lab(decode(packed));
            let real = inside && is_real_pixel(packed, keyed);
            welford(&video, lab, real);
            for (var once = 0u; once < by_surface; once++) {
                welford(&on_surfaces, lab, real && at.surface);
                on_surfaces.area += select(0.0, 1.0, inside && at.surface);
            }
        }
    }
    let touches = x0 < render_max.x && x0 + 4u > render_min.x;
    for (var i = 0u; i < select(0u, render_rows, wide && touches) * plain; i++) {
        let y = i32(top + i);
        for (var k = 0u; k < 4u; k++) {
            let x = x0 + k;
            let px = textureLoad(render, vec2<i32>(i32(min(x, width - 1u)), y), 0);
            let inside = x >= render_min.x && x < render_max.x;
            welford(&rendered, rgb_to_lab(px.rgb), inside && px.a >= COVERED);
        }
    }
    for (var i = 0u; i < select(0u, render_rows, wide && touches) * looking; i++) {
        let y = i32(top + i);
        for (var k = 0u; k < 4u; k++) {
            let x = x0 + k;
            let at = vec2<i32>(i32(min(x, width - 1u)), y);
            let px = textureLoad(render, at, 0);
            let inside = x >= render_min.x && x < render_max.x;
            let lab = rgb_to_lab(px.rgb);
            welford(&rendered, lab, inside && px.a >= COVERED);
            for (var once = 0u; once < by_object; once++) {
                let id = textureLoad(objects, at, 0).r;
                let known = id >= 1u && id <= MAX_OBJECTS;
                count_object(&per_object, id, lab, known && inside && px.a >= COVERED);
            }
        }
    }

    // Stride 2 and up: one sample per lane and row.
    let x = column * stride;
    for (var i = 0u; i < select(rows, 0u, wide) * plain; i++) {
        let y = (first + i) * stride;
        let packed = camera_word(x, y, pitch);
        welford(&video, rgb_to_lab(decode(packed)), is_real_pixel(packed, keyed));
    }
    for (var i = 0u; i < select(rows, 0u, wide) * looking; i++) {
        let y = (first + i) * stride;
        let packed = camera_word(x, y, pitch);
        var at = Place(false, false);
        for (var once = 0u; once < by_place; once++) {
            at = place(region, x, y);
        }
        let lab = rgb_to_lab(decode(packed));
        let real = !at.person && is_real_pixel(packed, keyed);
        welford(&video, lab, real);
        for (var once = 0u; once < by_surface; once++) {
            welford(&on_surfaces, lab, real && at.surface);
            on_surfaces.area += select(0.0, 1.0, at.surface);
        }
    }
    let in_columns = x >= render_min.x && x < render_max.x;
    for (var i = 0u; i < select(0u, render_rows, !wide && in_columns) * plain; i++) {
        let y = (top + i) * stride;
        let px = textureLoad(render, vec2<i32>(i32(x), i32(y)), 0);
        welford(&rendered, rgb_to_lab(px.rgb), px.a >= COVERED);
    }
    for (var i = 0u; i < select(0u, render_rows, !wide && in_columns) * looking; i++) {
        let y = (top + i) * stride;
        let at = vec2<i32>(i32(x), i32(y));
        let px = textureLoad(render, at, 0);
        let lab = rgb_to_lab(px.rgb);
        welford(&rendered, lab, px.a >= COVERED);
        for (var once = 0u; once < by_object; once++) {
            let id = textureLoad(objects, at, 0).r;
            let known = id >= 1u && id <= MAX_OBJECTS;
            count_object(&per_object, id, lab, known && px.a >= COVERED);
        }
    }
    let partial = group.y * params.partials_per_row_group + column;
    partials[partial] = Partial(video, rendered, on_surfaces);
    for (var o = 0u; o < by_object * MAX_OBJECTS; o++) {
        object_partials[partial * MAX_OBJECTS + o] = per_object[o];
    }
}
