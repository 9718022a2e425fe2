//! A running `clearance serve` as the distance model: every batch is one
//! `POST /v1/environments/{name}/query` with `"gradient": true` (blocking `ureq`).

use crate::registry::spec::RobotSpec;
use clearance_core::planning::{DistanceModel, PlanningError};
use clearance_core::robot::Arm;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Which answer the service gives (the API's `mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum QueryMode {
    /// The GP posterior mean (and its calibrated std).
    Model,
    /// The model where its lower bound clears the threshold, averaged sensor readings elsewhere.
    Hybrid,
    /// Averaged sensor readings everywhere.
    Oracle,
    /// The noise-free geometric distance (simulated sensors only).
    Exact,
}

/// A distance model served over HTTP.
#[derive(Debug, Clone)]
pub struct HttpDistanceModel {
    /// The service's base URL, e.g. `http://127.0.0.1:8080`.
    pub base_url: String,
    /// The environment's name.
    pub env: String,
    /// The bearer token, when the service requires one.
    pub token: Option<String>,
    /// The query mode.
    pub mode: QueryMode,
    /// The one-sided confidence of the lower bound (`confidence` in the API).
    pub confidence: f64,
    /// The hybrid's threshold on the lower bound.
    pub threshold: f64,
    /// Readings averaged per oracle answer.
    pub oracle_samples: usize,
    /// Plan with `lower_bound` instead of `distance` (the gradient stays that of `distance`,
    /// the only one the API gives).
    pub use_lower_bound: bool,
    agent: ureq::Agent,
}

#[derive(Serialize)]
struct QueryRequest<'a> {
    configurations: &'a [Vec<f64>],
    mode: QueryMode,
    confidence: f64,
    threshold: f64,
    oracle_samples: usize,
    gradient: bool,
}

#[derive(Deserialize)]
struct QueryResponse {
    distance: Vec<f64>,
    #[serde(default)]
    lower_bound: Vec<f64>,
    #[serde(default)]
    gradient: Option<Vec<Vec<f64>>>,
}

#[derive(Deserialize)]
struct ErrorBody {
    error: ErrorDetail,
}

#[derive(Deserialize)]
struct ErrorDetail {
    code: String,
    message: String,
}

#[derive(Deserialize)]
struct EnvironmentState {
    spec: EnvironmentSpec,
}

/// The part of the spec the planner needs; the rest of what the service echoes is ignored.
#[derive(Deserialize)]
struct EnvironmentSpec {
    robot: RobotSpec,
}

impl HttpDistanceModel {
    /// A client of environment `env` at `base_url`, asking for `mode` answers with the API's
    /// defaults (confidence 0.95, threshold 0, 5 oracle samples) and a 60 s timeout.
    pub fn new(
        base_url: impl Into<String>,
        env: impl Into<String>,
        token: Option<String>,
        mode: QueryMode,
    ) -> Result<Self, PlanningError> {
        let base_url = base_url.into().trim_end_matches('/').to_string();
        if !(base_url.starts_with("http://") || base_url.starts_with("https://")) {
            return Err(PlanningError::InvalidArgument(format!(
                "the server URL must start with http:// or https://, got {base_url:?}"
            )));
        }
        let env = env.into();
        if env.is_empty()
            || env.len() > 64
            || !env
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c))
        {
            return Err(PlanningError::InvalidArgument(format!(
                "an environment name is 1-64 of [A-Za-z0-9_.-], got {env:?}"
            )));
        }
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs(60)))
            .http_status_as_error(false)
            .build()
            .new_agent();
        Ok(Self {
            base_url,
            env,
            token,
            mode,
            confidence: 0.95,
            threshold: 0.0,
            oracle_samples: 5,
            use_lower_bound: false,
            agent,
        })
    }

    fn url(&self, tail: &str) -> String {
        format!("{}/v1/environments/{}{tail}", self.base_url, self.env)
    }

    fn authorize<B>(&self, request: ureq::RequestBuilder<B>) -> ureq::RequestBuilder<B> {
        match &self.token {
            Some(t) => request.header("Authorization", format!("Bearer {t}")),
            None => request,
        }
    }

    fn read<T: for<'de> Deserialize<'de>>(
        &self,
        url: &str,
        result: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<T, PlanningError> {
        let mut response = result.map_err(|e| {
            PlanningError::Service(format!("cannot reach the distance service at {url}: {e}"))
        })?;
        let status = response.status().as_u16();
        if !(200..300).contains(&status) {
            let text = response.body_mut().read_to_string().unwrap_or_default();
            let detail = serde_json::from_str::<ErrorBody>(&text)
                .map(|b| format!("{}: {}", b.error.code, b.error.message))
                .unwrap_or(text);
            let what = if status == 404 {
                format!("environment {:?} not found ({detail})", self.env)
            } else {
                detail
            };
            return Err(PlanningError::Service(format!(
                "{url} answered HTTP {status}: {what}"
            )));
        }
        response
            .body_mut()
            .read_json()
            .map_err(|e| PlanningError::Service(format!("{url} gave an unreadable answer: {e}")))
    }

    /// The environment's arm (links and joint limits), from `GET /v1/environments/{name}`.
    pub fn arm(&self) -> Result<Arm, PlanningError> {
        let url = self.url("");
        let state: EnvironmentState =
            self.read(&url, self.authorize(self.agent.get(&url)).call())?;
        state
            .spec
            .robot
            .arm()
            .map_err(|e| PlanningError::Service(format!("{url}: unusable robot: {e}")))
    }

    fn query(&self, configurations: &[Vec<f64>]) -> Result<QueryResponse, PlanningError> {
        let url = self.url("/query");
        let body = QueryRequest {
            configurations,
            mode: self.mode,
            confidence: self.confidence,
            threshold: self.threshold,
            oracle_samples: self.oracle_samples,
            gradient: true,
        };
        let answer: QueryResponse =
            self.read(&url, self.authorize(self.agent.post(&url)).send_json(&body))?;
        let n = configurations.len();
        if answer.distance.len() != n {
            return Err(PlanningError::Service(format!(
                "{url}: {} distances for {n} configurations",
                answer.distance.len()
            )));
        }
        if self.use_lower_bound && answer.lower_bound.len() != n {
            return Err(PlanningError::Service(format!(
                "{url}: {} lower bounds for {n} configurations",
                answer.lower_bound.len()
            )));
        }
        Ok(answer)
    }
}

impl DistanceModel for HttpDistanceModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        Ok(self
            .distances_with_gradients(configurations)?
            .into_iter()
            .map(|(d, _)| d)
            .collect())
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        if configurations.is_empty() {
            return Ok(vec![]);
        }
        let answer = self.query(configurations)?;
        let gradients = answer.gradient.ok_or_else(|| {
            PlanningError::Service("the service answered without gradients".into())
        })?;
        let dof = configurations[0].len();
        if gradients.len() != configurations.len() || gradients.iter().any(|g| g.len() != dof) {
            return Err(PlanningError::Service(
                "the service's gradients do not match the configurations".into(),
            ));
        }
        let values = if self.use_lower_bound {
            answer.lower_bound
        } else {
            answer.distance
        };
        if values
            .iter()
            .chain(gradients.iter().flatten())
            .any(|x| !x.is_finite())
        {
            return Err(PlanningError::Service(
                "the service answered a non-finite number".into(),
            ));
        }
        Ok(values.into_iter().zip(gradients).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader, Read, Write};
    use std::net::TcpListener;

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
                let (mut length, mut auth) = (0usize, String::new());
                loop {
                    let mut h = String::new();
                    reader.read_line(&mut h).unwrap();
                    let lower = h.to_ascii_lowercase();
                    if let Some(v) = lower.strip_prefix("content-length:") {
                        length = v.trim().parse().unwrap();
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
                let body = String::from_utf8(body).unwrap();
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
                    let g = vec![vec![1.0, -1.0]; n];
                    let out = serde_json::json!({"model_version": 1, "distance": d,
                        "std": vec![0.3; n], "lower_bound": lb, "source": vec!["model"; n],
                        "gradient": g});
                    (200, out.to_string())
                } else {
                    let out = serde_json::json!({"name": "e", "dof": 2, "spec": {"robot": {
                        "links": [{"length": 1.0, "width": 0.2}, {"length": 0.5, "width": 0.1}],
                        "joint_limits": [[-1.0, 1.0], [-2.0, 2.0]]}}});
                    (200, out.to_string())
                }
            },
            3,
        );
        let mut model =
            HttpDistanceModel::new(url, "e", Some("secret".into()), QueryMode::Hybrid).unwrap();
        let arm = model.arm().unwrap();
        assert_eq!(arm.dof(), 2);
        assert_eq!(arm.joint_limits()[1], (-2.0, 2.0));
        let qs = vec![vec![0.0, 0.1], vec![0.2, 0.3], vec![0.4, 0.5]];
        let a = model.distances_with_gradients(&qs).unwrap();
        assert_eq!(a.len(), 3);
        assert_eq!(a[2], (2.0, vec![1.0, -1.0]));
        model.use_lower_bound = true;
        assert_eq!(model.distances(&qs).unwrap(), vec![-0.5, 0.5, 1.5]);
        let seen = handle.join().unwrap();
        assert_eq!(seen.len(), 3);
        assert!(seen.iter().all(|(_, auth, _)| auth == "Bearer secret"));
        let body: serde_json::Value = serde_json::from_str(&seen[1].2).unwrap();
        assert_eq!(body["gradient"], true);
        assert_eq!(body["mode"], "hybrid");
        assert_eq!(body["configurations"].as_array().unwrap().len(), 3);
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
        let model = HttpDistanceModel::new(url, "nope", None, QueryMode::Model).unwrap();
        let e = model.arm().unwrap_err().to_string();
        assert!(e.contains("404") && e.contains("not found"), "{e}");
        handle.join().unwrap();
        let dead = HttpDistanceModel::new("http://127.0.0.1:9", "e", None, QueryMode::Model);
        let e = dead
            .unwrap()
            .distances(&[vec![0.0]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot reach"), "{e}");
        assert!(HttpDistanceModel::new("localhost:80", "e", None, QueryMode::Model).is_err());
        assert!(HttpDistanceModel::new("http://x", "bad name", None, QueryMode::Model).is_err());
    }
}
