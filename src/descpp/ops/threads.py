"""The thread count of descpp's numba kernels: torch's, as for every other operator of the network.

numba keeps its own count (by default every core), so without this a user's
``torch.set_num_threads(1)`` left the scans on all cores. And the first parallel loop starts numba's
OpenMP pool, which sets the process's OpenMP thread count, torch's own included: the first
``enhance`` call had silently put torch back on every core.
"""
from __future__ import annotations

import contextlib

import numba
import torch

from . import numba_math  # noqa: F401  (numba.set_num_threads starts the pool: its layer is chosen first)


@contextlib.contextmanager
def torch_threads():
    """Run the enclosed numba kernels on ``torch.get_num_threads()`` threads (capped at numba's pool,
    ``NUMBA_NUM_THREADS``) and leave torch's count as it was. Yields numba's count for the kernels
    that split work per thread."""
    n = torch.get_num_threads()
    workers = max(1, min(n, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(workers)
    try:
        yield workers
    finally:
        if torch.get_num_threads() != n:
            torch.set_num_threads(n)
