//! `grasptta evaluate`: the metrics of one grasp or a folder of grasps of one object; and
//! `grasptta report`: Table 1 and Fig. 9 of the paper from several `evaluate --json` results.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device};
use clap::Args;
use grasptta::{GraspReport, Report, RunReport};
use grasptta_geometry::io::{read_mesh, write_atomic};
use grasptta_geometry::Mesh;
use grasptta_mano::params::ParamsFile;
use grasptta_mano::{ManoLayer, ManoModel};
use grasptta_metrics::report::{self, ScatterSet};
use grasptta_metrics::summary::Summary;
use grasptta_metrics::{GraspMetrics, MetricsConfig, ObjectContext};
use rayon::prelude::*;

/// Options of `grasptta evaluate`.
#[derive(Args)]
pub struct EvaluateArgs {
    /// Object mesh (OBJ, PLY, STL, OFF), metres.
    #[arg(long)]
    object: PathBuf,
    /// Scale applied to the object first (e.g. 0.001 for millimetres).
    #[arg(long)]
    scale: Option<f32>,
    /// One grasp as a hand mesh in the object's frame.
    #[arg(long, conflicts_with_all = ["params", "dir"])]
    hand_mesh: Option<PathBuf>,
    /// One grasp as MANO parameters (the `hand export` JSON).
    #[arg(long, conflicts_with = "dir")]
    params: Option<PathBuf>,
    /// A folder of grasps: hand meshes (.obj, .ply, .stl, .off) and parameter files (.json).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Hand model for parameter files and finger counts (default: the bundled procedural hand).
    #[arg(long)]
    hand: Option<PathBuf>,
    /// Print JSON (one object per grasp and the summary) instead of a table.
    #[arg(long)]
    json: bool,
    /// Metric parameters as JSON (fields of `MetricsConfig`, `simulation` those of
    /// `SimulationConfig`; missing ones keep the reference's values), e.g.
    /// '{"voxel_pitch_m": 0.0025, "simulation": {"steps": 70}}'. A file name or the JSON itself.
    #[arg(long)]
    config: Option<String>,
    /// Direction of gravity in the object's frame, e.g. 0,1,0 for ObMan's camera frame (y down).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    gravity: Option<Vec<f32>>,
    #[command(flatten)]
    outputs: ReportOutputs,
    /// Per-grasp CSV file to write.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Name of this set of grasps in the table and the plot.
    #[arg(long, default_value = "grasps")]
    label: String,
    /// Evaluate only part I of N of the folder (I from 0; every N-th file of the sorted list),
    /// e.g. as a Slurm array task; `grasptta merge` joins the parts' JSON.
    #[arg(long, value_parser = crate::args::parse_shard)]
    shard: Option<(usize, usize)>,
}

/// Options of `grasptta merge`.
#[derive(Args)]
pub struct MergeArgs {
    /// The parts of a `--shard` run: `evaluate --json` results of one object, or grasp-set
    /// folders written by `synth`.
    #[arg(required = true)]
    results: Vec<PathBuf>,
    /// The merged result (a JSON file, or a set folder), in the parts' format.
    #[arg(short, long)]
    out: PathBuf,
}

/// The files of the paper-style report, shared by `evaluate` and `report`.
#[derive(Args)]
pub struct ReportOutputs {
    /// Table 1 of the paper to write: Markdown (.md) or CSV (.csv); may be repeated.
    #[arg(long)]
    table: Vec<PathBuf>,
    /// Fig. 9 of the paper to write as PNG: penetration volume against displacement.
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// Options of `grasptta report`.
#[derive(Args)]
pub struct ReportArgs {
    /// Results of `grasptta evaluate --json`, one per set of grasps (a column of the table).
    #[arg(required = true)]
    results: Vec<PathBuf>,
    /// Names of the sets, in the order of the results (default: the file names).
    #[arg(long)]
    label: Vec<String>,
    #[command(flatten)]
    outputs: ReportOutputs,
}

/// Runs `grasptta merge`: the parts must share the object and the configuration.
pub fn run_merge(args: MergeArgs) -> Result<()> {
    if args.results.iter().all(|p| p.join("manifest.json").is_file()) {
        let m = grasptta_dataset::shards::merge_sets(&args.results, &args.out, 512)?;
        say!(
            "{} grasps of {} objects → {}",
            m.splits.values().sum::<usize>(),
            m.objects.len(),
            args.out.display()
        );
        return Ok(());
    }
    if let Some(merged) = merge_generate_runs(&args.results)? {
        write_atomic(&args.out, serde_json::to_string_pretty(&merged)?.as_bytes())?;
        return Ok(());
    }
    let first_path = &args.results[0];
    let first = Report::read(first_path)?;
    let (object, config) = (first.object, first.config);
    // Each grasp with the part it came from, so that a grasp in two parts is refused by name.
    let mut grasps: Vec<(GraspReport, usize)> = first.grasps.into_iter().map(|g| (g, 0)).collect();
    for (i, path) in args.results.iter().enumerate().skip(1) {
        let r = Report::read(path)?;
        if r.object != object || r.config != config {
            bail!(
                "'{}' evaluated {} with other settings than '{}' ({}): merge parts of one run",
                path.display(),
                r.object,
                first_path.display(),
                object
            );
        }
        grasps.extend(r.grasps.into_iter().map(|g| (g, i)));
    }
    grasps.sort_by(|a, b| a.0.file.cmp(&b.0.file));
    if let Some(w) = grasps.windows(2).find(|w| w[0].0.file == w[1].0.file) {
        bail!(
            "'{}' and '{}' both hold grasp '{}': merge the parts of one `evaluate --shard` run, each once",
            args.results[w[0].1].display(),
            args.results[w[1].1].display(),
            w[0].0.file
        );
    }
    let grasps = grasps.into_iter().map(|(g, _)| g).collect();
    let merged = Report::new(object, config, grasps);
    write_atomic(&args.out, serde_json::to_string_pretty(&merged)?.as_bytes())?;
    Ok(())
}

/// `generate --shard` parts (their all.json) joined, objects in name order; `None` when the
/// results are not `generate` runs.
fn merge_generate_runs(parts: &[PathBuf]) -> Result<Option<RunReport>> {
    let mut objects = Vec::new();
    let mut failed = Vec::new();
    for (i, path) in parts.iter().enumerate() {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read '{}'", path.display()))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("'{}' is not JSON", path.display()))?;
        if value.get("objects").is_none() {
            if i == 0 {
                return Ok(None);
            }
            bail!(
                "'{}' is not the all.json of `grasptta generate` like the first part",
                path.display()
            );
        }
        let run: RunReport = serde_json::from_value(value)
            .with_context(|| format!("'{}' is not the all.json of `grasptta generate`", path.display()))?;
        objects.extend(run.objects.into_iter().map(|o| (o, i)));
        failed.extend(run.failed);
    }
    objects.sort_by(|a, b| a.0.object.cmp(&b.0.object));
    if let Some(w) = objects.windows(2).find(|w| w[0].0.object == w[1].0.object) {
        bail!(
            "'{}' and '{}' both hold object '{}': merge the parts of one `generate --shard` run, each once",
            parts[w[0].1].display(),
            parts[w[1].1].display(),
            w[0].0.object
        );
    }
    let objects = objects.into_iter().map(|(o, _)| o).collect();
    Ok(Some(RunReport::new(objects, failed)))
}

/// The metric parameters of `--config` (a file or inline JSON) and `--gravity`.
fn metrics_config(config: Option<&str>, gravity: Option<&[f32]>) -> Result<MetricsConfig> {
    let mut c: MetricsConfig = match config {
        None => MetricsConfig::default(),
        Some(text) => crate::args::json_arg(text, "metrics configuration")?,
    };
    if let Some(g) = gravity {
        if g.len() != 3 || g.iter().all(|&x| x == 0.0) || g.iter().any(|x| !x.is_finite()) {
            bail!("--gravity needs a finite, non-zero direction X,Y,Z, got {g:?}");
        }
        c.simulation.gravity_direction = [g[0], g[1], g[2]];
    }
    c.check().map_err(|e| anyhow::anyhow!("metrics configuration: {e}"))?;
    Ok(c)
}

impl ReportOutputs {
    /// Refuses file names whose format is unknown, before any work is done.
    fn check(&self) -> Result<()> {
        for path in &self.table {
            if !matches!(path.extension().and_then(|e| e.to_str()), Some("md" | "csv")) {
                bail!("--table '{}': give a .md or .csv file", path.display());
            }
        }
        if let Some(path) = &self.plot {
            if path.extension().and_then(|e| e.to_str()) != Some("png") {
                bail!("--plot '{}': give a .png file", path.display());
            }
        }
        Ok(())
    }

    /// Writes the table files and the plot for `sets` (label, summary, grasps); the Markdown
    /// table is printed when neither is asked for and `print` is set.
    fn write(&self, sets: &[(String, &Summary, &[GraspReport])], print: bool) -> Result<()> {
        let columns: Vec<(String, Summary)> = sets.iter().map(|(l, s, _)| (l.clone(), (*s).clone())).collect();
        for path in &self.table {
            let text = match path.extension().and_then(|e| e.to_str()) {
                Some("csv") => report::table1_csv(&columns),
                _ => report::table1_markdown(&columns),
            };
            write_atomic(path, text.as_bytes())?;
        }
        if let Some(path) = &self.plot {
            let scatter: Vec<ScatterSet> = sets
                .iter()
                .map(|(label, _, grasps)| ScatterSet {
                    label: label.clone(),
                    points: grasps
                        .iter()
                        .map(|g| {
                            (
                                g.metrics.penetration_volume_cm3.surface,
                                g.metrics.simulation_displacement_cm,
                            )
                        })
                        .collect(),
                })
                .collect();
            report::write_scatter_png(path, &scatter)?;
        }
        if print && self.table.is_empty() && self.plot.is_none() {
            say!("{}", report::table1_markdown(&columns).trim_end());
        }
        Ok(())
    }
}

/// Runs `grasptta report`.
pub fn run_report(args: ReportArgs) -> Result<()> {
    args.outputs.check()?;
    if !args.label.is_empty() && args.label.len() != args.results.len() {
        bail!(
            "{} labels for {} results: give one --label per result or none",
            args.label.len(),
            args.results.len()
        );
    }
    let mut reports = Vec::new();
    for (i, path) in args.results.iter().enumerate() {
        let r = Report::read(path)?;
        let label = args.label.get(i).cloned().unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| path.display().to_string())
        });
        reports.push((label, r));
    }
    let mut sets = Vec::new();
    for (label, r) in &reports {
        match &r.summary {
            Some(s) => sets.push((label.clone(), s, r.grasps.as_slice())),
            None => bail!("the result for '{label}' has no grasps"),
        }
    }
    args.outputs.write(&sets, true)
}

fn hand_from(path: &Path, model: &ManoModel) -> Result<Mesh> {
    if path.extension().and_then(|e| e.to_str()) == Some("json") {
        let p = ParamsFile::read(path)?;
        let layer = ManoLayer::new(model, p.layer_options()?, DType::F64, &Device::Cpu)?;
        let out = layer.forward(&p.to_params(model.num_betas, DType::F64, &Device::Cpu)?)?;
        Ok(out.to_meshes(layer.faces())?.remove(0))
    } else {
        Ok(read_mesh(path)?)
    }
}

/// Runs the command.
pub fn run(args: EvaluateArgs) -> Result<()> {
    args.outputs.check()?;
    let config = metrics_config(args.config.as_deref(), args.gravity.as_deref())?;
    let model = grasptta_mano::format::load_hand(args.hand.as_deref())?;
    let object = grasptta::read_object(&args.object, args.scale)?;
    let files: Vec<PathBuf> = match (&args.hand_mesh, &args.params, &args.dir) {
        (Some(m), None, None) => vec![m.clone()],
        (None, Some(p), None) => vec![p.clone()],
        (None, None, Some(d)) => {
            let mut f = crate::args::files_in(d, &["obj", "ply", "stl", "off", "json"], "grasps")?;
            if let Some((i, n)) = args.shard {
                f = f.into_iter().skip(i).step_by(n).collect();
                if f.is_empty() {
                    bail!("shard {i}/{n} of '{}' has no grasps", d.display());
                }
            }
            f
        }
        _ => bail!("give one of --hand-mesh, --params or --dir"),
    };
    if args.shard.is_some() && args.dir.is_none() {
        bail!("--shard splits a --dir of grasps");
    }
    let ctx = ObjectContext::new(&object, config.clone())?;
    let bar = if args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(files.len() as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} grasps, {per_sec}, ETA {eta}")
            .expect("valid template"),
    );
    let results: Vec<Result<GraspReport>> = files
        .par_iter()
        .map(|f| {
            let hand = hand_from(f, &model).with_context(|| format!("grasp '{}'", f.display()))?;
            let fingers =
                (hand.vertices.len() == model.num_vertices() && !model.fingers.is_empty()).then_some(&model.fingers);
            let metrics = ctx.evaluate(&hand, fingers)?;
            bar.inc(1);
            Ok(GraspReport {
                file: f.display().to_string(),
                metrics,
                joints: (hand.vertices.len() == model.num_vertices()).then(|| model.joints_of(&hand.vertices)),
                mano_params: None,
                kept: None,
            })
        })
        .collect();
    bar.finish_and_clear();
    let grasps: Vec<GraspReport> = results.into_iter().collect::<Result<_>>()?;
    let report = Report::new(args.object.display().to_string(), config, grasps);
    if let Some(path) = &args.csv {
        let rows: Vec<(String, GraspMetrics)> = report
            .grasps
            .iter()
            .map(|g| (g.file.clone(), g.metrics.clone()))
            .collect();
        write_atomic(path, report::grasps_csv(&rows).as_bytes())?;
    }
    if let Some(s) = &report.summary {
        args.outputs.write(&[(args.label.clone(), s, &report.grasps)], false)?;
    }
    if args.json {
        say!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report)?;
    }
    Ok(())
}

fn print_table(r: &Report) -> anyhow::Result<()> {
    say!("| grasp | depth (cm) | volume surface (cm³) | volume solid (cm³) | displacement (cm) | contact | object contact (%) | fingers | CMap |");
    say!("|---|---|---|---|---|---|---|---|---|");
    for g in &r.grasps {
        let m = &g.metrics;
        say!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2}{} | {} | {:.1} | {} | {:.1} |",
            g.file,
            m.penetration_depth_cm,
            m.penetration_volume_cm3.surface,
            m.penetration_volume_cm3.solid,
            m.simulation_displacement_cm,
            if m.simulation_disputed { " *" } else { "" },
            if m.contact { "yes" } else { "no" },
            m.object_contact_pct,
            m.fingers_in_contact
                .map(|n| n.to_string())
                .unwrap_or_else(|| "–".into()),
            m.cmap_score
        );
    }
    if let Some(s) = &r.summary {
        say!(
            "| mean ± std ({} grasps) | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.0} % | {:.1} | {} | {:.1} |",
            s.grasps,
            s.penetration_depth_cm.mean,
            s.penetration_depth_cm.std,
            s.penetration_volume_surface_cm3.mean,
            s.penetration_volume_surface_cm3.std,
            s.penetration_volume_solid_cm3.mean,
            s.penetration_volume_solid_cm3.std,
            s.simulation_displacement_cm.mean,
            s.simulation_displacement_cm.std,
            s.contact_ratio_pct,
            s.object_contact_pct.mean,
            s.fingers_in_contact.map(|f| format!("{:.1}", f.mean)).unwrap_or_else(|| "–".into()),
            s.cmap_score.mean
        );
        let disputed = r.grasps.iter().filter(|g| g.metrics.simulation_disputed).count();
        if disputed > 0 {
            say!(
                "\n* {disputed} grasp(s) penetrate deeper than {} cm: how far the simulation pushes hand and object apart decides their displacement, and physics engines disagree there.",
                100.0 * r.config.disputed_depth_m
            );
        }
        if let Some(d) = &s.diversity {
            say!(
                "\nDiversity (k-means on 21 joints, k = {}): entropy {:.2}, cluster size {:.2} cm",
                d.k,
                d.entropy,
                d.cluster_size_cm
            );
        }
    }
    Ok(())
}
