"""PosePlayer: turn frames arriving over a network into poses at the game's own tick rate.

Timeline: the player maps stream time to the caller's clock with an anchor ``offset`` (arrival
time minus stream time of the earliest-arriving recent frames, a frame's stream time being its
message's, ``Frame.message_t``, when messages carry several; an asap burst, whose frames
arrive far ahead of their time, does not move it, so a burst plays at the stream's rate) plus a playback ``delay``
that absorbs arrival jitter. The delay adapts to the observed jitter (95th percentile of how
late frames arrive relative to the anchor, plus one frame interval) and stays within
[min_delay_frames, max_delay_frames] frame intervals (default 1.25–2). A larger delay is
applied at once (the playhead holds still rather than jumping back); a smaller one is
reached slowly (playback runs at most ``catch_up_rate`` faster), so motion never pops.

Frames that arrive after the playhead has passed them, or twice, are dropped (stale).
When the newest frame is behind the playhead the pose is extrapolated (at most
``max_extrapolation_s``, flag ``extrapolated``), beyond that it holds (flag ``held``).
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass
from itertools import islice

import numpy as np

from . import _quat
from .errors import InvalidInputError
from .frames import Frame


@dataclass
class Pose:
    """A pose at the playhead: root position (3,), local rotations (J,4), optional world positions."""

    t: float  # stream time shown, seconds
    root_pos: np.ndarray
    local_rot: np.ndarray
    positions: np.ndarray | None
    extrapolated: bool  # the playhead was past the newest frame: predicted from the last two
    held: bool  # no frame to move to (buffering at the start, stalled stream, or ended)
    delay_s: float  # current playback delay behind the anchor timeline


@dataclass
class _Buffered:
    t: float
    seq: int
    root_pos: np.ndarray
    local_rot: np.ndarray
    positions: np.ndarray | None


class PosePlayer:
    """Jitter buffer plus interpolation. Feed ``push(frame, arrival_time)``; read ``sample(now)``.

    ``arrival_time`` and ``now`` are seconds on the same monotonic clock of the caller (e.g.
    ``time.monotonic()``); frames carry their stream time ``t``.
    """

    def __init__(
        self,
        fps: float = 60.0,
        min_delay_frames: float = 1.25,
        max_delay_frames: float = 2.0,
        max_extrapolation_s: float | None = None,
        jitter_window: int = 120,
        anchor_window: int = 30,
        catch_up_rate: float = 0.05,
    ):
        if not fps > 0 or not 0 < min_delay_frames <= max_delay_frames:
            raise InvalidInputError(
                f"need fps > 0 and 0 < min_delay_frames <= max_delay_frames, got {fps}, "
                f"{min_delay_frames}, {max_delay_frames}"
            )
        self.frame_interval_s = 1.0 / fps
        self.min_delay_s = min_delay_frames * self.frame_interval_s
        self.max_delay_s = max_delay_frames * self.frame_interval_s
        self.max_extrapolation_s = self.frame_interval_s if max_extrapolation_s is None else float(max_extrapolation_s)
        self.catch_up_rate = float(catch_up_rate)
        self._anchor_window = int(anchor_window)
        self._raw_offsets: deque[float] = deque(maxlen=int(jitter_window))  # arrival - t
        self._buffer: list[_Buffered] = []
        self._times: list[float] = []  # t of each buffered frame, for bisect
        self._offset: float | None = None  # applied anchor: local time - stream time
        self._offset_goal: float | None = None  # where the anchor is heading
        self._delay_target_s = self.min_delay_s
        self._delay_s = self.min_delay_s  # applied playback delay
        self._last_now: float | None = None
        self._last_playhead: float | None = None
        self._newest_seq = -1
        self.finished = False
        # statistics
        self.frames_pushed = 0
        self.frames_dropped_stale = 0
        self.samples = 0
        self.samples_extrapolated = 0
        self.samples_held = 0

    # -- input ----------------------------------------------------------------------------
    def push(self, frame: Frame, arrival_time: float) -> bool:
        """Buffer a received frame; returns False when it was dropped as stale or duplicate."""
        t = float(frame.t)
        stale = (self._last_playhead is not None and t < self._last_playhead) or any(
            b.seq == frame.seq for b in self._buffer
        )
        if stale:
            self.frames_dropped_stale += 1
            return False
        self.frames_pushed += 1
        self._newest_seq = max(self._newest_seq, frame.seq)
        item = _Buffered(
            t,
            frame.seq,
            np.asarray(frame.root_pos, dtype=float),
            _quat.normalize(np.asarray(frame.local_rot, dtype=float)),
            None if frame.positions is None else np.asarray(frame.positions, dtype=float),
        )
        i = bisect.bisect_right(self._times, t)
        self._times.insert(i, t)
        self._buffer.insert(i, item)
        # a message of several frames arrives when its first is due: time it by that frame
        sent_t = t if frame.message_t is None else float(frame.message_t)
        self._observe_arrival(float(arrival_time) - sent_t)
        return True

    def finish(self) -> None:
        """The stream ended: past the last frame, hold it (no extrapolation)."""
        self.finished = True

    def _observe_arrival(self, raw_offset: float) -> None:
        self._raw_offsets.append(raw_offset)
        if self._offset is None:
            self._offset = self._offset_goal = raw_offset
        else:
            recent = list(islice(reversed(self._raw_offsets), self._anchor_window))
            earliest = min(recent)
            if earliest > self._offset_goal:
                # Every recent frame arrived later than the anchor predicts: the path got
                # slower. Move the anchor to the earliest of them (applied at once).
                self._offset_goal = earliest
            elif len(recent) == self._anchor_window and max(recent) - earliest < self.max_delay_s:
                # Frames arrive in a steady band (a realtime stream, not an asap burst) whose
                # floor is earlier than the anchor: the first frame was late. Come earlier,
                # gradually (catch_up_rate), so the playhead never pops.
                self._offset_goal = earliest
        jitter = 0.0
        if len(self._raw_offsets) > 1:
            offsets = np.fromiter(self._raw_offsets, float, len(self._raw_offsets))
            k = int(0.95 * (len(offsets) - 1))  # 95th percentile (lower order statistic)
            jitter = float(np.partition(offsets, k)[k]) - self._offset_goal
        target = self.frame_interval_s + max(jitter, 0.0)
        self._delay_target_s = min(max(target, self.min_delay_s), self.max_delay_s)

    # -- output ---------------------------------------------------------------------------
    @property
    def delay_s(self) -> float:
        """Playback delay applied now (anchor to playhead); always within the configured bounds."""
        return self._delay_s

    @property
    def delay_target_s(self) -> float:
        """The delay the observed jitter asks for; the applied delay converges to it."""
        return self._delay_target_s

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    def _playhead(self, now: float) -> float:
        assert self._offset is not None and self._offset_goal is not None
        # Increases apply at once (the playhead holds still, never rewinds); decreases are
        # slewed so playback runs at most catch_up_rate faster than realtime per quantity.
        elapsed = max(now - self._last_now, 0.0) if self._last_now is not None else 0.0
        step = self.catch_up_rate * elapsed
        self._offset = max(self._offset_goal, self._offset - step)
        if self._delay_target_s >= self._delay_s:
            self._delay_s = self._delay_target_s
        else:
            self._delay_s = max(self._delay_target_s, self._delay_s - step)
        playhead = now - self._offset - self._delay_s
        if self._last_playhead is not None and playhead < self._last_playhead:
            playhead = self._last_playhead
        self._last_now, self._last_playhead = now, playhead
        return playhead

    def sample(self, now: float) -> Pose | None:
        """The pose to show at local time ``now``; None before the first frame arrived."""
        if not self._buffer:
            return None
        self.samples += 1
        ph = self._playhead(float(now))
        buf = self._buffer
        i = bisect.bisect_right(self._times, ph) - 1
        extrapolated = held = False
        if i < 0:  # still buffering: the first frame is in the future
            a, b, u, held = buf[0], buf[0], 0.0, True
        elif i == len(buf) - 1:  # past the newest frame
            if self.finished or len(buf) < 2:
                a, b, u, held = buf[-1], buf[-1], 0.0, True
            else:
                a, b = buf[-2], buf[-1]
                ahead = ph - b.t
                if ahead > self.max_extrapolation_s:
                    ahead, held = self.max_extrapolation_s, True
                else:
                    extrapolated = ahead > 0
                u = 1.0 + ahead / max(b.t - a.t, 1e-9)
            ph = a.t + u * (b.t - a.t) if a is not b else a.t
        else:
            a, b = buf[i], buf[i + 1]
            u = (ph - a.t) / max(b.t - a.t, 1e-9)
        if held:
            self.samples_held += 1
        if extrapolated:
            self.samples_extrapolated += 1
        # Keep one frame before the playhead (the lower bracket) plus everything after it.
        drop = max(0, min(i, len(buf) - 2))
        if drop:
            del buf[:drop]
            del self._times[:drop]
        root = a.root_pos + u * (b.root_pos - a.root_pos)
        rot = a.local_rot if a is b else _quat.slerp(a.local_rot, b.local_rot, u)
        pos = None
        if a.positions is not None and b.positions is not None:
            pos = a.positions + u * (b.positions - a.positions)
        return Pose(ph, root, rot, pos, extrapolated, held, self.delay_s)
