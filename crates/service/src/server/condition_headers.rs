//! The headers of safe retries and concurrency control, read into
//! [`WriteConditions`] and written back: `Idempotency-Key`, `If-Match`, `If-None-Match: *`
//! on writes, `ETag` on environment state, and the answer of a replayed write.

use super::error::ApiError;
use crate::registry::conditions::{Idempotency, IfMatch};
use crate::registry::{Environment, RegistryError, WriteConditions};
use crate::store::receipt::check_key;
use crate::store::Receipt;
use axum::http::{header, HeaderMap, HeaderName, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

/// The header a client sends to make a write safe to retry.
pub const IDEMPOTENCY_KEY: HeaderName = HeaderName::from_static("idempotency-key");

/// The header marking an answer given from a receipt (the write was applied by an earlier
/// attempt with the same key and is not applied again).
pub const IDEMPOTENT_REPLAYED: HeaderName = HeaderName::from_static("idempotent-replayed");

/// One header's text, `None` when absent; a header that is not visible ASCII is a 400.
fn text<'a>(headers: &'a HeaderMap, name: &HeaderName) -> Result<Option<&'a str>, ApiError> {
    let mut values = headers.get_all(name).iter();
    let Some(first) = values.next() else {
        return Ok(None);
    };
    if values.next().is_some() {
        return Err(ApiError::InvalidHeader(format!(
            "{name} was sent more than once"
        )));
    }
    first
        .to_str()
        .map(|t| Some(t.trim()))
        .map_err(|_| ApiError::InvalidHeader(format!("{name} is not visible ASCII")))
}

/// `If-Match`: `*` or a comma-separated list of quoted entity tags (`W/` tags never match:
/// `If-Match` compares strongly).
fn if_match(value: &str) -> Result<IfMatch, ApiError> {
    if value == "*" {
        return Ok(IfMatch::Any);
    }
    let tags: Vec<String> = value
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::to_string)
        .collect();
    let quoted = |t: &String| {
        let t = t.strip_prefix("W/").unwrap_or(t);
        t.len() >= 2 && t.starts_with('"') && t.ends_with('"')
    };
    if tags.is_empty() || !tags.iter().all(quoted) {
        return Err(ApiError::InvalidHeader(format!(
            "If-Match must be * or quoted entity tags such as \"18c1f2a3b4d-3\", got {value:?}"
        )));
    }
    Ok(IfMatch::Tags(tags))
}

/// The conditions of a write from its headers. `fingerprint` identifies the request's
/// content (see [`Receipt::fingerprint`]); it is computed only when a key is sent.
pub fn conditions(
    headers: &HeaderMap,
    fingerprint: impl FnOnce() -> [u8; 32],
) -> Result<WriteConditions, ApiError> {
    let idempotency = match text(headers, &IDEMPOTENCY_KEY)? {
        None => None,
        Some(key) => {
            check_key(key).map_err(RegistryError::InvalidIdempotencyKey)?;
            Some(Idempotency {
                key: key.to_string(),
                fingerprint: fingerprint(),
            })
        }
    };
    let if_match = text(headers, &header::IF_MATCH)?
        .map(if_match)
        .transpose()?;
    let if_none_match_any = match text(headers, &header::IF_NONE_MATCH)? {
        None => false,
        Some("*") => true,
        Some(other) => {
            return Err(ApiError::InvalidHeader(format!(
                "on a write, If-None-Match may only be * (create, never replace), got {other:?}"
            )))
        }
    };
    Ok(WriteConditions {
        idempotency,
        if_match,
        if_none_match_any,
    })
}

/// Whether a `GET`'s `If-None-Match` names the version's entity tag (or is `*`): then the
/// answer is 304 Not Modified. Compared weakly (RFC 9110: a `W/` tag matches its strong
/// twin); a malformed header is ignored, as a cache would.
pub fn not_modified(headers: &HeaderMap, environment: &Environment) -> bool {
    let tag = environment.entity_tag();
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .any(|t| t == "*" || t.strip_prefix("W/").unwrap_or(t) == tag)
}

/// Adds the version's `ETag` to `response`.
pub fn with_entity_tag(mut response: Response, environment: &Environment) -> Response {
    if let Ok(tag) = HeaderValue::from_str(&environment.entity_tag()) {
        response.headers_mut().insert(header::ETAG, tag);
    }
    response
}

/// The answer of a write applied by an earlier attempt with the same key: the status and
/// body it answered then, marked `Idempotent-Replayed: true`.
pub fn replayed(receipt: Receipt) -> Response {
    let status = StatusCode::from_u16(receipt.status).unwrap_or(StatusCode::OK);
    let has_body = !receipt.body.is_empty();
    let mut response = (status, receipt.body).into_response();
    let headers = response.headers_mut();
    if has_body {
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        );
    } else {
        // a replayed 204 is the 204 it replays: no body, so no type
        headers.remove(header::CONTENT_TYPE);
    }
    headers.insert(IDEMPOTENT_REPLAYED, HeaderValue::from_static("true"));
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(*k, HeaderValue::from_static(v));
        }
        h
    }

    #[test]
    fn reads_the_conditions() {
        let none = conditions(&HeaderMap::new(), || unreachable!()).unwrap();
        assert_eq!(none, WriteConditions::default());
        let all = conditions(
            &headers(&[
                ("idempotency-key", "abc-1"),
                ("if-match", "\"1-2\", W/\"1-3\""),
                ("if-none-match", "*"),
            ]),
            || [9; 32],
        )
        .unwrap();
        assert_eq!(all.idempotency.unwrap().fingerprint, [9; 32]);
        assert_eq!(
            all.if_match,
            Some(IfMatch::Tags(vec!["\"1-2\"".into(), "W/\"1-3\"".into()]))
        );
        assert!(all.if_none_match_any);
        assert_eq!(
            conditions(&headers(&[("if-match", "*")]), || [0; 32])
                .unwrap()
                .if_match,
            Some(IfMatch::Any)
        );
    }

    #[test]
    fn refuses_bad_headers() {
        for bad in [
            &[("if-match", "1-2")][..],
            &[("if-match", "")],
            &[("if-none-match", "\"1-2\"")],
            &[("idempotency-key", "a b")],
            &[("idempotency-key", "a"), ("idempotency-key", "b")],
        ] {
            let e = conditions(&headers(bad), || [0; 32]).unwrap_err();
            assert_eq!(
                e.status_and_code().0,
                StatusCode::BAD_REQUEST,
                "{bad:?}: {e}"
            );
        }
    }
}
