"""Live-server fixtures: a REAL uvicorn server in a subprocess on 127.0.0.1 (free port).

Registered from tests/conftest.py via ``pytest_plugins``. Fixtures:

  live_server     session-wide server, no API key, rate limit off          -> LiveServer
  secured_server  session-wide server with API key ``LiveServer.api_key``  -> LiveServer
  start_server(**env)  context manager for a server with other settings (env without prefix,
                       e.g. start_server(max_streams="2")); use sparingly, each start costs
                       the database load.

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


def _real_splicer_available() -> bool:
    # TEMPORARY: the real splicer once it is committed; MOTIONSPLICE_TEST_FAKE_SPLICER=0/1 overrides.
    forced = os.environ.get("MOTIONSPLICE_TEST_FAKE_SPLICER")
    if forced is not None:
        return forced == "0"
    tracked = subprocess.run(
        ["git", "ls-files", "service/motionsplice/splicer.py", "service/motionsplice/builtin_database.py"],
        cwd=REPO,
        capture_output=True,
        text=True,
    ).stdout.split()
    return len(tracked) == 2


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


@contextlib.contextmanager
def start_server(**settings: str):
    """A server process with MOTIONSPLICE_<NAME>=value for each keyword; stopped on exit."""
    port = free_port()
    env = dict(os.environ)
    env.update(
        {
            "MOTIONSPLICE_RATE_LIMIT_PER_S": "0",
            "MOTIONSPLICE_ID_SECRET": "test-secret",
            "MOTIONSPLICE_LOG_LEVEL": "INFO",
            "PYTHONUNBUFFERED": "1",
        }
    )
    env.update({f"MOTIONSPLICE_{k.upper()}": str(v) for k, v in settings.items()})
    if _real_splicer_available():
        cmd = [sys.executable, "-m", "motionsplice.server", "--host", "127.0.0.1", "--port", str(port)]
    else:  # TEMPORARY until motionsplice.splicer lands
        cmd = [sys.executable, str(REPO / "tests" / "service_fake_backend.py"), str(port)]
    with tempfile.NamedTemporaryFile("w+b", prefix="motionsplice-server-", suffix=".log") as log_file:
        process = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log_file, stderr=subprocess.STDOUT)
        server = LiveServer(
            f"http://127.0.0.1:{port}",
            f"ws://127.0.0.1:{port}/v1/stream",
            settings.get("api_key"),
            process,
            Path(log_file.name),
            env,
        )
        try:
            _wait_ready(server)
            yield server
        finally:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _wait_ready(server: LiveServer) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while True:
        if server.process.poll() is not None:
            tail = "\n".join(server.log_lines()[-30:])
            raise RuntimeError(f"server exited with {server.process.returncode}:\n{tail}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(server.base_url + "/readyz", timeout=1.0).status_code == 200:
                return
        if time.monotonic() > deadline:
            raise RuntimeError("server not ready in time:\n" + "\n".join(server.log_lines()[-30:]))
        time.sleep(0.1)


@pytest.fixture(scope="session")
def live_server():
    """The shared server (built-in database, no API key, no rate limit)."""
    with start_server() as server:
        yield server


@pytest.fixture(scope="session")
def secured_server():
    """A second server that requires ``Authorization: Bearer <api_key>`` (or ?token= on websockets)."""
    with start_server(api_key=TEST_API_KEY) as server:
        yield server
