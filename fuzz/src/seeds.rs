//! The seeds of every target's corpus, made with the real encoders and types: valid frame
//! headers with small payloads, every message's JSON snapshot, tiny JPEG, PNG and `.hdr`
//! files, and the shipped scenes. `cargo run --release -p mrdome-fuzz` writes them into
//! `fuzz/corpus/`; the tests check that each is accepted.

use std::path::{Path, PathBuf};

use image::ImageEncoder;
use mrdome_model::codec::JpegCodec;
use mrdome_protocol::{
    CameraFrameHeader, EnvironmentFormat, EnvironmentFrameHeader, KeyColor, PixelFormat,
    RenderedFrameHeader, SyntheticCamera,
};

/// One seed: its target, its file name in the target's corpus folder, its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Seed {
    pub target: &'static str,
    pub name: String,
    pub bytes: Vec<u8>,
}

fn seed(target: &'static str, name: &str, bytes: Vec<u8>) -> Seed {
    Seed {
        target,
        name: name.to_owned(),
        bytes,
    }
}

/// A small frame with some texture, as RGBA8.
fn rgba(width: u32, height: u32) -> Vec<u8> {
    (0..width * height)
        .flat_map(|i| {
            let (x, y) = (i % width, i / width);
            [(x * 37) as u8, (y * 53) as u8, ((x ^ y) * 29) as u8, 255]
        })
        .collect()
}

fn jpeg(width: u32, height: u32, quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    JpegCodec::new()
        .and_then(|mut codec| {
            codec.encode_rgba(&rgba(width, height), width, height, quality, &mut out)
        })
        .expect("a small frame encodes");
    out
}

fn png(width: u32, height: u32, color: image::ExtendedColorType) -> Vec<u8> {
    let channels = usize::from(color.channel_count());
    let bytes_per_channel = usize::from(color.bits_per_pixel()) / 8 / channels;
    let pixels: Vec<u8> = rgba(width, height)
        .chunks_exact(4)
        .flat_map(|px| px[..channels].repeat(bytes_per_channel))
        .collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&pixels, width, height, color)
        .expect("a small PNG encodes");
    out
}

/// A Radiance file of linear texels (run-length encoded where it is 8 to 32767 wide).
fn hdr(width: u32, height: u32) -> Vec<u8> {
    let pixels: Vec<image::Rgb<f32>> = (0..width * height)
        .map(|i| image::Rgb([i as f32 * 0.25, 1.0, 100.0 / (1.0 + i as f32)]))
        .collect();
    let mut out = Vec::new();
    image::codecs::hdr::HdrEncoder::new(&mut out)
        .encode(&pixels, width as usize, height as usize)
        .expect("a small .hdr encodes");
    out
}

fn camera_frames() -> Vec<Seed> {
    let camera = SyntheticCamera::new(7, 16, 8, KeyColor::new(0x00, 0xff, 0x40));
    let mut raw = Vec::new();
    camera.render_into(0.25, &mut raw);
    let rgba8 = camera.frame_header(1, 0.25).encode_message(&raw);
    let payload = jpeg(16, 8, 80);
    let header = CameraFrameHeader {
        format: PixelFormat::Jpeg,
        payload_len: payload.len() as u32,
        ..camera.frame_header(2, 0.5)
    };
    let jpeg_frame = header.encode_message(&payload);
    // A longer header, as a newer client may send: its extra bytes are skipped.
    let mut longer = Vec::new();
    header.encode(&mut longer);
    let header_len = longer.len() as u16 + 8;
    longer[6..8].copy_from_slice(&header_len.to_le_bytes());
    longer.extend_from_slice(&[0xa5; 8]);
    longer.extend_from_slice(&payload);
    vec![
        seed("camera_frame", "rgba8", rgba8),
        seed("camera_frame", "jpeg", jpeg_frame),
        seed("camera_frame", "longer_header", longer),
    ]
}

fn environment_frames() -> Vec<Seed> {
    let texels: Vec<[f32; 3]> = (0..8).map(|i| [i as f32, 0.5, 0.25]).collect();
    let rgb32f = EnvironmentFrameHeader::rgb32f_message(11, 4, 2, &texels);
    let payload = hdr(8, 4);
    let radiance = EnvironmentFrameHeader {
        capture_time_us: 12,
        format: EnvironmentFormat::Radiance,
        width: 8,
        height: 4,
        payload_len: payload.len() as u32,
    }
    .encode_message(&payload);
    vec![
        seed("environment_frame", "rgb32f", rgb32f),
        seed("environment_frame", "radiance", radiance),
    ]
}

fn rendered_frames() -> Vec<Seed> {
    let payload = jpeg(16, 8, 80);
    let header = RenderedFrameHeader {
        sequence: 2,
        capture_time_us: 500_000,
        format: PixelFormat::Jpeg,
        width: 16,
        height: 8,
        payload_len: payload.len() as u32,
        stage_us: (1..=8).map(|s| s * 100).collect(),
    };
    let raw = rgba(2, 2);
    let rgba8 = RenderedFrameHeader {
        format: PixelFormat::Rgba8,
        width: 2,
        height: 2,
        payload_len: raw.len() as u32,
        stage_us: Vec::new(),
        ..header.clone()
    };
    vec![
        seed("rendered_frame", "jpeg", header.encode_message(&payload)),
        seed(
            "rendered_frame",
            "rgba8_no_stages",
            rgba8.encode_message(&raw),
        ),
    ]
}

/// Every message's JSON snapshot (`client-protocol/src/snapshots`), client messages for the
/// server's parser and server messages for the client's.
fn messages() -> Vec<Seed> {
    let mut seeds: Vec<Seed> = repo_files("client-protocol/src/snapshots")
        .into_iter()
        .filter_map(|(file, path)| {
            let stem = file.strip_suffix(".snap")?.rsplit("__").next()?.to_owned();
            let (target, name) = if let Some(name) = stem.strip_prefix("client_") {
                ("client_message", name)
            } else {
                ("server_message", stem.strip_prefix("server_")?)
            };
            let text = std::fs::read_to_string(path).ok()?;
            // An insta snapshot: a `---` header, a `---` line, then the value.
            let json = text.splitn(3, "---\n").nth(2)?.trim_end();
            Some(seed(target, name, json.as_bytes().to_vec()))
        })
        .collect();
    seeds.sort_by(|a, b| (a.target, &a.name).cmp(&(b.target, &b.name)));
    seeds
}

/// The files of a folder of the repository: their names and paths, sorted by name.
fn repo_files(folder: &str) -> Vec<(String, PathBuf)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(folder);
    let entries =
        std::fs::read_dir(&dir).unwrap_or_else(|err| panic!("reading {}: {err}", dir.display()));
    let mut files: Vec<(String, PathBuf)> = entries
        .filter_map(Result::ok)
        .map(|entry| {
            (
                entry.file_name().to_string_lossy().into_owned(),
                entry.path(),
            )
        })
        .collect();
    files.sort();
    files
}

fn images() -> Vec<Seed> {
    use image::ExtendedColorType::{L8, Rgb8, Rgba8, Rgba16};
    vec![
        seed("jpeg", "q90_16x16", jpeg(16, 16, 90)),
        seed("jpeg", "q30_17x3", jpeg(17, 3, 30)),
        seed("jpeg", "1x1", jpeg(1, 1, 75)),
        seed("image_file", "rgba8.png", png(8, 4, Rgba8)),
        seed("image_file", "rgb8.png", png(5, 3, Rgb8)),
        seed("image_file", "grey.png", png(3, 3, L8)),
        seed("image_file", "rgba16.png", png(2, 2, Rgba16)),
        seed("image_file", "frame.jpg", jpeg(12, 6, 85)),
        seed("image_file", "probe.hdr", hdr(8, 2)),
        seed("hdr", "rle_8x4", hdr(8, 4)),
        seed("hdr", "flat_4x2", hdr(4, 2)),
    ]
}

/// The shipped scenes, `scenes/*.json`.
fn scenes() -> Vec<Seed> {
    repo_files("scenes")
        .into_iter()
        .filter(|(name, _)| name.ends_with(".json"))
        .filter_map(|(name, path)| Some(seed("scene", &name, std::fs::read(path).ok()?)))
        .collect()
}

/// Outlines a hand traces: a table's rectangle with a collinear run and its first point
/// repeated, an L, and a star.
fn outlines() -> Vec<Seed> {
    let star: Vec<[f64; 2]> = (0..14)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::PI / 7.0;
            let r = if i % 2 == 0 { 1.0 } else { 0.4 };
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    [
        (
            "table",
            vec![
                [-0.8, 0.5],
                [0.0, 0.5],
                [0.8, 0.5],
                [0.8, -0.5],
                [-0.8, -0.5],
                [-0.8, 0.5],
            ],
        ),
        (
            "l",
            vec![
                [0.0, 0.0],
                [0.0, -2.0],
                [1.0, -2.0],
                [1.0, -1.0],
                [2.0, -1.0],
                [2.0, 0.0],
            ],
        ),
        ("star", star),
    ]
    .into_iter()
    .map(|(name, points)| {
        let json = serde_json::to_vec(&points).unwrap_or_default();
        seed("outline", name, json)
    })
    .collect()
}

/// Every target's seeds.
pub fn all() -> Vec<Seed> {
    [
        camera_frames(),
        environment_frames(),
        rendered_frames(),
        messages(),
        images(),
        scenes(),
        outlines(),
    ]
    .concat()
}
