//! `clearance plan` end to end: the real server, the real binary's `plan` subcommand, its one
//! JSON line checked against the contract and the true geometry, and its exit codes.

use crate::support::{paper_spec, quick_spec, small_scene, AppOptions, TestApp};
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::planning::{dense_min_distance, max_step};
use clearance_core::scenario::paper_arm;
use serde_json::Value;
use std::process::Command;
use std::time::Instant;

/// The README's example, verbatim but for the server's address.
const README_START: &str = "-0.5,0,0,0,0,0,0";
const README_GOAL: &str = "1.2,0,0,0,0,0,0";

fn floats(csv: &str) -> Vec<f64> {
    csv.split(',').map(|x| x.parse().expect("number")).collect()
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

/// The quickstart's scene (`examples/paper_environment.json`).
fn paper_scene() -> Scene {
    let spec = paper_spec();
    let polygon: Vec<[f64; 2]> =
        serde_json::from_value(spec["obstacles"][0]["polygon"].clone()).expect("polygon");
    Scene::new(
        paper_arm(7),
        vec![Obstacle::new(0, polygon).expect("obstacle")],
    )
}

/// One JSON line, certified, start and goal exact, true clearance kept densely.
fn check_certified(stdout: &str, scene: &Scene, start: &[f64], goal: &[f64], what: &str) -> Value {
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "{what}: one JSON line: {stdout}");
    let answer: Value = serde_json::from_str(lines[0]).expect("JSON");
    assert_eq!(answer["certified"], Value::Bool(true), "{what}: {answer}");
    for key in ["check_points", "oracle_calls", "repairs", "requests"] {
        assert!(answer[key].is_u64(), "{what}: {key} in {answer}");
    }
    let min_lower_bound = answer["min_lower_bound"].as_f64().expect("min_lower_bound");
    assert!(min_lower_bound >= 0.2, "{what}: {min_lower_bound}");
    let p = answer["point_confidence"]
        .as_f64()
        .expect("point_confidence");
    assert!(p > 0.95 && p < 1.0, "{what}: per-point confidence {p}");
    let path = path_of(&answer);
    assert_eq!(path[0], start, "{what}: start exact");
    assert_eq!(*path.last().expect("goal"), goal, "{what}: goal exact");
    assert!(
        max_step(&path) <= 0.2 + 1e-6,
        "{what}: step {}",
        max_step(&path)
    );
    let truth = dense_min_distance(scene, &path, 0.005).0;
    assert!(
        truth >= 0.2,
        "{what}: certified, yet the true minimum is {truth}"
    );
    answer
}

#[test]
fn the_readme_example_plans_and_certifies_at_the_first_try() {
    let app = TestApp::start();
    app.create_env("paper", &paper_spec());
    let base = app.base_url();
    let scene = paper_scene();
    let (start, goal) = (floats(README_START), floats(README_GOAL));
    let readme = [
        "--server",
        &base,
        "--env",
        "paper",
        "--start",
        README_START,
        "--goal",
        README_GOAL,
    ];
    let timer = Instant::now();
    let (code, stdout, stderr) = plan(&readme);
    let seconds = timer.elapsed().as_secs_f64();
    assert_eq!(code, 0, "README example: stderr {stderr}");
    let answer = check_certified(&stdout, &scene, &start, &goal, "README example");
    let requests = answer["requests"].as_u64().expect("requests");
    println!("README example: {seconds:.2} s, {requests} requests, {answer}");
    assert!(requests <= 300, "{requests} requests");
    // other RRT seeds, the exact mode, and the other objective plan as well
    let variants: [&[&str]; 4] = [
        &["--rrt-seed", "1"],
        &["--rrt-seed", "2"],
        &["--query-mode", "exact"],
        &["--objective", "maximize"],
    ];
    for extra in variants {
        let args: Vec<&str> = readme.iter().chain(extra).copied().collect();
        let (code, stdout, stderr) = plan(&args);
        let what = format!("{extra:?}");
        assert_eq!(code, 0, "{what}: stderr {stderr}");
        check_certified(&stdout, &scene, &start, &goal, &what);
    }
}

#[test]
fn other_ends_on_either_side_of_the_obstacle() {
    let app = TestApp::start();
    app.create_env("paper", &paper_spec());
    let base = app.base_url();
    let scene = paper_scene();
    // the obstacle's bearing is about 0.3 rad; ends bent, not in line
    let ends = [
        ("-0.9,0.2,0.1,-0.1,0,0.2,0", "1.5,-0.2,0,0.1,0.1,-0.2,0"),
        (
            "-0.3,-0.4,0.3,0.2,-0.2,0.1,0.3",
            "0.9,0.5,-0.3,0,0.2,0,-0.1",
        ),
    ];
    for (start, goal) in ends {
        let (s, g) = (floats(start), floats(goal));
        assert!(scene.signed_distance(&s) > 0.5 && scene.signed_distance(&g) > 0.5);
        let args = [
            "--server", &base, "--env", "paper", "--start", start, "--goal", goal, "--quiet",
        ];
        let (code, stdout, stderr) = plan(&args);
        assert_eq!(code, 0, "{start} -> {goal}: stderr {stderr}");
        check_certified(&stdout, &scene, &s, &g, start);
        assert!(stderr.is_empty(), "--quiet prints nothing: {stderr}");
    }
}

#[test]
fn an_uncertifiable_path_is_printed_marked_and_exits_5() {
    let app = TestApp::start();
    app.create_env("arm3", &quick_spec(3, 150));
    let base = app.base_url();
    // two check points cannot certify a path that bends around the obstacle
    let args = [
        "--server",
        &base,
        "--env",
        "arm3",
        "--start",
        "-1.2,0.4,0.3",
        "--goal",
        "1.2,-0.4,-0.3",
        "--check-points",
        "2",
        "--repairs",
        "0",
    ];
    let straight = vec![vec![-1.2, 0.4, 0.3], vec![1.2, -0.4, -0.3]];
    assert!(dense_min_distance(&small_scene(3), &straight, 0.01).0 < 0.0);
    let (code, stdout, stderr) = plan(&args);
    assert_eq!(code, 5, "stderr {stderr}");
    let answer: Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert_eq!(answer["certified"], Value::Bool(false));
    assert!(answer["reason"].is_string(), "{answer}");
    assert!(stderr.contains("NOT certified"), "{stderr}");
}

#[test]
fn clear_messages_and_exit_codes_for_bad_input() {
    let app = TestApp::start();
    app.create_env("arm3", &quick_spec(3, 150));
    let base = app.base_url();
    let (start, goal) = ("-1.2,0.4,0.3", "1.2,-0.4,-0.3");
    let cases: [(&str, Vec<&str>, i32, &str); 7] = [
        (
            "server down",
            vec!["--server", "http://127.0.0.1:9", "--env", "arm3"],
            3,
            "cannot reach",
        ),
        (
            "bad URL",
            vec!["--server", "not a url", "--env", "arm3"],
            2,
            "http://",
        ),
        (
            "unknown environment",
            vec!["--server", &base, "--env", "nope"],
            2,
            "not found",
        ),
        (
            "dimension mismatch",
            vec!["--server", &base, "--env", "arm3", "--start", "0.1,0.2"],
            2,
            "joint",
        ),
        (
            "start outside the limits",
            vec!["--server", &base, "--env", "arm3", "--start", "4,0,0"],
            2,
            "limits",
        ),
        (
            "start in collision",
            vec![
                "--server",
                &base,
                "--env",
                "arm3",
                "--start",
                "0,0,0",
                "--query-mode",
                "exact",
            ],
            4,
            "in collision",
        ),
        (
            "bad confidence",
            vec!["--server", &base, "--env", "arm3", "--confidence", "1.5"],
            2,
            "confidence",
        ),
    ];
    for (what, mut args, want, needle) in cases {
        if !args.contains(&"--start") {
            args.extend(["--start", start]);
        }
        args.extend(["--goal", goal]);
        let (code, stdout, stderr) = plan(&args);
        assert_eq!(code, want, "{what}: exit code, stderr {stderr}");
        assert!(stdout.is_empty(), "{what}: stdout {stdout}");
        assert!(
            stderr.contains(needle),
            "{what}: stderr {stderr:?} lacks {needle:?}"
        );
    }
}

#[test]
fn a_plan_survives_a_503_by_retrying() {
    // one request at a time, refused at once when it is taken
    let app = AppOptions::default()
        .arg("--concurrency-limit", 1)
        .arg("--queue-wait-ms", 0)
        .start();
    app.create_env("e", &quick_spec(2, 30));
    // a synchronous PUT whose sensor takes 1.5 s holds the one turn meanwhile
    let mut slow = quick_spec(2, 10);
    slow["oracle"]["latency_ms"] = serde_json::json!(1_500);
    std::thread::scope(|s| {
        let hog = s.spawn(|| app.put_env("hog", &slow));
        std::thread::sleep(std::time::Duration::from_millis(300));
        let base = app.base_url();
        let (code, stdout, stderr) = plan(&[
            "--server",
            &base,
            "--env",
            "e",
            "--start",
            "2.0,0.5",
            "--goal",
            "2.5,-0.5",
            "--query-mode",
            "exact",
            "--quiet",
        ]);
        assert!(
            [0, 5].contains(&code),
            "exit {code} after a 503: {stderr}{stdout}"
        );
        assert_eq!(hog.join().expect("hog").status, 201);
    });
    let page = app.metrics();
    assert!(
        !page.contains("clearance_requests_shed_total 0\n"),
        "nothing was refused: the test did not test a retry"
    );
}
