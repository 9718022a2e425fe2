//! The whole planner, as one function: [`plan`].
//!
//! 1. **Inputs**: start and goal have one finite angle per joint and lie within the limits.
//! 2. **Ends**: start and goal are bounded by the certifier (model bound, else the sensor);
//!    one whose best estimate says it is in collision, or (sensor or exact geometry) closer
//!    than `d_min`, ends the search with [`PlanningError::NoPath`].
//! 3. **Seed**: a bidirectional RRT-Connect on the planning model ([`rrt`](mod@super::rrt)), free
//!    at `d_min + margin` (lowered to what the planning model gives the ends, when that is
//!    less; the model's estimate, a lower bound's mean, must then still be clear of collision,
//!    [`RrtOptions::estimate_margin`]), greedy and random shortcuts, resampled to at least
//!    `waypoints` waypoints with joint steps `<= dq`.
//! 4. **Optimise** ([`sco`](super::sco)): the objective, with `d >= d_min + margin` at the
//!    waypoints and `segment_points` points inside every segment; one model call per QP.
//! 5. **Certify** ([`certify`](mod@super::certify)): the polyline through the waypoints, at the
//!    per-point confidence `1 - (1 - confidence) / (max_check_points * (max_repairs + 1))`.
//! 6. **Repair**, at most `max_repairs` times: where the certificate failed, the optimiser runs
//!    again from the current path with a constraint point of its own at every failing place,
//!    asking the planning model there for what it gives now plus the clearance the bound
//!    lacked (plus `repair_margin` per repair); then 5. again. From the first repair on, the
//!    planning model is capped by what the sensor measured at the failing places
//!    ([`SensorEnvelope`]), so an optimistic model cannot lead
//!    the path back into them.
//!
//! **What the answer guarantees.** A certified path keeps `d >= d_min` everywhere along its
//! polyline with probability at least `confidence`, *if* every lower bound the certificates
//! use holds at the per-point confidence it was asked for (the model's calibration there; the
//! sensor's Gaussian noise of the declared standard deviation, independent between readings).
//! Why: a certificate uses at most `max_check_points` bounds; there are at most
//! `max_repairs + 1` certificates; the union bound over all of them (Bonferroni, no
//! independence needed) leaves at most `1 - confidence` for any one of them to be wrong, and a
//! certificate whose bounds all hold proves the clearance by the Lipschitz argument. A path
//! that could not be certified is still returned, with `certified: false`.

use super::certify::{
    certify, point_confidence, Certificate, Certifier, CertifyOptions, CertifyProgress, Lipschitz,
};
use super::distance::DistanceModel;
use super::evidence::SensorEnvelope;
use super::rrt::{resample, rrt_with_progress, shortcut, waypoints_needed, RrtOptions, RrtStats};
use super::sco::{
    optimize_with, ExtraConstraint, Formulation, IterationProgress, OptimizerOptions,
};
use super::{end_effector_length, PlanningError};
use crate::robot::Arm;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The planner's settings (the flags of `clearance plan` and `clearance-bench planning`).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct PlanOptions {
    /// What the optimiser minimises.
    pub objective: Formulation,
    /// The clearance to keep and certify.
    pub d_min: f64,
    /// Extra clearance the optimiser plans with (`d_min + margin`); the certificate is for
    /// `d_min`.
    pub margin: f64,
    /// The largest joint step between waypoints (max-norm, radians).
    pub dq: f64,
    /// The fewest waypoints, start and goal included (more when the seed needs them at `dq`).
    pub waypoints: usize,
    /// The most waypoints.
    pub max_waypoints: usize,
    /// Optimiser constraint points inside every segment.
    pub segment_points: usize,
    /// The most QPs per optimisation.
    pub max_iterations: usize,
    /// The confidence of the whole path's certificate, in `(0, 1)`.
    pub confidence: f64,
    /// The one-sided confidence of the lower bound the optimiser should plan on, in `(0, 1)`:
    /// read by whoever builds the planning model (`LearnedModel::lower_bound`, the HTTP
    /// planning model), not by [`plan`] itself. Higher plans keep further from where the model
    /// is unsure: longer paths that the certificate proves with fewer sensor readings and
    /// repairs.
    pub planning_confidence: f64,
    /// The most check points one certificate may use.
    pub max_check_points: usize,
    /// The most repairs.
    pub max_repairs: usize,
    /// The clearance a repair adds on top of what the bound lacked, per repair.
    pub repair_margin: f64,
    /// A check point whose model bound is below `d_min + sensor_switch` goes to the sensor.
    pub sensor_switch: f64,
    /// The RRT's settings; its `margin` is replaced by `d_min + margin` (or less, see the
    /// module docs).
    pub rrt: RrtOptions,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            objective: Formulation::Clearance,
            d_min: 0.2,
            margin: 0.03,
            dq: 0.2,
            waypoints: 40,
            max_waypoints: 400,
            segment_points: 3,
            max_iterations: 100,
            confidence: 0.95,
            planning_confidence: 0.99,
            max_check_points: 2000,
            max_repairs: 8,
            repair_margin: 0.05,
            sensor_switch: 0.1,
            rrt: RrtOptions::default(),
        }
    }
}

impl PlanOptions {
    /// Checks every setting; the error names the flag's setting.
    pub fn validate(&self) -> Result<(), PlanningError> {
        let bad = |m: String| Err(PlanningError::InvalidArgument(m));
        if !(self.d_min.is_finite() && self.margin.is_finite() && self.margin >= 0.0) {
            return bad(format!(
                "d_min must be finite and margin finite and >= 0 (got {} and {})",
                self.d_min, self.margin
            ));
        }
        if !(self.dq.is_finite() && self.dq > 0.0) {
            return bad(format!("dq must be > 0, got {}", self.dq));
        }
        if self.waypoints < 2 || self.max_waypoints < self.waypoints {
            return bad(format!(
                "waypoints must be >= 2 and at most max_waypoints (got {} and {})",
                self.waypoints, self.max_waypoints
            ));
        }
        if !(self.confidence > 0.0
            && self.confidence < 1.0
            && self.planning_confidence > 0.0
            && self.planning_confidence < 1.0)
        {
            return bad(format!(
                "the confidence and the planning confidence must lie strictly between 0 and 1, \
                 got {} and {}",
                self.confidence, self.planning_confidence
            ));
        }
        if self.max_check_points < 2 || self.max_iterations == 0 {
            return bad(format!(
                "max_check_points must be >= 2 and max_iterations >= 1 (got {} and {})",
                self.max_check_points, self.max_iterations
            ));
        }
        if !(self.repair_margin.is_finite()
            && self.repair_margin >= 0.0
            && self.sensor_switch.is_finite()
            && self.sensor_switch >= 0.0)
        {
            return bad("repair_margin and sensor_switch must be finite and >= 0".into());
        }
        Ok(())
    }

    /// The per-point confidence of every bound (Bonferroni over every bound of every
    /// certificate the planner may make).
    pub fn point_confidence(&self) -> Result<f64, PlanningError> {
        point_confidence(
            self.confidence,
            self.max_check_points.saturating_mul(self.max_repairs + 1),
        )
    }
}

/// Wall time per stage, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct StageSeconds {
    /// Start and goal.
    pub ends: f64,
    /// RRT, shortcuts, resampling.
    pub seed: f64,
    /// Every optimisation (repairs included).
    pub optimize: f64,
    /// Every certification.
    pub certify: f64,
}

/// A planned path and what was proven about it.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct PlannedPath {
    /// The waypoints; start and goal exactly as given. The path is the polyline through them.
    pub path: Vec<Vec<f64>>,
    /// The end-effector path length `L`.
    pub length: f64,
    /// Whether `d >= d_min` is proven along the whole polyline (see the module docs).
    pub certified: bool,
    /// A lower bound of the smallest distance along the whole path, from the last certificate.
    pub min_lower_bound: f64,
    /// Check points of the last certificate.
    pub check_points: usize,
    /// Configurations the sensor answered, over every certificate and the ends (each the mean
    /// of `N_d` readings).
    pub oracle_calls: usize,
    /// Repairs made.
    pub repairs: usize,
    /// The confidence of the whole path (`confidence`).
    pub confidence: f64,
    /// The confidence asked of every single bound.
    pub point_confidence: f64,
    /// The last certificate in full.
    pub certificate: Certificate,
    /// The planning model's smallest value over the optimiser's constraint points.
    pub model_min_distance: f64,
    /// QPs solved, over every optimisation.
    pub iterations: usize,
    /// Calls of the planning model (batches: RRT, shortcuts, optimiser, repairs).
    pub model_calls: usize,
    /// Calls of the certifier (model and sensor batches, ends included).
    pub certifier_calls: usize,
    /// What the RRT did.
    pub rrt: RrtStats,
    /// Waypoints, start and goal included.
    pub waypoints: usize,
    /// Wall time of the whole call.
    pub seconds: f64,
    /// Wall time per stage.
    pub stages: StageSeconds,
}

/// What the planner is doing, for progress reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlanEvent<'a> {
    /// Start and goal were checked: the best estimates of their distances.
    Ends {
        /// The start's.
        start: f64,
        /// The goal's.
        goal: f64,
    },
    /// An RRT round finished.
    Rrt(RrtStats),
    /// The seed is ready.
    Seed {
        /// Its waypoints.
        waypoints: usize,
        /// Its end-effector length.
        length: f64,
    },
    /// An optimiser iteration finished (`attempt` 0 is the first optimisation, then repairs).
    Iteration {
        /// Which optimisation.
        attempt: usize,
        /// The iteration.
        progress: IterationProgress,
    },
    /// A certification round finished.
    Certify {
        /// Which certificate.
        attempt: usize,
        /// The round.
        progress: CertifyProgress,
    },
    /// A certificate is complete.
    Certified {
        /// Which certificate.
        attempt: usize,
        /// It.
        certificate: &'a Certificate,
    },
    /// A repair begins with this many constraint points of its own.
    Repair {
        /// The repair's number (1-based).
        repair: usize,
        /// Constraint points added so far.
        constraints: usize,
    },
}

/// Counts the calls of a distance model.
struct Counting<'a> {
    inner: &'a dyn DistanceModel,
    calls: AtomicUsize,
}

impl DistanceModel for Counting<'_> {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.inner.distances(configurations)
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.inner.distances_with_gradients(configurations)
    }

    fn distances_with_estimates(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, f64)>, PlanningError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.inner.distances_with_estimates(configurations)
    }

    fn clears(
        &self,
        configurations: &[Vec<f64>],
        distance: f64,
        estimate: Option<f64>,
    ) -> Result<Vec<bool>, PlanningError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.inner.clears(configurations, distance, estimate)
    }
}

/// Plans from `start` to `goal` on `model` and certifies the path with `certifier` (see the
/// module docs).
pub fn plan(
    model: &dyn DistanceModel,
    certifier: &dyn Certifier,
    arm: &Arm,
    start: &[f64],
    goal: &[f64],
    options: &PlanOptions,
) -> Result<PlannedPath, PlanningError> {
    plan_with_progress(model, certifier, arm, start, goal, options, &mut |_| {})
}

fn check_end(arm: &Arm, name: &str, q: &[f64]) -> Result<(), PlanningError> {
    if q.len() != arm.dof() {
        return Err(PlanningError::InvalidArgument(format!(
            "the {name} has {} joint angles, the arm has {}",
            q.len(),
            arm.dof()
        )));
    }
    if let Some(j) = q.iter().position(|x| !x.is_finite()) {
        return Err(PlanningError::InvalidArgument(format!(
            "the {name}'s joint {j} is not a finite number"
        )));
    }
    let limits = arm.joint_limits();
    if let Some(j) = (0..q.len()).find(|&j| !(q[j] >= limits[j].0 && q[j] <= limits[j].1)) {
        return Err(PlanningError::InvalidArgument(format!(
            "the {name}'s joint {j} = {} is outside its limits [{}, {}]",
            q[j], limits[j].0, limits[j].1
        )));
    }
    Ok(())
}

/// The best estimate of the distance at `start` and `goal`, refusing ends that are in
/// collision (or provably too close): one certifier batch, and one sensor batch for ends the
/// model cannot bound above `d_min`.
fn check_ends(
    model: &dyn DistanceModel,
    certifier: &dyn Certifier,
    ends: &[Vec<f64>; 2],
    options: &PlanOptions,
    p: f64,
    calls: &mut usize,
    oracle: &mut usize,
) -> Result<[f64; 2], PlanningError> {
    let names = ["start", "goal"];
    let mut estimate = [f64::NAN; 2];
    let mut source = ["model", "model"];
    let mut low = vec![];
    if certifier.has_model_bounds() {
        let bounds = certifier.model_bounds(ends, p)?;
        *calls += 1;
        for k in 0..2 {
            if certifier.model_bounds_are_exact() {
                estimate[k] = bounds[k];
                source[k] = "the exact geometry";
            } else if bounds[k] >= options.d_min {
                estimate[k] = bounds[k];
                source[k] = "the model's lower bound";
            } else {
                low.push(k);
            }
        }
    } else {
        low = vec![0, 1];
    }
    if !low.is_empty() && certifier.has_sensor() {
        let qs: Vec<Vec<f64>> = low.iter().map(|&k| ends[k].clone()).collect();
        let readings = certifier.sensor_bounds(&qs, p, certifier.sensor_readings())?;
        *calls += 1;
        *oracle += qs.len();
        for (&k, r) in low.iter().zip(readings) {
            estimate[k] = r.estimate;
            source[k] = "the sensor";
        }
        low.clear();
    }
    if !low.is_empty() {
        // neither a usable bound nor a sensor: the planning model's own value
        let qs: Vec<Vec<f64>> = low.iter().map(|&k| ends[k].clone()).collect();
        for (&k, d) in low.iter().zip(model.distances(&qs)?) {
            estimate[k] = d;
            source[k] = "the planning model";
        }
    }
    for k in 0..2 {
        let d = estimate[k];
        if !(d >= 0.0) {
            return Err(PlanningError::NoPath(format!(
                "the {} is in collision: distance {d:.3} by {}",
                names[k], source[k]
            )));
        }
        let measured = source[k] == "the sensor" || source[k] == "the exact geometry";
        if measured && d < options.d_min {
            return Err(PlanningError::NoPath(format!(
                "the {} is only {d:.3} from collision (by {}), less than d_min = {}: no path \
                 can keep d_min",
                names[k], source[k], options.d_min
            )));
        }
    }
    Ok(estimate)
}

/// [`plan`], reporting every stage to `progress`.
pub fn plan_with_progress(
    model: &dyn DistanceModel,
    certifier: &dyn Certifier,
    arm: &Arm,
    start: &[f64],
    goal: &[f64],
    options: &PlanOptions,
    progress: &mut dyn FnMut(PlanEvent<'_>),
) -> Result<PlannedPath, PlanningError> {
    let started = Instant::now();
    options.validate()?;
    check_end(arm, "start", start)?;
    check_end(arm, "goal", goal)?;
    let p = options.point_confidence()?;
    let counting = Counting {
        inner: model,
        calls: AtomicUsize::new(0),
    };
    let model: &dyn DistanceModel = &counting;
    let mut stages = StageSeconds::default();
    let mut certifier_calls = 0;
    let mut oracle_calls = 0;
    let ends = [start.to_vec(), goal.to_vec()];
    let timer = Instant::now();
    let estimates = check_ends(
        model,
        certifier,
        &ends,
        options,
        p,
        &mut certifier_calls,
        &mut oracle_calls,
    )?;
    progress(PlanEvent::Ends {
        start: estimates[0],
        goal: estimates[1],
    });
    stages.ends = timer.elapsed().as_secs_f64();
    // the seed
    let timer = Instant::now();
    let planning_clearance = options.d_min + options.margin;
    let values = model.distances_with_estimates(&ends)?;
    let margin = planning_clearance.min(values[0].0).min(values[1].0);
    // an end the model cannot clear lowers the seed's margin everywhere (the search must be
    // able to leave it); the model's estimate must still be clear of collision, so that the
    // seed does not cross what the model believes is an obstacle
    let estimate_margin =
        (margin < planning_clearance).then(|| 0f64.min(values[0].1).min(values[1].1));
    let rrt_options = RrtOptions {
        margin,
        estimate_margin,
        ..options.rrt.clone()
    };
    let (path, rrt_stats) = rrt_with_progress(model, arm, start, goal, &rrt_options, &mut |s| {
        progress(PlanEvent::Rrt(s))
    })?;
    let path = shortcut(model, arm, path, &rrt_options)?;
    let needed = waypoints_needed(&path, options.dq);
    if needed > options.max_waypoints {
        return Err(PlanningError::NoPath(format!(
            "the seed path needs {needed} waypoints at dq = {}, more than the most allowed \
             ({})",
            options.dq, options.max_waypoints
        )));
    }
    let waypoints = options.waypoints.max(needed);
    let mut path = resample(&path, waypoints, options.dq)?;
    stages.seed = timer.elapsed().as_secs_f64();
    progress(PlanEvent::Seed {
        waypoints,
        length: end_effector_length(arm, &path),
    });
    let optimizer = OptimizerOptions {
        formulation: options.objective,
        d_min: planning_clearance,
        dq: options.dq,
        segment_points: options.segment_points,
        max_iterations: options.max_iterations,
        ..OptimizerOptions::default()
    };
    let certify_options = CertifyOptions {
        d_min: options.d_min,
        point_confidence: p,
        max_check_points: options.max_check_points,
        sensor_switch: options.sensor_switch,
        ..CertifyOptions::default()
    };
    let lipschitz = Lipschitz::of_arm(arm);
    let mut measured = SensorEnvelope::new(model, &lipschitz);
    let mut extra: Vec<ExtraConstraint> = vec![];
    let mut iterations = 0;
    let mut repairs = 0;
    let mut model_min_distance;
    let certificate = loop {
        let attempt = repairs;
        let timer = Instant::now();
        let out = optimize_with(&measured, arm, &path, &optimizer, &extra, &mut |it| {
            progress(PlanEvent::Iteration {
                attempt,
                progress: it,
            })
        })?;
        stages.optimize += timer.elapsed().as_secs_f64();
        iterations += out.iterations;
        model_min_distance = out.min_distance;
        path = out.path;
        let timer = Instant::now();
        let certificate = certify(certifier, &lipschitz, &path, &certify_options, &mut |c| {
            progress(PlanEvent::Certify {
                attempt,
                progress: c,
            })
        })?;
        stages.certify += timer.elapsed().as_secs_f64();
        certifier_calls += certificate.model_batches + certificate.oracle_batches;
        oracle_calls += certificate.oracle_calls;
        progress(PlanEvent::Certified {
            attempt,
            certificate: &certificate,
        });
        if certificate.certified || repairs >= options.max_repairs {
            break certificate;
        }
        // repair: a constraint point at every failing place that can move
        let last = path.len() - 2;
        let places: Vec<_> = certificate
            .violations
            .iter()
            .filter(|v| v.lower_bound.is_finite())
            .filter(|v| !(v.segment == 0 && v.fraction <= 0.0))
            .filter(|v| !(v.segment == last && v.fraction >= 1.0))
            .collect();
        if places.is_empty() {
            break certificate;
        }
        repairs += 1;
        measured.add(&certificate.violations);
        let qs: Vec<Vec<f64>> = places.iter().map(|v| v.configuration.clone()).collect();
        let now = measured.distances(&qs)?;
        let lift = options.repair_margin * repairs as f64;
        for (v, value) in places.iter().zip(now) {
            let lacked = (options.d_min - v.lower_bound).max(0.0);
            let required = value.max(planning_clearance) + lacked + lift;
            if let Some(c) = extra
                .iter_mut()
                .find(|c| c.segment == v.segment && (c.fraction - v.fraction).abs() < 0.1)
            {
                c.required = c.required.max(required);
            } else {
                extra.push(ExtraConstraint {
                    segment: v.segment,
                    fraction: v.fraction,
                    required,
                });
            }
        }
        progress(PlanEvent::Repair {
            repair: repairs,
            constraints: extra.len(),
        });
    };
    let model_calls = counting.calls.load(Ordering::Relaxed);
    Ok(PlannedPath {
        length: end_effector_length(arm, &path),
        path,
        certified: certificate.certified,
        min_lower_bound: certificate.min_lower_bound,
        check_points: certificate.check_points,
        oracle_calls,
        repairs,
        confidence: options.confidence,
        point_confidence: p,
        certificate,
        model_min_distance,
        iterations,
        model_calls,
        certifier_calls,
        rrt: rrt_stats,
        waypoints,
        seconds: started.elapsed().as_secs_f64(),
        stages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::planning::certify::{ExactCertifier, ModelCertifier};
    use crate::planning::dense_min_distance;
    use crate::planning::distance::ExactModel;
    use std::sync::Arc;

    fn wall() -> Arc<Scene> {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let obstacle = Obstacle::rectangle(0, [2.6, 0.0], [0.3, 0.4]).unwrap();
        Arc::new(Scene::new(arm, vec![obstacle]))
    }

    #[test]
    fn plans_and_certifies_around_the_wall_on_the_exact_geometry() {
        let scene = wall();
        let model = ExactModel::new(scene.clone());
        let certifier = ExactCertifier::new(scene.clone());
        let (start, goal) = (vec![-0.8, 0.2, 0.1], vec![0.8, -0.2, -0.1]);
        for objective in Formulation::ALL {
            let options = PlanOptions {
                objective,
                ..PlanOptions::default()
            };
            let mut events = 0;
            let out = plan_with_progress(
                &model,
                &certifier,
                scene.arm(),
                &start,
                &goal,
                &options,
                &mut |_| events += 1,
            )
            .unwrap();
            assert!(out.certified, "{objective}: {:?}", out.certificate);
            assert_eq!(out.path[0], start);
            assert_eq!(*out.path.last().unwrap(), goal);
            assert_eq!(out.oracle_calls, 0);
            assert!(out.min_lower_bound >= 0.2);
            let truth = dense_min_distance(&scene, &out.path, 0.002).0;
            assert!(truth >= 0.2, "{objective}: certified yet {truth}");
            assert!(out.min_lower_bound <= truth + 1e-9);
            assert!(events > 3);
            assert!(out.model_calls >= out.iterations, "{out:?}");
        }
    }

    #[test]
    fn refuses_ends_in_collision_or_too_close_and_bad_input() {
        let scene = wall();
        let model = ExactModel::new(scene.clone());
        let certifier = ExactCertifier::new(scene.clone());
        let arm = scene.arm();
        let o = PlanOptions::default();
        let free = vec![-0.8, 0.2, 0.1];
        let e = plan(&model, &certifier, arm, &[0.0; 3], &free, &o).unwrap_err();
        assert!(
            matches!(&e, PlanningError::NoPath(m) if m.contains("start is in collision")),
            "{e}"
        );
        let theta = (0..400)
            .map(|i| 0.2 + 0.002 * i as f64)
            .find(|t| scene.signed_distance(&[*t, 0.0, 0.0]) >= 0.1)
            .unwrap();
        let close = vec![theta, 0.0, 0.0];
        let e = plan(&model, &certifier, arm, &free, &close, &o).unwrap_err();
        assert!(
            matches!(&e, PlanningError::NoPath(m) if m.contains("goal is only")),
            "{e}"
        );
        let e = plan(&model, &certifier, arm, &free, &[0.0; 2], &o).unwrap_err();
        assert!(matches!(e, PlanningError::InvalidArgument(_)), "{e}");
        let e = plan(&model, &certifier, arm, &[4.0, 0.0, 0.0], &free, &o).unwrap_err();
        assert!(e.to_string().contains("limits"), "{e}");
        let e = plan(&model, &certifier, arm, &[f64::NAN, 0.0, 0.0], &free, &o).unwrap_err();
        assert!(e.to_string().contains("finite"), "{e}");
        let bad = PlanOptions {
            confidence: 1.0,
            ..PlanOptions::default()
        };
        assert!(plan(&model, &certifier, arm, &free, &[0.8, 0.0, 0.0], &bad).is_err());
        // a sensor that reads the start in collision says so
        let sensor =
            crate::oracle::SimulatedOracle::new(scene.clone(), 0.01, 1, std::time::Duration::ZERO)
                .unwrap();
        let by_sensor = ModelCertifier::new(
            Arc::new(arm.clone()),
            None,
            Some((Arc::new(sensor) as Arc<dyn crate::oracle::Oracle>, 5)),
        )
        .unwrap();
        let e = plan(&model, &by_sensor, arm, &free, &[0.0; 3], &o).unwrap_err();
        assert!(e.to_string().contains("by the sensor"), "{e}");
    }
}
