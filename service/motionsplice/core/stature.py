"""A rig's standing height, from a pose it stands in: its rest pose if upright, else its motion.

Exporters' rest poses need not stand (Unity exports with every bone along a local axis, a
rig may lie on its back), so the rest pose's vertical extent is a height only when the rest
pose is upright: legs and spine near vertical, head above hips above feet. Otherwise the
height is measured in the motion: per frame, the top of the head (end sites included) above
the lowest point of the legs, whose 95th percentile over the clip is a standing frame's.
"""

from __future__ import annotations

import numpy as np

from motionsplice.core.body_partition import BodyPartition
from motionsplice.core.clip import Clip
from motionsplice.core.skeleton import Skeleton

# A chain is upright when its vertical extent is at least this share of its straight length.
UPRIGHT_SHARE = 0.8
# The share of frames that stand lower than the height measured (robust to a glitch frame).
STANDING_PERCENTILE = 95.0


def _chain_length(skeleton: Skeleton, top: int, bottom: int) -> float:
    """Sum of bone lengths from bottom up to top (top an ancestor of bottom)."""
    chain = skeleton.chain(bottom)
    below = chain[chain.index(top) + 1 :]
    return float(sum(np.linalg.norm(skeleton.offsets[j]) for j in below))


def rest_pose_stands(skeleton: Skeleton, partition: BodyPartition) -> bool:
    """Whether the rest pose stands upright: each leg and the spine to the head near vertical, up."""
    rest = skeleton.rest_positions()
    pelvis, head = partition.pelvis, partition.head
    if head < 0:
        return False
    checks = [(pelvis, head, +1.0)]
    for side in ("left", "right"):
        checks.append((pelvis, partition.foot(side), -1.0))
    for top, bottom, sign in checks:
        length = _chain_length(skeleton, top, bottom)
        rise = sign * (rest[bottom, 1] - rest[top, 1])
        if length <= 0 or rise < UPRIGHT_SHARE * length:
            return False
    return True


def standing_heights(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F,) top of the head (its joints and end sites) above the lowest point of the legs, per frame."""
    sk = clip.skeleton
    pos = clip.global_positions()
    ends = clip.end_site_positions() if sk.end_sites else {}
    head = sk.descendants(partition.head)
    tops = [pos[:, j, 1] for j in head] + [ends[j][:, 1] for j in head if j in ends]
    legs = [j for j in partition.lower if j != partition.pelvis]
    lows = [pos[:, j, 1] for j in legs] + [ends[j][:, 1] for j in legs if j in ends]
    return np.max(np.stack(tops), axis=0) - np.min(np.stack(lows), axis=0)


def measured_standing_height(clip: Clip, partition: BodyPartition) -> float:
    """The standing height in the motion: the 95th percentile of `standing_heights`."""
    return float(np.percentile(standing_heights(clip, partition), STANDING_PERCENTILE))


def rig_height(clip: Clip, partition: BodyPartition) -> tuple[float, str]:
    """(standing height, how it was found): the rest pose's when it stands upright (its
    `Skeleton.height`), else measured in the clip's motion."""
    if rest_pose_stands(clip.skeleton, partition):
        return clip.skeleton.height(), "rest pose (upright)"
    return measured_standing_height(clip, partition), "measured in the motion (rest pose not upright)"
