"""Service settings, read from environment variables (prefix ``MOTIONSPLICE_``).

Every field below is one variable, e.g. ``max_streams`` is ``MOTIONSPLICE_MAX_STREAMS``. The
list value ``cors_origins`` takes JSON (``'["https://a", "https://b"]'``) or a comma-separated
string. docs/protocol.md lists them all with their defaults.

The request limits (``max_duration_s``, ``min_height_m``, ``max_height_m``) default to the
library's `Limits()`; `Settings.limits()` gives the `Limits` the splicer enforces, so a raised
or lowered limit holds for REST, websocket and query parameters alike.
"""

from __future__ import annotations

import secrets
from typing import Annotated, Self

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from motionsplice.method.request import Limits

_LIBRARY_LIMITS = Limits()


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOTIONSPLICE_", extra="ignore")

    # -- network (`motionsplice serve`; its --host/--port flags win) ----------------------
    host: str = Field(default="127.0.0.1", description="Interface `motionsplice serve` binds.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port `motionsplice serve` listens on.")

    # -- data --------------------------------------------------------------------------
    data: str | None = Field(
        default=None,
        description="The database: a TOML manifest or a .npz archive (`motionsplice bake`); unset: built-in.",
    )

    data_root: str | None = Field(
        default=None, description="Folder a manifest's clip paths are relative to (overrides its own `root`)."
    )

    # -- security ------------------------------------------------------------------------
    api_key: str | None = Field(
        default=None,
        description="If set, /v1/* needs 'Authorization: Bearer <key>' (websocket: or ?token=<key>). "
        "/healthz, /readyz and /metrics stay open.",
    )
    forwarded_allow_ips: str | None = Field(
        default=None,
        description="Proxies whose X-Forwarded-For names the client (comma-separated addresses, '*' for any), "
        "e.g. the compose nginx. Unset: the peer's own address, so a client cannot pick its rate-limit bucket.",
    )
    id_secret: str = Field(
        default_factory=lambda: secrets.token_hex(32),
        description="HMAC key that signs splice ids. Set the same value on every replica so any "
        "replica can answer GET /v1/splices/{id}; the default is random per process.",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Allowed CORS origins ('*' for any); empty disables CORS."
    )

    # -- limits --------------------------------------------------------------------------
    max_duration_s: float = Field(
        default=_LIBRARY_LIMITS.max_duration_s, gt=0, allow_inf_nan=False, description="Longest splice, s."
    )
    min_height_m: float = Field(
        default=_LIBRARY_LIMITS.min_height_m, gt=0, allow_inf_nan=False, description="Shortest character, m."
    )
    max_height_m: float = Field(
        default=_LIBRARY_LIMITS.max_height_m, gt=0, allow_inf_nan=False, description="Tallest character, m."
    )
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, description="HTTP request bodies; 413 above.")
    max_ws_message_bytes: int = Field(
        default=256 * 1024, ge=1024, description="Client websocket messages; close 1009 above."
    )
    max_streams: int = Field(
        default=64, ge=1, description="Concurrent websocket streams (a slot is taken at `start`); 1013 above."
    )
    max_connections: int = Field(
        default=900,
        ge=1,
        description="Open connections (HTTP and websocket) per process; past it, new requests get 503 at once. "
        "Keep it under the file-handle limit (ulimit -n, often 1024).",
    )
    max_streams_per_client: int = Field(
        default=16, ge=1, description="Concurrent streams from one address; 1013 client_full above."
    )
    rate_limit_per_s: float = Field(
        default=20.0, ge=0, description="Sustained /v1 requests (and stream starts) per client; 0 = off."
    )
    rate_limit_burst: int = Field(default=40, ge=1, description="Token bucket size for rate_limit_per_s.")
    max_updates_per_s: float = Field(
        default=30.0, gt=0, description="Re-splices per second per stream (bucket of 2x); faster updates coalesce."
    )
    splice_cache_size: int = Field(default=256, ge=0, description="Splices kept for GET /v1/splices/{id}.")

    # -- streaming -----------------------------------------------------------------------
    stream_queue_frames: int = Field(
        default=32, ge=2, description="A stream's asap outbound queue, in frames (at least 2 messages)."
    )
    max_lag_s: float = Field(
        default=5.0, gt=0, description="A client that accepts no message for this long is closed with 1013."
    )
    update_lead_s: float = Field(
        default=0.2,
        ge=0,
        description="An update re-splices from this far after the next unsent frame (covers the re-splice's "
        "compute time, so realtime frames need not wait for it).",
    )
    max_connections_per_client: int = Field(
        default=64,
        ge=0,
        description="Open connections (HTTP and websocket) one address may hold; past it, 503 at once (0 = no "
        "cap). Trusted proxies' addresses (forwarded_allow_ips) are not capped.",
    )
    header_timeout_s: float = Field(
        default=10.0,
        ge=0,
        description="A request's headers must arrive within this many seconds of the connection (or the "
        "request's first byte); else 408 and the connection is closed (0 = no deadline).",
    )
    body_timeout_s: float = Field(
        default=10.0,
        ge=0,
        description="Longest wait for the next part of a request body; else 408 (0 = no deadline).",
    )
    socket_send_buffer_bytes: int = Field(
        default=256 * 1024,
        ge=0,
        description="Kernel send buffer per connection (SO_SNDBUF; 0 = OS autotuning, up to MBs). Bounds what a "
        "stalled client can hold and makes backpressure reach the stream quickly.",
    )
    ws_compression: bool = Field(
        default=False,
        description="Offer permessage-deflate on websockets. Off by default: deflating every 60 fps frame "
        "cost about a fifth of the event loop's time in profiles, for little gain on float32 frames.",
    )
    compute_workers: int | None = Field(
        default=None, ge=1, description="Computations running at once, one per worker process (unset: one per core)."
    )
    compute_processes: bool = Field(
        default=True,
        description="Compute in forked worker processes at a lower CPU priority (false: threads of the server "
        "process, whose long numpy and JSON calls hold the GIL and delay streams and /healthz).",
    )
    compute_queue: int = Field(
        default=8, ge=0, description="Computations waiting for a thread; past that, 503 busy with Retry-After."
    )
    compute_jobs_per_client: int = Field(
        default=4, ge=1, description="Computations one client (address) may have running or queued; 429 above."
    )
    compute_budget_s_per_min: float = Field(
        default=30.0,
        ge=0,
        description="CPU seconds of computation per client (address) per minute (0 = no budget); 429 when spent.",
    )
    blas_threads: int = Field(
        default=1, ge=0, description="BLAS/OpenMP threads per server process (0: numpy's default, one per core)."
    )

    # -- process -------------------------------------------------------------------------
    load_in_background: bool = Field(
        default=True,
        description="Listen at once (/healthz up, /readyz 503 while loading). `serve --workers N>1` sets it "
        "false, so a worker only accepts connections once it is ready.",
    )
    exit_on_load_error: bool = Field(
        default=True, description="Shut the process down (`serve`: exit code 3) when the database fails to load."
    )
    shutdown_grace_s: float = Field(
        default=5.0,
        ge=0,
        description="On SIGTERM, how long requests may finish (streams are closed 1012 at once); work still "
        "running then is cancelled. Keep it below the pod's terminationGracePeriodSeconds.",
    )
    log_level: str = Field(default="INFO")
    log_json: bool = Field(default=True, description="JSON log lines (false: plain text).")

    viewer_dir: str | None = Field(
        default=None, description="Folder of the viewer page (default: the repository's viewer/)."
    )

    def limits(self) -> Limits:
        """The request limits the splicer enforces for this server."""
        return Limits(
            max_duration_s=self.max_duration_s, min_height_m=self.min_height_m, max_height_m=self.max_height_m
        )

    @model_validator(mode="after")
    def _limits_are_consistent(self) -> Self:
        self.limits()  # ValueError (a settings error) when e.g. min_height_m > max_height_m
        return self

    @field_validator("api_key", mode="after")
    @classmethod
    def _empty_key_is_no_key(cls, value: str | None) -> str | None:
        # docker/compose.yaml sets MOTIONSPLICE_API_KEY="" when the host has none: that means no key,
        # on REST and websockets alike (an empty key matched an empty ?token= on websockets only).
        return value or None

    @field_validator("port", mode="before")
    @classmethod
    def _port_number(cls, value):
        # Kubernetes sets MOTIONSPLICE_PORT=tcp://10.0.0.7:80 in pods when a Service is named
        # motionsplice ("service links"); say so instead of pydantic's "not a valid integer".
        if isinstance(value, str) and "://" in value:
            raise ValueError(
                f"MOTIONSPLICE_PORT={value!r} is a Kubernetes service link, not a port: "
                "set enableServiceLinks: false in the pod spec (docker/k8s/deployment.yaml does)"
            )
        return value

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_list(cls, value):
        # Accept a JSON list or "a,b" from the environment, or a real list from code.
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [part.strip() for part in text.split(",") if part.strip()]
        return value
