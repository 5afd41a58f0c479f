// Colour statistics, second stage: merges every partial of `color_stats.wgsl` into the
// frame's l-alpha-beta statistics, smooths the reference statistics over time, and works out
// the per-channel transfer that `composite.wgsl` applies, all on the GPU so that a frame is
// still one submit and one wait.
//
// One workgroup of 64 invocations: each merges every 64th partial in turn, then a tree in
// workgroup memory merges the 64 results. Merging is Chan et al.'s parallel formula,
// n = na + nb, mean = mean_a + delta nb / n, M2 = M2a + M2b + delta^2 na nb / n, with
// counts kept as u32 so that they stay exact past 2^24 samples.
//
// The reference the render moves toward is chosen here, as
// `mrdome_model::color_transfer::choose_reference` does: the phantoms' real pixels (enough of
// them, and enough of the phantoms' area real), or, in a scene without phantoms, every real
// pixel outside people (enough of them); else the fallback, the render's own statistics or a
// configured mean with the render's variance.

struct Params {
    partial_count: u32,
    // 1: the render moves toward the video; 2: the video moves toward the render.
    mode: u32,
    variance_blend: f32,
    mean_blend: f32,
    // Weight of this frame's reference statistics against `history`: 1 - 2^(-dt / half-life),
    // or 1 when there is no history.
    history_weight: f32,
    has_history: u32,
    _pad: vec2<u32>,
    history_mean: vec4<f32>,
    history_var: vec4<f32>,
    // 1: the scene's phantoms are the reference region; 0: every real pixel.
    surfaces: u32,
    // The least samples a region must have.
    min_samples: u32,
    // The least fraction of the phantoms' area (in samples) that must be real.
    min_real_fraction: f32,
    // 0: the fallback is the render's own statistics; 1: `fallback_mean` with its variance.
    fallback: u32,
    fallback_mean: vec4<f32>,
    // 1: the render's objects were counted (`object_partials`); each gets its own transfer.
    objects: u32,
    _pad2: u32,
    _pad3: u32,
    _pad4: u32,
}

// One object's transfer (per-object colour matching) and statistics. `log_offset.w` is 1
// where the object's transfer applies (else the composite uses the whole render's);
// `mean.w` is its sample count (bitcast u32).
struct ObjectMap {
    log_matrix: mat3x3<f32>,
    log_offset: vec4<f32>,
    mean: vec4<f32>,
    variance: vec4<f32>,
}

// Read back by the CPU (after the frame's pixels) and read by the composite.
struct Transfer {
    // x: video samples, y: render samples, z: 1 when the transfer applies, w: unused.
    counts: vec4<u32>,
    video_mean: vec4<f32>,
    video_var: vec4<f32>,
    render_mean: vec4<f32>,
    render_var: vec4<f32>,
    // The statistics pulled toward, after temporal smoothing.
    reference_mean: vec4<f32>,
    reference_var: vec4<f32>,
    target_mean: vec4<f32>,
    target_var: vec4<f32>,
    // The adjusted image's own mean, and sqrt(target_var / its variance) (1 below 1e-12).
    source_mean: vec4<f32>,
    scale: vec4<f32>,
    // The same transfer as one affine map of log2 LMS, which is what the composite applies:
    // log2 LMS' = log_matrix * log2 LMS + log_offset, with log_matrix = A^-1 diag(scale) A and
    // log_offset = A^-1 (target_mean - scale * source_mean), A = lab_from_log2_lms. One matrix
    // per pixel instead of two.
    log_matrix: mat3x3<f32>,
    log_offset: vec4<f32>,
    // x: the reference's kind (`ReferenceKind::code`: 1 surfaces, 2 room, 3 fallback, 4 the
    // render), y: the samples of the region it came from (for a fallback, the one that had too
    // few), z: samples on the phantoms' real pixels, w: the phantoms' area in samples.
    reference_counts: vec4<u32>,
    surfaces_mean: vec4<f32>,
    surfaces_var: vec4<f32>,
    objects: array<ObjectMap, MAX_OBJECTS>,
}

// Appended: Moments and Partial (`color_partials.wgsl`), lab_from_log2_lms and
// log2_lms_from_lab (`color_space.wgsl`).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> partials: array<Partial>;
@group(0) @binding(2) var<storage, read_write> transfer: Transfer;
@group(0) @binding(3) var<storage, read> object_partials: array<Moments>;

const LANES: u32 = 64u;
const MIN_VARIANCE: f32 = 1e-12;

struct Acc {
    count: u32,
    mean: vec3<f32>,
    m2: vec3<f32>,
}

var<workgroup> video_acc: array<Acc, LANES>;
var<workgroup> render_acc: array<Acc, LANES>;
var<workgroup> surfaces_acc: array<Acc, LANES>;
var<workgroup> area_acc: array<u32, LANES>;
var<workgroup> object_totals: array<Acc, MAX_OBJECTS>;

fn merge(a: Acc, b: Acc) -> Acc {
    let n = a.count + b.count;
    if (n == 0u) {
        return a;
    }
    let share = f32(b.count) / f32(n);
    let delta = b.mean - a.mean;
    return Acc(n, a.mean + delta * share, a.m2 + b.m2 + delta * delta * (f32(a.count) * share));
}

fn from_moments(m: Moments) -> Acc {
    return Acc(u32(m.count), m.mean, m.m2);
}

fn variance(a: Acc) -> vec3<f32> {
    return select(vec3<f32>(0.0), a.m2 / f32(max(a.count, 1u)), a.count > 0u);
}

@compute @workgroup_size(64, 1, 1)
fn cs_main(@builtin(local_invocation_index) lane: u32) {
    var video = Acc(0u, vec3<f32>(0.0), vec3<f32>(0.0));
    var rendered = Acc(0u, vec3<f32>(0.0), vec3<f32>(0.0));
    var on_surfaces = Acc(0u, vec3<f32>(0.0), vec3<f32>(0.0));
    var area = 0u;
    // Storage is read lane by lane on a CPU rasteriser: the surfaces' moments only where the
    // statistics looked for phantoms.
    let with_surfaces = params.surfaces != 0u;
    for (var i = lane; i < params.partial_count; i += LANES) {
        video = merge(video, from_moments(partials[i].video));
        rendered = merge(rendered, from_moments(partials[i].render));
    }
    for (var i = lane; i < select(0u, params.partial_count, with_surfaces); i += LANES) {
        let surfaces = partials[i].surfaces;
        on_surfaces = merge(on_surfaces, from_moments(surfaces));
        area += u32(surfaces.area);
    }
    video_acc[lane] = video;
    render_acc[lane] = rendered;
    surfaces_acc[lane] = on_surfaces;
    area_acc[lane] = area;
    for (var half = LANES / 2u; half > 0u; half /= 2u) {
        workgroupBarrier();
        if (lane < half) {
            video_acc[lane] = merge(video_acc[lane], video_acc[lane + half]);
            render_acc[lane] = merge(render_acc[lane], render_acc[lane + half]);
            surfaces_acc[lane] = merge(surfaces_acc[lane], surfaces_acc[lane + half]);
            area_acc[lane] += area_acc[lane + half];
        }
    }
    // Each object's moments, one object at a time through the same tree (`video_acc` is free
    // again once lane 0 has read it, after the barrier).
    workgroupBarrier();
    let v = video_acc[0];
    let r = render_acc[0];
    let s = surfaces_acc[0];
    let s_area = area_acc[0];
    for (var o = 0u; o < select(0u, MAX_OBJECTS, params.objects != 0u); o++) {
        workgroupBarrier();
        var acc = Acc(0u, vec3<f32>(0.0), vec3<f32>(0.0));
        for (var i = lane; i < params.partial_count; i += LANES) {
            acc = merge(acc, from_moments(object_partials[i * MAX_OBJECTS + o]));
        }
        video_acc[lane] = acc;
        for (var half = LANES / 2u; half > 0u; half /= 2u) {
            workgroupBarrier();
            if (lane < half) {
                video_acc[lane] = merge(video_acc[lane], video_acc[lane + half]);
            }
        }
        workgroupBarrier();
        if (lane == 0u) {
            object_totals[o] = video_acc[0];
        }
    }
    if (lane != 0u) {
        return;
    }
    let surfaces_var = variance(s);
    let video_var = variance(v);
    let render_var = variance(r);
    let forward = params.mode == 1u;
    let source_mean = select(v.mean, r.mean, forward);
    let source_var = select(video_var, render_var, forward);
    let source_count = select(v.count, r.count, forward);
    // The reference region: the phantoms' real pixels, or every real pixel outside people.
    let by_surfaces = params.surfaces != 0u;
    let region_count = select(v.count, s.count, by_surfaces);
    let region_mean = select(v.mean, s.mean, by_surfaces);
    let region_var = select(video_var, surfaces_var, by_surfaces);
    let seen = !by_surfaces || f32(s.count) >= params.min_real_fraction * f32(s_area);
    let good = region_count >= params.min_samples && seen;
    let fallback_mean = select(r.mean, params.fallback_mean.xyz, params.fallback == 1u);
    let video_reference_mean = select(fallback_mean, region_mean, good);
    let video_reference_var = select(render_var, region_var, good);
    let video_reference_count = select(r.count, region_count, good);
    let kind = select(4u, select(3u, select(2u, 1u, by_surfaces), good), forward);
    var reference_mean = select(r.mean, video_reference_mean, forward);
    var reference_var = select(render_var, video_reference_var, forward);
    let reference_count = select(r.count, video_reference_count, forward);
    // The render's own statistics, unsmoothed, would move nothing: no transfer runs.
    let smoothed = params.has_history != 0u && params.history_weight < 1.0;
    let identity = kind == 3u && params.fallback == 0u && !smoothed;
    // Exponential smoothing; a weight of exactly 1 keeps this frame's values bit for bit.
    if (smoothed) {
        let w = params.history_weight;
        reference_mean = params.history_mean.xyz + w * (reference_mean - params.history_mean.xyz);
        reference_var = params.history_var.xyz + w * (reference_var - params.history_var.xyz);
    }
    let target_mean = source_mean + params.mean_blend * (reference_mean - source_mean);
    let target_var = max(source_var + params.variance_blend * (reference_var - source_var),
        vec3<f32>(0.0));
    let scale = select(sqrt(target_var / max(source_var, vec3<f32>(MIN_VARIANCE))),
        vec3<f32>(1.0), source_var < vec3<f32>(MIN_VARIANCE));
    let applies = params.mode != 0u && source_count > 0u && reference_count > 0u && !identity;
    transfer.counts = vec4<u32>(v.count, r.count, select(0u, 1u, applies), 0u);
    transfer.video_mean = vec4<f32>(v.mean, 0.0);
    transfer.video_var = vec4<f32>(video_var, 0.0);
    transfer.render_mean = vec4<f32>(r.mean, 0.0);
    transfer.render_var = vec4<f32>(render_var, 0.0);
    transfer.reference_mean = vec4<f32>(reference_mean, 0.0);
    transfer.reference_var = vec4<f32>(reference_var, 0.0);
    transfer.target_mean = vec4<f32>(target_mean, 0.0);
    transfer.target_var = vec4<f32>(target_var, 0.0);
    transfer.source_mean = vec4<f32>(source_mean, 0.0);
    transfer.scale = vec4<f32>(scale, 0.0);
    transfer.reference_counts = vec4<u32>(kind, select(r.count, region_count, forward), s.count,
        s_area);
    transfer.surfaces_mean = vec4<f32>(s.mean, 0.0);
    transfer.surfaces_var = vec4<f32>(surfaces_var, 0.0);
    // Per object: the light's shift (the reference's mean minus the whole render's) and the
    // object's own variance toward the reference's, as `Transfer::for_object`.
    let per_object = params.objects != 0u && forward && applies;
    for (var o = 0u; o < MAX_OBJECTS; o++) {
        // Workgroup memory starts zeroed: no samples where objects were not counted.
        let object = object_totals[o];
        let object_var = variance(object);
        let mean_t = object.mean + params.mean_blend * (reference_mean - r.mean);
        let var_t = max(object_var + params.variance_blend * (reference_var - object_var),
            vec3<f32>(0.0));
        let scale_o = select(sqrt(var_t / max(object_var, vec3<f32>(MIN_VARIANCE))),
            vec3<f32>(1.0), object_var < vec3<f32>(MIN_VARIANCE));
        let on = per_object && object.count > 0u;
        let diagonal = mat3x3<f32>(
            vec3<f32>(scale_o.x, 0.0, 0.0),
            vec3<f32>(0.0, scale_o.y, 0.0),
            vec3<f32>(0.0, 0.0, scale_o.z),
        );
        transfer.objects[o] = ObjectMap(
            log2_lms_from_lab() * diagonal * lab_from_log2_lms(),
            vec4<f32>(log2_lms_from_lab() * (mean_t - scale_o * object.mean), select(0.0, 1.0, on)),
            vec4<f32>(object.mean, bitcast<f32>(object.count)),
            vec4<f32>(object_var, 0.0),
        );
    }
    let scaled = mat3x3<f32>(
        vec3<f32>(scale.x, 0.0, 0.0),
        vec3<f32>(0.0, scale.y, 0.0),
        vec3<f32>(0.0, 0.0, scale.z),
    );
    transfer.log_matrix = log2_lms_from_lab() * scaled * lab_from_log2_lms();
    transfer.log_offset = vec4<f32>(
        log2_lms_from_lab() * (target_mean - scale * source_mean),
        0.0,
    );
}
