"""Leader reference trajectories q0(t), evaluated analytically with q̇0 and q̈0.

Every trajectory is a small frozen dataclass with one method, ``evaluate(t)``, taking
times of shape (B,) in s and returning (q0, q̇0, q̈0), each of shape (B, n), in rad,
rad/s and rad/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sync_env.arrays import FloatArray


@runtime_checkable
class LeaderTrajectory(Protocol):
    n_dof: int

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q0, q̇0, q̈0) at times t; shapes (B, n)."""
        ...


def _check_n(n_dof: int) -> None:
    if not isinstance(n_dof, int) or n_dof < 1:
        raise ValueError(f"n_dof must be a positive integer, got {n_dof!r}")


@dataclass(frozen=True)
class PaperLeader:
    """The paper's leader: q0(t) = f(t)·[1, …, 1], f(t) = sin t · sin(2 cos t)."""

    n_dof: int = 2

    def __post_init__(self) -> None:
        _check_n(self.n_dof)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        s, c = np.sin(t), np.cos(t)
        s2c, c2c = np.sin(2.0 * c), np.cos(2.0 * c)
        f = s * s2c
        fd = c * s2c - 2.0 * s * s * c2c
        fdd = -s * s2c - 6.0 * s * c * c2c - 4.0 * s**3 * s2c
        ones = np.ones(self.n_dof)
        return f[:, None] * ones, fd[:, None] * ones, fdd[:, None] * ones


@dataclass(frozen=True)
class SinusoidLeader:
    """q0_k(t) = offset_k + amplitude_k · sin(2π · frequency_k · t + phase_k), per joint k."""

    amplitude: tuple[float, ...] = (1.0, 1.0)  # [rad]
    frequency: tuple[float, ...] = (0.2, 0.2)  # [Hz]
    phase: tuple[float, ...] = (0.0, 0.0)  # [rad]
    offset: tuple[float, ...] = (0.0, 0.0)  # [rad]

    def __post_init__(self) -> None:
        n = len(self.amplitude)
        for name in ("frequency", "phase", "offset"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"SinusoidLeader.{name} has {len(getattr(self, name))} entries but "
                    f"amplitude has {n}: give one per joint"
                )
        for name in ("amplitude", "frequency", "phase", "offset"):
            values = getattr(self, name)
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"SinusoidLeader.{name} must be finite, got {values}")
        if any(f < 0 for f in self.frequency):
            raise ValueError(f"SinusoidLeader.frequency must be >= 0 Hz, got {self.frequency}")

    @property
    def n_dof(self) -> int:
        return len(self.amplitude)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        a, w = np.asarray(self.amplitude), 2.0 * np.pi * np.asarray(self.frequency)
        arg = w * t[:, None] + np.asarray(self.phase)
        return (
            np.asarray(self.offset) + a * np.sin(arg),
            a * w * np.cos(arg),
            -a * w * w * np.sin(arg),
        )


@dataclass(frozen=True)
class PointToPointLeader:
    """A smooth (minimum-jerk, quintic) move from ``start`` to ``goal`` over ``duration``
    s starting at ``t_start`` s; at rest before and after."""

    start: tuple[float, ...] = (0.0, 0.0)  # [rad]
    goal: tuple[float, ...] = (1.0, -0.5)  # [rad]
    duration: float = 2.0  # [s]
    t_start: float = 0.5  # [s]

    def __post_init__(self) -> None:
        if len(self.start) != len(self.goal):
            raise ValueError(
                f"PointToPointLeader.start has {len(self.start)} joints but goal has {len(self.goal)}"
            )
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(
                f"PointToPointLeader.duration must be a finite number > 0 s, got {self.duration}"
            )
        if not all(math.isfinite(v) for v in (*self.start, *self.goal, self.t_start)):
            raise ValueError("PointToPointLeader start, goal and t_start must be finite")

    @property
    def n_dof(self) -> int:
        return len(self.start)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        T = self.duration
        s = np.clip((t - self.t_start) / T, 0.0, 1.0)[:, None]
        moving = ((t > self.t_start) & (t < self.t_start + T))[:, None]
        delta = np.asarray(self.goal) - np.asarray(self.start)
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = np.where(moving, (30 * s**2 - 60 * s**3 + 30 * s**4) / T, 0.0)
        acc = np.where(moving, (60 * s - 180 * s**2 + 120 * s**3) / T**2, 0.0)
        return np.asarray(self.start) + delta * pos, delta * vel, delta * acc
