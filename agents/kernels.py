"""Optional numba kernels for the controllers: each law as one compiled loop over the arms.

A law's formulas are written once, elementwise, on an observation's entries (see
:mod:`agents.errors`); the numpy path evaluates them on whole field-major arrays and
the compiled loop on one arm at a time, copying the arm's observation row into a
float64 buffer first (so float32 observations are read as they are, with no
converted copy of the batch). The loops themselves live beside their law
(``backstepping_loop``, ``pd_loop``); this module compiles them.

Why: at 4096 envs on the paper network the compiled backstepping loop takes ≈0.9 ms
against ≈1.5 ms for the numpy path (whose time goes to ~100 array operations of
12 288 elements each, plus a transposed copy of the observations), and at one env
≈1 µs against ≈50 µs of numpy per-call overhead (measured with
``sync-env bench --only controller`` and its numpy twin on the 2-core reference
machine).

The JIT is optional and follows :mod:`sync_env.kernels`: no numba, or
``SYNC_ENV_DISABLE_JIT=1`` / ``NUMBA_DISABLE_JIT=1`` at the controller's construction,
and the laws run on numpy, with the same bits. Compiled code is cached on disk, keyed
on every source file the loops inline.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any

from sync_env import kernels as env_kernels

Factory = Callable[..., Callable[..., None]]


def available() -> bool:
    """True when the compiled loops can be used here (numba installed, not disabled)."""
    return env_kernels.jit_unavailable_reason() is None


@functools.cache
def _compile() -> tuple[Callable[[Callable[..., Any]], Any], dict[str, str]]:
    """numba's compile function, after registering every function the loops inline."""
    from numba.extending import register_jitable

    from agents import backstepping, errors, pd, rbf
    from sync_env import robot

    # Inlined into the loop at numba's IR level: as plain calls, the laws' calls (a
    # dozen arguments and a returned tuple each) cost 6x the PD loop's arithmetic and
    # 2.4x the backstepping loop's. consensus_error, called several times per law, is
    # left a call: numba's inliner mis-renames the loop variables of a function it
    # inlines twice into one caller (NumbaIRAssumptionWarning), and the call is cheap.
    inlined = (
        robot.two_link_coriolis,
        errors.virtual_control_terms,
        backstepping.two_link_backstepping,
        pd.pd_torque,
    )
    for fn in inlined:
        register_jitable(inline="always")(fn)
    register_jitable(errors.consensus_error)
    env_kernels.load()  # registers robot.two_link_terms (as a call, like the core's kernels)
    compile_fn, status = env_kernels.compiler((robot, errors, backstepping, pd, rbf, sys.modules[__name__]))
    return compile_fn, status


def cache_status() -> str:
    """ "disk", or why compiled code is not cached on disk (compiles nothing)."""
    return _compile()[1]["cache"]


@functools.cache
def kernel(factory: Factory, *key: Any) -> Any:
    """The compiled loop ``factory(*key)`` (compiled on first call, per argument types)."""
    return _compile()[0](factory(*key))


__all__ = ["available", "cache_status", "kernel"]
