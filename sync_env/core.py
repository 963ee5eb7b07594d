"""The one batched simulator core that every front end drives.

:class:`SyncCore` owns the state of ``num_envs`` independent networks, shape
(B, m, n), and does everything batched: reset through a mask, torque clipping, RK4
under a zero-order hold, observations, rewards and episode ends. The PettingZoo
ParallelEnv is this core with B = 1; the vector env and the SB3 adapter are thin
fronts over it too. There is no second copy of the dynamics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sync_env.channel import make_channel
from sync_env.integrator import rk4_zoh
from sync_env.observation import ObservationLayout, build_observations
from sync_env.perturbations import FrictionModel, disturbance_torque
from sync_env.reward import reward_terms, total_reward
from sync_env.scenario import Scenario
from sync_env.topology import Topology

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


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
    obs_clipped: BoolArray  # (B,): a diverged state was sanitised to keep obs finite


def observation_bounds(scenario: Scenario) -> tuple[float, tuple[float, float, float]]:
    """(position bound in rad, leader bounds (rad, rad/s, rad/s²)) for the observation box.

    A follower that stays under ``speed_bound`` cannot leave
    max|q(0)| + speed_bound·horizon, so that is the position bound (crossing it counts
    as divergence too). The leader's bounds are its largest values over the control
    instants of one episode, plus a margin for round-off.
    """
    init = scenario.initial
    start = max(float(np.abs(init.q).max()), 0.0) + init.q_spread
    position = start + scenario.speed_bound * scenario.horizon + 1.0
    t = np.arange(scenario.max_steps + 1) * scenario.dt
    leader = [float(np.abs(x).max()) for x in scenario.leader.evaluate(t)]
    return position, (1.01 * leader[0] + 1e-6, 1.01 * leader[1] + 1e-6, 1.01 * leader[2] + 1e-6)


def leader_mask(scenario: Scenario, pinning: FloatArray | None = None) -> FloatArray:
    """(m, 3): which of (q0, q̇0, q̈0) each follower receives (under pinning gains
    ``pinning``, default the scenario graph's)."""
    b = scenario.graph.pinning if pinning is None else pinning
    bc = scenario.broadcast
    position = {"pinned": b > 0, "all": np.ones_like(b, bool), "none": np.zeros_like(b, bool)}
    mask = np.stack(
        [position[bc.position], np.full(b.shape, bc.velocity), np.full(b.shape, bc.acceleration)],
        axis=-1,
    ).astype(float)
    mask.setflags(write=False)
    return mask


def topology(scenario: Scenario) -> Topology | None:
    """The scenario's switching topology in slot form, or None for a fixed graph."""
    return None if scenario.topology is None else Topology(scenario.graph, scenario.topology, scenario.dt)


def neighbour_slots(scenario: Scenario) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    """(index, weight, mask), each (m, K): the observation's neighbour slots (those of
    every graph the scenario uses) with the initial graph's weights and mask."""
    topo = topology(scenario)
    if topo is None:
        return scenario.graph.padded_neighbours
    return topo.nbr_index, topo.weight[0], topo.mask[0]


def observation_layout(scenario: Scenario) -> ObservationLayout:
    """The scenario's observation layout (stale flags only when packet loss is on)."""
    index, _, _ = neighbour_slots(scenario)
    return ObservationLayout(scenario.n_dof, index.shape[1], stale_flags=scenario.loss.enabled)


class SyncCore:
    """Batched state and step of ``num_envs`` copies of one scenario.

    Args:
        scenario: the experiment.
        num_envs: B, how many independent networks step together.
        obs_dtype: dtype of the observations (float32 default); physics is float64.
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1, obs_dtype: type = np.float32) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if np.dtype(obs_dtype) not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise ValueError(f"obs_dtype must be float32 or float64, got {obs_dtype!r}")
        self.scenario = scenario
        self.num_envs = B = int(num_envs)
        self.model = scenario.model
        self.m, self.n = m, n = scenario.num_followers, scenario.n_dof
        self.obs_dtype = np.dtype(obs_dtype)
        self.plant_params = scenario.plant_params  # (m, P); broadcasts against (B, m)
        if scenario.mismatch.random:  # redrawn per env at every reset
            self.plant_params = np.broadcast_to(self.plant_params, (B, *self.plant_params.shape)).copy()
        # the plant's dynamics: the model, plus joint friction when that option is on
        friction = scenario.friction
        self.plant_model = FrictionModel(self.model, friction.coefficient) if friction.enabled else self.model
        self.nbr_index, self.nbr_weight, self.nbr_mask = neighbour_slots(scenario)
        self.pinning = scenario.graph.pinning
        self.leader_mask = leader_mask(scenario)
        self.layout = observation_layout(scenario)
        self.topology = topology(scenario)
        if self.topology is not None:
            self._leader_masks = np.stack([leader_mask(scenario, b) for b in self.topology.pinning])
        self.channel = make_channel(scenario, B, self.nbr_index)  # None: perfect communication
        self.q_centre, self.qd_centre = scenario.initial.centres(m, n)
        self.torque_limit = scenario.torque_limit
        self.position_bound, self.leader_bound = observation_bounds(scenario)
        self.q = np.zeros((B, m, n))
        self.qd = np.zeros((B, m, n))
        self.t = np.zeros(B)  # [s]
        self.steps = np.zeros(B, dtype=np.int64)
        self.rng = np.random.default_rng()
        self._obs = np.zeros((B, m, self.layout.dim))

    # ------------------------------------------------------------------ reset

    def seed(self, seed: int | None) -> None:
        """Re-seed the core's generator (the only source of randomness)."""
        self.rng = np.random.default_rng(seed)

    def reset(
        self,
        mask: BoolArray | None = None,
        seed: int | None = None,
        q: FloatArray | None = None,
        qd: FloatArray | None = None,
    ) -> FloatArray:
        """Reset the envs where ``mask`` (B,) is True (all if None); return all observations.

        ``q`` (rad) and ``qd`` (rad/s), of shape (m, n), replace the scenario's initial
        state for the envs being reset (the seeded spread is then not applied to them).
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
        return self.observe()

    def _check_state(self, name: str, value: FloatArray) -> FloatArray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.m, self.n) or not np.all(np.isfinite(arr)):
            raise ValueError(
                f"initial {name} must be a finite array of shape ({self.m}, {self.n}) "
                f"(followers, joints), got shape {arr.shape}"
            )
        # beyond the divergence bounds the first observation would leave its Box
        bound, unit = (self.position_bound, "rad") if name == "q" else (self.scenario.speed_bound, "rad/s")
        if np.abs(arr).max(initial=0.0) > bound:
            raise ValueError(
                f"initial {name} reaches |{name}| = {np.abs(arr).max():g} {unit}, beyond the bound "
                f"{bound:g} {unit} where an episode counts as diverged: give a state within it"
            )
        return arr

    # ------------------------------------------------------------------ step

    def check_action(self, tau: FloatArray) -> FloatArray:
        """Validate a torque batch (B, m, n); raise a clear error before touching state."""
        tau = np.asarray(tau)
        expected = (self.num_envs, self.m, self.n)
        if tau.shape != expected:
            raise ValueError(
                f"torque batch must have shape {expected} (envs, followers, joints), got {tau.shape}"
            )
        if not np.issubdtype(tau.dtype, np.number) or np.issubdtype(tau.dtype, np.complexfloating):
            raise TypeError(f"torques must be real numbers, got dtype {tau.dtype}")
        if not np.all(np.isfinite(tau)):
            bad = np.argwhere(~np.isfinite(tau))[0]
            raise ValueError(
                f"torque is not finite at (env, follower, joint) = {tuple(int(x) for x in bad)}: "
                "actions must be finite numbers in N·m"
            )
        return tau.astype(np.float64, copy=False)

    def step(self, tau: FloatArray) -> StepResult:
        """Apply torques (B, m, n) in N·m for one control period and return the result."""
        tau = self.check_action(tau)
        if self.torque_limit is not None:
            applied = np.clip(tau, -self.torque_limit, self.torque_limit)
            clipped = np.any(applied != tau, axis=-1)
        else:
            applied, clipped = tau, np.zeros((self.num_envs, self.m), dtype=bool)
        sc = self.scenario
        plant_tau = applied
        if sc.disturbances:  # external torques add to the (clipped) actuator torque
            plant_tau = applied + disturbance_torque(sc.disturbances, self.steps, sc.dt, tau.shape, self.rng)
        with np.errstate(all="ignore"):  # a diverging state is reported, not warned about
            self.q, self.qd = rk4_zoh(
                self.plant_model, self.q, self.qd, plant_tau, self.plant_params, sc.dt, sc.substeps
            )
        self.steps += 1
        self.t = self.steps * sc.dt  # no accumulated round-off in t
        diverged = self._diverged()
        obs_clipped = diverged.copy()
        if diverged.any():
            self._sanitise(diverged)
        if self.channel is not None:
            self.channel.update(self.q, self.qd, self.steps, self.rng)
        q0, _, _ = leader = sc.leader.evaluate(self.t)
        weight = self.nbr_weight if self.topology is None else self._graph_now()[0]
        terms = reward_terms(sc.reward, self.q, q0, applied, self.nbr_index, weight)
        return StepResult(
            obs=self._observe(leader),
            reward=total_reward(terms),
            reward_terms=terms,
            terminated=diverged,
            truncated=(self.steps >= sc.max_steps) & ~diverged,
            torque=applied,
            clipped=clipped,
            obs_clipped=obs_clipped,
        )

    def _diverged(self) -> BoolArray:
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
        return self.scenario.leader.evaluate(self.t)

    def observe(self) -> FloatArray:
        """Observations of every agent at the current state, (B, m, dim)."""
        return self._observe(self.leader())

    def _observe(self, leader: tuple[FloatArray, FloatArray, FloatArray]) -> FloatArray:
        weight, mask, gain, lmask = self.nbr_weight, self.nbr_mask, self.pinning, self.leader_mask
        if self.topology is not None:
            weight, mask, gain, lmask = self._graph_now()
        ch = self.channel
        if ch is None:
            own_q, own_qd, stale = self.q, self.qd, None
            nbr_q, nbr_qd = self.q[:, self.nbr_index], self.qd[:, self.nbr_index]
        else:  # what the followers measure and receive (noisy, late, held)
            own_q, own_qd, nbr_q, nbr_qd = ch.own_q, ch.own_qd, ch.nbr_q, ch.nbr_qd
            leader = leader if ch.leader is None else ch.leader
            stale = None if ch.nbr_stale is None else (ch.leader_stale * lmask.max(-1), ch.nbr_stale * mask)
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
            out=self._obs,
            stale=stale,
        )
        return self._obs.astype(self.obs_dtype)

    def _graph_now(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(weight (B, m, K), mask (B, m, K), pinning (B, m), leader mask (B, m, 3)) of
        the graph active at each env's time, under a switching topology."""
        topo = self.topology
        g = topo.active(self.steps)
        return topo.weight[g], topo.mask[g], topo.pinning[g], self._leader_masks[g]

    @property
    def state_dim(self) -> int:
        return 2 * self.m * self.n + 3 * self.n + 1

    def state(self) -> FloatArray:
        """Global state for centralised critics, (B, state_dim), float64:
        [q (m·n) rad, q̇ (m·n) rad/s, q0, q̇0, q̈0 (3n), t (1) s]."""
        q0, qd0, qdd0 = self.leader()
        B = self.num_envs
        return np.concatenate(
            [self.q.reshape(B, -1), self.qd.reshape(B, -1), q0, qd0, qdd0, self.t[:, None]], axis=1
        )

    def energy(self) -> FloatArray:
        """Each follower's total mechanical energy, (B, m), J."""
        return self.model.energy(self.q, self.qd, self.plant_params)
