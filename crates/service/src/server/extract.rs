//! Request extractors whose rejections are [`ApiError`]s, so that every bad request gets a
//! JSON error body (axum's own `Json` and `Path` answer in plain text).

use super::error::ApiError;
use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Path, Request};
use axum::http::{header, request::Parts, StatusCode};
use serde::de::DeserializeOwned;

/// A JSON body: `Content-Type: application/json` (or `application/*+json`) required, syntax
/// errors 400, shape errors (types, unknown or missing fields) 422, over the limit 413.
#[derive(Debug, Clone)]
pub struct ApiJson<T>(pub T);

fn is_json(content_type: &str) -> bool {
    let essence = content_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"))
}

/// Reads a JSON body: the content type, the size limit, and a JSON object at the top (every
/// body of the API is an object; serde's derived structs would also take an array).
async fn json_body<S: Send + Sync>(request: Request, state: &S) -> Result<Bytes, ApiError> {
    let content_type = request
        .headers()
        .get(header::CONTENT_TYPE)
        .map(|v| v.to_str().unwrap_or("?").to_string());
    let refusal = match content_type {
        Some(ct) if is_json(&ct) => None,
        Some(ct) => Some(format!(", got {ct:?}")),
        None => Some(", got no Content-Type".into()),
    };
    if let Some(got) = refusal {
        discard_body(request).await;
        return Err(ApiError::UnsupportedMediaType(got));
    }
    let limit = request.extensions().get::<BodyLimit>().map_or(0, |l| l.0);
    let bytes = Bytes::from_request(request, state)
        .await
        .map_err(|rejection| {
            if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::BodyTooLarge(limit)
            } else {
                ApiError::MalformedJson(rejection.body_text())
            }
        })?;
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    if first != Some(&b'{') {
        // a syntax error is reported as such; valid JSON of another kind is the wrong type
        serde_json::from_slice::<serde::de::IgnoredAny>(&bytes).map_err(json_error)?;
        return Err(ApiError::InvalidBody(
            "the body must be a JSON object".into(),
        ));
    }
    Ok(bytes)
}

fn json_error(e: serde_json::Error) -> ApiError {
    use serde_json::error::Category;
    match e.classify() {
        Category::Data => ApiError::InvalidBody(e.to_string()),
        Category::Syntax | Category::Eof | Category::Io => ApiError::MalformedJson(e.to_string()),
    }
}

impl<T, S> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
        let bytes = json_body(request, state).await?;
        serde_json::from_slice(&bytes)
            .map(ApiJson)
            .map_err(json_error)
    }
}

/// A JSON object body kept as the client's text (checked for syntax), for what is stored as
/// given.
#[derive(Debug, Clone)]
pub struct JsonText(pub String);

impl<S: Send + Sync> FromRequest<S> for JsonText {
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
        let bytes = json_body(request, state).await?;
        serde_json::from_slice::<serde::de::IgnoredAny>(&bytes).map_err(json_error)?;
        String::from_utf8(bytes.to_vec())
            .map(JsonText)
            .map_err(|e| ApiError::MalformedJson(format!("the body is not UTF-8: {e}")))
    }
}

/// Reads and drops what the client is still sending, up to the body limit, so that an answer
/// given before the body was needed (401, 415, 503) reaches a client that is still uploading,
/// and the connection stays usable.
pub async fn discard_body(request: Request) {
    let limit = request.extensions().get::<BodyLimit>().map_or(0, |l| l.0);
    let _ = axum::body::to_bytes(request.into_body(), limit).await;
}

/// The configured body limit, put in the request extensions so that the 413 can say it.
#[derive(Debug, Clone, Copy)]
pub struct BodyLimit(pub usize);

/// The `{name}` path parameter (validated by the registry).
#[derive(Debug, Clone)]
pub struct EnvName(pub String);

impl<S: Send + Sync> FromRequestParts<S> for EnvName {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        Path::<String>::from_request_parts(parts, state)
            .await
            .map(|Path(name)| EnvName(name))
            .map_err(|e| {
                ApiError::Registry(clearance_api::names::InvalidName(e.body_text()).into())
            })
    }
}

#[cfg(test)]
mod tests {
    use super::is_json;

    #[test]
    fn json_content_types() {
        assert!(is_json("application/json"));
        assert!(is_json("Application/JSON; charset=utf-8"));
        assert!(is_json("application/merge-patch+json"));
        assert!(!is_json("text/plain"));
        assert!(!is_json("application/jsonx"));
    }
}
