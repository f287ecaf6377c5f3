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
use parry3d::query::{PointQuery, PointQueryWithLocation};
use parry3d::shape::{TriMesh, TriMeshFlags};

use crate::open_edges::OpenEdges;
use crate::winding::{cross, dot, norm, sub};
use crate::{topology, winding, GeometryError, Mesh};

/// A winding number and a bound on its error, (value, bound): the exact number lies within
/// `bound` of `value`.
pub type Winding = (f64, f64);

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
    /// Edges whose uses in the two directions do not cancel (end points, |forward − backward|):
    /// the boundary through which the winding number changes away from the surface. With none
    /// the winding number is an integer.
    open_edges: OpenEdges,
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
            open_edges: if closed {
                OpenEdges::default()
            } else {
                OpenEdges::new(mesh)
            },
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

    /// The winding numbers of points joined by `pairs` (a lattice's neighbours, a mesh's edges),
    /// each as (value, bound) with the exact number within the bound and the interval clear of
    /// ½, so that `value ≥ ½` is the exact inside test; `None` when the test is the
    /// pseudo-normal one. Along a segment the number changes by one per signed crossing of the
    /// surface and elsewhere only through open edges (see [`MeshQuery::inside_near`]), so it is
    /// carried from point to point; where the carried interval reaches ½, or a segment grazes
    /// an edge, the point gets an estimate of its own. On a closed mesh the numbers are exact
    /// integers (bound 0).
    pub fn windings_along(&self, points: &[[f32; 3]], pairs: &[(usize, usize)]) -> Option<Vec<Winding>> {
        self.windings_along_from(points, pairs, &[])
    }

    /// [`MeshQuery::windings_along`], each point first carried from where it was before:
    /// `previous[i]` is point i's earlier position and its (value, bound) there (an iterate of
    /// an optimisation moves each point far less than a pair's length, so the carry is short
    /// and cheap). Points that cannot be carried so are reached along the pairs as before.
    /// `previous` is empty (no earlier positions) or one entry per point.
    pub fn windings_along_from(
        &self,
        points: &[[f32; 3]],
        pairs: &[(usize, usize)],
        previous: &[([f32; 3], Winding)],
    ) -> Option<Vec<Winding>> {
        let tree = self.winding.as_ref()?;
        let integer = self.open_edges.is_empty();
        let own = |p: [f32; 3]| {
            if integer {
                (tree.closed_winding(p) as f64, 0.0)
            } else {
                tree.settled(p)
            }
        };
        let mut next: Vec<Vec<usize>> = vec![Vec::new(); points.len()];
        for &(a, b) in pairs {
            next[a].push(b);
            next[b].push(a);
        }
        let mut winding: Vec<Option<Winding>> = vec![None; points.len()];
        let mut queue = std::collections::VecDeque::new();
        if previous.len() == points.len() {
            for (i, &(from, at)) in previous.iter().enumerate() {
                winding[i] = self.winding_carried(from, at, points[i]);
                if winding[i].is_some() {
                    queue.push_back(i);
                }
            }
        }
        // Breadth first from what is known; a point no known one reaches gets its own estimate.
        let spread = |winding: &mut [Option<Winding>], queue: &mut std::collections::VecDeque<usize>| {
            while let Some(i) = queue.pop_front() {
                let at = winding[i].expect("set before queued");
                for &j in &next[i] {
                    if winding[j].is_none() {
                        let carried = self.winding_carried(points[i], at, points[j]);
                        winding[j] = Some(carried.unwrap_or_else(|| own(points[j])));
                        queue.push_back(j);
                    }
                }
            }
        };
        spread(&mut winding, &mut queue);
        for start in 0..points.len() {
            if winding[start].is_some() {
                continue;
            }
            winding[start] = Some(own(points[start]));
            queue.push_back(start);
            spread(&mut winding, &mut queue);
        }
        Some(winding.into_iter().map(|w| w.expect("every point reached")).collect())
    }

    /// The winding number at `to` carried from (value, bound) at `from`, its interval clear of
    /// ½: `None` when the crossings cannot be counted, or the open edges' drift along the
    /// segment could carry the interval to ½.
    fn winding_carried(&self, from: [f32; 3], at_from: Winding, to: [f32; 3]) -> Option<Winding> {
        self.winding.as_ref()?;
        let w = at_from.0 - self.segment_crossings(from, to)? as f64;
        let budget = (w - 0.5).abs() - at_from.1 - 1e-9;
        if budget <= 0.0 {
            return None;
        }
        let drift = self.open_edges.drift(from.map(f64::from), to.map(f64::from), budget)?;
        Some((w, at_from.1 + drift))
    }

    /// The winding number around `p` and a bound on its error ([`winding::WindingTree::estimate`]),
    /// when the winding number is the inside test.
    pub fn winding_estimate(&self, p: [f32; 3]) -> Option<Winding> {
        self.winding.as_ref().map(|t| t.estimate(p))
    }

    /// Whether `to` is inside, from the winding number at a nearby point `from` known to within
    /// a bound (`at_from` = (value, bound)): the value changes by one per signed crossing of the
    /// segment between them, and elsewhere only through the mesh's open edges, whose pull is
    /// bounded by the Biot–Savart line integral (|∇w| ≤ Σ len_e / (4π dist_e²) over them). When
    /// the interval that leaves cannot settle ½, or the crossings cannot be counted, or the
    /// test is the pseudo-normal one, `to` is tested on its own. On a closed mesh with an exact
    /// integer at `from` this is exact and costs one segment query.
    pub fn inside_near(&self, from: [f32; 3], at_from: Winding, to: [f32; 3]) -> bool {
        match self.winding_carried(from, at_from, to) {
            Some((w, _)) => w >= 0.5,
            None => self.is_inside(to),
        }
    }

    /// Signed crossings of the segment a → b with the surface: +1 for each face it leaves
    /// through its front (the side its counter-clockwise normal points to), −1 for each it
    /// enters. `None` when the segment passes within a relative 1e-7 of a triangle's edge, starts
    /// or ends on the surface, or lies almost in a triangle's plane: counts there depend on
    /// rounding.
    pub fn segment_crossings(&self, a: [f32; 3], b: [f32; 3]) -> Option<i64> {
        let lo = Vector::new(a[0].min(b[0]), a[1].min(b[1]), a[2].min(b[2]));
        let hi = Vector::new(a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2]));
        let pad = Vector::splat(1e-6);
        let aabb = parry3d::bounding_volume::Aabb::new(lo - pad, hi + pad);
        let o = a.map(f64::from);
        let d = [0, 1, 2].map(|k| b[k] as f64 - o[k]);
        let mut count = 0;
        for t in self.trimesh.bvh().intersect_aabb(&aabb) {
            let tri = self.trimesh.triangle(t);
            let [p0, p1, p2] = [tri.a, tri.b, tri.c].map(|v| [v.x as f64, v.y as f64, v.z as f64]);
            let (e1, e2) = (sub(p1, p0), sub(p2, p0));
            let h = cross(d, e2);
            let det = dot(e1, h);
            let scale = norm(e1) * norm(e2) * norm(d);
            const EPS: f64 = 1e-7;
            if det.abs() <= EPS * scale {
                // Nearly parallel: a crossing cannot be told from a graze.
                let s = sub(o, p0);
                let n = cross(e1, e2);
                let (da, db) = (dot(s, n), dot(sub([b[0], b[1], b[2]].map(f64::from), p0), n));
                if da * db <= 0.0 {
                    return None;
                }
                continue;
            }
            let s = sub(o, p0);
            let (u, q) = (dot(s, h) / det, cross(s, e1));
            let v = dot(d, q) / det;
            let tt = dot(e2, q) / det;
            let outside = u < -EPS || v < -EPS || u + v > 1.0 + EPS || !(-EPS..=1.0 + EPS).contains(&tt);
            if outside {
                continue;
            }
            let clear = u > EPS && v > EPS && u + v < 1.0 - EPS && tt > EPS && tt < 1.0 - EPS;
            if !clear {
                return None;
            }
            count += if dot(cross(e1, e2), d) > 0.0 { 1 } else { -1 };
        }
        Some(count)
    }

    /// Whether the surface may pass through the axis-aligned box of centre `c` and half-edge
    /// `half` (metres): some triangle's bounding box meets it. `false` proves the box free of
    /// the surface.
    pub fn may_cross_box(&self, c: [f32; 3], half: f32) -> bool {
        let c = Vector::new(c[0], c[1], c[2]);
        let aabb = parry3d::bounding_volume::Aabb::from_half_extents(c, Vector::splat(half * (1.0 + 1e-4)));
        let hit = self.trimesh.bvh().intersect_aabb(&aabb).next().is_some();
        hit
    }

    /// [`MeshQuery::distance_and_inside`] of many points joined by `pairs` (neighbours on a
    /// lattice or a mesh): with the winding-number test, the inside tests are carried along the
    /// pairs ([`MeshQuery::windings_along`]) instead of made one by one.
    pub fn distances_and_insides(&self, points: &[[f32; 3]], pairs: &[(usize, usize)]) -> Vec<(f32, bool)> {
        match self.windings_along(points, pairs) {
            Some(w) => points
                .iter()
                .zip(w)
                .map(|(&p, (w, _))| (self.closest_point(p).1, w >= 0.5))
                .collect(),
            None => points.iter().map(|&p| self.distance_and_inside(p)).collect(),
        }
    }

    /// For each of `points` (metres) inside the mesh its closest surface point, `None` for the
    /// points outside; the inside tests carried along `pairs` as in
    /// [`MeshQuery::distances_and_insides`]. Only the points inside are projected, and on a
    /// closed mesh none outside its bounding box (nothing there is inside).
    pub fn closest_points_inside(&self, points: &[[f32; 3]], pairs: &[(usize, usize)]) -> Vec<Option<[f32; 3]>> {
        self.closest_points_inside_from(points, pairs, &[]).0
    }

    /// [`MeshQuery::closest_points_inside`] with the winding numbers carried from earlier
    /// positions first ([`MeshQuery::windings_along_from`]), and those winding numbers (empty
    /// with the pseudo-normal test), to carry from at the next call.
    pub fn closest_points_inside_from(
        &self,
        points: &[[f32; 3]],
        pairs: &[(usize, usize)],
        previous: &[([f32; 3], Winding)],
    ) -> (Vec<Option<[f32; 3]>>, Vec<Winding>) {
        match self.windings_along_from(points, pairs, previous) {
            Some(w) => (
                points
                    .iter()
                    .zip(&w)
                    .map(|(&p, &(w, _))| (w >= 0.5).then(|| self.closest_point(p).0))
                    .collect(),
                w,
            ),
            None => {
                let bounds = self.trimesh.local_aabb();
                let closest = points
                    .iter()
                    .map(|&p| {
                        let q = Vector::new(p[0], p[1], p[2]);
                        if !bounds.contains_local_point(q) {
                            return None;
                        }
                        let proj = self.trimesh.project_local_point(q, false);
                        proj.is_inside.then_some([proj.point.x, proj.point.y, proj.point.z])
                    })
                    .collect();
                (closest, Vec::new())
            }
        }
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

/// The index of the triangle of `mesh` closest to each of `points` (metres): which face a
/// stored surface point lies on, for its normal.
pub fn closest_triangles(mesh: &Mesh, points: &[[f32; 3]]) -> Result<Vec<u32>, GeometryError> {
    let verts: Vec<Vector> = mesh.vertices.iter().map(|v| Vector::new(v[0], v[1], v[2])).collect();
    let trimesh = TriMesh::new(verts, mesh.triangles.clone()).map_err(|e| GeometryError::Invalid {
        file: None,
        reason: format!("cannot build a triangle BVH: {e:?}"),
    })?;
    Ok(points
        .iter()
        .map(|p| {
            trimesh
                .project_local_point_and_get_location(Vector::new(p[0], p[1], p[2]), false)
                .1
                 .0
        })
        .collect())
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

    /// Points on each face of the unit cube, as given and with every triangle turned inward:
    /// the closest triangle lies in that face's plane, and its outward normal is the face's
    /// axis either way.
    #[test]
    fn closest_triangles_and_outward_normals_on_a_cube_either_way_round() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut points = Vec::new();
        let mut faces = Vec::new();
        for axis in 0..3 {
            for side in [0.0f32, 1.0] {
                for _ in 0..20 {
                    let mut p: [f32; 3] = [0; 3].map(|_| rng.random_range(0.05..0.95));
                    p[axis] = side;
                    points.push(p);
                    let mut n = [0.0f32; 3];
                    n[axis] = 2.0 * side - 1.0;
                    faces.push((axis, side, n));
                }
            }
        }
        for inward in [false, true] {
            let mut cube = crate::io::tests::cube_mesh();
            if inward {
                cube.triangles.iter_mut().for_each(|t| t.swap(1, 2));
            }
            let tris = closest_triangles(&cube, &points).unwrap();
            let normals = crate::normals::outward_normals(&cube, &points, &tris);
            for ((t, n), (axis, side, expected)) in tris.iter().zip(&normals).zip(&faces) {
                let corners = cube.triangles[*t as usize].map(|i| cube.vertices[i as usize][*axis]);
                assert!(
                    corners.iter().all(|c| (c - side).abs() < 1e-6),
                    "triangle {t} off the face"
                );
                assert!(
                    (0..3).all(|k| (n[k] - expected[k]).abs() < 1e-5),
                    "{n:?} vs {expected:?}"
                );
            }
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
    fn segments_count_the_faces_they_cross_with_their_direction() {
        let cube = crate::io::tests::cube_mesh();
        let q = MeshQuery::with_inside_test(&cube, InsideTest::WindingNumber).unwrap();
        // Leaving through the front of x = 1, entering through it, passing through, staying.
        assert_eq!(q.segment_crossings([0.5, 0.4, 0.3], [1.5, 0.4, 0.3]), Some(1));
        assert_eq!(q.segment_crossings([1.5, 0.4, 0.3], [0.5, 0.4, 0.3]), Some(-1));
        assert_eq!(q.segment_crossings([-0.5, 0.4, 0.3], [1.5, 0.45, 0.35]), Some(0));
        assert_eq!(q.segment_crossings([0.2, 0.4, 0.3], [0.8, 0.6, 0.7]), Some(0));
        // Through an edge, or ending on a face: not counted.
        assert_eq!(q.segment_crossings([0.5, 0.5, 0.5], [1.5, 1.5, 0.5]), None);
        assert_eq!(q.segment_crossings([0.5, 0.5, 0.5], [1.0, 0.5, 0.5]), None);
        // Along a lattice through the cube: 1 inside, 0 outside.
        let points: Vec<[f32; 3]> = (0..12).map(|i| [-0.45 + 0.2 * i as f32, 0.3, 0.6]).collect();
        let pairs: Vec<(usize, usize)> = (0..11).map(|i| (i, i + 1)).collect();
        let w = q.windings_along(&points, &pairs).unwrap();
        for (p, w) in points.iter().zip(w) {
            assert_eq!(w, (f64::from(u8::from((0.0..=1.0).contains(&p[0]))), 0.0), "{p:?}");
        }
        // The pseudo-normal test has no winding numbers to share.
        let pn = MeshQuery::new(&cube).unwrap();
        assert!(pn.windings_along(&points, &pairs).is_none());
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
