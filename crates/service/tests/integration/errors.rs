//! Every class of bad input of the contract: the status class, the JSON error body
//! `{"error": {"code", "message"}}`, never a 5xx for a client's mistake, and the stored state
//! (GET state and a query answer) unchanged afterwards.

use crate::support::*;
use serde_json::{json, Value};

const ENV: &str = "arm";

/// A server with one 2-DOF environment with some samples.
fn app_with_env(options: AppOptions) -> TestApp {
    let app = options.start();
    app.create_env(ENV, &quick_spec(2, 30));
    app
}

/// What must not change: the list, the state, and a query answer.
fn snapshot(app: &TestApp) -> (Value, Value, Value) {
    let list = app.get("/v1/environments");
    list.expect(200);
    let state = app.get_env(ENV);
    state.expect(200);
    let answer = app.query_ok(
        ENV,
        &json!({"configurations": [[0.3, -0.2], [2.0, 1.0], [0.0, 0.0]]}),
    );
    (list.json(), state.json(), answer)
}

struct Checker<'a> {
    app: &'a TestApp,
    before: (Value, Value, Value),
}

impl<'a> Checker<'a> {
    fn new(app: &'a TestApp) -> Self {
        Self {
            app,
            before: snapshot(app),
        }
    }

    /// The reply is an error of one of `statuses` and the state is unchanged.
    #[track_caller]
    fn refused(&self, what: &str, statuses: &[u16], reply: Reply) -> (String, String) {
        assert!(
            reply.status < 500 || statuses.iter().any(|s| *s >= 500),
            "{what}: a client mistake got {}: {}",
            reply.status,
            reply.body
        );
        let code = reply.expect_error(statuses);
        let message = reply.json()["error"]["message"]
            .as_str()
            .unwrap_or("")
            .to_string();
        assert_eq!(
            snapshot(self.app),
            self.before,
            "{what} changed the stored state"
        );
        (code, message)
    }

    fn put(&self, name: &str, body: &str) -> Reply {
        self.app
            .call("PUT", &format!("/v1/environments/{name}"))
            .raw_json(body)
            .send()
    }

    fn query(&self, body: &str) -> Reply {
        self.app
            .call("POST", &format!("/v1/environments/{ENV}/query"))
            .raw_json(body)
            .send()
    }

    fn samples(&self, body: &str) -> Reply {
        self.app
            .call("POST", &format!("/v1/environments/{ENV}/samples"))
            .raw_json(body)
            .send()
    }
}

fn spec_with(edit: impl FnOnce(&mut Value)) -> String {
    let mut spec = quick_spec(2, 10);
    edit(&mut spec);
    spec.to_string()
}

#[test]
fn malformed_json_is_400_with_a_json_error() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let valid_spec = quick_spec(2, 10).to_string();
    for cut in [1, 10, valid_spec.len() / 2, valid_spec.len() - 1] {
        c.refused("truncated PUT", &[400, 422], c.put(ENV, &valid_spec[..cut]));
        c.refused(
            "truncated PUT (new name)",
            &[400, 422],
            c.put("fresh", &valid_spec[..cut]),
        );
    }
    for body in [
        "",
        "{",
        "not json",
        "{\"configurations\": [[0.1, 0.2]]",
        "[1, 2]",
        "null",
    ] {
        c.refused("malformed query", &[400, 422], c.query(body));
        c.refused("malformed samples", &[400, 422], c.samples(body));
    }
    // the refused PUT of a new name created nothing
    app.get_env("fresh").expect_error(&[404]);
}

#[test]
fn wrong_types_are_refused() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let queries = [
        json!({"configurations": "abc"}),
        json!({"configurations": [["a", "b"]]}),
        json!({"configurations": [0.1, 0.2]}),
        json!({"configurations": [[0.1, 0.2]], "mode": 3}),
        json!({"configurations": [[0.1, 0.2]], "confidence": "high"}),
        json!({"configurations": [[0.1, 0.2]], "gradient": "yes"}),
        json!({"configurations": [[0.1, 0.2]], "oracle_samples": 2.5}),
        json!({"configurations": [[0.1, 0.2]], "oracle_samples": -1}),
        json!({"configurations": [[0.1, 0.2]], "mode": "magic"}),
        json!({"configurations": [[0.1, 0.2]], "confidence": 1.5}),
        json!({"configurations": [[0.1, 0.2]], "confidence": 0.0}),
        json!({"configurations": [[0.1, 0.2]], "oracle_samples": 0}),
        json!({"configurations": [[0.1, 0.2]], "mode": "hybrid", "oracle_samples": 0}),
        json!({"configurations": []}),
        json!({}),
    ];
    for q in &queries {
        c.refused(&format!("query {q}"), &[400, 422], c.query(&q.to_string()));
    }
    let uploads = [
        json!({"configurations": [[0.1, 0.2]], "distances": ["one"]}),
        json!({"configurations": [[0.1, 0.2]], "distances": 1.0}),
        json!({"configurations": [[0.1, 0.2]], "distances": [1.0], "refit": "no"}),
        json!({"configurations": [[0.1, 0.2]], "distances": [1.0, 2.0]}),
        json!({"configurations": [[0.1, 0.2], [0.3, 0.4]], "distances": [1.0]}),
        json!({"configurations": [[0.1, 0.2]]}),
        json!({"distances": [1.0]}),
    ];
    for u in &uploads {
        c.refused(
            &format!("samples {u}"),
            &[400, 422],
            c.samples(&u.to_string()),
        );
    }
    let specs = [
        spec_with(|s| s["robot"]["links"] = json!("two")),
        spec_with(|s| s["robot"]["links"][0]["length"] = json!("1")),
        spec_with(|s| s["training"]["samples"] = json!(-5)),
        spec_with(|s| s["training"]["samples"] = json!(1.5)),
        spec_with(|s| s["model"]["kernel"] = json!("rbf")),
        spec_with(|s| s["oracle"]["kind"] = json!("psychic")),
        spec_with(|s| s["oracle"]["noise_std"] = json!("low")),
        spec_with(|s| s["obstacles"] = json!({"polygon": []})),
        spec_with(|s| {
            s.as_object_mut().map(|o| o.remove("robot"));
        }),
    ];
    for s in &specs {
        c.refused(&format!("PUT {s}"), &[400, 422], c.put(ENV, s));
        c.refused(&format!("PUT new {s}"), &[400, 422], c.put("fresh", s));
    }
    app.get_env("fresh").expect_error(&[404]);
}

#[test]
fn arrays_are_not_objects() {
    // serde's derived structs also accept a JSON array of the fields in order; the contract's
    // objects are objects, so `[1, 2, 3, 4]` for the hyperparameters is a wrong type
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let specs = [
        spec_with(|s| s["model"]["hyperparameters"] = json!([1.0, 2.0, 3.0, 4.0])),
        spec_with(|s| s["robot"]["links"] = json!([[1.0, 0.2], [1.0, 0.2]])),
        spec_with(|s| s["obstacles"] = json!([[[5.0, 5.0], [6.0, 5.0], [6.0, 6.0]]])),
        spec_with(|s| s["training"] = json!([10, 7])),
    ];
    for s in &specs {
        c.refused(&format!("PUT {s}"), &[400, 422], c.put(ENV, s));
        c.refused(&format!("PUT new {s}"), &[400, 422], c.put("fresh", s));
    }
    let query = json!([[[0.1, 0.2]], "model", 0.95, 0.0, 5, false]).to_string();
    c.refused("query as an array", &[400, 422], c.query(&query));
    let samples = json!([[[0.1, 0.2]], [1.0], false]).to_string();
    c.refused("samples as an array", &[400, 422], c.samples(&samples));
}

#[test]
fn invalid_values_in_a_spec_are_refused() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let links33: Vec<Value> = (0..33)
        .map(|_| json!({"length": 1.0, "width": 0.2}))
        .collect();
    let specs = [
        ("no links", spec_with(|s| s["robot"]["links"] = json!([]))),
        (
            "33 links",
            spec_with(|s| s["robot"]["links"] = json!(links33)),
        ),
        (
            "zero length",
            spec_with(|s| s["robot"]["links"][0]["length"] = json!(0.0)),
        ),
        (
            "negative width",
            spec_with(|s| s["robot"]["links"][1]["width"] = json!(-0.2)),
        ),
        (
            "limits low >= high",
            spec_with(|s| s["robot"]["joint_limits"] = json!([[1.0, -1.0], [-1.0, 1.0]])),
        ),
        (
            "one limit pair for two links",
            spec_with(|s| s["robot"]["joint_limits"] = json!([[-1.0, 1.0]])),
        ),
        (
            "negative noise",
            spec_with(|s| s["oracle"]["noise_std"] = json!(-0.05)),
        ),
        (
            "zero gamma",
            spec_with(|s| s["model"]["hyperparameters"]["gamma"] = json!(0.0)),
        ),
        (
            "negative amplitude",
            spec_with(|s| s["model"]["hyperparameters"]["amplitude"] = json!(-1.0)),
        ),
        (
            "missing hyperparameter",
            spec_with(|s| {
                s["model"]["hyperparameters"]
                    .as_object_mut()
                    .map(|o| o.remove("mean"));
            }),
        ),
        (
            "two-vertex obstacle",
            spec_with(|s| s["obstacles"] = json!([{"polygon": [[0.0, 0.0], [1.0, 1.0]]}])),
        ),
    ];
    for (what, s) in &specs {
        c.refused(what, &[400, 422], c.put(ENV, s));
        c.refused(what, &[400, 422], c.put("fresh", s));
    }
    app.get_env("fresh").expect_error(&[404]);
}

#[test]
fn wrong_configuration_length_is_refused() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    for q in [
        json!([[0.1]]),
        json!([[0.1, 0.2, 0.3]]),
        json!([[0.1, 0.2], [0.3]]),
        json!([[]]),
    ] {
        for mode in ["model", "hybrid", "oracle", "exact"] {
            let body = json!({"configurations": q, "mode": mode}).to_string();
            c.refused(&format!("{mode} {q}"), &[400, 422], c.query(&body));
        }
        let body =
            json!({"configurations": q, "distances": vec![1.0; q.as_array().map_or(0, Vec::len)]});
        c.refused(
            &format!("samples {q}"),
            &[400, 422],
            c.samples(&body.to_string()),
        );
    }
}

#[test]
fn non_finite_numbers_are_refused() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    // JSON cannot carry NaN or infinity: these literals either fail to parse or overflow
    for lit in ["NaN", "Infinity", "-Infinity", "1e999", "-1e400", "nan"] {
        for mode in ["model", "hybrid", "oracle", "exact"] {
            let body = format!(r#"{{"configurations": [[0.1, {lit}]], "mode": "{mode}"}}"#);
            c.refused(&body, &[400, 422], c.query(&body));
        }
        let body = format!(r#"{{"configurations": [[0.1, 0.2]], "confidence": {lit}}}"#);
        c.refused(&body, &[400, 422], c.query(&body));
        let body =
            format!(r#"{{"configurations": [[0.1, 0.2]], "mode": "hybrid", "threshold": {lit}}}"#);
        c.refused(&body, &[400, 422], c.query(&body));
        let body = format!(r#"{{"configurations": [[0.1, 0.2]], "distances": [{lit}]}}"#);
        c.refused(&body, &[400, 422], c.samples(&body));
        let body = format!(r#"{{"configurations": [[{lit}, 0.2]], "distances": [1.0]}}"#);
        c.refused(&body, &[400, 422], c.samples(&body));
        let mut spec = quick_spec(2, 5);
        spec["oracle"]["noise_std"] = json!(0.0625);
        spec["obstacles"] = json!([{"polygon": [[5.0, 5.0], [6.0, 5.0], [6.0, 6.5]]}]);
        let text = spec.to_string();
        assert!(text.contains("0.0625") && text.contains("6.5"));
        for edited in [
            text.replacen("0.0625", lit, 1),
            text.replacen("6.5", lit, 1),
        ] {
            c.refused(&edited, &[400, 422], c.put(ENV, &edited));
            c.refused(&edited, &[400, 422], c.put("fresh", &edited));
        }
    }
}

#[test]
fn unknown_fields_are_refused() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let queries = [
        json!({"configurations": [[0.1, 0.2]], "modee": "model"}),
        json!({"configurations": [[0.1, 0.2]], "extra": null}),
    ];
    for q in &queries {
        c.refused(&q.to_string(), &[400, 422], c.query(&q.to_string()));
    }
    let upload = json!({"configurations": [[0.1, 0.2]], "distances": [1.0], "weights": [1.0]});
    c.refused("samples", &[400, 422], c.samples(&upload.to_string()));
    let specs = [
        spec_with(|s| s["robots"] = json!({})),
        spec_with(|s| s["robot"]["colour"] = json!("red")),
        spec_with(|s| s["robot"]["links"][0]["mass"] = json!(1.0)),
        spec_with(|s| s["obstacles"][0]["height"] = json!(1.0)),
        spec_with(|s| s["oracle"]["bias"] = json!(0.1)),
        spec_with(|s| s["model"]["lengthscale"] = json!(0.1)),
        spec_with(|s| s["model"]["hyperparameters"]["alpha"] = json!(0.1)),
        spec_with(|s| s["training"]["epochs"] = json!(3)),
    ];
    for s in &specs {
        c.refused(s, &[400, 422], c.put(ENV, s));
    }
}

#[test]
fn bad_names_are_refused() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let spec = quick_spec(2, 0).to_string();
    let long = "a".repeat(65);
    for name in [
        long.as_str(),
        "bad%20name",
        "a$b",
        "caf%C3%A9",
        "a:b",
        "%2E%2E%2Fx",
        "x%2Fy",
    ] {
        let (code, message) = c.refused(name, &[400, 404, 422], c.put(name, &spec));
        assert!(!code.is_empty() && !message.is_empty());
    }
    // the longest name and every allowed character are fine
    let ok = "A-z_0.9".to_string() + &"x".repeat(57);
    assert_eq!(ok.len(), 64);
    app.put_env(&ok, &quick_spec(2, 0)).expect(201);
    app.get_env(&ok).expect(200);
    app.delete_env(&ok).expect(204);
}

#[test]
fn bad_names_are_400_or_422_on_every_route() {
    let app = app_with_env(AppOptions::default());
    let long = "n".repeat(65);
    app.put_env(&long, &quick_spec(2, 0))
        .expect_error(&[400, 422]);
    app.get_env(&long).expect_error(&[400, 404, 422]);
    app.put_env("a$b", &quick_spec(2, 0))
        .expect_error(&[400, 422]);
}

#[test]
fn non_convex_and_degenerate_obstacles_name_the_obstacle() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let good = json!({"polygon": [[5.0, 5.0], [6.0, 5.0], [6.0, 6.0]]});
    let cases = [
        (
            "non-convex",
            json!({"polygon": [[0.0, 0.0], [2.0, 0.0], [1.0, 0.3], [2.0, 2.0], [0.0, 2.0]]}),
        ),
        (
            "collinear",
            json!({"polygon": [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]}),
        ),
        (
            "repeated vertex",
            json!({"polygon": [[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]}),
        ),
        (
            "self-intersecting",
            json!({"polygon": [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]}),
        ),
    ];
    for (what, bad) in cases {
        let spec = spec_with(|s| s["obstacles"] = json!([good, good, bad]));
        let (_, message) = c.refused(what, &[400, 422], c.put(ENV, &spec));
        let m = message.to_lowercase();
        assert!(
            m.contains("obstacle 2") || m.contains("obstacles[2]") || m.contains("obstacle #2"),
            "{what}: message does not name obstacle 2: {message}"
        );
    }
    // either orientation of a convex polygon is fine
    let clockwise = json!({"polygon": [[5.0, 5.0], [5.0, 6.0], [6.0, 6.0], [6.0, 5.0]]});
    let spec = spec_with(|s| s["obstacles"] = json!([good, clockwise]));
    app.put_env("cw", &serde_json::from_str(&spec).expect("spec"))
        .expect(201);
}

#[test]
fn unknown_environment_is_404_everywhere() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    c.refused("GET", &[404], app.get_env("ghost"));
    c.refused("DELETE", &[404], app.delete_env("ghost"));
    c.refused(
        "query",
        &[404],
        app.query("ghost", &json!({"configurations": [[0.1, 0.2]]})),
    );
    c.refused(
        "samples",
        &[404],
        app.upload(
            "ghost",
            &json!({"configurations": [[0.1, 0.2]], "distances": [1.0]}),
        ),
    );
    c.refused("unknown path", &[404], app.get("/v1/nothing-here"));
}

#[test]
fn body_too_large_is_413() {
    let app = app_with_env(AppOptions::default().arg("--body-limit", 4096));
    let c = Checker::new(&app);
    let big: Vec<Vec<f64>> = configurations(2, 400, 1);
    let body = json!({"configurations": big}).to_string();
    assert!(body.len() > 8192);
    c.refused("large query", &[413], c.query(&body));
    let body = json!({"configurations": big, "distances": vec![1.0; 400]}).to_string();
    c.refused("large samples", &[413], c.samples(&body));
    let mut spec = quick_spec(2, 0);
    spec["padding_never_read"] = json!("x".repeat(10_000));
    c.refused("large PUT", &[413], c.put(ENV, &spec.to_string()));
    // a body under the limit still works
    app.query_ok(ENV, &json!({"configurations": configurations(2, 20, 2)}));
}

#[test]
fn batch_too_large_is_413() {
    let app = app_with_env(AppOptions::default().arg("--max-batch", 5));
    let c = Checker::new(&app);
    let six = configurations(2, 6, 3);
    for mode in ["model", "hybrid", "oracle", "exact"] {
        let body = json!({"configurations": six, "mode": mode}).to_string();
        c.refused(mode, &[413], c.query(&body));
    }
    let body = json!({"configurations": six, "distances": vec![1.0; 6]}).to_string();
    c.refused("samples", &[413], c.samples(&body));
    let five = &six[..5];
    let a = app.query_ok(ENV, &json!({"configurations": five}));
    assert_eq!(floats(&a["distance"]).len(), 5);
}

#[test]
fn wrong_method_is_405_json() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let cases = [
        ("PATCH", format!("/v1/environments/{ENV}")),
        ("POST", format!("/v1/environments/{ENV}")),
        ("POST", "/v1/environments".to_string()),
        ("DELETE", "/v1/environments".to_string()),
        ("GET", format!("/v1/environments/{ENV}/query")),
        ("PUT", format!("/v1/environments/{ENV}/samples")),
        ("DELETE", format!("/v1/environments/{ENV}/query")),
        ("POST", "/healthz".to_string()),
        ("DELETE", "/metrics".to_string()),
    ];
    for (method, path) in &cases {
        let mut call = app.call(method, path);
        if *method != "GET" && *method != "DELETE" {
            call = call.json(&json!({"configurations": [[0.1, 0.2]]}));
        }
        let r = call.send();
        let allow = r.header("allow").map(str::to_string);
        c.refused(&format!("{method} {path}"), &[405], r);
        assert!(
            allow.is_some(),
            "{method} {path}: 405 without an Allow header"
        );
    }
}

#[test]
fn wrong_content_type_is_415_json() {
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let query = json!({"configurations": [[0.1, 0.2]]}).to_string();
    let spec = quick_spec(2, 0).to_string();
    let path_q = format!("/v1/environments/{ENV}/query");
    let path_s = format!("/v1/environments/{ENV}/samples");
    let path_e = format!("/v1/environments/{ENV}");
    for ct in [
        Some("text/plain"),
        Some("application/x-www-form-urlencoded"),
        None,
    ] {
        let r = app.call("POST", &path_q).raw(ct, query.as_bytes()).send();
        c.refused(&format!("query as {ct:?}"), &[415], r);
        let body = json!({"configurations": [[0.1, 0.2]], "distances": [1.0]}).to_string();
        let r = app.call("POST", &path_s).raw(ct, body.as_bytes()).send();
        c.refused(&format!("samples as {ct:?}"), &[415], r);
        let r = app.call("PUT", &path_e).raw(ct, spec.as_bytes()).send();
        c.refused(&format!("PUT as {ct:?}"), &[415], r);
    }
    // a charset parameter is fine
    let r = app
        .call("POST", &path_q)
        .raw(Some("application/json; charset=utf-8"), query.as_bytes())
        .send();
    r.expect(200);
}

#[test]
fn token_is_required_on_v1_only() {
    let app = app_with_env(AppOptions::default().token("s3cret-token"));
    let c = Checker::new(&app);
    let paths = [
        ("GET", "/v1/environments".to_string()),
        ("GET", format!("/v1/environments/{ENV}")),
        ("GET", "/v1/environments/ghost".to_string()),
        ("DELETE", format!("/v1/environments/{ENV}")),
        ("POST", format!("/v1/environments/{ENV}/query")),
        ("POST", format!("/v1/environments/{ENV}/samples")),
        ("PUT", "/v1/environments/other".to_string()),
        // unknown routes and methods under /v1 tell nothing without the token either
        ("GET", "/v1/secrets".to_string()),
        ("GET", "/v1".to_string()),
        ("POST", format!("/v1/environments/{ENV}/nope")),
        ("PATCH", format!("/v1/environments/{ENV}")),
    ];
    let bodies = |path: &str| -> Option<Value> {
        if path.ends_with("/query") {
            Some(json!({"configurations": [[0.1, 0.2]]}))
        } else if path.ends_with("/samples") {
            Some(json!({"configurations": [[0.1, 0.2]], "distances": [1.0]}))
        } else if path.ends_with("/other") {
            Some(quick_spec(2, 0))
        } else {
            None
        }
    };
    for (method, path) in &paths {
        for auth in [
            None,
            Some("Bearer wrong"),
            Some("Bearer "),
            Some("s3cret-token"),
            Some("Basic czNjcmV0LXRva2Vu"),
            Some("Bearer s3cret-token-and-more"),
            Some("bearer s3cret-tokeN"),
        ] {
            let mut call = app.call(method, path);
            call = match auth {
                None => call.no_token(),
                Some(a) => call.authorization(a),
            };
            if let Some(b) = bodies(path) {
                call = call.json(&b);
            }
            c.refused(
                &format!("{method} {path} with {auth:?}"),
                &[401],
                call.send(),
            );
        }
    }
    app.get_env("other").expect_error(&[404]);
    // the right token works; operations need none
    app.get("/v1/environments").expect(200);
    assert_eq!(app.get("/v1/secrets").expect_error(&[404]), "not_found");
    app.call("GET", "/nowhere")
        .no_token()
        .send()
        .expect_error(&[404]);
    for path in ["/healthz", "/readyz", "/metrics"] {
        app.call("GET", path).no_token().send().expect(200);
    }
}

#[test]
fn client_mistakes_never_get_a_5xx() {
    // every prefix of valid bodies and some byte noise, on every write route
    let app = app_with_env(AppOptions::default());
    let c = Checker::new(&app);
    let query = json!({"configurations": [[0.1, 0.2], [1.0, -1.0]], "mode": "hybrid",
                       "confidence": 0.9, "threshold": 0.1, "oracle_samples": 3, "gradient": true})
    .to_string();
    let samples =
        json!({"configurations": [[0.1, 0.2]], "distances": [1.0], "refit": false}).to_string();
    let spec = quick_spec(2, 3).to_string();
    let targets = [
        ("POST", format!("/v1/environments/{ENV}/query"), query),
        ("POST", format!("/v1/environments/{ENV}/samples"), samples),
        ("PUT", format!("/v1/environments/{ENV}"), spec),
    ];
    for (method, path, body) in &targets {
        let bytes = body.as_bytes();
        for cut in (0..bytes.len()).step_by(7) {
            let r = app
                .call(method, path)
                .raw(Some("application/json"), &bytes[..cut])
                .send();
            assert!(
                r.status < 500,
                "{method} {path} prefix {cut}: {} {}",
                r.status,
                r.body
            );
            r.expect_error(&[400, 413, 415, 422]);
        }
        for noise in [
            &b"\xff\xfe\x00"[..],
            b"{\"\xff\": 1}",
            b"{\"configurations\": [[0.1, 0.2e]]}",
        ] {
            let r = app
                .call(method, path)
                .raw(Some("application/json"), noise)
                .send();
            r.expect_error(&[400, 422]);
        }
    }
    assert_eq!(snapshot(&app), c.before);
}

#[test]
fn early_rejections_close_cleanly_or_keep_the_connection() {
    // A rejection sent before the body is read must either say `Connection: close` or leave
    // the keep-alive connection usable; otherwise a client's next request on that connection
    // fails with a reset.
    let app = AppOptions::default()
        .keep_alive()
        .token("tok")
        .arg("--body-limit", 8 << 20)
        .start();
    app.create_env(ENV, &quick_spec(2, 0));
    let path = format!("/v1/environments/{ENV}/query");
    // under the limit (415, 401: the server must read or drain it, or say `Connection:
    // close`) and over it (413); larger than the socket buffers, so that a server that answers
    // and closes before reading makes the client's write fail
    let under = json!({"configurations": vec![[0.1, 0.2]; 400_000]}).to_string();
    let over = "x".repeat((8 << 20) + 1000);
    assert!(under.len() > 3 << 20 && under.len() < 8 << 20);
    type Reject<'a> = Box<dyn Fn() -> Result<Reply, ureq::Error> + 'a>;
    let cases: Vec<(&str, Reject<'_>)> = vec![
        (
            "415",
            Box::new(|| {
                app.call("POST", &path)
                    .raw(Some("text/plain"), under.as_bytes())
                    .try_send()
            }),
        ),
        (
            "401",
            Box::new(|| {
                app.call("POST", &path)
                    .no_token()
                    .raw_json(&under)
                    .try_send()
            }),
        ),
        (
            "413",
            Box::new(|| app.call("POST", &path).raw_json(&over).try_send()),
        ),
    ];
    let mut failures = vec![];
    for (what, reject) in &cases {
        for round in 0..3 {
            let r = match reject() {
                Ok(r) => r,
                Err(e) => {
                    failures.push(format!(
                        "{what} round {round}: no answer, the request failed: {e}"
                    ));
                    continue;
                }
            };
            assert!(r.status >= 400 && r.status < 500, "{what}: {}", r.status);
            let says_close = r
                .header("connection")
                .is_some_and(|c| c.eq_ignore_ascii_case("close"));
            let next = app.call("GET", "/v1/environments").no_retry().try_send();
            if !says_close {
                if let Err(e) = next {
                    failures.push(format!(
                        "{what} round {round}: connection dropped without `Connection: close`, \
                         the next request failed: {e}"
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn overload_is_503_with_retry_after() {
    let app = AppOptions::default()
        .arg("--concurrency-limit", 1)
        .arg("--queue-wait-ms", 200)
        .start();
    let mut spec = quick_spec(2, 0);
    spec["oracle"]["latency_ms"] = json!(1500);
    app.create_env("slow", &spec);
    app.create_env(ENV, &quick_spec(2, 0));
    let before = snapshot(&app);
    std::thread::scope(|scope| {
        let busy = scope.spawn(|| {
            app.query_ok(
                "slow",
                &json!({"configurations": [[0.1, 0.2]], "mode": "oracle"}),
            )
        });
        // wait until the slow request holds the only slot
        std::thread::sleep(std::time::Duration::from_millis(400));
        let shed = app.get("/v1/environments");
        let code = shed.expect_error(&[503]);
        assert!(!code.is_empty());
        let retry = shed
            .header("retry-after")
            .unwrap_or_else(|| panic!("503 without Retry-After: {:?}", shed.headers));
        assert!(retry.trim().parse::<u64>().is_ok(), "Retry-After {retry:?}");
        let answer = busy.join().expect("slow query");
        assert_eq!(strings(&answer["source"]), ["oracle"]);
    });
    assert_eq!(snapshot(&app), before, "shedding changed the state");
}

#[test]
fn a_request_past_the_timeout_is_504_and_changes_nothing() {
    let app = AppOptions::default()
        .arg("--request-timeout-ms", 300)
        .start();
    let mut spec = quick_spec(2, 0);
    spec["oracle"]["latency_ms"] = json!(1200);
    app.create_env("slow", &spec);
    app.create_env(ENV, &quick_spec(2, 0));
    let before = snapshot(&app);
    let r = app.query(
        "slow",
        &json!({"configurations": [[0.1, 0.2]], "mode": "oracle"}),
    );
    r.expect_error(&[504]);
    app.get("/healthz").expect(200);
    assert_eq!(snapshot(&app), before);
}

#[test]
fn error_messages_print_huge_numbers_compactly() {
    let app = TestApp::start();
    let mut spec = quick_spec(2, 5);
    spec["robot"]["links"][0]["length"] = json!(1e308);
    let r = app.put_env("huge", &spec);
    let message = r.expect_error_message(&[422]);
    assert!(message.contains("1e308"), "{message}");
    let longest_digits = message
        .split(|c: char| !c.is_ascii_digit())
        .map(str::len)
        .max()
        .unwrap_or(0);
    assert!(longest_digits <= 17, "{message}");
}
