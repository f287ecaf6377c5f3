//! Where a trained ContactNet expects a grasp to touch an object, against where the hand really
//! is: the network's map and the pseudo contact map of the hand's distances, on the same points.
//!
//! ```text
//! cargo run --release -- generate --object data/objects/soda_can.obj --out out  # some grasps
//! cargo run --release -p grasptta-contactnet --example contact_map -- \
//!     crates/grasptta/weights/contactnet.safetensors data/objects/soda_can.obj out/soda_can/grasp_000.ply
//! ```
//! The hand mesh must have the MANO topology (778 vertices), in metres in the object's frame.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use grasptta_contactnet::ContactNet;
use grasptta_geometry::contact::point_contact_map;
use grasptta_geometry::io::read_mesh;
use grasptta_mano::HandOutput;
use grasptta_pointnet::{Checkpoint, ObjectFrame};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: contact_map WEIGHTS OBJECT HAND";
    let weights = PathBuf::from(args.next().ok_or(usage)?);
    let object = read_mesh(&PathBuf::from(args.next().ok_or(usage)?))?;
    let hand = read_mesh(&PathBuf::from(args.next().ok_or(usage)?))?;
    let dev = Device::Cpu;

    let checkpoint = Checkpoint::read(&weights)?;
    let (net, _vars) = ContactNet::from_checkpoint(&checkpoint, &dev)?;
    // Object and hand where the network saw its training objects.
    let placed = ObjectFrame::of_checkpoint(&checkpoint)?.place(&object, 2048, 0, DType::F32, &dev)?;
    let hand_vertices: Vec<f32> = hand.vertices.iter().flat_map(|&v| placed.motion.apply_f32(v)).collect();
    let n = hand.vertices.len();
    let vertices = Tensor::from_vec(hand_vertices, (1, n, 3), &dev)?;
    let hand_output = HandOutput {
        joints: Tensor::zeros((1, 21, 3), DType::F32, &dev)?, // ContactNet reads vertices only
        vertices: vertices.clone(),
    };
    let predicted: Vec<f32> = net
        .contact_map(&placed.points, &hand_output)?
        .values()
        .squeeze(0)?
        .to_vec1()?;

    let points: Vec<[f32; 3]> = placed
        .points
        .xyz()
        .squeeze(0)?
        .to_vec2::<f32>()?
        .into_iter()
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    let hand_points: Vec<[f32; 3]> = vertices
        .squeeze(0)?
        .to_vec2::<f32>()?
        .into_iter()
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    let actual = point_contact_map(&points, &hand_points);

    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    let (mp, ma) = (mean(&predicted), mean(&actual));
    let cov: f32 = predicted.iter().zip(&actual).map(|(p, a)| (p - mp) * (a - ma)).sum();
    let var = |v: &[f32], m: f32| v.iter().map(|x| (x - m).powi(2)).sum::<f32>();
    println!(
        "{} object points: ContactNet's map mean {mp:.3}, the hand's pseudo map mean {ma:.3}, correlation {:.2}",
        points.len(),
        cov / (var(&predicted, mp) * var(&actual, ma)).sqrt().max(1e-12)
    );
    Ok(())
}
