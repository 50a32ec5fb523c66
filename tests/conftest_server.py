"""Live-server fixtures: a REAL uvicorn server in a subprocess on 127.0.0.1 (free port).

Registered from tests/conftest.py via ``pytest_plugins``. Fixtures:

  live_server     session-wide server, no API key, rate limit off          -> LiveServer
  secured_server  session-wide server with API key ``LiveServer.api_key``  -> LiveServer
  launched_together(name={settings}, ...)  context manager: several servers launched at once
  start_server(**env)  context manager for a server with other settings (env without prefix,
                       e.g. start_server(max_streams="2")); use sparingly, each start costs
                       the database load.
  serve_app(app)       context manager: a real uvicorn serving an app object in this process
                       (a thread), for apps built in the test (e.g. with a fake loader)

LiveServer has ``base_url`` ("http://127.0.0.1:PORT"), ``ws_url`` (".../v1/stream"),
``api_key`` (None or the key), ``process`` and ``log_lines()`` (server stderr so far).
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = float(os.environ.get("MOTIONSPLICE_TEST_READY_TIMEOUT_S", "120"))
TEST_API_KEY = "test-key-7f3c"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveServer:
    base_url: str
    ws_url: str
    api_key: str | None
    process: subprocess.Popen
    log_path: Path
    env: dict = field(default_factory=dict)

    def log_lines(self) -> list[str]:
        return self.log_path.read_text(errors="replace").splitlines()

    def auth_headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.api_key}"} if self.api_key else {}


def launch_server(port: int | None = None, **settings: str) -> LiveServer:
    """Start a server process (not yet ready) with MOTIONSPLICE_<NAME>=value for each keyword,
    on `port` (default: a free one)."""
    port = port or free_port()
    env = dict(os.environ)
    env.update(
        {
            "MOTIONSPLICE_RATE_LIMIT_PER_S": "0",
            # Tests share one address: no per-client compute limits unless a test sets them.
            "MOTIONSPLICE_COMPUTE_JOBS_PER_CLIENT": "1000",
            "MOTIONSPLICE_COMPUTE_BUDGET_S_PER_MIN": "0",
            "MOTIONSPLICE_COMPUTE_QUEUE": "1000",
            "MOTIONSPLICE_MAX_STREAMS_PER_CLIENT": "1000",
            "MOTIONSPLICE_MAX_CONNECTIONS_PER_CLIENT": "0",
            "MOTIONSPLICE_ID_SECRET": "test-secret",
            "MOTIONSPLICE_LOG_LEVEL": "INFO",
            "PYTHONUNBUFFERED": "1",
        }
    )
    env.update({f"MOTIONSPLICE_{k.upper()}": str(v) for k, v in settings.items()})
    cmd = [sys.executable, "-m", "motionsplice.server", "--host", "127.0.0.1", "--port", str(port)]
    fd, log_name = tempfile.mkstemp(prefix="motionsplice-server-", suffix=".log")
    with os.fdopen(fd, "wb") as log_file:
        process = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log_file, stderr=subprocess.STDOUT)
    return LiveServer(
        f"http://127.0.0.1:{port}",
        f"ws://127.0.0.1:{port}/v1/stream",
        settings.get("api_key"),
        process,
        Path(log_name),
        env,
    )


def wait_ready(server: LiveServer) -> LiveServer:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while True:
        if server.process.poll() is not None:
            tail = "\n".join(server.log_lines()[-30:])
            raise RuntimeError(f"server exited with {server.process.returncode}:\n{tail}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(server.base_url + "/readyz", timeout=1.0).status_code == 200:
                return server
        if time.monotonic() > deadline:
            raise RuntimeError("server not ready in time:\n" + "\n".join(server.log_lines()[-30:]))
        time.sleep(0.1)


def stop_server(server: LiveServer) -> None:
    server.process.terminate()
    try:
        server.process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait()
    with contextlib.suppress(OSError):
        server.log_path.unlink()


@contextlib.contextmanager
def start_server(**settings: str):
    """A ready server with MOTIONSPLICE_<NAME>=value for each keyword; stopped on exit."""
    server = launch_server(**settings)
    try:
        yield wait_ready(server)
    finally:
        stop_server(server)


@contextlib.contextmanager
def launched_together(**servers: dict):
    """Servers named by keyword, each with its settings, launched at once (their database loads
    overlap) and stopped on exit; yields name -> LiveServer (not yet ready: see `wait_ready`)."""
    launched = {name: launch_server(**settings) for name, settings in servers.items()}
    try:
        yield launched
    finally:
        for server in launched.values():
            stop_server(server)


@contextlib.contextmanager
def serve_app(app, timeout_s: float = 10.0):
    """Serve `app` with a real uvicorn on 127.0.0.1 in a thread; yields the base URL."""
    import threading

    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, lifespan="on"))
    thread = threading.Thread(target=server.run, name="uvicorn-in-test", daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("in-process server did not start")
        time.sleep(0.01)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout_s)


@pytest.fixture(scope="session")
def _session_servers():
    # Both start at once: their database loads overlap instead of adding up.
    servers = {
        "live": launch_server(),
        "secured": launch_server(api_key=TEST_API_KEY),
    }
    try:
        yield servers
    finally:
        for server in servers.values():
            stop_server(server)


@pytest.fixture(scope="session")
def live_server(_session_servers):
    """The shared server (built-in database, no API key, no rate limit)."""
    return wait_ready(_session_servers["live"])


@pytest.fixture(scope="session")
def secured_server(_session_servers):
    """A second server that requires ``Authorization: Bearer <api_key>`` (or ?token= on websockets)."""
    return wait_ready(_session_servers["secured"])
