//! Arms in three dimensions: a kinematic tree read from URDF, its collision shapes, forward
//! kinematics and the Jacobians of points on its links.
//!
//! The world frame is the frame of the URDF's root link; obstacles are given in it. The
//! configuration is the positions of the movable joints on the chain from the base link to the
//! tip link, in chain order (radians for revolute and continuous joints, metres for prismatic
//! ones). Every other movable joint is held at a constant value, and a `mimic` joint follows its
//! master as `multiplier * master + offset`.
//!
//! Poses are parry's ([`Pose3`]: a translation and a unit quaternion), so that the shapes are
//! placed for the distance queries without a conversion. URDF `rpy` is fixed-axis X, then Y,
//! then Z, that is `R = Rz(yaw) Ry(pitch) Rx(roll)`.

mod kinematics;
pub(crate) mod shapes;
mod urdf;

pub use kinematics::Kinematics;
pub use shapes::{CollisionShape, MeshUse, ShapeKind};
pub use urdf::UrdfOptions;

use parry3d_f64::math::{Pose as Pose3, Vector as Vec3};

/// The most links a URDF may have.
pub const MAX_TREE_LINKS: usize = 256;
/// The most movable joints on the chain (the degrees of freedom).
pub const MAX_CHAIN_JOINTS: usize = 32;
/// The most collision shapes over all links.
pub const MAX_COLLISION_SHAPES: usize = 1024;
/// The most control points of the FK kernel.
pub const MAX_CONTROL_POINTS: usize = 32;

/// How a joint moves its child link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// No motion (a `fixed` joint).
    Fixed,
    /// Rotation about the axis by the joint value (radians): `revolute` and `continuous`.
    Revolute,
    /// Translation along the axis by the joint value (metres).
    Prismatic,
}

/// Where a joint's value comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointSource {
    /// `multiplier * q[index] + offset`: a chain joint (multiplier 1, offset 0) or a joint that
    /// mimics one.
    Chain {
        /// Position in the configuration.
        index: usize,
        /// Factor on the configuration's value.
        multiplier: f64,
        /// Added after the factor.
        offset: f64,
    },
    /// A value that does not change with the configuration (fixed, held or mimicking a held
    /// joint).
    Constant(f64),
}

impl JointSource {
    /// The joint's value at configuration `q`.
    #[inline]
    pub fn value(&self, q: &[f64]) -> f64 {
        match *self {
            JointSource::Chain {
                index,
                multiplier,
                offset,
            } => multiplier * q[index] + offset,
            JointSource::Constant(v) => v,
        }
    }
}

/// The joint between a link and its parent.
#[derive(Debug, Clone, PartialEq)]
pub struct ParentJoint {
    /// The joint's name in the URDF.
    pub name: String,
    /// Index of the parent link (always smaller than the child's: links are in tree order).
    pub parent: usize,
    /// The joint frame in the parent link's frame (`<origin>`).
    pub origin: Pose3,
    /// Unit axis in the joint frame (`<axis>`; unused for fixed joints).
    pub axis: Vec3,
    /// How it moves.
    pub motion: Motion,
    /// Where its value comes from.
    pub source: JointSource,
}

impl ParentJoint {
    /// The child link's frame in the joint frame for joint value `v`.
    #[inline]
    pub fn motion_pose(&self, v: f64) -> Pose3 {
        match self.motion {
            Motion::Fixed => Pose3::IDENTITY,
            Motion::Revolute => {
                Pose3::from_rotation(parry3d_f64::math::Rot3::from_axis_angle(self.axis, v))
            }
            Motion::Prismatic => Pose3::from_translation(self.axis * v),
        }
    }

    /// Whether the joint's value changes with the configuration.
    pub fn moves(&self) -> bool {
        self.motion != Motion::Fixed && matches!(self.source, JointSource::Chain { .. })
    }
}

/// A link of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct TreeLink {
    /// The link's name in the URDF.
    pub name: String,
    /// Its joint to the parent (`None` for the root).
    pub parent: Option<ParentJoint>,
}

/// A robot of rigid links in 3D: a kinematic tree with collision shapes, the chain of its
/// movable joints, and the pairs of links whose distance is checked for self-collision.
#[derive(Debug, Clone)]
pub struct SpatialRobot {
    name: String,
    links: Vec<TreeLink>,
    joint_names: Vec<String>,
    joint_limits: Vec<(f64, f64)>,
    shapes: Vec<CollisionShape>,
    self_pairs: Vec<(usize, usize)>,
    control_points: Vec<(usize, Vec3)>,
    tip: usize,
    meshes: Vec<MeshUse>,
    reach: f64,
    joint_reach: Vec<f64>,
}

impl SpatialRobot {
    /// The robot's name (`<robot name>`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Degrees of freedom: the movable joints on the chain.
    pub fn dof(&self) -> usize {
        self.joint_names.len()
    }

    /// The links in tree order (every parent before its children; the root first).
    pub fn links(&self) -> &[TreeLink] {
        &self.links
    }

    /// Names of the chain's movable joints, in configuration order.
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Limits `(low, high)` of every chain joint.
    pub fn joint_limits(&self) -> &[(f64, f64)] {
        &self.joint_limits
    }

    /// Every collision shape, link after link.
    pub fn shapes(&self) -> &[CollisionShape] {
        &self.shapes
    }

    /// Pairs of links checked for self-collision (indices into [`Self::links`]).
    pub fn self_pairs(&self) -> &[(usize, usize)] {
        &self.self_pairs
    }

    /// The FK kernel's control points: a link index and a point in that link's frame.
    pub fn control_points(&self) -> &[(usize, Vec3)] {
        &self.control_points
    }

    /// Index of the tip link (the end effector's frame).
    pub fn tip(&self) -> usize {
        self.tip
    }

    /// How every mesh of the URDF was used.
    pub fn meshes(&self) -> &[MeshUse] {
        &self.meshes
    }

    /// An upper bound of the distance from the world origin of any point of the robot's
    /// collision shapes, over all configurations.
    pub fn reach(&self) -> f64 {
        self.reach
    }

    /// Per chain joint, an upper bound of how fast any point of the robot's collision shapes
    /// moves per unit of that joint: the largest distance of such a point from a revolute
    /// joint's axis, or 1 for a prismatic joint (metres per metre).
    pub fn joint_reach(&self) -> &[f64] {
        &self.joint_reach
    }

    /// The index of the link called `name`.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }
}

#[cfg(test)]
mod tests;
