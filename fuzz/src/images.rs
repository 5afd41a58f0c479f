//! The image decoders: a camera frame's JPEG as the server decodes it (at the size its header
//! declares, when that is within the wire limits), an image file (PNG, or JPEG) under
//! [`ImageLimits`], and a Radiance `.hdr` environment map.

use mrdome_model::codec::{self, CodecError, ImageLimits, JpegCodec};
use mrdome_model::sh::EnvironmentMap;
use mrdome_protocol::Limits;

/// The image-file limits the target decodes under: far below the default, so that each input
/// runs in milliseconds; the checks are the same.
pub const FILE_LIMITS: ImageLimits = ImageLimits {
    max_width: 4096,
    max_height: 4096,
    max_pixels: 1 << 22,
};

/// A JPEG as a camera frame's payload whose header gives the JPEG's own size (when that is
/// within the wire limits), decoded twice by one codec as a session's codec decodes frame
/// after frame; and once for a header that gives another size, refused before decoding.
pub fn jpeg(data: &[u8]) -> bool {
    let Ok((width, height)) = codec::jpeg_dimensions(data) else {
        return false;
    };
    let limits = Limits::default();
    if width == 0
        || height == 0
        || width > limits.max_width
        || height > limits.max_height
        || u64::from(width) * u64::from(height) > u64::from(limits.max_frame_pixels)
    {
        return false;
    }
    let Ok(mut codec) = JpegCodec::new() else {
        return false;
    };
    let mut out = Vec::new();
    let wrong = codec.decode_rgba(data, width + 1, height, &mut out);
    assert!(
        matches!(wrong, Err(CodecError::DimensionMismatch { .. })),
        "{wrong:?}"
    );
    assert!(out.is_empty(), "nothing is allocated for a refused size");
    let first = codec
        .decode_rgba(data, width, height, &mut out)
        .map(|()| out.clone());
    let second = codec
        .decode_rgba(data, width, height, &mut out)
        .map(|()| out.clone());
    if let Ok(pixels) = &first {
        assert_eq!(pixels.len(), width as usize * height as usize * 4);
    }
    match (first, second) {
        (Ok(a), Ok(b)) => {
            assert!(a == b, "one JPEG decoded twice differs");
            true
        }
        (Err(_), Err(_)) => false,
        (a, b) => panic!(
            "one JPEG decoded twice: {:?} then {:?}",
            a.map(|_| ()),
            b.map(|_| ())
        ),
    }
}

/// An image file's bytes under [`FILE_LIMITS`]: decoded within them, or refused.
pub fn image_file(data: &[u8]) -> bool {
    let Ok((rgba, width, height)) = codec::decode_image_rgba(data, &FILE_LIMITS) else {
        return false;
    };
    assert!(FILE_LIMITS.check(width, height).is_ok());
    assert_eq!(rgba.len(), width as usize * height as usize * 4);
    true
}

/// A Radiance `.hdr` file as a probe loads; a decoded one again at its own size (as a live
/// capture is) and refused at another.
pub fn hdr(data: &[u8]) -> bool {
    let Ok(map) = EnvironmentMap::from_hdr_bytes(data) else {
        return false;
    };
    let (width, height) = (map.width(), map.height());
    assert_eq!(map.texels().len(), width as usize * height as usize);
    let sized = EnvironmentMap::from_hdr_bytes_sized(data, width, height);
    assert!(
        matches!(&sized, Ok(m) if *m == map),
        "decoded at its own size: {sized:?}"
    );
    assert!(EnvironmentMap::from_hdr_bytes_sized(data, width, height.wrapping_add(1)).is_err());
    true
}
