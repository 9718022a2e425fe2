//! `/metrics`: Prometheus text with request counters by route and status, configurations
//! answered by source, and each environment's model version.

use crate::support::*;
use serde_json::json;

/// A sample line of the exposition format: name, labels, value.
#[derive(Debug)]
struct Sample {
    name: String,
    labels: Vec<(String, String)>,
    value: f64,
}

impl Sample {
    fn label(&self, key: &str) -> Option<&str> {
        self.labels
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    fn has_label_value(&self, value: &str) -> bool {
        self.labels.iter().any(|(_, v)| v == value)
    }
}

fn parse(text: &str) -> Vec<Sample> {
    let mut out = vec![];
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (head, value) = match line.rsplit_once(' ') {
            Some(x) => x,
            None => panic!("bad metrics line {line:?}"),
        };
        let value: f64 = value
            .parse()
            .unwrap_or_else(|_| panic!("bad value in {line:?}"));
        let (name, labels) = match head.split_once('{') {
            None => (head.to_string(), vec![]),
            Some((name, rest)) => {
                let rest = rest.strip_suffix('}').unwrap_or(rest);
                let labels = split_labels(rest);
                (name.to_string(), labels)
            }
        };
        out.push(Sample {
            name,
            labels,
            value,
        });
    }
    out
}

fn split_labels(s: &str) -> Vec<(String, String)> {
    let mut out = vec![];
    let mut rest = s;
    while let Some((key, after)) = rest.split_once("=\"") {
        let mut value = String::new();
        let mut chars = after.char_indices();
        let mut end = after.len();
        while let Some((i, c)) = chars.next() {
            match c {
                '\\' => {
                    if let Some((_, n)) = chars.next() {
                        value.push(n);
                    }
                }
                '"' => {
                    end = i + 1;
                    break;
                }
                c => value.push(c),
            }
        }
        out.push((key.trim_start_matches(',').trim().to_string(), value));
        rest = &after[end..];
    }
    out
}

#[test]
fn metrics_count_requests_sources_and_versions() {
    let app = TestApp::start();
    app.create_env("met", &quick_spec(2, 60));
    let qs = vec![
        vec![0.0, 0.0],
        vec![3.0, 0.1],
        vec![-3.0, 0.0],
        vec![0.05, 0.0],
    ];
    for _ in 0..3 {
        app.query_ok("met", &json!({"configurations": qs, "mode": "hybrid"}));
    }
    app.query_ok("met", &json!({"configurations": qs, "mode": "oracle"}));
    app.query_ok("met", &json!({"configurations": qs, "mode": "model"}));
    app.query("met", &json!({"configurations": [[1.0]]}))
        .expect_error(&[400, 422]);
    app.get_env("nope").expect_error(&[404]);
    let ys: Vec<f64> = qs.iter().map(|q| small_scene_distance(2, q)).collect();
    let state = app.upload("met", &json!({"configurations": qs, "distances": ys}));
    state.expect(200);
    let version = state.json()["model_version"].as_f64().expect("version");

    let text = app.metrics();
    let samples = parse(&text);
    assert!(!samples.is_empty(), "no metrics: {text}");

    // request counters by route and status
    let requests: Vec<&Sample> = samples
        .iter()
        .filter(|s| {
            s.name.contains("request")
                && !s.name.ends_with("_bucket")
                && !s.name.ends_with("_sum")
                && s.labels.iter().any(|(k, _)| k.contains("status"))
        })
        .collect();
    assert!(
        !requests.is_empty(),
        "no request counter with a status label:\n{text}"
    );
    let status_of = |s: &Sample| {
        s.labels
            .iter()
            .find(|(k, _)| k.contains("status"))
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    };
    let total = |status: &str, route_part: &str| -> f64 {
        requests
            .iter()
            .filter(|s| {
                status_of(s) == status && s.labels.iter().any(|(_, v)| v.contains(route_part))
            })
            .filter(|s| s.name.ends_with("_total") || s.name.ends_with("_count"))
            .map(|s| s.value)
            .fold(0.0, f64::max)
    };
    assert!(
        total("200", "query") >= 4.0,
        "query 200 count below 4:\n{text}"
    );
    assert!(
        total("404", "environments") >= 1.0,
        "404 not counted:\n{text}"
    );
    assert!(
        total("400", "query") + total("422", "query") >= 1.0,
        "refused query not counted:\n{text}"
    );
    // routes are templates, not raw paths (bounded label cardinality)
    assert!(
        !requests
            .iter()
            .any(|s| s.has_label_value("/v1/environments/nope")),
        "raw path used as a route label:\n{text}"
    );
    // latency histograms
    assert!(
        samples
            .iter()
            .any(|s| s.name.ends_with("_bucket") && s.label("le").is_some()),
        "no latency histogram:\n{text}"
    );

    // configurations answered by source
    let by_source = |source: &str| -> f64 {
        samples
            .iter()
            .filter(|s| s.label("source") == Some(source))
            .filter(|s| !s.name.ends_with("_bucket"))
            .map(|s| s.value)
            .fold(0.0, f64::max)
    };
    assert!(
        by_source("oracle") >= 4.0 + 3.0,
        "oracle answers under-counted:\n{text}"
    );
    assert!(
        by_source("model") >= 1.0,
        "model answers not counted:\n{text}"
    );

    // the model version gauge of the environment
    let gauge = samples
        .iter()
        .find(|s| s.name.contains("version") && s.has_label_value("met"))
        .unwrap_or_else(|| panic!("no model version metric for environment met:\n{text}"));
    assert_eq!(gauge.value, version, "version gauge vs state");
    // the training-set size
    assert!(
        samples
            .iter()
            .any(|s| s.name.contains("sample") && s.has_label_value("met") && s.value == 64.0),
        "no training-set size 64 for met:\n{text}"
    );
}

#[test]
fn metrics_and_health_need_no_token() {
    let app = AppOptions::default().token("tok").start();
    for path in ["/healthz", "/readyz", "/metrics"] {
        let r = app.call("GET", path).no_token().send();
        r.expect(200);
    }
    let r = app.call("GET", "/metrics").no_token().send();
    assert!(
        r.header("content-type")
            .unwrap_or("")
            .starts_with("text/plain"),
        "metrics content-type {:?}",
        r.header("content-type")
    );
}

// ---------------------------------------------------------------------------------------------
// The exposition itself, parsed strictly (`crate::exposition`)

/// The page of `/metrics`, parsed strictly; panics with the error and the text.
#[track_caller]
pub fn scrape(app: &TestApp) -> crate::exposition::Exposition {
    let text = app.metrics();
    crate::exposition::parse(&text).unwrap_or_else(|e| panic!("{e}\n{text}"))
}

#[test]
fn a_fresh_server_has_every_family_with_help_and_zero_counters() {
    let app = TestApp::start();
    let page = scrape(&app);
    // counters of known labels exist before their first event
    assert_eq!(page.value("clearance_requests_shed_total", &[]), Some(0.0));
    for oracle in ["simulated", "http"] {
        assert_eq!(
            page.value("clearance_oracle_calls_total", &[("oracle", oracle)]),
            Some(0.0)
        );
        for reason in ["timeout", "unavailable", "bad_response", "unsupported"] {
            assert_eq!(
                page.value(
                    "clearance_oracle_failures_total",
                    &[("oracle", oracle), ("reason", reason)]
                ),
                Some(0.0),
                "{oracle} {reason}"
            );
        }
    }
    for source in ["model", "oracle", "exact"] {
        assert_eq!(
            page.value(
                "clearance_configurations_answered_total",
                &[("source", source)]
            ),
            Some(0.0)
        );
    }
    assert_eq!(
        page.value(
            "clearance_fit_duration_seconds_count",
            &[("kind", "fit_auto")]
        ),
        Some(0.0)
    );
    // the scrape itself is in flight while it renders
    assert!(page.value("clearance_http_requests_in_flight", &[]) >= Some(1.0));
    // build info and the server's state
    let info = page.families["clearance_build_info"].samples[0].clone();
    assert_eq!(info.value, 1.0);
    assert_eq!(info.label("version"), Some(env!("CARGO_PKG_VERSION")));
    assert_eq!(page.value("clearance_ready", &[]), Some(1.0));
    assert_eq!(page.value("clearance_draining", &[]), Some(0.0));
    assert_eq!(page.value("clearance_environments", &[]), Some(0.0));
    // the standard process metrics
    for name in [
        "process_cpu_seconds_total",
        "process_resident_memory_bytes",
        "process_virtual_memory_bytes",
        "process_open_fds",
        "process_max_fds",
        "process_start_time_seconds",
        "process_threads",
    ] {
        let value = page.value(name, &[]).unwrap_or_else(|| panic!("no {name}"));
        assert!(value >= 0.0, "{name} = {value}");
    }
    assert!(page.value("process_resident_memory_bytes", &[]) > Some(1e6));
    assert!(page.value("process_open_fds", &[]) >= Some(3.0));
}

#[test]
fn environments_get_series_per_mode_that_go_with_them() {
    let app = TestApp::start();
    app.create_env("per", &quick_spec(2, 20));
    app.create_env("other", &quick_spec(2, 0));
    let qs = |n: usize| configurations(2, n, 3);
    app.query_ok("per", &json!({"configurations": qs(3)}));
    app.query_ok("per", &json!({"configurations": qs(40)}));
    app.query_ok(
        "per",
        &json!({"configurations": qs(5), "mode": "hybrid", "threshold": 100.0}),
    );
    app.query("per", &json!({"configurations": [[1.0]], "mode": "oracle"}))
        .expect_error(&[422]);
    app.query("per", &json!({"configurations": "x"}))
        .expect_error(&[422]);
    let ys: Vec<f64> = qs(4).iter().map(|q| small_scene_distance(2, q)).collect();
    app.upload("per", &json!({"configurations": qs(4), "distances": ys}))
        .expect(200);
    let page = scrape(&app);
    let per = |name: &str, labels: &[(&str, &str)]| {
        let mut all = vec![("environment", "per")];
        all.extend_from_slice(labels);
        page.value(name, &all)
            .unwrap_or_else(|| panic!("no {name} {all:?}"))
    };
    let queries = "clearance_environment_queries_total";
    assert_eq!(
        per(queries, &[("mode", "model"), ("outcome", "success")]),
        2.0
    );
    assert_eq!(
        per(queries, &[("mode", "hybrid"), ("outcome", "success")]),
        1.0
    );
    assert_eq!(
        per(queries, &[("mode", "oracle"), ("outcome", "client_error")]),
        1.0
    );
    assert_eq!(
        per(queries, &[("mode", "exact"), ("outcome", "server_error")]),
        0.0
    );
    let configurations = "clearance_environment_configurations_total";
    assert_eq!(per(configurations, &[("mode", "model")]), 43.0);
    assert_eq!(per(configurations, &[("mode", "hybrid")]), 5.0);
    assert_eq!(per(configurations, &[("mode", "oracle")]), 0.0);
    // the batch-size histogram: 3, 40, 5 and the refused 1
    let batch = "clearance_environment_query_batch_size";
    assert_eq!(per(&format!("{batch}_count"), &[]), 4.0);
    assert_eq!(per(&format!("{batch}_sum"), &[]), 49.0);
    assert_eq!(per(&format!("{batch}_bucket"), &[("le", "5")]), 3.0);
    assert_eq!(per(&format!("{batch}_bucket"), &[("le", "20")]), 3.0);
    assert_eq!(per(&format!("{batch}_bucket"), &[("le", "50")]), 4.0);
    let latency = "clearance_environment_query_duration_seconds_count";
    assert_eq!(per(latency, &[("mode", "model")]), 2.0);
    let writes = "clearance_environment_writes_total";
    assert_eq!(
        per(writes, &[("operation", "put"), ("outcome", "success")]),
        1.0
    );
    assert_eq!(
        per(writes, &[("operation", "samples"), ("outcome", "success")]),
        1.0
    );
    assert_eq!(per("clearance_model_version", &[]), 2.0);
    assert_eq!(per("clearance_training_samples", &[]), 24.0);
    assert_eq!(per("clearance_environment_ready", &[]), 1.0);
    assert_eq!(page.value("clearance_environments", &[]), Some(2.0));
    // an environment with no traffic has its zero series
    assert_eq!(
        page.value(
            queries,
            &[
                ("environment", "other"),
                ("mode", "exact"),
                ("outcome", "success")
            ]
        ),
        Some(0.0)
    );

    // deleted: every series labelled with it is gone, the others stay
    app.delete_env("per").expect(204);
    let page = scrape(&app);
    let left: Vec<String> = page
        .samples()
        .filter(|s| s.label("environment") == Some("per"))
        .map(|s| s.series())
        .collect();
    assert!(left.is_empty(), "series of a deleted environment: {left:?}");
    assert!(page
        .value("clearance_model_version", &[("environment", "other")])
        .is_some());
    assert_eq!(page.value("clearance_environments", &[]), Some(1.0));

    // re-created under the same name: it starts from zero
    app.create_env("per", &quick_spec(2, 0));
    let page = scrape(&app);
    assert_eq!(
        page.value(
            queries,
            &[
                ("environment", "per"),
                ("mode", "model"),
                ("outcome", "success")
            ]
        ),
        Some(0.0)
    );
    assert_eq!(
        page.value("clearance_model_version", &[("environment", "per")]),
        Some(1.0)
    );
}

#[test]
fn unknown_environments_methods_and_405s_are_counted_with_bounded_labels() {
    let app = TestApp::start();
    app.get_env("ghost").expect_error(&[404]);
    app.query("ghost", &json!({"configurations": [[0.0]]}))
        .expect_error(&[404]);
    app.call("DELETE", "/healthz").send().expect_error(&[405]);
    app.call("BREW", "/v1/environments")
        .send()
        .expect_error(&[405]);
    app.call("BREW", "/no/such/path")
        .send()
        .expect_error(&[404]);
    let page = scrape(&app);
    let requests = |labels: &[(&str, &str)]| page.value("clearance_http_requests_total", labels);
    assert_eq!(
        requests(&[
            ("method", "DELETE"),
            ("route", "/healthz"),
            ("status", "405")
        ]),
        Some(1.0)
    );
    assert_eq!(
        requests(&[
            ("method", "other"),
            ("route", "/v1/environments"),
            ("status", "405")
        ]),
        Some(1.0)
    );
    assert_eq!(
        requests(&[
            ("method", "other"),
            ("route", "unmatched"),
            ("status", "404")
        ]),
        Some(1.0)
    );
    assert_eq!(
        requests(&[
            ("method", "POST"),
            ("route", "/v1/environments/:name/query"),
            ("status", "404")
        ]),
        Some(1.0)
    );
    assert!(
        page.samples()
            .all(|s| s.label("environment") != Some("ghost")),
        "an unknown environment got series"
    );
    assert!(
        page.samples().all(|s| s.label("method") != Some("BREW")),
        "a made-up method became a label"
    );
}

/// A small deterministic generator (xorshift), so that the test is reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn pick<'a>(&mut self, options: &[&'a str]) -> &'a str {
        options[(self.next() % options.len() as u64) as usize]
    }

    fn word(&mut self, alphabet: &[u8], len: usize) -> String {
        (0..len)
            .map(|_| alphabet[(self.next() % alphabet.len() as u64) as usize] as char)
            .collect()
    }
}

/// Every (method, route) shape the random requests below can take, each sent once, and one
/// scrape (whose own request is counted from the next scrape on): after this, random methods
/// and paths may only add to existing series.
fn warm_up(app: &TestApp) {
    let paths = [
        "/healthz",
        "/readyz",
        "/v1/environments",
        "/v1/environments/warm",
        "/v1/environments/warm/query",
        "/v1/environments/warm/samples",
        "/not/a/route",
    ];
    for method in ["GET", "PUT", "POST", "DELETE", "PATCH", "OPTIONS", "XYZZY"] {
        for path in paths {
            let _ = app.call(method, path).no_retry().try_send();
        }
    }
    scrape(app);
}

#[test]
fn random_methods_and_paths_add_no_series() {
    let app = TestApp::start();
    warm_up(&app);
    let before = scrape(&app).series();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let methods = ["GET", "PUT", "POST", "DELETE", "PATCH", "OPTIONS"];
    let token = b"ABCDEFGHIJKLMNOPQRSTUVWXYZ";
    let segment = b"abcdefghijklmnopqrstuvwxyz0123456789_.-";
    for _ in 0..100 {
        let method = if rng.next() % 2 == 0 {
            rng.pick(&methods).to_string()
        } else {
            let n = 3 + (rng.next() % 6) as usize;
            rng.word(token, n)
        };
        let name = {
            let n = 1 + (rng.next() % 12) as usize;
            rng.word(segment, n)
        };
        let path = match rng.next() % 6 {
            0 => format!("/v1/environments/{name}"),
            1 => format!("/v1/environments/{name}/query"),
            2 => format!("/v1/environments/{name}/samples"),
            3 => format!("/{name}"),
            4 => format!("/v1/{name}/{}", rng.word(segment, 5)),
            _ => rng
                .pick(&["/healthz", "/readyz", "/v1/environments"])
                .to_string(),
        };
        let _ = app.call(&method, &path).no_retry().try_send();
    }
    let after = scrape(&app).series();
    let added: Vec<&String> = after.difference(&before).collect();
    assert!(added.is_empty(), "{} new series: {added:?}", added.len());
    assert_eq!(before.len(), after.len());
}

#[test]
fn sensor_latency_turn_waits_model_age_bodies_and_trainings_are_exposed() {
    let app = TestApp::start();
    let mut slow = quick_spec(2, 10);
    // every sensor call sleeps 20 ms: its histogram must see at least that
    slow["oracle"]["latency_ms"] = json!(20);
    app.create_env("age", &slow);
    for _ in 0..3 {
        app.query_ok(
            "age",
            &json!({"configurations": configurations(2, 4, 1), "mode": "oracle"}),
        );
    }
    let page = scrape(&app);
    let sensor = [("oracle", "simulated")];
    let calls = page
        .value("clearance_oracle_duration_seconds_count", &sensor)
        .expect("sensor latency histogram");
    // the three queries at least
    assert!(calls >= 3.0, "{calls} sensor calls timed");
    let seconds = page
        .value("clearance_oracle_duration_seconds_sum", &sensor)
        .expect("sensor latency sum");
    assert!(seconds >= 0.02 * calls, "{seconds} s over {calls} calls");
    assert_eq!(
        page.value(
            "clearance_oracle_duration_seconds_count",
            &[("oracle", "http")]
        ),
        Some(0.0)
    );
    // every /v1 request waited for its turn (none refused)
    let admitted = page
        .value(
            "clearance_turn_wait_seconds_count",
            &[("outcome", "admitted")],
        )
        .expect("turn wait histogram");
    assert!(admitted >= 4.0, "{admitted} turns");
    assert_eq!(
        page.value(
            "clearance_turn_wait_seconds_count",
            &[("outcome", "refused")]
        ),
        Some(0.0)
    );
    // the served version's age: made a moment ago
    let age = page
        .value("clearance_model_age_seconds", &[("environment", "age")])
        .expect("model age");
    assert!((0.0..60.0).contains(&age), "age {age}");
    // every answered request gave its body's memory back
    assert_eq!(page.value("clearance_request_body_bytes", &[]), Some(0.0));
    assert_eq!(
        page.value("clearance_body_budget_refusals_total", &[]),
        Some(0.0)
    );
    for state in ["queued", "running"] {
        assert_eq!(
            page.value("clearance_trainings", &[("state", state)]),
            Some(0.0),
            "{state}"
        );
    }
    assert_eq!(page.value("clearance_trainings_max", &[]), Some(2.0));
    // an upload makes a new version: younger than or as young as the first
    let ys: Vec<f64> = configurations(2, 2, 5)
        .iter()
        .map(|q| small_scene_distance(2, q))
        .collect();
    app.upload(
        "age",
        &json!({"configurations": configurations(2, 2, 5), "distances": ys}),
    )
    .expect(200);
    let later = scrape(&app)
        .value("clearance_model_age_seconds", &[("environment", "age")])
        .expect("model age");
    assert!(
        later <= age + 1.0,
        "age {later} after an upload (was {age})"
    );
}

#[test]
fn unknown_v1_routes_need_the_token_first() {
    let app = AppOptions::default().token("tok").start();
    for (method, path) in [
        ("GET", "/v1/nothing-here"),
        ("GET", "/v1"),
        ("POST", "/v1/environments/e/unknown"),
        ("PATCH", "/v1/environments"),
    ] {
        let r = app.call(method, path).no_token().send();
        assert_eq!(r.expect_error(&[401]), "unauthorized", "{method} {path}");
        let wrong = app.call(method, path).bearer("not-it").send();
        assert_eq!(
            wrong.expect_error(&[401]),
            "unauthorized",
            "{method} {path}"
        );
    }
    // with the token they are what they are
    let r = app.call("GET", "/v1/nothing-here").send();
    r.expect_error(&[404]);
    let r = app.call("PATCH", "/v1/environments").send();
    r.expect_error(&[405]);
    // outside /v1 an unknown route stays a 404 without the token
    app.call("GET", "/nothing-here")
        .no_token()
        .send()
        .expect_error(&[404]);
}
