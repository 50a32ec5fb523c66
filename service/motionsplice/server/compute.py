"""Where splice work runs, and who may start it: a bounded pool with a per-client budget.

`ComputeGate.run(client, fn, *args)` runs `fn` on one of `slots` threads (sized to the cores:
more threads than cores only add GIL contention with the event loop). Before a job is queued,
three checks answer at once instead of letting latency grow:
  - the client already has `jobs_per_client` jobs queued or running  -> 429 compute_busy
  - the client spent its compute budget (CPU seconds per minute)      -> 429 compute_budget
  - `slots + queue` jobs are queued or running                         -> 503 busy
all with Retry-After. A queued job whose caller is cancelled (a stream whose client left)
never starts; a running one finishes (a thread cannot be interrupted) and still holds its slot.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from .errors import CLOSE_TRY_AGAIN, ServiceError
from .security import TokenBucket


def _refusal(code: str, message: str, status: int, wait_s: float = 1.0, details: Any = None) -> ServiceError:
    retry_after = str(max(1, int(wait_s + 0.999)))
    return ServiceError(
        code, message, status=status, close_code=CLOSE_TRY_AGAIN, details=details, headers={"Retry-After": retry_after}
    )


def busy(slots: int, queued: int) -> ServiceError:
    return _refusal("busy", f"the server is at capacity ({slots} computing, {queued} queued); retry shortly", 503)


def client_busy(jobs: int) -> ServiceError:
    return _refusal("compute_busy", f"this client already has {jobs} computations running or queued", 429)


def budget_spent(wait_s: float, budget_s: float) -> ServiceError:
    message = f"this client used its compute budget ({budget_s:g} CPU seconds per minute)"
    return _refusal("compute_budget", message, 429, wait_s, {"retry_after_s": round(wait_s, 3)})


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    started = time.thread_time()  # this thread's CPU time: GIL waits are not the client's cost
    result = fn(*args)
    return result, time.thread_time() - started


class ComputeGate:
    """The compute threads and the admission in front of them (see the module docstring)."""

    PRUNE_ABOVE = 10_000  # forget clients whose budget has refilled, past this many

    def __init__(self, slots: int, queue: int, jobs_per_client: int, budget_s_per_minute: float):
        self.slots = slots
        self.queue = queue
        self.jobs_per_client = jobs_per_client
        self.budget_s = budget_s_per_minute
        self.executor = ThreadPoolExecutor(slots, thread_name_prefix="splice")
        self._free = asyncio.Semaphore(slots)
        self.admitted = 0  # queued or running
        self._jobs: dict[str, int] = {}
        # CPU seconds per client: a minute's worth at most saved up, refilled evenly
        self._budgets: dict[str, TokenBucket] = {}

    def _admit(self, client: str) -> None:
        jobs = self._jobs.get(client, 0)
        if jobs >= self.jobs_per_client:
            raise client_busy(jobs)
        now = time.monotonic()
        if self.budget_s > 0:
            budget = self._budgets.get(client)
            if budget is None:
                budget = self._budgets[client] = TokenBucket(self.budget_s / 60.0, self.budget_s, now)
                if len(self._budgets) > self.PRUNE_ABOVE:
                    for key in [k for k, b in self._budgets.items() if b.full(now) and not self._jobs.get(k)]:
                        del self._budgets[key]
            wait_s = budget.wait_until_positive(now)
            if wait_s > 0:
                raise budget_spent(wait_s, self.budget_s)
        if self.admitted >= self.slots + self.queue:
            raise busy(self.slots, self.admitted - self.slots)

    async def run(self, client: str, fn: Callable[..., Any], *args: Any) -> Any:
        """`fn(*args)` on a compute thread for `client`, or a ServiceError saying why not now."""
        self._admit(client)
        self.admitted += 1
        self._jobs[client] = self._jobs.get(client, 0) + 1
        done_here = True  # False once a thread owns the job's end (slot, counts, charge)
        try:
            await self._free.acquire()  # a cancelled waiter never starts its job
            future = asyncio.get_running_loop().run_in_executor(self.executor, _timed, fn, *args)
            done_here = False
            future.add_done_callback(lambda f: self._finished(client, f))
            result, _ = await asyncio.shield(future)
            return result
        finally:
            if done_here:
                self._release(client)

    def _finished(self, client: str, future: asyncio.Future) -> None:
        self._free.release()
        self._release(client)
        if not future.cancelled() and future.exception() is None and self.budget_s > 0:
            budget = self._budgets.get(client)
            if budget is not None:
                budget.charge(future.result()[1], time.monotonic())

    def _release(self, client: str) -> None:
        self.admitted -= 1
        left = self._jobs.get(client, 1) - 1
        if left:
            self._jobs[client] = left
        else:
            self._jobs.pop(client, None)

    def shutdown(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)
