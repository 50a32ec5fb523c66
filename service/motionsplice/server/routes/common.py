"""What the /v1 routers share: the API key dependency, the documented error answers, and
answering only a client that is still there."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

from fastapi import Depends, Request

from ..errors import ServiceError
from ..models import ErrorResponse
from ..security import require_api_key

ERRORS = {
    400: {"model": ErrorResponse, "description": "Malformed request (e.g. body is not JSON)"},
    401: {"model": ErrorResponse, "description": "Missing or wrong API key"},
    413: {"model": ErrorResponse, "description": "Request body too large"},
    422: {"model": ErrorResponse, "description": "Invalid request, unknown clip/action, unreachable target"},
    429: {
        "model": ErrorResponse,
        "description": "Rate limit or this client's compute share exceeded (see Retry-After)",
    },
    503: {"model": ErrorResponse, "description": "Databases still loading, or the compute queue is full (Retry-After)"},
}
NOT_FOUND = {"model": ErrorResponse, "description": "Unknown or tampered id"}

API_PREFIX = "/v1"
API_DEPENDENCIES = [Depends(require_api_key)]

T = TypeVar("T")
CLIENT_CLOSED_REQUEST = 499  # nginx's status for a client that left before the answer


async def unless_client_leaves(request: Request, work: Awaitable[T]) -> T:
    """`work`'s result, or its cancellation when the client disconnects first: a computation
    still waiting for a worker then never runs (a running one finishes; its splice is cached)."""
    task = asyncio.ensure_future(work)

    async def departed() -> None:
        while (await request.receive())["type"] != "http.disconnect":
            pass

    watcher = asyncio.ensure_future(departed())
    try:
        await asyncio.wait({task, watcher}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        watcher.cancel()
    if not task.done():
        task.cancel()
        raise ServiceError("client_closed_request", "the client left first", status=CLIENT_CLOSED_REQUEST)
    return task.result()
