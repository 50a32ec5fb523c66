"""Frames as they arrive on the wire, and their decoding (JSON and packed binary).

Binary layout (little-endian, one record per frame; a message holds one record, or several back
to back when the stream was started with ``frames_per_message`` > 1):
``uint32 seq | float32 t | float32[3] root | float32[4*J] rot | float32[3*J] pos (if positions)``.
With numpy installed the arrays are numpy float arrays; without it, tuples of tuples.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .errors import StreamProtocolError

try:  # numpy is optional: it only changes the array type of the output
    import numpy as np
except ImportError:  # pragma: no cover - exercised by monkeypatching _np in tests
    np = None

_np = np
_HEAD = struct.Struct("<If")  # seq, t


@dataclass
class Frame:
    """One pose of the stream: root position (3,), local rotations (J,4) x,y,z,w, metres."""

    seq: int
    t: float  # seconds since the start of the splice
    root_pos: Any  # (3,)
    local_rot: Any  # (J, 4)
    positions: Any = None  # (J, 3) world joint positions, when the stream was asked for them
    # t of the first frame of the message this frame came in (a realtime server sends a message
    # when that frame is due); None: the frame's own t (one frame a message)
    message_t: float | None = None

    @property
    def joint_count(self) -> int:
        return len(self.local_rot)


def binary_frame_size(joint_count: int, positions: bool) -> int:
    """Bytes of one binary frame: 8 + 12 + 16 J (+ 12 J)."""
    return 8 + 12 + 16 * joint_count + (12 * joint_count if positions else 0)


def _rows(flat: tuple[float, ...], width: int) -> tuple[tuple[float, ...], ...]:
    return tuple(flat[i : i + width] for i in range(0, len(flat), width))


def decode_binary_frame(data: bytes, joint_count: int, positions: bool) -> Frame:
    """Decode one binary frame message; the header tells joint_count and positions."""
    expected = binary_frame_size(joint_count, positions)
    if len(data) != expected:
        raise StreamProtocolError(
            f"binary frame has {len(data)} bytes, expected {expected} for {joint_count} joints"
            f"{' with positions' if positions else ''}",
            code="protocol",
        )
    seq, t = _HEAD.unpack_from(data, 0)
    n_floats = (expected - 8) // 4
    if _np is not None:
        values = _np.frombuffer(data, dtype="<f4", count=n_floats, offset=8).astype(_np.float64)
        root = values[0:3]
        rot = values[3 : 3 + 4 * joint_count].reshape(joint_count, 4)
        pos = values[3 + 4 * joint_count :].reshape(joint_count, 3) if positions else None
    else:
        values = struct.unpack_from(f"<{n_floats}f", data, 8)
        root = tuple(values[0:3])
        rot = _rows(values[3 : 3 + 4 * joint_count], 4)
        pos = _rows(values[3 + 4 * joint_count :], 3) if positions else None
    return Frame(int(seq), float(t), root, rot, pos)


def decode_binary_frames(data: bytes, joint_count: int, positions: bool) -> list[Frame]:
    """Decode a binary frame message of one or more records back to back."""
    size = binary_frame_size(joint_count, positions)
    if not data or len(data) % size:
        raise StreamProtocolError(
            f"binary frame message has {len(data)} bytes, not a multiple of {size} for {joint_count} joints"
            f"{' with positions' if positions else ''}",
            code="protocol",
        )
    frames = [decode_binary_frame(data[i : i + size], joint_count, positions) for i in range(0, len(data), size)]
    return stamp_message_t(frames)


def stamp_message_t(frames: list[Frame]) -> list[Frame]:
    """The frames of one message, each told its message's time (its first frame's t) if several."""
    if len(frames) > 1:
        for frame in frames:
            frame.message_t = frames[0].t
    return frames


def encode_binary_frame(frame: Frame) -> bytes:
    """The inverse of decode_binary_frame (used by tests and by tools that relay frames)."""
    flat: list[float] = [*map(float, frame.root_pos)]
    for q in frame.local_rot:
        flat.extend(map(float, q))
    if frame.positions is not None:
        for p in frame.positions:
            flat.extend(map(float, p))
    return _HEAD.pack(int(frame.seq), float(frame.t)) + struct.pack(f"<{len(flat)}f", *flat)


def frame_from_json(msg: Mapping[str, Any]) -> Frame:
    """Decode a JSON frame ``{"seq", "t", "root", "rot", "pos"?}`` (``type`` optional)."""
    try:
        seq, t, root, rot, pos = int(msg["seq"]), float(msg["t"]), msg["root"], msg["rot"], msg.get("pos")
        if _np is not None:
            root = _np.asarray(root, dtype=_np.float64).reshape(3)
            rot = _np.asarray(rot, dtype=_np.float64).reshape(-1, 4)
            pos = None if pos is None else _np.asarray(pos, dtype=_np.float64).reshape(-1, 3)
        else:
            root = tuple(float(v) for v in root)
            rot = tuple(tuple(float(v) for v in q) for q in rot)
            pos = None if pos is None else tuple(tuple(float(v) for v in p) for p in pos)
            if len(root) != 3 or any(len(q) != 4 for q in rot) or (pos and any(len(p) != 3 for p in pos)):
                raise ValueError("wrong vector length")
    except (KeyError, TypeError, ValueError) as e:
        raise StreamProtocolError(f"malformed JSON frame from server: {e!r}", code="protocol") from None
    return Frame(seq, t, root, rot, pos)
