"""Scenarios: frozen, validated descriptions of one networked-manipulator experiment.

A :class:`Scenario` holds everything the simulator needs: the robots, the graph, the
leader, the initial state, timing, torque limits (one or per joint), joint position
limits, reward weights and what the leader broadcasts. Presets are built by
:func:`make_scenario`; keyword overrides are checked against the field names, so a
typo is an error rather than a silent no-op.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sync_env.arrays import FloatArray
from sync_env.graph import Graph
from sync_env.leader import LeaderTrajectory, PaperLeader
from sync_env.options import Broadcast, CommDelay, InitialState, MeasurementNoise, PacketLoss
from sync_env.perturbations import Disturbance, ModelMismatch, ViscousFriction, check_disturbances
from sync_env.reward import Reward
from sync_env.robot import TWO_LINK_ARM, LagrangianModel, TwoLinkParams
from sync_env.tasks import ConsensusTask, Task
from sync_env.topology import TopologySchedule

MAX_EPISODE_STEPS = 10_000_000
"""Longest episode in control steps (the observation bounds scan the leader over it)."""
MIN_PHYSICS_STEP = 1e-6
"""Smallest physics step dt / substeps, s: at 1 µs RK4's local error (∝ h⁵) is far under
float64 round-off for these arms, so more substeps add only time (10⁶ at 1 ms: 197 s a step)."""

_LEADER_SCAN_MAX_ROWS = 1 << 20
"""The position-limit check evaluates the leader at most at this many instants."""


def _is_real(value: object) -> bool:
    """A real number, not a bool (True would silently mean 1 s)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive(value: object) -> bool:
    return _is_real(value) and math.isfinite(value) and value > 0  # type: ignore[arg-type,operator]


NEIGHBOUR_OBS_MODES = ("padded", "aggregated")
"""The values of ``Scenario.neighbour_obs``: per-neighbour slots, or their weighted sums."""

_OPTION_TYPES: tuple[tuple[str, type], ...] = (
    ("reward", Reward),
    ("broadcast", Broadcast),
    ("initial", InitialState),
    ("noise", MeasurementNoise),
    ("delay", CommDelay),
    ("loss", PacketLoss),
    ("friction", ViscousFriction),
    ("mismatch", ModelMismatch),
)


@dataclass(frozen=True, eq=False)
class Scenario:
    """One experiment. Build it with :func:`make_scenario` or directly; it validates itself.

    Args:
        name: a label, used in results and plots.
        graph: adjacency A and pinning gains b (:mod:`sync_env.graph`), or a
            ``networkx.Graph`` (followers in node order, b from the node attribute
            "pinning", a_ij from the edge attribute "weight": :meth:`Graph.from_networkx`).
        robots: the plant's parameters, one per follower or a single one shared by all.
        nominal_robots: what the controllers are told the robots are (their nominal
            model); ``None`` means the plant itself (no model mismatch).
        model: the robot model family (the two-link planar arm by default).
        leader: the leader trajectory.
        initial: the initial state (fixed or seeded random).
        dt: control period, s. The action is held (zero-order hold) over it.
        substeps: RK4 physics steps per control period (physics step dt / substeps).
        horizon: episode length, s; episodes are truncated after round(horizon / dt) steps.
        torque_limit: |τ| bound, N·m: one number for every joint, or a sequence of n
            per-joint bounds (e.g. a URDF's effort limits); actions beyond it are clipped
            and the clip is reported in ``info``. ``None``: unlimited. Kept as given (a
            float or a tuple of floats); :attr:`torque_limits` is the per-joint view.
        position_limits: (lower, upper) joint angles per joint, shape (2, n), rad, or
            None. Checked, not enforced by the physics: the leader (at every control
            instant of an episode) and every initial state (with its spread) must lie
            inside, and ``info["outside_position_limits"]`` flags a follower that leaves
            them (there are no joint stops: the arm moves on through the limit).
        reward: the reward's shape, weights, scales and discount (:class:`sync_env.reward.Reward`).
        broadcast: what the leader broadcasts and to whom.
        speed_bound: |q̇| above this (rad/s), or a non-finite state, ends the episode
            as a divergence (termination).
        learning_features: append fixed-scale features to each observation, computed
            from the agent's own observation (sin/cos q_i, its consensus error ξ_i and
            rate, its leader error; :mod:`sync_env.observation`).
        neighbour_obs: how an agent observes its neighbours: "padded" (default: one slot
            per neighbour, padded to the graph's maximum degree K, for learned policies
            that want per-neighbour slots) or "aggregated" (a fixed size whatever the
            degree: Σ_j a_ij q_j, Σ_j a_ij q̇_j, Σ_j a_ij and the neighbour count, what
            the distributed laws need; a step then costs O(m + E), not O(m K)).

    Imperfections, each off by default (with all of them off every run is
    bit-identical to a scenario without them):

    Args:
        noise: measurement noise on own and received data (:mod:`sync_env.channel`).
        delay: communication delay per link, in control steps (:mod:`sync_env.channel`).
        loss: packet loss per link with hold-last-value (:mod:`sync_env.channel`).
        disturbances: external joint torques (:mod:`sync_env.perturbations`).
        friction: joint viscous friction (:mod:`sync_env.perturbations`).
        mismatch: plant vs nominal model error, fixed or random per reset
            (:mod:`sync_env.perturbations`).
        topology: graphs that take over at given times (:mod:`sync_env.topology`).

    What is asked of the followers, and the laws that suit the scenario:

    Args:
        task: the objective, the reward terms and any extra observation entries
            (:mod:`sync_env.tasks`; default :class:`sync_env.tasks.ConsensusTask`, the
            tracking + sync + effort reward).
        laws: law name -> the keyword options that select its gains for this scenario
            (e.g. ``{"backstepping": {"gains": "rl"}}``): what the registry's builders
            use when none are given (:func:`sync_env.agents.make_controller`); the
            presets of :mod:`sync_env.presets` fill it. A law with no entry runs its
            default gains.
    """

    name: str
    graph: Graph
    robots: tuple[Any, ...] = (TwoLinkParams(),)
    nominal_robots: tuple[Any, ...] | None = None
    model: LagrangianModel = TWO_LINK_ARM
    leader: LeaderTrajectory = field(default_factory=PaperLeader)
    initial: InitialState = field(default_factory=InitialState)
    dt: float = 1e-3
    substeps: int = 1
    horizon: float = 20.0
    torque_limit: float | tuple[float, ...] | None = None
    position_limits: FloatArray | None = None
    reward: Reward = field(default_factory=Reward)
    broadcast: Broadcast = field(default_factory=Broadcast)
    speed_bound: float = 100.0
    learning_features: bool = False
    neighbour_obs: str = "padded"
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    delay: CommDelay = field(default_factory=CommDelay)
    loss: PacketLoss = field(default_factory=PacketLoss)
    disturbances: tuple[Disturbance, ...] = ()
    friction: ViscousFriction = field(default_factory=ViscousFriction)
    mismatch: ModelMismatch = field(default_factory=ModelMismatch)
    topology: TopologySchedule | None = None
    task: Task = field(default_factory=ConsensusTask)
    laws: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._check_types()
        self._normalise_robots()
        self._check_robots()
        self._check_timing()
        self._check_limits()
        self._check_imperfections()

    def _check_types(self) -> None:
        model = self.model
        if not all(hasattr(model, a) for a in ("n_dof", "stack_params", "mass_matrix", "gravity")):
            raise TypeError(
                "Scenario.model must be a robot model (TWO_LINK_ARM, PlanarArm(n), URDFModel(...) or "
                f"one implementing sync_env.robot.LagrangianModel), got {model!r}"
            )
        if not isinstance(self.task, Task):
            raise TypeError(
                f"Scenario.task must be a sync_env.tasks.Task (e.g. ConsensusTask(), FormationTask(...)), "
                f"got {self.task!r}"
            )
        if not isinstance(self.laws, Mapping) or not all(
            isinstance(k, str) and isinstance(v, Mapping) for k, v in self.laws.items()
        ):
            raise TypeError(
                "Scenario.laws must map law names to keyword options, e.g. "
                "{'backstepping': {'gains': 'rl'}}, "
                f"got {self.laws!r}"
            )
        object.__setattr__(self, "laws", {k: dict(v) for k, v in self.laws.items()})
        for name, cls in _OPTION_TYPES:
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"Scenario.{name} must be a {cls.__name__}, got {getattr(self, name)!r}")
        if not (hasattr(self.leader, "n_dof") and callable(getattr(self.leader, "evaluate", None))):
            raise TypeError(
                "Scenario.leader must be a leader trajectory (PaperLeader, SinusoidLeader, "
                f"PointToPointLeader, or one with n_dof and evaluate(t)), got {self.leader!r}"
            )
        for name in ("dt", "horizon", "speed_bound", "torque_limit"):  # 10**30 as a float, not an object
            value = getattr(self, name)
            if _is_real(value) and not isinstance(value, float):
                object.__setattr__(self, name, float(value))
        limit = self.torque_limit
        if isinstance(limit, np.integer | np.floating) or (isinstance(limit, np.ndarray) and limit.ndim == 0):
            object.__setattr__(self, "torque_limit", float(limit))
        elif isinstance(limit, (tuple, list, np.ndarray)):  # per joint: a tuple of floats
            values = list(np.asarray(limit).reshape(-1)) if isinstance(limit, np.ndarray) else list(limit)
            if not all(_is_real(v) or isinstance(v, np.floating | np.integer) for v in values):
                raise TypeError(f"Scenario.torque_limit must hold numbers (N·m), got {limit!r}")
            object.__setattr__(self, "torque_limit", tuple(float(v) for v in values))
        elif limit is not None and not _is_real(limit):
            raise TypeError(
                f"Scenario.torque_limit must be a number (N·m, every joint), a sequence of "
                f"per-joint numbers or None, got {limit!r}"
            )
        if not isinstance(self.graph, Graph) and hasattr(self.graph, "adj"):  # a networkx graph
            object.__setattr__(self, "graph", Graph.from_networkx(self.graph))
        if not isinstance(self.graph, Graph):
            raise TypeError(
                f"Scenario.graph must be a sync_env.graph.Graph or a networkx.Graph, got "
                f"{type(self.graph).__module__}.{type(self.graph).__name__}"
            )
        if not isinstance(self.learning_features, bool):
            raise TypeError(
                f"Scenario.learning_features must be True or False, got {self.learning_features!r}"
            )
        if self.neighbour_obs not in NEIGHBOUR_OBS_MODES:
            raise ValueError(
                f"Scenario.neighbour_obs must be 'padded' or 'aggregated', got {self.neighbour_obs!r}"
            )

    def _normalise_robots(self) -> None:
        """``robots`` and ``nominal_robots`` as tuples (a single entry is shared by all)."""
        for label in ("robots", "nominal_robots"):
            robots = getattr(self, label)
            if robots is None and label == "nominal_robots":  # None: the plant itself
                continue
            if isinstance(robots, TwoLinkParams) or not isinstance(robots, (tuple, list)):
                robots = (robots,)
            object.__setattr__(self, label, tuple(robots))

    def _check_robots(self) -> None:
        for label, robots in (("robots", self.robots), ("nominal_robots", self.nominal_robots)):
            if robots is None:
                continue
            if len(robots) not in (1, self.num_followers):
                raise ValueError(
                    f"Scenario.{label} has {len(robots)} entries but the graph has "
                    f"{self.num_followers} followers: give one per follower or a single one"
                )
            try:
                self.model.stack_params(robots)  # type-checks each entry
            except TypeError as exc:
                raise TypeError(f"Scenario.{label}: {exc}") from None
        if self.leader.n_dof != self.model.n_dof or isinstance(self.leader.n_dof, bool):
            raise ValueError(
                f"the leader's n_dof = {self.leader.n_dof!r} joints does not match {self.model.name}'s "
                f"{self.model.n_dof}"
            )
        self.initial.centres(self.num_followers, self.model.n_dof)

    def _check_timing(self) -> None:
        if not _positive(self.dt):
            raise ValueError(f"Scenario.dt must be a positive number of seconds, got {self.dt!r}")
        if not (_is_real(self.substeps) and isinstance(self.substeps, int) and 1 <= self.substeps <= 10**6):
            raise ValueError(f"Scenario.substeps must be an integer in [1, 1e6], got {self.substeps!r}")
        if self.dt / self.substeps < MIN_PHYSICS_STEP:  # also dt = 5e-324 s, before dt is divided into
            raise ValueError(
                f"Scenario.dt / substeps = {self.dt:g} s / {self.substeps} is a physics step below "
                f"{MIN_PHYSICS_STEP:g} s: RK4's error is under float64 round-off long before that, so finer "
                f"steps add only time; give dt >= {MIN_PHYSICS_STEP:g} s and at most "
                f"{max(int(self.dt / MIN_PHYSICS_STEP), 1)} substeps at this dt"
            )
        if not (
            isinstance(self.horizon, (int, float)) and math.isfinite(self.horizon) and self.horizon >= self.dt
        ):
            raise ValueError(
                f"Scenario.horizon must be a finite number of seconds, at least one control period "
                f"dt = {self.dt} s, got {self.horizon!r}"
            )
        steps = self.horizon / self.dt  # before round(): never round an infinity
        if not math.isfinite(steps) or steps > MAX_EPISODE_STEPS:
            raise ValueError(
                f"Scenario.horizon / dt gives {steps:.3g} control steps per episode; at most "
                f"{MAX_EPISODE_STEPS:,} are supported: shorten the horizon or lengthen dt"
            )

    def _check_limits(self) -> None:
        """The torque limits, the speed bound against the initial state, the position
        bound, the joint position limits against the leader and the initial states."""
        self._check_torque_limit()
        if self.reward.effort_scale is None and self.torque_limit is None:
            raise ValueError(
                "Scenario.reward.effort_scale must be given (N·m) when torque_limit is None: "
                "the effort term is scaled by the torque limit by default"
            )
        if not _positive(self.speed_bound):
            raise ValueError(
                f"Scenario.speed_bound must be a finite number > 0 rad/s, got {self.speed_bound!r}"
            )
        fastest = float(np.abs(self.initial.qd).max(initial=0.0)) + self.initial.qd_spread
        if fastest > self.speed_bound:  # the first observation would already be out of its box
            raise ValueError(
                f"Scenario.speed_bound ({self.speed_bound:g} rad/s) is below the initial joint speeds "
                f"(up to {fastest:g} rad/s, from initial.qd and initial.qd_spread)"
            )
        farthest = float(np.abs(self.initial.q).max(initial=0.0)) + self.initial.q_spread
        if farthest + self.speed_bound * self.horizon > 1e30:  # the position bound must fit float32
            raise ValueError(
                f"initial.q_spread, Scenario.speed_bound and Scenario.horizon give a position bound "
                f"of {farthest + self.speed_bound * self.horizon:.3g} rad; it must stay below 1e30"
            )
        self._check_position_limits()

    def _check_torque_limit(self) -> None:
        limit = self.torque_limit
        if limit is None:
            return
        if isinstance(limit, tuple):
            n = self.model.n_dof
            if len(limit) != n:
                raise ValueError(
                    f"Scenario.torque_limit has {len(limit)} per-joint entries but {self.model.name} has "
                    f"{n} joints: give one number for every joint or {n} numbers (N·m)"
                )
            label, values = "each entry of Scenario.torque_limit", limit
        else:
            label, values = "Scenario.torque_limit", (limit,)
        for k, value in enumerate(values):
            where = f" at joint {k + 1}" if isinstance(limit, tuple) else ""
            if not _positive(value):
                raise ValueError(
                    f"{label} must be a finite number > 0 N·m or None (unlimited), got {value!r}{where}"
                )
            if not 1e-9 <= value <= 1e30:  # the action box is float32, and n τ² scales the effort term
                raise ValueError(f"{label} must be in [1e-9, 1e30] N·m, got {value!r}{where}")

    def _check_position_limits(self) -> None:
        """(2, n) finite-or-infinite rad with lower < upper; the leader at every control
        instant and every initial state (centre ± spread) inside."""
        if self.position_limits is None:
            return
        n = self.n_dof
        try:
            limits = np.array(self.position_limits, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(
                f"Scenario.position_limits must be a (2, {n}) array of rad (lower, upper) or None, "
                f"got {self.position_limits!r}"
            ) from None
        if limits.shape != (2, n):
            raise ValueError(
                f"Scenario.position_limits must have shape (2, {n}) (lower, upper per joint, rad), "
                f"got {limits.shape}"
            )
        low, high = limits
        if np.isnan(limits).any() or not np.all(low < high):
            raise ValueError(
                f"Scenario.position_limits must have lower < upper on every joint (rad), got "
                f"lower {low.tolist()}, upper {high.tolist()}"
            )
        limits.setflags(write=False)
        object.__setattr__(self, "position_limits", limits)
        q = np.broadcast_to(self.initial.centres(self.num_followers, n)[0], (self.num_followers, n))
        spread = self.initial.q_spread
        outside = (q - spread < low) | (q + spread > high)
        if outside.any():
            i, k = (int(x) for x in np.argwhere(outside)[0])
            raise ValueError(
                f"follower {i + 1}'s initial joint {k + 1} can start at {q[i, k] - spread:.4g} to "
                f"{q[i, k] + spread:.4g} rad (initial.q ± initial.q_spread), outside the position "
                f"limits [{low[k]:.4g}, {high[k]:.4g}] rad: start inside them"
            )
        if self.max_steps + 1 <= _LEADER_SCAN_MAX_ROWS:  # every control instant of an episode
            t = np.arange(self.max_steps + 1) * self.dt
        else:  # a long episode: a dense grid over it
            t = np.linspace(0.0, self.max_steps * self.dt, _LEADER_SCAN_MAX_ROWS)
        q0 = np.asarray(self.leader.evaluate(t)[0]).reshape(len(t), n)
        lo, hi = q0.min(axis=0), q0.max(axis=0)
        bad = (lo < low) | (hi > high)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"the leader's joint {k + 1} spans [{lo[k]:.4g}, {hi[k]:.4g}] rad over the episode, "
                f"outside the position limits [{low[k]:.4g}, {high[k]:.4g}] rad: keep it inside them"
            )

    def _check_imperfections(self) -> None:
        m, n = self.num_followers, self.n_dof
        object.__setattr__(self, "disturbances", check_disturbances(self.disturbances, m, n))
        self.friction.check(n)
        if self.mismatch.enabled:
            self.mismatch.check(self.robots)
        if self.topology is not None:
            if not isinstance(self.topology, TopologySchedule):
                kind = type(self.topology).__name__
                raise TypeError(f"Scenario.topology must be a TopologySchedule or None, got {kind}")
            self.topology.check(self.graph)
        self.task.validate(self)

    @property
    def num_followers(self) -> int:
        return self.graph.num_followers

    @property
    def n_dof(self) -> int:
        return self.model.n_dof

    @property
    def torque_limits(self) -> FloatArray | None:
        """The torque limit per joint, shape (n,), N·m (a single number repeated), or
        None (unlimited). What the simulator, the action spaces and the laws read."""
        if self.torque_limit is None:
            return None
        return np.broadcast_to(np.asarray(self.torque_limit, dtype=np.float64), (self.n_dof,)).copy()

    @property
    def effort_scale(self) -> FloatArray:
        """τ_s per joint of the reward's effort term, shape (n,), N·m:
        ``reward.effort_scale`` on every joint, or the torque limits."""
        if self.reward.effort_scale is not None:
            return np.full(self.n_dof, float(self.reward.effort_scale))
        limits = self.torque_limits
        assert limits is not None  # checked in __post_init__
        return limits

    @property
    def max_steps(self) -> int:
        """Control steps per episode."""
        return round(self.horizon / self.dt)

    def _params(self, robots: tuple[Any, ...]) -> FloatArray:
        stacked = self.model.stack_params(robots)
        return np.broadcast_to(stacked, (self.num_followers, stacked.shape[1])).copy()

    @property
    def plant_params(self) -> FloatArray:
        """The plant's parameter array, shape (m, n_params): ``robots``, scaled by a fixed
        ``mismatch`` (a random one is drawn per reset by the core)."""
        return self._params(self.mismatch.fixed_plant(self.robots))

    @property
    def nominal_params(self) -> FloatArray:
        """The controllers' nominal parameter array, shape (m, n_params)."""
        return self._params(self.robots if self.nominal_robots is None else self.nominal_robots)

    def replace(self, **overrides: Any) -> Scenario:
        """A copy with some fields replaced; nested dataclass fields accept a dict."""
        return dataclasses.replace(self, **_resolve_overrides(self, overrides))


def _resolve_overrides(base: Any, overrides: Mapping[str, Any]) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(
            f"unknown {type(base).__name__} option(s) {unknown}; valid options are {sorted(names)}"
        )
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        current = getattr(base, key)
        if isinstance(value, Mapping) and dataclasses.is_dataclass(current):
            value = dataclasses.replace(current, **_resolve_overrides(current, value))
        out[key] = value
    return out


PRESETS: dict[str, Callable[[], Scenario]] = {}
"""Preset name -> function building it; filled by :mod:`sync_env.presets` (the catalogue),
which the package imports first."""


def make_scenario(
    scenario: str | Scenario = "paper", max_cycles: int | None = None, **overrides: Any
) -> Scenario:
    """A preset (by name) or a given scenario, with keyword overrides of its fields.

    ``max_cycles`` (PettingZoo's name for the episode length in steps) sets
    ``horizon = max_cycles · dt``; give it or ``horizon``, not both.

    >>> make_scenario("paper", torque_limit=100.0).torque_limit
    100.0
    >>> make_scenario("rl", max_cycles=100).horizon
    1.0
    """
    if isinstance(scenario, Scenario):
        base = scenario
    elif isinstance(scenario, str):
        if scenario not in PRESETS:
            raise ValueError(f"unknown scenario {scenario!r}; presets are {sorted(PRESETS)}")
        base = PRESETS[scenario]()
    else:
        raise TypeError(f"scenario must be a preset name or a Scenario, got {type(scenario).__name__}")
    scenario = base.replace(**overrides) if overrides else base
    if max_cycles is None:
        return scenario
    if isinstance(max_cycles, bool) or not isinstance(max_cycles, int) or max_cycles < 1:
        raise ValueError(f"max_cycles must be a positive integer number of steps, got {max_cycles!r}")
    if "horizon" in overrides:
        raise ValueError("give max_cycles (steps) or horizon (s), not both")
    return scenario.replace(horizon=max_cycles * scenario.dt)
