//! The bundled default weights (`data/weights/`, trained with `--preset default`;
//! docs/training.md), and checkpoints given on the command line.

use std::path::Path;

use anyhow::{Context, Result};
use candle_core::Device;
use candle_nn::VarMap;
use grasptta_contactnet::ContactNet;
use grasptta_grasp_cvae::GraspCvae;
use grasptta_pointnet::{Checkpoint, ObjectFrame};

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
/// with its variables and the object frame it was trained in.
pub fn cvae(path: Option<&Path>, dev: &Device) -> Result<(GraspCvae, VarMap, ObjectFrame)> {
    let ckpt = checkpoint(path, DEFAULT_CVAE, "data/weights/cvae.safetensors")?;
    let (net, vars) = GraspCvae::from_checkpoint(&ckpt, dev)
        .with_context(|| format!("GraspCVAE weights '{}'", ckpt.path.display()))?;
    Ok((net, vars, ObjectFrame::of_checkpoint(&ckpt)?))
}

/// The ContactNet at `path`, or the bundled one `bundled`, with the object frame it was
/// trained in.
pub fn contactnet(path: Option<&Path>, bundled: BundledContactNet, dev: &Device) -> Result<(ContactNet, ObjectFrame)> {
    let (bytes, name) = match bundled {
        BundledContactNet::Plain => (DEFAULT_CONTACTNET, "data/weights/contactnet.safetensors"),
        BundledContactNet::Noise => (DEFAULT_CONTACTNET_NOISE, "data/weights/contactnet_noise.safetensors"),
    };
    let ckpt = checkpoint(path, bytes, name)?;
    let net = ContactNet::from_checkpoint(&ckpt, dev)
        .with_context(|| format!("ContactNet weights '{}'", ckpt.path.display()))?
        .0;
    Ok((net, ObjectFrame::of_checkpoint(&ckpt)?))
}
