"""The one experiment runner: roll a policy out on a scenario and record everything.

Shared by ``sync-env reproduce``, ``simulate``, the controller benchmark and RL
evaluation. It drives the batched core (:class:`sync_env.core.SyncCore`) directly
with ``num_envs`` ≥ 1 identical-scenario envs, all starting together and running for
a fixed number of control steps, and returns a :class:`Rollout` of plain arrays that
:mod:`baselines.metrics` turns into numbers.

A policy is anything with ``policy(obs (B, m, obs_dim)) -> torques (B, m, n)``: an
:class:`agents.base.Controller`, a learned policy wrapped to that signature, or a
plain function. When it has ``reset(num_envs=...)`` and ``signals()`` (as
controllers do), the runner resets it and records its internal signals. When it has
``lyapunov_gains()``, the runner adds V(t) of DESIGN.md §3, computed from the recorded
global states (the controller itself never sees them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sync_env.core import SyncCore
from sync_env.scenario import Scenario, make_scenario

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

    @property
    def num_envs(self) -> int:
        return int(self.q.shape[1])

    @property
    def diverged(self) -> BoolArray:
        return ~np.isnan(self.diverged_at)


def run(
    policy: Policy,
    scenario: str | Scenario = "paper",
    num_envs: int = 1,
    horizon: float | None = None,
    seed: int | None = 0,
    q_init: FloatArray | None = None,
    qd_init: FloatArray | None = None,
    stride: int = 1,
    progress: Any = None,
) -> Rollout:
    """Roll ``policy`` out on ``scenario`` and record it.

    Args:
        policy: obs (B, m, obs_dim) float64 -> torques (B, m, n), N·m.
        scenario: a preset name or a Scenario.
        num_envs: B, envs run together (they differ only by their seeded initial state).
        horizon: seconds to run (default: the scenario's horizon); rounded to whole
            control periods.
        seed: seeds the core's generator (random initial states).
        q_init, qd_init: (m, n) initial state (rad, rad/s) for every env, replacing the
            scenario's.
        stride: record every ``stride``-th control step (1: all). With stride > 1 the
            torque metrics (peak, effort) see only the recorded steps.
        progress: None, True (own tqdm bar) or an object with ``update(n)`` (a shared
            tqdm bar), advanced once per control step.

    Returns:
        The :class:`Rollout`. Observations are float64 so that errors far below float32
        resolution (1e-8 rad) are visible to the controller.
    """
    sc = make_scenario(scenario)
    if not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride!r}")
    horizon = sc.horizon if horizon is None else horizon
    if not (isinstance(horizon, (int, float)) and horizon >= sc.dt):
        raise ValueError(f"horizon must be at least one control period ({sc.dt} s), got {horizon!r}")
    steps = round(horizon / sc.dt)
    if steps % stride:
        raise ValueError(f"the {steps} control steps are not a multiple of stride = {stride}")
    core = SyncCore(sc, num_envs=num_envs, obs_dtype=np.float64)
    obs = core.reset(seed=seed, q=q_init, qd=qd_init)
    B, m, n = core.num_envs, core.m, core.n
    if hasattr(policy, "reset"):
        policy.reset(num_envs=B)
    K = steps // stride
    q = np.full((K + 1, B, m, n), np.nan)
    qd = np.full((K + 1, B, m, n), np.nan)
    tau = np.full((K, B, m, n), np.nan)
    tau_cmd = np.full((K, B, m, n), np.nan)
    clipped = np.zeros((K, B, m), dtype=bool)
    signals: dict[str, list[FloatArray]] = {}
    alive = np.ones(B, dtype=bool)
    diverged_at = np.full(B, np.nan)
    returns = np.zeros((B, m))
    bar, own_bar = _progress(progress, steps)

    def record_state(k: int) -> None:
        q[k, alive], qd[k, alive] = core.q[alive], core.qd[alive]
        if hasattr(policy, "signals"):
            for name, value in policy.signals().items():
                arr = np.array(value, dtype=float)
                arr[~alive] = np.nan
                signals.setdefault(name, []).append(arr)

    record_state(0)
    try:
        for step in range(steps):
            command = np.asarray(policy(obs), dtype=np.float64)
            if command.shape != (B, m, n):
                raise ValueError(
                    f"the policy returned shape {command.shape}; it must return torques of shape "
                    f"({B}, {m}, {n}) (envs, followers, joints) in N·m"
                )
            # a diverged env's sanitised state means nothing; hold it at zero torque
            command = np.where(alive[:, None, None], command, 0.0)
            res = core.step(command)
            returns[alive] += res.reward[alive]
            obs = res.obs
            newly = res.terminated & alive
            if (step + 1) % stride == 0 or newly.any():
                k = step // stride
                tau[k, alive], tau_cmd[k, alive] = res.torque[alive], command[alive]
                clipped[k] = res.clipped & alive[:, None]
            if newly.any():
                diverged_at[newly] = (step + 1) * sc.dt
                alive &= ~newly
            if (step + 1) % stride == 0:
                record_state((step + 1) // stride)
            if bar is not None:
                bar.update(1)
    finally:
        if own_bar:
            bar.close()
    t = np.arange(K + 1) * (stride * sc.dt)
    q0, qd0, _ = sc.leader.evaluate(t)
    rollout = Rollout(
        scenario=sc,
        t=t,
        q=q,
        qd=qd,
        q0=q0,
        qd0=qd0,
        tau=tau,
        tau_cmd=tau_cmd,
        clipped=clipped,
        signals={name: np.stack(v) for name, v in signals.items()},
        diverged_at=diverged_at,
        returns=returns,
        dt=sc.dt,
        stride=stride,
        config=policy.config() if hasattr(policy, "config") else {},
    )
    gains = policy.lyapunov_gains() if hasattr(policy, "lyapunov_gains") else None
    if gains is not None:
        from baselines.metrics import lyapunov

        rollout.signals["V"] = lyapunov(rollout, *gains)
    return rollout


def _progress(progress: Any, total: int) -> tuple[Any, bool]:
    if progress is None or progress is False:
        return None, False
    if progress is True:
        from tqdm.auto import tqdm

        return tqdm(total=total, unit="step", leave=False), True
    if not hasattr(progress, "update"):
        raise TypeError("progress must be None, True or an object with update(n) (e.g. a tqdm bar)")
    return progress, False
