//! The JSON that `generate`, `evaluate` and `table4` write: one schema, read back by `merge`
//! and `report`. Lengths in the metrics are in the units their names say (cm, cm³); positions
//! and parameters are in metres, in the object mesh's own frame.

use std::path::Path;

use grasptta_geometry::frame::{HalfTurn, RigidMotion};
use grasptta_metrics::report;
use grasptta_metrics::summary::{summarize, Summary};
use grasptta_metrics::{GraspMetrics, MetricsConfig};
use grasptta_pointnet::ObjectFrame;
use grasptta_tta::{Terms, TtaConfig};
use serde::{Deserialize, Serialize};

use crate::error::{Context, Error, Result};

/// One grasp of `evaluate --json` and of `generate`'s grasps.json.
#[derive(Serialize, Deserialize, Clone)]
pub struct GraspReport {
    /// The grasp's file (or name).
    pub file: String,
    /// Its metrics.
    #[serde(flatten)]
    pub metrics: GraspMetrics,
    /// The 21 joints, m, of a grasp with the hand model's topology (for the diversity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<[f32; 3]>>,
    /// The grasp's MANO parameters in the reference's 61-D layout, the object mesh's frame
    /// (`generate`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mano_params: Option<Vec<f32>>,
    /// Whether the released script's keep-filter keeps it (`generate --tta released`); the
    /// summary counts only kept grasps when this is present.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept: Option<bool>,
}

/// The grasps of one object and their summary: the JSON of `evaluate --json`, and `generate`'s
/// grasps.json with its [`TtaRecord`].
#[derive(Serialize, Deserialize)]
pub struct Report {
    /// The object mesh.
    pub object: String,
    /// The parameters the metrics were computed with.
    #[serde(default)]
    pub config: MetricsConfig,
    /// Every grasp.
    pub grasps: Vec<GraspReport>,
    /// Means, standard deviations and the diversity of the (kept) grasps.
    pub summary: Option<Summary>,
    /// `generate`: the adaptation settings, time, losses and the grasps before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tta: Option<TtaRecord>,
}

impl Report {
    /// The report of `grasps` of `object`, with their summary.
    pub fn new(object: String, config: MetricsConfig, grasps: Vec<GraspReport>) -> Self {
        let summary = Self::summary_of(&grasps);
        Report {
            object,
            config,
            grasps,
            summary,
            tta: None,
        }
    }

    /// The summary of the grasps that are kept (all of them when none carries a flag).
    pub fn summary_of(grasps: &[GraspReport]) -> Option<Summary> {
        let kept: Vec<&GraspReport> = grasps.iter().filter(|g| g.kept != Some(false)).collect();
        let joints: Vec<Vec<[f32; 3]>> = kept.iter().filter_map(|g| g.joints.clone()).collect();
        summarize(&kept.iter().map(|g| g.metrics.clone()).collect::<Vec<_>>(), &joints)
    }

    /// The metrics of the kept grasps.
    pub fn kept_metrics(&self) -> Vec<GraspMetrics> {
        self.grasps
            .iter()
            .filter(|g| g.kept != Some(false))
            .map(|g| g.metrics.clone())
            .collect()
    }

    /// The same report with `generate`'s record.
    pub fn with_tta(mut self, tta: TtaRecord) -> Self {
        self.tta = Some(tta);
        self
    }

    /// Reads a report written by `evaluate --json` or `generate` (its grasps.json).
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            action: "read",
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text)
            .context_with(|| format!("'{}' is not the JSON of `grasptta evaluate --json`", path.display()))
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

    /// Table 1 with the pooled columns before and after adaptation (`mode` names the second).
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
