"""The splice request: its schema and its limits, in one place.

One shape everywhere: the JSON a client sends (`POST /v1/splices`, a stream's start message)
is this schema, the server validates it with these classes and passes them to the splicer
unchanged, and the client SDK mirrors them field for field (a test compares it with
openapi/openapi.json).

- The schema (`SpliceRequest`, `HandTask`, `StartPose`, `Character`) says what a request *is*:
  types, finite numbers, three coordinates, closed enums; validation errors are pydantic's.
- `Limits` says what a server *accepts* (longest clip, character heights). They are settings:
  the server builds `Limits` from its `MOTIONSPLICE_*` variables and the splicer checks every
  request against them (`check_request`), so a raised or lowered limit holds everywhere.

Units: metres, seconds, degrees; Y up; heading 0 faces +Z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass as plain_dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, ConfigDict, Field, Strict, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass

from motionsplice.errors import RequestError

HANDS = ("left", "right")
# Far beyond any scene a client could mean, small enough that squaring cannot overflow.
COORDINATE_LIMIT_M = 1.0e4
HEADING_LIMIT_DEG = 360.0


def _as_list(value: Any) -> Any:
    # numpy arrays (and other sequences) are welcome from Python callers
    return value.tolist() if isinstance(value, np.ndarray) else value


# Strict: numbers only (no true/false or "1.5" coerced into a float); NaN/inf rejected.
Coordinate = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-COORDINATE_LIMIT_M, le=COORDINATE_LIMIT_M)]
Vec3 = Annotated[
    tuple[Coordinate, Coordinate, Coordinate],
    BeforeValidator(_as_list),
    Field(description="[x, y, z], metres"),
]
Seconds = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0)]
ClipId = Annotated[str, Strict(), Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]

_SCHEMA = ConfigDict(extra="forbid")


@dataclass(frozen=True, config=_SCHEMA)
class StartPose:
    """Where the character starts: a ground point and a heading."""

    position: Vec3 = (0.0, 0.0, 0.0)
    heading_deg: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-HEADING_LIMIT_DEG, le=HEADING_LIMIT_DEG)] = (
        Field(default=0.0, description="Yaw about +Y; 0 faces +Z")
    )


DEFAULT_HEIGHT_M = 1.75


@dataclass(frozen=True, config=_SCHEMA)
class Character:
    height_m: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0)] = Field(
        default=DEFAULT_HEIGHT_M, description="Standing height, metres (the server's limits bound it)"
    )


@dataclass(frozen=True, config=_SCHEMA)
class HandTask:
    """What one hand does: an action and, for targeted actions, a world target."""

    action: ClipId = Field(default="reach", description="Action id for this hand (GET /v1/clips)")
    target: Vec3 | None = Field(default=None, description="World target of the hand, metres")
    contact_time_s: Seconds | None = Field(
        default=None, description="Requested contact (apex) time, s from the clip start; default: when passing"
    )
    start_time_s: Seconds | None = Field(
        default=None, description="Start of a gesture without target (drink, punch...), s from the clip start"
    )
    hold_s: Seconds | None = Field(
        default=None,
        description="How long the hand stays at its target, s (e.g. pressing a button); default: a short natural hold",
    )


@dataclass(frozen=True, config=_SCHEMA)
class SpliceRequest:
    """One splice: a locomotion, where it starts, the character, and each hand's task."""

    locomotion: ClipId = Field(description="Locomotion clip id: idle, walk, run, or a manifest id (GET /v1/clips)")
    duration_s: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0)] = Field(
        default=4.0, description="Seconds of motion (the server's limits bound it)"
    )
    start: StartPose = Field(default_factory=StartPose)
    character: Character = Field(default_factory=Character)
    left: HandTask | None = None
    right: HandTask | None = None
    on_unreachable: Literal["error", "clamp"] = Field(
        default="error", description="A target outside the hand's reach: 422, or aim at the nearest reachable point"
    )

    def task(self, hand: str) -> HandTask | None:
        return self.left if hand == "left" else self.right


_REQUEST = TypeAdapter(SpliceRequest)


def request_from_json(data: Any) -> SpliceRequest:
    """A request from its JSON form (a dict); pydantic's ValidationError names what is wrong."""
    return _REQUEST.validate_python(data)


def request_to_json(request: SpliceRequest) -> dict:
    """The request's JSON form (plain lists and floats), canonical: the same request, the same dict."""
    return _REQUEST.dump_python(request, mode="json")


_VEC3 = TypeAdapter(Vec3)


def parse_target(value: Any, what: str = "target") -> tuple[float, float, float]:
    """A world point from any three numbers (e.g. a mid-stream update), or RequestError."""
    try:
        return _VEC3.validate_python(value)
    except ValidationError:
        raise RequestError(
            f"{what} must be three finite numbers within {COORDINATE_LIMIT_M:g} m, got {value!r}"
        ) from None


# -- limits ----------------------------------------------------------------------------------------


@plain_dataclass(frozen=True)
class Limits:
    """What a server accepts. Defaults are the library's; the server's settings override them."""

    max_duration_s: float = 60.0
    min_height_m: float = 0.5
    max_height_m: float = 2.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_duration_s) and self.max_duration_s > 0):
            raise ValueError(f"max_duration_s must be positive, got {self.max_duration_s}")
        if not 0 < self.min_height_m <= self.max_height_m < math.inf:
            raise ValueError(f"need 0 < min_height_m <= max_height_m, got {self.min_height_m}, {self.max_height_m}")

    def check_height(self, height_m: float) -> float:
        if not (math.isfinite(height_m) and self.min_height_m <= height_m <= self.max_height_m):
            raise RequestError(
                f"height_m must be in [{self.min_height_m:g}, {self.max_height_m:g}] m, got {height_m}",
                code="height_out_of_range",
                details={"min_height_m": self.min_height_m, "max_height_m": self.max_height_m},
            )
        return float(height_m)

    def check_duration(self, duration_s: float) -> float:
        if not duration_s <= self.max_duration_s:
            raise RequestError(
                f"duration_s {duration_s} exceeds this server's limit of {self.max_duration_s:g} s",
                code="duration_too_long",
                details={"max_duration_s": self.max_duration_s},
            )
        return float(duration_s)


def check_request(request: SpliceRequest, limits: Limits) -> SpliceRequest:
    """The request, or the error of the first limit it exceeds (times must fall inside the clip)."""
    if not isinstance(request, SpliceRequest):
        raise RequestError(f"expected a SpliceRequest, got {type(request).__name__}")
    limits.check_duration(request.duration_s)
    limits.check_height(request.character.height_m)
    for hand in HANDS:
        task = request.task(hand)
        if task is None:
            continue
        for name in ("contact_time_s", "start_time_s", "hold_s"):
            value = getattr(task, name)
            if value is not None and value > request.duration_s:
                raise RequestError(f"{hand} {name} must be in [0, {request.duration_s}] s, got {value}")
    return request
