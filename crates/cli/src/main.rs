//! `grasptta`: the command-line tool.

/// `println!` for a command's results, except that a failed write (a full disk, a closed pipe)
/// returns an error from the enclosing function instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)
            .map_err(|e| anyhow::anyhow!("cannot write to standard output: {e}"))?
    }};
}

mod args;
mod bench;
mod codes;
mod convert;
mod demo;
mod evaluate;
mod forward;
mod generate;
mod hand;
mod score;
mod suite;
mod synth;
mod train;

use clap::{Parser, Subcommand};

/// Generate, adapt and evaluate human grasps of 3D objects (GraspTTA, ICCV 2021).
#[derive(Parser)]
#[command(name = "grasptta", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Hand models: import MANO, build the default hand, inspect, pose, render.
    #[command(subcommand)]
    Hand(hand::HandCommand),
    /// Runs the main job on the bundled defaults: the default hand, two real objects → 10
    /// GraspCVAE grasps each → test-time adaptation → metrics; outputs in `out/`.
    Demo(demo::DemoArgs),
    /// Grasps of a mesh or a folder of meshes: GraspCVAE → test-time adaptation → metrics.
    Generate(Box<generate::GenerateArgs>),
    /// The paper's Table 4: `generate` over folders of objects once per TTA mode, one row each.
    Table4(Box<generate::Table4Args>),
    /// Grasp metrics of one grasp or a folder of grasps of one object.
    Evaluate(Box<evaluate::EvaluateArgs>),
    /// The paper's Table 1 and Fig. 9 from several `evaluate --json` results.
    Report(evaluate::ReportArgs),
    /// Joins `evaluate --json` results of one object (the parts of `evaluate --shard`).
    Merge(evaluate::MergeArgs),
    /// Plans grasps on procedural objects or a folder of meshes and writes a grasp set.
    Synth(Box<synth::SynthArgs>),
    /// Converts real hand–object data sets (HO-3D, ObMan) into grasp sets.
    #[command(subcommand)]
    Convert(convert::ConvertCommand),
    /// Evaluation-mode GraspCVAE or ContactNet pass on .npy inputs (checks a port or a checkpoint).
    Forward(Box<forward::ForwardArgs>),
    /// Trains GraspCVAE or ContactNet on grasp sets.
    Train(Box<train::TrainArgs>),
    /// Trained weights on one split of grasp sets: the validation numbers of training, on any split.
    Score(Box<score::ScoreArgs>),
    /// Stores in GraspCVAE weights the posterior codes of their training grasps, for
    /// `generate --latents codes`.
    Codes(Box<codes::CodesArgs>),
    /// Timings of the networks (`bench nets`), to compare with the PyTorch reference.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// Panics inside parry on degenerate geometry are caught where they can happen (the convex
/// decomposition falls back to the object's hull); the default hook would still print each one
/// with a backtrace, which reads as a crash. Those get one line; every other panic the default.
fn quiet_parry_panics() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| match info.location() {
        Some(at) if at.file().contains("parry3d") => {
            let what = info
                .payload()
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| info.payload().downcast_ref::<&str>().copied())
                .unwrap_or("");
            eprintln!(
                "note: parry3d gave up on degenerate geometry ({what}, {}:{}); in the convex decomposition, where this is caught, the object's hull stands in",
                at.file().rsplit('/').next().unwrap_or(""),
                at.line()
            );
        }
        _ => default(info),
    }));
}

fn main() {
    quiet_parry_panics();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Hand(cmd) => hand::run(cmd),
        Command::Demo(args) => demo::run(args),
        Command::Generate(args) => generate::run(*args),
        Command::Table4(args) => generate::run_table4(*args),
        Command::Evaluate(args) => evaluate::run(*args),
        Command::Report(args) => evaluate::run_report(args),
        Command::Merge(args) => evaluate::run_merge(args),
        Command::Synth(args) => synth::run(*args),
        Command::Convert(cmd) => convert::run(cmd),
        Command::Forward(args) => forward::run(*args),
        Command::Train(args) => train::run(*args),
        Command::Score(args) => score::run(*args),
        Command::Codes(args) => codes::run(*args),
        Command::Bench(cmd) => bench::run(cmd),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
