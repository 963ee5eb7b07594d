"""The one experiment runner: roll a policy out on a scenario and record everything.

Shared by ``sync-env reproduce``, ``simulate``, the controller benchmark and RL
evaluation. It drives the batched core (:class:`sync_env.core.SyncCore`) directly
with ``num_envs`` ≥ 1 identical-scenario envs, all starting together and running for
a fixed number of control steps, and returns a :class:`Rollout` of plain arrays that
:mod:`sync_env.baselines.metrics` turns into numbers.

A policy is anything with ``policy(obs (B, m, obs_dim)) -> torques (B, m, n)``: an
:class:`sync_env.agents.base.Controller`, a learned policy wrapped to that signature, or a
plain function. When it has ``reset(num_envs=...)`` and ``signals()`` (as
controllers do), the runner resets it and records its internal signals. When it has
``lyapunov_gains()``, the runner adds V(t) of docs/theory/index.md §Backstepping, computed from the recorded
global states (the controller itself never sees them).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from sync_env.baselines.metrics import lyapunov
from sync_env.baselines.rollout import BoolArray, FloatArray, Policy, Rollout

from sync_env.core import SyncCore
from sync_env.scenario import MAX_EPISODE_STEPS, Scenario, make_scenario

__all__ = ["Policy", "Rollout", "control_steps", "run"]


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
    steps = control_steps(sc, horizon)
    if steps % stride:
        raise ValueError(f"the {steps} control steps are not a multiple of stride = {stride}")
    core = SyncCore(sc, num_envs=num_envs, obs_dtype=np.float64)
    obs = core.reset(seed=seed, q=q_init, qd=qd_init)
    if hasattr(policy, "reset"):
        policy.reset(num_envs=core.num_envs)
    rec = _Recorder(policy, core, steps // stride, stride)
    bar, own_bar = _progress(progress, steps)
    try:
        for step in range(steps):
            obs = rec.step(step, obs)
            if bar is not None:
                bar.update(1)
    finally:
        if own_bar:
            bar.close()
    return rec.rollout()


def control_steps(scenario: Scenario, horizon: float | None = None) -> int:
    """Control steps in ``horizon`` s (default: the scenario's episode, its max_steps),
    rounded to whole control periods."""
    if horizon is None:
        return scenario.max_steps
    if not (isinstance(horizon, (int, float)) and horizon >= scenario.dt):
        raise ValueError(f"horizon must be at least one control period ({scenario.dt} s), got {horizon!r}")
    steps = horizon / scenario.dt
    if not math.isfinite(steps) or steps > MAX_EPISODE_STEPS:
        raise ValueError(
            f"horizon {horizon:g} s is {steps:.3g} control steps of {scenario.dt:g} s; at most "
            f"{MAX_EPISODE_STEPS:,} are supported: shorten the horizon"
        )
    return round(steps)


class _Recorder:
    """Steps the core with the policy's torques and keeps the samples of a Rollout."""

    def __init__(self, policy: Policy, core: SyncCore, samples: int, stride: int) -> None:
        B, m, n = core.num_envs, core.m, core.n
        K = samples
        self.policy, self.core, self.stride = policy, core, stride
        self.shape = (B, m, n)
        self.q = np.full((K + 1, B, m, n), np.nan)
        self.qd = np.full((K + 1, B, m, n), np.nan)
        self.tau = np.full((K, B, m, n), np.nan)
        self.tau_cmd = np.full((K, B, m, n), np.nan)
        self.clipped = np.zeros((K, B, m), dtype=bool)
        self.signals: dict[str, list[FloatArray]] = {}
        self.alive: BoolArray = np.ones(B, dtype=bool)
        self.diverged_at = np.full(B, np.nan)
        self.returns = np.zeros((B, m))
        self.term_returns = {name: np.zeros((B, m)) for name in core.reward_term_names}
        self.record_state(0)

    def record_state(self, k: int) -> None:
        alive, core = self.alive, self.core
        self.q[k, alive], self.qd[k, alive] = core.q[alive], core.qd[alive]
        if hasattr(self.policy, "signals"):
            for name, value in self.policy.signals().items():
                arr = np.array(value, dtype=float)
                arr[~alive] = np.nan
                self.signals.setdefault(name, []).append(arr)

    def step(self, step: int, obs: FloatArray) -> FloatArray:
        """One control step from ``obs``; returns the next observations."""
        command = np.asarray(self.policy(obs), dtype=np.float64)
        if command.shape != self.shape:
            raise ValueError(
                f"the policy returned shape {command.shape}; it must return torques of shape "
                f"{self.shape} (envs, followers, joints) in N·m"
            )
        alive, stride = self.alive, self.stride
        # a diverged env's sanitised state means nothing; hold it at zero torque
        command = np.where(alive[:, None, None], command, 0.0)
        res = self.core.step(command)
        self.returns[alive] += res.reward[alive]
        for name, value in res.reward_terms.items():
            self.term_returns[name][alive] += value[alive]
        newly = res.terminated & alive
        if (step + 1) % stride == 0 or newly.any():
            k = step // stride
            self.tau[k, alive], self.tau_cmd[k, alive] = res.torque[alive], command[alive]
            self.clipped[k] = res.clipped & alive[:, None]
        if newly.any():
            self.diverged_at[newly] = (step + 1) * self.core.scenario.dt
            alive &= ~newly
        if (step + 1) % stride == 0:
            self.record_state((step + 1) // stride)
        return res.obs

    def rollout(self) -> Rollout:
        sc, policy, stride = self.core.scenario, self.policy, self.stride
        t = np.arange(self.q.shape[0]) * (stride * sc.dt)
        q0, qd0, _ = sc.leader.evaluate(t)
        rollout = Rollout(
            scenario=sc,
            t=t,
            q=self.q,
            qd=self.qd,
            q0=q0,
            qd0=qd0,
            tau=self.tau,
            tau_cmd=self.tau_cmd,
            clipped=self.clipped,
            signals={name: np.stack(v) for name, v in self.signals.items()},
            diverged_at=self.diverged_at,
            returns=self.returns,
            dt=sc.dt,
            stride=stride,
            config=policy.config() if hasattr(policy, "config") else {},
            term_returns=self.term_returns,
        )
        gains = policy.lyapunov_gains() if hasattr(policy, "lyapunov_gains") else None
        if gains is not None:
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
