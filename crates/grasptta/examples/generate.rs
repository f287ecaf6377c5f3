//! Grasps of one mesh with the bundled hand and networks, adapted offline, measured and written.
//!
//! ```text
//! cargo run --release -p grasptta --example generate -- data/objects/pybullet_mug.obj /tmp/mug 5
//! ```
//! Arguments: the mesh (OBJ, PLY, STL, OFF; metres), the output folder, grasps (default 5).

use std::path::PathBuf;

use grasptta::{read_object, run_object, Mode, Pipeline, RunSettings, TtaConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(object), Some(out)) = (args.next().map(PathBuf::from), args.next().map(PathBuf::from)) else {
        return Err("usage: generate OBJECT OUT [GRASPS]".into());
    };
    let grasps = args.next().map(|g| g.parse()).transpose()?.unwrap_or(5);

    let pipeline = Pipeline::bundled(Mode::Offline)?;
    let mut adapter = pipeline.adapter(TtaConfig::measured(Mode::Offline))?;
    adapter.set_progress(|i, n| eprint!("\rTTA iteration {i}/{n}"));
    let mesh = read_object(&object, None)?;
    let settings = RunSettings {
        grasps,
        measure_before: true,
        ..RunSettings::default()
    };
    let report = run_object(&pipeline, &mut adapter, &object, &mesh, &settings, &out)?;
    eprintln!();

    let tta = report.tta.as_ref().expect("generate records its adaptation");
    let before = tta.summary_before.as_ref().expect("measured before");
    let after = report.summary.as_ref().expect("at least one grasp");
    for (label, s) in [("before TTA", before), ("after TTA", after)] {
        println!(
            "{label}: penetration depth {:.2} cm, volume {:.2} cm³, displacement {:.2} cm, contact {:.0} %",
            s.penetration_depth_cm.mean,
            s.penetration_volume_surface_cm3.mean,
            s.simulation_displacement_cm.mean,
            s.contact_ratio_pct
        );
    }
    println!(
        "{} grasps in {}: grasp_*.ply, object.ply, sheet.png, grasps.json",
        report.grasps.len(),
        out.display()
    );
    Ok(())
}
