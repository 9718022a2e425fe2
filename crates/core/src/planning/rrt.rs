//! The seed path: an RRT in configuration space within the joint limits, collision checked
//! against a distance model with a margin, then shortcut and resampled into `T` waypoints whose
//! joint steps are at most `dq`.
//!
//! Every edge is checked at `resolution` radians per joint, all of its points in one batch, so
//! an HTTP model makes one request per extension.

use super::model::DistanceModel;
use super::{edge_points, inf_distance, lerp, PlanningError};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Options of [`rrt`] and [`shortcut`].
#[derive(Debug, Clone, PartialEq)]
pub struct RrtOptions {
    /// The largest extension, in radians per joint.
    pub step: f64,
    /// Edges are checked at this spacing, in radians per joint.
    pub resolution: f64,
    /// A configuration is free when the model's distance is at least this.
    pub margin: f64,
    /// Probability of extending towards the goal.
    pub goal_bias: f64,
    /// The tree gives up after this many nodes.
    pub max_nodes: usize,
    /// Random shortcut attempts after a path is found.
    pub shortcuts: usize,
    /// Seed of the ChaCha RNG.
    pub seed: u64,
}

impl Default for RrtOptions {
    fn default() -> Self {
        Self {
            step: 0.5,
            resolution: 0.05,
            margin: 0.2,
            goal_bias: 0.2,
            max_nodes: 5000,
            shortcuts: 60,
            seed: 0,
        }
    }
}

fn check_inputs(
    limits: &[(f64, f64)],
    start: &[f64],
    goal: &[f64],
    options: &RrtOptions,
) -> Result<(), PlanningError> {
    let dof = limits.len();
    for (name, q) in [("start", start), ("goal", goal)] {
        if q.len() != dof {
            return Err(PlanningError::InvalidArgument(format!(
                "{name} has {} joint angles, the arm has {dof}",
                q.len()
            )));
        }
        if let Some(j) = q
            .iter()
            .zip(limits)
            .position(|(x, (lo, hi))| !(x >= lo && x <= hi))
        {
            return Err(PlanningError::InvalidArgument(format!(
                "{name} joint {j} = {} is outside its limits [{}, {}]",
                q[j], limits[j].0, limits[j].1
            )));
        }
    }
    let pos = |x: f64| x.is_finite() && x > 0.0;
    if !pos(options.step) || !pos(options.resolution) || !options.margin.is_finite() {
        return Err(PlanningError::InvalidArgument(
            "RRT step and resolution must be > 0 and the margin finite".into(),
        ));
    }
    Ok(())
}

/// Whether every point of the segment `a -> b` (excluding `a`) is at least `margin` away.
fn edge_free(
    model: &dyn DistanceModel,
    a: &[f64],
    b: &[f64],
    options: &RrtOptions,
) -> Result<bool, PlanningError> {
    let points = edge_points(a, b, options.resolution);
    Ok(model
        .distances(&points)?
        .iter()
        .all(|d| *d >= options.margin))
}

/// An RRT from `start` to `goal`; the returned path starts with `start` and ends with `goal`
/// exactly, and every edge of it is free at the options' resolution and margin.
pub fn rrt(
    model: &dyn DistanceModel,
    limits: &[(f64, f64)],
    start: &[f64],
    goal: &[f64],
    options: &RrtOptions,
) -> Result<Vec<Vec<f64>>, PlanningError> {
    check_inputs(limits, start, goal, options)?;
    let ends = model.distances(&[start.to_vec(), goal.to_vec()])?;
    for (name, d) in ["start", "goal"].iter().zip(&ends) {
        if *d < options.margin {
            return Err(PlanningError::NoPath(format!(
                "the {name} is within the margin: distance {d:.3} < {}",
                options.margin
            )));
        }
    }
    if edge_free(model, start, goal, options)? {
        return Ok(vec![start.to_vec(), goal.to_vec()]);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut nodes: Vec<(Vec<f64>, usize)> = vec![(start.to_vec(), 0)];
    while nodes.len() < options.max_nodes {
        let target: Vec<f64> = if rng.random_range(0.0..1.0) < options.goal_bias {
            goal.to_vec()
        } else {
            limits
                .iter()
                .map(|&(lo, hi)| rng.random_range(lo..hi))
                .collect()
        };
        let nearest = nodes
            .iter()
            .enumerate()
            .map(|(i, (q, _))| (i, squared(q, &target)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(0, |(i, _)| i);
        let from = nodes[nearest].0.clone();
        let gap = inf_distance(&from, &target);
        let new = if gap > options.step {
            lerp(&from, &target, options.step / gap)
        } else {
            target
        };
        if !edge_free(model, &from, &new, options)? {
            continue;
        }
        nodes.push((new.clone(), nearest));
        if inf_distance(&new, goal) <= options.step && edge_free(model, &new, goal, options)? {
            let mut path = vec![goal.to_vec()];
            let mut i = nodes.len() - 1;
            loop {
                path.push(nodes[i].0.clone());
                if i == 0 {
                    break;
                }
                i = nodes[i].1;
            }
            path.reverse();
            return Ok(path);
        }
    }
    Err(PlanningError::NoPath(format!(
        "the RRT found no path within {} nodes",
        options.max_nodes
    )))
}

fn squared(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Random shortcuts: replaces the stretch between two random waypoints by the straight edge
/// when that edge is free. Start and goal stay.
pub fn shortcut(
    model: &dyn DistanceModel,
    path: Vec<Vec<f64>>,
    options: &RrtOptions,
) -> Result<Vec<Vec<f64>>, PlanningError> {
    let mut path = path;
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0x5107_C0DE);
    for _ in 0..options.shortcuts {
        if path.len() < 3 {
            break;
        }
        let i = rng.random_range(0..path.len() - 2);
        let j = rng.random_range(i + 2..path.len());
        if edge_free(model, &path[i], &path[j], options)? {
            path.drain(i + 1..j);
        }
    }
    Ok(path)
}

/// The path's length in the max-norm: `sum_t |q_{t+1} - q_t|_inf`.
pub fn inf_length(path: &[Vec<f64>]) -> f64 {
    path.windows(2).map(|w| inf_distance(&w[0], &w[1])).sum()
}

/// Resamples a polyline into `waypoints` configurations evenly spaced along its max-norm arc
/// length; the first and last are the polyline's ends exactly. Fails when a step would exceed
/// `dq` (the error says how many waypoints are needed).
pub fn resample(
    path: &[Vec<f64>],
    waypoints: usize,
    dq: f64,
) -> Result<Vec<Vec<f64>>, PlanningError> {
    if path.len() < 2 || waypoints < 2 {
        return Err(PlanningError::InvalidArgument(
            "resampling needs a path of two or more configurations and two or more waypoints"
                .into(),
        ));
    }
    let total = inf_length(path);
    let needed = (total / dq).ceil() as usize + 1;
    if waypoints < needed {
        return Err(PlanningError::InvalidArgument(format!(
            "the seed path is {total:.2} rad long (max-norm): at dq = {dq} it needs at least \
             {needed} waypoints, {waypoints} were asked for"
        )));
    }
    let mut out = vec![path[0].clone()];
    let (mut segment, mut done) = (0usize, 0.0);
    for k in 1..waypoints - 1 {
        let target = total * k as f64 / (waypoints - 1) as f64;
        loop {
            let len = inf_distance(&path[segment], &path[segment + 1]);
            if done + len >= target || segment + 2 == path.len() {
                let s = if len > 0.0 {
                    ((target - done) / len).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                out.push(lerp(&path[segment], &path[segment + 1], s));
                break;
            }
            done += len;
            segment += 1;
        }
    }
    out.push(path[path.len() - 1].clone());
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::planning::model::ExactModel;
    use crate::planning::{dense_min_distance, max_step};
    use crate::robot::Arm;
    use std::sync::Arc;

    /// A 3-DOF arm with a wall in front of it: the straight joint-space line from pointing
    /// right-down to pointing right-up sweeps the arm through the obstacle.
    pub(crate) fn wall_scene() -> Arc<Scene> {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let obstacle = Obstacle::rectangle(0, [2.6, 0.0], [0.3, 0.4]).unwrap();
        Arc::new(Scene::new(arm, vec![obstacle]))
    }

    #[test]
    fn finds_a_free_path_around_the_wall() {
        let scene = wall_scene();
        let model = ExactModel::new(scene.clone());
        let (start, goal) = (vec![-0.6, 0.0, 0.0], vec![0.6, 0.0, 0.0]);
        let limits = scene.arm().joint_limits().to_vec();
        let options = RrtOptions {
            seed: 4,
            ..RrtOptions::default()
        };
        assert!(!edge_free(&model, &start, &goal, &options).unwrap());
        let path = rrt(&model, &limits, &start, &goal, &options).unwrap();
        assert_eq!(path[0], start);
        assert_eq!(*path.last().unwrap(), goal);
        assert!(path.len() > 2);
        let (d, _) = dense_min_distance(&scene, &path, 0.01);
        assert!(d >= 0.19, "true min distance {d}");
        let short = shortcut(&model, path.clone(), &options).unwrap();
        assert!(inf_length(&short) <= inf_length(&path) + 1e-12);
        let dq = 0.1;
        let needed = (inf_length(&short) / dq).ceil() as usize + 1;
        assert!(resample(&short, needed - 1, dq).is_err());
        let seed = resample(&short, needed + 5, dq).unwrap();
        assert_eq!(seed.len(), needed + 5);
        assert_eq!(seed[0], start);
        assert_eq!(*seed.last().unwrap(), goal);
        assert!(max_step(&seed) <= dq + 1e-12);
        let (d, _) = dense_min_distance(&scene, &seed, 0.01);
        assert!(d >= 0.19, "resampled true min distance {d}");
    }

    #[test]
    fn refuses_bad_inputs() {
        let scene = wall_scene();
        let model = ExactModel::new(scene.clone());
        let limits = scene.arm().joint_limits().to_vec();
        let o = RrtOptions::default();
        let e = rrt(&model, &limits, &[0.0, 0.0], &[0.0; 3], &o).unwrap_err();
        assert!(e.to_string().contains("start"), "{e}");
        let e = rrt(&model, &limits, &[0.0; 3], &[4.0, 0.0, 0.0], &o).unwrap_err();
        assert!(e.to_string().contains("limits"), "{e}");
        // pointing straight at the wall: in collision
        let e = rrt(&model, &limits, &[0.0; 3], &[2.0, 0.0, 0.0], &o).unwrap_err();
        assert!(matches!(e, PlanningError::NoPath(_)), "{e}");
    }
}
