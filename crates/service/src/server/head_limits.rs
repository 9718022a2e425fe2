//! Bounds on a request's head, answered in JSON: a URI longer than [`MAX_URI_BYTES`] is 414
//! `uri_too_long`, more than [`MAX_HEADERS`] header fields or more than [`MAX_HEADER_BYTES`]
//! of them is 431 `headers_too_large`.
//!
//! hyper has its own, larger bounds (a URI of 64 KiB, a head of about 400 KiB, and the header
//! count set by [`HYPER_MAX_HEADERS`]): past those it answers 414 / 431 itself, with an empty
//! body, as it does for requests it cannot frame (400). Everything between the two bounds gets
//! the JSON error here.

use super::error::error_response;
use axum::extract::Request;
use axum::middleware::Next;
use axum::response::Response;
use clearance_api::error::ErrorCode;

/// Longest URI (path and query) answered.
pub const MAX_URI_BYTES: usize = 8 * 1024;
/// Most header fields in a request.
pub const MAX_HEADERS: usize = 100;
/// Most bytes of header names and values in a request.
pub const MAX_HEADER_BYTES: usize = 64 * 1024;
/// hyper's own header-count bound (above [`MAX_HEADERS`], so that the JSON answer comes first).
pub const HYPER_MAX_HEADERS: usize = 400;

/// Refuses heads over the bounds.
pub async fn head_limits(request: Request, next: Next) -> Response {
    let uri = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if uri > MAX_URI_BYTES {
        return error_response(
            ErrorCode::UriTooLong,
            &format!("the request URI has {uri} bytes; at most {MAX_URI_BYTES} are accepted"),
        );
    }
    let headers = request.headers();
    let bytes: usize = headers
        .iter()
        .map(|(k, v)| k.as_str().len() + v.len())
        .sum();
    if headers.len() > MAX_HEADERS || bytes > MAX_HEADER_BYTES {
        return error_response(
            ErrorCode::HeadersTooLarge,
            &format!(
                "{} header fields of {bytes} bytes; at most {MAX_HEADERS} fields and \
                 {MAX_HEADER_BYTES} bytes are accepted",
                headers.len()
            ),
        );
    }
    next.run(request).await
}
