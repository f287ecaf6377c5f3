//! `grasptta score`: trained weights on one split of grasp sets, in evaluation mode — the
//! numbers a training run logs for validation, on any split (the test split for Table 3).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use grasptta_dataset::objects::Split;

/// Options of `score`.
#[derive(Args)]
pub struct ScoreArgs {
    /// Weights of either network (`weights.safetensors` of a run, or `data/weights/*.safetensors`);
    /// the network and its object frame are read from them.
    weights: PathBuf,
    /// Grasp set folders; the split is taken from each.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// train, val, test or out_of_domain.
    #[arg(long, default_value = "test")]
    split: String,
    /// Object points per grasp, the first N of each stored cloud (the default preset's 1024).
    #[arg(long, default_value_t = 1024)]
    points: usize,
    /// Grasps per forward pass (the numbers do not depend on it).
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Hand model the sets were made with (default: the bundled procedural hand).
    #[arg(long)]
    hand: Option<PathBuf>,
    /// `cpu` or `cuda` (build with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `score`.
pub fn run(args: ScoreArgs) -> Result<()> {
    let split: Split = serde_json::from_value(serde_json::Value::String(args.split.clone()))
        .with_context(|| format!("--split '{}': use train, val, test or out_of_domain", args.split))?;
    let dev = crate::args::device(&args.device)?;
    let model = grasptta_mano::format::load_hand(args.hand.as_deref())?;
    let score = grasptta_train::score(&args.weights, &args.data, split, &model, args.points, args.batch, &dev)
        .with_context(|| format!("cannot score '{}'", args.weights.display()))?;
    if args.json {
        say!("{}", serde_json::to_string_pretty(&score)?);
    } else {
        say!("{} on {} {} grasps:", score.net, score.grasps, args.split);
        for (name, v) in &score.values {
            say!("  {name:<16} {v:.4}");
        }
    }
    Ok(())
}
