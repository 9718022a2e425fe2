"""The Python client against the real ``clearance serve`` (see conftest.py)."""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pytest

import clearance
import clearance_client as cc
from clearance_client import Client
from conftest import paper_spec_path, small_spec


def fresh_name(prefix: str = "py") -> str:
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def configurations(n: int, dof: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(n, dof))


@pytest.fixture
def client(server):
    with Client(server.url, retries=0) as c:
        yield c


@pytest.fixture
def env(server, client):
    name = fresh_name()
    client.create(name, small_spec(dof=3, samples=40))
    yield name
    try:
        client.delete(name)
    except cc.NotFound:
        pass


# ---------------------------------------------------------------------------------------------
# environments


def test_create_get_list_delete(server, client):
    name = fresh_name()
    state = client.create(name, small_spec(dof=3, samples=30))
    assert state["name"] == name and state["dof"] == 3
    assert state["model_version"] == 1 and state["samples"] == 30
    assert state["spec"]["training"]["samples"] == 30
    status, reference = server.raw("GET", f"/v1/environments/{name}")
    assert status == 200
    assert client.get(name) == reference
    assert name in [e["name"] for e in client.list()]
    # replacing answers the new state
    again = client.create(name, small_spec(dof=2, samples=5))
    assert again["dof"] == 2 and again["samples"] == 5
    client.delete(name)
    assert name not in [e["name"] for e in client.list()]
    with pytest.raises(cc.NotFound) as e:
        client.get(name)
    assert e.value.status == 404 and e.value.code == "environment_not_found"
    assert server.raw("GET", f"/v1/environments/{name}")[0] == 404


def test_create_from_a_file_and_the_contract_names(server):
    name = fresh_name("paper")
    with clearance.Client(server.url) as c:  # the import name of api.md's sketch
        state = c.create_environment(name, paper_spec_path())
        assert state["dof"] == 7 and state["samples"] == 500
        assert c.environment(name)["model_version"] == 1
        assert name in [e["name"] for e in c.environments()]
        c.delete_environment(name)
        with pytest.raises(clearance.ApiError) as e:
            c.environment(name)
    assert isinstance(e.value, clearance.NotFound)


def test_a_panda_from_urdf_with_exact_and_self_distances(server, client):
    import json

    spec = json.loads((paper_spec_path().parent / "panda_environment.json").read_text())
    spec["training"] = {"samples": 20, "seed": 3}
    name = fresh_name("panda")
    state = client.create(name, spec)
    assert state["dof"] == 7 and state["joints"][0] == "panda_joint1"
    ready = np.array([[0, -0.785, 0, -2.356, 0, 1.571, 0.785]] * 2)
    ready[1, 0] = 0.5
    exact = client.query(name, ready, mode="exact", gradient=True, self_distance=True)
    assert exact.self_distance.shape == (2,) and np.all(exact.self_distance > 0)
    assert exact.gradient.shape == (2, 7) and np.all(exact.distance > 0)
    model = client.query(name, ready)
    assert model.self_distance is None and np.all(np.isfinite(model.distance))
    client.delete(name)


# ---------------------------------------------------------------------------------------------
# queries


def reference_query(server, env, q, **options):
    status, answer = server.raw(
        "POST", f"/v1/environments/{env}/query", {"configurations": q.tolist(), **options}
    )
    assert status == 200, answer
    return answer


@pytest.mark.parametrize("mode", ["model", "exact"])
def test_query_equals_the_json_api(server, client, env, mode):
    q = configurations(257, 3, seed=1)
    a = client.query(env, q, mode=mode, confidence=0.9)
    ref = reference_query(server, env, q, mode=mode, confidence=0.9)
    assert len(a) == 257 and a.model_version == ref["model_version"] == 1
    for key in ("distance", "std", "lower_bound"):
        column = getattr(a, key)
        assert column.dtype == np.float64 and column.shape == (257,)
        # the same JSON numbers, bit for bit
        np.testing.assert_array_equal(column, np.array(ref[key]))
    assert a.source.shape == (257,) and list(a.source) == ref["source"]
    assert a.gradient is None and a.lower_bound_gradient is None
    if mode == "exact":
        assert np.all(a.std == 0)


def test_query_gradients(server, client, env):
    q = configurations(11, 3, seed=2)
    a = client.query(env, q, gradient=True)
    ref = reference_query(server, env, q, gradient=True)
    assert a.gradient.shape == (11, 3) and a.lower_bound_gradient.shape == (11, 3)
    np.testing.assert_array_equal(a.gradient, np.array(ref["gradient"]))
    np.testing.assert_array_equal(a.lower_bound_gradient, np.array(ref["lower_bound_gradient"]))
    # the gradient is the derivative of the distance: a central difference agrees
    h = 1e-5
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        up = client.query(env, q + e).distance
        down = client.query(env, q - e).distance
        np.testing.assert_allclose(a.gradient[:, j], (up - down) / (2 * h), rtol=1e-4, atol=1e-6)


def test_query_accepts_lists_views_and_one_configuration(client, env):
    q = configurations(6, 3, seed=3)
    full = client.query(env, q)
    np.testing.assert_array_equal(client.query(env, q.tolist()).distance, full.distance)
    # a non-contiguous view and float32 are converted, not refused
    wide = np.zeros((6, 6))
    wide[:, ::2] = q
    np.testing.assert_array_equal(client.query(env, wide[:, ::2]).distance, full.distance)
    one = client.query(env, q[0])
    assert one.distance.shape == (1,) and one.distance[0] == full.distance[0]
    with pytest.raises(ValueError):
        client.query(env, np.zeros((2, 3, 1)))
    with pytest.raises(ValueError):
        client.query(env, q, mode="fast")


def test_hybrid_answers_near_the_obstacle_from_the_sensor(client, env):
    straight = np.zeros((1, 3))  # penetrates the obstacle
    folded = np.array([[np.pi * 0.9, 0.0, 0.0]])  # far from it
    a = client.query(env, np.vstack([straight, folded]), mode="hybrid", threshold=0.2)
    assert list(a.source) == ["oracle", "model"]
    assert list(a.from_oracle) == [True, False]
    assert a.distance[0] < 0


def test_upload_raises_the_version(server, client, env):
    before = client.get(env)
    q = configurations(8, 3, seed=4)
    d = client.query(env, q, mode="exact").distance
    state = client.upload(env, q, d)
    assert state["model_version"] == before["model_version"] + 1
    assert state["samples"] == before["samples"] + 8
    assert client.query(env, q).model_version == state["model_version"]
    refit = client.upload(env, q[:2], d[:2], refit=True)
    assert refit["model_version"] == state["model_version"] + 1
    assert server.raw("GET", f"/v1/environments/{env}")[1]["samples"] == before["samples"] + 10


def test_suggest_answers_labelable_configurations(client, env):
    q = client.suggest(env, 6, near=0.2)
    assert q.shape == (6, 3) and q.dtype == np.float64
    assert np.all(np.abs(q) <= np.pi)
    assert np.array_equal(q, client.suggest(env, 6, near=0.2)), "deterministic per version"
    d = client.query(env, q, mode="oracle").distance
    state = client.upload(env, q, d)
    assert state["samples_from_queries"] == 0
    with pytest.raises(cc.InvalidRequest) as e:
        client.suggest(env, 0)
    assert e.value.status == 422


# ---------------------------------------------------------------------------------------------
# errors, each from a real bad request


def test_errors_are_typed_and_keep_code_and_message(server, client, env):
    with pytest.raises(cc.NotFound) as e:
        client.query("no-such-env", np.zeros((1, 3)))
    assert (e.value.status, e.value.code) == (404, "environment_not_found")
    assert "no-such-env" in e.value.message
    assert isinstance(e.value, cc.ApiError) and isinstance(e.value, cc.ClearanceError)

    with pytest.raises(cc.NotFound) as e:
        client.delete("no-such-env")
    assert e.value.code == "environment_not_found"

    # wrong length of the configurations: 422
    with pytest.raises(cc.InvalidRequest) as e:
        client.query(env, np.zeros((2, 5)))
    assert e.value.status == 422 and e.value.code == "invalid_configuration"
    # a non-finite number: msgpack (the default) carries the NaN and the service's validation
    # refuses it (invalid_configuration); in JSON orjson writes null (invalid_body)
    with pytest.raises(cc.InvalidRequest) as e:
        client.query(env, np.array([[np.nan, 0.0, 0.0]]))
    assert client.encoding == "msgpack"
    assert e.value.status == 422 and e.value.code == "invalid_configuration"
    with Client(server.url, retries=0, encoding="json") as cj:
        with pytest.raises(cc.InvalidRequest) as e:
            cj.query(env, np.array([[np.nan, 0.0, 0.0]]))
    assert e.value.status == 422 and e.value.code == "invalid_body"
    # a bad option
    with pytest.raises(cc.InvalidRequest) as e:
        client.query(env, np.zeros((1, 3)), confidence=1.5)
    assert e.value.status == 422 and e.value.code == "invalid_argument"
    # a bad name: 400
    with pytest.raises(cc.InvalidRequest) as e:
        client.create("bad name!", small_spec())
    assert e.value.status == 400 and e.value.code == "invalid_name"
    # a bad spec: 422, and nothing stored
    bad = small_spec()
    bad["robot"]["links"] = []
    name = fresh_name()
    with pytest.raises(cc.InvalidRequest) as e:
        client.create(name, bad)
    assert e.value.status == 422 and e.value.code == "invalid_spec" and e.value.message
    with pytest.raises(cc.NotFound):
        client.get(name)
    # lengths of an upload differ
    with pytest.raises(cc.InvalidRequest) as e:
        client.upload(env, np.zeros((3, 3)), np.zeros(2))
    assert e.value.status == 422 and e.value.code == "invalid_samples"
    # more configurations than --max-batch: 413
    with pytest.raises(cc.PayloadTooLarge) as e:
        client.query(env, np.zeros((10001, 3)))
    assert e.value.code == "batch_too_large"
    # the message is in str(e)
    assert "batch_too_large" in str(e.value) and "413" in str(e.value)


def test_unauthorized(start_server):
    s = start_server(token="s3cret")
    with Client(s.url) as anonymous, Client(s.url, token="wrong") as wrong:
        for c in (anonymous, wrong):
            with pytest.raises(cc.Unauthorized) as e:
                c.list()
            assert (e.value.status, e.value.code) == (401, "unauthorized")
    with Client(s.url, token="s3cret") as c:
        assert c.list() == []


def test_oracle_failure_and_timeouts(start_server, tmp_path):
    import socket

    # a port nothing listens on (bound, then closed): the remote sensor is unreachable
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        dead = sock.getsockname()[1]
    s = start_server("--oracle-allow", f"127.0.0.1:{dead}", "--request-timeout-ms", "500")
    with Client(s.url, retries=0) as c:
        spec = small_spec(samples=0)
        spec["oracle"] = {"kind": "http", "url": f"http://127.0.0.1:{dead}/read", "timeout_ms": 500}
        c.create("remote", spec)
        with pytest.raises(cc.OracleError) as e:
            c.query("remote", np.zeros((1, 3)), mode="oracle")
        assert e.value.status == 502 and e.value.code == "oracle_unavailable"
        # exact needs a simulated sensor
        with pytest.raises(cc.InvalidRequest) as e:
            c.query("remote", np.zeros((1, 3)), mode="exact")
        assert e.value.code == "unsupported_by_oracle"
        # a sensor slower than --request-timeout-ms: the service's 504
        c.create("slow", small_spec(samples=0, latency_ms=1500))
        with pytest.raises(cc.Timeout) as e:
            c.query("slow", np.zeros((1, 3)), mode="oracle", oracle_samples=1)
        assert (e.value.status, e.value.code) == (504, "request_timeout")
    # the client's own timeout
    with Client(s.url, retries=0, timeout=0.3) as impatient:
        t0 = time.monotonic()
        with pytest.raises(cc.Timeout) as e:
            impatient.query("slow", np.zeros((1, 3)), mode="oracle", oracle_samples=1)
        assert e.value.status is None and e.value.code == "client_timeout"
        assert time.monotonic() - t0 < 1.2


def test_overload_is_retried_for_queries_and_keyed_writes(start_server):
    """With one permit taken by a slow sensor query, the service sheds the rest with 503
    (after waiting 100 ms for a turn)."""
    s = start_server("--concurrency-limit", "1", "--queue-wait-ms", "100")
    with Client(s.url, retries=0) as setup:
        setup.create("slow", small_spec(samples=0, latency_ms=1500))
        setup.create("fast", small_spec(samples=10))
        samples_before = setup.get("fast")["samples"]

    def hold_the_permit() -> None:
        with Client(s.url, retries=0) as c:
            c.query("slow", np.zeros((1, 3)), mode="oracle", oracle_samples=1)

    holder = threading.Thread(target=hold_the_permit)
    holder.start()
    time.sleep(0.4)  # the holder's request is in the sensor now
    try:
        with Client(s.url, retries=0) as once:
            with pytest.raises(cc.Unavailable) as e:
                once.query("fast", np.zeros((1, 3)))
            assert (e.value.status, e.value.code) == (503, "overloaded")
            assert e.value.retry_after is not None and e.value.retry_after >= 1
        with Client(s.url, retries=0) as once:
            with pytest.raises(cc.Unavailable):
                once.upload("fast", np.zeros((1, 3)), [1.0])  # shed: stored nothing
        with Client(s.url, retries=20, backoff=0.1, max_backoff=1.0) as patient:
            # a query is retried (honouring Retry-After) until the permit is free
            t0 = time.monotonic()
            a = patient.query("fast", np.zeros((1, 3)))
            assert a.distance.shape == (1,)
            assert time.monotonic() - t0 > 0.5
            # so is a write, under its idempotency key: applied once
            state = patient.upload("fast", np.zeros((1, 3)), [1.0])
            assert state["samples"] == samples_before + 1
    finally:
        holder.join()
    with Client(s.url) as c:
        assert c.get("fast")["samples"] == samples_before + 1


# ---------------------------------------------------------------------------------------------
# connections


def test_keep_alive_reuses_one_connection(server, env):
    with Client(server.url, retries=0) as c:
        q = configurations(100, 3)
        for _ in range(5):
            c.query(env, q, gradient=True)
            c.get(env)
        with pytest.raises(cc.NotFound):
            c.get("no-such-env")  # an error answer keeps the connection too
        c.list()
        assert c.connections_opened == 1
    # a second client has its own connection
    with Client(server.url) as other:
        other.list()
        assert other.connections_opened == 1


def test_get_is_retried_across_a_restart(start_server):
    s = start_server()
    with Client(s.url, retries=0) as c:
        c.create("kept", small_spec(samples=12))
    s.stop()
    with Client(s.url, retries=0) as c:
        with pytest.raises(cc.ConnectionFailed) as e:
            c.get("kept")
        assert e.value.status is None and e.value.code == "connection_failed"

    restarted = threading.Event()

    def restart_later() -> None:
        time.sleep(1.0)
        s.start()  # same port, same data directory
        restarted.set()

    thread = threading.Thread(target=restart_later)
    with Client(s.url, retries=30, backoff=0.05, max_backoff=0.3) as c:
        thread.start()
        t0 = time.monotonic()
        state = c.get("kept")  # refused, then (maybe) 503 not_ready, then the answer
        elapsed = time.monotonic() - t0
        thread.join()
    assert restarted.is_set() and elapsed >= 0.9
    assert state["name"] == "kept" and state["samples"] == 12


def test_a_retried_upload_applies_once(server, client, env):
    before = client.get(env)["samples"]
    q = configurations(4, 3, seed=11)
    d = client.query(env, q, mode="exact").distance
    first = client.upload(env, q, d, idempotency_key="py-upload-1")
    again = client.upload(env, q, d, idempotency_key="py-upload-1")
    assert again == first and first["samples"] == before + 4
    assert client.get(env)["samples"] == before + 4
    with pytest.raises(cc.InvalidRequest) as e:
        client.upload(env, q[:2], d[:2], idempotency_key="py-upload-1")
    assert (e.value.status, e.value.code) == (422, "idempotency_key_reused")
    # without a key of the caller's, every call is a new write
    client.upload(env, q, d)
    assert client.get(env)["samples"] == before + 8


def test_a_write_is_retried_across_a_restart_and_applied_once(start_server):
    s = start_server()
    with Client(s.url, retries=0) as c:
        c.create("kept", small_spec(samples=12))
    s.stop()

    def restart_later() -> None:
        time.sleep(1.0)
        s.start()

    thread = threading.Thread(target=restart_later)
    with Client(s.url, retries=30, backoff=0.05, max_backoff=0.3) as c:
        thread.start()
        state = c.upload("kept", np.zeros((2, 3)), [1.0, 1.1])  # refused until it is back
        thread.join()
        assert state["samples"] == 14
        assert c.get("kept")["samples"] == 14


def test_pinned_queries_see_one_model(server, client, env):
    q = configurations(5, 3, seed=12)
    first = client.query(env, q, gradient=True)
    d = client.query(env, q, mode="exact").distance
    client.upload(env, q, d)
    pinned = client.query(env, q, gradient=True, model_version=first.model_version)
    assert pinned.model_version == first.model_version
    np.testing.assert_array_equal(pinned.distance, first.distance)
    np.testing.assert_array_equal(pinned.lower_bound_gradient, first.lower_bound_gradient)
    assert client.query(env, q).model_version == first.model_version + 1
    for i in range(4):  # the service holds 4 versions by default
        client.upload(env, q[:1], d[:1])
    with pytest.raises(cc.Conflict) as e:
        client.query(env, q, model_version=first.model_version)
    assert (e.value.status, e.value.code) == (409, "version_gone")


def test_create_async_then_wait_until_ready(server, client):
    name = fresh_name("async")
    accepted = client.create_async(name, small_spec(dof=3, samples=30))
    assert accepted["status"] == "training" and accepted["name"] == name
    state = client.wait_until_ready(name, timeout=60)
    assert state["status"] == "ready" and state["samples"] == 30
    assert client.query(name, np.zeros((2, 3))).distance.shape == (2,)
    with pytest.raises(cc.InvalidRequest):
        client.create_async(fresh_name("bad"), {"robot": {"links": []}})
    client.delete(name)


def test_a_stopped_server_fails_fast_without_retries(start_server):
    s = start_server()
    url = s.url
    s.stop()
    with Client(url, retries=2, backoff=0.01) as c:
        with pytest.raises(cc.ConnectionFailed):
            c.query("x", np.zeros((1, 3)))
        with pytest.raises(cc.ConnectionFailed):
            c.upload("x", np.zeros((1, 3)), [0.5])
        assert not c.ready()


def test_gzip_both_ways(server, env):
    q = configurations(2000, 3, seed=9)
    with Client(server.url) as plain, Client(server.url, compress=True) as zipped:
        a, b = plain.query(env, q, gradient=True), zipped.query(env, q, gradient=True)
        np.testing.assert_array_equal(a.distance, b.distance)
        np.testing.assert_array_equal(a.gradient, b.gradient)
        # the answer came compressed (urllib3 decoded it) and the request went compressed
        response = zipped._pool.urlopen(
            "GET", "/v1/environments", headers=zipped._headers, preload_content=True
        )
        assert response.headers.get("content-encoding") == "gzip"
        name = fresh_name("gz")
        state = zipped.create(name, small_spec(samples=15))
        assert state["samples"] == 15
        state = zipped.upload(name, q[:100], a.distance[:100])
        assert state["samples"] == 115
        zipped.delete(name)


def test_constructor_checks():
    with pytest.raises(ValueError):
        Client("ftp://example")
    with pytest.raises(ValueError):
        Client("http://127.0.0.1:1", retries=-1)
    assert repr(Client("http://127.0.0.1:1/")) == "Client('http://127.0.0.1:1')"
