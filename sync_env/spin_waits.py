"""The thread pool's compiled waits (see :mod:`sync_env.thread_pool`): spinning reads of
a sequence number that hold no GIL, and the stores that end them. Imported only where
numba is in use; cached on disk like the kernels, so a process loads them instead of
compiling them (0.6 s CPU)."""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

import numba
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

YIELD_EVERY = 256
"""Flag loads between two ``sched_yield`` calls in a spin (about 0.1 µs of loads, then
the call): on a machine where every core is taken, a spinning thread lets the thread
that would use its core run, instead of holding the core for its whole spin."""


def _has_sched_yield() -> bool:
    try:
        return hasattr(ctypes.CDLL(ctypes.util.find_library("c")), "sched_yield")
    except (OSError, TypeError):
        return False


HAS_SCHED_YIELD = _has_sched_yield()
"""Whether the C library has ``sched_yield`` (POSIX; Windows has none: a spin there only reads)."""


@intrinsic
def _yield_cpu(typingctx: Any) -> Any:
    """``sched_yield()``, called by its symbol (resolved when the code is loaded, so the
    code can be cached: a ctypes pointer is an address numba will not cache)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        if HAS_SCHED_YIELD:
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.IntType(32), []), "sched_yield"
            )
            builder.call(fn, [])
        return context.get_dummy_value()

    return types.none(), codegen


@intrinsic
def _load_acquire(typingctx: Any, flag: Any) -> Any:
    """flag[0] by an acquire load (an ordinary load could be hoisted out of a loop)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        array = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.load_atomic(array.data, "acquire", 8)

    return types.int64(flag), codegen


@intrinsic
def _store_release(typingctx: Any, flag: Any, value: Any) -> Any:
    """flag[0] = value by a release store."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        array = context.make_array(signature.args[0])(context, builder, args[0])
        builder.store_atomic(args[1], array.data, "release", 8)
        return context.get_dummy_value()

    return types.none(flag, types.int64), codegen


@numba.njit(nogil=True, cache=True)
def spin(flag: Any, value: int, loads: int) -> bool:
    """Whether flag[0] ≥ value within ``loads`` reads of it, yielding the core every
    :data:`YIELD_EVERY` reads."""
    for k in range(loads):
        if _load_acquire(flag) >= value:
            return True
        if k % YIELD_EVERY == YIELD_EVERY - 1:
            _yield_cpu()  # a thread waiting for this core runs first
    return False


@numba.njit(nogil=True, cache=True)
def post_then_spin(posted: Any, v: int, flag: Any, value: int, loads: int) -> bool:
    """posted[0] = v (a release store, made after the GIL is let go, so the thread it
    wakes finds the GIL free), then :func:`spin` on flag."""
    _store_release(posted, v)
    return spin(flag, value, loads)


@numba.njit(nogil=True, cache=True)
def acknowledge(ack: Any) -> None:
    """ack[0] = ack[1] (a release store): a kernel that takes an ack argument calls it
    first, so :meth:`sync_env.thread_pool.Pool.run` knows the worker holds no GIL."""
    _store_release(ack, ack[1])
