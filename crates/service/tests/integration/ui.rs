//! The page (`GET /ui`) and its data routes (`/ui/api/...`) against the real server; then the
//! page itself in a real browser: headless Chromium driven by Playwright for Python
//! (`crates/service/tests/ui/test_page.py`).
//!
//! The browser test needs `$CLEARANCE_PYTHON` with `playwright` and pytest installed and
//! Debian's Chromium (`$CLEARANCE_CHROMIUM`, default `/usr/bin/chromium`); `.ci/run` installs
//! both. Without them it fails under `CI` and otherwise says it was not run. Its screenshots
//! go to `$CLEARANCE_UI_SCREENSHOTS` (default `target/tmp/ui-screenshots`), printed.

use crate::support::{floats, paper_spec, quick_spec, repo_root, AppOptions, TestApp};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

const TOKEN: &str = "ui-test-token";

fn app_with_token() -> TestApp {
    AppOptions::default().token(TOKEN).start()
}

fn paths(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("array").iter().map(floats).collect()
}

#[test]
fn the_page_loads_without_a_token_and_its_data_needs_one() {
    let app = app_with_token();
    app.create_env("e", &quick_spec(3, 40));
    for (path, kind) in [
        ("/ui", "text/html"),
        ("/ui/app.js", "text/javascript"),
        ("/ui/app.css", "text/css"),
    ] {
        let reply = app.call("GET", path).no_token().send();
        reply.expect(200);
        assert!(
            reply.header("content-type").unwrap_or("").starts_with(kind),
            "{path}"
        );
        let policy = reply.header("content-security-policy").unwrap_or("");
        assert!(
            policy.contains("default-src 'none'") && policy.contains("connect-src 'self'"),
            "{path}: {policy}"
        );
        assert_eq!(reply.header("x-content-type-options"), Some("nosniff"));
    }
    let page = app.call("GET", "/ui").no_token().send().body;
    assert!(
        page.contains(r#"<script src="/ui/app.js" defer></script>"#),
        "{page}"
    );
    // nothing from elsewhere: no attribute of the page names another origin
    let foreign: Vec<&str> = page
        .split(['"', '\''])
        .filter(|s| s.contains("//"))
        .collect();
    assert!(
        foreign.is_empty(),
        "the page names other origins: {foreign:?}"
    );
    let config = app.call("GET", "/ui/config").no_token().send();
    assert_eq!(config.expect(200).json()["token_required"], true);
    for (method, path, body) in [
        ("GET", "/ui/api/environments/e/scene", None),
        (
            "POST",
            "/ui/api/environments/e/pose",
            Some(json!({"configurations": [[0, 0, 0]]})),
        ),
        (
            "POST",
            "/ui/api/environments/e/plan",
            Some(json!({"start": [0, 0, 0], "goal": [0, 0, 0]})),
        ),
    ] {
        let call = app.call(method, path).no_token();
        let call = match &body {
            Some(b) => call.json(b),
            None => call,
        };
        assert_eq!(call.send().expect_error(&[401]), "unauthorized", "{path}");
    }
    let missing = app.call("GET", "/ui/api/environments/nope/scene").send();
    assert_eq!(missing.expect_error(&[404]), "environment_not_found");
    let bad_name = app
        .call("GET", "/ui/api/environments/bad%20name/scene")
        .send();
    assert_eq!(bad_name.expect_error(&[400]), "invalid_name");
}

#[test]
fn the_scene_and_the_poses_are_the_geometry_the_distances_come_from() {
    let app = TestApp::start();
    let spec = quick_spec(3, 40);
    app.create_env("e", &spec);
    let scene = app.get("/ui/api/environments/e/scene").expect(200).json();
    assert_eq!(scene["dimensions"], 2);
    assert_eq!(scene["exact"], true);
    assert_eq!(
        scene["obstacles"][0]["polygon"],
        spec["obstacles"][0]["polygon"]
    );
    assert_eq!(scene["samples"]["total"], 40);
    assert_eq!(scene["samples"]["tips"].as_array().map(Vec::len), Some(40));
    assert_eq!(paths(&scene["joint_limits"]).len(), 3);
    let qs = crate::support::configurations(3, 25, 11);
    let posed = app
        .call("POST", "/ui/api/environments/e/pose")
        .json(&json!({"configurations": qs}))
        .send();
    let posed = posed.expect(200).json();
    let exact = app.query_ok("e", &json!({"configurations": qs, "mode": "exact"}));
    let exact = floats(&exact["distance"]);
    for (k, pose) in posed["poses"].as_array().expect("poses").iter().enumerate() {
        // the nearest pair is the exact query's, bit for bit
        assert_eq!(
            pose["closest"]["distance"].as_f64(),
            Some(exact[k]),
            "pose {k}"
        );
        let links = pose["links"].as_array().expect("links");
        assert_eq!(links.len(), 3);
        // the last link's far edge is centred on the tip
        let corners = paths(&links[2]["polygon"]);
        let tip = floats(&pose["tip"]);
        let mid = [
            (corners[0][0] + corners[3][0]) / 2.0,
            (corners[0][1] + corners[3][1]) / 2.0,
        ];
        assert!(
            (mid[0] - tip[0]).abs() < 1e-9 && (mid[1] - tip[1]).abs() < 1e-9,
            "{mid:?} {tip:?}"
        );
    }
    // bad input: a clear 422, like a query's
    for (body, code) in [
        (
            json!({"configurations": [[0.0, 0.0]]}),
            "invalid_configuration",
        ),
        (json!({"configurations": []}), "invalid_configuration"),
        (
            json!({"configurations": [[0, 0, 0]], "extra": 1}),
            "invalid_body",
        ),
        (json!({"configurations": "no"}), "invalid_body"),
    ] {
        let reply = app
            .call("POST", "/ui/api/environments/e/pose")
            .json(&body)
            .send();
        assert_eq!(reply.expect_error(&[422]), code, "{body}");
    }
}

/// Runs `clearance plan` against `app` with `extra` flags: its JSON line.
fn cli_plan(app: &TestApp, start: &str, goal: &str, extra: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_clearance"))
        .args([
            "plan",
            "--server",
            &app.base_url(),
            "--env",
            "paper",
            "--start",
            start,
        ])
        .args(["--goal", goal, "--quiet"])
        .args(extra)
        .output()
        .expect("run clearance plan");
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn the_pages_plan_is_clearance_plans_with_its_check_points() {
    let app = TestApp::start();
    app.create_env("paper", &paper_spec());
    let (start, goal) = ("-0.5,0,0,0,0,0,0", "1.2,0,0,0,0,0,0");
    let body = |mode: &str| json!({"start": [-0.5, 0, 0, 0, 0, 0, 0], "goal": [1.2, 0, 0, 0, 0, 0, 0], "mode": mode});
    // the noise-free geometry: both planners see the same answers, so the same path
    let route = app
        .call("POST", "/ui/api/environments/paper/plan")
        .json(&body("exact"))
        .send();
    let route = route.expect(200).json();
    let cli = cli_plan(&app, start, goal, &["--query-mode", "exact"]);
    assert_eq!(route["path"], cli["path"], "the route's path is the CLI's");
    assert_eq!(route["certified"], true);
    assert_eq!(route["check_points"], cli["check_points"]);
    assert_eq!(route["model_version"], 1);
    // the model's bound and the sensor: every check point on the path, in order
    let plan = app
        .call("POST", "/ui/api/environments/paper/plan")
        .json(&body("model"))
        .send();
    let plan = plan.expect(200).json();
    let checks = plan["checks"].as_array().expect("checks");
    assert_eq!(
        checks.len() as u64,
        plan["check_points"].as_u64().expect("count")
    );
    let segments = (plan["path"].as_array().expect("path").len() - 1) as f64;
    let ats: Vec<f64> = checks
        .iter()
        .map(|c| c["at"].as_f64().expect("at"))
        .collect();
    assert_eq!(ats[0], 0.0);
    assert_eq!(*ats.last().expect("last"), segments);
    assert!(
        ats.windows(2).all(|w| w[0] < w[1]),
        "in path order: {ats:?}"
    );
    for c in checks {
        let readings = c["readings"].as_u64().expect("readings");
        match c["source"].as_str() {
            Some("model") => assert!(readings == 0 && c["estimate"].is_null(), "{c}"),
            Some("sensor") => assert!(readings > 0 && c["estimate"].is_number(), "{c}"),
            other => panic!("source {other:?}"),
        }
    }
    if plan["certified"] == true {
        let lowest = checks
            .iter()
            .filter_map(|c| c["lower_bound"].as_f64())
            .fold(f64::INFINITY, f64::min);
        assert!(
            lowest >= plan["min_lower_bound"].as_f64().expect("min"),
            "{lowest}"
        );
        assert_eq!(plan["violations"], json!([]));
    }
}

#[test]
fn plans_refuse_bad_input_and_stop_with_their_request() {
    // trained under the default timeout, then served under one shorter than a plan
    let mut trained = TestApp::start();
    trained.create_env("paper", &paper_spec());
    trained.stop();
    let app = AppOptions::default()
        .data_dir(trained.data_dir())
        .arg("--request-timeout-ms", 100)
        .start();
    let plan = |body: Value| {
        app.call("POST", "/ui/api/environments/paper/plan")
            .json(&body)
            .send()
    };
    let zeros = json!([0, 0, 0, 0, 0, 0, 0]);
    for (body, code) in [
        (json!({"start": [0, 0], "goal": zeros}), "invalid_argument"),
        (
            json!({"start": zeros, "goal": zeros, "d_min": 1e9}),
            "invalid_argument",
        ),
        (
            json!({"start": zeros, "goal": zeros, "mode": "nope"}),
            "invalid_body",
        ),
        (
            json!({"start": zeros, "goal": zeros, "rrt_nodes": 1e9}),
            "invalid_body",
        ),
        // the straight arm at 0.3 rad lies through the hexagon
        (
            json!({"start": [0.3, 0, 0, 0, 0, 0, 0], "goal": zeros, "mode": "exact"}),
            "no_path",
        ),
    ] {
        assert_eq!(plan(body.clone()).expect_error(&[422]), code, "{body}");
    }
    // a plan longer than the request timeout is answered 504 and stops: the sensor and the
    // model answer nothing more for it
    let slow = json!({"start": [-0.5, 0, 0, 0, 0, 0, 0], "goal": [1.2, 0, 0, 0, 0, 0, 0], "mode": "hybrid"});
    assert_eq!(plan(slow).expect_error(&[504]), "request_timeout");
    let answered = || {
        let text = app.metrics();
        text.lines()
            .filter(|l| l.starts_with("clearance_configurations_answered_total"))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum::<f64>()
    };
    std::thread::sleep(Duration::from_millis(500));
    let before = answered();
    std::thread::sleep(Duration::from_millis(800));
    assert_eq!(answered(), before, "the plan went on after its 504");
    app.get("/healthz").expect(200);
}

/// Whether `CI` is set to a true value.
fn in_ci() -> bool {
    std::env::var("CI")
        .is_ok_and(|v| matches!(v.trim().to_ascii_lowercase().as_str(), "true" | "1" | "yes"))
}

/// The Python with Playwright and the Chromium to drive, or why there are none.
fn browser() -> Result<(PathBuf, PathBuf), String> {
    let python = std::env::var_os("CLEARANCE_PYTHON")
        .filter(|p| !p.is_empty())
        .ok_or("CLEARANCE_PYTHON is not set (a python with `pip install playwright pytest`)")?;
    let chromium = std::env::var_os("CLEARANCE_CHROMIUM")
        .filter(|p| !p.is_empty())
        .map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    if !chromium.exists() {
        return Err(format!(
            "no browser at {} (apt-get install chromium)",
            chromium.display()
        ));
    }
    let probe = Command::new(&python)
        .args(["-c", "import playwright, pytest"])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        return Err(format!(
            "{python:?} lacks playwright or pytest (pip install playwright pytest)"
        ));
    }
    Ok((PathBuf::from(python), chromium))
}

#[test]
fn the_page_works_in_a_real_browser() {
    let (python, chromium) = match browser() {
        Ok(found) => found,
        Err(why) => {
            assert!(
                !in_ci(),
                "the browser test would be skipped under CI: {why}"
            );
            eprintln!("browser test not run: {why}");
            return;
        }
    };
    let shots = std::env::var_os("CLEARANCE_UI_SCREENSHOTS")
        .filter(|p| !p.is_empty())
        .map_or_else(
            || PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ui-screenshots"),
            PathBuf::from,
        );
    let app = app_with_token();
    app.create_env("paper", &paper_spec());
    app.create_env("small-field", &crate::support::quick_field_spec(3, 200));
    app.create_env("slider", &crate::spatial::slider_spec(60));
    // the README's Panda among its table and obstacles, with fewer samples
    let panda = std::fs::read_to_string(repo_root().join("examples/panda_environment.json"))
        .expect("examples/panda_environment.json");
    let mut panda: Value = serde_json::from_str(&panda).expect("JSON");
    panda["training"] = json!({"samples": 100, "seed": 7});
    app.create_env("panda", &panda);
    let out = Command::new(&python)
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "crates/service/tests/ui",
        ])
        .current_dir(repo_root())
        .env("CLEARANCE_UI_URL", app.base_url())
        .env("CLEARANCE_UI_TOKEN", TOKEN)
        .env("CLEARANCE_UI_ENV", "paper")
        .env("CLEARANCE_UI_ENV3D", "slider")
        .env("CLEARANCE_UI_PANDA", "panda")
        .env("CLEARANCE_UI_SCREENSHOTS", &shots)
        .env("CLEARANCE_CHROMIUM", &chromium)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .unwrap_or_else(|e| panic!("running {python:?} -m pytest: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("UI screenshots: {}", shots.display());
    println!("{stdout}");
    assert!(
        out.status.success(),
        "the page's browser tests failed ({}):\n{stdout}\n{}\nserver log:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr),
        app.stderr_tail()
    );
    assert!(stdout.contains(" passed"), "pytest ran no test:\n{stdout}");
}

/// Errors of `value` against the named schema of `proto/openapi.yaml`.
fn schema_errors(schema: &str, value: &Value) -> Vec<String> {
    let doc = crate::contract::openapi();
    let reference = json!({"$ref": format!("#/components/schemas/{schema}")});
    crate::contract::check(&doc, &reference, value, "$")
}

fn near(a: &[f64], b: &[f64], tolerance: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tolerance)
}

fn length(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn a_robot_given_by_urdf_is_drawn_in_3d_with_the_exact_querys_nearest_pair() {
    let app = TestApp::start();
    app.create_env("slider", &crate::spatial::slider_spec(30));
    app.create_env("planar", &quick_spec(3, 20));
    let scene = app
        .get("/ui/api/environments/slider/scene")
        .expect(200)
        .json();
    let errors = schema_errors("UiScene", &scene);
    assert!(errors.is_empty(), "{errors:?}\n{scene}");
    assert_eq!(scene["dimensions"], 3);
    assert_eq!(scene["joints"], json!(["turn", "reach"]));
    assert_eq!(scene["exact"], true);
    assert_eq!(scene["plannable"], false);
    // the spec's shapes: the base's and the arm's spheres and the hand's mesh as its hull
    let shapes = scene["robot_shapes"].as_array().expect("robot_shapes");
    let described: Vec<(&str, &str)> = shapes
        .iter()
        .map(|s| {
            (
                s["link"].as_str().unwrap_or(""),
                s["kind"].as_str().unwrap_or(""),
            )
        })
        .collect();
    assert_eq!(
        described,
        [
            ("base", "sphere"),
            ("arm", "sphere"),
            ("hand", "convex_hull")
        ]
    );
    // every vertex of the hand's hull is a corner of the 0.1 m cube (the mesh is read as f32)
    let hand = paths(&shapes[2]["vertices"]);
    assert_eq!(hand.len(), 8, "{hand:?}");
    assert!(
        hand.iter()
            .all(|v| v.iter().all(|x| (x.abs() - 0.05).abs() < 1e-7)),
        "{hand:?}"
    );
    // the arm's sphere of radius 0.1 in its own frame (the pose places it 0.5 m out)
    for v in paths(&shapes[1]["vertices"]) {
        assert!((length([v[0], v[1], v[2]]) - 0.1).abs() < 1e-9, "{v:?}");
    }
    // the obstacles in the world frame: the sphere of radius 0.2 about (0, 1, 0), the cloud
    let sphere = &scene["obstacles"][0]["solid"];
    assert_eq!(sphere["kind"], "sphere");
    let vertices = paths(&sphere["vertices"]);
    assert!(!vertices.is_empty() && !sphere["triangles"].as_array().expect("t").is_empty());
    for v in &vertices {
        assert!(
            (length([v[0], v[1] - 1.0, v[2]]) - 0.2).abs() < 1e-9,
            "{v:?}"
        );
    }
    let cloud = &scene["obstacles"][1]["points"];
    assert_eq!(cloud["total"], 2);
    assert_eq!(cloud["radius"], 0.05);
    assert_eq!(
        paths(&cloud["positions"]),
        [[-1.0, 0.0, 0.0], [-1.0, 0.1, 0.0]]
    );
    assert_eq!(scene["samples"]["total"], 30);
    assert!(paths(&scene["samples"]["tips"])
        .iter()
        .all(|t| t.len() == 3));

    let qs = crate::support::configurations(2, 20, 5);
    let qs: Vec<Vec<f64>> = qs
        .iter()
        .map(|q| vec![q[0].clamp(-3.0, 3.0), q[1].clamp(-0.6, 0.3)])
        .collect();
    let posed = app
        .call("POST", "/ui/api/environments/slider/pose")
        .json(&json!({"configurations": qs}))
        .send();
    let posed = posed.expect(200).json();
    let errors = schema_errors("UiPoseAnswer", &posed);
    assert!(errors.is_empty(), "{errors:?}\n{posed}");
    let exact = app.query_ok("slider", &json!({"configurations": qs, "mode": "exact"}));
    let exact = floats(&exact["distance"]);
    for (k, pose) in posed["poses"].as_array().expect("poses").iter().enumerate() {
        let (theta, slide) = (qs[k][0], qs[k][1]);
        let closest = &pose["closest"];
        // the nearest pair is the exact query's, bit for bit
        assert_eq!(closest["distance"].as_f64(), Some(exact[k]), "pose {k}");
        // the hand turned by theta and slid out: its placement and the tip
        let out = 0.8 + slide;
        let hand_at = [out * theta.cos(), out * theta.sin(), 0.0];
        let placed = pose["shapes"].as_array().expect("shapes");
        assert_eq!(placed.len(), 3);
        assert!(
            near(&floats(&placed[2]["position"]), &hand_at, 1e-12),
            "{pose}"
        );
        let turn = [0.0, 0.0, (theta / 2.0).sin(), (theta / 2.0).cos()];
        let orientation = floats(&placed[2]["orientation"]);
        let flipped: Vec<f64> = turn.iter().map(|x| -x).collect();
        assert!(
            near(&orientation, &turn, 1e-12) || near(&orientation, &flipped, 1e-12),
            "{orientation:?} for {theta}"
        );
        assert!(near(&floats(&pose["tip"]), &hand_at, 1e-12), "{pose}");
        let arm_at = [0.5 * theta.cos(), 0.5 * theta.sin(), 0.0];
        assert!(
            near(&floats(&placed[1]["position"]), &arm_at, 1e-12),
            "{pose}"
        );
        assert!(
            near(&floats(&placed[0]["position"]), &[0.0; 3], 0.0),
            "{pose}"
        );
        // the witness point moved along the normal by the distance reaches the obstacle's
        // surface
        let (p, n, d) = (
            floats(&closest["point"]),
            floats(&closest["normal"]),
            exact[k],
        );
        let reached = [p[0] + n[0] * d, p[1] + n[1] * d, p[2] + n[2] * d];
        let gap = match closest["obstacle"].as_u64() {
            Some(0) => (length([reached[0], reached[1] - 1.0, reached[2]]) - 0.2).abs(),
            Some(1) => [[-1.0, 0.0, 0.0], [-1.0, 0.1, 0.0]]
                .iter()
                .map(|c: &[f64; 3]| {
                    (length([reached[0] - c[0], reached[1] - c[1], reached[2] - c[2]]) - 0.05).abs()
                })
                .fold(f64::INFINITY, f64::min),
            other => panic!("obstacle {other:?}"),
        };
        assert!(gap < 1e-6, "pose {k}: {closest} misses by {gap}");
        let shape = closest["shape"].as_u64().expect("shape") as usize;
        assert_eq!(
            closest["link"],
            json!(shape),
            "the slider's links have one shape each"
        );
    }
    // the planner plans for planar arms only so far: a clear 422, and the scene says so
    let plan = app
        .call("POST", "/ui/api/environments/slider/plan")
        .json(&json!({"start": [0, 0], "goal": [0.5, 0]}))
        .send();
    let message = plan.expect_error_message(&[422]);
    assert!(message.contains("planar arms only"), "{message}");
    // the planar scene and poses keep their shape and match the schemas too
    let planar = app
        .get("/ui/api/environments/planar/scene")
        .expect(200)
        .json();
    let errors = schema_errors("UiScene", &planar);
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(planar["plannable"], true);
    assert!(planar.get("robot_shapes").is_none());
    let posed = app
        .call("POST", "/ui/api/environments/planar/pose")
        .json(&json!({"configurations": [[0.1, 0.2, 0.3]]}))
        .send();
    let posed = posed.expect(200).json();
    let errors = schema_errors("UiPoseAnswer", &posed);
    assert!(errors.is_empty(), "{errors:?}");
    assert!(posed["poses"][0].get("shapes").is_none());
}
