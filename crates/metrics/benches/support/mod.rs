//! The grasp the metric benchmarks time: the bundled procedural hand in Feix's "sphere" posture
//! holding a 1,980-triangle sphere of radius 3.5 cm, placed so that the most fingers touch it
//! (within 4 mm) with no vertex deeper than 3 mm. Shared by `benches/metrics.rs` and
//! `examples/grasp_set.rs`.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use grasptta_geometry::shapes::uv_sphere;
use grasptta_geometry::Mesh;
use grasptta_mano::lbs::{LayerOptions, ManoLayer, ManoParams, PoseSpace};
use grasptta_mano::procedural::{poses, posture_to_hand_pose};
use grasptta_mano::ManoModel;
use rand::{Rng, SeedableRng};

/// Sphere radius, m.
const RADIUS: f32 = 0.035;

/// The bundled default hand.
pub fn hand_model() -> ManoModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../mano/data/procedural_right.safetensors");
    grasptta_mano::format::load(&path).expect("the bundled hand")
}

fn posed_hand(model: &ManoModel) -> Mesh {
    let (_, posture) = poses::grasp_types()
        .into_iter()
        .find(|(name, _)| *name == "sphere")
        .expect("the sphere grasp type");
    let options = LayerOptions {
        pose_space: PoseSpace::AxisAngle,
        ..LayerOptions::reference()
    };
    let layer = ManoLayer::new(model, options, DType::F64, &Device::Cpu).expect("layer");
    let mut params =
        ManoParams::zeros(1, model.num_betas, PoseSpace::AxisAngle, DType::F64, &Device::Cpu).expect("params");
    params.hand_pose = Tensor::from_slice(&posture_to_hand_pose(&posture), (1, 45), &Device::Cpu).expect("pose");
    let out = layer.forward(&params).expect("forward");
    out.to_meshes(layer.faces()).expect("mesh").remove(0)
}

/// (object, hand): the sphere and the hand holding it, metres.
pub fn sphere_grasp(model: &ManoModel) -> (Mesh, Mesh) {
    let hand = posed_hand(model);
    let palm = &model.regions["palm"];
    let mut c = [0f32; 3];
    for &i in palm {
        for (ck, vk) in c.iter_mut().zip(hand.vertices[i as usize]) {
            *ck += vk / palm.len() as f32;
        }
    }
    // Grid search over centres in front of the palm (−y), scored analytically on the sphere.
    let mut best = (0, 0, [0f32; 3]);
    for n in 0..41 * 41 * 41 {
        let [i, j, k] = [n % 41, (n / 41) % 41, n / (41 * 41)].map(|x| x as f32);
        let centre = [
            c[0] - 0.02 + 0.002 * i,
            c[1] - 0.06 + 0.0015 * j,
            c[2] - 0.04 + 0.002 * k,
        ];
        let gap = |v: &[f32; 3]| (0..3).map(|a| (v[a] - centre[a]).powi(2)).sum::<f32>().sqrt() - RADIUS;
        if hand.vertices.iter().any(|v| gap(v) < -0.003) {
            continue;
        }
        let fingers = model
            .fingers
            .values()
            .filter(|ids| ids.iter().any(|&q| gap(&hand.vertices[q as usize]) < 0.004))
            .count();
        let touching = hand.vertices.iter().filter(|v| gap(v) < 0.004).count();
        if (fingers, touching) > (best.0, best.1) {
            best = (fingers, touching, centre);
        }
    }
    (uv_sphere(best.2, RADIUS, 23, 45), hand)
}

/// `hand` shifted by up to ±4 mm per axis (seeded): distinct grasps of the same object.
pub fn jittered(hand: &Mesh, seed: u64) -> Mesh {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let shift: [f32; 3] = [0; 3].map(|_| rng.random_range(-0.004..0.004));
    let mut out = hand.clone();
    for v in &mut out.vertices {
        for (x, s) in v.iter_mut().zip(shift) {
            *x += s;
        }
    }
    out
}
