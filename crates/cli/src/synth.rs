//! `grasptta synth`: planned grasps on procedural objects or on a folder of meshes, written as a
//! grasp set (shards + manifest) with a summary and a sheet of renders.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use grasptta_dataset::objects::{generate, split, Family, Split, FAMILIES};
use grasptta_dataset::shards::{HandRef, SetWriter};
use grasptta_dataset::synth::{synthesize, SynthConfig, SynthGrasp};
use grasptta_geometry::io::{read_mesh, write_atomic, write_mesh};
use grasptta_geometry::render::{grasp_views, tile, Image, View};
use grasptta_geometry::{sampling, units::check_metres, Mesh};
use grasptta_metrics::summary::summarize;
use grasptta_metrics::{report, MetricsConfig, ObjectContext};
use rayon::prelude::*;

/// Options of `grasptta synth`.
#[derive(Args)]
pub struct SynthArgs {
    /// Procedural objects to make (families in turn: box, cylinder, …, blob).
    #[arg(long, conflicts_with = "meshes")]
    objects: Option<usize>,
    /// A folder of object meshes (OBJ, PLY, STL, OFF) in metres to plan grasps on instead.
    #[arg(long)]
    meshes: Option<PathBuf>,
    /// Scale applied to every mesh of --meshes (e.g. 0.001 for millimetres).
    #[arg(long, requires = "meshes")]
    scale: Option<f32>,
    /// Grasps kept per object at most.
    #[arg(long, default_value_t = 8)]
    grasps_per_object: usize,
    /// Seed of everything random.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The set's folder (created; its objects go to objects/).
    #[arg(long)]
    out: PathBuf,
    /// Hand model (default: the bundled procedural hand).
    #[arg(long)]
    hand: Option<PathBuf>,
    /// Object points per grasp in the shards.
    #[arg(long, default_value_t = 3000)]
    points: usize,
    /// Grasps per shard file.
    #[arg(long, default_value_t = 512)]
    per_shard: usize,
    /// Synthesiser settings as JSON (fields of `SynthConfig`), a file or inline.
    #[arg(long)]
    config: Option<String>,
    /// Plan only part I of N of the objects (every N-th from I, 0-based), e.g. one Slurm array
    /// task each into its own --out; `grasptta merge PART… -o SET` joins them.
    #[arg(long, value_parser = crate::args::parse_shard)]
    shard: Option<(usize, usize)>,
}

/// One object to plan on: its mesh, its path in the manifest, family and split.
struct Job {
    mesh: Mesh,
    path: String,
    family: Option<Family>,
    split: Split,
    seed: u64,
}

fn jobs(args: &SynthArgs) -> Result<Vec<Job>> {
    match (&args.objects, &args.meshes) {
        (Some(n), None) => Ok((0..*n)
            .map(|i| {
                let family = FAMILIES[i % FAMILIES.len()];
                let seed = args.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
                Job {
                    mesh: generate(family, seed),
                    path: format!("objects/{}_{i:05}.ply", family.name()),
                    family: Some(family),
                    split: split(family, seed),
                    seed,
                }
            })
            .collect()),
        (None, Some(dir)) => {
            let files = crate::args::files_in(dir, &["obj", "ply", "stl", "off"], "meshes")?;
            files
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let mut mesh = read_mesh(f)?;
                    check_metres(&mut mesh, f, args.scale)?;
                    // Real meshes are split by their index, 80/10/10 as the procedural ones.
                    let seed = args.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
                    Ok(Job {
                        mesh,
                        path: format!(
                            "objects/{}",
                            f.file_name().and_then(|n| n.to_str()).unwrap_or("mesh.obj")
                        ),
                        family: None,
                        split: split(Family::Box, seed),
                        seed,
                    })
                })
                .collect()
        }
        _ => bail!("give --objects N or --meshes DIR"),
    }
}

/// Runs the command; a run that fails removes the output folder it created.
pub fn run(args: SynthArgs) -> Result<()> {
    let out = args.out.clone();
    grasptta_geometry::io::in_new_folder(&out, || run_into(args))
}

fn run_into(args: SynthArgs) -> Result<()> {
    let model = grasptta_mano::format::load_hand(args.hand.as_deref())?;
    let config: SynthConfig = match &args.config {
        None => SynthConfig::default(),
        Some(text) => crate::args::json_arg(text, "synthesiser configuration")?,
    };
    config
        .check()
        .map_err(|e| anyhow::anyhow!("synthesiser configuration: {e}"))?;
    if args.points == 0 || args.grasps_per_object == 0 {
        bail!("--points and --grasps-per-object must be at least 1");
    }
    let mut jobs = jobs(&args)?;
    if let Some((i, n)) = args.shard {
        jobs = jobs.into_iter().skip(i).step_by(n).collect();
        if jobs.is_empty() {
            bail!("shard {i}/{n} has no objects");
        }
    }
    std::fs::create_dir_all(args.out.join("objects"))
        .with_context(|| format!("cannot create '{}'", args.out.display()))?;
    let settings = serde_json::json!({
        "synthesiser": config,
        "grasps_per_object": args.grasps_per_object,
        "source": if args.objects.is_some() { "procedural" } else { "meshes" },
    });
    let mut writer = SetWriter::create(
        &args.out,
        HandRef::of(&model)?,
        args.points,
        settings,
        args.seed,
        args.per_shard,
    )?;
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} objects, {msg}, ETA {eta}")
            .expect("valid template"),
    );
    let start = std::time::Instant::now();
    let (mut kept_total, mut candidates, mut passed) = (0usize, 0usize, 0usize);
    let mut all_metrics = Vec::new();
    let mut all_joints = Vec::new();
    let mut sheet: Vec<(Mesh, Mesh)> = Vec::new();
    // Objects in chunks: planned in parallel, written in order (the same seed, the same set).
    for chunk in jobs.chunks(16) {
        let results: Vec<Result<(Vec<SynthGrasp>, usize, usize)>> = chunk
            .par_iter()
            .map(|job| {
                let ctx = ObjectContext::new(&job.mesh, MetricsConfig::default())?;
                let r = synthesize(&job.mesh, &ctx, &model, &config, job.seed)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", job.path))?;
                let mut grasps = r.grasps;
                grasps.truncate(args.grasps_per_object);
                Ok((grasps, r.candidates, r.passed))
            })
            .collect();
        for (job, result) in chunk.iter().zip(results) {
            let (grasps, tried, ok) = result?;
            candidates += tried;
            passed += ok;
            write_mesh(&args.out.join(&job.path), &job.mesh, None)?;
            let id = writer.add_object(job.path.clone(), job.family.map(|f| f.name().to_string()), job.split);
            let points = sampling::sample_surface(&job.mesh, args.points, job.seed).points;
            let scale = job.mesh.bounding_box_diagonal();
            for g in grasps {
                all_metrics.push(g.metrics.clone());
                all_joints.push(model.joints_of(&g.hand.vertices));
                if sheet.len() < 16 && (kept_total % 3 == 0) {
                    sheet.push((job.mesh.clone(), g.hand.clone()));
                }
                kept_total += 1;
                writer.add_grasp(g.into_record(id, &points, scale))?;
            }
            bar.inc(1);
            bar.set_message(format!(
                "{kept_total} grasps, {:.2}/s",
                kept_total as f64 / start.elapsed().as_secs_f64()
            ));
        }
        // Without a terminal the bar draws nothing: a line per chunk for the logs of
        // background and cluster runs.
        if bar.is_hidden() {
            eprintln!(
                "{}/{} objects, {kept_total} grasps, {:.0} s",
                bar.position(),
                jobs.len(),
                start.elapsed().as_secs_f64()
            );
        }
    }
    bar.finish_and_clear();
    let manifest = writer.finish()?;
    let seconds = start.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "objects": jobs.len(),
        "grasps": kept_total,
        "candidates": candidates,
        "passed_filter": passed,
        "acceptance_rate": if candidates > 0 { passed as f64 / candidates as f64 } else { 0.0 },
        "seconds": seconds,
        "grasps_per_second": kept_total as f64 / seconds.max(1e-9),
        "splits": manifest.splits,
        "families": manifest.families,
        "metrics": summarize(&all_metrics, &all_joints),
    });
    write_atomic(
        &args.out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    if let Some(s) = summarize(&all_metrics, &all_joints) {
        write_atomic(
            &args.out.join("summary.md"),
            report::table1_markdown(&[("synth".into(), s)]).as_bytes(),
        )?;
    }
    if !sheet.is_empty() {
        write_sheet(&args.out.join("sheet.png"), &sheet)?;
    }
    say!(
        "{kept_total} grasps of {} objects in {seconds:.1} s ({:.2} grasps/s; {passed} of {candidates} candidates passed the filter) → {}",
        jobs.len(),
        kept_total as f64 / seconds.max(1e-9),
        args.out.display()
    );
    Ok(())
}

/// A 4-column sheet of grasps, each from the first of the hand views (object blue).
fn write_sheet(path: &Path, grasps: &[(Mesh, Mesh)]) -> Result<()> {
    let view = &View::hand_views()[..1];
    let tiles: Vec<Image> = grasps
        .iter()
        .map(|(object, hand)| grasp_views(object, hand, view, 240))
        .collect();
    if let Some(sheet) = tile(&tiles, 4, 0) {
        sheet.save_png(path)?;
    }
    Ok(())
}
