//! Query throughput over HTTP for the speed section: the same model as in-process (paper
//! environment, given hyperparameters, the same 500 samples uploaded), queried with batches of
//! 1000 over two keep-alive connections on 127.0.0.1, as JSON or as MessagePack (`Wire`).
//!
//! Without a `--server` URL, the `clearance serve` of this very executable is started as a
//! child process on a free port of 127.0.0.1 with a temporary data directory, and stopped
//! afterwards.

use super::BenchError;
use clearance_api::binary::{Binary, MSGPACK};
use clearance_api::query::{QueryAnswer, QueryRequest};
use clearance_core::gp::Hyperparameters;
use clearance_core::scenario::paper_scene;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Name of the environment the measurement creates.
const ENVIRONMENT: &str = "bench-speed";

/// A `clearance serve` child process, killed on drop.
pub struct ServerProcess {
    child: Child,
    data: std::path::PathBuf,
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.data);
    }
}

/// Starts this executable's hidden `serve` on a free port of 127.0.0.1 with a temporary data
/// directory; the process is killed (and the directory removed) when the handle drops.
pub fn start_server() -> Result<(ServerProcess, String), BenchError> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let data = std::env::temp_dir().join(format!("clearance-bench-{}-{port}", std::process::id()));
    std::fs::create_dir_all(&data)?;
    let child = Command::new(std::env::current_exe()?)
        .args(["serve", "--listen", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(&data)
        .env_remove("CLEARANCE_API_TOKEN")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let mut server = ServerProcess { child, data };
    let url = format!("http://127.0.0.1:{port}");
    let agent = new_agent();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(status) = server.child.try_wait()? {
            return Err(format!("`clearance serve` exited with {status}").into());
        }
        if agent.get(format!("{url}/healthz")).call().is_ok() {
            return Ok((server, url));
        }
        if Instant::now() > deadline {
            return Err("`clearance serve` did not answer /healthz within 20 s".into());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn new_agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(120)))
        .build()
        .into()
}

/// A service with the measurement's environment, ready to be queried.
pub struct HttpBench {
    _process: Option<ServerProcess>,
    environment: String,
    query: String,
    body: Vec<u8>,
    msgpack_body: Vec<u8>,
    batch: usize,
}

impl HttpBench {
    /// Connects to `server` (or starts one) and creates the environment: the paper's
    /// environment 0 with `hyper` and the samples `qs`/`ys` uploaded; `test` is the query batch.
    pub fn new(
        server: Option<&str>,
        hyper: Hyperparameters,
        qs: &[Vec<f64>],
        ys: &[f64],
        test: &[Vec<f64>],
    ) -> Result<Self, BenchError> {
        let (process, url) = match server {
            Some(u) => (None, u.trim_end_matches('/').to_string()),
            None => {
                let (p, u) = start_server()?;
                (Some(p), u)
            }
        };
        let scene = paper_scene(0, 7)?;
        let links: Vec<serde_json::Value> = scene
            .arm()
            .expect("a planar scene")
            .links()
            .iter()
            .map(|l| serde_json::json!({"length": l.length, "width": l.width}))
            .collect();
        let spec = serde_json::json!({
            "robot": {"links": links},
            "obstacles": [{"polygon": scene.as_planar().expect("a planar scene").obstacles()[0].vertices()}],
            "oracle": {"kind": "simulated", "noise_std": super::workload::NOISE, "seed": 1},
            "model": {"kernel": "fk", "hyperparameters": hyper, "max_samples": 10000},
            "training": {"samples": 0, "seed": 1}
        });
        let agent = new_agent();
        let environment = format!("{url}/v1/environments/{ENVIRONMENT}");
        agent
            .put(&environment)
            .header("content-type", "application/json")
            .send(serde_json::to_vec(&spec)?)?;
        let samples = serde_json::json!({"configurations": qs, "distances": ys, "refit": false});
        agent
            .post(format!("{environment}/samples"))
            .header("content-type", "application/json")
            .send(serde_json::to_vec(&samples)?)?;
        let body =
            serde_json::to_vec(&serde_json::json!({"configurations": test, "mode": "model"}))?;
        let query = format!("{environment}/query");
        // check once that the answer has one distance per configuration
        let answer: serde_json::Value = serde_json::from_str(
            &agent
                .post(&query)
                .header("content-type", "application/json")
                .send(&body[..])?
                .body_mut()
                .read_to_string()?,
        )?;
        let answered = answer["distance"].as_array().map_or(0, |a| a.len());
        if answered != test.len() {
            return Err(
                format!("the server answered {answered} of {} distances", test.len()).into(),
            );
        }
        let msgpack_body = QueryRequest::new(test.to_vec())
            .to_msgpack()
            .map_err(|e| format!("msgpack request: {e}"))?;
        // and that the msgpack answer decodes to as many
        let bytes = agent
            .post(&query)
            .header("content-type", MSGPACK)
            .header("accept", MSGPACK)
            .send(&msgpack_body[..])?
            .body_mut()
            .read_to_vec()?;
        let decoded =
            QueryAnswer::from_msgpack(&bytes).map_err(|e| format!("msgpack answer: {e}"))?;
        if decoded.distance.len() != test.len() {
            return Err("the msgpack answer has the wrong length".into());
        }
        Ok(Self {
            _process: process,
            environment,
            query,
            body,
            msgpack_body,
            batch: test.len(),
        })
    }

    /// Configurations per second over `connections` keep-alive connections for `duration`,
    /// requests and answers encoded as `wire`, each answer read whole and decoded.
    pub fn rate(
        &self,
        connections: usize,
        duration: Duration,
        wire: Wire,
    ) -> Result<f64, BenchError> {
        let (body, media) = match wire {
            Wire::Json => (&self.body, "application/json"),
            Wire::Msgpack => (&self.msgpack_body, MSGPACK),
        };
        let done = AtomicUsize::new(0);
        let failed = AtomicBool::new(false);
        let started = Instant::now();
        std::thread::scope(|s| {
            for _ in 0..connections.max(1) {
                s.spawn(|| {
                    let agent = new_agent();
                    while started.elapsed() < duration {
                        let ok = agent
                            .post(&self.query)
                            .header("content-type", media)
                            .header("accept", media)
                            .send(&body[..])
                            .and_then(|mut r| r.body_mut().read_to_vec())
                            .is_ok_and(|bytes| match wire {
                                Wire::Json => serde_json::from_slice::<QueryAnswer>(&bytes).is_ok(),
                                Wire::Msgpack => QueryAnswer::from_msgpack(&bytes).is_ok(),
                            });
                        if !ok {
                            failed.store(true, Ordering::Relaxed);
                            return;
                        }
                        done.fetch_add(1, Ordering::Relaxed);
                    }
                });
            }
        });
        let elapsed = started.elapsed().as_secs_f64();
        if failed.load(Ordering::Relaxed) {
            return Err("a query failed during the measurement".into());
        }
        Ok(done.load(Ordering::Relaxed) as f64 * self.batch as f64 / elapsed)
    }
}

/// How the measured queries travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// `application/json` both ways.
    Json,
    /// `application/msgpack` both ways (float64 tensors as bin).
    Msgpack,
}

impl Drop for HttpBench {
    fn drop(&mut self) {
        let _ = new_agent().delete(&self.environment).call();
    }
}
