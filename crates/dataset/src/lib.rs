//! Training data without licences (docs/method.md "Data"): procedural objects sized for one
//! hand ([`objects`]), the grasp-set format ([`shards`]) and what trainers read from it
//! ([`batches`]), the grasp synthesiser ([`synth`]) and the converters of the real data sets
//! ([`ho3d`], [`obman`]).

#![warn(missing_docs)]

pub mod batches;
pub mod ho3d;
pub mod objects;
pub mod obman;
pub mod shards;
pub mod synth;

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
