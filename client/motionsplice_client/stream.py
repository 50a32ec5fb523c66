"""Websocket streams of a splice: ``AsyncSpliceStream`` (asyncio) and ``SpliceStream`` (sync).

Both share one protocol state machine (``_StreamCore``); the two classes only differ in how
they connect, send and receive. Protocol: docs/architecture.md "Websocket protocol".

Resume: with ``resume=True`` a dropped connection (no close frame, 1001, 1012, 1013, 1014,
or a close without the end message) is reopened with a start message carrying
``resume = {"from_seq": last_seq + 1, "updates": [...]}`` listing every target update
acknowledged so far at its acknowledged sequence number; splices are deterministic, so the
frames that follow are exactly the ones an uninterrupted stream would have sent. An update
sent but not yet acknowledged when the connection dropped is replayed at ``from_seq``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import operator
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.client import connect as async_connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus
from websockets.sync.client import connect as sync_connect

from .errors import (
    AuthError,
    ConnectionLostError,
    InvalidInputError,
    SpliceClientError,
    StreamProtocolError,
    StreamRejectedError,
    TransportError,
    api_error_from_response,
    stream_error_from_close,
)
from .frames import Frame, binary_frame_size, decode_binary_frames, frame_from_json, stamp_message_t
from .models import HANDS, Skeleton, SpliceReport, _vec3
from .retry import RetryClock, RetryPolicy

ENCODINGS = ("json", "binary")
PACES = ("realtime", "asap")
MAX_FRAMES_PER_MESSAGE = 30  # the server's bound (docs/protocol.md)
# Close codes after which reconnecting can help (the server did not reject us).
RESUMABLE_CLOSE_CODES = frozenset({None, 1000, 1001, 1006, 1012, 1013, 1014})
# Closing mid-stream: frames still queued towards us delay the server's close frame; don't wait.
CLOSE_TIMEOUT_S = 1.0


@dataclass
class StreamOptions:
    encoding: str = "binary"
    pace: str = "realtime"
    positions: bool = False
    resume: bool = False
    max_resumes: int = 3  # reconnections allowed over the stream's life
    timeout_s: float = 30.0  # connect timeout and longest silence tolerated mid-stream
    retry: RetryPolicy | None = None  # backoff between reconnection attempts
    # Frames per websocket message: several cost the server and this client far less per frame;
    # realtime sends a message when its first frame is due (the others come early, to buffer)
    frames_per_message: int = 1

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise InvalidInputError(f"encoding must be one of {ENCODINGS}, got {self.encoding!r}")
        if self.pace not in PACES:
            raise InvalidInputError(f"pace must be one of {PACES}, got {self.pace!r}")
        per = self.frames_per_message
        try:
            count = operator.index(per)  # an integer (numpy's too), not a float
        except TypeError:
            count = None
        if isinstance(per, bool) or count is None or not 1 <= count <= MAX_FRAMES_PER_MESSAGE:
            raise InvalidInputError(f"frames_per_message must be an int in 1..{MAX_FRAMES_PER_MESSAGE}, got {per!r}")
        self.frames_per_message = count


@dataclass
class TargetUpdate:
    """A target change as the server applied it: frames with seq >= at_seq are re-spliced."""

    at_seq: int
    hand: str
    target: list[float]
    reachable: bool | None = None
    applied: bool = True
    error: dict[str, Any] | None = None  # the server's {"code", "message"} when not applied


@dataclass
class _StreamCore:
    """Protocol state shared by the sync and async streams (no I/O here)."""

    request: dict[str, Any]
    options: StreamOptions
    header: dict[str, Any] | None = None
    skeleton: Skeleton | None = None
    end: dict[str, Any] | None = None
    last_seq: int = -1
    frames_received: int = 0
    duplicates_skipped: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (first missing, next received)
    updates: list[TargetUpdate] = field(default_factory=list)  # acknowledged and applied, in order
    rejected_updates: list[TargetUpdate] = field(default_factory=list)  # acknowledged, not applied
    pending: list[tuple[str, list[float]]] = field(default_factory=list)  # sent, not acknowledged
    ready: deque[Frame] = field(default_factory=deque)  # received, not yet handed to the caller
    resumes: int = 0
    headers_seen: int = 0  # one per (re)connection
    connected_once: bool = False
    stopping: bool = False
    error: tuple[str, str] | None = None  # (code, message) of a server error message

    @property
    def finished(self) -> bool:
        return self.end is not None

    def start_message(self) -> str:
        resume = None
        if self.connected_once:
            from_seq = self.last_seq + 1
            frame_count = int(self.header["frame_count"]) if self.header else None
            # Unacknowledged updates: we cannot know where the server applied them; apply
            # them where we resume, and treat them as acknowledged there from now on.
            for hand, target in self.pending:
                if frame_count is not None and from_seq >= frame_count:
                    too_late = {"code": "too_late", "message": "the stream ended before the update"}
                    self.rejected_updates.append(TargetUpdate(from_seq, hand, target, None, False, too_late))
                else:
                    self.updates.append(TargetUpdate(from_seq, hand, target))
            self.pending.clear()
            resume = {
                "from_seq": from_seq,
                "updates": [{"at_seq": u.at_seq, "hand": u.hand, "target": u.target} for u in self.updates],
            }
        start = {
            "type": "start",
            "request": self.request,
            "encoding": self.options.encoding,
            "pace": self.options.pace,
            "positions": bool(self.options.positions),
            "resume": resume,
        }
        if self.options.frames_per_message != 1:  # only when asked: a server without the option refuses it
            start["frames_per_message"] = self.options.frames_per_message
        return json.dumps(start)

    def update_message(self, hand: str, target: Sequence[float]) -> tuple[str, list[float]]:
        if hand not in HANDS:
            raise InvalidInputError(f"hand must be 'left' or 'right', got {hand!r}")
        xyz = _vec3(target, "target")
        return json.dumps({"type": "update", "hand": hand, "target": xyz}), xyz

    def on_message(self, msg: str | bytes) -> None:
        """Digest one server message: its new frames (none for control messages) join `ready`."""
        if isinstance(msg, bytes | bytearray | memoryview):
            if self.header is None:
                raise StreamProtocolError("binary frame before the header", code="protocol")
            self._accept(decode_binary_frames(bytes(msg), len(self.skeleton.joints), self._positions()))
            return
        try:
            data = json.loads(msg)
        except ValueError:
            raise StreamProtocolError(f"server sent invalid JSON: {msg[:200]!r}", code="protocol") from None
        if not isinstance(data, dict):
            raise StreamProtocolError(f"server sent a non-object message: {msg[:200]!r}", code="protocol")
        kind = data.get("type")
        if kind in ("frame", "frames"):
            if self.header is None:
                raise StreamProtocolError("frame before the header", code="protocol")
            frames = data.get("frames") if kind == "frames" else [data]
            if not isinstance(frames, list) or not all(isinstance(f, dict) for f in frames):
                raise StreamProtocolError(f"malformed frames message: {msg[:200]!r}", code="protocol")
            self._accept(stamp_message_t([frame_from_json(f) for f in frames]))
            return
        if kind == "header":
            self._on_header(data)
        elif kind == "ack":
            self._on_ack(data)
        elif kind == "end":
            self.end = data
        elif kind == "error":
            self.error = (str(data.get("code", "stream_error")), str(data.get("message", "")))
        # Unknown message types are ignored: the server may add informational messages.

    def _positions(self) -> bool:
        assert self.header is not None
        return bool(self.header.get("positions", self.options.positions))

    def _on_header(self, data: dict[str, Any]) -> None:
        skeleton = Skeleton.from_json(data.get("skeleton") or {})
        if self.header is not None:  # a resumed connection must describe the same stream
            same = data.get("frame_count") == self.header.get("frame_count") and skeleton.names == self.skeleton.names
            if not same:
                raise StreamProtocolError("resumed stream's header differs from the original", code="protocol")
        layout = data.get("layout") or {}
        positions = bool(data.get("positions", self.options.positions))
        expected = binary_frame_size(len(skeleton.joints), positions)
        if data.get("encoding", self.options.encoding) == "binary" and layout.get("frame_bytes", expected) != expected:
            raise StreamProtocolError(
                f"server's binary layout has {layout['frame_bytes']} bytes per frame; this client reads "
                f"{expected} (8 + 12 + 16 J{' + 12 J' if positions else ''}, J = {len(skeleton.joints)})",
                code="protocol",
            )
        self.header, self.skeleton = data, skeleton
        self.headers_seen += 1

    def _on_ack(self, data: dict[str, Any]) -> None:
        hand = str(data.get("hand"))
        target = [float(v) for v in data.get("target") or []]
        update = TargetUpdate(
            int(data.get("seq", self.last_seq + 1)),
            hand,
            target,
            data.get("reachable"),
            bool(data.get("applied", True)),
            data.get("error"),
        )
        # The server acknowledges updates in the order they were sent.
        for i, (h, _t) in enumerate(self.pending):
            if h == hand:
                del self.pending[i]
                break
        else:
            if any(u.at_seq == update.at_seq and u.hand == hand for u in self.updates):
                return  # a replayed update acknowledged again
        (self.updates if update.applied else self.rejected_updates).append(update)

    def _accept(self, frames: list[Frame]) -> None:
        for frame in frames:
            if frame.seq <= self.last_seq:
                self.duplicates_skipped += 1
                continue
            if frame.seq > self.last_seq + 1:
                self.gaps.append((self.last_seq + 1, frame.seq))  # realtime pacing may drop frames
            self.last_seq = frame.seq
            self.frames_received += 1
            self.ready.append(frame)

    def closed_error(self, close_code: int | None, reason: str) -> SpliceClientError:
        if self.error is not None:
            return stream_error_from_close(close_code, reason, *self.error)
        return stream_error_from_close(close_code, reason)

    def can_resume(self, close_code: int | None) -> bool:
        """Reconnect? Only for drops and try-again closes, never after a rejection."""
        return (
            self.options.resume
            and not self.stopping
            and close_code in RESUMABLE_CLOSE_CODES
            and self.resumes < self.options.max_resumes
        )


def _worth_retrying(exc: SpliceClientError) -> bool:
    """During a reconnection: retry transport failures and busy servers, not rejections."""
    if isinstance(exc, AuthError | StreamRejectedError | StreamProtocolError):
        return False
    if exc.close_code is not None and exc.close_code not in RESUMABLE_CLOSE_CODES:
        return False
    return exc.status is None or exc.status >= 500 or exc.status == 429


def _close_code(exc: ConnectionClosed) -> tuple[int | None, str]:
    rcvd = exc.rcvd
    return (rcvd.code, rcvd.reason) if rcvd is not None else (None, "connection dropped")


def _handshake_error(exc: Exception, url: str) -> SpliceClientError:
    if isinstance(exc, InvalidStatus):
        status = exc.response.status_code
        try:
            body: Any = json.loads(exc.response.body or b"")
        except ValueError:
            body = (exc.response.body or b"").decode("utf-8", "replace")
        err = api_error_from_response(status, body)
        return err if status not in (401, 403) else AuthError(err.message, code=err.code, status=status)
    return TransportError(f"cannot open {url.split('?')[0]}: {exc!r}", code="transport")


class _StreamBase:
    def __init__(self, url: str, request: dict[str, Any], options: StreamOptions):
        self._url = url
        self._core = _StreamCore(request, options)
        self._ws: Any = None

    # -- what callers read ----------------------------------------------------------------
    @property
    def header(self) -> dict[str, Any] | None:
        """The header message (stream_id, fps, frame_count, skeleton, layout, ...)."""
        return self._core.header

    @property
    def skeleton(self) -> Skeleton | None:
        return self._core.skeleton

    @property
    def fps(self) -> float | None:
        return None if self._core.header is None else float(self._core.header["fps"])

    @property
    def frame_count(self) -> int | None:
        return None if self._core.header is None else int(self._core.header["frame_count"])

    @property
    def end(self) -> dict[str, Any] | None:
        """The end message (report, frames_sent, frames_dropped) once the stream finished."""
        return self._core.end

    @property
    def report(self) -> SpliceReport | None:
        """The final report, available when iteration has ended normally."""
        end = self._core.end
        return None if end is None or end.get("report") is None else SpliceReport.from_json(end["report"])

    @property
    def updates(self) -> list[TargetUpdate]:
        """Target updates acknowledged by the server, with the seq where each took effect."""
        return list(self._core.updates)

    @property
    def rejected_updates(self) -> list[TargetUpdate]:
        """Updates the server acknowledged but did not apply (unreachable, too late): see .error."""
        return list(self._core.rejected_updates)

    @property
    def resumes(self) -> int:
        """How many times the stream reconnected and resumed."""
        return self._core.resumes

    @property
    def last_seq(self) -> int:
        return self._core.last_seq

    @property
    def gaps(self) -> list[tuple[int, int]]:
        """Ranges of seq the server skipped (realtime pacing drops frames for slow readers)."""
        return list(self._core.gaps)

    @property
    def duplicates_skipped(self) -> int:
        return self._core.duplicates_skipped

    def _retry_clock(self) -> RetryClock:
        core = self._core
        return (core.options.retry or RetryPolicy()).start(f"resume at seq {core.last_seq + 1}")

    def _resume_failed(self, clock: RetryClock, last_exc: Exception | None) -> ConnectionLostError:
        return ConnectionLostError(
            f"connection lost at seq {self._core.last_seq} and resume failed ({clock.gave_up()}): {last_exc}",
            code="connection_lost",
        )


class AsyncSpliceStream(_StreamBase):
    """``async for frame in stream``; ``await stream.update_target(...)``; ``await stream.stop()``.

    Also an async context manager (``async with client.stream(req) as s``) which opens the
    connection and reads the header on entry, and closes it on exit.
    """

    async def __aenter__(self) -> AsyncSpliceStream:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def __aiter__(self) -> AsyncSpliceStream:
        return self

    async def open(self) -> None:
        """Connect, send the start message and wait for the header."""
        if self._ws is None:
            await self._connect()

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
            self._ws = None

    async def _connect(self) -> None:
        core = self._core
        try:
            self._ws = await async_connect(
                self._url, open_timeout=core.options.timeout_s, close_timeout=CLOSE_TIMEOUT_S, max_size=1 << 24
            )
        except (OSError, TimeoutError, InvalidHandshake) as e:
            raise _handshake_error(e, self._url) from None
        seen = core.headers_seen
        core.error = None  # errors belong to one connection
        with contextlib.suppress(ConnectionClosed):
            await self._ws.send(core.start_message())
        core.connected_once = True
        queued = len(core.ready)  # frames of the last connection not yet handed out
        while core.headers_seen == seen:
            try:
                await self._recv_one()
            except _Closed as e:
                raise core.closed_error(e.code_, e.reason) from None
            if len(core.ready) > queued:
                raise StreamProtocolError("frame before the header", code="protocol")

    async def _reconnect(self) -> None:
        core = self._core
        core.resumes += 1
        last_exc: Exception | None = None
        clock = self._retry_clock()
        delay: float | None = clock.policy.delay_s(0)
        while delay is not None:
            await asyncio.sleep(delay)
            try:
                await self._connect()
                return
            except SpliceClientError as e:
                if not _worth_retrying(e):
                    raise
                last_exc = e
            delay = clock.next_delay_s()
        raise self._resume_failed(clock, last_exc)

    async def _recv_one(self) -> None:
        """Receive and digest one message (its frames join core.ready); raises on close (after
        deciding about resume)."""
        core = self._core
        try:
            msg = await asyncio.wait_for(self._ws.recv(), core.options.timeout_s)
        except TimeoutError:
            await self._ws.close()
            raise ConnectionLostError(f"no message for {core.options.timeout_s} s", code="connection_lost") from None
        except ConnectionClosed as e:
            code, reason = _close_code(e)
            raise _Closed(code, reason) from None
        core.on_message(msg)
        if core.error is not None:  # an error message: the close code follows
            raise _Closed(*await self._wait_close())

    async def _wait_close(self) -> tuple[int | None, str]:
        try:
            await asyncio.wait_for(self._ws.wait_closed(), 2.0)
        except TimeoutError:
            await self._ws.close()
        return self._ws.close_code, self._ws.close_reason or ""

    async def __anext__(self) -> Frame:
        core = self._core
        if self._ws is None and not core.connected_once:
            await self.open()
        while True:
            if core.ready:  # a message of several frames: hand them out one by one
                return core.ready.popleft()
            if core.finished:
                await self.close()
                raise StopAsyncIteration
            if self._ws is None:
                raise StopAsyncIteration
            try:
                await self._recv_one()
            except (_Closed, ConnectionLostError) as e:
                code = e.code_ if isinstance(e, _Closed) else None
                reason = e.reason if isinstance(e, _Closed) else str(e)
                if core.finished or (core.stopping and core.error is None):
                    await self.close()
                    raise StopAsyncIteration from None
                if core.can_resume(code):
                    await self._reconnect()
                    continue
                raise core.closed_error(code, reason) from None

    async def update_target(self, hand: str, target: Sequence[float]) -> None:
        """Move a hand's target mid-stream; the server re-splices the remaining frames."""
        core = self._core
        message, xyz = core.update_message(hand, target)
        if self._ws is None:
            await self.open()
        core.pending.append((hand, xyz))
        try:
            await self._ws.send(message)
        except ConnectionClosed:
            if not core.options.resume:  # with resume, the update is replayed on reconnect
                core.pending.pop()
                raise

    async def stop(self) -> None:
        """Ask the server to end the stream now; iteration ends after its end message."""
        self._core.stopping = True
        if self._ws is not None:
            with contextlib.suppress(ConnectionClosed):
                await self._ws.send(json.dumps({"type": "stop"}))

    async def collect(self) -> list[Frame]:
        """Read the whole stream into a list."""
        return [f async for f in self]


class _Closed(Exception):
    def __init__(self, code: int | None, reason: str):
        super().__init__(reason)
        self.code_ = code
        self.reason = reason


class SpliceStream(_StreamBase):
    """Blocking stream: ``for frame in stream``; ``stream.update_target(...)``; ``stream.stop()``."""

    def __enter__(self) -> SpliceStream:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> SpliceStream:
        return self

    def open(self) -> None:
        if self._ws is None:
            self._connect()

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    def _connect(self) -> None:
        core = self._core
        try:
            # __enter__ marks the connection as managed by us (websockets >= 17.1 warns otherwise).
            self._ws = sync_connect(
                self._url, open_timeout=core.options.timeout_s, close_timeout=CLOSE_TIMEOUT_S, max_size=1 << 24
            ).__enter__()
        except (OSError, TimeoutError, InvalidHandshake) as e:
            raise _handshake_error(e, self._url) from None
        seen = core.headers_seen
        core.error = None  # errors belong to one connection
        # A server that rejects us (auth, full) closes at once: its error message is read below.
        with contextlib.suppress(ConnectionClosed):
            self._ws.send(core.start_message())
        core.connected_once = True
        queued = len(core.ready)  # frames of the last connection not yet handed out
        while core.headers_seen == seen:
            try:
                self._recv_one()
            except _Closed as e:
                raise core.closed_error(e.code_, e.reason) from None
            if len(core.ready) > queued:
                raise StreamProtocolError("frame before the header", code="protocol")

    def _reconnect(self) -> None:
        core = self._core
        core.resumes += 1
        last_exc: Exception | None = None
        clock = self._retry_clock()
        delay: float | None = clock.policy.delay_s(0)
        while delay is not None:
            time.sleep(delay)
            try:
                self._connect()
                return
            except SpliceClientError as e:
                if not _worth_retrying(e):
                    raise
                last_exc = e
            delay = clock.next_delay_s()
        raise self._resume_failed(clock, last_exc)

    def _recv_one(self) -> None:
        core = self._core
        try:
            msg = self._ws.recv(timeout=core.options.timeout_s)
        except TimeoutError:
            self._ws.close()
            raise ConnectionLostError(f"no message for {core.options.timeout_s} s", code="connection_lost") from None
        except ConnectionClosed as e:
            code, reason = _close_code(e)
            raise _Closed(code, reason) from None
        core.on_message(msg)
        if core.error is not None:  # an error message: the close code follows
            raise _Closed(*self._wait_close())

    def _wait_close(self) -> tuple[int | None, str]:
        with contextlib.suppress(ConnectionClosed, TimeoutError):
            self._ws.recv(timeout=2.0)
        self._ws.close()
        return self._ws.close_code, self._ws.close_reason or ""

    def __next__(self) -> Frame:
        core = self._core
        if self._ws is None and not core.connected_once:
            self.open()
        while True:
            if core.ready:  # a message of several frames: hand them out one by one
                return core.ready.popleft()
            if core.finished:
                self.close()
                raise StopIteration
            if self._ws is None:
                raise StopIteration
            try:
                self._recv_one()
            except (_Closed, ConnectionLostError) as e:
                code = e.code_ if isinstance(e, _Closed) else None
                reason = e.reason if isinstance(e, _Closed) else str(e)
                if core.finished or (core.stopping and core.error is None):
                    self.close()
                    raise StopIteration from None
                if core.can_resume(code):
                    self._reconnect()
                    continue
                raise core.closed_error(code, reason) from None

    def update_target(self, hand: str, target: Sequence[float]) -> None:
        core = self._core
        message, xyz = core.update_message(hand, target)
        if self._ws is None:
            self.open()
        core.pending.append((hand, xyz))
        try:
            self._ws.send(message)
        except ConnectionClosed:
            if not core.options.resume:
                core.pending.pop()
                raise

    def stop(self) -> None:
        self._core.stopping = True
        if self._ws is not None:
            with contextlib.suppress(ConnectionClosed):
                self._ws.send(json.dumps({"type": "stop"}))

    def collect(self) -> list[Frame]:
        return list(self)
