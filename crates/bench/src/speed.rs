//! The speed section of `clearance-bench scaling`: the project's speed targets, each measured
//! figure next to its target, all in one run, with where the time of mean + std goes.
//!
//! Targets (exact f64 GP(FK), N = 500, 7 DOF, batch 1000):
//! - mean only: at most 1.5 us per configuration on one core;
//! - mean + std: at most 1.3x the time of a plain `dgemm` with the same number of multiply-adds
//!   as its dense part (`N^2/2` for the triangular solve plus `2N` for the two dot products per
//!   query), timed in the same run with the same matrix code (`matrixmultiply`);
//! - appending 100 samples to N = 5000: at least 20x faster than a full refactorisation;
//! - over HTTP on both cores (batch 1000, JSON and msgpack in the same rounds): at least 80%
//!   of the in-process two-core throughput.

use super::measure::{best_time, micros_per, sig, Table};
use super::workload::{paper_samples, two_threads, BATCH};
use super::BenchError;
use clearance_core::gp::{CholeskyFactor, GpModel, Hyperparameters};
use clearance_core::kernel::{FeatureMatrix, Kernel, KernelKind};
use clearance_core::linalg::gemm;
use clearance_core::robot::Robot;
use clearance_core::sampling::uniform_configurations;
use std::time::Duration;

/// Training-set size of the query targets.
const N: usize = 500;
/// Training-set size of the append target.
const N_APPEND: usize = 5000;
/// Rows per chunk of the panel-product measurement (as in the GP's prediction).
const CHUNK: usize = 64;
/// Rows per diagonal block of the panel-product measurement (as `BLOCK_ROWS` in the factor).
const BLOCK: usize = 64;

fn verdict(ok: bool) -> String {
    if ok { "met" } else { "NOT met" }.into()
}

/// Measures every speed figure and returns the table.
pub fn speed_table(
    hyper: Hyperparameters,
    budget: Duration,
    server: Option<&str>,
) -> Result<Vec<Table>, BenchError> {
    let mut t = Table::new(
        "Speed targets (GP(FK), f64, N = 500, 7 DOF, batch 1000 unless stated)",
        &["figure", "measured", "target", "verdict"],
    );
    let (scene, qs, ys) = paper_samples(N, 21)?;
    let arm = scene.arm().expect("a planar scene").clone();
    let model = GpModel::fit(arm.clone(), KernelKind::Fk, hyper, qs.clone(), ys.clone())?;
    let test = uniform_configurations(&arm, BATCH, 22);

    // the model as it is
    let mean1 = best_time(budget, 200, || {
        std::hint::black_box(model.predict_mean_serial(&test));
    });
    let full1 = best_time(budget, 200, || {
        std::hint::black_box(model.predict_serial(&test));
    });
    // the dense reference: same multiply-add count as the dense part of mean + std
    let (m, k, n) = (BATCH, N, N / 2 + 2);
    let a: Vec<f64> = (0..m * k).map(|i| ((i % 97) as f64) * 1e-3).collect();
    let b: Vec<f64> = (0..k * n).map(|i| ((i % 89) as f64) * 1e-3).collect();
    let mut c = vec![0.0; m * n];
    let reference = best_time(budget, 200, || {
        gemm(
            m,
            k,
            n,
            1.0,
            &a,
            (k as isize, 1),
            &b,
            (n as isize, 1),
            0.0,
            &mut c,
            n as isize,
        );
        std::hint::black_box(&c);
    });
    let rate = 2.0 * (m * k * n) as f64 / reference.as_secs_f64() / 1e9;
    let mean_us = micros_per(mean1, BATCH);
    let full_ratio = full1.as_secs_f64() / reference.as_secs_f64();
    t.row(vec![
        "mean only, one core (us/configuration)".into(),
        sig(mean_us, 3),
        "<= 1.5".into(),
        verdict(mean_us <= 1.5),
    ]);
    t.row(vec![
        format!(
            "mean+std, one core: {} us/configuration vs dense dgemm {m}x{k}x{n} {} us/configuration ({} GFLOP/s) -> ratio",
            sig(micros_per(full1, BATCH), 3),
            sig(micros_per(reference, BATCH), 3),
            sig(rate, 3)
        ),
        sig(full_ratio, 3),
        "<= 1.3".into(),
        verdict(full_ratio <= 1.3),
    ]);

    // where the time of mean + std goes: features, kernel rows, triangular solve
    let robot = Robot::Planar(arm.clone());
    let features = FeatureMatrix::new(KernelKind::Fk, &robot, &qs);
    let kernel = Kernel {
        kind: KernelKind::Fk,
        point_dim: 2,
        gamma: hyper.gamma,
        amplitude: hyper.amplitude,
    };
    let noise = hyper.noise_std * hyper.noise_std;
    let mut kmat = vec![0.0; N * N];
    for i in 0..N {
        kernel.row(&features, &features.row(i), &mut kmat[i * N..(i + 1) * N]);
        kmat[i * N + i] += noise;
    }
    let factor = CholeskyFactor::factorize(&kmat, N)?;
    let mut alpha: Vec<f64> = ys.iter().map(|y| y - hyper.mean).collect();
    factor.solve(&mut alpha);
    let test_features: Vec<Vec<f64>> = test
        .iter()
        .map(|q| KernelKind::Fk.features(&robot, q))
        .collect();
    let mut rows = vec![0.0; BATCH * N];
    let row_current = best_time(budget, 200, || {
        for (r, f) in test_features.iter().enumerate() {
            kernel.row(&features, f, &mut rows[r * N..(r + 1) * N]);
        }
        std::hint::black_box(&rows);
    });
    let features_only = best_time(budget, 200, || {
        let mut f = vec![0.0; 14];
        for q in &test {
            KernelKind::Fk.features_into(&robot, q, &mut f);
            std::hint::black_box(&f);
        }
    });
    // the panel products of the current solve alone, in its shapes (chunk x s x block)
    let panel_src: Vec<f64> = (0..CHUNK * N).map(|i| ((i % 83) as f64) * 1e-3).collect();
    let panel_l: Vec<f64> = (0..N * N).map(|i| ((i % 79) as f64) * 1e-3).collect();
    let mut panel_out = vec![0.0; CHUNK * BLOCK];
    let mut panel_mas = 0usize;
    let panels = best_time(budget, 200, || {
        panel_mas = 0;
        for chunk in test.chunks(CHUNK) {
            let rows = chunk.len();
            let mut s = BLOCK;
            while s < N {
                let b = BLOCK.min(N - s);
                gemm(
                    rows,
                    s,
                    b,
                    -1.0,
                    &panel_src,
                    (s as isize, 1),
                    &panel_l,
                    (1, s as isize),
                    1.0,
                    &mut panel_out,
                    b as isize,
                );
                panel_mas += rows * s * b;
                s += b;
            }
        }
        std::hint::black_box(&panel_out);
    });
    let panel_ratio =
        (panels.as_secs_f64() / panel_mas as f64) / (reference.as_secs_f64() / (m * k * n) as f64);
    let mut work = rows.clone();
    let solve_current = best_time(budget, 200, || {
        work.copy_from_slice(&rows);
        for chunk in work.chunks_mut(CHUNK * N) {
            factor.solve_rows(chunk, chunk.len() / N);
        }
        std::hint::black_box(&work);
    });
    let us = |d: Duration| sig(micros_per(d, BATCH), 3);
    t.row(vec![
        "  where mean+std goes: features | kernel rows | triangular solve (us/configuration)"
            .into(),
        format!(
            "{} / {} / {}",
            us(features_only),
            us(row_current),
            us(solve_current)
        ),
        "-".into(),
        "-".into(),
    ]);
    t.row(vec![
        format!(
            "  the solve's panel products alone (dgemm {CHUNK} x s x {BLOCK}, s = {BLOCK}..{N}): {} us/configuration for {} of the {} multiply-adds -> time per multiply-add relative to the reference",
            us(panels),
            panel_mas / BATCH,
            N * N / 2
        ),
        sig(panel_ratio, 3),
        "-".into(),
        "-".into(),
    ]);
    // append 100 to N = 5000 against a full refactorisation
    let (scene5, mut qs5, mut ys5) = paper_samples(N_APPEND + 100, 23)?;
    let arm5 = scene5.arm().expect("a planar scene").clone();
    let (extra_q, extra_y) = (qs5.split_off(N_APPEND), ys5.split_off(N_APPEND));
    let prior = GpModel::prior(arm5, KernelKind::Fk, hyper)?;
    let base = prior.append(qs5.clone(), ys5.clone(), None)?;
    let append = best_time(budget, 10, || {
        let m = base.append(extra_q.clone(), extra_y.clone(), None);
        std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
    });
    qs5.extend(extra_q);
    ys5.extend(extra_y);
    let refit = best_time(Duration::ZERO, 1, || {
        let m = prior.append(qs5.clone(), ys5.clone(), None);
        std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
    });
    let speedup = refit.as_secs_f64() / append.as_secs_f64();
    t.row(vec![
        format!(
            "append 100 to N = 5000: {} s vs refactorisation of 5100 {} s -> speed-up",
            sig(append.as_secs_f64(), 3),
            sig(refit.as_secs_f64(), 3)
        ),
        sig(speedup, 3),
        ">= 20".into(),
        verdict(speedup >= 20.0),
    ]);

    // HTTP on both cores against in-process on both cores, interleaved in rounds so that both
    // see the same background load; the best round of each counts
    let pool = two_threads()?;
    let in_process_round = |model: &GpModel| {
        let d = best_time(Duration::from_millis(1500), 1000, || {
            std::hint::black_box(pool.install(|| model.predict(&test)));
        });
        BATCH as f64 / d.as_secs_f64()
    };
    let http = super::http::HttpBench::new(server, hyper, &qs, &ys, &test);
    match http {
        Ok(http) => {
            use super::http::Wire;
            let (mut inproc_rate, mut json_rate, mut msgpack_rate) = (0.0f64, 0.0f64, 0.0f64);
            let mut failure = None;
            for _ in 0..3 {
                inproc_rate = inproc_rate.max(in_process_round(&model));
                for (wire, best) in [
                    (Wire::Json, &mut json_rate),
                    (Wire::Msgpack, &mut msgpack_rate),
                ] {
                    match http.rate(2, Duration::from_millis(1500), wire) {
                        Ok(r) => *best = best.max(r),
                        Err(e) => failure = Some(e.to_string()),
                    }
                }
            }
            for (name, rate) in [("JSON", json_rate), ("msgpack", msgpack_rate)] {
                let share = rate / inproc_rate;
                t.row(vec![
                    format!(
                        "HTTP ({name}, batch 1000, 2 keep-alive connections, client in this process): {} configurations/s vs in-process 2 threads {} /s -> share",
                        sig(rate, 3),
                        sig(inproc_rate, 3)
                    ),
                    sig(share, 3),
                    ">= 0.8".into(),
                    match &failure {
                        Some(e) => format!("{} (a round failed: {e})", verdict(share >= 0.8)),
                        None => verdict(share >= 0.8),
                    },
                ]);
            }
        }
        Err(e) => t.row(vec![
            format!(
                "HTTP throughput vs in-process 2 threads ({} configurations/s)",
                sig(in_process_round(&model), 3)
            ),
            "not measured".into(),
            ">= 0.8".into(),
            format!("no server: {e}"),
        ]),
    }
    t.notes.push(format!(
        "Machine rate of the dense reference: {} GFLOP/s (one core).",
        sig(rate, 3)
    ));
    t.notes.push(
        "Dense reference: one `matrixmultiply::dgemm` of the stated shape, whose multiply-add \
         count equals the batch's `N^2/2 + 2N` per configuration."
            .into(),
    );
    Ok(vec![t])
}
