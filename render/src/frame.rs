//! What goes into one frame and what comes out: the inputs ([`Frame`]: camera pixels, pose,
//! colour transfer), where the render comes from, and the report ([`FrameReport`]: the phase
//! timings and, when colour transfer ran, the statistics it used).

use std::time::{Duration, Instant};

use mrdome_protocol::Pose;

use super::projection::PixelRect;
use mrdome_model::chroma_key::Keyer;
use mrdome_model::color_transfer::{TransferReport, TransferRequest};
use mrdome_model::imposter::Card;

/// Cards drawn in one view at most (`MAX_CARDS` in `imposter.wgsl`); people beyond it are not
/// drawn, so they are in front of everything, as real things without an imposter are.
pub const MAX_CARDS: usize = 16;

/// A person's card in one view (turned toward that camera) and their atlas layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Imposter {
    pub card: Card,
    pub layer: u32,
}

/// The people of one frame: the cards to draw in this view, the silhouettes this camera
/// captures (cards turned toward this camera, the layers they fill), and everyone as shadow
/// casters in virtual light (in any orientation: each light turns them toward itself).
#[derive(Debug, Clone, Copy, Default)]
pub struct People<'a> {
    pub imposters: &'a [Imposter],
    pub captures: &'a [Imposter],
    pub casters: &'a [Imposter],
    /// When these people were seen, which paces their shadows' redraws (`shadows.people_hz`):
    /// the server gives its clock's time; `None` takes the wall clock's.
    pub seen_at: Option<Instant>,
}

/// Where the time of one frame went, measured on the CPU around each phase.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderTimings {
    /// Writing uniforms and the camera frame into the mapped upload buffer.
    pub upload: Duration,
    /// Recording and submitting the frame, and waiting until the GPU has finished it.
    pub render: Duration,
    /// Copying the finished frame out of the mapped readback buffer.
    pub readback: Duration,
}

impl RenderTimings {
    pub fn total(&self) -> Duration {
        self.upload + self.render + self.readback
    }
}

/// One rendered frame's timings, the shadow maps it redrew and, when colour transfer ran, its
/// statistics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameReport {
    pub timings: RenderTimings,
    pub transfer: Option<TransferReport>,
    /// Shadow-map layers this frame drew (0 when nothing that casts or lights them changed).
    pub shadow_layers_drawn: usize,
}

/// A view of several cameras rendered together
/// ([`Renderer::render_view`](super::Renderer::render_view)): the timings and shadow maps of
/// the whole view, and each camera's colour statistics, in camera order.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ViewReport {
    pub timings: RenderTimings,
    /// Camera `i`'s statistics when its colour transfer ran; `None` past the last camera.
    pub transfers: [Option<TransferReport>; super::plan::MAX_VIEWS],
    pub shadow_layers_drawn: usize,
}

/// What the composite blends over the video.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum RenderSource {
    /// Draw the scene with the mesh pass (when the scene has meshes).
    Scene,
    /// Use whatever the render texture already holds, drawn inside the given rectangle
    /// (`None`: nothing drawn).
    Preloaded(Option<PixelRect>),
    /// A cube face of a fisheye camera: the mesh pass draws it, and nothing else of a frame
    /// runs (no video, key, transfer, composite or readback); the warp reads its targets.
    Face,
    /// A fisheye camera's frame: its render is its faces resampled through the lens by the
    /// warp, covering the given rectangle (`None`: nothing drawn in any face).
    Warped(Option<PixelRect>),
}

/// One frame's inputs.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Tightly packed sRGB RGBA8, row 0 at the top; `None` shows the scene's backdrop.
    pub camera_rgba: Option<&'a [u8]>,
    pub pose: &'a Pose,
    /// The user's key; `None` keys nothing (every camera pixel is real).
    pub keyer: Option<&'a Keyer>,
    /// The other people in the dome, as imposters.
    pub people: People<'a>,
    pub transfer: &'a TransferRequest,
}
