//! Inside tests by the generalised winding number (Jacobson et al. 2013): the sum of the solid
//! angles of the triangles seen from a point, over 4π. It is 1 inside and 0 outside a closed,
//! outward-oriented mesh, and degrades gracefully on open or multi-part meshes (real object
//! meshes are often both), where thresholding at ½ still separates inside from outside.

use crate::Mesh;

/// Winding number of `mesh` around `p`.
pub fn winding_number(mesh: &Mesh, p: [f32; 3]) -> f64 {
    let p = p.map(f64::from);
    let mut total = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| {
            let v = mesh.vertices[i as usize];
            [v[0] as f64 - p[0], v[1] as f64 - p[1], v[2] as f64 - p[2]]
        });
        let (la, lb, lc) = (norm(a), norm(b), norm(c));
        // Van Oosterom–Strackee: tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a| + (c·a)|b|).
        let num = dot(a, cross(b, c));
        let den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
        total += 2.0 * num.atan2(den);
    }
    total / (4.0 * std::f64::consts::PI)
}

/// Whether `p` is inside `mesh` by winding number (≥ ½).
pub fn is_inside(mesh: &Mesh, p: [f32; 3]) -> bool {
    winding_number(mesh, p) >= 0.5
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_inside_zero_outside_a_closed_cube() {
        let cube = crate::io::tests::cube_mesh();
        assert!((winding_number(&cube, [0.5, 0.5, 0.5]) - 1.0).abs() < 1e-12);
        assert!((winding_number(&cube, [0.1, 0.9, 0.2]) - 1.0).abs() < 1e-12);
        assert!(winding_number(&cube, [1.5, 0.5, 0.5]).abs() < 1e-12);
        assert!(winding_number(&cube, [-3.0, 2.0, 7.0]).abs() < 1e-12);
    }

    #[test]
    fn stays_right_on_a_cube_with_a_missing_face() {
        let mut open = crate::io::tests::cube_mesh();
        open.triangles.truncate(10); // drop the x = 1 face
                                     // The centre sees the hole under a sixth of the sphere: 5/6.
        assert!((winding_number(&open, [0.5, 0.5, 0.5]) - 5.0 / 6.0).abs() < 1e-9);
        assert!(is_inside(&open, [0.5, 0.5, 0.5]));
        assert!(is_inside(&open, [0.2, 0.5, 0.5]));
        assert!(!is_inside(&open, [1.3, 0.5, 0.5]));
        assert!(!is_inside(&open, [0.5, 0.5, -0.2]));
    }
}
