"""The trunk model: why a trunk moves when the hands reach (a hypothesis, not capture).

A trunk moves to make the acting hands' targets comfortably reachable: the trunk rotation r (a
rotation vector in the pelvis frame, spread over LowerBack/Spine/Spine1 in fixed shares)
minimises, per pose,

    sum over hands  a_h * excess_h(r)^2  +  sum_k stiffness_k * r_k^2,
    excess_h(r) = softplus(|target_h - shoulder_h(r)| - comfortable reach)

(`solve_trunk`). Everything broadcasts over a leading pose axis.
"""

from __future__ import annotations

import numpy as np

from motionsplice.core import quat
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.builtin.curves import smooth_positive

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
    (P, H) weights a_h in [0, 1]; stiffness (3,) or per pose (P, 3). Newton's method on the
    3-DOF cost with a finite-difference Hessian (Gauss-Newton alone converges slowly here: the
    excess's curvature is as large as the stiffness), made positive definite and backtracked,
    vectorised over poses. Poses with no acting hand are exactly r = 0.
    """
    targets = np.asarray(targets, dtype=float)
    active = np.asarray(active, dtype=float)
    r = np.zeros((targets.shape[0], 3))
    stiffness = np.broadcast_to(np.asarray(stiffness, dtype=float), r.shape)
    busy = np.flatnonzero(np.any(active > 0, axis=1))
    if busy.size == 0:
        return r
    root_pos = np.broadcast_to(np.asarray(root_pos, dtype=float), (r.shape[0], 3))[busy]
    root_rot = np.broadcast_to(np.asarray(root_rot, dtype=float), (r.shape[0], 4))[busy]
    # targets in the pelvis frame; identical poses (holds, repeated frames) are solved once
    local = quat.rotate(quat.conj(root_rot)[:, None], targets[busy] - root_pos[:, None])
    key = np.concatenate([local.reshape(busy.size, -1), active[busy], stiffness[busy]], axis=1)
    key, inverse = np.unique(key, axis=0, return_inverse=True)
    hands = targets.shape[1]
    local = np.ascontiguousarray(key[:, : 3 * hands].reshape(-1, hands, 3).transpose(1, 2, 0))  # (H, 3, U)
    weight = np.ascontiguousarray(key[:, 3 * hands : 4 * hands].T)  # (H, U)
    stiff = np.ascontiguousarray(key[:, 4 * hands :].T)  # (3, U)
    unique = key.shape[0]

    def cost(x: np.ndarray) -> np.ndarray:
        xs = np.ascontiguousarray(x.T)
        total = stiff[0] * xs[0] ** 2 + stiff[1] * xs[1] ** 2 + stiff[2] * xs[2] ** 2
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
        shift = np.maximum(0.0, 0.5 * stiff.min(axis=0) - lowest)  # make the model convex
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
