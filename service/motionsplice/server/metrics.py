"""Prometheus metrics. The registry is made here and only here, so multiprocess mode
(``--workers N`` with ``PROMETHEUS_MULTIPROC_DIR``) can be switched on in `make_registry` alone.
Each app gets its own registry: several apps in one process (tests) never collide."""

from __future__ import annotations

import os
from pathlib import Path

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest, multiprocess
from prometheus_client.exposition import CONTENT_TYPE_LATEST

LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


def make_registry() -> CollectorRegistry:
    return CollectorRegistry(auto_describe=True)


def multiprocess_dir() -> str | None:
    """Set (by `serve --workers N`, or the deployment) when several worker processes share metrics.

    prometheus-client then keeps every value in per-process files in this folder, and a
    scrape of any worker aggregates all of them.
    """
    return os.environ.get("PROMETHEUS_MULTIPROC_DIR") or None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    # A killed worker stays a zombie (signalable) until the supervisor reaps it, which may take
    # a while on a busy machine; on Linux its state says it is dead already.
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def forget_dead_workers(folder: Path) -> None:
    """Drop the live gauges of worker processes that died (a killed worker never decrements its
    open streams): uvicorn's supervisor restarts workers but does not tell prometheus-client."""
    for file in folder.glob("gauge_live*_*.db"):
        pid = file.stem.rsplit("_", 1)[-1]
        if pid.isdigit() and not _alive(int(pid)):
            multiprocess.mark_process_dead(int(pid), str(folder))


class Metrics:
    content_type = CONTENT_TYPE_LATEST

    def __init__(self, registry: CollectorRegistry | None = None):
        self.registry = registry or make_registry()
        r = self.registry
        self.http_requests = Counter(
            "motionsplice_http_requests_total",
            "HTTP requests by route template, method and status",
            ["route", "method", "status"],
            registry=r,
        )
        self.http_latency = Histogram(
            "motionsplice_http_request_duration_seconds",
            "HTTP request latency by route template, method and status",
            ["route", "method", "status"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.active_streams = Gauge(
            "motionsplice_ws_active_streams",
            "Websocket streams currently open",
            registry=r,
            multiprocess_mode="livesum",  # summed over the live worker processes
        )
        self.streams = Counter(
            "motionsplice_ws_streams_total", "Websocket streams ended, by close code", ["close_code"], registry=r
        )
        self.frames_sent = Counter(
            "motionsplice_ws_frames_sent_total", "Frames sent on websocket streams", ["encoding"], registry=r
        )
        self.frames_dropped = Counter(
            "motionsplice_ws_frames_dropped_total",
            "Realtime frames dropped because the client read too slowly (latest wins)",
            registry=r,
        )
        self.send_latency = Histogram(
            "motionsplice_ws_send_latency_seconds",
            "Time from a frame message being due (realtime: its first frame) or queued (asap) to the socket taking it",
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.splice_compute = Histogram(
            "motionsplice_splice_compute_seconds",
            "Computation time (queue and compute worker), by kind",
            ["kind"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.compute_abandoned = Counter(
            "motionsplice_compute_abandoned_total",
            "Computations cancelled while waiting for a compute worker (their client left): never run",
            registry=r,
        )
        self.ws_errors = Counter(
            "motionsplice_ws_errors_total", "Websocket error messages sent, by code", ["code"], registry=r
        )

    def render(self) -> bytes:
        if folder := multiprocess_dir():
            forget_dead_workers(Path(folder))
            # Aggregate across worker processes: a fresh registry reading every worker's files.
            registry = CollectorRegistry()
            multiprocess.MultiProcessCollector(registry)
            return generate_latest(registry)
        return generate_latest(self.registry)
