"""The one batched simulator core that every front end drives.

:class:`SyncCore` owns the state of ``num_envs`` independent networks, shape
(B, m, n), and does everything batched: reset through a mask, torque clipping, RK4
under a zero-order hold, observations, rewards and episode ends. The PettingZoo
ParallelEnv is this core with B = 1; the vector env and the SB3 adapter are thin
fronts over it too. There is no second copy of the dynamics.

Each stage of a step runs either as numpy array operations or, when numba is
installed (the ``fast`` extra), as one compiled loop over (env, follower) from
:mod:`sync_env.kernels`; both call the same elementwise dynamics
(:func:`sync_env.robot.two_link_accel` through
:func:`sync_env.integrator.rk4_two_link`) and give the same bits. The leader is
evaluated once per episode, at every control instant, and looked up by step count.
``sync-env bench`` measures both backends.

A step is one sequence (:meth:`SyncCore.step_checked`): advance → time → divergence →
channel → leader → graph → rewards → observations. Each stage is bound once per core
into its :class:`StepPlan`, for the backend, neighbour mode, channel and topology the
scenario has: a faster configuration is another binding of a stage, never a second
copy of the sequence. The rewards stage is the task's (:mod:`sync_env.tasks`); the
state the stages read and write is one explicit value, :class:`sync_env.state.SimState`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sync_env import kernels, neighbour_sums, validation
from sync_env.arrays import BoolArray, FloatArray, IntArray
from sync_env.arrays import plain as _plain
from sync_env.channel import make_channel
from sync_env.integrator import elementwise_rk4, rk4_zoh
from sync_env.observation import (
    FEATURE_FIELDS,
    build_aggregated_observations,
    build_observations,
    write_features,
)
from sync_env.perturbations import FrictionModel, StepDisturbance, ViscousFriction, disturbance_torque
from sync_env.recycling import Recycler
from sync_env.reward import effort_normaliser, total_reward
from sync_env.scenario import Scenario, make_scenario
from sync_env.state import SimState
from sync_env.tables import NetworkTables, check_memory
from sync_env.tasks import BUILT_IN_TERMS
from sync_env.tasks.base import RewardStage


@dataclass
class StepResult:
    """What one batched step returns. B envs, m followers, n joints."""

    obs: FloatArray  # (B, m, dim), observation dtype
    reward: FloatArray  # (B, m), float64
    reward_terms: dict[str, FloatArray]  # each (B, m); they sum exactly to ``reward``
    terminated: BoolArray  # (B,): the network diverged (non-finite or over speed_bound)
    truncated: BoolArray  # (B,): the horizon was reached
    torque: FloatArray  # (B, m, n) torque actually applied, N·m
    clipped: BoolArray  # (B, m): some joint's torque was clipped to the limit
    obs_clipped: BoolArray  # (B,): a diverged state was sanitised to keep obs finite, or
    # a noisy velocity was clipped to ±speed_bound to keep the observation in its space
    outside_limits: BoolArray | None = None  # (B, m): some joint outside the scenario's
    # position_limits after the step (None: the scenario has none)


@dataclass(frozen=True, slots=True)
class StepPlan:
    """The stages of one step, bound once per core (see the module docstring).

    Attributes:
        advance: τ (B, m, n) N·m -> (applied τ, clipped (B, m), diverged (B,)); the state
            becomes the new arrays.
        leader: steps (B,) -> (q0, q̇0, q̈0), each (B, n).
        graph: steps (B,) -> the graph in force (weight, mask, pinning, leader mask).
        rewards: the task's stage (:data:`sync_env.tasks.base.RewardStage`).
        observe: (leader, graph, envs=None) -> observations (B, m, dim), learning features
            and the task's entries filled; with ``envs`` (k,) env indices, and the leader
            and graph at those envs' steps, only theirs, (k, m, dim).
        names: what each stage is bound to, for ``sync-env bench`` and tests.
        fused: None, or (τ, the leader at the step's end) -> (applied τ, clipped,
            diverged, reward terms, observations): advance, sanitise, rewards and
            observe as one call of their kernels (one pool hand-off when threaded).
    """

    advance: Any
    leader: Any
    graph: Any
    rewards: RewardStage
    observe: Any
    names: dict[str, str]
    fused: Any = None


def select_kernels(backend: str) -> kernels.Kernels | None:
    """The compiled kernels for ``backend`` "numba", None for "numpy"; "auto" takes
    numba when it is installed and not disabled (see :mod:`sync_env.kernels`)."""
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numpy":
        return None
    reason = kernels.jit_unavailable_reason()
    if reason is not None:
        if backend == "numba":
            raise RuntimeError(f"backend 'numba' is not available: {reason}")
        return None
    return kernels.load()


class SyncCore:
    """Batched state and step of ``num_envs`` copies of one scenario.

    Args:
        scenario: the experiment.
        num_envs: B, how many independent networks step together.
        obs_dtype: dtype of the observations (float32 default); physics is float64.
        backend: "auto" (default: the numba kernels of :mod:`sync_env.kernels` when
            available, else numpy), "numba" or "numpy". Both give the same numbers.
    """

    def __init__(
        self, scenario: Scenario, num_envs: int = 1, obs_dtype: type = np.float32, backend: str = "auto"
    ) -> None:
        num_envs = validation.count(num_envs, "num_envs")
        if np.dtype(obs_dtype) not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"obs_dtype must be float32 or float64, got {obs_dtype!r}")
        self.scenario = scenario
        self.num_envs = B = int(num_envs)
        self.model = scenario.model
        self.m, self.n = m, n = scenario.num_followers, scenario.n_dof
        self.obs_dtype = np.dtype(obs_dtype)
        self.task = scenario.task
        plant_params = scenario.plant_params  # (m, P); broadcasts against (B, m)
        if scenario.mismatch.random:  # redrawn per env at every reset
            plant_params = np.broadcast_to(plant_params, (B, *plant_params.shape)).copy()
        # the plant's dynamics: the model, plus joint friction when that option is on
        friction = scenario.friction
        self.plant_model = FrictionModel(self.model, friction.coefficient) if friction.enabled else self.model
        check_memory(scenario, B, self.obs_dtype.itemsize)  # before any array is built
        self.tables = tables = NetworkTables.build(scenario)
        self.layout = tables.layout
        self.nbr_index, self.nbr_weight, self.nbr_mask = tables.nbr_index, tables.nbr_weight, tables.nbr_mask
        self.pinning, self.leader_mask, self.topology = tables.pinning, tables.leader_mask, tables.topology
        self.arcs = tables.arcs  # the graph as CSR arcs: the aggregated mode's sums and its reward
        self._aggregated = self.layout.aggregated
        self.position_bound, self.leader_bound = tables.position_bound, tables.leader_bound
        self.q_centre, self.qd_centre = scenario.initial.centres(m, n)
        self.torque_limit = scenario.torque_limits  # (n,) N·m, or None
        self.position_limits = scenario.position_limits  # (2, n) rad, or None
        channel = make_channel(scenario, B, self.nbr_index)  # None: perfect communication
        self.sim = SimState.zeros(B, m, n, plant_params, channel)
        self._obs_shape = (B, m, self.layout.dim)
        self._reward_shape = (B, m)
        # the two-link arm (with or without friction) has a fused elementwise RK4 step
        self._fused_rk4 = elementwise_rk4(self.plant_model) is not None
        self._friction = self.plant_model.coefficient if friction.enabled else None  # (n,) N·m·s/rad
        # the advance kernels' constant arguments: torque limit per joint (n,) N·m, h s, substeps, bounds
        self._advance_constants = (
            np.full(n, np.inf) if self.torque_limit is None else _plain(self.torque_limit),
            scenario.dt / scenario.substeps,
            scenario.substeps,
            float(scenario.speed_bound),
            float(self.position_bound),
        )
        # from this many arm-substeps per step the threaded kernel pays for its start-up
        self._threaded = B * m * scenario.substeps >= kernels.PARALLEL_MIN_ARM_STEPS
        self._max_steps = scenario.max_steps
        # the effort term's n τ_ref² and ratios τ_ref / τ_s (n,) (sync_env.reward.effort_normaliser)
        log_shape = scenario.reward.shape == "log"
        self.effort_normaliser = effort_normaliser(scenario.effort_scale if log_shape else np.ones(n))
        # the fixed graph with a leading env axis of 1, as the kernels take it
        padded = self.nbr_weight is not None  # no slots in the aggregated mode without a channel
        self.fixed_graph = (
            self.nbr_weight[None] if padded else None,
            self.nbr_mask[None] if padded else None,
            self.pinning[None],
            self.leader_mask[None],
        )
        self._offsets = scenario.task.offsets(m, n)  # δ (m, n) rad, or None
        self._requested_backend = backend
        self._bind()

    # the state, read and written through the one SimState value (fronts and tests use these)
    q = property(lambda self: self.sim.q, lambda self, v: setattr(self.sim, "q", v))
    qd = property(lambda self: self.sim.qd, lambda self, v: setattr(self.sim, "qd", v))
    t = property(lambda self: self.sim.t, lambda self, v: setattr(self.sim, "t", v))
    steps = property(lambda self: self.sim.steps, lambda self, v: setattr(self.sim, "steps", v))
    rng = property(lambda self: self.sim.rng, lambda self, v: setattr(self.sim, "rng", v))
    plant_params = property(lambda self: self.sim.plant_params)
    channel = property(lambda self: self.sim.channel)

    def _bind(self) -> None:
        """Pick the backend's kernels and bind the step's stages (again after unpickling:
        compiled code does not pickle)."""
        self.kernels = select_kernels(self._requested_backend)
        self._recycler = Recycler()  # the step's output arrays, reused once dropped
        self.backend = "numpy" if self.kernels is None else "numba"
        # a model with its own compiled step (sync_env.planar_arm) offers it as compiled_advance();
        # it takes the joint friction as an argument, as the two-link kernel does
        hook = getattr(self.model, "compiled_advance", None)
        self._model_advance = hook() if self.kernels is not None and hook is not None else None
        self._feature_kernel = self._observation_kernel = self._observations_and_features = None
        # the compiled primitives a task's compiled form may bind (sync_env.tasks.consensus)
        self.neighbour_kernels = (
            neighbour_sums.load() if self.kernels is not None and self._aggregated else None
        )
        self.threaded_agents = self.num_envs * self.m >= kernels.PARALLEL_MIN_AGENTS  # env loops on threads
        if self.kernels is not None and self._aggregated:  # loops over the arcs
            agg = self.neighbour_kernels
            names = neighbour_sums.AGGREGATED_OBSERVATION_FIELDS
            self._observation_kernel = agg.observations(
                self.n, tuple(self.layout.slice(f).start for f in names)
            )
            if self.layout.features:
                names = (*neighbour_sums.AGGREGATED_FEATURE_INPUTS, *FEATURE_FIELDS)
                starts = tuple(self.layout.slice(f).start for f in names)
                self._feature_kernel = agg.features(self.n, starts)
        elif self.kernels is not None:  # loops specialised on (n, K): see sync_env.kernels
            K = self.nbr_index.shape[1]
            threaded = self.threaded_agents
            starts = tuple(self.layout.slice(name).start for name in kernels.OBSERVATION_FIELDS)
            self._observation_kernel = self.kernels.observations(self.n, K, starts, threaded)
            if self.layout.features:
                names = (*kernels.FEATURE_INPUTS, *FEATURE_FIELDS)
                feature_starts = tuple(self.layout.slice(name).start for name in names)
                self._feature_kernel = self.kernels.features(self.n, K, feature_starts, threaded)
                self._observations_and_features = self.kernels.observations_and_features(
                    self.n, K, starts, feature_starts, threaded
                )
        # the task's extra observation entries: (slice, values (m, size) or a function of the core)
        self._entries = tuple(
            (self.layout.slice(e.name), np.asarray(e.fn(self)) if e.constant else e.fn)
            for e in self.task.observation_entries(self.m, self.n)
        )
        terms = self.task.terms(self)
        self.reward_term_names = (*(t.name for t in terms), "divergence")
        # a continuing step costs at most 1 for the built-in terms (their weights sum to 1)
        # plus each other term's worst: the divergence charge is sized past it
        self._worst_cost = 1.0 + sum(t.worst_cost for t in terms if t not in BUILT_IN_TERMS)
        advance, advance_name = self._bind_advance()
        observe, observe_name = self._bind_observe()
        rewards = self.task.bind(self)
        fused = self._bind_fused(rewards)
        self.plan = StepPlan(
            advance=advance,
            leader=self._leader_rows,
            graph=self._graph_at if self.topology is not None else self._fixed_graph_stage,
            rewards=rewards,
            observe=observe,
            names={
                "advance": advance_name,
                "observe": observe_name,
                "rewards": f"{self.task.name} ({self.backend})",
                "graph": "switching" if self.topology is not None else "fixed",
                "fused": "none" if fused is None else "advance, sanitise, rewards, observe",
            },
            fused=fused,
        )

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in (
            "kernels",
            "neighbour_kernels",
            "_observation_kernel",
            "_feature_kernel",
            "_model_advance",
            "_observations_and_features",
            "plan",
            "_entries",
            "_recycler",
        ):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind()

    # ------------------------------------------------------------------ reset

    def seed(self, seed: int | None) -> None:
        """Re-seed the core's generator (the only source of randomness)."""
        self.rng = np.random.default_rng(validation.seed_value(seed))

    def reset(
        self,
        mask: BoolArray | None = None,
        seed: int | None = None,
        q: FloatArray | None = None,
        qd: FloatArray | None = None,
        current: FloatArray | None = None,
    ) -> FloatArray:
        """Reset the envs where ``mask`` (B,) is True (all if None); return all observations.

        ``q`` (rad) and ``qd`` (rad/s), of shape (m, n), replace the scenario's initial
        state for the envs being reset (the seeded spread is then not applied to them).
        ``current``: the observations (B, m, dim) of the batch's state as it is (e.g. the
        last step's, a copy the caller may give away): only the reset envs are observed,
        their rows written into it, and it is returned, so a masked reset costs in
        proportion to the envs reset. Without it every env is observed.
        """
        if seed is not None:
            self.seed(seed)
        explicit = {k: self._check_state(k, v) for k, v in (("q", q), ("qd", qd)) if v is not None}
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        k = len(idx)
        if k:
            init = self.scenario.initial
            shape = (k, self.m, self.n)
            q_init = np.broadcast_to(self.q_centre, shape).copy()
            qd_init = np.broadcast_to(self.qd_centre, shape).copy()
            if init.q_spread > 0:
                q_init += self.rng.uniform(-init.q_spread, init.q_spread, shape)
            if init.qd_spread > 0:
                qd_init += self.rng.uniform(-init.qd_spread, init.qd_spread, shape)
            self.q[idx] = explicit.get("q", q_init)
            self.qd[idx] = explicit.get("qd", qd_init)
            self.t[idx] = 0.0
            self.steps[idx] = 0
            if self.scenario.mismatch.random:
                base = self.scenario.plant_params
                self.plant_params[idx] = self.scenario.mismatch.sample(
                    self.model, self.scenario.robots[0], base, k, self.rng
                )
            if self.channel is not None:
                self.channel.reset(idx, self.q, self.qd, self.rng)
        if current is None or k == self.num_envs:
            return self.observe()
        if current.shape != self._obs_shape or current.dtype != self.obs_dtype:
            raise ValueError(
                f"current observations must be {self.obs_dtype} of shape {self._obs_shape}, got "
                f"{current.dtype} {current.shape}"
            )
        if k:
            current[idx] = self.observe(idx)
        return current

    def reset_from_options(
        self, seed: int | None = None, options: dict[str, Any] | None = None, masked: bool = True
    ) -> tuple[FloatArray, list[str]]:
        """:meth:`reset` driven by a front's ``options`` dict: "q" (rad) and "qd" (rad/s),
        (m, n), and, when ``masked``, "mask" (B,) bool to reset only some envs. Returns
        (observations (B, m, dim), the sorted keys it ignored). Every front resets through
        this, so they accept and flag the same options (PettingZoo's API test passes unknown ones)."""
        options = dict(options or {})
        mask = self._check_mask(options.pop("mask")) if masked and "mask" in options else None
        obs = self.reset(mask=mask, seed=seed, q=options.pop("q", None), qd=options.pop("qd", None))
        return obs, sorted(options)

    def _check_mask(self, mask: Any) -> BoolArray:
        mask = np.asarray(mask)
        if mask.dtype != np.bool_:  # [0, 2] would silently mean "env 1 only"
            raise TypeError(
                f"reset mask must be booleans of shape ({self.num_envs},), got dtype {mask.dtype}; "
                "to reset envs by index, pass a boolean mask with True at those indices"
            )
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset mask must have shape ({self.num_envs},), got {mask.shape}")
        return mask

    def restart_done(self, res: StepResult) -> tuple[FloatArray, FloatArray | None]:
        """Autoreset after the step ``res``: (the observations to act on next, in which the
        envs whose episode ended start a new one, and the batch's state (B, state_dim)
        before that reset, or None when no episode ended). ``res.obs`` keeps the final
        observations."""
        done = res.terminated | res.truncated
        if not done.any():
            return res.obs, None
        final_state = self.state()
        # only the new episodes are observed: the others' observations are the step's
        current = self._recycler.empty(res.obs.shape, res.obs.dtype)
        np.copyto(current, res.obs)
        return self.reset(mask=done, current=current), final_state

    def _check_state(self, name: str, value: FloatArray) -> FloatArray:
        # beyond the divergence bounds the first observation would leave its Box
        bound, unit = (self.position_bound, "rad") if name == "q" else (self.scenario.speed_bound, "rad/s")
        arr = validation.real_array(value, (self.m, self.n), f"initial {name}", "followers, joints", unit)
        if np.abs(arr).max(initial=0.0) > bound:
            raise ValueError(
                f"initial {name} reaches |{name}| = {np.abs(arr).max():g} {unit}, beyond the bound "
                f"{bound:g} {unit} where an episode counts as diverged: give a state within it"
            )
        return arr

    # ------------------------------------------------------------------ step

    def check_action(self, tau: FloatArray) -> FloatArray:
        """Validate a torque batch (B, m, n); raise a clear error before touching state."""
        shape = (self.num_envs, self.m, self.n)
        tau = validation.real_array(tau, shape, "torque batch", "envs, followers, joints", "N·m")
        return np.ascontiguousarray(tau)  # the kernels' one array type

    def step(self, tau: FloatArray) -> StepResult:
        """Apply torques (B, m, n) in N·m for one control period and return the result."""
        return self.step_checked(self.check_action(tau))

    def step_checked(self, tau: FloatArray) -> StepResult:
        """:meth:`step` for torques the caller has validated as :meth:`check_action` does
        (float64, (B, m, n), finite): a front that checks its actions itself calls this,
        so nothing is checked twice. Unchecked torques here corrupt the state.

        The one step sequence; each stage is the plan's binding for this core."""
        plan, sim = self.plan, self.sim
        q_applied = sim.q  # the state τ is applied in (the advance replaces the arrays)
        if plan.fused is not None:  # the stages below in one call, diverged envs sanitised
            leader = plan.leader(sim.steps + 1)
            applied, clipped, diverged, terms, obs = plan.fused(tau, leader)
        else:
            applied, clipped, diverged = plan.advance(tau)
        steps = sim.steps
        steps += 1
        sim.t = steps * self.scenario.dt  # no accumulated round-off in t
        any_diverged = np.count_nonzero(diverged) > 0  # 5x cheaper than .any() on a few envs
        truncated = steps >= self._max_steps
        obs_clipped = diverged.copy()  # a diverged state is sanitised to keep obs finite
        if any_diverged:
            truncated &= ~diverged
        if plan.fused is None:
            if any_diverged:
                self._sanitise(diverged)
            if sim.channel is not None:
                sim.channel.update(sim.q, sim.qd, steps, sim.rng)
                obs_clipped |= sim.channel.velocity_clipped
            leader = plan.leader(steps)
            graph = plan.graph(steps)
            terms = plan.rewards(q_applied, leader, applied, graph, diverged)
            obs = plan.observe(leader, graph)
        terms["divergence"] = self._divergence(diverged) if any_diverged else np.zeros(self._reward_shape)
        return StepResult(
            obs=obs,
            reward=total_reward(terms),
            reward_terms=terms,
            terminated=diverged,
            truncated=truncated,
            torque=applied,
            clipped=clipped,
            obs_clipped=obs_clipped,
            outside_limits=None if self.position_limits is None else self._outside_limits(),
        )

    def _divergence(self, diverged: BoolArray) -> FloatArray:
        """The divergence term (B, m): the charge on the envs that diverged this step."""
        divergence = np.zeros(self._reward_shape)
        steps_left = self._max_steps - self.sim.steps[diverged] + 1  # counting this step
        charge = self.scenario.reward.divergence_charge(steps_left, self._worst_cost)
        divergence[diverged] = charge[:, None]
        return divergence

    # ------------------------------------------------------------------ stages
    # Each stage below runs as one numba kernel when the backend is "numba" and as
    # numpy array operations otherwise; both compute the same numbers. _bind_* picks
    # the binding once per core.

    def _bind_advance(self) -> tuple[Any, str]:
        """The advance stage: clip τ, add external torques, integrate one control period
        and check divergence, as one compiled pass where the model allows it."""
        sc = self.scenario
        disturbances = sc.disturbances
        if self._model_advance is not None:  # a model's own compiled step (sync_env.planar_arm)
            own = self._model_advance

            def model_kernel(tau: FloatArray) -> tuple[FloatArray, BoolArray, BoolArray]:
                return self._kernel_advance(own, _plain(tau), self._external(tau), self._params())

            return model_kernel, "model kernel"
        if self.kernels is not None and self._fused_rk4:  # the two-link arm, fused clip-RK4-check
            k = self.kernels
            single, threaded = k.advance_two_link, k.advance_two_link_threaded
            fixed = _plain(self.sim.plant_params[None]) if self.sim.plant_params.ndim == 2 else None

            def fused_kernel(tau: FloatArray) -> tuple[FloatArray, BoolArray, BoolArray]:
                kernel = threaded if self._threaded and k.threads() > 1 else single
                external = self._external(tau) if disturbances else None
                params = fixed if fixed is not None else _plain(self.sim.plant_params)
                return self._kernel_advance(kernel, tau, external, params)

            return fused_kernel, "fused two-link kernel"
        return self._advance_numpy, "numpy RK4"

    def _params(self) -> FloatArray:
        """The plant parameters as the kernels take them, (1 or B, m, P)."""
        params = self.sim.plant_params
        return _plain(params if params.ndim == 3 else params[None])

    def _external(self, tau: FloatArray) -> FloatArray | None:
        """External torques (B, m, n) N·m at this step, or None without disturbances."""
        sc = self.scenario
        if not sc.disturbances:
            return None
        return disturbance_torque(sc.disturbances, self.sim.steps, sc.dt, tau.shape, self.sim.rng)

    def _advance(self, tau: FloatArray) -> tuple[FloatArray, BoolArray, BoolArray]:
        """The advance stage as bound (``sync-env bench`` times it alone)."""
        return self.plan.advance(tau)

    def _advance_numpy(self, tau: FloatArray) -> tuple[FloatArray, BoolArray, BoolArray]:
        """Clip τ (B, m, n), add the external torques, integrate one control period (the
        state becomes new arrays) and check divergence. Returns (applied torque N·m,
        clipped (B, m), diverged (B,))."""
        sc, sim = self.scenario, self.sim
        external = self._external(tau)
        applied, clipped = self._clip(tau)
        plant_tau = applied if external is None else applied + external
        with np.errstate(all="ignore"):  # a diverging state is reported, not warned about
            sim.q, sim.qd = rk4_zoh(
                self.plant_model, sim.q, sim.qd, plant_tau, sim.plant_params, sc.dt, sc.substeps
            )
        return applied, clipped, self._diverged()

    def _kernel_advance(
        self, advance: Any, tau: FloatArray, external: FloatArray | None, params: FloatArray
    ) -> tuple[FloatArray, BoolArray, BoolArray]:
        """One call of a compiled advance kernel (see :func:`sync_env.kernels.advance_two_link`)
        on torques τ (B, m, n) N·m, external torques or None and params (1 or B, m, P); the
        state becomes the kernel's new arrays. Returns (applied, clipped, diverged)."""
        sim = self.sim
        q, qd, applied, clipped, diverged = self._advance_outputs()
        limit, h, substeps, speed_bound, position_bound = self._advance_constants
        advance(
            _plain(sim.q), _plain(sim.qd), tau, external, limit, params, h, substeps, speed_bound,
            position_bound, q, qd, applied, clipped, diverged, self._friction,
        )  # fmt: skip
        sim.q, sim.qd = q, qd
        return applied, clipped, diverged

    def _advance_outputs(self) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray, BoolArray]:
        """Arrays for a compiled advance to write: new q, q̇ and the applied τ (B, m, n),
        clipped (B, m) and diverged (B,)."""
        shape, empty = self.sim.q.shape, self._recycler.empty
        flags = empty(shape[:2], dtype=bool), empty(shape[:1], dtype=bool)
        return empty(shape), empty(shape), empty(shape), *flags

    def _clip(self, tau: FloatArray) -> tuple[FloatArray, BoolArray]:
        """(applied torque (B, m, n) N·m, clipped (B, m)) under the per-joint torque limits."""
        if self.torque_limit is None:
            return tau, np.zeros((self.num_envs, self.m), dtype=bool)
        applied = np.clip(tau, -self.torque_limit, self.torque_limit)
        return applied, np.any(applied != tau, axis=-1)

    def _rewards(
        self,
        q_applied: FloatArray,
        q0: FloatArray,
        applied: FloatArray,
        weight: FloatArray | None,
        diverged: BoolArray,
    ) -> tuple[dict[str, FloatArray], FloatArray]:
        """The rewards stage alone at the current state (``sync-env bench`` times it):
        (terms, each (B, m), and their total (B, m)) for the torque ``applied`` held from
        ``q_applied``."""
        steps = self.sim.steps
        leader = self.plan.leader(steps)
        leader = (q0, leader[1], leader[2])
        terms = self.plan.rewards(q_applied, leader, applied, self.plan.graph(steps), diverged)
        terms["divergence"] = self._divergence(diverged)
        return terms, total_reward(terms)

    def arcs_now(self, envs: IntArray | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(arc weights (·, A), degree (·, m), neighbour count (·, m)) of the graph in
        force, with a leading axis of 1 for a fixed graph, else B (or k, of envs ``envs``)."""
        arcs = self.arcs
        if self.topology is None:
            return arcs.weights, arcs.degree, arcs.count
        g = self.topology.active(self.sim.steps if envs is None else self.sim.steps[envs])
        return arcs.weights[g], arcs.degree[g], arcs.count[g]

    _arcs_now = arcs_now

    def sync_sums(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(Σ_j a_ij ‖q_i − q_j‖² (B, m) rad², Σ_j a_ij (·, m)) of positions q (B, m, n)
        over the arcs of the graph in force (the aggregated mode's sync term, O(m + E))."""
        arc_weight, degree, _count = self.arcs_now()
        return neighbour_sums.sync_sums(q, self.arcs, arc_weight), degree

    def _outside_limits(self) -> BoolArray:
        """(B, m): some joint of the follower outside the scenario's position limits."""
        low, high = self.position_limits
        return np.any((self.q < low) | (self.q > high), axis=-1)

    def _diverged(self) -> BoolArray:
        """(B,): some |q| over the position bound, |q̇| over speed_bound, or a non-finite state."""
        speed = np.abs(self.qd).max(axis=(1, 2))
        angle = np.abs(self.q).max(axis=(1, 2))
        finite = np.isfinite(angle) & np.isfinite(speed)
        return ~finite | (speed > self.scenario.speed_bound) | (angle > self.position_bound)

    def _sanitise(self, envs: BoolArray) -> None:
        """Make a diverged env's state finite and inside the speed bound so that its
        terminal observation and reward are finite; the episode is over anyway."""
        bound = self.scenario.speed_bound
        limit = self.position_bound
        self.q[envs] = np.clip(np.nan_to_num(self.q[envs], nan=0.0), -limit, limit)
        self.qd[envs] = np.clip(np.nan_to_num(self.qd[envs], nan=0.0), -bound, bound)

    # ------------------------------------------------------------------ views

    def leader(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q0, q̇0, q̈0) at each env's current time, each (B, n)."""
        return self._leader_rows(self.sim.steps)

    def _leader_rows(self, steps: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The leader stage: (q0, q̇0, q̈0) at step counts ``steps`` (B,), from the table
        of the episode's control instants (evaluated past its end, e.g. a poked count)."""
        table = self.tables.leader_table
        rows = None
        if table is not None:
            try:  # cheaper than checking steps.max() first
                rows = table.take(steps, axis=0)  # (B, 3, n)
            except IndexError:
                pass
        if rows is None:
            rows = np.stack(self.scenario.leader.evaluate(steps * self.scenario.dt), axis=1)
        return rows[:, 0], rows[:, 1], rows[:, 2]

    def observe(self, envs: IntArray | None = None) -> FloatArray:
        """Observations of every agent at the current state, (B, m, dim); with ``envs``
        (k,) env indices, only those envs', (k, m, dim)."""
        if envs is None:
            return self.plan.observe(self.leader(), self._graph_now())
        steps = self.sim.steps[envs]
        return self.plan.observe(self._leader_rows(steps), self.plan.graph(steps), envs)

    def _observe(
        self,
        leader: tuple[FloatArray, FloatArray, FloatArray],
        graph: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    ) -> FloatArray:
        """The observations stage as bound (``sync-env bench`` times it alone)."""
        return self.plan.observe(leader, graph)

    def _bind_observe(self) -> tuple[Any, str]:
        """The observations stage: the compiled kernel on the fixed graph's bound
        arguments when there is no channel, else the general padded or aggregated form."""
        if self._aggregated:
            return self._observe_aggregated, f"aggregated ({self.backend})"
        if self.sim.channel is None and self.kernels is not None and self.topology is None:
            kernel, index = self._observation_kernel, self.nbr_index
            weight, mask, gain, lmask = self.fixed_graph
            shape, dtype = self._obs_shape, self.obs_dtype

            features = self._features  # numpy features or the task's entries: the general fill
            if self._feature_kernel is not None and not self._entries and self.layout.features:
                # the compiled features fused into the observation call (one hand-off when threaded)
                kernel, features = self._observations_and_features, None

            def padded_kernel(leader: Any, graph: Any, envs: IntArray | None = None) -> FloatArray:
                sim = self.sim
                if envs is None:
                    q, qd, out = sim.q, sim.qd, self._recycler.empty(shape, dtype)
                else:
                    q, qd, out = sim.q[envs], sim.qd[envs], np.empty((len(envs), *shape[1:]), dtype=dtype)
                run = kernel if envs is None else _serial(kernel)
                run(q, qd, index, mask, *leader, lmask, gain, weight, out)
                if features is not None:
                    features(out, envs)
                return out

            return padded_kernel, "padded kernel, fixed graph"
        return self._observe_padded, f"padded ({self.backend})"

    def _bind_fused(self, rewards: RewardStage) -> Any:
        """The step's kernels as one call (see :meth:`sync_env.kernels.Kernels.step_chain`)
        where every stage is a compiled two-link kernel on the fixed graph and the batch
        is large enough to be offered threads; else None (the stages run one by one)."""
        k = self.kernels
        compiled_features = not self.layout.features or self._feature_kernel is not None
        if not (
            k is not None
            and self.threaded_agents
            and self._fused_rk4
            and self._model_advance is None
            and not self._aggregated
            and self.sim.channel is None
            and self.topology is None
            and not self._entries
            and compiled_features
            and getattr(rewards, "arguments", None) is not None
        ):
            return None
        reward_kernel = _serial(rewards.kernel)
        reward_kernel = getattr(reward_kernel, "serial", reward_kernel)  # the chain slices its out itself
        features = _serial(self._feature_kernel) if self.layout.features else None
        chain = k.step_chain(reward_kernel, _serial(self._observation_kernel), features, threaded=True)
        envs = np.arange(self.num_envs)
        ack = np.zeros(2, dtype=np.int64)  # what a serial call acknowledges to: no one
        graph, index = self.fixed_graph, self.nbr_index
        weight, mask, gain, lmask = graph
        limit, h, substeps, speed_bound, position_bound = self._advance_constants
        disturbances = self.scenario.disturbances
        B, m = self.num_envs, self.m

        def fused(tau: FloatArray, leader: Any) -> tuple[Any, ...]:
            sim = self.sim
            q0, qd0 = _plain(sim.q), _plain(sim.qd)
            q, qd, applied, clipped, diverged = self._advance_outputs()
            terms, obs = np.empty((3, B, m)), self._recycler.empty(self._obs_shape, self.obs_dtype)
            external = self._external(tau) if disturbances else None
            chain(
                envs, ack, q0, qd0, tau, external, limit, self._params(), h, substeps, speed_bound,
                position_bound, q, qd, applied, clipped, diverged, self._friction,
                *rewards.arguments(q, q0, leader, applied, graph, terms),
                index, mask, *leader, lmask, gain, weight, obs,
            )  # fmt: skip
            sim.q, sim.qd = q, qd
            return applied, clipped, diverged, rewards.terms(terms), obs

        return fused

    def _observe_padded(
        self,
        leader: tuple[FloatArray, FloatArray, FloatArray],
        graph: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
        envs: IntArray | None = None,
    ) -> FloatArray:
        """Observations (B, m, dim) of the padded layout, of the true state or of what
        each follower received when there is a channel (of envs ``envs`` only: (k, m, dim))."""
        weight, mask, gain, lmask = graph
        ch = self.channel
        rows = _rows(envs)
        q, qd = rows(self.q), rows(self.qd)
        out = self._obs_out(envs)  # written once, in the output dtype
        if ch is None and self.kernels is not None:  # a switching topology: each env's graph
            kernel = self._observation_kernel if envs is None else _serial(self._observation_kernel)
            kernel(q, qd, self.nbr_index, mask, *leader, lmask, gain, weight, out)
            return self._features(out, envs)
        if ch is None:
            own_q, own_qd, stale = q, qd, None
            # np.take: 6x faster than q[:, nbr_index], same values
            nbr_q, nbr_qd = np.take(q, self.nbr_index, axis=1), np.take(qd, self.nbr_index, axis=1)
        else:  # what the followers measure and receive (noisy, late, held)
            own_q, own_qd, nbr_q, nbr_qd = rows(ch.own_q), rows(ch.own_qd), rows(ch.nbr_q), rows(ch.nbr_qd)
            leader = leader if ch.leader is None else tuple(rows(x) for x in ch.leader)
            stale = None
            if ch.nbr_stale is not None:
                stale = (rows(ch.leader_stale) * lmask.max(-1), rows(ch.nbr_stale) * mask)
        nbr_mask = mask[..., None] if mask.ndim == 3 else mask[None, :, :, None]  # padding slots read zeros
        build_observations(
            self.layout,
            own_q,
            own_qd,
            nbr_q * nbr_mask,
            nbr_qd * nbr_mask,
            leader,
            lmask,
            gain,
            weight,
            mask,
            out=out,
            stale=stale,
        )
        return self._features(out, envs)

    def _observe_aggregated(
        self,
        leader: tuple[FloatArray, FloatArray, FloatArray],
        graph: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
        envs: IntArray | None = None,
    ) -> FloatArray:
        """Observations (B, m, dim) of the aggregated layout: sums over the arcs of the
        true state, or over what each follower received when there is a channel (of envs
        ``envs`` only: (k, m, dim))."""
        weight, mask, gain, lmask = graph
        ch, arcs = self.channel, self.arcs
        rows = _rows(envs)
        q, qd = rows(self.q), rows(self.qd)
        arc_weight, degree, count = self._arcs_now(envs)
        out = self._obs_out(envs)
        if ch is None and self.kernels is not None:
            if self.topology is None:
                gain, lmask = self.fixed_graph[2], self.fixed_graph[3]
            self._observation_kernel(
                q,
                qd,
                arcs.indptr,
                arcs.indices,
                arc_weight,
                degree,
                count,
                *leader,
                lmask,
                gain,
                out,
            )
            return self._features(out, envs)
        stale = None
        if ch is None:
            own_q, own_qd = q, qd
            sums = neighbour_sums.neighbour_sums(q, qd, arcs, arc_weight)
        else:  # what the followers measure and receive (noisy, late, held), slot by slot
            own_q, own_qd = rows(ch.own_q), rows(ch.own_qd)
            leader = leader if ch.leader is None else tuple(rows(x) for x in ch.leader)
            sums = neighbour_sums.received_sums(rows(ch.nbr_q), rows(ch.nbr_qd), weight, mask)
            if ch.nbr_stale is not None:  # a stale packet counts where the link is in force
                stale = (rows(ch.leader_stale) * lmask.max(-1), (rows(ch.nbr_stale) * mask).sum(-1))
        build_aggregated_observations(
            self.layout, own_q, own_qd, (*sums, degree, count), leader, lmask, gain, out=out, stale=stale
        )
        return self._features(out, envs)

    def _obs_out(self, envs: IntArray | None) -> FloatArray:
        """An uninitialised observation array of envs ``envs`` (all when None): (k or B, m, dim)."""
        if envs is None:
            return self._recycler.empty(self._obs_shape, self.obs_dtype)
        return np.empty((len(envs), *self._obs_shape[1:]), dtype=self.obs_dtype)

    def _features(self, out: FloatArray, envs: IntArray | None = None) -> FloatArray:
        """``out`` (B, m, dim), or (k, m, dim) of envs ``envs``, with its learning-feature
        fields and the task's entries filled."""
        if self.layout.features:
            if self._feature_kernel is None:
                write_features(self.layout, out)
            else:
                (self._feature_kernel if envs is None else _serial(self._feature_kernel))(out)
        if self._entries:
            for where, value in self._entries:
                value = value if isinstance(value, np.ndarray) else value(self)
                out[..., where] = value if envs is None or value.ndim < 3 else value[envs]
        return out

    def _fixed_graph_stage(self, steps: FloatArray) -> tuple[Any, Any, FloatArray, FloatArray]:
        """The graph stage of a fixed graph: the same (weight, mask, pinning, leader mask) at every step."""
        return self.nbr_weight, self.nbr_mask, self.pinning, self.leader_mask

    def graph_now(self) -> tuple[FloatArray | None, FloatArray | None, FloatArray, FloatArray]:
        """The graph in force at each env's current time (see :meth:`_graph_at`)."""
        return self._graph_at(self.sim.steps)

    _graph_now = graph_now

    def _graph_at(
        self, steps: FloatArray
    ) -> tuple[FloatArray | None, FloatArray | None, FloatArray, FloatArray]:
        """(weight, mask, pinning, leader mask) of the graph active at each env's time:
        (B, m, K), (B, m, K), (B, m), (B, m, 3) under a switching topology, else the
        fixed graph's (m, K), (m, K), (m,), (m, 3). Weight and mask are None when there
        are no slots (the aggregated mode without a channel: see :meth:`_arcs_now`)."""
        topo = self.topology
        if topo is None:
            return self.nbr_weight, self.nbr_mask, self.pinning, self.leader_mask
        g = topo.active(steps)
        if self.nbr_index is None:
            return None, None, topo.pinning[g], self.tables.leader_masks[g]
        return topo.weight[g], topo.mask[g], topo.pinning[g], self.tables.leader_masks[g]

    @property
    def state_dim(self) -> int:
        return 2 * self.m * self.n + 3 * self.n + 1

    def state(self) -> FloatArray:
        """Global state for centralised critics, (B, state_dim), in the observation dtype:
        [q (m·n) rad, q̇ (m·n) rad/s, q0, q̇0, q̈0 (3n), t (1) s]."""
        B, mn, n = self.num_envs, self.m * self.n, self.n
        out = self._recycler.empty((B, self.state_dim), self.obs_dtype)  # each part cast once, in place
        out[:, :mn] = self.q.reshape(B, mn)
        out[:, mn : 2 * mn] = self.qd.reshape(B, mn)
        for j, part in enumerate(self.leader()):
            out[:, 2 * mn + j * n : 2 * mn + (j + 1) * n] = part
        out[:, -1] = self.t
        return out

    def state_bounds(self) -> tuple[FloatArray, FloatArray]:
        """(low, high) of :meth:`state`, each (state_dim,): the observation's bounds for
        the joints and the leader, [0, horizon] for t."""
        mn, n = self.m * self.n, self.n
        high = np.concatenate(
            [
                np.full(mn, self.position_bound),
                np.full(mn, float(self.scenario.speed_bound)),
                np.repeat(np.asarray(self.leader_bound), n),
                [self.scenario.max_steps * self.scenario.dt],
            ]
        )
        low = -high
        low[-1] = 0.0
        return low, high

    def energy(self) -> FloatArray:
        """Each follower's total mechanical energy, (B, m), J."""
        return self.model.energy(self.q, self.qd, self.plant_params)


def _serial(kernel: Any) -> Any:
    """The one-thread call of a kernel (a few envs' rows: threads would not pay, and a
    :class:`sync_env.kernels.ThreadChoice` would time each row count as a workload)."""
    return getattr(kernel, "serial", kernel)


def _rows(envs: IntArray | None) -> Any:
    """arr -> its rows ``envs`` along the env axis (arr itself when ``envs`` is None)."""
    return (lambda arr: arr) if envs is None else (lambda arr: arr[envs])


def warm_up_kernels() -> float:
    """Compile (or load from the disk cache) the kernels on exactly the argument types
    the core passes, by stepping small cores: the paper preset for each observation
    dtype (the fused step), once with an external torque and once with friction (the
    advance kernel's variants), and the threaded advance kernel on the same arguments;
    then the default paper core at the batch from which it runs its step as one chained
    call (:meth:`SyncCore._bind_fused`). Returns the seconds it took (0.0 without the JIT)."""
    if kernels.load() is None:
        return 0.0
    start = time.perf_counter()
    scenarios = [
        (make_scenario("paper"), np.float32),
        (make_scenario("paper"), np.float64),
        (make_scenario("paper", disturbances=(StepDisturbance(),)), np.float32),
        (make_scenario("paper", friction=ViscousFriction((0.1,))), np.float32),
    ]
    for scenario, dtype in scenarios:
        core = SyncCore(scenario, num_envs=1, obs_dtype=dtype)
        core.reset()
        core.step(np.zeros((1, core.m, core.n)))
        core._threaded = True  # the same step through the threaded kernel
        core.step(np.zeros((1, core.m, core.n)))
    scenario = make_scenario("paper")
    m = scenario.graph.num_followers
    core = SyncCore(scenario, num_envs=-(-kernels.PARALLEL_MIN_AGENTS // m))
    core.reset()
    core.step(np.zeros((core.num_envs, core.m, core.n)))
    return time.perf_counter() - start
