// The stage-1 partials of the colour statistics, one layout for the shader that writes them
// (`color_stats.wgsl`) and the one that merges them (`color_reduce.wgsl`), appended to both
// (`mrdome_shaders::COLOR_PARTIALS`): 64 bytes a partial (`color_stats::PARTIAL_BYTES`).

// Welford accumulator. `count` is exact in f32: at most 1024 samples per invocation.
struct Moments {
    mean: vec3<f32>,
    count: f32,
    m2: vec3<f32>,
    _pad: f32,
}

// One invocation's moments of the camera frame and of the render.
struct Partial {
    video: Moments,
    render: Moments,
}
