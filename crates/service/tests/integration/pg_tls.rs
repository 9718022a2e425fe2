//! TLS to PostgreSQL against a real server (a throwaway cluster, see `pg`) that serves a
//! self-signed certificate made by the test (rcgen) and refuses plain connections: every
//! `sslmode` of the `--store` URL does what libpq's does, and the real server runs on it.

use crate::pg::Cluster;
use crate::support::*;
use clearance::store::{PostgresStore, Store, StoreError};
use serde_json::json;

/// A self-signed certificate for `names` (DNS names or IP addresses): its PEM and its key's.
fn self_signed(names: &[&str]) -> (String, String) {
    let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
    let made = rcgen::generate_simple_self_signed(names).expect("a certificate");
    (made.cert.pem(), made.signing_key.serialize_pem())
}

/// Opens the store at `url` + `query`: `Ok` or the error's text.
fn open(url: &str, query: &str) -> Result<(), String> {
    match PostgresStore::open(&format!("{url}?{query}")) {
        Ok(store) => {
            assert!(store.is_available());
            Ok(())
        }
        Err(e) => Err(e.to_string()),
    }
}

#[test]
fn the_store_speaks_tls_as_its_sslmode_says() {
    let Some(cluster) = Cluster::start("the_store_speaks_tls_as_its_sslmode_says") else {
        return;
    };
    let url = cluster.database("tls");
    let dir = tempfile::tempdir().expect("temporary directory");
    let (cert, key) = self_signed(&["127.0.0.1", "localhost"]);
    let ca = dir.path().join("ca.pem");
    std::fs::write(&ca, &cert).expect("CA file");
    let (stranger, _) = self_signed(&["127.0.0.1"]);
    let wrong_ca = dir.path().join("wrong.pem");
    std::fs::write(&wrong_ca, &stranger).expect("CA file");
    cluster.enable_tls(&cert, &key, true);
    let ca = ca.display().to_string();
    let wrong_ca = wrong_ca.display().to_string();
    // the server refuses plain connections: TLS is really spoken by every mode that opens
    assert!(open(&url, "sslmode=disable").is_err());
    for query in [
        String::from("sslmode=prefer"),
        "sslmode=require".into(),
        format!("sslmode=verify-ca&sslrootcert={ca}"),
        format!("sslmode=verify-full&sslrootcert={ca}"),
    ] {
        open(&url, &query).unwrap_or_else(|e| panic!("{query}: {e}"));
    }
    assert!(cluster.server_log().contains("SSL enabled"));
    // a certificate no trusted CA signed: refused by the checking modes only
    for query in [
        format!("sslmode=verify-full&sslrootcert={wrong_ca}"),
        format!("sslmode=verify-ca&sslrootcert={wrong_ca}"),
        format!("sslmode=require&sslrootcert={wrong_ca}"),
    ] {
        assert!(open(&url, &query).is_err(), "{query} opened");
    }
    let e = PostgresStore::open(&format!(
        "{url}?sslmode=verify-full&sslrootcert=/nowhere.pem"
    ))
    .unwrap_err();
    assert!(matches!(e, StoreError::Config(_)), "{e}");
    // the real server on it: it stores, restarts and serves again over verify-full
    let store = format!("{url}?sslmode=verify-full&sslrootcert={ca}");
    let mut app = AppOptions::default().arg("--store", &store).start();
    app.create_env("e", &quick_spec(2, 10));
    app.restart();
    assert_eq!(app.get_env("e").json()["samples"], json!(10));
    drop(app);
    // a certificate for another name: verify-full refuses it, verify-ca takes it
    let (other, other_key) = self_signed(&["db.example"]);
    std::fs::write(&ca, &other).expect("CA file");
    cluster.enable_tls(&other, &other_key, true);
    assert!(open(&url, &format!("sslmode=verify-full&sslrootcert={ca}")).is_err());
    open(&url, &format!("sslmode=verify-ca&sslrootcert={ca}")).expect("verify-ca");
}

#[test]
fn prefer_falls_back_to_plain_and_require_does_not() {
    let Some(cluster) = Cluster::start("prefer_falls_back_to_plain_and_require_does_not") else {
        return;
    };
    let url = cluster.database("plain");
    open(&url, "sslmode=prefer").expect("prefer without TLS on the server");
    open(&url, "sslmode=disable").expect("disable");
    let e = open(&url, "sslmode=require").unwrap_err();
    assert!(!e.is_empty());
}
