//! Building a [`SpatialRobot`] from URDF text: the tree, the chain, held and mimic joints,
//! collision shapes, meshes, self-collision pairs and control points.
//!
//! Every refusal names what it refuses (the joint, the link, the mesh) so that the service's
//! 422 tells the user which line of their URDF to look at.

use super::shapes::{self, MeshUse, Primitive};
use super::{
    CollisionShape, JointSource, Motion, ParentJoint, SpatialRobot, TreeLink, MAX_CHAIN_JOINTS,
    MAX_COLLISION_SHAPES, MAX_CONTROL_POINTS, MAX_TREE_LINKS,
};
use crate::error::{CoreError, Result};
use crate::ranges::{MAX_COORDINATE, MAX_JOINT_LIMIT};
use parry3d_f64::bounding_volume::BoundingVolume;
use parry3d_f64::math::{Pose as Pose3, Rot3, Vector as Vec3};
use std::collections::{BTreeMap, HashMap};

/// What the URDF itself does not say: where the chain runs, the values of the joints off it,
/// the pairs the SRDF allows to touch, and limits that override the URDF's.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UrdfOptions {
    /// First link of the chain (default: the tree's root).
    pub base_link: Option<String>,
    /// Last link of the chain (required when the tree below the base has more than one leaf).
    pub tip_link: Option<String>,
    /// Values of movable joints off the chain (default 0, clamped into their limits).
    pub fixed_joints: BTreeMap<String, f64>,
    /// Pairs of links never checked against each other (SRDF `disable_collisions`).
    pub allowed_collisions: Vec<(String, String)>,
    /// Limits per chain joint that replace the URDF's.
    pub joint_limits: Option<Vec<(f64, f64)>>,
}

fn invalid(message: String) -> CoreError {
    CoreError::InvalidRobot(message)
}

/// The URDF's `<origin>` as a pose: translation `xyz`, rotation `Rz(y) Ry(p) Rx(r)`.
pub(crate) fn urdf_pose(pose: &urdf_rs::Pose) -> Result<Pose3> {
    let (xyz, rpy) = (pose.xyz.0, pose.rpy.0);
    if xyz
        .iter()
        .chain(&rpy)
        .any(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE))
    {
        return Err(invalid(format!(
            "an <origin> must be finite and within +-{MAX_COORDINATE:e}"
        )));
    }
    let rotation = Rot3::from_rotation_z(rpy[2])
        * Rot3::from_rotation_y(rpy[1])
        * Rot3::from_rotation_x(rpy[0]);
    Ok(Pose3::from_parts(Vec3::from_array(xyz), rotation))
}

/// The parsed URDF with its links indexed.
struct Tree<'a> {
    robot: &'a urdf_rs::Robot,
    /// Link name -> index into `robot.links`.
    index: HashMap<&'a str, usize>,
    /// Per link, the index into `robot.joints` of its parent joint.
    parent_joint: Vec<Option<usize>>,
}

impl<'a> Tree<'a> {
    fn new(robot: &'a urdf_rs::Robot) -> Result<Self> {
        if robot.links.is_empty() || robot.links.len() > MAX_TREE_LINKS {
            return Err(invalid(format!(
                "a URDF needs 1 to {MAX_TREE_LINKS} links, got {}",
                robot.links.len()
            )));
        }
        let mut index = HashMap::new();
        for (i, link) in robot.links.iter().enumerate() {
            if index.insert(link.name.as_str(), i).is_some() {
                return Err(invalid(format!("two links are called '{}'", link.name)));
            }
        }
        let mut parent_joint = vec![None; robot.links.len()];
        for (j, joint) in robot.joints.iter().enumerate() {
            let known = |name: &str| {
                index.get(name).copied().ok_or_else(|| {
                    invalid(format!(
                        "joint '{}' names an unknown link '{name}'",
                        joint.name
                    ))
                })
            };
            known(&joint.parent.link)?;
            let child = known(&joint.child.link)?;
            if parent_joint[child].replace(j).is_some() {
                return Err(invalid(format!(
                    "link '{}' is the child of two joints",
                    joint.child.link
                )));
            }
        }
        let tree = Self {
            robot,
            index,
            parent_joint,
        };
        tree.check_acyclic()?;
        Ok(tree)
    }

    fn parent_of(&self, link: usize) -> Option<usize> {
        self.parent_joint[link].map(|j| self.index[self.robot.joints[j].parent.link.as_str()])
    }

    /// Every link reaches a root by its parents; a cycle never does.
    fn check_acyclic(&self) -> Result<()> {
        let n = self.robot.links.len();
        for start in 0..n {
            let (mut link, mut steps) = (start, 0);
            while let Some(parent) = self.parent_of(link) {
                link = parent;
                steps += 1;
                if steps > n {
                    return Err(invalid(format!(
                        "the joints form a cycle through link '{}'",
                        self.robot.links[start].name
                    )));
                }
            }
        }
        let roots: Vec<&str> = (0..n)
            .filter(|&l| self.parent_joint[l].is_none())
            .map(|l| self.robot.links[l].name.as_str())
            .collect();
        if roots.len() != 1 {
            return Err(invalid(format!(
                "a URDF needs exactly one root link, found {}: {}",
                roots.len(),
                roots.join(", ")
            )));
        }
        Ok(())
    }

    fn link(&self, name: &str, what: &str) -> Result<usize> {
        self.index
            .get(name)
            .copied()
            .ok_or_else(|| invalid(format!("{what} '{name}' is not a link of the URDF")))
    }

    fn root(&self) -> usize {
        (0..self.robot.links.len())
            .find(|&l| self.parent_joint[l].is_none())
            .unwrap_or(0)
    }

    /// Links in tree order: every parent before its children, the root first.
    fn order(&self) -> Vec<usize> {
        let mut order = vec![self.root()];
        let mut next = 0;
        while next < order.len() {
            let parent = order[next];
            for (child, joint) in self.parent_joint.iter().enumerate() {
                if joint.is_some() && self.parent_of(child) == Some(parent) {
                    order.push(child);
                }
            }
            next += 1;
        }
        order
    }

    /// Whether `ancestor` is `link` or above it.
    fn is_ancestor(&self, ancestor: usize, mut link: usize) -> bool {
        loop {
            if link == ancestor {
                return true;
            }
            match self.parent_of(link) {
                Some(p) => link = p,
                None => return false,
            }
        }
    }

    /// The leaves of the subtree below `base`.
    fn leaves_below(&self, base: usize) -> Vec<usize> {
        (0..self.robot.links.len())
            .filter(|&l| self.is_ancestor(base, l))
            .filter(|&l| (0..self.robot.links.len()).all(|c| self.parent_of(c) != Some(l)))
            .collect()
    }

    /// The joints (indices into `robot.joints`) from `base` down to `tip`, in chain order.
    fn chain(&self, base: usize, tip: usize) -> Vec<usize> {
        let mut joints = Vec::new();
        let mut link = tip;
        while link != base {
            let Some(j) = self.parent_joint[link] else {
                break;
            };
            joints.push(j);
            link = self.index[self.robot.joints[j].parent.link.as_str()];
        }
        joints.reverse();
        joints
    }
}

/// How a joint type moves, or why it cannot be used.
fn motion_of(joint: &urdf_rs::Joint) -> Result<Motion> {
    use urdf_rs::JointType;
    match joint.joint_type {
        JointType::Fixed => Ok(Motion::Fixed),
        JointType::Revolute | JointType::Continuous => Ok(Motion::Revolute),
        JointType::Prismatic => Ok(Motion::Prismatic),
        JointType::Floating | JointType::Planar | JointType::Spherical => Err(invalid(format!(
            "joint '{}': {:?} joints are not supported (revolute, continuous, prismatic, fixed)",
            joint.name, joint.joint_type
        ))),
    }
}

/// A movable joint's limits from its `<limit>` (`[-pi, pi]` for a continuous joint).
fn limits_of(joint: &urdf_rs::Joint) -> Result<(f64, f64)> {
    if joint.joint_type == urdf_rs::JointType::Continuous {
        return Ok((-std::f64::consts::PI, std::f64::consts::PI));
    }
    let (lo, hi) = (joint.limit.lower, joint.limit.upper);
    let within = |x: f64| x.is_finite() && x.abs() <= MAX_JOINT_LIMIT;
    if !(within(lo) && within(hi) && lo < hi) {
        return Err(invalid(format!(
            "joint '{}' needs a <limit> with finite lower < upper within +-4 pi (got [{lo}, {hi}])",
            joint.name
        )));
    }
    Ok((lo, hi))
}

fn unit_axis(joint: &urdf_rs::Joint) -> Result<Vec3> {
    let axis = Vec3::from_array(joint.axis.xyz.0);
    let norm = axis.length();
    if !(norm.is_finite() && norm > 1e-9) {
        return Err(invalid(format!(
            "joint '{}' has a zero or non-finite <axis>",
            joint.name
        )));
    }
    Ok(axis / norm)
}

impl SpatialRobot {
    /// Reads a robot from URDF text; `meshes` holds the files the URDF's `<mesh>` elements
    /// name, under the filename exactly as written there.
    ///
    /// Refuses malformed XML, unknown links, cycles, several roots, unsupported joint types,
    /// movable joints without limits, meshes that are missing or not OBJ/STL, and options
    /// that name joints or links the URDF does not have.
    pub fn from_urdf(
        text: &str,
        meshes: &BTreeMap<String, Vec<u8>>,
        options: &UrdfOptions,
    ) -> Result<Self> {
        let parsed =
            urdf_rs::read_from_string(text).map_err(|e| invalid(format!("malformed URDF: {e}")))?;
        let tree = Tree::new(&parsed)?;
        let base = match &options.base_link {
            Some(name) => tree.link(name, "base_link")?,
            None => tree.root(),
        };
        let tip = chain_tip(&tree, base, options)?;
        let chain = tree.chain(base, tip);
        let (sources, joint_names, urdf_limits) = joint_sources(&tree, &chain, options)?;
        let joint_limits = override_limits(urdf_limits, options)?;
        let order = tree.order();
        let position: HashMap<usize, usize> =
            order.iter().enumerate().map(|(i, &l)| (l, i)).collect();
        let links = tree_links(&tree, &order, &position, &sources)?;
        let (shapes, mesh_uses) = collision_shapes(&tree, &order, meshes)?;
        let mut robot = SpatialRobot {
            name: parsed.name.clone(),
            links,
            joint_names,
            joint_limits,
            shapes,
            self_pairs: Vec::new(),
            control_points: Vec::new(),
            tip: position[&tip],
            meshes: mesh_uses,
            reach: 0.0,
            joint_reach: Vec::new(),
        };
        robot.self_pairs = robot.checked_pairs(&options.allowed_collisions)?;
        robot.control_points = robot.place_control_points()?;
        robot.reach = robot.bound_reach();
        robot.joint_reach = robot.bound_joint_reach();
        Ok(robot)
    }
}

fn chain_tip(tree: &Tree<'_>, base: usize, options: &UrdfOptions) -> Result<usize> {
    let tip = match &options.tip_link {
        Some(name) => tree.link(name, "tip_link")?,
        None => {
            let leaves = tree.leaves_below(base);
            match leaves.as_slice() {
                [one] => *one,
                _ => {
                    return Err(invalid(format!(
                        "the tree below '{}' has {} leaves: name the chain's tip_link",
                        tree.robot.links[base].name,
                        leaves.len()
                    )))
                }
            }
        }
    };
    if !tree.is_ancestor(base, tip) {
        return Err(invalid(format!(
            "tip_link '{}' is not below base_link '{}'",
            tree.robot.links[tip].name, tree.robot.links[base].name
        )));
    }
    Ok(tip)
}

type Sources = (HashMap<usize, JointSource>, Vec<String>, Vec<(f64, f64)>);

/// Every joint's value source: chain joints index the configuration, mimic joints follow
/// their master, the other movable joints are held at `fixed_joints` (clamped into limits).
fn joint_sources(tree: &Tree<'_>, chain: &[usize], options: &UrdfOptions) -> Result<Sources> {
    let joints = &tree.robot.joints;
    let mut names = Vec::new();
    let mut limits = Vec::new();
    let mut sources = HashMap::new();
    for &j in chain {
        let joint = &joints[j];
        if motion_of(joint)? == Motion::Fixed || joint.mimic.is_some() {
            continue;
        }
        limits.push(limits_of(joint)?);
        sources.insert(
            j,
            JointSource::Chain {
                index: names.len(),
                multiplier: 1.0,
                offset: 0.0,
            },
        );
        names.push(joint.name.clone());
    }
    if names.len() > MAX_CHAIN_JOINTS {
        return Err(invalid(format!(
            "the chain has {} movable joints, at most {MAX_CHAIN_JOINTS}",
            names.len()
        )));
    }
    if names.is_empty() {
        return Err(invalid(
            "the chain from base_link to tip_link has no movable joint".into(),
        ));
    }
    for (name, value) in &options.fixed_joints {
        let Some(j) = joints.iter().position(|jt| &jt.name == name) else {
            return Err(invalid(format!(
                "fixed_joints names an unknown joint '{name}'"
            )));
        };
        if sources.contains_key(&j) {
            return Err(invalid(format!(
                "fixed_joints names '{name}', a joint of the chain"
            )));
        }
        if !(value.is_finite() && value.abs() <= MAX_JOINT_LIMIT) {
            return Err(invalid(format!(
                "fixed_joints '{name}': {value} is not a joint value"
            )));
        }
    }
    for (j, joint) in joints.iter().enumerate() {
        if sources.contains_key(&j) {
            continue;
        }
        let source = held_source(tree, j, &sources, options, 0)?;
        sources.insert(j, source);
        let _ = joint;
    }
    Ok((sources, names, limits))
}

/// The source of a joint off the chain (or a mimic joint on it); `depth` guards mimic cycles.
fn held_source(
    tree: &Tree<'_>,
    j: usize,
    chain: &HashMap<usize, JointSource>,
    options: &UrdfOptions,
    depth: usize,
) -> Result<JointSource> {
    let joint = &tree.robot.joints[j];
    if motion_of(joint)? == Motion::Fixed {
        return Ok(JointSource::Constant(0.0));
    }
    if let Some(source) = chain.get(&j) {
        return Ok(*source);
    }
    if let Some(mimic) = &joint.mimic {
        if depth > tree.robot.joints.len() {
            return Err(invalid(format!(
                "mimic joints form a cycle at '{}'",
                joint.name
            )));
        }
        let master = tree
            .robot
            .joints
            .iter()
            .position(|m| m.name == mimic.joint)
            .ok_or_else(|| {
                invalid(format!(
                    "joint '{}' mimics an unknown joint '{}'",
                    joint.name, mimic.joint
                ))
            })?;
        let (k, c) = (mimic.multiplier.unwrap_or(1.0), mimic.offset.unwrap_or(0.0));
        if !(k.is_finite() && c.is_finite() && k.abs() <= 1e3 && c.abs() <= MAX_JOINT_LIMIT) {
            return Err(invalid(format!(
                "joint '{}': mimic values out of range",
                joint.name
            )));
        }
        return Ok(
            match held_source(tree, master, chain, options, depth + 1)? {
                JointSource::Chain {
                    index,
                    multiplier,
                    offset,
                } => JointSource::Chain {
                    index,
                    multiplier: k * multiplier,
                    offset: k * offset + c,
                },
                JointSource::Constant(v) => JointSource::Constant(k * v + c),
            },
        );
    }
    let value = options
        .fixed_joints
        .get(&joint.name)
        .copied()
        .unwrap_or(0.0);
    let (lo, hi) = limits_of(joint)?;
    Ok(JointSource::Constant(value.clamp(lo, hi)))
}

fn override_limits(urdf: Vec<(f64, f64)>, options: &UrdfOptions) -> Result<Vec<(f64, f64)>> {
    let Some(given) = &options.joint_limits else {
        return Ok(urdf);
    };
    if given.len() != urdf.len() {
        return Err(invalid(format!(
            "joint_limits needs one pair per chain joint: {} joints, {} pairs",
            urdf.len(),
            given.len()
        )));
    }
    for (i, &(lo, hi)) in given.iter().enumerate() {
        let within = |x: f64| x.is_finite() && x.abs() <= MAX_JOINT_LIMIT;
        if !(within(lo) && within(hi) && lo < hi) {
            return Err(invalid(format!(
                "joint {i}: limits must lie in [-4 pi, 4 pi] with low < high (got [{lo}, {hi}])"
            )));
        }
    }
    Ok(given.clone())
}

fn tree_links(
    tree: &Tree<'_>,
    order: &[usize],
    position: &HashMap<usize, usize>,
    sources: &HashMap<usize, JointSource>,
) -> Result<Vec<TreeLink>> {
    order
        .iter()
        .map(|&l| {
            let name = tree.robot.links[l].name.clone();
            let Some(j) = tree.parent_joint[l] else {
                return Ok(TreeLink { name, parent: None });
            };
            let joint = &tree.robot.joints[j];
            let motion = motion_of(joint)?;
            let axis = match motion {
                Motion::Fixed => Vec3::X,
                _ => unit_axis(joint)?,
            };
            let parent = ParentJoint {
                name: joint.name.clone(),
                parent: position[&tree.index[joint.parent.link.as_str()]],
                origin: urdf_pose(&joint.origin)?,
                axis,
                motion,
                source: sources[&j],
            };
            Ok(TreeLink {
                name,
                parent: Some(parent),
            })
        })
        .collect()
}

fn collision_shapes(
    tree: &Tree<'_>,
    order: &[usize],
    meshes: &BTreeMap<String, Vec<u8>>,
) -> Result<(Vec<CollisionShape>, Vec<MeshUse>)> {
    let mut shapes = Vec::new();
    let mut uses = Vec::new();
    for (position, &l) in order.iter().enumerate() {
        let link = &tree.robot.links[l];
        for collision in &link.collision {
            let origin = urdf_pose(&collision.origin)?;
            let fail = |m: String| invalid(format!("link '{}': {m}", link.name));
            let (shape, offset, kind) = match &collision.geometry {
                urdf_rs::Geometry::Mesh { filename, scale } => {
                    let (shape, used) = mesh_shape(filename, scale, meshes).map_err(fail)?;
                    uses.push(MeshUse {
                        link: link.name.clone(),
                        ..used
                    });
                    (shape, Pose3::IDENTITY, super::ShapeKind::ConvexHull)
                }
                other => shapes::primitive(urdf_primitive(other)).map_err(fail)?,
            };
            let local = origin * offset;
            let bounding_radius = shapes::bounding_radius(&shape, &local);
            shapes.push(CollisionShape {
                link: position,
                local,
                shape,
                kind,
                bounding_radius,
            });
        }
    }
    if shapes.len() > MAX_COLLISION_SHAPES {
        return Err(invalid(format!(
            "at most {MAX_COLLISION_SHAPES} collision shapes, got {}",
            shapes.len()
        )));
    }
    if shapes.is_empty() {
        return Err(invalid("the URDF has no <collision> geometry".into()));
    }
    Ok((shapes, uses))
}

fn urdf_primitive(geometry: &urdf_rs::Geometry) -> Primitive {
    match *geometry {
        urdf_rs::Geometry::Box { ref size } => Primitive::Box(size.0),
        urdf_rs::Geometry::Cylinder { radius, length } => Primitive::Cylinder { radius, length },
        urdf_rs::Geometry::Capsule { radius, length } => Primitive::Capsule { radius, length },
        urdf_rs::Geometry::Sphere { radius } => Primitive::Sphere(radius),
        // meshes are handled by the caller; a zero box is refused by `primitive`
        urdf_rs::Geometry::Mesh { .. } => Primitive::Box([0.0; 3]),
    }
}

fn mesh_shape(
    filename: &str,
    scale: &Option<urdf_rs::Vec3>,
    meshes: &BTreeMap<String, Vec<u8>>,
) -> std::result::Result<(parry3d_f64::shape::SharedShape, MeshUse), String> {
    let bytes = meshes
        .get(filename)
        .ok_or_else(|| format!("mesh '{filename}' is named but not given in `meshes`"))?;
    let scale = scale.as_ref().map_or([1.0; 3], |s| s.0);
    if scale
        .iter()
        .any(|s| !(s.is_finite() && *s > 0.0 && *s <= 1e3))
    {
        return Err(format!("mesh '{filename}': scale must be in (0, 1000]"));
    }
    let points = shapes::mesh_vertices(filename, bytes, scale)
        .map_err(|e| format!("mesh '{filename}': {e}"))?;
    let (shape, hull_vertices) =
        shapes::convex_hull(&points).map_err(|e| format!("mesh '{filename}': {e}"))?;
    let used = MeshUse {
        filename: filename.to_string(),
        link: String::new(),
        vertices: points.len(),
        hull_vertices,
    };
    Ok((shape, used))
}

impl SpatialRobot {
    /// Whether any joint between link `a` and the root changes with the configuration.
    fn moves_with_chain(&self, mut link: usize) -> bool {
        while let Some(joint) = &self.links[link].parent {
            if joint.moves() {
                return true;
            }
            link = joint.parent;
        }
        false
    }

    /// Whether links `a` and `b` keep their relative pose at every configuration: no joint
    /// on the tree path between them moves.
    fn rigid_together(&self, a: usize, b: usize) -> bool {
        let path = |mut link: usize| {
            let mut up = vec![link];
            while let Some(j) = &self.links[link].parent {
                link = j.parent;
                up.push(link);
            }
            up
        };
        let (pa, pb) = (path(a), path(b));
        let common = pa.iter().find(|l| pb.contains(l)).copied().unwrap_or(0);
        let moves_between = |from: &[usize]| {
            from.iter().take_while(|&&l| l != common).any(|&l| {
                self.links[l]
                    .parent
                    .as_ref()
                    .is_some_and(ParentJoint::moves)
            })
        };
        !(moves_between(&pa) || moves_between(&pb))
    }

    /// The nearest ancestor of `link` that has collision geometry.
    fn geometric_parent(&self, link: usize, has_shapes: &[bool]) -> Option<usize> {
        let mut l = link;
        while let Some(j) = &self.links[l].parent {
            l = j.parent;
            if has_shapes[l] {
                return Some(l);
            }
        }
        None
    }

    /// The link pairs checked for self-collision: links with shapes that move relative to
    /// each other, that are not adjacent (joined by a joint, counting links without geometry
    /// as part of their joint) and not allowed to touch.
    fn checked_pairs(&self, allowed: &[(String, String)]) -> Result<Vec<(usize, usize)>> {
        let mut skip = Vec::new();
        for (a, b) in allowed {
            let find = |n: &str| {
                self.link_index(n).ok_or_else(|| {
                    invalid(format!("allowed_collisions names an unknown link '{n}'"))
                })
            };
            let (a, b) = (find(a)?, find(b)?);
            skip.push((a.min(b), a.max(b)));
        }
        let mut has_shapes = vec![false; self.links.len()];
        for s in &self.shapes {
            has_shapes[s.link] = true;
        }
        let mut pairs = Vec::new();
        for a in 0..self.links.len() {
            for b in a + 1..self.links.len() {
                let adjacent = self.geometric_parent(b, &has_shapes) == Some(a)
                    || self.geometric_parent(a, &has_shapes) == Some(b);
                if has_shapes[a]
                    && has_shapes[b]
                    && !adjacent
                    && !skip.contains(&(a, b))
                    && !self.rigid_together(a, b)
                {
                    pairs.push((a, b));
                }
            }
        }
        Ok(pairs)
    }

    /// Per moving link with geometry, the two ends of its shapes' bounding box's longest axis
    /// (one point, the centre, when two per link would exceed [`MAX_CONTROL_POINTS`]), and the
    /// tip link's origin.
    fn place_control_points(&self) -> Result<Vec<(usize, Vec3)>> {
        let mut boxes: Vec<(usize, parry3d_f64::bounding_volume::Aabb)> = Vec::new();
        for s in &self.shapes {
            if !self.moves_with_chain(s.link) {
                continue;
            }
            let aabb = s.shape.compute_aabb(&s.local);
            match boxes.iter_mut().find(|(l, _)| *l == s.link) {
                Some((_, b)) => *b = b.merged(&aabb),
                None => boxes.push((s.link, aabb)),
            }
        }
        let two = 2 * boxes.len() < MAX_CONTROL_POINTS;
        let mut points = Vec::new();
        for (link, aabb) in &boxes {
            let (centre, half) = (aabb.center(), aabb.half_extents());
            let axis = half.max_position();
            let mut offset = Vec3::ZERO;
            offset[axis] = half[axis];
            if two {
                points.push((*link, centre - offset));
                points.push((*link, centre + offset));
            } else {
                points.push((*link, centre));
            }
        }
        points.push((self.tip, Vec3::ZERO));
        if points.len() > MAX_CONTROL_POINTS {
            return Err(invalid(format!(
                "{} links move with the chain: at most {} can be modelled",
                boxes.len(),
                MAX_CONTROL_POINTS - 1
            )));
        }
        Ok(points)
    }

    /// Per link, the farthest any point of it can be from its frame's origin: its shapes'
    /// bounding radius and, recursively, its children's plus their joints' offsets.
    fn subtree_radius(&self) -> Vec<f64> {
        let mut radius = vec![0.0f64; self.links.len()];
        for s in &self.shapes {
            radius[s.link] = radius[s.link].max(s.bounding_radius);
        }
        for child in (1..self.links.len()).rev() {
            if let Some(j) = &self.links[child].parent {
                let travel = match j.motion {
                    Motion::Prismatic => self.prismatic_travel(j),
                    _ => 0.0,
                };
                let reach = j.origin.translation.length() + travel + radius[child];
                radius[j.parent] = radius[j.parent].max(reach);
            }
        }
        radius
    }

    fn prismatic_travel(&self, joint: &ParentJoint) -> f64 {
        match joint.source {
            JointSource::Constant(v) => v.abs(),
            JointSource::Chain {
                index,
                multiplier,
                offset,
            } => {
                let (lo, hi) = self.joint_limits[index];
                (multiplier * lo + offset)
                    .abs()
                    .max((multiplier * hi + offset).abs())
            }
        }
    }

    fn bound_reach(&self) -> f64 {
        self.subtree_radius()[0]
    }

    /// Per chain joint, the subtree radius of the joint's child link, scaled by every mimic
    /// joint's multiplier that follows it (a revolute joint moves a point at most its distance
    /// from the axis per radian, bounded by its distance from the joint's origin).
    fn bound_joint_reach(&self) -> Vec<f64> {
        let radius = self.subtree_radius();
        let mut reach = vec![0.0f64; self.dof()];
        for (child, link) in self.links.iter().enumerate() {
            let Some(j) = &link.parent else { continue };
            if let (
                true,
                JointSource::Chain {
                    index, multiplier, ..
                },
            ) = (j.moves(), j.source)
            {
                let per_unit = match j.motion {
                    Motion::Prismatic => 1.0,
                    _ => radius[child],
                };
                reach[index] += multiplier.abs() * per_unit;
            }
        }
        reach
    }
}
