//! The points `S(q)` on the boundaries of the link rectangles, placed by forward kinematics, and
//! their Jacobians.
//!
//! On link `i` (proximal joint `a`, axis `e = (cos theta_i, sin theta_i)`, normal
//! `n = (-sin theta_i, cos theta_i)`, length `L`, width `w`) a point is `a + s e + o n` for fixed
//! link-frame coordinates `(s, o)`: `edge_points` evenly spaced along each long edge
//! (`o = -w/2` and `o = +w/2`, `s` from 0 to `L`, corners included) and the two short-edge
//! midpoints (`s = 0` and `s = L`, `o = 0`).
//!
//! A point rigidly attached to link `i` moves with joints `0..=i`:
//! `d p / d q_j = R90 (p - p_j)` with `p_j` the position of joint `j` and `R90` the rotation by
//! 90 degrees.

use crate::robot::Arm;

/// Link-frame coordinates of the boundary points of every link.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct BoundaryPoints {
    /// `(s, o)` of every point, link after link.
    local: Vec<[f64; 2]>,
    /// `starts[i]..starts[i + 1]` are link `i`'s points.
    starts: Vec<usize>,
}

impl BoundaryPoints {
    /// The points of `arm` with `edge_points[i] >= 2` points on each long edge of link `i`.
    pub fn new(arm: &Arm, edge_points: &[usize]) -> Self {
        let mut local = Vec::new();
        let mut starts = vec![0];
        for (link, &k) in arm.links().iter().zip(edge_points) {
            let k = k.max(2);
            let half = 0.5 * link.width;
            for side in [-half, half] {
                for m in 0..k {
                    local.push([link.length * m as f64 / (k - 1) as f64, side]);
                }
            }
            local.push([0.0, 0.0]);
            local.push([link.length, 0.0]);
            starts.push(local.len());
        }
        Self { local, starts }
    }

    /// Link-frame coordinates `(s, o)` of link `i`'s points.
    #[inline]
    pub fn link(&self, i: usize) -> &[[f64; 2]] {
        &self.local[self.starts[i]..self.starts[i + 1]]
    }

    /// How far a point of any link's boundary may lie from the nearest of the points: half the
    /// largest gap between neighbouring points along a boundary (a long edge's spacing
    /// `L / (k - 1)`, or a short edge's half-width, from a corner to the midpoint).
    pub fn coverage_radius(&self) -> f64 {
        let mut gap: f64 = 0.0;
        for i in 0..self.starts.len() - 1 {
            let pts = self.link(i);
            // the first long edge comes first (o = -w/2, at least 2 points evenly spaced in s)
            let spacing = (pts[1][0] - pts[0][0]).abs();
            gap = gap.max(spacing).max(pts[0][1].abs());
        }
        0.5 * gap
    }

    /// Number of points of a configuration.
    pub fn len(&self) -> usize {
        self.local.len()
    }

    /// Number of links.
    #[cfg(test)]
    pub fn links(&self) -> usize {
        self.starts.len() - 1
    }

    /// Points per link.
    #[cfg(test)]
    pub fn per_link(&self) -> Vec<usize> {
        self.starts.windows(2).map(|w| w[1] - w[0]).collect()
    }

    /// Places the points of configuration `q` (one angle per link) and passes each to `f` with
    /// its link index, in order. No allocation.
    #[inline]
    pub fn for_each(&self, arm: &Arm, q: &[f64], mut f: impl FnMut(usize, [f64; 2])) {
        let (mut x, mut y, mut theta) = (0.0, 0.0, 0.0);
        for (i, (link, angle)) in arm.links().iter().zip(q).enumerate() {
            theta += angle;
            let (sin, cos) = theta.sin_cos();
            for &[s, o] in &self.local[self.starts[i]..self.starts[i + 1]] {
                f(i, [x + s * cos - o * sin, y + s * sin + o * cos]);
            }
            x += link.length * cos;
            y += link.length * sin;
        }
    }

    /// The points of `q` as a vector (tests and references).
    #[cfg(test)]
    pub fn place(&self, arm: &Arm, q: &[f64]) -> Vec<[f64; 2]> {
        let mut out = Vec::with_capacity(self.len());
        self.for_each(arm, q, |_, p| out.push(p));
        out
    }

    /// The link of every point.
    #[cfg(test)]
    pub fn link_of(&self, point: usize) -> usize {
        self.starts.partition_point(|&s| s <= point) - 1
    }
}

/// `d p / d q` of a point `p` on link `link`, row-major `2 x dof`, from the joint positions
/// `joints` (the base first, as [`Arm::joint_positions`] gives them).
#[cfg(test)]
pub(crate) fn point_jacobian(joints: &[[f64; 2]], link: usize, p: [f64; 2]) -> Vec<f64> {
    let dof = joints.len() - 1;
    let mut jac = vec![0.0; 2 * dof];
    for (j, pivot) in joints.iter().enumerate().take(link + 1) {
        jac[j] = -(p[1] - pivot[1]);
        jac[dof + j] = p[0] - pivot[0];
    }
    jac
}

/// Pulls per-point field gradients back to the joint angles:
/// `sum_p f_p . d p / d q_j` where `f_p` is the weighted field gradient at point `p`.
///
/// With `d p / d q_j = R90 (p - p_j)`, `f . R90 v = cross(v, f)`, so the sum over the points on
/// links `i >= j` is `sum cross(p, f) - cross(p_j, sum f)`: one suffix sum over links.
/// `per_link[i] = (sum_p f_p, sum_p cross(p, f_p))` over link `i`'s points.
pub(crate) fn pull_back(arm: &Arm, q: &[f64], per_link: &[([f64; 2], f64)], out: &mut [f64]) {
    let n = arm.dof().min(per_link.len()).min(out.len());
    let (mut fx, mut fy, mut torque) = (0.0, 0.0, 0.0);
    // suffix sums need the joints from the tip inwards; recompute them forwards once
    let mut joints = [[0.0f64; 2]; crate::robot::MAX_LINKS + 1];
    let (mut x, mut y, mut theta) = (0.0, 0.0, 0.0);
    for (i, (link, angle)) in arm.links().iter().zip(q).enumerate() {
        theta += angle;
        let (sin, cos) = theta.sin_cos();
        x += link.length * cos;
        y += link.length * sin;
        joints[i + 1] = [x, y];
    }
    for j in (0..n).rev() {
        let ([gx, gy], t) = per_link[j];
        fx += gx;
        fy += gy;
        torque += t;
        let [px, py] = joints[j];
        out[j] = torque - (px * fy - py * fx);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Link;
    use approx::assert_relative_eq;

    fn arm() -> Arm {
        Arm::new(
            vec![
                Link {
                    length: 1.5,
                    width: 0.3,
                },
                Link {
                    length: 0.4,
                    width: 0.1,
                },
                Link {
                    length: 0.9,
                    width: 0.2,
                },
            ],
            Some(vec![(-1.0, 2.0), (-3.0, 3.0), (-0.5, 0.5)]),
        )
        .unwrap()
    }

    #[test]
    fn points_lie_on_the_link_rectangles() {
        let arm = arm();
        let pts = BoundaryPoints::new(&arm, &[9, 3, 5]);
        assert_eq!(pts.per_link(), vec![20, 8, 12]);
        assert_eq!(pts.links(), 3);
        let q = [0.3, -1.2, 0.4];
        let placed = pts.place(&arm, &q);
        let poses = arm.link_poses(&q);
        for (k, p) in placed.iter().enumerate() {
            let i = pts.link_of(k);
            let ([cx, cy], th) = poses[i];
            let (dx, dy) = (p[0] - cx, p[1] - cy);
            // link frame: along the axis and across it
            let along = dx * th.cos() + dy * th.sin();
            let across = -dx * th.sin() + dy * th.cos();
            let (hl, hw) = (arm.links()[i].length / 2.0, arm.links()[i].width / 2.0);
            assert!(along.abs() <= hl + 1e-12 && across.abs() <= hw + 1e-12);
            let on_boundary = (along.abs() - hl).abs() < 1e-12 || (across.abs() - hw).abs() < 1e-12;
            assert!(on_boundary, "point {k} is inside its link");
        }
        // the four corners of the first link are among its points
        let joints = arm.joint_positions(&q);
        assert_relative_eq!(placed[18][0], joints[0][0], epsilon = 1e-12);
        assert_relative_eq!(placed[19][0], joints[1][0], epsilon = 1e-12);
        assert_relative_eq!(placed[19][1], joints[1][1], epsilon = 1e-12);
    }

    #[test]
    fn coverage_radius_is_half_the_largest_gap() {
        let arm = arm();
        // link 0 has only its corners: 1.5 between them, so the middle is 0.75 from both
        let r = BoundaryPoints::new(&arm, &[2, 3, 5]).coverage_radius();
        assert!((r - 0.75).abs() < 1e-12, "{r}");
        // spacings 1.5 / 8, 0.4 / 4, 0.9 / 8 and half-widths 0.15, 0.05, 0.1: 0.1875 is largest
        let r = BoundaryPoints::new(&arm, &[9, 5, 9]).coverage_radius();
        assert!((r - 0.5 * 0.1875).abs() < 1e-12, "{r}");
        // spacings 1.5 / 30, 0.1, 0.1125: the first link's half-width 0.15 is largest
        let r = BoundaryPoints::new(&arm, &[31, 5, 9]).coverage_radius();
        assert!((r - 0.5 * 0.15).abs() < 1e-12, "{r}");
    }

    #[test]
    fn jacobians_match_central_differences() {
        let arm = arm();
        let pts = BoundaryPoints::new(&arm, &[4, 3, 3]);
        let q = [0.7, 0.2, -0.4];
        let joints = arm.joint_positions(&q);
        let placed = pts.place(&arm, &q);
        let h = 1e-6;
        for j in 0..3 {
            let (mut qp, mut qm) = (q, q);
            qp[j] += h;
            qm[j] -= h;
            let (a, b) = (pts.place(&arm, &qp), pts.place(&arm, &qm));
            for (k, p) in placed.iter().enumerate() {
                let jac = point_jacobian(&joints, pts.link_of(k), *p);
                for c in 0..2 {
                    let fd = (a[k][c] - b[k][c]) / (2.0 * h);
                    assert_relative_eq!(jac[c * 3 + j], fd, epsilon = 1e-8);
                }
            }
        }
    }

    #[test]
    fn pull_back_equals_the_explicit_jacobian_sum() {
        let arm = arm();
        let pts = BoundaryPoints::new(&arm, &[5, 3, 4]);
        let q = [-0.3, 1.1, 0.2];
        let joints = arm.joint_positions(&q);
        let placed = pts.place(&arm, &q);
        let force = |k: usize| [(k as f64 * 0.7).sin(), (k as f64 * 0.3).cos()];
        let mut per_link = vec![([0.0, 0.0], 0.0); 3];
        let mut explicit = [0.0; 3];
        for (k, p) in placed.iter().enumerate() {
            let (i, f) = (pts.link_of(k), force(k));
            per_link[i].0[0] += f[0];
            per_link[i].0[1] += f[1];
            per_link[i].1 += p[0] * f[1] - p[1] * f[0];
            let jac = point_jacobian(&joints, i, *p);
            for j in 0..3 {
                explicit[j] += f[0] * jac[j] + f[1] * jac[3 + j];
            }
        }
        let mut out = [0.0; 3];
        pull_back(&arm, &q, &per_link, &mut out);
        for j in 0..3 {
            assert_relative_eq!(out[j], explicit[j], epsilon = 1e-12);
        }
    }
}
