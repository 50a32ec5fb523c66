"""Footstep detector and hand swing on the real CMU clips.

Step counts were made by eye on bench/out/footsteps.png (`.venv/bin/python bench/footsteps_plot.py`):
foot (ankle, toe) heights and speeds at 60 fps, T-pose frames dropped. A "contact" is a planted
interval, so n steps of one foot inside a clip show as n + 1 contacts when the clip starts and
ends with that foot planted.
"""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core.body_partition import canonical_joint_names, partition_skeleton
from motionsplice.core.clip import Clip, find_cycle, place, scale
from motionsplice.core.footsteps import (
    ContactThresholds,
    detect_cycle_contacts,
    detect_foot_contacts,
    hand_path_between_contacts,
    hand_relative_to_root,
)

T_POSE_FIRST = {"16_21": 1, "16_35": 1, "79_38": 1, "143_23": 1}

# By eye, per clip: contacts per foot, and times (s) when each foot is clearly in the air
# (swing, at the peak of its ankle height) or clearly planted.
EYE = {
    # walk: the right foot swings at 0.48, 1.45, 2.40 s, the left at 0.97, 1.93 s; the clip
    # starts with the left foot ending a swing and the right planted, and ends mid right-swing.
    "16_21": {"left": 3, "right": 3, "swing": {"left": [0.97, 1.93], "right": [0.48, 1.45, 2.40]},
              "planted": {"left": [0.6, 1.6], "right": [0.2, 1.1, 2.0]}},
    # turning walk: 4 swings per foot
    "16_11": {"left": 4, "right": 4, "swing": {"left": [0.62, 1.75, 2.95, 4.1], "right": [0.2, 1.2, 2.35, 3.5]},
              "planted": {"left": [0.2, 1.2, 2.35, 3.5], "right": [0.62, 1.75, 2.95, 4.1]}},
    # run: each foot's stance is short; the right's second stance starts 0.08 s before the
    # clip ends (an edge contact, but clearly planted: ankle at its floor height, speed ~0).
    "16_35": {"left": 2, "right": 2, "swing": {"left": [0.5, 1.3], "right": [0.1, 0.9]},
              "planted": {"left": [0.15, 0.95], "right": [0.55]}},
    # start, walk, stop (subject 131). Right foot: five clear lifts (a high step at 1.4 s, a
    # lunge to the side at 2.65 s and back at 3.9 s, walking steps at 4.95 and 6.2 s) -> 6
    # contacts. Left foot: three clear lifts (0.9, 4.35, 5.5 s) -> 4 contacts. Not steps: at
    # 1.8 s the left foot slides sideways on the floor (height unchanged) and at 6.5 s it
    # shuffles 20 cm sideways in under 0.1 s, barely lifting (shorter than min_gap_s: a shuffle).
    "131_01": {"left": 4, "right": 6, "swing": {"left": [0.9, 4.35, 5.5], "right": [1.4, 2.65, 3.9, 4.95, 6.2]},
               "planted": {"left": [0.5, 3.0, 4.9, 7.5], "right": [0.5, 2.2, 3.3, 4.4, 5.6, 7.5]}},
}  # fmt: skip


def _prepared(clip: Clip, name: str, fps: float = 60.0) -> Clip:
    clip = clip.slice(T_POSE_FIRST.get(name, 0))
    return clip.with_(skeleton=canonical_joint_names(clip.skeleton)).resample(fps)


@pytest.fixture(scope="module")
def clips60(cmu_clips) -> dict[str, Clip]:
    return {name: _prepared(clip, name) for name, clip in cmu_clips.items()}


@pytest.fixture(scope="module")
def partition(clips60):
    return partition_skeleton(clips60["16_21"].skeleton)


@pytest.mark.parametrize("name", list(EYE))
def test_detector_finds_the_steps_counted_by_eye(clips60, partition, name):
    clip, eye = clips60[name], EYE[name]
    contacts = detect_foot_contacts(clip, partition)
    for side in ("left", "right"):
        assert contacts.count(side) == eye[side], f"{name} {side}: {contacts.side(side).tolist()}"
        mask = contacts.mask(side, clip.num_frames)
        for t in eye["swing"][side]:
            assert not mask[round(t * clip.fps)], f"{name} {side} foot in contact at {t} s (swing)"
        for t in eye["planted"][side]:
            assert mask[round(t * clip.fps)], f"{name} {side} foot not in contact at {t} s"
        iv = contacts.side(side)
        assert np.all(iv[:, 1] >= iv[:, 0]) and np.all(iv[1:, 0] > iv[:-1, 1])  # sorted, disjoint


@pytest.mark.parametrize("name", ["16_21", "16_35", "131_01"])
def test_same_steps_at_the_capture_rate(cmu_clips, name):
    clip = _prepared(cmu_clips[name], name, fps=cmu_clips[name].fps)  # 120 fps
    contacts = detect_foot_contacts(clip, partition_skeleton(clip.skeleton))
    assert (contacts.count("left"), contacts.count("right")) == (EYE[name]["left"], EYE[name]["right"])


def test_thresholds_are_relative_to_the_rig_and_its_floor(clips60, partition):
    clip = clips60["16_21"]
    base = detect_foot_contacts(clip, partition)
    # a 1.3x taller character on a floor 0.4 m higher: the same contacts
    other = scale(clip, 1.3)
    other = other.with_(root_pos=other.root_pos + np.array([0.0, 0.4, 0.0]))
    moved = detect_foot_contacts(other, partition_skeleton(other.skeleton))
    for side in ("left", "right"):
        np.testing.assert_array_equal(moved.side(side), base.side(side))
    # absurdly strict thresholds find nothing: the detector really uses them
    strict = detect_foot_contacts(clip, partition, ContactThresholds(height_on=0.0, speed_on=0.0))
    assert strict.count() == 0


def test_standing_clips_have_one_contact_per_foot(clips60, partition):
    for name in ("79_38", "143_23"):
        clip = clips60[name]
        contacts = detect_foot_contacts(clip, partition_skeleton(clip.skeleton))
        for side in ("left", "right"):
            iv = contacts.side(side)
            assert len(iv) == 1 and iv[0, 1] - iv[0, 0] + 1 >= 0.95 * clip.num_frames, (name, side, iv)
        assert contacts.starts()[0].size == 0  # planted from the first frame: no footstrike


def test_footstrikes_alternate_on_the_walk(clips60, partition):
    contacts = detect_foot_contacts(clips60["16_21"], partition)
    frames, sides = contacts.starts()
    assert np.all(np.diff(frames) > 0)
    assert np.all(np.diff(sides) != 0)  # left, right, left, ...
    assert 0 not in frames  # the right foot's contact under way at frame 0 is not a strike


def test_cycle_contacts_see_the_seam(clips60, partition):
    clip = clips60["16_21"]
    first, last = find_cycle(clip, detect_foot_contacts(clip, partition), partition)
    cycle = clip.slice(first, last + 1)
    contacts = detect_cycle_contacts(cycle, partition)
    period = cycle.num_frames - 1
    # a closed stride: each foot strikes once per period (the strike at frame 0 recurs at `period`)
    for side in ("left", "right"):
        strikes = contacts.strikes(side)
        assert len(strikes[strikes < period]) == 1, (side, strikes)
    assert contacts.count() >= 2


def test_hand_swing_between_footstrikes(clips60, partition):
    walk, run = clips60["16_21"], clips60["16_35"]
    walk_contacts = detect_foot_contacts(walk, partition)
    swing = hand_path_between_contacts(walk, partition, "right", walk_contacts)
    strikes, _ = walk_contacts.starts()
    assert len(swing.path_m) == len(strikes) - 1 >= 3
    np.testing.assert_array_equal(swing.start_frame, strikes[:-1])
    np.testing.assert_allclose(swing.duration_s, np.diff(strikes) / walk.fps)
    assert np.all((swing.duration_s > 0.4) & (swing.duration_s < 0.7))  # a walking step
    np.testing.assert_allclose(swing.speed_mps, swing.path_m / swing.duration_s)
    # an arm swing of 10-60 cm per step relative to the root
    assert np.all((swing.path_m > 0.1) & (swing.path_m < 0.6))
    # the path is measured in the root's moving frame: invariant to where the clip is placed
    placed = place(walk, (3.0, 0.0, 1.0), 120.0, partition)
    again = hand_path_between_contacts(placed, partition, "right", walk_contacts)
    np.testing.assert_allclose(again.path_m, swing.path_m, rtol=1e-9)
    rel = hand_relative_to_root(walk, partition, "right")
    assert np.all(rel[:, 0] < 0)  # the right hand stays on the right (-X) of the root
    # running steps are quicker than walking steps. (The hand's speed relative to the root is
    # not much higher on these clips, ~0.62 vs ~0.68 m/s: subject 16 jogs with bent arms.)
    run_swing = hand_path_between_contacts(run, partition, "right", detect_foot_contacts(run, partition))
    assert len(run_swing.path_m) >= 2
    assert run_swing.duration_s.mean() < 0.9 * swing.duration_s.mean()


def test_no_steps_no_swing(clips60):
    clip = clips60["79_38"]
    part = partition_skeleton(clip.skeleton)
    swing = hand_path_between_contacts(clip, part, "left", detect_foot_contacts(clip, part))
    assert swing.path_m.size == 0 and swing.mean_speed_mps() == 0.0
