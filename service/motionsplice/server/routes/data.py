"""What the database offers: the skeleton, the clips, and each hand's action space."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request

from motionsplice.method.request import Character

from ..errors import ServiceError
from ..models import ActionSpaceResponse, ClipsResponse, ErrorResponse, Hand, SkeletonResponse
from ..state import Client, LoadedBackend, State
from .common import API_DEPENDENCIES, API_PREFIX, ERRORS, unless_client_leaves

router = APIRouter(prefix=API_PREFIX, dependencies=API_DEPENDENCIES, responses=ERRORS, tags=["data"])

# Bounds come from the server's limits (checked below, 422 height_out_of_range), not the schema.
Height = Annotated[float, Query(allow_inf_nan=False, description="Character height, m (the server's limits bound it)")]
DEFAULT_HEIGHT_M = Character().height_m


@router.get("/skeleton", response_model=SkeletonResponse)
async def get_skeleton(state: State, backend: LoadedBackend, height: Height = DEFAULT_HEIGHT_M) -> dict:
    """Joints (name, parent index, offset in metres, body layer) and rest pose at a height."""
    return backend.skeleton_json(backend.skeleton_at(state.limits.check_height(height)))


@router.get("/clips", response_model=ClipsResponse)
async def get_clips(backend: LoadedBackend) -> dict:
    """Locomotion clips (id, duration, speed, fps) and per-hand actions (id, kind, examples)."""
    return backend.clips_json()


@router.get(
    "/action-spaces/{hand}",
    response_model=ActionSpaceResponse,
    responses={404: {"model": ErrorResponse, "description": "Unknown action for this hand"}},
)
async def get_action_space(
    hand: Hand,
    http: Request,
    state: State,
    client: Client,
    backend: LoadedBackend,
    height: Height = DEFAULT_HEIGHT_M,
    action: Annotated[str, Query(min_length=1, max_length=64)] = "reach",
    locomotion: Annotated[str | None, Query(min_length=1, max_length=64, description="the splice's locomotion")] = None,
    other_action: Annotated[
        str | None, Query(min_length=1, max_length=64, description="what the other hand does in the splice")
    ] = None,
) -> dict:
    """The hand's goal hull in the character frame (+Z forward, +X left, Y up), metres.

    Without `locomotion`: the examples' own effector apexes (the database's action space).
    With it (and the other hand's action, and the height): exactly the hull a splice with that
    context tests a target against at contact; a target inside it is reached."""
    height = state.limits.check_height(height)
    if locomotion is not None and not backend.has_locomotion(locomotion):
        known = sorted(backend.db.locomotion)
        raise ServiceError("unknown_locomotion", f"no locomotion {locomotion!r}", status=404, details={"known": known})
    other = "right" if hand.value == "left" else "left"
    for side, name in ((hand.value, action), (other, other_action)):
        if name is not None and not backend.has_action(side, name):
            known = sorted(backend.db.actions.get(side, {}))
            raise ServiceError(
                "unknown_action", f"no {side}-hand action {name!r}", status=404, details={"known": known}
            )
    if other_action is not None and locomotion is None:
        raise ServiceError(
            "invalid_request", "other_action needs a locomotion: it shapes the splice's hull", status=422
        )
    computing = state.compute(
        "action_space", client, backend.action_space, hand.value, action, height, locomotion, other_action
    )
    space = await unless_client_leaves(http, computing)
    body = {**space.to_dict(), "action": action, "height_m": height}
    if locomotion is not None:
        body["locomotion"] = locomotion
    if other_action is not None:
        body["other_action"] = other_action
    return body
