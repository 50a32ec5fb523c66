"""A clip is arrays: root positions (F, 3), local joint rotations (F, J, 4), and a frame rate."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import quat
from .skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class Clip:
    """Motion of one skeleton.

    root_pos:    (F, 3) world position of the root joint, metres, Y up
    local_rot:   (F, J, 4) unit quaternions (x, y, z, w), each joint relative to its parent;
                 the root's is its world orientation
    fps:         frames per second
    local_translation: optional (F, J, 3) per-frame translations for non-root joints that
                 carry BVH position channels; None means the skeleton's rest offsets
    """

    skeleton: Skeleton
    root_pos: np.ndarray
    local_rot: np.ndarray
    fps: float
    local_translation: np.ndarray | None = None

    def __post_init__(self) -> None:
        root_pos = np.asarray(self.root_pos, dtype=float)
        local_rot = np.asarray(self.local_rot, dtype=float)
        frames = root_pos.shape[0]
        if root_pos.shape != (frames, 3):
            raise ValueError(f"root_pos must be (F, 3), got {root_pos.shape}")
        if local_rot.shape != (frames, self.skeleton.num_joints, 4):
            raise ValueError(
                f"local_rot must be (F={frames}, J={self.skeleton.num_joints}, 4), "
                f"got {local_rot.shape}"
            )
        if not self.fps > 0:
            raise ValueError("fps must be positive")
        object.__setattr__(self, "root_pos", root_pos)
        object.__setattr__(self, "local_rot", local_rot)
        object.__setattr__(self, "fps", float(self.fps))
        if self.local_translation is not None:
            lt = np.asarray(self.local_translation, dtype=float)
            if lt.shape != (frames, self.skeleton.num_joints, 3):
                raise ValueError("local_translation must be (F, J, 3)")
            object.__setattr__(self, "local_translation", lt)

    # -- basic facts ---------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return max(self.num_frames - 1, 0) / self.fps

    @property
    def times_s(self) -> np.ndarray:
        return np.arange(self.num_frames) / self.fps

    def with_(self, **changes) -> Clip:
        return replace(self, **changes)

    # -- forward kinematics: a loop over joints, vectorised over frames --------------------
    def _offsets(self) -> np.ndarray:
        if self.local_translation is None:
            return np.broadcast_to(self.skeleton.offsets, (self.num_frames, *self.skeleton.offsets.shape))
        return self.local_translation

    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """World (positions (F, J, 3), rotations (F, J, 4)) of every joint."""
        sk = self.skeleton
        frames, joints = self.num_frames, sk.num_joints
        pos = np.empty((frames, joints, 3))
        rot = np.empty((frames, joints, 4))
        offsets = self._offsets()
        rot[:, 0] = self.local_rot[:, 0]
        pos[:, 0] = self.root_pos
        for j in range(1, joints):
            p = sk.parents[j]
            rot[:, j] = quat.mul(rot[:, p], self.local_rot[:, j])
            pos[:, j] = pos[:, p] + quat.rotate(rot[:, p], offsets[:, j])
        return pos, rot

    def global_positions(self) -> np.ndarray:
        """(F, J, 3) world joint positions, joints in skeleton.names order."""
        return self.global_transforms()[0]

    def global_rotations(self) -> np.ndarray:
        """(F, J, 4) world joint orientations."""
        return self.global_transforms()[1]

    def end_site_positions(self) -> dict[int, np.ndarray]:
        """World positions (F, 3) of each end site, keyed by its joint index."""
        pos, rot = self.global_transforms()
        return {j: pos[:, j] + quat.rotate(rot[:, j], off) for j, off in self.skeleton.end_sites.items()}

    # -- time -----------------------------------------------------------------------------
    def slice(self, start: int, stop: int | None = None) -> Clip:
        """Frames [start, stop), like a Python slice."""
        s = slice(start, stop)
        lt = None if self.local_translation is None else self.local_translation[s]
        return replace(self, root_pos=self.root_pos[s], local_rot=self.local_rot[s], local_translation=lt)

    def sample(self, times_s: np.ndarray) -> Clip:
        """The clip at arbitrary times (clamped to its range): slerp per joint, lerp for the root.

        The result's fps is kept; callers that resample set it (see `resample`).
        """
        t = np.clip(np.asarray(times_s, dtype=float) * self.fps, 0.0, self.num_frames - 1)
        i0 = np.minimum(np.floor(t).astype(np.int64), self.num_frames - 1)
        i1 = np.minimum(i0 + 1, self.num_frames - 1)
        a = (t - i0)[:, None]
        root = self.root_pos[i0] * (1 - a) + self.root_pos[i1] * a
        rot = quat.slerp(self.local_rot[i0], self.local_rot[i1], a)
        lt = None
        if self.local_translation is not None:
            lt = self.local_translation[i0] * (1 - a[..., None]) + self.local_translation[i1] * a[..., None]
        return replace(self, root_pos=root, local_rot=rot, local_translation=lt)

    def resample(self, fps: float) -> Clip:
        """The same motion at another frame rate, covering the same duration."""
        if abs(fps - self.fps) < 1e-9:
            return self
        count = int(np.floor(self.duration_s * fps + 1e-6)) + 1
        return replace(self.sample(np.arange(count) / fps), fps=float(fps))
