"""REST clients: ``SpliceClient`` (sync) and ``AsyncSpliceClient`` with the same methods.

Retries: GETs are retried with exponential backoff (and jitter) on connection errors,
timeouts and 429/502/503/504, by default for up to 30 s (a server restart; `RetryPolicy`).
``POST /v1/splices`` is retried only when the server cannot have processed it: the connection
was never established, or it answered 429/503.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlencode, urlsplit, urlunsplit

import httpx

from .errors import (
    InvalidInputError,
    RequestTimeoutError,
    SpliceClientError,
    TransportError,
    api_error_from_response,
)
from .models import HANDS, ActionSpace, ClipCatalog, Skeleton, SpliceReport, SpliceRequest, request_json
from .retry import RetryClock, RetryPolicy
from .stream import AsyncSpliceStream, SpliceStream, StreamOptions

RETRY_STATUSES = frozenset({429, 502, 503, 504})
SAFE_POST_RETRY_STATUSES = frozenset({429, 503})  # rejected before any work was done


def _ws_url(base_url: str, api_key: str | None) -> str:
    parts = urlsplit(base_url)
    scheme = {"http": "ws", "https": "wss"}.get(parts.scheme, parts.scheme)
    query = urlencode({"token": api_key}) if api_key else ""
    return urlunsplit((scheme, parts.netloc, parts.path.rstrip("/") + "/v1/stream", query, ""))


def _check_hand(hand: str) -> str:
    if hand not in HANDS:
        raise InvalidInputError(f"hand must be 'left' or 'right', got {hand!r}")
    return hand


def _json_body(response: httpx.Response) -> Any:
    try:
        return response.json()
    except ValueError:
        return response.text


def _raise_for_status(response: httpx.Response) -> None:
    if response.status_code >= 400:
        raise api_error_from_response(response.status_code, _json_body(response), response.headers.get("retry-after"))


def _transport_error(exc: httpx.HTTPError, method: str, url: str, clock: RetryClock) -> SpliceClientError:
    tried = f" ({clock.gave_up()})" if clock.tries > 1 else ""
    if isinstance(exc, httpx.TimeoutException):
        return RequestTimeoutError(f"{method} {url} timed out{tried}: {exc!r}", code="timeout")
    return TransportError(f"{method} {url} failed{tried}: {exc!r}", code="transport")


def _may_retry(method: str, exc: Exception | None, response: httpx.Response | None) -> bool:
    if method == "GET":
        if exc is not None:
            return isinstance(exc, httpx.TransportError)
        return response is not None and response.status_code in RETRY_STATUSES
    # POST: only when nothing reached the application
    if exc is not None:
        return isinstance(exc, (httpx.ConnectError, httpx.ConnectTimeout))
    return response is not None and response.status_code in SAFE_POST_RETRY_STATUSES


class _Common:
    def __init__(
        self,
        base_url: str,
        api_key: str | None,
        timeout_s: float,
        retry: RetryPolicy | None,
    ):
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key if api_key is not None else os.environ.get("MOTIONSPLICE_API_KEY")
        self.timeout_s = float(timeout_s)
        self.retry = retry or RetryPolicy()
        self._headers = {"Authorization": f"Bearer {self.api_key}"} if self.api_key else {}

    @property
    def stream_url(self) -> str:
        return _ws_url(self.base_url, self.api_key)

    @staticmethod
    def _params(**kw: Any) -> dict[str, Any]:
        return {k: v for k, v in kw.items() if v is not None}


class SpliceClient(_Common):
    """Blocking client. Use as a context manager or call ``close()``.

    >>> with SpliceClient("http://127.0.0.1:8000") as c:
    ...     report = c.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", (0.45, 1.3, 2.6))))
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout_s: float = 30.0,
        retry: RetryPolicy | None = None,
    ):
        super().__init__(base_url, api_key, timeout_s, retry)
        self._http = httpx.Client(base_url=self.base_url, headers=self._headers, timeout=self.timeout_s)

    def __enter__(self) -> SpliceClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, method: str, path: str, **kw: Any) -> httpx.Response:
        clock = self.retry.start(f"{method} {path}")
        while True:
            try:
                response = self._http.request(method, path, **kw)
            except httpx.HTTPError as e:
                delay = clock.next_delay_s() if _may_retry(method, e, None) else None
                if delay is None:
                    raise _transport_error(e, method, path, clock) from None
                time.sleep(delay)
                continue
            if _may_retry(method, None, response):
                delay = clock.next_delay_s(response.headers.get("retry-after"))
                if delay is not None:
                    time.sleep(delay)
                    continue
            _raise_for_status(response)
            return response

    def _get_json(self, path: str, **params: Any) -> Any:
        return self._send("GET", path, params=self._params(**params)).json()

    def health(self) -> dict[str, Any]:
        """``GET /healthz``: the service is alive."""
        return self._get_json("/healthz")

    def ready(self) -> dict[str, Any]:
        """``GET /readyz``: databases are loaded (raises UnavailableError while loading)."""
        return self._get_json("/readyz")

    def skeleton(self, height: float | None = None) -> Skeleton:
        """``GET /v1/skeleton``: joints, parents, offsets in metres (scaled to ``height``)."""
        return Skeleton.from_json(self._get_json("/v1/skeleton", height=height))

    def clips(self) -> ClipCatalog:
        """``GET /v1/clips``: locomotion clips and actions per hand."""
        return ClipCatalog.from_json(self._get_json("/v1/clips"))

    def action_space(
        self, hand: str, height: float | None = None, action: str | None = None, locomotion: str | None = None
    ) -> ActionSpace:
        """``GET /v1/action-spaces/{hand}``: the hull in the character frame (+Z fwd, +X left);
        with ``locomotion``, the hull aligned to it (what the server tests reachability against)."""
        path = f"/v1/action-spaces/{_check_hand(hand)}"
        return ActionSpace.from_json(self._get_json(path, height=height, action=action, locomotion=locomotion))

    def splice(self, request: SpliceRequest | Mapping[str, Any], include_frames: bool = False) -> SpliceReport:
        """``POST /v1/splices``: the report plus ``id`` (and ``frames`` if asked)."""
        params = {"include": "frames"} if include_frames else None
        response = self._send("POST", "/v1/splices", json=request_json(request), params=params)
        return SpliceReport.from_json(response.json())

    def get_splice(self, splice_id: str, include_frames: bool = False) -> SpliceReport:
        """``GET /v1/splices/{id}``: a previous splice's report (and frames if asked)."""
        include = "frames" if include_frames else None
        return SpliceReport.from_json(self._get_json(f"/v1/splices/{splice_id}", include=include))

    def download_bvh(self, splice_id: str, path: str | os.PathLike) -> Path:
        """``GET /v1/splices/{id}.bvh`` (metres, Y up) written to ``path``; returns the path."""
        response = self._send("GET", f"/v1/splices/{splice_id}.bvh")
        out = Path(path)
        out.write_bytes(response.content)
        return out

    def stream(
        self,
        request: SpliceRequest | Mapping[str, Any],
        encoding: str = "binary",
        pace: str = "realtime",
        positions: bool = False,
        resume: bool = False,
        max_resumes: int = 3,
        frames_per_message: int = 1,
    ) -> SpliceStream:
        """Open ``/v1/stream``; iterate the result for frames (one at a time, however many a
        message carries). See SpliceStream."""
        options = StreamOptions(
            encoding, pace, positions, resume, max_resumes, self.timeout_s, self.retry, frames_per_message
        )
        return SpliceStream(self.stream_url, request_json(request), options)


class AsyncSpliceClient(_Common):
    """asyncio client with the same methods as SpliceClient (coroutines)."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout_s: float = 30.0,
        retry: RetryPolicy | None = None,
    ):
        super().__init__(base_url, api_key, timeout_s, retry)
        self._http = httpx.AsyncClient(base_url=self.base_url, headers=self._headers, timeout=self.timeout_s)

    async def __aenter__(self) -> AsyncSpliceClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, method: str, path: str, **kw: Any) -> httpx.Response:
        clock = self.retry.start(f"{method} {path}")
        while True:
            try:
                response = await self._http.request(method, path, **kw)
            except httpx.HTTPError as e:
                delay = clock.next_delay_s() if _may_retry(method, e, None) else None
                if delay is None:
                    raise _transport_error(e, method, path, clock) from None
                await asyncio.sleep(delay)
                continue
            if _may_retry(method, None, response):
                delay = clock.next_delay_s(response.headers.get("retry-after"))
                if delay is not None:
                    await asyncio.sleep(delay)
                    continue
            _raise_for_status(response)
            return response

    async def _get_json(self, path: str, **params: Any) -> Any:
        return (await self._send("GET", path, params=self._params(**params))).json()

    async def health(self) -> dict[str, Any]:
        return await self._get_json("/healthz")

    async def ready(self) -> dict[str, Any]:
        return await self._get_json("/readyz")

    async def skeleton(self, height: float | None = None) -> Skeleton:
        return Skeleton.from_json(await self._get_json("/v1/skeleton", height=height))

    async def clips(self) -> ClipCatalog:
        return ClipCatalog.from_json(await self._get_json("/v1/clips"))

    async def action_space(
        self, hand: str, height: float | None = None, action: str | None = None, locomotion: str | None = None
    ) -> ActionSpace:
        path = f"/v1/action-spaces/{_check_hand(hand)}"
        return ActionSpace.from_json(await self._get_json(path, height=height, action=action, locomotion=locomotion))

    async def splice(self, request: SpliceRequest | Mapping[str, Any], include_frames: bool = False) -> SpliceReport:
        params = {"include": "frames"} if include_frames else None
        response = await self._send("POST", "/v1/splices", json=request_json(request), params=params)
        return SpliceReport.from_json(response.json())

    async def get_splice(self, splice_id: str, include_frames: bool = False) -> SpliceReport:
        include = "frames" if include_frames else None
        return SpliceReport.from_json(await self._get_json(f"/v1/splices/{splice_id}", include=include))

    async def download_bvh(self, splice_id: str, path: str | os.PathLike) -> Path:
        response = await self._send("GET", f"/v1/splices/{splice_id}.bvh")
        out = Path(path)
        out.write_bytes(response.content)
        return out

    def stream(
        self,
        request: SpliceRequest | Mapping[str, Any],
        encoding: str = "binary",
        pace: str = "realtime",
        positions: bool = False,
        resume: bool = False,
        max_resumes: int = 3,
        frames_per_message: int = 1,
    ) -> AsyncSpliceStream:
        """Open ``/v1/stream``: ``async for frame in client.stream(...)``."""
        options = StreamOptions(
            encoding, pace, positions, resume, max_resumes, self.timeout_s, self.retry, frames_per_message
        )
        return AsyncSpliceStream(self.stream_url, request_json(request), options)
