//! The MANO hand model for grasptta.
//!
//! - [`ManoModel`]: the model's arrays (template, blend shapes, regressor, weights, PCA basis,
//!   regions), whichever file they came from.
//! - [`format`](mod@format): the native safetensors file (documented there for other tools).
//! - [`pickle`] and [`import`]: the licensed `MANO_RIGHT.pkl` / `MANO_LEFT.pkl` read in pure Rust.
//! - [`ManoLayer`]: the differentiable forward model in candle, batched, CPU or CUDA, f32 or f64.
//! - [`procedural`]: the license-free default right hand, built deterministically.
//! - [`params`]: the JSON parameter file used by `grasptta hand export`.

#![warn(missing_docs)]

pub mod format;
mod fused;
pub mod import;
pub mod lbs;
pub mod model;
pub mod params;
pub mod pickle;
pub mod procedural;
pub mod rodrigues;

pub use lbs::{reference_layout, HandOutput, LayerOptions, ManoLayer, ManoParams, PoseSpace};
pub use model::{ManoModel, Side};

use std::path::Path;

/// Errors of this crate. Messages say what is wrong and, where it helps, what to do.
#[derive(Debug, thiserror::Error)]
pub enum ManoError {
    /// A file could not be read or written.
    #[error("{0}")]
    Io(String),
    /// A safetensors model file is malformed.
    #[error("bad hand model file: {0}")]
    Format(String),
    /// A pickle could not be parsed.
    #[error("bad pickle: {0}")]
    Pickle(String),
    /// A pickle parsed but is not a MANO model.
    #[error("not a MANO model: {0}")]
    NotMano(String),
    /// The model's arrays are inconsistent.
    #[error("invalid hand model: {0}")]
    Invalid(String),
    /// Parameters do not fit the model or layer.
    #[error("bad MANO parameters: {0}")]
    Params(String),
    /// A tensor operation failed.
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
}

impl ManoError {
    /// Prefixes the message with the file it concerns.
    pub fn in_file(self, path: &Path) -> Self {
        let p = path.display();
        match self {
            ManoError::Format(m) => ManoError::Format(format!("'{p}': {m}")),
            ManoError::Pickle(m) => ManoError::Pickle(format!("'{p}': {m}")),
            ManoError::NotMano(m) => ManoError::NotMano(format!("'{p}': {m}")),
            ManoError::Invalid(m) => ManoError::Invalid(format!("'{p}': {m}")),
            other => other,
        }
    }
}

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
