//! Argument helpers the commands share: JSON settings, folders of inputs, `--shard I/N`, how
//! grasp sets are read.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::de::DeserializeOwned;

/// Settings given as JSON, either a file name or the JSON itself; `what` names them in errors.
pub fn json_arg<T: DeserializeOwned>(text: &str, what: &str) -> Result<T> {
    let (json, from) = if Path::new(text).is_file() {
        (
            std::fs::read_to_string(text).with_context(|| format!("cannot read '{text}'"))?,
            format!("'{text}'"),
        )
    } else {
        (text.to_string(), "--config".to_string())
    };
    serde_json::from_str(&json).with_context(|| format!("{from} is not a {what}"))
}

/// The files of `dir` with one of `extensions`, sorted; an error names the folder when there
/// are none (`what` says what was looked for).
pub fn files_in(dir: &Path, extensions: &[&str], what: &str) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the folder '{}'", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| extensions.contains(&e))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        let names: Vec<String> = extensions.iter().map(|e| format!(".{e}")).collect();
        let (last, rest) = names.split_last().expect("at least one extension");
        let list = if rest.is_empty() {
            last.clone()
        } else {
            format!("{} or {last}", rest.join(", "))
        };
        bail!("no {what} ({list}) in '{}'", dir.display());
    }
    Ok(files)
}

/// Parses `I/N` with I < N.
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("give the shard as I/N, e.g. 0/4")?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| format!("'{i}' is not a shard index"))?,
        n.trim().parse().map_err(|_| format!("'{n}' is not a shard count"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: need 0 ≤ I < N"));
    }
    Ok((i, n))
}

/// The compute device named `name`: `cpu`, or `cuda` / `cuda:K` when built with the `cuda`
/// feature.
pub fn device(name: &str) -> Result<candle_core::Device> {
    match name {
        "cpu" => Ok(candle_core::Device::Cpu),
        cuda if cuda.starts_with("cuda") => {
            let ordinal: usize = cuda
                .strip_prefix("cuda")
                .and_then(|s| s.strip_prefix(':'))
                .unwrap_or("0")
                .parse()?;
            if !candle_core::utils::cuda_is_available() {
                anyhow::bail!("--device {name}: this build has no CUDA support; rebuild with `cargo build --release --features cuda`");
            }
            Ok(candle_core::Device::new_cuda(ordinal)?)
        }
        other => anyhow::bail!("unknown device '{other}': use cpu or cuda"),
    }
}

/// How `score` and `codes` read grasp sets and run the network on them.
#[derive(clap::Args)]
pub struct SetReading {
    /// Object points per grasp, the first N of each stored cloud (the default preset's 1024).
    #[arg(long, default_value_t = 1024)]
    pub points: usize,
    /// Grasps per forward pass (the results do not depend on it).
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Hand model the sets were made with (default: the bundled procedural hand).
    #[arg(long)]
    pub hand: Option<PathBuf>,
    /// `cpu` or `cuda` (build with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

impl SetReading {
    /// The device and the hand model these options name.
    pub fn open(&self) -> Result<(candle_core::Device, grasptta_mano::ManoModel)> {
        Ok((
            device(&self.device)?,
            grasptta_mano::format::load_hand(self.hand.as_deref())?,
        ))
    }
}

/// A grasp set's split by name.
pub fn split(name: &str) -> Result<grasptta_dataset::objects::Split> {
    serde_json::from_value(serde_json::Value::String(name.to_string()))
        .with_context(|| format!("--split '{name}': use train, val, test or out_of_domain"))
}
