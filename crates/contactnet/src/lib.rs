//! ContactNet (docs/method.md "Networks"): object and hand PointNets, fused features, four point-wise
//! layers and a sigmoid: the contact map Ω^c ∈ (0, 1) of each object point. Four variants:
//! [`Variant::Paper`], [`Variant::Reference`] (the released checkpoint), and the paper's
//! Table 3 ablations [`Variant::ObjectOnly`] and [`Variant::GlobalOnly`].
//!
//! The fused features repeat a global feature over all points, so its share of the next dense
//! map is the same for every point (rank one): it is computed once per object, which is exact.

#![warn(missing_docs)]

use std::collections::HashMap;

use candle_core::{Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_mano::HandOutput;
use grasptta_pointnet::{
    BatchNorm, Checkpoint, CheckpointError, ContactMap, Dense, ObjectPoints, PointFeatures, PointNetConfig,
    PointNetEncoder,
};
use serde::{Deserialize, Serialize};

/// How hand and object features are fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Per point [add(F_h, F_o,global) ; F_o,local] (the paper's Table A.2): any N.
    Paper,
    /// Both encoders' [global ; local] rows stacked along the points (N + 778), a dense map
    /// across that axis to N rows (`convfuse`, BN, ReLU), then the head: only the N of the
    /// checkpoint (3000).
    Reference,
    /// Per point [F_o,global ; F_o,local]: no hand (Table 3 "object-only").
    ObjectOnly,
    /// Per point add(F_h, F_o,global) only: no local feature, so one value per object
    /// (Table 3 "h-o global").
    GlobalOnly,
}

impl Variant {
    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::Reference => "reference",
            Variant::ObjectOnly => "object-only",
            Variant::GlobalOnly => "global-only",
        }
    }

    /// Parses [`Variant::name`].
    pub fn parse(s: &str) -> Option<Self> {
        [
            Variant::Paper,
            Variant::Reference,
            Variant::ObjectOnly,
            Variant::GlobalOnly,
        ]
        .into_iter()
        .find(|v| v.name() == s)
    }
}

/// Widths and variant of a ContactNet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactNetConfig {
    /// How features are fused.
    pub variant: Variant,
    /// Object encoder (`feat_o`).
    pub object: PointNetConfig,
    /// Hand encoder (`feat_h`); `None` for object-only.
    pub hand: Option<PointNetConfig>,
    /// Hidden widths of the head (reference 512, 256, 128), then one output.
    pub head: Vec<usize>,
    /// Object points N (only the reference variant is tied to it).
    pub object_points: usize,
    /// Hand points (778; only the reference variant uses it).
    pub hand_points: usize,
}

impl ContactNetConfig {
    /// The paper's widths for `variant` with N = 3000. The reference variant is the released
    /// network: encoders without STN, the object as xyz only (docs/method.md "Networks", correction);
    /// the others keep the paper's STN encoders and the scale channel.
    pub fn reference(variant: Variant) -> Self {
        let (object, hand) = if variant == Variant::Reference {
            (
                PointNetConfig::reference_without_stn(),
                PointNetConfig::reference_without_stn(),
            )
        } else {
            (PointNetConfig::reference(4), PointNetConfig::reference(3))
        };
        ContactNetConfig {
            variant,
            object,
            hand: (variant != Variant::ObjectOnly).then_some(hand),
            head: vec![512, 256, 128],
            object_points: 3000,
            hand_points: 778,
        }
    }

    /// The `default` preset: the paper variant at narrower widths (docs/training.md).
    pub fn default_preset() -> Self {
        let pointnet = PointNetConfig::default_preset;
        ContactNetConfig {
            variant: Variant::Paper,
            object: pointnet(4),
            hand: Some(pointnet(3)),
            head: vec![256, 128, 64],
            object_points: 1024,
            hand_points: 778,
        }
    }

    /// Width of the head's input.
    fn head_input(&self) -> usize {
        match self.variant {
            Variant::GlobalOnly => self.object.global(),
            _ => self.object.global() + self.object.local(),
        }
    }

    /// Reads the architecture from a state dict: widths from tensor shapes, the variant from
    /// the keys (`convfuse` → reference; no `feat_h` → object-only; a head input as wide as
    /// the global feature → global-only; else paper). `None` if it is not a ContactNet.
    pub fn infer(tensors: &HashMap<String, Tensor>) -> Option<Self> {
        let object = PointNetConfig::infer(tensors, "feat_o.")?;
        let hand = PointNetConfig::infer(tensors, "feat_h.");
        let dims = |name: &str| tensors.get(name).map(|t| t.dims().to_vec());
        let head: Vec<usize> = (1..)
            .map_while(|i| dims(&format!("conv{i}.weight")).map(|d| d[0]))
            .collect();
        let head_in = dims("conv1.weight")?[1];
        let (variant, object_points, hand_points) = if let Some(fuse) = dims("convfuse.weight") {
            // [N, N + hand points, 1]: the fused rows become the N object points.
            (Variant::Reference, fuse[0], fuse[1].checked_sub(fuse[0])?)
        } else if hand.is_none() {
            (Variant::ObjectOnly, 3000, 778)
        } else if head_in == object.global() {
            (Variant::GlobalOnly, 3000, 778)
        } else {
            (Variant::Paper, 3000, 778)
        };
        let (&1, head) = head.split_last()? else {
            return None;
        };
        Some(ContactNetConfig {
            variant,
            object,
            hand,
            head: head.to_vec(),
            object_points,
            hand_points,
        })
    }
}

/// The ContactNet, with the reference's key names (`feat_o.*`, `feat_h.*`, `convfuse`,
/// `bnfuse`, `conv1..4`, `bn1..3`).
#[derive(Debug, Clone)]
pub struct ContactNet {
    config: ContactNetConfig,
    feat_o: PointNetEncoder,
    feat_h: Option<PointNetEncoder>,
    fuse: Option<(Dense, BatchNorm)>,
    head: Vec<Dense>,
    bns: Vec<BatchNorm>,
}

impl ContactNet {
    /// Builds the network under `vb`.
    pub fn new(vb: VarBuilder, config: &ContactNetConfig) -> Result<Self> {
        let c = config;
        if c.head.is_empty() {
            candle_core::bail!("a ContactNet head needs at least one hidden layer");
        }
        let hand = match (c.variant, &c.hand) {
            (Variant::ObjectOnly, _) => None,
            (_, Some(h)) if h.global() == c.object.global() && h.local() == c.object.local() => Some(h),
            _ => candle_core::bail!(
                "the {} ContactNet needs a hand encoder as wide as the object's",
                c.variant.name()
            ),
        };
        let fuse = if c.variant == Variant::Reference {
            let (n, all) = (c.object_points, c.object_points + c.hand_points);
            Some((
                Dense::conv(vb.pp("convfuse"), all, n)?,
                BatchNorm::new(vb.pp("bnfuse"), n)?,
            ))
        } else {
            None
        };
        let mut head = Vec::new();
        let mut bns = Vec::new();
        let mut width = c.head_input();
        for (i, &w) in c.head.iter().chain(std::iter::once(&1)).enumerate() {
            head.push(Dense::conv(vb.pp(format!("conv{}", i + 1)), width, w)?);
            if i < c.head.len() {
                bns.push(BatchNorm::new(vb.pp(format!("bn{}", i + 1)), w)?);
            }
            width = w;
        }
        Ok(ContactNet {
            config: c.clone(),
            feat_o: PointNetEncoder::new(vb.pp("feat_o"), &c.object)?,
            feat_h: hand.map(|h| PointNetEncoder::new(vb.pp("feat_h"), h)).transpose()?,
            fuse,
            head,
            bns,
        })
    }

    /// The network stored in `checkpoint` (architecture and variant read from its tensors),
    /// on `device`, with the `VarMap` holding its weights.
    pub fn from_checkpoint(
        checkpoint: &Checkpoint,
        device: &Device,
    ) -> std::result::Result<(Self, VarMap), CheckpointError> {
        let config = ContactNetConfig::infer(&checkpoint.tensors).ok_or_else(|| CheckpointError::Mismatch {
            file: checkpoint.path.clone(),
            reason: "not a ContactNet checkpoint (no feat_o.* and conv1.. tensors)".into(),
        })?;
        grasptta_pointnet::checkpoint::build(checkpoint, device, |vb| ContactNet::new(vb, &config))
    }

    /// Its widths and variant.
    pub fn config(&self) -> &ContactNetConfig {
        &self.config
    }

    /// The contact map Ω^c ∈ (0, 1), [B, N], of `object` given `hand` vertices [B, 778, 3]
    /// (metres, the object's frame; not used by object-only). `train` selects BatchNorm's mode.
    pub fn forward_t(&self, object: &ObjectPoints, hand: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let fo = self
            .feat_o
            .forward_t(&object.input(self.config.object.channels)?, train)?;
        let branch = ObjectBranch {
            mixed: self.mixed_object_rows(&fo)?,
            local_share: None,
            fo,
        };
        self.head_pass(&branch, hand, train)
    }

    /// Evaluation-mode contact map of `object` for the hands `hand` (same batch and frame).
    pub fn contact_map(&self, object: &ObjectPoints, hand: &HandOutput) -> Result<ContactMap> {
        self.contact_map_with(&self.object_branch(object)?, &hand.vertices)
    }

    /// What the network computes from the object alone in evaluation mode (its encoder's
    /// features and their share of the first mixing layer): fixed while only the hand
    /// changes, as across the iterations of test-time adaptation.
    pub fn object_branch(&self, object: &ObjectPoints) -> Result<ObjectBranch> {
        let fo = self
            .feat_o
            .forward_t(&object.input(self.config.object.channels)?, false)?;
        let local_share = match self.config.variant {
            Variant::Paper | Variant::ObjectOnly => Some(self.local_share(&fo.local)?),
            Variant::GlobalOnly | Variant::Reference => None,
        };
        Ok(ObjectBranch {
            mixed: self.mixed_object_rows(&fo)?,
            local_share,
            fo,
        })
    }

    /// Evaluation-mode contact map from a cached [`ObjectBranch`] and hand vertices `hand`
    /// [B, 778, 3] (metres): the same values as [`ContactNet::contact_map`] on the branch's
    /// object.
    pub fn contact_map_with(&self, branch: &ObjectBranch, hand: &Tensor) -> Result<ContactMap> {
        ContactMap::new(self.head_pass(branch, Some(hand), false)?)
    }

    /// The reference variant's object rows mixed by `convfuse`'s object columns (W_o·L_o,
    /// [B, N, L]); `None` for the other variants.
    fn mixed_object_rows(&self, fo: &PointFeatures) -> Result<Option<Tensor>> {
        let Some((dense, _)) = &self.fuse else {
            return Ok(None);
        };
        let (_, n, _) = fo.local.dims3()?;
        if n != self.config.object_points {
            candle_core::bail!(
                "the reference ContactNet takes exactly {} object points, got {n}",
                self.config.object_points
            );
        }
        let wo = dense.weight().narrow(1, 0, n)?.contiguous()?;
        Ok(Some(mix_points(&wo, &fo.local)?))
    }

    /// Everything after the object encoder: the hand encoder, the fusion and the head → [B, N].
    fn head_pass(&self, branch: &ObjectBranch, hand: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let fo = &branch.fo;
        let (b, n, _) = fo.local.dims3()?;
        let fh = match (&self.feat_h, hand) {
            (Some(net), Some(h)) => Some(net.forward_t(h, train)?),
            (Some(_), None) => candle_core::bail!("this ContactNet ({}) needs the hand", self.config.variant.name()),
            (None, _) => None,
        };
        let summed = || -> Result<Tensor> {
            let fh = fh.as_ref().expect("hand features");
            &fh.global + &fo.global
        };
        let mut x = match (self.config.variant, &branch.local_share) {
            (Variant::Paper, Some(share)) if !train => self.first_layer_with(&summed()?, share)?,
            (Variant::ObjectOnly, Some(share)) if !train => self.first_layer_with(&fo.global, share)?,
            (Variant::Paper, _) => self.first_layer(&summed()?, Some(&fo.local), train)?,
            (Variant::ObjectOnly, _) => self.first_layer(&fo.global, Some(&fo.local), train)?,
            (Variant::GlobalOnly, _) => self.first_layer(&summed()?, None, train)?,
            (Variant::Reference, _) => {
                let fh = fh.as_ref().expect("hand features");
                let mixed = branch.mixed.as_ref().expect("reference branch has its mixed rows");
                let fused = self.fuse(&fo.global, mixed, &fh.global, &fh.local, train)?;
                self.head[0].forward_bn_relu(&fused, &self.bns[0], train)?
            }
        };
        for (dense, bn) in self.head[1..].iter().zip(&self.bns[1..]) {
            x = dense.forward_bn_relu(&x, bn, train)?;
        }
        let out = candle_nn::ops::sigmoid(&self.head[self.head.len() - 1].forward(&x)?)?.squeeze(2)?;
        // Global-only gives one value per object: the same for every point.
        out.broadcast_as((b, n))?.contiguous()
    }

    /// The head's first layer (with its BN and ReLU) on per-point features [global repeated ;
    /// local]: the global share g·W_gᵀ is computed once per object and added to every point.
    /// `global` [B, G], `local` [B, N, L] → [B, N, C]; without `local` → [B, 1, C].
    fn first_layer(&self, global: &Tensor, local: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let (dense, bn) = (&self.head[0], &self.bns[0]);
        // Training normalises z = [g ; L]·Wᵀ with its batch statistics (the bias left out:
        // BatchNorm removes it); evaluation folds BatchNorm into the weights.
        let (w, bias) = if train {
            (dense.weight().clone(), None)
        } else {
            let (w, b) = dense.folded(bn)?;
            (w, Some(b))
        };
        let g = global.dims()[1];
        let shared = global.matmul(&w.narrow(1, 0, g)?.contiguous()?.t()?)?.unsqueeze(1)?;
        let z = match (local, &bias) {
            (Some(l), _) => {
                let wl = w.narrow(1, g, l.dims()[2])?.contiguous()?;
                grasptta_pointnet::layers::linear_map(l, &wl, bias.as_ref())?.broadcast_add(&shared)?
            }
            (None, Some(b)) => shared.broadcast_add(b)?,
            (None, None) => shared,
        };
        if train {
            bn.train_shifted(&z, Some(dense.bias()), true)
        } else {
            z.relu()
        }
    }

    /// Evaluation mode: the local features' share of the head's first layer, L·W_lᵀ + b with
    /// BatchNorm folded in, [B, N, C]: it does not depend on the hand.
    fn local_share(&self, local: &Tensor) -> Result<Tensor> {
        let (w, b) = self.head[0].folded(&self.bns[0])?;
        let l = local.dims()[2];
        let wl = w.narrow(1, w.dims()[1] - l, l)?.contiguous()?;
        grasptta_pointnet::layers::linear_map(local, &wl, Some(&b))
    }

    /// Evaluation mode: the head's first layer from the global feature `global` [B, G] and a
    /// cached [`ContactNet::local_share`] → [B, N, C]; equal to [`ContactNet::first_layer`].
    fn first_layer_with(&self, global: &Tensor, share: &Tensor) -> Result<Tensor> {
        let (w, _) = self.head[0].folded(&self.bns[0])?;
        let g = global.dims()[1];
        let shared = global.matmul(&w.narrow(1, 0, g)?.contiguous()?.t()?)?.unsqueeze(1)?;
        share.broadcast_add(&shared)?.relu()
    }

    /// The reference fusion: rows [global ; local] of the N object points and the hand's
    /// points, mixed across the points axis by `convfuse` (W [N, N + V]), `bnfuse`, ReLU →
    /// [B, N, G + L]. The repeated global features make W's product with them rank one:
    /// (W_o·1) g_oᵀ + (W_h·1) g_hᵀ; the object's local rows come already mixed (W_o·L_o,
    /// `mixed_o`), since they do not depend on the hand.
    fn fuse(&self, go: &Tensor, mixed_o: &Tensor, gh: &Tensor, lh: &Tensor, train: bool) -> Result<Tensor> {
        let (dense, bn) = self.fuse.as_ref().expect("reference variant has convfuse");
        let (b, n, l) = mixed_o.dims3()?;
        let v = lh.dims()[1];
        if n != self.config.object_points || v != self.config.hand_points {
            candle_core::bail!(
                "the reference ContactNet takes exactly {} object and {} hand points, got {n} and {v}",
                self.config.object_points,
                self.config.hand_points
            );
        }
        let w = dense.weight();
        let (wo, wh) = (w.narrow(1, 0, n)?.contiguous()?, w.narrow(1, n, v)?.contiguous()?);
        let g = go.dims()[1];
        // No bias: it is applied with bnfuse below.
        let local = (mixed_o + mix_points(&wh, lh)?)?;
        let (uo, uh) = (wo.sum(1)?, wh.sum(1)?);
        if go.device().is_cpu() && go.dtype() == candle_core::DType::F32 {
            // One operation over the [B, N, G + L] rows with bnfuse and the ReLU
            // (grasptta_pointnet::fused::FuseRows).
            let op = grasptta_pointnet::fused::FuseRows::new(train, bn.eps());
            let stats = op.stats();
            let globals = Tensor::stack(&[go, gh], 1)?.contiguous()?;
            let coef = Tensor::cat(
                &[&Tensor::stack(&[&uo, &uh], 0)?, &bn.coefficients(dense.bias(), train)?],
                0,
            )?;
            let y = globals.apply_op3(&local.contiguous()?, &coef, op)?;
            if train {
                bn.record_batch(stats, dense.bias(), b * (g + l))?;
            }
            return Ok(y);
        }
        let col = |u: &Tensor| u.reshape((1, n, 1));
        let global = col(&uo)?
            .broadcast_mul(&go.reshape((b, 1, g))?)?
            .broadcast_add(&col(&uh)?.broadcast_mul(&gh.reshape((b, 1, g))?)?)?;
        let z = Tensor::cat(&[&global, &local], 2)?;
        if train {
            bn.train_axis1(&z.broadcast_add(&col(dense.bias())?)?)?.relu()
        } else {
            let p = bn.coefficients(dense.bias(), false)?;
            z.broadcast_mul(&col(&p.get(0)?)?)?
                .broadcast_add(&col(&p.get(1)?)?)?
                .relu()
        }
    }
}

/// What ContactNet computes from the object alone ([`ContactNet::object_branch`]).
#[derive(Debug, Clone)]
pub struct ObjectBranch {
    /// The object encoder's features (global [B, G], local [B, N, L]).
    fo: PointFeatures,
    /// Reference variant: the local rows mixed by `convfuse`'s object columns, [B, N, L].
    mixed: Option<Tensor>,
    /// Paper and object-only variants: the local features' share of the first head layer.
    local_share: Option<Tensor>,
}

/// Rows `x` [B, P, L] mixed across the points axis by `w` [N, P] → [B, N, L]: points first,
/// so that one product covers the whole batch ([N, P]·[P, B·L]).
fn mix_points(w: &Tensor, x: &Tensor) -> Result<Tensor> {
    let (b, p, l) = x.dims3()?;
    let n = w.dims()[0];
    w.matmul(&x.permute((1, 0, 2))?.contiguous()?.reshape((p, b * l))?)?
        .reshape((n, b, l))?
        .permute((1, 0, 2))
}

/// The ContactNet loss: the squared error to the ground-truth map, mean over points and
/// batch; `pred`, `gt` [B, N].
pub fn contact_loss(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    (pred - gt)?.sqr()?.mean_all()
}

/// MANO parameter vectors [B, 61] (reference layout: β 0..10, global rotation 10..13, 45 PCA
/// pose coefficients 13..58, translation 58..61) with Gaussian noise of standard deviation
/// `sigma` added to the pose coefficients only, drawn from `seed`: the hands a ContactNet for
/// TTA-noise is trained on (the target map stays the ground truth's).
pub fn noisy_pose(params: &Tensor, sigma: f64, seed: u64) -> Result<Tensor> {
    use grasptta_mano::reference_layout as l;
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let (b, width) = params.dims2()?;
    if width != l::LEN {
        candle_core::bail!("MANO parameter vectors have 61 values, got {width}");
    }
    let normal = rand_distr::Normal::new(0.0f32, sigma as f32)
        .map_err(|e| candle_core::Error::Msg(format!("pose noise σ = {sigma}: {e}")))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut noise = vec![0f32; b * l::LEN];
    for row in noise.chunks_mut(l::LEN) {
        for x in &mut row[l::HAND_POSE] {
            *x = normal.sample(&mut rng);
        }
    }
    let noise = Tensor::from_vec(noise, (b, l::LEN), params.device())?.to_dtype(params.dtype())?;
    params + noise
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn pose_noise_has_the_given_spread_on_the_pose_coefficients_only() {
        let b = 400;
        let params = Tensor::rand(-1f32, 1.0, (b, 61), &Device::Cpu).unwrap();
        let noisy = noisy_pose(&params, 0.3, 7).unwrap();
        let d: Vec<Vec<f32>> = (&noisy - &params).unwrap().to_vec2().unwrap();
        let pose: Vec<f64> = d.iter().flat_map(|r| r[13..58].iter().map(|&v| v as f64)).collect();
        let n = pose.len() as f64;
        let mean = pose.iter().sum::<f64>() / n;
        let std = (pose.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt();
        // 18 000 draws: the standard error of the mean is 0.3/√18000 ≈ 0.0022.
        assert!(mean.abs() < 0.01 && (std - 0.3).abs() < 0.01, "mean {mean}, std {std}");
        assert!(d.iter().all(|r| r[..13].iter().chain(&r[58..]).all(|&v| v == 0.0)));
        let again = noisy_pose(&params, 0.3, 7).unwrap();
        assert_eq!(again.to_vec2::<f32>().unwrap(), noisy.to_vec2::<f32>().unwrap());
        let other = noisy_pose(&params, 0.3, 8).unwrap();
        assert_ne!(other.to_vec2::<f32>().unwrap(), noisy.to_vec2::<f32>().unwrap());
        assert!(noisy_pose(&params.narrow(1, 0, 60).unwrap(), 0.3, 7).is_err());
    }

    #[test]
    fn contact_loss_is_the_mean_squared_error_with_its_closed_form_gradient() {
        let dev = Device::Cpu;
        let pred: Vec<f64> = (0..8).map(|i| (i as f64 * 0.37).sin().abs()).collect();
        let gt: Vec<f64> = (0..8).map(|i| (i as f64 * 0.91).cos().abs()).collect();
        let t = |v: &[f64]| Tensor::from_vec(v.to_vec(), (2, 4), &dev).unwrap();
        let direct: f64 = pred.iter().zip(&gt).map(|(p, g)| (p - g) * (p - g)).sum::<f64>() / 8.0;
        let var = Var::from_tensor(&t(&pred)).unwrap();
        let loss = contact_loss(var.as_tensor(), &t(&gt)).unwrap();
        assert!((loss.to_scalar::<f64>().unwrap() - direct).abs() < 1e-15);
        let g: Vec<f64> = loss
            .backward()
            .unwrap()
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // The closed form: d/dp_i of Σ(p − g)²/8 is (p_i − g_i)/4.
        for i in 0..8 {
            let want = (pred[i] - gt[i]) / 4.0;
            assert!((want - g[i]).abs() < 1e-15, "{i}: {} vs {want}", g[i]);
        }
    }

    #[test]
    fn variants_read_back_from_their_names() {
        for v in [
            Variant::Paper,
            Variant::Reference,
            Variant::ObjectOnly,
            Variant::GlobalOnly,
        ] {
            assert_eq!(Variant::parse(v.name()), Some(v));
        }
        assert_eq!(Variant::parse("hybrid"), None);
    }
}

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
