"""The FastAPI app: `create_app(settings)` and its lifespan.

The lifespan starts loading the database(s) and building the `Splicer` (every action space,
alignment and weight precomputed) in a worker thread; /healthz answers at once, /readyz and
the /v1 API answer 503 until that is done. The web layer holds no maths: it validates,
calls `Backend`, and formats.
"""

import asyncio
import hmac
import json
import logging
import os
import re
import signal
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Query, WebSocket
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.exceptions import HTTPException as StarletteHTTPException

from .backend import Backend, BackendLoader, FrameData, bvh_bytes, jsonable, load_backend
from .errors import ApiError, error_payload, install_error_handlers
from .logging import request_id_var
from .metrics import Metrics
from .models import (
    ActionSpaceResponse,
    ClipsResponse,
    ErrorResponse,
    Hand,
    SkeletonResponse,
    SpliceRequestModel,
    SpliceResponse,
    StartMessage,
    Status,
    StopMessage,
    UpdateMessage,
)
from .settings import Settings
from .splice_ids import BoundedCache, InvalidSpliceId, decode_id, encode_id

log = logging.getLogger("motionsplice.server")

# Frames held by the splice cache across entries (~60 s of 60 fps motion x 16).
CACHE_MAX_FRAMES = 60_000
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")

ERRORS = {
    400: {"model": ErrorResponse, "description": "Malformed request (e.g. body is not JSON)"},
    401: {"model": ErrorResponse, "description": "Missing or wrong API key"},
    413: {"model": ErrorResponse, "description": "Request body too large"},
    422: {"model": ErrorResponse, "description": "Invalid request, unknown clip/action, unreachable target"},
    429: {"model": ErrorResponse, "description": "Rate limit exceeded (see Retry-After)"},
    503: {"model": ErrorResponse, "description": "Databases still loading"},
}


class ServiceState:
    """Everything the app holds between requests."""

    def __init__(self, settings: Settings, loader: BackendLoader):
        self.settings = settings
        self.loader = loader
        self.metrics = Metrics()
        self.backend: Backend | None = None
        self.load_error: str | None = None
        self.executor: ThreadPoolExecutor | None = None
        self.cache = BoundedCache(settings.splice_cache_size, CACHE_MAX_FRAMES)
        self.rate = RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst)
        self.active_streams = 0

    def require_backend(self) -> Backend:
        if self.backend is None:
            if self.load_error:
                raise ApiError(503, "load_failed", f"database failed to load: {self.load_error}")
            raise ApiError(503, "not_ready", "databases are still loading", headers={"Retry-After": "1"})
        return self.backend

    async def compute(self, kind: str, fn, *args):
        """Run a splice computation on the compute threads, never on the event loop."""
        started = time.perf_counter()
        try:
            return await asyncio.get_running_loop().run_in_executor(self.executor, fn, *args)
        finally:
            self.metrics.splice_compute.labels(kind).observe(time.perf_counter() - started)

    def splice_id(self, request_model: SpliceRequestModel) -> str:
        backend = self.require_backend()
        payload = {"db": backend.name, "request": request_model.model_dump(mode="json")}
        return encode_id(payload, self.settings.id_secret)

    async def cached_splice(self, request_model: SpliceRequestModel, compute=None):
        """The splice of a request: from the cache (splices are deterministic), else computed."""
        splice_id = self.splice_id(request_model)
        result = self.cache.get(splice_id)
        if result is None:
            backend = self.require_backend()
            result = await (compute or self.compute)("splice", backend.splice, request_model)
            self.cache.put(splice_id, result, int(result.clip.num_frames))
        return result


class RateLimiter:
    """Token bucket per client key; rate 0 disables it."""

    def __init__(self, rate_per_s: float, burst: int):
        self.rate = rate_per_s
        self.burst = float(burst)
        self._buckets: dict[str, tuple[float, float]] = {}

    def allow(self, key: str) -> float:
        """0 if allowed, else seconds until a token is available."""
        if self.rate <= 0:
            return 0.0
        now = time.monotonic()
        tokens, last = self._buckets.get(key, (self.burst, now))
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        if tokens >= 1.0:
            self._buckets[key] = (tokens - 1.0, now)
            if len(self._buckets) > 10_000:
                self._prune(now)
            return 0.0
        self._buckets[key] = (tokens, now)
        return (1.0 - tokens) / self.rate

    def _prune(self, now: float) -> None:
        # Forget clients whose bucket has refilled: they are indistinguishable from new ones.
        full = [k for k, (t, last) in self._buckets.items() if t + (now - last) * self.rate >= self.burst]
        for key in full:
            del self._buckets[key]


def client_key(scope) -> str:
    client = scope.get("client")
    return client[0] if client else "unknown"


def bearer_token(headers, query_token: str | None = None) -> str | None:
    auth = headers.get("authorization") or ""
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return query_token


def key_matches(expected: str, given: str | None) -> bool:
    return given is not None and hmac.compare_digest(expected.encode(), given.encode())


# -- middleware (pure ASGI: no buffering of streaming bodies) -------------------------------------
class BodyTooLarge(StarletteHTTPException):
    def __init__(self, limit: int):
        super().__init__(413, f"request body exceeds {limit} bytes")


class ObservabilityMiddleware:
    """Request id, per-route metrics, one structured log line per request, and body/rate limits."""

    def __init__(self, app, state: ServiceState):
        self.app = app
        self.state = state

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        state = self.state
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        given = headers.get("x-request-id", "")
        request_id = given if _REQUEST_ID.match(given) else uuid.uuid4().hex[:16]
        token = request_id_var.set(request_id)
        started = time.perf_counter()
        status_holder = {"status": 500}

        async def send_wrapper(message):
            if message["type"] == "http.response.start":
                status_holder["status"] = message["status"]
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], (b"x-request-id", request_id.encode())]
            await send(message)

        try:
            early = self._early_rejection(scope, headers)
            if early is not None:
                await early(scope, receive, send_wrapper)
            else:
                await self.app(scope, self._limited_receive(receive), send_wrapper)
        finally:
            elapsed = time.perf_counter() - started
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            status = status_holder["status"]
            state.metrics.http_requests.labels(template, scope["method"], str(status)).inc()
            state.metrics.http_latency.labels(template, scope["method"], str(status)).observe(elapsed)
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
            request_id_var.reset(token)

    def _early_rejection(self, scope, headers):
        settings = self.state.settings
        length = headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > settings.max_body_bytes:
            return JSONResponse(
                error_payload("body_too_large", f"request body exceeds {settings.max_body_bytes} bytes"), 413
            )
        if scope["path"].startswith("/v1/"):
            wait_s = self.state.rate.allow(client_key(scope))
            if wait_s > 0:
                return JSONResponse(
                    error_payload("rate_limited", "too many requests", {"retry_after_s": round(wait_s, 3)}),
                    429,
                    headers={"Retry-After": str(max(1, int(wait_s + 0.999)))},
                )
        return None

    def _limited_receive(self, receive):
        limit = self.state.settings.max_body_bytes
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return message

        return limited


# -- the app ----------------------------------------------------------------------------------
def create_app(settings: Settings | None = None, loader: BackendLoader | None = None) -> FastAPI:
    """The service. `loader(settings) -> Backend` defaults to the real databases + Splicer."""
    settings = settings or Settings()
    state = ServiceState(settings, loader or load_backend)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        state.executor = ThreadPoolExecutor(settings.compute_threads, thread_name_prefix="splice")
        loading = asyncio.create_task(_load(state))
        if not settings.load_in_background:
            # Several workers share one socket: a worker accepts connections only once it is ready.
            await asyncio.shield(loading)
            if state.backend is None:
                raise RuntimeError(f"database load failed: {state.load_error}")
        try:
            yield
        finally:
            loading.cancel()
            state.executor.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(
        title="motionsplice",
        version="0.1.0",
        description=(
            "Motion splicing of concurrent left/right upper-body actions onto locomotion. "
            "Y up, metres, seconds, quaternions (x, y, z, w); the character faces +Z, its left is +X. "
            "Websocket streaming at /v1/stream is described in docs/protocol.md."
        ),
        lifespan=lifespan,
        # operationId = the endpoint function's name (stable, readable, used by the links)
        generate_unique_id_function=lambda route: route.name,
    )
    app.state.service = state
    install_error_handlers(app)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type", "X-Request-ID"],
        )
    app.add_middleware(ObservabilityMiddleware, state=state)

    bearer = HTTPBearer(auto_error=False, description="MOTIONSPLICE_API_KEY, when the server sets one")

    def require_api_key(
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    ) -> None:
        if settings.api_key is None:
            return
        if credentials is None:
            raise ApiError(
                401,
                "unauthorized",
                "missing API key (Authorization: Bearer <key>)",
                headers={"WWW-Authenticate": "Bearer"},
            )
        if not key_matches(settings.api_key, credentials.credentials):
            raise ApiError(401, "unauthorized", "wrong API key", headers={"WWW-Authenticate": "Bearer"})

    def backend() -> Backend:
        return state.require_backend()

    # -- open endpoints ---------------------------------------------------------------------
    @app.get("/healthz", response_model=Status, tags=["ops"])
    async def healthz():
        """The process is alive (no auth)."""
        return {"status": "ok"}

    @app.get("/readyz", response_model=Status, responses={503: ERRORS[503]}, tags=["ops"])
    async def readyz():
        """The databases are loaded and every precomputation is done (no auth)."""
        state.require_backend()
        return {"status": "ready"}

    @app.get(
        "/metrics",
        tags=["ops"],
        response_class=Response,
        responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
    )
    async def metrics():
        """Prometheus metrics (no auth)."""
        return Response(state.metrics.render(), media_type=state.metrics.content_type)

    # -- the API -------------------------------------------------------------------------------
    api = APIRouter(prefix="/v1", dependencies=[Depends(require_api_key)], responses=ERRORS)
    Height = Annotated[float, Query(ge=0.5, le=2.5, allow_inf_nan=False, description="Character height, m")]

    @api.get("/skeleton", response_model=SkeletonResponse, tags=["data"])
    async def get_skeleton(b: Annotated[Backend, Depends(backend)], height: Height = 1.75):
        """Joints (name, parent index, offset in metres, body layer) and rest pose at a height."""
        return b.skeleton_json(b.skeleton_at(height))

    @api.get("/clips", response_model=ClipsResponse, tags=["data"])
    async def get_clips(b: Annotated[Backend, Depends(backend)]):
        """Locomotion clips (id, duration, speed, fps) and per-hand actions (id, kind, examples)."""
        return b.clips_json()

    @api.get(
        "/action-spaces/{hand}",
        response_model=ActionSpaceResponse,
        tags=["data"],
        responses={404: {"model": ErrorResponse, "description": "Unknown action for this hand"}},
    )
    async def get_action_space(
        hand: Hand,
        b: Annotated[Backend, Depends(backend)],
        height: Height = 1.75,
        action: Annotated[str, Query(min_length=1, max_length=64)] = "reach",
        locomotion: Annotated[
            str | None, Query(min_length=1, max_length=64, description="hull aligned to this locomotion")
        ] = None,
    ):
        """The hand's goal hull in the character frame (+Z forward, +X left, Y up), metres.

        Without `locomotion`: the examples' own apex positions (the database's action space).
        With it: the hull the splicer tests reachability against on that locomotion."""
        if locomotion is not None and locomotion not in b.db.locomotion:
            raise ApiError(
                404, "unknown_locomotion", f"no locomotion {locomotion!r}", {"known": sorted(b.db.locomotion)}
            )
        try:
            space = await state.compute("action_space", b.action_space, hand.value, action, height, locomotion)
        except KeyError:
            raise ApiError(
                404,
                "unknown_action",
                f"no {hand.value}-hand action {action!r}",
                {"known": sorted(b.db.actions.get(hand.value, {}))},
            ) from None
        body = {**space.to_dict(), "action": action, "height_m": float(height)}
        if locomotion is not None:
            body["locomotion"] = locomotion
        return body

    async def _splice_payload(request_model: SpliceRequestModel, splice_id: str, include_frames: bool) -> Response:
        result = await state.cached_splice(request_model)
        body = {"id": splice_id, "report": result.report}
        if not include_frames:
            return JSONResponse(jsonable(body))
        # Frames are megabytes of JSON for long clips: build and serialise them off the event loop.
        content = await state.compute("format", _splice_json_with_frames, body, result.clip)
        return Response(content, media_type="application/json")

    def _check_limits(request_model: SpliceRequestModel) -> None:
        if request_model.duration_s > settings.max_duration_s:
            raise ApiError(
                422,
                "duration_too_long",
                f"duration_s {request_model.duration_s} exceeds this server's limit of {settings.max_duration_s} s",
                {"max_duration_s": settings.max_duration_s},
            )

    Include = Annotated[str | None, Query(pattern="^frames$", description="'frames' adds the frames")]

    @api.post(
        "/splices",
        response_model=SpliceResponse,
        tags=["splices"],
        responses={
            200: {
                "links": {
                    "GetSplice": {"operationId": "get_splice", "parameters": {"splice_id": "$response.body#/id"}},
                    "GetSpliceBvh": {
                        "operationId": "get_splice_bvh",
                        "parameters": {"splice_id": "$response.body#/id"},
                    },
                }
            }
        },
    )
    async def create_splice(
        request_model: SpliceRequestModel, b: Annotated[Backend, Depends(backend)], include: Include = None
    ):
        """Splice once; the answer carries an id that GET /v1/splices/{id} serves again."""
        _check_limits(request_model)
        splice_id = state.splice_id(request_model)
        return await _splice_payload(request_model, splice_id, include == "frames")

    def _request_of(b: Backend, splice_id: str) -> SpliceRequestModel:
        try:
            payload = decode_id(splice_id, settings.id_secret)
        except InvalidSpliceId as e:
            raise ApiError(404, "splice_not_found", f"no such splice ({e})") from None
        if payload.get("db") != b.name:
            raise ApiError(404, "splice_not_found", "the splice was made against another database")
        try:
            return SpliceRequestModel.model_validate(payload.get("request"))
        except ValueError:
            raise ApiError(404, "splice_not_found", "the id's request no longer validates") from None

    @api.get(
        "/splices/{splice_id}.bvh",
        tags=["splices"],
        response_class=Response,
        responses={
            200: {"content": {"application/octet-stream": {}}, "description": "BVH file"},
            404: {"model": ErrorResponse, "description": "Unknown or tampered id"},
        },
    )
    async def get_splice_bvh(splice_id: str, b: Annotated[Backend, Depends(backend)]):
        """The splice as a BVH file (metres, Y up) to download."""
        request_model = _request_of(b, splice_id)
        result = await state.cached_splice(request_model)
        data = await state.compute("format", bvh_bytes, result.clip)
        return Response(
            data,
            media_type="application/octet-stream",
            headers={"Content-Disposition": f'attachment; filename="splice-{splice_id[-8:]}.bvh"'},
        )

    @api.get(
        "/splices/{splice_id}",
        response_model=SpliceResponse,
        tags=["splices"],
        responses={404: {"model": ErrorResponse, "description": "Unknown or tampered id"}},
    )
    async def get_splice(splice_id: str, b: Annotated[Backend, Depends(backend)], include: Include = None):
        """A splice again by id: from the cache, else recomputed (splices are deterministic)."""
        request_model = _request_of(b, splice_id)
        return await _splice_payload(request_model, splice_id, include == "frames")

    app.include_router(api)

    def openapi_with_stream_messages() -> dict:
        # OpenAPI cannot describe a websocket; its client messages are still pydantic models,
        # published here so SDKs in other languages can generate them (docs/protocol.md).
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            schemas = schema.setdefault("components", {}).setdefault("schemas", {})
            for model in (StartMessage, UpdateMessage, StopMessage):
                definition = model.model_json_schema(ref_template="#/components/schemas/{model}")
                for name, sub in definition.pop("$defs", {}).items():
                    schemas.setdefault(name, sub)
                schemas[model.__name__] = definition
            schema["x-websocket"] = {
                "path": "/v1/stream",
                "client_messages": [
                    f"#/components/schemas/{m.__name__}" for m in (StartMessage, UpdateMessage, StopMessage)
                ],
                "reference": "docs/protocol.md",
            }
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi_with_stream_messages

    from .streaming import stream_endpoint

    @app.websocket("/v1/stream")
    async def stream(websocket: WebSocket):
        await stream_endpoint(websocket, state)

    from .viewer import mount_viewer

    mount_viewer(app)  # GET /viewer: static page, not in the API schema
    return app


def create_app_from_env() -> FastAPI:
    """uvicorn's factory (each worker process): settings from the environment, JSON logs."""
    from .logging import configure_logging

    settings = Settings()
    configure_logging(settings.log_level, settings.log_json)
    return create_app(settings)


def _splice_json_with_frames(body: dict, clip) -> bytes:
    payload = {**body, "frames": _frames_list(clip)}
    return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False).encode()


def _frames_list(clip) -> list[dict]:
    frames = FrameData(clip, positions=True)
    return [frames.frame_dict(i) for i in range(frames.count)]


async def _load(state: ServiceState) -> None:
    started = time.perf_counter()
    try:
        backend = await asyncio.get_running_loop().run_in_executor(None, state.loader, state.settings)
    except asyncio.CancelledError:
        raise
    except Exception as e:  # reported, then the process exits (see below)
        state.load_error = f"{type(e).__name__}: {e}"
        log.critical("database load failed", extra={"error": state.load_error}, exc_info=e)
        if state.settings.exit_on_load_error:
            # A server without its database is useless: let uvicorn shut down cleanly.
            os.kill(os.getpid(), signal.SIGTERM)
        return
    state.backend = backend
    log.info(
        "ready",
        extra={
            "database": backend.name,
            "locomotion": sorted(backend.db.locomotion),
            "load_s": round(time.perf_counter() - started, 3),
        },
    )
