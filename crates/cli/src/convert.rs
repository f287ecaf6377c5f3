//! `grasptta convert`: real hand–object data sets into grasp sets.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use grasptta_dataset::ho3d::{self, Ho3dOptions};
use grasptta_dataset::obman::{self, ObmanOptions};

/// The data sets `convert` reads.
#[derive(Subcommand)]
pub enum ConvertCommand {
    /// HO-3D: `ROOT/<split>/<sequence>/meta/*.pkl` and YCB meshes `MODELS/<name>/textured_simple.obj`.
    Ho3d(Ho3dArgs),
    /// ObMan: `ROOT/<split>/meta/*.pkl` and ShapeNetCore.v2 under --shapenet.
    Obman(ObmanArgs),
}

/// Options of `grasptta convert obman`.
#[derive(Args)]
pub struct ObmanArgs {
    /// ObMan's root folder.
    root: PathBuf,
    /// The ShapeNetCore.v2 folder (`<synset>/<id>/models/model_normalized.obj`).
    #[arg(long)]
    shapenet: PathBuf,
    /// The MANO model ObMan was made with (`grasptta hand import MANO_RIGHT.pkl`).
    #[arg(long)]
    hand: PathBuf,
    /// The split folder to read (train, val, test); also the grasps' split.
    #[arg(long, default_value = "train")]
    split: String,
    /// Keep every k-th sample.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Object points per grasp.
    #[arg(long, default_value_t = 3000)]
    points: usize,
    /// The grasp set to write.
    #[arg(short, long)]
    out: PathBuf,
}

/// Options of `grasptta convert ho3d`.
#[derive(Args)]
pub struct Ho3dArgs {
    /// HO-3D's root folder.
    root: PathBuf,
    /// The YCB models folder (default: ROOT/models).
    #[arg(long)]
    models: Option<PathBuf>,
    /// The MANO model HO-3D was annotated with (`grasptta hand import MANO_RIGHT.pkl`).
    #[arg(long)]
    hand: PathBuf,
    /// The split folder to read.
    #[arg(long, default_value = "train")]
    split: String,
    /// Keep every k-th annotated frame.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Object points per grasp.
    #[arg(long, default_value_t = 3000)]
    points: usize,
    /// The grasp set to write.
    #[arg(short, long)]
    out: PathBuf,
}

/// Runs the command.
pub fn run(cmd: ConvertCommand) -> Result<()> {
    match cmd {
        ConvertCommand::Ho3d(a) => {
            let model = crate::hand::load_hand(Some(&a.hand))?;
            let models = a.models.clone().unwrap_or_else(|| a.root.join("models"));
            let bar = indicatif::ProgressBar::new(0);
            let options = Ho3dOptions {
                split: a.split.clone(),
                every: a.every,
                points: a.points,
                per_shard: 512,
            };
            let manifest = ho3d::convert(&a.root, &models, &model, &a.out, &options, &|i, n| {
                bar.set_length(n as u64);
                bar.set_position(i as u64);
            })?;
            bar.finish_and_clear();
            report(&manifest, &a.out);
            Ok(())
        }
        ConvertCommand::Obman(a) => {
            let model = crate::hand::load_hand(Some(&a.hand))?;
            let bar = indicatif::ProgressBar::new(0);
            let options = ObmanOptions {
                split: a.split.clone(),
                every: a.every,
                points: a.points,
                per_shard: 512,
            };
            let manifest = obman::convert(&a.root, &a.shapenet, &model, &a.out, &options, &|i, n| {
                bar.set_length(n as u64);
                bar.set_position(i as u64);
            })?;
            bar.finish_and_clear();
            report(&manifest, &a.out);
            Ok(())
        }
    }
}

fn report(manifest: &grasptta_dataset::shards::Manifest, out: &std::path::Path) {
    println!(
        "{} grasps of {} objects → {}",
        manifest.splits.values().sum::<usize>(),
        manifest.objects.len(),
        out.display()
    );
}
