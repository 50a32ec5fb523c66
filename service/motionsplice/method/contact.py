"""Contact: which point of the hand touches the target, and holding it there (DESIGN.md Sec. 9b).

- The effector is a point fixed in one joint's frame: the palm (default), the wrist, or the
  index fingertip. `effector_for` finds it on any rig from the body partition: the palm lies
  halfway from the wrist joint to the knuckles (the first finger joint away from the wrist),
  the fingertip is the index chain's end site. Clients compute the same point from the frames:
  ``position(joint) + rotate(world_rotation(joint), offset_m)``.
- `track_target`: while the character walks past, the arm keeps the effector on the target by a
  bounded two-bone IK (`core.kinematics.two_bone_ik`, shoulder and elbow only) frame by frame,
  eased in and out, so the hand holds at the target and then lets go smoothly; every
  correction is bounded (it finishes what blending started, it does not invent a pose).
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

    frames: tuple[int, int]  # [first, last] frame of the hold
    max_shoulder_deg: float
    max_elbow_deg: float
    limited: bool  # the bound cut some correction short
    max_error_m: float  # largest effector-target distance through the hold, after
    before_m: float  # the same before the correction: what blending alone left
    contact_before_m: float  # the effector-target distance at the hold's middle (the contact), before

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
        }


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
    passes: int = 2,
) -> tuple[Clip, Tracking]:
    """The arm's upper arm and forearm turned so the effector stays on `target` (world) through the hold.

    hold: [first, last] frames the effector holds at the target, each solved by bounded two-bone
    IK (at most max_angle_deg per joint); for ramp_frames before and after, the first and last
    frame's correction (as a local rotation of each joint) eases in and out (smoothstep), so the
    arm arrives and leaves on its own path and only the residual is corrected. `passes` re-solves
    on the corrected pose (the effector hangs off the wrist: one analytic step is not exact).
    """
    frames = clip.num_frames
    first, last = max(int(hold[0]), 0), min(int(hold[1]), frames - 1)
    if last < first:
        return clip, Tracking((0, 0), 0.0, 0.0, False, 0.0, 0.0, 0.0)
    sk = clip.skeleton
    end_j = partition.hand(hand)
    # the elbow and shoulder as the partition found them: roll bones may sit between them
    fore_j = partition.elbow(hand) if partition.elbow(hand) >= 0 else int(sk.parents[end_j])
    upper_j = partition.shoulder(hand) if partition.shoulder(hand) >= 0 else int(sk.parents[fore_j])
    parent_j = int(sk.parents[upper_j])
    fore_parent_j = int(sk.parents[fore_j])  # upper_j, or a roll bone below it
    window = clip.slice(first, last + 1)
    base = window.local_rot
    # FK of the joints read here only (their chains: a quarter of the rig), slots as in `joints`
    joints = [parent_j, upper_j, fore_j, effector.joint, fore_parent_j]

    def arm(c: Clip) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pos, rot = c.joint_transforms(joints)
        end = pos[:, 3] + quat.rotate(rot[:, 3], effector.offset_m)
        return pos[:, 1], pos[:, 2], end, rot[:, 0], rot[:, 4]

    _, _, base_end, g_parent, g_fore_parent = arm(window)
    goal = np.broadcast_to(np.asarray(target, dtype=float), (last - first + 1, 3))
    limit = np.radians(max_angle_deg)
    residual = np.linalg.norm(base_end - goal, axis=-1)

    def corrected(d_shoulder: np.ndarray, d_elbow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # world deltas about the shoulder, then about the elbow after the shoulder's turn:
        # G_upper' = D_s G_upper, G_fore' = D_e D_s G_fore; back to parent-space local rotations
        upper = quat.mul(quat.conj(g_parent), quat.mul(d_shoulder, quat.mul(g_parent, base[:, upper_j])))
        g_above_new = quat.mul(d_shoulder, g_fore_parent)
        fore = quat.mul(quat.conj(g_above_new), quat.mul(d_elbow, quat.mul(g_above_new, base[:, fore_j])))
        return upper, fore

    d_s = np.broadcast_to(quat.IDENTITY, (last - first + 1, 4)).copy()
    d_e = d_s.copy()
    cut = np.zeros(len(d_s), dtype=bool)
    local = base.copy()
    for _ in range(passes):
        local[:, upper_j], local[:, fore_j] = corrected(d_s, d_e)
        upper_pos, fore_pos, end, _, _ = arm(window.with_(local_rot=local))
        step_s, step_e = two_bone_ik(upper_pos, fore_pos, end, goal)
        # the IK's convention (forearm' = s e forearm) in corrected()'s: D_s' = s D_s, D_e' = s e D_e s^-1
        d_e = quat.mul(step_s, quat.mul(step_e, quat.mul(d_e, quat.conj(step_s))))
        d_s = quat.mul(step_s, d_s)
        d_s, cut_s = _limit(d_s, limit)
        d_e, cut_e = _limit(d_e, limit)
        cut = cut_s | cut_e
    upper, fore = corrected(d_s, d_e)
    out_rot = clip.local_rot.copy()
    out_rot[first : last + 1, upper_j] = upper
    out_rot[first : last + 1, fore_j] = fore
    # the edges' corrections as local rotations (new = C * old), faded over the ramps
    for edge, side in ((0, -1), (len(d_s) - 1, 1)):
        frame = first + edge
        ramp = np.arange(1, ramp_frames + 1)
        where = frame + side * ramp
        keep = (where >= 0) & (where < frames)
        where, ramp = where[keep], ramp[keep]
        if not len(where):
            continue
        fade = 1.0 - smooth_ramp(ramp / (ramp_frames + 1))
        for joint, new in ((upper_j, upper[edge]), (fore_j, fore[edge])):
            correction = quat.mul(new, quat.conj(clip.local_rot[frame, joint]))
            partial = quat.slerp(np.broadcast_to(quat.IDENTITY, (len(where), 4)), correction, fade)
            out_rot[where, joint] = quat.mul(partial, clip.local_rot[where, joint])
    out = clip.with_(local_rot=out_rot)
    error = np.linalg.norm(arm(out.slice(first, last + 1))[2] - goal, axis=-1)
    return out, Tracking(
        (first, last),
        float(np.degrees(quat.angle_between(d_s, quat.IDENTITY).max())),
        float(np.degrees(quat.angle_between(d_e, quat.IDENTITY).max())),
        bool(np.any(cut)),
        float(error.max()),
        float(residual.max()),
        float(residual[len(residual) // 2]),
    )


def smooth_ramp(x: np.ndarray) -> np.ndarray:
    """3x^2 - 2x^3 on [0, 1]."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)
