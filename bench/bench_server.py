"""The service under benchmark: `motionsplice serve` in a subprocess on loopback.

Shared by the benchmarks that need a live server (load, soak, service, client).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`motionsplice serve` in a subprocess, with process-tree CPU and RSS readings."""

    def __init__(
        self, workers: int = 1, ready_timeout_s: float = 300.0, service_path: Path | None = None, **settings: object
    ):
        """settings: MOTIONSPLICE_<NAME> values by lower-case name (max_streams=2000, ...);
        service_path: another checkout's `service/` to serve (a side-by-side comparison)."""
        self.port = free_port()
        # Benchmarks load from one address: no per-client limits unless asked (bench/abuse.py does).
        unlimited = {
            "compute_jobs_per_client": 100_000,
            "compute_budget_s_per_min": 0,
            "compute_queue": 100_000,
            "max_streams_per_client": 100_000,
            "max_connections_per_client": 0,
        }
        settings = {"rate_limit_per_s": 0, "log_level": "warning", **unlimited, **settings}
        env = dict(os.environ, **{f"MOTIONSPLICE_{k.upper()}": str(v) for k, v in settings.items()})
        if service_path is not None:  # first on the path, before whatever the caller had there
            env["PYTHONPATH"] = os.pathsep.join(p for p in (str(service_path), env.get("PYTHONPATH")) if p)
        exe = Path(sys.executable).with_name("motionsplice")
        self.proc = subprocess.Popen(
            [str(exe), "serve", "--host", "127.0.0.1", "--port", str(self.port), "--workers", str(workers)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + ready_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("server did not become ready")

    def _tree(self) -> list[int]:
        pids, frontier = [self.proc.pid], [self.proc.pid]
        while frontier:
            pid = frontier.pop()
            try:
                children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
            except OSError:
                continue
            pids += [int(c) for c in children]
            frontier += [int(c) for c in children]
        return pids

    def cpu_seconds(self) -> float:
        total = 0.0
        for pid in self._tree():
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
            except OSError:
                pass
        return total

    def rss_mb(self, children: bool = True) -> float:
        """Memory of the process tree: each process's proportional set size (PSS), so pages the
        forked compute workers share with the server count once, not once per process."""
        total = 0
        for pid in self._tree() if children else [self.proc.pid]:
            try:
                for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                    if line.startswith("Pss:"):
                        total += int(line.split()[1])
            except OSError:
                pass
        return total / 1024.0

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
