//! `grasptta demo`: the main job on the bundled defaults. The default hand (its facts and four
//! renders), then two bundled real objects → 10 GraspCVAE grasps each → offline test-time
//! adaptation → every metric, with meshes, render sheets and JSON in `out/`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use grasptta::{read_object, run_object, Frames, Mode, Pipeline, RunReport, RunSettings, TtaConfig};
use grasptta_geometry::io::{write_atomic, write_mesh};
use grasptta_mano::format;

use crate::generate::print_object;
use crate::hand::{hand_info, pose_mesh, print_info, render_hand, PoseArg};

/// Options of `grasptta demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Grasps per object.
    #[arg(long, default_value_t = 10)]
    grasps: usize,
}

/// The demo's objects (`data/objects/`, licences in its ATTRIBUTION.md), compiled in.
const OBJECTS: [(&str, &[u8]); 2] = [
    ("pybullet_mug", include_bytes!("../../../data/objects/pybullet_mug.obj")),
    ("soda_can", include_bytes!("../../../data/objects/soda_can.obj")),
];

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let model = format::load_hand(None)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create '{}'", args.out.display()))?;
    print_info(&hand_info(&model)?)?;
    for (name, pose) in [
        ("flat", PoseArg::Flat),
        ("fist", PoseArg::Fist),
        ("pinch", PoseArg::Pinch),
        ("random", PoseArg::Random),
    ] {
        let mesh = pose_mesh(&model, pose, 0)?;
        let png = args.out.join(format!("hand_{name}.png"));
        render_hand(&model, &mesh, true, 400, &png)?;
        write_mesh(&args.out.join(format!("hand_{name}.obj")), &mesh, None)?;
    }
    say!(
        "wrote the default hand in four poses: {}/hand_*.png, hand_*.obj",
        args.out.display()
    );

    let mode = Mode::Offline;
    let pipeline = Pipeline::bundled(mode)?;
    let mut adapter = pipeline.adapter(TtaConfig::measured(mode))?;
    let settings = RunSettings {
        grasps: args.grasps,
        seed: 0,
        tile: 200,
        measure_before: true,
        frames: Frames::PerGrasp,
    };
    let mut reports = Vec::new();
    for (name, bytes) in OBJECTS {
        let source = args.out.join(format!("{name}.obj"));
        write_atomic(&source, bytes)?;
        let mesh = read_object(&source, None)?;
        let report = run_object(&pipeline, &mut adapter, &source, &mesh, &settings, &args.out.join(name))?;
        print_object(&report)?;
        reports.push(report);
    }
    let run = RunReport::new(reports, Vec::new());
    write_atomic(
        &args.out.join("all.json"),
        serde_json::to_string_pretty(&run)?.as_bytes(),
    )?;
    let table = run.table(mode.name());
    write_atomic(&args.out.join("table.md"), table.as_bytes())?;
    say!("\n{table}");
    say!(
        "wrote per object: object.ply (coloured by ContactNet's map), grasp_*.ply (coloured by contact), \
         sheet.png (before | after TTA), grasps.json; all.json and table.md in {}",
        args.out.display()
    );
    Ok(())
}
