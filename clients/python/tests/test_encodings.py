"""The client's two body encodings, msgpack (the default) and JSON, against the real server:
the same numbers bit for bit, uploads, errors, gzip."""

from __future__ import annotations

import json
import urllib.request
import uuid

import msgpack
import numpy as np
import pytest

import clearance_client as cc
from clearance_client import Client
from conftest import small_spec

MODES = ("model", "hybrid", "oracle", "exact")


def fresh_name(prefix: str = "enc") -> str:
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def configurations(n: int, dof: int, seed: int = 0) -> np.ndarray:
    """Angles that are multiples of 1/16: their JSON text reads back as the same f64 on any
    parser (the service's JSON parser is best-effort to the last ulp; msgpack is exact)."""
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(n, dof))
    return np.round(q * 16) / 16


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b, np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def test_msgpack_is_the_default_and_json_an_option(server):
    with Client(server.url) as c:
        assert c.encoding == "msgpack"
    with Client(server.url, encoding="json") as c:
        assert c.encoding == "json"
    with pytest.raises(ValueError):
        Client(server.url, encoding="xml")


def test_both_encodings_answer_the_same_bits_in_every_mode(server):
    # two environments of one spec: the simulated sensor's readings follow its seed and the
    # order of calls, so both see the same readings in every mode
    a, b = fresh_name(), fresh_name()
    q = configurations(300, 3, seed=3)
    with Client(server.url, encoding="json") as cj, Client(server.url) as cm:
        cj.create(a, small_spec(dof=3, samples=40))
        cm.create(b, small_spec(dof=3, samples=40))
        for mode in MODES:
            rj = cj.query(a, q, mode=mode, threshold=0.3, gradient=True)
            rm = cm.query(b, q, mode=mode, threshold=0.3, gradient=True)
            assert rj.model_version == rm.model_version
            for key in ("distance", "std", "lower_bound", "gradient", "lower_bound_gradient"):
                x, y = getattr(rj, key), getattr(rm, key)
                assert same_bits(x, y), (mode, key)
                assert y.dtype == np.float64 and y.flags.writeable
            assert rm.gradient.shape == (300, 3)
            assert list(rj.source) == list(rm.source), mode
            if mode == "hybrid":
                assert 0 < int(rm.from_oracle.sum()) < 300
        # without gradients
        rm = cm.query(b, q[:7])
        assert rm.gradient is None and rm.lower_bound_gradient is None and len(rm) == 7
        # the standard library's JSON reads the same numbers as the msgpack answer
        status, ref = server.raw(
            "POST", f"/v1/environments/{b}/query", {"configurations": q.tolist()}
        )
        assert status == 200
        rm = cm.query(b, q)
        for key in ("distance", "std", "lower_bound"):
            assert same_bits(np.asarray(ref[key]), getattr(rm, key)), key
        cm.delete(a)
        cm.delete(b)


def test_msgpack_uploads_answer_the_state(server):
    name = fresh_name()
    with Client(server.url) as c:
        c.create(name, small_spec(dof=2, samples=10))
        q = configurations(6, 2, seed=1)
        readings = c.query(name, q, mode="oracle")
        state = c.upload(name, q, readings.distance)
        assert state["samples"] == 16 and state["model_version"] == 2
        status, reference = server.raw("GET", f"/v1/environments/{name}")
        assert status == 200 and state == reference
        with Client(server.url, encoding="json") as cj:
            assert cj.upload(name, q, readings.distance)["samples"] == 22
        c.delete(name)


def test_errors_are_the_same_in_both_encodings(server):
    name = fresh_name()
    with Client(server.url, encoding="json") as cj, Client(server.url) as cm:
        cj.create(name, small_spec(dof=2, samples=10))
        for c in (cj, cm):
            with pytest.raises(cc.InvalidRequest) as e:
                c.query(name, np.zeros((2, 3)))
            assert e.value.status == 422 and e.value.code == "invalid_configuration"
            with pytest.raises(cc.InvalidRequest) as e:
                c.upload(name, np.zeros((2, 2)), np.ones(3))
            assert e.value.status == 422 and e.value.code == "invalid_samples"
            with pytest.raises(cc.NotFound):
                c.query(fresh_name(), np.zeros((1, 2)))
        # only msgpack can carry a NaN: the service's validation refuses it
        with pytest.raises(cc.InvalidRequest) as e:
            cm.query(name, np.array([[np.nan, 0.0]]))
        assert e.value.status == 422 and e.value.code == "invalid_configuration"
        cm.delete(name)


def test_gzip_with_msgpack(server):
    name = fresh_name()
    q = configurations(500, 2, seed=4)
    with Client(server.url, compress=True) as cz, Client(server.url) as c:
        c.create(name, small_spec(dof=2, samples=20))
        a, b = cz.query(name, q, gradient=True), c.query(name, q, gradient=True)
        assert same_bits(a.distance, b.distance) and same_bits(a.gradient, b.gradient)
        assert cz.upload(name, q[:3], a.distance[:3])["samples"] == 23
        c.delete(name)


def test_the_wire_form_is_documented_tensors(server):
    """What a client without this package sends and reads: msgpack maps, float64 arrays as
    ``{"shape": [...], "data": <little-endian bytes>}``."""
    name = fresh_name()
    with Client(server.url) as c:
        c.create(name, small_spec(dof=2, samples=10))
        q = configurations(4, 2)
        body = msgpack.packb(
            {"configurations": {"shape": [4, 2], "data": q.astype("<f8").tobytes()}}
        )
        request = urllib.request.Request(
            f"{server.url}/v1/environments/{name}/query",
            data=body,
            method="POST",
            headers={"content-type": "application/msgpack", "accept": "application/msgpack"},
        )
        with urllib.request.urlopen(request) as r:
            assert r.headers["content-type"] == "application/msgpack"
            answer = msgpack.unpackb(r.read())
        assert answer["distance"]["shape"] == [4]
        distance = np.frombuffer(answer["distance"]["data"], dtype="<f8")
        assert same_bits(distance, c.query(name, q).distance)
        assert answer["source"] == ["model"] * 4
        # plain arrays are read too
        body = msgpack.packb({"configurations": q.tolist()})
        request = urllib.request.Request(
            f"{server.url}/v1/environments/{name}/query",
            data=body,
            method="POST",
            headers={"content-type": "application/msgpack"},
        )
        with urllib.request.urlopen(request) as r:  # no Accept: JSON
            assert same_bits(np.asarray(json.loads(r.read())["distance"]), distance)
        c.delete(name)


def test_the_timing_example_runs(server):
    """``examples/query_numpy.py`` (the benchmark of BENCHMARKS.md) on a small batch."""
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "query_numpy.py"
    name = fresh_name("example")
    out = subprocess.run(
        [sys.executable, str(example), "--url", server.url, "--env", name, "--n", "20",
         "--repeats", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "x stdlib" in out.stdout and "msgpack" in out.stdout, out.stdout
    with Client(server.url) as c:
        c.delete(name)
