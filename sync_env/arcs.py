"""The follower graph as compressed sparse rows of arcs, grouped by receiver.

What the aggregated neighbour mode's sums and the reward's sync term loop over in
O(m + E) (:mod:`sync_env.neighbour_sums`); built from a scenario by
:func:`sync_env.tables.build_arcs`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sync_env.arrays import FloatArray


@dataclass(frozen=True, eq=False)
class NeighbourArcs:
    """The follower graph as compressed sparse rows of arcs j → i (2E arcs for E links),
    grouped by receiver i, each receiver's senders in increasing order (the order of its
    padded slots). Under a switching topology the arcs are the union graph's and each
    graph has its own weight row (0 on the arcs it lacks). G graphs (1 for a fixed one).

    Attributes:
        indptr: (m + 1,) receiver i's arcs are ``indptr[i]:indptr[i + 1]``.
        indices: (A,) the sender j of each arc.
        rows: (A,) the receiver i of each arc.
        weights: (G, A) a_ij of each arc under each graph.
        degree: (G, m) Σ_j a_ij, summed in arc order (the bits a loop over the arcs gives).
        count: (G, m) how many arcs of receiver i have a_ij > 0.
    """

    indptr: NDArray[np.int64]
    indices: NDArray[np.int64]
    rows: NDArray[np.int64]
    weights: FloatArray
    degree: FloatArray
    count: FloatArray
