//! L_TTA = λ_O·L_refine + λ_H·L_H + λ_p·L_penetr (paper § 3.3, SPEC "Test-time adaptation"),
//! plus this project's λ_touch·L_touch, which holds each hand within touching distance.
//! Lengths in metres (the distances are m²), maps in [0, 1], each term averaged over the batch.

use candle_core::{Result, Tensor};
use grasptta_geometry::contact::contact_map;
use grasptta_grasp_cvae::losses::{
    depth_per_sample, hand_centric_per_sample, penetration_per_sample, touch_per_sample, HandCentric,
    HandObjectDistances, Penetration,
};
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
    /// λ_touch, the weight of L_touch = Σ_b max(0, g_b − T_touch)² / B, where g_b is the gap
    /// between hand b and the object (the smallest object point–hand vertex distance). Not in
    /// the paper (0 there): L_penetr pushes a hand out and L_H stops pulling beyond its
    /// threshold, so without it a grasp that barely touched can end up not touching.
    #[serde(default)]
    pub lambda_touch: f64,
    /// T_touch, the gap L_touch allows, metres.
    #[serde(default)]
    pub touch_m: f64,
    /// λ_depth, the weight of L_depth = Σ_v D_O(v) over the hand vertices inside the object
    /// (D_O: squared distance to the nearest object point), summed per sample, averaged over
    /// the batch. Not in the paper (0 there): L_penetr counts object points inside the hand,
    /// and a fingertip can sink into the object between them; the depth metric counts hand
    /// vertices. Needs the object's normals ([`grasptta_pointnet::ObjectPoints::normals`]).
    #[serde(default)]
    pub lambda_depth: f64,
}

impl TtaWeights {
    /// The paper's TTA weights: λ_O = 5, λ_H = 1, λ_p = 5, L_H as the paper defines it.
    pub fn paper() -> Self {
        TtaWeights {
            lambda_refine: 5.0,
            lambda_h: 1.0,
            lambda_p: 5.0,
            hand_centric: HandCentric::paper(),
            lambda_touch: 0.0,
            touch_m: 0.0,
            lambda_depth: 0.0,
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
            lambda_touch: 0.0,
            touch_m: 0.0,
            lambda_depth: 0.0,
        }
    }
}

/// The four terms and their weighted sum, each a scalar tensor (the mean over the batch), and
/// the weighted sum of each sample.
#[derive(Debug, Clone)]
pub struct TtaLoss {
    /// λ_O·L_refine + λ_H·L_H + λ_p·L_penetr + λ_touch·L_touch (differentiable in the hand).
    pub total: Tensor,
    /// L_refine, unweighted.
    pub refine: Tensor,
    /// L_H, unweighted, m².
    pub hand_centric: Tensor,
    /// L_penetr, unweighted, m².
    pub penetration: Tensor,
    /// L_touch, unweighted, m².
    pub touch: Tensor,
    /// L_depth, unweighted, m² (zero when λ_depth is 0: it is then not computed).
    pub depth: Tensor,
    /// Each sample's weighted sum, [B], without gradient (`total` is their mean).
    pub per_sample: Tensor,
}

/// L_TTA of hand vertices `hand` [B, V, 3] against `object` [B, N, 3] (metres, one frame), with
/// the hand's `faces`, its contact-prior vertex ids `prior`, and the target `target` (ContactNet's
/// map divided by its per-sample maximum, no gradient; see [`ContactMap::normalised`]).
pub fn tta_loss(
    object: &Tensor,
    object_normals: Option<&Tensor>,
    hand: &Tensor,
    faces: &[[u32; 3]],
    prior: &[u32],
    target: &ContactMap,
    weights: &TtaWeights,
) -> Result<TtaLoss> {
    let b = hand.dims()[0] as f64;
    let d = HandObjectDistances::new(object, hand, faces, prior)?;
    // SPEC "Contact quantities": consistency Σ (Ω_hand − Ω_pred)² per sample.
    let refine = (contact_map(&d.sq)? - target.values())?.sqr()?.sum(1)?;
    let hand_centric = hand_centric_per_sample(&d, weights.hand_centric)?;
    let penetration = penetration_per_sample(&d, Penetration::Sum)?;
    let touch = touch_per_sample(&d.sq, weights.touch_m)?;
    let depth = match (weights.lambda_depth > 0.0, object_normals) {
        (false, _) => touch.zeros_like()?,
        (true, Some(normals)) => depth_per_sample(object, normals, hand)?,
        (true, None) => candle_core::bail!("λ_depth > 0 needs the object's normals (objects sampled from a mesh)"),
    };
    let per_sample = (((&refine * weights.lambda_refine)? + (&hand_centric * weights.lambda_h)?)?
        + (&penetration * weights.lambda_p)?
        + (&touch * weights.lambda_touch)?
        + (&depth * weights.lambda_depth)?)?;
    let mean = |t: &Tensor| -> Result<Tensor> { t.sum_all()? / b };
    Ok(TtaLoss {
        total: mean(&per_sample)?,
        refine: mean(&refine)?,
        hand_centric: mean(&hand_centric)?,
        penetration: mean(&penetration)?,
        touch: mean(&touch)?,
        depth: mean(&depth)?,
        per_sample: per_sample.detach(),
    })
}
