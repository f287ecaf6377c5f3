//! Helpers shared by the end-to-end tests; the rest live in the test files themselves.

use candle_core::{DType, Tensor};

/// The largest absolute difference between `a` and `b` (same shape), computed in f64 so that
/// f32 inputs lose nothing in the subtraction.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.dims(), b.dims());
    (a.to_dtype(DType::F64).unwrap() - b.to_dtype(DType::F64).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f64>()
        .unwrap()
}

/// A small PointNet (STN on, widths 32–128) reading `channels` per point: wide enough for the
/// overfit tests to fit a handful of grasps, small enough to train in seconds.
pub fn small_pointnet(channels: usize) -> grasptta_pointnet::PointNetConfig {
    grasptta_pointnet::PointNetConfig {
        channels,
        stn: true,
        stn_channels: 3,
        stn_widths: [16, 32, 64],
        stn_fc: [64, 32],
        widths: [32, 64, 128],
    }
}

/// Fits the variables `vars` with `steps` Adam steps on `loss(step)`: lr 1e-3, the last third
/// at a quarter of it. Adam at 1e-3 alone ends wherever its oscillation happens to be (the
/// GraspCVAE overfit at 1e-3 throughout: 0.89 cm after 400 steps, 1.94 after 600).
pub fn fit_handful(vars: &candle_nn::VarMap, steps: usize, mut loss: impl FnMut(usize) -> Tensor) {
    let mut adam = grasptta_pointnet::training::Adam::new(vars, 1e-3, |_| true).unwrap();
    for step in 0..steps {
        if step == 2 * steps / 3 {
            adam.lr = 2.5e-4;
        }
        adam.backward_step(&loss(step)).unwrap();
    }
}
