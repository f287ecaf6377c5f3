//! PointNet for GraspTTA: the STN3d and the PointNet encoder of docs/method.md "Networks", written
//! points-major (`[B, N, C]`), so that every 1×1 convolution is one matrix product over B·N rows,
//! plus what both networks of the method share: the layers (a dense map that loads PyTorch's
//! `Conv1d` and `Linear` weights, BatchNorm with running statistics) and checkpoint I/O
//! (PyTorch `.pth` state dicts with the reference key names, and our safetensors).
//!
//! Main types: [`ObjectPoints`] and [`ContactMap`] (the object-side boundary types),
//! [`PointNetEncoder`] with its [`PointNetConfig`], [`PointFeatures`],
//! [`layers::Dense`], [`layers::BatchNorm`], [`checkpoint::Checkpoint`].

#![warn(missing_docs)]

pub mod checkpoint;
pub mod encoder;
pub mod fused;
pub mod layers;
pub mod object_points;
pub mod training;

pub use checkpoint::{Checkpoint, CheckpointError};
pub use encoder::{PointFeatures, PointNetConfig, PointNetEncoder, Stn3d};
pub use layers::{BatchNorm, Dense};
pub use object_points::{bounding_box_diagonal, ContactMap, ObjectFrame, ObjectPoints, PlacedObject};

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
