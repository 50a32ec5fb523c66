"""Pydantic models of the API's other messages and of its answers (the OpenAPI schema is made from them).

The splice request itself is the library's (`motionsplice.method.request.SpliceRequest`, a
pydantic dataclass): the REST body and the stream's start message validate with it, so the
API has one request schema and the splicer one set of limits.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict

from motionsplice.method.request import SpliceRequest, Vec3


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


# -- websocket client messages ----------------------------------------------------------------
# Applied updates per stream; each is a re-splice, and a resume replays them all.
MAX_UPDATES_PER_STREAM = 128

SeqNumber = Annotated[int, Strict(), Field(ge=0, le=10_000_000)]
# Frames one websocket message may carry (half a second at 60 fps): a client that buffers takes
# several frames per message, and each message costs both ends far more than its frames' bytes.
MAX_FRAMES_PER_MESSAGE = 30


class ReplayedUpdate(_Strict):
    at_seq: SeqNumber = Field(description="The seq the server's ack named for this update")
    hand: Hand
    target: Vec3


class Resume(_Strict):
    from_seq: SeqNumber = Field(description="First frame the client still needs")
    updates: list[ReplayedUpdate] = Field(default_factory=list, max_length=MAX_UPDATES_PER_STREAM)


class StartMessage(_Strict):
    type: Literal["start"]
    request: SpliceRequest
    encoding: Encoding = Encoding.json
    pace: Pace = Pace.realtime
    positions: Annotated[bool, Strict()] = False
    frames_per_message: Annotated[
        int,
        Strict(),
        Field(
            ge=1,
            le=MAX_FRAMES_PER_MESSAGE,
            description="Consecutive frames per message (binary: their records back to back; json: one "
            '{"type": "frames", "frames": [...]} message); realtime sends a message when its first frame is due',
        ),
    ] = 1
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
    speed_mps: float = Field(
        description="Ground speed a splice of it travels at the default character height (1.75 m); "
        "it scales with the height"
    )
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
    locomotion: str | None = Field(default=None, description="The splice's locomotion, when the hull is a splice's")
    other_action: str | None = Field(default=None, description="The other hand's action the hull allows for")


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
