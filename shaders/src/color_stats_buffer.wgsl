
// The camera frame of `color_stats.wgsl` as a storage buffer: a user's frame, read where the
// composite reads it (the chroma key's output, or the camera buffer of an unkeyed frame), so
// that no copy is made for the statistics. One packed sRGB RGBA8 word per pixel, rows of
// `pitch` pixels, four pixels per element: a CPU rasteriser loads storage one lane at a time,
// so a whole group of four costs what one pixel would. The keyed frame's rows are a multiple
// of 64 pixels, so every group of four is one element; a tightly packed frame whose width is
// not a multiple of 4 is read pixel by pixel. The buffers are allocated in whole elements, one
// more than the pixels need (`key_pass::pixel_buffer_bytes`), so the last group is in range.
@group(0) @binding(1) var<storage, read> camera: array<vec4<u32>>;

// Pixels 4 column .. 4 column + 3 of row y (past the row's end: the next pixels, masked out).
fn camera_quad(column: u32, y: u32, pitch: u32) -> vec4<u32> {
    let at = y * pitch + 4u * column;
    let aligned = (at & 3u) == 0u;
    var quad = vec4<u32>(0u);
    // Loops, not `if`s: a CPU rasteriser runs both sides of an `if` under a mask.
    for (var a = 0u; a < select(0u, 1u, aligned); a++) {
        quad = camera[at >> 2u];
    }
    for (var k = 0u; k < select(4u, 0u, aligned); k++) {
        let p = at + k;
        quad[k] = camera[p >> 2u][p & 3u];
    }
    return quad;
}

// Pixel x of row y.
fn camera_word(x: u32, y: u32, pitch: u32) -> u32 {
    let p = y * pitch + x;
    return camera[p >> 2u][p & 3u];
}
