//! `deploy/` against the code: every command line in the systemd unit, the Dockerfile and the
//! Kubernetes manifests parses with the real flags of `clearance serve` (clap itself parses
//! them), every `CLEARANCE_*` variable set is one clap reads, the probes use `/readyz` and
//! `/healthz` on the listening port, and the data directory is the persistent volume.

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
    let mut docs = vec![];
    let mut entries: Vec<_> = std::fs::read_dir(deploy_dir().join("k8s"))
        .expect("deploy/k8s")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
        .collect();
    entries.sort();
    assert!(!entries.is_empty(), "no manifests in deploy/k8s");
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
    // probes
    let readiness = &c["readinessProbe"]["httpGet"];
    let liveness = &c["livenessProbe"]["httpGet"];
    assert_eq!(readiness["path"], "/readyz");
    assert_eq!(liveness["path"], "/healthz");
    assert_eq!(port_number(&readiness["port"], c), port);
    assert_eq!(port_number(&liveness["port"], c), port);
    if c.get("startupProbe").is_some() {
        assert_eq!(port_number(&c["startupProbe"]["httpGet"]["port"], c), port);
    }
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
        !words.iter().any(|w| w.starts_with("--api-token")),
        "the token must not be on the command line"
    );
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
    let args = parse_serve(
        &after_serve(&words, "Dockerfile"),
        "Dockerfile ENTRYPOINT+CMD",
    );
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
