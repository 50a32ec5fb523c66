"""One exception family for everything the client can raise.

Every error carries the server's machine-readable ``code`` and human ``message`` when the
server sent one (REST bodies are ``{"error": {"code", "message", "details"}}``; websocket
errors are ``{"type": "error", "code", "message"}`` followed by a close code).
"""

from __future__ import annotations

from typing import Any


class SpliceClientError(Exception):
    """Base of every client error.

    code:       the server's error code (e.g. "unknown_clip"), or a client-side code
                ("transport", "timeout", "protocol", "connection_lost")
    message:    human-readable explanation
    details:    extra data the server attached (dict), else {}
    status:     HTTP status for REST errors, else None
    close_code: websocket close code for stream errors, else None
    """

    def __init__(
        self,
        message: str,
        code: str = "error",
        details: Any = None,
        status: int | None = None,
        close_code: int | None = None,
    ):
        super().__init__(message)
        self.message = message
        self.code = code
        self.details = details if details is not None else {}
        self.status = status
        self.close_code = close_code

    def __str__(self) -> str:
        where = []
        if self.status is not None:
            where.append(f"HTTP {self.status}")
        if self.close_code is not None:
            where.append(f"close {self.close_code}")
        prefix = f"[{self.code}{', ' + ', '.join(where) if where else ''}] "
        return prefix + self.message


class InvalidInputError(SpliceClientError, ValueError):
    """The caller passed something the client can tell is wrong before sending it."""

    def __init__(self, message: str):
        super().__init__(message, code="invalid_input")


# --- REST -------------------------------------------------------------------------------


class ApiError(SpliceClientError):
    """The server answered a REST call with a 4xx/5xx status."""


class InvalidRequestError(ApiError):
    """400 / 422: the request was malformed or out of bounds."""


class UnreachableTargetError(InvalidRequestError):
    """A hand target lies outside the action's reachable space (on_unreachable="error")."""


class AuthError(ApiError):
    """401 / 403: missing or wrong API key."""


class NotFoundError(ApiError):
    """404: unknown clip, action, hand or splice id."""


class PayloadTooLargeError(ApiError):
    """413: request body over the server's limit."""


class RateLimitedError(ApiError):
    """429: too many requests; ``retry_after_s`` says how long the server asked to wait."""

    retry_after_s: float | None = None


class ServerError(ApiError):
    """5xx: the server failed (retried automatically for idempotent calls)."""


class UnavailableError(ServerError):
    """503: not ready yet (databases loading) or overloaded."""


# --- transport ----------------------------------------------------------------------------


class TransportError(SpliceClientError):
    """The server could not be reached or the connection broke."""


class RequestTimeoutError(TransportError):
    """No answer within the configured timeout."""


# --- websocket stream ---------------------------------------------------------------------


class StreamError(SpliceClientError):
    """The stream ended with an error message and/or a non-normal close code."""


class StreamRejectedError(StreamError):
    """1003 / 1008 / 1009: the server refused a message (bad data, policy, auth, size)."""


class StreamBusyError(StreamError):
    """1013: server full, or this client read too slowly."""


class StreamProtocolError(StreamError):
    """The server sent something the client cannot interpret."""


class ConnectionLostError(StreamError):
    """The connection dropped before the end message (and resume was off or exhausted)."""


def api_error_from_response(status: int, body: Any, retry_after: str | None = None) -> ApiError:
    """Map a REST error response to the matching exception class."""
    code, message, details = "http_error", f"HTTP {status}", {}
    if isinstance(body, dict):
        err = body.get("error")
        if isinstance(err, dict):
            code = str(err.get("code", code))
            message = str(err.get("message", message))
            details = err.get("details") or {}
        elif "detail" in body:  # FastAPI's default shape, should the server ever leak it
            message = str(body["detail"])
    elif isinstance(body, str) and body.strip():
        message = body.strip()[:500]
    cls: type[ApiError]
    if "unreachable" in code:
        cls = UnreachableTargetError
    elif status in (400, 422):
        cls = InvalidRequestError
    elif status in (401, 403):
        cls = AuthError
    elif status == 404:
        cls = NotFoundError
    elif status == 413:
        cls = PayloadTooLargeError
    elif status == 429:
        cls = RateLimitedError
    elif status == 503:
        cls = UnavailableError
    elif status >= 500:
        cls = ServerError
    else:
        cls = ApiError
    exc = cls(message, code=code, details=details, status=status)
    if isinstance(exc, RateLimitedError) and retry_after:
        try:
            exc.retry_after_s = float(retry_after)
        except ValueError:
            exc.retry_after_s = None
    return exc


def stream_error_from_close(
    close_code: int | None, reason: str = "", code: str | None = None, message: str | None = None
) -> StreamError:
    """Map a websocket error message and/or close code to the matching exception class."""
    text = message or reason or f"websocket closed with code {close_code}"
    if close_code in (1003, 1008, 1009):
        cls: type[StreamError] = StreamRejectedError
    elif close_code == 1013:
        cls = StreamBusyError
    elif close_code in (None, 1006) and code is None:
        cls = ConnectionLostError
    else:
        cls = StreamError
    default_code = {
        1003: "unsupported_data",
        1008: "policy_violation",
        1009: "message_too_big",
        1011: "internal_error",
        1013: "try_again_later",
        1006: "connection_lost",
    }.get(close_code or 1006, "stream_error")
    return cls(text, code=code or default_code, close_code=close_code)
