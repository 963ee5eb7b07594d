"""The simulation state: one explicit value, apart from the configuration.

:class:`SimState` is everything a step reads and writes that is not fixed by the
scenario: positions, velocities, time, step counts, the plant parameters drawn per
episode, the channel's buffers and the generator. The core (:class:`sync_env.core.SyncCore`)
holds one and its stages take and update it; copying a core, resetting part of a batch
and a future array backend all read this one definition.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sync_env.arrays import FloatArray


@dataclass
class SimState:
    """The mutable state of B envs of m followers with n joints.

    Attributes:
        q: joint angles (B, m, n), rad.
        qd: joint velocities (B, m, n), rad/s.
        t: time of each env (B,), s (always ``steps · dt``, no accumulated round-off).
        steps: control steps taken in each env's episode (B,).
        plant_params: the true plant's parameters, (m, P) shared, or (B, m, P) when
            model mismatch is drawn per env at every reset.
        rng: the only source of randomness (starts, mismatch, noise, loss).
        channel: what the followers received (the channel's buffers), or None with
            perfect communication (see :mod:`sync_env.channel`).
    """

    q: FloatArray
    qd: FloatArray
    t: FloatArray
    steps: NDArray[np.int64]
    plant_params: FloatArray
    rng: np.random.Generator
    channel: Any = None

    @classmethod
    def zeros(cls, num_envs: int, m: int, n: int, plant_params: FloatArray, channel: Any = None) -> SimState:
        """A state at rest at q = 0, t = 0 (a reset fills it)."""
        return cls(
            q=np.zeros((num_envs, m, n)),
            qd=np.zeros((num_envs, m, n)),
            t=np.zeros(num_envs),
            steps=np.zeros(num_envs, dtype=np.int64),
            plant_params=plant_params,
            rng=np.random.default_rng(),
            channel=channel,
        )

    def copy(self) -> SimState:
        """An independent copy (arrays, generator and channel buffers): stepping one
        never changes the other."""
        return copy.deepcopy(self)
