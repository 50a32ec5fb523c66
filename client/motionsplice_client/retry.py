"""How often and how patiently the clients retry (REST calls and stream reconnections).

The defaults outlast a server restart: a restarted replica is ready after about 10 s, so
retries go on, backing off (jittered, up to 5 s apart), for 30 s before giving up; the error
raised then says how many tries over how long, and the ``motionsplice_client`` logger warns.
"""

from __future__ import annotations

import logging
import random
import time
from dataclasses import dataclass, field

log = logging.getLogger("motionsplice_client")


@dataclass(frozen=True)
class RetryPolicy:
    """How often and how patiently retriable calls are retried.

    A retry starts only while both bounds allow it: ``attempts`` tries in all (None: no cap)
    and ``give_up_after_s`` since the first try began.
    """

    attempts: int | None = None  # total tries, including the first; None: bounded by time alone
    backoff_s: float = 0.25  # first wait; doubles each retry
    max_backoff_s: float = 5.0
    give_up_after_s: float = 30.0

    def delay_s(self, retry_index: int, retry_after: str | None = None) -> float:
        if retry_after:
            try:
                return min(max(float(retry_after), 0.0), self.max_backoff_s)
            except ValueError:
                pass
        base = min(self.max_backoff_s, self.backoff_s * (2 ** min(retry_index, 30)))
        return base * (0.5 + 0.5 * random.random())  # jitter spreads synchronised clients

    def start(self, what: str) -> RetryClock:
        """A clock for one call (or one reconnection) under this policy."""
        return RetryClock(self, what)


@dataclass
class RetryClock:
    """Counts one call's tries and decides whether another may start."""

    policy: RetryPolicy
    what: str
    tries: int = 0
    started: float = field(default_factory=time.monotonic)

    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    def next_delay_s(self, retry_after: str | None = None) -> float | None:
        """After a failed try: the wait before the next one, or None when the policy says stop."""
        self.tries += 1
        policy = self.policy
        if policy.attempts is not None and self.tries >= policy.attempts:
            return None
        delay = policy.delay_s(self.tries - 1, retry_after)
        if self.elapsed_s() + delay > policy.give_up_after_s:
            return None
        log.info("retrying", extra={"what": self.what, "try": self.tries + 1, "in_s": round(delay, 3)})
        return delay

    def gave_up(self) -> str:
        """The words for the error raised on giving up (also logged as a warning)."""
        text = f"gave up after {self.tries} tr{'y' if self.tries == 1 else 'ies'} over {self.elapsed_s():.1f} s"
        log.warning(
            "giving up", extra={"what": self.what, "tries": self.tries, "elapsed_s": round(self.elapsed_s(), 1)}
        )
        return text
