//! The store under damage (a disk that fills, a row that rots, a file that goes missing): a
//! stored environment that cannot be loaded is
//! quarantined while the others are served, a full disk is a 507 `storage_full` that stores
//! nothing, and a database file missing beside its write-ahead log stops the start.

use crate::support::*;
use serde_json::json;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs SQL on the stopped server's database file.
fn sql(app: &TestApp, statement: &str) {
    let path = app.data_dir().join("clearance.sqlite3");
    let c = rusqlite::Connection::open(&path).expect("open the store");
    c.execute_batch(statement).expect("sql");
}

#[test]
fn an_environment_whose_stored_state_cannot_be_loaded_is_quarantined_and_the_rest_served() {
    let mut app = TestApp::start();
    for name in ["good", "bad-state", "bad-spec"] {
        app.create_env(name, &quick_spec(2, 10));
    }
    app.stop();
    sql(
        &app,
        "UPDATE environments SET model_state = x'0102' WHERE name = 'bad-state';
         UPDATE environments SET spec = '{\"robot\": 1}' WHERE name = 'bad-spec';",
    );
    // the restart waits for /readyz 200: two bad rows do not hold it at 503
    app.restart();
    app.get_env("good").expect(200);
    app.query_ok(
        "good",
        &json!({"configurations": [[0.1, 0.2]], "mode": "model"}),
    );
    for name in ["bad-state", "bad-spec"] {
        let r = app.get_env(name);
        assert_eq!(r.expect_error(&[409]), "environment_quarantined", "{name}");
        assert!(r.body.contains("PUT it again or DELETE it"), "{}", r.body);
        let q = app.query(name, &json!({"configurations": [[0.1, 0.2]]}));
        assert_eq!(q.expect_error(&[409]), "environment_quarantined");
        let body = json!({"configurations": [[0.1, 0.2]], "distances": [1.0]});
        assert_eq!(
            app.upload(name, &body).expect_error(&[409]),
            "environment_quarantined"
        );
    }
    let list = app.get("/v1/environments").json();
    let served: Vec<&str> = list["environments"]
        .as_array()
        .expect("environments")
        .iter()
        .filter_map(|e| e["name"].as_str())
        .collect();
    assert_eq!(served, ["good"]);
    let held = list["quarantined"].as_array().expect("quarantined list");
    assert_eq!(held.len(), 2, "{list}");
    assert!(held.iter().all(|e| e["status"] == "quarantined"));
    assert!(held
        .iter()
        .all(|e| !e["reason"].as_str().unwrap_or("").is_empty()));
    let ready = app.get("/readyz").json();
    assert_eq!(ready["quarantined"], 2);
    let metrics = app.metrics();
    assert!(metrics.contains("clearance_environments_quarantined 2"));
    assert!(metrics.contains("clearance_environment_quarantined{environment=\"bad-state\"} 1"));
    // a PUT replaces the quarantined environment, a DELETE removes one
    let replaced = app.put_env("bad-state", &quick_spec(2, 10));
    assert!(matches!(replaced.status, 200 | 201), "{}", replaced.body);
    app.get_env("bad-state").expect(200);
    app.delete_env("bad-spec").expect(204);
    app.get_env("bad-spec").expect_error(&[404]);
    let list = app.get("/v1/environments").json();
    assert!(list.get("quarantined").is_none(), "{list}");
    // and after a restart every environment loads
    app.restart();
    app.get_env("bad-state").expect(200);
}

#[test]
fn a_store_at_its_size_limit_answers_507_and_stores_nothing() {
    let app = AppOptions::default().arg("--max-store-mb", 1).start();
    let mut full = None;
    for i in 0..40 {
        let r = app.put_env(&format!("e{i}"), &quick_spec(2, 2000));
        if r.status != 201 {
            full = Some((i, r));
            break;
        }
    }
    let (i, r) = full.expect("1 MiB holds fewer than 40 environments of 2,000 samples");
    assert_eq!(r.expect_error(&[507]), "storage_full");
    app.get_env(&format!("e{i}")).expect_error(&[404]);
    // what was stored is still served, and reads go on
    app.get_env("e0").expect(200);
    app.query_ok(
        "e0",
        &json!({"configurations": [[0.1, 0.2]], "mode": "model"}),
    );
    // a delete frees room (SQLite reuses the freed pages)
    app.delete_env("e0").expect(204);
    app.create_env("small", &quick_spec(2, 10));
}

/// A tmpfs of `size` mounted on a fresh directory, unmounted on drop; `None` where mounting is
/// not permitted (not root).
struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    fn mount(size: &str) -> Option<Self> {
        let dir = tempfile::tempdir().ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Tmpfs(dir))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.0.path()).status();
    }
}

#[test]
fn a_full_disk_answers_507_and_stores_nothing() {
    let Some(disk) = Tmpfs::mount("3m") else {
        eprintln!(
            "a_full_disk_answers_507: cannot mount a tmpfs here (not root); the size-limit \
             test covers the same SQLITE_FULL path"
        );
        return;
    };
    let data = disk.0.path().join("data");
    let mut app = AppOptions::default().data_dir(&data).start();
    let mut stored = vec![];
    let mut refused = None;
    for i in 0..60 {
        let name = format!("e{i}");
        let r = app.put_env(&name, &quick_spec(2, 2000));
        if r.status == 201 {
            stored.push(name);
        } else {
            refused = Some(r);
            break;
        }
    }
    let r = refused.expect("3 MiB holds fewer than 60 environments of 2,000 samples");
    assert_eq!(r.expect_error(&[507]), "storage_full");
    app.get_env(&stored[0]).expect(200);
    // everything acknowledged survives a crash on the full disk
    app.kill();
    app.restart();
    for name in &stored {
        app.get_env(name).expect(200);
    }
    drop(app);
}

#[test]
fn a_database_missing_beside_its_write_ahead_log_stops_the_start() {
    let mut app = TestApp::start();
    app.create_env("e", &quick_spec(2, 10));
    // SIGKILL: the commits are in the write-ahead log, not yet checkpointed
    app.kill();
    let data = app.data_dir().to_path_buf();
    assert!(data.join("clearance.sqlite3-wal").exists());
    std::fs::remove_file(data.join("clearance.sqlite3")).expect("remove the database");
    let mut child = Command::new(env!("CARGO_BIN_EXE_clearance"))
        .args(["serve", "--listen", "127.0.0.1:0", "--data-dir"])
        .arg(&data)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if started.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("the server started on a data directory with an orphaned log");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().expect("stderr"), &mut stderr)
        .expect("stderr");
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("write-ahead log"), "{stderr}");
    assert!(
        data.join("clearance.sqlite3-wal").exists(),
        "the log must be left for recovery"
    );
}
