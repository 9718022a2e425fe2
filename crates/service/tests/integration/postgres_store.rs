//! The PostgreSQL store against a real server (a throwaway cluster per test, see `pg`):
//! bit-exact round trips, one transaction per write, the version guard, serialised writers,
//! migrations, change notifications and an outage.

use crate::pg::Cluster;
use clearance::store::{
    EnvironmentRecord, ModelState, ModelUpdate, PendingTraining, PostgresStore, PutOptions,
    Receipt, SampleLedger, Store, StoreError, StoreEvent,
};
use clearance_core::calibration::Calibration;
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use std::time::{Duration, Instant};

fn gp_state(calibration: Calibration) -> ModelState {
    ModelState::Gp {
        kernel: KernelKind::FkStacked,
        hyperparameters: Hyperparameters {
            gamma: 0.1 + 0.2,
            amplitude: 1.0 / 3.0,
            noise_std: 0.05,
            mean: -1e-300,
        },
        calibration,
        ledger: SampleLedger::default(),
    }
}

fn calibration() -> Calibration {
    Calibration {
        knots: vec![0.0, 0.1 + 0.2],
        scales: vec![1.5, std::f64::consts::PI / 3.0],
        ..Calibration::identity()
    }
}

fn record(name: &str, version: u64) -> EnvironmentRecord {
    EnvironmentRecord {
        name: name.into(),
        spec: r#"{"robot":{"links":[{"length":1.0,"width":0.2}]}}"#.into(),
        state: gp_state(calibration()),
        model_version: version,
        max_samples: 5,
        created_at_ms: 1000,
        updated_at_ms: 2000,
    }
}

fn samples(n: usize, offset: f64) -> (Vec<Vec<f64>>, Vec<f64>) {
    let qs = (0..n)
        .map(|i| vec![offset + i as f64 / 7.0, -(i as f64) / 3.0])
        .collect();
    let ys = (0..n).map(|i| offset + (i as f64).sqrt()).collect();
    (qs, ys)
}

fn update(version: u64, refactorised: bool) -> ModelUpdate {
    ModelUpdate {
        model_version: version,
        state: gp_state(Calibration::identity()),
        updated_at_ms: 3000 + version as i64,
        refactorised,
    }
}

fn bits(rows: &[Vec<f64>]) -> Vec<Vec<u64>> {
    rows.iter()
        .map(|r| r.iter().map(|x| x.to_bits()).collect())
        .collect()
}

/// A cluster and a fresh database on it, or `None` (skipped) without PostgreSQL.
fn database(test: &str) -> Option<(Cluster, String)> {
    let cluster = Cluster::start(test)?;
    let url = cluster.database("store_test");
    Some((cluster, url))
}

#[test]
fn round_trips_are_bit_exact_and_appends_keep_their_segments() {
    let Some((_cluster, url)) = database("round_trips_are_bit_exact") else {
        return;
    };
    let store = PostgresStore::open(&url).unwrap();
    assert!(store.is_available());
    assert!(!store.location().contains("password"));
    let (mut qs, mut ys) = samples(4, 0.0);
    qs[0] = vec![-0.0, f64::MIN_POSITIVE];
    ys[1] = 0.1 + 0.2;
    let r = record("arm.1", 1);
    store.put(&r, &qs, &ys, PutOptions::default()).unwrap();
    let back = store.load("arm.1").unwrap().unwrap();
    assert_eq!(back.record, r);
    assert_eq!(bits(&back.configurations), bits(&qs));
    assert_eq!(
        back.distances
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>(),
        ys.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(back.segments, vec![4]);
    assert!(store.load("other").unwrap().is_none());
    // 4 + 3 samples, keep 5: the two oldest go and the rest becomes one segment
    let (more, more_y) = samples(3, 10.0);
    store
        .append_samples("arm.1", &more, &more_y, 5, &update(2, false))
        .unwrap();
    let back = store.load("arm.1").unwrap().unwrap();
    assert_eq!(back.record.model_version, 2);
    assert_eq!(back.record.state, gp_state(Calibration::identity()));
    assert_eq!(back.segments, vec![5]);
    let mut expected = qs[2..].to_vec();
    expected.extend(more.clone());
    assert_eq!(bits(&back.configurations), bits(&expected));
    // an append within the limit is a segment of its own
    store
        .append_samples("arm.1", &more[..1], &more_y[..1], 10, &update(3, false))
        .unwrap();
    assert_eq!(store.load("arm.1").unwrap().unwrap().segments, vec![5, 1]);
    store
        .append_samples("arm.1", &more[..1], &more_y[..1], 10, &update(4, true))
        .unwrap();
    assert_eq!(store.load("arm.1").unwrap().unwrap().segments, vec![7]);
    assert_eq!(store.sample_count("arm.1").unwrap(), 7);
    // a store opened again (a restart) reads the same
    drop(store);
    let again = PostgresStore::open(&url).unwrap();
    assert_eq!(again.load_all().unwrap().len(), 1);
    let versions = again.versions().unwrap();
    assert_eq!(versions.len(), 1);
    assert_eq!(versions[0].model_version, 4);
}

#[test]
fn stale_and_failed_writes_change_nothing() {
    let Some((_cluster, url)) = database("stale_and_failed_writes_change_nothing") else {
        return;
    };
    let store = PostgresStore::open(&url).unwrap();
    let (qs, ys) = samples(3, 0.0);
    assert!(matches!(
        store.append_samples("missing", &qs, &ys, 10, &update(2, false)),
        Err(StoreError::NotFound(_))
    ));
    assert!(store
        .put(&record("a", 1), &qs, &ys[..1], PutOptions::default())
        .is_err());
    store
        .put(&record("a", 1), &qs, &ys, PutOptions::default())
        .unwrap();
    // a second "new" environment of the same name: another replica created it first
    match store.put(&record("a", 1), &qs[..1], &ys[..1], PutOptions::default()) {
        Err(StoreError::Conflict {
            expected, found, ..
        }) => {
            assert_eq!(expected, 0);
            assert_eq!(found.map(|f| f.model_version), Some(1));
        }
        other => panic!("expected a conflict, got {other:?}"),
    }
    // an append built on version 1 twice: the second is stale
    store
        .append_samples("a", &qs[..1], &ys[..1], 10, &update(2, false))
        .unwrap();
    assert!(matches!(
        store.append_samples("a", &qs[..1], &ys[..1], 10, &update(2, false)),
        Err(StoreError::Conflict { expected: 1, .. })
    ));
    // a replacement of version 2 built on version 1 is stale too; on 2 it commits and keeps
    // the creation time
    assert!(matches!(
        store.put(&record("a", 2), &qs, &ys, PutOptions::default()),
        Err(StoreError::Conflict { .. })
    ));
    let mut replaced = record("a", 3);
    replaced.created_at_ms = 9999;
    store
        .put(&replaced, &qs[..2], &ys[..2], PutOptions::default())
        .unwrap();
    let back = store.load("a").unwrap().unwrap();
    assert_eq!(back.record.created_at_ms, 1000);
    assert_eq!(back.record.model_version, 3);
    assert_eq!(back.distances, ys[..2].to_vec());
    assert!(store.delete_environment("a").unwrap());
    assert!(!store.delete_environment("a").unwrap());
    assert!(store.load("a").unwrap().is_none());
    assert_eq!(store.sample_count("a").unwrap(), 0);
    // after a delete, the name is new again
    store
        .put(&record("a", 1), &qs, &ys, PutOptions::default())
        .unwrap();
}

#[test]
fn writers_on_two_connections_are_serialised_by_the_database() {
    let Some((_cluster, url)) = database("writers_are_serialised") else {
        return;
    };
    let first = PostgresStore::open(&url).unwrap();
    let (qs, ys) = samples(2, 0.0);
    first
        .put(&record("a", 1), &qs, &ys, PutOptions::default())
        .unwrap();
    // two replicas (two stores, their own pools) race for the same next versions
    let stores = [
        std::sync::Arc::new(first),
        std::sync::Arc::new(PostgresStore::open(&url).unwrap()),
    ];
    let threads: Vec<_> = (0..2)
        .map(|t| {
            let store = stores[t].clone();
            std::thread::spawn(move || {
                let mut won = vec![];
                for version in 2..=30u64 {
                    let q = vec![vec![t as f64, version as f64]];
                    match store.append_samples("a", &q, &[0.5], 1000, &update(version, false)) {
                        Ok(()) => won.push(version),
                        Err(StoreError::Conflict { .. }) => {}
                        Err(e) => panic!("{e}"),
                    }
                }
                won
            })
        })
        .collect();
    let won: Vec<Vec<u64>> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    let mut all: Vec<u64> = won.concat();
    all.sort();
    // every version was written exactly once, by one of the two
    assert_eq!(all, (2..=30).collect::<Vec<_>>());
    let back = stores[1].load("a").unwrap().unwrap();
    assert_eq!(back.record.model_version, 30);
    assert_eq!(back.configurations.len(), 2 + 29);
    assert_eq!(back.segments.len(), 30);
}

#[test]
fn receipts_and_pending_trainings_are_kept_with_their_writes() {
    let Some((_cluster, url)) = database("receipts_and_pending_trainings") else {
        return;
    };
    let store = PostgresStore::open(&url).unwrap();
    let (qs, ys) = samples(3, 0.0);
    let receipt = |key: &str, status: u16| Receipt {
        environment: "a".into(),
        key: key.into(),
        fingerprint: [3; 32],
        status,
        body: b"{}".to_vec(),
        created_at_ms: clearance::store::now_ms(),
    };
    let first = receipt("k1", 201);
    store
        .put(
            &record("a", 1),
            &qs,
            &ys,
            PutOptions {
                receipt: Some(&first),
                ..PutOptions::default()
            },
        )
        .unwrap();
    assert_eq!(store.receipt("a", "k1").unwrap(), Some(first.clone()));
    // the key again (another replica's retry): refused before anything is written
    match store.append_samples_with_receipt("a", &qs, &ys, 10, &update(2, false), Some(&first)) {
        Err(StoreError::Receipted(r)) => assert_eq!(*r, first),
        other => panic!("{other:?}"),
    }
    assert_eq!(store.load("a").unwrap().unwrap().record.model_version, 1);
    // a pending training: listed, completed only while it is pending
    let pending = PendingTraining {
        name: "b".into(),
        spec: "{}".into(),
        accepted_at_ms: 42,
    };
    store.accept_training(&pending, None).unwrap();
    assert_eq!(store.pending_trainings().unwrap(), vec![pending.clone()]);
    assert!(matches!(
        store.put(
            &record("b", 1),
            &qs,
            &ys,
            PutOptions {
                completes: Some(41),
                ..PutOptions::default()
            }
        ),
        Err(StoreError::Superseded(_))
    ));
    assert!(store.load("b").unwrap().is_none());
    store
        .put(
            &record("b", 1),
            &qs,
            &ys,
            PutOptions {
                completes: Some(42),
                ..PutOptions::default()
            },
        )
        .unwrap();
    assert!(store.pending_trainings().unwrap().is_empty());
    assert_eq!(store.load("b").unwrap().unwrap().record.model_version, 1);
    // a delete removes a pending training and keeps its own receipt
    store
        .accept_training(
            &PendingTraining {
                accepted_at_ms: 43,
                ..pending
            },
            None,
        )
        .unwrap();
    let gone = Receipt {
        environment: "b".into(),
        ..receipt("k2", 204)
    };
    assert!(store
        .delete_environment_with_receipt("b", Some(&gone))
        .unwrap());
    assert!(store.pending_trainings().unwrap().is_empty());
    assert_eq!(store.receipt("b", "k2").unwrap(), Some(gone));
    store.abandon_training("b", 43).unwrap();
}

#[test]
fn migrations_are_applied_once_and_a_newer_schema_is_refused() {
    let Some((cluster, url)) = database("migrations_are_applied_once") else {
        return;
    };
    // replicas starting together: every one migrates or finds the schema migrated
    let threads: Vec<_> = (0..4)
        .map(|_| {
            let url = url.clone();
            std::thread::spawn(move || PostgresStore::open(&url).map(|_| ()))
        })
        .collect();
    for t in threads {
        t.join().unwrap().unwrap();
    }
    let store = PostgresStore::open(&url).unwrap();
    let (qs, ys) = samples(1, 0.0);
    store
        .put(&record("a", 1), &qs, &ys, PutOptions::default())
        .unwrap();
    drop(store);
    let port = cluster.port().to_string();
    let psql = |sql: &str| {
        let out = std::process::Command::new(cluster_bin("psql"))
            .args(["-h", "127.0.0.1", "-p", &port, "-U", crate::pg::USER])
            .args([
                "-d",
                "store_test",
                "-v",
                "ON_ERROR_STOP=1",
                "-At",
                "-c",
                sql,
            ])
            .output()
            .expect("psql");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    };
    assert_eq!(
        psql("SELECT COUNT(*) FROM clearance_migrations"),
        clearance::store::PG_SCHEMA_VERSION.to_string()
    );
    psql("INSERT INTO clearance_migrations (version) VALUES (99)");
    match PostgresStore::open(&url) {
        Err(StoreError::Corrupt(m)) => assert!(m.contains("99"), "{m}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

/// A client binary next to the server binaries the cluster uses.
fn cluster_bin(name: &str) -> std::path::PathBuf {
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg(
            "ls -d ${CLEARANCE_PG_BIN:-} $(pg_config --bindir 2>/dev/null) \
             /usr/lib/postgresql/*/bin 2>/dev/null | tail -1",
        )
        .output()
        .expect("sh");
    std::path::PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()).join(name)
}

/// Waits for an event that satisfies `want`.
fn wait_for(
    events: &mut tokio::sync::mpsc::UnboundedReceiver<StoreEvent>,
    want: impl Fn(&StoreEvent) -> bool,
) -> StoreEvent {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match events.try_recv() {
            Ok(e) if want(&e) => return e,
            Ok(_) => {}
            Err(tokio::sync::mpsc::error::TryRecvError::Empty) => {
                assert!(Instant::now() < deadline, "no such event in time");
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => panic!("events ended: {e}"),
        }
    }
}

#[test]
fn changes_are_heard_and_an_outage_is_reported_and_survived() {
    let Some((cluster, url)) = database("changes_are_heard") else {
        return;
    };
    let writer = PostgresStore::open(&url).unwrap();
    let follower = PostgresStore::open(&url).unwrap();
    let mut events = follower.watch().expect("a shared store has events");
    wait_for(&mut events, |e| *e == StoreEvent::Connected);
    let (qs, ys) = samples(2, 0.0);
    writer
        .put(&record("b.1", 1), &qs, &ys, PutOptions::default())
        .unwrap();
    let changed =
        |e: &StoreEvent, want: &str| matches!(e, StoreEvent::Changed { name, .. } if name == want);
    match wait_for(&mut events, |e| changed(e, "b.1")) {
        StoreEvent::Changed { stored, .. } => {
            let stored = stored.expect("the notification says what is stored");
            assert_eq!((stored.model_version, stored.created_at_ms), (1, 1000));
        }
        other => panic!("{other:?}"),
    }
    // a refused write notifies nobody; a delete does
    assert!(writer
        .put(&record("b.1", 1), &qs, &ys, PutOptions::default())
        .is_err());
    assert!(writer.delete_environment("b.1").unwrap());
    assert_eq!(
        wait_for(&mut events, |e| matches!(e, StoreEvent::Changed { .. })),
        StoreEvent::Changed {
            name: "b.1".into(),
            stored: None
        }
    );
    // the database goes away: writes are refused as unavailable, the follower hears of it
    cluster.stop();
    wait_for(&mut events, |e| matches!(e, StoreEvent::Lost(_)));
    assert!(!follower.is_available());
    match writer.put(&record("c", 1), &qs, &ys, PutOptions::default()) {
        Err(StoreError::Unavailable(_)) => {}
        other => panic!("expected unavailable, got {other:?}"),
    }
    assert!(!writer.is_available());
    // and comes back: the same stores work again, without being opened again
    cluster.restart();
    wait_for(&mut events, |e| *e == StoreEvent::Connected);
    assert!(follower.is_available());
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match writer.put(&record("c", 1), &qs, &ys, PutOptions::default()) {
            Ok(()) => break,
            Err(StoreError::Unavailable(m)) if Instant::now() < deadline => {
                eprintln!("still unavailable: {m}");
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert!(writer.is_available());
    wait_for(&mut events, |e| changed(e, "c"));
    assert_eq!(follower.load("c").unwrap().unwrap().record.model_version, 1);
}
