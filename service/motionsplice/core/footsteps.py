"""Height-and-velocity footstep detector (paper Sec. 3.3) and the hand swing between footsteps.

A foot is in contact while its ankle or its toe is both near the floor and slow. "Near"
and "slow" are relative to the rig: the floor is the clip's own low height of each joint
(a low percentile, robust to a spike), the tolerances are fractions of the leg length, so
the same defaults work for any character size and any capture's floor offset. Hysteresis
(looser thresholds to leave contact than to enter it) keeps one contact from flickering
into several; very short contacts and gaps are removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionsplice.core.body_partition import BodyPartition
from motionsplice.core.clip import Clip, heading_angles, loop_to
from motionsplice.errors import MotionspliceError

SIDES = ("left", "right")


@dataclass(frozen=True, eq=False)
class FootContacts:
    """Contact intervals per foot as (N, 2) arrays of [first_frame, last_frame] (inclusive).

    Footstrikes (`starts`) are the first frames of contacts that begin inside the clip: a
    contact already under way at frame 0 is not a footstrike. For a closed cycle
    (`detect_cycle_contacts`) the strikes are given explicitly (left_strikes, right_strikes),
    since a contact at frame 0 may be a strike or the tail of one across the seam.
    """

    left: np.ndarray
    right: np.ndarray
    fps: float
    left_strikes: np.ndarray | None = None  # explicit footstrike frames (closed cycles)
    right_strikes: np.ndarray | None = None

    def side(self, side: str) -> np.ndarray:
        return self.left if side == "left" else self.right

    def count(self, side: str | None = None) -> int:
        if side is None:
            return len(self.left) + len(self.right)
        return len(self.side(side))

    def strikes(self, side: str) -> np.ndarray:
        """Footstrike frames of one foot (see the class docstring)."""
        explicit = self.left_strikes if side == "left" else self.right_strikes
        if explicit is not None:
            return np.asarray(explicit, dtype=np.int64)
        first = self.side(side)[:, 0].astype(np.int64)
        return first[first > 0]

    def starts(self) -> tuple[np.ndarray, np.ndarray]:
        """(frames, sides) of every footstrike, in time order; sides 0 = left, 1 = right."""
        left, right = self.strikes("left"), self.strikes("right")
        frames = np.concatenate([left, right])
        sides = np.concatenate([np.zeros(len(left), int), np.ones(len(right), int)])
        order = np.argsort(frames, kind="stable")
        return frames[order], sides[order]

    def mask(self, side: str, num_frames: int) -> np.ndarray:
        """(num_frames,) bool: the foot is in contact."""
        out = np.zeros(num_frames, dtype=bool)
        for a, b in self.side(side):
            out[a : b + 1] = True
        return out

    def to_dict(self) -> dict:
        return {
            "fps": self.fps,
            "left": self.left.tolist(),
            "right": self.right.tolist(),
            "left_strikes": self.strikes("left").tolist(),
            "right_strikes": self.strikes("right").tolist(),
        }


@dataclass(frozen=True)
class ContactThresholds:
    """Detector tolerances, as fractions of the leg length (hip-knee-ankle bone lengths).

    height_on / height_off: above the joint's floor level, to enter / to stay in contact
    speed_on / speed_off:   leg lengths per second, to enter / to stay in contact
    floor_percentile:       the joint's floor level is this percentile of its height while slow
    min_contact_s / min_gap_s: shorter contacts are dropped, shorter gaps closed
    """

    height_on: float = 0.06
    height_off: float = 0.10
    speed_on: float = 0.9
    speed_off: float = 1.2
    floor_percentile: float = 20.0
    min_contact_s: float = 0.06
    min_gap_s: float = 0.12  # a foot in the air this briefly shuffles (a swing takes 0.3 s or more)


def leg_length(clip: Clip, partition: BodyPartition, side: str = "left") -> float:
    """Hip-to-ankle length along the bones (thigh + shin) of the rig."""
    foot = partition.foot(side)
    knee = int(clip.skeleton.parents[foot])
    return float(np.linalg.norm(clip.skeleton.offsets[foot]) + np.linalg.norm(clip.skeleton.offsets[knee]))


def joint_speeds(positions: np.ndarray, fps: float) -> np.ndarray:
    """(F, ...) speed in m/s from (F, ..., 3) positions (central differences)."""
    if positions.shape[0] < 2:
        return np.zeros(positions.shape[:-1])
    return np.linalg.norm(np.gradient(positions, axis=0), axis=-1) * fps


def _hysteresis(enter: np.ndarray, stay: np.ndarray) -> np.ndarray:
    """Contact state: switched on where `enter`, kept while `stay`, off where not `stay`.

    Vectorised: each frame takes the state of the latest frame that decided it (an enter or a
    leave event), found by a running maximum over event indices.
    """
    enter = enter & stay
    event = enter | ~stay
    idx = np.where(event, np.arange(len(enter)), -1)
    last = np.maximum.accumulate(idx)
    return np.where(last >= 0, enter[np.maximum(last, 0)], False)


def true_runs(mask: np.ndarray) -> np.ndarray:
    """(N, 2) inclusive [first, last] runs of True in a 1-D mask."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges.reshape(-1, 2) - np.array([0, 1])


def _clean(intervals: np.ndarray, min_len: int, min_gap: int) -> np.ndarray:
    """Close gaps shorter than min_gap frames, then drop intervals shorter than min_len frames."""
    if len(intervals) == 0:
        return intervals.reshape(0, 2)
    merged = [list(intervals[0])]
    for a, b in intervals[1:]:
        if a - merged[-1][1] - 1 < min_gap:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    out = np.array(merged, dtype=np.int64).reshape(-1, 2)
    return out[(out[:, 1] - out[:, 0] + 1) >= min_len]


def floor_height(height: np.ndarray, slow: np.ndarray, percentile: float) -> float:
    """A joint's floor level: a low percentile of its height while it is slow.

    Slow frames are (mostly) stance, so a brief deep pose (a lunge flexing the ankle low)
    does not pull the floor under the joint's ordinary standing height; with too few slow
    frames, all frames count.
    """
    sample = height[slow] if np.count_nonzero(slow) >= max(3, 0.1 * len(height)) else height
    return float(np.percentile(sample, percentile))


def foot_signals(clip: Clip, partition: BodyPartition, side: str) -> dict[str, np.ndarray]:
    """The detector's inputs for one foot: heights (m) and speeds (m/s) of its ankle and toe."""
    pos = clip.global_positions()
    out = {}
    for name, joint in (("foot", partition.foot(side)), ("toe", partition.toe(side))):
        out[f"{name}_height_m"] = pos[:, joint, 1]
        out[f"{name}_speed_mps"] = joint_speeds(pos[:, joint], clip.fps)
    return out


def detect_foot_contacts(
    clip: Clip,
    partition: BodyPartition,
    thresholds: ContactThresholds | None = None,
) -> FootContacts:
    """Inclusive frame intervals during which each foot is planted.

    A foot is planted while its ankle or its toe is within the height tolerance of that
    joint's floor level and slower than the speed tolerance (with hysteresis).
    """
    th = thresholds or ContactThresholds()
    if clip.num_frames < 3:
        raise MotionspliceError(f"footstep detection needs at least 3 frames, got {clip.num_frames}")
    for side in SIDES:
        if partition.foot(side) < 0 or partition.toe(side) < 0:
            raise MotionspliceError(f"partition has no {side} foot/toe joint")
    pos = clip.global_positions()
    result = {}
    min_len = max(1, round(th.min_contact_s * clip.fps))
    min_gap = max(1, round(th.min_gap_s * clip.fps))
    for side in SIDES:
        legs = leg_length(clip, partition, side)
        enter = np.zeros(clip.num_frames, dtype=bool)
        stay = np.zeros(clip.num_frames, dtype=bool)
        for joint in (partition.foot(side), partition.toe(side)):
            height = pos[:, joint, 1]
            speed = joint_speeds(pos[:, joint], clip.fps)
            rise = height - floor_height(height, speed < th.speed_on * legs, th.floor_percentile)
            enter |= (rise < th.height_on * legs) & (speed < th.speed_on * legs)
            stay |= (rise < th.height_off * legs) & (speed < th.speed_off * legs)
        result[side] = _clean(true_runs(_hysteresis(enter, stay)), min_len, min_gap)
    return FootContacts(result["left"], result["right"], clip.fps)


def detect_cycle_contacts(
    cycle: Clip,
    partition: BodyPartition,
    thresholds: ContactThresholds | None = None,
) -> FootContacts:
    """Contacts of a closed, loopable cycle, seen as the loop it is.

    Detecting on the cycle alone would cut (or lose) the contacts that span its seam, and the
    hysteresis would start blind; instead detect on three repetitions and keep the middle one.
    A contact over the seam shows as [a, last] and [0, b]; the last frame is the next
    repetition's first, so a strike there is also listed (strikes run over [0, last]).
    """
    period = cycle.num_frames - 1
    looped = loop_to(cycle, 3 * period / cycle.fps, partition)
    found = detect_foot_contacts(looped, partition, thresholds)
    lo, hi = period, 2 * period
    out, strikes = {}, {}
    for side in SIDES:
        iv = found.side(side)
        iv = iv[(iv[:, 1] >= lo) & (iv[:, 0] <= hi)]
        strikes[side] = (iv[(iv[:, 0] >= lo) & (iv[:, 0] <= hi), 0] - lo).astype(np.int64)
        iv = np.clip(iv, lo, hi) - lo
        # a one-frame stub at either end is the neighbouring repetition's contact touching the seam
        stub = (iv[:, 0] == iv[:, 1]) & ((iv[:, 0] == 0) | (iv[:, 0] == period))
        out[side] = iv[~stub].astype(np.int64).reshape(-1, 2)
    return FootContacts(out["left"], out["right"], cycle.fps, strikes["left"], strikes["right"])


# -- hand swing between footsteps (inputs of the time alignment, Sec. 3.3) ---------------------


@dataclass(frozen=True, eq=False)
class HandSwing:
    """The hand's motion relative to the root between consecutive footstrikes (either foot).

    start_frame, end_frame: (N,) footstrike frames t(i-1), t(i)
    start_s, end_s:         (N,) the same in seconds
    duration_s:             (N,) t_hand = t(i) - t(i-1)
    path_m:                 (N,) d_hand, path length of the hand in the root's moving frame
    speed_mps:              (N,) v_hand = d_hand / t_hand
    """

    hand: str
    start_frame: np.ndarray
    end_frame: np.ndarray
    start_s: np.ndarray
    end_s: np.ndarray
    duration_s: np.ndarray
    path_m: np.ndarray
    speed_mps: np.ndarray

    def mean_speed_mps(self) -> float:
        """Total path over total time (0.0 without steps)."""
        total = float(self.duration_s.sum())
        return float(self.path_m.sum()) / total if total > 0 else 0.0


def hand_relative_to_root(clip: Clip, partition: BodyPartition, hand: str) -> np.ndarray:
    """(F, 3) hand position in the root's moving frame: root subtracted, heading yaw removed."""
    if hand not in SIDES:
        raise MotionspliceError(f"hand must be 'left' or 'right', got {hand!r}")
    pos = clip.global_positions()
    angles = heading_angles(clip, partition)
    rel = pos[:, partition.hand(hand)] - clip.root_pos
    c, s = np.cos(-angles), np.sin(-angles)
    # rotate about +Y by -heading: x' = c x + s z, z' = -s x + c z
    return np.stack([c * rel[:, 0] + s * rel[:, 2], rel[:, 1], -s * rel[:, 0] + c * rel[:, 2]], axis=-1)


def path_length(points: np.ndarray, first: int = 0, last: int | None = None) -> float:
    """Length of the polyline points[first..last] (inclusive)."""
    seg = points[first : (None if last is None else last + 1)]
    return float(np.linalg.norm(np.diff(seg, axis=0), axis=-1).sum()) if len(seg) > 1 else 0.0


def hand_path_between_contacts(clip: Clip, partition: BodyPartition, hand: str, contacts: FootContacts) -> HandSwing:
    """d_hand, t_hand and v_hand for each pair of consecutive footstrikes (contact starts).

    The paper measures the hand's displacement between footsteps t(i-1), t(i) relative to the
    root (the arm swing); the path length is used, so a swing out and back counts fully.
    """
    rel = hand_relative_to_root(clip, partition, hand)
    strikes, _ = contacts.starts()
    strikes = strikes[(strikes >= 0) & (strikes < clip.num_frames)]
    a, b = strikes[:-1], strikes[1:]
    keep = b > a
    a, b = a[keep], b[keep]
    step = np.linalg.norm(np.diff(rel, axis=0), axis=-1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    path = cum[b] - cum[a]
    dur = (b - a) / clip.fps
    return HandSwing(
        hand=hand,
        start_frame=a,
        end_frame=b,
        start_s=a / clip.fps,
        end_s=b / clip.fps,
        duration_s=dur,
        path_m=path,
        speed_mps=np.divide(path, dur, out=np.zeros_like(path), where=dur > 0),
    )
