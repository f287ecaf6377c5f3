//! Closest points, inside tests and signed distances to a mesh.
//!
//! Closed, consistently oriented meshes use parry3d's exact queries (a BVH over the triangles,
//! pseudo-normals for the inside test). Open or non-manifold meshes — real object meshes often
//! are (see the bundled objects' manifest) — keep parry for closest points and use the
//! generalised winding number ([`crate::winding`]) for inside, which stays right with holes.

use parry3d::math::Vector;
use parry3d::query::PointQuery;
use parry3d::shape::{TriMesh, TriMeshFlags};

use crate::{topology, winding, GeometryError, Mesh};

/// How [`MeshQuery::is_inside`] decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InsideTest {
    /// parry3d's exact test (closed, oriented meshes).
    Exact,
    /// Generalised winding number ≥ ½ (open or multi-part meshes).
    WindingNumber,
}

/// A mesh prepared for point queries, metres.
pub struct MeshQuery {
    trimesh: TriMesh,
    mesh: Mesh,
    /// The winding-number tree of an open mesh; `None` when the exact test applies.
    winding: Option<winding::WindingTree>,
}

impl MeshQuery {
    /// Builds the acceleration structure; chooses the inside test by watertightness.
    pub fn new(mesh: &Mesh) -> Result<Self, GeometryError> {
        let closed = topology::edge_report(mesh).is_watertight();
        let verts: Vec<Vector> = mesh.vertices.iter().map(|v| Vector::new(v[0], v[1], v[2])).collect();
        let flags = if closed {
            TriMeshFlags::ORIENTED | TriMeshFlags::HALF_EDGE_TOPOLOGY
        } else {
            TriMeshFlags::empty()
        };
        let trimesh =
            TriMesh::with_flags(verts, mesh.triangles.clone(), flags).map_err(|e| GeometryError::Invalid {
                file: None,
                reason: format!("cannot build a triangle BVH: {e:?}"),
            })?;
        Ok(MeshQuery {
            trimesh,
            mesh: mesh.clone(),
            winding: (!closed).then(|| winding::WindingTree::new(mesh)),
        })
    }

    /// Which inside test this mesh uses.
    pub fn inside_test(&self) -> InsideTest {
        match self.winding {
            None => InsideTest::Exact,
            Some(_) => InsideTest::WindingNumber,
        }
    }

    /// The closest point on the surface to `p` and its distance, metres.
    pub fn closest_point(&self, p: [f32; 3]) -> ([f32; 3], f32) {
        let q = Vector::new(p[0], p[1], p[2]);
        let proj = self.trimesh.project_local_point(q, false);
        let c = [proj.point.x, proj.point.y, proj.point.z];
        (c, (proj.point - q).length())
    }

    /// Whether `p` is inside the mesh.
    pub fn is_inside(&self, p: [f32; 3]) -> bool {
        match &self.winding {
            None => {
                self.trimesh
                    .project_local_point(Vector::new(p[0], p[1], p[2]), false)
                    .is_inside
            }
            Some(tree) => tree.is_inside(p),
        }
    }

    /// Distance to the surface (metres) and whether `p` is inside, from one projection when the
    /// inside test is exact.
    pub fn distance_and_inside(&self, p: [f32; 3]) -> (f32, bool) {
        let q = Vector::new(p[0], p[1], p[2]);
        let proj = self.trimesh.project_local_point(q, false);
        let inside = match &self.winding {
            None => proj.is_inside,
            Some(tree) => tree.is_inside(p),
        };
        ((proj.point - q).length(), inside)
    }

    /// Signed distance to the surface, metres: negative inside.
    pub fn signed_distance(&self, p: [f32; 3]) -> f32 {
        match self.distance_and_inside(p) {
            (d, true) => -d,
            (d, false) => d,
        }
    }

    /// The mesh queried.
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn exact_and_winding_inside_tests_agree_on_a_closed_mesh() {
        let cube = crate::io::tests::cube_mesh();
        let q = MeshQuery::new(&cube).unwrap();
        assert_eq!(q.inside_test(), InsideTest::Exact);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..500 {
            let p: [f32; 3] = [
                rng.random_range(-0.5..1.5),
                rng.random_range(-0.5..1.5),
                rng.random_range(-0.5..1.5),
            ];
            let expected = p.iter().all(|&c| (0.0..=1.0).contains(&c));
            assert_eq!(q.is_inside(p), expected, "{p:?}");
            assert_eq!(winding::is_inside(&cube, p), expected, "{p:?}");
        }
    }

    #[test]
    fn signed_distance_to_a_cube_is_the_closed_form() {
        let q = MeshQuery::new(&crate::io::tests::cube_mesh()).unwrap();
        assert!((q.signed_distance([0.5, 0.5, 1.3]) - 0.3).abs() < 1e-6);
        assert!((q.signed_distance([0.5, 0.2, 0.5]) + 0.2).abs() < 1e-6);
        // Outside a corner: the Euclidean distance to it.
        assert!((q.signed_distance([1.3, 1.4, 1.0]) - 0.5).abs() < 1e-6);
        let (c, _) = q.closest_point([0.5, 0.5, 1.3]);
        assert!((c[2] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn open_meshes_fall_back_to_the_winding_number() {
        let mut open = crate::io::tests::cube_mesh();
        open.triangles.truncate(10);
        let q = MeshQuery::new(&open).unwrap();
        assert_eq!(q.inside_test(), InsideTest::WindingNumber);
        assert!(q.is_inside([0.5, 0.5, 0.5]));
        assert!(!q.is_inside([0.5, 0.5, 1.5]));
    }
}
