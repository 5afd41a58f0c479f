//! Imposters: how each tracked user appears in the shared world (CPU side, f64 reference).
//!
//! Every tracked user is stood in the world as an upright *card*: a vertical rectangle whose
//! bottom edge rests on the floor under their tracked headset, [`CARD_WIDTH_M`] wide and tall
//! enough to reach [`HEAD_ABOVE_EYES_M`] above their eyes. A card turns about the vertical only
//! so that its front faces whoever looks at it (billboarding about +y); its normal is always
//! horizontal.
//!
//! A card is textured with the user's silhouette (a [`TEXTURE_WIDTH`] x [`TEXTURE_HEIGHT`] alpha
//! texture, `u` across from the left edge as seen from the front, `v` down from the top). The
//! silhouette comes from the camera of another user that currently sees them best
//! ([`best_view`]: fresh frame, person wholly in frame, frontal and near), by projecting each
//! texel's world point on the card into that camera and sampling its chroma-key matte
//! ([`silhouette_reference`]). Where no camera sees a user, the card carries a generic
//! [`body_silhouette`] instead.
//!
//! Conventions are DESIGN.md's "Conventions every part shares": world right-handed, metres,
//! +y up; a camera looks along its own -z and projects with [`Pose::project`]; image row 0 is
//! the top and pixel `i` has its centre at `i + 0.5`. Everything here is written for clarity in
//! f64 and is the yardstick for any GPU path.

use glam::DVec3;
use mrdome_protocol::Pose;

/// Height of the top of a person's head above their eyes (the tracked headset position), m.
pub const HEAD_ABOVE_EYES_M: f64 = 0.15;
/// Card width, metres.
pub const CARD_WIDTH_M: f64 = 0.7;
/// Silhouette texture width of one card, in texels; `u` runs across the card.
pub const TEXTURE_WIDTH: u32 = 64;
/// Silhouette texture height of one card, in texels; `v` runs down from the top of the card.
pub const TEXTURE_HEIGHT: u32 = 128;
/// A frame older than this, in seconds, does not count as seeing anyone.
pub const MAX_VIEW_AGE_S: f64 = 0.5;

/// Shortest card, metres: a person tracked at or below the floor still gets a visible card.
const MIN_CARD_HEIGHT_M: f64 = 0.3;
/// Distances below this (metres) count as this in [`best_view`]'s score, so a camera right
/// on top of someone does not win by an unbounded margin.
const MIN_SCORE_DISTANCE_M: f64 = 0.5;

/// World up, +y.
const UP: [f64; 3] = [0.0, 1.0, 0.0];

/// An upright rectangle in the world: bottom edge on the floor, vertical, its normal horizontal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Card {
    /// Middle of the bottom edge, on the floor, world metres.
    pub bottom_center: [f64; 3],
    /// Unit, horizontal: from the left edge toward the right edge as seen from the front.
    pub right: [f64; 3],
    /// Width along [`Card::right`], metres.
    pub width: f64,
    /// Height along world +y, metres.
    pub height: f64,
}

impl Card {
    /// The card of a person whose eyes are at `eyes`, standing on the floor at height
    /// `floor_y`, turned about the vertical only so that its front faces `viewer`.
    ///
    /// Where the viewer is at the same x, z as the person (straight above or below, or
    /// coincident) the card faces +z. Height is `eyes.y + HEAD_ABOVE_EYES_M - floor_y`, at least
    /// 0.3 m; width is [`CARD_WIDTH_M`].
    pub fn facing(eyes: [f64; 3], floor_y: f64, viewer: [f64; 3]) -> Card {
        let height = (eyes[1] + HEAD_ABOVE_EYES_M - floor_y).max(MIN_CARD_HEIGHT_M);
        Card {
            bottom_center: [eyes[0], floor_y, eyes[2]],
            right: [1.0, 0.0, 0.0],
            width: CARD_WIDTH_M,
            height,
        }
        .turned_toward(viewer)
    }

    /// The same card (same place and size) turned about the vertical so that its front faces
    /// `point`; where `point` is straight above or below the card's centre it faces +z.
    pub fn turned_toward(&self, point: [f64; 3]) -> Card {
        let c = self.bottom_center;
        self.turned_along([point[0] - c[0], 0.0, point[2] - c[2]])
    }

    /// The same card turned about the vertical so that its front faces along `direction`
    /// (toward a light at infinity, say); +z where `direction` is vertical.
    pub fn turned_along(&self, direction: [f64; 3]) -> Card {
        let normal = normalize(DVec3::new(direction[0], 0.0, direction[2])).unwrap_or(DVec3::Z);
        // Seen from the front the viewer looks along -normal with +y up, so its right is
        // (-normal) x up = up x normal.
        Card {
            right: DVec3::from(UP).cross(normal).to_array(),
            ..*self
        }
    }

    /// The box the card can take up whichever way it turns: a vertical cylinder's bounds.
    pub fn reach_bounds(&self) -> ([f64; 3], [f64; 3]) {
        let [x, y, z] = self.bottom_center;
        let r = 0.5 * self.width;
        ([x - r, y, z - r], [x + r, y + self.height, z + r])
    }

    /// World point at texture coordinates (u, v) in `[0, 1]^2`: u = 0 left edge as seen from the
    /// front, v = 0 top of the card. Values outside `[0, 1]` extrapolate along the card's plane.
    pub fn point(&self, u: f64, v: f64) -> [f64; 3] {
        let across = (u - 0.5) * self.width;
        let up = (1.0 - v) * self.height;
        (DVec3::from(self.bottom_center) + DVec3::from(self.right) * across + DVec3::from(UP) * up)
            .to_array()
    }

    /// The four corners: top-left, top-right, bottom-right, bottom-left (as seen from the
    /// front).
    pub fn corners(&self) -> [[f64; 3]; 4] {
        [
            self.point(0.0, 0.0),
            self.point(1.0, 0.0),
            self.point(1.0, 1.0),
            self.point(0.0, 1.0),
        ]
    }

    /// Unit normal pointing to the front (horizontal): right x up.
    pub fn normal(&self) -> [f64; 3] {
        DVec3::from(self.right).cross(DVec3::from(UP)).to_array()
    }
}

/// People in virtual light: the f64 reference of what a virtual light (a flashlight, a fire, a
/// virtual spot) does to a real person's pixel inside their card's silhouette.
///
/// The video shows the person under the room's real light, so their albedo is estimated from
/// it: `albedo = min(video * pi / E_real, 1)` per channel, with `E_real` (the room's
/// irradiance at the card, [`room_irradiance`]) floored at [`REAL_IRRADIANCE_FLOOR`]. The
/// virtual lights then add `albedo * E_virtual / pi`, `E_virtual` being their irradiance at
/// the card's point with the card's normal, shadowed by the virtual scene. Real lights add
/// nothing: their light is in the video already. All of it is linear light.
pub fn relit_person(
    video: [f64; 3],
    real_irradiance: [f64; 3],
    virtual_irradiance: [f64; 3],
) -> [f64; 3] {
    let albedo = person_albedo(video, real_irradiance);
    std::array::from_fn(|c| video[c] + albedo[c] * virtual_irradiance[c] / std::f64::consts::PI)
}

/// The albedo the video shows under the room's light `real_irradiance`: `video * pi / E_real`,
/// `E_real` floored at [`REAL_IRRADIANCE_FLOOR`], at most 1 (a surface reflects no more than it
/// receives; a room darker than its scene says lights the person as if white).
pub fn person_albedo(video: [f64; 3], real_irradiance: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|c| {
        (video[c].max(0.0) * std::f64::consts::PI / real_irradiance[c].max(REAL_IRRADIANCE_FLOOR))
            .min(1.0)
    })
}

/// The smallest room irradiance an albedo is estimated against (linear, W/m^2 in the scene's
/// units): a scene that describes no real light at all still gives a finite albedo.
pub const REAL_IRRADIANCE_FLOOR: f64 = 1e-3;

/// The room's real irradiance at a point of a card with normal `n`, as the scene describes the
/// room's light to the virtual things: its ambient radiance (from every direction: `pi *
/// ambient`), its environment's irradiance E(n) (`environment`, already evaluated at `n`,
/// negative lobes clamped to 0), and the direct lights the room really has, unshadowed (their
/// shadows are in the video), each given as its irradiance at the point.
pub fn room_irradiance(
    ambient: [f64; 3],
    environment: [f64; 3],
    real_lights: impl IntoIterator<Item = [f64; 3]>,
) -> [f64; 3] {
    let mut e: [f64; 3] =
        std::array::from_fn(|c| std::f64::consts::PI * ambient[c] + environment[c].max(0.0));
    for light in real_lights {
        for c in 0..3 {
            e[c] += light[c];
        }
    }
    e
}

/// The room's light on a person apart from its direct lights, as the scene describes it to the
/// virtual things: its ambient radiance and its environment (the probe, or the latest live
/// capture). [`RoomLight::at`] is the first two terms of [`room_irradiance`] for a normal.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomLight {
    ambient: [f64; 3],
    /// The environment's irradiance coefficients A_l L_lm, when the scene has one.
    irradiance: Option<crate::sh::ShCoefficients>,
}

impl RoomLight {
    /// The light of `scene`: its ambient and its environment's probe.
    pub fn new(scene: &crate::scene::Scene) -> Self {
        let mut light = Self {
            ambient: scene.ambient.map(f64::from),
            irradiance: None,
        };
        if let Some(env) = &scene.environment {
            light.set_radiance(env.order, &env.radiance);
        }
        light
    }

    /// Follows a live capture: the environment's radiance coefficients (DESIGN's order) of
    /// `order`; coefficients of another count leave no environment term.
    pub fn set_radiance(&mut self, order: usize, radiance: &[[f64; 3]]) {
        self.irradiance = crate::sh::ShCoefficients::new(order, radiance.to_vec())
            .ok()
            .map(|r| crate::sh::irradiance::irradiance_coefficients(&r));
    }

    /// pi * ambient + E_environment(n) (negative lobes clamped to 0) at the unit normal `n`.
    pub fn at(&self, n: [f64; 3]) -> [f64; 3] {
        let environment = self.irradiance.as_ref().map_or([0.0; 3], |e| e.evaluate(n));
        room_irradiance(self.ambient, environment, [])
    }
}

/// How far toward a light a point of a card is moved before its shadow is looked up: half the
/// card's width and [`SHADOW_LIFT_MARGIN_M`]. The person's own card casts shadows in virtual
/// light, turned toward the light, through the same centre line: a point of the card facing the
/// viewer lies up to half a width behind it, and would otherwise be shadowed by its own body.
/// A virtual object nearer the person than this does not shadow them.
pub fn shadow_lift(card: &Card) -> f64 {
    0.5 * card.width + SHADOW_LIFT_MARGIN_M
}

/// Beyond half a card, how much further a card's point is moved toward a light for its shadow.
pub const SHADOW_LIFT_MARGIN_M: f64 = 0.05;

/// One candidate viewing camera: a user's latest camera pose and the age of that frame.
#[derive(Debug, Clone, Copy)]
pub struct View<Id> {
    /// Whose camera this is; returned by [`best_view`].
    pub id: Id,
    /// Where that frame was captured from.
    pub pose: Pose,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Seconds since that frame was captured.
    pub age_s: f64,
}

/// Which camera sees the person with eyes at `eyes` best.
///
/// Candidates are `views` (never the person themself: the caller leaves their own view out)
/// fresh enough (`age_s <= MAX_VIEW_AGE_S`; a non-finite age never is) whose image contains the
/// projections of the card's centre and of its top and bottom centres, with the card facing
/// that camera. Each scores (cosine between the camera's forward axis and the direction to the
/// card centre) / (distance to the card centre in metres, at least 0.5);
/// the highest score wins, ties to the first. `None` when nobody sees them.
pub fn best_view<Id: Copy>(eyes: [f64; 3], floor_y: f64, views: &[View<Id>]) -> Option<Id> {
    let mut best: Option<(Id, f64)> = None;
    for view in views {
        let Some(score) = view_score(eyes, floor_y, view) else {
            continue;
        };
        if best.is_none_or(|(_, top)| score > top) {
            best = Some((view.id, score));
        }
    }
    best.map(|(id, _)| id)
}

/// [`best_view`]'s score of one view, `None` where it does not see the person.
fn view_score<Id>(eyes: [f64; 3], floor_y: f64, view: &View<Id>) -> Option<f64> {
    // Written so that a NaN age is stale too.
    let fresh = view.age_s <= MAX_VIEW_AGE_S;
    if !fresh {
        return None;
    }
    let camera = view.pose.position.map(f64::from);
    let card = Card::facing(eyes, floor_y, camera);
    let (width, height) = (f64::from(view.width), f64::from(view.height));
    let in_image = |world: [f64; 3]| {
        view.pose
            .project(world)
            .is_some_and(|[x, y]| (0.0..=width).contains(&x) && (0.0..=height).contains(&y))
    };
    let centre = card.point(0.5, 0.5);
    if !(in_image(centre) && in_image(card.point(0.5, 0.0)) && in_image(card.point(0.5, 1.0))) {
        return None;
    }
    let to_centre = DVec3::from(centre) - DVec3::from(camera);
    let distance = to_centre.length();
    let direction = normalize(to_centre)?;
    let forward = normalize(DVec3::from(view.pose.rotate_to_world([0.0, 0.0, -1.0])))?;
    let score = forward.dot(direction) / distance.max(MIN_SCORE_DISTANCE_M);
    score.is_finite().then_some(score)
}

/// The silhouette texture of `card` as seen by `camera`.
///
/// The result is [`TEXTURE_WIDTH`] x [`TEXTURE_HEIGHT`], row-major, `v` down, values in `[0, 1]`.
/// For each texel centre `((i + 0.5) / TEXTURE_WIDTH, (j + 0.5) / TEXTURE_HEIGHT)` the card's
/// world point is projected with `camera`, and `matte` (`width` x `height`, row-major, 1 = real)
/// is sampled bilinearly at that pixel position, pixel centres at `+0.5`. A projection outside
/// the image (`[0, width) x [0, height)`) or behind the camera gives 0; inside, neighbours
/// beyond the edge clamp to the edge pixel.
///
/// # Panics
/// If `matte.len() != width * height`.
pub fn silhouette_reference(
    matte: &[f64],
    width: u32,
    height: u32,
    camera: &Pose,
    card: &Card,
) -> Vec<f64> {
    assert_eq!(
        matte.len(),
        width as usize * height as usize,
        "matte must be width x height"
    );
    let mut texture = Vec::with_capacity(texel_count());
    for j in 0..TEXTURE_HEIGHT {
        let v = (f64::from(j) + 0.5) / f64::from(TEXTURE_HEIGHT);
        for i in 0..TEXTURE_WIDTH {
            let u = (f64::from(i) + 0.5) / f64::from(TEXTURE_WIDTH);
            let alpha = camera
                .project(card.point(u, v))
                .map_or(0.0, |[x, y]| sample_bilinear(matte, width, height, x, y));
            texture.push(alpha);
        }
    }
    texture
}

/// Bilinear sample of `image` at pixel position (x, y), pixel centres at +0.5; 0 outside
/// `[0, width) x [0, height)`, clamp-to-edge for neighbours inside that.
fn sample_bilinear(image: &[f64], width: u32, height: u32, x: f64, y: f64) -> f64 {
    let (w, h) = (f64::from(width), f64::from(height));
    if !(x >= 0.0 && x < w && y >= 0.0 && y < h) {
        return 0.0;
    }
    let (sx, sy) = (x - 0.5, y - 0.5);
    let (x0, y0) = (sx.floor(), sy.floor());
    let (tx, ty) = (sx - x0, sy - y0);
    let at = |col: f64, row: f64| {
        let c = col.clamp(0.0, w - 1.0) as usize;
        let r = row.clamp(0.0, h - 1.0) as usize;
        image[r * width as usize + c]
    };
    let top = at(x0, y0) * (1.0 - tx) + at(x0 + 1.0, y0) * tx;
    let bottom = at(x0, y0 + 1.0) * (1.0 - tx) + at(x0 + 1.0, y0 + 1.0) * tx;
    (top * (1.0 - ty) + bottom * ty).clamp(0.0, 1.0)
}

/// Nominal card height (metres) that [`body_silhouette`]'s proportions are laid out on: a
/// person with eyes at 1.70 m.
const BODY_CARD_HEIGHT_M: f64 = 1.70 + HEAD_ABOVE_EYES_M;
/// Supersamples per texel along each axis in [`body_silhouette`] (anti-aliasing).
const BODY_SUPERSAMPLE: u32 = 4;

/// A body-shaped default silhouette for a card nobody sees.
///
/// [`TEXTURE_WIDTH`] x [`TEXTURE_HEIGHT`], row-major, `v` down; values are 0 or 1 with
/// anti-aliased edges about one texel wide (4 x 4 supersamples per texel). The figure is laid out
/// in metres on a nominal 0.7 m x 1.85 m card (eyes at 1.70 m): an elliptical head reaching the
/// top (about 0.2 of the card width across), neck, rounded shoulders over a torso tapering to the
/// hips, arms hanging at the sides, and two legs with a gap between them down to the bottom edge.
/// It is exactly symmetric about `u = 0.5` and covers about 45 % of the card.
pub fn body_silhouette() -> Vec<f64> {
    let n = BODY_SUPERSAMPLE;
    let columns = TEXTURE_WIDTH * n;
    let rows = TEXTURE_HEIGHT * n;
    let per_texel = f64::from(n * n);
    let mut texture = Vec::with_capacity(texel_count());
    for j in 0..TEXTURE_HEIGHT {
        for i in 0..TEXTURE_WIDTH {
            let mut inside = 0u32;
            for sj in 0..n {
                // Height above the floor of this supersample's centre.
                let row = j * n + sj;
                let y = (1.0 - (f64::from(row) + 0.5) / f64::from(rows)) * BODY_CARD_HEIGHT_M;
                for si in 0..n {
                    // Offset from the centre line, computed from the supersample index so that
                    // mirrored samples give exactly opposite values (exact symmetry).
                    let column = i * n + si;
                    let x = (f64::from(column) + 0.5 - 0.5 * f64::from(columns))
                        / f64::from(columns)
                        * CARD_WIDTH_M;
                    if in_body(x.abs(), y) {
                        inside += 1;
                    }
                }
            }
            texture.push(f64::from(inside) / per_texel);
        }
    }
    texture
}

/// Whether the point `ax` metres from the centre line and `y` metres above the floor is inside
/// the default figure (laid out for a 1.85 m card).
fn in_body(ax: f64, y: f64) -> bool {
    // Head: ellipse, top at the top of the card.
    let head = {
        let (rx, ry, cy) = (0.075, 0.105, BODY_CARD_HEIGHT_M - 0.105);
        (ax / rx).powi(2) + ((y - cy) / ry).powi(2) <= 1.0
    };
    // Neck.
    let neck = ax <= 0.05 && (1.48..=1.66).contains(&y);
    // Shoulders: the upper half of a flat ellipse over the torso top.
    let shoulders = {
        let (rx, ry, cy) = (0.21, 0.07, 1.45);
        y >= cy && (ax / rx).powi(2) + ((y - cy) / ry).powi(2) <= 1.0
    };
    // Torso: half width 0.21 m at the shoulders (1.45 m) tapering to 0.16 m at the hips.
    let torso = (0.90..=1.45).contains(&y) && ax <= lerp(0.16, 0.21, (y - 0.90) / 0.55);
    // Arms: capsules from the shoulder down to the hand at the side.
    let arm = distance_to_segment([ax, y], [0.20, 1.42], [0.25, 0.82]) <= 0.045;
    // Legs: centre line from the hip joint (0.09 m out at 0.92 m) to the ankle (0.11 m out at
    // the floor), half width 0.065 m at the top, 0.05 m at the bottom.
    let leg = (0.0..=0.92).contains(&y) && {
        let t = y / 0.92;
        (ax - lerp(0.11, 0.09, t)).abs() <= lerp(0.05, 0.065, t)
    };
    head || neck || shoulders || torso || arm || leg
}

/// Number of texels in one card texture.
fn texel_count() -> usize {
    TEXTURE_WIDTH as usize * TEXTURE_HEIGHT as usize
}

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// Distance in the plane from `p` to the segment `a`-`b`.
fn distance_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let ap = [p[0] - a[0], p[1] - a[1]];
    let t = ((ap[0] * ab[0] + ap[1] * ab[1]) / (ab[0] * ab[0] + ab[1] * ab[1])).clamp(0.0, 1.0);
    let d = [ap[0] - t * ab[0], ap[1] - t * ab[1]];
    d[0].hypot(d[1])
}

/// `a` scaled to unit length; `None` where it is (nearly) zero or not finite.
fn normalize(a: DVec3) -> Option<DVec3> {
    let n = a.length();
    (n > 1e-9 && n.is_finite()).then(|| a * (1.0 / n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mrdome_protocol::Intrinsics;

    const EPS: f64 = 1e-9;

    fn close(a: [f64; 3], b: [f64; 3], eps: f64) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() <= eps)
    }

    fn camera(position: [f64; 3], target: [f64; 3], width: u32, height: u32) -> Pose {
        Pose::look_at(
            position.map(|c| c as f32),
            target.map(|c| c as f32),
            Intrinsics::from_vertical_fov(width, height, 60.0),
        )
        .expect("valid look-at")
    }

    fn view(id: u32, pose: Pose, age_s: f64) -> View<u32> {
        View {
            id,
            pose,
            width: 640,
            height: 480,
            age_s,
        }
    }

    #[test]
    fn card_stands_on_floor_and_faces_viewer() {
        let eyes = [1.0, 1.7, 2.0];
        let viewer = [4.0, 3.0, 6.0];
        let card = Card::facing(eyes, 0.1, viewer);
        assert!(close(card.bottom_center, [1.0, 0.1, 2.0], EPS));
        assert!((card.height - (1.7 + HEAD_ABOVE_EYES_M - 0.1)).abs() < EPS);
        assert!((card.width - CARD_WIDTH_M).abs() < EPS);
        // Normal is horizontal, unit, and points toward the viewer: (3, 0, 4) / 5.
        assert!(
            close(card.normal(), [0.6, 0.0, 0.8], EPS),
            "{:?}",
            card.normal()
        );
        assert!(card.right[1].abs() < EPS && (DVec3::from(card.right).length() - 1.0).abs() < EPS);
        assert!(DVec3::from(card.right).dot(card.normal().into()).abs() < EPS);
        // point(0.5, 1) is the bottom centre; point(0.5, 0) is straight above it.
        assert!(close(card.point(0.5, 1.0), card.bottom_center, EPS));
        assert!(close(
            card.point(0.5, 0.0),
            [1.0, 0.1 + card.height, 2.0],
            EPS
        ));
        // All corners lie on the floor or at the top, in the plane through the bottom centre.
        for c in card.corners() {
            assert!(
                (DVec3::from(c) - DVec3::from(card.bottom_center))
                    .dot(card.normal().into())
                    .abs()
                    < EPS
            );
        }
    }

    #[test]
    fn a_turned_card_keeps_its_place_and_faces_the_point_or_direction() {
        let card = Card::facing([1.0, 1.7, 2.0], 0.0, [4.0, 1.0, 6.0]);
        let to_light = card.turned_toward([1.0, 5.0, -3.0]);
        assert!(close(to_light.normal(), [0.0, 0.0, -1.0], EPS));
        assert_eq!(
            (to_light.bottom_center, to_light.width, to_light.height),
            (card.bottom_center, card.width, card.height)
        );
        // A direction's vertical part is ignored; a vertical one faces +z.
        assert!(close(
            card.turned_along([-3.0, -9.0, 0.0]).normal(),
            [-1.0, 0.0, 0.0],
            EPS
        ));
        assert!(close(
            card.turned_along([0.0, 1.0, 0.0]).normal(),
            [0.0, 0.0, 1.0],
            EPS
        ));
        // Every turn stays inside the reach bounds.
        let (lo, hi) = card.reach_bounds();
        for degrees in (0..360).step_by(15) {
            let a = f64::from(degrees).to_radians();
            for c in card.turned_along([a.cos(), 0.0, a.sin()]).corners() {
                assert!((0..3).all(|k| c[k] >= lo[k] - EPS && c[k] <= hi[k] + EPS));
            }
        }
    }

    #[test]
    fn card_degenerate_viewer_and_minimum_height() {
        let card = Card::facing([2.0, -1.0, 3.0], 0.0, [2.0, 10.0, 3.0]);
        assert!(close(card.normal(), [0.0, 0.0, 1.0], EPS));
        assert!(close(card.right, [1.0, 0.0, 0.0], EPS));
        assert!((card.height - MIN_CARD_HEIGHT_M).abs() < EPS);
        let same = Card::facing([2.0, 1.0, 3.0], 0.0, [2.0, 1.0, 3.0]);
        assert!(close(same.normal(), [0.0, 0.0, 1.0], EPS));
    }

    #[test]
    fn corners_are_ordered_as_seen_from_the_front() {
        let eyes = [-1.0, 1.6, 0.5];
        let viewer = [2.0, 1.5, -2.5];
        let card = Card::facing(eyes, 0.0, viewer);
        let pose = camera(viewer, card.point(0.5, 0.5), 640, 480);
        let [tl, tr, br, bl] = card.corners().map(|c| pose.project(c).expect("in front"));
        assert!(
            tl[0] < tr[0] && bl[0] < br[0],
            "left is left: {tl:?} {tr:?}"
        );
        assert!(tl[1] < bl[1] && tr[1] < br[1], "top is up: {tl:?} {bl:?}");
        assert!(close(card.corners()[0], card.point(0.0, 0.0), EPS));
        assert!(close(card.corners()[2], card.point(1.0, 1.0), EPS));
        // point(u, v) maps u to the image's left-to-right and v to its top-to-bottom.
        let a = pose.project(card.point(0.2, 0.3)).expect("in front");
        let b = pose.project(card.point(0.7, 0.8)).expect("in front");
        assert!(a[0] < b[0] && a[1] < b[1]);
    }

    #[test]
    fn best_view_prefers_frontal_near_camera() {
        let eyes = [0.0, 1.7, 0.0];
        let centre = Card::facing(eyes, 0.0, [0.0, 0.0, 3.0]).point(0.5, 0.5);
        // Oblique: same distance, looking 25 degrees to the side of the person.
        let angle = 25f64.to_radians();
        let oblique_pos = [3.0, 1.6, 0.0];
        let oblique_target = [
            oblique_pos[0] - 3.0 * angle.cos(),
            centre[1],
            oblique_pos[2] + 3.0 * angle.sin(),
        ];
        let oblique = camera(oblique_pos, oblique_target, 640, 480);
        let far = camera([6.0, 1.6, 6.0], centre, 640, 480);
        let frontal = camera([0.0, 1.6, 3.0], centre, 640, 480);
        let views = [
            view(1, oblique, 0.0),
            view(2, far, 0.0),
            view(3, frontal, 0.1),
        ];
        assert_eq!(best_view(eyes, 0.0, &views), Some(3));
        // Without the frontal one, the oblique (cos 25deg / 3 m) beats the far (1 / 8.5 m).
        assert_eq!(best_view(eyes, 0.0, &views[..2]), Some(1));
        assert_eq!(best_view(eyes, 0.0, &views[1..2]), Some(2));
        // Ties go to the first.
        let tie = [view(7, frontal, 0.0), view(8, frontal, 0.0)];
        assert_eq!(best_view(eyes, 0.0, &tie), Some(7));
    }

    #[test]
    fn best_view_ignores_stale_behind_and_out_of_frame() {
        let eyes = [0.0, 1.7, 0.0];
        let centre = [0.0, 0.925, 0.0];
        let frontal = camera([0.0, 1.6, 3.0], centre, 640, 480);
        let stale = view(1, frontal, MAX_VIEW_AGE_S + 0.01);
        let nan_age = view(2, frontal, f64::NAN);
        // Looking straight away from the person.
        let behind = view(3, camera([0.0, 1.6, 3.0], [0.0, 1.6, 6.0], 640, 480), 0.0);
        // Looking 90 degrees to the side.
        let aside = view(4, camera([0.0, 1.6, 3.0], [5.0, 1.6, 3.0], 640, 480), 0.0);
        // So close that head and feet cannot both be in frame.
        let too_close = view(5, camera([0.0, 1.0, 0.6], centre, 640, 480), 0.0);
        let none = [stale, nan_age, behind, aside, too_close];
        assert_eq!(best_view(eyes, 0.0, &none), None);
        assert_eq!(best_view::<u32>(eyes, 0.0, &[]), None);
        let mut some = none.to_vec();
        some.push(view(6, frontal, MAX_VIEW_AGE_S));
        assert_eq!(best_view(eyes, 0.0, &some), Some(6));
    }

    /// A binary matte: 1 where the pixel centre's ray hits `card` inside the texture-space
    /// rectangle `[u0, u1] x [v0, v1]`.
    fn render_matte(pose: &Pose, width: u32, height: u32, card: &Card, rect: [f64; 4]) -> Vec<f64> {
        let k = pose.intrinsics;
        let origin = pose.position.map(f64::from);
        let normal = card.normal();
        let mut matte = Vec::with_capacity(width as usize * height as usize);
        for row in 0..height {
            for col in 0..width {
                let px = f64::from(col) + 0.5;
                let py = f64::from(row) + 0.5;
                let local = [
                    (px - f64::from(k.cx)) / f64::from(k.fx),
                    -(py - f64::from(k.cy)) / f64::from(k.fy),
                    -1.0,
                ];
                let d = pose.rotate_to_world(local);
                let (d, normal) = (DVec3::from(d), DVec3::from(normal));
                let denom = d.dot(normal);
                let t = (DVec3::from(card.bottom_center) - DVec3::from(origin)).dot(normal) / denom;
                let mut alpha = 0.0;
                if denom.abs() > 1e-12 && t > 0.0 {
                    let rel = DVec3::from(origin) + d * t - DVec3::from(card.bottom_center);
                    let u = rel.dot(card.right.into()) / card.width + 0.5;
                    let v = 1.0 - rel[1] / card.height;
                    if (rect[0]..=rect[1]).contains(&u) && (rect[2]..=rect[3]).contains(&v) {
                        alpha = 1.0;
                    }
                }
                matte.push(alpha);
            }
        }
        matte
    }

    fn iou_with_rect(texture: &[f64], rect: [f64; 4]) -> f64 {
        let (mut inter, mut union) = (0usize, 0usize);
        for j in 0..TEXTURE_HEIGHT {
            let v = (f64::from(j) + 0.5) / f64::from(TEXTURE_HEIGHT);
            for i in 0..TEXTURE_WIDTH {
                let u = (f64::from(i) + 0.5) / f64::from(TEXTURE_WIDTH);
                let truth = (rect[0]..=rect[1]).contains(&u) && (rect[2]..=rect[3]).contains(&v);
                let got = texture[(j * TEXTURE_WIDTH + i) as usize] >= 0.5;
                inter += usize::from(truth && got);
                union += usize::from(truth || got);
            }
        }
        inter as f64 / union as f64
    }

    #[test]
    fn silhouette_recovers_rectangle_person() {
        let eyes = [0.5, 1.7, -1.0];
        let rect = [0.2, 0.8, 0.1, 0.95];
        let (w, h) = (640, 480);
        // Frontal: the card faces the camera that sees it.
        let viewer = [0.5, 1.6, 2.0];
        let card = Card::facing(eyes, 0.0, viewer);
        let pose = camera(viewer, card.point(0.5, 0.5), w, h);
        let matte = render_matte(&pose, w, h, &card, rect);
        let texture = silhouette_reference(&matte, w, h, &pose, &card);
        assert_eq!(texture.len(), texel_count());
        assert!(texture.iter().all(|a| (0.0..=1.0).contains(a)));
        let iou = iou_with_rect(&texture, rect);
        assert!(iou >= 0.95, "frontal IoU {iou}");
        // Oblique and from above: the card faces one viewer, another camera samples it.
        let other = camera([2.5, 2.4, 1.5], card.point(0.5, 0.5), w, h);
        let matte = render_matte(&other, w, h, &card, rect);
        let texture = silhouette_reference(&matte, w, h, &other, &card);
        let iou = iou_with_rect(&texture, rect);
        assert!(iou >= 0.95, "oblique IoU {iou}");
    }

    #[test]
    fn silhouette_is_zero_outside_image_and_behind() {
        let (w, h) = (64, 48);
        let matte = vec![1.0; (w * h) as usize];
        let card = Card::facing([0.0, 1.7, 0.0], 0.0, [0.0, 1.6, 3.0]);
        // Facing away: everything behind the camera.
        let away = camera([0.0, 1.6, 3.0], [0.0, 1.6, 6.0], w, h);
        let texture = silhouette_reference(&matte, w, h, &away, &card);
        assert!(texture.iter().all(|&a| a == 0.0));
        // Close up: the card overfills the frame; texels off the image are 0, on it 1.
        let near = camera([0.0, 1.0, 0.8], [0.0, 1.0, 0.0], w, h);
        let texture = silhouette_reference(&matte, w, h, &near, &card);
        assert!(texture.contains(&1.0) && texture.contains(&0.0));
        // Top-left texel (head height, far left) is out of a 60-degree view from 0.8 m.
        assert_eq!(texture[0], 0.0);
        let mid = ((TEXTURE_HEIGHT / 2) * TEXTURE_WIDTH + TEXTURE_WIDTH / 2) as usize;
        assert!((texture[mid] - 1.0).abs() < EPS);
    }

    #[test]
    fn body_silhouette_is_symmetric_and_person_sized() {
        let body = body_silhouette();
        assert_eq!(body.len(), texel_count());
        let (w, h) = (TEXTURE_WIDTH as usize, TEXTURE_HEIGHT as usize);
        for j in 0..h {
            for i in 0..w {
                assert_eq!(
                    body[j * w + i],
                    body[j * w + (w - 1 - i)],
                    "texel ({i}, {j})"
                );
            }
        }
        assert!(body.iter().all(|a| (0.0..=1.0).contains(a)));
        let coverage = body.iter().sum::<f64>() / body.len() as f64;
        assert!((0.35..=0.55).contains(&coverage), "coverage {coverage}");
        // Mostly hard: soft texels only along edges.
        let soft = body.iter().filter(|&&a| a > 0.0 && a < 1.0).count();
        assert!(soft < body.len() / 5, "{soft} soft texels");
        // Head at the top centre, nothing in the top corners, legs reach the bottom with a gap
        // between them, and the card's outer bottom corners are empty.
        assert_eq!(body[w / 2], 1.0, "top of the head");
        assert_eq!(body[0], 0.0);
        let bottom = (h - 1) * w;
        assert_eq!(body[bottom + w / 2], 0.0, "gap between the legs");
        assert!(body[bottom..].contains(&1.0), "feet on the floor");
        assert_eq!(body[bottom], 0.0);
        // Head narrower than the shoulders.
        let row_width = |j: usize| body[j * w..(j + 1) * w].iter().sum::<f64>();
        let head_row = (0.05 * h as f64) as usize;
        let chest_row = (0.3 * h as f64) as usize;
        assert!(row_width(head_row) < 0.5 * row_width(chest_row));
        let head_fraction = row_width(head_row) / w as f64;
        assert!(
            (0.12..=0.28).contains(&head_fraction),
            "head {head_fraction}"
        );
    }

    #[test]
    fn a_person_takes_virtual_light_by_the_albedo_the_video_shows() {
        use std::f64::consts::PI;
        let room = [1.2, 1.2, 1.2];
        // Video 0.1 under 1.2 W/m^2: albedo 0.1 pi / 1.2; the spot's 2 W/m^2 add albedo 2 / pi.
        let lit = relit_person([0.1, 0.2, 0.0], room, [2.0, 2.0, 2.0]);
        let albedo = 0.1 * PI / 1.2;
        assert!((lit[0] - (0.1 + albedo * 2.0 / PI)).abs() < 1e-12);
        // Twice the video, twice the albedo, twice the light added.
        assert!((lit[1] - 0.2 - 2.0 * (lit[0] - 0.1)).abs() < 1e-12);
        // Black stays black: nothing to reflect.
        assert_eq!(lit[2], 0.0);
        // No virtual light, no change.
        assert_eq!(relit_person([0.3; 3], room, [0.0; 3]), [0.3; 3]);
        // A room darker than the video says (or no real light described at all): the albedo
        // is capped at 1, and the irradiance floored, so nothing is infinite.
        let dark = relit_person([0.5; 3], [0.0; 3], [PI; 3]);
        assert_eq!(dark, [1.5; 3]);
        assert_eq!(
            person_albedo([1e-6; 3], [0.0; 3]),
            [1e-6 * PI / REAL_IRRADIANCE_FLOOR; 3]
        );
        // Negative video (never from a decode, but a transfer may undershoot) reflects nothing.
        assert_eq!(person_albedo([-0.1; 3], room), [0.0; 3]);
    }

    #[test]
    fn the_room_light_is_ambient_environment_and_real_lights() {
        use std::f64::consts::PI;
        let e = room_irradiance(
            [0.1, 0.2, 0.0],
            [0.5, -0.3, 0.0],
            [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]],
        );
        assert!((e[0] - (0.1 * PI + 0.5 + 1.0)).abs() < 1e-12);
        // A negative lobe of the environment's SH clamps to nothing.
        assert!((e[1] - (0.2 * PI + 2.0)).abs() < 1e-12);
        assert_eq!(e[2], 0.0);
    }

    #[test]
    fn a_cards_shadow_lookup_starts_past_half_its_width() {
        let card = Card::facing([0.0, 1.6, 0.0], 0.0, [0.0, 1.6, 3.0]);
        assert!((shadow_lift(&card) - (0.5 * CARD_WIDTH_M + SHADOW_LIFT_MARGIN_M)).abs() < 1e-12);
    }
}
