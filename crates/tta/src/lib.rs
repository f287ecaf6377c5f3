//! Test-time adaptation for GraspTTA (paper § 3.3, docs/method.md "Test-time adaptation"): the cascade
//! GraspCVAE decoder → MANO → ContactNet, and the self-supervised contact-consistency loss that
//! adapts the grasps it proposes to the object at hand.
//!
//! Main types: [`Adapter`] (one sequence of objects in any [`Mode`]), [`TtaConfig`] with its
//! [`TtaWeights`], and [`SgdMomentum`] (PyTorch's momentum SGD, which candle lacks).

#![warn(missing_docs)]

pub mod cascade;
pub mod loss;
pub mod sgd;

pub use cascade::{
    Adapted, Adapter, KeepFilter, Latents, Mode, Networks, Prior, Selection, Target, Terms, TtaConfig, DEPTH_WEIGHT,
    HELD_REFINE_WEIGHT, MAX_GRAD_NORM, REFINE_WEIGHT, TOUCH_WEIGHT,
};
pub use grasptta_grasp_cvae::CODE_NEIGHBOURS;
pub use loss::{tta_loss, DepthTargets, TtaLoss, TtaWeights, WindingCarry};
pub use sgd::SgdMomentum;

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
