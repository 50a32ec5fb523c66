"""Transitions by inertialization (Bollo, "Inertialization: High-Performance Animation
Transitions in Gears of War", GDC 2018; DESIGN.md Sec. 9c).

At a switch from motion A to motion B at time t0, B plays at once and the difference between
the two at the switch, x0 = A(t0) - B(t0), together with its rate v0 (and acceleration a0),
decays to zero over t1 seconds by a quintic x(t) with x(t1) = x'(t1) = x''(t1) = 0:

    x(t) = A t^5 + B t^4 + C t^3 + a0/2 t^2 + v0 t + x0.

The output is B plus the decaying offset, so position and velocity are continuous at the
switch (and acceleration too when a0 is the measured difference), and after t1 it is B exactly.
Unlike a cross-fade it needs no second pose stream after the switch and never holds either
motion still, so an arm leaving its swing for a reach never detours through a rest pose.

Rotations: per joint the offset is the rotation vector r0 = rotvec(A * B^-1) (in the parent's
frame) with the angular velocity and acceleration differences as v0 and a0; each component
decays by its own quintic over the joint's t1, and the result is exp(x(t)) * B(t).

API (pure, vectorised over joints):
- ``decay_coefficients(x0, v0, a0, t1)`` and ``decay(coefficients, t)``: the quintic.
- ``transition_time_s(x0, v0, duration_s)``: shortens t1 where the offset would otherwise
  overshoot (x0 v0 < 0: t1 <= -5 x0 / v0, Bollo's rule).
- ``inertialize_rotations(prev (3, J, 4), new (F, J, 4), fps, duration_s)``: the switch.
  prev holds A's last three frames before the switch (for rate and acceleration), new B's
  frames from the switch on; returns B with the decaying offset (F, J, 4) and each joint's t1.
"""

from __future__ import annotations

import numpy as np

from motionsplice.core import kernels, quat

_EPS = 1e-12


def decay_coefficients(x0: np.ndarray, v0: np.ndarray, a0: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """(6, ...) coefficients [x0, v0, a0 / 2, C, B, A] of the quintic with x = x' = x'' = 0 at t1."""
    x0, v0, a0, t1 = (np.asarray(v, dtype=float) for v in (x0, v0, a0, t1))
    t1 = np.maximum(t1, _EPS)
    c = -(3 * a0 * t1**2 + 12 * v0 * t1 + 20 * x0) / (2 * t1**3)
    b = (3 * a0 * t1**2 + 16 * v0 * t1 + 30 * x0) / (2 * t1**4)
    a = -(a0 * t1**2 + 6 * v0 * t1 + 12 * x0) / (2 * t1**5)
    return np.stack(np.broadcast_arrays(x0, v0, 0.5 * a0, c, b, a))


def decay(coefficients: np.ndarray, t: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """The offset x(t) (t broadcast against the coefficients' trailing shape); 0 for t >= t1."""
    t = np.asarray(t, dtype=float)
    t1 = np.asarray(t1, dtype=float)
    tc = np.clip(t, 0.0, None)
    x0, v0, half_a0, c, b, a = coefficients
    out = x0 + tc * (v0 + tc * (half_a0 + tc * (c + tc * (b + tc * a))))
    return np.where(t < t1, out, 0.0)


def transition_time_s(x0: np.ndarray, v0: np.ndarray, duration_s: float | np.ndarray) -> np.ndarray:
    """t1 per component: the wanted duration, shortened where the offset already heads to zero
    fast enough to overshoot it (Bollo: t1 <= -5 x0 / v0 when x0 v0 < 0)."""
    x0 = np.asarray(x0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    t1 = np.broadcast_to(np.asarray(duration_s, dtype=float), np.broadcast(x0, v0).shape).copy()
    heading_home = x0 * v0 < 0
    limit = np.where(heading_home, -5.0 * x0 / np.where(heading_home, v0, 1.0), np.inf)
    return np.maximum(np.minimum(t1, limit), _EPS)


def _rotvec(q: np.ndarray) -> np.ndarray:
    return quat.to_rotvec(q)  # to_rotvec takes the w >= 0 sign itself


def rotation_offsets(prev: np.ndarray, new: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r0 (J, 3), w0 (J, 3), alpha0 (J, 3)): rotation, angular velocity and acceleration of A
    relative to B at the switch, in each joint's parent frame (rad, rad/s, rad/s^2).

    prev: (k, J, 4) A's last k frames ending one frame before the switch; new: (m, J, 4) B's first
    m frames from the switch. A is extrapolated to the switch instant by the quadratic through its
    last three frames (two: linear), and its rate and acceleration are that quadratic's there; B's
    come from the quadratic through its first three frames at its first one. Both are second-order
    accurate at the same instant, so the offset's velocity and acceleration are not a frame off.
    """
    prev = np.asarray(prev, dtype=float)
    new = np.asarray(new, dtype=float)
    zero = np.zeros((*new.shape[1:-1], 3))

    def log_from(seq: np.ndarray, anchor: np.ndarray) -> np.ndarray:  # rotvecs of seq relative to anchor
        return _rotvec(quat.mul(seq, quat.conj(anchor)))

    # A: u(tau) = c1 tau + c2 tau^2 about its last frame (tau in frames, 0 = last, 1 = the switch)
    a_last = prev[-1]
    u = log_from(prev[-3:], a_last)  # [u(-2), u(-1), 0] (or fewer)
    if len(u) >= 3:
        c2 = 0.5 * (u[0] - 2.0 * u[1])
        c1 = c2 - u[1]
    elif len(u) == 2:
        c1, c2 = -u[0], zero
    else:
        c1 = c2 = zero
    a_at_switch = quat.mul(quat.from_rotvec(c1 + c2), a_last)
    w_a = (c1 + 2.0 * c2) * fps
    acc_a = 2.0 * c2 * fps**2
    # B: b(tau) = d1 tau + d2 tau^2 about its first frame
    b = log_from(new[:3], new[0])  # [0, b(1), b(2)] (or fewer)
    if len(b) >= 3:
        d2 = 0.5 * (b[2] - 2.0 * b[1])
        d1 = b[1] - d2
    elif len(b) == 2:
        d1, d2 = b[1], zero
    else:
        d1 = d2 = zero
    r0 = _rotvec(quat.mul(a_at_switch, quat.conj(new[0])))
    return r0, w_a - d1 * fps, acc_a - 2.0 * d2 * fps**2


def inertialize_rotations(
    prev: np.ndarray, new: np.ndarray, fps: float, duration_s: float | np.ndarray, match_acceleration: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """B (new, (F, J, 4)) with A's offset at the switch decaying over duration_s (see module doc).

    duration_s: scalar or (J,) per joint. Returns (rotations (F, J, 4), t1 (J,) seconds used).
    The offset is decayed as a rotation vector, each component by its own quintic with one t1 per
    joint, so the whole velocity difference is matched (Bollo's single axis drops the part of it
    across the offset, which shows as a kink when two similar motions switch). t1 is shortened
    where the offset already heads home fast enough to overshoot (along its own axis).
    match_acceleration: use the measured acceleration difference as a0 (C2 at the switch), else
    Bollo's a0 = (-8 v0 t1 - 20 x0) / t1^2 (smaller peak speed, a kink in acceleration).
    """
    new = np.asarray(new, dtype=float)
    prev = np.asarray(prev, dtype=float)
    if kernels.ENABLED and new.ndim == 3 and len(prev) and prev.shape[1:] == new.shape[1:]:
        # the same steps joint by joint, in one compiled call
        durations = np.broadcast_to(np.asarray(duration_s, dtype=float), new.shape[1:2])
        return kernels.inertialize_kernel(
            kernels.writable(prev), kernels.writable(new), float(fps), kernels.writable(durations),
            bool(match_acceleration), _EPS,
        )  # fmt: skip
    r0, w0, alpha0 = rotation_offsets(prev, new, fps)
    angle = np.linalg.norm(r0, axis=-1)
    axis = np.where(angle[:, None] > _EPS, r0 / np.maximum(angle, _EPS)[:, None], 0.0)
    t1 = transition_time_s(angle, np.sum(w0 * axis, axis=-1), duration_s)[:, None]  # (J, 1)
    a0 = alpha0 if match_acceleration else (-8.0 * w0 * t1 - 20.0 * r0) / t1**2
    coeffs = decay_coefficients(r0, w0, a0, t1)  # (6, J, 3)
    # the offset is gone after the longest t1: B itself from there on, only the frames before change
    t = np.arange(len(new)) / fps
    decaying = int(np.count_nonzero(t < t1.max(initial=0.0)))
    x = decay(coeffs[:, None], t[:decaying, None, None], t1[None])  # (F', J, 3)
    out = new.copy()
    out[:decaying] = quat.mul(quat.from_rotvec(x), new[:decaying])
    return out, t1[:, 0]
