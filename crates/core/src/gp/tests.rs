use super::*;
use crate::sampling::uniform_configurations;
use crate::scenario::paper_scene;
use approx::assert_relative_eq;

fn data(n: usize, seed: u64) -> (Robot, Vec<Vec<f64>>, Vec<f64>) {
    let scene = paper_scene(seed, 7).unwrap();
    let qs = uniform_configurations(scene.arm().unwrap(), n, seed + 100);
    let ys = qs.iter().map(|q| scene.signed_distance(q)).collect();
    (scene.robot(), qs, ys)
}

fn hyper() -> Hyperparameters {
    Hyperparameters {
        gamma: 0.8,
        amplitude: 0.5,
        noise_std: 0.2,
        mean: 1.5,
    }
}

#[test]
fn posterior_matches_a_dense_reference() {
    let (arm, qs, ys) = data(40, 1);
    for kind in [KernelKind::Fk, KernelKind::FkStacked, KernelKind::Gaussian] {
        let model = GpModel::prior(arm.clone(), kind, hyper())
            .unwrap()
            .append(qs.clone(), ys.clone(), None)
            .unwrap();
        let k = Kernel {
            point_dim: 2,
            kind,
            gamma: 0.8,
            amplitude: 0.5,
        };
        let feats: Vec<Vec<f64>> = qs.iter().map(|q| kind.features(&arm, q)).collect();
        let n = qs.len();
        let a = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            k.value(&feats[i], &feats[j]) + if i == j { 0.04 } else { 0.0 }
        });
        let chol = a.cholesky().unwrap();
        let r = nalgebra::DVector::from_iterator(n, ys.iter().map(|y| y - 1.5));
        let alpha = chol.solve(&r);
        let q = vec![0.3, -0.2, 0.5, 1.0, -1.2, 0.1, 0.7];
        let f = kind.features(&arm, &q);
        let ks = nalgebra::DVector::from_iterator(n, feats.iter().map(|x| k.value(&f, x)));
        let mean = 1.5 + ks.dot(&alpha);
        let var = k.diagonal(f.len()) - ks.dot(&chol.solve(&ks));
        let p = model.predict(std::slice::from_ref(&q));
        assert_relative_eq!(p.mean[0], mean, epsilon = 1e-9);
        assert_relative_eq!(p.latent_std[0], var.max(0.0).sqrt(), epsilon = 1e-7);
        assert_relative_eq!(
            model.predict_mean(std::slice::from_ref(&q))[0],
            mean,
            epsilon = 1e-9
        );
        let lml = -0.5 * r.dot(&alpha)
            - chol.l().diagonal().iter().map(|x| x.ln()).sum::<f64>()
            - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
        assert_relative_eq!(model.log_marginal_likelihood(), lml, epsilon = 1e-8);
    }
}

#[test]
fn gradients_match_central_differences() {
    let (arm, qs, ys) = data(120, 2);
    for kind in [KernelKind::Fk, KernelKind::FkStacked, KernelKind::Gaussian] {
        let model = GpModel::fit(arm.clone(), kind, hyper(), qs.clone(), ys.clone()).unwrap();
        let q = vec![0.4, -0.9, 0.2, 1.3, -0.4, 0.8, -1.1];
        let p = model.predict_point(&q);
        let z = 1.645;
        let h = 1e-5;
        let lbg = p.lower_bound_gradient(z);
        for j in 0..7 {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[j] += h;
            qm[j] -= h;
            let (a, b) = (model.predict_point(&qp), model.predict_point(&qm));
            let fd_mean = (a.mean - b.mean) / (2.0 * h);
            let fd_lb = (a.lower_bound(z) - b.lower_bound(z)) / (2.0 * h);
            assert_relative_eq!(
                p.mean_gradient[j],
                fd_mean,
                epsilon = 1e-6,
                max_relative = 1e-5
            );
            assert_relative_eq!(lbg[j], fd_lb, epsilon = 1e-5, max_relative = 1e-4);
        }
        let batch = model.mean_gradients(std::slice::from_ref(&q));
        assert_eq!(batch[0], p.mean_gradient);
        let pb = model.predict(std::slice::from_ref(&q));
        assert_relative_eq!(pb.std[0], p.std, epsilon = 1e-9);
    }
}

/// The batched predictions with gradients (matrix-product solves, parallel chunks) agree with
/// the one-configuration path (vector substitutions) on a batch large enough to use both.
#[test]
fn batched_points_agree_with_single_points() {
    let (arm, qs, ys) = data(300, 4);
    let test = uniform_configurations(&arm, 150, 91);
    for kind in [KernelKind::Fk, KernelKind::Gaussian] {
        let model = GpModel::fit(arm.clone(), kind, hyper(), qs.clone(), ys.clone()).unwrap();
        let batch = model.predict_points(&test);
        assert_eq!(batch.len(), test.len());
        let std = model.predict(&test).std;
        for ((q, b), s) in test.iter().zip(&batch).zip(&std) {
            let one = model.predict_point(q);
            assert_relative_eq!(b.mean, one.mean, epsilon = 1e-12, max_relative = 1e-12);
            assert_relative_eq!(b.std, one.std, epsilon = 1e-10, max_relative = 1e-9);
            assert_relative_eq!(b.std, *s, epsilon = 1e-10, max_relative = 1e-9);
            for (x, y) in b.mean_gradient.iter().zip(&one.mean_gradient) {
                assert_relative_eq!(*x, *y, epsilon = 1e-12, max_relative = 1e-12);
            }
            for (x, y) in b.std_gradient.iter().zip(&one.std_gradient) {
                assert_relative_eq!(*x, *y, epsilon = 1e-9, max_relative = 1e-7);
            }
        }
    }
    assert!(GpModel::fit(arm, KernelKind::Fk, hyper(), qs, ys)
        .unwrap()
        .predict_points(&[])
        .is_empty());
}

#[test]
fn appending_agrees_with_a_full_refit() {
    let (arm, qs, ys) = data(300, 3);
    let full = GpModel::fit(arm.clone(), KernelKind::Fk, hyper(), qs.clone(), ys.clone()).unwrap();
    let head = GpModel::fit(
        arm.clone(),
        KernelKind::Fk,
        hyper(),
        qs[..137].to_vec(),
        ys[..137].to_vec(),
    )
    .unwrap()
    .with_calibration(full.calibration().clone());
    let grown = head
        .append(qs[137..200].to_vec(), ys[137..200].to_vec(), None)
        .unwrap()
        .append(qs[200..].to_vec(), ys[200..].to_vec(), None)
        .unwrap();
    let test = uniform_configurations(&arm, 50, 77);
    let (a, b) = (full.predict(&test), grown.predict(&test));
    for i in 0..50 {
        assert_relative_eq!(a.mean[i], b.mean[i], max_relative = 1e-9, epsilon = 1e-10);
        assert_relative_eq!(a.std[i], b.std[i], max_relative = 1e-9, epsilon = 1e-10);
    }
}

#[test]
fn max_samples_keeps_the_newest() {
    let (arm, qs, ys) = data(60, 4);
    let m = GpModel::fit(
        arm.clone(),
        KernelKind::Fk,
        hyper(),
        qs[..50].to_vec(),
        ys[..50].to_vec(),
    )
    .unwrap();
    let capped = m
        .append(qs[50..].to_vec(), ys[50..].to_vec(), Some(40))
        .unwrap();
    assert_eq!(capped.len(), 40);
    assert_eq!(capped.configurations()[0], qs[20]);
    let reference = GpModel::prior(arm, KernelKind::Fk, hyper())
        .unwrap()
        .append(qs[20..].to_vec(), ys[20..].to_vec(), None)
        .unwrap();
    let q = vec![vec![0.1; 7]];
    assert_relative_eq!(
        capped.predict_mean(&q)[0],
        reference.predict_mean(&q)[0],
        epsilon = 1e-10
    );
}

#[test]
fn bad_training_data_is_an_error() {
    let (arm, qs, ys) = data(10, 5);
    let m = GpModel::prior(arm, KernelKind::Fk, hyper()).unwrap();
    assert!(m.append(qs.clone(), ys[..9].to_vec(), None).is_err());
    let mut bad = ys.clone();
    bad[3] = f64::NAN;
    assert!(m.append(qs.clone(), bad, None).is_err());
    let mut short = qs.clone();
    short[2].pop();
    assert!(m.append(short, ys, None).is_err());
    let bad_hyper = Hyperparameters {
        gamma: -1.0,
        ..hyper()
    };
    assert!(bad_hyper.validate().is_err());
}

#[test]
fn the_prior_answers_with_its_mean() {
    let (arm, _, _) = data(1, 6);
    let m = GpModel::prior(arm, KernelKind::Fk, hyper()).unwrap();
    let p = m.predict(&[vec![0.0; 7]]);
    assert_relative_eq!(p.mean[0], 1.5);
    assert_relative_eq!(p.std[0], (0.5f64 * 7.0 + 0.04).sqrt(), epsilon = 1e-12);
}

#[test]
fn fitted_hyperparameters_raise_the_likelihood() {
    let (arm, qs, ys) = data(150, 7);
    let fitted =
        fit_hyperparameters(&arm, KernelKind::Fk, &qs, &ys, &FitOptions::default()).unwrap();
    let at = |h| log_marginal_likelihood(&arm, KernelKind::Fk, h, &qs, &ys).unwrap();
    let best = at(fitted);
    assert!(best > at(hyper()));
    for (dg, dn) in [(1.2, 1.0), (0.8, 1.0), (1.0, 1.2), (1.0, 0.8)] {
        let h = Hyperparameters {
            gamma: fitted.gamma * dg,
            noise_std: fitted.noise_std * dn,
            ..fitted
        };
        assert!(best >= at(h) - 1e-6, "perturbation ({dg}, {dn}) is better");
    }
    let again =
        fit_hyperparameters(&arm, KernelKind::Fk, &qs, &ys, &FitOptions::default()).unwrap();
    assert_eq!(fitted, again);
}

#[test]
fn constant_data_still_gives_a_usable_model() {
    let (arm, qs, _) = data(30, 8);
    let ys = vec![0.7; 30];
    let m = GpModel::fit_auto(arm, KernelKind::Fk, qs, ys, &FitOptions::default()).unwrap();
    let p = m.predict(&[vec![0.2; 7]]);
    assert!((p.mean[0] - 0.7).abs() < 1e-6, "{}", p.mean[0]);
    assert!(p.std[0].is_finite());
}

#[test]
fn duplicated_configurations_are_fine_with_noise() {
    let (arm, mut qs, mut ys) = data(20, 9);
    qs.extend(qs.clone());
    ys.extend(ys.clone());
    let m = GpModel::fit_auto(arm, KernelKind::Fk, qs, ys, &FitOptions::default()).unwrap();
    assert!(m.predict(&[vec![0.0; 7]]).mean[0].is_finite());
}

#[test]
fn every_level_predicts_as_the_baseline() {
    use crate::linalg::{at_level, Level};
    let (arm, qs, ys) = data(300, 5);
    let test = uniform_configurations(&arm, 40, 78);
    for kind in [KernelKind::Fk, KernelKind::FkStacked, KernelKind::Gaussian] {
        let model = GpModel::fit(arm.clone(), kind, hyper(), qs.clone(), ys.clone()).unwrap();
        let run = || {
            let p = model.predict_serial(&test);
            let mean = model.predict_mean_serial(&test);
            let points: Vec<PointPrediction> =
                test[..8].iter().map(|q| model.predict_point(q)).collect();
            (p, mean, points)
        };
        let (base, base_mean, base_points) = at_level(Level::Baseline, run);
        let close = |x: f64, y: f64, scale: f64| (x - y).abs() <= 1e-12 * scale.max(y.abs());
        for level in Level::supported() {
            let (p, mean, points) = at_level(level, run);
            for i in 0..test.len() {
                assert!(
                    close(p.mean[i], base.mean[i], 1.0),
                    "{kind:?} {level:?} mean {i}"
                );
                assert!(
                    close(mean[i], base_mean[i], 1.0),
                    "{kind:?} {level:?} mean only {i}"
                );
                // the latent std is a difference of two nearly equal numbers near the data:
                // compare it on the scale of the prior's
                assert!(
                    close(p.latent_std[i], base.latent_std[i], 0.5),
                    "{kind:?} {level:?} latent std {i}"
                );
                assert!(
                    close(p.std[i], base.std[i], 0.5),
                    "{kind:?} {level:?} std {i}"
                );
            }
            for (a, b) in points.iter().zip(&base_points) {
                assert!(close(a.mean, b.mean, 1.0) && close(a.std, b.std, 0.5));
                let grad_scale = b.mean_gradient.iter().fold(1.0f64, |m, g| m.max(g.abs()));
                for j in 0..a.mean_gradient.len() {
                    assert!(close(a.mean_gradient[j], b.mean_gradient[j], grad_scale));
                    assert!(close(a.std_gradient[j], b.std_gradient[j], grad_scale));
                }
            }
        }
    }
}

#[test]
fn a_raised_cancel_flag_stops_every_fit_with_cancelled() {
    let (arm, qs, ys) = data(300, 3);
    let cancel = crate::cancel::Cancel::new();
    cancel.cancel();
    let kind = KernelKind::Fk;
    let fitted =
        GpModel::fit_cancellable(arm.clone(), kind, hyper(), qs.clone(), ys.clone(), &cancel);
    assert!(
        matches!(fitted, Err(CoreError::Cancelled)),
        "{:?}",
        fitted.err()
    );
    let options = FitOptions {
        cancel: cancel.clone(),
        ..FitOptions::default()
    };
    let auto = GpModel::fit_auto(arm.clone(), kind, qs.clone(), ys.clone(), &options);
    assert!(
        matches!(auto, Err(CoreError::Cancelled)),
        "{:?}",
        auto.err()
    );
    let prior = GpModel::prior(arm, kind, hyper()).unwrap();
    let appended = prior.append_cancellable(qs, ys, None, Some(&cancel));
    assert!(
        matches!(appended, Err(CoreError::Cancelled)),
        "{:?}",
        appended.err()
    );
    // without a raised flag the same calls fit
    let (arm, qs, ys) = data(50, 3);
    let fresh = crate::cancel::Cancel::new();
    GpModel::fit_cancellable(arm, kind, hyper(), qs, ys, &fresh).expect("fits");
}
