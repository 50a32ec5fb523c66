"""`serve --workers 2`: a real multi-process uvicorn; metrics aggregate across the workers."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import websockets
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


def _stream_sockets_of(pid: int, server_port: int) -> set[int]:
    """Client-side ports of the TCP connections process `pid` holds to its listening port."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    ports = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local_port = int(fields[1].split(":")[1], 16)
        if fields[9] in inodes and local_port == server_port:
            ports.add(int(fields[2].split(":")[1], 16))
    return ports


def _active_streams(base: str) -> float:
    text = httpx.get(base + "/metrics", headers={"Connection": "close"}).text
    found = re.search(r"^motionsplice_ws_active_streams (\S+)$", text, re.MULTILINE)
    return float(found.group(1)) if found else 0.0


def test_a_killed_workers_streams_leave_the_active_streams_gauge(two_workers):
    base, proc, _ = two_workers
    port = int(base.rsplit(":", 1)[1])
    start = {"type": "start", "request": {"locomotion": "walk", "duration_s": 30.0}, "encoding": "binary"}

    async def scenario() -> tuple[float, int, float]:
        streams = []
        for _ in range(6):
            ws = await websockets.connect(base.replace("http", "ws") + "/v1/stream")
            await ws.send(json.dumps(start))
            assert json.loads(await ws.recv())["type"] == "header"
            streams.append(ws)
        readers = [asyncio.create_task(_drain(ws)) for ws in streams]
        by_port = {ws.transport.get_extra_info("sockname")[1]: ws for ws in streams}
        holding = {pid: _stream_sockets_of(pid, port) & set(by_port) for pid in _children(proc.pid)}
        victim = max(holding, key=lambda pid: len(holding[pid]))
        os.kill(victim, signal.SIGKILL)
        for client_port in holding[victim]:
            await asyncio.wait_for(by_port[client_port].wait_closed(), 10)
        await asyncio.sleep(1.0)  # the supervisor notices (and restarts the worker)
        open_after_kill = sum(ws.close_code is None for ws in streams)
        during = await asyncio.to_thread(_active_streams, base)
        for ws in streams:
            with contextlib.suppress(websockets.ConnectionClosed):
                await ws.send(json.dumps({"type": "stop"}))
        await asyncio.gather(*readers)
        await asyncio.sleep(0.5)
        return during, open_after_kill, len(holding[victim])

    during, open_after_kill, killed_streams = asyncio.run(scenario())
    assert killed_streams >= 1 and open_after_kill == 6 - killed_streams
    assert during == open_after_kill
    assert _active_streams(base) == 0


async def _drain(ws) -> None:
    with contextlib.suppress(websockets.ConnectionClosed):
        async for _ in ws:
            pass
    await ws.close()
