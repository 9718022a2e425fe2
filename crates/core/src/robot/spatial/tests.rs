use super::*;
use approx::assert_relative_eq;
use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI};

/// A three-joint arm standing on z: a revolute shoulder about z (at z = 0.5), a revolute
/// elbow about y (0.4 above it), a prismatic wrist along z (0.3 above that), a fixed tool, and
/// one shape of every primitive kind.
pub(super) const ARM: &str = r#"<robot name="test_arm">
  <link name="base"><collision><origin xyz="0 0 0.25"/><geometry><cylinder radius="0.1" length="0.5"/></geometry></collision></link>
  <link name="upper"><collision><origin xyz="0 0 0.2"/><geometry><box size="0.1 0.1 0.4"/></geometry></collision></link>
  <link name="fore"><collision><origin xyz="0 0 0.15"/><geometry><capsule radius="0.04" length="0.2"/></geometry></collision></link>
  <link name="wrist"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
  <link name="tool"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.5"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="fore"/><child link="wrist"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/><limit lower="0" upper="0.1" effort="1" velocity="1"/></joint>
  <joint name="mount" type="fixed"><parent link="wrist"/><child link="tool"/>
    <origin xyz="0 0 0.1" rpy="0 0 1.5707963267948966"/></joint>
</robot>"#;

pub(super) fn arm() -> SpatialRobot {
    SpatialRobot::from_urdf(ARM, &BTreeMap::new(), &UrdfOptions::default()).unwrap()
}

fn refusal(urdf: &str, options: &UrdfOptions) -> String {
    SpatialRobot::from_urdf(urdf, &BTreeMap::new(), options)
        .unwrap_err()
        .to_string()
}

#[test]
fn reads_the_chain_its_limits_and_shapes() {
    let robot = arm();
    assert_eq!(robot.dof(), 3);
    assert_eq!(robot.joint_names(), ["shoulder", "elbow", "slide"]);
    assert_eq!(robot.joint_limits(), [(-3.0, 3.0), (-2.0, 2.0), (0.0, 0.1)]);
    let kinds: Vec<_> = robot.shapes().iter().map(|s| s.kind).collect();
    assert_eq!(
        kinds,
        [
            ShapeKind::Cylinder,
            ShapeKind::Box,
            ShapeKind::Capsule,
            ShapeKind::Sphere
        ]
    );
    assert_eq!(robot.links()[robot.tip()].name, "tool");
}

#[test]
fn forward_kinematics_matches_hand_worked_poses() {
    let robot = arm();
    // straight up: the tool at 0.5 + 0.4 + 0.3 + 0.1 (slide out) + 0.1
    let poses = robot.link_poses(&[0.0, 0.0, 0.1]);
    let tool = poses[robot.tip()];
    assert_relative_eq!(tool.translation.z, 1.4, epsilon = 1e-12);
    // the elbow at 90 degrees about y tips the forearm along +x: the wrist at x = 0.3 + s
    let p = robot.end_effector(&[0.0, FRAC_PI_2, 0.05]);
    assert_relative_eq!(p[0], 0.45, epsilon = 1e-12);
    assert_relative_eq!(p[2], 0.9, epsilon = 1e-12);
    // and the shoulder at 90 degrees about z turns that onto +y
    let p = robot.end_effector(&[FRAC_PI_2, FRAC_PI_2, 0.05]);
    assert_relative_eq!(p[0], 0.0, epsilon = 1e-12);
    assert_relative_eq!(p[1], 0.45, epsilon = 1e-12);
}

#[test]
fn rpy_is_fixed_axis_x_then_y_then_z() {
    let (r, p, y) = (0.3, -0.7, 1.1);
    let pose = urdf::urdf_pose(&urdf_rs::Pose {
        xyz: urdf_rs::Vec3([0.0; 3]),
        rpy: urdf_rs::Vec3([r, p, y]),
    })
    .unwrap();
    // R = Rz(y) Ry(p) Rx(r): the x axis lands on the first column of that product
    let (cr, sr, cp, sp, cy, sy) = (r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin());
    let x = pose.rotation * Vec3::X;
    assert_relative_eq!(x.x, cy * cp, epsilon = 1e-12);
    assert_relative_eq!(x.y, sy * cp, epsilon = 1e-12);
    assert_relative_eq!(x.z, -sp, epsilon = 1e-12);
    let z = pose.rotation * Vec3::Z;
    assert_relative_eq!(z.x, cy * sp * cr + sy * sr, epsilon = 1e-12);
    assert_relative_eq!(z.y, sy * sp * cr - cy * sr, epsilon = 1e-12);
    assert_relative_eq!(z.z, cp * cr, epsilon = 1e-12);
}

#[test]
fn point_jacobians_match_central_differences() {
    let robot = arm();
    let q = [0.4, -0.7, 0.03];
    let local = Vec3::new(0.02, -0.03, 0.05);
    let link = robot.link_index("wrist").unwrap();
    let point = |q: &[f64]| robot.link_poses(q)[link] * local;
    let links = robot.link_poses(&q);
    let mut jac = vec![0.0; 9];
    robot.point_jacobian_into(&links, link, point(&q), &mut jac);
    let h = 1e-6;
    for j in 0..3 {
        let (mut qp, mut qm) = (q, q);
        qp[j] += h;
        qm[j] -= h;
        let fd = (point(&qp) - point(&qm)) / (2.0 * h);
        for c in 0..3 {
            assert_relative_eq!(jac[c * 3 + j], fd[c], epsilon = 1e-7);
        }
    }
    let cp = robot.control_point_jacobian(&q);
    let m = robot.control_points().len();
    let f = |q: &[f64]| crate::robot::Robot::from(robot.clone()).control_points(q);
    for j in 0..3 {
        let (mut qp, mut qm) = (q, q);
        qp[j] += h;
        qm[j] -= h;
        let (fp, fm) = (f(&qp), f(&qm));
        for r in 0..3 * m {
            assert_relative_eq!(cp[r * 3 + j], (fp[r] - fm[r]) / (2.0 * h), epsilon = 1e-7);
        }
    }
}

#[test]
fn mimic_and_held_joints_follow_their_sources() {
    let urdf = r#"<robot name="gripper">
      <link name="base"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
      <link name="palm"><collision><geometry><box size="0.1 0.1 0.02"/></geometry></collision></link>
      <link name="left"><collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision></link>
      <link name="right"><collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision></link>
      <joint name="turn" type="continuous"><parent link="base"/><child link="palm"/><origin xyz="0 0 0.2"/><axis xyz="0 0 1"/></joint>
      <joint name="f1" type="prismatic"><parent link="palm"/><child link="left"/><axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
      <joint name="f2" type="prismatic"><parent link="palm"/><child link="right"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/><mimic joint="f1" multiplier="1"/></joint>
    </robot>"#;
    let options = UrdfOptions {
        tip_link: Some("palm".into()),
        fixed_joints: [("f1".to_string(), 0.5)].into(),
        ..UrdfOptions::default()
    };
    let robot = SpatialRobot::from_urdf(urdf, &BTreeMap::new(), &options).unwrap();
    assert_eq!(robot.joint_names(), ["turn"]);
    assert_eq!(robot.joint_limits(), [(-PI, PI)]);
    let poses = robot.link_poses(&[0.0]);
    let (left, right) = (
        robot.link_index("left").unwrap(),
        robot.link_index("right").unwrap(),
    );
    // held at 0.5, clamped to its upper limit 0.04; the mimic follows
    assert_relative_eq!(poses[left].translation.y, 0.04, epsilon = 1e-12);
    assert_relative_eq!(poses[right].translation.y, -0.04, epsilon = 1e-12);
    // the fingers never move relative to each other: not a checked pair
    assert!(!robot
        .self_pairs()
        .contains(&(left.min(right), left.max(right))));
}

#[test]
fn self_collision_pairs_skip_adjacent_rigid_and_allowed_links() {
    let robot = arm();
    let name = |i: usize| robot.links()[i].name.as_str();
    let pairs: Vec<(&str, &str)> = robot
        .self_pairs()
        .iter()
        .map(|&(a, b)| (name(a), name(b)))
        .collect();
    // base-upper, upper-fore and fore-wrist are adjacent; the tool has no shapes
    assert_eq!(
        pairs,
        [("base", "fore"), ("base", "wrist"), ("upper", "wrist")]
    );
    let options = UrdfOptions {
        allowed_collisions: vec![("wrist".into(), "base".into())],
        ..UrdfOptions::default()
    };
    let robot = SpatialRobot::from_urdf(ARM, &BTreeMap::new(), &options).unwrap();
    assert_eq!(robot.self_pairs().len(), 2);
    let bad = UrdfOptions {
        allowed_collisions: vec![("wrist".into(), "nowhere".into())],
        ..UrdfOptions::default()
    };
    assert!(refusal(ARM, &bad).contains("unknown link 'nowhere'"));
}

#[test]
fn meshes_become_their_convex_hulls() {
    let obj =
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0.1 0.1 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n";
    let urdf = ARM.replace(
        r#"<sphere radius="0.05"/>"#,
        r#"<mesh filename="package://test/hand.obj" scale="0.1 0.1 0.1"/>"#,
    );
    let meshes: BTreeMap<String, Vec<u8>> = [(
        "package://test/hand.obj".to_string(),
        obj.as_bytes().to_vec(),
    )]
    .into();
    let robot = SpatialRobot::from_urdf(&urdf, &meshes, &UrdfOptions::default()).unwrap();
    let used = &robot.meshes()[0];
    // the loader keeps the vertices of faces: the fifth, inside, is not one
    assert_eq!((used.vertices, used.hull_vertices), (4, 4));
    assert_eq!(used.link, "wrist");
    assert_eq!(robot.shapes()[3].kind, ShapeKind::ConvexHull);
    // an ASCII STL of the same tetrahedron
    let stl = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 0 1\nendloop\nendfacet\nendsolid t\n";
    let urdf = urdf.replace("hand.obj", "hand.stl");
    let meshes: BTreeMap<String, Vec<u8>> = [(
        "package://test/hand.stl".to_string(),
        stl.as_bytes().to_vec(),
    )]
    .into();
    let robot = SpatialRobot::from_urdf(&urdf, &meshes, &UrdfOptions::default()).unwrap();
    assert_eq!(robot.meshes()[0].hull_vertices, 4);
    let missing = SpatialRobot::from_urdf(&urdf, &BTreeMap::new(), &UrdfOptions::default());
    let e = missing.unwrap_err().to_string();
    assert!(
        e.contains("package://test/hand.stl") && e.contains("not given"),
        "{e}"
    );
}

#[test]
fn bad_urdfs_are_refused_with_the_reason() {
    let none = UrdfOptions::default();
    assert!(refusal("<robot name='x'><link name='a'>", &none).contains("malformed URDF"));
    let unknown = ARM.replace(r#"<child link="wrist"/>"#, r#"<child link="hand"/>"#);
    assert!(refusal(&unknown, &none).contains("unknown link 'hand'"));
    let no_limit = ARM.replace(
        r#"<limit lower="-2" upper="2" effort="1" velocity="1"/>"#,
        "",
    );
    assert!(refusal(&no_limit, &none).contains("joint 'elbow' needs a <limit>"));
    let cycle = ARM.replace(
        "</robot>",
        r#"<joint name="back" type="fixed"><parent link="tool"/><child link="base"/></joint></robot>"#,
    );
    let e = refusal(&cycle, &none);
    assert!(e.contains("cycle") || e.contains("root"), "{e}");
    let floating = ARM.replace(r#"type="prismatic""#, r#"type="floating""#);
    assert!(refusal(&floating, &none).contains("not supported"));
    let two_leaves = ARM.replace(
        "</robot>",
        r#"<link name="camera"/><joint name="cam" type="fixed"><parent link="upper"/><child link="camera"/></joint></robot>"#,
    );
    assert!(refusal(&two_leaves, &none).contains("tip_link"));
    let tip = UrdfOptions {
        tip_link: Some("tool".into()),
        ..UrdfOptions::default()
    };
    assert!(SpatialRobot::from_urdf(&two_leaves, &BTreeMap::new(), &tip).is_ok());
    let unknown_held = UrdfOptions {
        fixed_joints: [("gripper".to_string(), 0.0)].into(),
        ..UrdfOptions::default()
    };
    assert!(refusal(ARM, &unknown_held).contains("unknown joint 'gripper'"));
    let limits = UrdfOptions {
        joint_limits: Some(vec![(0.0, 1.0)]),
        ..UrdfOptions::default()
    };
    assert!(refusal(ARM, &limits).contains("one pair per chain joint"));
}

#[test]
fn joint_reach_bounds_how_fast_the_surface_moves() {
    let robot = arm();
    let h = 1e-5;
    // every corner of every shape's box (in its link's frame: the reach bound covers them)
    // moves no faster than the bound, at random configurations
    for (i, q) in crate::sampling::uniform_configurations(&robot, 60, 3)
        .iter()
        .enumerate()
    {
        let j = i % 3;
        let (mut qp, mut qm) = (q.clone(), q.clone());
        qp[j] += h;
        qm[j] -= h;
        let (kp, km) = (robot.link_poses(&qp), robot.link_poses(&qm));
        for s in robot.shapes() {
            let aabb = s.shape.compute_aabb(&s.local);
            for corner in aabb.vertices() {
                let speed = (kp[s.link] * corner - km[s.link] * corner).length() / (2.0 * h);
                assert!(speed <= robot.joint_reach()[j] + 1e-6, "joint {j}: {speed}");
            }
        }
    }
    assert!(robot.reach() >= 1.4);
}
