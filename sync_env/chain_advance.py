"""The per-arm pieces of a model's own compiled control-period step (the contract of
:func:`sync_env.kernels.advance_two_link`, which :meth:`SyncCore` binds as the "model
kernel"): clip one arm's torque to the per-joint limits and add the external torque,
combine the model's RK4 stages (:func:`rk4_update`), check the arm against the bounds. The planar arm's
(:func:`sync_env.planar_arm.advance_planar`) and the URDF chain's
(:func:`sync_env.chain_dynamics.advance_chain`) steps share them; plain Python, compiled
into each by :func:`compile_model_kernels`."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

from sync_env import kernels


def clip_arm_torque(tau, external, limit, b, i, applied, t):  # type: ignore[no-untyped-def]
    """Clip arm (b, i)'s torque tau[b, i] (n,) to ±limit (n,) N·m into applied[b, i], and
    into t (n,) the torque the plant gets (plus external[b, i], unless external is None).
    Returns whether some joint was clipped."""
    hit = False
    for k in range(t.shape[0]):
        tk = min(max(tau[b, i, k], -limit[k]), limit[k])
        applied[b, i, k] = tk
        hit = hit or tk != tau[b, i, k]
        t[k] = tk if external is None else tk + external[b, i, k]
    return hit


def rk4_update(yq, yv, k1, k2, k3, k4, k2q, k3q, k4q, h, q_out, qd_out):  # type: ignore[no-untyped-def]
    """The RK4 step's end of one arm (n,): yq += (h/6)(yv + 2 k2q + 2 k3q + k4q), yv +=
    (h/6)(k1 + 2 k2 + 2 k3 + k4) (:func:`sync_env.integrator.rk4_zoh`'s order), copied to
    q_out, qd_out (which may hold k2q and k3q: each entry is read before it is written)."""
    for i in range(yq.shape[0]):
        yq[i] = yq[i] + (h / 6.0) * (yv[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i])
        yv[i] = yv[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        q_out[i] = yq[i]
        qd_out[i] = yv[i]


def within_bounds(q, qd, position_bound, speed_bound):  # type: ignore[no-untyped-def]
    """Every |q_k| ≤ position_bound and |q̇_k| ≤ speed_bound of one arm (n,) (False for a NaN)."""
    ok = True
    for k in range(q.shape[0]):
        ok = ok and abs(q[k]) <= position_bound and abs(qd[k]) <= speed_bound
    return ok


@functools.cache
def _register(fn: Callable[..., Any]) -> None:
    from numba.extending import register_jitable

    register_jitable(fn)


def compile_model_kernels(
    module: ModuleType, helpers: Sequence[Callable[..., Any]], model_kernels: Sequence[Callable[..., Any]]
) -> tuple[Any, ...] | None:
    """``model_kernels`` compiled by :func:`sync_env.kernels.compiler` (disk-cached on
    the sources of ``module`` and this file) with this file's helpers and ``helpers``
    (plain functions of ``module`` they call) registered with numba once; None without numba."""
    if kernels.jit_unavailable_reason() is not None:
        return None
    for fn in (clip_arm_torque, rk4_update, within_bounds, *helpers):
        _register(fn)
    compile_fn, _status = kernels.compiler(modules=(module, sys.modules[__name__]))
    return tuple(compile_fn(fn) for fn in model_kernels)


__all__ = ["clip_arm_torque", "compile_model_kernels", "rk4_update", "within_bounds"]
