"""Load benchmark: N concurrent realtime 60 fps websocket streams, and REST splice throughput.

The server runs in its own process (`motionsplice serve`), the clients in separate
processes. For each N: frames delivered per second, lateness against each frame's schedule
(p50/p99, relative to the stream's most punctual message; a message is judged by its first
frame), dropped/missing frames, server CPU and RSS. Reports the largest N with p99 message
lateness under one frame interval (16.7 ms), and within 5 ms of the idle loop's p99, with no
drops. Each N runs once per --frames-per-message value, one after the other on one server:
one frame per message, and several (a client that buffers; each message costs both ends far
more than its frames' bytes). Then REST `POST /v1/splices` throughput with 1 and 2 workers.

    .venv/bin/python bench/load.py            # N = 50 ... 800 (stops past failure), 1 and 4 frames a message
    .venv/bin/python bench/load.py --n 25 50 --stream-s 8 --quick --frames-per-message 1
    .venv/bin/python bench/load.py --compare /tmp/main   # and REST side by side with another checkout
Writes bench/out/load.json and bench/out/load.png.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import os
import resource
import struct
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import websockets
from bench_server import Server

OUT = Path(__file__).resolve().parent / "out"
FRAME_INTERVAL_MS = 1000.0 / 60.0
STREAM_REQUEST = {
    "locomotion": "walk",
    "duration_s": 12.0,
    "left": {"action": "reach", "target": [0.5, 1.25, 6.0]},
    "right": {"action": "drink"},
}


def set_stream_duration(duration_s: float) -> None:
    """Stream length, with the reach target placed where the walker passes mid-stream."""
    STREAM_REQUEST["duration_s"] = duration_s
    STREAM_REQUEST["left"]["target"] = [0.5, 1.25, round(0.6 * duration_s, 3)]


async def _one_stream(ws_url: str, start_delay_s: float, frames_per_message: int, results: list) -> None:
    await asyncio.sleep(start_delay_s)
    arrivals, seqs, times, starts = [], [], [], []  # starts: where each message's frames begin
    dropped = None
    frame_bytes = 0
    start = {"type": "start", "request": STREAM_REQUEST, "encoding": "binary", "pace": "realtime"}
    if frames_per_message > 1:
        start["frames_per_message"] = frames_per_message
    try:
        async with websockets.connect(ws_url, max_size=None, open_timeout=30) as ws:
            await ws.send(json.dumps(start))
            async for msg in ws:
                now = time.monotonic()
                if isinstance(msg, bytes):
                    starts.append(len(arrivals))
                    for offset in range(0, len(msg), frame_bytes):  # the message's frames, back to back
                        seq, t = struct.unpack_from("<If", msg, offset)
                        arrivals.append(now)
                        seqs.append(seq)
                        times.append(t)
                else:
                    data = json.loads(msg)
                    if data.get("type") == "header":
                        frame_bytes = data["layout"]["frame_bytes"]
                    if data.get("type") == "end":
                        dropped = data.get("frames_dropped", 0)
                        break
                    if data.get("type") == "error":
                        print(f"stream error: {data.get('code')}: {data.get('message')}", file=sys.stderr)
                        break
    except (OSError, websockets.WebSocketException):
        pass
    results.append({"arrivals": arrivals, "seqs": seqs, "times": times, "starts": starts, "dropped": dropped})


def _client_process(
    ws_url: str, count: int, ramp_s: float, frames_per_message: int, seed: int, queue: mp.Queue
) -> None:
    rng = np.random.default_rng(seed)

    async def main() -> list:
        results: list = []
        starts = [float(rng.uniform(0, ramp_s)) for _ in range(count)]
        await asyncio.gather(*(_one_stream(ws_url, delay, frames_per_message, results) for delay in starts))
        return results

    streams = asyncio.run(main())
    usage = resource.getrusage(resource.RUSAGE_SELF)
    queue.put({"streams": streams, "cpu_s": usage.ru_utime + usage.ru_stime})


def _idle_baseline_process(seconds: float, queue: mp.Queue) -> None:
    async def main() -> list[float]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        lateness = []
        for k in range(int(seconds * 60)):
            await asyncio.sleep(max(0.0, t0 + k / 60 - loop.time()))
            lateness.append((loop.time() - (t0 + k / 60)) * 1000.0)
        return lateness

    queue.put(asyncio.run(main()))


def idle_baseline(seconds: float) -> dict:
    """The machine's own floor: a bare asyncio loop waking at 60 fps, lateness vs its schedule,
    from its most punctual wake-up as the streams' is from their most punctual message.

    The peer for the streams' numbers: no server, no network, same scheduler.
    """
    queue: mp.Queue = mp.Queue()
    proc = mp.Process(target=_idle_baseline_process, args=(seconds, queue))
    proc.start()
    absolute = np.asarray(queue.get())
    proc.join()
    late = absolute - absolute.min()
    return {
        "seconds": seconds,
        "lateness_ms_p50": float(np.percentile(late, 50)),
        "lateness_ms_p99": float(np.percentile(late, 99)),
        "lateness_ms_max": float(late.max()),
        "absolute_lateness_ms_p99": float(np.percentile(absolute, 99)),  # against the schedule itself
    }


def send_latency_buckets(base_url: str) -> dict[float, float]:
    """Cumulative counts of the server's own send-latency histogram (frame due -> socket)."""
    text = httpx.get(base_url + "/metrics", timeout=10).text
    buckets: dict[float, float] = {}
    for line in text.splitlines():
        if line.startswith("motionsplice_ws_send_latency_seconds_bucket"):
            le = line.split('le="', 1)[1].split('"', 1)[0]
            buckets[float("inf") if le == "+Inf" else float(le)] = float(line.rsplit(" ", 1)[1])
    return buckets


def bucket_quantile(before: dict[float, float], after: dict[float, float], q: float) -> float:
    """Upper bound (ms) of the histogram bucket holding quantile q of the observations in between."""
    edges = sorted(after)
    counts = [after[e] - before.get(e, 0.0) for e in edges]
    if not counts or counts[-1] <= 0:
        return float("nan")
    for edge, count in zip(edges, counts, strict=True):
        if count >= q * counts[-1]:
            return edge * 1000.0
    return float("inf")


def run_streams(
    server: Server, n: int, processes: int, ramp_s: float, frames_per_message: int = 1, reference_every: int = 1
) -> dict:
    """reference_every: the messages starting at a multiple of it are the ones a stream's most
    punctual is taken from (the same frames, so the same sample size, for every series)."""
    ws_url = server.url.replace("http", "ws") + "/v1/stream"
    queue: mp.Queue = mp.Queue()
    per = [n // processes + (1 if i < n % processes else 0) for i in range(processes)]
    cpu0, wall0 = server.cpu_seconds(), time.monotonic()
    hist0 = send_latency_buckets(server.url)
    procs = [
        mp.Process(target=_client_process, args=(ws_url, c, ramp_s, frames_per_message, i, queue))
        for i, c in enumerate(per)
        if c
    ]
    for p in procs:
        p.start()
    rss_samples = []
    results: list = []
    while len(results) < len(procs):
        try:
            results.append(queue.get(timeout=0.5))
        except Exception:
            rss_samples.append(server.rss_mb())
    for p in procs:
        p.join()
    wall = time.monotonic() - wall0
    cpu = server.cpu_seconds() - cpu0
    hist1 = send_latency_buckets(server.url)
    streams = [s for chunk in results for s in chunk["streams"]]
    client_cpu = sum(chunk["cpu_s"] for chunk in results)
    expected = round(STREAM_REQUEST["duration_s"] * 60) + 1
    frames, missing, dropped, failed = 0, 0, 0, 0
    ok = []
    for s in streams:
        if not s["arrivals"] or s["dropped"] is None:
            failed += 1
            continue
        ok.append((np.asarray(s["arrivals"]), np.asarray(s["times"]), np.asarray(s["starts"]), np.asarray(s["seqs"])))
        frames += len(s["arrivals"])
        missing += expected - len(set(s["seqs"]))
        dropped += s["dropped"]
    # Lateness of a frame: how much later than its schedule it came, the schedule being the
    # stream's t against its most punctual message (not its first: that one may come late, and
    # everything measured from it would look early). A message is judged by its first frame.
    lateness = []
    for arr, t, starts, seqs in ok:
        offset = arr - t
        reference = starts[seqs[starts] % reference_every == 0]
        lateness.append((offset - offset[reference if len(reference) else starts].min()) * 1000.0)
    first = [arr[0] for arr, *_ in ok]
    last = [arr[-1] for arr, *_ in ok]
    late = np.concatenate(lateness) if lateness else np.array([np.nan])
    # Steady state: all N streams running (after the ramp's last start, before the first end).
    # Stream starts cost a splice each; that is REST's cost, measured separately below.
    # A message's lateness is its first frame's (the others in it come early): with one frame per
    # message the two are the same; with several, the messages' is the figure to judge by.
    steady, steady_messages = [], []
    if ok:
        window = (max(first) + 0.5, min(last))
        for (arr, _, starts, _), lat in zip(ok, lateness, strict=True):
            inside = (arr > window[0]) & (arr < window[1])
            steady.append(lat[inside])
            steady_messages.append(lat[starts][inside[starts]])
    steady_late = np.concatenate(steady) if steady and sum(map(len, steady)) else np.array([np.nan])
    steady_message_late = np.concatenate(steady_messages) if sum(map(len, steady_messages)) else np.array([np.nan])
    span = (max(last) - min(first)) if first else float("nan")
    return {
        "steady_lateness_ms_p50": float(np.percentile(steady_late, 50)),
        "steady_lateness_ms_p99": float(np.percentile(steady_late, 99)),
        "steady_frames": int(sum(map(len, steady))),
        "steady_message_lateness_ms_p50": float(np.percentile(steady_message_late, 50)),
        "steady_message_lateness_ms_p99": float(np.percentile(steady_message_late, 99)),
        "n": n,
        "frames_per_message": frames_per_message,
        "streams_ok": len(streams) - failed,
        "streams_failed": failed,
        "frames": frames,
        "frames_per_s": frames / span if span else 0.0,
        "lateness_ms_p50": float(np.percentile(late, 50)),
        "lateness_ms_p99": float(np.percentile(late, 99)),
        "lateness_ms_max": float(np.max(late)),
        "frames_dropped": int(dropped),
        "frames_missing": int(missing),
        "server_cpu_percent": 100.0 * cpu / wall,
        # Streaming's cost: frames delivered per second of server CPU (all its processes), i.e.
        # the frames per second one core sustains (stream starts included: one splice for all)
        "frames_per_server_cpu_s": frames / cpu if cpu > 0 else float("nan"),
        "clients_cpu_percent": 100.0 * client_cpu / wall,
        # The server's own view: frame due time -> websocket accepted it (bucket upper bounds).
        "server_send_latency_ms_p50_le": bucket_quantile(hist0, hist1, 0.50),
        "server_send_latency_ms_p99_le": bucket_quantile(hist0, hist1, 0.99),
        "server_rss_mb_max": max(rss_samples) if rss_samples else server.rss_mb(),
        "wall_s": wall,
    }


def rest_throughput(workers: int, seconds: float, concurrency: int, service_path: Path | None = None) -> dict:
    server = Server(workers=workers, max_streams=2000, service_path=service_path)
    try:
        latencies: list[float] = []
        errors = 0

        async def worker(k: int) -> None:
            nonlocal errors
            rng = np.random.default_rng(k)
            async with httpx.AsyncClient(base_url=server.url, timeout=30) as client:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    # Distinct targets, so every request is a real splice (no cache hit).
                    body = {
                        "locomotion": "walk",
                        "duration_s": 4.0,
                        "left": {"action": "reach", "target": [0.45, float(rng.uniform(1.0, 1.4)), 2.0]},
                    }
                    t0 = time.perf_counter()
                    r = await client.post("/v1/splices", json=body)
                    latencies.append(time.perf_counter() - t0)
                    errors += r.status_code != 200

        t0 = time.monotonic()

        async def main() -> None:
            await asyncio.gather(*(worker(k) for k in range(concurrency)))

        asyncio.run(main())
        wall = time.monotonic() - t0
        lat = np.asarray(latencies) * 1000
        return {
            "workers": workers,
            "concurrency": concurrency,
            "requests": len(latencies),
            "errors": errors,
            "requests_per_s": len(latencies) / wall,
            "latency_ms_p50": float(np.percentile(lat, 50)),
            "latency_ms_p99": float(np.percentile(lat, 99)),
        }
    finally:
        server.stop()


def plot(series: dict[int, list[dict]], path: Path, baseline: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    finite = {k: [r for r in rows if np.isfinite(r["steady_message_lateness_ms_p99"])] for k, rows in series.items()}
    if not any(finite.values()):
        return  # no steady state (streams shorter than the ramp)
    fig, ax = plt.subplots(figsize=(6, 4))
    for (per, rows), colour in zip(finite.items(), ("tab:blue", "tab:green", "tab:purple", "tab:brown"), strict=False):
        ns = [r["n"] for r in rows]
        label = f"{per} frame{'s' if per > 1 else ''}/message"
        for q, style in (("p50", "o:"), ("p99", "s-")):  # at least 0.05 ms: a log axis
            values = [max(r[f"steady_message_lateness_ms_{q}"], 0.05) for r in rows]
            ax.plot(ns, values, style, color=colour, label=f"{q}, {label}")
    ax.axhline(FRAME_INTERVAL_MS, color="black", ls="--", label="one frame (16.7 ms)")
    if baseline:
        ax.axhline(baseline["lateness_ms_p99"], color="gray", ls="-.", label="idle asyncio loop p99 (machine floor)")
    ax.set_xlabel("concurrent realtime streams (N)")
    ax.set_ylabel("steady message lateness (ms)")
    ax.set_xscale("log", base=2)
    all_n = sorted({r["n"] for rows in finite.values() for r in rows})
    ax.set_xticks(all_n, [str(n) for n in all_n])
    ax.set_yscale("log")
    ax.set_ylim(bottom=0.05)
    ax.legend(fontsize=7)
    ax.set_title("motionsplice websocket load (loopback, 2 cores)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def rest_compare(other: Path, rounds: int, seconds: float) -> dict:
    """One-worker REST throughput of this checkout and `other`'s service/, in alternating runs
    (ABBA: neither side always goes first while the machine's load drifts)."""
    sides = {"this": Path(__file__).resolve().parents[1] / "service", "other": other / "service"}
    runs: dict[str, list[float]] = {name: [] for name in sides}
    for round_ in range(rounds):
        for name in ("this", "other") if round_ % 2 == 0 else ("other", "this"):
            rate = rest_throughput(1, seconds, concurrency=8, service_path=sides[name])["requests_per_s"]
            runs[name].append(rate)
    medians = {name: float(np.median(values)) for name, values in runs.items()}
    out = {"other_path": str(other), "rounds": rounds, "requests_per_s": runs, "median_requests_per_s": medians}
    out["ratio"] = medians["this"] / medians["other"] if medians["other"] else float("nan")
    print(
        f"REST, one worker, side by side ({rounds} alternating rounds): this {medians['this']:.1f} req/s against "
        f"{medians['other']:.1f} ({other}): {out['ratio']:.2f}x"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[50, 100, 200, 400, 500, 800])
    ap.add_argument("--stream-s", type=float, default=12.0)
    ap.add_argument("--ramp-s", type=float, default=3.0)
    ap.add_argument("--client-processes", type=int, default=2)
    ap.add_argument("--rest-s", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="short REST phase")
    ap.add_argument("--frames-per-message", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--compare", type=Path, help="another checkout (its root) to run REST against, side by side")
    ap.add_argument("--rounds", type=int, default=4, help="--compare: alternating pairs of one-worker REST runs")
    args = ap.parse_args()
    set_stream_duration(args.stream_s)
    OUT.mkdir(exist_ok=True)

    baseline = idle_baseline(min(args.stream_s, 10.0))
    print(
        f"idle baseline (bare asyncio loop at 60 fps, no server): lateness p50={baseline['lateness_ms_p50']:.2f} ms "
        f"p99={baseline['lateness_ms_p99']:.2f} ms max={baseline['lateness_ms_max']:.1f} ms",
        flush=True,
    )
    series: dict[int, list[dict]] = {per: [] for per in args.frames_per_message}
    server = Server(workers=1, max_streams=2000)
    try:
        for n in args.n:  # each N for every frames-per-message in turn: the series side by side
            for per, rows in series.items():
                if rows and (
                    rows[-1]["steady_message_lateness_ms_p99"] > 10 * FRAME_INTERVAL_MS
                    or rows[-1]["streams_failed"] > rows[-1]["n"] // 2
                ):
                    continue  # far past saturation; larger N only takes longer
                row = run_streams(server, n, args.client_processes, args.ramp_s, per, math.lcm(*series))
                rows.append(row)
                print(
                    f"{per} frame(s)/message N={n:4d}  frames/s={row['frames_per_s']:8.0f}  steady message lateness"
                    f" p50={row['steady_message_lateness_ms_p50']:7.2f} ms"
                    f" p99={row['steady_message_lateness_ms_p99']:8.2f} ms "
                    f"(whole run, every frame, p99={row['lateness_ms_p99']:7.1f} ms)  dropped={row['frames_dropped']} "
                    f"missing={row['frames_missing']} failed={row['streams_failed']}  "
                    f"server cpu={row['server_cpu_percent']:4.0f}% (clients {row['clients_cpu_percent']:4.0f}%) "
                    f"send p99<={row['server_send_latency_ms_p99_le']:g} ms  rss={row['server_rss_mb_max']:.0f} MB  "
                    f"frames per server CPU-second={row['frames_per_server_cpu_s']:.0f}",
                    flush=True,
                )
    finally:
        server.stop()

    def largest(rows: list[dict], bound_ms: float) -> int:
        """The largest N with steady-state p99 message lateness under bound_ms, nothing dropped or lost."""
        ok = [
            r["n"]
            for r in rows
            if r["steady_message_lateness_ms_p99"] < bound_ms
            and r["frames_dropped"] == 0
            and r["frames_missing"] == 0
            and r["streams_failed"] == 0
        ]
        return max(ok) if ok else 0

    # Where the machine itself wakes late (a VM's scheduling), judge the server by what it adds.
    floor_ms = baseline["lateness_ms_p99"]
    summary = {
        per: {
            "largest_n_within_one_frame": largest(rows, FRAME_INTERVAL_MS),
            "largest_n_within_one_frame_of_idle_baseline": largest(rows, floor_ms + FRAME_INTERVAL_MS),
            "largest_n_within_5ms_of_idle_baseline": largest(rows, floor_ms + 5.0),
        }
        for per, rows in series.items()
    }
    for per, best in summary.items():
        print(
            f"{per} frame(s)/message, largest N with no drops and steady p99 message lateness under "
            f"{FRAME_INTERVAL_MS:.1f} ms: {best['largest_n_within_one_frame']}; under idle p99 + "
            f"{FRAME_INTERVAL_MS:.1f} ms: {best['largest_n_within_one_frame_of_idle_baseline']}; "
            f"under idle p99 + 5 ms: {best['largest_n_within_5ms_of_idle_baseline']}"
        )
    first = args.frames_per_message[0]

    rest_s = 3.0 if args.quick else args.rest_s
    rest = [rest_throughput(w, rest_s, concurrency=8) for w in (1, 2)]
    for r in rest:
        print(
            f"REST workers={r['workers']}: {r['requests_per_s']:.1f} req/s  p50={r['latency_ms_p50']:.1f} ms  "
            f"p99={r['latency_ms_p99']:.1f} ms  errors={r['errors']}"
        )
    ratio = rest[1]["requests_per_s"] / rest[0]["requests_per_s"] if rest[0]["requests_per_s"] else float("nan")
    print(f"REST throughput ratio 2 workers / 1 worker: {ratio:.2f}")
    compared = None if args.compare is None else rest_compare(args.compare, args.rounds, rest_s)
    result = {
        "machine": {"cpus": os.cpu_count()},
        "stream_request": STREAM_REQUEST,
        "frames_per_message": first,  # of "streams" and the largest-N figures beside it
        "streams": series[first],
        "idle_baseline": baseline,
        **summary[first],
        "by_frames_per_message": {str(per): {"streams": rows, **summary[per]} for per, rows in series.items()},
        "rest": rest,
        "rest_ratio_2w_1w": ratio,
        **({} if compared is None else {"rest_compare": compared}),
    }
    (OUT / "load.json").write_text(json.dumps(result, indent=2))
    plot(series, OUT / "load.png", baseline)
    print(f"wrote {OUT / 'load.json'} and {OUT / 'load.png'}")


if __name__ == "__main__":
    main()
