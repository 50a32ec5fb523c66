"""What the app holds between requests (`ServiceState`), how it loads, and the route dependencies.

Loading runs in a worker thread while the server already listens: /healthz answers at once,
/readyz and the /v1 API answer 503 until the database is loaded and the splicer built.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.requests import HTTPConnection

from motionsplice.errors import MotionspliceError
from motionsplice.method.request import SpliceRequest, request_to_json

from .backend import Backend, BackendLoader
from .compute import ComputeGate
from .errors import ServiceError, load_failed, not_ready
from .metrics import Metrics
from .security import RateLimiter, client_key
from .settings import Settings
from .splice_ids import BoundedCache, encode_id

log = logging.getLogger("motionsplice.server")

# Frames held by the splice cache across entries (~60 s of 60 fps motion x 16).
CACHE_MAX_FRAMES = 60_000


class ServiceState:
    """Settings, the loaded backend (once ready), compute threads, cache, limits and counters."""

    def __init__(self, settings: Settings, loader: BackendLoader):
        self.settings = settings
        self.limits = settings.limits()
        self.loader = loader
        self.metrics = Metrics()
        self.backend: Backend | None = None
        self.load_error: str | None = None
        self.gate: ComputeGate | None = None  # made in the lifespan (it holds workers and a semaphore)
        self.cache = BoundedCache(settings.splice_cache_size, CACHE_MAX_FRAMES)
        self.rate = RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst)
        self.active_streams = 0
        self.streams_by_client: dict[str, int] = {}  # open streams per address
        # Called once when the load fails (`motionsplice serve` stops uvicorn with it).
        self.on_load_failed: Callable[[], None] | None = None

    def unavailable(self) -> ServiceError | None:
        """Why the API cannot answer yet (still loading, or the load failed), or None when ready."""
        if self.backend is not None:
            return None
        return load_failed(self.load_error) if self.load_error else not_ready()

    def require_backend(self) -> Backend:
        if self.backend is None:
            raise self.unavailable()
        return self.backend

    async def compute(self, kind: str, client: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a splice computation for `client` in a compute worker, never on the event loop
        (or a ServiceError at once when the pool or the client's budget is full: compute.py)."""
        started = time.perf_counter()
        try:
            return await self.gate.run(client, fn, *args)
        finally:
            self.metrics.splice_compute.labels(kind).observe(time.perf_counter() - started)

    def splice_id(self, request: SpliceRequest) -> str:
        payload = {"db": self.require_backend().name, "request": request_to_json(request)}
        return encode_id(payload, self.settings.id_secret)

    async def cached_splice(self, request: SpliceRequest, client: str):
        """The splice of a request: from the cache (splices are deterministic), else computed."""
        splice_id = self.splice_id(request)
        result = self.cache.get(splice_id)
        if result is None:
            backend = self.require_backend()
            result = await self.compute("splice", client, backend.splice, request)
            self.cache.put(splice_id, result, int(result.clip.num_frames))
        return result

    async def load(self) -> None:
        """Load the backend on a thread; a failure is kept in load_error (and logged)."""
        started = time.perf_counter()
        try:
            backend = await asyncio.get_running_loop().run_in_executor(None, self.loader, self.settings)
        except asyncio.CancelledError:
            raise
        except Exception as e:  # reported by /readyz, and by the lifespan when it waits for the load
            self.load_error = f"{type(e).__name__}: {e}"
            # The library's errors name the file and the problem; anything else is a bug: trace it.
            trace = None if isinstance(e, MotionspliceError) else e
            log.critical("database load failed", extra={"error": self.load_error}, exc_info=trace)
            return
        self.gate.attach(backend)
        self.backend = backend
        log.info(
            "ready",
            extra={
                "database": backend.name,
                "locomotion": sorted(backend.db.locomotion),
                "load_s": round(time.perf_counter() - started, 3),
            },
        )


# -- dependencies for the routes ------------------------------------------------------------------
def get_state(connection: HTTPConnection) -> ServiceState:
    return connection.app.state.service


def get_backend(request: Request) -> Backend:
    """The loaded backend, or 503 while loading / after a failed load."""
    return get_state(request).require_backend()


def get_client(connection: HTTPConnection) -> str:
    """Who a computation is for (its budget): the client's address."""
    return client_key(connection.scope)


State = Annotated[ServiceState, Depends(get_state)]
Client = Annotated[str, Depends(get_client)]
LoadedBackend = Annotated[Backend, Depends(get_backend)]
