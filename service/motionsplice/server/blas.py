"""BLAS threads pinned per server process (issue 15).

numpy's OpenBLAS starts one thread per core in every process, and its idle threads spin: four
servers (or workers) on two cores then fight, and each takes several times longer to load. A
splice does no large linear algebra (4x4 eigen-problems, small solves), so one thread per
process costs nothing. Pinned two ways:

- the environment (OPENBLAS_NUM_THREADS, OMP_NUM_THREADS, MKL_NUM_THREADS; values already set
  win), so worker processes spawned from here start pinned, before their numpy import;
- this process's own, already loaded BLAS, through threadpoolctl when installed.
"""

from __future__ import annotations

import logging
import os

BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

log = logging.getLogger("motionsplice.server")


def pin_blas_threads(threads: int) -> dict:
    """Limit BLAS/OpenMP to `threads` per process (0: leave them); what was done, for the log."""
    if threads <= 0:
        return {"blas_threads": "default"}
    for name in BLAS_ENV:
        os.environ.setdefault(name, str(threads))
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # children are pinned by the environment; this process keeps its threads
        return {"blas_threads": threads, "runtime": "threadpoolctl missing"}
    threadpool_limits(limits=threads)
    return {"blas_threads": threads, "runtime": "threadpoolctl"}
