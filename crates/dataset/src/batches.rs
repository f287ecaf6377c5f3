//! What the trainers read: seeded, shuffled batches of a split as tensors, and rigid motions
//! that move object and hand together while keeping the MANO parameters true to the hand.

use candle_core::{Device, Tensor};
use grasptta_geometry::frame::RigidMotion;
use grasptta_geometry::mesh::point_bounds;
use grasptta_mano::reference_layout::moved;
use grasptta_mano::rodrigues::axis_angle_to_matrix;
use grasptta_mano::ManoModel;
use grasptta_pointnet::training::{GraspBatch, SurfaceSamples};
use grasptta_pointnet::ObjectFrame;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::shards::Grasp;

/// Stacks grasps `ids` of `grasps` into a [`GraspBatch`] on `device`, keeping the first `n`
/// object points of each (the stored clouds are random surface samples, so any prefix is one).
/// When every grasp has normals ([`crate::shards::GraspSet::attach_normals`]), the batch's
/// surface samples are the first M points with theirs, M the fewest any grasp of the batch has.
pub fn to_batch(grasps: &[Grasp], ids: &[usize], n: usize, device: &Device) -> candle_core::Result<GraspBatch> {
    let b = ids.len();
    let Some(&first) = ids.first() else {
        candle_core::bail!("an empty batch");
    };
    if let Some(&bad) = ids.iter().find(|&&i| i >= grasps.len()) {
        candle_core::bail!("grasp {bad} asked for, but there are {}", grasps.len());
    }
    let v = grasps[first].hand_vertices.len();
    let mut object: Vec<f32> = Vec::with_capacity(b * n * 3);
    let mut hand: Vec<f32> = Vec::with_capacity(b * v * 3);
    let mut params = Vec::with_capacity(b * crate::shards::PARAMS);
    let mut contact = Vec::with_capacity(b * n);
    let mut scale = Vec::with_capacity(b);
    let m = ids.iter().map(|&i| grasps[i].object_normals.len()).min().unwrap_or(0);
    let mut surface: Vec<f32> = Vec::with_capacity(b * m * 3);
    let mut normals: Vec<f32> = Vec::with_capacity(b * m * 3);
    for &i in ids {
        let g = &grasps[i];
        if g.object_points.len() < n || g.contact_map.len() < n || g.hand_vertices.len() != v {
            candle_core::bail!(
                "grasp {i} holds {} object points and {} hand vertices; the batch needs {n} and {v}",
                g.object_points.len(),
                g.hand_vertices.len()
            );
        }
        object.extend(g.object_points[..n].iter().flatten());
        surface.extend(g.object_points[..m].iter().flatten());
        normals.extend(g.object_normals[..m].iter().flatten());
        hand.extend(g.hand_vertices.iter().flatten());
        params.extend_from_slice(&g.mano_params);
        contact.extend_from_slice(&g.contact_map[..n]);
        scale.push(g.object_scale);
    }
    Ok(GraspBatch {
        object: Tensor::from_vec(object, (b, n, 3), device)?,
        scale: Tensor::from_vec(scale, b, device)?,
        hand: Tensor::from_vec(hand, (b, v, 3), device)?,
        params: Tensor::from_vec(params, (b, crate::shards::PARAMS), device)?,
        contact: Tensor::from_vec(contact, (b, n), device)?,
        surface: match m {
            0 => None,
            _ => Some(SurfaceSamples {
                points: Tensor::from_vec(surface, (b, m, 3), device)?,
                normals: Tensor::from_vec(normals, (b, m, 3), device)?,
            }),
        },
    })
}

/// The grasp indices of one epoch of `len` grasps in batches of `batch` (the last may be
/// smaller), shuffled by `seed` and `epoch`: the same pair gives the same order.
pub fn epoch_batches(len: usize, batch: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..len).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    order.shuffle(&mut rng);
    order.chunks(batch.max(1)).map(<[usize]>::to_vec).collect()
}

/// Moves a grasp rigidly by `motion` (x ↦ R·x + d): the object points (and turns their
/// normals), the hand vertices, and
/// the MANO parameters so that they give the moved hand
/// ([`grasptta_mano::reference_layout::moved`]). Contact maps do not change. The metrics are
/// left as they were, though the simulation's result depends on the direction of gravity.
pub fn transform(grasp: &mut Grasp, model: &ManoModel, motion: &RigidMotion) {
    for p in grasp.object_points.iter_mut().chain(grasp.hand_vertices.iter_mut()) {
        *p = motion.apply_f32(*p);
    }
    let rotation = RigidMotion {
        translation: [0.0; 3],
        ..*motion
    };
    for n in &mut grasp.object_normals {
        *n = rotation.apply_f32(*n);
    }
    grasp.mano_params = moved(&grasp.mano_params, model, motion);
}

/// Puts grasps in the networks' `frame`, judged from the first `n` object points of each (the
/// points a network sees). Sets are stored centred, so [`ObjectFrame::Centred`] leaves them
/// as they are; [`ObjectFrame::Canonical`] turns each grasp into its object's canonical frame
/// and makes its scale the bounding-box diagonal of the turned points.
pub fn place_grasps(grasps: &mut [Grasp], model: &ManoModel, frame: ObjectFrame, n: usize) {
    if frame == ObjectFrame::Centred {
        return;
    }
    for g in grasps {
        let motion = frame.motion_of_points(&g.object_points[..n.min(g.object_points.len())]);
        transform(g, model, &motion);
        let (lo, hi) = point_bounds(&g.object_points);
        g.object_scale = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt();
    }
}

/// A random rotation about the object's centre (uniform on SO(3) when `full`, about z only
/// otherwise) and a translation with each coordinate uniform in ±`shift` metres.
pub fn random_motion(rng: &mut ChaCha8Rng, full: bool, shift: f64) -> RigidMotion {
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
    RigidMotion { rotation, translation }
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
