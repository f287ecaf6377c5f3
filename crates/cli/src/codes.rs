//! `grasptta codes`: stores in GraspCVAE weights the posterior codes of the grasps they were
//! trained on, for `generate --latents codes`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

/// Options of `codes`.
#[derive(Args)]
pub struct CodesArgs {
    /// GraspCVAE weights (`weights.safetensors` of a run, or `crates/grasptta/weights/cvae.safetensors`).
    weights: PathBuf,
    /// Grasp set folders the weights were trained on; the split is taken from each.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Whose codes: train (the grasps the decoder learnt from), val, test or out_of_domain.
    #[arg(long, default_value = "train")]
    split: String,
    #[command(flatten)]
    reading: crate::args::SetReading,
    /// Where to write the weights with their codes (may be the input file).
    #[arg(long)]
    out: PathBuf,
}

/// Runs `codes`.
pub fn run(args: CodesArgs) -> Result<()> {
    let split = crate::args::split(&args.split)?;
    let (dev, model) = args.reading.open()?;
    let what = || format!("codes of '{}'", args.weights.display());
    let codes = grasptta_train::posterior_codes(
        &args.weights,
        &args.data,
        split,
        &model,
        args.reading.points,
        args.reading.batch,
        &dev,
    )
    .with_context(what)?;
    grasptta_train::write_latent_codes(&args.weights, &codes, &args.out).with_context(what)?;
    say!(
        "the posterior codes of {} {} grasps → {}",
        codes.codes.dim(0)?,
        args.split,
        args.out.display()
    );
    Ok(())
}
