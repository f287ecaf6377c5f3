//! The two configurations of the networks and their training (`--preset`): `reference` (the
//! paper's widths and schedule, N = 3000: loads the released checkpoints) and `default` (sized
//! for two CPU cores; docs/training.md says how it was chosen).

use grasptta_contactnet::{ContactNetConfig, Variant};
use grasptta_grasp_cvae::CvaeConfig;
use grasptta_pointnet::training::Schedule;

/// Architectures and training schedule of one preset.
#[derive(Debug, Clone)]
pub struct Preset {
    /// Its name.
    pub name: &'static str,
    /// GraspCVAE widths.
    pub cvae: CvaeConfig,
    /// ContactNet widths and variant.
    pub contactnet: ContactNetConfig,
    /// Object points N per grasp.
    pub points: usize,
    /// Batch size.
    pub batch: usize,
    /// Epochs, learning rate and its halvings.
    pub schedule: Schedule,
}

impl Preset {
    /// The paper: Adam lr 1e-4 for 100 epochs, halved at 30, 60, 80, 90; batch 128; N = 3000.
    pub fn reference() -> Self {
        Preset {
            name: "reference",
            cvae: CvaeConfig::reference(),
            contactnet: ContactNetConfig::reference(Variant::Reference),
            points: 3000,
            batch: 128,
            schedule: Schedule {
                epochs: 100,
                lr: 1e-4,
                halve_at: vec![30, 60, 80, 90],
            },
        }
    }

    /// Narrower networks on N = 1024 points, batch 32, 20 epochs at lr 5e-4 halved at 10, 15, 18.
    pub fn default_preset() -> Self {
        Preset {
            name: "default",
            cvae: CvaeConfig::default_preset(),
            contactnet: ContactNetConfig::default_preset(),
            points: 1024,
            batch: 32,
            schedule: Schedule {
                epochs: 20,
                lr: 5e-4,
                halve_at: vec![10, 15, 18],
            },
        }
    }

    /// The preset called `name`.
    pub fn named(name: &str) -> Result<Self, crate::TrainError> {
        match name {
            "reference" => Ok(Self::reference()),
            "default" => Ok(Self::default_preset()),
            other => Err(crate::TrainError::Invalid(format!(
                "unknown preset '{other}': use 'default' or 'reference'"
            ))),
        }
    }
}
