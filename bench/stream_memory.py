"""Memory per open stream: what the k8s and compose limits are set from (docs/scaling.md).

A server (`motionsplice serve`, one worker, its compute workers) runs in a subprocess. The
server's memory (PSS of its process tree: pages the forked compute workers share count once)
is read idle, then with N distinct 60 s realtime streams open in each encoding (JSON without
positions, the default; binary with positions, the largest). Each stream holds its splice in
the cache and its frames encoded once; the difference over N is the memory per stream.

    .venv/bin/python bench/stream_memory.py            # N = 12
    .venv/bin/python bench/stream_memory.py --n 24
Prints the table; writes bench/out/stream_memory.json.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from pathlib import Path

import websockets
from bench_server import Server

OUT = Path(__file__).resolve().parent / "out"
ENCODINGS = (("json", False), ("binary", True))


def _start(k: int, encoding: str, positions: bool) -> dict:
    request = {"locomotion": "walk", "duration_s": 55.0 + k / 1000, "left": {"action": "drink"}}
    return {"type": "start", "request": request, "encoding": encoding, "positions": positions, "pace": "realtime"}


async def _hold(url: str, start: dict, opened: asyncio.Event, done: asyncio.Event) -> None:
    async with websockets.connect(url, max_size=None) as ws:
        await ws.send(json.dumps(start))
        await ws.recv()  # header
        await ws.recv()  # a first frame: the frames are encoded
        opened.set()
        while not done.is_set():
            await asyncio.wait_for(ws.recv(), 30)


async def _measure(server: Server, n: int, encoding: str, positions: bool, first_k: int) -> dict:
    url = server.url.replace("http", "ws") + "/v1/stream"
    before, server_before = server.rss_mb(), server.rss_mb(children=False)
    done = asyncio.Event()
    opened = [asyncio.Event() for _ in range(n)]
    tasks = []
    for i in range(n):  # one at a time: each splice computes, then its stream runs
        tasks.append(asyncio.create_task(_hold(url, _start(first_k + i, encoding, positions), opened[i], done)))
        await asyncio.wait_for(opened[i].wait(), 120)
    await asyncio.sleep(1.0)
    during, server_during = server.rss_mb(), server.rss_mb(children=False)
    done.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return {
        "encoding": encoding,
        "positions": positions,
        "streams": n,
        "pss_mb_before": round(before, 1),
        "pss_mb_open": round(during, 1),
        "mb_per_stream": round((during - before) / n, 2),
        # the server process alone (without its compute workers' heaps, which grow to their
        # largest job's working set and stay: a constant, not a cost per stream)
        "server_mb_per_stream": round((server_during - server_before) / n, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=12)
    args = parser.parse_args()
    server = Server(max_streams=4 * args.n)
    try:
        time.sleep(1.0)
        idle = server.rss_mb()
        rows = [asyncio.run(_measure(server, args.n, enc, pos, 100 * i)) for i, (enc, pos) in enumerate(ENCODINGS)]
    finally:
        server.stop()
    print(f"idle server (PSS of the process tree): {idle:.0f} MB")
    for r in rows:
        print(
            f"{r['encoding']:6} positions={r['positions']!s:5} {r['streams']} streams: "
            f"{r['pss_mb_before']:.0f} -> {r['pss_mb_open']:.0f} MB, {r['mb_per_stream']:.1f} MB per stream "
            f"({r['server_mb_per_stream']:.1f} in the server process)"
        )
    OUT.mkdir(exist_ok=True)
    (OUT / "stream_memory.json").write_text(json.dumps({"idle_pss_mb": idle, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
