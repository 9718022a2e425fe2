//! A TrajOpt-style sequential convex optimiser of a waypoint path, with clarabel QP subproblems.
//!
//! Variables are the interior waypoints `q_1 .. q_{T-2}` (start and goal are not variables, so
//! they stay exactly as given). Each iteration linearises the distance at the constraint points
//! with the model's gradient and solves a convex QP for a step `delta`:
//!
//! - **path cost**: the squared end-effector displacements linearised through the EE Jacobian
//!   plus a small weight on squared joint steps (it fixes the arm's null space),
//!   `E = sum_t |p(q_{t+1}) - p(q_t)|^2 + w |q_{t+1} - q_t|^2`. For a fixed number of waypoints
//!   `sqrt(T E)` bounds the EE length `L` from above and meets it on a constant-speed path;
//!   the true `L` is what is reported.
//! - **(a) clearance constraint**: minimise `E / (2 E_0)` subject to `d(q) >= d_min`.
//! - **(b) clearance maximisation**: minimise `exp(-min_t d(q_t)) L`, i.e. its logarithm
//!   `log L - min_t d`, written `1/2 log E - s` with an epigraph variable `s <= d(q_k)`
//!   (linearised) for every constraint point and `s <= d(start), d(goal)`. The QP uses the
//!   convex part of `1/2 log E` (its Gauss-Newton quadratic divided by `2 E`); the
//!   `d >= d_min` constraints are kept as in (a).
//! - **constraint points**: the interior waypoints and `segment_points` evenly spaced points
//!   inside every segment (a point at `(1 - s) q_t + s q_{t+1}` passes its gradient to the two
//!   waypoints with weights `1 - s` and `s`), so the path is constrained between waypoints
//!   too: a 0.2 rad step of a 7-link arm sweeps its distal links through a long arc.
//! - **L1 penalty**: `d(q_k) + g_k . delta + slack_k >= d_min`, `slack_k >= 0`, cost
//!   `mu sum slack_k`; when the inner loop has converged with a violation left, `mu` grows
//!   by `penalty_factor` up to `penalty_max`.
//! - **steps**: `|q_{t+1} - q_t|_inf <= dq` (the max-norm, per joint, linear and exact) and the
//!   joint limits are hard linear constraints; the seed satisfies them so every QP is feasible.
//! - **trust region**: a box `|delta|_inf <= radius`. A step is accepted when the true merit
//!   (the exact cost plus `mu` times the true violations) improves by at least 10% of what
//!   the QP predicted; the radius grows by half above 75% and halves below 25% (and on rejection).

use super::distance::DistanceModel;
use super::{end_effector_length, PlanningError};
use crate::robot::Arm;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT::NonnegativeConeT,
};
use std::time::Instant;

/// The relative excess over `dq` a seed's steps may have (the QP solver's accuracy).
const SEED_STEP_TOLERANCE: f64 = 1e-4;

/// Which problem is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Formulation {
    /// (a) minimise the EE path length subject to `d >= d_min`.
    Clearance,
    /// (b) minimise `exp(-min d) L` (with the same `d >= d_min` constraints).
    Maximize,
}

impl Formulation {
    /// Every formulation, in the order the command lines list them.
    pub const ALL: [Formulation; 2] = [Formulation::Clearance, Formulation::Maximize];

    /// The name used on the command line and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Formulation::Clearance => "clearance",
            Formulation::Maximize => "maximize",
        }
    }
}

impl std::fmt::Display for Formulation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Formulation {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|f| f.as_str() == s)
            .ok_or_else(|| format!("unknown formulation {s:?}: use clearance or maximize"))
    }
}

/// Options of [`optimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct OptimizerOptions {
    /// The problem.
    pub formulation: Formulation,
    /// The required clearance.
    pub d_min: f64,
    /// The largest joint step between waypoints (max-norm, radians).
    pub dq: f64,
    /// Weight of the squared joint steps in the path cost.
    pub joint_weight: f64,
    /// Constraint points inside every segment, evenly spaced (1: the midpoint); the
    /// waypoints are always constrained.
    pub segment_points: usize,
    /// Initial trust-region radius (radians per joint).
    pub trust_initial: f64,
    /// The inner loop stops when the radius falls below this.
    pub trust_min: f64,
    /// The largest radius.
    pub trust_max: f64,
    /// Initial penalty weight `mu`.
    pub penalty_initial: f64,
    /// Factor by which `mu` grows.
    pub penalty_factor: f64,
    /// The largest `mu`.
    pub penalty_max: f64,
    /// A constraint counts as met when violated by at most this.
    pub tolerance: f64,
    /// The inner loop stops when the QP predicts less improvement than this (relative to
    /// `1 + |merit|`).
    pub improvement_tolerance: f64,
    /// At most this many QPs in all.
    pub max_iterations: usize,
}

impl Default for OptimizerOptions {
    fn default() -> Self {
        Self {
            formulation: Formulation::Clearance,
            d_min: 0.2,
            dq: 0.2,
            joint_weight: 0.05,
            segment_points: 3,
            trust_initial: 0.2,
            trust_min: 1e-3,
            trust_max: 1.0,
            penalty_initial: 10.0,
            penalty_factor: 10.0,
            penalty_max: 1e4,
            tolerance: 1e-4,
            improvement_tolerance: 1e-3,
            max_iterations: 100,
        }
    }
}

/// The optimised path and how it was found.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct OptimizedPath {
    /// The waypoints, start and goal exactly as given.
    pub path: Vec<Vec<f64>>,
    /// The true end-effector path length `L`.
    pub length: f64,
    /// The model's smallest distance over the waypoints and the points inside the segments.
    pub min_distance: f64,
    /// The model's largest violation of `d >= d_min` at the constraint points (0 when met).
    pub max_violation: f64,
    /// QPs solved.
    pub iterations: usize,
    /// Calls of the distance model.
    pub evaluations: usize,
    /// Wall time.
    pub seconds: f64,
}

/// A constraint point of its own: `d >= required` at `(1 - fraction) q_t + fraction q_{t+1}`,
/// `t = segment`. A repair adds these where a path could not be certified.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct ExtraConstraint {
    /// The segment, between waypoints `segment` and `segment + 1`.
    pub segment: usize,
    /// The position inside it, in `[0, 1]`.
    pub fraction: f64,
    /// The model's distance required there.
    pub required: f64,
}

/// Where the constraint points sit: waypoint `t` with weight 1, or a point inside segment `t`;
/// and what each requires.
struct Layout {
    waypoints: usize,
    dof: usize,
    points: Vec<Vec<(usize, f64)>>,
    required: Vec<f64>,
}

impl Layout {
    fn new(
        waypoints: usize,
        dof: usize,
        segment_points: usize,
        d_min: f64,
        extra: &[ExtraConstraint],
    ) -> Self {
        let mut points: Vec<Vec<(usize, f64)>> =
            (1..waypoints - 1).map(|t| vec![(t, 1.0)]).collect();
        for t in 0..waypoints - 1 {
            for i in 1..=segment_points {
                let s = i as f64 / (segment_points + 1) as f64;
                points.push(vec![(t, 1.0 - s), (t + 1, s)]);
            }
        }
        let mut required = vec![d_min; points.len()];
        for c in extra {
            let s = c.fraction.clamp(0.0, 1.0);
            points.push(vec![(c.segment, 1.0 - s), (c.segment + 1, s)]);
            required.push(c.required);
        }
        Self {
            waypoints,
            dof,
            points,
            required,
        }
    }

    fn variables(&self) -> usize {
        (self.waypoints - 2) * self.dof
    }

    fn var(&self, t: usize, j: usize) -> Option<usize> {
        (t > 0 && t + 1 < self.waypoints).then(|| (t - 1) * self.dof + j)
    }

    fn configurations(&self, path: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.points
            .iter()
            .map(|parts| {
                let mut q = vec![0.0; self.dof];
                for &(t, w) in parts {
                    for (a, b) in q.iter_mut().zip(&path[t]) {
                        *a += w * b;
                    }
                }
                q
            })
            .collect()
    }

    /// `g_k . delta` for constraint point `k`, as sparse `(variable, coefficient)` pairs.
    fn row(&self, k: usize, gradient: &[f64]) -> Vec<(usize, f64)> {
        let mut row = vec![];
        for &(t, w) in &self.points[k] {
            for (j, g) in gradient.iter().enumerate() {
                if let Some(v) = self.var(t, j) {
                    row.push((v, w * g));
                }
            }
        }
        row
    }
}

/// A sparse linear form: `(variable, coefficient)` pairs.
type Row = Vec<(usize, f64)>;

/// The model's view of one path.
struct Evaluation {
    distances: Vec<f64>,
    gradients: Vec<Vec<f64>>,
    energy: f64,
    ee: Vec<[f64; 2]>,
}

struct Problem<'a> {
    arm: &'a Arm,
    model: &'a dyn DistanceModel,
    options: &'a OptimizerOptions,
    layout: Layout,
    /// `min(d(start), d(goal))`
    ends: f64,
    /// the initial path cost, scaling (a)
    energy0: f64,
    evaluations: usize,
}

fn ee_jacobian(arm: &Arm, q: &[f64]) -> [Vec<f64>; 2] {
    let joints = arm.joint_positions(q);
    let tip = joints[joints.len() - 1];
    let n = arm.dof();
    let (mut jx, mut jy) = (vec![0.0; n], vec![0.0; n]);
    for j in 0..n {
        jx[j] = -(tip[1] - joints[j][1]);
        jy[j] = tip[0] - joints[j][0];
    }
    [jx, jy]
}

impl Problem<'_> {
    fn energy(&self, path: &[Vec<f64>], ee: &[[f64; 2]]) -> f64 {
        let w = self.options.joint_weight;
        (0..path.len() - 1)
            .map(|t| {
                let (a, b) = (ee[t], ee[t + 1]);
                let dq: f64 = path[t]
                    .iter()
                    .zip(&path[t + 1])
                    .map(|(x, y)| (y - x) * (y - x))
                    .sum();
                (b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + w * dq
            })
            .sum()
    }

    fn evaluate(&mut self, path: &[Vec<f64>]) -> Result<Evaluation, PlanningError> {
        self.evaluate_inner(path, false)
    }

    /// [`Problem::evaluate`], also setting `ends` from the same model call.
    fn evaluate_with_ends(&mut self, path: &[Vec<f64>]) -> Result<Evaluation, PlanningError> {
        self.evaluate_inner(path, true)
    }

    fn evaluate_inner(
        &mut self,
        path: &[Vec<f64>],
        with_ends: bool,
    ) -> Result<Evaluation, PlanningError> {
        let mut points = self.layout.configurations(path);
        if with_ends {
            points.push(path[0].clone());
            points.push(path[path.len() - 1].clone());
        }
        let mut answers = self.model.distances_with_gradients(&points)?;
        if answers.len() != points.len() {
            return Err(PlanningError::model(crate::CoreError::InvalidArgument(
                format!(
                    "the model answered {} of {} configurations",
                    answers.len(),
                    points.len()
                ),
            )));
        }
        if with_ends {
            let goal = answers.pop().map_or(f64::INFINITY, |a| a.0);
            let start = answers.pop().map_or(f64::INFINITY, |a| a.0);
            self.ends = start.min(goal);
        }
        self.evaluations += 1;
        let ee: Vec<[f64; 2]> = path.iter().map(|q| self.arm.end_effector(q)).collect();
        let energy = self.energy(path, &ee);
        let (distances, gradients) = answers.into_iter().unzip();
        Ok(Evaluation {
            distances,
            gradients,
            energy,
            ee,
        })
    }

    fn violation(&self, k: usize, d: f64) -> f64 {
        (self.layout.required[k] - d).max(0.0)
    }

    fn max_violation(&self, distances: &[f64]) -> f64 {
        distances
            .iter()
            .enumerate()
            .map(|(k, &d)| self.violation(k, d))
            .fold(0.0, f64::max)
    }

    /// The merit of a path given the (true or linearised) distances and path cost.
    fn merit(&self, distances: &[f64], energy: f64, reference: f64, mu: f64) -> f64 {
        let penalty: f64 = distances
            .iter()
            .enumerate()
            .map(|(k, &d)| self.violation(k, d))
            .sum::<f64>()
            * mu;
        match self.options.formulation {
            Formulation::Clearance => energy / (2.0 * self.energy0) + penalty,
            Formulation::Maximize => {
                let s = distances.iter().fold(self.ends, |a, &d| a.min(d));
                // 1/2 log E, or its convex model (E - E_ref) / (2 E_ref) + 1/2 log E_ref
                let cost = if reference > 0.0 {
                    (energy - reference) / (2.0 * reference) + 0.5 * reference.ln()
                } else {
                    0.5 * energy.max(1e-300).ln()
                };
                cost - s + penalty
            }
        }
    }

    fn true_merit(&self, e: &Evaluation, mu: f64) -> f64 {
        self.merit(&e.distances, e.energy, 0.0, mu)
    }

    #[allow(clippy::needless_range_loop)] // indices of waypoints, joints and EE axes
    /// The residual rows of the linearised path cost for segment `t`: `(r, [(var, coeff)])`.
    fn cost_rows(
        &self,
        path: &[Vec<f64>],
        e: &Evaluation,
        jac: &[[Vec<f64>; 2]],
        t: usize,
    ) -> Vec<(f64, Row)> {
        let sw = self.options.joint_weight.sqrt();
        let dof = self.layout.dof;
        let mut rows = Vec::with_capacity(2 + dof);
        for c in 0..2 {
            let mut row = vec![];
            for j in 0..dof {
                if let Some(v) = self.layout.var(t, j) {
                    row.push((v, -jac[t][c][j]));
                }
                if let Some(v) = self.layout.var(t + 1, j) {
                    row.push((v, jac[t + 1][c][j]));
                }
            }
            rows.push((e.ee[t + 1][c] - e.ee[t][c], row));
        }
        for j in 0..dof {
            let mut row = vec![];
            if let Some(v) = self.layout.var(t, j) {
                row.push((v, -sw));
            }
            if let Some(v) = self.layout.var(t + 1, j) {
                row.push((v, sw));
            }
            rows.push((sw * (path[t + 1][j] - path[t][j]), row));
        }
        rows
    }

    #[allow(clippy::needless_range_loop)] // waypoint and joint indices into several arrays
    /// Solves the QP at `path`; returns the step and the model merit it predicts.
    fn subproblem(
        &self,
        path: &[Vec<f64>],
        e: &Evaluation,
        radius: f64,
        mu: f64,
    ) -> Result<Option<(Vec<f64>, f64)>, PlanningError> {
        let layout = &self.layout;
        let nd = layout.variables();
        let maximize = self.options.formulation == Formulation::Maximize;
        // only the constraint points whose linearisation can reach their requirement (or, for
        // (b), the minimum) within the trust region enter the QP: a step moves a point's
        // linearised distance by at most radius * |g|_1
        let reach: Vec<f64> = e
            .gradients
            .iter()
            .map(|g| radius * g.iter().map(|x| x.abs()).sum::<f64>())
            .collect();
        let lowest = e.distances.iter().fold(self.ends, |a, &d| a.min(d));
        let widest = reach.iter().fold(0.0f64, |a, &r| a.max(r));
        let active: Vec<usize> = (0..layout.points.len())
            .filter(|&i| {
                let d = e.distances[i];
                d - layout.required[i] <= 2.0 * reach[i] + 0.02
                    || (maximize && d - lowest <= 2.0 * (reach[i] + widest) + 0.02)
            })
            .collect();
        let k = active.len();
        let n = nd + k + usize::from(maximize);
        let scale = if maximize { e.energy } else { self.energy0 };
        let jac: Vec<[Vec<f64>; 2]> = path.iter().map(|q| ee_jacobian(self.arm, q)).collect();
        let (mut pi, mut pj, mut pv) = (vec![], vec![], vec![]);
        let mut q = vec![0.0; n];
        let segments: Vec<Vec<(f64, Row)>> = (0..path.len() - 1)
            .map(|t| self.cost_rows(path, e, &jac, t))
            .collect();
        for (r, row) in segments.iter().flatten() {
            for &(a, ca) in row {
                q[a] += ca * r / scale;
                for &(b, cb) in row {
                    if a <= b {
                        pi.push(a);
                        pj.push(b);
                        pv.push(ca * cb / scale);
                    }
                }
            }
        }
        for qk in q.iter_mut().skip(nd).take(k) {
            *qk = mu;
        }
        if maximize {
            q[n - 1] = -1.0;
        }
        let p = CscMatrix::new_from_triplets(n, n, pi, pj, pv);
        // A x <= b, one row at a time
        let (mut ai, mut aj, mut av, mut b) = (vec![], vec![], vec![], vec![]);
        let mut push = |entries: &[(usize, f64)], rhs: f64, b: &mut Vec<f64>| {
            let r = b.len();
            for &(c, v) in entries {
                ai.push(r);
                aj.push(c);
                av.push(v);
            }
            b.push(rhs);
        };
        let limits = self.arm.joint_limits();
        for t in 1..path.len() - 1 {
            for (j, &(lo, hi)) in limits.iter().enumerate() {
                let Some(v) = layout.var(t, j) else { continue };
                let x = path[t][j];
                push(&[(v, 1.0)], radius.min(hi - x).max(0.0), &mut b);
                push(&[(v, -1.0)], radius.min(x - lo).max(0.0), &mut b);
            }
        }
        let dq = self.options.dq;
        for t in 0..path.len() - 1 {
            for j in 0..layout.dof {
                let (a, c) = (layout.var(t, j), layout.var(t + 1, j));
                if a.is_none() && c.is_none() {
                    continue;
                }
                let gap = path[t + 1][j] - path[t][j];
                let mut up = vec![];
                let mut down = vec![];
                if let Some(c) = c {
                    up.push((c, 1.0));
                    down.push((c, -1.0));
                }
                if let Some(a) = a {
                    up.push((a, -1.0));
                    down.push((a, 1.0));
                }
                push(&up, (dq - gap).max(0.0), &mut b);
                push(&down, (dq + gap).max(0.0), &mut b);
            }
        }
        let rows: Vec<Vec<(usize, f64)>> = active
            .iter()
            .map(|&i| layout.row(i, &e.gradients[i]))
            .collect();
        for (slot, (row, &i)) in rows.iter().zip(&active).enumerate() {
            let mut entries: Vec<(usize, f64)> = row.iter().map(|&(v, g)| (v, -g)).collect();
            entries.push((nd + slot, -1.0));
            push(&entries, e.distances[i] - layout.required[i], &mut b);
            push(&[(nd + slot, -1.0)], 0.0, &mut b);
            if maximize {
                let mut entries: Vec<(usize, f64)> = row.iter().map(|&(v, g)| (v, -g)).collect();
                entries.push((n - 1, 1.0));
                push(&entries, e.distances[i], &mut b);
            }
        }
        if maximize {
            push(&[(n - 1, 1.0)], self.ends, &mut b);
        }
        let m = b.len();
        let a = CscMatrix::new_from_triplets(m, n, ai, aj, av);
        let cones = [NonnegativeConeT(m)];
        let settings = DefaultSettings {
            verbose: false,
            max_iter: 100,
            // a step direction is all that is needed: 1e-6 instead of 1e-8
            tol_gap_abs: 1e-6,
            tol_gap_rel: 1e-6,
            tol_feas: 1e-6,
            // the solver checks its residuals against the tolerances above whatever the
            // accuracy of each KKT solve; refining every solve cost a third of the QP's time
            // and gave the same paths on the exact geometry
            iterative_refinement_enable: false,
            ..DefaultSettings::default()
        };
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| PlanningError::Solver(format!("{e}")))?;
        solver.solve();
        if !matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            return Ok(None);
        }
        let step: Vec<f64> = solver.solution.x[..nd].to_vec();
        // the model's merit at the step, from the linearisations themselves
        let mut linear = e.distances.clone();
        for (row, &i) in rows.iter().zip(&active) {
            linear[i] += row.iter().map(|&(v, g)| g * step[v]).sum::<f64>();
        }
        let energy: f64 = segments
            .iter()
            .flatten()
            .map(|(r, row)| (r + row.iter().map(|&(v, c)| c * step[v]).sum::<f64>()).powi(2))
            .sum();
        let reference = if maximize { e.energy } else { 0.0 };
        Ok(Some((step, self.merit(&linear, energy, reference, mu))))
    }
}

/// One optimiser iteration, for progress reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationProgress {
    /// QPs solved so far.
    pub iteration: usize,
    /// The current path's end-effector length.
    pub length: f64,
    /// The current path's largest constraint violation (model).
    pub violation: f64,
    /// The penalty weight.
    pub mu: f64,
    /// The trust-region radius.
    pub radius: f64,
}

/// Optimises `seed` (start and goal are its first and last waypoints, kept exactly) against
/// `model`. The seed must lie within the joint limits with steps of at most `options.dq`.
pub fn optimize(
    model: &dyn DistanceModel,
    arm: &Arm,
    seed: &[Vec<f64>],
    options: &OptimizerOptions,
) -> Result<OptimizedPath, PlanningError> {
    optimize_with(model, arm, seed, options, &[], &mut |_| {})
}

/// [`optimize`] with constraint points of their own (`extra`, e.g. from a repair) and a
/// report after every QP. Every iteration asks the model once, for all constraint points.
pub fn optimize_with(
    model: &dyn DistanceModel,
    arm: &Arm,
    seed: &[Vec<f64>],
    options: &OptimizerOptions,
    extra: &[ExtraConstraint],
    progress: &mut dyn FnMut(IterationProgress),
) -> Result<OptimizedPath, PlanningError> {
    let started = Instant::now();
    let dof = arm.dof();
    if seed.len() < 2 {
        return Err(PlanningError::InvalidArgument(
            "a path needs at least a start and a goal".into(),
        ));
    }
    for (t, q) in seed.iter().enumerate() {
        arm.check_configuration(q)
            .map_err(|e| PlanningError::InvalidArgument(format!("waypoint {t}: {e}")))?;
        if !arm.within_limits(q) {
            return Err(PlanningError::InvalidArgument(format!(
                "waypoint {t} is outside the joint limits"
            )));
        }
    }
    if !(options.dq.is_finite() && options.dq > 0.0 && options.d_min.is_finite()) {
        return Err(PlanningError::InvalidArgument(
            "dq must be > 0 and d_min finite".into(),
        ));
    }
    let worst = super::max_step(seed);
    // the QP solver meets the step bounds to about 1e-6: a repair starts from the previous
    // optimum, whose steps may exceed dq by that much
    if worst > options.dq * (1.0 + SEED_STEP_TOLERANCE) {
        return Err(PlanningError::InvalidArgument(format!(
            "the seed has a joint step of {worst:.6} > dq = {}",
            options.dq
        )));
    }
    if let Some(c) = extra
        .iter()
        .find(|c| c.segment + 1 >= seed.len() || !c.required.is_finite() || !c.fraction.is_finite())
    {
        return Err(PlanningError::InvalidArgument(format!(
            "extra constraint {c:?} does not fit a path of {} waypoints",
            seed.len()
        )));
    }
    let mut problem = Problem {
        arm,
        model,
        options,
        layout: Layout::new(
            seed.len(),
            dof,
            options.segment_points,
            options.d_min,
            extra,
        ),
        ends: f64::INFINITY,
        energy0: 1.0,
        evaluations: 0,
    };
    let mut path = seed.to_vec();
    // the first evaluation also asks for start and goal (the ends of (b)'s epigraph)
    let mut current = problem.evaluate_with_ends(&path)?;
    problem.energy0 = current.energy.max(1e-12);
    let mut mu = options.penalty_initial;
    let mut radius = options.trust_initial;
    let mut iterations = 0;
    let mut failures = 0;
    'outer: while iterations < options.max_iterations && seed.len() > 2 {
        // inner loop: trust-region steps at a fixed penalty
        loop {
            if iterations >= options.max_iterations {
                break 'outer;
            }
            iterations += 1;
            let merit = problem.true_merit(&current, mu);
            let Some((step, predicted)) = problem.subproblem(&path, &current, radius, mu)? else {
                failures += 1;
                if failures > 5 {
                    return Err(PlanningError::Solver(
                        "the QP subproblem failed repeatedly".into(),
                    ));
                }
                radius *= 0.5;
                if radius < options.trust_min {
                    break;
                }
                continue;
            };
            let improvement = merit - predicted;
            if improvement < options.improvement_tolerance * (1.0 + merit.abs()) {
                break;
            }
            let mut candidate = path.clone();
            for t in 1..path.len() - 1 {
                for (j, &(lo, hi)) in arm.joint_limits().iter().enumerate() {
                    if let Some(v) = problem.layout.var(t, j) {
                        candidate[t][j] = (path[t][j] + step[v]).clamp(lo, hi);
                    }
                }
            }
            let evaluation = problem.evaluate(&candidate)?;
            let ratio = (merit - problem.true_merit(&evaluation, mu)) / improvement;
            let longest = step.iter().fold(0.0f64, |a, s| a.max(s.abs()));
            if ratio > 0.1 {
                path = candidate;
                current = evaluation;
                if ratio > 0.75 && longest > 0.9 * radius {
                    radius = (1.5 * radius).min(options.trust_max);
                } else if ratio < 0.25 {
                    radius *= 0.5;
                }
            } else {
                radius *= 0.5;
            }
            progress(IterationProgress {
                iteration: iterations,
                length: end_effector_length(arm, &path),
                violation: problem.max_violation(&current.distances),
                mu,
                radius,
            });
            if radius < options.trust_min {
                break;
            }
        }
        let violation = problem.max_violation(&current.distances);
        if violation <= options.tolerance || mu >= options.penalty_max {
            break;
        }
        mu = (mu * options.penalty_factor).min(options.penalty_max);
        radius = radius.max(options.trust_initial / 4.0);
    }
    let min_distance = current
        .distances
        .iter()
        .fold(problem.ends, |a, &d| a.min(d));
    let max_violation = problem.max_violation(&current.distances);
    Ok(OptimizedPath {
        length: end_effector_length(arm, &path),
        path,
        min_distance,
        max_violation,
        iterations,
        evaluations: problem.evaluations,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::planning::distance::ExactModel;
    use crate::planning::rrt::{resample, rrt, shortcut, RrtOptions};
    use crate::planning::{dense_min_distance, max_step};
    use std::sync::Arc;

    fn problem() -> (Arc<Scene>, Vec<Vec<f64>>) {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let obstacle = Obstacle::rectangle(0, [2.6, 0.0], [0.3, 0.4]).unwrap();
        let scene = Arc::new(Scene::new(arm, vec![obstacle]));
        let model = ExactModel::new(scene.clone());
        let (start, goal) = (vec![-0.6, 0.0, 0.0], vec![0.6, 0.0, 0.0]);
        let options = RrtOptions {
            seed: 4,
            margin: 0.25,
            ..RrtOptions::default()
        };
        let (path, _) = rrt(&model, scene.arm(), &start, &goal, &options).unwrap();
        let path = shortcut(&model, scene.arm(), path, &options).unwrap();
        let waypoints = crate::planning::rrt::waypoints_needed(&path, 0.2).max(30);
        (scene, resample(&path, waypoints, 0.2).unwrap())
    }

    #[test]
    fn clearance_constraint_on_the_exact_model() {
        let (scene, seed) = problem();
        let model = ExactModel::new(scene.clone());
        let options = OptimizerOptions::default();
        let out = optimize(&model, scene.arm(), &seed, &options).unwrap();
        assert_eq!(out.path[0], seed[0]);
        assert_eq!(out.path.last(), seed.last());
        assert_eq!(out.path.len(), seed.len());
        assert!(
            max_step(&out.path) <= options.dq + 1e-6,
            "{}",
            max_step(&out.path)
        );
        let seed_length = end_effector_length(scene.arm(), &seed);
        assert!(
            out.length < 0.95 * seed_length,
            "length {} vs seed {seed_length}",
            out.length
        );
        assert!(out.max_violation <= 1e-3, "violation {}", out.max_violation);
        let (truth, _) = dense_min_distance(&scene, &out.path, 0.005);
        assert!(truth >= 0.2 - 0.02, "true min distance {truth}");
        assert!(out.min_distance >= 0.2 - 1e-3);
        assert!((out.length - end_effector_length(scene.arm(), &out.path)).abs() < 1e-12);
    }

    #[test]
    fn clearance_maximisation_moves_away() {
        let (scene, seed) = problem();
        let model = ExactModel::new(scene.clone());
        let a = optimize(&model, scene.arm(), &seed, &OptimizerOptions::default()).unwrap();
        let options = OptimizerOptions {
            formulation: Formulation::Maximize,
            ..OptimizerOptions::default()
        };
        let b = optimize(&model, scene.arm(), &seed, &options).unwrap();
        assert_eq!(b.path[0], seed[0]);
        assert_eq!(b.path.last(), seed.last());
        assert!(max_step(&b.path) <= options.dq + 1e-6);
        assert!(
            b.min_distance > a.min_distance + 0.05,
            "maximised {} vs constrained {}",
            b.min_distance,
            a.min_distance
        );
    }

    #[test]
    fn refuses_a_seed_with_long_steps() {
        let (scene, seed) = problem();
        let model = ExactModel::new(scene.clone());
        let options = OptimizerOptions {
            dq: 0.01,
            ..OptimizerOptions::default()
        };
        assert!(optimize(&model, scene.arm(), &seed, &options).is_err());
        assert!(optimize(&model, scene.arm(), &seed[..1], &options).is_err());
    }
}
