"""Fixed-step RK4 under a zero-order hold on the torque (pure functions)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sync_env.robot import LagrangianModel

FloatArray = NDArray[np.float64]


def rk4_zoh(
    model: LagrangianModel,
    q: FloatArray,
    qd: FloatArray,
    tau: FloatArray,
    params: FloatArray,
    dt: float,
    substeps: int,
) -> tuple[FloatArray, FloatArray]:
    """Advance (q, q̇) by one control period ``dt`` s with τ held constant.

    Takes ``substeps`` classical RK4 steps of dt / substeps. Shapes: q, q̇, τ are
    (B, m, n); ``params`` broadcasts against (B, m). Returns new arrays.
    """
    h = dt / substeps

    def f(q_: FloatArray, qd_: FloatArray) -> FloatArray:
        return model.forward_dynamics(q_, qd_, tau, params)

    for _ in range(substeps):
        k1v = f(q, qd)
        k1q = qd
        k2q = qd + 0.5 * h * k1v
        k2v = f(q + 0.5 * h * k1q, k2q)
        k3q = qd + 0.5 * h * k2v
        k3v = f(q + 0.5 * h * k2q, k3q)
        k4q = qd + h * k3v
        k4v = f(q + h * k3q, k4q)
        q = q + (h / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
        qd = qd + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return q, qd
