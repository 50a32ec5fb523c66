"""Can one client hurt another? (issue 13) Loads from one client, probes from others, loopback only.

A server (`motionsplice serve` with its default limits: rate 20/s, burst 40, compute admission)
runs in a subprocess. For each load, run by one "abuser" in its own process from 127.0.0.3 for
`--seconds`, this process
measures, from other addresses:
  healthy stream   a realtime binary stream's lateness against its schedule (p99 / max, ms)
  /healthz         latency of a probe every 50 ms (p99, ms)
  another user     a fresh 4 s splice with two reaches every 0.5 s, from 127.0.0.2 (p50 / max, ms)
and counts the abuser's answers by status. Loads (bounded: a fixed number of requests):
  none       nothing
  frames     40 concurrent `POST /v1/splices?include=frames` of 60 s (the default burst)
  heights    4 concurrent `GET /v1/action-spaces/left?height=` at new heights, repeated
  resume     6 streams resuming with 128 updates each
  storm      32 clients posting fresh 4 s splices back to back (issue 15)

    .venv/bin/python bench/abuse.py                    # every load, 8 s each, processes then threads
    .venv/bin/python bench/abuse.py --loads none storm --seconds 5
Prints the table; writes bench/out/abuse.json.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import struct
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import websockets
from bench_server import Server
from motionsplice.server.settings import Settings

OUT = Path(__file__).resolve().parent / "out"
ABUSER, OTHER_USER = "127.0.0.3", "127.0.0.2"
COMPUTE_LIMITS = (
    "compute_jobs_per_client",
    "compute_budget_s_per_min",
    "compute_queue",
    "max_streams_per_client",
    "max_connections_per_client",
)
LOADS = ("none", "frames", "heights", "resume", "storm")


def _splice(duration_s: float) -> dict:
    return {
        "locomotion": "walk",
        "duration_s": round(duration_s, 4),
        "left": {"action": "reach", "target": [0.45, 1.3, 2.6]},
        "right": {"action": "reach", "target": [-0.45, 1.25, 3.0]},
        "on_unreachable": "clamp",
    }


def _fresh(k: int) -> float:
    """A small, distinct offset per k (under 1, at the 4 decimals `_splice` keeps): requests
    that miss the splice cache."""
    return (k % 9_973) * 1e-4


def _client(url: str, address: str, timeout_s: float = 120.0) -> httpx.AsyncClient:
    transport = httpx.AsyncHTTPTransport(local_address=address, limits=httpx.Limits(max_connections=64))
    return httpx.AsyncClient(base_url=url, transport=transport, timeout=timeout_s)


# -- the loads (in the abuser's process) ---------------------------------------------------------
async def _frames(c: httpx.AsyncClient, k: int, stop: float) -> list:
    answers = []
    while time.monotonic() < stop:
        batch = [c.post("/v1/splices?include=frames", json=_splice(59.0 + _fresh(k + i))) for i in range(40)]
        k += 40
        answers += await asyncio.gather(*batch, return_exceptions=True)
    return answers


async def _heights(c: httpx.AsyncClient, k: int, stop: float) -> list:
    answers = []
    while time.monotonic() < stop:
        batch = [c.get("/v1/action-spaces/left", params={"height": 1.2 + 0.6 * _fresh(k + i)}) for i in range(4)]
        k += 4
        answers += await asyncio.gather(*batch, return_exceptions=True)
    return answers


async def _resume_one(ws_url: str, k: int) -> str:
    updates = [{"at_seq": 10 + 2 * i, "hand": "left", "target": [0.45, 1.1 + 0.001 * i, 2.0]} for i in range(128)]
    start = {
        "type": "start",
        "request": _splice(8.0 + _fresh(k)),
        "encoding": "binary",
        "pace": "asap",
        "resume": {"from_seq": 300, "updates": updates},
    }
    try:
        async with websockets.connect(ws_url, max_size=None, open_timeout=60, local_addr=(ABUSER, 0)) as ws:
            await ws.send(json.dumps(start))
            with contextlib.suppress(websockets.ConnectionClosed):
                async for _ in ws:
                    pass
            return f"{ws.close_code} {ws.close_reason}".strip()
    except (OSError, websockets.WebSocketException) as e:
        return type(e).__name__


async def _resume(c: httpx.AsyncClient, k: int, stop: float) -> list:
    ws_url = str(c.base_url).replace("http", "ws").rstrip("/") + "/v1/stream"
    answers = []
    while time.monotonic() < stop:
        batch = [asyncio.wait_for(_resume_one(ws_url, k + i), stop - time.monotonic() + 10) for i in range(6)]
        answers += [
            a if isinstance(a, str) else "unfinished" for a in await asyncio.gather(*batch, return_exceptions=True)
        ]
        k += 6
    return answers


async def _storm(c: httpx.AsyncClient, k: int, stop: float) -> list:
    answers = []

    async def one_client(j: int) -> None:
        n = 0
        while time.monotonic() < stop:
            client = clients[j]
            answers.append(await client.post("/v1/splices", json=_splice(4.0 + _fresh(k + j * 10_000 + n))))
            n += 1

    # 32 clients: 32 addresses (one address would meet its own rate limit first)
    clients = [_client(str(c.base_url), f"127.0.1.{j + 1}") for j in range(32)]
    await asyncio.gather(*(one_client(j) for j in range(32)), return_exceptions=True)
    for client in clients:
        await client.aclose()
    return answers


def _abuse(url: str, load: str, seconds: float, out: mp.Queue) -> None:
    async def run() -> Counter:
        stop = time.monotonic() + seconds
        async with _client(url, ABUSER) as c:
            answers = await {"frames": _frames, "heights": _heights, "resume": _resume, "storm": _storm}[load](
                c, int(time.time() * 1000) % 10_000_000, stop
            )
        return Counter(
            str(a.status_code) if isinstance(a, httpx.Response) else a if isinstance(a, str) else type(a).__name__
            for a in answers
        )

    out.put(dict(asyncio.run(run())))


# -- the probes (this process) ----------------------------------------------------------------------
async def _healthy_stream(ws_url: str, seconds: float) -> list[float]:
    start = {"type": "start", "request": {"locomotion": "walk", "duration_s": seconds}, "encoding": "binary"}
    arrivals, seqs = [], []
    async with websockets.connect(ws_url, max_size=None, open_timeout=60, local_addr=("127.0.0.4", 0)) as ws:
        await ws.send(json.dumps(start))
        async for msg in ws:
            if isinstance(msg, bytes):
                arrivals.append(time.monotonic())
                seqs.append(struct.unpack_from("<I", msg)[0])
    arrivals_a, seqs_a = np.array(arrivals), np.array(seqs)
    return list(1000 * ((arrivals_a - arrivals_a[0]) - (seqs_a - seqs_a[0]) / 60.0))


async def _poll_health(url: str, stop: float) -> list[float]:
    latencies = []
    async with _client(url, "127.0.0.5", 10) as c:
        while time.monotonic() < stop:
            t = time.perf_counter()
            await c.get("/healthz")
            latencies.append(1000 * (time.perf_counter() - t))
            await asyncio.sleep(0.05)
    return latencies


async def _other_user(url: str, stop: float) -> tuple[list[float], Counter]:
    latencies, statuses, k = [], Counter(), int(time.time() * 1000) % 10_000_000
    async with _client(url, OTHER_USER) as c:
        while time.monotonic() < stop:
            t = time.perf_counter()
            r = await c.post("/v1/splices", json=_splice(4.0 + _fresh(k)))
            latencies.append(1000 * (time.perf_counter() - t))
            statuses[str(r.status_code)] += 1
            k += 1
            await asyncio.sleep(0.5)
    return latencies, statuses


async def _probe(url: str, seconds: float) -> dict:
    stop = time.monotonic() + seconds
    ws_url = url.replace("http", "ws") + "/v1/stream"
    lateness, health, (other, other_status) = await asyncio.gather(
        _healthy_stream(ws_url, seconds), _poll_health(url, stop), _other_user(url, stop)
    )
    return {
        "stream_lateness_p99_ms": float(np.percentile(lateness, 99)),
        "stream_lateness_max_ms": float(np.max(lateness)),
        "healthz_p99_ms": float(np.percentile(health, 99)),
        "other_splice_p50_ms": float(np.percentile(other, 50)),
        "other_splice_max_ms": float(np.max(other)),
        "other_splice_statuses": dict(other_status),
    }


def measure(server: Server, load: str, seconds: float) -> dict:
    out: mp.Queue = mp.get_context("spawn").Queue()
    abuser = None
    if load != "none":
        abuser = mp.get_context("spawn").Process(target=_abuse, args=(server.url, load, seconds, out))
        abuser.start()
        time.sleep(0.5)  # the load is on before the probes start
    rss_before = server.rss_mb()
    row = {"load": load, **asyncio.run(_probe(server.url, seconds))}
    row["rss_mb_before"], row["rss_mb_after"] = rss_before, server.rss_mb()
    if abuser is not None:
        abuser.join(180)
        row["abuser_statuses"] = out.get(timeout=5) if abuser.exitcode == 0 else {"crashed": abuser.exitcode}
    # Work the abuser left behind: the server should be idle again at once.
    cpu = server.cpu_seconds()
    time.sleep(2.0)
    row["cpu_s_in_2s_after"] = round(server.cpu_seconds() - cpu, 2)
    return row


def print_table(rows: list[dict]) -> None:
    print(
        f"{'compute':9} | {'load':8} | {'stream lateness p99 / max ms':>28} | {'/healthz p99 ms':>15} | "
        f"{'other 4 s splice p50 / max ms':>29} | {'RSS MB':>11} | {'CPU 2 s after':>13} | abuser answers"
    )
    for r in rows:
        print(
            f"{r['compute']:9} | {r['load']:8} | "
            f"{r['stream_lateness_p99_ms']:13.1f} / {r['stream_lateness_max_ms']:12.1f} | "
            f"{r['healthz_p99_ms']:15.1f} | {r['other_splice_p50_ms']:14.0f} / {r['other_splice_max_ms']:12.0f} | "
            f"{r['rss_mb_before']:4.0f}->{r['rss_mb_after']:4.0f} | {r['cpu_s_in_2s_after']:13.2f} | "
            f"{r.get('abuser_statuses', '-')} (other user: {r['other_splice_statuses']})"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loads", nargs="+", choices=LOADS, default=list(LOADS))
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument(
        "--compute",
        nargs="+",
        choices=("processes", "threads"),
        default=["processes", "threads"],
        help="where the server computes (MOTIONSPLICE_COMPUTE_PROCESSES): each is measured in turn",
    )
    args = parser.parse_args()
    # The server's own defaults for the limits bench_server lifts for the other benchmarks.
    # (Settings without a field: an older server, measured with PYTHONPATH pointing at its code.)
    fields = Settings.model_fields
    limits = {name: fields[name].default for name in ("rate_limit_per_s", *COMPUTE_LIMITS) if name in fields}
    rows = []
    for compute in args.compute:
        server = Server(**limits, compute_processes=compute == "processes")
        try:
            # Warm up: the first splice with two reaches builds per-database work (seconds, once).
            httpx.post(server.url + "/v1/splices", json=_splice(4.0), timeout=120)
            rows += [{"compute": compute, **measure(server, load, args.seconds)} for load in args.loads]
        finally:
            server.stop()
    print_table(rows)
    OUT.mkdir(exist_ok=True)
    (OUT / "abuse.json").write_text(json.dumps({"seconds": args.seconds, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
