//! The GraspCVAE must be able to learn: shown the hand, it reconstructs a handful of its
//! training grasps. The first shipped weights never fitted their training set (their rotation
//! error was that of random rotations); this test would have caught it.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_dataset::batches::{place_grasps, to_batch};
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::{Grasp, GraspSet};
use grasptta_grasp_cvae::train::{placement_errors, CvaeObjective, CvaeTrainer, LossSet};
use grasptta_grasp_cvae::{prior_latents, CvaeConfig, GraspCvae};
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::training::{seeded_init, Adam};
use grasptta_pointnet::{ObjectFrame, PointNetConfig};

fn small(channels: usize) -> PointNetConfig {
    PointNetConfig {
        channels,
        stn: true,
        stn_channels: 3,
        stn_widths: [16, 32, 64],
        stn_fc: [64, 32],
        widths: [32, 64, 128],
    }
}

/// Per-vertex RMS (cm) and rotation error (°) of the posterior-mean reconstruction of `k`
/// training grasps (one each of the first `k` objects of data/grasps) after `steps` Adam steps
/// (lr 1e-3, the last third 2.5e-4) on them with `objective`, in `frame`.
fn overfit(objective: &CvaeObjective, frame: ObjectFrame, k: usize, steps: usize) -> (f64, f64) {
    let dev = Device::Cpu;
    let model = grasptta_mano::format::load_hand(None).unwrap();
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev).unwrap();
    let set = GraspSet::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/grasps")).unwrap();
    let mut grasps: Vec<Grasp> = Vec::new();
    for g in set.read_split(Split::Train).unwrap() {
        if grasps.len() < k && grasps.iter().all(|h| h.object_id != g.object_id) {
            grasps.push(g);
        }
    }
    let n = 256;
    place_grasps(&mut grasps, &model, frame, n);
    let batch = to_batch(&grasps, &(0..k).collect::<Vec<_>>(), n, &dev).unwrap();
    let config = CvaeConfig {
        object: small(4),
        hand: small(3),
        encoder: vec![128],
        latent: 16,
        decoder: vec![256, 256],
        params: 61,
    };
    let vars = VarMap::new();
    let net = GraspCvae::new(VarBuilder::from_varmap(&vars, DType::F32, &dev), &config).unwrap();
    seeded_init(&vars, 0).unwrap();
    let mut adam = Adam::new(&vars, 1e-3, |_| true).unwrap();
    let prior = model.contact_prior_vertices();
    let trainer = CvaeTrainer {
        net: &net,
        layer: &layer,
        prior: &prior,
        objective,
    };
    for step in 0..steps {
        // The last third at a quarter of the rate: Adam at 1e-3 alone ends wherever its
        // oscillation happens to be (1e-3 throughout: 0.89 cm after 400 steps, 1.94 after 600).
        if step == 2 * steps / 3 {
            adam.lr = 2.5e-4;
        }
        let eps = prior_latents(k, config.latent, step as u64, &dev).unwrap();
        adam.backward_step(&trainer.losses(&batch, &eps, true).unwrap().total)
            .unwrap();
    }
    // The posterior mean, with BatchNorm on the handful's own statistics (in evaluation mode
    // the running variance of so small a batch is its unbiased one, 8/7 of what training saw).
    let zeros = Tensor::zeros((k, config.latent), DType::F32, &dev).unwrap();
    let out = net
        .forward_t(&batch.object_points().unwrap(), &batch.hand, &zeros, true)
        .unwrap();
    let hand = trainer.hand_of(&out.params).unwrap();
    let per_vertex = (hand - &batch.hand).unwrap().sqr().unwrap().sum(2).unwrap();
    let rms = per_vertex.mean_all().unwrap().to_scalar::<f32>().unwrap().sqrt() as f64 * 100.0;
    let (_, rot) = placement_errors(&out.params, &batch.params).unwrap();
    (rms, rot)
}

#[test]
fn the_cvae_overfits_a_handful_of_training_grasps() {
    // The reconstruction objective: L_base (the contact terms move the hand off its ground
    // truth by design) with a tenth of the default λ_KLD (which trades reconstruction for a
    // latent close to the prior). On the bundled set of 2026-12-15 (curled fingers) it ends at
    // 0.23 cm and 0.3°; with the first weights' λ_θ = 0.1 instead of 200, at 1.88 cm and 25°.
    let d = CvaeObjective::default();
    let objective = CvaeObjective {
        losses: LossSet::Base,
        lambda_kld: d.lambda_kld / 10.0,
        ..d
    };
    let (cm, deg) = overfit(&objective, ObjectFrame::Canonical, 8, 600);
    eprintln!("8 grasps, 600 steps: {cm:.2} cm per vertex, rotation {deg:.1}°");
    assert!(
        cm < 0.5 && deg < 2.0,
        "reconstruction {cm:.2} cm per vertex, rotation {deg:.1}°"
    );
}
