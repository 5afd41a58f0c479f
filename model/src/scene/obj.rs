//! Reading OBJ meshes with tobj: every object of a file merged into one triangle list, with
//! per-vertex normals (the file's, or computed).

use std::path::Path;

use glam::DVec3;

use super::Vertex;

/// Reads an OBJ file into one triangle list (all its objects merged), with normals.
pub(super) fn load(path: &Path) -> Result<(Vec<Vertex>, Vec<u32>), String> {
    let bytes = std::fs::read(path).map_err(|err| err.to_string())?;
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    // Materials come from the scene file, so `mtllib` lines are not followed.
    let no_materials = |_: &Path| Ok((Vec::new(), Default::default()));
    let (models, _) = tobj::load_obj_buf(&mut bytes.as_slice(), &options, no_materials)
        .map_err(|err| err.to_string())?;
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    for model in &models {
        let mesh = &model.mesh;
        let count = mesh.positions.len() / 3;
        let base = u32::try_from(vertices.len()).map_err(|_| "too many vertices")?;
        if mesh.indices.len() % 3 != 0 || mesh.indices.iter().any(|i| *i as usize >= count) {
            return Err(format!(
                "object {:?} has a malformed triangle list",
                model.name
            ));
        }
        let normals = if mesh.normals.len() == mesh.positions.len() {
            mesh.normals
                .chunks_exact(3)
                .map(|n| [n[0], n[1], n[2]])
                .collect()
        } else {
            area_weighted_normals(&mesh.positions, &mesh.indices)
        };
        for (p, normal) in mesh.positions.chunks_exact(3).zip(normals) {
            vertices.push(Vertex {
                position: [p[0], p[1], p[2]],
                normal,
            });
        }
        indices.extend(mesh.indices.iter().map(|i| base + i));
    }
    u32::try_from(vertices.len()).map_err(|_| "too many vertices")?;
    if indices.is_empty() {
        return Err("has no triangles".into());
    }
    if vertices
        .iter()
        .any(|v| !v.position.iter().chain(&v.normal).all(|c| c.is_finite()))
    {
        return Err("has a non-finite vertex position or normal".into());
    }
    Ok((vertices, indices))
}

/// Vertex normals as the area-weighted sum of adjacent face normals (f64); zero where a vertex
/// touches only degenerate triangles (the shader then lights it with ambient only).
fn area_weighted_normals(positions: &[f32], indices: &[u32]) -> Vec<[f32; 3]> {
    let p = |i: u32| {
        DVec3::new(
            positions[3 * i as usize].into(),
            positions[3 * i as usize + 1].into(),
            positions[3 * i as usize + 2].into(),
        )
    };
    let mut sums = vec![DVec3::ZERO; positions.len() / 3];
    for tri in indices.chunks_exact(3) {
        // The cross product's length is twice the triangle's area: the weighting comes free.
        let n = (p(tri[1]) - p(tri[0])).cross(p(tri[2]) - p(tri[0]));
        for &i in tri {
            sums[i as usize] += n;
        }
    }
    sums.iter()
        .map(|n| n.normalize_or_zero().as_vec3().to_array())
        .collect()
}
