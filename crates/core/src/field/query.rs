//! The batched query pass: the mean `softmin_tau { g(p) : p in S(q) }` and the continuation
//! beyond the training data ([`Support`]) of `L` configurations at a time, each configuration
//! in one SIMD lane ([`super::lanes`]), in one pass over the kinematics.
//!
//! Per group of `L` configurations: forward kinematics in lanes (vectorised `sin_cos`), then
//! for every link and every boundary point of it the point's coordinates in lanes, the
//! B-spline stencil at them ([`Grid::values_lanes`]: weights in lanes, each lane's four
//! coefficient rows read contiguously from the coefficient grid, which stays in the
//! first-level cache) and the value pushed into the lanes' softmin ([`SoftminLanes`]); then,
//! from the same poses, the continuation's axis points for the links that leave the disc of
//! supported cells ([`Support::continuation_lanes`]). Every point of every link is evaluated:
//! the cost per configuration is the same whatever the field's values, the number of obstacles
//! or the training-set size (the scalar path of `eval.rs` skips links far from the minimum,
//! which saves points only where few links are near an obstacle and costs a bound per link).
//!
//! The answers are those of the scalar path within the last digits: the same terms, the
//! library's `sin_cos` replaced by [`super::lanes::sin_cos`] (at most 4 units in the last
//! place apart), the stencil instead of the per-cell power form, and the softmin's terms summed
//! in point order (tested at every level and lane count).
//!
//! # A field in 3D
//!
//! Nothing in the lanes depends on the point dimension but the two calls that name it: the
//! placement of a link's points from its pose and the stencil. A 3D field plugs in by giving
//! (1) the kinematics in lanes (a pose per body: a rotation and a translation per lane, built
//! with [`super::lanes::sin_cos`] per joint), (2) the placement `p = t + R p_local` per point,
//! three `[f64; L]` coordinates, and (3) a tricubic `values_lanes(c, x, y, z)` on a 3D grid:
//! the same per-axis weights as `Grid::weights_lanes` for each of the three axes, and 16 rows
//! of four contiguous coefficients per lane (`4 x 4 x 4`). The softmin, the lane counts, the
//! dispatch and the tests' comparison with a scalar path stay as they are.

use super::bspline::Grid;
use super::eval::Evaluator;
use super::lanes::{lane_count, sin_cos, SoftminLanes};
use super::support::Support;
use crate::linalg::Isa;
use crate::robot::{Arm, MAX_LINKS};

/// One link's pose in every lane: its proximal joint, its distal joint and its axis.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PoseLanes<const L: usize> {
    /// The proximal joint.
    pub x: [f64; L],
    pub y: [f64; L],
    /// The distal joint.
    pub end_x: [f64; L],
    pub end_y: [f64; L],
    /// The axis direction `(cos theta, sin theta)`.
    pub cos: [f64; L],
    pub sin: [f64; L],
}

impl<const L: usize> Default for PoseLanes<L> {
    fn default() -> Self {
        Self {
            x: [0.0; L],
            y: [0.0; L],
            end_x: [0.0; L],
            end_y: [0.0; L],
            cos: [0.0; L],
            sin: [0.0; L],
        }
    }
}

/// The poses of every link of `arm` for the configurations `qs` (at most `L`; lanes beyond
/// repeat the last one), into `poses` (one per link). A configuration shorter than the arm
/// gives its missing joints the angle 0 (unchecked queries: a meaningless answer, no panic).
#[inline(always)]
fn kinematics<I: Isa, const L: usize>(arm: &Arm, qs: &[Vec<f64>], poses: &mut [PoseLanes<L>]) {
    let last = qs.len().saturating_sub(1);
    let mut theta = [0.0; L];
    let (mut x, mut y) = ([0.0; L], [0.0; L]);
    for (i, (link, pose)) in arm.links().iter().zip(poses.iter_mut()).enumerate() {
        for (l, t) in theta.iter_mut().enumerate() {
            *t += qs
                .get(l.min(last))
                .and_then(|q| q.get(i))
                .copied()
                .unwrap_or(0.0);
        }
        let (sin, cos) = sin_cos::<I, L>(theta);
        let (mut end_x, mut end_y) = ([0.0; L], [0.0; L]);
        for l in 0..L {
            end_x[l] = x[l] + link.length * cos[l];
            end_y[l] = y[l] + link.length * sin[l];
        }
        *pose = PoseLanes {
            x,
            y,
            end_x,
            end_y,
            cos,
            sin,
        };
        (x, y) = (end_x, end_y);
    }
}

/// The means of one group (`qs`, at most `L`) into `mean`, and when `support` is given each
/// configuration's continuation beyond the data into `least` (`+inf` where its links stay in
/// the supported cells).
#[inline(always)]
fn group<I: Isa, const L: usize>(
    eval: &Evaluator<'_>,
    support: Option<&Support>,
    qs: &[Vec<f64>],
    soft: &mut SoftminLanes<L>,
    mean: &mut [f64],
    least: &mut [f64],
) {
    let dof = eval.arm.dof();
    let mut poses = [PoseLanes::<L>::default(); MAX_LINKS];
    let poses = &mut poses[..dof];
    kinematics::<I, L>(eval.arm, qs, poses);
    soft.clear();
    let (grid, c): (&Grid, &[f64]) = (eval.grid, eval.coefficients);
    for (i, pose) in poses.iter().enumerate() {
        for &[s, o] in eval.points.link(i) {
            let (mut px, mut py) = ([0.0; L], [0.0; L]);
            for l in 0..L {
                px[l] = pose.x[l] + s * pose.cos[l] - o * pose.sin[l];
                py[l] = pose.y[l] + s * pose.sin[l] + o * pose.cos[l];
            }
            soft.push(grid.values_lanes::<I, L>(c, px, py));
        }
    }
    let m = soft.finish(eval.tau);
    let n = qs.len().min(L);
    mean[..n].copy_from_slice(&m[..n]);
    if let Some(support) = support {
        let beyond = support.continuation_lanes(eval.arm, poses);
        least[..n].copy_from_slice(&beyond[..n]);
    }
}

/// Every group of `qs` at `L` lanes.
#[inline(always)]
fn run<I: Isa, const L: usize>(
    eval: &Evaluator<'_>,
    support: Option<&Support>,
    qs: &[Vec<f64>],
    mean: &mut [f64],
    least: &mut [f64],
) {
    let mut soft = SoftminLanes::<L>::with_capacity(eval.points.len());
    for (k, group_qs) in qs.chunks(L).enumerate() {
        let at = k * L;
        let n = group_qs.len();
        let least = if support.is_some() {
            &mut least[at..at + n]
        } else {
            &mut least[..0]
        };
        group::<I, L>(
            eval,
            support,
            group_qs,
            &mut soft,
            &mut mean[at..at + n],
            least,
        );
    }
}

/// [`run`] at the level's lane count.
#[inline(always)]
fn means_in<I: Isa>(eval: &Evaluator<'_>, qs: &[Vec<f64>], out: &mut [f64]) {
    if lane_count::<I>() == 8 {
        run::<I, 8>(eval, None, qs, out, &mut [])
    } else {
        run::<I, 4>(eval, None, qs, out, &mut [])
    }
}

/// [`run`] with the continuation at the level's lane count.
#[inline(always)]
fn answers_in<I: Isa>(
    eval: &Evaluator<'_>,
    support: &Support,
    qs: &[Vec<f64>],
    mean: &mut [f64],
    least: &mut [f64],
) {
    if lane_count::<I>() == 8 {
        run::<I, 8>(eval, Some(support), qs, mean, least)
    } else {
        run::<I, 4>(eval, Some(support), qs, mean, least)
    }
}

crate::linalg::dispatch! {
    /// The means of `qs` into `out` (same length), at the process's instruction-set level.
    pub(crate) fn means(eval: &Evaluator<'_>, qs: &[Vec<f64>], out: &mut [f64]) = means_in;
}

crate::linalg::dispatch! {
    /// The means of `qs` into `mean` and their continuations beyond the training data into
    /// `least` (both as long as `qs`; `+inf` where a configuration's links stay in supported
    /// cells), from one pass of the kinematics, at the process's instruction-set level.
    pub(crate) fn answers(
        eval: &Evaluator<'_>,
        support: &Support,
        qs: &[Vec<f64>],
        mean: &mut [f64],
        least: &mut [f64],
    ) = answers_in;
}

#[cfg(test)]
pub(crate) mod forced {
    //! The pass at a forced lane count, for the tests.
    use super::*;

    #[inline(always)]
    fn answers_4_in<I: Isa>(
        eval: &Evaluator<'_>,
        support: &Support,
        qs: &[Vec<f64>],
        mean: &mut [f64],
        least: &mut [f64],
    ) {
        run::<I, 4>(eval, Some(support), qs, mean, least)
    }

    #[inline(always)]
    fn answers_8_in<I: Isa>(
        eval: &Evaluator<'_>,
        support: &Support,
        qs: &[Vec<f64>],
        mean: &mut [f64],
        least: &mut [f64],
    ) {
        run::<I, 8>(eval, Some(support), qs, mean, least)
    }

    crate::linalg::dispatch! {
        /// [`answers`] at 4 lanes.
        pub(crate) fn answers_4(
            eval: &Evaluator<'_>,
            support: &Support,
            qs: &[Vec<f64>],
            mean: &mut [f64],
            least: &mut [f64],
        ) = answers_4_in;
    }

    crate::linalg::dispatch! {
        /// [`answers`] at 8 lanes.
        pub(crate) fn answers_8(
            eval: &Evaluator<'_>,
            support: &Support,
            qs: &[Vec<f64>],
            mean: &mut [f64],
            least: &mut [f64],
        ) = answers_8_in;
    }
}

#[cfg(test)]
mod tests {
    use super::super::{FieldModel, FieldSettings};
    use super::*;
    use crate::linalg::{at_level, Level};
    use crate::sampling::uniform_configurations;
    use crate::scenario::paper_scene;
    use rand::{RngExt, SeedableRng};
    use std::sync::Arc;

    /// The paper's arm fitted on few samples (so that many configurations leave the supported
    /// cells), and a random batch: uniform within the limits, some beyond them, and a few
    /// reaching past the grid's supported square along straight arms.
    fn model_and_batch(n: usize) -> (FieldModel, Vec<Vec<f64>>) {
        let scene = paper_scene(1, 7).unwrap();
        let arm = Arc::new(scene.arm().clone());
        let train = uniform_configurations(&arm, 60, 3);
        let labels = train.iter().map(|q| scene.signed_distance(q)).collect();
        let settings = FieldSettings {
            smoothing: Some(1e-4),
            ..FieldSettings::default()
        };
        let model = FieldModel::fit(arm.clone(), &settings, train, labels).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut qs = uniform_configurations(&arm, n, 5);
        for q in qs.iter_mut().skip(3).step_by(7) {
            q.iter_mut().for_each(|x| *x *= rng.random_range(1.0..6.0));
        }
        qs.push(vec![0.0; 7]);
        qs.push(vec![1e3, -1e3, 0.5, 0.0, 0.0, 0.0, 0.0]);
        (model, qs)
    }

    /// The scalar path: the means of `eval.rs` and the continuation of `support.rs`.
    fn scalar(model: &FieldModel, qs: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
        let eval = model.evaluator();
        let mut mean = vec![0.0; qs.len()];
        super::super::eval::means(&eval, qs, &mut mean);
        let least = qs
            .iter()
            .map(|q| {
                model
                    .tables
                    .support
                    .continuation(&model.arm, q)
                    .map_or(f64::INFINITY, |b| b.value)
            })
            .collect();
        (mean, least)
    }

    fn close(a: f64, b: f64) -> bool {
        a == b || (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn every_level_and_lane_count_gives_the_scalar_answers() {
        let (model, qs) = model_and_batch(301);
        let (mean, least) = scalar(&model, &qs);
        assert!(least.iter().any(|x| x.is_finite()) && least.iter().any(|x| x.is_infinite()));
        let eval = model.evaluator();
        let support = &model.tables.support;
        for level in Level::supported() {
            for lanes in [4, 8] {
                for len in [qs.len(), 1, 9] {
                    let (mut m, mut b) = (vec![f64::NAN; len], vec![f64::NAN; len]);
                    let q = &qs[..len];
                    at_level(level, || match lanes {
                        4 => forced::answers_4(&eval, support, q, &mut m, &mut b),
                        _ => forced::answers_8(&eval, support, q, &mut m, &mut b),
                    });
                    for i in 0..len {
                        assert!(
                            close(m[i], mean[i]),
                            "{level:?} x{lanes} mean {i}: {} vs {}",
                            m[i],
                            mean[i]
                        );
                        assert!(
                            close(b[i], least[i]),
                            "{level:?} x{lanes} beyond {i}: {} vs {}",
                            b[i],
                            least[i]
                        );
                    }
                }
            }
            // the dispatched entry points agree with the forced ones
            let (mut m, mut b) = (vec![0.0; qs.len()], vec![0.0; qs.len()]);
            at_level(level, || answers(&eval, support, &qs, &mut m, &mut b));
            let mut only = vec![0.0; qs.len()];
            at_level(level, || means(&eval, &qs, &mut only));
            assert_eq!(m, only, "{level:?}");
            assert!(m.iter().zip(&mean).all(|(x, y)| close(*x, *y)), "{level:?}");
        }
    }

    #[test]
    fn unchecked_configurations_give_numbers_not_panics() {
        let (model, _) = model_and_batch(1);
        let eval = model.evaluator();
        let odd = vec![
            vec![f64::NAN; 7],
            vec![f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            vec![0.3; 3],
            vec![1e300; 9],
        ];
        for level in Level::supported() {
            let (mut m, mut b) = (vec![0.0; 4], vec![0.0; 4]);
            at_level(level, || {
                answers(&eval, &model.tables.support, &odd, &mut m, &mut b)
            });
            // a short configuration is the arm with its missing joints at 0
            let padded = vec![0.3, 0.3, 0.3, 0.0, 0.0, 0.0, 0.0];
            let mut want = vec![0.0; 1];
            at_level(level, || means(&eval, &[padded], &mut want));
            assert!(close(m[2], want[0]), "{level:?}");
        }
    }
}
