//! A session's dome output: the purely virtual world seen from the dome's eye, as a
//! domemaster (`mrdome_protocol::fisheye::Domemaster`), sent to the session's displays.
//!
//! While at least one display of a session with a `[sessions.dome]` watches
//! ([`World::watch_dome`]), one task per session ([`watched`] starts it with the first display)
//! renders at the dome's `fps`: the cube faces around the eye that the domemaster needs, each
//! as a camera frame of its own through the session's [`RenderBackend`] (the render path every
//! user's frame takes: a 90-degree pinhole at the eye, every pixel the session's first palette
//! colour so that all of it keys to the virtual world, no colour transfer), one face at a time
//! under a user id of its own ([`dome_user`]); then it warps the faces into the domemaster on
//! the CPU ([`Warp`]) and encodes it as JPEG, both on the blocking pool, and publishes the
//! whole rendered-frame message ([`World::publish_dome`]). Each display's session sends the
//! newest to its peer through its outbox, where the newest frame wins. The task stops when
//! no display watches, the session is retired or loses its dome, or the server stops.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Bytes;
use mrdome_model::chroma_key::{KeyError, Keyer};
use mrdome_model::codec::{CodecError, JpegCodec};
use mrdome_protocol::fisheye::Domemaster;
use mrdome_protocol::{
    CameraFrameHeader, ColorTransferSettings, OutputFormat, PixelFormat, Pose, RenderedFrameHeader,
};
use mrdome_render::projection::cube_faces;
use tokio::sync::mpsc;
use tracing::Instrument;

use crate::backend::RenderBackend;
use crate::config::DomeConfig;
use crate::frame_slot::{
    PendingFrame, RenderOutcome, SYNTHETIC_USERS, StageTimes, UserFrames, UserId, reference_wire,
};
use crate::state::ServerState;
use crate::store::Show;
use crate::world::{DomeFrame, World, WorldId};

/// The largest cube face rendered, pixels: beyond it a face costs more than a domemaster
/// shows.
pub const MAX_FACE: u32 = 1024;

/// The smallest cube face rendered, pixels.
pub const MIN_FACE: u32 = 64;

/// The JPEG quality of the dome output should the protocol's default output not be JPEG.
const DOME_JPEG_QUALITY: u8 = 85;

/// How long one face may take to come back before the frame is given up.
const FACE_PATIENCE: Duration = Duration::from_secs(5);

/// Outcomes the render side may hold for the dome's camera: one face at a time is in flight.
const OUTCOMES: usize = 2;

/// The cube faces in the order of [`cube_faces`]: the direction each looks along.
pub const FACES: [&str; 6] = ["+x", "-x", "+y", "-y", "+z", "-z"];

/// The user id of world `world`'s dome camera: one of the server's own
/// ([`SYNTHETIC_USERS`]), never a real user's.
pub fn dome_user(world: WorldId) -> UserId {
    SYNTHETIC_USERS | world
}

/// The side of the cube faces for a `size` px domemaster of `fov_degrees`: the domemaster's
/// angular resolution (`2 size / fov` pixels a radian), within [`MIN_FACE`]..=[`MAX_FACE`]
/// and within `max_pixels` (the session's `max_render_pixels`).
pub fn face_size(dome: &DomeConfig, max_pixels: u32) -> u32 {
    let per_radian = 2.0 * f64::from(dome.size) / dome.fov_degrees.to_radians();
    // A 90-degree face spans tan(45°) = 1 on either side of its centre: 2 / (pi / 2) radians
    // a unit at its centre, where a pixel is widest in angle.
    let wanted = (per_radian.ceil() as u32).clamp(MIN_FACE, MAX_FACE);
    let fits = f64::from(max_pixels).sqrt().floor() as u32;
    wanted.min(fits.max(1))
}

/// Where one domemaster pixel samples the cube: a face (index into [`FACES`]) and pixel
/// coordinates on it (pixel centres at `i + 0.5`), or nothing outside the image circle.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tap {
    face: u8,
    u: f32,
    v: f32,
}

impl Tap {
    const OUTSIDE: Self = Self {
        face: u8::MAX,
        u: 0.0,
        v: 0.0,
    };
}

/// The cube face a direction in the dome eye's frame falls on (its major axis), in the order
/// of [`FACES`], and the pixel coordinates it projects to on that face's camera.
pub fn face_and_pixel(poses: &[Pose; 6], dir: [f64; 3]) -> Option<(usize, [f64; 2])> {
    let axis = (0..3).max_by(|&a, &b| dir[a].abs().total_cmp(&dir[b].abs()))?;
    let face = 2 * axis + usize::from(dir[axis] < 0.0);
    let pose = &poses[face];
    let eye = pose.position.map(f64::from);
    let point = [eye[0] + dir[0], eye[1] + dir[1], eye[2] + dir[2]];
    pose.project(point).map(|pixel| (face, pixel))
}

/// A domemaster made from cube faces: for each of its pixels, computed once per dome from the
/// f64 mapping ([`Domemaster::direction`], then [`face_and_pixel`]), the face and point it
/// samples. Sampling is bilinear on the faces' sRGB bytes (not linear light: version 1),
/// clamped at each face's edges; pixels outside the image circle are black.
#[derive(Debug)]
pub struct Warp {
    dome: DomeConfig,
    face: u32,
    poses: [Pose; 6],
    taps: Vec<Tap>,
    needed: [bool; 6],
}

impl Warp {
    /// The warp of `dome` from faces `face` pixels square.
    ///
    /// # Errors
    /// The dome's settings are out of range ([`DomeConfig::domemaster`]).
    pub fn new(dome: &DomeConfig, face: u32) -> Result<Self, String> {
        let master: Domemaster = dome.domemaster()?;
        let poses = cube_faces(dome.eye, face);
        let size = dome.size;
        let mut taps = Vec::with_capacity(size as usize * size as usize);
        let mut needed = [false; 6];
        for y in 0..size {
            for x in 0..size {
                let tap = master
                    .direction(f64::from(x) + 0.5, f64::from(y) + 0.5)
                    .and_then(|dir| face_and_pixel(&poses, dir))
                    .map_or(Tap::OUTSIDE, |(face, [u, v])| {
                        needed[face] = true;
                        Tap {
                            face: face as u8,
                            u: u as f32,
                            v: v as f32,
                        }
                    });
                taps.push(tap);
            }
        }
        Ok(Self {
            dome: *dome,
            face,
            poses,
            taps,
            needed,
        })
    }

    /// The settings it was made for.
    pub fn dome(&self) -> &DomeConfig {
        &self.dome
    }

    /// The side of the faces it samples, pixels.
    pub fn face(&self) -> u32 {
        self.face
    }

    /// The cameras of the six faces, in the order of [`FACES`].
    pub fn poses(&self) -> &[Pose; 6] {
        &self.poses
    }

    /// Which faces any pixel samples, in the order of [`FACES`].
    pub fn needed(&self) -> [bool; 6] {
        self.needed
    }

    /// Writes the domemaster (RGBA8, `size` x `size`, row 0 at the top) sampled from `faces`
    /// (each RGBA8, [`Warp::face`] pixels square; a face of any other length reads as black).
    pub fn warp(&self, faces: &[Vec<u8>; 6], out: &mut Vec<u8>) {
        let n = self.face as usize;
        out.clear();
        out.reserve(self.taps.len() * 4);
        for tap in &self.taps {
            let pixel = faces
                .get(usize::from(tap.face))
                .filter(|image| image.len() == n * n * 4)
                .map_or([0, 0, 0, 255], |image| sample(image, n, tap.u, tap.v));
            out.extend_from_slice(&pixel);
        }
    }
}

/// The bilinear sample of an `n` x `n` RGBA8 image at pixel coordinates `(u, v)` (pixel
/// centres at `i + 0.5`), clamped to the image; opaque.
fn sample(image: &[u8], n: usize, u: f32, v: f32) -> [u8; 4] {
    let max = (n - 1) as f32;
    let x = (u - 0.5).clamp(0.0, max);
    let y = (v - 0.5).clamp(0.0, max);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(n - 1), (y0 + 1).min(n - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |x: usize, y: usize, c: usize| f32::from(image[(y * n + x) * 4 + c]);
    let mut out = [0, 0, 0, 255];
    for (c, value) in out.iter_mut().enumerate().take(3) {
        let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
        let bottom = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
        *value = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
    }
    out
}

/// Warps `canvas`'s faces into its domemaster (`size` px square) and encodes it as JPEG at
/// `quality` into its `jpeg`.
fn canvas_encode(
    warp: &Warp,
    canvas: &mut Canvas,
    size: u32,
    quality: u8,
) -> Result<(), DomeError> {
    warp.warp(&canvas.faces, &mut canvas.rgba);
    let codec = match canvas.codec.take() {
        Some(codec) => codec,
        None => JpegCodec::new()?,
    };
    let codec = canvas.codec.insert(codec);
    codec.encode_rgba(&canvas.rgba, size, size, quality, &mut canvas.jpeg)?;
    Ok(())
}

/// Why one dome frame was not made.
#[derive(Debug, thiserror::Error)]
pub enum DomeError {
    #[error("the dome's settings: {0}")]
    Settings(String),
    #[error("the session's first key colour: {0}")]
    Key(#[from] KeyError),
    #[error("face {face} was not rendered: {message}")]
    Render { face: &'static str, message: String },
    #[error("face {0} did not come back within {FACE_PATIENCE:?}")]
    Late(&'static str),
    #[error("the session has no key colour")]
    NoKey,
    #[error("cannot encode the domemaster: {0}")]
    Encode(#[from] CodecError),
    #[error("an encoded domemaster of {0} bytes is more than its header can describe")]
    TooLong(usize),
    #[error("the {task} task failed: {source}")]
    Task {
        task: &'static str,
        source: tokio::task::JoinError,
    },
}

/// Starts world `world`'s dome output, if it has a dome and no task renders it yet; call it
/// after the display's [`World::watch_dome`]. Frames go through `backend`.
pub fn watched<B>(state: &Arc<ServerState>, world: &Arc<World>, backend: &Arc<B>)
where
    B: RenderBackend + ?Sized + 'static,
{
    if world.config().dome.is_none() || !world.claim_dome() {
        return;
    }
    let tracker = state.sessions.clone();
    let (state, world, backend) = (Arc::clone(state), Arc::clone(world), Arc::clone(backend));
    let span = tracing::info_span!("dome", session = %world.name);
    tracker.spawn(
        async move {
            tracing::info!("dome output starts");
            run(&state, &world, &*backend).await;
            tracing::info!("dome output stops");
        }
        .instrument(span),
    );
}

/// The CPU side of one frame, moved to the blocking pool and back.
#[derive(Debug, Default)]
struct Canvas {
    /// The latest image of each face, in the order of [`FACES`] (empty: not rendered).
    faces: [Vec<u8>; 6],
    /// The domemaster, RGBA8.
    rgba: Vec<u8>,
    jpeg: Vec<u8>,
    codec: Option<JpegCodec>,
}

/// What the task keeps from frame to frame.
#[derive(Debug)]
struct Output {
    id: UserId,
    frames: Arc<UserFrames>,
    outcomes: mpsc::Receiver<RenderOutcome>,
    warp: Option<Arc<Warp>>,
    canvas: Option<Canvas>,
    /// The key-coloured camera image of one face, made again when its size or colour changes.
    camera: Option<(u32, [u8; 3], Bytes)>,
    /// Camera frames submitted: each face's has a sequence of its own.
    submitted: u64,
}

/// Renders the dome output until nobody watches, the session goes or loses its dome, or the
/// server stops; then frees what the render side held for it.
async fn run<B: RenderBackend + ?Sized>(state: &ServerState, world: &World, backend: &B) {
    let id = dome_user(world.id);
    let (tx, outcomes) = mpsc::channel(OUTCOMES);
    let mut output = Output {
        id,
        frames: UserFrames::new(id, world.id, tx),
        outcomes,
        warp: None,
        canvas: Some(Canvas::default()),
        camera: None,
        submitted: 0,
    };
    loop {
        if world.dome_watchers() == 0 {
            backend.leave(id);
            world.release_dome();
            // A display that came in between saw the task still running: take it back.
            if world.dome_watchers() == 0 || !world.claim_dome() {
                return;
            }
        }
        let dome = match world.config().dome {
            Some(dome) if !world.is_retired() && !state.stop.is_cancelled() => dome,
            _ => break,
        };
        let due = tokio::time::Instant::now() + Duration::from_secs_f64(1.0 / dome.fps);
        tokio::select! {
            made = output.frame(state, world, backend, &dome) => match made {
                Ok(frame) => world.publish_dome(frame),
                Err(err) => tracing::warn!(cause = %err, "no dome frame"),
            },
            () = state.stop.cancelled() => break,
        }
        tokio::select! {
            () = tokio::time::sleep_until(due) => {}
            () = state.stop.cancelled() => break,
        }
    }
    backend.leave(id);
    world.release_dome();
}

impl Output {
    /// Renders, warps and encodes one frame of `dome`.
    async fn frame<B: RenderBackend + ?Sized>(
        &mut self,
        state: &ServerState,
        world: &World,
        backend: &B,
        dome: &DomeConfig,
    ) -> Result<DomeFrame, DomeError> {
        let face = face_size(dome, world.render_pixels());
        let warp = match &self.warp {
            Some(warp) if warp.dome() == dome && warp.face() == face => Arc::clone(warp),
            _ => {
                let dome = *dome;
                let made = tokio::task::spawn_blocking(move || Warp::new(&dome, face))
                    .await
                    .map_err(|source| DomeError::Task {
                        task: "dome warp table",
                        source,
                    })?
                    .map_err(DomeError::Settings)?;
                let made = Arc::new(made);
                self.warp = Some(Arc::clone(&made));
                made
            }
        };
        let sequence = world.dome_sequence() + 1;
        let at = state.clock.now();
        let capture_time_us =
            u64::try_from(state.clock.since(state.started).as_micros()).unwrap_or(u64::MAX);
        let mut canvas = self.canvas.take().unwrap_or_default();
        let mut stages = StageTimes::default();
        let drawn = if world.show().show == Show::Stopped {
            // Between shows there is nothing virtual to show: the dome is dark.
            canvas.faces.iter_mut().for_each(Vec::clear);
            Ok(())
        } else {
            self.faces(state, world, backend, &warp, &mut canvas, &mut stages)
                .await
        };
        if let Err(err) = drawn {
            self.canvas = Some(canvas);
            return Err(err);
        }

        let started = state.clock.now();
        // The quality a client gets when it asks for none.
        let quality = match OutputFormat::default() {
            OutputFormat::Jpeg { quality } => quality,
            OutputFormat::Rgba8 => DOME_JPEG_QUALITY,
        };
        let size = dome.size;
        let encoder = Arc::clone(&warp);
        let (canvas, encoded) = tokio::task::spawn_blocking(move || {
            let result = canvas_encode(&encoder, &mut canvas, size, quality);
            (canvas, result)
        })
        .await
        .map_err(|source| DomeError::Task {
            task: "dome warp and encode",
            source,
        })?;
        stages.encode = state.clock.since(started);
        state.metrics.stage("encode", stages.encode);
        let built = encoded.and_then(|()| {
            let jpeg = &canvas.jpeg;
            let mut stage_us = stages.to_wire();
            stage_us.extend(reference_wire(None));
            let header = RenderedFrameHeader {
                sequence,
                capture_time_us,
                format: PixelFormat::Jpeg,
                width: size,
                height: size,
                payload_len: u32::try_from(jpeg.len())
                    .map_err(|_| DomeError::TooLong(jpeg.len()))?,
                stage_us,
            };
            let mut bytes = Vec::with_capacity(64 + jpeg.len());
            header.encode(&mut bytes);
            let payload_at = bytes.len();
            bytes.extend_from_slice(jpeg);
            Ok(DomeFrame {
                bytes: Bytes::from(bytes),
                payload_at,
                at,
                sequence,
            })
        });
        self.canvas = Some(canvas);
        built
    }

    /// Renders each face `warp` needs into `canvas`, one at a time, adding up their stage
    /// times in `stages`.
    async fn faces<B: RenderBackend + ?Sized>(
        &mut self,
        state: &ServerState,
        world: &World,
        backend: &B,
        warp: &Warp,
        canvas: &mut Canvas,
        stages: &mut StageTimes,
    ) -> Result<(), DomeError> {
        let face = warp.face();
        let key = *world.palette().first().ok_or(DomeError::NoKey)?;
        let keyer = Keyer::new(key, world.keying().params)?;
        let color_transfer = ColorTransferSettings {
            enabled: false,
            ..world.color_transfer()
        };
        let rgb = key.0;
        let camera = match &self.camera {
            Some((size, colour, bytes)) if *size == face && *colour == rgb => bytes.clone(),
            _ => {
                let pixels = face as usize * face as usize;
                let mut image = Vec::with_capacity(pixels * 4);
                for _ in 0..pixels {
                    image.extend_from_slice(&[rgb[0], rgb[1], rgb[2], 255]);
                }
                let bytes = Bytes::from(image);
                self.camera = Some((face, rgb, bytes.clone()));
                bytes
            }
        };
        for (index, &name) in FACES.iter().enumerate() {
            if !warp.needed()[index] {
                canvas.faces[index].clear();
                continue;
            }
            self.submitted += 1;
            let sequence = self.submitted;
            let header = CameraFrameHeader {
                sequence,
                capture_time_us: 0,
                pose: warp.poses()[index],
                format: PixelFormat::Rgba8,
                width: face,
                height: face,
                payload_len: face * face * 4,
            };
            let frame = PendingFrame {
                header,
                payload: camera.clone(),
                received_at: state.clock.now(),
                color_transfer,
                keyer,
                render_size: (face, face),
            };
            // An older face still waiting (one given up on) is replaced: nothing to count.
            drop(backend.submit(&self.frames, frame));
            let rendered = loop {
                let outcome = tokio::time::timeout(FACE_PATIENCE, self.outcomes.recv())
                    .await
                    .map_err(|_| DomeError::Late(name))?;
                match outcome {
                    Some(RenderOutcome::Frame(rendered))
                        if rendered.header.sequence == sequence =>
                    {
                        break rendered;
                    }
                    Some(RenderOutcome::Frame(stale)) => self.frames.give_back(stale.rgba),
                    Some(RenderOutcome::Failed {
                        sequence: failed,
                        message,
                        ..
                    }) if failed == sequence => {
                        return Err(DomeError::Render {
                            face: name,
                            message,
                        });
                    }
                    Some(RenderOutcome::Failed { .. }) => {}
                    None => return Err(DomeError::Late(name)),
                }
            };
            let s = rendered.stages;
            stages.queue += s.queue;
            stages.decode += s.decode;
            stages.upload += s.upload;
            stages.render += s.render;
            stages.readback += s.readback;
            let old = std::mem::replace(&mut canvas.faces[index], rendered.rgba);
            self.frames.give_back(old);
        }
        tracing::trace!(user = self.id, "dome faces rendered");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Face images whose pixels say where they are: red is x, green y, blue the face's index
    /// times 40.
    fn labelled_faces(n: u32) -> [Vec<u8>; 6] {
        std::array::from_fn(|face| {
            let mut image = Vec::with_capacity((n * n * 4) as usize);
            for y in 0..n {
                for x in 0..n {
                    image.extend_from_slice(&[x as u8, y as u8, face as u8 * 40, 255]);
                }
            }
            image
        })
    }

    fn angle(a: [f64; 3], b: [f64; 3]) -> f64 {
        let dot: f64 = (0..3).map(|i| a[i] * b[i]).sum();
        let norm = |v: [f64; 3]| (0..3).map(|i| v[i] * v[i]).sum::<f64>().sqrt();
        (dot / (norm(a) * norm(b))).clamp(-1.0, 1.0).acos()
    }

    #[test]
    fn the_warp_samples_the_face_and_pixel_the_domemaster_looks_along() {
        for (fov, tilt) in [(180.0, 0.0), (220.0, 0.0), (180.0, 30.0)] {
            let dome = DomeConfig {
                size: 128,
                fov_degrees: fov,
                tilt_degrees: tilt,
                ..DomeConfig::default()
            };
            let face = face_size(&dome, u32::MAX);
            assert_eq!(face, (256.0 / f64::to_radians(fov)).ceil().max(64.0) as u32);
            let warp = Warp::new(&dome, face).expect("a warp");
            let faces = labelled_faces(face);
            let mut out = Vec::new();
            warp.warp(&faces, &mut out);
            assert_eq!(out.len(), 128 * 128 * 4);
            let master = dome.domemaster().expect("valid");
            // The zenith (centre), the front horizon (bottom centre), left, right and back.
            for (x, y, name) in [
                (64, 64, "centre"),
                (64, 127, "bottom"),
                (0, 64, "left"),
                (127, 64, "right"),
                (64, 0, "top"),
                (64, 100, "below the centre"),
                (90, 30, "up right"),
            ] {
                let dir = master
                    .direction(f64::from(x) + 0.5, f64::from(y) + 0.5)
                    .expect("inside the circle");
                let at = (y * 128 + x) as usize * 4;
                let [r, g, b, a] = [out[at], out[at + 1], out[at + 2], out[at + 3]];
                assert_eq!(a, 255);
                let (expected_face, [u, v]) = face_and_pixel(warp.poses(), dir).expect("on a face");
                assert_eq!(usize::from(b / 40), expected_face, "{name} at {fov} {tilt}");
                // The face pixel it sampled, within a pixel of where the direction lands.
                assert!(
                    (f64::from(r) - (u - 0.5)).abs() <= 1.0,
                    "{name}: r {r} u {u}"
                );
                assert!(
                    (f64::from(g) - (v - 0.5)).abs() <= 1.0,
                    "{name}: g {g} v {v}"
                );
                // And that pixel's ray is the direction, within about a pixel of the face.
                let ray = warp.poses()[expected_face]
                    .pixel_ray([f64::from(r) + 0.5, f64::from(g) + 0.5])
                    .expect("a ray");
                let pixel_angle = std::f64::consts::FRAC_PI_2 / f64::from(face);
                assert!(
                    angle(ray, dir) <= 1.5 * pixel_angle,
                    "{name}: {} rad off",
                    angle(ray, dir)
                );
            }
            // Where each direction is, by what the dome's conventions say.
            let untilted = tilt == 0.0;
            if untilted {
                let face_at = |x: u32, y: u32| out[((y * 128 + x) * 4 + 2) as usize] / 40;
                assert_eq!(FACES[usize::from(face_at(64, 64))], "+y", "zenith");
                assert_eq!(
                    FACES[usize::from(face_at(64, 120))],
                    "-z",
                    "front at the bottom"
                );
                assert_eq!(FACES[usize::from(face_at(4, 64))], "-x", "left");
                assert_eq!(FACES[usize::from(face_at(123, 64))], "+x", "right");
                assert_eq!(FACES[usize::from(face_at(64, 4))], "+z", "back at the top");
            }
            // Outside the circle: black.
            assert_eq!(&out[..4], &[0, 0, 0, 255]);
            // Nowhere more than 45 degrees below the horizon: no pixel needs the down face.
            assert!(!warp.needed()[3], "the down face");
            assert!(warp.needed()[2] && warp.needed()[5], "up and front");
        }
    }

    #[test]
    fn faces_follow_the_domemasters_resolution_within_limits() {
        let dome = |size| DomeConfig {
            size,
            ..DomeConfig::default()
        };
        assert_eq!(face_size(&dome(1024), u32::MAX), 652);
        assert_eq!(face_size(&dome(64), u32::MAX), MIN_FACE);
        assert_eq!(face_size(&dome(4096), u32::MAX), MAX_FACE);
        assert_eq!(face_size(&dome(1024), 300 * 300), 300);
        assert!(dome_user(3) > 1 << 62 && crate::frame_slot::is_synthetic(dome_user(3)));
    }
}
