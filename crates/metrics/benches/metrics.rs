//! The full metric set of one grasp (`benches/support`: a hand holding a 1,980-triangle
//! sphere), and its parts. Each iteration takes the next of 8 jittered grasps, since the
//! simulation's cost depends on the contacts. Run:
//! `cargo bench -p grasptta-metrics --bench metrics`.

mod support;

use criterion::{criterion_group, criterion_main, Criterion};
use grasptta_metrics::{simulation, MetricsConfig, ObjectContext};

fn bench(c: &mut Criterion) {
    let model = support::hand_model();
    let (object, hand) = support::sphere_grasp(&model);
    let config = MetricsConfig::default();
    let context = ObjectContext::new(&object, config.clone()).expect("context");
    let mut without_simulation = config.clone();
    without_simulation.simulation.steps = 0;
    let context_without = ObjectContext::new(&object, without_simulation).expect("context");
    let shape = simulation::decompose(&object, &config.simulation);
    let grasps: Vec<_> = (0..8).map(|i| support::jittered(&hand, i)).collect();
    let next = std::cell::Cell::new(0);
    let grasp = || {
        next.set((next.get() + 1) % grasps.len());
        &grasps[next.get()]
    };

    let mut g = c.benchmark_group("metrics");
    g.sample_size(20);
    g.bench_function("object_context", |b| {
        b.iter(|| ObjectContext::new(&object, config.clone()).expect("context"))
    });
    g.bench_function("grasp_all_metrics", |b| {
        b.iter(|| context.evaluate(grasp(), Some(&model.fingers)).expect("metrics"))
    });
    g.bench_function("grasp_without_simulation", |b| {
        b.iter(|| {
            context_without
                .evaluate(grasp(), Some(&model.fingers))
                .expect("metrics")
        })
    });
    g.bench_function("grasp_simulation", |b| {
        b.iter(|| simulation::displacement_cm(&shape, grasp(), &config.simulation))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
