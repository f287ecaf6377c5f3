//! Writes the benchmark grasp set: `object.obj` (the 1,980-triangle sphere of
//! `benches/support`) and `grasps/NNN.obj`, that many jittered copies of the hand holding it.
//! `cargo run --release -p grasptta-metrics --example grasp_set -- DIR [N=100]`, then time
//! `grasptta evaluate --object DIR/object.obj --dir DIR/grasps`.

#[path = "../benches/support/mod.rs"]
mod support;

use std::path::PathBuf;

use grasptta_geometry::io::write_mesh;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().ok_or("usage: grasp_set DIR [N]")?);
    let n: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(100);
    let model = support::hand_model();
    let (object, hand) = support::sphere_grasp(&model);
    std::fs::create_dir_all(dir.join("grasps"))?;
    write_mesh(&dir.join("object.obj"), &object, None)?;
    for i in 0..n {
        write_mesh(
            &dir.join(format!("grasps/{i:03}.obj")),
            &support::jittered(&hand, i),
            None,
        )?;
    }
    println!(
        "wrote {} and {n} grasps in {}",
        dir.join("object.obj").display(),
        dir.join("grasps").display()
    );
    Ok(())
}
