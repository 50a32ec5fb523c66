"""Pose builders shared by every generated clip: legs and arms by the core's two-bone IK, hands
placed by the palm, trunk and head rotations. Everything broadcasts over a leading pose axis P
(all frames of all examples flattened); loops run over sides and joints only.
"""

from __future__ import annotations

import numpy as np

from motionsplice.core import quat
from motionsplice.core.kinematics import forward_kinematics, two_bone_ik
from motionsplice.data.builtin.curves import smooth_positive
from motionsplice.data.builtin.rig import HANDS, SIDE, Rig, mirror_x
from motionsplice.data.builtin.trunk import TRUNK_JOINTS, trunk_local_rotations

KNEE_MAX_FLEX_RAD = np.deg2rad(150.0)
ELBOW_MAX_FLEX_RAD = np.deg2rad(150.0)
_BEND0 = np.deg2rad(20.0)  # the hinge's starting flexion for the IK (defines the hinge plane)
X_AXIS = np.array([1.0, 0.0, 0.0])
Z_AXIS = np.array([0.0, 0.0, 1.0])

# Neutral hanging arm: wrist relative to the shoulder joint, chest frame (left side; mirror X).
NEUTRAL_WRIST_FROM_SHOULDER = np.array([0.04, -0.545, 0.07])  # elbow ~15 deg, close to the body
NEUTRAL_HAND_FLEX_RAD = np.deg2rad(8.0)  # a relaxed hand hangs a little flexed toward the palm
RELAXED_CURL_RAD = np.deg2rad(22.0)
# Elbow swivel hint in the chest frame (left side): the elbow points down and back ...
ELBOW_HINT = np.array([0.12, -0.75, -0.65])
# ... and turns out and forward as the hand rises above the shoulder.
ELBOW_HINT_RAISED = np.array([0.9, 0.0, 0.5])
# a relaxed stance, not a soldier's: the left foot a little ahead, the feet turned out unevenly
STANDING_ANKLES = np.array([[0.095, 0.0, 0.03], [-0.105, 0.0, -0.02]])  # (x, -, z) left, right
STANDING_TOE_OUT_RAD = np.deg2rad([6.0, 11.0])


def axis_angle(axis, angle) -> np.ndarray:
    """Quaternions for rotations by `angle` (radians, any shape) about one fixed unit axis."""
    angle = np.asarray(angle, dtype=float)
    return quat.from_rotvec(angle[..., None] * np.asarray(axis, dtype=float))


def normalized(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def identity_pose(rig: Rig, poses: int) -> np.ndarray:
    return np.broadcast_to(quat.IDENTITY, (poses, rig.skeleton.num_joints, 4)).copy()


def chain_world(
    rig: Rig, root_pos: np.ndarray, root_rot: np.ndarray, local_rot: np.ndarray, joint: int
) -> tuple[np.ndarray, np.ndarray]:
    """World (position, rotation) of one joint for P poses: the core's forward kinematics run on
    the chain from the root to that joint only (a handful of joints instead of 31)."""
    sk = rig.skeleton
    chain = sk.chain(joint)
    if chain[0] != 0:
        chain = [0, *chain]
    local = np.array(local_rot[:, chain], dtype=float, copy=True)
    local[:, 0] = root_rot
    parents = np.arange(-1, len(chain) - 1)
    root = np.broadcast_to(np.asarray(root_pos, dtype=float), (local.shape[0], 3))
    pos, rot = forward_kinematics(parents, root, local, sk.offsets[chain])
    return pos[:, -1], rot[:, -1]


def hand_local(hand: str, supination: np.ndarray, flexion: np.ndarray, radial: np.ndarray) -> np.ndarray:
    """Wrist local rotations: forearm twist (supination > 0 turns the palm up from the T-pose's palm
    down), then flexion toward the palm, then radial deviation (toward the thumb). Radians."""
    side = SIDE[hand]
    twist = axis_angle([-1.0, 0.0, 0.0], supination)
    flex = axis_angle([0.0, 0.0, -side], flexion)
    dev = axis_angle([0.0, -side, 0.0], radial)
    return quat.mul(twist, quat.mul(flex, dev))


# -- legs -----------------------------------------------------------------------------------------


def set_legs(
    rig: Rig,
    local_rot: np.ndarray,
    root_pos: np.ndarray,
    root_rot: np.ndarray,
    ankles: np.ndarray,
    foot_rot: np.ndarray,
    toe_angle: np.ndarray,
    knee_pole: np.ndarray | None = None,
) -> np.ndarray:
    """Both legs by two-bone IK to ankle targets (P, 2, 3) with foot world rotations (P, 2, 4) and
    toe (ToeBase) flexion (P, 2); the knees point toward knee_pole (P, 2, 3, world directions;
    default: where the feet point).

    Writes the leg joints into local_rot (P, J, 4); returns the ankle positions reached (P, 2, 3).
    """
    sk = rig.skeleton
    poses = local_rot.shape[0]
    root_pos = np.broadcast_to(np.asarray(root_pos, dtype=float), (poses, 3))
    root_rot = np.broadcast_to(np.asarray(root_rot, dtype=float), (poses, 4))
    reached = np.empty((poses, 2, 3))
    bend0 = axis_angle(X_AXIS, np.full(poses, _BEND0))
    for k, hand in enumerate(HANDS):
        hip_j, thigh_j = rig.side_j(hand, "LHipJoint"), rig.side_j(hand, "LeftUpLeg")
        knee_j, foot_j, toe_j = (rig.side_j(hand, n) for n in ("LeftLeg", "LeftFoot", "LeftToeBase"))
        local_rot[:, hip_j] = quat.IDENTITY
        hip = root_pos + quat.rotate(root_rot, sk.offsets[hip_j] + sk.offsets[thigh_j])
        knee = hip + quat.rotate(root_rot, sk.offsets[knee_j])
        shank0 = quat.mul(root_rot, bend0)
        ankle = knee + quat.rotate(shank0, sk.offsets[foot_j])
        pole = quat.rotate(foot_rot[:, k], Z_AXIS) if knee_pole is None else knee_pole[:, k]
        d_root, d_mid = two_bone_ik(hip, knee, ankle, ankles[:, k], pole=pole, min_inner_rad=np.pi - KNEE_MAX_FLEX_RAD)
        thigh_world = quat.mul(d_root, root_rot)
        local_rot[:, thigh_j] = quat.mul(quat.conj(root_rot), thigh_world)
        shank_world = quat.mul(d_root, quat.mul(d_mid, shank0))
        local_rot[:, knee_j] = quat.mul(quat.conj(thigh_world), shank_world)
        local_rot[:, foot_j] = quat.mul(quat.conj(shank_world), foot_rot[:, k])
        local_rot[:, toe_j] = axis_angle(X_AXIS, toe_angle[:, k])
        reached[:, k] = (
            hip + quat.rotate(thigh_world, sk.offsets[knee_j]) + quat.rotate(shank_world, sk.offsets[foot_j])
        )
    return reached


def standing_feet(rig: Rig, poses: int) -> tuple[np.ndarray, np.ndarray]:
    """Ankles (P, 2, 3) and foot rotations (P, 2, 4) of the standing stance (feet at the origin)."""
    ankles = STANDING_ANKLES + np.array([0.0, rig.ankle_height, 0.0])
    feet = quat.from_yaw(STANDING_TOE_OUT_RAD * np.array([1.0, -1.0]))
    return np.broadcast_to(ankles, (poses, 2, 3)).copy(), np.broadcast_to(feet, (poses, 2, 4)).copy()


# -- trunk and head ---------------------------------------------------------------------------------


def set_trunk(
    rig: Rig,
    local_rot: np.ndarray,
    trunk_r: np.ndarray,
    neck: np.ndarray | None = None,
    neck1: np.ndarray | None = None,
    head: np.ndarray | None = None,
) -> None:
    """Trunk joints from the trunk rotation vector (pelvis frame); Neck, Neck1, Head from their own
    rotation vectors (P, 3) (identity where None)."""
    local_rot[:, [rig.j(n) for n in TRUNK_JOINTS]] = trunk_local_rotations(trunk_r)
    for name, r in (("Neck", neck), ("Neck1", neck1), ("Head", head)):
        local_rot[:, rig.j(name)] = quat.IDENTITY if r is None else quat.from_rotvec(r)


# -- arms -------------------------------------------------------------------------------------------


def clavicle_local(hand: str, direction_chest: np.ndarray, elevation_rad=0.0, protraction_rad=0.0) -> np.ndarray:
    """Clavicle rotation that follows where the hand goes (direction from the shoulder, chest
    frame): up to 20 deg elevation for raised hands, 14 deg protraction for forward ones, plus the
    given extra elevation and protraction (breathing, shrugs, arm swing)."""
    side = SIDE[hand]
    d = normalized(direction_chest)
    elevation = np.deg2rad(20.0) * smooth_positive(d[..., 1], 0.1) + elevation_rad
    protraction = np.deg2rad(14.0) * smooth_positive(d[..., 2], 0.1) + protraction_rad
    up = axis_angle([0.0, 0.0, side], elevation)  # raises the lateral end
    fwd = axis_angle([0.0, -side, 0.0], protraction)  # brings it forward
    return quat.mul(fwd, up)


def elbow_hint(hand: str, direction_chest: np.ndarray) -> np.ndarray:
    """Natural swivel (chest frame): elbow down and back, turning out and forward for raised hands."""
    rise = smooth_positive(normalized(direction_chest)[..., 1], 0.15)
    hint = mirror_x(hand, ELBOW_HINT) + rise[..., None] * mirror_x(hand, ELBOW_HINT_RAISED)
    return normalized(hint)


def set_arm(
    rig: Rig,
    hand: str,
    local_rot: np.ndarray,
    chest_pos: np.ndarray,
    chest_rot: np.ndarray,
    palm_target: np.ndarray,
    clavicle: np.ndarray,
    wrist_local: np.ndarray,
    finger_curl: np.ndarray,
    pole_chest: np.ndarray,
    passes: int = 5,
) -> np.ndarray:
    """One arm placed by its palm: clavicle (P, 4) given, then two-bone IK of shoulder-elbow-wrist
    so that the palm point (halfway to the knuckles) lands on palm_target (P, 3, world) with the
    wrist's local rotation wrist_local (P, 4); the elbow swivels toward pole_chest (P, 3, chest
    frame). The palm hangs off the wrist, so the wrist target is corrected by the palm's error
    and re-solved (`passes` times: the error falls by about 4x a pass; 5 passes leave < 0.1 mm).

    Writes the arm's joints into local_rot; returns the palm positions reached (P, 3).
    """
    sk = rig.skeleton
    side = SIDE[hand]
    clav_j, arm_j, fore_j, wrist_j = (
        rig.side_j(hand, n) for n in ("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand")
    )
    poses = chest_pos.shape[0]
    local_rot[:, clav_j] = clavicle
    clav_pos = chest_pos + quat.rotate(chest_rot, sk.offsets[clav_j])
    clav_world = quat.mul(chest_rot, clavicle)
    shoulder = clav_pos + quat.rotate(clav_world, sk.offsets[arm_j])
    elbow = shoulder + quat.rotate(clav_world, sk.offsets[fore_j])
    hinge = np.array([0.0, -side, 0.0])
    bend0 = axis_angle(hinge, np.full(poses, _BEND0))
    fore0 = quat.mul(clav_world, bend0)
    wrist0 = elbow + quat.rotate(fore0, sk.offsets[wrist_j])
    pole = quat.rotate(chest_rot, pole_chest)
    palm_off = rig.palm_offset(hand)
    target = np.asarray(palm_target, dtype=float)
    # first guess: the hand continues the line from the shoulder to the target
    wrist_target = target - np.linalg.norm(palm_off) * normalized(target - shoulder)
    for _ in range(passes):
        d_root, d_mid = two_bone_ik(
            shoulder, elbow, wrist0, wrist_target, pole=pole, min_inner_rad=np.pi - ELBOW_MAX_FLEX_RAD
        )
        upper_world = quat.mul(d_root, clav_world)
        fore_world = quat.mul(d_root, quat.mul(d_mid, fore0))
        wrist = shoulder + quat.rotate(upper_world, sk.offsets[fore_j]) + quat.rotate(fore_world, sk.offsets[wrist_j])
        palm = wrist + quat.rotate(quat.mul(fore_world, wrist_local), palm_off)
        wrist_target = wrist_target + (target - palm)
    local_rot[:, arm_j] = quat.mul(quat.conj(clav_world), upper_world)
    local_rot[:, fore_j] = quat.mul(quat.conj(upper_world), fore_world)
    local_rot[:, wrist_j] = wrist_local
    set_fingers(rig, hand, local_rot, finger_curl)
    return palm


def set_fingers(rig: Rig, hand: str, local_rot: np.ndarray, curl: np.ndarray) -> None:
    """Finger and thumb joints curled toward the palm by `curl` (P,) radians."""
    axis = [0.0, 0.0, -SIDE[hand]]
    local_rot[:, rig.side_j(hand, "LeftFingerBase")] = axis_angle(axis, curl)
    local_rot[:, rig.side_j(hand, "LeftHandIndex1")] = axis_angle(axis, 0.8 * np.asarray(curl))
    local_rot[:, rig.side_j(hand, "LThumb")] = axis_angle(axis, 0.4 * np.asarray(curl))


def neutral_palm_chest(rig: Rig, hand: str) -> np.ndarray:
    """The hanging hand's palm in the chest frame (the neutral pose every action starts from)."""
    wrist = rig.rest_shoulder_chest(hand) + mirror_x(hand, NEUTRAL_WRIST_FROM_SHOULDER)
    down = np.array([0.0, -1.0, 0.0])
    return wrist + np.linalg.norm(rig.palm) * normalized(down + mirror_x(hand, [0.0, 0.0, 0.12]))
