"""Service settings, read from environment variables (prefix ``MOTIONSPLICE_``).

Every field below is one variable, e.g. ``max_streams`` is ``MOTIONSPLICE_MAX_STREAMS``. List
values (``data``, ``cors_origins``) take JSON (``'["a.toml", "b.toml"]'``) or a comma-separated
string. docs/protocol.md lists them all with their defaults.
"""

from __future__ import annotations

import secrets
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

# The schema's own ceiling on a request's duration; max_duration_s may only lower it.
DURATION_CEILING_S = 120.0


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MOTIONSPLICE_", extra="ignore")

    # -- data --------------------------------------------------------------------------
    data: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Database manifest paths (TOML); empty means the built-in database.",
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
    id_secret: str = Field(
        default_factory=lambda: secrets.token_hex(32),
        description="HMAC key that signs splice ids. Set the same value on every replica so any "
        "replica can answer GET /v1/splices/{id}; the default is random per process.",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Allowed CORS origins ('*' for any); empty disables CORS."
    )

    # -- limits --------------------------------------------------------------------------
    max_duration_s: float = Field(default=60.0, gt=0, le=DURATION_CEILING_S)
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, description="HTTP request bodies; 413 above.")
    max_ws_message_bytes: int = Field(
        default=256 * 1024, ge=1024, description="Client websocket messages; close 1009 above."
    )
    max_streams: int = Field(default=64, ge=1, description="Concurrent websocket streams; 1013 above.")
    rate_limit_per_s: float = Field(
        default=20.0, ge=0, description="Sustained /v1 requests (and stream starts) per client; 0 = off."
    )
    rate_limit_burst: int = Field(default=40, ge=1, description="Token bucket size for rate_limit_per_s.")
    max_updates_per_s: float = Field(
        default=30.0, gt=0, description="Mid-stream updates per stream (bucket of 2x); 1008 above."
    )
    splice_cache_size: int = Field(default=256, ge=0, description="Splices kept for GET /v1/splices/{id}.")

    # -- streaming -----------------------------------------------------------------------
    stream_queue_frames: int = Field(
        default=32, ge=2, description="Per-stream outbound buffer (asap waits on it; realtime drops oldest)."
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
    compute_threads: int = Field(default=4, ge=1, description="Threads running splice computations.")

    # -- process -------------------------------------------------------------------------
    load_in_background: bool = Field(
        default=True,
        description="Listen at once (/healthz up, /readyz 503 while loading). `serve --workers N>1` sets it "
        "false, so a worker only accepts connections once it is ready.",
    )
    exit_on_load_error: bool = Field(default=True, description="Shut the process down when the databases fail to load.")
    log_level: str = Field(default="INFO")
    log_json: bool = Field(default=True, description="JSON log lines (false: plain text).")

    @field_validator("data", "cors_origins", mode="before")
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
