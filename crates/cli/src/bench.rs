//! `grasptta bench nets`: timings of the networks' four heavy operations on random weights and
//! inputs, for comparing with the PyTorch reference on the same machine.

use std::time::Instant;

use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clap::{Args, Subcommand};
use grasptta_contactnet::{contact_loss, ContactNet};
use grasptta_grasp_cvae::train::{CvaeObjective, CvaeTrainer, PriorDraw};
use grasptta_grasp_cvae::{prior_latents, GraspCvae};
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::training::{Adam, GraspBatch};
use rand::{Rng, SeedableRng};

use grasptta_train::Preset;

/// What to benchmark.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// GraspCVAE inference, ContactNet forward, and one training step of each.
    Nets(NetsArgs),
    /// Test-time adaptation: one offline iteration, a whole object, one released-script step.
    Tta(NetsArgs),
    /// The benchmarks CI runs (the MANO layer, both networks, a TTA step, preparation, metrics,
    /// `generate` on three hard meshes), as ratios over calibration kernels timed in the same run.
    Suite(crate::suite::SuiteArgs),
    /// Compares a `bench suite --out` run with the baseline; fails naming each figure that is
    /// slower than the tolerance allows.
    Check(crate::suite::CheckArgs),
    /// Draws the history of runs (each figure relative to the baseline) as a PNG.
    Plot(crate::suite::PlotArgs),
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
        BenchCommand::Tta(args) => tta(args),
        BenchCommand::Suite(args) => crate::suite::suite(args),
        BenchCommand::Check(args) => crate::suite::check(args),
        BenchCommand::Plot(args) => crate::suite::plot(args),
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
    use grasptta_mano::reference_layout as l;
    let mut p = vec![0f32; b * l::LEN];
    for row in p.chunks_mut(l::LEN) {
        for x in &mut row[l::HAND_POSE] {
            *x = rng.random_range(-0.5..0.5);
        }
        row[l::TRANSL.start] = 0.06;
    }
    let params = Tensor::from_vec(p, (b, l::LEN), dev)?;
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
        surface: None,
    })
}

fn nets(args: NetsArgs) -> Result<()> {
    let preset = Preset::named(&args.preset)?;
    let dev = crate::args::device(&args.device)?;
    let model = grasptta_mano::format::load_hand(None)?;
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
    let object = batch.object_points()?;
    let z = prior_latents(args.batch, preset.cvae.latent, 0, &dev)?;

    // Inference includes the MANO layer: object → parameters → hand mesh.
    let cvae_inference_ms = time_ms(args.repeats, || {
        let hand = layer.forward(&cvae.sample(&object, &z)?)?;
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
        prior_draw: PriorDraw::Noise,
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
        say!(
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
        say!(
            "preset {}, batch {}, N = {n}, {} ({threads} threads), median of {}:",
            preset.name,
            args.batch,
            args.device,
            args.repeats
        );
        say!("  GraspCVAE inference (with MANO)   {cvae_inference_ms:10.1} ms");
        say!(
            "  ContactNet forward ({:<11})   {contactnet_forward_ms:10.1} ms",
            preset.contactnet.variant.name()
        );
        let show = |t: Option<f64>| t.map_or("    (batch 1)".to_string(), |t| format!("{t:10.1} ms"));
        say!("  GraspCVAE training step           {}", show(cvae_train_step_ms));
        say!("  ContactNet training step          {}", show(contactnet_train_step_ms));
    }
    Ok(())
}

/// Floating-point operations per sample of what a TTA iteration runs through ContactNet: the
/// hand encoder, the reference fusion's hand columns and the head on the fused rows (the
/// object's branch and, for the paper variant, its local share of the first layer are cached
/// per object).
fn contactnet_step_flop(c: &grasptta_contactnet::ContactNetConfig) -> f64 {
    let pointnet = |p: &grasptta_pointnet::PointNetConfig, rows: f64| {
        let [w1, w2, w3] = p.widths.map(|w| w as f64);
        let mut f = rows * 2.0 * (p.channels as f64 * w1 + w1 * w2 + w2 * w3);
        if p.stn {
            let [s1, s2, s3] = p.stn_widths.map(|w| w as f64);
            f += rows * 2.0 * (3.0 * s1 + s1 * s2 + s2 * s3);
        }
        f
    };
    let v = c.hand_points as f64;
    let n = c.object_points as f64;
    let hand = c.hand.as_ref().map_or(0.0, |h| pointnet(h, v));
    let (g, l) = (c.object.global() as f64, c.object.local() as f64);
    let widths: Vec<f64> = c.head.iter().map(|&w| w as f64).chain(std::iter::once(1.0)).collect();
    let tail: f64 = widths.windows(2).map(|w| w[0] * w[1]).sum();
    match c.variant {
        grasptta_contactnet::Variant::Reference => hand + n * v * l * 2.0 + n * 2.0 * ((g + l) * widths[0] + tail),
        _ => hand + g * widths[0] * 2.0 + n * 2.0 * tail,
    }
}

/// The machine's f32 GEMM rate on a product the size of ContactNet's head, FLOP/s.
fn gemm_rate(rows: usize, inner: usize, out: usize) -> Result<f64> {
    let a = Tensor::rand(-1f32, 1.0, (rows, inner), &Device::Cpu)?;
    let b = Tensor::rand(-1f32, 1.0, (inner, out), &Device::Cpu)?;
    let ms = time_ms(5, || {
        a.matmul(&b)?.sum_all()?.to_scalar::<f32>()?;
        Ok(())
    })?;
    Ok(2.0 * (rows * inner * out) as f64 / (ms * 1e-3))
}

/// `bench tta`: the adaptation's cost on random weights (its arithmetic does not depend on
/// them) and a sphere of N points.
fn tta(args: NetsArgs) -> Result<()> {
    use grasptta_tta::{Adapter, Mode, Networks, TtaConfig};
    let preset = Preset::named(&args.preset)?;
    let dev = crate::args::device(&args.device)?;
    let model = grasptta_mano::format::load_hand(None)?;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
    let prior = model.contact_prior_vertices();
    let mut c = preset.contactnet.clone();
    let n = if c.variant == grasptta_contactnet::Variant::Reference {
        c.object_points
    } else {
        c.object_points = preset.points;
        preset.points
    };
    let cvae_vars = VarMap::new();
    let cvae = GraspCvae::new(VarBuilder::from_varmap(&cvae_vars, DType::F32, &dev), &preset.cvae)?;
    grasptta_pointnet::training::seeded_init(&cvae_vars, 0)?;
    let cn_vars = VarMap::new();
    let cn = ContactNet::new(VarBuilder::from_varmap(&cn_vars, DType::F32, &dev), &c)?;
    grasptta_pointnet::training::seeded_init(&cn_vars, 1)?;
    let sphere = grasptta_geometry::shapes::uv_sphere([0.0; 3], 0.04, 24, 48);
    let object = grasptta_pointnet::ObjectPoints::sample(&sphere, n, 0, DType::F32, &dev)?;
    let run = |mode: Mode, iterations: usize| -> Result<f64> {
        let config = TtaConfig {
            batch: args.batch,
            iterations,
            ..TtaConfig::paper(mode)
        };
        let networks = Networks {
            cvae: &cvae,
            cvae_vars: &cvae_vars,
            contactnet: &cn,
            layer: &layer,
            prior: &prior,
        };
        let mut adapter = Adapter::new(networks, config)?;
        // Released: the batch is the grasps themselves.
        let k = if mode == Mode::Released { args.batch } else { 1 };
        time_ms(args.repeats, || {
            adapter.adapt(&object, None, k, 0)?;
            Ok(())
        })
    };
    let (one, eleven) = (run(Mode::Offline, 1)?, run(Mode::Offline, 11)?);
    let tta_step_ms = (eleven - one) / 10.0;
    let tta_object_s = run(Mode::Offline, 10)? / 1e3;
    let released_step_ms = (run(Mode::Released, 11)? - run(Mode::Released, 1)?) / 10.0;
    let flop = contactnet_step_flop(&c) * args.batch as f64;
    let rate = gemm_rate(n.min(4096) * 4, c.object.global() + c.object.local(), c.head[0])?;
    let achieved = flop / (tta_step_ms * 1e-3);
    let threads = rayon::current_num_threads();
    if args.json {
        say!(
            "{}",
            serde_json::json!({
                "preset": preset.name, "batch": args.batch, "points": n, "device": args.device,
                "threads": threads, "tta_step_ms": tta_step_ms, "tta_object_s": tta_object_s,
                "released_step_ms": released_step_ms, "contactnet_step_gflop": flop / 1e9,
                "gemm_gflops": rate / 1e9, "roofline_fraction": achieved / rate,
            })
        );
    } else {
        say!(
            "preset {}, batch {}, N = {n}, {} ({threads} threads), median of {}:",
            preset.name,
            args.batch,
            args.device,
            args.repeats
        );
        say!("  TTA step (one offline iteration)      {tta_step_ms:10.1} ms");
        say!("  TTA of one object (cascade + 10 it.)  {tta_object_s:10.2} s");
        say!("  released-script step                  {released_step_ms:10.1} ms");
        say!(
            "  ContactNet work per step {:.1} GFLOP: {:.1} GFLOP/s, {:.0} % of the measured GEMM rate ({:.1} GFLOP/s)",
            flop / 1e9,
            achieved / 1e9,
            100.0 * achieved / rate,
            rate / 1e9
        );
    }
    Ok(())
}
