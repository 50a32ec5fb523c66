"""What the app holds between requests (`ServiceState`), how it loads, and the route dependencies.

Loading runs in a worker thread while the server already listens: /healthz answers at once,
/readyz and the /v1 API answer 503 until the database is loaded and the splicer built.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from collections.abc import Awaitable, Callable, Hashable
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request
from fastapi.requests import HTTPConnection

from motionsplice.core import kernels
from motionsplice.errors import MotionspliceError
from motionsplice.method.request import SpliceRequest, request_to_json
from motionsplice.method.splicer import SpliceResult

from .backend import Backend, BackendLoader
from .compute import ComputeGate
from .errors import ServiceError, load_failed, not_ready
from .frames import FrameData
from .metrics import Metrics
from .security import RateLimiter, client_key
from .settings import Settings
from .splice_ids import BoundedCache, encode_id

log = logging.getLogger("motionsplice.server")
T = TypeVar("T")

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
        self.gate: ComputeGate | None = None  # made in the lifespan (it holds the compute workers)
        self.cache = BoundedCache(settings.splice_cache_size, CACHE_MAX_FRAMES)
        self.frames_cache = BoundedCache(settings.splice_cache_size, CACHE_MAX_FRAMES)  # encoded for streams
        self.flights = SingleFlight()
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

    async def cached_splice(
        self, request: SpliceRequest, client: str, frames_for: tuple[bool, bool] | None = None
    ) -> SpliceResult:
        """The splice of a request: from the cache (splices are deterministic), else computed
        (once for all who ask at the same time). frames_for=(positions, binary): a stream's, whose
        frames a new splice's job encodes too, into the frames cache (`cached_frames` then finds them)."""
        backend = self.require_backend()
        splice_id = self.splice_id(request)

        async def make() -> SpliceResult:
            if frames_for is None:
                return await self.compute("splice", client, backend.splice, request)
            result, frames = await self.compute("splice", client, backend.splice_and_frames, request, *frames_for)
            self.frames_cache.put((splice_id, *frames_for), frames, frames.count)
            return result

        return await self._cached(self.cache, splice_id, make, lambda result: int(result.clip.num_frames))

    async def cached_frames(
        self, request: SpliceRequest, result: SpliceResult, client: str, positions: bool, binary: bool
    ) -> FrameData:
        """A splice's frames encoded for streams (from frame 0), shared by every stream of it."""
        return await self._cached(
            self.frames_cache,
            (self.splice_id(request), positions, binary),
            lambda: self.compute("format", client, FrameData, result.clip, positions, binary),
            lambda frames: frames.count,
        )

    async def _cached(
        self, cache: BoundedCache, key: Hashable, make: Callable[[], Awaitable[T]], frames_of: Callable[[T], int]
    ) -> T:
        """`cache[key]`, else `make()` once for everyone asking meanwhile, kept in the cache."""
        value = cache.get(key)
        if value is not None:
            return value

        async def make_and_keep() -> T:
            value = await make()
            cache.put(key, value, frames_of(value))
            return value

        return await self.flights.run(key, make_and_keep)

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
        # The loaded database is tens of thousands of long-lived objects: out of the garbage collector's
        # sight (its full collections took tens of milliseconds of the event loop, and touched
        # every page the forked workers share with this process).
        gc.collect()
        gc.freeze()
        self.gate.attach(backend)
        self.backend = backend
        log.info(
            "ready",
            extra={
                "database": backend.name,
                "locomotion": sorted(backend.db.locomotion),
                "load_s": round(time.perf_counter() - started, 3),
                "reused_precomputation": bool(getattr(backend.splicer, "reused_precomputation", False)),
                "kernels": kernels.NAME,
            },
        )


class SingleFlight:
    """One computation per key at a time: whoever asks while it runs waits for the same one.
    It is cancelled only when everyone waiting has left (a queued job then never runs)."""

    def __init__(self) -> None:
        self._running: dict[Hashable, list] = {}  # key -> [task, how many wait for it]

    async def run(self, key: Hashable, make: Callable[[], Awaitable[T]]) -> T:
        entry = self._running.get(key)
        if entry is None:
            task = asyncio.ensure_future(make())
            entry = self._running[key] = [task, 0]
            task.add_done_callback(lambda t: self._ended(key, entry, t))
        entry[1] += 1
        try:
            return await asyncio.shield(entry[0])
        finally:
            entry[1] -= 1
            if entry[1] == 0 and not entry[0].done():
                self._ended(key, entry, entry[0])
                entry[0].cancel()

    def _ended(self, key: Hashable, entry: list, task: asyncio.Future) -> None:
        if self._running.get(key) is entry:
            del self._running[key]
        if task.done() and not task.cancelled():
            task.exception()  # retrieved: its waiters got it (none left is not an unhandled error)


# -- dependencies for the routes ------------------------------------------------------------------
# async, though none awaits: FastAPI runs a plain `def` dependency on a worker thread, and those
# hops (four a request) were a third of the event loop's time per refused request in a storm.
async def get_state(connection: HTTPConnection) -> ServiceState:
    return connection.app.state.service


async def get_backend(request: Request) -> Backend:
    """The loaded backend, or 503 while loading / after a failed load."""
    return request.app.state.service.require_backend()


async def get_client(connection: HTTPConnection) -> str:
    """Who a computation is for (its budget): the client's address."""
    return client_key(connection.scope)


State = Annotated[ServiceState, Depends(get_state)]
Client = Annotated[str, Depends(get_client)]
LoadedBackend = Annotated[Backend, Depends(get_backend)]
