"""Probes and metrics: open (no API key), never rate limited."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from ..models import Status
from ..state import State
from .common import ERRORS

router = APIRouter(tags=["ops"])


@router.get("/healthz", response_model=Status)
async def healthz() -> dict:
    """The process is alive (no auth)."""
    return {"status": "ok"}


@router.get("/readyz", response_model=Status, responses={503: ERRORS[503]})
async def readyz(state: State) -> dict:
    """The databases are loaded and every precomputation is done (no auth)."""
    state.require_backend()
    return {"status": "ready"}


@router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
async def metrics(state: State) -> Response:
    """Prometheus metrics (no auth)."""
    return Response(state.metrics.render(), media_type=state.metrics.content_type)
