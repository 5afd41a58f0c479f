//! Windowing SH coefficients against ringing: none, a fixed Hanning window, or the least
//! Hanning window that keeps irradiance non-negative everywhere (after Sloan, "Deringing
//! spherical harmonics", 2017).
//!
//! The Hanning window of width W scales band l by w_l = (1 + cos(pi l / W)) / 2 for l < W and by
//! 0 from l = W on; w_0 = 1 always, so the mean (and the DC irradiance pi L00 Y00) is kept. Wide
//! windows barely touch the coefficients; W = order + 1 is the usual fixed choice. The automatic
//! window searches t = 1 / W in (0, 1]: t = 0 is no window, t = 1 keeps only the DC term, whose
//! irradiance is non-negative whenever L00 is. Non-negativity is tested per channel at a dense
//! Fibonacci set of normals, then the lowest samples of up to eight distinct basins are refined
//! by a pattern search on the sphere, so a dip between the samples is not missed; a coarse scan
//! of t then bisection finds the least t.

use std::str::FromStr;

use glam::DVec3;

use super::ShError;
use super::basis::{MAX_ORDER, ShCoefficients, coefficient_count, sh_basis};
use super::irradiance::{fibonacci_sphere, irradiance_coefficients};

/// Normals in the dense set that non-negativity is first tested on.
pub const DENSE_NORMALS: usize = 2048;

/// How SH coefficients are windowed before use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Window {
    /// Used as projected.
    None,
    /// Hanning window of this width (W > 0).
    Hanning { width: f64 },
    /// The least Hanning window that keeps irradiance non-negative everywhere.
    Auto,
}

/// A window that is not `none`, `auto` or a Hanning width W > 0.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expected none, auto or a Hanning width W > 0, got {text:?}")]
pub struct WindowParseError {
    pub text: String,
}

impl FromStr for Window {
    type Err = WindowParseError;

    /// `none`, `auto`, or a Hanning width W > 0 such as `3` or `4.5`.
    fn from_str(s: &str) -> Result<Self, WindowParseError> {
        match s.trim() {
            "none" => Ok(Window::None),
            "auto" => Ok(Window::Auto),
            other => match other.parse::<f64>() {
                Ok(width) if width.is_finite() && width > 0.0 => Ok(Window::Hanning { width }),
                _ => Err(WindowParseError {
                    text: other.to_owned(),
                }),
            },
        }
    }
}

/// A window as applied: no window, or Hanning of a width.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ResolvedWindow {
    /// Hanning width, `None` for no window.
    pub hanning_width: Option<f64>,
}

impl std::fmt::Display for ResolvedWindow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.hanning_width {
            None => write!(f, "none"),
            Some(w) => write!(f, "Hanning W={w:.4}"),
        }
    }
}

/// Band weights of the Hanning window of `width` for bands 0..=order.
pub fn hanning_weights(width: f64, order: usize) -> Vec<f64> {
    (0..=order)
        .map(|l| {
            let l = l as f64;
            if l < width {
                0.5 * (1.0 + (std::f64::consts::PI * l / width).cos())
            } else {
                0.0
            }
        })
        .collect()
}

/// Applies `window` to radiance coefficients, resolving [`Window::Auto`].
///
/// # Errors
/// [`ShError::Parameter`] for a non-positive Hanning width, or for [`Window::Auto`] when no
/// window makes irradiance non-negative (only when L00 itself is negative in some channel).
pub fn apply(
    window: Window,
    radiance: &ShCoefficients,
) -> Result<(ShCoefficients, ResolvedWindow), ShError> {
    let hanning = |width: f64| {
        let w = ResolvedWindow {
            hanning_width: Some(width),
        };
        (
            radiance.scaled_by_band(&hanning_weights(width, radiance.order())),
            w,
        )
    };
    match window {
        Window::None => Ok((
            radiance.clone(),
            ResolvedWindow {
                hanning_width: None,
            },
        )),
        Window::Hanning { width } if width.is_finite() && width > 0.0 => Ok(hanning(width)),
        Window::Hanning { width } => Err(ShError::Parameter(format!(
            "Hanning width must be finite and positive, got {width}"
        ))),
        Window::Auto => {
            let probe = MinimumSearch::new(radiance);
            if probe.min_at(0.0) >= 0.0 {
                return Ok((
                    radiance.clone(),
                    ResolvedWindow {
                        hanning_width: None,
                    },
                ));
            }
            if probe.min_at(1.0) < 0.0 {
                return Err(ShError::Parameter(
                    "no window keeps irradiance non-negative: L00 is negative".into(),
                ));
            }
            const SCAN: usize = 32;
            let mut low = 0.0;
            let mut high = 1.0;
            for k in 1..=SCAN {
                let t = k as f64 / SCAN as f64;
                if probe.min_at(t) >= 0.0 {
                    high = t;
                    break;
                }
                low = t;
            }
            for _ in 0..40 {
                let mid = 0.5 * (low + high);
                if probe.min_at(mid) >= 0.0 {
                    high = mid;
                } else {
                    low = mid;
                }
            }
            Ok(hanning(1.0 / high))
        }
    }
}

/// The lowest irradiance (over normals and channels) of `radiance` and where it is.
pub fn min_irradiance(radiance: &ShCoefficients) -> (f64, [f64; 3]) {
    MinimumSearch::new(radiance).min_with_weights(&vec![1.0; radiance.order() + 1])
}

/// Irradiance coefficients and the basis at the dense normals, reused for every trial window.
struct MinimumSearch {
    conv: ShCoefficients,
    normals: Vec<[f64; 3]>,
    basis: Vec<[f64; coefficient_count(MAX_ORDER)]>,
}

impl MinimumSearch {
    fn new(radiance: &ShCoefficients) -> Self {
        let conv = irradiance_coefficients(radiance);
        let normals = fibonacci_sphere(DENSE_NORMALS);
        let basis = normals
            .iter()
            .map(|n| {
                let mut y = [0.0; coefficient_count(MAX_ORDER)];
                sh_basis(conv.order(), *n, &mut y);
                y
            })
            .collect();
        Self {
            conv,
            normals,
            basis,
        }
    }

    /// Lowest irradiance under the Hanning window with t = 1 / W (t = 0: none).
    fn min_at(&self, t: f64) -> f64 {
        let weights = if t <= 0.0 {
            vec![1.0; self.conv.order() + 1]
        } else {
            hanning_weights(1.0 / t, self.conv.order())
        };
        self.min_with_weights(&weights).0
    }

    fn min_with_weights(&self, weights: &[f64]) -> (f64, [f64; 3]) {
        let conv = self.conv.scaled_by_band(weights);
        let mut best = (f64::INFINITY, [0.0, 1.0, 0.0]);
        // Each channel on its own: the minimum over channels has flat parts (a channel that is
        // zero everywhere) that would stall the refinement.
        for channel in 0..3 {
            let eval = |basis: &[f64]| -> f64 {
                conv.as_slice()
                    .iter()
                    .zip(basis)
                    .map(|(c, y)| c[channel] * y)
                    .sum()
            };
            let mut order: Vec<(f64, usize)> = self
                .basis
                .iter()
                .enumerate()
                .map(|(i, y)| (eval(y), i))
                .collect();
            order.sort_by(|a, b| a.0.total_cmp(&b.0));
            let at = |n: [f64; 3]| {
                let mut y = [0.0; coefficient_count(MAX_ORDER)];
                sh_basis(conv.order(), n, &mut y);
                eval(&y)
            };
            // Moves must gain more than rounding noise, or a flat function (the DC term alone)
            // would be walked around forever.
            let scale: f64 = conv.as_slice().iter().map(|c| c[channel].abs()).sum();
            let gain = 1e-13 * scale;
            // Refine from the lowest samples of distinct basins (starts over 0.3 rad apart).
            let mut starts: Vec<[f64; 3]> = Vec::with_capacity(REFINED_STARTS);
            for &(value, i) in &order {
                if starts.len() == REFINED_STARTS {
                    break;
                }
                let n = self.normals[i];
                if starts
                    .iter()
                    .all(|s| DVec3::from(*s).dot(DVec3::from(n)) < START_SEPARATION.cos())
                {
                    starts.push(n);
                    let found = refine(&at, n, value, gain);
                    if found.0 < best.0 {
                        best = found;
                    }
                }
            }
        }
        best
    }
}

/// Most steps of one pattern search (a search from 0.05 rad to 1e-8 rad takes a few hundred).
const MAX_STEPS: usize = 20_000;

/// Local minima refined per channel, and how far apart their starting normals must be.
const REFINED_STARTS: usize = 8;
const START_SEPARATION: f64 = 0.3;

/// Pattern search for a local minimum of `f` on the unit sphere from `start`.
/// Only moves that lower `f` by more than `gain` count; at most [`MAX_STEPS`] trials.
fn refine(f: &impl Fn([f64; 3]) -> f64, start: [f64; 3], value: f64, gain: f64) -> (f64, [f64; 3]) {
    let (mut n, mut best) = (start, value);
    let mut step: f64 = 0.05;
    let mut trials = 0;
    while step > 1e-8 && trials < MAX_STEPS {
        trials += 1;
        let (t1, t2) = tangents(n);
        let mut moved = false;
        for (t, sign) in [(t1, 1.0), (t1, -1.0), (t2, 1.0), (t2, -1.0)] {
            let (s, c) = (sign * step).sin_cos();
            let trial = std::array::from_fn(|i| c * n[i] + s * t[i]);
            let v = f(trial);
            if v < best - gain {
                (n, best, moved) = (trial, v, true);
                break;
            }
        }
        if !moved {
            step *= 0.5;
        }
    }
    (best, n)
}

/// Two unit tangents of unit `n` (Duff et al.'s branchless frame).
pub(crate) fn tangents(n: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let sign = 1f64.copysign(n[2]);
    let a = -1.0 / (sign + n[2]);
    let b = n[0] * n[1] * a;
    (
        [1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]],
        [b, sign + n[1] * n[1] * a, -n[1]],
    )
}
