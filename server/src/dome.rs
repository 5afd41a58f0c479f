//! A session's dome output: the purely virtual world seen from the dome's eye, as a
//! domemaster (`mrdome_protocol::fisheye::Domemaster`), sent to the session's displays.
//!
//! While at least one display of a session with a `[sessions.dome]` watches
//! ([`World::watch_dome`]), one task per session ([`watched`] starts it with the first display)
//! renders at the dome's `fps`: the cube faces around the eye that the domemaster needs, each
//! as a camera frame of its own through the session's [`RenderBackend`] (the render path every
//! user's frame takes: a 90-degree pinhole at the eye drawn a pixel beyond its 90 degrees, about
//! the dome's axis ([`DomeMapping::cube`]), every pixel the session's first palette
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
use mrdome_model::mesh_warp::Texel;
use mrdome_protocol::fisheye::Domemaster;
use mrdome_protocol::{
    CameraFrameHeader, ColorTransferSettings, OutputFormat, PixelFormat, Pose, RenderedFrameHeader,
};
use mrdome_render::fisheye::{BORDER, Cube, FaceCube};
use tokio::sync::mpsc;
use tracing::Instrument;

use crate::backend::RenderBackend;
use crate::config::DomeConfig;
use crate::dome_camera::DomeCamera;
use crate::frame_slot::{
    PendingFrame, RenderOutcome, SYNTHETIC_USERS, StageTimes, UserFrames, UserId, report_wire,
};
use crate::state::ServerState;
use crate::store::Show;
use crate::world::{DomeFrame, DomeShot, World, WorldId};

/// The largest cube face rendered, pixels (without its border): what a warp table addresses.
/// A session's `max_render_pixels` bounds it first, border and all (1438 px, 1440 with the
/// border, at the default 1920 x 1080).
pub const MAX_FACE: u32 = MAX_TABLE_FACE - 2 * BORDER;

/// The smallest cube face rendered, pixels.
pub const MIN_FACE: u32 = 64;

/// The JPEG quality of the dome output should the protocol's default output not be JPEG.
const DOME_JPEG_QUALITY: u8 = 85;

/// How long one face may take to come back before the frame is given up.
const FACE_PATIENCE: Duration = Duration::from_secs(5);

/// Outcomes the render side may hold for the dome's camera: one face at a time is in flight.
const OUTCOMES: usize = 2;

pub use crate::dome_camera::CAMERA_FRESH;

/// The cube faces in the order of [`mrdome_render::projection::cube_faces`]: the direction
/// each looks along in the cube's frame ([`DomeMapping::cube`] turns the cube about the dome's
/// axis).
pub const FACES: [&str; 6] = ["+x", "-x", "+y", "-y", "+z", "-z"];

/// The user id of world `world`'s dome camera: one of the server's own
/// ([`SYNTHETIC_USERS`]), never a real user's.
pub fn dome_user(world: WorldId) -> UserId {
    SYNTHETIC_USERS | world
}

/// The side of the cube faces (without their border) for a `size` px domemaster of
/// `fov_degrees`: the domemaster's angular resolution (`2 size / fov` pixels a radian), within
/// [`MIN_FACE`]..=[`MAX_FACE`] and with its border within `max_pixels` (the session's
/// `max_render_pixels`).
pub fn face_size(dome: &DomeConfig, max_pixels: u32) -> u32 {
    let per_radian = 2.0 * f64::from(dome.size) / dome.fov_degrees.to_radians();
    // A 90-degree face spans tan(45°) = 1 on either side of its centre: 2 / (pi / 2) radians
    // a unit at its centre, where a pixel is widest in angle.
    let wanted = (per_radian.ceil() as u32).clamp(MIN_FACE, MAX_FACE);
    let fits = (f64::from(max_pixels).sqrt().floor() as u32).saturating_sub(2 * BORDER);
    wanted.min(fits.max(1))
}

/// Where one output pixel samples the cube: a face (index into [`FACES`]), pixel coordinates
/// on it in sixteenths of a pixel (pixel centres at `i + 0.5`), and the mesh's intensity (255
/// for 1); or the background, outside the image circle or the mesh. Six bytes a pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tap {
    u: u16,
    v: u16,
    face: u8,
    gain: u8,
}

impl Tap {
    const OUTSIDE: Self = Self {
        u: 0,
        v: 0,
        face: u8::MAX,
        gain: 0,
    };

    /// Sub-pixel steps of a tap's coordinates (a power of two): faces up to
    /// [`MAX_TABLE_FACE`] pixels fit in 16 bits.
    const STEPS: u32 = 16;

    fn new(face: usize, [u, v]: [f64; 2], intensity: f64) -> Self {
        let steps = f64::from(Self::STEPS);
        let fixed = |c: f64| (c * steps).round().clamp(0.0, f64::from(u16::MAX)) as u16;
        Self {
            u: fixed(u),
            v: fixed(v),
            face: face as u8,
            gain: (intensity * 255.0).round().clamp(0.0, 255.0) as u8,
        }
    }
}

/// The largest face side a warp table addresses, pixels.
pub const MAX_TABLE_FACE: u32 = 4096;

/// The cube face a world direction falls on (the face of `cube` it is most nearly along), in
/// the order of [`FACES`], and the pixel coordinates it projects to on that face's camera
/// (`poses`, the cube's, border included).
pub fn face_and_pixel(
    cube: &FaceCube,
    poses: &[Pose; 6],
    dir: [f64; 3],
) -> Option<(usize, [f64; 2])> {
    let (face, _) = cube.face_of(dir);
    let pose = &poses[face];
    let eye = pose.position.map(f64::from);
    let point = [eye[0] + dir[0], eye[1] + dir[1], eye[2] + dir[2]];
    pose.project(point).map(|pixel| (face, pixel))
}

/// What the output pixel at `(x, y)` (pixel coordinates, centres at `i + 0.5`) shows, by the
/// f64 mapping: the direction it looks along in world space (after the mesh, the crop and
/// offset, the domemaster and the heading) and the mesh's intensity there; `None` outside the
/// image circle or the mesh. The warp's table is made of this; `mrdome bench dome` ray-casts it.
#[derive(Debug)]
pub struct DomeMapping {
    master: Domemaster,
    dome: DomeConfig,
    mesh: Option<Vec<Option<Texel>>>,
    output: [u32; 2],
}

impl DomeMapping {
    /// The mapping of `dome`, its mesh read from its file.
    ///
    /// # Errors
    /// The dome's settings are out of range, or its mesh file is refused.
    pub fn new(dome: &DomeConfig) -> Result<Self, String> {
        let master = dome.domemaster()?;
        let output = dome.output();
        let mesh = dome
            .mesh_warp()?
            .map(|mesh| mesh.rasterize(output[0], output[1]));
        Ok(Self {
            master,
            dome: dome.clone(),
            mesh,
            output,
        })
    }

    /// The output image's `[width, height]`, pixels.
    pub fn output(&self) -> [u32; 2] {
        self.output
    }

    /// The direction output pixel `(x, y)` looks along (world space, unit length) and the
    /// intensity it shows it at; for pixel centres, `x = i + 0.5`.
    pub fn direction(&self, x: f64, y: f64) -> Option<([f64; 3], f64)> {
        let [cw, ch] = self.dome.cropped().map(f64::from);
        let (cx, cy, intensity) = match &self.mesh {
            Some(texels) => {
                let (i, j) = (x.floor() as usize, y.floor() as usize);
                let texel = (*texels.get(j * self.output[0] as usize + i)?)?;
                (texel.u * cw, (1.0 - texel.v) * ch, texel.intensity)
            }
            None => (x, y, 1.0),
        };
        let side = f64::from(self.dome.size);
        let [left, _, _, top] = self.dome.crop;
        let [right, up] = self.dome.offset;
        let u = cx + left * side - right * side;
        let v = cy + top * side + up * side;
        Some((self.heading(self.master.direction(u, v)?), intensity))
    }

    /// The cube of faces about the dome's axis (the domemaster's centre), its view's up toward
    /// the front rim (the bottom of the domemaster): four faces up to 180 degrees, with an
    /// edge on the axis; five up to 250.5, the axis through the middle of one
    /// ([`Cube::for_fov`]).
    pub fn cube(&self) -> FaceCube {
        let (sin, cos) = self.dome.tilt_degrees.to_radians().sin_cos();
        // Both as `Domemaster::direction` tilts them: the zenith, and the front (-z).
        let axis = self.heading([0.0, cos, -sin]);
        let front = self.heading([0.0, -sin, -cos]);
        FaceCube::looking(Cube::for_fov(self.dome.fov_degrees), axis, front)
    }

    /// A direction of the dome eye's frame in world space: the heading turns the dome about
    /// +y, positive from -z toward -x.
    fn heading(&self, [dx, dy, dz]: [f64; 3]) -> [f64; 3] {
        let (sin, cos) = self.dome.heading_degrees.to_radians().sin_cos();
        [dx * cos + dz * sin, dy, -dx * sin + dz * cos]
    }
}

/// The dome's output as taps into up to six source images: for each output pixel, computed
/// once from the f64 mapping, the image and point it samples and the mesh's intensity there.
/// Sampling is bilinear on the sources' sRGB bytes (not linear light), clamped at each image's
/// edges, times the intensity; outside the image circle, the mesh or every source, the
/// background.
#[derive(Debug)]
struct Table {
    output: [u32; 2],
    taps: Vec<Tap>,
    background: [u8; 4],
    used: [bool; 6],
}

impl Table {
    /// The table of `mapping`, each direction (world space) sampled where `tap_of` says: the
    /// source image's index and pixel coordinates, or none.
    fn new(
        mapping: &DomeMapping,
        background: [u8; 3],
        tap_of: impl Fn([f64; 3]) -> Option<(usize, [f64; 2])>,
    ) -> Self {
        let [width, height] = mapping.output();
        let mut taps = Vec::with_capacity(width as usize * height as usize);
        let mut used = [false; 6];
        for y in 0..height {
            for x in 0..width {
                let tap = mapping
                    .direction(f64::from(x) + 0.5, f64::from(y) + 0.5)
                    .and_then(|(dir, gain)| tap_of(dir).map(|(image, uv)| (image, uv, gain)))
                    .map_or(Tap::OUTSIDE, |(image, uv, gain)| {
                        used[image] = true;
                        Tap::new(image, uv, gain)
                    });
                taps.push(tap);
            }
        }
        let [r, g, b] = background;
        Self {
            output: [width, height],
            taps,
            background: [r, g, b, 255],
            used,
        }
    }

    /// Writes the output (RGBA8, row 0 at the top) sampled from `images` (each RGBA8 of
    /// `size`; `None` reads as the background), in bands of rows on every core.
    fn sample_into(&self, images: [Option<&[u8]>; 6], size: [u32; 2], out: &mut Vec<u8>) {
        out.clear();
        out.resize(self.taps.len() * 4, 0);
        let width = self.output[0] as usize;
        let threads = std::thread::available_parallelism().map_or(1, usize::from);
        let rows_per_band = (self.output[1] as usize).div_ceil(threads).max(1);
        let size = size.map(|n| n as usize);
        std::thread::scope(|scope| {
            for (band, pixels) in out.chunks_mut(rows_per_band * width * 4).enumerate() {
                let taps = &self.taps[band * rows_per_band * width..];
                scope.spawn(move || {
                    for (pixel, tap) in pixels.chunks_exact_mut(4).zip(taps) {
                        let value = match images.get(usize::from(tap.face)).copied().flatten() {
                            Some(image) => sample(image, size, *tap),
                            None => self.background,
                        };
                        pixel.copy_from_slice(&value);
                    }
                });
            }
        });
    }
}

/// The dome's output made from cube faces around the eye ([`face_and_pixel`] of each
/// direction). Each face is drawn [`BORDER`] pixels beyond its 90 degrees, so that a bilinear
/// tap at its edge reads drawn pixels, never a clamped one.
#[derive(Debug)]
pub struct Warp {
    dome: DomeConfig,
    face: u32,
    cube: FaceCube,
    poses: [Pose; 6],
    table: Table,
}

impl Warp {
    /// The warp of `dome` from faces `face` pixels square.
    ///
    /// # Errors
    /// The dome's settings are out of range ([`DomeConfig::domemaster`]), or its mesh file is
    /// refused.
    pub fn new(dome: &DomeConfig, face: u32) -> Result<Self, String> {
        if !(1..=MAX_FACE).contains(&face) {
            return Err(format!(
                "cube faces must be 1 to {MAX_FACE} pixels a side, not {face}"
            ));
        }
        let mapping = DomeMapping::new(dome)?;
        let cube = mapping.cube();
        let poses = std::array::from_fn(|f| cube.face_pose(f, dome.eye, face, BORDER));
        let table = Table::new(&mapping, dome.background.0, |dir| {
            face_and_pixel(&cube, &poses, dir)
        });
        Ok(Self {
            dome: dome.clone(),
            face,
            cube,
            poses,
            table,
        })
    }

    /// The settings it was made for.
    pub fn dome(&self) -> &DomeConfig {
        &self.dome
    }

    /// The side of the faces it samples, pixels across their 90 degrees.
    pub fn face(&self) -> u32 {
        self.face
    }

    /// The side of each face's image, its border included, pixels.
    pub fn target_side(&self) -> u32 {
        self.face + 2 * BORDER
    }

    /// The cube the faces make about the dome's axis.
    pub fn cube(&self) -> &FaceCube {
        &self.cube
    }

    /// The output image's `[width, height]`, pixels.
    pub fn output(&self) -> [u32; 2] {
        self.table.output
    }

    /// The cameras of the six faces, in the order of [`FACES`], each [`Warp::target_side`]
    /// pixels square.
    pub fn poses(&self) -> &[Pose; 6] {
        &self.poses
    }

    /// Which faces any pixel samples, in the order of [`FACES`].
    pub fn needed(&self) -> [bool; 6] {
        self.table.used
    }

    /// Writes the output image (RGBA8, [`Warp::output`] pixels, row 0 at the top) sampled
    /// from `faces` (each RGBA8, [`Warp::target_side`] pixels square; a face of any other
    /// length reads as the background).
    pub fn warp(&self, faces: &[Vec<u8>; 6], out: &mut Vec<u8>) {
        let side = self.target_side();
        let n = side as usize;
        let images =
            std::array::from_fn(|i| Some(faces[i].as_slice()).filter(|f| f.len() == n * n * 4));
        self.table.sample_into(images, [side, side], out);
    }
}

/// The dome's output reprojected from one dome camera's composite: each output pixel's
/// direction through the camera's lens ([`DomeCamera::pixel`]).
#[derive(Debug)]
pub struct CameraWarp {
    dome: DomeConfig,
    camera: DomeCamera,
    table: Table,
}

impl CameraWarp {
    /// The warp of `dome` from `camera`'s frames.
    ///
    /// # Errors
    /// The dome's settings are out of range, or its mesh file is refused.
    pub fn new(dome: &DomeConfig, camera: DomeCamera) -> Result<Self, String> {
        let [width, height] = camera.size();
        if !(1..=MAX_TABLE_FACE).contains(&width) || !(1..=MAX_TABLE_FACE).contains(&height) {
            return Err(format!(
                "a dome camera's frames must be 1 to {MAX_TABLE_FACE} pixels a side, not {}x{}",
                width, height
            ));
        }
        let mapping = DomeMapping::new(dome)?;
        let table = Table::new(&mapping, dome.background.0, |dir| {
            camera.pixel(dir).map(|uv| (0, uv))
        });
        Ok(Self {
            dome: dome.clone(),
            camera,
            table,
        })
    }

    /// The settings and the camera it was made for.
    pub fn made_for(&self) -> (&DomeConfig, &DomeCamera) {
        (&self.dome, &self.camera)
    }

    /// The output image's `[width, height]`, pixels.
    pub fn output(&self) -> [u32; 2] {
        self.table.output
    }

    /// Writes the output image sampled from `frame` (RGBA8, the camera's frame size; another
    /// length reads as the background).
    pub fn warp(&self, frame: &[u8], out: &mut Vec<u8>) {
        let size = self.camera.size();
        let whole = frame.len() == size[0] as usize * size[1] as usize * 4;
        let mut images = [None; 6];
        images[0] = Some(frame).filter(|_| whole);
        self.table.sample_into(images, size, out);
    }
}

/// The bilinear sample of a `size` RGBA8 image at a tap's point (sixteenths of a pixel,
/// pixel centres at `i + 0.5`), clamped to the image, times the tap's gain; opaque. Integer
/// arithmetic throughout, rounded once.
fn sample(image: &[u8], [w, h]: [usize; 2], tap: Tap) -> [u8; 4] {
    let steps = Tap::STEPS as i32;
    let x = (i32::from(tap.u) - steps / 2).clamp(0, (w as i32 - 1) * steps);
    let y = (i32::from(tap.v) - steps / 2).clamp(0, (h as i32 - 1) * steps);
    let (x0, y0) = ((x / steps) as usize, (y / steps) as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x % steps) as u32, (y % steps) as u32);
    let (gx, gy) = (Tap::STEPS - fx, Tap::STEPS - fy);
    let at = |x: usize, y: usize, c: usize| u32::from(image[(y * w + x) * 4 + c]);
    let gain = u32::from(tap.gain);
    // The weights sum to STEPS² = 256 and the gain to 255: divide by their product.
    let whole = Tap::STEPS * Tap::STEPS * 255;
    let mut out = [0, 0, 0, 255];
    for (c, value) in out.iter_mut().enumerate().take(3) {
        let top = at(x0, y0, c) * gx + at(x1, y0, c) * fx;
        let bottom = at(x0, y1, c) * gx + at(x1, y1, c) * fx;
        let mixed = (top * gy + bottom * fy) * gain;
        *value = ((mixed + whole / 2) / whole).min(255) as u8;
    }
    out
}

/// Makes a warp table on the blocking pool (`task` names it in errors).
async fn table<T: Send + 'static>(
    task: &'static str,
    make: impl FnOnce() -> Result<T, String> + Send + 'static,
) -> Result<Arc<T>, DomeError> {
    tokio::task::spawn_blocking(make)
        .await
        .map_err(|source| DomeError::Task { task, source })?
        .map(Arc::new)
        .map_err(DomeError::Settings)
}

/// What one dome frame is warped from.
#[derive(Debug, Clone)]
enum Source {
    /// The cube faces in the canvas.
    Faces(Arc<Warp>),
    /// A dome camera's composite.
    Camera(Arc<CameraWarp>, Arc<[u8]>),
}

impl Source {
    fn output(&self) -> [u32; 2] {
        match self {
            Source::Faces(warp) => warp.output(),
            Source::Camera(warp, _) => warp.output(),
        }
    }
}

/// Warps `source` into the dome's output in `canvas` and encodes it as JPEG at `quality` into
/// its `jpeg`.
fn canvas_encode(source: &Source, canvas: &mut Canvas, quality: u8) -> Result<(), DomeError> {
    match source {
        Source::Faces(warp) => warp.warp(&canvas.faces, &mut canvas.rgba),
        Source::Camera(warp, frame) => warp.warp(frame, &mut canvas.rgba),
    }
    let codec = match canvas.codec.take() {
        Some(codec) => codec,
        None => JpegCodec::new()?,
    };
    let codec = canvas.codec.insert(codec);
    let [width, height] = source.output();
    codec.encode_rgba(&canvas.rgba, width, height, quality, &mut canvas.jpeg)?;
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
    camera_warp: Option<Arc<CameraWarp>>,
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
        camera_warp: None,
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
        let dome = match world.config().dome.clone() {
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
        let sequence = world.dome_sequence() + 1;
        let at = state.clock.now();
        let capture_time_us =
            u64::try_from(state.clock.since(state.started).as_micros()).unwrap_or(u64::MAX);
        let mut canvas = self.canvas.take().unwrap_or_default();
        let mut stages = StageTimes::default();
        let camera = world
            .dome_camera()
            .filter(|shot| state.clock.since(shot.at) <= CAMERA_FRESH);
        let source = match camera {
            Some(shot) => self.camera_source(dome, shot).await,
            None => self.faces_source(dome, world.render_pixels()).await,
        };
        let source = match source {
            Ok(source) => source,
            Err(err) => {
                self.canvas = Some(canvas);
                return Err(err);
            }
        };
        let drawn = match &source {
            Source::Camera(..) => Ok(()),
            Source::Faces(_) if world.show().show == Show::Stopped => {
                // Between shows there is nothing virtual to show: the dome is dark.
                canvas.faces.iter_mut().for_each(Vec::clear);
                Ok(())
            }
            Source::Faces(warp) => {
                self.faces(state, world, backend, warp, &mut canvas, &mut stages)
                    .await
            }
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
        let [width, height] = source.output();
        let (canvas, encoded) = tokio::task::spawn_blocking(move || {
            let result = canvas_encode(&source, &mut canvas, quality);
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
            stage_us.extend(report_wire(None, 0, None));
            let header = RenderedFrameHeader {
                sequence,
                capture_time_us,
                format: PixelFormat::Jpeg,
                width,
                height,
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

    /// The warp from cube faces of `face_size` for `dome`, made again when either changes.
    async fn faces_source(
        &mut self,
        dome: &DomeConfig,
        max_pixels: u32,
    ) -> Result<Source, DomeError> {
        let face = face_size(dome, max_pixels);
        if let Some(warp) = &self.warp
            && warp.dome() == dome
            && warp.face() == face
        {
            return Ok(Source::Faces(Arc::clone(warp)));
        }
        let dome = dome.clone();
        let made = table("dome warp table", move || Warp::new(&dome, face)).await?;
        self.warp = Some(Arc::clone(&made));
        Ok(Source::Faces(made))
    }

    /// The warp from the dome camera's composite `shot`, made again when the dome or the
    /// camera changes.
    async fn camera_source(
        &mut self,
        dome: &DomeConfig,
        shot: DomeShot,
    ) -> Result<Source, DomeError> {
        let camera = shot.camera;
        if let Some(warp) = &self.camera_warp
            && warp.made_for() == (dome, &camera)
        {
            return Ok(Source::Camera(Arc::clone(warp), shot.rgba));
        }
        let dome = dome.clone();
        let made = table("dome camera warp table", move || {
            CameraWarp::new(&dome, camera)
        })
        .await?;
        self.camera_warp = Some(Arc::clone(&made));
        Ok(Source::Camera(made, shot.rgba))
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
        let face = warp.target_side();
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
                learn_cloth: false,
                cloth_spread: None,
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
pub(crate) mod tests {
    use super::*;

    /// Face images whose pixels say where they are: red is x, green y, blue 40 and the face's
    /// index times 30 (never dark, whichever face).
    fn labelled_faces(n: u32) -> [Vec<u8>; 6] {
        std::array::from_fn(|face| {
            let mut image = Vec::with_capacity((n * n * 4) as usize);
            for y in 0..n {
                for x in 0..n {
                    image.extend_from_slice(&[x as u8, y as u8, 40 + face as u8 * 30, 255]);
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
            assert_eq!(warp.target_side(), face + 2 * BORDER);
            let faces = labelled_faces(warp.target_side());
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
                let (expected_face, [u, v]) =
                    face_and_pixel(warp.cube(), warp.poses(), dir).expect("on a face");
                assert_eq!(
                    usize::from((b - 40) / 30),
                    expected_face,
                    "{name} at {fov} {tilt}"
                );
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
            // Outside the circle: black.
            assert_eq!(&out[..4], &[0, 0, 0, 255]);
            // However tilted, the cube sits about the dome's axis: up to 180 degrees four faces
            // with an edge on the axis (two faces meet at the centre pixel's column), beyond it
            // five with the axis through the middle of one.
            let needed = warp.needed().iter().filter(|&&n| n).count();
            let zenith = master.direction(64.0, 64.0).expect("the centre");
            let (_, [u, v]) = face_and_pixel(warp.cube(), warp.poses(), zenith).expect("a face");
            let middle = f64::from(warp.target_side()) / 2.0;
            if fov <= 180.0 {
                assert_eq!(warp.cube().cube(), Cube::Edge);
                assert_eq!(needed, 4, "faces at {fov} {tilt}");
                let left = warp
                    .cube()
                    .face_of(master.direction(63.5, 64.0).expect("in"))
                    .0;
                let right = warp
                    .cube()
                    .face_of(master.direction(64.5, 64.0).expect("in"))
                    .0;
                assert_ne!(left, right, "an edge through the centre at {fov} {tilt}");
            } else {
                assert_eq!(warp.cube().cube(), Cube::Face);
                assert_eq!(needed, 5, "faces at {fov} {tilt}");
                // (The faces' cameras are stored in f32.)
                assert!(
                    (u - middle).abs() < 1e-3 && (v - middle).abs() < 1e-3,
                    "the zenith at the middle of its face: {u} {v}"
                );
            }
        }
    }

    fn near(a: [f64; 3], b: [f64; 3]) -> bool {
        angle(a, b) < 1e-9
    }

    #[test]
    fn crop_offset_and_heading_move_the_image_where_they_say() {
        let plain = DomeConfig {
            size: 200,
            ..DomeConfig::default()
        };
        let base = DomeMapping::new(&plain).expect("a mapping");
        let cropped = DomeConfig {
            crop: [0.1, 0.2, 0.05, 0.15],
            offset: [0.05, -0.1],
            background: mrdome_protocol::KeyColor::new(10, 20, 30),
            ..plain.clone()
        };
        let mapping = DomeMapping::new(&cropped).expect("a mapping");
        assert_eq!(mapping.output(), [140, 160]);
        for (x, y) in [(0.5, 0.5), (70.5, 80.5), (139.5, 10.5), (20.5, 159.5)] {
            // Cut 20 px off the left and 30 off the top; the circle moved 10 px right, 20 down.
            let (u, v) = (x + 20.0 - 10.0, y + 30.0 - 20.0);
            match (mapping.direction(x, y), base.direction(u, v)) {
                (Some((a, ga)), Some((b, _))) => assert!(near(a, b) && ga == 1.0, "{x} {y}"),
                (None, None) => {}
                other => panic!("{x} {y}: {other:?}"),
            }
        }
        // Turned 90 degrees: the front (bottom centre) looks along -x rather than -z.
        let turned = DomeConfig {
            heading_degrees: 90.0,
            ..plain.clone()
        };
        let front = DomeMapping::new(&turned)
            .expect("a mapping")
            .direction(100.0, 199.9)
            .expect("inside")
            .0;
        assert!(front[0] < -0.99 && front[2].abs() < 0.05, "{front:?}");
        // The background outside the circle.
        let face = 64;
        let warp = Warp::new(&cropped, face).expect("a warp");
        let mut out = Vec::new();
        warp.warp(&labelled_faces(warp.target_side()), &mut out);
        assert_eq!(out.len(), 140 * 160 * 4);
        assert_eq!(&out[..4], &[10, 20, 30, 255]);
    }

    #[test]
    fn an_identity_mesh_moves_nothing_and_a_known_mesh_moves_pixels_where_it_says() {
        use mrdome_model::mesh_warp::MeshWarp;
        let dir = std::env::temp_dir().join(format!("mrdome-dome-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a directory");
        let plain = DomeConfig {
            size: 128,
            ..DomeConfig::default()
        };
        let face = 64;
        let faces = labelled_faces(face + 2 * BORDER);
        let warp_of = |dome: &DomeConfig| {
            let warp = Warp::new(dome, face).expect("a warp");
            let mut out = Vec::new();
            warp.warp(&faces, &mut out);
            (warp, out)
        };
        let (_, unwarped) = warp_of(&plain);
        let identity = dir.join("identity.data");
        std::fs::write(&identity, MeshWarp::identity(9, 9, 1.0).to_text()).expect("written");
        let meshed = DomeConfig {
            mesh: Some(identity),
            ..plain.clone()
        };
        let (_, through_identity) = warp_of(&meshed);
        assert!(
            through_identity == unwarped,
            "the identity mesh moved pixels"
        );

        // The right half of the domemaster across a 2:1 projector image, dimmed to half at
        // its bottom edge.
        let mut half = MeshWarp::identity(5, 5, 2.0).to_text();
        half = half
            .lines()
            .map(|line| {
                let n: Vec<f64> = line
                    .split_whitespace()
                    .filter_map(|v| v.parse().ok())
                    .collect();
                if n.len() == 5 {
                    let dim = 0.5 + 0.5 * (n[1] + 1.0) / 2.0;
                    format!("{} {} {} {} {}\n", n[0], n[1], 0.5 + 0.5 * n[2], n[3], dim)
                } else {
                    format!("{line}\n")
                }
            })
            .collect();
        let known = dir.join("half.data");
        std::fs::write(&known, half).expect("written");
        let warped = DomeConfig {
            mesh: Some(known),
            projector: Some([256, 128]),
            ..plain.clone()
        };
        let mapping = DomeMapping::new(&warped).expect("a mapping");
        let base = DomeMapping::new(&plain).expect("a mapping");
        for (x, y) in [(128.5, 64.5), (10.5, 60.5), (200.5, 100.5), (250.5, 70.5)] {
            // Output x across 256 px is domemaster x 64 + x / 4; y is the same row.
            let (u, v) = (64.0 + x / 4.0, y);
            let (a, gain) = mapping.direction(x, y).expect("inside the mesh");
            let (b, _) = base.direction(u, v).expect("inside the circle");
            assert!(near(a, b), "{x} {y}: {a:?} against {b:?}");
            let dim = 0.5 + 0.5 * (1.0 - y / 128.0);
            assert!((gain - dim).abs() < 1e-9, "{x} {y}: {gain}");
        }
        let (warp, out) = warp_of(&warped);
        assert_eq!(warp.output(), [256, 128]);
        // Toward the bottom the mesh dims what the plain warp shows there (blue: the face).
        let (x, y) = (128usize, 100usize);
        let plain_at = (y * 128 + 96) * 4;
        let got = out[(y * 256 + x) * 4 + 2];
        assert!(unwarped[plain_at + 2] >= 40, "a face with blue in it");
        let want = f64::from(unwarped[plain_at + 2]) * (0.5 + 0.5 * (1.0 - 100.5 / 128.0));
        assert!((f64::from(got) - want).abs() <= 1.5, "{got} against {want}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// An equidistant camera at the eye looking straight up, its image's top toward world +z
    /// (the back) and its right toward +x: its 180-degree image is the untilted domemaster.
    pub(crate) fn camera_looking_up(size: u32) -> DomeCamera {
        let half = size as f32 / 2.0;
        let f = half / std::f32::consts::FRAC_PI_2;
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let pose = Pose {
            position: [0.0, 1.3, 0.0],
            orientation: [s, 0.0, 0.0, s],
            intrinsics: mrdome_protocol::Intrinsics {
                fx: f,
                fy: f,
                cx: half,
                cy: half,
            },
            lens: mrdome_protocol::Lens::Equidistant { fov_degrees: 180.0 },
        };
        DomeCamera::new(pose, size, size).expect("a fisheye camera")
    }

    /// A smooth image whose pixels say where they are: red x, green y (half a level a pixel).
    pub(crate) fn smooth_image(size: u32) -> Vec<u8> {
        (0..size * size)
            .flat_map(|i| [(i % size / 2) as u8, (i / size / 2) as u8, 90, 255])
            .collect()
    }

    #[test]
    fn a_dome_camera_looking_up_reprojects_onto_the_domemaster_unmoved() {
        const SIZE: u32 = 128;
        let dome = DomeConfig {
            size: SIZE,
            ..DomeConfig::default()
        };
        let camera = camera_looking_up(SIZE);
        let pinhole = Pose {
            lens: mrdome_protocol::Lens::Pinhole,
            ..*camera.pose()
        };
        let refused = DomeCamera::new(pinhole, SIZE, SIZE).expect_err("a pinhole");
        assert!(refused.contains("fisheye lens"), "{refused}");
        let warp = CameraWarp::new(&dome, camera).expect("a warp");
        let frame = smooth_image(SIZE);
        let mut out = Vec::new();
        warp.warp(&frame, &mut out);
        let master = dome.domemaster().expect("valid");
        let mut inside = 0;
        for y in 0..SIZE {
            for x in 0..SIZE {
                let at = ((y * SIZE + x) * 4) as usize;
                let centre = (f64::from(x) + 0.5, f64::from(y) + 0.5);
                // Clear of the rim, where the camera's frame ends too.
                if master.direction(centre.0, centre.1).is_none()
                    || (centre.0 - 64.0).hypot(centre.1 - 64.0) > 62.0
                {
                    continue;
                }
                inside += 1;
                for c in 0..3 {
                    assert!(
                        out[at + c].abs_diff(frame[at + c]) <= 1,
                        "({x}, {y}) channel {c}: {} against the camera's {}",
                        out[at + c],
                        frame[at + c]
                    );
                }
            }
        }
        assert!(inside > 11_000, "{inside}");
        // Outside its field of view (a dome wider than the lens): the background.
        let wide = DomeConfig {
            fov_degrees: 240.0,
            ..dome.clone()
        };
        let warp = CameraWarp::new(&wide, camera).expect("a warp");
        warp.warp(&frame, &mut out);
        let rim = ((64 * SIZE + 1) * 4) as usize;
        assert_eq!(
            &out[rim..rim + 4],
            &[0, 0, 0, 255],
            "beyond the lens's 180 degrees"
        );
        // A frame of the wrong size reads as the background.
        warp.warp(&frame[..100], &mut out);
        assert!(out.chunks(4).all(|p| p == [0, 0, 0, 255]));
    }

    #[test]
    fn faces_follow_the_domemasters_resolution_within_limits() {
        let dome = |size| DomeConfig {
            size,
            ..DomeConfig::default()
        };
        assert_eq!(face_size(&dome(1024), u32::MAX), 652);
        assert_eq!(face_size(&dome(64), u32::MAX), MIN_FACE);
        // At every size at least the 2 W / fov: 2608 px for a 4096 px half-sphere.
        assert_eq!(face_size(&dome(4096), u32::MAX), 2608);
        for size in [512, 1024, 2048, 4096] {
            let wanted = 2.0 * f64::from(size) / std::f64::consts::PI;
            assert!(
                f64::from(face_size(&dome(size), u32::MAX)) >= wanted,
                "{size}"
            );
        }
        // Border and all within the session's pixels.
        assert_eq!(face_size(&dome(1024), 300 * 300), 300 - 2 * BORDER);
        assert_eq!(face_size(&dome(4096), 1920 * 1080), 1438);
        assert!(dome_user(3) > 1 << 62 && crate::frame_slot::is_synthetic(dome_user(3)));
    }
}
