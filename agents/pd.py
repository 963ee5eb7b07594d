"""A model-free distributed PD / consensus baseline.

    τ_i = −K_p,i ξ_i − K_d,i ξ̇_i + J_i q̈0

ξ_i and ξ̇_i are the local neighbourhood errors of DESIGN.md §2 (the consensus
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

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Controller, SpecsLike, per_follower, require_leader_signals
from agents.errors import local_errors

FloatArray = NDArray[np.float64]

# Default gains for the paper case (dt = 1 ms): K_p = 400 N·m/rad holds the largest
# required torque (≈ 37 N·m) at ξ ≈ 0.09 rad; K_d = 40 N·m·s/rad damps the slowest
# consensus mode, and dt·K_d·d_i/λmin(M) ≤ 0.47 keeps the sampled loop stable.
DEFAULT_KP = 400.0
DEFAULT_KD = 40.0


class PDController(Controller):
    """Distributed PD law on the consensus errors (stateless apart from the hold).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        kp: K_p,i, N·m/rad (scalar or one per follower).
        kd: K_d,i, N·m·s/rad.
        feedforward_inertia: J_i, kg·m², multiplies the broadcast q̈0 (0: none).
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`agents.base`).
    """

    def __init__(
        self,
        specs: SpecsLike,
        kp: ArrayLike = DEFAULT_KP,
        kd: ArrayLike = DEFAULT_KD,
        feedforward_inertia: ArrayLike = 0.0,
        hold_compensation: bool = True,
    ) -> None:
        super().__init__(specs, hold_compensation)
        self.kp = per_follower(kp, self.m, "kp")
        self.kd = per_follower(kd, self.m, "kd", allow_zero=True)
        self.inertia = per_follower(feedforward_inertia, self.m, "feedforward_inertia", allow_zero=True)
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        needs = {"leader_q": pinned, "leader_qd": pinned if np.any(self.kd > 0) else []}
        if np.any(self.inertia > 0):
            needs["leader_qdd"] = [i for i in range(self.m) if self.inertia[i] > 0]
        require_leader_signals(self.specs, needs, "PDController")

    def _torque(self, obs: FloatArray) -> FloatArray:
        err = local_errors(self.layout, obs)
        tau = -self.kp[:, None] * err.xi - self.kd[:, None] * err.xi_dot
        return tau + self.inertia[:, None] * err.leader_qdd

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "kp": self.kp.tolist(),
            "kd": self.kd.tolist(),
            "feedforward_inertia": self.inertia.tolist(),
        }


def quasi_static_bound(h_matrix: FloatArray, kp: float, torque: float) -> float:
    """‖e‖∞ ≤ ‖H⁻¹‖∞ · torque / K_p, rad: the tracking error at which K_p ξ supplies a
    required torque of ``torque`` N·m per joint when the arm moves slowly enough that
    damping and inertia lag are negligible (a quasi-static estimate, not a proof)."""
    return float(np.abs(np.linalg.inv(h_matrix)).sum(axis=1).max() * torque / kp)
