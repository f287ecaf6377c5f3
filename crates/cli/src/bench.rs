//! `grasptta bench nets`: timings of the networks' four heavy operations on random weights and
//! inputs, for comparing with the PyTorch reference on the same machine.

use std::time::Instant;

use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clap::{Args, Subcommand};
use grasptta_contactnet::{contact_loss, ContactNet};
use grasptta_grasp_cvae::train::{CvaeObjective, CvaeTrainer};
use grasptta_grasp_cvae::{prior_latents, GraspCvae};
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::training::{Adam, GraspBatch};
use rand::{Rng, SeedableRng};

use crate::presets::Preset;

/// What to benchmark.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// GraspCVAE inference, ContactNet forward, and one training step of each.
    Nets(NetsArgs),
}

/// Options of `bench nets`.
#[derive(Args)]
pub struct NetsArgs {
    /// `reference` (paper widths, N = 3000, reference ContactNet) or `default`.
    #[arg(long, default_value = "reference")]
    preset: String,
    /// Objects per call.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Timed repetitions of each operation after one warm-up (the median is reported).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// `cpu` or `cuda` (needs the `cuda` feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Runs a bench command.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Nets(args) => nets(args),
    }
}

/// Median wall time of `f` over `repeats` runs after a warm-up, milliseconds.
fn time_ms(repeats: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut t: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let s = Instant::now();
            f().map(|_| s.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_>>()?;
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

/// A random batch: objects of ~5 cm radius, hands of random PCA poses beside them, the contact
/// maps those hands give.
fn random_batch(layer: &ManoLayer, b: usize, n: usize, dev: &Device) -> Result<GraspBatch> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let pts: Vec<f32> = (0..b * n * 3).map(|_| rng.random_range(-0.05..0.05)).collect();
    let object = Tensor::from_vec(pts, (b, n, 3), dev)?;
    let scale = grasptta_pointnet::bounding_box_diagonal(&object)?;
    let mut p = vec![0f32; b * 61];
    for row in p.chunks_mut(61) {
        for x in &mut row[13..58] {
            *x = rng.random_range(-0.5..0.5);
        }
        row[58] = 0.06;
    }
    let params = Tensor::from_vec(p, (b, 61), dev)?;
    let hand = layer
        .forward(&grasptta_mano::ManoParams::from_reference_vector(&params)?)?
        .vertices;
    let idx = grasptta_geometry::contact::nearest_indices(&object, &hand)?;
    let sq = grasptta_geometry::contact::nearest_sq_distances(&object, &hand, &idx)?;
    let contact = grasptta_geometry::contact::contact_map(&sq)?;
    Ok(GraspBatch {
        object,
        scale,
        hand,
        params,
        contact,
    })
}

fn nets(args: NetsArgs) -> Result<()> {
    let preset = Preset::named(&args.preset)?;
    let dev = crate::args::device(&args.device)?;
    let model = crate::hand::load_hand(None)?;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
    let n = if preset.contactnet.variant == grasptta_contactnet::Variant::Reference {
        preset.contactnet.object_points
    } else {
        preset.points
    };
    let batch = random_batch(&layer, args.batch, n, &dev)?;
    let cvae_vars = VarMap::new();
    let cvae = GraspCvae::new(VarBuilder::from_varmap(&cvae_vars, DType::F32, &dev), &preset.cvae)?;
    let cn_vars = VarMap::new();
    let cn = ContactNet::new(VarBuilder::from_varmap(&cn_vars, DType::F32, &dev), &preset.contactnet)?;
    let object = batch.object_input()?;
    let z = prior_latents(args.batch, preset.cvae.latent, 0, &dev)?;

    // Inference includes the MANO layer: object → parameters → hand mesh.
    let cvae_inference_ms = time_ms(args.repeats, || {
        let params = cvae.sample(&object, &z)?;
        let hand = layer.forward(&grasptta_mano::ManoParams::from_reference_vector(&params)?)?;
        hand.vertices.sum_all()?.to_scalar::<f32>()?;
        Ok(())
    })?;
    let contactnet_forward_ms = time_ms(args.repeats, || {
        cn.forward_t(&object, Some(&batch.hand), false)?
            .sum_all()?
            .to_scalar::<f32>()?;
        Ok(())
    })?;
    let prior = model.contact_prior_vertices();
    let objective = CvaeObjective::default();
    let trainer = CvaeTrainer {
        net: &cvae,
        layer: &layer,
        prior: &prior,
        objective: &objective,
    };
    // BatchNorm cannot train on one sample: the training steps need a batch of two or more.
    let (cvae_train_step_ms, contactnet_train_step_ms) = if args.batch >= 2 {
        let mut adam = Adam::new(&cvae_vars, 1e-4, |_| true)?;
        let eps = prior_latents(args.batch, preset.cvae.latent, 1, &dev)?;
        let cvae = time_ms(args.repeats, || {
            let losses = trainer.losses(&batch, &eps, true)?;
            adam.backward_step(&losses.total)?;
            Ok(())
        })?;
        let mut adam = Adam::new(&cn_vars, 1e-4, |_| true)?;
        let cn = time_ms(args.repeats, || {
            let pred = cn.forward_t(&object, Some(&batch.hand), true)?;
            adam.backward_step(&contact_loss(&pred, &batch.contact)?)?;
            Ok(())
        })?;
        (Some(cvae), Some(cn))
    } else {
        (None, None)
    };
    let threads = rayon::current_num_threads();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "preset": preset.name,
                "batch": args.batch,
                "points": n,
                "device": args.device,
                "threads": threads,
                "cvae_inference_ms": cvae_inference_ms,
                "contactnet_forward_ms": contactnet_forward_ms,
                "cvae_train_step_ms": cvae_train_step_ms,
                "contactnet_train_step_ms": contactnet_train_step_ms,
            })
        );
    } else {
        println!(
            "preset {}, batch {}, N = {n}, {} ({threads} threads), median of {}:",
            preset.name, args.batch, args.device, args.repeats
        );
        println!("  GraspCVAE inference (with MANO)   {cvae_inference_ms:10.1} ms");
        println!(
            "  ContactNet forward ({:<11})   {contactnet_forward_ms:10.1} ms",
            preset.contactnet.variant.name()
        );
        let show = |t: Option<f64>| t.map_or("    (batch 1)".to_string(), |t| format!("{t:10.1} ms"));
        println!("  GraspCVAE training step           {}", show(cvae_train_step_ms));
        println!("  ContactNet training step          {}", show(contactnet_train_step_ms));
    }
    Ok(())
}
