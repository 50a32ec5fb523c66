"""Write received frames to a BVH file (no dependency on the service package).

Every joint gets ``Zrotation Yrotation Xrotation`` channels (R = Rz Ry Rx, degrees); the root
also gets ``Xposition Yposition Zposition`` first. Lengths are written in centimetres by
default (``units="cm"``, the usual BVH convention; ``units="m"`` keeps metres). Axes stay the
service's: Y up, the character facing +Z. Leaf joints get a zero-length End Site.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from . import _quat
from .errors import InvalidInputError
from .frames import Frame
from .models import Skeleton

UNIT_SCALE = {"cm": 100.0, "m": 1.0}


def _children(parents: list[int]) -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {j: [] for j in range(len(parents))}
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def write_bvh(
    path: str | os.PathLike,
    skeleton: Skeleton,
    frames: Iterable[Frame],
    fps: float,
    units: str = "cm",
    precision: int = 5,
) -> Path:
    """Write ``frames`` (in order) of ``skeleton`` at ``fps`` to ``path``; returns the path."""
    if units not in UNIT_SCALE:
        raise InvalidInputError(f"units must be 'cm' or 'm', got {units!r}")
    frames = list(frames)
    if not frames:
        raise InvalidInputError("no frames to write")
    parents = skeleton.parents
    roots = [j for j, p in enumerate(parents) if p < 0]
    if len(roots) != 1:
        raise InvalidInputError(f"skeleton must have exactly one root, has {len(roots)}")
    J = len(parents)
    if any(len(f.local_rot) != J for f in frames):
        raise InvalidInputError(f"every frame must have {J} joint rotations")
    scale = UNIT_SCALE[units]
    fmt = f"{{:.{precision}f}}"
    kids = _children(parents)
    order: list[int] = []  # joints in the order they are written: the channel order too
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        order.append(j)
        joint = skeleton.joints[j]
        lines.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {joint.name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET " + " ".join(fmt.format(v * scale) for v in joint.offset))
        if parents[j] < 0:
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{ind}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        for c in kids[j]:
            emit(c, depth + 1)
        if not kids[j]:
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET 0 0 0", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    emit(roots[0], 0)
    root_pos = np.stack([np.asarray(f.root_pos, dtype=float) for f in frames]) * scale
    local_rot = np.stack([np.asarray(f.local_rot, dtype=float) for f in frames])
    euler = _quat.to_euler("ZYX", local_rot[:, order])  # (F, J, 3) z, y, x
    table = np.concatenate([root_pos, euler.reshape(len(frames), -1)], axis=1)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {1.0 / float(fps):.8f}"]
    lines.extend(" ".join(fmt.format(v) for v in row) for row in table)
    out = Path(path)
    out.write_text("\n".join(lines) + "\n")
    return out
