//! Frames from files, and the real green-screen frame with its reference silhouette.
//!
//! [`load_frame`] reads PNG (through `image`) or JPEG (through the server's own [`JpegCodec`],
//! so a test sees exactly the decode a camera frame gets). The real frame is
//! `../shared/data/greenscreen/greenscreen.jpg`; as `../shared/data/README.md` says, its
//! reference silhouette is not `person.jpg`'s non-black pixels (the trousers are nearly black)
//! but the pixels where `person.jpg` (a peer's keyed result, background black) and the frame
//! agree: largest channel difference under 60 of 255. The data is read where it lies, never
//! copied into the repository.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::codec::{self, JpegCodec};

/// A decoded frame: tightly packed RGBA8, row 0 at the top.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub rgba: Vec<u8>,
    pub width: u32,
    pub height: u32,
}

/// Largest channel difference (of 255) under which `person.jpg` and the frame agree.
pub const AGREEMENT_LEVELS: u8 = 60;

/// `../shared/data` as seen from the server crate when its tests run.
pub fn shared_data_for_tests() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

/// Reads a PNG or JPEG file (told apart by its first bytes) as RGBA8.
///
/// # Errors
/// When the file cannot be read or decoded.
pub fn load_frame(path: &Path) -> anyhow::Result<Frame> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.starts_with(&[0xff, 0xd8]) {
        let header = turbojpeg::read_header(&bytes)
            .with_context(|| format!("{}: not a readable JPEG", path.display()))?;
        let (width, height) = (
            u32::try_from(header.width).context("JPEG width")?,
            u32::try_from(header.height).context("JPEG height")?,
        );
        let mut rgba = Vec::new();
        JpegCodec::new()?
            .decode_rgba(&bytes, width, height, &mut rgba)
            .with_context(|| format!("decoding {}", path.display()))?;
        Ok(Frame {
            rgba,
            width,
            height,
        })
    } else {
        let (rgba, width, height) = codec::load_image_rgba(path)?;
        Ok(Frame {
            rgba,
            width,
            height,
        })
    }
}

/// The real green-screen frame and its reference silhouette (1 = real, 0 = screen).
#[derive(Debug, Clone, PartialEq)]
pub struct RealFrame {
    pub frame: Frame,
    pub truth: Vec<f64>,
}

/// Loads `greenscreen/greenscreen.jpg` and derives its reference silhouette from
/// `greenscreen/person.jpg` under `data_dir` (the `../shared/data` folder).
///
/// # Errors
/// When either file is missing or unreadable, or their sizes differ.
pub fn greenscreen(data_dir: &Path) -> anyhow::Result<RealFrame> {
    let dir = data_dir.join("greenscreen");
    let frame = load_frame(&dir.join("greenscreen.jpg"))?;
    let person = load_frame(&dir.join("person.jpg"))?;
    anyhow::ensure!(
        (frame.width, frame.height) == (person.width, person.height),
        "greenscreen.jpg is {}x{} but person.jpg is {}x{}",
        frame.width,
        frame.height,
        person.width,
        person.height
    );
    let truth = frame
        .rgba
        .chunks_exact(4)
        .zip(person.rgba.chunks_exact(4))
        .map(|(f, p)| {
            let diff = (0..3).map(|c| f[c].abs_diff(p[c])).max().unwrap_or(0);
            if diff < AGREEMENT_LEVELS { 1.0 } else { 0.0 }
        })
        .collect();
    Ok(RealFrame { frame, truth })
}
