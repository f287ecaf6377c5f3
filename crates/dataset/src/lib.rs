//! Training data without licences (DESIGN "Data it works on"): procedural objects sized for one
//! hand, with more (the grasp synthesiser, shards, the ObMan and HO-3D loaders) to come.

#![warn(missing_docs)]

pub mod objects;
