"""The network edge: FastAPI app, REST, websocket streams, settings, metrics, logs.

No maths here: messages are validated (pydantic), translated to library calls, and back.
"""

from .app import create_app
from .settings import Settings

__all__ = ["Settings", "create_app"]
