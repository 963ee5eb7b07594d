"""A single-agent Gymnasium view: one follower learned, the others running a scripted law.

The action map is :class:`sync_env.team_actions.TeamActions`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sync_env.arrays import ObsArray
from sync_env.core import SyncCore
from sync_env.fronts.spaces import observation_space
from sync_env.observation import ObservationLayout
from sync_env.render import RENDER_MODES, LazyRenderer
from sync_env.reward import REWARD_INFO_KEYS, REWARD_TERMS
from sync_env.scenario import Scenario, make_scenario
from sync_env.spec import agent_names
from sync_env.team_actions import TeamActions, TeamPolicy, learned_action_space
from sync_env.validation import index, obs_dtype_value, options_value, real_array, seed_value


class SingleAgentEnv(gym.Env):
    """One follower learned, every other follower running a scripted law (Gymnasium API).

    A thin front over :class:`sync_env.core.SyncCore` with one network. The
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
        render_mode: None, "rgb_array" (frames for Gymnasium's ``RecordVideo``) or "human".
        **overrides: any ``Scenario`` field.

    To get the scripted law by name, make it through Gymnasium's registry:
    ``gym.make("sync-env/SingleAgent-v1", law="backstepping")`` (or
    ``sync_env.agents.single_agent_env(...)``, which that id points to).

    Reset options: ``{"q": (m, n) rad, "qd": (m, n) rad/s}`` set the initial state.
    Info: ``t`` (s), ``torque`` (applied, N·m, this follower), ``torque_clipped``,
    the four ``reward_*`` terms (flat floats), ``diverged``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 30}  # noqa: RUF012 (Gymnasium convention)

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
        if isinstance(scripted, str):
            raise TypeError(
                f"scripted must be a batched policy, not the name {scripted!r}: build the env with "
                f"gym.make('sync-env/SingleAgent-v1', law={scripted!r}) or "
                f"sync_env.agents.single_agent_env(law=...)"
            )
        self.render_mode = render_mode
        self.scenario = make_scenario(scenario, **overrides)
        self.core = SyncCore(self.scenario, num_envs=1, obs_dtype=obs_dtype_value(obs_dtype))
        self._renderer = LazyRenderer(self.core, render_mode)
        m = self.core.m
        self.follower = index(follower, "follower", m)
        self.agent = agent_names(m)[self.follower]
        self.team = TeamActions(
            m, self.core.n, self.core.torque_limit, (self.follower,), scripted, residual_scale
        )
        self.observation_space = observation_space(self.core)
        self.action_space = learned_action_space(self.core.n)
        self._obs: ObsArray | None = None

    @property
    def layout(self) -> ObservationLayout:
        """The agents' observation layout (named fields of the flat vector)."""
        return self.core.layout

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsArray, dict[str, Any]]:
        seed = seed_value(seed)  # a numpy int too (Gymnasium takes Python ints only), never a bool
        super().reset(seed=seed)
        options = options_value(options)
        obs, ignored = self.core.reset_from_options(seed, options, masked=False)
        self.team.reset(1)
        self._obs = obs
        info: dict[str, Any] = {"t": 0.0}
        if ignored:  # flagged the same way by every front
            info["ignored_options"] = ignored
        return obs[0, self.follower].copy(), info

    def step(self, action: ObsArray) -> tuple[ObsArray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step() (and again after an episode ends)")
        n = self.core.n
        a = real_array(action, (n,), "action", "joints", "[-1, 1] units").reshape(1, 1, n)
        res = self.core.step(self.team(self._obs, a))
        i = self.follower
        info = {
            "t": float(self.core.t[0]),
            "torque": res.torque[0, i].copy(),
            "torque_clipped": bool(res.clipped[0, i]),
            **{
                key: float(res.reward_terms[k][0, i])
                for k, key in zip(REWARD_TERMS, REWARD_INFO_KEYS, strict=True)
            },
            "diverged": bool(res.terminated[0]),
        }
        if res.outside_limits is not None:  # the scenario has position_limits
            info["outside_position_limits"] = bool(res.outside_limits[0, i])
        terminated, truncated = bool(res.terminated[0]), bool(res.truncated[0])
        self._obs = None if terminated or truncated else res.obs  # Gymnasium semantics: the caller resets
        if self.render_mode == "human":
            self.render()
        return res.obs[0, i].copy(), float(res.reward[0, i]), terminated, truncated, info

    def render(self) -> Any:
        """An RGB frame (H, W, 3) of the arms in "rgb_array" mode (leader pose dashed)."""
        return self._renderer.draw()

    def close(self) -> None:
        self._renderer.close()
