"""The backstepping synchronisation law (DESIGN.md §3; paper Section 3.1), corrected.

Default, neighbour-only law (globally exponentially stable, uses only what follower i
observes):

    τ_i = M_i α̇_i + C_i(q_i, q̇_i) α_i + g_i − p_i ξ_i − k_z,i z_i,    k_z,i = k_i / 2

``variant="paper"``: eq. 9 as printed with the sign of g corrected and e_i = q_i − q0:

    τ_i = M_i α̇_i + C_i q̇_i + g_i − k_z,i z_i − p_i e_i

It needs q0 at every follower, so building it on a scenario where some follower does
not receive the leader's position raises an error naming the broadcast option.

M_i, C_i, g_i come from the follower's own nominal model (``spec.model`` with
``spec.nominal_params``), never from the plant.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents import kernels
from agents.base import Controller, SpecsLike, as_specs, per_follower, require_leader_signals
from agents.errors import (
    Offsets,
    column,
    consensus_error,
    field_major,
    local_errors,
    matvec,
    offsets,
    virtual_control,
    virtual_control_terms,
)
from sync_env.robot import TwoLinkArm, two_link_coriolis, two_link_terms
from sync_env.spec import AgentSpec

FloatArray = NDArray[np.float64]
Variant = Literal["neighbour", "paper"]


@dataclass(frozen=True)
class BacksteppingGains:
    """Per-follower gains of the backstepping law; tuples of length m (or one value for all).

    Attributes:
        k: virtual-control gain k_i, 1/s.
        p: coupling gain p_i on ξ_i (or e_i in the paper variant), N·m/rad.
        k_z: damping gain on z_i, N·m·s/rad; None means k_i / 2 (the paper's k/2).
    """

    k: tuple[float, ...]
    p: tuple[float, ...]
    k_z: tuple[float, ...] | None = None


GAIN_PRESETS: dict[str, BacksteppingGains] = {
    # The paper's Table 1 (Case 1), for its 3 followers.
    "paper": BacksteppingGains(k=(50.0, 40.0, 40.0), p=(100.0, 100.0, 200.0)),
    # The "rl" scenario (100 Hz zero-order hold, |τ| ≤ 50 N·m). Table 1 does not converge
    # there: over one 10 ms period the z-loop's velocity feedback k_z/λmin(M) + k·d_i is
    # 259, 199 and 215 1/s, so dt·(...) = 2.6, 2.0, 2.2 (see sampling_ratio), at or past
    # the sampled-data limit of 2 (k_z/λmin(M)·dt alone is 1.9 for follower 1, with
    # λmin(M) = 0.129 kg·m²); the torque then chatters between ±50 N·m. k = 10 and
    # k_z = 5 give dt·(...) ≈ 0.54, inside the limit of 1 that the hold compensation
    # leaves; p = 40 keeps Table 1's p/k_z ratio order (4–10) for a well-damped ξ–z
    # coupling and settled fastest among the gains we tried at this rate.
    "rl": BacksteppingGains(k=(10.0, 10.0, 10.0), p=(40.0, 40.0, 40.0), k_z=(5.0, 5.0, 5.0)),
}


def resolve_gains(preset: str, m: int) -> BacksteppingGains:
    """The named preset for m followers. The presets are written for the paper's three
    followers; for another m every follower gets the preset's middle follower's gains."""
    if preset not in GAIN_PRESETS:
        raise ValueError(f"unknown gain preset {preset!r}; presets are {sorted(GAIN_PRESETS)}")
    g = GAIN_PRESETS[preset]
    if len(g.k) == m:
        return g
    mid = len(g.k) // 2
    return BacksteppingGains(
        k=(g.k[mid],) * m, p=(g.p[mid],) * m, k_z=None if g.k_z is None else (g.k_z[mid],) * m
    )


def min_inertia(spec: AgentSpec, samples: int = 2048, seed: int = 0) -> float:
    """λmin of the nominal M(q) over configurations (q = 0 plus seeded samples in
    [−π, π]ⁿ), kg·m². For the two-link arm the minimum is at q2 = 0 (0.129 kg·m²)."""
    rng = np.random.default_rng(seed)
    q = np.concatenate([np.zeros((1, spec.n_dof)), rng.uniform(-np.pi, np.pi, (samples, spec.n_dof))])
    M = spec.model.mass_matrix(q, spec.nominal_params)
    return float(np.linalg.eigvalsh(M)[:, 0].min())


def sampling_ratio(specs: SpecsLike, k: ArrayLike, k_z: ArrayLike) -> FloatArray:
    """dt·(k_z,i / λmin(M_i) + k_i·d_i) per follower, with d_i = Σ_j a_ij + b_i.

    Under a zero-order hold the law's velocity feedback acts like an explicit Euler
    step of rate k_z/M + k·d_i (M α̇_i contains −k_i d_i M_i q̇_i). The plain sampled
    loop needs the ratio below 2, the hold-compensated one below 1 (a heuristic bound
    from the fastest mode; the position loops add to it).
    """
    specs = as_specs(specs)
    m = len(specs)
    k = per_follower(k, m, "k")
    k_z = per_follower(k_z, m, "k_z")
    d = np.array([s.neighbour_weights.sum() + s.pinning_gain for s in specs])
    lam = np.array([min_inertia(s) for s in specs])
    return specs[0].dt * (k_z / lam + k * d)


def two_link_backstepping(
    fields: Any, at: Offsets, K: int, k: Any, p: Any, k_z: Any, params: tuple[Any, ...], paper: bool
) -> tuple[Any, Any]:
    """(τ1, τ2) of the law on the two-link arm, N·m, written out elementwise with one
    evaluation of the model's terms (:func:`sync_env.robot.two_link_terms`).

    Same convention as :func:`agents.errors.consensus_error`: on one agent's
    observation (obs_dim,) with its gains and params (m1, m2, l1, l2, g0) as scalars,
    or on field-major observations (obs_dim, m, B) with (m, 1) columns. The terms are
    those of the matrix form (:meth:`BacksteppingController._torque_generic`), added
    in the same order; the two agree to rounding (≈1e-14 relative: ``np.matmul``
    fuses its multiply-adds).
    """
    n = 2
    q1, q2 = fields[at.own_q], fields[at.own_q + 1]
    qd1, qd2 = fields[at.own_qd], fields[at.own_qd + 1]
    xi1 = consensus_error(fields, at.own_q, at.nbr_q, at.leader_q, at, K, n, 0)
    xi2 = consensus_error(fields, at.own_q, at.nbr_q, at.leader_q, at, K, n, 1)
    xd1 = consensus_error(fields, at.own_qd, at.nbr_qd, at.leader_qd, at, K, n, 0)
    xd2 = consensus_error(fields, at.own_qd, at.nbr_qd, at.leader_qd, at, K, n, 1)
    a1, ad1, z1 = virtual_control_terms(xi1, xd1, qd1, fields[at.leader_qd], fields[at.leader_qdd], k)
    a2, ad2, z2 = virtual_control_terms(xi2, xd2, qd2, fields[at.leader_qd + 1], fields[at.leader_qdd + 1], k)
    m1, m2, l1, l2, g0 = params
    M11, M12, M22, Cqd1, Cqd2, g1, g2 = two_link_terms(q1, q2, qd1, qd2, m1, m2, l1, l2, g0)
    # M α̇ + C(q, q̇) v + g, with v = q̇ (paper variant: C q̇ as the model gives it) or α
    if paper:
        c1, c2 = Cqd1, Cqd2
    else:
        C11, C12, C21 = two_link_coriolis(q2, qd1, qd2, m2, l1, l2)
        c1, c2 = C11 * a1 + C12 * a2, C21 * a1  # C22 = 0
    model1 = ((M11 * ad1 + M12 * ad2) + c1) + g1
    model2 = ((M12 * ad1 + M22 * ad2) + c2) + g2
    if paper:
        e1 = q1 - fields[at.leader_q]
        e2 = q2 - fields[at.leader_q + 1]
        return (model1 - k_z * z1) - p * e1, (model2 - k_z * z2) - p * e2
    return (model1 - p * xi1) - k_z * z1, (model2 - p * xi2) - k_z * z2


def backstepping_loop(at: Offsets, K: int, paper: bool) -> Callable[..., None]:
    """The compiled form of :func:`two_link_backstepping` (see :mod:`agents.kernels`):

    ``backstepping(obs, k, p, k_z, params, out)`` writes τ (B, m, 2), N·m, for
    observations (B, m, obs_dim) in float32 or float64, gains (m,) and params (m, 5).
    """

    def backstepping(obs, k, p, k_z, params, out):  # type: ignore[no-untyped-def]
        row = np.empty(obs.shape[2])  # one arm's observation, in float64
        for b in range(obs.shape[0]):
            for i in range(obs.shape[1]):
                for j in range(obs.shape[2]):
                    row[j] = obs[b, i, j]
                robot = (params[i, 0], params[i, 1], params[i, 2], params[i, 3], params[i, 4])
                tau1, tau2 = two_link_backstepping(row, at, K, k[i], p[i], k_z[i], robot, paper)
                out[b, i, 0] = tau1
                out[b, i, 1] = tau2

    return backstepping


class BacksteppingController(Controller):
    """Model-based backstepping synchronisation law (its only state is the hold memory).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        variant: "neighbour" (default, DESIGN.md §3, neighbour-only) or "paper"
            (eq. 9 with g's sign corrected; needs q0 at every follower).
        gains: gain preset: "paper" (Table 1) or "rl" (stable at 100 Hz, see
            ``GAIN_PRESETS``).
        k: overrides the preset's k_i (scalar or one per follower), 1/s.
        p: overrides p_i, N·m/rad.
        k_z: overrides k_z,i, N·m·s/rad (default k_i / 2).
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`agents.base`); False sends the sampled law as is.

    Attributes:
        backend: "numba" (the law as one compiled loop over the arms, :mod:`agents.kernels`)
            or "numpy" (no numba, or the JIT disabled when the controller was built);
            both give the same bits. Models other than the plain TwoLinkArm run the
            matrix form M α̇ + C α + g on numpy.
    """

    _reads_float32 = True  # the compiled loop and field_major read float32 as float64

    def __init__(
        self,
        specs: SpecsLike,
        variant: Variant = "neighbour",
        gains: str = "paper",
        k: ArrayLike | None = None,
        p: ArrayLike | None = None,
        k_z: ArrayLike | None = None,
        hold_compensation: bool = True,
    ) -> None:
        super().__init__(specs, hold_compensation)
        if variant not in ("neighbour", "paper"):
            raise ValueError(f"variant must be 'neighbour' or 'paper', got {variant!r}")
        self.variant: Variant = variant
        self.gains = gains
        preset = resolve_gains(gains, self.m)
        self.k = per_follower(preset.k if k is None else k, self.m, "k")
        self.p = per_follower(preset.p if p is None else p, self.m, "p")
        default_kz = self.k / 2 if preset.k_z is None or k is not None else preset.k_z
        self.k_z = per_follower(default_kz if k_z is None else k_z, self.m, "k_z")
        self.model = self.specs[0].model
        self.params = np.stack([s.nominal_params for s in self.specs])  # (m, P), broadcasts over B
        # the plain two-link arm has the law written out elementwise (one trig evaluation);
        # any other model (a subclass may change the dynamics) takes the matrix form
        self._two_link = type(self.model) is TwoLinkArm
        self._at = offsets(self.layout)
        self.backend = "numba" if self._two_link and kernels.available() else "numpy"
        self._fields: FloatArray | None = None  # the numpy path's field-major buffer
        everyone = range(self.m)
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        law = f"BacksteppingController(variant={variant!r})"
        require_leader_signals(
            self.specs,
            {
                "leader_q": everyone if variant == "paper" else pinned,
                "leader_qd": everyone,  # α_i = k_i u_i + q̇0 (the paper's Remark 1)
                "leader_qdd": everyone,  # α̇_i contains q̈0
            },
            law,
        )
        ratio = sampling_ratio(self.specs, self.k, self.k_z)
        limit = 1.0 if hold_compensation else 2.0
        if np.any(ratio >= limit):
            warnings.warn(
                f"{law} gains are too high for the control period dt = {self.dt} s: "
                f"dt·(k_z/λmin(M) + k·d_i) = {np.round(ratio, 2).tolist()} reaches the sampled-data "
                f"limit {limit:g}, so the loop will chatter or diverge; lower k and k_z "
                f"(gains='rl' is tuned for dt = 0.01 s)",
                stacklevel=2,
            )

    def _torque(self, obs: NDArray[np.floating]) -> FloatArray:
        if not self._two_link:
            return self._torque_generic(np.asarray(obs, dtype=np.float64))
        K, paper = self.layout.max_degree, self.variant == "paper"
        tau = np.empty((obs.shape[0], self.m, 2))
        if self.backend == "numba":
            obs = np.ascontiguousarray(obs)  # one compiled layout
            loop = kernels.kernel(backstepping_loop, self._at, K, paper)
            loop(obs, self.k, self.p, self.k_z, self.params, tau)
            return tau
        self._fields = field_major(obs, self._fields)
        tau1, tau2 = two_link_backstepping(
            self._fields,
            self._at,
            K,
            column(self.k),
            column(self.p),
            column(self.k_z),
            tuple(column(c) for c in self.params.T),
            paper,
        )
        tau[..., 0], tau[..., 1] = tau1.T, tau2.T
        return tau

    def _torque_generic(self, obs: FloatArray) -> FloatArray:
        """The law in matrix form, for any LagrangianModel."""
        err = local_errors(self.layout, obs)
        alpha, alpha_dot, z = virtual_control(err, self.k)
        q, qd, params = err.q, err.qd, self.params
        M = self.model.mass_matrix(q, params)
        C = self.model.coriolis_matrix(q, qd, params)
        g = self.model.gravity(q, params)
        damping = self.k_z[:, None] * z
        if self.variant == "neighbour":
            return matvec(M, alpha_dot) + matvec(C, alpha) + g - self.p[:, None] * err.xi - damping
        e = q - self.layout.get(obs, "leader_q")
        return matvec(M, alpha_dot) + matvec(C, qd) + g - damping - self.p[:, None] * e

    def lyapunov_gains(self) -> tuple[FloatArray, FloatArray]:
        return self.k, self.p

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "variant": self.variant,
            "gains": self.gains,
            "k": self.k.tolist(),
            "p": self.p.tolist(),
            "k_z": self.k_z.tolist(),
        }
