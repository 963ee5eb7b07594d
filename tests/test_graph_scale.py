"""The sparse graph: links are the canonical storage, the dense A / L / H are lazy, and
large graphs (m = 10⁴) build, compare, hash and pickle without any m×m array."""

from __future__ import annotations

import dataclasses
import pickle
import tracemalloc

import numpy as np
import pytest

from sync_env import graph, make_scenario
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.graph import Graph
from sync_env.topology import TopologySchedule

DENSE = ("adjacency", "laplacian", "h_matrix")


def _dense_free(g: Graph) -> bool:
    """No dense matrix has been built (they are cached in the instance dict)."""
    return not any(name in vars(g) for name in DENSE)


def _random_dense(rng: np.random.Generator, m: int, density: float) -> tuple[np.ndarray, np.ndarray]:
    """A random symmetric A (m, m) and b (m,) with every follower pinned."""
    upper = np.triu(rng.uniform(0.1, 2.0, (m, m)) * (rng.uniform(size=(m, m)) < density), 1)
    return upper + upper.T, rng.uniform(0.1, 1.0, m)


def _reference_slots(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Padded neighbour slots read row by row off the dense A (the definition)."""
    m = A.shape[0]
    K = max(int((A > 0).sum(axis=1).max()), 1)
    index, weight, mask = np.repeat(np.arange(m)[:, None], K, axis=1), np.zeros((m, K)), np.zeros((m, K))
    for i in range(m):
        for k, j in enumerate(np.flatnonzero(A[i] > 0)):
            index[i, k], weight[i, k], mask[i, k] = j, A[i, j], 1.0
    return index, weight, mask


# ----------------------------------------------------------------------------- dense ↔ sparse


@pytest.mark.parametrize("seed", range(12))
def test_from_edges_and_dense_constructor_agree(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 25))
    A, b = _random_dense(rng, m, density=float(rng.uniform(0.0, 0.6)))
    i, j = np.nonzero(np.triu(A, 1))
    # the links in shuffled order and random orientation give the same graph
    perm = rng.permutation(i.size)
    flip = rng.uniform(size=i.size) < 0.5
    edges = np.where(flip[:, None], np.stack([j, i], 1), np.stack([i, j], 1))[perm]
    sparse, dense = Graph.from_edges(m, edges, A[i, j][perm], b), Graph(A, b)
    assert sparse == dense and hash(sparse) == hash(dense)
    np.testing.assert_array_equal(sparse.edges, np.stack([i, j], 1))  # canonical: i < j, sorted
    np.testing.assert_array_equal(sparse.weights, A[i, j])
    np.testing.assert_array_equal(sparse.adjacency, A)
    for got, want in zip(sparse.padded_neighbours, _reference_slots(A), strict=True):
        np.testing.assert_array_equal(got, want)
    assert sparse.neighbours == tuple(tuple(np.flatnonzero(row > 0).tolist()) for row in A)
    np.testing.assert_array_equal(sparse.degrees, (A > 0).sum(axis=1))
    assert sparse.max_degree == int((A > 0).sum(axis=1).max())
    assert sparse.num_edges == i.size
    # link_weights is the dense lookup, 0 off the links and on the diagonal
    qi, qj = rng.integers(0, m, (2, 4 * m))
    np.testing.assert_array_equal(sparse.link_weights(qi, qj), A[qi, qj])
    assert sparse.link_weights(0, 0) == 0.0


def test_random_connected_reproduces_the_graphs_built_before_sparse_storage() -> None:
    # edges and weights printed by the dense implementation (commit d04d264) for this seed
    g = graph.random_connected(7, seed=3, average_degree=3.0, pinned=[2])
    pairs = [(0, 3), (0, 5), (0, 6), (1, 4), (1, 6), (2, 3), (2, 4), (2, 5), (2, 6), (5, 6)]
    weights = [
        0.9306280204141778, 1.0867985714381407, 1.2378377872921602, 1.4562672548360984,
        0.7842011637487915, 1.148547207079825, 1.1962159966701553, 0.7927207490124871,
        0.5014900835088362, 1.4734602747664127,
    ]  # fmt: skip
    np.testing.assert_array_equal(g.edges, pairs)
    np.testing.assert_array_equal(g.weights, weights)
    assert g.pinned == (2,)


def test_dense_matrices_are_lazy_cached_and_read_only() -> None:
    g = graph.paper_graph()
    assert _dense_free(g)
    assert g.adjacency is g.adjacency and g.h_matrix is g.h_matrix  # cached
    for name in DENSE:
        with pytest.raises(ValueError, match="read-only"):
            getattr(g, name)[0, 0] = 1.0
    for arr in (g.edges, g.weights, g.pinning, *g.padded_neighbours, g.degrees):
        assert not arr.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.edges = np.zeros((0, 2), dtype=np.int64)  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        del g.pinning


def test_equality_and_hash_use_the_links_only() -> None:
    a, b = graph.ring(50), graph.ring(50)
    assert a == b and hash(a) == hash(b) and _dense_free(a) and _dense_free(b)
    assert a != graph.ring(50, weight=2.0) and a != graph.ring(50, pinned=[1]) and a != graph.line(50)
    assert a != graph.ring(51)
    # −0.0 and 0.0 pinning gains are the same graph, with the same hash
    plus = Graph.from_edges(2, [(0, 1)], 1.0, [1.0, 0.0])
    minus = Graph.from_edges(2, [(0, 1)], 1.0, [1.0, -0.0])
    assert plus == minus and hash(plus) == hash(minus)


def test_pickle_keeps_the_graph_and_drops_cached_matrices() -> None:
    g = graph.random_connected(300, seed=1, pinned=[0, 7])
    g.h_matrix  # noqa: B018 (fill the O(m²) caches: they must not be pickled)
    g.padded_neighbours  # noqa: B018
    data = pickle.dumps(g)
    assert len(data) < 300 * 300 * 8 / 10  # far below one dense m×m float array
    h = pickle.loads(data)
    assert h == g and hash(h) == hash(g) and _dense_free(h)
    assert not h.edges.flags.writeable and not h.pinning.flags.writeable
    for got, want in zip(h.padded_neighbours, g.padded_neighbours, strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(h.h_matrix, g.h_matrix)
    with pytest.raises(dataclasses.FrozenInstanceError):
        h.pinning = np.ones(300)  # type: ignore[misc]


# ----------------------------------------------------------------------------- from_edges errors


@pytest.mark.parametrize(
    ("m", "edges", "weights", "pinning", "error", "match"),
    [
        (0, [], 1.0, [], ValueError, r"need at least one follower, got m = 0"),
        (2.0, [(0, 1)], 1.0, [1, 0], TypeError, r"m \(the number of followers\) must be an integer"),
        (True, [], 1.0, [1], TypeError, r"must be an integer"),
        (3, [(0, 1, 2)], 1.0, [1, 0, 0], ValueError, r"edges must have shape \(E, 2\).*\(1, 3\)"),
        (3, [(0.0, 1.0)], 1.0, [1, 0, 0], TypeError, r"edges must hold integer follower indices"),
        (
            3,
            [(0, 1), (1, 3)],
            1.0,
            [1, 0, 0],
            ValueError,
            r"edges\[1\] = \(1, 3\) has a follower index out of range",
        ),
        (3, [(0, -1)], 1.0, [1, 0, 0], ValueError, r"out of range"),
        (3, [(0, 1), (2, 2)], 1.0, [1, 0, 0], ValueError, r"edges\[1\] = \(2, 2\) is a self-loop"),
        (
            3,
            [(0, 1), (1, 2), (1, 0)],
            1.0,
            [1, 0, 0],
            ValueError,
            r"0–1 is listed twice \(edges\[0\] and edges\[2\]\)",
        ),
        (3, [(0, 1), (1, 2)], [1.0], [1, 0, 0], ValueError, r"shape \(1,\) but there are 2 edges"),
        (
            3,
            [(0, 1), (1, 2)],
            [1.0, 0.0],
            [1, 0, 0],
            ValueError,
            r"> 0 .*edges\[1\] = \(1, 2\) has weight 0.0",
        ),
        (3, [(0, 1)], [np.inf], [1, 0, 0], ValueError, r"finite and > 0"),
        (3, [(0, 1)], ["x"], [1, 0, 0], TypeError, r"edge weights must be numbers"),
        (3, [(0, 1), (1, 2)], 1.0, [1, 0], ValueError, r"b have shape \(2,\) but the graph has 3 followers"),
        (3, [(0, 1), (1, 2)], 1.0, [1, -1, 0], ValueError, r"pinning gains b must be >= 0"),
        (3, [(0, 1), (1, 2)], 1.0, [1, np.nan, 0], ValueError, r"pinning gains b must be finite"),
        (
            4,
            [(0, 1), (2, 3)],
            1.0,
            [0, 1, 0, 0],
            ValueError,
            r"\{follower_3, follower_4\} form a group with no pin",
        ),
        (3, [], 1.0, [1, 0, 1], ValueError, r"\{follower_2\} form a group with no pinned member"),
    ],
)
def test_from_edges_rejects_bad_input(m, edges, weights, pinning, error, match: str) -> None:
    with pytest.raises(error, match=match):
        Graph.from_edges(m, edges, weights, pinning)


def test_an_unpinned_half_of_a_large_graph_is_named_briefly() -> None:
    m = 10_000
    i = np.arange(m)
    halves = np.stack([i, np.where(i % (m // 2) == m // 2 - 1, i - (m // 2 - 1), i + 1)], 1)  # two rings
    with pytest.raises(
        ValueError, match=r"\{follower_5001, follower_5002, .*\(4980 more\)\} form a group"
    ) as err:
        Graph.from_edges(m, halves, 1.0, np.eye(1, m).ravel())  # only follower_1 is pinned
    assert len(str(err.value)) < 1000
    b = np.zeros(m)
    b[[0, m - 1]] = 1.0
    assert Graph.from_edges(m, halves, 1.0, b).num_edges == m  # one pin per ring is enough


# ----------------------------------------------------------------------------- large m


@pytest.mark.slow
@pytest.mark.parametrize(
    "make", [graph.ring, lambda m: graph.random_connected(m, seed=0)], ids=["ring", "random"]
)
def test_a_10000_follower_graph_never_forms_an_m_by_m_array(make) -> None:
    m = 10_000
    tracemalloc.start()
    try:
        g = make(m)
        index, weight, mask = g.padded_neighbours
        twin = make(m)
        same = g == twin and hash(g) == hash(twin)
        _ = (g.neighbours, g.max_degree, g.pinned, g.link_weights(index, np.arange(m)[:, None]))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert same and _dense_free(g)
    assert peak < 64 * 2**20, f"peak {peak / 2**20:.0f} MiB; one dense A would be {m * m * 8 / 2**20:.0f} MiB"
    assert index.shape == (m, g.max_degree) and np.all(mask.sum(axis=1) == g.degrees)
    # every real slot names a neighbour whose own slots name it back, with the same weight
    rows, slots = np.nonzero(mask)
    back = g.link_weights(index[rows, slots], rows)
    np.testing.assert_array_equal(back, weight[rows, slots])
    assert np.all(back > 0)


def test_environments_at_large_m_build_no_dense_matrix() -> None:
    m = 2_000
    fixed, first, second = graph.ring(m), graph.ring(m), graph.line(m, weight=2.0)
    for sc in (
        make_scenario("paper", graph=fixed, initial={"q": np.zeros(2)}),
        make_scenario(
            "paper", graph=first, topology=TopologySchedule(((0.5, second),)), initial={"q": np.zeros(2)}
        ),
    ):
        env = SyncVectorEnv(sc, num_envs=1)
        env.reset(seed=0)
        env.step(np.zeros((1, m, 2)))
        assert env.single_observation_space.shape[0] == env.core.layout.dim
    assert _dense_free(fixed) and _dense_free(first) and _dense_free(second)


def test_a_core_that_would_not_fit_in_memory_is_refused_up_front_with_its_size() -> None:
    """A star of 20 000 followers pads every observation to 19 999 neighbour slots: about
    30 GiB of observations, refused before anything is allocated, the size given."""
    import time

    from sync_env import SyncCore, make_scenario

    sc = make_scenario("rl", graph=graph.star(20_000, pinned=[0]))
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"needs about \d+\.\d GiB \(20000 followers, 19999 neighbour slots"):
        SyncCore(sc)
    assert time.perf_counter() - start < 2.0
    SyncCore(make_scenario("rl", graph=graph.ring(20_000, pinned=[0])))  # sparse: fine
