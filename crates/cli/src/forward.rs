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
    /// GraspCVAE latents, `[latent]` or [B, latent]; default: drawn from N(0, I) with --seed.
    #[arg(long)]
    z: Option<PathBuf>,
    /// Seed of the prior latents.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The object scale channel (bounding-box diagonal, metres), one value for every object;
    /// default: the diagonal of each cloud's bounding box.
    #[arg(long)]
    scale: Option<f64>,
    /// Output .npy (f32): [B, 61] parameters or [B, N] contact values; `[61]` / `[N]` for unbatched inputs.
    #[arg(long)]
    out: PathBuf,
}

/// Checks an .npy file's header against its length before it is read: a little-endian f4 or
/// f8 array in C order whose shape's product of values is exactly what the file holds (a shape
/// that lies would otherwise be allocated, or read past the data).
fn check_npy(path: &Path, bytes: &[u8]) -> Result<()> {
    let bad = |why: &str| anyhow::anyhow!("{}: {why}", path.display());
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not an .npy file (no \\x93NUMPY magic)"));
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(&format!("unsupported .npy version {v}"))),
    };
    let header = bytes
        .get(start..start.saturating_add(len))
        .ok_or_else(|| bad("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("the header is not text"))?;
    let item: usize = if header.contains("'<f4'") {
        4
    } else if header.contains("'<f8'") {
        8
    } else {
        return Err(bad("holds no little-endian float32 or float64 array ('<f4' / '<f8')"));
    };
    if header.contains("'fortran_order': True") {
        return Err(bad("is in Fortran order; save it in C order"));
    }
    let shape = header
        .split("'shape':")
        .nth(1)
        .and_then(|r| r.split_once('(')?.1.split_once(')'))
        .map(|(inside, _)| inside)
        .ok_or_else(|| bad("has no shape in its header"))?;
    let dims: Vec<usize> = shape
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| d.parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad(&format!("has an unreadable shape ({shape})")))?;
    let data = bytes.len() - start - len;
    let wanted = dims.iter().try_fold(item, |n, &d| n.checked_mul(d));
    if wanted != Some(data) {
        return Err(bad(&format!(
            "its header says shape {dims:?} of {item}-byte values, but it holds {data} bytes of data"
        )));
    }
    Ok(())
}

/// Reads an .npy as f32 with a batch axis; returns it and whether it had one. Values must be
/// finite: NaN would pass through the networks to output that looks like any other.
fn read_batched(path: &Path, rank: usize, what: &str) -> Result<(Tensor, bool)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read '{}'", path.display()))?;
    check_npy(path, &bytes)?;
    let t = Tensor::read_npy(path)
        .with_context(|| format!("{}: not a readable .npy file", path.display()))?
        .to_dtype(DType::F32)?;
    if let Some(i) = t.flatten_all()?.to_vec1::<f32>()?.iter().position(|v| !v.is_finite()) {
        bail!(
            "{}: value {i} (flat index) is not finite; {what} must be numbers",
            path.display()
        );
    }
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
        // The reference layout whatever the network's rotation output.
        net.hand_params(&net.decode(&z, &f_o)?)?.to_reference_vector()?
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

#[cfg(test)]
mod tests {
    use super::*;

    /// An .npy (version 1) with header dict `dict` and `data`, padded as numpy pads it.
    fn npy(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut header = dict.to_string();
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    /// An honest file reads; the same data under a header that lies, or with a NaN, is refused
    /// with the file named.
    #[test]
    fn npy_headers_must_match_their_data() {
        let dir = std::env::temp_dir().join(format!("grasptta-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let data: Vec<u8> = (0..12).flat_map(|i| (i as f32 * 0.01).to_le_bytes()).collect();
        let dict = |descr: &str, order: &str, shape: &str| {
            format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {shape}, }}")
        };
        let honest = dir.join("points.npy");
        std::fs::write(&honest, npy(&dict("<f4", "False", "(4, 3)"), &data)).unwrap();
        let (t, batched) = read_batched(&honest, 2, "object points").unwrap();
        assert_eq!((t.dims(), batched), (&[1, 4, 3][..], false));
        assert_eq!(t.flatten_all().unwrap().to_vec1::<f32>().unwrap()[5], 5.0f32 * 0.01);

        for (name, header, expect) in [
            ("lies.npy", dict("<f4", "False", "(9, 3)"), "holds 48 bytes"),
            (
                "huge.npy",
                dict("<f4", "False", "(4, 99999999999999999999)"),
                "unreadable shape",
            ),
            (
                "overflow.npy",
                dict("<f4", "False", "(4294967296, 4294967296)"),
                "holds 48 bytes",
            ),
            ("fortran.npy", dict("<f4", "True", "(4, 3)"), "Fortran"),
            ("ints.npy", dict("<i4", "False", "(4, 3)"), "float32"),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, npy(&header, &data)).unwrap();
            let e = format!("{:#}", read_batched(&path, 2, "object points").unwrap_err());
            assert!(e.contains(name) && e.contains(expect), "{name}: {e}");
        }
        let nan = dir.join("nan.npy");
        let mut bad = data.clone();
        bad[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
        std::fs::write(&nan, npy(&dict("<f4", "False", "(4, 3)"), &bad)).unwrap();
        let e = format!("{:#}", read_batched(&nan, 2, "object points").unwrap_err());
        assert!(
            e.contains("nan.npy") && e.contains("value 2") && e.contains("not finite"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
