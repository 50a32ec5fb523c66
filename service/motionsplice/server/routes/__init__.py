"""The routes, one module-level `APIRouter` per area; `ROUTERS` is what the app includes."""

from __future__ import annotations

from . import data, ops, splices, stream, viewer

ROUTERS = (ops.router, data.router, splices.router, stream.router, viewer.router)

__all__ = ["ROUTERS"]
