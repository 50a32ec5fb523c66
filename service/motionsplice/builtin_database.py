"""The built-in motion database, generated procedurally by this module (no capture involved).

`build_builtin_database()` returns a deterministic `MotionDatabase` (fixed seeds, no clock,
nothing cached on disk) for a 1.75 m, 31-joint rig with the CMU MotionBuilder joint names:

- locomotion `idle`, `walk` (1.3 m/s), `run` (3.0 m/s): one seamless cycle each at 60 fps.
  Frames 0..N-1 hold the cycle; frame N would be frame 0 moved by the cycle's root
  displacement `speed_mps * N / fps` along +Z (no duplicated seam frame). Feet are planted
  on footprints (flat, then rolling over the ball of the foot: the ToeBase joint stays fixed
  for the whole contact), the pelvis travels with bob, sway, yaw and list, legs are solved
  by analytic two-bone IK, the thorax counter-rotates and the arms swing opposite to the legs.
  Contacts come from the generator's own stance phases (ground truth).
- per hand: `reach` (52 examples: front, side, above and below the shoulder, favouring
  lateral and forward-lateral targets), `punch`, `knock`, `drink`. The hand position is the
  wrist (the `LeftHand` / `RightHand` joint). Each example starts and ends in the neutral
  standing pose; the hand moves with minimum-jerk timing, holds at the apex and returns.
  `apex_frame` is the first frame of the hold (for knocks, the first contact with the door).
  `action_targets(hand, action)` returns the wrist targets the apexes reach.
- `two_handed`: 64 samples (left arm only, right arm only, both) with a ground-truth trunk.

The trunk model (a hypothesis, not capture). A trunk moves to make the acting hands' targets
comfortably reachable: per pose, the trunk rotation r (a rotation vector in the pelvis frame,
spread over LowerBack/Spine/Spine1 in fixed shares) minimises

    sum over hands  a_h * excess_h(r)^2  +  sum_k stiffness_k * r_k^2,
    excess_h(r) = softplus(|target_h - shoulder_h(r)| - comfortable reach)

where a_h in [0, 1] is how far hand h has progressed into its action (0 at the neutral pose,
1 at the apex), solved by a few vectorised Gauss-Newton steps; each arm is then solved by
analytic IK to its target. Every trunk here (reaches, punches, two-handed samples, one hand or
two) comes from this one model, so the layered trunk interpolation (DESIGN.md Sec. 6) is tested
against a nonlinear ground truth rather than against a restatement of itself. Real people also
turn their heads and shift their weight, which this model ignores.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import quat
from ._procedural import (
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
from .body_partition import BodyPartition
from .clip import Clip
from .database import Action, ActionExample, Locomotion, MotionDatabase, TwoHandedSample
from .errors import RequestError
from .footsteps import FootContacts
from .skeleton import Skeleton

FPS = 60.0
HANDS = ("left", "right")
SIDE = {"left": 1.0, "right": -1.0}  # +X is the character's left

ELBOW_MAX_FLEX_RAD = np.deg2rad(150.0)
KNEE_MAX_FLEX_RAD = np.deg2rad(150.0)
COMFORT_FRACTION = 0.86  # comfortable reach: this share of the straight arm's length
REACH_FRACTION = 0.97  # reach apexes keep the elbow a little bent
PUNCH_FRACTION = 0.995  # punches end at (almost) full extension
TRUNK_STIFFNESS = np.array([0.035, 0.025, 0.06])  # flexion, twist, lateral bend (m^2 / rad^2)

# Neutral hanging arm: wrist relative to the shoulder joint, chest frame (left side; mirror X).
NEUTRAL_WRIST_FROM_SHOULDER = np.array([0.07, -0.54, 0.07])
# Elbow swivel hints in the chest frame (left side): the elbow points down, out and back.
NEUTRAL_ELBOW_HINT = np.array([0.45, -0.8, -0.35])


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


def _make_rig() -> _Rig:
    sk = build_skeleton(1.75)
    idx = {n: i for i, n in enumerate(sk.names)}
    rest = sk.rest_positions()
    lowest = min(rest[:, 1].min(), min(p[1] for p in sk.rest_end_positions().values()))  # rest root height = -lowest
    root_h = -lowest
    return _Rig(
        skeleton=sk,
        idx=idx,
        thigh=float(np.linalg.norm(sk.offsets[idx["LeftLeg"]])),
        shank=float(np.linalg.norm(sk.offsets[idx["LeftFoot"]])),
        upper_arm=float(np.linalg.norm(sk.offsets[idx["LeftForeArm"]])),
        forearm=float(np.linalg.norm(sk.offsets[idx["LeftHand"]])),
        stand_root=np.array([0.0, root_h - 0.006, 0.0]),  # knees a little soft
        ankle_height=float(root_h + rest[idx["LeftFoot"], 1]),
        toe_from_ankle=sk.offsets[idx["LeftToeBase"]].copy(),
    )


def _j(rig: _Rig, name: str) -> int:
    return rig.idx[name]


def _side_name(hand: str, left_name: str) -> str:
    if hand == "left":
        return left_name
    return left_name.replace("Left", "Right").replace("LThumb", "RThumb")


def _partition(rig: _Rig) -> BodyPartition:
    """The Fig. 2 partition of our own rig (joint names are ours, so no name matching needed)."""
    sk = rig.skeleton
    names = sk.names
    lower = [i for i, n in enumerate(names) if n == "Hips" or "Hip" in n or "Leg" in n or "Foot" in n or "Toe" in n]
    trunk = [sk.index(n) for n in ("LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head")]
    left = sk.descendants(sk.index("LeftShoulder"))
    right = sk.descendants(sk.index("RightShoulder"))
    return BodyPartition(
        lower=np.array(lower),
        trunk=np.array(trunk),
        left_arm=np.array(left),
        right_arm=np.array(right),
        pelvis=0,
        left_hand=sk.index("LeftHand"),
        right_hand=sk.index("RightHand"),
        left_foot=sk.index("LeftFoot"),
        right_foot=sk.index("RightFoot"),
        left_toe=sk.index("LeftToeBase"),
        right_toe=sk.index("RightToeBase"),
    )


# -- pose builders (all vectorised over poses P) ----------------------------------------------


def _set_legs(rig: _Rig, local_rot, root_pos, root_rot, ankles, foot_rot, toe_angle) -> np.ndarray:
    """Two-bone IK of both legs to ankle targets (P, 2, 3) with foot world rotations (P, 2, 4).

    Returns the ankle positions actually reached (P, 2, 3).
    """
    sk = rig.skeleton
    reached = np.empty_like(ankles)
    for k, hand in enumerate(HANDS):
        hip_j = _j(rig, "LHipJoint" if hand == "left" else "RHipJoint")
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


def _neutral_wrist_chest(rig: _Rig, hand: str) -> np.ndarray:
    """Neutral (hanging) wrist position in the chest (Spine1) frame."""
    sk = rig.skeleton
    side = SIDE[hand]
    shoulder = sk.offsets[_j(rig, _side_name(hand, "LeftShoulder"))] + sk.offsets[_j(rig, _side_name(hand, "LeftArm"))]
    return shoulder + NEUTRAL_WRIST_FROM_SHOULDER * np.array([side, 1.0, 1.0])


def _rest_shoulder_chest(rig: _Rig, hand: str) -> np.ndarray:
    sk = rig.skeleton
    return sk.offsets[_j(rig, _side_name(hand, "LeftShoulder"))] + sk.offsets[_j(rig, _side_name(hand, "LeftArm"))]


def _set_arm(
    rig: _Rig,
    hand: str,
    local_rot,
    chest_pos,
    chest_rot,
    wrist_target,
    elbow_hint_chest,
    hand_flex,
    finger_curl,
) -> np.ndarray:
    """Clavicle, then analytic arm IK to the wrist target (world), wrist flexion and finger curl.

    Returns the wrist positions reached (P, 3).
    """
    sk = rig.skeleton
    side = SIDE[hand]
    clav_j = _j(rig, _side_name(hand, "LeftShoulder"))
    arm_j = _j(rig, _side_name(hand, "LeftArm"))
    fore_j = _j(rig, _side_name(hand, "LeftForeArm"))
    hand_j = _j(rig, _side_name(hand, "LeftHand"))
    fing_j = _j(rig, _side_name(hand, "LeftFingerBase"))
    index_j = _j(rig, _side_name(hand, "LeftHandIndex1"))
    thumb_j = _j(rig, _side_name(hand, "LThumb"))
    target_chest = quat.rotate(quat.conj(chest_rot), wrist_target - chest_pos)
    clav = _clavicle_local(hand, target_chest - _rest_shoulder_chest(rig, hand))
    local_rot[:, clav_j] = clav
    clav_pos = chest_pos + quat.rotate(chest_rot, sk.offsets[clav_j])
    clav_world = quat.mul(chest_rot, clav)
    shoulder = clav_pos + quat.rotate(clav_world, sk.offsets[arm_j])
    pole = quat.rotate(chest_rot, elbow_hint_chest)
    u, f, flex, reached = two_bone_ik(shoulder, wrist_target, rig.upper_arm, rig.forearm, pole, ELBOW_MAX_FLEX_RAD)
    upper_world = frame_rotation([side, 0.0, 0.0], [0.0, 0.0, 1.0], u, f)
    local_rot[:, arm_j] = quat.mul(quat.conj(clav_world), upper_world)
    local_rot[:, fore_j] = axis_angle([0.0, -side, 0.0], flex)
    curl_axis = [0.0, 0.0, -side]  # flexes toward the palm (palm down in the T-pose)
    local_rot[:, hand_j] = axis_angle(curl_axis, hand_flex)
    local_rot[:, fing_j] = axis_angle(curl_axis, finger_curl)
    local_rot[:, index_j] = axis_angle(curl_axis, 0.8 * finger_curl)
    local_rot[:, thumb_j] = axis_angle(curl_axis, 0.4 * finger_curl)
    return reached


def _standing_lower_body(rig: _Rig, poses: int, local_rot) -> tuple[np.ndarray, np.ndarray]:
    """Root at the standing pose, feet flat beside each other, slightly turned out."""
    root_pos = np.broadcast_to(rig.stand_root, (poses, 3)).copy()
    root_rot = np.broadcast_to(quat.IDENTITY, (poses, 4)).copy()
    ankles = np.array([[0.1, rig.ankle_height, 0.0], [-0.1, rig.ankle_height, 0.0]])
    toe_out = np.deg2rad(7.0)
    feet = np.stack([quat.from_yaw(toe_out), quat.from_yaw(-toe_out)])
    _set_legs(
        rig,
        local_rot,
        root_pos,
        root_rot,
        np.broadcast_to(ankles, (poses, 2, 3)),
        np.broadcast_to(feet, (poses, 2, 4)),
        np.zeros((poses, 2)),
    )
    return root_pos, root_rot


def _set_trunk_and_head(rig: _Rig, local_rot, trunk_r, head_extra=None) -> None:
    """Trunk joints from the rotation vector; neck and head take back half of it (gaze stays level)."""
    local_rot[:, [_j(rig, n) for n in TRUNK_JOINTS]] = trunk_local_rotations(trunk_r)
    local_rot[:, _j(rig, "Neck")] = quat.IDENTITY
    counter = -0.25 * trunk_r
    local_rot[:, _j(rig, "Neck1")] = quat.from_rotvec(counter)
    head = counter if head_extra is None else counter + head_extra
    local_rot[:, _j(rig, "Head")] = quat.from_rotvec(head)


@dataclass
class _ArmProgram:
    """Per-frame description of one hand's part in a standing batch."""

    acting: bool  # False: the arm hangs neutral from the (possibly moving) chest
    target: np.ndarray | None = None  # (P, 3) world wrist targets when acting
    activity: np.ndarray | None = None  # (P,) engagement a_h in [0, 1] for the trunk model
    elbow_hint: np.ndarray | None = None  # (P, 3) chest-frame swivel hints
    hand_flex: np.ndarray | None = None  # (P,) wrist flexion, radians
    finger_curl: np.ndarray | None = None  # (P,) radians


def _relaxed_fingers(poses: int) -> np.ndarray:
    return np.full(poses, np.deg2rad(20.0))


def _hint_for(hand: str, hint_left: np.ndarray) -> np.ndarray:
    return np.asarray(hint_left) * np.array([SIDE[hand], 1.0, 1.0])


def _standing_batch(rig: _Rig, programs: dict[str, _ArmProgram], poses: int, head_extra=None):
    """Whole-body standing poses for both arms' programs: trunk model, then arm IK.

    Returns (root_pos, local_rot, reached wrists (P, 2, 3), trunk rotation vectors (P, 3)).
    """
    sk = rig.skeleton
    local_rot = np.broadcast_to(quat.IDENTITY, (poses, sk.num_joints, 4)).copy()
    root_pos, root_rot = _standing_lower_body(rig, poses, local_rot)
    shoulders = [_j(rig, _side_name(h, "LeftArm")) for h in HANDS]
    targets = np.zeros((poses, 2, 3))
    weights = np.zeros((poses, 2))
    for k, hand in enumerate(HANDS):
        prog = programs[hand]
        if prog.acting:
            targets[:, k] = prog.target
            weights[:, k] = prog.activity
    comfort = COMFORT_FRACTION * (rig.upper_arm + rig.forearm)
    trunk_r = solve_trunk(sk, root_pos, root_rot, targets, weights, shoulders, comfort, TRUNK_STIFFNESS)
    _set_trunk_and_head(rig, local_rot, trunk_r, head_extra)
    chest_pos, chest_rot = chain_world(sk, root_pos, root_rot, local_rot, _j(rig, "Spine1"))
    reached = np.empty((poses, 2, 3))
    for k, hand in enumerate(HANDS):
        prog = programs[hand]
        neutral_hint = np.broadcast_to(_hint_for(hand, NEUTRAL_ELBOW_HINT), (poses, 3))
        if prog.acting:
            target = prog.target
            hint = prog.elbow_hint if prog.elbow_hint is not None else neutral_hint
            flex = prog.hand_flex if prog.hand_flex is not None else np.zeros(poses)
            curl = prog.finger_curl if prog.finger_curl is not None else _relaxed_fingers(poses)
        else:
            target = chest_pos + quat.rotate(chest_rot, _neutral_wrist_chest(rig, hand))
            hint, flex, curl = neutral_hint, np.zeros(poses), _relaxed_fingers(poses)
        reached[:, k] = _set_arm(rig, hand, local_rot, chest_pos, chest_rot, target, hint, flex, curl)
    return root_pos, local_rot, reached, trunk_r


def _shoulder_for_target(rig: _Rig, hand: str, trunk_r, target) -> np.ndarray:
    """World shoulder-joint position for standing poses with trunk rotation, clavicle following target."""
    sk = rig.skeleton
    poses = trunk_r.shape[0]
    local_rot = np.broadcast_to(quat.IDENTITY, (poses, sk.num_joints, 4)).copy()
    root_pos = np.broadcast_to(rig.stand_root, (poses, 3))
    root_rot = np.broadcast_to(quat.IDENTITY, (poses, 4))
    local_rot[:, [_j(rig, n) for n in TRUNK_JOINTS]] = trunk_local_rotations(trunk_r)
    chest_pos, chest_rot = chain_world(sk, root_pos, root_rot, local_rot, _j(rig, "Spine1"))
    target_chest = quat.rotate(quat.conj(chest_rot), target - chest_pos)
    clav = _clavicle_local(hand, target_chest - _rest_shoulder_chest(rig, hand))
    clav_j = _j(rig, _side_name(hand, "LeftShoulder"))
    arm_j = _j(rig, _side_name(hand, "LeftArm"))
    clav_pos = chest_pos + quat.rotate(chest_rot, sk.offsets[clav_j])
    return clav_pos + quat.rotate(quat.mul(chest_rot, clav), sk.offsets[arm_j])


def _make_reachable(rig: _Rig, targets: np.ndarray, acting: np.ndarray, fraction: float, configs) -> np.ndarray:
    """Pull apex targets (S, 2, 3) in until the arm reaches them in every configuration.

    configs: list of (S, 2) activity arrays (which hands act); a target must be reachable with
    the trunk each configuration produces (the trunk of `both` helps each hand less).
    """
    sk = rig.skeleton
    samples = targets.shape[0]
    root_pos = np.broadcast_to(rig.stand_root, (samples, 3))
    root_rot = np.broadcast_to(quat.IDENTITY, (samples, 4))
    shoulders = [_j(rig, _side_name(h, "LeftArm")) for h in HANDS]
    comfort = COMFORT_FRACTION * (rig.upper_arm + rig.forearm)
    arm = rig.upper_arm + rig.forearm
    d_max = fraction * arm
    d_min = 1.1 * np.sqrt(
        rig.upper_arm**2 + rig.forearm**2 - 2 * rig.upper_arm * rig.forearm * np.cos(np.pi - ELBOW_MAX_FLEX_RAD)
    )
    targets = targets.copy()
    for _ in range(4):
        for weights in configs:
            trunk_r = solve_trunk(sk, root_pos, root_rot, targets, weights, shoulders, comfort, TRUNK_STIFFNESS)
            for k, hand in enumerate(HANDS):
                act = acting[:, k] & (weights[:, k] > 0)
                if not act.any():
                    continue
                sh = _shoulder_for_target(rig, hand, trunk_r[act], targets[act, k])
                v = targets[act, k] - sh
                d = np.linalg.norm(v, axis=-1, keepdims=True)
                targets[act, k] = sh + v / d * np.clip(d, d_min, d_max)
    return targets


# -- timing ---------------------------------------------------------------------------------------


def _frames(seconds: float) -> int:
    return max(round(seconds * FPS), 1)


def _there_and_back(lead_s: float, go_s: float, hold_s: float, back_s: float, tail_s: float):
    """Progress s(t) in [0, 1]: rest, minimum-jerk out, hold, minimum-jerk back, rest.

    Returns (s per frame, apex frame = first frame of the hold).
    """
    lead, go, hold, back, tail = (_frames(x) for x in (lead_s, go_s, hold_s, back_s, tail_s))
    s = np.concatenate(
        [
            np.zeros(lead),
            min_jerk(np.arange(go) / go),
            np.ones(hold),
            1.0 - min_jerk(np.arange(back) / back),
            np.zeros(tail + 1),
        ]
    )
    return s, lead + go


# -- actions ---------------------------------------------------------------------------------------


def _target_from_spherical(rig: _Rig, hand: str, azimuth_deg, elevation_deg, distance_m) -> np.ndarray:
    """World wrist targets around the hand's rest shoulder (standing pose at the origin, facing +Z).

    azimuth: from straight ahead (0) toward the hand's side (90 = lateral); elevation: up from
    the horizontal.
    """
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    side = SIDE[hand]
    direction = np.stack([side * np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=-1)
    shoulder = rig.stand_root + _rest_shoulder_chest(rig, hand) + rig.skeleton.rest_positions()[_j(rig, "Spine1")]
    return shoulder + np.asarray(distance_m)[..., None] * direction


def _reach_design(rig: _Rig, hand: str) -> np.ndarray:
    """Nominal reach targets: 6 azimuths x 4 elevations x 2 distances, jittered, plus 4 overhead."""
    rng = np.random.default_rng(7 if hand == "left" else 11)
    az_grid = np.array([-25.0, 10.0, 40.0, 65.0, 90.0, 110.0])
    el_grid = np.array([-45.0, -15.0, 15.0, 45.0])
    az, el = np.meshgrid(az_grid, el_grid, indexing="ij")
    az = np.repeat(az.ravel(), 2) + rng.uniform(-7, 7, az.size * 2)
    el = np.repeat(el.ravel(), 2) + rng.uniform(-6, 6, el.size * 2)
    # keep low targets out of the space behind the hip (the elbow swivel hint points there)
    az = np.where(el < -20, np.minimum(az, 92.0), az)
    dist = np.tile([0.40, 0.64], az_grid.size * el_grid.size) + rng.uniform(-0.04, 0.04, az.size)
    over_az = np.array([0.0, 35.0, 70.0, 100.0]) + rng.uniform(-5, 5, 4)
    over_el = np.full(4, 72.0) + rng.uniform(-5, 5, 4)
    over_d = np.array([0.5, 0.6, 0.52, 0.6])
    return _target_from_spherical(
        rig, hand, np.concatenate([az, over_az]), np.concatenate([el, over_el]), np.concatenate([dist, over_d])
    )


def _neutral_wrist_world(rig: _Rig, hand: str) -> np.ndarray:
    chest = rig.stand_root + rig.skeleton.rest_positions()[_j(rig, "Spine1")]
    return chest + _neutral_wrist_chest(rig, hand)


@dataclass
class _ExampleSpec:
    """One action example: per-frame wrist targets of the acting hand and its extras."""

    label: str
    target: np.ndarray  # (F, 3)
    activity: np.ndarray  # (F,)
    apex_frame: int
    apex_target: np.ndarray  # (3,)
    elbow_hint: np.ndarray  # (F, 3) chest frame
    hand_flex: np.ndarray  # (F,)
    finger_curl: np.ndarray  # (F,)
    head_extra: np.ndarray | None = None  # (F, 3) rotation vectors added at the head


def _hint_track(hand: str, action_hint_left, s: np.ndarray) -> np.ndarray:
    """Swivel hint blending from the neutral hint to the action's as the action progresses."""
    a = _hint_for(hand, NEUTRAL_ELBOW_HINT)
    b = _hint_for(hand, normalized(np.asarray(action_hint_left, dtype=float)))
    return normalized(a[None] * (1 - s[:, None]) + b[None] * s[:, None])


def _reach_spec(rig: _Rig, hand: str, number: int, target: np.ndarray) -> _ExampleSpec:
    start = _neutral_wrist_world(rig, hand)
    dist = float(np.linalg.norm(target - start))
    go = 0.55 + 0.55 * dist
    s, apex = _there_and_back(0.15, go, 0.3, 1.1 * go, 0.15)
    bulge = np.array([0.0, 0.0, 0.08])  # hands travel a little in front of the straight line
    path = start + s[:, None] * (target - start) + np.sin(np.pi * s)[:, None] * bulge
    frames = s.size
    return _ExampleSpec(
        label=f"builtin:reach:{hand}:{number:02d}",
        target=path,
        activity=s,
        apex_frame=apex,
        apex_target=target,
        elbow_hint=_hint_track(hand, NEUTRAL_ELBOW_HINT, s),
        hand_flex=np.deg2rad(-10.0) * s,  # wrist extends a little as the hand opens
        finger_curl=np.deg2rad(20.0) * (1 - 0.7 * s) + np.zeros(frames),
    )


def _punch_design(rig: _Rig, hand: str) -> np.ndarray:
    az = np.array([-12.0, -5.0, -8.0, 25.0, 5.0])  # slightly inward (toward the midline), one hook-ish
    el = np.array([5.0, -12.0, -28.0, 0.0, 18.0])
    return _target_from_spherical(rig, hand, az, el, np.full(az.size, 0.75))


def _guard_world(rig: _Rig, hand: str) -> np.ndarray:
    chest = rig.stand_root + rig.skeleton.rest_positions()[_j(rig, "Spine1")]
    offset = np.array([-0.08, -0.2, 0.24]) * np.array([SIDE[hand], 1.0, 1.0])
    return chest + _rest_shoulder_chest(rig, hand) + offset


def _punch_spec(rig: _Rig, hand: str, number: int, target: np.ndarray) -> _ExampleSpec:
    neutral, guard = _neutral_wrist_world(rig, hand), _guard_world(rig, hand)
    n = {
        k: _frames(v)
        for k, v in dict(
            lead=0.1, up=0.45, ready=0.15, strike=0.15, hit=0.05, retract=0.25, guard=0.1, down=0.5, tail=0.1
        ).items()
    }
    up = min_jerk(np.arange(n["up"]) / n["up"])
    strike = min_jerk(np.arange(n["strike"]) / n["strike"])
    retract = 1 - min_jerk(np.arange(n["retract"]) / n["retract"])
    down = 1 - min_jerk(np.arange(n["down"]) / n["down"])
    # two progress tracks: g (neutral -> guard) and x (guard -> target)
    g = np.concatenate(
        [
            np.zeros(n["lead"]),
            up,
            np.ones(n["ready"] + n["strike"] + n["hit"] + n["retract"] + n["guard"]),
            down,
            np.zeros(n["tail"] + 1),
        ]
    )
    x = np.concatenate(
        [
            np.zeros(n["lead"] + n["up"] + n["ready"]),
            strike,
            np.ones(n["hit"]),
            retract,
            np.zeros(n["guard"] + n["down"] + n["tail"] + 1),
        ]
    )
    path = neutral + g[:, None] * (guard - neutral) + x[:, None] * (target - guard)
    apex = n["lead"] + n["up"] + n["ready"] + n["strike"]
    fist = np.deg2rad(20.0) + g * np.deg2rad(70.0)
    return _ExampleSpec(
        label=f"builtin:punch:{hand}:{number:02d}",
        target=path,
        activity=g,
        apex_frame=apex,
        apex_target=target,
        elbow_hint=_hint_track(hand, [0.35, -0.9, -0.2], g),
        hand_flex=np.zeros(g.size),
        finger_curl=fist,
    )


def _knock_design(rig: _Rig, hand: str) -> tuple[np.ndarray, np.ndarray]:
    """Door contact points and the door's normal (pointing at the character)."""
    side = SIDE[hand]
    chest = rig.stand_root + rig.skeleton.rest_positions()[_j(rig, "Spine1")]
    sh = chest + _rest_shoulder_chest(rig, hand)
    points = np.array(
        [
            sh + np.array([-0.1 * side, 0.05, 0.46]),
            sh + np.array([0.0, -0.12, 0.44]),
            sh + np.array([0.44 * side, 0.0, 0.16]),
            sh + np.array([0.3 * side, 0.1, 0.36]),
        ]
    )
    normals = np.array([[0, 0, -1.0], [0, 0, -1.0], [-side, 0, 0], normalized(np.array([-side, 0, -1.0]))])
    return points, normals


def _knock_spec(rig: _Rig, hand: str, number: int, target: np.ndarray, normal: np.ndarray) -> _ExampleSpec:
    start = _neutral_wrist_world(rig, hand)
    back = 0.06  # knuckles pull 6 cm back between knocks
    ready = target + back * normal
    s, _ = _there_and_back(0.15, 0.9, 0.0, 0.9, 0.15)
    n_lead, n_go = _frames(0.15), _frames(0.9)
    knocks, freq = 3, 3.0
    n_knock = _frames(knocks / freq)
    t = np.arange(n_knock) / FPS
    gap = back * (0.5 + 0.5 * np.cos(2 * np.pi * freq * t))  # 0 = touching the door
    approach = start + s[: n_lead + n_go, None] * (ready - start)
    knocking = target + gap[:, None] * normal
    ret = s[n_lead + n_go :]
    returning = start + ret[:, None] * (ready - start)
    path = np.concatenate([approach, knocking, returning])
    activity = np.concatenate([s[: n_lead + n_go], np.ones(n_knock), ret])
    apex = n_lead + n_go + _frames(0.5 / freq)
    return _ExampleSpec(
        label=f"builtin:knock:{hand}:{number:02d}",
        target=path,
        activity=activity,
        apex_frame=apex,
        apex_target=target,
        elbow_hint=_hint_track(hand, [0.5, -0.8, -0.2], activity),
        hand_flex=np.zeros(path.shape[0]),
        finger_curl=np.deg2rad(20.0) + activity * np.deg2rad(65.0),
    )


def _drink_design(rig: _Rig, hand: str) -> np.ndarray:
    side = SIDE[hand]
    head = rig.stand_root + rig.skeleton.rest_positions()[_j(rig, "Head")]
    mouth = head + np.array([0.0, 0.06, 0.1])
    # the wrist sits below and in front of the mouth, holding a bottle
    offsets = np.array([[0.04, -0.12, 0.08], [0.06, -0.13, 0.1], [0.02, -0.11, 0.09]]) * np.array([side, 1, 1])
    return mouth + offsets


def _drink_spec(rig: _Rig, hand: str, number: int, target: np.ndarray) -> _ExampleSpec:
    start = _neutral_wrist_world(rig, hand)
    s, apex = _there_and_back(0.15, 0.9 + 0.05 * number, 1.2, 1.0, 0.15)
    bulge = np.array([0.0, 0.0, 0.1])
    path = start + s[:, None] * (target - start) + np.sin(np.pi * s)[:, None] * bulge
    tilt = np.clip((s - 0.8) / 0.2, 0, 1)  # head tips back and the bottle up near the mouth
    head = np.zeros((s.size, 3))
    head[:, 0] = -np.deg2rad(18.0) * min_jerk(tilt)
    return _ExampleSpec(
        label=f"builtin:drink:{hand}:{number:02d}",
        target=path,
        activity=s,
        apex_frame=apex,
        apex_target=target,
        elbow_hint=_hint_track(hand, [0.8, -0.6, 0.0], s),
        hand_flex=-np.deg2rad(30.0) * min_jerk(tilt),
        finger_curl=np.deg2rad(20.0) + s * np.deg2rad(50.0),
        head_extra=head,
    )


def _reachable_apexes(rig: _Rig, hand: str, targets: np.ndarray, fraction: float) -> np.ndarray:
    k = HANDS.index(hand)
    full = np.zeros((targets.shape[0], 2, 3))
    full[:, k] = targets
    acting = np.zeros((targets.shape[0], 2), dtype=bool)
    acting[:, k] = True
    return _make_reachable(rig, full, acting, fraction, [acting.astype(float)])[:, k]


@lru_cache(maxsize=1)
def _rig() -> _Rig:
    return _make_rig()


def _action_designs(rig: _Rig, hand: str) -> dict[str, list[_ExampleSpec]]:
    reach = _reachable_apexes(rig, hand, _reach_design(rig, hand), REACH_FRACTION)
    punch = _reachable_apexes(rig, hand, _punch_design(rig, hand), PUNCH_FRACTION)
    knock_pts, knock_normals = _knock_design(rig, hand)
    knock = _reachable_apexes(rig, hand, knock_pts, REACH_FRACTION)
    drink = _reachable_apexes(rig, hand, _drink_design(rig, hand), REACH_FRACTION)
    return {
        "reach": [_reach_spec(rig, hand, i, t) for i, t in enumerate(reach)],
        "punch": [_punch_spec(rig, hand, i, t) for i, t in enumerate(punch)],
        "knock": [
            _knock_spec(rig, hand, i, t, nrm) for i, (t, nrm) in enumerate(zip(knock, knock_normals, strict=True))
        ],
        "drink": [_drink_spec(rig, hand, i, t) for i, t in enumerate(drink)],
    }


def action_targets(hand: str, action: str) -> np.ndarray:
    """(N, 3) world wrist targets that the built-in examples of `action` reach at their apex frames.

    The examples stand at the origin facing +Z, so world = character frame.
    """
    if hand not in HANDS:
        raise RequestError(f"hand must be 'left' or 'right', got {hand!r}")
    designs = _action_designs(_rig(), hand)
    if action not in designs:
        raise RequestError(f"no built-in action {action!r}; known: {sorted(designs)}")
    return np.array([spec.apex_target for spec in designs[action]])


def _build_examples(rig: _Rig, hand: str, specs: list[_ExampleSpec]) -> list[ActionExample]:
    """All examples of one hand in one vectorised batch (frames concatenated), then split."""
    lengths = [spec.target.shape[0] for spec in specs]
    poses = sum(lengths)
    other = "right" if hand == "left" else "left"
    cat = lambda name: np.concatenate([getattr(spec, name) for spec in specs])  # noqa: E731
    head = np.concatenate(
        [
            spec.head_extra if spec.head_extra is not None else np.zeros((n, 3))
            for spec, n in zip(specs, lengths, strict=True)
        ]
    )
    programs = {
        hand: _ArmProgram(
            True, cat("target"), cat("activity"), cat("elbow_hint"), cat("hand_flex"), cat("finger_curl")
        ),
        other: _ArmProgram(False),
    }
    root_pos, local_rot, _, _ = _standing_batch(rig, programs, poses, head)
    out, start = [], 0
    for spec, n in zip(specs, lengths, strict=True):
        clip = Clip(rig.skeleton, root_pos[start : start + n], quat.make_continuous(local_rot[start : start + n]), FPS)
        out.append(ActionExample(clip=clip, apex_frame=int(spec.apex_frame), source=spec.label))
        start += n
    return out


# -- two-handed samples with a ground-truth trunk -----------------------------------------------


TWO_HANDED_SAMPLES = 64


def _two_handed(rig: _Rig) -> list[TwoHandedSample]:
    rng = np.random.default_rng(2024)
    count = TWO_HANDED_SAMPLES
    targets = np.zeros((count, 2, 3))
    for k, hand in enumerate(HANDS):
        az = rng.uniform(-25.0, 110.0, count)
        el = rng.uniform(-45.0, 70.0, count)
        az = np.where(el < -20, np.minimum(az, 92.0), az)
        dist = rng.uniform(0.38, 0.68, count)
        targets[:, k] = _target_from_spherical(rig, hand, az, el, dist)
    acting = np.ones((count, 2), dtype=bool)
    configs = [np.array([[1.0, 0.0]] * count), np.array([[0.0, 1.0]] * count), np.ones((count, 2))]
    targets = _make_reachable(rig, targets, acting, REACH_FRACTION, configs)
    s, _ = _there_and_back(0.1, 0.7, 0.25, 0.0, 0.0)
    s = s[: np.argmax(s >= 1.0) + _frames(0.25)]  # rest, reach, hold (no return)
    frames = s.size
    starts = np.stack([_neutral_wrist_world(rig, h) for h in HANDS])
    bulge = np.array([0.0, 0.0, 0.08])
    # paths (count, frames, 2, 3) flattened to poses
    paths = starts[None, None] + s[None, :, None, None] * (targets[:, None] - starts[None, None])
    paths = paths + np.sin(np.pi * s)[None, :, None, None] * bulge
    flat = paths.reshape(count * frames, 2, 3)
    activity = np.tile(s, count)
    clips = {}
    for config in ("left", "right", "both"):
        programs = {}
        for k, hand in enumerate(HANDS):
            if config in (hand, "both"):
                programs[hand] = _ArmProgram(
                    True,
                    flat[:, k],
                    activity,
                    np.broadcast_to(_hint_for(hand, NEUTRAL_ELBOW_HINT), (flat.shape[0], 3)),
                    np.deg2rad(-10.0) * activity,
                    np.deg2rad(20.0) * (1 - 0.7 * activity),
                )
            else:
                programs[hand] = _ArmProgram(False)
        root_pos, local_rot, _, _ = _standing_batch(rig, programs, flat.shape[0])
        clips[config] = (root_pos.reshape(count, frames, 3), local_rot.reshape(count, frames, -1, 4))
    samples = []
    for i in range(count):
        made = {c: Clip(rig.skeleton, clips[c][0][i], quat.make_continuous(clips[c][1][i]), FPS) for c in clips}
        samples.append(TwoHandedSample(left=made["left"], right=made["right"], both=made["both"]))
    return samples


# -- locomotion -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Gait:
    frames: int  # cycle length at 60 fps
    speed: float  # m/s along +Z
    duty: float  # share of the cycle a foot is on the ground
    flat_share: float  # share of the contact with the foot flat (then it rolls over the ball)
    heel_off_deg: float  # foot pitch at toe-off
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


WALK = _Gait(
    frames=64,
    speed=1.3,
    duty=0.61,
    flat_share=0.55,
    heel_off_deg=38.0,
    lift_m=0.07,
    lift_peak=0.8,
    ankle_lead_m=0.22,
    step_half_width=0.085,
    bob_m=0.018,
    bob_high_at_midstance=True,
    sway_m=0.018,
    pelvis_yaw_deg=5.0,
    pelvis_list_deg=3.5,
    lean_deg=3.0,
    thorax_twist_deg=9.0,
    arm_swing_deg=16.0,
    arm_forward_deg=4.0,
    elbow_deg=12.0,
    elbow_swing_deg=14.0,
    toe_up_deg=12.0,
)
RUN = _Gait(
    frames=42,
    speed=3.0,
    duty=0.36,
    flat_share=0.6,
    heel_off_deg=30.0,
    lift_m=0.2,
    lift_peak=0.6,
    ankle_lead_m=0.2,
    step_half_width=0.05,
    bob_m=0.035,
    bob_high_at_midstance=False,
    sway_m=0.01,
    pelvis_yaw_deg=8.0,
    pelvis_list_deg=4.0,
    lean_deg=9.0,
    thorax_twist_deg=14.0,
    arm_swing_deg=30.0,
    arm_forward_deg=12.0,
    elbow_deg=70.0,
    elbow_swing_deg=20.0,
    toe_up_deg=10.0,
)


def _contact_intervals(mask: np.ndarray) -> np.ndarray:
    """Runs of True in a boolean frame mask as (N, 2) inclusive [first, last] frame pairs."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges.reshape(-1, 2) - np.array([0, 1])


def _foot_track(rig: _Rig, gait: _Gait, phase: np.ndarray, foot: int):
    """Ankle position (F, 3), foot world rotation (F, 4), toe angle (F,), contact mask (F,) of one foot."""
    side = 1.0 if foot == 0 else -1.0
    cycle_s = gait.frames / FPS
    stride = gait.speed * cycle_s
    offset = 0.0 if foot == 0 else 0.5
    local = phase - offset
    cycle_index = np.floor(local)
    u = local - cycle_index  # foot phase: 0 = contact
    yaw = quat.from_yaw(side * np.deg2rad(6.0))
    yaw_q = np.broadcast_to(yaw, (u.size, 4))
    flat_end = gait.duty * gait.flat_share
    roll_s = (gait.duty - flat_end) * cycle_s
    swing_s = (1.0 - gait.duty) * cycle_s
    theta_off = np.deg2rad(gait.heel_off_deg)
    toe_rest = quat.rotate(yaw, rig.toe_from_ankle)  # ball of the foot relative to the ankle, flat

    def footprint_ankle(index):
        z = stride * (index + offset) + gait.ankle_lead_m
        return np.stack([np.full_like(z, side * gait.step_half_width), np.full_like(z, rig.ankle_height), z], -1)

    def rolled_ankle(index, theta):
        toe = footprint_ankle(index) + toe_rest
        pitch = axis_angle([1.0, 0.0, 0.0], theta)
        rot = quat.mul(yaw_q[: np.size(theta)], pitch)
        return toe + quat.rotate(rot, -rig.toe_from_ankle), rot

    ankle = np.empty((u.size, 3))
    rot = np.empty((u.size, 4))
    toe = np.zeros(u.size)
    flat = u < flat_end
    ankle[flat] = footprint_ankle(cycle_index[flat])
    rot[flat] = yaw
    roll = (u >= flat_end) & (u < gait.duty)
    w = (u[roll] - flat_end) / (gait.duty - flat_end)
    theta = theta_off * w**2
    ankle[roll], rot[roll] = rolled_ankle(cycle_index[roll], theta)
    toe[roll] = -theta
    swing = u >= gait.duty
    w = (u[swing] - gait.duty) / (1.0 - gait.duty)
    idx = cycle_index[swing]
    # velocity at toe-off (m per unit swing progress), from the roll's pivot, to continue smoothly
    dtheta_dt = 2.0 * theta_off / roll_s
    eps = 1e-5
    a0, _ = rolled_ankle(idx, np.full(idx.size, theta_off))
    a_prev, _ = rolled_ankle(idx, np.full(idx.size, theta_off - eps))
    v0 = (a0 - a_prev) / eps * dtheta_dt * swing_s
    a1 = footprint_ankle(idx + 1)
    ankle_sw = hermite(a0, v0, a1, 0.0, w[:, None])
    ankle_sw[:, 0] = side * gait.step_half_width
    ankle_sw[:, 1] += gait.lift_m * np.sin(np.pi * w**gait.lift_peak) ** 2
    ankle[swing] = ankle_sw
    pitch = hermite(theta_off, dtheta_dt * swing_s, 0.0, 0.0, w)
    pitch -= np.deg2rad(gait.toe_up_deg) * 4.0 * np.sin(np.pi * w) ** 2 * w
    rot[swing] = quat.mul(yaw_q[: w.size], axis_angle([1.0, 0.0, 0.0], pitch))
    toe[swing] = hermite(-theta_off, -dtheta_dt * swing_s, 0.0, 0.0, np.minimum(w * 1.6, 1.0))
    return ankle, rot, toe, u < gait.duty


def _locomotion(rig: _Rig, name: str, gait: _Gait) -> Locomotion:
    sk = rig.skeleton
    n = gait.frames
    phase = np.arange(n) / n
    cycle_s = n / FPS
    two_pi = 2 * np.pi
    ankles, feet, toes, contacts = zip(*(_foot_track(rig, gait, phase, f) for f in (0, 1)), strict=True)
    ankles = np.stack(ankles, 1)
    feet = np.stack(feet, 1)
    toes = np.stack(toes, 1)
    # pelvis: forward travel, sway toward the stance leg, yaw with the swinging leg, list
    mid_left = gait.duty / 2.0
    yaw = -np.deg2rad(gait.pelvis_yaw_deg) * np.cos(two_pi * phase)
    list_ = np.deg2rad(gait.pelvis_list_deg) * np.cos(two_pi * (phase - mid_left))
    root_rot = quat.mul(quat.from_yaw(yaw), axis_angle([0.0, 0.0, 1.0], list_))
    root_pos = np.zeros((n, 3))
    root_pos[:, 0] = gait.sway_m * np.cos(two_pi * (phase - mid_left))
    root_pos[:, 2] = gait.speed * cycle_s * phase
    bob = np.cos(2 * two_pi * (phase - mid_left))
    bob = gait.bob_m * (bob if gait.bob_high_at_midstance else -bob)
    # highest pelvis the legs allow (knee at most 98.5% straight), then the bob below it
    leg_max = 0.985 * (rig.thigh + rig.shank)
    allowed = np.inf
    for k, (hip_name, thigh_name) in enumerate((("LHipJoint", "LeftUpLeg"), ("RHipJoint", "RightUpLeg"))):
        hip_off = sk.offsets[_j(rig, hip_name)] + sk.offsets[_j(rig, thigh_name)]
        hip_rel = quat.rotate(root_rot, hip_off)
        horiz = np.linalg.norm((root_pos + hip_rel - ankles[:, k])[:, [0, 2]], axis=-1)
        allowed = np.minimum(
            allowed, ankles[:, k, 1] - hip_rel[:, 1] + np.sqrt(leg_max**2 - np.minimum(horiz, leg_max) ** 2)
        )
    mean_height = min(float(np.min(allowed - bob)), rig.stand_root[1])
    root_pos[:, 1] = mean_height + bob

    local_rot = np.broadcast_to(quat.IDENTITY, (n, sk.num_joints, 4)).copy()
    local_rot[:, 0] = root_rot
    _set_legs(rig, local_rot, root_pos, root_rot, ankles, feet, toes)
    # trunk: forward lean, thorax counter-rotation against the pelvis
    trunk_r = np.zeros((n, 3))
    trunk_r[:, 0] = np.deg2rad(gait.lean_deg)
    trunk_r[:, 1] = np.deg2rad(gait.thorax_twist_deg) * np.cos(two_pi * phase)
    trunk_r[:, 2] = -0.5 * list_
    _set_trunk_and_head(rig, local_rot, trunk_r)
    local_rot[:, _j(rig, "Head")] = quat.mul(local_rot[:, _j(rig, "Head")], quat.from_yaw(-0.5 * yaw))
    _set_swinging_arms(rig, local_rot, phase, gait)
    clip = Clip(sk, root_pos, quat.make_continuous(local_rot), FPS)
    foot_contacts = FootContacts(left=_contact_intervals(contacts[0]), right=_contact_intervals(contacts[1]), fps=FPS)
    return Locomotion(id=name, clip=clip, loopable=True, contacts=foot_contacts, speed_mps=gait.speed)


@lru_cache(maxsize=1)
def _neutral_arm_locals() -> dict[str, np.ndarray]:
    """Local rotations of each arm's joints in the neutral standing pose (from the same arm IK)."""
    rig = _rig()
    programs = {h: _ArmProgram(False) for h in HANDS}
    _, local_rot, _, _ = _standing_batch(rig, programs, 1)
    return {name: local_rot[0, rig.idx[name]].copy() for name in rig.skeleton.names}


def _set_swinging_arms(rig: _Rig, local_rot, phase: np.ndarray, gait: _Gait) -> None:
    """Arms swing about the shoulder opposite to the same-side leg, elbows flexing as they come forward."""
    neutral = _neutral_arm_locals()
    for hand in HANDS:
        side = SIDE[hand]
        leg_sign = 1.0 if hand == "left" else -1.0  # left leg forward at phase 0 -> left arm back
        swing = np.deg2rad(gait.arm_forward_deg) - leg_sign * np.deg2rad(gait.arm_swing_deg) * np.cos(2 * np.pi * phase)
        forward_share = 0.5 - 0.5 * leg_sign * np.cos(2 * np.pi * phase)
        for name in ("LeftShoulder", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"):
            local_rot[:, _j(rig, _side_name(hand, name))] = neutral[_side_name(hand, name)]
        arm_j = _j(rig, _side_name(hand, "LeftArm"))
        local_rot[:, arm_j] = quat.mul(axis_angle([-1.0, 0.0, 0.0], swing), neutral[_side_name(hand, "LeftArm")])
        fore_j = _j(rig, _side_name(hand, "LeftForeArm"))
        extra = np.deg2rad(gait.elbow_deg) + np.deg2rad(gait.elbow_swing_deg) * forward_share
        local_rot[:, fore_j] = quat.mul(neutral[_side_name(hand, "LeftForeArm")], axis_angle([0.0, -side, 0.0], extra))


def _idle(rig: _Rig) -> Locomotion:
    """Quiet standing: breathing (4 s), a slow sway over the planted feet, arms hanging."""
    sk = rig.skeleton
    n = 240
    phase = np.arange(n) / n
    two_pi = 2 * np.pi
    programs = {h: _ArmProgram(False) for h in HANDS}
    local_rot = np.broadcast_to(quat.IDENTITY, (n, sk.num_joints, 4)).copy()
    root_pos = np.broadcast_to(rig.stand_root, (n, 3)).copy()
    root_pos[:, 0] += 0.012 * np.sin(two_pi * phase)
    root_pos[:, 2] += 0.006 * np.sin(two_pi * 2 * phase + 0.7)
    root_pos[:, 1] -= 0.002 * (1 - np.cos(two_pi * 2 * phase))
    root_rot = quat.from_yaw(np.deg2rad(1.0) * np.sin(two_pi * phase + 1.3))
    ankles = np.broadcast_to(np.array([[0.1, rig.ankle_height, 0.0], [-0.1, rig.ankle_height, 0.0]]), (n, 2, 3))
    toe_out = np.deg2rad(7.0)
    feet = np.broadcast_to(np.stack([quat.from_yaw(toe_out), quat.from_yaw(-toe_out)]), (n, 2, 4))
    local_rot[:, 0] = root_rot
    _set_legs(rig, local_rot, root_pos, root_rot, ankles, feet, np.zeros((n, 2)))
    trunk_r = np.zeros((n, 3))
    trunk_r[:, 0] = -np.deg2rad(1.5) * np.sin(two_pi * phase)  # chest lifts on the in-breath
    trunk_r[:, 2] = -0.6 * np.deg2rad(1.0) * np.sin(two_pi * phase)  # balance against the sway
    _set_trunk_and_head(rig, local_rot, trunk_r)
    chest_pos, chest_rot = chain_world(sk, root_pos, root_rot, local_rot, _j(rig, "Spine1"))
    for hand in HANDS:
        target = chest_pos + quat.rotate(chest_rot, _neutral_wrist_chest(rig, hand))
        target[:, 2] += 0.01 * np.sin(two_pi * phase + (0.0 if hand == "left" else 1.0))
        hint = np.broadcast_to(_hint_for(hand, NEUTRAL_ELBOW_HINT), (n, 3))
        _set_arm(rig, hand, local_rot, chest_pos, chest_rot, target, hint, np.zeros(n), _relaxed_fingers(n))
    del programs
    clip = Clip(sk, root_pos, quat.make_continuous(local_rot), FPS)
    both = np.array([[0, n - 1]])
    return Locomotion(id="idle", clip=clip, loopable=True, contacts=FootContacts(both, both.copy(), FPS), speed_mps=0.0)


# -- the database ---------------------------------------------------------------------------------


def build_builtin_database() -> MotionDatabase:
    """Generate the built-in database (deterministic, well under 2 s). See the module docstring."""
    rig = _rig()
    locomotion = {
        "idle": _idle(rig),
        "walk": _locomotion(rig, "walk", WALK),
        "run": _locomotion(rig, "run", RUN),
    }
    actions: dict[str, dict[str, Action]] = {}
    for hand in HANDS:
        designs = _action_designs(rig, hand)
        actions[hand] = {
            kind: Action(id=kind, hand=hand, kind=kind, examples=_build_examples(rig, hand, specs))
            for kind, specs in designs.items()
        }
    return MotionDatabase(
        name="builtin",
        skeleton=rig.skeleton,
        partition=_partition(rig),
        fps=FPS,
        locomotion=locomotion,
        actions=actions,
        two_handed=_two_handed(rig),
    )
