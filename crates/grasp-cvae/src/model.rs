//! The GraspCVAE network with the reference's key names (`obj_encoder.*`, `hand_encoder.*`,
//! `cvae.encoder.MLP.L{i}`, `cvae.encoder.linear_means`, `cvae.encoder.linear_log_var`,
//! `cvae.decoder.MLP.L{i}`).

use std::collections::HashMap;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_mano::ManoParams;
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
    /// The hand encoder (3 channels, the 778 hand vertices).
    pub hand: PointNetConfig,
    /// Hidden widths of the encoder MLP after its input concat(F_h, F_o) (reference 1024, 512, 256).
    pub encoder: Vec<usize>,
    /// Latent size (reference 64).
    pub latent: usize,
    /// Hidden widths of the decoder MLP after its input concat(z, F_o) (reference 1024, 256).
    pub decoder: Vec<usize>,
    /// Output size: the 61-D MANO vector.
    pub params: usize,
}

impl CvaeConfig {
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
    /// Decoded MANO parameters, [B, 61] (reference layout).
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
        if config.object.channels != 4 || config.hand.channels != 3 {
            candle_core::bail!("GraspCVAE needs a 4-channel object encoder and a 3-channel hand encoder");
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
        })
    }

    /// The network stored in `checkpoint` (architecture read from its tensors), on `device`,
    /// with the `VarMap` holding its weights.
    pub fn from_checkpoint(
        checkpoint: &Checkpoint,
        device: &Device,
    ) -> std::result::Result<(Self, VarMap), CheckpointError> {
        let config = CvaeConfig::infer(&checkpoint.tensors).ok_or_else(|| CheckpointError::Mismatch {
            file: checkpoint.path.clone(),
            reason: "not a GraspCVAE checkpoint (no obj_encoder.*, hand_encoder.* and cvae.* tensors)".into(),
        })?;
        grasptta_pointnet::checkpoint::build(checkpoint, device, |vb| GraspCvae::new(vb, &config))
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
        let f_h = self.hand_encoder.forward_t(hand, train)?.global;
        // Every encoder layer is followed by a ReLU.
        let mut x = Tensor::cat(&[&f_h, f_o], 1)?;
        for layer in &self.encoder {
            x = layer.forward(&x)?.relu()?;
        }
        Ok((self.linear_means.forward(&x)?, self.linear_log_var.forward(&x)?))
    }

    /// MANO parameters [B, 61] from latents `z` [B, latent] and the object feature `f_o`:
    /// ReLU between the layers, none after the last.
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
        ManoParams::from_reference_vector(&self.decode(z, &f_o)?).map_err(candle_core::Error::wrap)
    }
}

/// `b` latents of size `latent` drawn from N(0, I) with `seed`: [b, latent] f32. The same seed
/// gives the same latents on every machine.
pub fn prior_latents(b: usize, latent: usize, seed: u64, device: &Device) -> Result<Tensor> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f32> = (0..b * latent).map(|_| StandardNormal.sample(&mut rng)).collect();
    Tensor::from_vec(v, (b, latent), device)?.to_dtype(DType::F32)
}
