//! Criterion benches of the GP(FK) hot paths: kernel rows, batched prediction, fit and the
//! incremental append (7-DOF paper arm, f64). The project's own side-by-side figures against
//! the speed targets come from `clearance bench scaling --section speed`.

use clearance_core::gp::{GpModel, Hyperparameters};
use clearance_core::kernel::{FeatureMatrix, Kernel, KernelKind};
use clearance_core::model::Model;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::robot::Robot;
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

/// Hyperparameters of the order the marginal likelihood picks on the paper's environment.
const HYPER: Hyperparameters = Hyperparameters {
    gamma: 0.06,
    amplitude: 0.09,
    noise_std: 0.23,
    mean: 1.8,
};

fn samples(n: usize, seed: u64) -> (Arc<clearance_core::robot::Arm>, Vec<Vec<f64>>, Vec<f64>) {
    let scene = Arc::new(paper_scene(0, 7).expect("paper scene"));
    let arm = scene.arm().expect("the paper's scene is planar").clone();
    let qs = uniform_configurations(&*arm, n, seed);
    let oracle = SimulatedOracle::new(scene.clone(), 0.05, seed, Duration::ZERO).expect("oracle");
    let ys = oracle.read(&qs, 1).expect("readings");
    (arm, qs, ys)
}

fn kernel_row(c: &mut Criterion) {
    let (arm, qs, _) = samples(500, 1);
    let q = &uniform_configurations(&arm, 1, 2)[0];
    let mut g = c.benchmark_group("kernel_row_500");
    g.measurement_time(Duration::from_secs(3));
    for kind in [KernelKind::Fk, KernelKind::FkStacked, KernelKind::Gaussian] {
        let train = FeatureMatrix::new(kind, &Robot::Planar(arm.clone()), &qs);
        let kernel = Kernel {
            point_dim: 2,
            kind,
            gamma: HYPER.gamma,
            amplitude: HYPER.amplitude,
        };
        let f = kind.features(&Robot::Planar(arm.clone()), q);
        let mut out = vec![0.0; 500];
        g.bench_function(kind.as_str(), |b| {
            b.iter(|| {
                kernel.row(black_box(&train), black_box(&f), &mut out);
                black_box(&out);
            })
        });
    }
    g.finish();
}

fn predict(c: &mut Criterion) {
    let (arm, qs, ys) = samples(500, 1);
    let model = GpModel::fit(arm.clone(), KernelKind::Fk, HYPER, qs, ys).expect("fit");
    let mut g = c.benchmark_group("predict_fk_n500");
    g.measurement_time(Duration::from_secs(3));
    for batch in [1usize, 1000] {
        let test = uniform_configurations(&arm, batch, 3);
        g.bench_with_input(BenchmarkId::new("mean_serial", batch), &test, |b, t| {
            b.iter(|| black_box(model.predict_mean_serial(black_box(t))))
        });
        g.bench_with_input(BenchmarkId::new("mean_std_serial", batch), &test, |b, t| {
            b.iter(|| black_box(model.predict_serial(black_box(t))))
        });
        g.bench_with_input(BenchmarkId::new("mean_parallel", batch), &test, |b, t| {
            b.iter(|| black_box(model.predict_mean(black_box(t))))
        });
        g.bench_with_input(
            BenchmarkId::new("mean_std_parallel", batch),
            &test,
            |b, t| b.iter(|| black_box(model.predict(black_box(t)))),
        );
    }
    let q = uniform_configurations(&arm, 1, 4).remove(0);
    g.bench_function("point_with_gradients", |b| {
        b.iter(|| black_box(model.predict_point(black_box(&q))))
    });
    // a planner's batch (40 waypoints and 3 points inside each segment): one point at a
    // time against the batched solves, both on one thread
    let planner_batch = uniform_configurations(&arm, 160, 5);
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    g.bench_function("points_with_gradients_one_by_one/160", |b| {
        b.iter(|| {
            let t = black_box(&planner_batch);
            black_box(t.iter().map(|q| model.predict_point(q)).collect::<Vec<_>>())
        })
    });
    g.bench_function("points_with_gradients_batched/160", |b| {
        b.iter(|| one_thread.install(|| black_box(model.predict_points(black_box(&planner_batch)))))
    });
    // what a query with `"gradient": true` computes: the answers, the mean's gradients and
    // the bound's, in three passes (the service before) or in one
    let served = Model::from(model.clone());
    g.bench_function("query_with_gradients_three_passes/160", |b| {
        b.iter(|| {
            one_thread.install(|| {
                let t = black_box(&planner_batch);
                let answers = served.predict(t, 0.95).expect("answers");
                let means = served.mean_gradients(t);
                // the bound and its gradient from the GP's batched points (z at 0.95)
                let bounds = model.lower_bounds_with_gradients(t, 1.6448536269514722);
                black_box((answers, means, bounds))
            })
        })
    });
    g.bench_function("query_with_gradients_one_pass/160", |b| {
        b.iter(|| {
            one_thread.install(|| {
                black_box(served.predict_with_gradients(black_box(&planner_batch), 0.95))
            })
        })
    });
    g.finish();
}

fn fit(c: &mut Criterion) {
    let (arm, qs, ys) = samples(500, 1);
    let mut g = c.benchmark_group("fit_fk_n500_fixed_hyperparameters");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    g.bench_function("fit_with_calibration", |b| {
        b.iter_batched(
            || (qs.clone(), ys.clone()),
            |(q, y)| black_box(GpModel::fit(arm.clone(), KernelKind::Fk, HYPER, q, y)),
            BatchSize::LargeInput,
        )
    });
    let prior = GpModel::prior(arm.clone(), KernelKind::Fk, HYPER).expect("prior");
    g.bench_function("factorise_only", |b| {
        b.iter_batched(
            || (qs.clone(), ys.clone()),
            |(q, y)| black_box(prior.append(q, y, None)),
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn append(c: &mut Criterion) {
    let (arm, mut qs, mut ys) = samples(5100, 5);
    let (new_q, new_y) = (qs.split_off(5000), ys.split_off(5000));
    let prior = GpModel::prior(arm, KernelKind::Fk, HYPER).expect("prior");
    let base = prior.append(qs.clone(), ys.clone(), None).expect("base");
    let all_q: Vec<Vec<f64>> = qs.into_iter().chain(new_q.clone()).collect();
    let all_y: Vec<f64> = ys.into_iter().chain(new_y.clone()).collect();
    let mut g = c.benchmark_group("append_100_to_5000");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("append", |b| {
        b.iter_batched(
            || (new_q.clone(), new_y.clone()),
            |(q, y)| black_box(base.append(q, y, None)),
            BatchSize::LargeInput,
        )
    });
    g.bench_function("full_refactorisation_5100", |b| {
        b.iter_batched(
            || (all_q.clone(), all_y.clone()),
            |(q, y)| black_box(prior.append(q, y, None)),
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

// No plots: this crate turns on plotters' `ab_glyph` font backend for the whole build, which
// has no font registered inside criterion, and criterion's plotting would fail on text.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = kernel_row, predict, fit, append
}
criterion_main!(benches);
