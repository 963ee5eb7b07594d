"""Plain helpers shared by the tests (fixtures live in conftest.py).

``rollout`` is the one stepping loop: every test that drives an env, a vector env or
a core for a number of steps goes through it, whatever it checks on the way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from sync_env import Scenario, SyncCore, SyncParallelEnv
from sync_env.graph import Graph
from sync_env.topology import TopologySchedule

Action = None | np.ndarray | dict | Callable[[Any], Any]


def random_actions(env: SyncParallelEnv, rng: np.random.Generator, fraction: float = 1.0) -> dict:
    """Uniform torques in ``fraction`` of each agent's action box, as the space's dtype."""
    out = {}
    for agent in env.possible_agents:
        space = env.action_space(agent)
        out[agent] = (fraction * rng.uniform(space.low, space.high)).astype(space.dtype)
    return out


def _torques(env: Any, tau: Any) -> Any:
    """``tau`` as ``env.step`` takes it: a ParallelEnv gets a dict (from an (m, n)
    array, row i for agent i); a vector env or a core gets the array itself."""
    if isinstance(env, SyncParallelEnv) and not isinstance(tau, dict):
        tau = np.asarray(tau, dtype=env.action_space(env.possible_agents[0]).dtype)
        return {a: tau[i] for i, a in enumerate(env.possible_agents)}
    return tau


def _zeros(env: Any) -> Any:
    if isinstance(env, SyncParallelEnv):
        spaces = {a: env.action_space(a) for a in env.possible_agents}
        return {a: np.zeros(space.shape, space.dtype) for a, space in spaces.items()}
    return np.zeros((env.num_envs, env.scenario.num_followers, env.scenario.n_dof))


def rollout(env: Any, steps: int, action: Action = None, obs: Any = None) -> Iterator[Any]:
    """Step ``env`` up to ``steps`` times, yielding what each ``env.step`` returns.

    ``env`` is a :class:`SyncParallelEnv`, a ``SyncVectorEnv`` or a ``SyncCore``, already
    reset. ``action`` is ``None`` (zero torques), a torque array (or a ParallelEnv's
    action dict) held every step, or a callable ``policy(obs) -> torques`` called on
    the latest observation (``obs`` to start from, then each step's). A ParallelEnv's
    rollout ends early once its episode is over (no agents left).
    """
    held = _zeros(env) if action is None else None if callable(action) else _torques(env, action)
    for _ in range(steps):
        result = env.step(held if held is not None else _torques(env, action(obs)))  # type: ignore[operator]
        yield result
        obs = result.obs if hasattr(result, "obs") else result[0]
        if isinstance(env, SyncParallelEnv) and not env.agents:
            return


def run_steps(env: Any, steps: int, action: Action = None, obs: Any = None) -> Any:
    """:func:`rollout` for its end only: the last step's return value."""
    last = None
    for result in rollout(env, steps, action, obs):
        last = result
    return last


@dataclass
class Episode:
    """One episode of a team policy on B envs: sample times t (K+1,) s, joint angles
    q (K+1, B, m, n) rad (NaN once an env diverged), leader q0 (K+1, n) rad, each
    follower's return (B, m) and whether each env diverged (B,)."""

    t: np.ndarray
    q: np.ndarray
    q0: np.ndarray
    returns: np.ndarray
    diverged: np.ndarray

    def rms_tracking(self, start: float, end: float) -> np.ndarray:
        """RMS of q_i − q0 over the samples in [start, end] s and the joints, (B, m), rad."""
        inside = (self.t >= start - 1e-12) & (self.t <= end + 1e-12)
        d = (self.q - self.q0[:, None, None, :])[inside]
        return np.sqrt(np.mean(d * d, axis=(0, -1)))


def run_episode(
    policy: Callable[[np.ndarray], Any], scenario: Scenario, num_envs: int = 1, seed: int = 0
) -> Episode:
    """:func:`rollout` of a team policy (float64 obs (B, m, dim) -> torques (B, m, n))
    over one episode on a core, as the experiment runner does it: a diverged env gets
    zero torque afterwards and earns no more reward."""
    core = SyncCore(scenario, num_envs=num_envs, obs_dtype=np.float64)
    obs = core.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(num_envs=num_envs)
    alive = np.ones(num_envs, dtype=bool)
    returns = np.zeros((num_envs, scenario.num_followers))
    qs = [core.q.copy()]

    def act(o: np.ndarray) -> np.ndarray:
        return np.where(alive[:, None, None], np.asarray(policy(o), dtype=np.float64), 0.0)

    for res in rollout(core, scenario.max_steps, act, obs):
        returns[alive] += res.reward[alive]
        alive &= ~res.terminated
        q = core.q.copy()
        q[~alive] = np.nan
        qs.append(q)
    t = np.arange(scenario.max_steps + 1) * scenario.dt
    return Episode(t, np.array(qs), scenario.leader.evaluate(t)[0], returns, ~alive)


# a benchmark suite of 8 runs that takes seconds (2 laws × ideal, delay 0 and 3 × 2 seeds)
TINY_SUITE = """
[suite]
name = "tiny"
seeds = [0, 1]
horizon = 0.05
times = [0.02]
window = [0.02, 0.05]
sync_after = 0.02
sync_tol = 0.5

[suite.overrides]
initial = { q = [0.0, 0.0], q_spread = 0.1 }

[controllers.bs]
class = "backstepping"

[controllers.pd]
class = "pd"
kp = 300.0

[[conditions]]
name = "ideal"

[[sweeps]]
name = "delay"
label = "delay (ms)"
paths = ["delay.steps"]
values = [0, 3]
"""


def switching_three_followers() -> TopologySchedule:
    """A 3-follower topology that switches twice within 0.1 s (a different pinned set each)."""
    g1 = Graph.from_edges(3, [(0, 1), (0, 2)], [0.3, 0.9], [0.5, 0.0, 0.4])
    g2 = Graph.from_edges(3, [(1, 2)], [1.2], [0.5, 0.4, 0.0])
    return TopologySchedule(((0.03, g1), (0.07, g2)))
