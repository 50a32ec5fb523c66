"""Clip operations on the real CMU clips: character frame, place, mirror, scale, cycles and loop_to."""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import canonical_joint_names, partition_skeleton
from motionsplice.core.clip import (
    Clip,
    character_frame,
    close_cycle,
    find_cycle,
    heading_angles,
    loop_to,
    mirror,
    mirror_name_map,
    place,
    scale,
    scale_to_height,
    transformed,
)
from motionsplice.core.footsteps import detect_foot_contacts
from motionsplice.errors import RequestError

T_POSE_FIRST = {"16_21": 1, "16_35": 1, "79_38": 1, "143_23": 1}  # frame 0 is a T-pose reference


@pytest.fixture(scope="module")
def clips60(cmu_clips) -> dict[str, Clip]:
    """The clips at the database rate with canonical names and the T-pose frames dropped."""
    out = {}
    for name, clip in cmu_clips.items():
        clip = clip.slice(T_POSE_FIRST.get(name, 0))
        out[name] = clip.with_(skeleton=canonical_joint_names(clip.skeleton)).resample(60.0)
    return out


@pytest.fixture(scope="module")
def partition(clips60):
    return partition_skeleton(clips60["16_21"].skeleton)


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def test_character_frame_is_ground_origin_and_yaw_only_heading(clips60, partition):
    clip = clips60["16_21"]
    origin, heading = character_frame(clip, partition)
    np.testing.assert_array_equal(origin[:, [0, 2]], clip.root_pos[:, [0, 2]])
    assert np.all(origin[:, 1] == 0.0)
    np.testing.assert_allclose(heading[:, [0, 2]], 0.0, atol=1e-12)  # rotation about +Y only
    # 16_21 walks along +Z: heading about 0 (pelvis sway stays within some degrees)
    deg = np.degrees(heading_angles(clip, partition))
    travel = np.degrees(np.arctan2(*(clip.root_pos[-1, [0, 2]] - clip.root_pos[0, [0, 2]])))
    assert abs(travel) < 10
    assert np.all(np.abs(_wrap_deg(deg - travel)) < 20)
    assert abs(_wrap_deg(np.median(deg) - travel)) < 8


def test_heading_follows_the_hips_not_the_root_axes(clips60, partition):
    """A rig whose root carries a constant extra rotation (children counter-rotated) moves
    identically; the hip-derived heading must not change, unlike the root's own yaw."""
    clip = clips60["16_21"].slice(0, 60)
    sk = clip.skeleton
    extra = quat.from_yaw(np.radians(90.0))
    rot = clip.local_rot.copy()
    rot[:, 0] = quat.mul(rot[:, 0], extra)
    children = sk.children(0)
    rot[:, children] = quat.mul(quat.conj(extra), rot[:, children])
    offsets = sk.offsets.copy()
    offsets[children] = quat.rotate(quat.conj(extra), offsets[children])
    rig = type(sk)(sk.names, sk.parents, offsets, sk.end_sites, sk.channels)
    other = Clip(rig, clip.root_pos, rot, clip.fps)
    np.testing.assert_allclose(other.global_positions(), clip.global_positions(), atol=1e-9)
    np.testing.assert_allclose(heading_angles(other, partition), heading_angles(clip, partition), atol=1e-9)
    root_yaw = quat.yaw(other.local_rot[:, 0])
    assert np.degrees(quat.angle_between(root_yaw[0], quat.yaw(clip.local_rot[0, 0]))) > 80


def test_heading_turns_left_on_the_veering_walk(clips60, partition):
    clip = clips60["16_11"]  # "walk, veer left": left is +X, so the heading grows
    deg = np.degrees(heading_angles(clip, partition))
    assert 25 < np.mean(deg[-30:]) - np.mean(deg[:30]) < 60


def test_place_puts_first_character_frame_at_position_and_heading(clips60, partition):
    clip = clips60["16_21"]
    placed = place(clip, (1.5, 0.0, -2.0), 90.0, partition)
    origin, _ = character_frame(placed, partition)
    np.testing.assert_allclose(origin[0], [1.5, 0.0, -2.0], atol=1e-12)
    assert np.degrees(heading_angles(placed, partition)[0]) == pytest.approx(90.0, abs=1e-9)
    # rigid: the shape of the motion is unchanged, the walk now travels along +X
    a, b = clip.global_positions(), placed.global_positions()
    np.testing.assert_allclose(
        np.linalg.norm(b[1:] - b[:-1], axis=-1), np.linalg.norm(a[1:] - a[:-1], axis=-1), atol=1e-9
    )
    travel = placed.root_pos[-1] - placed.root_pos[0]
    assert travel[0] > 3.5 and abs(travel[2]) < 0.6
    lifted = place(clip, (0.0, 0.25, 0.0), 0.0, partition)
    np.testing.assert_allclose(lifted.root_pos[:, 1], clip.root_pos[:, 1] + 0.25)
    with pytest.raises(RequestError):
        place(clip, (0.0, 0.0), 0.0, partition)


def test_mirror_reflects_world_positions_and_swaps_sides(clips60):
    clip = clips60["143_23"].slice(0, 200)
    sk = clip.skeleton
    names = mirror_name_map(sk)
    assert names["LeftArm"] == "RightArm" and names["LHipJoint"] == "RHipJoint" and names["LThumb"] == "RThumb"
    assert "Spine" not in names and "Head" not in names
    mirrored = mirror(clip)
    src = [sk.index(names.get(n, n)) for n in sk.names]
    expected = clip.global_positions()[:, src] * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(mirrored.global_positions(), expected, atol=1e-9)
    ends, ends_m = clip.end_site_positions(), mirrored.end_site_positions()
    left_tip, right_tip = sk.index("LeftHandIndex1"), sk.index("RightHandIndex1")
    np.testing.assert_allclose(ends_m[left_tip], ends[right_tip] * np.array([-1.0, 1.0, 1.0]), atol=1e-9)
    # twice is the identity; the heading is reflected (yaw -> -yaw)
    twice = mirror(mirrored)
    np.testing.assert_allclose(twice.global_positions(), clip.global_positions(), atol=1e-9)
    part = partition_skeleton(sk)
    np.testing.assert_allclose(
        _wrap_deg(np.degrees(heading_angles(mirrored, part))),
        _wrap_deg(-np.degrees(heading_angles(clip, part))),
        atol=1e-6,
    )


def test_mirror_works_on_3dsmax_names_and_rejects_bad_maps(cmu_clips):
    clip = cmu_clips["131_01"].slice(0, 20)
    mirrored = mirror(clip)
    sk = clip.skeleton
    np.testing.assert_allclose(
        mirrored.global_positions()[:, sk.index("lhand")],
        clip.global_positions()[:, sk.index("rhand")] * np.array([-1.0, 1.0, 1.0]),
        atol=1e-9,
    )
    with pytest.raises(RequestError, match="symmetrically"):
        mirror(clip, {"LeftWrist": "RightWrist"})
    with pytest.raises(RequestError, match="no joint named"):
        mirror(clip, {"LeftWrist": "Nope"})


def test_scale_scales_everything_positional(clips60):
    clip = clips60["16_35"]
    big = scale(clip, 1.25)
    np.testing.assert_allclose(big.global_positions(), clip.global_positions() * 1.25, atol=1e-9)
    assert big.skeleton.height() == pytest.approx(clip.skeleton.height() * 1.25)
    assert scale_to_height(clip, 1.8).skeleton.height() == pytest.approx(1.8)
    np.testing.assert_array_equal(big.local_rot, clip.local_rot)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(RequestError):
            scale(clip, bad)


@pytest.mark.parametrize("name", ["16_21", "16_35"])
def test_find_cycle_picks_one_stride_between_same_foot_strikes(clips60, partition, name):
    clip = clips60[name]
    contacts = detect_foot_contacts(clip, partition)
    first, last = find_cycle(clip, contacts, partition)
    strikes = np.concatenate([contacts.strikes("left"), contacts.strikes("right")])
    assert np.min(np.abs(strikes - first)) == 0  # starts on a footstrike
    assert np.min(np.abs(strikes - last)) <= 3  # ends at the same foot's next strike (refined)
    stride_s = (last - first) / clip.fps
    assert (0.85 if name == "16_21" else 0.6) < stride_s < 1.3
    # a seamless cycle: the last pose is close to the first (in the character frame)
    pos = clip.global_positions()
    origin, heading = character_frame(clip, partition)
    local = quat.rotate(quat.conj(heading)[:, None], pos - origin[:, None])
    assert np.mean(np.linalg.norm(local[last] - local[first], axis=-1)) < 0.04


def _cycle(clips60, partition, name):
    clip = clips60[name]
    first, last = find_cycle(clip, detect_foot_contacts(clip, partition), partition)
    return clip.slice(first, last + 1)


@pytest.mark.parametrize("name", ["16_21", "16_35", "16_11"])
def test_loop_to_is_seamless_and_keeps_travelling(clips60, partition, name):
    cycle = _cycle(clips60, partition, name)
    period = cycle.num_frames - 1
    looped = loop_to(cycle, 6.0, partition)
    assert looped.num_frames == round(6.0 * cycle.fps) + 1
    pos = looped.global_positions()
    # no pop and no kink at the seams: the joints' second difference (a jump in position or
    # velocity shows as a spike) at each seam stays well below the largest one inside the
    # captured cycle. Measured: 0.05-0.2x with the seam blend, 0.8-2x on the raw cycles.
    accel = np.linalg.norm(pos[2:] - 2 * pos[1:-1] + pos[:-2], axis=-1).max(axis=1)  # [i] = frame i + 1
    seams = np.arange(period, looped.num_frames - 1, period)
    inside = np.delete(accel, np.concatenate([seams - 2, seams - 1, seams]))
    assert accel[seams - 1].max() <= 0.4 * inside.max()
    # the root travels on: each repetition moves as far as the cycle does
    cyc_travel = np.linalg.norm(cycle.root_pos[-1, [0, 2]] - cycle.root_pos[0, [0, 2]])
    reps = (looped.num_frames - 1) // period
    per_rep = np.linalg.norm(np.diff(looped.root_pos[::period][: reps + 1][:, [0, 2]], axis=0), axis=-1)
    np.testing.assert_allclose(per_rep, cyc_travel, rtol=0.05)
    # heading: each repetition turns by the cycle's net yaw
    cyc_deg = np.degrees(heading_angles(cycle, partition))
    loop_deg = np.degrees(heading_angles(looped, partition))[::period][: reps + 1]
    np.testing.assert_allclose(np.diff(loop_deg), cyc_deg[-1] - cyc_deg[0], atol=2.0)


def test_loop_of_a_turning_cycle_keeps_turning(clips60, partition):
    turn = clips60["16_11"].slice(90, 171)  # the veer-left part of 16_11
    contacts = detect_foot_contacts(turn, partition)
    first, last = find_cycle(turn, contacts, partition)
    cycle = turn.slice(first, last + 1)
    looped = loop_to(cycle, 4.0, partition)
    deg = np.degrees(heading_angles(looped, partition))
    period = cycle.num_frames - 1
    net = np.degrees(heading_angles(cycle, partition))
    assert net[-1] - net[0] > 15  # one stride of the veer turns left noticeably
    assert deg[3 * period] - deg[0] == pytest.approx(3 * (net[-1] - net[0]), abs=3.0)


def test_close_cycle_makes_the_last_frame_the_first_moved_by_one_step(clips60, partition):
    cycle = _cycle(clips60, partition, "16_21")
    closed = close_cycle(cycle, partition)
    angles = heading_angles(closed, partition)
    step = quat.from_yaw(angles[-1] - angles[0])
    pos = closed.global_positions()
    ground = np.array([1.0, 0.0, 1.0])
    first_moved = quat.rotate(step, pos[0] - closed.root_pos[0] * ground) + closed.root_pos[-1] * ground
    np.testing.assert_allclose(pos[-1], first_moved, atol=1e-6)
    raw = cycle.global_positions()
    raw_angles = heading_angles(cycle, partition)
    raw_moved = quat.rotate(quat.from_yaw(raw_angles[-1] - raw_angles[0]), raw[0] - cycle.root_pos[0] * ground)
    assert np.abs(raw[-1] - (raw_moved + cycle.root_pos[-1] * ground)).max() > 1e-3  # there was a seam to close
    # only the frames near the ends change
    middle = slice(10, cycle.num_frames - 10)
    np.testing.assert_allclose(closed.local_rot[middle], cycle.local_rot[middle], atol=1e-12)


def test_loop_to_validates_and_handles_short_durations(clips60, partition):
    cycle = _cycle(clips60, partition, "16_21")
    assert loop_to(cycle, 0.0, partition).num_frames == 1
    assert loop_to(cycle, 0.5, partition).num_frames == 31
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(RequestError):
            loop_to(cycle, bad, partition)
    with pytest.raises(RequestError):
        loop_to(cycle.slice(0, 2), 1.0, partition)


def test_transformed_rotates_about_pivot(clips60):
    clip = clips60["16_21"].slice(0, 10)
    moved = transformed(clip, np.pi / 2, clip.root_pos[0] * [1, 0, 1], [0.0, 0.0, 0.0])
    rel_before = clip.global_positions() - clip.root_pos[0]
    rel_after = moved.global_positions() - moved.root_pos[0]
    np.testing.assert_allclose(rel_after, quat.rotate(quat.from_yaw(np.pi / 2), rel_before), atol=1e-9)
