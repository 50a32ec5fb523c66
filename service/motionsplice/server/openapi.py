"""The OpenAPI schema plus the websocket's client messages (OpenAPI cannot describe a websocket).

The messages are pydantic models all the same, published under components/schemas and listed
in `x-websocket`, so SDKs in other languages can generate them (docs/protocol.md).
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from .models import StartMessage, StopMessage, UpdateMessage

STREAM_PATH = "/v1/stream"
CLIENT_MESSAGES = (StartMessage, UpdateMessage, StopMessage)


def schema_with_stream_messages(app: FastAPI) -> dict:
    """The app's schema (built once) with the stream's client messages added."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        schemas = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in CLIENT_MESSAGES:
            definition = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, sub in definition.pop("$defs", {}).items():
                schemas.setdefault(name, sub)
            schemas[model.__name__] = definition
        schema["x-websocket"] = {
            "path": STREAM_PATH,
            "client_messages": [f"#/components/schemas/{m.__name__}" for m in CLIENT_MESSAGES],
            "reference": "docs/protocol.md",
        }
        app.openapi_schema = schema
    return app.openapi_schema


def install_openapi(app: FastAPI) -> None:
    app.openapi = lambda: schema_with_stream_messages(app)
