//! The real SH basis of DESIGN.md and a set of RGB coefficients.
//!
//! Y_l0 = K_l0 P_l(z); Y_lm = sqrt(2) K_lm P_l^m(z) cos(m phi) and Y_l,-m = sqrt(2) K_lm
//! P_l^m(z) sin(m phi) for m > 0, with K_lm = sqrt((2l + 1) / 4 pi (l - m)! / (l + m)!), phi
//! measured from +x towards +y and P_l^m the associated Legendre functions without the
//! Condon-Shortley phase, so that Y11 = +0.488603 x as DESIGN writes. The recurrence runs on
//! polynomials in (x, y, z): P_l^m(z) sin^m(theta) = Ptilde_l^m(z) * (sin theta)^m and
//! (sin theta)^m (cos m phi, sin m phi) = (Re, Im) (x + i y)^m, so no trigonometry is needed.
//! Tests pin l <= 2 to DESIGN's closed forms and all bands to orthonormality by exact quadrature.

use serde::{Deserialize, Serialize};

use super::ShError;

/// Highest SH order (band) supported: order 4 has 25 coefficients per colour.
pub const MAX_ORDER: usize = 4;

/// Coefficients per colour for SH of `order`: (order + 1)^2.
pub const fn coefficient_count(order: usize) -> usize {
    (order + 1) * (order + 1)
}

/// Index of band `l`, index `m` (-l..=l).
pub const fn index(l: usize, m: i64) -> usize {
    ((l * l + l) as i64 + m) as usize
}

/// The normalisation K_lm as above, for m >= 0.
fn k(l: usize, m: usize) -> f64 {
    let ratio: f64 = ((l - m + 1)..=(l + m)).map(|i| 1.0 / i as f64).product();
    ((2 * l + 1) as f64 / (4.0 * std::f64::consts::PI) * ratio).sqrt()
}

/// Normalisation factors of every (l, m >= 0) up to [`MAX_ORDER`], with the sqrt(2) of m > 0
/// folded in: `NORM[l][m]`.
fn norms() -> [[f64; MAX_ORDER + 1]; MAX_ORDER + 1] {
    std::array::from_fn(|l| {
        std::array::from_fn(|m| {
            if m > l {
                0.0
            } else if m == 0 {
                k(l, 0)
            } else {
                std::f64::consts::SQRT_2 * k(l, m)
            }
        })
    })
}

/// The factor [`sh_basis`] multiplies the associated Legendre polynomial P_l^|m| (times the
/// cosine or sine term) by for (l, m): K_lm, times sqrt(2) for m > 0. The mesh pass folds it
/// into the coefficients it uploads and runs the same recurrence.
pub fn normalisation(l: usize, m: usize) -> f64 {
    norms()[l][m]
}

/// Writes Y_i(d) for every i < (order + 1)^2 into `out` (d a unit vector, world coordinates).
///
/// # Panics
/// When `order` exceeds [`MAX_ORDER`] or `out` is shorter than [`coefficient_count`].
pub fn sh_basis(order: usize, d: [f64; 3], out: &mut [f64]) {
    assert!(order <= MAX_ORDER, "SH order above {MAX_ORDER}");
    assert!(out.len() >= coefficient_count(order), "output too short");
    let norm = norms();
    let [x, y, z] = d;
    // (c, s) = (Re, Im)(x + i y)^m.
    let (mut c, mut s) = (1.0, 0.0);
    // Ptilde_m^m = (2m - 1)!!.
    let mut p_mm = 1.0;
    for m in 0..=order {
        if m > 0 {
            (c, s) = (c * x - s * y, c * y + s * x);
            p_mm *= (2 * m - 1) as f64;
        }
        let (mut p_prev, mut p) = (0.0, p_mm);
        for l in m..=order {
            if l == m + 1 {
                (p_prev, p) = (p, z * (2 * m + 1) as f64 * p_mm);
            } else if l > m + 1 {
                let next =
                    ((2 * l - 1) as f64 * z * p - (l + m - 1) as f64 * p_prev) / (l - m) as f64;
                (p_prev, p) = (p, next);
            }
            let a = norm[l][m] * p;
            if m == 0 {
                out[index(l, 0)] = a;
            } else {
                out[index(l, m as i64)] = a * c;
                out[index(l, -(m as i64))] = a * s;
            }
        }
    }
}

/// The nine DESIGN closed forms (l <= 2), kept as the reference the recurrence is tested on.
pub fn sh_basis_order2_closed_form(d: [f64; 3]) -> [f64; 9] {
    let [x, y, z] = d;
    [
        0.282095,
        0.488603 * y,
        0.488603 * z,
        0.488603 * x,
        1.092548 * x * y,
        1.092548 * y * z,
        0.315392 * (3.0 * z * z - 1.0),
        1.092548 * x * z,
        0.546274 * (x * x - y * y),
    ]
}

/// SH coefficients of an RGB function on the sphere, in DESIGN's order, f64.
///
/// Serialises as `{"order": 2, "coefficients": [[r, g, b], ...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, try_from = "CoefficientsFile")]
pub struct ShCoefficients {
    order: usize,
    coefficients: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CoefficientsFile {
    order: usize,
    coefficients: Vec<[f64; 3]>,
}

impl TryFrom<CoefficientsFile> for ShCoefficients {
    type Error = ShError;

    fn try_from(file: CoefficientsFile) -> Result<Self, ShError> {
        Self::new(file.order, file.coefficients)
    }
}

impl ShCoefficients {
    /// Checked coefficients: `order` at most [`MAX_ORDER`], (order + 1)^2 finite RGB triples.
    ///
    /// # Errors
    /// [`ShError::Order`] or [`ShError::Coefficients`].
    pub fn new(order: usize, coefficients: Vec<[f64; 3]>) -> Result<Self, ShError> {
        if order > MAX_ORDER {
            return Err(ShError::Order { order });
        }
        if coefficients.len() != coefficient_count(order) {
            return Err(ShError::Coefficients(format!(
                "order {order} needs {} coefficients, got {}",
                coefficient_count(order),
                coefficients.len()
            )));
        }
        if let Some(i) = coefficients
            .iter()
            .position(|c| !c.iter().all(|v| v.is_finite()))
        {
            return Err(ShError::Coefficients(format!(
                "coefficient {i} is not finite"
            )));
        }
        Ok(Self {
            order,
            coefficients,
        })
    }

    /// All zero.
    ///
    /// # Errors
    /// [`ShError::Order`] above [`MAX_ORDER`].
    pub fn zeros(order: usize) -> Result<Self, ShError> {
        Self::new(order, vec![[0.0; 3]; coefficient_count(order)])
    }

    /// Reads the JSON that [`ShCoefficients::to_json`] writes.
    ///
    /// # Errors
    /// [`ShError::Coefficients`] for malformed JSON or an invalid set.
    pub fn from_json(text: &str) -> Result<Self, ShError> {
        serde_json::from_str(text).map_err(|err| ShError::Coefficients(err.to_string()))
    }

    /// `{"order": N, "coefficients": [[r, g, b], ...]}`, one coefficient per line.
    pub fn to_json(&self) -> String {
        let rows: Vec<String> = self
            .coefficients
            .iter()
            .map(|c| {
                let n: Vec<String> = c.iter().map(|v| serde_json::json!(v).to_string()).collect();
                format!("  [{}]", n.join(", "))
            })
            .collect();
        format!(
            "{{\"order\": {}, \"coefficients\": [\n{}\n]}}",
            self.order,
            rows.join(",\n")
        )
    }

    pub fn order(&self) -> usize {
        self.order
    }

    /// The (order + 1)^2 RGB coefficients in DESIGN's order.
    pub fn as_slice(&self) -> &[[f64; 3]] {
        &self.coefficients
    }

    /// Coefficient of band `l`, index `m`.
    ///
    /// # Panics
    /// When `l` exceeds the order or |m| exceeds l.
    pub fn get(&self, l: usize, m: i64) -> [f64; 3] {
        assert!(
            l <= self.order && m.unsigned_abs() as usize <= l,
            "no such coefficient"
        );
        self.coefficients[index(l, m)]
    }

    /// The first nine coefficients (order >= 2), as Ramamoorthi & Hanrahan's equation 13 uses.
    pub fn order2(&self) -> Option<[[f64; 3]; 9]> {
        self.coefficients.get(..9)?.try_into().ok()
    }

    /// Per channel, the sum of squares of band `l`'s coefficients (rotation invariant).
    pub fn band_energy(&self, l: usize) -> [f64; 3] {
        let band = &self.coefficients[l * l..coefficient_count(l)];
        std::array::from_fn(|c| band.iter().map(|v| v[c] * v[c]).sum())
    }

    /// The first `order` bands (`order` at most this set's).
    ///
    /// # Errors
    /// [`ShError::Order`] when asking for more bands than there are.
    pub fn truncated(&self, order: usize) -> Result<Self, ShError> {
        if order > self.order {
            return Err(ShError::Order { order });
        }
        Self::new(
            order,
            self.coefficients[..coefficient_count(order)].to_vec(),
        )
    }

    /// Band l scaled by `weights[l]` (a missing weight counts as 1).
    pub fn scaled_by_band(&self, weights: &[f64]) -> Self {
        let mut out = self.clone();
        for l in 0..=self.order {
            let w = weights.get(l).copied().unwrap_or(1.0);
            for c in &mut out.coefficients[l * l..coefficient_count(l)] {
                *c = c.map(|v| v * w);
            }
        }
        out
    }

    /// sum_i c_i Y_i(d): the function the coefficients represent, at unit direction `d`.
    pub fn evaluate(&self, d: [f64; 3]) -> [f64; 3] {
        let mut y = [0.0; coefficient_count(MAX_ORDER)];
        sh_basis(self.order, d, &mut y);
        let mut sum = [0.0; 3];
        for (c, yi) in self.coefficients.iter().zip(y) {
            for k in 0..3 {
                sum[k] += c[k] * yi;
            }
        }
        sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(d: [f64; 3]) -> [f64; 3] {
        let n = d.iter().map(|v| v * v).sum::<f64>().sqrt();
        d.map(|v| v / n)
    }

    #[test]
    fn recurrence_matches_design_closed_forms() {
        for d in [
            [0.3, -0.5, 0.8],
            [1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0],
            [-0.2, 0.9, 0.1],
        ] {
            let d = unit(d);
            let mut y = [0.0; 25];
            sh_basis(4, d, &mut y);
            for (i, want) in sh_basis_order2_closed_form(d).iter().enumerate() {
                // DESIGN's constants are rounded to six decimals.
                assert!(
                    (y[i] - want).abs() < 2e-6,
                    "Y{i} at {d:?}: {} vs {want}",
                    y[i]
                );
            }
            let mut low = [0.0; 9];
            sh_basis(2, d, &mut low);
            assert_eq!(low, y[..9], "lower orders are prefixes");
        }
    }

    #[test]
    fn bands_3_and_4_match_known_closed_forms() {
        let d = unit([0.4, -0.3, 0.7]);
        let [x, y, z] = d;
        let mut v = [0.0; 25];
        sh_basis(4, d, &mut v);
        let pi = std::f64::consts::PI;
        // Y30 = 1/4 sqrt(7/pi) (5z^3 - 3z); Y33 = 1/4 sqrt(35/2pi) x (x^2 - 3y^2);
        // Y4-4 = 3/4 sqrt(35/pi) xy (x^2 - y^2); Y40 = 3/16 sqrt(1/pi) (35z^4 - 30z^2 + 3).
        let checks = [
            (
                index(3, 0),
                0.25 * (7.0 / pi).sqrt() * (5.0 * z * z * z - 3.0 * z),
            ),
            (
                index(3, 3),
                0.25 * (35.0 / (2.0 * pi)).sqrt() * x * (x * x - 3.0 * y * y),
            ),
            (
                index(4, -4),
                0.75 * (35.0 / pi).sqrt() * x * y * (x * x - y * y),
            ),
            (
                index(4, 0),
                3.0 / 16.0 * (1.0 / pi).sqrt() * (35.0 * z.powi(4) - 30.0 * z * z + 3.0),
            ),
        ];
        for (i, want) in checks {
            assert!((v[i] - want).abs() < 1e-13, "Y[{i}] = {} vs {want}", v[i]);
        }
    }

    #[test]
    fn coefficients_round_trip_through_json_and_bad_sets_are_refused() {
        let c = ShCoefficients::new(
            1,
            vec![[1.0, 2.0, 3.0], [0.5, -0.25, 1e-20], [0.0; 3], [7.0; 3]],
        )
        .expect("valid");
        let json = c.to_json();
        assert!(json.starts_with("{\"order\": 1, \"coefficients\": [\n  [1.0, 2.0, 3.0],"));
        assert_eq!(ShCoefficients::from_json(&json).expect("parse"), c);
        for bad in [
            r#"{"order": 1, "coefficients": [[1, 2, 3]]}"#,
            r#"{"order": 5, "coefficients": []}"#,
            r#"{"order": 0, "coefficients": [[1, 2, 3]], "extra": 1}"#,
            r#"{"order": 0, "coefficients": [[1, 2]]}"#,
        ] {
            assert!(ShCoefficients::from_json(bad).is_err(), "{bad}");
        }
        assert!(ShCoefficients::new(0, vec![[f64::NAN, 0.0, 0.0]]).is_err());
        assert_eq!(c.truncated(0).expect("t").as_slice(), &[[1.0, 2.0, 3.0]]);
        assert!(c.truncated(2).is_err());
        assert_eq!(c.band_energy(1), [0.25 + 49.0, 0.0625 + 49.0, 1e-40 + 49.0]);
        assert_eq!(c.get(1, 1), [7.0; 3]);
    }
}
