"""The network edge: FastAPI app, REST, websocket streams, settings, metrics, logs.

No maths here: messages are validated (pydantic), translated to library calls, and back.
`create_app` and `Settings` load on first use, so `motionsplice info` (which imports the
serve options from `motionsplice.server.__main__`) does not pay for FastAPI.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Settings", "create_app"]


def __getattr__(name: str) -> Any:
    if name == "create_app":
        from .app import create_app

        return create_app
    if name == "Settings":
        from .settings import Settings

        return Settings
    raise AttributeError(name)
