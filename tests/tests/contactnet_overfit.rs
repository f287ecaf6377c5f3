//! ContactNet must be able to learn from the hand: shown four different grasps of each of two
//! objects, the hand-reading variant fits their contact maps far better than any map that
//! depends on the object alone can, and the object-only variant cannot. From scratch on the
//! generated sets (docs/training.md, "Table 3") ContactNet learns slowly (two of the three
//! variants were still near the mean map after four epochs); this says that the network can
//! use the hand at all, so that slowness is not a hand input that never reaches the head.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use grasptta_contactnet::{contact_loss, ContactNet, ContactNetConfig, Variant};
use grasptta_dataset::batches::to_batch;
use grasptta_dataset::objects::Split;
use grasptta_dataset::shards::{Grasp, GraspSet};
use grasptta_pointnet::training::{seeded_init, GraspBatch};
use grasptta_tests::{fit_handful, small_pointnet};

const POINTS: usize = 256;
const OBJECTS: usize = 2;
const PER_OBJECT: usize = 4;
/// Adam steps per fit (200 reach only 0.30 of the bound, 300 reach 0.14).
const STEPS: usize = 300;

/// `PER_OBJECT` training grasps of each of the first `OBJECTS` objects of data/grasps that have
/// that many (centred frame, as ContactNet trains), in object order.
fn grasps() -> Vec<Grasp> {
    let set = GraspSet::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/grasps")).unwrap();
    let all = set.read_split(Split::Train).unwrap();
    let mut ids: Vec<u32> = all.iter().map(|g| g.object_id).collect();
    ids.dedup();
    let chosen: Vec<u32> = ids
        .into_iter()
        .filter(|&id| all.iter().filter(|g| g.object_id == id).count() >= PER_OBJECT)
        .take(OBJECTS)
        .collect();
    assert_eq!(
        chosen.len(),
        OBJECTS,
        "data/grasps has too few objects with {PER_OBJECT} grasps"
    );
    chosen
        .iter()
        .flat_map(|&id| all.iter().filter(move |g| g.object_id == id).take(PER_OBJECT).cloned())
        .collect()
}

/// Squared error of the best map that depends on the object alone: each point's mean over the
/// grasps of its object. An object-only network sees the same input for those grasps, so it
/// can do no better on them.
fn object_only_bound(batch: &GraspBatch) -> f64 {
    let maps = batch.contact.to_vec2::<f32>().unwrap();
    let mut sum = 0.0;
    for group in maps.chunks(PER_OBJECT) {
        for p in 0..POINTS {
            let mean = group.iter().map(|m| m[p] as f64).sum::<f64>() / group.len() as f64;
            sum += group.iter().map(|m| (m[p] as f64 - mean).powi(2)).sum::<f64>();
        }
    }
    sum / (maps.len() * POINTS) as f64
}

/// Squared error of `variant` on the batch after `steps` Adam steps on it (lr 1e-3, the last
/// third 2.5e-4), BatchNorm on the batch's own statistics.
fn fitted_error(variant: Variant, batch: &GraspBatch, steps: usize) -> f64 {
    let dev = Device::Cpu;
    let config = ContactNetConfig {
        variant,
        object: small_pointnet(4),
        hand: (variant != Variant::ObjectOnly).then(|| small_pointnet(3)),
        head: vec![128, 64],
        object_points: POINTS,
        hand_points: 778,
    };
    let vars = VarMap::new();
    let net = ContactNet::new(VarBuilder::from_varmap(&vars, DType::F32, &dev), &config).unwrap();
    seeded_init(&vars, 0).unwrap();
    let object = batch.object_points().unwrap();
    let loss = |net: &ContactNet| -> Tensor {
        contact_loss(
            &net.forward_t(&object, Some(&batch.hand), true).unwrap(),
            &batch.contact,
        )
        .unwrap()
    };
    fit_handful(&vars, steps, |_| loss(&net));
    loss(&net).to_scalar::<f32>().unwrap() as f64
}

#[test]
fn contactnet_learns_the_map_from_the_hand() {
    let grasps = grasps();
    let batch = to_batch(&grasps, &(0..grasps.len()).collect::<Vec<_>>(), POINTS, &Device::Cpu).unwrap();
    let bound = object_only_bound(&batch);
    assert!(bound > 1e-3, "the chosen grasps' maps barely differ ({bound:.5})");
    let paper = fitted_error(Variant::Paper, &batch, STEPS);
    let object_only = fitted_error(Variant::ObjectOnly, &batch, STEPS);
    println!("object-only bound {bound:.5}; fitted: paper {paper:.5}, object-only {object_only:.5}");
    assert!(
        paper < 0.3 * bound,
        "the paper variant fits to {paper:.5}, the object alone allows {bound:.5}"
    );
    assert!(
        object_only > 0.95 * bound,
        "the object-only variant fits to {object_only:.5}, below the object-alone bound {bound:.5}: the hand leaks in"
    );
}
