"""What the /v1 routers share: the API key dependency and the documented error answers."""

from __future__ import annotations

from fastapi import Depends

from ..models import ErrorResponse
from ..security import require_api_key

ERRORS = {
    400: {"model": ErrorResponse, "description": "Malformed request (e.g. body is not JSON)"},
    401: {"model": ErrorResponse, "description": "Missing or wrong API key"},
    413: {"model": ErrorResponse, "description": "Request body too large"},
    422: {"model": ErrorResponse, "description": "Invalid request, unknown clip/action, unreachable target"},
    429: {
        "model": ErrorResponse,
        "description": "Rate limit or this client's compute share exceeded (see Retry-After)",
    },
    503: {"model": ErrorResponse, "description": "Databases still loading, or the compute queue is full (Retry-After)"},
}
NOT_FOUND = {"model": ErrorResponse, "description": "Unknown or tampered id"}

API_PREFIX = "/v1"
API_DEPENDENCIES = [Depends(require_api_key)]
