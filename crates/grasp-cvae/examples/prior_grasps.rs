//! Grasps of an object from a trained GraspCVAE, before any adaptation: latents from N(0, I),
//! decoded into MANO parameters, posed, and written as OBJ meshes in the object's frame.
//!
//! ```text
//! cargo run --release -p grasptta-grasp-cvae --example prior_grasps -- \
//!     crates/grasptta/weights/cvae.safetensors data/objects/soda_can.obj /tmp/prior 4
//! ```
//! Weights: ours (safetensors) or the reference's released `.pth`; the hand is the bundled one.

use std::path::PathBuf;

use candle_core::{DType, Device};
use grasptta_grasp_cvae::{prior_latents, GraspCvae};
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::{Checkpoint, ObjectFrame};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: prior_grasps WEIGHTS OBJECT OUT [K]";
    let weights = PathBuf::from(args.next().ok_or(usage)?);
    let object = PathBuf::from(args.next().ok_or(usage)?);
    let out = PathBuf::from(args.next().ok_or(usage)?);
    let k: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(4);
    let dev = Device::Cpu;

    let checkpoint = Checkpoint::read(&weights)?;
    let (cvae, _vars) = GraspCvae::from_checkpoint(&checkpoint, &dev)?;
    let frame = ObjectFrame::of_checkpoint(&checkpoint)?; // where the network saw its objects
    let mesh = grasptta_geometry::io::read_mesh(&object)?;
    let placed = frame.place(&mesh, 1024, 0, DType::F32, &dev)?;

    let z = prior_latents(k, cvae.config().latent, 0, &dev)?;
    let params = cvae.sample(&placed.points.repeat(k)?, &z)?;
    let model = grasptta_mano::format::load_hand(None)?;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
    let hands = layer.forward(&params)?.to_meshes(layer.faces())?;

    std::fs::create_dir_all(&out)?;
    let back = placed.motion.inverse(); // from the networks' frame to the mesh's
    for (i, mut hand) in hands.into_iter().enumerate() {
        for v in &mut hand.vertices {
            *v = back.apply_f32(*v);
        }
        grasptta_geometry::io::write_mesh(&out.join(format!("prior_{i}.obj")), &hand, None)?;
    }
    println!("{k} grasps of {} -> {}/prior_*.obj", object.display(), out.display());
    Ok(())
}
