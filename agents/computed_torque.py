"""A nominal-model computed-torque consensus law.

    τ_i = M̂_i(q_i) (q̈0 − K_d,i ξ̇_i − K_p,i ξ_i) + Ĉ_i(q_i, q̇_i) q̇_i + ĝ_i(q_i)

ξ_i, ξ̇_i are the local neighbourhood errors of docs/theory/index.md §Error signals
(:mod:`sync_env.agents.errors`);
M̂_i, Ĉ_i, ĝ_i are follower i's own nominal model (``spec.model`` with
``spec.nominal_params``), any :class:`sync_env.robot.LagrangianModel` in matrix form.
The reference acceleration is the leader's q̈0, so the law needs, as the backstepping
law does:

- q̈0 at every follower (the scenario's default broadcast; the paper's Remark 1);
- q0 and q̇0 only at pinned followers (b_i > 0), where ξ_i and ξ̇_i contain them
  (an unpinned follower's leader terms are multiplied by b_i = 0).

Closed loop. With the exact model (M̂ = M, Ĉ = C, ĝ = g) the law cancels the dynamics
and every follower obeys q̈_i = q̈0 − K_d,i ξ̇_i − K_p,i ξ_i. With the tracking errors
e = q − q0 of all followers stacked per joint and ξ = H e (H = L + B, docs/theory/index.md §The graph):

    ë = −K_d H ė − K_p H e,        K_p = diag(K_p,i), K_d = diag(K_d,i)

a linear system, the same for every joint (:meth:`ComputedTorqueController.closed_loop_matrix`).
With gains common to all followers each mode λ of H evolves as s² + K_d λ s + K_p λ,
stable for every λ > 0, so the law synchronises on any graph whose H is positive
definite (every component pinned). With per-follower gains stability holds when the
ratio K_p,i / K_d,i is the same for every follower (K_d H is then similar to the
symmetric positive definite K_d^½ H K_d^½); other per-follower gains can be checked
with the closed-loop matrix. Its slowest decay rate is
:meth:`~ComputedTorqueController.convergence_rate`: for overdamped modes it tends to
K_p / K_d as λ grows, so, unlike backstepping's k·λmin(H), the slowest mode need not
be λmin's.

Under a zero-order hold the own-velocity feedback −K_d d_i q̇_i (d_i = Σ_j a_ij + b_i)
acts like an explicit Euler step of rate K_d d_i: the hold-compensated loop needs
dt·K_d·d_i below 1 (2 without compensation); building the law past it warns.

Model error (a mass mismatch, friction) leaves a residual torque the law does not
compensate, which K_p ξ must then hold, as in PD: that is the price of a fixed nominal
model, which the adaptive law learns around.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sync_env.agents import kernels
from sync_env.agents.base import Controller, SpecsLike, named_preset, per_follower, require_leader_signals
from sync_env.agents.errors import LocalErrorsLaw, matvec

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ComputedTorqueGains:
    """Gains of a preset, the same for every follower: kp in 1/s², kd in 1/s (they
    multiply the nominal M̂, so they are accelerations per unit error)."""

    kp: float
    kd: float


PRESETS: dict[str, ComputedTorqueGains] = {
    # The paper case (dt = 1 ms, eig(H) = 0.278, 1.189, 2.433). Among K_d ≤ 80 and
    # K_p ≤ 1600 the slowest closed-loop rate (convergence_rate) grows with K_d; K_d = 40
    # gives 5.3 1/s at K_p = 200 (5.6 at 400, where λmin's mode is underdamped) and
    # keeps the torque at t = 0, M̂·(K_p ξ(0) + …), below backstepping's; the slowest
    # mode's damping ratio K_d √λmin / (2 √K_p) is 0.75. dt·K_d·d_i = 0.06. Measured on
    # the paper run: 1.7e-3 rad at 1 s, 9.7e-6 at 2 s, ≤ 2.8e-6 from 5 s on, within
    # 1e-3 rad from 1.10 s, peak |τ| 649 N·m (K_p = 400: 0.76 s, 1274 N·m).
    "paper": ComputedTorqueGains(kp=200.0, kd=40.0),
    # The "rl" scenario (10 ms hold, |τ| ≤ 50 N·m). Measured on 5 random starts (RMS
    # tracking over 5–10 s, worst follower; fraction of clipped steps): K_p, K_d = 25, 10:
    # 3.0e-4, 0.3%; 100, 20: 1.2e-4, 1.2%; 100, 30: 9.0e-5, 0.9%; 200, 40: 6.6e-5, 1.5%;
    # 400, 40: 4.9e-5, 3.2%. K_p = 100, K_d = 30 keeps dt·K_d·d_i = 0.45, well inside the
    # hold-compensated limit of 1 (200, 40: 0.6).
    "rl": ComputedTorqueGains(kp=100.0, kd=30.0),
    # ur5 (1 kHz, per-joint URDF limits): K_p, K_d = 50, 20 is the stiffest pair that
    # never clips the 28 N·m wrists (peak 92 N·m on the shoulder); below 1e-5 rad from 5 s.
    "ur5": ComputedTorqueGains(kp=50.0, kd=20.0),
}


class ComputedTorqueController(Controller):
    """Computed-torque consensus law on the follower's nominal model (static but for the
    hold memory).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        preset: gain preset, a key of :data:`PRESETS`: "paper" (default, dt = 1 ms) or
            "rl" (the rl scenario's 100 Hz hold and 50 N·m limit).
        kp: K_p,i, 1/s² (scalar or one per follower, > 0); overrides the preset's.
        kd: K_d,i, 1/s (> 0); overrides the preset's.
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`sync_env.agents.base`).

    Attributes:
        backend: "numba" when the local errors run compiled (:mod:`sync_env.agents.kernels`),
            else "numpy"; the model terms are numpy (matrix form, any model).
    """

    def __init__(
        self,
        specs: SpecsLike,
        preset: str = "paper",
        kp: ArrayLike | None = None,
        kd: ArrayLike | None = None,
        hold_compensation: bool = True,
    ) -> None:
        super().__init__(specs, hold_compensation)
        gains = named_preset(PRESETS, preset, "computed-torque")
        self.preset = preset
        self.kp = per_follower(gains.kp if kp is None else kp, self.m, "kp")
        self.kd = per_follower(gains.kd if kd is None else kd, self.m, "kd")
        self.model = self.specs[0].model
        self.params = np.stack([s.nominal_params for s in self.specs])  # (m, P), broadcasts over B
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        require_leader_signals(
            self.specs,
            {"leader_q": pinned, "leader_qd": pinned, "leader_qdd": range(self.m)},
            "ComputedTorqueController",
        )
        compiled = kernels.available()
        self.backend = "numba" if compiled else "numpy"
        self._errors = LocalErrorsLaw(self.layout, compiled)
        ratio = self.sampling_ratio()
        limit = 1.0 if hold_compensation else 2.0
        if np.any(ratio >= limit):
            warnings.warn(
                f"ComputedTorqueController gains are too high for the control period dt = {self.dt} s: "
                f"dt·K_d·d_i = {np.round(ratio, 2).tolist()} reaches the sampled-data limit {limit:g}, "
                f"so the loop will chatter or diverge; lower kd (preset='rl' is tuned for dt = 0.01 s)",
                stacklevel=2,
            )

    def _law(self, law_state: None, obs: NDArray[np.floating], reuse: bool) -> tuple[None, FloatArray]:
        err = self._errors(obs)
        q, qd, params = err.q, err.qd, self.params
        accel = err.leader_qdd - self.kd[:, None] * err.xi_dot - self.kp[:, None] * err.xi  # rad/s²
        M = self.model.mass_matrix(q, params)
        C = self.model.coriolis_matrix(q, qd, params)
        return None, matvec(M, accel) + matvec(C, qd) + self.model.gravity(q, params)

    # ------------------------------------------------------------------ analysis

    def sampling_ratio(self) -> FloatArray:
        """dt·K_d,i·d_i per follower (d_i = Σ_j a_ij + b_i): the own-velocity feedback's
        Euler-step ratio under the hold (module docstring)."""
        d = np.array([s.neighbour_weights.sum() + s.pinning_gain for s in self.specs])
        return self.dt * self.kd * d

    def closed_loop_matrix(self, h_matrix: ArrayLike) -> FloatArray:
        """The exact-model closed loop d/dt [e; ė] = A [e; ė] of one joint, (2m, 2m), for
        the graph's H = L + B (m, m): A = [[0, I], [−K_p H, −K_d H]]. The controller
        itself never uses H (it is global); this is for analysis and tests."""
        H = np.asarray(h_matrix, dtype=float)
        if H.shape != (self.m, self.m):
            raise ValueError(f"h_matrix must be H = L + B of shape ({self.m}, {self.m}), got {H.shape}")
        A = np.zeros((2 * self.m, 2 * self.m))
        A[: self.m, self.m :] = np.eye(self.m)
        A[self.m :, : self.m] = -self.kp[:, None] * H
        A[self.m :, self.m :] = -self.kd[:, None] * H
        return A

    def convergence_rate(self, h_matrix: ArrayLike) -> float:
        """The exact-model closed loop's slowest decay rate, −max Re eig(A), 1/s (e and ė
        decay like exp(−rate·t) once the faster modes are gone)."""
        return float(-np.linalg.eigvals(self.closed_loop_matrix(h_matrix)).real.max())

    def config(self) -> dict[str, Any]:
        return {**super().config(), "preset": self.preset, "kp": self.kp.tolist(), "kd": self.kd.tolist()}
