//! The http oracle against a stub sensor: a tiny HTTP/1.1 responder on 127.0.0.1:0 that
//! answers `{"distances": [...]}` with the small scene's noise-free distance, or misbehaves
//! on demand (sleeps past the timeout, answers 500, garbage, the wrong count).

use crate::support::*;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the stub does with the next requests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Behaviour {
    /// Answers the scene's distances.
    Honest,
    /// Sleeps this long, then answers honestly.
    Slow(Duration),
    /// Answers HTTP 500.
    Fails,
    /// Answers 200 with a body that is not the expected JSON.
    Garbage,
    /// Answers one distance too few.
    WrongCount,
    /// Answers a distance that is not finite (a JSON string).
    NotANumber,
}

#[derive(Debug, Default)]
struct Log {
    requests: usize,
    configurations: usize,
    batches: Vec<Vec<Vec<f64>>>,
}

/// A stub sensor for the `dof`-link small scene.
pub struct StubSensor {
    addr: SocketAddr,
    behaviour: Arc<Mutex<Behaviour>>,
    log: Arc<Mutex<Log>>,
    stop: Arc<AtomicBool>,
    connections: Arc<Mutex<Vec<TcpStream>>>,
}

impl StubSensor {
    /// Starts the stub on an ephemeral port.
    pub fn start(dof: usize) -> StubSensor {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind stub sensor");
        let addr = listener.local_addr().expect("stub addr");
        let behaviour = Arc::new(Mutex::new(Behaviour::Honest));
        let log = Arc::new(Mutex::new(Log::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let connections = Arc::new(Mutex::new(Vec::new()));
        let (b, l, s, conns) = (
            behaviour.clone(),
            log.clone(),
            stop.clone(),
            connections.clone(),
        );
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                if s.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                if let Ok(clone) = stream.try_clone() {
                    conns.lock().unwrap_or_else(|p| p.into_inner()).push(clone);
                }
                let (b, l) = (b.clone(), l.clone());
                std::thread::spawn(move || {
                    let _ = serve_connection(stream, dof, &b, &l);
                });
            }
        });
        StubSensor {
            addr,
            behaviour,
            log,
            stop,
            connections,
        }
    }

    /// The URL to give the service.
    pub fn url(&self) -> String {
        format!("http://{}/distances", self.addr)
    }

    /// Changes what the stub does.
    pub fn set(&self, behaviour: Behaviour) {
        *self.behaviour.lock().unwrap_or_else(|p| p.into_inner()) = behaviour;
    }

    /// (requests, configurations) received so far.
    pub fn counts(&self) -> (usize, usize) {
        let l = self.log.lock().unwrap_or_else(|p| p.into_inner());
        (l.requests, l.configurations)
    }

    /// The configurations of the most recent request.
    pub fn last_batch(&self) -> Vec<Vec<f64>> {
        let l = self.log.lock().unwrap_or_else(|p| p.into_inner());
        l.batches.last().cloned().unwrap_or_default()
    }

    /// Stops the sensor: open (keep-alive) connections are closed and the port then refuses
    /// new ones.
    pub fn shutdown(self) {
        self.stop.store(true, Ordering::SeqCst);
        // wake the accept loop so it sees the flag and drops the listener
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_secs(1));
        for c in self
            .connections
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .drain(..)
        {
            let _ = c.shutdown(std::net::Shutdown::Both);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn serve_connection(
    stream: TcpStream,
    dof: usize,
    behaviour: &Mutex<Behaviour>,
    log: &Mutex<Log>,
) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut writer = stream;
    loop {
        // request line and headers
        let mut line = String::new();
        if reader.read_line(&mut line)? == 0 {
            return Ok(());
        }
        let mut content_length = None;
        let mut chunked = false;
        loop {
            let mut h = String::new();
            reader.read_line(&mut h)?;
            let h = h.trim_end();
            if h.is_empty() {
                break;
            }
            if let Some((k, v)) = h.split_once(':') {
                let (k, v) = (k.trim().to_ascii_lowercase(), v.trim());
                if k == "content-length" {
                    content_length = v.parse::<usize>().ok();
                } else if k == "transfer-encoding" && v.eq_ignore_ascii_case("chunked") {
                    chunked = true;
                }
            }
        }
        let body = if chunked {
            read_chunked(&mut reader)?
        } else {
            let mut body = vec![0; content_length.unwrap_or(0)];
            reader.read_exact(&mut body)?;
            body
        };
        let configurations: Vec<Vec<f64>> = serde_json::from_slice::<Value>(&body)
            .ok()
            .and_then(|v| serde_json::from_value(v["configurations"].clone()).ok())
            .unwrap_or_default();
        {
            let mut l = log.lock().unwrap_or_else(|p| p.into_inner());
            l.requests += 1;
            l.configurations += configurations.len();
            l.batches.push(configurations.clone());
        }
        let now = *behaviour.lock().unwrap_or_else(|p| p.into_inner());
        let distances: Vec<f64> = configurations
            .iter()
            .map(|q| {
                if q.len() == dof {
                    small_scene_distance(dof, q)
                } else {
                    0.0
                }
            })
            .collect();
        let (status, body) = match now {
            Behaviour::Honest => ("200 OK", json!({"distances": distances}).to_string()),
            Behaviour::Slow(d) => {
                std::thread::sleep(d);
                ("200 OK", json!({"distances": distances}).to_string())
            }
            Behaviour::Fails => ("500 Internal Server Error", "{\"oops\": true}".to_string()),
            Behaviour::Garbage => ("200 OK", "<html>not a sensor</html>".to_string()),
            Behaviour::WrongCount => (
                "200 OK",
                json!({"distances": distances[..distances.len().saturating_sub(1)]}).to_string(),
            ),
            Behaviour::NotANumber => (
                "200 OK",
                json!({"distances": vec!["NaN"; distances.len()]}).to_string(),
            ),
        };
        let response = format!(
            "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
            body.len()
        );
        if writer.write_all(response.as_bytes()).is_err() {
            return Ok(());
        }
        writer.flush()?;
    }
}

fn read_chunked(reader: &mut impl BufRead) -> std::io::Result<Vec<u8>> {
    let mut body = vec![];
    loop {
        let mut size = String::new();
        reader.read_line(&mut size)?;
        let n = usize::from_str_radix(size.trim().split(';').next().unwrap_or("0"), 16)
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
        let mut chunk = vec![0; n + 2];
        reader.read_exact(&mut chunk)?;
        if n == 0 {
            return Ok(body);
        }
        body.extend_from_slice(&chunk[..n]);
    }
}

/// A `dof`-link small scene with the http oracle at `url`.
fn http_spec(dof: usize, url: &str, timeout_ms: u64, samples: usize) -> Value {
    let mut spec = quick_spec(dof, samples);
    spec["oracle"] = json!({"kind": "http", "url": url, "timeout_ms": timeout_ms});
    spec
}

/// A URL on which nothing listens.
/// A server that may call sensors on loopback (`--oracle-allow 127.0.0.1`).
fn sensor_app() -> TestApp {
    AppOptions::default()
        .arg("--oracle-allow", "127.0.0.1")
        .start()
}

fn dead_url() -> String {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = l.local_addr().expect("addr");
    drop(l);
    format!("http://{addr}/distances")
}

#[test]
fn training_and_oracle_mode_go_through_the_sensor() {
    let stub = StubSensor::start(2);
    let app = sensor_app();
    let state = app.create_env("remote", &http_spec(2, &stub.url(), 2000, 25));
    assert_eq!(state["samples"], json!(25));
    let (requests, configurations_seen) = stub.counts();
    assert!(requests >= 1, "training never called the sensor");
    assert!(
        configurations_seen >= 25,
        "sensor labelled {configurations_seen} < 25"
    );
    // the labels were the stub's: at the stub's own points the mean is close to them
    let qs = configurations(2, 6, 61);
    let (r0, _) = stub.counts();
    let answer = app.query_ok(
        "remote",
        &json!({"configurations": qs, "mode": "oracle", "oracle_samples": 3}),
    );
    let (r1, _) = stub.counts();
    assert_eq!(r1 - r0, 1, "one round trip for a batch");
    assert_eq!(
        stub.last_batch().len(),
        18,
        "3 readings of each of 6 configurations"
    );
    assert!(strings(&answer["source"]).iter().all(|s| s == "oracle"));
    for (q, d) in qs.iter().zip(floats(&answer["distance"])) {
        assert!(close(d, small_scene_distance(2, q), 1e-12), "{d} at {q:?}");
    }
    for s in floats(&answer["std"]) {
        assert!(s.is_finite() && s >= 0.0);
    }
    // the model learned from the stub's labels
    let model = app.query_ok("remote", &json!({"configurations": qs}));
    let err: f64 = floats(&model["distance"])
        .iter()
        .zip(&qs)
        .map(|(d, q)| (d - small_scene_distance(2, q)).abs())
        .sum::<f64>()
        / 6.0;
    assert!(err < 0.6, "model trained on the sensor is off by {err}");
}

#[test]
fn hybrid_calls_the_sensor_only_for_low_lower_bounds() {
    let stub = StubSensor::start(2);
    let app = sensor_app();
    app.create_env("remote", &http_spec(2, &stub.url(), 2000, 80));
    let qs = vec![vec![0.0, 0.0], vec![3.0, 0.2], vec![-2.8, -0.3]];
    let model = app.query_ok("remote", &json!({"configurations": qs}));
    let lb = floats(&model["lower_bound"]);
    let expected: Vec<&str> = lb
        .iter()
        .map(|l| if *l >= 0.0 { "model" } else { "oracle" })
        .collect();
    assert_eq!(
        expected[0], "oracle",
        "q = 0 penetrates: lower bound {}",
        lb[0]
    );
    let (r0, _) = stub.counts();
    let hybrid = app.query_ok("remote", &json!({"configurations": qs, "mode": "hybrid"}));
    let (r1, _) = stub.counts();
    assert_eq!(strings(&hybrid["source"]), expected);
    assert_eq!(r1 - r0, 1, "one sensor call for all fallbacks");
    let fallbacks = expected.iter().filter(|s| **s == "oracle").count();
    assert_eq!(
        stub.last_batch().len(),
        5 * fallbacks,
        "5 readings per fallback"
    );
    let d = floats(&hybrid["distance"]);
    assert!(close(d[0], small_scene_distance(2, &qs[0]), 1e-12));
    // all-model answers make no call
    let qs_far = vec![qs[1].clone()];
    if expected[1] == "model" {
        let (r0, _) = stub.counts();
        app.query_ok(
            "remote",
            &json!({"configurations": qs_far, "mode": "hybrid"}),
        );
        assert_eq!(stub.counts().0, r0, "a model answer called the sensor");
    }
}

/// The sensor failing in `behaviour` gives `status` for oracle and hybrid queries, the
/// service keeps serving, and an honest sensor works again afterwards.
fn failure_gives(behaviour: Behaviour, timeout_ms: u64, statuses: &[u16]) {
    let stub = StubSensor::start(2);
    let app = sensor_app();
    app.create_env("remote", &http_spec(2, &stub.url(), timeout_ms, 30));
    let before = app.get_env("remote").json();
    stub.set(behaviour);
    let q = json!({"configurations": [[0.0, 0.0]], "mode": "oracle"});
    app.query("remote", &q).expect_error(statuses);
    let q = json!({"configurations": [[0.0, 0.0]], "mode": "hybrid", "threshold": 1e6});
    app.query("remote", &q).expect_error(statuses);
    // still serving: health, model answers, state
    app.get("/healthz").expect(200);
    app.query_ok("remote", &json!({"configurations": [[0.0, 0.0]]}));
    assert_eq!(app.get_env("remote").json(), before);
    stub.set(Behaviour::Honest);
    app.query_ok(
        "remote",
        &json!({"configurations": [[0.0, 0.0]], "mode": "oracle"}),
    );
}

#[test]
fn a_slow_sensor_gives_504() {
    failure_gives(Behaviour::Slow(Duration::from_millis(1500)), 300, &[504]);
}

#[test]
fn a_failing_sensor_gives_502() {
    failure_gives(Behaviour::Fails, 2000, &[502]);
}

#[test]
fn a_garbage_answer_gives_502() {
    failure_gives(Behaviour::Garbage, 2000, &[502]);
    failure_gives(Behaviour::WrongCount, 2000, &[502]);
    failure_gives(Behaviour::NotANumber, 2000, &[502]);
}

#[test]
fn a_stopped_sensor_gives_502() {
    let stub = StubSensor::start(2);
    let app = sensor_app();
    app.create_env("remote", &http_spec(2, &stub.url(), 2000, 10));
    stub.shutdown();
    app.query(
        "remote",
        &json!({"configurations": [[0.0, 0.0]], "mode": "oracle"}),
    )
    .expect_error(&[502]);
    app.get("/healthz").expect(200);
    app.query_ok("remote", &json!({"configurations": [[0.0, 0.0]]}));
}

#[test]
fn training_against_a_dead_sensor_fails_and_stores_nothing() {
    let app = sensor_app();
    app.put_env("remote", &http_spec(2, &dead_url(), 1000, 10))
        .expect_error(&[502, 504]);
    app.get_env("remote").expect_error(&[404]);
    // with no training samples the sensor is not needed to create it
    app.create_env("lazy", &http_spec(2, &dead_url(), 1000, 0));
}

#[test]
fn exact_mode_with_an_http_oracle_is_a_client_error() {
    let stub = StubSensor::start(2);
    let app = sensor_app();
    app.create_env("remote", &http_spec(2, &stub.url(), 2000, 0));
    let (r0, _) = stub.counts();
    app.query(
        "remote",
        &json!({"configurations": [[0.0, 0.0]], "mode": "exact"}),
    )
    .expect_error(&[400, 409, 422]);
    assert_eq!(stub.counts().0, r0, "exact mode must not call the sensor");
}

#[test]
fn bad_http_oracle_specs_are_refused() {
    let app = sensor_app();
    for oracle in [
        json!({"kind": "http"}),
        json!({"kind": "http", "url": 5, "timeout_ms": 100}),
        json!({"kind": "http", "url": "http://127.0.0.1:1/", "timeout_ms": -1}),
        json!({"kind": "http", "url": "http://127.0.0.1:1/", "timeout_ms": 100, "seed": 3}),
    ] {
        let mut spec = quick_spec(2, 0);
        spec["oracle"] = oracle.clone();
        app.put_env("bad", &spec).expect_error(&[400, 422]);
    }
    app.get_env("bad").expect_error(&[404]);
}

#[test]
fn sensors_off_the_allowlist_are_refused_and_never_called() {
    let stub = StubSensor::start(2);
    // the default allows no remote sensor at all
    let closed = TestApp::start();
    let r = closed.put_env("remote", &http_spec(2, &stub.url(), 2000, 3));
    let message = r.expect_error_message(&[422]);
    assert!(message.contains("--oracle-allow"), "{message}");
    closed.get_env("remote").expect_error(&[404]);
    // a list that names another host or port
    let other = AppOptions::default()
        .arg("--oracle-allow", "10.1.2.3,127.0.0.1:1")
        .start();
    other
        .put_env("remote", &http_spec(2, &stub.url(), 2000, 3))
        .expect_error(&[422]);
    assert_eq!(stub.counts().0, 0, "a refused sensor must not be called");
    // credentials in the URL are refused and never echoed
    let open = sensor_app();
    let with_secret = stub.url().replace("http://", "http://user:hunter2@");
    let message = open
        .put_env("remote", &http_spec(2, &with_secret, 2000, 0))
        .expect_error_message(&[422]);
    assert!(!message.contains("hunter2"), "{message}");
}

#[test]
fn sensor_errors_do_not_tell_closed_ports_from_open_ones() {
    let app = sensor_app();
    let dead = app
        .put_env("remote", &http_spec(2, &dead_url(), 1000, 3))
        .expect_error_message(&[502, 504]);
    assert!(
        !dead.contains("127.0.0.1") && !dead.contains("refused"),
        "{dead}"
    );
}

#[test]
fn redirects_from_the_sensor_are_not_followed() {
    let target = StubSensor::start(2);
    let redirector = TcpListener::bind("127.0.0.1:0").expect("bind");
    let location = target.url();
    let addr = redirector.local_addr().expect("addr");
    std::thread::spawn(move || {
        for stream in redirector.incoming().flatten() {
            let mut stream = stream;
            let mut buf = [0u8; 4096];
            let _ = stream.read(&mut buf);
            let answer = format!(
                "HTTP/1.1 307 Temporary Redirect\r\nLocation: {location}\r\n\
                 Content-Length: 0\r\nConnection: close\r\n\r\n"
            );
            let _ = stream.write_all(answer.as_bytes());
        }
    });
    let app = sensor_app();
    app.put_env("remote", &http_spec(2, &format!("http://{addr}/"), 1000, 3))
        .expect_error(&[502]);
    assert_eq!(target.counts().0, 0, "the redirect must not be followed");
}
