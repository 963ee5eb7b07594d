"""Directed graphs: arcs a_ij (follower i receives from j), reachability from the leader,
in-neighbour observations, the generators, switching between digraphs, and the
validation of weights (no strings, row sums within float32)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sync_env
from sync_env import graph
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.graph import WEIGHT_SUM_BOUND, Graph, qu_weights
from sync_env.topology import TopologySchedule, union_graph

# A digraph on 4 followers: 0 → 1 (0.5), 1 → 2 (2.0), 2 → 1 (0.7), 0 → 3 (1.5), 3 → 0 (0.2);
# a_ij is row i (the receiver), column j (the sender)
A4 = np.array(
    [
        [0.0, 0.0, 0.0, 0.2],
        [0.5, 0.0, 0.7, 0.0],
        [0.0, 2.0, 0.0, 0.0],
        [1.5, 0.0, 0.0, 0.0],
    ]
)
B4 = np.array([1.0, 0.0, 0.0, 0.0])


def _reachable(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Followers the leader reaches, by the definition: a path leader → pinned → … → i,
    through the transitive closure of the arcs j → i (a_ij > 0)."""
    m = A.shape[0]
    step = (np.eye(m) + (A.T > 0)) > 0  # step[j, i]: j is i or data goes from j to i
    reach = step
    for _ in range(m):  # paths of up to m arcs, as booleans (integer powers overflow)
        reach = (reach.astype(float) @ step.astype(float)) > 0
    return np.any(reach[b > 0], axis=0)


# ----------------------------------------------------------------------------- construction


def test_a_digraph_keeps_its_arcs_and_reads_in_neighbours() -> None:
    g = Graph(A4, B4, directed=True)
    assert g.is_directed
    np.testing.assert_array_equal(g.adjacency, A4)
    assert g.adjacency[1, 2] != g.adjacency[2, 1]  # a_ij ≠ a_ji
    # arcs (sender, receiver), sorted by receiver then sender
    np.testing.assert_array_equal(g.edges, [[3, 0], [0, 1], [2, 1], [1, 2], [0, 3]])
    np.testing.assert_array_equal(g.weights, [0.2, 0.5, 0.7, 2.0, 1.5])
    assert g.neighbours == ((3,), (0, 2), (1,), (0,))  # whom each follower receives from
    np.testing.assert_array_equal(g.degrees, [1, 2, 1, 1])
    index, weight, mask = g.padded_neighbours
    np.testing.assert_array_equal(index, [[3, 0], [0, 2], [1, 2], [0, 3]])
    np.testing.assert_array_equal(weight, [[0.2, 0], [0.5, 0.7], [2.0, 0], [1.5, 0]])
    np.testing.assert_array_equal(mask, [[1, 0], [1, 1], [1, 0], [1, 0]])
    indptr, indices, a = g.csr
    np.testing.assert_array_equal(indptr, [0, 1, 3, 4, 5])
    np.testing.assert_array_equal(indices, [3, 0, 2, 1, 0])
    np.testing.assert_array_equal(a, [0.2, 0.5, 0.7, 2.0, 1.5])
    # L = D − A with D the in-degrees; H = L + B
    np.testing.assert_array_equal(g.laplacian, np.diag(A4.sum(axis=1)) - A4)
    np.testing.assert_array_equal(g.h_matrix, g.laplacian + np.diag(B4))
    i, j = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    np.testing.assert_array_equal(g.link_weights(i, j), A4)


def test_from_edges_takes_arcs_sender_first_and_equals_the_dense_constructor() -> None:
    arcs = [(2, 1), (0, 3), (1, 2), (3, 0), (0, 1)]  # any order
    g = Graph.from_edges(4, arcs, [0.7, 1.5, 2.0, 0.2, 0.5], B4, directed=True)
    assert g == Graph(A4, B4, directed=True) and hash(g) == hash(Graph(A4, B4, directed=True))
    with pytest.raises(ValueError, match=r"the arc 0 → 1 is listed twice \(edges\[0\] and edges\[2\]\)"):
        Graph.from_edges(3, [(0, 1), (1, 2), (0, 1)], 1.0, [1, 0, 0], directed=True)
    # 0 → 1 and 1 → 0 are two arcs, not a repeated link
    two = Graph.from_edges(2, [(0, 1), (1, 0)], [1.0, 3.0], [1, 0], directed=True)
    np.testing.assert_array_equal(two.adjacency, [[0, 3.0], [1.0, 0]])
    with pytest.raises(TypeError, match="directed must be True or False"):
        Graph(A4, B4, directed="yes")  # type: ignore[arg-type]


def test_a_nonsymmetric_adjacency_needs_directed() -> None:
    with pytest.raises(ValueError, match=r"must be symmetric .* \(pass directed=True for a directed graph\)"):
        Graph(A4, B4)


@pytest.mark.parametrize("seed", range(6))
def test_a_symmetric_digraph_steps_with_the_bits_of_the_undirected_graph(seed: int) -> None:
    """Directed handling changes nothing when every link runs both ways: the same slots,
    arcs and every observation, reward and termination, padded and aggregated."""
    u = graph.random_connected(6, seed=seed)
    d = Graph(u.adjacency, u.pinning, directed=True)
    assert d != u and d.is_directed and not u.is_directed
    for a, b in zip(u.padded_neighbours + u.csr, d.padded_neighbours + d.csr, strict=True):
        np.testing.assert_array_equal(a, b)
    mode = "padded" if seed % 2 else "aggregated"
    runs = []
    for g in (u, d):
        sc = sync_env.make_scenario("rl", graph=g, neighbour_obs=mode)
        env = SyncVectorEnv(sc, num_envs=2)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [obs.tobytes()]
        for _ in range(15):
            step = env.step(rng.uniform(-5.0, 5.0, (2, 6, 2)))
            out += [np.asarray(x).tobytes() for x in step[:4]]
        runs.append(out)
    assert runs[0] == runs[1]


# ----------------------------------------------------------------------------- reachability


def test_an_unreachable_follower_is_named() -> None:
    # 0 → 1 and 2 → 3: the leader reaches 0 and 1 through the pinned follower 0, not 2 and 3
    with pytest.raises(
        ValueError,
        match=r"followers \{follower_3, follower_4\} cannot be reached from the leader along directed "
        r"arcs .* pin one of them \(b_i > 0\) or add an arc into them",
    ):
        Graph.from_edges(4, [(0, 1), (2, 3)], 1.0, [1, 0, 0, 0], directed=True)
    # the arc runs the wrong way: 1 → 0 does not let the pinned 0 reach 1
    with pytest.raises(ValueError, match=r"\{follower_2\} cannot be reached"):
        Graph(np.array([[0.0, 1.0], [0.0, 0.0]]), [1.0, 0.0], directed=True)
    assert Graph(np.array([[0.0, 1.0], [0.0, 0.0]]), [0.0, 1.0], directed=True).pinned == (1,)
    with pytest.raises(ValueError, match="no follower is pinned: give one b_i > 0"):
        Graph.from_edges(3, [(0, 1), (1, 2), (2, 0)], 1.0, [0, 0, 0], directed=True)


def test_a_large_unreachable_set_is_named_briefly() -> None:
    m = 10_000
    i = np.arange(m - 1)
    g = graph.directed_tree(m, branching=1)  # 0 → 1 → … → m−1: reachable, O(m) search
    assert g.num_followers == m
    with pytest.raises(ValueError, match=r"follower_5000, follower_5001, .* \(4981 more\)\}"):
        Graph.from_edges(m, np.stack([i + 1, i], 1), 1.0, np.eye(m)[4998], directed=True)


@settings(max_examples=150, deadline=None)
@given(
    m=st.integers(1, 7),
    density=st.floats(0.0, 0.7),
    pins=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**32 - 1),
)
def test_reachable_from_the_leader_iff_h_is_a_nonsingular_m_matrix(m, density, pins, seed) -> None:
    """The graph is accepted exactly when every follower is reachable from the leader,
    and exactly then H = L + B is a nonsingular M-matrix (every eigenvalue with a
    positive real part, H⁻¹ ≥ 0); otherwise H is singular. Then Qu's weights P > 0 make
    P H + Hᵀ P positive definite."""
    rng = np.random.default_rng(seed)
    A = rng.uniform(0.1, 2.0, (m, m)) * (rng.uniform(size=(m, m)) < density)
    np.fill_diagonal(A, 0.0)
    b = rng.uniform(0.1, 2.0, m) * (rng.uniform(size=m) < pins)
    H = np.diag(A.sum(axis=1)) - A + np.diag(b)
    if _reachable(A, b).all():
        g = Graph(A, b, directed=True)
        np.testing.assert_array_equal(g.h_matrix, H)
        assert np.linalg.eigvals(H).real.min() > 0
        assert np.all(np.linalg.inv(H) >= -1e-12)
        P = g.lyapunov_weights
        assert np.all(P > 0) and P.max() == 1.0
        PH = P[:, None] * H
        np.testing.assert_allclose(g.lyapunov_matrix, 0.5 * (PH + PH.T))
        assert np.linalg.eigvalsh(PH + PH.T)[0] > 0
    else:
        with pytest.raises(ValueError, match="cannot be reached from the leader"):
            Graph(A, b, directed=True)
        assert np.linalg.matrix_rank(H) < m


def test_qu_weights_are_one_for_a_symmetric_h_and_refuse_a_singular_one() -> None:
    H = graph.paper_graph().h_matrix
    np.testing.assert_array_equal(qu_weights(H), np.ones(3))
    np.testing.assert_array_equal(graph.paper_graph().lyapunov_matrix, H)
    with pytest.raises(ValueError, match="not a nonsingular M-matrix"):
        qu_weights(np.array([[1.0, -2.0], [-1.0, 1.0]]))  # a Z-matrix with a negative eigenvalue
    with pytest.raises(ValueError, match="not a nonsingular M-matrix"):
        qu_weights(np.array([[1.0, -2.0], [-2.0, 1.0]]))


# ----------------------------------------------------------------------------- networkx


def test_networkx_digraph_round_trip_and_arc_direction() -> None:
    nx = pytest.importorskip("networkx")
    for g in (
        Graph(A4, B4, directed=True),
        graph.directed_ring(5, weight=0.4, pinned=[2], gain=0.3),
        graph.random_digraph(9, seed=4),
    ):
        d = g.to_networkx()
        assert isinstance(d, nx.DiGraph)
        assert Graph.from_networkx(d) == g
    # an edge u → v means v receives from u: a_vu
    G = nx.DiGraph()
    G.add_node("leader-side", pinning=2.0)
    G.add_node("x")
    G.add_edge("leader-side", "x", weight=0.25)
    g = Graph.from_networkx(G)
    np.testing.assert_array_equal(g.adjacency, [[0, 0], [0.25, 0]])
    assert g.neighbours == ((), (0,))
    env = sync_env.parallel_env("paper", graph=G, initial={"q": [0.0, 0.0]})
    assert env.scenario.graph == g
    assert env.agent_specs["follower_2"].neighbour_weights.tolist() == [0.25]


@pytest.mark.parametrize(
    ("weight", "pin", "match"),
    [
        ("2", 1.0, r"the networkx edge \(0, 1\) has weight = '2' \(str\): edge weights must be real numbers"),
        (2.0, "1.0", r"the networkx node 0 has pinning = '1.0' \(str\): pinning gains must be real numbers"),
        (True, 1.0, r"edge \(0, 1\) has weight = True \(bool\)"),
    ],
)
@pytest.mark.parametrize("directed", [False, True])
def test_networkx_weights_and_gains_as_strings_are_refused(weight, pin, match: str, directed: bool) -> None:
    nx = pytest.importorskip("networkx")
    G = nx.DiGraph() if directed else nx.Graph()
    G.add_node(0, pinning=pin)
    G.add_edge(0, 1, weight=weight)
    with pytest.raises(TypeError, match=match):
        Graph.from_networkx(G)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (
            lambda: Graph.from_edges(2, [(0, 1)], ["2"], [1, 0]),
            r"edge weights must be numbers \(real, not strings\)",
        ),
        (
            lambda: Graph.from_edges(2, [(0, 1)], 1.0, ["1", "0"]),
            r"pinning gains b must be a numeric array \(real, not strings\)",
        ),
        (
            lambda: Graph.from_edges(2, [(0, 1)], 1.0, [True, False]),
            r"pinning gains b .*\(real, not booleans\)",
        ),
        (
            lambda: Graph(np.array([["0", "1"], ["1", "0"]]), [1, 0]),
            r"adjacency A must be a numeric array \(real, not strings\)",
        ),
        (lambda: Graph.from_edges(2, [(0, 1)], np.array(["2"], dtype=object), [1, 0]), r"got '2' \(str\)"),
        (lambda: Graph.from_edges(2, [(0, 1)], [1 + 0j], [1, 0]), r"not complex numbers"),
    ],
)
def test_weights_and_gains_must_be_real_numbers(call, match: str) -> None:
    with pytest.raises(TypeError, match=match):
        call()


# ----------------------------------------------------------------------------- the float32 bound


def test_the_row_sum_bound_is_the_largest_float32() -> None:
    assert WEIGHT_SUM_BOUND == float(np.finfo(np.float32).max) == pytest.approx(3.4028235e38)
    half = WEIGHT_SUM_BOUND / 2
    at_bound = graph.ring(3, weight=half * 0.99, gain=half * 0.01)  # follower 0: 2·w + b ≤ bound
    assert at_bound.weights.max() == half * 0.99
    bound = r"3\.4028235e\+38, the largest float32"
    cases = [
        lambda: graph.ring(3, weight=0.6 * WEIGHT_SUM_BOUND),  # every row: 2·w (+ b) > bound
        lambda: graph.line(2, gain=1e39),
        lambda: graph.line(2, gain=1e308),
        lambda: graph.directed_ring(3, weight=1e308, gain=1e308),  # sums overflow float64 too
        lambda: Graph(np.array([[0.0, 1e300], [1e300, 0.0]]), [1.0, 0.0]),
        lambda: graph.random_digraph(5, seed=0, weight_range=(1e38, 2e38)),
    ]
    for make in cases:
        with pytest.raises(ValueError, match=rf"weights sum to Σ_j a_ij \+ b_i = .*above {bound}"):
            make()


def test_a_graph_at_the_bound_gives_finite_observations() -> None:
    """Weights near the float32 limit: a_ij and b_i are finite in the float32 observation
    (padded mode, no features) and the env steps."""
    g = graph.ring(3, weight=1e38, gain=1e38)
    env = SyncVectorEnv(sync_env.make_scenario("paper", graph=g, initial={"q": [0.0, 0.0]}), num_envs=1)
    obs, _ = env.reset(seed=0)
    obs2 = env.step(np.zeros((1, 3, 2)))[0]
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs)) and np.all(np.isfinite(obs2))
    assert env.core.layout.get(obs, "nbr_weight").max() == np.float32(1e38)


# ----------------------------------------------------------------------------- generators


@pytest.mark.parametrize("m", [1, 2, 3, 6])
def test_directed_ring(m: int) -> None:
    g = graph.directed_ring(m, weight=0.5, gain=2.0)
    A = np.zeros((m, m))
    for i in range(m):
        if m > 1:
            A[(i + 1) % m, i] = 0.5  # i + 1 receives from i
    np.testing.assert_array_equal(g.adjacency, A)
    assert g.pinned == (0,) and g.is_directed
    assert all(len(nb) == (1 if m > 1 else 0) for nb in g.neighbours)


@pytest.mark.parametrize(("m", "branching"), [(1, 2), (7, 2), (10, 3), (5, 1)])
def test_directed_tree(m: int, branching: int) -> None:
    g = graph.directed_tree(m, branching=branching)
    assert g.neighbours[0] == ()
    assert all(g.neighbours[i] == ((i - 1) // branching,) for i in range(1, m))
    assert g.num_edges == m - 1 and g.pinned == (0,)
    with pytest.raises(ValueError, match="branching must be an integer >= 1"):
        graph.directed_tree(4, branching=0)


@settings(max_examples=60, deadline=None)
@given(m=st.integers(1, 40), seed=st.integers(0, 10_000), degree=st.floats(0.0, 6.0), pins=st.integers(1, 3))
def test_random_digraph_has_a_spanning_tree_rooted_at_the_leader(m, seed, degree, pins) -> None:
    pinned = sorted({(seed * (k + 1)) % m for k in range(pins)})
    g = graph.random_digraph(m, seed=seed, average_degree=degree, pinned=pinned)
    assert g.is_directed and g.pinned == tuple(pinned)  # accepted, so the leader reaches everyone
    assert _reachable(g.adjacency, g.pinning).all()
    assert g.num_edges == max(m - len(pinned), min(round(degree * m), m * (m - 1)))
    assert np.all((g.weights >= 0.5) & (g.weights <= 1.5))
    assert graph.random_digraph(m, seed=seed, average_degree=degree, pinned=pinned) == g  # seeded


def test_random_digraph_has_one_sided_arcs_and_unequal_weights() -> None:
    A = graph.random_digraph(12, seed=1, average_degree=3.0).adjacency
    assert np.any((A > 0) & (A.T == 0))
    both = (A > 0) & (A.T > 0)
    assert np.any(both) and np.all(A[both] != A.T[both])


def test_scenario_tables_build_digraphs() -> None:
    from sync_env.baselines.scenarios import build_graph

    assert build_graph({"kind": "directed_ring", "m": 4}, 3) == graph.directed_ring(4)
    assert build_graph({"kind": "directed_tree", "m": 6, "branching": 3}, 3) == graph.directed_tree(6, 3)
    assert build_graph(
        {"kind": "random_digraph", "seed": 2, "average_degree": 1.5}, 5
    ) == graph.random_digraph(5, seed=2, average_degree=1.5)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['branching'\]"):
        build_graph({"kind": "directed_ring", "branching": 2}, 3)


def test_a_digraph_pickles_and_an_undirected_graph_pickles_as_before() -> None:
    d = graph.random_digraph(7, seed=3)
    back = pickle.loads(pickle.dumps(d))
    assert back == d and back.is_directed and back.neighbours == d.neighbours
    assert "directed" not in graph.ring(4).__getstate__()
    assert "directed=True" in repr(d) and "directed" not in repr(graph.ring(4))


# ----------------------------------------------------------------------------- switching topologies


def test_switching_between_digraphs_shows_the_arcs_in_force() -> None:
    ring, tree = graph.directed_ring(4), graph.directed_tree(4, branching=1)
    union = union_graph((ring, tree, graph.ring(4)))
    assert union.is_directed  # a digraph in the schedule makes the union one
    np.testing.assert_array_equal(
        union.adjacency > 0, (ring.adjacency + tree.adjacency + graph.ring(4).adjacency) > 0
    )
    sc = sync_env.make_scenario(
        "rl", graph=ring, topology=TopologySchedule(((0.05, tree),)), initial={"q": [0.0, 0.0]}
    )
    env = SyncVectorEnv(sc, num_envs=1)
    obs, _ = env.reset(seed=0)
    layout = env.core.layout
    slots = env.core.tables.nbr_index

    def shown(o: np.ndarray) -> np.ndarray:
        w = layout.get(o, "nbr_weight")[0]
        A = np.zeros((4, 4))
        for i in range(4):
            for k, j in enumerate(slots[i]):
                A[i, j] += w[i, k]
        return A

    np.testing.assert_array_equal(shown(obs), ring.adjacency)
    for _ in range(5):
        obs = env.step(np.zeros((1, 4, 2)))[0]
    np.testing.assert_array_equal(shown(obs), tree.adjacency)


def test_the_packaged_digraph_suites_build_directed_scenarios() -> None:
    from sync_env.baselines.benchmark import load_suite

    for name in ("digraphs", "digraphs-rl"):
        suite = load_suite(name)
        directed = [c for c in suite.conditions if c.group != "undirected reference"]
        assert len(directed) == 10
        for cond in directed:
            g = suite.scenario_for(cond).graph
            assert g.is_directed and g.pinned == (0,)
        assert suite.scenario == ("paper" if name == "digraphs" else "rl")


def test_a_predicted_unstable_row_says_so() -> None:
    from sync_env.baselines.benchmark import load_suite, report

    suite = load_suite("digraphs")
    row = {"predicted_rate": -0.976, "sampling_ratio": 0.2}
    assert report._rate_note(suite, row) == "predicted unstable: a mode grows at 0.976 1/s"
