//! Robots from URDF among 3D obstacles through the real server: every query mode, gradients and
//! self-distance against closed forms, a mesh sent inline, uploads, pinned versions, a restart,
//! msgpack, and every kind of bad 3D spec refused with its reason and nothing created.

use crate::support::*;
use base64::Engine as _;
use serde_json::{json, Value};

/// A turning arm with a sliding hand: `base` (a sphere at the origin) -> `turn` (revolute about
/// z) -> `arm` (a sphere 0.5 out) -> `reach` (prismatic along x, from 0.8 out) -> `hand` (a
/// cube mesh of half-width 0.025 scaled by 2). Its distances have closed forms.
const SLIDER_URDF: &str = r#"<?xml version="1.0"?>
<robot name="slider">
  <link name="base"><collision><geometry><sphere radius="0.1"/></geometry></collision></link>
  <link name="arm"><collision><origin xyz="0.5 0 0"/><geometry><sphere radius="0.1"/></geometry></collision></link>
  <link name="hand"><collision><geometry><mesh filename="package://slider/hand.obj" scale="2 2 2"/></geometry></collision></link>
  <joint name="turn" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="reach" type="prismatic"><parent link="arm"/><child link="hand"/><origin xyz="0.8 0 0"/>
    <axis xyz="1 0 0"/><limit lower="-0.6" upper="0.3" effort="1" velocity="1"/></joint>
</robot>"#;

const HAND_HALF: f64 = 0.05;
const OBSTACLE_CENTRE: [f64; 3] = [0.0, 1.0, 0.0];
const OBSTACLE_RADIUS: f64 = 0.2;
const CLOUD: [[f64; 3]; 2] = [[-1.0, 0.0, 0.0], [-1.0, 0.1, 0.0]];
const CLOUD_RADIUS: f64 = 0.05;

fn cube_obj(half: f64) -> String {
    let mut text = String::new();
    for i in 0..8 {
        let c = |bit: usize| if i >> bit & 1 == 1 { half } else { -half };
        text += &format!("v {} {} {}\n", c(0), c(1), c(2));
    }
    for [a, b, c] in [
        [1, 3, 2],
        [2, 3, 4],
        [5, 6, 7],
        [6, 8, 7],
        [1, 2, 5],
        [2, 6, 5],
        [3, 7, 4],
        [4, 7, 8],
        [1, 5, 3],
        [3, 5, 7],
        [2, 4, 6],
        [4, 8, 6],
    ] {
        text += &format!("f {a} {b} {c}\n");
    }
    text
}

/// The slider among a sphere and a two-point cloud, with `samples` readings.
pub fn slider_spec(samples: usize) -> Value {
    let mesh = base64::engine::general_purpose::STANDARD.encode(cube_obj(HAND_HALF / 2.0));
    json!({
        "robot": {"urdf": SLIDER_URDF, "meshes": {"package://slider/hand.obj": mesh}},
        "obstacles": [
            {"sphere": {"radius": OBSTACLE_RADIUS},
             "pose": {"position": OBSTACLE_CENTRE, "orientation": [0.0, 0.0, 0.3, 0.7]}},
            {"points": {"positions": CLOUD, "radius": CLOUD_RADIUS}}
        ],
        "oracle": {"kind": "simulated", "noise_std": 0.01, "seed": 3},
        "model": {"kernel": "fk", "hyperparameters": null, "max_samples": 5000},
        "training": {"samples": samples, "seed": 5}
    })
}

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn turned(theta: f64, x: f64) -> [f64; 3] {
    [x * theta.cos(), x * theta.sin(), 0.0]
}

/// Signed distance from a sphere to the hand cube at `q`.
fn sphere_to_hand(q: &[f64], centre: [f64; 3], radius: f64) -> f64 {
    let (theta, slide) = (q[0], q[1]);
    let d = sub(centre, turned(theta, 0.8 + slide));
    // into the hand's frame (turned by theta about z)
    let local = [
        d[0] * theta.cos() + d[1] * theta.sin(),
        -d[0] * theta.sin() + d[1] * theta.cos(),
        d[2],
    ];
    let outside = local.map(|x| (x.abs() - HAND_HALF).max(0.0));
    if outside.iter().any(|x| *x > 0.0) {
        norm(outside) - radius
    } else {
        -local
            .iter()
            .map(|x| HAND_HALF - x.abs())
            .fold(f64::INFINITY, f64::min)
            - radius
    }
}

/// The robot's exact signed distance to the obstacles, by hand.
fn closed_form(q: &[f64]) -> f64 {
    let links = [([0.0; 3], 0.1), (turned(q[0], 0.5), 0.1)];
    let mut obstacles = vec![(OBSTACLE_CENTRE, OBSTACLE_RADIUS)];
    obstacles.extend(CLOUD.iter().map(|p| (*p, CLOUD_RADIUS)));
    let mut best = f64::INFINITY;
    for (centre, radius) in &obstacles {
        for (link, r) in &links {
            best = best.min(norm(sub(*centre, *link)) - r - radius);
        }
        best = best.min(sphere_to_hand(q, *centre, *radius));
    }
    best
}

/// The only pair checked for self-collision is base-hand (the others are adjacent).
fn closed_form_self(q: &[f64]) -> f64 {
    sphere_to_hand(q, [0.0; 3], 0.1)
}

/// `n` uniform configurations within the slider's limits.
pub fn configurations_in_limits(n: usize, seed: u64) -> Vec<Vec<f64>> {
    configurations(2, n, seed)
        .into_iter()
        .map(|q| vec![q[0] * 3.0 / std::f64::consts::PI, -0.15 + q[1] * 0.45 / 3.2])
        .collect()
}

fn column(answer: &Value, key: &str) -> Vec<f64> {
    answer[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} in {answer}"))
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect()
}

#[test]
fn a_urdf_robot_with_a_mesh_reports_its_joints_shapes_and_hull() {
    let app = TestApp::start();
    let state = app.create_env("slider", &slider_spec(60));
    assert_eq!(state["dof"], json!(2));
    assert_eq!(state["joints"], json!(["turn", "reach"]));
    assert_eq!(state["joint_limits"], json!([[-3.0, 3.0], [-0.6, 0.3]]));
    let urdf = &state["urdf"];
    assert_eq!(urdf["name"], json!("slider"));
    assert_eq!(urdf["links"], json!(3));
    assert_eq!(urdf["collision_shapes"], json!(3));
    assert_eq!(urdf["self_collision_pairs"], json!(1), "{urdf}");
    assert_eq!(
        urdf["meshes"],
        json!([{"filename": "package://slider/hand.obj", "link": "hand",
                "used_as": "convex_hull", "vertices": 8, "hull_vertices": 8}])
    );
    assert_eq!(state["samples"], json!(60));
}

#[test]
fn exact_answers_gradients_and_self_distance_equal_the_closed_forms() {
    let app = TestApp::start();
    app.create_env("slider", &slider_spec(0));
    let qs = configurations_in_limits(200, 11);
    let answer = app.query_ok(
        "slider",
        &json!({"configurations": qs, "mode": "exact", "gradient": true, "self_distance": true}),
    );
    let distance = column(&answer, "distance");
    let own = column(&answer, "self_distance");
    for (i, q) in qs.iter().enumerate() {
        let want = closed_form(q);
        assert!(
            (distance[i] - want).abs() < 1e-6,
            "q {q:?}: {} vs {want}",
            distance[i]
        );
        let want_self = closed_form_self(q);
        assert!(
            (own[i] - want_self).abs() < 1e-6,
            "self at {q:?}: {} vs {want_self}",
            own[i]
        );
        let h = 1e-6;
        for j in 0..2 {
            let (mut up, mut down) = (q.clone(), q.clone());
            up[j] += h;
            down[j] -= h;
            let numeric = (closed_form(&up) - closed_form(&down)) / (2.0 * h);
            let given = answer["gradient"][i][j].as_f64().expect("gradient");
            // a tie between two closest pairs has no derivative; those are rare and skipped
            let kink = (closed_form(&up) + closed_form(&down) - 2.0 * want).abs() > 1e-9;
            assert!(
                kink || (given - numeric).abs() < 1e-4,
                "d/dq{j} at {q:?}: {given} vs {numeric}"
            );
        }
    }
    // a hand slid back against the base penetrates it, and the answer says how deep
    let touching = app.query_ok(
        "slider",
        &json!({"configurations": [[0.4, -0.6]], "mode": "exact", "self_distance": true}),
    );
    assert!((column(&touching, "self_distance")[0] - 0.05).abs() < 1e-6);
}

#[test]
fn model_hybrid_oracle_uploads_pinned_versions_and_a_restart() {
    let mut app = TestApp::start();
    app.create_env("slider", &slider_spec(150));
    let qs = configurations_in_limits(300, 12);
    let truth: Vec<f64> = qs.iter().map(|q| closed_form(q)).collect();
    let model = app.query_ok("slider", &json!({"configurations": qs}));
    let mean = column(&model, "distance");
    let spread = column(&model, "std");
    assert!(spread.iter().all(|s| *s > 0.0 && s.is_finite()));
    let average = truth.iter().sum::<f64>() / truth.len() as f64;
    let constant_error = truth.iter().map(|t| (t - average).abs()).sum::<f64>();
    let model_error = mean
        .iter()
        .zip(&truth)
        .map(|(m, t)| (m - t).abs())
        .sum::<f64>();
    assert!(
        model_error < 0.5 * constant_error,
        "the GP ({model_error}) should beat a constant ({constant_error})"
    );

    let oracle = app.query_ok(
        "slider",
        &json!({"configurations": qs[..20], "mode": "oracle", "oracle_samples": 5}),
    );
    for (got, want) in column(&oracle, "distance").iter().zip(&truth) {
        assert!((got - want).abs() < 0.03, "reading {got} vs {want}");
    }
    let hybrid = app.query_ok(
        "slider",
        &json!({"configurations": qs, "mode": "hybrid", "threshold": 0.3}),
    );
    let lower = column(&hybrid, "lower_bound");
    let sources = hybrid["source"].as_array().expect("source");
    for i in 0..qs.len() {
        if sources[i] == json!("model") {
            assert!(lower[i] >= 0.3, "a model answer below the threshold");
        }
    }
    assert!(sources.iter().any(|s| s == "oracle"));

    let upload = json!({"configurations": [[0.3, -0.2], [1.2, 0.1]],
                        "distances": [closed_form(&[0.3, -0.2]), closed_form(&[1.2, 0.1])]});
    app.upload("slider", &upload).expect(200);
    let state = app.get_env("slider").json();
    assert_eq!(state["model_version"], json!(2));
    assert_eq!(state["samples"], json!(152));
    let pinned = app.query_ok("slider", &json!({"configurations": qs, "model_version": 1}));
    assert_eq!(
        pinned["distance"], model["distance"],
        "version 1 answers as before"
    );

    let current = app.query_ok("slider", &json!({"configurations": qs}));
    app.restart();
    let after = app.get_env("slider").json();
    assert_eq!(after["joints"], state["joints"]);
    assert_eq!(after["urdf"], state["urdf"]);
    assert_eq!(after["model_version"], json!(2));
    let again = app.query_ok("slider", &json!({"configurations": qs}));
    assert_eq!(
        again["distance"], current["distance"],
        "the same model after a restart"
    );
}

#[test]
fn bad_3d_specs_are_refused_with_their_reason_and_nothing_is_created() {
    let app = TestApp::start();
    let refused = |name: &str, spec: Value, words: &[&str]| {
        let message = app.put_env(name, &spec).expect_error_message(&[400, 422]);
        for word in words {
            assert!(
                message.contains(word),
                "{name}: {message:?} should name {word:?}"
            );
        }
        app.get_env(name).expect(404);
    };
    let with_robot = |robot: Value| {
        let mut spec = slider_spec(0);
        spec["robot"] = robot;
        spec
    };
    let mesh = slider_spec(0)["robot"]["meshes"].clone();
    refused(
        "malformed",
        with_robot(json!({"urdf": "<robot name=\"x\"><link name=\"a\">", "meshes": mesh})),
        &["urdf"],
    );
    refused(
        "no-mesh",
        with_robot(json!({"urdf": SLIDER_URDF})),
        &["package://slider/hand.obj"],
    );
    refused(
        "bad-base64",
        with_robot(json!({"urdf": SLIDER_URDF,
                          "meshes": {"package://slider/hand.obj": "not base64!"}})),
        &["base64"],
    );
    refused(
        "unknown-tip",
        with_robot(json!({"urdf": SLIDER_URDF, "meshes": mesh, "tip_link": "gripper"})),
        &["gripper"],
    );
    refused(
        "both",
        with_robot(json!({"urdf": SLIDER_URDF, "meshes": mesh,
                          "links": [{"length": 1.0, "width": 0.2}]})),
        &["links", "urdf"],
    );
    let mut zero = slider_spec(0);
    zero["obstacles"][0]["pose"]["orientation"] = json!([0.0, 0.0, 0.0, 0.0]);
    refused("zero-quaternion", zero, &["quaternion"]);
    let mut polygon = slider_spec(0);
    polygon["obstacles"] = json!([{"polygon": [[1.0, 0.0], [2.0, 0.0], [2.0, 1.0]]}]);
    refused("polygon-for-3d", polygon, &["polygon"]);
    let mut two = slider_spec(0);
    two["obstacles"][0]["box"] = json!({"size": [0.1, 0.1, 0.1]});
    refused("two-shapes", two, &["box", "sphere"]);
    let mut planar = quick_spec(2, 0);
    planar["obstacles"] = json!([{"box": {"size": [0.1, 0.1, 0.1]}}]);
    refused("box-for-planar", planar, &["box"]);
    let mut flat = slider_spec(0);
    flat["obstacles"] =
        json!([{"convex": {"points": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]}}]);
    refused("flat-hull", flat, &["convex"]);
    let mut negative = slider_spec(0);
    negative["obstacles"] = json!([{"sphere": {"radius": -0.1}}]);
    refused("negative-radius", negative, &["radius"]);

    // self_distance belongs to robots given by URDF
    app.create_env("planar", &quick_spec(2, 0));
    let message = app
        .query(
            "planar",
            &json!({"configurations": [[0.1, 0.2]], "self_distance": true}),
        )
        .expect_error_message(&[422]);
    assert!(message.contains("self_distance"), "{message}");
}

#[test]
fn the_panda_example_is_the_panda_urdf_among_a_table_and_three_obstacles() {
    let root = repo_root();
    let text = std::fs::read_to_string(root.join("examples/panda_environment.json"))
        .expect("examples/panda_environment.json");
    let spec: Value = serde_json::from_str(&text).expect("JSON");
    let urdf = std::fs::read_to_string(root.join("examples/panda.urdf")).expect("panda.urdf");
    assert_eq!(
        spec["robot"]["urdf"],
        json!(urdf),
        "the example inlines examples/panda.urdf"
    );
    let app = TestApp::start();
    let mut quick = spec.clone();
    quick["training"] = json!({"samples": 0});
    let state = app.create_env("panda", &quick);
    assert_eq!(state["dof"], json!(7));
    assert_eq!(state["joints"][0], json!("panda_joint1"));
    assert!(
        state["urdf"]["self_collision_pairs"]
            .as_u64()
            .expect("pairs")
            > 20
    );
    // the Panda's "ready" pose is clear of the scene and of itself
    let ready = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    let answer = app.query_ok(
        "panda",
        &json!({"configurations": [ready], "mode": "exact", "self_distance": true}),
    );
    assert!(column(&answer, "distance")[0] > 0.05, "{answer}");
    assert!(column(&answer, "self_distance")[0] > 0.0, "{answer}");
}
