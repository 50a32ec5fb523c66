"""Vectorised unit-quaternion maths, scalar-last (x, y, z, w) like scipy and glTF.

Every function broadcasts over leading axes, so a whole clip `(F, J, 4)` is one call.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from motionsplice.core import kernels

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
_CONJ = np.array([-1.0, -1.0, -1.0, 1.0])
_ROTVEC_LIKE = np.zeros(3)  # the compiled to_rotvec's output length


def _components_error(*arrays: np.ndarray) -> ValueError:
    """What the compiled paths raise where numpy would (a kernel takes an array's last axis, the
    4 components of a quaternion or 3 of a vector, on trust and would read past it)."""
    return ValueError(f"quaternions must be (..., 4) and vectors (..., 3), got {[a.shape for a in arrays]}")


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# a * b = L(a) @ b, L(a) = a[..., _L_INDEX] * _L_SIGN: the left-multiplication matrix of a
_L_INDEX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_L_SIGN = np.array([[1.0, -1.0, 1.0, 1.0], [1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, 1.0], [-1.0, -1.0, -1.0, 1.0]])
_MATRIX_MUL_MAX = 2048  # array sizes (512 quaternions) up to which the matrix form is faster


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if kernels.ENABLED:
        if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
            raise _components_error(a, b)
        return kernels.quat_mul(a, b)
    if a.size <= _MATRIX_MUL_MAX and b.size <= _MATRIX_MUL_MAX:
        # small arrays (a splice makes hundreds of these calls): numpy's per-call cost is most of
        # the time, and the matrix form is 3 calls instead of about 30 (2-4x faster)
        return ((a[..., _L_INDEX] * _L_SIGN) @ b[..., None])[..., 0]
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    # components written into one array: no moveaxis/stack per call; the matrix form's stacked
    # 4x4 products are 5x slower on whole clips
    out = np.empty((*np.broadcast_shapes(a.shape[:-1], b.shape[:-1]), 4))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def conj(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    return np.asarray(q, dtype=float) * _CONJ


inv = conj


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4): v + w t + u x t, t = 2 u x v."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    if kernels.ENABLED:
        if q.shape[-1:] != (4,) or v.shape[-1:] != (3,):
            raise _components_error(q, v)
        return kernels.quat_rotate(q, v)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    out = np.empty((*np.broadcast_shapes(q.shape[:-1], v.shape[:-1]), 3))
    out[..., 0] = vx + w * tx + (y * tz - z * ty)
    out[..., 1] = vy + w * ty + (z * tx - x * tz)
    out[..., 2] = vz + w * tz + (x * ty - y * tx)
    return out


def canonical(q: np.ndarray) -> np.ndarray:
    """Same rotation with w >= 0 (q and -q are one rotation)."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., 3:] < 0, -q, q)


def align_hemisphere(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip q where it lies in the other hemisphere from reference, for blending."""
    q = np.asarray(q, dtype=float)
    dot = np.sum(q * reference, axis=-1, keepdims=True)
    return np.where(dot < 0, -q, q)


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Remove sign flips along a time axis so consecutive quaternions are in one hemisphere."""
    q = np.moveaxis(np.asarray(q, dtype=float), axis, 0)
    if kernels.ENABLED and q.ndim >= 2 and len(q) and q.shape[-1] == 4:  # a copy, flipped in one compiled pass
        flat = kernels.make_continuous_kernel(kernels.writable(q).reshape(len(q), -1, 4))
        return np.moveaxis(flat.reshape(q.shape), 0, axis)
    q = q.copy()
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumsum(dots < 0, axis=0) % 2
    q[1:] = np.where(flips[..., None] == 1, -q[1:], q[1:])
    return np.moveaxis(q, 0, axis)


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation, shortest path; t broadcasts against the leading axes."""
    a = np.asarray(a, dtype=float)
    t = np.asarray(t, dtype=float)
    if t.ndim < a.ndim:
        t = t.reshape(t.shape + (1,) * (a.ndim - t.ndim))
    if kernels.ENABLED:  # one value per quaternion: t without its components' axis
        b = np.asarray(b, dtype=float)
        if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
            raise _components_error(a, b)
        if t.ndim and t.shape[-1] != 1:
            raise ValueError(f"slerp: t {t.shape} must broadcast against the quaternions' leading axes {a.shape[:-1]}")
        return kernels.quat_slerp(a, b, t[..., 0])
    b = align_hemisphere(b, a)
    dot = np.clip(np.sum(a * b, axis=-1, keepdims=True), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-8
    safe = np.where(small, 1.0, sin_theta)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


SQUARINGS = 4  # M^16: the mean to 1e-5 degrees on every real example stack (bench/quat_average.py)
_CONVERGED = 1e-9  # |M v - (v.M v) v| below which v is taken as M's principal eigenvector
NLERP_TOLERANCE_DEG = 1e-3  # a normalised sum kept where it is certified this close to Markley's mean


def weighted_average(q: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean of quaternions along axis 0: Markley's, the principal eigenvector v of
    M = sum w q q^T (weights >= 0), for any spread (unlike a normalised linear sum alone).

    q: (K, ..., 4), weights: (K,). First the hemisphere-aligned normalised sum n of every element
    (nearby examples: most of a blend), with a certificate of its distance to v: for
    r = M n - rho n, rho = n.M n, sin(angle(n, v)) <= |r| / (2 rho - 1) (Davis-Kahan; M's other
    eigenvalues are at most 1 - rho, as trace M = 1). n stands where that angle is within
    NLERP_TOLERANCE_DEG (as a rotation); elsewhere `_markley_power`. Each element's mean depends
    on its examples and the weights only, never on the call's other elements, so a pose blended
    alone (a candidate's apex) is the same as that frame of a whole blended track.
    """
    q = np.asarray(q, dtype=float)
    w = np.asarray(weights, dtype=float)
    if np.any(w < 0) or not w.sum() > 0:
        return weighted_average_eigh(q, w)
    w = w / w.sum()
    sin_tolerance = np.sin(np.radians(0.5 * NLERP_TOLERANCE_DEG))
    if len(w) != len(q) or q.shape[-1:] != (4,):
        raise ValueError(f"weighted_average: {len(w)} weights for quaternions {q.shape}")
    if kernels.ENABLED:  # the same steps, element by element, in one compiled call
        flat = kernels.writable(q).reshape(len(q), -1, 4)
        w = kernels.writable(w)
        mean, slow = kernels.weighted_average_kernel(flat, w, int(np.argmax(w)), sin_tolerance, SQUARINGS, _CONVERGED)
        if np.any(slow):
            mean[slow] = weighted_average_eigh(flat[:, slow], w)
        return canonical(mean.reshape(q.shape[1:]))
    flip = np.sum(q * q[int(np.argmax(w))], axis=-1, keepdims=True) < 0
    aligned = np.where(flip, -q, q)
    wk = w.reshape((-1,) + (1,) * (q.ndim - 1))  # sums over the examples, element by element
    mean = np.sum(wk * aligned, axis=0)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    cosines = np.sum(aligned * mean, axis=-1, keepdims=True)  # (K, ..., 1)
    rho = np.sum(wk * cosines * cosines, axis=0)  # (..., 1): the Rayleigh quotient n.M n
    residual = np.sum(wk * cosines * aligned, axis=0) - rho * mean
    bound = sin_tolerance * (2.0 * rho[..., 0] - 1.0)
    uncertain = ~(np.linalg.norm(residual, axis=-1) <= bound)
    if np.any(uncertain):
        mean[uncertain] = _markley_power(q[:, uncertain], w)
    return canonical(mean)


def _markley_power(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Markley's mean of (K, ..., 4) by power iteration, weights (K,) >= 0 summing to 1: M squared
    `SQUARINGS` times, from M times the heaviest example, so the error shrinks as (second / first
    eigenvalue)^17, and a blend-sized call costs half of numpy's `eigh` of M. Where that has not
    converged (examples nearly opposite with nearly equal weights: a close second eigenvalue),
    the mean is `weighted_average_eigh`'s."""
    columns = np.moveaxis(q, 0, -1)  # (..., 4, K)
    # (..., 4, 4): eigenvalues in [0, 1], the largest >= 1/4, so M^16 neither overflows nor vanishes
    m = (columns * w) @ np.swapaxes(columns, -1, -2)
    mean = (m @ q[int(np.argmax(w)), ..., None])[..., 0]
    power = m
    for _ in range(SQUARINGS):
        power = power @ power
    mean = (power @ mean[..., None])[..., 0]
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    image = (m @ mean[..., None])[..., 0]
    residual = image - np.sum(image * mean, axis=-1, keepdims=True) * mean
    slow = np.linalg.norm(residual, axis=-1) > _CONVERGED
    if np.any(slow):
        mean[slow] = weighted_average_eigh(q[:, slow], w)
    return mean


def weighted_average_eigh(q: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The same mean by numpy's eigen-decomposition (the previous implementation: the reference
    `bench/quat_average.py` measures `weighted_average` against)."""
    q = np.asarray(q, dtype=float)
    w = np.asarray(weights, dtype=float)
    m = np.einsum("k,k...i,k...j->...ij", w, q, q)
    _, vecs = np.linalg.eigh(m)
    mean = vecs[..., :, -1]
    return canonical(align_hemisphere(mean, np.sum(w.reshape((-1,) + (1,) * (q.ndim - 1)) * q, axis=0)))


def from_euler(order: str, angles_deg: np.ndarray) -> np.ndarray:
    """Intrinsic Euler angles in degrees, axes in the given order (BVH convention), -> quats.

    "ZYX" means q = qz(a0) * qy(a1) * qx(a2). Tait-Bryan orders (three distinct axes) use a
    closed form (several times faster than scipy on whole clips); others go through scipy.
    """
    order = order.upper()
    angles = np.asarray(angles_deg, dtype=float)
    if len(order) != 3 or set(order) != {"X", "Y", "Z"}:
        flat = angles.reshape(-1, 3)
        q = Rotation.from_euler(order, flat, degrees=True).as_quat()
        return q.reshape((*angles.shape[:-1], 4))
    i, j, k = ("XYZ".index(a) for a in order)
    # e_i x e_j = sign * e_k: +1 for cyclic orders (XYZ, YZX, ZXY), -1 otherwise
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    half = angles * (np.pi / 360.0)  # half angles in radians
    s = np.sin(half)
    c = np.cos(half, out=half)  # half is not needed after this
    s0, s1, s2 = s[..., 0], s[..., 1], s[..., 2]
    c0, c1, c2 = c[..., 0], c[..., 1], c[..., 2]
    # product of the three axis rotations, expanded: (s0 e_i, c0)(s1 e_j, c1)(s2 e_k, c2)
    c0c1, s0s1, s0c1, c0s1 = c0 * c1, s0 * s1, s0 * c1, c0 * s1
    out = np.empty((*angles.shape[:-1], 4))
    out[..., i] = s0c1 * c2 + sign * c0s1 * s2
    out[..., j] = c0s1 * c2 - sign * s0c1 * s2
    out[..., k] = c0c1 * s2 + sign * s0s1 * c2
    out[..., 3] = c0c1 * c2 - sign * s0s1 * s2
    return out


def to_euler(order: str, q: np.ndarray) -> np.ndarray:
    """Quaternions -> intrinsic Euler angles (degrees) in the given axis order."""
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, 4)
    e = Rotation.from_quat(flat).as_euler(order.upper(), degrees=True)
    return e.reshape((*q.shape[:-1], 3))


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3), angle in [0, pi] (as scipy's as_rotvec; numpy here, because a
    splice calls this on small arrays dozens of times, where scipy's per-call cost dominates)."""
    if kernels.ENABLED:
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (4,):
            raise _components_error(q)
        return kernels.quat_to_rotvec(q, _ROTVEC_LIKE)
    q = canonical(q)
    v = q[..., :3]
    sin_half = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., 3:])
    return v * (angle / np.where(sin_half > 0.0, sin_half, 1.0))


def from_rotvec(v: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors (..., 3) (as scipy's from_rotvec)."""
    v = np.asarray(v, dtype=float)
    if kernels.ENABLED:
        if v.shape[-1:] != (3,):
            raise _components_error(v)
        return kernels.quat_from_rotvec(v, IDENTITY)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.empty((*v.shape[:-1], 4))
    out[..., :3] = v * (0.5 * np.sinc(angle / (2.0 * np.pi)))  # sin(angle/2)/angle, exact at 0
    out[..., 3:] = np.cos(0.5 * angle)
    return out


def yaw(q: np.ndarray) -> np.ndarray:
    """Heading quaternion about +Y that best matches q's rotation of +Z (twist about Y)."""
    fwd = rotate(q, np.array([0.0, 0.0, 1.0]))
    return from_yaw(np.arctan2(fwd[..., 0], fwd[..., 2]))


def from_yaw(angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotation about +Y by angle (radians); 0 faces +Z, +pi/2 faces +X."""
    a = np.asarray(angle_rad, dtype=float) * 0.5
    out = np.zeros((*a.shape, 4))
    out[..., 1] = np.sin(a)
    out[..., 3] = np.cos(a)
    return out


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) between unit quaternions."""
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))
