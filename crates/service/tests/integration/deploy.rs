//! `deploy/` against the code: every command line in the systemd unit, the Dockerfile and the
//! Kubernetes manifests parses with the real flags of `clearance serve` (clap itself parses
//! them), every `CLEARANCE_*` variable set is one clap reads, the probes use `/readyz` and
//! `/healthz` on the listening port, the data directory is the persistent volume, the token
//! is required everywhere (and the image's own command refuses to start without one), the
//! replicas on PostgreSQL (`deploy/k8s/replicas`, `deploy/compose.yaml`) read their
//! connection string from a secret file and are autoscaled on CPU, and the Grafana dashboard
//! queries only metrics that a real `/metrics` has.

use clap::{Args, FromArgMatches};
use clearance::server::ServeArgs;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn deploy_dir() -> PathBuf {
    crate::support::repo_root().join("deploy")
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(deploy_dir().join(rel)).unwrap_or_else(|e| panic!("deploy/{rel}: {e}"))
}

/// The `serve` command as clap builds it from `ServeArgs`.
fn serve_command() -> clap::Command {
    ServeArgs::augment_args(clap::Command::new("serve")).no_binary_name(true)
}

/// Parses `args` (after `serve`) exactly as the binary would, with no environment influence.
#[track_caller]
fn parse_serve(args: &[String], origin: &str) -> ServeArgs {
    let flags: Vec<String> = serve_command()
        .get_arguments()
        .filter_map(|a| a.get_long().map(|l| format!("--{l}")))
        .collect();
    for a in args.iter().filter(|a| a.starts_with("--")) {
        let flag = a.split('=').next().unwrap_or(a);
        assert!(
            flags.iter().any(|f| f == flag),
            "{origin}: {flag} is not a flag of `clearance serve` ({flags:?})"
        );
    }
    let matches = serve_command()
        .try_get_matches_from(args)
        .unwrap_or_else(|e| {
            panic!(
                "{origin}: `clearance serve {}` does not parse: {e}",
                args.join(" ")
            )
        });
    ServeArgs::from_arg_matches(&matches).unwrap_or_else(|e| panic!("{origin}: {e}"))
}

/// The environment variables `clearance serve` reads.
fn serve_env_vars() -> Vec<String> {
    serve_command()
        .get_arguments()
        .filter_map(|a| a.get_env().map(|e| e.to_string_lossy().into_owned()))
        .collect()
}

/// `serve ...` out of a command line that starts with the binary.
#[track_caller]
fn after_serve(words: &[String], origin: &str) -> Vec<String> {
    let i = words
        .iter()
        .position(|w| w == "serve")
        .unwrap_or_else(|| panic!("{origin}: no `serve` in {words:?}"));
    assert!(
        words[..i].iter().all(|w| w.ends_with("clearance")),
        "{origin}: `serve` is not the subcommand of the clearance binary: {words:?}"
    );
    words[i + 1..].to_vec()
}

fn k8s_documents() -> Vec<Value> {
    manifests("k8s")
}

/// Every document of the YAML files directly in `deploy/DIR`.
fn manifests(dir: &str) -> Vec<Value> {
    let mut docs = vec![];
    let mut entries: Vec<_> = std::fs::read_dir(deploy_dir().join(dir))
        .expect("a deploy directory")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
        .collect();
    entries.sort();
    assert!(!entries.is_empty(), "no manifests in deploy/{dir}");
    for path in entries {
        let text = std::fs::read_to_string(&path).expect("manifest");
        let what = path.display().to_string();
        docs.extend(
            crate::support::yaml_documents(&text, &what)
                .into_iter()
                .filter(|d| !d.is_null()),
        );
    }
    docs
}

fn of_kind<'a>(docs: &'a [Value], kind: &str) -> Vec<&'a Value> {
    docs.iter().filter(|d| d["kind"] == kind).collect()
}

fn as_strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| {
            a.iter()
                .map(|x| match x {
                    Value::String(s) => s.clone(),
                    other => other.to_string(),
                })
                .collect()
        })
        .unwrap_or_default()
}

/// A named or numeric container port.
fn port_number(port: &Value, container: &Value) -> u64 {
    match port {
        Value::Number(n) => n.as_u64().expect("port"),
        Value::String(name) => container["ports"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == name.as_str()))
            .and_then(|p| p["containerPort"].as_u64())
            .unwrap_or_else(|| panic!("no container port named {name}")),
        other => panic!("bad port {other}"),
    }
}

#[test]
fn flags_come_from_clap_and_parse_the_defaults() {
    // the helper itself must refuse what clap refuses
    let bad = std::panic::catch_unwind(|| parse_serve(&["--no-such-flag".into()], "test"));
    assert!(bad.is_err());
    let bad =
        std::panic::catch_unwind(|| parse_serve(&["--listen".into(), "nowhere".into()], "test"));
    assert!(bad.is_err());
    let ok = parse_serve(&["--listen".into(), "0.0.0.0:9".into()], "test");
    assert_eq!(ok.listen.port(), 9);
    let vars = serve_env_vars();
    for v in [
        "CLEARANCE_LISTEN",
        "CLEARANCE_DATA_DIR",
        "CLEARANCE_API_TOKEN",
    ] {
        assert!(vars.iter().any(|x| x == v), "{v} missing from {vars:?}");
    }
}

#[test]
fn kubernetes_statefulset_runs_the_real_flags_with_probes_and_a_volume() {
    let docs = k8s_documents();
    let sets = of_kind(&docs, "StatefulSet");
    assert_eq!(sets.len(), 1, "one StatefulSet");
    let set = sets[0];
    assert_eq!(
        set["spec"]["replicas"], 1,
        "one replica: the store is local"
    );
    let pod = &set["spec"]["template"];
    let containers = pod["spec"]["containers"].as_array().expect("containers");
    assert_eq!(containers.len(), 1);
    let c = &containers[0];
    let mut words = as_strings(&c["command"]);
    words.extend(as_strings(&c["args"]));
    let args = parse_serve(&after_serve(&words, "k8s"), "k8s StatefulSet");
    assert!(
        args.listen.ip().is_unspecified(),
        "k8s must listen on all interfaces, not {}",
        args.listen
    );
    let port = u64::from(args.listen.port());
    assert!(
        c["ports"]
            .as_array()
            .is_some_and(|ps| ps.iter().any(|p| p["containerPort"] == port)),
        "containerPort {port} not declared"
    );
    // probes: the startup probe waits for the models (/healthz is 200 at once, so a startup
    // probe on it would hold nothing back)
    let readiness = &c["readinessProbe"]["httpGet"];
    let liveness = &c["livenessProbe"]["httpGet"];
    let startup = &c["startupProbe"]["httpGet"];
    assert_eq!(readiness["path"], "/readyz");
    assert_eq!(liveness["path"], "/healthz");
    assert_eq!(
        startup["path"], "/readyz",
        "startupProbe must wait for /readyz"
    );
    assert_eq!(port_number(&readiness["port"], c), port);
    assert_eq!(port_number(&liveness["port"], c), port);
    assert_eq!(port_number(&startup["port"], c), port);
    assert!(
        c["lifecycle"]["preStop"].is_object(),
        "no preStop: the pod must leave the endpoints before SIGTERM"
    );
    // the token is required: a file from a non-optional secret volume (or a non-optional
    // secretKeyRef)
    let spec = &pod["spec"];
    let token_file = args
        .api_token_file
        .as_ref()
        .expect("k8s must pass --api-token-file");
    let token_mount = c["volumeMounts"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|m| token_file.starts_with(m["mountPath"].as_str().unwrap_or("?")))
        .unwrap_or_else(|| panic!("{} is on no volume mount", token_file.display()));
    let token_volume = spec["volumes"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|v| v["name"] == token_mount["name"])
        .expect("the token's volume");
    assert!(
        token_volume["secret"].is_object(),
        "the token must come from a Secret"
    );
    assert_ne!(
        token_volume["secret"]["optional"], true,
        "an optional token secret silently gives an unauthenticated API"
    );
    for e in c["env"].as_array().into_iter().flatten() {
        assert_ne!(
            e["valueFrom"]["secretKeyRef"]["optional"], true,
            "optional secret {e}"
        );
    }
    // Pod Security "restricted"
    assert_eq!(
        spec["securityContext"]["seccompProfile"]["type"],
        "RuntimeDefault"
    );
    assert_eq!(spec["securityContext"]["runAsNonRoot"], true);
    assert_eq!(spec["automountServiceAccountToken"], false);
    assert_eq!(c["securityContext"]["allowPrivilegeEscalation"], false);
    assert_eq!(
        c["securityContext"]["capabilities"]["drop"],
        serde_json::json!(["ALL"])
    );
    let image = c["image"].as_str().expect("image");
    assert!(
        image.contains('@')
            || image
                .rsplit_once(':')
                .is_some_and(|(_, tag)| tag != "latest"),
        "image {image} must have a fixed tag"
    );
    assert_eq!(c["imagePullPolicy"], "Always");
    // every object in one namespace, which enforces the restricted profile
    let namespaces = of_kind(&docs, "Namespace");
    assert_eq!(namespaces.len(), 1);
    let ns = &namespaces[0]["metadata"];
    assert_eq!(
        ns["labels"]["pod-security.kubernetes.io/enforce"],
        "restricted"
    );
    for d in docs.iter().filter(|d| d["kind"] != "Namespace") {
        assert_eq!(
            d["metadata"]["namespace"], ns["name"],
            "{} not in the namespace",
            d["kind"]
        );
    }
    // a NetworkPolicy selects the pods and lets the port in
    let policies = of_kind(&docs, "NetworkPolicy");
    assert!(!policies.is_empty(), "no NetworkPolicy");
    let selects = |p: &Value| {
        p["spec"]["podSelector"]["matchLabels"]
            .as_object()
            .is_some_and(|m| m.iter().all(|(k, v)| pod["metadata"]["labels"][k] == *v))
    };
    assert!(
        policies.iter().any(|p| selects(p)
            && p["spec"]["ingress"]
                .as_array()
                .into_iter()
                .flatten()
                .any(|rule| rule["ports"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .any(|pp| pp["port"] == port || port_number(&pp["port"], c) == port))),
        "no NetworkPolicy admits port {port} to the pods"
    );
    // the data directory is the volume claim
    let mounts = c["volumeMounts"].as_array().expect("volumeMounts");
    let data_mount = mounts
        .iter()
        .find(|m| Path::new(m["mountPath"].as_str().unwrap_or("")) == args.data_dir)
        .unwrap_or_else(|| {
            panic!(
                "--data-dir {} is not a mounted volume",
                args.data_dir.display()
            )
        });
    let claims = set["spec"]["volumeClaimTemplates"]
        .as_array()
        .expect("volumeClaimTemplates");
    assert!(
        claims
            .iter()
            .any(|t| t["metadata"]["name"] == data_mount["name"]),
        "the data mount {} is not a volumeClaimTemplate",
        data_mount["name"]
    );
    // environment variables are ones clap reads
    let vars = serve_env_vars();
    for e in c["env"].as_array().into_iter().flatten() {
        let name = e["name"].as_str().unwrap_or("");
        if name.starts_with("CLEARANCE_") {
            assert!(
                vars.iter().any(|v| v == name),
                "{name} is not read by `clearance serve`"
            );
        }
    }
    // the Services select the pods and reach the port
    let labels = pod["metadata"]["labels"].as_object().expect("pod labels");
    let services = of_kind(&docs, "Service");
    assert!(!services.is_empty(), "no Service");
    assert!(
        services
            .iter()
            .any(|s| s["metadata"]["name"] == set["spec"]["serviceName"]),
        "the StatefulSet's serviceName has no Service"
    );
    for s in &services {
        for (k, v) in s["spec"]["selector"].as_object().expect("selector") {
            assert_eq!(
                labels.get(k),
                Some(v),
                "Service selector {k}={v} matches no pod label"
            );
        }
        for p in s["spec"]["ports"].as_array().expect("ports") {
            assert_eq!(port_number(&p["targetPort"], c), port, "Service targetPort");
        }
    }
}

#[test]
fn systemd_unit_runs_the_real_flags() {
    let unit = read("clearance.service");
    let exec: Vec<&str> = unit
        .lines()
        .filter_map(|l| l.trim().strip_prefix("ExecStart="))
        .collect();
    assert_eq!(exec.len(), 1, "one ExecStart");
    let words: Vec<String> = exec[0].split_whitespace().map(str::to_string).collect();
    let args = parse_serve(&after_serve(&words, "systemd"), "systemd ExecStart");
    // the data dir is the unit's StateDirectory under /var/lib
    let state_dir = unit
        .lines()
        .find_map(|l| l.trim().strip_prefix("StateDirectory="))
        .expect("StateDirectory=");
    assert_eq!(args.data_dir, Path::new("/var/lib").join(state_dir.trim()));
    assert!(
        !words
            .iter()
            .any(|w| w.starts_with("--api-token") && !w.starts_with("--api-token-file")),
        "the token must not be on the command line"
    );
    // the token is required: a credential the unit cannot start without
    let token_file = args
        .api_token_file
        .as_ref()
        .expect("the unit must pass --api-token-file");
    let credential = unit
        .lines()
        .find_map(|l| l.trim().strip_prefix("LoadCredential="))
        .expect("LoadCredential= for the token");
    let (name, _source) = credential
        .split_once(':')
        .expect("LoadCredential=NAME:PATH");
    assert_eq!(
        token_file,
        Path::new(&format!("%d/{name}")),
        "--api-token-file is not the credential"
    );
    for l in unit
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("EnvironmentFile="))
    {
        assert!(
            l.starts_with("EnvironmentFile=-"),
            "optional overrides only: {l}"
        );
    }
    // hardening that the operator's tools ask for
    for directive in [
        "CapabilityBoundingSet=",
        "SystemCallFilter=@system-service",
        "ProtectClock=yes",
        "ProtectKernelLogs=yes",
        "ProtectHostname=yes",
        "ProtectProc=invisible",
        "ProcSubset=pid",
        "RestrictRealtime=yes",
        "PrivateUsers=yes",
        "UMask=0077",
    ] {
        assert!(
            unit.lines().any(|l| l.trim() == directive),
            "no {directive}"
        );
    }
    // documentation the project has
    for doc in unit
        .lines()
        .filter_map(|l| l.trim().strip_prefix("Documentation="))
        .flat_map(str::split_whitespace)
    {
        let file = doc
            .strip_prefix("file:///usr/share/doc/clearance/")
            .unwrap_or_else(|| panic!("Documentation={doc} is not an installed project file"));
        let root = crate::support::repo_root();
        assert!(
            root.join(file).exists() || root.join("proto").join(file).exists(),
            "Documentation= names {file}, which the project does not have"
        );
    }
    for line in unit
        .lines()
        .filter_map(|l| l.trim().strip_prefix("Environment="))
    {
        let name = line.split('=').next().unwrap_or("");
        if name.starts_with("CLEARANCE_") {
            assert!(serve_env_vars().iter().any(|v| v == name), "{name}");
        }
    }
    assert!(unit.contains("KillSignal=SIGTERM") || !unit.contains("KillSignal="));
}

/// The JSON-array form of a Dockerfile instruction.
fn dockerfile_array(dockerfile: &str, instruction: &str) -> Vec<String> {
    let line = dockerfile
        .lines()
        .rfind(|l| l.starts_with(instruction))
        .unwrap_or_else(|| panic!("no {instruction} in the Dockerfile"));
    let json = line[instruction.len()..].trim();
    serde_json::from_str(json)
        .unwrap_or_else(|e| panic!("{instruction} must use the exec (JSON) form: {json}: {e}"))
}

#[test]
fn dockerfile_runs_the_real_flags() {
    let dockerfile = read("Dockerfile");
    assert!(
        dockerfile
            .lines()
            .filter(|l| l.starts_with("FROM "))
            .count()
            >= 2,
        "multi-stage build"
    );
    let mut words = dockerfile_array(&dockerfile, "ENTRYPOINT");
    words.extend(dockerfile_array(&dockerfile, "CMD"));
    let serve = after_serve(&words, "Dockerfile");
    let args = parse_serve(&serve, "Dockerfile ENTRYPOINT+CMD");
    assert!(args.api_token.is_none() && !args.allow_unauthenticated);
    // the image's command, as is, with no token: the real binary refuses to start
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_clearance"))
        .arg("serve")
        .args(&serve)
        .env_remove("CLEARANCE_API_TOKEN")
        .env_remove("CLEARANCE_API_TOKEN_FILE")
        .env_remove("CLEARANCE_ALLOW_UNAUTHENTICATED")
        .output()
        .expect("run the image's command");
    assert!(!out.status.success(), "the image serves without a token");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("refusing"), "{stderr}");
    assert!(
        args.listen.ip().is_unspecified(),
        "a container must listen on 0.0.0.0"
    );
    let expose: Vec<u16> = dockerfile
        .lines()
        .filter_map(|l| l.strip_prefix("EXPOSE "))
        .flat_map(|l| {
            l.split_whitespace()
                .filter_map(|p| p.split('/').next()?.parse().ok())
        })
        .collect();
    assert!(
        expose.contains(&args.listen.port()),
        "EXPOSE {expose:?} vs {}",
        args.listen
    );
    let volumes = dockerfile_array(&dockerfile, "VOLUME");
    assert!(
        volumes.iter().any(|v| Path::new(v) == args.data_dir),
        "VOLUME {volumes:?} is not the data dir {}",
        args.data_dir.display()
    );
    if let Some(health) = dockerfile.lines().find(|l| l.contains("CMD curl")) {
        assert!(health.contains(&format!(":{}/healthz", args.listen.port())));
    }
    // the same port and data dir as Kubernetes
    let docs = k8s_documents();
    let set = of_kind(&docs, "StatefulSet")[0];
    let c = &set["spec"]["template"]["spec"]["containers"][0];
    let mut k8s = as_strings(&c["command"]);
    k8s.extend(as_strings(&c["args"]));
    let k8s = parse_serve(&after_serve(&k8s, "k8s"), "k8s");
    assert_eq!(k8s.listen, args.listen);
    assert_eq!(k8s.data_dir, args.data_dir);
}

/// The metric names (`clearance_*`, `process_*`) in a PromQL expression.
fn metric_names(expr: &str) -> Vec<String> {
    let bytes = expr.as_bytes();
    let mut out = vec![];
    let mut i = 0;
    while i < bytes.len() {
        let starts = (expr[i..].starts_with("clearance_") || expr[i..].starts_with("process_"))
            && (i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_'));
        if starts {
            let end = expr[i..]
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == ':'))
                .map_or(expr.len(), |n| i + n);
            out.push(expr[i..end].to_string());
            i = end;
        } else {
            i += 1;
        }
    }
    out
}

/// `(metric, label)` pairs of the label matchers right after each metric name.
fn matcher_labels(expr: &str) -> Vec<(String, String)> {
    let mut out = vec![];
    for name in metric_names(expr) {
        let mut rest = expr;
        while let Some(at) = rest.find(&name) {
            rest = &rest[at + name.len()..];
            if let Some(body) = rest.strip_prefix('{') {
                let inner = &body[..body.find('}').unwrap_or(body.len())];
                for matcher in inner.split(',') {
                    let label: String = matcher
                        .trim()
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                        .collect();
                    if !label.is_empty() {
                        out.push((name.clone(), label));
                    }
                }
            }
        }
    }
    out
}

/// `(labels, inner expression)` of every `by (labels) (inner)` aggregation.
fn groupings(expr: &str) -> Vec<(Vec<String>, String)> {
    let mut out = vec![];
    let mut rest = expr;
    while let Some(at) = rest.find("by (") {
        rest = &rest[at + 4..];
        let close = rest.find(')').unwrap_or(rest.len());
        let labels = rest[..close]
            .split(',')
            .map(|l| l.trim().to_string())
            .collect();
        let after = rest[close..].trim_start_matches(')').trim_start();
        let mut depth = 0;
        let mut end = after.len();
        for (i, c) in after.char_indices() {
            match c {
                '(' => depth += 1,
                ')' => {
                    depth -= 1;
                    if depth == 0 {
                        end = i;
                        break;
                    }
                }
                _ => {}
            }
        }
        out.push((labels, after.get(1..end).unwrap_or("").to_string()));
    }
    out
}

#[test]
fn the_grafana_dashboard_queries_metrics_that_exist() {
    let text = std::fs::read_to_string(deploy_dir().join("grafana/clearance.json"))
        .expect("deploy/grafana/clearance.json");
    let dashboard: Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    assert!(dashboard["title"].is_string() && dashboard["uid"].is_string());
    assert!(dashboard["schemaVersion"].as_u64().is_some());
    // every query: panel targets (rows included) and template variables
    fn collect(panels: &Value, exprs: &mut Vec<String>, count: &mut usize) {
        for p in panels.as_array().into_iter().flatten() {
            collect(&p["panels"], exprs, count);
            if p["type"] == "row" {
                continue;
            }
            *count += 1;
            let targets = p["targets"].as_array().expect("a panel without targets");
            assert!(!targets.is_empty(), "panel {} has no query", p["title"]);
            for t in targets {
                let expr = t["expr"].as_str().expect("expr");
                assert!(!expr.trim().is_empty(), "empty query in {}", p["title"]);
                exprs.push(expr.to_string());
            }
        }
    }
    let mut exprs = vec![];
    let mut count = 0;
    collect(&dashboard["panels"], &mut exprs, &mut count);
    assert!(count >= 10, "{count} panels");
    for v in dashboard["templating"]["list"]
        .as_array()
        .into_iter()
        .flatten()
    {
        if let Some(d) = v["definition"].as_str() {
            exprs.push(d.to_string());
        }
    }

    // a real scrape, with an environment and traffic so that every family has its series
    let app = crate::support::TestApp::start();
    app.create_env("dash", &crate::support::quick_spec(2, 10));
    app.query_ok(
        "dash",
        &serde_json::json!({"configurations": [[0.0, 0.0]], "mode": "hybrid", "threshold": 100.0}),
    );
    let page = crate::metrics::scrape(&app);
    let names = page.sample_names();
    let labels_of = |metric: &str| -> std::collections::BTreeSet<String> {
        page.samples()
            .filter(|s| s.name == metric)
            .flat_map(|s| s.labels.iter().map(|(k, _)| k.clone()))
            .collect()
    };
    // labels a Prometheus server adds to every scraped series
    let target_labels = ["instance", "job"];
    for expr in &exprs {
        let metrics = metric_names(expr);
        assert!(
            !metrics.is_empty(),
            "no clearance or process metric in {expr}"
        );
        for m in &metrics {
            assert!(names.contains(m), "{m} (in {expr}) is not in /metrics");
        }
        for (m, label) in matcher_labels(expr) {
            assert!(
                target_labels.contains(&label.as_str()) || labels_of(&m).contains(&label),
                "{m} has no label {label} (in {expr})"
            );
        }
        for (labels, inner) in groupings(expr) {
            for m in metric_names(&inner) {
                for label in &labels {
                    assert!(
                        target_labels.contains(&label.as_str()) || labels_of(&m).contains(label),
                        "{m} has no label {label} to aggregate by (in {expr})"
                    );
                }
            }
        }
    }
    // the parsers above find what they should
    assert_eq!(
        metric_names("sum by (le) (rate(clearance_a_bucket{x=\"1\"}[5m])) / process_b"),
        ["clearance_a_bucket", "process_b"]
    );
    assert_eq!(
        matcher_labels("clearance_a{x=~\"1\", y!=\"2\"}"),
        [
            ("clearance_a".to_string(), "x".to_string()),
            ("clearance_a".into(), "y".into())
        ]
    );
    assert_eq!(
        groupings("sum by (a, b) (rate(clearance_c[1m]))"),
        [(
            vec!["a".to_string(), "b".to_string()],
            "rate(clearance_c[1m])".to_string()
        )]
    );
}

/// The file a secret volume (not optional) of `pod` puts at `path`, checked: the volume's
/// mount is read-only.
#[track_caller]
fn secret_file(pod: &Value, container: &Value, path: &Path) -> String {
    let mount = container["volumeMounts"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|m| path.starts_with(m["mountPath"].as_str().unwrap_or("?")))
        .unwrap_or_else(|| panic!("{} is on no volume mount", path.display()));
    assert_eq!(mount["readOnly"], true, "secret mounts are read-only");
    let volume = pod["spec"]["volumes"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|v| v["name"] == mount["name"])
        .expect("the mount's volume");
    let secret = &volume["secret"];
    assert!(
        secret.is_object(),
        "{} must come from a Secret",
        path.display()
    );
    assert_ne!(secret["optional"], true, "optional secret {volume}");
    secret["secretName"]
        .as_str()
        .expect("secretName")
        .to_string()
}

#[test]
fn kubernetes_replicas_share_a_database_from_a_secret_and_scale_on_cpu() {
    let docs = manifests("k8s/replicas");
    let deployments = of_kind(&docs, "Deployment");
    assert_eq!(deployments.len(), 1, "one Deployment");
    let deployment = deployments[0];
    let pod = &deployment["spec"]["template"];
    let c = &pod["spec"]["containers"][0];
    let mut words = as_strings(&c["command"]);
    words.extend(as_strings(&c["args"]));
    let args = parse_serve(&after_serve(&words, "replicas"), "k8s Deployment");
    assert!(args.listen.ip().is_unspecified());
    let port = u64::from(args.listen.port());
    // the store is the database of a secret file; no data volume: the pods are stateless
    let store_file = args.store_file.as_ref().expect("--store-file");
    assert!(
        args.store.is_none(),
        "no connection string on the command line"
    );
    assert_eq!(secret_file(pod, c, store_file), "clearance-store");
    let token_file = args.api_token_file.as_ref().expect("--api-token-file");
    assert_eq!(secret_file(pod, c, token_file), "clearance-api-token");
    assert!(deployment["spec"]["volumeClaimTemplates"].is_null());
    assert_eq!(c["readinessProbe"]["httpGet"]["path"], "/readyz");
    assert_eq!(c["startupProbe"]["httpGet"]["path"], "/readyz");
    assert_eq!(c["livenessProbe"]["httpGet"]["path"], "/healthz");
    assert_eq!(
        port_number(&c["readinessProbe"]["httpGet"]["port"], c),
        port
    );
    assert_eq!(c["securityContext"]["readOnlyRootFilesystem"], true);
    assert_eq!(c["securityContext"]["allowPrivilegeEscalation"], false);
    assert_eq!(pod["spec"]["securityContext"]["runAsNonRoot"], true);
    assert!(
        c["resources"]["requests"]["cpu"].is_string(),
        "the autoscaler needs a CPU request"
    );
    // the autoscaler scales this Deployment on CPU, from at least two replicas
    let hpas = of_kind(&docs, "HorizontalPodAutoscaler");
    assert_eq!(hpas.len(), 1);
    let hpa = &hpas[0]["spec"];
    assert_eq!(hpa["scaleTargetRef"]["kind"], "Deployment");
    assert_eq!(
        hpa["scaleTargetRef"]["name"],
        deployment["metadata"]["name"]
    );
    assert!(hpa["minReplicas"].as_u64() >= Some(2));
    assert!(hpa["maxReplicas"].as_u64() > hpa["minReplicas"].as_u64());
    assert!(hpa["metrics"]
        .as_array()
        .expect("metrics")
        .iter()
        .any(|m| m["resource"]["name"] == "cpu"));
    // Services and policies select these pods (and not the StatefulSet's)
    let labels = pod["metadata"]["labels"].as_object().expect("labels");
    let single = k8s_documents();
    let set = of_kind(&single, "StatefulSet")[0];
    let set_labels = &set["spec"]["template"]["metadata"]["labels"];
    for s in of_kind(&docs, "Service") {
        let selector = s["spec"]["selector"].as_object().expect("selector");
        assert!(selector.iter().all(|(k, v)| labels.get(k) == Some(v)));
        assert!(!selector.iter().all(|(k, v)| set_labels[k] == *v));
        for p in s["spec"]["ports"].as_array().expect("ports") {
            assert_eq!(port_number(&p["targetPort"], c), port);
        }
    }
    let policies = of_kind(&docs, "NetworkPolicy");
    assert!(policies
        .iter()
        .any(|p| p["spec"]["podSelector"]["matchLabels"]
            .as_object()
            .is_some_and(|m| m.iter().all(|(k, v)| labels.get(k) == Some(v)))));
    let namespace = &of_kind(&single, "Namespace")[0]["metadata"]["name"];
    for d in &docs {
        assert_eq!(&d["metadata"]["namespace"], namespace, "{}", d["kind"]);
    }
}

#[test]
fn compose_runs_two_replicas_on_one_database_with_the_real_flags() {
    let text = read("compose.yaml");
    let compose = crate::support::yaml_documents(&text, "deploy/compose.yaml")
        .into_iter()
        .next()
        .expect("a document");
    let services = compose["services"].as_object().expect("services");
    assert!(services.contains_key("db"));
    let replicas: Vec<&Value> = services
        .values()
        .filter(|s| s["command"].is_array())
        .collect();
    assert!(replicas.len() >= 2, "two replicas");
    for r in replicas {
        let command = as_strings(&r["command"]);
        let args = parse_serve(&command[1..], "compose");
        assert_eq!(command[0], "serve");
        assert!(args.store.is_none() && args.store_file.is_some());
        assert!(args.api_token_file.is_some());
        // the secret files the flags name exist and hold what the flags expect
        let dir = deploy_dir();
        for (flag_path, secret) in [
            (args.store_file.as_ref().unwrap(), "store_url"),
            (args.api_token_file.as_ref().unwrap(), "api_token"),
        ] {
            assert_eq!(flag_path, &Path::new("/run/secrets").join(secret));
            let file = compose["secrets"][secret]["file"].as_str().expect("file");
            let value = std::fs::read_to_string(dir.join(file)).expect("secret file");
            if secret == "store_url" {
                clearance::server::config::parse_store(value.trim()).expect("a postgres URL");
            }
        }
    }
}
