"""The SDK's request dataclasses match the server's request schema field for field.

Read from the checked-in openapi/openapi.json (which tests/test_service_openapi.py keeps equal to
the app's): every property of each request component, its name, default and nesting, against the
client dataclass of the same name, so the two cannot drift apart again. A field added to the
library's request (motionsplice.method.request) fails here until the SDK has it too.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from motionsplice_client import Character, HandTask, SpliceRequest, StartPose

SCHEMA = json.loads((Path(__file__).resolve().parents[1] / "openapi" / "openapi.json").read_text())
COMPONENTS = SCHEMA["components"]["schemas"]
CLIENT_CLASSES = {cls.__name__: cls for cls in (SpliceRequest, HandTask, StartPose, Character)}
REQUIRED = "<required>"


def _ref_name(prop: dict) -> str | None:
    refs = [p["$ref"] for p in [prop, *prop.get("anyOf", [])] if "$ref" in p]
    return refs[0].rsplit("/", 1)[-1] if refs else None


def _nullable(prop: dict) -> bool:
    return any(p.get("type") == "null" for p in prop.get("anyOf", []))


def schema_defaults(name: str) -> dict[str, Any]:
    """Each property's default as JSON (a nested component's own defaults when it has none)."""
    component = COMPONENTS[name]
    out = {}
    for key, prop in component["properties"].items():
        if key in component.get("required", []):
            out[key] = REQUIRED
        elif "default" in prop:
            out[key] = prop["default"]
        elif _nullable(prop):
            out[key] = None  # FastAPI leaves `"default": null` out of the schema
        else:
            out[key] = schema_defaults(_ref_name(prop))  # a default_factory of the nested type
    return out


def _as_json(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return value.to_json()
    if isinstance(value, tuple | list):
        return [_as_json(v) for v in value]
    return value


def client_defaults(cls: type) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = _as_json(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = _as_json(f.default_factory())
        else:
            out[f.name] = REQUIRED
    return out


@pytest.mark.parametrize("name", sorted(CLIENT_CLASSES))
def test_client_request_fields_match_the_server_schema(name):
    cls = CLIENT_CLASSES[name]
    assert name in COMPONENTS, f"openapi.json has no {name} component"
    server, client = schema_defaults(name), client_defaults(cls)
    assert set(client) == set(server), (
        f"{name}: client-only {set(client) - set(server)}, server-only {set(server) - set(client)}"
    )
    for key, default in server.items():
        assert client[key] == default, f"{name}.{key}: client default {client[key]!r}, server {default!r}"
    # Nesting: a field holding another component is typed with the client class of that name.
    types = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    for key, prop in COMPONENTS[name]["properties"].items():
        ref = _ref_name(prop)
        if ref is not None:
            assert ref in CLIENT_CLASSES and ref in types[key], f"{name}.{key} should hold a {ref}"


@pytest.mark.parametrize("name", sorted(CLIENT_CLASSES))
def test_client_request_fields_are_in_the_library_order(name):
    # Positional construction (SpliceRequest("walk", 4.0, ...)) means what it means on the server.
    from motionsplice.method import request

    library = [f.name for f in dataclasses.fields(getattr(request, name))]
    assert [f.name for f in dataclasses.fields(CLIENT_CLASSES[name])] == library


def test_the_client_body_is_what_the_server_validates():
    from motionsplice.method.request import request_from_json, request_to_json

    body = SpliceRequest(
        "walk",
        3.0,
        StartPose((1.0, 0.0, 2.0), 90.0),
        Character(1.6),
        left=HandTask("reach", (0.3, 1.2, 1.5), contact_time_s=1.2),
        right=HandTask("drink", start_time_s=0.5),
        on_unreachable="clamp",
    ).to_json()
    assert request_to_json(request_from_json(body)) == body  # every field sent, none renamed or dropped
