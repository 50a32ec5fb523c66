"""How often and how patiently the clients retry (REST calls and stream reconnections)."""

from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how patiently idempotent calls are retried."""

    attempts: int = 3  # total tries, including the first
    backoff_s: float = 0.2  # first wait; doubles each retry
    max_backoff_s: float = 2.0

    def delay_s(self, retry_index: int, retry_after: str | None = None) -> float:
        if retry_after:
            try:
                return min(max(float(retry_after), 0.0), self.max_backoff_s)
            except ValueError:
                pass
        base = min(self.max_backoff_s, self.backoff_s * (2**retry_index))
        return base * (0.5 + 0.5 * random.random())  # jitter spreads synchronised clients
