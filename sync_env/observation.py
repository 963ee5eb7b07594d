"""The one observation layout, and the pure function that fills it.

Follower i observes only itself, its graph neighbours and what the leader broadcasts
to it. Every agent's vector has the same layout (so one policy can be shared); the
neighbour block is padded to the graph's maximum degree K and carries a mask.

Fields, in order (n joints, K neighbour slots):

========================  =========  ======================================================
name                      shape      meaning
========================  =========  ======================================================
own_q                     (n,)       own joint angles q_i, rad
own_qd                    (n,)       own joint velocities q̇_i, rad/s
leader_q                  (n,)       leader position q0, rad (0 unless received)
leader_qd                 (n,)       leader velocity q̇0, rad/s (0 unless broadcast)
leader_qdd                (n,)       leader acceleration q̈0, rad/s² (0 unless broadcast)
leader_mask               (3,)       1 where leader_q / leader_qd / leader_qdd are received
leader_gain               (1,)       own pinning gain b_i
nbr_q                     (K, n)     neighbour joint angles q_j, rad
nbr_qd                    (K, n)     neighbour joint velocities q̇_j, rad/s
nbr_weight                (K,)       link weights a_ij
nbr_mask                  (K,)       1 for a real neighbour slot, 0 for padding
========================  =========  ======================================================

With packet loss on (``ObservationLayout(stale_flags=True)``) two fields follow:

========================  =========  ======================================================
leader_stale              (1,)       1 when the leader fields are a held, stale packet
nbr_stale                 (K,)       1 when slot k holds a held, stale packet
========================  =========  ======================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.floating]

LEADER_MASK_FIELDS = ("leader_q", "leader_qd", "leader_qdd")


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices into an agent's flat observation vector.

    >>> layout = ObservationLayout(n_dof=2, max_degree=2)
    >>> layout.dim
    26
    >>> layout.shape("nbr_q")
    (2, 2)
    """

    n_dof: int
    max_degree: int
    stale_flags: bool = False  # packet loss on: add leader_stale and nbr_stale

    @cached_property
    def fields(self) -> dict[str, tuple[slice, tuple[int, ...]]]:
        n, K = self.n_dof, self.max_degree
        shapes: list[tuple[str, tuple[int, ...]]] = [
            ("own_q", (n,)),
            ("own_qd", (n,)),
            ("leader_q", (n,)),
            ("leader_qd", (n,)),
            ("leader_qdd", (n,)),
            ("leader_mask", (3,)),
            ("leader_gain", (1,)),
            ("nbr_q", (K, n)),
            ("nbr_qd", (K, n)),
            ("nbr_weight", (K,)),
            ("nbr_mask", (K,)),
        ]
        if self.stale_flags:
            shapes += [("leader_stale", (1,)), ("nbr_stale", (K,))]
        out, start = {}, 0
        for name, shape in shapes:
            size = int(np.prod(shape))
            out[name] = (slice(start, start + size), shape)
            start += size
        return out

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.fields)

    @cached_property
    def dim(self) -> int:
        return max(s.stop for s, _ in self.fields.values())

    def slice(self, name: str) -> slice:
        return self._field(name)[0]

    def shape(self, name: str) -> tuple[int, ...]:
        return self._field(name)[1]

    def get(self, obs: FloatArray, name: str) -> FloatArray:
        """Field ``name`` of observations of shape (..., dim), as shape (..., *field_shape)."""
        sl, shape = self._field(name)
        return obs[..., sl].reshape(obs.shape[:-1] + shape)

    def _field(self, name: str) -> tuple[slice, tuple[int, ...]]:
        try:
            return self.fields[name]
        except KeyError:
            raise KeyError(f"no observation field {name!r}; fields are {list(self.fields)}") from None

    def bounds(
        self,
        speed_bound: float,
        position_bound: float,
        leader_bound: tuple[float, float, float],
        weight_bound: float,
    ) -> tuple[FloatArray, FloatArray]:
        """(low, high) of the observation Box, float64 of shape (dim,).

        Own and neighbour angles lie within ``position_bound`` rad and velocities within
        ``speed_bound`` rad/s (beyond either the episode terminates as diverged); the
        leader's fields lie within ``leader_bound`` = (rad, rad/s, rad/s²); weights are
        in [0, ``weight_bound``]; masks lie in [0, 1].
        """
        low = np.zeros(self.dim)
        high = np.full(self.dim, float(weight_bound))
        symmetric = {
            "own_q": position_bound,
            "nbr_q": position_bound,
            "own_qd": speed_bound,
            "nbr_qd": speed_bound,
            "leader_q": leader_bound[0],
            "leader_qd": leader_bound[1],
            "leader_qdd": leader_bound[2],
        }
        for name, bound in symmetric.items():
            low[self.slice(name)], high[self.slice(name)] = -bound, bound
        for name in ("leader_mask", "nbr_mask", "leader_stale", "nbr_stale"):
            if name in self.fields:
                high[self.slice(name)] = 1.0
        return low, high


def build_observations(
    layout: ObservationLayout,
    q: FloatArray,
    qd: FloatArray,
    nbr_q: FloatArray,
    nbr_qd: FloatArray,
    leader: tuple[FloatArray, FloatArray, FloatArray],
    leader_mask: FloatArray,
    leader_gain: FloatArray,
    nbr_weight: FloatArray,
    nbr_mask: FloatArray,
    out: FloatArray,
    stale: tuple[FloatArray, FloatArray] | None = None,
) -> FloatArray:
    """Write every agent's observation into ``out``, shape (B, m, dim).

    Args:
        q, qd: own state, (B, m, n).
        nbr_q, nbr_qd: received neighbour data per slot, (B, m, K, n); padding slots
            must already be zero.
        leader: (q0, q̇0, q̈0), each (B, n), or (B, m, n) when each follower receives
            its own (delayed or held) copy.
        leader_mask: (m, 3) or (B, m, 3); what each follower receives of the leader.
        leader_gain: b, (m,) or (B, m).
        nbr_weight, nbr_mask: (m, K) or (B, m, K).
        stale: (leader_stale (B, m), nbr_stale (B, m, K)) for a ``stale_flags`` layout.
    """
    B, m, _n = q.shape
    get = layout.slice
    out[..., get("own_q")] = q
    out[..., get("own_qd")] = qd
    for k, name in enumerate(LEADER_MASK_FIELDS):
        # (B, 1, n) * (·, m, 1): zero where follower i does not receive this signal
        lead = leader[k] if leader[k].ndim == 3 else leader[k][:, None, :]
        out[..., get(name)] = lead * leader_mask[..., k : k + 1]
    out[..., get("leader_mask")] = leader_mask
    out[..., get("leader_gain")] = leader_gain[..., None]
    out[..., get("nbr_q")] = nbr_q.reshape(B, m, -1)
    out[..., get("nbr_qd")] = nbr_qd.reshape(B, m, -1)
    out[..., get("nbr_weight")] = nbr_weight
    out[..., get("nbr_mask")] = nbr_mask
    if stale is not None:
        out[..., get("leader_stale")] = stale[0][..., None]
        out[..., get("nbr_stale")] = stale[1]
    return out
