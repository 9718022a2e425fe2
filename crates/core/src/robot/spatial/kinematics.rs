//! Forward kinematics of the tree into reusable buffers, and the Jacobians of points on its
//! links.

use super::{JointSource, Motion, SpatialRobot};
use parry3d_f64::math::{Pose as Pose3, Vector as Vec3};

/// The poses of one configuration: every link's frame and every collision shape in the world
/// frame. Made once per worker and refilled per configuration, so a batch allocates nothing
/// per configuration.
#[derive(Debug, Clone, Default)]
pub struct Kinematics {
    /// World pose of every link, in [`SpatialRobot::links`] order.
    pub links: Vec<Pose3>,
    /// World pose of every collision shape, in [`SpatialRobot::shapes`] order.
    pub shapes: Vec<Pose3>,
}

impl Kinematics {
    /// Buffers sized for `robot`.
    pub fn new(robot: &SpatialRobot) -> Self {
        Self {
            links: vec![Pose3::IDENTITY; robot.links().len()],
            shapes: vec![Pose3::IDENTITY; robot.shapes().len()],
        }
    }
}

impl SpatialRobot {
    /// Fills `out` with the world poses of every link and shape at configuration `q` (one
    /// value per chain joint; see [`SpatialRobot::dof`]).
    pub fn place(&self, q: &[f64], out: &mut Kinematics) {
        if out.links.len() != self.links.len() || out.shapes.len() != self.shapes.len() {
            *out = Kinematics::new(self);
        }
        for (i, link) in self.links.iter().enumerate() {
            out.links[i] = match &link.parent {
                None => Pose3::IDENTITY,
                Some(j) => out.links[j.parent] * j.origin * j.motion_pose(j.source.value(q)),
            };
        }
        for (pose, shape) in out.shapes.iter_mut().zip(&self.shapes) {
            *pose = out.links[shape.link] * shape.local;
        }
    }

    /// The world poses of every link at `q` (allocates; see [`SpatialRobot::place`] for
    /// batches).
    pub fn link_poses(&self, q: &[f64]) -> Vec<Pose3> {
        let mut k = Kinematics::new(self);
        self.place(q, &mut k);
        k.links
    }

    /// The Jacobian of the world point `p`, rigidly attached to link `link`, with respect to
    /// the configuration, given the link poses of that configuration: row-major `3 x dof`,
    /// entry `[c * dof + j]` is `d p_c / d q_j`, accumulated into `out` (which the caller
    /// zeroes).
    ///
    /// A revolute joint with world axis `a` through `o` moves `p` at `a x (p - o)` per radian,
    /// a prismatic one at `a` per metre; a joint that mimics chain joint `j` adds its
    /// multiplier times that to column `j`.
    pub fn point_jacobian_into(&self, links: &[Pose3], link: usize, p: Vec3, out: &mut [f64]) {
        let dof = self.dof();
        let mut l = link;
        while let Some(j) = &self.links[l].parent {
            if let (
                true,
                JointSource::Chain {
                    index, multiplier, ..
                },
            ) = (j.moves(), j.source)
            {
                let frame = links[j.parent] * j.origin;
                let axis = frame.rotation * j.axis;
                let velocity = match j.motion {
                    Motion::Revolute => axis.cross(p - frame.translation),
                    Motion::Prismatic => axis,
                    Motion::Fixed => Vec3::ZERO,
                };
                for c in 0..3 {
                    out[c * dof + index] += multiplier * velocity[c];
                }
            }
            l = j.parent;
        }
    }

    /// The FK kernel's control points of `q` in the world frame, written as
    /// `[x_0, y_0, z_0, x_1, ...]` into `out` (length `3 * control_points().len()`), using
    /// `scratch` for the link poses.
    pub fn control_points_into(&self, q: &[f64], scratch: &mut Kinematics, out: &mut [f64]) {
        self.place(q, scratch);
        for (m, (link, local)) in self.control_points.iter().enumerate() {
            let p = scratch.links[*link] * *local;
            out[3 * m..3 * m + 3].copy_from_slice(&p.to_array());
        }
    }

    /// The Jacobian of the control points, row-major `(3 * M) x dof`.
    pub fn control_point_jacobian(&self, q: &[f64]) -> Vec<f64> {
        let links = self.link_poses(q);
        let dof = self.dof();
        let mut jac = vec![0.0; 3 * self.control_points.len() * dof];
        for (m, (link, local)) in self.control_points.iter().enumerate() {
            let p = links[*link] * *local;
            let rows = &mut jac[3 * m * dof..3 * (m + 1) * dof];
            self.point_jacobian_into(&links, *link, p, rows);
        }
        jac
    }

    /// The origin of the tip link's frame at `q`.
    pub fn end_effector(&self, q: &[f64]) -> [f64; 3] {
        self.link_poses(q)[self.tip].translation.to_array()
    }
}
