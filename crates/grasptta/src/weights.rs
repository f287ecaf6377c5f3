//! The bundled default weights (this crate's `weights/`, trained with `--preset default` for the
//! bundled hand; `docs/training.md`), and checkpoints read from files.

use std::path::Path;

use candle_core::Device;
use candle_nn::VarMap;
use grasptta_contactnet::ContactNet;
use grasptta_grasp_cvae::GraspCvae;
use grasptta_pointnet::{Checkpoint, ObjectFrame};

use crate::error::{Context, Result};

/// The bundled GraspCVAE's safetensors.
pub const CVAE: &[u8] = include_bytes!("../weights/cvae.safetensors");
/// The bundled ContactNet's safetensors (trained on ground-truth hands).
pub const CONTACTNET: &[u8] = include_bytes!("../weights/contactnet.safetensors");
/// The bundled ContactNet of TTA-noise's safetensors (trained on hands with noisy poses).
pub const CONTACTNET_NOISE: &[u8] = include_bytes!("../weights/contactnet_noise.safetensors");

/// Which bundled ContactNet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BundledContactNet {
    /// Trained on ground-truth hands ([`CONTACTNET`]).
    Plain,
    /// Trained on hands with noisy poses, for TTA-noise ([`CONTACTNET_NOISE`]).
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
    let ckpt = checkpoint(path, CVAE, "grasptta/weights/cvae.safetensors")?;
    let (net, vars) = GraspCvae::from_checkpoint(&ckpt, dev)
        .context_with(|| format!("GraspCVAE weights '{}'", ckpt.path.display()))?;
    Ok((net, vars, ObjectFrame::of_checkpoint(&ckpt)?))
}

/// The ContactNet at `path`, or the bundled one `bundled`, with the object frame it was
/// trained in.
pub fn contactnet(path: Option<&Path>, bundled: BundledContactNet, dev: &Device) -> Result<(ContactNet, ObjectFrame)> {
    let (bytes, name) = match bundled {
        BundledContactNet::Plain => (CONTACTNET, "grasptta/weights/contactnet.safetensors"),
        BundledContactNet::Noise => (CONTACTNET_NOISE, "grasptta/weights/contactnet_noise.safetensors"),
    };
    let ckpt = checkpoint(path, bytes, name)?;
    let net = ContactNet::from_checkpoint(&ckpt, dev)
        .context_with(|| format!("ContactNet weights '{}'", ckpt.path.display()))?
        .0;
    Ok((net, ObjectFrame::of_checkpoint(&ckpt)?))
}
