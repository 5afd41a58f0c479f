//! A dome camera: a camera on the dome with a fisheye lens, whose composite the dome output
//! shows reprojected (`crate::dome::CameraWarp`) while it is fresh.

use std::time::Duration;

use mrdome_protocol::Pose;
use mrdome_protocol::fisheye::FisheyeCamera;

/// How long a dome camera's composite stands for the dome's image: past it, with no newer
/// frame from the camera, the dome shows the virtual world from its eye again, or another dome
/// camera's composite.
pub const CAMERA_FRESH: Duration = Duration::from_secs(1);

/// A dome camera: a fisheye camera's pose (with its lens), and the size of its frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DomeCamera {
    pose: Pose,
    lens: FisheyeCamera,
    width: u32,
    height: u32,
}

impl DomeCamera {
    /// The camera of frames `width` x `height` taken at `pose`.
    ///
    /// # Errors
    /// A pinhole pose, or a lens refused ([`Pose::fisheye`]).
    pub fn new(pose: Pose, width: u32, height: u32) -> Result<Self, String> {
        let lens = pose
            .fisheye()
            .map_err(|err| err.to_string())?
            .ok_or("a dome camera's pose has a fisheye lens, not a pinhole")?;
        Ok(Self {
            pose,
            lens,
            width,
            height,
        })
    }

    /// Its pose, lens included.
    pub fn pose(&self) -> &Pose {
        &self.pose
    }

    /// Its frames' `[width, height]`, pixels.
    pub fn size(&self) -> [u32; 2] {
        [self.width, self.height]
    }

    /// The pixel of the camera's image that a world direction lands on, or none outside its
    /// field of view or its frame. Directions only: the camera is taken to stand at the dome's
    /// eye (it hangs on the dome, a small offset beside the dome's size).
    pub fn pixel(&self, dir: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z, w] = self.pose.orientation;
        let inverse = Pose {
            orientation: [-x, -y, -z, w],
            ..self.pose
        };
        let [u, v] = self.lens.project(inverse.rotate_to_world(dir))?;
        let inside = (0.0..=f64::from(self.width)).contains(&u)
            && (0.0..=f64::from(self.height)).contains(&v);
        inside.then_some([u, v])
    }
}
