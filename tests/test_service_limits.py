"""Limits and backpressure on dedicated real servers: full server, message/body size, duration,
rate limit, and clients that stop reading (the server drops/closes them; others keep their pace)."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import re
import socket
import struct
import time

import httpx
import numpy as np
import pytest
import websockets
from conftest_server import launched_together, wait_ready
from service_ws_helpers import run_stream, start_message

REQUEST = {"locomotion": "walk", "duration_s": 1.0}


@pytest.fixture(scope="module")
def _servers():
    limited = {
        "max_streams": "3",
        "max_lag_s": "1.0",
        "max_body_bytes": "2048",
        "max_ws_message_bytes": "2048",
        "max_duration_s": "12",
        "socket_send_buffer_bytes": "32768",
    }
    rate = {"rate_limit_per_s": "0.2", "rate_limit_burst": "3"}
    raised = {"max_duration_s": "120", "max_height_m": "2.6"}
    slots = {
        "max_streams": "3",
        "max_streams_per_client": "2",
        "max_connections": "24",
        "max_connections_per_client": "6",
        "header_timeout_s": "1",
        "body_timeout_s": "1",
    }
    with launched_together(limited=limited, rate=rate, raised=raised, slots=slots) as servers:
        yield servers


@pytest.fixture(scope="module")
def slots_server(_servers):
    return wait_ready(_servers["slots"])


@pytest.fixture(scope="module")
def limited_server(_servers):
    return wait_ready(_servers["limited"])


@pytest.fixture(scope="module")
def rate_limited_server(_servers):
    return wait_ready(_servers["rate"])


@pytest.fixture(scope="module")
def raised_server(_servers):
    return wait_ready(_servers["raised"])


def metric(text: str, name: str, **labels) -> float:
    """Sum of a metric's samples whose labels include the given ones."""
    total = 0.0
    for line in text.splitlines():
        m = re.match(rf"^{name}(?:\{{(.*)\}})? (\S+)$", line)
        if not m:
            continue
        have = dict(re.findall(r'(\w+)="([^"]*)"', m.group(1) or ""))
        if all(have.get(k) == v for k, v in labels.items()):
            total += float(m.group(2))
    return total


def metrics_text(server) -> str:
    return httpx.get(server.base_url + "/metrics").text


# -- sizes and durations ----------------------------------------------------------------------
def test_small_body_limit_and_duration_limit(limited_server):
    url = limited_server.base_url + "/v1/splices"
    r = httpx.post(url, json={"locomotion": "walk", "pad": "x" * 3000})
    assert r.status_code == 413 and r.json()["error"]["code"] == "body_too_large"
    r = httpx.post(url, json={"locomotion": "walk", "duration_s": 13})
    assert r.status_code == 422 and r.json()["error"]["details"] == {"max_duration_s": 12.0}


def _stream_header_or_error(server, request: dict) -> tuple[str, int | None]:
    """'header' if the stream started (then stopped at once), else the error code; and the close code."""

    async def stop_at_once(ws, record):
        await ws.send(json.dumps({"type": "stop"}))

    rec = asyncio.run(run_stream(server.ws_url, start_message(request, pace="asap"), on_frame=stop_at_once))
    return ("header" if rec.header else rec.errors[0]["code"]), rec.close_code


def test_a_lowered_duration_limit_refuses_on_rest_and_websocket_alike(limited_server):
    # MOTIONSPLICE_MAX_DURATION_S=12: one check (the library's Limits) behind both doors.
    r = httpx.post(limited_server.base_url + "/v1/splices", json={"locomotion": "walk", "duration_s": 12.5})
    assert r.status_code == 422 and r.json()["error"]["code"] == "duration_too_long"
    assert _stream_header_or_error(limited_server, {"locomotion": "walk", "duration_s": 12.5}) == (
        "duration_too_long",
        1008,
    )


def test_raised_limits_let_longer_splices_and_taller_characters_through(raised_server, live_server):
    # MOTIONSPLICE_MAX_DURATION_S=120, MOTIONSPLICE_MAX_HEIGHT_M=2.6 (the defaults are 60 s, 2.5 m).
    long = {"locomotion": "walk", "duration_s": 90.0}
    tall = {"locomotion": "walk", "duration_s": 1.0, "character": {"height_m": 2.55}}
    for body, code in ((long, "duration_too_long"), (tall, "height_out_of_range")):
        refused = httpx.post(live_server.base_url + "/v1/splices", json=body, timeout=120)
        assert refused.status_code == 422 and refused.json()["error"]["code"] == code
        r = httpx.post(raised_server.base_url + "/v1/splices", json=body, timeout=120)
        assert r.status_code == 200, r.text
        assert _stream_header_or_error(raised_server, body) == ("header", 1000)
    assert r.json()["report"]["height_m"] == 2.55
    assert httpx.get(raised_server.base_url + "/v1/skeleton", params={"height": 2.55}).status_code == 200
    assert httpx.get(live_server.base_url + "/v1/skeleton", params={"height": 2.55}).status_code == 422


def test_oversized_websocket_messages_close_1009(limited_server):
    big = json.dumps(start_message(REQUEST, pad="x" * 3000))
    rec = asyncio.run(run_stream(limited_server.ws_url, big, raw_first=True))
    assert [e["code"] for e in rec.errors] == ["message_too_big"] and rec.close_code == 1009
    # Far above the limit the protocol layer refuses the frame itself, also with 1009.
    huge = json.dumps(start_message(REQUEST, pad="x" * 40000))
    rec = asyncio.run(run_stream(limited_server.ws_url, huge, raw_first=True))
    assert rec.close_code == 1009 and rec.frames == []


# -- a full server ------------------------------------------------------------------------------
def test_server_full_closes_1013_and_recovers(limited_server):
    async def hold(ready: asyncio.Event, release: asyncio.Event):
        async with websockets.connect(limited_server.ws_url) as ws:
            # binary: small frames, so even a briefly starved test process is never "too slow"
            await ws.send(json.dumps(start_message(dict(REQUEST, duration_s=10.0), pace="realtime", encoding="binary")))
            assert json.loads(await ws.recv())["type"] == "header"
            ready.set()
            while not release.is_set():  # keep reading, so the server has no reason to drop us
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(ws.recv(), 0.1)

    async def scenario():
        release = asyncio.Event()
        readies = [asyncio.Event() for _ in range(3)]
        holders = [asyncio.create_task(hold(ready, release)) for ready in readies]
        await asyncio.wait_for(asyncio.gather(*(r.wait() for r in readies)), 60)
        refused = await run_stream(limited_server.ws_url, start_message(REQUEST))
        release.set()
        await asyncio.gather(*holders)
        await asyncio.sleep(0.3)
        accepted = await run_stream(limited_server.ws_url, start_message(REQUEST, pace="asap"))
        return refused, accepted

    refused, accepted = asyncio.run(scenario())
    assert [e["code"] for e in refused.errors] == ["server_full"], refused.controls
    assert refused.close_code == 1013
    assert accepted.close_code == 1000 and accepted.end is not None


# -- stream slots: taken at start, at most a share per address ---------------------------------
async def _hold_stream(url: str, address: str, held: asyncio.Event, release: asyncio.Event) -> str:
    """A realtime stream from `address`, read until released; returns 'header' or the error code."""
    async with websockets.connect(url, local_addr=(address, 0)) as ws:
        request = dict(REQUEST, duration_s=20.0)
        await ws.send(json.dumps(start_message(request, pace="realtime", encoding="binary")))
        first = json.loads(await ws.recv())
        held.set()
        if first["type"] != "header":
            return first["code"]
        while not release.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ws.recv(), 0.1)
        return "header"


def test_idle_websockets_take_no_stream_slot(slots_server):
    async def scenario() -> list[str]:
        idle = [await websockets.connect(slots_server.ws_url, local_addr=("127.0.0.61", 0)) for _ in range(5)]
        release = asyncio.Event()
        held = [asyncio.Event() for _ in range(2)]
        streams = [
            asyncio.create_task(_hold_stream(slots_server.ws_url, f"127.0.0.{62 + i}", h, release))
            for i, h in enumerate(held)
        ]
        await asyncio.wait_for(asyncio.gather(*(h.wait() for h in held)), 60)
        release.set()
        outcomes = await asyncio.gather(*streams)
        for ws in idle:
            await ws.close()
        return outcomes

    assert asyncio.run(scenario()) == ["header", "header"]  # 5 idle connections held none of the 3 slots


def test_one_address_gets_at_most_its_share_of_streams(slots_server):
    async def scenario() -> list[str]:
        release = asyncio.Event()
        addresses = ["127.0.0.65"] * 3 + ["127.0.0.66"]
        held = [asyncio.Event() for _ in addresses]
        streams = []
        for address, h in zip(addresses, held, strict=True):
            streams.append(asyncio.create_task(_hold_stream(slots_server.ws_url, address, h, release)))
            await h.wait()  # in order: the third from .65 is the one over its share
        release.set()
        return await asyncio.gather(*streams)

    assert asyncio.run(scenario()) == ["header", "header", "client_full", "header"]


def test_connections_past_the_limit_are_answered_503_not_left_to_exhaust_file_handles(slots_server):
    host, port = slots_server.base_url.split("//")[1].split(":")
    # connect, send nothing: 24 from six addresses (each within its own cap of 6)
    silent = [
        socket.create_connection((host, int(port)), source_address=(f"127.0.0.{30 + i % 6}", 0)) for i in range(24)
    ]
    try:
        time.sleep(0.3)
        r = httpx.get(slots_server.base_url + "/healthz", timeout=10)
        assert r.status_code == 503, r.text
    finally:
        for s in silent:
            s.close()
    time.sleep(0.3)
    assert httpx.get(slots_server.base_url + "/healthz", timeout=10).status_code == 200


def _answer_to(sock: socket.socket, timeout_s: float = 10.0) -> tuple[float, bytes]:
    """Seconds until the server answered (or closed), and what it sent."""
    started = time.monotonic()
    sock.settimeout(timeout_s)
    data = b""
    with contextlib.suppress(ConnectionResetError):
        while chunk := sock.recv(4096):
            data += chunk
    return time.monotonic() - started, data


def test_a_silent_connection_is_closed_408_at_the_header_deadline(slots_server):
    host, port = slots_server.base_url.split("//")[1].split(":")
    with socket.create_connection((host, int(port)), source_address=("127.0.0.41", 0)) as silent:
        took_s, data = _answer_to(silent)
    assert data.startswith(b"HTTP/1.1 408") and b"within 1 s" in data and 0.9 < took_s < 5, (took_s, data)


def test_headers_trickled_a_byte_at_a_time_are_cut_off_at_the_deadline(slots_server):
    host, port = slots_server.base_url.split("//")[1].split(":")
    with socket.create_connection((host, int(port)), source_address=("127.0.0.42", 0)) as slow:
        started = time.monotonic()
        with contextlib.suppress(OSError):
            for byte in b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 100:
                slow.send(bytes([byte]))  # each byte resets no deadline
                time.sleep(0.05)
        _, data = _answer_to(slow)
    assert data.startswith(b"HTTP/1.1 408") and time.monotonic() - started < 6


def test_a_stalled_body_is_answered_408(slots_server):
    host, port = slots_server.base_url.split("//")[1].split(":")
    with socket.create_connection((host, int(port)), source_address=("127.0.0.43", 0)) as stalled:
        head = b"POST /v1/splices HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 200\r\n\r\n"
        stalled.sendall(head + b'{"locomotion": ')  # and nothing more
        took_s, data = _answer_to(stalled)
    # answered at the deadline, and closed: what follows cannot be told from a next request
    assert data.startswith(b"HTTP/1.1 408") and b'"code":"body_timeout"' in data and took_s < 4, (took_s, data)


def _healthz_until(base_url: str, address: str, status: int, timeout_s: float = 10.0) -> httpx.Response:
    """GET /healthz from `address` (a new connection each time) until it answers `status`: the
    server counts connections as its event loop gets to them."""
    deadline = time.monotonic() + timeout_s
    while True:
        with httpx.Client(base_url=base_url, transport=httpx.HTTPTransport(local_address=address)) as c:
            r = c.get("/healthz")
        if r.status_code == status or time.monotonic() > deadline:
            return r
        time.sleep(0.1)


def test_one_address_holds_at_most_its_connections_and_others_are_served(slots_server):
    host, port = slots_server.base_url.split("//")[1].split(":")
    url = slots_server.base_url

    async def websockets_from(address: str, n: int):
        return [await websockets.connect(slots_server.ws_url, local_addr=(address, 0)) for _ in range(n)]

    held = [socket.create_connection((host, int(port)), source_address=("127.0.0.44", 0)) for _ in range(6)]
    try:
        refused = _healthz_until(url, "127.0.0.44", 503)
        assert refused.status_code == 503 and "already holds 6 connections" in refused.text
        assert _healthz_until(url, "127.0.0.45", 200).status_code == 200
    finally:
        for s in held:
            s.close()
    assert _healthz_until(url, "127.0.0.44", 200).status_code == 200  # closed ones are given back
    # An upgraded websocket still counts for its address while it is open.
    loop = asyncio.new_event_loop()
    try:
        sockets = loop.run_until_complete(websockets_from("127.0.0.46", 6))
        assert _healthz_until(url, "127.0.0.46", 503).status_code == 503
        for ws in sockets:
            loop.run_until_complete(ws.close())
        assert _healthz_until(url, "127.0.0.46", 200).status_code == 200
    finally:
        loop.close()


# -- rate limit ---------------------------------------------------------------------------------
def test_rate_limit_per_client(rate_limited_server):
    url = rate_limited_server.base_url
    codes = [httpx.get(url + "/v1/clips").status_code for _ in range(4)]
    assert codes == [200, 200, 200, 429]  # burst 3, then one token per 5 s
    r = httpx.get(url + "/v1/skeleton")
    assert r.status_code == 429 and r.json()["error"]["code"] == "rate_limited"
    assert int(r.headers["retry-after"]) >= 1
    assert r.json()["error"]["details"]["retry_after_s"] > 0
    assert httpx.get(url + "/healthz").status_code == 200  # probes and metrics are not limited
    assert httpx.get(url + "/metrics").status_code == 200
    rec = asyncio.run(run_stream(rate_limited_server.ws_url, start_message(REQUEST)))
    assert [e["code"] for e in rec.errors] == ["rate_limited"] and rec.close_code == 1008


DRAG_REQUEST = {
    "locomotion": "walk",
    "duration_s": 3.0,
    "left": {"action": "reach", "target": [0.45, 1.1, 0.8]},
    "on_unreachable": "clamp",  # reachability is not the point here
}


def _drag_targets(n: int) -> list[list[float]]:
    return [[0.45, round(1.1 + 0.002 * i, 4), 0.8] for i in range(n)]


def test_a_burst_of_updates_coalesces_latest_wins(live_server):
    targets = _drag_targets(100)

    async def burst(ws, record):
        if record.frames[-1]["seq"] == 2:
            for target in targets:
                await ws.send(json.dumps({"type": "update", "hand": "left", "target": target}))

    rec = asyncio.run(run_stream(live_server.ws_url, start_message(DRAG_REQUEST), on_frame=burst))
    assert rec.errors == [] and rec.close_code == 1000 and rec.end["reason"] == "complete"
    # Every update is answered, in the order sent; those overtaken before their turn say so.
    assert [a["target"] for a in rec.acks] == targets
    applied = [a for a in rec.acks if a["applied"]]
    assert applied and applied[-1]["target"] == targets[-1]
    assert {a["error"]["code"] for a in rec.acks if not a["applied"]} == {"superseded"}
    assert len(applied) <= 3 and rec.end["updates_applied"] == len(applied)


def test_dragging_faster_than_resplicing_disconnects_no_one(live_server):
    # Two viewers dragging at 40 updates/s each (the server re-splices what it can; the rest coalesce).
    async def drag(ws_url: str) -> tuple[list[dict], int]:
        targets = _drag_targets(80)
        async with websockets.connect(ws_url) as ws:
            await ws.send(json.dumps(start_message(DRAG_REQUEST, encoding="binary")))
            assert json.loads(await ws.recv())["type"] == "header"
            controls = []

            async def read():
                with contextlib.suppress(websockets.ConnectionClosed):
                    async for message in ws:
                        if isinstance(message, str):
                            controls.append(json.loads(message))

            reader = asyncio.create_task(read())
            for target in targets:
                await ws.send(json.dumps({"type": "update", "hand": "left", "target": target}))
                await asyncio.sleep(1 / 40)
            await reader
            return controls, ws.close_code

    async def both():
        return await asyncio.gather(drag(live_server.ws_url), drag(live_server.ws_url))

    for controls, close_code in asyncio.run(both()):
        assert close_code == 1000 and not [c for c in controls if c["type"] == "error"], controls[-3:]
        acks = [c for c in controls if c["type"] == "ack"]
        assert len(acks) >= 60 and any(a["applied"] for a in acks)


def test_a_message_flood_is_rate_limited(live_server):
    async def flood(ws, record):
        if record.frames[-1]["seq"] == 2:
            for _ in range(2000):  # no drag sends this many at once: a flood, closed
                await ws.send(json.dumps({"type": "update", "hand": "left", "target": [0.45, 1.1, 0.8]}))

    rec = asyncio.run(run_stream(live_server.ws_url, start_message(DRAG_REQUEST), on_frame=flood))
    assert [e["code"] for e in rec.errors] == ["rate_limited"] and rec.close_code == 1008


# -- clients that stop reading ----------------------------------------------------------------------
def _masked_text_frame(text: str) -> bytes:
    payload = text.encode()
    mask = os.urandom(4)
    head = bytes([0x81])  # FIN + text
    if len(payload) < 126:
        head += bytes([0x80 | len(payload)])
    else:
        head += bytes([0x80 | 126]) + struct.pack("!H", len(payload))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


async def stalled_client(url: str, start: dict, stall_s: float) -> dict:
    """A raw-socket websocket client: handshake, send start, then read NOTHING for stall_s.

    (Library clients keep reading into their own buffers; this one leaves the bytes in the
    kernel, as a frozen game client would.) Then it drains to EOF and reports the bytes."""
    loop = asyncio.get_running_loop()
    host, port = url.split("//")[1].split("/")[0].split(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connect: the window it advertises
    sock.setblocking(False)
    await loop.sock_connect(sock, (host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    handshake = (
        f"GET /v1/stream HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    await loop.sock_sendall(sock, handshake.encode())
    response = b""
    while b"\r\n\r\n" not in response:
        response += await loop.sock_recv(sock, 1)  # byte by byte: leave the frames in the kernel
    assert response.startswith(b"HTTP/1.1 101"), response
    await loop.sock_sendall(sock, _masked_text_frame(json.dumps(start)))
    await asyncio.sleep(stall_s)
    received = 0
    started = time.monotonic()
    with sock:
        while time.monotonic() - started < 20:
            chunk = await asyncio.wait_for(loop.sock_recv(sock, 1 << 20), 20)
            if not chunk:
                break
            received += len(chunk)
    return {"bytes": received, "eof": time.monotonic() - started < 20}


def test_stalled_clients_are_dropped_and_closed_while_others_keep_pace(limited_server):
    slow_start = start_message(dict(REQUEST, duration_s=10.0), encoding="json", pace="realtime", positions=True)
    slow_asap = start_message(dict(REQUEST, duration_s=10.0), encoding="json", pace="asap", positions=True)
    good_start = start_message(dict(REQUEST, duration_s=3.0), encoding="binary", pace="realtime")
    before = metrics_text(limited_server)

    async def scenario():
        slow = asyncio.create_task(stalled_client(limited_server.ws_url, slow_start, stall_s=5.0))
        slow2 = asyncio.create_task(stalled_client(limited_server.ws_url, slow_asap, stall_s=5.0))
        await asyncio.sleep(0.5)  # the stalled streams are filling their buffers
        good = await run_stream(limited_server.ws_url, good_start)
        return good, await slow, await slow2

    started = time.monotonic()
    good, slow, slow2 = asyncio.run(scenario())
    elapsed = time.monotonic() - started
    after = metrics_text(limited_server)

    # The healthy realtime stream got every frame, on time, while two clients were stuck.
    assert good.close_code == 1000 and good.end["frames_dropped"] == 0
    assert good.seqs() == list(range(good.header["frame_count"]))
    lateness = (np.array(good.arrivals) - good.arrivals[0]) - np.array(good.seqs()) / good.header["fps"]
    assert np.percentile(lateness, 90) < 0.05 and lateness.max() < 0.25, lateness.max()

    # The server closed the stalled connections well before their 10 s of motion were over.
    assert slow["eof"] and slow2["eof"]
    assert elapsed < 9.0
    delta = {
        "dropped": metric(after, "motionsplice_ws_frames_dropped_total")
        - metric(before, "motionsplice_ws_frames_dropped_total"),
        "too_slow": metric(after, "motionsplice_ws_errors_total", code="client_too_slow")
        - metric(before, "motionsplice_ws_errors_total", code="client_too_slow"),
        "closed_1013": metric(after, "motionsplice_ws_streams_total", close_code="1013")
        - metric(before, "motionsplice_ws_streams_total", close_code="1013"),
    }
    assert delta["dropped"] > 0, delta  # realtime: latest wins
    assert delta["too_slow"] == 2 and delta["closed_1013"] == 2, delta
    assert metric(after, "motionsplice_ws_active_streams") == 0
