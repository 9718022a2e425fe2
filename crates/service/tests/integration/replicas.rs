//! Several `clearance serve` processes on one PostgreSQL database (`--store`): a write on one
//! is served by the others at the same version with bit-identical answers; concurrent writes
//! on different replicas are all kept; deletes propagate; the database going away leaves
//! queries answered and writes refused (503, `Retry-After`, `/readyz` says so) until it is
//! back; a replica killed mid-write loses nothing acknowledged.

use crate::pg::Cluster;
use crate::support::*;
use serde_json::{json, Value};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How long a replica may take to serve what another committed (the target is 1 s; this
/// bound only catches a replica that never follows).
const FOLLOW_TIMEOUT: Duration = Duration::from_secs(20);

/// A replica on `url`.
fn replica(url: &str) -> TestApp {
    AppOptions::default()
        .arg("--store", url)
        .arg("--reconcile-interval-ms", 1000)
        .start()
}

/// Waits until `app` serves `name` at `version` (at least); returns its state.
#[track_caller]
fn wait_version(app: &TestApp, name: &str, version: u64) -> Value {
    let deadline = Instant::now() + FOLLOW_TIMEOUT;
    loop {
        let r = app.get_env(name);
        if r.status == 200 && r.json()["model_version"].as_u64() >= Some(version) {
            return r.json();
        }
        assert!(
            Instant::now() < deadline,
            "{name} not at version {version}: {} {}\n{}",
            r.status,
            r.body,
            app.stderr_tail()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until `app` no longer serves `name`.
#[track_caller]
fn wait_gone(app: &TestApp, name: &str) {
    let deadline = Instant::now() + FOLLOW_TIMEOUT;
    while app.get_env(name).status != 404 {
        assert!(Instant::now() < deadline, "{name} still served");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A query answer's numbers as bit patterns, with its version.
fn answer_bits(app: &TestApp, name: &str, body: &Value) -> (u64, Vec<Vec<u64>>) {
    let a = app.query_ok(name, body);
    let column = |key: &str| floats(&a[key]).iter().map(|x| x.to_bits()).collect();
    let gradients = match &a["gradient"] {
        Value::Null => vec![],
        g => matrix(g).concat(),
    };
    (
        a["model_version"].as_u64().expect("version"),
        vec![
            column("distance"),
            column("std"),
            column("lower_bound"),
            gradients.iter().map(|x| x.to_bits()).collect(),
        ],
    )
}

fn upload_body(dof: usize, n: usize, seed: u64, refit: bool) -> Value {
    let qs = configurations(dof, n, seed);
    let ds: Vec<f64> = qs.iter().map(|q| small_scene_distance(dof, q)).collect();
    json!({"configurations": qs, "distances": ds, "refit": refit})
}

/// Every replica answers `name` at `version` with the same bits.
#[track_caller]
fn assert_same_answers(apps: &[&TestApp], name: &str, dof: usize, version: u64) {
    let body = json!({"configurations": configurations(dof, 40, 99), "gradient": true});
    let first = answer_bits(apps[0], name, &body);
    assert_eq!(first.0, version);
    for app in &apps[1..] {
        assert_eq!(answer_bits(app, name, &body), first, "answers differ");
    }
}

#[test]
fn replicas_serve_each_others_writes_bit_for_bit() {
    let Some(cluster) = Cluster::start("replicas_serve_each_others_writes") else {
        return;
    };
    let url = cluster.database("replicas");
    let (a, b, c) = (replica(&url), replica(&url), replica(&url));
    let dof = 3;
    for (name, spec) in quick_specs_of_every_kind() {
        let created = a.put_env(name, &spec(dof, 30));
        created.expect(201);
        wait_version(&b, name, 1);
        wait_version(&c, name, 1);
        assert_same_answers(&[&a, &b, &c], name, dof, 1);
        // an incremental append on another replica, then a refit on the third
        b.upload(name, &upload_body(dof, 7, 1, false)).expect(200);
        wait_version(&a, name, 2);
        wait_version(&c, name, 2);
        assert_same_answers(&[&a, &b, &c], name, dof, 2);
        c.upload(name, &upload_body(dof, 5, 2, true)).expect(200);
        wait_version(&a, name, 3);
        wait_version(&b, name, 3);
        assert_same_answers(&[&c, &a, &b], name, dof, 3);
        // a query pinned to version 2 is answered by it on every replica, with the same bits
        let pinned = json!({
            "configurations": configurations(dof, 40, 99),
            "gradient": true,
            "model_version": 2
        });
        let at_2 = answer_bits(&a, name, &pinned);
        assert_eq!(at_2.0, 2);
        assert_eq!(answer_bits(&b, name, &pinned), at_2);
        assert_eq!(answer_bits(&c, name, &pinned), at_2);
        // a replacement on the first, answered as a replacement (200) at the next version
        let replaced = a.put_env(name, &spec(dof, 40));
        replaced.expect(200);
        assert_eq!(replaced.json()["model_version"], 4);
        wait_version(&b, name, 4);
        assert_eq!(wait_version(&c, name, 4)["samples"], 40);
        assert_same_answers(&[&b, &c, &a], name, dof, 4);
        // an upload retried on another replica with its key is applied once
        let keyed = |app: &TestApp| {
            app.call("POST", &format!("/v1/environments/{name}/samples"))
                .header("Idempotency-Key", &format!("{name}-upload"))
                .json(&upload_body(dof, 2, 3, false))
                .send()
        };
        let first = keyed(&b);
        first.expect(200);
        assert_eq!(first.json()["model_version"], 5);
        let again = keyed(&c);
        again.expect(200);
        assert_eq!(again.header("idempotent-replayed"), Some("true"));
        assert_eq!(again.json(), first.json());
        wait_version(&a, name, 5);
        assert_eq!(wait_version(&c, name, 5)["samples"], 42);
    }
    // a replica started now serves what is stored
    let d = replica(&url);
    assert_same_answers(&[&d, &a], "gp", dof, 5);
    // deletes propagate
    a.delete_env("field").expect(204);
    wait_gone(&b, "field");
    wait_gone(&c, "field");
    wait_gone(&d, "field");
}

#[test]
fn a_robot_from_urdf_is_served_by_every_replica_with_the_same_bits() {
    let Some(cluster) = Cluster::start("urdf_replicas") else {
        return;
    };
    let url = cluster.database("urdf");
    let (a, b) = (replica(&url), replica(&url));
    a.put_env("slider", &crate::spatial::slider_spec(40))
        .expect(201);
    let state = wait_version(&b, "slider", 1);
    assert_eq!(state["joints"], json!(["turn", "reach"]));
    assert_eq!(state["urdf"], a.get_env("slider").json()["urdf"]);
    let qs = crate::spatial::configurations_in_limits(30, 5);
    for mode in ["model", "exact"] {
        let body = json!({"configurations": qs, "mode": mode, "gradient": true});
        assert_eq!(
            answer_bits(&a, "slider", &body),
            answer_bits(&b, "slider", &body)
        );
    }
    let upload = json!({"configurations": [[0.2, -0.1]], "distances": [0.5]});
    b.upload("slider", &upload).expect(200);
    wait_version(&a, "slider", 2);
    let body = json!({"configurations": qs, "gradient": true});
    assert_eq!(
        answer_bits(&a, "slider", &body),
        answer_bits(&b, "slider", &body)
    );
}

#[test]
fn concurrent_uploads_on_different_replicas_are_all_kept() {
    let Some(cluster) = Cluster::start("concurrent_uploads_are_all_kept") else {
        return;
    };
    let url = cluster.database("replicas");
    let (a, b) = (replica(&url), replica(&url));
    let dof = 2;
    a.put_env("race", &quick_spec(dof, 10)).expect(201);
    wait_version(&b, "race", 1);
    // each replica uploads on a model that the other keeps making stale: the version guard
    // refuses the stale commits and the writes are built again on the stored model
    // (CLEARANCE_RACE_ROUNDS sets the rounds, to measure how often a write is refused)
    let rounds: u64 = std::env::var("CLEARANCE_RACE_ROUNDS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(8);
    let refused = AtomicUsize::new(0);
    let refused = &refused;
    std::thread::scope(|s| {
        for (i, app) in [&a, &b].into_iter().enumerate() {
            s.spawn(move || {
                for round in 0..rounds {
                    let body = upload_body(dof, 3, 100 * i as u64 + round, false);
                    // a write that kept meeting newer versions is refused with 503
                    // write_conflict, nothing stored (on a loaded machine the other replica
                    // can win several times in a row): sent again, as a client does
                    let mut tries = 0;
                    loop {
                        let r = app.upload("race", &body);
                        if r.status == 503 && tries < 20 {
                            assert_eq!(r.expect_error(&[503]), "write_conflict");
                            refused.fetch_add(1, Ordering::Relaxed);
                            tries += 1;
                            continue;
                        }
                        r.expect(200);
                        break;
                    }
                }
            });
        }
    });
    eprintln!(
        "write_conflict refusals: {} over {} uploads",
        refused.load(Ordering::Relaxed),
        2 * rounds
    );
    let version = 1 + 2 * rounds;
    let state = wait_version(&a, "race", version);
    assert_eq!(state["model_version"], version);
    assert_eq!(state["samples"], 10 + 2 * 3 * rounds);
    wait_version(&b, "race", version);
    assert_same_answers(&[&a, &b], "race", dof, version);
}

#[test]
fn without_the_database_queries_are_answered_and_writes_wait_for_it() {
    let Some(cluster) = Cluster::start("without_the_database") else {
        return;
    };
    let url = cluster.database("replicas");
    let (a, b) = (replica(&url), replica(&url));
    let dof = 2;
    a.put_env("arm", &quick_spec(dof, 10)).expect(201);
    wait_version(&b, "arm", 1);
    assert_eq!(a.get("/readyz").json()["store"], "available");
    cluster.stop();
    for app in [&a, &b] {
        // reads are answered from memory
        assert_eq!(
            answer_bits(app, "arm", &json!({"configurations": [[0.1, 0.2]]})).0,
            1
        );
        app.get_env("arm").expect(200);
        // writes are refused, nothing stored, to be retried
        let r = app.upload("arm", &upload_body(dof, 2, 5, false));
        assert_eq!(r.expect_error(&[503]), "store_unavailable");
        assert!(r.header("retry-after").is_some());
        let r = app.put_env("other", &quick_spec(dof, 3));
        assert_eq!(r.expect_error(&[503]), "store_unavailable");
        // ready (it answers queries), and saying that writes cannot be stored
        let ready = app.get("/readyz");
        ready.expect(200);
        assert_eq!(ready.json()["store"], "unavailable");
    }
    cluster.restart();
    // everything resumes without a restart of the replicas
    let deadline = Instant::now() + FOLLOW_TIMEOUT;
    loop {
        let r = b.upload("arm", &upload_body(dof, 2, 6, false));
        if r.status == 200 {
            assert_eq!(r.json()["model_version"], 2);
            break;
        }
        assert_eq!(r.expect_error(&[503]), "store_unavailable");
        assert!(Instant::now() < deadline, "writes did not resume");
        std::thread::sleep(Duration::from_millis(100));
    }
    wait_version(&a, "arm", 2);
    assert_same_answers(&[&a, &b], "arm", dof, 2);
    for app in [&a, &b] {
        let deadline = Instant::now() + FOLLOW_TIMEOUT;
        while app.get("/readyz").json()["store"] != "available" {
            assert!(
                Instant::now() < deadline,
                "readyz still reports the store gone"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    assert!(a.get_env("other").status == 404);
}

#[test]
fn a_replica_killed_mid_write_loses_nothing_acknowledged() {
    let Some(cluster) = Cluster::start("a_replica_killed_mid_write") else {
        return;
    };
    let url = cluster.database("replicas");
    let (mut a, b) = (replica(&url), replica(&url));
    let dof = 2;
    let initial = 10;
    a.put_env("arm", &quick_spec(dof, initial)).expect(201);
    wait_version(&b, "arm", 1);
    // uploads stream to the first replica while it is killed
    let per_upload = 4;
    let acknowledged = std::sync::Mutex::new(Vec::<u64>::new());
    std::thread::scope(|s| {
        let a_ref = &a;
        let acked = &acknowledged;
        let writer = s.spawn(move || {
            for round in 0..200u64 {
                let call = a_ref
                    .call("POST", "/v1/environments/arm/samples")
                    .json(&upload_body(dof, per_upload, 1000 + round, false))
                    .no_retry();
                match call.try_send() {
                    Ok(r) if r.status == 200 => acked
                        .lock()
                        .unwrap()
                        .push(r.json()["model_version"].as_u64().unwrap()),
                    Ok(r) => panic!("upload answered {} {}", r.status, r.body),
                    Err(_) => return,
                }
            }
        });
        let deadline = Instant::now() + Duration::from_secs(30);
        while acknowledged.lock().unwrap().len() < 5 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        // SIGKILL while uploads are in flight (the writer stops at the broken connection)
        std::thread::sleep(Duration::from_millis(7));
        let _ = std::process::Command::new("kill")
            .arg("-KILL")
            .arg(a_ref.pid().expect("the replica runs").to_string())
            .status();
        writer.join().unwrap();
    });
    a.kill();
    let acked = acknowledged.into_inner().unwrap();
    let last = *acked.last().expect("some uploads acknowledged");
    // the survivor serves every acknowledged upload, and a whole number of uploads: no
    // half-written version (a commit that was under way at the kill may be there too)
    let state = wait_version(&b, "arm", last);
    let version = state["model_version"].as_u64().unwrap();
    assert!(
        version == last || version == last + 1,
        "{version} after {last}"
    );
    let samples = state["samples"].as_u64().unwrap();
    assert_eq!(samples, initial as u64 + per_upload as u64 * (version - 1));
    // and the killed replica, started again, serves the same
    a.restart();
    wait_version(&a, "arm", version);
    assert_same_answers(&[&a, &b], "arm", dof, version);
}
