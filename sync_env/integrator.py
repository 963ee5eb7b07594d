"""Fixed-step RK4 under a zero-order hold on the torque (pure functions).

One RK4 per backend, the same stages in the same order:

- :func:`rk4_zoh`, the numpy backend, works for any :class:`~sync_env.robot.LagrangianModel`
  on joint arrays (B, m, n), through ``model.forward_dynamics`` (for the two-link arm,
  :func:`sync_env.robot.two_link_accel`).
- :func:`rk4_two_link_step`, the compiled backend, is the two-link arm's step written
  on scalars (one joint component per argument, no arrays: numba keeps every stage in
  registers, where small arrays would cost a heap allocation each) on top of the same
  :func:`sync_env.robot.two_link_accel`, with viscous friction as an argument. It runs
  in the innermost loop, over arms, of :mod:`sync_env.kernels` (substeps outside it, so
  LLVM vectorises the arms), and agrees with :func:`rk4_zoh` bit for bit, with and
  without friction (tests/test_vector_env.py, tests/test_kernel.py check it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sync_env.arrays import FloatArray
from sync_env.perturbations import FrictionModel
from sync_env.robot import LagrangianModel, TwoLinkArm, two_link_accel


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


def rk4_two_link_step(q1, q2, qd1, qd2, tau1, tau2, c1, c2, viscous, m1, m2, l1, l2, g0, h):  # type: ignore[no-untyped-def]
    """One RK4 step of ``h`` s of one two-link arm, elementwise: the stages of
    :func:`rk4_zoh`, in its order of operations.

    Arguments are joint components (scalars, or arrays that broadcast together):
    angles rad, velocities rad/s, torques N·m (held), viscous friction coefficients
    c1, c2 N·m·s/rad, applied (τ − c ⊙ q̇ at every stage, as
    :class:`~sync_env.perturbations.FrictionModel` does) only where ``viscous`` is
    True (a select, not a multiplication by 0, so a non-finite q̇ without friction
    stays exactly what the plain arm gives); parameters as in
    :class:`~sync_env.robot.TwoLinkParams`. Returns (q1, q2, q̇1, q̇2) after h s.
    No loop inside: the compiled kernels call it in their innermost loop over arms,
    which LLVM then vectorises.
    """
    t1 = tau1 - c1 * qd1 if viscous else tau1
    t2 = tau2 - c2 * qd2 if viscous else tau2
    k1v1, k1v2 = two_link_accel(q1, q2, qd1, qd2, t1, t2, m1, m2, l1, l2, g0)
    k2q1 = qd1 + 0.5 * h * k1v1
    k2q2 = qd2 + 0.5 * h * k1v2
    t1 = tau1 - c1 * k2q1 if viscous else tau1
    t2 = tau2 - c2 * k2q2 if viscous else tau2
    k2v1, k2v2 = two_link_accel(
        q1 + 0.5 * h * qd1, q2 + 0.5 * h * qd2, k2q1, k2q2, t1, t2, m1, m2, l1, l2, g0
    )
    k3q1 = qd1 + 0.5 * h * k2v1
    k3q2 = qd2 + 0.5 * h * k2v2
    t1 = tau1 - c1 * k3q1 if viscous else tau1
    t2 = tau2 - c2 * k3q2 if viscous else tau2
    k3v1, k3v2 = two_link_accel(
        q1 + 0.5 * h * k2q1, q2 + 0.5 * h * k2q2, k3q1, k3q2, t1, t2, m1, m2, l1, l2, g0
    )
    k4q1 = qd1 + h * k3v1
    k4q2 = qd2 + h * k3v2
    t1 = tau1 - c1 * k4q1 if viscous else tau1
    t2 = tau2 - c2 * k4q2 if viscous else tau2
    k4v1, k4v2 = two_link_accel(q1 + h * k3q1, q2 + h * k3q2, k4q1, k4q2, t1, t2, m1, m2, l1, l2, g0)
    q1 = q1 + (h / 6.0) * (qd1 + 2.0 * k2q1 + 2.0 * k3q1 + k4q1)
    q2 = q2 + (h / 6.0) * (qd2 + 2.0 * k2q2 + 2.0 * k3q2 + k4q2)
    qd1 = qd1 + (h / 6.0) * (k1v1 + 2.0 * k2v1 + 2.0 * k3v1 + k4v1)
    qd2 = qd2 + (h / 6.0) * (k1v2 + 2.0 * k2v2 + 2.0 * k3v2 + k4v2)
    return q1, q2, qd1, qd2


def rk4_two_link(q1, q2, qd1, qd2, tau1, tau2, m1, m2, l1, l2, g0, h, substeps, c1=0.0, c2=0.0):  # type: ignore[no-untyped-def]
    """``substeps`` RK4 steps of ``h`` s of one frictionless two-link arm (viscous
    friction c1, c2 N·m·s/rad when either is > 0), elementwise: repeated
    :func:`rk4_two_link_step`. Returns (q1, q2, q̇1, q̇2) after ``substeps``·h s."""
    viscous = c1 > 0 or c2 > 0
    for _ in range(substeps):
        q1, q2, qd1, qd2 = rk4_two_link_step(
            q1, q2, qd1, qd2, tau1, tau2, c1, c2, viscous, m1, m2, l1, l2, g0, h
        )
    return q1, q2, qd1, qd2


def elementwise_rk4(model: LagrangianModel) -> Callable[..., Any] | None:
    """The elementwise RK4 of ``model`` when it has one: the two-link arm, alone or
    inside a :class:`~sync_env.perturbations.FrictionModel` (viscous friction is an
    argument of :func:`rk4_two_link`); any other model goes through :func:`rk4_zoh`."""
    inner = model.model if isinstance(model, FrictionModel) else model
    return rk4_two_link if type(inner) is TwoLinkArm else None
