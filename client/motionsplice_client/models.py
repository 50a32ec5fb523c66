"""Typed request and response models (plain dataclasses: the client stays light).

Responses keep the server's full JSON in ``raw`` so fields added by the server later are
never lost. Units are the service's: Y up, metres, seconds, quaternions (x, y, z, w).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

from .errors import InvalidInputError, StreamProtocolError

HANDS = ("left", "right")


def _vec3(value: Sequence[float], what: str) -> list[float]:
    """Validate a 3-vector client-side, so an obvious mistake fails before a round trip."""
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise InvalidInputError(f"{what} must be three numbers, got {value!r}") from None
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise InvalidInputError(f"{what} must be three finite numbers, got {value!r}")
    return out


class _Body:
    """A request part whose fields are its JSON keys, with the same names, defaults and nesting
    as the server's schema (tests/test_client_schema.py compares them with openapi/openapi.json)."""

    # fields holding [x, y, z] in metres: checked before sending
    _VECTORS: ClassVar[tuple[str, ...]] = ()

    def to_json(self) -> dict[str, Any]:
        body: dict[str, Any] = {}
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, _Body):
                value = value.to_json()
            elif value is not None and f.name in self._VECTORS:
                value = _vec3(value, f.name)
            elif isinstance(value, numbers.Real) and not isinstance(value, bool):
                value = float(value)  # numpy scalars too (every number in a request is a float)
            body[f.name] = value
        return body


@dataclass
class StartPose(_Body):
    """Where the character starts: a ground point (metres) and a heading (degrees, 0 faces +Z)."""

    position: Sequence[float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0

    _VECTORS: ClassVar[tuple[str, ...]] = ("position",)


@dataclass
class Character(_Body):
    height_m: float = 1.75  # the server's limits bound it (default 0.5-2.5 m)


@dataclass
class HandTask(_Body):
    """What one hand does: an action id and, for targeted actions, a world target (metres).

    contact_time_s: when the hand should reach the target (s from the start; default: when the
    character passes it); start_time_s: when a gesture without target (drink, punch) starts;
    hold_s: how long the hand stays at its target (default: a short natural hold).
    """

    action: str = "reach"
    target: Sequence[float] | None = None
    contact_time_s: float | None = None
    start_time_s: float | None = None
    hold_s: float | None = None

    _VECTORS: ClassVar[tuple[str, ...]] = ("target",)


@dataclass
class SpliceRequest(_Body):
    """The body of ``POST /v1/splices`` and of a stream's start message."""

    locomotion: str
    duration_s: float = 4.0
    start: StartPose = field(default_factory=StartPose)
    character: Character = field(default_factory=Character)
    left: HandTask | None = None
    right: HandTask | None = None
    on_unreachable: str = "error"  # "error" | "clamp"


def request_json(request: SpliceRequest | Mapping[str, Any]) -> dict[str, Any]:
    """Accept a SpliceRequest or an already-shaped dict (sent as is)."""
    if isinstance(request, SpliceRequest):
        return request.to_json()
    if isinstance(request, Mapping):
        return dict(request)
    raise InvalidInputError(f"request must be a SpliceRequest or a dict, got {type(request).__name__}")


@dataclass
class Joint:
    name: str
    parent: int  # index into the joint list, -1 for the root
    offset: tuple[float, float, float]  # metres, in the parent's frame
    layer: str | None = None  # lower | trunk | left_arm | right_arm


@dataclass
class Skeleton:
    """The character's hierarchy, as ``GET /v1/skeleton`` and the stream header give it."""

    joints: list[Joint]
    height_m: float | None = None
    fps: float | None = None
    rest_pose: list[list[float]] | None = None  # world joint positions at rest, metres
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def parents(self) -> list[int]:
        return [j.parent for j in self.joints]

    def hand_index(self, hand: str) -> int:
        """The hand joint the service measures contact on: in the ``{hand}_arm`` layer, the
        first joint that branches (wrist into fingers and thumb); else the named hand joint."""
        if hand not in HANDS:
            raise InvalidInputError(f"hand must be 'left' or 'right', got {hand!r}")
        arm = [i for i, j in enumerate(self.joints) if j.layer == f"{hand}_arm"]
        children = {i: 0 for i in arm}
        for j in self.joints:
            if j.parent in children:
                children[j.parent] += 1
        for i in arm[2:]:  # after shoulder and upper arm
            if children[i] > 1:
                return i
        return self.index("LeftHand" if hand == "left" else "RightHand")

    def index(self, name: str) -> int:
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise KeyError(f"no joint named {name!r}; joints: {', '.join(self.names)}")

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Skeleton:
        try:
            rows = data["joints"]
            names = [str(r["name"]) for r in rows]
            joints = []
            for r in rows:
                parent = r.get("parent", -1)
                if parent is None:
                    parent = -1
                elif isinstance(parent, str):  # tolerate parents given by name
                    parent = names.index(parent)
                off = r.get("offset", (0.0, 0.0, 0.0))
                joints.append(Joint(str(r["name"]), int(parent), tuple(float(v) for v in off), r.get("layer")))
        except (KeyError, TypeError, ValueError) as e:
            raise StreamProtocolError(f"malformed skeleton from server: {e!r}", code="protocol") from None
        return cls(joints, data.get("height_m"), data.get("fps"), data.get("rest_pose"), dict(data))


@dataclass
class LocomotionInfo:
    id: str
    duration_s: float | None
    speed_mps: float | None
    fps: float | None


@dataclass
class ActionInfo:
    id: str
    hand: str
    kind: str | None
    example_count: int | None


@dataclass
class ClipCatalog:
    """``GET /v1/clips``: locomotion clips and per-hand actions."""

    locomotion: list[LocomotionInfo]
    actions: list[ActionInfo]
    database: str | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    def action_ids(self, hand: str) -> list[str]:
        return [a.id for a in self.actions if a.hand == hand]

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ClipCatalog:
        def first(d: Mapping[str, Any], *keys: str) -> Any:
            for k in keys:
                if k in d:
                    return d[k]
            return None

        loco = [
            LocomotionInfo(
                id=str(r["id"]),
                duration_s=first(r, "duration_s", "duration"),
                speed_mps=first(r, "speed_mps", "speed"),
                fps=first(r, "fps"),
            )
            for r in data.get("locomotion", [])
        ]
        raw_actions = data.get("actions", [])
        if isinstance(raw_actions, Mapping):  # {"left": [...], "right": [...]} or {hand: {id: {...}}}
            flat = []
            for hand, items in raw_actions.items():
                rows = items.values() if isinstance(items, Mapping) else items
                for r in rows:
                    flat.append({"hand": hand, **r})
            raw_actions = flat
        actions = [
            ActionInfo(
                id=str(r["id"]),
                hand=str(r.get("hand")),
                kind=r.get("kind"),
                example_count=first(r, "example_count", "examples", "n_examples"),
            )
            for r in raw_actions
        ]
        return cls(loco, actions, data.get("database"), dict(data))


@dataclass
class ActionSpace:
    """``GET /v1/action-spaces/{hand}``: the reachable hull in the character frame."""

    hand: str
    action: str | None
    height_m: float | None
    vertices: list[list[float]]
    tetrahedra: list[list[int]]
    bounds: Any
    locomotion: str | None = None  # set when the hull is aligned to a locomotion
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ActionSpace:
        return cls(
            hand=str(data.get("hand")),
            action=data.get("action"),
            height_m=data.get("height_m"),
            vertices=list(data.get("vertices", [])),
            tetrahedra=list(data.get("tetrahedra", [])),
            bounds=data.get("bounds"),
            locomotion=data.get("locomotion"),
            raw=dict(data),
        )


@dataclass
class Effector:
    """The point of the hand the service measures contact at: fixed in one joint's frame."""

    kind: str  # palm | wrist | fingertip
    joint: str
    offset_m: tuple[float, float, float]  # in the joint's frame

    def position(self, skeleton: Skeleton, root_pos, local_rot) -> Any:
        """World point(s) (..., 3) of the effector for poses: root (..., 3), local rotations (..., J, 4).

        The same computation the service does: position(joint) + rotate(rotation(joint), offset_m).
        Needs numpy (forward kinematics over the skeleton's offsets).
        """
        import numpy as np

        from . import _quat

        offsets = np.array([j.offset for j in skeleton.joints], dtype=float)
        pos, rot = _quat.forward_kinematics(skeleton.parents, np.asarray(root_pos, float), local_rot, offsets)
        j = skeleton.index(self.joint)
        return pos[..., j, :] + _quat.rotate(rot[..., j, :], np.asarray(self.offset_m, dtype=float))

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | None) -> Effector | None:
        if not d:
            return None
        return cls(str(d.get("kind", "")), str(d["joint"]), tuple(float(v) for v in d["offset_m"]))


@dataclass
class HandReport:
    action: str | None
    target: list[float] | None  # as requested
    aimed_target: list[float] | None  # the target actually aimed at (clamped if unreachable)
    reachable: bool | None
    contact_time_s: float | None
    start_time_s: float | None
    time_scale: float | None
    ipb: dict[str, Any]
    contact_error_m: float | None  # effector to the REQUESTED target at contact
    aim_error_m: float | None = None  # effector to the aimed (clamped) point at contact
    end_time_s: float | None = None
    hold: dict[str, Any] | None = None  # {"start_s", "end_s", "duration_s"}
    effector: Effector | None = None
    examples: list[dict[str, Any]] = field(default_factory=list)  # [{"source", "weight"}] the arm plays
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> HandReport:
        return cls(
            action=d.get("action"),
            target=d.get("target"),
            aimed_target=d.get("aimed_target", d.get("target")),
            reachable=d.get("reachable"),
            contact_time_s=d.get("contact_time_s"),
            start_time_s=d.get("start_time_s"),
            time_scale=d.get("time_scale"),
            ipb=dict(d.get("ipb") or {}),
            contact_error_m=d.get("contact_error_m"),
            aim_error_m=d.get("aim_error_m"),
            end_time_s=d.get("end_time_s"),
            hold=d.get("hold"),
            effector=Effector.from_json(d.get("effector")),
            examples=[dict(e) for e in d.get("examples") or []],
            raw=dict(d),
        )


@dataclass
class SpliceReport:
    """A splice's report (``POST /v1/splices``, ``GET /v1/splices/{id}``, a stream's end)."""

    id: str | None
    fps: float | None
    frame_count: int | None
    hands: dict[str, HandReport]
    timing_ms: dict[str, float]
    frames: list[Any] | None = None  # list[Frame] when requested with include_frames=True
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SpliceReport:
        """Accept ``{"id", "report": {...}, "frames"?}`` (REST) or a bare report (stream end)."""
        from .frames import frame_from_json  # local import: frames imports models' errors only

        if isinstance(data.get("report"), Mapping):
            data = {**data["report"], **{k: v for k, v in data.items() if k != "report"}}
        hands = {h: HandReport.from_json(v) for h, v in (data.get("hands") or {}).items() if v is not None}
        frames = data.get("frames")
        return cls(
            id=data.get("id"),
            fps=data.get("fps"),
            frame_count=data.get("frame_count"),
            hands=hands,
            timing_ms=dict(data.get("timing_ms") or {}),
            frames=[frame_from_json(f) for f in frames] if frames is not None else None,
            raw={k: v for k, v in data.items() if k != "frames"},
        )
