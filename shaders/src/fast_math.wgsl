// Bit-level log2 and exp2, appended to the shaders that use them (`mrdome_shaders::FAST_MATH`):
// exact to f32 rounding, and cheaper on a CPU rasteriser (lavapipe) than its own `log2`, `exp2`
// and `pow`.

// log2 of positive, finite, normal x: exponent plus 2 atanh(s) / ln 2 of the mantissa reduced
// to [sqrt(1/2), sqrt(2)), s = (m - 1) / (m + 1), |s| <= 0.172, whose odd series to s^9 leaves
// an error below 3e-10.
fn log2_positive(x: vec3<f32>) -> vec3<f32> {
    let bits = bitcast<vec3<u32>>(x);
    var e = vec3<f32>((bits >> vec3<u32>(23u)) & vec3<u32>(0xffu)) - 127.0;
    var m = bitcast<vec3<f32>>((bits & vec3<u32>(0x7fffffu)) | vec3<u32>(0x3f800000u));
    let high = m > vec3<f32>(1.4142135);
    m = select(m, m * 0.5, high);
    e = select(e, e + 1.0, high);
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let series = 2.8853900817779268 + z * (0.9617966939259756 + z * (0.5770780163555854
        + z * (0.4121985831111324 + z * 0.3205988979753252)));
    return e + s * series;
}

// 2^x for x in [-126, 126] (clamped there): 2^round(x) from the exponent bits times 2^f,
// f in [-0.5, 0.5], by its Taylor series to f^7 (error below 3e-10).
fn exp2_clamped(x: vec3<f32>) -> vec3<f32> {
    let xc = clamp(x, vec3<f32>(-126.0), vec3<f32>(126.0));
    let n = round(xc);
    let t = (xc - n) * 0.6931471805599453;
    let p = 1.0 + t * (1.0 + t * (0.5 + t * (0.16666666666666666 + t * (0.041666666666666664
        + t * (0.008333333333333333 + t * (0.001388888888888889 + t * 0.0001984126984126984))))));
    return bitcast<vec3<f32>>(vec3<u32>(vec3<i32>(n) + 127) << vec3<u32>(23u)) * p;
}
