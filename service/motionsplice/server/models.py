"""Pydantic models of everything the API accepts and returns (the OpenAPI schema is made from them).

Every float the API accepts is finite (NaN/inf -> 422); vectors are exactly three numbers;
enums are closed. Units: metres, seconds, degrees; Y up, the character faces +Z.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict

from .settings import DURATION_CEILING_S

# Far beyond any scene a client could mean, small enough that squaring cannot overflow.
COORD_LIMIT_M = 1.0e4

# Strict: numbers only (no true/false or "1.5" coerced into a float); NaN/inf rejected.
FiniteFloat = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Coordinate = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-COORD_LIMIT_M, le=COORD_LIMIT_M)]
Vec3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3, description="[x, y, z] in metres")]
TimeInClip = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=DURATION_CEILING_S)]
ClipId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]


class Hand(StrEnum):
    left = "left"
    right = "right"


class Encoding(StrEnum):
    json = "json"
    binary = "binary"


class Pace(StrEnum):
    realtime = "realtime"
    asap = "asap"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- requests --------------------------------------------------------------------------------
class StartPose(_Strict):
    position: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="World start, metres")
    heading_deg: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-360.0, le=360.0)] = Field(
        default=0.0, description="Yaw about +Y; 0 faces +Z"
    )


class Character(_Strict):
    height_m: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.5, le=2.5)] = 1.75


class HandTaskModel(_Strict):
    action: ClipId = Field(
        default="reach", description="Action id for this hand (see GET /v1/clips)", examples=["reach", "drink"]
    )
    target: Vec3 | None = Field(default=None, description="World target of the hand, metres")
    contact_time_s: TimeInClip | None = Field(
        default=None, description="Requested contact (apex) time, s from the clip start; default: when passing"
    )
    start_time_s: TimeInClip | None = Field(
        default=None, description="Start of a gesture without target (drink, punch...), s from the clip start"
    )


class SpliceRequestModel(_Strict):
    locomotion: ClipId = Field(
        description="Locomotion clip id: idle, walk, run, or a manifest id (GET /v1/clips)",
        examples=["walk", "run", "idle"],
    )
    duration_s: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=DURATION_CEILING_S)] = 4.0
    start: StartPose = Field(default_factory=StartPose)
    character: Character = Field(default_factory=Character)
    left: HandTaskModel | None = None
    right: HandTaskModel | None = None
    on_unreachable: Literal["error", "clamp"] = "error"


# Applied updates per stream; each is a re-splice, and a resume replays them all.
MAX_UPDATES_PER_STREAM = 128

SeqNumber = Annotated[int, Strict(), Field(ge=0, le=10_000_000)]


class ReplayedUpdate(_Strict):
    at_seq: SeqNumber = Field(description="The seq the server's ack named for this update")
    hand: Hand
    target: Vec3


class Resume(_Strict):
    from_seq: SeqNumber = Field(description="First frame the client still needs")
    updates: list[ReplayedUpdate] = Field(default_factory=list, max_length=MAX_UPDATES_PER_STREAM)


class StartMessage(_Strict):
    type: Literal["start"]
    request: SpliceRequestModel
    encoding: Encoding = Encoding.json
    pace: Pace = Pace.realtime
    positions: Annotated[bool, Strict()] = False
    resume: Resume | None = None


class UpdateMessage(_Strict):
    type: Literal["update"]
    hand: Hand
    target: Vec3


class StopMessage(_Strict):
    type: Literal["stop"]


# -- responses -------------------------------------------------------------------------------
class ErrorBody(BaseModel):
    code: str
    message: str
    details: Any = None


class ErrorResponse(BaseModel):
    error: ErrorBody


class Status(BaseModel):
    status: str


class JointInfo(BaseModel):
    name: str
    parent: int = Field(description="Index of the parent joint, -1 for the root")
    offset: list[float] = Field(description="Rest offset from the parent, metres")
    layer: Literal["lower", "trunk", "left_arm", "right_arm"]


class SkeletonResponse(BaseModel):
    height_m: float
    fps: float
    joints: list[JointInfo]
    rest_pose: list[list[float]] = Field(description="World joint positions of the rest pose, metres")


class LocomotionInfo(BaseModel):
    id: str
    duration_s: float
    speed_mps: float
    fps: float
    loopable: bool


class ActionInfo(BaseModel):
    id: str
    hand: Hand
    kind: str
    example_count: int


class ClipsResponse(BaseModel):
    database: str
    locomotion: list[LocomotionInfo]
    actions: list[ActionInfo]


class ActionSpaceResponse(BaseModel):
    model_config = ConfigDict(extra="allow")

    hand: Hand
    action: str
    height_m: float
    vertices: list[list[float]] = Field(description="(V, 3) hull vertices in the character frame")
    tetrahedra: list[list[int]] = Field(description="(T, 4) vertex indices")
    bounds: Any = Field(description="Axis-aligned bounds of the vertices")
    locomotion: str | None = Field(default=None, description="Set when the hull is aligned to a locomotion")


class Frame(BaseModel):
    seq: int
    t: float
    root: list[float]
    rot: list[list[float]]
    pos: list[list[float]] | None = None


class SpliceResponse(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str = Field(description="Self-describing, signed id; GET /v1/splices/{id} serves it again")
    report: dict[str, Any]
    frames: list[Frame] | None = None
