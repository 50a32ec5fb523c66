"""Spatial alignment (Sec. 3.2): Horn's closed form, point clouds, alignment on real CMU clips."""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition, partition_skeleton
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts
from motionsplice.data.database import Action, ActionExample, Locomotion, MotionDatabase
from motionsplice.errors import RequestError
from motionsplice.method import spatial_alignment as sa
from scipy.spatial.transform import Rotation


@pytest.fixture(scope="module")
def clips(cmu_clips) -> dict[str, Clip]:
    """Walk, run, drink, punch at 60 fps with the T-pose frame 0 dropped."""
    return {name: cmu_clips[name].slice(1).resample(60.0) for name in ("16_21", "16_35", "79_38", "143_23")}


@pytest.fixture(scope="module")
def partition(clips) -> BodyPartition:
    return partition_skeleton(clips["16_21"].skeleton)


# -- Horn's closed form ----------------------------------------------------------------------


def test_horn_matches_scipy_align_vectors_weighted_and_vectorised():
    rng = np.random.default_rng(7)
    moving = rng.normal(size=(6, 25, 3))
    true = Rotation.random(6, random_state=3)
    reference = np.stack([true[i].apply(moving[i]) for i in range(6)]) + 0.05 * rng.normal(size=(6, 25, 3))
    weights = rng.uniform(0.1, 2.0, size=25)
    q = sa.horn_rotation(reference, moving, weights)
    assert q.shape == (6, 4)
    for i in range(6):
        expected, _ = Rotation.align_vectors(reference[i], moving[i], weights=weights)
        assert np.allclose(quat.canonical(q[i]), quat.canonical(expected.as_quat()), atol=1e-9)


def test_horn_exact_rotation_recovered():
    rng = np.random.default_rng(1)
    moving = rng.normal(size=(40, 3))
    q_true = Rotation.from_rotvec([0.3, -1.1, 2.0]).as_quat()
    q = sa.horn_rotation(quat.rotate(q_true, moving), moving)
    assert np.allclose(quat.canonical(q), quat.canonical(q_true), atol=1e-12)


def test_horn_rejects_bad_shapes():
    with pytest.raises(RequestError):
        sa.horn_rotation(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(RequestError):
        sa.horn_rotation(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(RequestError):
        sa.horn_rotation(np.ones((5, 3)), np.ones((5, 3)), weights=-np.ones(5))


# -- point clouds ----------------------------------------------------------------------------


def test_point_cloud_is_invariant_to_root_motion(clips, partition):
    """In the pelvis frame the cloud ignores where the root is and which way it faces."""
    walk = clips["16_21"]
    turn = Rotation.from_euler("y", 73, degrees=True).as_quat()
    moved = walk.with_(
        root_pos=quat.rotate(turn, walk.root_pos) + np.array([3.0, 0.2, -5.0]),
        local_rot=np.concatenate([quat.mul(turn, walk.local_rot[:, :1]), walk.local_rot[:, 1:]], axis=1),
    )
    a = sa.upper_body_point_cloud(walk, partition)
    b = sa.upper_body_point_cloud(moved, partition)
    assert a.shape == (walk.num_frames, len(sa.upper_body_joints(partition)), 3)
    assert np.allclose(a, b, atol=1e-9)


def test_cloud_choices(partition):
    torso = sa.upper_body_joints(partition, "torso")
    full = sa.upper_body_joints(partition, "upper_body")
    assert len(torso) == len(partition.trunk) + 4
    assert len(full) == len(partition.trunk) + len(partition.left_arm) + len(partition.right_arm)
    assert set(torso) <= set(full)
    with pytest.raises(RequestError):
        sa.upper_body_joints(partition, "legs")


# -- alignment on real clips ---------------------------------------------------------------------


def test_known_rotation_on_real_upper_body_is_recovered(clips, partition):
    drink = clips["79_38"]
    q_known = Rotation.from_rotvec([0.2, -0.35, 0.1]).as_quat()
    base = sa.base_joint(partition)
    assert drink.skeleton.names[base] == "LowerBack"
    rotated = drink.with_(local_rot=sa.apply_alignment(drink.local_rot, q_known, base))
    for cloud in sa.CLOUDS:
        result = sa.align_upper_body(rotated, drink, partition, cloud=cloud)
        assert np.allclose(quat.canonical(result.qr), quat.canonical(q_known), atol=1e-9)
        assert result.rms_after_m < 1e-9 < result.rms_before_m


@pytest.mark.parametrize(("locomotion", "action"), [("16_21", "79_38"), ("16_35", "143_23")])
def test_alignment_lowers_residual_on_real_pairs(clips, partition, locomotion, action):
    result = sa.align_upper_body(clips[locomotion], clips[action], partition)
    assert result.mode == "pair" and result.qr.shape == (4,)
    assert result.rms_after_m < result.rms_before_m
    # a modest correction of the general direction, not a flip
    assert 1.0 < result.angle_deg < 30.0
    json_ready = result.to_dict()
    assert json_ready["rms_after_m"] == pytest.approx(result.rms_after_m)


def test_whole_arm_cloud_is_biased_by_the_acting_arm(clips, partition):
    """Why the default cloud is the torso: whole arms make the trunk fit worse than no alignment."""
    walk, drink = clips["16_21"], clips["79_38"]
    trunk_ref, trunk_mov = sa.normalised_pairs(
        sa.pivot_point_cloud(walk, partition, "torso"), sa.pivot_point_cloud(drink, partition, "torso")
    )
    torso_fit = sa.align_upper_body(walk, drink, partition, cloud="torso")
    full_fit = sa.align_upper_body(walk, drink, partition, cloud="upper_body")
    before = sa._rms(trunk_ref, trunk_mov)
    assert sa._rms(trunk_ref, quat.rotate(torso_fit.qr, trunk_mov)) < before
    assert sa._rms(trunk_ref, quat.rotate(full_fit.qr, trunk_mov)) > before


def test_per_pair_keeps_action_motion_per_frame_erases_it(clips, partition):
    """The measurement behind mode="pair": per-frame rotations fit better but eat the action."""
    walk, drink = clips["16_21"], clips["79_38"]
    pair = sa.align_upper_body(walk, drink, partition, mode="pair")
    per_frame = sa.align_upper_body(walk, drink, partition, mode="per_frame")
    assert per_frame.rms_after_m <= pair.rms_after_m  # per frame always fits at least as well
    _, cloud = sa.normalised_pairs(
        sa.pivot_point_cloud(walk, partition), sa.pivot_point_cloud(drink, partition), per_frame.frame_pairs
    )

    def own_motion(points):  # RMS deviation of the torso from its own mean pose
        return float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=-1))))

    original = own_motion(cloud)
    kept_pair = own_motion(quat.rotate(pair.qr, cloud))
    kept_per_frame = own_motion(quat.rotate(per_frame.per_frame_qr[:, None], cloud))
    assert kept_pair == pytest.approx(original, rel=1e-9)
    assert kept_per_frame < 0.8 * original
    # per-frame qr changes fast from pair to pair: jitter it would inject into the trunk
    speed = np.degrees(quat.angle_between(per_frame.per_frame_qr[1:], per_frame.per_frame_qr[:-1])) * 60
    assert np.median(speed) > 20.0


def test_apply_alignment_rotates_the_cloud_and_matches_qp_qr(clips, partition):
    walk, drink = clips["16_21"], clips["79_38"]
    result = sa.align_upper_body(walk, drink, partition)
    base = sa.base_joint(partition)
    aligned = drink.with_(local_rot=sa.apply_alignment(drink.local_rot, result, base))
    assert np.allclose(
        sa.pivot_point_cloud(aligned, partition),
        quat.rotate(result.qr, sa.pivot_point_cloud(drink, partition)),
        atol=1e-9,
    )
    # only the base joint changed
    others = np.setdiff1d(np.arange(drink.skeleton.num_joints), [base])
    assert np.array_equal(aligned.local_rot[:, others], drink.local_rot[:, others])
    # spliced under the walk's pelvis qp: world base orientation is (qp * qr) * action base local
    qp = walk.local_rot[: drink.num_frames, partition.pelvis]
    n = len(qp)
    world_base = quat.mul(qp, aligned.local_rot[:n, base])
    expected = quat.mul(sa.aligned_base_orientation(qp, result.qr), drink.local_rot[:n, base])
    assert np.allclose(quat.canonical(world_base), quat.canonical(expected), atol=1e-12)


def test_precompute_alignments_keys_every_pair(clips, partition):
    empty = FootContacts(np.zeros((0, 2), int), np.zeros((0, 2), int), 60.0)
    walk, run = clips["16_21"], clips["16_35"]
    db = MotionDatabase(
        name="cmu-test",
        skeleton=walk.skeleton,
        partition=partition,
        fps=60.0,
        locomotion={
            "walk": Locomotion("walk", walk, False, empty, 1.0),
            "run": Locomotion("run", run, False, empty, 2.0),
        },
        actions={
            "left": {},
            "right": {
                "drink": Action("drink", "right", "drink", [ActionExample(clips["79_38"], 200, "79_38")]),
                "punch": Action(
                    "punch",
                    "right",
                    "punch",
                    [
                        ActionExample(clips["143_23"].slice(0, 150), 75, "143_23a"),
                        ActionExample(clips["143_23"].slice(150, 300), 75, "143_23b"),
                    ],
                ),
            },
        },
    )
    table = sa.precompute_alignments(db)
    assert set(table) == {(loco, "right", act) for loco in ("walk", "run") for act in ("drink", "punch")}
    for alignment in table.values():
        assert alignment.rms_after_m < alignment.rms_before_m
    # the load-time table (clouds cached per clip) equals aligning each pair on its own
    direct = sa.align_upper_body(run, [clips["79_38"]], partition)
    assert np.allclose(table[("run", "right", "drink")].qr, direct.qr, atol=1e-12)
    # both punch examples are aligned together: one qr over all their pairs
    assert table[("walk", "right", "punch")].frame_pairs == 2 * max(walk.num_frames, 150)


def test_bad_arguments(clips, partition):
    with pytest.raises(RequestError):
        sa.align_upper_body(clips["16_21"], clips["79_38"], partition, mode="dtw")
    with pytest.raises(RequestError):
        sa.align_upper_body(clips["16_21"], [], partition)


def test_resample_cloud_is_linear_in_normalised_time():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(11, 4, 3))
    out = sa.resample_cloud(points, 21)
    assert out.shape == (21, 4, 3)
    assert np.allclose(out[::2], points)  # every other frame is an original one
    assert np.allclose(out[1], 0.5 * (points[0] + points[1]))
    assert np.array_equal(sa.resample_cloud(points, 11), points)
    assert np.allclose(sa.resample_cloud(points[:1], 5), np.repeat(points[:1], 5, axis=0))
