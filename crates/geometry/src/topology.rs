//! Edge topology: boundary and non-manifold edges, orientation, watertightness.

use std::collections::HashMap;

use crate::Mesh;

/// Counts describing how a mesh's triangles share edges.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EdgeReport {
    /// Distinct undirected edges.
    pub edges: usize,
    /// Edges used by exactly one triangle (holes, such as MANO's open wrist).
    pub boundary_edges: usize,
    /// Edges used by three or more triangles.
    pub nonmanifold_edges: usize,
    /// Edges used twice in the same direction: the two triangles disagree on orientation.
    pub misoriented_edges: usize,
    /// Triangles with a repeated vertex index.
    pub degenerate_triangles: usize,
}

impl EdgeReport {
    /// Closed, consistently oriented 2-manifold: every edge shared by exactly two triangles
    /// traversing it in opposite directions.
    pub fn is_watertight(&self) -> bool {
        self.boundary_edges == 0
            && self.nonmanifold_edges == 0
            && self.misoriented_edges == 0
            && self.degenerate_triangles == 0
    }
}

/// Analyses the edges of `mesh`.
pub fn edge_report(mesh: &Mesh) -> EdgeReport {
    // Undirected edge -> (uses, uses in the (lo -> hi) direction).
    let mut uses: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
    let mut degenerate_triangles = 0;
    for t in &mesh.triangles {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            degenerate_triangles += 1;
            continue;
        }
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let e = uses.entry((a.min(b), a.max(b))).or_default();
            e.0 += 1;
            if a < b {
                e.1 += 1;
            }
        }
    }
    let mut report = EdgeReport {
        edges: uses.len(),
        boundary_edges: 0,
        nonmanifold_edges: 0,
        misoriented_edges: 0,
        degenerate_triangles,
    };
    for &(n, forward) in uses.values() {
        match n {
            1 => report.boundary_edges += 1,
            2 if forward != 1 => report.misoriented_edges += 1,
            2 => {}
            _ => report.nonmanifold_edges += 1,
        }
    }
    report
}

/// Shorthand for `edge_report(mesh).is_watertight()`.
pub fn is_watertight(mesh: &Mesh) -> bool {
    edge_report(mesh).is_watertight()
}

/// The triangles' edges as vertex index pairs (a, b) with a < b: each edge shared by two
/// consistently oriented triangles once. The neighbours along which
/// [`crate::query::MeshQuery::distances_and_insides`] carries its inside test over a mesh's
/// vertices.
pub fn edge_pairs(triangles: &[[u32; 3]]) -> Vec<(usize, usize)> {
    triangles
        .iter()
        .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
        .filter(|&(a, b)| a < b)
        .map(|(a, b)| (a as usize, b as usize))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cube_is_watertight_and_loses_it_when_a_face_goes() {
        let mut cube = crate::io::tests::cube_mesh();
        let r = edge_report(&cube);
        assert!(r.is_watertight(), "{r:?}");
        assert_eq!(r.edges, 18);
        // Euler characteristic of a sphere: V - E + F = 2.
        assert_eq!(
            cube.vertices.len() as i64 - r.edges as i64 + cube.triangles.len() as i64,
            2
        );
        cube.triangles.pop();
        let r = edge_report(&cube);
        assert_eq!(r.boundary_edges, 3);
        assert!(!r.is_watertight());
    }

    #[test]
    fn flipped_triangle_is_misoriented() {
        let mut cube = crate::io::tests::cube_mesh();
        cube.triangles[0].swap(1, 2);
        assert_eq!(edge_report(&cube).misoriented_edges, 3);
    }
}
