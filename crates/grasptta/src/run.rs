//! Generating, adapting, measuring and writing the grasps of one object, and of a sequence of
//! objects (the order of TTA-online), into output folders.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device};
use grasptta_geometry::contact::point_contact_map;
use grasptta_geometry::io::{read_mesh, remove_finished_mark, write_atomic, write_mesh};
use grasptta_geometry::neighbours::PointCloud;
use grasptta_geometry::query::MeshQuery;
use grasptta_geometry::render::{grasp_views, tile, Image, View};
use grasptta_geometry::{units::check_metres, Mesh};
use grasptta_mano::ManoModel;
use grasptta_metrics::{MetricsConfig, ObjectContext};
use grasptta_tta::{Adapter, Mode};
use rayon::prelude::*;

use crate::error::{Context, Error, Result};
use crate::frames::{hand_meshes, parameter_rows, Frames, GraspFrames};
use crate::report::{GraspReport, Report, RunReport, TtaRecord};
use crate::Pipeline;

/// What every object of a run shares.
#[derive(Clone, Debug)]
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

impl Default for RunSettings {
    /// `generate`'s defaults: 10 grasps, seed 0, 200-pixel panels.
    fn default() -> Self {
        RunSettings {
            grasps: 10,
            seed: 0,
            tile: 200,
            measure_before: false,
            frames: Frames::PerGrasp,
        }
    }
}

/// The most triangles an object may have. Preparation grows with the triangle count (1.35 M
/// triangles: 10.5 s and 0.8 GB on two cores, docs/performance.md), so a mesh ten times that is
/// refused before any work rather than left to run for minutes.
pub const MAX_TRIANGLES: usize = 5_000_000;

/// Reads and checks one object mesh (metres; `scale` multiplies it first).
pub fn read_object(path: &Path, scale: Option<f32>) -> Result<Mesh> {
    let mut mesh = read_mesh(path)?;
    check_object(&mesh, &path.display().to_string())?;
    check_metres(&mut mesh, path, scale)?;
    Ok(mesh)
}

/// Refuses an object mesh (named `name` in the message) that has no triangles or more than
/// [`MAX_TRIANGLES`].
pub fn check_object(mesh: &Mesh, name: &str) -> Result<()> {
    if mesh.triangles.is_empty() || mesh.vertices.is_empty() {
        return Err(Error::Invalid(format!(
            "'{name}' has no triangles: give a surface mesh"
        )));
    }
    if mesh.triangles.len() > MAX_TRIANGLES {
        return Err(Error::Invalid(format!(
            "'{name}' has {} triangles, more than the {MAX_TRIANGLES} grasptta prepares: simplify it first (a hand-held object needs far fewer; e.g. quadric decimation in MeshLab or Blender)",
            mesh.triangles.len()
        )));
    }
    Ok(())
}

/// The names of the objects' output folders: each file's stem, and where a stem is taken
/// already (`mug.obj` beside `mug.ply`, or two sets' `box_00010`) the first free of `stem_2`,
/// `stem_3`, …, so that no object's outputs overwrite another's.
pub fn output_names(files: &[PathBuf]) -> Vec<String> {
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

/// The grasps of one object, generated, adapted and measured ([`grasps_of`]), not yet
/// written. Hands are in the mesh's own frame, metres.
pub struct ObjectGrasps<'m> {
    /// The report: every grasp's metrics and parameters, the adaptation's record.
    pub report: Report,
    /// The adapted hands, in the report's order.
    pub hands: Vec<Mesh>,
    /// The same grasps before adaptation (the GraspCVAE's prior).
    pub before: Vec<Mesh>,
    object: &'m Mesh,
    /// Each object vertex coloured by ContactNet's mean map of the adapted grasps.
    object_colours: Vec<[u8; 3]>,
    /// The object points the networks saw, in the mesh's frame.
    samples: Vec<[f32; 3]>,
}

/// Generates, adapts and measures the grasps of `mesh` (metres, its own frame), which the
/// report names `name`. Writes nothing: [`ObjectGrasps::write`] does, and [`run_object`] both.
/// `prepared` is the object's preparation for the metrics (its query structure, voxels, sample
/// and convex decomposition, with the default metric settings): when `None` it is built beside
/// the adaptation and left there, so that further runs on the same mesh (the modes of
/// [`crate::Table4`]) reuse it.
pub fn grasps_of<'m>(
    pipeline: &Pipeline,
    adapter: &mut Adapter<'_>,
    name: &str,
    mesh: &'m Mesh,
    settings: &RunSettings,
    prepared: &mut Option<ObjectContext>,
) -> Result<ObjectGrasps<'m>> {
    let (k, seed) = (settings.grasps, settings.seed);
    let start = Instant::now();
    let placed = pipeline
        .frame()
        .place(mesh, pipeline.points(), seed, DType::F32, &Device::Cpu)?;
    let turns = settings.frames.turns(pipeline.frame(), k, seed);
    let frames = GraspFrames::new(&placed, &turns)?;
    let (points, backs) = (&frames.points()?, frames.backs());
    let layer = pipeline.layer();
    let model = pipeline.model();
    let on_object = || format!("object '{name}'");
    let prior = adapter.prior(points, k, seed).context_with(on_object)?;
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
    let given = prepared.take();
    let (adapted, measured) = std::thread::scope(|scope| {
        let side = scope.spawn(|| -> Result<(ObjectContext, Vec<GraspReport>)> {
            let ctx = match given {
                Some(ctx) => ctx,
                None => ObjectContext::new(mesh, MetricsConfig::default())?,
            };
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
            .context_with(on_object)
            .map(|a| (a, refine_start.elapsed().as_secs_f64()));
        let measured = side
            .join()
            .unwrap_or_else(|_| Err(Error::Invalid("measuring the prior grasps panicked".into())));
        (adapted, measured)
    });
    let (adapted, refine_seconds) = adapted?;
    let (ctx, mut before_reports) = measured?;
    let ctx: &ObjectContext = prepared.insert(ctx);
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
        .contactnet()
        .contact_map(&per_grasp, &layer.forward(&adapted.after)?)?
        .values()
        .to_vec2()?;
    let mean_map: Vec<f32> = (0..pipeline.points())
        .map(|i| maps.iter().map(|m| m[i]).sum::<f32>() / maps.len() as f32)
        .collect();
    let back = placed.motion.inverse();
    let samples: Vec<[f32; 3]> = placed
        .points
        .xyz()
        .squeeze(0)?
        .to_vec2::<f32>()?
        .into_iter()
        .map(|p| back.apply_f32([p[0], p[1], p[2]]))
        .collect();
    let cloud = PointCloud::new(&samples);
    let object_colours: Vec<[u8; 3]> = mesh
        .vertices
        .iter()
        .map(|v| heat(mean_map[cloud.nearest(v).0]))
        .collect();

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
        measure(ctx, model, &after, &after_rows, &|i| format!("grasp_{i:03}.ply"))?
    };
    if !settings.measure_before {
        before_reports.clear();
    }
    let config = *adapter.config();
    if let Some(filter) = &config.keep {
        for g in &mut grasps {
            let m = &g.metrics;
            g.kept = Some(filter.keeps(
                m.penetration_volume_cm3.surface,
                m.simulation_displacement_cm,
                m.contact,
            ));
        }
    }
    let summary_before = Report::summary_of(&before_reports);
    let tta = TtaRecord {
        config,
        points: pipeline.points(),
        seed,
        frame: pipeline.frame(),
        motion: placed.motion,
        turns,
        seconds,
        losses: adapted.losses,
        chosen: adapted.chosen,
        before: before_reports,
        summary_before,
    };
    Ok(ObjectGrasps {
        report: Report::new(name.to_string(), ctx.config().clone(), grasps).with_tta(tta),
        hands: after,
        before,
        object: mesh,
        object_colours,
        samples,
    })
}

impl ObjectGrasps<'_> {
    /// Writes the object's outputs into `dir` (which must exist): `object.ply` (coloured by
    /// ContactNet's mean map of the adapted grasps), `grasp_NNN.ply` (each hand coloured by
    /// its contact with the object), `sheet.png` (three views of each grasp before and after
    /// adaptation, `tile` pixels a panel) and, last, `grasps.json` (the report), which marks
    /// the object finished.
    pub fn write(&self, dir: &Path, tile: u32) -> Result<()> {
        write_mesh(&dir.join("object.ply"), self.object, Some(&self.object_colours))?;
        for (i, hand) in self.hands.iter().enumerate() {
            // Each vertex by the pseudo contact value Ω of its distance to the object's samples.
            let colours: Vec<[u8; 3]> = point_contact_map(&hand.vertices, &self.samples)
                .into_iter()
                .map(heat)
                .collect();
            write_mesh(&dir.join(format!("grasp_{i:03}.ply")), hand, Some(&colours))?;
        }
        write_sheet(&dir.join("sheet.png"), self.object, &self.before, &self.hands, tile)?;
        write_atomic(
            &dir.join("grasps.json"),
            serde_json::to_string_pretty(&self.report)?.as_bytes(),
        )
        .map_err(Error::from)
    }
}

/// Generates, adapts, measures and writes the grasps of one object into `dir` ([`grasps_of`]
/// then [`ObjectGrasps::write`]); everything in the mesh's own frame, metres. `path` names
/// the object in the report.
pub fn run_object(
    pipeline: &Pipeline,
    adapter: &mut Adapter<'_>,
    path: &Path,
    mesh: &Mesh,
    settings: &RunSettings,
    dir: &Path,
) -> Result<Report> {
    run_prepared(pipeline, adapter, path, mesh, settings, dir, &mut None)
}

/// [`run_object`] with the object's metric preparation carried between calls ([`grasps_of`]).
pub(crate) fn run_prepared(
    pipeline: &Pipeline,
    adapter: &mut Adapter<'_>,
    path: &Path,
    mesh: &Mesh,
    settings: &RunSettings,
    dir: &Path,
    prepared: &mut Option<ObjectContext>,
) -> Result<Report> {
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        action: "create",
        path: dir.to_path_buf(),
        source,
    })?;
    // grasps.json, written last, marks a finished object: an earlier run's goes first, so a
    // run killed half-way leaves no report beside other meshes.
    remove_finished_mark(&dir.join("grasps.json"))?;
    grasptta_geometry::io::remove_stale_temporaries(dir);
    let grasps = grasps_of(pipeline, adapter, &path.display().to_string(), mesh, settings, prepared)?;
    grasps.write(dir, settings.tile)?;
    Ok(grasps.report)
}

/// One object of a run: its mesh file and the name of its output folder ([`output_names`]).
#[derive(Clone, Debug)]
pub struct ObjectJob {
    /// The mesh (OBJ, PLY, STL, OFF), metres.
    pub path: PathBuf,
    /// Its output folder's name under the run's.
    pub name: String,
}

/// What [`run_objects`] reports as it goes.
#[derive(Debug)]
pub enum RunEvent<'a> {
    /// Object `index` (from 0) starts.
    Started {
        /// Its place in the run.
        index: usize,
        /// Its output folder's name.
        name: &'a str,
    },
    /// An object failed and was skipped (a run of several objects goes on).
    Skipped {
        /// Its mesh.
        path: &'a Path,
        /// Why.
        error: &'a Error,
    },
    /// Object `index` is done (written, or skipped).
    Finished {
        /// Its place in the run.
        index: usize,
    },
}

/// Runs [`run_object`] on each of `objects` in order, each into `out/NAME`, meshes scaled by
/// `scale` first. With several objects a failing one is skipped, said through `on_event` and
/// listed in the report's `failed`; a single object's error is returned.
pub fn run_objects(
    pipeline: &Pipeline,
    adapter: &mut Adapter<'_>,
    objects: &[ObjectJob],
    scale: Option<f32>,
    settings: &RunSettings,
    out: &Path,
    on_event: &mut dyn FnMut(RunEvent<'_>),
) -> Result<RunReport> {
    let (mut reports, mut failed) = (Vec::new(), Vec::new());
    for (index, job) in objects.iter().enumerate() {
        on_event(RunEvent::Started { index, name: &job.name });
        let result = read_object(&job.path, scale)
            .and_then(|mesh| run_object(pipeline, adapter, &job.path, &mesh, settings, &out.join(&job.name)));
        match result {
            Ok(r) => reports.push(r),
            Err(e) if objects.len() > 1 => {
                on_event(RunEvent::Skipped {
                    path: &job.path,
                    error: &e,
                });
                failed.push((job.path.display().to_string(), e.chain()));
            }
            Err(e) => return Err(e),
        }
        on_event(RunEvent::Finished { index });
    }
    Ok(RunReport::new(reports, failed))
}

/// Removes a folder run's `all.json` and `table.md` before it starts, so that a run killed
/// half-way leaves none.
pub fn clear_run_marks(out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|source| Error::Io {
        action: "create",
        path: out.to_path_buf(),
        source,
    })?;
    for finished in ["all.json", "table.md"] {
        remove_finished_mark(&out.join(finished))?;
    }
    Ok(())
}

/// Writes a folder run's `all.json` (the [`RunReport`]) and `table.md` (Table 1 before and
/// after `mode`) into `out`.
pub fn write_run(run: &RunReport, mode: Mode, out: &Path) -> Result<()> {
    write_atomic(&out.join("all.json"), serde_json::to_string_pretty(run)?.as_bytes())?;
    write_atomic(&out.join("table.md"), run.table(mode.name()).as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_object_over_the_triangle_bound_is_refused_naming_it() {
        let small = grasptta_geometry::shapes::uv_sphere([0.0; 3], 0.04, 8, 16);
        assert!(check_object(&small, "ball").is_ok());
        let big = Mesh {
            vertices: small.vertices.clone(),
            triangles: vec![small.triangles[0]; MAX_TRIANGLES + 1],
        };
        let message = check_object(&big, "big.obj").unwrap_err().to_string();
        assert!(
            message.contains("'big.obj'") && message.contains(&MAX_TRIANGLES.to_string()),
            "{message}"
        );
        let empty = Mesh {
            vertices: Vec::new(),
            triangles: Vec::new(),
        };
        assert!(check_object(&empty, "e")
            .unwrap_err()
            .to_string()
            .contains("no triangles"));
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
}
