"""What a hostile or clumsy client tried (issue 13), against real servers on loopback.

Each test reproduces one hole found by hand: bad input that gave a 500 or a 1011, limits a
header could dodge, a key that leaked into the logs, answers a browser could not read.
Rate-limit tests bind their own loopback source address (127.0.0.N): the server keys its
buckets by address, so each test starts with a full bucket of its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import time

import httpx
import pytest
import websockets
from conftest_server import launch_server, launched_together, stop_server, wait_ready
from motionsplice.server.splice_ids import encode_id

KEY = "hostile-key-91e4"
ORIGIN = "https://game.example"
START = {"type": "start", "request": {"locomotion": "walk", "duration_s": 0.5}, "pace": "asap"}


@pytest.fixture(scope="module")
def _servers():
    guarded = {
        "api_key": KEY,
        "rate_limit_per_s": "0.05",
        "rate_limit_burst": "3",
        "cors_origins": ORIGIN,
        "max_duration_s": "5",
        "max_body_bytes": "2048",
        "log_level": "DEBUG",
    }
    # keyless: what docker/compose.yaml sets when the host has no key
    with launched_together(guarded=guarded, keyless={"api_key": ""}) as servers:
        yield servers


@pytest.fixture(scope="module")
def guarded(_servers):
    return wait_ready(_servers["guarded"])


@pytest.fixture(scope="module")
def keyless(_servers):
    return wait_ready(_servers["keyless"])


def from_address(base_url: str, address: str) -> httpx.Client:
    """An HTTP client whose connections leave from `address` (any 127.0.0.0/8 works on Linux)."""
    return httpx.Client(base_url=base_url, transport=httpx.HTTPTransport(local_address=address), timeout=60)


AUTH = {"Authorization": f"Bearer {KEY}"}


def raw_post(base_url: str, body: bytes, content_type: str | None = "application/json") -> httpx.Response:
    headers = {"Content-Type": content_type} if content_type else {}
    return httpx.post(base_url + "/v1/splices", content=body, headers=headers, timeout=60)


# -- bad input is a 4xx (or a close with a reason), never a 500 or a 1011 -----------------------
@pytest.mark.parametrize(
    "body",
    [
        rb'{"locomotion": "\ud800"}',  # a lone surrogate in a value the schema refuses
        rb'{"\udfff": 1, "locomotion": "walk"}',  # ... in an unknown field's name
        rb'{"locomotion": "walk", "left": {"action": "\ud800"}}',
    ],
)
def test_lone_surrogates_are_a_422_not_a_500(live_server, body):
    r = raw_post(live_server.base_url, body)
    assert r.status_code == 422, r.text
    assert r.json()["error"]["code"] == "validation_error"


@pytest.mark.parametrize("path", ["/v1/splices/v1.a.%C3%A9", "/v1/splices/v1.%C3%A9.a", "/v1/splices/v1.a.%C3%A9.bvh"])
def test_non_ascii_splice_ids_are_404(live_server, path):
    r = httpx.get(live_server.base_url + path)
    assert r.status_code == 404, r.text
    assert r.json()["error"]["code"] == "splice_not_found"


def test_a_deeply_nested_first_message_closes_with_a_reason_not_1011(live_server):
    nested = '{"type": "start", "request": ' + "[" * 20000 + "]" * 20000 + "}"

    async def first_error() -> tuple[dict, int]:
        async with websockets.connect(live_server.ws_url) as ws:
            await ws.send(nested)
            message = json.loads(await ws.recv())
            await ws.wait_closed()
            return message, ws.close_code

    message, close_code = asyncio.run(first_error())
    assert (message["code"], close_code) == ("invalid_message", 1008), message
    assert "deep" in message["message"]


def test_a_deeply_nested_body_is_invalid_json(live_server):
    r = raw_post(live_server.base_url, b'{"locomotion": ' + b"[" * 30000 + b"]" * 30000 + b"}")
    assert r.status_code == 400 and r.json()["error"]["code"] == "invalid_json", r.text


@pytest.mark.parametrize("content_type", ["text/plain", None, "application/x-www-form-urlencoded"])
def test_bodies_that_are_not_json_are_invalid_json_whatever_their_content_type(live_server, content_type):
    r = raw_post(live_server.base_url, b"locomotion=walk", content_type)
    assert r.status_code == 400, r.text
    assert r.json()["error"]["code"] == "invalid_json"


# -- the rate limit: after auth, by the real address ----------------------------------------------
def test_unauthenticated_requests_do_not_spend_a_legitimate_clients_bucket(guarded):
    with from_address(guarded.base_url, "127.0.0.21") as client:
        refused = [client.get("/v1/clips").status_code for _ in range(6)]
        assert set(refused) <= {401, 429} and 401 in refused
        # Same address, now with the key: its own bucket of 3 is untouched.
        assert [client.get("/v1/clips", headers=AUTH).status_code for _ in range(4)] == [200, 200, 200, 429]


def test_x_forwarded_for_from_a_client_does_not_open_new_buckets(guarded):
    # From 127.0.0.1, which uvicorn trusts as a proxy by default: each made-up address was a new bucket.
    with httpx.Client(base_url=guarded.base_url, timeout=60) as client:
        codes = [
            client.get("/v1/clips", headers={**AUTH, "X-Forwarded-For": f"10.9.{i}.{i}"}).status_code for i in range(8)
        ]
    assert 429 in codes, codes  # a bucket of 3 (other tests may have taken some of it)


# -- CORS on refusals, preflights free -------------------------------------------------------------
def test_preflights_take_no_tokens_and_refusals_carry_cors_headers(guarded):
    preflight = {
        "Origin": ORIGIN,
        "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "authorization",
    }
    with from_address(guarded.base_url, "127.0.0.23") as client:
        for _ in range(6):
            r = client.options("/v1/splices", headers=preflight)
            assert r.status_code == 200 and r.headers["access-control-allow-origin"] == ORIGIN
        big = client.post("/v1/splices", content=b"{" + b" " * 4000 + b"}", headers={**AUTH, "Origin": ORIGIN})
        assert big.status_code == 413 and big.headers["access-control-allow-origin"] == ORIGIN
        codes = [client.get("/v1/clips", headers={**AUTH, "Origin": ORIGIN}) for _ in range(3)]
        assert [r.status_code for r in codes] == [200, 200, 429]  # the 413 took one token, preflights none
        assert codes[-1].headers["access-control-allow-origin"] == ORIGIN


# -- the API key --------------------------------------------------------------------------------------
async def _stream_close(url: str, **connect) -> tuple[list[dict], int]:
    messages = []
    async with websockets.connect(url, **connect) as ws:
        with contextlib.suppress(websockets.ConnectionClosed):
            await ws.send(json.dumps(START))
        with contextlib.suppress(websockets.ConnectionClosed):
            async for message in ws:
                messages.append(json.loads(message) if isinstance(message, str) else {"type": "binary"})
        return messages, ws.close_code


def test_an_empty_api_key_means_no_key_on_both_doors(keyless):
    # REST and websockets agree: an empty MOTIONSPLICE_API_KEY is no key (the server says so in its log).
    assert httpx.get(keyless.base_url + "/v1/clips").status_code == 200
    messages, close_code = asyncio.run(_stream_close(keyless.ws_url + "?token="))
    assert close_code == 1000 and messages[0]["type"] == "header"
    assert any("no API key" in line for line in keyless.log_lines())


def test_an_empty_token_never_matches_a_key(guarded):
    messages, close_code = asyncio.run(_stream_close(guarded.ws_url + "?token=", local_addr=("127.0.0.26", 0)))
    assert close_code == 1008 and messages[0]["code"] == "unauthorized"


def test_the_key_never_reaches_the_logs_escaped_or_at_debug(guarded):
    # DEBUG logs every handshake header; %6B is 'k', so ?to%6Ben= is ?token= to the server.
    for url, headers in (
        (guarded.ws_url + f"?to%6Ben={KEY}", {}),
        (guarded.ws_url + f"?api%5Fkey={KEY}&x=1", {}),
        (guarded.ws_url, {"Authorization": f"Bearer {KEY}"}),
    ):
        with contextlib.suppress(websockets.InvalidStatus):
            asyncio.run(_stream_close(url, additional_headers=headers, local_addr=("127.0.0.24", 0)))
    with from_address(guarded.base_url, "127.0.0.24") as client:
        client.get("/v1/clips", headers=AUTH)
    time.sleep(0.3)
    lines = guarded.log_lines()
    assert any("authorization" in line.lower() for line in lines)  # the header was logged, redacted
    assert not [line for line in lines if KEY in line]


# -- ids ----------------------------------------------------------------------------------------------
def test_a_forged_id_for_a_splice_over_the_duration_limit_is_refused(guarded):
    # The test servers sign ids with "test-secret" (conftest_server); MAX_DURATION_S is 5 here.
    forged = encode_id({"db": "builtin", "request": {"locomotion": "walk", "duration_s": 30.0}}, "test-secret")
    with from_address(guarded.base_url, "127.0.0.25") as client:
        for path in (f"/v1/splices/{forged}", f"/v1/splices/{forged}.bvh"):
            r = client.get(path, headers=AUTH)
            assert r.status_code == 422 and r.json()["error"]["code"] == "duration_too_long", r.text


# -- shutdown -------------------------------------------------------------------------------------------
def test_sigterm_closes_streams_1012_logs_them_so_and_logs_no_tracebacks():
    """Streams running and streams still computing their splice when the server is told to stop:
    clients see 1012 (reconnect elsewhere), and the log says 1012 for each, without tracebacks
    (the grace period ends with compute still running: those tasks are cancelled)."""
    server = wait_ready(launch_server(shutdown_grace_s="1"))

    async def stream(request: dict) -> int:
        async with websockets.connect(server.ws_url) as ws:
            await ws.send(json.dumps({"type": "start", "request": request, "encoding": "binary"}))
            with contextlib.suppress(websockets.ConnectionClosed):
                async for _ in ws:
                    pass
            return ws.close_code

    async def scenario() -> list[int]:
        running = [asyncio.create_task(stream({"locomotion": "walk", "duration_s": 20.0})) for _ in range(4)]
        await asyncio.sleep(1.5)  # playing by now
        # Fresh long splices (distinct durations: no cache hits) queue on the compute threads.
        computing = [
            asyncio.create_task(stream({"locomotion": "walk", "duration_s": 50.0 + i / 10})) for i in range(12)
        ]
        async with httpx.AsyncClient(base_url=server.base_url, timeout=60) as client:
            posts = [
                asyncio.create_task(client.post("/v1/splices", json={"locomotion": "walk", "duration_s": 45.0 + i}))
                for i in range(2)
            ]
            await asyncio.sleep(0.5)
            server.process.send_signal(signal.SIGTERM)
            await asyncio.gather(*posts, return_exceptions=True)  # answered or cut off: either is fine
        return await asyncio.gather(*running, *computing)

    try:
        codes = asyncio.run(scenario())
        server.process.wait(30)
        lines = server.log_lines()
    finally:
        stop_server(server)
    assert codes == [1012] * 16
    ended = [json.loads(line)["close_code"] for line in lines if '"stream ended"' in line]
    assert ended == [1012] * 16, ended
    assert not [line for line in lines if "Traceback" in line or "CancelledError" in line]
