"""Output arrays reused once nothing outside refers to them.

A step at 4096 envs allocates about 6 MB of outputs (observations, the new state,
torques); glibc's malloc hands such blocks back to the kernel when they are freed and
takes fresh pages for the next step, and every first touch of a fresh page is a page
fault: about 1300 per step, 1.8 ms of a 6.5 ms ``rl`` step (measured, 1 thread), spent
in the kernel, not in arithmetic. :class:`Recycler` keeps the last few arrays of each
shape and hands one out again only when its reference count shows that no one else
holds it (nor a view of it: a view refers to its base), so a caller who keeps an
observation keeps it intact, and one who drops it lets the next step write into the
same, already mapped, pages. This changes no value: every array handed out is written
in full by the stage that asked for it, as a fresh ``np.empty`` would be.
"""

from __future__ import annotations

import sys

import numpy as np
from numpy.typing import DTypeLike, NDArray

_UNREFERENCED = 3  # the pool's list, the loop variable, getrefcount's own argument


def _counts_work() -> bool:
    """Whether reference counts read as above here (CPython's do; elsewhere nothing is reused)."""
    pool, held = [np.empty(1)], []
    free = all(sys.getrefcount(a) == _UNREFERENCED for a in pool)
    held.append(pool[0][:])  # a view refers to its base
    return free and all(sys.getrefcount(a) > _UNREFERENCED for a in pool)


_REUSE = _counts_work()


class Recycler:
    """``empty(shape, dtype)``: an uninitialised array, one of the last ``keep`` of that
    shape and dtype when nothing else refers to it, else a new one."""

    def __init__(self, keep: int = 4) -> None:
        self._keep = keep
        self._pools: dict[tuple[tuple[int, ...], np.dtype], list[NDArray]] = {}

    def empty(self, shape: tuple[int, ...], dtype: DTypeLike = np.float64) -> NDArray:
        key = (tuple(shape), np.dtype(dtype))
        pool = self._pools.get(key)
        if pool is None:
            pool = self._pools[key] = []
        if _REUSE:
            for arr in pool:
                if sys.getrefcount(arr) == _UNREFERENCED:
                    return arr
        arr = np.empty(key[0], dtype=key[1])
        if len(pool) < self._keep:
            pool.append(arr)
        else:  # the oldest (most likely kept for good) makes room
            pool.pop(0)
            pool.append(arr)
        return arr
