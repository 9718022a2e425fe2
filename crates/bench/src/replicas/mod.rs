//! Replicas on one PostgreSQL database (`clearance-bench replicas --store URL`):
//! - propagation: single-sample uploads, each to one replica chosen at random; for each, the
//!   time from its acknowledgement until the other replica serves that version (its
//!   `GET /v1/environments/{name}` polled on a keep-alive connection), as a distribution;
//! - query throughput per replica, measured first: the speed section's query (paper
//!   environment, N = 500 uploaded at once, batches of 1000 over two connections) against a
//!   replica on PostgreSQL and against one on the embedded SQLite store, the same model on
//!   both, interleaved in rounds; the best round of each counts.
//!
//! The replicas are this executable's hidden `serve`, started on free 127.0.0.1 ports and
//! killed at the end. The database must be empty of an environment named `bench-speed`.

mod soak;

use super::http::{HttpBench, Wire};
use super::BenchError;
use rand::{RngExt, SeedableRng};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Flags of `clearance-bench replicas`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplicasArgs {
    /// The PostgreSQL database the replicas share (`postgres://USER@HOST:PORT/DB`).
    #[arg(long)]
    pub store: String,
    /// Uploads whose propagation is timed.
    #[arg(long, default_value_t = 300)]
    pub uploads: usize,
    /// Rounds of the throughput comparison (each measures both stores).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Seconds of each throughput measurement.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// Seconds of the soak (uploads to random replicas of three while replicas are killed and
    /// started again); 0 skips it.
    #[arg(long, default_value_t = 0.0)]
    pub soak_seconds: f64,
    /// A shell command that restarts the database, run once half way through the soak.
    #[arg(long)]
    pub restart_db: Option<String>,
}

/// A `clearance serve` child, killed on drop.
struct Replica {
    child: Child,
    url: String,
    data: std::path::PathBuf,
}

impl Drop for Replica {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.data);
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(60)))
        .http_status_as_error(false)
        .build()
        .into()
}

/// Starts this executable's `serve` with `extra` flags on a free port; waits for `/readyz`.
fn replica(extra: &[&str]) -> Result<Replica, BenchError> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let data = std::env::temp_dir().join(format!(
        "clearance-bench-replica-{}-{port}",
        std::process::id()
    ));
    let child = Command::new(std::env::current_exe()?)
        .args(["serve", "--listen", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(&data)
        .args(extra)
        .env_remove("CLEARANCE_API_TOKEN")
        .env_remove("CLEARANCE_STORE")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let mut r = Replica {
        child,
        url: format!("http://127.0.0.1:{port}"),
        data,
    };
    let a = agent();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(status) = r.child.try_wait()? {
            return Err(format!("`clearance serve` exited with {status}").into());
        }
        if let Ok(resp) = a.get(format!("{}/readyz", r.url)).call() {
            if resp.status() == 200 {
                return Ok(r);
            }
        }
        if Instant::now() > deadline {
            return Err("a replica was not ready within 60 s".into());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The model version `url` serves for the environment.
fn served_version(agent: &ureq::Agent, url: &str) -> Result<u64, BenchError> {
    let mut r = agent.get(url).call()?;
    if r.status() != 200 {
        return Ok(0);
    }
    let v: serde_json::Value = serde_json::from_str(&r.body_mut().read_to_string()?)?;
    Ok(v["model_version"].as_u64().unwrap_or(0))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Runs the measurements and prints their tables (markdown).
pub fn run(args: ReplicasArgs) -> Result<(), BenchError> {
    let store_flags = [
        "--store",
        args.store.as_str(),
        "--reconcile-interval-ms",
        "5000",
    ];
    measure(&args, &store_flags)?;
    if args.soak_seconds > 0.0 {
        let r = soak::run(&store_flags, args.soak_seconds, args.restart_db.as_deref())?;
        println!(
            "\n### Soak: {:.0} s of uploads to random replicas of three, a replica SIGKILLed and \
             started again every 3 s, the database restarted {}\n",
            args.soak_seconds,
            if args.restart_db.is_some() {
                "once"
            } else {
                "never"
            }
        );
        println!("| acknowledged | not acknowledged | kills | lost | version regressions | final version / samples |");
        println!("|---|---|---|---|---|---|");
        println!(
            "| {} | {} | {} | {} | {} | {} / {} |",
            r.acknowledged,
            r.refused,
            r.kills,
            r.lost,
            r.regressions,
            r.final_version,
            r.final_samples
        );
        if r.lost > 0 || r.regressions > 0 {
            return Err("the soak lost acknowledged uploads or saw a version regression".into());
        }
    }
    Ok(())
}

/// Throughput against the embedded store, then propagation.
fn measure(args: &ReplicasArgs, store_flags: &[&str]) -> Result<(), BenchError> {
    let replicas = [replica(store_flags)?, replica(store_flags)?];
    let embedded = replica(&[])?;
    let hyper = super::workload::reference_hyperparameters()?;
    let (scene, qs, ys) = super::workload::paper_samples(500, 21)?;
    let test = clearance_core::sampling::uniform_configurations(
        scene.arm().expect("a planar scene"),
        1000,
        22,
    );
    // the environment, created through the first replica, served by the second
    let pg = HttpBench::new(Some(&replicas[0].url), hyper, &qs, &ys, &test)?;
    let sqlite = HttpBench::new(Some(&embedded.url), hyper, &qs, &ys, &test)?;
    // throughput of the same query (the same model on both, before the uploads below), embedded store against shared store, interleaved
    let duration = Duration::from_secs_f64(args.seconds);
    let (mut best_sqlite, mut best_pg) = (0.0f64, 0.0f64);
    println!(
        "### Query throughput per replica (batch 1000, 2 connections, {duration:?} per cell)\n"
    );
    println!("| round | SQLite store (configurations/s) | PostgreSQL store (configurations/s) |");
    println!("|---|---|---|");
    for round in 0..args.rounds {
        let s = sqlite.rate(2, duration, Wire::Json)?;
        let p = pg.rate(2, duration, Wire::Json)?;
        best_sqlite = best_sqlite.max(s);
        best_pg = best_pg.max(p);
        println!("| {} | {s:.0} | {p:.0} |", round + 1);
    }
    println!(
        "| best | {best_sqlite:.0} | {best_pg:.0} (ratio {:.3}) |",
        best_pg / best_sqlite
    );
    let a = agent();
    let paths: Vec<String> = replicas
        .iter()
        .map(|r| format!("{}/v1/environments/bench-speed", r.url))
        .collect();
    let wait_for = |i: usize, version: u64| -> Result<Instant, BenchError> {
        let deadline = Instant::now() + Duration::from_secs(30);
        while served_version(&a, &paths[i])? < version {
            if Instant::now() > deadline {
                return Err(format!("replica {i} did not reach version {version}").into());
            }
        }
        Ok(Instant::now())
    };
    let start_version = served_version(&a, &paths[0])?;
    wait_for(1, start_version)?;
    // propagation of single-sample uploads sent to random replicas
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let more = clearance_core::sampling::uniform_configurations(
        scene.arm().expect("a planar scene"),
        args.uploads,
        31,
    );
    let mut latencies = Vec::with_capacity(args.uploads);
    let mut acknowledged = Vec::with_capacity(args.uploads);
    for q in &more {
        let writer = rng.random_range(0..2usize);
        let body = serde_json::json!({"configurations": [q], "distances": [1.0], "refit": false});
        let mut r = a
            .post(format!("{}/samples", paths[writer]))
            .header("content-type", "application/json")
            .send(serde_json::to_vec(&body)?)?;
        let acked = Instant::now();
        let state: serde_json::Value = serde_json::from_str(&r.body_mut().read_to_string()?)?;
        let version = state["model_version"]
            .as_u64()
            .ok_or_else(|| format!("upload answered {}: {state}", r.status()))?;
        let seen = wait_for(1 - writer, version)?;
        latencies.push(seen.duration_since(acked).as_secs_f64() * 1e3);
        acknowledged.push(version);
    }
    let regressions = acknowledged.windows(2).filter(|w| w[1] <= w[0]).count();
    let mut sorted = latencies.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "### Propagation: upload acknowledged by one replica -> served by the other ({} uploads \
         of 1 sample to random replicas, N = 500..{})\n",
        args.uploads,
        500 + args.uploads
    );
    println!("| p50 | p90 | p99 | max | version regressions |");
    println!("|---|---|---|---|---|");
    println!(
        "| {:.2} ms | {:.2} ms | {:.2} ms | {:.2} ms | {regressions} |\n",
        percentile(&sorted, 50.0),
        percentile(&sorted, 90.0),
        percentile(&sorted, 99.0),
        sorted.last().copied().unwrap_or(0.0),
    );
    Ok(())
}
