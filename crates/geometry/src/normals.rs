//! Face and vertex normals.

use crate::winding::WindingTree;
use crate::Mesh;

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if n > 0.0 {
        [a[0] / n, a[1] / n, a[2] / n]
    } else {
        [0.0; 3]
    }
}

/// Unnormalised face normals, [F, 3]: the cross product of two edges, whose length is twice
/// the triangle's area (so sums of them are area-weighted).
pub fn face_area_normals(mesh: &Mesh) -> Vec<[f32; 3]> {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            cross(sub(b, a), sub(c, a))
        })
        .collect()
}

/// Unit face normals, [F, 3] (zero for degenerate triangles).
pub fn face_normals(mesh: &Mesh) -> Vec<[f32; 3]> {
    face_area_normals(mesh).into_iter().map(normalize).collect()
}

/// Unit vertex normals, [V, 3]: the area-weighted mean of the adjacent face normals (zero for
/// isolated vertices). This is the normal of the interior test (docs/method.md "Contact quantities").
pub fn vertex_normals(mesh: &Mesh) -> Vec<[f32; 3]> {
    let mut acc = vec![[0.0f32; 3]; mesh.vertices.len()];
    for (t, n) in mesh.triangles.iter().zip(face_area_normals(mesh)) {
        for &i in t {
            for k in 0..3 {
                acc[i as usize][k] += n[k];
            }
        }
    }
    acc.into_iter().map(normalize).collect()
}

/// Outward unit normals at surface points `points` of `mesh`, each lying on triangle
/// `triangles[i]` (as [`crate::sampling::sample_surface`] or
/// [`crate::query::closest_triangles`] give them): the triangle's normal, turned towards where
/// the mesh's winding number is smaller in magnitude (the inside of a mesh whose triangles all
/// face inward winds −1). That is outward for closed meshes whichever way round their
/// triangles are, and for open or multi-part ones as far as they have an outside.
pub fn outward_normals(mesh: &Mesh, points: &[[f32; 3]], triangles: &[u32]) -> Vec<[f32; 3]> {
    let faces = face_normals(mesh);
    let tree = WindingTree::new(mesh);
    // Far enough from the surface for the winding number to have changed, 0.1 mm.
    let step = 1e-4f32;
    points
        .iter()
        .zip(triangles)
        .map(|(p, &t)| {
            let n = faces[t as usize];
            let at = |sign: f32| tree.winding_number([0, 1, 2].map(|k| p[k] + sign * step * n[k])).abs();
            if at(1.0) > at(-1.0) {
                n.map(|c| -c)
            } else {
                n
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cube_vertex_normals_point_along_the_diagonals() {
        let cube = crate::io::tests::cube_mesh();
        let c = [0.5f32; 3];
        for (v, n) in cube.vertices.iter().zip(vertex_normals(&cube)) {
            let d = normalize(sub(*v, c));
            // Each corner touches faces of all three axes, equal area per axis when the two
            // triangles of a face are split evenly; at minimum the normal points outward.
            let dot = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
            assert!(dot > 0.5, "vertex {v:?} normal {n:?}");
        }
    }

    #[test]
    fn face_normal_of_ccw_triangle_is_plus_z() {
        let m = Mesh::new(vec![[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]], vec![[0, 1, 2]]).unwrap();
        assert_eq!(face_normals(&m)[0], [0.0, 0.0, 1.0]);
        assert_eq!(face_area_normals(&m)[0], [0.0, 0.0, 4.0]);
    }
}
