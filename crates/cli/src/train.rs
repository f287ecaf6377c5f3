//! `grasptta train cvae|contactnet`: the options of a run and its progress on stderr; the
//! training itself is `grasptta_train::train`.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use grasptta_contactnet::Variant;
use grasptta_dataset::shards::HandRef;
use grasptta_grasp_cvae::losses::Penetration;
use grasptta_grasp_cvae::train::{CvaeObjective, LossSet};
use grasptta_grasp_cvae::CvaeConfig;
use grasptta_mano::ManoModel;
use grasptta_pointnet::training::Schedule;
use grasptta_pointnet::ObjectFrame;
use grasptta_train::{train, LogRow, Preset, Progress, RunOptions};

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
    /// GraspCVAE: L_penetr as a sum over penetrating points (`sum`, docs/method.md) or their mean (`mean`).
    #[arg(long, default_value = "sum", value_parser = ["sum", "mean"])]
    penetration: String,
    /// GraspCVAE: λ_V (default 20).
    #[arg(long)]
    lambda_v: Option<f64>,
    /// GraspCVAE: λ_θ (default 200; paper 0.1).
    #[arg(long)]
    lambda_theta: Option<f64>,
    /// GraspCVAE: λ_β (default 10; paper 0.1).
    #[arg(long)]
    lambda_beta: Option<f64>,
    /// GraspCVAE: λ_KLD (default 0.05).
    #[arg(long)]
    lambda_kld: Option<f64>,
    /// GraspCVAE: λ_p (default 840, the reference's; paper 5).
    #[arg(long)]
    lambda_p: Option<f64>,
    /// GraspCVAE: λ_H (paper 1500).
    #[arg(long)]
    lambda_h: Option<f64>,
    /// GraspCVAE: λ_O (paper 100).
    #[arg(long)]
    lambda_o: Option<f64>,
    /// GraspCVAE: λ_prior, the weight of the penetration and contact terms on grasps decoded
    /// from the prior (ours; default 0, the paper's objective).
    #[arg(long)]
    lambda_prior: Option<f64>,
    /// GraspCVAE: λ_prior_depth, the weight of the squared depths of prior grasps' hand
    /// vertices inside the object, m² (ours; default 0). Reads each set's object meshes for
    /// their normals.
    #[arg(long)]
    lambda_prior_depth: Option<f64>,
    /// GraspCVAE: the prior depth term tests against the first M stored points of each object
    /// (with their normals) instead of the network's N (ours; default N). Denser samples
    /// misfire less next to thin walls; at most the sets' stored points (3000 for `synth`'s).
    #[arg(long)]
    prior_depth_points: Option<usize>,
    /// GraspCVAE: λ_prior_touch, the weight of the pull on prior grasps whose gap to the
    /// object exceeds 2 mm (ours; default 0): it keeps the depth term from lifting them off.
    #[arg(long)]
    lambda_prior_touch: Option<f64>,
    /// GraspCVAE: multiplies the prior grasps' penetration term inside --lambda-prior's term
    /// (ours; default 1): the prior's object points inside the hand, such as a thin wall
    /// through a finger, cost this many times their weight on the posterior's grasps.
    #[arg(long)]
    prior_penetr_factor: Option<f64>,
    /// GraspCVAE: λ_prior_cover, the weight of the squared distance from the ground truth's
    /// hand centroid to the nearest of 8 prior grasps of its object, m² (ours; default 0): it
    /// keeps the prior terms from sending every latent to one placement.
    #[arg(long)]
    lambda_prior_cover: Option<f64>,
    /// GraspCVAE: the decoder's global rotation, `axis-angle` (the reference's 61 outputs) or
    /// `6d` (64 outputs: the continuous 6-D form, which has no jump at π).
    #[arg(long, value_parser = ["axis-angle", "6d"])]
    rotation: Option<String>,
    /// GraspCVAE: the hand encoder reads each vertex with its rest position (6 channels), so
    /// that it knows which vertex is which, instead of the reference's bare point set.
    #[arg(long)]
    vertex_ids: bool,
    /// ContactNet: paper, reference, object-only or global-only (preset: default paper, reference reference).
    #[arg(long)]
    variant: Option<String>,
    /// The frame the networks see objects in: `canonical` (principal axes: the object's given
    /// orientation does not matter) or `centred` (bounding box centred, orientation as given,
    /// the reference's). Recorded in the weights; `generate` places objects the same way.
    #[arg(long, default_value = "canonical", value_parser = ["canonical", "centred"])]
    frame: String,
    /// Start from these weights (weights.safetensors of an earlier run of the same network and
    /// --frame) instead of the seeded initialisation: the second stage of a staged schedule.
    /// Axis-angle GraspCVAE weights may start a `--rotation 6d` run (the rotation is learnt
    /// anew from the identity; everything else is kept).
    #[arg(long)]
    init: Option<PathBuf>,
    /// GraspCVAE: the prior terms decode, for each training item, one of the 100 posterior
    /// codes in these weights (written by `grasptta codes`) whose object features are nearest
    /// its object's, instead of z ~ N(0, I): they make safe the latents that `generate
    /// --latents codes` draws.
    #[arg(long)]
    prior_codes: Option<PathBuf>,
    /// ContactNet: standard deviation of Gaussian noise added to the 45 PCA pose coefficients
    /// of the input hand (the target map stays the ground truth's), for TTA-noise.
    #[arg(long, default_value_t = 0.0)]
    pose_noise: f64,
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
            lambda_prior: args.lambda_prior.unwrap_or(d.lambda_prior),
            lambda_prior_depth: args.lambda_prior_depth.unwrap_or(d.lambda_prior_depth),
            prior_depth_points: args.prior_depth_points.unwrap_or(d.prior_depth_points),
            lambda_prior_touch: args.lambda_prior_touch.unwrap_or(d.lambda_prior_touch),
            prior_penetr_factor: args.prior_penetr_factor.unwrap_or(d.prior_penetr_factor),
            lambda_prior_cover: args.lambda_prior_cover.unwrap_or(d.lambda_prior_cover),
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
        if args.prior_depth_points == Some(0) {
            bail!("--prior-depth-points must be at least 1");
        }
        if let Some(f) = args.prior_penetr_factor {
            if !(f.is_finite() && f >= 0.0) {
                bail!("--prior-penetr-factor must be a non-negative number, got {f}");
            }
            if objective.lambda_prior <= 0.0 {
                bail!("--prior-penetr-factor scales a part of --lambda-prior's term: give --lambda-prior too");
            }
        }
        let params = match args.rotation.as_deref().unwrap_or("axis-angle") {
            "6d" => grasptta_grasp_cvae::model::six_d_layout::LEN,
            _ => grasptta_mano::reference_layout::LEN,
        };
        let mut cvae = CvaeConfig { params, ..preset.cvae };
        if args.vertex_ids {
            cvae.hand.channels = 6;
        }
        (Some(cvae), None, Some(objective))
    } else {
        if args.rotation.is_some() || args.vertex_ids {
            bail!("--rotation and --vertex-ids are GraspCVAE options");
        }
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
    let batch = args.batch.unwrap_or(preset.batch);
    // BatchNorm's batch statistics need two samples.
    if !(2..=4096).contains(&batch) {
        bail!("--batch must be 2 to 4096 (BatchNorm needs two samples), got {batch}");
    }
    if !(1..=100_000).contains(&schedule.epochs) {
        bail!("--epochs must be 1 to 100000, got {}", schedule.epochs);
    }
    if !(schedule.lr.is_finite() && schedule.lr > 0.0) {
        bail!("--lr must be a positive number, got {}", schedule.lr);
    }
    if !(1..=100_000).contains(&points) {
        bail!("--points must be 1 to 100000, got {points}");
    }
    Ok(RunOptions {
        net: args.net.clone(),
        preset: args.preset.clone(),
        cvae,
        contactnet,
        points,
        batch,
        schedule,
        objective,
        pose_noise: args.pose_noise,
        seed: args.seed,
        limit: args.limit,
        data: args.data.clone(),
        hand: HandRef::of(model)?,
        init: args.init.clone(),
        prior_codes: args.prior_codes.clone(),
        frame: ObjectFrame::parse(&args.frame)
            .with_context(|| format!("--frame '{}': use centred or canonical", args.frame))?,
    })
}

/// Shows a run on stderr: a progress bar (hidden with --quiet) and one line per epoch.
struct Bar(indicatif::ProgressBar);

impl Progress for Bar {
    fn start(&mut self, samples: u64, summary: &str) {
        self.0.set_length(samples);
        eprintln!("{summary}");
    }

    fn batch(&mut self, samples: u64, message: &str) {
        self.0.inc(samples);
        self.0.set_message(message.to_string());
    }

    fn epoch(&mut self, _row: &LogRow, line: &str) {
        // A hidden bar (--quiet) prints nothing: the epoch lines still go to stderr.
        if self.0.is_hidden() {
            eprintln!("{line}");
        } else {
            self.0.println(line);
        }
    }

    fn resumed(&mut self, epochs_done: usize) {
        eprintln!("resuming after epoch {epochs_done}");
    }
}

/// Runs `train`.
pub fn run(args: TrainArgs) -> Result<()> {
    let dev = crate::args::device(&args.device)?;
    let model = grasptta_mano::format::load_hand(args.hand.as_deref())?;
    let options = run_options(&args, &model)?;
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(0)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} samples, {msg}, ETA {eta}")
            .expect("valid template"),
    );
    let mut progress = Bar(bar);
    let summary = train(&options, &model, &args.out, args.resume, &dev, &mut progress);
    progress.0.finish_and_clear();
    let summary = summary?;
    eprintln!(
        "done: {} epochs in {:.0} s → {}",
        summary.epochs_done,
        summary.seconds,
        args.out.join("weights.safetensors").display()
    );
    Ok(())
}
