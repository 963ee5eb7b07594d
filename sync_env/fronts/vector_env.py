"""Batched multi-agent vector env: ``num_envs`` networks stepping together.

A thin front over :class:`sync_env.core.SyncCore`. Everything is an array with a
leading env axis: observations (B, m, dim), rewards (B, m), terminations and
truncations (B, m), infos a dict of arrays. Done envs are reset in the same call
(autoreset through a mask); their last observation is kept in
``infos["final_obs"]`` where ``infos["done"]`` is True.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from sync_env.arrays import ObsArray
from sync_env.core import SyncCore
from sync_env.fronts.spaces import action_space, observation_space, state_space
from sync_env.observation import ObservationLayout
from sync_env.scenario import Scenario, make_scenario
from sync_env.spec import AgentSpecs, agent_names, describe_agents
from sync_env.validation import obs_dtype_value, options_value


class SyncVectorEnv:
    """``num_envs`` copies of one scenario, batched.

    Args:
        scenario: a preset name or a ``Scenario``.
        num_envs: B, the number of networks.
        obs_dtype: "float32" (default) or "float64".
        autoreset: reset done envs inside ``step`` (default True).
        backend: "auto" (numba kernels when available), "numba" or "numpy"; see
            :class:`sync_env.core.SyncCore`. Both give the same numbers.
        **overrides: any ``Scenario`` field.

    ``reset(seed=s)`` seeds one generator for the whole batch: the batch is
    reproducible, and where the scenario's initial state is random (``"rl"``) its envs
    differ, each drawing its own start (and again at each autoreset). With B = 1 it is
    exactly the ParallelEnv reset with the same seed.
    """

    def __init__(
        self,
        scenario: str | Scenario = "paper",
        num_envs: int = 1,
        obs_dtype: str | type = "float32",
        autoreset: bool = True,
        backend: str = "auto",
        **overrides: Any,
    ) -> None:
        self.scenario = make_scenario(scenario, **overrides)
        self.core = SyncCore(
            self.scenario, num_envs=num_envs, obs_dtype=obs_dtype_value(obs_dtype), backend=backend
        )
        self.num_envs = self.core.num_envs
        self.autoreset = autoreset
        self.possible_agents = agent_names(self.scenario.num_followers)
        self.num_agents = len(self.possible_agents)
        self.agent_specs: AgentSpecs = describe_agents(self.scenario, self.core.tables)
        self.single_observation_space: spaces.Box = observation_space(self.core)
        self.single_action_space: spaces.Box = action_space(self.core)
        self.state_space: spaces.Box = state_space(self.core)
        self._ended = np.zeros(self.num_envs, dtype=bool)  # without autoreset: episode over
        self._reset_once = False  # Gymnasium's contract: reset() before the first step()

    @property
    def layout(self) -> ObservationLayout:
        """The agents' observation layout (named fields of the flat vector)."""
        return self.core.layout

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsArray, dict[str, Any]]:
        """Reset every env. ``options`` may hold "mask" (B,) bool to reset only some, and
        "q" (rad) / "qd" (rad/s), shape (m, n), to start the reset envs from that state;
        any other key is ignored and listed in ``info["ignored_options"]``."""
        options = options_value(options)
        obs, ignored = self.core.reset_from_options(seed, options)
        self._reset_once = True
        mask = (options or {}).get("mask")
        self._ended[slice(None) if mask is None else np.asarray(mask)] = False
        infos: dict[str, Any] = {"t": self.core.t.copy()}
        if ignored:  # flagged, as the ParallelEnv must (PettingZoo's API test passes options)
            infos["ignored_options"] = ignored
        return obs, infos

    def step(
        self, actions: ObsArray
    ) -> tuple[ObsArray, ObsArray, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Step with torques (B, m, n) in N·m. Without autoreset, an env whose episode
        has ended must be reset (``options={"mask": ...}``) before the next step."""
        if not self._reset_once:
            raise RuntimeError("call reset() before step(): the envs have no episode yet")
        if not self.autoreset and self._ended.any():
            raise RuntimeError(
                f"envs {np.flatnonzero(self._ended).tolist()} have ended their episodes and autoreset is "
                "off: reset them with reset(options={'mask': ended}) before stepping again"
            )
        res = self.core.step(actions)
        done = res.terminated | res.truncated
        if not self.autoreset:
            self._ended |= done
        m = self.num_agents
        infos: dict[str, Any] = {
            "t": self.core.t.copy(),
            "torque": res.torque,
            "torque_clipped": res.clipped,
            "reward_terms": res.reward_terms,
            "diverged": res.terminated.copy(),
            "obs_clipped": res.obs_clipped,
            "done": done,
        }
        if res.outside_limits is not None:  # (B, m): the scenario has position_limits
            infos["outside_position_limits"] = res.outside_limits
        obs = res.obs
        if self.autoreset and done.any():
            obs, infos["final_state"] = self.core.restart_done(res)
            infos["final_obs"] = res.obs
        terminated = np.repeat(res.terminated[:, None], m, axis=1)
        truncated = np.repeat(res.truncated[:, None], m, axis=1)
        return obs, res.reward, terminated, truncated, infos

    def state(self) -> NDArray[np.float64]:
        """Global state of every env, (B, state_dim)."""
        return self.core.state()

    def close(self) -> None:
        pass
