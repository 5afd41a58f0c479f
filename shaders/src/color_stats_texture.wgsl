
// The camera frame of `color_stats.wgsl` as an `Rgba32Uint` texture: texel (x, y) holds pixels
// 4x .. 4x + 3 of row y, each a packed sRGB RGBA8 word. For frames larger than a storage
// binding (the stand-alone statistics of `mrdome_render::statistics`: an 8192x8192 frame is 256 MiB).
@group(0) @binding(1) var camera: texture_2d<u32>;

// Pixels 4 column .. 4 column + 3 of row y.
fn camera_quad(column: u32, y: u32, pitch: u32) -> vec4<u32> {
    return textureLoad(camera, vec2<i32>(i32(column), i32(y)), 0);
}

// Pixel x of row y.
fn camera_word(x: u32, y: u32, pitch: u32) -> u32 {
    return textureLoad(camera, vec2<i32>(i32(x / 4u), i32(y)), 0)[x % 4u];
}
