//! `clearance plan` end to end: the real server, a small 3-DOF environment, the real binary's
//! `plan` subcommand, and its one JSON line checked against the contract and the geometry.

use crate::support::{quick_spec, small_scene, TestApp};
use clearance_core::planning::{dense_min_distance, max_step};
use serde_json::Value;
use std::process::Command;

const START: [f64; 3] = [-1.2, 0.4, 0.3];
const GOAL: [f64; 3] = [1.2, -0.4, -0.3];

fn csv(q: &[f64]) -> String {
    q.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// Runs `clearance plan` with `args`; returns (exit code, stdout, stderr).
fn plan(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_clearance"))
        .arg("plan")
        .args(args)
        .output()
        .expect("run clearance plan");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn path_of(answer: &Value) -> Vec<Vec<f64>> {
    answer["path"]
        .as_array()
        .expect("path array")
        .iter()
        .map(|q| {
            q.as_array()
                .expect("waypoint array")
                .iter()
                .map(|x| x.as_f64().expect("number"))
                .collect()
        })
        .collect()
}

fn app_with_env() -> TestApp {
    let app = TestApp::start();
    app.create_env("arm3", &quick_spec(3, 150));
    app
}

#[test]
fn plans_a_clear_path_through_the_service() {
    let app = app_with_env();
    let base = app.base_url();
    let (start, goal) = (csv(&START), csv(&GOAL));
    // the straight joint-space line sweeps the arm through the obstacle
    let scene = small_scene(3);
    let straight = vec![START.to_vec(), GOAL.to_vec()];
    assert!(dense_min_distance(&scene, &straight, 0.01).0 < 0.0);
    for query_mode in ["model", "exact"] {
        let args = [
            "--server",
            &base,
            "--env",
            "arm3",
            "--start",
            &start,
            "--goal",
            &goal,
            "--waypoints",
            "40",
            "--dq",
            "0.2",
            "--d-min",
            "0.2",
            "--seed",
            "3",
            "--query-mode",
            query_mode,
        ];
        let (code, stdout, stderr) = plan(&args);
        assert_eq!(code, 0, "{query_mode}: stderr {stderr}");
        let lines: Vec<&str> = stdout.lines().collect();
        assert_eq!(lines.len(), 1, "one JSON line: {stdout}");
        let answer: Value = serde_json::from_str(lines[0]).expect("JSON");
        let path = path_of(&answer);
        assert_eq!(path.len(), 40);
        assert_eq!(path[0], START.to_vec(), "start exact");
        assert_eq!(path[39], GOAL.to_vec(), "goal exact");
        assert!(max_step(&path) <= 0.2 + 1e-6, "step {}", max_step(&path));
        let length = answer["length"].as_f64().expect("length");
        let min_distance = answer["min_distance"].as_f64().expect("min_distance");
        assert!(length > 0.0);
        assert!(
            min_distance >= 0.2 - 0.02,
            "{query_mode}: model min {min_distance}"
        );
        assert!(answer["iterations"].as_u64().expect("iterations") > 0);
        assert!(answer["seconds"].as_f64().expect("seconds") >= 0.0);
        let truth = dense_min_distance(&scene, &path, 0.01).0;
        if query_mode == "exact" {
            assert!(truth >= 0.2 - 0.03, "exact mode: true min {truth}");
        } else {
            assert!(truth > 0.0, "model mode: true min {truth}");
        }
    }
    // clearance maximisation keeps farther away than the constrained path
    let args = [
        "--server",
        &base,
        "--env",
        "arm3",
        "--start",
        &start,
        "--goal",
        &goal,
        "--mode",
        "maximize",
        "--query-mode",
        "exact",
    ];
    let (code, stdout, stderr) = plan(&args);
    assert_eq!(code, 0, "maximize: {stderr}");
    let answer: Value = serde_json::from_str(stdout.trim()).expect("JSON");
    assert!(
        answer["min_distance"].as_f64().expect("min") > 0.3,
        "{answer}"
    );
}

#[test]
fn clear_errors_for_bad_input() {
    let app = app_with_env();
    let base = app.base_url();
    let (start, goal) = (csv(&START), csv(&GOAL));
    let cases: [(&str, Vec<&str>, &str); 4] = [
        (
            "unreachable server",
            vec!["--server", "http://127.0.0.1:9", "--env", "arm3"],
            "cannot reach",
        ),
        (
            "bad URL",
            vec!["--server", "not a url", "--env", "arm3"],
            "http://",
        ),
        (
            "unknown environment",
            vec!["--server", &base, "--env", "nope"],
            "not found",
        ),
        (
            "wrong length",
            vec!["--server", &base, "--env", "arm3", "--waypoints", "40"],
            "joint",
        ),
    ];
    for (what, mut args, needle) in cases {
        let short = "0.1,0.2";
        if what == "wrong length" {
            args.extend(["--start", short, "--goal", &goal]);
        } else {
            args.extend(["--start", &start, "--goal", &goal]);
        }
        let (code, stdout, stderr) = plan(&args);
        assert_eq!(code, 1, "{what}: exit code, stderr {stderr}");
        assert!(stdout.is_empty(), "{what}: stdout {stdout}");
        assert!(
            stderr.contains(needle),
            "{what}: stderr {stderr:?} lacks {needle:?}"
        );
    }
}
