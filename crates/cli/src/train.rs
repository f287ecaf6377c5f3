//! `grasptta train cvae|contactnet`: Adam on the paper's schedule over grasp sets, with
//! validation each epoch, a CSV log, PNG loss curves, an atomic checkpoint each epoch,
//! `--resume`, and a NaN guard.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clap::Args;
use grasptta_contactnet::{contact_loss, noisy_pose, ContactNet, ContactNetConfig, Variant};
use grasptta_dataset::batches::epoch_batches;
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::{Grasp, GraspSet, HandRef};
use grasptta_grasp_cvae::losses::Penetration;
use grasptta_grasp_cvae::train::{CvaeObjective, CvaeTrainer, LossSet};
use grasptta_grasp_cvae::{prior_latents, CvaeConfig, GraspCvae};
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel, ManoParams};
use grasptta_metrics::report::{write_curves_png, Curve};
use grasptta_pointnet::checkpoint::{save_safetensors, write_atomic};
use grasptta_pointnet::training::{
    load_training_checkpoint, save_training_checkpoint, seeded_init, Adam, GraspBatch, Schedule,
};
use serde::{Deserialize, Serialize};

use crate::presets::Preset;

/// Options of `train`.
#[derive(Args)]
pub struct TrainArgs {
    /// `cvae` (GraspCVAE) or `contactnet`.
    #[arg(value_parser = ["cvae", "contactnet"])]
    net: String,
    /// Grasp set folders (from `grasptta synth` or `convert`); repeat to train on several.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// `default` (sized for two CPU cores) or `reference` (the paper's widths, N = 3000, batch 128).
    #[arg(long, default_value = "default")]
    preset: String,
    /// Output folder: checkpoint.safetensors (resumable), weights.safetensors + config.json
    /// (the network), log.csv, loss.png.
    #[arg(long)]
    out: PathBuf,
    /// Epochs (preset: default 20, reference 100).
    #[arg(long)]
    epochs: Option<usize>,
    /// Initial learning rate (preset: default 5e-4, reference 1e-4).
    #[arg(long)]
    lr: Option<f64>,
    /// Epochs at which the learning rate halves, comma-separated (default 10,15,18; reference 30,60,80,90).
    #[arg(long, value_delimiter = ',')]
    halve_at: Option<Vec<usize>>,
    /// Batch size (preset: default 32, reference 128).
    #[arg(long)]
    batch: Option<usize>,
    /// Object points per grasp, the first N of each stored cloud (preset: default 1024, reference 3000).
    #[arg(long)]
    points: Option<usize>,
    /// Use only the first K training grasps (quick runs).
    #[arg(long)]
    limit: Option<usize>,
    /// Seed of the initial weights, the batch order, the posterior noise and the pose noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Continue from OUT/checkpoint.safetensors (same options; --epochs may be raised).
    #[arg(long)]
    resume: bool,
    /// `cpu` or `cuda` (build with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Hand model the sets were made with (default: the bundled procedural hand).
    #[arg(long)]
    hand: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// GraspCVAE: terms beyond L_base (paper Table 2): base, base+h or base+h+o.
    #[arg(long, default_value = "base+h+o")]
    losses: String,
    /// GraspCVAE: L_H as the paper defines it (`paper`) or towards the ground truth's contacts (`gt`).
    #[arg(long, default_value = "paper", value_parser = ["paper", "gt"])]
    lh: String,
    /// GraspCVAE: L_O on contact maps (`map`) or on distances (`dist`).
    #[arg(long, default_value = "map", value_parser = ["map", "dist"])]
    lo: String,
    /// GraspCVAE: L_penetr as a sum over penetrating points (`sum`, SPEC) or their mean (`mean`).
    #[arg(long, default_value = "sum", value_parser = ["sum", "mean"])]
    penetration: String,
    /// GraspCVAE: λ_V (default 20).
    #[arg(long)]
    lambda_v: Option<f64>,
    /// GraspCVAE: λ_θ (paper 0.1).
    #[arg(long)]
    lambda_theta: Option<f64>,
    /// GraspCVAE: λ_β (paper 0.1).
    #[arg(long)]
    lambda_beta: Option<f64>,
    /// GraspCVAE: λ_KLD (default 0.05).
    #[arg(long)]
    lambda_kld: Option<f64>,
    /// GraspCVAE: λ_p (paper 5).
    #[arg(long)]
    lambda_p: Option<f64>,
    /// GraspCVAE: λ_H (paper 1500).
    #[arg(long)]
    lambda_h: Option<f64>,
    /// GraspCVAE: λ_O (paper 100).
    #[arg(long)]
    lambda_o: Option<f64>,
    /// ContactNet: paper, reference, object-only or global-only (preset: default paper, reference reference).
    #[arg(long)]
    variant: Option<String>,
    /// ContactNet: standard deviation of Gaussian noise added to the 45 PCA pose coefficients
    /// of the input hand (the target map stays the ground truth's), for TTA-noise.
    #[arg(long, default_value_t = 0.0)]
    pose_noise: f64,
}

/// Everything that fixes a run; stored in the checkpoint and config.json, compared on `--resume`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunOptions {
    /// `cvae` or `contactnet`.
    pub net: String,
    /// Preset name.
    pub preset: String,
    /// GraspCVAE architecture (for `cvae`).
    pub cvae: Option<CvaeConfig>,
    /// ContactNet architecture (for `contactnet`).
    pub contactnet: Option<ContactNetConfig>,
    /// Object points N.
    pub points: usize,
    /// Batch size.
    pub batch: usize,
    /// Learning-rate schedule.
    pub schedule: Schedule,
    /// GraspCVAE objective.
    pub objective: Option<CvaeObjective>,
    /// ContactNet input pose noise (PCA units).
    pub pose_noise: f64,
    /// Seed.
    pub seed: u64,
    /// Training-grasp limit.
    pub limit: Option<usize>,
    /// The data folders.
    pub data: Vec<PathBuf>,
    /// The hand model.
    pub hand: HandRef,
}

/// One epoch's log row: epoch, learning rate, seconds, then named training and validation values.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LogRow {
    epoch: usize,
    lr: f64,
    seconds: f64,
    values: Vec<(String, f64)>,
}

/// What a checkpoint's metadata holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainingState {
    options: RunOptions,
    epochs_done: usize,
    log: Vec<LogRow>,
}

fn run_options(args: &TrainArgs, model: &ManoModel) -> Result<RunOptions> {
    let preset = Preset::named(&args.preset)?;
    let schedule = Schedule {
        epochs: args.epochs.unwrap_or(preset.schedule.epochs),
        lr: args.lr.unwrap_or(preset.schedule.lr),
        halve_at: args.halve_at.clone().unwrap_or(preset.schedule.halve_at.clone()),
    };
    let points = args.points.unwrap_or(preset.points);
    let (cvae, contactnet, objective) = if args.net == "cvae" {
        let losses = LossSet::parse(&args.losses)
            .with_context(|| format!("--losses '{}': use base, base+h or base+h+o", args.losses))?;
        let d = CvaeObjective::default();
        let objective = CvaeObjective {
            lambda_v: args.lambda_v.unwrap_or(d.lambda_v),
            lambda_theta: args.lambda_theta.unwrap_or(d.lambda_theta),
            lambda_beta: args.lambda_beta.unwrap_or(d.lambda_beta),
            lambda_kld: args.lambda_kld.unwrap_or(d.lambda_kld),
            lambda_p: args.lambda_p.unwrap_or(d.lambda_p),
            lambda_h: args.lambda_h.unwrap_or(d.lambda_h),
            lambda_o: args.lambda_o.unwrap_or(d.lambda_o),
            losses,
            lh_gt: args.lh == "gt",
            lo_dist: args.lo == "dist",
            penetration: if args.penetration == "mean" {
                Penetration::Mean
            } else {
                Penetration::Sum
            },
            ..d
        };
        (Some(preset.cvae), None, Some(objective))
    } else {
        let mut c = preset.contactnet;
        if let Some(v) = &args.variant {
            let variant = Variant::parse(v)
                .with_context(|| format!("--variant '{v}': use paper, reference, object-only or global-only"))?;
            c.variant = variant;
            c.hand = match variant {
                Variant::ObjectOnly => None,
                _ => c.hand.or_else(|| {
                    Some(grasptta_pointnet::PointNetConfig {
                        channels: 3,
                        ..c.object.clone()
                    })
                }),
            };
        }
        if c.variant == Variant::Reference {
            c.object_points = points;
            c.hand_points = model.num_vertices();
        }
        (None, Some(c), None)
    };
    if args.pose_noise < 0.0 || !args.pose_noise.is_finite() {
        bail!("--pose-noise must be a non-negative number");
    }
    Ok(RunOptions {
        net: args.net.clone(),
        preset: args.preset.clone(),
        cvae,
        contactnet,
        points,
        batch: args.batch.unwrap_or(preset.batch).max(2),
        schedule,
        objective,
        pose_noise: args.pose_noise,
        seed: args.seed,
        limit: args.limit,
        data: args.data.clone(),
        hand: HandRef::of(model)?,
    })
}

/// The training and validation grasps of every set, checked against the hand and N.
fn read_grasps(options: &RunOptions) -> Result<(Vec<Grasp>, Vec<Grasp>)> {
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for dir in &options.data {
        let set = GraspSet::open(dir)?;
        if set.manifest.hand.sha256 != options.hand.sha256 {
            bail!(
                "{}: made with the hand '{}' ({}…), not the one given ('{}'); pass --hand with the set's hand",
                dir.display(),
                set.manifest.hand.name,
                &set.manifest.hand.sha256[..12],
                options.hand.name
            );
        }
        if set.manifest.points_per_object < options.points {
            bail!(
                "{}: holds {} points per object, fewer than --points {}",
                dir.display(),
                set.manifest.points_per_object,
                options.points
            );
        }
        train.extend(set.read_split(Split::Train)?);
        val.extend(set.read_split(Split::Val)?);
    }
    if let Some(k) = options.limit {
        train.truncate(k);
    }
    if train.len() < 2 {
        bail!("fewer than two training grasps in {:?}", options.data);
    }
    Ok((train, val))
}

/// Stacks grasps `ids` into tensors on `dev`, keeping the first `n` object points.
fn to_batch(grasps: &[Grasp], ids: &[usize], n: usize, dev: &Device) -> Result<GraspBatch> {
    let b = ids.len();
    let v = grasps[ids[0]].hand_vertices.len();
    let mut object: Vec<f32> = Vec::with_capacity(b * n * 3);
    let mut hand: Vec<f32> = Vec::with_capacity(b * v * 3);
    let mut params = Vec::with_capacity(b * 61);
    let mut contact = Vec::with_capacity(b * n);
    let mut scale = Vec::with_capacity(b);
    for &i in ids {
        let g = &grasps[i];
        object.extend(g.object_points[..n].iter().flatten());
        hand.extend(g.hand_vertices.iter().flatten());
        params.extend_from_slice(&g.mano_params);
        contact.extend_from_slice(&g.contact_map[..n]);
        scale.push(g.object_scale);
    }
    Ok(GraspBatch {
        object: Tensor::from_vec(object, (b, n, 3), dev)?,
        scale: Tensor::from_vec(scale, b, dev)?,
        hand: Tensor::from_vec(hand, (b, v, 3), dev)?,
        params: Tensor::from_vec(params, (b, 61), dev)?,
        contact: Tensor::from_vec(contact, (b, n), dev)?,
    })
}

/// The network being trained.
enum Trainee {
    Cvae(GraspCvae),
    Contact(ContactNet),
}

/// Seed of one batch's noise.
fn batch_seed(seed: u64, epoch: usize, batch: usize) -> u64 {
    seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ ((epoch as u64) << 32) ^ batch as u64
}

struct Step<'a> {
    options: &'a RunOptions,
    layer: &'a ManoLayer,
    /// The hand model's contact-prior vertex ids.
    prior: Vec<u32>,
}

impl Step<'_> {
    /// The loss of one batch and its logged terms; `train` selects training mode (posterior
    /// noise, BatchNorm batch statistics, pose noise).
    fn losses(
        &self,
        net: &Trainee,
        batch: &GraspBatch,
        seed: u64,
        train: bool,
    ) -> Result<(Tensor, Vec<(&'static str, f64)>)> {
        match net {
            Trainee::Cvae(cvae) => {
                let trainer = CvaeTrainer {
                    net: cvae,
                    layer: self.layer,
                    prior: &self.prior,
                    objective: self.options.objective.as_ref().expect("cvae objective"),
                };
                let b = batch.len();
                let latent = cvae.config().latent;
                // Validation decodes the posterior mean.
                let eps = if train {
                    prior_latents(b, latent, seed, batch.object.device())?
                } else {
                    Tensor::zeros((b, latent), DType::F32, batch.object.device())?
                };
                let l = trainer.losses(batch, &eps, train)?;
                let mut terms = l.terms;
                if !train {
                    let (touch, inside) = trainer.prior_contact(batch, seed, 0.005)?;
                    terms.push(("prior_touch", touch));
                    terms.push(("prior_inside", inside));
                }
                Ok((l.total, terms))
            }
            Trainee::Contact(cn) => {
                let hand = if train && self.options.pose_noise > 0.0 {
                    self.noisy_hand(batch, seed)?
                } else {
                    batch.hand.clone()
                };
                let pred = cn.forward_t(&batch.object_points()?, Some(&hand), train)?;
                let loss = contact_loss(&pred, &batch.contact)?;
                let mae = (&pred - &batch.contact)?.abs()?.mean_all()?.to_scalar::<f32>()? as f64;
                let l = loss.to_scalar::<f32>()? as f64;
                Ok((loss, vec![("loss", l), ("mae", mae)]))
            }
        }
    }

    /// The ground-truth hands with Gaussian noise (σ = pose_noise) on the 45 PCA coefficients.
    fn noisy_hand(&self, batch: &GraspBatch, seed: u64) -> Result<Tensor> {
        let params = noisy_pose(&batch.params, self.options.pose_noise, seed ^ 0x5eed)?;
        Ok(self
            .layer
            .forward(&ManoParams::from_reference_vector(&params)?)?
            .vertices)
    }
}

/// Weighted means of logged terms over batches.
#[derive(Default)]
struct Means {
    sums: Vec<(&'static str, f64)>,
    weight: f64,
}

impl Means {
    fn add(&mut self, terms: &[(&'static str, f64)], w: f64) {
        for (name, v) in terms {
            match self.sums.iter_mut().find(|(n, _)| n == name) {
                Some(entry) => entry.1 += v * w,
                None => self.sums.push((name, v * w)),
            }
        }
        self.weight += w;
    }

    fn get(&self, prefix: &str) -> Vec<(String, f64)> {
        self.sums
            .iter()
            .map(|(n, s)| (format!("{prefix}{n}"), s / self.weight.max(1e-12)))
            .collect()
    }
}

/// Runs `train`.
pub fn run(args: TrainArgs) -> Result<()> {
    let dev = crate::args::device(&args.device)?;
    let model = grasptta_mano::format::load_hand(args.hand.as_deref())?;
    let options = run_options(&args, &model)?;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
    let (train, val) = read_grasps(&options)?;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let net = match (&options.cvae, &options.contactnet) {
        (Some(c), _) => Trainee::Cvae(GraspCvae::new(vb, c)?),
        (_, Some(c)) => Trainee::Contact(ContactNet::new(vb, c)?),
        _ => unreachable!("one architecture is set"),
    };
    seeded_init(&varmap, options.seed)?;
    let mut adam = Adam::new(&varmap, options.schedule.lr, |_| true)?;
    let ckpt_path = args.out.join("checkpoint.safetensors");
    let mut state = TrainingState {
        options: options.clone(),
        epochs_done: 0,
        log: Vec::new(),
    };
    if args.resume {
        if !ckpt_path.exists() {
            bail!("--resume: no {} to resume from", ckpt_path.display());
        }
        let saved: TrainingState = serde_json::from_str(&load_training_checkpoint(&ckpt_path, &varmap, &mut adam)?)
            .with_context(|| format!("{}: unreadable training state", ckpt_path.display()))?;
        // Only the number of epochs may change: a finished run can be extended.
        let comparable = RunOptions {
            schedule: Schedule {
                epochs: options.schedule.epochs,
                ..saved.options.schedule.clone()
            },
            ..saved.options.clone()
        };
        if comparable != options {
            bail!(
                "--resume: {} was trained with other options; rerun with the same flags (only --epochs may change; saved: {})",
                ckpt_path.display(),
                serde_json::to_string(&saved.options)?
            );
        }
        state = TrainingState {
            options: options.clone(),
            ..saved
        };
        eprintln!("resuming after epoch {}", state.epochs_done);
    } else if ckpt_path.exists() {
        bail!(
            "{} exists: pass --resume to continue it, or choose another --out",
            ckpt_path.display()
        );
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let ctx = Step {
        options: &options,
        layer: &layer,
        prior: model.contact_prior_vertices(),
    };
    let epochs = options.schedule.epochs;
    let per_epoch = train.len() as u64;
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(per_epoch * (epochs - state.epochs_done.min(epochs)) as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} samples, {msg}, ETA {eta}")
            .expect("valid template"),
    );
    eprintln!(
        "training {} ({} preset) on {} grasps, validating on {}, N = {}, batch {}, {} epochs",
        options.net,
        options.preset,
        train.len(),
        val.len(),
        options.points,
        options.batch,
        epochs
    );
    let run_start = Instant::now();
    let mut samples_done = 0u64;
    for epoch in state.epochs_done..epochs {
        let start = Instant::now();
        adam.lr = options.schedule.lr_at(epoch);
        let mut means = Means::default();
        // BatchNorm needs two samples: a last batch of one is left out.
        let batches: Vec<Vec<usize>> = epoch_batches(train.len(), options.batch, options.seed, epoch as u64)
            .into_iter()
            .filter(|b| b.len() >= 2)
            .collect();
        for (i, ids) in batches.iter().enumerate() {
            let batch = to_batch(&train, ids, options.points, &dev)?;
            let (loss, terms) = ctx.losses(&net, &batch, batch_seed(options.seed, epoch, i), true)?;
            if terms.iter().any(|(_, v)| !v.is_finite()) {
                bar.abandon();
                bail!(
                    "the loss is not finite at epoch {} batch {} ({}); nothing of this epoch was saved. \
                     Lower --lr or check the data; {}",
                    epoch + 1,
                    i + 1,
                    terms
                        .iter()
                        .map(|(n, v)| format!("{n} {v:.4e}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                    if state.epochs_done > 0 {
                        format!("--resume continues from epoch {}", state.epochs_done)
                    } else {
                        "no checkpoint was written yet".into()
                    }
                );
            }
            adam.backward_step(&loss)?;
            means.add(&terms, ids.len() as f64);
            samples_done += ids.len() as u64;
            bar.inc(ids.len() as u64);
            let rate = samples_done as f64 / run_start.elapsed().as_secs_f64();
            bar.set_message(format!(
                "epoch {}/{epochs}, loss {:.4}, {rate:.1} samples/s",
                epoch + 1,
                terms[0].1
            ));
        }
        let mut values = means.get("train_");
        if val.len() >= 2 {
            let mut vmeans = Means::default();
            for (i, ids) in (0..val.len()).collect::<Vec<_>>().chunks(options.batch).enumerate() {
                let batch = to_batch(&val, ids, options.points, &dev)?;
                let (_, terms) = ctx.losses(&net, &batch, batch_seed(options.seed ^ 0xa11, 0, i), false)?;
                vmeans.add(&terms, ids.len() as f64);
            }
            values.extend(vmeans.get("val_"));
        }
        let row = LogRow {
            epoch: epoch + 1,
            lr: adam.lr,
            seconds: start.elapsed().as_secs_f64(),
            values,
        };
        let line = format!(
            "epoch {:>3}: {}",
            row.epoch,
            row.values
                .iter()
                .map(|(n, v)| format!("{n} {v:.4}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        // A hidden bar (--quiet) prints nothing: the epoch lines still go to stderr.
        if args.quiet {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
        state.log.push(row);
        state.epochs_done = epoch + 1;
        save_training_checkpoint(&ckpt_path, &varmap, &adam, &serde_json::to_string(&state)?)?;
        write_outputs(&args.out, &state, &varmap)?;
    }
    bar.finish_and_clear();
    eprintln!(
        "done: {} epochs in {:.0} s → {}",
        state.epochs_done,
        run_start.elapsed().as_secs_f64(),
        args.out.join("weights.safetensors").display()
    );
    Ok(())
}

/// weights.safetensors, config.json, log.csv and loss.png of the state so far.
fn write_outputs(out: &Path, state: &TrainingState, varmap: &VarMap) -> Result<()> {
    save_safetensors(varmap, &out.join("weights.safetensors"))?;
    let last = state.log.last();
    let config = serde_json::json!({
        "format": "grasptta-weights",
        "net": state.options.net,
        "options": state.options,
        "epochs_done": state.epochs_done,
        "final": last.map(|r| r.values.iter().cloned().collect::<std::collections::BTreeMap<_, _>>()),
        "seconds": state.log.iter().map(|r| r.seconds).sum::<f64>(),
    });
    write_atomic(
        &out.join("config.json"),
        serde_json::to_string_pretty(&config)?.as_bytes(),
    )?;
    let names: Vec<String> = last
        .map(|r| r.values.iter().map(|(n, _)| n.clone()).collect())
        .unwrap_or_default();
    let mut csv = format!("epoch,lr,seconds,{}\n", names.join(","));
    for r in &state.log {
        let vals: Vec<String> = names
            .iter()
            .map(|n| {
                r.values
                    .iter()
                    .find(|(k, _)| k == n)
                    .map(|(_, v)| format!("{v}"))
                    .unwrap_or_default()
            })
            .collect();
        csv.push_str(&format!("{},{},{:.3},{}\n", r.epoch, r.lr, r.seconds, vals.join(",")));
    }
    write_atomic(&out.join("log.csv"), csv.as_bytes())?;
    let curve = |name: &str, label: &str| Curve {
        label: label.into(),
        points: state
            .log
            .iter()
            .filter_map(|r| {
                r.values
                    .iter()
                    .find(|(k, _)| k == name)
                    .map(|(_, v)| (r.epoch as f64, *v))
            })
            .collect(),
    };
    write_curves_png(
        &out.join("loss.png"),
        &format!("{} training", state.options.net),
        "Loss",
        &[curve("train_loss", "training"), curve("val_loss", "validation")],
    )?;
    Ok(())
}
