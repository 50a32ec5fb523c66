"""The client SDK against a REAL server on 127.0.0.1 (the live_server fixture of conftest_server).

Every REST method (sync and async), errors mapped from server codes, both stream encodings,
mid-stream updates, stop, and a connection cut for real (a TCP proxy in this file that we
sever mid-stream) resumed with no gaps or duplicates.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import struct
import threading
import time

import numpy as np
import pytest
from motionsplice.core.bvh import load_bvh
from motionsplice_client import (
    AsyncSpliceClient,
    AuthError,
    HandTask,
    InvalidInputError,
    InvalidRequestError,
    NotFoundError,
    PayloadTooLargeError,
    PosePlayer,
    RetryPolicy,
    SpliceClient,
    SpliceRequest,
    StreamRejectedError,
    TransportError,
    UnreachableTargetError,
    frame_from_json,
)
from motionsplice_client.conventions import frame_to_unity
from websockets.sync.client import connect as ws_connect

# Clamped, so the request is valid whatever the database's reach is.
TARGET = (0.3, 1.15, 1.2)
REQUEST = SpliceRequest("walk", 2.0, left=HandTask("reach", TARGET), on_unreachable="clamp")
MOVED_TARGET = (0.2, 1.3, 1.6)
FAST_RETRY = RetryPolicy(attempts=4, backoff_s=0.05, max_backoff_s=0.2)


def stack(frames):
    return (
        np.array([f.seq for f in frames]),
        np.stack([np.asarray(f.root_pos) for f in frames]),
        np.stack([np.asarray(f.local_rot) for f in frames]),
    )


def assert_same_frames(a, b, atol=1e-6):
    sa, ra, qa = stack(a)
    sb, rb, qb = stack(b)
    np.testing.assert_array_equal(sa, sb)
    np.testing.assert_allclose(ra, rb, atol=atol)
    # q and -q are one rotation: align signs, then compare components.
    qb = np.where(np.sum(qa * qb, axis=-1, keepdims=True) < 0, -qb, qb)
    np.testing.assert_allclose(qa, qb, atol=atol)


@pytest.fixture(scope="module")
def client(live_server):
    with SpliceClient(live_server.base_url, retry=FAST_RETRY) as c:
        yield c


@pytest.fixture(scope="module")
def reference(client):
    """The uninterrupted asap binary stream of REQUEST, and its REST twin with frames."""
    stream = client.stream(REQUEST, encoding="binary", pace="asap")
    frames = list(stream)
    return frames, stream, client.splice(REQUEST, include_frames=True)


# --- a TCP proxy we can cut --------------------------------------------------------------


class CuttableProxy:
    """Forwards 127.0.0.1:port to the server. ``cut()`` severs every open connection with RST.

    ``throttle_bps`` slows server->client traffic, so an asap stream is still mid-way when cut.
    ``refuse_first`` resets that many new connections at once (the request never leaves).
    ``swallow_first`` forwards that many requests but resets the client instead of answering
    (the server did the work; the client cannot know).
    """

    def __init__(
        self, upstream_port: int, throttle_bps: float | None = None, refuse_first: int = 0, swallow_first: int = 0
    ):
        self.upstream_port = upstream_port
        self.throttle_bps = throttle_bps
        self.refuse_left = refuse_first
        self.swallow_left = swallow_first
        self.connections = 0
        self.bytes_down = 0  # server -> client bytes forwarded
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._closed = False
        threading.Thread(target=self._accept_loop, daemon=True).start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _accept_loop(self) -> None:
        while not self._closed:
            try:
                down, _ = self._listener.accept()
            except OSError:
                return
            self.connections += 1
            if self.refuse_left > 0:
                self.refuse_left -= 1
                self._reset(down)
                continue
            up = socket.create_connection(("127.0.0.1", self.upstream_port))
            with self._lock:
                self._open += [down, up]
            swallow = self.swallow_left > 0
            self.swallow_left -= swallow
            threading.Thread(target=self._pump, args=(down, up, False), daemon=True).start()
            threading.Thread(target=self._pump, args=(up, down, True, swallow), daemon=True).start()

    @staticmethod
    def _reset(sock: socket.socket) -> None:
        # shutdown() first: close() alone does not wake a thread blocked in recv() on it.
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            sock.close()

    def _pump(self, src: socket.socket, dst: socket.socket, downstream: bool, swallow: bool = False) -> None:
        bps = self.throttle_bps if downstream else None
        try:
            while True:
                data = src.recv(2048 if bps else 65536)
                if not data:
                    break
                if swallow:  # the answer exists; the client never sees it
                    self._reset(dst)
                    break
                dst.sendall(data)
                if downstream:
                    self.bytes_down += len(data)
                if bps:
                    time.sleep(len(data) / bps)
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                dst.shutdown(socket.SHUT_WR)

    def cut(self) -> None:
        with self._lock:
            socks, self._open = self._open, []
        for s in socks:
            self._reset(s)

    def close(self) -> None:
        self._closed = True
        self._listener.close()
        self.cut()


@pytest.fixture
def proxy(live_server):
    port = int(live_server.base_url.rsplit(":", 1)[1])
    made = []

    def make(**kw) -> CuttableProxy:
        made.append(CuttableProxy(port, **kw))
        return made[-1]

    yield make
    for p in made:
        p.close()


# --- REST -----------------------------------------------------------------------------------


def test_health_ready_skeleton_clips_action_space(client):
    assert client.health()["status"]
    assert client.ready()["status"]
    sk = client.skeleton()
    tall = client.skeleton(height=2.0)
    assert sk.names == tall.names and sk.joints[0].parent == -1
    assert all(0 <= j.parent < i for i, j in enumerate(sk.joints) if i > 0)
    assert {j.layer for j in sk.joints} == {"lower", "trunk", "left_arm", "right_arm"}
    assert sk.names[sk.hand_index("left")] == "LeftHand" and sk.names[sk.hand_index("right")] == "RightHand"
    ratio = np.linalg.norm([j.offset for j in tall.joints]) / np.linalg.norm([j.offset for j in sk.joints])
    assert ratio == pytest.approx(2.0 / (sk.height_m or 1.75), rel=1e-3)
    clips = client.clips()
    assert "walk" in [c.id for c in clips.locomotion]
    assert "reach" in clips.action_ids("left") and "reach" in clips.action_ids("right")
    walk = next(c for c in clips.locomotion if c.id == "walk")
    assert walk.speed_mps > 0.3 and walk.fps == 60
    space = client.action_space("left")
    assert space.hand == "left" and space.action == "reach"
    v = np.array(space.vertices)
    assert v.shape[1] == 3 and len(space.tetrahedra) > 0
    assert np.all(np.array(space.tetrahedra) < len(v))
    assert client.action_space("right", height=1.5, action="reach").height_m == 1.5
    assert space.locomotion is None
    aligned = client.action_space("right", locomotion="walk")
    assert aligned.locomotion == "walk" and aligned.vertices != client.action_space("right").vertices
    with pytest.raises(NotFoundError):
        client.action_space("right", locomotion="moonwalk")
    with pytest.raises(InvalidInputError):
        client.action_space("middle")


def test_splice_get_and_download_bvh(client, reference, tmp_path):
    _frames, _stream, rest = reference
    assert rest.id and rest.frame_count == len(rest.frames) == round(2.0 * rest.fps) + 1
    assert rest.hands["left"].action == "reach"
    assert rest.frames[0].positions.shape == (len(client.skeleton().joints), 3)
    again = client.get_splice(rest.id, include_frames=True)
    assert again.id == rest.id and again.frame_count == rest.frame_count and again.hands.keys() == rest.hands.keys()
    assert_same_frames(again.frames, rest.frames)
    path = client.download_bvh(rest.id, tmp_path / "splice.bvh")
    clip = load_bvh(path, scale=1.0)  # the service writes metres
    world = np.stack([f.positions for f in rest.frames])
    np.testing.assert_allclose(clip.global_positions(), world, atol=1e-4)


def test_rest_errors_are_mapped_from_server_codes(client):
    with pytest.raises(InvalidRequestError) as e:
        client.splice(SpliceRequest("moonwalk"))
    assert e.value.status == 422 and e.value.code and "moonwalk" in e.value.message
    with pytest.raises(UnreachableTargetError) as e:
        client.splice(SpliceRequest("walk", left=HandTask("reach", (50.0, 10.0, 50.0))))
    assert e.value.code == "target_unreachable" and "nearest" in e.value.details
    clamped = client.splice(SpliceRequest("walk", left=HandTask("reach", (50.0, 10.0, 50.0)), on_unreachable="clamp"))
    assert clamped.hands["left"].reachable is False
    with pytest.raises(InvalidRequestError) as e:
        client.splice({"locomotion": "walk", "duration_s": 1e9})
    assert e.value.status == 422
    with pytest.raises(NotFoundError) as e:
        client.get_splice("v1.not-a-real-id")
    assert e.value.code == "splice_not_found"
    with pytest.raises(NotFoundError) as e:
        client.action_space("right", action="juggle")
    assert e.value.code == "unknown_action"
    with pytest.raises(PayloadTooLargeError) as e:
        client.splice({"locomotion": "walk", "padding": "x" * 100_000})
    assert e.value.status == 413


def test_api_key_is_sent_on_rest_and_websocket(secured_server):
    with SpliceClient(secured_server.base_url, api_key="wrong") as bad:
        assert bad.health()["status"]  # health stays open
        with pytest.raises(AuthError) as e:
            bad.clips()
        assert e.value.status == 401
        with pytest.raises(StreamRejectedError) as e:
            list(bad.stream(REQUEST, pace="asap"))
        assert e.value.close_code == 1008 and e.value.code == "unauthorized"
    with SpliceClient(secured_server.base_url, api_key=secured_server.api_key) as good:
        assert good.clips().locomotion
        frames = list(good.stream(SpliceRequest("walk", 0.5), pace="asap"))
        assert len(frames) == 31


def test_gets_are_retried_and_posts_are_not(live_server, proxy):
    refusing = proxy(refuse_first=2)  # two connections reset before the request is sent
    with SpliceClient(refusing.base_url, retry=FAST_RETRY) as c:
        assert c.health()["status"]
    assert refusing.connections == 3
    swallowing = proxy(swallow_first=1)  # the server answers, the client never hears it
    with SpliceClient(swallowing.base_url, retry=FAST_RETRY) as c:
        assert c.clips().locomotion  # a GET is idempotent: retried
    assert swallowing.connections == 2
    swallowing = proxy(swallow_first=1)
    with SpliceClient(swallowing.base_url, retry=FAST_RETRY) as c, pytest.raises(TransportError):
        c.splice(REQUEST)  # the server may have done the work: not repeated
    assert swallowing.connections == 1
    with SpliceClient("http://127.0.0.1:9", retry=FAST_RETRY, timeout_s=2) as c, pytest.raises(TransportError):
        c.health()


def test_async_client_has_the_same_methods(live_server, reference, tmp_path):
    frames, _stream, rest = reference

    async def run():
        async with AsyncSpliceClient(live_server.base_url, retry=FAST_RETRY) as c:
            assert (await c.health())["status"]
            assert (await c.ready())["status"]
            assert len((await c.skeleton(height=1.6)).joints) == len(frames[0].local_rot)
            assert (await c.clips()).action_ids("left")
            assert (await c.action_space("right")).hand == "right"
            assert (await c.action_space("left", locomotion="walk")).locomotion == "walk"
            report = await c.splice(REQUEST)
            assert report.id == rest.id  # deterministic, self-describing id
            assert (await c.get_splice(report.id)).frame_count == rest.frame_count
            with pytest.raises(InvalidRequestError):
                await c.splice(SpliceRequest("moonwalk"))
            bvh = await c.download_bvh(report.id, tmp_path / "async.bvh")
            assert load_bvh(bvh, scale=1.0).num_frames == rest.frame_count
            stream = c.stream(REQUEST, encoding="json", pace="asap")
            got = [f async for f in stream]
            assert stream.report.frame_count == len(got)
            async with c.stream(REQUEST, encoding="binary", pace="realtime") as live:
                assert live.frame_count == rest.frame_count  # header read on entry
                async for f in live:
                    if f.seq == 5:
                        await live.stop()
            assert live.end["reason"] == "stopped" and live.last_seq < rest.frame_count - 1
            return got

    assert_same_frames(asyncio.run(run()), frames, atol=1e-5)


# --- streams ------------------------------------------------------------------------------


def test_both_encodings_and_rest_give_the_same_frames(client, reference):
    frames, stream, rest = reference
    assert [f.seq for f in frames] == list(range(stream.frame_count))
    assert stream.header["encoding"] == "binary" and stream.fps == 60
    assert stream.report.frame_count == len(frames) and stream.end["frames_sent"] == len(frames)
    json_stream = client.stream(REQUEST, encoding="json", pace="asap", positions=True)
    json_frames = list(json_stream)
    assert_same_frames(json_frames, frames, atol=1e-5)  # binary is float32
    assert_same_frames(rest.frames, frames, atol=1e-5)
    np.testing.assert_allclose(
        np.stack([f.positions for f in json_frames]), np.stack([f.positions for f in rest.frames]), atol=1e-5
    )
    with_pos = list(client.stream(REQUEST, encoding="binary", pace="asap", positions=True))
    np.testing.assert_allclose(with_pos[-1].positions, rest.frames[-1].positions, atol=1e-5)
    assert frame_to_unity(with_pos[0]).positions[0, 0] == pytest.approx(-with_pos[0].positions[0, 0])


def test_stream_errors_are_mapped_from_close_codes(client):
    with pytest.raises(StreamRejectedError) as e:
        list(client.stream(SpliceRequest("moonwalk"), pace="asap"))
    assert e.value.close_code == 1008 and "moonwalk" in e.value.message
    stream = client.stream(REQUEST, pace="asap")
    next(stream)
    with pytest.raises(InvalidInputError):
        stream.update_target("left", (0.0, float("inf"), 0.0))  # caught before it is sent
    stream.close()


@pytest.mark.parametrize("encoding", ["binary", "json"])
def test_mid_stream_update_resplices_the_rest(client, reference, encoding):
    frames, _stream, _rest = reference
    stream = client.stream(REQUEST, encoding=encoding, pace="realtime")
    got = []
    for f in stream:
        got.append(f)
        if f.seq == 15:
            stream.update_target("left", MOVED_TARGET)
    assert len(stream.updates) == 1, stream.rejected_updates
    at = stream.updates[0].at_seq
    assert at > 15 and stream.updates[0].hand == "left" and stream.updates[0].target == list(MOVED_TARGET)
    by_seq = {f.seq: f for f in got}
    before = [s for s in range(at) if s in by_seq]  # realtime pacing may drop a frame or two
    assert_same_frames([by_seq[s] for s in before], [frames[s] for s in before], atol=1e-5)
    after = [s for s in by_seq if s >= at]
    diff = max(np.abs(np.asarray(by_seq[s].local_rot) - np.asarray(frames[s].local_rot)).max() for s in after)
    assert diff > 1e-3, "frames after the update should follow the new target"
    assert stream.end["updates_applied"] == 1
    assert stream.report.hands["left"].target == pytest.approx(list(MOVED_TARGET))


def test_an_update_the_server_cannot_apply_is_reported_and_the_stream_goes_on(client):
    reachable = tuple(client.splice(REQUEST).hands["left"].raw["hull_centroid"])  # a point the hand reaches
    strict = SpliceRequest("walk", 2.0, left=HandTask("reach", reachable))  # on_unreachable="error"
    plain = client.splice(strict)
    assert plain.hands["left"].reachable
    stream = client.stream(strict, encoding="json", pace="realtime")
    for f in stream:
        if f.seq == 5:
            stream.update_target("left", (50.0, 10.0, 50.0))
    assert stream.updates == [] and len(stream.rejected_updates) == 1
    rejected = stream.rejected_updates[0]
    assert not rejected.applied and rejected.error["code"] == "target_unreachable"
    assert stream.end["reason"] == "complete" and stream.last_seq == plain.frame_count - 1


def test_stop_ends_a_realtime_stream_early(client):
    stream = client.stream(SpliceRequest("walk", 4.0), pace="realtime")
    started = time.monotonic()
    n = 0
    for f in stream:
        n += 1
        if f.seq == 10:
            stream.stop()
    assert n < 100 and time.monotonic() - started < 3.5  # the whole stream would take > 4 s
    assert stream.end["reason"] == "stopped"


def throttle_for(proxy, encoding: str, seconds: float) -> float:
    """Bytes/s at which the whole stream of REQUEST takes ``seconds`` through the proxy.

    Measured through the proxy (the wire may be compressed), so the cut lands mid-stream.
    """
    counting = proxy()
    with SpliceClient(counting.base_url) as c:
        list(c.stream(REQUEST, encoding=encoding, pace="asap"))
    return counting.bytes_down / seconds


def test_dropped_connection_resumes_without_gaps_or_duplicates(live_server, reference, proxy):
    frames, _stream, _rest = reference
    p = proxy(throttle_bps=throttle_for(proxy, "binary", 1.0))
    with SpliceClient(p.base_url, retry=FAST_RETRY) as c:
        stream = c.stream(REQUEST, encoding="binary", pace="asap", resume=True)
        got = []
        for f in stream:
            got.append(f)
            if f.seq == 40:
                p.cut()
    assert stream.resumes == 1 and p.connections == 2
    assert [f.seq for f in got] == list(range(len(frames)))  # no gap, no duplicate
    assert_same_frames(got, frames)
    assert stream.report.frame_count == len(frames)


@pytest.mark.parametrize("encoding", ["binary", "json"])
def test_frames_come_one_by_one_however_many_a_message_carries(client, reference, encoding):
    frames, _stream, _rest = reference
    stream = client.stream(REQUEST, encoding=encoding, pace="realtime", frames_per_message=5)
    got = list(stream)
    assert stream.header["frames_per_message"] == 5 and stream.end["frames_dropped"] == 0
    assert [f.seq for f in got] == list(range(len(frames)))
    assert_same_frames(got, frames, atol=1e-5)


def test_several_frames_a_message_resume_without_gaps_or_duplicates(live_server, reference, proxy):
    frames, _stream, _rest = reference
    p = proxy(throttle_bps=throttle_for(proxy, "binary", 1.0))

    async def run():
        async with AsyncSpliceClient(p.base_url, retry=FAST_RETRY) as c:
            stream = c.stream(REQUEST, encoding="binary", pace="asap", resume=True, frames_per_message=4)
            got = []
            async for f in stream:
                got.append(f)
                if f.seq == 41:  # inside the message of frames 40-43
                    p.cut()
            return stream, got

    stream, got = asyncio.run(run())
    assert stream.resumes == 1 and p.connections == 2
    assert [f.seq for f in got] == list(range(len(frames)))
    assert_same_frames(got, frames)


def replayed_reference(ws_url: str, updates: list[dict]) -> list:
    """An uninterrupted stream whose updates land at the given seqs (the protocol's replay)."""
    start = {
        "type": "start",
        "request": REQUEST.to_json(),
        "encoding": "json",
        "pace": "asap",
        "resume": {"from_seq": 0, "updates": updates},
    }
    frames = []
    with ws_connect(ws_url) as ws:
        ws.send(json.dumps(start))
        while True:
            msg = json.loads(ws.recv())
            if msg["type"] == "frame":
                frames.append(frame_from_json(msg))
            elif msg["type"] in ("end", "error"):
                assert msg["type"] == "end", msg
                return frames


def test_resume_replays_updates_and_matches_an_uninterrupted_stream(live_server, reference, proxy):
    frames, _stream, _rest = reference
    p = proxy()
    cut_after = None

    async def run():
        nonlocal cut_after
        async with AsyncSpliceClient(p.base_url, retry=FAST_RETRY) as c:
            # Realtime, so the update lands mid-stream (asap would have produced every frame).
            stream = c.stream(REQUEST, encoding="json", pace="realtime", resume=True)
            got = []
            async for f in stream:
                got.append(f)
                if f.seq == 10:
                    await stream.update_target("left", MOVED_TARGET)
                if stream.updates and cut_after is None and f.seq >= stream.updates[0].at_seq + 5:
                    cut_after = f.seq
                    p.cut()
            return stream, got

    stream, got = asyncio.run(run())
    assert cut_after is not None and stream.resumes == 1 and p.connections == 2
    assert len(stream.updates) == 1 and stream.end["updates_applied"] == 1  # replayed on the new connection
    seqs = [f.seq for f in got]
    assert seqs == sorted(set(seqs)) and seqs[-1] == len(frames) - 1  # no duplicates, to the end
    # Realtime pacing may drop a frame under load (the server counts them); anything else is a bug.
    assert len(frames) - len(seqs) <= 3, f"missing {sorted(set(range(len(frames))) - set(seqs))}"
    at = stream.updates[0].at_seq
    expected = replayed_reference(live_server.ws_url, [{"at_seq": at, "hand": "left", "target": list(MOVED_TARGET)}])
    assert_same_frames(got, [expected[s] for s in seqs], atol=1e-6)
    assert_same_frames(expected[:at], frames[:at], atol=1e-5)  # before the update: the plain stream
    moved = max(np.abs(np.asarray(f.local_rot) - np.asarray(frames[f.seq].local_rot)).max() for f in got if f.seq >= at)
    assert moved > 1e-3, "frames after the update should follow the new target"


@pytest.mark.parametrize("frames_per_message", [1, 4])
def test_pose_player_on_a_realtime_stream(client, frames_per_message):
    player = PosePlayer(60.0)  # frames that come early in a message of several wait in its buffer
    stream = client.stream(
        SpliceRequest("walk", 1.5), encoding="binary", pace="realtime", frames_per_message=frames_per_message
    )
    poses = []
    it = iter(stream)
    done = False
    tick = 1.0 / 144
    next_tick = time.monotonic()

    # Receive on a thread (as a game would), sample on this one at 144 Hz.
    def receive():
        nonlocal done
        for f in it:
            player.push(f, time.monotonic())
        player.finish()
        done = True

    t = threading.Thread(target=receive)
    t.start()
    while not done:
        now = time.monotonic()
        if now >= next_tick:
            pose = player.sample(now)
            if pose is not None:
                poses.append(pose)
            next_tick += tick
        time.sleep(max(0.0, next_tick - time.monotonic()))
    t.join()
    moving = [p for p in poses if 0.1 < p.t < 1.4]
    assert len(moving) > 100
    assert np.all(np.diff([p.t for p in poses]) >= 0)
    assert all(player.min_delay_s - 1e-9 <= p.delay_s <= player.max_delay_s + 1e-9 for p in poses)
    starved = sum(p.extrapolated or p.held for p in moving) / len(moving)
    assert starved < 0.2, f"{starved:.0%} of samples extrapolated or held"
