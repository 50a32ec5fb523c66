"""The websocket route; the stream itself is server/streaming.py (protocol: docs/protocol.md)."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket

from ..openapi import STREAM_PATH
from ..state import State
from ..streaming import serve_stream

router = APIRouter()


@router.websocket(STREAM_PATH)
async def stream(websocket: WebSocket, state: State) -> None:
    await serve_stream(websocket, state)
