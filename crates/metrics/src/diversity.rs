//! Diversity of a set of grasps of one object, as later work measures it: k-means (k = 20, or
//! the number of grasps if fewer) on the 21 joint positions of each grasp (a 63-D vector,
//! centimetres), then the entropy of the cluster sizes and the average cluster size.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Result of [`diversity`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Diversity {
    /// Clusters used.
    pub k: usize,
    /// Entropy of the cluster-size distribution, nats (ln k at most: higher is more diverse).
    pub entropy: f64,
    /// Mean over clusters of the mean distance of their members to the centre, cm.
    pub cluster_size_cm: f64,
}

/// Default number of clusters.
pub const DEFAULT_K: usize = 20;

/// The rows of `data` assigned to cluster `c`.
fn members_of<'a>(data: &'a [Vec<f64>], assign: &[usize], c: usize) -> Vec<&'a Vec<f64>> {
    data.iter()
        .zip(assign)
        .filter(|(_, &a)| a == c)
        .map(|(x, _)| x)
        .collect()
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// k-means++ seeding (seeded) and Lloyd iterations on `joints` (per grasp: 21 joints, metres).
pub fn diversity(joints: &[Vec<[f32; 3]>], k: usize, seed: u64) -> Diversity {
    let data: Vec<Vec<f64>> = joints
        .iter()
        .map(|g| g.iter().flat_map(|p| p.map(|c| 100.0 * c as f64)).collect())
        .collect();
    let n = data.len();
    let k = k.min(n).max(1);
    if n == 0 {
        return Diversity {
            k: 0,
            entropy: 0.0,
            cluster_size_cm: 0.0,
        };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres: Vec<Vec<f64>> = vec![data[rng.random_range(0..n)].clone()];
    while centres.len() < k {
        let d: Vec<f64> = data
            .iter()
            .map(|x| centres.iter().map(|c| dist2(x, c)).fold(f64::MAX, f64::min))
            .collect();
        let total: f64 = d.iter().sum();
        let next = if total <= 0.0 {
            rng.random_range(0..n)
        } else {
            let mut u = rng.random::<f64>() * total;
            d.iter()
                .position(|&w| {
                    u -= w;
                    u <= 0.0
                })
                .unwrap_or(n - 1)
        };
        centres.push(data[next].clone());
    }
    let mut assign = vec![0usize; n];
    for _ in 0..300 {
        let new: Vec<usize> = data
            .iter()
            .map(|x| {
                (0..k)
                    .min_by(|&a, &b| dist2(x, &centres[a]).partial_cmp(&dist2(x, &centres[b])).unwrap())
                    .unwrap()
            })
            .collect();
        let changed = new != assign;
        assign = new;
        for (c, centre) in centres.iter_mut().enumerate() {
            let members = members_of(&data, &assign, c);
            if !members.is_empty() {
                for (d, v) in centre.iter_mut().enumerate() {
                    *v = members.iter().map(|m| m[d]).sum::<f64>() / members.len() as f64;
                }
            }
        }
        if !changed {
            break;
        }
    }
    let mut entropy = 0.0;
    let mut sizes = Vec::new();
    for (c, centre) in centres.iter().enumerate() {
        let members = members_of(&data, &assign, c);
        if members.is_empty() {
            continue;
        }
        let p = members.len() as f64 / n as f64;
        entropy -= p * p.ln();
        sizes.push(members.iter().map(|m| dist2(m, centre).sqrt()).sum::<f64>() / members.len() as f64);
    }
    Diversity {
        k,
        entropy,
        cluster_size_cm: sizes.iter().sum::<f64>() / sizes.len() as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `per` grasps around each of `clusters` far-apart poses, offset by ±`spread` m in x of
    /// every joint (so each member is spread·√21 from its cluster centre).
    fn clustered(clusters: usize, per: usize, spread: f32) -> Vec<Vec<[f32; 3]>> {
        (0..clusters)
            .flat_map(|c| {
                (0..per).map(move |i| {
                    let s = if i % 2 == 0 { spread } else { -spread };
                    (0..21).map(|j| [c as f32 + s, j as f32 * 0.01, 0.0]).collect()
                })
            })
            .collect()
    }

    #[test]
    fn equal_separated_clusters_give_ln_k_and_their_spread() {
        let d = diversity(&clustered(4, 6, 0.001), 4, 1);
        assert!((d.entropy - 4f64.ln()).abs() < 1e-12, "{d:?}");
        // f32 coordinates near 3 m carry ~1e-5 cm of rounding.
        assert!((d.cluster_size_cm - 0.1 * 21f64.sqrt()).abs() < 1e-4, "{d:?}");
    }

    #[test]
    fn identical_grasps_have_no_diversity() {
        let d = diversity(&clustered(1, 10, 0.0), DEFAULT_K, 0);
        assert_eq!(d.k, 10);
        assert!(d.entropy.abs() < 1e-12 && d.cluster_size_cm == 0.0, "{d:?}");
    }
}
