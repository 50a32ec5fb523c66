"""Server start-up: time to ready for 1, 2 and 4 servers started at once, BLAS pinned or not.

Issue 15: numpy's OpenBLAS starts a thread per core in every process and its idle threads spin,
so servers (or workers) sharing few cores fight while they load. Each configuration starts N
`motionsplice serve` processes at once on loopback (each its own port, one worker) and measures
the wall time until every one answers GET /readyz 200, loading

  archive   a baked database (`motionsplice bake`, the built-in one), what a deployment ships
  built-in  the built-in database built at start-up

with BLAS threads pinned per process (MOTIONSPLICE_BLAS_THREADS=1, the default) and unpinned
(MOTIONSPLICE_BLAS_THREADS=0 and no OPENBLAS/OMP/MKL_NUM_THREADS: the previous behaviour).
`serve --workers N` (one server, N workers) is timed too, pinned and not, to its first ready
answer. Medians over --repeats.

Run: .venv/bin/python bench/startup.py [--repeats 3] [--counts 1 2 4]  -> table, bench/out/startup.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_server import free_port

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable).with_name("motionsplice")
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
TIMEOUT_S = 300.0


def _env(pinned: bool, data: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in BLAS_ENV and not k.startswith("MOTIONSPLICE_")}
    env.update(MOTIONSPLICE_LOG_LEVEL="warning", MOTIONSPLICE_BLAS_THREADS="1" if pinned else "0")
    if data:
        env["MOTIONSPLICE_DATA"] = data
    return env


def time_to_ready(count: int, pinned: bool, data: str | None, workers: int = 1) -> float:
    """Seconds from starting `count` servers at once until each answers /readyz 200."""
    ports = [free_port() for _ in range(count)]
    procs = []
    t0 = time.perf_counter()
    try:
        for port in ports:
            cmd = [str(EXE), "serve", "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers)]
            procs.append(
                subprocess.Popen(cmd, env=_env(pinned, data), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            )
        waiting = set(ports)
        with httpx.Client(timeout=1.0) as client:
            while waiting:
                if time.perf_counter() - t0 > TIMEOUT_S:
                    raise RuntimeError(f"{len(waiting)} servers not ready after {TIMEOUT_S} s")
                for proc in procs:
                    if proc.poll() is not None:
                        raise RuntimeError(f"a server exited with {proc.returncode}")
                for port in list(waiting):
                    try:
                        if client.get(f"http://127.0.0.1:{port}/readyz").status_code == 200:
                            waiting.discard(port)
                    except httpx.HTTPError:
                        pass
                time.sleep(0.05)
        return time.perf_counter() - t0
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--counts", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--no-builtin", action="store_true", help="archive only (the built-in build is slower)")
    args = parser.parse_args()
    out: dict = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()},
        "repeats": args.repeats,
        "servers": {},
        "workers": {},
    }
    with tempfile.TemporaryDirectory(prefix="motionsplice-startup-") as tmp:
        archive = str(Path(tmp) / "builtin.npz")
        subprocess.run([str(EXE), "bake", archive], check=True, capture_output=True)
        sources = {"archive": archive} if args.no_builtin else {"archive": archive, "built-in": None}
        for source, data in sources.items():
            for count in args.counts:
                row = {}
                for pinned in (False, True):  # alternating, so both see the same machine load
                    row["pinned" if pinned else "unpinned"] = []
                for _ in range(args.repeats):
                    for pinned in (False, True):
                        row["pinned" if pinned else "unpinned"].append(time_to_ready(count, pinned, data))
                out["servers"][f"{source}/{count}"] = {
                    k: {"s": v, "median_s": statistics.median(v)} for k, v in row.items()
                }
        for count in args.counts:
            if count == 1:
                continue
            row = {"pinned": [], "unpinned": []}
            for _ in range(args.repeats):
                for pinned in (False, True):
                    row["pinned" if pinned else "unpinned"].append(time_to_ready(1, pinned, archive, workers=count))
            out["workers"][f"archive/{count}"] = {k: {"s": v, "median_s": statistics.median(v)} for k, v in row.items()}
    print(f"{'servers at once':24} {'unpinned s':>11} {'pinned s':>9} {'ratio':>6}")
    for key, row in {**out["servers"], **{f"--workers {k}": v for k, v in out["workers"].items()}}.items():
        a, b = row["unpinned"]["median_s"], row["pinned"]["median_s"]
        print(f"{key:24} {a:11.2f} {b:9.2f} {a / b:6.2f}")
    path = ROOT / "bench" / "out" / "startup.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path} (load {out['machine']['load'][0]:.1f})")


if __name__ == "__main__":
    main()
