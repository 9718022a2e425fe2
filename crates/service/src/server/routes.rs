//! The handlers: thin, they decode, call the [`Registry`](crate::registry::Registry) and
//! encode.

use super::error::ApiError;
use super::extract::{ApiJson, EnvName};
use super::AppState;
use axum::extract::State;
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::Json;
use clearance_api::query::{QueryAnswer, QueryRequest, SamplesRequest};
use clearance_api::state::{EnvironmentList, EnvironmentState};

/// `GET /healthz`: 200 while the process runs.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok"}))
}

/// `GET /readyz`: 200 once every stored environment is loaded, 503 before.
pub async fn readyz(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    if !state.is_ready() {
        return Err(ApiError::NotReady);
    }
    Ok(Json(serde_json::json!({
        "status": "ready",
        "environments": state.registry().list().len(),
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
    Json(EnvironmentList {
        environments: state.registry().list().iter().map(|e| e.state()).collect(),
    })
}

/// `GET /v1/environments/{name}`.
pub async fn get_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
) -> Result<Json<EnvironmentState>, ApiError> {
    clearance_api::names::validate_name(&name).map_err(crate::registry::RegistryError::from)?;
    let environment = state
        .registry()
        .get(&name)
        .ok_or(crate::registry::RegistryError::NotFound(name))?;
    Ok(Json(environment.state()))
}

/// `PUT /v1/environments/{name}`: 201 when created, 200 when replaced.
pub async fn put_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(spec): ApiJson<serde_json::Value>,
) -> Result<Response, ApiError> {
    let (environment, created) = state.registry().put(name, spec).await?;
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
    Ok(response)
}

/// `DELETE /v1/environments/{name}`: 204.
pub async fn delete_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
) -> Result<StatusCode, ApiError> {
    state.registry().delete(name).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// `POST /v1/environments/{name}/query`.
pub async fn query(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(request): ApiJson<QueryRequest>,
) -> Result<Json<QueryAnswer>, ApiError> {
    Ok(Json(state.registry().query(&name, request).await?))
}

/// `POST /v1/environments/{name}/samples`.
pub async fn samples(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    ApiJson(request): ApiJson<SamplesRequest>,
) -> Result<Json<EnvironmentState>, ApiError> {
    let environment = state.registry().append(name, request).await?;
    Ok(Json(environment.state()))
}

/// Unknown routes: JSON 404.
pub async fn not_found(method: Method, uri: Uri) -> ApiError {
    let started = std::time::Instant::now();
    let error = ApiError::RouteNotFound(format!("{method} {}", uri.path()));
    super::middleware::record(
        method.as_str(),
        "unmatched".into(),
        StatusCode::NOT_FOUND,
        started,
    );
    error
}

/// Known routes with another method: JSON 405.
pub async fn method_not_allowed(method: Method) -> ApiError {
    ApiError::MethodNotAllowed(method.to_string())
}
