"""An n-link planar arm (any n ≥ 1) with rigid links: mass, length, centre of mass and
inertia per link, revolute joints with relative angles, gravity along −y.

With φ_k = q_1 + … + q_k the absolute link angles (φ = T q, T lower-triangular ones),
the kinetic energy is ½ φ̇ᵀ M_φ(φ) φ̇ with

    M_φ[k, j] = β_kj cos(φ_k − φ_j),
    β_kk = m_k c_k² + I_k + l_k² μ_{k+1},   β_kj = l_k (m_j c_j + l_j μ_{j+1})  (k < j),

μ_k = m_k + … + m_n the mass outboard of joint k, c_k the distance of link k's centre of
mass from joint k and I_k its inertia about that centre. In absolute coordinates

    C_φ[k, j] = β_kj sin(φ_k − φ_j) φ̇_j,   g_φ[k] = g0 cos φ_k (m_k c_k + l_k μ_{k+1}),

and Ṁ_φ − 2C_φ = −β_kj sin(φ_k − φ_j)(φ̇_k + φ̇_j) is skew-symmetric. The joint-space
terms are M = Tᵀ M_φ T, C = Tᵀ C_φ T, g = Tᵀ g_φ (T is constant, so skew-symmetry
carries over): each is a suffix sum over the absolute-angle indices. With point masses at
the link ends (c_k = l_k, I_k = 0) and n = 2 this is :class:`sync_env.robot.TwoLinkArm`.

Two backends, one set of formulas: the numpy methods below work on batched arrays
(..., n); :func:`advance_planar`, compiled by numba (:meth:`PlanarArm.compiled_advance`),
builds each arm's M (O(n²)) and solves it by Cholesky (O(n³)) in a loop over the arms.
The two agree to round-off (the summation order differs, and Cholesky against numpy's
LU): tests/test_planar_arm.py bounds the difference after 200 forced, clipped control
steps at 1e-12 rad in q and 1e-10 rad/s in q̇, for n = 1, 2, 5, 10.
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from sync_env import chain_advance
from sync_env.arrays import FloatArray


def _floats(name: str, values: Any, n: int | None, positive: bool) -> tuple[float, ...]:
    out = tuple(float(v) for v in np.atleast_1d(np.asarray(values, dtype=float)))
    if n is not None and len(out) != n:
        raise ValueError(f"PlanarArmParams.{name} has {len(out)} entries; give one per link ({n})")
    for v in out:
        if not math.isfinite(v) or (v <= 0 if positive else v < 0):
            sign = "> 0" if positive else ">= 0"
            raise ValueError(f"PlanarArmParams.{name} entries must be finite and {sign}, got {out}")
    return out


@dataclass(frozen=True)
class PlanarArmParams:
    """Physical parameters of an n-link planar arm, one entry per link (base first).

    ``com`` (distance of each link's centre of mass from its joint, m) defaults to the
    link length and ``inertia`` (about the centre of mass, kg·m²) to 0: point masses at
    the link ends, the two-link arm's convention. ``armature`` (kg·m², default 0) is
    each joint's reflected rotor inertia, added to M's diagonal: it bounds λmin(M)
    from below, which a long chain otherwise drives towards 0 (a stiff, fast tip mode).
    """

    masses: tuple[float, ...] = (1.0, 0.8)  # [kg]
    lengths: tuple[float, ...] = (1.0, 0.8)  # [m]
    com: tuple[float, ...] | None = None  # [m]; None: the link ends
    inertia: tuple[float, ...] | None = None  # [kg·m²]; None: point masses
    armature: tuple[float, ...] | None = None  # [kg·m²]; None: no rotor inertia
    g0: float = 9.81  # [m/s²]

    def __post_init__(self) -> None:
        masses = _floats("masses", self.masses, None, positive=True)
        n = len(masses)
        if n < 1:
            raise ValueError("PlanarArmParams needs at least one link")
        object.__setattr__(self, "masses", masses)
        object.__setattr__(self, "lengths", _floats("lengths", self.lengths, n, positive=True))
        com = self.lengths if self.com is None else _floats("com", self.com, n, positive=False)
        object.__setattr__(self, "com", com)
        inertia = (0.0,) * n if self.inertia is None else _floats("inertia", self.inertia, n, positive=False)
        object.__setattr__(self, "inertia", inertia)
        armature = (
            (0.0,) * n if self.armature is None else _floats("armature", self.armature, n, positive=False)
        )
        object.__setattr__(self, "armature", armature)
        if isinstance(self.g0, bool) or not isinstance(self.g0, (int, float)) or not math.isfinite(self.g0):
            raise ValueError(f"PlanarArmParams.g0 must be a finite number of m/s², got {self.g0!r}")
        if self.g0 < 0:
            raise ValueError(f"PlanarArmParams.g0 must be >= 0 m/s², got {self.g0}")
        object.__setattr__(self, "g0", float(self.g0))

    @property
    def n_links(self) -> int:
        return len(self.masses)

    @classmethod
    def uniform(
        cls, n: int, mass: float = 1.0, length: float = 1.0, armature: float = 0.0, g0: float = 9.81
    ) -> PlanarArmParams:
        """n equal slender rods (centre of mass mid-link, inertia m l²/12): ``mass`` kg and
        ``length`` m per link, ``armature`` kg·m² per joint."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer number of links, got {n!r}")
        return cls(
            masses=(mass,) * n,
            lengths=(length,) * n,
            com=(0.5 * length,) * n,
            inertia=(mass * length * length / 12.0,) * n,
            armature=(armature,) * n,
            g0=g0,
        )

    def scaled(self, mass_factor: float = 1.0, length_factor: float = 1.0) -> PlanarArmParams:
        """A copy with masses × mass_factor and lengths (and centres of mass) ×
        length_factor; inertias scale as mass · length² (the armature is the motors': kept)."""
        return PlanarArmParams(
            masses=tuple(m * mass_factor for m in self.masses),
            lengths=tuple(v * length_factor for v in self.lengths),
            com=tuple(v * length_factor for v in self.com),  # type: ignore[union-attr]
            inertia=tuple(v * mass_factor * length_factor**2 for v in self.inertia),  # type: ignore[union-attr]
            armature=self.armature,
            g0=self.g0,
        )


# ----------------------------------------------------------------------------- numpy


def _coefficients(params: FloatArray, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(β (..., n, n) kg·m², γ (..., n) kg·m, g0 (...)) from params (..., 5n + 1)."""
    m, l, c, inertia = (params[..., k * n : (k + 1) * n] for k in range(4))
    outboard = np.cumsum(m[..., ::-1], axis=-1)[..., ::-1]  # μ_k = m_k + … + m_n
    beyond = np.concatenate([outboard[..., 1:], np.zeros_like(outboard[..., :1])], axis=-1)  # μ_{k+1}
    gamma = m * c + l * beyond
    diag = m * c * c + inertia + l * l * beyond
    idx = np.arange(n)
    # β_kj = l_min · γ_max off the diagonal (k < j: l_k γ_j)
    lo, hi = np.minimum.outer(idx, idx), np.maximum.outer(idx, idx)
    beta = l[..., lo] * gamma[..., hi]
    beta[..., idx, idx] = diag
    return beta, gamma, params[..., 5 * n]


def _suffix(a: FloatArray, axis: int) -> FloatArray:
    """Suffix sums along ``axis``: out[a] = Σ_{k ≥ a} in[k] (multiplication by Tᵀ)."""
    return np.flip(np.cumsum(np.flip(a, axis), axis=axis), axis)


class PlanarArm:
    """The n-link planar arm as a batched :class:`~sync_env.robot.LagrangianModel`.

    ``params[..., :]`` holds (masses (n) kg, lengths (n) m, com (n) m, inertia (n) kg·m²,
    armature (n) kg·m², g0 m/s²): 5n + 1 numbers per arm, built by :meth:`stack_params`
    from :class:`PlanarArmParams`.
    """

    params_type: ClassVar[type] = PlanarArmParams

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"PlanarArm(n) needs a positive integer number of links, got {n!r}")
        self.n_dof = int(n)
        self.name = f"planar_arm_{self.n_dof}"

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.n_dof == self.n_dof  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), self.n_dof))

    def __repr__(self) -> str:
        return f"PlanarArm({self.n_dof})"

    def stack_params(self, robots: tuple[Any, ...]) -> FloatArray:
        rows = []
        for i, r in enumerate(robots):
            if not isinstance(r, PlanarArmParams):
                raise TypeError(f"robot {i} is {type(r).__name__}; PlanarArm needs PlanarArmParams")
            if r.n_links != self.n_dof:
                raise ValueError(f"robot {i} has {r.n_links} links but the model is PlanarArm({self.n_dof})")
            rows.append([*r.masses, *r.lengths, *r.com, *r.inertia, *r.armature, r.g0])  # type: ignore[misc]
        return np.array(rows, dtype=float)

    def _angles(self, q: FloatArray) -> FloatArray:
        return np.cumsum(q, axis=-1)

    def _joint_inertia(self, beta: FloatArray, phi: FloatArray, params: FloatArray) -> FloatArray:
        """M = Tᵀ M_φ T + diag(armature), (..., n, n)."""
        n = self.n_dof
        M = _suffix(_suffix(beta * np.cos(phi[..., :, None] - phi[..., None, :]), -1), -2)
        idx = np.arange(n)
        M[..., idx, idx] += params[..., 4 * n : 5 * n]
        return M

    def mass_matrix(self, q: FloatArray, params: FloatArray) -> FloatArray:
        beta, _, _ = _coefficients(params, self.n_dof)
        return self._joint_inertia(beta, self._angles(q), params)

    def coriolis_matrix(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        beta, _, _ = _coefficients(params, self.n_dof)
        phi, w = self._angles(q), self._angles(qd)
        c_abs = beta * np.sin(phi[..., :, None] - phi[..., None, :]) * w[..., None, :]
        return _suffix(_suffix(c_abs, -1), -2)

    def gravity(self, q: FloatArray, params: FloatArray) -> FloatArray:
        _, gamma, g0 = _coefficients(params, self.n_dof)
        return _suffix(g0[..., None] * gamma * np.cos(self._angles(q)), -1)

    def forward_dynamics(
        self, q: FloatArray, qd: FloatArray, tau: FloatArray, params: FloatArray
    ) -> FloatArray:
        beta, gamma, g0 = _coefficients(params, self.n_dof)
        phi, w = self._angles(q), self._angles(qd)
        diff = phi[..., :, None] - phi[..., None, :]
        M = self._joint_inertia(beta, phi, params)
        # C q̇ = Tᵀ C_φ φ̇ and g = Tᵀ g_φ: one suffix sum of their sum
        bias = np.einsum("...kj,...j->...k", beta * np.sin(diff), w * w) + g0[..., None] * gamma * np.cos(phi)
        rhs = tau - _suffix(bias, -1)
        M, rhs = np.broadcast_arrays(M, rhs[..., None])
        return np.linalg.solve(M, rhs)[..., 0]

    def potential_energy(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """Gravitational potential energy with the base at height 0, J."""
        _, gamma, g0 = _coefficients(params, self.n_dof)
        return g0 * np.sum(gamma * np.sin(self._angles(q)), axis=-1)

    def energy(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        M = self.mass_matrix(q, params)
        kinetic = 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd)
        return kinetic + self.potential_energy(q, params)

    def forward_kinematics(self, q: FloatArray, params: FloatArray) -> FloatArray:
        n = self.n_dof
        lengths = params[..., n : 2 * n]
        phi = self._angles(q)
        steps = np.stack([lengths * np.cos(phi), lengths * np.sin(phi)], -1)  # (..., n, 2)
        joints = np.cumsum(steps, axis=-2)
        return np.concatenate([np.zeros_like(joints[..., :1, :]), joints], axis=-2)

    def reach(self, params: FloatArray) -> FloatArray:
        return np.sum(params[..., self.n_dof : 2 * self.n_dof], axis=-1)

    def compiled_advance(self) -> Any:
        """The compiled control-period step (:func:`advance_planar`), the same call as
        :func:`sync_env.kernels.advance_two_link`; None without numba."""
        built = _compiled()
        return None if built is None else built[0]

    def compiled_gravity(self) -> Any:
        """``gravity(q (B, m, n), params (1 or B, m, 5n + 1), out (B, m, n))``:
        :meth:`gravity` compiled (:func:`gravity_planar`); None without numba."""
        built = _compiled()
        return None if built is None else built[1]


# ----------------------------------------------------------------------------- compiled
# Plain loops on one arm's arrays, registered with numba by ``_compiled_advance``.


def planar_gravity_terms(q, p, n, phi, gamma, r):  # type: ignore[no-untyped-def]
    """The absolute angles φ, γ_k = m_k c_k + l_k μ_{k+1} and g_φ of one arm into phi,
    gamma and r (n,), from q (n,) and params p (5n + 1,): Tᵀ r is g(q)."""
    a = 0.0
    for k in range(n):
        a += q[k]
        phi[k] = a
    g0 = p[5 * n]
    outboard = 0.0  # μ_{k+1}, built from the tip inwards
    for k in range(n - 1, -1, -1):
        mk, lk, ck = p[k], p[n + k], p[2 * n + k]
        gamma[k] = mk * ck + lk * outboard
        r[k] = g0 * gamma[k] * math.cos(phi[k])
        outboard += mk


def planar_gravity(q, p, n, phi, gamma, out):  # type: ignore[no-untyped-def]
    """g(q) of one arm into ``out`` (n,) (:meth:`PlanarArm.gravity`, the same sums in the
    same order); phi, gamma (n,) are scratch."""
    planar_gravity_terms(q, p, n, phi, gamma, out)
    for k in range(n - 2, -1, -1):
        out[k] += out[k + 1]


def planar_accel(q, qd, tau, p, n, friction, phi, w, gamma, M, r, out):  # type: ignore[no-untyped-def]
    """q̈ of one arm into ``out`` (n,), from q, q̇, τ (n,) and params p (5n + 1,), with
    viscous joint friction ``friction`` (n,) N·m·s/rad or None (τ − c q̇, as
    :class:`sync_env.perturbations.FrictionModel`); phi, w, gamma, r (n,) and M (n, n)
    are scratch. The formulas of :class:`PlanarArm`, on scalars."""
    planar_gravity_terms(q, p, n, phi, gamma, r)  # r = g_φ; the Coriolis terms add below
    v = 0.0
    for k in range(n):
        v += qd[k]
        w[k] = v
    outboard = 0.0
    for k in range(n - 1, -1, -1):
        mk, lk, ck = p[k], p[n + k], p[2 * n + k]
        M[k, k] = mk * ck * ck + p[3 * n + k] + lk * lk * outboard
        outboard += mk
    for k in range(n):
        for j in range(k + 1, n):
            beta = p[n + k] * gamma[j]  # β_kj = l_k γ_j for k < j
            d = phi[k] - phi[j]
            M[k, j] = beta * math.cos(d)
            s = beta * math.sin(d)
            r[k] += s * w[j] * w[j]
            r[j] -= s * w[k] * w[k]  # sin(φ_j − φ_k) = −sin d
    # suffix sums: M ← Tᵀ M_φ T (the upper triangle mirrored first), r ← τ − Tᵀ r
    for k in range(n):
        for j in range(k):
            M[k, j] = M[j, k]
    for k in range(n):
        for j in range(n - 2, -1, -1):
            M[k, j] += M[k, j + 1]
    for j in range(n):
        for k in range(n - 2, -1, -1):
            M[k, j] += M[k + 1, j]
    for k in range(n - 2, -1, -1):
        r[k] += r[k + 1]
    for k in range(n):
        M[k, k] += p[4 * n + k]  # the armature
        if friction is None:
            r[k] = tau[k] - r[k]
        else:
            r[k] = (tau[k] - friction[k] * qd[k]) - r[k]
    # Cholesky M = L Lᵀ in place (lower triangle), then the two triangular solves
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d
    for i in range(n):
        s = r[i]
        for k in range(i):
            s -= M[i, k] * out[k]
        out[i] = s / M[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= M[k, i] * out[k]
        out[i] = s / M[i, i]


def rk4_planar(q, qd, tau, p, h, substeps, friction, scratch, q_out, qd_out):  # type: ignore[no-untyped-def]
    """``substeps`` RK4 steps of h s of one arm (the stages of
    :func:`sync_env.integrator.rk4_zoh`), into q_out, qd_out (n,); ``scratch`` (12 + n,
    n) is work space (12 vectors, then the n × n matrix)."""
    n = q.shape[0]
    phi, w, gamma, r = scratch[0], scratch[1], scratch[2], scratch[3]
    k1, k2, k3, k4 = scratch[4], scratch[5], scratch[6], scratch[7]
    xq, xv, yq, yv = scratch[8], scratch[9], scratch[10], scratch[11]
    M = scratch[12 : 12 + n]
    for i in range(n):
        yq[i] = q[i]
        yv[i] = qd[i]
    for _ in range(substeps):
        planar_accel(yq, yv, tau, p, n, friction, phi, w, gamma, M, r, k1)
        for i in range(n):
            xq[i] = yq[i] + 0.5 * h * yv[i]
            xv[i] = yv[i] + 0.5 * h * k1[i]
        planar_accel(xq, xv, tau, p, n, friction, phi, w, gamma, M, r, k2)
        for i in range(n):  # k2q = xv, held in q_out until the update
            q_out[i] = xv[i]
            xq[i] = yq[i] + 0.5 * h * xv[i]
            xv[i] = yv[i] + 0.5 * h * k2[i]
        planar_accel(xq, xv, tau, p, n, friction, phi, w, gamma, M, r, k3)
        for i in range(n):  # k3q = xv, held in qd_out
            qd_out[i] = xv[i]
            xq[i] = yq[i] + h * xv[i]
            xv[i] = yv[i] + h * k3[i]
        planar_accel(xq, xv, tau, p, n, friction, phi, w, gamma, M, r, k4)
        chain_advance.rk4_update(yq, yv, k1, k2, k3, k4, q_out, qd_out, xv, h, q_out, qd_out)  # k4q = xv


def advance_planar(  # type: ignore[no-untyped-def]
    q, qd, tau, external, limit, params, h, substeps, speed_bound, position_bound, q_out, qd_out, applied,
    clipped, out, friction=None,
):  # fmt: skip
    """One control period of every n-link arm: the contract of
    :func:`sync_env.kernels.advance_two_link` (clip to the per-joint ``limit`` (n,) N·m,
    external torques, RK4, divergence flags) for joint arrays (B, m, n) and params
    (1 or B, m, 5n + 1); ``friction`` (n,) N·m·s/rad or None adds viscous joint
    friction inside the RK4 stages."""
    n = q.shape[2]
    shared = params.shape[0] == 1
    scratch = np.empty((12 + n, n))
    t = np.empty(n)
    for b in range(q.shape[0]):
        p = params[0] if shared else params[b]
        bad = False
        for i in range(q.shape[1]):
            clipped[b, i] = chain_advance.clip_arm_torque(tau, external, limit, b, i, applied, t)
            rk4_planar(q[b, i], qd[b, i], t, p[i], h, substeps, friction, scratch, q_out[b, i], qd_out[b, i])
            ok = chain_advance.within_bounds(q_out[b, i], qd_out[b, i], position_bound, speed_bound)
            bad = bad or not ok
        out[b] = bad


def gravity_planar(q, params, out):  # type: ignore[no-untyped-def]
    """out (B, m, n) = g(q) of every arm, q (B, m, n), params (1 or B, m, 5n + 1)."""
    n = q.shape[2]
    shared = params.shape[0] == 1
    phi, gamma = np.empty(n), np.empty(n)
    for b in range(q.shape[0]):
        p = params[0] if shared else params[b]
        for i in range(q.shape[1]):
            planar_gravity(q[b, i], p[i], n, phi, gamma, out[b, i])


@functools.cache
def _compiled() -> Any:
    """(advance, gravity): :func:`advance_planar` and :func:`gravity_planar` compiled;
    None without numba."""
    helpers = (planar_gravity_terms, planar_gravity, planar_accel, rk4_planar)
    return chain_advance.compile_model_kernels(
        sys.modules[__name__], helpers, (advance_planar, gravity_planar)
    )


__all__ = [
    "PlanarArm",
    "PlanarArmParams",
    "advance_planar",
    "gravity_planar",
    "planar_accel",
    "planar_gravity",
]
