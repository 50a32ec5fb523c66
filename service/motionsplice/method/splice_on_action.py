"""Splice on action (paper Sec. 4.2, Fig. 6; DESIGN.md Sec. 8): when each hand's action runs.

With the placed locomotion's root trajectory P(t), the contact time is the moment the character
passes the target, ``t_P = argmin_t |target - P(t)|`` (horizontal distance, refined between
frames). The time-aligned action reaches its apex ``t_U`` seconds after it starts, so it starts
at ``t_s = t_P - t_U``. Each hand is scheduled on its own.

Rules where ``t_P`` is not defined by passing:
- the request names a contact time: use it;
- the locomotion stands still (idle): the distance never changes, so take the earliest time the
  action can complete: start as soon as the ease-in window fits (``t_s = ease_in_s``);
- a gesture without a target (drink, punch, knock): start at a requested time or a default 0.5 s.
If ``t_s`` would be negative the action is shifted to start at 0 and the shift is reported.

Ease windows: the arm is cross-faded (smoothstep) from the locomotion's own swing to the action
*before* the action starts moving (the action is held at its first frame meanwhile) and back after
it ends (held at its last frame), so the action's own timing — and its apex at ``t_P`` — is kept
exactly and nothing pops.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from motionsplice.core import quat
from motionsplice.errors import RequestError

DEFAULT_EASE_S = 0.3  # long enough to hide the swing->action change, short enough not to lag
DEFAULT_GESTURE_START_S = 0.5
STATIONARY_EXTENT_M = 0.15  # a root that never gets this far from its start is "standing still"


@dataclass(frozen=True)
class ContactTime:
    """When the root trajectory passes closest to a target (horizontal distance)."""

    time_s: float
    distance_m: float


@dataclass(frozen=True)
class ActionSchedule:
    """Timing of one hand's action on the locomotion's timeline (seconds from the clip start)."""

    contact_time_s: float  # apex of the action: hand at the target
    start_time_s: float  # t_s = t_P - t_U
    apex_offset_s: float  # t_U: time-aligned action's time from start to apex
    duration_s: float  # time-aligned action's whole duration
    ease_in_s: float
    ease_out_s: float
    rule: str  # "passing" | "requested" | "earliest" | "gesture"
    shifted_s: float  # > 0 when t_s was negative and the action was moved later by this much
    contact_shift_s: float = 0.0  # passing contact moved by this much to where the target is reachable
    hold_s: float = 0.0  # the hand stays at its apex this long, centred on the contact time

    @property
    def arrival_time_s(self) -> float:
        """When the hand reaches its apex (the hold begins)."""
        return self.start_time_s + self.apex_offset_s

    @property
    def release_time_s(self) -> float:
        """When the hold ends and the hand starts back."""
        return self.arrival_time_s + self.hold_s

    @property
    def end_time_s(self) -> float:
        return self.start_time_s + self.duration_s + self.hold_s

    def to_dict(self) -> dict:
        return {k: float(v) if isinstance(v, float | np.floating) else v for k, v in asdict(self).items()}


def is_stationary(root_pos: np.ndarray, threshold_m: float = STATIONARY_EXTENT_M) -> bool:
    """True when the root's ground projection stays within threshold_m of where it started (idle).

    Then the distance to a target barely changes and t_P is undefined. The extent, not the path
    length, is measured: an idle's sway adds up to a long path without going anywhere.
    """
    ground = np.asarray(root_pos, dtype=float)[:, [0, 2]]
    if len(ground) < 2:
        return True
    return float(np.max(np.linalg.norm(ground - ground[0], axis=1))) < threshold_m


def contact_time(root_pos: np.ndarray, fps: float, target: np.ndarray) -> ContactTime:
    """t_P = argmin_t |target - P(t)| over the root's ground trajectory, refined between frames.

    The trajectory is treated as piecewise linear between frames; the closest point on the two
    segments around the best frame gives the sub-frame time.
    """
    ground = np.asarray(root_pos, dtype=float)[:, [0, 2]]
    goal = np.asarray(target, dtype=float)[[0, 2]]
    if len(ground) == 0:
        raise RequestError("cannot find a contact time on an empty trajectory")
    if len(ground) == 1:
        return ContactTime(0.0, float(np.linalg.norm(goal - ground[0])))
    seg_start, seg_vec = ground[:-1], np.diff(ground, axis=0)
    seg_len2 = np.sum(seg_vec**2, axis=1)
    # closest point on every segment at once: cheap, and exact for a piecewise-linear path
    along = np.where(seg_len2 > 0, np.sum((goal - seg_start) * seg_vec, axis=1) / np.maximum(seg_len2, 1e-300), 0)
    along = np.clip(along, 0.0, 1.0)
    closest = seg_start + along[:, None] * seg_vec
    dist = np.linalg.norm(goal - closest, axis=1)
    best = int(np.argmin(dist))
    return ContactTime((best + float(along[best])) / fps, float(dist[best]))


def schedule_action(
    root_pos: np.ndarray,
    fps: float,
    apex_offset_s: float,
    duration_s: float,
    target: np.ndarray | None = None,
    *,
    contact_time_s: float | None = None,
    start_time_s: float | None = None,
    ease_in_s: float = DEFAULT_EASE_S,
    ease_out_s: float = DEFAULT_EASE_S,
    default_start_s: float = DEFAULT_GESTURE_START_S,
    snap_to_frame: bool = True,
    contact_shift_s: float = 0.0,
    hold_s: float = 0.0,
    earliest_lead_s: float | None = None,
) -> ActionSchedule:
    """Schedule one hand's action (Sec. 4.2): contact time, start time, ease windows.

    root_pos:      (F, 3) placed locomotion root positions (world)
    apex_offset_s: t_U, the time-aligned action's time from start to apex
    duration_s:    the time-aligned action's whole duration
    target:        world target or None for a gesture
    contact_time_s / start_time_s: optional requested times (contact wins over start)
    snap_to_frame: round the contact time to a frame so the apex is a real output frame
    contact_shift_s: added to a passing t_P (see `reachable_contact_frame`)
    hold_s:        the hand holds at its apex this long; the contact time is the hold's middle, so
                   the action reaches its apex hold_s / 2 before it and leaves hold_s / 2 after
    earliest_lead_s: standing still, how soon the action may start (default: ease_in_s)
    """
    if not (np.isfinite(apex_offset_s) and 0 <= apex_offset_s <= duration_s):
        raise RequestError(f"apex offset {apex_offset_s} must lie within the action's {duration_s} s")
    clip_end_s = (len(root_pos) - 1) / fps
    half_hold = 0.5 * float(hold_s)
    reach_s = apex_offset_s + half_hold  # from the start to the contact time
    lead_s = ease_in_s if earliest_lead_s is None else float(earliest_lead_s)
    if contact_time_s is not None:
        if not (np.isfinite(contact_time_s) and 0 <= contact_time_s <= clip_end_s):
            raise RequestError(f"contact_time_s must lie in [0, {clip_end_s:.3f}] s, got {contact_time_s}")
        t_p, rule = float(contact_time_s), "requested"
    elif target is not None and not is_stationary(root_pos):
        t_p, rule = contact_time(root_pos, fps, target).time_s + float(contact_shift_s), "passing"
        t_p = min(max(t_p, 0.0), clip_end_s)
    elif target is not None:
        t_p, rule = lead_s + reach_s, "earliest"
    else:
        start = default_start_s if start_time_s is None else float(start_time_s)
        if not (np.isfinite(start) and start >= 0):
            raise RequestError(f"start_time_s must be finite and >= 0, got {start_time_s}")
        t_p, rule = start + reach_s, "gesture"
    shifted = 0.0
    if t_p - reach_s < 0:
        shifted = reach_s - t_p
        t_p = reach_s
    if snap_to_frame:
        # round up when rounding would make t_s negative again
        frame = np.round(t_p * fps)
        if frame / fps < reach_s:
            frame = np.ceil(reach_s * fps - 1e-9)
        t_p = float(frame / fps)
    return ActionSchedule(
        contact_time_s=t_p,
        start_time_s=t_p - reach_s,
        apex_offset_s=float(apex_offset_s),
        duration_s=float(duration_s),
        ease_in_s=float(ease_in_s),
        ease_out_s=float(ease_out_s),
        rule=rule,
        shifted_s=float(shifted),
        contact_shift_s=float(contact_shift_s) if rule == "passing" else 0.0,
        hold_s=float(hold_s),
    )


def reachable_contact_frame(frame: int, depth_m: np.ndarray, max_shift_frames: int, margin_m: float) -> int:
    """The frame nearest `frame` at which the target lies at least margin_m inside the hand's hull.

    depth_m: (F,) how deep the target is inside the hull at each frame (negative outside), in
    the character frame of that frame. At the passing time a target beside the path sits on
    the edge of a reach space (its lateral extreme); a few frames earlier it is slightly ahead
    and well inside. Searches at most max_shift_frames either way, earlier first on ties;
    keeps `frame` when it is already inside with the margin, and the deepest frame of the
    window when none reaches the margin but some are deeper than `frame`.
    """
    depth = np.asarray(depth_m, dtype=float)
    if depth[frame] >= margin_m:
        return int(frame)
    for shift in range(1, max_shift_frames + 1):
        for f in (frame - shift, frame + shift):
            if 0 <= f < len(depth) and depth[f] >= margin_m:
                return int(f)
    lo, hi = max(frame - max_shift_frames, 0), min(frame + max_shift_frames + 1, len(depth))
    best = lo + int(np.argmax(depth[lo:hi]))
    return int(best) if depth[best] > depth[frame] else int(frame)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """3x^2 - 2x^3 on [0, 1] (clamped): zero slope at both ends, so blends start and stop gently."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ease_weights(times_s: np.ndarray, schedule: ActionSchedule) -> np.ndarray:
    """(F,) action weight: 0 -> 1 over [t_s - ease_in, t_s], 1 while it runs, 1 -> 0 after it ends."""
    t = np.asarray(times_s, dtype=float)
    rise = smoothstep((t - (schedule.start_time_s - schedule.ease_in_s)) / max(schedule.ease_in_s, 1e-9))
    fall = 1.0 - smoothstep((t - schedule.end_time_s) / max(schedule.ease_out_s, 1e-9))
    return np.minimum(rise, fall)


def action_local_times(times_s: np.ndarray, schedule: ActionSchedule, time_scale: float) -> np.ndarray:
    """Times in the action's own (unscaled) clip for each output time, held at its first/last frame.

    The time-aligned action lasts ``time_scale`` times its own duration, so local = (t - t_s) / s.
    """
    if not (np.isfinite(time_scale) and time_scale > 0):
        raise RequestError(f"time scale must be finite and > 0, got {time_scale}")
    local = (np.asarray(times_s, dtype=float) - schedule.start_time_s) / time_scale
    return np.clip(local, 0.0, schedule.duration_s / time_scale)


def action_clip_times(
    times_s: np.ndarray, schedule: ActionSchedule, time_scale: float, clip_start_s: float, clip_end_s: float
) -> np.ndarray:
    """Times in the action's own clip for each output time: its motion from clip_start_s, held at its
    apex during the hold, then on to clip_end_s (held at both ends outside the action).

    The action plays time_scale times slower than captured: clip time advances 1 / time_scale per
    output second, so its apex (clip_start_s + apex_offset_s / time_scale) falls on the arrival time.
    """
    if not (np.isfinite(time_scale) and time_scale > 0):
        raise RequestError(f"time scale must be finite and > 0, got {time_scale}")
    t = np.asarray(times_s, dtype=float)
    apex_s = clip_start_s + schedule.apex_offset_s / time_scale
    before = clip_start_s + (t - schedule.start_time_s) / time_scale
    after = apex_s + (t - schedule.release_time_s) / time_scale
    local = np.where(t < schedule.arrival_time_s, before, np.where(t <= schedule.release_time_s, apex_s, after))
    return np.clip(local, clip_start_s, clip_end_s)


def motion_window(effector: np.ndarray, apex_frame: int, fps: float, threshold: float = 0.03) -> tuple[int, int]:
    """(first, last) frame of an action's motion: where its effector leaves rest and comes back to it.

    effector: (F, 3) the effector's path relative to the body (character frame). Before the
    apex, the motion starts at the last frame slower than `threshold` of the approach's peak
    speed; after it, it ends at the first such frame past the return's peak. An example's idle
    lead-in and lead-out lie outside (the splice enters the action where its hand starts to move).
    """
    speed = np.zeros(len(effector))
    speed[1:] = np.linalg.norm(np.diff(effector, axis=0), axis=-1) * fps
    apex = int(np.clip(apex_frame, 0, len(speed) - 1))
    first, last = 0, len(speed) - 1
    if apex > 1:
        peak_in = int(np.argmax(speed[: apex + 1]))
        slow = np.nonzero(speed[: peak_in + 1] < threshold * max(speed[peak_in], 1e-9))[0]
        first = int(slow[-1]) if len(slow) else 0
    if apex < len(speed) - 2:
        peak_out = apex + int(np.argmax(speed[apex:]))
        slow = np.nonzero(speed[peak_out:] < threshold * max(speed[peak_out], 1e-9))[0]
        last = peak_out + int(slow[0]) if len(slow) else len(speed) - 1
    return first, max(last, apex)


def ease_rotations(base_rot: np.ndarray, action_rot: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-frame slerp (F, K, 4) from the locomotion's rotations to the action's by weight (F,).

    Frames with weight exactly 0 or 1 are copied, not interpolated, so outside the ease windows
    the arm is bit-identical to its source.
    """
    w = np.asarray(weights, dtype=float).reshape(-1, *([1] * (np.ndim(base_rot) - 1)))
    out = quat.slerp(base_rot, action_rot, w)
    out = np.where(w == 0.0, base_rot, out)
    return np.where(w == 1.0, quat.align_hemisphere(action_rot, base_rot), out)


def joint_angular_speed(local_rot: np.ndarray, fps: float) -> np.ndarray:
    """(F-1, J) angular speed of each joint's local rotation between consecutive frames, rad/s."""
    rot = np.asarray(local_rot, dtype=float)
    return quat.angle_between(rot[1:], rot[:-1]) * fps
