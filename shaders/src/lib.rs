//! Every WGSL shader of mrdome, one file per pipeline, embedded as text.
//!
//! The renderer builds its shader modules from these constants, so the binary never reads a
//! shader from disk; `tests/validate.rs` parses and validates each entry of [`ALL`] with naga
//! the way wgpu does, and checks that no `.wgsl` file in this folder is missing from [`ALL`]
//! or [`PARTS`] (code appended to the shaders that use it).

/// Mesh pass: transforms, two-sided Lambert diffuse from the scene's direct lights (shadowed,
/// [`LIGHTS`]), its SH environment irradiance (up to order 4) or precomputed transfer and
/// ambient, linear-light colour and coverage out. Entry points `vs_main`, `fs_main`.
pub const SCENE: &str = concat!(include_str!("scene.wgsl"), include_str!("lights.wgsl"));

/// Composite compute pass: Reinhard colour transfer of the render (or the video), linear-light
/// blend of the render over the camera frame, exact sRGB encode with rounding, packed RGBA8
/// out; [`COLOR_SPACE`] and [`FAST_MATH`] appended. Entry point `cs_main`, workgroup 16x16.
pub const COMPOSITE: &str = concat!(
    include_str!("composite.wgsl"),
    include_str!("color_space.wgsl"),
    include_str!("fast_math.wgsl")
);

/// Colour statistics, stage 1: per-invocation Welford l-alpha-beta moments of the camera frame
/// and the render over a strided grid, the camera frame read from a storage buffer (a user's
/// frame, where the composite reads it); [`COLOR_PARTIALS`], [`COLOR_SPACE`] and [`FAST_MATH`]
/// appended. Entry point `cs_main`, workgroup 64.
pub const COLOR_STATS: &str = concat!(
    include_str!("color_stats.wgsl"),
    include_str!("color_stats_buffer.wgsl"),
    include_str!("color_partials.wgsl"),
    include_str!("color_space.wgsl"),
    include_str!("fast_math.wgsl")
);

/// [`COLOR_STATS`] with the camera frame read from a texture, for frames larger than a storage
/// binding (stand-alone statistics).
pub const COLOR_STATS_TEXTURE: &str = concat!(
    include_str!("color_stats.wgsl"),
    include_str!("color_stats_texture.wgsl"),
    include_str!("color_partials.wgsl"),
    include_str!("color_space.wgsl"),
    include_str!("fast_math.wgsl")
);

/// Colour statistics, stage 2: Chan merge of the partials, temporal smoothing, and the
/// transfer's per-channel coefficients; [`COLOR_PARTIALS`] and [`COLOR_SPACE`] appended. Entry
/// point `cs_main`, one workgroup of 64.
pub const COLOR_REDUCE: &str = concat!(
    include_str!("color_reduce.wgsl"),
    include_str!("color_partials.wgsl"),
    include_str!("color_space.wgsl")
);

/// Chroma key compute pass: soft matte on normalised chroma with dark and bright guards,
/// spill suppression, speck clean-up; packed RGBA8 (despilled colour, matte in alpha) out.
/// Entry points `cs_matte` and `cs_specks`, workgroup 64, 32 pixels of a row per invocation.
pub const KEY: &str = concat!(include_str!("key.wgsl"), include_str!("fast_math.wgsl"));

/// Imposters: people as upright cards in the shared world, alpha-tested against their
/// silhouette, drawn depth only (for depth-aware compositing, and as shadow casters).
/// Entry points `vs_main`, `fs_main`.
pub const IMPOSTER: &str = include_str!("imposter.wgsl");

/// Silhouette capture: samples a user's keyed camera frame over the cards of the people that
/// camera sees best, into their layers of the imposter atlas. Entry point `cs_capture`,
/// workgroup 8x8.
pub const SILHOUETTE: &str = include_str!("silhouette.wgsl");

/// Phantom shadows: real surfaces' proxy geometry drawn into a shadow target, per vertex the
/// ratio of environment light with the virtual meshes to without. Entry points `vs_main`,
/// `fs_main`.
pub const PHANTOM: &str = concat!(include_str!("phantom.wgsl"), include_str!("lights.wgsl"));

/// Shadow maps: the meshes drawn depth only from a light, one array layer per map (a
/// directional light's, a spot's, or a face of a point light's cube). Entry point `vs_main`.
pub const SHADOW: &str = include_str!("shadow.wgsl");

/// Fire: the particles as upright flame sprites, additive, depth-tested against the meshes.
/// Entry points `vs_main`, `fs_main`.
pub const FIRE: &str = include_str!("fire.wgsl");

/// Direct lights (point and directional) with shadow-map lookups and PCF, appended to the
/// shaders that light surfaces ([`SCENE`], [`PHANTOM`]).
pub const LIGHTS: &str = include_str!("lights.wgsl");

/// Bit-level `log2_positive` and `exp2_clamped`, appended to the shaders that use them
/// ([`COMPOSITE`], [`COLOR_STATS`], [`KEY`]) rather than copied into each.
pub const FAST_MATH: &str = include_str!("fast_math.wgsl");

/// The l-alpha-beta matrices and LMS floor as pipeline constants, with their `mat3x3`
/// builders, appended to the shaders of the colour transfer ([`COMPOSITE`], [`COLOR_STATS`],
/// [`COLOR_STATS_TEXTURE`], [`COLOR_REDUCE`]), whose pipelines set every one of its constants.
pub const COLOR_SPACE: &str = include_str!("color_space.wgsl");

/// The `Moments` and `Partial` layout of the statistics' partials, appended to the shader that
/// writes them ([`COLOR_STATS`], [`COLOR_STATS_TEXTURE`]) and the one that merges them
/// ([`COLOR_REDUCE`]).
pub const COLOR_PARTIALS: &str = include_str!("color_partials.wgsl");

/// Fisheye warp: the cube faces drawn around a fisheye camera, resampled through a table of
/// taps (bilinear on premultiplied colour) into the camera's render, phantom-shadow and
/// phantom-light targets. Entry point `cs_main`, workgroup 8x8.
pub const WARP: &str = include_str!("warp.wgsl");

/// People in a fisheye camera's frame: the meshes' depth from its faces and its people's
/// cards ray-cast through the lens, as distances along each pixel's ray, depth only. Entry
/// points `vs_main`, `fs_meshes`, `fs_cards`.
pub const WARP_PEOPLE: &str = include_str!("warp_people.wgsl");

/// The 360-degree surround: the equirectangular map along each pixel's ray of a pinhole view,
/// into the view's backdrop target. Entry point `cs_main`, workgroup 8x8.
pub const SURROUND: &str = include_str!("surround.wgsl");

/// Files appended to shaders rather than pipelines of their own.
pub const PARTS: &[(&str, &str)] = &[
    ("fast_math.wgsl", FAST_MATH),
    ("lights.wgsl", LIGHTS),
    ("color_space.wgsl", COLOR_SPACE),
    ("color_partials.wgsl", COLOR_PARTIALS),
    (
        "color_stats_buffer.wgsl",
        include_str!("color_stats_buffer.wgsl"),
    ),
    (
        "color_stats_texture.wgsl",
        include_str!("color_stats_texture.wgsl"),
    ),
];

/// Every shader as (file name, source).
pub const ALL: &[(&str, &str)] = &[
    ("scene.wgsl", SCENE),
    ("composite.wgsl", COMPOSITE),
    ("color_stats.wgsl", COLOR_STATS),
    ("color_stats.wgsl", COLOR_STATS_TEXTURE),
    ("color_reduce.wgsl", COLOR_REDUCE),
    ("key.wgsl", KEY),
    ("imposter.wgsl", IMPOSTER),
    ("silhouette.wgsl", SILHOUETTE),
    ("phantom.wgsl", PHANTOM),
    ("shadow.wgsl", SHADOW),
    ("fire.wgsl", FIRE),
    ("warp.wgsl", WARP),
    ("warp_people.wgsl", WARP_PEOPLE),
    ("surround.wgsl", SURROUND),
];
