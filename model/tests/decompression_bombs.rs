//! Decompression bombs: a few hundred bytes declaring a 60000x60000 image (14.4 GB as RGBA8)
//! are refused by their header, before anything near that size is allocated.
//!
//! Peak memory is the process's high-water mark (`VmHWM`), which any thread's allocation
//! raises, so this is a test binary of its own without the test harness: one thread, nothing
//! else running while it measures. A control decode of a real image shows the measure sees an
//! allocation of the size a bomb would make.

use image::ImageEncoder;
use mrdome_model::codec::{CodecError, ImageLimits, JpegCodec, decode_image_rgba};
use mrdome_model::sh::EnvironmentMap;

const MIB: u64 = 1 << 20;

/// The process's peak resident memory in bytes, from `/proc/self/status`.
fn peak_rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("a VmHWM line");
    kib * 1024
}

/// PNG's CRC-32 (ISO 3309) of `bytes`.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn png(pixels: &[u8], width: u32, height: u32, color: image::ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(pixels, width, height, color)
        .expect("encode a PNG");
    out
}

/// A 1x1 PNG whose header declares `width` x `height`, its chunk's CRC made to match.
fn png_declaring(width: u32, height: u32) -> Vec<u8> {
    let mut bytes = png(&[1, 2, 3, 255], 1, 1, image::ExtendedColorType::Rgba8);
    // Signature (8), IHDR length (4) and type (4), then width and height.
    assert_eq!(&bytes[12..16], b"IHDR");
    bytes[16..20].copy_from_slice(&width.to_be_bytes());
    bytes[20..24].copy_from_slice(&height.to_be_bytes());
    let crc = crc32(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    bytes
}

/// An 8x8 JPEG whose frame header (SOF0) declares `width` x `height`.
fn jpeg_declaring(width: u16, height: u16) -> Vec<u8> {
    let mut bytes = Vec::new();
    JpegCodec::new()
        .expect("codec")
        .encode_rgba(&[128; 8 * 8 * 4], 8, 8, 90, &mut bytes)
        .expect("encode a JPEG");
    let sof = bytes
        .windows(2)
        .position(|w| w == [0xff, 0xc0])
        .expect("a SOF0 marker");
    // Marker (2), length (2), precision (1), then height and width.
    bytes[sof + 5..sof + 7].copy_from_slice(&height.to_be_bytes());
    bytes[sof + 7..sof + 9].copy_from_slice(&width.to_be_bytes());
    bytes
}

/// The one test this binary holds, by the name test runners list it under.
const NAME: &str = "decompression_bombs_are_refused_before_any_large_allocation";

fn main() {
    // A test runner that lists tests first (cargo nextest) gets this binary's one test; one
    // that filters runs it only where its filter matches.
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--list") {
        if !args.iter().any(|a| a == "--ignored") {
            println!("{NAME}: test");
        }
        return;
    }
    let filters: Vec<&String> = args.iter().filter(|a| !a.starts_with('-')).collect();
    if !filters.is_empty() && !filters.iter().any(|f| NAME.contains(f.as_str())) {
        return;
    }
    bombs_are_refused();
}

fn bombs_are_refused() {
    let limits = ImageLimits::default();
    let bombs = [
        ("JPEG", jpeg_declaring(60000, 60000)),
        ("PNG", png_declaring(60000, 60000)),
    ];
    let before = peak_rss();
    for (name, bytes) in &bombs {
        assert!(
            bytes.len() < 1024,
            "the {name} bomb is {} bytes",
            bytes.len()
        );
        match decode_image_rgba(bytes, &limits) {
            Err(CodecError::TooLarge {
                width: 60000,
                height: 60000,
                ..
            }) => {}
            other => panic!(
                "a {name} declaring 60000x60000: {:?}",
                other.map(|(_, w, h)| (w, h))
            ),
        }
    }
    // A `.hdr` declaring 8192x8192 texels (805 MB of f32) in 60 bytes.
    let mut hdr = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 8192 +X 8192\n".to_vec();
    hdr.extend_from_slice(&[10, 20, 30, 128]);
    let refused = EnvironmentMap::from_hdr_bytes(&hdr).expect_err("an .hdr bomb");
    assert!(refused.to_string().contains("cannot hold"), "{refused}");
    let bombs_peak = peak_rss().saturating_sub(before);
    println!(
        "decompression bombs: JPEG ({} bytes), PNG ({} bytes) declaring 60000x60000 and an .hdr declaring 8192x8192 refused; peak RSS {:.1} MiB before, {:.2} MiB more after",
        bombs[0].1.len(),
        bombs[1].1.len(),
        before as f64 / MIB as f64,
        bombs_peak as f64 / MIB as f64
    );
    assert!(
        bombs_peak < 8 * MIB,
        "refusing the bombs raised the peak by {bombs_peak} bytes"
    );

    // The control: a real 2048x2048 grey PNG (4 MiB of pixels, a few KiB as PNG) decodes to
    // 16 MiB of RGBA8, and the measure sees it.
    let grey = png(
        &vec![7; 2048 * 2048],
        2048,
        2048,
        image::ExtendedColorType::L8,
    );
    let before = peak_rss();
    let (rgba, width, height) = decode_image_rgba(&grey, &limits).expect("a real image");
    assert_eq!((width, height, rgba.len()), (2048, 2048, 2048 * 2048 * 4));
    let control_peak = peak_rss().saturating_sub(before);
    println!(
        "control: a {}-byte 2048x2048 PNG decoded raised the peak by {:.1} MiB",
        grey.len(),
        control_peak as f64 / MIB as f64
    );
    assert!(
        control_peak >= 12 * MIB,
        "decoding 16 MiB of pixels raised the measured peak by only {control_peak} bytes"
    );
}
