//! FFmpeg's side of the quality comparison: its `chromakey` filter swept over similarity, blend
//! and colour range on the generated set, and the best setting by IoU or by SAD.
//!
//! The grid covers the filter's useful range on these frames: its best similarities lie between
//! 0.01 (the smallest it takes) and 0.1, its best blends between 0 and 0.15, so the grid runs a
//! step past both on each side. Every setting is scored on every frame; [`best`] then picks per
//! key colour or for all frames at once.

use mrdome_protocol::KeyColor;

use crate::key::ffmpeg::{self, Range, Setting};
use mrdome_model::chroma_key::MatteQuality;

const SIMILARITIES: [f64; 11] = [
    0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.13, 0.16, 0.2,
];
const BLENDS: [f64; 8] = [0.0, 0.02, 0.04, 0.06, 0.1, 0.15, 0.2, 0.3];

/// A frame to key with its key colour and exact matte; all of one sweep have one size.
#[derive(Debug, Clone, Copy)]
pub(super) struct Case<'a> {
    pub key: KeyColor,
    pub rgba: &'a [u8],
    pub truth: &'a [f64],
}

/// FFmpeg's sweep: every setting's per-frame scores, frames in the order of `cases`.
pub(super) fn ffmpeg_sweep(
    cases: &[Case<'_>],
    width: u32,
    height: u32,
) -> anyhow::Result<Vec<(Setting, Vec<MatteQuality>)>> {
    let unscored = MatteQuality {
        iou: f64::NAN,
        sad_per_kpx: f64::NAN,
        mse: f64::NAN,
    };
    let mut results: Vec<(Setting, Vec<MatteQuality>)> = Vec::new();
    for range in [Range::Tv, Range::Pc] {
        for &similarity in &SIMILARITIES {
            for &blend in &BLENDS {
                let setting = Setting {
                    similarity,
                    blend,
                    range,
                };
                results.push((setting, vec![unscored; cases.len()]));
            }
        }
    }
    let mut keys: Vec<KeyColor> = Vec::new();
    for case in cases {
        if !keys.contains(&case.key) {
            keys.push(case.key);
        }
    }
    // One process per key colour, range and similarity, keying every blend at once.
    for key in keys {
        let indices: Vec<usize> = (0..cases.len()).filter(|&i| cases[i].key == key).collect();
        let frames: Vec<&[u8]> = indices.iter().map(|&i| cases[i].rgba).collect();
        for (r, range) in [Range::Tv, Range::Pc].into_iter().enumerate() {
            for (s, &similarity) in SIMILARITIES.iter().enumerate() {
                eprint!("\rbench key: ffmpeg sweep, {key} {range:?} similarity {similarity}   ");
                let planes =
                    ffmpeg::sweep(&frames, width, height, key, range, similarity, &BLENDS)?;
                for (b, per_frame) in planes.iter().enumerate() {
                    let slot = (r * SIMILARITIES.len() + s) * BLENDS.len() + b;
                    for (&i, alpha) in indices.iter().zip(per_frame) {
                        results[slot].1[i] = MatteQuality::of_u8(alpha, cases[i].truth);
                    }
                }
            }
        }
    }
    eprintln!();
    Ok(results)
}

/// What "best" means: highest IoU (lower SAD breaks ties), or lowest SAD (higher IoU breaks
/// ties). Larger is better.
pub(super) fn by_iou(q: &MatteQuality) -> (f64, f64) {
    (q.iou, -q.sad_per_kpx)
}

pub(super) fn by_sad(q: &MatteQuality) -> (f64, f64) {
    (-q.sad_per_kpx, q.iou)
}

/// The setting whose mean over the frames `keep` selects scores best by `order`.
pub(super) fn best(
    results: &[(Setting, Vec<MatteQuality>)],
    keep: impl Fn(usize) -> bool,
    order: fn(&MatteQuality) -> (f64, f64),
) -> Option<(&Setting, Vec<MatteQuality>)> {
    results
        .iter()
        .map(|(setting, scores)| {
            let mine: Vec<MatteQuality> = scores
                .iter()
                .enumerate()
                .filter(|(i, _)| keep(*i))
                .map(|(_, q)| *q)
                .collect();
            (setting, mine)
        })
        .max_by(|a, b| {
            let (qa, qb) = (MatteQuality::mean(&a.1), MatteQuality::mean(&b.1));
            let key = |q: Option<MatteQuality>| q.map_or((f64::MIN, 0.0), |q| order(&q));
            key(qa)
                .partial_cmp(&key(qb))
                .unwrap_or(std::cmp::Ordering::Equal)
        })
}
