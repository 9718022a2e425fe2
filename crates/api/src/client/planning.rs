//! A running `clearance serve` as a planning distance model: every batch is one
//! `POST /v1/environments/{name}/query` with `"gradient": true`.

use super::{Client, ClientError};
use crate::names::validate_name;
use crate::query::{QueryAnswer, QueryMode, QueryRequest};
use clearance_core::planning::{DistanceModel, PlanningError};
use clearance_core::robot::Arm;

/// A distance model served over HTTP.
#[derive(Debug, Clone)]
pub struct HttpDistanceModel {
    client: Client,
    env: String,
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
}

impl HttpDistanceModel {
    /// Environment `env` of the service `client` talks to, asking for `mode` answers with the
    /// API's defaults (confidence 0.95, threshold 0, 5 oracle samples).
    pub fn new(
        client: Client,
        env: impl Into<String>,
        mode: QueryMode,
    ) -> Result<Self, PlanningError> {
        let env = env.into();
        validate_name(&env).map_err(|e| PlanningError::InvalidArgument(e.to_string()))?;
        Ok(Self {
            client,
            env,
            mode,
            confidence: 0.95,
            threshold: 0.0,
            oracle_samples: 5,
            use_lower_bound: false,
        })
    }

    /// The environment's name.
    pub fn env(&self) -> &str {
        &self.env
    }

    /// The environment's arm (links and joint limits), from `GET /v1/environments/{name}`.
    pub fn arm(&self) -> Result<Arm, PlanningError> {
        let state = self
            .client
            .environment(&self.env)
            .map_err(PlanningError::model)?;
        let robot = state.spec.get("robot").cloned().unwrap_or_default();
        let spec: crate::spec::RobotSpec = serde_json::from_value(robot)
            .map_err(|e| bad_answer(&self.client, &self.env, format!("the spec's robot: {e}")))?;
        spec.arm()
            .map_err(|e| bad_answer(&self.client, &self.env, format!("unusable robot: {e}")))
    }

    fn query(&self, configurations: &[Vec<f64>]) -> Result<QueryAnswer, PlanningError> {
        let request = QueryRequest::new(configurations.to_vec())
            .mode(self.mode)
            .confidence(self.confidence)
            .threshold(self.threshold)
            .oracle_samples(self.oracle_samples)
            .gradient(true);
        self.client
            .query(&self.env, &request)
            .map_err(PlanningError::model)
    }
}

fn bad_answer(client: &Client, env: &str, reason: String) -> PlanningError {
    PlanningError::model(ClientError::BadAnswer {
        url: format!("{}/v1/environments/{env}", client.base_url()),
        reason,
    })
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
        let gradients = answer.gradient.unwrap_or_default();
        let dof = configurations[0].len();
        if gradients.iter().any(|g| g.len() != dof) {
            return Err(bad_answer(
                &self.client,
                &self.env,
                "the gradients do not match the configurations".into(),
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
            return Err(bad_answer(
                &self.client,
                &self.env,
                "the service answered a non-finite number".into(),
            ));
        }
        Ok(values.into_iter().zip(gradients).collect())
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
            3,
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
