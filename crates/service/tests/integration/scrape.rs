//! `/metrics` read by a third-party parser, prometheus-parse (the crate an operator's Rust
//! tooling would use), next to the strict parser of [`crate::exposition`]: a real server's
//! page after queries, uploads, errors and a delete parses, every sample belongs to a family
//! with `# HELP` and `# TYPE`, and histograms come out as histograms.

use crate::support::*;
use prometheus_parse::{Scrape, Value};
use serde_json::json;
use std::collections::BTreeSet;

fn parse(text: &str) -> Scrape {
    Scrape::parse(text.lines().map(|l| Ok(l.to_string())))
        .unwrap_or_else(|e| panic!("prometheus-parse refused the page: {e}\n{text}"))
}

/// The `# TYPE` of every family on the page, by family name.
fn declared_types(text: &str) -> Vec<(String, String)> {
    text.lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .filter_map(|l| l.split_once(' '))
        .map(|(name, kind)| (name.to_string(), kind.trim().to_string()))
        .collect()
}

#[test]
fn a_busy_page_parses_with_prometheus_parse_and_every_family_has_help_and_type() {
    let app = TestApp::start();
    app.create_env("kept", &quick_spec(2, 20));
    app.create_env("gone", &quick_spec(2, 0));
    let qs = configurations(2, 6, 5);
    app.query_ok("kept", &json!({"configurations": qs}));
    app.query_ok(
        "kept",
        &json!({"configurations": qs, "mode": "hybrid", "threshold": 100.0}),
    );
    app.query("kept", &json!({"configurations": "x"}))
        .expect_error(&[422]);
    let _ = app
        .call("BREW", "/v1/environments/kept")
        .no_retry()
        .try_send();
    app.call("DELETE", "/v1/environments/gone")
        .send()
        .expect(204);
    let text = app.metrics();
    let page = parse(&text);
    let types = declared_types(&text);
    let typed: BTreeSet<&str> = types.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(typed.len(), types.len(), "a family is declared twice");
    assert!(types.len() >= 25, "only {} families", types.len());
    for (family, kind) in &types {
        assert!(
            ["counter", "gauge", "histogram"].contains(&kind.as_str()),
            "{family} has TYPE {kind}"
        );
        let help = page.docs.get(family).map(String::as_str).unwrap_or("");
        assert!(!help.trim().is_empty(), "{family} has no HELP");
    }
    assert!(!page.samples.is_empty());
    let mut histograms = 0;
    for sample in &page.samples {
        let name = sample.metric.as_str();
        match &sample.value {
            Value::Counter(v) | Value::Gauge(v) => {
                assert!(typed.contains(name), "{name} has no TYPE");
                assert!(v.is_finite() && *v >= 0.0, "{name} = {v}");
            }
            Value::Histogram(buckets) => {
                histograms += 1;
                assert!(typed.contains(name), "{name} has no TYPE");
                assert!(buckets.windows(2).all(|w| w[0].count <= w[1].count));
                assert!(buckets.iter().any(|b| b.less_than.is_infinite()));
            }
            // prometheus-parse leaves a histogram's _sum and _count untyped
            Value::Untyped(_) => {
                let family = name
                    .strip_suffix("_sum")
                    .or_else(|| name.strip_suffix("_count"))
                    .unwrap_or_else(|| panic!("{name} is untyped"));
                assert!(
                    types.iter().any(|(n, k)| n == family && k == "histogram"),
                    "{name} is untyped"
                );
            }
            Value::Summary(_) => panic!("{name} is a summary; none is declared"),
        }
    }
    assert!(histograms > 0, "no histogram parsed as one");
    let environments: BTreeSet<&str> = page
        .samples
        .iter()
        .filter_map(|s| s.labels.get("environment"))
        .collect();
    assert_eq!(environments, BTreeSet::from(["kept"]));
    let methods: BTreeSet<&str> = page
        .samples
        .iter()
        .filter_map(|s| s.labels.get("method"))
        .collect();
    assert!(
        methods.contains("other") && !methods.contains("BREW"),
        "{methods:?}"
    );
}
