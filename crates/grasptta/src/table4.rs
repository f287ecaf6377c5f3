//! The paper's Table 4: the grasps of a sequence of objects without adaptation and after each
//! TTA mode, with the same latents; once or over several seeds.

use std::path::{Path, PathBuf};

use grasptta_geometry::io::write_atomic;
use grasptta_metrics::report::{self, SeedRow};
use grasptta_metrics::summary::Summary;
use grasptta_metrics::ObjectContext;
use grasptta_tta::{Mode, TtaConfig};

use crate::error::{Error, Result};
use crate::frames::Frames;
use crate::report::RunReport;
use crate::run::{read_object, run_prepared, ObjectJob, RunSettings};
use crate::Pipeline;

/// A row of the table: its label ("w/o TTA", "TTA-offline", …) and its summary.
pub type Row = (String, Summary);

/// What a Table 4 run is made of.
#[derive(Clone, Debug)]
pub struct Table4 {
    /// The settings of each mode after "w/o TTA", in the table's order (each names its mode).
    pub configs: Vec<TtaConfig>,
    /// GraspCVAE weights (`None`: the bundled ones).
    pub cvae: Option<PathBuf>,
    /// ContactNet weights for every mode (`None`: the bundled ones; for noise the noise-trained
    /// ones).
    pub contactnet: Option<PathBuf>,
    /// The objects, in the order TTA-online sees them.
    pub objects: Vec<ObjectJob>,
    /// Grasps per object.
    pub grasps: usize,
    /// The frames the networks see each object in.
    pub frames: Frames,
}

/// What a Table 4 run reports as it goes.
#[derive(Debug)]
pub enum Table4Event<'a> {
    /// A seed's table starts ([`Table4::run_seeds`]).
    Seed(u64),
    /// A mode starts on the objects.
    Mode {
        /// The mode.
        mode: Mode,
        /// How many objects it runs on.
        objects: usize,
    },
    /// An object of the current mode starts.
    Object {
        /// Its output folder's name.
        name: &'a str,
    },
    /// That object is done.
    ObjectDone,
    /// A mode is done: the rows so far.
    Rows(&'a [Row]),
    /// A table is finished (Markdown).
    Table(&'a str),
}

impl Table4 {
    /// One table at `seed` into `out`: a `generate` folder per mode (`out/MODE/NAME`, with
    /// `out/MODE/all.json`), `table4.md` and `table4.json`. The "w/o TTA" row is the prior
    /// grasps of the first mode's run. Returns the rows.
    pub fn run(&self, seed: u64, out: &Path, on_event: &mut dyn FnMut(Table4Event<'_>)) -> Result<Vec<Row>> {
        let mut rows: Vec<Row> = Vec::new();
        let mut runs = Vec::new();
        let mut settings = RunSettings {
            grasps: self.grasps,
            seed,
            tile: 160,
            measure_before: true,
            frames: self.frames,
        };
        // Each object read and prepared for the metrics once, for every mode.
        let meshes: Vec<_> = self
            .objects
            .iter()
            .map(|job| read_object(&job.path, None))
            .collect::<Result<_>>()?;
        let mut prepared: Vec<Option<ObjectContext>> = self.objects.iter().map(|_| None).collect();
        for config in &self.configs {
            let mode = config.mode;
            let pipeline = Pipeline::load(None, self.cvae.as_deref(), self.contactnet.as_deref(), mode, None)?;
            let mut adapter = pipeline.adapter(*config)?;
            on_event(Table4Event::Mode {
                mode,
                objects: self.objects.len(),
            });
            let mut reports = Vec::new();
            for ((job, mesh), context) in self.objects.iter().zip(&meshes).zip(&mut prepared) {
                on_event(Table4Event::Object { name: &job.name });
                let dir = out.join(mode.name()).join(&job.name);
                settings.measure_before = rows.is_empty();
                reports.push(run_prepared(
                    &pipeline,
                    &mut adapter,
                    &job.path,
                    mesh,
                    &settings,
                    &dir,
                    context,
                )?);
                on_event(Table4Event::ObjectDone);
            }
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
            on_event(Table4Event::Rows(&rows));
        }
        let table = report::table4_markdown(&rows);
        write_atomic(&out.join("table4.md"), table.as_bytes())?;
        let json = serde_json::json!({ "rows": rows, "settings": runs, "objects": self.files(), "grasps": self.grasps, "seed": seed });
        write_atomic(
            &out.join("table4.json"),
            serde_json::to_string_pretty(&json)?.as_bytes(),
        )?;
        on_event(Table4Event::Table(&table));
        Ok(rows)
    }

    /// The table once per seed (in `out/sSEED`), then `out/table4.md` and `out/table4.json`
    /// with each column's mean over the seeds ± its standard error. Returns those rows.
    pub fn run_seeds(
        &self,
        seeds: &[u64],
        out: &Path,
        on_event: &mut dyn FnMut(Table4Event<'_>),
    ) -> Result<Vec<SeedRow>> {
        let mut tables = Vec::new();
        for &seed in seeds {
            on_event(Table4Event::Seed(seed));
            tables.push(self.run(seed, &out.join(format!("s{seed}")), on_event)?);
        }
        let rows = report::table4_over_seeds(&tables).map_err(Error::Invalid)?;
        let table = report::table4_seeds_markdown(&rows, seeds.len());
        write_atomic(&out.join("table4.md"), table.as_bytes())?;
        let json = serde_json::json!({ "rows": rows, "seeds": seeds, "objects": self.files(), "grasps": self.grasps });
        write_atomic(
            &out.join("table4.json"),
            serde_json::to_string_pretty(&json)?.as_bytes(),
        )?;
        on_event(Table4Event::Table(&table));
        Ok(rows)
    }

    fn files(&self) -> Vec<&PathBuf> {
        self.objects.iter().map(|j| &j.path).collect()
    }
}
