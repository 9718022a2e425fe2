//! The planar serial arm: links, joint limits, forward kinematics, FK-kernel control points and
//! their Jacobians.
//!
//! Joint `i` rotates link `i` relative to link `i - 1`; the base sits at the origin and the
//! absolute angle of link `i` is `q_0 + ... + q_i`. Every link is a rectangle of the given width
//! centred on the segment from its proximal to its distal joint.

use crate::error::{CoreError, Result};
use crate::ranges::{MAX_JOINT_ANGLE, MAX_JOINT_LIMIT, MAX_LINK_SIZE};
use rand::{Rng, RngExt};
use std::f64::consts::PI;

/// The most links an arm may have.
pub const MAX_LINKS: usize = 32;

/// One rigid link: a rectangle `length` long and `width` wide, centred on its axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Link {
    /// Distance from the proximal to the distal joint.
    pub length: f64,
    /// Extent across the link axis.
    pub width: f64,
}

/// A planar arm of revolute joints with joint limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    links: Vec<Link>,
    joint_limits: Vec<(f64, f64)>,
}

impl Arm {
    /// Builds an arm; `joint_limits` defaults to `[-pi, pi]` for every joint.
    ///
    /// Refuses 0 or more than [`MAX_LINKS`] links, non-finite or non-positive sizes, and limits
    /// that are not finite, not `low < high`, or not one pair per link.
    pub fn new(links: Vec<Link>, joint_limits: Option<Vec<(f64, f64)>>) -> Result<Self> {
        if links.is_empty() || links.len() > MAX_LINKS {
            return Err(CoreError::InvalidRobot(format!(
                "an arm needs 1 to {MAX_LINKS} links, got {}",
                links.len()
            )));
        }
        for (i, link) in links.iter().enumerate() {
            let ok = |x: f64| x.is_finite() && x > 0.0 && x <= MAX_LINK_SIZE;
            if !ok(link.length) || !ok(link.width) {
                return Err(CoreError::InvalidRobot(format!(
                    "link {i}: length and width must be > 0 and at most {MAX_LINK_SIZE} (got {} and {})",
                    link.length, link.width
                )));
            }
        }
        let joint_limits = match joint_limits {
            None => vec![(-PI, PI); links.len()],
            Some(limits) => {
                if limits.len() != links.len() {
                    return Err(CoreError::InvalidRobot(format!(
                        "joint_limits needs one pair per link: {} links, {} pairs",
                        links.len(),
                        limits.len()
                    )));
                }
                for (i, &(lo, hi)) in limits.iter().enumerate() {
                    let within = |x: f64| x.is_finite() && x.abs() <= MAX_JOINT_LIMIT;
                    if !(within(lo) && within(hi) && lo < hi) {
                        return Err(CoreError::InvalidRobot(format!(
                            "joint {i}: limits must lie in [-4 pi, 4 pi] with low < high \
                             (got [{lo}, {hi}])"
                        )));
                    }
                }
                limits
            }
        };
        Ok(Self {
            links,
            joint_limits,
        })
    }

    /// An arm of `dof` identical links with default limits.
    pub fn uniform(dof: usize, length: f64, width: f64) -> Result<Self> {
        Self::new(vec![Link { length, width }; dof], None)
    }

    /// Number of joints (equal to the number of links).
    pub fn dof(&self) -> usize {
        self.links.len()
    }

    /// The links, from the base outwards.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// Joint limits `(low, high)`, one pair per joint.
    pub fn joint_limits(&self) -> &[(f64, f64)] {
        &self.joint_limits
    }

    /// Sum of link lengths: the radius of the reachable workspace.
    pub fn reach(&self) -> f64 {
        self.links.iter().map(|l| l.length).sum()
    }

    /// Checks that `q` has one finite angle per joint.
    pub fn check_configuration(&self, q: &[f64]) -> Result<()> {
        if q.len() != self.dof() {
            return Err(CoreError::InvalidConfiguration(format!(
                "expected {} joint angles, got {}",
                self.dof(),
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
                "joint {i}: angle {} is beyond +-{MAX_JOINT_ANGLE} rad",
                q[i]
            )));
        }
        Ok(())
    }

    /// Whether every angle of `q` lies within its joint limits.
    pub fn within_limits(&self, q: &[f64]) -> bool {
        q.len() == self.dof()
            && q.iter()
                .zip(&self.joint_limits)
                .all(|(&x, &(lo, hi))| x >= lo && x <= hi)
    }

    /// A configuration drawn uniformly within the joint limits.
    pub fn sample_uniform<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        self.joint_limits
            .iter()
            .map(|&(lo, hi)| rng.random_range(lo..hi))
            .collect()
    }

    /// Absolute orientation of every link: `theta_i = q_0 + ... + q_i`.
    pub fn link_angles(&self, q: &[f64]) -> Vec<f64> {
        let mut acc = 0.0;
        q.iter()
            .map(|x| {
                acc += x;
                acc
            })
            .collect()
    }

    /// Positions of all joints: the base `(0, 0)` followed by the distal end of every link
    /// (`dof + 1` points).
    pub fn joint_positions(&self, q: &[f64]) -> Vec<[f64; 2]> {
        let mut points = Vec::with_capacity(self.dof() + 1);
        points.push([0.0, 0.0]);
        let (mut x, mut y, mut theta) = (0.0, 0.0, 0.0);
        for (link, angle) in self.links.iter().zip(q) {
            theta += angle;
            x += link.length * theta.cos();
            y += link.length * theta.sin();
            points.push([x, y]);
        }
        points
    }

    /// The FK-kernel control points, the distal end of every link, written as
    /// `[x_0, y_0, x_1, y_1, ...]` into `out` (length `2 * dof`).
    pub fn control_points_into(&self, q: &[f64], out: &mut [f64]) {
        let (mut x, mut y, mut theta) = (0.0, 0.0, 0.0);
        for (m, (link, angle)) in self.links.iter().zip(q).enumerate() {
            theta += angle;
            let (sin, cos) = theta.sin_cos();
            x += link.length * cos;
            y += link.length * sin;
            out[2 * m] = x;
            out[2 * m + 1] = y;
        }
    }

    /// The FK-kernel control points as a flat vector `[x_0, y_0, ..., x_{n-1}, y_{n-1}]`.
    pub fn control_points(&self, q: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; 2 * self.dof()];
        self.control_points_into(q, &mut out);
        out
    }

    /// The end effector: the distal end of the last link.
    pub fn end_effector(&self, q: &[f64]) -> [f64; 2] {
        *self.joint_positions(q).last().unwrap_or(&[0.0, 0.0])
    }

    /// Jacobian of the control points with respect to the joint angles, row-major
    /// `(2 * dof) x dof`: entry `[(2m + c) * dof + j]` is `d FK_m[c] / d q_j`.
    ///
    /// Control point `m` depends on joints `0..=m`; `d p_m / d q_j = R90 (p_m - p_{j-1})` where
    /// `p_{-1}` is the base and `R90` rotates by 90 degrees.
    pub fn control_point_jacobian(&self, q: &[f64]) -> Vec<f64> {
        let n = self.dof();
        let joints = self.joint_positions(q);
        let mut jac = vec![0.0; 2 * n * n];
        for m in 0..n {
            let p = joints[m + 1];
            for j in 0..=m {
                let pivot = joints[j];
                let (dx, dy) = (p[0] - pivot[0], p[1] - pivot[1]);
                jac[(2 * m) * n + j] = -dy;
                jac[(2 * m + 1) * n + j] = dx;
            }
        }
        jac
    }

    /// Centre and absolute orientation of every link's rectangle.
    pub fn link_poses(&self, q: &[f64]) -> Vec<([f64; 2], f64)> {
        let joints = self.joint_positions(q);
        let angles = self.link_angles(q);
        (0..self.dof())
            .map(|i| {
                let (a, b) = (joints[i], joints[i + 1]);
                ([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0], angles[i])
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn straight_arm_reaches_sum_of_lengths() {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let p = arm.joint_positions(&[0.0, 0.0, 0.0]);
        assert_eq!(p.len(), 4);
        assert_relative_eq!(p[3][0], 3.0);
        assert_relative_eq!(p[3][1], 0.0);
    }

    #[test]
    fn right_angle_elbow() {
        let arm = Arm::new(
            vec![
                Link {
                    length: 2.0,
                    width: 0.1,
                },
                Link {
                    length: 1.0,
                    width: 0.1,
                },
            ],
            None,
        )
        .unwrap();
        let cp = arm.control_points(&[PI / 2.0, -PI / 2.0]);
        assert_relative_eq!(cp[0], 0.0, epsilon = 1e-12);
        assert_relative_eq!(cp[1], 2.0, epsilon = 1e-12);
        assert_relative_eq!(cp[2], 1.0, epsilon = 1e-12);
        assert_relative_eq!(cp[3], 2.0, epsilon = 1e-12);
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let arm = Arm::uniform(5, 0.7, 0.2).unwrap();
        let q = [0.3, -1.1, 0.4, 2.0, -0.5];
        let jac = arm.control_point_jacobian(&q);
        let h = 1e-6;
        for j in 0..5 {
            let (mut qp, mut qm) = (q, q);
            qp[j] += h;
            qm[j] -= h;
            let (fp, fm) = (arm.control_points(&qp), arm.control_points(&qm));
            for r in 0..10 {
                let fd = (fp[r] - fm[r]) / (2.0 * h);
                assert_relative_eq!(jac[r * 5 + j], fd, epsilon = 1e-7);
            }
        }
    }

    #[test]
    fn refuses_bad_robots() {
        assert!(Arm::new(vec![], None).is_err());
        assert!(Arm::uniform(33, 1.0, 0.2).is_err());
        assert!(Arm::uniform(2, -1.0, 0.2).is_err());
        assert!(Arm::uniform(2, 1.0, f64::NAN).is_err());
        let links = vec![
            Link {
                length: 1.0,
                width: 0.2
            };
            2
        ];
        assert!(Arm::new(links.clone(), Some(vec![(0.0, 1.0)])).is_err());
        assert!(Arm::new(links.clone(), Some(vec![(1.0, 0.0), (0.0, 1.0)])).is_err());
        assert!(Arm::new(links, Some(vec![(-1.0, 1.0), (0.0, 1.0)])).is_ok());
    }

    #[test]
    fn checks_configurations() {
        let arm = Arm::uniform(2, 1.0, 0.2).unwrap();
        assert!(arm.check_configuration(&[0.0]).is_err());
        assert!(arm.check_configuration(&[0.0, f64::INFINITY]).is_err());
        assert!(arm.check_configuration(&[0.0, 1.0]).is_ok());
        assert!(arm.within_limits(&[0.0, 1.0]));
        assert!(!arm.within_limits(&[0.0, 4.0]));
    }
}
