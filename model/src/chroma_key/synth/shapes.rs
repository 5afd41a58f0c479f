//! Person- and table-shaped regions as signed distance functions, and their exact pixel
//! coverage: the ground truth of a generated frame.
//!
//! A shape is a union of capsules (segments with a radius) and circles, in pixels, y down. Its
//! signed distance is negative inside. A pixel's coverage is 0 or 1 when its centre is further
//! than 0.75 px from the boundary (a pixel's half-diagonal is 0.707, and the union's distance
//! is never larger than the true distance), and otherwise the fraction of a 16x16 grid of
//! sample points inside: exact to 1/256, which is what "exact ground truth" means here.

use crate::rng::SplitMix64;

/// A segment from `a` to `b` swept by a disc of radius `r` (a circle when `a == b`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub r: f64,
}

impl Capsule {
    fn distance(&self, p: [f64; 2]) -> f64 {
        let ab = [self.b[0] - self.a[0], self.b[1] - self.a[1]];
        let ap = [p[0] - self.a[0], p[1] - self.a[1]];
        let len2 = ab[0] * ab[0] + ab[1] * ab[1];
        let t = if len2 > 0.0 {
            ((ap[0] * ab[0] + ap[1] * ab[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (ap[0] - t * ab[0]).hypot(ap[1] - t * ab[1]) - self.r
    }
}

/// What a shape stands for; it decides how the texture is laid on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShapeKind {
    Person,
    Table,
}

/// A union of capsules with its bounding box.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub kind: ShapeKind,
    pub parts: Vec<Capsule>,
    /// `[x0, y0, x1, y1]`, the parts' extent in pixels.
    pub bounds: [f64; 4],
}

impl Shape {
    fn new(kind: ShapeKind, parts: Vec<Capsule>) -> Self {
        let mut bounds = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for c in &parts {
            for p in [c.a, c.b] {
                bounds[0] = bounds[0].min(p[0] - c.r);
                bounds[1] = bounds[1].min(p[1] - c.r);
                bounds[2] = bounds[2].max(p[0] + c.r);
                bounds[3] = bounds[3].max(p[1] + c.r);
            }
        }
        Self {
            kind,
            parts,
            bounds,
        }
    }

    /// Signed distance in pixels (negative inside) of the point `p`.
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        self.parts
            .iter()
            .map(|c| c.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// Coverage of the pixel whose top-left corner is `(x, y)`, and the signed distance of
    /// its centre.
    pub fn coverage(&self, x: u32, y: u32) -> (f64, f64) {
        self.coverage_moved(x, y, [0.0; 2])
    }

    /// [`coverage`](Self::coverage) of the shape moved by `by` pixels.
    pub fn coverage_moved(&self, x: u32, y: u32, by: [f64; 2]) -> (f64, f64) {
        let (x0, y0) = (f64::from(x) - by[0], f64::from(y) - by[1]);
        let centre = [x0 + 0.5, y0 + 0.5];
        let d = self.distance(centre);
        if d > 0.75 {
            return (0.0, d);
        }
        if d < -0.75 {
            return (1.0, d);
        }
        const N: u32 = 16;
        let mut inside = 0u32;
        for sy in 0..N {
            for sx in 0..N {
                let p = [
                    x0 + (f64::from(sx) + 0.5) / f64::from(N),
                    y0 + (f64::from(sy) + 0.5) / f64::from(N),
                ];
                inside += u32::from(self.distance(p) < 0.0);
            }
        }
        (f64::from(inside) / f64::from(N * N), d)
    }
}

/// A standing person `height` pixels tall with feet at `feet`, arms and legs in a random pose.
pub fn person(rng: &mut SplitMix64, feet: [f64; 2], height: f64) -> Shape {
    let h = height;
    let at = |dx: f64, dy: f64| [feet[0] + dx * h, feet[1] - dy * h];
    let mut parts = vec![
        // Head, neck, torso (a fat vertical capsule), hips.
        Capsule {
            a: at(0.0, 0.90),
            b: at(0.0, 0.90),
            r: 0.062 * h,
        },
        Capsule {
            a: at(0.0, 0.84),
            b: at(0.0, 0.78),
            r: 0.028 * h,
        },
        Capsule {
            a: at(0.0, 0.69),
            b: at(0.0, 0.52),
            r: 0.1 * h,
        },
        Capsule {
            a: at(-0.04, 0.47),
            b: at(0.04, 0.47),
            r: 0.07 * h,
        },
    ];
    for side in [-1.0, 1.0] {
        // Leg: hip to ankle, spread at random.
        let spread = rng.range(0.02, 0.13);
        parts.push(Capsule {
            a: at(side * 0.05, 0.45),
            b: at(side * (0.05 + spread), 0.03),
            r: 0.043 * h,
        });
        // Arm: shoulder, elbow, hand, at random angles (0 = hanging down).
        let shoulder = [side * 0.12, 0.74];
        let upper = rng.range(-0.3, 1.6) * side;
        let elbow = [
            shoulder[0] + 0.17 * upper.sin(),
            shoulder[1] - 0.17 * upper.cos(),
        ];
        let lower = upper + rng.range(-0.4, 1.4) * side;
        let hand = [elbow[0] + 0.16 * lower.sin(), elbow[1] - 0.16 * lower.cos()];
        parts.push(Capsule {
            a: at(shoulder[0], shoulder[1]),
            b: at(elbow[0], elbow[1]),
            r: 0.032 * h,
        });
        parts.push(Capsule {
            a: at(elbow[0], elbow[1]),
            b: at(hand[0], hand[1]),
            r: 0.027 * h,
        });
    }
    Shape::new(ShapeKind::Person, parts)
}

/// A table seen from the side: a slightly tilted top `width` pixels wide centred at `top`,
/// and two or four legs.
pub fn table(rng: &mut SplitMix64, top: [f64; 2], width: f64) -> Shape {
    let thick = width * rng.range(0.05, 0.08);
    let tilt = rng.range(-0.04, 0.04) * width;
    let left = [top[0] - width / 2.0, top[1] - tilt];
    let right = [top[0] + width / 2.0, top[1] + tilt];
    let mut parts = vec![Capsule {
        a: left,
        b: right,
        r: thick / 2.0,
    }];
    let leg = width * rng.range(0.35, 0.55);
    let legs: &[f64] = if rng.next_f64() < 0.5 {
        &[0.08, 0.92]
    } else {
        &[0.08, 0.3, 0.7, 0.92]
    };
    for &t in legs {
        let x = left[0] + t * (right[0] - left[0]);
        let y = left[1] + t * (right[1] - left[1]);
        parts.push(Capsule {
            a: [x, y],
            b: [x + rng.range(-0.05, 0.05) * leg, y + leg],
            r: thick * 0.3,
        });
    }
    Shape::new(ShapeKind::Table, parts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_is_the_area_inside_to_a_fraction_of_a_percent() {
        // A disc of radius 20: its pixel coverages sum to pi r^2.
        let disc = Shape::new(
            ShapeKind::Person,
            vec![Capsule {
                a: [32.3, 31.7],
                b: [32.3, 31.7],
                r: 20.0,
            }],
        );
        let mut area = 0.0;
        for y in 0..64 {
            for x in 0..64 {
                let (c, _) = disc.coverage(x, y);
                assert!((0.0..=1.0).contains(&c));
                area += c;
            }
        }
        let exact = std::f64::consts::PI * 400.0;
        assert!((area - exact).abs() / exact < 2e-3, "{area} vs {exact}");
    }

    #[test]
    fn shapes_are_where_they_were_asked_to_be() {
        let mut rng = SplitMix64::new(7);
        let p = person(&mut rng, [320.0, 460.0], 300.0);
        assert!(
            p.bounds[3] <= 465.0 && p.bounds[3] > 440.0,
            "{:?}",
            p.bounds
        );
        assert!((p.bounds[1] - (460.0 - 0.962 * 300.0)).abs() < 1.0);
        assert!(p.distance([320.0, 300.0]) < 0.0, "the torso is inside");
        let t = table(&mut rng, [200.0, 300.0], 180.0);
        assert!(t.distance([200.0, 300.0]) < 0.0);
        assert!(t.bounds[2] - t.bounds[0] >= 180.0);
    }
}
