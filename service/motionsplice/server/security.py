"""Who may call: the API key (REST and websocket) and rate limits (one token bucket).

`TokenBucket` is the only bucket: `RateLimiter` keeps one per client for REST requests and
stream starts, each stream keeps one for its mid-stream updates, and the compute gate keeps one
of CPU seconds per client (`charge` after the fact, `wait_until_positive` before a job).
"""

from __future__ import annotations

import hmac
import time
from collections.abc import Mapping
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .errors import unauthorized


class TokenBucket:
    """`burst` tokens, refilled at `rate_per_s`; each allowed event takes one."""

    def __init__(self, rate_per_s: float, burst: float, now: float | None = None):
        self.rate = float(rate_per_s)
        self.burst = float(burst)
        self.tokens = self.burst
        self.last = time.monotonic() if now is None else now

    def _refill(self, now: float) -> None:
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now

    def take(self, now: float | None = None) -> float:
        """0 if a token was taken, else the seconds until one is available."""
        self._refill(time.monotonic() if now is None else now)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return 0.0
        return (1.0 - self.tokens) / self.rate

    def charge(self, amount: float, now: float) -> None:
        """Take `amount` after the fact (a job's CPU time): the balance may go negative."""
        self._refill(now)
        self.tokens -= amount

    def wait_until_positive(self, now: float) -> float:
        """0 while the balance is positive, else the seconds until it is again."""
        self._refill(now)
        return 0.0 if self.tokens > 0 else (-self.tokens + 1e-3) / self.rate

    def full(self, now: float) -> bool:
        return self.tokens + (now - self.last) * self.rate >= self.burst


class RateLimiter:
    """A token bucket per client key; rate 0 disables it."""

    # Past this many clients, forget those whose bucket has refilled (they equal new ones).
    PRUNE_ABOVE = 10_000

    def __init__(self, rate_per_s: float, burst: int):
        self.rate = float(rate_per_s)
        self.burst = float(burst)
        self._buckets: dict[str, TokenBucket] = {}

    def allow(self, key: str) -> float:
        """0 if allowed, else seconds until a token is available."""
        if self.rate <= 0:
            return 0.0
        now = time.monotonic()
        bucket = self._buckets.get(key)
        if bucket is None:
            bucket = self._buckets[key] = TokenBucket(self.rate, self.burst, now)
            if len(self._buckets) > self.PRUNE_ABOVE:
                self._prune(now)
        return bucket.take(now)

    def _prune(self, now: float) -> None:
        for key in [k for k, bucket in self._buckets.items() if bucket.full(now)]:
            del self._buckets[key]


def client_key(scope: Mapping[str, Any]) -> str:
    """The rate limit's notion of a client: its address (the peer's, unless a trusted proxy's
    X-Forwarded-For replaced it: MOTIONSPLICE_FORWARDED_ALLOW_IPS)."""
    client = scope.get("client")
    return client[0] if client else "unknown"


def bucket_key(scope: Mapping[str, Any], authenticated: bool) -> str:
    """The bucket a request spends: requests without the key have their own per address, so
    a stranger flooding from an address cannot spend the bucket of the client there."""
    address = client_key(scope)
    return address if authenticated else f"unauthenticated {address}"


def key_matches(expected: str, given: str | None) -> bool:
    return bool(given) and hmac.compare_digest(expected.encode(), given.encode())


def bearer_token(headers: Mapping[str, str], query_token: str | None = None) -> str | None:
    """The key from `Authorization: Bearer`, else from `?token=` (browsers cannot set websocket headers)."""
    auth = headers.get("authorization") or ""
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return query_token


_bearer = HTTPBearer(auto_error=False, description="MOTIONSPLICE_API_KEY, when the server sets one")


async def require_api_key(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """REST: 401 unless the server has no key or the request carries it."""
    expected = request.app.state.service.settings.api_key
    if expected is None:
        return
    if credentials is None:
        raise unauthorized("missing API key (Authorization: Bearer <key>)")
    if not key_matches(expected, credentials.credentials):
        raise unauthorized("wrong API key")


def websocket_authorized(expected: str | None, headers: Mapping[str, str], query_token: str | None) -> bool:
    """Websocket: the same key, by header or query."""
    return expected is None or key_matches(expected, bearer_token(headers, query_token))


def request_authorized(expected: str | None, headers: Mapping[str, str]) -> bool:
    """REST: what `require_api_key` will decide, for the rate limiter that runs before it."""
    return expected is None or key_matches(expected, bearer_token(headers))
