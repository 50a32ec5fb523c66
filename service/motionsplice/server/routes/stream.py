"""The websocket route; the stream itself is server/streaming.py (protocol: docs/protocol.md)."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket

from ..state import get_state
from ..streaming import serve_stream

router = APIRouter()


@router.websocket("/v1/stream")
async def stream(websocket: WebSocket) -> None:
    await serve_stream(websocket, get_state(websocket))
