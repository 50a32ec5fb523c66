"""Soak: realtime streams for 10 minutes at half the load benchmark's largest good N.

Clients (separate processes) open stream after stream; the server's RSS is sampled every
10 s. A leak shows as a positive trend: we fit a line to the samples after a warm-up and
report its slope (MB per minute) beside the noise of the samples.

    make soak                                   # 10 minutes, N from bench/out/load.json
    .venv/bin/python bench/soak.py --minutes 2 --n 20
Writes bench/out/soak.json and bench/out/soak.png.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import time

import numpy as np
import websockets
from bench_server import Server
from load import OUT, STREAM_REQUEST, set_stream_duration


def _client_process(ws_url: str, count: int, until: float, seed: int, queue: mp.Queue) -> None:
    async def loop_streams(k: int) -> tuple[int, int]:
        streams, errors = 0, 0
        await asyncio.sleep(k * 0.05)
        while time.time() < until:
            try:
                async with websockets.connect(ws_url, max_size=None, open_timeout=30) as ws:
                    await ws.send(json.dumps({"type": "start", "request": STREAM_REQUEST, "encoding": "binary"}))
                    async for msg in ws:
                        if isinstance(msg, str) and json.loads(msg).get("type") in ("end", "error"):
                            break
                streams += 1
            except (OSError, websockets.WebSocketException):
                errors += 1
                await asyncio.sleep(1)
        return streams, errors

    async def main() -> list:
        return await asyncio.gather(*(loop_streams(seed * 1000 + k) for k in range(count)))

    queue.put(asyncio.run(main()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--n", type=int, default=None, help="default: half of load.json's largest good N")
    ap.add_argument("--sample-s", type=float, default=10.0)
    ap.add_argument("--stream-s", type=float, default=8.0)
    args = ap.parse_args()
    n = args.n
    if n is None:
        load = json.loads((OUT / "load.json").read_text())
        # The literal criterion, else the one judged against the machine's own scheduling floor.
        good = load["largest_n_within_one_frame"] or load.get("largest_n_within_one_frame_of_idle_baseline", 0)
        n = max(1, good // 2)
    set_stream_duration(args.stream_s)
    server = Server(workers=1, max_streams=2000)
    try:
        ws_url = server.url.replace("http", "ws") + "/v1/stream"
        until = time.time() + args.minutes * 60
        queue: mp.Queue = mp.Queue()
        per = [n // 2 + n % 2, n // 2]
        procs = [mp.Process(target=_client_process, args=(ws_url, c, until, i, queue)) for i, c in enumerate(per) if c]
        for p in procs:
            p.start()
        t0 = time.monotonic()
        samples = []
        while any(p.is_alive() for p in procs):
            samples.append((time.monotonic() - t0, server.rss_mb()))
            print(f"t={samples[-1][0]:6.0f} s  rss={samples[-1][1]:.1f} MB", flush=True)
            time.sleep(args.sample_s)
        results = [queue.get() for _ in procs]
        for p in procs:
            p.join()
    finally:
        server.stop()
    streams = sum(s for chunk in results for s, _ in chunk)
    errors = sum(e for chunk in results for _, e in chunk)
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    warm = t >= min(60.0, t.max() / 4)  # allocator and caches settle first
    slope_mb_per_min, intercept = np.polyfit(t[warm] / 60.0, rss[warm], 1)
    residual_sd = float(np.std(rss[warm] - (slope_mb_per_min * t[warm] / 60.0 + intercept)))
    growth_mb = slope_mb_per_min * (t[warm].max() - t[warm].min()) / 60.0
    # A leak keeps growing: look at the second half on its own too, after any settling.
    late = t >= t.max() / 2
    late_slope = float(np.polyfit(t[late] / 60.0, rss[late], 1)[0]) if late.sum() >= 3 else float("nan")
    late_growth_mb = late_slope * (t[late].max() - t[late].min()) / 60.0
    # A trend is only a trend if it outgrows the noise of the samples.
    trend = bool(growth_mb > max(3 * residual_sd, 5.0) or late_growth_mb > 2.0)
    result = {
        "n": n,
        "minutes": args.minutes,
        "streams_completed": int(streams),
        "stream_errors": int(errors),
        "rss_mb_first": float(rss[warm][0]),
        "rss_mb_last": float(rss[-1]),
        "rss_mb_max": float(rss.max()),
        "slope_mb_per_min": float(slope_mb_per_min),
        "residual_sd_mb": residual_sd,
        "growth_over_window_mb": float(growth_mb),
        "second_half_slope_mb_per_min": late_slope,
        "second_half_growth_mb": float(late_growth_mb),
        "growth_trend": trend,
        "samples": [[float(a), float(b)] for a, b in samples],
    }
    OUT.mkdir(exist_ok=True)
    (OUT / "soak.json").write_text(json.dumps(result, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t / 60, rss, ".-")
    ax.plot(
        t[warm] / 60,
        slope_mb_per_min * t[warm] / 60 + intercept,
        "r--",
        label=f"{slope_mb_per_min:+.2f} MB/min",
    )
    ax.set_xlabel("minutes")
    ax.set_ylabel("server RSS (MB)")
    ax.set_title(f"soak: {n} realtime streams, {streams} streams completed")
    ax.legend()
    fig.tight_layout()
    fig.savefig(OUT / "soak.png", dpi=120)
    print(
        f"soak: N={n}, {streams} streams, {errors} errors, RSS {rss[warm][0]:.1f} -> {rss[-1]:.1f} MB, "
        f"slope {slope_mb_per_min:+.2f} MB/min (noise sd {residual_sd:.2f} MB), second half "
        f"{late_slope:+.3f} MB/min: "
        f"{'GROWTH TREND' if trend else 'no growth trend'}"
    )


if __name__ == "__main__":
    main()
