"""Formation: follower i tracks the leader plus its own offset, q_i → q0 + δ_i.

The objective and the reward's tracking and sync terms read the positions relative to
the formation, q_i − δ_i (the built-in terms of :mod:`sync_env.tasks.consensus`, on
:attr:`StepContext.q_rel`); effort is charged on the true state. Each agent observes
its own offset (field ``own_offset``, rad), so a learned policy knows where it should be.

The distributed laws extend to offsets through the consensus errors of the shifted
positions: with ξ_i computed from q_j − δ_j,

    u_i^δ = Σ_j a_ij ((q_j − δ_j) − (q_i − δ_i)) + b_i (q0 − (q_i − δ_i)) = u_i + c_i,
    c_i  = b_i δ_i − Σ_j a_ij (δ_j − δ_i),

a constant per follower for a fixed graph: each law adds c_i to its u_i
(:attr:`sync_env.spec.AgentSpec.formation_bias`), knowing only its own link weights and
the offsets of the formation it was built for.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from sync_env.arrays import FloatArray
from sync_env.tasks.base import ObservationEntry, RewardTerm, Task, resolve_term, resolve_terms
from sync_env.tasks.consensus import BUILT_IN_TERMS

SyncCore = Any  # sync_env.core.SyncCore (tasks never import the core)


@dataclass(frozen=True)
class FormationTask(Task):
    """Track q0 + δ_i: the leader plus follower i's own offset.

    Args:
        offsets_rad: δ, rad: (m, n), one row per follower (frozen as nested tuples).
        extra_terms: more reward terms after tracking, sync and effort (as
            :class:`sync_env.tasks.ConsensusTask`).
    """

    offsets_rad: Any = ()
    extra_terms: Sequence[str | RewardTerm] = ()
    name = "formation"

    def __post_init__(self) -> None:
        try:
            arr = np.asarray(self.offsets_rad, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"FormationTask.offsets_rad must be numbers (m, n) in rad, got {self.offsets_rad!r}"
            ) from exc
        if arr.ndim != 2 or arr.size == 0 or not np.all(np.isfinite(arr)):
            raise ValueError(
                "FormationTask.offsets_rad must be a finite (followers, joints) array in rad, "
                f"got shape {arr.shape}"
            )
        if np.abs(arr).max() > 2 * np.pi:
            raise ValueError(
                f"FormationTask offsets reach {np.abs(arr).max():g} rad; give offsets within ±2π rad"
            )
        object.__setattr__(self, "offsets_rad", tuple(tuple(float(x) for x in row) for row in arr))
        terms = resolve_terms("FormationTask", self.extra_terms)
        names = [t.name for t in (*BUILT_IN_TERMS, *terms)]
        if len(set(names)) != len(names):
            raise ValueError(f"FormationTask: reward term names must be unique, got {names}")
        object.__setattr__(self, "extra_terms", tuple(self.extra_terms))

    @classmethod
    def from_offsets(cls, offsets: ArrayLike, extra_terms: Sequence[str | RewardTerm] = ()) -> FormationTask:
        """The task for offsets δ (m, n) rad."""
        return cls(offsets_rad=offsets, extra_terms=extra_terms)

    @property
    def delta(self) -> FloatArray:
        """δ (m, n), rad."""
        return np.asarray(self.offsets_rad, dtype=np.float64)

    def validate(self, scenario: Any) -> None:
        m, n = scenario.num_followers, scenario.n_dof
        if self.delta.shape != (m, n):
            raise ValueError(
                f"FormationTask offsets have shape {self.delta.shape}; this scenario has {m} followers "
                f"of {n} joints: give ({m}, {n}) offsets in rad"
            )

    def terms(self, core: SyncCore | None = None) -> tuple[RewardTerm, ...]:
        return (*BUILT_IN_TERMS, *(resolve_term(t) for t in self.extra_terms))

    def offsets(self, m: int, n: int) -> FloatArray:
        return self.delta

    def observation_entries(self, m: int, n: int) -> tuple[ObservationEntry, ...]:
        delta = self.delta
        return (
            ObservationEntry(
                "own_offset", n, float(np.abs(delta).max()), lambda core: delta,
                description="the follower's own formation offset δ_i, rad",
            ),
        )  # fmt: skip

    def describe(self) -> dict[str, Any]:
        return {
            "task": self.name,
            "offsets_rad": [list(row) for row in self.offsets_rad],
            "extra_terms": [resolve_term(t).name for t in self.extra_terms],
        }


def formation_bias(offsets: FloatArray, h_matrix: FloatArray) -> FloatArray:
    """c (m, n), rad: c_i = b_i δ_i − Σ_j a_ij (δ_j − δ_i), the constant the offsets δ
    (m, n) add to each follower's consensus error u_i. Summed over i's links it is row i
    of H δ, with H = L + B of the graph (``graph.h_matrix``), so follower i needs only its
    own link weights and the offsets."""
    return np.asarray(h_matrix, dtype=np.float64) @ np.asarray(offsets, dtype=np.float64)
