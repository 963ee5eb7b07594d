"""What the followers receive: measurement noise, communication delay and packet loss.

Three scenario options, each off by default, and the batched :class:`Channel` that
applies them in the core. With all three off the core never builds a channel and the
observations are exactly the true signals.

With an encoder (``MeasurementNoise.encoder_counts``) each follower first measures its
own state: its angles quantised to the encoder's step and its velocities estimated from
their differences (:class:`Encoder`); that measurement is what it observes of itself
and what it sends, and the Gaussian noise, delay and loss act on it as on the true state.

A *link* is one (receiver i, neighbour slot k) pair of the padded neighbour table,
plus one leader link per follower. Each control step every link carries one packet:
the sender's state, ``d`` steps old (delay), with the sender-side measurement noise
added; the packet is lost with probability ``p`` and the receiver then keeps the last
packet it got and sees a staleness flag (observation fields ``nbr_stale``,
``leader_stale``, present only when loss is on). The agent's own state is never
delayed or lost; it only carries its own measurement noise.

Everything is batched over (env, follower, slot): the delay is a ring buffer of the
last ``max_delay + 1`` true states per env, read with one gather; there is no Python
loop over agents or links.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sync_env.arrays import FloatArray, IntArray
from sync_env.leader import LeaderTrajectory
from sync_env.options import CommDelay, MeasurementNoise, PacketLoss
from sync_env.scenario import Scenario

Leader = tuple[FloatArray, FloatArray, FloatArray]


class Encoder:
    """Every follower's encoders: quantised angles and velocities estimated from them,
    for B envs (see :class:`sync_env.options.MeasurementNoise`).

    Attributes:
        q: the last quantised angles q̃, (B, m, n), rad.
        previous: the quantised angles one period before, (B, m, n), rad (the
            second-order difference's third point).
        qd: the velocity estimates v, (B, m, n), rad/s, clipped to ±speed_bound.
        clipped: (B,), some estimate was clipped at the last sample.
    """

    def __init__(
        self, noise: MeasurementNoise, shape: tuple[int, int, int], dt: float, speed_bound: float
    ) -> None:
        self.step = noise.resolution  # rad per count
        cutoff = noise.velocity_cutoff
        self.decay = 0.0 if cutoff is None else float(np.exp(-2.0 * np.pi * cutoff * dt))
        self.order, self.dt, self.speed_bound = noise.velocity_order, dt, speed_bound
        self.q = np.zeros(shape)
        self.previous = np.zeros(shape)
        self.qd = np.zeros(shape)
        self.clipped = np.zeros(shape[0], dtype=bool)

    def quantise(self, q: FloatArray) -> FloatArray:
        """Angles (rad) rounded to the nearest count."""
        return np.round(q / self.step) * self.step

    def reset(self, idx: IntArray, q: FloatArray, qd: FloatArray) -> None:
        """Envs ``idx`` start from their true state q, q̇ (B, m, n): the estimate at the
        true velocity, as a drive that has been estimating before the episode."""
        self.q[idx] = self.quantise(q[idx])
        # the angle one period before, were the velocity held: the second-order difference
        # of the next sample then starts from the true velocity too
        self.previous[idx] = self.quantise(q[idx] - qd[idx] * self.dt)
        self.qd[idx] = np.clip(qd[idx], -self.speed_bound, self.speed_bound)
        self.clipped[idx] = False

    def update(self, q: FloatArray) -> None:
        """One control period later, with the true angles q (B, m, n)."""
        now = self.quantise(q)
        if self.order == 1:  # the mean velocity over the last period: it lags by dt/2
            rate = (now - self.q) / self.dt
        else:  # the slope at t_k of the parabola through the last three samples
            rate = (1.5 * now - 2.0 * self.q + 0.5 * self.previous) / self.dt
        self.previous = self.q
        v = self.decay * self.qd + (1.0 - self.decay) * rate if self.decay else rate
        self.qd = np.clip(v, -self.speed_bound, self.speed_bound)
        self.clipped = np.any(self.qd != v, axis=(1, 2))
        self.q = now


class Channel:
    """Per-env received signals of every follower, updated once per control step.

    Shapes: B envs, m followers, K neighbour slots, n joints. After :meth:`reset` or
    :meth:`update` the attributes hold what the followers observe:
    ``own_q``, ``own_qd`` (B, m, n); ``nbr_q``, ``nbr_qd`` (B, m, K, n) (padding slots
    hold the follower's own state: the core masks them); ``leader`` a (q0, q̇0, q̈0)
    triple of (B, m, n) arrays, or None when the leader link is perfect;
    ``nbr_stale`` (B, m, K) and ``leader_stale`` (B, m) as 0/1 floats, or None without
    loss.

    Args:
        noise, delay, loss: the options.
        num_envs: B.
        nbr_index: (m, K) neighbour of each slot.
        n_dof: n.
        leader: the leader trajectory (evaluated at delayed times).
        dt: control period, s.
        speed_bound: noisy velocities are clipped to ±this (rad/s) so observations
            stay inside the observation space.
    """

    def __init__(
        self,
        noise: MeasurementNoise,
        delay: CommDelay,
        loss: PacketLoss,
        num_envs: int,
        nbr_index: IntArray,
        n_dof: int,
        leader: LeaderTrajectory,
        dt: float,
        speed_bound: float,
    ) -> None:
        self.noise, self.delay, self.loss = noise, delay, loss
        self.nbr_index = nbr_index
        self.leader_traj, self.dt, self.speed_bound = leader, dt, speed_bound
        B, (m, K), n = num_envs, nbr_index.shape, n_dof
        self._all = np.arange(B)
        self.ring = delay.longest + 1  # R slots: the states of steps s−R+1 … s
        if delay.enabled:
            self.hist_q = np.zeros((B, self.ring, m, n))
            self.hist_qd = np.zeros((B, self.ring, m, n))
            self.nbr_delay = np.full((B, m, K), delay.steps, dtype=np.int64)  # [steps]
            self.leader_delay = np.full((B, m), delay.steps if delay.leader else 0, dtype=np.int64)
        self.own_q = np.zeros((B, m, n))
        self.own_qd = np.zeros((B, m, n))
        self.nbr_q = np.zeros((B, m, K, n))
        self.nbr_qd = np.zeros((B, m, K, n))
        self._leader_link = (delay.enabled and delay.leader) or (loss.enabled and loss.leader)
        self.leader: Leader | None = (
            (np.zeros((B, m, n)), np.zeros((B, m, n)), np.zeros((B, m, n))) if self._leader_link else None
        )
        self.nbr_stale = np.zeros((B, m, K)) if loss.enabled else None
        self.leader_stale = np.zeros((B, m)) if loss.enabled else None
        # (B,): some noisy velocity was clipped to ±speed_bound in the last update
        self.velocity_clipped = np.zeros(B, dtype=bool)
        self.encoder = Encoder(noise, (B, m, n), dt, speed_bound) if noise.encoder else None

    # ------------------------------------------------------------------ API

    def reset(self, idx: IntArray, q: FloatArray, qd: FloatArray, rng: np.random.Generator) -> None:
        """Start envs ``idx`` afresh from their state in ``q``, ``qd`` (B, m, n): the
        delay buffer is filled with it, new random delays are drawn, every link delivers."""
        if self.encoder is not None:  # what the followers measure is what they hold and send
            self.encoder.reset(idx, q, qd)
            q, qd = self.encoder.q, self.encoder.qd
        if self.delay.enabled:
            self.hist_q[idx] = q[idx][:, None]
            self.hist_qd[idx] = qd[idx][:, None]
            if self.delay.random:
                lo, hi = self.delay.steps, self.delay.max_steps + 1
                self.nbr_delay[idx] = rng.integers(lo, hi, size=self.nbr_delay[idx].shape)
                if self.delay.leader:
                    self.leader_delay[idx] = rng.integers(lo, hi, size=self.leader_delay[idx].shape)
        self._receive(idx, q, qd, np.zeros(len(idx), dtype=np.int64), rng, lossless=True)

    def update(self, q: FloatArray, qd: FloatArray, steps: IntArray, rng: np.random.Generator) -> None:
        """Send and receive one step's packets for every env; ``steps`` (B,) is the
        control step each env has just reached (its time is steps·dt)."""
        if self.encoder is not None:
            self.encoder.update(q)
            q, qd = self.encoder.q, self.encoder.qd
        if self.delay.enabled:
            slot = steps % self.ring
            self.hist_q[self._all, slot] = q
            self.hist_qd[self._all, slot] = qd
        self._receive(self._all, q, qd, steps, rng, lossless=False)

    # ------------------------------------------------------------------ internals

    def _receive(
        self,
        idx: IntArray,
        q: FloatArray,
        qd: FloatArray,
        steps: IntArray,
        rng: np.random.Generator,
        lossless: bool,
    ) -> None:
        nq, nqd = self._sent_neighbours(idx, q, qd, steps)
        lead = self._sent_leader(idx, steps) if self._leader_link else None
        noise = self.noise
        if noise.nbr_q > 0:
            nq = nq + rng.normal(0.0, noise.nbr_q, nq.shape)
        clipped = np.zeros(len(idx), dtype=bool) if self.encoder is None else self.encoder.clipped[idx]
        if noise.nbr_qd > 0:
            nqd, clipped_nbr = self._clip_speed(nqd + rng.normal(0.0, noise.nbr_qd, nqd.shape))
            clipped |= clipped_nbr
        if self.loss.enabled and not lossless:
            p = self.loss.probability
            got = rng.random(nq.shape[:3]) >= p  # (k, m, K)
            keep = ~got[..., None]
            nq = np.where(keep, self.nbr_q[idx], nq)
            nqd = np.where(keep, self.nbr_qd[idx], nqd)
            self.nbr_stale[idx] = keep[..., 0]
            if lead is not None:
                got_l = rng.random(nq.shape[:2]) >= p if self.loss.leader else np.ones(nq.shape[:2], bool)
                keep_l = ~got_l[..., None]
                lead = tuple(
                    np.where(keep_l, held[idx], new) for held, new in zip(self.leader, lead, strict=True)
                )
                self.leader_stale[idx] = keep_l[..., 0]
        elif self.loss.enabled:
            self.nbr_stale[idx] = 0.0
            self.leader_stale[idx] = 0.0
        self.nbr_q[idx], self.nbr_qd[idx] = nq, nqd
        if lead is not None:
            for held, new in zip(self.leader, lead, strict=True):
                held[idx] = new
        own_q, own_qd = q[idx], qd[idx]
        if noise.own_q > 0:
            own_q = own_q + rng.normal(0.0, noise.own_q, own_q.shape)
        if noise.own_qd > 0:
            own_qd, clipped_own = self._clip_speed(own_qd + rng.normal(0.0, noise.own_qd, own_qd.shape))
            clipped |= clipped_own
        self.own_q[idx], self.own_qd[idx] = own_q, own_qd
        self.velocity_clipped[idx] = clipped

    def _clip_speed(self, qd: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Noisy velocities (k, ...) clipped to ±speed_bound, and which envs (k,) were."""
        out = np.clip(qd, -self.speed_bound, self.speed_bound)
        return out, np.any(out != qd, axis=tuple(range(1, qd.ndim)))

    def _sent_neighbours(
        self, idx: IntArray, q: FloatArray, qd: FloatArray, steps: IntArray
    ) -> tuple[FloatArray, FloatArray]:
        """The neighbour states each link delivers now, (k, m, K, n): sent d steps ago."""
        if not self.delay.enabled:
            return q[idx][:, self.nbr_index], qd[idx][:, self.nbr_index]
        # steps − d < 0 lands on slots still holding the initial state (filled at reset)
        slot = (steps[:, None, None] - self.nbr_delay[idx]) % self.ring  # (k, m, K)
        env = idx[:, None, None]
        return self.hist_q[env, slot, self.nbr_index], self.hist_qd[env, slot, self.nbr_index]

    def _sent_leader(self, idx: IntArray, steps: IntArray) -> Leader:
        """(q0, q̇0, q̈0) each follower's leader link delivers now, each (k, m, n)."""
        k, m = len(idx), self.nbr_index.shape[0]
        if self.delay.enabled:
            sent = np.maximum(steps[:, None] - self.leader_delay[idx], 0)  # (k, m) [steps]
        else:
            sent = np.broadcast_to(steps[:, None], (k, m))
        values = self.leader_traj.evaluate((sent * self.dt).ravel())
        return tuple(v.reshape(k, m, -1) for v in values)  # type: ignore[return-value]


def make_channel(scenario: Scenario, num_envs: int, nbr_index: IntArray) -> Channel | None:
    """The scenario's channel, or None when noise, delay and loss are all off."""
    noise, delay, loss = scenario.noise, scenario.delay, scenario.loss
    if not (noise.enabled or delay.enabled or loss.enabled):
        return None
    return Channel(
        noise,
        delay,
        loss,
        num_envs,
        nbr_index,
        scenario.n_dof,
        scenario.leader,
        scenario.dt,
        scenario.speed_bound,
    )
