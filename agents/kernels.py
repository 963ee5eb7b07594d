"""Optional numba kernels for the controllers: each law as one compiled loop over the arms.

A law's formulas are written once, elementwise, on an observation's entries (see
:mod:`agents.errors`); the numpy path evaluates them on whole field-major arrays and
the compiled loop on one arm at a time, copying the arm's observation row into a
float64 buffer first (so float32 observations are read as they are, with no
converted copy of the batch). The loops live beside their law (``backstepping_loop``,
``pd_loop``, ``errors_loop``, and the RBF weight step); this module compiles them.
tests/test_controller_kernels.py checks that both paths give the same bits.

Why numba: both paths timed per call in one run on the paper network (2-core
reference machine, the numba env step timed alongside): backstepping takes ≈4.5 µs
compiled against ≈60 µs on numpy at 1 env, where numpy's per-operation overhead
dominates, and ≈0.43 ms against ≈1.5 ms at 4096 envs (0.24x and 0.83x the env step),
where numpy's ~100 temporaries of 12 288 elements and a transposed copy of the
observations dominate; PD ≈0.2 ms against ≈0.8 ms at 4096 envs. The compiled
loop's own time is mostly its four sin/cos (libm, scalar). ``sync-env bench --only
controller`` times the compiled backstepping law.

The JIT is optional and follows :mod:`sync_env.kernels`: without numba, or with
``SYNC_ENV_DISABLE_JIT=1`` / ``NUMBA_DISABLE_JIT=1`` when the controller is built,
the laws run on numpy. Compiled code is cached on disk, keyed on every source file
the loops inline; a cold compile takes ≈1.5 s for the backstepping loop (with
numba's start-up) and ≈0.3 s for PD.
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
