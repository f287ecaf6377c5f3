//! The hand and the two networks of a run, loaded once and checked against each other.

use std::path::Path;

use candle_core::{DType, Device};
use grasptta_contactnet::{ContactNet, Variant};
use grasptta_grasp_cvae::GraspCvae;
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel};
use grasptta_pointnet::ObjectFrame;
use grasptta_tta::{Adapter, Mode, Networks, TtaConfig};

use crate::error::{Error, Result};
use crate::weights::{self, BundledContactNet};

/// The loaded networks and hand, shared by every object of a run (CPU, f32).
pub struct Pipeline {
    model: ManoModel,
    layer: ManoLayer,
    cvae: GraspCvae,
    cvae_vars: candle_nn::VarMap,
    contactnet: ContactNet,
    prior: Vec<u32>,
    points: usize,
    frame: ObjectFrame,
}

impl Pipeline {
    /// Loads the hand and the weights for `mode`, checking that they fit each other. `None`
    /// picks the bundled hand, GraspCVAE and ContactNet (for [`Mode::Noise`] the one trained on
    /// noisy hands); `points` is how many object points the networks see (default: the
    /// reference ContactNet's N, else 1024).
    pub fn load(
        hand: Option<&Path>,
        cvae: Option<&Path>,
        contactnet: Option<&Path>,
        mode: Mode,
        points: Option<usize>,
    ) -> Result<Self> {
        let dev = Device::Cpu;
        let invalid = |text: String| Err(Error::Invalid(text));
        let model = grasptta_mano::format::load_hand(hand)?;
        let (cvae, cvae_vars, frame) = weights::cvae(cvae, &dev)?;
        let bundled = if mode == Mode::Noise {
            BundledContactNet::Noise
        } else {
            BundledContactNet::Plain
        };
        let (contactnet, contact_frame) = weights::contactnet(contactnet, bundled, &dev)?;
        // A ContactNet trained on centred objects saw them in every orientation, so it reads
        // canonical ones too; one trained on canonical objects only knows those.
        if contact_frame == ObjectFrame::Canonical && frame != ObjectFrame::Canonical {
            return invalid(format!(
                "the ContactNet was trained on canonical objects only and the GraspCVAE on {} ones: give a ContactNet trained with --frame centred, or a GraspCVAE with --frame canonical",
                frame.name()
            ));
        }
        let cn = contactnet.config();
        if model.num_betas != 10 {
            return invalid(format!(
                "the GraspCVAE's 61-D output needs a hand with 10 shape components; '{}' has {}",
                hand.map(|p| p.display().to_string())
                    .unwrap_or_else(|| "the bundled hand".into()),
                model.num_betas
            ));
        }
        if cn.variant == Variant::Reference && cn.hand_points != model.num_vertices() {
            return invalid(format!(
                "this ContactNet was trained for hands of {} vertices; the hand has {}: pass the hand it was trained with (--hand)",
                cn.hand_points,
                model.num_vertices()
            ));
        }
        let points = match (points, cn.variant) {
            (Some(n), Variant::Reference) if n != cn.object_points => {
                return invalid(format!(
                    "the reference ContactNet takes exactly {} object points, not --points {n}",
                    cn.object_points
                ))
            }
            (Some(n), _) if !(16..=20_000).contains(&n) => {
                return invalid(format!("--points must be 16 to 20000, got {n}"))
            }
            (Some(n), _) => n,
            (None, Variant::Reference) => cn.object_points,
            (None, _) => 1024,
        };
        let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
        let prior = model.contact_prior_vertices();
        if prior.is_empty() {
            return invalid(
                "the hand model has no contact-prior regions (region.* tensors); TTA's L_H needs them".into(),
            );
        }
        Ok(Pipeline {
            model,
            layer,
            cvae,
            cvae_vars,
            contactnet,
            prior,
            points,
            frame,
        })
    }

    /// The bundled hand and weights for `mode`, with the default number of object points.
    pub fn bundled(mode: Mode) -> Result<Self> {
        Self::load(None, None, None, mode, None)
    }

    /// The adapter for one sequence of objects (for TTA-online the networks' weights carry
    /// over from object to object).
    pub fn adapter(&self, config: TtaConfig) -> Result<Adapter<'_>> {
        Ok(Adapter::new(
            Networks {
                cvae: &self.cvae,
                cvae_vars: &self.cvae_vars,
                contactnet: &self.contactnet,
                layer: &self.layer,
                prior: &self.prior,
            },
            config,
        )?)
    }

    /// The hand model.
    pub fn model(&self) -> &ManoModel {
        &self.model
    }

    /// The differentiable hand layer (the reference's options, f32).
    pub fn layer(&self) -> &ManoLayer {
        &self.layer
    }

    /// The ContactNet.
    pub fn contactnet(&self) -> &ContactNet {
        &self.contactnet
    }

    /// Object points the networks see.
    pub fn points(&self) -> usize {
        self.points
    }

    /// The frame both networks were trained in.
    pub fn frame(&self) -> ObjectFrame {
        self.frame
    }
}
