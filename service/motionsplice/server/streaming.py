"""The websocket stream `/v1/stream` (protocol: docs/protocol.md).

One `StreamSession` per connection runs five small tasks:
  producer  decides which frame goes out when (realtime: at its time; asap: as fast as taken)
  sender    the only writer to the socket; takes messages from a bounded outbound queue
  reader    client messages: update / stop; anything malformed ends the stream with a reason
  updater   re-splices for updates on the compute threads, one at a time, and swaps frames in
  watchdog  closes with 1013 a client that has not accepted a message for max_lag_s
A client that stops reading only ever blocks its own sender: realtime drops the oldest queued
frame (latest wins, counted), asap waits on its bounded queue, and the watchdog ends both.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from fastapi import WebSocket
from pydantic import ValidationError

from motionsplice.errors import MotionspliceError

from .backend import FrameData, jsonable
from .errors import library_error_status, validation_details
from .logging import stream_id_var
from .models import (
    MAX_UPDATES_PER_STREAM,
    Encoding,
    HandTaskModel,
    Pace,
    SpliceRequestModel,
    StartMessage,
    UpdateMessage,
)

log = logging.getLogger("motionsplice.server.stream")

START_TIMEOUT_S = 10.0
# Realtime keeps at most this many frames queued: a newer frame replaces the oldest.
REALTIME_QUEUE_FRAMES = 2
CONTROL_SEND_TIMEOUT_S = 1.0

CLOSE_NORMAL = 1000
CLOSE_UNSUPPORTED = 1003
CLOSE_POLICY = 1008
CLOSE_TOO_BIG = 1009
CLOSE_INTERNAL = 1011
CLOSE_TRY_AGAIN = 1013


class CloseStream(Exception):
    """End the stream with an error message and a close code."""

    def __init__(self, close_code: int, code: str, message: str, details: Any = None):
        super().__init__(message)
        self.close_code = close_code
        self.code = code
        self.message = message
        self.details = details


class ClientGone(Exception):
    pass


@dataclass
class Outgoing:
    kind: str  # "frame" | "control" | "end"
    payload: Any = None  # str or bytes (frame, control)
    seq: int = -1
    since: float = 0.0  # due time (realtime) or queue time (asap), loop clock


@dataclass
class OutboundQueue:
    """Bounded FIFO; only frames count toward (and can be dropped for) the bound."""

    capacity: int
    items: deque = field(default_factory=deque)
    frames: int = 0

    def __post_init__(self):
        self._changed = asyncio.Event()

    def _notify(self):
        self._changed.set()

    def put_control(self, item: Outgoing) -> None:
        self.items.append(item)
        self._notify()

    def put_frame_dropping_oldest(self, item: Outgoing) -> int:
        """Queue a frame; if full, drop the oldest queued frame first. Returns frames dropped."""
        dropped = 0
        if self.frames >= self.capacity:
            for i, old in enumerate(self.items):
                if old.kind == "frame":
                    del self.items[i]
                    self.frames -= 1
                    dropped = 1
                    break
        self.items.append(item)
        self.frames += 1
        self._notify()
        return dropped

    async def put_frame_waiting(self, item: Outgoing) -> None:
        while self.frames >= self.capacity:
            self._changed.clear()
            await self._changed.wait()
        self.items.append(item)
        self.frames += 1
        self._notify()

    async def get(self) -> Outgoing:
        while not self.items:
            self._changed.clear()
            await self._changed.wait()
        item = self.items.popleft()
        if item.kind == "frame":
            self.frames -= 1
        self._notify()
        return item


def _dumps(payload: dict) -> str:
    return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False)


def with_target(model: SpliceRequestModel, hand: str, target: list[float]) -> SpliceRequestModel:
    """The request after an update: later re-splices start from every target moved so far."""
    task = getattr(model, hand)
    return model.model_copy(update={hand: HandTaskModel(action=task.action if task else "reach", target=target)})


class TokenBucket:
    def __init__(self, rate_per_s: float, burst: float):
        self.rate = rate_per_s
        self.burst = burst
        self.tokens = burst
        self.last = time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1:
            self.tokens -= 1
            return True
        return False


class StreamSession:
    def __init__(self, websocket: WebSocket, state, stream_id: str):
        self.ws = websocket
        self.state = state
        self.settings = state.settings
        self.metrics = state.metrics
        self.stream_id = stream_id
        self.loop = asyncio.get_running_loop()
        self.frames_sent = 0
        self.frames_dropped = 0
        self.updates_applied = 0
        self.stop_event = asyncio.Event()
        self.installed = asyncio.Event()
        self.pending_from: int | None = None  # frame a computing update starts at; producer waits
        self.next_seq = 0
        self.sending_since: float | None = None
        self.update_requests: asyncio.Queue = asyncio.Queue(maxsize=8)
        self.update_bucket = TokenBucket(self.settings.max_updates_per_s, 2 * self.settings.max_updates_per_s)

    # -- receiving ----------------------------------------------------------------------------
    async def receive_json(self) -> dict:
        message = await self.ws.receive()
        if message["type"] == "websocket.disconnect":
            raise ClientGone()
        if message.get("bytes") is not None:
            raise CloseStream(CLOSE_UNSUPPORTED, "binary_not_supported", "client messages must be text JSON")
        text = message.get("text") or ""
        if len(text.encode()) > self.settings.max_ws_message_bytes:
            raise CloseStream(
                CLOSE_TOO_BIG, "message_too_big", f"messages are limited to {self.settings.max_ws_message_bytes} bytes"
            )
        try:
            data = json.loads(text)
        except ValueError:
            raise CloseStream(CLOSE_UNSUPPORTED, "invalid_json", "message is not valid JSON") from None
        if not isinstance(data, dict) or not isinstance(data.get("type"), str):
            raise CloseStream(CLOSE_POLICY, "invalid_message", "a message is a JSON object with a string 'type'")
        return data

    async def receive_start(self) -> StartMessage:
        try:
            data = await asyncio.wait_for(self.receive_json(), START_TIMEOUT_S)
        except TimeoutError:
            raise CloseStream(CLOSE_POLICY, "start_timeout", f"no start message within {START_TIMEOUT_S} s") from None
        if data["type"] != "start":
            raise CloseStream(
                CLOSE_POLICY, "expected_start", f"the first message must be 'start', got {data['type']!r}"
            )
        try:
            start = StartMessage.model_validate(data)
        except ValidationError as e:
            raise CloseStream(
                CLOSE_POLICY, "validation_error", "start message failed validation", validation_details(e.errors())
            ) from None
        if start.request.duration_s > self.settings.max_duration_s:
            raise CloseStream(
                CLOSE_POLICY,
                "duration_too_long",
                f"duration_s {start.request.duration_s} exceeds this server's limit "
                f"of {self.settings.max_duration_s} s",
            )
        return start

    async def read_loop(self) -> None:
        while True:
            data = await self.receive_json()
            kind = data["type"]
            if kind == "stop":
                self.stop_event.set()
            elif kind == "update":
                try:
                    update = UpdateMessage.model_validate(data)
                except ValidationError as e:
                    raise CloseStream(
                        CLOSE_POLICY, "validation_error", "update failed validation", validation_details(e.errors())
                    ) from None
                if not self.update_bucket.take() or self.update_requests.full():
                    raise CloseStream(CLOSE_POLICY, "rate_limited", "too many updates")
                self.update_requests.put_nowait(update)
            elif kind == "start":
                raise CloseStream(CLOSE_POLICY, "unexpected_start", "the stream has already started")
            else:
                raise CloseStream(CLOSE_POLICY, "unknown_type", f"unknown message type {kind!r}")

    # -- computing ------------------------------------------------------------------------------
    async def _splice(self, kind: str, fn, *args):
        try:
            return await self.state.compute(kind, fn, *args)
        except MotionspliceError as e:
            status, code, details = library_error_status(e)
            if status >= 500:
                raise CloseStream(CLOSE_INTERNAL, code, str(e)) from e
            raise CloseStream(CLOSE_POLICY, code, str(e), details) from None

    async def prepare(self, start: StartMessage):
        backend = self.state.backend
        self.model = start.request  # the request with every applied update's target
        result = await self.state.cached_splice(start.request, self._splice)
        if start.resume is not None:
            # Splices are deterministic: replaying the acknowledged updates rebuilds the same frames.
            for update in sorted(start.resume.updates, key=lambda u: u.at_seq):
                if update.at_seq >= result.clip.num_frames:
                    raise CloseStream(CLOSE_POLICY, "invalid_resume", f"update at_seq {update.at_seq} is past the end")
                result = await self._splice(
                    "resplice", backend.resplice, self.model, result, update.at_seq, update.hand.value, update.target
                )
                self.model = with_target(self.model, update.hand.value, update.target)
                self.updates_applied += 1
        frames = await self.state.compute("format", FrameData, result.clip, start.positions)
        return result, frames

    async def update_loop(self) -> None:
        backend = self.state.backend
        lead = math.ceil(self.settings.update_lead_s * self.frames.fps)
        while True:
            update: UpdateMessage = await self.update_requests.get()
            hand = update.hand.value
            from_frame = self.next_seq + lead
            ack = {"type": "ack", "seq": from_frame, "hand": hand, "target": update.target}
            if self.updates_applied >= MAX_UPDATES_PER_STREAM:
                limit = f"at most {MAX_UPDATES_PER_STREAM} updates per stream (a resume replays them all)"
                self._ack(ack, False, None, {"code": "too_many_updates", "message": limit})
                continue
            if from_frame >= self.frames.count:
                self._ack(ack, False, None, {"code": "too_late", "message": "the stream is ending"})
                continue
            self.pending_from = from_frame
            self.installed.clear()
            try:
                new = await self.state.compute(
                    "resplice", backend.resplice, self.model, self.result, from_frame, hand, update.target
                )
                frames = await self.state.compute("format", FrameData, new.clip, self.start.positions)
            except MotionspliceError as e:
                status, code, _ = library_error_status(e)
                if status >= 500:
                    raise CloseStream(CLOSE_INTERNAL, code, str(e)) from e
                # An unreachable or invalid target leaves the current motion playing.
                self._ack(
                    ack, False, False if code == "target_unreachable" else None, {"code": code, "message": str(e)}
                )
            else:
                self.result, self.frames = new, frames
                self.model = with_target(self.model, hand, update.target)
                self.updates_applied += 1
                hand_report = (new.report.get("hands") or {}).get(hand) or {}
                self._ack(ack, True, hand_report.get("reachable"))
            finally:
                self.pending_from = None
                self.installed.set()

    def _ack(self, ack: dict, applied: bool, reachable, error: dict | None = None) -> None:
        message = {**ack, "applied": applied, "reachable": reachable}
        if error is not None:
            message["error"] = error
        self.out.put_control(Outgoing("control", _dumps(message)))

    # -- sending --------------------------------------------------------------------------------
    def encode(self, seq: int):
        if self.start.encoding == Encoding.binary:
            return self.frames.binary(seq)
        return self.frames.json_text(seq)

    async def produce(self) -> None:
        realtime = self.start.pace == Pace.realtime
        seq = self.from_seq
        t0 = self.loop.time()
        while seq < self.frames.count and not self.stop_event.is_set():
            due = t0 + (seq - self.from_seq) / self.frames.fps
            if realtime:
                delay = due - self.loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)  # a stop is noticed within one frame below
            while self.pending_from is not None and seq >= self.pending_from:
                await self.installed.wait()
            if self.stop_event.is_set():
                break
            item = Outgoing("frame", self.encode(seq), seq, due if realtime else self.loop.time())
            if realtime:
                dropped = self.out.put_frame_dropping_oldest(item)
                if dropped:
                    self.frames_dropped += dropped
                    self.metrics.frames_dropped.inc(dropped)
                # Let the sender take it: drops must mean a slow client, not a busy producer.
                await asyncio.sleep(0)
            else:
                await self.out.put_frame_waiting(item)
            seq += 1
            self.next_seq = seq
        self.out.put_control(Outgoing("end"))

    async def send_loop(self) -> None:
        sent_counter = self.metrics.frames_sent.labels(self.start.encoding.value)
        while True:
            item = await self.out.get()
            if item.kind == "end":
                reason = "stopped" if self.stop_event.is_set() else "complete"
                item = Outgoing(
                    "control",
                    _dumps(
                        {
                            "type": "end",
                            "reason": reason,
                            "report": self.result.report,
                            "frames_sent": self.frames_sent,
                            "frames_dropped": self.frames_dropped,
                            "updates_applied": self.updates_applied,
                        }
                    ),
                )
                await self._send(item)
                return
            await self._send(item)
            if item.kind == "frame":
                self.frames_sent += 1
                sent_counter.inc()
                self.metrics.send_latency.observe(max(0.0, self.loop.time() - item.since))

    async def _send(self, item: Outgoing) -> None:
        self.sending_since = self.loop.time()
        try:
            if isinstance(item.payload, bytes):
                await self.ws.send_bytes(item.payload)
            else:
                await self.ws.send_text(item.payload)
        except Exception as e:  # the client went away mid-send
            raise ClientGone() from e
        finally:
            self.sending_since = None

    async def watchdog(self) -> None:
        limit = self.settings.max_lag_s
        while True:
            await asyncio.sleep(min(0.25, limit / 4))
            since = self.sending_since
            if since is not None and self.loop.time() - since > limit:
                raise CloseStream(CLOSE_TRY_AGAIN, "client_too_slow", f"the client accepted no message for {limit} s")

    # -- the whole stream -----------------------------------------------------------------------
    async def run(self) -> int:
        """Serve the stream; returns the close code."""
        tasks: list[asyncio.Task] = []
        try:
            self.start = await self.receive_start()
            self.result, self.frames = await self.prepare(self.start)
            resume = self.start.resume
            self.from_seq = min(resume.from_seq, self.frames.count) if resume else 0
            self.next_seq = self.from_seq
            capacity = REALTIME_QUEUE_FRAMES if self.start.pace == Pace.realtime else self.settings.stream_queue_frames
            self.out = OutboundQueue(capacity)
            await self._send_control(self.header())
            tasks = [
                asyncio.create_task(coro)
                for coro in (self.send_loop(), self.read_loop(), self.update_loop(), self.produce(), self.watchdog())
            ]
            sender = tasks[0]
            pending = set(tasks)
            while True:
                done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
                for task in done:
                    if task.exception() is not None:
                        raise task.exception()
                if sender in done:
                    break
            await self._cancel(tasks)
            await self._close(CLOSE_NORMAL, "")
            return CLOSE_NORMAL
        except ClientGone:
            await self._cancel(tasks)
            return 1006
        except CloseStream as e:
            await self._cancel(tasks)
            return await self.fail(e)
        except Exception as e:
            log.exception("stream failed")
            await self._cancel(tasks)
            return await self.fail(CloseStream(CLOSE_INTERNAL, "internal_error", f"internal error: {type(e).__name__}"))

    def header(self) -> dict:
        frames = self.frames
        return {
            "type": "header",
            "stream_id": self.stream_id,
            "fps": frames.fps,
            "frame_count": frames.count,
            "from_seq": self.from_seq,
            "skeleton": self.state.backend.skeleton_json(frames.skeleton),
            "encoding": self.start.encoding.value,
            "pace": self.start.pace.value,
            "positions": bool(self.start.positions),
            "layout": frames.binary_layout(),
        }

    async def _cancel(self, tasks) -> None:
        for task in tasks:
            task.cancel()
        for task in tasks:
            # Cancelled, or its error was already handled by run().
            with contextlib.suppress(BaseException):
                await task

    async def _send_control(self, payload: dict) -> None:
        try:
            await asyncio.wait_for(self.ws.send_text(_dumps(payload)), CONTROL_SEND_TIMEOUT_S)
        except TimeoutError:
            raise CloseStream(CLOSE_TRY_AGAIN, "client_too_slow", "the client does not read") from None
        except Exception as e:
            raise ClientGone() from e

    async def _close(self, code: int, reason: str) -> None:
        # The peer may be gone or not reading; uvicorn closes the transport when we return anyway.
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.ws.close(code, reason[:120]), CONTROL_SEND_TIMEOUT_S)

    async def fail(self, error: CloseStream) -> int:
        self.metrics.ws_errors.labels(error.code).inc()
        log.info("stream error", extra={"code": error.code, "close_code": error.close_code, "error": error.message})
        payload = {"type": "error", "code": error.code, "message": error.message}
        if error.details is not None:
            payload["details"] = error.details
        with contextlib.suppress(Exception):  # still close below
            await asyncio.wait_for(self.ws.send_text(_dumps(payload)), CONTROL_SEND_TIMEOUT_S)
        await self._close(error.close_code, error.code)
        return error.close_code


async def _reject(websocket: WebSocket, state, close_code: int, code: str, message: str) -> int:
    state.metrics.ws_errors.labels(code).inc()
    with contextlib.suppress(Exception):  # the client may have left already
        await websocket.send_text(_dumps({"type": "error", "code": code, "message": message}))
        await websocket.close(close_code, code)
    return close_code


async def stream_endpoint(websocket: WebSocket, state) -> None:
    from .app import bearer_token, client_key, key_matches

    stream_id = uuid.uuid4().hex[:12]
    token = stream_id_var.set(stream_id)
    settings = state.settings
    close_code = 1006
    try:
        await websocket.accept()
        if settings.api_key is not None and not key_matches(
            settings.api_key, bearer_token(websocket.headers, websocket.query_params.get("token"))
        ):
            close_code = await _reject(websocket, state, CLOSE_POLICY, "unauthorized", "missing or wrong API key")
            return
        if state.rate.allow(client_key(websocket.scope)) > 0:
            close_code = await _reject(websocket, state, CLOSE_POLICY, "rate_limited", "too many requests")
            return
        if state.backend is None:
            close_code = await _reject(websocket, state, CLOSE_TRY_AGAIN, "not_ready", "databases are still loading")
            return
        if state.active_streams >= settings.max_streams:
            close_code = await _reject(
                websocket, state, CLOSE_TRY_AGAIN, "server_full", f"{settings.max_streams} streams already open"
            )
            return
        state.active_streams += 1
        state.metrics.active_streams.inc()
        started = time.perf_counter()
        session = StreamSession(websocket, state, stream_id)
        try:
            close_code = await session.run()
        finally:
            state.active_streams -= 1
            state.metrics.active_streams.dec()
            log.info(
                "stream ended",
                extra={
                    "close_code": close_code,
                    "frames_sent": session.frames_sent,
                    "frames_dropped": session.frames_dropped,
                    "duration_s": round(time.perf_counter() - started, 3),
                },
            )
    finally:
        state.metrics.streams.labels(str(close_code)).inc()
        stream_id_var.reset(token)
