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
