//! The bundled default weights (`data/weights/`, trained with `--preset default`;
//! docs/training.md), and checkpoints given on the command line.

use std::path::Path;

use anyhow::{Context, Result};
use candle_core::Device;
use candle_nn::VarMap;
use grasptta_contactnet::ContactNet;
use grasptta_grasp_cvae::GraspCvae;
use grasptta_pointnet::Checkpoint;

const DEFAULT_CVAE: &[u8] = include_bytes!("../../../data/weights/cvae.safetensors");
const DEFAULT_CONTACTNET: &[u8] = include_bytes!("../../../data/weights/contactnet.safetensors");
const DEFAULT_CONTACTNET_NOISE: &[u8] = include_bytes!("../../../data/weights/contactnet_noise.safetensors");

/// Which bundled ContactNet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BundledContactNet {
    /// Trained on ground-truth hands (`data/weights/contactnet.*`).
    Plain,
    /// Trained on hands with noisy poses, for TTA-noise (`data/weights/contactnet_noise.*`).
    Noise,
}

fn checkpoint(path: Option<&Path>, bundled: &'static [u8], name: &str) -> Result<Checkpoint> {
    Ok(match path {
        Some(p) => Checkpoint::read(p)?,
        None => Checkpoint::from_safetensors_bytes(bundled, name)?,
    })
}

/// The GraspCVAE at `path` (our safetensors or the reference's `.pth`), or the bundled one,
/// with its variables.
pub fn cvae(path: Option<&Path>, dev: &Device) -> Result<(GraspCvae, VarMap)> {
    let ckpt = checkpoint(path, DEFAULT_CVAE, "data/weights/cvae.safetensors")?;
    GraspCvae::from_checkpoint(&ckpt, dev).with_context(|| format!("GraspCVAE weights '{}'", ckpt.path.display()))
}

/// The ContactNet at `path`, or the bundled one `bundled`.
pub fn contactnet(path: Option<&Path>, bundled: BundledContactNet, dev: &Device) -> Result<ContactNet> {
    let (bytes, name) = match bundled {
        BundledContactNet::Plain => (DEFAULT_CONTACTNET, "data/weights/contactnet.safetensors"),
        BundledContactNet::Noise => (DEFAULT_CONTACTNET_NOISE, "data/weights/contactnet_noise.safetensors"),
    };
    let ckpt = checkpoint(path, bytes, name)?;
    Ok(ContactNet::from_checkpoint(&ckpt, dev)
        .with_context(|| format!("ContactNet weights '{}'", ckpt.path.display()))?
        .0)
}
