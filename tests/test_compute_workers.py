"""The compute gate's worker processes (server/compute.py), in this process: jobs run forked with
the backend inherited, long GIL-holding calls leave the event loop free, library errors arrive
whole, a dead worker costs one 503, and workers hold no sockets and end with the server."""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import os
import pickle
import socket
import subprocess
import sys
import threading
import time

import motionsplice.core.body_partition
import motionsplice.method.action_space
import motionsplice.method.pseudo_blending  # noqa: F401  (registers their error classes)
import numpy as np
import pytest
from motionsplice.errors import MotionspliceError, RequestError, UnreachableTargetError
from motionsplice.server import compute
from motionsplice.server.compute import ComputeGate, FairSlots
from motionsplice.server.errors import ServiceError


class FakeBackend:
    """Something a pickle cannot carry (a lock), so only an inherited copy can answer."""

    def __init__(self):
        self.lock = threading.Lock()
        self.values = np.arange(1000.0)

    def total(self, scale: float) -> tuple[int, float]:
        return os.getpid(), float(self.values.sum() * scale)

    def refuse(self, hand: str) -> None:
        raise UnreachableTargetError(hand, [0, 9, 9], [0.1, 1.2, 0.5], 8.1)


def hold_the_gil(n: int) -> int:
    return sum(range(n))  # one C call: a thread running it keeps the GIL throughout


def gate(processes: bool = True, slots: int = 1) -> ComputeGate:
    return ComputeGate(slots, queue=4, jobs_per_client=4, budget_s_per_minute=0, processes=processes)


async def _max_loop_lag_s(job: asyncio.Future) -> float:
    lag = 0.0
    while not job.done():
        before = time.perf_counter()
        await asyncio.sleep(0.005)
        lag = max(lag, time.perf_counter() - before - 0.005)
    await job
    return lag


def _lag_while_holding_the_gil(processes: bool) -> tuple[float, float]:
    async def main():
        g = gate(processes)
        g.attach(FakeBackend())
        try:
            started = time.perf_counter()
            lag = await _max_loop_lag_s(asyncio.ensure_future(g.run("a", hold_the_gil, 60_000_000)))
            return lag, time.perf_counter() - started
        finally:
            g.shutdown()

    return asyncio.run(main())


def test_a_job_runs_in_a_forked_worker_on_the_inherited_backend():
    async def main():
        g = gate()
        backend = FakeBackend()
        g.attach(backend)
        try:
            pid, total = await g.run("a", backend.total, 2.0)
            pid_again, total_again = await g.run("a", FakeBackend.total, backend, 3.0)  # backend as an argument
            return g.worker_pids(), pid, total, pid_again, total_again
        finally:
            g.shutdown()

    workers, pid, total, pid_again, total_again = asyncio.run(main())
    assert pid != os.getpid() and pid in workers and pid_again == pid
    assert total == 2.0 * 499500 and total_again == 3.0 * 499500


def test_a_long_gil_holding_job_leaves_the_event_loop_free():
    lag_s, took_s = _lag_while_holding_the_gil(processes=True)
    assert took_s > 0.3, "the job must be long enough to show a stall"
    assert lag_s < 0.1, f"the event loop stalled {lag_s * 1e3:.0f} ms during a {took_s:.2f} s job"


def test_on_threads_the_same_job_stalls_the_event_loop():
    # What the processes are for: the guard above fails when computing on threads.
    lag_s, took_s = _lag_while_holding_the_gil(processes=False)
    assert lag_s > 0.5 * took_s > 0.15, (lag_s, took_s)


def every_library_error_class() -> list[type[MotionspliceError]]:
    found, todo = [], [MotionspliceError]
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return found


@pytest.mark.parametrize("cls", every_library_error_class(), ids=lambda c: c.__name__)
def test_library_errors_survive_pickling(cls):
    if cls is UnreachableTargetError:
        error = cls("left", [0, 9, 9], [0.1, 1.2, 0.5], 8.1)
    elif issubclass(cls, RequestError):
        error = cls("no such walk", code="unknown_locomotion", details={"known": ["walk"]})
    else:
        error = cls.__new__(cls)
        Exception.__init__(error, "what went wrong")
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is cls and str(again) == str(error) and again.code == error.code
    assert getattr(again, "details", None) == getattr(error, "details", None)


def test_a_library_error_in_a_worker_arrives_whole():
    async def main():
        g = gate()
        backend = FakeBackend()
        g.attach(backend)
        try:
            await g.run("a", backend.refuse, "left")
        finally:
            g.shutdown()

    with pytest.raises(UnreachableTargetError) as caught:
        asyncio.run(main())
    assert caught.value.code == "target_unreachable" and caught.value.details["distance_m"] == 8.1


def test_a_killed_worker_costs_its_job_a_503_and_the_next_job_runs():
    async def main():
        g = gate()
        backend = FakeBackend()
        g.attach(backend)
        try:
            running = asyncio.ensure_future(g.run("a", time.sleep, 5))
            await asyncio.sleep(0.3)
            (victim,) = g.worker_pids()
            os.kill(victim, 9)
            with pytest.raises(ServiceError) as lost:
                await running
            pid, _ = await g.run("a", backend.total, 1.0)
            return lost.value, victim, pid, g.admitted
        finally:
            g.shutdown()

    lost, victim, pid, admitted = asyncio.run(main())
    assert lost.status == 503 and lost.code == "busy" and lost.headers["Retry-After"] == "1"
    assert pid != victim and admitted == 0


_HEAP_HELD: list[int] = []
MB = 2**20
BLOCK_BYTES = 64 * 1024
M_MMAP_THRESHOLD = -3  # mallopt's parameter (glibc malloc.h)


def _libc() -> ctypes.CDLL:
    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    return libc


def leave_free_heap(free_bytes: int) -> int:
    """Touch twice free_bytes of heap in 64 KB blocks (the mmap threshold pinned above them, so
    they come from the heap whatever glibc's tunables) and free every other one: the held ones
    keep the freed ones from merging into the heap's top, so those pages stay resident until
    malloc_trim. The resident bytes then."""
    libc = _libc()
    libc.mallopt(M_MMAP_THRESHOLD, 4 * MB)
    blocks = [libc.malloc(BLOCK_BYTES) for _ in range(2 * free_bytes // BLOCK_BYTES)]
    for block in blocks:
        ctypes.memset(block, 1, BLOCK_BYTES)
    for block in blocks[::2]:
        libc.free(block)
    _HEAP_HELD.extend(blocks[1::2])
    return compute._resident_bytes()


@pytest.mark.skipif(not hasattr(ctypes.CDLL(None), "malloc_trim"), reason="needs glibc's malloc_trim")
def test_a_worker_trims_its_heap_only_when_a_job_left_much_of_it():
    """After a job, a worker hands free heap pages back once its resident set grew by
    TRIM_GROWTH_BYTES since its last trim: a small job's leftovers stay (trimming after every
    splice cost it a quarter of its time), a large one's go back at once."""
    bound = compute.TRIM_GROWTH_BYTES
    small_free, large_free = bound // 5, 2 * bound  # resident growth 0.4x and 4x the bound

    async def main():
        g = gate()
        g.attach(FakeBackend())
        try:
            await g.run("a", compute._resident_bytes)  # the first job sets the worker's baseline
            before = await g.run("a", compute._resident_bytes)
            small = await g.run("a", leave_free_heap, small_free)
            after_small = await g.run("a", compute._resident_bytes)
            large = await g.run("a", leave_free_heap, large_free)
            after_large = await g.run("a", compute._resident_bytes)
            return before, small, after_small, large, after_large
        finally:
            g.shutdown()

    before, small, after_small, large, after_large = asyncio.run(main())
    assert small > before + 1.5 * small_free and after_small > small - MB  # kept: under the bound
    # handed back: most of the large job's free heap (it reuses some of the small one's)
    assert large > after_small + 3 * large_free // 2 and after_large < large - 3 * large_free // 4


def test_workers_hold_none_of_the_servers_sockets():
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]

    async def main():
        g = gate()
        g.attach(FakeBackend())
        try:
            listener.close()
            # With a worker still holding a copy, the kernel would accept this connection.
            with pytest.raises(ConnectionRefusedError):
                socket.create_connection(("127.0.0.1", port), timeout=2).close()
            await g.run("a", os.getpid)
        finally:
            g.shutdown()

    asyncio.run(main())


WORKER_PARENT = """
import asyncio, os, sys, time
from motionsplice.server.compute import ComputeGate, FairSlots
async def main():
    gate = ComputeGate(2, 4, 4, 0, processes=True)
    gate.attach(object())
    await gate.run("a", os.getpid)
    print(*gate.worker_pids(), flush=True)
    time.sleep(60)
asyncio.run(main())
"""


def test_workers_end_when_the_server_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", WORKER_PARENT], stdout=subprocess.PIPE, text=True)
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert len(workers) == 2 and all(os.path.exists(f"/proc/{pid}") for pid in workers)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
            time.sleep(0.05)
        assert not any(_alive(pid) for pid in workers)
    finally:
        parent.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_client_with_a_queue_of_jobs_delays_another_clients_job_by_one_turn_at_most():
    async def main() -> list[str]:
        slots = FairSlots(1)
        order = []

        async def job(client: str, name: str) -> None:
            await slots.acquire(client)
            order.append(name)
            await asyncio.sleep(0.01)
            slots.release(client)

        greedy = [asyncio.ensure_future(job("a", f"a{i}")) for i in range(4)]
        await asyncio.sleep(0)  # a0 runs, a1-a3 wait
        other = asyncio.ensure_future(job("b", "b0"))
        await asyncio.gather(*greedy, other)
        return order

    assert asyncio.run(main()) == ["a0", "b0", "a1", "a2", "a3"]


@pytest.mark.parametrize("left_before_the_release", [True, False])
def test_a_waiting_job_that_is_cancelled_gives_its_turn_on(left_before_the_release):
    """A cancelled waiter's turn goes to the next one, whether its task has left the queue by the
    release or not yet: its turn is cancelled at once, the task leaves only on its next step, and a
    release in between (a job ending in the same loop turn, as at a shutdown) must skip it, not fail
    to hand it the slot (asyncio's InvalidStateError, logged at a SIGTERM in a full run)."""

    async def main():
        slots = FairSlots(1)
        await slots.acquire("a")
        leaving = asyncio.ensure_future(slots.acquire("b"))
        staying = asyncio.ensure_future(slots.acquire("c"))
        await asyncio.sleep(0)
        leaving.cancel()
        if left_before_the_release:
            await asyncio.sleep(0)
        slots.release("a")
        await asyncio.wait_for(staying, 1)
        with contextlib.suppress(asyncio.CancelledError):
            await leaving
        slots.release("c")
        return slots.free, slots.running, slots.waiting

    assert asyncio.run(main()) == (1, {}, {})


@pytest.mark.parametrize("released_before_it_left", [False, True])
def test_a_client_whose_last_waiter_is_cancelled_is_forgotten(released_before_it_left):
    """FairSlots remembers when a client was last served only while it has jobs running or
    waiting (bounded by those, not by every address seen): also when its last waiter gives up,
    whether a release takes its cancelled turn off the queue first or not."""

    async def main():
        slots = FairSlots(1)
        await slots.acquire("a")  # a runs
        second = asyncio.ensure_future(slots.acquire("a"))  # a's next job waits ...
        other = asyncio.ensure_future(slots.acquire("b"))  # ... and so does b's
        await asyncio.sleep(0)
        slots.release("a")  # b was never served: its turn first, a's job still waits
        await asyncio.wait_for(other, 1)
        remembered = "a" in slots._served
        second.cancel()  # a gives up
        if released_before_it_left:
            slots.release("b")  # in the same loop turn: the release finds the turn cancelled
        with contextlib.suppress(asyncio.CancelledError):
            await second
        if not released_before_it_left:
            slots.release("b")
        return remembered, slots._served, slots.waiting, slots.running, slots.free

    remembered, served, waiting, running, free = asyncio.run(main())
    assert remembered  # while a's job waited, its last turn counted
    assert (served, waiting, running, free) == ({}, {}, {}, 1)
