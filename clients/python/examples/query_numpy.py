"""Query a batch of configurations from numpy, and time the client against a plain
standard-library client (urllib + json) on the same batch.

With the service running (``cargo run --release -- serve``)::

    python clients/python/examples/query_numpy.py --url http://127.0.0.1:8080 --n 10000

creates the paper's environment (``examples/paper_environment.json``) unless it exists, queries
``--n`` random configurations in model mode (mean + std) with both clients ``--repeats`` times,
checks that they got the same numbers, and prints the median end-to-end times.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import urllib.request
from pathlib import Path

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

        times = {"clearance_client (urllib3 + orjson)": [], "stdlib (urllib + json)": []}
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            c.query(args.env, q)
            times["clearance_client (urllib3 + orjson)"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            stdlib_query(args.url, args.env, q)
            times["stdlib (urllib + json)"].append(time.perf_counter() - t0)
        # the client-side share: the request body's encoding and decoding alone
        import orjson

        codec = {"json": [], "orjson": []}
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            json.loads(json.dumps({"configurations": q.tolist()}))
            codec["json"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            orjson.loads(orjson.dumps({"configurations": q}, option=orjson.OPT_SERIALIZE_NUMPY))
            codec["orjson"].append(time.perf_counter() - t0)
        for name, ts in times.items():
            print(f"{name:38s} median {1000 * statistics.median(ts):7.1f} ms  (n = {args.n})")
        print(
            "encode + decode of the request body alone: "
            + ", ".join(f"{k} {1000 * statistics.median(v):.1f} ms" for k, v in codec.items())
        )


if __name__ == "__main__":
    main()
