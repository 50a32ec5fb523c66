"""Motion databases: locomotion clips, per-hand actions, and two-handed samples.

A database comes from a TOML manifest (`manifest.load_manifest`), an archive (`archive`) or the
built-in generator (`builtin`); `sources.load_database` picks by the source it is given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from motionsplice.core.body_partition import BodyPartition
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts
from motionsplice.core.skeleton import Skeleton
from motionsplice.errors import RequestError

HANDS = ("left", "right")
ACTION_KINDS = ("reach", "punch", "knock", "drink", "other")
EFFECTOR_KINDS = ("palm", "wrist", "fingertip")  # the point of the hand that meets a target


@dataclass
class Locomotion:
    id: str
    clip: Clip  # 60 fps; one seamless cycle when loopable
    loopable: bool
    contacts: FootContacts
    speed_mps: float  # mean ground speed of the root, at the database rig's height
    units: str = ""  # how the source file's units were decided (manifests), e.g. "units = 'cm'"


@dataclass
class ActionExample:
    clip: Clip  # 60 fps, whole body, the action performed standing
    apex_frame: int  # contact / greatest-extension frame
    source: str  # file name or generator label


@dataclass
class Action:
    id: str
    hand: str  # "left" | "right"
    kind: str  # one of ACTION_KINDS
    examples: list[ActionExample]
    # how far the splice may change the captured tempo, as (slowest, fastest) time-scale factors;
    # None: the kind's default (method.time_alignment.TEMPO_RANGES)
    tempo_range: tuple[float, float] | None = None
    effector: str | None = None  # "palm" | "wrist" | "fingertip"; None: the palm


@dataclass
class TwoHandedSample:
    """Ground truth for the layered trunk model: the same moment with one arm, the other, both."""

    left: Clip  # only the left arm acting
    right: Clip  # only the right arm acting
    both: Clip  # both arms acting: the ground-truth trunk


@dataclass
class MotionDatabase:
    name: str
    skeleton: Skeleton
    partition: BodyPartition
    fps: float
    locomotion: dict[str, Locomotion]
    actions: dict[str, dict[str, Action]] = field(default_factory=lambda: {"left": {}, "right": {}})
    two_handed: list[TwoHandedSample] = field(default_factory=list)
    # standing height of the rig, metres (`core.stature.rig_height`); None: the rest pose's
    height_m: float | None = None

    # -- helpers -------------------------------------------------------------------------
    def standing_height_m(self) -> float:
        """The rig's standing height: what character heights scale from."""
        return float(self.height_m) if self.height_m is not None else self.skeleton.height()

    def action(self, hand: str, action_id: str) -> Action:
        """The action of one hand, or RequestError naming what exists."""
        if hand not in HANDS:
            raise RequestError(f"hand must be 'left' or 'right', got {hand!r}")
        try:
            return self.actions[hand][action_id]
        except KeyError:
            known = sorted(self.actions.get(hand, {}))
            raise RequestError(f"no {hand}-hand action {action_id!r}; known: {known}") from None

    def locomotion_clip(self, locomotion_id: str) -> Locomotion:
        try:
            return self.locomotion[locomotion_id]
        except KeyError:
            raise RequestError(f"no locomotion {locomotion_id!r}; known: {sorted(self.locomotion)}") from None

    def summary(self) -> dict:
        """JSON-ready overview: clips, contacts, actions and apex frames."""
        return {
            "name": self.name,
            "fps": self.fps,
            "joints": len(self.skeleton.names),
            "height_m": round(self.standing_height_m(), 4),
            "locomotion": {
                lid: {
                    "frames": loco.clip.num_frames,
                    "duration_s": round(loco.clip.duration_s, 4),
                    "loopable": loco.loopable,
                    "speed_mps": round(loco.speed_mps, 4),
                    "contacts": {"left": loco.contacts.left.tolist(), "right": loco.contacts.right.tolist()},
                }
                for lid, loco in self.locomotion.items()
            },
            "actions": {
                hand: {
                    aid: {
                        "kind": act.kind,
                        "examples": [
                            {"source": ex.source, "frames": ex.clip.num_frames, "apex_frame": ex.apex_frame}
                            for ex in act.examples
                        ],
                    }
                    for aid, act in self.actions.get(hand, {}).items()
                }
                for hand in HANDS
            },
            "two_handed": len(self.two_handed),
        }


def ground_speed_mps(clip: Clip, loopable: bool) -> float:
    """Mean ground speed of the root: net travel per cycle for loops, smoothed path length otherwise."""
    if clip.num_frames < 2 or clip.duration_s <= 0:
        return 0.0
    ground = clip.root_pos[:, [0, 2]]
    if loopable:
        return float(np.linalg.norm(ground[-1] - ground[0]) / clip.duration_s)
    # a 0.5 s moving average removes the side-to-side sway of the pelvis; the smoothed path is
    # width - 1 frames shorter, so its length is divided by the time it covers
    width = max(1, int(0.5 * clip.fps))
    kernel = np.ones(width) / width
    if len(ground) > width:
        ground = np.stack([np.convolve(ground[:, i], kernel, mode="valid") for i in range(2)], axis=-1)
    covered_s = (len(ground) - 1) / clip.fps
    return float(np.linalg.norm(np.diff(ground, axis=0), axis=-1).sum() / covered_s)
