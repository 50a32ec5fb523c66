"""The FastAPI app: `create_app(settings, loader)` and its lifespan; the parts live beside it.

state.py (what the app holds, loading), security.py (API key, token bucket), middleware.py
(request id, access log, rate and body limits), routes/ (the endpoints), streaming.py (the
websocket), errors.py (error shapes, statuses, close codes), openapi.py (the schema). The web
layer holds no maths: it validates, calls `Backend`, and formats (frames.py).
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from .backend import BackendLoader, load_backend
from .blas import pin_blas_threads
from .compute import ComputeGate
from .errors import install_error_handlers
from .middleware import install_middleware
from .openapi import install_openapi
from .routes import ROUTERS
from .settings import Settings
from .state import ServiceState

log = logging.getLogger("motionsplice.server")

DESCRIPTION = (
    "Motion splicing of concurrent left/right upper-body actions onto locomotion. "
    "Y up, metres, seconds, quaternions (x, y, z, w); the character faces +Z, its left is +X. "
    "Websocket streaming at /v1/stream is described in docs/protocol.md."
)


async def _load_and_report(state: ServiceState) -> None:
    await state.load()
    if state.backend is None and state.settings.exit_on_load_error:
        # A server without its database is useless. `motionsplice serve` installs a hook that
        # stops uvicorn and exits 3 with the reason; under another runner, ask for a shutdown.
        if state.on_load_failed is not None:
            state.on_load_failed()
        else:
            os.kill(os.getpid(), signal.SIGTERM)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    state: ServiceState = app.state.service
    settings = state.settings
    slots = settings.compute_workers or len(os.sched_getaffinity(0))
    state.gate = ComputeGate(
        slots,
        settings.compute_queue,
        settings.compute_jobs_per_client,
        settings.compute_budget_s_per_min,
        processes=settings.compute_processes,
    )
    state.gate.on_abandoned = state.metrics.compute_abandoned.inc
    if settings.api_key is None:
        log.info("no API key: /v1 is open to anyone who reaches the server (set MOTIONSPLICE_API_KEY)")
    if settings.load_in_background:
        loading = asyncio.create_task(_load_and_report(state))
    else:
        # Several workers share one socket: a worker accepts connections only once it is ready.
        loading = asyncio.create_task(state.load())
        await asyncio.shield(loading)
        if state.backend is None:
            raise RuntimeError(f"database load failed: {state.load_error}")
    try:
        yield
    finally:
        loading.cancel()
        state.gate.shutdown()


def create_app(settings: Settings | None = None, loader: BackendLoader | None = None) -> FastAPI:
    """The service. `loader(settings) -> Backend` defaults to the real database + Splicer."""
    settings = settings or Settings()
    pin_blas_threads(settings.blas_threads)  # before the database loads: several processes share the cores
    state = ServiceState(settings, loader or load_backend)
    app = FastAPI(
        title="motionsplice",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        # operationId = the endpoint function's name (stable, readable, used by the links)
        generate_unique_id_function=lambda route: route.name,
    )
    app.state.service = state
    install_error_handlers(app)
    install_middleware(app, state)
    for router in ROUTERS:
        app.include_router(router)
    install_openapi(app)
    return app


def create_app_from_env() -> FastAPI:
    """uvicorn's factory (each worker process): settings from the environment, JSON logs."""
    from .logging import configure_logging

    settings = Settings()
    configure_logging(settings.log_level, settings.log_json, secrets=(settings.api_key,))
    return create_app(settings)
