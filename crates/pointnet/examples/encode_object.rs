//! An object mesh as the networks see it: sampled, moved into the canonical frame, and encoded
//! by a PointNet (randomly initialised here; the networks load theirs from checkpoints).
//!
//! ```text
//! cargo run --release -p grasptta-pointnet --example encode_object -- data/objects/soda_can.obj
//! ```

use std::path::PathBuf;

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use grasptta_pointnet::{ObjectFrame, PointNetConfig, PointNetEncoder};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = PathBuf::from(std::env::args().nth(1).ok_or("usage: encode_object MESH")?);
    let mesh = grasptta_geometry::io::read_mesh(&path)?;
    let dev = Device::Cpu;
    // 3000 points, seed 0, in the frame the bundled networks were trained in.
    let placed = ObjectFrame::Canonical.place(&mesh, 3000, 0, DType::F32, &dev)?;
    let r = placed.motion.rotation;
    println!(
        "{}: {} points, bounding-box diagonal {:.1} cm; into the canonical frame by the rotation",
        path.display(),
        placed.points.len(),
        100.0 * placed.points.scale().to_vec1::<f32>()?[0]
    );
    for row in r.chunks(3) {
        println!("  [{:+.3} {:+.3} {:+.3}]", row[0], row[1], row[2]);
    }
    let vars = VarMap::new();
    let config = PointNetConfig::reference(4); // xyz and the scale on every point
    let encoder = PointNetEncoder::new(VarBuilder::from_varmap(&vars, DType::F32, &dev), &config)?;
    let features = encoder.forward_t(&placed.points.input(4)?, false)?;
    println!(
        "global feature {:?}, per-point features {:?}",
        features.global.dims(),
        features.local.dims()
    );
    Ok(())
}
