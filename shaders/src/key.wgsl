// Chroma key pass: the soft matte (1 = real, 0 = key colour) and the despilled colour of every
// pixel of a camera frame, the f32 twin of model/src/chroma_key/matte.rs (whose module
// documentation derives each formula).
//
// Buffers hold one pixel per u32, bytes R, G, B, A from the lowest address, rows top to bottom:
// `camera` is the composite's camera buffer, rows tightly packed; `keyed` holds the despilled
// sRGB colour in R, G, B and the matte as unorm8 in A, so the composite reads colour and matte
// in one load, in rows of `keyed_pitch` pixels (a multiple of 64: 256 bytes), so that every
// group of four pixels is one element for the colour statistics whatever the frame's width. `mask` holds the thresholded matte (alpha >= 0.5) as one bit
// per pixel, 32 pixels of a row per word, `words_per_row` words per row.
//
// Each invocation handles one 32-pixel run of a row (one mask word): on lavapipe a compute
// invocation costs about as much as the arithmetic of several pixels, so one pixel per
// invocation would spend most of the pass on invocation overhead.
//
// cs_matte: matte, despill, and (when FLAG_SPECKS is set) the mask; with FLAG_PLAIN, the
// finished frame where nothing is drawn as well. (A frame without a key colour is copied into
// `keyed` by a buffer copy, not by this pass.)
// cs_specks: flips isolated specks of the mask in `keyed`'s alpha; dispatched only for frames of
// at least 2x2 with FLAG_SPECKS set, after cs_matte.

// The keyer's settings, a struct of their own in `Params` so that each invocation can copy
// them at once (`keyer` below). The key's normalised chroma, and the unit vector of its hue
// in the chroma plane; then the thresholds; then the dark guard's ramp, `0.7 dark` and
// `1 / (0.3 dark)`.
struct Keyer {
    key_chroma: vec2<f32>,
    hue: vec2<f32>,
    similarity: f32,
    inv_softness: f32,
    bright: f32,
    inv_bright_ramp: f32,
    despill: f32,
    real_below: f32,
    inv_dark_range: f32,
}

struct Params {
    // Frame width and height in pixels.
    size: vec2<u32>,
    words_per_row: u32,
    flags: u32,
    keyer: Keyer,
    // Pixels per row of `keyed`. In a uniform, what follows a struct member starts a multiple
    // of 16 bytes after it.
    @align(16) keyed_pitch: u32,
    // Packed sRGB RGBA8 backdrop for FLAG_PLAIN: what the cloth shows where nothing is drawn.
    backdrop: u32,
    _pad: u32,
    // The exposure by brightest channel: exposure[c / 4][c % 4] is the linear light of
    // max(R, G, B) = c / 255 relative to the key's, `((c / 255 + 0.055) / (max(key) +
    // 0.055))^2.4`, computed in f64: a gather instead of a `pow` per pixel.
    exposure: array<vec4<f32>, 64>,
    // For FLAG_PLAIN: the backdrop in linear light, and the exact sRGB decode of every 8-bit
    // code, srgb_to_linear[c / 4][c % 4], as in `composite.wgsl`.
    backdrop_linear: vec4<f32>,
    srgb_to_linear: array<vec4<f32>, 64>,
    // The cloth's light across the frame relative to the key's (ClothLevels): a grid of
    // level_grid.x x level_grid.y cells, row-major, levels[i / 4][i % 4], bilinear between
    // cell centres; level_scale is cells per pixel each way. Cells are at least 32 pixels
    // wide, so a run spans at most two of the grid's intervals. A grid of one cell at 1 is the
    // key's light everywhere.
    level_grid: vec2<u32>,
    level_scale: vec2<f32>,
    levels: array<vec4<f32>, 48>,
}

const FLAG_SPECKS: u32 = 1u;
// Also write each pixel's finished word where nothing virtual is drawn into `plain` (the
// frame's output buffer, tight rows): the video on real pixels, the backdrop on the cloth,
// their linear-light blend on soft ones. The composite then runs only where meshes may land.
const FLAG_PLAIN: u32 = 2u;
const HALF_SQRT_3: f32 = 0.8660254037844386;
const INV_SQRT_3: f32 = 0.5773502691896258;
const SRGB_OFFSET: f32 = 0.055;
const RUN: u32 = 32u;

@group(0) @binding(0) var<uniform> params: Params;
// The pixel buffers are bound as vec4s, four pixels per element: a CPU rasteriser loads and
// stores storage buffers one lane at a time, so whole groups of four cost what one pixel
// would. Frames whose width is a multiple of 4 (every camera's) go four at a time; others one
// component at a time. The buffers are allocated in whole vec4s.
@group(0) @binding(1) var<storage, read> camera: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read_write> keyed: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read_write> mask: array<u32>;
@group(0) @binding(4) var<storage, read_write> plain: array<vec4<u32>>;

fn decode_code(code: u32) -> f32 {
    return params.srgb_to_linear[code >> 2u][code & 3u];
}

// log2_positive and exp2_clamped: `fast_math.wgsl`, appended.

// IEC 61966-2-1 encode of a linear value in [0, 1].
fn srgb_encode(c: vec3<f32>) -> vec3<f32> {
    let high = 1.055 * exp2_clamped(log2_positive(max(c, vec3<f32>(1e-30))) / 2.4) - SRGB_OFFSET;
    return select(high, c * 12.92, c <= vec3<f32>(0.0031308));
}

// The finished word of a keyed pixel with nothing drawn over it (`word`: despilled colour and
// matte): `m * video + (1 - m) * backdrop` in linear light, exactly the video or the backdrop
// where the matte is hard.
fn plain_word(word: u32) -> u32 {
    let a = word >> 24u;
    var out = select(word, params.backdrop, a == 0u);
    // A loop, not an `if`: lanes with a hard matte skip the blend.
    for (var soft = 0u; soft < select(0u, 1u, a != 0u && a != 255u); soft++) {
        let m = f32(a) / 255.0;
        let v = vec3<f32>(decode_code(word & 0xffu), decode_code((word >> 8u) & 0xffu),
            decode_code((word >> 16u) & 0xffu));
        let c = clamp(m * v + (1.0 - m) * params.backdrop_linear.rgb, vec3<f32>(0.0),
            vec3<f32>(1.0));
        out = pack4x8unorm(vec4<f32>(srgb_encode(c), 1.0));
    }
    return out;
}

// The keyer's scalars, copied from `params` by each invocation before any branch: a CPU
// rasteriser (lavapipe) loads a uniform once per SIMD chunk only where it knows the chunk's
// first lane is active, and lane by lane, as a gather, anywhere else (for every pixel here).
var<private> keyer: Keyer;

fn level(i: u32, j: u32) -> f32 {
    let at = j * params.level_grid.x + i;
    return params.levels[at >> 2u][at & 3u];
}

// The grid coordinate of pixel `p`'s centre along an axis of `cells` cells, clamped to the
// outer centres, and the first of the two cells it lies between.
fn grid_at(p: u32, scale: f32, cells: u32) -> vec2<f32> {
    let c = clamp((f32(p) + 0.5) * scale - 0.5, 0.0, f32(cells - 1u));
    return vec2<f32>(c, f32(min(u32(floor(c)), max(cells, 2u) - 2u)));
}

// The cloth's light along row `y` at column centre `i` of the grid.
fn row_level(i: u32, y: u32) -> f32 {
    let cells = params.level_grid;
    let g = grid_at(y, params.level_scale.y, cells.y);
    let j = u32(g.y);
    let ii = min(i, cells.x - 1u);
    return mix(level(ii, j), level(ii, min(j + 1u, cells.y - 1u)), g.x - g.y);
}

// 1 / the cloth's light at pixel `x` of a run whose first pixel lies in the grid's interval
// `i0`, with `knots` the row's light at column centres i0, i0 + 1 and i0 + 2.
fn inv_level(x: u32, i0: u32, knots: vec3<f32>) -> f32 {
    let g = grid_at(x, params.level_scale.x, params.level_grid.x);
    let second = u32(g.y) > i0;
    let a = select(knots.x, knots.y, second);
    let b = select(knots.y, knots.z, second);
    return 1.0 / mix(a, b, g.x - g.y);
}

// Alpha and despilled colour of one packed sRGB pixel, packed as the output word, where the
// cloth's light is 1 / `inv_level` of the key's.
fn key_pixel(packed: u32, inv_level: f32) -> vec4<f32> {
    let e = vec3<f32>(
        f32(packed & 0xffu),
        f32((packed >> 8u) & 0xffu),
        f32((packed >> 16u) & 0xffu),
    ) / 255.0;
    let c = vec2<f32>(e.r - 0.5 * (e.g + e.b), HALF_SQRT_3 * (e.g - e.b));
    let hi = max(e.r, max(e.g, e.b));
    let lo = min(e.r, min(e.g, e.b));
    let q = c / (hi + SRGB_OFFSET);
    let d = length(q - keyer.key_chroma);
    let m = clamp((d - keyer.similarity) * keyer.inv_softness, 0.0, 1.0);
    let hi_code = max(packed & 0xffu, max((packed >> 8u) & 0xffu, (packed >> 16u) & 0xffu));
    let exposure = params.exposure[hi_code >> 2u][hi_code & 3u] * inv_level;
    let t_dark = clamp((exposure - keyer.real_below) * keyer.inv_dark_range, 0.0, 1.0);
    let t_bright = clamp((keyer.bright - lo) * keyer.inv_bright_ramp, 0.0, 1.0);
    let alpha = 1.0 - t_dark * t_bright * (1.0 - m);

    let h = keyer.hue;
    let along = dot(c, h);
    let across = c.y * h.x - c.x * h.y;
    let spill = max(along - abs(across) * INV_SQRT_3, 0.0) * keyer.despill;
    let shift = vec3<f32>(
        2.0 / 3.0 * h.x,
        -h.x / 3.0 + h.y * INV_SQRT_3,
        -h.x / 3.0 - h.y * INV_SQRT_3,
    );
    let rgb = clamp(e - spill * shift, vec3<f32>(0.0), vec3<f32>(1.0));
    return vec4<f32>(rgb, alpha);
}

@compute @workgroup_size(64, 1, 1)
fn cs_matte(@builtin(global_invocation_id) id: vec3<u32>) {
    keyer = params.keyer;
    let word = id.x;
    if (word >= params.words_per_row * params.size.y) {
        return;
    }
    let y = word / params.words_per_row;
    let x0 = (word % params.words_per_row) * RUN;
    let n = min(RUN, params.size.x - x0);
    let row = y * params.size.x;
    let keyed_row = y * params.keyed_pitch;
    var bits = 0u;
    // Loops, not `if`s, choose the path: a CPU rasteriser skips a loop no lane enters, where
    // it would run both sides of an `if` under a mask.
    let write_plain = (params.flags & FLAG_PLAIN) != 0u;
    // Runs start at multiples of 32 and keyed rows at multiples of 64 pixels, so with a width
    // that is a multiple of 4 every group of four is one element of each buffer.
    let aligned = (params.size.x & 3u) == 0u;
    let groups = select(0u, n >> 2u, aligned);
    let singles = select(n, 0u, aligned);
    let first = (row + x0) >> 2u;
    let keyed_first = (keyed_row + x0) >> 2u;
    // The cloth's light along this run, from the grid's columns around it.
    let i0 = u32(grid_at(x0, params.level_scale.x, params.level_grid.x).y);
    let knots = vec3<f32>(row_level(i0, y), row_level(i0 + 1u, y), row_level(i0 + 2u, y));
    for (var g = 0u; g < groups; g++) {
        let px = camera[first + g];
        var words = vec4<u32>(0u);
        for (var k = 0u; k < 4u; k++) {
            let out = key_pixel(px[k], inv_level(x0 + 4u * g + k, i0, knots));
            // pack4x8unorm rounds to nearest: floor(0.5 + 255 * clamp(x, 0, 1)).
            words[k] = pack4x8unorm(out);
            bits |= select(0u, 1u << (4u * g + k), out.a >= 0.5);
        }
        keyed[keyed_first + g] = words;
        for (var p = 0u; p < select(0u, 1u, write_plain); p++) {
            plain[first + g] = vec4<u32>(plain_word(words.x), plain_word(words.y),
                plain_word(words.z), plain_word(words.w));
        }
    }
    for (var i = 0u; i < singles; i++) {
        let at = row + x0 + i;
        let out = key_pixel(camera[at >> 2u][at & 3u], inv_level(x0 + i, i0, knots));
        let word = pack4x8unorm(out);
        let to = keyed_row + x0 + i;
        keyed[to >> 2u][to & 3u] = word;
        bits |= select(0u, 1u << i, out.a >= 0.5);
        for (var p = 0u; p < select(0u, 1u, write_plain); p++) {
            plain[at >> 2u][at & 3u] = plain_word(word);
        }
    }
    if ((params.flags & FLAG_SPECKS) != 0u) {
        mask[word] = bits;
    }
}

// Bits of the first `n` pixels of a word (n in 0..=32).
fn first_bits(n: u32) -> u32 {
    return select((1u << min(n, 31u)) - 1u, 0xffffffffu, n >= RUN);
}

@compute @workgroup_size(64, 1, 1)
fn cs_specks(@builtin(global_invocation_id) id: vec3<u32>) {
    let word = id.x;
    let wpr = params.words_per_row;
    if (word >= wpr * params.size.y) {
        return;
    }
    let y = word / wpr;
    let j = word % wpr;
    let x0 = j * RUN;
    let n = min(RUN, params.size.x - x0);
    // Pixels of this word in the frame, and those with a left / right neighbour in the frame.
    let valid = first_bits(n);
    let valid_left = valid & select(0xffffffffu, 0xfffffffeu, j == 0u);
    let valid_right = first_bits(n - 1u) | select(0u, 0x80000000u, n == RUN && x0 + RUN < params.size.x);

    var real1 = 0u;
    var real2 = 0u;
    var key1 = 0u;
    var key2 = 0u;
    var own = 0u;
    for (var dy = 0u; dy < 3u; dy++) {
        // Row y - 1 + dy, skipped outside the frame.
        if ((dy == 0u && y == 0u) || (dy == 2u && y + 1u >= params.size.y)) {
            continue;
        }
        let r = (y + dy - 1u) * wpr + j;
        let centre = mask[r];
        let prev = select(0u, mask[max(r, 1u) - 1u], j > 0u);
        let next = select(0u, mask[min(r + 1u, wpr * params.size.y - 1u)], j + 1u < wpr);
        // Bit i of `left` is pixel x0 + i - 1, of `right` pixel x0 + i + 1.
        let left = (centre << 1u) | (prev >> 31u);
        let right = (centre >> 1u) | (next << 31u);
        var neighbours = array<vec2<u32>, 3>(
            vec2<u32>(left, valid_left),
            vec2<u32>(centre, valid),
            vec2<u32>(right, valid_right),
        );
        for (var k = 0u; k < 3u; k++) {
            if (dy == 1u && k == 1u) {
                own = centre;
                continue;
            }
            let m = neighbours[k].x & neighbours[k].y;
            let not_m = ~neighbours[k].x & neighbours[k].y;
            // Saturating counts, bit by bit: "at least one" and "at least two" agreeing.
            real2 |= real1 & m;
            real1 |= m;
            key2 |= key1 & not_m;
            key1 |= not_m;
        }
    }
    // A pixel with at most one neighbour on its own side of the threshold is a speck.
    let to_key = own & valid & ~real2;
    let to_real = ~own & valid & ~key2;
    var flips = to_key | to_real;
    let row = y * params.keyed_pitch + x0;
    while (flips != 0u) {
        let i = firstTrailingBit(flips);
        flips &= flips - 1u;
        let index = row + i;
        let rgb = keyed[index >> 2u][index & 3u] & 0x00ffffffu;
        let word = select(rgb, rgb | 0xff000000u, ((to_real >> i) & 1u) != 0u);
        keyed[index >> 2u][index & 3u] = word;
        if ((params.flags & FLAG_PLAIN) != 0u) {
            let at = y * params.size.x + x0 + i;
            plain[at >> 2u][at & 3u] = plain_word(word);
        }
    }
}
