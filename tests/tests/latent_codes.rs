//! Posterior codes (`grasptta codes`: `grasptta_train::posterior_codes` and
//! `write_latent_codes`) with the bundled GraspCVAE on the bundled set's validation grasps:
//! each code is its own grasp's (decoded on that grasp's object it gives back the hand that
//! `grasptta score` reconstructs; another grasp's code does not; its object feature is its
//! object's), and a weights file carries them without changing the network.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use grasptta_dataset::batches::{place_grasps, to_batch};
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::GraspSet;
use grasptta_grasp_cvae::{GraspCvae, LatentCodes};
use grasptta_mano::{format, LayerOptions, ManoLayer};
use grasptta_pointnet::{Checkpoint, ObjectFrame};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn each_posterior_code_gives_back_its_own_grasp_and_the_weights_file_keeps_them() {
    let (weights, data) = (
        root().join("crates/grasptta/weights/cvae.safetensors"),
        root().join("data/grasps"),
    );
    let (model, dev, n) = (format::load_hand(None).unwrap(), Device::Cpu, 1024);
    // Batches of 2 for the split's 3 grasps: a full batch and a part one.
    let codes =
        grasptta_train::posterior_codes(&weights, std::slice::from_ref(&data), Split::Val, &model, n, 2, &dev).unwrap();

    // The same grasps placed as training places them, decoded from the codes one grasp at a time.
    let ckpt = Checkpoint::read(&weights).unwrap();
    let (net, _vars) = GraspCvae::from_checkpoint(&ckpt, &dev).unwrap();
    let mut grasps = GraspSet::open(&data).unwrap().read_split(Split::Val).unwrap();
    place_grasps(&mut grasps, &model, ObjectFrame::of_checkpoint(&ckpt).unwrap(), n);
    assert_eq!(codes.codes.dims(), [grasps.len(), net.config().latent]);
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev).unwrap();
    let rms_cm = |net: &GraspCvae, shift: usize| -> f64 {
        let mut sum = 0.0;
        for i in 0..grasps.len() {
            let b = to_batch(&grasps, &[i], n, &dev).unwrap();
            let code = codes.codes.narrow(0, (i + shift) % grasps.len(), 1).unwrap();
            let hand = layer
                .forward(&net.sample(&b.object_points().unwrap(), &code).unwrap())
                .unwrap()
                .vertices;
            let sq: f64 = (hand - &b.hand)
                .unwrap()
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap() as f64;
            sum += 3.0 * sq;
        }
        100.0 * (sum / grasps.len() as f64).sqrt()
    };
    // Each code's object feature is its grasp's object encoded alone.
    for i in 0..grasps.len() {
        let object = to_batch(&grasps, &[i], n, &dev).unwrap().object_points().unwrap();
        let want: Vec<f32> = net
            .object_feature(&object, false)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let got: Vec<f32> = codes.features.get(i).unwrap().to_vec1().unwrap();
        assert!(
            got.iter()
                .zip(&want)
                .all(|(g, w)| (g - w).abs() <= 1e-5 * (1.0 + w.abs())),
            "grasp {i}'s object feature"
        );
    }
    let own = rms_cm(&net, 0);
    let other = rms_cm(&net, 1);
    let score = grasptta_train::score(
        &weights,
        &[data],
        Split::Val,
        &model,
        grasptta_train::PointCounts::network(n),
        8,
        &dev,
    )
    .unwrap();
    let recon = score.values.iter().find(|(k, _)| k == "recon_cm").unwrap().1;
    eprintln!(
        "{} codes: own {own:.3} cm (score's recon {recon:.3}), the next grasp's {other:.3} cm",
        grasps.len()
    );
    // score's recon_cm is the RMS over all vertices of all grasps of the posterior mean's hand.
    assert!(
        (own - recon).abs() < 1e-3 * recon,
        "own codes {own:.4} cm against score's {recon:.4}"
    );
    assert!(
        other > 3.0 * own,
        "another grasp's code fits as well: {other:.3} against {own:.3} cm"
    );

    let out = std::env::temp_dir().join(format!("grasptta_codes_{}.safetensors", std::process::id()));
    grasptta_train::write_latent_codes(&weights, &codes, &out).unwrap();
    let read = Checkpoint::read(&out).unwrap();
    assert_eq!(read.metadata, ckpt.metadata, "the metadata (object frame) is kept");
    let (carried, _vars) = GraspCvae::from_checkpoint(&read, &dev).unwrap();
    let back = carried.latent_codes().expect("the written weights carry codes");
    let same = |a: &Tensor, b: &Tensor| {
        a.flatten_all().unwrap().to_vec1::<f32>().unwrap() == b.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    // Features are stored as f16 (half the file), codes as they are.
    let f16 = codes
        .features
        .to_dtype(DType::F16)
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap();
    assert!(
        same(&back.codes, &codes.codes) && same(&back.features, &f16),
        "the codes came back changed"
    );
    // The bundled weights carry their own training grasps' codes (docs/training.md).
    let bundled = net.latent_codes().expect("the bundled weights carry codes");
    assert_eq!(bundled.codes.dims(), [5796, net.config().latent]);
    assert_eq!(rms_cm(&carried, 0), own, "the network changed with its codes");
    let bad = |codes: Tensor, features: Tensor| {
        grasptta_train::write_latent_codes(&weights, &LatentCodes { codes, features }, &out).is_err()
    };
    let latent = net.config().latent;
    assert!(
        bad(codes.codes.narrow(1, 1, latent - 1).unwrap(), codes.features.clone()),
        "codes of the wrong width"
    );
    let feature = net.config().object.global();
    assert!(
        bad(codes.codes.clone(), codes.features.narrow(1, 1, feature - 1).unwrap()),
        "features of the wrong width"
    );
    assert!(
        bad(
            Tensor::full(f32::NAN, codes.codes.dims(), &dev).unwrap(),
            codes.features.clone()
        ),
        "codes that are not numbers"
    );
    assert!(
        bad(
            codes.codes.clone(),
            Tensor::full(f32::INFINITY, codes.features.dims(), &dev).unwrap()
        ),
        "features that are not numbers"
    );
    std::fs::remove_file(&out).unwrap();
}
