//! A bounding volume hierarchy over a triangle mesh for visibility rays, in f64.
//!
//! Built top-down by splitting each node's triangles at the median centroid along the longest
//! axis of their centroid bounds, down to leaves of at most [`LEAF_SIZE`] triangles; stored
//! depth-first (a node's left child follows it) with Moller-Trumbore triangle tests that count
//! both faces. Small and plain on purpose: the meshes that transfer is precomputed for have
//! thousands of triangles, and this is built once per mesh and read by many rays.

use glam::DVec3;

use super::ShError;

/// Most triangles in a leaf.
pub const LEAF_SIZE: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Node {
    min: DVec3,
    max: DVec3,
    /// Leaf: first triangle and count (> 0). Interior: count 0, `first` is the right child.
    first: u32,
    count: u32,
}

#[derive(Debug, Clone, Copy)]
struct Triangle {
    v0: DVec3,
    e1: DVec3,
    e2: DVec3,
    /// Its place in the index list the hierarchy was built from.
    index: u32,
}

/// Where a ray first meets the mesh: the ray parameter, the triangle (its place in the index
/// list, three indices per triangle) and the barycentric weights of its second and third
/// vertices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub triangle: usize,
    pub u: f64,
    pub v: f64,
}

/// Triangles arranged for fast "does this ray hit anything?" and "where first?" queries.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    triangles: Vec<Triangle>,
}

impl Bvh {
    /// Builds the hierarchy of a triangle list (three indices per triangle).
    ///
    /// # Errors
    /// [`ShError::Mesh`] for an index list that is not whole triangles, an index out of range,
    /// or a non-finite position.
    pub fn new(positions: &[[f64; 3]], indices: &[u32]) -> Result<Self, ShError> {
        if !indices.len().is_multiple_of(3) {
            return Err(ShError::Mesh(format!(
                "{} indices are not whole triangles",
                indices.len()
            )));
        }
        if let Some(i) = indices.iter().find(|i| **i as usize >= positions.len()) {
            return Err(ShError::Mesh(format!(
                "index {i} past the {} vertices",
                positions.len()
            )));
        }
        if positions.iter().flatten().any(|v| !v.is_finite()) {
            return Err(ShError::Mesh("a vertex position is not finite".into()));
        }
        let mut tris: Vec<(Triangle, DVec3)> = indices
            .chunks_exact(3)
            .enumerate()
            .map(|(index, t)| {
                let [a, b, c] = [0, 1, 2].map(|k| DVec3::from(positions[t[k] as usize]));
                let tri = Triangle {
                    v0: a,
                    e1: b - a,
                    e2: c - a,
                    index: index as u32,
                };
                (tri, (a + b + c) / 3.0)
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * tris.len() / LEAF_SIZE + 1);
        if !tris.is_empty() {
            build(&mut nodes, &mut tris, 0);
        }
        Ok(Self {
            nodes,
            triangles: tris.into_iter().map(|(t, _)| t).collect(),
        })
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Whether the ray `origin + t dir`, `t_min < t < t_max`, hits any triangle.
    pub fn occluded(&self, origin: [f64; 3], dir: [f64; 3], t_min: f64, t_max: f64) -> bool {
        self.traverse(origin, dir, t_min, t_max, true).is_some()
    }

    /// The nearest hit in (`t_min`, `t_max`), with its triangle and barycentrics.
    pub fn nearest(&self, origin: [f64; 3], dir: [f64; 3], t_min: f64, t_max: f64) -> Option<Hit> {
        self.traverse(origin, dir, t_min, t_max, false)
    }

    /// The smallest t in (`t_min`, `t_max`) at which the ray hits a triangle.
    pub fn first_hit(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        t_min: f64,
        t_max: f64,
    ) -> Option<f64> {
        self.traverse(origin, dir, t_min, t_max, false).map(|h| h.t)
    }

    fn traverse(&self, o: [f64; 3], d: [f64; 3], t_min: f64, t_max: f64, any: bool) -> Option<Hit> {
        if self.nodes.is_empty() {
            return None;
        }
        let (o, d) = (DVec3::from(o), DVec3::from(d));
        let inv = d.recip();
        let mut best = t_max;
        let mut found = None;
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let index = stack[top];
            let node = &self.nodes[index as usize];
            if !slab(node, o, inv, t_min, best) {
                continue;
            }
            if node.count > 0 {
                let start = node.first as usize;
                for tri in &self.triangles[start..start + node.count as usize] {
                    if let Some((t, u, v)) = intersect(tri, o, d, t_min, best) {
                        let hit = Hit {
                            t,
                            triangle: tri.index as usize,
                            u,
                            v,
                        };
                        if any {
                            return Some(hit);
                        }
                        best = t;
                        found = Some(hit);
                    }
                }
            } else if top + 2 <= stack.len() {
                // Right child below, left child (stored next) on top.
                stack[top] = node.first;
                stack[top + 1] = index + 1;
                top += 2;
            }
        }
        found
    }
}

fn build(nodes: &mut Vec<Node>, tris: &mut [(Triangle, DVec3)], offset: usize) -> usize {
    let (mut min, mut max) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    let (mut cmin, mut cmax) = (min, max);
    for (t, c) in tris.iter() {
        for p in [t.v0, t.v0 + t.e1, t.v0 + t.e2] {
            min = min.min(p);
            max = max.max(p);
        }
        cmin = cmin.min(*c);
        cmax = cmax.max(*c);
    }
    let index = nodes.len();
    nodes.push(Node {
        min,
        max,
        first: offset as u32,
        count: tris.len() as u32,
    });
    let extent = cmax - cmin;
    if tris.len() <= LEAF_SIZE || extent.max_element() <= 0.0 {
        return index;
    }
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let mid = tris.len() / 2;
    tris.select_nth_unstable_by(mid, |a, b| a.1[axis].total_cmp(&b.1[axis]));
    let (left, right) = tris.split_at_mut(mid);
    build(nodes, left, offset);
    let right_index = build(nodes, right, offset + mid);
    nodes[index].count = 0;
    nodes[index].first = right_index as u32;
    index
}

fn slab(node: &Node, o: DVec3, inv: DVec3, t_min: f64, t_max: f64) -> bool {
    let t0 = (node.min - o) * inv;
    let t1 = (node.max - o) * inv;
    // f64::min/max drop a NaN (0 * inf on a slab plane), keeping the other bound.
    let near = t0.min(t1).max_element().max(t_min);
    let far = t0.max(t1).min_element().min(t_max);
    near <= far
}

fn intersect(
    tri: &Triangle,
    o: DVec3,
    d: DVec3,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, f64, f64)> {
    let p = d.cross(tri.e2);
    let det = tri.e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - tri.v0;
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(tri.e1);
    let v = d.dot(q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = tri.e2.dot(q) * inv;
    (t > t_min && t < t_max).then_some((t, u, v))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator for test geometry.
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn hits_match_brute_force() {
        let mut s = 7;
        let positions: Vec<[f64; 3]> = (0..300)
            .map(|_| [lcg(&mut s), lcg(&mut s), lcg(&mut s)].map(|v| 4.0 * v - 2.0))
            .collect();
        let indices: Vec<u32> = (0..300).collect();
        let bvh = Bvh::new(&positions, &indices).expect("bvh");
        assert_eq!(bvh.triangle_count(), 100);
        let tris: Vec<Triangle> = indices
            .chunks_exact(3)
            .enumerate()
            .map(|(index, t)| {
                let [a, b, c] = [0, 1, 2].map(|k| DVec3::from(positions[t[k] as usize]));
                Triangle {
                    v0: a,
                    e1: b - a,
                    e2: c - a,
                    index: index as u32,
                }
            })
            .collect();
        let mut hits = 0;
        for _ in 0..2000 {
            let o = [lcg(&mut s), lcg(&mut s), lcg(&mut s)].map(|v| 6.0 * v - 3.0);
            let d = DVec3::from([lcg(&mut s), lcg(&mut s), lcg(&mut s)].map(|v| v - 0.5))
                .normalize()
                .to_array();
            let nearest = tris
                .iter()
                .filter_map(|t| {
                    intersect(t, o.into(), d.into(), 0.0, f64::INFINITY).map(|h| (h, t.index))
                })
                .min_by(|a, b| a.0.0.total_cmp(&b.0.0));
            let brute = nearest.map(|h| h.0.0);
            assert_eq!(bvh.first_hit(o, d, 0.0, f64::INFINITY), brute);
            let hit = bvh.nearest(o, d, 0.0, f64::INFINITY);
            assert_eq!(hit.map(|h| h.triangle), nearest.map(|h| h.1 as usize));
            assert_eq!(hit.map(|h| (h.u, h.v)), nearest.map(|h| (h.0.1, h.0.2)));
            assert_eq!(bvh.occluded(o, d, 0.0, f64::INFINITY), brute.is_some());
            hits += usize::from(brute.is_some());
        }
        assert!(hits > 200, "the rays should hit something often: {hits}");
    }

    #[test]
    fn bad_meshes_are_refused_and_empty_ones_hit_nothing() {
        assert!(Bvh::new(&[[0.0; 3]; 3], &[0, 1]).is_err());
        assert!(Bvh::new(&[[0.0; 3]; 3], &[0, 1, 3]).is_err());
        assert!(Bvh::new(&[[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]], &[0, 1, 2]).is_err());
        let empty = Bvh::new(&[], &[]).expect("empty");
        assert!(!empty.occluded([0.0; 3], [0.0, 1.0, 0.0], 0.0, f64::INFINITY));
        let tri = Bvh::new(
            &[[-1.0, 1.0, -1.0], [1.0, 1.0, -1.0], [0.0, 1.0, 1.0]],
            &[0, 1, 2],
        )
        .expect("one");
        assert_eq!(
            tri.first_hit([0.0; 3], [0.0, 1.0, 0.0], 0.0, 10.0),
            Some(1.0)
        );
        assert_eq!(tri.first_hit([0.0; 3], [0.0, -1.0, 0.0], 0.0, 10.0), None);
        assert!(
            !tri.occluded([0.0; 3], [0.0, 1.0, 0.0], 0.0, 0.5),
            "beyond t_max"
        );
    }
}
