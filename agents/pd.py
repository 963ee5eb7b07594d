"""A model-free distributed PD / consensus baseline.

    τ_i = −K_p,i ξ_i − K_d,i ξ̇_i + J_i q̈0

ξ_i and ξ̇_i are the local neighbourhood errors of docs/theory/index.md §Error signals (the consensus
terms Σ_j a_ij (q_i − q_j) + b_i (q_i − q0) and their rates), so the law is
neighbour-only like the default backstepping law. It knows nothing of the robot: no
M, C, g. The optional feedforward J_i q̈0 uses a scalar inertia guess J_i (kg·m²) and
the broadcast leader acceleration; it is gravity-free (default J = 0: pure PD).

Without gravity compensation the law cannot reach zero error: the arm must hold the
torque H_i = M α̇ + C α + g (up to ≈ 37 N·m on the paper's trajectory) through
K_p ξ_i alone, so ξ_i ≈ H_i / K_p and e = (H⊗I)⁻¹ ξ. That is what the model-based laws
buy: see :func:`quasi_static_bound`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sync_env.agents import kernels
from sync_env.agents.base import Controller, SpecsLike, named_preset, per_follower, require_leader_signals
from sync_env.agents.errors import law_jit, position_error, rate_error
from sync_env.agents.layout import Offsets, offsets

FloatArray = NDArray[np.float64]

# Default gains for the paper case (dt = 1 ms): K_p = 400 N·m/rad holds the largest
# required torque (≈ 37 N·m) at ξ ≈ 0.09 rad; K_d = 40 N·m·s/rad damps the slowest
# consensus mode, and dt·K_d·d_i/λmin(M) ≤ 0.47 keeps the sampled loop stable.
DEFAULT_KP = 400.0
DEFAULT_KD = 40.0


@dataclass(frozen=True)
class PDGains:
    """Gains of a preset, the same for every follower: kp in N·m/rad, kd in N·m·s/rad."""

    kp: float
    kd: float


PRESETS: dict[str, PDGains] = {
    # The paper case (dt = 1 ms): see DEFAULT_KP / DEFAULT_KD.
    "paper": PDGains(kp=DEFAULT_KP, kd=DEFAULT_KD),
    # The "rl" scenario (10 ms hold, |τ| ≤ 50 N·m). The paper gains break there: the
    # own-velocity feedback K_d·d_i/λmin(M)·dt is 40·1.5/0.129·0.01 = 4.7 for follower 3
    # (d = 1.3, 1.1, 1.5; λmin(M) = 0.129 kg·m²), past the limit of 1 that the hold
    # compensation leaves, so joint 2 chatters between the limits. K_d = 6 gives 0.70
    # (K_d = 7: 0.81, and 29% of the steps clip, measured; 8: 54%). One K_d per follower
    # must also damp joint 1, whose inertia reaches ≈ 4 kg·m²: the damping ratio
    # K_d·d/(2√(K_p·d·M)) falls as K_p grows, so K_p is capped well below the paper's.
    # K_p = 120: measured on 5 random starts, RMS tracking over 5–10 s falls with K_p up
    # to 120–140 (K_p = 60, 100, 120, 140: 0.60, 0.47, 0.42, 0.40 rad) while the
    # fraction of clipped steps rises past it (5.7%, 7.8%, 11% at K_p = 120, 140, 160;
    # 24% at 200). No gravity compensation: ‖H⁻¹‖∞ = 4.0 on this graph, so holding the
    # 23.9 N·m static gravity torque alone costs up to ≈ 0.8 rad (quasi_static_bound).
    "rl": PDGains(kp=120.0, kd=6.0),
    # ur5 (1 kHz): K_d held at 3 by the last wrist (dt·K_d·d_i/λmin(M) = 0.57).
    "ur5": PDGains(kp=400.0, kd=3.0),
    # planar10 (1 kHz, λmin(M) = 0.051 kg·m²): dt·K_d·d_i/λmin(M) = 0.59.
    "planar10": PDGains(kp=200.0, kd=10.0),
}


def pd_torque(fields: Any, gains: Any, out: Any, at: Offsets) -> None:
    """τ = −K_p ξ − K_d ξ̇ + J q̈0 of every joint, N·m, written out elementwise (an
    :class:`sync_env.agents.kernels.ArmLaw`; ``gains`` holds K_p, K_d, J)."""
    kp, kd, inertia = gains[0], gains[1], gains[2]
    for c in range(at.n):
        xi, xi_dot = position_error(fields, at, c), rate_error(fields, at, c)
        out[c] = (-kp * xi - kd * xi_dot) + inertia * fields[at.leader_qdd + c]


JIT = law_jit(modules=(__name__,))


class PDController(Controller):
    """Distributed PD law on the consensus errors (stateless apart from the hold).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        preset: gain preset, a key of :data:`PRESETS`: "paper" (default, dt = 1 ms) or
            "rl" (stable under the rl scenario's 100 Hz hold).
        kp: K_p,i, N·m/rad (scalar or one per follower); overrides the preset's.
        kd: K_d,i, N·m·s/rad; overrides the preset's.
        feedforward_inertia: J_i, kg·m², multiplies the broadcast q̈0 (0: none).
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`sync_env.agents.base`).

    Attributes:
        backend: "numba" (the law as one compiled loop over the arms, :mod:`sync_env.agents.kernels`)
            or "numpy" (no numba, or the JIT disabled when the controller was built);
            both give the same bits.
    """

    _reads_float32 = True  # both ArmLaw backends read float32 as float64

    def __init__(
        self,
        specs: SpecsLike,
        preset: str = "paper",
        kp: ArrayLike | None = None,
        kd: ArrayLike | None = None,
        feedforward_inertia: ArrayLike = 0.0,
        hold_compensation: bool = True,
    ) -> None:
        super().__init__(specs, hold_compensation)
        gains = named_preset(PRESETS, preset, "PD")
        self.preset = preset
        self.kp = per_follower(gains.kp if kp is None else kp, self.m, "kp")
        self.kd = per_follower(gains.kd if kd is None else kd, self.m, "kd", allow_zero=True)
        self.inertia = per_follower(feedforward_inertia, self.m, "feedforward_inertia", allow_zero=True)
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        needs = {"leader_q": pinned, "leader_qd": pinned if np.any(self.kd > 0) else []}
        if np.any(self.inertia > 0):
            needs["leader_qdd"] = [i for i in range(self.m) if self.inertia[i] > 0]
        require_leader_signals(self.specs, needs, "PDController")
        compiled = kernels.available()
        self.backend = "numba" if compiled else "numpy"
        self._written_out = kernels.ArmLaw(pd_torque, self.n, offsets(self.layout), JIT, compiled)
        self._gains = np.ascontiguousarray(np.column_stack([self.kp, self.kd, self.inertia]))

    def _law(self, law_state: None, obs: NDArray[np.floating], reuse: bool) -> tuple[None, FloatArray]:
        return None, self._written_out(obs, self._gains)

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "preset": self.preset,
            "kp": self.kp.tolist(),
            "kd": self.kd.tolist(),
            "feedforward_inertia": self.inertia.tolist(),
        }


def quasi_static_bound(h_matrix: FloatArray, kp: float, torque: float) -> float:
    """‖e‖∞ ≤ ‖H⁻¹‖∞ · torque / K_p, rad: the tracking error at which K_p ξ supplies a
    required torque of ``torque`` N·m per joint when the arm moves slowly enough that
    damping and inertia lag are negligible (a quasi-static estimate, not a proof)."""
    return float(np.abs(np.linalg.inv(h_matrix)).sum(axis=1).max() * torque / kp)
