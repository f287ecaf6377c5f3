//! L_TTA = λ_O·L_refine + λ_H·L_H + λ_p·L_penetr (paper § 3.3, SPEC "Test-time adaptation"),
//! plus this project's λ_touch·L_touch, which holds each hand within touching distance.
//! Lengths in metres (the distances are m²), maps in [0, 1], each term averaged over the batch.

use candle_core::{Result, Tensor, D};
use grasptta_geometry::contact::{contact_map, gather_points, nearest_indices, nearest_sq_distances};
use grasptta_grasp_cvae::losses::{
    hand_centric_per_sample, penetration_per_sample, HandCentric, HandObjectDistances, Penetration,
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

/// L_depth of each sample: Σ over hand vertices v inside the object of |v − p|², p the nearest
/// object point of v, from `object` [B, N, 3], its outward unit `normals` [B, N, 3] and `hand`
/// [B, V, 3] (metres) → [B], m². v is inside when (v − p)·n_p < 0: L_penetr's interior test
/// with hand and object exchanged. The mask has no gradient; the distance has, in the hand.
pub fn depth_per_sample(object: &Tensor, normals: &Tensor, hand: &Tensor) -> Result<Tensor> {
    let object = object.detach();
    let idx = nearest_indices(hand, &object)?;
    let sq = nearest_sq_distances(hand, &object, &idx)?;
    let offset = (hand.detach() - gather_points(&object, &idx)?)?;
    let inside = (offset * gather_points(normals, &idx)?)?
        .sum(D::Minus1)?
        .lt(0.0)?
        .to_dtype(sq.dtype())?;
    (sq * inside)?.sum(1)
}

/// Beyond this excess gap L_touch grows linearly, not quadratically, metres. A bounded pull:
/// a hand thrown far away (online TTA carries a drifted decoder from object to object) would
/// otherwise get a pull that grows with the distance, and the SGD steps diverge.
pub const TOUCH_QUADRATIC_M: f64 = 0.01;

/// L_touch of each sample from `sq` [B, N] (m², object points to their nearest hand vertex) →
/// [B], m²: with e = max(0, g_b − `allowed_m`), g_b = √(min_p D_b(p)), it is e² up to
/// e = δ = [`TOUCH_QUADRATIC_M`] and δ·(2e − δ) beyond (the Huber form: value and slope
/// continuous). Zero for a hand that touches or penetrates, a pull along the closest pair for
/// one that is away.
pub fn touch_per_sample(sq: &Tensor, allowed_m: f64) -> Result<Tensor> {
    // The tiny offset keeps √'s gradient finite where a hand vertex lies on an object point.
    let gap = (sq.min(1)? + 1e-12)?.sqrt()?;
    let excess = (gap - allowed_m)?.relu()?;
    let near = excess.clamp(0.0, TOUCH_QUADRATIC_M)?;
    let far = (excess - &near)?;
    // e² = n² + 2n·f + f² for e = n + f; Huber keeps n² + 2δ·f (n = δ wherever f > 0).
    near.sqr()? + (far * (2.0 * TOUCH_QUADRATIC_M))?
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// L_touch and its gradient against the closed form: only each row's smallest distance
    /// counts, and d/ds (√s − T)² = (√s − T)/√s there.
    #[test]
    fn touch_matches_its_closed_form() {
        let allowed = 0.002;
        // Smallest gaps: 3 mm (pulled), 1 mm (within T), 0 (touching), 4 cm (the linear part).
        let rows = [
            [4e-4f64, 9e-6, 1e-3],
            [1e-6, 2e-5, 5e-4],
            [0.0, 1e-4, 3e-4],
            [2.5e-3, 1.6e-3, 1e-2],
        ];
        let sq = Var::from_tensor(&Tensor::new(&rows, &Device::Cpu).unwrap()).unwrap();
        let touch = touch_per_sample(sq.as_tensor(), allowed).unwrap();
        let values: Vec<f64> = touch.to_vec1().unwrap();
        let grads: Vec<Vec<f64>> = touch
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
            .get(sq.as_tensor())
            .unwrap()
            .to_vec2()
            .unwrap();
        for (b, row) in rows.iter().enumerate() {
            let (arg, s) = row
                .iter()
                .copied()
                .enumerate()
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap();
            let gap = (s + 1e-12).sqrt();
            let (e, delta) = ((gap - allowed).max(0.0), TOUCH_QUADRATIC_M);
            let expected = if e <= delta { e * e } else { delta * (2.0 * e - delta) };
            assert!(
                (values[b] - expected).abs() < 1e-15,
                "row {b}: {} vs {expected}",
                values[b]
            );
            // d/ds: dL/de · de/dg · dg/ds, dg/ds = 1/(2g); dL/de = 2e or 2δ.
            let slope = 2.0 * e.min(delta) / (2.0 * gap);
            for (p, &g) in grads[b].iter().enumerate() {
                let expected = if p == arg && gap > allowed { slope } else { 0.0 };
                assert!((g - expected).abs() < 1e-9, "row {b}, point {p}: {g} vs {expected}");
            }
        }
        assert!(values[0] > 0.0 && values[1] == 0.0 && values[2] == 0.0 && values[3] > 0.0);
    }

    /// L_depth against the closed form on a plane of object points z = 0 with normals +z:
    /// only vertices below it count, each with its squared distance to its nearest point, and
    /// the gradient is 2(v − p) there, 0 elsewhere.
    #[test]
    fn depth_matches_its_closed_form() {
        let dev = Device::Cpu;
        let grid = [[0.0f64, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.1, 0.1, 0.0]];
        let object = Tensor::new(&[grid], &dev).unwrap();
        let normals = Tensor::new(&[[[0.0f64, 0.0, 1.0]; 4]], &dev).unwrap();
        let verts = [
            [0.0f64, 0.0, -0.01],
            [0.1, 0.0, 0.02],
            [0.02, 0.01, -0.003],
            [0.09, 0.1, 0.001],
        ];
        let hand = Var::from_tensor(&Tensor::new(&[verts], &dev).unwrap()).unwrap();
        let depth = depth_per_sample(&object, &normals, hand.as_tensor()).unwrap();
        let value: Vec<f64> = depth.to_vec1().unwrap();
        let grads: Vec<Vec<f64>> = depth
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
            .get(hand.as_tensor())
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        let mut expected = 0.0;
        for (v, g) in verts.iter().zip(&grads) {
            let p = grid
                .iter()
                .min_by(|a, b| {
                    let d = |q: &&[f64; 3]| (0..3).map(|k| (v[k] - q[k]).powi(2)).sum::<f64>();
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            let below = v[2] < 0.0;
            if below {
                expected += (0..3).map(|k| (v[k] - p[k]).powi(2)).sum::<f64>();
            }
            for k in 0..3 {
                let want = if below { 2.0 * (v[k] - p[k]) } else { 0.0 };
                assert!((g[k] - want).abs() < 1e-12, "{v:?}: {g:?}");
            }
        }
        assert!(
            (value[0] - expected).abs() < 1e-12 && expected > 0.0,
            "{value:?} vs {expected}"
        );
    }
}
