//! Paul Bourke's mesh warp for spherical-mirror dome projection: the file, its checks, and the
//! f64 evaluation of what each pixel of the projector's image shows.
//!
//! The file is text: the mesh type on the first line (1 polar, 2 rectangular: both are grids of
//! nodes, drawn alike), `nx ny` on the second, then `nx * ny` nodes, one a line, row by row
//! (`i` fastest): `x y u v intensity`. `x` runs over `-aspect..=aspect` and `y` over `-1..=1`
//! across the projector's image (`aspect` its width over height, +y up); `u`, `v` in `0..=1`
//! are where the node samples the fisheye (domemaster) image, `v = 0` at its bottom; the
//! intensity in `0..=1` scales what it shows. A node with a negative intensity is unused: the
//! cells around it are not drawn. Lines starting with `#` and blank lines are skipped.
//!
//! The mesh is drawn as each cell's two triangles (corners `(i, j), (i+1, j), (i+1, j+1)` and
//! `(i, j), (i+1, j+1), (i, j+1)`), interpolating `u`, `v` and the intensity linearly across
//! each, exactly as a projector's GPU draws it. [`MeshWarp::rasterize`] evaluates that at
//! every pixel centre of a `width x height` image, once per configuration; a pixel no drawn
//! triangle covers shows the background. A pixel on an edge two triangles share belongs to
//! exactly one of them (the top-left rule).

use std::path::Path;

/// The most nodes along either side of a mesh.
pub const MAX_NODES_PER_SIDE: usize = 4096;

/// One node of the mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Node {
    pub x: f64,
    pub y: f64,
    pub u: f64,
    pub v: f64,
    /// Negative: unused.
    pub intensity: f64,
}

/// What one pixel of the projector's image shows: the point `(u, v)` of the fisheye image
/// (`v = 0` at its bottom), scaled by `intensity`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Texel {
    pub u: f64,
    pub v: f64,
    pub intensity: f64,
}

/// Why a mesh file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshWarpError {
    #[error("cannot read the mesh file {path}: {message}")]
    Read { path: String, message: String },
    #[error("line {line}: {message}")]
    Syntax { line: usize, message: String },
    #[error("the mesh type must be 1 (polar) or 2 (rectangular), not {0}")]
    Type(i64),
    #[error("the mesh must be 2 to {MAX_NODES_PER_SIDE} nodes a side, not {nx} x {ny}")]
    Dimensions { nx: usize, ny: usize },
    #[error("a {nx} x {ny} mesh has {expected} nodes; the file has {found}")]
    NodeCount {
        nx: usize,
        ny: usize,
        expected: usize,
        found: usize,
    },
    #[error("node {node} (line {line}): {message}")]
    Node {
        node: usize,
        line: usize,
        message: String,
    },
    #[error("no cell of the mesh is drawn: every one has an unused node")]
    Empty,
}

/// A parsed, checked mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshWarp {
    nx: usize,
    ny: usize,
    nodes: Vec<Node>,
}

impl MeshWarp {
    /// Reads and checks the mesh file at `path`.
    ///
    /// # Errors
    /// A [`MeshWarpError`], with the path where the file cannot be read.
    pub fn load(path: &Path) -> Result<Self, MeshWarpError> {
        let text = std::fs::read_to_string(path).map_err(|err| MeshWarpError::Read {
            path: path.display().to_string(),
            message: err.to_string(),
        })?;
        Self::parse(&text)
    }

    /// Parses and checks a mesh file's text.
    ///
    /// # Errors
    /// What is wrong, with the line it is on.
    pub fn parse(text: &str) -> Result<Self, MeshWarpError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let syntax = |line: usize, message: &str| MeshWarpError::Syntax {
            line,
            message: message.to_owned(),
        };
        let (line, first) = lines.next().ok_or_else(|| syntax(1, "the file is empty"))?;
        let kind: i64 = first
            .parse()
            .map_err(|_| syntax(line, "expected the mesh type, 1 or 2"))?;
        if kind != 1 && kind != 2 {
            return Err(MeshWarpError::Type(kind));
        }
        let (line, second) = lines
            .next()
            .ok_or_else(|| syntax(line + 1, "expected `nx ny` after the mesh type"))?;
        let dims: Vec<usize> = second
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| syntax(line, "expected `nx ny`, two whole numbers"))?;
        let [nx, ny] = dims[..] else {
            return Err(syntax(line, "expected `nx ny`, two whole numbers"));
        };
        let sides = 2..=MAX_NODES_PER_SIDE;
        if !sides.contains(&nx) || !sides.contains(&ny) {
            return Err(MeshWarpError::Dimensions { nx, ny });
        }
        let expected = nx * ny;
        let mut nodes = Vec::with_capacity(expected);
        for (line, text) in lines {
            let node = nodes.len();
            let bad = |message: String| MeshWarpError::Node {
                node,
                line,
                message,
            };
            let values: Vec<f64> = text
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|_| bad("expected five numbers `x y u v intensity`".into()))?;
            let [x, y, u, v, intensity] = values[..] else {
                return Err(bad(format!(
                    "expected five numbers `x y u v intensity`, found {}",
                    values.len()
                )));
            };
            if ![x, y, u, v, intensity].iter().all(|n| n.is_finite()) {
                return Err(bad("every value must be finite".into()));
            }
            if !(0.0..=1.0).contains(&u) || !(0.0..=1.0).contains(&v) {
                return Err(bad(format!("u and v must be within 0 to 1, not {u} {v}")));
            }
            if intensity > 1.0 {
                return Err(bad(format!(
                    "the intensity must be at most 1 (negative: unused), not {intensity}"
                )));
            }
            nodes.push(Node {
                x,
                y,
                u,
                v,
                intensity,
            });
        }
        if nodes.len() != expected {
            return Err(MeshWarpError::NodeCount {
                nx,
                ny,
                expected,
                found: nodes.len(),
            });
        }
        let mesh = Self { nx, ny, nodes };
        if mesh.cells().next().is_none() {
            return Err(MeshWarpError::Empty);
        }
        Ok(mesh)
    }

    /// The identity mesh of `nx` x `ny` nodes for an image of `aspect` (width over height):
    /// each pixel shows the point of the fisheye image at the same place.
    pub fn identity(nx: usize, ny: usize, aspect: f64) -> Self {
        let nodes = (0..ny)
            .flat_map(|j| {
                (0..nx).map(move |i| {
                    let s = i as f64 / (nx - 1) as f64;
                    let t = j as f64 / (ny - 1) as f64;
                    Node {
                        x: aspect * (2.0 * s - 1.0),
                        y: 2.0 * t - 1.0,
                        u: s,
                        v: t,
                        intensity: 1.0,
                    }
                })
            })
            .collect();
        Self { nx, ny, nodes }
    }

    /// The mesh's nodes, row by row.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// The file's text for this mesh (rectangular), as [`MeshWarp::parse`] reads it.
    pub fn to_text(&self) -> String {
        let mut out = format!("2\n{} {}\n", self.nx, self.ny);
        for n in &self.nodes {
            out.push_str(&format!(
                "{} {} {} {} {}\n",
                n.x, n.y, n.u, n.v, n.intensity
            ));
        }
        out
    }

    /// The triangles drawn: each cell whose four nodes are used, as two triangles.
    fn cells(&self) -> impl Iterator<Item = [Node; 3]> + '_ {
        let at = move |i: usize, j: usize| self.nodes[j * self.nx + i];
        (0..self.ny - 1)
            .flat_map(move |j| (0..self.nx - 1).map(move |i| (i, j)))
            .filter(move |&(i, j)| {
                [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]
                    .iter()
                    .all(|n| n.intensity >= 0.0)
            })
            .flat_map(move |(i, j)| {
                [
                    [at(i, j), at(i + 1, j), at(i + 1, j + 1)],
                    [at(i, j), at(i + 1, j + 1), at(i, j + 1)],
                ]
            })
    }

    /// What each pixel of a `width` x `height` projector image shows, row-major from the top
    /// row; `None` where no drawn triangle covers the pixel's centre.
    pub fn rasterize(&self, width: u32, height: u32) -> Vec<Option<Texel>> {
        let mut out = vec![None; width as usize * height as usize];
        self.draw(width, height, |i, texel| out[i] = Some(texel));
        out
    }

    /// Draws every triangle over a `width` x `height` image: `plot(pixel index, texel)` for
    /// each pixel centre a triangle covers.
    fn draw(&self, width: u32, height: u32, mut plot: impl FnMut(usize, Texel)) {
        let (w, h) = (f64::from(width), f64::from(height));
        let aspect = w / h;
        // Node positions in pixels, +y down.
        let to_pixel = |n: &Node| [(n.x / aspect + 1.0) * 0.5 * w, (1.0 - n.y) * 0.5 * h];
        for tri in self.cells() {
            let p = tri.map(|n| to_pixel(&n));
            let area = edge(p[0], p[1], p[2]);
            if area == 0.0 || !area.is_finite() {
                continue;
            }
            // Wind every triangle the same way, so the top-left rule sees one orientation.
            let (tri, p) = if area < 0.0 {
                ([tri[0], tri[2], tri[1]], [p[0], p[2], p[1]])
            } else {
                (tri, p)
            };
            let area = area.abs();
            let min = |c: usize| p.iter().map(|q| q[c]).fold(f64::INFINITY, f64::min);
            let max = |c: usize| p.iter().map(|q| q[c]).fold(f64::NEG_INFINITY, f64::max);
            let x0 = (min(0) - 0.5).ceil().max(0.0) as u32;
            let x1 = ((max(0) - 0.5).floor().min(w - 1.0)).max(-1.0);
            let y0 = (min(1) - 0.5).ceil().max(0.0) as u32;
            let y1 = ((max(1) - 0.5).floor().min(h - 1.0)).max(-1.0);
            if x1 < 0.0 || y1 < 0.0 {
                continue;
            }
            for y in y0..=y1 as u32 {
                for x in x0..=x1 as u32 {
                    let c = [f64::from(x) + 0.5, f64::from(y) + 0.5];
                    let weights = [
                        edge(p[1], p[2], c),
                        edge(p[2], p[0], c),
                        edge(p[0], p[1], c),
                    ];
                    let edges = [(1, 2), (2, 0), (0, 1)];
                    let inside = weights
                        .iter()
                        .zip(edges)
                        .all(|(&wt, (a, b))| wt > 0.0 || (wt == 0.0 && top_left(p[a], p[b])));
                    if !inside {
                        continue;
                    }
                    let [a, b, g] = weights.map(|wt| wt / area);
                    let mix =
                        |f: fn(&Node) -> f64| a * f(&tri[0]) + b * f(&tri[1]) + g * f(&tri[2]);
                    plot(
                        y as usize * width as usize + x as usize,
                        Texel {
                            u: mix(|n| n.u),
                            v: mix(|n| n.v),
                            intensity: mix(|n| n.intensity),
                        },
                    );
                }
            }
        }
    }
}

/// Twice the signed area of `(a, b, c)`, positive when they turn clockwise on screen (+y down).
fn edge(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether the edge from `a` to `b` of a clockwise triangle (+y down) is a top or a left edge,
/// which own the pixel centres on them.
fn top_left(a: [f64; 2], b: [f64; 2]) -> bool {
    let top = a[1] == b[1] && b[0] < a[0];
    let left = b[1] < a[1];
    top || left
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_identity_mesh_shows_every_pixel_its_own_place() {
        for (w, h, nx, ny) in [(64, 64, 2, 2), (64, 64, 17, 9), (96, 48, 5, 7)] {
            let mesh = MeshWarp::identity(nx, ny, f64::from(w) / f64::from(h));
            let texels = mesh.rasterize(w, h);
            for (i, texel) in texels.iter().enumerate() {
                let (x, y) = ((i as u32 % w) as f64 + 0.5, (i as u32 / w) as f64 + 0.5);
                let t = texel.unwrap_or_else(|| panic!("pixel {x} {y} of {w}x{h} uncovered"));
                assert!((t.u - x / f64::from(w)).abs() < 1e-12, "{t:?} at {x} {y}");
                assert!((t.v - (1.0 - y / f64::from(h))).abs() < 1e-12, "{t:?}");
                assert!((t.intensity - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_known_warp_moves_pixels_where_it_says_and_unused_nodes_leave_holes() {
        // The right half of the fisheye image, squeezed into the whole projector image, dimmed
        // toward the bottom.
        let mut mesh = MeshWarp::identity(3, 3, 1.0);
        for n in &mut mesh.nodes {
            n.u = 0.5 + 0.5 * n.u;
            n.intensity = 0.5 + 0.5 * (n.y + 1.0) / 2.0;
        }
        let texels = mesh.rasterize(32, 32);
        let at = |x: usize, y: usize| texels[y * 32 + x].expect("covered");
        let t = at(0, 31);
        assert!((t.u - (0.5 + 0.5 * 0.5 / 32.0)).abs() < 1e-12, "{t:?}");
        assert!(
            (t.intensity - (0.5 + 0.5 * 0.5 / 32.0)).abs() < 1e-12,
            "{t:?}"
        );
        let t = at(16, 0);
        assert!((t.u - (0.5 + 0.5 * 16.5 / 32.0)).abs() < 1e-12, "{t:?}");
        // Through the file's text and back: the same mesh.
        assert_eq!(MeshWarp::parse(&mesh.to_text()).expect("parses"), mesh);
        // An unused centre node leaves all four cells undrawn.
        mesh.nodes[4].intensity = -1.0;
        assert_eq!(MeshWarp::parse(&mesh.to_text()), Err(MeshWarpError::Empty));
        let mut five = MeshWarp::identity(5, 5, 1.0);
        five.nodes[0].intensity = -1.0;
        let texels = five.rasterize(32, 32);
        // Node 0 is the bottom left (+y up): its cell is a hole.
        assert!(texels[31 * 32].is_none(), "the corner cell is a hole");
        assert!(texels[0].is_some() && texels[31 * 32 + 31].is_some());
    }

    #[test]
    fn every_pixel_is_drawn_once_by_a_skewed_mesh() {
        // A mesh whose inner nodes are moved off the grid: still every pixel covered, once.
        let mut mesh = MeshWarp::identity(6, 5, 1.5);
        for n in &mut mesh.nodes {
            if n.x.abs() < 1.5 && n.y.abs() < 1.0 {
                n.x += 0.13 * (3.0 * n.y).sin();
                n.y += 0.07 * (2.0 * n.x).cos();
            }
        }
        let (w, h) = (60, 40);
        let mut count = vec![0u32; (w * h) as usize];
        mesh.draw(w, h, |i, _| count[i] += 1);
        assert!(count.iter().all(|&c| c == 1), "every pixel covered once");
    }

    #[test]
    fn bad_files_are_refused_with_their_line() {
        let good = MeshWarp::identity(2, 2, 1.0).to_text();
        assert!(MeshWarp::parse(&good).is_ok());
        let cases: [(&str, &str); 8] = [
            ("", "empty"),
            ("3\n2 2\n", "mesh type"),
            ("2\n1 2\n", "2 to 4096"),
            ("2\n2 2\n0 0 0 0 1\n", "has 4 nodes; the file has 1"),
            (
                "2\n2 2\n0 0 0 0 1\n1 0 1 0 1\n0 1 0 1 1\n1 1 1 1 1\n1 1 1 1 1\n",
                "has 4 nodes; the file has 5",
            ),
            (
                "2\n2 2\n0 0 0 0 1\n1 0 1.5 0 1\n0 1 0 1 1\n1 1 1 1 1\n",
                "within 0 to 1",
            ),
            (
                "2\n2 2\n0 0 0 0 1\n1 0 1 0 1\nNaN 1 0 1 1\n1 1 1 1 1\n",
                "finite",
            ),
            (
                "2\n2 2\n0 0 0 0 1\n1 0 1 0\n0 1 0 1 1\n1 1 1 1 1\n",
                "line 4",
            ),
        ];
        for (text, says) in cases {
            let err = MeshWarp::parse(text).expect_err(text).to_string();
            assert!(err.contains(says), "{text:?}: {err}");
        }
        let err = MeshWarp::load(Path::new("/nonexistent/mesh.data")).expect_err("no file");
        assert!(err.to_string().contains("/nonexistent/mesh.data"), "{err}");
    }
}
