//! What the trainers read: seeded, shuffled batches of a split, and rigid augmentations that
//! move object and hand together while keeping the MANO parameters true to the hand.

use grasptta_mano::rodrigues::{axis_angle_to_matrix, mat3_mul, matrix_to_axis_angle};
use grasptta_mano::ManoModel;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::shards::Grasp;

/// The grasp indices of one epoch of `len` grasps in batches of `batch` (the last may be
/// smaller), shuffled by `seed` and `epoch`: the same pair gives the same order.
pub fn epoch_batches(len: usize, batch: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..len).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    order.shuffle(&mut rng);
    order.chunks(batch.max(1)).map(<[usize]>::to_vec).collect()
}

/// The wrist joint (joint 0) of the model's rest hand with shape `betas`, metres: MANO rotates
/// the hand about it, so moving a grasp has to account for it.
fn rest_wrist(model: &ManoModel, betas: &[f32]) -> [f64; 3] {
    let v = model.num_vertices();
    let s = model.num_betas;
    let mut j = [0f64; 3];
    for (i, w) in model.j_regressor[..v].iter().enumerate() {
        if *w == 0.0 {
            continue;
        }
        for (k, jk) in j.iter_mut().enumerate() {
            let base = (i * 3 + k) * s;
            let shaped = model.v_template[i * 3 + k]
                + betas
                    .iter()
                    .take(s)
                    .enumerate()
                    .map(|(b, &x)| model.shapedirs[base + b] * x as f64)
                    .sum::<f64>();
            *jk += w * shaped;
        }
    }
    j
}

/// Moves a grasp rigidly: x ↦ R·x + d for the object points and the hand vertices, and the
/// MANO parameters so that they give the moved hand (global rotation R·R_g; translation
/// R·(J₀ + t) − J₀ + d, J₀ the shaped rest wrist). Contact maps do not change. The metrics are
/// left as they were, though the simulation's result depends on the direction of gravity.
/// `rotation` is row-major.
pub fn transform(grasp: &mut Grasp, model: &ManoModel, rotation: [f64; 9], translation: [f64; 3]) {
    let apply = |p: [f64; 3]| -> [f64; 3] {
        [0, 1, 2]
            .map(|r| rotation[3 * r] * p[0] + rotation[3 * r + 1] * p[1] + rotation[3 * r + 2] * p[2] + translation[r])
    };
    for p in grasp.object_points.iter_mut().chain(grasp.hand_vertices.iter_mut()) {
        *p = apply(p.map(f64::from)).map(|x| x as f32);
    }
    let params = &mut grasp.mano_params;
    let wrist = rest_wrist(model, &params[0..10]);
    let global = axis_angle_to_matrix([10, 11, 12].map(|i| params[i] as f64));
    let new_global = matrix_to_axis_angle(&mat3_mul(&rotation, &global));
    let t = [58, 59, 60].map(|i| params[i] as f64);
    let moved = apply([0, 1, 2].map(|k| wrist[k] + t[k]));
    for k in 0..3 {
        params[10 + k] = new_global[k] as f32;
        params[58 + k] = (moved[k] - wrist[k]) as f32;
    }
}

/// A random rotation about the object's centre (uniform on SO(3) when `full`, about z only
/// otherwise) and a translation with each coordinate uniform in ±`shift` metres.
pub fn random_motion(rng: &mut ChaCha8Rng, full: bool, shift: f64) -> ([f64; 9], [f64; 3]) {
    use rand::Rng;
    let rotation = if full {
        let q: [f64; 4] = loop {
            let q: [f64; 4] = [0; 4].map(|_| rng.random_range(-1.0..1.0));
            let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if (0.1..=1.0).contains(&n) {
                break q.map(|x| x / n);
            }
        };
        // Axis-angle of the unit quaternion.
        let angle = 2.0 * q[0].clamp(-1.0, 1.0).acos();
        let s = (1.0 - q[0] * q[0]).sqrt().max(1e-12);
        axis_angle_to_matrix([q[1] / s * angle, q[2] / s * angle, q[3] / s * angle])
    } else {
        axis_angle_to_matrix([0.0, 0.0, rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)])
    };
    let translation = [0; 3].map(|_| {
        if shift > 0.0 {
            rng.random_range(-shift..shift)
        } else {
            0.0
        }
    });
    (rotation, translation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_grasp_comes_once_an_epoch_in_a_seeded_order() {
        let a = epoch_batches(103, 10, 5, 0);
        assert_eq!(a.len(), 11);
        assert_eq!(a[10].len(), 3);
        let mut seen: Vec<usize> = a.iter().flatten().copied().collect();
        seen.sort();
        assert_eq!(seen, (0..103).collect::<Vec<_>>());
        assert_eq!(a, epoch_batches(103, 10, 5, 0));
        assert_ne!(a, epoch_batches(103, 10, 5, 1));
        assert_ne!(a, epoch_batches(103, 10, 6, 0));
    }
}
