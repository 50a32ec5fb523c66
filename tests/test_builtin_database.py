"""The built-in database generator: structure, determinism, the motion's physical sanity, and
that it moves like a person.

Everything here runs the real generator and checks the clips it produces by forward
kinematics (what a consumer of the database sees), not the generator's internal arrays.
Build speed is measured in bench/builtin_build.py; here only a sanity bound. The realism
tests at the end run bench/realism.py's own statistics and verdicts on the built-in clips
and the CMU clips (skipped without them).
"""

from __future__ import annotations

import importlib
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.bvh import CMU_UNIT_M, load_bvh, save_bvh
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import detect_cycle_contacts
from motionsplice.data.builtin.database import action_targets, build_builtin_database
from motionsplice.data.builtin.trunk import TRUNK_JOINTS, shoulder_positions, trunk_local_rotations
from motionsplice.data.database import MotionDatabase
from motionsplice.errors import RequestError
from scipy.spatial import ConvexHull, Delaunay

HANDS = ("left", "right")
SIDE = {"left": 1.0, "right": -1.0}
ELBOW_LIMIT_DEG = 150.0
SHOULDER_CONE_DEG = 125.0  # upper arm within this angle of the out-and-forward axis
BENCH = Path(__file__).resolve().parents[1] / "bench"


def _bench(name: str):
    """A module of bench/ (motion_stats, realism), imported as the benchmark runs it."""
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))
    return importlib.import_module(name)


@pytest.fixture(scope="module")
def built() -> tuple[MotionDatabase, float]:
    start = time.perf_counter()
    db = build_builtin_database()
    return db, time.perf_counter() - start


@pytest.fixture(scope="module")
def db(built) -> MotionDatabase:
    return built[0]


def _arm_joints(db: MotionDatabase, hand: str) -> tuple[int, int, int]:
    prefix = "Left" if hand == "left" else "Right"
    sk = db.skeleton
    return sk.index(f"{prefix}Arm"), sk.index(f"{prefix}ForeArm"), sk.index(f"{prefix}Hand")


def _palm(db: MotionDatabase, clip, hand: str) -> np.ndarray:
    """(F, 3) the palm: halfway from the wrist joint to the knuckles (the first finger joint), in
    the wrist's frame -- the splicer's default effector, computed here from the rig alone."""
    wrist = db.partition.hand(hand)
    knuckles = db.skeleton.children(wrist)[0]
    pos, rot = clip.global_transforms()
    return pos[:, wrist] + quat.rotate(rot[:, wrist], 0.5 * db.skeleton.offsets[knuckles])


def _speed(points: np.ndarray, fps: float) -> np.ndarray:
    return np.linalg.norm(np.gradient(points, axis=0), axis=-1) * fps


def _all_clips(db: MotionDatabase):
    for loco in db.locomotion.values():
        yield f"locomotion {loco.id}", loco.clip
    for hand in HANDS:
        for action in db.actions[hand].values():
            for i, ex in enumerate(action.examples):
                yield f"{hand} {action.id} #{i}", ex.clip
    for i, s in enumerate(db.two_handed):
        for label, clip in (("left", s.left), ("right", s.right), ("both", s.both)):
            yield f"two-handed #{i} {label}", clip


# -- structure ----------------------------------------------------------------------------


def test_two_builds_are_bitwise_equal(db):
    again = build_builtin_database()
    pairs = list(zip(_all_clips(db), _all_clips(again), strict=True))
    assert len(pairs) > 200
    for (label, a), (_, b) in pairs:
        assert np.array_equal(a.root_pos, b.root_pos), label
        assert np.array_equal(a.local_rot, b.local_rot), label
    for key in db.locomotion:
        for side in HANDS:
            assert np.array_equal(db.locomotion[key].contacts.side(side), again.locomotion[key].contacts.side(side))
    for hand in HANDS:
        for key, action in db.actions[hand].items():
            assert [e.apex_frame for e in action.examples] == [e.apex_frame for e in again.actions[hand][key].examples]
    assert np.array_equal(db.skeleton.offsets, again.skeleton.offsets)


def test_build_time_sanity_bound(built):
    # the real number (median of 5 builds) is bench/builtin_build.py's; this only catches a blow-up
    assert built[1] < 10.0


def test_skeleton_is_cmu_topology_with_own_proportions(db, cmu_dir):
    cmu = load_bvh(cmu_dir / "16_21.bvh", scale=CMU_UNIT_M).skeleton
    sk = db.skeleton
    assert sk.names == cmu.names and sk.num_joints == 31
    assert np.array_equal(sk.parents, cmu.parents)
    assert sorted(sk.end_sites) == sorted(cmu.end_sites)
    assert sk.channels == cmu.channels  # root 6 X/Y/Zposition Z/Y/Xrotation, others ZYX
    assert sk.height() == pytest.approx(1.75, abs=1e-9)
    assert not np.allclose(sk.offsets, cmu.offsets * (1.75 / cmu.height()), atol=0.01)
    rest = sk.rest_positions()
    left_hand, right_hand = rest[sk.index("LeftHand")], rest[sk.index("RightHand")]
    assert left_hand[0] > 0.6 and right_hand[0] < -0.6  # T-pose, left = +X
    assert abs(left_hand[1] - right_hand[1]) < 1e-9 and abs(left_hand[2]) < 0.05
    toe_tip = rest[sk.index("LeftToeBase")] + sk.end_sites[sk.index("LeftToeBase")]
    assert toe_tip[2] > rest[sk.index("LeftFoot")][2] + 0.1  # feet point at +Z


def test_database_ids_and_shapes(db):
    assert db.name == "builtin" and db.fps == 60.0
    assert set(db.locomotion) == {"idle", "walk", "run"}
    for hand in HANDS:
        assert set(db.actions[hand]) == {"reach", "punch", "knock", "drink"}
        for key, action in db.actions[hand].items():
            assert action.id == key and action.kind == key and action.hand == hand
            assert action.effector == "palm"  # targets and apexes are the palm's
            assert len(action.examples) >= (40 if key == "reach" else 3)
            for ex in action.examples:
                assert ex.clip.fps == 60.0 and ex.clip.skeleton is db.skeleton
                assert 0 < ex.apex_frame < ex.clip.num_frames - 1
                assert ex.source.startswith(f"builtin:{key}:{hand}:")
    assert len(db.two_handed) >= 60
    for s in db.two_handed:
        assert s.left.num_frames == s.right.num_frames == s.both.num_frames
        assert s.left.skeleton is s.right.skeleton is s.both.skeleton is db.skeleton
    part = db.partition
    assert db.skeleton.names[part.left_hand] == "LeftHand" and db.skeleton.names[part.right_toe] == "RightToeBase"


def test_trunk_model_kinematics_match_the_rig(db):
    # the trunk solver's shoulder positions are the rig's own forward kinematics
    rng = np.random.default_rng(3)
    poses = 20
    r = rng.normal(scale=0.3, size=(poses, 3))
    root_pos = rng.normal(size=(poses, 3))
    root_rot = quat.normalize(rng.normal(size=(poses, 4)))
    local_rot = np.broadcast_to(quat.IDENTITY, (poses, db.skeleton.num_joints, 4)).copy()
    local_rot[:, 0] = root_rot
    local_rot[:, [db.skeleton.index(n) for n in TRUNK_JOINTS]] = trunk_local_rotations(r)
    fk = Clip(db.skeleton, root_pos, local_rot, 60.0).global_positions()
    shoulders = [db.skeleton.index("LeftArm"), db.skeleton.index("RightArm")]
    model = shoulder_positions(db.skeleton, root_pos, root_rot, r, shoulders)
    assert np.abs(model - fk[:, shoulders]).max() < 1e-12


def test_action_targets_rejects_unknown_hand_and_action():
    with pytest.raises(RequestError, match="hand"):
        action_targets("middle", "reach")
    with pytest.raises(RequestError, match="wave"):
        action_targets("left", "wave")


def test_saved_bvh_reads_back_as_the_same_motion_here_and_in_pybvh(db):
    pybvh = pytest.importorskip("pybvh")
    for clip in (db.locomotion["walk"].clip, db.actions["right"]["reach"].examples[7].clip):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "clip.bvh"
            save_bvh(clip, path, scale=0.01)  # centimetres, as Blender and most tools expect
            back = load_bvh(path, scale=0.01)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                other = pybvh.read_bvh_file(path, world_up="+y")
        assert back.skeleton.names == clip.skeleton.names and other.joint_names == list(clip.skeleton.names)
        assert np.abs(back.global_positions() - clip.global_positions()).max() < 1e-6
        assert other.fps == pytest.approx(60.0)
        assert np.abs(other.joint_positions() * 0.01 - clip.global_positions()).max() < 1e-6


# -- actions --------------------------------------------------------------------------------


@pytest.mark.parametrize("hand", HANDS)
@pytest.mark.parametrize("action", ["reach", "punch", "knock", "drink"])
def test_palm_at_apex_is_the_target(db, hand, action):
    targets = action_targets(hand, action)
    examples = db.actions[hand][action].examples
    assert len(targets) == len(examples)
    errors = [
        np.linalg.norm(_palm(db, ex.clip, hand)[ex.apex_frame] - t) for ex, t in zip(examples, targets, strict=True)
    ]
    assert max(errors) < 1e-3


@pytest.mark.parametrize("hand", HANDS)
def test_reach_apexes_cover_front_side_above_below_and_tetrahedralise(db, hand):
    sk = db.skeleton
    shoulder_j = _arm_joints(db, hand)[0]
    examples = db.actions[hand]["reach"].examples
    first = examples[0].clip.global_positions()[0]
    shoulder = first[shoulder_j]
    apex = np.array([_palm(db, ex.clip, hand)[ex.apex_frame] for ex in examples])
    rel = apex - shoulder
    outward = SIDE[hand] * rel[:, 0]
    assert (rel[:, 2] > 0.3).sum() >= 5, "front"
    assert (outward > 0.3).sum() >= 5, "side"
    assert (rel[:, 1] > 0.2).sum() >= 5, "above"
    assert (rel[:, 1] < -0.2).sum() >= 5, "below"
    lateral = (outward > np.abs(rel[:, 2])).sum()
    assert lateral >= len(apex) // 3  # lateral and forward-lateral reaches are favoured
    hull = ConvexHull(apex)
    tri = Delaunay(apex)
    a, b, c, d = (apex[tri.simplices[:, k]] for k in range(4))
    volumes = np.abs(np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))) / 6.0
    assert hull.volume > 0.15  # cubic metres: a real 3-D cloud, not a sheet
    assert volumes.sum() == pytest.approx(hull.volume, rel=1e-6)
    assert np.linalg.svd(rel - rel.mean(0), compute_uv=False).min() > 0.5  # no flat direction
    assert len(sk.names) == 31


@pytest.mark.parametrize("hand", HANDS)
def test_elbow_bent_reaches_fill_the_hull_near_the_shoulder(db, hand):
    # without reaches nearer than the 0.40 m shell the hull holds a hollow at the shoulder that no
    # blend reaches (a blend's elbow flexes between its examples'); there are bent-elbow reaches
    # in front of, beside, above and below the shoulder, and the far shell is still there
    shoulder_j = _arm_joints(db, hand)[0]
    examples = db.actions[hand]["reach"].examples
    shoulder = examples[0].clip.global_positions()[0, shoulder_j]
    apex = np.array([_palm(db, ex.clip, hand)[ex.apex_frame] for ex in examples])
    rel = (apex - shoulder) * np.array([SIDE[hand], 1.0, 1.0])
    dist = np.linalg.norm(rel, axis=1)
    near = rel[dist < 0.3]
    assert len(near) >= 12 and dist.min() > 0.15
    assert (near[:, 2] > 0.1).sum() >= 4, "in front"
    assert (near[:, 0] > 0.1).sum() >= 4, "beside"
    assert (near[:, 1] > 0.1).sum() >= 3, "above"
    assert (near[:, 1] < -0.1).sum() >= 3, "below"
    assert (dist > 0.56).sum() >= 20  # the far shell stays


def _elbow_flex_deg(pos: np.ndarray, joints) -> np.ndarray:
    s, e, w = (pos[:, j] for j in joints)
    upper, fore = e - s, w - e
    cos = np.sum(upper * fore, -1) / (np.linalg.norm(upper, axis=-1) * np.linalg.norm(fore, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_joint_limits_hold_over_all_frames(db):
    sk = db.skeleton
    chest = sk.index("Spine1")
    worst_elbow, worst_cone, worst_hyper = 0.0, 0.0, 0.0
    for _, clip in _all_clips(db):
        pos, rot = clip.global_transforms()
        for hand in HANDS:
            joints = _arm_joints(db, hand)
            worst_elbow = max(worst_elbow, _elbow_flex_deg(pos, joints).max())
            # the forearm turns about its hinge only, and only one way (no hyper-extension)
            hinge = np.array([0.0, -SIDE[hand], 0.0])
            rv = quat.to_rotvec(clip.local_rot[:, joints[1]])
            along = rv @ hinge
            worst_hyper = max(worst_hyper, float(np.max(-along)), float(np.abs(rv - along[:, None] * hinge).max()))
            # upper arm inside a cone around out-and-forward, in the chest frame
            upper = quat.rotate(quat.conj(rot[:, chest]), pos[:, joints[1]] - pos[:, joints[0]])
            axis = np.array([SIDE[hand], 0.0, 1.0]) / np.sqrt(2.0)
            cos = upper @ axis / np.linalg.norm(upper, axis=-1)
            worst_cone = max(worst_cone, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
    assert worst_elbow <= ELBOW_LIMIT_DEG + 1e-6
    assert worst_hyper < 1e-6
    assert worst_cone <= SHOULDER_CONE_DEG


@pytest.mark.parametrize("hand", HANDS)
def test_reaches_anticipate_curve_overshoot_settle_and_do_not_freeze(db, hand):
    # a reach as people do it: the trunk starts first, the palm travels a curved path with a
    # bell that peaks before half-way, passes the target by about a centimetre and settles on
    # it at the apex, is slow there only briefly, and the trunk comes back after the hand
    trunk = [db.skeleton.index(n) for n in ("LowerBack", "Spine", "Spine1")]
    chest_j = db.skeleton.index("Spine1")
    for ex, target in zip(db.actions[hand]["reach"].examples, action_targets(hand, "reach"), strict=True):
        clip, apex = ex.clip, ex.apex_frame
        palm = _palm(db, clip, hand)
        start = palm[0]
        speed = _speed(palm, clip.fps)
        peak = int(np.argmax(speed[:apex]))
        resting = np.flatnonzero(speed[:peak] < 0.05 * speed[peak])
        onset = int(resting[-1]) if resting.size else 0
        bend = np.degrees(quat.angle_between(clip.local_rot[:, trunk], quat.IDENTITY).sum(axis=1))
        if bend[apex] > 2.0:  # anticipation: the trunk starts before the hand moves on the body
            pos, rot = clip.global_transforms()
            on_body = quat.rotate(quat.conj(rot[:, chest_j]), palm - pos[:, chest_j])
            body_speed = _speed(on_body, clip.fps)
            hand_starts = np.flatnonzero(body_speed > 0.05 * body_speed[:apex].max())[0]
            trunk_speed = np.abs(np.gradient(bend))
            trunk_starts = np.flatnonzero(trunk_speed > 0.05 * trunk_speed[:apex].max())[0]
            assert trunk_starts + 2 <= hand_starts, ex.source
        assert 0.2 < (peak - onset) / (apex - onset) < 0.6, ex.source  # the apex is after the settle
        chord = target - start
        unit = chord / np.linalg.norm(chord)
        rel = palm[onset:apex] - start
        off_line = rel - np.outer(rel @ unit, unit)
        assert np.linalg.norm(off_line, axis=1).max() > 0.01, ex.source  # a curved path
        overshoot = ((palm[onset:apex] - target) @ unit).max()
        assert 0.002 < overshoot < 0.016, ex.source
        slow = np.concatenate([[0], speed[apex - 12 : apex + 13] < 0.05 * speed[peak], [0]]).astype(int)
        edges = np.flatnonzero(np.diff(slow))
        assert (edges[1::2] - edges[::2]).max(initial=0) <= 6, ex.source  # near-still for 0.1 s at most
        back = np.flatnonzero(np.linalg.norm(palm[apex:] - start, axis=1) < 0.1 * np.linalg.norm(chord))[0]
        if bend[apex] > 2.0:  # follow-through: the trunk is still on its way back then
            assert bend[apex + back] > 0.05 * bend[apex], ex.source


@pytest.mark.parametrize("hand", HANDS)
def test_feet_stay_planted_and_the_other_arm_hangs_during_one_handed_actions(db, hand):
    other = "right" if hand == "left" else "left"
    other_arm = db.partition.arm(other)
    other_shoulder, _, other_wrist = _arm_joints(db, other)
    feet = [db.partition.foot(s) for s in HANDS] + [db.partition.toe(s) for s in HANDS]
    neutral = db.actions[hand]["reach"].examples[0].clip.local_rot[0]
    for kind, action in db.actions[hand].items():
        for ex in action.examples:
            rot, pos = ex.clip.local_rot, ex.clip.global_positions()
            assert np.abs(pos[:, feet] - pos[:1, feet]).max() < 1e-6, ex.source  # planted
            if kind != "punch":  # a punch turns and shifts the pelvis; the rest stand still on it
                assert np.abs(ex.clip.root_pos - ex.clip.root_pos[0]).max() < 1e-12
                assert quat.angle_between(rot[:, 0], rot[:1, 0]).max() < 1e-9
            # the free arm hangs (partly under gravity, so it sways a little with the body)
            assert (pos[:, other_shoulder, 1] - pos[:, other_wrist, 1]).min() > 0.45
            assert np.degrees(quat.angle_between(rot[:, other_arm], rot[:1, other_arm]).max()) < 30.0
            # every example starts and ends in the one neutral pose
            assert quat.angle_between(rot[0], neutral).max() < 1e-6, ex.source
            assert quat.angle_between(rot[-1], neutral).max() < 1e-6, ex.source


def test_far_reaches_bend_and_turn_the_trunk(db):
    trunk = [db.skeleton.index(n) for n in ("LowerBack", "Spine", "Spine1")]
    shoulder_j = _arm_joints(db, "left")[0]
    near, far = [], []
    for ex, target in zip(db.actions["left"]["reach"].examples, action_targets("left", "reach"), strict=True):
        rest_shoulder = ex.clip.global_positions()[0, shoulder_j]
        bend = np.degrees(quat.angle_between(ex.clip.local_rot[ex.apex_frame, trunk], quat.IDENTITY).sum())
        (far if np.linalg.norm(target - rest_shoulder) > 0.56 else near).append(bend)
    assert len(far) >= 8 and len(near) >= 8
    assert np.median(far) > 8.0 and np.median(far) > 3 * np.median(near)


def test_punches_strike_extended_and_fast_turning_rather_than_bowing(db):
    ms = _bench("motion_stats")
    for hand in HANDS:
        joints = _arm_joints(db, hand)
        for i, ex in enumerate(db.actions[hand]["punch"].examples):
            pos = ex.clip.global_positions()
            elbow = _elbow_flex_deg(pos[ex.apex_frame : ex.apex_frame + 1], joints)[0]
            if i % 2:
                assert elbow < 18.0  # CMU 143_23 (shadow boxing, into the air): 14-20
            else:  # a closer target: the fist lands with the elbow bent, so the hull has depth
                assert 35.0 < elbow < 60.0
            profile = ms.wrist_speed_profile(ex.clip, joints[2], ex.apex_frame)
            assert profile.peak_speed_mps > 4.0  # m/s: a strike, not a reach
            assert profile.peak_time_ratio > 0.6  # ballistic: fastest just before the impact
            assert profile.hold_s == 0.0  # it snaps back at once
            turns = ms.apex_turns_deg(ex.clip, db.partition, profile.onset, ex.apex_frame)
            assert turns["pelvis_turn_deg"] > 8.0 and turns["chest_turn_deg"] > 20.0  # CMU 143_23: 8-28, 23-41
            assert abs(turns["trunk_flexion_change_deg"]) < 10.0  # the old built-in bowed 26-30 deg
            heading = np.degrees(ms.heading_rad(ex.clip, db.partition))
            assert -SIDE[hand] * (heading[ex.apex_frame] - heading[0]) > 8.0  # a right punch turns left


def test_knocks_rap_the_door_three_times_with_the_wrist(db):
    for hand in HANDS:
        side = SIDE[hand]
        wrist_j, fore_j = db.partition.hand(hand), _arm_joints(db, hand)[1]
        for ex, target in zip(db.actions[hand]["knock"].examples, action_targets(hand, "knock"), strict=True):
            gap = np.linalg.norm(_palm(db, ex.clip, hand) - target, axis=-1)
            touching = gap < 1e-3
            assert touching[ex.apex_frame]
            assert np.count_nonzero(np.diff(touching.astype(int)) == 1) == 3
            # the raps are the wrist's: it flexes and cocks back by far more than the elbow moves
            contacts = np.flatnonzero(touching)
            span = slice(contacts[0] - 8, contacts[-1] + 1)
            flexion = quat.to_rotvec(ex.clip.local_rot[span, wrist_j]) @ np.array([0.0, 0.0, -side])
            elbow = quat.to_rotvec(ex.clip.local_rot[span, fore_j]) @ np.array([0.0, -side, 0.0])
            assert np.degrees(np.ptp(flexion)) > 30.0
            assert np.ptp(flexion) > 2.0 * np.ptp(elbow)


def test_drinking_brings_the_bottle_to_the_mouth_and_the_head_meets_it(db):
    ms = _bench("motion_stats")
    head = db.partition.head
    for hand in HANDS:
        for ex in db.actions[hand]["drink"].examples:
            pos = ex.clip.global_positions()
            palm = _palm(db, ex.clip, hand)
            apex = ex.apex_frame
            assert np.linalg.norm(palm[apex] - pos[apex, head]) < 0.2
            assert np.linalg.norm(palm[0] - pos[0, head]) > 0.6
            flexion = ms.trunk_flexion_deg(ex.clip, db.partition)
            assert flexion[apex] - flexion[0] > 15.0  # the trunk comes forward to meet the bottle
            # then the head tips back with the bottle at the mouth (it rides along, never still)
            ride = slice(apex, apex + 60)
            forward = quat.rotate(ex.clip.global_rotations()[ride, head], np.array([0.0, 0.0, 1.0]))
            assert np.degrees(np.arcsin(forward[-1, 1]) - np.arcsin(forward[0, 1])) > 20.0
            distance = np.linalg.norm(palm[ride] - pos[ride, head], axis=-1)
            assert np.ptp(distance) < 0.05
            speed = _speed(palm, ex.clip.fps)
            assert (speed[apex - 6 : apex + 30] < 0.05 * speed[:apex].max()).sum() <= 3


# -- locomotion -----------------------------------------------------------------------------


@pytest.mark.parametrize("name, speed", [("idle", 0.0), ("walk", 1.3), ("run", 3.0)])
def test_locomotion_speed_and_closed_seamless_cycle(db, name, speed):
    loco = db.locomotion[name]
    clip = loco.clip
    assert loco.loopable and clip.fps == 60.0
    period = clip.num_frames - 1
    pos = clip.global_positions()
    shift = clip.root_pos[-1] - clip.root_pos[0]
    assert shift[1] == pytest.approx(0.0, abs=1e-12) and abs(shift[0]) < 1e-9
    assert loco.speed_mps == pytest.approx(speed)
    assert shift[2] / (period / clip.fps) == pytest.approx(speed, abs=1e-9)
    # the last frame is the first frame moved on by the cycle's displacement
    assert np.abs(pos[-1] - (pos[0] + shift)).max() < 1e-9
    # and the motion runs through the seam as smoothly as anywhere inside the cycle
    looped = np.concatenate([pos[:-1], pos[:3] + shift])  # ..., last - 1, then the next cycle's first three
    accel = np.linalg.norm(np.diff(looped, 2, axis=0), axis=-1).max(axis=1)
    inside, seam = accel[: period - 2], accel[period - 2 : period]
    assert seam.max() <= 1.5 * inside.max() + 1e-9


def _two_cycles(loco) -> tuple[np.ndarray, dict, dict]:
    """World positions, end-site positions and contact masks of a closed cycle played twice, so
    every contact (also one across the seam) appears whole once."""
    clip = loco.clip
    shift = clip.root_pos[-1] - clip.root_pos[0]
    pos = clip.global_positions()
    ends = clip.end_site_positions()
    twice = np.concatenate([pos[:-1], pos + shift])
    twice_ends = {j: np.concatenate([e[:-1], e + shift]) for j, e in ends.items()}
    masks = {s: np.concatenate([m[:-1], m]) for s in HANDS for m in [loco.contacts.mask(s, clip.num_frames)]}
    return twice, twice_ends, masks


@pytest.mark.parametrize("name", ["idle", "walk", "run"])
def test_stance_feet_roll_heel_to_toe_and_stay_planted(db, name):
    # a contact begins at the heel strike with the toes up, the foot lowers until flat, then the
    # ball of the foot (the ToeBase joint) stays put on the ground while the heel rises to the
    # toe-off; nothing goes through the floor, and the feet do swing
    loco = db.locomotion[name]
    pos, ends, masks = _two_cycles(loco)
    for side in HANDS:
        ball, ankle = db.partition.toe(side), db.partition.foot(side)
        mask = masks[side]
        assert mask.mean() >= 0.3
        assert ends[ball][:, 1].min() > -0.005 and pos[:, ball, 1].min() > -0.002
        if name == "idle":
            assert mask.all() and np.abs(pos[:, [ball, ankle]] - pos[:1, [ball, ankle]]).max() < 1e-9
            continue
        assert (~mask).mean() > 0.3  # the foot does swing
        floor = pos[mask, ball, 1].min()
        runs = _bench("motion_stats").mask_runs(mask)
        whole = runs[(runs[:, 0] > 0) & (runs[:, 1] < len(mask) - 1)]
        assert len(whole) >= 1
        for a, b in whole:
            height = pos[a : b + 1, ball, 1]
            assert height[0] > floor + 0.004  # the heel strikes first, toes up
            flat = a + int(np.flatnonzero(height < floor + 1e-3)[0])
            assert flat - a <= 0.3 * (b - a)  # the foot is flat early in the stance
            planted = pos[flat : b + 1, ball]
            assert np.abs(planted - planted[0])[:, [0, 2]].max() < 2e-3  # the ball does not slide
            assert np.abs(planted[:, 1] - floor).max() < 1e-3
            assert pos[b, ankle, 1] - pos[flat, ankle, 1] > 0.05  # the heel is well up at toe-off


@pytest.mark.parametrize("name", ["walk", "run"])
def test_the_loop_seam_sits_at_a_calm_moment(db, name):
    # Clip.loop_to blends the seam; it should have nothing to smooth there, so the cycle's first
    # frame is among its calmest (angular accelerations of all joints) and no foot strikes near it
    loco = db.locomotion[name]
    clip = loco.clip
    period = clip.num_frames - 1
    q = clip.local_rot[:period]
    prev, nxt = np.roll(q, 1, axis=0), np.roll(q, -1, axis=0)
    back = quat.to_rotvec(quat.canonical(quat.mul(quat.conj(prev), q)))
    fwd = quat.to_rotvec(quat.canonical(quat.mul(quat.conj(q), nxt)))
    acc = np.sum(np.linalg.norm(fwd - back, axis=-1) ** 2, axis=1)
    assert acc[0] <= np.percentile(acc, 30)
    for side in HANDS:
        strikes = loco.contacts.strikes(side)
        assert np.min(np.minimum(strikes, period - strikes)) >= 3


@pytest.mark.parametrize("name", ["idle", "walk", "run"])
def test_contacts_agree_with_the_footstep_detector(db, name):
    # the generator's own stance phases are the ground truth; the project's detector,
    # run on the motion alone, should see (almost) the same contacts
    loco = db.locomotion[name]
    found = detect_cycle_contacts(loco.clip, db.partition)
    frames = loco.clip.num_frames
    for side in HANDS:
        mine, theirs = loco.contacts.mask(side, frames), found.mask(side, frames)
        assert np.count_nonzero(mine != theirs) <= 4
        mine_strikes = loco.contacts.strikes(side)
        for strike in found.strikes(side):
            assert np.abs(mine_strikes - strike).min() <= 2


def test_walk_has_double_support_and_run_has_flight(db):
    def masks(name):
        loco = db.locomotion[name]
        return [loco.contacts.mask(s, loco.clip.num_frames) for s in HANDS]

    left, right = masks("walk")
    assert (left & right).any() and (left | right).all()
    left, right = masks("run")
    assert not (left & right).any() and (~(left | right)).any()
    for name in ("walk", "run"):
        contacts = db.locomotion[name].contacts
        assert len(contacts.strikes("left")) >= 1 and len(contacts.strikes("right")) >= 1


@pytest.mark.parametrize("name", ["walk", "run"])
def test_arms_swing_against_the_legs_and_the_trunk_turns_like_captures(db, name):
    clip = db.locomotion[name].clip
    pos = clip.global_positions()
    rel = pos - clip.root_pos[:, None]  # straight along +Z: forward = z
    sk = db.skeleton
    for hand in HANDS:
        other = "right" if hand == "left" else "left"
        wrist = rel[:, db.partition.hand(hand), 2]
        same_leg = rel[:, db.partition.foot(hand), 2]
        other_leg = rel[:, db.partition.foot(other), 2]
        assert np.corrcoef(wrist, same_leg)[0, 1] < -0.7  # CMU 16_21 / 16_11 / 16_35: -0.82..-0.93
        assert np.corrcoef(wrist, other_leg)[0, 1] > 0.7
    shoulders = rel[:, sk.index("LeftArm")] - rel[:, sk.index("RightArm")]
    hips = rel[:, sk.index("LeftUpLeg")] - rel[:, sk.index("RightUpLeg")]
    shoulder_yaw = np.arctan2(-shoulders[:, 2], shoulders[:, 0])
    hip_yaw = np.arctan2(-hips[:, 2], hips[:, 0])
    correlation = np.corrcoef(shoulder_yaw, hip_yaw)[0, 1]
    if name == "walk":  # the thorax counter-rotates against the pelvis (CMU 16_21: -0.58)
        assert correlation < -0.4
    else:  # running, the shoulders turn with the pelvis and more than it (CMU 16_35: 0.81, 13 vs 5 deg)
        assert correlation > 0.5 and np.ptp(shoulder_yaw) > 2.0 * np.ptp(hip_yaw)


def test_idle_shifts_its_weight_breathes_glances_and_never_freezes(db):
    clip = db.locomotion["idle"].clip
    assert clip.duration_s >= 6.0
    x = clip.root_pos[:, 0]
    assert 0.02 < np.ptp(x) < 0.08
    # weight shifts: the pelvis dwells over one foot, then the other (not a sine through the middle)
    half = 0.5 * np.ptp(x)
    assert np.mean(np.abs(x - x.mean()) > 0.6 * half) > 0.5
    roll = quat.to_rotvec(clip.local_rot[:, 0])[:, 2]
    assert np.corrcoef(x, roll)[0, 1] > 0.8  # the loaded hip rises
    chest = quat.to_rotvec(clip.local_rot[:, db.skeleton.index("Spine")])[:, 0]
    assert np.ptp(chest) > np.deg2rad(0.3)  # breathing
    forward = quat.rotate(clip.global_rotations()[:, db.partition.head], np.array([0.0, 0.0, 1.0]))
    assert np.degrees(np.ptp(np.arctan2(forward[:, 0], forward[:, 2]))) > 15.0  # glances
    # nothing of the upper body is frozen: neck, wrists and fingers included
    moving = ("Neck", "Neck1", "Head", "LeftHand", "RightHand", "LeftFingerBase", "RightFingerBase", "LThumb")
    for name in moving:
        j = db.skeleton.index(name)
        assert np.degrees(quat.angle_between(clip.local_rot[:, j], clip.local_rot[:1, j]).max()) > 1.0, name


# -- two-handed samples -----------------------------------------------------------------------


def _trunk_rotvecs(db: MotionDatabase, clip, frame: int) -> np.ndarray:
    trunk = [db.skeleton.index(n) for n in ("LowerBack", "Spine", "Spine1")]
    return quat.to_rotvec(clip.local_rot[frame, trunk]).ravel()  # 9 DOFs


def test_two_handed_samples_share_targets_and_keep_the_idle_arm_neutral(db):
    for s in db.two_handed:
        last = s.both.num_frames - 1
        for hand, single in (("left", s.left), ("right", s.right)):
            both_palm = _palm(db, s.both, hand)[last]
            assert np.linalg.norm(both_palm - _palm(db, single, hand)[last]) < 1e-3
            other_arm = db.partition.arm("right" if hand == "left" else "left")
            rot = single.local_rot[:, other_arm]
            assert quat.angle_between(rot, rot[:1]).max() < 1e-6


def test_two_handed_trunk_differs_from_each_single_one_and_lies_between(db):
    differs, between, total = 0, 0, 0
    for s in db.two_handed:
        last = s.both.num_frames - 1
        left, right, both = (_trunk_rotvecs(db, c, last) for c in (s.left, s.right, s.both))
        if np.abs(both - left).max() > np.deg2rad(0.5) and np.abs(both - right).max() > np.deg2rad(0.5):
            differs += 1
        lo, hi = np.minimum(left, right), np.maximum(left, right)
        tol = np.deg2rad(0.5)
        between += int(np.sum((both >= lo - tol) & (both <= hi + tol)))
        total += both.size
    assert differs >= 0.85 * len(db.two_handed)
    assert between / total > 0.6
    # not a linear blend of the two: a per-DOF least-squares weight leaves a residual
    rows = []
    for s in db.two_handed:
        last = s.both.num_frames - 1
        rows.append([_trunk_rotvecs(db, c, last) for c in (s.left, s.right, s.both)])
    left, right, both = np.moveaxis(np.array(rows), 1, 0)
    diff = left - right
    w = np.sum(diff * (both - right), axis=0) / np.sum(diff * diff, axis=0)
    residual = both - (w * left + (1 - w) * right)
    assert np.sqrt(np.mean(residual**2)) > np.deg2rad(0.5)


# -- realism: the benchmark's verdicts ------------------------------------------------------------------


@pytest.fixture(scope="module")
def realism(db, cmu_dir):
    """bench/realism.py's whole measurement of this database against the CMU clips."""
    module = _bench("realism")
    module.CMU_DIR = cmu_dir
    return module.measure_all(db, {name: module.load_cmu(name) for name in module.CMU_FIRST_FRAME})


def test_every_realism_statistic_sits_inside_captures_range(realism):
    # each built-in statistic within the range spanned by the CMU clips, or within 25% of the
    # nearest CMU value (bench/realism.py's rule, with its documented exceptions: toe slide may
    # be less, the apex hold has an absolute 0.1 s); the generator was tuned to pass them all
    assert len(realism.rows) >= 53
    failed = [f"{r.group}: {r.statistic} = {r.builtin} vs CMU {r.cmu_range}" for r in realism.rows if not r.passed]
    assert not failed, "\n".join(failed)


def test_realism_rule_fails_what_it_should(realism):
    # the guard guards: the old generator's numbers (the table) fail the same rule
    rule = _bench("realism").passes
    assert not rule(46_350, (16_067, 32_213))  # toe-off acceleration spike
    assert not rule(0.0, (11.0, 24.7))  # forearms that never twist
    assert not rule(0.33, (8.02, 8.02))  # a statue-still idle
    assert not rule(0.38, (0.0, 0.0), absolute=0.1)  # a frozen reach apex
    assert rule(0.07, (0.0, 0.0), absolute=0.1) and not rule(0.07, (0.0, 0.0))
