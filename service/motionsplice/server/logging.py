"""Structured logs: stdlib logging with a one-JSON-object-per-line formatter.

Request and stream ids travel in context variables, so every line logged while serving a
request carries them without passing them around.
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
import sys
import time
import urllib.parse
from collections.abc import Iterable

request_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar("request_id", default=None)
stream_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar("stream_id", default=None)

# Attributes every LogRecord has; anything else was passed with extra= and is logged as a field.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {"message", "asctime", "taskName"}


# A query parameter (name=value) in a logged path; names are compared percent-decoded.
_QUERY_PARAM = re.compile(r"([?&])([^=&\s\"'?]+)=([^&\s\"']*)")
_SECRET_PARAMS = {"token", "api_key"}
# uvicorn logs every handshake header at DEBUG ("< authorization: Bearer ...").
_AUTHORIZATION = re.compile(r"(authorization\s*:\s*)[^\r\n\"']+", re.IGNORECASE)


def _redact_param(match: re.Match) -> str:
    separator, name, value = match.groups()
    if urllib.parse.unquote_plus(name).lower() in _SECRET_PARAMS:
        value = "***"
    return f"{separator}{name}={value}"


class RedactSecrets(logging.Filter):
    """Keeps secrets out of the logs: `?token=` (however its name is escaped), Authorization
    headers, and the literal values given (the API key, also percent-encoded)."""

    def __init__(self, secrets: Iterable[str | None] = ()):
        super().__init__()
        given = {s for s in secrets if s}
        self.secrets = sorted(given | {urllib.parse.quote(s, safe="") for s in given}, key=len, reverse=True)

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        redacted = _AUTHORIZATION.sub(r"\1***", _QUERY_PARAM.sub(_redact_param, message))
        for secret in self.secrets:
            redacted = redacted.replace(secret, "***")
        if redacted != message:
            record.msg, record.args = redacted, None
        return True


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        request_id = request_id_var.get()
        stream_id = stream_id_var.get()
        if request_id:
            entry["request_id"] = request_id
        if stream_id:
            entry["stream_id"] = stream_id
        for key, value in vars(record).items():
            if key not in _STANDARD and not key.startswith("_"):
                entry[key] = value
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(level: str = "INFO", json_lines: bool = True, secrets: Iterable[str | None] = ()) -> None:
    """Route the root logger (and uvicorn's) to stderr in one format; `secrets` never appear in it."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if json_lines else logging.Formatter("%(levelname)s %(name)s %(message)s"))
    handler.addFilter(RedactSecrets(secrets))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logger = logging.getLogger(name)
        logger.handlers[:] = []
        logger.propagate = True
    # Our own middleware logs each request with its id; uvicorn's access line would duplicate it.
    logging.getLogger("uvicorn.access").setLevel(logging.WARNING)
