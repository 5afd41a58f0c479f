//! The frame plan: what one frame does, decided on the CPU before anything is recorded.
//!
//! [`view`] takes one camera's inputs (a camera frame or none, a key or none, the colour
//! transfer asked for, where the meshes land on screen, whether there are people to draw) and
//! what the scene and that camera's targets can do ([`Capabilities`]), and returns a
//! [`ViewPlan`]: how the frame is keyed, what is rendered where, what is composited where, which
//! colour transfer runs with which statistics grid, and what the people's imposters do. A
//! [`FramePlan`] holds the views of one frame (one camera, or several, such as the six faces of
//! a cube) and the order of its steps: every view's preparation (uniforms, camera frame, key,
//! silhouette capture), the shared shadow maps once, then every view's recording (mesh pass and
//! what follows it, statistics, composite, readback copies). It is plain data, with no GPU in
//! it: the renderer runs it, each pass recording its part of each view.

use mrdome_protocol::ColorTransferMode;

use super::color_stats::{self, Plan as StatsPlan};
use super::projection::PixelRect;

/// Cameras one view holds at most (a cube's six faces).
pub const MAX_VIEWS: usize = 6;

/// Whether a view has a camera frame to show and match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Video {
    /// No camera frame: the composite paints the backdrop under the render.
    None,
    /// A camera frame, uploaded with the uniforms.
    Camera,
}

/// How a view's camera frame is keyed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Keying {
    /// Nothing keyed: no camera frame, or a scene that keys nothing.
    None,
    /// A camera frame without a key colour in a scene that keys: every pixel is real, copied
    /// where the composite reads a keyed frame.
    Copy,
    /// The chroma key runs; with `writes_plain` it also writes the finished frame wherever the
    /// composite does not run (the video on real pixels, the backdrop on the cloth).
    Key { writes_plain: bool },
}

/// Where the render the composite blends over the video comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Render {
    /// Nothing is rendered in this view.
    None,
    /// The mesh pass (and the fire, phantoms and imposters after it) draws inside the
    /// rectangle.
    Scene(PixelRect),
    /// A render the caller loaded covers the rectangle; nothing is drawn.
    Preloaded(PixelRect),
    /// A fisheye camera's cube faces, drawn as views of their own, resampled through its lens
    /// cover the rectangle; nothing is drawn in this view.
    Warped(PixelRect),
}

impl Render {
    /// Where something is rendered, drawn or preloaded.
    pub fn rect(&self) -> Option<PixelRect> {
        match *self {
            Render::None => None,
            Render::Scene(rect) | Render::Preloaded(rect) | Render::Warped(rect) => Some(rect),
        }
    }

    /// Where the mesh pass draws.
    pub fn drawn(&self) -> Option<PixelRect> {
        match *self {
            Render::Scene(rect) => Some(rect),
            Render::None | Render::Preloaded(_) | Render::Warped(_) => None,
        }
    }
}

/// A region of a view's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Region {
    None,
    Full,
    Rect(PixelRect),
}

impl Region {
    /// `rect`, as the whole frame when it covers it.
    fn of(rect: Option<PixelRect>, size: (u32, u32)) -> Self {
        match rect {
            None => Region::None,
            Some(r) if r.is_full(size.0, size.1) => Region::Full,
            Some(r) => Region::Rect(r),
        }
    }

    /// The pixels of the region in a frame of `size`.
    pub fn rect(&self, size: (u32, u32)) -> Option<PixelRect> {
        match *self {
            Region::None => None,
            Region::Full => Some(PixelRect::full(size.0, size.1)),
            Region::Rect(r) => Some(r),
        }
    }
}

/// The colour transfer of a view, with the statistics grid it reduces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Transfer {
    Off,
    /// The render moves toward the video's statistics.
    RenderToVideo(StatsPlan),
    /// The video's real pixels move toward the render's statistics.
    VideoToRender(StatsPlan),
}

impl Transfer {
    /// The statistics dispatch, when a transfer runs.
    pub fn statistics(&self) -> Option<&StatsPlan> {
        match self {
            Transfer::Off => None,
            Transfer::RenderToVideo(plan) | Transfer::VideoToRender(plan) => Some(plan),
        }
    }
}

/// What the people's imposters do in a view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum People {
    /// No keyed frame, or no imposters in this scene.
    None,
    /// Silhouettes this camera sees best are captured from its matte; no cards drawn (no mesh
    /// in view, or nobody to draw).
    Capture,
    /// Captured, and the other people's cards drawn into the view's real depth, which the
    /// composite compares with the meshes' depth.
    CaptureAndDraw,
}

/// What happens outside the composited region.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Outside {
    /// Nothing: the composite covers the whole frame.
    Nothing,
    /// The video, copied on the GPU byte for byte.
    Video,
    /// What the key pass writes there.
    Keyed,
}

/// Whether the phantoms' shadow and light are drawn and composited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Phantoms {
    None,
    Drawn,
}

/// What a view shows behind everything virtual: on the cloth of a keyed frame, and everywhere
/// without a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Backdrop {
    /// The scene's flat backdrop colour (or nothing shows it).
    Flat,
    /// The scene's surround, drawn along the view's rays into its backdrop target.
    Surround,
    /// The surround resampled from a fisheye camera's faces by the warp.
    Warped,
}

/// The frame-level shadow maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Shadows {
    /// The scene has no mesh pass, so no shadow maps.
    None,
    /// The layers whose content changed are redrawn, after every view's captures.
    IfStale,
}

/// Where a view's render comes from, as the caller knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Source {
    /// The scene: `in_view` is the screen rectangle of the meshes' bounds (`None`: none in
    /// view, or no meshes).
    Scene { in_view: Option<PixelRect> },
    /// A render the caller loaded, covering the rectangle (`None`: nothing covered).
    Preloaded(Option<PixelRect>),
    /// A fisheye camera's faces resampled through its lens, covering the rectangle (`None`:
    /// no face drew anything).
    Warped(Option<PixelRect>),
}

/// What a view is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Purpose {
    /// A finished frame, composited and read back.
    Frame,
    /// A cube face of a fisheye camera: rendered (meshes, fire, phantoms) for the warp to
    /// read, and nothing else.
    Face,
}

/// One camera's inputs to a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ViewInputs {
    pub size: (u32, u32),
    /// A camera frame came with the pose.
    pub camera: bool,
    /// A key colour came with it.
    pub keyer: bool,
    /// The colour transfer asked for and its statistics stride, `None` when off.
    pub transfer: Option<(ColorTransferMode, u32)>,
    pub source: Source,
    /// Somebody's imposter can be drawn in this view.
    pub imposters: bool,
    pub purpose: Purpose,
}

/// What the scene and one camera's targets can do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Capabilities {
    /// The scene has meshes, so a mesh pass.
    pub meshes: bool,
    /// The scene keys and the targets hold a key's buffers.
    pub key: bool,
    /// The targets hold imposter targets (the scene keys and has meshes).
    pub people: bool,
    /// The targets bind a render (the mesh pass's, or one the caller loads).
    pub render_target: bool,
    /// The scene's phantoms take shadows and the targets hold their shadow and light.
    pub phantoms: bool,
    /// The phantom pass lights real people (the scene keys, some light is virtual) and the
    /// targets hold the phantoms' shadow and light, which carry it.
    pub people_light: bool,
    /// The scene has a surround and the targets a backdrop target for it.
    pub surround: bool,
}

/// What one camera of a frame does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ViewPlan {
    pub size: (u32, u32),
    pub purpose: Purpose,
    pub video: Video,
    pub keying: Keying,
    pub render: Render,
    pub people: People,
    pub phantoms: Phantoms,
    /// The phantom pass lights the people whose cards this view draws (pinhole views only: a
    /// fisheye camera's faces draw no people).
    pub lights_people: bool,
    /// The phantoms give the real things depth in this keyed view (beside the people's cards),
    /// which the composite compares with the meshes' (pinhole views only).
    pub phantom_depth: bool,
    pub backdrop: Backdrop,
    pub transfer: Transfer,
    /// Where the composite runs.
    pub composite: Region,
    pub outside: Outside,
}

/// Plans one camera's frame.
pub(super) fn view(inputs: &ViewInputs, caps: &Capabilities) -> ViewPlan {
    let size = inputs.size;
    let (width, height) = size;
    let render = match inputs.source {
        Source::Scene { in_view } => match in_view.filter(|_| caps.meshes) {
            Some(rect) => Render::Scene(rect),
            None => Render::None,
        },
        Source::Preloaded(rect) => match rect.filter(|_| caps.render_target) {
            Some(rect) => Render::Preloaded(rect),
            None => Render::None,
        },
        Source::Warped(rect) => match rect.filter(|_| caps.meshes && caps.render_target) {
            Some(rect) => Render::Warped(rect),
            None => Render::None,
        },
    };
    let phantoms = match render {
        // A warped render brings its faces' phantoms with it.
        Render::Scene(_) | Render::Warped(_) if caps.phantoms => Phantoms::Drawn,
        _ => Phantoms::None,
    };
    if inputs.purpose == Purpose::Face {
        return ViewPlan {
            size,
            purpose: Purpose::Face,
            video: Video::None,
            keying: Keying::None,
            render,
            people: People::None,
            phantoms,
            lights_people: false,
            phantom_depth: false,
            // The camera's view may show the surround anywhere its faces see.
            backdrop: if caps.surround {
                Backdrop::Surround
            } else {
                Backdrop::Flat
            },
            transfer: Transfer::Off,
            composite: Region::None,
            outside: Outside::Nothing,
        };
    }
    let video = if inputs.camera {
        Video::Camera
    } else {
        Video::None
    };
    let keyed = inputs.camera && inputs.keyer && caps.key;
    // Imposters matter only where meshes are drawn over a keyed frame: there a person's card
    // may put them behind a virtual surface. Captures need only the keyed frame.
    // A warped view captures through its lens, and its people's cards are ray-cast through
    // it (`warp_people`).
    let people = match (keyed && caps.people, render, inputs.imposters) {
        (false, _, _) => People::None,
        (true, Render::Scene(_) | Render::Warped(_), true) => People::CaptureAndDraw,
        (true, _, _) => People::Capture,
    };
    let lights_people =
        caps.people_light && people == People::CaptureAndDraw && matches!(render, Render::Scene(_));
    let phantom_depth =
        keyed && caps.people && phantoms == Phantoms::Drawn && matches!(render, Render::Scene(_));
    // Colour transfer needs a camera frame to match and a render in view.
    let transfer = match (inputs.transfer, render.rect()) {
        (Some((mode, stride)), Some(rect)) if inputs.camera => {
            let grid = color_stats::plan(width, height, stride, Some(rect));
            let grid = if keyed { grid.keyed() } else { grid };
            match mode {
                ColorTransferMode::RenderToVideo => Transfer::RenderToVideo(grid),
                ColorTransferMode::VideoToRender => Transfer::VideoToRender(grid),
            }
        }
        _ => Transfer::Off,
    };
    // Outside the drawn region an unkeyed frame is the video, copied on the GPU byte for byte,
    // and a keyed one is what the key pass writes (video, backdrop on the cloth, a blend on
    // soft edges); without a camera frame, or with the video moving toward the render, the
    // composite paints the whole frame.
    let moves_video = matches!(transfer, Transfer::VideoToRender(_));
    // The surround shows on the cloth of a keyed frame, wherever it is, and on every pixel
    // without a camera frame: the composite covers the whole frame to show it.
    let backdrop = match (caps.surround && (keyed || !inputs.camera), inputs.source) {
        (false, _) => Backdrop::Flat,
        (true, Source::Warped(_)) => Backdrop::Warped,
        (true, _) => Backdrop::Surround,
    };
    let composite = if inputs.camera && !moves_video && backdrop == Backdrop::Flat {
        Region::of(render.rect(), size)
    } else {
        Region::Full
    };
    let outside = match (composite, keyed) {
        (Region::Full, _) => Outside::Nothing,
        (_, true) => Outside::Keyed,
        (_, false) => Outside::Video,
    };
    let keying = match (inputs.camera && caps.key, inputs.keyer) {
        (false, _) => Keying::None,
        (true, false) => Keying::Copy,
        (true, true) => Keying::Key {
            writes_plain: outside == Outside::Keyed,
        },
    };
    ViewPlan {
        size,
        purpose: Purpose::Frame,
        video,
        keying,
        render,
        people,
        phantoms,
        lights_people,
        phantom_depth,
        backdrop,
        transfer,
        composite,
        outside,
    }
}

impl ViewPlan {
    /// The camera frame goes into the camera buffer (the key reads it there, or the composite
    /// and the statistics do); a copied unkeyed frame goes straight to the key's output instead.
    pub fn uploads_camera(&self) -> bool {
        self.video == Video::Camera && self.keying != Keying::Copy
    }

    /// The render is matched object by object: the mesh pass writes each pixel's object, the
    /// statistics count each object, the composite applies each object's transfer.
    pub fn matches_objects(&self) -> bool {
        matches!(self.transfer, Transfer::RenderToVideo(grid) if grid.objects())
            && self.render.drawn().is_some()
    }

    /// The chroma key ran, so byte 3 of each pixel the composite reads is the matte.
    pub fn keyed(&self) -> bool {
        matches!(self.keying, Keying::Key { .. })
    }
}

/// One step of a frame, in the order the renderer records them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Step {
    /// A view's uniforms and camera frame copied in, its key and silhouette capture.
    Prepare(usize),
    /// The shadow maps whose content changed, once for the frame.
    Shadows,
    /// A view's mesh pass and what follows it, its statistics, composite and readback copies.
    Record(usize),
}

/// Every view of one frame, and its shadow maps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct FramePlan {
    views: [Option<ViewPlan>; MAX_VIEWS],
    count: usize,
    pub shadows: Shadows,
}

impl FramePlan {
    /// A frame of the views `views` (at most [`MAX_VIEWS`]; more are left out) in a scene with
    /// or without meshes.
    pub fn new(views: impl IntoIterator<Item = ViewPlan>, meshes: bool) -> Self {
        let mut plans = [None; MAX_VIEWS];
        let mut count = 0;
        for (slot, view) in plans.iter_mut().zip(views) {
            *slot = Some(view);
            count += 1;
        }
        FramePlan {
            views: plans,
            count,
            shadows: if meshes {
                Shadows::IfStale
            } else {
                Shadows::None
            },
        }
    }

    /// View `index`'s plan.
    pub fn view(&self, index: usize) -> Option<&ViewPlan> {
        self.views.get(index).and_then(Option::as_ref)
    }

    pub fn views(&self) -> impl Iterator<Item = &ViewPlan> {
        self.views.iter().flatten()
    }

    /// The steps in recording order: every view's preparation, so that the shadow maps hold
    /// every silhouette this frame captures; the shadow maps; every view's recording.
    pub fn steps(&self) -> impl Iterator<Item = Step> + use<> {
        let count = self.count;
        let shadows = (self.shadows == Shadows::IfStale).then_some(Step::Shadows);
        (0..count)
            .map(Step::Prepare)
            .chain(shadows)
            .chain((0..count).map(Step::Record))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZE: (u32, u32) = (64, 48);
    const RECT: PixelRect = PixelRect {
        x: 8,
        y: 4,
        width: 20,
        height: 16,
    };
    const FULL: PixelRect = PixelRect {
        x: 0,
        y: 0,
        width: 64,
        height: 48,
    };

    fn inputs(camera: bool, keyer: bool, in_view: Option<PixelRect>) -> ViewInputs {
        ViewInputs {
            size: SIZE,
            camera,
            keyer,
            transfer: None,
            source: Source::Scene { in_view },
            imposters: false,
            purpose: Purpose::Frame,
        }
    }

    /// A scene that keys, with meshes (and so imposters) and phantom shadows.
    const KEYED: Capabilities = Capabilities {
        meshes: true,
        key: true,
        people: true,
        render_target: true,
        phantoms: true,
        people_light: true,
        surround: false,
    };
    /// A scene with meshes that keys nothing.
    const UNKEYED: Capabilities = Capabilities {
        meshes: true,
        key: false,
        people: false,
        render_target: true,
        phantoms: false,
        people_light: false,
        surround: false,
    };
    /// A scene with nothing to draw.
    const EMPTY: Capabilities = Capabilities {
        meshes: false,
        key: false,
        people: false,
        render_target: false,
        phantoms: false,
        people_light: false,
        surround: false,
    };

    fn grid(rect: PixelRect, stride: u32) -> StatsPlan {
        color_stats::plan(SIZE.0, SIZE.1, stride, Some(rect))
    }

    #[test]
    fn an_unkeyed_frame_with_meshes_in_view_composites_only_their_rectangle() {
        let plan = view(&inputs(true, false, Some(RECT)), &UNKEYED);
        assert_eq!(plan.video, Video::Camera);
        assert_eq!(plan.keying, Keying::None);
        assert_eq!(plan.render, Render::Scene(RECT));
        assert_eq!(plan.composite, Region::Rect(RECT));
        assert_eq!(plan.outside, Outside::Video);
        assert_eq!(plan.transfer, Transfer::Off);
        assert_eq!(plan.people, People::None);
        assert_eq!(plan.phantoms, Phantoms::None);
        assert!(plan.uploads_camera() && !plan.keyed());
    }

    #[test]
    fn an_unkeyed_frame_without_meshes_in_view_is_the_video_copied() {
        for caps in [UNKEYED, EMPTY] {
            let plan = view(&inputs(true, false, None), &caps);
            assert_eq!(plan.render, Render::None);
            assert_eq!(plan.composite, Region::None);
            assert_eq!(plan.outside, Outside::Video);
        }
        // Bounds in view in a scene without a mesh pass draw nothing either.
        let plan = view(&inputs(true, false, Some(RECT)), &EMPTY);
        assert_eq!(plan.render, Render::None);
        assert_eq!(plan.composite, Region::None);
    }

    #[test]
    fn without_a_camera_the_composite_paints_the_whole_frame() {
        for (caps, in_view) in [
            (UNKEYED, Some(RECT)),
            (UNKEYED, None),
            (KEYED, Some(RECT)),
            (KEYED, None),
            (EMPTY, None),
        ] {
            for keyer in [false, true] {
                let plan = view(&inputs(false, keyer, in_view), &caps);
                assert_eq!(plan.video, Video::None);
                assert_eq!(plan.keying, Keying::None, "nothing to key");
                assert_eq!(plan.composite, Region::Full);
                assert_eq!(plan.outside, Outside::Nothing);
                assert_eq!(plan.people, People::None);
                assert!(!plan.uploads_camera());
                assert_eq!(plan.render.drawn(), in_view.filter(|_| caps.meshes));
            }
        }
    }

    #[test]
    fn a_keyed_frame_keys_and_writes_the_plain_frame_outside_the_meshes() {
        let plan = view(&inputs(true, true, Some(RECT)), &KEYED);
        assert_eq!(plan.keying, Keying::Key { writes_plain: true });
        assert_eq!(plan.outside, Outside::Keyed);
        assert_eq!(plan.composite, Region::Rect(RECT));
        assert_eq!(plan.people, People::Capture, "nobody to draw");
        assert_eq!(plan.phantoms, Phantoms::Drawn);
        assert!(plan.keyed() && plan.uploads_camera());
        // Nothing in view: the key pass writes every pixel, nothing is composited.
        let plan = view(&inputs(true, true, None), &KEYED);
        assert_eq!(plan.keying, Keying::Key { writes_plain: true });
        assert_eq!(plan.composite, Region::None);
        assert_eq!(plan.render, Render::None);
        assert_eq!(plan.phantoms, Phantoms::None);
        assert_eq!(plan.people, People::Capture);
        // Meshes over the whole frame: the composite writes every pixel.
        let plan = view(&inputs(true, true, Some(FULL)), &KEYED);
        assert_eq!(
            plan.keying,
            Keying::Key {
                writes_plain: false
            }
        );
        assert_eq!(plan.composite, Region::Full);
        assert_eq!(plan.outside, Outside::Nothing);
    }

    #[test]
    fn a_frame_without_a_key_colour_in_a_keyed_scene_is_copied_where_the_key_writes() {
        for in_view in [Some(RECT), None] {
            let plan = view(&inputs(true, false, in_view), &KEYED);
            assert_eq!(plan.keying, Keying::Copy);
            assert!(!plan.keyed() && !plan.uploads_camera());
            assert_eq!(plan.outside, Outside::Video);
            assert_eq!(plan.people, People::None, "no matte to capture from");
        }
    }

    #[test]
    fn people_are_drawn_only_over_meshes_in_a_keyed_frame() {
        let mut with_people = inputs(true, true, Some(RECT));
        with_people.imposters = true;
        assert_eq!(view(&with_people, &KEYED).people, People::CaptureAndDraw);
        let plan = view(&with_people, &KEYED);
        assert_eq!(plan.render, Render::Scene(RECT));
        // No meshes in view: captured, not drawn.
        with_people.source = Source::Scene { in_view: None };
        assert_eq!(view(&with_people, &KEYED).people, People::Capture);
        // No key colour, or no camera frame: neither.
        with_people.source = Source::Scene {
            in_view: Some(RECT),
        };
        with_people.keyer = false;
        assert_eq!(view(&with_people, &KEYED).people, People::None);
        with_people.keyer = true;
        with_people.camera = false;
        assert_eq!(view(&with_people, &KEYED).people, People::None);
        // Targets without imposters (a scene that keys but has no meshes).
        with_people.camera = true;
        let no_people = Capabilities {
            people: false,
            meshes: false,
            phantoms: false,
            people_light: false,
            ..KEYED
        };
        let plan = view(&with_people, &no_people);
        assert_eq!(plan.people, People::None);
        assert_eq!(plan.keying, Keying::Key { writes_plain: true });
    }

    #[test]
    fn render_to_video_transfer_stays_inside_the_drawn_region() {
        let mut input = inputs(true, false, Some(RECT));
        input.transfer = Some((ColorTransferMode::RenderToVideo, 2));
        let plan = view(&input, &UNKEYED);
        assert_eq!(plan.transfer, Transfer::RenderToVideo(grid(RECT, 2)));
        assert_eq!(plan.composite, Region::Rect(RECT));
        assert_eq!(plan.outside, Outside::Video);
        // Keyed: the video's statistics take only its real pixels.
        input.keyer = true;
        let plan = view(&input, &KEYED);
        assert_eq!(
            plan.transfer,
            Transfer::RenderToVideo(grid(RECT, 2).keyed())
        );
        assert_eq!(plan.keying, Keying::Key { writes_plain: true });
    }

    #[test]
    fn video_to_render_transfer_composites_the_whole_frame() {
        let mut input = inputs(true, false, Some(RECT));
        input.transfer = Some((ColorTransferMode::VideoToRender, 1));
        let plan = view(&input, &UNKEYED);
        assert_eq!(plan.transfer, Transfer::VideoToRender(grid(RECT, 1)));
        assert_eq!(plan.composite, Region::Full);
        assert_eq!(plan.outside, Outside::Nothing);
        input.keyer = true;
        let plan = view(&input, &KEYED);
        assert_eq!(
            plan.transfer,
            Transfer::VideoToRender(grid(RECT, 1).keyed())
        );
        assert_eq!(
            plan.keying,
            Keying::Key {
                writes_plain: false
            }
        );
    }

    #[test]
    fn transfer_needs_a_camera_frame_and_a_render_in_view() {
        for mode in [
            ColorTransferMode::RenderToVideo,
            ColorTransferMode::VideoToRender,
        ] {
            let mut input = inputs(true, false, None);
            input.transfer = Some((mode, 1));
            let plan = view(&input, &UNKEYED);
            assert_eq!(plan.transfer, Transfer::Off);
            assert_eq!(plan.composite, Region::None, "the video, copied");
            input.source = Source::Scene {
                in_view: Some(RECT),
            };
            input.camera = false;
            let plan = view(&input, &UNKEYED);
            assert_eq!(plan.transfer, Transfer::Off);
            assert_eq!(plan.composite, Region::Full);
        }
    }

    #[test]
    fn a_preloaded_render_is_composited_where_it_covers_and_never_drawn() {
        let composite_targets = Capabilities {
            meshes: false,
            key: false,
            people: false,
            render_target: true,
            phantoms: false,
            people_light: false,
            surround: false,
        };
        let mut input = ViewInputs {
            size: SIZE,
            camera: true,
            keyer: false,
            transfer: Some((ColorTransferMode::RenderToVideo, 1)),
            source: Source::Preloaded(Some(RECT)),
            imposters: false,
            purpose: Purpose::Frame,
        };
        let plan = view(&input, &composite_targets);
        assert_eq!(plan.render, Render::Preloaded(RECT));
        assert_eq!(plan.render.drawn(), None);
        assert_eq!(plan.transfer, Transfer::RenderToVideo(grid(RECT, 1)));
        assert_eq!(plan.composite, Region::Rect(RECT));
        assert_eq!(plan.phantoms, Phantoms::None);
        // Nothing covered, or targets with no render texture: the video.
        input.source = Source::Preloaded(None);
        assert_eq!(view(&input, &composite_targets).render, Render::None);
        input.source = Source::Preloaded(Some(RECT));
        let plan = view(&input, &UNKEYED_NO_RENDER);
        assert_eq!(plan.render, Render::None);
        assert_eq!(plan.transfer, Transfer::Off);
        assert_eq!(plan.composite, Region::None);
    }

    #[test]
    fn a_face_only_renders_and_a_warped_view_composites_its_faces() {
        // A face: the meshes and phantoms, nothing of a frame, whatever came with it.
        let face = ViewInputs {
            purpose: Purpose::Face,
            transfer: Some((ColorTransferMode::RenderToVideo, 1)),
            ..inputs(true, true, Some(RECT))
        };
        let plan = view(&face, &KEYED);
        assert_eq!(plan.render, Render::Scene(RECT));
        assert_eq!(plan.phantoms, Phantoms::Drawn);
        assert_eq!(
            (plan.video, plan.keying, plan.people, plan.transfer),
            (Video::None, Keying::None, People::None, Transfer::Off)
        );
        assert_eq!(
            (plan.composite, plan.outside),
            (Region::None, Outside::Nothing)
        );
        // The fisheye camera's own view: keyed and matched over its faces' render, with
        // their phantoms and its people, captured and drawn through the lens.
        let warped = ViewInputs {
            source: Source::Warped(Some(RECT)),
            transfer: Some((ColorTransferMode::RenderToVideo, 1)),
            imposters: true,
            ..inputs(true, true, None)
        };
        let plan = view(&warped, &KEYED);
        assert_eq!(plan.render, Render::Warped(RECT));
        assert_eq!(plan.render.drawn(), None);
        assert_eq!(plan.keying, Keying::Key { writes_plain: true });
        assert_eq!(plan.people, People::CaptureAndDraw);
        assert_eq!(plan.phantoms, Phantoms::Drawn);
        assert!(matches!(plan.transfer, Transfer::RenderToVideo(_)));
        assert!(!plan.matches_objects());
        assert_eq!(plan.composite, Region::Rect(RECT));
        // No face drew anything: the keyed video alone.
        let plan = view(
            &ViewInputs {
                source: Source::Warped(None),
                ..warped
            },
            &KEYED,
        );
        assert_eq!((plan.render, plan.composite), (Render::None, Region::None));
        assert_eq!(
            plan.people,
            People::Capture,
            "the matte is there to capture from"
        );
    }

    #[test]
    fn a_surround_takes_the_whole_frame_where_it_shows() {
        let caps = Capabilities {
            surround: true,
            ..KEYED
        };
        // Keyed: the cloth may be anywhere, so the composite covers the frame and the key
        // writes nothing of its own.
        let plan = view(&inputs(true, true, Some(RECT)), &caps);
        assert_eq!(plan.backdrop, Backdrop::Surround);
        assert_eq!(
            (plan.composite, plan.outside),
            (Region::Full, Outside::Nothing)
        );
        assert_eq!(
            plan.keying,
            Keying::Key {
                writes_plain: false
            }
        );
        // No camera frame: everywhere.
        let plan = view(&inputs(false, false, None), &caps);
        assert_eq!(
            (plan.backdrop, plan.composite),
            (Backdrop::Surround, Region::Full)
        );
        // An unkeyed camera frame shows no cloth: as without a surround.
        let plan = view(&inputs(true, false, Some(RECT)), &caps);
        assert_eq!(
            (plan.backdrop, plan.composite),
            (Backdrop::Flat, Region::Rect(RECT))
        );
        // A fisheye camera's from its faces; each face draws it whatever it sees.
        let warped = ViewInputs {
            source: Source::Warped(Some(RECT)),
            ..inputs(true, true, None)
        };
        assert_eq!(view(&warped, &caps).backdrop, Backdrop::Warped);
        let face = ViewInputs {
            purpose: Purpose::Face,
            ..inputs(false, false, None)
        };
        assert_eq!(view(&face, &caps).backdrop, Backdrop::Surround);
        assert_eq!(view(&face, &KEYED).backdrop, Backdrop::Flat);
    }

    const UNKEYED_NO_RENDER: Capabilities = Capabilities {
        render_target: false,
        ..EMPTY
    };

    #[test]
    fn every_combination_is_consistent() {
        let modes = [
            None,
            Some((ColorTransferMode::RenderToVideo, 1)),
            Some((ColorTransferMode::VideoToRender, 3)),
        ];
        for caps in [KEYED, UNKEYED, EMPTY] {
            for camera in [false, true] {
                for keyer in [false, true] {
                    for in_view in [None, Some(RECT), Some(FULL)] {
                        for transfer in modes {
                            for imposters in [false, true] {
                                let input = ViewInputs {
                                    size: SIZE,
                                    camera,
                                    keyer,
                                    transfer,
                                    source: Source::Scene { in_view },
                                    imposters,
                                    purpose: Purpose::Frame,
                                };
                                let plan = view(&input, &caps);
                                let drawn = in_view.filter(|_| caps.meshes);
                                assert_eq!(plan.render.drawn(), drawn);
                                assert_eq!(
                                    plan.transfer != Transfer::Off,
                                    transfer.is_some() && camera && drawn.is_some()
                                );
                                // Every pixel is written: by the composite, or outside it.
                                assert_eq!(
                                    plan.outside == Outside::Nothing,
                                    plan.composite == Region::Full
                                );
                                assert_eq!(
                                    plan.outside == Outside::Keyed,
                                    plan.keying == Keying::Key { writes_plain: true }
                                );
                                assert!(plan.people != People::CaptureAndDraw || drawn.is_some());
                                assert!(plan.people == People::None || plan.keyed());
                            }
                        }
                    }
                }
            }
        }
    }

    /// The booleans the renderer steered frames by before the plan, from the same inputs.
    #[derive(Debug, PartialEq)]
    struct Flags {
        draw_scene: bool,
        render_present: bool,
        keys_frame: bool,
        draws_people: bool,
        color: Option<StatsPlan>,
        moves_video: bool,
        keyed: bool,
        region: Option<PixelRect>,
        key_writes_plain: bool,
        unkeyed_copy: bool,
        camera_copy: bool,
        video_to_output: bool,
        phantoms: bool,
        lights_people: bool,
        phantom_depth: bool,
    }

    fn flags(input: &ViewInputs, caps: &Capabilities) -> Flags {
        let (width, height) = input.size;
        let full = PixelRect::full(width, height);
        let (scene, drawn) = match input.source {
            Source::Scene { in_view } => (caps.meshes, in_view.filter(|_| caps.meshes)),
            Source::Preloaded(rect) => (false, rect.filter(|_| caps.render_target)),
            Source::Warped(rect) => (false, rect.filter(|_| caps.meshes && caps.render_target)),
        };
        let draw_scene = scene && drawn.is_some();
        let render_present = drawn.is_some();
        let keys_frame = input.camera && input.keyer && caps.key;
        let draws_people = keys_frame && draw_scene && caps.people && input.imposters;
        let color = input
            .transfer
            .filter(|_| input.camera && render_present)
            .map(|(_, stride)| {
                let plan = color_stats::plan(width, height, stride, drawn);
                if keys_frame { plan.keyed() } else { plan }
            });
        let moves_video = color.is_some()
            && input.transfer.map(|t| t.0) == Some(ColorTransferMode::VideoToRender);
        let keyed = keys_frame;
        let region = if input.camera && !moves_video {
            drawn
        } else {
            Some(full)
        };
        let unkeyed_copy = input.camera && !input.keyer && caps.key;
        Flags {
            draw_scene,
            render_present,
            keys_frame,
            draws_people,
            color,
            moves_video,
            keyed,
            region,
            key_writes_plain: keyed && region != Some(full),
            unkeyed_copy,
            camera_copy: input.camera && !unkeyed_copy,
            video_to_output: input.camera && region != Some(full) && !keyed,
            phantoms: draw_scene && caps.phantoms,
            lights_people: draws_people && caps.people_light,
            phantom_depth: keys_frame && draw_scene && caps.people && caps.phantoms,
        }
    }

    /// The same booleans, read off the plan.
    fn planned(plan: &ViewPlan) -> Flags {
        Flags {
            draw_scene: plan.render.drawn().is_some(),
            render_present: plan.render != Render::None,
            keys_frame: plan.keyed(),
            draws_people: plan.people == People::CaptureAndDraw,
            color: plan.transfer.statistics().copied(),
            moves_video: matches!(plan.transfer, Transfer::VideoToRender(_)),
            keyed: plan.keyed(),
            region: plan.composite.rect(plan.size),
            key_writes_plain: plan.keying == Keying::Key { writes_plain: true },
            unkeyed_copy: plan.keying == Keying::Copy,
            camera_copy: plan.uploads_camera(),
            video_to_output: plan.outside == Outside::Video,
            phantoms: plan.phantoms == Phantoms::Drawn,
            lights_people: plan.lights_people,
            phantom_depth: plan.phantom_depth,
        }
    }

    #[test]
    fn the_plan_does_what_the_flags_did_for_every_combination() {
        let modes = [
            None,
            Some((ColorTransferMode::RenderToVideo, 1)),
            Some((ColorTransferMode::RenderToVideo, 4)),
            Some((ColorTransferMode::VideoToRender, 2)),
        ];
        let bits = [false, true];
        let mut cases = 0;
        for mask in 0..64u32 {
            let bit = |i: u32| mask & (1 << i) != 0;
            let (meshes, key, people, render_target, phantoms, people_light) =
                (bit(0), bit(1), bit(2), bit(3), bit(4), bit(5));
            // Imposter targets come only with a key's and a mesh pass's.
            if people && !(key && meshes) {
                continue;
            }
            let caps = Capabilities {
                meshes,
                key,
                people,
                render_target,
                phantoms,
                people_light,
                surround: false,
            };
            let sources = [None, Some(RECT), Some(FULL)]
                .into_iter()
                .flat_map(|r| [Source::Scene { in_view: r }, Source::Preloaded(r)]);
            for source in sources {
                for camera in bits {
                    for keyer in bits {
                        for transfer in modes {
                            for imposters in bits {
                                let input = ViewInputs {
                                    size: SIZE,
                                    camera,
                                    keyer,
                                    transfer,
                                    source,
                                    imposters,
                                    purpose: Purpose::Frame,
                                };
                                assert_eq!(
                                    planned(&view(&input, &caps)),
                                    flags(&input, &caps),
                                    "{input:?} {caps:?}"
                                );
                                cases += 1;
                            }
                        }
                    }
                }
            }
        }
        assert_eq!(cases, 2 * 20 * 6 * 2 * 2 * 4 * 2);
    }

    #[test]
    fn a_frame_prepares_every_view_before_its_shadow_maps_and_records_after() {
        let one = view(&inputs(true, false, Some(RECT)), &UNKEYED);
        let frame = FramePlan::new([one], true);
        let steps: Vec<Step> = frame.steps().collect();
        assert_eq!(steps, [Step::Prepare(0), Step::Shadows, Step::Record(0)]);
        let cube = FramePlan::new([one; 6], true);
        let steps: Vec<Step> = cube.steps().collect();
        assert_eq!(steps.len(), 13);
        assert_eq!(steps[5], Step::Prepare(5));
        assert_eq!(steps[6], Step::Shadows);
        assert_eq!(steps[7], Step::Record(0));
        assert_eq!(cube.views().count(), 6);
        assert!(cube.view(6).is_none());
        // No meshes, no shadow maps; views past the limit are left out.
        let flat = FramePlan::new([one; 8], false);
        assert_eq!(flat.shadows, Shadows::None);
        assert_eq!(flat.steps().count(), 12);
    }
}
