//! Matte quality against a ground truth, as `../shared/DESIGN.md` defines it: IoU of the real
//! regions at alpha 0.5, SAD (sum of absolute alpha differences) per thousand pixels, and MSE.
//!
//! Every figure in tests, the benchmark and `BENCHMARKS.md` comes from [`MatteQuality::of`], so
//! the keyer, FFmpeg and any later method are scored by one definition. Scores of several
//! frames are averaged per frame ([`MatteQuality::mean`]), so a small frame counts as much as a
//! large one.

use serde::Serialize;

/// How close a matte is to the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MatteQuality {
    /// |predicted real AND truly real| / |predicted real OR truly real|, both at alpha >= 0.5;
    /// 1 when both are empty.
    pub iou: f64,
    /// Sum of |alpha - truth| over the frame, per thousand pixels.
    pub sad_per_kpx: f64,
    /// Mean of (alpha - truth)^2.
    pub mse: f64,
}

impl MatteQuality {
    /// Scores `alpha` against `truth` (both in [0, 1], same length).
    ///
    /// # Panics
    /// When the lengths differ or are zero: a caller's bug, not a data problem.
    pub fn of(alpha: &[f64], truth: &[f64]) -> Self {
        assert_eq!(alpha.len(), truth.len(), "matte and truth sizes differ");
        assert!(!alpha.is_empty(), "an empty matte has no quality");
        let (mut inter, mut union, mut sad, mut sq) = (0usize, 0usize, 0.0, 0.0);
        for (&a, &t) in alpha.iter().zip(truth) {
            let (pa, pt) = (a >= 0.5, t >= 0.5);
            inter += usize::from(pa && pt);
            union += usize::from(pa || pt);
            sad += (a - t).abs();
            sq += (a - t) * (a - t);
        }
        let n = alpha.len() as f64;
        Self {
            iou: if union == 0 {
                1.0
            } else {
                inter as f64 / union as f64
            },
            sad_per_kpx: sad / (n / 1000.0),
            mse: sq / n,
        }
    }

    /// Scores an 8-bit matte (255 = real).
    pub fn of_u8(alpha: &[u8], truth: &[f64]) -> Self {
        let alpha: Vec<f64> = alpha.iter().map(|&a| f64::from(a) / 255.0).collect();
        Self::of(&alpha, truth)
    }

    /// The per-frame mean of several scores; `None` for none.
    pub fn mean(scores: &[MatteQuality]) -> Option<Self> {
        if scores.is_empty() {
            return None;
        }
        let n = scores.len() as f64;
        let sum = |f: fn(&MatteQuality) -> f64| scores.iter().map(f).sum::<f64>() / n;
        Some(Self {
            iou: sum(|q| q.iou),
            sad_per_kpx: sum(|q| q.sad_per_kpx),
            mse: sum(|q| q.mse),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_inverted_and_half_right_mattes_score_as_defined() {
        let truth = [1.0, 1.0, 0.0, 0.0];
        let perfect = MatteQuality::of(&truth, &truth);
        assert_eq!(perfect.iou, 1.0);
        assert_eq!(perfect.sad_per_kpx, 0.0);
        assert_eq!(perfect.mse, 0.0);
        let inverted = MatteQuality::of(&[0.0, 0.0, 1.0, 1.0], &truth);
        assert_eq!(inverted.iou, 0.0);
        assert_eq!(inverted.sad_per_kpx, 1000.0);
        assert_eq!(inverted.mse, 1.0);
        let half = MatteQuality::of(&[1.0, 0.0, 0.0, 0.5], &truth);
        assert!((half.iou - 1.0 / 3.0).abs() < 1e-12);
        assert!((half.sad_per_kpx - 375.0).abs() < 1e-9);
        assert!((half.mse - 0.3125).abs() < 1e-12);
        // Nothing real, nothing predicted: full agreement.
        assert_eq!(MatteQuality::of(&[0.2], &[0.0]).iou, 1.0);
        let mean = MatteQuality::mean(&[perfect, inverted]).expect("two scores");
        assert_eq!(mean.iou, 0.5);
        assert!(MatteQuality::mean(&[]).is_none());
    }
}
