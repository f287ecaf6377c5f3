//! The GraspCVAE must be able to learn: shown the hand, it reconstructs a handful of its
//! training grasps. The first shipped weights never fitted their training set (their rotation
//! error was that of random rotations); this test would have caught it.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_dataset::batches::{place_grasps, to_batch};
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::{Grasp, GraspSet};
use grasptta_grasp_cvae::losses::{hand_centric_loss, penetration_loss, HandCentric, HandObjectDistances};
use grasptta_grasp_cvae::train::{placement_errors, CvaeObjective, CvaeTrainer, LossSet};
use grasptta_grasp_cvae::{prior_latents, CvaeConfig, GraspCvae};
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::training::{seeded_init, Adam, GraspBatch};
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

/// A small seeded GraspCVAE and one batch of `k` training grasps (one each of the first `k`
/// objects of data/grasps) in `frame`, with the hand layer.
struct Handful {
    layer: ManoLayer,
    prior: Vec<u32>,
    batch: GraspBatch,
    vars: VarMap,
    net: GraspCvae,
}

fn handful(frame: ObjectFrame, k: usize) -> Handful {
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
    let prior = model.contact_prior_vertices();
    Handful {
        layer,
        prior,
        batch,
        vars,
        net,
    }
}

impl Handful {
    fn trainer<'a>(&'a self, objective: &'a CvaeObjective) -> CvaeTrainer<'a> {
        CvaeTrainer {
            net: &self.net,
            layer: &self.layer,
            prior: &self.prior,
            objective,
        }
    }
}

/// Per-vertex RMS (cm) and rotation error (°) of the posterior-mean reconstruction of `k`
/// training grasps after `steps` Adam steps (lr 1e-3, the last third 2.5e-4) on them with
/// `objective`, in `frame`.
fn overfit(objective: &CvaeObjective, frame: ObjectFrame, k: usize, steps: usize) -> (f64, f64) {
    let dev = Device::Cpu;
    let h = handful(frame, k);
    let latent = h.net.config().latent;
    let mut adam = Adam::new(&h.vars, 1e-3, |_| true).unwrap();
    let trainer = h.trainer(objective);
    let batch = &h.batch;
    for step in 0..steps {
        // The last third at a quarter of the rate: Adam at 1e-3 alone ends wherever its
        // oscillation happens to be (1e-3 throughout: 0.89 cm after 400 steps, 1.94 after 600).
        if step == 2 * steps / 3 {
            adam.lr = 2.5e-4;
        }
        let eps = prior_latents(k, latent, step as u64, &dev).unwrap();
        adam.backward_step(&trainer.losses(batch, &eps, true).unwrap().total)
            .unwrap();
    }
    // The posterior mean, with BatchNorm on the handful's own statistics (in evaluation mode
    // the running variance of so small a batch is its unbiased one, 8/7 of what training saw).
    let zeros = Tensor::zeros((k, latent), DType::F32, &dev).unwrap();
    let out = h
        .net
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

#[test]
fn the_prior_term_is_the_penetration_and_contact_of_the_grasps_the_prior_decodes() {
    // Computed here from the prior's grasps as generation draws them (`sample`, evaluation
    // mode, the same latents): λ_prior·(λ_p·L_penetr + λ_H·L_H) is what the term adds.
    let h = handful(ObjectFrame::Canonical, 4);
    let eps = prior_latents(4, h.net.config().latent, 3, &Device::Cpu).unwrap();
    let off = CvaeObjective::default();
    // Large enough that the term dominates the total: the difference of two f32 totals of
    // about 2,600 carries rounding of a few 1e-4.
    let lambda_prior = 1000.0;
    let on = CvaeObjective {
        lambda_prior,
        ..off.clone()
    };
    let scalar = |t: Tensor| t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap();
    let total = |o: &CvaeObjective| scalar(h.trainer(o).losses(&h.batch, &eps, false).unwrap().total);
    let added = total(&on) - total(&off);
    let params = h.net.sample(&h.batch.object_points().unwrap(), &eps).unwrap();
    let hand = h.layer.forward(&params).unwrap().vertices;
    let d = HandObjectDistances::new(&h.batch.object, &hand, h.layer.faces(), &h.prior).unwrap();
    let l_p = scalar(penetration_loss(&d, off.penetration).unwrap());
    let threshold_m = off.lh_threshold_m;
    let l_h = scalar(hand_centric_loss(&d, HandCentric::Paper { threshold_m }).unwrap());
    // An untrained decoder puts the hand through the object's centre: both terms are live.
    assert!(l_p > 0.0 && l_h > 0.0, "L_penetr {l_p}, L_H {l_h}");
    let expected = lambda_prior * (off.lambda_p * l_p + off.lambda_h * l_h);
    assert!(
        (added - expected).abs() <= 1e-4 * expected,
        "the term added {added}, expected {expected}"
    );
}
