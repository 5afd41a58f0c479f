//! `mrdome key` as a user runs it.

use mrdome_model::chroma_key::{KeyParams, Keyer, key_frame, matte, synth};
use mrdome_model::codec;
use mrdome_protocol::KeyColor;

use super::cli;

#[test]
fn the_cli_refuses_a_key_colour_without_chroma_before_touching_the_gpu() {
    let dir = std::env::temp_dir().join(format!("mrdome-key-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let input = dir.join("in.png");
    codec::encode_png(&input, &[10, 200, 60, 255].repeat(6), 3, 2).expect("png");
    let args = cli::KeyArgs {
        input: input.clone(),
        key_color: Some(KeyColor::new(128, 128, 128)),
        out: dir.join("out.png"),
        similarity: None,
        softness: None,
        calibrate: None,
        clean_specks: false,
        reference: true,
        json: false,
    };
    let err = cli::run(&args).expect_err("grey key");
    assert!(err.to_string().contains("cannot be keyed"), "{err:#}");
    std::fs::remove_dir_all(&dir).expect("clean up");
}

#[test]
fn the_cli_writes_an_8_bit_grey_matte_with_255_for_real() {
    let dir = std::env::temp_dir().join(format!("mrdome-key-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let input = dir.join("in.png");
    // Left half key colour, right half grey.
    let rgba: Vec<u8> = (0..8 * 4)
        .flat_map(|i| {
            if i % 8 < 4 {
                [50, 190, 80, 255]
            } else {
                [128, 128, 128, 255]
            }
        })
        .collect();
    codec::encode_png(&input, &rgba, 8, 4).expect("png");
    let out = dir.join("matte.png");
    let args = cli::KeyArgs {
        input,
        key_color: Some(synth::KEYS[0].1),
        out: out.clone(),
        similarity: Some(0.2),
        softness: Some(0.1),
        calibrate: None,
        clean_specks: false,
        reference: true,
        json: false,
    };
    cli::run(&args).expect("mrdome key");
    let matte = image::open(&out).expect("matte png");
    assert_eq!(matte.color(), image::ColorType::L8);
    let grey = matte.to_luma8();
    assert_eq!(grey.dimensions(), (8, 4));
    for (x, _, px) in grey.enumerate_pixels() {
        assert_eq!(px.0[0], if x < 4 { 0 } else { 255 }, "column {x}");
    }
    std::fs::remove_dir_all(&dir).expect("clean up");
    // The reference and the quantised matte agree on what the CLI writes.
    let keyed = key_frame(
        &Keyer::new(synth::KEYS[0].1, KeyParams::default()).expect("keyer"),
        &rgba,
        8,
        4,
    )
    .expect("key");
    assert_eq!(keyed.matte_u8()[..4], [0, 0, 0, 0]);
    assert_eq!(matte::to_u8(1.0), 255);
}
