"""Client SDK numbers: frame decoding (binary vs JSON), PosePlayer cost, live stream throughput,
time to first frame, and PosePlayer starvation on a realtime stream at 144 Hz.

    .venv/bin/python bench/client.py                        # starts its own server (~40 s to load)
    .venv/bin/python bench/client.py --url http://127.0.0.1:8000 --runs 5
Writes bench/out/client.json. Medians over runs (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import numpy as np
from bench_server import Server
from motionsplice_client import (
    Frame,
    HandTask,
    PosePlayer,
    SpliceClient,
    SpliceRequest,
    decode_binary_frame,
    encode_binary_frame,
    frame_from_json,
)

OUT = Path(__file__).resolve().parent / "out"
REQUEST = SpliceRequest("walk", 4.0, left=HandTask("reach", (0.45, 1.3, 2.6)), on_unreachable="clamp")
JOINTS = 31  # the CMU rig


def median_us(fn, repeats: int, inner: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return float(np.median(times) * 1e6)


def offline(repeats: int) -> dict:
    rng = np.random.default_rng(0)
    rot = rng.normal(size=(JOINTS, 4))
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    pos = rng.normal(size=(JOINTS, 3))
    out = {}
    for positions in (False, True):
        frame = Frame(12, 0.2, np.array([0.1, 0.9, 1.2]), rot, pos if positions else None)
        data = encode_binary_frame(frame)
        msg = {"type": "frame", "seq": 12, "t": 0.2, "root": [0.1, 0.9, 1.2], "rot": np.round(rot, 6).tolist()}
        if positions:
            msg["pos"] = np.round(pos, 6).tolist()
        text = json.dumps(msg)
        binary = median_us(lambda d=data, p=positions: decode_binary_frame(d, JOINTS, p), repeats, 2000)
        as_json = median_us(lambda t=text: frame_from_json(json.loads(t)), repeats, 500)
        key = "with_positions" if positions else "rotations_only"
        out[key] = {
            "binary_bytes": len(data),
            "json_bytes": len(text),
            "binary_decode_us": round(binary, 2),
            "json_decode_us": round(as_json, 2),
            "json_over_binary": round(as_json / binary, 1),
        }
    # PosePlayer: one push per 60 Hz frame, 2.4 samples per frame (144 Hz), per frame cost.
    frames = [Frame(i, i / 60, np.array([0, 0.9, i / 60]), rot, None) for i in range(240)]

    def play() -> None:
        player = PosePlayer(60.0)
        now = 0.0
        for f in frames:
            player.push(f, f.t)
            for _ in range(2):
                player.sample(now)
                now += 1 / 144
        player.sample(now)

    per_frame = median_us(play, repeats, 1) / len(frames)
    out["pose_player_us_per_frame_push_plus_2_4_samples"] = round(per_frame, 1)
    return out


def live(url: str, runs: int) -> dict:
    out: dict = {}
    with SpliceClient(url) as client:
        client.splice(REQUEST)  # warm the server's cache and code paths
        for encoding in ("binary", "json"):
            rates, ttff = [], []
            for _ in range(runs):
                t0 = time.perf_counter()
                stream = client.stream(REQUEST, encoding=encoding, pace="asap")
                first = None
                n = 0
                for _f in stream:
                    n += 1
                    if first is None:
                        first = time.perf_counter() - t0
                total = time.perf_counter() - t0
                rates.append(n / (total - first))
                ttff.append(first)
            out[f"asap_{encoding}"] = {
                "frames": n,
                "frames_per_s_median": round(float(np.median(rates))),
                "time_to_first_frame_ms_median": round(float(np.median(ttff)) * 1000, 1),
            }
        out["asap_binary_over_json_rate"] = round(
            out["asap_binary"]["frames_per_s_median"] / out["asap_json"]["frames_per_s_median"], 2
        )
        # Realtime stream played at 144 Hz: how often the player had nothing to interpolate.
        starved, delays = [], []
        for _ in range(max(1, runs // 2)):
            player = PosePlayer(60.0)
            stream = client.stream(REQUEST, encoding="binary", pace="realtime")

            def receive(s=stream, p=player) -> None:
                for f in s:
                    p.push(f, time.monotonic())
                p.finish()

            th = threading.Thread(target=receive)
            th.start()
            flags, tick, next_tick = [], 1 / 144, time.monotonic()
            while th.is_alive():
                pose = player.sample(time.monotonic())
                if pose is not None and 0.1 < pose.t < 3.9:
                    flags.append(pose.extrapolated or pose.held)
                    delays.append(pose.delay_s)
                next_tick += tick
                time.sleep(max(0.0, next_tick - time.monotonic()))
            th.join()
            starved.append(float(np.mean(flags)))
        out["realtime_144hz_player"] = {
            "fraction_extrapolated_or_held_median": round(float(np.median(starved)), 4),
            "playback_delay_ms_median": round(float(np.median(delays)) * 1000, 1),
            "gaps_last_run": stream.gaps,
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default=None, help="a running server (default: start one)")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    result = {"offline": offline(args.runs)}
    print(json.dumps(result, indent=2))
    server = None if args.url else Server()
    try:
        result["live"] = live(args.url or server.url, args.runs)
    finally:
        if server is not None:
            server.stop()
    print(json.dumps(result["live"], indent=2))
    OUT.mkdir(exist_ok=True)
    (OUT / "client.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT / 'client.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
