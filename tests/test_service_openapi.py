"""The checked-in OpenAPI schema matches the app, and schemathesis finds no 5xx (or other
contract violations) fuzzing the live server from that schema."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from motionsplice.server.export_openapi import openapi_text

REPO = Path(__file__).resolve().parents[1]
SCHEMA = REPO / "openapi" / "openapi.json"


def test_checked_in_schema_is_current():
    assert SCHEMA.read_text() == openapi_text(), (
        "openapi/openapi.json is stale: run `python -m motionsplice.server.export_openapi` (make openapi)"
    )


def test_schema_bounds_what_the_api_accepts():
    schema = json.loads(SCHEMA.read_text())
    components = schema["components"]["schemas"]
    request = components["SpliceRequest"]  # the library's schema, not a copy
    assert request["additionalProperties"] is False and request["required"] == ["locomotion"]
    duration = request["properties"]["duration_s"]
    # Upper bounds are the server's limits (settings, 422 duration_too_long), not the schema's.
    assert duration["exclusiveMinimum"] == 0 and "maximum" not in duration
    assert "maximum" not in components["Character"]["properties"]["height_m"]
    assert components["StartMessage"]["properties"]["request"] == {"$ref": "#/components/schemas/SpliceRequest"}
    position = components["StartPose"]["properties"]["position"]
    assert position["minItems"] == position["maxItems"] == 3
    assert schema["paths"]["/v1/splices"]["post"]["security"] == [{"HTTPBearer": []}]
    assert "security" not in schema["paths"]["/healthz"]["get"]
    # The websocket's client messages are published too (OpenAPI has no websocket operations).
    assert schema["x-websocket"]["path"] == "/v1/stream"
    start = components["StartMessage"]
    assert start["properties"]["type"]["const"] == "start" and start["additionalProperties"] is False
    assert components["UpdateMessage"]["required"] == ["type", "hand", "target"]


def _st() -> str:
    exe = Path(sys.executable).with_name("st")
    return str(exe) if exe.exists() else shutil.which("st") or pytest.skip("schemathesis CLI not installed")


def test_schemathesis_finds_no_contract_violations(secured_server, tmp_path):
    # All checks against the API-key server (so the auth checks mean something), except
    # positive_data_acceptance: a schema-valid body may still name an unknown clip or an
    # unreachable target, which is a correct 422 the schema cannot express.
    cmd = [
        _st(),
        "run",
        str(SCHEMA),
        "--url",
        secured_server.base_url,
        "-H",
        f"Authorization: Bearer {secured_server.api_key}",
        "--checks",
        "all",
        "--exclude-checks",
        "positive_data_acceptance",
        "--max-examples",
        "6",
        "--seed",
        "1",
        "--max-time",
        "30",
        "--request-timeout",
        "60",
        # One worker: hypothesis' lambda reprs call ast.parse, which CPython 3.11 cannot run on
        # two threads at once ("AST constructor recursion depth mismatch").
        "--workers",
        "1",
        "--no-color",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
    assert "passed" in result.stdout
