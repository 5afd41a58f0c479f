//! Fisheye cameras and the domemaster: the f64 reference mappings between pixels and directions
//! that a fisheye pose and a dome render are held to.
//!
//! Conventions are those of `PROTOCOL.md` and [`Pose`](crate::Pose): a camera looks along -z
//! of its own frame with +x right and +y up; pixel column `i` spans `[i, i + 1)` so its centre is
//! at `u = i + 0.5`, rows likewise, and row 0 is the top. Angles are radians unless a name says
//! degrees. A pose's [`Lens`](crate::Lens) is checked and mapped through these
//! ([`Pose::fisheye`](crate::Pose::fisheye)).
//!
//! - [`FisheyeModel`] is a lens model's parameters: equidistant (`r = f θ`) or Kannala–Brandt
//!   exactly as OpenCV's `cv::fisheye` module defines it. [`FisheyeCamera`] is a model checked
//!   for a field of view, with `project` (camera-frame direction to pixel) and `unproject`
//!   (pixel to unit direction), the Kannala–Brandt inverse by a safeguarded Newton's method.
//! - [`Domemaster`] is the square azimuthal-equidistant dome image of planetarium software
//!   (Paul Bourke's domemaster, SGCT's fisheye output): zenith at the centre, the audience's
//!   front at the bottom centre, `direction` and `pixel` between its pixels and directions in
//!   the dome eye's frame.
//!
//! θ is always the angle between a direction and the model's axis: the optical axis -z for a
//! camera, the centre direction for a domemaster. Both map θ to a radius in the image and keep
//! the direction's azimuth, so every mapping here is a radial function plus an azimuth.

/// Largest focal length accepted, in pixels: the bound `PROTOCOL.md` sets for pinhole
/// intrinsics.
pub const MAX_FISHEYE_FOCAL_PX: f64 = 1.0e6;

/// Largest magnitude of a principal point coordinate accepted, in pixels: the bound
/// `PROTOCOL.md` sets for pinhole intrinsics.
pub const MAX_FISHEYE_PRINCIPAL_PX: f64 = 1.0e7;

/// A camera's field of view must be above 0 and below this many degrees: at 360 the ray straight
/// back (θ = π) would be the whole rim of the image, with no azimuth to place it by.
pub const MAX_CAMERA_FOV_DEGREES: f64 = 360.0;

/// Smallest domemaster field of view accepted, in degrees (a hemisphere).
pub const MIN_DOME_FOV_DEGREES: f64 = 180.0;

/// Largest domemaster field of view accepted, in degrees.
pub const MAX_DOME_FOV_DEGREES: f64 = 250.0;

/// Largest domemaster tilt accepted either way, in degrees.
pub const MAX_DOME_TILT_DEGREES: f64 = 90.0;

/// Largest domemaster side accepted, in pixels.
pub const MAX_DOMEMASTER_SIZE: u32 = 8192;

/// Most Newton steps the Kannala–Brandt inverse takes before it falls back to bisection.
pub const MAX_NEWTON_ITERATIONS: u32 = 20;

/// The Kannala–Brandt inverse has converged when a Newton step moves θ by at most this much
/// relative to θ (or the residual is already at rounding level). Newton's method converges
/// quadratically, so the step after one this small changes nothing that f64 holds.
pub const NEWTON_TOLERANCE: f64 = 1e-14;

/// Intervals of the grid on which a Kannala–Brandt model's `dθ_d/dθ` is checked to be positive
/// over `[0, θ_max]` (the end point is always one of the samples).
pub const MONOTONIC_GRID: u32 = 4096;

/// How far past the rim, relative to the rim's angle or radius, a direction or pixel is still
/// taken as on it, so that a point on the rim maps both ways despite rounding.
pub const RIM_TOLERANCE: f64 = 1e-12;

/// Bisection steps at most when Newton's method has not converged; 200 halvings take any
/// bracket within `[0, π]` below the spacing of f64s near θ.
const MAX_BISECTION_STEPS: u32 = 200;

/// Why a fisheye model or a domemaster was refused. Each message is safe to show a client and
/// names the value that was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FisheyeError {
    #[error("fisheye parameter {name} must be finite; it is {value}")]
    NonFinite { name: &'static str, value: f64 },
    #[error(
        "fisheye focal length {name} must be positive and at most {MAX_FISHEYE_FOCAL_PX} px; it is {value}"
    )]
    Focal { name: &'static str, value: f64 },
    #[error(
        "fisheye principal point {name} must be within {MAX_FISHEYE_PRINCIPAL_PX} px of 0; it is {value}"
    )]
    Principal { name: &'static str, value: f64 },
    #[error(
        "fisheye field of view must be finite, above 0 and below {MAX_CAMERA_FOV_DEGREES} degrees; it is {0}"
    )]
    CameraFov(f64),
    #[error(
        "Kannala-Brandt distortion k = {k:?} has no inverse within a {fov_degrees} degree field of view: theta_d stops increasing at theta = {theta_degrees} degrees (slope {slope})"
    )]
    NotMonotonic {
        k: [f64; 4],
        fov_degrees: f64,
        theta_degrees: f64,
        slope: f64,
    },
    #[error(
        "Kannala-Brandt distortion k = {k:?} overflows within a {fov_degrees} degree field of view"
    )]
    Overflow { k: [f64; 4], fov_degrees: f64 },
    #[error(
        "domemaster field of view must be finite and within {MIN_DOME_FOV_DEGREES}..={MAX_DOME_FOV_DEGREES} degrees; it is {0}"
    )]
    DomeFov(f64),
    #[error(
        "domemaster tilt must be finite and within -{MAX_DOME_TILT_DEGREES}..={MAX_DOME_TILT_DEGREES} degrees; it is {0}"
    )]
    DomeTilt(f64),
    #[error("domemaster size must be within 1..={MAX_DOMEMASTER_SIZE} px; it is {0}")]
    DomeSize(u32),
}

/// A fisheye lens model's parameters, in pixels of the image they describe and in our
/// conventions (principal point with pixel centres at `i + 0.5`). Check one for a field of view
/// with [`FisheyeCamera::new`] before mapping through it.
///
/// For a camera-frame direction `(x, y, z)`, let `θ = atan2(ρ, -z)` be its angle from the
/// optical axis, `ρ = sqrt(x² + y²)`, and `θ_d` the model's distorted angle ([`theta_d`]). The
/// pixel is
///
/// ```text
/// u = cx + fx * θ_d * x / ρ
/// v = cy - fy * θ_d * y / ρ        (fx = fy = f for equidistant)
/// ```
///
/// and the axis itself (ρ = 0) lands on `(cx, cy)`.
///
/// # Kannala–Brandt and OpenCV
///
/// OpenCV's `cv::fisheye` (`projectPoints`, `distortPoints`) takes a camera-frame point
/// `(a, b, c)` in *its* camera convention (looking along +z, +x right, +y down), forms the
/// pinhole coordinates `x' = a / c`, `y' = b / c`, `r = sqrt(x'² + y'²)`, `θ = atan(r)`,
/// `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, and returns the pixel
/// `(fx θ_d x' / r + cx_cv, fy θ_d y' / r + cy_cv)` (its skew `alpha` is taken as 0 here).
/// Between the two conventions:
///
/// - directions: OpenCV's `(a, b, c)` is our `(x, -y, -z)` (same right, opposite up and
///   forward), so OpenCV's θ is our `atan2(ρ, -z)` and `x' / r = x / ρ`, `y' / r = -y / ρ`;
/// - pixels: both have u to the right and v down, but OpenCV puts the centre of the top-left
///   pixel at `(0, 0)` where ours is at `(0.5, 0.5)`: `u = u_cv + 0.5`, `v = v_cv + 0.5`, so a
///   calibration's `cx_cv, cy_cv` are `cx = cx_cv + 0.5`, `cy = cy_cv + 0.5` here
///   ([`FisheyeModel::kannala_brandt_from_opencv`] does that shift); `fx, fy, k` are the same.
///
/// Together these give the formula above. OpenCV's `atan(r)` only covers θ < 90° (points in
/// front of the camera, c > 0); `atan2(ρ, -z)` is the same angle there and extends the model
/// to the wider fields of view that Kannala and Brandt's model is used for (as Kalibr's and
/// Basalt's KB4 cameras do).
///
/// [`theta_d`]: FisheyeModel::theta_d
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FisheyeModel {
    /// The ideal fisheye: `θ_d = θ`, so the image radius is `f θ`.
    Equidistant { f: f64, cx: f64, cy: f64 },
    /// OpenCV's fisheye model: `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`.
    KannalaBrandt {
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        k: [f64; 4],
    },
}

impl FisheyeModel {
    /// A Kannala–Brandt model from an OpenCV `cv::fisheye` calibration: camera matrix entries
    /// `fx, fy, cx, cy` and distortion `D = (k1, k2, k3, k4)` as OpenCV reports them. The
    /// principal point moves by half a pixel into our pixel convention (see the type's docs).
    pub fn kannala_brandt_from_opencv(fx: f64, fy: f64, cx: f64, cy: f64, k: [f64; 4]) -> Self {
        Self::KannalaBrandt {
            fx,
            fy,
            cx: cx + 0.5,
            cy: cy + 0.5,
            k,
        }
    }

    /// The distorted angle `θ_d` of a ray `theta` radians off the optical axis: the image
    /// radius in units of the focal length. `theta` itself for the equidistant model.
    pub fn theta_d(&self, theta: f64) -> f64 {
        match self {
            Self::Equidistant { .. } => theta,
            Self::KannalaBrandt { k, .. } => kb_theta_d(k, theta),
        }
    }

    /// `(fx, fy)`: the focal lengths of the radial mapping, pixels.
    pub fn focal(&self) -> (f64, f64) {
        match *self {
            Self::Equidistant { f, .. } => (f, f),
            Self::KannalaBrandt { fx, fy, .. } => (fx, fy),
        }
    }

    /// `(cx, cy)`.
    fn principal(&self) -> (f64, f64) {
        match *self {
            Self::Equidistant { cx, cy, .. } | Self::KannalaBrandt { cx, cy, .. } => (cx, cy),
        }
    }
}

/// `θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`, Horner in θ².
fn kb_theta_d(k: &[f64; 4], theta: f64) -> f64 {
    let s = theta * theta;
    theta * (1.0 + s * (k[0] + s * (k[1] + s * (k[2] + s * k[3]))))
}

/// `dθ_d/dθ = 1 + 3 k1 θ² + 5 k2 θ⁴ + 7 k3 θ⁶ + 9 k4 θ⁸`.
fn kb_slope(k: &[f64; 4], theta: f64) -> f64 {
    let s = theta * theta;
    1.0 + s * (3.0 * k[0] + s * (5.0 * k[1] + s * (7.0 * k[2] + s * (9.0 * k[3]))))
}

/// A [`FisheyeModel`] checked for a field of view: every parameter finite, focal lengths
/// positive, and `θ_d` strictly increasing over the field of view so that every pixel in the
/// image circle has exactly one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FisheyeCamera {
    model: FisheyeModel,
    fov_degrees: f64,
    max_theta: f64,
    /// `θ_d(max_theta)`: the image circle's radius in units of the focal length.
    max_theta_d: f64,
}

impl FisheyeCamera {
    /// Checks `model` for a full field of view of `fov_degrees` (the cone of directions within
    /// `fov_degrees / 2` of the optical axis).
    ///
    /// # Errors
    /// A [`FisheyeError`] naming the first value refused, in this order: a parameter not
    /// finite, the field of view not finite or outside `(0, 360)` degrees, a focal length not in
    /// `(0, 1e6]` px, a principal point coordinate beyond `1e7` px, or a Kannala–Brandt `θ_d`
    /// that is not strictly increasing on `[0, θ_max]`: its slope is checked at
    /// [`MONOTONIC_GRID`] + 1 evenly spaced angles, `θ_max` included, and its values at them
    /// must increase.
    pub fn new(model: FisheyeModel, fov_degrees: f64) -> Result<Self, FisheyeError> {
        let (fx, fy) = model.focal();
        let (cx, cy) = model.principal();
        let (focals, k) = match model {
            FisheyeModel::Equidistant { f, .. } => (vec![("f", f)], None),
            FisheyeModel::KannalaBrandt { k, .. } => (vec![("fx", fx), ("fy", fy)], Some(k)),
        };
        let mut finite = focals.clone();
        finite.extend([("cx", cx), ("cy", cy)]);
        if let Some(k) = k {
            finite.extend([("k1", k[0]), ("k2", k[1]), ("k3", k[2]), ("k4", k[3])]);
        }
        if let Some(&(name, value)) = finite.iter().find(|(_, v)| !v.is_finite()) {
            return Err(FisheyeError::NonFinite { name, value });
        }
        if !(fov_degrees.is_finite() && fov_degrees > 0.0 && fov_degrees < MAX_CAMERA_FOV_DEGREES) {
            return Err(FisheyeError::CameraFov(fov_degrees));
        }
        if let Some(&(name, value)) = focals
            .iter()
            .find(|(_, f)| !(*f > 0.0 && *f <= MAX_FISHEYE_FOCAL_PX))
        {
            return Err(FisheyeError::Focal { name, value });
        }
        if let Some(&(name, value)) = [("cx", cx), ("cy", cy)]
            .iter()
            .find(|(_, c)| c.abs() > MAX_FISHEYE_PRINCIPAL_PX)
        {
            return Err(FisheyeError::Principal { name, value });
        }
        let max_theta = (0.5 * fov_degrees).to_radians();
        let max_theta_d = match k {
            None => max_theta,
            Some(k) => check_increasing(&k, max_theta, fov_degrees)?,
        };
        Ok(Self {
            model,
            fov_degrees,
            max_theta,
            max_theta_d,
        })
    }

    /// The model's parameters.
    pub fn model(&self) -> FisheyeModel {
        self.model
    }

    /// The full field of view, in degrees, as given to [`FisheyeCamera::new`].
    pub fn fov_degrees(&self) -> f64 {
        self.fov_degrees
    }

    /// Half the field of view: the largest angle from the optical axis that is imaged, radians.
    pub fn max_theta(&self) -> f64 {
        self.max_theta
    }

    /// The pixel `[u, v]` a camera-frame direction lands on (any length but zero). `None` for
    /// the zero vector, a non-finite one, or a direction more than [`max_theta`] off the axis
    /// (beyond [`RIM_TOLERANCE`]).
    ///
    /// [`max_theta`]: FisheyeCamera::max_theta
    pub fn project(&self, dir_camera: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = dir_camera;
        let rho = x.hypot(y);
        if !(rho.is_finite() && z.is_finite()) || (rho == 0.0 && z == 0.0) {
            return None;
        }
        let theta = rho.atan2(-z);
        if theta > self.max_theta * (1.0 + RIM_TOLERANCE) {
            return None;
        }
        let (fx, fy) = self.model.focal();
        let (cx, cy) = self.model.principal();
        if rho == 0.0 {
            return Some([cx, cy]);
        }
        let theta_d = self.model.theta_d(theta);
        Some([cx + fx * theta_d * x / rho, cy - fy * theta_d * y / rho])
    }

    /// The unit camera-frame direction that lands on pixel `[u, v]`, the inverse of
    /// [`FisheyeCamera::project`]. `None` outside the image circle (ellipse, where fx ≠ fy) of
    /// the field of view, beyond [`RIM_TOLERANCE`], or for non-finite coordinates.
    pub fn unproject(&self, uv: [f64; 2]) -> Option<[f64; 3]> {
        let (fx, fy) = self.model.focal();
        let (cx, cy) = self.model.principal();
        // The normalised image point, +y up: (θ_d x / ρ, θ_d y / ρ).
        let mx = (uv[0] - cx) / fx;
        let my = (cy - uv[1]) / fy;
        let theta_d = mx.hypot(my);
        if !theta_d.is_finite() || theta_d > self.max_theta_d * (1.0 + RIM_TOLERANCE) {
            return None;
        }
        if theta_d == 0.0 {
            return Some([0.0, 0.0, -1.0]);
        }
        let theta = match &self.model {
            FisheyeModel::Equidistant { .. } => theta_d,
            FisheyeModel::KannalaBrandt { k, .. } => {
                invert_theta_d(k, theta_d, self.max_theta, MAX_NEWTON_ITERATIONS).theta
            }
        };
        let (sin, cos) = theta.sin_cos();
        let s = sin / theta_d;
        Some([mx * s, my * s, -cos])
    }
}

/// Checks that `θ_d` is strictly increasing on `[0, max_theta]` and returns `θ_d(max_theta)`.
fn check_increasing(k: &[f64; 4], max_theta: f64, fov_degrees: f64) -> Result<f64, FisheyeError> {
    let mut previous = 0.0;
    for i in 0..=MONOTONIC_GRID {
        let theta = if i == MONOTONIC_GRID {
            max_theta
        } else {
            max_theta * f64::from(i) / f64::from(MONOTONIC_GRID)
        };
        let value = kb_theta_d(k, theta);
        let slope = kb_slope(k, theta);
        if !(value.is_finite() && slope.is_finite()) {
            return Err(FisheyeError::Overflow { k: *k, fov_degrees });
        }
        if slope <= 0.0 || (i > 0 && value <= previous) {
            return Err(FisheyeError::NotMonotonic {
                k: *k,
                fov_degrees,
                theta_degrees: theta.to_degrees(),
                slope,
            });
        }
        previous = value;
    }
    Ok(previous)
}

/// The result of inverting `θ_d(θ)`, with how it was reached (the counts are for the tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ThetaInverse {
    pub(crate) theta: f64,
    /// Newton steps taken (a safeguarded step that bisected counts as one).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) newton_iterations: u32,
    /// Steps that bisected the bracket instead of following Newton: inside the Newton loop
    /// where a step would leave the bracket, and the fallback once `max_newton` steps have
    /// not converged.
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) bisection_steps: u32,
}

/// Solves `θ_d(θ) = target` for θ in `[0, max_theta]`, where `θ_d` is strictly increasing
/// (checked by [`FisheyeCamera::new`]). Newton's method from θ = `target` (θ_d ≈ θ for the
/// distortions lenses have), kept inside a bracket that every residual narrows: a step that
/// would leave it bisects instead. Converged when a step is below [`NEWTON_TOLERANCE`] relative
/// to θ, or the residual is at rounding level; after `max_newton` steps without converging the
/// bracket is bisected to full precision. A target at or past `θ_d(max_theta)` (within the
/// rim tolerance) is one Newton step from `max_theta`, so the rim maps both ways.
pub(crate) fn invert_theta_d(
    k: &[f64; 4],
    target: f64,
    max_theta: f64,
    max_newton: u32,
) -> ThetaInverse {
    let done = |theta, newton_iterations, bisection_steps| ThetaInverse {
        theta,
        newton_iterations,
        bisection_steps,
    };
    if target <= 0.0 {
        return done(0.0, 0, 0);
    }
    let top = kb_theta_d(k, max_theta);
    if target >= top {
        let theta = max_theta + (target - top) / kb_slope(k, max_theta);
        return done(theta, u32::from(target > top), 0);
    }
    // Invariant: θ_d(lo) < target < θ_d(hi).
    let (mut lo, mut hi) = (0.0_f64, max_theta);
    let mut theta = target.min(max_theta);
    let mut bisection_steps = 0;
    for iteration in 1..=max_newton {
        let residual = kb_theta_d(k, theta) - target;
        if residual.abs() <= 4.0 * f64::EPSILON * target {
            return done(theta, iteration - 1, bisection_steps);
        }
        if residual < 0.0 {
            lo = lo.max(theta);
        } else {
            hi = hi.min(theta);
        }
        let slope = kb_slope(k, theta);
        let newton = theta - residual / slope;
        if newton == theta {
            return done(theta, iteration, bisection_steps);
        }
        if slope > 0.0 && newton > lo && newton < hi {
            let step = (newton - theta).abs();
            theta = newton;
            if step <= NEWTON_TOLERANCE * theta {
                return done(theta, iteration, bisection_steps);
            }
        } else {
            theta = 0.5 * (lo + hi);
            bisection_steps += 1;
        }
    }
    for _ in 0..MAX_BISECTION_STEPS {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if kb_theta_d(k, mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
        bisection_steps += 1;
    }
    done(0.5 * (lo + hi), max_newton, bisection_steps)
}

/// A domemaster: the square azimuthal-equidistant image a dome's projection system takes
/// (Paul Bourke's domemaster, SGCT's fisheye output), as seen from inside the dome.
///
/// The image circle is inscribed in the square: centre `(size / 2, size / 2)`, radius
/// `R = size / 2` for half the field of view. A pixel at distance `r` from the centre looks
/// `θ = (r / R) * fov / 2` away from the centre direction, at the azimuth it has in the image.
/// In the dome eye's frame (our camera conventions: +x right, +y up, -z the audience's front)
/// with no tilt, the centre looks straight up (+y), the bottom centre of the image is toward
/// the front (-z: on a 180° dome it is the horizon straight ahead), the top toward the back
/// (+z), the right of the image is +x and the left -x. That is, for an offset
/// `(p, q) = ((u, v) - centre) / R` (q down), `ρ = sqrt(p² + q²)`:
///
/// ```text
/// untilted direction = (sin θ * p / ρ,  cos θ,  -sin θ * q / ρ),  θ = ρ * fov / 2
/// ```
///
/// A tilt of `t` degrees turns the dome about +x so that its zenith leans toward the front: the
/// centre looks along `(0, cos t, -sin t)`, and every untilted direction `(x, y, z)` becomes
/// `(x, y cos t + z sin t, -y sin t + z cos t)`. Right and left stay on the horizon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Domemaster {
    size: u32,
    fov_degrees: f64,
    tilt_degrees: f64,
    /// Half the field of view, radians.
    half_fov: f64,
    /// `size / 2`: the image circle's radius and its centre's coordinates, pixels.
    radius: f64,
    cos_tilt: f64,
    sin_tilt: f64,
}

impl Domemaster {
    /// A domemaster `size` pixels square showing a `fov_degrees` dome tilted by
    /// `tilt_degrees` toward the front.
    ///
    /// # Errors
    /// A [`FisheyeError`] naming the value refused: `size` outside `1..=8192`, `fov_degrees`
    /// not finite or outside `180..=250`, `tilt_degrees` not finite or outside `-90..=90`.
    pub fn new(size: u32, fov_degrees: f64, tilt_degrees: f64) -> Result<Self, FisheyeError> {
        if !(1..=MAX_DOMEMASTER_SIZE).contains(&size) {
            return Err(FisheyeError::DomeSize(size));
        }
        if !(fov_degrees.is_finite()
            && (MIN_DOME_FOV_DEGREES..=MAX_DOME_FOV_DEGREES).contains(&fov_degrees))
        {
            return Err(FisheyeError::DomeFov(fov_degrees));
        }
        if !(tilt_degrees.is_finite() && tilt_degrees.abs() <= MAX_DOME_TILT_DEGREES) {
            return Err(FisheyeError::DomeTilt(tilt_degrees));
        }
        let (sin_tilt, cos_tilt) = tilt_degrees.to_radians().sin_cos();
        Ok(Self {
            size,
            fov_degrees,
            tilt_degrees,
            half_fov: (0.5 * fov_degrees).to_radians(),
            radius: 0.5 * f64::from(size),
            cos_tilt,
            sin_tilt,
        })
    }

    /// The image's side, pixels.
    pub fn size(&self) -> u32 {
        self.size
    }

    /// The dome's full field of view, degrees.
    pub fn fov_degrees(&self) -> f64 {
        self.fov_degrees
    }

    /// The dome's tilt toward the front, degrees.
    pub fn tilt_degrees(&self) -> f64 {
        self.tilt_degrees
    }

    /// The unit direction the image centre looks along: `(0, cos t, -sin t)`.
    pub fn centre_direction(&self) -> [f64; 3] {
        [0.0, self.cos_tilt, -self.sin_tilt]
    }

    /// The unit direction (dome eye's frame) pixel coordinates `(u, v)` look along. `None`
    /// outside the image circle (beyond [`RIM_TOLERANCE`]) or for non-finite coordinates.
    pub fn direction(&self, u: f64, v: f64) -> Option<[f64; 3]> {
        let p = (u - self.radius) / self.radius;
        let q = (v - self.radius) / self.radius;
        let rho = p.hypot(q);
        if !rho.is_finite() || rho > 1.0 + RIM_TOLERANCE {
            return None;
        }
        let [x, y, z] = if rho == 0.0 {
            [0.0, 1.0, 0.0]
        } else {
            let (sin, cos) = (rho * self.half_fov).sin_cos();
            let s = sin / rho;
            [p * s, cos, -q * s]
        };
        let (c, s) = (self.cos_tilt, self.sin_tilt);
        Some([x, y * c + z * s, -y * s + z * c])
    }

    /// The pixel coordinates `[u, v]` a direction in the dome eye's frame (any length but zero)
    /// lands on. `None` for the zero vector, a non-finite one, or a direction more than half the
    /// field of view from [`Domemaster::centre_direction`] (beyond [`RIM_TOLERANCE`]).
    pub fn pixel(&self, dir: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = dir;
        let (c, s) = (self.cos_tilt, self.sin_tilt);
        // Undo the tilt: into the frame where the centre is +y.
        let (y, z) = (y * c - z * s, y * s + z * c);
        let h = x.hypot(z);
        if !(h.is_finite() && y.is_finite()) || (h == 0.0 && y == 0.0) {
            return None;
        }
        let theta = h.atan2(y);
        if theta > self.half_fov * (1.0 + RIM_TOLERANCE) {
            return None;
        }
        if h == 0.0 {
            return Some([self.radius, self.radius]);
        }
        let r = self.radius * theta / self.half_fov;
        Some([self.radius + r * x / h, self.radius - r * z / h])
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use super::*;

    fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    fn norm(a: [f64; 3]) -> f64 {
        dot(a, a).sqrt()
    }

    /// The angle between two directions, accurate for small and large angles alike.
    fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
        norm(cross(a, b)).atan2(dot(a, b))
    }

    fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// `n` directions spread evenly over the sphere (a Fibonacci spiral).
    fn sphere(n: u32) -> impl Iterator<Item = [f64; 3]> {
        let golden = PI * (3.0 - 5.0_f64.sqrt());
        (0..n).map(move |i| {
            let i = f64::from(i);
            let y = 1.0 - 2.0 * (i + 0.5) / f64::from(n);
            let r = (1.0 - y * y).sqrt();
            let (s, c) = (i * golden).sin_cos();
            [r * c, y, r * s]
        })
    }

    const DOME_FOVS: [f64; 3] = [180.0, 210.0, 250.0];
    const DOME_TILTS: [f64; 3] = [0.0, 20.0, -15.0];

    #[test]
    fn domemaster_landmarks_land_on_hand_computed_pixels() {
        let size = 2048;
        let (side, c, r) = (2048.0, 1024.0, 1024.0);
        let mut worst_px = 0.0_f64;
        let mut worst_rad = 0.0_f64;
        for fov in DOME_FOVS {
            for tilt in DOME_TILTS {
                let dome = Domemaster::new(size, fov, tilt).expect("valid domemaster");
                let half = fov / 2.0;
                // The image radius grows by r / half pixels per degree away from the centre.
                let per_degree = r / half;
                let (t, h) = (f64::to_radians(tilt), f64::to_radians(half));
                // (name, direction, its angle from the centre in degrees, expected pixel)
                let within = |degrees: f64, pixel: [f64; 2]| (degrees <= half).then_some(pixel);
                let cases = [
                    ("centre", [0.0, t.cos(), -t.sin()], Some([c, c])),
                    // The zenith is `tilt` degrees behind the centre (up in the image).
                    ("zenith", [0.0, 1.0, 0.0], Some([c, c - per_degree * tilt])),
                    (
                        "front horizon",
                        [0.0, 0.0, -1.0],
                        within(90.0 - tilt, [c, c + per_degree * (90.0 - tilt)]),
                    ),
                    (
                        "back horizon",
                        [0.0, 0.0, 1.0],
                        within(90.0 + tilt, [c, c - per_degree * (90.0 + tilt)]),
                    ),
                    (
                        "right horizon",
                        [1.0, 0.0, 0.0],
                        Some([c + per_degree * 90.0, c]),
                    ),
                    (
                        "left horizon",
                        [-1.0, 0.0, 0.0],
                        Some([c - per_degree * 90.0, c]),
                    ),
                    ("nadir", [0.0, -1.0, 0.0], None),
                    (
                        "front rim",
                        [0.0, (t + h).cos(), -(t + h).sin()],
                        Some([c, side]),
                    ),
                    (
                        "back rim",
                        [0.0, (t - h).cos(), -(t - h).sin()],
                        Some([c, 0.0]),
                    ),
                    (
                        "right rim",
                        [h.sin(), h.cos() * t.cos(), -h.cos() * t.sin()],
                        Some([side, c]),
                    ),
                    (
                        "left rim",
                        [-h.sin(), h.cos() * t.cos(), -h.cos() * t.sin()],
                        Some([0.0, c]),
                    ),
                ];
                for (name, dir, expected) in cases {
                    let got = dome.pixel(dir);
                    let scaled = dome.pixel(dir.map(|d| 5.0 * d));
                    match (got, expected) {
                        (Some(got), Some(expected)) => {
                            let error = distance(got, expected);
                            assert!(
                                error <= 1e-9, // far inside the 0.5 px asked of a renderer
                                "fov {fov} tilt {tilt} {name}: {got:?} != {expected:?}"
                            );
                            let scaled = scaled.expect("length does not matter");
                            assert!(distance(scaled, expected) <= 1e-9, "{name} scaled");
                            worst_px = worst_px.max(error);
                            let back = dome.direction(expected[0], expected[1]).expect("on disc");
                            let off = angle(back, dir);
                            assert!(off <= 1e-12, "fov {fov} tilt {tilt} {name}: {off} rad");
                            worst_rad = worst_rad.max(off);
                        }
                        (None, None) => assert!(scaled.is_none()),
                        (got, expected) => {
                            panic!("fov {fov} tilt {tilt} {name}: {got:?}, expected {expected:?}")
                        }
                    }
                }
                assert_eq!(
                    dome.direction(0.0, 0.0),
                    None,
                    "the corner is outside the disc"
                );
                assert_eq!(dome.direction(side + 1e-6, c), None);
            }
        }
        eprintln!("domemaster landmarks: worst {worst_px:e} px, directions back {worst_rad:e} rad");
    }

    #[test]
    fn domemaster_at_210_degrees_tilted_20_matches_numbers_worked_by_hand() {
        // 2048 px, radius 1024 px for 105 degrees: 1024 / 105 px per degree.
        let dome = Domemaster::new(2048, 210.0, 20.0).expect("valid domemaster");
        let cases = [
            // Zenith: 20 degrees behind the centre, 1024 - 20 * 1024 / 105.
            ([0.0, 1.0, 0.0], Some([1024.0, 828.952_380_952_381])),
            // Horizon ahead: 70 degrees in front of the centre, 1024 + 70 * 1024 / 105.
            ([0.0, 0.0, -1.0], Some([1024.0, 1_706.666_666_666_666_7])),
            // Horizon to the right: 90 degrees to the right, 1024 + 90 * 1024 / 105.
            ([1.0, 0.0, 0.0], Some([1_901.714_285_714_285_8, 1024.0])),
            ([-1.0, 0.0, 0.0], Some([146.285_714_285_714_2, 1024.0])),
            // Horizon behind: 110 degrees from the centre, past the 105 degree rim.
            ([0.0, 0.0, 1.0], None),
        ];
        for (dir, expected) in cases {
            let got = dome.pixel(dir);
            match (got, expected) {
                (Some(got), Some(expected)) => {
                    assert!(distance(got, expected) <= 1e-9, "{dir:?}: {got:?}");
                }
                (got, expected) => assert_eq!(got, expected, "{dir:?}"),
            }
        }
    }

    #[test]
    fn domemaster_round_trips_over_the_whole_disc() {
        let mut worst_px = 0.0_f64;
        let mut worst_rad = 0.0_f64;
        for (size, stride) in [(512_u32, 1_u32), (8192, 13), (1001, 1)] {
            for fov in DOME_FOVS {
                for tilt in DOME_TILTS {
                    let dome = Domemaster::new(size, fov, tilt).expect("valid domemaster");
                    let r = 0.5 * f64::from(size);
                    let mut on_disc = 0_u32;
                    // Every `stride`th pixel centre, then points exactly on the rim.
                    let grid = (0..size).step_by(stride as usize).flat_map(|j| {
                        (0..size)
                            .step_by(stride as usize)
                            .map(move |i| [f64::from(i) + 0.5, f64::from(j) + 0.5])
                    });
                    let rim = (0..3600).map(|i| {
                        let (s, c) = (f64::from(i) / 3600.0 * 2.0 * PI).sin_cos();
                        [r + r * c, r + r * s]
                    });
                    for uv in grid.chain(rim) {
                        let inside = (uv[0] - r).hypot(uv[1] - r) <= r;
                        let Some(dir) = dome.direction(uv[0], uv[1]) else {
                            assert!(!inside, "{uv:?} is on the disc");
                            continue;
                        };
                        on_disc += 1;
                        assert!((norm(dir) - 1.0).abs() < 1e-15, "unit length");
                        let back = dome.pixel(dir).expect("a direction from the disc");
                        let error = distance(back, uv);
                        assert!(error <= 1e-9, "{size} {fov} {tilt} {uv:?}: {error} px");
                        worst_px = worst_px.max(error);
                    }
                    let side = f64::from(size.div_ceil(stride));
                    assert!(
                        f64::from(on_disc) > 0.75 * side * side,
                        "the disc was covered"
                    );

                    let centre = dome.centre_direction();
                    let half = f64::to_radians(fov / 2.0);
                    for dir in sphere(50_000) {
                        let off = angle(dir, centre);
                        let Some(uv) = dome.pixel(dir) else {
                            assert!(off > half - 1e-9, "{dir:?} is {off} rad from the centre");
                            continue;
                        };
                        assert!(off < half + 1e-9, "{dir:?} is beyond the rim");
                        let back = dome.direction(uv[0], uv[1]).expect("a pixel on the disc");
                        let error = angle(back, dir);
                        assert!(error <= 1e-9, "{size} {fov} {tilt} {dir:?}: {error} rad");
                        worst_rad = worst_rad.max(error);
                    }
                }
            }
        }
        eprintln!(
            "domemaster round trips: pixel worst {worst_px:e} px, direction worst {worst_rad:e} rad"
        );
    }

    #[test]
    fn domemaster_refuses_out_of_range_settings() {
        for fov in [179.9, 250.1, 0.0, 360.0, f64::NAN, f64::INFINITY, -180.0] {
            let error = Domemaster::new(1024, fov, 0.0).expect_err("fov out of range");
            assert!(matches!(error, FisheyeError::DomeFov(_)), "{fov}: {error}");
            assert!(error.to_string().contains(&fov.to_string()), "{error}");
        }
        for tilt in [90.5, -90.5, f64::NAN, f64::NEG_INFINITY] {
            let error = Domemaster::new(1024, 180.0, tilt).expect_err("tilt out of range");
            assert!(
                matches!(error, FisheyeError::DomeTilt(_)),
                "{tilt}: {error}"
            );
            assert!(error.to_string().contains(&tilt.to_string()), "{error}");
        }
        for size in [0, 8193, u32::MAX] {
            let error = Domemaster::new(size, 180.0, 0.0).expect_err("size out of range");
            assert_eq!(error, FisheyeError::DomeSize(size));
            assert!(error.to_string().contains(&size.to_string()), "{error}");
        }
        assert_eq!(
            Domemaster::new(0, 180.0, 0.0)
                .expect_err("zero size")
                .to_string(),
            "domemaster size must be within 1..=8192 px; it is 0"
        );
        for (size, fov, tilt) in [(1, 180.0, 90.0), (8192, 250.0, -90.0), (2048, 220.0, 0.0)] {
            let dome = Domemaster::new(size, fov, tilt).expect("in range");
            assert_eq!(
                (dome.size(), dome.fov_degrees(), dome.tilt_degrees()),
                (size, fov, tilt)
            );
        }
        let dome = Domemaster::new(64, 180.0, 0.0).expect("valid");
        assert_eq!(dome.pixel([0.0; 3]), None);
        assert_eq!(dome.pixel([f64::NAN, 1.0, 0.0]), None);
        assert_eq!(dome.direction(f64::NAN, 32.0), None);
    }

    /// Equidistant and Kannala–Brandt cameras of the shapes real lenses have, and stronger ones.
    fn cameras() -> Vec<(&'static str, FisheyeCamera)> {
        let kb = |fx, fy, cx, cy, k| FisheyeModel::KannalaBrandt { fx, fy, cx, cy, k };
        [
            (
                "equidistant 190",
                FisheyeModel::Equidistant {
                    f: 400.0,
                    cx: 640.0,
                    cy: 512.0,
                },
                190.0,
            ),
            (
                "equidistant 280",
                FisheyeModel::Equidistant {
                    f: 250.3,
                    cx: 611.7,
                    cy: 480.2,
                },
                280.0,
            ),
            (
                "KB calibrated 190",
                kb(285.7, 286.1, 424.3, 400.9, [-0.013, 0.004, -0.002, 0.0003]),
                190.0,
            ),
            (
                "KB calibrated 163",
                kb(
                    284.9,
                    286.2,
                    425.1,
                    398.7,
                    [-0.00626, 0.0421, -0.0407, 0.00778],
                ),
                163.0,
            ),
            (
                "KB strong barrel 220",
                kb(500.0, 480.0, 960.5, 540.5, [-0.2, 0.03, -0.002, 0.0]),
                220.0,
            ),
            (
                "KB strong pincushion 220",
                kb(200.0, 200.0, 640.0, 640.0, [0.3, 0.05, 0.0, 0.0]),
                220.0,
            ),
            (
                "KB nearly flat at the rim",
                kb(600.0, 600.0, 512.0, 512.0, [-0.5, 0.0, 0.0, 0.0]),
                93.0,
            ),
        ]
        .into_iter()
        .map(|(name, model, fov)| {
            (
                name,
                FisheyeCamera::new(model, fov).expect("a model with an inverse"),
            )
        })
        .collect()
    }

    #[test]
    fn equidistant_lands_on_hand_computed_pixels() {
        let model = FisheyeModel::Equidistant {
            f: 400.0,
            cx: 640.0,
            cy: 512.0,
        };
        let narrow = FisheyeCamera::new(model, 190.0).expect("valid");
        let wide = FisheyeCamera::new(model, 280.0).expect("valid");
        let quarter = 400.0 * PI / 4.0;
        let cases = [
            ([0.0, 0.0, -1.0], Some([640.0, 512.0])),
            // 90 degrees right and up: r = f * pi / 2, right and up in the image.
            ([1.0, 0.0, 0.0], Some([640.0 + 2.0 * quarter, 512.0])),
            ([0.0, 2.0, 0.0], Some([640.0, 512.0 - 2.0 * quarter])),
            // 45 degrees down.
            ([0.0, -1.0, -1.0], Some([640.0, 512.0 + quarter])),
            // 45 degrees toward -x and +y at once: the diagonal up-left.
            (
                [-1.0, 1.0, -2.0_f64.sqrt()],
                Some([
                    640.0 - quarter / 2.0_f64.sqrt(),
                    512.0 - quarter / 2.0_f64.sqrt(),
                ]),
            ),
            // 135 degrees: beyond 95, within 140.
            ([1.0, 0.0, 1.0], None),
            ([0.0, 0.0, 1.0], None),
            ([0.0, 0.0, 0.0], None),
        ];
        for (dir, expected) in cases {
            match (narrow.project(dir), expected) {
                (Some(got), Some(expected)) => {
                    assert!(distance(got, expected) < 1e-9, "{dir:?}: {got:?}");
                }
                (got, expected) => assert_eq!(got, expected, "{dir:?}"),
            }
        }
        let got = wide
            .project([1.0, 0.0, 1.0])
            .expect("135 degrees is within 140");
        assert!(distance(got, [640.0 + 3.0 * quarter, 512.0]) < 1e-9);
        assert_eq!(wide.project([0.0, 0.0, 1.0]), None);
        assert_eq!(narrow.max_theta(), 95.0_f64.to_radians());
        assert_eq!(narrow.fov_degrees(), 190.0);
        assert_eq!(narrow.model(), model);
    }

    #[test]
    fn kannala_brandt_matches_opencv_at_a_point_worked_by_hand() {
        // OpenCV calibration values (its pixel convention), and OpenCV's camera-frame point
        // (3, 4, 5): x' = 0.6, y' = 0.8, r = 1, theta = atan(1) = pi / 4,
        // theta_d = theta (1 + 0.1 theta^2 + 0.01 theta^4 + 0.001 theta^6 + 0.0001 theta^8)
        //         = 0.837029659532698,
        // u_cv = 300 * 0.6 * theta_d + 319.5 = 470.16533871588564,
        // v_cv = 310 * 0.8 * theta_d + 239.5 = 447.0833555641091
        // (cv2.fisheye.projectPoints gives the same to the last digit). In our frame that
        // point is (3, -4, -5) and our pixel centres are half a pixel further on.
        let k = [0.1, 0.01, 0.001, 0.0001];
        let model = FisheyeModel::kannala_brandt_from_opencv(300.0, 310.0, 319.5, 239.5, k);
        assert_eq!(
            model,
            FisheyeModel::KannalaBrandt {
                fx: 300.0,
                fy: 310.0,
                cx: 320.0,
                cy: 240.0,
                k
            }
        );
        assert!((model.theta_d(PI / 4.0) - 0.837_029_659_532_698).abs() < 1e-15);
        let camera = FisheyeCamera::new(model, 180.0).expect("valid");
        let expected = [470.665_338_715_885_64, 447.583_355_564_109_1];
        let got = camera.project([3.0, -4.0, -5.0]).expect("in view");
        assert!(distance(got, expected) < 1e-9, "{got:?}");
        let dir = camera.unproject(expected).expect("in the image");
        let truth = [3.0, -4.0, -5.0].map(|c: f64| c / 50.0_f64.sqrt());
        assert!(angle(dir, truth) < 1e-12, "{dir:?}");
        // A point up and to the left (OpenCV's -x, -y) lands up and to the left.
        let up_left = camera.project([-3.0, 4.0, -5.0]).expect("in view");
        assert!(distance(up_left, [640.0 - expected[0], 480.0 - expected[1]]) < 1e-9);
    }

    #[test]
    fn kannala_brandt_without_distortion_is_equidistant() {
        let kb = FisheyeCamera::new(
            FisheyeModel::KannalaBrandt {
                fx: 321.0,
                fy: 321.0,
                cx: 600.5,
                cy: 400.25,
                k: [0.0; 4],
            },
            200.0,
        )
        .expect("valid");
        let equidistant = FisheyeCamera::new(
            FisheyeModel::Equidistant {
                f: 321.0,
                cx: 600.5,
                cy: 400.25,
            },
            200.0,
        )
        .expect("valid");
        for dir in sphere(2000) {
            match (kb.project(dir), equidistant.project(dir)) {
                (Some(a), Some(b)) => assert!(distance(a, b) < 1e-9),
                (a, b) => assert_eq!(a, b),
            }
        }
    }

    #[test]
    fn cameras_round_trip_over_the_whole_image_circle() {
        for (name, camera) in cameras() {
            let (fx, fy) = camera.model().focal();
            let (cx, cy) = camera.model().principal();
            let rim = camera.max_theta_d;
            let mut worst_px = 0.0_f64;
            let mut worst_rad = 0.0_f64;
            let mut on_image = 0_u32;
            // A 601 x 601 grid over the image circle's bounding box, then its rim exactly.
            let n = 600;
            let grid = (0..=n).flat_map(|j| {
                (0..=n).map(move |i| {
                    let a = 2.0 * f64::from(i) / f64::from(n) - 1.0;
                    let b = 2.0 * f64::from(j) / f64::from(n) - 1.0;
                    [cx + a * fx * rim, cy + b * fy * rim]
                })
            });
            let edge = (0..3600).map(|i| {
                let (s, c) = (f64::from(i) / 3600.0 * 2.0 * PI).sin_cos();
                [cx + fx * rim * c, cy - fy * rim * s]
            });
            for uv in grid.chain(edge) {
                let inside = ((uv[0] - cx) / fx).hypot((uv[1] - cy) / fy) <= rim;
                let Some(dir) = camera.unproject(uv) else {
                    assert!(!inside, "{name}: {uv:?} is in the image circle");
                    continue;
                };
                on_image += 1;
                assert!((norm(dir) - 1.0).abs() < 1e-15, "{name}: unit length");
                let back = camera.project(dir).expect("a direction from the image");
                let error = distance(back, uv);
                assert!(error <= 1e-9, "{name} {uv:?}: {error} px");
                worst_px = worst_px.max(error);
            }
            assert!(
                f64::from(on_image) > 0.75 * 601.0 * 601.0,
                "{name}: covered"
            );

            let max_theta = camera.max_theta();
            let rim_directions = (0..3600).map(|i| {
                let (s, c) = (f64::from(i) / 3600.0 * 2.0 * PI).sin_cos();
                let (st, ct) = max_theta.sin_cos();
                [st * c, st * s, -ct]
            });
            for dir in sphere(200_000).chain(rim_directions) {
                let off = angle(dir, [0.0, 0.0, -1.0]);
                let Some(uv) = camera.project(dir) else {
                    assert!(off > max_theta - 1e-9, "{name}: {dir:?} is in view");
                    continue;
                };
                assert!(off < max_theta + 1e-9, "{name}: {dir:?} is out of view");
                let back = camera.unproject(uv).expect("a pixel in the image");
                let error = angle(back, dir);
                assert!(error <= 1e-9, "{name} {dir:?}: {error} rad");
                worst_rad = worst_rad.max(error);
            }
            eprintln!(
                "{name}: pixel -> direction -> pixel worst {worst_px:e} px, \
                 direction -> pixel -> direction worst {worst_rad:e} rad"
            );
        }
    }

    #[test]
    fn newton_converges_within_its_bound_up_to_the_rim() {
        for (name, camera) in cameras() {
            let FisheyeModel::KannalaBrandt { k, .. } = camera.model() else {
                continue;
            };
            let max_theta = camera.max_theta();
            let mut most = 0;
            let mut worst = 0.0_f64;
            // Evenly over the field of view, then ever closer to its edge, then the edge.
            let even = (0..=10_000).map(|i| max_theta * f64::from(i) / 10_000.0);
            let near_rim = (1..=48).map(|j| max_theta * (1.0 - 0.5_f64.powi(j)));
            for theta in even.chain(near_rim).chain([max_theta, 1e-9, 1e-300]) {
                let target = kb_theta_d(&k, theta);
                let inverse = invert_theta_d(&k, target, max_theta, MAX_NEWTON_ITERATIONS);
                assert_eq!(
                    inverse.bisection_steps, 0,
                    "{name} theta {theta}: {inverse:?}"
                );
                assert!(inverse.newton_iterations <= MAX_NEWTON_ITERATIONS);
                // The best any solver can do is the rounding of target over the slope.
                let bound = 1e-15_f64.max(16.0 * f64::EPSILON * target / kb_slope(&k, theta));
                let error = (inverse.theta - theta).abs();
                assert!(error <= bound, "{name} theta {theta}: {inverse:?}");
                most = most.max(inverse.newton_iterations);
                worst = worst.max(error);
            }
            eprintln!("{name}: at most {most} Newton iterations, worst theta error {worst:e} rad");
        }
    }

    #[test]
    fn the_inverse_bisects_when_newton_is_not_allowed_to_finish() {
        let k = [-0.2, 0.03, -0.002, 0.0];
        let max_theta = 110.0_f64.to_radians();
        for theta in [0.3, 1.0, 1.5, 1.9] {
            let target = kb_theta_d(&k, theta);
            for max_newton in [0, 1] {
                let inverse = invert_theta_d(&k, target, max_theta, max_newton);
                assert!(inverse.bisection_steps > 40, "{inverse:?}");
                assert!((inverse.theta - theta).abs() < 1e-13, "{inverse:?}");
            }
        }
    }

    #[test]
    fn cameras_refuse_bad_parameters() {
        let (fx, fy, cx, cy) = (300.0, 300.0, 320.0, 240.0);
        let k = [-0.013, 0.004, -0.002, 0.0003];
        let good = FisheyeModel::KannalaBrandt { fx, fy, cx, cy, k };
        FisheyeCamera::new(good, 190.0).expect("valid");

        // theta_d = theta (1 - 0.5 theta^2) turns over where 1 - 1.5 theta^2 = 0, at
        // theta = 46.9 degrees: a 90 degree field of view has an inverse, 100 does not.
        let folding = FisheyeModel::KannalaBrandt {
            fx,
            fy,
            cx,
            cy,
            k: [-0.5, 0.0, 0.0, 0.0],
        };
        FisheyeCamera::new(folding, 90.0).expect("increasing up to 45 degrees");
        let error = FisheyeCamera::new(folding, 100.0).expect_err("folds back at 46.9 degrees");
        let FisheyeError::NotMonotonic {
            theta_degrees,
            slope,
            ..
        } = error
        else {
            panic!("{error:?}")
        };
        let turn = (1.0_f64 / 1.5).sqrt().to_degrees();
        assert!(
            theta_degrees >= turn && theta_degrees < turn + 0.02,
            "{error}"
        );
        assert!(slope <= 0.0);
        let text = error.to_string();
        assert!(
            text.contains("-0.5") && text.contains("100 degree"),
            "{text}"
        );
        // A realistic model is still refused where its own polynomial turns over.
        let calibrated_fold = FisheyeModel::KannalaBrandt {
            k: [-0.2, 0.03, -0.002, 0.0],
            fx,
            fy,
            cx,
            cy,
        };
        FisheyeCamera::new(calibrated_fold, 220.0).expect("still increasing at 110 degrees");
        assert!(matches!(
            FisheyeCamera::new(calibrated_fold, 300.0),
            Err(FisheyeError::NotMonotonic { .. })
        ));
        let overflowing = FisheyeModel::KannalaBrandt {
            k: [0.0, 0.0, 0.0, f64::MAX],
            fx,
            fy,
            cx,
            cy,
        };
        assert!(matches!(
            FisheyeCamera::new(overflowing, 180.0),
            Err(FisheyeError::Overflow { .. })
        ));

        let kb = |fx, fy, cx, cy, k| FisheyeModel::KannalaBrandt { fx, fy, cx, cy, k };
        let with_k = |i: usize, value: f64| {
            let mut k = k;
            k[i] = value;
            kb(fx, fy, cx, cy, k)
        };
        let non_finite = [
            (kb(f64::NAN, fy, cx, cy, k), "fx"),
            (kb(fx, f64::INFINITY, cx, cy, k), "fy"),
            (kb(fx, fy, f64::NEG_INFINITY, cy, k), "cx"),
            (kb(fx, fy, cx, f64::NAN, k), "cy"),
            (with_k(0, f64::NAN), "k1"),
            (with_k(2, f64::INFINITY), "k3"),
            (with_k(3, f64::NAN), "k4"),
            (
                FisheyeModel::Equidistant {
                    f: f64::NAN,
                    cx,
                    cy,
                },
                "f",
            ),
        ];
        for (model, field) in non_finite {
            let error = FisheyeCamera::new(model, 180.0).expect_err("not finite");
            assert!(
                matches!(error, FisheyeError::NonFinite { name, .. } if name == field),
                "{field}: {error:?}"
            );
            assert!(error.to_string().contains(field), "{error}");
        }
        for (model, field) in [
            (kb(0.0, fy, cx, cy, k), "fx"),
            (kb(fx, -1.0, cx, cy, k), "fy"),
            (kb(2e6, fy, cx, cy, k), "fx"),
            (FisheyeModel::Equidistant { f: 0.0, cx, cy }, "f"),
            (FisheyeModel::Equidistant { f: -300.0, cx, cy }, "f"),
        ] {
            let error = FisheyeCamera::new(model, 180.0).expect_err("bad focal length");
            assert!(
                matches!(error, FisheyeError::Focal { name, .. } if name == field),
                "{field}: {error:?}"
            );
        }
        assert_eq!(
            FisheyeCamera::new(FisheyeModel::Equidistant { f: -300.0, cx, cy }, 180.0)
                .expect_err("negative")
                .to_string(),
            "fisheye focal length f must be positive and at most 1000000 px; it is -300"
        );
        assert!(matches!(
            FisheyeCamera::new(kb(fx, fy, 2e7, cy, k), 180.0),
            Err(FisheyeError::Principal { name: "cx", .. })
        ));
        for fov in [0.0, -10.0, 360.0, 400.0, f64::NAN, f64::INFINITY] {
            let error = FisheyeCamera::new(good, fov).expect_err("fov out of range");
            assert!(
                matches!(error, FisheyeError::CameraFov(_)),
                "{fov}: {error}"
            );
            assert!(error.to_string().contains(&fov.to_string()), "{error}");
        }
    }

    #[test]
    fn cameras_refuse_what_they_cannot_see() {
        for (name, camera) in cameras() {
            assert_eq!(camera.project([0.0; 3]), None, "{name}");
            assert_eq!(camera.project([f64::NAN, 0.0, -1.0]), None, "{name}");
            assert_eq!(
                camera.project([0.0, 0.0, 1.0]),
                None,
                "{name}: straight back"
            );
            assert_eq!(camera.unproject([f64::INFINITY, 0.0]), None, "{name}");
            let (fx, _) = camera.model().focal();
            let (cx, cy) = camera.model().principal();
            let outside = [cx + fx * camera.max_theta_d * (1.0 + 1e-9), cy];
            assert_eq!(camera.unproject(outside), None, "{name}: past the rim");
            let beyond = camera.max_theta() + 1e-9;
            let dir = [beyond.sin(), 0.0, -beyond.cos()];
            assert_eq!(
                camera.project(dir),
                None,
                "{name}: beyond the field of view"
            );
            let centre = camera.unproject([cx, cy]).expect("the axis");
            assert_eq!(centre, [0.0, 0.0, -1.0]);
        }
    }
}
