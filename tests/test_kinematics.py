"""World rotations and positions of FK are consistent with each other on real capture."""

from __future__ import annotations

import numpy as np
from motionsplice.core import quat


def test_global_rotations_compose_locals_and_place_children(cmu_clips):
    for name, clip in cmu_clips.items():
        clip = clip.slice(0, 120)
        world_rot = clip.global_rotations()
        world_pos = clip.global_positions()
        parents = clip.skeleton.parents
        assert world_rot.shape == (clip.num_frames, clip.skeleton.num_joints, 4)
        np.testing.assert_allclose(np.linalg.norm(world_rot, axis=-1), 1.0, atol=1e-12)
        np.testing.assert_allclose(world_rot[:, 0], clip.local_rot[:, 0], atol=1e-12)
        for j in range(1, clip.skeleton.num_joints):
            p = parents[j]
            composed = quat.mul(world_rot[:, p], clip.local_rot[:, j])
            # q and -q are one rotation
            np.testing.assert_allclose(np.abs(np.sum(composed * world_rot[:, j], axis=-1)), 1.0, atol=1e-9)
            bone = quat.rotate(world_rot[:, p], clip.skeleton.offsets[j])
            np.testing.assert_allclose(world_pos[:, j] - world_pos[:, p], bone, atol=1e-9, err_msg=name)


def test_chain_transforms_pose_a_few_joints_exactly_as_the_whole_skeleton(cmu_clips):
    from motionsplice.core.kinematics import chain_transforms, forward_kinematics

    for clip in cmu_clips.values():
        clip = clip.slice(0, 60)
        sk = clip.skeleton
        pos, rot = forward_kinematics(sk.parents, clip.root_pos, clip.local_rot, sk.offsets)
        joints = [sk.num_joints - 1, 0, sk.num_joints // 2, 2]  # any order, the root too
        chain_pos, chain_rot = chain_transforms(sk.parents, clip.root_pos, clip.local_rot, sk.offsets, joints)
        np.testing.assert_array_equal(chain_pos, pos[:, joints])
        np.testing.assert_array_equal(chain_rot, rot[:, joints])
        only_pos, none = chain_transforms(sk.parents, clip.root_pos, clip.local_rot, sk.offsets, joints, False)
        assert none is None and np.array_equal(only_pos, chain_pos)


def test_two_bone_ik_reaches_and_respects_pole():
    from motionsplice.core import quat
    from motionsplice.core.kinematics import two_bone_ik

    rng = np.random.default_rng(0)
    shoulder = rng.normal(size=(20, 3))
    elbow = shoulder + rng.normal(size=(20, 3)) * 0.3
    hand = elbow + rng.normal(size=(20, 3)) * 0.3
    reach = np.linalg.norm(elbow - shoulder, axis=1) + np.linalg.norm(hand - elbow, axis=1)
    direction = rng.normal(size=(20, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    target = shoulder + direction * (reach * rng.uniform(0.4, 0.95, 20))[:, None]
    pole = rng.normal(size=(20, 3))
    d_sh, d_el = two_bone_ik(shoulder, elbow, hand, target, pole=pole)  # vectorised over the 20
    new_elbow = shoulder + quat.rotate(d_sh, elbow - shoulder)
    new_hand = shoulder + quat.rotate(d_sh, elbow + quat.rotate(d_el, hand - elbow) - shoulder)
    np.testing.assert_allclose(new_hand, target, atol=1e-9)
    line = (target - shoulder) / np.linalg.norm(target - shoulder, axis=1, keepdims=True)
    off = new_elbow - shoulder - np.sum((new_elbow - shoulder) * line, axis=1, keepdims=True) * line
    want = pole - np.sum(pole * line, axis=1, keepdims=True) * line
    assert np.all(np.sum(off * want, axis=1) > 0)  # the elbow swivelled toward the pole


def test_few_pose_fk_matches_the_whole_clip_path(cmu_clips):
    """FK of up to MATRIX_FK_MAX_POSES poses (rotation matrices) = the elementwise path of a clip."""
    from motionsplice.core.kinematics import MATRIX_FK_MAX_POSES, forward_kinematics

    for clip in cmu_clips.values():
        sk = clip.skeleton
        clip = clip.slice(0, 4 * MATRIX_FK_MAX_POSES)
        pos, rot = forward_kinematics(sk.parents, clip.root_pos, clip.local_rot, sk.offsets)
        for start, count in ((0, 1), (37, 3), (64, MATRIX_FK_MAX_POSES)):
            few = slice(start, start + count)
            got_pos, got_rot = forward_kinematics(sk.parents, clip.root_pos[few], clip.local_rot[few], sk.offsets)
            np.testing.assert_allclose(got_pos, pos[few], atol=1e-12)
            np.testing.assert_allclose(got_rot, rot[few], atol=1e-12)
            # per-frame local translations (F, J, 3) too
            offsets = np.broadcast_to(sk.offsets, (count, *sk.offsets.shape)) * 1.5
            _, scaled_rot = forward_kinematics(sk.parents, clip.root_pos[few], clip.local_rot[few], offsets)
            whole, _ = forward_kinematics(
                sk.parents, clip.root_pos, clip.local_rot, np.broadcast_to(sk.offsets * 1.5, (*pos.shape[:2], 3))
            )
            scaled_pos, _ = forward_kinematics(sk.parents, clip.root_pos[few], clip.local_rot[few], offsets, False)
            np.testing.assert_allclose(scaled_pos, whole[few], atol=1e-12)
            np.testing.assert_allclose(scaled_rot, rot[few], atol=1e-12)


def test_quaternion_product_small_and_large_forms_agree():
    rng = np.random.default_rng(3)
    a = quat.normalize(rng.normal(size=(900, 4)))  # above the matrix form's size: componentwise
    b = quat.normalize(rng.normal(size=(900, 4)))
    whole = quat.mul(a, b)
    x, y, z, w = a.T
    rows = [  # the Hamilton product written out, the reference for both forms
        w * b[:, 0] + x * b[:, 3] + y * b[:, 2] - z * b[:, 1],
        w * b[:, 1] - x * b[:, 2] + y * b[:, 3] + z * b[:, 0],
        w * b[:, 2] + x * b[:, 1] - y * b[:, 0] + z * b[:, 3],
        w * b[:, 3] - x * b[:, 0] - y * b[:, 1] - z * b[:, 2],
    ]
    np.testing.assert_allclose(whole, np.stack(rows, axis=-1), atol=1e-15)
    for part in (slice(0, 1), slice(5, 260)):
        np.testing.assert_allclose(quat.mul(a[part], b[part]), whole[part], atol=1e-15)
    np.testing.assert_allclose(quat.mul(a[3], b[:7]), quat.mul(np.broadcast_to(a[3], (7, 4)), b[:7]), atol=1e-15)


def test_rotation_vectors_match_scipy_at_every_angle():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    q = quat.normalize(rng.normal(size=(2000, 4)))
    q[:5] = quat.normalize(np.concatenate([rng.normal(size=(5, 3)) * 1e-9, np.ones((5, 1))], axis=1))  # tiny
    q[5], q[6], q[7] = [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, -1.0], [1.0, 0.0, 0.0, 0.0]  # 0, 0, half a turn
    np.testing.assert_allclose(quat.to_rotvec(q), Rotation.from_quat(q).as_rotvec(), atol=1e-14)
    v = rng.normal(size=(2000, 3)) * 2.0
    v[:5] *= 1e-10
    v[5] = 0.0
    np.testing.assert_allclose(quat.from_rotvec(v), Rotation.from_quat(Rotation.from_rotvec(v).as_quat()).as_quat())
    np.testing.assert_allclose(quat.from_rotvec(quat.to_rotvec(q[:3, None])), quat.canonical(q[:3, None]), atol=1e-14)


def test_weighted_average_is_markleys_mean_on_real_example_stacks(cmu_clips):
    """The mean is the eigen-decomposition one to NLERP_TOLERANCE_DEG on real capture, where a
    normalised sum alone is degrees off: the certificate sends those elements to the iteration."""
    rng = np.random.default_rng(5)
    clips = list(cmu_clips.values())
    worst = 0.0
    for clip in clips:
        # four random 20-frame windows of one take: examples as far apart as a hull's corners, or
        # further, and as many means as a track's (the certified sum's path)
        starts = rng.choice(clip.num_frames - 20, size=4, replace=False)
        q = clip.local_rot[starts[:, None] + np.arange(20)]
        for _ in range(5):
            w = rng.dirichlet(np.ones(4))
            exact = quat.weighted_average_eigh(q, w)
            worst = max(worst, float(np.degrees(quat.angle_between(quat.weighted_average(q, w), exact)).max()))
    assert worst < quat.NLERP_TOLERANCE_DEG * 1.001, f"{worst:.2e} degrees from the eigh mean"
    flat = quat.normalize(np.tensordot(w, quat.align_hemisphere(q, q[int(np.argmax(w))]), 1))
    assert float(np.degrees(quat.angle_between(flat, exact)).max()) > 1000 * max(worst, 1e-7)
    single = quat.weighted_average(q[:1], np.ones(1))
    np.testing.assert_allclose(single, quat.canonical(q[0]), atol=1e-12)


def test_weighted_average_of_nearby_examples_is_their_normalised_sum():
    """Examples within a few degrees (most of a blend's joints): the normalised sum itself, within
    the tolerance of Markley's mean; spread them further and the iteration takes over."""
    rng = np.random.default_rng(8)
    centre = quat.from_rotvec(rng.normal(size=(50, 3)))
    w = rng.dirichlet(np.ones(4))
    for spread_deg, certified in ((1.0, True), (30.0, False)):
        offsets = np.radians(spread_deg) * rng.normal(size=(4, len(centre), 3)) / np.sqrt(3)
        q = quat.mul(quat.from_rotvec(offsets), centre)
        flat = quat.canonical(quat.normalize(np.tensordot(w, quat.align_hemisphere(q, q[int(np.argmax(w))]), 1)))
        mean = quat.weighted_average(q, w)
        exact = quat.weighted_average_eigh(q, w)
        assert float(np.degrees(quat.angle_between(mean, exact)).max()) < quat.NLERP_TOLERANCE_DEG
        if certified:  # the sum itself (up to rounding: the compiled kernel adds in its own order)
            np.testing.assert_allclose(mean, flat, atol=1e-14)
        else:  # the iteration's: the sum would be off by more than the tolerance there
            assert float(np.degrees(quat.angle_between(mean, flat)).max()) > quat.NLERP_TOLERANCE_DEG


def test_weighted_average_falls_back_where_the_iteration_has_not_converged():
    """Nearly opposite examples with nearly equal weights (a close second eigenvalue): the power
    iteration alone is a degree off; the mean is then eigh's. Negative weights go to eigh too."""
    a = quat.from_rotvec(np.array([0.0, 0.0, 0.0]))
    b = quat.from_rotvec(np.array([0.3, np.radians(179.5), 0.1]))
    q = np.stack([np.broadcast_to(a, (3, 4)), np.broadcast_to(b, (3, 4))])  # three joints alike
    w = np.array([0.52, 0.48])
    np.testing.assert_allclose(quat.weighted_average(q, w), quat.weighted_average_eigh(q, w), atol=1e-12)
    w = np.array([1.2, -0.2])
    np.testing.assert_allclose(quat.weighted_average(q, w), quat.weighted_average_eigh(q, w), atol=1e-12)
