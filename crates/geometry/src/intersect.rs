//! Triangle–triangle intersection and a mesh's self-intersections (for checking posed hands).

use std::collections::HashMap;

use crate::Mesh;

type P = [f64; 3];

fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: P, b: P) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: P, b: P) -> P {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Whether two triangles cross, overlapping by more than `tolerance` (metres) along every
/// candidate separating axis (separating-axis theorem: both normals and the nine edge–edge
/// cross products). Triangles that only touch within the tolerance do not count, and neither do
/// coplanar ones (they touch along a plane; no volume passes through).
pub fn triangles_intersect(a: [P; 3], b: [P; 3], tolerance: f64) -> bool {
    let ea = [sub(a[1], a[0]), sub(a[2], a[1]), sub(a[0], a[2])];
    let eb = [sub(b[1], b[0]), sub(b[2], b[1]), sub(b[0], b[2])];
    let (na, nb) = (cross(ea[0], ea[1]), cross(eb[0], eb[1]));
    let mut axes: Vec<P> = vec![na, nb];
    for x in &ea {
        for y in &eb {
            axes.push(cross(*x, *y));
        }
    }
    for axis in axes {
        let len = dot(axis, axis).sqrt();
        if len < 1e-18 {
            continue;
        }
        let proj = |t: &[P; 3]| {
            let v = t.map(|p| dot(p, axis) / len);
            (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]))
        };
        let ((amin, amax), (bmin, bmax)) = (proj(&a), proj(&b));
        if amax <= bmin + tolerance || bmax <= amin + tolerance {
            return false;
        }
    }
    true
}

/// Pairs (i < j) of triangles that share no vertex and intersect by more than `tolerance`
/// metres. A uniform grid over the triangles' bounding boxes keeps it near-linear.
pub fn self_intersections(mesh: &Mesh, tolerance: f64) -> Vec<(usize, usize)> {
    let tris: Vec<[P; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| mesh.vertices[i as usize].map(f64::from)))
        .collect();
    let bounds: Vec<(P, P)> = tris
        .iter()
        .map(|t| {
            let lo = [0, 1, 2].map(|k| t[0][k].min(t[1][k]).min(t[2][k]));
            let hi = [0, 1, 2].map(|k| t[0][k].max(t[1][k]).max(t[2][k]));
            (lo, hi)
        })
        .collect();
    let mean_size = bounds
        .iter()
        .map(|(lo, hi)| (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max))
        .sum::<f64>()
        / bounds.len().max(1) as f64;
    let cell = (2.0 * mean_size).max(1e-9);
    let key = |p: f64| (p / cell).floor() as i64;
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (i, (lo, hi)) in bounds.iter().enumerate() {
        for x in key(lo[0])..=key(hi[0]) {
            for y in key(lo[1])..=key(hi[1]) {
                for z in key(lo[2])..=key(hi[2]) {
                    grid.entry([x, y, z]).or_default().push(i);
                }
            }
        }
    }
    let mut pairs = std::collections::BTreeSet::new();
    for cell_tris in grid.values() {
        for (n, &i) in cell_tris.iter().enumerate() {
            for &j in &cell_tris[n + 1..] {
                let (i, j) = (i.min(j), i.max(j));
                let (ti, tj) = (mesh.triangles[i], mesh.triangles[j]);
                if ti.iter().any(|v| tj.contains(v)) || pairs.contains(&(i, j)) {
                    continue;
                }
                let (a, b) = (&bounds[i], &bounds[j]);
                if (0..3).any(|k| a.1[k] < b.0[k] || b.1[k] < a.0[k]) {
                    continue;
                }
                if triangles_intersect(tris[i], tris[j], tolerance) {
                    pairs.insert((i, j));
                }
            }
        }
    }
    pairs.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_triangles_intersect_and_separated_ones_do_not() {
        let a = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        // Pierces a's plane inside a.
        let b = [[0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.3, 0.25, 0.5]];
        assert!(triangles_intersect(a, b, 0.0));
        // Same, moved beyond a's hypotenuse.
        let c = b.map(|p| [p[0] + 0.7, p[1] + 0.7, p[2]]);
        assert!(!triangles_intersect(a, c, 0.0));
        // Parallel, 1 mm above.
        let d = a.map(|p| [p[0], p[1], 0.001]);
        assert!(!triangles_intersect(a, d, 0.0));
        // Coplanar and overlapping: touching, not crossing.
        let e = a.map(|p| [p[0] + 0.2, p[1] + 0.2, 0.0]);
        assert!(!triangles_intersect(a, e, 0.0));
        // Within the tolerance: b pierces a by 0.5 along z but sits 0.05 from a's edge x = 0.
        let f = [[0.05, 0.2, -0.5], [0.05, 0.2, 0.5], [-0.5, 0.2, 0.5]];
        assert!(triangles_intersect(a, f, 0.0));
        assert!(!triangles_intersect(a, f, 0.1));
    }

    #[test]
    fn a_closed_cube_has_none_and_two_interpenetrating_cubes_do() {
        let cube = crate::io::tests::cube_mesh();
        assert!(self_intersections(&cube, 0.0).is_empty());
        let mut two = cube.clone();
        let n = two.vertices.len() as u32;
        two.vertices
            .extend(cube.vertices.iter().map(|v| [v[0] + 0.5, v[1] + 0.5, v[2] + 0.5]));
        two.triangles.extend(cube.triangles.iter().map(|t| t.map(|i| i + n)));
        assert!(!self_intersections(&two, 0.0).is_empty());
    }
}
