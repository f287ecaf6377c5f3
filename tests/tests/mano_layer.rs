//! The differentiable MANO layer: parity with an independent numpy implementation, gradients
//! against central finite differences, and invariants.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use grasptta_mano::import::import_pickle;
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel, ManoParams, PoseSpace};
use grasptta_tests::max_abs_diff;

fn fixture_model() -> ManoModel {
    import_pickle(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mano/fake_MANO_RIGHT.pkl"),
        None,
    )
    .unwrap()
}

#[test]
fn matches_the_numpy_reference_in_f32_and_f64() {
    let model = fixture_model();
    let cases = candle_core::safetensors::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mano/lbs_cases.safetensors"),
        &Device::Cpu,
    )
    .unwrap();
    for (name, space, flat, ignore) in [
        ("aa", PoseSpace::AxisAngle, false, false),
        ("pca12", PoseSpace::Pca(12), true, false),
        ("pca45", PoseSpace::Pca(45), false, true),
    ] {
        for (dtype, tol) in [(DType::F32, 1e-5), (DType::F64, 1e-9)] {
            let opts = LayerOptions {
                pose_space: space,
                flat_hand_mean: flat,
                ignore_betas: ignore,
                with_fingertips: true,
            };
            let layer = ManoLayer::new(&model, opts, dtype, &Device::Cpu).unwrap();
            let get = |k: &str| cases[&format!("{name}.{k}")].to_dtype(dtype).unwrap();
            let params = ManoParams::new(
                get("betas"),
                get("global_orient"),
                get("hand_pose"),
                get("transl"),
                space,
            )
            .unwrap();
            let out = layer.forward(&params).unwrap();
            let dv = max_abs_diff(&out.vertices, &cases[&format!("{name}.vertices")]);
            let dj = max_abs_diff(&out.joints, &cases[&format!("{name}.joints")]);
            assert!(
                dv < tol && dj < tol,
                "{name} {dtype:?}: vertices {dv:e} m, joints {dj:e} m (tolerance {tol:e})"
            );
        }
    }
}

/// Loss = Σ vertices ⊙ W + Σ joints ⊙ U with fixed random W, U: every output coordinate matters.
fn loss_fn(layer: &ManoLayer, p: &ManoParams, w: &Tensor, u: &Tensor) -> Tensor {
    let out = layer.forward(p).unwrap();
    ((out.vertices * w).unwrap().sum_all().unwrap() + (out.joints * u).unwrap().sum_all().unwrap()).unwrap()
}

fn check_gradients(space: PoseSpace, zero_pose: bool) {
    let model = fixture_model();
    let dev = Device::Cpu;
    let opts = LayerOptions {
        pose_space: space,
        flat_hand_mean: true,
        ignore_betas: false,
        with_fingertips: true,
    };
    let layer = ManoLayer::new(&model, opts, DType::F64, &dev).unwrap();
    let b = 2;
    let rand = |shape: (usize, usize), scale: f64| (Tensor::randn(0f64, 1.0, shape, &dev).unwrap() * scale).unwrap();
    let scale = if zero_pose { 0.0 } else { 0.7 };
    let groups = [
        ("betas", rand((b, 10), 1.0)),
        ("global_orient", rand((b, 3), scale)),
        ("hand_pose", rand((b, space.dim()), scale)),
        ("transl", rand((b, 3), 0.1)),
    ];
    let w = Tensor::randn(0f64, 1.0, (b, 778, 3), &dev).unwrap();
    let u = Tensor::randn(0f64, 1.0, (b, 21, 3), &dev).unwrap();
    let vars: Vec<Var> = groups.iter().map(|(_, t)| Var::from_tensor(t).unwrap()).collect();
    let params =
        |ts: &[Tensor]| ManoParams::new(ts[0].clone(), ts[1].clone(), ts[2].clone(), ts[3].clone(), space).unwrap();
    let tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let grads = loss_fn(&layer, &params(&tensors), &w, &u).backward().unwrap();
    let eps = 1e-6;
    for (g, (name, base)) in groups.iter().enumerate() {
        let analytic: Vec<f64> = grads
            .get(vars[g].as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let flat: Vec<f64> = base.flatten_all().unwrap().to_vec1().unwrap();
        for i in 0..flat.len() {
            let eval = |delta: f64| {
                let mut f = flat.clone();
                f[i] += delta;
                let mut ts: Vec<Tensor> = groups.iter().map(|(_, t)| t.clone()).collect();
                ts[g] = Tensor::from_vec(f, base.dims(), &dev).unwrap();
                loss_fn(&layer, &params(&ts), &w, &u).to_scalar::<f64>().unwrap()
            };
            let numeric = (eval(eps) - eval(-eps)) / (2.0 * eps);
            let err = (numeric - analytic[i]).abs();
            assert!(
                err < 1e-6 * (1.0 + numeric.abs()),
                "{space:?} zero_pose={zero_pose}: d/d{name}[{i}] analytic {} vs numeric {numeric}",
                analytic[i]
            );
        }
    }
}

#[test]
fn gradients_match_finite_differences_axis_angle() {
    check_gradients(PoseSpace::AxisAngle, false);
}

#[test]
fn gradients_match_finite_differences_pca_at_random_pose() {
    check_gradients(PoseSpace::Pca(12), false);
}

#[test]
fn gradients_match_finite_differences_at_zero_pose() {
    check_gradients(PoseSpace::AxisAngle, true);
}

#[test]
fn zero_pose_and_shape_give_the_template_plus_translation() {
    let model = fixture_model();
    let dev = Device::Cpu;
    let opts = LayerOptions {
        pose_space: PoseSpace::AxisAngle,
        flat_hand_mean: true,
        ignore_betas: false,
        with_fingertips: false,
    };
    let layer = ManoLayer::new(&model, opts, DType::F64, &dev).unwrap();
    let mut p = ManoParams::zeros(1, 10, PoseSpace::AxisAngle, DType::F64, &dev).unwrap();
    p.transl = Tensor::new(&[[0.01f64, -0.2, 0.3]], &dev).unwrap();
    let out = layer.forward(&p).unwrap();
    let template = Tensor::from_slice(&model.v_template, (1, 778, 3), &dev)
        .unwrap()
        .broadcast_add(&p.transl.unsqueeze(1).unwrap())
        .unwrap();
    assert!(max_abs_diff(&out.vertices, &template) < 1e-12);
}

#[test]
fn global_rotation_is_rigid_about_the_wrist() {
    let model = fixture_model();
    let dev = Device::Cpu;
    let opts = LayerOptions {
        pose_space: PoseSpace::AxisAngle,
        flat_hand_mean: false,
        ignore_betas: false,
        with_fingertips: false,
    };
    let layer = ManoLayer::new(&model, opts, DType::F64, &dev).unwrap();
    let base = ManoParams::new(
        Tensor::randn(0f64, 1.0, (1, 10), &dev).unwrap(),
        Tensor::zeros((1, 3), DType::F64, &dev).unwrap(),
        (Tensor::randn(0f64, 1.0, (1, 45), &dev).unwrap() * 0.4).unwrap(),
        Tensor::zeros((1, 3), DType::F64, &dev).unwrap(),
        PoseSpace::AxisAngle,
    )
    .unwrap();
    let r = [0.4f64, -1.1, 0.6];
    let mut rotated = base.clone();
    rotated.global_orient = Tensor::new(&[r], &dev).unwrap();
    let a = layer.forward(&base).unwrap();
    let b = layer.forward(&rotated).unwrap();
    // Expected: wrist + R (v − wrist) for every vertex, R from the independent closed form.
    let m = grasptta_mano::rodrigues::axis_angle_to_matrix(r);
    let rm = Tensor::from_slice(&m, (3, 3), &dev).unwrap();
    let wrist = a.joints.narrow(1, 0, 1).unwrap();
    let expect = a
        .vertices
        .broadcast_sub(&wrist)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .matmul(&rm.t().unwrap())
        .unwrap()
        .unsqueeze(0)
        .unwrap()
        .broadcast_add(&wrist)
        .unwrap();
    assert!(max_abs_diff(&b.vertices, &expect) < 1e-12);
    assert!(max_abs_diff(&b.joints.narrow(1, 0, 1).unwrap(), &wrist) < 1e-12);
    // The same rotation given as a matrix poses the same hand, and converts back to r.
    let mut as_matrix = base.clone();
    as_matrix.global_orient = Tensor::from_slice(&m, (1, 9), &dev).unwrap();
    let c = layer.forward(&as_matrix).unwrap();
    assert!(max_abs_diff(&c.vertices, &expect) < 1e-12);
    assert!(max_abs_diff(&as_matrix.axis_angle().unwrap(), &rotated.global_orient) < 1e-12);
}

#[test]
fn a_mismatched_pose_space_is_refused() {
    let model = fixture_model();
    let dev = Device::Cpu;
    let layer = ManoLayer::new(&model, LayerOptions::reference(), DType::F32, &dev).unwrap();
    let p = ManoParams::zeros(1, 10, PoseSpace::AxisAngle, DType::F32, &dev).unwrap();
    assert!(layer.forward(&p).unwrap_err().to_string().contains("Pca(45)"));
    assert!(ManoParams::zeros(1, 10, PoseSpace::Pca(46), DType::F32, &dev).is_ok());
    let bad = LayerOptions {
        pose_space: PoseSpace::Pca(46),
        ..LayerOptions::reference()
    };
    assert!(ManoLayer::new(&model, bad, DType::F32, &dev).is_err());
}

#[test]
fn joints_regressed_from_a_rigidly_posed_mesh_are_the_layers_joints() {
    // Shape, a global rotation and a translation, fingers flat: the mesh is a rigid motion of
    // the shaped rest mesh, so regressing its vertices gives the chain's joints.
    let model = fixture_model();
    let dev = Device::Cpu;
    let opts = LayerOptions {
        pose_space: PoseSpace::AxisAngle,
        flat_hand_mean: true,
        ignore_betas: false,
        with_fingertips: true,
    };
    let layer = ManoLayer::new(&model, opts, DType::F64, &dev).unwrap();
    let p = ManoParams::new(
        Tensor::randn(0f64, 1.0, (1, 10), &dev).unwrap(),
        Tensor::new(&[[0.4f64, -1.1, 0.6]], &dev).unwrap(),
        Tensor::zeros((1, 45), DType::F64, &dev).unwrap(),
        Tensor::new(&[[0.01f64, -0.2, 0.3]], &dev).unwrap(),
        PoseSpace::AxisAngle,
    )
    .unwrap();
    let out = layer.forward(&p).unwrap();
    let mesh = out.to_meshes(layer.faces()).unwrap().remove(0);
    let joints = model.joints_of(&mesh.vertices);
    let want: Vec<Vec<f64>> = out.joints.squeeze(0).unwrap().to_vec2().unwrap();
    assert_eq!(joints.len(), 21);
    for (j, w) in joints.iter().zip(&want) {
        for k in 0..3 {
            assert!((j[k] as f64 - w[k]).abs() < 1e-6, "{j:?} vs {w:?}");
        }
    }
}

/// Training runs in f32: its gradients must be the f64 ones (checked against finite
/// differences above) to f32 precision, for the reference layout (PCA-45, flat mean).
#[test]
fn f32_gradients_equal_the_f64_ones() {
    let model = fixture_model();
    let dev = Device::Cpu;
    let b = 3;
    let rand = |shape: (usize, usize), scale: f64| (Tensor::randn(0f64, 1.0, shape, &dev).unwrap() * scale).unwrap();
    let groups = [
        rand((b, 10), 1.0),
        rand((b, 3), 1.0),
        rand((b, 45), 0.8),
        rand((b, 3), 0.1),
    ];
    let w = Tensor::randn(0f64, 1.0, (b, 778, 3), &dev).unwrap();
    let u = Tensor::randn(0f64, 1.0, (b, 21, 3), &dev).unwrap();
    let grads_in = |dtype: DType| -> Vec<Tensor> {
        let layer = ManoLayer::new(&model, LayerOptions::reference(), dtype, &dev).unwrap();
        let vars: Vec<Var> = groups
            .iter()
            .map(|t| Var::from_tensor(&t.to_dtype(dtype).unwrap()).unwrap())
            .collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let p = ManoParams::new(
            ts[0].clone(),
            ts[1].clone(),
            ts[2].clone(),
            ts[3].clone(),
            PoseSpace::Pca(45),
        )
        .unwrap();
        let (w, u) = (w.to_dtype(dtype).unwrap(), u.to_dtype(dtype).unwrap());
        let g = loss_fn(&layer, &p, &w, &u).backward().unwrap();
        vars.iter().map(|v| g.get(v.as_tensor()).unwrap().clone()).collect()
    };
    let (g32, g64) = (grads_in(DType::F32), grads_in(DType::F64));
    for (name, (a, e)) in ["betas", "global_orient", "hand_pose", "transl"]
        .iter()
        .zip(g32.iter().zip(&g64))
    {
        let scale = e.abs().unwrap().max_all().unwrap().to_scalar::<f64>().unwrap();
        let d = max_abs_diff(a, e);
        assert!(
            d < 1e-4 * scale,
            "d/d{name}: f32 differs from f64 by {d} (scale {scale})"
        );
    }
}
