"""TEMPORARY test-only stand-in for the splicer until `motionsplice.splicer` lands.

Not the method: a walking root with one arm rotated toward the target, enough to exercise
the web layer (shapes, determinism, resplice continuity). Removed once the real one exists.
Run as a server: python tests/service_fake_backend.py PORT
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from motionsplice import _procedural, quat
from motionsplice.action_space import ActionSpace
from motionsplice.body_partition import partition_skeleton
from motionsplice.clip import Clip
from motionsplice.database import Action, Locomotion, MotionDatabase
from motionsplice.errors import RequestError, UnreachableTargetError
from motionsplice.footsteps import FootContacts
from motionsplice.server.backend import Backend

FPS = 60.0


@dataclass
class FakeHandTask:
    action: str
    target: np.ndarray | None = None


@dataclass
class FakeRequest:
    locomotion: str
    duration_s: float = 4.0
    start_position: tuple = (0.0, 0.0, 0.0)
    start_heading_deg: float = 0.0
    height_m: float = 1.75
    left: FakeHandTask | None = None
    right: FakeHandTask | None = None
    on_unreachable: str = "error"


@dataclass
class FakeResult:
    clip: Clip
    report: dict


class FakeSplicer:
    def __init__(self, db):
        self.db = db
        cube = np.array([[x, y, z] for x in (0.1, 0.7) for y in (0.8, 1.6) for z in (-0.2, 0.6)], dtype=float)
        self.action_spaces = {
            "left": {"reach": ActionSpace.from_vertices("left", cube)},
            "right": {"reach": ActionSpace.from_vertices("right", cube * [-1, 1, 1])},
        }

    def action_space(self, hand, action, height_m):
        return self.action_spaces[hand][action].scaled(height_m / self.db.skeleton.height())

    def _clip(self, request, targets: dict) -> Clip:
        sk = self.db.skeleton.scaled(request.height_m / self.db.skeleton.height())
        frames = round(request.duration_s * FPS) + 1
        speed = self.db.locomotion[request.locomotion].speed_mps
        t = np.arange(frames) / FPS
        heading = np.radians(request.start_heading_deg)
        forward = np.array([np.sin(heading), 0.0, np.cos(heading)])
        root = np.asarray(request.start_position, float) + t[:, None] * speed * forward + [0, 0.95, 0]
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (frames, sk.num_joints, 1))
        rot[:, 0] = quat.from_yaw(np.full(frames, heading))
        for hand, target in targets.items():
            arm = sk.index("LeftArm" if hand == "left" else "RightArm")
            angle = 0.3 * np.tanh(np.asarray(target, float)[1]) * np.sin(np.pi * t / t[-1])
            rot[:, arm] = quat.from_rotvec(np.outer(angle, [0.0, 0.0, 1.0]))
        return Clip(sk, root, rot, FPS)

    def _targets(self, request) -> tuple[dict, dict]:
        targets, hands = {}, {}
        for hand in ("left", "right"):
            task = getattr(request, hand)
            if task is None:
                continue
            if task.action not in self.db.actions[hand]:
                raise RequestError(f"unknown {hand} action {task.action!r}")
            target = np.array([0.4, 1.2, 0.5]) if task.target is None else np.asarray(task.target, float)
            reachable = bool(np.linalg.norm(target - [0, 1.2, 0]) < 3.0 + request.duration_s * 1.4)
            if not reachable:
                if request.on_unreachable == "error":
                    raise UnreachableTargetError(hand, target, [0.4, 1.2, 0.5], 1.0)
                target = np.array([0.4, 1.2, 0.5])
            targets[hand] = target
            hands[hand] = {"action": task.action, "target": target.tolist(), "reachable": reachable}
        return targets, hands

    def splice(self, request) -> FakeResult:
        if request.locomotion not in self.db.locomotion:
            raise RequestError(f"unknown locomotion {request.locomotion!r}")
        targets, hands = self._targets(request)
        clip = self._clip(request, targets)
        return FakeResult(clip, {"fps": FPS, "frame_count": clip.num_frames, "hands": hands, "timing_ms": {}})

    def resplice(self, request, previous, from_frame, hand, target) -> FakeResult:
        action = getattr(request, hand).action if getattr(request, hand) else "reach"
        request = FakeRequest(**{**request.__dict__, hand: FakeHandTask(action, target)})
        new = self.splice(request)
        root = np.concatenate([previous.clip.root_pos[:from_frame], new.clip.root_pos[from_frame:]])
        rot = np.concatenate([previous.clip.local_rot[:from_frame], new.clip.local_rot[from_frame:]])
        return FakeResult(previous.clip.with_(root_pos=root, local_rot=rot), new.report)


def fake_loader(settings) -> Backend:
    sk = _procedural.build_skeleton(1.75)
    partition = partition_skeleton(sk)
    frames = 61
    clip = Clip(sk, np.zeros((frames, 3)), np.tile([0.0, 0, 0, 1], (frames, sk.num_joints, 1)), FPS)
    contacts = FootContacts(np.zeros((0, 2), int), np.zeros((0, 2), int), FPS)
    db = MotionDatabase(
        name="fake",
        skeleton=sk,
        partition=partition,
        fps=FPS,
        locomotion={
            "walk": Locomotion("walk", clip, True, contacts, 1.3),
            "idle": Locomotion("idle", clip, True, contacts, 0.0),
        },
        actions={
            "left": {"reach": Action("reach", "left", "reach", [])},
            "right": {"reach": Action("reach", "right", "reach", [])},
        },
    )
    return Backend(db=db, splicer=FakeSplicer(db), request_classes=(FakeRequest, FakeHandTask))


if __name__ == "__main__":
    import uvicorn
    from motionsplice.server.app import create_app
    from motionsplice.server.logging import configure_logging
    from motionsplice.server.settings import Settings

    settings = Settings()
    configure_logging(settings.log_level, settings.log_json)
    uvicorn.run(
        create_app(settings, loader=fake_loader),
        host="127.0.0.1",
        port=int(sys.argv[1]),
        log_config=None,
        access_log=False,
        ws_max_size=4 * settings.max_ws_message_bytes,
    )
