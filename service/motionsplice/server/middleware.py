"""Pure-ASGI middlewares, one job each (pure ASGI: streaming bodies are never buffered).

Order of the whole stack, outermost first (`install_middleware`; Starlette adds its own two
around ours, so ours always run after its error page and before its exception handlers):

    ServerErrorMiddleware   Starlette: a 500 for anything unhandled
    RequestIdMiddleware     X-Request-ID in (if sane) or made up; on every response and log line
    AccessLogMiddleware     one log line and the route metrics per request, rejections included
    CORSMiddleware          only with MOTIONSPLICE_CORS_ORIGINS; before the limits, so a 429/413
                            still carries CORS headers a browser can read
    RateLimitMiddleware     per-address token bucket on /v1 (429 with Retry-After); requests
                            without the API key spend a bucket of their own
    BodySizeLimitMiddleware 413 over MOTIONSPLICE_MAX_BODY_BYTES, by Content-Length or while reading
    ExceptionMiddleware     Starlette: our error handlers (server/errors.py)
    router                  the routes (server/routes/)

Websocket connections pass through untouched: the stream checks its own key, rate and sizes.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
import uuid

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import body_too_large, error_response, rate_limited
from .logging import request_id_var
from .metrics import Metrics
from .security import RateLimiter, bucket_key, client_key, request_authorized
from .state import ServiceState

log = logging.getLogger("motionsplice.server")

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == name:
            return value.decode("latin-1")
    return None


class RequestIdMiddleware:
    """Takes the client's X-Request-ID when it is sane, else makes one; echoes it on the response."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        given = _header(scope, b"x-request-id") or ""
        request_id = given if _REQUEST_ID.match(given) else uuid.uuid4().hex[:16]
        token = request_id_var.set(request_id)

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), (b"x-request-id", request_id.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            request_id_var.reset(token)


class AccessLogMiddleware:
    """One structured log line and the per-route-template metrics for each request."""

    def __init__(self, app: ASGIApp, metrics: Metrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = time.perf_counter()
        status = 500  # if the app fails before answering, ServerErrorMiddleware sends a 500

        async def send_noting_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_noting_status)
        except asyncio.CancelledError:
            # Still running when the shutdown grace ended: uvicorn drops the connection. Ending the
            # task here keeps a traceback per request out of the log.
            status = 499  # nginx's "closed before the answer"
        finally:
            elapsed = time.perf_counter() - started
            # the route template (/v1/splices/{splice_id}), never the path: bounded label values
            template = getattr(scope.get("route"), "path", None) or "unmatched"
            labels = (template, scope["method"], str(status))
            self.metrics.http_requests.labels(*labels).inc()
            self.metrics.http_latency.labels(*labels).observe(elapsed)
            log.info(
                "request",
                extra={
                    "method": scope["method"],
                    "route": template,
                    "status": status,
                    "duration_ms": round(elapsed * 1000, 2),
                    "client": client_key(scope),
                },
            )


class RateLimitMiddleware:
    """429 for a client over its token bucket on /v1 (probes and metrics are never limited).

    Requests without the API key spend a bucket of their own (`bucket_key`); the route's
    dependency answers them 401."""

    def __init__(self, app: ASGIApp, limiter: RateLimiter, api_key: str | None, prefix: str = "/v1/"):
        self.app = app
        self.limiter = limiter
        self.api_key = api_key
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"].startswith(self.prefix):
            authenticated = request_authorized(self.api_key, Headers(scope=scope))
            wait_s = self.limiter.allow(bucket_key(scope, authenticated))
            if wait_s > 0:
                return await error_response(rate_limited(wait_s))(scope, receive, send)
        await self.app(scope, receive, send)


class BodyTooLarge(StarletteHTTPException):
    """Raised while reading a body without (or with a lying) Content-Length; the app's 413 handler answers."""

    def __init__(self, limit: int):
        super().__init__(413, body_too_large(limit).message)


class BodyTimedOut(StarletteHTTPException):
    """Raised when a body's next part does not arrive in time; the app's handler answers 408."""

    def __init__(self, timeout_s: float):
        # the rest of the body may still come: it cannot be told from a next request, so close
        message = f"the request body stalled: nothing received for {timeout_s:g} s"
        super().__init__(408, message, headers={"Connection": "close"})


class BodySizeLimitMiddleware:
    """413 for bodies over the limit: at once by Content-Length, else as soon as the reading passes
    it; 408 when the body stalls for `timeout_s` (a client trickling a body holds a connection)."""

    def __init__(self, app: ASGIApp, max_bytes: int, timeout_s: float = 0.0):
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = _header(scope, b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await error_response(body_too_large(self.max_bytes))(scope, receive, send)
        seen = 0
        body_done = False

        async def receive_limited() -> Message:
            nonlocal seen, body_done
            if body_done or not self.timeout_s:
                message = await receive()  # after the body: waiting for the client to leave is not a stall
            else:
                try:
                    message = await asyncio.wait_for(receive(), self.timeout_s)
                except TimeoutError:
                    raise BodyTimedOut(self.timeout_s) from None
            if message["type"] == "http.request":
                body_done = not message.get("more_body", False)
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        await self.app(scope, receive_limited, send)


def install_middleware(app: FastAPI, state: ServiceState) -> None:
    """Add ours in the order of the module docstring (add_middleware puts each outside the previous)."""
    settings = state.settings
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes, timeout_s=settings.body_timeout_s)
    app.add_middleware(RateLimitMiddleware, limiter=state.rate, api_key=settings.api_key)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type", "X-Request-ID"],
        )
    app.add_middleware(AccessLogMiddleware, metrics=state.metrics)
    app.add_middleware(RequestIdMiddleware)
