"""The scripted-policy interface shared by every controller in :mod:`agents`.

A controller is built from the environment's public description of its agents (one
:class:`sync_env.spec.AgentSpec` per follower, from ``env.agent_specs`` or
:func:`sync_env.describe_agents`), never from the simulator. It acts on observations
only, sliced by field name through ``spec.layout``:

- ``policy(obs)``: batched, obs of shape (B, m, obs_dim) -> torques (B, m, n), N·m;
- ``policy.act(observations)``: PettingZoo style, {agent: (obs_dim,)} -> {agent: (n,)};
- ``policy.reset(mask=None, num_envs=None)``: reset internal state (all envs, or the
  envs where the (B,) ``mask`` is True, as a vector env's autoreset needs);
- ``policy.signals()``: internal signals worth recording (e.g. ‖Ŵ‖), each (B, m).

Observations may be float32 (the envs' default) or float64; they are used in float64.
float32 rounds angles to ≈ 3e-8 rad, so pass ``obs_dtype="float64"`` to the env when
errors below ~1e-7 rad matter (the experiment runner always does).

Each call is one control step: stateful parts (the adaptive law's weights, the hold
compensation's memory) advance on every call, so call ``reset`` when the env resets.

Sample-and-hold compensation (``hold_compensation=True``, the default). The laws are
continuous-time; the env holds each torque for a whole control period (zero-order
hold), which lags the continuous law by half a period on average. In the paper case
(dt = 1 ms) that lag alone leaves a tracking-error floor of ≈1.5e-4 rad, proportional
to dt. With compensation the torque sent for period k is the law's value linearly
extrapolated to the middle of the period, τ_k + ½(τ_k − τ_{k−1}) (second-order
Adams–Bashforth), so the held torque matches the continuous law's average over the
period to O(dt²); the floor drops to ≈7e-7 rad. The extrapolation is stable while the
loop's rate times dt stays below 1 (half the plain limit of 2).

Every law is vectorised over (B, m): follower i's torque is computed from row i of
the observation with per-follower gains broadcast along the follower axis, so there is
no per-agent Python loop. Torques are returned unclipped; the environment applies its
torque limit and reports the clip.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sync_env.spec import AgentSpec

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
SpecsLike = Sequence[AgentSpec] | Mapping[str, AgentSpec]


def as_specs(specs: SpecsLike) -> tuple[AgentSpec, ...]:
    """Validate agent specs (a sequence, or the ParallelEnv's ``agent_specs`` dict) and
    return them as a tuple in follower order."""
    if isinstance(specs, Mapping):
        specs = tuple(specs.values())
    specs = tuple(specs)
    if not specs:
        raise ValueError("a controller needs at least one AgentSpec (env.agent_specs or describe_agents)")
    for s in specs:
        if not isinstance(s, AgentSpec):
            raise TypeError(
                f"controllers are built from sync_env.spec.AgentSpec objects "
                f"(env.agent_specs or describe_agents(scenario)), got {type(s).__name__}"
            )
    specs = tuple(sorted(specs, key=lambda s: s.index))
    if [s.index for s in specs] != list(range(len(specs))):
        raise ValueError(
            f"agent specs must cover followers 0..m-1 exactly once, got indices {[s.index for s in specs]}"
        )
    first = specs[0]
    for s in specs[1:]:
        if s.layout != first.layout or s.n_dof != first.n_dof or s.dt != first.dt:
            raise ValueError(
                "all agent specs must come from one scenario (same observation layout, joints and dt)"
            )
    return specs


def per_follower(value: ArrayLike, m: int, name: str, allow_zero: bool = False) -> FloatArray:
    """A gain given as a scalar or one value per follower, as a read-only array (m,)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise ValueError(
            f"{name} must be a scalar or have one value per follower ({m}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {bound} for every follower, got {arr}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def require_leader_signals(
    specs: tuple[AgentSpec, ...], needs: Mapping[str, Sequence[int]], law: str
) -> None:
    """Raise if a follower lacks a leader signal the law needs there.

    ``needs`` maps a leader field ("leader_q", "leader_qd", "leader_qdd") to the
    follower indices that need it. The error names the Scenario option that turns
    the broadcast on.
    """
    option = {
        "leader_q": "broadcast={'position': 'all'}",
        "leader_qd": "broadcast={'velocity': True}",
        "leader_qdd": "broadcast={'acceleration': True}",
    }
    for field, indices in needs.items():
        missing = [specs[i].name for i in indices if field not in specs[i].receives]
        if missing:
            what = {"leader_q": "position q0", "leader_qd": "velocity q̇0", "leader_qdd": "acceleration q̈0"}
            raise ValueError(
                f"{law} needs the leader's {what[field]} at {', '.join(missing)}, which the scenario "
                f"does not send there; build the env with {option[field]} "
                f"(e.g. sync_env.parallel_env('paper', {option[field]}))"
            )


class Controller:
    """Base class: spec handling, the batched call, the dict call and state reset.

    Subclasses implement :meth:`_torque`, the continuous-time law evaluated at the
    sample (a stateful law also advances its own state there), and, if stateful,
    :meth:`_reset_state`.

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        hold_compensation: extrapolate the torque to the middle of the hold period
            (see the module docstring); False sends the law's sampled value as is.
    """

    # True when the subclass's _torque takes float32 observations as they are (and
    # reads them in float64 itself), sparing a converted copy of the batch; otherwise
    # _torque always receives float64
    _reads_float32: ClassVar[bool] = False

    def __init__(self, specs: SpecsLike, hold_compensation: bool = True) -> None:
        if not isinstance(hold_compensation, bool):
            raise TypeError(f"hold_compensation must be True or False, got {hold_compensation!r}")
        self.hold_compensation = hold_compensation
        self.specs = as_specs(specs)
        self.layout = self.specs[0].layout
        self.m = len(self.specs)
        self.n = self.specs[0].n_dof
        self.dt = self.specs[0].dt  # [s] control period
        self.agents = tuple(s.name for s in self.specs)
        self.num_envs: int | None = None  # set by reset() or the first call

    # ------------------------------------------------------------------ public API

    def __call__(self, obs: ArrayLike) -> FloatArray:
        """Torques (B, m, n) in N·m for observations (B, m, obs_dim)."""
        obs = self._check_obs(obs)
        if self.num_envs != obs.shape[0]:
            if self.num_envs is None:
                self.reset(num_envs=obs.shape[0])
            else:
                raise ValueError(
                    f"the controller holds state for {self.num_envs} envs but got a batch of "
                    f"{obs.shape[0]}: call reset(num_envs={obs.shape[0]}) first"
                )
        tau = self._torque(obs)
        if not self.hold_compensation:
            return tau
        if self._has_prev.all():  # the usual case: no temporaries beyond the result
            out = 1.5 * tau
            out -= 0.5 * self._prev_tau
        else:  # envs that have a previous sample extrapolate, fresh ones hold
            has = self._has_prev[:, None, None]
            out = np.where(has, 1.5 * tau - 0.5 * self._prev_tau, tau)
        self._prev_tau = tau
        self._has_prev[:] = True
        return out

    def act(self, observations: Mapping[str, ArrayLike]) -> dict[str, FloatArray]:
        """PettingZoo-style call: {agent: obs (obs_dim,)} -> {agent: torque (n,)}, B = 1."""
        if not isinstance(observations, Mapping):
            raise TypeError(f"observations must be a dict agent -> array, got {type(observations).__name__}")
        missing = [a for a in self.agents if a not in observations]
        unknown = [a for a in observations if a not in self.agents]
        if missing or unknown:
            raise ValueError(
                f"observations must hold exactly this controller's agents; "
                f"missing {missing}, unknown {unknown}"
            )
        obs = np.stack([np.asarray(observations[a], dtype=np.float64) for a in self.agents])[None]
        tau = self(obs)[0]
        return {a: tau[i] for i, a in enumerate(self.agents)}

    def reset(self, mask: ArrayLike | None = None, num_envs: int | None = None) -> None:
        """Reset internal state: every env (``mask`` None), or the envs where ``mask`` (B,)
        is True. ``num_envs`` (re)sizes the state to B envs, all reset."""
        if num_envs is not None:
            if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
                raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
            self.num_envs = int(num_envs)
            self._prev_tau = np.zeros((self.num_envs, self.m, self.n))  # law's last value, N·m
            self._has_prev = np.zeros(self.num_envs, dtype=bool)
            self._reset_state(np.ones(self.num_envs, dtype=bool), resize=True)
            return
        if self.num_envs is None:
            if mask is not None:
                raise ValueError("reset(mask=...) needs the batch size: call reset(num_envs=B) first")
            return  # state is created at the first call
        full = np.ones(self.num_envs, dtype=bool)
        sel = full if mask is None else np.asarray(mask, dtype=bool)
        if sel.shape != (self.num_envs,):
            raise ValueError(f"reset mask must have shape ({self.num_envs},), got {sel.shape}")
        self._has_prev[sel] = False
        self._reset_state(sel, resize=False)

    def signals(self) -> dict[str, FloatArray]:
        """Internal signals for the experiment runner, each (B, m). Stateless laws: none."""
        return {}

    def lyapunov_gains(self) -> tuple[FloatArray, FloatArray] | None:
        """(k, p), each (m,), when the law is analysed with DESIGN.md §3's
        V = ½ eᵀ(H⊗I)e + Σ z_iᵀ M_i z_i / (2 p_i); else None. V needs the global state,
        so it is computed by the experiment runner from recorded states, not here."""
        return None

    def config(self) -> dict[str, Any]:
        """The controller's effective configuration, JSON-serialisable (for results)."""
        return {"controller": type(self).__name__, "hold_compensation": self.hold_compensation}

    # ------------------------------------------------------------------ subclass hooks

    def _torque(self, obs: FloatArray) -> FloatArray:
        raise NotImplementedError

    def _reset_state(self, mask: BoolArray, resize: bool) -> None:
        """Reset the state of the envs in ``mask`` (stateless laws have none)."""

    # ------------------------------------------------------------------ helpers

    def _check_obs(self, obs: ArrayLike) -> NDArray[np.floating]:
        arr = np.asarray(obs)
        if not (self._reads_float32 and arr.dtype == np.float32):
            arr = np.asarray(arr, dtype=np.float64)
        expected = (self.m, self.layout.dim)
        if arr.ndim != 3 or arr.shape[1:] != expected:
            raise ValueError(
                f"observations must have shape (num_envs, {self.m}, {self.layout.dim}) "
                f"(envs, followers, obs_dim), got {arr.shape}"
            )
        return arr
