//! The shipped default weights (`crates/grasptta/weights/`, made by `grasptta train … --preset default`,
//! docs/training.md): on held-out objects — the test split of the bundled set, never trained on —
//! GraspCVAE grasps decoded from the prior touch their objects more often than those of the
//! same network untrained and penetrate them less deep than the weights before the prior depth
//! term did, and ContactNet's errors on the ground-truth contact maps are below half the best
//! constant map's (squared error, against their mean) and below the paper's 0.090 (absolute
//! error).

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_contactnet::ContactNet;
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::{Grasp, GraspSet};
use grasptta_grasp_cvae::{prior_latents, GraspCvae};
use grasptta_mano::{format, LayerOptions, ManoLayer};
use grasptta_metrics::{MetricsConfig, ObjectContext};
use grasptta_pointnet::{training::seeded_init, Checkpoint, ObjectFrame, ObjectPoints};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The mesh of every held-out object of the bundled set.
fn held_out(set: &GraspSet) -> Vec<PathBuf> {
    let mut ids: Vec<u32> = set
        .read_split(Split::Test)
        .unwrap()
        .iter()
        .map(|g| g.object_id)
        .collect();
    ids.sort();
    ids.dedup();
    ids.into_iter().map(|id| set.object_path(id).unwrap()).collect()
}

/// Fraction of `k` prior grasps per object that are in contact, and their mean penetration
/// depth (cm); each object is placed in `frame` (the weights') with `n` points.
fn prior_grasps(
    net: &GraspCvae,
    frame: ObjectFrame,
    layer: &ManoLayer,
    objects: &[PathBuf],
    n: usize,
    k: usize,
) -> (f64, f64) {
    let (mut contact, mut depth, mut count) = (0usize, 0.0, 0usize);
    for (i, path) in objects.iter().enumerate() {
        let mesh = grasptta_geometry::io::read_mesh(path).unwrap();
        let placed = frame.place(&mesh, n, i as u64, DType::F32, &Device::Cpu).unwrap();
        let z = prior_latents(k, net.config().latent, i as u64, &Device::Cpu).unwrap();
        let params = net.sample(&placed.points.repeat(k).unwrap(), &z).unwrap();
        let hands = layer.forward(&params).unwrap();
        let ctx = ObjectContext::new(&placed.mesh, MetricsConfig::default()).unwrap();
        for hand in hands.to_meshes(layer.faces()).unwrap() {
            let m = ctx.evaluate(&hand, None).unwrap();
            contact += m.contact as usize;
            depth += m.penetration_depth_cm;
            count += 1;
        }
    }
    (contact as f64 / count as f64, depth / count as f64)
}

#[test]
fn prior_grasps_of_the_default_cvae_touch_held_out_objects() {
    let model =
        format::from_bytes(&std::fs::read(root().join("crates/mano/data/procedural_right.safetensors")).unwrap())
            .unwrap();
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &Device::Cpu).unwrap();
    let set = GraspSet::open(&root().join("data/grasps")).unwrap();
    let objects = held_out(&set);
    assert!(objects.len() >= 3, "{} held-out objects", objects.len());
    let ckpt = Checkpoint::read(&root().join("crates/grasptta/weights/cvae.safetensors")).unwrap();
    let (trained, _) = GraspCvae::from_checkpoint(&ckpt, &Device::Cpu).unwrap();
    let frame = ObjectFrame::of_checkpoint(&ckpt).unwrap();
    let n = 1024;
    let (contact, depth) = prior_grasps(&trained, frame, &layer, &objects, n, 8);
    // The same architecture, untrained (PyTorch's initialisation, seeded).
    let vm = VarMap::new();
    let untrained = GraspCvae::new(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu), trained.config()).unwrap();
    seeded_init(&vm, 0).unwrap();
    let (contact0, depth0) = prior_grasps(&untrained, frame, &layer, &objects, n, 8);
    eprintln!("contact ratio {contact:.2} (untrained {contact0:.2}), depth {depth:.2} cm (untrained {depth0:.2})");
    assert!(
        contact >= 0.9,
        "only {:.0} % of prior grasps touch their object",
        contact * 100.0
    );
    assert!(
        contact >= contact0 + 0.15,
        "trained {contact:.2} vs untrained {contact0:.2}"
    );
    // The shipped weights (the 6-D placing network with the twentyfold prior penetration term)
    // reach 0.42 cm; the two before them 0.54 and 0.31 cm, the ones before those 1.29 cm, the
    // first weights (a fist through the object) 2.63 cm, this network untrained 0.23 cm (its
    // hands mostly miss the object: 42 % touch).
    assert!(depth < 0.5, "prior grasps penetrate {depth:.2} cm deep on average");
}

#[test]
fn the_default_contactnet_explains_held_out_contact_maps_better_than_a_constant() {
    let set = GraspSet::open(&root().join("data/grasps")).unwrap();
    let grasps = set.read_split(Split::Test).unwrap();
    let ckpt = Checkpoint::read(&root().join("crates/grasptta/weights/contactnet.safetensors")).unwrap();
    let (net, _) = ContactNet::from_checkpoint(&ckpt, &Device::Cpu).unwrap();
    let n = 1024;
    let b = grasps.len();
    let stack = |f: &dyn Fn(&Grasp) -> Vec<f32>, shape: &[usize]| {
        Tensor::from_vec(grasps.iter().flat_map(f).collect::<Vec<f32>>(), shape, &Device::Cpu).unwrap()
    };
    let points = stack(
        &|g| g.object_points[..n].iter().flatten().copied().collect(),
        &[b, n, 3],
    );
    let hand = stack(&|g| g.hand_vertices.iter().flatten().copied().collect(), &[b, 778, 3]);
    let gt = stack(&|g| g.contact_map[..n].to_vec(), &[b, n]);
    let scale = stack(&|g| vec![g.object_scale], &[b]);
    let pred = net
        .forward_t(&ObjectPoints::new(points, scale).unwrap(), Some(&hand), false)
        .unwrap();
    let err = |p: &Tensor, sq: bool| {
        let d = (p - &gt).unwrap();
        let d = if sq { d.sqr().unwrap() } else { d.abs().unwrap() };
        d.mean_all().unwrap().to_scalar::<f32>().unwrap()
    };
    // The best constant maps: the mean under squared error (what ContactNet is trained on),
    // the median under absolute error (what the paper's Table 3 reports).
    let mean = gt.mean_all().unwrap().broadcast_as((b, n)).unwrap();
    let mut all: Vec<f32> = gt.flatten_all().unwrap().to_vec1().unwrap();
    all.sort_by(f32::total_cmp);
    let median = Tensor::full(all[all.len() / 2], (b, n), &Device::Cpu).unwrap();
    let (mse, mse0) = (err(&pred, true), err(&mean, true));
    let (mae, mae0) = (err(&pred, false), err(&median, false));
    eprintln!(
        "contact maps: squared error {mse:.4} (mean map {mse0:.4}, R² {:.2}), absolute error {mae:.4} (median map {mae0:.4})",
        1.0 - mse / mse0,
    );
    // The shipped weights reach 0.0184 / 0.0787 against 0.0436 / 0.1324 on the bundled set of
    // 2026-12-15 (curled fingers; 0.0138 / 0.0669 on the earlier straight-fingered one they were
    // trained beside; the paper's absolute error: 0.090); the bounds leave room for rounding,
    // not for a weaker network.
    // `grasptta score` (the training crate's evaluation pass, batched differently) must report
    // the same four numbers.
    let score = grasptta_train::score(
        &root().join("crates/grasptta/weights/contactnet.safetensors"),
        &[root().join("data/grasps")],
        Split::Test,
        &format::load_hand(None).unwrap(),
        grasptta_train::PointCounts::network(n),
        8,
        &Device::Cpu,
    )
    .unwrap();
    let scored = |name: &str| score.values.iter().find(|(k, _)| k == name).unwrap().1;
    for (name, here) in [
        ("loss", mse),
        ("mae", mae),
        ("mean_map_loss", mse0),
        ("median_map_mae", mae0),
    ] {
        let there = scored(name);
        assert!(
            (there - here as f64).abs() < 1e-5,
            "score's {name} {there:.6} against {here:.6}"
        );
    }
    assert!(
        mse < 0.5 * mse0,
        "ContactNet's squared error {mse:.4} is not below half the mean map's {mse0:.4}"
    );
    assert!(
        mae < 0.09 && mae < 0.6 * mae0,
        "ContactNet's absolute error {mae:.4} is not below 0.09 and 0.6 × the median map's {mae0:.4}"
    );
}
