//! Request extractors whose rejections are [`ApiError`]s, so that every bad request gets a
//! JSON error body (axum's own `Json` and `Path` answer in plain text).
//!
//! [`ApiJson`] is axum's [`Json`](axum::Json) (content type, body limit, syntax errors 400,
//! shape errors 422) with two additions of the contract: the top level must be a JSON object
//! (serde's derived structs would also take an array of the fields), and a refused content type
//! drains the body first, so that a client still uploading gets the 415 and keeps its
//! connection.

use super::error::ApiError;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, FromRequestParts, Path, Request};
use axum::http::{header, request::Parts};
use serde::de::{DeserializeOwned, IgnoredAny, MapAccess, SeqAccess, Unexpected, Visitor};
use serde::{Deserialize, Deserializer};
use std::marker::PhantomData;

/// A JSON object body: `Content-Type: application/json` (or `application/*+json`) required,
/// syntax errors 400, shape errors (types, unknown or missing fields, not an object) 422, over
/// the limit 413.
#[derive(Debug, Clone)]
pub struct ApiJson<T>(pub T);

/// A `T` that only deserializes from a JSON object (a map), never from an array.
struct Object<T>(T);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Object<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ObjectVisitor<T>(PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for ObjectVisitor<T> {
            type Value = T;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<T, A::Error> {
                T::deserialize(serde::de::value::MapAccessDeserializer::new(map))
            }
            // read the array to its end first, so that a syntax error inside it is reported
            // as malformed JSON rather than as the wrong type
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<T, A::Error> {
                while seq.next_element::<IgnoredAny>()?.is_some() {}
                Err(serde::de::Error::invalid_type(Unexpected::Seq, &self))
            }
        }
        deserializer
            .deserialize_any(ObjectVisitor(PhantomData))
            .map(Object)
    }
}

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

/// The error for a rejection of axum's JSON extractor; `limit` is the configured body limit.
fn json_rejection(rejection: JsonRejection, limit: usize) -> ApiError {
    match rejection {
        JsonRejection::JsonDataError(e) => ApiError::InvalidBody(e.body_text()),
        JsonRejection::JsonSyntaxError(e) => ApiError::MalformedJson(e.body_text()),
        JsonRejection::MissingJsonContentType(e) => ApiError::UnsupportedMediaType(e.body_text()),
        JsonRejection::BytesRejection(e) if e.status().as_u16() == 413 => {
            ApiError::BodyTooLarge(limit)
        }
        // axum's rejection enum is non-exhaustive: anything else failed to read the body
        other => ApiError::MalformedJson(other.body_text()),
    }
}

impl<T, S> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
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
        match axum::Json::<Object<T>>::from_request(request, state).await {
            Ok(axum::Json(Object(value))) => Ok(ApiJson(value)),
            Err(rejection) => Err(json_rejection(rejection, limit)),
        }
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
    use super::*;

    #[test]
    fn json_content_types() {
        assert!(is_json("application/json"));
        assert!(is_json("Application/JSON; charset=utf-8"));
        assert!(is_json("application/merge-patch+json"));
        assert!(!is_json("text/plain"));
        assert!(!is_json("application/jsonx"));
    }

    #[test]
    fn objects_only() {
        #[derive(Deserialize, Debug, PartialEq)]
        struct Pair {
            a: u8,
            b: u8,
        }
        let ok: Object<Pair> = serde_json::from_str(r#"{"a": 1, "b": 2}"#).unwrap();
        assert_eq!(ok.0, Pair { a: 1, b: 2 });
        let e = serde_json::from_str::<Object<Pair>>("[1, 2]")
            .err()
            .unwrap();
        assert!(e.to_string().contains("a JSON object"), "{e}");
        assert!(e.is_data());
    }
}
