"""Procedural-motion primitives for the built-in database: rig, timing curves, analytic IK, trunk model.

Everything broadcasts over a leading "pose" axis P (all frames of all examples flattened),
so a whole family of clips is generated in a few vectorised calls. Loops run over joints
or solver iterations only, never over frames.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from motionsplice.core import quat
from motionsplice.core.kinematics import forward_kinematics
from motionsplice.core.skeleton import Skeleton

# Canonical CMU MotionBuilder joint names in the order of the CMU files.
JOINT_NAMES = (
    "Hips",
    "LHipJoint",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RHipJoint",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LowerBack",
    "Spine",
    "Spine1",
    "Neck",
    "Neck1",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "LeftFingerBase",
    "LeftHandIndex1",
    "LThumb",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "RightFingerBase",
    "RightHandIndex1",
    "RThumb",
)
PARENT_NAMES = {
    "LHipJoint": "Hips",
    "LeftUpLeg": "LHipJoint",
    "LeftLeg": "LeftUpLeg",
    "LeftFoot": "LeftLeg",
    "LeftToeBase": "LeftFoot",
    "RHipJoint": "Hips",
    "RightUpLeg": "RHipJoint",
    "RightLeg": "RightUpLeg",
    "RightFoot": "RightLeg",
    "RightToeBase": "RightFoot",
    "LowerBack": "Hips",
    "Spine": "LowerBack",
    "Spine1": "Spine",
    "Neck": "Spine1",
    "Neck1": "Neck",
    "Head": "Neck1",
    "LeftShoulder": "Spine1",
    "LeftArm": "LeftShoulder",
    "LeftForeArm": "LeftArm",
    "LeftHand": "LeftForeArm",
    "LeftFingerBase": "LeftHand",
    "LeftHandIndex1": "LeftFingerBase",
    "LThumb": "LeftHand",
    "RightShoulder": "Spine1",
    "RightArm": "RightShoulder",
    "RightForeArm": "RightArm",
    "RightHand": "RightForeArm",
    "RightFingerBase": "RightHand",
    "RightHandIndex1": "RightFingerBase",
    "RThumb": "RightHand",
}

# Our own proportions for a 1.75 m adult (segment ratios after Drillis & Contini), metres,
# rest pose a T-pose: arms along +-X, facing +Z, left = +X. Left-side offsets; the right
# side mirrors X. Limb bones are pure axis vectors so the analytic IK's rest frames are exact.
_LEFT_OFFSETS = {
    "LHipJoint": (0.0, 0.0, 0.0),
    "LeftUpLeg": (0.09, -0.06, 0.01),  # hip joint centre
    "LeftLeg": (0.0, -0.43, 0.0),  # thigh
    "LeftFoot": (0.0, -0.42, 0.0),  # shank; ankle 8 cm above the ground
    "LeftToeBase": (0.0, -0.06, 0.13),  # ankle -> ball of the foot
    "LowerBack": (0.0, 0.0, 0.0),
    "Spine": (0.0, 0.13, -0.01),
    "Spine1": (0.0, 0.15, 0.0),
    "Neck": (0.0, 0.16, -0.01),
    "Neck1": (0.0, 0.06, 0.01),
    "Head": (0.0, 0.07, 0.01),
    "LeftShoulder": (0.02, 0.13, 0.0),  # sterno-clavicular joint
    "LeftArm": (0.165, 0.035, -0.01),  # gleno-humeral joint
    "LeftForeArm": (0.30, 0.0, 0.0),  # upper arm
    "LeftHand": (0.26, 0.0, 0.0),  # forearm; the wrist is the arm's end effector
    "LeftFingerBase": (0.085, 0.0, 0.0),  # wrist -> knuckles
    "LeftHandIndex1": (0.035, 0.0, 0.0),
    "LThumb": (0.025, 0.0, 0.025),
}
_LEFT_END_SITES = {
    "LeftToeBase": (0.0, -0.02, 0.06),  # toe tip on the ground (y = 0)
    "Head": (0.0, 0.19, 0.01),  # top of the head at 1.75 m
    "LeftHandIndex1": (0.04, 0.0, 0.0),
    "LThumb": (0.025, 0.0, 0.025),
}


def _mirror_name(name: str) -> str:
    for a, b in (("Left", "Right"), ("LHip", "RHip"), ("LThumb", "RThumb")):
        if name.startswith(a):
            return b + name[len(a) :]
    return name


def build_skeleton(height_m: float = 1.75) -> Skeleton:
    """The CMU-topology 31-joint rig with our proportions, scaled to `height_m` standing height."""
    offsets, ends = {}, {}
    for name, off in _LEFT_OFFSETS.items():
        offsets[name] = off
        mirrored = _mirror_name(name)
        if mirrored != name:
            offsets[mirrored] = (-off[0], off[1], off[2])
    for name, off in _LEFT_END_SITES.items():
        ends[name] = off
        mirrored = _mirror_name(name)
        if mirrored != name:
            ends[mirrored] = (-off[0], off[1], off[2])
    index = {n: i for i, n in enumerate(JOINT_NAMES)}
    parents = [-1] + [index[PARENT_NAMES[n]] for n in JOINT_NAMES[1:]]
    off = np.array([(0.0, 0.0, 0.0)] + [offsets[n] for n in JOINT_NAMES[1:]])
    end_sites = {index[n]: np.array(v) for n, v in ends.items()}
    sk = Skeleton(JOINT_NAMES, np.array(parents), off, end_sites)
    return sk.scaled(height_m / sk.height())


# -- timing curves ---------------------------------------------------------------------------


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 10u^3 - 15u^4 + 6u^5 on [0, 1]: zero velocity and acceleration at both ends."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def smooth_positive(x: np.ndarray, width: float) -> np.ndarray:
    """A smooth max(x, 0) (softplus of the given width), so solvers and poses stay differentiable."""
    x = np.asarray(x, dtype=float) / width
    return width * np.logaddexp(0.0, x)


def hermite(p0, v0, p1, v1, u: np.ndarray) -> np.ndarray:
    """Cubic Hermite curve on u in [0, 1] with end values p and end derivatives v (per unit u)."""
    u = np.asarray(u, dtype=float)
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1


# -- rotations -------------------------------------------------------------------------------


def axis_angle(axis, angle: np.ndarray) -> np.ndarray:
    """Quaternions for rotations by `angle` (radians, any shape) about one fixed unit axis."""
    angle = np.asarray(angle, dtype=float)
    return quat.from_rotvec(angle[..., None] * np.asarray(axis, dtype=float))


def frame_rotation(rest_u, rest_f, u: np.ndarray, f: np.ndarray) -> np.ndarray:
    """World rotation taking a bone's rest (direction, bend direction) pair to the posed pair."""
    rest_u = np.asarray(rest_u, dtype=float)
    rest_f = np.asarray(rest_f, dtype=float)
    rest = np.stack([rest_u, rest_f, np.cross(rest_u, rest_f)], axis=-1)  # columns
    posed = np.stack([u, f, np.cross(u, f)], axis=-1)
    m = posed @ rest.T
    flat = m.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_quat().reshape((*m.shape[:-2], 4))


def normalized(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# -- analytic two-bone IK --------------------------------------------------------------------


def two_bone_ik(root, target, len_a: float, len_b: float, pole, max_flex_rad: float):
    """Analytic two-bone IK (hip-knee-ankle, shoulder-elbow-wrist), vectorised.

    Returns (u, f, flex, reached): the first bone's unit direction u, the direction f (normal to
    u, in the limb plane) the second bone bends toward, the hinge flexion angle in
    [0, max_flex_rad], and the end point actually reached (the target, when the distance lies
    in the reachable range). The middle joint points toward `pole` (swivel).
    """
    root = np.asarray(root, dtype=float)
    to_target = np.asarray(target, dtype=float) - root
    dist = np.linalg.norm(to_target, axis=-1)
    d_min = np.sqrt(len_a**2 + len_b**2 - 2 * len_a * len_b * np.cos(np.pi - max_flex_rad))
    d_max = (len_a + len_b) * (1.0 - 1e-9)
    d = np.clip(dist, d_min, d_max)
    n = to_target / np.maximum(dist, 1e-12)[..., None]
    pole = np.broadcast_to(np.asarray(pole, dtype=float), n.shape)
    p = pole - np.sum(pole * n, axis=-1, keepdims=True) * n
    p = normalized(p)
    cos_alpha = np.clip((len_a**2 + d**2 - len_b**2) / (2 * len_a * d), -1.0, 1.0)
    sin_alpha = np.sqrt(1.0 - cos_alpha**2)
    u = cos_alpha[..., None] * n + sin_alpha[..., None] * p
    f = sin_alpha[..., None] * n - cos_alpha[..., None] * p
    cos_inner = np.clip((len_a**2 + len_b**2 - d**2) / (2 * len_a * len_b), -1.0, 1.0)
    flex = np.pi - np.arccos(cos_inner)
    reached = root + d[..., None] * n
    return u, f, flex, reached


# -- forward kinematics along one chain ------------------------------------------------------


def chain_world(skeleton: Skeleton, root_pos, root_rot, local_rot, joint: int):
    """World (position, rotation) of one joint of P poses (forward kinematics over the poses)."""
    local = np.array(local_rot, dtype=float, copy=True)
    local[:, 0] = root_rot
    pos, rot = forward_kinematics(skeleton.parents, np.broadcast_to(root_pos, (len(local), 3)), local, skeleton.offsets)
    return pos[:, joint], rot[:, joint]


# -- the trunk model: why a trunk moves ------------------------------------------------------

# Share of the trunk rotation carried by LowerBack, Spine, Spine1. The three joints' frames
# coincide at rest, so equal-axis shares compose to exactly the whole rotation at the chest.
TRUNK_JOINTS = ("LowerBack", "Spine", "Spine1")
TRUNK_SHARES = np.array([0.4, 0.35, 0.25])
_CUMULATIVE_SHARES = np.cumsum(TRUNK_SHARES)  # joint k's frame turns by this share of the angle


def trunk_local_rotations(trunk_rotvec: np.ndarray) -> np.ndarray:
    """(P, 3) trunk rotation vectors (pelvis frame) -> (P, 3, 4) local rotations of TRUNK_JOINTS."""
    r = np.asarray(trunk_rotvec, dtype=float)
    return quat.from_rotvec(r[:, None, :] * TRUNK_SHARES[None, :, None])


def _trunk_points(skeleton: Skeleton, r: np.ndarray, shoulder_joints) -> list[np.ndarray]:
    """Shoulder joints in the pelvis frame for trunk rotation vectors r (3, P): one (3, P) array each.

    Component arrays (structure of arrays) keep this inner loop of the trunk solver cheap.
    The trunk joints turn about one axis, so joint k's frame is the rotation by the cumulative
    share of the angle: shoulder = sum_k R(cumshare_k * r) offset_(k+1).
    """
    sk = skeleton
    angle = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    inv = 1.0 / np.maximum(angle, 1e-12)
    nx, ny, nz = r[0] * inv, r[1] * inv, r[2] * inv
    nx = np.where(angle > 1e-12, nx, 1.0)
    joints = [sk.index(n) for n in TRUNK_JOINTS]
    cos = [np.cos(share * angle) for share in _CUMULATIVE_SHARES]
    sin = [np.sin(share * angle) for share in _CUMULATIVE_SHARES]

    def rotated(k: int, v: np.ndarray) -> np.ndarray:
        c, s = cos[k], sin[k]
        dot = (nx * v[0] + ny * v[1] + nz * v[2]) * (1.0 - c)
        return np.stack(
            [
                v[0] * c + (ny * v[2] - nz * v[1]) * s + nx * dot,
                v[1] * c + (nz * v[0] - nx * v[2]) * s + ny * dot,
                v[2] * c + (nx * v[1] - ny * v[0]) * s + nz * dot,
            ]
        )

    chest = sk.offsets[joints[0]][:, None] + sum(rotated(k - 1, sk.offsets[joints[k]]) for k in range(1, len(joints)))
    last = len(joints) - 1
    return [chest + rotated(last, sk.offsets[sk.parents[j]] + sk.offsets[j]) for j in shoulder_joints]


def shoulder_positions(skeleton: Skeleton, root_pos, root_rot, trunk_rotvec, shoulder_joints) -> np.ndarray:
    """(P, H, 3) world positions of the given shoulder (upper-arm) joints for trunk rotations.

    The clavicles are at rest here: the trunk model reasons about the torso alone.
    """
    r = np.asarray(trunk_rotvec, dtype=float)
    local = np.stack([p.T for p in _trunk_points(skeleton, np.ascontiguousarray(r.T), shoulder_joints)], axis=1)
    root_rot = np.asarray(root_rot, dtype=float)
    return np.asarray(root_pos, dtype=float)[:, None] + quat.rotate(root_rot[:, None], local)


def solve_trunk(
    skeleton: Skeleton,
    root_pos,
    root_rot,
    targets: np.ndarray,
    active: np.ndarray,
    shoulder_joints,
    comfort_m: float,
    stiffness: np.ndarray,
    softness_m: float = 0.02,
    iterations: int = 5,
) -> np.ndarray:
    """The trunk rotation that makes the acting hands' targets comfortably reachable.

    Minimises, per pose, sum over acting hands of a_h * excess_h^2 + sum_k stiffness_k r_k^2 over
    the trunk rotation vector r (pelvis frame; x = flexion, y = twist, z = lateral bend), where
    excess_h = softplus(|target_h - shoulder_h(r)| - comfort). targets: (P, H, 3); active:
    (P, H) weights a_h in [0, 1]. Newton's method on the 3-DOF cost with a finite-difference
    Hessian (Gauss-Newton alone converges slowly here: the excess's curvature is as large as
    the stiffness), made positive definite and backtracked, vectorised over poses. Poses with
    no acting hand are exactly r = 0.
    """
    targets = np.asarray(targets, dtype=float)
    active = np.asarray(active, dtype=float)
    stiffness = np.asarray(stiffness, dtype=float)
    r = np.zeros((targets.shape[0], 3))
    busy = np.flatnonzero(np.any(active > 0, axis=1))
    if busy.size == 0:
        return r
    root_pos = np.broadcast_to(np.asarray(root_pos, dtype=float), (r.shape[0], 3))[busy]
    root_rot = np.broadcast_to(np.asarray(root_rot, dtype=float), (r.shape[0], 4))[busy]
    # targets in the pelvis frame; identical poses (holds, repeated frames) are solved once
    local = quat.rotate(quat.conj(root_rot)[:, None], targets[busy] - root_pos[:, None])
    key = np.concatenate([local.reshape(busy.size, -1), active[busy]], axis=1)
    key, inverse = np.unique(key, axis=0, return_inverse=True)
    hands = targets.shape[1]
    local = np.ascontiguousarray(key[:, : 3 * hands].reshape(-1, hands, 3).transpose(1, 2, 0))  # (H, 3, U)
    weight = np.ascontiguousarray(key[:, 3 * hands :].T)  # (H, U)
    unique = key.shape[0]

    def cost(x: np.ndarray) -> np.ndarray:
        xs = np.ascontiguousarray(x.T)
        total = stiffness[0] * xs[0] ** 2 + stiffness[1] * xs[1] ** 2 + stiffness[2] * xs[2] ** 2
        for k, shoulder in enumerate(_trunk_points(skeleton, xs, shoulder_joints)):
            d = local[k] - shoulder
            excess = smooth_positive(np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2) - comfort_m, softness_m)
            total = total + weight[k] * excess * excess
        return total

    h = 1e-4
    eye = np.eye(3)
    x = np.zeros((unique, 3))
    f0 = cost(x)
    for _ in range(iterations):
        plus = np.stack([cost(x + h * eye[i]) for i in range(3)], axis=-1)
        minus = np.stack([cost(x - h * eye[i]) for i in range(3)], axis=-1)
        grad = (plus - minus) / (2 * h)
        hess = np.empty((unique, 3, 3))
        for i in range(3):
            hess[:, i, i] = (plus[:, i] - 2 * f0 + minus[:, i]) / h**2
            for j in range(i + 1, 3):
                hess[:, i, j] = hess[:, j, i] = (cost(x + h * (eye[i] + eye[j])) - plus[:, i] - plus[:, j] + f0) / h**2
        lowest = np.linalg.eigvalsh(hess)[:, 0]
        shift = np.maximum(0.0, 0.5 * stiffness.min() - lowest)  # make the model convex
        step = -np.linalg.solve(hess + shift[:, None, None] * eye, grad[..., None])[..., 0]
        alpha = np.ones(unique)
        trial = cost(x + step)
        for _ in range(4):  # backtrack where the full step does not lower the cost
            worse = trial > f0
            if not worse.any():
                break
            alpha = np.where(worse, 0.5 * alpha, alpha)
            trial = cost(x + alpha[:, None] * step)
        x = x + alpha[:, None] * step
        f0 = trial
    r[busy] = x[inverse.reshape(-1)]
    return r
