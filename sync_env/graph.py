"""The follower communication graph: adjacency A, pinning gains b, and generators.

A is undirected (symmetric, non-negative, zero diagonal); b_i > 0 means follower i
receives the leader's position. L = D − A and H = L + B are always derived from A
(the paper's printed L is not D − A of its own A).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _frozen(a: ArrayLike, name: str, ndim: int) -> FloatArray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {a!r}") from exc
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Graph:
    """A validated follower graph.

    Args:
        adjacency: A, shape (m, m); a_ij > 0 is the weight of the link i–j.
        pinning: b, shape (m,); b_i > 0 is follower i's gain on the leader.
    """

    adjacency: FloatArray
    pinning: FloatArray
    _components: tuple[tuple[int, ...], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        A = _frozen(self.adjacency, "adjacency A", 2)
        b = _frozen(self.pinning, "pinning gains b", 1)
        object.__setattr__(self, "adjacency", A)
        object.__setattr__(self, "pinning", b)
        m = A.shape[0]
        if A.shape != (m, m):
            raise ValueError(f"adjacency A must be square, got shape {A.shape}")
        if m < 1:
            raise ValueError("the graph needs at least one follower")
        if b.shape != (m,):
            raise ValueError(
                f"pinning gains b have shape {b.shape} but A is {m}x{m}: give one gain per follower"
            )
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("adjacency A and pinning gains b must be finite")
        if np.any(np.diag(A) != 0):
            raise ValueError(f"adjacency A must have a zero diagonal (no self-loops), got diag {np.diag(A)}")
        if np.any(A < 0):
            i, j = np.argwhere(A < 0)[0]
            raise ValueError(f"adjacency A must be non-negative; a[{i},{j}] = {A[i, j]}")
        if not np.array_equal(A, A.T):
            i, j = np.argwhere(A != A.T)[0]
            raise ValueError(
                f"adjacency A must be symmetric (undirected graph); a[{i},{j}] = {A[i, j]} "
                f"but a[{j},{i}] = {A[j, i]}"
            )
        if np.any(b < 0):
            raise ValueError(f"pinning gains b must be >= 0, got {b}")
        components = _connected_components(A)
        object.__setattr__(self, "_components", components)
        for comp in components:
            if not np.any(b[list(comp)] > 0):
                names = ", ".join(f"follower_{i + 1}" for i in comp)
                raise ValueError(
                    f"followers {{{names}}} form a group with no pinned member, so H = L + B is "
                    "singular and they cannot follow the leader: give one of them b_i > 0 or "
                    "link the group to a pinned follower"
                )

    @property
    def num_followers(self) -> int:
        return int(self.adjacency.shape[0])

    @cached_property
    def laplacian(self) -> FloatArray:
        """L = D − A, shape (m, m)."""
        return np.diag(self.adjacency.sum(axis=1)) - self.adjacency

    @cached_property
    def h_matrix(self) -> FloatArray:
        """H = L + B, shape (m, m); symmetric positive definite after validation."""
        return self.laplacian + np.diag(self.pinning)

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Follower i's neighbours j (a_ij > 0), in increasing order."""
        return tuple(tuple(int(j) for j in np.flatnonzero(row > 0)) for row in self.adjacency)

    @property
    def max_degree(self) -> int:
        return max((len(n) for n in self.neighbours), default=0)

    @cached_property
    def padded_neighbours(self) -> tuple[IntArray, FloatArray, FloatArray]:
        """(index (m, K), weight a_ij (m, K), mask (m, K)) with K = max degree.

        Empty slots point at the follower itself with weight 0 and mask 0, so a gather
        through them never reads another follower.
        """
        m, K = self.num_followers, max(self.max_degree, 1)
        index = np.repeat(np.arange(m)[:, None], K, axis=1)
        weight = np.zeros((m, K))
        mask = np.zeros((m, K))
        for i, nbrs in enumerate(self.neighbours):
            for k, j in enumerate(nbrs):
                index[i, k] = j
                weight[i, k] = self.adjacency[i, j]
                mask[i, k] = 1.0
        for arr in (index, weight, mask):
            arr.setflags(write=False)
        return index, weight, mask

    @property
    def pinned(self) -> tuple[int, ...]:
        return tuple(int(i) for i in np.flatnonzero(self.pinning > 0))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Graph):
            return NotImplemented
        return np.array_equal(self.adjacency, other.adjacency) and np.array_equal(self.pinning, other.pinning)

    def __hash__(self) -> int:
        return hash((self.adjacency.tobytes(), self.pinning.tobytes()))


def _connected_components(A: FloatArray) -> tuple[tuple[int, ...], ...]:
    m = A.shape[0]
    seen = np.zeros(m, dtype=bool)
    comps = []
    for start in range(m):
        if seen[start]:
            continue
        stack, comp = [start], []
        seen[start] = True
        while stack:
            i = stack.pop()
            comp.append(i)
            for j in np.flatnonzero(A[i] > 0):
                if not seen[j]:
                    seen[j] = True
                    stack.append(int(j))
        comps.append(tuple(sorted(comp)))
    return tuple(comps)


def _pinning(m: int, pinned: Sequence[int] | None, gain: float) -> FloatArray:
    if gain <= 0:
        raise ValueError(f"pinning gain must be > 0, got {gain}")
    chosen = [0] if pinned is None else list(pinned)
    b = np.zeros(m)
    for i in chosen:
        if not 0 <= i < m:
            raise ValueError(f"pinned follower index {i} is out of range 0..{m - 1}")
        b[i] = gain
    return b


def _from_edges(m: int, edges: Sequence[tuple[int, int]], weight: float) -> FloatArray:
    if m < 1:
        raise ValueError(f"need at least one follower, got m = {m}")
    if weight <= 0:
        raise ValueError(f"edge weight must be > 0, got {weight}")
    A = np.zeros((m, m))
    for i, j in edges:
        A[i, j] = A[j, i] = weight
    return A


def line(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Path 0–1–…–(m−1). ``pinned`` are 0-based follower indices (default: follower 0)."""
    return Graph(_from_edges(m, [(i, i + 1) for i in range(m - 1)], weight), _pinning(m, pinned, gain))


def ring(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Cycle over m followers (a line for m = 2)."""
    edges = [(i, (i + 1) % m) for i in range(m)] if m > 2 else [(i, i + 1) for i in range(m - 1)]
    return Graph(_from_edges(m, edges, weight), _pinning(m, pinned, gain))


def star(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Follower 0 is the hub linked to every other follower."""
    return Graph(_from_edges(m, [(0, j) for j in range(1, m)], weight), _pinning(m, pinned, gain))


def complete(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Every pair of followers is linked."""
    edges = [(i, j) for i in range(m) for j in range(i + 1, m)]
    return Graph(_from_edges(m, edges, weight), _pinning(m, pinned, gain))


def random_connected(
    m: int,
    seed: int,
    average_degree: float = 4.0,
    pinned: Sequence[int] | None = None,
    weight_range: tuple[float, float] = (0.5, 1.5),
    gain: float = 1.0,
) -> Graph:
    """A seeded random connected graph: a random spanning tree plus random extra edges.

    The expected degree is ``average_degree`` (at least the tree's 2(m−1)/m); weights
    are uniform in ``weight_range``. Runs in O(m + edges), so m = 10⁴ is cheap.
    """
    lo, hi = weight_range
    if not 0 < lo <= hi:
        raise ValueError(f"weight_range must satisfy 0 < low <= high, got {weight_range}")
    rng = np.random.default_rng(seed)
    order = rng.permutation(m)
    edges = {
        (min(int(order[k]), int(order[p])), max(int(order[k]), int(order[p])))
        for k in range(1, m)
        for p in [int(rng.integers(0, k))]
    }
    target = round(average_degree * m / 2)
    max_edges = m * (m - 1) // 2
    while len(edges) < min(target, max_edges):
        i, j = (int(x) for x in rng.integers(0, m, size=2))
        if i != j:
            edges.add((min(i, j), max(i, j)))
    A = np.zeros((m, m))
    for i, j in sorted(edges):
        A[i, j] = A[j, i] = rng.uniform(lo, hi)
    return Graph(A, _pinning(m, pinned, gain))


def paper_graph() -> Graph:
    """The paper's Section 4 network: A of eq. 43, b = (0.5, 0.4, 0)."""
    return Graph(
        np.array([[0.0, 0.0, 0.8], [0.0, 0.0, 0.7], [0.8, 0.7, 0.0]]),
        np.array([0.5, 0.4, 0.0]),
    )
