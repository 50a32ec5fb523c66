"""Compiled kernels (numba) for the loops numpy can only run as many small calls.

A splice is a few thousand numpy calls on small arrays: forward kinematics over a chain of
eight joints is eight levels of thirty elementwise calls, and numpy's cost per call, not the
arithmetic, is the time (175 us for a 4-frame chain; the kernel takes 3 us). The kernels here
compute what `kinematics.forward_kinematics`, `kinematics.two_bone_ik`, `quat.weighted_average`,
`quat.mul`, `rotate`, `slerp`, `from_rotvec`, `to_rotvec`, `make_continuous`,
`inertialization.inertialize_rotations` and `bvh._parse_motion_fast` compute, with the same
formulas, in one call each; those functions call them (their inputs as the numpy paths take
them, checked there: a kernel takes its arrays' sizes on trust).

numba is an optional extra (`pip install 'motionsplice[fast]'`): without it, or with
MOTIONSPLICE_KERNELS=numpy in the environment, `ENABLED` is False and the callers keep their
numpy paths, which the tests check the kernels against. Compiled code is cached on disk (in
NUMBA_CACHE_DIR if set, else beside this file or in numba's user cache; numba needs the
directory writable: a read-only NUMBA_CACHE_DIR is copied to a temporary one, see
`usable_cache_dir`), so a process loads it in a fraction of a second after the first compile
(about 8 s, once per install); `warm()` compiles or loads every kernel up front (a server does so
before it forks its compute workers).
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from collections.abc import Callable, MutableMapping

import numpy as np


def usable_cache_dir(
    environ: MutableMapping[str, str] = os.environ, writable: Callable[[str], bool] = lambda p: os.access(p, os.W_OK)
) -> str | None:
    """numba caches only in a directory it can write to, and reads NUMBA_CACHE_DIR when it is
    imported: a read-only one (the image's baked cache under a read-only root filesystem) is
    copied to a fresh temporary directory first, which NUMBA_CACHE_DIR then names, so its
    compiled kernels load instead of compiling again. Returns the copy (None: nothing to do)."""
    baked = environ.get("NUMBA_CACHE_DIR")
    if not baked or not os.path.isdir(baked) or writable(baked):
        return None
    try:
        copy = tempfile.mkdtemp(prefix="motionsplice-numba-")
        for folder, _, files in os.walk(baked):  # contents only: the copy must not be read-only too
            target = os.path.join(copy, os.path.relpath(folder, baked))
            os.makedirs(target, exist_ok=True)
            for name in files:
                shutil.copyfile(os.path.join(folder, name), os.path.join(target, name))
    except OSError:  # no writable temporary directory either: numba compiles in memory (`_cached`)
        return None
    atexit.register(shutil.rmtree, copy, True)
    environ["NUMBA_CACHE_DIR"] = copy
    return copy


try:  # pragma: no cover - which branch runs depends on the install
    if os.environ.get("MOTIONSPLICE_KERNELS", "").strip().lower() == "numpy":
        raise ImportError("MOTIONSPLICE_KERNELS=numpy")
    usable_cache_dir()
    from numba import guvectorize, njit
except ImportError:  # pragma: no cover
    guvectorize = njit = None

ENABLED = njit is not None
NAME = "numba" if ENABLED else "numpy"


def writable(x, dtype=np.float64) -> np.ndarray:
    """x as a C-contiguous, writeable array of dtype (copied only where it is not one): numba
    compiles a kernel again, for seconds, for each new argument type, and a read-only array (a
    broadcast view, say) is another type. Every wrapper passes its arrays through this, so each
    kernel has the one signature `warm()` loads."""
    return np.require(x, dtype, ("C", "W"))


def _cached(make):
    """make(cache=True), or where numba finds no writable cache directory (a read-only install
    without NUMBA_CACHE_DIR) make(cache=False): compiled again by every process, but working."""
    try:
        return make(True)
    except RuntimeError as e:  # numba: "cannot cache function ...: no locator available for file ..."
        if "cannot cache" not in str(e):
            raise
        return make(False)


def _compiled(function):
    # error_model "numpy": a division by zero gives inf or nan, as in the numpy paths, not an exception
    if not ENABLED:
        return None
    return _cached(lambda cache: njit(cache=cache, nogil=True, error_model="numpy")(function))


def _elementwise(layout: str, signature: str = "void(float64[:], float64[:], float64[:])"):
    """A generalised ufunc (numpy's broadcasting over leading axes) of float64 vectors."""
    if not ENABLED:
        return lambda function: None
    # numba's GUFunc wrapper adds a Python-level call (0.9 us) in front of the numpy gufunc it holds
    return lambda function: (
        _cached(lambda cache: guvectorize([signature], layout, nopython=True, cache=cache)(function)).ufunc
    )


# -- scalar helpers, compiled first: the elementwise kernels below compile as they are defined,
#    and every kernel calls these rather than writing the products out again
@_compiled
def _mul(ax, ay, az, aw, bx, by, bz, bw):  # pragma: no cover - compiled
    """The Hamilton product a * b, as `quat.mul`, of two quaternions' components."""
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@_compiled
def _from_rotvec(x, y, z):  # pragma: no cover - compiled
    angle = np.sqrt(x * x + y * y + z * z)
    scale = 0.5 if angle == 0.0 else np.sin(0.5 * angle) / angle
    return x * scale, y * scale, z * scale, np.cos(0.5 * angle)


@_compiled
def _rotate(qx, qy, qz, qw, vx, vy, vz):  # pragma: no cover - compiled
    tx, ty, tz = 2.0 * (qy * vz - qz * vy), 2.0 * (qz * vx - qx * vz), 2.0 * (qx * vy - qy * vx)
    return vx + qw * tx + (qy * tz - qz * ty), vy + qw * ty + (qz * tx - qx * tz), vz + qw * tz + (qx * ty - qy * tx)


@_compiled
def _to_rotvec(x, y, z, w):  # pragma: no cover - compiled
    """The rotation vector of a quaternion's components, angle in [0, pi], as `quat.to_rotvec`."""
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    sin_half = np.sqrt(x * x + y * y + z * z)
    scale = 2.0 * np.arctan2(sin_half, w) / sin_half if sin_half > 0.0 else 0.0
    return x * scale, y * scale, z * scale


@_elementwise("(n),(n)->(n)")
def quat_mul(a, b, out):  # pragma: no cover - compiled
    """Hamilton product a * b of (..., 4) quaternions, as `quat.mul` (2-9x faster a call)."""
    out[0], out[1], out[2], out[3] = _mul(a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3])


@_elementwise("(n),(m)->(m)")
def quat_rotate(q, v, out):  # pragma: no cover - compiled
    """Vectors (..., 3) rotated by unit quaternions (..., 4), as `quat.rotate`."""
    out[0], out[1], out[2] = _rotate(q[0], q[1], q[2], q[3], v[0], v[1], v[2])


def _forward_kinematics(parents, root_pos, local_rot, offsets):  # pragma: no cover - compiled
    """(F, J, 3) positions and (F, J, 4) rotations; offsets (1 or F, J, 3); parents topological."""
    frames, joints = local_rot.shape[0], local_rot.shape[1]
    per_frame = offsets.shape[0] > 1
    pos = np.empty((frames, joints, 3))
    rot = np.empty((frames, joints, 4))
    for f in range(frames):
        o = f if per_frame else 0
        for j in range(joints):
            bx, by, bz, bw = local_rot[f, j, 0], local_rot[f, j, 1], local_rot[f, j, 2], local_rot[f, j, 3]
            p = parents[j]
            if p < 0:
                rot[f, j, 0], rot[f, j, 1], rot[f, j, 2], rot[f, j, 3] = bx, by, bz, bw
                pos[f, j, 0], pos[f, j, 1], pos[f, j, 2] = root_pos[f, 0], root_pos[f, 1], root_pos[f, 2]
                continue
            ax, ay, az, aw = rot[f, p, 0], rot[f, p, 1], rot[f, p, 2], rot[f, p, 3]
            rot[f, j, 0], rot[f, j, 1], rot[f, j, 2], rot[f, j, 3] = _mul(ax, ay, az, aw, bx, by, bz, bw)
            # the offset rotated by the parent's world rotation, as quat.rotate
            vx, vy, vz = offsets[o, j, 0], offsets[o, j, 1], offsets[o, j, 2]
            tx, ty, tz = 2.0 * (ay * vz - az * vy), 2.0 * (az * vx - ax * vz), 2.0 * (ax * vy - ay * vx)
            pos[f, j, 0] = pos[f, p, 0] + vx + aw * tx + (ay * tz - az * ty)
            pos[f, j, 1] = pos[f, p, 1] + vy + aw * ty + (az * tx - ax * tz)
            pos[f, j, 2] = pos[f, p, 2] + vz + aw * tz + (ax * ty - ay * tx)
    return pos, rot


def _weighted_average(q, w, heaviest, sin_tolerance, squarings, converged):  # pragma: no cover
    """Markley's mean of q (K, N, 4) with weights w (K,) (>= 0, summing to 1) for each of the N
    elements, as `quat.weighted_average`: the certified normalised sum, else M squared `squarings`
    times from M q[heaviest]. Returns the (N, 4) means (either sign) and an (N,) mask of those the
    iteration left unconverged. Scalar loops throughout: an array expression here would allocate
    per element."""
    count, elements = q.shape[0], q.shape[1]
    out = np.empty((elements, 4))
    slow = np.zeros(elements, dtype=np.bool_)
    aligned = np.empty((count, 4))
    mean = np.empty(4)
    image = np.empty(4)
    m = np.empty((4, 4))
    power = np.empty((4, 4))
    square = np.empty((4, 4))
    for n in range(elements):
        for k in range(count):
            dot = 0.0
            for i in range(4):
                dot += q[k, n, i] * q[heaviest, n, i]
            sign = -1.0 if dot < 0 else 1.0
            for i in range(4):
                aligned[k, i] = sign * q[k, n, i]
        for i in range(4):
            total = 0.0
            for k in range(count):
                total += w[k] * aligned[k, i]
            mean[i] = total
        norm = np.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2 + mean[3] ** 2)
        for i in range(4):
            mean[i] /= norm
            image[i] = 0.0
        rho = 0.0
        for k in range(count):
            c = 0.0
            for i in range(4):
                c += aligned[k, i] * mean[i]
            rho += w[k] * c * c
            for i in range(4):
                image[i] += w[k] * c * aligned[k, i]
        residual = 0.0
        for i in range(4):
            residual += (image[i] - rho * mean[i]) ** 2
        if np.sqrt(residual) <= sin_tolerance * (2.0 * rho - 1.0):
            out[n] = mean
            continue
        for i in range(4):
            for j in range(4):
                total = 0.0
                for k in range(count):
                    total += w[k] * q[k, n, i] * q[k, n, j]
                m[i, j] = total
                power[i, j] = total
        for _ in range(squarings):
            for i in range(4):
                for j in range(4):
                    square[i, j] = (
                        power[i, 0] * power[0, j]
                        + power[i, 1] * power[1, j]
                        + power[i, 2] * power[2, j]
                        + power[i, 3] * power[3, j]
                    )
            power[:, :] = square
        for i in range(4):  # image = M q[heaviest]
            image[i] = (
                m[i, 0] * q[heaviest, n, 0]
                + m[i, 1] * q[heaviest, n, 1]
                + m[i, 2] * q[heaviest, n, 2]
                + m[i, 3] * q[heaviest, n, 3]
            )
        for i in range(4):
            mean[i] = power[i, 0] * image[0] + power[i, 1] * image[1] + power[i, 2] * image[2] + power[i, 3] * image[3]
        norm = np.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2 + mean[3] ** 2)
        for i in range(4):
            mean[i] /= norm
        rayleigh = 0.0
        for i in range(4):
            image[i] = m[i, 0] * mean[0] + m[i, 1] * mean[1] + m[i, 2] * mean[2] + m[i, 3] * mean[3]
            rayleigh += image[i] * mean[i]
        residual = 0.0
        for i in range(4):
            residual += (image[i] - rayleigh * mean[i]) ** 2
        slow[n] = np.sqrt(residual) > converged
        out[n] = mean
    return out, slow


# a gufunc's output length must come from an input: these take a (4,) or (3,) array of the
# output's length (its values unused) as their second argument
@_elementwise("(n),(m)->(m)")
def quat_from_rotvec(v, like, out):  # pragma: no cover - compiled
    """Unit quaternions (..., 4) of rotation vectors (..., 3), as `quat.from_rotvec`."""
    out[0], out[1], out[2], out[3] = _from_rotvec(v[0], v[1], v[2])


@_elementwise("(n),(m)->(m)")
def quat_to_rotvec(q, like, out):  # pragma: no cover - compiled
    """Rotation vectors (..., 3) of quaternions (..., 4), angle in [0, pi], as `quat.to_rotvec`."""
    out[0], out[1], out[2] = _to_rotvec(q[0], q[1], q[2], q[3])


@_elementwise("(n),(n),()->(n)", "void(float64[:], float64[:], float64, float64[:])")
def quat_slerp(a, b, t, out):  # pragma: no cover - compiled
    """Spherical interpolation from a to b (the shortest way) at t, as `quat.slerp`."""
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    sign = 1.0
    if dot < 0:
        sign, dot = -1.0, -dot
    theta = np.arccos(min(dot, 1.0))
    sin_theta = np.sin(theta)
    if sin_theta < 1e-8:
        wa, wb = 1.0 - t, t
    else:
        wa, wb = np.sin((1.0 - t) * theta) / sin_theta, np.sin(t * theta) / sin_theta
    wb *= sign
    x, y, z, w = wa * a[0] + wb * b[0], wa * a[1] + wb * b[1], wa * a[2] + wb * b[2], wa * a[3] + wb * b[3]
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    out[0], out[1], out[2], out[3] = x / norm, y / norm, z / norm, w / norm


def _rotation_between(ax, ay, az, bx, by, bz):  # pragma: no cover - compiled
    """As `kinematics.rotation_between` for one pair of directions."""
    na = max(np.sqrt(ax * ax + ay * ay + az * az), 1e-300)
    nb = max(np.sqrt(bx * bx + by * by + bz * bz), 1e-300)
    ax, ay, az, bx, by, bz = ax / na, ay / na, az / na, bx / nb, by / nb, bz / nb
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    sine = np.sqrt(cx * cx + cy * cy + cz * cz)
    cosine = min(max(ax * bx + ay * by + az * bz, -1.0), 1.0)
    if sine > 1e-12:
        ux, uy, uz = cx / sine, cy / sine, cz / sine
    elif cosine < 0:  # opposite: half a turn about an axis perpendicular to a
        if abs(ax) < 0.9:  # a x (1, 0, 0)
            ux, uy, uz = 0.0, az, -ay
        else:  # a x (0, 1, 0)
            ux, uy, uz = -az, 0.0, ax
        norm = max(np.sqrt(ux * ux + uy * uy + uz * uz), 1e-300)
        ux, uy, uz = ux / norm, uy / norm, uz / norm
    else:
        ux = uy = uz = 0.0
    angle = np.arctan2(sine, cosine)
    return _from_rotvec(ux * angle, uy * angle, uz * angle)


def _two_bone_ik(root, mid, end, target, pole, use_pole, hint, min_inner_rad):  # pragma: no cover
    """As `kinematics.two_bone_ik` for (N, 3) points (pole, where use_pole, and hint: (N, 3), or
    (1, 3) for one all share): (N, 4) root and mid deltas."""
    count = root.shape[0]
    root_delta = np.empty((count, 4))
    mid_delta = np.empty((count, 4))
    cos_inner = np.cos(min_inner_rad)
    for n in range(count):
        rx, ry, rz = root[n, 0], root[n, 1], root[n, 2]
        mx, my, mz = mid[n, 0], mid[n, 1], mid[n, 2]
        ex, ey, ez = end[n, 0], end[n, 1], end[n, 2]
        gx, gy, gz = target[n, 0], target[n, 1], target[n, 2]
        upper = np.sqrt((mx - rx) ** 2 + (my - ry) ** 2 + (mz - rz) ** 2)
        lower = np.sqrt((ex - mx) ** 2 + (ey - my) ** 2 + (ez - mz) ** 2)
        closest = np.sqrt(max(upper**2 + lower**2 - 2 * upper * lower * cos_inner, 0.0))
        distance = np.sqrt((gx - rx) ** 2 + (gy - ry) ** 2 + (gz - rz) ** 2)
        reach = min(max(distance, max(closest, abs(upper - lower) + 1e-6)), upper + lower - 1e-6)
        tx, ty, tz = rx - mx, ry - my, rz - mz  # to the root
        dx, dy, dz = ex - mx, ey - my, ez - mz  # to the end
        ax, ay, az = ty * dz - tz * dy, tz * dx - tx * dz, tx * dy - ty * dx
        if np.sqrt(ax * ax + ay * ay + az * az) < 1e-9 * upper * lower:  # straight: bend about the hint
            ux, uy, uz = tx / upper, ty / upper, tz / upper
            h = hint[n if hint.shape[0] > 1 else 0]
            along = h[0] * ux + h[1] * uy + h[2] * uz
            ax, ay, az = h[0] - along * ux, h[1] - along * uy, h[2] - along * uz
            if np.sqrt(ax * ax + ay * ay + az * az) < 1e-9:  # u x (0, 0, 1)
                ax, ay, az = uy, -ux, 0.0
        norm = np.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax / norm, ay / norm, az / norm
        current = np.arccos(min(max((tx * dx + ty * dy + tz * dz) / (upper * lower), -1.0), 1.0))
        wanted = np.arccos(min(max((upper**2 + lower**2 - reach**2) / (2 * upper * lower), -1.0), 1.0))
        turn = wanted - current
        mqx, mqy, mqz, mqw = _from_rotvec(ax * turn, ay * turn, az * turn)
        nx, ny, nz = _rotate(mqx, mqy, mqz, mqw, dx, dy, dz)
        qx, qy, qz, qw = _rotation_between(mx + nx - rx, my + ny - ry, mz + nz - rz, gx - rx, gy - ry, gz - rz)
        if use_pole:
            lx, ly, lz = gx - rx, gy - ry, gz - rz
            norm = np.sqrt(lx * lx + ly * ly + lz * lz)
            lx, ly, lz = lx / norm, ly / norm, lz / norm
            bx, by, bz = _rotate(qx, qy, qz, qw, mx - rx, my - ry, mz - rz)
            along = bx * lx + by * ly + bz * lz
            hx, hy, hz = bx - along * lx, by - along * ly, bz - along * lz
            k = n if pole.shape[0] > 1 else 0
            px, py, pz = pole[k, 0], pole[k, 1], pole[k, 2]
            along = px * lx + py * ly + pz * lz
            wx, wy, wz = px - along * lx, py - along * ly, pz - along * lz
            angle = 0.0
            if np.sqrt(hx * hx + hy * hy + hz * hz) > 1e-9 and np.sqrt(wx * wx + wy * wy + wz * wz) > 1e-9:
                cx, cy, cz = hy * wz - hz * wy, hz * wx - hx * wz, hx * wy - hy * wx
                angle = np.arctan2(cx * lx + cy * ly + cz * lz, hx * wx + hy * wy + hz * wz)
            sx, sy, sz, sw = _from_rotvec(lx * angle, ly * angle, lz * angle)
            qx, qy, qz, qw = _mul(sx, sy, sz, sw, qx, qy, qz, qw)
        root_delta[n, 0], root_delta[n, 1], root_delta[n, 2], root_delta[n, 3] = qx, qy, qz, qw
        mid_delta[n, 0], mid_delta[n, 1], mid_delta[n, 2], mid_delta[n, 3] = mqx, mqy, mqz, mqw
    return root_delta, mid_delta


def _log_relative(q, anchor):  # pragma: no cover - compiled
    """rotvec(q * anchor^-1) of two (4,) quaternions, as `quat.to_rotvec(quat.mul(q, conj(anchor)))`."""
    x, y, z, w = _mul(q[0], q[1], q[2], q[3], -anchor[0], -anchor[1], -anchor[2], anchor[3])
    return _to_rotvec(x, y, z, w)


def _inertialize(prev, new, fps, durations, match_acceleration, eps):  # pragma: no cover - compiled
    """As `inertialization.inertialize_rotations` (rotation_offsets, transition_time_s,
    decay_coefficients and decay, joint by joint): (F, J, 4) rotations and (J,) t1."""
    frames, joints = new.shape[0], new.shape[1]
    count = prev.shape[0]
    out = new.copy()
    t1_out = np.empty(joints)
    r0, w0, a0 = np.empty(3), np.empty(3), np.empty(3)
    c1, c2, d1, d2 = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    coefficients = np.empty((6, 3))
    at_switch = np.empty(4)
    for j in range(joints):
        last = prev[count - 1, j]
        c1[:] = 0.0
        c2[:] = 0.0
        if count >= 3:  # the quadratic through A's last three frames, about its last
            u0 = _log_relative(prev[count - 3, j], last)
            u1 = _log_relative(prev[count - 2, j], last)
            for i in range(3):
                c2[i] = 0.5 * (u0[i] - 2.0 * u1[i])
                c1[i] = c2[i] - u1[i]
        elif count == 2:
            u0 = _log_relative(prev[0, j], last)
            for i in range(3):
                c1[i] = -u0[i]
        sx, sy, sz, sw = _from_rotvec(c1[0] + c2[0], c1[1] + c2[1], c1[2] + c2[2])  # A at the switch
        at_switch[0], at_switch[1], at_switch[2], at_switch[3] = _mul(
            sx, sy, sz, sw, last[0], last[1], last[2], last[3]
        )
        d1[:] = 0.0
        d2[:] = 0.0
        if frames >= 3:  # B's quadratic through its first three frames
            b1 = _log_relative(new[1, j], new[0, j])
            b2 = _log_relative(new[2, j], new[0, j])
            for i in range(3):
                d2[i] = 0.5 * (b2[i] - 2.0 * b1[i])
                d1[i] = b1[i] - d2[i]
        elif frames == 2:
            b1 = _log_relative(new[1, j], new[0, j])
            for i in range(3):
                d1[i] = b1[i]
        offset = _log_relative(at_switch, new[0, j])
        for i in range(3):
            r0[i] = offset[i]
            w0[i] = (c1[i] + 2.0 * c2[i]) * fps - d1[i] * fps
            a0[i] = 2.0 * c2[i] * fps**2 - 2.0 * d2[i] * fps**2
        angle = np.sqrt(r0[0] ** 2 + r0[1] ** 2 + r0[2] ** 2)
        along = 0.0
        if angle > eps:
            along = (w0[0] * r0[0] + w0[1] * r0[1] + w0[2] * r0[2]) / max(angle, eps)
        t1 = durations[j]
        if angle * along < 0:  # heading home fast enough to overshoot: Bollo's t1 <= -5 x0 / v0
            t1 = min(t1, -5.0 * angle / along)
        t1 = max(t1, eps)
        t1_out[j] = t1
        if not match_acceleration:
            for i in range(3):
                a0[i] = (-8.0 * w0[i] * t1 - 20.0 * r0[i]) / t1**2
        for i in range(3):
            x0, v0, acc = r0[i], w0[i], a0[i]
            coefficients[0, i] = x0
            coefficients[1, i] = v0
            coefficients[2, i] = 0.5 * acc
            coefficients[3, i] = -(3 * acc * t1**2 + 12 * v0 * t1 + 20 * x0) / (2 * t1**3)
            coefficients[4, i] = (3 * acc * t1**2 + 16 * v0 * t1 + 30 * x0) / (2 * t1**4)
            coefficients[5, i] = -(acc * t1**2 + 6 * v0 * t1 + 12 * x0) / (2 * t1**5)
        k = coefficients
        for f in range(frames):
            t = f / fps
            if not t < t1:
                break  # B itself from here on (out is its copy)
            qx, qy, qz, qw = _from_rotvec(
                k[0, 0] + t * (k[1, 0] + t * (k[2, 0] + t * (k[3, 0] + t * (k[4, 0] + t * k[5, 0])))),
                k[0, 1] + t * (k[1, 1] + t * (k[2, 1] + t * (k[3, 1] + t * (k[4, 1] + t * k[5, 1])))),
                k[0, 2] + t * (k[1, 2] + t * (k[2, 2] + t * (k[3, 2] + t * (k[4, 2] + t * k[5, 2])))),
            )
            out[f, j, 0], out[f, j, 1], out[f, j, 2], out[f, j, 3] = _mul(
                qx, qy, qz, qw, new[f, j, 0], new[f, j, 1], new[f, j, 2], new[f, j, 3]
            )
    return out, t1_out


def _make_continuous(q):  # pragma: no cover - compiled
    """(F, N, 4) with each quaternion's sign flipped wherever it lies in the other hemisphere
    from the one before it (as flipped), as `quat.make_continuous` along axis 0."""
    out = q.copy()
    for n in range(q.shape[1]):
        sign = 1.0
        for f in range(1, q.shape[0]):
            dot = q[f, n, 0] * q[f - 1, n, 0] + q[f, n, 1] * q[f - 1, n, 1]
            dot += q[f, n, 2] * q[f - 1, n, 2] + q[f, n, 3] * q[f - 1, n, 3]
            if dot < 0:
                sign = -sign
            if sign < 0:
                for i in range(4):
                    out[f, n, i] = -q[f, n, i]
    return out


def _parse_decimals(body, frames, width, max_places, powers):  # pragma: no cover - compiled
    """A BVH motion table of plain decimals, as `bvh._parse_motion_fast` reads it: (frames *
    width,) values and whether the body was one (else the caller asks numpy.loadtxt). Each
    value is its digits as one exact integer divided by 10**(digits after the point): exact
    doubles and IEEE division, so bit for bit what strtod gives. The layout: `width` tokens a
    line, blank lines anywhere, "\r" only in "\r\n"; a token is an optional sign, digits and at
    most one point, at most max_places digits and point."""
    count = frames * width
    out = np.empty(count)
    size = body.shape[0]
    k = 0  # tokens read
    on_line = 0  # tokens on the current line
    i = 0
    while i < size:
        c = body[i]
        if c == 32 or c == 9:
            i += 1
            continue
        if c == 13:
            if i + 1 >= size or body[i + 1] != 10:
                return out, False
            i += 1
            continue
        if c == 10:
            if on_line != 0 and on_line != width:
                return out, False
            on_line = 0
            i += 1
            continue
        negative = c == 45
        if c == 45 or c == 43:
            i += 1
        digits = 0
        places = 0
        after = -1  # digits after the point, once there is one
        value = 0
        while i < size:
            c = body[i]
            if 48 <= c <= 57:
                value = value * 10 + (c - 48)
                digits += 1
                places += 1
                if after >= 0:
                    after += 1
            elif c == 46:
                if after >= 0:
                    return out, False
                after = 0
                places += 1
            elif c == 32 or c == 9 or c == 10 or c == 13:
                break
            else:  # a sign inside a token, an exponent, any other byte: loadtxt's business
                return out, False
            if places > max_places:
                return out, False
            i += 1
        if digits == 0 or k >= count or on_line >= width:
            return out, False
        number = value / powers[max(after, 0)]
        out[k] = -number if negative else number
        k += 1
        on_line += 1
    return out, k == count and (on_line == 0 or on_line == width)


forward_kinematics_kernel = _compiled(_forward_kinematics)
weighted_average_kernel = _compiled(_weighted_average)
if ENABLED:  # the helpers defined after the elementwise kernels (the others compile at their first call)
    _rotation_between, _log_relative = (_compiled(f) for f in (_rotation_between, _log_relative))
two_bone_ik_kernel = _compiled(_two_bone_ik)
inertialize_kernel = _compiled(_inertialize)
make_continuous_kernel = _compiled(_make_continuous)
parse_decimals_kernel = _compiled(_parse_decimals)


def warm() -> None:
    """Compile (or load from the disk cache) every kernel for the argument types the library uses."""
    if not ENABLED:
        return
    parents = np.array([-1, 0], dtype=np.int64)
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (1, 2, 1))
    forward_kinematics_kernel(parents, np.zeros((1, 3)), rot, np.zeros((1, 2, 3)))
    weighted_average_kernel(rot.reshape(2, 1, 4), np.array([0.5, 0.5]), 0, 1e-5, 4, 1e-9)
    limb = [np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, -0.3, 0.0]]), np.array([[0.0, -0.5, 0.1]])]
    two_bone_ik_kernel(*limb, limb[2], limb[2], True, limb[2], 0.0)
    inertialize_kernel(rot, rot, 60.0, np.ones(2), True, 1e-12)
    make_continuous_kernel(rot)
    parse_decimals_kernel(np.frombuffer(b"1 -2.5\n", dtype=np.uint8), 1, 2, 15, 10.0 ** np.arange(17))
