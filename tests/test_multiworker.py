"""`serve --workers 2`: a real multi-process uvicorn; metrics aggregate across the workers."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from conftest_server import free_port

REPO = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory):
    port = free_port()
    metrics_dir = tmp_path_factory.mktemp("prom")
    (metrics_dir / "counter_999999.db").write_bytes(b"stale")  # must be wiped at start
    env = dict(
        os.environ,
        MOTIONSPLICE_RATE_LIMIT_PER_S="0",
        MOTIONSPLICE_ID_SECRET="test-secret",
        PROMETHEUS_MULTIPROC_DIR=str(metrics_dir),
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "motionsplice.cli", "serve", "--port", str(port), "--workers", "2"],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    ready = 0
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            # Both workers must be ready: new connections land on either.
            ready = ready + 1 if httpx.get(base + "/readyz", timeout=2).status_code == 200 else 0
        except httpx.HTTPError:
            ready = 0
        if ready >= 8:
            break
        time.sleep(0.25)
    else:
        proc.kill()
        pytest.fail("two-worker server did not become ready")
    yield base, proc, metrics_dir
    proc.terminate()
    proc.wait(15)


def _clips_count(metrics_text: str) -> float:
    pattern = r"motionsplice_http_requests_total\{([^}]*)\} ([0-9.e+]+)"
    total = 0.0
    for labels, value in re.findall(pattern, metrics_text):
        if 'route="/v1/clips"' in labels and 'status="200"' in labels:
            total += float(value)
    return total


def test_two_worker_processes_serve(two_workers):
    _, proc, metrics_dir = two_workers
    assert len(_children(proc.pid)) >= 2
    assert not (metrics_dir / "counter_999999.db").exists()


def test_metrics_are_aggregated_across_workers(two_workers):
    base, proc, metrics_dir = two_workers
    requests = 30
    for _ in range(requests):
        # A new connection each time, so the kernel spreads them over both workers.
        assert httpx.get(base + "/v1/clips", headers={"Connection": "close"}).status_code == 200
    written = {int(m.group(1)) for f in metrics_dir.glob("counter_*.db") if (m := re.search(r"_(\d+)\.db$", f.name))}
    # Each worker (a child process of the supervisor) keeps its values in the shared folder.
    assert len(written) >= 2 and written <= set(_children(proc.pid))
    # Whichever worker answers the scrape, it reports the requests of all workers.
    for _ in range(8):
        text = httpx.get(base + "/metrics", headers={"Connection": "close"}).text
        assert _clips_count(text) == requests
