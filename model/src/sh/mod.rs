//! Captured environment light as basis lights: real spherical harmonics (SH) and median-cut
//! point lights, on the CPU, in f64.
//!
//! An equirectangular radiance map ([`EnvironmentMap`], DESIGN's direction convention and
//! per-texel solid angles) is projected onto real SH of order 0 to 4 ([`project()`]), optionally
//! windowed against ringing ([`Window`], with an automatic window that keeps irradiance
//! non-negative), turned into irradiance by Ramamoorthi & Hanrahan's equation 13 or the general
//! band convolution ([`mod@irradiance`]), and checked against the exact cosine integral of the map
//! ([`irradiance_error`]). For meshes, [`transfer`] precomputes self-shadowed diffuse transfer
//! per vertex (ray casts against a [`bvh::Bvh`]) and [`TransferCache`] keeps it on disk keyed by
//! the mesh's content. [`point_basis`] extracts the brightest light as directional lights by
//! median cut. The `mrdome sh` command and
//! `mrdome bench sh` are the tools crate's.
//!
//! Coefficient `i = l * l + l + m` (m from -l to l) holds band l, index m, so the first nine are
//! DESIGN's order L00, L1-1, L10, L11, L2-2, L2-1, L20, L21, L22.

pub mod basis;
pub mod bvh;
pub mod cache;
pub mod envmap;
pub mod irradiance;
pub mod live;
pub mod point_basis;
pub mod probes;
pub mod project;
pub mod transfer;
pub mod window;

#[cfg(test)]
mod tests;

use std::path::PathBuf;

pub use basis::{MAX_ORDER, ShCoefficients, coefficient_count, sh_basis};
pub use cache::{CacheOutcome, TransferCache};
pub use envmap::EnvironmentMap;
pub use irradiance::{
    IrradianceError, exact_irradiance, fibonacci_sphere, irradiance, irradiance_eq13,
    irradiance_error, luminance,
};
pub use point_basis::{DirectionalLight, PointsPlusSh, median_cut, points_plus_sh};
pub use project::{project, project_direct};
pub use transfer::{Transfer, TransferMesh, TransferParams};
pub use window::{ResolvedWindow, Window};

/// Why an environment map, a coefficient set or a mesh was refused.
#[derive(Debug, thiserror::Error)]
pub enum ShError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable Radiance .hdr file: {source}")]
    Decode {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("environment map is empty ({width}x{height}): it needs at least one texel")]
    Empty { width: u32, height: u32 },
    #[error(
        "environment map of {width}x{height} is too large (at most {max} texels)",
        max = envmap::MAX_TEXELS
    )]
    TooLarge { width: u32, height: u32 },
    #[error("environment map of {width}x{height} needs {expected} texels, got {actual}")]
    TexelCount {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error(
        "texel (x {x}, y {y}) has {what} {channel} radiance {value}: every texel must be finite and non-negative"
    )]
    BadTexel {
        x: u32,
        y: u32,
        channel: &'static str,
        what: &'static str,
        value: f32,
    },
    #[error("SH order {order} is not supported (0 to {MAX_ORDER})")]
    Order { order: usize },
    #[error("invalid SH coefficients: {0}")]
    Coefficients(String),
    #[error("invalid mesh for transfer: {0}")]
    Mesh(String),
    #[error("invalid parameter: {0}")]
    Parameter(String),
}

/// Ramamoorthi & Hanrahan's Grace Cathedral coefficients (`../shared/data/README.md`).
pub const GRACE_CATHEDRAL: [[f64; 3]; 9] = [
    [0.79, 0.44, 0.54],
    [0.39, 0.35, 0.60],
    [-0.34, -0.18, -0.27],
    [-0.29, -0.06, 0.01],
    [-0.11, -0.05, -0.12],
    [-0.26, -0.22, -0.47],
    [-0.16, -0.09, -0.15],
    [0.56, 0.21, 0.14],
    [0.21, -0.05, -0.30],
];
