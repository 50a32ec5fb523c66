"""Inertialized transitions (method/inertialization.py): the switch keeps A's pose and rate, and
B plays exactly once the offset has decayed."""

from __future__ import annotations

import numpy as np
from motionsplice.core import quat
from motionsplice.method.inertialization import (
    decay,
    decay_coefficients,
    inertialize_rotations,
    rotation_offsets,
    transition_time_s,
)

FPS = 60.0


def _spin(axis, rate_rad_s: float, frames: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return quat.from_rotvec(np.outer(frames / FPS * rate_rad_s, axis))


def _switch(durations):
    """A spins about x at 2 rad/s up to the switch, B spins about z at 0.5 rad/s from a different
    pose; two joints (the second with the roles' axes swapped), 90 frames after the switch."""
    before, after = np.arange(-3, 0), np.arange(0, 90)
    prev = np.stack([_spin([1, 0, 0], 2.0, before), _spin([0, 0, 1], -1.0, before)], axis=1)  # (3, 2, 4)
    offset = quat.from_rotvec([0.3, -0.2, 0.1])
    new = np.stack(
        [quat.mul(offset, _spin([0, 0, 1], 0.5, after)), quat.mul(quat.conj(offset), _spin([1, 0, 0], 0.8, after))],
        axis=1,
    )  # (90, 2, 4)
    out, t1 = inertialize_rotations(prev, new, FPS, durations)
    return prev, new, out, t1


def test_the_switch_continues_a_and_b_plays_exactly_after_the_decay():
    _, new, out, t1 = _switch(np.array([0.5, 0.3]))
    assert np.all(t1 <= np.array([0.5, 0.3]) + 1e-12)
    # at the switch: A's pose, extrapolated one frame on at its own rate (1 mrad: second order)
    a_next = np.stack([_spin([1, 0, 0], 2.0, np.array([0]))[0], _spin([0, 0, 1], -1.0, np.array([0]))[0]])
    assert np.all(quat.angle_between(out[0], a_next) < 1e-3)
    # A's angular velocity carries into the transition (finite differences, frames 0 -> 1)
    rate = np.linalg.norm(quat.to_rotvec(quat.mul(out[1], quat.conj(out[0]))), axis=-1) * FPS
    np.testing.assert_allclose(rate, [2.0, 1.0], atol=0.1)
    # after each joint's t1: B itself, bit for bit
    for joint, t1_s in enumerate(t1):
        after = np.arange(len(new)) / FPS >= t1_s
        assert np.array_equal(out[after, joint], new[after, joint])
        assert not np.allclose(out[~after, joint][:5], new[~after, joint][:5])  # it did transition


def test_only_frames_past_the_longest_decay_are_left_to_b():
    """The result equals the quintic applied to every frame (the early cut drops only zeros)."""
    durations = np.array([0.5, 0.3])
    prev, new, out, t1 = _switch(durations)
    r0, w0, a0 = rotation_offsets(prev, new, FPS)
    angle = np.linalg.norm(r0, axis=-1)
    axis = r0 / angle[:, None]
    t1_full = transition_time_s(angle, np.sum(w0 * axis, axis=-1), durations)[:, None]
    coeffs = decay_coefficients(r0, w0, a0, t1_full)
    t = np.arange(len(new)) / FPS
    x = decay(coeffs[:, None], t[:, None, None], t1_full[None])
    everywhere = quat.mul(quat.from_rotvec(x), new)
    np.testing.assert_allclose(out, everywhere, atol=1e-12)
    np.testing.assert_array_equal(t1, t1_full[:, 0])
