"""Learned followers inside a scripted team: the action map and a single-agent Gymnasium view.

:class:`TeamActions` turns the actions of the learned followers (in [−1, 1]) into the
whole team's torques. It is the one place that defines what a learned action means,
shared by :class:`SingleAgentEnv` (one learned follower) and the SB3 adapter
(:mod:`sync_env.sb3_vec_env`, any set of learned followers):

- plain:    τ_i = τ_max · a_i                      (the action scaled to the torque limit)
- residual: τ_i = τ_law,i(o) + residual_scale · a_i (a bounded correction to a scripted law)
- every follower that is not learned runs the scripted law, τ_i = τ_law,i(o).

The scripted law is any batched policy ``law(obs (B, m, dim)) -> torques (B, m, n)``
(the controllers in ``agents`` are), built from the env's ``describe_agents``. If it
keeps state (adaptive weights), it has ``reset(mask)`` and it is reset with the envs.
This module needs gymnasium only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from sync_env.observation import ObservationLayout
from sync_env.reward import REWARD_INFO_KEYS, REWARD_TERMS
from sync_env.scenario import Scenario
from sync_env.vector_env import SyncVectorEnv

FloatArray = NDArray[np.floating]
BoolArray = NDArray[np.bool_]


@runtime_checkable
class TeamPolicy(Protocol):
    """A batched policy for the whole team: observations (B, m, dim) -> torques (B, m, n), N·m.

    A stateful one also has ``reset(mask=None, num_envs=None)`` (see ``agents.base``)."""

    def __call__(self, obs: FloatArray) -> FloatArray: ...


def reset_policy(policy: Any, mask: BoolArray | None, num_envs: int) -> None:
    """Reset a policy's state, if it has any: every env, sized to ``num_envs`` (``mask``
    None), or the envs where ``mask`` (B,) is True (the ``agents`` controllers' protocol
    ``reset(mask=None, num_envs=None)``)."""
    reset = getattr(policy, "reset", None)
    if callable(reset):
        if mask is None:
            reset(num_envs=num_envs)
        else:
            reset(mask=mask)


def learned_action_space(n_dof: int) -> spaces.Box:
    """The normalised action box every learned policy acts in: [−1, 1]^n, float32."""
    return spaces.Box(-1.0, 1.0, shape=(n_dof,), dtype=np.float32)


class TeamActions:
    """How the learned followers' normalised actions become the team's torques.

    Args:
        num_followers: m.
        n_dof: n, joints per follower.
        torque_limit: τ_max, N·m; the plain mode scales [−1, 1] to [−τ_max, τ_max].
        learned: 0-based indices of the learned followers (sorted, distinct).
        scripted: the team's scripted law; it drives every follower not learned and is
            the base of the residual. Required unless every follower is learned in the
            plain mode.
        residual_scale: N·m. ``None``: plain mode. A number s > 0: residual mode,
            τ_i = τ_law,i + s · a_i with a_i ∈ [−1, 1], so the correction is bounded
            by s per joint (the env still clips the sum to τ_max).
    """

    def __init__(
        self,
        num_followers: int,
        n_dof: int,
        torque_limit: float | None,
        learned: Sequence[int],
        scripted: TeamPolicy | None = None,
        residual_scale: float | None = None,
    ) -> None:
        learned = tuple(int(i) for i in learned)
        if not learned:
            raise ValueError("at least one follower must be learned")
        if len(set(learned)) != len(learned) or any(not 0 <= i < num_followers for i in learned):
            raise ValueError(
                f"learned followers must be distinct indices in [0, {num_followers}), got {learned}"
            )
        if residual_scale is not None and not (
            isinstance(residual_scale, (int, float)) and np.isfinite(residual_scale) and residual_scale > 0
        ):
            raise ValueError(
                f"residual_scale must be a positive number of N·m or None, got {residual_scale!r}"
            )
        if scripted is not None and not callable(scripted):
            raise TypeError(
                f"scripted must be a batched policy obs -> torques, got {type(scripted).__name__}"
            )
        all_learned = len(learned) == num_followers
        if scripted is None and (residual_scale is not None or not all_learned):
            need = "a residual policy" if residual_scale is not None else "followers that are not learned"
            raise ValueError(
                f"{need} need a scripted law: pass scripted=<policy obs (B, m, dim) -> (B, m, n)>"
            )
        if residual_scale is None and torque_limit is None:
            raise ValueError(
                "a plain learned policy needs a finite torque_limit to scale its [-1, 1] actions to; "
                "set the scenario's torque_limit or use residual_scale"
            )
        self.num_followers, self.n_dof = num_followers, n_dof
        self.torque_limit = torque_limit
        self.learned = learned
        self.scripted = scripted
        self.residual_scale = None if residual_scale is None else float(residual_scale)

    @property
    def mode(self) -> str:
        return "plain" if self.residual_scale is None else "residual"

    def reset(self, num_envs: int, mask: BoolArray | None = None) -> None:
        """Reset the scripted law's state: all ``num_envs`` envs, or those in ``mask`` (B,)."""
        if self.scripted is not None:
            reset_policy(self.scripted, mask, num_envs)

    def __call__(self, obs: FloatArray, action: FloatArray) -> FloatArray:
        """Torques (B, m, n), N·m, from observations (B, m, dim) and the learned
        followers' actions (B, k, n) in [−1, 1] (clipped to it)."""
        B = obs.shape[0]
        k = len(self.learned)
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (B, k, self.n_dof):
            raise ValueError(
                f"learned actions must have shape {(B, k, self.n_dof)} (envs, learned followers, "
                f"joints), got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError("learned actions must be finite numbers in [-1, 1]")
        action = np.clip(action, -1.0, 1.0)
        if self.scripted is None:
            tau = np.empty((B, self.num_followers, self.n_dof))
        else:
            tau = np.array(self.scripted(obs), dtype=np.float64)
            if tau.shape != (B, self.num_followers, self.n_dof):
                raise ValueError(
                    f"the scripted law returned shape {tau.shape}; expected "
                    f"{(B, self.num_followers, self.n_dof)} (envs, followers, joints)"
                )
        idx = list(self.learned)
        if self.residual_scale is None:
            assert self.torque_limit is not None  # checked in __init__
            tau[:, idx] = self.torque_limit * action
        else:
            tau[:, idx] += self.residual_scale * action
        return tau


class SingleAgentEnv(gym.Env):
    """One follower learned, every other follower running a scripted law (Gymnasium API).

    A thin front over :class:`sync_env.vector_env.SyncVectorEnv` with one network. The
    observation is the learned follower's own observation (the same layout as in the
    multi-agent env); the action is in [−1, 1]^n and :class:`TeamActions` maps it to a
    torque (plain: scaled to the torque limit; residual: added to the law's torque).
    The reward is the learned follower's reward. Episodes end as in the multi-agent env.

    Args:
        scenario: a preset name or a ``Scenario``.
        follower: 0-based index of the learned follower.
        scripted: batched team law ``(1, m, dim) -> (1, m, n)``; drives the others and is
            the residual's base. Required unless m = 1 in the plain mode.
        residual_scale: N·m, or ``None`` for a plain policy (see :class:`TeamActions`).
        obs_dtype: "float32" (default) or "float64".
        render_mode: only ``None`` (use the ParallelEnv to render).
        **overrides: any ``Scenario`` field.

    Reset options: ``{"q": (m, n) rad, "qd": (m, n) rad/s}`` set the initial state.
    Info: ``t`` (s), ``torque`` (applied, N·m, this follower), ``torque_clipped``,
    the four ``reward_*`` terms (flat floats), ``diverged``.
    """

    metadata = {"render_modes": [], "render_fps": 30}  # noqa: RUF012 (Gymnasium convention)

    def __init__(
        self,
        scenario: str | Scenario = "rl",
        follower: int = 0,
        scripted: TeamPolicy | None = None,
        residual_scale: float | None = None,
        obs_dtype: str | type = "float32",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError("SingleAgentEnv does not render; use sync_env.parallel_env(render_mode=...)")
        self.render_mode = render_mode
        self.vec = SyncVectorEnv(scenario, num_envs=1, obs_dtype=obs_dtype, autoreset=False, **overrides)
        self.scenario = self.vec.scenario
        m = self.vec.num_agents
        if not isinstance(follower, (int, np.integer)) or not 0 <= follower < m:
            raise ValueError(f"follower must be an index in [0, {m}), got {follower!r}")
        self.follower = int(follower)
        self.agent = self.vec.possible_agents[self.follower]
        self.team = TeamActions(
            m, self.vec.core.n, self.vec.core.torque_limit, (self.follower,), scripted, residual_scale
        )
        self.observation_space = self.vec.single_observation_space
        self.action_space = learned_action_space(self.vec.core.n)
        self._obs: FloatArray | None = None

    @property
    def layout(self) -> ObservationLayout:
        """The agents' observation layout (named fields of the flat vector)."""
        return self.vec.layout

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, _ = self.vec.reset(seed=seed, options=options)
        self.team.reset(1)
        self._obs = obs
        return obs[0, self.follower].copy(), {"t": 0.0}

    def step(self, action: FloatArray) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(1, 1, -1)
        tau = self.team(self._obs, a)
        obs, reward, terminated, truncated, infos = self.vec.step(tau)
        i = self.follower
        self._obs = obs
        info = {
            "t": float(infos["t"][0]),
            "torque": infos["torque"][0, i].copy(),
            "torque_clipped": bool(infos["torque_clipped"][0, i]),
            **{
                key: float(infos["reward_terms"][k][0, i])
                for k, key in zip(REWARD_TERMS, REWARD_INFO_KEYS, strict=True)
            },
            "diverged": bool(infos["diverged"][0]),
        }
        done = bool(terminated[0, i] or truncated[0, i])
        if done:
            self._obs = None  # Gymnasium semantics: the caller resets
        return obs[0, i].copy(), float(reward[0, i]), bool(terminated[0, i]), bool(truncated[0, i]), info

    def close(self) -> None:
        self.vec.close()
