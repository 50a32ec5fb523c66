"""The service's view of the library: one loaded database and its `Splicer`.

This module only translates between API models and library calls (no maths): requests to
`SpliceRequest`, results to frame arrays, database facts to JSON-ready dicts.
"""

from __future__ import annotations

import json
import logging
import struct
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from motionsplice.errors import ManifestError, RequestError

from .models import HandTaskModel, SpliceRequestModel
from .settings import Settings

log = logging.getLogger("motionsplice.server")

# Decimals kept in JSON frames: 1e-6 m / 1e-6 of a unit quaternion, far below float32 noise.
JSON_DECIMALS = 6


@dataclass
class Backend:
    """A loaded database plus the splicer built over it (all precomputation done)."""

    db: Any  # MotionDatabase
    splicer: Any  # Splicer (or anything with the same splice/resplice API)
    load_time_s: float = 0.0

    @property
    def name(self) -> str:
        return str(self.db.name)

    # -- requests --------------------------------------------------------------------------
    def library_request(self, model: SpliceRequestModel):
        from motionsplice.method.splicer import HandTask, SpliceRequest

        def task(m: HandTaskModel | None):
            if m is None:
                return None
            target = None if m.target is None else np.asarray(m.target, dtype=float)
            times = {k: getattr(m, k) for k in ("contact_time_s", "start_time_s") if getattr(m, k) is not None}
            return HandTask(action=m.action, target=target, **times)

        return SpliceRequest(
            locomotion=model.locomotion,
            duration_s=float(model.duration_s),
            start_position=tuple(float(v) for v in model.start.position),
            start_heading_deg=float(model.start.heading_deg),
            height_m=float(model.character.height_m),
            left=task(model.left),
            right=task(model.right),
            on_unreachable=model.on_unreachable,
        )

    def check_known(self, model: SpliceRequestModel) -> None:
        """Name the unknown clip or action up front, with what exists (clearer than a deep error)."""
        if model.locomotion not in self.db.locomotion:
            raise _coded(
                RequestError(f"unknown locomotion {model.locomotion!r}; known: {sorted(self.db.locomotion)}"),
                "unknown_locomotion",
            )
        for hand in ("left", "right"):
            task = getattr(model, hand)
            known = self.db.actions.get(hand, {})
            if task is not None and task.action not in known:
                raise _coded(
                    RequestError(f"unknown {hand}-hand action {task.action!r}; known: {sorted(known)}"),
                    "unknown_action",
                )

    def splice(self, model: SpliceRequestModel):
        self.check_known(model)
        return self.splicer.splice(self.library_request(model))

    def resplice(self, model: SpliceRequestModel, previous, from_frame: int, hand: str, target):
        return self.splicer.resplice(
            self.library_request(model), previous, int(from_frame), hand, np.asarray(target, dtype=float)
        )

    # -- database facts ------------------------------------------------------------------------
    def scale_for(self, height_m: float) -> float:
        return float(height_m) / float(self.db.skeleton.height())

    def skeleton_at(self, height_m: float):
        """The database's rig scaled to a character height (what a splice at that height uses)."""
        return self.db.skeleton.scaled(self.scale_for(height_m))

    def skeleton_json(self, sk) -> dict:
        """Joints (name, parent, offset, layer) and the rest pose of a rig with the database's joints."""
        partition = self.db.partition
        joints = [
            {
                "name": name,
                "parent": int(sk.parents[j]),
                "offset": [round(float(v), JSON_DECIMALS) for v in sk.offsets[j]],
                "layer": partition.layer_of(j),
            }
            for j, name in enumerate(sk.names)
        ]
        return {
            "height_m": round(float(sk.height()), JSON_DECIMALS),
            "fps": float(self.db.fps),
            "joints": joints,
            "rest_pose": np.round(sk.rest_positions(), JSON_DECIMALS).tolist(),
        }

    def clips_json(self) -> dict:
        locomotion = [
            {
                "id": loc.id,
                "duration_s": float(loc.clip.duration_s),
                "speed_mps": float(loc.speed_mps),
                "fps": float(loc.clip.fps),
                "loopable": bool(loc.loopable),
            }
            for loc in self.db.locomotion.values()
        ]
        actions = [
            {"id": a.id, "hand": hand, "kind": a.kind, "example_count": len(a.examples)}
            for hand in ("left", "right")
            for a in self.db.actions.get(hand, {}).values()
        ]
        return {"database": self.name, "locomotion": locomotion, "actions": actions}

    def action_space(self, hand: str, action: str, height_m: float, locomotion: str | None = None):
        """The hand's goal hull for an action at a character height (character frame, metres);
        with a locomotion, the hull aligned to it (what reachability is tested against)."""
        if action not in self.db.actions.get(hand, {}):
            raise KeyError(action)
        if locomotion is None:
            return self.splicer.action_space(hand, action, height_m)
        return self.splicer.action_space(hand, action, height_m, locomotion=locomotion)


def _coded(error: Exception, code: str) -> Exception:
    error.code = code  # a finer code than the class's, for clients to switch on
    return error


def load_backend(settings: Settings) -> Backend:
    """Load the database(s) named by settings (built-in when none) and build the splicer once."""
    started = time.perf_counter()
    db = load_database_from(settings.data, settings.data_root)
    from motionsplice.method.splicer import Splicer

    splicer = Splicer(db)
    backend = Backend(db=db, splicer=splicer)
    backend.load_time_s = time.perf_counter() - started
    return backend


def load_database_from(paths: list[str], root: str | None = None):
    """The database named by MOTIONSPLICE_DATA (see `data.sources.load_database`)."""
    from motionsplice.data.sources import load_database

    if len(paths) > 1:
        raise ManifestError(f"one database per server process; got {len(paths)} paths: {paths}")
    return load_database(paths[0] if paths else None, root=root)


BackendLoader = Callable[[Settings], Backend]


# -- frames ------------------------------------------------------------------------------------
class FrameData:
    """A spliced clip as per-frame arrays ready to send (float32 for binary, rounded for JSON)."""

    def __init__(self, clip, positions: bool):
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
        """uint32 seq | float32 t | float32[3] root | float32[4J] rot | float32[3J] pos (optional)."""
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


def bvh_bytes(clip) -> bytes:
    from motionsplice.core.bvh import save_bvh

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "splice.bvh"
        save_bvh(clip, path)
        return path.read_bytes()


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
