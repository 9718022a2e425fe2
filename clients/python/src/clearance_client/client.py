"""The HTTP client of the clearance service (``Client``) and its query answer
(``QueryResult``)."""

from __future__ import annotations

import gzip
import os
import random
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple, Union
from urllib.parse import quote

import msgpack
import numpy as np
import orjson
import urllib3
from urllib3.exceptions import (
    ConnectTimeoutError,
    HTTPError,
    ProtocolError,
    ReadTimeoutError,
)

from . import __version__
from .errors import (
    ClearanceError,
    ConnectionFailed,
    Timeout,
    TrainingFailed,
    error_from_response,
)

__all__ = ["Client", "QueryResult", "MODES", "ENCODINGS"]

#: The query modes of the service.
MODES = ("model", "hybrid", "oracle", "exact")

_JSON = "application/json"
_MSGPACK = "application/msgpack"
#: What a msgpack client accepts: msgpack first; error bodies are JSON.
_ACCEPT_MSGPACK = "application/msgpack, application/json;q=0.5"
_MSGPACK_TYPES = ("application/msgpack", "application/x-msgpack", "application/vnd.msgpack")
_NUMPY = orjson.OPT_SERIALIZE_NUMPY

#: The encodings of query and upload bodies.
ENCODINGS = ("msgpack", "json")

Spec = Union[Dict[str, Any], str, "os.PathLike[str]"]


@dataclass(frozen=True)
class QueryResult:
    """The columnar answer of a query, one entry per configuration, in request order.

    Attributes:
        model_version: the model version every entry came from.
        distance: ``(n,)`` float64, the distance estimates (posterior mean, or the averaged
            sensor readings where ``source == "oracle"``, or the exact distance).
        std: ``(n,)`` float64, their standard deviations.
        lower_bound: ``(n,)`` float64, the calibrated lower bounds at the query's confidence.
        source: ``(n,)`` str, ``"model"`` or ``"oracle"`` (who answered each entry).
        gradient: ``(n, dof)`` float64, d distance / dq, when the query asked for gradients;
            else ``None``.
        lower_bound_gradient: ``(n, dof)`` float64, d lower_bound / dq, when the query asked
            for gradients (API v1.1); else ``None``.
        self_distance: ``(n,)`` float64, the robot's exact distance to itself, when the
            query asked for it (API v1.2, robots given by URDF); else ``None``.
    """

    model_version: int
    distance: np.ndarray
    std: np.ndarray
    lower_bound: np.ndarray
    source: np.ndarray
    gradient: Optional[np.ndarray] = None
    lower_bound_gradient: Optional[np.ndarray] = None
    self_distance: Optional[np.ndarray] = None

    def __len__(self) -> int:
        """The number of configurations answered."""
        return int(self.distance.shape[0])

    @property
    def from_oracle(self) -> np.ndarray:
        """``(n,)`` bool, True where the sensor answered."""
        return self.source == "oracle"

    @classmethod
    def from_json(cls, answer: Dict[str, Any], dof: int) -> "QueryResult":
        """Builds the result from the service's decoded answer, JSON or msgpack (whose
        float64 arrays are tensors ``{"shape": [...], "data": bin}``, read with
        ``np.frombuffer``).

        Args:
            answer: the decoded body of ``POST .../query``.
            dof: the configurations' length, the gradients' second dimension (used for the
                shape of an empty answer).
        """

        def column(key: str) -> np.ndarray:
            return _array(answer[key], (-1,))

        def matrix(key: str) -> Optional[np.ndarray]:
            value = answer.get(key)
            if value is None:
                return None
            return _array(value, (-1, dof))

        return cls(
            model_version=int(answer["model_version"]),
            distance=column("distance"),
            std=column("std"),
            lower_bound=column("lower_bound"),
            source=np.asarray(answer["source"], dtype=str),
            gradient=matrix("gradient"),
            lower_bound_gradient=matrix("lower_bound_gradient"),
            self_distance=None if answer.get("self_distance") is None else column("self_distance"),
        )


def _tensor(array: np.ndarray) -> Dict[str, Any]:
    """The msgpack tensor of a float64 array: its shape and its little-endian bytes."""
    array = np.ascontiguousarray(array, dtype="<f8")
    return {"shape": list(array.shape), "data": array.tobytes()}


def _array(value: Any, shape: Tuple[int, ...]) -> np.ndarray:
    """A (writable) float64 array from a msgpack tensor, or from a JSON array, of ``shape``
    (``-1``: as many as there are)."""
    if isinstance(value, dict):
        data = np.frombuffer(value["data"], dtype="<f8")
        if len(shape) == 2 and data.size == 0:  # [0, 0] from the service: no rows
            return np.empty((0, shape[1]), dtype=np.float64)
        return data.reshape(tuple(value["shape"])).astype(np.float64, copy=True)
    array = np.asarray(value, dtype=np.float64)
    if array.size == 0:
        return np.empty(tuple(0 if d == -1 else d for d in shape), dtype=np.float64)
    return array.reshape(shape)


def _counting(base: type) -> type:
    """A subclass of the connection class ``base`` that counts the TCP connections it opens
    (urllib3 reconnects a dropped connection in place, so its pool's ``num_connections``
    does not count reconnections)."""
    lock = threading.Lock()

    class Counting(base):  # type: ignore[misc, valid-type]
        opened = 0

        def connect(self) -> None:
            super().connect()
            with lock:
                Counting.opened += 1

    return Counting


def _spec_body(spec: Spec) -> bytes:
    """A spec's JSON body: a dict encoded, or a JSON file's bytes as they are."""
    if isinstance(spec, dict):
        return orjson.dumps(spec, option=_NUMPY)
    with open(os.fspath(spec), "rb") as f:
        return f.read()


def _configurations(q: Any, what: str = "q") -> np.ndarray:
    """``q`` as a C-contiguous native float64 ``(n, dof)`` array (a 1-D array is one
    configuration)."""
    array = np.ascontiguousarray(q, dtype=np.float64)
    if array.ndim == 1:
        array = array.reshape(1, -1)
    if array.ndim != 2:
        raise ValueError(f"{what} must be an (n, dof) array, got shape {array.shape}")
    return array


class Client:
    """A client of one clearance service, safe to share between threads.

    Connections are kept alive and reused (a pool of ``pool_size`` per client). Queries and
    uploads travel as msgpack by default (``encoding="msgpack"``): configurations, distances
    and every float64 answer column are sent as their little-endian bytes and read back with
    ``np.frombuffer``, bit for bit the numbers of the JSON encoding without printing or parsing
    them. ``encoding="json"`` sends and asks for JSON instead (orjson straight from and to numpy
    arrays), as do every other request.

    Retries: a request is sent again, with exponential backoff and jitter (honouring
    ``Retry-After``), up to ``retries`` times, when the service answers 503 (``overloaded``,
    ``not_ready``, ...: it did no work), or the connection fails or breaks before an answer.
    Queries and ``GET`` change nothing stored, so that is always safe. Every write (``PUT``,
    ``DELETE``, ``POST .../samples``) carries a fresh ``Idempotency-Key`` (a UUID, the same
    for all its tries), so it is safe too: the service applies a write once, and answers a
    retry of a write it already applied with the first answer (``Idempotent-Replayed``). A
    write is also retried after a 504 ``request_timeout`` (the service stored nothing) and
    after a client-side timeout (the retry waits for the first try's outcome).

    Args:
        base_url: the service, e.g. ``"http://127.0.0.1:8080"`` (a path prefix is kept).
        token: the bearer token (``--api-token`` of the service), or ``None``.
        timeout: seconds to wait for an answer (a PUT trains its model before answering: give
            it time). Connecting waits at most ``min(timeout, 10)`` seconds.
        retries: how many times a request may be sent again (0: never).
        backoff: the first retry's delay in seconds; it doubles with every retry.
        max_backoff: the longest delay between two tries, in seconds.
        pool_size: connections kept alive for reuse.
        compress: ask for gzip answers (``Accept-Encoding: gzip``) and send request bodies
            over 1 KiB gzip-compressed (``Content-Encoding: gzip``). Worth it over slow
            networks; on a fast link it costs more CPU than it saves time.
        encoding: ``"msgpack"`` (the default) or ``"json"``: the body encoding of
            :meth:`query` and :meth:`upload` and of their answers.

    Use it as a context manager, or call :meth:`close`, to close the connections.
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8080",
        token: Optional[str] = None,
        timeout: float = 120.0,
        retries: int = 3,
        backoff: float = 0.1,
        max_backoff: float = 5.0,
        pool_size: int = 4,
        compress: bool = False,
        encoding: str = "msgpack",
    ) -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
        self.encoding = encoding
        url = urllib3.util.parse_url(base_url)
        if url.scheme not in ("http", "https") or not url.host:
            raise ValueError(f"base_url must be http(s)://HOST[:PORT][/PREFIX], got {base_url!r}")
        if retries < 0 or timeout <= 0 or backoff < 0 or max_backoff < 0:
            raise ValueError("retries, backoff and max_backoff must be >= 0 and timeout > 0")
        self.base_url = base_url.rstrip("/")
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self._prefix = (url.path or "").rstrip("/")
        self._headers = {
            "accept": _JSON,
            "user-agent": f"clearance-client-python/{__version__}",
        }
        self.compress = bool(compress)
        if self.compress:
            self._headers["accept-encoding"] = "gzip"
        if token:
            self._headers["authorization"] = f"Bearer {token}"
        pool_class = (
            urllib3.HTTPSConnectionPool if url.scheme == "https" else urllib3.HTTPConnectionPool
        )
        self._pool = pool_class(
            url.host,
            url.port,
            maxsize=pool_size,
            block=False,
            retries=False,
            timeout=urllib3.Timeout(connect=min(self.timeout, 10.0), read=self.timeout),
        )
        self._pool.ConnectionCls = _counting(self._pool.ConnectionCls)

    # ------------------------------------------------------------------------------------
    # plumbing

    def close(self) -> None:
        """Closes the kept-alive connections; the client cannot be used afterwards."""
        self._pool.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.base_url!r})"

    @property
    def connections_opened(self) -> int:
        """How many TCP connections this client has opened so far (keep-alive keeps it at
        one for sequential use)."""
        return int(self._pool.ConnectionCls.opened)

    def _delay(self, attempt: int, retry_after: Optional[float]) -> float:
        delay = min(self.max_backoff, self.backoff * (2**attempt))
        delay *= 0.5 + random.random() / 2  # jitter: clients shed together come back apart
        if retry_after is not None:
            delay = max(delay, min(retry_after, self.max_backoff))
        return delay

    def _request(
        self,
        method: str,
        path: str,
        body: Optional[bytes] = None,
        safe: bool = False,
        key: Optional[str] = None,
        extra: Optional[Dict[str, str]] = None,
        msgpack_body: bool = False,
    ) -> Tuple[int, bytes, bool]:
        """Sends one request (with the retries its kind allows); returns (status, body,
        whether the body is msgpack) of a 2xx answer, raises the typed error otherwise.
        ``safe``: it stores nothing; ``key``: a write's ``Idempotency-Key`` (which makes it
        safe to send again); ``msgpack_body``: the body is msgpack, and a msgpack answer is
        asked for."""
        headers = dict(self._headers)
        if msgpack_body:
            headers["accept"] = _ACCEPT_MSGPACK
        if extra:
            headers.update(extra)
        if key is not None:
            headers["idempotency-key"] = key
        repeatable = safe or key is not None
        if body is not None:
            headers["content-type"] = _MSGPACK if msgpack_body else _JSON
            if self.compress and len(body) > 1024:
                body = gzip.compress(body, compresslevel=1)
                headers["content-encoding"] = "gzip"
        url = self._prefix + path
        attempt = 0
        while True:
            retry_after: Optional[float] = None
            try:
                response = self._pool.urlopen(
                    method,
                    url,
                    body=body,
                    headers=headers,
                    retries=False,
                    redirect=False,
                    assert_same_host=False,
                    preload_content=True,
                )
            except ConnectTimeoutError as e:  # includes NewConnectionError: nothing was sent
                error: ClearanceError = ConnectionFailed(f"{method} {self.base_url}{path}: {e}")
                retryable = True
            except ReadTimeoutError:
                error = Timeout(
                    None,
                    "client_timeout",
                    f"{method} {self.base_url}{path}: no answer within {self.timeout} s",
                )
                # a query is not sent again after the full timeout; a keyed write is (its
                # retry waits for the first try's outcome and answers it)
                retryable = key is not None
            except (ProtocolError, HTTPError, OSError) as e:  # broken after sending
                error = ConnectionFailed(f"{method} {self.base_url}{path}: {e}")
                retryable = repeatable
            else:
                status = response.status
                data = response.data
                if status < 400:
                    content_type = response.headers.get("content-type", "")
                    is_msgpack = content_type.split(";")[0].strip().lower() in _MSGPACK_TYPES
                    return status, data, is_msgpack
                error = error_from_response(status, data, response.headers.get("retry-after"))
                retry_after = getattr(error, "retry_after", None)
                # 503: no work done; a write's 504 request_timeout: nothing stored
                retryable = repeatable and (
                    status == 503 or (key is not None and status == 504 and error.code == "request_timeout")
                )
            if not retryable or attempt >= self.retries:
                raise error
            time.sleep(self._delay(attempt, retry_after))
            attempt += 1

    def _json(
        self,
        method: str,
        path: str,
        body: Optional[bytes] = None,
        safe: bool = False,
        key: Optional[str] = None,
        extra: Optional[Dict[str, str]] = None,
    ) -> Any:
        """A JSON request (no body, or a JSON one); the answer decoded."""
        return self._decoded(*self._request(method, path, body, safe, key, extra))

    def _batch(
        self, path: str, fields: Dict[str, Any], safe: bool, key: Optional[str] = None
    ) -> Any:
        """``POST``s a batch body (numpy arrays among ``fields``) in the client's encoding;
        the answer decoded (msgpack or JSON, by its content type)."""
        if self.encoding == "msgpack":
            body = msgpack.packb(
                {k: _tensor(v) if isinstance(v, np.ndarray) else v for k, v in fields.items()}
            )
            answer = self._request("POST", path, body, safe, key, msgpack_body=True)
            return self._decoded(*answer)
        return self._json("POST", path, orjson.dumps(fields, option=_NUMPY), safe, key)

    @staticmethod
    def _decoded(status: int, data: bytes, is_msgpack: bool) -> Any:
        if not data:
            return None
        return msgpack.unpackb(data) if is_msgpack else orjson.loads(data)

    @staticmethod
    def _key(key: Optional[str]) -> str:
        """A write's idempotency key: the caller's, or a fresh UUID."""
        return key if key is not None else str(uuid.uuid4())

    @staticmethod
    def _env_path(name: str) -> str:
        if not isinstance(name, str):
            raise TypeError(f"environment name must be a str, got {type(name).__name__}")
        # quoted whole: a name the service refuses reaches it and gets its 400 invalid_name
        return "/v1/environments/" + quote(name, safe="")

    # ------------------------------------------------------------------------------------
    # operations

    def ready(self) -> bool:
        """Whether ``GET /readyz`` answers 200 (every stored model loaded, not draining).
        Not retried; a connection failure is ``False``."""
        try:
            self._request("GET", "/readyz", safe=False)
            return True
        except ClearanceError:
            return False

    def create(self, name: str, spec: Spec, idempotency_key: Optional[str] = None) -> Dict[str, Any]:
        """Creates (or replaces) an environment and trains its first model:
        ``PUT /v1/environments/{name}``. Retried safely (an ``Idempotency-Key``).

        Args:
            name: 1-64 of ``[A-Za-z0-9_.-]``.
            spec: the environment spec as a dict (see the service's ``proto/openapi.yaml``),
                or the path of a JSON file holding it (sent as it is).
            idempotency_key: the write's key (default: a fresh UUID). Pass your own to make
                the write safe to repeat across processes, e.g. after a crash.

        Returns:
            The environment's state (``name``, ``dof``, ``model_version``, ``samples``,
            ``kernel``, ``hyperparameters``, ``spec``, ...).

        Raises:
            InvalidRequest: a bad name (400) or spec (422, ``invalid_spec``/``invalid_obstacle``).
        """
        body = _spec_body(spec)
        return self._json("PUT", self._env_path(name), body, key=self._key(idempotency_key))

    def get(self, name: str) -> Dict[str, Any]:
        """The environment's state: ``GET /v1/environments/{name}``.

        Raises:
            NotFound: no such environment.
        """
        return self._json("GET", self._env_path(name), safe=True)

    def list(self) -> List[Dict[str, Any]]:
        """Every environment's state, by name: ``GET /v1/environments``."""
        return self._json("GET", "/v1/environments", safe=True)["environments"]

    def delete(self, name: str, idempotency_key: Optional[str] = None) -> None:
        """Deletes an environment, its samples and models: ``DELETE /v1/environments/{name}``.
        Retried safely (an ``Idempotency-Key``: a retry after a lost answer succeeds too).

        Raises:
            NotFound: no such environment.
        """
        self._request("DELETE", self._env_path(name), key=self._key(idempotency_key))

    def query(
        self,
        env: str,
        q: Any,
        mode: str = "model",
        confidence: float = 0.95,
        threshold: float = 0.0,
        oracle_samples: int = 5,
        gradient: bool = False,
        model_version: Optional[int] = None,
        self_distance: bool = False,
    ) -> QueryResult:
        """Distances, standard deviations and lower bounds of a batch of configurations:
        ``POST /v1/environments/{env}/query``. Retried like a ``GET`` (it stores nothing).

        Args:
            env: the environment's name.
            q: ``(n, dof)`` joint angles (array-like; a 1-D array is one configuration);
                ``1 <= n <=`` the service's ``--max-batch`` (default 10000).
            mode: ``"model"`` (the posterior), ``"hybrid"`` (the model where its lower bound
                is >= ``threshold``, the sensor elsewhere), ``"oracle"`` (the sensor) or
                ``"exact"`` (the noise-free distance; simulated sensors only).
            confidence: the lower bound's one-sided confidence, in (0, 1).
            threshold: the hybrid mode's threshold on the lower bound.
            oracle_samples: sensor readings averaged per sensor answer.
            gradient: also return ``gradient`` and ``lower_bound_gradient``, ``(n, dof)``.
            model_version: answer from this (pinned) model version, e.g. the
                ``model_version`` of an earlier answer, so that an optimiser's iterations see
                one model while uploads arrive; ``None``: the current version.
            self_distance: also return ``self_distance``, ``(n,)``: the robot's exact
                distance to itself (API v1.2; robots given by URDF only).

        Returns:
            A :class:`QueryResult` of numpy arrays.

        Raises:
            InvalidRequest: wrong lengths, non-finite values (``invalid_body`` /
                ``invalid_configuration``), bad options (``invalid_argument``).
            NotFound: no such environment.
            PayloadTooLarge: more configurations than the service's ``--max-batch``.
            OracleError, Timeout: the sensor failed or was too slow.
            Conflict: ``model_version`` is no longer held by the service (409
                ``version_gone``).
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        configurations = _configurations(q)
        fields: Dict[str, Any] = {
            "configurations": configurations,
            "mode": mode,
            "confidence": float(confidence),
            "threshold": float(threshold),
            "oracle_samples": int(oracle_samples),
            "gradient": bool(gradient),
        }
        if model_version is not None:
            fields["model_version"] = int(model_version)
        if self_distance:
            fields["self_distance"] = True
        answer = self._batch(self._env_path(env) + "/query", fields, safe=True)
        return QueryResult.from_json(answer, configurations.shape[1])

    def upload(
        self,
        env: str,
        q: Any,
        d: Any,
        refit: bool = False,
        idempotency_key: Optional[str] = None,
    ) -> Dict[str, Any]:
        """Appends measured samples and updates the model:
        ``POST /v1/environments/{env}/samples``. Answers once the samples are durable and the
        new model serves; its ``model_version`` is one higher.

        Retried safely: the upload carries an ``Idempotency-Key``, so a retry after a lost
        answer, a broken connection or a timeout adds the samples once.

        Args:
            env: the environment's name.
            q: ``(n, dof)`` configurations.
            d: ``(n,)`` measured distances.
            refit: fit the hyperparameters again on every kept sample.
            idempotency_key: the write's key (default: a fresh UUID); the same key with
                other samples is refused (``idempotency_key_reused``).

        Returns:
            The environment's new state.

        Raises:
            InvalidRequest: lengths differ, non-finite or out-of-range values
                (``invalid_samples`` / ``invalid_body``).
            NotFound: no such environment.
        """
        configurations = _configurations(q)
        distances = np.ascontiguousarray(d, dtype=np.float64).reshape(-1)
        fields = {"configurations": configurations, "distances": distances, "refit": bool(refit)}
        return self._batch(
            self._env_path(env) + "/samples", fields, safe=False, key=self._key(idempotency_key)
        )

    def suggest(self, env: str, count: int, near: Optional[float] = None) -> np.ndarray:
        """Configurations the model would most like labelled:
        ``POST /v1/environments/{env}/suggest``. Label them with your sensor and
        :meth:`upload` them.

        Args:
            env: the environment's name.
            count: how many (1 to the server's batch limit).
            near: the clearance that matters (configurations whose 95% lower bound is closest
                to it come first); ``None``: the collision boundary.

        Returns:
            A ``(count, dof)`` array: the half the model ranked first, then uniform draws.

        Raises:
            InvalidRequest: ``count`` or ``near`` out of range (``invalid_argument``).
            NotFound: no such environment.
        """
        body: Dict[str, Any] = {"count": int(count)}
        if near is not None:
            body["near"] = float(near)
        answer = self._json(
            "POST", self._env_path(env) + "/suggest", orjson.dumps(body), safe=True
        )
        return np.asarray(answer["configurations"], dtype=np.float64).reshape(int(count), -1)

    def create_async(
        self, name: str, spec: Spec, idempotency_key: Optional[str] = None
    ) -> Dict[str, Any]:
        """Accepts an environment and trains it in the background: ``PUT`` with
        ``Prefer: respond-async``. Answers at once (202) with the state
        ``{"name", "status": "training", "training": {"accepted_at"}, "spec"}``; follow it
        with :meth:`wait_until_ready`. The accepted training survives a restart of the
        service; a later :meth:`create` or :meth:`delete` of the name wins over it.

        Raises:
            InvalidRequest: a bad name or spec, refused before anything is accepted.
        """
        body = _spec_body(spec)
        return self._json(
            "PUT",
            self._env_path(name),
            body,
            key=self._key(idempotency_key),
            extra={"prefer": "respond-async"},
        )

    def wait_until_ready(
        self, name: str, timeout: float = 600.0, poll: float = 0.2
    ) -> Dict[str, Any]:
        """Polls the state of ``name`` until its status is ``ready`` and returns it.

        Raises:
            TrainingFailed: the asynchronous training failed (``.code`` and ``.message`` are
                the error the synchronous ``PUT`` would have answered).
            Timeout: not ready within ``timeout`` seconds (code ``client_timeout``).
        """
        deadline = time.monotonic() + timeout
        while True:
            state = self.get(name)
            status = state.get("status")
            if status == "ready":
                return state
            if status == "failed":
                error = (state.get("training") or {}).get("error") or {}
                raise TrainingFailed(
                    None,
                    str(error.get("code") or "training_failed"),
                    str(error.get("message") or f"the training of {name!r} failed"),
                )
            if time.monotonic() >= deadline:
                raise Timeout(
                    None, "client_timeout", f"{name!r} not ready within {timeout} s ({status})"
                )
            time.sleep(poll)

    # the names of the contract's sketch (api.md, v1.1)
    def create_environment(self, name: str, spec: Spec) -> Dict[str, Any]:
        """Same as :meth:`create`."""
        return self.create(name, spec)

    def environment(self, name: str) -> Dict[str, Any]:
        """Same as :meth:`get`."""
        return self.get(name)

    def environments(self) -> List[Dict[str, Any]]:
        """Same as :meth:`list`."""
        return self.list()

    def delete_environment(self, name: str) -> None:
        """Same as :meth:`delete`."""
        self.delete(name)
