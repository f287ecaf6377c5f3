//! Closest points, inside tests and signed distances to a mesh.
//!
//! Closest points always come from parry3d's BVH over the triangles. The inside test is parry's
//! pseudo-normal test for closed, consistently oriented meshes that do not cross themselves, and
//! the generalised winding number ([`crate::winding`]) otherwise: for open or non-manifold
//! meshes — real object meshes often are (see the bundled objects' manifest) — chosen
//! automatically, and on request for surfaces that may cross themselves (a posed hand, whose
//! fingers press into each other and whose skin folds inside out at bent joints: there the
//! nearest face's pseudo-normal points the wrong way).

use parry3d::math::Vector;
use parry3d::query::PointQuery;
use parry3d::shape::{TriMesh, TriMeshFlags};

use crate::{topology, winding, GeometryError, Mesh};

/// How [`MeshQuery::is_inside`] decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InsideTest {
    /// parry3d's pseudo-normal test: exact for closed, oriented meshes that do not cross
    /// themselves.
    PseudoNormal,
    /// Generalised winding number ≥ ½: exact for any closed mesh, crossing itself or not, and
    /// the robust choice for open or multi-part meshes.
    WindingNumber,
}

/// A mesh prepared for point queries, metres.
pub struct MeshQuery {
    trimesh: TriMesh,
    mesh: Mesh,
    /// The winding-number tree; `None` when the pseudo-normal test applies.
    winding: Option<winding::WindingTree>,
    /// The winding number is the test and the mesh is closed and oriented.
    closed_winding: bool,
}

impl MeshQuery {
    /// Builds the acceleration structure; chooses the inside test by watertightness.
    pub fn new(mesh: &Mesh) -> Result<Self, GeometryError> {
        let test = if topology::edge_report(mesh).is_watertight() {
            InsideTest::PseudoNormal
        } else {
            InsideTest::WindingNumber
        };
        Self::with_inside_test(mesh, test)
    }

    /// Builds the acceleration structure with the given inside test. `PseudoNormal` on a mesh
    /// that is not closed and oriented gives wrong answers.
    pub fn with_inside_test(mesh: &Mesh, test: InsideTest) -> Result<Self, GeometryError> {
        let closed = test == InsideTest::PseudoNormal;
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
            closed_winding: !closed && topology::edge_report(mesh).is_watertight(),
        })
    }

    /// Which inside test this mesh uses.
    pub fn inside_test(&self) -> InsideTest {
        match self.winding {
            None => InsideTest::PseudoNormal,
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

    /// Inside tests of many points that share answers where that is provable: `distances` are
    /// the points' distances to the surface and `pairs` the pairs worth joining. On a closed
    /// mesh (crossing itself or not) the winding number changes only across the surface, and a
    /// pair closer than the sum of its distances is joined by a segment that never meets it, so
    /// both points get the answer of one test per joined group. Elsewhere (open meshes, where
    /// the winding number also changes through holes, and the cheap pseudo-normal test) every
    /// point is tested.
    pub fn inside_of_groups(
        &self,
        points: &[[f32; 3]],
        distances: &[f32],
        pairs: impl IntoIterator<Item = (usize, usize)>,
    ) -> Vec<bool> {
        if !self.closed_winding {
            return points.iter().map(|&p| self.is_inside(p)).collect();
        }
        let mut parent: Vec<usize> = (0..points.len()).collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        for (a, b) in pairs {
            let gap = (0..3)
                .map(|k| (points[a][k] - points[b][k]).powi(2))
                .sum::<f32>()
                .sqrt();
            // A margin well above f32 rounding of the distances.
            if gap < (distances[a] + distances[b]) * (1.0 - 1e-4) - 1e-7 {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                parent[ra] = rb;
            }
        }
        let mut answer: Vec<Option<bool>> = vec![None; points.len()];
        (0..points.len())
            .map(|i| {
                let r = root(&mut parent, i);
                *answer[r].get_or_insert_with(|| self.is_inside(points[r]))
            })
            .collect()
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
    fn pseudo_normal_and_winding_inside_tests_agree_on_a_closed_mesh() {
        let cube = crate::io::tests::cube_mesh();
        let q = MeshQuery::new(&cube).unwrap();
        assert_eq!(q.inside_test(), InsideTest::PseudoNormal);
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
