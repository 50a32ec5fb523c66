"""Parse + forward kinematics of every shared CMU clip: motionsplice vs pybvh, side by side.

Each run reads the file from disk (OS page cache warm) and computes world positions of all
joints for all frames:
  motionsplice: load_bvh(path, scale=CMU_UNIT_M).global_positions()
  pybvh:        read_bvh_file(path, world_up="+y").joint_positions()
(world_up is given so pybvh skips its up-axis auto-detection; that makes pybvh faster, not
slower.) Runs alternate between the two libraries so machine noise hits both alike; we
report the median per clip and the ratio pybvh / motionsplice (> 1 means we are faster),
for wall-clock time and for CPU time of this process (time.process_time: on a shared, busy
machine it excludes the time we wait for a core, so it is the steadier of the two).
The FK results are also compared (max abs difference in metres) so speed is not bought with
wrong answers.

Run: .venv/bin/python bench/bvh_fk.py [--runs 15]   -> prints a table, writes bench/out/bvh_fk.json
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
import pybvh
from motionsplice.core.bvh import CMU_UNIT_M, load_bvh

CLIPS = ("16_21", "16_11", "16_35", "131_01", "143_23", "79_38")
ROOT = Path(__file__).resolve().parents[1]


def cmu_dir() -> Path:
    override = os.environ.get("MOTIONSPLICE_CMU_DIR")
    return Path(override) if override else ROOT.parent / "shared" / "mocap" / "cmu"


def ours(path: Path) -> np.ndarray:
    return load_bvh(path, scale=CMU_UNIT_M).global_positions()


def theirs(path: Path) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pybvh.read_bvh_file(path, world_up="+y").joint_positions()


def cpu_median_ms(fn, runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times) * 1e3


def breakdown(path: Path, runs: int) -> dict[str, float]:
    """Where our time goes (CPU ms): load_bvh, FK, and numpy.loadtxt of the motion block
    alone, which pybvh calls too, so it is a floor both libraries share."""
    data = path.read_bytes()
    body = data[data.index(b"\n", data.index(b"Frame Time")) + 1 :]
    clip = load_bvh(path, scale=CMU_UNIT_M)
    return {
        "ours_load_cpu_ms": cpu_median_ms(lambda: load_bvh(path, scale=CMU_UNIT_M), runs),
        "ours_fk_cpu_ms": cpu_median_ms(clip.global_positions, runs),
        "loadtxt_alone_cpu_ms": cpu_median_ms(lambda: np.loadtxt(io.BytesIO(body), ndmin=2), runs),
    }


def timed(fn, path: Path) -> tuple[float, float, np.ndarray]:
    """(wall seconds, CPU seconds, result)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn(path)
    return time.perf_counter() - wall, time.process_time() - cpu, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15, help="timed runs per clip and library (>= 5)")
    args = parser.parse_args()
    runs = max(5, args.runs)
    folder = cmu_dir()
    rows = []
    print(
        f"{'clip':8} {'frames':>6} {'ours ms':>9} {'pybvh ms':>9} {'ratio':>6} "
        f"{'ours cpu':>9} {'pybvh cpu':>9} {'ratio':>6} {'max |dpos| m':>13}"
    )
    for name in CLIPS:
        path = folder / f"{name}.bvh"
        ours(path), theirs(path)  # warm-up: page cache, imports, scipy/numpy first calls
        t_ours, t_theirs, c_ours, c_theirs = [], [], [], []
        for _ in range(runs):
            t, c, p_ours = timed(ours, path)
            t_ours.append(t)
            c_ours.append(c)
            t, c, p_theirs = timed(theirs, path)
            t_theirs.append(t)
            c_theirs.append(c)
        # pybvh works in file units: scale its positions to metres to compare
        max_diff = float(np.abs(p_ours - p_theirs * CMU_UNIT_M).max())
        med_ours, med_theirs = statistics.median(t_ours), statistics.median(t_theirs)
        cpu_ours, cpu_theirs = statistics.median(c_ours), statistics.median(c_theirs)
        row = {
            "clip": name,
            "frames": int(p_ours.shape[0]),
            "joints": int(p_ours.shape[1]),
            "ours_median_ms": med_ours * 1e3,
            "pybvh_median_ms": med_theirs * 1e3,
            "ratio_pybvh_over_ours": med_theirs / med_ours,
            "ours_cpu_median_ms": cpu_ours * 1e3,
            "pybvh_cpu_median_ms": cpu_theirs * 1e3,
            "cpu_ratio_pybvh_over_ours": cpu_theirs / cpu_ours,
            "max_abs_position_diff_m": max_diff,
            "breakdown": breakdown(path, runs),
        }
        rows.append(row)
        print(
            f"{name:8} {row['frames']:6d} {row['ours_median_ms']:9.2f} {row['pybvh_median_ms']:9.2f} "
            f"{row['ratio_pybvh_over_ours']:6.2f} {row['ours_cpu_median_ms']:9.2f} "
            f"{row['pybvh_cpu_median_ms']:9.2f} {row['cpu_ratio_pybvh_over_ours']:6.2f} {max_diff:13.2e}"
        )
    print("breakdown (cpu ms, median): clip, our load_bvh, our FK, numpy.loadtxt of the body alone")
    for r in rows:
        b = r["breakdown"]
        print(
            f"  {r['clip']:8} {b['ours_load_cpu_ms']:7.2f} {b['ours_fk_cpu_ms']:7.2f} {b['loadtxt_alone_cpu_ms']:7.2f}"
        )
    total_ours = sum(r["ours_median_ms"] for r in rows)
    total_theirs = sum(r["pybvh_median_ms"] for r in rows)
    ratios = [r["ratio_pybvh_over_ours"] for r in rows]
    cpu_ours_total = sum(r["ours_cpu_median_ms"] for r in rows)
    cpu_theirs_total = sum(r["pybvh_cpu_median_ms"] for r in rows)
    cpu_ratios = [r["cpu_ratio_pybvh_over_ours"] for r in rows]
    summary = {
        "runs_per_clip": runs,
        "total_ours_ms": total_ours,
        "total_pybvh_ms": total_theirs,
        "ratio_total": total_theirs / total_ours,
        "ratio_min": min(ratios),
        "ratio_median": statistics.median(ratios),
        "total_ours_cpu_ms": cpu_ours_total,
        "total_pybvh_cpu_ms": cpu_theirs_total,
        "cpu_ratio_total": cpu_theirs_total / cpu_ours_total,
        "cpu_ratio_min": min(cpu_ratios),
        "cpu_ratio_median": statistics.median(cpu_ratios),
        "goal_ratio": 2.0,
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    print(
        f"total    {'':6} {total_ours:9.2f} {total_theirs:9.2f} {summary['ratio_total']:6.2f} "
        f"{cpu_ours_total:9.2f} {cpu_theirs_total:9.2f} {summary['cpu_ratio_total']:6.2f}"
    )
    print(
        f"per-clip ratio (wall) min {summary['ratio_min']:.2f} median {summary['ratio_median']:.2f}; "
        f"(cpu) min {summary['cpu_ratio_min']:.2f} median {summary['cpu_ratio_median']:.2f}; goal >= 2; "
        f"load average {summary['load_average_1min_at_end']:.1f} on {os.cpu_count()} cpus"
    )
    out = {
        "benchmark": "bvh_fk",
        "what": "parse + FK (world positions, all joints, all frames) per CMU clip; median seconds",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "numpy": np.__version__},
        "pybvh_version": pybvh.__version__,
        "clips": rows,
        "summary": summary,
    }
    out_dir = ROOT / "bench" / "out"
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bvh_fk.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {out_dir / 'bvh_fk.json'}")


if __name__ == "__main__":
    main()
