"""What uvicorn's protocols lack: a deadline for a request's headers, and a cap on the
connections one address holds open.

Without them, a client that connects and sends nothing (or a header a byte at a time) holds a
connection for ever: 900 of them, from one address, and uvicorn's `limit_concurrency` answers
everyone else 503. `GuardedHttpProtocol` closes a connection whose request headers are not
complete `header_timeout_s` after it opened (or after the request's first byte, on a kept-alive
connection; between requests uvicorn's keep-alive timeout closes idle ones), answering 408; and
answers 503 at once to a connection past `max_connections_per_client` from its address. An
upgraded websocket keeps counting for its address until it closes (`CountedWebSocketProtocol`).

Addresses of trusted proxies (`forwarded_allow_ips`) are not capped: every client behind the
proxy shares its address, and the proxy bounds its clients (docker/nginx/nginx.conf).
Settings are read from the environment, once per process: uvicorn builds these protocols
itself, in every worker.
"""

from __future__ import annotations

import functools
from collections import Counter

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
from uvicorn.protocols.utils import get_remote_addr
from uvicorn.protocols.websockets.auto import AutoWebSocketsProtocol

from .settings import Settings


class ConnectionGuard:
    """Open connections per address, against a cap (0: no cap)."""

    def __init__(self, per_address: int, header_timeout_s: float, exempt: frozenset[str] = frozenset()):
        self.per_address = per_address
        self.header_timeout_s = header_timeout_s
        self.exempt = exempt
        self.open: Counter[str] = Counter()

    def admit(self, address: str | None) -> bool:
        """Count a new connection from `address`; False (not counted) past the cap."""
        if address is None:
            return True
        capped = self.per_address > 0 and "*" not in self.exempt and address not in self.exempt
        if capped and self.open[address] >= self.per_address:
            return False
        self.count(address)
        return True

    def count(self, address: str) -> None:
        """Count a connection from `address` without the cap (one admitted already)."""
        self.open[address] += 1

    def release(self, address: str | None) -> None:
        if address is None or address not in self.open:
            return
        self.open[address] -= 1
        if self.open[address] <= 0:
            del self.open[address]


@functools.cache
def guard() -> ConnectionGuard:
    settings = Settings()
    exempt = frozenset(ip.strip() for ip in (settings.forwarded_allow_ips or "").split(",") if ip.strip())
    return ConnectionGuard(settings.max_connections_per_client, settings.header_timeout_s, exempt)


def _plain_response(status: bytes, message: str) -> bytes:
    body = message.encode()
    head = f"HTTP/1.1 {status.decode()}\r\ncontent-type: text/plain; charset=utf-8\r\n"
    return (head + f"content-length: {len(body)}\r\nconnection: close\r\n\r\n").encode() + body


class GuardedHttpProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a header deadline and the per-address cap (module docstring)."""

    _address: str | None = None
    _counted = False
    _deadline = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        remote = get_remote_addr(transport)
        self._address = remote[0] if remote else None
        self._counted = guard().admit(self._address)
        if not self._counted:
            limit = guard().per_address
            self.transport.write(
                _plain_response(b"503 Service Unavailable", f"this address already holds {limit} connections")
            )
            self.transport.close()
            return
        self._arm_deadline()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm_deadline()

    def on_headers_complete(self) -> None:
        self._disarm_deadline()
        super().on_headers_complete()

    def handle_websocket_upgrade(self) -> None:
        # The websocket protocol takes the transport, and its count (this one is never told of the end).
        self._disarm_deadline()
        self._release()
        super().handle_websocket_upgrade()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_deadline()
        self._release()
        super().connection_lost(exc)

    def _arm_deadline(self) -> None:
        self._disarm_deadline()
        if guard().header_timeout_s > 0:
            self._deadline = self.loop.call_later(guard().header_timeout_s, self._headers_too_slow)

    def _disarm_deadline(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _headers_too_slow(self) -> None:
        self._deadline = None
        if not self.transport.is_closing():
            message = f"request headers not received within {guard().header_timeout_s:g} s"
            self.transport.write(_plain_response(b"408 Request Timeout", message))
            self.transport.close()

    def _release(self) -> None:
        if self._counted:
            self._counted = False
            guard().release(self._address)


class CountedWebSocketProtocol(AutoWebSocketsProtocol):  # type: ignore[misc, valid-type]
    """uvicorn's websocket protocol, counted for its address until the connection ends."""

    _address: str | None = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        remote = get_remote_addr(transport)
        if remote:
            # it was admitted as an HTTP connection a moment ago
            self._address = remote[0]
            guard().count(self._address)
        super().connection_made(transport)

    def connection_lost(self, exc: Exception | None) -> None:
        address, self._address = self._address, None
        guard().release(address)
        super().connection_lost(exc)
