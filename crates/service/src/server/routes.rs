//! The handlers: thin, they decode, call the [`Registry`](crate::registry::Registry) and
//! encode.

use super::asynchronous::{self, accepted_state, training_state, wants_async, with_training};
use super::condition_headers::{conditions, not_modified, replayed, with_entity_tag};
use super::error::ApiError;
use super::extract::{ApiJson, Batch, EnvName, SpecJson};
use super::metrics::environments::Operation;
use super::middleware::RequestFacts;
use super::AppState;
use crate::registry::Written;
use crate::store::Receipt;
use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::Json;
use clearance_api::query::{QueryRequest, SamplesRequest, SuggestRequest};
use clearance_api::state::{EnvironmentList, EnvironmentStatus, QuarantinedEnvironment};

/// The fingerprint of a write: its operation, the environment and the decoded body (so that
/// the same content is the same request however it was encoded or compressed).
fn fingerprint<T: serde::Serialize>(operation: &str, name: &str, body: &T) -> [u8; 32] {
    let body = serde_json::to_vec(body).unwrap_or_default();
    Receipt::fingerprint(operation, &[name.as_bytes(), &body])
}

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
    let registry = state.registry();
    let quarantined = registry.quarantine().list();
    let environments: Vec<_> = registry
        .list()
        .iter()
        .map(|e| with_training(e.state(), registry.trainings().get(&e.name).as_ref()))
        .collect();
    let training = registry
        .trainings()
        .all()
        .into_iter()
        .filter(|(name, _)| registry.get(name).is_none())
        .map(|(name, t)| training_state(&name, &t))
        .collect();
    Json(EnvironmentList {
        environments,
        training,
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

/// `GET /v1/environments/{name}`: the served version's state (with a replacement's
/// asynchronous training beside it), or, while no version serves, the training's state.
/// With `If-None-Match` naming the served version's `ETag` (and no training beside it): 304
/// Not Modified, no body.
pub async fn get_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    clearance_api::names::validate_name(&name).map_err(crate::registry::RegistryError::from)?;
    let training = state.registry().trainings().get(&name);
    let environment = match (state.registry().get(&name), &training) {
        (Some(environment), _) => environment,
        (None, Some(t)) => return Ok(Json(training_state(&name, t)).into_response()),
        (None, None) => state.registry().served(&name)?,
    };
    let facts = RequestFacts {
        model_version: Some(environment.model_version),
        ..RequestFacts::default()
    };
    // the tag names the served version; a training beside it changes the state shown
    if training.is_none() && not_modified(&headers, &environment) {
        let response = StatusCode::NOT_MODIFIED.into_response();
        return Ok(facts.attach(with_entity_tag(response, &environment)));
    }
    let shown = with_training(environment.state(), training.as_ref());
    let response = Json(shown).into_response();
    Ok(facts.attach(with_entity_tag(response, &environment)))
}

/// `PUT /v1/environments/{name}`: 201 when created, 200 when replaced; 202 with
/// `Prefer: respond-async` (trained in the background, see
/// [`pending`](crate::registry::pending)); with an
/// `Idempotency-Key`, `If-Match` or `If-None-Match: *` (see [`condition_headers`](super::condition_headers)).
pub async fn put_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    headers: HeaderMap,
    SpecJson(spec): SpecJson,
) -> Response {
    let mut facts = RequestFacts {
        operation: Some(Operation::Put),
        ..RequestFacts::default()
    };
    let asynchronous = wants_async(&headers);
    let operation = if asynchronous { "PUT async" } else { "PUT" };
    let conditions = match conditions(&headers, || fingerprint(operation, &name, &spec)) {
        Ok(c) => c,
        Err(e) => return facts.attach(e.into_response()),
    };
    if asynchronous {
        let body = |a: &crate::registry::pending::Accepted| {
            serde_json::to_vec(&accepted_state(a)).unwrap_or_default()
        };
        return match state
            .registry()
            .put_async(name, spec, conditions, body)
            .await
        {
            Ok(Written::Done(accepted)) => {
                let mut response =
                    (StatusCode::ACCEPTED, Json(accepted_state(&accepted))).into_response();
                let headers = response.headers_mut();
                headers.insert(
                    asynchronous::PREFERENCE_APPLIED,
                    asynchronous::respond_async(),
                );
                if let Ok(location) =
                    HeaderValue::from_str(&format!("/v1/environments/{}", accepted.name))
                {
                    headers.insert(header::LOCATION, location);
                }
                facts.attach(response)
            }
            Ok(Written::Replayed(receipt)) => facts.attach(replayed(receipt)),
            Err(e) => facts.attach(ApiError::from(e).into_response()),
        };
    }
    let (environment, created) = match state.registry().put_with(name, spec, conditions).await {
        Ok(Written::Done(x)) => x,
        Ok(Written::Replayed(receipt)) => return facts.attach(replayed(receipt)),
        Err(e) => return facts.attach(ApiError::from(e).into_response()),
    };
    facts.model_version = Some(environment.model_version);
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    let mut response = with_entity_tag(
        (status, Json(environment.state())).into_response(),
        &environment,
    );
    if created {
        if let Ok(location) =
            HeaderValue::from_str(&format!("/v1/environments/{}", environment.name))
        {
            response.headers_mut().insert(header::LOCATION, location);
        }
    }
    facts.attach(response)
}

/// `DELETE /v1/environments/{name}`: 204; the environment's metrics go with it. With an
/// `Idempotency-Key` or `If-Match` (see [`condition_headers`](super::condition_headers)).
pub async fn delete_environment(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let conditions = conditions(&headers, || fingerprint("DELETE", &name, &()))?;
    match state
        .registry()
        .delete_with(name.clone(), conditions)
        .await?
    {
        Written::Done(()) => {
            state.environment_metrics().remove(&name);
            Ok(StatusCode::NO_CONTENT.into_response())
        }
        Written::Replayed(receipt) => Ok(replayed(receipt)),
    }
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

/// `POST /v1/environments/{name}/samples`: JSON or msgpack both ways ([`Batch`]); with an
/// `Idempotency-Key` or `If-Match` (see [`condition_headers`](super::condition_headers)). A replayed answer
/// is the stored JSON one, whatever the `Accept` of the retry.
pub async fn samples(
    State(state): State<AppState>,
    EnvName(name): EnvName,
    headers: HeaderMap,
    Batch(request, encoding): Batch<SamplesRequest>,
) -> Response {
    let mut facts = RequestFacts {
        batch: Some(request.configurations.len()),
        operation: Some(Operation::Samples),
        ..RequestFacts::default()
    };
    let conditions = match conditions(&headers, || fingerprint("samples", &name, &request)) {
        Ok(c) => c,
        Err(e) => return facts.attach(e.into_response()),
    };
    match state
        .registry()
        .append_with(name, request, conditions)
        .await
    {
        Ok(Written::Done(environment)) => {
            facts.model_version = Some(environment.model_version);
            let response = encoding.respond(&environment.state());
            facts.attach(with_entity_tag(response, &environment))
        }
        Ok(Written::Replayed(receipt)) => facts.attach(replayed(receipt)),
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

/// Whether `path` is under `/v1`, where a configured token is needed for every answer but
/// 401 (unknown routes and wrong methods included: they tell nothing to whoever lacks it).
fn needs_token(state: &AppState, path: &str) -> bool {
    (path == "/v1" || path.starts_with("/v1/")) && state.api_token().is_some()
}

/// Unknown routes: JSON 404 (counted as route `unmatched` by the metrics middleware); under
/// `/v1`, 401 first without the token.
pub async fn not_found(
    State(state): State<AppState>,
    method: Method,
    uri: Uri,
    headers: HeaderMap,
) -> ApiError {
    if needs_token(&state, uri.path()) && !super::middleware::authorized(&state, &headers) {
        return ApiError::Unauthorized;
    }
    ApiError::RouteNotFound(format!("{method} {}", uri.path()))
}

/// Known routes with another method: JSON 405; under `/v1`, 401 first without the token.
pub async fn method_not_allowed(
    State(state): State<AppState>,
    method: Method,
    uri: Uri,
    headers: HeaderMap,
) -> ApiError {
    if needs_token(&state, uri.path()) && !super::middleware::authorized(&state, &headers) {
        return ApiError::Unauthorized;
    }
    ApiError::MethodNotAllowed(method.to_string())
}
