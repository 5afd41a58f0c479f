// The stage-1 partials of the colour statistics, one layout for the shader that writes them
// (`color_stats.wgsl`) and the one that merges them (`color_reduce.wgsl`), appended to both
// (`mrdome_shaders::COLOR_PARTIALS`): 96 bytes a partial (`color_stats::PARTIAL_BYTES`).

// Welford accumulator. `count` is exact in f32: at most 1024 samples per invocation.
struct Moments {
    mean: vec3<f32>,
    count: f32,
    m2: vec3<f32>,
    // The surfaces' moments: the samples outside people whose ray meets a phantom, real or
    // not (the phantoms' area in samples). 0 in the others.
    area: f32,
}

// One invocation's moments of the camera frame's real pixels outside people, of the render,
// and of those real pixels on a phantom.
struct Partial {
    video: Moments,
    render: Moments,
    surfaces: Moments,
}

// Objects the per-object statistics tell apart (`color_transfer::MAX_OBJECTS`): render pixels
// of object 1..=MAX_OBJECTS; each invocation writes one Moments per object.
const MAX_OBJECTS: u32 = 8u;
