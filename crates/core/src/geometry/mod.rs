//! The geometric ground truth: a robot among obstacles and the exact signed distance between
//! them, for the planar arm among convex polygons ([`planar`], parry2d) and for a URDF robot
//! among 3D solids ([`spatial`], parry3d), behind one [`Scene`].
//!
//! The signed distance `d(q)` is the minimum over the robot's shapes and the obstacles of the
//! Euclidean distance when apart and minus the penetration depth when overlapping.

pub mod planar;
pub mod spatial;

pub use planar::{Closest, Obstacle, PlanarScene};
pub use spatial::{SolidObstacle, SolidShape, SpatialScene};

use crate::robot::spatial::Kinematics;
use crate::robot::{Arm, Robot};
use rayon::prelude::*;
use std::sync::Arc;

/// A robot among obstacles, of either kind.
#[derive(Debug, Clone)]
pub enum Scene {
    /// The planar arm among polygons.
    Planar(PlanarScene),
    /// A 3D robot among solids.
    Spatial(SpatialScene),
}

impl From<PlanarScene> for Scene {
    fn from(scene: PlanarScene) -> Self {
        Scene::Planar(scene)
    }
}

impl From<SpatialScene> for Scene {
    fn from(scene: SpatialScene) -> Self {
        Scene::Spatial(scene)
    }
}

impl Scene {
    /// The planar arm among convex polygons.
    pub fn new(arm: impl Into<Arc<Arm>>, obstacles: Vec<Obstacle>) -> Self {
        Scene::Planar(PlanarScene::new(arm, obstacles))
    }

    /// The robot (a cheap clone of its pointer).
    pub fn robot(&self) -> Robot {
        match self {
            Scene::Planar(s) => Robot::Planar(s.arm().clone()),
            Scene::Spatial(s) => Robot::Spatial(s.robot().clone()),
        }
    }

    /// The planar arm, for a scene made by [`Scene::new`]; `None` in 3D.
    pub fn arm(&self) -> Option<&Arc<Arm>> {
        self.as_planar().map(PlanarScene::arm)
    }

    /// The planar scene, if this is one.
    pub fn as_planar(&self) -> Option<&PlanarScene> {
        match self {
            Scene::Planar(s) => Some(s),
            Scene::Spatial(_) => None,
        }
    }

    /// The 3D scene, if this is one.
    pub fn as_spatial(&self) -> Option<&SpatialScene> {
        match self {
            Scene::Planar(_) => None,
            Scene::Spatial(s) => Some(s),
        }
    }

    /// Whether the scene has no obstacle (a simulated sensor needs one).
    pub fn has_no_obstacles(&self) -> bool {
        match self {
            Scene::Planar(s) => s.obstacles().is_empty(),
            Scene::Spatial(s) => s.obstacles().is_empty(),
        }
    }

    /// The largest absolute signed distance a reading of this scene can be
    /// ([`ranges::max_label`](crate::ranges::max_label)): labels beyond it are refused.
    pub fn max_label(&self) -> f64 {
        match self {
            Scene::Planar(s) => s.max_label(),
            Scene::Spatial(s) => {
                crate::ranges::max_label(s.robot().reach(), 0.0, s.farthest_obstacle())
            }
        }
    }

    /// Pairs of shapes whose distance one configuration's signed distance may need: links
    /// times obstacles for the planar arm; for a 3D robot its collision shapes times the
    /// obstacles, a point cloud counted as the depth of its hierarchy (`1 + log2` of its
    /// points). The cost model of admission, an upper bound of the exact work.
    pub fn pair_evaluations(&self) -> u64 {
        match self {
            Scene::Planar(s) => (s.arm().dof() * s.obstacles().len()) as u64,
            Scene::Spatial(s) => {
                let obstacles: u64 = s.obstacles().iter().map(|o| o.evaluation_weight()).sum();
                (s.robot().shapes().len() as u64).saturating_mul(obstacles)
            }
        }
    }

    /// Pairs of shapes one configuration's self-distance may need (0 for the planar arm).
    pub fn self_pair_evaluations(&self) -> u64 {
        let Scene::Spatial(s) = self else {
            return 0;
        };
        let robot = s.robot();
        let mut per_link = vec![0u64; robot.links().len()];
        for shape in robot.shapes() {
            per_link[shape.link] += 1;
        }
        robot
            .self_pairs()
            .iter()
            .map(|&(a, b)| per_link[a] * per_link[b])
            .sum()
    }

    /// The signed distance `d(q)`; `+inf` when there are no obstacles. `q` must have one value
    /// per joint (see [`Robot::check_configuration`]).
    pub fn signed_distance(&self, q: &[f64]) -> f64 {
        match self {
            Scene::Planar(s) => s.signed_distance(q),
            Scene::Spatial(s) => s.signed_distance(q, &mut Kinematics::new(s.robot())),
        }
    }

    /// The signed distances of a batch, in parallel, with one set of pose buffers per worker.
    pub fn signed_distances(&self, configurations: &[Vec<f64>]) -> Vec<f64> {
        match self {
            Scene::Planar(s) => configurations
                .par_iter()
                .with_min_len(64)
                .map(|q| s.signed_distance(q))
                .collect(),
            Scene::Spatial(s) => configurations
                .par_iter()
                .with_min_len(16)
                .map_init(
                    || Kinematics::new(s.robot()),
                    |k, q| s.signed_distance(q, k),
                )
                .collect(),
        }
    }

    /// The signed distance and its gradient with respect to the joints (exact wherever the
    /// nearest pair is unique).
    pub fn signed_distance_gradient(&self, q: &[f64]) -> (f64, Vec<f64>) {
        match self {
            Scene::Planar(s) => s.signed_distance_gradient(q),
            Scene::Spatial(s) => s.signed_distance_gradient(q, &mut Kinematics::new(s.robot())),
        }
    }

    /// The smallest distance between links checked for self-collision, for every
    /// configuration of a batch; `None` for the planar arm, which has no self-collision model.
    pub fn self_distances(&self, configurations: &[Vec<f64>]) -> Option<Vec<f64>> {
        let Scene::Spatial(s) = self else {
            return None;
        };
        Some(
            configurations
                .par_iter()
                .with_min_len(16)
                .map_init(|| Kinematics::new(s.robot()), |k, q| s.self_distance(q, k))
                .collect(),
        )
    }
}
