"""The observation layout as the laws read it: named entry offsets and named views.

Both come from :class:`sync_env.observation.ObservationLayout` by field name, here and
nowhere else in :mod:`sync_env.agents`:

- :class:`Offsets`: where each field the laws read starts in the flat vector, with the
  layout's joints n and neighbour slots K. The elementwise formulas index
  ``fields[at.nbr_q + k * at.n + c]``: one expression that reads entry (k, c) of
  ``nbr_q`` on one arm's vector (the compiled loops) and on a field-major batch (numpy).
  An aggregated layout (``Scenario.neighbour_obs = "aggregated"``) has no slots
  (K = 0, ``aggregated`` True): the laws read ``nbr_q_sum``, ``nbr_qd_sum`` and
  ``nbr_degree`` instead; the offsets of the fields a layout lacks are 0 (never read).
- :func:`views`: the fields of observations (..., dim) as named arrays (..., *shape),
  e.g. ``nbr_q`` as (..., K, n), for the numpy-side code.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from sync_env.observation import ObservationLayout

FloatArray = NDArray[np.float64]

# the fields the laws read, in the order of Offsets' first entries (a padded layout
# has the slot fields, an aggregated one the sums)
READ_FIELDS = (
    "own_q",
    "own_qd",
    "leader_q",
    "leader_qd",
    "leader_qdd",
    "leader_gain",
    "nbr_q",
    "nbr_qd",
    "nbr_weight",
    "nbr_mask",
    "nbr_q_sum",
    "nbr_qd_sum",
    "nbr_degree",
)


class Offsets(NamedTuple):
    """Start of each field the laws read in the flat observation, and the layout's
    sizes (a tuple of ints, so numba freezes it into the compiled loops)."""

    own_q: int
    own_qd: int
    leader_q: int
    leader_qd: int
    leader_qdd: int
    leader_gain: int
    nbr_q: int  # (K, n): entry (k, c) at nbr_q + k * n + c
    nbr_qd: int  # (K, n)
    nbr_weight: int  # (K,)
    nbr_mask: int  # (K,)
    nbr_q_sum: int  # (n,) Σ_j a_ij q_j (aggregated layouts)
    nbr_qd_sum: int  # (n,) Σ_j a_ij q̇_j
    nbr_degree: int  # (1,) Σ_j a_ij
    n: int  # joints per arm
    K: int  # neighbour slots (0 in an aggregated layout)
    aggregated: bool  # the neighbour block is the sums, not slots


@functools.cache
def offsets(layout: ObservationLayout) -> Offsets:
    """The offsets of ``layout`` (cached: layouts are frozen)."""
    starts = (layout.slice(name).start if name in layout.fields else 0 for name in READ_FIELDS)
    K = 0 if layout.aggregated else layout.max_degree
    return Offsets(*starts, n=layout.n_dof, K=K, aggregated=layout.aggregated)


def views(layout: ObservationLayout, obs: NDArray[np.floating], *names: str) -> tuple[FloatArray, ...]:
    """Fields ``names`` of observations (..., dim) as views of shape (..., *field_shape)."""
    return tuple(layout.get(obs, name) for name in names)


def field_major(obs: NDArray[np.floating], out: FloatArray | None = None) -> FloatArray:
    """Observations (B, m, obs_dim), float32 or float64, as a float64 copy with the
    axes reversed, (obs_dim, m, B): each entry is one contiguous (m, B) block, which
    numpy's elementwise operations run through fastest (see :mod:`sync_env.agents.errors`).

    ``out``: a buffer to reuse when it has that shape (a law keeps one: at large B a
    fresh multi-megabyte array per call costs more in page faults than the copy).
    """
    if out is None or out.shape != obs.shape[::-1]:
        out = np.empty(obs.shape[::-1])
    out[...] = obs.T
    return out


__all__ = ["READ_FIELDS", "Offsets", "field_major", "offsets", "views"]
