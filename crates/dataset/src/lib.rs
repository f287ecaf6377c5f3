//! Training data without licences (DESIGN "Data it works on"): procedural objects sized for one
//! hand ([`objects`]), the grasp-set format ([`shards`]) and what trainers read from it
//! ([`batches`]), the grasp synthesiser ([`synth`]) and the HO-3D converter ([`ho3d`]); the
//! ObMan converter is to come.

#![warn(missing_docs)]

pub mod batches;
pub mod ho3d;
pub mod objects;
pub mod shards;
pub mod synth;
