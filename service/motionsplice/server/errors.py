"""HTTP error mapping: every error leaves as ``{"error": {"code", "message", "details"}}``."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from motionsplice.errors import MotionspliceError, RequestError, UnreachableTargetError

log = logging.getLogger("motionsplice.server")


class ApiError(Exception):
    """An error the web layer raises on purpose, with its HTTP status."""

    def __init__(self, status: int, code: str, message: str, details: Any = None, headers=None):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.details = details
        self.headers = headers


def error_payload(code: str, message: str, details: Any = None) -> dict:
    return {"error": {"code": code, "message": message, "details": details}}


def error_response(status: int, code: str, message: str, details: Any = None, headers=None) -> JSONResponse:
    return JSONResponse(error_payload(code, message, details), status_code=status, headers=headers)


def library_error_status(exc: MotionspliceError) -> tuple[int, str, Any]:
    """(HTTP status, code, details) of a library error; shared with the websocket layer."""
    if isinstance(exc, UnreachableTargetError):
        details = {
            "hand": exc.hand,
            "target": [float(v) for v in exc.target],
            "nearest": [float(v) for v in exc.nearest],
            "distance_m": float(exc.distance_m),
        }
        return 422, exc.code, details
    if isinstance(exc, RequestError):
        return 422, getattr(exc, "code", "invalid_request"), None
    return 500, getattr(exc, "code", "internal_error"), None


def _json_safe(value: Any) -> Any:
    # Validation errors echo the input, which may hold NaN/inf: JSON cannot carry those.
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else str(value)
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, str | int | bool) or value is None:
        return value
    return str(value)


def validation_details(errors: list[dict]) -> list[dict]:
    return [
        {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
        | ({"input": _json_safe(e["input"])} if "input" in e else {})
        for e in errors
    ]


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        return error_response(exc.status, exc.code, exc.message, exc.details, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = exc.errors()
        if any(e.get("type") == "json_invalid" for e in errors):
            return error_response(400, "invalid_json", "request body is not valid JSON", validation_details(errors))
        return error_response(422, "validation_error", "request failed validation", validation_details(errors))

    @app.exception_handler(MotionspliceError)
    async def _library(request: Request, exc: MotionspliceError):
        status, code, details = library_error_status(exc)
        if status >= 500:
            log.exception("library error", exc_info=exc)
        return error_response(status, code, str(exc), details)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed", 413: "body_too_large"}.get(exc.status_code, "http_error")
        return error_response(exc.status_code, code, str(exc.detail), None, getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        log.exception("unhandled error", exc_info=exc)
        return error_response(500, "internal_error", "internal server error")
