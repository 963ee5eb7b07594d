"""PettingZoo ParallelEnv front end: glue over :class:`sync_env.core.SyncCore` with B = 1."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from sync_env.core import StepResult, SyncCore
from sync_env.fronts.spaces import action_space, observation_space, state_space
from sync_env.observation import ObservationLayout
from sync_env.render import RENDER_MODES, LazyRenderer
from sync_env.reward import REWARD_INFO_KEYS
from sync_env.scenario import Scenario, make_scenario
from sync_env.spec import AgentSpec, agent_names, describe_agents
from sync_env.validation import obs_dtype_value, options_value, real_array

ENV_NAME = "sync_env_v0"
# every agent's info keys, in order, at reset and at every step, under the built-in task; a task
# with other reward terms has reward_<name> for each of its terms (SyncParallelEnv._agent_infos)
INFO_KEYS = ("t", "torque", "torque_clipped", *REWARD_INFO_KEYS, "diverged", "obs_clipped")
POSITION_LIMIT_KEY = "outside_position_limits"
"""The info key added after INFO_KEYS when the scenario has position_limits: some joint
of the follower is outside them after the step (False at reset)."""


class SyncParallelEnv(ParallelEnv):
    """Networked manipulators synchronising with a leader (PettingZoo Parallel API).

    ## Description
    m follower manipulators, each an agent ``follower_i``, track a leader trajectory
    q0(t) and stay synchronised with their neighbours in a weighted undirected graph
    (adjacency A, pinning gains b). Each follower is a fully actuated Lagrangian system
    M(q)q̈ + C(q, q̇)q̇ + g(q) = τ; by default the two-link planar arm of the paper. The
    physics is RK4 with the torque held over the control period ``dt`` (``substeps``
    RK4 steps per period). The default scenario ``"paper"`` is the paper's Section 4.

    ## Action space
    ``Box(-τ_max, τ_max, (n,))``: joint torques in N·m, for n joints (n = 2).

    | index | action          | min      | max     | unit |
    |-------|-----------------|----------|---------|------|
    | 0     | torque, joint 1 | −τ_max,1 | τ_max,1 | N·m  |
    | 1     | torque, joint 2 | −τ_max,2 | τ_max,2 | N·m  |

    τ_max is ``torque_limit``, one number for every joint (5000 N·m in ``"paper"``, never
    reached there) or one per joint (the URDF's effort limits in ``"ur5"``). Actions outside
    the box are clipped and ``info["torque_clipped"]`` is True. A non-finite or wrongly
    shaped action raises ``ValueError`` and leaves the state untouched.

    ## Observation space
    ``Box`` of shape (5n + 4 + K(2n + 2),), float32 (``obs_dtype="float64"`` on request),
    with K the graph's maximum degree. Follower i sees only itself, its neighbours and
    what the leader sends it. Fields (slice them by name through ``env.layout``):

    | field        | shape  | meaning                                   | min  | max  |
    |--------------|--------|-------------------------------------------|------|------|
    | own_q        | (n,)   | own joint angles, rad                     | −p̄   | p̄    |
    | own_qd       | (n,)   | own joint velocities, rad/s               | −v̄   | v̄    |
    | leader_q     | (n,)   | leader position (pinned followers only)   | −l̄0  | l̄0   |
    | leader_qd    | (n,)   | leader velocity (if broadcast), rad/s     | −l̄1  | l̄1   |
    | leader_qdd   | (n,)   | leader acceleration (if broadcast), rad/s²| −l̄2  | l̄2   |
    | leader_mask  | (3,)   | 1 where the three leader fields are real  | 0    | 1    |
    | leader_gain  | (1,)   | own pinning gain b_i                      | 0    | w̄    |
    | nbr_q        | (K, n) | neighbours' joint angles, rad             | −p̄   | p̄    |
    | nbr_qd       | (K, n) | neighbours' joint velocities, rad/s       | −v̄   | v̄    |
    | nbr_weight   | (K,)   | link weights a_ij                         | 0    | w̄    |
    | nbr_mask     | (K,)   | 1 for a real neighbour slot, 0 for padding| 0    | 1    |

    v̄ is ``speed_bound``; p̄ = max|q(0)| + v̄·horizon + 1 rad (a follower under v̄ cannot
    leave it); l̄0, l̄1, l̄2 are the leader's extremes over the episode (+1%);
    w̄ = max(a_ij, b_i). Missing data (padding, a leader signal not received) is 0.

    With packet loss on (``loss=PacketLoss(...)``) two flags follow: ``leader_stale``
    (1,) and ``nbr_stale`` (K,), 1 where the field holds a held, stale packet.

    With ``neighbour_obs="aggregated"`` the four slot fields are replaced by ``nbr_q_sum``
    (n,), ``nbr_qd_sum`` (n,), ``nbr_degree`` (1,) and ``nbr_count`` (1,): Σ_j a_ij q_j,
    Σ_j a_ij q̇_j, Σ_j a_ij and the neighbour count, bounded by ±K w̄ p̄, ±K w̄ v̄, [0, K w̄]
    and [0, K]. The shape is then (7n + 6,) whatever the degree, and with packet loss
    ``nbr_stale_count`` (1,) replaces ``nbr_stale``.

    With ``learning_features=True`` (the ``rl`` preset) eleven fixed-scale fields of n
    entries follow, computed from the fields above (sin/cos q_i, q̇_i/10, the consensus
    error ξ_i and its rate, linear and log-scaled, e_i = q_i − q0 where q0 is received,
    q̇0/10, q̈0/10); see :mod:`sync_env.observation` for the table and bounds.

    ## Rewards
    Per agent (``reward``: :class:`sync_env.reward.Reward`, default shape ``"log"``), with
    c(x) = min(1, log(1 + (x/ε)²)/log(1 + (E/ε)²)), ε = 1e-5 rad, E = π rad:

    | term       | value (W = w_t + w_s + w_e)                                       |
    |------------|-------------------------------------------------------------------|
    | tracking   | −(w_t/W) c(‖q_i − q0‖)                                            |
    | sync       | −(w_s/W) c(√(Σ_j a_ij ‖q_i − q_j‖² / Σ_j a_ij))                    |
    | effort     | −(w_e/W) min(1, Σ_k ((τ_ik − g_ik(q_i)) / τ_s,k)² / n)             |
    | divergence | −(max(steps left, 1/(1 − γ)) + 1) on the diverging step, else 0   |

    τ_s,k is joint k's torque limit (or ``reward.effort_scale`` on every joint).

    Weights (w_t, w_s, w_e) = (1, 0.5, 0.1); γ = ``reward.discount`` = 0.99. Without the
    divergence term each step's reward is in [−1, 0]; holding an arm up against gravity
    (τ = g(q)) costs nothing, and diverging is worse than any continuation.
    ``info["reward_tracking"]``, ``["reward_sync"]``, ``["reward_effort"]`` and
    ``["reward_divergence"]`` hold the four terms; they sum exactly to the reward.
    ``reward={"shape": "quadratic"}`` gives round one's −(w_t‖q_i − q0‖² + w_s Σ_j
    a_ij‖q_i − q_j‖² + w_e‖τ_i‖²), for comparison.

    ## Starting state
    ``initial`` (``InitialState``): fixed joint angles and velocities, or a seeded
    uniform spread around them. ``"paper"``: (20, 20), (10, 10), (−10, −10) deg, at rest.

    ## Episode end
    - Truncation: after round(horizon / dt) steps (``"paper"``: 20 000 steps = 20 s).
    - Termination: only on numerical divergence, a non-finite state or |q̇| > v̄ in any
      joint. All agents end together; ``info["diverged"]`` is True and the terminal
      observation is sanitised to stay finite (``info["obs_clipped"]``).

    ## Info (per agent)
    The same flat keys at reset (neutral values) and at every step, so clients that
    tensorise infos (TorchRL, BenchMARL) can: ``t`` (s), ``torque`` (applied, N·m, (n,)),
    ``torque_clipped``, the four ``reward_*`` terms,
    ``diverged``, ``obs_clipped`` (True when the observation was sanitised: a diverged
    state, or a noisy velocity clipped to ±v̄ under measurement noise); when the scenario
    has ``position_limits`` (``"ur5"``), also ``outside_position_limits`` (some joint of
    the follower is outside them: the simulator has no joint stops).

    ## State
    ``state()``: [q (m·n), q̇ (m·n), q0, q̇0, q̈0, t], in ``obs_dtype``, for centralised
    critics; ``state_space`` is finite (the observation's bounds, t in [0, horizon]).

    ## Arguments
    - ``scenario``: a preset name (``"paper"``, ``"rl"``) or a ``Scenario``.
    - ``render_mode``: None, ``"rgb_array"`` or ``"human"`` (matplotlib).
    - ``obs_dtype``: ``"float32"`` (default) or ``"float64"``.
    - ``**overrides``: any ``Scenario`` field, e.g. ``torque_limit=50.0``, ``dt=0.01``,
      ``graph=sync_env.graph.ring(5)``, ``reward={"effort": 0.0}``. Unknown keys raise.

    Reset options: ``{"q": (m, n) rad, "qd": (m, n) rad/s}`` set the initial state.

    ## Version history
    - v0: initial release.
    """

    metadata = {  # noqa: RUF012 (PettingZoo convention)
        "name": ENV_NAME,
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 30,
    }

    def __init__(
        self,
        scenario: str | Scenario = "paper",
        render_mode: str | None = None,
        obs_dtype: str | type = "float32",
        **overrides: Any,
    ) -> None:
        self.scenario = make_scenario(scenario, **overrides)
        self.core = SyncCore(self.scenario, num_envs=1, obs_dtype=obs_dtype_value(obs_dtype))
        self.render_mode = render_mode
        self._renderer = LazyRenderer(self.core, render_mode)
        self.possible_agents = agent_names(self.scenario.num_followers)
        self.agents: list[str] = []
        # built on access (sync_env.spec.AgentSpecs), keyed by agent name
        self.agent_specs: Mapping[str, AgentSpec] = describe_agents(self.scenario, self.core.tables).by_name()
        obs_space, act_space = observation_space(self.core), action_space(self.core)
        # one cached object per agent (PettingZoo requires the same object each call)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = state_space(self.core)
        self._agent_set = frozenset(self.possible_agents)  # the fast action check's key set
        self._action_shape = (self.core.n,)
        self._term_names = self.core.reward_term_names  # the task's terms, then divergence
        self._info_keys = tuple(f"reward_{name}" for name in self._term_names)
        m = len(self.possible_agents)
        self._task_terms = self._term_names[:-1]  # the task's terms; divergence is last
        self._built_in = self._info_keys == REWARD_INFO_KEYS
        self._no_charge = [0.0] * m  # the divergence term of a step that did not diverge

    @property
    def layout(self) -> ObservationLayout:
        """The observation layout (named slices); see :mod:`sync_env.observation`."""
        return self.core.layout

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray], dict[str, dict[str, Any]]]:
        # unknown options are flagged, not refused: PettingZoo's API test passes {"options": 1}
        options = options_value(options)
        obs, ignored = self.core.reset_from_options(seed, options, masked=False)
        self.agents = list(self.possible_agents)
        infos = self._reset_infos()
        if ignored:
            for info in infos.values():
                info["ignored_options"] = ignored
        return self._split(obs[0]), infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("the episode is over (no live agents): call reset() before step()")
        res = self.core.step_checked(self._stack(actions))  # the one call into the core
        out = self._outputs(res)
        if res.terminated[0] or res.truncated[0]:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return out

    def _outputs(self, res: StepResult) -> tuple[dict, dict, dict, dict, dict]:
        """The PettingZoo dicts (obs, rewards, terminations, truncations, infos) of a
        step's result; every follower is live until they all end together."""
        terminated, truncated = bool(res.terminated[0]), bool(res.truncated[0])
        agents = self.possible_agents
        terms = res.reward_terms
        # divergence is charged on divergence only
        charged = terms["divergence"][0].tolist() if terminated else self._no_charge
        if self._built_in:  # the built-in terms by name: no loop over a key list at every step
            lists = [
                terms["tracking"][0].tolist(),
                terms["sync"][0].tolist(),
                terms["effort"][0].tolist(),
                charged,
            ]
        else:
            lists = [*[terms[k][0].tolist() for k in self._task_terms], charged]
        infos = self._agent_infos(
            res.torque[0],
            res.clipped[0].tolist(),
            lists,
            terminated,
            bool(res.obs_clipped[0]),
            None if res.outside_limits is None else res.outside_limits[0].tolist(),
        )
        # obs and torque: rows of arrays the core allocates afresh each step, so later
        # steps never write what a step returned (all zips: m long by construction)
        return (
            dict(zip(agents, res.obs[0], strict=False)),
            dict(zip(agents, res.reward[0].tolist(), strict=False)),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            infos,
        )

    def state(self) -> NDArray[np.float64]:
        return self.core.state()[0]

    def render(self, *_ignored: Any) -> NDArray[np.uint8] | None:
        """Draw the arms (leader pose dashed). The extra positional argument that Ray
        RLlib's wrapper passes is accepted and ignored."""
        return self._renderer.draw()

    def close(self) -> None:
        self._renderer.close()

    # ------------------------------------------------------------------ glue

    def _split(self, obs: NDArray) -> dict[str, NDArray]:
        return {a: obs[i].copy() for i, a in enumerate(self.possible_agents)}

    def _stack(self, actions: dict[str, Any]) -> NDArray[np.float64]:
        """Torques (1, m, n) from the actions dict, checked as
        :meth:`SyncCore.check_action` checks them: one array build when the actions are
        well formed, else the agent-by-agent check that names what is wrong."""
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> torque array, got {type(actions).__name__}")
        if actions.keys() == self._agent_set:  # step() has checked that all agents are live
            values = [actions[a] for a in self.possible_agents]
            # the fast path takes real-number arrays of the right shape only: numpy would
            # read True as 1 N·m and "1.5" as 1.5 N·m, so anything else goes through the checks
            shape = self._action_shape
            for v in values:
                if type(v) is not np.ndarray or v.dtype.kind not in "fiu" or v.shape != shape:
                    break
            else:
                tau = np.array([values], dtype=np.float64)  # (1, m, n)
                # a non-finite torque makes the sum non-finite (an overflowing sum of finite
                # ones only sends them through the checks): half the cost of np.isfinite
                if math.isfinite(sum(tau.ravel().tolist())):
                    return tau
        return self._stack_checked(actions)

    def _stack_checked(self, actions: dict[str, Any]) -> NDArray[np.float64]:
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.agents]
        if missing or unknown:
            raise ValueError(
                f"actions must cover exactly the live agents; missing {missing}, unknown {unknown}"
            )
        n = self.core.n
        tau = np.empty((1, len(self.possible_agents), n))
        for i, a in enumerate(self.possible_agents):
            tau[0, i] = real_array(actions[a], (n,), f"action of {a}", "joints", "N·m")
        return tau

    def _reset_infos(self) -> dict[str, dict[str, Any]]:
        """The infos after reset: the step's keys with neutral values (no torque yet)."""
        m = len(self.possible_agents)
        zeros = [0.0] * m
        outside = None if self.core.position_limits is None else [False] * m
        return self._agent_infos(
            np.zeros((m, self.core.n)), [False] * m, [zeros] * len(self._term_names), False, False, outside
        )

    def _agent_infos(
        self,
        torque: NDArray,
        clipped: list[bool],
        terms: list[list[float]],
        diverged: bool,
        obs_clipped: bool,
        outside: list[bool] | None = None,
    ) -> dict[str, dict[str, Any]]:
        """Per agent: the same flat keys and types at reset and at every step (clients that
        tensorise infos need that). torque (m, n) N·m; clipped: one entry per agent; terms:
        one list of m values per reward term, in the task's order
        (``core.reward_term_names``, keys ``reward_<name>``); ``outside`` (one per agent, or
        None without position limits) adds POSITION_LIMIT_KEY."""
        t = float(self.core.t[0])
        keys = self._info_keys
        infos = {}
        if self._built_in:  # the built-in task: a constant-key dict builds in one instruction
            for a, tq, c, x_t, x_s, x_e, x_d in zip(
                self.possible_agents, torque, clipped, *terms, strict=False
            ):
                infos[a] = {
                    "t": t,
                    "torque": tq,
                    "torque_clipped": c,
                    "reward_tracking": x_t,
                    "reward_sync": x_s,
                    "reward_effort": x_e,
                    "reward_divergence": x_d,
                    "diverged": diverged,
                    "obs_clipped": obs_clipped,
                }
        else:  # a task's own terms, in its order
            rows = zip(*terms, strict=True)
            for a, tq, c, values in zip(self.possible_agents, torque, clipped, rows, strict=False):
                info = {"t": t, "torque": tq, "torque_clipped": c}
                info.update(zip(keys, values, strict=True))
                info["diverged"] = diverged
                info["obs_clipped"] = obs_clipped
                infos[a] = info
        if outside is not None:
            for a, o in zip(self.possible_agents, outside, strict=False):
                infos[a][POSITION_LIMIT_KEY] = o
        return infos
