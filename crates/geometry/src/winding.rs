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
//! its area-weighted centre (here with a first-order correction from the cluster's moments).
//! The tree also bounds the error of every approximation it makes, so [`WindingTree::is_inside`]
//! is exact: where the summed bound does not settle the answer it opens the clusters with the
//! largest bounds first, down to single triangles where it must.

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

/// The summed error bound within which [`WindingTree::estimate`] stops refining, in
/// winding-number units.
const ESTIMATE_BOUND: f64 = 0.005;

/// The first pass of [`WindingTree::refined`] takes a cluster's expansion when its error bound
/// is at most this (winding-number units); most points are settled by it.
const FIRST_PASS_TOLERANCE: f64 = 0.002;

struct Node {
    /// Area-weighted centroid of the cluster's triangles.
    centre: [f64; 3],
    /// Σ area · unit normal over the cluster.
    area_vector: [f64; 3],
    /// Σ area over the cluster.
    area: f64,
    /// Largest distance from `centre` to a vertex of the cluster.
    radius: f64,
    /// The first moment ∫ (x − centre)_j n_i dA over the cluster, as `moment[j][i]`, m³.
    moment: [[f64; 3]; 3],
    /// ∫ |x − centre|² dA over the cluster, m⁴.
    spread: f64,
    /// A range of `WindingTree::order` (a leaf) or the two children.
    content: Content,
}

impl Node {
    /// The cluster's solid angle seen from `p` (steradians) by a first-order expansion about its
    /// centre, and a bound on its error in winding-number units (infinite when `p` is within
    /// the cluster's ball). Each triangle's solid angle is ∫ n·K(x) dA with K(y) = (y − p)/|y − p|³.
    ///
    /// - The dipole takes K at the centre; K's Jacobian has norm at most 2/r³, so the error is
    ///   at most 2·area·R/gap³ steradians (gap = d − R: no point of the ball is nearer p).
    /// - The dipole plus the first-order term Σ_ij moment[j][i] ∂_j K_i(centre) leaves the
    ///   second-order remainder, |n·D²K[u, u]| ≤ 6/r⁴ for unit n and u (the maximum over the
    ///   directions of −6(n·u)(ŷ·u) − 3(n·ŷ) + 15(n·ŷ)(u·ŷ)²), so at most 3·spread/gap⁴.
    ///
    /// Whichever bound is smaller is taken, with its value.
    fn expansion(&self, p: [f64; 3]) -> (f64, f64) {
        let r = sub(self.centre, p);
        let d = norm(r);
        let gap = d - self.radius;
        if gap <= 0.0 {
            return (0.0, f64::INFINITY);
        }
        let four_pi = 4.0 * std::f64::consts::PI;
        let dipole = dot(self.area_vector, r) / (d * d * d);
        let first_order = 2.0 * self.area * self.radius / (gap * gap * gap);
        let second_order = 3.0 * self.spread / (gap * gap * gap * gap);
        if first_order <= second_order {
            return (dipole, first_order / four_pi);
        }
        let trace = self.moment[0][0] + self.moment[1][1] + self.moment[2][2];
        let quadratic: f64 = (0..3)
            .flat_map(|j| (0..3).map(move |i| (j, i)))
            .map(|(j, i)| r[j] * self.moment[j][i] * r[i])
            .sum();
        let d2 = d * d;
        let correction = trace / (d2 * d) - 3.0 * quadratic / (d2 * d2 * d);
        (dipole + correction, second_order / four_pi)
    }
}

/// An open cluster of [`WindingTree::refined`]: its error bound (winding-number units, the
/// heap's order), its node and its expansion's solid angle (steradians).
struct OpenCluster {
    error: f64,
    id: usize,
    angle: f64,
}

impl PartialEq for OpenCluster {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}
impl Eq for OpenCluster {}
impl PartialOrd for OpenCluster {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for OpenCluster {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.error.total_cmp(&other.error).then(self.id.cmp(&other.id))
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
        // ∫ (x − c)_j n_i dA = (g − c)_j (area · n)_i on a flat triangle of centroid g, and
        // ∫ |x − c|² dA = area/12 · (Σ|v − c|² + |Σ(v − c)|²) over its corners v.
        let (mut moment, mut spread) = ([[0.0; 3]; 3], 0.0);
        for &t in &self.order[range.clone()] {
            let [a, b, c] = t.map(|i| sub(self.vertex(i), centre));
            let n = cross(sub(b, a), sub(c, a));
            let area = 0.5 * norm(n);
            let g = [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0);
            for (j, row) in moment.iter_mut().enumerate() {
                for (i, m) in row.iter_mut().enumerate() {
                    *m += g[j] * 0.5 * n[i];
                }
            }
            let corners = dot(a, a) + dot(b, b) + dot(c, c);
            let s = [0, 1, 2].map(|k| a[k] + b[k] + c[k]);
            spread += area / 12.0 * (corners + dot(s, s));
        }
        let id = self.nodes.len();
        self.nodes.push(Node {
            centre,
            area_vector,
            area: area_sum,
            radius,
            moment,
            spread,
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
    /// within `bound` (at most 0.005) of the estimate (up to f64 rounding).
    pub fn estimate(&self, p: [f32; 3]) -> (f64, f64) {
        self.refined(p, |_, bound| bound <= ESTIMATE_BOUND)
    }

    /// Winding number around `p` within 0.005 of [`winding_number`].
    pub fn winding_number(&self, p: [f32; 3]) -> f64 {
        self.estimate(p).0
    }

    fn exact_sum(&self, range: std::ops::Range<usize>, p: [f64; 3]) -> f64 {
        self.order[range].iter().map(|&t| solid_angle(&self.mesh, t, p)).sum()
    }

    /// The first (value, bound) that `accept` takes. A first pass opens every cluster whose
    /// error bound exceeds [`FIRST_PASS_TOLERANCE`]; when its summed bound does not settle the
    /// answer, the open cluster whose bound is largest is replaced by its children (a leaf by its
    /// exact sum), best first, until `accept` holds or nothing is left to open (bound 0). The
    /// work follows what the answer needs, not the triangle count: a mesh's far side stays a few
    /// dipoles however finely it is tessellated.
    fn refined(&self, p: [f32; 3], accept: impl Fn(f64, f64) -> bool) -> (f64, f64) {
        let p = p.map(f64::from);
        let four_pi = 4.0 * std::f64::consts::PI;
        // The first pass: Σ exact leaf sums (steradians) and the cut of accepted clusters.
        let mut exact = 0.0;
        let mut cut = Vec::new();
        if !self.nodes.is_empty() {
            let root = self.term(0, p);
            if root.error <= FIRST_PASS_TOLERANCE {
                cut.push(root);
            } else {
                self.open(0, p, FIRST_PASS_TOLERANCE, &mut exact, &mut cut);
            }
        }
        let sums = |open: &[OpenCluster]| {
            let angle: f64 = open.iter().map(|o| o.angle).sum();
            (angle, open.iter().map(|o| o.error).sum::<f64>())
        };
        let (mut approximated, mut bound) = sums(&cut);
        if accept((exact + approximated) / four_pi, bound) {
            return ((exact + approximated) / four_pi, bound);
        }
        // Best first. Every open bound is finite here (the first pass opened the others).
        let mut open = std::collections::BinaryHeap::from(cut);
        let mut children = Vec::new();
        loop {
            let worst = match open.pop() {
                Some(worst) => worst,
                None => return (exact / four_pi, 0.0),
            };
            approximated -= worst.angle;
            bound -= worst.error;
            self.open(worst.id, p, f64::MAX, &mut exact, &mut children);
            for c in children.drain(..) {
                approximated += c.angle;
                bound += c.error;
                open.push(c);
            }
            if accept((exact + approximated) / four_pi, bound) {
                // The running sums carry rounding from what was taken out: recount first.
                (approximated, bound) = sums(open.as_slice());
                if accept((exact + approximated) / four_pi, bound) {
                    return ((exact + approximated) / four_pi, bound);
                }
            }
        }
    }

    /// The expansion of node `id` seen from `p`: its solid angle (steradians) and error bound
    /// (winding-number units; infinite when `p` is too near).
    fn term(&self, id: usize, p: [f64; 3]) -> OpenCluster {
        let (angle, error) = self.nodes[id].expansion(p);
        OpenCluster { error, id, angle }
    }

    /// Opens node `id` seen from `p`: a leaf's triangles are summed into `exact` (steradians); a
    /// split's children whose bound is at most `tolerance` go to `out`, the others are opened
    /// in turn.
    fn open(&self, id: usize, p: [f64; 3], tolerance: f64, exact: &mut f64, out: &mut Vec<OpenCluster>) {
        let mut stack = vec![id];
        while let Some(id) = stack.pop() {
            match &self.nodes[id].content {
                Content::Leaf(range) => *exact += self.exact_sum(range.clone(), p),
                Content::Split(a, b) => {
                    for c in [*a, *b].map(|c| self.term(c, p)) {
                        if c.error <= tolerance {
                            out.push(c);
                        } else {
                            stack.push(c.id);
                        }
                    }
                }
            }
        }
    }

    /// The winding number around `p` as (value, bound), the interval clear of ½: refined until
    /// it is, down to the triangles if need be (bound 0).
    pub fn settled(&self, p: [f32; 3]) -> (f64, f64) {
        self.refined(p, |w, bound| (w - 0.5).abs() > bound)
    }

    /// The winding number around `p` of a closed, oriented mesh, where it is an integer: the
    /// estimate rounded, refined until its bound is below ½.
    pub fn closed_winding(&self, p: [f32; 3]) -> i64 {
        // Only one integer lies within the bound of the estimate (a margin for rounding).
        self.refined(p, |_, bound| bound < 0.49).0.round() as i64
    }

    /// Whether `p` is inside by winding number (≥ ½), exactly: the estimate, refined until its
    /// error bound cannot reach ½.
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

    /// The solid angle of node `id`'s triangles, summed one by one.
    fn node_exact(tree: &WindingTree, id: usize, p: [f64; 3]) -> f64 {
        match &tree.nodes[id].content {
            Content::Leaf(range) => tree.exact_sum(range.clone(), p),
            Content::Split(a, b) => node_exact(tree, *a, p) + node_exact(tree, *b, p),
        }
    }

    #[test]
    fn every_clusters_expansion_is_within_its_bound() {
        use rand::{Rng, SeedableRng};
        // A closed sphere and a random soup of triangles; every node, points near and far.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let sphere = crate::shapes::uv_sphere([0.0; 3], 0.05, 16, 32);
        let soup = Mesh {
            vertices: (0..300)
                .map(|_| [0; 3].map(|_| rng.random_range(-0.05..0.05)))
                .collect(),
            triangles: (0..100).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect(),
        };
        let four_pi = 4.0 * std::f64::consts::PI;
        for mesh in [&sphere, &soup] {
            let tree = WindingTree::new(mesh);
            let (mut second_order, mut checked) = (0, 0);
            for id in 0..tree.nodes.len() {
                for _ in 0..40 {
                    let p: [f64; 3] = [0; 3].map(|_| rng.random_range(-0.3..0.3));
                    let (angle, bound) = tree.nodes[id].expansion(p);
                    if !bound.is_finite() {
                        continue;
                    }
                    let exact = node_exact(&tree, id, p);
                    assert!(
                        (angle - exact).abs() <= bound * four_pi * (1.0 + 1e-9) + 1e-12,
                        "node {id} at {p:?}: {angle} vs {exact}, bound {bound}"
                    );
                    checked += 1;
                    let node = &tree.nodes[id];
                    let gap = norm(sub(node.centre, p)) - node.radius;
                    second_order +=
                        usize::from(3.0 * node.spread / gap.powi(4) < 2.0 * node.area * node.radius / gap.powi(3));
                }
            }
            assert!(
                checked > 1000 && second_order > checked / 4,
                "{second_order} of {checked}"
            );
        }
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
