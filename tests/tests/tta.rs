//! Test-time adaptation (grasptta-tta): the momentum SGD against PyTorch's, L_TTA's gradients
//! against central differences, and the properties each mode promises.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use grasptta_contactnet::{ContactNet, ContactNetConfig};
use grasptta_geometry::query::MeshQuery;
use grasptta_grasp_cvae::{prior_latents, CvaeConfig, GraspCvae, LatentCodes};
use grasptta_mano::{format, LayerOptions, ManoLayer, ManoModel, ManoParams, PoseSpace};
use grasptta_pointnet::training::seeded_init;
use grasptta_pointnet::{Checkpoint, ObjectFrame, ObjectPoints, PlacedObject, PointNetConfig};
use grasptta_tta::{
    tta_loss, Adapter, DepthTargets, Latents, Mode, Networks, Selection, SgdMomentum, Target, TtaConfig, TtaWeights,
    CODE_NEIGHBOURS,
};

fn fixture(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(path)
}

/// A small PointNet so that the tests run in seconds.
fn tiny_pointnet(channels: usize) -> PointNetConfig {
    PointNetConfig {
        channels,
        stn: true,
        stn_channels: 3,
        stn_widths: [8, 16, 32],
        stn_fc: [16, 8],
        widths: [8, 16, 32],
    }
}

/// Seeded tiny networks in `dtype` (their VarMaps keep them alive).
struct Tiny {
    cvae: GraspCvae,
    cvae_vars: VarMap,
    contactnet: ContactNet,
    contactnet_vars: VarMap,
}

fn tiny(dtype: DType) -> Tiny {
    let dev = Device::Cpu;
    let cvae_vars = VarMap::new();
    let config = CvaeConfig {
        object: tiny_pointnet(4),
        hand: tiny_pointnet(3),
        encoder: vec![32, 16],
        latent: 8,
        decoder: vec![32, 16],
        params: 61,
    };
    let cvae = GraspCvae::new(VarBuilder::from_varmap(&cvae_vars, dtype, &dev), &config).unwrap();
    seeded_init(&cvae_vars, 1).unwrap();
    let contactnet_vars = VarMap::new();
    let cn_config = ContactNetConfig {
        object: tiny_pointnet(4),
        hand: Some(tiny_pointnet(3)),
        head: vec![16, 8],
        object_points: 128,
        ..ContactNetConfig::default_preset()
    };
    let contactnet = ContactNet::new(VarBuilder::from_varmap(&contactnet_vars, dtype, &dev), &cn_config).unwrap();
    seeded_init(&contactnet_vars, 2).unwrap();
    // The decoder's last layer scaled down so that the random hands sit near the object.
    let data = cvae_vars.data().lock().unwrap();
    for (name, var) in data.iter() {
        if name.starts_with("cvae.decoder.MLP.L2") {
            var.set(&(var.as_tensor() * 0.05).unwrap()).unwrap();
        }
    }
    drop(data);
    Tiny {
        cvae,
        cvae_vars,
        contactnet,
        contactnet_vars,
    }
}

impl Tiny {
    /// The cascade's networks: these two with the hand's `layer` and contact-prior `prior`.
    fn networks<'a>(&'a self, layer: &'a ManoLayer, prior: &'a [u32]) -> Networks<'a> {
        Networks {
            cvae: &self.cvae,
            cvae_vars: &self.cvae_vars,
            contactnet: &self.contactnet,
            layer,
            prior,
        }
    }
}

/// The bundled hand's layer in `dtype` and its contact-prior vertex ids.
fn hand_layer(dtype: DType) -> (ManoLayer, Vec<u32>) {
    let model = hand();
    let layer = ManoLayer::new(&model, LayerOptions::reference(), dtype, &Device::Cpu).unwrap();
    (layer, model.contact_prior_vertices())
}

fn hand() -> ManoModel {
    format::load_hand(None).unwrap()
}

/// A fixture mesh placed in the networks' frame, `n` points drawn with `seed`.
fn placed(name: &str, n: usize, seed: u64, dtype: DType) -> PlacedObject {
    let mesh = grasptta_geometry::io::read_mesh(&fixture(&format!("objects/{name}"))).unwrap();
    ObjectFrame::Centred.place(&mesh, n, seed, dtype, &Device::Cpu).unwrap()
}

fn object(name: &str, n: usize, seed: u64, dtype: DType) -> ObjectPoints {
    placed(name, n, seed, dtype).points
}

/// Every variable's values, by name, as f64.
fn snapshot(vars: &VarMap) -> Vec<(String, Vec<f64>)> {
    let data = vars.data().lock().unwrap();
    let mut out: Vec<(String, Vec<f64>)> = data
        .iter()
        .map(|(k, v)| {
            let flat = v.as_tensor().flatten_all().unwrap().to_dtype(DType::F64).unwrap();
            (k.clone(), flat.to_vec1().unwrap())
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn small_config(mode: Mode) -> TtaConfig {
    TtaConfig {
        batch: 4,
        iterations: 3,
        lr: 1e-3,
        translation_m: 0.02,
        ..TtaConfig::paper(mode)
    }
}

fn params_bytes(p: &ManoParams) -> Vec<f32> {
    p.to_reference_vector()
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

#[test]
fn momentum_sgd_follows_torch_optim_sgd() {
    // The function and the trajectory: tests/fixtures/tta/make_sgd_fixture.py (PyTorch).
    let rows: Vec<Vec<f64>> = Tensor::read_npy(fixture("tta/sgd_trajectory.npy"))
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec2()
        .unwrap();
    let dev = Device::Cpu;
    let a = Var::new(&rows[0][..6], &dev).unwrap();
    let b = Var::from_tensor(&Tensor::new(&rows[0][6..], &dev).unwrap().reshape((2, 2)).unwrap()).unwrap();
    let mut opt = SgdMomentum::new(vec![a.clone(), b.clone()], 0.02, 0.8);
    for row in &rows[1..] {
        let (at, bt) = (a.as_tensor(), b.as_tensor());
        let fa = ((at.powf(4.0).unwrap() / 4.0).unwrap() + at.sin().unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let fb = (bt.sqr().unwrap() * bt.neg().unwrap().exp().unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let cross = (at.sum_all().unwrap() * bt.sum_all().unwrap()).unwrap().sqr().unwrap() / 10.0;
        let f = ((fa + fb).unwrap() + cross.unwrap()).unwrap();
        opt.step(&f.backward().unwrap()).unwrap();
        let mut got: Vec<f64> = a.as_tensor().to_vec1().unwrap();
        got.extend(b.as_tensor().flatten_all().unwrap().to_vec1::<f64>().unwrap());
        for (g, w) in got.iter().zip(row) {
            assert!((g - w).abs() < 1e-12, "{got:?} vs torch {row:?}");
        }
    }
}

#[test]
fn tta_loss_gradients_match_central_differences() {
    let nets = tiny(DType::F64);
    let (layer, prior) = hand_layer(DType::F64);
    let lemon = placed("lemon.obj", 128, 3, DType::F64);
    let surface = MeshQuery::new(&lemon.mesh).unwrap();
    let obj = lemon.points.repeat(2).unwrap();
    let z = Tensor::new(
        &[
            [0.3f64, -1.0, 0.5, 0.2, -0.4, 1.1, 0.0, -0.7],
            [1.0, 0.1, -0.3, 0.8, 0.6, -1.2, 0.4, 0.2],
        ],
        &Device::Cpu,
    )
    .unwrap();
    let f_o = nets.cvae.object_feature(&obj, false).unwrap();
    let weights = grasptta_tta::TtaWeights {
        lambda_refine: 0.5,
        lambda_h: 30.0,
        lambda_p: 40.0,
        // T = 0: every hand is pulled, so L_touch's gradient is checked too; these hands
        // also sink into the object, so L_depth's is.
        lambda_touch: 1e3,
        touch_m: 0.0,
        lambda_depth: 50.0,
        ..grasptta_tta::TtaWeights::paper()
    };
    let hands_of = |params: &ManoParams| layer.forward(params).unwrap().vertices;
    let params0 = ManoParams::from_reference_vector(&nets.cvae.decode(&z, &f_o).unwrap()).unwrap();
    // The target is held fixed, as in TTA (ContactNet's map has no gradient).
    let target = nets
        .contactnet
        .contact_map(&obj, &layer.forward(&params0).unwrap())
        .unwrap()
        .normalised()
        .unwrap();
    // L_depth's closest points are held fixed too, found once at the start: their gradient is
    // zero by construction (the squared distance's is 2(v − c) either way), and they come from
    // f32 queries, whose rounding would swamp a central difference if found again each time.
    let hand0 = hands_of(&params0);
    let depth = DepthTargets::new(&[&surface], &hand0, layer.faces(), None).unwrap();
    let loss_of = |hand: &Tensor| -> f64 {
        tta_loss(obj.xyz(), Some(&depth), hand, layer.faces(), &prior, &target, &weights)
            .unwrap()
            .total
            .to_scalar::<f64>()
            .unwrap()
    };
    let terms = tta_loss(
        obj.xyz(),
        Some(&depth),
        &hand0,
        layer.faces(),
        &prior,
        &target,
        &weights,
    )
    .unwrap();
    // Every term is active, so each one's gradient is checked.
    for term in [&terms.refine, &terms.hand_centric, &terms.touch, &terms.depth] {
        assert!(term.to_scalar::<f64>().unwrap() > 0.0);
    }

    // With respect to decoder weights (params0 was decoded with the graph kept).
    let decoder = GraspCvae::decoder_vars(&nets.cvae_vars);
    let grads = terms.total.backward().unwrap();
    let mut checked = 0;
    for (name, var) in &decoder {
        let g: Vec<f64> = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let w0 = var.as_tensor().copy().unwrap();
        let shape = w0.dims().to_vec();
        let flat: Vec<f64> = w0.flatten_all().unwrap().to_vec1().unwrap();
        // The largest gradients of each tensor, where a wrong one would show. The step is
        // small because L_penetr's interior mask and L_H's threshold make the loss piecewise
        // smooth: a larger one crosses a jump now and then.
        let mut order: Vec<usize> = (0..flat.len()).collect();
        order.sort_by(|&i, &j| g[j].abs().partial_cmp(&g[i].abs()).unwrap());
        for &i in order.iter().take(3) {
            let h = 1e-8;
            let eval = |delta: f64| {
                let mut v = flat.clone();
                v[i] += delta;
                var.set(&Tensor::from_vec(v, shape.clone(), &Device::Cpu).unwrap())
                    .unwrap();
                let p = ManoParams::from_reference_vector(&nets.cvae.decode(&z, &f_o).unwrap()).unwrap();
                loss_of(&hands_of(&p))
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            var.set(&w0).unwrap();
            assert!(
                (fd - g[i]).abs() <= 1e-4 * (1.0 + fd.abs()),
                "{name}[{i}]: analytic {} vs central difference {fd}",
                g[i]
            );
            checked += 1;
        }
    }
    assert!(checked >= 6);

    // With respect to the 45 pose coefficients (TTA-optm's variable).
    let pose = Var::from_tensor(&params0.hand_pose).unwrap();
    let with_pose = |p: &Tensor| {
        ManoParams::new(
            params0.betas.clone(),
            params0.global_orient.clone(),
            p.clone(),
            params0.transl.clone(),
            PoseSpace::Pca(45),
        )
        .unwrap()
    };
    let posed = hands_of(&with_pose(pose.as_tensor()));
    let loss = tta_loss(
        obj.xyz(),
        Some(&depth),
        &posed,
        layer.faces(),
        &prior,
        &target,
        &weights,
    )
    .unwrap();
    let g: Vec<Vec<f64>> = loss
        .total
        .backward()
        .unwrap()
        .get(pose.as_tensor())
        .unwrap()
        .to_vec2()
        .unwrap();
    let p0: Vec<Vec<f64>> = params0.hand_pose.to_vec2().unwrap();
    for (b, c) in [(0, 0), (0, 7), (1, 3), (1, 44)] {
        let h = 1e-8;
        let eval = |delta: f64| {
            let mut v = p0.clone();
            v[b][c] += delta;
            loss_of(&hands_of(&with_pose(&Tensor::new(v, &Device::Cpu).unwrap())))
        };
        let fd = (eval(h) - eval(-h)) / (2.0 * h);
        assert!(
            (fd - g[b][c]).abs() <= 1e-4 * (1.0 + fd.abs()),
            "pose [{b}, {c}]: analytic {} vs central difference {fd}",
            g[b][c]
        );
    }
}

#[test]
fn optm_leaves_every_network_weight_bit_identical() {
    let nets = tiny(DType::F32);
    let (layer, prior) = hand_layer(DType::F32);
    let (cvae_before, cn_before) = (snapshot(&nets.cvae_vars), snapshot(&nets.contactnet_vars));
    let mut adapter = Adapter::new(nets.networks(&layer, &prior), small_config(Mode::Optm)).unwrap();
    let out = adapter
        .adapt(&object("lemon.obj", 128, 0, DType::F32), None, 3, 5)
        .unwrap();
    assert_eq!(snapshot(&nets.cvae_vars), cvae_before);
    assert_eq!(snapshot(&nets.contactnet_vars), cn_before);
    // The pose moved, nothing else did.
    let (b, a) = (params_bytes(&out.before), params_bytes(&out.after));
    let changed: Vec<usize> = (0..b.len()).filter(|&i| a[i] != b[i]).map(|i| i % 61).collect();
    assert!(!changed.is_empty(), "optm changed nothing");
    assert!(changed.iter().all(|c| (13..58).contains(c)), "optm changed {changed:?}");
}

#[test]
fn offline_is_order_free_online_is_not_and_seeds_repeat() {
    let nets = tiny(DType::F32);
    let (layer, prior) = hand_layer(DType::F32);
    let networks = || nets.networks(&layer, &prior);
    let (lemon, can) = (
        object("lemon.obj", 128, 0, DType::F32),
        object("soda_can.obj", 128, 0, DType::F32),
    );
    let run = |mode: Mode, first: &ObjectPoints, second: &ObjectPoints| {
        let mut adapter = Adapter::new(networks(), small_config(mode)).unwrap();
        let a = adapter.adapt(first, None, 2, 11).unwrap();
        let b = adapter.adapt(second, None, 2, 11).unwrap();
        adapter.reset().unwrap();
        (a, b)
    };
    let (lemon_first, _) = run(Mode::Offline, &lemon, &can);
    let (_, lemon_second) = run(Mode::Offline, &can, &lemon);
    assert_eq!(params_bytes(&lemon_first.after), params_bytes(&lemon_second.after));
    assert_ne!(
        params_bytes(&lemon_first.after),
        params_bytes(&lemon_first.before),
        "offline TTA did nothing"
    );
    let (online_first, _) = run(Mode::Online, &lemon, &can);
    let (_, online_second) = run(Mode::Online, &can, &lemon);
    assert_eq!(
        params_bytes(&online_first.after),
        params_bytes(&lemon_first.after),
        "first object: no history yet"
    );
    assert_ne!(
        params_bytes(&online_second.after),
        params_bytes(&online_first.after),
        "online kept no history"
    );
    // The grasps before adaptation are the network's as given, whatever was adapted before.
    for (second, mode) in [(&lemon_second, "offline"), (&online_second, "online")] {
        assert_eq!(
            params_bytes(&second.before),
            params_bytes(&lemon_first.before),
            "{mode}: the second object's grasps before TTA came from a decoder adapted to the first"
        );
    }
    // The same seed gives the same bytes; another seed does not.
    let again = run(Mode::Offline, &lemon, &can).0;
    assert_eq!(params_bytes(&again.after), params_bytes(&lemon_first.after));
    let mut adapter = Adapter::new(networks(), small_config(Mode::Offline)).unwrap();
    assert_ne!(
        params_bytes(&adapter.adapt(&lemon, None, 2, 12).unwrap().after),
        params_bytes(&lemon_first.after)
    );
}

#[test]
fn each_grasp_sees_its_own_row_of_a_per_grasp_object_batch() {
    // Grasp 0 of a [lemon, can] batch is grasp 0 of the lemon alone and grasp 1 is grasp 1 of
    // the can alone, before adaptation and after optm (each grasp its own variable; no gradient
    // limit to couple them).
    let nets = tiny(DType::F32);
    let (layer, prior) = hand_layer(DType::F32);
    let (lemon, can) = (
        object("lemon.obj", 128, 0, DType::F32),
        object("soda_can.obj", 128, 0, DType::F32),
    );
    let both = ObjectPoints::cat(&[&lemon, &can]).unwrap();
    for mode in [Mode::None, Mode::Optm] {
        let mut adapter = Adapter::new(nets.networks(&layer, &prior), small_config(mode)).unwrap();
        let mut run = |object: &ObjectPoints| {
            let out = adapter.adapt(object, None, 2, 7).unwrap();
            (params_bytes(&out.before), params_bytes(&out.after))
        };
        let (mixed, alone_lemon, alone_can) = (run(&both), run(&lemon), run(&can));
        for (got, want) in [(&mixed.0, &alone_lemon.0), (&mixed.1, &alone_lemon.1)] {
            assert_eq!(got[..61], want[..61], "{mode:?}: grasp 0 is not the lemon's");
        }
        for (got, want) in [(&mixed.0, &alone_can.0), (&mixed.1, &alone_can.1)] {
            assert_eq!(got[61..], want[61..], "{mode:?}: grasp 1 is not the can's");
        }
        assert_ne!(
            alone_lemon.0[61..],
            alone_can.0[61..],
            "the two objects gave the same grasp"
        );
        let three = ObjectPoints::cat(&[&lemon, &can, &can]).unwrap();
        assert!(adapter.adapt(&three, None, 2, 7).is_err(), "a batch of 3 for 2 grasps");
    }
}

#[test]
fn the_gradient_limit_reaches_the_decoder_steps() {
    let nets = tiny(DType::F32);
    let (layer, prior) = hand_layer(DType::F32);
    let lemon = object("lemon.obj", 128, 0, DType::F32);
    let run = |max_grad_norm: Option<f64>| {
        let config = TtaConfig {
            max_grad_norm,
            ..small_config(Mode::Offline)
        };
        let networks = nets.networks(&layer, &prior);
        let out = Adapter::new(networks, config)
            .unwrap()
            .adapt(&lemon, None, 2, 11)
            .unwrap();
        let (b, a) = (params_bytes(&out.before), params_bytes(&out.after));
        (
            a.clone(),
            b.iter().zip(&a).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max),
        )
    };
    let (free, moved) = run(None);
    // A limit above every gradient changes nothing; one far below them all leaves each step a
    // step of that length, so the grasps hardly move.
    assert_eq!(run(Some(1e30)).0, free);
    let (_, held) = run(Some(1e-9));
    assert!(
        moved > 0.0 && held < 1e-4 * moved,
        "moved {moved} without a limit, {held} with one"
    );
}

#[test]
fn offline_tta_lowers_its_loss_on_a_real_object_with_the_bundled_weights() {
    let dev = Device::Cpu;
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../crates/grasptta/weights");
    let (cvae, cvae_vars) =
        GraspCvae::from_checkpoint(&Checkpoint::read(&weights.join("cvae.safetensors")).unwrap(), &dev).unwrap();
    let (contactnet, _) = ContactNet::from_checkpoint(
        &Checkpoint::read(&weights.join("contactnet.safetensors")).unwrap(),
        &dev,
    )
    .unwrap();
    let (layer, prior) = hand_layer(DType::F32);
    let networks = || Networks {
        cvae: &cvae,
        cvae_vars: &cvae_vars,
        contactnet: &contactnet,
        layer: &layer,
        prior: &prior,
    };
    let config = TtaConfig {
        batch: 8,
        ..TtaConfig::measured(Mode::Offline)
    };
    let placed = placed("lemon.obj", 1024, 0, DType::F32);
    let (lemon, surface) = (&placed.points, MeshQuery::new(&placed.mesh).unwrap());
    let mut adapter = Adapter::new(networks(), config).unwrap();
    assert!(
        adapter.adapt(lemon, None, 4, 0).is_err(),
        "λ_depth > 0 without the mesh must be refused"
    );

    // Where the consistency weighs little, the batch's L_TTA falls, and with it the
    // penetration as L_depth measures it (hand vertices inside the mesh). The paper's L_penetr,
    // over the 1,024 sampled object points inside the hand, need not: on this lemon it rises a
    // little while the depth term halves; the trade is L_TTA's.
    let weak = TtaConfig {
        weights: TtaWeights {
            lambda_refine: 5e-5,
            ..config.weights
        },
        ..config
    };
    let out = Adapter::new(networks(), weak)
        .unwrap()
        .adapt(lemon, Some(&[&surface]), 4, 0)
        .unwrap();
    let (first, last) = (out.losses[0], out.losses[out.losses.len() - 1]);
    assert_eq!(out.losses.len(), config.iterations + 1);
    assert!(last.total < first.total, "λ_O 5e-5: L_TTA {first:?} → {last:?}");
    assert!(last.depth < first.depth, "λ_O 5e-5: L_depth {first:?} → {last:?}");

    // At the preset's λ_O, with its target held (the map of the starting hands), the
    // consistency and the batch's L_TTA fall. With the paper's target, the map of the current
    // hands, the total need not: the target moves with the hand (`generate` on this lemon, 4
    // grasps in a batch of 8, lr 1e-7: the total rose from the first step, and with λ_O = 0 it
    // fell; so it was the target's motion, not the step's length).
    let out = adapter.adapt(lemon, Some(&[&surface]), 4, 0).unwrap();
    let (first, last) = (out.losses[0], out.losses[out.losses.len() - 1]);
    assert!(last.refine < first.refine, "L_refine {first:?} → {last:?}");
    assert!(last.total < first.total, "L_TTA {first:?} → {last:?}");

    // Best selection: recomputed here on the object itself against the held target, no grasp's
    // own L_TTA is higher after TTA than before, and the chosen iterates say where each came from.
    let objects = lemon.repeat(out.before.batch()).unwrap();
    let target = contactnet
        .contact_map(&objects, &layer.forward(&out.before).unwrap())
        .unwrap()
        .normalised()
        .unwrap();
    let own_loss = |params: &ManoParams| -> Vec<f32> {
        let hands = layer.forward(params).unwrap();
        let depth = DepthTargets::new(&[&surface], &hands.vertices, layer.faces(), None).unwrap();
        tta_loss(
            objects.xyz(),
            Some(&depth),
            &hands.vertices,
            layer.faces(),
            &prior,
            &target,
            &config.weights,
        )
        .unwrap()
        .per_sample
        .to_vec1()
        .unwrap()
    };
    let (before, after) = (own_loss(&out.before), own_loss(&out.after));
    assert_eq!(out.chosen.len(), 4);
    for (j, (&b, &a)) in before.iter().zip(&after).enumerate() {
        assert!(out.chosen[j] <= config.iterations);
        assert!(a <= b * (1.0 + 1e-4), "grasp {j}: own L_TTA {b} → {a}");
        if out.chosen[j] == 0 {
            // The start itself (decoded in a batch of another size: equal up to rounding).
            let (b, a) = (params_bytes(&out.before), params_bytes(&out.after));
            let row = j * 61..(j + 1) * 61;
            assert!(b[row.clone()]
                .iter()
                .zip(&a[row])
                .all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + x.abs())));
        }
    }
    assert!(out.chosen.iter().any(|&i| i > 0), "no grasp moved: {:?}", out.chosen);

    // The target: after two steps (the batch the grasps themselves, the last iterate), the
    // logged L_refine is recomputed here against ContactNet's map of the starting hands and of
    // the hands after the steps. The preset's `Initial` must give the first, the paper's
    // `Current` the second.
    for target in [Target::Current, Target::Initial] {
        let config = TtaConfig {
            batch: 4,
            iterations: 2,
            select: Selection::Last,
            target,
            ..config
        };
        let out = Adapter::new(networks(), config)
            .unwrap()
            .adapt(lemon, Some(&[&surface]), 4, 0)
            .unwrap();
        let after = layer.forward(&out.after).unwrap();
        let refine_against = |hands_of_the_map: &ManoParams| -> f64 {
            let map = contactnet
                .contact_map(&objects, &layer.forward(hands_of_the_map).unwrap())
                .unwrap()
                .normalised()
                .unwrap();
            let weights = TtaWeights {
                lambda_depth: 0.0,
                ..config.weights
            };
            let loss = tta_loss(
                objects.xyz(),
                None,
                &after.vertices,
                layer.faces(),
                &prior,
                &map,
                &weights,
            )
            .unwrap();
            loss.refine.to_dtype(DType::F64).unwrap().to_scalar().unwrap()
        };
        let (held, current) = (refine_against(&out.before), refine_against(&out.after));
        let logged = out.losses[2].refine;
        let tolerance = 1e-5 * held;
        assert!(
            (held - current).abs() > 20.0 * tolerance,
            "the steps must move the map to tell the targets apart ({held} vs {current})"
        );
        let expected = if target == Target::Initial { held } else { current };
        assert!(
            (logged - expected).abs() <= tolerance,
            "{target:?}: logged L_refine {logged}, recomputed {expected} (with the other map: {})",
            if target == Target::Initial { current } else { held }
        );
    }
}

#[test]
fn latents_from_codes_give_the_hands_of_the_codes_of_objects_that_look_alike() {
    // With Latents::Codes every prior grasp is the decoder's hand of one of the weights' codes
    // whose object features are nearest the features of the object as that grasp sees it,
    // decoded alone here. Of CODE_NEIGHBOURS codes with the lemon's features and as many with
    // the can's, a [lemon, can, lemon, …] batch draws the lemon's codes for the lemon's grasps
    // and the can's for the can's. N(0, I) latents give hands of none of them. Weights without
    // codes are refused before anything runs.
    let mut nets = tiny(DType::F32);
    let (layer, prior) = hand_layer(DType::F32);
    let (lemon, can) = (
        object("lemon.obj", 128, 0, DType::F32),
        object("soda_can.obj", 128, 0, DType::F32),
    );
    let config = TtaConfig {
        latents: Latents::Codes,
        ..small_config(Mode::None)
    };
    assert!(
        Adapter::new(nets.networks(&layer, &prior), config).is_err(),
        "codes asked of weights that carry none"
    );
    let (latent, m) = (nets.cvae.config().latent, CODE_NEIGHBOURS);
    let codes = prior_latents(2 * m, latent, 9, &Device::Cpu).unwrap();
    let feature = |o: &ObjectPoints| nets.cvae.object_feature(o, false).unwrap();
    let (f_lemon, f_can) = (feature(&lemon), feature(&can));
    assert!(
        (&f_lemon - &f_can)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            > 1e-3,
        "the two objects look the same to the network"
    );
    // The can's codes first, so that the rows of the two sets are not in the order of the batch.
    let features = Tensor::cat(&[f_can.repeat((m, 1)).unwrap(), f_lemon.repeat((m, 1)).unwrap()], 0).unwrap();
    let carried = LatentCodes {
        codes: codes.clone(),
        features: features.clone(),
    };
    nets.cvae = nets.cvae.clone().with_latent_codes(carried).unwrap();
    let hands = |o: &ObjectPoints| -> Vec<Vec<f32>> {
        (0..2 * m)
            .map(|j| params_bytes(&nets.cvae.sample(o, &codes.narrow(0, j, 1).unwrap()).unwrap()))
            .collect()
    };
    let (of_lemon, of_can) = (hands(&lemon), hands(&can));
    let which = |hands: &[Vec<f32>], grasp: &[f32]| {
        hands.iter().position(|h| {
            h.iter()
                .zip(grasp)
                .all(|(a, b)| (a - b).abs() <= 1e-5 * (1.0 + a.abs()))
        })
    };
    let k = 16;
    let batch = ObjectPoints::cat(
        &(0..k)
            .map(|i| if i % 2 == 0 { &lemon } else { &can })
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let run = |config: TtaConfig| {
        let out = Adapter::new(nets.networks(&layer, &prior), config)
            .unwrap()
            .adapt(&batch, None, k, 5)
            .unwrap();
        params_bytes(&out.before)
    };
    let drawn = run(config);
    let used: Vec<usize> = drawn
        .chunks(61)
        .enumerate()
        .map(|(i, g)| {
            let own = if i % 2 == 0 { &of_lemon } else { &of_can };
            which(own, g).expect("a grasp that is no code's hand")
        })
        .collect();
    for (i, &j) in used.iter().enumerate() {
        let lemons_code = j >= m;
        assert_eq!(
            lemons_code,
            i % 2 == 0,
            "grasp {i} (of the {}) drew code {j}: {used:?}",
            ["lemon", "can"][i % 2]
        );
    }
    assert!(
        used.iter().any(|&j| j != used[0] && j != used[1]),
        "16 draws took two codes: {used:?}"
    );
    let standard = run(small_config(Mode::None));
    assert!(
        standard
            .chunks(61)
            .enumerate()
            .all(|(i, g)| which([&of_lemon, &of_can][i % 2], g).is_none()),
        "N(0, I) drew a code"
    );
    let narrow = LatentCodes {
        codes: codes.narrow(1, 0, latent - 1).unwrap(),
        features: features.clone(),
    };
    assert!(
        nets.cvae.clone().with_latent_codes(narrow).is_err(),
        "codes of the wrong width"
    );
    let short = LatentCodes {
        codes: codes.clone(),
        features: features.narrow(1, 1, features.dim(1).unwrap() - 1).unwrap(),
    };
    assert!(
        nets.cvae.clone().with_latent_codes(short).is_err(),
        "features of the wrong width"
    );
}
