//! Where to sample next: the active rule that chooses the configurations a model would most
//! like labelled, and the active training schedule built on it.
//!
//! The rule draws a large uniform pool of configurations within the joint limits and ranks it
//! by how close the model's answer is to the level that matters: the collision boundary
//! (predicted distance 0) for training, or a planner's threshold (the lower bound at a
//! confidence, where the model has one) for [`Target::Threshold`]. Half of a batch is the
//! best-ranked part of the pool, the other half fresh uniform draws. The uniform half keeps
//! the training set covering the whole space, and only uniform draws are exchangeable with
//! uniform queries: they alone may give calibration residuals (see
//! [`SampleWeights::calibrate`]), so the bound stays calibrated for uniform queries while the
//! chosen half sharpens the mean near the boundary.
//!
//! Everything is deterministic for a seed: the pool and the uniform half of batch `b` come
//! from their own seeded streams.

use crate::cancel::Cancel;
use crate::error::{CoreError, Result};
use crate::model::Model;
use crate::robot::JointLimits;
use crate::sampling::{uniform_configurations, SampleWeights};

/// The smallest pool the rule ranks.
pub const MIN_POOL: usize = 2_000;
/// The pool holds at least this many configurations per chosen one.
pub const POOL_PER_CHOSEN: usize = 20;
/// Confidence of the lower bound ranked by [`Target::Threshold`].
pub const THRESHOLD_CONFIDENCE: f64 = 0.95;

/// The level the rule aims at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Predicted distance closest to 0: where the arm touches an obstacle.
    Boundary,
    /// Lower bound at [`THRESHOLD_CONFIDENCE`] closest to this clearance: the configurations a
    /// hybrid with this threshold would send to its sensor (the mean where the model has no
    /// bound yet).
    Threshold(f64),
}

/// A batch chosen by the rule: the ranked half and the uniform half, kept apart because only
/// the uniform half may calibrate the bound.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Selection {
    /// The best-ranked configurations of the pool, best first.
    pub chosen: Vec<Vec<f64>>,
    /// Fresh uniform draws.
    pub uniform: Vec<Vec<f64>>,
}

impl Selection {
    /// Chosen first, then uniform.
    pub fn into_configurations(self) -> Vec<Vec<f64>> {
        let mut all = self.chosen;
        all.extend(self.uniform);
        all
    }
}

/// A seed of its own for stream `stream` of batch `batch` (SplitMix64 of the three).
fn stream_seed(seed: u64, batch: u64, stream: u64) -> u64 {
    let mut z = seed
        ^ batch.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `count` configurations by the rule: `count / 2` (rounded up) ranked from a uniform pool of
/// `max(MIN_POOL, POOL_PER_CHOSEN x chosen)`, the rest drawn uniformly. `batch` separates the
/// streams of successive batches with one seed.
pub fn select(model: &Model, count: usize, target: Target, seed: u64, batch: u64) -> Selection {
    rank(model, count, seed, batch, |pool| {
        Ok(scores(model, pool, target))
    })
    .unwrap_or_default()
}

/// How many configurations the rule ranks to choose `count`: [`select`]'s work is the
/// model's answers for this many.
pub fn pool_size(count: usize) -> usize {
    MIN_POOL.max(POOL_PER_CHOSEN.saturating_mul(count.div_ceil(2)))
}

/// The pool's configurations answered per look at the cancellation flag in [`select_until`].
pub const SELECT_SLICE: usize = 256;

/// [`select`] that stops with [`CoreError::Cancelled`] once `cancel` is raised, looking at it
/// between slices of [`SELECT_SLICE`] pool configurations (the same choice as [`select`]
/// but for the last-digit rounding that batching the model's answers may change).
pub fn select_until(
    model: &Model,
    count: usize,
    target: Target,
    seed: u64,
    batch: u64,
    cancel: &Cancel,
) -> Result<Selection> {
    rank(model, count, seed, batch, |pool| {
        let means = || in_slices(pool, cancel, |s| Some(model.predict_mean(s)));
        let bounds =
            matches!(target, Target::Threshold(_)) && model.bounds_at(THRESHOLD_CONFIDENCE);
        let values = match bounds {
            true => match in_slices(pool, cancel, |s| lower_bounds(model, s))? {
                Some(bounds) => Some(bounds),
                None => means()?,
            },
            false => means()?,
        };
        Ok(distances_to(target, values.unwrap_or_default()))
    })
}

/// `answer` of every slice of [`SELECT_SLICE`] configurations of `pool`, concatenated, the
/// flag looked at before each; `None` as soon as one slice has no answer.
fn in_slices(
    pool: &[Vec<f64>],
    cancel: &Cancel,
    answer: impl Fn(&[Vec<f64>]) -> Option<Vec<f64>>,
) -> Result<Option<Vec<f64>>> {
    let mut all = Vec::with_capacity(pool.len());
    for slice in pool.chunks(SELECT_SLICE) {
        cancel.check()?;
        match answer(slice) {
            Some(values) => all.extend(values),
            None => return Ok(None),
        }
    }
    Ok(Some(all))
}

/// The pool, its scores (lower is better), the chosen and the uniform half.
fn rank(
    model: &Model,
    count: usize,
    seed: u64,
    batch: u64,
    score: impl FnOnce(&[Vec<f64>]) -> Result<Vec<f64>>,
) -> Result<Selection> {
    let robot = model.robot();
    let chosen = count.div_ceil(2);
    let pool = uniform_configurations(&robot, pool_size(count), stream_seed(seed, batch, 1));
    let scores = score(&pool)?;
    let mut order: Vec<usize> = (0..pool.len()).collect();
    // stable: ties keep the pool's order, so the choice is deterministic
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    Ok(Selection {
        chosen: order[..chosen].iter().map(|&i| pool[i].clone()).collect(),
        uniform: uniform_configurations(&robot, count - chosen, stream_seed(seed, batch, 2)),
    })
}

/// The finite lower bounds at [`THRESHOLD_CONFIDENCE`] of `configurations`, else `None`.
fn lower_bounds(model: &Model, configurations: &[Vec<f64>]) -> Option<Vec<f64>> {
    model
        .predict(configurations, THRESHOLD_CONFIDENCE)
        .ok()
        .map(|e| e.lower_bound)
        .filter(|b| b.iter().all(|v| v.is_finite()))
}

/// How far each value is from the target's level (the boundary: from 0).
fn distances_to(target: Target, values: Vec<f64>) -> Vec<f64> {
    let level = match target {
        Target::Boundary => 0.0,
        Target::Threshold(level) => level,
    };
    values.iter().map(|v| (v - level).abs()).collect()
}

/// [`select`]'s scores of the whole pool at once.
fn scores(model: &Model, pool: &[Vec<f64>], target: Target) -> Vec<f64> {
    let values = match target {
        Target::Boundary => model.predict_mean(pool),
        Target::Threshold(_) => model
            .bounds_at(THRESHOLD_CONFIDENCE)
            .then(|| lower_bounds(model, pool))
            .flatten()
            .unwrap_or_else(|| model.predict_mean(pool)),
    };
    distances_to(target, values)
}

/// The active training schedule: a uniform share first, then batches by the rule with the
/// model refreshed between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActivePlan {
    /// Share of the samples drawn uniformly before the first model (default 0.4).
    pub uniform_share: f64,
    /// Batches chosen by the rule after it (default 4).
    pub batches: usize,
}

impl Default for ActivePlan {
    fn default() -> Self {
        Self {
            uniform_share: 0.4,
            batches: 4,
        }
    }
}

impl ActivePlan {
    /// The size of the uniform share and of each batch for `samples` in all (the batches
    /// differ by at most one).
    pub fn sizes(&self, samples: usize) -> (usize, Vec<usize>) {
        let first = ((samples as f64 * self.uniform_share).round() as usize).min(samples);
        let rest = samples - first;
        let batches = self.batches.max(1).min(rest.max(1));
        let sizes = (0..batches)
            .map(|b| rest / batches + usize::from(b < rest % batches))
            .filter(|&s| s > 0)
            .collect();
        (first, sizes)
    }
}

/// A training set with what a fit needs to know of each sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrainingSet {
    /// Configurations, in the order they were labelled.
    pub configurations: Vec<Vec<f64>>,
    /// Their labels.
    pub distances: Vec<f64>,
    /// Readings per label and which samples calibrate (the uniform draws).
    pub weights: SampleWeights,
}

impl TrainingSet {
    fn push(&mut self, configurations: Vec<Vec<f64>>, distances: Vec<f64>, calibrate: bool) {
        self.weights
            .readings
            .extend(std::iter::repeat_n(1, distances.len()));
        self.weights
            .calibrate
            .extend(std::iter::repeat_n(calibrate, distances.len()));
        self.configurations.extend(configurations);
        self.distances.extend(distances);
    }
}

/// Trains by the active schedule: `label` reads the sensor for a batch (one reading per
/// configuration), `fit` fits a model from scratch to a training set (called for the uniform
/// share and once more at the end on everything, so the final model's hyperparameters or
/// smoothing and its calibration come from the whole set); between batches the model is
/// refreshed by [`Model::append_weighted`]. Checks `cancel` between steps.
pub fn train(
    robot: &(impl JointLimits + ?Sized),
    samples: usize,
    seed: u64,
    plan: &ActivePlan,
    cancel: &Cancel,
    mut label: impl FnMut(&[Vec<f64>]) -> Result<Vec<f64>>,
    mut fit: impl FnMut(&TrainingSet) -> Result<Model>,
) -> Result<(Model, TrainingSet)> {
    if !(plan.uniform_share > 0.0 && plan.uniform_share <= 1.0) {
        return Err(CoreError::InvalidArgument(format!(
            "the uniform share must lie in (0, 1], got {}",
            plan.uniform_share
        )));
    }
    let (first, batches) = plan.sizes(samples);
    let mut set = TrainingSet::default();
    let initial = uniform_configurations(robot, first, seed);
    let labels = if initial.is_empty() {
        vec![]
    } else {
        label(&initial)?
    };
    set.push(initial, labels, true);
    let mut model = fit(&set)?;
    if batches.is_empty() {
        return Ok((model, set));
    }
    for (b, &size) in batches.iter().enumerate() {
        cancel.check()?;
        let selection = select(&model, size, Target::Boundary, seed, b as u64);
        let (chosen, uniform) = (selection.chosen, selection.uniform);
        let n_chosen = chosen.len();
        let mut batch = chosen;
        batch.extend(uniform);
        let labels = label(&batch)?;
        let mut calibrate = vec![false; n_chosen];
        calibrate.resize(batch.len(), true);
        let weights = SampleWeights {
            readings: vec![1; batch.len()],
            calibrate: calibrate.clone(),
        };
        if b + 1 < batches.len() {
            model = model.append_weighted(batch.clone(), labels.clone(), &weights, None, cancel)?;
        }
        let (uniform_labels, chosen_labels) = {
            let mut l = labels;
            let u = l.split_off(n_chosen);
            (u, l)
        };
        let uniform_qs = batch.split_off(n_chosen);
        set.push(batch, chosen_labels, false);
        set.push(uniform_qs, uniform_labels, true);
    }
    cancel.check()?;
    let model = fit(&set)?;
    Ok((model, set))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::gp::{GpModel, Hyperparameters};
    use crate::kernel::KernelKind;
    use crate::robot::Arm;
    use std::sync::Arc;

    fn scene() -> (Arc<Arm>, Scene) {
        let arm = Arc::new(Arm::uniform(2, 1.0, 0.2).unwrap());
        let square = Obstacle::rectangle(0, [2.2, 0.0], [0.3, 0.3]).unwrap();
        (arm.clone(), Scene::new((*arm).clone(), vec![square]))
    }

    fn gp_fit(arm: &Arc<Arm>) -> impl FnMut(&TrainingSet) -> Result<Model> + '_ {
        let h = Hyperparameters {
            gamma: 1.0,
            amplitude: 1.0,
            noise_std: 0.05,
            mean: 1.0,
        };
        move |set: &TrainingSet| {
            GpModel::fit_weighted(
                arm.clone(),
                KernelKind::Fk,
                h,
                set.configurations.clone(),
                set.distances.clone(),
                &set.weights,
                &Cancel::new(),
            )
            .map(Model::Gp)
        }
    }

    #[test]
    fn the_schedule_splits_the_samples() {
        let plan = ActivePlan::default();
        assert_eq!(plan.sizes(500), (200, vec![75, 75, 75, 75]));
        assert_eq!(plan.sizes(7), (3, vec![1, 1, 1, 1]));
        assert_eq!(plan.sizes(2), (1, vec![1]));
        assert_eq!(plan.sizes(0), (0, vec![]));
        let (first, rest) = plan.sizes(503);
        assert_eq!(first + rest.iter().sum::<usize>(), 503);
    }

    #[test]
    fn active_training_is_deterministic_and_samples_near_the_boundary() {
        let (arm, scene) = scene();
        let label = |qs: &[Vec<f64>]| Ok(qs.iter().map(|q| scene.signed_distance(q)).collect());
        let run = || {
            train(
                &arm,
                200,
                7,
                &ActivePlan::default(),
                &Cancel::new(),
                label,
                gp_fit(&arm),
            )
            .unwrap()
        };
        let (model, set) = run();
        let (_, again) = run();
        assert_eq!(set, again);
        assert_eq!(set.distances.len(), 200);
        assert_eq!(model.len(), 200);
        let calibrating = set.weights.calibrate.iter().filter(|c| **c).count();
        assert_eq!(
            calibrating,
            80 + 60,
            "uniform share plus the uniform halves"
        );
        // the chosen samples lie much closer to the boundary than uniform ones
        let mean_abs = |keep: bool| {
            let v: Vec<f64> = (0..200)
                .filter(|&i| set.weights.calibrate[i] == keep)
                .map(|i| set.distances[i].abs())
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        assert!(
            mean_abs(false) < 0.5 * mean_abs(true),
            "chosen {} uniform {}",
            mean_abs(false),
            mean_abs(true)
        );
        assert!(set.configurations.iter().all(|q| arm.within_limits(q)));
    }

    #[test]
    fn a_threshold_target_ranks_by_the_lower_bound() {
        let (arm, scene) = scene();
        let qs = uniform_configurations(&arm, 100, 1);
        let ys: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
        let set = TrainingSet {
            configurations: qs,
            distances: ys,
            weights: SampleWeights::uniform(100),
        };
        let model = gp_fit(&arm)(&set).unwrap();
        let s = select(&model, 10, Target::Threshold(0.3), 3, 0);
        assert_eq!((s.chosen.len(), s.uniform.len()), (5, 5));
        let bounds = model.predict(&s.chosen, THRESHOLD_CONFIDENCE).unwrap();
        assert!(bounds.lower_bound.iter().all(|b| (b - 0.3).abs() < 0.1));
        assert_eq!(s, select(&model, 10, Target::Threshold(0.3), 3, 0));
        assert_ne!(s, select(&model, 10, Target::Threshold(0.3), 3, 1));
    }

    #[test]
    fn a_raised_flag_stops_the_schedule() {
        let (arm, scene) = scene();
        let cancel = Cancel::new();
        let mut calls = 0;
        let label = |qs: &[Vec<f64>]| {
            calls += 1;
            if calls == 2 {
                cancel.cancel();
            }
            Ok(qs.iter().map(|q| scene.signed_distance(q)).collect())
        };
        let result = train(
            &arm,
            100,
            1,
            &ActivePlan::default(),
            &cancel,
            label,
            gp_fit(&arm),
        );
        assert!(matches!(result, Err(CoreError::Cancelled)));
    }
}
