"""Contact: which point of the hand touches the target, and holding it there (DESIGN.md Sec. 9b).

- The effector is a point fixed in one joint's frame: the palm (default), the wrist, or the
  index fingertip. `effector_for` finds it on any rig from the body partition: the palm lies
  halfway from the wrist joint to the knuckles (the first finger joint away from the wrist),
  the fingertip is the index chain's end site. Clients compute the same point from the frames:
  ``position(joint) + rotate(world_rotation(joint), offset_m)``.
- `track_target`: while the character walks past, the arm keeps the effector on the target by a
  bounded two-bone IK (`core.kinematics.two_bone_ik`, shoulder and elbow only) frame by frame.
  The effector's goal eases from its own path onto the target and off it again with no step in
  velocity or acceleration, so the hand slows into the target, holds, and speeds away; every
  correction is bounded (it finishes what blending started, it does not invent a pose): where
  the bound would cut it, the hold is shortened about the contact, and where even a stop at
  the contact would, the stop is made shallower as a whole, not cut frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition
from motionsplice.core.clip import Clip
from motionsplice.core.kinematics import two_bone_ik
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.database import EFFECTOR_KINDS
from motionsplice.errors import RequestError

EFFECTORS = EFFECTOR_KINDS
DEFAULT_EFFECTOR = "palm"


@dataclass(frozen=True, eq=False)
class Effector:
    """A point fixed in one joint's frame: world = position(joint) + rotate(rotation(joint), offset_m)."""

    kind: str
    joint: int
    joint_name: str
    offset_m: np.ndarray  # (3,), in the joint's frame

    def positions(self, positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(F, 3) effector points from world joint positions (F, J, 3) and rotations (F, J, 4)."""
        return positions[:, self.joint] + quat.rotate(rotations[:, self.joint], self.offset_m)

    def of_clip(self, clip: Clip) -> np.ndarray:
        """(F, 3) the effector's world path (FK along its joint's chain only)."""
        pos, rot = clip.joint_transforms([self.joint])
        return pos[:, 0] + quat.rotate(rot[:, 0], self.offset_m)

    def scaled(self, factor: float) -> Effector:
        return Effector(self.kind, self.joint, self.joint_name, self.offset_m * factor)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "joint": self.joint_name, "offset_m": [float(v) for v in self.offset_m]}


def _finger_chain(skeleton: Skeleton, wrist: int) -> list[int]:
    """The wrist's longest chain of descendants (the index finger on CMU-like rigs), wrist excluded."""
    best: list[int] = []
    best_length = -1.0
    for child in skeleton.children(wrist):
        chain = [child]
        while True:
            kids = skeleton.children(chain[-1])
            if not kids:
                break
            chain.append(kids[0])
        length = sum(float(np.linalg.norm(skeleton.offsets[j])) for j in chain) + float(
            np.linalg.norm(skeleton.end_sites.get(chain[-1], np.zeros(3)))
        )
        if length > best_length:
            best, best_length = chain, length
    return best


def effector_for(skeleton: Skeleton, partition: BodyPartition, hand: str, kind: str = DEFAULT_EFFECTOR) -> Effector:
    """The effector of `kind` (EFFECTORS) for one hand of a rig."""
    if kind not in EFFECTORS:
        raise RequestError(f"unknown effector {kind!r}; choose one of {EFFECTORS}")
    wrist = partition.hand(hand)
    fingers = _finger_chain(skeleton, wrist)
    if kind == "wrist" or not fingers:  # a rig without fingers: the wrist is all there is
        return Effector("wrist", wrist, skeleton.names[wrist], np.zeros(3))
    if kind == "fingertip":
        tip = fingers[-1]
        return Effector(kind, tip, skeleton.names[tip], skeleton.end_sites.get(tip, np.zeros(3)).copy())
    # palm: halfway to the knuckles, in the wrist's frame at rest (rest rotations are the identity)
    knuckle = np.zeros(3)
    for joint in fingers:
        knuckle = knuckle + skeleton.offsets[joint]
        if np.linalg.norm(knuckle) > 1e-6:
            break
    return Effector(kind, wrist, skeleton.names[wrist], 0.5 * knuckle)


@dataclass(frozen=True)
class Tracking:
    """What track_target did: the largest corrections and the effector error after them."""

    frames: tuple[int, int]  # [first, last] frame the hand is held on the target (the hold, or shortened)
    max_shoulder_deg: float
    max_elbow_deg: float
    limited: bool  # the bound shortened the hold, made the dwell shallower or cut a correction short
    max_error_m: float  # largest effector-target distance through the hold, after
    before_m: float  # the same before the correction: what blending alone left
    contact_before_m: float  # the effector-target distance at the hold's middle (the contact), before
    dwell: float = 1.0  # share of the dwell (the stop at the target) done: 1 = the hand stops there

    def to_dict(self) -> dict:
        return {
            "frames": [int(self.frames[0]), int(self.frames[1])],
            "max_shoulder_deg": float(self.max_shoulder_deg),
            "max_elbow_deg": float(self.max_elbow_deg),
            "max_deg": float(max(self.max_shoulder_deg, self.max_elbow_deg)),
            "limited": bool(self.limited),
            "max_error_m": float(self.max_error_m),
            "before_m": float(self.before_m),
            "contact_before_m": float(self.contact_before_m),
            "dwell": float(self.dwell),
        }


DWELL_STEPS = 3  # false-position steps searching the deepest dwell within the bound
DWELL_AIM = 0.95  # ...each aimed at this share of the way from no dwell's turn to the bound


def _shallower_dwell(largest_turn, dwell: float, dwell_turn: float, limit: float) -> float:
    """The deepest dwell in [0, dwell] whose largest turn (`largest_turn(d)`; `dwell_turn` at
    `dwell`, above the limit) stays within the limit, to within DWELL_AIM: false position from no
    dwell (what blending left alone), aimed a little inside the limit so that its steps land
    inside and move up (aimed at the limit itself they land just outside it, again and again),
    keeping the deepest dwell found inside; 0 when even no dwell needs more (the bound then cuts
    that correction frame by frame)."""
    low, low_turn = 0.0, largest_turn(0.0)
    if low_turn > limit:
        return 0.0
    high, high_turn = dwell, dwell_turn
    aim = low_turn + DWELL_AIM * (limit - low_turn)
    for _ in range(DWELL_STEPS):
        trial = low + (high - low) * (aim - low_turn) / (high_turn - low_turn)
        turn = largest_turn(trial)
        if turn <= limit:
            low, low_turn = trial, turn
        else:
            high, high_turn = trial, turn
        aim = max(aim, low_turn + DWELL_AIM * (limit - low_turn))
    return low


def _largest_turn(d_shoulder: np.ndarray, d_elbow: np.ndarray) -> float:
    """The largest joint turn (rad) of a correction's shoulder and elbow deltas."""
    return float(
        max(quat.angle_between(d_shoulder, quat.IDENTITY).max(), quat.angle_between(d_elbow, quat.IDENTITY).max())
    )


def _limit(q: np.ndarray, max_rad: float) -> tuple[np.ndarray, np.ndarray]:
    rv = quat.to_rotvec(q)  # the w >= 0 sign: to_rotvec's own
    angle = np.linalg.norm(rv, axis=-1)
    scale = np.where(angle > max_rad, max_rad / np.maximum(angle, 1e-12), 1.0)
    return quat.from_rotvec(rv * scale[..., None]), angle > max_rad


def track_target(
    clip: Clip,
    partition: BodyPartition,
    hand: str,
    effector: Effector,
    target: np.ndarray,
    hold: tuple[int, int],
    ramp_frames: int,
    max_angle_deg: float,
    max_dwell: float = 1.0,
) -> tuple[Clip, Tracking]:
    """The arm's upper arm and forearm turned so the effector stays on `target` (world) through the hold.

    hold: [first, last] frames the effector holds at the target. For ramp_frames before and
    after, its goal eases (`smoother_ramp`) from its own path onto the target and back off it:
    goal = path + ease * (target - path). Holding a world point while the body moves on is a
    change of velocity by the gait's speed: pinned at once (and let go at once) it is a snap;
    eased, the hand slows into the target and speeds away with no step in velocity or
    acceleration. Every frame of the hold and its ramps is solved by two-bone IK of at most
    max_angle_deg per joint. The goal's offset is what blending left at the contact (always
    corrected) plus the path's travel since the contact (the dwell). Where the turns would pass
    the bound, the hold is shortened about the contact as far as needed (`Tracking.frames`: the
    frames held), and where even the contact frame alone would, the dwell is made shallower as
    a whole (`Tracking.dwell`: the hand slows less), rather than cut frame by frame, which
    kinks the hand's path. max_dwell 0 corrects only what blending left (the hand passes
    through the target).
    """
    frames = clip.num_frames
    first, last = max(int(hold[0]), 0), min(int(hold[1]), frames - 1)
    if last < first:
        return clip, Tracking((0, 0), 0.0, 0.0, False, 0.0, 0.0, 0.0, dwell=0.0)
    sk = clip.skeleton
    end_j = partition.hand(hand)
    # the elbow and shoulder as the partition found them: roll bones may sit between them
    fore_j = partition.elbow(hand) if partition.elbow(hand) >= 0 else int(sk.parents[end_j])
    upper_j = partition.shoulder(hand) if partition.shoulder(hand) >= 0 else int(sk.parents[fore_j])
    parent_j = int(sk.parents[upper_j])
    fore_parent_j = int(sk.parents[fore_j])  # upper_j, or a roll bone below it
    lo, hi = max(first - ramp_frames, 0), min(last + ramp_frames, frames - 1)
    window = clip.slice(lo, hi + 1)
    base = window.local_rot
    # FK of the joints read here only (their chains: a quarter of the rig), slots as in `joints`
    joints = [parent_j, upper_j, fore_j, effector.joint, fore_parent_j]

    def arm(c: Clip) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pos, rot = c.joint_transforms(joints)
        end = pos[:, 3] + quat.rotate(rot[:, 3], effector.offset_m)
        return pos[:, 1], pos[:, 2], end, rot[:, 0], rot[:, 4]

    shoulder_at, elbow_at, path, g_parent, g_fore_parent = arm(window)
    target = np.asarray(target, dtype=float)
    frame = np.arange(lo, hi + 1)
    limit = np.radians(max_angle_deg)
    residual = np.linalg.norm(path[first - lo : last - lo + 1] - target, axis=-1)
    # the contact is the middle of the hold asked for, inside the clip or not (a hold cut off at
    # the clip's end is shortened about the contact, not about the middle of what is left)
    contact = int(np.clip(int(hold[0]) + (int(hold[1]) - int(hold[0]) + 1) // 2, first, last))
    # target - path = what blending left at the contact + how far the path has moved since:
    # the first is always corrected; the second (the dwell) is what the bound may cut down
    left_at_contact = target - path[contact - lo]
    travel = path[contact - lo] - path

    def held(keep: int) -> tuple[int, int]:
        """The hold shortened to `keep` frames either side of the contact (and within the hold)."""
        return max(first, contact - keep), min(last, contact + keep)

    def ease(keep: int) -> np.ndarray:
        """1 through held(keep), easing to 0 over the ramps either side."""
        a, b = held(keep)
        return smoother_ramp(
            np.minimum(frame - (a - ramp_frames - 1), (b + ramp_frames + 1) - frame) / (ramp_frames + 1)
        )

    def corrected(d_shoulder: np.ndarray, d_elbow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # world deltas about the shoulder, then about the elbow after the shoulder's turn:
        # G_upper' = D_s G_upper, G_fore' = D_e D_s G_fore; back to parent-space local rotations
        upper = quat.mul(quat.conj(g_parent), quat.mul(d_shoulder, quat.mul(g_parent, base[:, upper_j])))
        g_above_new = quat.mul(d_shoulder, g_fore_parent)
        fore = quat.mul(quat.conj(g_above_new), quat.mul(d_elbow, quat.mul(g_above_new, base[:, fore_j])))
        return upper, fore

    def solve(weight: np.ndarray, dwell: float, bounded: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World deltas of the shoulder and the elbow that bring the effector onto its goal, and
        the frames the bound cut: one analytic two-bone step, exact as the effector is rigid
        with the forearm (shoulder and elbow are all that turn)."""
        goal = path + weight[:, None] * (left_at_contact + dwell * travel)
        step_s, step_e = two_bone_ik(shoulder_at, elbow_at, path, goal)
        # the IK's convention (forearm' = s e forearm) in corrected()'s: D_s = s, D_e = s e s^-1
        d_s, d_e = step_s, quat.mul(step_s, quat.mul(step_e, quat.conj(step_s)))
        if not bounded:
            return d_s, d_e, np.zeros(len(frame), dtype=bool)
        d_s, cut_s = _limit(d_s, limit)
        d_e, cut_e = _limit(d_e, limit)
        return d_s, d_e, cut_s | cut_e

    def turn_at(weight: np.ndarray, dwell: float) -> float:
        return _largest_turn(*solve(weight, dwell, bounded=False)[:2])

    max_dwell = dwell = float(np.clip(max_dwell, 0.0, 1.0))
    keep = whole = max(contact - first, last - contact)  # the whole hold
    d_s, d_e, cut = solve(ease(keep), dwell, bounded=False)
    turn = _largest_turn(d_s, d_e)
    if turn > limit:
        # the hold shortened about the contact (bisection on the frames kept either side)...
        contact_turn = turn_at(ease(0), dwell) if whole > 0 else turn
        if contact_turn <= limit:
            keep, too_many = 0, whole
            while too_many - keep > 1:
                middle = (keep + too_many) // 2
                keep, too_many = (middle, too_many) if turn_at(ease(middle), dwell) <= limit else (keep, middle)
        else:  # ...and where the contact frame alone does not fit either, the dwell made shallower
            keep = 0
            if dwell > 0:
                dwell = _shallower_dwell(lambda d: turn_at(ease(0), d), dwell, contact_turn, limit)
        d_s, d_e, cut = solve(ease(keep), dwell, bounded=True)
    out_rot = clip.local_rot.copy()
    out_rot[lo : hi + 1, upper_j], out_rot[lo : hi + 1, fore_j] = corrected(d_s, d_e)
    out = clip.with_(local_rot=out_rot)
    error = np.linalg.norm(arm(out.slice(first, last + 1))[2] - target, axis=-1)
    return out, Tracking(
        held(keep),
        float(np.degrees(quat.angle_between(d_s, quat.IDENTITY).max())),
        float(np.degrees(quat.angle_between(d_e, quat.IDENTITY).max())),
        bool(keep < whole or dwell < max_dwell or np.any(cut)),
        float(error.max()),
        float(residual.max()),
        float(residual[contact - first]),
        dwell,
    )


def smoother_ramp(x: np.ndarray) -> np.ndarray:
    """6x^5 - 15x^4 + 10x^3 on [0, 1]: flat to the second derivative at both ends (no step in acceleration)."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)
