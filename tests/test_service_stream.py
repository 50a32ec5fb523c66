"""Websocket /v1/stream contract tests against the real uvicorn server (docs/protocol.md)."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import numpy as np
import pytest
import websockets
from service_ws_helpers import reachable_targets, run_stream, start_message

FAR_AWAY = [60.0, 1.0, 1.0]
REQUEST: dict = {}  # walk 2 s, left hand reaching a reachable target (set by the fixture below)
LONG: dict = {}  # the same over 3 s
NEW_TARGET: list = []  # another reachable target for LONG


@pytest.fixture(scope="module", autouse=True)
def _targets(live_server):
    short = {"locomotion": "walk", "duration_s": 2.0}
    long = {"locomotion": "walk", "duration_s": 3.0}
    first, _ = reachable_targets(live_server.base_url, short)
    target, other = reachable_targets(live_server.base_url, long)
    REQUEST.update(short, left={"action": "reach", "target": first})
    LONG.update(long, left={"action": "reach", "target": target})
    NEW_TARGET[:] = other


def stream(server, first, **kw):
    return asyncio.run(run_stream(server.ws_url, first, **kw))


def rest_frames(server, request: dict) -> list[dict]:
    r = httpx.post(server.base_url + "/v1/splices", params={"include": "frames"}, json=request, timeout=60)
    assert r.status_code == 200, r.text
    return r.json()["frames"]


def assert_same_frames(got: list[dict], expected: list[dict], atol: float = 2e-6) -> None:
    assert [f["seq"] for f in got] == [f["seq"] for f in expected]
    for key in ("root", "rot"):
        np.testing.assert_allclose(np.array([f[key] for f in got]), np.array([f[key] for f in expected]), atol=atol)


@pytest.mark.parametrize("encoding", ["json", "binary"])
@pytest.mark.parametrize("pace", ["realtime", "asap"])
def test_stream_header_frames_end(live_server, encoding, pace):
    rec = stream(live_server, start_message(REQUEST, encoding=encoding, pace=pace, positions=True))
    h = rec.header
    assert h["type"] == "header" and h["encoding"] == encoding and h["pace"] == pace and h["positions"] is True
    joints = len(h["skeleton"]["joints"])
    assert h["fps"] == 60 and h["frame_count"] >= 60 and h["from_seq"] == 0
    assert {j["layer"] for j in h["skeleton"]["joints"]} == {"lower", "trunk", "left_arm", "right_arm"}
    assert h["layout"]["frame_bytes"] == 8 + 12 + 16 * joints + 12 * joints
    assert rec.seqs() == list(range(h["frame_count"]))
    if encoding == "binary":
        assert rec.binary_sizes == {8 + 12 + 28 * joints}
    rot = np.array([f["rot"] for f in rec.frames])
    np.testing.assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-5)
    assert [c["type"] for c in rec.controls] == ["end"]
    end = rec.end
    assert end["reason"] == "complete" and end["frames_sent"] == h["frame_count"] and end["frames_dropped"] == 0
    assert end["report"]["hands"]["left"]["reachable"] is True
    assert rec.close_code == 1000
    # Same frames as the REST splice of the same request (float32 precision for binary).
    assert_same_frames(rec.frames, rest_frames(live_server, REQUEST), atol=2e-6 if encoding == "json" else 1e-4)


def message_starts(rec) -> np.ndarray:
    """Index in rec.frames of each frame message's first frame."""
    return np.cumsum([0, *rec.frames_per_message[:-1]])


@pytest.mark.parametrize("encoding", ["json", "binary"])
@pytest.mark.parametrize("pace", ["realtime", "asap"])
def test_frames_per_message_sends_the_same_frames_in_fewer_messages(live_server, encoding, pace):
    one = stream(live_server, start_message(REQUEST, encoding=encoding, pace="asap", positions=True))
    rec = stream(
        live_server, start_message(REQUEST, encoding=encoding, pace=pace, positions=True, frames_per_message=8)
    )
    count = rec.header["frame_count"]
    assert count % 8 == 1  # the last message holds one frame
    assert rec.end["frames_dropped"] == 0  # (realtime on a starved machine could drop; then the layout differs)
    assert rec.header["frames_per_message"] == 8 and one.header["frames_per_message"] == 1
    assert rec.frames_per_message == [8] * (count // 8) + [1]
    assert one.frames_per_message == [1] * count and rec.seqs() == one.seqs() == list(range(count))
    if encoding == "json":  # a stream that asked for several a message gets "frames" messages only
        assert rec.json_frame_types == {"frames"} and one.json_frame_types == {"frame"}
    for key in ("t", "root", "rot", "pos"):  # the very same values: slices of one encoding
        np.testing.assert_array_equal(np.array([f[key] for f in rec.frames]), np.array([f[key] for f in one.frames]))
    assert rec.end["frames_sent"] == count and rec.end["frames_dropped"] == 0 and rec.close_code == 1000


def test_realtime_sends_a_message_when_its_first_frame_is_due(live_server):
    rec = stream(live_server, start_message(LONG, encoding="binary", pace="realtime", frames_per_message=6))
    first = message_starts(rec)
    assert set(rec.frames_per_message[:-1]) == {6}
    # each message's arrival against its first frame's time, from the header (the stream's start)
    # and from the typical message (a late first one would make the rest look early): sent when
    # that frame is due, not when its last one is (83 ms later)
    offsets = np.array(rec.arrivals)[first] - np.array(rec.seqs())[first] / rec.header["fps"]
    assert np.median(offsets) - rec.header_arrival < 0.04
    lateness = offsets - np.median(offsets)
    assert lateness.min() > -0.01 and np.percentile(lateness, 90) < 0.05
    arrivals = np.array(rec.arrivals)[first] - rec.arrivals[0]
    assert arrivals[-1] == pytest.approx(rec.seqs()[first[-1]] / rec.header["fps"], abs=0.15)


def test_an_update_with_several_frames_per_message_resplices_from_its_ack(live_server):
    rec = stream(
        live_server,
        start_message(LONG, pace="realtime", frames_per_message=5),
        on_frame=update_after(20, "left", NEW_TARGET),
    )
    ack = rec.acks[0]
    assert ack["applied"] and ack["seq"] in np.array(rec.seqs())[message_starts(rec)]  # no message straddles it
    updates = [{"at_seq": ack["seq"], "hand": "left", "target": NEW_TARGET}]
    reference = stream(live_server, start_message(LONG, pace="asap", resume={"from_seq": 0, "updates": updates}))
    assert_same_frames(rec.frames, reference.frames, atol=0)  # old frames before the ack, new ones from it
    assert rec.end["updates_applied"] == 1 and rec.end["frames_sent"] == rec.header["frame_count"]


def test_a_stop_ends_a_stream_of_long_messages_at_once(live_server):
    async def stop_at_once(ws, record):
        if len(record.frames) == 1:
            await ws.send(json.dumps({"type": "stop"}))

    rec = stream(live_server, start_message(LONG, pace="realtime", frames_per_message=30), on_frame=stop_at_once)
    closed = time.monotonic()
    assert rec.end["reason"] == "stopped" and rec.end["frames_sent"] == 30 and rec.close_code == 1000
    assert closed - rec.arrivals[0] < 0.3  # not when the next message (0.5 s of frames later) is due


def test_realtime_paces_frames_at_their_times(live_server):
    request = LONG
    rec = stream(live_server, start_message(request, encoding="binary", pace="realtime"))
    arrivals = np.array(rec.arrivals) - rec.arrivals[0]
    due = np.array(rec.seqs()) / rec.header["fps"]
    lateness = arrivals - due
    assert lateness.min() > -0.02  # never sent ahead of time
    assert np.percentile(lateness, 90) < 0.05
    assert arrivals[-1] == pytest.approx(due[-1], abs=0.15)


def test_concurrent_splice_computations_do_not_stall_a_realtime_stream(live_server):
    # Fresh splices (distinct start positions, so no cache hits) run while a stream plays.
    def fresh(i: int) -> dict:
        dx = 0.013 * (i + 1)
        target = LONG["left"]["target"]
        return dict(
            LONG,
            start={"position": [dx, 0.0, 0.0], "heading_deg": 0.0},
            left={"action": "reach", "target": [target[0] + dx, target[1], target[2]]},
        )

    async def timed_post(client, body):
        r = await client.post("/v1/splices", json=body)
        return r.status_code, time.monotonic()

    async def scenario():
        async with httpx.AsyncClient(base_url=live_server.base_url, timeout=120) as client:
            posts = [asyncio.create_task(timed_post(client, fresh(i))) for i in range(8)]
            rec = await run_stream(live_server.ws_url, start_message(LONG, encoding="binary", pace="realtime"))
            return rec, [await p for p in posts]

    rec, posts = asyncio.run(scenario())
    assert [status for status, _ in posts] == [200] * 8
    assert max(done for _, done in posts) > rec.arrivals[0]  # the computations overlapped the stream
    lateness = (np.array(rec.arrivals) - rec.arrivals[0]) - np.array(rec.seqs()) / rec.header["fps"]
    assert rec.end["frames_dropped"] == 0
    assert np.percentile(lateness, 90) < 0.05 and lateness.max() < 0.25, lateness.max()


def test_asap_is_faster_than_realtime(live_server):
    request = {"locomotion": "walk", "duration_s": 3.0}
    rec = stream(live_server, start_message(request, encoding="binary", pace="asap"))
    assert len(rec.frames) == rec.header["frame_count"]
    assert rec.arrivals[-1] - rec.arrivals[0] < 1.0  # 3 s of motion


def test_binary_positions_match_rest_positions(live_server):
    rec = stream(live_server, start_message(REQUEST, encoding="binary", pace="asap", positions=True))
    expected = rest_frames(live_server, REQUEST)
    np.testing.assert_allclose(
        np.array([f["pos"] for f in rec.frames]), np.array([f["pos"] for f in expected]), atol=1e-4
    )


def update_after(frame_seq: int, hand: str, target):
    sent = {"done": False}

    async def on_frame(ws, record):
        if not sent["done"] and record.frames[-1]["seq"] >= frame_seq:
            sent["done"] = True
            await ws.send(json.dumps({"type": "update", "hand": hand, "target": target}))

    return on_frame


def test_mid_stream_update_resplices_the_rest_without_a_pop(live_server):
    request = LONG
    rec = stream(live_server, start_message(request, pace="realtime"), on_frame=update_after(20, "left", NEW_TARGET))
    assert len(rec.acks) == 1, rec.controls
    ack = rec.acks[0]
    assert ack["applied"] is True and ack["hand"] == "left" and ack["target"] == NEW_TARGET
    assert 20 < ack["seq"] < rec.header["frame_count"]
    assert rec.seqs() == list(range(rec.header["frame_count"]))
    original = rest_frames(live_server, request)
    s = ack["seq"]
    assert_same_frames(rec.frames[:s], original[:s])  # frames before the ack's seq are unchanged
    rot = np.array([f["rot"] for f in rec.frames])
    assert np.abs(rot[s:] - np.array([f["rot"] for f in original[s:]])).max() > 1e-3  # the rest moved
    # No pop: the largest frame-to-frame rotation change at the switch is like the motion's own.
    step = np.abs(np.diff(rot, axis=0)).max(axis=(1, 2))
    assert step[s - 1 : s + 3].max() <= 3 * np.percentile(step, 99) + 1e-3
    end = rec.end
    assert end["updates_applied"] == 1
    np.testing.assert_allclose(end["report"]["hands"]["left"]["target"], NEW_TARGET, atol=1e-9)
    # The ack precedes frame seq in the message order.
    assert rec.close_code == 1000


def test_unreachable_update_is_refused_and_the_stream_continues(live_server):
    rec = stream(live_server, start_message(REQUEST, pace="realtime"), on_frame=update_after(5, "left", FAR_AWAY))
    ack = rec.acks[0]
    assert ack["applied"] is False and ack["error"]["code"] == "target_unreachable"
    assert_same_frames(rec.frames, rest_frames(live_server, REQUEST))
    assert rec.end["reason"] == "complete" and rec.close_code == 1000


def test_updating_a_hand_without_a_task_gives_it_a_reach(live_server):
    right_target, _ = reachable_targets(live_server.base_url, LONG, hand="right")
    rec = stream(live_server, start_message(LONG, pace="realtime"), on_frame=update_after(5, "right", right_target))
    ack = rec.acks[0]
    assert ack["hand"] == "right" and ack["applied"] is True, ack
    assert rec.end["updates_applied"] == 1 and rec.close_code == 1000
    right = rec.end["report"]["hands"]["right"]
    assert right["action"] == "reach"
    np.testing.assert_allclose(right["target"], right_target, atol=1e-9)


def test_resume_replays_updates_and_continues_exactly(live_server):
    request = LONG
    cut = 50

    async def update_then_drop(ws, record):
        seq = record.frames[-1]["seq"]
        if seq == 10:
            await ws.send(json.dumps({"type": "update", "hand": "left", "target": NEW_TARGET}))
        if seq >= cut and record.acks:
            await ws.close()  # the connection "drops"

    first = stream(live_server, start_message(request, pace="realtime"), on_frame=update_then_drop)
    ack = first.acks[0]
    assert ack["applied"] and ack["seq"] < cut
    received = [f for f in first.frames if f["seq"] <= cut]
    updates = [{"at_seq": ack["seq"], "hand": "left", "target": NEW_TARGET}]
    resumed = stream(live_server, start_message(request, pace="asap", resume={"from_seq": cut + 1, "updates": updates}))
    assert resumed.header["from_seq"] == cut + 1
    assert resumed.seqs() == list(range(cut + 1, resumed.header["frame_count"]))
    # Reference: the same updates replayed from frame 0 in one go.
    reference = stream(live_server, start_message(request, pace="asap", resume={"from_seq": 0, "updates": updates}))
    assert_same_frames(received + resumed.frames, reference.frames)
    assert resumed.end["updates_applied"] == 1


def test_stop_ends_the_stream_early(live_server):
    request = {"locomotion": "walk", "duration_s": 4.0}

    async def stop_at_10(ws, record):
        if record.frames[-1]["seq"] == 10:
            await ws.send(json.dumps({"type": "stop"}))

    rec = stream(live_server, start_message(request, pace="realtime"), on_frame=stop_at_10)
    end = rec.end
    assert end["reason"] == "stopped" and rec.close_code == 1000
    assert 10 < end["frames_sent"] < 30 and len(rec.frames) == end["frames_sent"]
    assert rec.arrivals[-1] - rec.arrivals[0] < 1.0


def _frames_sent_total(server, encoding: str) -> float:
    for line in httpx.get(server.base_url + "/metrics").text.splitlines():
        if line.startswith(f'motionsplice_ws_frames_sent_total{{encoding="{encoding}"}}'):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def test_frames_sent_total_counts_every_frame_sent(live_server):
    """The counter is added to in batches: a stream's last frames count too, stopped or not."""
    before = _frames_sent_total(live_server, "json")
    whole = stream(live_server, start_message(REQUEST, pace="asap"))

    async def stop_at_10(ws, record):
        if record.frames[-1]["seq"] == 10:
            await ws.send(json.dumps({"type": "stop"}))

    stopped = stream(live_server, start_message(LONG, pace="realtime"), on_frame=stop_at_10)
    assert whole.end["frames_sent"] == whole.header["frame_count"] and stopped.end["reason"] == "stopped"
    sent = whole.end["frames_sent"] + stopped.end["frames_sent"]
    assert _frames_sent_total(live_server, "json") - before == sent


# -- malformed clients: an error message, a close code with a reason, and everyone else served ----
BAD_STARTS = [
    ("not json", 1003, "invalid_json"),
    (b"\x00\x01binary", 1003, "binary_not_supported"),
    ('["start"]', 1008, "invalid_message"),
    ('{"type": "dance"}', 1008, "expected_start"),
    ('{"type": "update", "hand": "left", "target": [0, 1, 0]}', 1008, "expected_start"),
    ('{"type": "start"}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk"}, "encoding": "xml"}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk"}, "pace": "slow"}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk"}, "frames_per_message": 0}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk"}, "frames_per_message": 31}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk"}, "frames_per_message": "4"}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk", "left": {"target": [NaN, 1, 1]}}}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk", "duration_s": 0}}', 1008, "validation_error"),
    ('{"type": "start", "request": {"locomotion": "walk", "duration_s": 1e9}}', 1008, "duration_too_long"),
    ('{"type": "start", "request": {"locomotion": "walk", "duration_s": 100}}', 1008, "duration_too_long"),
    ('{"type": "start", "request": {"locomotion": "walk", "character": {"height_m": 7}}}', 1008, "height_out_of_range"),
    ('{"type": "start", "request": {"locomotion": "moonwalk"}}', 1008, "unknown_locomotion"),
    (
        '{"type": "start", "request": {"locomotion": "walk", "left": {"target": [60, 1, 1]}}}',
        1008,
        "target_unreachable",
    ),
]


@pytest.mark.parametrize(("first", "close_code", "code"), BAD_STARTS)
def test_malformed_first_messages(live_server, first, close_code, code):
    rec = stream(live_server, first, raw_first=True)
    assert rec.header is None and rec.frames == []
    assert [e["code"] for e in rec.errors] == [code], rec.controls
    assert rec.close_code == close_code and rec.close_reason == code


MID_STREAM = [
    ("not json", 1003, "invalid_json"),
    (b"\x00binary", 1003, "binary_not_supported"),
    ('{"type": "dance"}', 1008, "unknown_type"),
    (json.dumps(start_message(REQUEST)), 1008, "unexpected_start"),
    ('{"type": "update", "hand": "middle", "target": [0, 1, 0]}', 1008, "validation_error"),
    ('{"type": "update", "hand": "left", "target": [0, 1]}', 1008, "validation_error"),
    ('{"type": "update", "hand": "left", "target": [0, Infinity, 1]}', 1008, "validation_error"),
]


@pytest.mark.parametrize(("message", "close_code", "code"), MID_STREAM)
def test_malformed_mid_stream_messages(live_server, message, close_code, code):
    async def misbehave(ws, record):
        if record.frames[-1]["seq"] == 3:
            await ws.send(message)

    rec = stream(live_server, start_message(LONG, pace="realtime"), on_frame=misbehave)
    assert rec.header is not None and 3 <= len(rec.frames) < rec.header["frame_count"]
    assert [e["code"] for e in rec.errors] == [code]
    assert rec.end is None
    assert rec.close_code == close_code and rec.close_reason == code


def test_server_keeps_serving_after_bad_clients(live_server):
    assert httpx.get(live_server.base_url + "/healthz").status_code == 200
    rec = stream(live_server, start_message(REQUEST, pace="asap"))
    assert rec.close_code == 1000 and rec.end["frames_sent"] == rec.header["frame_count"]
    metrics = httpx.get(live_server.base_url + "/metrics").text
    assert 'motionsplice_ws_errors_total{code="invalid_json"}' in metrics
    assert 'motionsplice_ws_frames_sent_total{encoding="binary"}' in metrics


def compute_counts(server) -> dict[str, float]:
    """How many computations of each kind the server has run (its Prometheus histogram)."""
    counts = {}
    for line in httpx.get(server.base_url + "/metrics").text.splitlines():
        if line.startswith("motionsplice_splice_compute_seconds_count"):
            counts[line.split('kind="', 1)[1].split('"', 1)[0]] = float(line.rsplit(" ", 1)[1])
    return counts


def test_streams_of_one_splice_share_its_computation_and_its_encoded_frames(live_server):
    request = {**REQUEST, "duration_s": 2.3456}  # in no cache yet
    before = compute_counts(live_server)

    async def main():
        starts = [start_message(request, encoding=encoding) for encoding in ["binary"] * 4 + ["json"] * 2]
        return await asyncio.gather(*(run_stream(live_server.ws_url, start) for start in starts))

    records = asyncio.run(main())
    after = compute_counts(live_server)
    assert all(r.close_code == 1000 and len(r.frames) == r.header["frame_count"] for r in records)
    # Six streams at once: one splice, and its frames encoded once per encoding (the first one's
    # by the splice's own job)
    assert after["splice"] - before.get("splice", 0) == 1
    assert after["format"] - before.get("format", 0) == 1
    for r in records[1:]:
        for a, b in zip(records[0].frames, r.frames, strict=True):
            np.testing.assert_allclose(a["rot"], b["rot"], atol=2e-6)


def test_a_new_streams_splice_and_frames_are_one_job(live_server):
    """A stream of a new splice waits for one computation, not a splice and then its encoding;
    a stream of a splice already made (here by POST) has its frames encoded, with the same frames."""
    fresh = {**REQUEST, "duration_s": 2.4567}
    before = compute_counts(live_server)
    first = stream(live_server, start_message(fresh, encoding="binary"))
    middle = compute_counts(live_server)
    assert middle["splice"] - before.get("splice", 0) == 1
    assert middle.get("format", 0) - before.get("format", 0) == 0
    posted = {**REQUEST, "duration_s": 2.5678}
    assert httpx.post(live_server.base_url + "/v1/splices", json=posted, timeout=60).status_code == 200
    after_post = compute_counts(live_server)
    second = stream(live_server, start_message(posted, encoding="binary"))
    after = compute_counts(live_server)
    assert after["splice"] - after_post["splice"] == 0 and after["format"] - after_post.get("format", 0) == 1
    assert first.close_code == second.close_code == 1000
    again = stream(live_server, start_message(fresh, encoding="binary", pace="asap"))
    assert_same_frames(first.frames, again.frames)  # the frames the splice's job encoded, replayed from the cache


def test_a_resume_whose_client_left_stops_replaying(live_server):
    # 128 updates to replay (each a re-splice); the client leaves right after asking.
    targets = [NEW_TARGET, LONG["left"]["target"]]
    updates = [{"at_seq": 10, "hand": "left", "target": targets[i % 2]} for i in range(128)]
    start = start_message({**LONG, "duration_s": 3.0123}, resume={"from_seq": 300, "updates": updates})
    before = compute_counts(live_server).get("resplice", 0)

    async def ask_and_leave():
        async with websockets.connect(live_server.ws_url) as ws:
            await ws.send(json.dumps(start))
            await asyncio.sleep(0.3)

    asyncio.run(ask_and_leave())
    time.sleep(3.0)  # the ones started by now are counted: left running, all 128 would be done or under way
    replayed = compute_counts(live_server).get("resplice", 0) - before
    time.sleep(1.0)
    # stopped: none since, and well short of the 128 (the 0.3 s the client stayed holds a couple
    # of dozen re-splices on two workers)
    assert compute_counts(live_server).get("resplice", 0) - before == replayed < 64, replayed
