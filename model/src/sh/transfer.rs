//! Precomputed radiance transfer for diffuse meshes: per vertex, the SH projection of the
//! visibility-masked clamped cosine, so that lighting a vertex is a dot product.
//!
//! Normalisation: T_i(p) = (1 / pi) integral over w of max(n . w, 0) V(p, w) Y_i(w) dw, with V
//! 1 where the ray from p towards w leaves the occluder and 0 where it hits it. A Lambertian
//! vertex of albedo rho under radiance L(w) = sum_i L_i Y_i(w) then reflects outgoing radiance
//! L_o = (rho / pi) integral L V max(n . w, 0) dw = rho sum_i L_i T_i. Unoccluded,
//! T_lm = A_l Y_lm(n) / pi (A_l the clamped-cosine bands of [`mod@super::irradiance`]).
//!
//! Estimator: cosine-weighted hemisphere samples about n (pdf cos / pi), so
//! T_i = (1 / N) sum_k V(w_k) Y_i(w_k); the unit square is stratified into s x s cells
//! (N = s^2, the sample count rounded up to a square), jittered by a SplitMix64 stream seeded
//! from the parameters' seed and the vertex index, and turned by a per-vertex random angle: the
//! result is deterministic and needs no crate's random-number algorithm to stay fixed.

use crate::rng::SplitMix64;
use glam::DVec3;

use super::ShError;
use super::basis::{MAX_ORDER, ShCoefficients, coefficient_count, sh_basis};
use super::bvh::Bvh;
use super::irradiance::CLAMPED_COSINE_BANDS;
use super::window::tangents;

/// A mesh to precompute transfer for: world-space positions, normals, a triangle list.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferMesh {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    indices: Vec<u32>,
}

impl TransferMesh {
    /// A checked mesh: one normal per position, whole triangles, indices in range, finite.
    ///
    /// # Errors
    /// [`ShError::Mesh`] naming what is wrong.
    pub fn new(
        positions: Vec<[f32; 3]>,
        normals: Vec<[f32; 3]>,
        indices: Vec<u32>,
    ) -> Result<Self, ShError> {
        if positions.len() != normals.len() {
            return Err(ShError::Mesh(format!(
                "{} positions but {} normals",
                positions.len(),
                normals.len()
            )));
        }
        if positions
            .iter()
            .chain(&normals)
            .flatten()
            .any(|v| !v.is_finite())
        {
            return Err(ShError::Mesh("a position or normal is not finite".into()));
        }
        if !indices.len().is_multiple_of(3)
            || indices.iter().any(|i| *i as usize >= positions.len())
        {
            return Err(ShError::Mesh("the triangle list is malformed".into()));
        }
        Ok(Self {
            positions,
            normals,
            indices,
        })
    }

    pub fn positions(&self) -> &[[f32; 3]] {
        &self.positions
    }

    pub fn normals(&self) -> &[[f32; 3]] {
        &self.normals
    }

    pub fn indices(&self) -> &[u32] {
        &self.indices
    }
}

/// The knobs of a transfer computation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TransferParams {
    /// SH order of the transfer vectors (0 to 4).
    pub order: usize,
    /// Visibility rays per vertex, rounded up to a square for stratification.
    pub samples: u32,
    /// Seed of the sample jitter.
    pub seed: u64,
}

impl Default for TransferParams {
    fn default() -> Self {
        Self {
            order: 2,
            samples: 256,
            seed: 0x6d72_646f_6d65,
        }
    }
}

impl TransferParams {
    /// Side of the stratification grid: ceil(sqrt(samples)), at least 1.
    pub fn strata(&self) -> u32 {
        let mut s = (f64::from(self.samples).sqrt() as u32).max(1);
        while s * s < self.samples {
            s += 1;
        }
        s
    }

    /// Rays actually cast per vertex: strata^2.
    pub fn sample_count(&self) -> u32 {
        self.strata() * self.strata()
    }
}

/// Per-vertex transfer vectors: `coefficient_count(order)` f32 per vertex, vertex-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Transfer {
    pub order: usize,
    /// Rays cast per vertex.
    pub samples: u32,
    pub coefficients: Vec<f32>,
}

impl Transfer {
    /// Self-shadowed transfer of every vertex of `mesh`, the mesh its own occluder.
    ///
    /// # Errors
    /// [`ShError::Order`] or [`ShError::Parameter`] for zero samples.
    pub fn compute(mesh: &TransferMesh, params: &TransferParams) -> Result<Self, ShError> {
        let positions: Vec<[f64; 3]> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
        let normals: Vec<[f64; 3]> = mesh.normals.iter().map(|n| n.map(f64::from)).collect();
        let bvh = Bvh::new(&positions, &mesh.indices)?;
        Self::compute_at(&bvh, ray_offset(&positions), &positions, &normals, params)
    }

    /// Transfer at arbitrary points (normals need not be unit; a zero normal gets zero
    /// transfer), occluded by `occluder`: the general form, e.g. a phantom floor's vertices
    /// under a virtual object. Rays start `offset` along the normal from each point.
    ///
    /// # Errors
    /// [`ShError::Order`], or [`ShError::Parameter`] for zero samples or mismatched lengths.
    pub fn compute_at(
        occluder: &Bvh,
        offset: f64,
        points: &[[f64; 3]],
        normals: &[[f64; 3]],
        params: &TransferParams,
    ) -> Result<Self, ShError> {
        if params.order > MAX_ORDER {
            return Err(ShError::Order {
                order: params.order,
            });
        }
        if params.samples == 0 || points.len() != normals.len() {
            return Err(ShError::Parameter(
                "transfer needs at least one sample and one normal per point".into(),
            ));
        }
        let count = coefficient_count(params.order);
        let strata = params.strata();
        let n_samples = params.sample_count();
        let mut coefficients = Vec::with_capacity(points.len() * count);
        let mut y = [0.0; coefficient_count(MAX_ORDER)];
        for (vertex, (p, n)) in points.iter().zip(normals).enumerate() {
            let n = DVec3::from(*n).normalize_or_zero();
            let mut sum = [0.0f64; coefficient_count(MAX_ORDER)];
            if n != DVec3::ZERO {
                let (t1, t2) = tangents(n.to_array());
                let (t1, t2) = (DVec3::from(t1), DVec3::from(t2));
                let origin = (DVec3::from(*p) + offset * n).to_array();
                let mut rng = SplitMix64::new(
                    params.seed ^ (vertex as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
                );
                let turn = std::f64::consts::TAU * rng.next_f64();
                for a in 0..strata {
                    for b in 0..strata {
                        let u1 = (f64::from(a) + rng.next_f64()) / f64::from(strata);
                        let u2 = (f64::from(b) + rng.next_f64()) / f64::from(strata);
                        let r = u1.sqrt();
                        let (s, c) = (std::f64::consts::TAU * u2 + turn).sin_cos();
                        let w = (r * c) * t1 + (r * s) * t2 + (1.0 - u1).max(0.0).sqrt() * n;
                        let w = w.to_array();
                        if !occluder.occluded(origin, w, 0.0, f64::INFINITY) {
                            sh_basis(params.order, w, &mut y);
                            for (s, yi) in sum.iter_mut().zip(&y[..count]) {
                                *s += yi;
                            }
                        }
                    }
                }
            }
            let scale = 1.0 / f64::from(n_samples);
            coefficients.extend(sum[..count].iter().map(|s| (s * scale) as f32));
        }
        Ok(Self {
            order: params.order,
            samples: n_samples,
            coefficients,
        })
    }

    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.coefficients.len() / coefficient_count(self.order)
    }

    pub fn is_empty(&self) -> bool {
        self.coefficients.is_empty()
    }

    /// The transfer vector of vertex `i`.
    ///
    /// # Panics
    /// Past the last vertex.
    pub fn vertex(&self, i: usize) -> &[f32] {
        let count = coefficient_count(self.order);
        &self.coefficients[i * count..(i + 1) * count]
    }

    /// Outgoing radiance rho sum_i L_i T_i of vertex `i` (bands beyond the shorter set are 0).
    pub fn radiance(&self, i: usize, lighting: &ShCoefficients, albedo: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (l, t) in lighting.as_slice().iter().zip(self.vertex(i)) {
            for c in 0..3 {
                out[c] += l[c] * f64::from(*t);
            }
        }
        std::array::from_fn(|c| albedo[c] * out[c])
    }

    /// The exact unoccluded transfer A_l Y_lm(n) / pi at unit normal `n`.
    pub fn unoccluded(order: usize, n: [f64; 3]) -> Vec<f64> {
        let mut y = [0.0; coefficient_count(MAX_ORDER)];
        sh_basis(order.min(MAX_ORDER), n, &mut y);
        (0..coefficient_count(order.min(MAX_ORDER)))
            .map(|i| {
                let l = (i as f64).sqrt() as usize;
                CLAMPED_COSINE_BANDS[l] * y[i] / std::f64::consts::PI
            })
            .collect()
    }
}

/// How far along the normal rays start: 1e-4 of the mesh's bounding-box diagonal.
pub fn ray_offset(positions: &[[f64; 3]]) -> f64 {
    let (min, max) = positions.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(DVec3::from(*p)), hi.max(DVec3::from(*p))),
    );
    let diagonal = (max - min).length();
    if diagonal.is_finite() {
        1e-4 * diagonal
    } else {
        0.0
    }
}

/// sqrt(sum (a - b)^2 / sum b^2).
pub fn relative_rms(a: &[f32], b: &[f32]) -> f64 {
    let (num, den) = a.iter().zip(b).fold((0.0, 0.0), |(n, d), (x, y)| {
        let (x, y) = (f64::from(*x), f64::from(*y));
        (n + (x - y) * (x - y), d + y * y)
    });
    if den > 0.0 {
        (num / den).sqrt()
    } else {
        num.sqrt()
    }
}
