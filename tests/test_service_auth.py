"""API key: a second real server started with MOTIONSPLICE_API_KEY (tests/conftest_server.py)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

import httpx
import pytest
import websockets

START = {"type": "start", "request": {"locomotion": "walk", "duration_s": 0.5}, "pace": "asap"}


@pytest.mark.parametrize("path", ["/v1/clips", "/v1/skeleton", "/v1/action-spaces/left"])
def test_api_needs_the_key(secured_server, path):
    url = secured_server.base_url + path
    r = httpx.get(url)
    assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
    assert r.headers["www-authenticate"] == "Bearer"
    r = httpx.get(url, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 401 and "wrong" in r.json()["error"]["message"]
    r = httpx.get(url, headers={"Authorization": "Basic " + secured_server.api_key})
    assert r.status_code == 401
    assert httpx.get(url, headers=secured_server.auth_headers()).status_code == 200


def test_posting_a_splice_needs_the_key(secured_server):
    body = {"locomotion": "walk", "duration_s": 0.5}
    assert httpx.post(secured_server.base_url + "/v1/splices", json=body).status_code == 401
    r = httpx.post(
        secured_server.base_url + "/v1/splices", json=body, headers=secured_server.auth_headers(), timeout=60
    )
    assert r.status_code == 200


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/metrics"])
def test_probes_and_metrics_stay_open(secured_server, path):
    assert httpx.get(secured_server.base_url + path).status_code == 200


async def _stream_outcome(url: str, headers: dict | None = None) -> tuple[list[dict], int]:
    """Messages (text ones parsed) until the close, and the close code."""
    messages = []
    async with websockets.connect(url, additional_headers=headers or {}) as ws:
        with contextlib.suppress(websockets.ConnectionClosed):
            await ws.send(json.dumps(START))  # the server may already have closed
        try:
            async for message in ws:
                messages.append(json.loads(message) if isinstance(message, str) else {"type": "binary"})
        except websockets.ConnectionClosed:
            pass
        return messages, ws.close_code


def test_websocket_needs_the_key(secured_server):
    messages, code = asyncio.run(_stream_outcome(secured_server.ws_url))
    assert code == 1008 and messages == [
        {"type": "error", "code": "unauthorized", "message": "missing or wrong API key"}
    ]
    messages, code = asyncio.run(_stream_outcome(secured_server.ws_url + "?token=nope"))
    assert code == 1008 and messages[0]["code"] == "unauthorized"


@pytest.mark.parametrize("how", ["query", "header"])
def test_websocket_accepts_the_key_by_query_or_header(secured_server, how):
    key = secured_server.api_key
    if how == "query":
        messages, code = asyncio.run(_stream_outcome(f"{secured_server.ws_url}?token={key}"))
    else:
        messages, code = asyncio.run(_stream_outcome(secured_server.ws_url, {"Authorization": f"Bearer {key}"}))
    assert code == 1000
    assert messages[0]["type"] == "header" and messages[-1]["type"] == "end"


def test_the_key_never_reaches_the_logs(secured_server):
    key = secured_server.api_key
    asyncio.run(_stream_outcome(f"{secured_server.ws_url}?token={key}"))
    httpx.get(secured_server.base_url + "/v1/clips", headers=secured_server.auth_headers())
    time.sleep(0.3)
    lines = secured_server.log_lines()
    assert any("token=***" in line for line in lines)
    assert not any(key in line for line in lines)
