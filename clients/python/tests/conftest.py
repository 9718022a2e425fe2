"""Fixtures: the real ``clearance serve`` binary (from ``$CLEARANCE_BIN``) on an ephemeral
127.0.0.1 port with a temporary data directory, as the Rust integration tests start it
(``crates/service/tests/integration/support.rs``): ``--listen 127.0.0.1:0``, the first stdout
line is ``listening on ADDR``, then ``GET /readyz`` is polled until 200."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Dict, List, Optional

import pytest

START_TIMEOUT = 60.0
STOP_TIMEOUT = 30.0
REPO_ROOT = Path(__file__).resolve().parents[3]


def binary() -> str:
    """The server binary: ``$CLEARANCE_BIN``, else ``clearance`` on PATH."""
    path = os.environ.get("CLEARANCE_BIN") or shutil.which("clearance")
    if not path or not os.access(path, os.X_OK):
        pytest.fail(
            "set CLEARANCE_BIN to the clearance binary (cargo build --release --bin clearance; "
            "target/release/clearance)",
            pytrace=False,
        )
    return path


class Server:
    """A running ``clearance serve``; ``restart`` keeps the data directory and the port."""

    def __init__(self, data_dir: Path, args: List[str], token: Optional[str] = None) -> None:
        self.data_dir = data_dir
        self.args = list(args)
        self.token = token
        self.port = 0
        self.process: Optional[subprocess.Popen] = None
        self.stderr_path = data_dir.parent / f"stderr-{id(self)}.log"

    @property
    def url(self) -> str:
        """``http://127.0.0.1:PORT``."""
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "Server":
        """Starts the server (on the port of the last run, if any) and waits for /readyz."""
        command = [binary(), "serve", "--listen", f"127.0.0.1:{self.port}"]
        command += ["--data-dir", str(self.data_dir), *self.args]
        if self.token:
            command += ["--api-token", self.token]
        env = {k: v for k, v in os.environ.items() if not k.startswith("CLEARANCE_")}
        env.pop("RUST_LOG", None)
        stderr = open(self.stderr_path, "ab")
        self.process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=stderr,
            env=env,
        )
        stderr.close()
        first: List[bytes] = []

        def read() -> None:
            assert self.process is not None and self.process.stdout is not None
            first.append(self.process.stdout.readline())
            for _ in self.process.stdout:  # keep draining: the server never blocks on stdout
                pass

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        deadline = time.monotonic() + START_TIMEOUT
        while not first and time.monotonic() < deadline and self.process.poll() is None:
            time.sleep(0.01)
        line = first[0].decode() if first else ""
        if not line.startswith("listening on "):
            self.kill()
            raise RuntimeError(f"server did not announce its address: {line!r}\n{self.stderr()}")
        self.port = int(line.split()[-1].rsplit(":", 1)[1])
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(self.url + "/readyz", timeout=5) as r:
                    if r.status == 200:
                        return self
            except (urllib.error.URLError, ConnectionError):
                pass
            time.sleep(0.02)
        raise RuntimeError(f"server not ready within {START_TIMEOUT} s\n{self.stderr()}")

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after STOP_TIMEOUT."""
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.process = None

    def kill(self) -> None:
        """SIGKILL."""
        if self.process is not None:
            self.process.kill()
            self.process.wait()
            self.process = None

    def stderr(self) -> str:
        """What the server logged so far."""
        try:
            return self.stderr_path.read_text(errors="replace")[-20000:]
        except OSError:
            return ""

    def raw(self, method: str, path: str, body: Any = None) -> "tuple[int, Any]":
        """One request with the standard library alone (urllib + json): (status, JSON body).
        The reference the client's answers are compared with."""
        data = json.dumps(body).encode() if body is not None else None
        request = urllib.request.Request(self.url + path, data=data, method=method)
        if data is not None:
            request.add_header("content-type", "application/json")
        if self.token:
            request.add_header("authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(request, timeout=120) as r:
                text = r.read()
                return r.status, json.loads(text) if text else None
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())


@pytest.fixture
def start_server(tmp_path_factory):
    """A factory: ``start_server(*flags, token=None)`` starts a server with extra flags; every
    server started is stopped at the end of the test."""
    servers: List[Server] = []

    def start(*args: str, token: Optional[str] = None) -> Server:
        base = tmp_path_factory.mktemp("clearance")
        server = Server(base / "data", list(args), token=token).start()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.stop()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """One server with default flags shared by the tests that need nothing special."""
    base = Path(tempfile.mkdtemp(prefix="clearance-py-", dir=tmp_path_factory.getbasetemp()))
    s = Server(base / "data", []).start()
    yield s
    s.stop()


def small_spec(dof: int = 3, samples: int = 40, latency_ms: int = 0) -> Dict[str, Any]:
    """A ``dof``-link unit arm and a square obstacle of side 0.8 at ``(dof - 0.5, 0)``, fixed
    FK hyperparameters (no likelihood fit: created in milliseconds); the simulated sensor
    sleeps ``latency_ms`` per call."""
    c = dof - 0.5
    return {
        "robot": {"links": [{"length": 1.0, "width": 0.2} for _ in range(dof)]},
        "obstacles": [
            {"polygon": [[c - 0.4, -0.4], [c + 0.4, -0.4], [c + 0.4, 0.4], [c - 0.4, 0.4]]}
        ],
        "oracle": {"kind": "simulated", "noise_std": 0.05, "seed": 1, "latency_ms": latency_ms},
        "model": {
            "kernel": "fk",
            "hyperparameters": {"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.05, "mean": 1.0},
        },
        "training": {"samples": samples, "seed": 7},
    }


def paper_spec_path() -> Path:
    """``examples/paper_environment.json`` of the repository."""
    return REPO_ROOT / "examples" / "paper_environment.json"
