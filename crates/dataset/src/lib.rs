//! Training data without licences (DESIGN "Data it works on"): procedural objects sized for one
//! hand ([`objects`]), the grasp-set format ([`shards`]) and what trainers read from it
//! ([`batches`]); the grasp synthesiser and the ObMan and HO-3D loaders are to come.

#![warn(missing_docs)]

pub mod batches;
pub mod objects;
pub mod shards;
pub mod synth;
