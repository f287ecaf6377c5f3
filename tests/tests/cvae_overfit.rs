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
use grasptta_grasp_cvae::train::{placement_errors, CvaeObjective, CvaeTrainer, LossSet, PriorDraw};
use grasptta_grasp_cvae::{prior_latents, CvaeConfig, GraspCvae, LatentCodes, CODE_NEIGHBOURS};
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::training::{seeded_init, Adam, GraspBatch};
use grasptta_pointnet::{ObjectFrame, PointNetConfig};
use grasptta_tests::{fit_handful, max_abs_diff, small_pointnet};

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
    handful_with(frame, k, grasptta_mano::reference_layout::LEN, 3)
}

/// [`handful`] with a decoder of `params` outputs (61: axis-angle, 64: 6-D rotation) and a
/// hand encoder of `hand_channels` (3, or 6 with the vertex template).
fn handful_with(frame: ObjectFrame, k: usize, params: usize, hand_channels: usize) -> Handful {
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
        object: small_pointnet(4),
        hand: PointNetConfig {
            channels: hand_channels,
            ..small_pointnet(3)
        },
        encoder: vec![128],
        latent: 16,
        decoder: vec![256, 256],
        params,
    };
    let vars = VarMap::new();
    let net = GraspCvae::new(VarBuilder::from_varmap(&vars, DType::F32, &dev), &config).unwrap();
    seeded_init(&vars, 0).unwrap();
    if hand_channels == 6 {
        let template = Tensor::from_slice(&model.v_template, (model.num_vertices(), 3), &dev).unwrap();
        GraspCvae::set_vertex_template(&vars, &template).unwrap();
    }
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
            prior_draw: PriorDraw::Noise,
        }
    }
}

/// Per-vertex RMS (cm) and rotation error (°) of the posterior-mean reconstruction of `k`
/// training grasps after `steps` Adam steps (lr 1e-3, the last third 2.5e-4) on them with
/// `objective`, in `frame`.
fn overfit(objective: &CvaeObjective, frame: ObjectFrame, k: usize, steps: usize) -> (f64, f64) {
    overfit_with(objective, frame, k, steps, grasptta_mano::reference_layout::LEN)
}

/// [`overfit`] with a decoder of `params` outputs.
fn overfit_with(objective: &CvaeObjective, frame: ObjectFrame, k: usize, steps: usize, params: usize) -> (f64, f64) {
    let dev = Device::Cpu;
    let h = handful_with(frame, k, params, 3);
    let latent = h.net.config().latent;
    let trainer = h.trainer(objective);
    let batch = &h.batch;
    fit_handful(&h.vars, steps, |step| {
        let eps = prior_latents(k, latent, step as u64, &dev).unwrap();
        trainer.losses(batch, &eps, true).unwrap().total
    });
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
    let reference = h.net.hand_params(&out.params).unwrap().to_reference_vector().unwrap();
    let (_, rot) = placement_errors(&reference, &batch.params).unwrap();
    (rms, rot)
}

/// The reconstruction objective: L_base (the contact terms move the hand off its ground truth
/// by design) with a tenth of the default λ_KLD (which trades reconstruction for a latent close
/// to the prior).
fn reconstruction_objective() -> CvaeObjective {
    let d = CvaeObjective::default();
    CvaeObjective {
        losses: LossSet::Base,
        lambda_kld: d.lambda_kld / 10.0,
        ..d
    }
}

#[test]
fn the_cvae_overfits_a_handful_of_training_grasps() {
    // On the bundled set of 2026-12-15 (curled fingers) it ends at 0.23 cm and 0.3°; with the
    // first weights' λ_θ = 0.1 instead of 200, at 1.88 cm and 25°.
    let (cm, deg) = overfit(&reconstruction_objective(), ObjectFrame::Canonical, 8, 600);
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

#[test]
fn with_prior_codes_the_prior_terms_decode_the_code_of_the_nearest_object_features() {
    // Two groups of CODE_NEIGHBOURS codes, one code each: a group whose features are the
    // batch's own object features (train mode, as the trainer sees them) and one whose are
    // 1000 away. In training every item draws the near group's code, so the prior terms are
    // those of decoding that code from the noise, whichever group is near; in validation
    // they stay the noise's.
    let h = handful(ObjectFrame::Canonical, 4);
    let dev = Device::Cpu;
    let latent = h.net.config().latent;
    // With the touch term, which is live for a hand off the object as well.
    let objective = CvaeObjective {
        lambda_prior: 1.0,
        lambda_prior_touch: 1.0,
        ..CvaeObjective::default()
    };
    let eps = prior_latents(4, latent, 3, &dev).unwrap();
    let own = h.net.object_feature(&h.batch.object_points().unwrap(), true).unwrap();
    let m = CODE_NEIGHBOURS / 4;
    let near = own.repeat((m, 1)).unwrap();
    let far = (&near + 1000.0).unwrap();
    let (a, b) = (
        prior_latents(1, latent, 5, &dev).unwrap(),
        prior_latents(1, latent, 6, &dev).unwrap(),
    );
    let group = |z: &Tensor| z.repeat((4 * m, 1)).unwrap();
    let prior_terms = |draw: PriorDraw, eps: &Tensor, train: bool| -> Vec<(&'static str, f64)> {
        let trainer = CvaeTrainer {
            prior_draw: draw,
            ..h.trainer(&objective)
        };
        let l = trainer.losses(&h.batch, eps, train).unwrap();
        l.terms.into_iter().filter(|(n, _)| n.starts_with("prior_")).collect()
    };
    let with_codes = |features: Tensor, train: bool| {
        let codes = LatentCodes {
            codes: Tensor::cat(&[group(&a), group(&b)], 0).unwrap(),
            features,
        };
        prior_terms(PriorDraw::Codes { codes: &codes, seed: 1 }, &eps, train)
    };
    let a_near = with_codes(Tensor::cat(&[&near, &far], 0).unwrap(), true);
    let b_near = with_codes(Tensor::cat(&[&far, &near], 0).unwrap(), true);
    let (of_a, of_b) = (
        prior_terms(PriorDraw::Noise, &a.repeat((4, 1)).unwrap(), true),
        prior_terms(PriorDraw::Noise, &b.repeat((4, 1)).unwrap(), true),
    );
    assert_eq!(a_near.len(), 3, "{a_near:?}");
    assert_eq!(a_near, of_a);
    assert_eq!(b_near, of_b);
    assert_ne!(of_a, of_b, "the two codes give the same prior terms");
    let validation = with_codes(Tensor::cat(&[&near, &far], 0).unwrap(), false);
    assert_eq!(validation, prior_terms(PriorDraw::Noise, &eps, false));
}

#[test]
fn a_six_d_rotation_output_is_learnt_from_the_vertices_alone() {
    // The paper's λ_θ = 0.1, where the vertex term has to find the global rotation. Through
    // axis-angle the same network and steps stop at a compromise: 1.88 cm and 25° (the test
    // above's comment); the 6-D form has no jump at π to straddle: 0.56 cm and 3.1°.
    let objective = CvaeObjective {
        lambda_theta: 0.1,
        ..reconstruction_objective()
    };
    let six_d = grasptta_grasp_cvae::model::six_d_layout::LEN;
    let (cm, deg) = overfit_with(&objective, ObjectFrame::Canonical, 8, 600, six_d);
    eprintln!("6-D rotation, λ_θ 0.1, 8 grasps, 600 steps: {cm:.2} cm per vertex, rotation {deg:.1}°");
    assert!(
        cm < 1.0 && deg < 5.0,
        "reconstruction {cm:.2} cm per vertex, rotation {deg:.1}°"
    );
}

#[test]
fn a_six_d_networks_hands_keep_their_shape_in_the_reference_layout() {
    // Generation writes the reference's 61-D vectors (axis-angle, converted outside the
    // graph); they must pose the hands the 6-D outputs posed, for rotations of any angle.
    let h = handful_with(
        ObjectFrame::Canonical,
        2,
        grasptta_grasp_cvae::model::six_d_layout::LEN,
        3,
    );
    let dev = Device::Cpu;
    // Seeded: unseeded outputs failed one run in ten (up to 2.5 mm) before the axis-angle
    // conversion handled angles near π.
    let outputs = (prior_latents(64, 64, 7, &dev).unwrap() * 0.5).unwrap();
    let params = h.net.hand_params(&outputs).unwrap();
    let reference = params.to_reference_vector().unwrap();
    let direct = h.layer.forward(&params).unwrap().vertices;
    let via = h
        .layer
        .forward(&grasptta_mano::ManoParams::from_reference_vector(&reference).unwrap())
        .unwrap()
        .vertices;
    let worst = max_abs_diff(&direct, &via);
    assert!(worst < 1e-5, "{worst} m");
}

#[test]
fn axis_angle_weights_start_a_six_d_network_with_the_same_hands_at_the_identity_rotation() {
    let aa = handful(ObjectFrame::Canonical, 4);
    let mut tensors: std::collections::HashMap<String, Tensor> = aa
        .vars
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap()))
        .collect();
    grasptta_grasp_cvae::axis_angle_to_six_d(&mut tensors).unwrap();
    let six = handful_with(
        ObjectFrame::Canonical,
        4,
        grasptta_grasp_cvae::model::six_d_layout::LEN,
        3,
    );
    for (name, var) in six.vars.data().lock().unwrap().iter() {
        var.set(&tensors[name]).unwrap();
    }
    let dev = Device::Cpu;
    let z = prior_latents(4, aa.net.config().latent, 7, &dev).unwrap();
    let objects = aa.batch.object_points().unwrap();
    let a = aa.net.sample(&objects, &z).unwrap();
    let b = six.net.sample(&objects, &z).unwrap();
    assert!(max_abs_diff(&a.betas, &b.betas) < 1e-6);
    assert!(max_abs_diff(&a.hand_pose, &b.hand_pose) < 1e-6);
    assert!(max_abs_diff(&a.transl, &b.transl) < 1e-6);
    let identity = Tensor::new(&[[1f32, 0., 0., 0., 1., 0., 0., 0., 1.]], &dev)
        .unwrap()
        .repeat((4, 1))
        .unwrap();
    assert!(max_abs_diff(&b.global_orient, &identity) < 1e-6);
    // The axis-angle network's rotations were not the identity: the rows did move.
    assert!(max_abs_diff(&a.global_orient, &Tensor::zeros((4, 3), DType::F32, &dev).unwrap()) > 1e-3);
}

#[test]
fn only_a_hand_encoder_with_the_vertex_template_knows_which_vertex_is_which() {
    // PointNet is blind to the order of its points: shuffling the hand's vertices leaves the
    // bare encoder's posterior as it was, and changes the template-reading one's.
    let dev = Device::Cpu;
    let mut order: Vec<u32> = (0..778).collect();
    order.reverse();
    let order = Tensor::new(order.as_slice(), &dev).unwrap();
    for channels in [3, 6] {
        let h = handful_with(
            ObjectFrame::Canonical,
            2,
            grasptta_mano::reference_layout::LEN,
            channels,
        );
        let f_o = h.net.object_feature(&h.batch.object_points().unwrap(), false).unwrap();
        let mu = |hand: &Tensor| h.net.encode(hand, &f_o, false).unwrap().0;
        let shuffled = h.batch.hand.index_select(&order, 1).unwrap();
        let d = max_abs_diff(&mu(&h.batch.hand), &mu(&shuffled));
        // Untrained and in evaluation mode the features are small: 7e-4 with the template.
        if channels == 3 {
            assert!(d < 1e-6, "bare encoder moved by {d}");
        } else {
            assert!(d > 1e-4, "template encoder moved by only {d}");
        }
    }
    // The template is not trained.
    let h = handful_with(ObjectFrame::Canonical, 4, grasptta_mano::reference_layout::LEN, 6);
    let template = || {
        let data = h.vars.data().lock().unwrap();
        data[grasptta_grasp_cvae::VERTEX_TEMPLATE].as_tensor().copy().unwrap()
    };
    let before = template();
    let objective = CvaeObjective::default();
    let mut adam = Adam::new(&h.vars, 1e-2, |_| true).unwrap();
    let eps = prior_latents(4, h.net.config().latent, 0, &dev).unwrap();
    adam.backward_step(&h.trainer(&objective).losses(&h.batch, &eps, true).unwrap().total)
        .unwrap();
    let moved = max_abs_diff(&template(), &before);
    assert_eq!(moved, 0.0);
}
