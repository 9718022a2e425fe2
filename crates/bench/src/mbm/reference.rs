//! An independent signed distance for a robot made of spheres: its own forward kinematics
//! (urdf-rs and nalgebra, none of the core's code) and closed forms of a sphere against a box,
//! a cylinder and a sphere. The core's exact geometry is checked against it.

use crate::measure::best_time;
use crate::BenchError;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::math::{Pose as Pose3, Rot3, Vector as Vec3};
use parry3d_f64::query;
use parry3d_f64::shape::{Ball, Cuboid, Cylinder, SharedShape};
use serde_json::Value;
use std::collections::BTreeMap;
use std::time::Duration;

/// An obstacle in closed form.
#[derive(Debug, Clone)]
enum Solid {
    Box { half: Vector3<f64> },
    Cylinder { radius: f64, half_height: f64 },
    Sphere { radius: f64 },
}

/// A robot of spheres among solids, by hand.
#[derive(Debug, Clone)]
pub struct Reference {
    robot: urdf_rs::Robot,
    /// The configuration's joints, in order.
    joints: Vec<String>,
    /// Spheres per link: centre in the link frame, radius.
    spheres: BTreeMap<String, Vec<(Vector3<f64>, f64)>>,
    /// Each obstacle's inverse pose and shape.
    obstacles: Vec<(Isometry3<f64>, Solid)>,
    /// The same obstacles as parry shapes at their poses, for the cost floor.
    parry: Vec<(Pose3, SharedShape)>,
}

impl Reference {
    /// The robot of `urdf` (sphere collisions only), its configuration over `joints`, among
    /// the contract's `obstacles`.
    pub fn new(urdf: &str, joints: &[String], obstacles: &[Value]) -> Result<Self, BenchError> {
        let robot = urdf_rs::read_from_string(urdf)?;
        let mut spheres = BTreeMap::new();
        for link in &robot.links {
            let mut own = Vec::new();
            for c in &link.collision {
                match c.geometry {
                    urdf_rs::Geometry::Sphere { radius } => {
                        own.push((Vector3::from(*c.origin.xyz), radius))
                    }
                    ref g => return Err(format!("{}: not a sphere: {g:?}", link.name).into()),
                }
            }
            spheres.insert(link.name.clone(), own);
        }
        let obstacles = obstacles
            .iter()
            .map(solid)
            .collect::<Result<Vec<_>, BenchError>>()?;
        let parry = obstacles
            .iter()
            .map(|(i, s)| parry_shape(&i.inverse(), s))
            .collect();
        Ok(Self {
            robot,
            joints: joints.to_vec(),
            spheres,
            obstacles,
            parry,
        })
    }

    /// Every link's pose at `q` (joints off the configuration at 0, mimics followed).
    fn link_poses(&self, q: &[f64]) -> BTreeMap<String, Isometry3<f64>> {
        let value = |name: &str| -> f64 {
            self.joints
                .iter()
                .position(|j| j == name)
                .map_or(0.0, |i| q[i])
        };
        let children: BTreeMap<&str, Vec<&urdf_rs::Joint>> =
            self.robot.joints.iter().fold(BTreeMap::new(), |mut m, j| {
                m.entry(j.parent.link.as_str()).or_default().push(j);
                m
            });
        let is_child: Vec<&str> = self
            .robot
            .joints
            .iter()
            .map(|j| j.child.link.as_str())
            .collect();
        let root = self
            .robot
            .links
            .iter()
            .find(|l| !is_child.contains(&l.name.as_str()))
            .expect("a root link");
        let mut poses = BTreeMap::new();
        let mut stack = vec![(root.name.as_str(), Isometry3::identity())];
        while let Some((link, pose)) = stack.pop() {
            poses.insert(link.to_string(), pose);
            for joint in children.get(link).into_iter().flatten() {
                let v = match &joint.mimic {
                    Some(m) => {
                        m.multiplier.unwrap_or(1.0) * value(&m.joint) + m.offset.unwrap_or(0.0)
                    }
                    None => value(&joint.name),
                };
                let child = pose * origin(&joint.origin) * motion(joint, v);
                stack.push((joint.child.link.as_str(), child));
            }
        }
        poses
    }

    /// Every sphere of the robot at `q`: its centre in the world and its radius.
    fn spheres_at(&self, q: &[f64]) -> Vec<(Point3<f64>, f64)> {
        let poses = self.link_poses(q);
        self.spheres
            .iter()
            .flat_map(|(link, spheres)| {
                let pose = poses[link];
                spheres
                    .iter()
                    .map(move |(c, r)| (pose * Point3::from(*c), *r))
            })
            .collect()
    }

    /// The smallest signed distance between a sphere of the robot and an obstacle at `q`.
    pub fn signed_distance(&self, q: &[f64]) -> f64 {
        let mut best = f64::INFINITY;
        for (world, radius) in self.spheres_at(q) {
            for (inverse, solid) in &self.obstacles {
                let local = (inverse * world).coords;
                best = best.min(point_to(solid, local) - radius);
            }
        }
        best
    }

    /// `(robot spheres, obstacles)`.
    pub fn pair_count(&self) -> (usize, usize) {
        let spheres = self.spheres.values().map(Vec::len).sum();
        (spheres, self.obstacles.len())
    }

    /// Parry's own cost: its distance query for every (sphere, obstacle) pair of every
    /// configuration, the spheres' poses computed beforehand (the fastest of repetitions over
    /// `budget`, for the whole batch).
    pub fn parry_floor(&self, qs: &[Vec<f64>], budget: Duration) -> Result<Duration, BenchError> {
        let placed: Vec<Vec<(Pose3, Ball)>> = qs
            .iter()
            .map(|q| {
                self.spheres_at(q)
                    .into_iter()
                    .map(|(c, r)| {
                        let at = Pose3::from_parts(Vec3::new(c.x, c.y, c.z), Rot3::IDENTITY);
                        (at, Ball::new(r))
                    })
                    .collect()
            })
            .collect();
        let mut failed = false;
        let time = best_time(budget, 50, || {
            for spheres in &placed {
                let mut best = f64::INFINITY;
                for (at, ball) in spheres {
                    for (pose, shape) in &self.parry {
                        match query::distance(at, ball, pose, shape.as_ref()) {
                            Ok(d) => best = best.min(d.distance),
                            Err(_) => failed = true,
                        }
                    }
                }
                std::hint::black_box(best);
            }
        });
        if failed {
            return Err("parry has no distance for a pair".into());
        }
        Ok(time)
    }
}

fn origin(p: &urdf_rs::Pose) -> Isometry3<f64> {
    // URDF's rpy is fixed-axis X, then Y, then Z: R = Rz(yaw) Ry(pitch) Rx(roll)
    let [roll, pitch, yaw] = *p.rpy;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(*p.xyz)),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

fn motion(joint: &urdf_rs::Joint, v: f64) -> Isometry3<f64> {
    let axis = Vector3::from(*joint.axis.xyz).normalize();
    match joint.joint_type {
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_scaled_axis(axis * v),
        ),
        urdf_rs::JointType::Prismatic => {
            Isometry3::from_parts(Translation3::from(axis * v), UnitQuaternion::identity())
        }
        _ => Isometry3::identity(),
    }
}

fn solid(obstacle: &Value) -> Result<(Isometry3<f64>, Solid), BenchError> {
    let vector = |v: &Value, n: usize| -> Result<Vec<f64>, BenchError> {
        let xs: Vec<f64> = v
            .as_array()
            .ok_or("an array")?
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        (xs.len() == n)
            .then_some(xs)
            .ok_or_else(|| "wrong length".into())
    };
    let p = vector(&obstacle["pose"]["position"], 3)?;
    let o = vector(&obstacle["pose"]["orientation"], 4)?;
    // the contract's quaternion is [x, y, z, w]; nalgebra's constructor takes w first
    let rotation =
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o[3], o[0], o[1], o[2]));
    let pose = Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), rotation);
    let solid = if let Some(b) = obstacle.get("box") {
        let s = vector(&b["size"], 3)?;
        Solid::Box {
            half: Vector3::new(s[0], s[1], s[2]) / 2.0,
        }
    } else if let Some(c) = obstacle.get("cylinder") {
        Solid::Cylinder {
            radius: c["radius"].as_f64().ok_or("radius")?,
            half_height: c["height"].as_f64().ok_or("height")? / 2.0,
        }
    } else if let Some(s) = obstacle.get("sphere") {
        Solid::Sphere {
            radius: s["radius"].as_f64().ok_or("radius")?,
        }
    } else {
        return Err(format!("no closed form for {obstacle}").into());
    };
    Ok((pose.inverse(), solid))
}

fn parry_shape(pose: &Isometry3<f64>, solid: &Solid) -> (Pose3, SharedShape) {
    let (t, r) = (pose.translation.vector, pose.rotation);
    let at = Pose3::from_parts(
        Vec3::new(t.x, t.y, t.z),
        Rot3::from_xyzw(r.i, r.j, r.k, r.w),
    );
    let shape = match solid {
        Solid::Box { half } => SharedShape::new(Cuboid::new(Vec3::new(half.x, half.y, half.z))),
        Solid::Cylinder {
            radius,
            half_height,
        } => SharedShape::new(Cylinder::new(*half_height, *radius)),
        Solid::Sphere { radius } => SharedShape::new(Ball::new(*radius)),
    };
    (at, shape)
}

/// Signed distance from a point (in the solid's frame) to the solid.
fn point_to(solid: &Solid, p: Vector3<f64>) -> f64 {
    match solid {
        Solid::Box { half } => {
            let outside = p.abs() - half;
            let beyond = outside.map(|x| x.max(0.0));
            if beyond.norm() > 0.0 {
                beyond.norm()
            } else {
                outside.max()
            }
        }
        Solid::Cylinder {
            radius,
            half_height,
        } => {
            let radial = p.xy().norm() - radius;
            let axial = p.z.abs() - half_height;
            if radial > 0.0 || axial > 0.0 {
                radial.max(0.0).hypot(axial.max(0.0))
            } else {
                radial.max(axial)
            }
        }
        Solid::Sphere { radius } => p.norm() - radius,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_forms_inside_on_and_outside() {
        let cube = Solid::Box {
            half: Vector3::new(1.0, 2.0, 3.0),
        };
        assert_eq!(point_to(&cube, Vector3::new(3.0, 0.0, 0.0)), 2.0);
        assert_eq!(point_to(&cube, Vector3::new(0.5, 0.0, 0.0)), -0.5);
        assert!((point_to(&cube, Vector3::new(4.0, 6.0, 0.0)) - 5.0).abs() < 1e-12);
        let can = Solid::Cylinder {
            radius: 1.0,
            half_height: 2.0,
        };
        assert_eq!(point_to(&can, Vector3::new(0.0, 3.0, 0.0)), 2.0);
        assert_eq!(point_to(&can, Vector3::new(0.0, 0.0, 1.5)), -0.5);
        assert!((point_to(&can, Vector3::new(4.0, 0.0, 6.0)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn a_chain_of_spheres_is_placed_by_its_joints() {
        let urdf = r#"<robot name="r">
          <link name="a"/>
          <link name="b"><collision><origin xyz="1 0 0"/><geometry><sphere radius="0.1"/></geometry></collision></link>
          <joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 1" rpy="0 0 1.5707963267948966"/>
            <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
        </robot>"#;
        let ball = serde_json::json!({"sphere": {"radius": 0.2},
            "pose": {"position": [-1.0, 0.0, 1.0], "orientation": [0.0, 0.0, 0.0, 1.0]}});
        let r = Reference::new(urdf, &["j".to_string()], &[ball]).unwrap();
        // yaw pi/2 then q = pi/2: the sphere sits at (-1, 0, 1), inside the ball
        let d = r.signed_distance(&[std::f64::consts::FRAC_PI_2]);
        assert!((d + 0.3).abs() < 1e-12, "{d}");
        let d = r.signed_distance(&[0.0]);
        assert!((d - (2f64.sqrt() - 0.3)).abs() < 1e-12, "{d}");
    }
}
