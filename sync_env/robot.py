"""Batched Lagrangian robot models: M(q) q̈ + C(q, q̇) q̇ + g(q) = τ.

A model is a stateless object with pure functions of batched arrays. Joint arrays
have shape (..., n) with n = ``model.n_dof``; parameters are a ``params`` array of
shape (..., n_params) that broadcasts against the leading dimensions of ``q``
(typically (m, n_params) for m followers, or (B, m, n_params) when each env has its
own randomised plant).

The simulator only talks to :class:`LagrangianModel`, so a second model (an n-link
arm, say) plugs in without touching it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from sync_env.arrays import FloatArray


@runtime_checkable
class LagrangianModel(Protocol):
    """What the simulator, the observations and the controllers need of a robot."""

    name: str
    n_dof: int
    params_type: type

    def stack_params(self, robots: tuple[Any, ...]) -> FloatArray:
        """Turn per-follower parameter objects into an array of shape (m, n_params)."""
        ...

    def mass_matrix(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """M(q), shape (..., n, n), kg·m²."""
        ...

    def coriolis_matrix(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        """C(q, q̇), shape (..., n, n), with Ṁ − 2C skew-symmetric."""
        ...

    def gravity(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """g(q), shape (..., n), N·m."""
        ...

    def forward_dynamics(
        self, q: FloatArray, qd: FloatArray, tau: FloatArray, params: FloatArray
    ) -> FloatArray:
        """q̈ = M⁻¹(τ − C q̇ − g), shape (..., n), rad/s²."""
        ...

    def energy(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        """Kinetic plus potential energy, shape (...), J."""
        ...

    def forward_kinematics(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """Joint positions in the arm's plane, base first, shape (..., n + 1, 2), m."""
        ...

    def reach(self, params: FloatArray) -> FloatArray:
        """Longest distance from the base the tip can reach, shape (...), m."""
        ...


@dataclass(frozen=True)
class TwoLinkParams:
    """Physical parameters of a two-link planar arm with point masses at the link ends.

    Defaults are the paper's Section 4 values.
    """

    m1: float = 1.0  # [kg] mass at the end of link 1
    m2: float = 0.8  # [kg] mass at the end of link 2
    l1: float = 1.0  # [m] length of link 1
    l2: float = 0.8  # [m] length of link 2
    g0: float = 9.81  # [m/s²] gravitational acceleration

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise TypeError(f"TwoLinkParams.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"TwoLinkParams.{f.name} must be finite, got {value}")
            if f.name == "g0":
                if value < 0:
                    raise ValueError(f"TwoLinkParams.g0 must be >= 0 m/s², got {value}")
            elif value <= 0:
                raise ValueError(f"TwoLinkParams.{f.name} must be > 0, got {value}")

    def scaled(self, mass_factor: float = 1.0, length_factor: float = 1.0) -> TwoLinkParams:
        """A copy with both masses and both lengths multiplied by the given factors."""
        return TwoLinkParams(
            m1=self.m1 * mass_factor,
            m2=self.m2 * mass_factor,
            l1=self.l1 * length_factor,
            l2=self.l2 * length_factor,
            g0=self.g0,
        )


# Cody-Waite pieces of π/2: P1 and P2 have 33 significant bits, so n·P1 and n·P2 are
# exact for |n| < 2^20; P3 is the rest (fdlibm's pio2_1, pio2_2, pio2_2t).
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
# fdlibm's minimax polynomials for sin and cos on [−π/4, π/4] (__kernel_sin/__kernel_cos)
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

SINCOS_EXACT_RANGE = 2.0**19 * 1.5707963267948966
"""|x| up to which :func:`sincos`'s range reduction is exact enough for its stated
accuracy, rad (8.2e5 rad; the position bound of every preset is far inside it)."""


def sincos(x):  # type: ignore[no-untyped-def]
    """(sin x, cos x), elementwise, without branches or libm calls (x in rad, scalar
    or array).

    Written with + − × only (and rint/floor), so the compiled loops vectorise it, and
    numpy and numba evaluate the same operations and agree bit for bit. Cody-Waite
    reduction to r = x − n·π/2 in [−π/4, π/4], fdlibm's minimax polynomials on r, and
    the quadrant n mod 4 selected by arithmetic (exact multiplications by 0 and 1).
    Accuracy against libm (measured on 2·10⁵ uniform samples per range up to
    :data:`SINCOS_EXACT_RANGE`; tests/test_kernel.py checks it with hypothesis):
    absolute error ≤ 2⁻⁵³ ≈ 1.1e-16, at most 1 ulp of the result for |x| ≤ 2002 rad
    and 2 ulp beyond (near a zero of sin or cos). Beyond SINCOS_EXACT_RANGE the result
    is not accurate (and NaN once r overflows, |x| ≳ 1e154); NaN or ±inf gives NaN,
    so a diverged state stays non-finite.
    """
    n = np.rint(x * _TWO_OVER_PI)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    z = r * r
    s = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    j = n - 4.0 * np.floor(n * 0.25)  # quadrant 0..3
    hi = np.floor(j * 0.5)  # quadrants 2, 3: both signs flip
    odd = j - 2.0 * hi  # quadrants 1, 3: sin and cos swap
    even = 1.0 - odd
    d = odd - hi
    return (1.0 - 2.0 * hi) * (even * s + odd * c), (1.0 - 2.0 * d * d) * (even * c + odd * s)


def two_link_terms(q1, q2, qd1, qd2, m1, m2, l1, l2, g0):  # type: ignore[no-untyped-def]
    """Elementwise M, C q̇ and g of the two-link arm (docs/theory/index.md §The system).

    Written on scalars-or-arrays so that one formula serves numpy broadcasting and a
    JIT loop alike. Returns (M11, M12, M22, Cqd1, Cqd2, g1, g2).
    """
    s1, c1 = sincos(q1)
    s2, c2 = sincos(q2)
    m2l2 = m2 * l2 * l2
    m2l1l2 = m2 * l1 * l2
    M11 = (m1 + m2) * l1 * l1 + m2l2 + 2.0 * m2l1l2 * c2
    M12 = m2l2 + m2l1l2 * c2
    M22 = m2l2
    h = -m2l1l2 * s2
    # C q̇ with C = [[h q̇2, h (q̇1 + q̇2)], [−h q̇1, 0]]
    Cqd1 = h * qd2 * qd1 + h * (qd1 + qd2) * qd2
    Cqd2 = -h * qd1 * qd1
    g1, g2 = two_link_gravity_trig(s1, c1, s2, c2, m1, m2, l1, l2, g0)
    return M11, M12, M22, Cqd1, Cqd2, g1, g2


def two_link_gravity(q1, q2, m1, m2, l1, l2, g0):  # type: ignore[no-untyped-def]
    """Elementwise g(q) = (g1, g2) of the two-link arm, N·m (scalars or arrays)."""
    g2 = m2 * g0 * l2 * sincos(q1 + q2)[1]
    g1 = (m1 + m2) * g0 * l1 * sincos(q1)[1] + g2
    return g1, g2


def two_link_gravity_trig(s1, c1, s2, c2, m1, m2, l1, l2, g0):  # type: ignore[no-untyped-def]
    """:func:`two_link_gravity` from the joint angles' sines and cosines (the same
    value to rounding; not its bits)."""
    # cos(q1 + q2) from the angles' own sin and cos: where sin q2 and cos q2 are needed
    # anyway (the dynamics), two range reductions instead of three, 1.27x the RK4 kernel
    g2 = m2 * g0 * l2 * (c1 * c2 - s1 * s2)
    g1 = (m1 + m2) * g0 * l1 * c1 + g2
    return g1, g2


def two_link_coriolis(q2, qd1, qd2, m2, l1, l2):  # type: ignore[no-untyped-def]
    """Elementwise entries (C11, C12, C21) of the two-link arm's C(q, q̇); C22 = 0.

    For laws that need C times a vector other than q̇ (a controller's C α); same
    scalars-or-arrays convention as :func:`two_link_terms`.
    """
    h = -m2 * l1 * l2 * sincos(q2)[0]
    return h * qd2, h * (qd1 + qd2), -h * qd1


def two_link_accel(q1, q2, qd1, qd2, tau1, tau2, m1, m2, l1, l2, g0):  # type: ignore[no-untyped-def]
    """Elementwise forward dynamics q̈ = M⁻¹(τ − C q̇ − g) of the two-link arm, rad/s².

    The 2×2 inverse is written out: it is exact and avoids a batched solve.
    """
    M11, M12, M22, Cqd1, Cqd2, g1, g2 = two_link_terms(q1, q2, qd1, qd2, m1, m2, l1, l2, g0)
    r1 = tau1 - Cqd1 - g1
    r2 = tau2 - Cqd2 - g2
    inv_det = 1.0 / (M11 * M22 - M12 * M12)
    return (M22 * r1 - M12 * r2) * inv_det, (M11 * r2 - M12 * r1) * inv_det


class TwoLinkArm:
    """The standard two-link planar arm with point masses at the link ends.

    Joint angles are measured from the horizontal (gravity acts along −y), so
    g1 = (m1+m2) g0 l1 cos q1 + m2 g0 l2 cos(q1+q2). This is the textbook model, not
    the paper's printed M, which has M11 and M12 swapped and is indefinite.
    ``params[..., :]`` holds (m1 [kg], m2 [kg], l1 [m], l2 [m], g0 [m/s²]).
    """

    name: ClassVar[str] = "two_link_arm"
    n_dof: ClassVar[int] = 2
    params_type: ClassVar[type] = TwoLinkParams
    param_names: ClassVar[tuple[str, ...]] = ("m1", "m2", "l1", "l2", "g0")

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self)

    def __hash__(self) -> int:
        return hash(type(self))

    def __repr__(self) -> str:
        return "TwoLinkArm()"

    def stack_params(self, robots: tuple[Any, ...]) -> FloatArray:
        for i, robot in enumerate(robots):
            if not isinstance(robot, TwoLinkParams):
                raise TypeError(f"robot {i} is {type(robot).__name__}; TwoLinkArm needs TwoLinkParams")
        return np.array([[getattr(r, k) for k in self.param_names] for r in robots], dtype=float)

    @staticmethod
    def _unpack(params: FloatArray) -> tuple[FloatArray, ...]:
        return tuple(params[..., k] for k in range(5))

    def mass_matrix(self, q: FloatArray, params: FloatArray) -> FloatArray:
        zeros = np.zeros_like(q[..., 0])
        M11, M12, M22, *_ = two_link_terms(q[..., 0], q[..., 1], zeros, zeros, *self._unpack(params))
        M22 = np.broadcast_to(M22, M11.shape)
        return np.stack([np.stack([M11, M12], -1), np.stack([M12, M22], -1)], -2)

    def coriolis_matrix(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        _m1, m2, l1, l2, _g0 = self._unpack(params)
        C11, C12, C21 = two_link_coriolis(q[..., 1], qd[..., 0], qd[..., 1], m2, l1, l2)
        zero = np.zeros_like(C21)
        return np.stack([np.stack([C11, C12], -1), np.stack([C21, zero], -1)], -2)

    def gravity(self, q: FloatArray, params: FloatArray) -> FloatArray:
        g1, g2 = two_link_gravity(q[..., 0], q[..., 1], *self._unpack(params))
        return np.stack([g1, g2], -1)

    def forward_dynamics(
        self, q: FloatArray, qd: FloatArray, tau: FloatArray, params: FloatArray
    ) -> FloatArray:
        a1, a2 = two_link_accel(
            q[..., 0],
            q[..., 1],
            qd[..., 0],
            qd[..., 1],
            tau[..., 0],
            tau[..., 1],
            *self._unpack(params),
        )
        return np.stack([a1, a2], -1)

    def potential_energy(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """Gravitational potential energy with the base at height 0, J."""
        m1, m2, l1, l2, g0 = self._unpack(params)
        y1 = l1 * np.sin(q[..., 0])
        y2 = y1 + l2 * np.sin(q[..., 0] + q[..., 1])
        return g0 * (m1 * y1 + m2 * y2)

    def energy(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        M = self.mass_matrix(q, params)
        kinetic = 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd)
        return kinetic + self.potential_energy(q, params)

    def forward_kinematics(self, q: FloatArray, params: FloatArray) -> FloatArray:
        _m1, _m2, l1, l2, _g0 = self._unpack(params)
        q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
        elbow = np.stack([l1 * np.cos(q1), l1 * np.sin(q1)], -1)
        tip = elbow + np.stack([l2 * np.cos(q12), l2 * np.sin(q12)], -1)
        base = np.zeros_like(elbow)
        return np.stack([base, elbow, tip], -2)

    def reach(self, params: FloatArray) -> FloatArray:
        return params[..., 2] + params[..., 3]


TWO_LINK_ARM = TwoLinkArm()
