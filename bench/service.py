"""Service latency on loopback against a real `motionsplice serve` process.

- POST /v1/splices latency (p50/p99) at 1, 8 and 32 concurrent clients, for
  (a) the same request again (answered from the splice cache: the web layer's own cost) and
  (b) distinct requests (each a fresh splice with a reaching hand, computed in the server's
  compute worker processes).
  The clients run in processes of at most 8 connections each (32: four processes), since one
  asyncio httpx client saturates its own core first; at 32 the previous method, one client
  process, is measured too in the same run ("one_client_process_at_32").
- Websocket time to first frame (connect -> start -> header -> first frame), cached and fresh,
  one stream at a time, and 16 fresh streams started at once.

    .venv/bin/python bench/service.py            # writes bench/out/service.json
    .venv/bin/python bench/service.py --quick    # fewer samples

The machine is shared and noisy: read medians and ratios, not single numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

import httpx
import numpy as np
import websockets
from bench_server import Server

OUT = Path(__file__).resolve().parent / "out"
BASE = {"locomotion": "walk", "duration_s": 3.0}
CLIENTS_PER_PROCESS = 8


# A left reach inside the walk's hull (its centre at contact on the built-in database), fixed so
# that two versions of the server splice the same requests side by side
# (PYTHONPATH=<other checkout>/service .venv/bin/python bench/service.py).
TARGET = [0.3834, 1.4171, 2.1174]


def reachable_request(url: str) -> dict:
    """BASE with the left-hand reach at TARGET, checked reachable on this server."""
    request = dict(BASE, left={"action": "reach", "target": TARGET})
    response = httpx.post(url + "/v1/splices", json=request, timeout=120)
    if response.status_code != 200 or not response.json()["report"]["hands"]["left"]["reachable"]:
        raise SystemExit(f"bench/service.py: {TARGET} is not reachable on this server: {response.text[:300]}")
    return request


def shifted(request: dict, i: int) -> dict:
    """The same geometry started elsewhere: a distinct request (fresh splice), equally reachable."""
    dx = 0.01 * (i + 1)
    moved = dict(request, start={"position": [dx, 0.0, 0.0], "heading_deg": 0.0})
    target = request["left"]["target"]
    moved["left"] = {"action": "reach", "target": [target[0] + dx, target[1], target[2]]}
    return moved


async def _post_all(url: str, bodies: list[dict], concurrency: int) -> tuple[list[float], dict[int, int], float]:
    """(latencies s, statuses, wall s) of POSTing bodies over `concurrency` connections of one client."""
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    queue: asyncio.Queue = asyncio.Queue()
    for body in bodies:
        queue.put_nowait(body)
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=300, limits=limits) as client:

        async def worker():
            while not queue.empty():
                body = queue.get_nowait()
                t0 = time.perf_counter()
                r = await client.post("/v1/splices", json=body)
                latencies.append(time.perf_counter() - t0)
                statuses[r.status_code] = statuses.get(r.status_code, 0) + 1

        started = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        wall = time.perf_counter() - started
    return latencies, statuses, wall


def _client_process(url: str, bodies: list[dict], concurrency: int, start, results) -> None:
    try:
        start.wait()  # every client process begins at once
        results.put(asyncio.run(_post_all(url, bodies, concurrency)))
    except BaseException as e:  # reported by the parent, not left for it to wait on
        results.put(repr(e))


def post_latencies(url: str, bodies: list[dict], concurrency: int, per_process: int = CLIENTS_PER_PROCESS) -> dict:
    """POST latencies with `concurrency` requests in flight, from client processes of at most
    `per_process` connections each: one asyncio httpx client saturates its own core first (32
    connections in one process answered cached splices at half the rate and 6x the p99 of 4 x 8)."""
    processes = max(1, -(-concurrency // per_process))
    if processes == 1:
        latencies, statuses, wall = asyncio.run(_post_all(url, bodies, concurrency))
    else:
        ctx = mp.get_context("fork")
        start, results = ctx.Barrier(processes, timeout=60), ctx.Queue()
        shares = [concurrency // processes + (i < concurrency % processes) for i in range(processes)]
        workers = [
            ctx.Process(target=_client_process, args=(url, bodies[i::processes], share, start, results), daemon=True)
            for i, share in enumerate(shares)
        ]
        try:
            for w in workers:
                w.start()
            parts = [results.get(timeout=600) for _ in workers]
        finally:
            for w in workers:
                w.join(timeout=5)
                if w.is_alive():
                    w.terminate()
        failed = [part for part in parts if isinstance(part, str)]
        if failed:
            raise RuntimeError(f"a client process failed: {failed[0]}")
        latencies = [t for part in parts for t in part[0]]
        statuses: dict[int, int] = {}
        for part in parts:
            for code, n in part[1].items():
                statuses[code] = statuses.get(code, 0) + n
        wall = max(part[2] for part in parts)
    ms = np.array(latencies) * 1000
    return {
        "concurrency": concurrency,
        "client_processes": processes,
        "requests": len(bodies),
        "statuses": {str(k): v for k, v in statuses.items()},
        "p50_ms": round(float(np.percentile(ms, 50)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
        "throughput_rps": round(len(bodies) / wall, 2),
    }


async def first_frame_s(ws_url: str, request: dict) -> float:
    t0 = time.perf_counter()
    async with websockets.connect(ws_url) as ws:
        await ws.send(json.dumps({"type": "start", "request": request, "encoding": "binary", "pace": "realtime"}))
        header = json.loads(await ws.recv())
        assert header["type"] == "header", header
        frame = await ws.recv()
        elapsed = time.perf_counter() - t0
        assert isinstance(frame, bytes)
        await ws.send(json.dumps({"type": "stop"}))
    return elapsed


async def time_to_first_frame(ws_url: str, requests: list[dict], at_once: bool = False) -> dict:
    if at_once:  # every stream started together (a crowd of characters deciding at once)
        ms = np.array(await asyncio.gather(*(first_frame_s(ws_url, r) for r in requests))) * 1000
    else:
        ms = np.array([await first_frame_s(ws_url, r) for r in requests]) * 1000
    return {
        "samples": len(ms),
        "p50_ms": round(float(np.median(ms)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples")
    args = parser.parse_args()
    cached_n = 60 if args.quick else 200
    server = Server(max_streams=1000, splice_cache_size=4096)
    url = server.url
    ws_url = url.replace("http", "ws") + "/v1/stream"
    try:
        request = reachable_request(url)
        post_latencies(url, [request], 1)  # warm the cache
        results = {"cached": [], "fresh": []}
        serial = 0
        for concurrency in (1, 8, 32):
            results["cached"].append(post_latencies(url, [request] * cached_n, concurrency))
            count = max(concurrency, 4 if args.quick else 8)
            bodies = [shifted(request, serial + i) for i in range(count)]
            serial += count
            results["fresh"].append(post_latencies(url, bodies, concurrency))
            cached, fresh = results["cached"][-1], results["fresh"][-1]
            print(
                f"c={concurrency:3d}  cached p50 {cached['p50_ms']:8.1f} ms p99 {cached['p99_ms']:8.1f} ms  |  "
                f"fresh p50 {fresh['p50_ms']:8.1f} ms p99 {fresh['p99_ms']:8.1f} ms"
            )
        # the previous method side by side: all 32 connections from one client process
        one_process = {
            "cached": post_latencies(url, [request] * cached_n, 32, per_process=32),
            "fresh": post_latencies(url, [shifted(request, serial + i) for i in range(32)], 32, per_process=32),
        }
        serial += 32
        print(
            f"c= 32 from one client process: cached p99 {one_process['cached']['p99_ms']:.1f} ms, "
            f"fresh p99 {one_process['fresh']['p99_ms']:.1f} ms"
        )
        samples = 5 if args.quick else 15
        ttff_cached = asyncio.run(time_to_first_frame(ws_url, [request] * samples))
        ttff_fresh = asyncio.run(time_to_first_frame(ws_url, [shifted(request, 1000 + i) for i in range(samples)]))
        crowd = [shifted(request, 2000 + i) for i in range(16)]
        ttff_crowd = asyncio.run(time_to_first_frame(ws_url, crowd, at_once=True))
        print(
            f"websocket time to first frame: cached p50 {ttff_cached['p50_ms']:.1f} ms, "
            f"fresh p50 {ttff_fresh['p50_ms']:.1f} ms; 16 fresh at once p50 {ttff_crowd['p50_ms']:.1f} ms, "
            f"p99 {ttff_crowd['p99_ms']:.1f} ms"
        )
    finally:
        server.stop()
    out = {
        "what": "POST /v1/splices latency by concurrency (cached = same request again; fresh = new splice "
        "with a reaching left hand, 3 s walk); websocket time to first frame",
        "request": request,
        "post_splices": results,
        "one_client_process_at_32": one_process,
        "ws_time_to_first_frame": {"cached": ttff_cached, "fresh": ttff_fresh, "fresh_16_at_once": ttff_crowd},
        "fresh_over_cached_p50_at_c1": round(results["fresh"][0]["p50_ms"] / results["cached"][0]["p50_ms"], 1),
        "machine": {
            "cpus": os.cpu_count(),
            "load_avg_1m": round(os.getloadavg()[0], 2),
            "python": platform.python_version(),
        },
        "command": "python bench/service.py" + (" --quick" if args.quick else ""),
    }
    OUT.mkdir(exist_ok=True)
    (OUT / "service.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {OUT / 'service.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
