"""The few quaternion operations the client needs (numpy, vectorised over leading axes).

Same conventions, names and argument order as the service's `motionsplice.core.quat` and
`core.kinematics` (the SDK imports nothing from the service, so it keeps this small copy):
scalar-last (x, y, z, w); `mul(a, b)` applies b first, then a; `rotate(q, v)`;
`slerp(a, b, t)`; `forward_kinematics(parents, root_pos, local_rot, offsets)`.
tests/test_client_units.py checks each against the service's.
"""

from __future__ import annotations

import numpy as np


def normalize(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (...,3) by unit quaternions q (...,4)."""
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation a -> b per row; t outside [0, 1] extrapolates along the arc."""
    dot = np.sum(a * b, axis=-1)
    sign = np.where(dot < 0.0, -1.0, 1.0)  # shortest arc
    dot = np.minimum(dot * sign, 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6  # nearly equal: lerp is exact enough and avoids 0/0
    inv = 1.0 / np.where(small, 1.0, sin_theta)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) * inv)
    wb = np.where(small, t, np.sin(t * theta) * inv) * sign
    return normalize(wa[..., None] * a + wb[..., None] * b)


def to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def to_euler(order: str, q: np.ndarray) -> np.ndarray:
    """Quaternions -> intrinsic Euler angles in degrees, in the given axis order.

    Only "ZYX" (what the BVH writer uses): angles (z, y, x) with R = Rz(z) Ry(y) Rx(x), BVH's
    'Zrotation Yrotation Xrotation'. (The service has every order through scipy.)
    """
    if order.upper() != "ZYX":
        raise ValueError(f"the client converts to ZYX Euler angles only, not {order!r}")
    m = to_matrix(normalize(q))
    y = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    gimbal = np.abs(m[..., 2, 0]) > 1.0 - 1e-9
    z = np.where(gimbal, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), np.arctan2(m[..., 1, 0], m[..., 0, 0]))
    x = np.where(gimbal, 0.0, np.arctan2(m[..., 2, 1], m[..., 2, 2]))
    return np.degrees(np.stack([z, y, x], axis=-1))


def forward_kinematics(
    parents: list[int], root_pos: np.ndarray, local_rot: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (..., J, 3) and rotations (..., J, 4); parents precede children.

    root_pos (..., 3), local_rot (..., J, 4), offsets (J, 3) rest offsets in the parent's frame.
    """
    J = len(parents)
    local_rot = np.asarray(local_rot, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    pos = np.zeros((*local_rot.shape[:-2], J, 3))
    rot = np.zeros_like(local_rot)
    for j, p in enumerate(parents):
        if p < 0:
            pos[..., j, :] = root_pos
            rot[..., j, :] = local_rot[..., j, :]
        else:
            pos[..., j, :] = pos[..., p, :] + rotate(rot[..., p, :], offsets[j])
            rot[..., j, :] = mul(rot[..., p, :], local_rot[..., j, :])
    return pos, rot
