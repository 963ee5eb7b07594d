"""The follower communication graph: links (i, j, a_ij), pinning gains b, and generators.

The graph is undirected; b_i > 0 means follower i receives the leader's position.
Its canonical storage is sparse: the E links as index pairs i < j with weights
a_ij > 0, plus b. Everything the simulator uses (neighbour lists, the padded
neighbour slots, degrees) is built from the links in O(m + E), so m = 10⁴ followers
cost milliseconds. The dense A, L = D − A and H = L + B are O(m²) properties built
on first use, for small graphs (metrics, λmin(H), tests). L and H are always derived
from A (the paper's printed L is not D − A of its own A).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sync_env.arrays import FloatArray, IntArray
from sync_env.extras import MissingExtraError, install_hint

# an error message lists at most this many followers of a group
_MAX_NAMES = 20


def _frozen(a: ArrayLike, name: str, ndim: int) -> FloatArray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {a!r}") from exc
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def _read_only(arr: NDArray[Any]) -> NDArray[Any]:
    arr.setflags(write=False)
    return arr


class Graph:
    """A validated, immutable follower graph.

    ``Graph(adjacency, pinning)`` takes a dense A (validated in O(m²), then stored as
    links); :meth:`from_edges` takes the links directly and never forms an m×m array.

    Args:
        adjacency: A, shape (m, m); a_ij > 0 is the weight of the link i–j. It must be
            symmetric, non-negative, finite and have a zero diagonal.
        pinning: b, shape (m,); b_i > 0 is follower i's gain on the leader.

    Every connected group of followers must contain a pinned follower (b_i > 0):
    otherwise H = L + B is singular and the group cannot follow the leader.
    """

    def __init__(self, adjacency: ArrayLike, pinning: ArrayLike) -> None:
        A = _frozen(adjacency, "adjacency A", 2)
        b = _frozen(pinning, "pinning gains b", 1)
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
        i, j = np.nonzero(np.triu(A, 1))  # row-major order: sorted by (i, j)
        self._set(m, np.stack([i, j], axis=1).astype(np.int64), A[i, j], b)

    @classmethod
    def from_edges(cls, m: int, edges: ArrayLike, weights: ArrayLike, pinning: ArrayLike) -> Graph:
        """A graph from its links, in O(m + E log E) time and memory.

        Args:
            m: number of followers.
            edges: shape (E, 2), the 0-based follower pairs (i, j) that are linked, each
                undirected link once (either orientation; no self-loops). May be empty.
            weights: a_ij > 0 of each link, shape (E,), or one number for every link.
            pinning: b, shape (m,); b_i >= 0 is follower i's gain on the leader.
        """
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)):
            raise TypeError(f"m (the number of followers) must be an integer, got {m!r}")
        m = int(m)
        if m < 1:
            raise ValueError(f"need at least one follower, got m = {m}")
        e = _edge_array(edges, m)
        w = _edge_weights(weights, e)
        b = _frozen(pinning, "pinning gains b", 1)
        if b.shape != (m,):
            raise ValueError(
                f"pinning gains b have shape {b.shape} but the graph has {m} followers: "
                "give one gain per follower"
            )
        if not np.all(np.isfinite(b)):
            raise ValueError(f"pinning gains b must be finite, got {b}")
        if np.any(b < 0):
            raise ValueError(f"pinning gains b must be >= 0, got {b}")
        lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
        keys = lo * m + hi
        order = np.argsort(keys, kind="stable")
        twice = np.flatnonzero(keys[order][1:] == keys[order][:-1])
        if twice.size:
            k1, k2 = sorted((int(order[twice[0]]), int(order[twice[0] + 1])))
            raise ValueError(
                f"the link {lo[k1]}–{hi[k1]} is listed twice (edges[{k1}] and edges[{k2}]): "
                "give each undirected link once"
            )
        graph = cls.__new__(cls)
        graph._set(m, np.stack([lo[order], hi[order]], axis=1), w[order], b)
        return graph

    @classmethod
    def from_networkx(
        cls,
        nx_graph: Any,
        pinning: ArrayLike | str = "pinning",
        weight: str = "weight",
    ) -> Graph:
        """A graph from an undirected ``networkx.Graph`` (networkx itself is not imported).

        Follower i is the i-th node in ``nx_graph.nodes`` order (insertion order; relabel
        first for another order). Args:
            pinning: b as one gain per node in that order, or the name of a node attribute
                holding each node's gain (missing means 0). Default: attribute "pinning".
            weight: the edge attribute holding a_ij (missing means 1).
        """
        if not (hasattr(nx_graph, "nodes") and hasattr(nx_graph, "edges")):
            raise TypeError(f"expected a networkx graph, got {type(nx_graph).__name__}")
        if nx_graph.is_directed() or nx_graph.is_multigraph():
            raise ValueError(
                "the follower graph is undirected and simple: pass a networkx.Graph "
                f"(got a {type(nx_graph).__name__}; use nx.Graph(g) to convert)"
            )
        nodes = list(nx_graph.nodes)
        index = {node: i for i, node in enumerate(nodes)}
        links = [(index[u], index[v], d.get(weight, 1.0)) for u, v, d in nx_graph.edges(data=True)]
        loops = [nodes[i] for i, j, _ in links if i == j]
        if loops:
            raise ValueError(f"the networkx graph has self-loops at nodes {loops[:_MAX_NAMES]}: remove them")
        if isinstance(pinning, str):
            gains = [nx_graph.nodes[node].get(pinning, 0.0) for node in nodes]
        else:
            gains = pinning  # type: ignore[assignment]
        edges = np.array([(i, j) for i, j, _ in links], dtype=np.int64).reshape(-1, 2)
        return cls.from_edges(len(nodes), edges, [w for _, _, w in links], gains)

    def to_networkx(self) -> Any:
        """This graph as a ``networkx.Graph``: nodes 0..m−1 with attribute "pinning" (b_i),
        edges with attribute "weight" (a_ij). Needs networkx (pip install networkx)."""
        try:
            import networkx as nx
        except ImportError:
            raise MissingExtraError(f"to_networkx needs networkx: {install_hint('networkx')}") from None
        g = nx.Graph()
        g.add_nodes_from((i, {"pinning": float(b)}) for i, b in enumerate(self.pinning))
        g.add_weighted_edges_from(
            (int(i), int(j), float(w)) for (i, j), w in zip(self.edges, self.weights, strict=True)
        )
        return g

    def _set(self, m: int, edges: IntArray, weights: FloatArray, pinning: FloatArray) -> None:
        """Store the canonical form (links sorted by (i, j), i < j) and check pinning."""
        fields = {
            "_m": m,
            "_edges": _read_only(np.ascontiguousarray(edges, dtype=np.int64)),
            "_weights": _read_only(np.array(weights, dtype=float)),
            "_pinning": _read_only(np.array(pinning, dtype=float) + 0.0),  # −0.0 → 0.0 for hashing
        }
        for name, value in fields.items():
            object.__setattr__(self, name, value)
        _check_pinned_groups(m, self._edges, self._pinning)

    # ------------------------------------------------------------------ immutability

    def __setattr__(self, name: str, value: object) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}: a Graph is immutable")

    def __delattr__(self, name: str) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}: a Graph is immutable")

    def __getstate__(self) -> dict[str, Any]:
        # the canonical form only: cached (possibly O(m²)) matrices are rebuilt on demand
        return {"m": self._m, "edges": self._edges, "weights": self._weights, "pinning": self._pinning}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for name in ("m", "edges", "weights", "pinning"):
            value = state[name]
            object.__setattr__(self, "_" + name, value if name == "m" else _read_only(np.array(value)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Graph):
            return NotImplemented
        return (
            self._m == other._m
            and np.array_equal(self._edges, other._edges)
            and np.array_equal(self._weights, other._weights)
            and np.array_equal(self._pinning, other._pinning)
        )

    def __hash__(self) -> int:
        return hash((self._m, self._edges.tobytes(), self._weights.tobytes(), self._pinning.tobytes()))

    def __repr__(self) -> str:
        def show(a: NDArray[Any]) -> str:
            return np.array2string(a, separator=", ", threshold=24)

        return (
            f"Graph.from_edges(m={self._m}, edges={show(self._edges)}, weights={show(self._weights)}, "
            f"pinning={show(self._pinning)})"
        )

    # ------------------------------------------------------------------ canonical data, O(1)

    @property
    def num_followers(self) -> int:
        return self._m

    @property
    def edges(self) -> IntArray:
        """The links (i, j), i < j, sorted by (i, j); shape (E, 2), read-only."""
        return self._edges

    @property
    def weights(self) -> FloatArray:
        """a_ij of each link of :attr:`edges`, all > 0; shape (E,), read-only."""
        return self._weights

    @property
    def pinning(self) -> FloatArray:
        """b, shape (m,), read-only."""
        return self._pinning

    @property
    def num_edges(self) -> int:
        return int(self._edges.shape[0])

    # ------------------------------------------------------------------ sparse views, O(m + E)

    @cached_property
    def _arcs(self) -> tuple[IntArray, IntArray, FloatArray]:
        """Both directions of every link, sorted by (source, target): (src, dst, a), (2E,)."""
        i, j = self._edges[:, 0], self._edges[:, 1]
        src, dst = np.concatenate([i, j]), np.concatenate([j, i])
        order = np.argsort(src * self._m + dst, kind="stable")
        return src[order], dst[order], np.concatenate([self._weights, self._weights])[order]

    @cached_property
    def degrees(self) -> IntArray:
        """Number of neighbours of each follower, shape (m,)."""
        return _read_only(np.bincount(self._arcs[0], minlength=self._m).astype(np.int64))

    @property
    def max_degree(self) -> int:
        return int(self.degrees.max())

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Follower i's neighbours j (a_ij > 0), in increasing order."""
        dst = self._arcs[1].tolist()
        ends = np.cumsum(self.degrees).tolist()
        return tuple(tuple(dst[end - d : end]) for end, d in zip(ends, self.degrees.tolist(), strict=True))

    @cached_property
    def csr(self) -> tuple[IntArray, IntArray, FloatArray]:
        """Both directions of every link as compressed sparse rows: (indptr (m + 1,),
        indices (2E,), weights a_ij (2E,)); follower i's neighbours, in increasing
        order (the order of its padded slots), are ``indices[indptr[i]:indptr[i + 1]]``."""
        indptr = np.zeros(self._m + 1, dtype=np.int64)
        np.cumsum(self.degrees, out=indptr[1:])
        _src, dst, a = self._arcs
        return _read_only(indptr), _read_only(dst.astype(np.int64)), _read_only(a.astype(np.float64))

    @cached_property
    def padded_neighbours(self) -> tuple[IntArray, FloatArray, FloatArray]:
        """(index (m, K), weight a_ij (m, K), mask (m, K)) with K = max degree (at least 1).

        Slot k of follower i holds its k-th neighbour in increasing order. Empty slots
        point at the follower itself with weight 0 and mask 0, so a gather through them
        never reads another follower.
        """
        m, K = self._m, max(self.max_degree, 1)
        src, dst, a = self._arcs
        starts = np.cumsum(self.degrees) - self.degrees
        slot = np.arange(src.size) - starts[src]
        index = np.repeat(np.arange(m, dtype=np.int64)[:, None], K, axis=1)
        weight = np.zeros((m, K))
        mask = np.zeros((m, K))
        index[src, slot] = dst
        weight[src, slot] = a
        mask[src, slot] = 1.0
        return _read_only(index), _read_only(weight), _read_only(mask)

    @property
    def pinned(self) -> tuple[int, ...]:
        return tuple(np.flatnonzero(self._pinning > 0).tolist())

    def link_weights(self, i: ArrayLike, j: ArrayLike) -> FloatArray:
        """a_ij for follower index arrays ``i`` and ``j`` (broadcast together); 0 where i
        and j are not linked (and for i = j). O(log E) per pair."""
        i, j = np.broadcast_arrays(np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64))
        if np.any((i < 0) | (i >= self._m) | (j < 0) | (j >= self._m)):
            raise IndexError(f"follower indices must lie in 0..{self._m - 1}")
        if self.num_edges == 0:
            return np.zeros(i.shape)
        keys = self._edges[:, 0] * self._m + self._edges[:, 1]  # sorted, as the links are
        query = np.minimum(i, j) * self._m + np.maximum(i, j)
        pos = np.minimum(np.searchsorted(keys, query), keys.size - 1)
        return np.where((keys[pos] == query) & (i != j), self._weights[pos], 0.0)

    # ------------------------------------------------------------------ dense matrices, O(m²)

    @cached_property
    def adjacency(self) -> FloatArray:
        """A, shape (m, m), read-only. O(m²) time and memory: for small graphs only."""
        A = np.zeros((self._m, self._m))
        i, j = self._edges[:, 0], self._edges[:, 1]
        A[i, j] = A[j, i] = self._weights
        return _read_only(A)

    @cached_property
    def laplacian(self) -> FloatArray:
        """L = D − A, shape (m, m), read-only. O(m²): for small graphs only."""
        return _read_only(np.diag(self.adjacency.sum(axis=1)) - self.adjacency)

    @cached_property
    def h_matrix(self) -> FloatArray:
        """H = L + B, shape (m, m), read-only; symmetric positive definite after
        validation. O(m²): for small graphs only."""
        return _read_only(self.laplacian + np.diag(self._pinning))


def _edge_array(edges: ArrayLike, m: int) -> IntArray:
    """``edges`` as an (E, 2) int64 array of valid, non-loop follower pairs."""
    try:
        e = np.asarray(edges)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"edges must be an (E, 2) array of follower index pairs, got {edges!r}") from exc
    if e.size == 0:
        e = np.zeros((0, 2), dtype=np.int64)
    if e.ndim != 2 or e.shape[1] != 2:
        raise ValueError(f"edges must have shape (E, 2) (one pair i, j per link), got shape {e.shape}")
    if not np.issubdtype(e.dtype, np.integer):
        raise TypeError(f"edges must hold integer follower indices, got dtype {e.dtype}")
    e = e.astype(np.int64)
    bad = np.flatnonzero(np.any((e < 0) | (e >= m), axis=1))
    if bad.size:
        k = int(bad[0])
        raise ValueError(f"edges[{k}] = {tuple(e[k].tolist())} has a follower index out of range 0..{m - 1}")
    loops = np.flatnonzero(e[:, 0] == e[:, 1])
    if loops.size:
        k = int(loops[0])
        raise ValueError(
            f"edges[{k}] = {tuple(e[k].tolist())} is a self-loop; the graph has none "
            "(a follower's link to the leader is its pinning gain b_i)"
        )
    return e


def _edge_weights(weights: ArrayLike, edges: IntArray) -> FloatArray:
    """``weights`` as an (E,) float array of finite, positive link weights."""
    try:
        w = np.array(weights, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"edge weights must be numbers, got {weights!r}") from exc
    E = edges.shape[0]
    if w.ndim == 0:
        w = np.full(E, float(w))
    if w.shape != (E,):
        raise ValueError(
            f"edge weights have shape {w.shape} but there are {E} edges: give one weight per edge"
        )
    bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"edge weights must be finite and > 0 (leave a link out rather than give it weight 0); "
            f"edges[{k}] = {tuple(edges[k].tolist())} has weight {w[k]}"
        )
    return w


def _component_labels(m: int, edges: IntArray) -> IntArray:
    """Each follower's connected group, labelled by its smallest member; shape (m,).

    Union-find over the links, O(m + E α(m)); a root is always its set's smallest index.
    """
    parent = list(range(m))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]  # path halving
            x = parent[x]
        return x

    for i, j in edges.tolist():
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    labels = np.array(parent, dtype=np.int64)
    while True:  # pointer jumping to the roots: O(m log depth) in numpy
        up = labels[labels]
        if np.array_equal(up, labels):
            return labels
        labels = up


def _check_pinned_groups(m: int, edges: IntArray, b: FloatArray) -> None:
    labels = _component_labels(m, edges)
    has_pin = np.zeros(m, dtype=bool)
    has_pin[labels[b > 0]] = True
    unpinned = ~has_pin[labels]
    if not np.any(unpinned):
        return
    group = np.flatnonzero(labels == labels[np.argmax(unpinned)])  # the group of the lowest index
    names = ", ".join(f"follower_{i + 1}" for i in group[:_MAX_NAMES].tolist())
    if group.size > _MAX_NAMES:
        names += f", … ({group.size - _MAX_NAMES} more)"
    raise ValueError(
        f"followers {{{names}}} form a group with no pinned member, so H = L + B is "
        "singular and they cannot follow the leader: give one of them b_i > 0 or "
        "link the group to a pinned follower"
    )


# ----------------------------------------------------------------------------- generators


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


def _check_size(m: int, weight: float) -> None:
    if m < 1:
        raise ValueError(f"need at least one follower, got m = {m}")
    if weight <= 0:
        raise ValueError(f"edge weight must be > 0, got {weight}")


def _path_edges(m: int) -> IntArray:
    i = np.arange(m - 1)
    return np.stack([i, i + 1], axis=1)


def line(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Path 0–1–…–(m−1). ``pinned`` are 0-based follower indices (default: follower 0)."""
    _check_size(m, weight)
    return Graph.from_edges(m, _path_edges(m), weight, _pinning(m, pinned, gain))


def ring(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Cycle over m followers (a line for m = 2)."""
    _check_size(m, weight)
    i = np.arange(m)
    edges = np.stack([i, (i + 1) % m], axis=1) if m > 2 else _path_edges(m)
    return Graph.from_edges(m, edges, weight, _pinning(m, pinned, gain))


def star(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Follower 0 is the hub linked to every other follower."""
    _check_size(m, weight)
    leaves = np.arange(1, m)
    edges = np.stack([np.zeros_like(leaves), leaves], axis=1)
    return Graph.from_edges(m, edges, weight, _pinning(m, pinned, gain))


def complete(m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0) -> Graph:
    """Every pair of followers is linked (m(m−1)/2 links: O(m²) by nature)."""
    _check_size(m, weight)
    edges = np.stack(np.triu_indices(m, 1), axis=1)
    return Graph.from_edges(m, edges, weight, _pinning(m, pinned, gain))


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
    if m < 1:
        raise ValueError(f"need at least one follower, got m = {m}")
    # the draws are scalar and in this order so that a seed keeps giving the same graph
    rng = np.random.default_rng(seed)
    order = rng.permutation(m).tolist()
    edges = set()
    for k in range(1, m):
        a, b = order[k], order[int(rng.integers(0, k))]
        edges.add((min(a, b), max(a, b)))
    target = min(round(average_degree * m / 2), m * (m - 1) // 2)
    while len(edges) < target:
        i, j = rng.integers(0, m, size=2).tolist()
        if i != j:
            edges.add((min(i, j), max(i, j)))
    pairs = np.array(sorted(edges), dtype=np.int64).reshape(-1, 2)
    weights = rng.uniform(lo, hi, size=len(pairs))
    return Graph.from_edges(m, pairs, weights, _pinning(m, pinned, gain))


def paper_graph() -> Graph:
    """The paper's Section 4 network: A of eq. 43 (a_13 = 0.8, a_23 = 0.7), b = (0.5, 0.4, 0)."""
    return Graph.from_edges(3, [(0, 2), (1, 2)], [0.8, 0.7], [0.5, 0.4, 0.0])
