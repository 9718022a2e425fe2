//! Request extractors whose rejections are [`ApiError`]s, so that every bad request gets a
//! JSON error body (axum's own `Json` and `Path` answer in plain text).
//!
//! [`ApiJson`] is axum's [`Json`](axum::Json) (content type, body limit, syntax errors 400,
//! shape errors 422) with two additions of the contract: the top level must be a JSON object
//! (serde's derived structs would also take an array of the fields), and a refused content type
//! drains the body first, so that a client still uploading gets the 415 and keeps its
//! connection.
//!
//! [`Batch`] takes the body of the batch routes (`POST .../query`, `POST .../samples`) as JSON
//! (through [`ApiJson`]) or msgpack ([`clearance_api::binary`]) by `Content-Type`, and the
//! answer's [`Encoding`] by `Accept`; [`Encoding::respond`] writes the answer in it.

use super::error::ApiError;
use axum::body::Bytes;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, FromRequestParts, Path, Request};
use axum::http::{header, request::Parts, HeaderMap, HeaderValue};
use axum::response::{IntoResponse, Response};
use clearance_api::binary::{is_msgpack, Binary, DecodeError, MSGPACK};
use clearance_api::limits::{self, DecodeLimits, Exceeded};
use serde::de::{DeserializeOwned, IgnoredAny, MapAccess, SeqAccess, Unexpected, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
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
        let body = JsonBody::from_request(request, state).await?;
        body.parse().map(ApiJson)
    }
}

/// A JSON body read (its content type checked), not yet parsed.
struct JsonBody {
    bytes: Bytes,
    limit: usize,
    limits: DecodeLimits,
}

impl JsonBody {
    async fn from_request<S: Send + Sync>(request: Request, state: &S) -> Result<Self, ApiError> {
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
        let limits = decode_limits(&request);
        let bytes =
            Bytes::from_request(request, state)
                .await
                .map_err(|e| match e.status().as_u16() {
                    413 => ApiError::BodyTooLarge(limit),
                    _ => ApiError::MalformedJson(e.body_text()),
                })?;
        Ok(JsonBody {
            bytes,
            limit,
            limits,
        })
    }

    /// Parses it (synchronously, under its decoding limits): syntax errors 400, shape errors
    /// 422, too many configurations 413.
    fn parse<T: DeserializeOwned>(&self) -> Result<T, ApiError> {
        let (decoded, exceeded) = limits::within_checked(self.limits, || {
            axum::Json::<Object<T>>::from_bytes(&self.bytes)
        });
        match (decoded, exceeded) {
            (Ok(axum::Json(Object(value))), _) => Ok(value),
            (Err(_), Some(Exceeded::Rows(max))) => Err(batch_over(max)),
            (Err(rejection), _) => Err(json_rejection(rejection, self.limit)),
        }
    }
}

/// The error for a body of more than `max` rows: the router's limit is one more than the
/// batch limit (so that a body just over it is counted and answered by the registry).
fn batch_over(max: usize) -> ApiError {
    ApiError::BatchOverLimit(max.saturating_sub(1))
}

/// The decoding limits the router put in the request's extensions (none without them).
fn decode_limits(request: &Request) -> DecodeLimits {
    request
        .extensions()
        .get::<DecodeLimits>()
        .copied()
        .unwrap_or(DecodeLimits::NONE)
}

/// The most JSON values (numbers, strings, arrays, objects, ...) in one spec: more than the
/// largest valid spec holds (1000 obstacles of 256 vertices are about 770,000), few enough
/// that a parsed spec stays within about 32 MiB (a value is 32 bytes) beside its strings.
pub const MAX_SPEC_VALUES: usize = 1 << 20;

thread_local! {
    /// Values a spec being read may still hold; `None` once it had too many.
    static SPEC_VALUES_LEFT: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

/// A spec's JSON (`PUT`), parsed into a [`serde_json::Value`] of at most
/// [`MAX_SPEC_VALUES`] values: a body of `[0,0,0,...]` is two bytes a value and 32 bytes
/// parsed, so it is stopped before it is built. Over the limit: 413 `too_costly`.
#[derive(Debug, Clone)]
pub struct SpecJson(pub serde_json::Value);

impl<S: Send + Sync> FromRequest<S> for SpecJson {
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
        let body = JsonBody::from_request(request, state).await?;
        // the parse is synchronous: the count holds on this thread for exactly that parse
        SPEC_VALUES_LEFT.with(|l| l.set(Some(MAX_SPEC_VALUES)));
        let parsed = body.parse::<BoundedValue>();
        let spent = SPEC_VALUES_LEFT.with(|l| l.replace(None)).is_none();
        match parsed {
            Ok(BoundedValue(value)) => Ok(SpecJson(value)),
            Err(_) if spent => Err(ApiError::SpecTooLarge(MAX_SPEC_VALUES)),
            Err(e) => Err(e),
        }
    }
}

/// A JSON value that counts itself against [`SPEC_VALUES_LEFT`].
struct BoundedValue(serde_json::Value);

fn spend<E: serde::de::Error>() -> Result<(), E> {
    SPEC_VALUES_LEFT.with(|l| match l.get() {
        Some(0) | None => {
            l.set(None);
            Err(E::custom(format!(
                "a spec of more than {MAX_SPEC_VALUES} JSON values"
            )))
        }
        Some(n) => {
            l.set(Some(n - 1));
            Ok(())
        }
    })
}

impl<'de> Deserialize<'de> for BoundedValue {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde_json::Value;
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Value;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("any JSON value")
            }
            fn visit_bool<E: serde::de::Error>(self, v: bool) -> Result<Value, E> {
                spend().map(|()| Value::Bool(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Value, E> {
                spend().map(|()| Value::from(v))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Value, E> {
                spend().map(|()| Value::from(v))
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Value, E> {
                spend().map(|()| Value::from(v))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Value, E> {
                spend().map(|()| Value::String(v.to_string()))
            }
            fn visit_string<E: serde::de::Error>(self, v: String) -> Result<Value, E> {
                spend().map(|()| Value::String(v))
            }
            fn visit_unit<E: serde::de::Error>(self) -> Result<Value, E> {
                spend().map(|()| Value::Null)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
                spend()?;
                let mut items = Vec::new();
                while let Some(BoundedValue(v)) = seq.next_element()? {
                    items.push(v);
                }
                Ok(Value::Array(items))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
                spend()?;
                let mut object = serde_json::Map::new();
                while let Some(key) = map.next_key::<String>()? {
                    spend()?;
                    let BoundedValue(value) = map.next_value()?;
                    object.insert(key, value);
                }
                Ok(Value::Object(object))
            }
        }
        d.deserialize_any(V).map(BoundedValue)
    }
}

/// How a batch route's answer is encoded: chosen by the request's `Accept`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// `application/json` (the default).
    Json,
    /// `application/msgpack`, float64 arrays as tensors of little-endian `bin`.
    Msgpack,
}

/// How well an `Accept` takes one representation: the `q` of its most specific matching
/// range, and that specificity (2 the type itself, 1 `application/*`, 0 `*/*`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Preference {
    q: f32,
    specificity: i8,
}

impl Preference {
    const UNNAMED: Preference = Preference {
        q: 0.0,
        specificity: -1,
    };

    fn consider(&mut self, specificity: i8, q: f32) {
        if specificity > self.specificity || (specificity == self.specificity && q > self.q) {
            *self = Preference { q, specificity };
        }
    }
}

impl Encoding {
    /// The encoding `Accept` asks for: msgpack where it prefers a msgpack type to JSON (a
    /// higher `q`, or the same `q` and named exactly where JSON only matches a wildcard), else
    /// JSON, also for no `Accept`, `*/*` or `application/*`; 406 `not_acceptable` when it
    /// takes neither.
    pub fn from_accept(headers: &HeaderMap) -> Result<Encoding, ApiError> {
        let (mut json, mut msgpack) = (Preference::UNNAMED, Preference::UNNAMED);
        let mut named = false;
        let values = headers.get_all(header::ACCEPT);
        for range in values
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
        {
            let mut parts = range.split(';');
            let essence = parts.next().unwrap_or("").trim().to_ascii_lowercase();
            if essence.is_empty() {
                continue;
            }
            named = true;
            let q = parts
                .filter_map(|p| p.split_once('='))
                .find(|(k, _)| k.trim().eq_ignore_ascii_case("q"))
                .map_or(1.0, |(_, v)| v.trim().parse::<f32>().unwrap_or(0.0))
                .clamp(0.0, 1.0);
            let wildcard = match essence.as_str() {
                "*/*" => Some(0),
                "application/*" => Some(1),
                _ => None,
            };
            if let Some(specificity) = wildcard {
                json.consider(specificity, q);
                msgpack.consider(specificity, q);
            } else if is_json(&essence) {
                json.consider(2, q);
            } else if is_msgpack(&essence) {
                msgpack.consider(2, q);
            }
        }
        if !named {
            return Ok(Encoding::Json);
        }
        if msgpack.q > 0.0 && (msgpack.q, msgpack.specificity) > (json.q, json.specificity) {
            Ok(Encoding::Msgpack)
        } else if json.q > 0.0 {
            Ok(Encoding::Json)
        } else {
            let accept: Vec<&str> = values.iter().filter_map(|v| v.to_str().ok()).collect();
            Err(ApiError::NotAcceptable(accept.join(", ")))
        }
    }

    /// The 200 answer of `value` in this encoding, with `Vary: Accept`.
    pub fn respond<T: Serialize + Binary>(self, value: &T) -> Response {
        let mut response = match self {
            Encoding::Json => axum::Json(value).into_response(),
            Encoding::Msgpack => match value.to_msgpack() {
                Ok(bytes) => (
                    [(header::CONTENT_TYPE, HeaderValue::from_static(MSGPACK))],
                    bytes,
                )
                    .into_response(),
                Err(e) => ApiError::Internal(e.to_string()).into_response(),
            },
        };
        response
            .headers_mut()
            .append(header::VARY, HeaderValue::from_static("accept"));
        response
    }
}

/// The body of a batch route, JSON or msgpack by `Content-Type`, and the encoding its answer
/// is to have by `Accept`. JSON is read as [`ApiJson`] reads it; msgpack by
/// [`Binary::from_msgpack`]: not msgpack 400 `malformed_body`, the wrong shape 422
/// `invalid_body`, over the limit 413. Another content type is 415 and an `Accept` that takes
/// neither 406, both answered after the body is drained and before any work.
#[derive(Debug, Clone)]
pub struct Batch<T>(pub T, pub Encoding);

impl<T, S> FromRequest<S> for Batch<T>
where
    T: DeserializeOwned + Binary,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
        let content_type = request
            .headers()
            .get(header::CONTENT_TYPE)
            .map(|v| v.to_str().unwrap_or("?").to_string());
        let msgpack = match &content_type {
            Some(ct) if is_json(ct) => Ok(false),
            Some(ct) if is_msgpack(ct) => Ok(true),
            Some(ct) => Err(ApiError::UnsupportedBatchMediaType(format!(", got {ct:?}"))),
            None => Err(ApiError::UnsupportedBatchMediaType(
                ", got no Content-Type".into(),
            )),
        };
        let checked =
            msgpack.and_then(|m| Encoding::from_accept(request.headers()).map(|e| (m, e)));
        let (msgpack, encoding) = match checked {
            Ok(x) => x,
            Err(e) => {
                discard_body(request).await;
                return Err(e);
            }
        };
        if !msgpack {
            let ApiJson(value) = ApiJson::<T>::from_request(request, state).await?;
            return Ok(Batch(value, encoding));
        }
        let limit = request.extensions().get::<BodyLimit>().map_or(0, |l| l.0);
        let limits = decode_limits(&request);
        let bytes =
            Bytes::from_request(request, state)
                .await
                .map_err(|e| match e.status().as_u16() {
                    413 => ApiError::BodyTooLarge(limit),
                    _ => ApiError::MalformedBody(e.body_text()),
                })?;
        match limits::within_checked(limits, || T::from_msgpack(&bytes)) {
            (Ok(value), _) => Ok(Batch(value, encoding)),
            (Err(_), Some(Exceeded::Rows(max))) => Err(batch_over(max)),
            (Err(DecodeError::Malformed(m)), _) => Err(ApiError::MalformedBody(m)),
            (Err(DecodeError::Invalid(m)), _) => Err(ApiError::InvalidBody(m)),
        }
    }
}

/// Reads and drops what the client is still sending, up to the body limit, so that an answer
/// given before the body was needed (401, 415, 503) reaches a client that is still uploading,
/// and the connection stays usable; nothing of it is kept ([`super::bodies::drain`]).
pub async fn discard_body(request: Request) {
    let limit = request.extensions().get::<BodyLimit>().map_or(0, |l| l.0);
    super::bodies::drain(request.into_body(), limit).await;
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
    use clearance_api::error::ErrorCode;

    #[test]
    fn json_content_types() {
        assert!(is_json("application/json"));
        assert!(is_json("Application/JSON; charset=utf-8"));
        assert!(is_json("application/merge-patch+json"));
        assert!(!is_json("text/plain"));
        assert!(!is_json("application/jsonx"));
    }

    fn accept(values: &[&str]) -> Result<Encoding, ApiError> {
        let mut headers = HeaderMap::new();
        for v in values {
            headers.append(header::ACCEPT, HeaderValue::from_str(v).unwrap());
        }
        Encoding::from_accept(&headers)
    }

    #[test]
    fn accept_negotiation() {
        use Encoding::{Json, Msgpack};
        for (values, expected) in [
            (&[][..], Json),
            (&[""], Json),
            (&["*/*"], Json),
            (&["application/*"], Json),
            (&["application/json"], Json),
            (&["application/msgpack"], Msgpack),
            (&["application/x-msgpack"], Msgpack),
            (&["Application/Vnd.Msgpack; q=0.8"], Msgpack),
            (&["application/msgpack, application/json;q=0.5"], Msgpack),
            (&["application/json, application/msgpack"], Json),
            (&["application/msgpack;q=0.5, application/json"], Json),
            (&["application/msgpack, */*"], Msgpack),
            (&["application/msgpack;q=0.2, */*;q=0.1"], Msgpack),
            (&["text/html", "application/msgpack"], Msgpack),
            (&["text/html, */*;q=0.1"], Json),
            (&["application/json;q=0, application/msgpack"], Msgpack),
        ] {
            assert_eq!(accept(values).unwrap(), expected, "{values:?}");
        }
        for values in [
            &["text/html"][..],
            &["application/json;q=0"],
            &["application/msgpack;q=0, application/json;q=0"],
            &["*/*;q=0"],
            &["image/*"],
        ] {
            let e = accept(values).unwrap_err();
            assert_eq!(e.code(), ErrorCode::NotAcceptable, "{values:?}");
        }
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
