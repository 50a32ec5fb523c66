"""Where splice work runs, and who may start it: a bounded pool with a per-client budget.

`ComputeGate.run(client, fn, *args)` runs `fn` in one of `slots` worker processes (sized to
the cores). Processes, not threads: the library's numpy work and, above all, the JSON of long
clips hold the GIL in long C calls, and a thread running them stalled the event loop (every
stream and /healthz) by up to 400 ms (bench/abuse.py). The workers are forked once the database
is loaded, so they share its arrays copy-on-write, and run at a lower CPU priority than the
event loop: when the cores are full, streams still get theirs first. `fn` and its arguments
travel by pickle, except the backend: it is inherited, and `backend.method` or `backend` as
an argument are sent as a reference to the worker's copy.

Before a job is queued, three checks answer at once instead of letting latency grow:
  - the client already has `jobs_per_client` jobs queued or running  -> 429 compute_busy
  - the client spent its compute budget (CPU seconds per minute)      -> 429 compute_budget
  - `slots + queue` jobs are queued or running                         -> 503 busy
all with Retry-After. Queued jobs take turns between clients (`FairSlots`). A queued job whose
caller is cancelled (a client that left) never starts; a running one finishes (bounded by the
request limits) and still holds its slot. A worker that dies (killed, out of memory) fails its
job with 503 and the pool is forked again.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import stat
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .errors import CLOSE_TRY_AGAIN, ServiceError
from .security import TokenBucket

log = logging.getLogger("motionsplice.server")

# How much lower the workers' CPU priority is than the event loop's (nice +10 has about a
# tenth of the CPU weight of nice 0 when both want a core).
WORKER_NICENESS = 10
PR_SET_PDEATHSIG = 1  # prctl(2)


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


def worker_lost() -> ServiceError:
    return _refusal("busy", "the computation's worker process ended unexpectedly; retry", 503)


# -- in the worker process -----------------------------------------------------------------------
_inherited_backend: Any = None  # the parent's backend, as it was when the workers were forked
_malloc_trim: Callable[[int], int] | None = None  # set in a worker process
# After a job that returns, a worker hands its heap's free pages back to the OS (malloc_trim)
# once its resident set has grown this much since it last did: a 4 s splice leaves about 5 MB,
# and trimming after each one cost it 4 ms of its 17 (the next job faults the pages back in); a
# long stream's job leaves tens of MB, which go back at once. So a worker keeps at most about
# this much free heap, plus the result of the job it last trimmed after (alive while it trims).
TRIM_GROWTH_BYTES = 16 * 2**20
_trimmed_resident_bytes = 0  # 0: the first job trims what the fork inherited
_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


class _Backend:
    """Stands for the backend in a job's arguments (the worker has its own, inherited copy)."""


class _OnBackend:
    """A backend method as a job's function, called on the worker's backend."""

    def __init__(self, method: str):
        self.method = method

    def __call__(self, *args: Any) -> Any:
        return getattr(_inherited_backend, self.method)(*args)


def _worker_started(parent_pid: int) -> None:
    global _malloc_trim
    _end_with_parent(parent_pid)
    with contextlib.suppress(OSError, AttributeError):
        _malloc_trim = ctypes.CDLL(None).malloc_trim  # glibc
    # The parent handles signals and shutdown; a Ctrl-C reaches the whole process group.
    signal.set_wakeup_fd(-1)  # the inherited fd is the parent's event loop's
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _close_inherited_sockets()
    os.nice(WORKER_NICENESS)


def _end_with_parent(parent_pid: int) -> None:
    """Die with the server even when it is killed (the job queue's pipe would never close:
    the worker holds both of its ends). Linux only; elsewhere the pool's shutdown ends them."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the server died before the request took effect
        os._exit(1)


def _close_inherited_sockets() -> None:
    """A forked worker holds a copy of every socket the server had open: the listener and its
    connections. Closed here, or a connection the server closes would stay open (no FIN) and
    the port would keep accepting after the server ended. The pool's own channels are pipes."""
    if not os.path.isdir("/proc/self/fd"):
        return
    devnull = os.open(os.devnull, os.O_RDWR)
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        try:
            if stat.S_ISSOCK(os.fstat(fd).st_mode):
                # /dev/null in its place rather than a close: the inherited socket objects still
                # name the number, and must not close whatever would reuse it
                os.dup2(devnull, fd)
        except OSError:
            pass  # the listing's own descriptor, gone by now
    os.close(devnull)


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    started = time.thread_time()  # this thread's CPU time: waits are not the client's cost
    args = tuple(_inherited_backend if isinstance(a, _Backend) else a for a in args)
    result = fn(*args)
    cpu_s = time.thread_time() - started
    with contextlib.suppress(Exception):  # housekeeping never costs a job its result
        _trim_if_grown()
    return result, cpu_s


def _resident_bytes() -> int:
    with open("/proc/self/statm", "rb") as statm:
        return int(statm.read().split()[1]) * _PAGE_BYTES


def _trim_if_grown() -> None:
    """Without trimming, a worker's heap would stay at its largest job's working set (about
    75 MB each for long streams, bench/stream_memory.py); trimming after every job costs small
    ones a quarter of their time (TRIM_GROWTH_BYTES)."""
    global _trimmed_resident_bytes
    if _malloc_trim is None:
        return
    try:
        resident = _resident_bytes()
    except OSError:  # no procfs: trim every time
        _malloc_trim(0)
        return
    if resident > _trimmed_resident_bytes + TRIM_GROWTH_BYTES:
        _malloc_trim(0)
        _trimmed_resident_bytes = _resident_bytes()


class FairSlots:
    """`slots` jobs at once. When one ends, the next goes to the waiting client running the fewest
    jobs, and among those to the one served least recently: a client with a queue of jobs does
    not delay another's one job by more than a turn."""

    def __init__(self, slots: int):
        self.free = slots
        self.running: dict[str, int] = {}
        self.waiting: dict[str, deque[asyncio.Future]] = {}
        self._served: dict[str, int] = {}  # client -> the grant it was last served at
        self._grants = 0

    async def acquire(self, client: str) -> None:
        if self.free > 0 and not self.waiting:
            self._grant(client)
            return
        turn = asyncio.get_running_loop().create_future()
        self.waiting.setdefault(client, deque()).append(turn)
        try:
            await turn
        except asyncio.CancelledError:
            if turn.done() and not turn.cancelled():
                self.release(client)  # granted as its waiter left: the next one gets it
            else:
                self._stop_waiting(client, turn)
            raise

    def release(self, client: str) -> None:
        left = self.running.get(client, 1) - 1
        if left:
            self.running[client] = left
        else:
            self.running.pop(client, None)
            self._forget_if_idle(client)
        self.free += 1
        while self.free > 0 and self.waiting:
            client = min(self.waiting, key=lambda c: (self.running.get(c, 0), self._served.get(c, -1)))
            queue = self.waiting[client]
            turn = queue.popleft()
            if not queue:
                del self.waiting[client]
            if turn.done():  # cancelled (its task is being cancelled, and has not yet left the queue)
                continue
            self._grant(client)
            turn.set_result(None)

    def _grant(self, client: str) -> None:
        self.free -= 1
        self.running[client] = self.running.get(client, 0) + 1
        self._grants += 1
        self._served[client] = self._grants

    def _stop_waiting(self, client: str, turn: asyncio.Future) -> None:
        queue = self.waiting.get(client)
        if queue is not None and turn in queue:
            queue.remove(turn)
            if not queue:
                del self.waiting[client]
        self._forget_if_idle(client)  # also when a release took the cancelled turn off the queue first

    def _forget_if_idle(self, client: str) -> None:
        """A client with nothing running or waiting is no longer remembered (bounded by the clients with jobs)."""
        if client not in self.waiting and client not in self.running:
            self._served.pop(client, None)


class ComputeGate:
    """The compute workers and the admission in front of them (see the module docstring)."""

    PRUNE_ABOVE = 10_000  # forget clients whose budget has refilled, past this many

    def __init__(
        self, slots: int, queue: int, jobs_per_client: int, budget_s_per_minute: float, processes: bool = True
    ):
        self.slots = slots
        self.queue = queue
        self.jobs_per_client = jobs_per_client
        self.budget_s = budget_s_per_minute
        self.processes = processes
        self.backend: Any = None
        # Threads until the backend is attached (nothing computes before; tests without one).
        self.executor: Executor = ThreadPoolExecutor(slots, thread_name_prefix="splice")
        self._slots = FairSlots(slots)
        self.admitted = 0  # queued or running
        self.on_abandoned: Callable[[], Any] = lambda: None  # a job cancelled while queued (never run)
        self._jobs: dict[str, int] = {}
        # CPU seconds per client: a minute's worth at most saved up, refilled evenly
        self._budgets: dict[str, TokenBucket] = {}

    def attach(self, backend: Any) -> None:
        """Fork the worker processes with the loaded backend (call once it is loaded)."""
        self.backend = backend
        if self.processes:
            self.executor.shutdown(wait=False)
            self.executor = self._fork_workers()

    def _fork_workers(self) -> ProcessPoolExecutor:
        global _inherited_backend
        _inherited_backend = self.backend
        started = time.perf_counter()
        # fork: the workers share the loaded arrays instead of loading the database again
        context = multiprocessing.get_context("fork")
        pool = ProcessPoolExecutor(self.slots, mp_context=context, initializer=_worker_started, initargs=(os.getpid(),))
        pids = [pool.submit(os.getpid) for _ in range(self.slots)]  # forks all of them now
        log.info(
            "compute workers started",
            extra={"workers": sorted({f.result() for f in pids}), "s": round(time.perf_counter() - started, 3)},
        )
        return pool

    def worker_pids(self) -> list[int]:
        """The worker processes' ids (empty when computing on threads)."""
        processes = getattr(self.executor, "_processes", None) or {}
        return sorted(processes)

    def _job(self, fn: Callable[..., Any], args: tuple) -> tuple[Callable[..., Any], tuple]:
        """What to send a worker process: the backend by reference, everything else by value."""
        if not isinstance(self.executor, ProcessPoolExecutor) or self.backend is None:
            return fn, args
        if getattr(fn, "__self__", None) is self.backend:
            fn = _OnBackend(fn.__name__)
        return fn, tuple(_Backend() if a is self.backend else a for a in args)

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
        """`fn(*args)` in a compute worker for `client`, or a ServiceError saying why not now."""
        self._admit(client)
        self.admitted += 1
        self._jobs[client] = self._jobs.get(client, 0) + 1
        done_here = True  # False once the executor owns the job's end (slot, counts, charge)
        try:
            try:
                await self._slots.acquire(client)
            except asyncio.CancelledError:  # its client left: the job never starts
                self.on_abandoned()
                raise
            fn, args = self._job(fn, args)
            try:
                future = asyncio.get_running_loop().run_in_executor(self.executor, _timed, fn, *args)
            except BrokenProcessPool:
                self._slots.release(client)
                raise self._replace_broken_pool() from None
            done_here = False
            future.add_done_callback(lambda f: self._finished(client, f))
            try:
                result, _ = await asyncio.shield(future)
            except BrokenProcessPool:
                raise self._replace_broken_pool() from None
            return result
        finally:
            if done_here:
                self._release(client)

    def _replace_broken_pool(self) -> ServiceError:
        """A worker died: its jobs fail (503), and new ones go to freshly forked workers."""
        broken = self.executor
        if isinstance(broken, ProcessPoolExecutor) and getattr(broken, "_broken", False):
            log.error("a compute worker died; forking new workers", extra={"reason": str(broken._broken)})
            broken.shutdown(wait=False, cancel_futures=True)
            self.executor = self._fork_workers()
        return worker_lost()

    def _finished(self, client: str, future: asyncio.Future) -> None:
        self._slots.release(client)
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
