"""A model-free distributed consensus PID law with anti-windup.

    τ_i = −K_p,i ξ_i − K_d,i ξ̇_i − K_i,i I_i,      İ_i = ξ_i   (I_i = ∫ξ_i dt, rad·s)

ξ_i, ξ̇_i are the local neighbourhood errors of docs/theory/index.md §Error signals
(:mod:`sync_env.agents.errors`), as
in the PD baseline (:mod:`sync_env.agents.pd`), so the law is neighbour-only and knows nothing of
the robot. The integral is what PD lacks: it supplies the torque that holds the arm
(H_i = M α̇ + C α + g, up to ≈ 37 N·m on the paper's trajectory), so ξ_i need not carry
all of it. On the paper case the preset's high gains (K_p = 4000) bring the error to
≈ 0.02 rad, and the integral halves the RMS error of the same gains without it; what
remains is the integral's lag behind the time-varying load (:data:`PRESETS`).

The integral is the law's state (:class:`PIDState`), carried in the controller's
explicit :class:`sync_env.agents.base.State` and advanced by forward Euler once per control
period, after the torque of that period used I_k: I_{k+1} = I_k + dt·ξ_k.

Anti-windup (``anti_windup=True``, the default), two parts:

- *conditional integration* against the torque limit: when the scenario has one
  (``spec.torque_limit``), a joint whose unclipped torque is at or beyond the limit
  does not integrate an error that would drive it further into saturation (the
  integral may still move back);
- *a clamp on the integral's torque*: |K_i,i I_i| ≤ ``integral_limit`` N·m per joint,
  always, so the integral can never hold more torque than the largest load it is meant
  to supply (the preset's limit is above the arm's required torque).

``anti_windup=False`` integrates every error without limit (the textbook law), for
comparison: under saturation that integral grows without bound and the arm overshoots
when it comes out of saturation.

Linearised about a resting arm of inertia M, each mode λ of H = L + B behaves as
M s³ + K_d λ s² + K_p λ s + K_i λ = 0, stable (Routh–Hurwitz) iff K_i < K_d K_p λ / M:
the slowest mode λmin(H) and the heaviest inertia λmax(M) bound K_i (:func:`integral_bound`).
This is a linear heuristic, not a proof for the nonlinear arm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sync_env.agents import kernels
from sync_env.agents.base import Controller, SpecsLike, named_preset, per_follower, require_leader_signals
from sync_env.agents.errors import LocalErrorsLaw

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class PIDGains:
    """Gains of a preset, the same for every follower.

    Attributes:
        kp: K_p, N·m/rad.
        kd: K_d, N·m·s/rad.
        ki: K_i, N·m/(rad·s).
        integral_limit: the clamp on |K_i I| per joint, N·m.
    """

    kp: float
    kd: float
    ki: float
    integral_limit: float


PRESETS: dict[str, PIDGains] = {
    # The paper case (dt = 1 ms, torque limit 5000 N·m). A model-free law holds the
    # time-varying load only through its gains, and the slowest consensus mode λmin(H) =
    # 0.278 sees K_p·λmin: PD's K_p = 400 leaves 0.47 rad. Measured on the paper run over
    # 10 s (max error after 5 s / RMS over 5–10 s, rad): K_p = 1000, 2000, 4000 with
    # K_i = 2 K_p, K_d = 40: 0.13 / 0.033, 0.058 / 0.015, 0.030 / 0.0075; at K_p = 4000,
    # K_d = 40, K_i = 0, 4000, 8000: 0.038 / 0.017, 0.023 / 0.0078, 0.030 / 0.0075, within
    # 0.05 rad from 0.74, 1.68, 2.56 s (integral_bound, with λmax(M) = 3.98 kg·m², is
    # 40·4000·0.278/3.98 ≈ 11 000; past it, K_i = 20 000 swings by ±0.7 rad). K_d = 40
    # keeps the sampled loop's dt·K_d·d_i/λmin(M) at 0.47, 0.67 on a plant 30% lighter
    # than nominal; K_d = 50 (0.58, 0.83) is as accurate on the nominal plant but
    # chatters between the torque limits on the lighter one (1.2 rad, measured); 60–80
    # chatter on the nominal one. The price is the torque at t = 0, K_p·ξ(0): 3150 N·m
    # peak on the paper start (backstepping: 737). Under a torque limit of 100 N·m or
    # less the high gains saturate most steps and the error grows to 0.1–2 rad.
    "paper": PIDGains(kp=4000.0, kd=40.0, ki=4000.0, integral_limit=100.0),
    # The "rl" scenario (10 ms hold, |τ| ≤ 50 N·m): PD's rl gains, whose K_d is held down
    # by the sampled loop (sync_env.agents.pd), so joint 1 is lightly damped and integral action
    # barely helps (integral_bound: 6·120·0.278/3.98 ≈ 50): RMS over 5–10 s on 5 random
    # starts 0.475 rad (K_i = 0), 0.461 (5), 0.474 (10), 0.588 (30), 0.821 (60); K_p =
    # 60–80 is worse. The integral may hold up to the torque limit.
    "rl": PIDGains(kp=120.0, kd=6.0, ki=5.0, integral_limit=50.0),
    # ur5 (1 kHz): K_d = 3 as PD's; K_i below integral_bound (279 at K_p = 1000); the
    # integral may hold up to the shoulder's 150 N·m effort limit (baselines/suites/robots.toml
    # has the measurements).
    "ur5": PIDGains(kp=1000.0, kd=3.0, ki=100.0, integral_limit=150.0),
}


@dataclass(frozen=True)
class PIDState:
    """The PID law's own state for B envs.

    Attributes:
        integral: I = ∫ξ dt of every joint, (B, m, n), rad·s (zero at the start).
    """

    integral: FloatArray


def integral_bound(kp: float, kd: float, lambda_min_h: float, max_inertia: float) -> float:
    """K_i below which the linearised loop M s³ + K_d λ s² + K_p λ s + K_i λ is stable
    for every mode λ ≥ λmin(H), N·m/(rad·s) (Routh–Hurwitz: K_i < K_d K_p λ / M)."""
    return float(kd * kp * lambda_min_h / max_inertia)


class PIDController(Controller):
    """Distributed consensus PID law with anti-windup (its state: the integral of ξ).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        preset: gain preset, a key of :data:`PRESETS`: "paper" (default, dt = 1 ms) or
            "rl" (the rl scenario's 100 Hz hold and 50 N·m limit).
        kp: K_p,i, N·m/rad (scalar or one per follower); overrides the preset's.
        kd: K_d,i, N·m·s/rad (≥ 0); overrides the preset's.
        ki: K_i,i, N·m/(rad·s) (≥ 0; 0 is the PD law); overrides the preset's.
        integral_limit: the clamp on |K_i,i I_i| per joint, N·m (> 0); overrides the
            preset's. Used only with ``anti_windup``.
        anti_windup: conditional integration against the torque limit and the clamp
            (module docstring); False integrates without limit.
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`sync_env.agents.base`).
    """

    def __init__(
        self,
        specs: SpecsLike,
        preset: str = "paper",
        kp: ArrayLike | None = None,
        kd: ArrayLike | None = None,
        ki: ArrayLike | None = None,
        integral_limit: ArrayLike | None = None,
        anti_windup: bool = True,
        hold_compensation: bool = True,
    ) -> None:
        super().__init__(specs, hold_compensation)
        gains = named_preset(PRESETS, preset, "PID")
        if not isinstance(anti_windup, bool):
            raise TypeError(f"anti_windup must be True or False, got {anti_windup!r}")
        self.preset = preset
        self.anti_windup = anti_windup
        self.kp = per_follower(gains.kp if kp is None else kp, self.m, "kp")
        self.kd = per_follower(gains.kd if kd is None else kd, self.m, "kd", allow_zero=True)
        self.ki = per_follower(gains.ki if ki is None else ki, self.m, "ki", allow_zero=True)
        limit = gains.integral_limit if integral_limit is None else integral_limit
        self.integral_limit = per_follower(limit, self.m, "integral_limit")
        limits = [s.torque_limit for s in self.specs]
        # conditional integration needs the bound the env clips at; none: clamp only
        self.torque_limit = None if limits[0] is None else np.array(limits, dtype=float)  # (m, n) N·m
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        needs = {"leader_q": pinned, "leader_qd": pinned if np.any(self.kd > 0) else []}
        require_leader_signals(self.specs, needs, "PIDController")
        compiled = kernels.available()
        self.backend = "numba" if compiled else "numpy"
        self._errors = LocalErrorsLaw(self.layout, compiled)
        # |I| ≤ integral_limit / K_i (rad·s); no clamp on a follower with K_i = 0
        with np.errstate(divide="ignore"):
            self._integral_cap = np.where(self.ki > 0, self.integral_limit / self.ki, np.inf)[:, None]

    def _law(self, law_state: PIDState, obs: FloatArray, reuse: bool) -> tuple[PIDState, FloatArray]:
        err = self._errors(obs)
        I = law_state.integral  # the integral, as in the formulas
        tau = -self.kp[:, None] * err.xi - self.kd[:, None] * err.xi_dot - self.ki[:, None] * I
        step = self.dt * err.xi
        if self.anti_windup:
            if self.torque_limit is not None:
                # τ grows with −K_i I: integrating ξ pushes τ further out when τ·ξ < 0
                saturated = np.abs(tau) >= self.torque_limit
                step = np.where(saturated & (tau * err.xi < 0), 0.0, step)
            new = np.clip(I + step, -self._integral_cap, self._integral_cap)
        else:
            new = I + step
        if reuse:
            I[...] = new
            return law_state, tau
        return PIDState(new), tau

    def _init_law_state(self, num_envs: int) -> PIDState:
        return PIDState(np.zeros((num_envs, self.m, self.n)))

    def _reset_law_state(self, law_state: PIDState, mask: BoolArray, reuse: bool) -> PIDState:
        integral = law_state.integral if reuse else law_state.integral.copy()
        integral[mask] = 0.0
        return PIDState(integral)

    def signals_of(self, state: Any) -> dict[str, FloatArray]:
        """Recorded by the runner before each step. "integral_torque": K_i I, the torque
        the integral holds, (B, m, n), N·m."""
        if state is None:
            return {"integral_torque": np.zeros((0, self.m, self.n))}
        return {"integral_torque": self.ki[:, None] * state.law.integral}

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "preset": self.preset,
            "kp": self.kp.tolist(),
            "kd": self.kd.tolist(),
            "ki": self.ki.tolist(),
            "integral_limit": self.integral_limit.tolist(),
            "anti_windup": self.anti_windup,
        }
