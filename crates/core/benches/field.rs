//! Criterion benches of the workspace field model (7-link paper arm, paper seed 0, N = 500
//! noisy labels): mean + lower bound of a batch of 1000 on one thread, the mean gradients, the
//! full fit (cross-validated smoothing and calibration) and the warm-started upload of 100
//! samples. Criterion repeats each in isolation; the figures beside the speed targets (a batch of
//! 1000 under 2 us per configuration, a fit under 5 s) measured side by side in one run come from
//! `cargo run --release -p clearance-core --features serde --example field_protocol -- --scaling`.

use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::robot::Arm;
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

/// `n` uniform configurations of paper seed 0 with labels of noise 0.05.
fn samples(n: usize, seed: u64) -> (Arc<Arm>, Vec<Vec<f64>>, Vec<f64>) {
    let scene = Arc::new(paper_scene(0, 7).expect("paper scene"));
    let qs = uniform_configurations(scene.arm(), n, seed);
    let oracle = SimulatedOracle::new(scene.clone(), 0.05, seed, Duration::ZERO).expect("oracle");
    let ys = oracle.read(&qs, 1).expect("readings");
    (Arc::new(scene.arm().clone()), qs, ys)
}

fn one_thread() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a pool")
}

fn query(c: &mut Criterion) {
    let (arm, qs, ys) = samples(500, 1);
    let model = FieldModel::fit(arm.clone(), &FieldSettings::default(), qs, ys).expect("fit");
    let batch = uniform_configurations(&arm, 1000, 2);
    let pool = one_thread();
    let mut g = c.benchmark_group("field_query_n500_batch1000_1thread");
    g.measurement_time(Duration::from_secs(3));
    g.bench_function("mean_and_lower_bound", |b| {
        b.iter(|| pool.install(|| black_box(model.predict(black_box(&batch), 0.95).ok())))
    });
    g.bench_function("mean_gradient", |b| {
        b.iter(|| pool.install(|| black_box(model.mean_gradients(black_box(&batch)))))
    });
    g.finish();
}

fn fit(c: &mut Criterion) {
    let (arm, qs, ys) = samples(500, 1);
    let (_, more_q, more_y) = samples(100, 3);
    let mut g = c.benchmark_group("field_fit_n500");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(20));
    g.bench_function("fit_cross_validated", |b| {
        b.iter_batched(
            || (qs.clone(), ys.clone()),
            |(q, y)| FieldModel::fit(arm.clone(), &FieldSettings::default(), q, y).expect("fit"),
            BatchSize::LargeInput,
        )
    });
    let model = FieldModel::fit(
        arm.clone(),
        &FieldSettings::default(),
        qs.clone(),
        ys.clone(),
    )
    .expect("fit");
    g.bench_function("upload_100", |b| {
        b.iter_batched(
            || (more_q.clone(), more_y.clone()),
            |(q, y)| model.append(q, y, None).expect("append"),
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, query, fit);
criterion_main!(benches);
