//! GraspCVAE (docs/method.md "Networks"): an object PointNet and a hand PointNet feed the CVAE encoder
//! (μ, logσ² of the latent z); the decoder maps (z, object feature) to the reference's 61 MANO
//! parameters (or 64, with a continuous 6-D global rotation). At test time z is drawn from
//! N(0, I), or among the posterior codes the weights may carry ([`LatentCodes`]): those of the
//! training grasps whose objects the network sees as most like this one. Only the object is
//! needed.
//!
//! [`model`] holds the network, [`losses`] every training loss of docs/method.md "Contact quantities"
//! and "Training" (also what the test-time adaptation minimises).

#![warn(missing_docs)]

pub mod losses;
pub mod model;
pub mod train;

pub use model::{
    axis_angle_to_six_d, prior_latents, CvaeConfig, CvaeOutput, GraspCvae, LatentCodes, RotationOutput,
    CODE_NEIGHBOURS, VERTEX_TEMPLATE,
};

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
