"""Forward kinematics: a loop over the skeleton's depth levels, vectorised over frames.

All joints at the same depth are posed together: a CMU rig's 31 joints are 10 levels, so
the Python loop runs 9 times. Internally rotations are held component-major as `(4, J, F)`
and positions as `(3, J, F)`, with the joints permuted so that each level is one contiguous
slice; each step is then a few dozen elementwise operations on contiguous `(n, F)` rows.
Same maths as `quat.mul` / `quat.rotate`, several times faster than applying them joint by
joint to `(F, J, 4)` slices.

`pose_positions` is the fast path beside it for ONE pose of a dozen joints (the hand's chain,
evaluated many times by the blending solvers): plain float arithmetic, which beats numpy's
per-call overhead there by about 20x.
"""

from __future__ import annotations

import numpy as np


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joint indices grouped by depth (root first), each group in ascending order."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max(initial=0)) + 1)]


def forward_kinematics(
    parents: np.ndarray,
    root_pos: np.ndarray,
    local_rot: np.ndarray,
    offsets: np.ndarray,
    rotations: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """World joint positions (F, J, 3) and rotations (F, J, 4, quaternions x, y, z, w).

    parents:   (J,) parent indices, -1 for the root, topological order
    root_pos:  (F, 3) root world positions
    local_rot: (F, J, 4) unit quaternions, each joint relative to its parent
    offsets:   (J, 3) rest offsets, or (F, J, 3) per-frame local translations
    rotations: False skips assembling the world rotations (returned as None)
    """
    parents = np.asarray(parents)
    levels = depth_levels(parents)
    order = np.concatenate(levels)  # level-major joint order
    slot = np.empty_like(order)
    slot[order] = np.arange(len(order))  # joint index -> position in level-major order
    # component-major, level-major copies of the inputs
    local = local_rot[:, order].transpose(2, 1, 0).copy()  # (4, J, F)
    world = np.empty_like(local)
    pos = np.empty((3, len(order), local.shape[2]))
    # (3, J, F) per-frame translations, or (3, J, 1) rest offsets broadcasting over frames
    off = offsets[:, order].transpose(2, 1, 0) if offsets.ndim == 3 else offsets[order].T[:, :, None]
    world[:, 0] = local[:, 0]
    pos[:, 0] = root_pos.T
    start = 1
    for level in levels[1:]:
        stop = start + len(level)
        parent_slots = slot[parents[level]]
        ax, ay, az, aw = world[:, parent_slots]  # (n, F) each, gathered
        bx, by, bz, bw = local[:, start:stop]
        out = world[:, start:stop]
        # Hamilton product parent * local
        out[0] = aw * bx + ax * bw + ay * bz - az * by
        out[1] = aw * by - ax * bz + ay * bw + az * bx
        out[2] = aw * bz + ax * by - ay * bx + az * bw
        out[3] = aw * bw - ax * bx - ay * by - az * bz
        # offset rotated by the parent's world rotation: v + w t + u x t, with t = 2 u x v
        vx, vy, vz = off[:, start:stop]
        tx = 2.0 * (ay * vz - az * vy)
        ty = 2.0 * (az * vx - ax * vz)
        tz = 2.0 * (ax * vy - ay * vx)
        px, py, pz = pos[:, parent_slots]
        pos[0, start:stop] = px + vx + aw * tx + (ay * tz - az * ty)
        pos[1, start:stop] = py + vy + aw * ty + (az * tx - ax * tz)
        pos[2, start:stop] = pz + vz + aw * tz + (ax * ty - ay * tx)
        start = stop
    # back to joint order and (F, J, k) layout, as fresh contiguous arrays
    positions = np.ascontiguousarray(pos[:, slot].transpose(2, 1, 0))
    if not rotations:
        return positions, None
    return positions, np.ascontiguousarray(world[:, slot].transpose(2, 1, 0))


def _mul_f(a, b) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _rotate_f(q, v) -> tuple[float, float, float]:
    x, y, z, w = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def pose_positions(
    parent_slots: list[int],
    offsets: list[tuple[float, float, float]],
    local_rot: list[list[float]],
    root_pos,
    root_rot,
) -> list[tuple[float, float, float]]:
    """World positions of one pose of n joints in topological order (slot 0 is the root).

    parent_slots[i]: slot of joint i's parent (unused for slot 0); offsets[i]: its rest offset;
    local_rot[i]: its local rotation (x, y, z, w), slot 0's replaced by root_rot; all plain floats.
    """
    g_rot = [tuple(float(x) for x in root_rot)]
    g_pos = [tuple(float(x) for x in root_pos)]
    for s in range(1, len(local_rot)):
        p = parent_slots[s]
        rotated = _rotate_f(g_rot[p], offsets[s])
        g_pos.append((g_pos[p][0] + rotated[0], g_pos[p][1] + rotated[1], g_pos[p][2] + rotated[2]))
        g_rot.append(_mul_f(g_rot[p], local_rot[s]))
    return g_pos
