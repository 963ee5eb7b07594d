"""The backstepping synchronisation law (docs/theory/index.md §Backstepping; paper Section 3.1), corrected.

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
from sync_env.agents import kernels
from sync_env.agents.base import (
    Controller,
    SpecsLike,
    as_specs,
    damping_gain,
    for_followers,
    named_preset,
    per_follower,
    preset_gain,
    require_leader_signals,
)
from sync_env.agents.errors import (
    LocalErrorsLaw,
    feedback,
    law_jit,
    matvec,
    position_error,
    rate_error,
    virtual_control,
    virtual_control_terms,
)
from sync_env.agents.layout import Offsets, offsets, views

from sync_env import robot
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
    # The ur5 preset (1 kHz, λmin(M) = 0.0158 kg·m² at the last wrist, d_i = 3 on the
    # pinned ring): Table 1's k_z = 20 gives dt·(k_z/λmin(M) + k·d_i) = 1.3 and chatters;
    # the rl gains give 0.35. Measured: at most 2.4e-7 rad from 5 s on, no step clipped.
    "ur5": BacksteppingGains(k=(10.0,), p=(40.0,), k_z=(5.0,)),
    # The planar10 preset (1 kHz, λmin(M) = 0.051 kg·m² from the armature, d_i = 3): the
    # ten-link chain's gravity load wants a stiffer position loop (p = 200) at a ratio
    # dt·(40/0.051 + 10·3) = 0.81.
    "planar10": BacksteppingGains(k=(10.0,), p=(200.0,), k_z=(40.0,)),
}


def resolve_gains(preset: str, m: int) -> BacksteppingGains:
    """The named preset for m followers (:func:`sync_env.agents.base.for_followers`)."""
    g = named_preset(GAIN_PRESETS, preset, "gain")
    k_z = None if g.k_z is None else for_followers(g.k_z, m)
    return BacksteppingGains(k=for_followers(g.k, m), p=for_followers(g.p, m), k_z=k_z)


def inertia_range(spec: AgentSpec, samples: int = 2048, seed: int = 0) -> tuple[float, float]:
    """(λmin, λmax) of the nominal M(q) over configurations (q = 0 plus seeded samples
    in [−π, π]ⁿ), kg·m². For the two-link arm both extremes are at q2 = 0 (0.129 and
    3.98 kg·m² at the paper's parameters)."""
    rng = np.random.default_rng(seed)
    q = np.concatenate([np.zeros((1, spec.n_dof)), rng.uniform(-np.pi, np.pi, (samples, spec.n_dof))])
    eig = np.linalg.eigvalsh(spec.model.mass_matrix(q, spec.nominal_params))
    return float(eig[:, 0].min()), float(eig[:, -1].max())


def min_inertia(spec: AgentSpec, samples: int = 2048, seed: int = 0) -> float:
    """λmin of the nominal M(q) over configurations, kg·m² (:func:`inertia_range`)."""
    return inertia_range(spec, samples, seed)[0]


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


# per-follower parameters of the elementwise law, in the order of its ``gains`` row
LAW_GAINS = ("k", "p", "k_z", "m1", "m2", "l1", "l2", "g0")


def two_link_backstepping(fields: Any, gains: Any, out: Any, config: tuple[Offsets, bool]) -> None:
    """The law on the two-link arm written out elementwise (an
    :class:`sync_env.agents.kernels.ArmLaw`), with one evaluation of the model's terms
    (:func:`sync_env.robot.two_link_terms`): writes (τ1, τ2), N·m, to ``out``.

    ``gains`` holds :data:`LAW_GAINS` (the nominal params m1, m2, l1, l2, g0 after
    k, p, k_z); ``config`` is (offsets, paper variant). The terms are those of the
    matrix form (:meth:`BacksteppingController._matrix_form`), added in the same
    order; the two agree to rounding (≈1e-14 relative: ``np.matmul`` fuses its
    multiply-adds).
    """
    at, paper = config
    k, p, k_z = gains[0], gains[1], gains[2]
    q1, q2 = fields[at.own_q], fields[at.own_q + 1]
    qd1, qd2 = fields[at.own_qd], fields[at.own_qd + 1]
    xi1, xi2 = position_error(fields, at, 0), position_error(fields, at, 1)
    xd1, xd2 = rate_error(fields, at, 0), rate_error(fields, at, 1)
    a1, ad1, z1 = virtual_control_terms(xi1, xd1, qd1, fields[at.leader_qd], fields[at.leader_qdd], k)
    a2, ad2, z2 = virtual_control_terms(xi2, xd2, qd2, fields[at.leader_qd + 1], fields[at.leader_qdd + 1], k)
    m1, m2, l1, l2, g0 = gains[3], gains[4], gains[5], gains[6], gains[7]
    M11, M12, M22, Cqd1, Cqd2, g1, g2 = two_link_terms(q1, q2, qd1, qd2, m1, m2, l1, l2, g0)
    # M α̇ + C(q, q̇) v + g, with v = q̇ (paper variant: C q̇ as the model gives it) or α
    if paper:
        c1, c2 = Cqd1, Cqd2
    else:
        C11, C12, C21 = two_link_coriolis(q2, qd1, qd2, m2, l1, l2)
        c1, c2 = C11 * a1 + C12 * a2, C21 * a1  # C22 = 0
    model1 = ((M11 * ad1 + M12 * ad2) + c1) + g1
    model2 = ((M12 * ad1 + M22 * ad2) + c2) + g2
    if paper:  # couples e_i = q_i − q0
        out[0] = feedback(model1, q1 - fields[at.leader_q], z1, p, k_z, True)
        out[1] = feedback(model2, q2 - fields[at.leader_q + 1], z2, p, k_z, True)
    else:
        out[0] = feedback(model1, xi1, z1, p, k_z, False)
        out[1] = feedback(model2, xi2, z2, p, k_z, False)


JIT = law_jit(robot.two_link_coriolis, modules=(robot.__name__, __name__))


class BacksteppingController(Controller):
    """Model-based backstepping synchronisation law (its only state is the hold memory).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        variant: "neighbour" (default, neighbour-only; docs/theory/index.md §Backstepping) or "paper"
            (eq. 9 with g's sign corrected; needs q0 at every follower).
        gains: gain preset: "paper" (Table 1) or "rl" (stable at 100 Hz, see
            ``GAIN_PRESETS``).
        k: overrides the preset's k_i (scalar or one per follower), 1/s.
        p: overrides p_i, N·m/rad.
        k_z: overrides k_z,i, N·m·s/rad (default k_i / 2).
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`sync_env.agents.base`); False sends the sampled law as is.

    Attributes:
        backend: "numba" (the law as one compiled loop over the arms, :mod:`sync_env.agents.kernels`)
            or "numpy" (no numba, or the JIT disabled when the controller was built);
            both give the same bits. Models other than the plain TwoLinkArm run the
            matrix form M α̇ + C α + g on numpy.
    """

    _reads_float32 = True  # both ArmLaw backends read float32 as float64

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
        self.k = preset_gain(preset.k, k, self.m, "k")
        self.p = preset_gain(preset.p, p, self.m, "p")
        self.k_z = damping_gain(self.k, preset.k_z, k is not None, k_z)
        self.model = self.specs[0].model
        self.params = np.stack([s.nominal_params for s in self.specs])  # (m, P), broadcasts over B
        # the plain two-link arm has the law written out elementwise (one trig evaluation);
        # any other model (a subclass may change the dynamics) takes the matrix form
        self._two_link = type(self.model) is TwoLinkArm
        compiled = kernels.available()
        self.backend = "numba" if self._two_link and compiled else "numpy"
        if self._two_link:
            config = (offsets(self.layout), variant == "paper")
            self._written_out = kernels.ArmLaw(two_link_backstepping, 2, config, JIT, compiled)
            self._gains = np.ascontiguousarray(np.column_stack([self.k, self.p, self.k_z, self.params]))
        else:
            self._errors = LocalErrorsLaw(self.layout, compiled)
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

    def _law(self, law_state: None, obs: NDArray[np.floating], reuse: bool) -> tuple[None, FloatArray]:
        if self._two_link:
            return None, self._written_out(obs, self._gains)
        return None, self._matrix_form(np.asarray(obs, dtype=np.float64))

    def _matrix_form(self, obs: FloatArray) -> FloatArray:
        """The law as M α̇ + C v + g − p·coupling − k_z z, for any LagrangianModel."""
        err = self._errors(obs)
        alpha, alpha_dot, z = virtual_control(err, self.k)
        q, qd, params = err.q, err.qd, self.params
        M = self.model.mass_matrix(q, params)
        C = self.model.coriolis_matrix(q, qd, params)
        g = self.model.gravity(q, params)
        paper = self.variant == "paper"
        model = matvec(M, alpha_dot) + matvec(C, qd if paper else alpha) + g
        coupling = q - views(self.layout, obs, "leader_q")[0] if paper else err.xi
        return feedback(model, coupling, z, self.p[:, None], self.k_z[:, None], paper)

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
