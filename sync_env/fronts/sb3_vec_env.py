"""Stable-Baselines3 ``VecEnv`` adapter over the batched core, with parameter sharing.

Every (network, learned follower) pair is one SB3 sub-env, so SB3 sees
``num_envs × k`` sub-envs (k learned followers, all m by default) that share one policy.
Sub-env ``b · k + j`` is follower ``learned[j]`` of network ``b``. The adapter is a thin
front over :class:`sync_env.core.SyncCore` (the core steps, resets and autoresets);
the learned actions are mapped to torques by
:class:`sync_env.team_actions.TeamActions` (plain, or residual on a scripted law), and
the followers that are not learned run the scripted law.

This module imports stable_baselines3; ``import sync_env`` does not import it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from sync_env.arrays import ObsArray
from sync_env.core import SyncCore
from sync_env.fronts.spaces import observation_space, state_space
from sync_env.observation import ObservationLayout
from sync_env.render import LazyRenderer
from sync_env.scenario import Scenario, make_scenario
from sync_env.spec import agent_names
from sync_env.team_actions import TeamActions, TeamPolicy, learned_action_space
from sync_env.validation import count, indices, obs_dtype_value, options_value, real_array, seed_value


@dataclass(frozen=True)
class FollowerSlot:
    """What one SB3 sub-env is: follower ``follower_index`` (agent ``agent``) of network ``env_index``."""

    env_index: int
    follower_index: int
    agent: str


class SyncSB3VecEnv(VecEnv):
    """The networked-manipulator env as an SB3 ``VecEnv`` of num_envs × k sub-envs.

    Args:
        scenario: a preset name or a ``Scenario``.
        num_envs: B, the number of networks simulated together.
        learned: 0-based indices of the followers the SB3 policy drives (all by default).
        scripted: batched team law ``(B, m, dim) -> (B, m, n)`` built for ``num_envs``
            networks; it drives the other followers and is the residual's base.
        residual_scale: N·m; ``None`` for a plain policy (τ = τ_max · a), a number s for
            a residual one (τ = τ_law + s · a). See :class:`TeamActions`.
        obs_dtype: "float32" (default) or "float64".
        critic_state: append the network's global state (``state()``) to every
            sub-env's observation, for a centralised critic (MAPPO; the actor must
            read only the first ``layout.dim`` entries, as
            :class:`sync_env.agents.central_critic.CentralCriticPolicy` does).
        render_mode: None or "rgb_array": ``get_images()`` gives each sub-env its
            network's frame (H, W, 3), ``render()`` SB3's tiling of them, as
            ``VecVideoRecorder`` records (matplotlib, the ``plot`` extra).
        **overrides: any ``Scenario`` field.

    The action space is [−1, 1]^n for every sub-env; the observation space is the
    agent's observation box of the multi-agent env (followed by the state box with
    ``critic_state``).

    Seeding: the B networks share one generator (that is what makes the batch
    reproducible), so ``seed(s)`` / ``reset`` seed it with the seed of the lowest
    sub-env that has one (sub-env 0 after ``seed(s)``, so ``PPO(seed=s)`` reproduces).
    Options given through ``set_options`` ("q" (m, n) rad, "qd" (m, n) rad/s) apply at
    the next ``reset`` to the networks of the sub-envs they are given to; the sub-envs
    of one network share its state, so they must be given the same options.

    Autoreset: when a network's episode ends, each of its sub-envs' info holds
    ``terminal_observation`` and ``TimeLimit.truncated`` (True for a horizon
    truncation, so SB3 bootstraps from the terminal observation's value); the returned
    observation is the first of the new episode. Infos also carry ``diverged`` and ``t``
    (s, the time at the end of the step).
    """

    def __init__(
        self,
        scenario: str | Scenario = "rl",
        num_envs: int = 8,
        learned: Sequence[int] | None = None,
        scripted: TeamPolicy | None = None,
        residual_scale: float | None = None,
        obs_dtype: str | type = "float32",
        critic_state: bool = False,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"SyncSB3VecEnv renders None or 'rgb_array' frames (for SB3's VecVideoRecorder), "
                f"got render_mode={render_mode!r}"
            )
        num_envs = count(num_envs, "num_envs")
        self.scenario = make_scenario(scenario, **overrides)
        self.core = SyncCore(self.scenario, num_envs=num_envs, obs_dtype=obs_dtype_value(obs_dtype))
        m, n = self.core.m, self.core.n
        learned = tuple(range(m)) if learned is None else indices(learned, "learned", m)
        self.team = TeamActions(m, n, self.core.torque_limit, learned, scripted, residual_scale)
        self.learned = self.team.learned
        self.num_networks = B = self.core.num_envs
        k = len(self.learned)
        names = agent_names(m)
        self.slots = tuple(FollowerSlot(b, i, names[i]) for b in range(B) for i in self.learned)
        self.render_mode = render_mode
        self._renderer = LazyRenderer(self.core, render_mode)
        self._obs: ObsArray = np.zeros((B, m, self.core.layout.dim), dtype=self.core.obs_dtype)
        self._actions: ObsArray | None = None
        self.critic_state = bool(critic_state)
        space = observation_space(self.core)
        if self.critic_state:
            state = state_space(self.core)
            space = gym.spaces.Box(
                np.concatenate([space.low, state.low]),
                np.concatenate([space.high, state.high]),
                dtype=space.dtype,
            )
        super().__init__(B * k, space, learned_action_space(n))

    @property
    def layout(self) -> ObservationLayout:
        """The agents' observation layout (named fields of the flat vector)."""
        return self.core.layout

    def state(self) -> NDArray[np.float64]:
        """Global state of every network, (B, state_dim) (see :meth:`SyncCore.state`)."""
        return self.core.state()

    # ------------------------------------------------------------------ reset / step

    def reset(self) -> VecEnvObs:
        seed = next((s for s in self._seeds if s is not None), None)
        self._options = [
            options_value(o, f"the options of sub-env {i}") or {} for i, o in enumerate(self._options)
        ]
        per_network = self._network_options()
        obs, _ = self.core.reset_from_options(seed)
        for options, mask in per_network:
            obs, _ = self.core.reset_from_options(options={**options, "mask": mask})
        self.team.reset(self.num_networks)
        self._obs = obs
        self.reset_infos = [{"t": 0.0} for _ in range(self.num_envs)]
        for i, options in enumerate(self._options):  # flagged, as the ParallelEnv and vector env do
            ignored = sorted(set(options or {}) - {"q", "qd"})
            if ignored:
                self.reset_infos[i]["ignored_options"] = ignored
        self._reset_seeds()
        self._reset_options()
        return self._learned_obs(obs)

    def _network_options(self) -> list[tuple[dict[str, Any], NDArray[np.bool_]]]:
        """Group the pending options by network; the sub-envs of a network must agree."""
        k = len(self.learned)
        by_network: list[dict[str, Any]] = []
        for b in range(self.num_networks):
            opts = self._options[b * k : (b + 1) * k]
            first = opts[0]
            if not all(_same_options(first, other) for other in opts[1:]):
                raise ValueError(
                    f"sub-envs {b * k}..{(b + 1) * k - 1} are the followers of network {b} and share its "
                    "state: give them the same reset options"
                )
            by_network.append({key: value for key, value in first.items() if key in ("q", "qd")})
        groups: list[tuple[dict[str, Any], NDArray[np.bool_]]] = []
        for b, options in enumerate(by_network):
            if not options:
                continue
            for existing, mask in groups:
                if _same_options(existing, options):
                    mask[b] = True
                    break
            else:
                mask = np.zeros(self.num_networks, dtype=bool)
                mask[b] = True
                groups.append((options, mask))
        return groups

    def set_options(self, options: list[dict[str, Any]] | dict[str, Any] | None = None) -> None:
        """SB3's set_options, checked: None, one dict for every sub-env, or a list of one
        dict per sub-env (TypeError or ValueError naming what was given otherwise)."""
        if isinstance(options, (list, tuple)):
            if len(options) != self.num_envs:
                raise ValueError(
                    f"options must be None, a dict or a list of one dict per sub-env ({self.num_envs}), "
                    f"got a list of {len(options)}"
                )
            options = [options_value(o, f"the options of sub-env {i}") or {} for i, o in enumerate(options)]
        else:
            options = options_value(options)
        super().set_options(options)

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed sub-env i with ``seed + i`` at the next reset (SB3's rule); the seed is
        checked first (an int >= 0, not a bool)."""
        return list(super().seed(seed_value(seed)))

    def step_async(self, actions: np.ndarray) -> None:
        # exactly (sub-envs, joints): a transposed or flattened batch would reshape silently
        self._actions = real_array(
            actions, (self.num_envs, self.core.n), "SB3 actions", "sub-envs, joints", "[-1, 1] units"
        )

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        B, k = self.num_networks, len(self.learned)
        actions = self._actions.reshape(B, k, -1)
        self._actions = None
        tau = self.team(self._obs, actions)
        res = self.core.step(tau)
        t_end = self.core.t.copy()  # time at the end of this step (before any autoreset), s
        obs, final_state = self.core.restart_done(res)
        done = res.terminated | res.truncated
        if done.any():
            self.team.reset(self.num_networks, done)  # the scripted law starts afresh with the new episodes
        self._obs = obs
        idx = list(self.learned)
        rewards = res.reward[:, idx].reshape(-1).astype(np.float32)
        dones = np.repeat(done, k)
        diverged = res.terminated
        truncated_b = res.truncated & ~res.terminated
        out_infos: list[dict[str, Any]] = []
        for b in range(B):
            for j, i in enumerate(idx):
                info: dict[str, Any] = {
                    "TimeLimit.truncated": bool(truncated_b[b]),
                    "diverged": bool(diverged[b]),
                    "t": float(t_end[b]),
                }
                if done[b]:
                    final = res.obs[b, i]
                    if self.critic_state:
                        final = np.concatenate([final, final_state[b]])
                    info["terminal_observation"] = final.copy()
                    self.reset_infos[b * k + j] = {"t": 0.0}
                out_infos.append(info)
        return self._learned_obs(obs), rewards, dones, out_infos

    def _learned_obs(self, obs: ObsArray) -> ObsArray:
        """(B, m, dim) -> (B · k, dim), in sub-env order; with ``critic_state`` each row is
        followed by its network's state (B, state_dim)."""
        learned = obs[:, list(self.learned)]
        if self.critic_state:
            state = self.core.state()
            k = len(self.learned)
            shared = np.broadcast_to(state[:, None, :], (self.num_networks, k, state.shape[-1]))
            learned = np.concatenate([learned, shared], axis=-1)
        return learned.reshape(self.num_envs, -1).copy()

    def get_images(self) -> list[NDArray[np.uint8] | None]:
        """One RGB frame per sub-env: its network's (the sub-envs of a network share it);
        None for each without a render mode."""
        frames = [self._renderer.draw(b) for b in range(self.num_networks)]
        return [frames[slot.env_index] for slot in self.slots]

    def close(self) -> None:
        self._renderer.close()

    # ------------------------------------------------------------------ attributes

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        out = list(self._get_indices(indices))
        bad = [i for i in out if not 0 <= int(i) < self.num_envs]
        if bad:
            raise IndexError(f"sub-env indices {bad} out of range [0, {self.num_envs})")
        return [int(i) for i in out]

    def _require_all(self, indices: VecEnvIndices, what: str) -> list[int]:
        idx = self._indices(indices)
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(
                f"{what} acts on the one batched vector env that all {self.num_envs} sub-envs share; "
                "call it for all of them (indices=None)"
            )
        return idx

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """A sub-env's own attribute (``env_index``, ``follower_index``, ``agent``,
        ``render_mode``), else the shared vector env's (``scenario``, ``layout``, ...)."""
        out = []
        for i in self._indices(indices):
            slot = self.slots[i]
            if hasattr(slot, attr_name):
                out.append(getattr(slot, attr_name))
            elif attr_name == "render_mode":
                out.append(self.render_mode)
            else:
                out.append(getattr(self, attr_name))  # AttributeError if absent, as SB3 expects
        return out

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the shared vector env (every sub-env must be addressed)."""
        self._require_all(indices, "set_attr")
        if attr_name in FollowerSlot.__dataclass_fields__:
            raise AttributeError(f"{attr_name!r} is fixed by the sub-env's position and cannot be set")
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the shared vector env once (every sub-env must be addressed);
        each sub-env gets the result."""
        idx = self._require_all(indices, "env_method")
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """The sub-envs are views of a batched core, not Gymnasium envs: never wrapped."""
        return [False for _ in self._indices(indices)]


def _same_options(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return a.keys() == b.keys() and all(_same_value(a[key], b[key]) for key in a)


def _same_value(x: Any, y: Any) -> bool:
    """Equal values, NaN equal to NaN: the same NaN ``q`` given to every sub-env of a
    network agrees (and is then refused as not finite, naming ``q``)."""
    if x is y:
        return True
    x, y = np.asarray(x), np.asarray(y)
    try:
        return bool(np.array_equal(x, y, equal_nan=True))
    except TypeError:  # strings or objects: no NaN to compare (the core refuses them by name)
        return bool(np.array_equal(x, y))
