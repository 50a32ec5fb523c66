"""Splice on action (Sec. 4.2): contact time, start time, ease windows — on real CMU walks too."""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.errors import RequestError
from motionsplice.method.splice_on_action import (
    action_local_times,
    contact_time,
    ease_rotations,
    ease_weights,
    is_stationary,
    joint_angular_speed,
    schedule_action,
)

FPS = 60.0


def _straight_walk(speed=1.3, seconds=4.0, heading_rad=0.0):
    t = np.arange(int(seconds * FPS) + 1) / FPS
    d = np.array([np.sin(heading_rad), 0.0, np.cos(heading_rad)])
    root = t[:, None] * speed * d + np.array([0.0, 0.95, 0.0])
    return root


def _brute_force_contact(root, target, fine=200):
    # dense linear resampling of the trajectory, then argmin: the definition, computed slowly
    f = np.linspace(0, len(root) - 1, (len(root) - 1) * fine + 1)
    i0 = np.minimum(np.floor(f).astype(int), len(root) - 2)
    a = (f - i0)[:, None]
    pts = root[i0] * (1 - a) + root[i0 + 1] * a
    d = np.linalg.norm(pts[:, [0, 2]] - target[[0, 2]], axis=1)
    return f[np.argmin(d)] / FPS, d.min()


def test_contact_time_on_a_straight_path_is_the_perpendicular_foot():
    root = _straight_walk()
    target = np.array([0.45, 1.3, 2.0])
    ct = contact_time(root, FPS, target)
    assert ct.time_s == pytest.approx(2.0 / 1.3, abs=1e-9)  # sub-frame, not rounded to a frame
    assert ct.distance_m == pytest.approx(0.45, abs=1e-9)


def test_contact_time_follows_the_heading():
    root = _straight_walk(heading_rad=np.pi / 2)  # walking along +X
    ct = contact_time(root, FPS, np.array([1.0, 1.2, -0.4]))
    assert ct.time_s == pytest.approx(1.0 / 1.3, abs=1e-9)
    assert ct.distance_m == pytest.approx(0.4, abs=1e-9)


@pytest.mark.parametrize("name", ["16_21", "16_11", "131_01"])
def test_contact_time_on_real_walks_matches_brute_force(cmu_clips, name):
    clip = cmu_clips[name]
    clip = clip.slice(1) if name == "16_21" else clip  # frame 0 of 16_21 is a T-pose
    clip = clip.resample(FPS)
    root = clip.root_pos
    rng = np.random.default_rng(3)
    for _ in range(5):
        k = rng.integers(10, len(root) - 10)
        target = root[k] + np.array([rng.uniform(-0.6, 0.6), 0.4, rng.uniform(-0.6, 0.6)])
        ct = contact_time(root, FPS, target)
        t_ref, d_ref = _brute_force_contact(root, target)
        assert ct.distance_m <= d_ref + 1e-9
        assert ct.distance_m == pytest.approx(d_ref, abs=1e-6)
        assert ct.time_s == pytest.approx(t_ref, abs=2.0 / FPS)


def test_idle_is_stationary_and_walk_is_not(cmu_clips):
    walk = cmu_clips["16_21"].slice(1)
    assert not is_stationary(walk.root_pos)
    standing = np.repeat(walk.root_pos[:1], 120, axis=0) + np.random.default_rng(0).normal(0, 1e-4, (120, 3))
    assert is_stationary(standing)


def test_schedule_passing_starts_t_u_before_contact_and_lands_on_a_frame():
    root = _straight_walk()
    s = schedule_action(root, FPS, apex_offset_s=0.7, duration_s=1.6, target=np.array([0.45, 1.3, 2.0]))
    assert s.rule == "passing"
    assert s.contact_time_s == pytest.approx(2.0 / 1.3, abs=0.5 / FPS)
    assert s.contact_time_s * FPS == pytest.approx(round(s.contact_time_s * FPS), abs=1e-9)
    assert s.start_time_s == pytest.approx(s.contact_time_s - 0.7, abs=1e-12)
    assert s.shifted_s == 0.0


def test_schedule_shifts_an_action_that_would_start_before_the_clip():
    root = _straight_walk()
    s = schedule_action(root, FPS, apex_offset_s=0.9, duration_s=2.0, target=np.array([-0.4, 1.2, 0.3]))
    assert s.start_time_s >= 0
    assert s.shifted_s == pytest.approx(0.9 - 0.3 / 1.3, abs=1e-9)
    assert s.contact_time_s == pytest.approx(0.9, abs=1.0 / FPS)


def test_schedule_idle_uses_earliest_completion_or_the_requested_contact_time():
    root = np.tile([0.0, 0.95, 0.0], (241, 1))
    s = schedule_action(root, FPS, apex_offset_s=0.6, duration_s=1.5, target=np.array([0.3, 1.3, 0.4]))
    assert s.rule == "earliest"
    assert s.start_time_s == pytest.approx(s.ease_in_s, abs=1.0 / FPS)
    s2 = schedule_action(root, FPS, 0.6, 1.5, np.array([0.3, 1.3, 0.4]), contact_time_s=2.5)
    assert (s2.rule, s2.contact_time_s, s2.start_time_s) == ("requested", 2.5, pytest.approx(1.9))
    with pytest.raises(RequestError):
        schedule_action(root, FPS, 0.6, 1.5, np.array([0.3, 1.3, 0.4]), contact_time_s=99.0)


def test_schedule_gesture_defaults_and_requested_start():
    root = _straight_walk()
    s = schedule_action(root, FPS, apex_offset_s=0.8, duration_s=2.0, target=None)
    assert s.rule == "gesture"
    assert s.start_time_s == pytest.approx(0.5, abs=1.0 / FPS)
    s2 = schedule_action(root, FPS, 0.8, 2.0, None, start_time_s=1.25)
    assert s2.start_time_s == pytest.approx(1.25, abs=1.0 / FPS)


def test_ease_weights_ramp_smoothly_around_the_action():
    root = _straight_walk()
    s = schedule_action(root, FPS, 0.5, 1.2, None, start_time_s=1.0)
    t = np.arange(len(root)) / FPS
    w = ease_weights(t, s)
    assert np.all(w[t <= s.start_time_s - s.ease_in_s] == 0)
    assert np.all(w[(t >= s.start_time_s) & (t <= s.end_time_s)] == 1)
    assert np.all(w[t >= s.end_time_s + s.ease_out_s] == 0)
    # smoothstep's steepest slope is 1.5 / ease; per frame that is 1.5 / (ease * fps)
    assert np.max(np.abs(np.diff(w))) <= 1.5 / (s.ease_in_s * FPS) + 1e-12


def test_action_local_times_hold_the_ends_and_scale_time():
    root = _straight_walk()
    s = schedule_action(root, FPS, apex_offset_s=0.6, duration_s=1.2, target=None, start_time_s=1.0)
    t = np.array([0.0, s.start_time_s, s.contact_time_s, s.end_time_s, 3.9])
    local = action_local_times(t, s, time_scale=0.75)
    assert local == pytest.approx([0.0, 0.0, 0.6 / 0.75, 1.2 / 0.75, 1.2 / 0.75])


def test_easing_a_real_walk_arm_into_a_real_drink_does_not_pop(cmu_clips):
    """The arm goes from the walk's swing to the action and back with no jump in angular speed."""
    walk = cmu_clips["16_21"].slice(1).resample(FPS)
    drink = cmu_clips["79_38"].slice(1).resample(FPS)
    arm = [walk.skeleton.index(n) for n in ("RightShoulder", "RightArm", "RightForeArm", "RightHand")]
    t = walk.times_s
    action_s = 1.5
    s = schedule_action(walk.root_pos, FPS, apex_offset_s=0.7, duration_s=action_s, target=None, start_time_s=0.6)
    # the action's own clip (1.5 s of the drink starting where the hand begins to rise)
    local = action_local_times(t, s, time_scale=1.0)
    action_rot = drink.sample(local + 1.0).local_rot[:, arm]
    base_rot = walk.local_rot[:, arm]
    out = ease_rotations(base_rot, action_rot, ease_weights(t, s))
    inputs_max = max(joint_angular_speed(base_rot, FPS).max(), joint_angular_speed(action_rot, FPS).max())
    # a cross-fade over 0.3 s adds at most the pose gap spread over the window (smoothstep slope 1.5)
    gap = quat.angle_between(base_rot, action_rot).max()
    bound = inputs_max + 1.5 * gap / s.ease_in_s
    got = joint_angular_speed(out, FPS).max()
    assert got <= bound
    # and a hard switch (no ease) would have exceeded what the ease produced
    hard = np.where((ease_weights(t, s) > 0)[:, None, None], action_rot, base_rot)
    assert joint_angular_speed(hard, FPS).max() > got
    # before the ease window the arm is the walk's, bit for bit
    before = t < s.start_time_s - s.ease_in_s
    assert np.array_equal(out[before], base_rot[before])
