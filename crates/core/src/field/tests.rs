//! Tests of the model as a whole: gradients in q, determinism, snapshots, appends, errors, and
//! a seeded accuracy/bound protocol.

use super::*;
use crate::geometry::{Obstacle, Scene};
use crate::oracle::{Oracle, SimulatedOracle};
use crate::robot::{Arm, Link};
use crate::sampling::uniform_configurations;
use crate::scenario::paper_scene;
use std::sync::Arc;
use std::time::Duration;

/// Quick settings: a given smoothing (no cross-validation).
fn fast() -> FieldSettings {
    FieldSettings {
        smoothing: Some(5e-5),
        ..FieldSettings::default()
    }
}

/// Three uneven links with joint limits, two obstacles.
fn uneven_scene() -> Scene {
    let links = vec![
        Link {
            length: 1.3,
            width: 0.25,
        },
        Link {
            length: 0.6,
            width: 0.1,
        },
        Link {
            length: 0.9,
            width: 0.18,
        },
    ];
    let limits = vec![(-2.5, 2.5), (-1.5, 2.0), (-2.0, 1.0)];
    let arm = Arm::new(links, Some(limits)).unwrap();
    let a = Obstacle::new(0, vec![[1.5, 0.8], [2.4, 1.0], [2.0, 1.9]]).unwrap();
    let b = Obstacle::rectangle(1, [-1.6, -1.2], [0.3, 0.5]).unwrap();
    Scene::new(arm, vec![a, b])
}

fn labelled(scene: &Scene, n: usize, seed: u64) -> (Arc<Arm>, Vec<Vec<f64>>, Vec<f64>) {
    let arm = scene.arm().unwrap().clone();
    let qs = uniform_configurations(&arm, n, seed);
    let ys = qs.iter().map(|q| scene.signed_distance(q)).collect();
    (arm, qs, ys)
}

#[test]
fn mean_gradient_matches_central_differences() {
    let scene = uneven_scene();
    let (arm, qs, ys) = labelled(&scene, 200, 3);
    let model = FieldModel::fit(arm.clone(), &fast(), qs, ys).unwrap();
    let probes = uniform_configurations(&arm, 12, 77);
    let grads = model.mean_gradients(&probes);
    let h = 1e-6;
    for (q, g) in probes.iter().zip(&grads) {
        assert_eq!(g.len(), 3);
        for j in 0..3 {
            let (mut a, mut b) = (q.clone(), q.clone());
            a[j] += h;
            b[j] -= h;
            let m = model.predict_mean(&[a, b]);
            let fd = (m[0] - m[1]) / (2.0 * h);
            assert!(
                (g[j] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                "joint {j}: analytic {} vs fd {fd} at {q:?}",
                g[j]
            );
        }
    }
    // the bound's gradient is the mean's, or 0 where the continuation beyond the data caps
    // the mean (constant per workspace cell)
    // the bound's gradient: the mean's inside the data, the continuation's beyond it; both
    // against central differences of the bound itself
    let lb = model.lower_bound_gradients(&probes, 0.9).unwrap();
    let (mut same, mut beyond) = (0, 0);
    for (i, (q, l)) in probes.iter().zip(&lb).enumerate() {
        if *l == grads[i] {
            same += 1;
        } else {
            beyond += 1;
        }
        for j in 0..3 {
            let (mut a, mut b) = (q.clone(), q.clone());
            a[j] += h;
            b[j] -= h;
            let m = model.predict(&[a, b], 0.9).unwrap().lower_bound;
            let fd = (m[0] - m[1]) / (2.0 * h);
            assert!(
                (l[j] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                "probe {i}, joint {j}: bound gradient {} vs fd {fd} at {q:?}",
                l[j]
            );
        }
    }
    assert!(same > 0 && beyond > 0, "inside {same}, beyond {beyond}");
}

/// Three unit links; training configurations that keep the arm in the right half-plane.
fn half_plane_data(scene: &Scene) -> (Arc<Arm>, Vec<Vec<f64>>, Vec<f64>) {
    let arm = scene.arm().unwrap().clone();
    let qs: Vec<Vec<f64>> = uniform_configurations(&arm, 4000, 5)
        .into_iter()
        .filter(|q| arm.joint_positions(q).iter().all(|p| p[0] >= 0.0))
        .take(300)
        .collect();
    let ys = qs.iter().map(|q| scene.signed_distance(q)).collect();
    (arm, qs, ys)
}

#[test]
fn an_obstacle_where_no_training_configuration_reached_is_never_called_safe() {
    // one obstacle on each side; the training data only ever saw the right one
    let arm = crate::robot::Arm::uniform(3, 1.0, 0.1).unwrap();
    let right = Obstacle::rectangle(0, [2.2, 0.0], [0.2, 0.4]).unwrap();
    let left = Obstacle::rectangle(1, [-2.2, 0.0], [0.2, 0.4]).unwrap();
    let scene = Scene::new(arm, vec![right, left]);
    let (arm, qs, ys) = half_plane_data(&scene);
    assert_eq!(qs.len(), 300);
    let model = FieldModel::fit(arm.clone(), &fast(), qs, ys).unwrap();
    // the arm straight into the left obstacle, and straight into the right one
    let into_left = vec![std::f64::consts::PI, 0.0, 0.0];
    let into_right = vec![0.0, 0.0, 0.0];
    let truth: Vec<f64> = [&into_left, &into_right]
        .iter()
        .map(|q| scene.signed_distance(q))
        .collect();
    assert!(truth.iter().all(|d| *d < 0.0), "{truth:?}");
    let support = model.support(&[into_left.clone(), into_right.clone()]);
    assert!(support[0] < MIN_SUPPORT, "{support:?}");
    let p = model
        .predict(&[into_left.clone(), into_right.clone()], 0.9)
        .unwrap();
    // the field was never told of the left obstacle: its mean there is the extrapolation of
    // the right half's field, but its bound claims no clearance
    assert!(
        p.mean[0] > 0.5,
        "mean {} (the point of the test)",
        p.mean[0]
    );
    assert!(p.lower_bound[0] < 0.0, "left bound {}", p.lower_bound[0]);
    assert!(p.lower_bound[1] < 0.0, "right bound {}", p.lower_bound[1]);
    // inside the data the bound is the conformal one: a small offset below the mean
    let inside = vec![0.3, 2.0, -2.0];
    assert!(model.support(std::slice::from_ref(&inside))[0] >= MIN_SUPPORT);
    let q = model.predict(std::slice::from_ref(&inside), 0.9).unwrap();
    let offset = q.mean[0] - q.lower_bound[0];
    assert!(offset > 0.0 && offset < 0.3, "offset {offset}");
    assert!(
        p.mean[0] - p.lower_bound[0] > p.mean[0],
        "left: no clearance claimed"
    );
}

#[test]
fn fits_are_bit_identical_whatever_the_thread_count() {
    let scene = uneven_scene();
    let (arm, qs, ys) = labelled(&scene, 120, 4);
    let settings = FieldSettings {
        smoothing: None,
        smoothing_candidates: vec![1e-4, 1e-5],
        ..fast()
    };
    let fit_in = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| FieldModel::fit(arm.clone(), &settings, qs.clone(), ys.clone()).unwrap())
    };
    let (one, two, again) = (fit_in(1), fit_in(2), fit_in(2));
    let bits = |m: &FieldModel| {
        m.coefficients()
            .iter()
            .map(|c| c.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&one), bits(&two));
    assert_eq!(bits(&two), bits(&again));
    assert_eq!(one.calibration(), two.calibration());
    assert_eq!(one.params(), two.params());
    assert_eq!(
        one.params().smoothing_source,
        SmoothingSource::CrossValidated
    );
    assert_eq!(one.params().cv_scores.len(), 2);
}

#[cfg(feature = "serde")]
#[test]
fn snapshot_round_trip_gives_bit_identical_predictions() {
    let scene = uneven_scene();
    let (arm, qs, ys) = labelled(&scene, 150, 5);
    let model = FieldModel::fit(arm.clone(), &fast(), qs.clone(), ys.clone()).unwrap();
    let json = serde_json::to_string(&model.snapshot()).unwrap();
    let snapshot: FieldSnapshot = serde_json::from_str(&json).unwrap();
    assert_eq!(snapshot, model.snapshot());
    let back =
        FieldModel::from_snapshot(arm.clone(), snapshot.clone(), qs.clone(), ys.clone()).unwrap();
    let probes = uniform_configurations(&arm, 300, 8);
    let (a, b) = (
        model.predict(&probes, 0.9).unwrap(),
        back.predict(&probes, 0.9).unwrap(),
    );
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.mean), bits(&b.mean));
    assert_eq!(bits(&a.lower_bound), bits(&b.lower_bound));
    assert_eq!(model.mean_gradients(&probes), back.mean_gradients(&probes));
    // other samples, another arm, a damaged snapshot: errors
    let mut other = ys.clone();
    other[3] += 1e-9;
    assert!(FieldModel::from_snapshot(arm.clone(), snapshot.clone(), qs.clone(), other).is_err());
    let paper = Arc::new(crate::scenario::paper_arm(3));
    assert!(FieldModel::from_snapshot(paper, snapshot.clone(), qs.clone(), ys.clone()).is_err());
    let mut broken = snapshot.clone();
    broken.coefficients[10] = f64::NAN;
    assert!(FieldModel::from_snapshot(arm.clone(), broken, qs.clone(), ys.clone()).is_err());
    let mut short = snapshot;
    short.coefficients.pop();
    assert!(FieldModel::from_snapshot(arm, short, qs, ys).is_err());
}

#[test]
fn append_warm_starts_and_keeps_the_newest_samples() {
    let scene = uneven_scene();
    let (arm, qs, ys) = labelled(&scene, 150, 6);
    let model = FieldModel::fit(arm.clone(), &fast(), qs.clone(), ys.clone()).unwrap();
    let (_, new_q, new_y) = labelled(&scene, 60, 7);
    let mask: Vec<bool> = (0..60).map(|i| i % 2 == 0).collect();
    let bigger = model
        .append_with_calibration_mask(new_q.clone(), new_y.clone(), &mask, Some(180))
        .unwrap();
    assert_eq!(bigger.len(), 180);
    // the oldest 30 are gone, the newest are at the end in order
    assert_eq!(bigger.configurations()[0], qs[30]);
    assert_eq!(&bigger.configurations()[120..], &new_q[..]);
    assert_eq!(&bigger.distances()[120..], &new_y[..]);
    // calibration: old residuals of kept samples, re-indexed, plus the masked new ones
    let kept_old = model
        .calibration()
        .iter()
        .filter(|e| e.sample >= 30)
        .count();
    assert_eq!(bigger.calibration_len(), kept_old + 30);
    assert!(bigger
        .calibration()
        .windows(2)
        .all(|w| w[0].sample < w[1].sample));
    let last = bigger.calibration().last().unwrap();
    assert_eq!(last.sample, 178);
    let held_out = model.predict_mean(&new_q[58..59])[0];
    assert_eq!(last.prediction, held_out);
    assert_eq!(last.residual, held_out - new_y[58]);
    // the refit lowers the error on the new samples
    let err = |m: &FieldModel| {
        m.predict_mean(&new_q)
            .iter()
            .zip(&new_y)
            .map(|(p, y)| (p - y).powi(2))
            .sum::<f64>()
    };
    assert!(
        err(&bigger) < err(&model),
        "{} vs {}",
        err(&bigger),
        err(&model)
    );
    assert_eq!(bigger.params(), model.params());
}

#[test]
fn empty_models_are_the_prior_and_grow_by_appends() {
    let scene = uneven_scene();
    let (arm, qs, ys) = labelled(&scene, 60, 9);
    let empty = FieldModel::fit(arm.clone(), &fast(), vec![], vec![]).unwrap();
    assert!(empty.is_empty() && empty.calibration_len() == 0);
    // the constant field 0: its softmin over M equal values is -tau ln M
    let m = empty.points_per_configuration() as f64;
    let prior = -empty.params().tau() * m.ln();
    for mu in empty.predict_mean(&qs[..3]) {
        assert!((mu - prior).abs() < 1e-12, "{mu} vs {prior}");
    }
    let e = empty.predict(&qs[..3], 0.9).unwrap_err().to_string();
    assert!(e.contains("has 0"), "{e}");
    let grown = empty.append(qs.clone(), ys.clone(), None).unwrap();
    assert_eq!(grown.len(), 60);
    assert!(grown.calibration_len() == 60);
    assert!(grown.predict(&qs[..3], 0.95).is_ok());
    // 60 residuals are too few for 0.99
    let e = grown.predict(&qs[..3], 0.99).unwrap_err().to_string();
    assert!(
        e.contains("0.99") && e.contains("99") && e.contains("60"),
        "{e}"
    );
    // one sample: no folds, no residuals, still a model
    let one = FieldModel::fit(arm, &fast(), qs[..1].to_vec(), ys[..1].to_vec()).unwrap();
    assert_eq!(one.calibration_len(), 0);
    assert!((one.predict_mean(&qs[..1])[0] - ys[0]).abs() < 0.2);
}

#[test]
fn bad_inputs_are_errors() {
    let scene = uneven_scene();
    let (arm, qs, ys) = labelled(&scene, 40, 10);
    let fit = |q: Vec<Vec<f64>>, y: Vec<f64>| FieldModel::fit(arm.clone(), &fast(), q, y);
    assert!(fit(qs.clone(), ys[..39].to_vec()).is_err());
    let mut nan = ys.clone();
    nan[5] = f64::NAN;
    assert!(fit(qs.clone(), nan).is_err());
    let mut huge = ys.clone();
    huge[5] = 1e300;
    assert!(fit(qs.clone(), huge).is_err());
    let mut short = qs.clone();
    short[2].pop();
    assert!(fit(short, ys.clone()).is_err());
    let mut inf = qs.clone();
    inf[2][1] = f64::INFINITY;
    assert!(fit(inf, ys.clone()).is_err());
    assert!(FieldModel::fit_with_calibration_mask(
        arm.clone(),
        &fast(),
        qs.clone(),
        ys.clone(),
        &[true]
    )
    .is_err());
    let bad_settings = FieldSettings {
        resolution: Some(-0.1),
        ..fast()
    };
    assert!(FieldModel::fit(arm.clone(), &bad_settings, qs.clone(), ys.clone()).is_err());
    let model = fit(qs.clone(), ys.clone()).unwrap();
    assert!(model.predict(&[vec![0.0; 2]], 0.5).is_err());
    assert!(model.predict(&[vec![0.0, f64::NAN, 0.0]], 0.5).is_err());
    assert!(model.predict(&qs[..2], 1.0).is_err());
    assert!(model.predict(&qs[..2], f64::NAN).is_err());
    assert!(model.lower_bound_gradients(&qs[..2], 0.0).is_err());
    assert!(model.check_configurations(&[vec![1.0]]).is_err());
    assert!(model
        .append(qs[..2].to_vec(), ys[..2].to_vec(), Some(0))
        .is_err());
    assert!(model
        .append(qs[..2].to_vec(), ys[..1].to_vec(), None)
        .is_err());
    // unchecked queries of the wrong length do not panic
    let _ = model.predict_mean(&[vec![0.1], vec![0.0; 9]]);
    let _ = model.mean_gradients(&[vec![0.1], vec![0.0; 9]]);
}

/// The paper's protocol on one seed: noisy training labels, noise-free test set.
/// Returns (mse, mse in collision, near-obstacle mse, coverage at 0.95, near coverage at 0.95,
/// in-collision configurations called safe at 0.95, mean slack at 0.95).
fn protocol(seed: u64, n: usize, test: usize, settings: &FieldSettings) -> [f64; 7] {
    let scene = Arc::new(paper_scene(seed, 7).unwrap());
    let arm = scene.arm().unwrap().clone();
    let train_q = uniform_configurations(&arm, n, seed * 1000 + 1);
    let test_q = uniform_configurations(&arm, test, seed * 1000 + 2);
    let oracle =
        SimulatedOracle::new(scene.clone(), 0.05, seed * 1000 + 3, Duration::ZERO).unwrap();
    let train_y = oracle.read(&train_q, 1).unwrap();
    let truth = oracle.exact(&test_q).unwrap();
    let model = FieldModel::fit(arm, settings, train_q, train_y).unwrap();
    let p = model.predict(&test_q, 0.95).unwrap();
    let mse_where = |keep: &dyn Fn(f64) -> bool| {
        let (mut s, mut k) = (0.0, 0);
        for (m, t) in p.mean.iter().zip(&truth) {
            if keep(*t) {
                s += (m - t) * (m - t);
                k += 1;
            }
        }
        s / k.max(1) as f64
    };
    let covered = |keep: &dyn Fn(f64) -> bool| {
        let (mut c, mut k) = (0, 0);
        for (lb, t) in p.lower_bound.iter().zip(&truth) {
            if keep(*t) {
                k += 1;
                c += (*t >= *lb) as usize;
            }
        }
        c as f64 / k.max(1) as f64
    };
    let unsafe_count = p
        .lower_bound
        .iter()
        .zip(&truth)
        .filter(|(lb, t)| **t < 0.0 && **lb >= 0.0)
        .count();
    let slack = truth
        .iter()
        .zip(&p.lower_bound)
        .map(|(t, l)| t - l)
        .sum::<f64>()
        / test as f64;
    [
        mse_where(&|_| true),
        mse_where(&|t| t < 0.0),
        mse_where(&|t| t > 0.0 && t < 0.5),
        covered(&|_| true),
        covered(&|t| t > 0.0 && t < 0.3),
        unsafe_count as f64,
        slack,
    ]
}

#[test]
fn seeded_protocol_on_two_paper_scenes() {
    for seed in [0, 1] {
        let [mse, mse_col, mse_near, cov, cov_near, unsafe_count, slack] =
            protocol(seed, 300, 1000, &fast());
        let msg = format!(
            "seed {seed}: mse {mse:.4} col {mse_col:.4} near {mse_near:.4} cov {cov:.3} \
             near {cov_near:.3} unsafe {unsafe_count} slack {slack:.3}"
        );
        assert!(mse < 0.006 && mse_col < 0.06 && mse_near < 0.015, "{msg}");
        assert!(cov >= 0.93 && cov_near >= 0.85, "{msg}");
        assert!(unsafe_count == 0.0 && slack < 0.25, "{msg}");
    }
}

#[test]
#[ignore = "the full protocol: 5 seeds, N = 500, cross-validated; about a minute"]
fn full_protocol_on_five_paper_scenes() {
    for seed in 0..5 {
        let [mse, mse_col, mse_near, cov, cov_near, unsafe_count, slack] =
            protocol(seed, 500, 2000, &FieldSettings::default());
        let msg = format!(
            "seed {seed}: mse {mse:.4} col {mse_col:.4} near {mse_near:.4} cov {cov:.3} \
             near {cov_near:.3} unsafe {unsafe_count} slack {slack:.3}"
        );
        println!("{msg}");
        assert!(
            mse <= 0.002 && mse_col <= 0.02 && mse_near <= 0.005,
            "{msg}"
        );
        assert!(cov >= 0.95 && cov_near >= 0.92, "{msg}");
        assert!(unsafe_count == 0.0 && slack <= 0.15, "{msg}");
    }
}

#[test]
fn a_raised_cancel_flag_stops_the_fit_and_the_append_with_cancelled() {
    use crate::error::CoreError;
    let scene = paper_scene(2, 3).unwrap();
    let (arm, qs, ys) = labelled(&scene, 200, 5);
    let cancel = crate::cancel::Cancel::new();
    cancel.cancel();
    let cross_validated = FieldSettings::default();
    let fit = FieldModel::fit_cancellable(
        arm.clone(),
        &cross_validated,
        qs.clone(),
        ys.clone(),
        &cancel,
    );
    assert!(matches!(fit, Err(CoreError::Cancelled)), "{:?}", fit.err());
    let model = FieldModel::fit(arm, &fast(), qs.clone(), ys.clone()).unwrap();
    let appended = model.append_cancellable(qs, ys, None, &cancel);
    assert!(
        matches!(appended, Err(CoreError::Cancelled)),
        "{:?}",
        appended.err()
    );
}
