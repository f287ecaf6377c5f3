//! `grasptta convert`: real hand–object data sets into grasp sets.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, Subcommand};
use grasptta_dataset::shards::{ConvertOptions, DataError, Manifest};
use grasptta_dataset::{ho3d, obman};
use grasptta_mano::ManoModel;

/// The data sets `convert` reads.
#[derive(Subcommand)]
pub enum ConvertCommand {
    /// HO-3D: `ROOT/<split>/<sequence>/meta/*.pkl` and YCB meshes `MODELS/<name>/textured_simple.obj`.
    Ho3d(Ho3dArgs),
    /// ObMan: `ROOT/<split>/meta/*.pkl` and ShapeNetCore.v2 under --shapenet.
    Obman(ObmanArgs),
}

/// The options every converter takes.
#[derive(Args)]
pub struct CommonArgs {
    /// The data set's root folder.
    root: PathBuf,
    /// The MANO model the data set was made with (`grasptta hand import MANO_RIGHT.pkl`).
    #[arg(long)]
    hand: PathBuf,
    /// The split folder to read (HO-3D: train, evaluation; ObMan: train, val, test, which is
    /// also the grasps' split).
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
    #[command(flatten)]
    common: CommonArgs,
    /// The YCB models folder (default: ROOT/models).
    #[arg(long)]
    models: Option<PathBuf>,
}

/// Options of `grasptta convert obman`.
#[derive(Args)]
pub struct ObmanArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// The ShapeNetCore.v2 folder (`<synset>/<id>/models/model_normalized.obj`).
    #[arg(long)]
    shapenet: PathBuf,
}

/// The signature both converters share: root, meshes folder, model, output, options, progress.
type Converter =
    fn(&Path, &Path, &ManoModel, &Path, &ConvertOptions, &dyn Fn(usize, usize)) -> Result<Manifest, DataError>;

/// Loads the hand, runs `convert` with a progress bar and says what it wrote.
fn run_with(common: &CommonArgs, meshes: &Path, convert: Converter) -> Result<()> {
    grasptta_geometry::io::in_new_folder(&common.out, || convert_into(common, meshes, convert))
}

fn convert_into(common: &CommonArgs, meshes: &Path, convert: Converter) -> Result<()> {
    let model = grasptta_mano::format::load_hand(Some(&common.hand))?;
    let bar = indicatif::ProgressBar::new(0);
    let options = ConvertOptions {
        split: common.split.clone(),
        every: common.every,
        points: common.points,
        per_shard: 512,
    };
    let manifest = convert(&common.root, meshes, &model, &common.out, &options, &|i, n| {
        bar.set_length(n as u64);
        bar.set_position(i as u64);
    })?;
    bar.finish_and_clear();
    say!(
        "{} grasps of {} objects → {}",
        manifest.splits.values().sum::<usize>(),
        manifest.objects.len(),
        common.out.display()
    );
    Ok(())
}

/// Runs the command.
pub fn run(cmd: ConvertCommand) -> Result<()> {
    match cmd {
        ConvertCommand::Ho3d(a) => {
            let models = a.models.clone().unwrap_or_else(|| a.common.root.join("models"));
            run_with(&a.common, &models, ho3d::convert)
        }
        ConvertCommand::Obman(a) => run_with(&a.common, &a.shapenet, obman::convert),
    }
}
