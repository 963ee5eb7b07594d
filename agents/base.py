"""The scripted-policy interface shared by every controller in :mod:`sync_env.agents`.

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

A controller is a small system with explicit state (:class:`State`: the hold
compensation's memory and the law's own, e.g. the adaptive law's weights):

- ``state = policy.init_state(num_envs)``;
- ``state, tau = policy.step(state, obs)``: one control step, a pure function of its
  arguments (the given state is left as it was);
- ``state = policy.reset_state(state, mask)``: the envs in ``mask`` back to their start.

The first list's calls are a thin stateful wrapper over these: the controller keeps
one :class:`State` in ``policy.state`` and advances it on every call (writing into its
arrays, ``reuse=True``, to spare a copy of large state), so call ``reset`` when the
env resets.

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
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sync_env.spec import AgentSpec

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
SpecsLike = Sequence[AgentSpec] | Mapping[str, AgentSpec]

T = TypeVar("T")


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


def for_followers(values: tuple[float, ...], m: int) -> tuple[float, ...]:
    """A preset's per-follower values for m followers. Presets are written for the
    paper's three followers; for another m every follower gets the middle one's."""
    return values if len(values) == m else (values[len(values) // 2],) * m


def named_preset(presets: Mapping[str, T], name: str, law: str) -> T:
    """``presets[name]``, or a ValueError naming the ``law`` and the presets there are."""
    if name not in presets:
        raise ValueError(f"unknown {law} preset {name!r}; presets are {sorted(presets)}")
    return presets[name]


def preset_gain(
    preset: tuple[float, ...], override: ArrayLike | None, m: int, name: str, allow_zero: bool = False
) -> FloatArray:
    """Gain ``name`` (m,): ``override`` if given, else the preset's (:func:`for_followers`)."""
    value = for_followers(preset, m) if override is None else override
    return per_follower(value, m, name, allow_zero)


def damping_gain(
    k: FloatArray, preset: tuple[float, ...] | None, k_given: bool, override: ArrayLike | None
) -> FloatArray:
    """k_z (m,), N·m·s/rad: ``override`` if given; else the preset's k_z when it has one
    and k is the preset's too; else k / 2 (the paper's choice)."""
    if override is not None:
        return per_follower(override, len(k), "k_z")
    if preset is None or k_given:
        return per_follower(k / 2, len(k), "k_z")
    return preset_gain(preset, None, len(k), "k_z")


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


@dataclass(frozen=True)
class State:
    """A controller's state for B envs; the controller's step maps one to the next.

    Attributes:
        prev_tau: (B, m, n), the law's value at the last step, N·m (hold compensation).
        has_prev: (B,), True where the env has a previous sample (fresh envs hold).
        law: the law's own state (e.g. :class:`sync_env.agents.rbf.RBFState`); None for a static law.
    """

    prev_tau: FloatArray
    has_prev: BoolArray
    law: Any = None

    @property
    def num_envs(self) -> int:
        return int(self.has_prev.shape[0])


class Controller:
    """Base class: spec handling, explicit state, the pure step and its stateful wrapper.

    Subclasses implement :meth:`_law`, the continuous-time law evaluated at the sample
    (returning the law's next state with the torque), and, if the law has state of
    its own, :meth:`_init_law_state` and :meth:`_reset_law_state`.

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        hold_compensation: extrapolate the torque to the middle of the hold period
            (see the module docstring); False sends the law's sampled value as is.

    Attributes:
        state: the wrapper's :class:`State` (None until ``reset`` or the first call).
    """

    # True when the subclass's _law takes float32 observations as they are (and reads
    # them in float64 itself), sparing a converted copy of the batch; otherwise _law
    # always receives float64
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
        self.state: State | None = None

    # ------------------------------------------------------------------ the system

    def init_state(self, num_envs: int) -> State:
        """The state of ``num_envs`` envs at their start."""
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        B = int(num_envs)
        return State(np.zeros((B, self.m, self.n)), np.zeros(B, dtype=bool), self._init_law_state(B))

    def reset_state(self, state: State, mask: ArrayLike | None = None, *, reuse: bool = False) -> State:
        """``state`` with the envs where ``mask`` (B,) is True (every env if None) back
        at their start. ``reuse``: write into ``state``'s arrays instead of copies (the
        given state is then gone; the wrapper does this, sparing a copy of large state)."""
        full = np.ones(state.num_envs, dtype=bool)
        sel = full if mask is None else np.asarray(mask, dtype=bool)
        if sel.shape != (state.num_envs,):
            raise ValueError(f"reset mask must have shape ({state.num_envs},), got {sel.shape}")
        has_prev = state.has_prev if reuse else state.has_prev.copy()
        has_prev[sel] = False
        return State(state.prev_tau, has_prev, self._reset_law_state(state.law, sel, reuse))

    def step(self, state: State, obs: ArrayLike, *, reuse: bool = False) -> tuple[State, FloatArray]:
        """One control step: (next state, torques (B, m, n) in N·m) for observations
        (B, m, obs_dim). ``reuse``: as in :meth:`reset_state`."""
        arr = self._check_obs(obs)
        self._check_batch(state, arr)
        return self._step(state, arr, reuse)

    @staticmethod
    def _check_batch(state: State, obs: NDArray[np.floating]) -> None:
        if obs.shape[0] != state.num_envs:
            raise ValueError(
                f"the controller holds state for {state.num_envs} envs but got a batch of "
                f"{obs.shape[0]}: call reset(num_envs={obs.shape[0]}) first"
            )

    def _step(self, state: State, obs: NDArray[np.floating], reuse: bool) -> tuple[State, FloatArray]:
        law_state, tau = self._law(state.law, obs, reuse)
        if not self.hold_compensation:
            return State(state.prev_tau, state.has_prev, law_state), tau
        all_prev = bool(state.has_prev.all())
        if all_prev:  # the usual case: no temporaries beyond the result
            out = 1.5 * tau
            out -= 0.5 * state.prev_tau
        else:  # envs that have a previous sample extrapolate, fresh ones hold
            has = state.has_prev[:, None, None]
            out = np.where(has, 1.5 * tau - 0.5 * state.prev_tau, tau)
        # every env now has a sample; a state's arrays are only written under reuse, so
        # an all-True has_prev can be shared with the next state
        has_prev = state.has_prev if all_prev else np.ones(state.num_envs, dtype=bool)
        return State(tau, has_prev, law_state), out

    # ------------------------------------------------------------------ stateful wrapper

    @property
    def num_envs(self) -> int | None:
        """B of the wrapper's state (None before ``reset`` or the first call)."""
        return None if self.state is None else self.state.num_envs

    def __call__(self, obs: ArrayLike) -> FloatArray:
        """Torques (B, m, n) in N·m for observations (B, m, obs_dim)."""
        arr = self._check_obs(obs)
        if self.state is None:
            self.state = self.init_state(arr.shape[0])
        self._check_batch(self.state, arr)
        self.state, tau = self._step(self.state, arr, True)
        return tau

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
        """Reset the wrapper's state: every env (``mask`` None), or the envs where
        ``mask`` (B,) is True. ``num_envs`` (re)sizes the state to B envs, all reset."""
        if num_envs is not None:
            self.state = self.init_state(num_envs)
        elif self.state is None:
            if mask is not None:
                raise ValueError("reset(mask=...) needs the batch size: call reset(num_envs=B) first")
        else:
            self.state = self.reset_state(self.state, mask, reuse=True)

    def signals(self) -> dict[str, FloatArray]:
        """Internal signals of the wrapper's state, for the experiment runner, each
        (B, m) or (B, m, n) (:meth:`signals_of`)."""
        return self.signals_of(self.state)

    def signals_of(self, state: State | None) -> dict[str, FloatArray]:
        """Internal signals of ``state`` worth recording. Static laws: none."""
        return {}

    def lyapunov_gains(self) -> tuple[FloatArray, FloatArray] | None:
        """(k, p), each (m,), when the law is analysed with the Lyapunov function of
        docs/theory/index.md §Backstepping, V = ½ eᵀ(H⊗I)e + Σ z_iᵀ M_i z_i / (2 p_i);
        else None. V needs the global state, so it is computed by the experiment runner
        from recorded states, not here."""
        return None

    def config(self) -> dict[str, Any]:
        """The controller's effective configuration, JSON-serialisable (for results)."""
        return {"controller": type(self).__name__, "hold_compensation": self.hold_compensation}

    # ------------------------------------------------------------------ subclass hooks

    def _law(self, law_state: Any, obs: FloatArray, reuse: bool) -> tuple[Any, FloatArray]:
        """(the law's next state, its torques (B, m, n)); ``reuse`` as in :meth:`step`."""
        raise NotImplementedError

    def _init_law_state(self, num_envs: int) -> Any:
        """The law's own state for ``num_envs`` envs at their start (static laws: None)."""
        return None

    def _reset_law_state(self, law_state: Any, mask: BoolArray, reuse: bool) -> Any:
        """``law_state`` with the envs in ``mask`` at their start (static laws: None)."""
        return law_state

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
        if self.specs[0].formation_offset is not None:
            arr = formation_view(self.layout, self.specs, arr)
        return arr


def formation_view(layout: Any, specs: tuple[AgentSpec, ...], obs: NDArray[np.floating]) -> FloatArray:
    """Observations (B, m, dim) as a consensus law must see them to hold a formation.

    With offsets δ, follower i's consensus errors of the shifted positions q_j − δ_j are
    those of its observation with each neighbour slot's q_j replaced by q_j − δ_j + δ_i
    and the leader's q0 by q0 + δ_i: then Σ_j a_ij (q_i − q̃_j) + b_i (q_i − q̃0) =
    ξ_i − ((L + B) δ)_i, while its own q_i (which the model terms read) is unchanged.
    In the aggregated layout the same shift of Σ_j a_ij q_j is ((L + B) δ)_i − b_i δ_i.
    Every law built on the observation's errors (backstepping, PD, PID, computed torque,
    RBF) thereby tracks q0 + δ_i, knowing only its own links and the formation's offsets.
    Velocities are unchanged: the offsets are constant."""
    out = np.array(obs, dtype=np.float64)  # a copy: the caller's observation stays as it was
    own = np.stack([s.formation_offset for s in specs])  # (m, n) rad
    received = layout.get(out, "leader_mask")[..., 0:1]  # 1 where q0 is received
    out[..., layout.slice("leader_q")] += own * received
    if layout.aggregated:
        bias = np.stack([s.formation_bias for s in specs])
        gain = np.array([s.pinning_gain for s in specs])[:, None]
        out[..., layout.slice("nbr_q_sum")] += bias - gain * own
        return out
    slots = np.stack([s.neighbour_offsets for s in specs])  # (m, K, n)
    mask = layout.get(out, "nbr_mask")[..., None]  # (B, m, K, 1)
    shift = (own[:, None, :] - slots) * mask  # (B, m, K, n)
    out[..., layout.slice("nbr_q")] += shift.reshape(*shift.shape[:2], -1)
    return out


class NetworkPolicy(Controller):
    """A stateless network's team policy: ``self.predict(obs)`` gives its actions and
    ``self.team`` (a :class:`sync_env.team_actions.TeamActions`) turns them into torques;
    the team keeps a residual law's state, reset with this policy's envs."""

    team: Any

    def predict(self, obs: NDArray[np.floating]) -> FloatArray:
        raise NotImplementedError

    def _law(self, law_state: None, obs: FloatArray, reuse: bool) -> tuple[None, FloatArray]:
        return None, self.team(obs, self.predict(obs))

    def _init_law_state(self, num_envs: int) -> None:
        self.team.reset(num_envs)

    def _reset_law_state(self, law_state: None, mask: BoolArray, reuse: bool) -> None:
        self.team.reset(len(mask), mask)
