//! A blocking HTTP client of `clearance serve` (ureq, keep-alive), and a running service as a
//! planning [`DistanceModel`](clearance_core::planning::DistanceModel).
//!
//! Queries and uploads travel as msgpack ([`crate::binary`]) by default, answers decoded by
//! their `Content-Type` (a JSON answer, from a service before v1.1, is read too);
//! [`Client::with_encoding`]`(`[`BatchEncoding::Json`]`)` sends and asks for JSON instead.
//! Requests are retried on 503s and broken connections, writes with an `Idempotency-Key`
//! ([`RetryPolicy`], the Python client's policy).
//!
//! ```no_run
//! use clearance_api::client::Client;
//! use clearance_api::query::{QueryMode, QueryRequest};
//!
//! let client = Client::new("http://127.0.0.1:8080", None)?;
//! let state = client.environment("paper")?;
//! let answer = client.query(
//!     "paper",
//!     &QueryRequest::new(vec![vec![0.0; state.dof]]).mode(QueryMode::Hybrid),
//! )?;
//! println!("{:?} from {:?}", answer.distance, answer.source);
//! # Ok::<(), clearance_api::client::ClientError>(())
//! ```

mod planning;
mod retry;

pub use planning::{arm_of, HttpCertifier, HttpDistanceModel, QueryTransport, DEFAULT_MAX_BATCH};
use retry::Kind;
pub use retry::RetryPolicy;

use crate::binary::{is_msgpack, Binary, MSGPACK};
use crate::error::{ErrorBody, ErrorCode};
use crate::names::validate_name;
use crate::query::{QueryAnswer, QueryRequest, SamplesRequest};
use crate::state::{EnvironmentList, EnvironmentState};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::time::Duration;

/// What a request to the service can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The caller's input is unusable (a URL that is not http(s), a bad environment name).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// The service could not be reached (refused, reset, timed out).
    #[error("cannot reach the distance service at {url}: {source}")]
    Unreachable {
        /// The request's URL.
        url: String,
        /// What the transport said.
        #[source]
        source: Box<ureq::Error>,
    },
    /// The service answered with an error status and its JSON error body.
    #[error("{url} answered HTTP {status}: {code}: {message}")]
    Api {
        /// The request's URL.
        url: String,
        /// The HTTP status.
        status: u16,
        /// The error code of the body (`"unknown"` when the body was not the JSON error).
        code: String,
        /// The error message of the body (or the body's text).
        message: String,
        /// The answer's `Retry-After` (whole seconds), when it had one (503s do).
        retry_after: Option<Duration>,
    },
    /// The service answered success with something that is not the documented answer.
    #[error("{url} gave an unreadable answer: {reason}")]
    BadAnswer {
        /// The request's URL.
        url: String,
        /// What was wrong with it.
        reason: String,
    },
}

impl ClientError {
    /// The HTTP status, for errors the service answered.
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Api { status, .. } => Some(*status),
            ClientError::InvalidArgument(_)
            | ClientError::Unreachable { .. }
            | ClientError::BadAnswer { .. } => None,
        }
    }

    /// The error code, for errors the service answered with one of [`ErrorCode`].
    pub fn code(&self) -> Option<ErrorCode> {
        match self {
            ClientError::Api { code, .. } => ErrorCode::parse(code),
            ClientError::InvalidArgument(_)
            | ClientError::Unreachable { .. }
            | ClientError::BadAnswer { .. } => None,
        }
    }
}

/// How a [`Client`] encodes the bodies of queries and uploads and which answers it asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BatchEncoding {
    /// `application/msgpack`, float64 arrays as little-endian `bin` (the default).
    #[default]
    Msgpack,
    /// `application/json`.
    Json,
}

impl BatchEncoding {
    fn media_type(self) -> &'static str {
        match self {
            BatchEncoding::Msgpack => MSGPACK,
            BatchEncoding::Json => "application/json",
        }
    }
}

/// A client of one service. It retries as [`RetryPolicy`] says (by default three times on
/// 503s and broken connections, honouring `Retry-After`), and sends every write with an
/// `Idempotency-Key`, so that a retried write is applied once.
#[derive(Debug, Clone)]
pub struct Client {
    base_url: String,
    token: Option<String>,
    agent: ureq::Agent,
    encoding: BatchEncoding,
    retry: RetryPolicy,
}

impl Client {
    /// A client of the service at `base_url` (`http://` or `https://`), sending `token` as a
    /// bearer token when given; every request times out after 60 s.
    pub fn new(base_url: impl Into<String>, token: Option<String>) -> Result<Self, ClientError> {
        Self::with_timeout(base_url, token, Duration::from_secs(60))
    }

    /// [`Client::new`] with another timeout per request.
    pub fn with_timeout(
        base_url: impl Into<String>,
        token: Option<String>,
        timeout: Duration,
    ) -> Result<Self, ClientError> {
        let base_url = base_url.into().trim_end_matches('/').to_string();
        if !(base_url.starts_with("http://") || base_url.starts_with("https://")) {
            return Err(ClientError::InvalidArgument(format!(
                "the server URL must start with http:// or https://, got {base_url:?}"
            )));
        }
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            .http_status_as_error(false)
            .build()
            .new_agent();
        Ok(Self {
            base_url,
            token: token.filter(|t| !t.is_empty()),
            agent,
            encoding: BatchEncoding::default(),
            retry: RetryPolicy::default(),
        })
    }

    /// This client with another retry policy ([`RetryPolicy::NONE`]: every failure answered
    /// at once).
    pub fn with_retries(mut self, retry: RetryPolicy) -> Self {
        self.retry = retry;
        self
    }

    /// The retry policy.
    pub fn retries(&self) -> RetryPolicy {
        self.retry
    }

    /// This client with queries and uploads in `encoding`.
    pub fn with_encoding(mut self, encoding: BatchEncoding) -> Self {
        self.encoding = encoding;
        self
    }

    /// The encoding of queries and uploads.
    pub fn encoding(&self) -> BatchEncoding {
        self.encoding
    }

    /// The service's base URL, without a trailing slash.
    pub fn base_url(&self) -> &str {
        &self.base_url
    }

    fn url(&self, name: Option<&str>, tail: &str) -> Result<String, ClientError> {
        match name {
            None => Ok(format!("{}/v1/environments{tail}", self.base_url)),
            Some(name) => {
                validate_name(name).map_err(|e| ClientError::InvalidArgument(e.to_string()))?;
                Ok(format!("{}/v1/environments/{name}{tail}", self.base_url))
            }
        }
    }

    fn authorize<B>(&self, request: ureq::RequestBuilder<B>) -> ureq::RequestBuilder<B> {
        match &self.token {
            Some(t) => request.header("Authorization", format!("Bearer {t}")),
            None => request,
        }
    }

    /// Sends a request and reads the answer: a success status with its body and whether it
    /// is msgpack (`None` for 204), or the error the service answered.
    fn exchange_bytes(
        &self,
        url: &str,
        result: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<Option<(bool, Vec<u8>)>, ClientError> {
        let mut response = result.map_err(|source| ClientError::Unreachable {
            url: url.to_string(),
            source: Box::new(source),
        })?;
        let status = response.status().as_u16();
        let msgpack = response
            .headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .is_some_and(is_msgpack);
        let body = response
            .body_mut()
            .read_to_vec()
            .map_err(|e| ClientError::BadAnswer {
                url: url.to_string(),
                reason: e.to_string(),
            })?;
        if !(200..300).contains(&status) {
            let retry_after = response
                .headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.trim().parse::<u64>().ok())
                .map(Duration::from_secs);
            let (code, message) = match serde_json::from_slice::<ErrorBody>(&body) {
                Ok(body) => (body.error.code, body.error.message),
                Err(_) => (
                    "unknown".to_string(),
                    String::from_utf8_lossy(&body).into_owned(),
                ),
            };
            return Err(ClientError::Api {
                url: url.to_string(),
                status,
                code,
                message,
                retry_after,
            });
        }
        if status == 204 {
            return Ok(None);
        }
        Ok(Some((msgpack, body)))
    }

    /// Sends the request `send` makes (again, as the retry policy allows for its `kind`) and
    /// reads the answer as [`Client::exchange_bytes`] does.
    fn exchange_retried(
        &self,
        kind: Kind,
        url: &str,
        send: impl Fn() -> Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<Option<(bool, Vec<u8>)>, ClientError> {
        let mut attempt = 0;
        loop {
            let outcome = self.exchange_bytes(url, send());
            let error = match &outcome {
                Err(e) if attempt < self.retry.retries && retry::retryable(kind, e) => e,
                _ => return outcome,
            };
            let retry_after = match error {
                ClientError::Api { retry_after, .. } => *retry_after,
                _ => None,
            };
            std::thread::sleep(self.retry.delay(attempt, retry_after));
            attempt += 1;
        }
    }

    /// A write's request with a fresh `Idempotency-Key` (the same for all its tries) and the
    /// token.
    fn keyed<B>(&self, request: ureq::RequestBuilder<B>, key: &str) -> ureq::RequestBuilder<B> {
        self.authorize(request).header("Idempotency-Key", key)
    }

    /// [`Client::exchange_retried`] with the body read as `T`: JSON, or msgpack where the
    /// answer says so.
    fn exchange<T: DeserializeOwned>(
        &self,
        kind: Kind,
        url: &str,
        send: impl Fn() -> Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<Option<T>, ClientError> {
        let bad = |reason: String| ClientError::BadAnswer {
            url: url.to_string(),
            reason,
        };
        match self.exchange_retried(kind, url, send)? {
            None => Ok(None),
            Some((true, _)) => Err(bad("a msgpack answer where JSON was asked for".into())),
            Some((false, body)) => serde_json::from_slice(&body)
                .map(Some)
                .map_err(|e| bad(e.to_string())),
        }
    }

    /// `POST`s a batch body in the client's encoding, asking for the answer in it (a `Keyed`
    /// one with an `Idempotency-Key`).
    fn send_batch<T: DeserializeOwned + Binary>(
        &self,
        kind: Kind,
        url: &str,
        body: &(impl Serialize + Binary),
    ) -> Result<T, ClientError> {
        let bad = |reason: String| ClientError::BadAnswer {
            url: url.to_string(),
            reason,
        };
        let bytes = match self.encoding {
            BatchEncoding::Msgpack => body
                .to_msgpack()
                .map_err(|e| ClientError::InvalidArgument(e.to_string()))?,
            BatchEncoding::Json => {
                serde_json::to_vec(body).map_err(|e| ClientError::InvalidArgument(e.to_string()))?
            }
        };
        let media_type = self.encoding.media_type();
        let key = retry::idempotency_key();
        let send = || {
            let request = match kind {
                Kind::Safe => self.authorize(self.agent.post(url)),
                Kind::Keyed => self.keyed(self.agent.post(url), &key),
            };
            request
                .header("content-type", media_type)
                .header("accept", media_type)
                .send(&bytes[..])
        };
        let answer = match self.exchange_retried(kind, url, send)? {
            None => return Err(bad("no body".into())),
            Some((true, body)) => T::from_msgpack(&body).map_err(|e| bad(e.to_string()))?,
            Some((false, body)) => serde_json::from_slice(&body).map_err(|e| bad(e.to_string()))?,
        };
        Ok(answer)
    }

    fn required<T>(url: &str, answer: Option<T>) -> Result<T, ClientError> {
        answer.ok_or_else(|| ClientError::BadAnswer {
            url: url.to_string(),
            reason: "no body".into(),
        })
    }

    fn get<T: DeserializeOwned>(&self, url: &str) -> Result<T, ClientError> {
        let send = || self.authorize(self.agent.get(url)).call();
        let answer = self.exchange(Kind::Safe, url, send)?;
        Self::required(url, answer)
    }

    fn put<T: DeserializeOwned>(&self, url: &str, body: &impl Serialize) -> Result<T, ClientError> {
        let body =
            serde_json::to_vec(body).map_err(|e| ClientError::InvalidArgument(e.to_string()))?;
        let key = retry::idempotency_key();
        let send = || {
            self.keyed(self.agent.put(url), &key)
                .header("content-type", "application/json")
                .send(&body[..])
        };
        let answer = self.exchange(Kind::Keyed, url, send)?;
        Self::required(url, answer)
    }

    /// `GET /v1/environments`: every environment's state, by name.
    pub fn environments(&self) -> Result<Vec<EnvironmentState>, ClientError> {
        let url = self.url(None, "")?;
        Ok(self.get::<EnvironmentList>(&url)?.environments)
    }

    /// `GET /v1/environments/{name}`.
    pub fn environment(&self, name: &str) -> Result<EnvironmentState, ClientError> {
        let url = self.url(Some(name), "")?;
        self.get(&url)
    }

    /// `PUT /v1/environments/{name}`: creates or replaces it from `spec` (a
    /// [`EnvironmentSpec`](crate::spec::EnvironmentSpec) or its JSON) and trains its first model.
    pub fn put_environment(
        &self,
        name: &str,
        spec: &impl Serialize,
    ) -> Result<EnvironmentState, ClientError> {
        let url = self.url(Some(name), "")?;
        self.put(&url, spec)
    }

    /// `DELETE /v1/environments/{name}`.
    pub fn delete_environment(&self, name: &str) -> Result<(), ClientError> {
        let url = self.url(Some(name), "")?;
        let key = retry::idempotency_key();
        let send = || self.keyed(self.agent.delete(&url), &key).call();
        let answer: Option<serde_json::Value> = self.exchange(Kind::Keyed, &url, send)?;
        drop(answer);
        Ok(())
    }

    /// `POST /v1/environments/{name}/query`, with the answer's lengths checked.
    pub fn query(&self, name: &str, request: &QueryRequest) -> Result<QueryAnswer, ClientError> {
        let url = self.url(Some(name), "/query")?;
        let answer: QueryAnswer = self.send_batch(Kind::Safe, &url, request)?;
        let n = request.configurations.len();
        let columns = [
            answer.distance.len(),
            answer.std.len(),
            answer.lower_bound.len(),
            answer.source.len(),
        ];
        let gradients_ok = match (&answer.gradient, request.gradient) {
            (Some(g), true) => g.len() == n,
            (None, false) => true,
            (Some(_), false) | (None, true) => false,
        };
        // a v1 service gives no lower_bound_gradient; when given, it must fit
        let bound_gradients_ok = answer
            .lower_bound_gradient
            .as_ref()
            .is_none_or(|g| request.gradient && g.len() == n);
        if columns.iter().any(|&c| c != n) || !gradients_ok || !bound_gradients_ok {
            return Err(ClientError::BadAnswer {
                url,
                reason: format!("the answer's columns do not hold {n} entries each"),
            });
        }
        Ok(answer)
    }

    /// `POST /v1/environments/{name}/samples`: appends measured samples.
    pub fn upload(
        &self,
        name: &str,
        samples: &SamplesRequest,
    ) -> Result<EnvironmentState, ClientError> {
        let url = self.url(Some(name), "/samples")?;
        self.send_batch(Kind::Keyed, &url, samples)
    }
}
