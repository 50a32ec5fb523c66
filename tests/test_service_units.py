"""Small pure pieces of the web layer: signed splice ids, the bounded cache, the outbound
queue's latest-wins rule, the token bucket and rate limiter, the error -> status/close map."""

from __future__ import annotations

import asyncio

import pytest
from motionsplice.errors import ManifestError, MotionspliceError, RequestError, UnreachableTargetError
from motionsplice.server.errors import service_error
from motionsplice.server.security import RateLimiter, TokenBucket
from motionsplice.server.splice_ids import BoundedCache, InvalidSpliceId, decode_id, encode_id
from motionsplice.server.state import SingleFlight
from motionsplice.server.streaming import OutboundQueue, Outgoing

PAYLOAD = {"db": "builtin", "request": {"locomotion": "walk", "duration_s": 4.0, "left": None}}


def test_ids_round_trip_and_are_canonical():
    a = encode_id(PAYLOAD, "s3cret")
    assert decode_id(a, "s3cret") == PAYLOAD
    reordered = {"request": {"left": None, "duration_s": 4.0, "locomotion": "walk"}, "db": "builtin"}
    assert encode_id(reordered, "s3cret") == a  # same request, same id: cache hits across replicas


@pytest.mark.parametrize(
    "mangle",
    [
        lambda i: i.replace("v1.", "v2.", 1),
        lambda i: i[:-1] + ("A" if i[-1] != "A" else "B"),
        lambda i: i.split(".")[0] + "." + i.split(".")[1][::-1] + "." + i.split(".")[2],
        lambda i: i + ".extra",
        lambda i: "",
    ],
)
def test_tampered_ids_are_refused(mangle):
    with pytest.raises(InvalidSpliceId):
        decode_id(mangle(encode_id(PAYLOAD, "s3cret")), "s3cret")


def test_another_secret_refuses_the_id():
    with pytest.raises(InvalidSpliceId):
        decode_id(encode_id(PAYLOAD, "one"), "two")


def test_cache_is_lru_and_bounded_by_entries_and_frames():
    cache = BoundedCache(max_entries=2, max_frames=100)
    cache.put("a", "A", 10)
    cache.put("b", "B", 10)
    assert cache.get("a") == "A"  # a is now the most recent
    cache.put("c", "C", 10)
    assert cache.get("b") is None and cache.get("a") == "A" and cache.get("c") == "C"
    cache.put("big", "BIG", 95)  # evicts until the frame budget holds
    assert len(cache) == 1 and cache.get("big") == "BIG"
    cache.put("huge", "HUGE", 101)  # larger than the budget: not kept, nothing evicted
    assert cache.get("huge") is None and cache.get("big") == "BIG"


def test_realtime_queue_drops_the_oldest_frame_never_a_control():
    async def scenario():
        q = OutboundQueue(capacity=2)
        assert q.put_frame_dropping_oldest(Outgoing("frame", "f0", 0)) == 0
        q.put_control(Outgoing("control", "ack"))
        assert q.put_frame_dropping_oldest(Outgoing("frame", "f1", 1)) == 0
        assert q.put_frame_dropping_oldest(Outgoing("frame", "f2", 2)) == 1  # f0 goes
        return [(await q.get()).payload for _ in range(3)]

    assert asyncio.run(scenario()) == ["ack", "f1", "f2"]


def test_realtime_queue_counts_messages_and_drops_all_frames_of_one():
    async def scenario():
        q = OutboundQueue(capacity=2)
        assert q.put_frame_dropping_oldest(Outgoing("frame", "f0-3", 0, frames=4)) == 0
        assert q.put_frame_dropping_oldest(Outgoing("frame", "f4-7", 4, frames=4)) == 0  # two messages fit
        assert q.put_frame_dropping_oldest(Outgoing("frame", "f8-9", 8, frames=2)) == 4  # f0-3 goes, 4 frames
        return [(await q.get()).payload for _ in range(2)]

    assert asyncio.run(scenario()) == ["f4-7", "f8-9"]


def test_asap_queue_waits_for_room():
    async def scenario():
        q = OutboundQueue(capacity=2)
        for i in range(2):
            await q.put_frame_waiting(Outgoing("frame", f"f{i}", i))
        blocked = asyncio.create_task(q.put_frame_waiting(Outgoing("frame", "f2", 2)))
        await asyncio.sleep(0.05)
        assert not blocked.done()
        assert (await q.get()).payload == "f0"
        await asyncio.wait_for(blocked, 1)
        return [(await q.get()).payload for _ in range(2)]

    assert asyncio.run(scenario()) == ["f1", "f2"]


def test_rate_limiter_bursts_then_refills():
    limiter = RateLimiter(rate_per_s=1000.0, burst=3)
    assert [limiter.allow("c") for _ in range(3)] == [0.0, 0.0, 0.0]
    wait = limiter.allow("c")
    assert 0 < wait <= 0.002
    assert limiter.allow("other") == 0.0  # per client
    assert RateLimiter(0, 1).allow("c") == 0.0  # rate 0 disables it


def test_token_bucket_takes_bursts_then_says_how_long_to_wait():
    bucket = TokenBucket(rate_per_s=2.0, burst=2, now=0.0)
    assert [bucket.take(now=0.0) for _ in range(2)] == [0.0, 0.0]
    assert bucket.take(now=0.0) == pytest.approx(0.5)  # one token per 0.5 s
    assert bucket.take(now=0.5) == 0.0
    assert bucket.take(now=10.0) == 0.0 and bucket.tokens == pytest.approx(1.0)  # refills up to the burst


@pytest.mark.parametrize(
    ("error", "status", "close_code", "code"),
    [
        (RequestError("bad", code="unknown_locomotion", details={"known": ["walk"]}), 422, 1008, "unknown_locomotion"),
        (UnreachableTargetError("left", [9, 9, 9], [0.5, 1.2, 0.4], 9.0), 422, 1008, "target_unreachable"),
        (ManifestError("broken"), 500, 1011, "manifest_invalid"),
        (MotionspliceError("bug"), 500, 1011, "motionsplice_error"),
    ],
)
def test_library_errors_map_to_one_status_and_close_code(error, status, close_code, code):
    mapped = service_error(error)
    assert (mapped.status, mapped.close_code, mapped.code, mapped.message) == (status, close_code, code, str(error))
    assert mapped.details == getattr(error, "details", None)


def test_single_flight_runs_once_for_everyone_asking_at_the_same_time():
    calls = []

    async def main():
        flights = SingleFlight()

        async def compute():
            calls.append(1)
            await asyncio.sleep(0.05)
            return "spliced"

        answers = await asyncio.gather(*(flights.run("k", compute) for _ in range(5)))
        again = await flights.run("k", compute)  # after it ended: a new computation
        return answers, again

    answers, again = asyncio.run(main())
    assert answers == ["spliced"] * 5 and again == "spliced" and len(calls) == 2


def test_single_flight_is_cancelled_only_when_everyone_waiting_has_left():
    async def main():
        flights = SingleFlight()
        finished = []

        async def compute():
            await asyncio.sleep(0.1)
            finished.append(1)
            return "done"

        staying = asyncio.ensure_future(flights.run("a", compute))
        leaving = asyncio.ensure_future(flights.run("a", compute))
        await asyncio.sleep(0.01)
        leaving.cancel()
        stayed = await staying  # one left: the computation went on for the other
        lone = asyncio.ensure_future(flights.run("b", compute))
        await asyncio.sleep(0.01)
        lone.cancel()
        await asyncio.sleep(0.15)  # everyone left "b": it was cancelled, never finished
        return stayed, leaving.cancelled(), lone.cancelled(), finished

    stayed, left, lone_left, finished = asyncio.run(main())
    assert stayed == "done" and left and lone_left and finished == [1]


def _versioned_frames(version: int, count: int, first: int = 0):
    """A one-joint clip's JSON frames whose root x is `version` (which splice a frame is from)."""
    import numpy as np
    from motionsplice.core.clip import Clip
    from motionsplice.core.skeleton import Skeleton
    from motionsplice.server.frames import FrameData

    skeleton = Skeleton(("Hips",), np.array([-1]), np.zeros((1, 3)))
    root = np.zeros((count, 3))
    root[:, 0] = version
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (count, 1, 1))
    return FrameData(Clip(skeleton, root, rot, 600.0), positions=False, first=first)


def test_an_update_resplices_after_the_frames_a_waiting_message_took():
    """asap, 30 frames a message, its queue full: the producer waits holding the frames of its next
    message; an update arriving then starts after them (from_frame = next_seq + lead), so every
    frame from the update's seq on is the new splice's and no message mixes two splices."""
    import json
    from types import SimpleNamespace

    from motionsplice.server.models import Pace
    from motionsplice.server.streaming import StreamSession

    count, lead = 150, 3

    async def scenario():
        session = SimpleNamespace(
            start=SimpleNamespace(pace=Pace.asap, frames_per_message=30),
            from_seq=0,
            next_seq=0,
            frames=_versioned_frames(0, count),
            loop=asyncio.get_running_loop(),
            stop_event=asyncio.Event(),
            installed=asyncio.Event(),
            pending_from=None,
            out=OutboundQueue(capacity=2),
            metrics=None,
            frames_dropped=0,
        )
        producer = asyncio.create_task(StreamSession.produce(session))
        await asyncio.sleep(0.05)  # the queue is full: the producer waits with frames 60-89 taken
        from_frame = session.next_seq + lead  # what update_loop computes
        session.pending_from = from_frame
        new = _versioned_frames(1, count, first=from_frame)
        new.before = session.frames
        session.frames = new
        session.pending_from = None
        session.installed.set()
        messages = []
        while (item := await session.out.get()).kind != "end":
            messages.append([(f["seq"], f["root"][0]) for f in json.loads(item.payload)["frames"]])
        await producer
        return from_frame, messages

    from_frame, messages = asyncio.run(scenario())
    assert from_frame == 90 + lead
    seqs = [seq for message in messages for seq, _ in message]
    assert seqs == list(range(count))
    assert all(version == (1 if seq >= from_frame else 0) for message in messages for seq, version in message)
    assert all(len({version for _, version in message}) == 1 for message in messages)
