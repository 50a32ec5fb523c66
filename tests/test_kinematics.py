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
