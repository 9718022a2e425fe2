//! The handlers: thin, they decode, call the [`Registry`](crate::registry::Registry) and
//! encode.

use super::error::ApiError;
use super::extract::{ApiJson, Batch, EnvName};
use super::metrics::environments::Operation;
use super::middleware::RequestFacts;
use super::AppState;
use axum::extract::State;
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::Json;
use clearance_api::query::{QueryRequest, SamplesRequest, SuggestRequest};
use clearance_api::state::{EnvironmentList, EnvironmentStatus, QuarantinedEnvironment};

/// `GET /healthz`: 200 while the process runs.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok"}))
}

/// `GET /readyz`: 200 once every stored environment is loaded or quarantined (counted in
/// `quarantined`); 503 `not_ready` before, and 503 `draining` from the shutdown signal on.
/// `store` says whether writes can reach the store (`available` / `unavailable`): a replica
/// whose database is gone still answers queries from memory, so it stays ready (in the load
/// balancer) and says so here; its writes are answered 503 `store_unavailable` until the
/// database is back.
pub async fn readyz(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    if state.is_draining() {
        return Err(ApiError::Draining);
    }
    if !state.is_ready() {
        return Err(ApiError::NotReady);
    }
    let store = if state.registry().store_available() {
        "available"
    } else {
        "unavailable"
    };
    Ok(Json(serde_json::json!({
        "status": "ready",
        "environments": state.registry().list().len(),
        "store": store,
        "quarantined": state.registry().quarantine().list().len(),
    })))
}

/// `GET /metrics`: Prometheus text.
pub async fn metrics(State(state): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        state.metrics_text(),
    )
        .into_response()
}

/// `GET /v1/environments`.
pub async fn list_environments(State(state): State<AppState>) -> Json<EnvironmentList> {
    let quarantined = state.registry().quarantine().list();
    Json(EnvironmentList {
        environments: state.registry().list().iter().map(|e| e.state()).collect(),
        quarantined: quarantined
            .into_iter()
            .map(|(name, reason)| QuarantinedEnvironment {
                name,
                status: EnvironmentStatus::Quarantined,
                reason,
            })
            .collect(),
    })
}

/// `GET /v1/environments/{name}`.
pub async fn get_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
) -> Result<Response, ApiError> {
    clearance_api::names::validate_name(&name).map_err(crate::registry::RegistryError::from)?;
    let environment = state.registry().served(&name)?;
    let facts = RequestFacts {
        model_version: Some(environment.model_version),
        ..RequestFacts::default()
    };
    Ok(facts.attach(Json(environment.state()).into_response()))
}

/// `PUT /v1/environments/{name}`: 201 when created, 200 when replaced.
pub async fn put_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(spec): ApiJson<serde_json::Value>,
) -> Response {
    let mut facts = RequestFacts {
        operation: Some(Operation::Put),
        ..RequestFacts::default()
    };
    let (environment, created) = match state.registry().put(name, spec).await {
        Ok(x) => x,
        Err(e) => return facts.attach(ApiError::from(e).into_response()),
    };
    facts.model_version = Some(environment.model_version);
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    let mut response = (status, Json(environment.state())).into_response();
    if created {
        if let Ok(location) =
            HeaderValue::from_str(&format!("/v1/environments/{}", environment.name))
        {
            response.headers_mut().insert(header::LOCATION, location);
        }
    }
    facts.attach(response)
}

/// `DELETE /v1/environments/{name}`: 204; the environment's metrics go with it.
pub async fn delete_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
) -> Result<StatusCode, ApiError> {
    state.registry().delete(name.clone()).await?;
    state.environment_metrics().remove(&name);
    Ok(StatusCode::NO_CONTENT)
}

/// `POST /v1/environments/{name}/query`: JSON or msgpack both ways ([`Batch`]).
pub async fn query(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    Batch(request, encoding): Batch<QueryRequest>,
) -> Response {
    let mut facts = RequestFacts {
        mode: Some(request.mode),
        batch: Some(request.configurations.len()),
        ..RequestFacts::default()
    };
    match state.registry().query(&name, request).await {
        Ok(answer) => {
            facts.model_version = Some(answer.model_version);
            facts.attach(encoding.respond(&answer))
        }
        Err(e) => facts.attach(ApiError::from(e).into_response()),
    }
}

/// `POST /v1/environments/{name}/samples`: JSON or msgpack both ways ([`Batch`]).
pub async fn samples(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    Batch(request, encoding): Batch<SamplesRequest>,
) -> Response {
    let mut facts = RequestFacts {
        batch: Some(request.configurations.len()),
        operation: Some(Operation::Samples),
        ..RequestFacts::default()
    };
    match state.registry().append(name, request).await {
        Ok(environment) => {
            facts.model_version = Some(environment.model_version);
            facts.attach(encoding.respond(&environment.state()))
        }
        Err(e) => facts.attach(ApiError::from(e).into_response()),
    }
}

/// `POST /v1/environments/{name}/suggest`.
pub async fn suggest(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(request): ApiJson<SuggestRequest>,
) -> Response {
    let mut facts = RequestFacts {
        batch: Some(request.count),
        ..RequestFacts::default()
    };
    match state.registry().suggest(&name, request).await {
        Ok(answer) => {
            facts.model_version = Some(answer.model_version);
            facts.attach(Json(answer).into_response())
        }
        Err(e) => facts.attach(ApiError::from(e).into_response()),
    }
}

/// Unknown routes: JSON 404 (counted as route `unmatched` by the metrics middleware).
pub async fn not_found(method: Method, uri: Uri) -> ApiError {
    ApiError::RouteNotFound(format!("{method} {}", uri.path()))
}

/// Known routes with another method: JSON 405.
pub async fn method_not_allowed(method: Method) -> ApiError {
    ApiError::MethodNotAllowed(method.to_string())
}
