// The l-alpha-beta colour space of the Reinhard transfer, appended to the shaders that use it
// (`mrdome_shaders::COLOR_SPACE`): the matrices and the LMS floor as pipeline constants, and
// builders that make each matrix a `mat3x3`.
//
// The constants, row-major entries `<matrix>_<row><column>`, are set from
// `color_transfer::Matrices` (the inverses computed from the forward matrices in f64) by
// `color_stats::color_space_constants`, every one for every pipeline: compiled into the code,
// they cost a CPU rasteriser nothing per invocation, where a uniform matrix is nine loads and
// broadcasts per SIMD chunk.

// Linear RGB to LMS (Reinhard et al. 2001).
override lms_from_rgb_00: f32; override lms_from_rgb_01: f32; override lms_from_rgb_02: f32;
override lms_from_rgb_10: f32; override lms_from_rgb_11: f32; override lms_from_rgb_12: f32;
override lms_from_rgb_20: f32; override lms_from_rgb_21: f32; override lms_from_rgb_22: f32;
// Its inverse.
override rgb_from_lms_00: f32; override rgb_from_lms_01: f32; override rgb_from_lms_02: f32;
override rgb_from_lms_10: f32; override rgb_from_lms_11: f32; override rgb_from_lms_12: f32;
override rgb_from_lms_20: f32; override rgb_from_lms_21: f32; override rgb_from_lms_22: f32;
// log2 LMS to l-alpha-beta: Reinhard's log10 matrix divided by log2(10).
override lab_from_log2_lms_00: f32; override lab_from_log2_lms_01: f32; override lab_from_log2_lms_02: f32;
override lab_from_log2_lms_10: f32; override lab_from_log2_lms_11: f32; override lab_from_log2_lms_12: f32;
override lab_from_log2_lms_20: f32; override lab_from_log2_lms_21: f32; override lab_from_log2_lms_22: f32;
// Its inverse.
override log2_lms_from_lab_00: f32; override log2_lms_from_lab_01: f32; override log2_lms_from_lab_02: f32;
override log2_lms_from_lab_10: f32; override log2_lms_from_lab_11: f32; override log2_lms_from_lab_12: f32;
override log2_lms_from_lab_20: f32; override log2_lms_from_lab_21: f32; override log2_lms_from_lab_22: f32;
// LMS values are floored here before the logarithm.
override lms_floor: f32;

fn lms_from_rgb() -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(lms_from_rgb_00, lms_from_rgb_10, lms_from_rgb_20),
        vec3<f32>(lms_from_rgb_01, lms_from_rgb_11, lms_from_rgb_21),
        vec3<f32>(lms_from_rgb_02, lms_from_rgb_12, lms_from_rgb_22),
    );
}

fn rgb_from_lms() -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(rgb_from_lms_00, rgb_from_lms_10, rgb_from_lms_20),
        vec3<f32>(rgb_from_lms_01, rgb_from_lms_11, rgb_from_lms_21),
        vec3<f32>(rgb_from_lms_02, rgb_from_lms_12, rgb_from_lms_22),
    );
}

fn lab_from_log2_lms() -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(lab_from_log2_lms_00, lab_from_log2_lms_10, lab_from_log2_lms_20),
        vec3<f32>(lab_from_log2_lms_01, lab_from_log2_lms_11, lab_from_log2_lms_21),
        vec3<f32>(lab_from_log2_lms_02, lab_from_log2_lms_12, lab_from_log2_lms_22),
    );
}

fn log2_lms_from_lab() -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(log2_lms_from_lab_00, log2_lms_from_lab_10, log2_lms_from_lab_20),
        vec3<f32>(log2_lms_from_lab_01, log2_lms_from_lab_11, log2_lms_from_lab_21),
        vec3<f32>(log2_lms_from_lab_02, log2_lms_from_lab_12, log2_lms_from_lab_22),
    );
}
