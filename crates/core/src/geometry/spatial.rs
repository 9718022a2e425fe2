//! Obstacles in 3D and the exact signed distance between a [`SpatialRobot`] and them, and
//! between the robot's own links.
//!
//! Obstacles follow MoveIt's `SolidPrimitive` and `Pose`: a box by its full edge lengths, a
//! cylinder or capsule along the pose's z with its full height, a quaternion `[x, y, z, w]`.
//! A point cloud is a set of spheres held in parry's bounding-volume hierarchy, so that its
//! distance visits the points near the robot, not every point.
//!
//! A pair's signed distance is parry's distance when the shapes are apart and minus the
//! penetration depth (its `contact` with no prediction) when they overlap. The minimum over
//! pairs is searched branch and bound: a pair is computed only when the distance between the
//! two shapes' bounding boxes is below the best distance found so far.

use crate::error::{CoreError, Result};
use crate::ranges::{MAX_COORDINATE, MAX_OBSTACLES};
use crate::robot::spatial::shapes::{self, Primitive, MAX_MESH_VERTICES};
use crate::robot::spatial::{Kinematics, SpatialRobot};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::{Pose as Pose3, Rot3, Vector as Vec3};
use parry3d_f64::query;
use parry3d_f64::shape::{Ball, Compound, Shape, SharedShape};
use std::sync::Arc;

/// The most points of one point cloud.
pub const MAX_CLOUD_POINTS: usize = 1_000_000;

/// An obstacle's shape as the contract describes it.
#[derive(Debug, Clone, PartialEq)]
pub enum SolidShape {
    /// Full edge lengths `[x, y, z]`.
    Box([f64; 3]),
    /// Along the pose's z; `height` the full length.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Full height.
        height: f64,
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// Along the pose's z; `height` the length between the caps' centres.
    Capsule {
        /// Radius.
        radius: f64,
        /// Length of the axis segment.
        height: f64,
    },
    /// The convex hull of these points (in the pose's frame).
    Convex(Vec<[f64; 3]>),
    /// A point cloud: a sphere of `radius` at every position.
    Points {
        /// The points (in the pose's frame).
        positions: Vec<[f64; 3]>,
        /// Radius of every point's sphere (`>= 0`).
        radius: f64,
    },
}

impl SolidShape {
    /// The name used in the API.
    pub fn kind(&self) -> &'static str {
        match self {
            SolidShape::Box(_) => "box",
            SolidShape::Cylinder { .. } => "cylinder",
            SolidShape::Sphere { .. } => "sphere",
            SolidShape::Capsule { .. } => "capsule",
            SolidShape::Convex(_) => "convex",
            SolidShape::Points { .. } => "points",
        }
    }
}

/// A validated obstacle in the world frame.
#[derive(Clone)]
pub struct SolidObstacle {
    pose: Pose3,
    shape: SharedShape,
    aabb: Aabb,
    kind: &'static str,
}

impl std::fmt::Debug for SolidObstacle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SolidObstacle")
            .field("kind", &self.kind)
            .field("pose", &self.pose)
            .field("aabb", &self.aabb)
            .finish()
    }
}

/// A pose from a position and a quaternion `[x, y, z, w]` (normalised; a zero one refused).
pub fn pose_from(position: [f64; 3], orientation: [f64; 4]) -> std::result::Result<Pose3, String> {
    if position
        .iter()
        .any(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE))
    {
        return Err(format!(
            "position must be finite and within +-{MAX_COORDINATE:e}"
        ));
    }
    if orientation.iter().any(|x| !x.is_finite()) {
        return Err("orientation must be finite".into());
    }
    let [x, y, z, w] = orientation;
    let norm = (x * x + y * y + z * z + w * w).sqrt();
    if !(norm > 1e-9 && norm <= 1e6) {
        return Err(format!(
            "orientation [x, y, z, w] must be a non-zero quaternion, got norm {norm}"
        ));
    }
    let rotation = Rot3::from_xyzw(x / norm, y / norm, z / norm, w / norm);
    Ok(Pose3::from_parts(Vec3::from_array(position), rotation))
}

impl SolidObstacle {
    /// Validates obstacle number `index`: `shape` placed at `pose` (the world frame is the
    /// robot's root link's).
    pub fn new(index: usize, shape: &SolidShape, pose: Pose3) -> Result<Self> {
        let fail = |reason: String| CoreError::InvalidObstacle { index, reason };
        let (shape_, offset) = match shape {
            SolidShape::Box(size) => prim(Primitive::Box(*size)),
            SolidShape::Cylinder { radius, height } => prim(Primitive::Cylinder {
                radius: *radius,
                length: *height,
            }),
            SolidShape::Sphere { radius } => prim(Primitive::Sphere(*radius)),
            SolidShape::Capsule { radius, height } => prim(Primitive::Capsule {
                radius: *radius,
                length: *height,
            }),
            SolidShape::Convex(points) => {
                let pts: Vec<Vec3> = points.iter().map(|p| Vec3::from_array(*p)).collect();
                shapes::convex_hull(&pts).map(|(s, _)| (s, Pose3::IDENTITY))
            }
            SolidShape::Points { positions, radius } => cloud(positions, *radius),
        }
        .map_err(fail)?;
        let pose = pose * offset;
        let aabb = shape_.compute_aabb(&pose);
        Ok(Self {
            pose,
            shape: shape_,
            aabb,
            kind: shape.kind(),
        })
    }

    /// The shape's name in the API.
    pub fn kind(&self) -> &'static str {
        self.kind
    }

    /// The world-frame bounding box.
    pub fn aabb(&self) -> &Aabb {
        &self.aabb
    }

    /// Its pose in the world frame (the primitive's axis convention folded in: parry's).
    pub fn pose(&self) -> &Pose3 {
        &self.pose
    }

    /// Its surface in the world frame (see [`surface`]); `None` for a point cloud.
    pub fn surface(&self) -> Option<Surface> {
        let mut s = surface(&*self.shape)?;
        for v in &mut s.vertices {
            *v = (self.pose * Vec3::from_array(*v)).to_array();
        }
        Some(s)
    }

    /// A point cloud's sphere centres in the world frame and their radius; `None` for a solid.
    pub fn cloud(&self) -> Option<(Vec<[f64; 3]>, f64)> {
        let compound = self.shape.as_compound()?;
        let radius = compound
            .shapes()
            .first()
            .and_then(|(_, s)| s.as_ball())
            .map_or(0.0, |b| b.radius);
        let centres = compound
            .shapes()
            .iter()
            .map(|(p, _)| (self.pose * *p).translation.to_array())
            .collect();
        Some((centres, radius))
    }

    /// How many pair evaluations this obstacle counts for in a cost estimate: 1, or for a
    /// point cloud the depth of its hierarchy, `1 + log2(points)`.
    pub fn evaluation_weight(&self) -> u64 {
        match self.shape.as_compound() {
            Some(c) => 1 + (c.shapes().len().max(1) as f64).log2().ceil() as u64,
            None => 1,
        }
    }
}

fn prim(p: Primitive) -> std::result::Result<(SharedShape, Pose3), String> {
    shapes::primitive(p).map(|(s, offset, _)| (s, offset))
}

fn cloud(positions: &[[f64; 3]], radius: f64) -> std::result::Result<(SharedShape, Pose3), String> {
    if positions.is_empty() || positions.len() > MAX_CLOUD_POINTS {
        return Err(format!(
            "a point cloud needs 1 to {MAX_CLOUD_POINTS} points, got {}",
            positions.len()
        ));
    }
    if !(radius.is_finite() && (0.0..=MAX_COORDINATE).contains(&radius)) {
        return Err(format!("points radius must be >= 0, got {radius}"));
    }
    if positions
        .iter()
        .flatten()
        .any(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE))
    {
        return Err(format!(
            "point coordinates must be finite and within +-{MAX_COORDINATE:e}"
        ));
    }
    let ball = SharedShape::new(Ball::new(radius));
    let parts = positions
        .iter()
        .map(|p| (Pose3::from_translation(Vec3::from_array(*p)), ball.clone()))
        .collect();
    Ok((SharedShape::new(Compound::new(parts)), Pose3::IDENTITY))
}

/// The exact signed distance of two shapes: the separation when apart, minus the penetration
/// depth when they overlap.
fn pair_distance(p1: &Pose3, g1: &dyn Shape, p2: &Pose3, g2: &dyn Shape) -> f64 {
    let apart = query::distance(p1, g1, p2, g2).map_or(f64::INFINITY, |d| d.distance);
    if apart > 0.0 {
        return apart;
    }
    match query::contact(p1, g1, p2, g2, 0.0) {
        Ok(Some(c)) => c.dist.min(0.0),
        _ => 0.0,
    }
}

/// The witness point on the first shape and the unit normal from it towards the second, for
/// two shapes at signed distance `d`.
fn witness(p1: &Pose3, g1: &dyn Shape, p2: &Pose3, g2: &dyn Shape, d: f64) -> Option<(Vec3, Vec3)> {
    let prediction = d.max(0.0) * (1.0 + 1e-9) + 1e-12;
    match query::contact(p1, g1, p2, g2, prediction) {
        Ok(Some(c)) => Some((c.point1, c.normal1)),
        _ => None,
    }
}

/// The distance between two boxes (0 when they overlap): a lower bound of the distance
/// between any shapes inside them.
#[inline]
fn box_gap(a: &Aabb, b: &Aabb) -> f64 {
    let gap = (a.mins - b.maxs).max(b.mins - a.maxs).max(Vec3::ZERO);
    gap.length()
}

/// Whether a pair whose bounding boxes are `gap` apart cannot come nearer than `bound`: a
/// positive gap bounds the pair's distance from below; boxes that overlap bound nothing (the
/// shapes may penetrate deeper than the best pair so far).
#[inline]
fn cannot_beat(gap: f64, bound: f64) -> bool {
    gap > 0.0 && gap >= bound
}

/// The pair of shapes that is nearest, found by [`SpatialScene::nearest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// The signed distance.
    pub distance: f64,
    /// Index of the robot's collision shape.
    pub shape: usize,
    /// Index of the obstacle (for self-distance: of the other robot shape).
    pub other: usize,
}

/// A 3D robot among 3D obstacles.
#[derive(Debug, Clone)]
pub struct SpatialScene {
    robot: Arc<SpatialRobot>,
    obstacles: Vec<SolidObstacle>,
}

impl SpatialScene {
    /// Puts `robot` among `obstacles` (at most [`MAX_OBSTACLES`]).
    pub fn new(robot: Arc<SpatialRobot>, obstacles: Vec<SolidObstacle>) -> Result<Self> {
        if obstacles.len() > MAX_OBSTACLES {
            return Err(CoreError::InvalidArgument(format!(
                "at most {MAX_OBSTACLES} obstacles, got {}",
                obstacles.len()
            )));
        }
        Ok(Self { robot, obstacles })
    }

    /// The robot.
    pub fn robot(&self) -> &Arc<SpatialRobot> {
        &self.robot
    }

    /// The obstacles.
    pub fn obstacles(&self) -> &[SolidObstacle] {
        &self.obstacles
    }

    /// The farthest any obstacle reaches from the world origin (`None` without obstacles).
    pub fn farthest_obstacle(&self) -> Option<f64> {
        self.obstacles
            .iter()
            .map(|o| o.aabb.mins.abs().max(o.aabb.maxs.abs()).length())
            .reduce(f64::max)
    }

    /// The nearest robot-shape/obstacle pair at the poses `k` holds (filled by
    /// [`SpatialRobot::place`]); `None` without obstacles.
    pub fn nearest(&self, k: &Kinematics) -> Option<Nearest> {
        let shapes = self.robot.shapes();
        let mut best: Option<Nearest> = None;
        for (s, (shape, pose)) in shapes.iter().zip(&k.shapes).enumerate() {
            let aabb = shape.shape.compute_aabb(pose);
            for (o, obstacle) in self.obstacles.iter().enumerate() {
                let bound = best.map_or(f64::INFINITY, |b| b.distance);
                if cannot_beat(box_gap(&aabb, &obstacle.aabb), bound) {
                    continue;
                }
                let d = pair_distance(pose, &*shape.shape, &obstacle.pose, &*obstacle.shape);
                if d < bound {
                    best = Some(Nearest {
                        distance: d,
                        shape: s,
                        other: o,
                    });
                }
            }
        }
        best
    }

    /// The nearest pair of robot shapes on links checked for self-collision; `None` when no
    /// pair is checked.
    pub fn nearest_self(&self, k: &Kinematics) -> Option<Nearest> {
        let shapes = self.robot.shapes();
        let aabbs: Vec<Aabb> = shapes
            .iter()
            .zip(&k.shapes)
            .map(|(s, p)| s.shape.compute_aabb(p))
            .collect();
        let mut best: Option<Nearest> = None;
        for &(a, b) in self.robot.self_pairs() {
            for (i, si) in shapes.iter().enumerate().filter(|(_, s)| s.link == a) {
                for (j, sj) in shapes.iter().enumerate().filter(|(_, s)| s.link == b) {
                    let bound = best.map_or(f64::INFINITY, |n| n.distance);
                    if cannot_beat(box_gap(&aabbs[i], &aabbs[j]), bound) {
                        continue;
                    }
                    let d = pair_distance(&k.shapes[i], &*si.shape, &k.shapes[j], &*sj.shape);
                    if d < bound {
                        best = Some(Nearest {
                            distance: d,
                            shape: i,
                            other: j,
                        });
                    }
                }
            }
        }
        best
    }

    /// The signed distance at `q`; `+inf` without obstacles.
    pub fn signed_distance(&self, q: &[f64], k: &mut Kinematics) -> f64 {
        self.robot.place(q, k);
        self.nearest(k).map_or(f64::INFINITY, |n| n.distance)
    }

    /// The smallest signed distance between links checked for self-collision at `q`; `+inf`
    /// when no pair is checked.
    pub fn self_distance(&self, q: &[f64], k: &mut Kinematics) -> f64 {
        self.robot.place(q, k);
        self.nearest_self(k).map_or(f64::INFINITY, |n| n.distance)
    }

    /// The signed distance at `q` and its gradient in joint space: `-n . J(p)` for the
    /// witness point `p` on the nearest robot shape and the unit normal `n` towards the
    /// obstacle (exact wherever the nearest pair is unique).
    pub fn signed_distance_gradient(&self, q: &[f64], k: &mut Kinematics) -> (f64, Vec<f64>) {
        let dof = self.robot.dof();
        self.robot.place(q, k);
        let Some(n) = self.nearest(k) else {
            return (f64::INFINITY, vec![0.0; dof]);
        };
        let shape = &self.robot.shapes()[n.shape];
        let obstacle = &self.obstacles[n.other];
        let mut grad = vec![0.0; dof];
        let found = witness(
            &k.shapes[n.shape],
            &*shape.shape,
            &obstacle.pose,
            &*obstacle.shape,
            n.distance,
        );
        if let Some((p, normal)) = found {
            let mut jac = vec![0.0; 3 * dof];
            self.robot
                .point_jacobian_into(&k.links, shape.link, p, &mut jac);
            for (j, g) in grad.iter_mut().enumerate() {
                *g = -(0..3).map(|c| normal[c] * jac[c * dof + j]).sum::<f64>();
            }
        }
        (n.distance, grad)
    }

    /// The self-distance at `q` and its gradient: both witness points move, so
    /// `-n . J_a(p_a) + n . J_b(p_b)` with `n` from link `a`'s shape towards link `b`'s.
    pub fn self_distance_gradient(&self, q: &[f64], k: &mut Kinematics) -> (f64, Vec<f64>) {
        let dof = self.robot.dof();
        self.robot.place(q, k);
        let Some(n) = self.nearest_self(k) else {
            return (f64::INFINITY, vec![0.0; dof]);
        };
        let shapes = self.robot.shapes();
        let (a, b) = (&shapes[n.shape], &shapes[n.other]);
        let (pa, pb) = (&k.shapes[n.shape], &k.shapes[n.other]);
        let mut grad = vec![0.0; dof];
        let prediction = n.distance.max(0.0) * (1.0 + 1e-9) + 1e-12;
        if let Ok(Some(c)) = query::contact(pa, &*a.shape, pb, &*b.shape, prediction) {
            let (mut ja, mut jb) = (vec![0.0; 3 * dof], vec![0.0; 3 * dof]);
            self.robot
                .point_jacobian_into(&k.links, a.link, c.point1, &mut ja);
            self.robot
                .point_jacobian_into(&k.links, b.link, c.point2, &mut jb);
            for (j, g) in grad.iter_mut().enumerate() {
                *g = (0..3)
                    .map(|r| c.normal1[r] * (jb[r * dof + j] - ja[r * dof + j]))
                    .sum::<f64>();
            }
        }
        (n.distance, grad)
    }
}

/// A shape's surface as triangles, for drawing: vertices in the shape's frame and, per
/// triangle, three indices into them.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    /// The vertices.
    pub vertices: Vec<[f64; 3]>,
    /// Three vertex indices per triangle.
    pub triangles: Vec<[u32; 3]>,
}

/// Subdivisions of a round surface around its axis (and from pole to pole): enough for a
/// smooth outline on a page, few enough to redraw hundreds of shapes per frame.
const ROUND_SUBDIVISIONS: u32 = 20;

/// The surface of a convex shape (a box, cylinder, capsule, sphere or convex hull, in parry's
/// frame of the shape); `None` for anything else (a point cloud's compound).
pub fn surface(shape: &dyn Shape) -> Option<Surface> {
    let (vertices, triangles) = if let Some(c) = shape.as_cuboid() {
        c.to_trimesh()
    } else if let Some(b) = shape.as_ball() {
        b.to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS / 2)
    } else if let Some(c) = shape.as_cylinder() {
        c.to_trimesh(ROUND_SUBDIVISIONS)
    } else if let Some(c) = shape.as_capsule() {
        c.to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS / 2)
    } else if let Some(c) = shape.as_convex_polyhedron() {
        c.to_trimesh()
    } else {
        return None;
    };
    Some(Surface {
        vertices: vertices.iter().map(|v| v.to_array()).collect(),
        triangles,
    })
}

/// The nearest pair's witness point on the robot's shape and the unit normal from it towards
/// the obstacle, in the world frame, at the poses `k` holds (`None` where contact finds none).
pub fn witness_of(
    scene: &SpatialScene,
    k: &Kinematics,
    n: &Nearest,
) -> Option<([f64; 3], [f64; 3])> {
    let shape = scene.robot.shapes().get(n.shape)?;
    let obstacle = scene.obstacles.get(n.other)?;
    let pose = k.shapes.get(n.shape)?;
    witness(
        pose,
        &*shape.shape,
        &obstacle.pose,
        &*obstacle.shape,
        n.distance,
    )
    .map(|(p, normal)| (p.to_array(), normal.to_array()))
}

/// The most vertices a `convex` obstacle may have (the same bound as a mesh's).
pub const MAX_CONVEX_POINTS: usize = MAX_MESH_VERTICES;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::spatial::UrdfOptions;
    use approx::assert_relative_eq;
    use std::collections::BTreeMap;

    /// A one-joint robot: a sphere of radius 0.1 at the end of a 1 m arm turning about z.
    fn ball_on_a_stick() -> Arc<SpatialRobot> {
        let urdf = r#"<robot name="stick">
          <link name="base"/>
          <link name="arm"><collision><origin xyz="1 0 0"/><geometry><sphere radius="0.1"/></geometry></collision></link>
          <joint name="turn" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
            <limit lower="-3.1" upper="3.1" effort="1" velocity="1"/></joint>
        </robot>"#;
        Arc::new(SpatialRobot::from_urdf(urdf, &BTreeMap::new(), &UrdfOptions::default()).unwrap())
    }

    fn scene(obstacles: Vec<(SolidShape, Pose3)>) -> SpatialScene {
        let obstacles = obstacles
            .iter()
            .enumerate()
            .map(|(i, (s, p))| SolidObstacle::new(i, s, *p).unwrap())
            .collect();
        SpatialScene::new(ball_on_a_stick(), obstacles).unwrap()
    }

    fn at(x: f64, y: f64, z: f64) -> Pose3 {
        Pose3::from_translation(Vec3::new(x, y, z))
    }

    #[test]
    fn surfaces_clouds_and_witnesses_are_in_the_world_frame() {
        let s = scene(vec![
            (SolidShape::Box([0.2, 0.4, 0.6]), at(2.0, 0.0, 0.0)),
            (
                SolidShape::Points {
                    positions: vec![[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
                    radius: 0.05,
                },
                at(0.0, 0.0, 1.0),
            ),
        ]);
        let surface = s.obstacles()[0].surface().unwrap();
        assert_eq!(surface.vertices.len(), 8);
        assert_eq!(surface.triangles.len(), 12);
        for v in &surface.vertices {
            assert_relative_eq!((v[0] - 2.0).abs(), 0.1, epsilon = 1e-12);
            assert_relative_eq!(v[1].abs(), 0.2, epsilon = 1e-12);
            assert_relative_eq!(v[2].abs(), 0.3, epsilon = 1e-12);
        }
        assert!(s.obstacles()[1].surface().is_none());
        let (centres, radius) = s.obstacles()[1].cloud().unwrap();
        assert_eq!(centres, vec![[0.0, 0.0, 1.0], [0.0, 1.0, 1.0]]);
        assert_eq!(radius, 0.05);
        assert!(s.obstacles()[0].cloud().is_none());
        // the ball at (1, 0, 0) is nearest the box's face at x = 1.9: the witness is on the
        // ball, the normal along +x
        let mut k = Kinematics::new(s.robot());
        s.robot().place(&[0.0], &mut k);
        let n = s.nearest(&k).unwrap();
        assert_eq!(n.other, 0);
        assert_relative_eq!(n.distance, 0.8, epsilon = 1e-9);
        let (point, normal) = witness_of(&s, &k, &n).unwrap();
        assert_relative_eq!(point[0], 1.1, epsilon = 1e-9);
        assert_relative_eq!(normal[0], 1.0, epsilon = 1e-9);
    }

    fn d(scene: &SpatialScene, q: f64) -> f64 {
        scene.signed_distance(&[q], &mut Kinematics::new(scene.robot()))
    }

    #[test]
    fn the_deepest_of_several_penetrations_is_found() {
        // a thin slab grazing the sphere comes first; a big box holding its centre second
        let s = scene(vec![
            (SolidShape::Box([0.02, 1.0, 1.0]), at(1.09, 0.0, 0.0)),
            (SolidShape::Box([1.0, 1.0, 1.0]), at(1.3, 0.0, 0.0)),
        ]);
        // the centre (1, 0, 0) is 0.2 inside the big box's face at x = 0.8
        assert_relative_eq!(d(&s, 0.0), -0.2 - 0.1, epsilon = 1e-9);
    }

    #[test]
    fn sphere_against_a_box_matches_the_closed_form() {
        // a box of half extents 0.2 centred at (2, 0, 0): the sphere's centre at (1, 0, 0)
        let s = scene(vec![(SolidShape::Box([0.4, 0.4, 0.4]), at(2.0, 0.0, 0.0))]);
        assert_relative_eq!(d(&s, 0.0), 2.0 - 0.2 - 1.0 - 0.1, epsilon = 1e-9);
        // turned by 90 degrees the centre is at (0, 1, 0): distance to the box's corner region
        let expected = ((2.0f64 - 0.2).powi(2) + (1.0f64 - 0.2).powi(2)).sqrt() - 0.1;
        assert_relative_eq!(d(&s, std::f64::consts::FRAC_PI_2), expected, epsilon = 1e-9);
        // overlapping: a box whose face is at x = 1.05 cuts 0.05 into the sphere
        let s = scene(vec![(SolidShape::Box([0.4, 4.0, 4.0]), at(1.25, 0.0, 0.0))]);
        assert_relative_eq!(d(&s, 0.0), -0.05, epsilon = 1e-9);
    }

    #[test]
    fn cylinders_stand_along_their_pose_z_and_rotate_with_it() {
        // a cylinder of radius 0.3 standing at (0, 2, 0): the sphere at (0, 1, 0) is 0.6 away
        let cyl = SolidShape::Cylinder {
            radius: 0.3,
            height: 1.0,
        };
        let s = scene(vec![(cyl.clone(), at(0.0, 2.0, 0.0))]);
        assert_relative_eq!(d(&s, std::f64::consts::FRAC_PI_2), 0.6, epsilon = 1e-7);
        // laid along x by a quarter turn about y ([x, y, z, w]): its end cap at x = 0.5
        let half = std::f64::consts::FRAC_PI_4;
        let pose = pose_from([0.0, 0.0, 0.0], [0.0, half.sin(), 0.0, half.cos()]).unwrap();
        let s = scene(vec![(cyl, pose)]);
        assert_relative_eq!(d(&s, 0.0), 1.0 - 0.5 - 0.1, epsilon = 1e-7);
    }

    #[test]
    fn a_point_cloud_is_as_near_as_its_nearest_point() {
        let positions: Vec<[f64; 3]> = (0..2000)
            .map(|i| {
                let t = i as f64 * 0.37;
                [2.0 + t.cos(), 1.5 * t.sin(), 0.3 * (2.0 * t).cos()]
            })
            .collect();
        let radius = 0.01;
        let s = scene(vec![(
            SolidShape::Points {
                positions: positions.clone(),
                radius,
            },
            Pose3::IDENTITY,
        )]);
        for q in [0.0f64, 0.4, 1.2, -2.0] {
            let centre = Vec3::new(q.cos(), q.sin(), 0.0);
            let brute = positions
                .iter()
                .map(|p| (Vec3::from_array(*p) - centre).length() - 0.1 - radius)
                .fold(f64::INFINITY, f64::min);
            assert_relative_eq!(d(&s, q), brute, epsilon = 1e-9);
        }
    }

    #[test]
    fn capsules_convex_hulls_and_the_nearest_of_several() {
        let capsule = SolidShape::Capsule {
            radius: 0.1,
            height: 2.0,
        };
        let hull = SolidShape::Convex(vec![
            [0.0, 0.0, 0.0],
            [0.5, 0.0, 0.0],
            [0.0, 0.5, 0.0],
            [0.0, 0.0, 0.5],
        ]);
        // at q = 0 the capsule's axis (x = 1.5) is 0.5 from the sphere's centre, so 0.3 apart;
        // the tetrahedron's vertex (0.5, 0, 0) is 0.4 from the sphere's surface
        let s = scene(vec![(capsule, at(1.5, 0.0, 0.0)), (hull, Pose3::IDENTITY)]);
        assert_relative_eq!(d(&s, 0.0), 0.3, epsilon = 1e-7);
    }

    #[test]
    fn bad_obstacles_name_their_reason() {
        let e = |s: SolidShape| {
            SolidObstacle::new(3, &s, Pose3::IDENTITY)
                .unwrap_err()
                .to_string()
        };
        assert!(e(SolidShape::Box([0.1, 0.0, 0.1])).contains("box size y"));
        assert!(e(SolidShape::Sphere { radius: f64::NAN }).contains("radius"));
        let flat = SolidShape::Convex(vec![
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
        ]);
        assert!(e(flat).contains("degenerate"));
        assert!(e(SolidShape::Points {
            positions: vec![],
            radius: 0.1
        })
        .contains("1 to"));
        assert!(pose_from([0.0; 3], [0.0; 4])
            .unwrap_err()
            .contains("non-zero quaternion"));
        let p = pose_from([1.0, 2.0, 3.0], [0.0, 0.0, 2.0, 0.0]).unwrap();
        assert_relative_eq!((p.rotation * Vec3::X).x, -1.0, epsilon = 1e-12);
    }

    #[test]
    fn gradients_match_central_differences() {
        let s = scene(vec![
            (SolidShape::Box([0.4, 0.4, 0.4]), at(1.2, 1.1, 0.05)),
            (SolidShape::Sphere { radius: 0.2 }, at(-1.0, 1.2, 0.0)),
        ]);
        let mut k = Kinematics::new(s.robot());
        for q in [0.1, 0.5, 2.0, 2.5] {
            let (value, g) = s.signed_distance_gradient(&[q], &mut k);
            let h = 1e-6;
            let fd = (d(&s, q + h) - d(&s, q - h)) / (2.0 * h);
            assert_relative_eq!(value, d(&s, q), epsilon = 1e-12);
            assert_relative_eq!(g[0], fd, epsilon = 1e-5);
        }
    }
}
