//! The paper's accuracy protocol on one environment.
//!
//! A `dof`-link unit arm (width 0.2) with one random convex polygon
//! ([`clearance_core::scenario::paper_scene`]), `train` uniform configurations labelled by the noisy
//! oracle (`eta = noise_std`), `test` uniform configurations labelled by the noise-free
//! geometry. Every method is trained on the same data and scored on the same test set: MSE,
//! TPMSE (test points with `d > 0`), TNMSE (`d < 0`), query times, training time, and for the
//! models with a lower bound (the GPs: `mu - z * std`; the workspace field: its conformal
//! bound) the one-sided coverage overall and near the obstacle (`0 < d < 0.3`), the
//! in-collision test configurations that the hybrid would leave to the model, and the mean
//! slack `d - lower_bound`. With [`Strategy::Active`] the GP and field rows train on as many
//! readings chosen by the active schedule instead.

use clearance_core::active::{self, ActivePlan, TrainingSet};
use clearance_core::cancel::Cancel;
use clearance_core::error::{CoreError, Result};
use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::hybrid::z_for_confidence;
use clearance_core::kernel::KernelKind;
use clearance_core::model::Model;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::regression::KernelRegression;
use clearance_core::robot::Arm;
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use serde::Serialize;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The confidences at which coverage is measured.
pub const CONFIDENCES: [f64; 3] = [0.90, 0.95, 0.99];
/// The near-obstacle band `0 < d < NEAR_BAND` of the coverage figures.
pub const NEAR_BAND: f64 = 0.3;
/// The near-obstacle band `0 < d < NEAR_MSE_BAND` of the near MSE.
pub const NEAR_MSE_BAND: f64 = 0.5;

/// The methods of the paper's Table I (plus the stacked FK kernel).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Method {
    /// Exact geometry (parry2d GJK/EPA): query time only.
    GjkEpa,
    /// Nadaraya-Watson kernel regression.
    KernelRegression,
    /// GP with the Gaussian kernel on joint angles.
    GpGaussian,
    /// GP with the paper's FK kernel.
    GpFk,
    /// GP with one kernel on the stacked control points.
    GpFkStacked,
    /// The workspace field (default settings: smoothing by cross-validation, cross-conformal
    /// bound).
    Field,
}

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 6] = [
        Method::GjkEpa,
        Method::KernelRegression,
        Method::GpGaussian,
        Method::GpFk,
        Method::GpFkStacked,
        Method::Field,
    ];

    /// The row label.
    pub fn label(self) -> &'static str {
        match self {
            Method::GjkEpa => "GJK/EPA",
            Method::KernelRegression => "KR",
            Method::GpGaussian => "GP (Gaussian)",
            Method::GpFk => "GP (FK)",
            Method::GpFkStacked => "GP (FK stacked)",
            Method::Field => "field",
        }
    }

    fn kernel(self) -> Option<KernelKind> {
        match self {
            Method::GpGaussian => Some(KernelKind::Gaussian),
            Method::GpFk => Some(KernelKind::Fk),
            Method::GpFkStacked => Some(KernelKind::FkStacked),
            _ => None,
        }
    }
}

/// What is run.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolOptions {
    /// Degrees of freedom of the arm.
    pub dof: usize,
    /// Training samples.
    pub train: usize,
    /// Noise-free test configurations.
    pub test: usize,
    /// Sensor noise `eta`.
    pub noise_std: f64,
    /// The methods to run.
    pub methods: Vec<Method>,
    /// Configurations timed one call at a time.
    pub single_queries: usize,
    /// How the GP and field training sets are chosen (the other methods always train on the
    /// uniform set).
    pub strategy: Strategy,
}

/// How the training configurations of the GP and field rows are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// All drawn uniformly (the paper's protocol).
    #[default]
    Uniform,
    /// The service's active schedule ([`clearance_core::active::train`]): the same number of
    /// readings, 40% uniform, then four batches half near the boundary; only the uniform
    /// draws calibrate the bound.
    Active,
}

impl Default for ProtocolOptions {
    fn default() -> Self {
        Self {
            dof: 7,
            train: 500,
            test: 2000,
            noise_std: 0.05,
            methods: Method::ALL.to_vec(),
            single_queries: 200,
            strategy: Strategy::Uniform,
        }
    }
}

/// One-sided coverage of the lower bound at one confidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Coverage {
    /// Nominal confidence `P`.
    pub confidence: f64,
    /// Share of test configurations whose true distance is at least the bound.
    pub overall: f64,
    /// The same share among test configurations with `0 < d < 0.3`.
    pub near: f64,
}

/// The scores of one method on one environment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodResult {
    /// Which method.
    pub method: Method,
    /// Mean squared error over all test configurations (`None` for GJK/EPA, which is exact).
    pub mse: Option<f64>,
    /// MSE over test configurations with `d > 0`.
    pub tpmse: Option<f64>,
    /// MSE over test configurations with `d < 0`.
    pub tnmse: Option<f64>,
    /// MSE over test configurations with `0 < d < 0.5`.
    pub near_mse: Option<f64>,
    /// Microseconds per configuration, one configuration per call, one thread.
    pub query_us_single: f64,
    /// Microseconds per configuration for the whole test set in one call (all cores).
    pub query_us_batch: f64,
    /// Seconds to train (hyperparameter search included).
    pub train_seconds: f64,
    /// Lower-bound coverage (models with a bound only).
    pub coverage: Vec<Coverage>,
    /// In-collision test configurations the hybrid (P = 0.95, threshold 0) would leave to the
    /// model, i.e. whose lower bound is `>= 0` (models with a bound only).
    pub unsafe_in_collision: Option<usize>,
    /// The same count at each of [`CONFIDENCES`] (models with a bound only).
    pub unsafe_by_confidence: Vec<usize>,
    /// Mean `d - lower_bound` over the test set at P = 0.95 (models with a bound only).
    pub mean_slack: Option<f64>,
    /// `|prediction - truth|` per test configuration (empty for GJK/EPA).
    pub absolute_errors: Vec<f64>,
}

/// The protocol's outcome on one environment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvironmentResult {
    /// The environment's seed.
    pub seed: u64,
    /// Seconds to label the training set with the oracle.
    pub dataset_seconds: f64,
    /// Mean true distance over the test set.
    pub mean_test_distance: f64,
    /// Test configurations in collision (`d < 0`).
    pub in_collision: usize,
    /// Test configurations with `0 < d < 0.3`.
    pub near: usize,
    /// One entry per method, in the order asked.
    pub methods: Vec<MethodResult>,
}

fn per_config_us(elapsed: Duration, n: usize) -> f64 {
    elapsed.as_secs_f64() * 1e6 / n.max(1) as f64
}

fn mse_where(pred: &[f64], truth: &[f64], keep: impl Fn(f64) -> bool) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for (p, t) in pred.iter().zip(truth) {
        if keep(*t) {
            s += (p - t) * (p - t);
            n += 1;
        }
    }
    (n > 0).then(|| s / n as f64)
}

/// The coverage of `mean - z * std` on the test set at each of [`CONFIDENCES`].
pub fn coverage(mean: &[f64], std: &[f64], truth: &[f64]) -> Vec<Coverage> {
    let bounds: Vec<Vec<f64>> = CONFIDENCES
        .iter()
        .map(|&p| {
            let z = z_for_confidence(p).expect("valid confidence");
            mean.iter().zip(std).map(|(m, s)| m - z * s).collect()
        })
        .collect();
    coverage_of_bounds(&bounds, truth)
}

/// The coverage of lower bounds on the test set, one vector of bounds per confidence of
/// [`CONFIDENCES`].
pub fn coverage_of_bounds(bounds: &[Vec<f64>], truth: &[f64]) -> Vec<Coverage> {
    CONFIDENCES
        .iter()
        .zip(bounds)
        .map(|(&p, lb)| {
            let (mut all, mut near, mut n_near) = (0usize, 0usize, 0usize);
            for (l, t) in lb.iter().zip(truth) {
                let ok = t >= l;
                all += ok as usize;
                if *t > 0.0 && *t < NEAR_BAND {
                    n_near += 1;
                    near += ok as usize;
                }
            }
            Coverage {
                confidence: p,
                overall: all as f64 / truth.len().max(1) as f64,
                near: if n_near > 0 {
                    near as f64 / n_near as f64
                } else {
                    f64::NAN
                },
            }
        })
        .collect()
}

/// Scores the lower bounds (one vector per confidence of [`CONFIDENCES`]) into `r`:
/// coverage, in-collision configurations the hybrid would leave to the model, slack at 0.95.
fn score_bounds(r: &mut MethodResult, bounds: &[Vec<f64>], truth: &[f64]) {
    r.coverage = coverage_of_bounds(bounds, truth);
    r.unsafe_by_confidence = bounds
        .iter()
        .map(|lb| {
            lb.iter()
                .zip(truth)
                .filter(|(l, t)| **t < 0.0 && **l >= 0.0)
                .count()
        })
        .collect();
    r.unsafe_in_collision = r.unsafe_by_confidence.get(1).copied();
    r.mean_slack = bounds.get(1).map(|lb| {
        lb.iter().zip(truth).map(|(l, t)| t - l).sum::<f64>() / truth.len().max(1) as f64
    });
}

/// A model trained by the active schedule with `options.train` readings of `oracle` (its
/// own seeded draws; the uniform rows keep the protocol's training set).
fn active_model(
    arm: &Arm,
    options: &ProtocolOptions,
    seed: u64,
    oracle: &SimulatedOracle,
    fit: impl FnMut(&TrainingSet) -> Result<Model>,
) -> Result<Model> {
    let label = |qs: &[Vec<f64>]| oracle.read(qs, 1).map_err(CoreError::Oracle);
    let (model, _) = active::train(
        arm,
        options.train,
        seed * 1000 + 1,
        &ActivePlan::default(),
        &Cancel::new(),
        label,
        fit,
    )?;
    Ok(model)
}

/// Runs the protocol on the paper environment number `seed`.
pub fn run_environment(seed: u64, options: &ProtocolOptions) -> Result<EnvironmentResult> {
    let scene = Arc::new(paper_scene(seed, options.dof)?);
    let arm = scene.arm().expect("a planar scene").clone();
    let train_q = uniform_configurations(&arm, options.train, seed * 1000 + 1);
    let test_q = uniform_configurations(&arm, options.test, seed * 1000 + 2);
    let oracle = SimulatedOracle::new(
        scene.clone(),
        options.noise_std,
        seed * 1000 + 3,
        Duration::ZERO,
    )?;
    let started = Instant::now();
    let train_y = oracle.read(&train_q, 1)?;
    let dataset_seconds = started.elapsed().as_secs_f64();
    let truth: Vec<f64> = test_q.iter().map(|q| scene.signed_distance(q)).collect();
    let single = &test_q[..options.single_queries.min(test_q.len())];

    let mut methods = Vec::new();
    for &method in &options.methods {
        let result = match method {
            Method::GjkEpa => {
                let t = Instant::now();
                for q in single {
                    std::hint::black_box(scene.signed_distance(q));
                }
                let query_us_single = per_config_us(t.elapsed(), single.len());
                let t = Instant::now();
                std::hint::black_box(oracle.exact(&test_q)?);
                MethodResult {
                    method,
                    mse: None,
                    tpmse: None,
                    tnmse: None,
                    near_mse: None,
                    query_us_single,
                    query_us_batch: per_config_us(t.elapsed(), test_q.len()),
                    train_seconds: 0.0,
                    coverage: vec![],
                    unsafe_in_collision: None,
                    unsafe_by_confidence: vec![],
                    mean_slack: None,
                    absolute_errors: vec![],
                }
            }
            Method::KernelRegression => {
                let t = Instant::now();
                let kr = KernelRegression::fit(train_q.clone(), train_y.clone())?;
                let train_seconds = t.elapsed().as_secs_f64();
                let t = Instant::now();
                for q in single {
                    std::hint::black_box(kr.predict_point(q));
                }
                let query_us_single = per_config_us(t.elapsed(), single.len());
                let t = Instant::now();
                let pred = kr.predict(&test_q);
                let query_us_batch = per_config_us(t.elapsed(), test_q.len());
                scored(
                    method,
                    &pred,
                    &truth,
                    query_us_single,
                    query_us_batch,
                    train_seconds,
                )
            }
            Method::Field => {
                let t = Instant::now();
                let model = match options.strategy {
                    Strategy::Uniform => FieldModel::fit(
                        arm.clone(),
                        &FieldSettings::default(),
                        train_q.clone(),
                        train_y.clone(),
                    )?,
                    Strategy::Active => {
                        let fit = |set: &TrainingSet| {
                            FieldModel::fit_with_calibration_mask(
                                arm.clone(),
                                &FieldSettings::default(),
                                set.configurations.clone(),
                                set.distances.clone(),
                                &set.weights.calibrate,
                            )
                            .map(Model::Field)
                        };
                        match active_model(&arm, options, seed, &oracle, fit)? {
                            Model::Field(f) => f,
                            Model::Gp(_) => unreachable!("a field fit gives a field"),
                        }
                    }
                };
                let train_seconds = t.elapsed().as_secs_f64();
                let t = Instant::now();
                for q in single {
                    std::hint::black_box(model.predict(std::slice::from_ref(q), 0.95)?);
                }
                let query_us_single = per_config_us(t.elapsed(), single.len());
                let t = Instant::now();
                let pred = model.predict(&test_q, 0.95)?;
                let query_us_batch = per_config_us(t.elapsed(), test_q.len());
                let mut r = scored(
                    method,
                    &pred.mean,
                    &truth,
                    query_us_single,
                    query_us_batch,
                    train_seconds,
                );
                let bounds = CONFIDENCES
                    .iter()
                    .map(|&p| Ok(model.predict(&test_q, p)?.lower_bound))
                    .collect::<Result<Vec<_>>>()?;
                score_bounds(&mut r, &bounds, &truth);
                r
            }
            gp => {
                let kind = gp.kernel().expect("a GP method");
                let t = Instant::now();
                let model = match options.strategy {
                    Strategy::Uniform => GpModel::fit_auto(
                        arm.clone(),
                        kind,
                        train_q.clone(),
                        train_y.clone(),
                        &FitOptions::default(),
                    )?,
                    Strategy::Active => {
                        let fit = |set: &TrainingSet| {
                            GpModel::fit_auto_weighted(
                                arm.clone(),
                                kind,
                                set.configurations.clone(),
                                set.distances.clone(),
                                &set.weights,
                                &FitOptions::default(),
                            )
                            .map(Model::Gp)
                        };
                        match active_model(&arm, options, seed, &oracle, fit)? {
                            Model::Gp(g) => g,
                            Model::Field(_) => unreachable!("a GP fit gives a GP"),
                        }
                    }
                };
                let train_seconds = t.elapsed().as_secs_f64();
                let t = Instant::now();
                for q in single {
                    std::hint::black_box(model.predict_serial(std::slice::from_ref(q)));
                }
                let query_us_single = per_config_us(t.elapsed(), single.len());
                let t = Instant::now();
                let pred = model.predict(&test_q);
                let query_us_batch = per_config_us(t.elapsed(), test_q.len());
                let mut r = scored(
                    gp,
                    &pred.mean,
                    &truth,
                    query_us_single,
                    query_us_batch,
                    train_seconds,
                );
                let bounds: Vec<Vec<f64>> = CONFIDENCES
                    .iter()
                    .map(|&p| {
                        let z = z_for_confidence(p).expect("valid confidence");
                        pred.mean
                            .iter()
                            .zip(&pred.std)
                            .map(|(m, s)| m - z * s)
                            .collect()
                    })
                    .collect();
                score_bounds(&mut r, &bounds, &truth);
                r
            }
        };
        methods.push(result);
    }
    Ok(EnvironmentResult {
        seed,
        dataset_seconds,
        mean_test_distance: truth.iter().sum::<f64>() / truth.len().max(1) as f64,
        in_collision: truth.iter().filter(|d| **d < 0.0).count(),
        near: truth
            .iter()
            .filter(|d| **d > 0.0 && **d < NEAR_BAND)
            .count(),
        methods,
    })
}

fn scored(
    method: Method,
    pred: &[f64],
    truth: &[f64],
    query_us_single: f64,
    query_us_batch: f64,
    train_seconds: f64,
) -> MethodResult {
    MethodResult {
        method,
        mse: mse_where(pred, truth, |_| true),
        tpmse: mse_where(pred, truth, |t| t > 0.0),
        tnmse: mse_where(pred, truth, |t| t < 0.0),
        near_mse: mse_where(pred, truth, |t| t > 0.0 && t < NEAR_MSE_BAND),
        query_us_single,
        query_us_batch,
        train_seconds,
        coverage: vec![],
        unsafe_in_collision: None,
        unsafe_by_confidence: vec![],
        mean_slack: None,
        absolute_errors: pred.iter().zip(truth).map(|(p, t)| (p - t).abs()).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mean_of(
        results: &[EnvironmentResult],
        method: Method,
        f: impl Fn(&MethodResult) -> f64,
    ) -> f64 {
        let values: Vec<f64> = results
            .iter()
            .flat_map(|r| r.methods.iter().filter(|m| m.method == method).map(&f))
            .collect();
        values.iter().sum::<f64>() / values.len() as f64
    }

    /// Checks the paper's ordering and our targets over `seeds`, with MSE limits for GP(FK) and
    /// GP(FK stacked) and coverage tolerances overall and near the obstacle.
    fn check(seeds: std::ops::Range<u64>, test: usize, limits: (f64, f64), tolerances: (f64, f64)) {
        let options = ProtocolOptions {
            test,
            single_queries: 10,
            methods: Method::ALL
                .into_iter()
                .filter(|m| *m != Method::Field)
                .collect(),
            ..ProtocolOptions::default()
        };
        let results: Vec<EnvironmentResult> = seeds
            .map(|s| run_environment(s, &options).expect("protocol runs"))
            .collect();
        let mse = |m| mean_of(&results, m, |r| r.mse.unwrap_or(f64::NAN));
        let (fk, stacked) = (mse(Method::GpFk), mse(Method::GpFkStacked));
        let (gaussian, kr) = (mse(Method::GpGaussian), mse(Method::KernelRegression));
        assert!(fk <= limits.0, "GP(FK) MSE {fk}");
        assert!(stacked <= limits.1, "GP(FK stacked) MSE {stacked}");
        assert!(
            gaussian > 3.0 * fk && kr > 3.0 * fk,
            "baselines {gaussian} {kr} vs {fk}"
        );
        for method in [Method::GpFk, Method::GpFkStacked] {
            for (k, p) in CONFIDENCES.iter().enumerate() {
                let overall = mean_of(&results, method, |r| r.coverage[k].overall);
                let near = mean_of(&results, method, |r| r.coverage[k].near);
                assert!(
                    (overall - p).abs() <= tolerances.0,
                    "{method:?} at {p}: overall coverage {overall}"
                );
                assert!(
                    near >= p - tolerances.1,
                    "{method:?} at {p}: near coverage {near}"
                );
            }
        }
    }

    #[test]
    fn a_small_seeded_run_of_the_protocol_meets_its_targets() {
        // two environments and 1000 test configurations: looser limits than the full run
        check(0..2, 1000, (0.075, 0.04), (0.04, 0.08));
    }

    #[test]
    #[ignore = "the full protocol: 5 environments, about a minute; run with --ignored"]
    fn the_full_protocol_meets_its_targets() {
        check(0..5, 2000, (0.07, 0.035), (0.03, 0.05));
    }

    #[test]
    fn the_field_row_scores_its_conformal_bound() {
        let options = ProtocolOptions {
            dof: 3,
            train: 200,
            test: 500,
            methods: vec![Method::GpFk, Method::Field],
            single_queries: 5,
            ..ProtocolOptions::default()
        };
        let r = run_environment(0, &options).expect("protocol runs");
        let (gp, field) = (&r.methods[0], &r.methods[1]);
        assert_eq!(field.method, Method::Field);
        let (fm, gm) = (field.mse.unwrap(), gp.mse.unwrap());
        assert!(fm < gm, "field MSE {fm} vs GP(FK) {gm}");
        assert!(field.near_mse.is_some());
        assert_eq!(field.coverage.len(), 3);
        assert_eq!(field.unsafe_by_confidence.len(), 3);
        for c in &field.coverage {
            assert!(c.overall >= c.confidence - 0.05, "{c:?}");
        }
        let u = &field.unsafe_by_confidence;
        assert!(u[2] <= u[1] && u[1] <= u[0], "{u:?}");
        assert_eq!(field.unsafe_in_collision, Some(u[1]));
        assert!(field.mean_slack.is_some_and(|s| s > 0.0 && s < 1.0));
    }

    #[test]
    fn coverage_counts_the_bound_from_below() {
        let c = coverage(&[1.0, 1.0, 0.2], &[0.1, 0.1, 0.1], &[1.0, 0.5, 0.1]);
        // z(0.9) = 1.28: bounds 0.872, 0.872, 0.072 -> truths 1.0 and 0.1 covered, 0.5 not
        assert!((c[0].overall - 2.0 / 3.0).abs() < 1e-12);
        assert!((c[0].near - 1.0).abs() < 1e-12);
    }
}
