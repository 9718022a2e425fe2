//! `POST /ui/api/environments/{name}/plan`: a path planned and certified as `clearance plan`
//! plans it, for the page to animate.
//!
//! The planner runs here rather than in the page because it is the one planner there is
//! (`clearance_core::planning::plan`, behind `clearance plan`'s adapters,
//! [`plan_through`]): a copy in JavaScript would drift from it, and the page would send
//! hundreds of queries over the network for one plan. Its queries go to the registry
//! directly ([`RegistryTransport`]), each checked and admitted as a `/v1` query is and
//! answered by the same code, without HTTP and without taking more concurrency permits than
//! the plan request's one (so plans cannot deadlock the limit).
//!
//! Its cost is bounded: the body sets only the ends, `d_min` and the query mode; every other
//! setting is `clearance plan`'s default (RRT nodes, optimiser iterations, check points,
//! repairs), each query is admitted by its estimated cost, and the whole plan ends at the
//! request timeout (504). When the request is dropped (its timeout, or the client went away)
//! the plan stops before its next query.
//!
//! Sensor readings a plan takes are not learned (`learn_from_oracle`): looking at a model
//! does not change it.

use super::super::error::{error_response, registry_code, ApiError};
use super::super::extract::{ApiJson, EnvName};
use super::super::middleware::ErrorFacts;
use super::super::AppState;
use crate::cli::PlannerFlags;
use crate::plan_cli::{plan_through, PlanOn, PlanOutput, PlanProblem};
use crate::registry::{write::CancelOnDrop, Registry, RegistryError};
use axum::extract::State;
use axum::response::{IntoResponse, Response};
use axum::Json;
use clearance_api::client::{ClientError, QueryTransport};
use clearance_api::error::ErrorCode;
use clearance_api::query::{QueryAnswer, QueryMode, QueryRequest};
use clearance_api::state::EnvironmentState;
use clearance_core::cancel::Cancel;
use clearance_core::planning::{BoundSource, CheckPoint, PlanningError};
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

/// The plan route's body.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// Start configuration.
    pub start: Vec<f64>,
    /// Goal configuration.
    pub goal: Vec<f64>,
    /// The clearance to keep and certify (default 0.2, as `clearance plan`).
    #[serde(default = "default_d_min")]
    pub d_min: f64,
    /// `model` (default), `hybrid`, `oracle` or `exact`, as `clearance plan --query-mode`.
    #[serde(default)]
    pub mode: QueryMode,
}

fn default_d_min() -> f64 {
    PlannerFlags::default().d_min
}

/// A place where the certificate failed.
#[derive(Debug, Serialize)]
pub struct ViolationView {
    /// Its place on the path (`segment + fraction`).
    pub at: f64,
    /// Its best lower bound.
    pub lower_bound: f64,
    /// Who gave it.
    pub source: BoundSource,
    /// The sensor's estimate there, when it was read.
    pub estimate: Option<f64>,
}

/// The plan route's answer: `clearance plan`'s JSON line and what the page draws.
#[derive(Debug, Serialize)]
pub struct PlanAnswer {
    /// What `clearance plan` prints.
    #[serde(flatten)]
    pub plan: PlanOutput,
    /// The version that answered the plan's queries.
    pub model_version: Option<u64>,
    /// The query mode.
    pub mode: QueryMode,
    /// The clearance certified.
    pub d_min: f64,
    /// The last certificate's check points, in path order.
    pub checks: Vec<CheckPoint>,
    /// Where it failed (empty when certified).
    pub violations: Vec<ViolationView>,
}

/// The registry as the planning adapters' transport: `GET` and `query` of `/v1` without HTTP.
/// Every query runs on a blocking thread of the caller's (the plan's own), through
/// [`Registry::query`] on the runtime's handle.
#[derive(Debug)]
pub struct RegistryTransport {
    registry: Arc<Registry>,
    runtime: tokio::runtime::Handle,
    cancel: Cancel,
    /// The registry's error behind the last failed request, answered as it would be on `/v1`.
    failure: Mutex<Option<RegistryError>>,
}

impl RegistryTransport {
    /// Over `registry`, stopping once `cancel` is raised; `runtime` drives its queries.
    pub fn new(registry: Arc<Registry>, runtime: tokio::runtime::Handle, cancel: Cancel) -> Self {
        Self {
            registry,
            runtime,
            cancel,
            failure: Mutex::new(None),
        }
    }

    fn fail(&self, name: &str, e: RegistryError) -> ClientError {
        let code = registry_code(&e);
        let error = ClientError::Api {
            url: format!("{}/v1/environments/{name}", self.location()),
            status: code.status(),
            code: code.to_string(),
            message: e.to_string(),
            retry_after: None,
        };
        *self.failure.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
        error
    }

    /// The registry's error behind the last failed request.
    fn take_failure(&self) -> Option<RegistryError> {
        self.failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take()
    }
}

impl QueryTransport for RegistryTransport {
    fn environment(&self, name: &str) -> Result<EnvironmentState, ClientError> {
        self.registry
            .served(name)
            .map(|e| e.state())
            .map_err(|e| self.fail(name, e))
    }

    fn query(&self, name: &str, request: &QueryRequest) -> Result<QueryAnswer, ClientError> {
        if self.cancel.is_cancelled() {
            return Err(self.fail(name, RegistryError::TimedOut));
        }
        self.runtime
            .block_on(self.registry.query(name, request.clone()))
            .map_err(|e| self.fail(name, e))
    }

    fn location(&self) -> &str {
        "in-process"
    }
}

/// Why a plan has no answer.
#[derive(Debug)]
enum PlanError {
    Api(ApiError),
    NoPath(String),
}

impl IntoResponse for PlanError {
    fn into_response(self) -> Response {
        match self {
            PlanError::Api(e) => e.into_response(),
            PlanError::NoPath(detail) => {
                let mut response = error_response(ErrorCode::NoPath, &detail);
                response.extensions_mut().insert(ErrorFacts {
                    code: ErrorCode::NoPath,
                    detail,
                });
                response
            }
        }
    }
}

fn plan_error(e: PlanningError, transport: &RegistryTransport) -> PlanError {
    let invalid = |m: String| PlanError::Api(RegistryError::InvalidArgument(m).into());
    match e {
        PlanningError::InvalidArgument(m) => invalid(m),
        PlanningError::NoPath(m) => PlanError::NoPath(m),
        PlanningError::Solver(m) => PlanError::Api(ApiError::Internal(format!("QP solver: {m}"))),
        PlanningError::Model(source) => match transport.take_failure() {
            Some(e) => PlanError::Api(e.into()),
            None => PlanError::Api(ApiError::Internal(source.to_string())),
        },
    }
}

/// `POST /ui/api/environments/{name}/plan`.
pub async fn plan(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(request): ApiJson<PlanRequest>,
) -> Result<Json<PlanAnswer>, Response> {
    let reject = |e: PlanError| e.into_response();
    clearance_api::names::validate_name(&name)
        .map_err(|e| reject(PlanError::Api(RegistryError::from(e).into())))?;
    let environment = state
        .registry()
        .served(&name)
        .map_err(|e| reject(PlanError::Api(e.into())))?;
    let limit = environment.runtime.scene.max_label();
    if !(request.d_min.is_finite() && request.d_min.abs() <= limit) {
        return Err(reject(PlanError::Api(
            RegistryError::InvalidArgument(format!(
                "d_min must be a finite clearance within +-{limit:.6}, got {}",
                request.d_min
            ))
            .into(),
        )));
    }
    let problem = PlanProblem {
        env: name,
        start: request.start,
        goal: request.goal,
        query_mode: request.mode,
        plan_on: PlanOn::LowerBound,
        planner: PlannerFlags {
            d_min: request.d_min,
            ..PlannerFlags::default()
        },
    };
    // raised when this future is dropped (the request timed out or its client left): the
    // plan stops before its next query
    let cancel = Cancel::new();
    let _stop_when_dropped = CancelOnDrop(cancel.clone());
    let transport = Arc::new(RegistryTransport::new(
        state.registry().clone(),
        tokio::runtime::Handle::current(),
        cancel,
    ));
    let span = tracing::Span::current();
    let planned = tokio::task::spawn_blocking(move || {
        let _entered = span.enter();
        let result = plan_through(transport.clone(), &problem, &mut |_| {});
        result.map_err(|e| plan_error(e, &transport))
    })
    .await
    .map_err(|e| {
        reject(PlanError::Api(ApiError::Internal(format!(
            "worker failed: {e}"
        ))))
    })?
    .map_err(reject)?;
    let certificate = &planned.path.certificate;
    Ok(Json(PlanAnswer {
        model_version: planned.model_version,
        mode: request.mode,
        d_min: request.d_min,
        checks: certificate.points.clone(),
        violations: certificate
            .violations
            .iter()
            .map(|v| ViolationView {
                at: v.segment as f64 + v.fraction,
                lower_bound: v.lower_bound,
                source: v.source,
                estimate: v.estimate,
            })
            .collect(),
        plan: planned.output,
    }))
}
