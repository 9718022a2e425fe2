//! Certification of a whole path, not just of its waypoints.
//!
//! **The Lipschitz bound.** Joint `i` of a planar arm turns links `i..n` rigidly about itself,
//! so a point of those links at distance `rho` from joint `i` moves at `rho |dq_i|`. With `r_i`
//! the largest distance from joint `i` to any point of the links it moves (link rectangles,
//! widths included), every point of the arm moves by at most
//! `sum_i r_i |q_i - q'_i|` along the straight joint-space segment from `q` to `q'`. The signed
//! distance between convex bodies (distance apart, minus the penetration depth when they
//! overlap) changes by at most the largest displacement of a body's points, and a minimum over
//! link/obstacle pairs keeps that bound, so
//!
//! `|d(q) - d(q')| <= L(q, q') = sum_i r_i |q_i - q'_i|` ([`Lipschitz`]).
//!
//! **Check points.** The path is the polyline through its waypoints in joint space. Along a
//! piece between two consecutive check points `a`, `b` with lower bounds `l_a <= d(a)` and
//! `l_b <= d(b)`, `d >= max(l_a - L(a, .), l_b - L(., b))`, whose smallest value over the
//! piece is `(l_a + l_b - L(a, b)) / 2`. When that is `>= d_min` for every piece, the whole
//! path keeps `d >= d_min` (with equal bounds `l`, this is the rule "every check point has
//! `l >= d_min + L(a, b) / 2`"). [`certify`] places check points adaptively: it starts from
//! the waypoints (and points every [`CertifyOptions::initial_spacing`] of `L` between them),
//! and splits every piece that fails the test into as many pieces as the smaller of its two
//! bounds needs, until every piece passes, one is refuted, or the budget is spent.
//!
//! **Who bounds a check point.** First the model's calibrated lower bound (one batch per
//! round, [`Certifier::model_bounds`]). Check points whose model bound is below
//! `d_min + sensor_switch` go to the sensor (one batch per round,
//! [`Certifier::sensor_bounds`]): the mean of `N_d` readings minus its own noise margin
//! `z_point * noise_std / sqrt(N_d)`; points inserted next to a sensor point go to the sensor
//! directly. Where a sensor bound falls short of what its pieces need by less than its own noise
//! margin, and more readings could close the gap, the point is read again with three times as
//! many readings as it has (four times in all, up to [`CertifyOptions::max_readings`]), and its
//! bound is that of the mean of all its readings. A sensor bound below `d_min + refute_slack`
//! with no readings left to take refutes its neighbourhood: the certificate lists it as a
//! [`Violation`] with the clearance it lacks, for a repair.
//!
//! **Confidence.** Every bound is asked for at the same per-point confidence `p`. The
//! certificate computes at most `max_check_points` bounds (a model bound and a sensor bound of
//! the same point count twice, and so does every re-reading), so by the union bound
//! (Bonferroni, no independence needed) all of them hold at once with probability at least
//! `1 - max_check_points * (1 - p)`, whichever of them the certificate ends up using;
//! [`point_confidence`] inverts that for a per-path confidence. The bounds' own assumption stays: each one holds at its stated confidence (the
//! model's calibration at `p`, Gaussian sensor noise of the declared standard deviation,
//! independent between readings).

use super::{lerp, PlanningError};
use crate::geometry::Scene;
use crate::hybrid::z_for_confidence;
use crate::model::Model;
use crate::oracle::Oracle;
use crate::robot::Arm;
use std::sync::Arc;

/// The Lipschitz weights of an arm: `|d(q) - d(q')| <= sum_i r_i |q_i - q'_i|`.
#[derive(Debug, Clone, PartialEq)]
pub struct Lipschitz {
    weights: Vec<f64>,
}

impl Lipschitz {
    /// `r_i`: the largest distance from joint `i` to any point of links `i..n`, over all
    /// configurations. For link `k >= i` the farthest points are its distal corners, at most
    /// `l_i + ... + l_{k-1} + sqrt(l_k^2 + (w_k / 2)^2)` from joint `i` (reached with the links
    /// in line), and its proximal corners `w_k / 2` from joint `k`, never farther.
    pub fn of_arm(arm: &Arm) -> Self {
        let links = arm.links();
        let weights = (0..links.len())
            .map(|i| {
                let mut along = 0.0;
                let mut best: f64 = 0.0;
                for link in &links[i..] {
                    let corner = link.length.hypot(link.width / 2.0);
                    best = best.max(along + corner);
                    along += link.length;
                }
                best
            })
            .collect();
        Self { weights }
    }

    /// The weights `r_i`, one per joint.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// `L(a, b) = sum_i r_i |a_i - b_i|`: the most any point of the arm moves between `a` and
    /// `b` (along the straight joint-space segment), hence the most `d` can change.
    pub fn distance(&self, a: &[f64], b: &[f64]) -> f64 {
        self.weights
            .iter()
            .zip(a.iter().zip(b))
            .map(|(r, (x, y))| r * (x - y).abs())
            .sum()
    }

    /// The path's length in this metric.
    pub fn path_length(&self, path: &[Vec<f64>]) -> f64 {
        path.windows(2).map(|w| self.distance(&w[0], &w[1])).sum()
    }
}

/// The per-point confidence that makes `points` bounds hold together with probability at
/// least `path_confidence` (Bonferroni): `1 - (1 - path_confidence) / points`.
pub fn point_confidence(path_confidence: f64, points: usize) -> Result<f64, PlanningError> {
    if !(path_confidence > 0.0 && path_confidence < 1.0) || points == 0 {
        return Err(PlanningError::InvalidArgument(format!(
            "the confidence must lie strictly between 0 and 1 and the check-point budget be \
             >= 1 (got {path_confidence} and {points})"
        )));
    }
    Ok(1.0 - (1.0 - path_confidence) / points as f64)
}

/// One sensor answer: the mean of the readings and its lower bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorBound {
    /// The mean of the readings.
    pub estimate: f64,
    /// `estimate - z * noise_std / sqrt(readings)`; `-inf` when the noise is unknown.
    pub lower_bound: f64,
}

/// Where the certificate's lower bounds come from: a model and, optionally, a sensor. Every
/// call is one batch (one request for a remote service).
pub trait Certifier: Send + Sync {
    /// Whether [`Certifier::model_bounds`] gives bounds at all (kernel regression, say, has
    /// none: every check point then goes to the sensor).
    fn has_model_bounds(&self) -> bool;

    /// Whether the model's bounds are the exact distance (the geometry itself): then they are
    /// also the best estimate of the distance.
    fn model_bounds_are_exact(&self) -> bool {
        false
    }

    /// Lower bounds of the true distance, each holding with probability at least
    /// `confidence`.
    fn model_bounds(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
    ) -> Result<Vec<f64>, PlanningError>;

    /// Whether there is a sensor.
    fn has_sensor(&self) -> bool;

    /// The readings one sensor answer averages unless more are asked for (`N_d`).
    fn sensor_readings(&self) -> usize {
        1
    }

    /// The means of `readings` fresh sensor readings per configuration and their lower bounds
    /// at `confidence`. Only called when [`Certifier::has_sensor`].
    fn sensor_bounds(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
        readings: usize,
    ) -> Result<Vec<SensorBound>, PlanningError>;
}

/// The geometric ground truth as certifier: the bound is the exact signed distance.
#[derive(Debug, Clone)]
pub struct ExactCertifier {
    scene: Arc<Scene>,
}

impl ExactCertifier {
    /// Certifies by the exact geometry of `scene`.
    pub fn new(scene: Arc<Scene>) -> Self {
        Self { scene }
    }
}

impl Certifier for ExactCertifier {
    fn has_model_bounds(&self) -> bool {
        true
    }

    fn model_bounds_are_exact(&self) -> bool {
        true
    }

    fn model_bounds(&self, qs: &[Vec<f64>], _confidence: f64) -> Result<Vec<f64>, PlanningError> {
        check_lengths(self.scene.arm(), qs)?;
        use rayon::prelude::*;
        Ok(qs
            .par_iter()
            .with_min_len(16)
            .map(|q| self.scene.signed_distance(q))
            .collect())
    }

    fn has_sensor(&self) -> bool {
        false
    }

    fn sensor_bounds(
        &self,
        qs: &[Vec<f64>],
        _confidence: f64,
        _readings: usize,
    ) -> Result<Vec<SensorBound>, PlanningError> {
        Err(PlanningError::InvalidArgument(format!(
            "the exact certifier has no sensor ({} configurations asked)",
            qs.len()
        )))
    }
}

fn check_lengths(arm: &Arm, qs: &[Vec<f64>]) -> Result<(), PlanningError> {
    for (i, q) in qs.iter().enumerate() {
        arm.check_configuration(q)
            .map_err(|e| PlanningError::InvalidArgument(format!("configuration {i}: {e}")))?;
    }
    Ok(())
}

/// A trained [`Model`]'s calibrated lower bound, and a sensor read `readings` times per check
/// point. Either may be absent: no model (every point to the sensor), no sensor (the model
/// alone). A model with no bound at the confidence asked ([`Model::bounds_at`]) bounds
/// nothing, as if it were absent.
pub struct ModelCertifier {
    arm: Arc<Arm>,
    model: Option<Arc<Model>>,
    sensor: Option<(Arc<dyn Oracle>, usize)>,
}

impl ModelCertifier {
    /// Certifies with `model`'s bounds and, where they do not suffice, with the mean of
    /// `readings` readings of `sensor`.
    pub fn new(
        arm: Arc<Arm>,
        model: Option<Arc<Model>>,
        sensor: Option<(Arc<dyn Oracle>, usize)>,
    ) -> Result<Self, PlanningError> {
        if sensor.as_ref().is_some_and(|(_, n)| *n == 0) {
            return Err(PlanningError::InvalidArgument(
                "the sensor needs at least one reading per check point".into(),
            ));
        }
        Ok(Self { arm, model, sensor })
    }
}

impl Certifier for ModelCertifier {
    fn has_model_bounds(&self) -> bool {
        self.model.is_some()
    }

    fn model_bounds(&self, qs: &[Vec<f64>], confidence: f64) -> Result<Vec<f64>, PlanningError> {
        check_lengths(&self.arm, qs)?;
        match &self.model {
            // a model without a bound at this confidence (a field with too few calibration
            // residuals for the Bonferroni level) leaves every point to the sensor
            Some(model) if model.bounds_at(confidence) => {
                Ok(model.predict(qs, confidence)?.lower_bound)
            }
            _ => Ok(vec![f64::NEG_INFINITY; qs.len()]),
        }
    }

    fn has_sensor(&self) -> bool {
        self.sensor.is_some()
    }

    fn sensor_readings(&self) -> usize {
        self.sensor.as_ref().map_or(1, |(_, n)| *n)
    }

    fn sensor_bounds(
        &self,
        qs: &[Vec<f64>],
        confidence: f64,
        readings: usize,
    ) -> Result<Vec<SensorBound>, PlanningError> {
        check_lengths(&self.arm, qs)?;
        let Some((sensor, _)) = &self.sensor else {
            return Err(PlanningError::InvalidArgument(
                "this certifier has no sensor".into(),
            ));
        };
        if readings == 0 {
            return Err(PlanningError::InvalidArgument(
                "a sensor answer needs at least one reading".into(),
            ));
        }
        let z = z_for_confidence(confidence)?;
        let margin = sensor
            .noise_std()
            .map_or(f64::INFINITY, |s| z * s / (readings as f64).sqrt());
        Ok(sensor
            .read(qs, readings)?
            .into_iter()
            .map(|estimate| SensorBound {
                estimate,
                lower_bound: estimate - margin,
            })
            .collect())
    }
}

/// Options of [`certify`].
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct CertifyOptions {
    /// The clearance to prove.
    pub d_min: f64,
    /// The per-point confidence every bound is asked for (see [`point_confidence`]).
    pub point_confidence: f64,
    /// The most bounds one certificate may compute (the `m` of the union bound): every check
    /// point's model bound, sensor bound and sensor re-reading counts.
    pub max_check_points: usize,
    /// The most readings the sensor may average at one check point (see the module docs).
    pub max_readings: usize,
    /// The most refinement rounds (each at most one model and one sensor batch).
    pub max_rounds: usize,
    /// A check point whose model bound is below `d_min + sensor_switch` goes to the sensor.
    pub sensor_switch: f64,
    /// A bound below `d_min + refute_slack` cannot be certified around by splitting: the
    /// point is reported as a violation.
    pub refute_slack: f64,
    /// Before the first round, pieces longer than this (in the Lipschitz metric) are split.
    pub initial_spacing: f64,
    /// The most pieces one piece is split into per round.
    pub max_split: usize,
}

impl Default for CertifyOptions {
    fn default() -> Self {
        Self {
            d_min: 0.2,
            point_confidence: 1.0 - 0.05 / 1000.0,
            max_check_points: 1000,
            max_readings: 100,
            max_rounds: 12,
            sensor_switch: 0.1,
            refute_slack: 0.005,
            initial_spacing: 1.0,
            max_split: 64,
        }
    }
}

/// Who bounded a check point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum BoundSource {
    /// The model's calibrated lower bound.
    Model,
    /// Averaged sensor readings.
    Sensor,
}

/// A place where the path could not be certified, with the clearance it lacks.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct Violation {
    /// The segment: between waypoints `segment` and `segment + 1`.
    pub segment: usize,
    /// The position inside the segment, in `[0, 1]`.
    pub fraction: f64,
    /// The configuration.
    pub configuration: Vec<f64>,
    /// Its best lower bound.
    pub lower_bound: f64,
    /// Who gave it.
    pub source: BoundSource,
    /// The sensor's estimate there, when the sensor was asked.
    pub estimate: Option<f64>,
}

/// What a certification proved.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct Certificate {
    /// Whether `d >= d_min` is proven along the whole path (at the confidence of its bounds).
    pub certified: bool,
    /// A lower bound of the smallest distance along the whole path: the smallest
    /// `(l_a + l_b - L(a, b)) / 2` over the pieces (`-inf` where a piece has no bound).
    pub min_lower_bound: f64,
    /// Check points whose bounds the certificate uses.
    pub check_points: usize,
    /// Bounds computed (model and sensor, re-readings included): what the union bound counts.
    pub bounds: usize,
    /// Of the check points, bounded by the sensor.
    pub sensor_points: usize,
    /// Configurations the sensor answered (a re-reading counts again).
    pub oracle_calls: usize,
    /// Sensor readings taken, over every configuration it answered.
    pub sensor_readings: usize,
    /// Sensor requests (batches).
    pub oracle_batches: usize,
    /// Model requests (batches).
    pub model_batches: usize,
    /// Refinement rounds.
    pub rounds: usize,
    /// The share of the path's Lipschitz length whose pieces are proven.
    pub certified_share: f64,
    /// Where it failed (empty when certified).
    pub violations: Vec<Violation>,
    /// Why it is not certified, in words (empty when certified).
    pub reason: String,
    /// Every check point as it stood at the verdict, in path order: what a viewer draws
    /// (left out of the serialised form, which bench reports keep small).
    #[cfg_attr(feature = "serde", serde(skip))]
    pub points: Vec<CheckPoint>,
}

/// One check point of a certificate: where on the path it lies and what bounded it.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct CheckPoint {
    /// Its place on the path: `segment + fraction` (waypoint `t` at `t`).
    pub at: f64,
    /// Its lower bound at the certificate's per-point confidence (`-inf` while none).
    pub lower_bound: f64,
    /// Who gave the bound (the source still asked, where the budget ran out first).
    pub source: BoundSource,
    /// The sensor's averaged estimate, where the sensor was read.
    pub estimate: Option<f64>,
    /// Sensor readings averaged into `estimate` (0 where the sensor was not read).
    pub readings: usize,
}

#[derive(Debug, Clone)]
struct Point {
    /// `segment + fraction`
    at: f64,
    q: Vec<f64>,
    bound: f64,
    source: BoundSource,
    estimate: Option<f64>,
    /// the sensor readings behind `estimate`
    readings: usize,
    /// the readings to take when the point next goes to the sensor
    wanted: usize,
    /// still waiting for a bound
    pending: Option<BoundSource>,
}

impl Point {
    /// A point waiting for a bound from `pending`; `readings` per sensor answer.
    fn new(at: f64, q: Vec<f64>, pending: BoundSource, readings: usize) -> Self {
        Point {
            at,
            q,
            bound: f64::NEG_INFINITY,
            source: pending,
            estimate: None,
            readings: 0,
            wanted: readings,
            pending: Some(pending),
        }
    }

    /// Folds `fresh` readings answered by `answer` into this point's sensor estimate and bound.
    fn add_readings(&mut self, fresh: usize, answer: SensorBound) {
        let total = self.readings + fresh;
        let before = self.estimate.unwrap_or(0.0) * self.readings as f64;
        let estimate = (before + answer.estimate * fresh as f64) / total as f64;
        // the margin shrinks as one over the root of the readings averaged
        let margin = (answer.estimate - answer.lower_bound) * (fresh as f64 / total as f64).sqrt();
        let bound = estimate - margin;
        self.bound = if bound.is_nan() {
            f64::NEG_INFINITY
        } else {
            bound
        };
        self.estimate = Some(estimate);
        self.readings = total;
        self.source = BoundSource::Sensor;
        self.pending = None;
    }

    /// The readings to take again at this sensor point, whose piece failed: some when the
    /// bound leads `d_min` by less than its own noise margin and more readings could lift it
    /// above `d_min + refute_slack`; none when it is not the sensor's or has every reading it
    /// may take.
    fn rereading(&self, o: &CertifyOptions) -> Option<usize> {
        let estimate = self.estimate?;
        if self.source != BoundSource::Sensor || self.readings == 0 {
            return None;
        }
        let total = (4 * self.readings).min(o.max_readings);
        let margin = estimate - self.bound;
        if total <= self.readings || !margin.is_finite() {
            return None;
        }
        // the gap is the noise's: the bound leads d_min by less than its own noise margin
        let noise_bound = margin > self.bound - o.d_min;
        let best = estimate - margin * (self.readings as f64 / o.max_readings as f64).sqrt();
        (noise_bound && best >= o.d_min + o.refute_slack).then_some(total - self.readings)
    }
}

fn position(path: &[Vec<f64>], at: f64) -> Vec<f64> {
    let last = path.len() - 1;
    let t = (at.floor() as usize).min(last.saturating_sub(1));
    let s = (at - t as f64).clamp(0.0, 1.0);
    if s == 0.0 {
        path[t].clone()
    } else if s == 1.0 {
        path[t + 1].clone()
    } else {
        lerp(&path[t], &path[t + 1], s)
    }
}

/// Progress of a certification, for reporting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CertifyProgress {
    /// The round just finished.
    pub round: usize,
    /// Check points so far.
    pub check_points: usize,
    /// Share of the path's Lipschitz length proven so far.
    pub certified_share: f64,
    /// Sensor configurations so far.
    pub oracle_calls: usize,
}

/// Certifies the polyline `path` (see the module docs): `d >= options.d_min` everywhere on it,
/// with every bound asked at `options.point_confidence`.
///
/// In phases, each a function of this module: `validate` the options and the certifier, place
/// the `initial_points`, then round after round bound the pending points (`bound_with_model`,
/// `bound_with_sensor`), `test_pieces` and `refine` where a piece failed but can still pass;
/// at the end the `verdict`, and for a path not certified its `violations` and the `reason`.
pub fn certify(
    certifier: &dyn Certifier,
    lipschitz: &Lipschitz,
    path: &[Vec<f64>],
    options: &CertifyOptions,
    progress: &mut dyn FnMut(CertifyProgress),
) -> Result<Certificate, PlanningError> {
    let o = options;
    let sources = validate(certifier, path, o)?;
    let mut points = initial_points(lipschitz, path, o, &sources);
    let mut out = Certificate::empty();
    let total_length = lipschitz.path_length(path);
    let mut budget_spent = false;
    loop {
        if !bound_with_model(certifier, &mut points, &mut out, o, &sources)?
            || !bound_with_sensor(certifier, &mut points, &mut out, o)?
        {
            budget_spent = true;
            break;
        }
        for p in &mut points {
            p.pending = None;
        }
        out.rounds += 1;
        let tested = test_pieces(lipschitz, &points, o, &sources);
        out.certified_share = if total_length > 0.0 {
            (tested.proven / total_length).min(1.0)
        } else {
            1.0
        };
        progress(CertifyProgress {
            round: out.rounds,
            check_points: points.len(),
            certified_share: out.certified_share,
            oracle_calls: out.oracle_calls,
        });
        if tested.inserts.is_empty() && tested.rereads.is_empty() {
            break;
        }
        if out.rounds >= o.max_rounds {
            break;
        }
        if !refine(&mut points, tested, &out, o) {
            budget_spent = true;
            break;
        }
    }
    let all_proven = verdict(&mut out, &points, lipschitz, o, budget_spent);
    if out.certified {
        out.certified_share = 1.0;
        return Ok(out);
    }
    out.violations = violations(&points, path, lipschitz, o, all_proven);
    out.reason = reason(&out, o, budget_spent);
    Ok(out)
}

/// Who bounds the check points of one certification.
struct Sources {
    /// The source asked first at a new point: the model when it has bounds, else the sensor.
    first: BoundSource,
    /// The certifier has model bounds.
    model_first: bool,
    /// The certifier has a sensor.
    sensor: bool,
    /// Readings per sensor answer at a new point.
    base_readings: usize,
}

/// Checks the path, the options and the certifier before anything is asked.
fn validate(
    certifier: &dyn Certifier,
    path: &[Vec<f64>],
    o: &CertifyOptions,
) -> Result<Sources, PlanningError> {
    if path.is_empty() {
        return Err(PlanningError::InvalidArgument(
            "an empty path cannot be certified".into(),
        ));
    }
    if !(o.d_min.is_finite()
        && o.point_confidence > 0.0
        && o.point_confidence < 1.0
        && o.max_check_points >= 2
        && o.sensor_switch >= 0.0
        && o.refute_slack >= 0.0
        && o.initial_spacing > 0.0
        && o.max_split >= 2)
    {
        return Err(PlanningError::InvalidArgument(format!(
            "unusable certification options: {o:?}"
        )));
    }
    let model_first = certifier.has_model_bounds();
    let sensor = certifier.has_sensor();
    if !model_first && !sensor {
        return Err(PlanningError::InvalidArgument(
            "a certifier needs a model bound or a sensor".into(),
        ));
    }
    Ok(Sources {
        first: if model_first {
            BoundSource::Model
        } else {
            BoundSource::Sensor
        },
        model_first,
        sensor,
        base_readings: certifier.sensor_readings().max(1),
    })
}

/// The initial check points: the waypoints, plus even splits of the segments longer than
/// `initial_spacing`, all waiting for their first bound.
fn initial_points(
    lipschitz: &Lipschitz,
    path: &[Vec<f64>],
    o: &CertifyOptions,
    sources: &Sources,
) -> Vec<Point> {
    let (first, readings) = (sources.first, sources.base_readings);
    let mut points: Vec<Point> = vec![Point::new(0.0, path[0].clone(), first, readings)];
    for t in 0..path.len().saturating_sub(1) {
        let h = lipschitz.distance(&path[t], &path[t + 1]);
        let n = (h / o.initial_spacing).ceil().max(1.0) as usize;
        for i in 1..=n {
            let s = i as f64 / n as f64;
            let at = t as f64 + s;
            points.push(Point::new(at, position(path, at), first, readings));
        }
    }
    points
}

impl Certificate {
    /// Nothing proven yet, nothing asked.
    fn empty() -> Self {
        Certificate {
            certified: false,
            min_lower_bound: f64::NEG_INFINITY,
            check_points: 0,
            bounds: 0,
            sensor_points: 0,
            oracle_calls: 0,
            sensor_readings: 0,
            oracle_batches: 0,
            model_batches: 0,
            rounds: 0,
            certified_share: 0.0,
            violations: vec![],
            reason: String::new(),
            points: vec![],
        }
    }
}

/// Bounds every point waiting for the model, in one batch; a point whose model bound is
/// below `d_min + sensor_switch` then waits for the sensor (when there is one). `false`, with
/// nothing asked, when the batch would overspend the check-point budget.
fn bound_with_model(
    certifier: &dyn Certifier,
    points: &mut [Point],
    out: &mut Certificate,
    o: &CertifyOptions,
    sources: &Sources,
) -> Result<bool, PlanningError> {
    let model_idx: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].pending == Some(BoundSource::Model))
        .collect();
    if out.bounds + model_idx.len() > o.max_check_points {
        return Ok(false);
    }
    if !model_idx.is_empty() {
        let qs: Vec<Vec<f64>> = model_idx.iter().map(|&i| points[i].q.clone()).collect();
        let bounds = certifier.model_bounds(&qs, o.point_confidence)?;
        out.model_batches += 1;
        out.bounds += qs.len();
        for (&i, b) in model_idx.iter().zip(bounds) {
            let p = &mut points[i];
            p.bound = if b.is_nan() { f64::NEG_INFINITY } else { b };
            p.source = BoundSource::Model;
            p.pending = (sources.sensor && p.bound < o.d_min + o.sensor_switch)
                .then_some(BoundSource::Sensor);
        }
    }
    Ok(true)
}

/// Bounds every point waiting for the sensor, one batch per number of readings asked (first
/// readings, then each re-reading); the sensor's bound replaces the model's, as the
/// certificate uses one of them. `false`, with nothing asked, when the batches would
/// overspend the check-point budget.
fn bound_with_sensor(
    certifier: &dyn Certifier,
    points: &mut [Point],
    out: &mut Certificate,
    o: &CertifyOptions,
) -> Result<bool, PlanningError> {
    let sensor_idx: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].pending == Some(BoundSource::Sensor))
        .collect();
    if out.bounds + sensor_idx.len() > o.max_check_points {
        return Ok(false);
    }
    let mut counts: Vec<usize> = sensor_idx.iter().map(|&i| points[i].wanted).collect();
    counts.sort_unstable();
    counts.dedup();
    for n in counts {
        let idx: Vec<usize> = sensor_idx
            .iter()
            .copied()
            .filter(|&i| points[i].wanted == n)
            .collect();
        let qs: Vec<Vec<f64>> = idx.iter().map(|&i| points[i].q.clone()).collect();
        let answers = certifier.sensor_bounds(&qs, o.point_confidence, n)?;
        out.oracle_batches += 1;
        out.oracle_calls += qs.len();
        out.sensor_readings += qs.len() * n;
        out.bounds += qs.len();
        for (&i, a) in idx.iter().zip(answers) {
            points[i].add_readings(n, a);
        }
    }
    Ok(true)
}

/// What one round's test of the pieces found.
struct Tested {
    /// The Lipschitz length of the pieces proven.
    proven: f64,
    /// New points to insert before index `.0`, splitting a failing piece that can still pass.
    inserts: Vec<(usize, Vec<Point>)>,
    /// Sensor points to read again (index, readings), where the sensor's noise is the gap.
    rereads: Vec<(usize, usize)>,
}

/// Tests every piece between neighbouring points: proven when `(l_a + l_b - L(a, b)) / 2 >=
/// d_min`; else read again where the sensor's noise is the gap, else split where the weaker
/// end leaves slack for it, else (the weak end itself nearly below `d_min`) leave it failing.
fn test_pieces(
    lipschitz: &Lipschitz,
    points: &[Point],
    o: &CertifyOptions,
    sources: &Sources,
) -> Tested {
    let mut tested = Tested {
        proven: 0.0,
        inserts: vec![],
        rereads: vec![],
    };
    for k in 0..points.len().saturating_sub(1) {
        let (a, b) = (&points[k], &points[k + 1]);
        let h = lipschitz.distance(&a.q, &b.q);
        if (a.bound + b.bound - h) / 2.0 >= o.d_min {
            tested.proven += h;
            continue;
        }
        let again: Vec<(usize, usize)> = [(k, a), (k + 1, b)]
            .into_iter()
            .filter_map(|(i, p)| p.rereading(o).map(|n| (i, n)))
            .collect();
        if !again.is_empty() {
            tested.rereads.extend(again);
            continue;
        }
        let low = a.bound.min(b.bound);
        // the next points are bounded by whoever bounded the weaker end
        let low_source = if a.bound <= b.bound {
            a.source
        } else {
            b.source
        };
        let slack = low - o.d_min;
        if slack < o.refute_slack {
            // splitting cannot help: the weak end itself is (nearly) below d_min, and it
            // was already bounded by the best source there is
            continue;
        }
        let pieces = ((h / (2.0 * 0.9 * slack)).ceil() as usize).clamp(2, o.max_split);
        let source = if !sources.sensor || (sources.model_first && low_source == BoundSource::Model)
        {
            sources.first
        } else {
            BoundSource::Sensor
        };
        let new: Vec<Point> = (1..pieces)
            .map(|i| {
                let s = i as f64 / pieces as f64;
                let at = a.at + s * (b.at - a.at);
                Point::new(at, lerp(&a.q, &b.q, s), source, sources.base_readings)
            })
            .collect();
        tested.inserts.push((k + 1, new));
    }
    tested
}

/// Marks the points to read again and inserts the new ones, for the next round. `false`, with
/// nothing changed, when they would overspend the check-point budget.
fn refine(points: &mut Vec<Point>, tested: Tested, out: &Certificate, o: &CertifyOptions) -> bool {
    let Tested {
        inserts,
        mut rereads,
        ..
    } = tested;
    let added: usize = inserts.iter().map(|(_, v)| v.len()).sum::<usize>() + rereads.len();
    if out.bounds + added > o.max_check_points {
        return false;
    }
    rereads.sort_unstable();
    rereads.dedup();
    for &(i, n) in &rereads {
        points[i].pending = Some(BoundSource::Sensor);
        points[i].wanted = n;
    }
    for (at, new) in inserts.into_iter().rev() {
        points.splice(at..at, new);
    }
    true
}

/// The verdict, from the points as they stand: the smallest piece bound, the check points and
/// whether the path is certified (every piece proven, no point pending, the budget not spent).
/// Returns whether every piece is proven (the budget aside).
fn verdict(
    out: &mut Certificate,
    points: &[Point],
    lipschitz: &Lipschitz,
    o: &CertifyOptions,
    budget_spent: bool,
) -> bool {
    let mut min_piece = f64::INFINITY;
    let mut all = true;
    for w in points.windows(2) {
        let h = lipschitz.distance(&w[0].q, &w[1].q);
        let piece = (w[0].bound + w[1].bound - h) / 2.0;
        min_piece = min_piece.min(piece);
        if !(piece >= o.d_min) || w[0].pending.is_some() || w[1].pending.is_some() {
            all = false;
        }
    }
    if points.len() == 1 {
        min_piece = points[0].bound;
        all = points[0].bound >= o.d_min && points[0].pending.is_none();
    }
    out.min_lower_bound = if min_piece.is_nan() {
        f64::NEG_INFINITY
    } else {
        min_piece
    };
    out.check_points = points.len();
    out.points = points
        .iter()
        .map(|p| CheckPoint {
            at: p.at,
            lower_bound: p.bound,
            source: p.source,
            estimate: p.estimate,
            readings: p.readings,
        })
        .collect();
    out.sensor_points = points
        .iter()
        .filter(|p| p.source == BoundSource::Sensor && p.pending.is_none())
        .count();
    out.certified = all && !budget_spent;
    all
}

/// Every point whose bound lies below what its pieces need: the weakest point of every run of
/// failing pieces, with its place on the path.
fn violations(
    points: &[Point],
    path: &[Vec<f64>],
    lipschitz: &Lipschitz,
    o: &CertifyOptions,
    all_proven: bool,
) -> Vec<Violation> {
    let mut failing = vec![false; points.len()];
    for k in 0..points.len().saturating_sub(1) {
        let h = lipschitz.distance(&points[k].q, &points[k + 1].q);
        if !((points[k].bound + points[k + 1].bound - h) / 2.0 >= o.d_min) {
            failing[k] = true;
            failing[k + 1] = true;
        }
    }
    if points.len() == 1 && !all_proven {
        failing[0] = true;
    }
    let mut violations = vec![];
    let mut k = 0;
    while k < points.len() {
        if !failing[k] {
            k += 1;
            continue;
        }
        let mut weakest = k;
        while k < points.len() && failing[k] {
            if points[k].bound < points[weakest].bound {
                weakest = k;
            }
            k += 1;
        }
        let p = &points[weakest];
        let last = path.len().saturating_sub(1);
        let segment = (p.at.floor() as usize).min(last.saturating_sub(1));
        violations.push(Violation {
            segment,
            fraction: (p.at - segment as f64).clamp(0.0, 1.0),
            configuration: p.q.clone(),
            lower_bound: p.bound,
            source: p.source,
            estimate: p.estimate,
        });
    }
    violations
}

/// Why a path is not certified, in words.
fn reason(out: &Certificate, o: &CertifyOptions, budget_spent: bool) -> String {
    let unknown_noise = out.violations.iter().any(|v| {
        v.source == BoundSource::Sensor
            && v.lower_bound == f64::NEG_INFINITY
            && v.estimate.is_some_and(f64::is_finite)
    });
    if unknown_noise {
        "the sensor's noise is unknown, so its readings bound nothing".to_string()
    } else if budget_spent {
        format!(
            "the check-point budget ({}) was spent before every piece was proven",
            o.max_check_points
        )
    } else if out.violations.iter().any(|v| v.lower_bound < o.d_min) {
        let worst = out
            .violations
            .iter()
            .map(|v| v.lower_bound)
            .fold(f64::INFINITY, f64::min);
        format!(
            "{} place(s) where the best lower bound is below d_min = {} (lowest {worst:.3})",
            out.violations.len(),
            o.d_min
        )
    } else {
        format!(
            "{} place(s) too close to d_min = {} to prove within {} rounds",
            out.violations.len(),
            o.d_min,
            o.max_rounds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Obstacle;
    use crate::oracle::SimulatedOracle;
    use crate::sampling::uniform_configurations;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::time::Duration;

    fn wall() -> Arc<Scene> {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let obstacle = Obstacle::rectangle(0, [2.6, 0.0], [0.3, 0.4]).unwrap();
        Arc::new(Scene::new(arm, vec![obstacle]))
    }

    #[test]
    fn lipschitz_weights_of_a_uniform_arm() {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let l = Lipschitz::of_arm(&arm);
        let corner = 1.0f64.hypot(0.1);
        let want = [2.0 + corner, 1.0 + corner, corner];
        for (a, b) in l.weights().iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        // a long thin last link behind a wide short one: the wide link's corner can be the
        // farthest from its own joint only when nothing lies beyond it
        let arm = Arm::new(
            vec![
                crate::robot::Link {
                    length: 0.1,
                    width: 2.0,
                },
                crate::robot::Link {
                    length: 0.1,
                    width: 0.1,
                },
            ],
            None,
        )
        .unwrap();
        let l = Lipschitz::of_arm(&arm);
        assert!((l.weights()[0] - 0.1f64.hypot(1.0)).abs() < 1e-12);
        assert!((l.weights()[1] - 0.1f64.hypot(0.05)).abs() < 1e-12);
    }

    /// `|d(q) - d(q')| <= L(q, q')` for the exact signed distance, on near and far pairs, in
    /// collision and apart, for two arms and obstacles.
    #[test]
    fn the_lipschitz_bound_holds_for_the_exact_signed_distance() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let scenes = [
            wall(),
            Arc::new(crate::scenario::paper_scene(2, 7).unwrap()),
            Arc::new(Scene::new(
                Arm::new(
                    vec![
                        crate::robot::Link {
                            length: 1.5,
                            width: 0.5,
                        },
                        crate::robot::Link {
                            length: 0.5,
                            width: 0.3,
                        },
                    ],
                    None,
                )
                .unwrap(),
                vec![Obstacle::rectangle(0, [1.2, 0.9], [0.4, 0.2]).unwrap()],
            )),
        ];
        let mut tight: f64 = 0.0;
        let mut negative = 0;
        for scene in &scenes {
            let l = Lipschitz::of_arm(scene.arm());
            let qs = uniform_configurations(scene.arm(), 3000, 5);
            for q in &qs {
                let scale = [1e-3, 1e-2, 0.1, 1.0][rng.random_range(0..4)];
                let p: Vec<f64> = q
                    .iter()
                    .map(|x| x + scale * rng.random_range(-1.0..1.0))
                    .collect();
                let (a, b) = (scene.signed_distance(q), scene.signed_distance(&p));
                if a < 0.0 || b < 0.0 {
                    negative += 1;
                }
                let bound = l.distance(q, &p);
                assert!(
                    (a - b).abs() <= bound + 1e-9,
                    "|{a} - {b}| > {bound} at {q:?} -> {p:?}"
                );
                if bound > 0.0 {
                    tight = tight.max((a - b).abs() / bound);
                }
            }
        }
        assert!(negative > 100, "too few pairs in collision: {negative}");
        // the bound is not vacuous: some pairs come close to it
        assert!(tight > 0.5, "largest ratio {tight}");
    }

    #[test]
    fn bonferroni() {
        assert!((point_confidence(0.95, 100).unwrap() - 0.9995).abs() < 1e-15);
        assert!(point_confidence(1.0, 10).is_err());
        assert!(point_confidence(0.9, 0).is_err());
    }

    fn options() -> CertifyOptions {
        CertifyOptions {
            point_confidence: point_confidence(0.95, 1000).unwrap(),
            ..CertifyOptions::default()
        }
    }

    #[test]
    fn a_straight_path_far_from_the_obstacle_is_certified_without_the_sensor() {
        let scene = wall();
        // folded back, away from the wall at x = 2.3
        let path = vec![vec![2.4, 0.3, 0.2], vec![3.0, -0.2, 0.1]];
        let sensor = SimulatedOracle::new(scene.clone(), 0.05, 3, Duration::ZERO).unwrap();
        let arm = Arc::new(scene.arm().clone());
        // no model bound: the sensor alone, and the exact geometry alone
        let exact = ExactCertifier::new(scene.clone());
        let l = Lipschitz::of_arm(scene.arm());
        let c = certify(&exact, &l, &path, &options(), &mut |_| {}).unwrap();
        assert!(c.certified, "{c:?}");
        assert_eq!(c.oracle_calls, 0);
        assert!(c.min_lower_bound >= 0.2);
        assert!(c.violations.is_empty());
        // a GP trained on exact labels: far from the wall its bound suffices
        let qs = uniform_configurations(&arm, 300, 1);
        let ys: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
        let gp = crate::gp::GpModel::fit(
            arm.clone(),
            crate::kernel::KernelKind::Fk,
            crate::gp::Hyperparameters {
                gamma: 1.0,
                amplitude: 1.0,
                noise_std: 0.02,
                mean: 1.0,
            },
            qs,
            ys,
        )
        .unwrap();
        let model = Arc::new(Model::from(gp));
        let truth = super::super::dense_min_distance(&scene, &path, 0.01).0;
        assert!(truth > 1.5, "{truth}");
        let with_sensor = ModelCertifier::new(
            arm.clone(),
            Some(model),
            Some((Arc::new(sensor) as Arc<dyn Oracle>, 5)),
        )
        .unwrap();
        let c = certify(&with_sensor, &l, &path, &options(), &mut |_| {}).unwrap();
        assert!(c.certified, "{c:?}");
        assert_eq!(c.oracle_calls, 0, "{c:?}");
        assert_eq!(c.oracle_batches, 0);
    }

    #[test]
    fn a_path_through_the_obstacle_is_never_certified() {
        let scene = wall();
        let arm = Arc::new(scene.arm().clone());
        // pointing at the wall from below to above: the straight arm sweeps through it, while
        // both ends are well clear of it
        let path = vec![vec![-0.8, 0.0, 0.0], vec![0.8, 0.0, 0.0]];
        assert!(scene.signed_distance(&path[0]) > 0.3);
        assert!(scene.signed_distance(&path[1]) > 0.3);
        let l = Lipschitz::of_arm(scene.arm());
        let exact = ExactCertifier::new(scene.clone());
        let c = certify(&exact, &l, &path, &options(), &mut |_| {}).unwrap();
        assert!(!c.certified);
        assert!(c.min_lower_bound < 0.0, "{c:?}");
        assert!(!c.violations.is_empty());
        let v = &c.violations[0];
        assert_eq!(v.segment, 0);
        assert!((v.fraction - 0.5).abs() < 0.2, "{v:?}");
        assert!(!c.reason.is_empty());
        // the sensor alone (no model), a noise-free one and a noisy one
        for noise in [0.0, 0.05] {
            let sensor = SimulatedOracle::new(scene.clone(), noise, 9, Duration::ZERO).unwrap();
            let c = ModelCertifier::new(
                arm.clone(),
                None,
                Some((Arc::new(sensor) as Arc<dyn Oracle>, 5)),
            )
            .unwrap();
            let cert = certify(&c, &l, &path, &options(), &mut |_| {}).unwrap();
            assert!(!cert.certified, "noise {noise}: {cert:?}");
            assert!(cert.oracle_calls > 0);
            assert!(cert.violations.iter().any(|v| v.estimate.unwrap() < 0.2));
        }
    }

    #[test]
    fn the_budget_and_bad_options_are_respected() {
        let scene = wall();
        let l = Lipschitz::of_arm(scene.arm());
        let exact = ExactCertifier::new(scene.clone());
        // the straight arm just above the wall, turning away from it: d rises from about 0.24
        let theta = (0..400)
            .map(|i| 0.2 + 0.002 * i as f64)
            .find(|t| scene.signed_distance(&[*t, 0.0, 0.0]) >= 0.24)
            .unwrap();
        let path = vec![vec![theta, 0.0, 0.0], vec![theta + 0.2, 0.0, 0.0]];
        let truth = super::super::dense_min_distance(&scene, &path, 0.001).0;
        assert!((0.24..0.25).contains(&truth), "{truth}");
        let c = certify(&exact, &l, &path, &options(), &mut |_| {}).unwrap();
        assert!(c.certified, "{c:?}");
        assert!(c.check_points > 4, "{c:?}");
        assert!(c.min_lower_bound >= 0.2 && c.min_lower_bound <= truth + 1e-9);
        check_points_agree(&c, 1);
        assert!(c.points.iter().all(|p| p.source == BoundSource::Model));
        let tight = CertifyOptions {
            max_check_points: 4,
            ..options()
        };
        let c = certify(&exact, &l, &path, &tight, &mut |_| {}).unwrap();
        assert!(!c.certified, "{c:?}");
        assert!(c.reason.contains("budget"), "{}", c.reason);
        // a larger d_min than the path has is refuted, not certified
        let high = CertifyOptions {
            d_min: truth + 0.01,
            ..options()
        };
        let c = certify(&exact, &l, &path, &high, &mut |_| {}).unwrap();
        assert!(!c.certified);
        assert!(c.violations[0].fraction < 0.1, "{:?}", c.violations);
        let bad = CertifyOptions {
            point_confidence: 1.0,
            ..options()
        };
        assert!(certify(&exact, &l, &path, &bad, &mut |_| {}).is_err());
        assert!(certify(&exact, &l, &[], &options(), &mut |_| {}).is_err());
    }

    /// A path about 0.27 from the wall: five readings leave a noise margin of about 0.09 at the
    /// per-point confidence, too much to prove 0.2; reading the close points again (up to
    /// `max_readings`) proves it, and the sensor's bounds still never exceed the truth.
    #[test]
    fn a_close_path_is_proven_by_reading_the_sensor_again() {
        let scene = wall();
        let arm = Arc::new(scene.arm().clone());
        let l = Lipschitz::of_arm(scene.arm());
        let theta = (0..400)
            .map(|i| 0.2 + 0.002 * i as f64)
            .find(|t| scene.signed_distance(&[*t, 0.0, 0.0]) >= 0.27)
            .unwrap();
        let path = vec![vec![theta, 0.0, 0.0], vec![theta + 0.15, 0.0, 0.0]];
        let truth = super::super::dense_min_distance(&scene, &path, 0.001).0;
        assert!((0.27..0.28).contains(&truth), "{truth}");
        let certifier = |seed| {
            let sensor = SimulatedOracle::new(scene.clone(), 0.05, seed, Duration::ZERO).unwrap();
            ModelCertifier::new(
                arm.clone(),
                None,
                Some((Arc::new(sensor) as Arc<dyn Oracle>, 5)),
            )
            .unwrap()
        };
        let once = CertifyOptions {
            max_readings: 5,
            ..options()
        };
        let c = certify(&certifier(3), &l, &path, &once, &mut |_| {}).unwrap();
        assert!(!c.certified, "{c:?}");
        assert_eq!(c.sensor_readings, 5 * c.oracle_calls);
        for seed in 0..5 {
            let c = certify(&certifier(seed), &l, &path, &options(), &mut |_| {}).unwrap();
            assert!(c.certified, "seed {seed}: {}", c.reason);
            assert!(
                c.min_lower_bound >= 0.2 && c.min_lower_bound <= truth,
                "{c:?}"
            );
            assert!(c.sensor_readings > 5 * c.oracle_calls, "{c:?}");
            assert!(c.bounds >= c.check_points && c.bounds <= options().max_check_points);
            check_points_agree(&c, 1);
        }
    }

    /// The certificate's points: one per check point, in path order from the start to the
    /// goal, every reading counted once, none weaker than the path's bound.
    fn check_points_agree(c: &Certificate, segments: usize) {
        assert_eq!(c.points.len(), c.check_points);
        assert_eq!(c.points[0].at, 0.0);
        assert_eq!(c.points.last().map(|p| p.at), Some(segments as f64));
        assert!(
            c.points.windows(2).all(|w| w[0].at < w[1].at),
            "{:?}",
            c.points
        );
        let sensor: Vec<&CheckPoint> = c
            .points
            .iter()
            .filter(|p| p.source == BoundSource::Sensor)
            .collect();
        assert_eq!(sensor.len(), c.sensor_points);
        assert!(sensor
            .iter()
            .all(|p| p.readings > 0 && p.estimate.is_some()));
        let readings: usize = c.points.iter().map(|p| p.readings).sum();
        assert_eq!(readings, c.sensor_readings);
        assert!(c.points.iter().all(|p| p.lower_bound >= c.min_lower_bound));
    }

    #[test]
    fn a_sensor_of_unknown_noise_cannot_certify() {
        struct Unknown(SimulatedOracle);
        impl Oracle for Unknown {
            fn read(
                &self,
                qs: &[Vec<f64>],
                repeats: usize,
            ) -> Result<Vec<f64>, crate::OracleError> {
                self.0.read(qs, repeats)
            }
            fn noise_std(&self) -> Option<f64> {
                None
            }
        }
        let scene = wall();
        let arm = Arc::new(scene.arm().clone());
        let sensor = Unknown(SimulatedOracle::new(scene.clone(), 0.0, 1, Duration::ZERO).unwrap());
        let c =
            ModelCertifier::new(arm, None, Some((Arc::new(sensor) as Arc<dyn Oracle>, 5))).unwrap();
        let l = Lipschitz::of_arm(scene.arm());
        let path = vec![vec![2.4, 0.3, 0.2], vec![3.0, -0.2, 0.1]];
        let cert = certify(&c, &l, &path, &options(), &mut |_| {}).unwrap();
        assert!(!cert.certified);
        assert!(cert.reason.contains("noise"), "{}", cert.reason);
    }
}
