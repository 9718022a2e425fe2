//! Robots: the planar arm of the seed paper ([`Arm`]) and arms in three dimensions read from
//! URDF ([`SpatialRobot`]), behind one [`Robot`] that the kernels, the models, the sampler and
//! the planner take, so that each is written once for both.
//!
//! What differs between the two is kept to a few questions a [`Robot`] answers: the joints
//! and their limits, the FK kernel's control points (2D or 3D) and their Jacobian, the end
//! effector, and how fast a joint can move the robot's surface (the planner's Lipschitz
//! constants).

mod planar;
pub mod spatial;

pub use planar::{Arm, Link, MAX_LINKS};
pub use spatial::SpatialRobot;

use crate::error::{CoreError, Result};
use crate::ranges::MAX_JOINT_ANGLE;
use rand::Rng;
use std::sync::Arc;

/// A robot of either kind, shared cheaply (cloning copies a pointer).
#[derive(Debug, Clone)]
pub enum Robot {
    /// The planar arm of rectangles.
    Planar(Arc<Arm>),
    /// A kinematic tree in 3D.
    Spatial(Arc<SpatialRobot>),
}

impl From<Arm> for Robot {
    fn from(arm: Arm) -> Self {
        Robot::Planar(Arc::new(arm))
    }
}

impl From<Arc<Arm>> for Robot {
    fn from(arm: Arc<Arm>) -> Self {
        Robot::Planar(arm)
    }
}

impl From<SpatialRobot> for Robot {
    fn from(robot: SpatialRobot) -> Self {
        Robot::Spatial(Arc::new(robot))
    }
}

impl From<Arc<SpatialRobot>> for Robot {
    fn from(robot: Arc<SpatialRobot>) -> Self {
        Robot::Spatial(robot)
    }
}

impl PartialEq for Robot {
    /// Planar arms compare by value; 3D robots by identity (two robots read from the same
    /// URDF are equal only if they are the same value).
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (Robot::Planar(a), Robot::Planar(b)) => a == b,
            (Robot::Spatial(a), Robot::Spatial(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}

impl Robot {
    /// The planar arm, if this is one.
    pub fn as_planar(&self) -> Option<&Arc<Arm>> {
        match self {
            Robot::Planar(arm) => Some(arm),
            Robot::Spatial(_) => None,
        }
    }

    /// The 3D robot, if this is one.
    pub fn as_spatial(&self) -> Option<&Arc<SpatialRobot>> {
        match self {
            Robot::Planar(_) => None,
            Robot::Spatial(robot) => Some(robot),
        }
    }

    /// Number of joints of a configuration.
    pub fn dof(&self) -> usize {
        match self {
            Robot::Planar(arm) => arm.dof(),
            Robot::Spatial(robot) => robot.dof(),
        }
    }

    /// Joint limits `(low, high)`, one pair per joint.
    pub fn joint_limits(&self) -> &[(f64, f64)] {
        match self {
            Robot::Planar(arm) => arm.joint_limits(),
            Robot::Spatial(robot) => robot.joint_limits(),
        }
    }

    /// An upper bound of the distance from the base of any point of the robot.
    pub fn reach(&self) -> f64 {
        match self {
            Robot::Planar(arm) => arm.reach(),
            Robot::Spatial(robot) => robot.reach(),
        }
    }

    /// Checks that `q` has one finite value per joint, each within `+-MAX_JOINT_ANGLE`.
    pub fn check_configuration(&self, q: &[f64]) -> Result<()> {
        match self {
            Robot::Planar(arm) => arm.check_configuration(q),
            Robot::Spatial(robot) => check_values(robot.dof(), q),
        }
    }

    /// Whether every value of `q` lies within its joint's limits.
    pub fn within_limits(&self, q: &[f64]) -> bool {
        q.len() == self.dof()
            && q.iter()
                .zip(self.joint_limits())
                .all(|(&x, &(lo, hi))| x >= lo && x <= hi)
    }

    /// A configuration drawn uniformly within the joint limits.
    pub fn sample_uniform<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        crate::sampling::uniform_configuration(self, rng)
    }

    /// Coordinates of one control point: 2 for the planar arm, 3 in space.
    pub fn point_dim(&self) -> usize {
        match self {
            Robot::Planar(_) => 2,
            Robot::Spatial(_) => 3,
        }
    }

    /// Number of FK-kernel control points.
    pub fn control_point_count(&self) -> usize {
        match self {
            Robot::Planar(arm) => arm.dof(),
            Robot::Spatial(robot) => robot.control_points().len(),
        }
    }

    /// The control points of `q`, stacked (`point_dim * control_point_count` values).
    pub fn control_points_into(&self, q: &[f64], out: &mut [f64]) {
        match self {
            Robot::Planar(arm) => arm.control_points_into(q, out),
            Robot::Spatial(robot) => {
                let mut scratch = spatial::Kinematics::new(robot);
                robot.control_points_into(q, &mut scratch, out);
            }
        }
    }

    /// The control points of `q` as a vector.
    pub fn control_points(&self, q: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.point_dim() * self.control_point_count()];
        self.control_points_into(q, &mut out);
        out
    }

    /// Jacobian of the stacked control points, row-major `(point_dim * M) x dof`.
    pub fn control_point_jacobian(&self, q: &[f64]) -> Vec<f64> {
        match self {
            Robot::Planar(arm) => arm.control_point_jacobian(q),
            Robot::Spatial(robot) => robot.control_point_jacobian(q),
        }
    }

    /// The end effector's position (`z = 0` for the planar arm).
    pub fn end_effector(&self, q: &[f64]) -> [f64; 3] {
        match self {
            Robot::Planar(arm) => {
                let [x, y] = arm.end_effector(q);
                [x, y, 0.0]
            }
            Robot::Spatial(robot) => robot.end_effector(q),
        }
    }
}

/// What a sampler needs of a robot: its joint limits.
pub trait JointLimits {
    /// Limits `(low, high)`, one pair per joint.
    fn joint_limits(&self) -> &[(f64, f64)];
}

impl JointLimits for Arm {
    fn joint_limits(&self) -> &[(f64, f64)] {
        Arm::joint_limits(self)
    }
}

impl JointLimits for SpatialRobot {
    fn joint_limits(&self) -> &[(f64, f64)] {
        SpatialRobot::joint_limits(self)
    }
}

impl JointLimits for Robot {
    fn joint_limits(&self) -> &[(f64, f64)] {
        Robot::joint_limits(self)
    }
}

impl<T: JointLimits + ?Sized> JointLimits for Arc<T> {
    fn joint_limits(&self) -> &[(f64, f64)] {
        (**self).joint_limits()
    }
}

/// One finite value per joint, none beyond `MAX_JOINT_ANGLE`.
pub(crate) fn check_values(dof: usize, q: &[f64]) -> Result<()> {
    if q.len() != dof {
        return Err(CoreError::InvalidConfiguration(format!(
            "expected {dof} joint values, got {}",
            q.len()
        )));
    }
    if let Some(i) = q.iter().position(|x| !x.is_finite()) {
        return Err(CoreError::InvalidConfiguration(format!(
            "joint {i} is not a finite number"
        )));
    }
    if let Some(i) = q.iter().position(|x| x.abs() > MAX_JOINT_ANGLE) {
        return Err(CoreError::InvalidConfiguration(format!(
            "joint {i}: value {} is beyond +-{MAX_JOINT_ANGLE}",
            q[i]
        )));
    }
    Ok(())
}
