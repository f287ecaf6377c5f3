//! Grasp-set pieces that need a hand model: moving a grasp keeps its MANO parameters true.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use grasptta_dataset::batches::{random_motion, transform};
use grasptta_dataset::shards::{Grasp, HandRef};
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel, ManoParams};
use grasptta_metrics::GraspMetrics;
use rand::{Rng, SeedableRng};

fn hand() -> ManoModel {
    grasptta_mano::format::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates/mano/data/procedural_right.safetensors"),
    )
    .unwrap()
}

fn vertices(layer: &ManoLayer, params: &[f32; 61]) -> Vec<[f32; 3]> {
    let v = Tensor::from_slice(params, (1, 61), &Device::Cpu)
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap();
    let out = layer.forward(&ManoParams::from_reference_vector(&v).unwrap()).unwrap();
    out.to_meshes(layer.faces()).unwrap().remove(0).vertices
}

#[test]
fn a_moved_grasp_keeps_parameters_that_give_its_hand() {
    let model = hand();
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F64, &Device::Cpu).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for full in [true, false] {
        let mut params = [0f32; 61];
        for p in params.iter_mut() {
            *p = rng.random_range(-0.8..0.8);
        }
        for t in &mut params[58..61] {
            *t *= 0.1;
        }
        let hand_vertices = vertices(&layer, &params);
        let mut grasp = Grasp {
            object_id: 0,
            object_points: vec![[0.01, 0.02, 0.03]; 4],
            object_normals: Vec::new(),
            object_scale: 0.1,
            mano_params: params,
            hand_vertices,
            contact_map: vec![0.5; 4],
            metrics: GraspMetrics {
                contact: true,
                ..GraspMetrics::default()
            },
        };
        let motion = random_motion(&mut rng, full, 0.05);
        let (rotation, translation) = (motion.rotation, motion.translation);
        let before = grasp.clone();
        transform(&mut grasp, &model, &motion);
        let again = vertices(&layer, &grasp.mano_params);
        let moved = |p: [f32; 3]| -> [f32; 3] {
            [0, 1, 2]
                .map(|r| (0..3).map(|c| rotation[3 * r + c] * p[c] as f64).sum::<f64>() as f32 + translation[r] as f32)
        };
        for ((a, b), c) in again.iter().zip(&grasp.hand_vertices).zip(&before.hand_vertices) {
            let m = moved(*c);
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 2e-5, "parameters give {a:?}, moved vertex {b:?}");
                assert!((b[k] - m[k]).abs() < 1e-6);
            }
        }
        let (p, m) = (grasp.object_points[0], moved(before.object_points[0]));
        assert!((0..3).all(|k| (p[k] - m[k]).abs() < 1e-6), "{p:?} vs {m:?}");
        assert_eq!(grasp.contact_map, before.contact_map);
        assert_eq!(
            &grasp.mano_params[13..58],
            &before.mano_params[13..58],
            "finger pose unchanged"
        );
    }
}

#[test]
fn the_hand_reference_is_the_sha256_of_the_bundled_file() {
    // The committed file is the model's canonical bytes, so a set made with the default hand
    // names it by the digest `sha256sum crates/mano/data/procedural_right.safetensors` prints.
    use sha2::Digest;
    let bytes =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates/mano/data/procedural_right.safetensors"))
            .unwrap();
    let r = HandRef::of(&grasptta_mano::format::from_bytes(&bytes).unwrap()).unwrap();
    let digest: String = sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(r.name, "procedural_right");
    assert_eq!(r.sha256, digest);
}

#[test]
fn synthesised_grasps_pass_the_filter_and_their_parameters_give_their_hands() {
    use grasptta_dataset::objects::{generate, Family};
    use grasptta_dataset::synth::{synthesize, SynthConfig};
    use grasptta_metrics::{MetricsConfig, ObjectContext};
    let model = hand();
    let object = generate(Family::Cylinder, 3);
    let ctx = ObjectContext::new(&object, MetricsConfig::default()).unwrap();
    let config = SynthConfig {
        candidates: 8,
        iterations: 80,
        ..SynthConfig::default()
    };
    let r = synthesize(&object, &ctx, &model, &config, 5).unwrap();
    assert!(!r.grasps.is_empty(), "no grasp of {} candidates passed", r.candidates);
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F64, &Device::Cpu).unwrap();
    // A separately built context (other surface sample seed) re-measures each grasp.
    let check = ObjectContext::new(
        &object,
        MetricsConfig {
            seed: 9,
            ..MetricsConfig::default()
        },
    )
    .unwrap();
    for g in &r.grasps {
        let again = vertices(&layer, &g.mano_params);
        for (a, b) in again.iter().zip(&g.hand.vertices) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-4), "{a:?} vs {b:?}");
        }
        let m = check.evaluate(&g.hand, Some(&model.fingers)).unwrap();
        let fingers = m.fingers.clone().unwrap();
        assert!(
            fingers.len() >= 3 && fingers.iter().any(|f| f == "thumb"),
            "{fingers:?}"
        );
        assert!(
            m.penetration_depth_cm < 0.5 && m.penetration_volume_cm3.solid < 2.0,
            "{m:?}"
        );
        assert!(m.simulation_displacement_cm < 2.0, "{m:?}");
    }
    // Kept grasps are distinct: joint RMS distance of at least 1.5 cm between any two.
    for (i, a) in r.grasps.iter().enumerate() {
        for b in &r.grasps[i + 1..] {
            let (ja, jb) = (model.joints_of(&a.hand.vertices), model.joints_of(&b.hand.vertices));
            let ms: f32 = ja
                .iter()
                .zip(&jb)
                .map(|(p, q)| (0..3).map(|k| (100.0 * (p[k] - q[k])).powi(2)).sum::<f32>())
                .sum::<f32>()
                / 21.0;
            assert!(ms.sqrt() >= 1.5, "{}", ms.sqrt());
        }
    }
    // The same seed plans the same grasps.
    let again = synthesize(&object, &ctx, &model, &config, 5).unwrap();
    assert_eq!(again.grasps.len(), r.grasps.len());
    assert_eq!(again.grasps[0].mano_params, r.grasps[0].mano_params);

    // Settings out of range, and a hand without the contact-prior regions, are refused with
    // the field or the set named (they were silently changed, or panicked).
    for (bad, name) in [
        (
            SynthConfig {
                candidates: 0,
                ..config.clone()
            },
            "candidates",
        ),
        (
            SynthConfig {
                w_penetration: -1.0,
                ..config.clone()
            },
            "w_penetration",
        ),
        (
            SynthConfig {
                energy_points: usize::MAX,
                ..config.clone()
            },
            "energy_points",
        ),
    ] {
        let e = synthesize(&object, &ctx, &model, &bad, 5).err().unwrap().to_string();
        assert!(e.contains(name) && e.contains("must be in"), "{e}");
    }
    let mut no_palm = model.clone();
    no_palm.regions.remove("palm");
    let e = synthesize(&object, &ctx, &no_palm, &config, 5)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("region.palm"), "{e}");
}

/// Mean over the 15 finger joints of each joint's rotation angle (degrees) of reference 61-D
/// parameters: the PCA coefficients (flat hand mean) through the model's basis.
fn mean_joint_angle_deg(model: &grasptta_mano::ManoModel, params: &[f32; 61]) -> f64 {
    let c = &params[13..58];
    let pose: Vec<f64> = (0..45)
        .map(|j| (0..45).map(|i| c[i] as f64 * model.hands_components[45 * i + j]).sum())
        .collect();
    pose.chunks(3)
        .map(|r| (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt().to_degrees())
        .sum::<f64>()
        / 15.0
}

/// The synthesiser's kept grasps curl their fingers round the object (docs/data.md: fingers
/// laid straight along it were the bundled set's commonest fault, mean joint angle 28–30°
/// against 40–65° in the wrap posture). Started a third of the way into the posture, as it
/// was, the same objects give 26° and fail.
#[test]
fn synthesised_fingers_curl_round_the_object() {
    use grasptta_dataset::objects::{generate, Family};
    use grasptta_dataset::synth::{synthesize, SynthConfig};
    use grasptta_metrics::{MetricsConfig, ObjectContext};
    let model = hand();
    let config = SynthConfig::default();
    let mut angles = Vec::new();
    for (family, seed) in [(Family::Cylinder, 3), (Family::Bottle, 4), (Family::Box, 5)] {
        let object = generate(family, seed);
        let ctx = ObjectContext::new(&object, MetricsConfig::default()).unwrap();
        let r = synthesize(&object, &ctx, &model, &config, seed).unwrap();
        angles.extend(r.grasps.iter().map(|g| mean_joint_angle_deg(&model, &g.mano_params)));
    }
    let mean = angles.iter().sum::<f64>() / angles.len() as f64;
    eprintln!("{} grasps, mean finger-joint angle {mean:.1}°", angles.len());
    assert!(angles.len() >= 6, "only {} grasps kept", angles.len());
    assert!(
        mean > 36.0,
        "kept grasps' fingers are nearly straight: mean joint angle {mean:.1}°"
    );
}

#[test]
fn the_bundled_grasp_set_is_what_its_manifest_says() {
    use grasptta_dataset::objects::Split;
    use grasptta_dataset::shards::GraspSet;
    use grasptta_dataset::synth::Acceptance;
    let model = hand();
    let set = GraspSet::open(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/grasps")).unwrap();
    assert_eq!(
        set.manifest.hand,
        HandRef::of(&model).unwrap(),
        "made with the bundled hand"
    );
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F64, &Device::Cpu).unwrap();
    let accept = Acceptance::default();
    let mut total = 0;
    for split in [Split::Train, Split::Val, Split::Test, Split::OutOfDomain] {
        let grasps = set.read_split(split).unwrap();
        let name = serde_json::to_value(split).unwrap();
        let listed = set.manifest.splits.get(name.as_str().unwrap()).copied().unwrap_or(0);
        assert_eq!(grasps.len(), listed, "{split:?}");
        for (i, g) in grasps.iter().enumerate() {
            assert_eq!(set.manifest.objects[g.object_id as usize].split, split);
            assert!(accept.accepts(&g.metrics), "{:?}", g.metrics);
            if i % 10 == 0 {
                let v = vertices(&layer, &g.mano_params);
                assert!(v
                    .iter()
                    .zip(&g.hand_vertices)
                    .all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-4)));
            }
        }
        total += grasps.len();
    }
    assert!(total >= 200, "{total} grasps");
    // No training object is of the held-out family.
    assert!(set
        .manifest
        .objects
        .iter()
        .all(|o| (o.family.as_deref() == Some("torus")) == (o.split == Split::OutOfDomain)));
}

#[test]
fn ho3d_frames_convert_to_the_numpy_hands_in_the_object_frame() {
    use grasptta_dataset::ho3d::convert;
    use grasptta_dataset::objects::Split;
    use grasptta_dataset::shards::ConvertOptions;
    use grasptta_dataset::shards::GraspSet;
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let model = grasptta_mano::import::import_pickle(&fixtures.join("mano/fake_MANO_RIGHT.pkl"), None).unwrap();
    let root = fixtures.join("ho3d/root");
    let out = std::env::temp_dir().join(format!("grasptta-ho3d-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let options = ConvertOptions {
        split: "train".into(),
        every: 1,
        points: 300,
        per_shard: 2,
    };
    let manifest = convert(&root, &root.join("models"), &model, &out, &options, &|_, _| {}).unwrap();
    assert_eq!(manifest.splits["test"], 3, "the frame without a hand is skipped");
    assert_eq!(manifest.objects.len(), 2);
    let set = GraspSet::open(&out).unwrap();
    let grasps = set.read_split(Split::Test).unwrap();
    let expected = Tensor::read_npy(fixtures.join("ho3d/expected_vertices.npy")).unwrap();
    let expected: Vec<Vec<Vec<f64>>> = expected.to_vec3().unwrap();
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F64, &Device::Cpu).unwrap();
    for (g, want) in grasps.iter().zip(&expected) {
        let again = vertices(&layer, &g.mano_params);
        for ((v, w), a) in g.hand_vertices.iter().zip(want).zip(&again) {
            for k in 0..3 {
                assert!((v[k] as f64 - w[k]).abs() < 2e-5, "stored {v:?} vs numpy {w:?}");
                assert!((a[k] - v[k]).abs() < 5e-5, "parameters give {a:?}, stored {v:?}");
            }
        }
        assert_eq!(g.object_points.len(), 300);
    }
    assert_eq!(
        set.manifest.objects[grasps[2].object_id as usize].family.as_deref(),
        Some("011_banana")
    );
    // The procedural hand cannot express MANO poses in its PCA space: refused with the fix.
    let err = convert(&root, &root.join("models"), &hand(), &out, &options, &|_, _| {})
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("grasptta hand import"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn obman_samples_convert_with_the_mano_parameters_that_made_them() {
    use grasptta_dataset::objects::Split;
    use grasptta_dataset::obman::convert;
    use grasptta_dataset::shards::ConvertOptions;
    use grasptta_dataset::shards::GraspSet;
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let model = grasptta_mano::import::import_pickle(&fixtures.join("mano/fake_MANO_RIGHT.pkl"), None).unwrap();
    let root = fixtures.join("obman/root");
    let out = std::env::temp_dir().join(format!("grasptta-obman-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let options = ConvertOptions {
        split: "train".into(),
        every: 1,
        points: 300,
        per_shard: 8,
    };
    let manifest = convert(&root, &root.join("shapenet"), &model, &out, &options, &|_, _| {}).unwrap();
    assert_eq!(manifest.splits["train"], 4);
    // Two ShapeNet models, each met at two scales: four objects.
    assert_eq!(manifest.objects.len(), 4);
    let set = GraspSet::open(&out).unwrap();
    let grasps = set.read_split(Split::Train).unwrap();
    let npz: std::collections::HashMap<String, Tensor> = Tensor::read_npz(fixtures.join("obman/expected.npz"))
        .unwrap()
        .into_iter()
        .collect();
    let want_v: Vec<Vec<Vec<f64>>> = npz["vertices"].to_vec3().unwrap();
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F64, &Device::Cpu).unwrap();
    for (i, g) in grasps.iter().enumerate() {
        for (v, w) in g.hand_vertices.iter().zip(&want_v[i]) {
            assert!((0..3).all(|k| (v[k] as f64 - w[k]).abs() < 1e-5), "{v:?} vs {w:?}");
        }
        // The fitted parameters give the hand back (the object frame).
        let again = vertices(&layer, &g.mano_params);
        for (a, v) in again.iter().zip(&g.hand_vertices) {
            assert!((0..3).all(|k| (a[k] - v[k]).abs() < 1e-4), "{a:?} vs {v:?}");
        }
        // And the shape is the one that made it (vertices were stored as float32).
        let betas: Vec<Vec<f64>> = npz["betas"].to_vec2().unwrap();
        for (got, want) in g.mano_params[..10].iter().zip(&betas[i]) {
            assert!((*got as f64 - want).abs() < 1e-3, "β {got} vs {want}");
        }
        let mesh = grasptta_geometry::io::read_mesh(&set.object_path(g.object_id).unwrap()).unwrap();
        assert!(
            mesh.extent().iter().all(|&e| e < 0.25),
            "scaled to metres: {:?}",
            mesh.extent()
        );
    }
    assert_eq!(set.manifest.objects[0].family.as_deref(), Some("02876657"));
    // The procedural hand does not fit MANO's vertices: refused, saying what to pass.
    let err = convert(&root, &root.join("shapenet"), &hand(), &out, &options, &|_, _| {})
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("grasptta hand import"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn an_ho3d_annotation_that_is_not_a_number_is_refused() {
    // The fixture frame with one value of handTrans made NaN in its raw array bytes.
    let meta = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/ho3d/root/train/BB12/meta/0000.pkl");
    let frame = grasptta_dataset::ho3d::read_meta(&meta)
        .unwrap()
        .expect("an annotated frame");
    let x = frame.hand_trans[0];
    let mut bytes = std::fs::read(&meta).unwrap();
    let patterns: [(Vec<u8>, Vec<u8>); 2] = [
        (x.to_le_bytes().to_vec(), f64::NAN.to_le_bytes().to_vec()),
        ((x as f32).to_le_bytes().to_vec(), f32::NAN.to_le_bytes().to_vec()),
    ];
    let (from, to) = patterns
        .iter()
        .find(|(p, _)| bytes.windows(p.len()).any(|w| w == p.as_slice()))
        .expect("handTrans's first value in the pickle's bytes");
    let at = bytes.windows(from.len()).position(|w| w == from.as_slice()).unwrap();
    bytes[at..at + to.len()].copy_from_slice(to);
    let bad = std::env::temp_dir().join(format!("grasptta-ho3d-nan-{}.pkl", std::process::id()));
    std::fs::write(&bad, &bytes).unwrap();
    let e = grasptta_dataset::ho3d::read_meta(&bad).unwrap_err().to_string();
    std::fs::remove_file(&bad).unwrap();
    assert!(
        e.contains("handTrans") && e.contains("NaN") && e.contains("grasptta-ho3d-nan"),
        "{e}"
    );
}
