"""Spliced clips as what goes on the wire: per-frame JSON or binary, whole-splice JSON, BVH bytes.

Binary frames: uint32 seq | float32 t | float32[3] root | float32[4J] rot | float32[3J] pos
(optional), little-endian (docs/protocol.md); a message of several frames is their records back to back.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from motionsplice.core.clip import Clip

# Decimals kept in JSON frames: 1e-6 m / 1e-6 of a unit quaternion, far below float32 noise.
JSON_DECIMALS = 6
JSON_BLOCK_FRAMES = 256


class FrameData:
    """A spliced clip's frames encoded once for the wire (binary or JSON): sending a frame is
    taking its slice, with no per-frame encoding on the event loop.

    Frames before `first` are not encoded (a stream re-spliced at a frame sends the earlier ones
    from the frames it had: `before`).
    """

    before: FrameData | None = None

    def __init__(self, clip: Clip, positions: bool, binary: bool = False, first: int = 0):
        self.fps = float(clip.fps)
        self.count = int(clip.num_frames)
        self.num_joints = int(clip.skeleton.num_joints)
        self.skeleton = clip.skeleton
        self.positions = positions
        self.first = first = min(max(0, int(first)), self.count)
        root = np.asarray(clip.root_pos[first:], dtype=float)
        rot = np.asarray(clip.local_rot[first:], dtype=float)
        # FK of the frames sent only (positions are the rig's joints in world space)
        pos = np.asarray(clip.slice(first).global_positions(), dtype=float) if positions else None
        seqs = np.arange(first, self.count)
        if binary:
            self._binary = _binary_frames(seqs, seqs / self.fps, root, rot, pos)
            self._json: list[str] | None = None
        else:
            self._binary = None
            self._json = _json_frames(seqs, seqs / self.fps, root, rot, pos, "frame")
        self.frame_bytes = self.binary_layout()["frame_bytes"]

    def encoded(self, seq: int, count: int = 1, listed: bool = False) -> str | bytes:
        """Frames seq .. seq + count - 1 as one message. Binary: their records back to back (one
        slice). JSON: a frame's own message, or (several, or `listed`: a stream that asked for
        several a message) {"type": "frames", "frames": [those messages]}. A run lies on one
        side of `first` (all from `before`, or none)."""
        if seq < self.first:
            if self.before is None or seq + count > self.first:
                raise IndexError(f"frames {seq}..{seq + count - 1} do not all precede the first encoded, {self.first}")
            return self.before.encoded(seq, count, listed)
        i = seq - self.first
        if self._json is not None:
            if count == 1 and not listed:
                return self._json[i]
            return '{"type":"frames","frames":[' + ",".join(self._json[i : i + count]) + "]}"
        return self._binary[i * self.frame_bytes : (i + count) * self.frame_bytes]

    def run_stop(self, seq: int, limit: int) -> int:
        """Where the frames from `seq` (up to `limit`) that `encoded` can send as one run end."""
        if seq < self.first and self.before is not None:
            return self.before.run_stop(seq, min(limit, self.first))
        return min(limit, self.count)

    def binary_layout(self) -> dict:
        floats = 3 + 4 * self.num_joints + (3 * self.num_joints if self.positions else 0)
        fields = [
            {"name": "seq", "type": "uint32", "count": 1, "offset": 0},
            {"name": "t", "type": "float32", "count": 1, "offset": 4},
            {"name": "root", "type": "float32", "count": 3, "offset": 8},
            {"name": "rot", "type": "float32", "count": 4 * self.num_joints, "offset": 20},
        ]
        if self.positions:
            fields.append(
                {"name": "pos", "type": "float32", "count": 3 * self.num_joints, "offset": 20 + 16 * self.num_joints}
            )
        return {"byte_order": "little", "frame_bytes": 8 + 4 * floats, "fields": fields}


def _binary_frames(seqs: np.ndarray, times_s: np.ndarray, root, rot, pos) -> bytes:
    """All frames as one little-endian buffer, frame after frame (the layout above)."""
    parts = [root, rot.reshape(len(seqs), -1)] + ([pos.reshape(len(seqs), -1)] if pos is not None else [])
    values = np.concatenate(parts, axis=1)
    record = np.dtype([("seq", "<u4"), ("t", "<f4"), ("values", "<f4", (values.shape[1],))])
    frames = np.empty(len(seqs), dtype=record)
    frames["seq"], frames["t"], frames["values"] = seqs, times_s, values
    return frames.tobytes()


def _json_frames(seqs: np.ndarray, times_s: np.ndarray, root, rot, pos, kind: str | None) -> list[str]:
    """Each frame's JSON text (rounded to JSON_DECIMALS); with a `type` field when kind is given."""
    head = {"type": kind} if kind else {}
    texts: list[str] = []
    # One rounding and list conversion per block of frames (not per frame, nor all at once:
    # the lists of floats are many times the size of their text).
    for start in range(0, len(seqs), JSON_BLOCK_FRAMES):
        block = slice(start, start + JSON_BLOCK_FRAMES)
        columns = {"root": root[block], "rot": rot[block]} | ({"pos": pos[block]} if pos is not None else {})
        columns = {name: np.round(values, JSON_DECIMALS).tolist() for name, values in columns.items()}
        for i, seq in enumerate(seqs[block].tolist()):
            frame = {**head, "seq": seq, "t": round(float(times_s[start + i]), JSON_DECIMALS)}
            frame.update((name, values[i]) for name, values in columns.items())
            texts.append(json.dumps(frame, separators=(",", ":")))
    return texts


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


def splice_json_with_frames(body: dict, clip: Clip, frames_per_chunk: int = 256) -> list[bytes]:
    """A REST splice body with every frame (always with positions) as JSON, in chunks to send
    one after another (their concatenation is the body)."""
    seqs = np.arange(clip.num_frames)
    frames = _json_frames(seqs, seqs / float(clip.fps), clip.root_pos, clip.local_rot, clip.global_positions(), None)
    head = dumps(body)[:-1] + ',"frames":['
    chunks = [head.encode()]
    for start in range(0, len(frames), frames_per_chunk):
        comma = "," if start else ""
        chunks.append((comma + ",".join(frames[start : start + frames_per_chunk])).encode())
    chunks.append(b"]}")
    return chunks


def bvh_bytes(clip: Clip) -> bytes:
    from motionsplice.core.bvh import save_bvh

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "splice.bvh"
        save_bvh(clip, path)
        return path.read_bytes()
