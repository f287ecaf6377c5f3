//! # grasptta
//!
//! Human grasps of 3D objects with the method of *Hand-Object Contact Consistency Reasoning for
//! Human Grasps Generation* (Jiang et al., ICCV 2021), as a library: the whole pipeline that the
//! `grasptta generate` and `table4` commands run, with the bundled license-free hand and
//! weights compiled in.
//!
//! - [`Pipeline`] loads the hand and the two networks (GraspCVAE, ContactNet) and checks that
//!   they fit each other; [`Pipeline::adapter`] makes the test-time adaptation of a
//!   [`Mode`] for a sequence of objects.
//! - [`run_object`] generates, adapts, measures (every metric of the paper) and writes the
//!   grasps of one mesh ([`grasps_of`] without writing); [`run_objects`] does so for a sequence of meshes (the order of
//!   TTA-online), skipping and reporting the ones that fail.
//! - [`report`] is the JSON every command writes and reads back; [`Table4`] the paper's
//!   Table 4 over the TTA modes.
//! - [`weights`] holds the bundled networks' bytes.
//!
//! Meshes are in metres, in their own frame; every output is written in that frame.
//!
//! ```no_run
//! use grasptta::{Mode, Pipeline, RunSettings};
//! use std::path::Path;
//!
//! let pipeline = Pipeline::bundled(Mode::Offline)?;
//! let mut adapter = pipeline.adapter(grasptta::TtaConfig::measured(Mode::Offline))?;
//! let path = Path::new("data/objects/pybullet_mug.obj");
//! let mesh = grasptta::read_object(path, None)?;
//! let settings = RunSettings { grasps: 5, ..RunSettings::default() };
//! let report = grasptta::run_object(&pipeline, &mut adapter, path, &mesh, &settings, Path::new("out/mug"))?;
//! let summary = report.summary.expect("five grasps");
//! println!("penetration volume {:.2} cm³", summary.penetration_volume_surface_cm3.mean);
//! # Ok::<(), grasptta::Error>(())
//! ```
#![warn(missing_docs)]

pub mod error;
pub mod frames;
pub mod pipeline;
pub mod report;
pub mod run;
pub mod table4;
pub mod weights;

pub use error::{Error, Result};
pub use frames::Frames;
pub use grasptta_tta::{KeepFilter, Latents, Mode, Selection, Target, TtaConfig, TtaWeights};
pub use pipeline::Pipeline;
pub use report::{GraspReport, Report, RunReport, TtaRecord};
pub use run::{
    check_object, clear_run_marks, grasps_of, output_names, read_object, run_object, run_objects, write_run,
    ObjectGrasps, ObjectJob, RunEvent, RunSettings,
};
pub use table4::{Table4, Table4Event};

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
