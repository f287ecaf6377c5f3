//! `grasptta score`: trained weights on one split of grasp sets, in evaluation mode — the
//! numbers a training run logs for validation, on any split (the test split for Table 3).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

/// Options of `score`.
#[derive(Args)]
pub struct ScoreArgs {
    /// Weights of either network (`weights.safetensors` of a run, or `crates/grasptta/weights/*.safetensors`);
    /// the network and its object frame are read from them.
    weights: PathBuf,
    /// Grasp set folders; the split is taken from each.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// train, val, test or out_of_domain.
    #[arg(long, default_value = "test")]
    split: String,
    #[command(flatten)]
    reading: crate::args::SetReading,
    /// GraspCVAE: the prior depth it reports tests against the first M stored points of each
    /// object instead of N (`train --prior-depth-points`); default N.
    #[arg(long)]
    prior_depth_points: Option<usize>,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `score`.
pub fn run(args: ScoreArgs) -> Result<()> {
    let split = crate::args::split(&args.split)?;
    let (dev, model) = args.reading.open()?;
    let score = grasptta_train::score(
        &args.weights,
        &args.data,
        split,
        &model,
        grasptta_train::PointCounts {
            network: args.reading.points,
            depth: args.prior_depth_points.unwrap_or(0),
        },
        args.reading.batch,
        &dev,
    )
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
