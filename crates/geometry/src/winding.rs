//! Inside tests by the generalised winding number (Jacobson et al. 2013): the sum of the solid
//! angles of the triangles seen from a point, over 4π. It is 1 inside and 0 outside a closed,
//! outward-oriented mesh, and degrades gracefully on open or multi-part meshes (real object
//! meshes are often both), where thresholding at ½ still separates inside from outside.
//!
//! Unlike a pseudo-normal or ray-parity test it stays right where a surface crosses itself (a
//! posed hand whose fingers press into each other): there the number is 2, still inside.
//!
//! [`winding_number`] sums every triangle (exact, O(F) per point); [`WindingTree`] gives the same
//! number in O(log F) by the far-field approximation of Barill et al. 2018: a cluster of
//! triangles seen from far away subtends the solid angle of one dipole, its summed area vector at
//! its area-weighted centre. The tree also bounds the error of every approximation it makes, so
//! [`WindingTree::is_inside`] is exact: where the bound does not settle the answer it sums every
//! triangle.

use crate::Mesh;

/// Solid angle of triangle `t` seen from `p`, steradians (positive from the side its
/// counter-clockwise normal points away from).
fn solid_angle(mesh: &Mesh, t: [u32; 3], p: [f64; 3]) -> f64 {
    let [a, b, c] = t.map(|i| {
        let v = mesh.vertices[i as usize];
        [v[0] as f64 - p[0], v[1] as f64 - p[1], v[2] as f64 - p[2]]
    });
    let (la, lb, lc) = (norm(a), norm(b), norm(c));
    // Van Oosterom–Strackee: tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a| + (c·a)|b|).
    let num = dot(a, cross(b, c));
    let den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
    2.0 * num.atan2(den)
}

/// Winding number of `mesh` around `p`, summed over every triangle.
pub fn winding_number(mesh: &Mesh, p: [f32; 3]) -> f64 {
    let p = p.map(f64::from);
    let total: f64 = mesh.triangles.iter().map(|&t| solid_angle(mesh, t, p)).sum();
    total / (4.0 * std::f64::consts::PI)
}

/// Whether `p` is inside `mesh` by winding number (≥ ½).
pub fn is_inside(mesh: &Mesh, p: [f32; 3]) -> bool {
    winding_number(mesh, p) >= 0.5
}

/// Triangles per leaf of [`WindingTree`].
const LEAF_SIZE: usize = 8;

/// A cluster is approximated when its error bound (see [`Node::error_bound`]) is at most the
/// tolerance, in winding-number units. [`WindingTree::is_inside`] tries the first, looser one and
/// refines only when the summed bound leaves the answer open; [`WindingTree::estimate`] uses the
/// last. Smaller opens more clusters.
const NODE_TOLERANCES: [f64; 2] = [0.02, 0.002];

struct Node {
    /// Area-weighted centroid of the cluster's triangles.
    centre: [f64; 3],
    /// Σ area · unit normal over the cluster.
    area_vector: [f64; 3],
    /// Σ area over the cluster.
    area: f64,
    /// Largest distance from `centre` to a vertex of the cluster.
    radius: f64,
    /// A range of `WindingTree::order` (a leaf) or the two children.
    content: Content,
}

impl Node {
    /// Bound on |exact − dipole| of this cluster's winding number seen from a point at distance
    /// `d` from its centre (`d` > radius R). Each triangle's solid angle is ∫ n·(x − p)/|x − p|³ dA;
    /// the dipole evaluates the integrand at the centre instead of at x, |x − centre| ≤ R, and
    /// the integrand's gradient is at most 2/|y − p|³ ≤ 2/(d − R)³ on the ball, so the error is
    /// at most 2·area·R/(d − R)³ steradians, over 4π.
    fn error_bound(&self, d: f64) -> f64 {
        let gap = d - self.radius;
        if gap <= 0.0 {
            return f64::INFINITY;
        }
        self.area * self.radius / (2.0 * std::f64::consts::PI * gap * gap * gap)
    }
}

enum Content {
    Leaf(std::ops::Range<usize>),
    Split(usize, usize),
}

/// A mesh prepared for fast winding numbers (see the module docs): [`WindingTree::estimate`] is
/// within its returned bound of [`winding_number`], and exact near the surface, where the
/// clusters around a point are summed triangle by triangle.
pub struct WindingTree {
    mesh: Mesh,
    order: Vec<[u32; 3]>,
    nodes: Vec<Node>,
}

impl WindingTree {
    /// Builds the cluster tree by median splits along each cluster's longest axis.
    pub fn new(mesh: &Mesh) -> Self {
        let mut tree = WindingTree {
            mesh: mesh.clone(),
            order: mesh.triangles.clone(),
            nodes: Vec::new(),
        };
        if !tree.order.is_empty() {
            tree.build(0..mesh.triangles.len());
        }
        tree
    }

    fn vertex(&self, i: u32) -> [f64; 3] {
        self.mesh.vertices[i as usize].map(f64::from)
    }

    fn centroid(&self, t: [u32; 3]) -> [f64; 3] {
        let [a, b, c] = t.map(|i| self.vertex(i));
        [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0)
    }

    fn build(&mut self, range: std::ops::Range<usize>) -> usize {
        let mut centre = [0.0; 3];
        let mut area_vector = [0.0; 3];
        let mut area_sum = 0.0;
        let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
        for &t in &self.order[range.clone()] {
            let [a, b, c] = t.map(|i| self.vertex(i));
            let n = cross(sub(b, a), sub(c, a));
            let area = 0.5 * norm(n);
            let g = self.centroid(t);
            for k in 0..3 {
                area_vector[k] += 0.5 * n[k];
                centre[k] += area * g[k];
                lo[k] = lo[k].min(g[k]);
                hi[k] = hi[k].max(g[k]);
            }
            area_sum += area;
        }
        let centre = if area_sum > 0.0 {
            centre.map(|x| x / area_sum)
        } else {
            [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]))
        };
        let radius = self.order[range.clone()]
            .iter()
            .flat_map(|t| t.map(|i| norm(sub(self.vertex(i), centre))))
            .fold(0.0, f64::max);
        let id = self.nodes.len();
        self.nodes.push(Node {
            centre,
            area_vector,
            area: area_sum,
            radius,
            content: Content::Leaf(range.clone()),
        });
        if range.len() > LEAF_SIZE {
            let axis = (0..3)
                .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
                .unwrap_or(0);
            let mid = range.len() / 2;
            let mut part: Vec<([u32; 3], f64)> = self.order[range.clone()]
                .iter()
                .map(|&t| (t, self.centroid(t)[axis]))
                .collect();
            part.select_nth_unstable_by(mid, |a, b| a.1.total_cmp(&b.1));
            for (slot, (t, _)) in self.order[range.clone()].iter_mut().zip(part) {
                *slot = t;
            }
            let left = self.build(range.start..range.start + mid);
            let right = self.build(range.start + mid..range.end);
            self.nodes[id].content = Content::Split(left, right);
        }
        id
    }

    /// Winding number around `p` and a bound on its error: the exact [`winding_number`] lies
    /// within `bound` of the estimate (up to f64 rounding).
    pub fn estimate(&self, p: [f32; 3]) -> (f64, f64) {
        self.estimate_within(p, NODE_TOLERANCES[NODE_TOLERANCES.len() - 1])
    }

    fn estimate_within(&self, p: [f32; 3], tolerance: f64) -> (f64, f64) {
        let p = p.map(f64::from);
        let (mut total, mut bound) = (0.0, 0.0);
        let mut stack = if self.nodes.is_empty() { vec![] } else { vec![0] };
        while let Some(id) = stack.pop() {
            let node = &self.nodes[id];
            let r = sub(node.centre, p);
            let d = norm(r);
            let error = node.error_bound(d);
            if error <= tolerance {
                total += dot(node.area_vector, r) / (d * d * d);
                bound += error;
                continue;
            }
            match &node.content {
                Content::Leaf(range) => total += self.exact_sum(range.clone(), p),
                Content::Split(a, b) => stack.extend([*a, *b]),
            }
        }
        (total / (4.0 * std::f64::consts::PI), bound)
    }

    /// Winding number around `p`, within 0.01 of [`winding_number`] where it is tested.
    pub fn winding_number(&self, p: [f32; 3]) -> f64 {
        self.estimate(p).0
    }

    fn exact_sum(&self, range: std::ops::Range<usize>, p: [f64; 3]) -> f64 {
        self.order[range].iter().map(|&t| solid_angle(&self.mesh, t, p)).sum()
    }

    /// The first estimate of the tolerances that `accept` takes as (value, bound), or every
    /// triangle summed (bound 0).
    fn refined(&self, p: [f32; 3], accept: impl Fn(f64, f64) -> bool) -> (f64, f64) {
        for tolerance in NODE_TOLERANCES {
            let (w, bound) = self.estimate_within(p, tolerance);
            if accept(w, bound) {
                return (w, bound);
            }
        }
        (
            self.exact_sum(0..self.order.len(), p.map(f64::from)) / (4.0 * std::f64::consts::PI),
            0.0,
        )
    }

    /// The winding number around `p` as (value, bound), the interval clear of ½: the estimate
    /// when its bound allows, else every triangle summed (bound 0).
    pub fn settled(&self, p: [f32; 3]) -> (f64, f64) {
        self.refined(p, |w, bound| (w - 0.5).abs() > bound)
    }

    /// The winding number around `p` of a closed, oriented mesh, where it is an integer: the
    /// estimate rounded when its bound is below ½, every triangle summed otherwise.
    pub fn closed_winding(&self, p: [f32; 3]) -> i64 {
        // Only one integer lies within the bound of the estimate (a margin for rounding).
        self.refined(p, |_, bound| bound < 0.49).0.round() as i64
    }

    /// Whether `p` is inside by winding number (≥ ½), exactly: the estimate decides when its
    /// error bound cannot reach ½, every triangle is summed otherwise.
    pub fn is_inside(&self, p: [f32; 3]) -> bool {
        self.settled(p).0 >= 0.5
    }
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn norm(a: [f64; 3]) -> f64 {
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

    #[test]
    fn the_tree_matches_the_exact_sum() {
        use rand::{Rng, SeedableRng};
        // A closed sphere and the same sphere with a cap cut off (open), points inside, outside,
        // near and far.
        let sphere = crate::shapes::uv_sphere([0.01, -0.02, 0.0], 0.05, 24, 48);
        let mut open = sphere.clone();
        open.triangles
            .retain(|t| t.iter().all(|&i| open.vertices[i as usize][2] > -0.04));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for mesh in [&sphere, &open] {
            let tree = WindingTree::new(mesh);
            let mut worst: f64 = 0.0;
            for _ in 0..2000 {
                let p: [f32; 3] = [0; 3].map(|_| rng.random_range(-0.15..0.15));
                let exact = winding_number(mesh, p);
                let (estimate, bound) = tree.estimate(p);
                assert!(
                    (estimate - exact).abs() <= bound + 1e-9,
                    "{p:?}: {estimate} vs {exact} ± {bound}"
                );
                worst = worst.max((estimate - exact).abs());
                assert_eq!(tree.is_inside(p), exact >= 0.5, "{p:?}");
            }
            assert!(worst < 0.01, "{worst}");
        }
    }
}
