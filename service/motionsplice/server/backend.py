"""The service's view of the library: one loaded database and its `Splicer`.

Translation only: requests arrive as the library's own `SpliceRequest` (the API's schema is
the library's) and go to the splicer unchanged; database facts leave as JSON-ready dicts. The
maths (scaling to a height, hulls) and the checks (limits, known clips) are the library's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from motionsplice.core import kernels
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.database import MotionDatabase
from motionsplice.data.sources import load_database_and_extras
from motionsplice.method.action_space import ActionSpace
from motionsplice.method.request import Character, SpliceRequest
from motionsplice.method.retargeting import height_scale
from motionsplice.method.splicer import PRECOMPUTATION_TYPES, Splicer, SpliceResult

from .frames import JSON_DECIMALS, FrameData
from .settings import Settings


@dataclass
class Backend:
    """A loaded database plus the splicer built over it (all precomputation done)."""

    db: MotionDatabase
    splicer: Splicer
    load_time_s: float = 0.0

    @property
    def name(self) -> str:
        return str(self.db.name)

    # -- splices ------------------------------------------------------------------------------
    def splice(self, request: SpliceRequest) -> SpliceResult:
        return self.splicer.splice(request)

    def splice_and_frames(
        self, request: SpliceRequest, positions: bool, binary: bool
    ) -> tuple[SpliceResult, FrameData]:
        """A splice and its frames encoded for a stream, in one job (one queue wait for a new stream)."""
        result = self.splicer.splice(request)
        return result, FrameData(result.clip, positions, binary)

    def resplice(
        self, request: SpliceRequest, previous: SpliceResult, from_frame: int, hand: str, target: Any
    ) -> SpliceResult:
        return self.splicer.resplice(request, previous, int(from_frame), hand, target)

    # -- database facts ------------------------------------------------------------------------
    def has_locomotion(self, locomotion: str) -> bool:
        return locomotion in self.db.locomotion

    def has_action(self, hand: str, action: str) -> bool:
        return action in self.db.actions.get(hand, {})

    def skeleton_at(self, height_m: float) -> Skeleton:
        """The database's rig scaled to a character height (what a splice at that height uses)."""
        return self.db.skeleton.scaled(height_scale(self.db.standing_height_m(), height_m))

    def skeleton_json(self, sk: Skeleton) -> dict:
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
            # the rig's standing height scaled with it (a rest pose need not stand: not sk.height())
            "height_m": round(self.db.standing_height_m() * _scale_of(sk, self.db.skeleton), JSON_DECIMALS),
            "fps": float(self.db.fps),
            "joints": joints,
            "rest_pose": np.round(sk.rest_positions(), JSON_DECIMALS).tolist(),
        }

    def clips_json(self) -> dict:
        # speeds as splices travel them: at the default character height (a walk's speed scales
        # with the character), not at the database rig's own
        to_default = Character().height_m / self.db.standing_height_m()
        locomotion = [
            {
                "id": loco.id,
                "duration_s": float(loco.clip.duration_s),
                "speed_mps": float(loco.speed_mps * to_default),
                "fps": float(loco.clip.fps),
                "loopable": bool(loco.loopable),
            }
            for loco in self.db.locomotion.values()
        ]
        actions = [
            {"id": a.id, "hand": hand, "kind": a.kind, "example_count": len(a.examples)}
            for hand in ("left", "right")
            for a in self.db.actions.get(hand, {}).values()
        ]
        return {"database": self.name, "locomotion": locomotion, "actions": actions}

    def action_space(
        self, hand: str, action: str, height_m: float, locomotion: str | None = None, other_action: str | None = None
    ) -> ActionSpace:
        """The hand's goal hull at a character height (character frame, metres); with a locomotion
        (and the other hand's action), the hull a splice with that context tests targets against."""
        return self.splicer.action_space(hand, action, height_m, locomotion=locomotion, other_action=other_action)


def _scale_of(skeleton: Skeleton, reference: Skeleton) -> float:
    """The uniform scale that makes reference into skeleton (same joints)."""
    ref = float(np.linalg.norm(reference.offsets))
    return float(np.linalg.norm(skeleton.offsets)) / ref if ref > 0 else 1.0


BackendLoader = Callable[[Settings], Backend]


def load_backend(settings: Settings) -> Backend:
    """Load the database settings name (`data.sources.load_database`) and build the splicer once
    (from the precomputation baked beside an archive's database, when it was made by this code)."""
    started = time.perf_counter()
    kernels.warm()  # compiled (or loaded from numba's disk cache) here, before the compute workers fork
    db, extras = load_database_and_extras(settings.data, root=settings.data_root, extra_types=PRECOMPUTATION_TYPES)
    splicer = Splicer(db, limits=settings.limits(), precomputed=extras.get("splicer"))
    backend = Backend(db=db, splicer=splicer)
    backend.load_time_s = time.perf_counter() - started
    return backend
