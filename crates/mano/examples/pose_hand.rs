//! Poses a hand and writes it as an OBJ: the bundled procedural hand, or a MANO file made by
//! `grasptta hand import MANO_RIGHT.pkl`.
//!
//! ```text
//! cargo run --release -p grasptta-mano --example pose_hand -- /tmp/hand.obj [HAND.safetensors]
//! ```
//! The pose curls every finger by the same amount of the first five PCA components, in f64.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use grasptta_mano::{format, LayerOptions, ManoLayer, ManoParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().ok_or("usage: pose_hand OUT.obj [HAND]")?);
    let hand = args.next().map(PathBuf::from);
    let model = format::load_hand(hand.as_deref())?;
    let dev = Device::Cpu;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F64, &dev)?;

    // One hand: mean shape, a pose on the first five PCA components, 10 cm up.
    let mut params = ManoParams::zeros(
        1,
        model.num_betas,
        LayerOptions::reference().pose_space,
        DType::F64,
        &dev,
    )?;
    let mut pca = vec![0.0f64; 45];
    pca[..5].copy_from_slice(&[1.0, -0.5, 0.8, 0.3, -0.2]);
    params.hand_pose = Tensor::from_vec(pca, (1, 45), &dev)?;
    params.transl = Tensor::new(&[[0.0f64, 0.1, 0.0]], &dev)?;

    let output = layer.forward(&params)?;
    let joints = output.joints.dims().to_vec();
    let mesh = output.to_meshes(layer.faces())?.remove(0);
    grasptta_geometry::io::write_mesh(&out, &mesh, None)?;
    println!(
        "{}: {} vertices, {} triangles, joints {joints:?} (metres) -> {}",
        model.name,
        mesh.vertices.len(),
        mesh.triangles.len(),
        out.display()
    );
    Ok(())
}
