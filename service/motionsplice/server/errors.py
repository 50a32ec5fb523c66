"""Errors of the web layer, and the one map from an error to its HTTP status and close code.

Every error leaves REST as ``{"error": {"code", "message", "details"}}`` with an HTTP status,
and a websocket as ``{"type": "error", "code", "message", "details"?}`` then a close code.
`ServiceError` carries both, so a condition that both sides report (not ready, unauthorized,
rate limited, a library error) is described once; `service_error` turns a library error into
one (`LIBRARY_ERRORS`). REST handlers and the stream read the same objects.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from motionsplice.errors import MotionspliceError, RequestError

log = logging.getLogger("motionsplice.server")

# Websocket close codes (RFC 6455 Sec. 7.4.1) the server uses; docs/protocol.md lists when.
CLOSE_NORMAL = 1000
CLOSE_UNSUPPORTED = 1003
CLOSE_POLICY = 1008
CLOSE_TOO_BIG = 1009
CLOSE_INTERNAL = 1011
CLOSE_RESTART = 1012  # sent by uvicorn when the server shuts down
CLOSE_TRY_AGAIN = 1013

# Library error class -> (HTTP status, close code); the most specific class listed wins.
LIBRARY_ERRORS: dict[type[MotionspliceError], tuple[int, int]] = {
    RequestError: (422, CLOSE_POLICY),  # a request the library cannot honour: the client's to fix
    MotionspliceError: (500, CLOSE_INTERNAL),  # anything else the library raised: our bug
}


class ServiceError(Exception):
    """An error the service reports on purpose: code, message, HTTP status and close code.

    status is used when it ends a REST request, close_code when it ends a stream.
    """

    def __init__(
        self,
        code: str,
        message: str,
        *,
        status: int = 422,
        close_code: int = CLOSE_POLICY,
        details: Any = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = status
        self.close_code = close_code
        self.details = details
        self.headers = headers

    @property
    def is_server_fault(self) -> bool:
        return self.status >= 500 and self.status != 503


def service_error(exc: MotionspliceError) -> ServiceError:
    """The library error as the service reports it (status and close code from LIBRARY_ERRORS)."""
    for cls in type(exc).__mro__:
        if cls in LIBRARY_ERRORS:
            status, close_code = LIBRARY_ERRORS[cls]
            break
    else:  # pragma: no cover - MotionspliceError is in the table
        status, close_code = 500, CLOSE_INTERNAL
    return ServiceError(
        getattr(exc, "code", "internal_error"),
        str(exc),
        status=status,
        close_code=close_code,
        details=getattr(exc, "details", None),
    )


# -- the conditions both REST and streams report ------------------------------------------------
def not_ready() -> ServiceError:
    return ServiceError(
        "not_ready", "databases are still loading", status=503, close_code=CLOSE_TRY_AGAIN, headers={"Retry-After": "1"}
    )


def load_failed(reason: str) -> ServiceError:
    return ServiceError("load_failed", f"database failed to load: {reason}", status=503, close_code=CLOSE_TRY_AGAIN)


def unauthorized(message: str) -> ServiceError:
    return ServiceError(
        "unauthorized", message, status=401, close_code=CLOSE_POLICY, headers={"WWW-Authenticate": "Bearer"}
    )


def rate_limited(wait_s: float) -> ServiceError:
    return ServiceError(
        "rate_limited",
        "too many requests",
        status=429,
        close_code=CLOSE_POLICY,
        details={"retry_after_s": round(wait_s, 3)},
        headers={"Retry-After": str(max(1, int(wait_s + 0.999)))},
    )


def body_too_large(limit: int) -> ServiceError:
    return ServiceError("body_too_large", f"request body exceeds {limit} bytes", status=413, close_code=CLOSE_TOO_BIG)


# -- REST ----------------------------------------------------------------------------------------
def error_payload(code: str, message: str, details: Any = None) -> dict:
    return {"error": {"code": code, "message": message, "details": details}}


def error_response(error: ServiceError) -> JSONResponse:
    return JSONResponse(
        error_payload(error.code, error.message, error.details), status_code=error.status, headers=error.headers
    )


def _text_safe(text: str) -> str:
    # A lone surrogate ("\ud800" in JSON) decodes to a str that UTF-8 cannot encode: escape it.
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _json_safe(value: Any) -> Any:
    # Validation errors echo the input, which may hold NaN/inf or lone surrogates: JSON cannot carry those.
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else str(value)
    if isinstance(value, dict):
        return {_text_safe(str(k)): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, str):
        return _text_safe(value)
    if isinstance(value, int | bool) or value is None:
        return value
    return _text_safe(str(value))


def validation_details(errors: list[dict] | tuple[dict, ...]) -> list[dict]:
    return [
        {"loc": _json_safe(list(e.get("loc", ()))), "msg": _text_safe(e.get("msg", "")), "type": e.get("type", "")}
        | ({"input": _json_safe(e["input"])} if "input" in e else {})
        for e in errors
    ]


def _body_is_not_json(errors: list[dict] | tuple[dict, ...]) -> bool:
    """A body JSON could not parse, or one not sent as JSON (FastAPI then hands the route raw bytes)."""
    return any(
        e.get("type") == "json_invalid" or (tuple(e.get("loc", ())) == ("body",) and isinstance(e.get("input"), bytes))
        for e in errors
    )


def install_error_handlers(app: FastAPI) -> None:
    """Every error leaves the REST API in the one error shape."""

    @app.exception_handler(ServiceError)
    async def _service(request: Request, exc: ServiceError) -> JSONResponse:
        return error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        details = validation_details(errors)
        if _body_is_not_json(errors):
            message = "request body is not valid JSON (send it as Content-Type: application/json)"
            return error_response(ServiceError("invalid_json", message, status=400, details=details))
        return error_response(ServiceError("validation_error", "request failed validation", details=details))

    @app.exception_handler(MotionspliceError)
    async def _library(request: Request, exc: MotionspliceError) -> JSONResponse:
        error = service_error(exc)
        if error.is_server_fault:
            log.exception("library error", exc_info=exc)
        return error_response(error)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # Starlette's 400 is a body it could not parse (e.g. JSON nested past Python's recursion limit).
        codes = {
            400: "invalid_json",
            404: "not_found",
            405: "method_not_allowed",
            408: "body_timeout",
            413: "body_too_large",
        }
        code = codes.get(exc.status_code, "http_error")
        return error_response(ServiceError(code, str(exc.detail), status=exc.status_code, headers=exc.headers))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", exc_info=exc)
        return error_response(ServiceError("internal_error", "internal server error", status=500))
