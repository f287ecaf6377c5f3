//! `grasptta generate`: grasps of one mesh or a folder of meshes from the GraspCVAE, adapted at
//! test time (grasptta-tta), measured with every metric, written as meshes, renders and JSON.
//! This file parses, loops over objects and writes; the method lives in `grasptta-tta`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device};
use clap::Args;
use grasptta_contactnet::ContactNet;
use grasptta_geometry::contact::point_contact_map;
use grasptta_geometry::frame::{HalfTurn, RigidMotion};
use grasptta_geometry::io::{read_mesh, remove_finished_mark, write_atomic, write_mesh};
use grasptta_geometry::neighbours::PointCloud;
use grasptta_geometry::query::MeshQuery;
use grasptta_geometry::render::{grasp_views, tile, Image, View};
use grasptta_geometry::{units::check_metres, Mesh};
use grasptta_grasp_cvae::losses::HandCentric;
use grasptta_grasp_cvae::GraspCvae;
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel, ManoParams};
use grasptta_metrics::report;
use grasptta_metrics::summary::{summarize, Summary};
use grasptta_metrics::{GraspMetrics, MetricsConfig, ObjectContext};
use grasptta_pointnet::{ObjectFrame, ObjectPoints, PlacedObject};
use grasptta_tta::{Adapter, KeepFilter, Latents, Mode, Networks, Selection, Target, Terms, TtaConfig, TtaWeights};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::evaluate::{GraspReport, Report};
use crate::weights::BundledContactNet;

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
    #[arg(long, value_enum, default_value_t = Frames::PerGrasp)]
    pub frames: Frames,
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

/// In which frames the networks see an object, grasp by grasp. The canonical frame fixes the
/// object's axes, but their signs only by third moments, which sampling decides on a nearly
/// symmetric object; and the GraspCVAE puts every grasp of one frame in about one place
/// (docs/quality.md "The prior stage collapses the placement"). The four sign choices
/// ([`HalfTurn`]) are equally canonical, and the network grasps as well in each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Frames {
    /// Each grasp in one of the four sign choices, as evenly as the number of grasps allows,
    /// in an order drawn from the seed: up to four placements per object.
    PerGrasp,
    /// Every grasp in the sign choice that [`grasptta_geometry::frame::canonical_frame`] picks.
    Fixed,
}

impl Frames {
    /// The turn after the canonical frame of each of `k` grasps drawn with `seed`; no turns for
    /// networks trained in the `centred` frame, which saw objects in every orientation.
    pub fn turns(self, frame: ObjectFrame, k: usize, seed: u64) -> Vec<HalfTurn> {
        if self == Frames::Fixed || frame != ObjectFrame::Canonical {
            return vec![HalfTurn::None; k];
        }
        let mut turns: Vec<HalfTurn> = (0..k).map(|i| HalfTurn::ALL[i % 4]).collect();
        // A stream of its own (the latents and the TTA batch use the seed itself).
        turns.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x7475_726e));
        turns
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
    /// docs/quality.md "Latents from the training grasps' codes").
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

/// What `generate` records about the adaptation of one object, beside the metrics.
#[derive(Serialize, Deserialize, Clone)]
pub struct TtaRecord {
    /// The settings.
    pub config: TtaConfig,
    /// Object points the networks saw.
    pub points: usize,
    /// The seed.
    pub seed: u64,
    /// The frame the networks saw the object in.
    pub frame: ObjectFrame,
    /// The motion from the mesh's own frame into the networks' (x ↦ R·x + t, metres), before
    /// each grasp's turn; grasps are written in the mesh's own frame.
    pub motion: RigidMotion,
    /// For each grasp, the half-turn that followed `motion` into the frame it was generated in.
    #[serde(default)]
    pub turns: Vec<HalfTurn>,
    /// Seconds for the cascade and the adaptation of this object (metrics not included).
    pub seconds: f64,
    /// L_TTA's terms at the start and after each step.
    pub losses: Vec<Terms>,
    /// For each grasp, the iterate returned (0: the start; i: after step i).
    #[serde(default)]
    pub chosen: Vec<usize>,
    /// The grasps before adaptation (the GraspCVAE's prior, same latents), with their metrics.
    pub before: Vec<GraspReport>,
    /// Their summary.
    pub summary_before: Option<Summary>,
}

/// The loaded networks and hand, shared by every object of a run.
pub struct Pipeline {
    model: ManoModel,
    layer: ManoLayer,
    cvae: GraspCvae,
    cvae_vars: candle_nn::VarMap,
    contactnet: ContactNet,
    prior: Vec<u32>,
    points: usize,
    /// The frame both networks were trained in.
    frame: ObjectFrame,
}

impl Pipeline {
    /// Loads the hand and the weights for `mode`, checking that they fit each other.
    pub fn load(
        hand: Option<&Path>,
        cvae: Option<&Path>,
        contactnet: Option<&Path>,
        mode: Mode,
        points: Option<usize>,
    ) -> Result<Self> {
        let dev = Device::Cpu;
        let model = grasptta_mano::format::load_hand(hand)?;
        let (cvae, cvae_vars, frame) = crate::weights::cvae(cvae, &dev)?;
        let bundled = if mode == Mode::Noise {
            BundledContactNet::Noise
        } else {
            BundledContactNet::Plain
        };
        let (contactnet, contact_frame) = crate::weights::contactnet(contactnet, bundled, &dev)?;
        // A ContactNet trained on centred objects saw them in every orientation, so it reads
        // canonical ones too; one trained on canonical objects only knows those.
        if contact_frame == ObjectFrame::Canonical && frame != ObjectFrame::Canonical {
            bail!(
                "the ContactNet was trained on canonical objects only and the GraspCVAE on {} ones: give a ContactNet trained with --frame centred, or a GraspCVAE with --frame canonical",
                frame.name()
            );
        }
        let cn = contactnet.config();
        if model.num_betas != 10 {
            bail!(
                "the GraspCVAE's 61-D output needs a hand with 10 shape components; '{}' has {}",
                hand.map(|p| p.display().to_string())
                    .unwrap_or_else(|| "the bundled hand".into()),
                model.num_betas
            );
        }
        if cn.variant == grasptta_contactnet::Variant::Reference && cn.hand_points != model.num_vertices() {
            bail!(
                "this ContactNet was trained for hands of {} vertices; the hand has {}: pass the hand it was trained with (--hand)",
                cn.hand_points,
                model.num_vertices()
            );
        }
        let points = match (points, cn.variant) {
            (Some(n), grasptta_contactnet::Variant::Reference) if n != cn.object_points => {
                bail!(
                    "the reference ContactNet takes exactly {} object points, not --points {n}",
                    cn.object_points
                )
            }
            (Some(n), _) if !(16..=20_000).contains(&n) => bail!("--points must be 16 to 20000, got {n}"),
            (Some(n), _) => n,
            (None, grasptta_contactnet::Variant::Reference) => cn.object_points,
            (None, _) => 1024,
        };
        let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
        let prior = model.contact_prior_vertices();
        if prior.is_empty() {
            bail!("the hand model has no contact-prior regions (region.* tensors); TTA's L_H needs them");
        }
        Ok(Pipeline {
            model,
            layer,
            cvae,
            cvae_vars,
            contactnet,
            prior,
            points,
            frame,
        })
    }

    /// The adapter for one sequence of objects.
    pub fn adapter(&self, config: TtaConfig) -> Result<Adapter<'_>> {
        Ok(Adapter::new(
            Networks {
                cvae: &self.cvae,
                cvae_vars: &self.cvae_vars,
                contactnet: &self.contactnet,
                layer: &self.layer,
                prior: &self.prior,
            },
            config,
        )?)
    }

    /// The hand model.
    pub fn model(&self) -> &ManoModel {
        &self.model
    }
}

/// Reads and checks one object mesh.
pub fn read_object(path: &Path, scale: Option<f32>) -> Result<Mesh> {
    let mut mesh = read_mesh(path)?;
    if mesh.triangles.is_empty() || mesh.vertices.is_empty() {
        bail!("'{}' has no triangles: give a surface mesh", path.display());
    }
    check_metres(&mut mesh, path, scale)?;
    Ok(mesh)
}

/// Hand meshes of K parameter vectors (networks' frame), hand i moved by `backs[i]` into the
/// mesh's frame.
fn hand_meshes(layer: &ManoLayer, params: &ManoParams, backs: &[RigidMotion]) -> Result<Vec<Mesh>> {
    let mut meshes = layer.forward(params)?.to_meshes(layer.faces())?;
    for (m, back) in meshes.iter_mut().zip(backs) {
        for v in &mut m.vertices {
            *v = back.apply_f32(*v);
        }
    }
    Ok(meshes)
}

/// Rows of a [K, 61] parameter tensor (networks' frame), row i moved by `backs[i]` into the
/// mesh's frame: they give the hands of [`hand_meshes`].
fn parameter_rows(params: &ManoParams, model: &ManoModel, backs: &[RigidMotion]) -> Result<Vec<Vec<f32>>> {
    use grasptta_mano::reference_layout::{moved, LEN};
    let rows: Vec<Vec<f32>> = params.to_reference_vector()?.to_dtype(DType::F32)?.to_vec2()?;
    rows.into_iter()
        .zip(backs)
        .map(|(r, back)| {
            let r: [f32; LEN] = r
                .try_into()
                .map_err(|_| anyhow::anyhow!("a parameter row is not 61 long"))?;
            Ok(moved(&r, model, back).to_vec())
        })
        .collect()
}

/// One object as each of K grasps sees it: the object in each frame used, and which frame each
/// grasp is in.
struct GraspFrames {
    /// The object placed in each frame used (the base placement turned).
    frames: Vec<PlacedObject>,
    /// For each grasp, its frame's index in `frames`.
    rows: Vec<usize>,
}

impl GraspFrames {
    fn new(placed: &PlacedObject, turns: &[HalfTurn]) -> Result<Self> {
        let used: Vec<HalfTurn> = HalfTurn::ALL.into_iter().filter(|t| turns.contains(t)).collect();
        let rows = turns
            .iter()
            .map(|t| used.iter().position(|u| u == t).expect("every turn is used"))
            .collect();
        let frames = used
            .iter()
            .map(|&t| placed.turned(t))
            .collect::<candle_core::Result<_>>()?;
        Ok(GraspFrames { frames, rows })
    }

    /// The points the networks see: a batch of one when every grasp shares a frame, else one
    /// row per grasp.
    fn points(&self) -> Result<ObjectPoints> {
        if let [one] = &self.frames[..] {
            return Ok(one.points.clone());
        }
        let clouds: Vec<&ObjectPoints> = self.frames.iter().map(|f| &f.points).collect();
        Ok(ObjectPoints::cat(&clouds)?.rows(&self.rows)?)
    }

    /// Each of `surfaces` (one per frame) as [`Self::points`] lays them out.
    fn per_grasp<'a>(&self, surfaces: &'a [MeshQuery]) -> Vec<&'a MeshQuery> {
        match surfaces {
            [one] => vec![one],
            _ => self.rows.iter().map(|&r| &surfaces[r]).collect(),
        }
    }

    /// For each grasp, the motion from its frame back into the mesh's own.
    fn backs(&self) -> Vec<RigidMotion> {
        self.rows.iter().map(|&r| self.frames[r].motion.inverse()).collect()
    }
}

/// Blue (0) → red (1) colour of a contact value.
fn heat(v: f32) -> [u8; 3] {
    let v = v.clamp(0.0, 1.0);
    [
        (60.0 + 195.0 * v) as u8,
        (110.0 * (1.0 - v) + 40.0) as u8,
        (220.0 * (1.0 - v) + 30.0) as u8,
    ]
}

/// Three views of each grasp before (left) and after (right) adaptation, one row per grasp.
fn write_sheet(path: &Path, object: &Mesh, before: &[Mesh], after: &[Mesh], size: u32) -> Result<()> {
    let views = View::hand_views();
    let panels: Vec<Image> = before
        .par_iter()
        .zip(after)
        .flat_map(|(b, a)| {
            [
                grasp_views(object, b, &views, size),
                grasp_views(object, a, &views, size),
            ]
        })
        .collect();
    if let Some(sheet) = tile(&panels, 2, 8) {
        sheet.save_png(path)?;
    }
    Ok(())
}

/// Measures `hands` of `object` in parallel; `file` names each grasp.
fn measure(
    ctx: &ObjectContext,
    model: &ManoModel,
    hands: &[Mesh],
    rows: &[Vec<f32>],
    file: &(dyn Fn(usize) -> String + Sync),
) -> Result<Vec<GraspReport>> {
    let fingers = (!model.fingers.is_empty()).then_some(&model.fingers);
    hands
        .par_iter()
        .zip(rows)
        .enumerate()
        .map(|(i, (hand, row))| {
            Ok(GraspReport {
                file: file(i),
                metrics: ctx.evaluate(hand, fingers)?,
                joints: Some(model.joints_of(&hand.vertices)),
                mano_params: Some(row.clone()),
                kept: None,
            })
        })
        .collect()
}

/// Whether a grasp passes the released script's keep-filter.
fn keeps(filter: &KeepFilter, m: &GraspMetrics) -> bool {
    m.penetration_volume_cm3.surface < filter.max_volume_cm3
        && m.simulation_displacement_cm < filter.max_displacement_cm
        && (m.contact || !filter.require_contact)
}

/// What every object of a run shares.
pub struct RunSettings {
    /// Grasps per object.
    pub grasps: usize,
    /// The seed of the samples, latents and TTA batch.
    pub seed: u64,
    /// Pixels per panel of the render sheet.
    pub tile: u32,
    /// Whether the grasps before TTA are measured too (`table4` measures them once).
    pub measure_before: bool,
    /// The frames the networks see the object in.
    pub frames: Frames,
}

/// Generates, adapts, measures and writes the grasps of one object into `dir`.
pub fn run_object(
    pipeline: &Pipeline,
    adapter: &mut Adapter<'_>,
    path: &Path,
    mesh: &Mesh,
    settings: &RunSettings,
    dir: &Path,
) -> Result<Report> {
    let (k, seed) = (settings.grasps, settings.seed);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create '{}'", dir.display()))?;
    // grasps.json, written last, marks a finished object: an earlier run's goes first, so a
    // run killed half-way leaves no report beside other meshes.
    remove_finished_mark(&dir.join("grasps.json"))?;
    grasptta_geometry::io::remove_stale_temporaries(dir);
    let start = Instant::now();
    let placed = pipeline
        .frame
        .place(mesh, pipeline.points, seed, DType::F32, &Device::Cpu)?;
    let turns = settings.frames.turns(pipeline.frame, k, seed);
    let frames = GraspFrames::new(&placed, &turns)?;
    let (points, backs) = (&frames.points()?, frames.backs());
    let layer = &pipeline.layer;
    let model = pipeline.model();
    let on_object = || format!("object '{}'", path.display());
    let prior = adapter.prior(points, k, seed).with_context(on_object)?;
    // L_depth's inside test and closest points, on the mesh where the networks see it.
    let surfaces: Option<Vec<MeshQuery>> = adapter
        .config()
        .needs_surface()
        .then(|| frames.frames.par_iter().map(|f| MeshQuery::new(&f.mesh)).collect())
        .transpose()?;
    let surfaces = surfaces.as_deref().map(|s| frames.per_grasp(s));
    let prior_seconds = start.elapsed().as_secs_f64();
    let before = hand_meshes(layer, &prior.before, &backs)?;
    let before_rows = parameter_rows(&prior.before, model, &backs)?;
    // With no adaptation the prior grasps are the results: measured either way.
    let measure_before = settings.measure_before || adapter.config().mode == Mode::None;
    // The object's preparation (mostly its convex decomposition, one thread) and the prior
    // grasps' metrics run beside the adaptation and fill its serial stretches.
    let (adapted, prepared) = std::thread::scope(|scope| {
        let side = scope.spawn(|| -> Result<(ObjectContext, Vec<GraspReport>)> {
            let ctx = ObjectContext::new(mesh, MetricsConfig::default())?;
            let reports = if measure_before {
                measure(&ctx, model, &before, &before_rows, &|i| format!("prior_{i:03}"))?
            } else {
                Vec::new()
            };
            Ok((ctx, reports))
        });
        let refine_start = Instant::now();
        let adapted = adapter
            .refine(points, surfaces.as_deref(), prior)
            .with_context(on_object)
            .map(|a| (a, refine_start.elapsed().as_secs_f64()));
        let prepared = side
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("measuring the prior grasps panicked")));
        (adapted, prepared)
    });
    let ((adapted, refine_seconds), (ctx, mut before_reports)) = (adapted?, prepared?);
    let seconds = prior_seconds + refine_seconds;
    let after = hand_meshes(layer, &adapted.after, &backs)?;
    let after_rows = parameter_rows(&adapted.after, model, &backs)?;

    // ContactNet's map of the adapted grasps (their mean), on the object's vertices: point i
    // is the same sample in every frame.
    let per_grasp = match points.batch() {
        1 => points.repeat(k)?,
        _ => points.clone(),
    };
    let maps: Vec<Vec<f32>> = pipeline
        .contactnet
        .contact_map(&per_grasp, &layer.forward(&adapted.after)?)?
        .values()
        .to_vec2()?;
    let mean_map: Vec<f32> = (0..pipeline.points)
        .map(|i| maps.iter().map(|m| m[i]).sum::<f32>() / maps.len() as f32)
        .collect();
    let back = placed.motion.inverse();
    let sample: Vec<[f32; 3]> = placed
        .points
        .xyz()
        .squeeze(0)?
        .to_vec2::<f32>()?
        .into_iter()
        .map(|p| back.apply_f32([p[0], p[1], p[2]]))
        .collect();
    let cloud = PointCloud::new(&sample);
    let object_colours: Vec<[u8; 3]> = mesh
        .vertices
        .iter()
        .map(|v| heat(mean_map[cloud.nearest(v).0]))
        .collect();
    write_mesh(&dir.join("object.ply"), mesh, Some(&object_colours))?;
    for (i, hand) in after.iter().enumerate() {
        // Each vertex by the pseudo contact value Ω of its distance to the object's samples.
        let colours: Vec<[u8; 3]> = point_contact_map(&hand.vertices, &sample)
            .into_iter()
            .map(heat)
            .collect();
        write_mesh(&dir.join(format!("grasp_{i:03}.ply")), hand, Some(&colours))?;
    }
    write_sheet(&dir.join("sheet.png"), mesh, &before, &after, settings.tile)?;

    // Grasps that TTA left as they were (mode none, or nothing adapted) were measured as the
    // prior's.
    let mut grasps = if measure_before && after_rows == before_rows {
        before_reports
            .iter()
            .enumerate()
            .map(|(i, g)| GraspReport {
                file: format!("grasp_{i:03}.ply"),
                ..g.clone()
            })
            .collect()
    } else {
        measure(&ctx, model, &after, &after_rows, &|i| format!("grasp_{i:03}.ply"))?
    };
    if !settings.measure_before {
        before_reports.clear();
    }
    let config = *adapter.config();
    if let Some(filter) = &config.keep {
        for g in &mut grasps {
            g.kept = Some(keeps(filter, &g.metrics));
        }
    }
    let summary_before = Report::summary_of(&before_reports);
    let tta = TtaRecord {
        config,
        points: pipeline.points,
        seed,
        frame: pipeline.frame,
        motion: placed.motion,
        turns,
        seconds,
        losses: adapted.losses,
        chosen: adapted.chosen,
        before: before_reports,
        summary_before,
    };
    let report = Report::new(path.display().to_string(), ctx.config().clone(), grasps).with_tta(tta);
    write_atomic(
        &dir.join("grasps.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    Ok(report)
}

/// The JSON of a run over a folder (`all.json`): each object's report and the failures.
#[derive(Serialize, Deserialize, Default)]
pub struct RunReport {
    /// Reports of the objects that ran.
    pub objects: Vec<Report>,
    /// Objects that failed, with the reason.
    pub failed: Vec<(String, String)>,
    /// Summary over every grasp of every object before adaptation.
    pub summary_before: Option<Summary>,
    /// The same after adaptation.
    pub summary: Option<Summary>,
}

impl RunReport {
    /// Pooled summaries of `objects`.
    pub fn new(objects: Vec<Report>, failed: Vec<(String, String)>) -> Self {
        let pool =
            |f: &dyn Fn(&Report) -> Vec<GraspMetrics>| -> Vec<GraspMetrics> { objects.iter().flat_map(f).collect() };
        let after = pool(&|r| r.kept_metrics());
        let before = pool(&|r| {
            r.tta
                .as_ref()
                .map(|t| t.before.iter().map(|g| g.metrics.clone()).collect())
                .unwrap_or_default()
        });
        RunReport {
            summary_before: summarize(&before, &[]),
            summary: summarize(&after, &[]),
            objects,
            failed,
        }
    }

    /// Table 1 with the pooled columns before and after adaptation.
    pub fn table(&self, mode: &str) -> String {
        let mut columns = Vec::new();
        if let Some(s) = &self.summary_before {
            columns.push(("w/o TTA".to_string(), s.clone()));
        }
        if let Some(s) = &self.summary {
            columns.push((format!("TTA ({mode})"), s.clone()));
        }
        report::table1_markdown(&columns)
    }
}

/// The names of the objects' output folders: each file's stem, and where a stem is taken
/// already (`mug.obj` beside `mug.ply`, or two sets' `box_00010`) the first free of `stem_2`,
/// `stem_3`, …, so that no object's outputs overwrite another's.
fn output_names(files: &[PathBuf]) -> Vec<String> {
    let mut used = std::collections::HashSet::new();
    files
        .iter()
        .map(|path| {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "object".into());
            let name = (1..)
                .map(|k| if k == 1 { stem.clone() } else { format!("{stem}_{k}") })
                .find(|n| !used.contains(n))
                .expect("an unused name");
            used.insert(name.clone());
            name
        })
        .collect()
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
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create '{}'", args.out.display()))?;
    for finished in ["all.json", "table.md"] {
        remove_finished_mark(&args.out.join(finished))?;
    }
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
        frames: args.frames,
    };
    let (mut reports, mut failed) = (Vec::new(), Vec::new());
    let current = std::rc::Rc::new(std::cell::RefCell::new(String::new()));
    let (b, c) = (bar.clone(), current.clone());
    adapter.set_progress(move |i, n| b.set_message(format!("{}, TTA iteration {i}/{n}", c.borrow())));
    for (path, name) in files.iter().zip(names) {
        current.replace(name.clone());
        bar.set_message(name.clone());
        let result = read_object(path, args.scale)
            .and_then(|mesh| run_object(&pipeline, &mut adapter, path, &mesh, &settings, &args.out.join(&name)));
        match result {
            Ok(r) => reports.push(r),
            Err(e) if files.len() > 1 => {
                bar.suspend(|| eprintln!("skipped '{}': {e:#}", path.display()));
                failed.push((path.display().to_string(), format!("{e:#}")));
            }
            Err(e) => return Err(e),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let run = RunReport::new(reports, failed);
    if args.objects.is_some() {
        write_atomic(
            &args.out.join("all.json"),
            serde_json::to_string_pretty(&run)?.as_bytes(),
        )?;
        write_atomic(&args.out.join("table.md"), run.table(mode.name()).as_bytes())?;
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
    #[arg(long, value_enum, default_value_t = Frames::PerGrasp)]
    pub frames: Frames,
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
    if args.seeds.is_empty() {
        return table4_at(&args, &modes, &files, &names, args.seed, &args.out).map(|_| ());
    }
    let mut tables = Vec::new();
    for &seed in &args.seeds {
        say!("seed {seed}");
        tables.push(table4_at(
            &args,
            &modes,
            &files,
            &names,
            seed,
            &args.out.join(format!("s{seed}")),
        )?);
    }
    let rows = report::table4_over_seeds(&tables).map_err(anyhow::Error::msg)?;
    let table = report::table4_seeds_markdown(&rows, args.seeds.len());
    write_atomic(&args.out.join("table4.md"), table.as_bytes())?;
    let json = serde_json::json!({ "rows": rows, "seeds": args.seeds, "objects": files, "grasps": args.grasps });
    write_atomic(
        &args.out.join("table4.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    say!("{table}");
    Ok(())
}

/// One Table 4 at `seed` into `out` (a folder per mode, `table4.md`, `table4.json`); its rows.
fn table4_at(
    args: &Table4Args,
    modes: &[Mode],
    files: &[PathBuf],
    names: &[String],
    seed: u64,
    out: &Path,
) -> Result<Vec<(String, Summary)>> {
    let mut rows: Vec<(String, Summary)> = Vec::new();
    let mut runs = Vec::new();
    let mut settings = RunSettings {
        grasps: args.grasps,
        seed,
        tile: 160,
        measure_before: true,
        frames: args.frames,
    };
    for &mode in modes {
        let pipeline = Pipeline::load(None, args.cvae.as_deref(), args.contactnet.as_deref(), mode, None)?;
        let mut adapter = pipeline.adapter(args.settings.config(mode)?)?;
        let bar = indicatif::ProgressBar::new(files.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} {bar:30} {pos}/{len} objects ({msg}), ETA {eta}")
                .expect("valid template"),
        );
        bar.set_prefix(mode.name());
        let mut reports = Vec::new();
        for (path, name) in files.iter().zip(names) {
            bar.set_message(name.clone());
            let mesh = read_object(path, None)?;
            let dir = out.join(mode.name()).join(name);
            settings.measure_before = rows.is_empty();
            reports.push(run_object(&pipeline, &mut adapter, path, &mesh, &settings, &dir)?);
            bar.inc(1);
        }
        bar.finish_and_clear();
        let run = RunReport::new(reports, Vec::new());
        if rows.is_empty() {
            if let Some(s) = &run.summary_before {
                rows.push(("w/o TTA".into(), s.clone()));
            }
        }
        if let Some(s) = &run.summary {
            rows.push((format!("TTA-{}", mode.name()), s.clone()));
        }
        write_atomic(
            &out.join(mode.name()).join("all.json"),
            serde_json::to_string_pretty(&run)?.as_bytes(),
        )?;
        runs.push((
            mode.name(),
            run.objects
                .iter()
                .map(|r| r.tta.as_ref().map(|t| t.config))
                .next()
                .flatten(),
        ));
        say!("{}", report::table4_markdown(&rows));
    }
    let table = report::table4_markdown(&rows);
    write_atomic(&out.join("table4.md"), table.as_bytes())?;
    let json =
        serde_json::json!({ "rows": rows, "settings": runs, "objects": files, "grasps": args.grasps, "seed": seed });
    write_atomic(
        &out.join("table4.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    say!("{table}");
    Ok(rows)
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

    /// Same stems from two folders or two formats get distinct folders, in order; a file whose
    /// own stem an earlier suffixed name took is suffixed in turn.
    #[test]
    fn output_names_never_repeat() {
        let files: Vec<PathBuf> = [
            "a/box_00010.ply",
            "b/box_00010.ply",
            "a/mug.obj",
            "a/mug.ply",
            "c/mug_2.obj",
            "c/box_00010.off",
        ]
        .iter()
        .map(PathBuf::from)
        .collect();
        let names = output_names(&files);
        assert_eq!(
            names,
            ["box_00010", "box_00010_2", "mug", "mug_2", "mug_2_2", "box_00010_3"]
        );
        let unique: std::collections::HashSet<_> = names.iter().collect();
        assert_eq!(unique.len(), files.len());
    }

    #[test]
    fn per_grasp_frames_are_balanced_seeded_and_only_for_canonical_weights() {
        let count = |t: &[HalfTurn], h: HalfTurn| t.iter().filter(|&&x| x == h).count();
        let turns = Frames::PerGrasp.turns(ObjectFrame::Canonical, 10, 3);
        for h in HalfTurn::ALL {
            assert!((2..=3).contains(&count(&turns, h)), "{turns:?}");
        }
        assert_eq!(turns, Frames::PerGrasp.turns(ObjectFrame::Canonical, 10, 3));
        assert_ne!(turns, Frames::PerGrasp.turns(ObjectFrame::Canonical, 10, 4));
        for (frames, frame) in [
            (Frames::Fixed, ObjectFrame::Canonical),
            (Frames::PerGrasp, ObjectFrame::Centred),
        ] {
            assert_eq!(frames.turns(frame, 5, 3), vec![HalfTurn::None; 5]);
        }
    }

    #[test]
    fn each_grasps_points_go_back_to_the_same_samples_of_the_mesh() {
        let mesh = grasptta_geometry::shapes::uv_sphere([0.3, -0.1, 0.2], 0.04, 8, 16);
        let placed = ObjectFrame::Canonical
            .place(&mesh, 32, 1, DType::F32, &Device::Cpu)
            .unwrap();
        let turns = [HalfTurn::Z, HalfTurn::None, HalfTurn::Z, HalfTurn::X];
        let frames = GraspFrames::new(&placed, &turns).unwrap();
        assert_eq!(frames.frames.len(), 3);
        let points: Vec<Vec<Vec<f32>>> = frames.points().unwrap().xyz().to_vec3().unwrap();
        let samples: Vec<Vec<f32>> = placed.points.xyz().squeeze(0).unwrap().to_vec2().unwrap();
        let base_back = placed.motion.inverse();
        for (i, back) in frames.backs().iter().enumerate() {
            // Row i is turned as grasp i's turn says (x and y negated by a half-turn about z).
            let sign = turns[i].motion().rotation;
            for (p, q) in points[i].iter().zip(&samples) {
                assert!((0..3).all(|k| p[k] == sign[4 * k] as f32 * q[k]), "grasp {i}");
                let (a, b) = (
                    back.apply_f32([p[0], p[1], p[2]]),
                    base_back.apply_f32([q[0], q[1], q[2]]),
                );
                assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6), "grasp {i}: {a:?} vs {b:?}");
            }
        }
        let one = GraspFrames::new(&placed, &[HalfTurn::None; 3]).unwrap();
        assert_eq!(one.points().unwrap().batch(), 1);
    }
}
