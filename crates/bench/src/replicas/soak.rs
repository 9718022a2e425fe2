//! The soak of `clearance-bench replicas --soak-seconds S`: single-sample uploads stream to
//! random replicas of three while one replica after another is killed with SIGKILL and started
//! again, and the database is restarted once (`--restart-db`, a shell command) half way. At the
//! end every replica must serve the same version, every acknowledged upload must be in it (each
//! upload adds one sample and one version: the final sample count and version must account for
//! every acknowledged one, with distinct acknowledged versions), and no replica process may
//! have served a version lower than one it served before.

use super::{agent, replica, served_version, Replica};
use crate::BenchError;
use rand::{RngExt, SeedableRng};
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// What the soak found.
#[derive(Debug, Default)]
pub struct SoakReport {
    /// Uploads acknowledged (200).
    pub acknowledged: usize,
    /// Uploads refused or cut off (503, a killed replica): not acknowledged.
    pub refused: usize,
    /// Replicas killed and started again.
    pub kills: usize,
    /// Acknowledged uploads missing from the final state.
    pub lost: usize,
    /// Times a replica process served a lower version than it had served.
    pub regressions: usize,
    /// The final version and sample count, served by every replica.
    pub final_version: u64,
    /// Samples in the final state.
    pub final_samples: u64,
}

const NAME: &str = "soak";

fn spec() -> serde_json::Value {
    serde_json::json!({
        "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2},
                            {"length": 1.0, "width": 0.2}]},
        "obstacles": [{"polygon": [[2.1, -0.4], [2.9, -0.4], [2.9, 0.4], [2.1, 0.4]]}],
        "oracle": {"kind": "simulated", "noise_std": 0.05, "seed": 1},
        "model": {"kernel": "fk", "max_samples": 20000,
                  "hyperparameters": {"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.05, "mean": 1.0}},
        "training": {"samples": 50, "seed": 7}
    })
}

fn state(agent: &ureq::Agent, url: &str) -> Result<serde_json::Value, BenchError> {
    let mut r = agent.get(format!("{url}/v1/environments/{NAME}")).call()?;
    Ok(serde_json::from_str(&r.body_mut().read_to_string()?)?)
}

/// Runs the soak for `seconds` on `store_flags` replicas.
pub fn run(
    store_flags: &[&str],
    seconds: f64,
    restart_db: Option<&str>,
) -> Result<SoakReport, BenchError> {
    let replicas: Vec<Mutex<Replica>> = (0..3)
        .map(|_| replica(store_flags).map(Mutex::new))
        .collect::<Result<_, _>>()?;
    let urls: Vec<Mutex<String>> = replicas
        .iter()
        .map(|r| Mutex::new(r.lock().map(|r| r.url.clone()).unwrap_or_default()))
        .collect();
    let a = agent();
    let _ = a
        .delete(format!(
            "{}/v1/environments/{NAME}",
            urls[0].lock().unwrap()
        ))
        .call();
    let mut created = a
        .put(format!(
            "{}/v1/environments/{NAME}",
            urls[0].lock().unwrap()
        ))
        .header("content-type", "application/json")
        .send(serde_json::to_vec(&spec())?)?;
    let created: serde_json::Value = serde_json::from_str(&created.body_mut().read_to_string()?)?;
    let (v0, n0) = (
        created["model_version"]
            .as_u64()
            .ok_or_else(|| format!("creating the soak's environment: {created}"))?,
        created["samples"].as_u64().ok_or("no samples")?,
    );
    let duration = Duration::from_secs_f64(seconds);
    let started = Instant::now();
    let done = AtomicBool::new(false);
    let acked = Mutex::new(Vec::<u64>::new());
    let refused = Mutex::new(0usize);
    let regressions = Mutex::new(0usize);
    let kills = Mutex::new(0usize);
    std::thread::scope(|s| -> Result<(), BenchError> {
        // the writer
        s.spawn(|| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let agent = agent();
            while started.elapsed() < duration {
                let i = rng.random_range(0..3usize);
                let url = urls[i].lock().unwrap().clone();
                let q: Vec<f64> = (0..3).map(|_| rng.random_range(-3.0..3.0)).collect();
                let body = serde_json::json!({"configurations": [q], "distances": [1.0]});
                let outcome = agent
                    .post(format!("{url}/v1/environments/{NAME}/samples"))
                    .header("content-type", "application/json")
                    .send(serde_json::to_vec(&body).unwrap_or_default());
                match outcome {
                    Ok(mut r) if r.status() == 200 => {
                        let text = r.body_mut().read_to_string().unwrap_or_default();
                        let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
                        if let Some(version) = v["model_version"].as_u64() {
                            acked.lock().unwrap().push(version);
                        }
                    }
                    Ok(_) | Err(_) => *refused.lock().unwrap() += 1,
                }
            }
            done.store(true, Ordering::Release);
        });
        // a watcher per replica slot: the version a process serves never goes down
        for (i, url) in urls.iter().enumerate() {
            let (done, regressions) = (&done, &regressions);
            s.spawn(move || {
                let agent = agent();
                let (mut seen_url, mut seen) = (String::new(), 0u64);
                while !done.load(Ordering::Acquire) {
                    let current = url.lock().unwrap().clone();
                    if current != seen_url {
                        (seen_url, seen) = (current.clone(), 0);
                    }
                    let path = format!("{current}/v1/environments/{NAME}");
                    if let Ok(v) = served_version(&agent, &path) {
                        if v > 0 && v < seen {
                            *regressions.lock().unwrap() += 1;
                            eprintln!("replica {i}: version {v} after {seen}");
                        }
                        seen = seen.max(v);
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            });
        }
        // the chaos: a replica killed and started again every 3 s, the database restarted once
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut restarted_db = restart_db.is_none();
        while !done.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_secs(3));
            if done.load(Ordering::Acquire) {
                break;
            }
            if !restarted_db && started.elapsed() > duration / 2 {
                let command = restart_db.unwrap_or("true");
                eprintln!("soak: restarting the database");
                std::process::Command::new("sh")
                    .arg("-c")
                    .arg(command)
                    .status()?;
                restarted_db = true;
                continue;
            }
            let i = rng.random_range(0..3usize);
            let mut slot = replicas[i].lock().unwrap();
            let _ = slot.child.kill();
            let _ = slot.child.wait();
            *slot = replica(store_flags)?;
            *urls[i].lock().unwrap() = slot.url.clone();
            *kills.lock().unwrap() += 1;
        }
        Ok(())
    })?;
    // every replica converges on the stored state
    let deadline = Instant::now() + Duration::from_secs(60);
    let final_state = loop {
        let states: Vec<serde_json::Value> = urls
            .iter()
            .map(|u| state(&a, &u.lock().unwrap()))
            .collect::<Result<_, _>>()?;
        let versions: BTreeSet<u64> = states
            .iter()
            .filter_map(|s| s["model_version"].as_u64())
            .collect();
        if versions.len() == 1 && states.len() == 3 {
            break states[0].clone();
        }
        if Instant::now() > deadline {
            return Err(format!("replicas did not converge: {versions:?}").into());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let final_version = final_state["model_version"].as_u64().ok_or("no version")?;
    let final_samples = final_state["samples"].as_u64().ok_or("no samples")?;
    let acked = acked.into_inner().unwrap_or_default();
    let distinct: BTreeSet<u64> = acked.iter().copied().collect();
    // every committed upload added one version and one sample; the acknowledged ones are a
    // subset of the committed ones (distinct versions, none beyond the final one)
    let committed = final_version - v0;
    let mut lost = acked.len() - distinct.len();
    lost += distinct.iter().filter(|&&v| v > final_version).count();
    if final_samples - n0 != committed {
        lost += 1;
        eprintln!("soak: {final_samples} samples at version {final_version} (from {n0} at {v0})");
    }
    lost += acked.len().saturating_sub(committed as usize);
    Ok(SoakReport {
        acknowledged: acked.len(),
        refused: refused.into_inner().unwrap_or_default(),
        kills: kills.into_inner().unwrap_or_default(),
        lost,
        regressions: regressions.into_inner().unwrap_or_default(),
        final_version,
        final_samples,
    })
}
