//! The GraspCVAE training objective (docs/method.md "Training"): L_grasp = L_R + λ_KLD·L_KLD +
//! λ_p·L_penetr + λ_H·L_H + λ_O·L_O, L_R = λ_V·L_V + λ_θ·L_θ + λ_β·L_β, with the paper's
//! Table 2 ablations as options, and optional prior terms (λ_prior, λ_prior_depth,
//! λ_prior_touch) of our own.

use candle_core::{Result, Tensor, D};
use grasptta_mano::{ManoLayer, ManoParams};
use grasptta_pointnet::training::GraspBatch;
use serde::{Deserialize, Serialize};

use crate::losses::{
    cover_per_sample, depth_per_sample, hand_centric_gt_loss, hand_centric_loss, kld, object_centric_loss,
    object_distance_loss, param_loss, penetration_loss, touch_per_sample, vertex_loss, HandCentric,
    HandObjectDistances, Penetration,
};
use crate::model::{prior_latents, GraspCvae, LatentCodes, RotationOutput};
use rand::SeedableRng;

/// Which terms beyond the reconstruction, KLD and penetration are on (paper Table 2 rows).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LossSet {
    /// L_base = L_R + λ_KLD·L_KLD + λ_p·L_penetr.
    #[serde(rename = "base")]
    Base,
    /// L_base + λ_H·L_H.
    #[serde(rename = "base+h")]
    BaseH,
    /// L_base + λ_H·L_H + λ_O·L_O (the paper's full objective).
    #[serde(rename = "base+h+o")]
    BaseHO,
}

impl LossSet {
    /// Parses `base`, `base+h` or `base+h+o`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "base" => Some(LossSet::Base),
            "base+h" => Some(LossSet::BaseH),
            "base+h+o" => Some(LossSet::BaseHO),
            _ => None,
        }
    }
}

/// The weights and forms of the training objective. Defaults: the paper's λ_H = 1500 and
/// λ_O = 100; λ_V and λ_KLD, which the paper leaves unstated, are our choice, and so are
/// λ_θ = 200 (paper 0.1: with it the vertex term alone drives the global rotation, which it
/// cannot learn), λ_β = 10 (paper 0.1: β drifted to deform the hand) and λ_p = 840 (the
/// reference's own weight on the same sum; paper 5). docs/training.md has the measurements.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CvaeObjective {
    /// λ_V on L_V (Σ over vertices of squared error, m²).
    pub lambda_v: f64,
    /// λ_θ on L_θ (global rotation and the 45 PCA pose coefficients).
    pub lambda_theta: f64,
    /// λ_β on L_β.
    pub lambda_beta: f64,
    /// λ_KLD.
    pub lambda_kld: f64,
    /// λ_p on L_penetr.
    pub lambda_p: f64,
    /// λ_H on L_H.
    pub lambda_h: f64,
    /// λ_O on L_O.
    pub lambda_o: f64,
    /// Which terms are on.
    pub losses: LossSet,
    /// L_H as the paper defines it (false) or the L_H(gt) variant (true).
    pub lh_gt: bool,
    /// T of L_H, metres (paper 1 cm).
    pub lh_threshold_m: f64,
    /// L_O on contact maps (false) or the L_O(dist) variant on distances (true).
    pub lo_dist: bool,
    /// Normalisation of L_penetr.
    pub penetration: Penetration,
    /// λ_prior (ours; 0 in the paper): the grasps decoded from z ~ N(0, I), which are what
    /// generation draws, pay λ_prior·(λ_p·L_penetr + λ_H·L_H) too (L_penetr's part scaled by
    /// [`Self::prior_penetr_factor`]). The objective above only
    /// sees posterior reconstructions, so nothing in it stops a prior grasp from passing
    /// through the object. The prior's z is the batch's posterior noise ε itself (a draw from
    /// N(0, I) independent of the grasps).
    pub lambda_prior: f64,
    /// λ_prior_depth (ours; 0 in the paper): the same prior grasps pay λ_prior_depth·L_depth,
    /// the squared depths of their hand vertices inside the object (TTA's L_depth,
    /// [`crate::losses::depth_per_sample`]), m². L_penetr counts object points inside the
    /// hand, which charges little for a hand that closes shallowly around the object or a
    /// thin finger through a box wall; this counts the hand's side. Needs the objects' normals
    /// in the batches.
    pub lambda_prior_depth: f64,
    /// How many of each object's stored surface points the prior depth term tests hand
    /// vertices against, with their normals (ours; 0: the network's N, as before). A vertex
    /// next to a thin wall whose nearest sample lies on the wall's far face reads as inside
    /// and is pulled through the wall; denser samples make that rarer (docs/training.md).
    pub prior_depth_points: usize,
    /// λ_prior_touch (ours; 0 in the paper): the same prior grasps pay λ_prior_touch·L_touch,
    /// TTA's pull on a hand whose gap to the object exceeds [`PRIOR_TOUCH_M`]
    /// ([`crate::losses::touch_per_sample`]), m². L_H stops pulling beyond its 1 cm threshold,
    /// so without this the depth term can buy zero by moving the prior's hands off the object.
    pub lambda_prior_touch: f64,
    /// Multiplies the prior grasps' L_penetr inside λ_prior's term (ours; default 1, the two
    /// parts at their posterior weights): λ_prior·(factor·λ_p·L_penetr + λ_H·L_H). At factor 1
    /// the shipped weights' prior L_H outweighs their prior L_penetr about sixfold in the
    /// objective, and fingers close through thin walls (docs/quality.md "Thin parts through
    /// the hand"), where the wall's points inside a finger are what L_penetr charges.
    pub prior_penetr_factor: f64,
    /// λ_prior_cover (ours; 0 in the paper): of [`PRIOR_COVER_SAMPLES`] prior grasps of each
    /// item's object ([`cover_latents`]), the one whose hand centroid lies nearest the ground
    /// truth's pays λ_prior_cover·d² ([`crate::losses::cover_per_sample`]), m². The prior terms
    /// above score each prior grasp alone, and a decoder meets them most cheaply by sending
    /// every latent to one placement (docs/experiments/generator.md "The prior stage collapses the
    /// placement"); here each ground truth pulls its own nearest sample, so the ground truths
    /// of an object keep the prior's samples spread over their placements.
    pub lambda_prior_cover: f64,
}

/// Prior grasps per item in the coverage term: [`cover_latents`].
pub const PRIOR_COVER_SAMPLES: usize = 8;

/// The latents of the coverage term from the prior noise `eps` [B, latent] →
/// [[`PRIOR_COVER_SAMPLES`]·B, latent], sample-major: for k = 0…3, the rows of `eps` rolled by
/// k (item b takes item (b + k) mod B's latent, independent of its own for k > 0), then their
/// negations. Deterministic given `eps`, and each row still N(0, I).
pub fn cover_latents(eps: &Tensor) -> Result<Tensor> {
    let b = eps.dim(0)?;
    let mut rows = Vec::with_capacity(PRIOR_COVER_SAMPLES);
    for k in 0..PRIOR_COVER_SAMPLES / 2 {
        let k = k % b;
        let rolled = if k == 0 {
            eps.clone()
        } else {
            Tensor::cat(&[eps.narrow(0, k, b - k)?, eps.narrow(0, 0, k)?], 0)?
        };
        rows.push(rolled.neg()?);
        rows.push(rolled);
    }
    Tensor::cat(&rows, 0)
}

/// The gap the prior touch term allows, metres (as TTA's `measured` preset).
pub const PRIOR_TOUCH_M: f64 = 0.002;

impl Default for CvaeObjective {
    fn default() -> Self {
        CvaeObjective {
            lambda_v: 20.0,
            lambda_theta: 200.0,
            lambda_beta: 10.0,
            lambda_kld: 0.05,
            lambda_p: 840.0,
            lambda_h: 1500.0,
            lambda_o: 100.0,
            losses: LossSet::BaseHO,
            lh_gt: false,
            lh_threshold_m: 0.01,
            lo_dist: false,
            penetration: Penetration::Sum,
            lambda_prior: 0.0,
            lambda_prior_depth: 0.0,
            prior_depth_points: 0,
            lambda_prior_touch: 0.0,
            prior_penetr_factor: 1.0,
            lambda_prior_cover: 0.0,
        }
    }
}

impl CvaeObjective {
    /// The stored points per object the prior depth term reads, for a network that sees `n`.
    pub fn depth_points(&self, n: usize) -> usize {
        match self.prior_depth_points {
            0 => n,
            m => m,
        }
    }
}

/// The loss of one batch: the weighted total (differentiable) and each unweighted term.
#[derive(Debug, Clone)]
pub struct Losses {
    /// The objective, a scalar tensor.
    pub total: Tensor,
    /// (name, value) of the total and every term, unweighted (for logs).
    pub terms: Vec<(&'static str, f64)>,
}

/// Mean placement errors of parameter vectors `pred` against `gt` ([B, 61], reference layout):
/// the translation's Euclidean error (cm) and the geodesic angle between the global rotations
/// (degrees). A network that ignores the hand it is shown scores about 126° against uniformly
/// random rotations.
pub fn placement_errors(pred: &Tensor, gt: &Tensor) -> Result<(f64, f64)> {
    use grasptta_mano::reference_layout as l;
    use grasptta_mano::rodrigues::axis_angle_to_matrix;
    let rows = |t: &Tensor| -> Result<Vec<Vec<f64>>> { t.to_dtype(candle_core::DType::F64)?.to_vec2() };
    let (p, g) = (rows(pred)?, rows(gt)?);
    let (mut transl, mut angle) = (0.0, 0.0);
    for (a, b) in p.iter().zip(&g) {
        transl += l::TRANSL.map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
        let rotation = |r: &[f64]| axis_angle_to_matrix([r[0], r[1], r[2]]);
        let (ra, rb) = (rotation(&a[l::GLOBAL_ORIENT]), rotation(&b[l::GLOBAL_ORIENT]));
        // trace(Raᵀ·Rb) = 1 + 2 cos(angle).
        let trace: f64 = ra.iter().zip(&rb).map(|(x, y)| x * y).sum();
        angle += ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    }
    let n = p.len().max(1) as f64;
    Ok((100.0 * transl / n, angle / n))
}

/// The squared distances [B] between the vertex centroids of hands `a` and `b` [B, V, 3], m².
fn centroid_sq_distances(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a.mean(1)? - b.mean(1)?)?.sqr()?.sum(1)
}

/// What the objective needs besides the network: the MANO layer (reference layout: PCA-45,
/// flat hand mean) and the hand's faces and contact-prior vertices.
pub struct CvaeTrainer<'a> {
    /// The network.
    pub net: &'a GraspCvae,
    /// The hand model's layer.
    pub layer: &'a ManoLayer,
    /// The contact-prior vertex ids (six regions).
    pub prior: &'a [u32],
    /// The objective.
    pub objective: &'a CvaeObjective,
    /// Where the prior terms' latents come from in training.
    pub prior_draw: PriorDraw<'a>,
}

/// Where a training batch's prior grasps (the prior terms of [`CvaeObjective`]) take their
/// latents from. Validation always decodes the batch's noise, so that runs compare.
#[derive(Debug, Clone, Copy)]
pub enum PriorDraw<'a> {
    /// The batch's posterior noise ε, a draw from N(0, I): the paper's prior.
    Noise,
    /// For each item, one of `codes`' [`crate::CODE_NEIGHBOURS`] codes nearest its object's
    /// feature ([`LatentCodes::draw_nearest`], the features of the network being trained),
    /// drawn with a generator seeded by `seed`: what `generate --latents codes` decodes, so
    /// that the prior terms make those latents safe (docs/experiments/generator.md "The prior stage on the
    /// codes").
    Codes {
        /// Posterior codes with their object features (`grasptta codes`).
        codes: &'a LatentCodes,
        /// Seed of the draw (the batch's own, for a run that resumes alike).
        seed: u64,
    },
}

fn value(t: &Tensor) -> Result<f64> {
    t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()
}

impl CvaeTrainer<'_> {
    /// Hand vertices [B, 778, 3] of decoder outputs `params` [B, params].
    pub fn hand_of(&self, params: &Tensor) -> Result<Tensor> {
        let p = self.net.hand_params(params)?;
        Ok(self.layer.forward(&p).map_err(candle_core::Error::wrap)?.vertices)
    }

    /// L_θ on the global rotation and the 45 pose coefficients of the decoded hands `pred`
    /// against the ground truth's `gt`, the rotation as the network gives it: axis-angle, or
    /// for a 6-D network the matrix (its squared Frobenius error is about twice the squared
    /// angle for small errors).
    fn theta_loss(&self, pred: &ManoParams, gt: &ManoParams) -> Result<Tensor> {
        let rotation = |p: &ManoParams| -> Result<Tensor> {
            match self.net.config().rotation() {
                Some(RotationOutput::SixD) => p.rotation_matrix().map_err(candle_core::Error::wrap),
                _ => Ok(p.global_orient.clone()),
            }
        };
        let theta = |p: &ManoParams| -> Result<Tensor> { Tensor::cat(&[&rotation(p)?, &p.hand_pose], 1) };
        param_loss(&theta(pred)?, &theta(gt)?)
    }

    /// The objective on `batch` with posterior noise `eps` [B, latent]; `train` selects
    /// BatchNorm's mode (evaluation mode for validation).
    pub fn losses(&self, batch: &GraspBatch, eps: &Tensor, train: bool) -> Result<Losses> {
        use grasptta_mano::reference_layout as l;
        let o = self.objective;
        let out = self.net.forward_t(&batch.object_points()?, &batch.hand, eps, train)?;
        let pred = self.net.hand_params(&out.params)?;
        let gt = ManoParams::from_reference_vector(&batch.params).map_err(candle_core::Error::wrap)?;
        let hand = self.layer.forward(&pred).map_err(candle_core::Error::wrap)?.vertices;
        let l_v = vertex_loss(&hand, &batch.hand)?;
        let l_theta = self.theta_loss(&pred, &gt)?;
        // β comes first in both layouts.
        let beta = |p: &Tensor| p.narrow(1, l::BETAS.start, l::BETAS.len());
        let l_beta = param_loss(&beta(&out.params)?, &beta(&batch.params)?)?;
        let l_kld = kld(&out.mu, &out.log_var)?;
        let faces = self.layer.faces();
        let d = HandObjectDistances::new(&batch.object, &hand, faces, self.prior)?;
        let l_p = penetration_loss(&d, o.penetration)?;
        let mut total = ((((&l_v * o.lambda_v)? + (&l_theta * o.lambda_theta)?)? + (&l_beta * o.lambda_beta)?)?
            + (&l_kld * o.lambda_kld)?)?;
        total = (total + (&l_p * o.lambda_p)?)?;
        let mut terms = vec![
            ("l_v", value(&l_v)?),
            ("l_theta", value(&l_theta)?),
            ("l_beta", value(&l_beta)?),
            ("l_kld", value(&l_kld)?),
            ("l_penetr", value(&l_p)?),
        ];
        if o.losses != LossSet::Base {
            let l_h = if o.lh_gt {
                let gt = HandObjectDistances::new(&batch.object, &batch.hand, faces, self.prior)?;
                hand_centric_gt_loss(&d.prior_sq, &gt.prior_sq, o.lh_threshold_m)?
            } else {
                hand_centric_loss(
                    &d,
                    HandCentric::Paper {
                        threshold_m: o.lh_threshold_m,
                    },
                )?
            };
            terms.push(("l_h", value(&l_h)?));
            total = (total + (l_h * o.lambda_h)?)?;
        }
        if o.losses == LossSet::BaseHO {
            let l_o = if o.lo_dist {
                let gt = HandObjectDistances::new(&batch.object, &batch.hand, faces, self.prior)?;
                object_distance_loss(&d.sq, &gt.sq)?
            } else {
                object_centric_loss(&d.sq, &batch.contact)?
            };
            terms.push(("l_o", value(&l_o)?));
            total = (total + (l_o * o.lambda_o)?)?;
        }
        // Validation reports the prior's depth whenever the normals allow, so that runs compare.
        let depth_wanted = o.lambda_prior_depth > 0.0 || (!train && batch.surface.is_some());
        if o.lambda_prior > 0.0 || o.lambda_prior_touch > 0.0 || depth_wanted {
            let prior_z = match self.prior_draw {
                PriorDraw::Codes { codes, seed } if train => {
                    codes.draw_nearest(&out.object_feature, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))?
                }
                _ => eps.clone(),
            };
            let prior_hand = self.hand_of(&self.net.decode(&prior_z, &out.object_feature)?)?;
            let b = batch.len() as f64;
            let distances = o.lambda_prior > 0.0 || o.lambda_prior_touch > 0.0;
            let dp = distances
                .then(|| HandObjectDistances::new(&batch.object, &prior_hand, faces, self.prior))
                .transpose()?;
            if let (Some(dp), true) = (&dp, o.lambda_prior_touch > 0.0) {
                let touch = (touch_per_sample(&dp.sq, PRIOR_TOUCH_M)?.sum_all()? / b)?;
                terms.push(("prior_touch_loss", value(&touch)?));
                total = (total + (touch * o.lambda_prior_touch)?)?;
            }
            if let (Some(dp), true) = (&dp, o.lambda_prior > 0.0) {
                let lp_p = penetration_loss(dp, o.penetration)?;
                let threshold_m = o.lh_threshold_m;
                let lp_h = hand_centric_loss(dp, HandCentric::Paper { threshold_m })?;
                terms.push(("prior_penetr", value(&lp_p)?));
                terms.push(("prior_h", value(&lp_h)?));
                let prior = ((lp_p * (o.prior_penetr_factor * o.lambda_p))? + (lp_h * o.lambda_h)?)?;
                total = (total + (prior * o.lambda_prior)?)?;
            }
            if depth_wanted {
                let Some(surface) = &batch.surface else {
                    candle_core::bail!(
                        "λ_prior_depth > 0 needs the objects' normals in the batches (GraspSet::attach_normals)"
                    );
                };
                let depth = (depth_per_sample(&surface.points, &surface.normals, &prior_hand)?.sum_all()? / b)?;
                terms.push(("prior_depth", value(&depth)?));
                total = (total + (depth * o.lambda_prior_depth)?)?;
            }
        }
        if o.lambda_prior_cover > 0.0 {
            let (m, b) = (PRIOR_COVER_SAMPLES, batch.len());
            let features = out.object_feature.repeat((m, 1))?;
            let hands = self.hand_of(&self.net.decode(&cover_latents(eps)?, &features)?)?;
            let centroids = hands.mean(1)?.reshape((m, b, 3))?;
            let cover = cover_per_sample(&centroids, &batch.hand.mean(1)?)?.mean_all()?;
            terms.push(("prior_cover", value(&cover)?));
            total = (total + (cover * o.lambda_prior_cover)?)?;
        }
        if !train {
            // What a reader can picture: per-vertex RMS distance and the hand's placement.
            let v = hand.dims()[1] as f64;
            terms.push(("recon_cm", 100.0 * (value(&l_v)? / v).sqrt()));
            let reference = pred.to_reference_vector().map_err(candle_core::Error::wrap)?;
            let (transl_cm, rotation_deg) = placement_errors(&reference, &batch.params)?;
            terms.push(("transl_cm", transl_cm));
            terms.push(("rot_deg", rotation_deg));
            // The same hands placed where the ground truth's are: what remains is the error of
            // shape and finger pose alone.
            let placed = ManoParams {
                global_orient: gt.global_orient.clone(),
                transl: gt.transl.clone(),
                ..pred.clone()
            };
            let placed_hand = self.layer.forward(&placed).map_err(candle_core::Error::wrap)?.vertices;
            let pose_l_v = vertex_loss(&placed_hand, &batch.hand)?;
            terms.push(("pose_cm", 100.0 * (value(&pose_l_v)? / v).sqrt()));
        }
        terms.insert(0, ("loss", value(&total)?));
        Ok(Losses { total, terms })
    }

    /// What the decoder alone does at test time, on the batch's objects with z ~ N(0, I) from
    /// `seed` (evaluation mode): see [`PriorCheck`]; `touch_m` is the reach that counts as a
    /// touch.
    pub fn prior_check(&self, batch: &GraspBatch, seed: u64, touch_m: f64) -> Result<PriorCheck> {
        let b = batch.len();
        let z = prior_latents(b, self.net.config().latent, seed, batch.object.device())?;
        let f_o = self.net.object_feature(&batch.object_points()?, false)?;
        let hand = self.hand_of(&self.net.decode(&z, &f_o)?)?;
        let d = HandObjectDistances::new(&batch.object, &hand, self.layer.faces(), self.prior)?;
        let near =
            d.sq.min(D::Minus1)?
                .le(touch_m * touch_m)?
                .to_dtype(candle_core::DType::F64)?;
        let antithetic = self.hand_of(&self.net.decode(&z.neg()?, &f_o)?)?;
        let pair = centroid_sq_distances(&hand, &antithetic)?.sqrt()?.mean_all()?;
        Ok(PriorCheck {
            touch: value(&near.mean_all()?)?,
            inside: value(&d.inside.mean_all()?)?,
            pair_cm: 100.0 * value(&pair)?,
        })
    }
}

/// Prior grasps measured on a batch ([`CvaeTrainer::prior_check`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorCheck {
    /// The fraction of prior grasps that come within the reach of the object.
    pub touch: f64,
    /// The mean fraction of object points inside the hand (a point-cloud proxy for
    /// penetration; the mesh metrics are `grasptta evaluate`'s).
    pub inside: f64,
    /// The mean distance between the hand centroids of the grasps of z and −z, cm: how far
    /// apart the prior puts two grasps of one object (0 for a decoder that ignores z).
    pub pair_cm: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use grasptta_pointnet::training::SurfaceSamples;

    #[test]
    fn placement_errors_are_the_translation_distance_and_the_rotation_angle() {
        use grasptta_mano::reference_layout as l;
        let mut gt = vec![0f64; 2 * l::LEN];
        let mut pred = gt.clone();
        // Sample 0: 30° about z against the identity; translation off by (3, 4, 0) cm.
        pred[l::GLOBAL_ORIENT.start + 2] = 30f64.to_radians();
        pred[l::TRANSL.start] = 0.03;
        pred[l::TRANSL.start + 1] = 0.04;
        // Sample 1: 100° about x against 40° about x (60° apart); same translation.
        let o = l::LEN + l::GLOBAL_ORIENT.start;
        pred[o] = 100f64.to_radians();
        gt[o] = 40f64.to_radians();
        let t = |v: Vec<f64>| Tensor::from_vec(v, (2, l::LEN), &Device::Cpu).unwrap();
        let (cm, deg) = placement_errors(&t(pred), &t(gt)).unwrap();
        assert!((cm - 2.5).abs() < 1e-9, "{cm}");
        assert!((deg - 45.0).abs() < 1e-9, "{deg}");
    }

    /// The bundled hand, its reference-layout layer, and an untrained default-preset GraspCVAE
    /// (with the variables that hold its weights), initialised from a fixed seed so that its
    /// hands sit in the same place every run (candle's own CPU initialisation is not seedable).
    fn untrained() -> (
        grasptta_mano::ManoModel,
        grasptta_mano::ManoLayer,
        crate::model::CvaeConfig,
        candle_nn::VarMap,
        GraspCvae,
    ) {
        use candle_nn::{VarBuilder, VarMap};
        use grasptta_mano::{LayerOptions, ManoLayer};
        let dev = Device::Cpu;
        let model = grasptta_mano::format::load_hand(None).unwrap();
        let layer = ManoLayer::new(&model, LayerOptions::reference(), candle_core::DType::F32, &dev).unwrap();
        let config = crate::model::CvaeConfig::default_preset();
        let vars = VarMap::new();
        let net = GraspCvae::new(VarBuilder::from_varmap(&vars, candle_core::DType::F32, &dev), &config).unwrap();
        grasptta_pointnet::training::seeded_init(&vars, 0).unwrap();
        (model, layer, config, vars, net)
    }

    /// `n` unit directions spread over the sphere by a golden-angle spiral.
    fn sphere_directions(n: usize) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                let (s, a) = ((1.0 - z * z).sqrt(), i as f32 * 2.399_963);
                [s * a.cos(), s * a.sin(), z]
            })
            .collect()
    }

    /// `b` copies of the object `points` (metres, with outward `normals` when given), each with
    /// the flat hand (all parameters zero) as its ground truth and every point in contact.
    fn batch_of(layer: &ManoLayer, points: &[[f32; 3]], normals: Option<&[[f32; 3]]>, b: usize, r: f32) -> GraspBatch {
        let dev = Device::Cpu;
        let n = points.len();
        let flat = |v: &[[f32; 3]]| -> Tensor {
            let data: Vec<f32> = (0..b).flat_map(|_| v.iter().flatten().copied()).collect();
            Tensor::from_vec(data, (b, n, 3), &dev).unwrap()
        };
        let params = Tensor::zeros((b, grasptta_mano::reference_layout::LEN), candle_core::DType::F32, &dev).unwrap();
        GraspBatch {
            object: flat(points),
            scale: Tensor::from_vec(vec![2.0 * r; b], b, &dev).unwrap(),
            hand: layer
                .forward(&ManoParams::from_reference_vector(&params).unwrap())
                .unwrap()
                .vertices,
            params,
            contact: Tensor::ones((b, n), candle_core::DType::F32, &dev).unwrap(),
            surface: normals.map(|normals| SurfaceSamples {
                points: flat(points),
                normals: flat(normals),
            }),
        }
    }

    /// The objective of `net` under `objective` on `batch` with prior noise `eps`.
    fn losses_of(
        net: &GraspCvae,
        layer: &ManoLayer,
        prior: &[u32],
        objective: &CvaeObjective,
        batch: &GraspBatch,
        eps: &Tensor,
        train: bool,
    ) -> Result<Losses> {
        CvaeTrainer {
            net,
            layer,
            prior,
            objective,
            prior_draw: PriorDraw::Noise,
        }
        .losses(batch, eps, train)
    }

    /// The value of the term `name` in `l`, if it was computed.
    fn term(l: &Losses, name: &str) -> Option<f64> {
        l.terms.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }

    /// The term `name` of `on` (its weight `lambda`), checked to be absent from `off` (weight 0)
    /// and to make the whole difference between the two totals.
    fn added_term(off: &Losses, on: &Losses, name: &str, lambda: f64) -> f64 {
        assert_eq!(term(off, name), None, "{name} is off at weight 0");
        let value = term(on, name).unwrap();
        let (t_off, t_on) = (term(off, "loss").unwrap(), term(on, "loss").unwrap());
        assert!(
            ((t_on - t_off) - lambda * value).abs() < 1e-3 * t_on.abs(),
            "{name}: {t_on} − {t_off} vs {value}"
        );
        value
    }

    /// λ_prior_cover adds λ·(the mean over items of the squared distance from the ground
    /// truth's hand centroid to the nearest of the 8 prior hands' centroids), and that value is
    /// what decoding each of the 8 latents of every item one by one and taking the nearest
    /// gives: item b's latents are ±ε of items b, b + 1, b + 2 and b + 3 (mod B).
    #[test]
    fn the_prior_cover_term_is_the_nearest_prior_hands_squared_distance() {
        let dev = Device::Cpu;
        let (model, layer, config, _vars, net) = untrained();
        let (b, n, r) = (5usize, 200usize, 0.06f32);
        let dirs = sphere_directions(n);
        let points: Vec<[f32; 3]> = dirs.iter().map(|d| d.map(|c| c * r)).collect();
        let mut batch = batch_of(&layer, &points, None, b, r);
        // Ground truths spread apart, so that different samples are the nearest.
        let shift: Vec<f32> = (0..b).flat_map(|i| [0.03 * i as f32, -0.02 * i as f32, 0.01]).collect();
        let shift = Tensor::from_vec(shift, (b, 1, 3), &dev).unwrap();
        batch.hand = batch.hand.broadcast_add(&shift).unwrap();
        let eps = prior_latents(b, config.latent, 3, &dev).unwrap();
        let prior = model.contact_prior_vertices();
        let total = |lambda: f64| {
            let objective = CvaeObjective {
                lambda_prior_cover: lambda,
                ..CvaeObjective::default()
            };
            losses_of(&net, &layer, &prior, &objective, &batch, &eps, false).unwrap()
        };
        let cover = added_term(&total(0.0), &total(1e4), "prior_cover", 1e4);

        let f_o = net.object_feature(&batch.object_points().unwrap(), false).unwrap();
        let eps_rows: Vec<Vec<f32>> = eps.to_vec2().unwrap();
        let gt: Vec<Vec<f32>> = batch.hand.mean(1).unwrap().to_vec2().unwrap();
        let mut expected = 0.0f64;
        for item in 0..b {
            let mut best = f64::INFINITY;
            for k in 0..4 {
                for sign in [-1.0f32, 1.0] {
                    let z: Vec<f32> = eps_rows[(item + k) % b].iter().map(|x| sign * x).collect();
                    let z = Tensor::from_vec(z, (1, config.latent), &dev).unwrap();
                    let f = f_o.narrow(0, item, 1).unwrap();
                    let params = ManoParams::from_reference_vector(&net.decode(&z, &f).unwrap()).unwrap();
                    let c: Vec<f32> = layer
                        .forward(&params)
                        .unwrap()
                        .vertices
                        .mean(1)
                        .unwrap()
                        .to_vec2()
                        .unwrap()[0]
                        .clone();
                    let d: f64 = (0..3).map(|a| ((c[a] - gt[item][a]) as f64).powi(2)).sum();
                    best = best.min(d);
                }
            }
            expected += best / b as f64;
        }
        assert!(
            expected > 1e-4,
            "the ground truths should lie away from the prior: {expected}"
        );
        assert!((cover - expected).abs() < 1e-4 * expected, "{cover} vs {expected}");
    }

    /// λ_prior_depth adds λ·L_depth of the prior grasps (z = ε) to the objective, and that
    /// L_depth is the one a brute-force loop finds: for each hand vertex decoded from ε, its
    /// nearest object point p, counted when the vertex lies below p's tangent plane. The
    /// object is a sphere of radius 6 cm at the origin with radial normals, so an untrained
    /// decoder's hand (near the origin) lies partly inside it. Surface samples other than the
    /// network's points (`prior_depth_points`) are what it reads. Without normals it is an error.
    #[test]
    fn the_prior_depth_term_is_the_prior_hands_squared_depth() {
        let dev = Device::Cpu;
        let (model, layer, config, _vars, net) = untrained();
        let (b, n, r) = (2usize, 200usize, 0.06f32);
        let dirs = sphere_directions(n);
        let points: Vec<[f32; 3]> = dirs.iter().map(|d| d.map(|c| c * r)).collect();
        let mut batch = batch_of(&layer, &points, Some(&dirs), b, r);
        let eps = prior_latents(b, config.latent, 3, &dev).unwrap();
        let prior = model.contact_prior_vertices();
        let total = |lambda: f64, batch: &GraspBatch, train: bool| {
            let objective = CvaeObjective {
                lambda_prior_depth: lambda,
                ..CvaeObjective::default()
            };
            losses_of(&net, &layer, &prior, &objective, batch, &eps, train)
        };
        let (off, on) = (total(0.0, &batch, false).unwrap(), total(1e4, &batch, false).unwrap());
        let depth = term(&on, "prior_depth").unwrap();
        assert_eq!(
            term(&off, "prior_depth"),
            Some(depth),
            "validation reports it at any weight"
        );
        let (t_off, t_on) = (term(&off, "loss").unwrap(), term(&on, "loss").unwrap());
        assert!(
            ((t_on - t_off) - 1e4 * depth).abs() < 1e-3 * t_on.abs(),
            "{t_on} − {t_off} vs {depth}"
        );

        let f_o = net.object_feature(&batch.object_points().unwrap(), false).unwrap();
        let prior_hand: Vec<Vec<Vec<f32>>> = layer
            .forward(&ManoParams::from_reference_vector(&net.decode(&eps, &f_o).unwrap()).unwrap())
            .unwrap()
            .vertices
            .to_vec3()
            .unwrap();
        let brute_force = |points: &[[f32; 3]], normals: &[[f32; 3]]| {
            let mut expected = 0.0f64;
            for hand in &prior_hand {
                for v in hand {
                    let sq = |p: &[f32; 3]| (0..3).map(|k| (v[k] - p[k]) as f64 * (v[k] - p[k]) as f64).sum::<f64>();
                    let i = (0..points.len())
                        .min_by(|&a, &c| sq(&points[a]).total_cmp(&sq(&points[c])))
                        .unwrap();
                    let below = (0..3).map(|k| (v[k] - points[i][k]) * normals[i][k]).sum::<f32>() < 0.0;
                    if below {
                        expected += sq(&points[i]);
                    }
                }
            }
            expected / b as f64
        };
        let expected = brute_force(&points, &dirs);
        assert!(
            expected > 1e-5,
            "the decoded hand should reach into the sphere: {expected}"
        );
        assert!((depth - expected).abs() < 1e-4 * expected, "{depth} vs {expected}");

        // With more surface samples than the network's points (`prior_depth_points`), the term
        // reads those: a denser sphere of 5 cm gives its own brute-force value, while the
        // network's points, and so the prior hands, stay the same.
        let m = 3 * n;
        let dense_dirs = sphere_directions(m);
        let dense: Vec<[f32; 3]> = dense_dirs.iter().map(|d| d.map(|c| c * 0.05)).collect();
        let flat = |v: &[[f32; 3]]| {
            let data: Vec<f32> = (0..b).flat_map(|_| v.iter().flatten().copied()).collect();
            Tensor::from_vec(data, (b, m, 3), &dev).unwrap()
        };
        batch.surface = Some(SurfaceSamples {
            points: flat(&dense),
            normals: flat(&dense_dirs),
        });
        let dense_depth = term(&total(1e4, &batch, false).unwrap(), "prior_depth").unwrap();
        let dense_expected = brute_force(&dense, &dense_dirs);
        assert!(
            (dense_expected - expected).abs() > 0.1 * expected,
            "the two spheres should give different depths: {dense_expected} vs {expected}"
        );
        assert!(
            (dense_depth - dense_expected).abs() < 1e-4 * dense_expected,
            "{dense_depth} vs {dense_expected}"
        );

        batch.surface = None;
        assert!(total(1e4, &batch, true).is_err(), "no normals, no depth term");
        assert!(total(0.0, &batch, true).is_ok());
    }

    /// λ_prior_touch adds λ·L_touch of the prior grasps, the Huber pull on the gap beyond
    /// [`PRIOR_TOUCH_M`] that a brute-force loop finds: the sphere of radius 6 cm moved 50 cm
    /// away along x from the untrained decoder's hand, so that the pull is in its linear part.
    #[test]
    fn the_prior_touch_term_pulls_on_the_prior_hands_gap() {
        let dev = Device::Cpu;
        let (model, layer, config, _vars, net) = untrained();
        let (b, n, r) = (2usize, 150usize, 0.06f32);
        let points: Vec<[f32; 3]> = sphere_directions(n)
            .iter()
            .map(|d| [0.5 + r * d[0], r * d[1], r * d[2]])
            .collect();
        let batch = batch_of(&layer, &points, None, b, r);
        let eps = prior_latents(b, config.latent, 5, &dev).unwrap();
        let prior = model.contact_prior_vertices();
        let run = |lambda: f64| {
            let objective = CvaeObjective {
                lambda_prior_touch: lambda,
                ..CvaeObjective::default()
            };
            losses_of(&net, &layer, &prior, &objective, &batch, &eps, false).unwrap()
        };
        let touch = added_term(&run(0.0), &run(1e3), "prior_touch_loss", 1e3);

        let f_o = net.object_feature(&batch.object_points().unwrap(), false).unwrap();
        let hands: Vec<Vec<Vec<f32>>> = layer
            .forward(&ManoParams::from_reference_vector(&net.decode(&eps, &f_o).unwrap()).unwrap())
            .unwrap()
            .vertices
            .to_vec3()
            .unwrap();
        let delta = crate::losses::TOUCH_QUADRATIC_M;
        let mut expected = 0.0;
        for hand in &hands {
            let gap = points
                .iter()
                .flat_map(|p| {
                    hand.iter()
                        .map(move |v| (0..3).map(|k| ((v[k] - p[k]) as f64).powi(2)).sum::<f64>())
                })
                .fold(f64::INFINITY, f64::min)
                .sqrt();
            let e = (gap - PRIOR_TOUCH_M).max(0.0);
            assert!(e > delta, "the hand should be far from the sphere: gap {gap}");
            expected += delta * (2.0 * e - delta);
        }
        expected /= b as f64;
        assert!((touch - expected).abs() < 1e-4 * expected, "{touch} vs {expected}");
    }

    /// `prior_penetr_factor` scales the prior grasps' L_penetr and nothing else in λ_prior's
    /// term: raising it from 1 to 3 adds exactly 2·λ_prior·λ_p·L_penetr(prior) to the
    /// objective, and the terms themselves stay. The sphere of radius 6 cm at the origin cuts
    /// through the untrained decoder's hand, and L_H's threshold is 10 cm, so both L_penetr and
    /// L_H of the prior are non-zero.
    #[test]
    fn the_prior_penetration_factor_scales_only_the_prior_penetration() {
        let dev = Device::Cpu;
        let (model, layer, config, _vars, net) = untrained();
        let (b, n, r) = (2usize, 300usize, 0.06f32);
        let points: Vec<[f32; 3]> = sphere_directions(n).iter().map(|d| d.map(|c| c * r)).collect();
        let batch = batch_of(&layer, &points, None, b, r);
        let eps = prior_latents(b, config.latent, 7, &dev).unwrap();
        let prior = model.contact_prior_vertices();
        let run = |factor: f64| {
            let objective = CvaeObjective {
                lambda_prior: 2.0,
                prior_penetr_factor: factor,
                // Wide enough that L_H's points include the sphere's.
                lh_threshold_m: 0.1,
                ..CvaeObjective::default()
            };
            losses_of(&net, &layer, &prior, &objective, &batch, &eps, false).unwrap()
        };
        let term = |l: &Losses, name: &str| term(l, name).unwrap();
        let (one, three) = (run(1.0), run(3.0));
        let (penetr, h) = (term(&one, "prior_penetr"), term(&one, "prior_h"));
        assert!(penetr > 0.0 && h > 0.0, "the sphere should cut the hand: {penetr}, {h}");
        assert_eq!(term(&three, "prior_penetr"), penetr);
        assert_eq!(term(&three, "prior_h"), h);
        let lambda_p = CvaeObjective::default().lambda_p;
        let (t1, t3) = (term(&one, "loss"), term(&three, "loss"));
        let expected = 2.0 * 2.0 * lambda_p * penetr;
        assert!(
            ((t3 - t1) - expected).abs() < 1e-3 * expected,
            "{t3} − {t1} vs {expected}"
        );
    }

    /// The vertex centroids of the hands decoded from the rows of `z` (evaluation mode), in f64.
    fn centroids(net: &GraspCvae, layer: &ManoLayer, batch: &GraspBatch, z: &Tensor) -> Vec<[f64; 3]> {
        let f_o = net.object_feature(&batch.object_points().unwrap(), false).unwrap();
        let params = ManoParams::from_reference_vector(&net.decode(z, &f_o).unwrap()).unwrap();
        let hands: Vec<Vec<Vec<f32>>> = layer.forward(&params).unwrap().vertices.to_vec3().unwrap();
        hands
            .iter()
            .map(|h| {
                let mut c = [0.0f64; 3];
                for v in h {
                    for k in 0..3 {
                        c[k] += v[k] as f64 / h.len() as f64;
                    }
                }
                c
            })
            .collect()
    }

    /// `prior_check`'s pair distance is the mean distance between the centroids of the hands
    /// decoded from z and −z (its seeded latents, evaluation mode), as a loop over their
    /// vertices finds it.
    #[test]
    fn the_prior_pair_distance_is_between_the_antithetic_hands_centroids() {
        let dev = Device::Cpu;
        let (model, layer, config, _vars, net) = untrained();
        let (b, n, r) = (3usize, 100usize, 0.06f32);
        let points: Vec<[f32; 3]> = sphere_directions(n).iter().map(|d| d.map(|c| c * r)).collect();
        let batch = batch_of(&layer, &points, None, b, r);
        let prior = model.contact_prior_vertices();
        let seed = 11;
        let check = CvaeTrainer {
            net: &net,
            layer: &layer,
            prior: &prior,
            objective: &CvaeObjective::default(),
            prior_draw: PriorDraw::Noise,
        }
        .prior_check(&batch, seed, 0.005)
        .unwrap();
        let z = prior_latents(b, config.latent, seed, &dev).unwrap();
        let (a, c) = (
            centroids(&net, &layer, &batch, &z),
            centroids(&net, &layer, &batch, &z.neg().unwrap()),
        );
        let pair_cm = 100.0
            * (0..b)
                .map(|i| (0..3).map(|k| (a[i][k] - c[i][k]).powi(2)).sum::<f64>().sqrt())
                .sum::<f64>()
            / b as f64;
        assert!(pair_cm > 1e-3, "an untrained decoder still moves with z: {pair_cm}");
        assert!(
            (check.pair_cm - pair_cm).abs() < 1e-4 * pair_cm,
            "{} vs {pair_cm}",
            check.pair_cm
        );
    }
}
