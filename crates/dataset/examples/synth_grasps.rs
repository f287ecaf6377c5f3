//! Planned grasps of one procedural object, as the training sets are made: the object, the
//! synthesiser's grasps that pass the metric filter, and their metrics.
//!
//! ```text
//! cargo run --release -p grasptta-dataset --example synth_grasps -- mug 3 /tmp/synth
//! ```
//! Arguments: a family (box, cylinder, ellipsoid, …; see `objects::FAMILIES`), a seed, and the
//! folder for `object.obj` and `grasp_N.obj` (metres, the object's frame).

use std::path::PathBuf;

use grasptta_dataset::objects::{generate, FAMILIES};
use grasptta_dataset::synth::{synthesize, SynthConfig};
use grasptta_geometry::io::write_mesh;
use grasptta_metrics::{MetricsConfig, ObjectContext};

fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: synth_grasps FAMILY SEED OUT";
    let name = args.next().ok_or(usage)?;
    let family = FAMILIES
        .into_iter()
        .find(|f| f.name() == name)
        .ok_or_else(|| format!("no family '{name}': one of {:?}", FAMILIES.map(|f| f.name())))?;
    let seed: u64 = args.next().ok_or(usage)?.parse()?;
    let out = PathBuf::from(args.next().ok_or(usage)?);

    let object = generate(family, seed);
    let model = grasptta_mano::format::load_hand(None)?;
    let context = ObjectContext::new(&object, MetricsConfig::default())?;
    let result = synthesize(&object, &context, &model, &SynthConfig::default(), seed)?;
    std::fs::create_dir_all(&out)?;
    write_mesh(&out.join("object.obj"), &object, None)?;
    println!(
        "{name} {seed}: {} of {} candidates passed the filter; kept {}",
        result.passed,
        result.candidates,
        result.grasps.len()
    );
    for (i, g) in result.grasps.iter().enumerate() {
        write_mesh(&out.join(format!("grasp_{i}.obj")), &g.hand, None)?;
        let m = &g.metrics;
        println!(
            "  grasp_{i} ({}): depth {:.2} cm, volume {:.2} cm³, displacement {:.2} cm, {} fingers",
            g.grasp_type,
            m.penetration_depth_cm,
            m.penetration_volume_cm3.surface,
            m.simulation_displacement_cm,
            m.fingers_in_contact.unwrap_or(0)
        );
    }
    Ok(())
}
