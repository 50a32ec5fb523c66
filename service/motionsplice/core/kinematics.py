"""Forward kinematics: a loop over the skeleton's depth levels, vectorised over frames.

All joints at the same depth are posed together: a CMU rig's 31 joints are 10 levels, so
the Python loop runs 9 times. Internally rotations are held component-major as `(4, J, F)`
and positions as `(3, J, F)`, with the joints permuted so that each level is one contiguous
slice; each step is then the Hamilton product and the offset's rotation written out component
by component on contiguous `(n, F)` rows (each row read straight from the inputs: no permuted
copies of the whole clip, which made a 27,000-frame FK 1.5x slower). Same maths as `quat.mul` /
`quat.rotate`, several times faster than applying them joint by joint to `(F, J, 4)` slices.

Few poses at once (up to `MATRIX_FK_MAX_POSES`: a blend's candidates, a hull's examples) take
another layout: numpy's per-call cost, not arithmetic, is most of the time there, and with
rotation matrices a level is three matrix products instead of about thirty elementwise
operations (2x faster on 1-32 poses; slower on whole clips, where the products' stacked 3x3
loops cost more than the elementwise rows).

`pose_transforms` is the fast path beside it for ONE pose of a dozen joints (the hand's chain,
evaluated many times by the blending solvers): plain float arithmetic, which beats numpy's
per-call overhead there by about 20x.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from motionsplice.core import kernels, quat


@lru_cache(maxsize=64)
def _levels(parents: tuple[int, ...]) -> tuple[tuple[tuple[int, int, np.ndarray | slice], ...], np.ndarray, np.ndarray]:
    """(per level below the root: (start, stop, parent slots), level-major joint order, joint -> slot
    in that order) of a hierarchy, computed once; parent slots are a slice where contiguous."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    levels = [np.flatnonzero(depth == d) for d in range(int(depth.max(initial=0)) + 1)]
    order = np.concatenate(levels)
    slot = np.empty_like(order)
    slot[order] = np.arange(len(order))
    steps = []
    start = len(levels[0])
    for level in levels[1:]:
        ps = slot[np.asarray(parents)[level]]
        contiguous = bool(np.all(np.diff(ps) == 1))
        steps.append((start, start + len(level), slice(int(ps[0]), int(ps[-1]) + 1) if contiguous else ps))
        start += len(level)
    return tuple(steps), order, slot


MATRIX_FK_MAX_POSES = 32


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    m = np.empty((*q.shape[:-1], 3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
    m[..., 2, 0], m[..., 2, 1], m[..., 2, 2] = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)
    return m


def _few_poses_fk(steps, order, slot, root_pos, local_rot, offsets, rotations):
    """`forward_kinematics` for a few poses: joint-major (J, F, ...) arrays, matrix products."""
    local = local_rot.transpose(1, 0, 2)[order]  # (J, F, 4)
    world = rotation_matrices(local)  # local rotations, overwritten level by level with world ones
    off = (offsets.transpose(1, 0, 2)[order] if offsets.ndim == 3 else offsets[order][:, None])[..., None]
    pos = np.empty((len(order), local.shape[1], 3))
    pos[0] = root_pos
    world_q = local if rotations else None  # `local` is already a copy (indexed by `order`)
    for start, stop, parent_slots in steps:
        parent = world[parent_slots]
        pos[start:stop] = pos[parent_slots] + (parent @ off[start:stop])[..., 0]
        world[start:stop] = parent @ world[start:stop]
        if rotations:
            world_q[start:stop] = quat.mul(world_q[parent_slots], world_q[start:stop])
    positions = np.ascontiguousarray(pos[slot].transpose(1, 0, 2))
    if not rotations:
        return positions, None
    return positions, np.ascontiguousarray(world_q[slot].transpose(1, 0, 2))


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
    if kernels.ENABLED:  # one compiled call (core/kernels.py), same formulas as the rows below
        frames, joints = local_rot.shape[:2]
        root_pos = np.asarray(root_pos, dtype=float)
        offsets = np.asarray(offsets, dtype=float)
        offsets = offsets if offsets.ndim == 3 else offsets[None]
        if len(parents) != joints or offsets.shape[0] not in (1, frames) or offsets.shape[1:] != (joints, 3):
            raise ValueError(
                f"forward_kinematics: {len(parents)} parents, rotations {local_rot.shape}, offsets {offsets.shape}"
            )
        pos, rot = kernels.forward_kinematics_kernel(
            kernels.writable(parents, np.int64),
            kernels.writable(root_pos if root_pos.shape == (frames, 3) else np.broadcast_to(root_pos, (frames, 3))),
            kernels.writable(local_rot),
            kernels.writable(offsets),
        )
        return pos, rot if rotations else None
    parents = np.asarray(parents)
    steps, order, slot = _levels(tuple(parents.tolist()))  # level-major order; joint -> its position
    if local_rot.shape[0] <= MATRIX_FK_MAX_POSES:
        return _few_poses_fk(steps, order, slot, root_pos, local_rot, offsets, rotations)
    # component-major, level-major copies of the inputs
    local = np.ascontiguousarray(local_rot[:, order].transpose(2, 1, 0))  # (4, J, F)
    world = np.empty(local.shape)
    pos = np.empty((3, len(order), local.shape[2]))
    # (3, J, F) per-frame translations, or (3, J, 1) rest offsets broadcasting over frames
    off = offsets[:, order].transpose(2, 1, 0) if offsets.ndim == 3 else offsets[order].T[:, :, None]
    world[:, 0] = local[:, 0]
    pos[:, 0] = root_pos.T
    for start, stop, parent_slots in steps:
        ax, ay, az, aw = world[:, parent_slots]  # (n, F) rows: the parents' world rotations
        bx, by, bz, bw = local[:, start:stop]
        out = world[:, start:stop]
        # Hamilton product parent * local, as quat.mul
        out[0] = aw * bx + ax * bw + ay * bz - az * by
        out[1] = aw * by - ax * bz + ay * bw + az * bx
        out[2] = aw * bz + ax * by - ay * bx + az * bw
        out[3] = aw * bw - ax * bx - ay * by - az * bz
        # offset rotated by the parent's world rotation: v + w t + u x t, with t = 2 u x v (as quat.rotate)
        vx, vy, vz = off[:, start:stop]
        tx, ty, tz = 2.0 * (ay * vz - az * vy), 2.0 * (az * vx - ax * vz), 2.0 * (ax * vy - ay * vx)
        px, py, pz = pos[:, parent_slots]
        pos[0, start:stop] = px + vx + aw * tx + (ay * tz - az * ty)
        pos[1, start:stop] = py + vy + aw * ty + (az * tx - ax * tz)
        pos[2, start:stop] = pz + vz + aw * tz + (ax * ty - ay * tx)
    # back to joint order and (F, J, k) layout, as fresh contiguous arrays
    positions = np.ascontiguousarray(pos[:, slot].transpose(2, 1, 0))
    if not rotations:
        return positions, None
    return positions, np.ascontiguousarray(world[:, slot].transpose(2, 1, 0))


@lru_cache(maxsize=256)
def _chain(parents: tuple[int, ...], joints: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the joints and their ancestors in topological order, their parents re-indexed, where
    each asked joint sits in it) of a hierarchy, computed once."""
    keep: set[int] = set()
    for j in joints:
        while j >= 0 and j not in keep:
            keep.add(j)
            j = parents[j]
    chain = np.array(sorted(keep), dtype=np.int64)  # parents precede children in a topological order
    sub_parents = np.array([-1 if parents[j] < 0 else int(np.searchsorted(chain, parents[j])) for j in chain])
    return chain, sub_parents, np.searchsorted(chain, np.array(joints, dtype=np.int64))


def chain_transforms(
    parents: np.ndarray,
    root_pos: np.ndarray,
    local_rot: np.ndarray,
    offsets: np.ndarray,
    joints: Sequence[int],
    rotations: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """`forward_kinematics` of a few joints only: (F, len(joints), 3) positions and rotations of
    `joints`, posing just them and their ancestors (an effector or a clavicle needs 5-8 of a rig's
    31 joints). Arguments as `forward_kinematics`."""
    chain, sub_parents, where = _chain(tuple(np.asarray(parents).tolist()), tuple(int(j) for j in joints))
    off = offsets[:, chain] if offsets.ndim == 3 else offsets[chain]
    pos, rot = forward_kinematics(sub_parents, root_pos, local_rot[:, chain], off, rotations)
    return pos[:, where], None if rot is None else rot[:, where]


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


def pose_transforms(
    parent_slots: list[int],
    offsets: list[tuple[float, float, float]],
    local_rot: list[list[float]],
    root_pos,
    root_rot,
) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float, float]]]:
    """World (positions, rotations) of one pose of n joints in topological order (slot 0 is the root).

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
    return g_pos, g_rot


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`np.cross` of (..., 3) vectors written out, the same products in the same order: np.cross's
    axis handling is most of its cost on the few vectors of an IK step (80 us against 10 us)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = ay * bz - az * by
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc unit quaternions (..., 4) taking directions a (..., 3) to directions b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
    axis = cross(a, b)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    c = np.clip(np.sum(a * b, axis=-1, keepdims=True), -1.0, 1.0)
    # opposite directions: half a turn about any axis perpendicular to a
    perp = cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    perp = perp / np.maximum(np.linalg.norm(perp, axis=-1, keepdims=True), 1e-300)
    unit = np.where(s > 1e-12, axis / np.maximum(s, 1e-300), np.where(c < 0, perp, 0.0))
    return quat.from_rotvec(unit * np.arctan2(s, c))


_DEFAULT_BEND_AXIS = np.array([[1.0, 0.0, 0.0]])  # where a straight limb bends, without a hint


def two_bone_ik(
    root: np.ndarray,
    mid: np.ndarray,
    end: np.ndarray,
    target: np.ndarray,
    pole: np.ndarray | None = None,
    bend_axis_hint: np.ndarray | None = None,
    min_inner_rad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """World delta rotations (root_delta, mid_delta) (..., 4) that bring `end` onto `target`.

    The one analytic two-bone IK (shoulder-elbow-hand, hip-knee-ankle), vectorised over leading
    axes. Apply mid_delta about `mid` to the lower bone, then root_delta about `root` to the whole
    limb. The hinge bends in its current plane (bend_axis_hint, else a perpendicular, where the
    limb is straight); the hinge's inner angle stays >= min_inner_rad; targets out of reach are
    approached as far as the bones allow. pole (world directions) swivels the limb about the
    root-target line so the middle joint points that way; without it the swivel is the least
    rotation from the current pose.
    """
    root, mid, end, target = (np.asarray(v, dtype=float) for v in (root, mid, end, target))
    if kernels.ENABLED:  # the same steps point by point, in one compiled call
        shape = np.broadcast_shapes(root.shape, mid.shape, end.shape, target.shape)
        if shape[-1:] != (3,):
            raise ValueError(f"two_bone_ik: points must be (..., 3), got {shape}")

        def rows(v, shared: bool = False) -> np.ndarray:  # (N, 3), or (1, 3) for one vector all share
            v = np.asarray(v, dtype=float)
            if shared and v.shape == (3,):
                return kernels.writable(v.reshape(1, 3))
            return kernels.writable(v if v.shape == shape else np.broadcast_to(v, shape)).reshape(-1, 3)

        hint = _DEFAULT_BEND_AXIS if bend_axis_hint is None else rows(bend_axis_hint, shared=True)
        points = [rows(v) for v in (root, mid, end, target)]
        pole_rows = hint if pole is None else rows(pole, shared=True)  # any rows where unused
        d_root, d_mid = kernels.two_bone_ik_kernel(*points, pole_rows, pole is not None, hint, float(min_inner_rad))
        return d_root.reshape(*shape[:-1], 4), d_mid.reshape(*shape[:-1], 4)
    upper = np.linalg.norm(mid - root, axis=-1)
    lower = np.linalg.norm(end - mid, axis=-1)
    closest = np.sqrt(np.maximum(upper**2 + lower**2 - 2 * upper * lower * np.cos(min_inner_rad), 0.0))
    reach = np.clip(
        np.linalg.norm(target - root, axis=-1), np.maximum(closest, np.abs(upper - lower) + 1e-6), upper + lower - 1e-6
    )
    to_root, to_end = root - mid, end - mid
    axis = cross(to_root, to_end)
    straight = np.linalg.norm(axis, axis=-1) < 1e-9 * upper * lower
    if np.any(straight):
        hint = np.broadcast_to([1.0, 0.0, 0.0] if bend_axis_hint is None else bend_axis_hint, axis.shape)
        u = to_root / upper[..., None]
        fallback = hint - np.sum(hint * u, axis=-1, keepdims=True) * u
        weak = np.linalg.norm(fallback, axis=-1) < 1e-9
        fallback = np.where(weak[..., None], cross(u, [0.0, 0.0, 1.0]), fallback)
        axis = np.where(straight[..., None], fallback, axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    cos_now = np.sum(to_root * to_end, axis=-1) / (upper * lower)
    current = np.arccos(np.clip(cos_now, -1.0, 1.0))
    wanted = np.arccos(np.clip((upper**2 + lower**2 - reach**2) / (2 * upper * lower), -1.0, 1.0))
    # rotating to_end about (to_root x to_end) opens the hinge
    mid_delta = quat.from_rotvec(axis * (wanted - current)[..., None])
    new_end = mid + quat.rotate(mid_delta, to_end)
    root_delta = rotation_between(new_end - root, target - root)
    if pole is not None:
        line = target - root
        line = line / np.linalg.norm(line, axis=-1, keepdims=True)
        bent = quat.rotate(root_delta, mid - root)
        have = bent - np.sum(bent * line, axis=-1, keepdims=True) * line
        pole = np.broadcast_to(np.asarray(pole, dtype=float), have.shape)
        want = pole - np.sum(pole * line, axis=-1, keepdims=True) * line
        ok = (np.linalg.norm(have, axis=-1) > 1e-9) & (np.linalg.norm(want, axis=-1) > 1e-9)
        angle = np.arctan2(np.sum(cross(have, want) * line, axis=-1), np.sum(have * want, axis=-1))
        swivel = quat.from_rotvec(line * np.where(ok, angle, 0.0)[..., None])
        root_delta = quat.mul(swivel, root_delta)
    return root_delta, mid_delta
