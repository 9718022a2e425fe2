//! The v1.2 parts of a spec: a robot from URDF and obstacles in 3D (MoveIt's conventions), and
//! their validation into the core's [`SpatialRobot`] and [`SolidObstacle`]s.

use crate::spec::SpecError;
use base64::Engine as _;
use clearance_core::geometry::spatial::{pose_from, SolidObstacle, SolidShape};
use clearance_core::robot::spatial::{SpatialRobot, UrdfOptions};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The most bytes of URDF text.
pub const MAX_URDF_BYTES: usize = 4 << 20;
/// The most meshes a spec may carry.
pub const MAX_MESHES: usize = 256;

/// The URDF fields of `robot`, borrowed from the spec (`urdf` makes the robot a 3D one).
#[derive(Debug, Clone, Copy, Default)]
pub struct UrdfFields<'a> {
    /// The URDF text.
    pub urdf: &'a str,
    /// Mesh files by the filename the URDF writes, base64.
    pub meshes: Option<&'a BTreeMap<String, String>>,
    /// First link of the chain.
    pub base_link: Option<&'a String>,
    /// Last link of the chain.
    pub tip_link: Option<&'a String>,
    /// Values of movable joints off the chain.
    pub fixed_joints: Option<&'a BTreeMap<String, f64>>,
    /// Link pairs never checked for self-collision.
    pub allowed_collisions: Option<&'a Vec<[String; 2]>>,
    /// Limits per chain joint that replace the URDF's.
    pub joint_limits: Option<&'a Vec<[f64; 2]>>,
}

impl UrdfFields<'_> {
    /// The robot these fields describe, with its meshes decoded.
    pub fn robot(&self) -> Result<SpatialRobot, SpecError> {
        if self.urdf.len() > MAX_URDF_BYTES {
            return Err(SpecError::Robot(format!(
                "robot.urdf may have at most {MAX_URDF_BYTES} bytes, got {}",
                self.urdf.len()
            )));
        }
        let meshes = decode_meshes(self.meshes)?;
        let options = UrdfOptions {
            base_link: self.base_link.cloned(),
            tip_link: self.tip_link.cloned(),
            fixed_joints: self.fixed_joints.cloned().unwrap_or_default(),
            allowed_collisions: self
                .allowed_collisions
                .map(|pairs| pairs.iter().map(|[a, b]| (a.clone(), b.clone())).collect())
                .unwrap_or_default(),
            joint_limits: self
                .joint_limits
                .map(|l| l.iter().map(|p| (p[0], p[1])).collect()),
        };
        SpatialRobot::from_urdf(self.urdf, &meshes, &options)
            .map_err(|e| SpecError::Robot(format!("robot.urdf: {}", strip_prefix(e.to_string()))))
    }
}

fn strip_prefix(message: String) -> String {
    message
        .strip_prefix("invalid robot: ")
        .map(str::to_string)
        .unwrap_or(message)
}

fn decode_meshes(
    meshes: Option<&BTreeMap<String, String>>,
) -> Result<BTreeMap<String, Vec<u8>>, SpecError> {
    let Some(meshes) = meshes else {
        return Ok(BTreeMap::new());
    };
    if meshes.len() > MAX_MESHES {
        return Err(SpecError::Robot(format!(
            "robot.meshes may hold at most {MAX_MESHES} files, got {}",
            meshes.len()
        )));
    }
    meshes
        .iter()
        .map(|(name, data)| {
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(data.trim())
                .map_err(|e| {
                    SpecError::Robot(format!("robot.meshes['{name}'] is not base64: {e}"))
                })?;
            Ok((name.clone(), bytes))
        })
        .collect()
}

/// `box`: full edge lengths.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// `[x, y, z]` edge lengths.
    pub size: [f64; 3],
}

/// `cylinder` and `capsule`: along the pose's z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundSpec {
    /// Radius.
    pub radius: f64,
    /// Full height (a capsule's without its caps).
    pub height: f64,
}

/// `sphere`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereSpec {
    /// Radius.
    pub radius: f64,
}

/// `convex`: the hull of the points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvexSpec {
    /// The points, in the pose's frame.
    pub points: Vec<[f64; 3]>,
}

/// `points`: a point cloud, each point a sphere of `radius`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointsSpec {
    /// The points, in the pose's frame.
    pub positions: Vec<[f64; 3]>,
    /// Radius of every point.
    #[serde(default)]
    pub radius: f64,
}

/// `pose`: MoveIt's `Pose`, a position and a quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// Position in metres (default the origin).
    #[serde(default)]
    pub position: [f64; 3],
    /// Orientation `[x, y, z, w]` (default the identity; normalised; zero refused).
    #[serde(default = "identity")]
    pub orientation: [f64; 4],
}

fn identity() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}

impl Default for PoseSpec {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            orientation: identity(),
        }
    }
}

/// The 3D shape keys of one obstacle, as given.
#[derive(Debug, Clone, Copy, Default)]
pub struct SolidFields<'a> {
    /// `box`.
    pub cuboid: Option<&'a BoxSpec>,
    /// `cylinder`.
    pub cylinder: Option<&'a RoundSpec>,
    /// `sphere`.
    pub sphere: Option<&'a SphereSpec>,
    /// `capsule`.
    pub capsule: Option<&'a RoundSpec>,
    /// `convex`.
    pub convex: Option<&'a ConvexSpec>,
    /// `points`.
    pub points: Option<&'a PointsSpec>,
    /// `pose`.
    pub pose: Option<&'a PoseSpec>,
}

impl SolidFields<'_> {
    /// The shape keys that are present.
    pub fn given(&self) -> Vec<&'static str> {
        [
            ("box", self.cuboid.is_some()),
            ("cylinder", self.cylinder.is_some()),
            ("sphere", self.sphere.is_some()),
            ("capsule", self.capsule.is_some()),
            ("convex", self.convex.is_some()),
            ("points", self.points.is_some()),
        ]
        .into_iter()
        .filter_map(|(k, present)| present.then_some(k))
        .collect()
    }

    /// Obstacle number `index` in the world frame (exactly one shape key must be present).
    pub fn obstacle(&self, index: usize) -> Result<SolidObstacle, SpecError> {
        let fail = |reason: String| SpecError::Obstacle { index, reason };
        let shape = if let Some(b) = self.cuboid {
            SolidShape::Box(b.size)
        } else if let Some(c) = self.cylinder {
            SolidShape::Cylinder {
                radius: c.radius,
                height: c.height,
            }
        } else if let Some(s) = self.sphere {
            SolidShape::Sphere { radius: s.radius }
        } else if let Some(c) = self.capsule {
            SolidShape::Capsule {
                radius: c.radius,
                height: c.height,
            }
        } else if let Some(c) = self.convex {
            SolidShape::Convex(c.points.clone())
        } else if let Some(p) = self.points {
            SolidShape::Points {
                positions: p.positions.clone(),
                radius: p.radius,
            }
        } else {
            return Err(fail(
                "needs one shape: box, cylinder, sphere, capsule, convex or points".into(),
            ));
        };
        let pose = self.pose.copied().unwrap_or_default();
        let pose =
            pose_from(pose.position, pose.orientation).map_err(|e| fail(format!("pose: {e}")))?;
        SolidObstacle::new(index, &shape, pose).map_err(|e| match e {
            clearance_core::CoreError::InvalidObstacle { index, reason } => SpecError::Obstacle {
                index,
                reason: format!("{}: {reason}", shape.kind()),
            },
            other => fail(other.to_string()),
        })
    }
}
