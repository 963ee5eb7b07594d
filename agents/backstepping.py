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
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Controller, SpecsLike, as_specs, per_follower, require_leader_signals
from agents.errors import local_errors, matvec, virtual_control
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
    """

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

    def _torque(self, obs: FloatArray) -> FloatArray:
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
