//! Training of GraspTTA's networks on grasp sets: Adam on a learning-rate schedule, validation
//! each epoch, a CSV log, PNG loss curves, an atomic checkpoint each epoch that `resume`
//! continues exactly, and a guard that stops on a non-finite loss.
//!
//! A run is fixed by [`RunOptions`] (start from a [`Preset`]); [`train`] runs it into a folder.
//! The losses themselves live with their networks (`grasptta_grasp_cvae::train::CvaeTrainer`,
//! `grasptta_contactnet::contact_loss`).

#![warn(missing_docs)]

pub mod preset;

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_contactnet::{contact_loss, noisy_pose, ContactNet, ContactNetConfig};
use grasptta_dataset::batches::{epoch_batches, place_grasps, to_batch};
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::{DataError, Grasp, GraspSet, HandRef};
use grasptta_grasp_cvae::train::{CvaeObjective, CvaeTrainer, PriorDraw};
use grasptta_grasp_cvae::{axis_angle_to_six_d, prior_latents, CvaeConfig, GraspCvae, LatentCodes, RotationOutput};
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel, ManoParams};
use grasptta_metrics::report::{write_curves_png, Curve, CurveAxes};
use grasptta_pointnet::checkpoint::{save_safetensors, save_tensors, write_atomic, CheckpointError};
use grasptta_pointnet::training::{
    load_training_checkpoint, save_training_checkpoint, seeded_init, Adam, GraspBatch, Schedule,
};
use grasptta_pointnet::{Checkpoint, ObjectFrame};
use serde::{Deserialize, Serialize};

pub use preset::Preset;

/// Why a run could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A tensor operation failed.
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
    /// A checkpoint or output file could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The hand model could not be serialised for its fingerprint.
    #[error(transparent)]
    Hand(#[from] grasptta_mano::ManoError),
    /// A grasp set could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The options, the data or a saved run do not allow training; the message says what to do.
    #[error("{0}")]
    Invalid(String),
    /// The loss became NaN or infinite; nothing of that epoch was saved.
    #[error("{0}")]
    NotFinite(String),
}

type Result<T> = std::result::Result<T, TrainError>;

fn invalid<T>(message: String) -> Result<T> {
    Err(TrainError::Invalid(message))
}

/// Everything that fixes a run; stored in the checkpoint and config.json, compared on resume.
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
    /// Seed of the initial weights, the batch order, the posterior noise and the pose noise.
    pub seed: u64,
    /// Training-grasp limit.
    pub limit: Option<usize>,
    /// The data folders.
    pub data: Vec<PathBuf>,
    /// The hand model.
    pub hand: HandRef,
    /// The frame the networks see objects in (runs saved before it existed: centred).
    #[serde(default)]
    pub frame: ObjectFrame,
    /// Weights to start from instead of the seeded initialisation (a later stage of a staged
    /// schedule); they must be of the same network and frame, except that an axis-angle
    /// GraspCVAE may start a 6-D one ([`axis_angle_to_six_d`]).
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// GraspCVAE weights carrying posterior codes (`grasptta codes`) among which the prior
    /// terms draw their latents in training ([`PriorDraw::Codes`]), instead of N(0, I).
    #[serde(default)]
    pub prior_codes: Option<PathBuf>,
}

/// One epoch's log row: epoch, learning rate, seconds, then named training and validation values.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LogRow {
    /// 1-based epoch.
    pub epoch: usize,
    /// Learning rate during the epoch.
    pub lr: f64,
    /// Wall time of the epoch.
    pub seconds: f64,
    /// `train_*` means over the epoch's batches, then `val_*` over the validation split.
    pub values: Vec<(String, f64)>,
}

/// What a checkpoint's metadata holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainingState {
    options: RunOptions,
    epochs_done: usize,
    log: Vec<LogRow>,
}

/// What a caller sees of a run while it goes (a progress bar, a log line per epoch).
pub trait Progress {
    /// The run starts: `samples` training samples remain to be seen; `summary` describes it.
    fn start(&mut self, _samples: u64, _summary: &str) {}
    /// A batch of `samples` was trained; `message` has the epoch, the loss and the rate.
    fn batch(&mut self, _samples: u64, _message: &str) {}
    /// An epoch ended; `line` lists its training and validation values.
    fn epoch(&mut self, _row: &LogRow, _line: &str) {}
    /// A resumed run continues after `epochs_done` epochs.
    fn resumed(&mut self, _epochs_done: usize) {}
}

/// A [`Progress`] that shows nothing.
pub struct Silent;

impl Progress for Silent {}

/// The grasp set at `dir`, refused unless it was made with `hand` and holds `points` points
/// per object.
fn open_checked(dir: &Path, hand: &HandRef, points: usize) -> Result<GraspSet> {
    let set = GraspSet::open(dir)?;
    if set.manifest.hand.sha256 != hand.sha256 {
        return invalid(format!(
            "{}: made with the hand '{}' ({}…), not the one given ('{}'); pass --hand with the set's hand",
            dir.display(),
            set.manifest.hand.name,
            &set.manifest.hand.sha256[..12.min(set.manifest.hand.sha256.len())],
            hand.name
        ));
    }
    if set.manifest.points_per_object < points {
        return invalid(format!(
            "{}: holds {} points per object, fewer than --points {}",
            dir.display(),
            set.manifest.points_per_object,
            points
        ));
    }
    Ok(set)
}

/// The training and validation grasps of every set of `options`, checked against the hand
/// `model` and N, in the run's object frame; a GraspCVAE run's carry their objects' normals
/// (its validation reports the prior's depth).
pub fn read_grasps(options: &RunOptions, model: &ManoModel) -> Result<(Vec<Grasp>, Vec<Grasp>)> {
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for dir in &options.data {
        let set = open_checked(dir, &options.hand, options.points)?;
        let (mut t, mut v) = (set.read_split(Split::Train)?, set.read_split(Split::Val)?);
        if let Some(o) = &options.objective {
            let m = checked_depth_points(&set, dir, o.depth_points(options.points))?;
            set.attach_normals(&mut t, m)?;
            set.attach_normals(&mut v, m)?;
        }
        train.extend(t);
        val.extend(v);
    }
    if let Some(k) = options.limit {
        train.truncate(k);
    }
    if train.len() < 2 {
        return invalid(format!("fewer than two training grasps in {:?}", options.data));
    }
    place_grasps(&mut train, model, options.frame, options.points);
    place_grasps(&mut val, model, options.frame, options.points);
    Ok((train, val))
}

/// How many of each object's stored points a pass reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointCounts {
    /// N, the first points of each cloud, which the networks see.
    pub network: usize,
    /// M, the first points whose normals the GraspCVAE's prior depth term tests hand vertices
    /// against (`--prior-depth-points`); 0 for N.
    pub depth: usize,
}

impl PointCounts {
    /// N points for the networks and the same for the depth term.
    pub fn network(n: usize) -> Self {
        PointCounts { network: n, depth: 0 }
    }
}

/// `m`, the stored points per object the prior depth term reads, refused if the set at `dir`
/// holds fewer.
fn checked_depth_points(set: &GraspSet, dir: &Path, m: usize) -> Result<usize> {
    if set.manifest.points_per_object < m {
        return invalid(format!(
            "{}: holds {} points per object, fewer than the prior depth term's {m} (--prior-depth-points)",
            dir.display(),
            set.manifest.points_per_object,
        ));
    }
    Ok(m)
}

/// Refuses the weights `ckpt` (read from `path`) for a run in another object frame than `run`.
fn check_frame(ckpt: &Checkpoint, path: &Path, run: ObjectFrame) -> Result<()> {
    let frame = ObjectFrame::of_checkpoint(ckpt)?;
    if frame != run {
        return invalid(format!(
            "{}: trained on {} objects, this run is {}; pass the same --frame",
            path.display(),
            frame.name(),
            run.name()
        ));
    }
    Ok(())
}

/// The posterior codes in the GraspCVAE weights at `path` for the prior terms of `net`'s run:
/// of `net`'s latent and feature widths, in its frame, and with prior terms to use them.
fn read_prior_codes(path: &Path, net: &GraspCvae, options: &RunOptions, device: &Device) -> Result<LatentCodes> {
    let o = options.objective.as_ref();
    if !o.is_some_and(|o| o.lambda_prior > 0.0 || o.lambda_prior_depth > 0.0 || o.lambda_prior_touch > 0.0) {
        return invalid("--prior-codes draws the prior terms' latents: give --lambda-prior, --lambda-prior-depth or --lambda-prior-touch too".into());
    }
    let ckpt = Checkpoint::read(path)?;
    check_frame(&ckpt, path, options.frame)?;
    let (source, _) = GraspCvae::from_checkpoint(&ckpt, device)?;
    let Some(codes) = source.latent_codes() else {
        return invalid(format!(
            "{}: carries no posterior codes (write them with `grasptta codes`)",
            path.display()
        ));
    };
    let widths = (codes.codes.dim(1)?, codes.features.dim(1)?);
    let wanted = (net.config().latent, net.config().object.global());
    if widths != wanted {
        return invalid(format!(
            "{}: codes of latent {} with features of {}, this network's are {} and {}",
            path.display(),
            widths.0,
            widths.1,
            wanted.0,
            wanted.1
        ));
    }
    Ok(codes.clone())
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
    /// The GraspCVAE objective (a ContactNet step has none).
    objective: Option<&'a CvaeObjective>,
    /// ContactNet input pose noise in training mode (PCA units).
    pose_noise: f64,
    layer: &'a ManoLayer,
    /// The hand model's contact-prior vertex ids.
    prior: Vec<u32>,
    /// The codes the prior terms draw among ([`RunOptions::prior_codes`]).
    prior_codes: Option<LatentCodes>,
}

/// Salt of a batch's draw among the prior codes, so that it is independent of its noise.
const PRIOR_DRAW_SALT: u64 = 0xc0de;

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
                let Some(objective) = self.objective else {
                    return invalid("a GraspCVAE run needs its objective in the options".into());
                };
                let trainer = CvaeTrainer {
                    net: cvae,
                    layer: self.layer,
                    prior: &self.prior,
                    objective,
                    prior_draw: match &self.prior_codes {
                        Some(codes) => PriorDraw::Codes {
                            codes,
                            seed: seed ^ PRIOR_DRAW_SALT,
                        },
                        None => PriorDraw::Noise,
                    },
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
                    let check = trainer.prior_check(batch, seed, 0.005)?;
                    terms.push(("prior_touch", check.touch));
                    terms.push(("prior_inside", check.inside));
                    terms.push(("prior_pair_cm", check.pair_cm));
                }
                Ok((l.total, terms))
            }
            Trainee::Contact(cn) => {
                let hand = if train && self.pose_noise > 0.0 {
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

    /// Evaluation-mode terms over `grasps` in batches of `batch` (the validation pass), means
    /// over the grasps; `seed` is the run's (it seeds the prior samples of GraspCVAE's terms).
    fn evaluate(
        &self,
        net: &Trainee,
        grasps: &[Grasp],
        points: usize,
        batch: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Means> {
        let mut means = Means::default();
        for (i, ids) in (0..grasps.len()).collect::<Vec<_>>().chunks(batch).enumerate() {
            let b = to_batch(grasps, ids, points, device)?;
            let (_, terms) = self.losses(net, &b, batch_seed(seed ^ 0xa11, 0, i), false)?;
            means.add(&terms, ids.len() as f64);
        }
        Ok(means)
    }

    /// The ground-truth hands with Gaussian noise (σ = pose_noise) on the 45 PCA coefficients.
    fn noisy_hand(&self, batch: &GraspBatch, seed: u64) -> Result<Tensor> {
        let params = noisy_pose(&batch.params, self.pose_noise, seed ^ 0x5eed)?;
        let params = ManoParams::from_reference_vector(&params).map_err(candle_core::Error::wrap)?;
        Ok(self.layer.forward(&params).map_err(candle_core::Error::wrap)?.vertices)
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

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// Epochs trained in all (including those of a resumed run).
    pub epochs_done: usize,
    /// Every epoch's log row.
    pub log: Vec<LogRow>,
    /// Wall time of this call.
    pub seconds: f64,
}

/// Trains the run `options` with the hand `model` on `device` into `out`:
/// checkpoint.safetensors (resumable), weights.safetensors + config.json (the network), log.csv
/// and loss.png, all rewritten after every epoch. With `resume` it continues
/// `out/checkpoint.safetensors` (only `schedule.epochs` may differ from the saved options);
/// without, an existing checkpoint is refused rather than overwritten.
pub fn train(
    options: &RunOptions,
    model: &ManoModel,
    out: &Path,
    resume: bool,
    device: &Device,
    progress: &mut dyn Progress,
) -> Result<TrainSummary> {
    if HandRef::of(model)?.sha256 != options.hand.sha256 {
        return invalid(format!(
            "the options name the hand '{}', not the one given",
            options.hand.name
        ));
    }
    if options.batch < 2 {
        return invalid(format!("batch {}: BatchNorm needs at least two samples", options.batch));
    }
    let layer =
        ManoLayer::new(model, LayerOptions::reference(), DType::F32, device).map_err(candle_core::Error::wrap)?;
    let (train, val) = read_grasps(options, model)?;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let net = match (&options.cvae, &options.contactnet) {
        (Some(c), _) if options.net == "cvae" => Trainee::Cvae(GraspCvae::new(vb, c)?),
        (_, Some(c)) if options.net == "contactnet" => Trainee::Contact(ContactNet::new(vb, c)?),
        _ => return invalid(format!("net '{}' needs its architecture in the options", options.net)),
    };
    seeded_init(&varmap, options.seed)?;
    if let Trainee::Cvae(net) = &net {
        if net.config().hand.channels == 6 {
            let template = Tensor::from_slice(&model.v_template, (model.num_vertices(), 3), device)?;
            GraspCvae::set_vertex_template(&varmap, &template)?;
        }
    }
    if let Some(path) = &options.init {
        let mut ckpt = Checkpoint::read(path)?;
        // Codes are those of the weights they came with; this run's need their own.
        ckpt.tensors.remove(grasptta_grasp_cvae::model::LATENT_CODES);
        ckpt.tensors.remove(grasptta_grasp_cvae::model::LATENT_CODE_FEATURES);
        if let Trainee::Cvae(net) = &net {
            let given = CvaeConfig::infer(&ckpt.tensors).and_then(|c| c.rotation());
            if net.config().rotation() == Some(RotationOutput::SixD) && given == Some(RotationOutput::AxisAngle) {
                axis_angle_to_six_d(&mut ckpt.tensors)?;
            }
        }
        check_frame(&ckpt, path, options.frame)?;
        ckpt.load_into(&varmap)?;
    }
    let prior_codes = match (&options.prior_codes, &net) {
        (None, _) => None,
        (Some(path), Trainee::Cvae(net)) => Some(read_prior_codes(path, net, options, device)?),
        (Some(_), Trainee::Contact(_)) => return invalid("prior codes are for a GraspCVAE run".into()),
    };
    let mut adam = Adam::new(&varmap, options.schedule.lr, |_| true)?;
    let ckpt_path = out.join("checkpoint.safetensors");
    let mut state = TrainingState {
        options: options.clone(),
        epochs_done: 0,
        log: Vec::new(),
    };
    if resume {
        if !ckpt_path.exists() {
            return invalid(format!("--resume: no {} to resume from", ckpt_path.display()));
        }
        let saved: TrainingState = serde_json::from_str(&load_training_checkpoint(&ckpt_path, &varmap, &mut adam)?)
            .map_err(|e| TrainError::Invalid(format!("{}: unreadable training state ({e})", ckpt_path.display())))?;
        // Only the number of epochs may change: a finished run can be extended.
        let comparable = RunOptions {
            schedule: Schedule {
                epochs: options.schedule.epochs,
                ..saved.options.schedule.clone()
            },
            ..saved.options.clone()
        };
        if &comparable != options {
            return invalid(format!(
                "--resume: {} was trained with other options; rerun with the same flags (only --epochs may change; saved: {})",
                ckpt_path.display(),
                serde_json::to_string(&saved.options).unwrap_or_default()
            ));
        }
        state = TrainingState {
            options: options.clone(),
            ..saved
        };
        progress.resumed(state.epochs_done);
    } else if ckpt_path.exists() {
        return invalid(format!(
            "{} exists: pass --resume to continue it, or choose another --out",
            ckpt_path.display()
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| TrainError::Invalid(format!("cannot create {}: {e}", out.display())))?;
    // A run killed while writing its checkpoint leaves the previous one and a temporary file.
    grasptta_geometry::io::remove_stale_temporaries(out);
    // One killed after its checkpoint but before its outputs left them an epoch behind; a
    // resumed run whose last epoch was that one would otherwise never rewrite them.
    if state.epochs_done > 0 {
        write_outputs(out, &state, &varmap)?;
    }
    let ctx = Step {
        objective: options.objective.as_ref(),
        pose_noise: options.pose_noise,
        layer: &layer,
        prior: model.contact_prior_vertices(),
        prior_codes,
    };
    let epochs = options.schedule.epochs;
    progress.start(
        train.len() as u64 * epochs.saturating_sub(state.epochs_done) as u64,
        &format!(
            "training {} ({} preset) on {} grasps, validating on {}, N = {}, batch {}, {} epochs",
            options.net,
            options.preset,
            train.len(),
            val.len(),
            options.points,
            options.batch,
            epochs
        ),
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
            let batch = to_batch(&train, ids, options.points, device)?;
            let (loss, terms) = ctx.losses(&net, &batch, batch_seed(options.seed, epoch, i), true)?;
            if terms.iter().any(|(_, v)| !v.is_finite()) {
                return Err(TrainError::NotFinite(format!(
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
                )));
            }
            adam.backward_step(&loss)?;
            means.add(&terms, ids.len() as f64);
            samples_done += ids.len() as u64;
            let rate = samples_done as f64 / run_start.elapsed().as_secs_f64();
            progress.batch(
                ids.len() as u64,
                &format!(
                    "epoch {}/{epochs}, loss {:.4}, {rate:.1} samples/s",
                    epoch + 1,
                    terms[0].1
                ),
            );
        }
        let mut values = means.get("train_");
        if val.len() >= 2 {
            let vmeans = ctx.evaluate(&net, &val, options.points, options.batch, options.seed, device)?;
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
        progress.epoch(&row, &line);
        state.log.push(row);
        state.epochs_done = epoch + 1;
        let meta = serde_json::to_string(&state).map_err(|e| TrainError::Invalid(e.to_string()))?;
        save_training_checkpoint(&ckpt_path, &varmap, &adam, &meta)?;
        write_outputs(out, &state, &varmap)?;
    }
    Ok(TrainSummary {
        epochs_done: state.epochs_done,
        log: state.log,
        seconds: run_start.elapsed().as_secs_f64(),
    })
}

/// What [`score`] measured.
#[derive(Debug, Clone, Serialize)]
pub struct Score {
    /// `cvae` or `contactnet`, read from the weights.
    pub net: String,
    /// Grasps scored.
    pub grasps: usize,
    /// The evaluation-mode terms a training run logs as `val_*`, means over the grasps; for
    /// ContactNet also the best constant maps' errors to set beside its own: `mean_map_loss`
    /// (the mean map under the squared error it is trained on) and `median_map_mae` (the median
    /// map under the absolute error of the paper's Table 3).
    pub values: Vec<(String, f64)>,
}

/// Scores trained weights on one split of grasp sets, in evaluation mode (BatchNorm's running
/// statistics; GraspCVAE decodes the posterior mean): the numbers a training run logs for its
/// validation split, on any split — the test split for the paper's Table 3 (GraspCVAE's
/// include `prior_depth`, the prior mode's L_depth). The network and its object frame are read
/// from the weights.
pub fn score(
    weights: &Path,
    data: &[PathBuf],
    split: Split,
    model: &ManoModel,
    counts: PointCounts,
    batch: usize,
    device: &Device,
) -> Result<Score> {
    let points = counts.network;
    let ckpt = Checkpoint::read(weights)?;
    let frame = ObjectFrame::of_checkpoint(&ckpt)?;
    let net = if CvaeConfig::infer(&ckpt.tensors).is_some() {
        Trainee::Cvae(GraspCvae::from_checkpoint(&ckpt, device)?.0)
    } else {
        Trainee::Contact(ContactNet::from_checkpoint(&ckpt, device)?.0)
    };
    let objective = CvaeObjective {
        prior_depth_points: counts.depth,
        ..CvaeObjective::default()
    };
    let normals = matches!(net, Trainee::Cvae(_)).then(|| objective.depth_points(points));
    let grasps = placed_split(data, split, model, frame, points, normals)?;
    let layer =
        ManoLayer::new(model, LayerOptions::reference(), DType::F32, device).map_err(candle_core::Error::wrap)?;
    let step = Step {
        objective: Some(&objective),
        pose_noise: 0.0,
        layer: &layer,
        prior: model.contact_prior_vertices(),
        prior_codes: None,
    };
    let mut values = step.evaluate(&net, &grasps, points, batch.max(1), 0, device)?.get("");
    if let Trainee::Contact(_) = net {
        let mut maps: Vec<f32> = grasps
            .iter()
            .flat_map(|g| g.contact_map[..points].iter().copied())
            .collect();
        let mean = maps.iter().map(|&x| x as f64).sum::<f64>() / maps.len() as f64;
        let mean_loss = maps.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / maps.len() as f64;
        maps.sort_by(f32::total_cmp);
        let median = maps[maps.len() / 2] as f64;
        let median_mae = maps.iter().map(|&x| (x as f64 - median).abs()).sum::<f64>() / maps.len() as f64;
        values.push(("mean_map_loss".into(), mean_loss));
        values.push(("median_map_mae".into(), median_mae));
    }
    Ok(Score {
        net: match net {
            Trainee::Cvae(_) => "cvae",
            Trainee::Contact(_) => "contactnet",
        }
        .into(),
        grasps: grasps.len(),
        values,
    })
}

/// One split's grasps of the sets in `data`, placed in `frame` with N = `points` (with the
/// normals of the objects' first `normals` points, when given); at least one.
fn placed_split(
    data: &[PathBuf],
    split: Split,
    model: &ManoModel,
    frame: ObjectFrame,
    points: usize,
    normals: Option<usize>,
) -> Result<Vec<Grasp>> {
    let hand = HandRef::of(model)?;
    let mut grasps = Vec::new();
    for dir in data {
        let set = open_checked(dir, &hand, points)?;
        let mut g = set.read_split(split)?;
        if let Some(m) = normals {
            set.attach_normals(&mut g, checked_depth_points(&set, dir, m)?)?;
        }
        grasps.extend(g);
    }
    if grasps.is_empty() {
        return invalid(format!("no {split:?} grasps in {data:?}"));
    }
    place_grasps(&mut grasps, model, frame, points);
    Ok(grasps)
}

/// The posterior codes of one split's grasps (normally the training split the weights learnt
/// from) under the GraspCVAE `weights`, in evaluation mode, each grasp's object with N =
/// `points` in the weights' frame: the posterior means μ [grasps, latent] and the object
/// feature each was encoded with [grasps, F] (`GraspCvae::object_feature`), in the order
/// of `data` and of each set's split. [`write_latent_codes`] stores them, for drawing latents
/// the decoder has seen instead of N(0, I) (`grasptta_tta::Latents::Codes`).
pub fn posterior_codes(
    weights: &Path,
    data: &[PathBuf],
    split: Split,
    model: &ManoModel,
    points: usize,
    batch: usize,
    device: &Device,
) -> Result<LatentCodes> {
    let ckpt = Checkpoint::read(weights)?;
    let frame = ObjectFrame::of_checkpoint(&ckpt)?;
    let net = GraspCvae::from_checkpoint(&ckpt, device)?.0;
    let grasps = placed_split(data, split, model, frame, points, None)?;
    let ids: Vec<usize> = (0..grasps.len()).collect();
    let (mut codes, mut features) = (Vec::new(), Vec::new());
    for chunk in ids.chunks(batch.max(1)) {
        let b = to_batch(&grasps, chunk, points, device)?;
        // Detached: a kept output would keep its whole graph (every activation) alive.
        let f_o = net.object_feature(&b.object_points()?, false)?.detach();
        codes.push(net.encode(&b.hand, &f_o, false)?.0.detach());
        features.push(f_o);
    }
    Ok(LatentCodes {
        codes: Tensor::cat(&codes, 0)?,
        features: Tensor::cat(&features, 0)?,
    })
}

/// Writes the GraspCVAE `weights` with `codes` as their posterior codes
/// (`grasptta_grasp_cvae::model::LATENT_CODES`, and `LATENT_CODE_FEATURES` as f16, replacing
/// any there) to `out`, atomically; every other tensor and the metadata are kept. Fails if the
/// codes do not fit the network.
pub fn write_latent_codes(weights: &Path, codes: &LatentCodes, out: &Path) -> Result<()> {
    use grasptta_grasp_cvae::model::{LATENT_CODES, LATENT_CODE_FEATURES};
    let ckpt = Checkpoint::read(weights)?;
    let cpu = LatentCodes {
        codes: codes.codes.to_device(&Device::Cpu)?,
        features: codes.features.to_device(&Device::Cpu)?,
    };
    // Refuses codes of another width, or non-finite ones, before anything is written.
    GraspCvae::from_checkpoint(&ckpt, &Device::Cpu)?
        .0
        .with_latent_codes(cpu.clone())?;
    let mut tensors: Vec<(String, Tensor)> = ckpt
        .tensors
        .into_iter()
        .filter(|(k, _)| k != LATENT_CODES && k != LATENT_CODE_FEATURES)
        .collect();
    tensors.push((LATENT_CODES.to_string(), cpu.codes));
    // f16 halves the features' share of the file (5,796 × 512 of them for the bundled
    // weights); the neighbours they pick barely depend on the rounding (docs/quality.md).
    tensors.push((LATENT_CODE_FEATURES.to_string(), cpu.features.to_dtype(DType::F16)?));
    save_tensors(tensors, out, &ckpt.metadata)?;
    Ok(())
}

/// weights.safetensors, config.json, log.csv and loss.png of the state so far.
fn write_outputs(out: &Path, state: &TrainingState, varmap: &VarMap) -> Result<()> {
    save_safetensors(
        varmap,
        &out.join("weights.safetensors"),
        &state.options.frame.metadata(),
    )?;
    let last = state.log.last();
    let config = serde_json::json!({
        "format": "grasptta-weights",
        "net": state.options.net,
        "options": state.options,
        "epochs_done": state.epochs_done,
        "final": last.map(|r| r.values.iter().cloned().collect::<std::collections::BTreeMap<_, _>>()),
        "seconds": state.log.iter().map(|r| r.seconds).sum::<f64>(),
    });
    let text = serde_json::to_string_pretty(&config).map_err(|e| TrainError::Invalid(e.to_string()))?;
    write_atomic(&out.join("config.json"), text.as_bytes())?;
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
        &CurveAxes {
            x_label: "Epoch",
            y_label: "Loss",
            min_span: 10.0,
        },
        &[curve("train_loss", "training"), curve("val_loss", "validation")],
    )
    .map_err(|e| TrainError::Invalid(format!("{}: {e}", out.join("loss.png").display())))?;
    Ok(())
}

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
