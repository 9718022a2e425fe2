//! A running `clearance serve` as a planning distance model and as a certifier: every batch
//! is one `POST /v1/environments/{name}/query` (batches larger than `max_batch`
//! configurations, which the planner does not make with its defaults, are split).
//!
//! - [`HttpDistanceModel`]: `distance` (or `lower_bound`) with `"gradient": true`; on the
//!   lower bound it uses the answer's `lower_bound_gradient` (API v1.1).
//! - [`HttpCertifier`]: the model's `lower_bound` (`mode: model`; `mode: exact` for the
//!   noise-free geometry) at the certificate's per-point confidence, and the sensor
//!   (`mode: oracle`, `oracle_samples` readings averaged; its `lower_bound` is the mean minus
//!   `z noise_std / sqrt(oracle_samples)`).
//!
//! Both send their requests through a [`QueryTransport`]: a [`Client`] (HTTP), or, inside the
//! service, its own registry (the page's plan route), so that one set of adapters gives the
//! same requests and the same plans either way.

use super::{Client, ClientError};
use crate::error::ErrorCode;
use crate::names::validate_name;
use crate::query::{QueryAnswer, QueryMode, QueryRequest};
use crate::state::EnvironmentState;
use clearance_core::planning::{Certifier, DistanceModel, PlanningError, SensorBound};
use clearance_core::robot::Arm;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// The most configurations one request carries (the service's default `--max-batch`).
pub const DEFAULT_MAX_BATCH: usize = 10_000;

/// Where the planning adapters' requests go: the answers of `GET /v1/environments/{name}`
/// and `POST /v1/environments/{name}/query`, with the service's errors as
/// [`ClientError::Api`] (status, code, message), whoever carries them.
pub trait QueryTransport: std::fmt::Debug + Send + Sync {
    /// The environment's state.
    fn environment(&self, name: &str) -> Result<EnvironmentState, ClientError>;
    /// One query's answer, one entry per configuration.
    fn query(&self, name: &str, request: &QueryRequest) -> Result<QueryAnswer, ClientError>;
    /// Where the answers come from (a base URL), for error messages.
    fn location(&self) -> &str;
}

impl QueryTransport for Client {
    fn environment(&self, name: &str) -> Result<EnvironmentState, ClientError> {
        Client::environment(self, name)
    }

    fn query(&self, name: &str, request: &QueryRequest) -> Result<QueryAnswer, ClientError> {
        Client::query(self, name, request)
    }

    fn location(&self) -> &str {
        self.base_url()
    }
}

/// One environment of a service, and a count of the queries sent to it.
#[derive(Debug, Clone)]
struct Endpoint {
    transport: Arc<dyn QueryTransport>,
    env: String,
    max_batch: usize,
    requests: Arc<AtomicUsize>,
    /// The model version every query is pinned to (`None`: the next answer's), shared by the
    /// clones of the model, so that one plan's queries see one model while uploads arrive.
    pinned: Arc<std::sync::Mutex<Option<u64>>>,
}

impl Endpoint {
    fn new(transport: Arc<dyn QueryTransport>, env: String) -> Result<Self, PlanningError> {
        validate_name(&env).map_err(|e| PlanningError::InvalidArgument(e.to_string()))?;
        Ok(Self {
            transport,
            env,
            max_batch: DEFAULT_MAX_BATCH,
            requests: Arc::new(AtomicUsize::new(0)),
            pinned: Arc::new(std::sync::Mutex::new(None)),
        })
    }

    fn pinned(&self) -> Option<u64> {
        *self.pinned.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn pin(&self, version: Option<u64>) {
        *self.pinned.lock().unwrap_or_else(|p| p.into_inner()) = version;
    }

    /// One request, pinned to the version of the answers before it: the first answer's
    /// version is kept, and when the service no longer holds it (409 `version_gone`, many
    /// uploads since) the request goes to the current version, which is kept from then on.
    fn query_pinned(&self, request: QueryRequest) -> Result<QueryAnswer, PlanningError> {
        self.requests.fetch_add(1, Ordering::Relaxed);
        let pinned = self.pinned();
        let answer = match self
            .transport
            .query(&self.env, &request.clone().model_version(pinned))
        {
            Err(e) if e.code() == Some(ErrorCode::VersionGone) && pinned.is_some() => {
                self.requests.fetch_add(1, Ordering::Relaxed);
                self.transport
                    .query(&self.env, &request.model_version(None))
            }
            other => other,
        }
        .map_err(PlanningError::model)?;
        self.pin(Some(answer.model_version));
        Ok(answer)
    }

    /// `request` over `configurations`, split into requests of at most `max_batch`, answers
    /// concatenated.
    fn query(
        &self,
        configurations: &[Vec<f64>],
        request: impl Fn(Vec<Vec<f64>>) -> QueryRequest,
    ) -> Result<QueryAnswer, PlanningError> {
        let mut out: Option<QueryAnswer> = None;
        for chunk in configurations.chunks(self.max_batch.max(1)) {
            let answer = self.query_pinned(request(chunk.to_vec()))?;
            match &mut out {
                None => out = Some(answer),
                Some(all) => {
                    all.distance.extend(answer.distance);
                    all.std.extend(answer.std);
                    all.lower_bound.extend(answer.lower_bound);
                    all.source.extend(answer.source);
                    if let (Some(a), Some(b)) = (&mut all.gradient, answer.gradient) {
                        a.extend(b);
                    }
                    match (&mut all.lower_bound_gradient, answer.lower_bound_gradient) {
                        (Some(a), Some(b)) => a.extend(b),
                        _ => all.lower_bound_gradient = None,
                    }
                }
            }
        }
        out.ok_or_else(|| PlanningError::InvalidArgument("an empty batch".into()))
    }

    fn bad_answer(&self, reason: String) -> PlanningError {
        PlanningError::model(ClientError::BadAnswer {
            url: format!(
                "{}/v1/environments/{}/query",
                self.transport.location(),
                self.env
            ),
            reason,
        })
    }
}

/// The arm (links and joint limits) of an environment's state.
pub fn arm_of(
    transport: &dyn QueryTransport,
    state: &EnvironmentState,
) -> Result<Arm, PlanningError> {
    let bad = |reason: String| {
        PlanningError::model(ClientError::BadAnswer {
            url: format!("{}/v1/environments/{}", transport.location(), state.name),
            reason,
        })
    };
    let robot = state.spec.get("robot").cloned().unwrap_or_default();
    let spec: crate::spec::RobotSpec =
        serde_json::from_value(robot).map_err(|e| bad(format!("the spec's robot: {e}")))?;
    spec.arm().map_err(|e| bad(format!("unusable robot: {e}")))
}

/// A distance model served over HTTP.
///
/// Its queries are pinned (`model_version`) to the version of its first answer, so that the
/// iterations of one plan see one model while uploads or learned readings arrive; when the
/// service no longer holds that version the queries move to the current one. Call
/// [`HttpDistanceModel::unpin`] between plans to start from the current version.
#[derive(Debug, Clone)]
pub struct HttpDistanceModel {
    endpoint: Endpoint,
    /// The query mode.
    pub mode: QueryMode,
    /// The one-sided confidence of the lower bound (`confidence` in the API).
    pub confidence: f64,
    /// The hybrid's threshold on the lower bound.
    pub threshold: f64,
    /// Readings averaged per oracle answer.
    pub oracle_samples: usize,
    /// Plan with `lower_bound` and its gradient `lower_bound_gradient` instead of `distance`
    /// and `gradient`.
    pub use_lower_bound: bool,
}

impl HttpDistanceModel {
    /// Environment `env` of the service `client` talks to, asking for `mode` answers with the
    /// API's defaults (confidence 0.95, threshold 0, 5 oracle samples).
    pub fn new(
        client: Client,
        env: impl Into<String>,
        mode: QueryMode,
    ) -> Result<Self, PlanningError> {
        Self::over(Arc::new(client), env, mode)
    }

    /// [`HttpDistanceModel::new`] over any transport.
    pub fn over(
        transport: Arc<dyn QueryTransport>,
        env: impl Into<String>,
        mode: QueryMode,
    ) -> Result<Self, PlanningError> {
        Ok(Self {
            endpoint: Endpoint::new(transport, env.into())?,
            mode,
            confidence: 0.95,
            threshold: 0.0,
            oracle_samples: 5,
            use_lower_bound: false,
        })
    }

    /// The environment's name.
    pub fn env(&self) -> &str {
        &self.endpoint.env
    }

    /// The model version the queries are pinned to (`None` before the first answer).
    pub fn pinned_version(&self) -> Option<u64> {
        self.endpoint.pinned()
    }

    /// Answers from the current version from the next query on (and pins that one).
    pub fn unpin(&self) {
        self.endpoint.pin(None);
    }

    /// The most configurations per request (default [`DEFAULT_MAX_BATCH`]).
    pub fn set_max_batch(&mut self, max_batch: usize) {
        self.endpoint.max_batch = max_batch.max(1);
    }

    /// Queries sent so far.
    pub fn requests(&self) -> usize {
        self.endpoint.requests.load(Ordering::Relaxed)
    }

    /// The environment's state, from `GET /v1/environments/{name}`.
    pub fn state(&self) -> Result<EnvironmentState, PlanningError> {
        self.endpoint
            .transport
            .environment(&self.endpoint.env)
            .map_err(PlanningError::model)
    }

    /// The environment's arm (links and joint limits), from `GET /v1/environments/{name}`.
    pub fn arm(&self) -> Result<Arm, PlanningError> {
        arm_of(&*self.endpoint.transport, &self.state()?)
    }

    fn request(&self, configurations: Vec<Vec<f64>>, gradient: bool) -> QueryRequest {
        QueryRequest::new(configurations)
            .mode(self.mode)
            .confidence(self.confidence)
            .threshold(self.threshold)
            .oracle_samples(self.oracle_samples)
            .gradient(gradient)
    }

    /// One query without gradients: the answer and the values planned on (taken out of it),
    /// checked finite.
    fn plain_answer(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<(QueryAnswer, Vec<f64>), PlanningError> {
        let mut answer = self
            .endpoint
            .query(configurations, |c| self.request(c, false))?;
        let values = self.values(&mut answer);
        finite(&self.endpoint, &values)?;
        Ok((answer, values))
    }

    fn values(&self, answer: &mut QueryAnswer) -> Vec<f64> {
        if self.use_lower_bound {
            std::mem::take(&mut answer.lower_bound)
        } else {
            std::mem::take(&mut answer.distance)
        }
    }
}

fn finite(endpoint: &Endpoint, values: &[f64]) -> Result<(), PlanningError> {
    if values.iter().any(|x| !x.is_finite()) {
        return Err(endpoint.bad_answer("the service answered a non-finite number".into()));
    }
    Ok(())
}

impl DistanceModel for HttpDistanceModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        if configurations.is_empty() {
            return Ok(vec![]);
        }
        Ok(self.plain_answer(configurations)?.1)
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        if configurations.is_empty() {
            return Ok(vec![]);
        }
        let mut answer = self
            .endpoint
            .query(configurations, |c| self.request(c, true))?;
        let gradients = if self.use_lower_bound {
            answer.lower_bound_gradient.take().ok_or_else(|| {
                self.endpoint.bad_answer(
                    "no lower_bound_gradient in the answer: planning on the lower bound needs a service \
                     with API v1.1"
                        .into(),
                )
            })?
        } else {
            answer.gradient.take().unwrap_or_default()
        };
        let dof = configurations[0].len();
        if gradients.len() != configurations.len() || gradients.iter().any(|g| g.len() != dof) {
            return Err(self
                .endpoint
                .bad_answer("the gradients do not match the configurations".into()));
        }
        let values = self.values(&mut answer);
        finite(&self.endpoint, &values)?;
        for g in &gradients {
            finite(&self.endpoint, g)?;
        }
        Ok(values.into_iter().zip(gradients).collect())
    }

    /// One request: `lower_bound` and `distance` when planning on the lower bound, else
    /// `distance` twice.
    fn distances_with_estimates(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, f64)>, PlanningError> {
        if configurations.is_empty() {
            return Ok(vec![]);
        }
        let (mut answer, values) = self.plain_answer(configurations)?;
        let estimates = if self.use_lower_bound {
            finite(&self.endpoint, &answer.distance)?;
            std::mem::take(&mut answer.distance)
        } else {
            values.clone()
        };
        Ok(values.into_iter().zip(estimates).collect())
    }
}

/// A service as the certifier of a path: its model's calibrated lower bound (or the exact
/// geometry) and its sensor.
#[derive(Debug, Clone)]
pub struct HttpCertifier {
    endpoint: Endpoint,
    bounds: Option<QueryMode>,
    sensor: bool,
    noise_known: bool,
    /// A field model's calibration residuals (`None` for a GP, whose bound exists at every
    /// confidence).
    calibration_residuals: Option<usize>,
    /// Readings averaged per sensor answer (`N_d`).
    pub oracle_samples: usize,
}

impl HttpCertifier {
    /// Certifies against `state`'s environment on the service `client` talks to. `mode` says
    /// what the planner trusts: `model` or `hybrid` (the model's lower bound, the sensor
    /// where it does not suffice), `oracle` (the sensor alone), `exact` (the noise-free
    /// geometry alone; simulated sensors only).
    pub fn new(
        client: Client,
        state: &EnvironmentState,
        mode: QueryMode,
        oracle_samples: usize,
    ) -> Result<Self, PlanningError> {
        Self::over(Arc::new(client), state, mode, oracle_samples)
    }

    /// [`HttpCertifier::new`] over any transport.
    pub fn over(
        transport: Arc<dyn QueryTransport>,
        state: &EnvironmentState,
        mode: QueryMode,
        oracle_samples: usize,
    ) -> Result<Self, PlanningError> {
        if oracle_samples == 0 || oracle_samples > crate::query::MAX_ORACLE_SAMPLES {
            return Err(PlanningError::InvalidArgument(format!(
                "oracle samples must lie in 1..={}, got {oracle_samples}",
                crate::query::MAX_ORACLE_SAMPLES
            )));
        }
        let (bounds, sensor) = match mode {
            QueryMode::Model | QueryMode::Hybrid => (Some(QueryMode::Model), true),
            QueryMode::Oracle => (None, true),
            QueryMode::Exact => (Some(QueryMode::Exact), false),
        };
        // a sensor without a declared noise gives readings but no bound
        let noise_known = state
            .spec
            .get("oracle")
            .and_then(|o| o.get("noise_std"))
            .is_some_and(serde_json::Value::is_number);
        Ok(Self {
            endpoint: Endpoint::new(transport, state.name.clone())?,
            bounds,
            sensor,
            noise_known,
            calibration_residuals: state.field.as_ref().map(|f| f.calibration_residuals),
            oracle_samples,
        })
    }

    /// Queries sent so far.
    pub fn requests(&self) -> usize {
        self.endpoint.requests.load(Ordering::Relaxed)
    }

    /// The most configurations per request (default [`DEFAULT_MAX_BATCH`]).
    pub fn set_max_batch(&mut self, max_batch: usize) {
        self.endpoint.max_batch = max_batch.max(1);
    }
}

impl Certifier for HttpCertifier {
    fn has_model_bounds(&self) -> bool {
        self.bounds.is_some()
    }

    fn model_bounds_are_exact(&self) -> bool {
        self.bounds == Some(QueryMode::Exact)
    }

    fn model_bounds(&self, qs: &[Vec<f64>], confidence: f64) -> Result<Vec<f64>, PlanningError> {
        // a field without enough calibration residuals for this confidence has no bound
        // there (the service would answer 422): every point goes to the sensor
        let calibrated = self.calibration_residuals.is_none_or(|n| {
            self.bounds == Some(QueryMode::Exact)
                || n >= clearance_core::field::residuals_needed(confidence)
        });
        let Some(mode) = self.bounds.filter(|_| calibrated) else {
            return Ok(vec![f64::NEG_INFINITY; qs.len()]);
        };
        if qs.is_empty() {
            return Ok(vec![]);
        }
        let answer = self.endpoint.query(qs, |c| {
            QueryRequest::new(c).mode(mode).confidence(confidence)
        })?;
        Ok(answer
            .lower_bound
            .into_iter()
            .map(|b| if b.is_nan() { f64::NEG_INFINITY } else { b })
            .collect())
    }

    fn has_sensor(&self) -> bool {
        self.sensor
    }

    fn sensor_readings(&self) -> usize {
        self.oracle_samples
    }

    fn sensor_bounds(
        &self,
        qs: &[Vec<f64>],
        confidence: f64,
        readings: usize,
    ) -> Result<Vec<SensorBound>, PlanningError> {
        if readings == 0 || readings > crate::query::MAX_ORACLE_SAMPLES {
            return Err(PlanningError::InvalidArgument(format!(
                "a sensor answer takes 1 to {} readings, {readings} were asked",
                crate::query::MAX_ORACLE_SAMPLES
            )));
        }
        if qs.is_empty() {
            return Ok(vec![]);
        }
        let answer = self.endpoint.query(qs, |c| {
            QueryRequest::new(c)
                .mode(QueryMode::Oracle)
                .confidence(confidence)
                .oracle_samples(readings)
        })?;
        finite(&self.endpoint, &answer.distance)?;
        Ok(answer
            .distance
            .iter()
            .zip(&answer.lower_bound)
            .map(|(&estimate, &bound)| SensorBound {
                estimate,
                lower_bound: if self.noise_known && bound.is_finite() {
                    bound
                } else {
                    f64::NEG_INFINITY
                },
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::{Client, ClientError};
    use std::io::{BufRead, BufReader, Read, Write};
    use std::net::TcpListener;

    fn client(url: &str, token: Option<&str>) -> Client {
        Client::new(url, token.map(str::to_string)).unwrap()
    }

    /// Requests seen by the stub: path, authorization, body.
    type Seen = Vec<(String, String, String)>;

    /// A one-thread HTTP stub: answers every request with the body `answer(path, body)` gives,
    /// and records the requests.
    fn stub(
        answer: impl Fn(&str, &str) -> (u16, String) + Send + 'static,
        requests: usize,
    ) -> (String, std::thread::JoinHandle<Seen>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let handle = std::thread::spawn(move || {
            let mut seen = vec![];
            for _ in 0..requests {
                let (stream, _) = listener.accept().unwrap();
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut line = String::new();
                reader.read_line(&mut line).unwrap();
                let path = line.split_whitespace().nth(1).unwrap_or("").to_string();
                let (mut length, mut auth, mut msgpack) = (0usize, String::new(), false);
                loop {
                    let mut h = String::new();
                    reader.read_line(&mut h).unwrap();
                    let lower = h.to_ascii_lowercase();
                    if let Some(v) = lower.strip_prefix("content-length:") {
                        length = v.trim().parse().unwrap();
                    }
                    if let Some(v) = lower.strip_prefix("content-type:") {
                        msgpack = crate::binary::is_msgpack(v.trim());
                    }
                    if lower.starts_with("authorization:") {
                        auth = h["authorization:".len()..].trim().to_string();
                    }
                    if h == "\r\n" || h.is_empty() {
                        break;
                    }
                }
                let mut body = vec![0; length];
                reader.read_exact(&mut body).unwrap();
                // the client's msgpack queries, seen as their JSON (answered in JSON, as a
                // service before v1.1 would)
                let body = if msgpack {
                    use crate::binary::Binary;
                    let request = crate::query::QueryRequest::from_msgpack(&body).unwrap();
                    serde_json::to_string(&request).unwrap()
                } else {
                    String::from_utf8(body).unwrap()
                };
                let (status, text) = answer(&path, &body);
                let mut stream = stream;
                write!(
                    stream,
                    "HTTP/1.1 {status} X\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{text}",
                    text.len()
                )
                .unwrap();
                seen.push((path, auth, body));
            }
            seen
        });
        (url, handle)
    }

    #[test]
    fn one_request_per_batch_with_gradients_and_token() {
        let (url, handle) = stub(
            |path, body| {
                if path.ends_with("/query") {
                    let v: serde_json::Value = serde_json::from_str(body).unwrap();
                    let n = v["configurations"].as_array().unwrap().len();
                    let d: Vec<f64> = (0..n).map(|i| i as f64).collect();
                    let lb: Vec<f64> = d.iter().map(|x| x - 0.5).collect();
                    let mut out = serde_json::json!({"model_version": 1, "distance": d,
                        "std": vec![0.3; n], "lower_bound": lb, "source": vec!["model"; n]});
                    if v["gradient"] == serde_json::json!(true) {
                        out["gradient"] = serde_json::json!(vec![vec![1.0, -1.0]; n]);
                        out["lower_bound_gradient"] = serde_json::json!(vec![vec![0.5, -2.0]; n]);
                    }
                    (200, out.to_string())
                } else {
                    let out = serde_json::json!({"name": "e", "dof": 2, "model_version": 1,
                        "samples": 0, "kind": "gp", "kernel": "fk", "hyperparameters": {"gamma": 1.0,
                        "amplitude": 1.0, "noise_std": 0.1, "mean": 1.0}, "oracle": "simulated",
                        "max_samples": 10, "calibrated": false,
                        "created_at": "2026-01-01T00:00:00.000Z",
                        "updated_at": "2026-01-01T00:00:00.000Z", "spec": {"robot": {
                        "links": [{"length": 1.0, "width": 0.2}, {"length": 0.5, "width": 0.1}],
                        "joint_limits": [[-1.0, 1.0], [-2.0, 2.0]]}}});
                    (200, out.to_string())
                }
            },
            7,
        );
        let mut model =
            HttpDistanceModel::new(client(&url, Some("secret")), "e", QueryMode::Hybrid).unwrap();
        let arm = model.arm().unwrap();
        assert_eq!(arm.dof(), 2);
        assert_eq!(arm.joint_limits()[1], (-2.0, 2.0));
        let qs = vec![vec![0.0, 0.1], vec![0.2, 0.3], vec![0.4, 0.5]];
        let a = model.distances_with_gradients(&qs).unwrap();
        assert_eq!(a.len(), 3);
        assert_eq!(a[2], (2.0, vec![1.0, -1.0]));
        model.use_lower_bound = true;
        assert_eq!(model.distances(&qs).unwrap(), vec![-0.5, 0.5, 1.5]);
        // on the lower bound, the gradient is the bound's
        let b = model.distances_with_gradients(&qs).unwrap();
        assert_eq!(b[0], (-0.5, vec![0.5, -2.0]));
        // the bound with its estimate, the distance, from one request
        let e = model.distances_with_estimates(&qs).unwrap();
        assert_eq!(e, vec![(-0.5, 0.0), (0.5, 1.0), (1.5, 2.0)]);
        // batches beyond max_batch are split, answers in order
        model.set_max_batch(2);
        assert_eq!(model.distances(&qs).unwrap(), vec![-0.5, 0.5, -0.5]);
        assert_eq!(model.requests(), 6);
        let seen = handle.join().unwrap();
        assert_eq!(seen.len(), 7);
        assert!(seen.iter().all(|(_, auth, _)| auth == "Bearer secret"));
        let body: serde_json::Value = serde_json::from_str(&seen[1].2).unwrap();
        assert_eq!(body["gradient"], true);
        assert_eq!(body["mode"], "hybrid");
        assert_eq!(body["configurations"].as_array().unwrap().len(), 3);
        let plain: serde_json::Value = serde_json::from_str(&seen[2].2).unwrap();
        assert_eq!(
            plain["gradient"], false,
            "values alone ask for no gradients"
        );
    }

    #[test]
    fn errors_name_the_cause() {
        let (url, handle) = stub(
            |_, _| {
                let e = r#"{"error": {"code": "not_found", "message": "no environment nope"}}"#;
                (404, e.to_string())
            },
            1,
        );
        let model = HttpDistanceModel::new(client(&url, None), "nope", QueryMode::Model).unwrap();
        let e = model.arm().unwrap_err().to_string();
        assert!(
            e.contains("404") && e.contains("no environment nope"),
            "{e}"
        );
        handle.join().unwrap();
        let dead =
            HttpDistanceModel::new(client("http://127.0.0.1:9", None), "e", QueryMode::Model);
        let e = dead.unwrap().distances(&[vec![0.0]]).unwrap_err();
        let PlanningError::Model(source) = &e else {
            panic!("{e:?}")
        };
        let source = source
            .downcast_ref::<ClientError>()
            .expect("a client error");
        assert!(
            matches!(source, ClientError::Unreachable { .. }),
            "{source}"
        );
        assert!(e.to_string().contains("cannot reach"), "{e}");
        assert!(Client::new("localhost:80", None).is_err());
        assert!(
            HttpDistanceModel::new(client("http://x", None), "bad name", QueryMode::Model).is_err()
        );
    }
}
