//! Analytic closed meshes: boxes and spheres (test stand-ins for hands and objects, and the
//! start of procedural objects).

use crate::Mesh;

/// The axis-aligned box [lo, hi], 8 vertices, 12 outward triangles, metres.
pub fn cuboid(lo: [f32; 3], hi: [f32; 3]) -> Mesh {
    let vertices = (0..8)
        .map(|i| [0, 1, 2].map(|k| if (i >> k) & 1 == 1 { hi[k] } else { lo[k] }))
        .collect();
    let quads = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    let triangles = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    Mesh { vertices, triangles }
}

/// A UV sphere of `radius` about `centre` with `rings` latitude bands and `segments` longitude
/// bands (poles are vertices), outward triangles, metres.
pub fn uv_sphere(centre: [f32; 3], radius: f32, rings: usize, segments: usize) -> Mesh {
    let mut vertices = vec![[centre[0], centre[1], centre[2] + radius]];
    for r in 1..rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..segments {
            let phi = 2.0 * std::f32::consts::PI * s as f32 / segments as f32;
            vertices.push([
                centre[0] + radius * theta.sin() * phi.cos(),
                centre[1] + radius * theta.sin() * phi.sin(),
                centre[2] + radius * theta.cos(),
            ]);
        }
    }
    vertices.push([centre[0], centre[1], centre[2] - radius]);
    let south = (vertices.len() - 1) as u32;
    let at = |r: usize, s: usize| (1 + (r - 1) * segments + s % segments) as u32;
    let mut triangles = Vec::new();
    for s in 0..segments {
        triangles.push([0, at(1, s), at(1, s + 1)]);
        triangles.push([south, at(rings - 1, s + 1), at(rings - 1, s)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            triangles.push([at(r, s), at(r + 1, s), at(r + 1, s + 1)]);
            triangles.push([at(r, s), at(r + 1, s + 1), at(r, s + 1)]);
        }
    }
    Mesh { vertices, triangles }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topology::edge_report;

    #[test]
    fn shapes_are_closed_and_have_their_volumes() {
        let b = cuboid([0.0, 0.0, 0.0], [0.02, 0.03, 0.04]);
        assert!(edge_report(&b).is_watertight());
        assert!((b.signed_volume() - 0.02 * 0.03 * 0.04).abs() < 1e-9);
        let s = uv_sphere([0.1, 0.0, 0.0], 0.05, 48, 96);
        assert!(edge_report(&s).is_watertight(), "{:?}", edge_report(&s));
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.05f64.powi(3);
        assert!(
            (s.signed_volume() / exact - 1.0).abs() < 0.01,
            "{}",
            s.signed_volume() / exact
        );
    }
}
