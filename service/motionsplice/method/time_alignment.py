"""Velocity-based time alignment (paper Sec. 3.3; DESIGN.md Sec. 5).

The locomotion's arm swing sets the tempo of the spliced actions. Between consecutive foot
touchdowns t(i-1), t(i) the hand travels d_hand (its path length in the character frame: the
swing, not the travel) in t_hand = t(i) - t(i-1), so v_hand = d_hand / t_hand. An action
whose hand travels d_U over its whole duration, performed at that hand speed, lasts
t_U = t_hand * d_U / d_hand. Its time scale is
s = t_U / action_duration (s < 1: played faster). The same s is applied to the other hand's
action ("mapped linearly"), so both actions keep one tempo.

API (stable; the splicer composes it):

- ``hand_trajectory(clip, partition, hand, frame="character") -> (F, 3)``: the hand in the
  measuring frame. ``"character"`` (default): the character frame of DESIGN Sec. 2 (origin the
  root's ground projection, yaw-only heading), so the body's vertical bounce is part of the
  hand's motion. ``"root"``: relative to the root itself, heading removed
  (`footsteps.hand_relative_to_root`, the pure arm swing).
  Why "character": on CMU subject 16, relative to the root the jog's hand is *not* faster than
  the walk's (0.63 vs 0.69 m/s: the jogger's bent arms swing less per step and the cadence is
  only 15% higher), so the "root" frame would make running slow actions down, against the
  paper's intent; in the character frame the run's bounce counts and v_hand is 0.92 vs
  0.61 m/s. Both are measured in tests/test_time_alignment.py.
- ``locomotion_hand_swing(clip, partition, hand, contacts, frame="character")
  -> (d_hand_m (N,), t_hand_s (N,))``: per step between consecutive footstrikes of either foot.
- ``action_hand_path_m(action, partition, hand, frame="character") -> float``: d_U over the
  whole action.
- ``time_scale(d_hand_m, t_hand_s, d_action_m, action_duration_s, scale_range) -> TimeAlignment``:
  the pure formula.
- ``time_align(locomotion, contacts, action, partition, hand, scale_range=SCALE_RANGE,
  frame="character") -> TimeAlignment``: the whole stage for the first hand's action; d_hand, t_hand are the
  mean step (total path / steps, total time / steps).
- Load time / request time split: ``mean_step(locomotion, contacts, partition, hand, frame)
  -> MeanStep`` (``precompute_mean_steps(db)`` keyed (locomotion_id, hand)), then
  ``time_align_action(step, action, partition, hand, scale_range) -> TimeAlignment`` per request.
- ``TimeAlignment.scaled_duration_s(d)``: another action's duration under the same scale.
- ``time_scaled(clip, scale) -> Clip``: the clip played at that scale (same fps, duration
  ``scale * clip.duration_s``).

Defined results where the formula has none (``reason`` says which): locomotion without two
touchdowns or without arm swing (idle/standing: ``"no_steps"``), or an action whose hand does
not move (``"static_action"``): scale 1, unclamped, the action keeps its captured timing.
The scale is clamped to ``SCALE_RANGE = (0.5, 2.0)``: beyond twice or half its captured speed a
human action stops looking like itself, and CMU walking already needs ~0.5-0.9.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionsplice.core.body_partition import BodyPartition
from motionsplice.core.clip import Clip, character_frame, to_character_frame
from motionsplice.core.footsteps import FootContacts, hand_path_between_contacts, hand_relative_to_root, path_length
from motionsplice.errors import RequestError

HANDS = ("left", "right")
HAND_FRAMES = ("character", "root")

SCALE_RANGE = (0.5, 2.0)
# How far each kind of action may leave its captured tempo (time-scale factors, slowest first):
# reaches follow the locomotion's hand speed (the paper's rule); ballistic actions (a punch, a
# knock) read wrong when slowed or hurried, so they keep their tempo within 15%; gestures 25%.
TEMPO_RANGES = {
    "reach": SCALE_RANGE,
    "punch": (0.85, 1.15),
    "knock": (0.85, 1.15),
    "drink": (0.75, 1.25),
    "other": (0.75, 1.25),
}


def tempo_range(kind: str, configured: tuple[float, float] | None = None) -> tuple[float, float]:
    """The time-scale bounds of an action: its manifest's `tempo_range`, else its kind's default."""
    if configured is not None:
        return (float(configured[0]), float(configured[1]))
    return TEMPO_RANGES.get(kind, TEMPO_RANGES["other"])


_EPS_M = 1e-6  # below a micrometre of hand travel there is no swing to measure


@dataclass(frozen=True)
class TimeAlignment:
    """The velocity-based time scale of an action on a locomotion (all SI units).

    scale:             applied time scale (action duration multiplier), clamped to scale_range
    raw_scale:         t_U / action_duration before clamping
    clamped:           whether raw_scale lay outside scale_range
    v_hand_mps:        locomotion hand speed d_hand / t_hand (0 without steps)
    t_hand_s:          mean time between consecutive touchdowns
    d_hand_m:          mean hand path per step, relative to the root
    d_action_m:        the action's hand path over its whole duration
    action_duration_s: the action's captured duration
    reason:            "ok", "no_steps" (idle locomotion) or "static_action"
    """

    scale: float
    raw_scale: float
    clamped: bool
    v_hand_mps: float
    t_hand_s: float
    d_hand_m: float
    d_action_m: float
    action_duration_s: float
    reason: str = "ok"

    @property
    def aligned_duration_s(self) -> float:
        """The action's duration after alignment: scale * action_duration_s."""
        return self.scale * self.action_duration_s

    def scaled_duration_s(self, duration_s: float) -> float:
        """Another action's duration under the same (linear) mapping."""
        return self.scale * float(duration_s)

    def to_dict(self) -> dict:
        return {
            "scale": float(self.scale),
            "raw_scale": float(self.raw_scale),
            "clamped": bool(self.clamped),
            "v_hand_mps": float(self.v_hand_mps),
            "t_hand_s": float(self.t_hand_s),
            "d_hand_m": float(self.d_hand_m),
            "d_action_m": float(self.d_action_m),
            "action_duration_s": float(self.action_duration_s),
            "aligned_duration_s": float(self.aligned_duration_s),
            "reason": self.reason,
        }


def hand_trajectory(clip: Clip, partition: BodyPartition, hand: str, frame: str = "character") -> np.ndarray:
    """(F, 3) hand positions in the measuring frame (see HAND_FRAMES), metres."""
    _check_hand(hand)
    if frame == "root":
        return hand_relative_to_root(clip, partition, hand)
    if frame != "character":
        raise RequestError(f"unknown hand frame {frame!r}; expected one of {HAND_FRAMES}")
    pos = clip.global_positions()  # one FK pass serves the hand, the hips and the origin
    origin, heading = character_frame(clip, partition, positions=pos)
    return to_character_frame(pos[:, partition.hand(hand)], origin, heading)


def locomotion_hand_swing(
    clip: Clip, partition: BodyPartition, hand: str, contacts: FootContacts, frame: str = "character"
) -> tuple[np.ndarray, np.ndarray]:
    """Per step between consecutive footstrikes (either foot): (d_hand_m (N,), t_hand_s (N,)).

    With frame="root" this is exactly `footsteps.hand_path_between_contacts`.
    """
    if frame == "root":
        swing = hand_path_between_contacts(clip, partition, hand, contacts)
        return np.asarray(swing.path_m, dtype=float), np.asarray(swing.duration_s, dtype=float)
    trajectory = hand_trajectory(clip, partition, hand, frame)
    strikes, _ = contacts.starts()
    strikes = np.unique(strikes[(strikes >= 0) & (strikes < clip.num_frames)])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(trajectory, axis=0), axis=-1))])
    return arc[strikes[1:]] - arc[strikes[:-1]], np.diff(strikes) / clip.fps


def action_hand_path_m(action: Clip, partition: BodyPartition, hand: str, frame: str = "character") -> float:
    """d_U: path length of the hand, in the same frame, over the whole action."""
    return path_length(hand_trajectory(action, partition, hand, frame))


def _check_hand(hand: str) -> None:
    if hand not in HANDS:
        raise RequestError(f"hand must be 'left' or 'right', got {hand!r}")


def time_scale(
    d_hand_m: float,
    t_hand_s: float,
    d_action_m: float,
    action_duration_s: float,
    scale_range: tuple[float, float] = SCALE_RANGE,
) -> TimeAlignment:
    """The paper's formula: t_U = t_hand * d_U / d_hand, s = t_U / duration, clamped."""
    lo, hi = float(scale_range[0]), float(scale_range[1])
    if not 0.0 < lo <= 1.0 <= hi:
        raise RequestError(f"scale_range must satisfy 0 < low <= 1 <= high, got {scale_range}")
    if not action_duration_s > 0.0:
        raise RequestError(f"action duration must be positive, got {action_duration_s} s")
    if d_hand_m < 0 or t_hand_s < 0 or d_action_m < 0:
        raise RequestError("hand paths and step time must be non-negative")
    common = {
        "t_hand_s": float(t_hand_s),
        "d_hand_m": float(d_hand_m),
        "d_action_m": float(d_action_m),
        "action_duration_s": float(action_duration_s),
    }
    if t_hand_s <= 0.0 or d_hand_m <= _EPS_M:
        return TimeAlignment(1.0, 1.0, False, 0.0, reason="no_steps", **common)
    v_hand = d_hand_m / t_hand_s
    if d_action_m <= _EPS_M:
        return TimeAlignment(1.0, 1.0, False, v_hand, reason="static_action", **common)
    t_action = t_hand_s * d_action_m / d_hand_m
    raw = t_action / action_duration_s
    scale = min(max(raw, lo), hi)
    return TimeAlignment(scale, raw, scale != raw, v_hand, **common)


@dataclass(frozen=True)
class MeanStep:
    """The locomotion side of the formula for one hand: its mean step (load-time constant)."""

    d_hand_m: float  # mean hand path per step
    t_hand_s: float  # mean time per step
    steps: int  # consecutive-footstrike pairs measured (0: idle)
    frame: str  # the measuring frame (HAND_FRAMES)


def mean_step(
    locomotion: Clip, contacts: FootContacts, partition: BodyPartition, hand: str, frame: str = "character"
) -> MeanStep:
    """d_hand, t_hand as the mean step: total path / steps, total time / steps (v = total / total)."""
    paths, durations = locomotion_hand_swing(locomotion, partition, hand, contacts, frame)
    steps = len(durations)
    if steps == 0:
        return MeanStep(0.0, 0.0, 0, frame)
    return MeanStep(float(paths.sum()) / steps, float(durations.sum()) / steps, steps, frame)


def precompute_mean_steps(db, frame: str = "character") -> dict[tuple[str, str], MeanStep]:
    """Mean step of every (locomotion_id, hand) of a `database.MotionDatabase`, for load time."""
    return {
        (loco_id, hand): mean_step(loco.clip, loco.contacts, db.partition, hand, frame)
        for loco_id, loco in db.locomotion.items()
        for hand in HANDS
    }


def time_align_action(
    step: MeanStep,
    action: Clip,
    partition: BodyPartition,
    hand: str,
    scale_range: tuple[float, float] = SCALE_RANGE,
) -> TimeAlignment:
    """The request-time half: an (e.g. blended) action against a precomputed mean step."""
    d_action = action_hand_path_m(action, partition, hand, step.frame)
    return time_scale(step.d_hand_m, step.t_hand_s, d_action, action.duration_s, scale_range)


def time_align(
    locomotion: Clip,
    contacts: FootContacts,
    action: Clip,
    partition: BodyPartition,
    hand: str,
    scale_range: tuple[float, float] = SCALE_RANGE,
    frame: str = "character",
) -> TimeAlignment:
    """Time scale for `hand`'s action while `locomotion` plays (the same hand is measured in both).

    = time_align_action(mean_step(locomotion, contacts, partition, hand, frame), action, ...).
    """
    step = mean_step(locomotion, contacts, partition, hand, frame)
    return time_align_action(step, action, partition, hand, scale_range)


def time_scaled(clip: Clip, scale: float) -> Clip:
    """The clip played `scale` times as long (scale < 1: faster), same fps, resampled by slerp."""
    if not scale > 0.0:
        raise RequestError(f"time scale must be positive, got {scale}")
    count = int(np.floor(clip.duration_s * scale * clip.fps + 1e-6)) + 1
    return clip.sample(np.arange(count) / clip.fps / scale)
