"""The scenario's option dataclasses that carry no runtime: plain, frozen, validated values.

- what the leader broadcasts (:class:`Broadcast`) and the initial state (:class:`InitialState`),
- what the followers' measurements and links do (:class:`MeasurementNoise`,
  :class:`CommDelay`, :class:`PacketLoss`); :mod:`sync_env.channel` applies them.

The disturbances, friction and model mismatch (:mod:`sync_env.perturbations`) keep their
options beside their formulas, which they evaluate themselves (torque(t), sample()).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from sync_env.arrays import FloatArray
from sync_env.checks import finite_nonneg, nonneg_int, probability

PositionBroadcast = Literal["pinned", "all", "none"]


@dataclass(frozen=True)
class Broadcast:
    """What the leader sends, and to whom.

    Args:
        position: who receives q0: "pinned" (b_i > 0, the paper's graph), "all", "none".
        velocity: q̇0 to every follower (the paper's Remark 1).
        acceleration: q̈0 to every follower (the paper's Remark 1).
    """

    position: PositionBroadcast = "pinned"
    velocity: bool = True
    acceleration: bool = True

    def __post_init__(self) -> None:
        if self.position not in ("pinned", "all", "none"):
            raise ValueError(f"Broadcast.position must be 'pinned', 'all' or 'none', got {self.position!r}")
        for name in ("velocity", "acceleration"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"Broadcast.{name} must be True or False")


def _as_readonly(a: ArrayLike, name: str) -> FloatArray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be real numbers (an array), got {a!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class InitialState:
    """Initial joint state: a centre plus an optional seeded uniform spread.

    q_i(0) = q[i] + U(−q_spread, q_spread) and q̇_i(0) = qd[i] + U(−qd_spread, qd_spread),
    drawn per env and joint from the env's generator. ``q`` and ``qd`` have shape
    (m, n), or (n,) to use the same centre for every follower.

    Args:
        q: centre joint angles, rad.
        qd: centre joint velocities, rad/s.
        q_spread: half-width of the uniform spread on q, rad (0: fixed).
        qd_spread: half-width of the uniform spread on q̇, rad/s (0: fixed).
    """

    q: FloatArray = field(default_factory=lambda: np.zeros(2))
    qd: FloatArray = field(default_factory=lambda: np.zeros(2))
    q_spread: float = 0.0
    qd_spread: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _as_readonly(self.q, "InitialState.q"))
        object.__setattr__(self, "qd", _as_readonly(self.qd, "InitialState.qd"))
        finite_nonneg("InitialState", "q_spread", self.q_spread)
        finite_nonneg("InitialState", "qd_spread", self.qd_spread)
        for name in ("q", "qd"):
            if getattr(self, name).ndim not in (1, 2):
                raise ValueError(
                    f"InitialState.{name} must have shape (n,) or (m, n), got {getattr(self, name).shape}"
                )

    @property
    def is_random(self) -> bool:
        return self.q_spread > 0 or self.qd_spread > 0

    def centres(self, m: int, n: int) -> tuple[FloatArray, FloatArray]:
        """(q, q̇) centres broadcast to shape (m, n); raises if the shapes do not fit."""
        out = []
        for name in ("q", "qd"):
            arr = getattr(self, name)
            if arr.shape not in ((n,), (m, n)):
                raise ValueError(
                    f"InitialState.{name} has shape {arr.shape} but the scenario has m = {m} "
                    f"followers with n = {n} joints: give shape ({n},) or ({m}, {n})"
                )
            out.append(np.broadcast_to(arr, (m, n)))
        return out[0], out[1]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, InitialState):
            return NotImplemented
        return (
            np.array_equal(self.q, other.q)
            and np.array_equal(self.qd, other.qd)
            and self.q_spread == other.q_spread
            and self.qd_spread == other.qd_spread
        )

    __hash__ = None  # type: ignore[assignment]


MAX_DELAY_STEPS = 100_000
"""Longest communication delay, control steps (the channel buffers this many states)."""
MAX_NOISE_STD = 1e3
"""Largest measurement-noise standard deviation, rad or rad/s."""


MAX_ENCODER_COUNTS = 2**40
"""Largest encoder resolution, counts per revolution (2π/2^40 ≈ 6e-12 rad: past float resolution)."""


@dataclass(frozen=True)
class MeasurementNoise:
    """What each follower's sensors add to its true joint state, and what it receives.

    Two models, which combine:

    - Gaussian noise (standard deviations) on the measured angles and velocities;
    - an incremental encoder on every joint (``encoder_counts`` > 0): the follower
      measures its angles quantised to the encoder's step Δ = 2π / encoder_counts rad,
      q̃ = Δ·round(q / Δ), and has no velocity sensor: it estimates q̇ from backward
      differences of its quantised angles over the control period, through a
      first-order low-pass of corner ``velocity_cutoff`` Hz (None: none). A neighbour
      receives that follower's own q̃ and estimate. The first-order difference
      (q̃_k − q̃_k−1)/dt is the mean velocity over the last period and lags by dt/2;
      the second-order one (3q̃_k − 4q̃_k−1 + q̃_k−2)/(2dt), the slope at t_k of the
      parabola through the last three samples, has no such lag and 1.8× the
      quantisation noise (coefficient norm √(13/2)/2 against √2/… per Δ/dt). The
      low-pass lags by a further 1/(2π·velocity_cutoff) s.

    Args:
        own_q: on the agent's own joint angles, rad.
        own_qd: on the agent's own joint velocities, rad/s.
        nbr_q: on each received neighbour joint angle, rad; drawn independently per
            link (receiver, neighbour) and per packet.
        nbr_qd: on each received neighbour joint velocity, rad/s.
        encoder_counts: encoder resolution, counts per revolution of the joint (0: no
            quantisation, velocities measured); e.g. 2**17 = 131 072 for a 17-bit
            encoder, Δ = 4.8e-5 rad.
        velocity_order: 1 or 2, the backward difference of the velocity estimate (with
            the encoder only).
        velocity_cutoff: Hz, the corner of the velocity estimate's low-pass (with the
            encoder only; None: no low-pass). At the control rate 1/dt the filter is
            v_k = a·v_k−1 + (1 − a)·d_k with d_k the difference and
            a = exp(−2π·velocity_cutoff·dt).

    Fresh Gaussian noise is drawn every control step from the env's generator, on top of
    the encoder's measurement. The leader's broadcast is a reference signal and carries
    no noise. At a reset the estimate starts at the true velocity (the drive has been
    estimating before the episode). All zero (the default) is off: nothing is drawn and
    the observations are bit-identical to a noise-free run. :meth:`preset` gives named
    levels (:data:`SENSING_PRESETS`).
    """

    own_q: float = 0.0
    own_qd: float = 0.0
    nbr_q: float = 0.0
    nbr_qd: float = 0.0
    encoder_counts: int = 0
    velocity_order: int = 1
    velocity_cutoff: float | None = None

    def __post_init__(self) -> None:
        units = {"own_q": "rad", "own_qd": "rad/s", "nbr_q": "rad", "nbr_qd": "rad/s"}
        for name, unit in units.items():
            object.__setattr__(self, name, finite_nonneg("MeasurementNoise", name, getattr(self, name), unit))
            if getattr(self, name) > MAX_NOISE_STD:  # beyond it observations overflow float32
                raise ValueError(
                    f"MeasurementNoise.{name} must be at most {MAX_NOISE_STD:g} {unit}, "
                    f"got {getattr(self, name)}"
                )
        counts = nonneg_int(
            "MeasurementNoise", "encoder_counts", self.encoder_counts, "counts per revolution"
        )
        if counts > MAX_ENCODER_COUNTS:
            raise ValueError(
                f"MeasurementNoise.encoder_counts must be at most 2**40 counts per revolution, got {counts}"
            )
        if self.velocity_order not in (1, 2) or isinstance(self.velocity_order, bool):
            raise ValueError(
                f"MeasurementNoise.velocity_order must be 1 or 2 (the backward difference), "
                f"got {self.velocity_order!r}"
            )
        cutoff = self.velocity_cutoff
        if cutoff is not None:
            cutoff = finite_nonneg("MeasurementNoise", "velocity_cutoff", cutoff, "Hz")
            if cutoff == 0:
                raise ValueError(
                    "MeasurementNoise.velocity_cutoff must be > 0 Hz, or None for the plain difference"
                )
            if counts == 0:
                raise ValueError(
                    "MeasurementNoise.velocity_cutoff filters the encoder's velocity estimate: "
                    "set encoder_counts too (or leave velocity_cutoff None)"
                )
        object.__setattr__(self, "velocity_cutoff", cutoff)

    @property
    def enabled(self) -> bool:
        return self.encoder or any(v > 0 for v in (self.own_q, self.own_qd, self.nbr_q, self.nbr_qd))

    @property
    def encoder(self) -> bool:
        """True when the angles are quantised and the velocities estimated from them."""
        return self.encoder_counts > 0

    @property
    def resolution(self) -> float:
        """The encoder's step Δ = 2π / encoder_counts, rad (0 without an encoder)."""
        return 2.0 * np.pi / self.encoder_counts if self.encoder else 0.0

    @classmethod
    def preset(cls, name: str) -> MeasurementNoise:
        """The named sensing level ``SENSING_PRESETS[name]``."""
        if name not in SENSING_PRESETS:
            raise ValueError(f"unknown sensing preset {name!r}; presets are {sorted(SENSING_PRESETS)}")
        return SENSING_PRESETS[name]


SENSING_PRESETS: dict[str, MeasurementNoise] = {
    # A 17-bit absolute encoder per joint (2^17 = 131 072 counts/rev, Δ = 4.8e-5 rad, the
    # resolution of common servo drives), read at the control rate, no velocity sensor:
    # the second-order backward difference (no dt/2 lag: with the first-order one
    # backstepping on rl reaches 4.5e-3 rad RMS against 9.6e-5) through a 100 Hz low-pass
    # (1.6 ms of lag; at 1 kHz it cuts the difference's quantisation noise, ~0.035 rad/s
    # std at 2^17 counts, by half; at rl's 100 Hz it is nearly transparent, a = 0.002).
    "encoder": MeasurementNoise(encoder_counts=2**17, velocity_order=2, velocity_cutoff=100.0),
}
"""Named sensing levels (:meth:`MeasurementNoise.preset`)."""


@dataclass(frozen=True)
class CommDelay:
    """Communication delay on every link, in control steps (one step is ``Scenario.dt``).

    Args:
        steps: the delay of every link, or the smallest delay when ``max_steps`` is set.
        max_steps: ``None`` for a constant delay; otherwise each link's delay is drawn
            uniformly from the integers ``steps … max_steps`` at every reset (per env,
            from the env's generator) and kept for the episode.
        leader: the leader's broadcast is delayed too (q0(t − d·dt) and its
            derivatives); if False only neighbour data is late.

    Before d steps have passed the receiver sees the initial state (the buffer starts
    full of it) and the leader at t = 0. ``steps = 0`` without ``max_steps`` is off.
    """

    steps: int = 0
    max_steps: int | None = None
    leader: bool = True

    def __post_init__(self) -> None:
        nonneg_int("CommDelay", "steps", self.steps, "control steps")
        if self.max_steps is not None:
            nonneg_int("CommDelay", "max_steps", self.max_steps, "control steps")
        for name in ("steps", "max_steps"):
            value = getattr(self, name)
            if value is not None and value > MAX_DELAY_STEPS:  # the channel keeps a buffer this long
                raise ValueError(
                    f"CommDelay.{name} must be at most {MAX_DELAY_STEPS} control steps, got {value}"
                )
        if self.max_steps is not None:
            if self.max_steps < self.steps:
                raise ValueError(
                    f"CommDelay.max_steps ({self.max_steps}) must be >= steps ({self.steps}): "
                    "delays are drawn from steps … max_steps"
                )
        if not isinstance(self.leader, bool):
            raise TypeError("CommDelay.leader must be True or False")

    @property
    def longest(self) -> int:
        return self.steps if self.max_steps is None else self.max_steps

    @property
    def random(self) -> bool:
        return self.max_steps is not None and self.max_steps > self.steps

    @property
    def enabled(self) -> bool:
        return self.longest > 0


@dataclass(frozen=True)
class PacketLoss:
    """Independent packet loss on every link, every control step.

    Args:
        probability: chance that a link's packet is lost in a step, in [0, 1].
        leader: the leader's broadcast is lossy too (one packet per follower carrying
            q0, q̇0, q̈0).

    A lost packet leaves the receiver holding the last value it got, with the
    observation's ``nbr_stale`` (per slot) or ``leader_stale`` flag set to 1. Every
    link delivers at reset. ``probability = 0`` is off (the layout then has no stale
    fields).
    """

    probability: float = 0.0
    leader: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "probability", probability("PacketLoss", "probability", self.probability))
        if not isinstance(self.leader, bool):
            raise TypeError("PacketLoss.leader must be True or False")

    @property
    def enabled(self) -> bool:
        return self.probability > 0
