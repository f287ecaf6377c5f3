//! The GraspCVAE network with the reference's key names (`obj_encoder.*`, `hand_encoder.*`,
//! `cvae.encoder.MLP.L{i}`, `cvae.encoder.linear_means`, `cvae.encoder.linear_log_var`,
//! `cvae.decoder.MLP.L{i}`).

use std::collections::HashMap;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_mano::rodrigues::six_d_to_matrix;
use grasptta_mano::{ManoParams, PoseSpace};
use grasptta_pointnet::{Checkpoint, CheckpointError, Dense, ObjectPoints, PointNetConfig, PointNetEncoder};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Widths of a GraspCVAE.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CvaeConfig {
    /// The object encoder (4 channels: xyz and the bounding-box diagonal).
    pub object: PointNetConfig,
    /// The hand encoder: 3 channels (the 778 hand vertices, as the reference) or 6 (each vertex
    /// with its rest position, [`VERTEX_TEMPLATE`]: which vertex it is, which an unordered
    /// point set otherwise hides and the hand's rotation depends on).
    pub hand: PointNetConfig,
    /// Hidden widths of the encoder MLP after its input concat(F_h, F_o) (reference 1024, 512, 256).
    pub encoder: Vec<usize>,
    /// Latent size (reference 64).
    pub latent: usize,
    /// Hidden widths of the decoder MLP after its input concat(z, F_o) (reference 1024, 256).
    pub decoder: Vec<usize>,
    /// Output size: 61 for the reference's MANO vector (axis-angle global rotation), 64 for
    /// [`six_d_layout`] (the continuous 6-D rotation).
    pub params: usize,
}

/// Vertices of the MANO hand.
const HAND_VERTICES: usize = 778;

/// Name of the [V, 3] rest positions (metres, the hand model's template) that a 6-channel
/// hand encoder reads beside each posed vertex. Stored with the weights, not trained.
pub const VERTEX_TEMPLATE: &str = "hand_encoder.vertex_template";

/// The weights' tensor of posterior codes, [N, latent]: the posterior means of the training
/// grasps ([`LatentCodes`]). Not a variable of the network: training leaves it alone and
/// `grasptta codes` writes it.
pub const LATENT_CODES: &str = "grasptta.latent_codes";

/// The weights' tensor of the object feature F_o each code was encoded with, [N, F]
/// ([`LatentCodes`]).
pub const LATENT_CODE_FEATURES: &str = "grasptta.latent_code_features";

/// Posterior codes a GraspCVAE's weights carry: the latents of the grasps it was trained on,
/// with the object feature each was encoded with, to draw latents the decoder learnt from for
/// objects that look alike to it (docs/experiments/generator.md "Latents from the training grasps' codes").
#[derive(Debug, Clone)]
pub struct LatentCodes {
    /// Posterior means μ, [N, latent] f32.
    pub codes: Tensor,
    /// The object feature F_o of each code's grasp ([`GraspCvae::object_feature`], evaluation
    /// mode, the object in the frame the grasp was trained in), [N, F] f32.
    pub features: Tensor,
}

/// How many codes, those whose objects' features are nearest, [`LatentCodes::draw_nearest`]
/// draws among.
pub const CODE_NEIGHBOURS: usize = 100;

impl LatentCodes {
    /// One code for each row of `f_o` [K, F] (object features, as the grasps to be decoded see
    /// their objects), drawn uniformly from `rng` among the [`CODE_NEIGHBOURS`] codes whose
    /// features are nearest that row's (squared distance; ties in index order), as [K, latent]
    /// in `f_o`'s dtype and device. `f_o` is read without its gradient.
    pub fn draw_nearest(&self, f_o: &Tensor, rng: &mut impl rand::Rng) -> Result<Tensor> {
        let (k, dtype, dev) = (f_o.dim(0)?, f_o.dtype(), f_o.device().clone());
        // Squared distances [K, N] = |f|² + |c|² − 2 f·c.
        let f = f_o.detach().to_dtype(DType::F32)?.to_device(self.features.device())?;
        let c = &self.features;
        let distance: Vec<Vec<f32>> = f
            .sqr()?
            .sum_keepdim(1)?
            .broadcast_add(&c.sqr()?.sum_keepdim(1)?.t()?)?
            .sub(&(f.matmul(&c.t()?)? * 2.0)?)?
            .to_vec2()?;
        let rows: Vec<u32> = distance
            .iter()
            .map(|d| {
                let mut nearest: Vec<u32> = (0..d.len() as u32).collect();
                nearest.sort_by(|&a, &b| d[a as usize].total_cmp(&d[b as usize]));
                nearest.truncate(CODE_NEIGHBOURS);
                nearest[rng.random_range(0..nearest.len())]
            })
            .collect();
        let rows = Tensor::from_vec(rows, k, self.codes.device())?;
        self.codes.index_select(&rows, 0)?.to_device(&dev)?.to_dtype(dtype)
    }
}

/// How the decoder's output gives the hand's global rotation, read from its width.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RotationOutput {
    /// Axis-angle, in the reference's 61-D layout (`grasptta_mano::reference_layout`).
    AxisAngle,
    /// The 6-D representation (Zhou et al., CVPR 2019), in the 64-D [`six_d_layout`]. Axis-angle
    /// jumps where the angle passes π, and MSE on it averages the two sides; the shipped
    /// axis-angle weights' validation rotation error is 101° for grasps with angles above 3 rad
    /// against 24–30° below 2.5 (docs/training.md).
    SixD,
}

/// The 64-D decoder output of a [`RotationOutput::SixD`] network: β, the rotation's 6-D form
/// (added to the identity's, so that a zero output is no rotation), the 45 PCA pose
/// coefficients (flat hand mean) and the translation (metres).
pub mod six_d_layout {
    use std::ops::Range;
    /// Shape coefficients β.
    pub const BETAS: Range<usize> = 0..10;
    /// The global rotation's 6-D form, minus the identity's (1, 0, 0, 0, 1, 0).
    pub const ROTATION: Range<usize> = 10..16;
    /// 45 PCA pose coefficients.
    pub const HAND_POSE: Range<usize> = 16..61;
    /// Translation, metres.
    pub const TRANSL: Range<usize> = 61..64;
    /// Length of the vector.
    pub const LEN: usize = 64;
}

impl CvaeConfig {
    /// The rotation output its width implies; `None` for a width that is neither layout's.
    pub fn rotation(&self) -> Option<RotationOutput> {
        match self.params {
            grasptta_mano::reference_layout::LEN => Some(RotationOutput::AxisAngle),
            six_d_layout::LEN => Some(RotationOutput::SixD),
            _ => None,
        }
    }

    /// The paper's widths (the released checkpoint's).
    pub fn reference() -> Self {
        CvaeConfig {
            object: PointNetConfig::reference(4),
            hand: PointNetConfig::reference(3),
            encoder: vec![1024, 512, 256],
            latent: 64,
            decoder: vec![1024, 256],
            params: 61,
        }
    }

    /// The `default` preset: narrower, sized to train on two CPU cores in about an hour
    /// (docs/training.md gives the measurements behind it).
    pub fn default_preset() -> Self {
        let pointnet = PointNetConfig::default_preset;
        CvaeConfig {
            object: pointnet(4),
            hand: pointnet(3),
            encoder: vec![512, 256],
            latent: 32,
            decoder: vec![512, 256],
            params: 61,
        }
    }

    /// Reads the architecture from a state dict's tensor shapes; `None` if it is not a GraspCVAE.
    pub fn infer(tensors: &HashMap<String, Tensor>) -> Option<Self> {
        let out = |name: String| tensors.get(&name).map(|t| t.dims()[0]);
        let layers =
            |prefix: &str| -> Vec<usize> { (0..).map_while(|i| out(format!("{prefix}.MLP.L{i}.weight"))).collect() };
        let encoder = layers("cvae.encoder");
        let mut decoder = layers("cvae.decoder");
        let latent = out("cvae.encoder.linear_means.weight".into())?;
        let params = decoder.pop()?;
        if encoder.is_empty() {
            return None;
        }
        Some(CvaeConfig {
            object: PointNetConfig::infer(tensors, "obj_encoder.")?,
            hand: PointNetConfig::infer(tensors, "hand_encoder.")?,
            encoder,
            latent,
            decoder,
            params,
        })
    }
}

/// What a training forward pass returns.
#[derive(Debug, Clone)]
pub struct CvaeOutput {
    /// Decoder outputs, [B, params] (their hands: [`GraspCvae::hand_params`]).
    pub params: Tensor,
    /// Posterior mean, [B, latent].
    pub mu: Tensor,
    /// Posterior log-variance, [B, latent].
    pub log_var: Tensor,
    /// F_o, [B, global]: the object feature the decoder was given (reused to decode other
    /// latents of the same objects).
    pub object_feature: Tensor,
}

/// The GraspCVAE.
#[derive(Debug, Clone)]
pub struct GraspCvae {
    config: CvaeConfig,
    obj_encoder: PointNetEncoder,
    hand_encoder: PointNetEncoder,
    encoder: Vec<Dense>,
    linear_means: Dense,
    linear_log_var: Dense,
    decoder: Vec<Dense>,
    /// [V, 3] rest positions for a 6-channel hand encoder ([`VERTEX_TEMPLATE`]).
    vertex_template: Option<Tensor>,
    /// The posterior codes the weights carry.
    latent_codes: Option<LatentCodes>,
}

/// An MLP's dense layers `{prefix}.L{i}` from `input` through `widths`.
fn mlp(vb: &VarBuilder, input: usize, widths: &[usize]) -> Result<Vec<Dense>> {
    let mut layers = Vec::with_capacity(widths.len());
    let mut width = input;
    for (i, &w) in widths.iter().enumerate() {
        layers.push(Dense::linear(vb.pp(format!("L{i}")), width, w)?);
        width = w;
    }
    Ok(layers)
}

impl GraspCvae {
    /// Builds the network under `vb` (empty prefix: the reference's key names).
    pub fn new(vb: VarBuilder, config: &CvaeConfig) -> Result<Self> {
        if config.object.channels != 4 || !matches!(config.hand.channels, 3 | 6) {
            candle_core::bail!("GraspCVAE needs a 4-channel object encoder and a 3- or 6-channel hand encoder");
        }
        if config.rotation().is_none() {
            candle_core::bail!(
                "GraspCVAE outputs 61 (axis-angle) or 64 (6-D rotation) parameters, not {}",
                config.params
            );
        }
        let fo = config.object.global();
        let fh = config.hand.global();
        let last = *config.encoder.last().unwrap_or(&(fo + fh));
        let mut dec_widths = config.decoder.clone();
        dec_widths.push(config.params);
        Ok(GraspCvae {
            config: config.clone(),
            obj_encoder: PointNetEncoder::new(vb.pp("obj_encoder"), &config.object)?,
            hand_encoder: PointNetEncoder::new(vb.pp("hand_encoder"), &config.hand)?,
            encoder: mlp(&vb.pp("cvae.encoder.MLP"), fh + fo, &config.encoder)?,
            linear_means: Dense::linear(vb.pp("cvae.encoder.linear_means"), last, config.latent)?,
            linear_log_var: Dense::linear(vb.pp("cvae.encoder.linear_log_var"), last, config.latent)?,
            decoder: mlp(&vb.pp("cvae.decoder.MLP"), config.latent + fo, &dec_widths)?,
            vertex_template: (config.hand.channels == 6)
                .then(|| vb.get((HAND_VERTICES, 3), VERTEX_TEMPLATE))
                .transpose()?,
            latent_codes: None,
        })
    }

    /// The network stored in `checkpoint` (architecture read from its tensors), on `device`,
    /// with the `VarMap` holding its weights, and the posterior codes the checkpoint may carry
    /// ([`LATENT_CODES`], [`LATENT_CODE_FEATURES`]), which are not variables.
    pub fn from_checkpoint(
        checkpoint: &Checkpoint,
        device: &Device,
    ) -> std::result::Result<(Self, VarMap), CheckpointError> {
        let config = CvaeConfig::infer(&checkpoint.tensors).ok_or_else(|| CheckpointError::Mismatch {
            file: checkpoint.path.clone(),
            reason: "not a GraspCVAE checkpoint (no obj_encoder.*, hand_encoder.* and cvae.* tensors)".into(),
        })?;
        let mut network = checkpoint.clone();
        let codes = network.tensors.remove(LATENT_CODES);
        let features = network.tensors.remove(LATENT_CODE_FEATURES);
        let (net, vars) = grasptta_pointnet::checkpoint::build(&network, device, |vb| GraspCvae::new(vb, &config))?;
        let mismatch = |reason: String| CheckpointError::Mismatch {
            file: checkpoint.path.clone(),
            reason,
        };
        let net = match (codes, features) {
            (None, None) => net,
            (Some(codes), Some(features)) => net
                .with_latent_codes(LatentCodes {
                    codes: codes.to_device(device)?,
                    features: features.to_device(device)?,
                })
                .map_err(|e| mismatch(e.to_string()))?,
            _ => {
                return Err(mismatch(format!(
                    "{LATENT_CODES} and {LATENT_CODE_FEATURES} come together (write them with `grasptta codes`)"
                )))
            }
        };
        Ok((net, vars))
    }

    /// The same network carrying `codes` (as f32, on their device: the network's). Fails
    /// unless they are N ≥ 1 finite codes of the latent's width with N finite object features
    /// of the object encoder's width.
    pub fn with_latent_codes(mut self, codes: LatentCodes) -> Result<Self> {
        let (latent, feature) = (self.config.latent, self.config.object.global());
        let n = codes.codes.dim(0)?;
        if n == 0 || codes.codes.dims() != [n, latent] || codes.features.dims() != [n, feature] {
            candle_core::bail!(
                "posterior codes must be [N ≥ 1, {latent}] with object features [N, {feature}], got {:?} and {:?}",
                codes.codes.dims(),
                codes.features.dims()
            );
        }
        let codes = LatentCodes {
            codes: codes.codes.to_dtype(DType::F32)?,
            features: codes.features.to_dtype(DType::F32)?,
        };
        let values = |t: &Tensor| -> Result<Vec<f32>> { t.flatten_all()?.to_vec1::<f32>() };
        if !values(&codes.codes)?.iter().all(|x| x.is_finite()) {
            candle_core::bail!("posterior codes must be finite");
        }
        if !values(&codes.features)?.iter().all(|x| x.is_finite()) {
            candle_core::bail!("the codes' object features must be finite");
        }
        self.latent_codes = Some(codes);
        Ok(self)
    }

    /// The posterior codes the weights carry: the posterior means of the grasps it was trained
    /// on (`grasptta codes`), None for weights without them. Drawing latents among them instead
    /// of from N(0, I) gives the decoder the latents it learnt from: the training grasps' codes
    /// spread over a thin, curved part of the latent space that N(0, I) mostly misses
    /// (docs/experiments/generator.md "Latents from the training grasps' codes").
    pub fn latent_codes(&self) -> Option<&LatentCodes> {
        self.latent_codes.as_ref()
    }

    /// Sets the rest positions a 6-channel hand encoder reads (`template` [V, 3], metres: the
    /// hand model's `v_template`) in `varmap`, the network's variables. A new network must be
    /// given them before training; trained weights carry them.
    pub fn set_vertex_template(varmap: &VarMap, template: &Tensor) -> Result<()> {
        let data = varmap.data().lock().expect("VarMap lock");
        match data.get(VERTEX_TEMPLATE) {
            Some(var) => var.set(&template.to_dtype(var.dtype())?),
            None => candle_core::bail!("this GraspCVAE's hand encoder reads no vertex template"),
        }
    }

    /// Its widths.
    pub fn config(&self) -> &CvaeConfig {
        &self.config
    }

    /// F_o, [B, global]: the object feature of `object` (xyz and the scale channel).
    pub fn object_feature(&self, object: &ObjectPoints, train: bool) -> Result<Tensor> {
        Ok(self.obj_encoder.forward_t(&object.input(4)?, train)?.global)
    }

    /// The decoder's variables with their names (`cvae.decoder.MLP.L{i}.{weight,bias}`): what
    /// test-time adaptation updates.
    pub fn decoder_vars(varmap: &VarMap) -> Vec<(String, candle_core::Var)> {
        let data = varmap.data().lock().expect("VarMap lock");
        let mut vars: Vec<(String, candle_core::Var)> = data
            .iter()
            .filter(|(name, _)| name.starts_with("cvae.decoder."))
            .map(|(name, var)| (name.clone(), var.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    /// Posterior (μ, logσ²), [B, latent] each, of hand vertices `hand` [B, 778, 3] (metres,
    /// object frame) given the object feature `f_o` [B, global].
    pub fn encode(&self, hand: &Tensor, f_o: &Tensor, train: bool) -> Result<(Tensor, Tensor)> {
        let f_h = match &self.vertex_template {
            Some(template) => {
                let b = hand.dims()[0];
                let template = template.unsqueeze(0)?.broadcast_as((b, HAND_VERTICES, 3))?;
                self.hand_encoder
                    .forward_t(&Tensor::cat(&[hand, &template], 2)?, train)?
                    .global
            }
            None => self.hand_encoder.forward_t(hand, train)?.global,
        };
        // Every encoder layer is followed by a ReLU.
        let mut x = Tensor::cat(&[&f_h, f_o], 1)?;
        for layer in &self.encoder {
            x = layer.forward(&x)?.relu()?;
        }
        Ok((self.linear_means.forward(&x)?, self.linear_log_var.forward(&x)?))
    }

    /// The MANO parameters of decoder outputs `v` [B, params] (PCA-45, flat hand mean): for a
    /// 6-D network the rotation comes as a matrix, differentiably.
    pub fn hand_params(&self, v: &Tensor) -> Result<ManoParams> {
        let params = match self.config.rotation() {
            Some(RotationOutput::SixD) => {
                use six_d_layout as l;
                let part = |r: std::ops::Range<usize>| v.narrow(1, r.start, r.len());
                let identity = Tensor::new(&[[1f32, 0., 0., 0., 1., 0.]], v.device())?.to_dtype(v.dtype())?;
                let rotation = six_d_to_matrix(&part(l::ROTATION)?.broadcast_add(&identity)?)?;
                ManoParams::new(
                    part(l::BETAS)?,
                    rotation,
                    part(l::HAND_POSE)?,
                    part(l::TRANSL)?,
                    PoseSpace::Pca(45),
                )
            }
            _ => ManoParams::from_reference_vector(v),
        };
        params.map_err(candle_core::Error::wrap)
    }

    /// Decoder outputs [B, params] from latents `z` [B, latent] and the object feature `f_o`
    /// (their hands: [`GraspCvae::hand_params`]): ReLU between the layers, none after the last.
    pub fn decode(&self, z: &Tensor, f_o: &Tensor) -> Result<Tensor> {
        let mut x = Tensor::cat(&[z, f_o], 1)?;
        let last = self.decoder.len() - 1;
        for (i, layer) in self.decoder.iter().enumerate() {
            x = layer.forward(&x)?;
            if i < last {
                x = x.relu()?;
            }
        }
        Ok(x)
    }

    /// Training pass (hand reconstruction): encode, reparameterise z = μ + exp(½·logσ²)·ε with
    /// the given noise `eps` [B, latent], decode. `train` selects BatchNorm's mode.
    pub fn forward_t(&self, object: &ObjectPoints, hand: &Tensor, eps: &Tensor, train: bool) -> Result<CvaeOutput> {
        let f_o = self.object_feature(object, train)?;
        let (mu, log_var) = self.encode(hand, &f_o, train)?;
        let z = (&mu + (log_var.affine(0.5, 0.0)?.exp()? * eps)?)?;
        Ok(CvaeOutput {
            params: self.decode(&z, &f_o)?,
            mu,
            log_var,
            object_feature: f_o,
        })
    }

    /// Test-time generation (evaluation mode): MANO parameters (reference layout, PCA-45) of
    /// `object` for latents `z` [B, latent] (see [`prior_latents`]).
    pub fn sample(&self, object: &ObjectPoints, z: &Tensor) -> Result<ManoParams> {
        let f_o = self.object_feature(object, false)?;
        self.hand_params(&self.decode(z, &f_o)?)
    }
}

/// Rewrites the state dict of an axis-angle GraspCVAE (`tensors`, as read from its weights)
/// into a 6-D one's: every layer is kept, and the decoder's output rows move from the 61-D
/// layout to [`six_d_layout`] (β, pose and translation unchanged; the six rotation rows zero,
/// i.e. the identity rotation, to be learnt by the run that starts from it). Starts a 6-D
/// network from trained axis-angle weights without learning the object and hand features anew.
pub fn axis_angle_to_six_d(tensors: &mut HashMap<String, Tensor>) -> Result<()> {
    use grasptta_mano::reference_layout as l;
    let config =
        CvaeConfig::infer(tensors).ok_or_else(|| candle_core::Error::Msg("not a GraspCVAE state dict".into()))?;
    if config.rotation() != Some(RotationOutput::AxisAngle) {
        candle_core::bail!(
            "the state dict's decoder has {} outputs, not the axis-angle 61",
            config.params
        );
    }
    let last = config.decoder.len();
    for suffix in ["weight", "bias"] {
        let name = format!("cvae.decoder.MLP.L{last}.{suffix}");
        let t = &tensors[&name];
        let rows = |r: std::ops::Range<usize>| t.narrow(0, r.start, r.len());
        let rotation = rows(l::GLOBAL_ORIENT)?;
        let zeros = Tensor::cat(&[&rotation.zeros_like()?, &rotation.zeros_like()?], 0)?;
        let moved = Tensor::cat(&[&rows(l::BETAS)?, &zeros, &rows(l::HAND_POSE)?, &rows(l::TRANSL)?], 0)?;
        tensors.insert(name, moved);
    }
    Ok(())
}

/// `b` latents of size `latent` drawn from N(0, I) with `seed`: [b, latent] f32. The same seed
/// gives the same latents on every machine.
pub fn prior_latents(b: usize, latent: usize, seed: u64, device: &Device) -> Result<Tensor> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f32> = (0..b * latent).map(|_| StandardNormal.sample(&mut rng)).collect();
    Tensor::from_vec(v, (b, latent), device)?.to_dtype(DType::F32)
}
