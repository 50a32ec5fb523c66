"""The skeleton: joint names, parent indices and rest offsets, in metres, Y up."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from motionsplice.errors import MotionDataError

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
JOINT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in topological order (every parent index is below its child's).

    names:     (J,) joint names
    parents:   (J,) parent index, -1 for the root (joint 0)
    offsets:   (J, 3) rest translation of each joint from its parent, metres
    end_sites: joint index -> (3,) offset of a leaf's end site, metres
    channels:  per joint, the BVH channel names in file order (kept for writing back)
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    end_sites: Mapping[int, np.ndarray] = field(default_factory=dict)
    channels: tuple[tuple[str, ...], ...] = ()

    def __post_init__(self) -> None:
        names = tuple(self.names)
        parents = np.asarray(self.parents, dtype=np.int64)
        offsets = np.asarray(self.offsets, dtype=float).reshape(len(names), 3)
        if parents.shape != (len(names),):
            raise MotionDataError("parents must have one entry per joint")
        if len(names) and parents[0] != -1:
            raise MotionDataError("joint 0 must be the root (parent -1)")
        if np.any(parents[1:] >= np.arange(1, len(names))) or np.any(parents[1:] < 0):
            raise MotionDataError("joints must be in topological order with a single root")
        if len(set(names)) != len(names):
            raise MotionDataError("joint names must be unique")
        channels = tuple(tuple(c) for c in self.channels) or tuple(
            ROOT_CHANNELS if p < 0 else JOINT_CHANNELS for p in parents
        )
        if len(channels) != len(names):
            raise MotionDataError("channels must have one entry per joint")
        ends = {int(k): np.asarray(v, dtype=float).reshape(3) for k, v in self.end_sites.items()}
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "channels", channels)
        object.__setattr__(self, "end_sites", ends)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self._index[name]  # type: ignore[attr-defined]
        except KeyError:
            raise KeyError(f"no joint named {name!r}") from None

    def children(self, joint: int) -> list[int]:
        return [int(j) for j in np.nonzero(self.parents == joint)[0]]

    def descendants(self, joint: int) -> list[int]:
        """The joint and everything below it, in topological order."""
        inside = np.zeros(self.num_joints, dtype=bool)
        inside[joint] = True
        for j in range(joint + 1, self.num_joints):
            inside[j] = inside[self.parents[j]]
        return [int(j) for j in np.nonzero(inside)[0]]

    def chain(self, joint: int) -> list[int]:
        """Joints from the root down to (and including) joint."""
        path = []
        while joint >= 0:
            path.append(int(joint))
            joint = int(self.parents[joint])
        return path[::-1]

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions of the rest pose (all rotations identity), root at the origin."""
        pos = np.zeros((self.num_joints, 3))
        for j in range(1, self.num_joints):
            pos[j] = pos[self.parents[j]] + self.offsets[j]
        return pos

    def rest_end_positions(self) -> dict[int, np.ndarray]:
        rest = self.rest_positions()
        return {j: rest[j] + off for j, off in self.end_sites.items()}

    def height(self) -> float:
        """Standing height of the rest pose: highest point minus lowest, end sites included."""
        points = [self.rest_positions()]
        ends = self.rest_end_positions()
        if ends:
            points.append(np.array(list(ends.values())))
        y = np.concatenate(points)[:, 1]
        return float(y.max() - y.min())

    def scaled(self, factor: float) -> Skeleton:
        """The same rig uniformly scaled (another character height)."""
        return Skeleton(
            self.names,
            self.parents,
            self.offsets * factor,
            {j: v * factor for j, v in self.end_sites.items()},
            self.channels,
        )

    def renamed(self, mapping: Mapping[str, str]) -> Skeleton:
        """Joints renamed by mapping (names not in it are kept)."""
        return Skeleton(
            tuple(mapping.get(n, n) for n in self.names),
            self.parents,
            self.offsets,
            self.end_sites,
            self.channels,
        )

    def same_topology(self, other: Skeleton) -> bool:
        return self.names == other.names and np.array_equal(self.parents, other.parents)
