//! The paper's metrics of one grasp: a hand mesh against an object mesh, both in metres in the
//! object's frame (e.g. a `grasp_NNN.ply` of `grasptta generate` and its object).
//!
//! ```text
//! cargo run --release -p grasptta-metrics --example measure -- OBJECT HAND
//! ```

use std::path::PathBuf;
use std::time::Instant;

use grasptta_geometry::io::read_mesh;
use grasptta_metrics::{MetricsConfig, ObjectContext};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(object), Some(hand)) = (args.next().map(PathBuf::from), args.next().map(PathBuf::from)) else {
        return Err("usage: measure OBJECT HAND".into());
    };
    let (object, hand) = (read_mesh(&object)?, read_mesh(&hand)?);
    let start = Instant::now();
    // Once per object: its query structure, voxels, surface sample and convex decomposition.
    let ctx = ObjectContext::new(&object, MetricsConfig::default())?;
    let prepared = start.elapsed();
    // Finger counts need the hand model's finger vertex sets; a plain mesh has none.
    let m = ctx.evaluate(&hand, None)?;
    println!(
        "penetration depth {:.2} cm, volume {:.2} cm³ (surface voxels; {:.2} solid)",
        m.penetration_depth_cm, m.penetration_volume_cm3.surface, m.penetration_volume_cm3.solid
    );
    println!(
        "simulation displacement {:.2} cm{}, contact {}, object contact {:.1} %, CMap {:.1}",
        m.simulation_displacement_cm,
        if m.simulation_disputed {
            " (disputed: deep penetration)"
        } else {
            ""
        },
        m.contact,
        m.object_contact_pct,
        m.cmap_score
    );
    println!(
        "object prepared in {:.0} ms, grasp measured in {:.0} ms",
        prepared.as_secs_f64() * 1e3,
        (start.elapsed() - prepared).as_secs_f64() * 1e3
    );
    Ok(())
}
