"""Websocket client helpers for the service tests (decoding per docs/protocol.md)."""

from __future__ import annotations

import contextlib
import json
import struct
import time
from dataclasses import dataclass, field

import numpy as np
import websockets


def decode_binary_message(message: bytes, header: dict) -> list[dict]:
    """A binary frame message (one record, or several back to back) as JSON-layout frames."""
    size = header["layout"]["frame_bytes"]
    assert len(message) % size == 0 and len(message) // size <= header.get("frames_per_message", 1)
    return [decode_binary(message[i : i + size], header) for i in range(0, len(message), size)]


def decode_binary(message: bytes, header: dict) -> dict:
    """A binary frame as the JSON layout, using only the header's layout and joint count."""
    joints = len(header["skeleton"]["joints"])
    assert len(message) == header["layout"]["frame_bytes"]
    seq, t = struct.unpack_from("<If", message)
    body = np.frombuffer(message, "<f4", offset=8).astype(float)
    frame = {"seq": seq, "t": t, "root": body[:3], "rot": body[3 : 3 + 4 * joints].reshape(joints, 4)}
    if header["positions"]:
        frame["pos"] = body[3 + 4 * joints :].reshape(joints, 3)
    return frame


def as_arrays(frame: dict) -> dict:
    return {k: (np.asarray(v, float) if k in ("root", "rot", "pos") else v) for k, v in frame.items()}


@dataclass
class StreamRecord:
    header: dict | None = None
    frames: list[dict] = field(default_factory=list)
    arrivals: list[float] = field(default_factory=list)  # monotonic seconds per frame
    controls: list[dict] = field(default_factory=list)  # ack / error / end in order
    close_code: int | None = None
    close_reason: str = ""
    binary_sizes: set = field(default_factory=set)
    frames_per_message: list[int] = field(default_factory=list)  # frames in each frame message
    json_frame_types: set = field(default_factory=set)  # "frame" / "frames": the JSON frame messages' types
    header_arrival: float | None = None  # monotonic seconds

    @property
    def end(self) -> dict | None:
        ends = [c for c in self.controls if c["type"] == "end"]
        return ends[-1] if ends else None

    @property
    def errors(self) -> list[dict]:
        return [c for c in self.controls if c["type"] == "error"]

    @property
    def acks(self) -> list[dict]:
        return [c for c in self.controls if c["type"] == "ack"]

    def seqs(self) -> list[int]:
        return [f["seq"] for f in self.frames]


def start_message(request: dict, **options) -> dict:
    return {"type": "start", "request": request, **options}


async def run_stream(url: str, first, on_frame=None, raw_first: bool = False, **connect) -> StreamRecord:
    """Connect, send the first message, record everything until the server closes.

    on_frame(ws, record) runs after each frame (to send updates/stop mid-stream).
    raw_first: send `first` as is (str or bytes) instead of JSON-encoding it.
    """
    record = StreamRecord()
    async with websockets.connect(url, max_size=2**24, **connect) as ws:
        # The server may refuse at once (auth, full, rate) and close before our first message
        # leaves; what it sent before closing is still read below.
        with contextlib.suppress(websockets.ConnectionClosed):
            await ws.send(first if raw_first else json.dumps(first))
        try:
            async for message in ws:
                now = time.monotonic()
                if isinstance(message, bytes):
                    record.binary_sizes.add(len(message))
                    frames = decode_binary_message(message, record.header)
                else:
                    data = json.loads(message)
                    if data["type"] == "header":
                        record.header, record.header_arrival = data, now
                    elif data["type"] == "frame":
                        frames = [as_arrays(data)]
                        record.json_frame_types.add("frame")
                    elif data["type"] == "frames":
                        frames = [as_arrays(f) for f in data["frames"]]
                        record.json_frame_types.add("frames")
                    else:
                        record.controls.append(data)
                        continue
                    if data["type"] == "header":
                        continue
                record.frames_per_message.append(len(frames))
                for frame in frames:
                    record.frames.append(frame)
                    record.arrivals.append(now)
                    if on_frame is not None:
                        await on_frame(ws, record)
        except websockets.ConnectionClosed:
            pass
        record.close_code = ws.close_code
        record.close_reason = ws.close_reason or ""
    return record


def reachable_targets(base_url: str, request: dict, hand: str = "left", headers: dict | None = None) -> list[list]:
    """Two world targets the hand can reach in this request: the centre of its hull at contact
    (reported by a clamped probe splice) and a point 8 cm below it. Checked with on_unreachable=error."""
    import httpx

    probe = dict(request, on_unreachable="clamp")
    probe[hand] = {"action": "reach", "target": [0.4 if hand == "left" else -0.4, 1.2, 1.6]}
    r = httpx.post(base_url + "/v1/splices", json=probe, headers=headers or {}, timeout=120)
    assert r.status_code == 200, r.text
    info = r.json()["report"]["hands"][hand]
    centre = info.get("hull_centroid") or info.get("aimed_target")
    targets = [[round(v, 4) for v in centre], [round(centre[0], 4), round(centre[1] - 0.08, 4), round(centre[2], 4)]]
    for target in targets:
        check = dict(request, **{hand: {"action": "reach", "target": target}})
        r = httpx.post(base_url + "/v1/splices", json=check, headers=headers or {}, timeout=120)
        assert r.status_code == 200, f"hull centre {target} not reachable: {r.text}"
    return targets
