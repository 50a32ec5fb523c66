"""Velocity-based time alignment (Sec. 3.3) on the CMU walk and run, plus the formula's properties."""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core.body_partition import partition_skeleton
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts, detect_foot_contacts, hand_path_between_contacts
from motionsplice.errors import RequestError
from motionsplice.method import time_alignment as ta


@pytest.fixture(scope="module")
def clips(cmu_clips) -> dict[str, Clip]:
    """Walk, run, drink, punch at 60 fps, T-pose frame 0 dropped; the punch cut to its first 2 s."""
    out = {name: cmu_clips[name].slice(1).resample(60.0) for name in ("16_21", "16_35", "79_38", "143_23")}
    out["punch"] = out["143_23"].slice(0, 120)
    return out


@pytest.fixture(scope="module")
def partition(clips):
    return partition_skeleton(clips["16_21"].skeleton)


@pytest.fixture(scope="module")
def contacts(clips, partition) -> dict[str, FootContacts]:
    return {name: detect_foot_contacts(clips[name], partition) for name in ("16_21", "16_35")}


def test_run_gives_faster_hand_and_shorter_action_than_walk(clips, partition, contacts):
    walk = ta.time_align(clips["16_21"], contacts["16_21"], clips["punch"], partition, "right")
    run = ta.time_align(clips["16_35"], contacts["16_35"], clips["punch"], partition, "right")
    assert walk.reason == run.reason == "ok"
    assert run.v_hand_mps > 1.2 * walk.v_hand_mps
    assert run.t_hand_s < walk.t_hand_s  # higher cadence
    assert not walk.clamped and not run.clamped
    assert run.scale < walk.scale
    assert run.aligned_duration_s < walk.aligned_duration_s
    # the drink too, before clamping (the run's drink hits the 0.5 floor)
    walk_drink = ta.time_align(clips["16_21"], contacts["16_21"], clips["79_38"], partition, "right")
    run_drink = ta.time_align(clips["16_35"], contacts["16_35"], clips["79_38"], partition, "right")
    assert run_drink.raw_scale < walk_drink.raw_scale
    assert run_drink.scale <= walk_drink.scale


def test_why_the_character_frame(clips, partition, contacts):
    """Relative to the root the CMU jog's hand is no faster than the walk's; in the character frame it is."""

    def speed(name, frame):
        return ta.time_align(clips[name], contacts[name], clips["punch"], partition, "right", frame=frame).v_hand_mps

    assert speed("16_35", "root") < 1.05 * speed("16_21", "root")
    assert speed("16_35", "character") > 1.2 * speed("16_21", "character")


def test_root_frame_is_the_footstep_module_measure(clips, partition, contacts):
    swing = hand_path_between_contacts(clips["16_21"], partition, "left", contacts["16_21"])
    paths, durations = ta.locomotion_hand_swing(clips["16_21"], partition, "left", contacts["16_21"], frame="root")
    assert np.allclose(paths, swing.path_m) and np.allclose(durations, swing.duration_s)
    result = ta.time_align(clips["16_21"], contacts["16_21"], clips["punch"], partition, "left", frame="root")
    assert result.v_hand_mps == pytest.approx(swing.mean_speed_mps())


def test_walk_swing_is_plausible(clips, partition, contacts):
    paths, durations = ta.locomotion_hand_swing(clips["16_21"], partition, "right", contacts["16_21"])
    assert len(paths) >= 4
    assert np.all((durations > 0.3) & (durations < 0.7))  # CMU walk: ~0.46 s per step
    assert np.all((paths > 0.1) & (paths < 0.8))  # a swing of tens of centimetres per step


def test_formula_properties():
    rng = np.random.default_rng(11)
    for _ in range(200):
        d_hand, t_hand = rng.uniform(0.05, 1.0), rng.uniform(0.2, 0.8)
        d_action, duration = rng.uniform(0.05, 5.0), rng.uniform(0.5, 6.0)
        r = ta.time_scale(d_hand, t_hand, d_action, duration)
        assert r.raw_scale * duration == pytest.approx(t_hand * d_action / d_hand)
        assert r.v_hand_mps == pytest.approx(d_hand / t_hand)
        lo, hi = ta.SCALE_RANGE
        assert lo <= r.scale <= hi
        assert r.clamped == (not lo <= r.raw_scale <= hi)
        if not r.clamped:
            assert r.scale == r.raw_scale
        # twice the hand speed (same path, half the time) halves the raw scale
        faster = ta.time_scale(d_hand, t_hand / 2, d_action, duration)
        assert faster.raw_scale == pytest.approx(r.raw_scale / 2)
        # the raw scale is independent of the action's duration as a duration: t_U is
        assert faster.raw_scale * duration == pytest.approx(
            ta.time_scale(d_hand, t_hand / 2, d_action, 2 * duration).raw_scale * 2 * duration
        )
        # the other hand's action is mapped by the same factor
        assert r.scaled_duration_s(3.0) == pytest.approx(3.0 * r.scale)


def test_custom_range_clamps():
    r = ta.time_scale(0.3, 0.5, 10.0, 1.0, scale_range=(0.8, 1.25))
    assert r.clamped and r.scale == 1.25 and r.raw_scale > 1.25
    r = ta.time_scale(0.3, 0.5, 0.01, 1.0, scale_range=(0.8, 1.25))
    assert r.clamped and r.scale == 0.8


def test_idle_locomotion_keeps_captured_timing(clips, partition):
    """Standing (the drink clip used as locomotion): no footstrike pairs -> scale 1, reason no_steps."""
    standing = clips["79_38"]
    contacts = detect_foot_contacts(standing, partition)
    strikes, _ = contacts.starts()
    assert len(np.unique(strikes)) < 2
    r = ta.time_align(standing, contacts, clips["punch"], partition, "right")
    assert (r.scale, r.raw_scale, r.clamped, r.reason, r.v_hand_mps) == (1.0, 1.0, False, "no_steps", 0.0)
    none = FootContacts(np.zeros((0, 2), int), np.zeros((0, 2), int), 60.0)
    assert ta.time_align(clips["16_21"], none, clips["punch"], partition, "right").reason == "no_steps"


def test_static_action(clips, partition, contacts):
    frozen = clips["punch"].slice(0, 1)
    still = frozen.with_(
        root_pos=np.repeat(frozen.root_pos, 30, axis=0), local_rot=np.repeat(frozen.local_rot, 30, axis=0)
    )
    r = ta.time_align(clips["16_21"], contacts["16_21"], still, partition, "right")
    assert r.reason == "static_action" and r.scale == 1.0 and r.v_hand_mps > 0


def test_to_dict_is_json_ready(clips, partition, contacts):
    import json

    r = ta.time_align(clips["16_21"], contacts["16_21"], clips["79_38"], partition, "right")
    data = json.loads(json.dumps(r.to_dict()))
    assert set(data) >= {
        "scale",
        "raw_scale",
        "clamped",
        "v_hand_mps",
        "t_hand_s",
        "d_hand_m",
        "d_action_m",
        "action_duration_s",
    }
    assert data["aligned_duration_s"] == pytest.approx(r.scale * r.action_duration_s)


def test_time_scaled_clip(clips):
    punch = clips["punch"]
    for scale in (0.5, 0.73, 1.0, 1.6):
        out = ta.time_scaled(punch, scale)
        assert out.fps == punch.fps
        assert out.duration_s == pytest.approx(scale * punch.duration_s, abs=1.0 / punch.fps)
        assert np.allclose(out.root_pos[0], punch.root_pos[0])
        assert np.allclose(np.abs(np.sum(out.local_rot[0] * punch.local_rot[0], axis=-1)), 1.0)
    with pytest.raises(RequestError):
        ta.time_scaled(punch, 0.0)


def test_bad_input(clips, partition, contacts):
    with pytest.raises(RequestError):
        ta.time_align(clips["16_21"], contacts["16_21"], clips["punch"], partition, "middle")
    with pytest.raises(RequestError):
        ta.time_align(clips["16_21"], contacts["16_21"], clips["punch"], partition, "left", frame="world")
    with pytest.raises(RequestError):
        ta.time_scale(0.3, 0.5, 1.0, 0.0)
    with pytest.raises(RequestError):
        ta.time_scale(0.3, 0.5, 1.0, 1.0, scale_range=(1.5, 2.0))
    with pytest.raises(RequestError):
        ta.time_scale(-0.3, 0.5, 1.0, 1.0)


def test_precomputed_mean_step_gives_the_same_alignment(clips, partition, contacts):
    step = ta.mean_step(clips["16_21"], contacts["16_21"], partition, "right")
    assert step.steps >= 4 and step.frame == "character"
    split = ta.time_align_action(step, clips["punch"], partition, "right")
    whole = ta.time_align(clips["16_21"], contacts["16_21"], clips["punch"], partition, "right")
    assert split == whole
    idle = ta.mean_step(
        clips["16_21"], FootContacts(np.zeros((0, 2), int), np.zeros((0, 2), int), 60.0), partition, "left"
    )
    assert (idle.steps, idle.d_hand_m, idle.t_hand_s) == (0, 0.0, 0.0)


def test_precompute_mean_steps_on_builtin_database():
    from motionsplice.data.builtin.database import build_builtin_database

    db = build_builtin_database()
    table = ta.precompute_mean_steps(db)
    assert set(table) == {(loco, hand) for loco in db.locomotion for hand in ("left", "right")}
    if {"idle", "walk", "run"} <= set(db.locomotion):
        assert table[("idle", "left")].steps == 0
        for hand in ("left", "right"):
            walk, run = table[("walk", hand)], table[("run", hand)]
            assert run.d_hand_m / run.t_hand_s > walk.d_hand_m / walk.t_hand_s


def test_character_frame_trajectory_matches_clip_character_frame(clips, partition):
    from motionsplice.core import quat
    from motionsplice.core.clip import character_frame

    for name in ("16_21", "16_35"):
        clip = clips[name]
        origin, heading = character_frame(clip, partition)
        hand = clip.global_positions()[:, partition.hand("left")]
        expected = quat.rotate(quat.conj(heading), hand - origin)
        assert np.allclose(ta.hand_trajectory(clip, partition, "left"), expected, atol=1e-12)
