//! `grasptta forward cvae|contactnet`: deterministic evaluation-mode passes on `.npy` inputs,
//! the architecture read from the checkpoint, for checking a port or a checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use clap::Args;
use grasptta_contactnet::ContactNet;
use grasptta_grasp_cvae::{prior_latents, GraspCvae};
use grasptta_pointnet::{bounding_box_diagonal, Checkpoint, ObjectPoints};

/// Options of `forward`.
#[derive(Args)]
pub struct ForwardArgs {
    /// `cvae` (object [+ hand, + z] → 61 MANO parameters) or `contactnet` (object + hand → contact map).
    #[arg(value_parser = ["cvae", "contactnet"])]
    net: String,
    /// Weights: a PyTorch `.pth` (state dict under 'network' or at the top) or our safetensors.
    #[arg(long)]
    weights: PathBuf,
    /// Object points, [N, 3] or [B, N, 3], metres (f32 or f64 .npy).
    #[arg(long)]
    object: PathBuf,
    /// Hand vertices, [778, 3] or [B, 778, 3], metres: ContactNet's second input; for GraspCVAE
    /// the posterior mean of this hand is decoded (reconstruction) instead of a prior sample.
    #[arg(long)]
    hand: Option<PathBuf>,
    /// GraspCVAE latents, [latent] or [B, latent]; default: drawn from N(0, I) with --seed.
    #[arg(long)]
    z: Option<PathBuf>,
    /// Seed of the prior latents.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The object scale channel (bounding-box diagonal, metres), one value for every object;
    /// default: the diagonal of each cloud's bounding box.
    #[arg(long)]
    scale: Option<f64>,
    /// Output .npy (f32): [B, 61] parameters or [B, N] contact values; [61] / [N] for unbatched inputs.
    #[arg(long)]
    out: PathBuf,
}

/// Reads an .npy as f32 with a batch axis; returns it and whether it had one.
fn read_batched(path: &Path, rank: usize, what: &str) -> Result<(Tensor, bool)> {
    let t = Tensor::read_npy(path)
        .with_context(|| format!("{}: not a readable .npy file", path.display()))?
        .to_dtype(DType::F32)?;
    match t.rank() {
        r if r == rank => Ok((t.unsqueeze(0)?, false)),
        r if r == rank + 1 => Ok((t, true)),
        _ => bail!(
            "{}: {what} must be {rank}-D or batched ({}-D), got {:?}",
            path.display(),
            rank + 1,
            t.dims()
        ),
    }
}

/// Runs `forward`.
pub fn run(args: ForwardArgs) -> Result<()> {
    let dev = Device::Cpu;
    let ckpt = Checkpoint::read(&args.weights)?;
    let (points, batched) = read_batched(&args.object, 2, "object points")?;
    let (b, n, c) = points.dims3()?;
    if c != 3 {
        bail!(
            "{}: object points must have 3 coordinates, got {c}",
            args.object.display()
        );
    }
    let scale = match args.scale {
        Some(s) if s > 0.0 && s.is_finite() => Tensor::full(s as f32, b, &dev)?,
        Some(s) => bail!("--scale must be a positive length in metres, got {s}"),
        None => bounding_box_diagonal(&points)?,
    };
    let object = ObjectPoints::new(points, scale)?;
    let hand = match &args.hand {
        Some(p) => {
            let (h, _) = read_batched(p, 2, "hand vertices")?;
            if h.dims()[0] != b {
                bail!("{}: {} hands for {b} objects", p.display(), h.dims()[0]);
            }
            Some(h)
        }
        None => None,
    };
    let out = if args.net == "cvae" {
        let (net, _) = GraspCvae::from_checkpoint(&ckpt, &dev)?;
        let f_o = net.object_feature(&object, false)?;
        let z = match (&hand, &args.z) {
            (Some(_), Some(_)) => bail!("give --hand (decode its posterior mean) or --z, not both"),
            (Some(h), None) => net.encode(h, &f_o, false)?.0,
            (None, Some(p)) => {
                let (z, _) = read_batched(p, 1, "latents")?;
                if z.dims() != [b, net.config().latent] {
                    bail!(
                        "{}: latents must be [{b}, {}], got {:?}",
                        p.display(),
                        net.config().latent,
                        z.dims()
                    );
                }
                z
            }
            (None, None) => prior_latents(b, net.config().latent, args.seed, &dev)?,
        };
        net.decode(&z, &f_o)?
    } else {
        let (net, _) = ContactNet::from_checkpoint(&ckpt, &dev)?;
        let cfg = net.config();
        if cfg.variant == grasptta_contactnet::Variant::Reference && n != cfg.object_points {
            bail!(
                "this reference ContactNet takes exactly {} object points, got {n}",
                cfg.object_points
            );
        }
        if hand.is_none() && cfg.hand.is_some() {
            bail!("this ContactNet ({}) needs --hand", cfg.variant.name());
        }
        net.forward_t(&object, hand.as_ref(), false)?
    };
    let out = if batched { out } else { out.squeeze(0)? };
    out.write_npy(&args.out)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    eprintln!("wrote {:?} to {}", out.dims(), args.out.display());
    Ok(())
}
