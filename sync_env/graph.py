"""The follower communication graph: links (i, j, a_ij), pinning gains b, and generators.

a_ij > 0 means follower i receives follower j's state, with weight a_ij; b_i > 0 means
follower i receives the leader's position. The graph is undirected by default
(a_ij = a_ji: each link carries data both ways) or directed (``directed=True``, or a
networkx ``DiGraph``): then a_ij ≠ a_ji is allowed and an arc j → i carries data from
j to i only. Either way follower i's neighbours are its in-neighbours {j : a_ij > 0},
the followers it receives from; they are what it observes, what its consensus error
ξ_i sums over and what the reward's sync term sums over.

Its canonical storage is sparse: the E links (undirected: index pairs i < j; directed:
arcs (j, i), sender first) with weights a_ij > 0, plus b. Everything the simulator
uses (neighbour lists, the padded neighbour slots, degrees) is built from them in
O(m + E), so m = 10⁴ followers cost milliseconds. The dense A, L = D − A (D the
in-degrees Σ_j a_ij) and H = L + B are O(m²) properties built on first use, for small
graphs (metrics, eigenvalues of H, tests). L and H are always derived from A (the
paper's printed L is not D − A of its own A).

Validation: every follower must be able to follow the leader. Undirected: every
connected group contains a pinned follower. Directed: every follower is reachable
from the leader along arcs (leader → pinned follower → … → it), i.e. the graph with the
leader has a spanning tree rooted at the leader; this is exactly when H is a
nonsingular M-matrix. Weights must also keep every row sum Σ_j a_ij + b_i (the
diagonal of H, the largest weighted degree an observation carries) at most
:data:`WEIGHT_SUM_BOUND`, the largest float32: the observations are float32, and a
finite float32 row sum keeps every weight, gain and degree in the observation and every
sum of L and H finite.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Sequence
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sync_env.arrays import FloatArray, IntArray
from sync_env.extras import MissingExtraError, install_hint

# an error message lists at most this many followers of a group
_MAX_NAMES = 20

WEIGHT_SUM_BOUND = float(np.finfo(np.float32).max)
"""The largest row sum Σ_j a_ij + b_i a graph may have, 3.4028235e38: the largest finite
float32. The observations are float32 and carry a_ij, b_i and (aggregated mode) the
degree Σ_j a_ij, so each must be a finite float32; bounding the row sum bounds all of
them, and the diagonal of H = L + B, far inside float64's range (≈ 1.8e308)."""


def _reals(a: ArrayLike, name: str, noun: str = "a numeric array") -> NDArray[Any]:
    """``a`` as an array of real numbers: strings, booleans and other non-numbers are
    refused (``np.array(["2"], dtype=float)`` would silently read "2" as 2.0)."""
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be {noun}, got {a!r}") from exc
    kind = arr.dtype.kind
    if kind == "O":
        bad = [x for x in arr.reshape(-1).tolist() if not _is_real(x)]
        if bad:
            raise TypeError(
                f"{name} must be {noun} (real), got {bad[0]!r} ({type(bad[0]).__name__}) in {a!r}"
            )
    elif kind not in "iuf":
        kinds = {"b": "booleans", "U": "strings", "S": "bytes", "c": "complex numbers"}
        what = kinds.get(kind, str(arr.dtype))
        raise TypeError(f"{name} must be {noun} (real, not {what}), got {a!r}")
    return arr


def _frozen(a: ArrayLike, name: str, ndim: int) -> FloatArray:
    arr = np.array(_reals(a, name), dtype=float)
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
    links); :meth:`from_edges` takes the links directly and never forms an m×m array;
    :meth:`from_networkx` takes a networkx ``Graph`` or ``DiGraph``.

    Args:
        adjacency: A, shape (m, m); a_ij > 0 is the weight with which follower i
            receives from follower j. Non-negative, finite, zero diagonal; symmetric
            unless ``directed``.
        pinning: b, shape (m,); b_i > 0 is follower i's gain on the leader.
        directed: False (default): an undirected graph, A must be symmetric. True: a
            digraph, a_ij and a_ji independent (a_ij > 0 with a_ji = 0 is an arc j → i).

    Undirected: every connected group of followers must contain a pinned follower
    (b_i > 0), otherwise H = L + B is singular and the group cannot follow the leader.
    Directed: every follower must be reachable from the leader along arcs (the graph
    with the leader has a spanning tree rooted at the leader); the error names the
    followers that are not. Every row sum Σ_j a_ij + b_i must be at most
    :data:`WEIGHT_SUM_BOUND`.
    """

    def __init__(self, adjacency: ArrayLike, pinning: ArrayLike, *, directed: bool = False) -> None:
        _check_flag(directed)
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
        if not directed and not np.array_equal(A, A.T):
            i, j = np.argwhere(A != A.T)[0]
            raise ValueError(
                f"adjacency A must be symmetric (undirected graph); a[{i},{j}] = {A[i, j]} "
                f"but a[{j},{i}] = {A[j, i]} (pass directed=True for a directed graph)"
            )
        if np.any(b < 0):
            raise ValueError(f"pinning gains b must be >= 0, got {b}")
        if directed:
            i, j = np.nonzero(A)  # row-major order: sorted by (receiver i, sender j)
            self._set(m, np.stack([j, i], axis=1).astype(np.int64), A[i, j], b, True)
            return
        i, j = np.nonzero(np.triu(A, 1))  # row-major order: sorted by (i, j)
        self._set(m, np.stack([i, j], axis=1).astype(np.int64), A[i, j], b)

    @classmethod
    def from_edges(
        cls, m: int, edges: ArrayLike, weights: ArrayLike, pinning: ArrayLike, *, directed: bool = False
    ) -> Graph:
        """A graph from its links, in O(m + E log E) time and memory.

        Args:
            m: number of followers.
            edges: shape (E, 2), 0-based follower pairs; no self-loops; may be empty.
                Undirected: each link (i, j) once, in either orientation. Directed: each
                arc (j, i) = j → i once, sender first: follower i receives from j
                (the entry a_ij of A), as a networkx ``DiGraph`` edge j → i.
            weights: a_ij > 0 of each link or arc, shape (E,), or one number for all.
            pinning: b, shape (m,); b_i >= 0 is follower i's gain on the leader.
            directed: whether ``edges`` are arcs (see above); default False.
        """
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)):
            raise TypeError(f"m (the number of followers) must be an integer, got {m!r}")
        _check_flag(directed)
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
        if directed:  # arcs keep their orientation; canonical order: by (receiver, sender)
            lo, hi = e[:, 1], e[:, 0]
        else:
            lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
        keys = lo * m + hi
        order = np.argsort(keys, kind="stable")
        twice = np.flatnonzero(keys[order][1:] == keys[order][:-1])
        if twice.size:
            k1, k2 = sorted((int(order[twice[0]]), int(order[twice[0] + 1])))
            if directed:
                raise ValueError(
                    f"the arc {hi[k1]} → {lo[k1]} is listed twice (edges[{k1}] and edges[{k2}]): "
                    "give each arc once"
                )
            raise ValueError(
                f"the link {lo[k1]}–{hi[k1]} is listed twice (edges[{k1}] and edges[{k2}]): "
                "give each undirected link once"
            )
        graph = cls.__new__(cls)
        if directed:
            graph._set(m, np.stack([hi[order], lo[order]], axis=1), w[order], b, True)
        else:
            graph._set(m, np.stack([lo[order], hi[order]], axis=1), w[order], b)
        return graph

    @classmethod
    def from_networkx(
        cls,
        nx_graph: Any,
        pinning: ArrayLike | str = "pinning",
        weight: str = "weight",
    ) -> Graph:
        """A graph from a ``networkx.Graph`` (undirected) or ``networkx.DiGraph``
        (directed: an edge u → v means v receives from u, a_vu = its weight); networkx
        itself is not imported.

        Follower i is the i-th node in ``nx_graph.nodes`` order (insertion order; relabel
        first for another order). Args:
            pinning: b as one gain per node in that order, or the name of a node attribute
                holding each node's gain (missing means 0). Default: attribute "pinning".
            weight: the edge attribute holding a_ij (missing means 1).
        Weights and gains must be real numbers (a string such as "2" is refused).
        """
        if not (hasattr(nx_graph, "nodes") and hasattr(nx_graph, "edges")):
            raise TypeError(f"expected a networkx graph, got {type(nx_graph).__name__}")
        if nx_graph.is_multigraph():
            raise ValueError(
                "the follower graph is simple (one link per pair): pass a networkx.Graph or "
                f"networkx.DiGraph (got a {type(nx_graph).__name__}; use nx.Graph(g) or nx.DiGraph(g) "
                "to merge parallel edges)"
            )
        directed = bool(nx_graph.is_directed())
        nodes = list(nx_graph.nodes)
        index = {node: i for i, node in enumerate(nodes)}
        links = [(index[u], index[v], d.get(weight, 1.0)) for u, v, d in nx_graph.edges(data=True)]
        loops = [nodes[i] for i, j, _ in links if i == j]
        if loops:
            raise ValueError(f"the networkx graph has self-loops at nodes {loops[:_MAX_NAMES]}: remove them")
        for i, j, w in links:
            if not _is_real(w):
                raise TypeError(
                    f"the networkx edge ({nodes[i]!r}, {nodes[j]!r}) has {weight} = {w!r} "
                    f"({type(w).__name__}): edge weights must be real numbers"
                )
        if isinstance(pinning, str):
            gains = [nx_graph.nodes[node].get(pinning, 0.0) for node in nodes]
            for node, b in zip(nodes, gains, strict=True):
                if not _is_real(b):
                    raise TypeError(
                        f"the networkx node {node!r} has {pinning} = {b!r} ({type(b).__name__}): "
                        "pinning gains must be real numbers"
                    )
        else:
            gains = pinning  # type: ignore[assignment]
        edges = np.array([(i, j) for i, j, _ in links], dtype=np.int64).reshape(-1, 2)
        return cls.from_edges(len(nodes), edges, [w for _, _, w in links], gains, directed=directed)

    def to_networkx(self) -> Any:
        """This graph as a ``networkx.Graph`` (a ``networkx.DiGraph`` with an edge j → i
        per arc if directed): nodes 0..m−1 with attribute "pinning" (b_i), edges with
        attribute "weight" (a_ij). Needs networkx (pip install networkx)."""
        try:
            import networkx as nx
        except ImportError:
            raise MissingExtraError(f"to_networkx needs networkx: {install_hint('networkx')}") from None
        g = nx.DiGraph() if self._directed else nx.Graph()
        g.add_nodes_from((i, {"pinning": float(b)}) for i, b in enumerate(self.pinning))
        g.add_weighted_edges_from(
            (int(i), int(j), float(w)) for (i, j), w in zip(self.edges, self.weights, strict=True)
        )
        return g

    def _set(
        self, m: int, edges: IntArray, weights: FloatArray, pinning: FloatArray, directed: bool = False
    ) -> None:
        """Store the canonical form (undirected: links sorted by (i, j), i < j; directed:
        arcs (j, i) sorted by (i, j)) and check that the leader reaches everyone."""
        fields = {
            "_m": m,
            "_edges": _read_only(np.ascontiguousarray(edges, dtype=np.int64)),
            "_weights": _read_only(np.array(weights, dtype=float)),
            "_pinning": _read_only(np.array(pinning, dtype=float) + 0.0),  # −0.0 → 0.0 for hashing
            "_directed": directed,
        }
        for name, value in fields.items():
            object.__setattr__(self, name, value)
        _check_row_sums(self)
        if directed:
            _check_reachable(m, self._edges, self._pinning)
        else:
            _check_pinned_groups(m, self._edges, self._pinning)

    # ------------------------------------------------------------------ immutability

    def __setattr__(self, name: str, value: object) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}: a Graph is immutable")

    def __delattr__(self, name: str) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}: a Graph is immutable")

    def __getstate__(self) -> dict[str, Any]:
        # the canonical form only: cached (possibly O(m²)) matrices are rebuilt on demand
        state = {"m": self._m, "edges": self._edges, "weights": self._weights, "pinning": self._pinning}
        if self._directed:  # an undirected graph pickles as before
            state["directed"] = True
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        for name in ("m", "edges", "weights", "pinning"):
            value = state[name]
            object.__setattr__(self, "_" + name, value if name == "m" else _read_only(np.array(value)))
        object.__setattr__(self, "_directed", bool(state.get("directed", False)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Graph):
            return NotImplemented
        return (
            self._m == other._m
            and self._directed == other._directed
            and np.array_equal(self._edges, other._edges)
            and np.array_equal(self._weights, other._weights)
            and np.array_equal(self._pinning, other._pinning)
        )

    def __hash__(self) -> int:
        key = (self._m, self._edges.tobytes(), self._weights.tobytes(), self._pinning.tobytes())
        return hash((*key, "directed") if self._directed else key)

    def __repr__(self) -> str:
        def show(a: NDArray[Any]) -> str:
            return np.array2string(a, separator=", ", threshold=24)

        return (
            f"Graph.from_edges(m={self._m}, edges={show(self._edges)}, weights={show(self._weights)}, "
            f"pinning={show(self._pinning)}{', directed=True' if self._directed else ''})"
        )

    # ------------------------------------------------------------------ canonical data, O(1)

    @property
    def num_followers(self) -> int:
        return self._m

    @property
    def is_directed(self) -> bool:
        """Whether the links are arcs (a_ij ≠ a_ji allowed)."""
        return self._directed

    @property
    def edges(self) -> IntArray:
        """Undirected: the links (i, j), i < j, sorted by (i, j). Directed: the arcs
        (j, i) = j → i (follower i receives from j), sorted by (i, j). Shape (E, 2), read-only."""
        return self._edges

    @property
    def weights(self) -> FloatArray:
        """a_ij of each link or arc of :attr:`edges`, all > 0; shape (E,), read-only."""
        return self._weights

    @property
    def pinning(self) -> FloatArray:
        """b, shape (m,), read-only."""
        return self._pinning

    @property
    def num_edges(self) -> int:
        """E: the number of links (undirected) or arcs (directed)."""
        return int(self._edges.shape[0])

    # ------------------------------------------------------------------ sparse views, O(m + E)

    @cached_property
    def _arcs(self) -> tuple[IntArray, IntArray, FloatArray]:
        """Every arc into a follower as (receiver i, sender j, a_ij), sorted by (i, j);
        shape (A,) each: both directions of every undirected link (A = 2E), each arc of
        a digraph (A = E)."""
        if self._directed:  # stored as (sender, receiver), already sorted by (receiver, sender)
            return self._edges[:, 1].copy(), self._edges[:, 0].copy(), self._weights.copy()
        i, j = self._edges[:, 0], self._edges[:, 1]
        src, dst = np.concatenate([i, j]), np.concatenate([j, i])
        order = np.argsort(src * self._m + dst, kind="stable")
        return src[order], dst[order], np.concatenate([self._weights, self._weights])[order]

    @property
    def arcs(self) -> tuple[IntArray, IntArray, FloatArray]:
        """(receiver i, sender j, a_ij) of every arc j → i, sorted by (i, j), each (A,)
        and read-only; an undirected link is two arcs."""
        return tuple(_read_only(x) for x in self._arcs)  # type: ignore[return-value]

    @cached_property
    def degrees(self) -> IntArray:
        """Number of (in-)neighbours of each follower, the j with a_ij > 0, shape (m,)."""
        return _read_only(np.bincount(self._arcs[0], minlength=self._m).astype(np.int64))

    @property
    def max_degree(self) -> int:
        return int(self.degrees.max())

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Follower i's (in-)neighbours j (a_ij > 0: i receives from j), in increasing order."""
        dst = self._arcs[1].tolist()
        ends = np.cumsum(self.degrees).tolist()
        return tuple(tuple(dst[end - d : end]) for end, d in zip(ends, self.degrees.tolist(), strict=True))

    @cached_property
    def csr(self) -> tuple[IntArray, IntArray, FloatArray]:
        """The arcs into each follower as compressed sparse rows: (indptr (m + 1,),
        indices (A,), weights a_ij (A,)), A arcs (2E undirected, E directed); follower
        i's (in-)neighbours, in increasing order (the order of its padded slots), are
        ``indices[indptr[i]:indptr[i + 1]]``."""
        indptr = np.zeros(self._m + 1, dtype=np.int64)
        np.cumsum(self.degrees, out=indptr[1:])
        _src, dst, a = self._arcs
        return _read_only(indptr), _read_only(dst.astype(np.int64)), _read_only(a.astype(np.float64))

    @cached_property
    def padded_neighbours(self) -> tuple[IntArray, FloatArray, FloatArray]:
        """(index (m, K), weight a_ij (m, K), mask (m, K)) with K = max (in-)degree (at least 1).

        Slot k of follower i holds its k-th (in-)neighbour in increasing order. Empty
        slots point at the follower itself with weight 0 and mask 0, so a gather
        through them never reads another follower.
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
        """a_ij (what follower i receives from j) for follower index arrays ``i`` and
        ``j`` (broadcast together); 0 where there is no link or arc j → i (and for
        i = j). O(log E) per pair."""
        i, j = np.broadcast_arrays(np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64))
        if np.any((i < 0) | (i >= self._m) | (j < 0) | (j >= self._m)):
            raise IndexError(f"follower indices must lie in 0..{self._m - 1}")
        if self.num_edges == 0:
            return np.zeros(i.shape)
        if self._directed:  # arcs (j, i) sorted by (i, j)
            keys = self._edges[:, 1] * self._m + self._edges[:, 0]
            query = i * self._m + j
        else:
            keys = self._edges[:, 0] * self._m + self._edges[:, 1]  # sorted, as the links are
            query = np.minimum(i, j) * self._m + np.maximum(i, j)
        pos = np.minimum(np.searchsorted(keys, query), keys.size - 1)
        return np.where((keys[pos] == query) & (i != j), self._weights[pos], 0.0)

    # ------------------------------------------------------------------ dense matrices, O(m²)

    @cached_property
    def adjacency(self) -> FloatArray:
        """A, shape (m, m), read-only (row i: what follower i receives). O(m²) time and
        memory: for small graphs only."""
        A = np.zeros((self._m, self._m))
        if self._directed:
            A[self._edges[:, 1], self._edges[:, 0]] = self._weights
            return _read_only(A)
        i, j = self._edges[:, 0], self._edges[:, 1]
        A[i, j] = A[j, i] = self._weights
        return _read_only(A)

    @cached_property
    def laplacian(self) -> FloatArray:
        """L = D − A with D the in-degrees Σ_j a_ij, shape (m, m), read-only. O(m²):
        for small graphs only."""
        return _read_only(np.diag(self.adjacency.sum(axis=1)) - self.adjacency)

    @cached_property
    def h_matrix(self) -> FloatArray:
        """H = L + B, shape (m, m), read-only; after validation a nonsingular M-matrix
        (every eigenvalue has a positive real part), symmetric positive definite when
        undirected. O(m²): for small graphs only."""
        return _read_only(self.laplacian + np.diag(self._pinning))

    @cached_property
    def lyapunov_weights(self) -> FloatArray:
        """P = (P_1, …, P_m) > 0 with P H + Hᵀ P positive definite (P as a diagonal
        matrix), shape (m,), read-only: :func:`qu_weights` of H; 1 for every follower
        of an undirected graph. O(m³): for small graphs only."""
        if not self._directed:
            return _read_only(np.ones(self._m))
        return _read_only(qu_weights(self.h_matrix))

    @cached_property
    def lyapunov_matrix(self) -> FloatArray:
        """Q = ½(P H + Hᵀ P) with P = diag(:attr:`lyapunov_weights`), symmetric positive
        definite, shape (m, m), read-only; Q = H for an undirected graph."""
        PH = self.lyapunov_weights[:, None] * self.h_matrix
        return _read_only(0.5 * (PH + PH.T))


def qu_weights(h_matrix: ArrayLike) -> FloatArray:
    """Qu's diagonal Lyapunov weights of a nonsingular M-matrix H (m, m): P_i = r_i / q_i
    with q = H⁻¹1 and r = H⁻ᵀ1, scaled so that max_i P_i = 1; shape (m,).

    q and r are positive (H⁻¹ ≥ 0 with no zero row), and with P = diag(r_i / q_i),
    P q = r, so (P H + Hᵀ P) q = P 1 + Hᵀ r = (r_i / q_i + 1)_i > 0: a symmetric
    Z-matrix with a positive vector it maps to a positive vector is a nonsingular
    M-matrix, hence positive definite (the scale of P does not matter). For a symmetric
    H, q = r and P = 1.
    """
    H = np.asarray(h_matrix, dtype=float)
    if H.ndim != 2 or H.shape[0] != H.shape[1]:
        raise ValueError(f"h_matrix must be square (m, m), got shape {H.shape}")
    ones = np.ones(H.shape[0])
    q = np.linalg.solve(H, ones)
    r = q if np.array_equal(H, H.T) else np.linalg.solve(H.T, ones)
    if not (np.all(q > 0) and np.all(r > 0)):
        raise ValueError("h_matrix is not a nonsingular M-matrix (H⁻¹1 or H⁻ᵀ1 has an entry <= 0)")
    if r is q:
        return ones
    P = r / q
    return P / P.max()


def _check_flag(directed: object) -> None:
    if not isinstance(directed, bool):
        raise TypeError(f"directed must be True or False, got {directed!r}")


def _is_real(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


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
    w = np.array(_reals(weights, "edge weights", "numbers"), dtype=float)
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


def _check_row_sums(graph: Graph) -> None:
    """Refuse a row sum Σ_j a_ij + b_i above WEIGHT_SUM_BOUND (float32 overflow)."""
    rows, _senders, a = graph._arcs
    with np.errstate(over="ignore"):  # a sum past float64's range is inf, and refused
        total = np.bincount(rows, weights=a, minlength=graph._m) + graph._pinning
    over = np.flatnonzero(~(total <= WEIGHT_SUM_BOUND))
    if over.size:
        i = int(over[0])
        raise ValueError(
            f"follower_{i + 1}'s weights sum to Σ_j a_ij + b_i = {total[i]:.4g}, above "
            f"{WEIGHT_SUM_BOUND:.8g}, the largest float32: the observations (float32) and the "
            "sums of L and H would overflow; scale every weight and pinning gain down "
            f"(each row sum at most {WEIGHT_SUM_BOUND:.8g})"
        )


def _names(followers: IntArray) -> str:
    names = ", ".join(f"follower_{i + 1}" for i in followers[:_MAX_NAMES].tolist())
    if followers.size > _MAX_NAMES:
        names += f", … ({followers.size - _MAX_NAMES} more)"
    return names


def _check_reachable(m: int, arcs: IntArray, b: FloatArray) -> None:
    """Refuse a digraph with a follower the leader cannot reach along arcs sender → receiver.

    A search from the pinned followers over the out-arcs, O(m + E). Every follower is
    reached exactly when the graph with the leader has a spanning tree rooted at the
    leader, which is when H = L + B is a nonsingular M-matrix.
    """
    order = np.argsort(arcs[:, 0], kind="stable")
    receivers = arcs[order, 1].tolist()
    starts = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(arcs[:, 0], minlength=m), out=starts[1:])
    starts_list = starts.tolist()
    reached = (b > 0).tolist()
    stack = [i for i in range(m) if reached[i]]
    while stack:
        j = stack.pop()
        for i in receivers[starts_list[j] : starts_list[j + 1]]:
            if not reached[i]:
                reached[i] = True
                stack.append(i)
    lost = np.flatnonzero(~np.array(reached, dtype=bool))
    if lost.size == 0:
        return
    hint = (
        "no follower is pinned: give one b_i > 0"
        if not np.any(b > 0)
        else "pin one of them (b_i > 0) or add an arc into them from a follower the leader reaches"
    )
    raise ValueError(
        f"followers {{{_names(lost)}}} cannot be reached from the leader along directed arcs "
        "(the graph with the leader has no spanning tree rooted at the leader), so H = L + B is "
        f"singular and they cannot follow the leader: {hint}"
    )


def _check_pinned_groups(m: int, edges: IntArray, b: FloatArray) -> None:
    labels = _component_labels(m, edges)
    has_pin = np.zeros(m, dtype=bool)
    has_pin[labels[b > 0]] = True
    unpinned = ~has_pin[labels]
    if not np.any(unpinned):
        return
    group = np.flatnonzero(labels == labels[np.argmax(unpinned)])  # the group of the lowest index
    raise ValueError(
        f"followers {{{_names(group)}}} form a group with no pinned member, so H = L + B is "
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


# ----------------------------------------------------------------------------- directed generators


def directed_ring(
    m: int, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0
) -> Graph:
    """Arcs i → i + 1 (mod m): follower i + 1 receives from i only, so data goes one way
    round. With the default pin (follower 0) the leader reaches everyone through 0 → 1 →
    … → m − 1, and m − 1 → 0 closes the cycle (m = 2: arcs 0 → 1 and 1 → 0)."""
    _check_size(m, weight)
    i = np.arange(m)
    arcs = np.stack([i, (i + 1) % m], axis=1) if m > 1 else np.zeros((0, 2), dtype=np.int64)
    return Graph.from_edges(m, arcs, weight, _pinning(m, pinned, gain), directed=True)


def directed_tree(
    m: int, branching: int = 2, pinned: Sequence[int] | None = None, weight: float = 1.0, gain: float = 1.0
) -> Graph:
    """A rooted tree with data flowing from the root down: follower i > 0 receives from
    its parent (i − 1) // ``branching`` (1: a directed line 0 → 1 → … → m − 1). The
    default pin is the root, follower 0."""
    _check_size(m, weight)
    if isinstance(branching, bool) or not isinstance(branching, (int, np.integer)) or branching < 1:
        raise ValueError(f"branching must be an integer >= 1, got {branching!r}")
    child = np.arange(1, m)
    arcs = np.stack([(child - 1) // branching, child], axis=1)
    return Graph.from_edges(m, arcs, weight, _pinning(m, pinned, gain), directed=True)


def random_digraph(
    m: int,
    seed: int,
    average_degree: float = 2.0,
    pinned: Sequence[int] | None = None,
    weight_range: tuple[float, float] = (0.5, 1.5),
    gain: float = 1.0,
) -> Graph:
    """A seeded random digraph with a spanning tree rooted at the leader: the pinned
    followers (default follower 0) come first in a random order of the followers, each
    later one receives from a random earlier one (so the leader reaches everyone), and
    random extra arcs bring the mean in-degree to ``average_degree`` (at least the
    tree's (m − 1)/m). Each arc has its own weight, uniform in ``weight_range``, so
    a_ij ≠ a_ji where both arcs exist. O(m + arcs)."""
    lo, hi = weight_range
    if not 0 < lo <= hi:
        raise ValueError(f"weight_range must satisfy 0 < low <= high, got {weight_range}")
    if m < 1:
        raise ValueError(f"need at least one follower, got m = {m}")
    b = _pinning(m, pinned, gain)
    rng = np.random.default_rng(seed)
    roots = [int(i) for i in np.flatnonzero(b > 0)]
    others = [i for i in rng.permutation(m).tolist() if b[i] == 0]
    order = roots + others
    arcs = set()
    for k in range(len(roots), m):  # receiver order[k] hears from an earlier follower
        arcs.add((order[int(rng.integers(0, k))], order[k]))
    target = min(round(average_degree * m), m * (m - 1))
    while len(arcs) < target:
        j, i = rng.integers(0, m, size=2).tolist()
        if i != j:
            arcs.add((j, i))
    pairs = np.array(sorted(arcs), dtype=np.int64).reshape(-1, 2)
    weights = rng.uniform(lo, hi, size=len(pairs))
    return Graph.from_edges(m, pairs, weights, b, directed=True)
