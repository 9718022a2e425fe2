//! The seed path: a bidirectional RRT-Connect in configuration space within the joint limits,
//! collision checked against a distance model with a margin, then shortcut and resampled into
//! `T` waypoints whose joint steps are at most `dq`.
//!
//! **Batches.** Every round grows one tree towards `batch` random targets (a share
//! `goal_bias` of them the other tree's root) and then tries to connect the other tree to
//! every new node along the whole straight segment; each of the two steps checks all of its
//! edges together, the extensions in one call of the model (one HTTP request for a remote
//! one), the connections in two (see below). A 7-DOF arm in
//! `[-pi, pi]^7` has a lot of free space: the connection along whole segments usually finds a
//! path in a few rounds.
//!
//! **Edge checks.** An edge is checked at points spaced `resolution` apart in the arm's
//! Lipschitz metric `L(q, q') = sum_i r_i |q_i - q'_i|` ([`Lipschitz`]): the most any point of
//! the arm moves between two checked points. A joint near the base moves the arm far and gets
//! many points; a wrist joint few. The connections along whole segments (and the direct
//! start-goal edge) are checked in two calls: every eighth point of every edge, then only the
//! points before the first blocked one found: the same answer as checking every point, at
//! about an eighth of the cost for an edge through an obstacle, which most of them are. The
//! extensions and shortcuts are checked in one call. A check asks the model only whether each
//! point is free ([`DistanceModel::clears`]), which lets a GP's lower bound skip the spread
//! wherever its mean decides the answer, and the rest of the spread's solve once the part
//! solved decides it.

use super::certify::Lipschitz;
use super::distance::DistanceModel;
use super::{inf_distance, lerp, PlanningError};
use crate::robot::Arm;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Options of [`rrt`] and [`shortcut`].
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct RrtOptions {
    /// The largest extension towards a random target, in radians per joint.
    pub step: f64,
    /// Edges are checked at this spacing in the Lipschitz metric.
    pub resolution: f64,
    /// A configuration is free when the model's distance is at least this.
    pub margin: f64,
    /// When given, a free configuration's estimate
    /// ([`DistanceModel::distances_with_estimates`]: a lower bound's mean) must also be at
    /// least this: what keeps a search whose margin was lowered for its ends from crossing
    /// what the model believes is an obstacle.
    #[cfg_attr(feature = "serde", serde(skip_serializing_if = "Option::is_none"))]
    pub estimate_margin: Option<f64>,
    /// Share of the targets that are the other tree's root.
    pub goal_bias: f64,
    /// The search gives up after this many nodes in both trees together, or after twice as
    /// many attempted extensions.
    pub max_nodes: usize,
    /// Random targets per round (one model call for their extensions, two for the
    /// connections).
    pub batch: usize,
    /// Rounds of random shortcuts after the greedy one (one edge check each).
    pub shortcuts: usize,
    /// Seed of the ChaCha RNG.
    pub seed: u64,
}

impl Default for RrtOptions {
    fn default() -> Self {
        Self {
            step: 0.6,
            resolution: 0.15,
            margin: 0.2,
            estimate_margin: None,
            goal_bias: 0.1,
            max_nodes: 4000,
            batch: 8,
            shortcuts: 2,
            seed: 0,
        }
    }
}

impl RrtOptions {
    fn validate(&self) -> Result<(), PlanningError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.step)
            || !pos(self.resolution)
            || !self.margin.is_finite()
            || self.estimate_margin.is_some_and(|m| !m.is_finite())
        {
            return Err(PlanningError::InvalidArgument(
                "RRT step and resolution must be > 0 and the margins finite".into(),
            ));
        }
        if !(0.0..=1.0).contains(&self.goal_bias) || self.batch == 0 || self.max_nodes < 2 {
            return Err(PlanningError::InvalidArgument(format!(
                "RRT goal bias must lie in [0, 1], the batch be >= 1 and the node budget >= 2 \
                 (got {}, {}, {})",
                self.goal_bias, self.batch, self.max_nodes
            )));
        }
        Ok(())
    }
}

/// What the search did, for reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct RrtStats {
    /// Nodes in both trees.
    pub nodes: usize,
    /// Rounds.
    pub rounds: usize,
    /// Calls of the model (batches).
    pub batches: usize,
    /// Configurations checked.
    pub checked: usize,
}

fn check_inputs(arm: &Arm, start: &[f64], goal: &[f64]) -> Result<(), PlanningError> {
    let dof = arm.dof();
    let limits = arm.joint_limits();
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
    Ok(())
}

/// A batched edge checker: the points of many edges in one model call, or two (coarse, then
/// fine).
struct Checker<'a> {
    model: &'a dyn DistanceModel,
    lipschitz: Lipschitz,
    resolution: f64,
    margin: f64,
    estimate_margin: Option<f64>,
    stats: RrtStats,
}

impl Checker<'_> {
    /// The points of `a -> b`, `a` excluded, `b` included.
    fn points(&self, a: &[f64], b: &[f64]) -> Vec<Vec<f64>> {
        let n = (self.lipschitz.distance(a, b) / self.resolution)
            .ceil()
            .max(1.0) as usize;
        (1..=n).map(|i| lerp(a, b, i as f64 / n as f64)).collect()
    }

    /// For every edge, the share `s` of it (from `a`) that is free: 1 when the whole edge is,
    /// else the position of the last free point before the first blocked one (0: none).
    ///
    /// With `stride > 1`, two model calls, coarse then fine, with the same answer as checking
    /// every point: the first call checks every `stride`-th point of every edge (and its
    /// last); the second only the points before the first blocked one the first call found,
    /// which are all that can move the answer. An edge through an obstacle then costs about
    /// one point in `stride`, for one more call; `stride = 1` is one call with every point.
    fn free_prefix(
        &mut self,
        edges: &[(&[f64], &[f64])],
        stride: usize,
    ) -> Result<Vec<f64>, PlanningError> {
        let points: Vec<Vec<Vec<f64>>> = edges.iter().map(|(a, b)| self.points(a, b)).collect();
        let coarse = |i: usize, n: usize| (i + 1) % stride.max(1) == 0 || i + 1 == n;
        // the first blocked point of every edge (its point count when none is)
        let mut blocked: Vec<usize> = points.iter().map(Vec::len).collect();
        let first: Vec<(usize, usize)> = points
            .iter()
            .enumerate()
            .flat_map(|(e, pts)| {
                (0..pts.len())
                    .filter(move |&i| coarse(i, pts.len()))
                    .map(move |i| (e, i))
            })
            .collect();
        self.mark_blocked(&points, &first, &mut blocked)?;
        let second: Vec<(usize, usize)> = points
            .iter()
            .enumerate()
            .flat_map(|(e, pts)| {
                (0..blocked[e])
                    .filter(move |&i| !coarse(i, pts.len()))
                    .map(move |i| (e, i))
            })
            .collect();
        self.mark_blocked(&points, &second, &mut blocked)?;
        Ok(points
            .iter()
            .zip(blocked)
            .map(|(pts, i)| {
                if i >= pts.len() {
                    1.0
                } else {
                    i as f64 / pts.len() as f64
                }
            })
            .collect())
    }

    /// Checks the points `which` (edge, index) in one model call and lowers every edge's
    /// first blocked index to the earliest blocked point found.
    fn mark_blocked(
        &mut self,
        points: &[Vec<Vec<f64>>],
        which: &[(usize, usize)],
        blocked: &mut [usize],
    ) -> Result<(), PlanningError> {
        if which.is_empty() {
            return Ok(());
        }
        let qs: Vec<Vec<f64>> = which.iter().map(|&(e, i)| points[e][i].clone()).collect();
        let free = self.model.clears(&qs, self.margin, self.estimate_margin)?;
        self.stats.batches += 1;
        self.stats.checked += qs.len();
        for (&(e, i), free) in which.iter().zip(free) {
            if !free {
                blocked[e] = blocked[e].min(i);
            }
        }
        Ok(())
    }
}

/// The coarse pass of a check of long edges, most of which an obstacle blocks (the direct
/// start-goal edge and the connections along whole segments), looks at every this-many-th
/// point (see `Checker::free_prefix`). The extensions, one step long and mostly free, and the
/// shortcuts are checked in one pass: a second call would cost a remote model a request for
/// few points saved.
const COARSE_STRIDE: usize = 8;

struct Tree {
    nodes: Vec<(Vec<f64>, usize)>,
}

impl Tree {
    fn new(root: &[f64]) -> Self {
        Self {
            nodes: vec![(root.to_vec(), 0)],
        }
    }

    fn nearest(&self, q: &[f64], weights: &[f64]) -> usize {
        self.nodes
            .iter()
            .enumerate()
            .map(|(i, (p, _))| {
                let d: f64 = p
                    .iter()
                    .zip(q)
                    .zip(weights)
                    .map(|((a, b), w)| w * (a - b) * (a - b))
                    .sum();
                (i, d)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(0, |(i, _)| i)
    }

    /// Root-first branch ending at node `i`.
    fn branch(&self, mut i: usize) -> Vec<Vec<f64>> {
        let mut out = vec![];
        loop {
            out.push(self.nodes[i].0.clone());
            if i == 0 {
                break;
            }
            i = self.nodes[i].1;
        }
        out.reverse();
        out
    }

    /// Adds the stretch `from -> to` as nodes at most `step` apart (max-norm); returns the
    /// last node's index.
    fn add_stretch(&mut self, parent: usize, to: &[f64], step: f64) -> usize {
        let from = self.nodes[parent].0.clone();
        let n = (inf_distance(&from, to) / step).ceil().max(1.0) as usize;
        let mut last = parent;
        for i in 1..=n {
            self.nodes
                .push((lerp(&from, to, i as f64 / n as f64), last));
            last = self.nodes.len() - 1;
        }
        last
    }
}

/// A bidirectional RRT-Connect from `start` to `goal` within the arm's joint limits, every
/// edge free by `model` at the options' resolution and margin. The returned path starts with
/// `start` and ends with `goal` exactly. The caller checks that start and goal are free.
pub fn rrt(
    model: &dyn DistanceModel,
    arm: &Arm,
    start: &[f64],
    goal: &[f64],
    options: &RrtOptions,
) -> Result<(Vec<Vec<f64>>, RrtStats), PlanningError> {
    rrt_with_progress(model, arm, start, goal, options, &mut |_| {})
}

/// [`rrt`], calling `progress` after every round.
pub fn rrt_with_progress(
    model: &dyn DistanceModel,
    arm: &Arm,
    start: &[f64],
    goal: &[f64],
    options: &RrtOptions,
    progress: &mut dyn FnMut(RrtStats),
) -> Result<(Vec<Vec<f64>>, RrtStats), PlanningError> {
    check_inputs(arm, start, goal)?;
    options.validate()?;
    let lipschitz = Lipschitz::of_arm(arm);
    let weights: Vec<f64> = lipschitz.weights().iter().map(|r| r * r).collect();
    let mut checker = Checker {
        model,
        lipschitz,
        resolution: options.resolution,
        margin: options.margin,
        estimate_margin: options.estimate_margin,
        stats: RrtStats::default(),
    };
    if checker.free_prefix(&[(start, goal)], COARSE_STRIDE)?[0] >= 1.0 {
        checker.stats.nodes = 2;
        return Ok((vec![start.to_vec(), goal.to_vec()], checker.stats));
    }
    let limits = arm.joint_limits();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    // trees[0] grows from the start, trees[1] from the goal; `a` is the one extended
    let mut trees = [Tree::new(start), Tree::new(goal)];
    let mut a = 0;
    while trees[0].nodes.len() + trees[1].nodes.len() < options.max_nodes
        && checker.stats.rounds * options.batch < 2 * options.max_nodes
    {
        checker.stats.rounds += 1;
        let b = 1 - a;
        // 1. extend tree a towards random targets, all edges in one check
        let mut proposals: Vec<(usize, Vec<f64>)> = vec![];
        for _ in 0..options.batch {
            let target: Vec<f64> = if rng.random_range(0.0..1.0) < options.goal_bias {
                trees[b].nodes[0].0.clone()
            } else {
                limits
                    .iter()
                    .map(|&(lo, hi)| rng.random_range(lo..hi))
                    .collect()
            };
            let near = trees[a].nearest(&target, &weights);
            let from = &trees[a].nodes[near].0;
            let gap = inf_distance(from, &target);
            let new = if gap > options.step {
                lerp(from, &target, options.step / gap)
            } else {
                target
            };
            proposals.push((near, new));
        }
        let edges: Vec<(&[f64], &[f64])> = proposals
            .iter()
            .map(|(near, new)| (trees[a].nodes[*near].0.as_slice(), new.as_slice()))
            .collect();
        let free = checker.free_prefix(&edges, 1)?;
        let mut added = vec![];
        for ((near, new), s) in proposals.iter().zip(free) {
            if s <= 0.0 {
                continue;
            }
            let from = trees[a].nodes[*near].0.clone();
            let reach = if s >= 1.0 {
                new.clone()
            } else {
                lerp(&from, new, s)
            };
            trees[a].nodes.push((reach, *near));
            added.push(trees[a].nodes.len() - 1);
        }
        // 2. connect tree b to every new node along the whole segment, in one check
        if !added.is_empty() {
            let targets: Vec<(usize, usize)> = added
                .iter()
                .map(|&i| (i, trees[b].nearest(&trees[a].nodes[i].0, &weights)))
                .collect();
            let edges: Vec<(&[f64], &[f64])> = targets
                .iter()
                .map(|&(i, j)| {
                    (
                        trees[b].nodes[j].0.as_slice(),
                        trees[a].nodes[i].0.as_slice(),
                    )
                })
                .collect();
            let free = checker.free_prefix(&edges, COARSE_STRIDE)?;
            // the shortest joined path wins among the connections that made it
            let mut best: Option<(f64, usize, usize)> = None;
            for (&(i, j), &s) in targets.iter().zip(&free) {
                if s >= 1.0 {
                    let len = inf_distance(&trees[a].nodes[i].0, &trees[b].nodes[j].0);
                    if best.is_none_or(|(l, _, _)| len < l) {
                        best = Some((len, i, j));
                    }
                }
            }
            if let Some((_, i, j)) = best {
                let mut from_a = trees[a].branch(i);
                let mut from_b = trees[b].branch(j);
                from_b.reverse();
                from_a.extend(from_b);
                if a == 1 {
                    from_a.reverse();
                }
                // exact ends
                let last = from_a.len() - 1;
                from_a[0] = start.to_vec();
                from_a[last] = goal.to_vec();
                checker.stats.nodes = trees[0].nodes.len() + trees[1].nodes.len();
                progress(checker.stats);
                return Ok((from_a, checker.stats));
            }
            // CONNECT: tree b keeps the free part of every attempt
            for (&(i, j), &s) in targets.iter().zip(&free) {
                if s > 0.0 {
                    let from = trees[b].nodes[j].0.clone();
                    let to = lerp(&from, &trees[a].nodes[i].0, s);
                    trees[b].add_stretch(j, &to, options.step);
                }
            }
        }
        checker.stats.nodes = trees[0].nodes.len() + trees[1].nodes.len();
        progress(checker.stats);
        a = 1 - a;
    }
    Err(PlanningError::NoPath(format!(
        "the RRT found no path within {} nodes ({} rounds, {} model calls)",
        options.max_nodes, checker.stats.rounds, checker.stats.batches
    )))
}

/// Shortcuts: first greedily (from every kept waypoint, the farthest later one reachable by a
/// free straight edge; all candidates of one waypoint in one edge check), then `shortcuts`
/// rounds of random shortcuts (one check each). Start and goal stay.
pub fn shortcut(
    model: &dyn DistanceModel,
    arm: &Arm,
    path: Vec<Vec<f64>>,
    options: &RrtOptions,
) -> Result<Vec<Vec<f64>>, PlanningError> {
    options.validate()?;
    let mut checker = Checker {
        model,
        lipschitz: Lipschitz::of_arm(arm),
        resolution: options.resolution,
        margin: options.margin,
        estimate_margin: options.estimate_margin,
        stats: RrtStats::default(),
    };
    if path.len() < 3 {
        return Ok(path);
    }
    let mut out = vec![path[0].clone()];
    let mut i = 0;
    while i + 1 < path.len() {
        // the farthest candidates first matter most: at most 24, spread towards the goal
        let far: Vec<usize> = (i + 2..path.len()).collect();
        let candidates: Vec<usize> = if far.len() <= 24 {
            far
        } else {
            let mut c: Vec<usize> = (0..24).map(|k| far[k * (far.len() - 1) / 23]).collect();
            c.dedup();
            c
        };
        let mut next = i + 1;
        if !candidates.is_empty() {
            let edges: Vec<(&[f64], &[f64])> = candidates
                .iter()
                .map(|&j| (path[i].as_slice(), path[j].as_slice()))
                .collect();
            let free = checker.free_prefix(&edges, 1)?;
            if let Some(k) = free.iter().rposition(|s| *s >= 1.0) {
                next = candidates[k];
            }
        }
        out.push(path[next].clone());
        i = next;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0x5107_C0DE);
    for _ in 0..options.shortcuts {
        if out.len() < 3 {
            break;
        }
        // shortcuts between random points on two segments, disjoint, all in one check
        let mut pairs: Vec<(usize, f64, usize, f64)> = vec![];
        for _ in 0..8 {
            let s = rng.random_range(0..out.len() - 1);
            let t = rng.random_range(0..out.len() - 1);
            let (s, t) = (s.min(t), s.max(t));
            if t <= s {
                continue;
            }
            pairs.push((s, rng.random_range(0.0..1.0), t, rng.random_range(0.0..1.0)));
        }
        let ends: Vec<(Vec<f64>, Vec<f64>)> = pairs
            .iter()
            .map(|&(s, u, t, v)| (lerp(&out[s], &out[s + 1], u), lerp(&out[t], &out[t + 1], v)))
            .collect();
        let edges: Vec<(&[f64], &[f64])> = ends
            .iter()
            .map(|(a, b)| (a.as_slice(), b.as_slice()))
            .collect();
        let free = checker.free_prefix(&edges, 1)?;
        // apply the free shortcut that saves the most, if it saves anything
        let mut best: Option<(f64, usize)> = None;
        for (k, (&(s, _, t, _), f)) in pairs.iter().zip(&free).enumerate() {
            if *f < 1.0 {
                continue;
            }
            let (a, b) = &ends[k];
            let mut old = inf_distance(a, &out[s + 1]) + inf_distance(&out[t], b);
            for w in out[s + 1..=t].windows(2) {
                old += inf_distance(&w[0], &w[1]);
            }
            let saved = old - inf_distance(a, b);
            if saved > 1e-9 && best.is_none_or(|(x, _)| saved > x) {
                best = Some((saved, k));
            }
        }
        if let Some((_, k)) = best {
            let (s, _, t, _) = pairs[k];
            let (a, b) = ends[k].clone();
            let mut next = out[..=s].to_vec();
            next.push(a);
            next.push(b);
            next.extend_from_slice(&out[t + 1..]);
            next.dedup_by(|x, y| inf_distance(x, y) < 1e-12);
            out = next;
        }
    }
    Ok(out)
}

/// The path's length in the max-norm: `sum_t |q_{t+1} - q_t|_inf`.
pub fn inf_length(path: &[Vec<f64>]) -> f64 {
    path.windows(2).map(|w| inf_distance(&w[0], &w[1])).sum()
}

/// The fewest waypoints, start and goal included, that resample `path` with max-norm steps of
/// at most `dq`.
pub fn waypoints_needed(path: &[Vec<f64>], dq: f64) -> usize {
    (inf_length(path) / dq).ceil() as usize + 1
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
    let needed = waypoints_needed(path, dq);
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
    use crate::planning::distance::ExactModel;
    use crate::planning::{dense_min_distance, max_step};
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
        let arm = scene.arm();
        for seed in 0..4 {
            let options = RrtOptions {
                seed,
                ..RrtOptions::default()
            };
            let (path, stats) = rrt(&model, arm, &start, &goal, &options).unwrap();
            assert_eq!(path[0], start);
            assert_eq!(*path.last().unwrap(), goal);
            assert!(path.len() > 2);
            assert!(stats.batches >= 2 && stats.nodes >= 3, "{stats:?}");
            let (d, _) = dense_min_distance(&scene, &path, 0.01);
            assert!(d >= 0.1, "seed {seed}: true min distance {d}");
            let short = shortcut(&model, arm, path.clone(), &options).unwrap();
            assert!(inf_length(&short) <= inf_length(&path) + 1e-9);
            assert_eq!(short[0], start);
            assert_eq!(*short.last().unwrap(), goal);
            let dq = 0.1;
            let needed = waypoints_needed(&short, dq);
            assert!(resample(&short, needed - 1, dq).is_err());
            let seed_path = resample(&short, needed + 5, dq).unwrap();
            assert_eq!(seed_path.len(), needed + 5);
            assert_eq!(seed_path[0], start);
            assert_eq!(*seed_path.last().unwrap(), goal);
            assert!(max_step(&seed_path) <= dq + 1e-12);
            let (d, _) = dense_min_distance(&scene, &seed_path, 0.01);
            assert!(d >= 0.1, "seed {seed}: resampled true min distance {d}");
        }
    }

    /// A lower bound 1 below the truth, whose estimate is the truth.
    struct Pessimist(ExactModel);

    impl DistanceModel for Pessimist {
        fn distances(&self, qs: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
            Ok(self.0.distances(qs)?.into_iter().map(|d| d - 1.0).collect())
        }

        fn distances_with_gradients(
            &self,
            qs: &[Vec<f64>],
        ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
            let mut out = self.0.distances_with_gradients(qs)?;
            out.iter_mut().for_each(|(d, _)| *d -= 1.0);
            Ok(out)
        }

        fn distances_with_estimates(
            &self,
            qs: &[Vec<f64>],
        ) -> Result<Vec<(f64, f64)>, PlanningError> {
            Ok(self
                .0
                .distances(qs)?
                .into_iter()
                .map(|d| (d - 1.0, d))
                .collect())
        }
    }

    /// A margin lowered below the bound's values in collision lets the search through the
    /// wall; the estimate's margin keeps it out of what the model believes is in collision.
    #[test]
    fn the_estimate_margin_keeps_a_lowered_search_out_of_the_obstacle() {
        let scene = wall_scene();
        let model = Pessimist(ExactModel::new(scene.clone()));
        let (start, goal) = (vec![-0.6, 0.0, 0.0], vec![0.6, 0.0, 0.0]);
        let arm = scene.arm();
        let lowered = RrtOptions {
            margin: -1.5,
            ..RrtOptions::default()
        };
        let (path, _) = rrt(&model, arm, &start, &goal, &lowered).unwrap();
        assert_eq!(path.len(), 2, "the straight line through the wall passes");
        assert!(dense_min_distance(&scene, &path, 0.01).0 < 0.0);
        let kept = RrtOptions {
            estimate_margin: Some(0.0),
            ..lowered
        };
        for seed in 0..3 {
            let options = RrtOptions {
                seed,
                ..kept.clone()
            };
            let (path, _) = rrt(&model, arm, &start, &goal, &options).unwrap();
            let short = shortcut(&model, arm, path, &options).unwrap();
            // checked at the resolution: the truth between check points may dip a little
            let (d, _) = dense_min_distance(&scene, &short, 0.01);
            assert!(d >= -0.1, "seed {seed}: true min distance {d}");
        }
        let bad = RrtOptions {
            estimate_margin: Some(f64::NAN),
            ..RrtOptions::default()
        };
        assert!(rrt(&model, arm, &start, &goal, &bad).is_err());
    }

    /// The coarse-then-fine edge check gives the free share that checking every point gives,
    /// on random edges that cross the wall, graze it, or stay clear, and checks fewer points.
    #[test]
    fn the_two_pass_edge_check_answers_as_checking_every_point() {
        let scene = wall_scene();
        let model = ExactModel::new(scene.clone());
        let arm = scene.arm();
        let mut checker = Checker {
            model: &model,
            lipschitz: Lipschitz::of_arm(arm),
            resolution: 0.05,
            margin: 0.1,
            estimate_margin: None,
            stats: RrtStats::default(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let ends: Vec<(Vec<f64>, Vec<f64>)> = (0..200)
            .map(|_| {
                let mut q = || {
                    (0..3)
                        .map(|_| rng.random_range(-1.5..1.5))
                        .collect::<Vec<f64>>()
                };
                (q(), q())
            })
            .collect();
        let edges: Vec<(&[f64], &[f64])> = ends
            .iter()
            .map(|(a, b)| (a.as_slice(), b.as_slice()))
            .collect();
        let got = checker.free_prefix(&edges, COARSE_STRIDE).unwrap();
        let (mut every, mut partial) = (0, 0);
        for ((a, b), s) in edges.iter().zip(&got) {
            let pts = checker.points(a, b);
            every += pts.len();
            let d = model.distances(&pts).unwrap();
            let want = match d.iter().position(|x| !(*x >= checker.margin)) {
                None => 1.0,
                Some(i) => i as f64 / pts.len() as f64,
            };
            assert_eq!(*s, want, "edge {a:?} -> {b:?}");
            partial += usize::from(want > 0.0 && want < 1.0);
        }
        assert!(partial >= 20, "too few edges end blocked midway: {partial}");
        assert!(got.iter().filter(|s| **s >= 1.0).count() >= 20);
        assert_eq!(checker.stats.batches, 2);
        // stride 1: every point in one call, the same answers
        let before = checker.stats;
        assert_eq!(checker.free_prefix(&edges, 1).unwrap(), got);
        assert_eq!(checker.stats.batches, before.batches + 1);
        assert_eq!(checker.stats.checked, before.checked + every);
        checker.stats = before;
        assert!(
            checker.stats.checked * 10 < every * 8,
            "{} of {every}",
            checker.stats.checked
        );
    }

    #[test]
    fn a_free_straight_line_needs_no_tree() {
        let scene = wall_scene();
        let model = ExactModel::new(scene.clone());
        let (start, goal) = (vec![2.0, 0.0, 0.0], vec![2.5, 0.3, 0.0]);
        let (path, stats) =
            rrt(&model, scene.arm(), &start, &goal, &RrtOptions::default()).unwrap();
        assert_eq!(path, vec![start, goal]);
        // one edge check: the coarse pass, then the points between its points
        assert_eq!(stats.batches, 2);
    }

    #[test]
    fn refuses_bad_inputs_and_reports_no_path() {
        let scene = wall_scene();
        let model = ExactModel::new(scene.clone());
        let arm = scene.arm();
        let o = RrtOptions::default();
        let e = rrt(&model, arm, &[0.0, 0.0], &[0.0; 3], &o).unwrap_err();
        assert!(e.to_string().contains("start"), "{e}");
        let e = rrt(&model, arm, &[0.0; 3], &[4.0, 0.0, 0.0], &o).unwrap_err();
        assert!(e.to_string().contains("limits"), "{e}");
        let bad = RrtOptions {
            batch: 0,
            ..RrtOptions::default()
        };
        assert!(rrt(&model, arm, &[-0.6, 0.0, 0.0], &[0.6, 0.0, 0.0], &bad).is_err());
        // a margin nothing meets: no path, within the budget
        let hopeless = RrtOptions {
            margin: 10.0,
            max_nodes: 50,
            ..RrtOptions::default()
        };
        let e = rrt(&model, arm, &[-0.6, 0.0, 0.0], &[0.6, 0.0, 0.0], &hopeless).unwrap_err();
        assert!(matches!(e, PlanningError::NoPath(_)), "{e}");
        assert!(e.to_string().contains("50 nodes"), "{e}");
    }
}
