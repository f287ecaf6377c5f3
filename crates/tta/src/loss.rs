//! L_TTA = λ_O·L_refine + λ_H·L_H + λ_p·L_penetr (paper § 3.3, SPEC "Test-time adaptation").
//! Lengths in metres (the distances are m²), maps in [0, 1], each term averaged over the batch.

use candle_core::{Result, Tensor};
use grasptta_geometry::contact::contact_map;
use grasptta_grasp_cvae::losses::{hand_centric_loss, penetration_loss, HandCentric, HandObjectDistances, Penetration};
use grasptta_pointnet::ContactMap;
use serde::{Deserialize, Serialize};

/// The weights and forms of L_TTA. Every field is a command-line flag of `generate`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TtaWeights {
    /// λ_O, the weight of the consistency L_refine = Σ_p (Ω_hand − Ω̂^c)² / B (paper 5).
    pub lambda_refine: f64,
    /// λ_H, the weight of the hand-centric L_H (paper 1).
    pub lambda_h: f64,
    /// λ_p, the weight of L_penetr = Σ_{p inside} D(p) / B (paper 5).
    pub lambda_p: f64,
    /// L_H's form: the paper's (T = 1 cm, a sum) or the released script's (T = 2 cm to any
    /// hand vertex, 3000·mean).
    pub hand_centric: HandCentric,
}

impl TtaWeights {
    /// The paper's TTA weights: λ_O = 5, λ_H = 1, λ_p = 5, L_H as the paper defines it.
    pub fn paper() -> Self {
        TtaWeights {
            lambda_refine: 5.0,
            lambda_h: 1.0,
            lambda_p: 5.0,
            hand_centric: HandCentric::paper(),
        }
    }

    /// The released script's loss (`gen_diverse_grasp_ho3d.py`, `utils/loss.py::TTT_loss`):
    /// 2.5·L_H (reference form, 2 cm) + 1e-4·consistency + 7·120·L_penetr.
    pub fn released() -> Self {
        TtaWeights {
            lambda_refine: 1e-4,
            lambda_h: 2.5,
            lambda_p: 7.0 * 120.0,
            hand_centric: HandCentric::Reference { threshold_m: 0.02 },
        }
    }
}

/// The three terms and their weighted sum, each a scalar tensor.
#[derive(Debug, Clone)]
pub struct TtaLoss {
    /// λ_O·L_refine + λ_H·L_H + λ_p·L_penetr (differentiable in the hand).
    pub total: Tensor,
    /// L_refine, unweighted.
    pub refine: Tensor,
    /// L_H, unweighted, m².
    pub hand_centric: Tensor,
    /// L_penetr, unweighted, m².
    pub penetration: Tensor,
}

/// L_TTA of hand vertices `hand` [B, V, 3] against `object` [B, N, 3] (metres, one frame), with
/// the hand's `faces`, its contact-prior vertex ids `prior`, and the target `target` (ContactNet's
/// map divided by its per-sample maximum, no gradient; see [`ContactMap::normalised`]).
pub fn tta_loss(
    object: &Tensor,
    hand: &Tensor,
    faces: &[[u32; 3]],
    prior: &[u32],
    target: &ContactMap,
    weights: &TtaWeights,
) -> Result<TtaLoss> {
    let b = hand.dims()[0] as f64;
    let d = HandObjectDistances::new(object, hand, faces, prior)?;
    // SPEC "Contact quantities": consistency Σ (Ω_hand − Ω_pred)² / B.
    let refine = ((contact_map(&d.sq)? - target.values())?.sqr()?.sum_all()? / b)?;
    let hand_centric = hand_centric_loss(&d, weights.hand_centric)?;
    let penetration = penetration_loss(&d, Penetration::Sum)?;
    let total = (((&refine * weights.lambda_refine)? + (&hand_centric * weights.lambda_h)?)?
        + (&penetration * weights.lambda_p)?)?;
    Ok(TtaLoss {
        total,
        refine,
        hand_centric,
        penetration,
    })
}
