//! `grasptta generate` and `grasptta table4`: the flags, and what is printed. The pipeline they
//! run (frames, cascade, adaptation, metrics, outputs) is the `grasptta` library crate.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use grasptta::{
    clear_run_marks, output_names, run_objects, write_run, Frames, ObjectJob, Pipeline, Report, RunEvent, RunSettings,
    Table4, Table4Event,
};
use grasptta_grasp_cvae::losses::HandCentric;
use grasptta_metrics::report;
use grasptta_metrics::summary::Summary;
use grasptta_tta::{KeepFilter, Latents, Mode, Selection, Target, TtaConfig, TtaWeights};

/// Options of `grasptta generate`.
#[derive(Args)]
pub struct GenerateArgs {
    /// One object mesh (OBJ, PLY, STL, OFF), metres; open and multi-part meshes work.
    #[arg(long, conflicts_with = "objects")]
    pub object: Option<PathBuf>,
    /// A folder of object meshes (sorted by name: the sequence of `--tta online`).
    #[arg(long)]
    pub objects: Option<PathBuf>,
    /// Scale applied to every mesh first (e.g. 0.001 for millimetres).
    #[arg(long)]
    pub scale: Option<f32>,
    /// Grasps per object.
    #[arg(long, default_value_t = 10)]
    pub grasps: usize,
    /// Seed of the object samples, the latents and the TTA batch.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Test-time adaptation: none, offline, optm, noise, online or released.
    #[arg(long, default_value = "offline")]
    pub tta: String,
    /// Hand model (default: the bundled procedural hand).
    #[arg(long)]
    pub hand: Option<PathBuf>,
    /// GraspCVAE weights (ours or the reference's .pth; default: the bundled ones).
    #[arg(long)]
    pub cvae: Option<PathBuf>,
    /// ContactNet weights (default: the bundled ones; `--tta noise` the bundled noise-trained ones).
    #[arg(long)]
    pub contactnet: Option<PathBuf>,
    /// Object points the networks see (default: ContactNet's N for the reference variant, else 1024).
    #[arg(long)]
    pub points: Option<usize>,
    /// In which of the canonical frame's sign choices the networks see the object, grasp by
    /// grasp (weights trained in the canonical frame only).
    #[arg(long, value_enum, default_value_t = FramesArg::PerGrasp)]
    pub frames: FramesArg,
    #[command(flatten)]
    pub settings: TtaArgs,
    /// Generate only part I of N of the folder (every N-th object from I); `grasptta merge`
    /// joins the parts' all.json.
    #[arg(long, value_parser = crate::args::parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Output folder: one folder per object, and all.json + table.md for a folder of objects.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the JSON of the run instead of a table.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Also measure the GraspCVAE's grasps before adaptation (every metric, as `tta.before` and
    /// the "w/o TTA" column; a simulation more per grasp). `--tta none` measures them anyway:
    /// they are its results.
    #[arg(long)]
    pub measure_before: bool,
}

/// `--frames`, [`Frames`] as a flag.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FramesArg {
    /// Each grasp in one of the four sign choices of the canonical frame, as evenly as the
    /// number of grasps allows, in an order drawn from the seed: up to four placements per
    /// object.
    PerGrasp,
    /// Every grasp in the sign choice that the canonical frame picks.
    Fixed,
}

impl From<FramesArg> for Frames {
    fn from(f: FramesArg) -> Self {
        match f {
            FramesArg::PerGrasp => Frames::PerGrasp,
            FramesArg::Fixed => Frames::Fixed,
        }
    }
}

/// The TTA settings as flags (missing ones keep the mode's defaults: the paper's, or the
/// released script's for `released`).
#[derive(Args, Clone, Default)]
pub struct TtaArgs {
    /// Starting values of the settings below: `measured` (what improves the shipped networks'
    /// grasps; docs/tta.md) or `paper` (§ 4.1: λ_O = 5, λ_H = 1, λ_p = 5, ±5 cm copies).
    #[arg(long, default_value = "measured", value_parser = ["measured", "paper"])]
    pub preset: String,
    /// λ_O, weight of the consistency L_refine (measured 1e-3 in offline, 1.5e-3 in the other modes; paper 5;
    /// released 1e-4).
    #[arg(long)]
    pub lambda_refine: Option<f64>,
    /// λ_H, weight of the hand-centric L_H (paper 1; released 2.5).
    #[arg(long)]
    pub lambda_h: Option<f64>,
    /// λ_p, weight of L_penetr (measured 20; paper 5; released 840).
    #[arg(long)]
    pub lambda_p: Option<f64>,
    /// λ_touch, weight of L_touch, which pulls a hand farther than --touch from the object back
    /// (not in the paper: 0 there).
    #[arg(long)]
    pub lambda_touch: Option<f64>,
    /// The gap L_touch allows between hand and object, metres.
    #[arg(long)]
    pub touch: Option<f64>,
    /// λ_depth, weight of L_depth, the squared depths of the hand vertices inside the object's mesh
    /// (not in the paper: 0 there).
    #[arg(long)]
    pub lambda_depth: Option<f64>,
    /// L_H's form: `paper` (T = 1 cm to the prior vertices) or `reference` (T = 2 cm to any vertex).
    #[arg(long, value_parser = ["paper", "reference"])]
    pub lh: Option<String>,
    /// L_H's threshold T, metres.
    #[arg(long)]
    pub lh_threshold: Option<f64>,
    /// Augmented copies of the object per TTA iteration (paper 32).
    #[arg(long)]
    pub tta_batch: Option<usize>,
    /// TTA iterations per object (paper 10; released 300).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// SGD learning rate (paper 6.25e-6).
    #[arg(long)]
    pub lr: Option<f64>,
    /// SGD momentum (paper 0.8).
    #[arg(long)]
    pub momentum: Option<f64>,
    /// Random translation of each copy, U[−t, t] per axis, metres (measured 0; paper 0.05).
    #[arg(long)]
    pub translation: Option<f64>,
    /// Which iterate of each grasp is returned: `best` (where its own L_TTA was lowest; the
    /// measured preset) or `last` (after the last step; the paper and the released script).
    #[arg(long, value_parser = ["best", "last"])]
    pub select: Option<String>,
    /// Which hands' ContactNet map L_refine aims at: `initial` (the starting hands', held for
    /// every iteration; the measured preset in offline) or `current` (the current hands',
    /// recomputed at every iteration; the paper, the released script, the measured preset in
    /// the other modes).
    #[arg(long, value_parser = ["initial", "current"])]
    pub target: Option<String>,
    /// Largest norm of each SGD step's gradient; larger ones are scaled down to it (measured 300
    /// in the decoder modes; `inf`: no limit, the paper).
    #[arg(long)]
    pub max_grad_norm: Option<f64>,
    /// Where the GraspCVAE's latents come from: `standard` (N(0, I), the paper's) or `codes`
    /// (one of the 100 posterior codes the weights carry, `grasptta codes`, whose training
    /// objects' features are nearest the object's: placements spread as the data's;
    /// docs/experiments/generator.md "Latents from the training grasps' codes").
    #[arg(long, value_enum, default_value_t = LatentsArg::Standard)]
    pub latents: LatentsArg,
    /// Released mode: largest penetration volume kept, cm³ (4).
    #[arg(long)]
    pub keep_volume: Option<f64>,
    /// Released mode: largest simulation displacement kept, cm (3).
    #[arg(long)]
    pub keep_displacement: Option<f64>,
}

/// `--latents`, [`Latents`] as a flag.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LatentsArg {
    /// N(0, I).
    #[default]
    Standard,
    /// The weights' posterior codes of the objects that look most like the object.
    Codes,
}

impl TtaArgs {
    /// The configuration for `mode` with these flags applied.
    pub fn config(&self, mode: Mode) -> Result<TtaConfig> {
        let mut c = match self.preset.as_str() {
            "paper" => TtaConfig::paper(mode),
            _ => TtaConfig::measured(mode),
        };
        let w: &mut TtaWeights = &mut c.weights;
        w.lambda_refine = self.lambda_refine.unwrap_or(w.lambda_refine);
        w.lambda_h = self.lambda_h.unwrap_or(w.lambda_h);
        w.lambda_p = self.lambda_p.unwrap_or(w.lambda_p);
        w.lambda_touch = self.lambda_touch.unwrap_or(w.lambda_touch);
        w.lambda_depth = self.lambda_depth.unwrap_or(w.lambda_depth);
        w.touch_m = self.touch.unwrap_or(w.touch_m);
        if !(w.touch_m.is_finite() && (0.0..=0.05).contains(&w.touch_m)) {
            bail!("--touch must be a distance in [0, 0.05] metres, got {}", w.touch_m);
        }
        let threshold = |h: HandCentric| match h {
            HandCentric::Paper { threshold_m } | HandCentric::Reference { threshold_m } => threshold_m,
        };
        let t = self.lh_threshold.unwrap_or(match self.lh.as_deref() {
            Some("paper") => 0.01,
            Some("reference") => 0.02,
            _ => threshold(w.hand_centric),
        });
        w.hand_centric = match (self.lh.as_deref(), w.hand_centric) {
            (Some("paper"), _) | (None, HandCentric::Paper { .. }) => HandCentric::Paper { threshold_m: t },
            _ => HandCentric::Reference { threshold_m: t },
        };
        if !(t.is_finite() && t > 0.0 && t <= 0.2) {
            bail!("--lh-threshold must be a distance in (0, 0.2] metres, got {t}");
        }
        c.batch = self.tta_batch.unwrap_or(c.batch);
        c.iterations = self.iterations.unwrap_or(c.iterations);
        c.lr = self.lr.unwrap_or(c.lr);
        c.momentum = self.momentum.unwrap_or(c.momentum);
        c.translation_m = self.translation.unwrap_or(c.translation_m);
        c.select = match self.select.as_deref() {
            Some("best") => Selection::Best,
            Some("last") => Selection::Last,
            _ => c.select,
        };
        c.target = match self.target.as_deref() {
            Some("initial") => Target::Initial,
            Some("current") => Target::Current,
            _ => c.target,
        };
        c.latents = match self.latents {
            LatentsArg::Standard => Latents::Standard,
            LatentsArg::Codes => Latents::Codes,
        };
        if let Some(m) = self.max_grad_norm {
            c.max_grad_norm = (m != f64::INFINITY).then_some(m);
        }
        if self.keep_volume.is_some() || self.keep_displacement.is_some() {
            let k = c.keep.get_or_insert(KeepFilter::released());
            k.max_volume_cm3 = self.keep_volume.unwrap_or(k.max_volume_cm3);
            k.max_displacement_cm = self.keep_displacement.unwrap_or(k.max_displacement_cm);
        }
        c.check().map_err(|e| anyhow::anyhow!("TTA settings: {e}"))?;
        Ok(c)
    }
}

/// Runs the command.
pub fn run(args: GenerateArgs) -> Result<()> {
    let mode = Mode::parse(&args.tta).with_context(|| {
        format!(
            "--tta '{}': use none, offline, optm, noise, online or released",
            args.tta
        )
    })?;
    if args.grasps == 0 || args.grasps > 10_000 {
        bail!("--grasps must be 1 to 10000, got {}", args.grasps);
    }
    let config = args.settings.config(mode)?;
    // Output names come from the whole folder, so that a shard names its objects as the
    // unsharded run does and the shards merge.
    let (files, names): (Vec<PathBuf>, Vec<String>) = match (&args.object, &args.objects) {
        (Some(f), None) => (vec![f.clone()], output_names(std::slice::from_ref(f))),
        (None, Some(d)) => {
            let f = crate::args::files_in(d, &["obj", "ply", "stl", "off"], "meshes")?;
            let names = output_names(&f);
            let mut pairs: Vec<(PathBuf, String)> = f.into_iter().zip(names).collect();
            if let Some((i, n)) = args.shard {
                pairs = pairs.into_iter().skip(i).step_by(n).collect();
                if pairs.is_empty() {
                    bail!("shard {i}/{n} of '{}' has no meshes", d.display());
                }
            }
            pairs.into_iter().unzip()
        }
        _ => bail!("give --object MESH or --objects DIR"),
    };
    if args.shard.is_some() && args.objects.is_none() {
        bail!("--shard splits a --objects folder");
    }
    let pipeline = Pipeline::load(
        args.hand.as_deref(),
        args.cvae.as_deref(),
        args.contactnet.as_deref(),
        mode,
        args.points,
    )?;
    let mut adapter = pipeline.adapter(config)?;
    clear_run_marks(&args.out)?;
    let bar = if args.quiet || args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(files.len() as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} objects ({msg}), {per_sec}, ETA {eta}")
            .expect("valid template"),
    );
    let settings = RunSettings {
        grasps: args.grasps,
        seed: args.seed,
        tile: 200,
        measure_before: args.measure_before,
        frames: args.frames.into(),
    };
    let current = std::rc::Rc::new(std::cell::RefCell::new(String::new()));
    let (b, c) = (bar.clone(), current.clone());
    adapter.set_progress(move |i, n| b.set_message(format!("{}, TTA iteration {i}/{n}", c.borrow())));
    let jobs: Vec<ObjectJob> = files
        .iter()
        .zip(names)
        .map(|(path, name)| ObjectJob {
            path: path.clone(),
            name,
        })
        .collect();
    let run = run_objects(
        &pipeline,
        &mut adapter,
        &jobs,
        args.scale,
        &settings,
        &args.out,
        &mut |event| match event {
            RunEvent::Started { name, .. } => {
                current.replace(name.to_string());
                bar.set_message(name.to_string());
            }
            RunEvent::Skipped { path, error } => {
                bar.suspend(|| eprintln!("skipped '{}': {}", path.display(), error.chain()))
            }
            RunEvent::Finished { .. } => bar.inc(1),
        },
    )?;
    bar.finish_and_clear();
    if args.objects.is_some() {
        write_run(&run, mode, &args.out)?;
    }
    if args.json {
        say!("{}", serde_json::to_string_pretty(&run)?);
    } else {
        for r in &run.objects {
            print_object(r)?;
        }
        say!("\n{}", run.table(mode.name()));
        say!("outputs in {}", args.out.display());
    }
    if !run.failed.is_empty() {
        bail!("{} of {} objects failed (see above)", run.failed.len(), files.len());
    }
    Ok(())
}

/// One line per object: the means before and after.
pub fn print_object(r: &Report) -> Result<()> {
    let line = |s: &Summary| {
        format!(
            "depth {:.2} cm, volume {:.2} cm³, displacement {:.2} cm, contact {:.0} %",
            s.penetration_depth_cm.mean,
            s.penetration_volume_surface_cm3.mean,
            s.simulation_displacement_cm.mean,
            s.contact_ratio_pct
        )
    };
    let before = r.tta.as_ref().and_then(|t| t.summary_before.as_ref());
    let secs = r.tta.as_ref().map(|t| t.seconds).unwrap_or(0.0);
    say!("{} ({} grasps, TTA {secs:.1} s)", r.object, r.grasps.len());
    if let Some(b) = before {
        say!("  before: {}", line(b));
    }
    if let Some(a) = &r.summary {
        say!("  after:  {}", line(a));
    }
    Ok(())
}

/// Options of `grasptta table4`.
#[derive(Args)]
pub struct Table4Args {
    /// Folders of object meshes; every mesh of each, in name order, folder after folder (the
    /// sequence of TTA-online).
    #[arg(long)]
    pub objects: Vec<PathBuf>,
    /// Grasp sets (from `synth`) whose `--split` objects follow the folders' meshes.
    #[arg(long)]
    pub set: Vec<PathBuf>,
    /// The split of `--set` to use: train, val, test or out_of_domain.
    #[arg(long, default_value = "out_of_domain")]
    pub split: String,
    /// Grasps per object.
    #[arg(long, default_value_t = 20)]
    pub grasps: usize,
    /// Seed (the same latents for every row).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Several seeds, comma-separated: the whole table once per seed (in `OUT/sSEED`), then
    /// `OUT/table4.md` and `table4.json` with each column's mean over the seeds ± its
    /// standard error.
    #[arg(long, value_delimiter = ',', conflicts_with = "seed")]
    pub seeds: Vec<u64>,
    /// Modes after "w/o TTA", comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "offline,optm,noise,online,released")]
    pub modes: Vec<String>,
    /// GraspCVAE weights (default: the bundled ones).
    #[arg(long)]
    pub cvae: Option<PathBuf>,
    /// In which of the canonical frame's sign choices the networks see each object, grasp by
    /// grasp (as `generate --frames`).
    #[arg(long, value_enum, default_value_t = FramesArg::PerGrasp)]
    pub frames: FramesArg,
    /// ContactNet weights for every mode (default: the bundled ones; for noise the noise-trained ones).
    #[arg(long)]
    pub contactnet: Option<PathBuf>,
    #[command(flatten)]
    pub settings: TtaArgs,
    /// Output folder: one generate run per mode, table4.md and table4.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `grasptta table4`: `generate` over the objects once per mode, and the paper's Table 4
/// of them (the "w/o TTA" row is the prior grasps of the first mode's run: the same latents);
/// with `--seeds`, that once per seed and the table of their means.
pub fn run_table4(args: Table4Args) -> Result<()> {
    let modes: Vec<Mode> = args
        .modes
        .iter()
        .map(|m| Mode::parse(m).with_context(|| format!("--modes: '{m}' is not a TTA mode")))
        .collect::<Result<_>>()?;
    let mut files = Vec::new();
    for d in &args.objects {
        files.extend(crate::args::files_in(d, &["obj", "ply", "stl", "off"], "meshes")?);
    }
    for root in &args.set {
        let set = grasptta_dataset::shards::GraspSet::open(root)?;
        let before = files.len();
        for o in &set.manifest.objects {
            if serde_json::to_value(o.split)?.as_str() == Some(args.split.as_str()) {
                files.push(root.join(&o.path));
            }
        }
        if files.len() == before {
            bail!("'{}' has no objects in split '{}'", root.display(), args.split);
        }
    }
    if files.is_empty() {
        bail!("give --objects DIR or --set DIR");
    }
    let names = output_names(&files);
    if let Some(seed) = args
        .seeds
        .iter()
        .enumerate()
        .find_map(|(i, s)| args.seeds[..i].contains(s).then_some(s))
    {
        bail!("--seeds: seed {seed} is given twice");
    }
    let table = Table4 {
        configs: modes.iter().map(|&m| args.settings.config(m)).collect::<Result<_>>()?,
        cvae: args.cvae.clone(),
        contactnet: args.contactnet.clone(),
        objects: files
            .into_iter()
            .zip(names)
            .map(|(path, name)| ObjectJob { path, name })
            .collect(),
        grasps: args.grasps,
        frames: args.frames.into(),
    };
    let mut bar = indicatif::ProgressBar::hidden();
    let mut show = |event: Table4Event<'_>| -> Result<()> {
        match event {
            Table4Event::Seed(seed) => say!("seed {seed}"),
            Table4Event::Mode { mode, objects } => {
                bar = indicatif::ProgressBar::new(objects as u64);
                bar.set_style(
                    indicatif::ProgressStyle::with_template("{prefix} {bar:30} {pos}/{len} objects ({msg}), ETA {eta}")
                        .expect("valid template"),
                );
                bar.set_prefix(mode.name());
            }
            Table4Event::Object { name } => bar.set_message(name.to_string()),
            Table4Event::ObjectDone => bar.inc(1),
            Table4Event::Rows(rows) => {
                bar.finish_and_clear();
                say!("{}", report::table4_markdown(rows));
            }
            Table4Event::Table(table) => say!("{table}"),
        }
        Ok(())
    };
    // A printing error (a closed standard output) stops the printing and ends the command
    // with that error once the table is written.
    let mut printing = Ok(());
    let mut on_event = |event: Table4Event<'_>| {
        if printing.is_ok() {
            printing = show(event);
        }
    };
    if args.seeds.is_empty() {
        table.run(args.seed, &args.out, &mut on_event)?;
    } else {
        table.run_seeds(&args.seeds, &args.out, &mut on_event)?;
    }
    printing
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The measured preset holds the target in TTA-offline alone (the mode it was chosen on),
    /// the paper's never, and `--target` overrides either.
    #[test]
    fn offline_alone_holds_the_target_by_default_and_the_flag_overrides_it() {
        let measured = TtaArgs {
            preset: "measured".into(),
            ..TtaArgs::default()
        };
        let offline = measured.config(Mode::Offline).unwrap();
        assert_eq!(offline.target, Target::Initial);
        assert_eq!(offline.weights.lambda_refine, grasptta_tta::HELD_REFINE_WEIGHT);
        for mode in [Mode::Online, Mode::Noise, Mode::Optm] {
            let c = measured.config(mode).unwrap();
            assert_eq!(
                (c.target, c.weights.lambda_refine),
                (Target::Current, grasptta_tta::REFINE_WEIGHT),
                "{mode:?}"
            );
        }
        let paper = TtaArgs {
            preset: "paper".into(),
            ..TtaArgs::default()
        };
        assert_eq!(paper.config(Mode::Offline).unwrap().target, Target::Current);
        let current = TtaArgs {
            target: Some("current".into()),
            ..measured.clone()
        };
        assert_eq!(current.config(Mode::Offline).unwrap().target, Target::Current);
        let held = TtaArgs {
            target: Some("initial".into()),
            ..paper
        };
        assert_eq!(held.config(Mode::Online).unwrap().target, Target::Initial);
    }
}
