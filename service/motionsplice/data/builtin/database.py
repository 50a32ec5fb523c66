"""The built-in motion database, generated procedurally by this module (no capture involved).

`build_builtin_database()` returns a deterministic `MotionDatabase` (fixed seeds, no clock,
nothing cached on disk) for a 1.75 m, 31-joint rig with the CMU MotionBuilder joint names:

- locomotion `idle`, `walk` (1.3 m/s), `run` (3.0 m/s): one closed cycle each at 60 fps, in
  the convention of `clip.loop_to`: the last frame is the next repetition's first (frame 0
  moved by the cycle's displacement `speed_mps * (num_frames - 1) / fps` along +Z). Feet are
  planted on footprints: flat, then rolling over the ball of the foot (the ToeBase joint stays
  fixed for the whole contact; the heel rises as far as the leg needs). The pelvis travels with
  bob, sway, yaw and list; the legs are solved by analytic two-bone IK; the thorax counter-
  rotates; the arms swing opposite to the legs. Contacts are the generator's own stance
  phases (ground truth), with explicit footstrikes like `footsteps.detect_cycle_contacts`.
- per hand: `reach` (87 examples: front, side, above and below the shoulder, favouring
  lateral and forward-lateral targets; two shells at ~0.40 and ~0.64 m from the shoulder, and
  elbow-bent and in-between reaches that fill their goal hull, see `REACH_FILL`), `punch` (5),
  `knock` (4), `drink` (3). The hand position is the wrist (the `LeftHand` / `RightHand`
  joint). Each example stands still at the origin facing +Z, starts and ends in the neutral
  pose, moves the hand with minimum-jerk timing, holds at the apex and returns. `apex_frame`
  is the first frame of the hold (for knocks the first contact with the door; for punches
  full extension).
  `action_targets(hand, action)` gives the wrist targets the apexes reach.
- `two_handed`: 64 samples (left arm only, right arm only, both) with a ground-truth trunk:
  each clip goes from the neutral pose to its targets (minimum jerk) and holds there; the
  three clips of a sample share their targets, and a hand not acting hangs neutral.

The trunk model (a hypothesis, not capture). A trunk moves to make the acting hands' targets
comfortably reachable: per pose, the trunk rotation r (a rotation vector in the pelvis frame,
spread over LowerBack/Spine/Spine1 in fixed shares 0.4/0.35/0.25) minimises

    sum over hands  a_h * excess_h(r)^2  +  sum_k stiffness_k * r_k^2,
    excess_h(r) = softplus(|target_h - shoulder_h(r)| - comfortable reach)

where a_h in [0, 1] is how far hand h has progressed into its action (0 in the neutral pose,
1 at the apex) and the comfortable reach is 86% of the straight arm; it is solved per pose by
a few vectorised Newton steps (`_procedural.solve_trunk`). Each arm is then solved by analytic
IK to its target (elbow 0-150 degrees; swivel from a down-and-back hint that turns outward for
raised hands; the clavicle follows the target a little). Neck1 and Head each take back a
quarter of the trunk rotation, so the gaze stays roughly level (a head turning toward the
target was tried: it became the largest error of the layered trunk model, 1.6 vs 0.17 degrees
held out, for a second hypothesis the brief does not ask for, so it is left out). Apex
targets are first moved along their direction until the arm reaches them with the trunk the
model gives (`_make_reachable`; for two-handed samples, in all three configurations).

Every trunk in this database (reaches, punches, knocks, drinks, two-handed samples, one hand
or two) comes from this one model, so the layered trunk interpolation (DESIGN.md Sec. 6) is
tested against a nonlinear ground truth rather than a restatement of itself. Real people
also shift their weight and bend their knees to reach low, which this model ignores.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition, partition_skeleton
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.builtin.procedural import (
    TRUNK_JOINTS,
    axis_angle,
    build_skeleton,
    chain_world,
    frame_rotation,
    hermite,
    min_jerk,
    normalized,
    smooth_positive,
    solve_trunk,
    trunk_local_rotations,
    two_bone_ik,
)
from motionsplice.data.database import Action, ActionExample, Locomotion, MotionDatabase, TwoHandedSample
from motionsplice.errors import RequestError

FPS = 60.0
HANDS = ("left", "right")
SIDE = {"left": 1.0, "right": -1.0}  # +X is the character's left

ELBOW_MAX_FLEX_RAD = np.deg2rad(150.0)
KNEE_MAX_FLEX_RAD = np.deg2rad(150.0)
COMFORT_FRACTION = 0.86  # comfortable reach: this share of the straight arm's length
REACH_FRACTION = 0.97  # reach apexes keep the elbow a little bent
PUNCH_FRACTION = 0.995  # punches end at (almost) full extension
TRUNK_STIFFNESS = np.array([0.08, 0.06, 0.12])  # flexion, twist, lateral bend (m^2 / rad^2)
TWO_HANDED_SAMPLES = 64

# Neutral hanging arm: wrist relative to the shoulder joint, chest frame (left side; mirror X).
NEUTRAL_WRIST_FROM_SHOULDER = np.array([0.07, -0.54, 0.07])
# Elbow swivel hint in the chest frame (left side): the elbow points down and back ...
ELBOW_HINT = np.array([0.2, -0.75, -0.6])
# ... and turns out and forward as the hand rises above the shoulder.
ELBOW_HINT_RAISED = np.array([0.9, 0.0, 0.5])
STANDING_TOE_OUT_RAD = np.deg2rad(7.0)
STANDING_HALF_WIDTH_M = 0.1


# -- the rig and its fixed facts --------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Rig:
    skeleton: Skeleton
    idx: dict
    thigh: float
    shank: float
    upper_arm: float
    forearm: float
    stand_root: np.ndarray  # (3,) root position of the standing pose
    ankle_height: float
    toe_from_ankle: np.ndarray  # (3,) ball of the foot relative to the ankle, foot frame
    chest_rest: np.ndarray  # (3,) Spine1 in the standing pose (r = 0)


def _make_rig() -> _Rig:
    sk = build_skeleton(1.75)
    idx = {n: i for i, n in enumerate(sk.names)}
    rest = sk.rest_positions()
    lowest = min(rest[:, 1].min(), min(p[1] for p in sk.rest_end_positions().values()))
    root_h = -lowest  # rest root height with the toes on the ground
    stand_root = np.array([0.0, root_h - 0.006, 0.0])  # knees a little soft
    return _Rig(
        skeleton=sk,
        idx=idx,
        thigh=float(np.linalg.norm(sk.offsets[idx["LeftLeg"]])),
        shank=float(np.linalg.norm(sk.offsets[idx["LeftFoot"]])),
        upper_arm=float(np.linalg.norm(sk.offsets[idx["LeftForeArm"]])),
        forearm=float(np.linalg.norm(sk.offsets[idx["LeftHand"]])),
        stand_root=stand_root,
        ankle_height=float(root_h + rest[idx["LeftFoot"], 1]),
        toe_from_ankle=sk.offsets[idx["LeftToeBase"]].copy(),
        chest_rest=stand_root + rest[idx["Spine1"]],
    )


@lru_cache(maxsize=1)
def _rig() -> _Rig:
    return _make_rig()


def _j(rig: _Rig, name: str) -> int:
    return rig.idx[name]


def _side_name(hand: str, left_name: str) -> str:
    if hand == "left":
        return left_name
    return left_name.replace("Left", "Right").replace("LThumb", "RThumb").replace("LHip", "RHip")


def _mirror_x(hand: str, v) -> np.ndarray:
    return np.asarray(v, dtype=float) * np.array([SIDE[hand], 1.0, 1.0])


def _partition(rig: _Rig) -> BodyPartition:
    return partition_skeleton(rig.skeleton)


def _arm_length(rig: _Rig) -> float:
    return rig.upper_arm + rig.forearm


def _shoulder_joints(rig: _Rig) -> list[int]:
    return [_j(rig, _side_name(h, "LeftArm")) for h in HANDS]


def _rest_shoulder_chest(rig: _Rig, hand: str) -> np.ndarray:
    """The shoulder (upper-arm) joint in the chest (Spine1) frame, clavicle at rest."""
    sk = rig.skeleton
    return sk.offsets[_j(rig, _side_name(hand, "LeftShoulder"))] + sk.offsets[_j(rig, _side_name(hand, "LeftArm"))]


def _neutral_wrist_chest(rig: _Rig, hand: str) -> np.ndarray:
    """Neutral (hanging) wrist position in the chest frame."""
    return _rest_shoulder_chest(rig, hand) + _mirror_x(hand, NEUTRAL_WRIST_FROM_SHOULDER)


def _neutral_wrist_world(rig: _Rig, hand: str) -> np.ndarray:
    return rig.chest_rest + _neutral_wrist_chest(rig, hand)


# -- pose builders (all vectorised over poses P) ----------------------------------------------


def _set_legs(rig: _Rig, local_rot, root_pos, root_rot, ankles, foot_rot, toe_angle) -> np.ndarray:
    """Two-bone IK of both legs to ankle targets (P, 2, 3) with foot world rotations (P, 2, 4).

    Writes the leg joints into local_rot (P, J, 4); returns the ankle positions reached.
    """
    sk = rig.skeleton
    reached = np.empty_like(ankles)
    for k, hand in enumerate(HANDS):
        hip_j = _j(rig, _side_name(hand, "LHipJoint"))
        thigh_j, knee_j = _j(rig, _side_name(hand, "LeftUpLeg")), _j(rig, _side_name(hand, "LeftLeg"))
        foot_j, toe_j = _j(rig, _side_name(hand, "LeftFoot")), _j(rig, _side_name(hand, "LeftToeBase"))
        local_rot[:, hip_j] = quat.IDENTITY
        hip_pos = root_pos + quat.rotate(root_rot, sk.offsets[hip_j] + sk.offsets[thigh_j])
        knee_dir = quat.rotate(foot_rot[:, k], np.array([0.0, 0.0, 1.0]))  # knee points where the foot points
        u, f, flex, reached[:, k] = two_bone_ik(
            hip_pos, ankles[:, k], rig.thigh, rig.shank, knee_dir, KNEE_MAX_FLEX_RAD
        )
        thigh_world = frame_rotation([0.0, -1.0, 0.0], [0.0, 0.0, -1.0], u, f)
        local_rot[:, thigh_j] = quat.mul(quat.conj(root_rot), thigh_world)
        knee_local = axis_angle([1.0, 0.0, 0.0], flex)
        local_rot[:, knee_j] = knee_local
        shank_world = quat.mul(thigh_world, knee_local)
        local_rot[:, foot_j] = quat.mul(quat.conj(shank_world), foot_rot[:, k])
        local_rot[:, toe_j] = axis_angle([1.0, 0.0, 0.0], toe_angle[:, k])
    return reached


def _clavicle_local(hand: str, wrist_from_shoulder_chest: np.ndarray) -> np.ndarray:
    """Clavicle elevation and protraction that follow where the hand goes (chest frame)."""
    side = SIDE[hand]
    d = normalized(wrist_from_shoulder_chest)
    elevation = np.deg2rad(20.0) * smooth_positive(d[..., 1], 0.1)
    protraction = np.deg2rad(14.0) * smooth_positive(d[..., 2], 0.1)
    up = axis_angle([0.0, 0.0, side], elevation)  # raises the lateral end
    fwd = axis_angle([0.0, -side, 0.0], protraction)  # brings it forward
    return quat.mul(fwd, up)


def _elbow_hint(hand: str, wrist_from_shoulder_chest: np.ndarray) -> np.ndarray:
    """Natural swivel: elbow down and back, turning out and forward for raised hands (chest frame)."""
    rise = smooth_positive(normalized(wrist_from_shoulder_chest)[..., 1], 0.15)
    hint = _mirror_x(hand, ELBOW_HINT) + rise[..., None] * _mirror_x(hand, ELBOW_HINT_RAISED)
    return normalized(hint)


def _set_arm(rig: _Rig, hand: str, local_rot, chest_pos, chest_rot, wrist_target, hand_flex, finger_curl):
    """Clavicle, then analytic arm IK to the wrist target (world), wrist flexion and finger curl.

    Writes the arm's joints into local_rot; returns the wrist positions reached (P, 3).
    """
    sk = rig.skeleton
    side = SIDE[hand]
    joint = {n: _j(rig, _side_name(hand, n)) for n in ("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
                                                       "LeftFingerBase", "LeftHandIndex1", "LThumb")}  # fmt: skip
    target_chest = quat.rotate(quat.conj(chest_rot), wrist_target - chest_pos)
    from_shoulder = target_chest - _rest_shoulder_chest(rig, hand)
    clav = _clavicle_local(hand, from_shoulder)
    local_rot[:, joint["LeftShoulder"]] = clav
    clav_pos = chest_pos + quat.rotate(chest_rot, sk.offsets[joint["LeftShoulder"]])
    clav_world = quat.mul(chest_rot, clav)
    shoulder = clav_pos + quat.rotate(clav_world, sk.offsets[joint["LeftArm"]])
    pole = quat.rotate(chest_rot, _elbow_hint(hand, from_shoulder))
    u, f, flex, reached = two_bone_ik(shoulder, wrist_target, rig.upper_arm, rig.forearm, pole, ELBOW_MAX_FLEX_RAD)
    upper_world = frame_rotation([side, 0.0, 0.0], [0.0, 0.0, 1.0], u, f)
    local_rot[:, joint["LeftArm"]] = quat.mul(quat.conj(clav_world), upper_world)
    local_rot[:, joint["LeftForeArm"]] = axis_angle([0.0, -side, 0.0], flex)
    curl_axis = [0.0, 0.0, -side]  # flexes toward the palm (palm down in the T-pose)
    local_rot[:, joint["LeftHand"]] = axis_angle(curl_axis, hand_flex)
    local_rot[:, joint["LeftFingerBase"]] = axis_angle(curl_axis, finger_curl)
    local_rot[:, joint["LeftHandIndex1"]] = axis_angle(curl_axis, 0.8 * finger_curl)
    local_rot[:, joint["LThumb"]] = axis_angle(curl_axis, 0.4 * finger_curl)
    return reached


def _standing_feet(poses: int, rig: _Rig) -> tuple[np.ndarray, np.ndarray]:
    ankles = np.array([[STANDING_HALF_WIDTH_M, rig.ankle_height, 0.0], [-STANDING_HALF_WIDTH_M, rig.ankle_height, 0.0]])
    feet = np.stack([quat.from_yaw(STANDING_TOE_OUT_RAD), quat.from_yaw(-STANDING_TOE_OUT_RAD)])
    return np.broadcast_to(ankles, (poses, 2, 3)), np.broadcast_to(feet, (poses, 2, 4))


def _set_trunk_and_head(rig: _Rig, local_rot, trunk_r, head_extra=None) -> None:
    """Trunk joints from the rotation vector; neck and head take back half of it (gaze stays level)."""
    local_rot[:, [_j(rig, n) for n in TRUNK_JOINTS]] = trunk_local_rotations(trunk_r)
    local_rot[:, _j(rig, "Neck")] = quat.IDENTITY
    counter = -0.25 * trunk_r
    local_rot[:, _j(rig, "Neck1")] = quat.from_rotvec(counter)
    head = counter if head_extra is None else counter + head_extra
    local_rot[:, _j(rig, "Head")] = quat.from_rotvec(head)


@dataclass
class _Rows:
    """Per-pose program of a standing batch: what each hand does (P rows, hands on axis 1)."""

    target: np.ndarray  # (P, 2, 3) world wrist targets (read where acting)
    acting: np.ndarray  # (P, 2) bool; a hand not acting hangs neutral from the chest
    activity: np.ndarray  # (P, 2) engagement a_h in [0, 1] for the trunk model
    hand_flex: np.ndarray  # (P, 2) wrist flexion, radians
    finger_curl: np.ndarray  # (P, 2) radians
    head: np.ndarray  # (P, 3) extra head rotation vector

    @property
    def poses(self) -> int:
        return self.target.shape[0]

    @staticmethod
    def concat(parts: list[_Rows]) -> _Rows:
        return _Rows(*(np.concatenate([getattr(p, f) for p in parts]) for f in _Rows.__dataclass_fields__))


RELAXED_CURL_RAD = np.deg2rad(20.0)


def _standing_legs(rig: _Rig) -> np.ndarray:
    """(J, 4) local rotations of the standing pose's lower body (other joints identity)."""
    local_rot = np.broadcast_to(quat.IDENTITY, (1, rig.skeleton.num_joints, 4)).copy()
    ankles, feet = _standing_feet(1, rig)
    _set_legs(rig, local_rot, rig.stand_root[None], quat.IDENTITY[None], ankles, feet, np.zeros((1, 2)))
    return local_rot[0]


def _standing(rig: _Rig, rows: _Rows):
    """Whole-body standing poses: trunk model for the acting hands, then IK of both arms.

    Returns (root_pos (P, 3), local_rot (P, J, 4), reached wrists (P, 2, 3), trunk r (P, 3)).
    """
    sk = rig.skeleton
    poses = rows.poses
    local_rot = np.broadcast_to(quat.IDENTITY, (poses, sk.num_joints, 4)).copy()
    root_pos = np.broadcast_to(rig.stand_root, (poses, 3)).copy()
    root_rot = np.broadcast_to(quat.IDENTITY, (poses, 4)).copy()
    local_rot[:] = _standing_legs(rig)  # the lower body stands still: one pose for all
    weights = rows.activity * rows.acting
    comfort = COMFORT_FRACTION * _arm_length(rig)
    trunk_r = solve_trunk(sk, root_pos, root_rot, rows.target, weights, _shoulder_joints(rig), comfort, TRUNK_STIFFNESS)
    _set_trunk_and_head(rig, local_rot, trunk_r, rows.head)
    chest_pos, chest_rot = chain_world(sk, root_pos, root_rot, local_rot, _j(rig, "Spine1"))
    reached = np.empty((poses, 2, 3))
    for k, hand in enumerate(HANDS):
        neutral = chest_pos + quat.rotate(chest_rot, _neutral_wrist_chest(rig, hand))
        acting = rows.acting[:, k]
        target = np.where(acting[:, None], rows.target[:, k], neutral)
        flex = np.where(acting, rows.hand_flex[:, k], 0.0)
        curl = np.where(acting, rows.finger_curl[:, k], RELAXED_CURL_RAD)
        reached[:, k] = _set_arm(rig, hand, local_rot, chest_pos, chest_rot, target, flex, curl)
    return root_pos, local_rot, reached, trunk_r


def _shoulders_for_targets(rig: _Rig, trunk_r: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(S, 2, 3) world shoulder joints of standing poses with trunk r, clavicles following targets."""
    sk = rig.skeleton
    poses = trunk_r.shape[0]
    local_rot = np.broadcast_to(quat.IDENTITY, (poses, sk.num_joints, 4)).copy()
    local_rot[:, [_j(rig, n) for n in TRUNK_JOINTS]] = trunk_local_rotations(trunk_r)
    root_pos = np.broadcast_to(rig.stand_root, (poses, 3))
    root_rot = np.broadcast_to(quat.IDENTITY, (poses, 4))
    chest_pos, chest_rot = chain_world(sk, root_pos, root_rot, local_rot, _j(rig, "Spine1"))
    out = np.empty((poses, 2, 3))
    for k, hand in enumerate(HANDS):
        target_chest = quat.rotate(quat.conj(chest_rot), targets[:, k] - chest_pos)
        clav = _clavicle_local(hand, target_chest - _rest_shoulder_chest(rig, hand))
        clav_j, arm_j = _j(rig, _side_name(hand, "LeftShoulder")), _j(rig, _side_name(hand, "LeftArm"))
        clav_pos = chest_pos + quat.rotate(chest_rot, sk.offsets[clav_j])
        out[:, k] = clav_pos + quat.rotate(quat.mul(chest_rot, clav), sk.offsets[arm_j])
    return out


def _make_reachable(
    rig: _Rig, targets: np.ndarray, fraction: np.ndarray, configs: list[np.ndarray], extend=None, passes: int = 3
) -> np.ndarray:
    """Move apex targets (S, 2, 3) along their direction until the arms reach them in every configuration.

    configs: (S, 2) activity arrays (which hands act); a target must be reachable with the
    trunk each configuration produces (the trunk of `both` helps each hand less). fraction:
    (S, 2) share of the straight arm's length allowed at the apex; where `extend` (S, 2) is
    set the target is also pushed out to exactly that share (a punch ends at full extension).
    """
    sk = rig.skeleton
    samples = targets.shape[0]
    root_pos = np.broadcast_to(rig.stand_root, (samples, 3))
    root_rot = np.broadcast_to(quat.IDENTITY, (samples, 4))
    comfort = COMFORT_FRACTION * _arm_length(rig)
    d_max = (fraction * _arm_length(rig))[..., None]
    a, b = rig.upper_arm, rig.forearm
    d_min = 1.1 * np.sqrt(a**2 + b**2 - 2 * a * b * np.cos(np.pi - ELBOW_MAX_FLEX_RAD))
    d_min = np.where(np.zeros((samples, 2, 1), bool) if extend is None else extend[..., None], d_max, d_min)
    targets = targets.copy()
    for _ in range(passes):
        for weights in configs:
            trunk_r = solve_trunk(
                sk, root_pos, root_rot, targets, weights, _shoulder_joints(rig), comfort, TRUNK_STIFFNESS
            )
            shoulders = _shoulders_for_targets(rig, trunk_r, targets)
            v = targets - shoulders
            d = np.linalg.norm(v, axis=-1, keepdims=True)
            clamped = shoulders + v / d * np.clip(d, d_min, d_max)
            targets = np.where((weights > 0)[..., None], clamped, targets)
    return targets


def _bulge(rig: _Rig, hand: str, start: np.ndarray, target: np.ndarray, forward_m: float) -> np.ndarray:
    """Offset (3,) of a hand path's middle from the straight line: a little forward, and away
    from the shoulder where the line would pass close to it (the elbow cannot fold that far)."""
    shoulder = rig.chest_rest + _rest_shoulder_chest(rig, hand)
    bulge = np.array([0.0, 0.0, forward_m])
    middle = 0.5 * (start + target) + bulge - shoulder
    dist = np.linalg.norm(middle)
    clearance = 0.32
    if dist < clearance:
        bulge = bulge + (clearance - dist) * middle / max(dist, 1e-9)
    return bulge


# -- timing ---------------------------------------------------------------------------------------


def _frames(seconds: float) -> int:
    return max(round(seconds * FPS), 1)


def _ramp(frames: int, up: bool = True) -> np.ndarray:
    """Minimum-jerk progress over `frames` frames: 0 -> just below 1, or just below 1 -> 0.

    The way down is exactly the way up reversed, so a there-and-back motion repeats its poses.
    """
    s = min_jerk(np.arange(frames) / frames)
    return s if up else s[::-1].copy()


def _there_and_back(lead_s: float, go_s: float, hold_s: float, back_s: float, tail_s: float):
    """Progress s(t) in [0, 1]: rest, minimum-jerk out, hold, minimum-jerk back, rest.

    Returns (s per frame, apex frame = first frame of the hold).
    """
    lead, go, hold, back, tail = (_frames(x) for x in (lead_s, go_s, hold_s, back_s, tail_s))
    s = np.concatenate([np.zeros(lead), _ramp(go), np.ones(hold), _ramp(back, up=False), np.zeros(tail + 1)])
    return s, lead + go


# -- actions ---------------------------------------------------------------------------------------


# Reaches that fill the goal hull's interior (azimuth deg, elevation deg, distance m from the
# shoulder). The two shells alone (0.40 and 0.64 m) leave a hollow near the shoulder inside their
# convex hull that no blend reaches: a blend's hand is never nearer the shoulder than its nearest
# example, since blended elbows flex between the examples' (bench/ipb.py: 14-16 of 20 uniform
# interior targets converged; with the fill 19-20, and 385-392 of 400 over seeds 1-20). The fill:
# - elbow-bent reaches in front of / beside / above / below the shoulder, each a little inside
#   where the shells' hull begins along its direction (0.10-0.40 m from the shoulder): nearer
#   would grow the hull toward the shoulder into what the 150-degree elbow cannot reach. The
#   0.17 m ones end 0.175-0.20 m from the rest shoulder (the clavicle brings the shoulder toward
#   the target and `_make_reachable` keeps the elbow below its limit): the closest the arm gets,
#   so the shells' hull part nearer than that (about 1-2 % of it) stays out of reach;
ELBOW_BENT_AZ = (-15.0, 20.0, 55.0, 90.0)
ELBOW_BENT_EL = (50.0, 20.0, -10.0, -40.0)
ELBOW_BENT_D = ((0.25, 0.19, 0.19, 0.27), (0.20, 0.17, 0.17, 0.21), (0.20, 0.17, 0.17, 0.21), (0.25, 0.18, 0.18, 0.28))
# - the hull's side faces: a blend of a near and a far example bows off the straight line
#   between them, so faces spanned by such pairs get examples between the shells (medial and
#   lateral-back, low front below the -45 degree row, high between the 45 and 72 degree rows);
#   as for the shells, nothing low behind the hip.
REACH_FILL = np.array(
    [(a, e, ELBOW_BENT_D[i][j]) for i, e in enumerate(ELBOW_BENT_EL) for j, a in enumerate(ELBOW_BENT_AZ)]
    + [(a, e, 0.50) for a in (-28.0, 110.0) for e in (-40.0, -12.0, 18.0, 45.0)]
    + [(a, -56.0, d) for a in (10.0, 45.0, 75.0) for d in (0.30, 0.45)]
    + [(106.0, -15.0, 0.30), (106.0, 15.0, 0.30), (30.0, 66.0, 0.36), (75.0, 66.0, 0.36), (-22.0, 10.0, 0.30)]
)


def _target_from_spherical(rig: _Rig, hand: str, azimuth_deg, elevation_deg, distance_m) -> np.ndarray:
    """World wrist targets around the hand's rest shoulder (standing pose at the origin, facing +Z).

    azimuth: from straight ahead (0) toward the hand's side (90 = lateral); elevation: up from
    the horizontal.
    """
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    direction = np.stack([SIDE[hand] * np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=-1)
    shoulder = rig.chest_rest + _rest_shoulder_chest(rig, hand)
    return shoulder + np.asarray(distance_m)[..., None] * direction


def _reach_design(rig: _Rig, hand: str) -> np.ndarray:
    """Nominal reach targets: two shells (6 azimuths x 4 elevations x 2 distances, jittered) plus
    4 overhead, then the interior fill (`REACH_FILL`, jittered from its own seed so the shells
    stay exactly as they were)."""
    rng = np.random.default_rng(7 if hand == "left" else 11)
    az_grid = np.array([-25.0, 10.0, 40.0, 65.0, 90.0, 110.0])
    el_grid = np.array([-45.0, -15.0, 15.0, 45.0])
    az, el = np.meshgrid(az_grid, el_grid, indexing="ij")
    az = np.repeat(az.ravel(), 2) + rng.uniform(-7, 7, az.size * 2)
    el = np.repeat(el.ravel(), 2) + rng.uniform(-6, 6, el.size * 2)
    az = np.where(el < -20, np.minimum(az, 92.0), az)  # nothing low behind the hip
    dist = np.tile([0.40, 0.64], az_grid.size * el_grid.size) + rng.uniform(-0.04, 0.04, az.size)
    over_az = np.array([0.0, 35.0, 70.0, 100.0]) + rng.uniform(-5, 5, 4)
    over_el = np.full(4, 72.0) + rng.uniform(-5, 5, 4)
    over_d = np.array([0.5, 0.6, 0.52, 0.6])
    fill = np.random.default_rng(107 if hand == "left" else 111)
    fill_az = REACH_FILL[:, 0] + fill.uniform(-5, 5, len(REACH_FILL))
    fill_el = REACH_FILL[:, 1] + fill.uniform(-4, 4, len(REACH_FILL))
    fill_az = np.where(fill_el < -20, np.minimum(fill_az, 92.0), fill_az)
    fill_d = REACH_FILL[:, 2] + fill.uniform(-0.01, 0.01, len(REACH_FILL))
    return _target_from_spherical(
        rig,
        hand,
        np.concatenate([az, over_az, fill_az]),
        np.concatenate([el, over_el, fill_el]),
        np.concatenate([dist, over_d, fill_d]),
    )


def _punch_design(rig: _Rig, hand: str) -> np.ndarray:
    az = np.array([-12.0, -5.0, -8.0, 25.0, 5.0])  # slightly toward the midline, one hook-like
    el = np.array([5.0, -12.0, -28.0, 0.0, 18.0])
    return _target_from_spherical(rig, hand, az, el, np.full(az.size, 0.75))


def _knock_design(rig: _Rig, hand: str) -> tuple[np.ndarray, np.ndarray]:
    """Door contact points (wrist) and the door's normal (pointing at the character)."""
    sh = rig.chest_rest + _rest_shoulder_chest(rig, hand)
    offsets = [[-0.1, 0.05, 0.46], [0.0, -0.12, 0.44], [0.44, 0.0, 0.16], [0.3, 0.1, 0.36]]
    normals = [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [-0.7071, 0.0, -0.7071]]
    return sh + _mirror_x(hand, offsets), normalized(_mirror_x(hand, normals))


def _drink_design(rig: _Rig, hand: str) -> np.ndarray:
    head = rig.stand_root + rig.skeleton.rest_positions()[_j(rig, "Head")]
    mouth = head + np.array([0.0, 0.06, 0.1])
    # the wrist sits below and in front of the mouth, holding a bottle
    return mouth + _mirror_x(hand, [[0.04, -0.12, 0.08], [0.06, -0.13, 0.1], [0.02, -0.11, 0.09]])


@dataclass
class _ExampleSpec:
    """One action example: per-frame wrist targets of the acting hand and its extras."""

    label: str
    hand: str
    target: np.ndarray  # (F, 3)
    activity: np.ndarray  # (F,)
    apex_frame: int
    apex_target: np.ndarray  # (3,)
    hand_flex: np.ndarray  # (F,)
    finger_curl: np.ndarray  # (F,)
    head: np.ndarray | None = None  # (F, 3) extra head rotation vectors

    def rows(self) -> _Rows:
        frames = self.target.shape[0]
        k = HANDS.index(self.hand)
        target = np.zeros((frames, 2, 3))
        target[:, k] = self.target
        acting = np.zeros((frames, 2), dtype=bool)
        acting[:, k] = True
        per_hand = np.zeros((3, frames, 2))
        for i, v in enumerate((self.activity, self.hand_flex, self.finger_curl)):
            per_hand[i, :, k] = v
        head = np.zeros((frames, 3)) if self.head is None else self.head
        return _Rows(target, acting, per_hand[0], per_hand[1], per_hand[2], head)


def _bowed_path(start: np.ndarray, target: np.ndarray, bulge: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (F, 3) of the bowed line start + u (target - start) + sin(pi u) bulge at arc-length share s.

    Progress s is travelled at constant arc length per unit, so the hand's speed is exactly the
    minimum-jerk bell times the path length (with u = s, a bulge that is large next to a short
    reach, e.g. elbow-bent reaches beside the hip, would dent the bell into two humps).
    """
    u = np.linspace(0.0, 1.0, 2049)
    curve = start + u[:, None] * (target - start) + np.sin(np.pi * u)[:, None] * bulge
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=-1))])
    at = np.interp(s, length / length[-1], u)
    return start + at[:, None] * (target - start) + np.sin(np.pi * at)[:, None] * bulge


def _reach_spec(rig: _Rig, hand: str, number: int, target: np.ndarray) -> _ExampleSpec:
    start = _neutral_wrist_world(rig, hand)
    go = 0.55 + 0.55 * float(np.linalg.norm(target - start))
    s, apex = _there_and_back(0.15, go, 0.3, go, 0.15)
    bulge = _bulge(rig, hand, start, target, 0.08)  # hands travel a little in front of the straight line
    path = _bowed_path(start, target, bulge, s)
    return _ExampleSpec(
        label=f"builtin:reach:{hand}:{number:02d}",
        hand=hand,
        target=path,
        activity=s,
        apex_frame=apex,
        apex_target=target,
        hand_flex=np.deg2rad(-10.0) * s,  # the wrist extends a little as the hand opens
        finger_curl=RELAXED_CURL_RAD * (1 - 0.7 * s),
    )


def _guard_world(rig: _Rig, hand: str) -> np.ndarray:
    return rig.chest_rest + _rest_shoulder_chest(rig, hand) + _mirror_x(hand, [-0.08, -0.2, 0.24])


def _punch_spec(rig: _Rig, hand: str, number: int, target: np.ndarray) -> _ExampleSpec:
    neutral, guard = _neutral_wrist_world(rig, hand), _guard_world(rig, hand)
    n = {k: _frames(v) for k, v in dict(lead=0.1, up=0.45, ready=0.15, strike=0.15, hit=0.05, retract=0.25,
                                         guard=0.1, down=0.45, tail=0.1).items()}  # fmt: skip
    held = n["ready"] + n["strike"] + n["hit"] + n["retract"] + n["guard"]
    # two progress tracks: g (neutral -> guard) and x (guard -> target)
    g = np.concatenate([np.zeros(n["lead"]), _ramp(n["up"]), np.ones(held), _ramp(n["down"], False),
                        np.zeros(n["tail"] + 1)])  # fmt: skip
    x = np.concatenate([np.zeros(n["lead"] + n["up"] + n["ready"]), _ramp(n["strike"]), np.ones(n["hit"]),
                        _ramp(n["retract"], False), np.zeros(n["guard"] + n["down"] + n["tail"] + 1)])  # fmt: skip
    path = neutral + g[:, None] * (guard - neutral) + x[:, None] * (target - guard)
    return _ExampleSpec(
        label=f"builtin:punch:{hand}:{number:02d}",
        hand=hand,
        target=path,
        activity=g,
        apex_frame=n["lead"] + n["up"] + n["ready"] + n["strike"],
        apex_target=target,
        hand_flex=np.zeros(g.size),
        finger_curl=RELAXED_CURL_RAD + g * np.deg2rad(70.0),  # a fist
    )


def _knock_spec(rig: _Rig, hand: str, number: int, target: np.ndarray, normal: np.ndarray) -> _ExampleSpec:
    start = _neutral_wrist_world(rig, hand)
    back = 0.06  # the hand pulls 6 cm back between knocks
    ready = target + back * normal
    lead, go, ret, tail = _frames(0.15), _frames(0.9), _frames(0.9), _frames(0.15)
    knocks, freq = 3, 3.0
    t = np.arange(_frames(knocks / freq)) / FPS
    gap = back * (0.5 + 0.5 * np.cos(2 * np.pi * freq * t))  # 0 = touching the door
    s_go = np.concatenate([np.zeros(lead), _ramp(go)])
    s_back = np.concatenate([_ramp(ret, False), np.zeros(tail + 1)])
    path = np.concatenate(
        [
            start + s_go[:, None] * (ready - start),
            target + gap[:, None] * normal,
            start + s_back[:, None] * (ready - start),
        ]
    )
    activity = np.concatenate([s_go, np.ones(t.size), s_back])
    return _ExampleSpec(
        label=f"builtin:knock:{hand}:{number:02d}",
        hand=hand,
        target=path,
        activity=activity,
        apex_frame=lead + go + _frames(0.5 / freq),
        apex_target=target,
        hand_flex=np.zeros(path.shape[0]),
        finger_curl=RELAXED_CURL_RAD + activity * np.deg2rad(65.0),
    )


def _drink_spec(rig: _Rig, hand: str, number: int, target: np.ndarray) -> _ExampleSpec:
    start = _neutral_wrist_world(rig, hand)
    go = 0.9 + 0.05 * number
    s, apex = _there_and_back(0.15, go, 1.2, go, 0.15)
    bulge = _bulge(rig, hand, start, target, 0.1)
    path = start + s[:, None] * (target - start) + np.sin(np.pi * s)[:, None] * bulge
    tilt = min_jerk(np.clip((s - 0.8) / 0.2, 0, 1))  # head tips back and the bottle up near the mouth
    head = np.zeros((s.size, 3))
    head[:, 0] = -np.deg2rad(18.0) * tilt
    return _ExampleSpec(
        label=f"builtin:drink:{hand}:{number:02d}",
        hand=hand,
        target=path,
        activity=s,
        apex_frame=apex,
        apex_target=target,
        hand_flex=-np.deg2rad(30.0) * tilt,
        finger_curl=RELAXED_CURL_RAD + s * np.deg2rad(50.0),
        head=head,
    )


ACTION_KINDS = ("reach", "punch", "knock", "drink")


def _action_designs(rig: _Rig) -> dict[tuple[str, str], list[_ExampleSpec]]:
    """Every action example of both hands, apex targets made reachable in one batched solve."""
    nominal, fractions, keys = [], [], []
    knock_normals = {}
    for hand in HANDS:
        knock_pts, knock_normals[hand] = _knock_design(rig, hand)
        for kind, pts, fraction in (
            ("reach", _reach_design(rig, hand), REACH_FRACTION),
            ("punch", _punch_design(rig, hand), PUNCH_FRACTION),
            ("knock", knock_pts, REACH_FRACTION),
            ("drink", _drink_design(rig, hand), REACH_FRACTION),
        ):
            nominal.append(pts)
            fractions.append(np.full(len(pts), fraction))
            keys.append((hand, kind, len(pts)))
    count = sum(k[2] for k in keys)
    targets = np.zeros((count, 2, 3))
    weights = np.zeros((count, 2))
    fraction = np.ones((count, 2))
    row = 0
    for (hand, _, n), pts, frac in zip(keys, nominal, fractions, strict=True):
        k = HANDS.index(hand)
        targets[row : row + n, k] = pts
        weights[row : row + n, k] = 1.0
        fraction[row : row + n, k] = frac
        row += n
    extend = np.zeros((count, 2), dtype=bool)
    row = 0
    for hand, kind, n in keys:
        extend[row : row + n, HANDS.index(hand)] = kind == "punch"
        row += n
    targets = _make_reachable(rig, targets, fraction, [weights], extend=extend, passes=5)
    makers = {"reach": _reach_spec, "punch": _punch_spec, "drink": _drink_spec}
    designs, row = {}, 0
    for hand, kind, n in keys:
        k = HANDS.index(hand)
        specs = []
        for i in range(n):
            t = targets[row + i, k]
            if kind == "knock":
                specs.append(_knock_spec(rig, hand, i, t, knock_normals[hand][i]))
            else:
                specs.append(makers[kind](rig, hand, i, t))
        designs[(hand, kind)] = specs
        row += n
    return designs


def action_targets(hand: str, action: str) -> np.ndarray:
    """(N, 3) world wrist targets that the built-in examples of `action` reach at their apex frames.

    The examples stand at the origin facing +Z, so world = character frame.
    """
    if hand not in HANDS:
        raise RequestError(f"hand must be 'left' or 'right', got {hand!r}")
    if action not in ACTION_KINDS:
        raise RequestError(f"no built-in action {action!r}; known: {list(ACTION_KINDS)}")
    return _apex_targets()[(hand, action)].copy()


@lru_cache(maxsize=1)
def _apex_targets() -> dict[tuple[str, str], np.ndarray]:
    """The designs' apex targets, computed once per process for `action_targets` (the build
    itself always designs afresh)."""
    return {key: np.array([spec.apex_target for spec in specs]) for key, specs in _action_designs(_rig()).items()}


# -- two-handed samples with a ground-truth trunk -----------------------------------------------


def _two_handed_rows(rig: _Rig) -> tuple[list[_Rows], int]:
    """Rows of the three configurations (left only, right only, both) of every sample."""
    rng = np.random.default_rng(2024)
    count = TWO_HANDED_SAMPLES
    targets = np.zeros((count, 2, 3))
    for k, hand in enumerate(HANDS):
        # the same ranges as the reach examples
        az = rng.uniform(-25.0, 110.0, count)
        el = rng.uniform(-45.0, 70.0, count)
        az = np.where(el < -20, np.minimum(az, 92.0), az)
        targets[:, k] = _target_from_spherical(rig, hand, az, el, rng.uniform(0.5, 0.72, count))
    configs = {
        "left": np.tile([1.0, 0.0], (count, 1)),
        "right": np.tile([0.0, 1.0], (count, 1)),
        "both": np.ones((count, 2)),
    }
    targets = _make_reachable(rig, targets, np.full((count, 2), REACH_FRACTION), list(configs.values()), passes=2)
    lead, go, hold = _frames(0.05), _frames(0.55), _frames(0.15)
    s = np.concatenate([np.zeros(lead), _ramp(go), np.ones(hold)])  # rest, reach, hold (no return)
    frames = s.size
    starts = np.stack([_neutral_wrist_world(rig, h) for h in HANDS])
    bulge = np.array([[_bulge(rig, h, starts[k], t[k], 0.08) for k, h in enumerate(HANDS)] for t in targets])
    paths = starts + s[None, :, None, None] * (targets[:, None] - starts)
    paths = paths + np.sin(np.pi * s)[None, :, None, None] * bulge[:, None]
    flat = paths.reshape(count * frames, 2, 3)
    activity = np.tile(s, count)[:, None] * np.ones(2)
    rows = []
    for weights in configs.values():
        acting = np.repeat(weights > 0, frames, axis=0)
        rows.append(
            _Rows(
                target=flat,
                acting=acting,
                activity=activity,
                hand_flex=np.deg2rad(-10.0) * activity,
                finger_curl=RELAXED_CURL_RAD * (1 - 0.7 * activity),
                head=np.zeros((flat.shape[0], 3)),
            )
        )
    return rows, frames


# -- locomotion -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Gait:
    frames: int  # cycle period at 60 fps (the clip has one more: the closing frame)
    speed: float  # m/s along +Z
    duty: float  # share of the cycle a foot is on the ground
    flat_share: float  # share of the contact with the foot flat (then it rolls over the ball)
    heel_rise_deg: float  # scheduled foot pitch at toe-off (more if the leg needs it)
    lift_m: float  # extra ankle lift in swing
    lift_peak: float  # exponent placing the lift's peak (<1: early in swing)
    ankle_lead_m: float  # ankle ahead of the pelvis at foot contact
    step_half_width: float
    bob_m: float  # pelvis vertical amplitude
    bob_high_at_midstance: bool  # walk: vault over the stance leg; run: sink into it
    sway_m: float
    pelvis_yaw_deg: float
    pelvis_list_deg: float
    lean_deg: float
    thorax_twist_deg: float  # trunk counter-rotation relative to the pelvis
    arm_swing_deg: float
    arm_forward_deg: float  # mean shoulder flexion
    elbow_deg: float  # mean extra elbow flexion
    elbow_swing_deg: float
    toe_up_deg: float  # toe raised before landing
    leg_extension: float  # hip-ankle distance at most this share of the straight leg


WALK = _Gait(
    frames=64, speed=1.3, duty=0.59, flat_share=0.55, heel_rise_deg=30.0, lift_m=0.1, lift_peak=0.6,
    ankle_lead_m=0.26, step_half_width=0.085, bob_m=0.016, bob_high_at_midstance=True, sway_m=0.018,
    pelvis_yaw_deg=5.0, pelvis_list_deg=3.5, lean_deg=3.0, thorax_twist_deg=9.0, arm_swing_deg=16.0,
    arm_forward_deg=4.0, elbow_deg=10.0, elbow_swing_deg=14.0, toe_up_deg=12.0, leg_extension=0.995,
)  # fmt: skip
RUN = _Gait(
    frames=42, speed=3.0, duty=0.36, flat_share=0.55, heel_rise_deg=25.0, lift_m=0.2, lift_peak=0.6,
    ankle_lead_m=0.28, step_half_width=0.05, bob_m=0.03, bob_high_at_midstance=False, sway_m=0.01,
    pelvis_yaw_deg=8.0, pelvis_list_deg=4.0, lean_deg=9.0, thorax_twist_deg=14.0, arm_swing_deg=30.0,
    arm_forward_deg=12.0, elbow_deg=70.0, elbow_swing_deg=20.0, toe_up_deg=10.0, leg_extension=0.99,
)  # fmt: skip


def _contact_intervals(mask: np.ndarray) -> np.ndarray:
    """Runs of True in a closed cycle's frame mask as (N, 2) inclusive [first, last] frame pairs.

    As in `footsteps.detect_cycle_contacts`, a contact over the seam shows as [a, last] and
    [0, b], and a one-frame stub at either end (the neighbouring repetition's contact touching
    the seam) is left out; its footstrike is listed in the strikes.
    """
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    intervals = (edges.reshape(-1, 2) - np.array([0, 1])).astype(np.int64)
    last = mask.size - 1
    stub = (intervals[:, 0] == intervals[:, 1]) & ((intervals[:, 0] == 0) | (intervals[:, 0] == last))
    return intervals[~stub]


class _GaitModel:
    """A gait as continuous functions of the cycle phase (1 = one stride), sampled at frames later.

    Order of construction: pelvis path -> pelvis height (highest the flat-footed legs allow, with
    the bob below it) -> feet (flat on footprints, rolling over the ball with the heel rising
    as far as the leg needs, swinging on a Hermite path that leaves with the roll's velocity).
    """

    def __init__(self, rig: _Rig, gait: _Gait):
        self.rig, self.g = rig, gait
        self.cycle_s = gait.frames / FPS
        self.stride = gait.speed * self.cycle_s
        self.leg_max = gait.leg_extension * (rig.thigh + rig.shank)
        sk = rig.skeleton
        self.hip_offsets = [
            sk.offsets[_j(rig, _side_name(h, "LHipJoint"))] + sk.offsets[_j(rig, _side_name(h, "LeftUpLeg"))]
            for h in HANDS
        ]
        self.yaw = [quat.from_yaw(SIDE[h] * np.deg2rad(6.0)) for h in HANDS]  # feet point a little out
        self.mean_height = 0.0
        self.mean_height = self._highest_pelvis()

    # pelvis -------------------------------------------------------------------------------
    def _mid_left(self) -> float:
        """Mid-stance of the left foot: the phase at which its ankle passes under the pelvis."""
        return self.g.ankle_lead_m / self.stride

    def pelvis_rotation(self, phase):
        g = self.g
        yaw = -np.deg2rad(g.pelvis_yaw_deg) * np.cos(2 * np.pi * phase)  # left hip forward at left strike
        list_ = np.deg2rad(g.pelvis_list_deg) * np.cos(2 * np.pi * (phase - self._mid_left()))
        return quat.mul(quat.from_yaw(yaw), axis_angle([0.0, 0.0, 1.0], list_)), yaw, list_

    def bob(self, phase):
        b = np.cos(4 * np.pi * (phase - self._mid_left()))
        return self.g.bob_m * (b if self.g.bob_high_at_midstance else -b)

    def pelvis_position(self, phase):
        phase = np.asarray(phase, dtype=float)
        pos = np.zeros((*phase.shape, 3))
        pos[..., 0] = self.g.sway_m * np.cos(2 * np.pi * (phase - self._mid_left()))
        pos[..., 1] = self.mean_height + self.bob(phase)
        pos[..., 2] = self.stride * phase
        return pos

    def hip(self, phase, foot: int):
        rot, _, _ = self.pelvis_rotation(phase)
        return self.pelvis_position(phase) + quat.rotate(rot, self.hip_offsets[foot])

    # feet ---------------------------------------------------------------------------------
    def _foot_phase(self, phase, foot: int):
        local = np.asarray(phase, dtype=float) - (0.0 if foot == 0 else 0.5)
        index = np.floor(local)
        return local - index, index

    def footprint_ankle(self, index, foot: int):
        index = np.asarray(index, dtype=float)
        z = self.stride * (index + (0.0 if foot == 0 else 0.5)) + self.g.ankle_lead_m
        side = SIDE[HANDS[foot]]
        return np.stack([np.full_like(z, side * self.g.step_half_width), np.full_like(z, self.rig.ankle_height), z], -1)

    def _roll(self, phase, index, u, foot: int):
        """Ankle and pitch while rolling over the ball: scheduled heel rise, or more if the leg needs it."""
        g, rig = self.g, self.rig
        flat_end = g.duty * g.flat_share
        w = np.clip((u - flat_end) / (g.duty - flat_end), 0.0, 1.0)
        scheduled = np.deg2rad(g.heel_rise_deg) * w**2
        yaw = self.yaw[foot]
        toe = self.footprint_ankle(index, foot) + quat.rotate(yaw, rig.toe_from_ankle)
        # pitch that puts the ankle at leg_max from the hip, on the circle around the ball
        h = quat.rotate(quat.conj(yaw), self.hip(phase, foot) - toe)
        c = -rig.toe_from_ankle  # ankle relative to the ball, foot frame
        a_coef = h[..., 1] * c[1] + h[..., 2] * c[2]
        b_coef = h[..., 2] * c[1] - h[..., 1] * c[2]
        k = (np.sum(h * h, -1) + c @ c - self.leg_max**2) / 2.0
        radius = np.hypot(a_coef, b_coef)
        delta = np.arctan2(b_coef, a_coef)
        needed = np.maximum(delta - np.arccos(np.clip(k / radius, -1.0, 1.0)), 0.0)
        theta = scheduled + smooth_positive(needed - scheduled, np.deg2rad(2.0))
        rot = quat.mul(np.broadcast_to(yaw, (*theta.shape, 4)), axis_angle([1.0, 0.0, 0.0], theta))
        return toe + quat.rotate(rot, c), theta, rot

    def foot(self, phase, foot: int):
        """Ankle (F, 3), foot world rotation (F, 4), toe angle (F,), in contact (F,) at the phases."""
        g = self.g
        phase = np.asarray(phase, dtype=float)
        u, index = self._foot_phase(phase, foot)
        ankle = np.empty((*phase.shape, 3))
        rot = np.empty((*phase.shape, 4))
        toe = np.zeros(phase.shape)
        flat = u < g.duty * g.flat_share
        ankle[flat] = self.footprint_ankle(index[flat], foot)
        rot[flat] = self.yaw[foot]
        roll = (~flat) & (u < g.duty)
        ankle[roll], theta, rot[roll] = self._roll(phase[roll], index[roll], u[roll], foot)
        toe[roll] = -theta  # the toes stay flat on the ground
        swing = u >= g.duty
        if np.any(swing):
            ankle[swing], rot[swing], toe[swing] = self._swing(phase[swing], index[swing], u[swing], foot)
        return ankle, rot, toe, ~swing

    def _swing(self, phase, index, u, foot: int):
        g = self.g
        swing_s = (1.0 - g.duty) * self.cycle_s
        w = (u - g.duty) / (1.0 - g.duty)
        off_phase = phase - (u - g.duty)  # the toe-off moment of this swing
        eps = 1e-4
        a0, th0, _ = self._roll(off_phase, index, np.full(u.shape, g.duty), foot)
        a_prev, th_prev, _ = self._roll(off_phase - eps, index, np.full(u.shape, g.duty - eps), foot)
        per_w = swing_s / (eps * self.cycle_s)  # d/dw = (d/dt) * swing_s
        v0 = (a0 - a_prev) * per_w
        dth0 = np.minimum((th0 - th_prev) * per_w, th0)  # a late, quick roll must not overshoot
        a1 = self.footprint_ankle(index + 1, foot)
        ankle = hermite(a0, v0, a1, 0.0, w[:, None])
        ankle[:, 0] = SIDE[HANDS[foot]] * g.step_half_width
        ankle[:, 1] += g.lift_m * np.sin(np.pi * w**g.lift_peak) ** 2
        # keep the swinging ankle within the leg's reach (the landing footprint always is)
        hip = self.hip(phase, foot)
        to_ankle = ankle - hip
        dist = np.linalg.norm(to_ankle, axis=-1, keepdims=True)
        ankle = hip + to_ankle * np.minimum(1.0, self.leg_max / dist)
        pitch = hermite(th0, dth0, 0.0, 0.0, w) - np.deg2rad(g.toe_up_deg) * 4.0 * np.sin(np.pi * w) ** 2 * w
        rot = quat.mul(np.broadcast_to(self.yaw[foot], (w.size, 4)), axis_angle([1.0, 0.0, 0.0], pitch))
        w_toe = np.minimum(1.6 * w, 1.0)  # the toes straighten early in the swing
        toe = hermite(-th0, -dth0 / 1.6, 0.0, 0.0, w_toe)
        return ankle, rot, toe

    def _highest_pelvis(self) -> float:
        """Mean pelvis height: the highest for which both flat feet stay within leg_max of the hips."""
        phase = np.linspace(0.0, 1.0, 721)
        allowed = np.full(phase.shape, np.inf)
        rot, _, _ = self.pelvis_rotation(phase)
        base = self.pelvis_position(phase)  # mean_height is 0 here: heights relative to it
        for foot in (0, 1):
            u, index = self._foot_phase(phase, foot)
            flat = u < self.g.duty * self.g.flat_share
            ankle = self.footprint_ankle(index, foot)
            hip = base + quat.rotate(rot, self.hip_offsets[foot])
            horiz = np.linalg.norm((hip - ankle)[:, [0, 2]], axis=-1)
            room = np.sqrt(np.maximum(self.leg_max**2 - horiz**2, 0.0))
            limit = ankle[:, 1] + room - (hip[:, 1] - base[:, 1]) - self.bob(phase)
            allowed = np.where(flat, np.minimum(allowed, limit), allowed)
        return float(min(np.min(allowed), self.rig.stand_root[1]))


def _locomotion(rig: _Rig, name: str, gait: _Gait) -> Locomotion:
    sk = rig.skeleton
    model = _GaitModel(rig, gait)
    n = gait.frames + 1  # closed cycle: the last frame is the next repetition's first
    phase = np.arange(n) / gait.frames
    feet = [model.foot(phase, f) for f in (0, 1)]
    ankles = np.stack([f[0] for f in feet], 1)
    foot_rot = np.stack([f[1] for f in feet], 1)
    toes = np.stack([f[2] for f in feet], 1)
    root_rot, yaw, list_ = model.pelvis_rotation(phase)
    root_pos = model.pelvis_position(phase)
    local_rot = np.broadcast_to(quat.IDENTITY, (n, sk.num_joints, 4)).copy()
    local_rot[:, 0] = root_rot
    _set_legs(rig, local_rot, root_pos, root_rot, ankles, foot_rot, toes)
    trunk_r = np.zeros((n, 3))
    trunk_r[:, 0] = np.deg2rad(gait.lean_deg)
    trunk_r[:, 1] = np.deg2rad(gait.thorax_twist_deg) * np.cos(2 * np.pi * phase)  # shoulders against hips
    trunk_r[:, 2] = -0.5 * list_
    _set_trunk_and_head(rig, local_rot, trunk_r)
    head_j = _j(rig, "Head")
    local_rot[:, head_j] = quat.mul(local_rot[:, head_j], quat.from_yaw(-0.5 * yaw))
    _set_swinging_arms(rig, local_rot, phase, gait)
    clip = Clip(sk, root_pos, quat.make_continuous(local_rot), FPS)
    masks = [f[3] for f in feet]
    strikes = [np.flatnonzero(np.isclose(model._foot_phase(phase, f)[0], 0.0)) for f in (0, 1)]
    contacts = FootContacts(
        left=_contact_intervals(masks[0]),
        right=_contact_intervals(masks[1]),
        fps=FPS,
        left_strikes=strikes[0].astype(np.int64),
        right_strikes=strikes[1].astype(np.int64),
    )
    return Locomotion(id=name, clip=clip, loopable=True, contacts=contacts, speed_mps=gait.speed)


def _neutral_arm_locals(rig: _Rig) -> np.ndarray:
    """(J, 4) local rotations of the neutral standing pose (arms from the same arm IK)."""
    rows = _Rows(
        np.zeros((1, 2, 3)),
        np.zeros((1, 2), bool),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.zeros((1, 3)),
    )
    return _standing(rig, rows)[1][0]


def _set_swinging_arms(rig: _Rig, local_rot, phase: np.ndarray, gait: _Gait) -> None:
    """Arms swing about the shoulder opposite to the same-side leg, elbows flexing as they come forward."""
    neutral = _neutral_arm_locals(rig)
    for hand in HANDS:
        leg_sign = 1.0 if hand == "left" else -1.0  # left leg forward at phase 0 -> left arm back
        cos = np.cos(2 * np.pi * phase)
        swing = np.deg2rad(gait.arm_forward_deg) - leg_sign * np.deg2rad(gait.arm_swing_deg) * cos
        forward_share = 0.5 - 0.5 * leg_sign * cos
        for name in ("LeftShoulder", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"):
            j = _j(rig, _side_name(hand, name))
            local_rot[:, j] = neutral[j]
        arm_j = _j(rig, _side_name(hand, "LeftArm"))
        local_rot[:, arm_j] = quat.mul(axis_angle([-1.0, 0.0, 0.0], swing), neutral[arm_j])
        fore_j = _j(rig, _side_name(hand, "LeftForeArm"))
        extra = np.deg2rad(gait.elbow_deg) + np.deg2rad(gait.elbow_swing_deg) * forward_share
        local_rot[:, fore_j] = quat.mul(neutral[fore_j], axis_angle([0.0, -SIDE[hand], 0.0], extra))


def _idle(rig: _Rig) -> Locomotion:
    """Quiet standing: breathing (4 s), a slow sway over the planted feet, arms hanging."""
    sk = rig.skeleton
    period = 240
    n = period + 1
    phase = np.arange(n) / period
    two_pi = 2 * np.pi
    local_rot = np.broadcast_to(quat.IDENTITY, (n, sk.num_joints, 4)).copy()
    root_pos = np.broadcast_to(rig.stand_root, (n, 3)).copy()
    root_pos[:, 0] += 0.012 * np.sin(two_pi * phase)
    root_pos[:, 2] += 0.006 * np.sin(two_pi * 2 * phase + 0.7)
    root_pos[:, 1] -= 0.002 * (1 - np.cos(two_pi * 2 * phase))
    root_rot = quat.from_yaw(np.deg2rad(1.0) * np.sin(two_pi * phase + 1.3))
    local_rot[:, 0] = root_rot
    ankles, feet = _standing_feet(n, rig)
    _set_legs(rig, local_rot, root_pos, root_rot, ankles, feet, np.zeros((n, 2)))
    trunk_r = np.zeros((n, 3))
    trunk_r[:, 0] = -np.deg2rad(1.5) * np.sin(two_pi * phase)  # the chest lifts on the in-breath
    trunk_r[:, 2] = -np.deg2rad(0.6) * np.sin(two_pi * phase)  # balance against the sway
    _set_trunk_and_head(rig, local_rot, trunk_r)
    chest_pos, chest_rot = chain_world(sk, root_pos, root_rot, local_rot, _j(rig, "Spine1"))
    for hand in HANDS:
        target = chest_pos + quat.rotate(chest_rot, _neutral_wrist_chest(rig, hand))
        target[:, 2] += 0.01 * np.sin(two_pi * phase + (0.0 if hand == "left" else 1.0))
        _set_arm(rig, hand, local_rot, chest_pos, chest_rot, target, np.zeros(n), np.full(n, RELAXED_CURL_RAD))
    clip = Clip(sk, root_pos, quat.make_continuous(local_rot), FPS)
    whole = np.array([[0, n - 1]], dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    contacts = FootContacts(whole, whole.copy(), FPS, none, none.copy())
    return Locomotion(id="idle", clip=clip, loopable=True, contacts=contacts, speed_mps=0.0)


# -- the database ---------------------------------------------------------------------------------


def _split_clips(rig: _Rig, root_pos, local_rot, lengths) -> list[Clip]:
    """Consecutive clips from one batch (quaternion signs made continuous over the whole batch)."""
    local_rot = quat.make_continuous(local_rot)
    out, start = [], 0
    for n in lengths:
        out.append(Clip(rig.skeleton, root_pos[start : start + n], local_rot[start : start + n], FPS))
        start += n
    return out


def build_builtin_database() -> MotionDatabase:
    """Generate the built-in database (deterministic, well under 2 s). See the module docstring."""
    rig = _make_rig()
    designs = _action_designs(rig)
    two_rows, two_frames = _two_handed_rows(rig)
    # every standing pose of the database in one vectorised batch
    spec_list = [spec for specs in designs.values() for spec in specs]
    rows = [spec.rows() for spec in spec_list] + two_rows
    root_pos, local_rot, _, _ = _standing(rig, _Rows.concat(rows))
    clips = _split_clips(rig, root_pos, local_rot, [r.poses for r in rows])
    actions: dict[str, dict[str, Action]] = {h: {} for h in HANDS}
    i = 0
    for (hand, kind), specs in designs.items():
        examples = [
            ActionExample(clip=clip, apex_frame=int(spec.apex_frame), source=spec.label)
            for spec, clip in zip(specs, clips[i : i + len(specs)], strict=True)
        ]
        actions[hand][kind] = Action(id=kind, hand=hand, kind=kind, examples=examples)
        i += len(specs)
    left, right, both = (
        [c.slice(k * two_frames, (k + 1) * two_frames) for k in range(TWO_HANDED_SAMPLES)] for c in clips[i:]
    )
    two_handed = [TwoHandedSample(left=a, right=b, both=c) for a, b, c in zip(left, right, both, strict=True)]
    locomotion = {"idle": _idle(rig), "walk": _locomotion(rig, "walk", WALK), "run": _locomotion(rig, "run", RUN)}
    return MotionDatabase(
        name="builtin",
        skeleton=rig.skeleton,
        partition=_partition(rig),
        fps=FPS,
        locomotion=locomotion,
        actions=actions,
        two_handed=two_handed,
    )
