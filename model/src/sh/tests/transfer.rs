//! Precomputed transfer: an open plane, a closed box and the cache (the bunny's convergence is
//! in the scene's tests, which load it).

use super::*;
use crate::sh::bvh::Bvh;
use crate::sh::cache::{self, CacheOutcome, TransferCache};
use crate::sh::{ShCoefficients, Transfer, TransferMesh, TransferParams, irradiance};

fn plane() -> TransferMesh {
    // A 2 m square at y = 0 facing +y, with a vertex in the middle.
    let positions = vec![
        [-1.0, 0.0, -1.0],
        [1.0, 0.0, -1.0],
        [1.0, 0.0, 1.0],
        [-1.0, 0.0, 1.0],
        [0.0, 0.0, 0.0],
    ];
    let normals = vec![[0.0, 1.0, 0.0]; 5];
    let indices = vec![0, 4, 1, 1, 4, 2, 2, 4, 3, 3, 4, 0];
    TransferMesh::new(positions, normals, indices).expect("plane")
}

/// A closed unit box [-1, 1]^3 (12 triangles).
fn closed_box() -> (Vec<[f64; 3]>, Vec<u32>) {
    let p: Vec<[f64; 3]> = (0..8)
        .map(|i| {
            [
                (i & 1) as f64 * 2.0 - 1.0,
                ((i >> 1) & 1) as f64 * 2.0 - 1.0,
                ((i >> 2) & 1) as f64 * 2.0 - 1.0,
            ]
        })
        .collect();
    let quads = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    let indices = quads
        .iter()
        .flat_map(|q| [q[0], q[1], q[2], q[0], q[2], q[3]])
        .collect();
    (p, indices)
}

#[test]
fn an_open_plane_gets_the_projection_of_the_clamped_cosine() {
    let params = TransferParams {
        samples: 1024,
        ..TransferParams::default()
    };
    let t = Transfer::compute(&plane(), &params).expect("transfer");
    assert_eq!((t.len(), t.samples, t.order), (5, 1024, 2));
    let want = Transfer::unoccluded(2, [0.0, 1.0, 0.0]);
    for v in 0..5 {
        for (i, (got, want)) in t.vertex(v).iter().zip(&want).enumerate() {
            // Stratified cosine sampling: Y00 is exact, the rest within 2e-3.
            let tol = if i == 0 { 1e-7 } else { 2e-3 };
            assert!(
                (f64::from(*got) - want).abs() < tol,
                "vertex {v} T{i}: {got} vs {want}"
            );
        }
    }
    // Lit by constant radiance L, an unshadowed white vertex reflects L (rho E / pi, E = pi L).
    let constant = ShCoefficients::new(2, {
        let mut c = vec![[0.0; 3]; 9];
        c[0] = [2.0 * std::f64::consts::PI.sqrt(); 3];
        c
    })
    .expect("c");
    let out = t.radiance(4, &constant, [1.0, 0.5, 0.0]);
    assert!(
        (out[0] - 1.0).abs() < 1e-6 && (out[1] - 0.5).abs() < 1e-6 && out[2] == 0.0,
        "{out:?}"
    );
    // And equals rho E / pi of the SH irradiance for any lighting, up to the sampling error.
    let light =
        ShCoefficients::new(2, (0..9).map(|i| [1.0 / (1.0 + i as f64); 3]).collect()).expect("c");
    let e = irradiance(&light, [0.0, 1.0, 0.0])[0] / std::f64::consts::PI;
    assert!((t.radiance(4, &light, [1.0; 3])[0] - e).abs() < 5e-3);
    // Deterministic: the same parameters give the same bits, another seed other bits.
    assert_eq!(Transfer::compute(&plane(), &params).expect("again"), t);
    let reseeded =
        Transfer::compute(&plane(), &TransferParams { seed: 1, ..params }).expect("seed");
    assert_ne!(reseeded.coefficients, t.coefficients);
}

#[test]
fn a_point_at_the_bottom_of_a_closed_box_sees_nothing() {
    let (positions, indices) = closed_box();
    let bvh = Bvh::new(&positions, &indices).expect("bvh");
    let points = [[0.0, -0.999, 0.0], [0.5, -0.999, -0.7]];
    let normals = [[0.0, 1.0, 0.0], [0.3, 1.0, 0.1]];
    let t = Transfer::compute_at(&bvh, 1e-6, &points, &normals, &TransferParams::default())
        .expect("transfer");
    assert!(
        t.coefficients.iter().all(|c| *c == 0.0),
        "{:?}",
        &t.coefficients[..9]
    );
    // Without the lid the same point sees the sky above it.
    let open: Vec<u32> = indices
        .chunks_exact(3)
        .filter(|t| !t.iter().all(|&i| positions[i as usize][1] > 0.0))
        .flatten()
        .copied()
        .collect();
    assert_eq!(open.len(), indices.len() - 6);
    let bvh = Bvh::new(&positions, &open).expect("open box");
    let t = Transfer::compute_at(
        &bvh,
        1e-6,
        &points[..1],
        &normals[..1],
        &TransferParams::default(),
    )
    .expect("transfer");
    // T00 = Y00 times the form factor of the opening (a 2 m square 1.999 m above the point):
    // four quadrants of (1 / 2 pi)(X / sqrt(1 + X^2) atan(X / sqrt(1 + X^2)) * 2), X = 1 / 1.999.
    let x = 1.0 / 1.999f64;
    let r = (1.0 + x * x).sqrt();
    let form_factor = 4.0 * (2.0 * x / r * (x / r).atan()) / (2.0 * std::f64::consts::PI);
    let want = 0.282095 * form_factor;
    assert!(
        (f64::from(t.vertex(0)[0]) - want).abs() < 0.003,
        "{} vs {want}",
        t.vertex(0)[0]
    );
}

#[test]
fn the_cache_stores_hits_and_recovers_from_corruption() {
    let dir = std::env::temp_dir().join(format!("mrdome-sh-cache-test-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let cache = TransferCache::new(&dir);
    let (mesh, params) = (
        plane(),
        TransferParams {
            samples: 64,
            ..TransferParams::default()
        },
    );
    let fresh = Transfer::compute(&mesh, &params).expect("compute");
    let (t, outcome) = cache.load_or_compute(&mesh, &params).expect("first");
    assert_eq!((t.clone(), outcome), (fresh.clone(), CacheOutcome::Stored));
    let (t, outcome) = cache.load_or_compute(&mesh, &params).expect("second");
    assert_eq!((t, outcome), (fresh.clone(), CacheOutcome::Hit));

    let path = cache.path_for(&mesh, &params);
    let good = std::fs::read(&path).expect("cached file");
    let mut flipped = good.clone();
    flipped[70] ^= 1;
    let damages: [(&str, Vec<u8>); 4] = [
        ("garbage", b"not a cache file at all".to_vec()),
        ("truncated", good[..good.len() - 5].to_vec()),
        ("a flipped bit", flipped),
        (
            "another version",
            [&good[..8], &2u32.to_le_bytes()[..], &good[12..]].concat(),
        ),
    ];
    for (what, bytes) in damages {
        std::fs::write(&path, bytes).expect("damage");
        let (t, outcome) = cache.load_or_compute(&mesh, &params).expect("recovers");
        assert_eq!(t, fresh, "{what}");
        assert!(
            matches!(outcome, CacheOutcome::Replaced(_)),
            "{what}: {outcome:?}"
        );
        assert_eq!(std::fs::read(&path).expect("rewritten"), good, "{what}");
    }
    // Other parameters or another mesh are other files.
    let other = TransferParams {
        samples: 16,
        ..params
    };
    assert_ne!(cache.path_for(&mesh, &other), path);
    assert_ne!(cache::key(&mesh, &other), cache::key(&mesh, &params));
    std::fs::remove_dir_all(&dir).ok();

    // A cache that cannot be written still gives the transfer.
    let blocked = TransferCache::new(bunny_path().join("not-a-dir"));
    let (t, outcome) = blocked.load_or_compute(&mesh, &params).expect("computes");
    assert_eq!(t, fresh);
    assert!(matches!(outcome, CacheOutcome::NotStored(_)), "{outcome:?}");
}

#[test]
fn bad_meshes_and_parameters_are_refused() {
    assert!(TransferMesh::new(vec![[0.0; 3]; 3], vec![[0.0; 3]; 2], vec![0, 1, 2]).is_err());
    assert!(TransferMesh::new(vec![[0.0; 3]; 3], vec![[0.0; 3]; 3], vec![0, 1, 3]).is_err());
    assert!(TransferMesh::new(vec![[f32::NAN; 3]; 3], vec![[0.0; 3]; 3], vec![0, 1, 2]).is_err());
    assert!(
        Transfer::compute(
            &plane(),
            &TransferParams {
                samples: 0,
                ..TransferParams::default()
            }
        )
        .is_err()
    );
    assert!(
        Transfer::compute(
            &plane(),
            &TransferParams {
                order: 5,
                ..TransferParams::default()
            }
        )
        .is_err()
    );
    assert_eq!(
        TransferParams {
            samples: 10,
            ..TransferParams::default()
        }
        .sample_count(),
        16
    );
    assert_eq!(
        TransferParams {
            samples: 1,
            ..TransferParams::default()
        }
        .sample_count(),
        1
    );
}
