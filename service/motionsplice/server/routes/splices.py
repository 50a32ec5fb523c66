"""Splices over REST: POST one, GET it again by its self-describing id, or as a BVH file."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import ValidationError

from motionsplice.method.request import SpliceRequest, request_from_json

from ..errors import ServiceError
from ..frames import bvh_bytes, jsonable, splice_json_with_frames
from ..models import SpliceResponse
from ..splice_ids import InvalidSpliceId, decode_id
from ..state import Client, LoadedBackend, ServiceState, State
from .common import API_DEPENDENCIES, API_PREFIX, ERRORS, NOT_FOUND, unless_client_leaves

router = APIRouter(prefix=API_PREFIX, dependencies=API_DEPENDENCIES, responses=ERRORS, tags=["splices"])

Include = Annotated[str | None, Query(pattern="^frames$", description="'frames' adds the frames")]
SPLICE_LINKS = {
    "GetSplice": {"operationId": "get_splice", "parameters": {"splice_id": "$response.body#/id"}},
    "GetSpliceBvh": {"operationId": "get_splice_bvh", "parameters": {"splice_id": "$response.body#/id"}},
}


async def _splice_answer(
    http: Request, state: ServiceState, client: str, request: SpliceRequest, splice_id: str, frames: bool
) -> Response:
    result = await unless_client_leaves(http, state.cached_splice(request, client))
    body = {"id": splice_id, "report": result.report}
    if not frames:
        return JSONResponse(jsonable(body))
    # Frames are megabytes of JSON for long clips: encoded in a compute worker, sent in chunks
    # (each released once written, so a slow reader does not hold the whole body twice).
    formatting = state.compute("format", client, splice_json_with_frames, jsonable(body), result.clip)
    chunks = await unless_client_leaves(http, formatting)
    return StreamingResponse(_released_as_sent(chunks), media_type="application/json")


async def _released_as_sent(chunks: list[bytes]) -> AsyncIterator[bytes]:
    chunks.reverse()
    while chunks:
        yield chunks.pop()


def _request_of(state: ServiceState, splice_id: str) -> SpliceRequest:
    """The request an id carries, if the id is genuine and made against this database."""
    try:
        payload = decode_id(splice_id, state.settings.id_secret)
    except InvalidSpliceId as e:
        raise ServiceError("splice_not_found", f"no such splice ({e})", status=404) from None
    if payload.get("db") != state.require_backend().name:
        raise ServiceError("splice_not_found", "the splice was made against another database", status=404)
    try:
        return request_from_json(payload.get("request"))
    except ValidationError:
        raise ServiceError("splice_not_found", "the id's request no longer validates", status=404) from None


@router.post("/splices", response_model=SpliceResponse, responses={200: {"links": SPLICE_LINKS}})
async def create_splice(
    request: SpliceRequest,
    http: Request,
    state: State,
    client: Client,
    backend: LoadedBackend,
    include: Include = None,
) -> Response:
    """Splice once; the answer carries an id that GET /v1/splices/{id} serves again."""
    return await _splice_answer(http, state, client, request, state.splice_id(request), include == "frames")


@router.get(
    "/splices/{splice_id}.bvh",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}, "description": "BVH file"}, 404: NOT_FOUND},
)
async def get_splice_bvh(
    splice_id: str, http: Request, state: State, client: Client, backend: LoadedBackend
) -> Response:
    """The splice as a BVH file (metres, Y up) to download."""
    result = await unless_client_leaves(http, state.cached_splice(_request_of(state, splice_id), client))
    data = await unless_client_leaves(http, state.compute("format", client, bvh_bytes, result.clip))
    return Response(
        data,
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="splice-{splice_id[-8:]}.bvh"'},
    )


@router.get("/splices/{splice_id}", response_model=SpliceResponse, responses={404: NOT_FOUND})
async def get_splice(
    splice_id: str, http: Request, state: State, client: Client, backend: LoadedBackend, include: Include = None
) -> Response:
    """A splice again by id: from the cache, else recomputed (splices are deterministic)."""
    request = _request_of(state, splice_id)
    return await _splice_answer(http, state, client, request, splice_id, include == "frames")
