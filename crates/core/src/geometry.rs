//! Convex obstacles and the geometric signed distance between the arm and them.
//!
//! The signed distance `d_R(q)` is the minimum over links and obstacles of the Euclidean distance
//! when apart and minus the penetration depth when overlapping, computed with parry2d-f64's
//! GJK/EPA (`query::contact`, whose `dist` is negative on penetration).

use crate::error::{CoreError, Result};
use crate::ranges::{MAX_COORDINATE, MAX_VERTICES};
use crate::robot::Arm;
use parry2d_f64::math::{Pose, Vector};
use parry2d_f64::query;
use parry2d_f64::shape::{ConvexPolygon, Cuboid};

/// A validated convex polygon obstacle.
#[derive(Debug, Clone)]
pub struct Obstacle {
    vertices: Vec<[f64; 2]>,
    shape: ConvexPolygon,
}

impl Obstacle {
    /// Validates `vertices` (either orientation) as obstacle number `index`.
    ///
    /// Refuses fewer than 3 vertices, non-finite coordinates, repeated or collinear-only
    /// vertices (zero area), and polygons that are not convex or that wind more than once.
    pub fn new(index: usize, vertices: Vec<[f64; 2]>) -> Result<Self> {
        let fail = |reason: String| CoreError::InvalidObstacle { index, reason };
        let n = vertices.len();
        if n < 3 {
            return Err(fail(format!(
                "a polygon needs at least 3 vertices, got {n}"
            )));
        }
        if n > MAX_VERTICES {
            return Err(fail(format!(
                "a polygon may have at most {MAX_VERTICES} vertices, got {n}"
            )));
        }
        if vertices
            .iter()
            .flatten()
            .any(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE))
        {
            return Err(fail(format!(
                "vertex coordinates must be finite and within +-{MAX_COORDINATE:e}"
            )));
        }
        let scale = vertices
            .iter()
            .flatten()
            .fold(1.0_f64, |acc, x| acc.max(x.abs()));
        let eps = 1e-12 * scale * scale;
        let area2: f64 = (0..n)
            .map(|i| {
                let (a, b) = (vertices[i], vertices[(i + 1) % n]);
                a[0] * b[1] - a[1] * b[0]
            })
            .sum();
        if area2.abs() <= eps {
            return Err(fail("degenerate polygon: its area is zero".into()));
        }
        let orientation = area2.signum();
        let mut turning = 0.0;
        for i in 0..n {
            let (a, b, c) = (vertices[i], vertices[(i + 1) % n], vertices[(i + 2) % n]);
            let (e1, e2) = ([b[0] - a[0], b[1] - a[1]], [c[0] - b[0], c[1] - b[1]]);
            if e1[0].hypot(e1[1]) <= 1e-12 * scale {
                return Err(fail(format!("vertices {i} and {} coincide", (i + 1) % n)));
            }
            let cross = e1[0] * e2[1] - e1[1] * e2[0];
            if cross * orientation < -eps {
                return Err(fail(format!(
                    "not convex: the boundary turns the other way at vertex {}",
                    (i + 1) % n
                )));
            }
            turning += cross.atan2(e1[0] * e2[0] + e1[1] * e2[1]);
        }
        if (turning.abs() - std::f64::consts::TAU).abs() > 1e-6 {
            return Err(fail(
                "not convex: the boundary winds around more than once".into(),
            ));
        }
        let mut ccw: Vec<Vector> = vertices.iter().map(|v| Vector::new(v[0], v[1])).collect();
        if orientation < 0.0 {
            ccw.reverse();
        }
        let shape = ConvexPolygon::from_convex_polyline(ccw).ok_or_else(|| {
            fail("degenerate polygon: fewer than 3 non-collinear vertices".into())
        })?;
        Ok(Self { vertices, shape })
    }

    /// An axis-aligned box with the given centre and half extents (used by generated scenes).
    pub fn rectangle(index: usize, centre: [f64; 2], half: [f64; 2]) -> Result<Self> {
        let [cx, cy] = centre;
        let [hx, hy] = half;
        Self::new(
            index,
            vec![
                [cx - hx, cy - hy],
                [cx + hx, cy - hy],
                [cx + hx, cy + hy],
                [cx - hx, cy + hy],
            ],
        )
    }

    /// The vertices as given by the caller.
    pub fn vertices(&self) -> &[[f64; 2]] {
        &self.vertices
    }

    /// The parry shape (counter-clockwise).
    pub fn shape(&self) -> &ConvexPolygon {
        &self.shape
    }
}

/// The nearest pair of features between the arm and the obstacles at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    /// Signed distance: positive apart, minus the penetration depth when overlapping.
    pub distance: f64,
    /// Index of the link involved.
    pub link: usize,
    /// Index of the obstacle involved.
    pub obstacle: usize,
    /// Witness point on the link (world frame).
    pub point_on_link: [f64; 2],
    /// Unit normal pointing from the link towards the obstacle (world frame).
    pub normal: [f64; 2],
}

/// An arm among convex obstacles: the geometric ground truth of the distance to collision.
#[derive(Debug, Clone)]
pub struct Scene {
    arm: Arm,
    obstacles: Vec<Obstacle>,
    link_shapes: Vec<Cuboid>,
}

impl Scene {
    /// Puts `arm` among `obstacles`.
    pub fn new(arm: Arm, obstacles: Vec<Obstacle>) -> Self {
        let link_shapes = arm
            .links()
            .iter()
            .map(|l| Cuboid::new(Vector::new(l.length / 2.0, l.width / 2.0)))
            .collect();
        Self {
            arm,
            obstacles,
            link_shapes,
        }
    }

    /// The largest absolute signed distance a reading of this scene can be
    /// ([`ranges::max_label`](crate::ranges::max_label)): labels beyond it are refused.
    pub fn max_label(&self) -> f64 {
        let farthest = self
            .obstacles
            .iter()
            .flat_map(|o| o.vertices())
            .map(|v| v[0].hypot(v[1]))
            .reduce(f64::max);
        let widest = self.arm.links().iter().map(|l| l.width).fold(0.0, f64::max);
        crate::ranges::max_label(self.arm.reach(), widest, farthest)
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The obstacles.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// The nearest link/obstacle pair at `q`, or `None` when there are no obstacles.
    ///
    /// `q` must have one angle per joint (see [`Arm::check_configuration`]).
    pub fn closest(&self, q: &[f64]) -> Option<Closest> {
        let poses = self.arm.link_poses(q);
        let mut best: Option<Closest> = None;
        let identity = Pose::IDENTITY;
        for (link, ((centre, angle), cuboid)) in poses.iter().zip(&self.link_shapes).enumerate() {
            let pose = Pose::new(Vector::new(centre[0], centre[1]), *angle);
            for (obstacle, obs) in self.obstacles.iter().enumerate() {
                let found = query::contact(&pose, cuboid, &identity, &obs.shape, f64::MAX)
                    .ok()
                    .flatten();
                let Some(c) = found else { continue };
                if best.is_none_or(|b| c.dist < b.distance) {
                    best = Some(Closest {
                        distance: c.dist,
                        link,
                        obstacle,
                        point_on_link: [c.point1.x, c.point1.y],
                        normal: [c.normal1.x, c.normal1.y],
                    });
                }
            }
        }
        best
    }

    /// The signed distance `d_R(q)`; `+inf` when there are no obstacles.
    pub fn signed_distance(&self, q: &[f64]) -> f64 {
        self.closest(q).map_or(f64::INFINITY, |c| c.distance)
    }

    /// The signed distance and its gradient with respect to the joint angles, from the contact
    /// normal through the link Jacobian: moving the witness point on link `i` along the normal
    /// towards the obstacle shrinks the distance, so `d d / d q_j = -n . (R90 (p - p_j))` for
    /// the joints `j <= i` that move link `i`. The gradient is exact wherever the nearest pair is
    /// unique and the witness is not at a vertex-vertex switch.
    pub fn signed_distance_gradient(&self, q: &[f64]) -> (f64, Vec<f64>) {
        let n = self.arm.dof();
        let Some(c) = self.closest(q) else {
            return (f64::INFINITY, vec![0.0; n]);
        };
        let joints = self.arm.joint_positions(q);
        let mut grad = vec![0.0; n];
        for (j, g) in grad.iter_mut().enumerate().take(c.link + 1) {
            let pivot = joints[j];
            let (dx, dy) = (c.point_on_link[0] - pivot[0], c.point_on_link[1] - pivot[1]);
            // velocity of the witness point for a unit rate of joint j
            let (vx, vy) = (-dy, dx);
            *g = -(c.normal[0] * vx + c.normal[1] * vy);
        }
        (c.distance, grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Link;
    use approx::assert_relative_eq;

    fn square(index: usize, x0: f64, y0: f64, side: f64) -> Obstacle {
        Obstacle::rectangle(index, [x0 + side / 2.0, y0 + side / 2.0], [side / 2.0; 2]).unwrap()
    }

    fn one_link() -> Arm {
        Arm::new(
            vec![Link {
                length: 2.0,
                width: 0.2,
            }],
            None,
        )
        .unwrap()
    }

    #[test]
    fn apart() {
        let scene = Scene::new(one_link(), vec![square(0, 3.0, -0.5, 1.0)]);
        // the link spans x in [0, 2]: 1.0 to the square's left face
        assert_relative_eq!(scene.signed_distance(&[0.0]), 1.0, epsilon = 1e-9);
        // pointing straight up: the link's right face x = 0.1 faces the square's left face
        let d = scene.signed_distance(&[std::f64::consts::FRAC_PI_2]);
        assert_relative_eq!(d, 2.9, epsilon = 1e-9);
        // pointing down-left: the nearest pair is the link's base corner and the square
        let d = scene.signed_distance(&[std::f64::consts::PI]);
        assert_relative_eq!(d, 3.0, epsilon = 1e-9);
    }

    #[test]
    fn touching() {
        let scene = Scene::new(one_link(), vec![square(0, 2.0, 0.1, 1.0)]);
        assert_relative_eq!(scene.signed_distance(&[0.0]), 0.0, epsilon = 1e-9);
    }

    #[test]
    fn overlapping_with_known_depth() {
        // the link's top face is y = 0.1; the square's bottom is y = 0.05 and it spans x in
        // [1, 1.5], so the shallowest way out is 0.05 along y
        let scene = Scene::new(one_link(), vec![square(0, 1.0, 0.05, 0.5)]);
        assert_relative_eq!(scene.signed_distance(&[0.0]), -0.05, epsilon = 1e-9);
        // a deep overlap: the link tip (x = 2) sits 0.3 into a square whose left face is x = 1.7
        let scene = Scene::new(one_link(), vec![square(0, 1.7, -1.0, 2.0)]);
        assert_relative_eq!(scene.signed_distance(&[0.0]), -0.3, epsilon = 1e-9);
    }

    #[test]
    fn several_obstacles_take_the_minimum() {
        let scene = Scene::new(
            one_link(),
            vec![square(0, 5.0, -0.5, 1.0), square(1, 2.5, -0.5, 1.0)],
        );
        let c = scene.closest(&[0.0]).unwrap();
        assert_relative_eq!(c.distance, 0.5, epsilon = 1e-9);
        assert_eq!(c.obstacle, 1);
        assert!(Scene::new(one_link(), vec![])
            .signed_distance(&[0.0])
            .is_infinite());
    }

    #[test]
    fn gradient_matches_central_differences() {
        let arm = Arm::uniform(4, 1.0, 0.2).unwrap();
        let obs = Obstacle::new(0, vec![[2.0, 1.0], [3.0, 1.2], [2.6, 2.4], [1.8, 2.0]]).unwrap();
        let scene = Scene::new(arm, vec![obs]);
        let q = [0.2, 0.3, -0.4, 0.5];
        let (d, g) = scene.signed_distance_gradient(&q);
        assert!(d > 0.0);
        let h = 1e-6;
        for j in 0..4 {
            let (mut qp, mut qm) = (q, q);
            qp[j] += h;
            qm[j] -= h;
            let fd = (scene.signed_distance(&qp) - scene.signed_distance(&qm)) / (2.0 * h);
            assert_relative_eq!(g[j], fd, epsilon = 1e-5);
        }
    }

    #[test]
    fn validation_names_the_reason() {
        let err = |v: Vec<[f64; 2]>| Obstacle::new(4, v).unwrap_err().to_string();
        assert!(err(vec![[0.0, 0.0], [1.0, 0.0]]).contains("at least 3"));
        assert!(err(vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]).contains("area"));
        let dart = vec![[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [1.0, 2.0]];
        let e = err(dart);
        assert!(e.contains("obstacle 4") && e.contains("convex"), "{e}");
        assert!(err(vec![[0.0, 0.0], [1.0, f64::NAN], [0.0, 1.0]]).contains("finite"));
        let star = vec![
            [0.0, 1.0],
            [0.59, -0.81],
            [-0.95, 0.31],
            [0.95, 0.31],
            [-0.59, -0.81],
        ];
        assert!(err(star).contains("convex"));
        // clockwise is accepted
        assert!(Obstacle::new(0, vec![[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]).is_ok());
    }
}
