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
