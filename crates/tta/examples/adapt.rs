//! Grasps of one mesh, adapted offline to it: the GraspCVAE proposes, ContactNet checks, and the
//! contact consistency between them moves each grasp. Prints L_TTA's terms step by step.
//!
//! ```text
//! cargo run --release -p grasptta-tta --example adapt -- crates/grasptta/weights/cvae.safetensors \
//!     crates/grasptta/weights/contactnet.safetensors data/objects/pybullet_mug.obj [K]
//! ```
//! The hand is the bundled one; the `grasptta` crate does the same and writes and measures the
//! grasps (`grasptta::run_object`).

use std::path::PathBuf;

use candle_core::{DType, Device};
use grasptta_contactnet::ContactNet;
use grasptta_geometry::query::MeshQuery;
use grasptta_grasp_cvae::GraspCvae;
use grasptta_mano::{LayerOptions, ManoLayer};
use grasptta_pointnet::{Checkpoint, ObjectFrame};
use grasptta_tta::{Adapter, Mode, Networks, TtaConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: adapt CVAE CONTACTNET OBJECT [K]";
    let cvae_file = Checkpoint::read(&PathBuf::from(args.next().ok_or(usage)?))?;
    let contactnet_file = Checkpoint::read(&PathBuf::from(args.next().ok_or(usage)?))?;
    let mesh = grasptta_geometry::io::read_mesh(&PathBuf::from(args.next().ok_or(usage)?))?;
    let k: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(4);
    let dev = Device::Cpu;

    let (cvae, cvae_vars) = GraspCvae::from_checkpoint(&cvae_file, &dev)?;
    let (contactnet, _) = ContactNet::from_checkpoint(&contactnet_file, &dev)?;
    let model = grasptta_mano::format::load_hand(None)?;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev)?;
    let prior = model.contact_prior_vertices();
    let nets = Networks {
        cvae: &cvae,
        cvae_vars: &cvae_vars,
        contactnet: &contactnet,
        layer: &layer,
        prior: &prior,
    };
    let mut adapter = Adapter::new(nets, TtaConfig::measured(Mode::Offline))?;

    // The object in the frame the networks were trained in; L_depth asks its mesh there.
    let placed = ObjectFrame::of_checkpoint(&cvae_file)?.place(&mesh, 1024, 0, DType::F32, &dev)?;
    let surface = MeshQuery::new(&placed.mesh)?;
    let adapted = adapter.adapt(&placed.points, Some(&[&surface]), k, 0)?;
    for (i, t) in adapted.losses.iter().enumerate() {
        println!(
            "step {i:>2}: L_TTA {:.5} = refine {:.2}, L_H {:.5}, L_penetr {:.5}, touch {:.5}, depth {:.5} (weighted sum)",
            t.total, t.refine, t.hand_centric, t.penetration, t.touch, t.depth
        );
    }
    println!("iterate returned per grasp: {:?}", adapted.chosen);
    Ok(())
}
