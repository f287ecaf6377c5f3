//! Forward and forward+backward of the MANO layer on CPU for B = 1, 32, 256.
//!
//! Runs on the MANO-shaped fixture model of the import tests (778 vertices, 16 joints, posedirs
//! on, random values); `lbs_torch.py` beside this file times the same equations in PyTorch on
//! the same model, for a side-by-side run:
//! `cargo bench -p grasptta-mano --bench lbs && python3 crates/mano/benches/lbs_torch.py`

use candle_core::{DType, Device, Tensor, Var};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use grasptta_mano::{LayerOptions, ManoLayer, ManoParams, PoseSpace};

fn bench(c: &mut Criterion) {
    let fixture =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/mano/fake_MANO_RIGHT.pkl");
    let model = grasptta_mano::import::import_pickle(&fixture, None).unwrap();
    let dev = Device::Cpu;
    let opts = LayerOptions {
        pose_space: PoseSpace::Pca(45),
        flat_hand_mean: true,
        ignore_betas: false,
        with_fingertips: true,
    };
    let layer = ManoLayer::new(&model, opts, DType::F32, &dev).unwrap();
    let mut group = c.benchmark_group("mano_lbs_f32");
    for b in [1usize, 32, 256] {
        let t = |w: usize, s: f32| (Tensor::randn(0f32, 1.0, (b, w), &dev).unwrap() * s as f64).unwrap();
        let vars = [
            Var::from_tensor(&t(10, 1.0)).unwrap(),
            Var::from_tensor(&t(3, 1.0)).unwrap(),
            Var::from_tensor(&t(45, 1.0)).unwrap(),
            Var::from_tensor(&t(3, 0.1)).unwrap(),
        ];
        let p = ManoParams::new(
            vars[0].as_tensor().clone(),
            vars[1].as_tensor().clone(),
            vars[2].as_tensor().clone(),
            vars[3].as_tensor().clone(),
            PoseSpace::Pca(45),
        )
        .unwrap();
        group.bench_with_input(BenchmarkId::new("forward", b), &p, |bch, p| {
            bch.iter(|| layer.forward(p).unwrap())
        });
        group.bench_with_input(BenchmarkId::new("forward_backward", b), &p, |bch, p| {
            bch.iter(|| {
                let out = layer.forward(p).unwrap();
                let loss = (out.vertices.sqr().unwrap().sum_all().unwrap() + out.joints.sum_all().unwrap()).unwrap();
                loss.backward().unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
