"""The websocket stream `/v1/stream` (protocol: docs/protocol.md).

A stream has two phases. Opening (`open_stream`): take the start message, splice (and replay a
resume's updates), and build the frames; any error there closes with a reason. Then one
`StreamSession` per connection runs five small tasks:
  producer  decides which frames go out when, frames_per_message at a time (realtime: when the
            first is due; asap: as fast as taken)
  sender    the only writer to the socket; takes messages from a bounded outbound queue
  reader    client messages: update / stop; anything malformed ends the stream with a reason
  updater   re-splices for updates on the compute threads, one at a time, and swaps frames in;
            updates wait one per hand (a newer one replaces it: latest wins, acked `superseded`),
            so a drag at any rate is served at the rate the server can re-splice
  watchdog  closes with 1013 a client that has not accepted a message for max_lag_s
A client that stops reading only ever blocks its own sender: realtime drops the oldest queued
frame message (latest wins, counted), asap waits on its bounded queue, and the watchdog ends both.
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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from fastapi import WebSocket
from pydantic import ValidationError
from starlette.types import Message

from motionsplice.errors import MotionspliceError
from motionsplice.method.request import HandTask, SpliceRequest
from motionsplice.method.splicer import SpliceResult

from .errors import (
    CLOSE_INTERNAL,
    CLOSE_NORMAL,
    CLOSE_POLICY,
    CLOSE_RESTART,
    CLOSE_TOO_BIG,
    CLOSE_TRY_AGAIN,
    CLOSE_UNSUPPORTED,
    ServiceError,
    rate_limited,
    service_error,
    unauthorized,
    validation_details,
)
from .frames import FrameData, dumps
from .logging import stream_id_var
from .models import MAX_UPDATES_PER_STREAM, Encoding, Pace, StartMessage, UpdateMessage
from .security import TokenBucket, bucket_key, client_key, websocket_authorized
from .settings import Settings
from .state import ServiceState

log = logging.getLogger("motionsplice.server.stream")

START_TIMEOUT_S = 10.0
# Realtime keeps at most this many frame messages queued: a newer one replaces the oldest.
REALTIME_QUEUE_MESSAGES = 2
CONTROL_SEND_TIMEOUT_S = 1.0
# Frames a stream sends between additions to motionsplice_ws_frames_sent_total (a second of a realtime
# stream; the rest when it ends): the counter's lock was a few percent of a busy server's time per frame
SENT_COUNTER_BATCH = 60
CLOSE_ABNORMAL = 1006  # never sent: what a stream counts as when the client vanished
# Client messages per second per stream (bucket of 2x): updates coalesce, so only a flood passes this.
CLIENT_MESSAGES_PER_S = 200.0


def stream_error(close_code: int, code: str, message: str, details: Any = None) -> ServiceError:
    """An error only a stream has (no REST status)."""
    return ServiceError(code, message, close_code=close_code, details=details)


class ClientGone(Exception):
    """The connection is gone; `code` is the close code when known (1012: the server is shutting down)."""

    def __init__(self, code: int | None = None):
        super().__init__(code)
        self.code = code


async def departed_close_code(ws: WebSocket) -> int:
    """Why a connection whose send failed is gone: the disconnect uvicorn queued for us (1012 when
    the server shuts down, the client's code when it closed), else 1006. Only with no reader running."""
    with contextlib.suppress(Exception):
        message = await asyncio.wait_for(ws.receive(), 0.1)
        if message["type"] == "websocket.disconnect":
            return int(message.get("code") or CLOSE_ABNORMAL)
    return CLOSE_ABNORMAL


@dataclass
class Outgoing:
    kind: str  # "frame" | "control" | "end"
    payload: Any = None  # str or bytes (frame, control)
    seq: int = -1  # a frame message's first frame
    since: float = 0.0  # due time (realtime) or queue time (asap), loop clock
    frames: int = 1  # frames in a frame message


@dataclass
class OutboundQueue:
    """Bounded FIFO; only frame messages count toward (and can be dropped for) the bound."""

    capacity: int
    items: deque = field(default_factory=deque)
    frame_messages: int = 0
    _changed: asyncio.Event = field(default_factory=asyncio.Event, repr=False)

    def put_control(self, item: Outgoing) -> None:
        self.items.append(item)
        self._changed.set()

    def put_frame_dropping_oldest(self, item: Outgoing) -> int:
        """Queue a frame message; if full, drop the oldest queued one first. Returns frames dropped."""
        dropped = 0
        if self.frame_messages >= self.capacity:
            for i, old in enumerate(self.items):
                if old.kind == "frame":
                    del self.items[i]
                    self.frame_messages -= 1
                    dropped = old.frames
                    break
        self.items.append(item)
        self.frame_messages += 1
        self._changed.set()
        return dropped

    async def put_frame_waiting(self, item: Outgoing) -> None:
        while self.frame_messages >= self.capacity:
            self._changed.clear()
            await self._changed.wait()
        self.items.append(item)
        self.frame_messages += 1
        self._changed.set()

    async def get(self) -> Outgoing:
        while not self.items:
            self._changed.clear()
            await self._changed.wait()
        item = self.items.popleft()
        if item.kind == "frame":
            self.frame_messages -= 1
        self._changed.set()
        return item


def with_target(request: SpliceRequest, hand: str, target: Any) -> SpliceRequest:
    """The request after an update (what `Splicer.resplice` splices): later re-splices start
    from every target moved so far; a hand without a task gets a reach."""
    task = request.task(hand) or HandTask()
    return replace(request, **{hand: replace(task, target=target)})


# -- receiving ---------------------------------------------------------------------------------
async def receive_json(ws: WebSocket, settings: Settings, message: Message | None = None) -> dict:
    """The next client message (or `message`, one received already) as a JSON object with a
    string type, or the stream's end."""
    if message is None:
        message = await ws.receive()
    if message["type"] == "websocket.disconnect":
        raise ClientGone(message.get("code"))
    if message.get("bytes") is not None:
        raise stream_error(CLOSE_UNSUPPORTED, "binary_not_supported", "client messages must be text JSON")
    text = message.get("text") or ""
    if len(text.encode()) > settings.max_ws_message_bytes:
        limit = settings.max_ws_message_bytes
        raise stream_error(CLOSE_TOO_BIG, "message_too_big", f"messages are limited to {limit} bytes")
    try:
        data = json.loads(text)
    except ValueError:
        raise stream_error(CLOSE_UNSUPPORTED, "invalid_json", "message is not valid JSON") from None
    except RecursionError:  # valid JSON, but nested deeper than the parser's stack
        raise stream_error(CLOSE_POLICY, "invalid_message", "message nests too deeply") from None
    if not isinstance(data, dict) or not isinstance(data.get("type"), str):
        raise stream_error(CLOSE_POLICY, "invalid_message", "a message is a JSON object with a string 'type'")
    return data


async def receive_start(ws: WebSocket, settings: Settings) -> StartMessage:
    try:
        data = await asyncio.wait_for(receive_json(ws, settings), START_TIMEOUT_S)
    except TimeoutError:
        raise stream_error(CLOSE_POLICY, "start_timeout", f"no start message within {START_TIMEOUT_S} s") from None
    if data["type"] != "start":
        raise stream_error(CLOSE_POLICY, "expected_start", f"the first message must be 'start', got {data['type']!r}")
    try:
        return StartMessage.model_validate(data)
    except ValidationError as e:
        details = validation_details(e.errors())
        raise stream_error(CLOSE_POLICY, "validation_error", "start message failed validation", details) from None


async def compute_or_close(state: ServiceState, kind: str, client: str, fn: Callable[..., Any], *args: Any) -> Any:
    """A computation whose library error ends the stream with that error's close code."""
    try:
        return await state.compute(kind, client, fn, *args)
    except MotionspliceError as e:
        raise service_error(e) from e


# -- opening -------------------------------------------------------------------------------------
@dataclass
class OpenedStream:
    """What a stream starts from: its start message, the splice (with a resume's updates) and frames."""

    start: StartMessage
    request: SpliceRequest  # the start request with every replayed update's target
    result: SpliceResult
    frames: FrameData
    from_seq: int
    updates_applied: int


async def open_stream(ws: WebSocket, state: ServiceState, start: StartMessage) -> OpenedStream:
    backend = state.require_backend()
    client = client_key(ws.scope)
    request = start.request
    binary = start.encoding == Encoding.binary
    try:
        # a new splice's frames come with it (one job), unless updates are replayed onto it
        frames_for = None if start.resume is not None and start.resume.updates else (start.positions, binary)
        result = await state.cached_splice(request, client, frames_for)
    except MotionspliceError as e:
        raise service_error(e) from e
    applied = 0
    if start.resume is not None:
        # Splices are deterministic: replaying the acknowledged updates rebuilds the same frames.
        for update in sorted(start.resume.updates, key=lambda u: u.at_seq):
            if update.at_seq >= result.clip.num_frames:
                raise stream_error(CLOSE_POLICY, "invalid_resume", f"update at_seq {update.at_seq} is past the end")
            hand = update.hand.value
            result = await compute_or_close(
                state, "resplice", client, backend.resplice, request, result, update.at_seq, hand, update.target
            )
            request = with_target(request, hand, update.target)
            applied += 1
    from_seq = min(start.resume.from_seq, result.clip.num_frames) if start.resume else 0
    if applied:  # frames no other stream has
        frames = await state.compute("format", client, FrameData, result.clip, start.positions, binary, from_seq)
    else:
        frames = await state.cached_frames(request, result, client, start.positions, binary)
    return OpenedStream(start, request, result, frames, from_seq, applied)


async def open_unless_client_leaves(
    ws: WebSocket, state: ServiceState, start: StartMessage
) -> tuple[OpenedStream, Message | None]:
    """`open_stream`, cancelled when the client leaves meanwhile (a resume's replay is up to 128
    re-splices: none is started for a client that has gone). A message the client sends while
    the stream opens is returned, for the read loop to take first."""
    opening = asyncio.ensure_future(open_stream(ws, state, start))
    receiving = asyncio.ensure_future(ws.receive())
    try:
        await asyncio.wait({opening, receiving}, return_when=asyncio.FIRST_COMPLETED)
        message = receiving.result() if receiving.done() else None
        if message is not None and message["type"] == "websocket.disconnect":
            # the close code is known only here (1012: the server shuts down): not for later
            raise ClientGone(message.get("code"))
        return await opening, message  # done, or the client spoke first: no more watching
    finally:
        for task in (opening, receiving):
            task.cancel()


# -- the running stream ----------------------------------------------------------------------------
class StreamSession:
    """One open stream: its five tasks and what they share."""

    def __init__(
        self, ws: WebSocket, state: ServiceState, stream_id: str, opened: OpenedStream, early: Message | None = None
    ):
        settings = state.settings
        self.early_message = early  # received while the stream opened
        self.ws = ws
        self.state = state
        self.settings = settings
        self.metrics = state.metrics
        self.backend = state.require_backend()
        self.stream_id = stream_id
        self.client = client_key(ws.scope)
        self.loop = asyncio.get_running_loop()
        self.start = opened.start
        self.request = opened.request  # the request with every applied update's target
        self.result = opened.result
        self.frames = opened.frames
        self.from_seq = opened.from_seq
        self.next_seq = opened.from_seq
        self.updates_applied = opened.updates_applied
        self.frames_sent = 0
        self.frames_dropped = 0
        realtime = self.start.pace == Pace.realtime
        per_message = self.start.frames_per_message
        # asap's bound is in frames (what the memory limits were measured with), held as messages
        asap_messages = max(2, math.ceil(settings.stream_queue_frames / per_message))
        self.out = OutboundQueue(REALTIME_QUEUE_MESSAGES if realtime else asap_messages)
        self.stop_event = asyncio.Event()
        self.nap: asyncio.Future | None = None  # the producer's wait for its next message; a stop ends it
        self.installed = asyncio.Event()
        self.pending_from: int | None = None  # frame a computing update starts at; producer waits
        self.sending_since: float | None = None
        self.peer_close_code: int | None = None
        # The newest update waiting per hand (insertion order: the hand that waited longest first).
        self.waiting_updates: dict[str, UpdateMessage] = {}
        self.resplicing_hand: str | None = None
        self.held_acks: list[tuple[dict, dict]] = []  # superseded while an earlier one computes
        self.update_waiting = asyncio.Event()
        self.resplice_bucket = TokenBucket(settings.max_updates_per_s, 2 * settings.max_updates_per_s)
        self.message_bucket = TokenBucket(CLIENT_MESSAGES_PER_S, 2 * CLIENT_MESSAGES_PER_S)

    # -- reading ------------------------------------------------------------------------------
    async def read_loop(self) -> None:
        while True:
            early, self.early_message = self.early_message, None
            try:
                data = await receive_json(self.ws, self.settings, early)
            except ClientGone as e:
                self.peer_close_code = e.code  # the sender may notice first, without the code
                raise
            if self.message_bucket.take() > 0:
                raise stream_error(
                    CLOSE_POLICY, "rate_limited", f"over {CLIENT_MESSAGES_PER_S:.0f} messages per second"
                )
            kind = data["type"]
            if kind == "stop":
                self.stop_event.set()
                _wake(self.nap)
            elif kind == "update":
                try:
                    update = UpdateMessage.model_validate(data)
                except ValidationError as e:
                    details = validation_details(e.errors())
                    raise stream_error(CLOSE_POLICY, "validation_error", "update failed validation", details) from None
                self.wait_for_turn(update)
            elif kind == "start":
                raise stream_error(CLOSE_POLICY, "unexpected_start", "the stream has already started")
            else:
                raise stream_error(CLOSE_POLICY, "unknown_type", f"unknown message type {kind!r}")

    # -- updating -------------------------------------------------------------------------------
    def wait_for_turn(self, update: UpdateMessage) -> None:
        """Keep the update as its hand's next; one it replaces is answered `superseded`."""
        hand = update.hand.value
        overtaken = self.waiting_updates.pop(hand, None)
        if overtaken is not None:
            ack = {"type": "ack", "seq": self.next_seq, "hand": hand, "target": overtaken.target}
            error = {"code": "superseded", "message": "a newer update for this hand came first"}
            if self.resplicing_hand == hand:  # acks go out in the order sent: after the one computing
                self.held_acks.append((ack, error))
            else:
                self._ack(ack, False, None, error)
        self.waiting_updates[hand] = update
        self.update_waiting.set()

    async def next_update(self) -> UpdateMessage:
        """The update whose turn it is, at most max_updates_per_s re-splices a second."""
        while not self.waiting_updates:
            self.update_waiting.clear()
            await self.update_waiting.wait()
        while (wait_s := self.resplice_bucket.take()) > 0:
            await asyncio.sleep(wait_s)  # newer updates may replace the waiting ones meanwhile
        hand = next(iter(self.waiting_updates))
        return self.waiting_updates.pop(hand)

    async def update_loop(self) -> None:
        lead = math.ceil(self.settings.update_lead_s * self.frames.fps)
        while True:
            update = await self.next_update()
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
            self.resplicing_hand = hand
            try:
                new = await self.state.compute(
                    "resplice",
                    self.client,
                    self.backend.resplice,
                    self.request,
                    self.result,
                    from_frame,
                    hand,
                    update.target,
                )
                binary = self.start.encoding == Encoding.binary
                frames = await self.state.compute(
                    "format", self.client, FrameData, new.clip, self.start.positions, binary, from_frame
                )
            except ServiceError as e:  # the pool or this client's budget is full: the motion goes on
                self._ack(ack, False, None, {"code": e.code, "message": e.message})
            except MotionspliceError as e:
                error = service_error(e)
                if error.close_code == CLOSE_INTERNAL:
                    raise error from e
                # An unreachable or invalid target leaves the current motion playing.
                reachable = False if error.code == "target_unreachable" else None
                self._ack(ack, False, reachable, {"code": error.code, "message": error.message})
            else:
                frames.before = self.frames  # until the producer reaches from_frame
                self.result, self.frames = new, frames
                self.request = with_target(self.request, hand, update.target)
                self.updates_applied += 1
                hand_report = (new.report.get("hands") or {}).get(hand) or {}
                self._ack(ack, True, hand_report.get("reachable"))
            finally:
                self.pending_from = None
                self.installed.set()
                self.resplicing_hand = None
                for held, error in self.held_acks:
                    self._ack(held, False, None, error)
                self.held_acks.clear()

    def _ack(self, ack: dict, applied: bool, reachable: bool | None, error: dict | None = None) -> None:
        message = {**ack, "applied": applied, "reachable": reachable}
        if error is not None:
            message["error"] = error
        self.out.put_control(Outgoing("control", dumps(message)))

    # -- sending --------------------------------------------------------------------------------
    async def produce(self) -> None:
        realtime = self.start.pace == Pace.realtime
        per_message = self.start.frames_per_message
        seq = self.from_seq
        t0 = self.loop.time()
        while seq < self.frames.count and not self.stop_event.is_set():
            due = t0 + (seq - self.from_seq) / self.frames.fps
            if realtime:
                # one yield per message lets the sender take the last one: drops must mean a slow
                # client, not a busy producer; a message of several frames waits for a stop too
                # (up to half a second apart), one frame a message notices it within a frame below
                delay = due - self.loop.time()
                if per_message == 1 or delay <= 0:
                    await asyncio.sleep(delay if delay > 0 else 0)
                else:  # a timer a stop can cut short (wait_for's task per message cost 3x a sleep)
                    self.nap = self.loop.create_future()
                    timer = self.loop.call_later(delay, _wake, self.nap)
                    try:
                        await self.nap
                    finally:
                        timer.cancel()
                        self.nap = None
            while self.pending_from is not None and seq >= self.pending_from:
                await self.installed.wait()
            if self.stop_event.is_set():
                break
            frames = self.frames
            if frames.before is not None and seq >= frames.first:
                frames.before = None  # the frames a re-splice replaced are all sent
            # a message's frames: up to per_message, from one encoding, not past a re-splice's start
            stop = frames.run_stop(seq, seq + per_message)
            if self.pending_from is not None:
                stop = min(stop, self.pending_from)
            count = stop - seq
            payload = frames.encoded(seq, count, listed=per_message > 1)
            item = Outgoing("frame", payload, seq, due if realtime else self.loop.time(), count)
            self.next_seq = stop  # these frames are taken: an update re-splices after them
            if realtime:
                dropped = self.out.put_frame_dropping_oldest(item)
                if dropped:
                    self.frames_dropped += dropped
                    self.metrics.frames_dropped.inc(dropped)
            else:
                await self.out.put_frame_waiting(item)
            seq = stop
        self.out.put_control(Outgoing("end"))

    def end_message(self) -> dict:
        return {
            "type": "end",
            "reason": "stopped" if self.stop_event.is_set() else "complete",
            "report": self.result.report,
            "frames_sent": self.frames_sent,
            "frames_dropped": self.frames_dropped,
            "updates_applied": self.updates_applied,
        }

    async def send_loop(self) -> None:
        sent_counter = self.metrics.frames_sent.labels(self.start.encoding.value)
        counted = 0  # frames already in the counter: added to every SENT_COUNTER_BATCH frames, and at the end
        try:
            while True:
                item = await self.out.get()
                if item.kind == "end":
                    sent_counter.inc(self.frames_sent - counted)  # counted before the client hears the end
                    counted = self.frames_sent
                    await self._send(Outgoing("control", dumps(self.end_message())))
                    return
                await self._send(item)
                if item.kind == "frame":
                    self.frames_sent += item.frames
                    self.metrics.send_latency.observe(max(0.0, self.loop.time() - item.since))
                    if self.frames_sent - counted >= SENT_COUNTER_BATCH:
                        sent_counter.inc(self.frames_sent - counted)
                        counted = self.frames_sent
        finally:
            if self.frames_sent > counted:
                sent_counter.inc(self.frames_sent - counted)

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
                raise stream_error(CLOSE_TRY_AGAIN, "client_too_slow", f"the client accepted no message for {limit} s")

    def header(self) -> dict:
        frames = self.frames
        return {
            "type": "header",
            "stream_id": self.stream_id,
            "fps": frames.fps,
            "frame_count": frames.count,
            "from_seq": self.from_seq,
            "skeleton": self.backend.skeleton_json(frames.skeleton),
            "encoding": self.start.encoding.value,
            "pace": self.start.pace.value,
            "positions": bool(self.start.positions),
            "frames_per_message": self.start.frames_per_message,
            "layout": frames.binary_layout(),
        }

    # -- the whole stream -----------------------------------------------------------------------
    async def run(self) -> int:
        """Send the header, then run the tasks until the end message is out; returns the close code."""
        tasks: list[asyncio.Task] = []
        try:
            await send_control(self.ws, self.header())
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
            await _cancel(tasks)
            await close(self.ws, CLOSE_NORMAL, "")
            return CLOSE_NORMAL
        finally:
            await _cancel(tasks)


def _wake(nap: asyncio.Future | None) -> None:
    if nap is not None and not nap.done():
        nap.set_result(None)


async def _cancel(tasks: list[asyncio.Task]) -> None:
    for task in tasks:
        task.cancel()
    for task in tasks:
        # Cancelled, or its error was already handled by run().
        with contextlib.suppress(BaseException):
            await task


async def send_control(ws: WebSocket, payload: dict) -> None:
    try:
        await asyncio.wait_for(ws.send_text(dumps(payload)), CONTROL_SEND_TIMEOUT_S)
    except TimeoutError:
        raise stream_error(CLOSE_TRY_AGAIN, "client_too_slow", "the client does not read") from None
    except Exception as e:
        raise ClientGone() from e


async def close(ws: WebSocket, code: int, reason: str) -> None:
    # The peer may be gone or not reading; uvicorn closes the transport when we return anyway.
    with contextlib.suppress(Exception):
        await asyncio.wait_for(ws.close(code, reason[:120]), CONTROL_SEND_TIMEOUT_S)


async def fail(ws: WebSocket, state: ServiceState, error: ServiceError) -> int:
    """Send the error message (if the client still takes it), close with its code; returns the code."""
    state.metrics.ws_errors.labels(error.code).inc()
    log.info("stream error", extra={"code": error.code, "close_code": error.close_code, "error": error.message})
    payload = {"type": "error", "code": error.code, "message": error.message}
    if error.details is not None:
        payload["details"] = error.details
    with contextlib.suppress(Exception):  # still close below
        await asyncio.wait_for(ws.send_text(dumps(payload)), CONTROL_SEND_TIMEOUT_S)
    await close(ws, error.close_code, error.code)
    return error.close_code


def admission_error(ws: WebSocket, state: ServiceState) -> ServiceError | None:
    """Why this connection may not stream (key, rate, readiness), or None. Slots are taken at
    the start message (`slot_error`): a connection that never starts holds none."""
    settings = state.settings
    if not websocket_authorized(settings.api_key, ws.headers, ws.query_params.get("token")):
        return unauthorized("missing or wrong API key")
    wait_s = state.rate.allow(bucket_key(ws.scope, authenticated=True))
    if wait_s > 0:
        return rate_limited(wait_s)
    unavailable = state.unavailable()
    if unavailable is not None:
        return unavailable
    return None


def slot_error(state: ServiceState, client: str) -> ServiceError | None:
    """Why a started stream gets no slot (the server's streams, or this address's share), or None."""
    settings = state.settings
    if state.active_streams >= settings.max_streams:
        return stream_error(CLOSE_TRY_AGAIN, "server_full", f"{settings.max_streams} streams already open")
    if state.streams_by_client.get(client, 0) >= settings.max_streams_per_client:
        limit = settings.max_streams_per_client
        return stream_error(CLOSE_TRY_AGAIN, "client_full", f"{limit} streams already open from this address")
    return None


async def serve_stream(ws: WebSocket, state: ServiceState) -> None:
    """Accept, admit, open and run one stream; every outcome is counted by its close code."""
    stream_id = uuid.uuid4().hex[:12]
    token = stream_id_var.set(stream_id)
    close_code = CLOSE_ABNORMAL
    session: StreamSession | None = None
    started = time.perf_counter()
    try:
        await ws.accept()
        refusal = admission_error(ws, state)
        if refusal is not None:
            close_code = await fail(ws, state, refusal)
            return
        try:
            start = await receive_start(ws, state.settings)
        except ClientGone as e:
            close_code = e.code or CLOSE_ABNORMAL
            return
        except ServiceError as e:
            close_code = await fail(ws, state, e)
            return
        client = client_key(ws.scope)
        refusal = slot_error(state, client)
        if refusal is not None:
            close_code = await fail(ws, state, refusal)
            return
        state.active_streams += 1
        state.streams_by_client[client] = state.streams_by_client.get(client, 0) + 1
        state.metrics.active_streams.inc()
        try:
            opened, early = await open_unless_client_leaves(ws, state, start)
            session = StreamSession(ws, state, stream_id, opened, early)
            close_code = await session.run()
        except ClientGone as e:
            close_code = e.code or (session and session.peer_close_code) or await departed_close_code(ws)
        except asyncio.CancelledError:
            # uvicorn cancels what still runs when the shutdown grace ends; it has sent the client 1012.
            # The task ends here: re-raising would only log a traceback per stream.
            close_code = CLOSE_RESTART
        except ServiceError as e:
            close_code = await fail(ws, state, e)
        except Exception as e:
            log.exception("stream failed")
            internal = stream_error(CLOSE_INTERNAL, "internal_error", f"internal error: {type(e).__name__}")
            close_code = await fail(ws, state, internal)
        finally:
            state.active_streams -= 1
            if (left := state.streams_by_client.pop(client) - 1) > 0:
                state.streams_by_client[client] = left
            state.metrics.active_streams.dec()
            log.info(
                "stream ended",
                extra={
                    "close_code": close_code,
                    "frames_sent": session.frames_sent if session else 0,
                    "frames_dropped": session.frames_dropped if session else 0,
                    "duration_s": round(time.perf_counter() - started, 3),
                },
            )
    finally:
        state.metrics.streams.labels(str(close_code)).inc()
        stream_id_var.reset(token)
