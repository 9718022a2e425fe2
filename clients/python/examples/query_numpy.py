"""Query a batch of configurations from numpy, and time the client's two encodings
(msgpack, the default, and ``encoding="json"``) against a plain standard-library client
(urllib + json) on the same batch, in one run.

With the service running (``cargo run --release -- serve``)::

    python clients/python/examples/query_numpy.py --url http://127.0.0.1:8080 --n 10000

creates the paper's environment (``examples/paper_environment.json``) unless it exists, queries
``--n`` random configurations in model mode (mean + std) with the three clients, interleaved,
``--repeats`` times, checks that they got the same numbers, and prints the median end-to-end
times (numpy in, numpy out), their ratios to the standard-library client's, and the server's
share (the ``clearance_http_request_duration_seconds`` sum of ``/metrics`` over the run).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import urllib.request
from pathlib import Path
from typing import Optional

import numpy as np

from clearance_client import Client, NotFound

REPO = Path(__file__).resolve().parents[3]


def stdlib_query(url: str, env: str, q: np.ndarray) -> dict:
    """The 20-line client a new user writes first: ``json`` and ``urllib``, numpy lists."""
    body = json.dumps({"configurations": q.tolist()}).encode()
    request = urllib.request.Request(
        f"{url}/v1/environments/{env}/query",
        data=body,
        method="POST",
        headers={"content-type": "application/json"},
    )
    with urllib.request.urlopen(request) as r:
        answer = json.loads(r.read())
    return {k: np.asarray(answer[k]) for k in ("distance", "std", "lower_bound")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8080")
    parser.add_argument("--token", default=None)
    parser.add_argument("--env", default="paper")
    parser.add_argument("--n", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    with Client(args.url, token=args.token) as c:
        try:
            state = c.get(args.env)
        except NotFound:
            state = c.create(args.env, REPO / "examples" / "paper_environment.json")
        dof = state["dof"]
        q = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(args.n, dof))

        a = c.query(args.env, q)
        print(
            f"{len(a)} configurations, model version {a.model_version}: "
            f"distance in [{a.distance.min():.3f}, {a.distance.max():.3f}], "
            f"{int((a.lower_bound < 0.2).sum())} with a lower bound under 0.2"
        )
        reference = stdlib_query(args.url, args.env, q)
        for key in ("distance", "std", "lower_bound"):
            assert np.array_equal(getattr(a, key), reference[key]), key

        cj = Client(args.url, token=args.token, encoding="json")
        clients = {
            "clearance_client msgpack (default)": lambda: c.query(args.env, q),
            'clearance_client encoding="json" (orjson)': lambda: cj.query(args.env, q),
            "stdlib (urllib + json)": lambda: stdlib_query(args.url, args.env, q),
        }
        # the same numbers: JSON text may reach the service's parser one ulp off, msgpack
        # carries the exact bits, so compare to a relative 1e-12
        b = cj.query(args.env, q)
        for key in ("distance", "std", "lower_bound"):
            assert np.allclose(getattr(a, key), getattr(b, key), rtol=1e-12, atol=1e-12), key
        times: dict = {name: [] for name in clients}
        server: dict = {name: [] for name in clients}
        for _ in range(args.repeats):
            for name, run in clients.items():
                before = server_seconds(args.url, args.token)
                t0 = time.perf_counter()
                run()
                times[name].append(time.perf_counter() - t0)
                server[name].append(server_seconds(args.url, args.token) - before)
        cj.close()
        reference = statistics.median(times["stdlib (urllib + json)"])
        for name, ts in times.items():
            median = statistics.median(ts)
            inside = statistics.median(server[name])
            print(
                f"{name:42s} median {1000 * median:7.1f} ms  {median / reference:5.2f}x stdlib"
                f"  (server {1000 * inside:6.1f} ms, n = {args.n})"
            )


def server_seconds(url: str, token: Optional[str]) -> float:
    """The sum of the service's request durations so far (``/metrics``), in seconds."""
    request = urllib.request.Request(f"{url}/metrics")
    if token:
        request.add_header("authorization", f"Bearer {token}")
    with urllib.request.urlopen(request) as r:
        text = r.read().decode()
    total = 0.0
    for line in text.splitlines():
        if line.startswith("clearance_http_request_duration_seconds_sum") and "query" in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


if __name__ == "__main__":
    main()
