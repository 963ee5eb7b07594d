"""The record of a rollout: plain arrays that :mod:`sync_env.baselines.metrics` turns into numbers.

Its own module so that the runner (which writes it) and the metrics (which read it)
both depend on it and not on each other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sync_env.scenario import Scenario

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Policy = Callable[[FloatArray], FloatArray]


@dataclass
class Rollout:
    """A recorded rollout of B envs over T control steps (m followers, n joints).

    Times index the samples t_k = k·dt·stride, k = 0..K. State arrays are sampled at
    those instants; ``tau`` is the torque applied over [t_k, t_k + dt) (held), so it has
    one entry per recorded control step. After an env diverges its entries are NaN.

    Attributes:
        scenario: the scenario that was run.
        t: (K+1,) sample times, s.
        q, qd: (K+1, B, m, n) joint angles (rad) and velocities (rad/s).
        q0, qd0: (K+1, n) leader position (rad) and velocity (rad/s).
        tau: (K, B, m, n) applied torque, N·m. tau_cmd: the same, before clipping.
        clipped: (K, B, m) the torque limit clipped some joint.
        signals: internal signals, name -> (K+1, B, ...): whatever per-env shape the
            policy's ``signals()`` returns, e.g. "weight_norm" (K+1, B, m); "V" (K+1, B)
            when the policy exposes Lyapunov gains.
        diverged_at: (B,) time (s) the env diverged, NaN if it never did.
        returns: (B, m) each follower's episode return, the sum of the env's reward over
            every control step it ran (with the divergence term on the step it diverged).
        term_returns: term name -> (B, m) each follower's episode return of that reward
            term (the task's terms, then divergence; they sum to ``returns``).
        dt: seconds between consecutive ``tau`` samples' control periods (= scenario.dt).
        stride: control steps between recorded samples.
        config: the policy's configuration (``policy.config()`` if it has one).
    """

    scenario: Scenario
    t: FloatArray
    q: FloatArray
    qd: FloatArray
    q0: FloatArray
    qd0: FloatArray
    tau: FloatArray
    tau_cmd: FloatArray
    clipped: BoolArray
    signals: dict[str, FloatArray]
    diverged_at: FloatArray
    returns: FloatArray
    dt: float
    stride: int = 1
    config: dict[str, Any] = field(default_factory=dict)
    term_returns: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def q_rel(self) -> FloatArray:
        """q − δ (K+1, B, m, n), rad: the positions relative to the task's offsets (q
        itself under consensus), what every error metric compares with q0."""
        sc = self.scenario
        offsets = sc.task.offsets(sc.num_followers, sc.n_dof)
        return self.q if offsets is None else self.q - offsets

    @property
    def num_envs(self) -> int:
        return int(self.q.shape[1])

    @property
    def diverged(self) -> BoolArray:
        return ~np.isnan(self.diverged_at)
