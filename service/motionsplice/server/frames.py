"""Spliced clips as what goes on the wire: per-frame JSON or binary, whole-splice JSON, BVH bytes.

Binary frames: uint32 seq | float32 t | float32[3] root | float32[4J] rot | float32[3J] pos
(optional), little-endian (docs/protocol.md).
"""

from __future__ import annotations

import json
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from motionsplice.core.clip import Clip

# Decimals kept in JSON frames: 1e-6 m / 1e-6 of a unit quaternion, far below float32 noise.
JSON_DECIMALS = 6


class FrameData:
    """A spliced clip as per-frame arrays ready to send (float32 for binary, rounded for JSON)."""

    def __init__(self, clip: Clip, positions: bool):
        self.fps = float(clip.fps)
        self.count = int(clip.num_frames)
        self.num_joints = int(clip.skeleton.num_joints)
        self.skeleton = clip.skeleton
        self.root = np.asarray(clip.root_pos, dtype=float)
        self.rot = np.asarray(clip.local_rot, dtype=float)
        self.pos = np.asarray(clip.global_positions(), dtype=float) if positions else None
        parts = [self.root, self.rot.reshape(self.count, -1)]
        if self.pos is not None:
            parts.append(self.pos.reshape(self.count, -1))
        self._packed = np.ascontiguousarray(np.concatenate(parts, axis=1), dtype="<f4")

    def time_s(self, seq: int) -> float:
        return seq / self.fps

    def binary(self, seq: int) -> bytes:
        return struct.pack("<If", seq, self.time_s(seq)) + self._packed[seq].tobytes()

    def frame_dict(self, seq: int) -> dict:
        frame = {
            "seq": seq,
            "t": round(self.time_s(seq), JSON_DECIMALS),
            "root": np.round(self.root[seq], JSON_DECIMALS).tolist(),
            "rot": np.round(self.rot[seq], JSON_DECIMALS).tolist(),
        }
        if self.pos is not None:
            frame["pos"] = np.round(self.pos[seq], JSON_DECIMALS).tolist()
        return frame

    def json_text(self, seq: int) -> str:
        return json.dumps({"type": "frame", **self.frame_dict(seq)}, separators=(",", ":"))

    def binary_layout(self) -> dict:
        floats = 3 + 4 * self.num_joints + (3 * self.num_joints if self.pos is not None else 0)
        fields = [
            {"name": "seq", "type": "uint32", "count": 1, "offset": 0},
            {"name": "t", "type": "float32", "count": 1, "offset": 4},
            {"name": "root", "type": "float32", "count": 3, "offset": 8},
            {"name": "rot", "type": "float32", "count": 4 * self.num_joints, "offset": 20},
        ]
        if self.pos is not None:
            fields.append(
                {"name": "pos", "type": "float32", "count": 3 * self.num_joints, "offset": 20 + 16 * self.num_joints}
            )
        return {"byte_order": "little", "frame_bytes": 8 + 4 * floats, "fields": fields}


def jsonable(value: Any) -> Any:
    """Plain JSON types only (numpy scalars/arrays converted; NaN/inf become null)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if np.isfinite(v) else None
    return value


def dumps(payload: dict) -> str:
    """Compact JSON text of a message (numpy values converted)."""
    return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False)


def splice_json_with_frames(body: dict, clip: Clip) -> bytes:
    """A REST splice body with every frame (always with positions) as JSON bytes."""
    frames = FrameData(clip, positions=True)
    payload = {**body, "frames": [frames.frame_dict(i) for i in range(frames.count)]}
    return dumps(payload).encode()


def bvh_bytes(clip: Clip) -> bytes:
    from motionsplice.core.bvh import save_bvh

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "splice.bvh"
        save_bvh(clip, path)
        return path.read_bytes()
