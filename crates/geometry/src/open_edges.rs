//! The edges through which an open mesh's winding number changes away from its surface, and a
//! bound on that change along a segment ([`OpenEdges::drift`]).
//!
//! On a closed mesh every edge is used once in each direction and the winding number is an
//! integer that changes only where the surface is crossed. Where an edge's uses do not cancel
//! (a hole's rim, a part glued on with its faces the wrong way round) the number also changes
//! smoothly nearby: by the Biot–Savart integral of the edge, |∇w| ≤ |net| · len / (4π dist²).
//! Real meshes can have thousands of such edges (a scanned plant in 490 open parts: 13.5 k), so
//! they sit in a sphere tree and a segment far from a cluster bounds the whole cluster at once.

use crate::winding::{norm, sub};
use crate::Mesh;

/// Edges per leaf of the tree.
const LEAF_SIZE: usize = 8;

/// A cluster is bounded whole when its bounding sphere lies this many radii beyond the reach of
/// the segment: its bound is then at most (1 + 2 / FAR)² ≈ 1.6 times its edges' own.
const FAR: f64 = 8.0;

struct Node {
    /// Centre and radius of a sphere holding every edge of the cluster, metres.
    centre: [f64; 3],
    radius: f64,
    /// Σ |net| · length over the cluster, metres.
    weight: f64,
    /// Edges `start..end` of `OpenEdges::edges`; children for an inner node.
    start: usize,
    end: usize,
    children: Option<(usize, usize)>,
}

/// The edges of a mesh whose uses in the two directions do not cancel, in a sphere tree
/// (`Default`: none).
#[derive(Default)]
pub struct OpenEdges {
    /// (end point, end point, |forward uses − backward uses|), metres.
    edges: Vec<([f64; 3], [f64; 3], f64)>,
    nodes: Vec<Node>,
}

impl OpenEdges {
    /// The open edges of `mesh` (none on a closed, consistently oriented mesh).
    pub fn new(mesh: &Mesh) -> Self {
        let mut net: std::collections::HashMap<(u32, u32), i64> = std::collections::HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a != b {
                    *net.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
                }
            }
        }
        let vertex = |i: u32| mesh.vertices[i as usize].map(f64::from);
        let mut edges: Vec<_> = net
            .into_iter()
            .filter(|&(_, n)| n != 0)
            .map(|((a, b), n)| (a, b, n))
            .collect();
        // The map's order is random: sort for a tree that is the same on every run.
        edges.sort_unstable();
        let mut tree = OpenEdges {
            edges: edges
                .into_iter()
                .map(|(a, b, n)| (vertex(a), vertex(b), n.unsigned_abs() as f64))
                .collect(),
            nodes: Vec::new(),
        };
        if !tree.edges.is_empty() {
            tree.build(0, tree.edges.len());
        }
        tree
    }

    /// Whether the mesh has no open edge (its winding numbers are integers).
    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    fn build(&mut self, start: usize, end: usize) -> usize {
        let mid = |e: &([f64; 3], [f64; 3], f64)| [0, 1, 2].map(|k| 0.5 * (e.0[k] + e.1[k]));
        let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
        for e in &self.edges[start..end] {
            for p in [e.0, e.1] {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
        let radius = self.edges[start..end]
            .iter()
            .flat_map(|e| [norm(sub(e.0, centre)), norm(sub(e.1, centre))])
            .fold(0.0, f64::max);
        let weight = self.edges[start..end].iter().map(|e| e.2 * norm(sub(e.1, e.0))).sum();
        let id = self.nodes.len();
        self.nodes.push(Node {
            centre,
            radius,
            weight,
            start,
            end,
            children: None,
        });
        if end - start > LEAF_SIZE {
            let axis = (0..3)
                .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
                .unwrap_or(0);
            let half = (end - start) / 2;
            self.edges[start..end].select_nth_unstable_by(half, |a, b| mid(a)[axis].total_cmp(&mid(b)[axis]));
            let left = self.build(start, start + half);
            let right = self.build(start + half, end);
            self.nodes[id].children = Some((left, right));
        }
        id
    }

    /// Bound on how much the winding number changes along the segment a → b (metres) apart from
    /// its jumps at the surface, |b − a| · Σ_e |net_e| len_e / (4π (dist(a, e) − |b − a|)²)
    /// over the open edges, when it is at most `budget`; `None` when it is not, or the segment
    /// may come too close to an edge. A cluster whose sphere lies eight radii beyond the
    /// segment's reach is bounded whole, the others edge by edge; the sum stops as soon as it
    /// passes the budget. A segment far from the rims costs a few clusters however many edges
    /// the mesh has.
    pub fn drift(&self, a: [f64; 3], b: [f64; 3], budget: f64) -> Option<f64> {
        if self.nodes.is_empty() {
            return Some(0.0);
        }
        let length = norm(sub(b, a));
        let scale = length / (4.0 * std::f64::consts::PI);
        let mut sum = 0.0;
        let mut stack = vec![0];
        while let Some(id) = stack.pop() {
            let node = &self.nodes[id];
            let gap = norm(sub(node.centre, a)) - node.radius - length;
            match node.children {
                Some((l, r)) if gap <= FAR * node.radius => stack.extend([l, r]),
                Some(_) => sum += node.weight / (gap * gap),
                None => {
                    for &(p, q, weight) in &self.edges[node.start..node.end] {
                        let gap = point_segment_distance(a, p, q) - length;
                        if gap <= 0.0 {
                            return None;
                        }
                        sum += weight * norm(sub(q, p)) / (gap * gap);
                    }
                }
            }
            if scale * sum > budget {
                return None;
            }
        }
        Some(scale * sum)
    }
}

/// Distance from `p` to the segment a–b.
fn point_segment_distance(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let ab = sub(b, a);
    let len2 = crate::winding::dot(ab, ab);
    let t = if len2 > 0.0 {
        (crate::winding::dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    norm(sub(p, [0, 1, 2].map(|k| a[k] + t * ab[k])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The bound summed edge by edge, as the tree must never undercut it.
    fn every_edge(edges: &OpenEdges, a: [f64; 3], b: [f64; 3]) -> Option<f64> {
        let length = norm(sub(b, a));
        let mut sum = 0.0;
        for &(p, q, weight) in &edges.edges {
            let gap = point_segment_distance(a, p, q) - length;
            if gap <= 0.0 {
                return None;
            }
            sum += weight * norm(sub(q, p)) / (gap * gap);
        }
        Some(length * sum / (4.0 * std::f64::consts::PI))
    }

    #[test]
    fn the_drift_is_within_1_6_times_the_edges_own_sum_and_never_below_it() {
        // A sphere with a cap cut off: one rim of open edges; segments near it and far.
        let sphere = crate::shapes::uv_sphere([0.0; 3], 0.05, 48, 96);
        let mut open = sphere.clone();
        open.triangles
            .retain(|t| t.iter().all(|&i| open.vertices[i as usize][2] > -0.03));
        let edges = OpenEdges::new(&open);
        assert_eq!(edges.edges.len(), 96, "one ring of the sphere's 96 segments");
        assert!(OpenEdges::new(&sphere).is_empty());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (mut near, mut far) = (0, 0);
        for i in 0..3000 {
            // Every other segment starts within 5 mm of a point of the rim.
            let rim = edges.edges[i % edges.edges.len()].0;
            let a: [f64; 3] = match i % 2 {
                0 => [0; 3].map(|_| rng.random_range(-0.2..0.2)),
                _ => [0, 1, 2].map(|k| rim[k] + rng.random_range(-0.005..0.005)),
            };
            let step: [f64; 3] = [0; 3].map(|_| rng.random_range(-0.003..0.003));
            let b = [0, 1, 2].map(|k| a[k] + step[k]);
            match every_edge(&edges, a, b) {
                Some(exact) => {
                    // With room for the clusters' looseness it fits, with a bound between
                    // the edges' own sum and 1.6 times it; below that sum it never does.
                    for budget in [exact * 1.6, exact * 100.0] {
                        let fits = edges.drift(a, b, budget);
                        assert!(
                            fits.is_some_and(|d| d >= exact * (1.0 - 1e-12) && d <= exact * 1.6),
                            "{fits:?} vs {exact} at {a:?}"
                        );
                    }
                    assert_eq!(edges.drift(a, b, exact * 0.999), None, "{exact} at {a:?}");
                    far += 1;
                }
                None => {
                    assert_eq!(edges.drift(a, b, f64::MAX), None, "{a:?}");
                    near += 1;
                }
            }
        }
        assert!(near > 100 && far > 1500, "{near} near, {far} far");
    }
}
