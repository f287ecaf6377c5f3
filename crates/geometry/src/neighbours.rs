//! Nearest neighbours in a point cloud (a k-d tree, kiddo).

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A point cloud prepared for nearest-neighbour queries, metres.
pub struct PointCloud {
    tree: ImmutableKdTree<f32, 3>,
}

impl PointCloud {
    /// Builds the tree; `points` must not be empty.
    pub fn new(points: &[[f32; 3]]) -> Self {
        PointCloud {
            tree: ImmutableKdTree::new_from_slice(points).expect("a non-empty point cloud"),
        }
    }

    /// Index of the nearest point to `q` and its squared distance, m².
    pub fn nearest(&self, q: &[f32; 3]) -> (usize, f32) {
        let n = self.tree.query(q).nearest_one::<SquaredEuclidean<f32>>().execute();
        (n.item as usize, n.distance)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn agrees_with_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let pts: Vec<[f32; 3]> = (0..500).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
        let cloud = PointCloud::new(&pts);
        for _ in 0..200 {
            let q: [f32; 3] = [rng.random(), rng.random(), rng.random()];
            let d2 = |p: &[f32; 3]| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>();
            let best = (0..pts.len())
                .min_by(|&a, &b| d2(&pts[a]).partial_cmp(&d2(&pts[b])).unwrap())
                .unwrap();
            let (i, d) = cloud.nearest(&q);
            assert!((d - d2(&pts[best])).abs() < 1e-6 && (i == best || (d2(&pts[i]) - d2(&pts[best])).abs() < 1e-7));
        }
    }
}
