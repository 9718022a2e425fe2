"""Exceptions of the clearance client.

Every failure the client reports is a :class:`ClearanceError` with three attributes:

``status``
    The HTTP status of the service's answer, or ``None`` when no answer came (the connection
    failed, or the client's own timeout passed).
``code``
    The service's snake_case error code (``environment_not_found``, ``invalid_body``,
    ``overloaded``, ...; every code with its HTTP status is ``ErrorCode`` in
    ``crates/api/src/error.rs``, and ``proto/openapi.yaml`` lists them), or a client-side code (``connection_failed``, ``client_timeout``,
    ``http_<status>`` for an answer without the service's JSON error body).
``message``
    What went wrong and why, as the service said it.

Errors answered by the service are :class:`ApiError` subclasses chosen by status, so a caller
can catch the class of problem (``except NotFound``) or look at ``code`` for the detail.
"""

from __future__ import annotations

from typing import Optional

import orjson

__all__ = [
    "ClearanceError",
    "ApiError",
    "InvalidRequest",
    "Unauthorized",
    "NotFound",
    "Conflict",
    "TrainingFailed",
    "PayloadTooLarge",
    "OracleError",
    "Unavailable",
    "Timeout",
    "ServerError",
    "ConnectionFailed",
    "error_from_response",
]


class ClearanceError(Exception):
    """Base class of every error of the client.

    Attributes:
        status: HTTP status of the answer, ``None`` when there was no answer.
        code: the service's snake_case error code, or a client-side one.
        message: the human-readable reason.
    """

    def __init__(self, status: Optional[int], code: str, message: str) -> None:
        self.status = status
        self.code = code
        self.message = message
        where = f"HTTP {status}" if status is not None else "no answer"
        super().__init__(f"{code} ({where}): {message}")


class ApiError(ClearanceError):
    """The service answered with an error status (4xx or 5xx) and a JSON error body.

    Attributes (besides ``status``, ``code``, ``message``):
        retry_after: the ``Retry-After`` header in seconds, when the service sent one (503).
    """

    def __init__(
        self,
        status: Optional[int],
        code: str,
        message: str,
        retry_after: Optional[float] = None,
    ) -> None:
        super().__init__(status, code, message)
        self.retry_after = retry_after


class InvalidRequest(ApiError):
    """The request was refused as malformed or invalid (400, 405, 415, 422).

    Codes include ``malformed_json``, ``invalid_name``, ``invalid_body``, ``invalid_spec``,
    ``invalid_obstacle``, ``invalid_configuration``, ``invalid_samples``,
    ``invalid_argument``, ``unsupported_by_oracle``, ``numerical_failure``. Nothing was
    stored; sending the same request again fails the same way.
    """


class Unauthorized(ApiError):
    """Missing or wrong bearer token (401 ``unauthorized``): give ``Client(token=...)``."""


class NotFound(ApiError):
    """Unknown environment (404 ``environment_not_found``) or route (404 ``not_found``)."""


class Conflict(ApiError):
    """A conflict with the environment's state: a pinned ``model_version`` the service no
    longer holds (409 ``version_gone``: query the current version), a quarantined
    environment (409 ``environment_quarantined``) or a precondition that failed (412
    ``precondition_failed``: another client wrote first)."""


class PayloadTooLarge(ApiError):
    """Body over ``--body-limit`` (``body_too_large``) or batch over ``--max-batch``
    (``batch_too_large``), 413: split the batch."""


class OracleError(ApiError):
    """The environment's sensor failed (502 ``oracle_unavailable`` /
    ``oracle_bad_response``)."""


class Unavailable(ApiError):
    """The service cannot take the request now (503 ``overloaded`` or ``not_ready``); it did
    no work for it. ``retry_after`` says how long the service asks to wait. Safe requests
    are retried by the client before this is raised."""


class Timeout(ApiError):
    """A deadline passed.

    ``status`` 504: the service's per-request timeout (``request_timeout``; a write that
    timed out stored nothing) or the sensor's (``oracle_timeout``). ``status`` 408: the
    request body did not arrive in time (``body_timeout``). ``status`` ``None``, code
    ``client_timeout``: the client's own ``timeout`` passed before an answer came; the
    service may still complete the request (a write is retried with its idempotency key
    first, so this is raised only once the retries are spent).
    """


class TrainingFailed(ApiError):
    """An asynchronous training (``create_async``) failed; nothing was stored. ``code`` and
    ``message`` are the error the synchronous ``PUT`` would have answered; ``status`` is
    ``None`` (the ``GET`` that saw it succeeded)."""


class ServerError(ApiError):
    """An internal error of the service (500 ``internal``) or another 5xx."""


class ConnectionFailed(ClearanceError):
    """No answer: the connection could not be opened or broke before the answer came
    (code ``connection_failed``), after the retries. A write sent again later with the same
    ``idempotency_key`` is applied at most once."""

    def __init__(self, message: str) -> None:
        super().__init__(None, "connection_failed", message)


_BY_STATUS = {
    400: InvalidRequest,
    401: Unauthorized,
    404: NotFound,
    405: InvalidRequest,
    408: Timeout,
    409: Conflict,
    412: Conflict,
    413: PayloadTooLarge,
    415: InvalidRequest,
    422: InvalidRequest,
    502: OracleError,
    503: Unavailable,
    504: Timeout,
}


def _retry_after(value: Optional[str]) -> Optional[float]:
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        return None  # an HTTP date: not sent by this service


def error_from_response(status: int, body: bytes, retry_after: Optional[str] = None) -> ApiError:
    """Builds the exception for an error answer.

    Args:
        status: the HTTP status (>= 400).
        body: the answer's body; the service's is ``{"error": {"code": ..., "message": ...}}``.
            Anything else (a proxy's HTML page) keeps its text as the message, with the code
            ``http_<status>``.
        retry_after: the ``Retry-After`` header, if any.

    Returns:
        An :class:`ApiError` subclass chosen by status (:class:`ServerError` for other 5xx,
        :class:`InvalidRequest` for other 4xx).
    """
    code, message = f"http_{status}", ""
    try:
        parsed = orjson.loads(body)
        error = parsed.get("error") if isinstance(parsed, dict) else None
        if isinstance(error, dict):
            code = str(error.get("code") or code)
            message = str(error.get("message") or "")
    except orjson.JSONDecodeError:
        pass
    if not message:
        message = body[:500].decode("utf-8", "replace").strip() or f"HTTP {status}"
    cls = _BY_STATUS.get(status)
    if cls is None:
        cls = ServerError if status >= 500 else InvalidRequest
    return cls(status, code, message, retry_after=_retry_after(retry_after))
