//! The bundled default weights (`data/weights/`, trained with `--preset default`;
//! docs/training.md) and grasps decoded from them.

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor};
use grasptta_geometry::sampling::sample_surface;
use grasptta_geometry::Mesh;
use grasptta_grasp_cvae::{prior_latents, GraspCvae};
use grasptta_mano::{ManoLayer, ManoParams};
use grasptta_pointnet::{with_scale_channel, Checkpoint};

const DEFAULT_CVAE: &[u8] = include_bytes!("../../../data/weights/cvae.safetensors");

/// The default GraspCVAE (for the default hand).
pub fn default_cvae(dev: &Device) -> Result<GraspCvae> {
    let ckpt = Checkpoint::from_safetensors_bytes(DEFAULT_CVAE, "data/weights/cvae.safetensors")?;
    Ok(GraspCvae::from_checkpoint(&ckpt, dev)
        .context("the bundled GraspCVAE weights do not load")?
        .0)
}

/// `k` grasps of `object` (metres, its own frame) decoded from the prior with `seed`: the hand
/// meshes and their 61-D parameters. The object is sampled with N = `points` surface points and
/// its bounding-box diagonal as the scale channel, as in training.
pub fn prior_grasps(
    net: &GraspCvae,
    layer: &ManoLayer,
    object: &Mesh,
    points: usize,
    k: usize,
    seed: u64,
) -> Result<Vec<(Mesh, Vec<f32>)>> {
    let dev = Device::Cpu;
    let sample: Vec<f32> = sample_surface(object, points, seed)
        .points
        .into_iter()
        .flatten()
        .collect();
    let cloud = Tensor::from_vec(sample, (1, points, 3), &dev)?.repeat((k, 1, 1))?;
    let scale = Tensor::full(grasptta_dataset::shards::object_scale(object), k, &dev)?;
    let z = prior_latents(k, net.config().latent, seed, &dev)?;
    let params = net
        .sample(&with_scale_channel(&cloud, &scale)?, &z)?
        .to_dtype(DType::F32)?;
    let hands = layer.forward(&ManoParams::from_reference_vector(&params)?)?;
    let rows: Vec<Vec<f32>> = params.to_vec2()?;
    Ok(hands.to_meshes(layer.faces())?.into_iter().zip(rows).collect())
}
