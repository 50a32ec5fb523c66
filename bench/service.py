"""Service latency on loopback against a real `motionsplice serve` process.

- POST /v1/splices latency (p50/p99) at 1, 8 and 32 concurrent clients, for
  (a) the same request again (answered from the splice cache: the web layer's own cost) and
  (b) distinct requests (each a fresh splice with a reaching hand, computed on the threadpool).
- Websocket time to first frame (connect -> start -> header -> first frame), cached and fresh.

    .venv/bin/python bench/service.py            # writes bench/out/service.json
    .venv/bin/python bench/service.py --quick    # fewer samples

The machine is shared and noisy: read medians and ratios, not single numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import json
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


def reachable_request(url: str) -> dict:
    """BASE with a left-hand reach at the centre of its hull (asked from the server itself)."""
    probe = dict(BASE, left={"action": "reach", "target": [0.4, 1.2, 2.0]}, on_unreachable="clamp")
    info = httpx.post(url + "/v1/splices", json=probe, timeout=120).json()["report"]["hands"]["left"]
    target = info.get("hull_centroid") or info["aimed_target"]
    return dict(BASE, left={"action": "reach", "target": [round(v, 4) for v in target]})


def shifted(request: dict, i: int) -> dict:
    """The same geometry started elsewhere: a distinct request (fresh splice), equally reachable."""
    dx = 0.01 * (i + 1)
    moved = dict(request, start={"position": [dx, 0.0, 0.0], "heading_deg": 0.0})
    target = request["left"]["target"]
    moved["left"] = {"action": "reach", "target": [target[0] + dx, target[1], target[2]]}
    return moved


async def post_latencies(url: str, bodies: list[dict], concurrency: int) -> dict:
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
    ms = np.array(latencies) * 1000
    return {
        "concurrency": concurrency,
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


async def time_to_first_frame(ws_url: str, requests: list[dict]) -> dict:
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
        asyncio.run(post_latencies(url, [request], 1))  # warm the cache
        results = {"cached": [], "fresh": []}
        serial = 0
        for concurrency in (1, 8, 32):
            results["cached"].append(asyncio.run(post_latencies(url, [request] * cached_n, concurrency)))
            count = max(concurrency, 4 if args.quick else 8)
            bodies = [shifted(request, serial + i) for i in range(count)]
            serial += count
            results["fresh"].append(asyncio.run(post_latencies(url, bodies, concurrency)))
            cached, fresh = results["cached"][-1], results["fresh"][-1]
            print(
                f"c={concurrency:3d}  cached p50 {cached['p50_ms']:8.1f} ms p99 {cached['p99_ms']:8.1f} ms  |  "
                f"fresh p50 {fresh['p50_ms']:8.1f} ms p99 {fresh['p99_ms']:8.1f} ms"
            )
        samples = 5 if args.quick else 15
        ttff_cached = asyncio.run(time_to_first_frame(ws_url, [request] * samples))
        ttff_fresh = asyncio.run(time_to_first_frame(ws_url, [shifted(request, 1000 + i) for i in range(samples)]))
        print(
            f"websocket time to first frame: cached p50 {ttff_cached['p50_ms']:.1f} ms, "
            f"fresh p50 {ttff_fresh['p50_ms']:.1f} ms"
        )
    finally:
        server.stop()
    out = {
        "what": "POST /v1/splices latency by concurrency (cached = same request again; fresh = new splice "
        "with a reaching left hand, 3 s walk); websocket time to first frame",
        "request": request,
        "post_splices": results,
        "ws_time_to_first_frame": {"cached": ttff_cached, "fresh": ttff_fresh},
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
