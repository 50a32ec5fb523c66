"""Splice ids that carry their own canonical request (DESIGN.md Sec. 10).

id = "v1." + base64url(zlib(canonical JSON)) + "." + base64url(HMAC-SHA256(secret)[:16])

Splices are deterministic functions of request and database, so any replica sharing the
secret can answer GET /v1/splices/{id} on a cache miss by recomputing; the signature stops
clients from making the server compute requests it never validated.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import zlib
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any

VERSION = "v1"
SIGNATURE_BYTES = 16
MAX_ID_CHARS = 4096


class InvalidSpliceId(Exception):
    pass


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode("ascii")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def canonical_json(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _signature(secret: str, body: str) -> str:
    digest = hmac.new(secret.encode(), f"{VERSION}.{body}".encode(), hashlib.sha256).digest()
    return _b64(digest[:SIGNATURE_BYTES])


def encode_id(payload: dict, secret: str) -> str:
    body = _b64(zlib.compress(canonical_json(payload), 9))
    return f"{VERSION}.{body}.{_signature(secret, body)}"


def decode_id(splice_id: str, secret: str) -> dict:
    """The payload of a genuine id; InvalidSpliceId for anything else (never a 500)."""
    if len(splice_id) > MAX_ID_CHARS:
        raise InvalidSpliceId("id too long")
    if not splice_id.isascii():  # ids are base64url; compare_digest refuses non-ASCII str
        raise InvalidSpliceId("not a splice id")
    parts = splice_id.split(".")
    if len(parts) != 3 or parts[0] != VERSION:
        raise InvalidSpliceId("not a splice id")
    _, body, signature = parts
    if not hmac.compare_digest(signature, _signature(secret, body)):
        raise InvalidSpliceId("bad signature")
    try:
        payload = json.loads(zlib.decompress(_unb64(body), bufsize=1 << 16))
    except (ValueError, zlib.error) as e:
        raise InvalidSpliceId(f"undecodable id: {e}") from None
    if not isinstance(payload, dict):
        raise InvalidSpliceId("undecodable id")
    return payload


class BoundedCache:
    """LRU of splices (or their encoded frames), bounded by entry count and by total frames held."""

    def __init__(self, max_entries: int, max_frames: int):
        self.max_entries = max_entries
        self.max_frames = max_frames
        self._items: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self._frames = 0

    def get(self, key: Hashable):
        item = self._items.get(key)
        if item is None:
            return None
        self._items.move_to_end(key)
        return item[0]

    def put(self, key: Hashable, value, frames: int) -> None:
        if self.max_entries <= 0 or frames > self.max_frames:
            return
        if key in self._items:
            self._frames -= self._items.pop(key)[1]
        self._items[key] = (value, frames)
        self._frames += frames
        while len(self._items) > self.max_entries or self._frames > self.max_frames:
            _, (_, old_frames) = self._items.popitem(last=False)
            self._frames -= old_frames

    def __len__(self) -> int:
        return len(self._items)
