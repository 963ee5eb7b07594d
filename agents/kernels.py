"""The laws' two backends behind one interface, and the numba compile machinery.

A law is written once, elementwise (:mod:`sync_env.agents.errors`): ``law(fields, gains, out,
config)`` reads the observation entries ``fields[j]`` (offsets from
:mod:`sync_env.agents.layout`) and the follower's parameters ``gains[j]`` and writes its
outputs ``out[c]``. :class:`ArmLaw` runs it on either backend:

- "numba": one compiled loop over the arms (:func:`arm_loop`), which copies each arm's
  observation row into a float64 buffer (float32 observations are read as they are,
  with no converted copy of the batch) and calls the law on scalars;
- "numpy": the law once on the whole batch, with ``fields`` the field-major
  observations (obs_dim, m, B) (:func:`sync_env.agents.layout.field_major`), ``gains`` (P, m, 1)
  columns and ``out`` (n_out, m, B) blocks.

The two give the same bits (tests/test_controller_kernels.py).

This module knows no law: a law module hands :func:`kernel` a :class:`Jit`, the
functions its loop inlines or calls and the modules whose sources key the disk cache
(its own among them), so the dependency runs law -> kernels only.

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
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sync_env.agents.layout import field_major

from sync_env import kernels as env_kernels

FloatArray = NDArray[np.float64]
Factory = Callable[..., Callable[..., None]]
ElementwiseLaw = Callable[[Any, Any, Any, Any], None]


@dataclass(frozen=True)
class Jit:
    """What a law module's compiled loops need beyond this module.

    Attributes:
        inline: functions inlined into the loop at numba's IR level (as plain calls,
            the laws' calls, a dozen arguments and a returned tuple each, cost 6x the
            PD loop's arithmetic).
        calls: functions compiled as calls (``consensus_error``, called several times
            per law: numba's inliner mis-renames the loop variables of a function it
            inlines twice into one caller, NumbaIRAssumptionWarning).
        modules: the names of the modules of all of them, the law's own included:
            their sources key the disk cache, so an edit of any recompiles (names, not
            module objects, so a controller holding a Jit can be copied and pickled).
    """

    inline: tuple[Callable[..., Any], ...] = ()
    calls: tuple[Callable[..., Any], ...] = ()
    modules: tuple[str, ...] = ()


def available() -> bool:
    """True when the compiled loops can be used here (numba installed, not disabled)."""
    return env_kernels.jit_unavailable_reason() is None


_registered: set[Callable[..., Any]] = set()  # numba overloads are global: register once


def _register(jit: Jit) -> None:
    from numba.extending import register_jitable

    env_kernels.load()  # registers sync_env.robot's two_link_terms (as a call)
    for fn in jit.inline:
        if fn not in _registered:
            register_jitable(inline="always")(fn)
            _registered.add(fn)
    for fn in jit.calls:
        if fn not in _registered:
            register_jitable(fn)
            _registered.add(fn)


@functools.cache
def _compiler(
    modules: tuple[str, ...], inline: tuple[Callable[..., Any], ...] = ()
) -> tuple[Callable[[Callable[..., Any]], Any], dict[str, str]]:
    """numba's compile function with the disk cache keyed on ``modules`` and this file,
    copying ``inline`` into the loops before typing (:func:`sync_env.kernels.compiler`)."""
    return env_kernels.compiler(tuple(sys.modules[name] for name in (*modules, __name__)), inline)


def cache_status(jit: Jit | None = None) -> str:
    """ "disk", or why compiled code is not cached on disk (compiles nothing)."""
    return _compiler(() if jit is None else jit.modules)[1]["cache"]


@functools.cache
def kernel(jit: Jit, factory: Factory, *key: Any) -> Any:
    """The compiled loop ``factory(*key)``, after registering what ``jit`` names
    (compiled on first call, per argument types)."""
    _register(jit)
    return _compiler(jit.modules, jit.inline)[0](factory(*key))


def arm_loop(law: ElementwiseLaw, config: Any) -> Callable[..., None]:
    """The compiled form of an elementwise law: ``loop(obs, gains, out)`` calls
    ``law(row, gains[i], out[b, i], config)`` for every arm, with ``row`` arm (b, i)'s
    observation in float64, for obs (B, m, obs_dim) in float32 or float64, gains
    (m, P) and out (B, m, n_out)."""

    def loop(obs, gains, out):  # type: ignore[no-untyped-def]
        row = np.empty(obs.shape[2])  # one arm's observation, in float64
        for b in range(obs.shape[0]):
            for i in range(obs.shape[1]):
                for j in range(obs.shape[2]):
                    row[j] = obs[b, i, j]
                law(row, gains[i], out[b, i], config)

    return loop


class ArmLaw:
    """An elementwise law on one backend: ``arm_law(obs, gains) -> (B, m, n_out)``.

    Args:
        law: ``law(fields, gains, out, config)``, written once for both backends (see
            the module docstring); registered for inlining into the compiled loop.
        n_out: values the law writes per arm.
        config: compile-time constants (a hashable tuple of ints and bools, e.g.
            :class:`sync_env.agents.layout.Offsets` and a variant flag).
        jit: what the compiled loop needs (the law itself is added to ``jit.inline``).
        compiled: True for the numba backend, False for numpy.
    """

    def __init__(self, law: ElementwiseLaw, n_out: int, config: Any, jit: Jit, compiled: bool) -> None:
        self.law, self.n_out, self.config = law, n_out, config
        self.jit = Jit((*jit.inline, law), jit.calls, jit.modules)
        self.backend = "numba" if compiled else "numpy"
        self._loop: Any = None  # the compiled loop, looked up on the first call
        self._fields: FloatArray | None = None  # the numpy path's field-major buffer

    def __call__(self, obs: NDArray[np.floating], gains: FloatArray) -> FloatArray:
        """The law's outputs (B, m, n_out) for observations (B, m, obs_dim) and the
        followers' parameters ``gains`` (m, P), float64 and C-contiguous."""
        B, m = obs.shape[:2]
        if self.backend == "numba":
            if self._loop is None:  # (kernel's cache key hashes the Jit: ~1 µs a call)
                self._loop = kernel(self.jit, arm_loop, self.law, self.config)
            out = np.empty((B, m, self.n_out))
            self._loop(np.ascontiguousarray(obs), gains, out)  # one compiled layout
            return out
        self._fields = field_major(obs, self._fields)
        blocks = np.empty((self.n_out, m, B))
        self.law(self._fields, gains.T[:, :, None], blocks, self.config)
        return np.ascontiguousarray(blocks.T)


__all__ = ["ArmLaw", "Jit", "arm_loop", "available", "cache_status", "kernel"]
